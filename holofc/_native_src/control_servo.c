/* holofc/_native_src/control_servo.c: the Smith predictor of the tilt servos
 * (mirrors holofc/control/servo.py; included by module.c, one translation unit). */

/* --------------------------------------------------------------------------- Smith */

/* SmithPredictor (holofc/control/servo.py): the whole step, reset and the bumpless gain
 * swap, on the state the Python class keeps as lists of floats (SmithPredictor.step,
 * ._advance, ._substeps, ._sat_step, .reset, .set_gains; Butterworth2.step_floats and
 * .reset for B2).  The constructor's ZOH terms (scipy expm) stay in Python and come in
 * as constants.  The outputs are the class's numpy arrays, bound at construction and
 * written every step through the buffer protocol. */

#define SMITH_MAXCH 4096 /* channels; a bound on the allocation, not a physical limit */

enum { SO_CMD, SO_PRED, SO_MISM, SO_SAT, SO_COUNT, SO_RSAT, SO_N };
static const char *const smith_out_names[SO_N] = {
    "alpha_cmd_rad", "predicted_alpha_rad", "mismatch_rad", "saturated", "saturation_count",
    "rate_saturated"};
static const char smith_out_kind[SO_N] = {'d', 'd', 'd', '?', 'q', '?'};

typedef struct {
    PyObject_HEAD
    Py_ssize_t n, L, ds, head; /* channels, history length (ds + 2), delay steps, ring head */
    int n_sub;
    double dt, frac, h_sub, rmax, a1, b1, a0, b0, lo, hi;
    double phi[4], gam[2], g0[2], g1[2], phi_sub[4], gam_sub[2];
    double bb0, bb1, bb2, ba1, ba2; /* B2: (b0, b1, b2), (1, a1, a2) */
    double kp, ki, kd, tf;
    double *mem; /* everything below, one allocation */
    double *xm1, *xm2, *xd1, *xd2, *u, *ii, *dd, *yprev, *e, *v;
    double *z1, *z2, *hist;          /* B2 state (2n each), command ring (L x n) */
    double *r, *y, *x, *filt, *mism; /* scratch of one step */
    int *rsat;                       /* +1 / -1: model rate-saturated up / down */
    unsigned char *sat;
    PyObject *out[SO_N];
} SmithObject;

static void Smith_dealloc(SmithObject *self)
{
    PyMem_Free(self->mem);
    for (int k = 0; k < SO_N; k++)
        Py_XDECREF(self->out[k]);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

/* struct-module format of a buffer is the single code c (an optional byte-order prefix
 * for the native order), 'q' also matching 'l' of the same size */
static int fmt_is(const Py_buffer *v, char c)
{
    const char *f = v->format;
    if (!f)
        return 0;
    if (*f == '@' || *f == '=' || *f == '<')
        f++;
    if (f[0] == '\0' || f[1] != '\0')
        return 0;
    if (c == 'q')
        return (f[0] == 'q' || f[0] == 'l') && v->itemsize == 8;
    if (c == 'd')
        return f[0] == 'd' && v->itemsize == 8;
    return f[0] == c && v->itemsize == 1;
}

/* A writable C-contiguous 1-d buffer of exactly n items of kind 'd' (float64),
 * '?' (bool) or 'q' (int64). */
static void *get_out_kind(PyObject *o, Py_buffer *v, Py_ssize_t n, char kind, const char *what)
{
    static const char *const names[] = {"float64", "bool", "int64"};
    const char *name = names[kind == 'd' ? 0 : kind == '?' ? 1 : 2];
    if (PyObject_GetBuffer(o, v, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | PyBUF_WRITABLE) < 0) {
        PyErr_Format(PyExc_TypeError, "%s: need a writable contiguous %s array", what, name);
        return NULL;
    }
    if (!fmt_is(v, kind) || v->ndim != 1 || v->shape[0] != n) {
        PyBuffer_Release(v);
        PyErr_Format(PyExc_TypeError, "%s: need a 1-d %s array of %zd values", what, name, n);
        return NULL;
    }
    return v->buf;
}

/* n floats from a scalar (every channel), a 1-d array or a sequence: servo.py _floats,
 * with float(e) on each element; the wrong number of channels is a ValueError. */
static int read_channels(PyObject *o, double *dst, Py_ssize_t n, const char *what)
{
    int scalar = PyFloat_Check(o) || PyLong_Check(o);
    PyObject *list = NULL; /* a non-float64 array's tolist(), read below as _floats does */
    if (!scalar && PyObject_CheckBuffer(o)) {
        Py_buffer v;
        if (PyObject_GetBuffer(o, &v, PyBUF_FULL_RO) == 0) {
            int rc = 1; /* 1: read element by element below */
            if (v.ndim == 0) {
                scalar = 1;
            } else if (v.ndim != 1) {
                PyErr_Format(PyExc_ValueError, "%s: expected %zd channels, got an array of "
                             "ndim %d", what, n, v.ndim);
                rc = -1;
            } else if (v.shape[0] != n) {
                PyErr_Format(PyExc_ValueError, "%s: expected %zd channels, got %zd", what, n,
                             v.shape[0]);
                rc = -1;
            } else if (is_f64(&v) && v.itemsize == 8) {
                if (PyBuffer_IsContiguous(&v, 'C')) {
                    memcpy(dst, v.buf, (size_t)n * sizeof(double));
                    rc = 0;
                } else {
                    rc = PyBuffer_ToContiguous(dst, &v, n * (Py_ssize_t)sizeof(double), 'C');
                }
            }
            PyBuffer_Release(&v);
            if (rc <= 0)
                return rc;
            if (!scalar && PyObject_HasAttrString(o, "tolist")) {
                list = PyObject_CallMethod(o, "tolist", NULL);
                if (!list)
                    return -1;
                o = list;
            }
        } else {
            PyErr_Clear();
        }
    }
    if (scalar) {
        PyObject *f = PyNumber_Float(o);
        if (!f)
            return -1;
        double d = PyFloat_AS_DOUBLE(f);
        Py_DECREF(f);
        for (Py_ssize_t i = 0; i < n; i++)
            dst[i] = d;
        return 0;
    }
    PyObject *seq = PySequence_Fast(o, "");
    if (!seq) {
        PyErr_Format(PyExc_TypeError, "%s: need a number, a float64 array or a sequence of "
                     "%zd numbers, got %.100s", what, n, Py_TYPE(o)->tp_name);
        Py_XDECREF(list);
        return -1;
    }
    Py_XDECREF(list); /* seq holds it if it is the list */
    Py_ssize_t len = PySequence_Fast_GET_SIZE(seq);
    if (len != n) {
        Py_DECREF(seq);
        PyErr_Format(PyExc_ValueError, "%s: expected %zd channels, got %zd", what, n, len);
        return -1;
    }
    PyObject **items = PySequence_Fast_ITEMS(seq);
    for (Py_ssize_t i = 0; i < n; i++) {
        if (PyFloat_CheckExact(items[i])) {
            dst[i] = PyFloat_AS_DOUBLE(items[i]);
            continue;
        }
        PyObject *f = PyNumber_Float(items[i]); /* float(e), as _floats */
        if (!f) {
            Py_DECREF(seq);
            return -1;
        }
        dst[i] = PyFloat_AS_DOUBLE(f);
        Py_DECREF(f);
    }
    Py_DECREF(seq);
    return 0;
}

/* Smith(n_channels, delay_steps, n_sub, consts, gains, outputs)
 *   consts (31 floats): dt, delay_frac, h_sub, rate_max (inf: linear G_est), a1, b1, a0,
 *     b0, alpha_min, alpha_max, Phi (4, row-major), Gam (2), G0 (2), G1 (2), Phi_sub (4),
 *     Gam_sub (2), B2 b0, b1, b2, a1, a2
 *   gains: kp, ki, kd, tf_s
 *   outputs: alpha_cmd_rad, predicted_alpha_rad, mismatch_rad (float64), saturated (bool),
 *     saturation_count (int64), rate_saturated (bool), n values each
 * The state starts at zero: call reset() or set_state() next. */
static int Smith_init(SmithObject *self, PyObject *args, PyObject *kw)
{
    Py_ssize_t n, ds;
    int n_sub;
    PyObject *consts, *gains, *outs;
    if (!PyArg_ParseTuple(args, "nniOOO", &n, &ds, &n_sub, &consts, &gains, &outs))
        return -1;
    if (self->mem) { /* the state's memory stays where a running step() expects it */
        PyErr_SetString(PyExc_RuntimeError, "Smith: already initialized");
        return -1;
    }
    if (n < 0 || n > SMITH_MAXCH) {
        PyErr_Format(PyExc_ValueError, "Smith: n_channels=%zd must be in 0..%d", n, SMITH_MAXCH);
        return -1;
    }
    if (ds < 0 || ds > PY_SSIZE_T_MAX / 2 / (SMITH_MAXCH + 1) - 2) {
        PyErr_Format(PyExc_ValueError, "Smith: delay_steps=%zd out of range", ds);
        return -1;
    }
    if (n_sub < 1) {
        PyErr_SetString(PyExc_ValueError, "Smith: n_sub must be >= 1");
        return -1;
    }
    double c[31], g[4];
    if (read_doubles(consts, c, 31, "consts") < 0 || read_doubles(gains, g, 4, "gains") < 0)
        return -1;
    PyObject *seq = PySequence_Fast(outs, "outputs: a sequence of 6 arrays");
    if (!seq)
        return -1;
    if (PySequence_Fast_GET_SIZE(seq) != SO_N) {
        Py_DECREF(seq);
        PyErr_Format(PyExc_ValueError, "outputs: need %d arrays", SO_N);
        return -1;
    }
    for (int k = 0; k < SO_N; k++) { /* check them now, not at the first step */
        Py_buffer vb;
        if (!get_out_kind(PySequence_Fast_GET_ITEM(seq, k), &vb, n, smith_out_kind[k],
                          smith_out_names[k])) {
            Py_DECREF(seq);
            return -1;
        }
        PyBuffer_Release(&vb);
    }
    Py_ssize_t L = ds + 2;
    size_t nd = (size_t)n * 13 + (size_t)(2 * n) * 4 + (size_t)L * (size_t)n;
    size_t bytes = nd * sizeof(double) + (size_t)n * (sizeof(int) + 1) + 16;
    double *mem = PyMem_Calloc(1, bytes);
    if (!mem) {
        Py_DECREF(seq);
        PyErr_NoMemory();
        return -1;
    }
    self->mem = mem;
    double *p = mem;
    double **per[] = {&self->xm1, &self->xm2, &self->xd1, &self->xd2, &self->u, &self->ii,
                      &self->dd, &self->yprev, &self->e, &self->v, &self->r, &self->y,
                      &self->mism};
    for (size_t k = 0; k < sizeof(per) / sizeof(per[0]); k++)
        *per[k] = p, p += n;
    self->z1 = p, p += 2 * n;
    self->z2 = p, p += 2 * n;
    self->x = p, p += 2 * n;
    self->filt = p, p += 2 * n;
    self->hist = p, p += L * n;
    self->rsat = (int *)p;
    self->sat = (unsigned char *)(self->rsat + n);
    for (int k = 0; k < SO_N; k++) {
        PyObject *o = PySequence_Fast_GET_ITEM(seq, k);
        Py_INCREF(o);
        Py_XSETREF(self->out[k], o);
    }
    Py_DECREF(seq);
    self->n = n, self->ds = ds, self->L = L, self->head = 0, self->n_sub = n_sub;
    self->dt = c[0], self->frac = c[1], self->h_sub = c[2], self->rmax = c[3];
    self->a1 = c[4], self->b1 = c[5], self->a0 = c[6], self->b0 = c[7];
    self->lo = c[8], self->hi = c[9];
    memcpy(self->phi, c + 10, sizeof(self->phi));
    memcpy(self->gam, c + 14, sizeof(self->gam));
    memcpy(self->g0, c + 16, sizeof(self->g0));
    memcpy(self->g1, c + 18, sizeof(self->g1));
    memcpy(self->phi_sub, c + 20, sizeof(self->phi_sub));
    memcpy(self->gam_sub, c + 24, sizeof(self->gam_sub));
    self->bb0 = c[26], self->bb1 = c[27], self->bb2 = c[28], self->ba1 = c[29], self->ba2 = c[30];
    self->kp = g[0], self->ki = g[1], self->kd = g[2], self->tf = g[3];
    return 0;
}

static int smith_ready(const SmithObject *self)
{
    if (!self->mem) {
        PyErr_SetString(PyExc_RuntimeError, "Smith: not initialized");
        return 0;
    }
    return 1;
}

/* The bound output arrays, each checked for its kind and length; -1 with all released on
 * an error. */
static int smith_get_outs(SmithObject *self, Py_buffer vb[SO_N], void *o[SO_N])
{
    for (int k = 0; k < SO_N; k++) {
        o[k] = get_out_kind(self->out[k], &vb[k], self->n, smith_out_kind[k],
                            smith_out_names[k]);
        if (!o[k]) {
            for (int j = 0; j < k; j++)
                PyBuffer_Release(&vb[j]);
            return -1;
        }
    }
    return 0;
}

/* _sat_step: h at the rate limit in direction sat */
static void smith_sat_step(const SmithObject *S, double x1, double x2, double u, double h,
                           int sat, double *o1, double *o2)
{
    double dx = (double)sat * S->rmax * h;
    double x2_dot = -S->a0 * (x1 + 0.5 * dx) + S->b0 * u;
    *o1 = x1 + dx;
    *o2 = x2_dot * (double)sat > 0.0 ? x2 : x2 + h * x2_dot;
}

/* _substeps: n_sub steps, each linear or saturated by its start rate; returns sat */
static int smith_substeps(const SmithObject *S, double x1, double x2, double ua, double ub,
                          double *o1, double *o2)
{
    double q00 = S->phi_sub[0], q01 = S->phi_sub[1], q10 = S->phi_sub[2], q11 = S->phi_sub[3];
    double h0 = S->gam_sub[0], h1 = S->gam_sub[1];
    double hs = S->h_sub;
    double r = S->rmax, a1 = S->a1, b1 = S->b1;
    int sat = 0;
    for (int j = 0; j < S->n_sub; j++) {
        double u = ((double)j + 0.5) * hs < S->frac ? ua : ub;
        double v = -a1 * x1 + x2 + b1 * u;
        if (v > r || v < -r) {
            sat = v > 0.0 ? 1 : -1;
            smith_sat_step(S, x1, x2, u, hs, sat, &x1, &x2);
        } else {
            sat = 0;
            double t1 = q00 * x1 + q01 * x2 + h0 * u;
            x2 = q10 * x1 + q11 * x2 + h1 * u;
            x1 = t1;
        }
    }
    *o1 = x1, *o2 = x2;
    return sat;
}

/* _advance: one model step, ua over [0, frac) and ub over [frac, dt); returns sat */
static int smith_advance(const SmithObject *S, double x1, double x2, double ua, double ub,
                         const double *ga, const double *gb, double *o1, double *o2)
{
    double p00 = S->phi[0], p01 = S->phi[1], p10 = S->phi[2], p11 = S->phi[3];
    double r = S->rmax, a1 = S->a1, b1 = S->b1;
    double n1 = p00 * x1 + p01 * x2 + ga[0] * ua + gb[0] * ub;
    double n2 = p10 * x1 + p11 * x2 + ga[1] * ua + gb[1] * ub;
    int sat = 0;
    if (r != INFINITY) {
        double v0 = -a1 * x1 + x2 + b1 * ua;
        if (v0 > r || v0 < -r) {
            int s0 = v0 > 0.0 ? 1 : -1;
            double m1, m2;
            smith_sat_step(S, x1, x2, ub, S->dt, s0, &m1, &m2);
            if ((-a1 * m1 + m2 + b1 * ub) * (double)s0 > r) /* at the limit the whole step */
                n1 = m1, n2 = m2, sat = s0;
            else
                sat = smith_substeps(S, x1, x2, ua, ub, &n1, &n2);
        } else if (fabs(-a1 * n1 + n2 + b1 * ub) > r) { /* enters the limit during the step */
            sat = smith_substeps(S, x1, x2, ua, ub, &n1, &n2);
        }
    }
    if (n1 > S->hi)
        n1 = S->hi;
    else if (n1 < S->lo)
        n1 = S->lo;
    *o1 = n1, *o2 = n2;
    return sat;
}

/* SmithPredictor.step on r (alpha_ref), y (alpha_meas) into the outputs o[SO_N];
 * shared by Smith.step and Stack.step */
static void smith_step_core(SmithObject *self, const double *r, const double *y, int due,
                            void *const o[SO_N])
{
    Py_ssize_t n = self->n;
    double kp = self->kp, ki = self->ki, kd = self->kd, tf = self->tf;
    double dt = self->dt;
    double lo = self->lo, hi = self->hi;
    double d_keep = tf / (tf + dt);
    double d_gain = kd / (tf + dt);

    /* B2 on measured and on delayed model (Butterworth2.step_floats on y + xd1) */
    double *x = self->x, *filt = self->filt, *z1 = self->z1, *z2 = self->z2;
    for (Py_ssize_t c = 0; c < n; c++)
        x[c] = y[c], x[n + c] = self->xd1[c];
    double b0 = self->bb0, b1 = self->bb1, b2 = self->bb2, a1 = self->ba1, a2 = self->ba2;
    for (Py_ssize_t i = 0; i < 2 * n; i++) {
        double xi = x[i];
        double yi = b0 * xi + z1[i];
        z1[i] = b1 * xi - a1 * yi + z2[i];
        z2[i] = b2 * xi - a2 * yi;
        filt[i] = yi;
    }
    double *xm1 = self->xm1, *ii = self->ii, *dd = self->dd, *yprev = self->yprev;
    double *uu = self->u, *ee = self->e, *vv = self->v, *mism = self->mism;
    int *rsat = self->rsat;
    unsigned char *sat = self->sat;
    for (Py_ssize_t c = 0; c < n; c++) {
        double mm = filt[c] - filt[n + c];
        mism[c] = mm;
        double yfb = xm1[c] + mm;
        double e = r[c] - yfb;
        double d = d_keep * dd[c] - d_gain * (yfb - yprev[c]); /* D on -y_fb, filtered */
        double v = kp * e + ii[c] + d;
        double u_new;
        int s, push;
        if (v > hi)
            u_new = hi, s = 1, push = e > 0.0;
        else if (v < lo)
            u_new = lo, s = 1, push = e < 0.0;
        else
            u_new = v, s = 0, push = 0;
        if (!(push || (rsat[c] > 0 && e > 0.0) || (rsat[c] < 0 && e < 0.0)))
            ii[c] += ki * e * dt;
        dd[c] = d, yprev[c] = yfb, ee[c] = e, vv[c] = v;
        sat[c] = 0;
        if (due) {
            uu[c] = u_new;
            sat[c] = (unsigned char)s;
        }
    }

    /* Advance both model branches over [t_k, t_k+dt) with the held command. */
    Py_ssize_t L = self->L, ds = self->ds;
    Py_ssize_t h = self->head = (self->head + 1) % L;
    memcpy(self->hist + h * n, uu, (size_t)n * sizeof(double));
    const double *u_n = self->hist + (((h - ds) % L + L) % L) * n;      /* u[k-n] */
    const double *u_n1 = self->hist + (((h - ds - 1) % L + L) % L) * n; /* u[k-n-1] */
    double *xm2 = self->xm2, *xd1 = self->xd1, *xd2 = self->xd2;
    static const double g_none[2] = {0.0, 0.0};
    for (Py_ssize_t c = 0; c < n; c++) {
        double u = uu[c];
        rsat[c] = smith_advance(self, xm1[c], xm2[c], u, u, g_none, self->gam, &xm1[c], &xm2[c]);
        smith_advance(self, xd1[c], xd2[c], u_n1[c], u_n[c], self->g1, self->g0, &xd1[c],
                      &xd2[c]);
    }

    double *cmd = o[SO_CMD], *pred = o[SO_PRED], *mis = o[SO_MISM];
    unsigned char *osat = o[SO_SAT], *orsat = o[SO_RSAT];
    int64_t *count = o[SO_COUNT];
    int any = 0;
    for (Py_ssize_t c = 0; c < n; c++) {
        cmd[c] = uu[c];
        mis[c] = mism[c];
        pred[c] = xm1[c]; /* y_m at t_k + dt */
        orsat[c] = rsat[c] != 0;
        any |= sat[c];
    }
    if (due) {
        for (Py_ssize_t c = 0; c < n; c++) {
            osat[c] = sat[c];
            if (any)
                count[c] += sat[c];
        }
    }
}

/* step(alpha_ref, alpha_meas, servo_sample_due) -> alpha_cmd_rad (the bound array) */
static PyObject *Smith_step(SmithObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (check_nargs(nargs, 3, "step") < 0 || !smith_ready(self))
        return NULL;
    Py_ssize_t n = self->n;
    double *r = self->r, *y = self->y;
    if (read_channels(args[0], r, n, "alpha_ref_rad") < 0 ||
        read_channels(args[1], y, n, "alpha_meas_rad") < 0)
        return NULL;
    int due = PyObject_IsTrue(args[2]);
    if (due < 0)
        return NULL;
    Py_buffer vb[SO_N];
    void *o[SO_N];
    if (smith_get_outs(self, vb, o) < 0)
        return NULL;
    smith_step_core(self, r, y, due, o);
    for (int k = 0; k < SO_N; k++)
        PyBuffer_Release(&vb[k]);
    Py_INCREF(self->out[SO_CMD]);
    return self->out[SO_CMD];
}

/* reset(alpha): everything at rest at alpha (SmithPredictor.reset) */
static PyObject *Smith_reset(SmithObject *self, PyObject *arg)
{
    if (!smith_ready(self))
        return NULL;
    Py_ssize_t n = self->n;
    double *a = self->r;
    if (read_channels(arg, a, n, "alpha_rad") < 0)
        return NULL;
    Py_buffer vb[SO_N];
    void *o[SO_N];
    if (smith_get_outs(self, vb, o) < 0)
        return NULL;
    double lo = self->lo, hi = self->hi, a0 = self->a0, b0 = self->b0, a1 = self->a1,
           b1 = self->b1;
    double c2 = self->bb2 - self->ba2; /* Butterworth2.reset: steady state on the value */
    double c1 = self->bb1 - self->ba1 + c2;
    for (Py_ssize_t c = 0; c < n; c++) {
        double v = a[c];
        v = lo > v ? lo : v; /* min(max(v, lo), hi) */
        v = hi < v ? hi : v;
        double u = v * a0 / b0;
        double x2 = v * (a1 - b1 * a0 / b0);
        self->xm1[c] = self->xd1[c] = v;
        self->xm2[c] = self->xd2[c] = x2;
        for (Py_ssize_t k = 0; k < self->L; k++)
            self->hist[k * n + c] = u;
        self->u[c] = self->ii[c] = self->v[c] = u;
        self->dd[c] = self->e[c] = 0.0;
        self->yprev[c] = v;
        self->rsat[c] = 0;
        self->z1[c] = self->z1[n + c] = c1 * v;
        self->z2[c] = self->z2[n + c] = c2 * v;
        ((double *)o[SO_CMD])[c] = u;
        ((double *)o[SO_PRED])[c] = v;
        ((double *)o[SO_MISM])[c] = 0.0;
        ((unsigned char *)o[SO_SAT])[c] = 0;
        ((unsigned char *)o[SO_RSAT])[c] = 0;
    }
    self->head = 0;
    for (int k = 0; k < SO_N; k++)
        PyBuffer_Release(&vb[k]);
    Py_RETURN_NONE;
}

/* set_gains(kp, ki, kd, tf_s): at a tick boundary, bumplessly (SmithPredictor.set_gains) */
static PyObject *Smith_set_gains(SmithObject *self, PyObject *args)
{
    double kp, ki, kd, tf;
    if (!PyArg_ParseTuple(args, "dddd", &kp, &ki, &kd, &tf) || !smith_ready(self))
        return NULL;
    double scale = self->kd > 0.0 ? kd / self->kd : 0.0;
    for (Py_ssize_t i = 0; i < self->n; i++) {
        double d_new = self->dd[i] * scale;
        self->ii[i] = self->v[i] - kp * self->e[i] - d_new;
        self->dd[i] = d_new;
    }
    self->kp = kp, self->ki = ki, self->kd = kd, self->tf = tf;
    Py_RETURN_NONE;
}

static PyObject *smith_list(const double *v, Py_ssize_t n)
{
    PyObject *l = PyList_New(n);
    if (!l)
        return NULL;
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *f = PyFloat_FromDouble(v[i]);
        if (!f) {
            Py_DECREF(l);
            return NULL;
        }
        PyList_SET_ITEM(l, i, f);
    }
    return l;
}

/* delayed_model_alpha() -> y_d as a list of floats */
static PyObject *Smith_delayed(SmithObject *self, PyObject *unused)
{
    if (!smith_ready(self))
        return NULL;
    return smith_list(self->xd1, self->n);
}

/* state() -> (xm1, xm2, xd1, xd2, hist, head, u, i, d, yfb_prev, e, v, rsat, z1, z2):
 * the Python class's state lists (hist: L lists of n, the ring; z1, z2: B2's, 2n) */
static PyObject *Smith_state(SmithObject *self, PyObject *unused)
{
    if (!smith_ready(self))
        return NULL;
    Py_ssize_t n = self->n;
    PyObject *hist = PyList_New(self->L), *rs = PyList_New(n);
    if (!hist || !rs)
        goto fail;
    for (Py_ssize_t k = 0; k < self->L; k++) {
        PyObject *row = smith_list(self->hist + k * n, n);
        if (!row)
            goto fail;
        PyList_SET_ITEM(hist, k, row);
    }
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *s = PyLong_FromLong(self->rsat[i]);
        if (!s)
            goto fail;
        PyList_SET_ITEM(rs, i, s);
    }
    return Py_BuildValue("(NNNNNnNNNNNNNNN)", smith_list(self->xm1, n), smith_list(self->xm2, n),
                         smith_list(self->xd1, n), smith_list(self->xd2, n), hist, self->head,
                         smith_list(self->u, n), smith_list(self->ii, n),
                         smith_list(self->dd, n), smith_list(self->yprev, n),
                         smith_list(self->e, n), smith_list(self->v, n), rs,
                         smith_list(self->z1, 2 * n), smith_list(self->z2, 2 * n));
fail:
    Py_XDECREF(hist);
    Py_XDECREF(rs);
    return NULL;
}

/* set_state(state): the inverse of state(); checked whole before anything is changed */
static PyObject *Smith_set_state(SmithObject *self, PyObject *arg)
{
    if (!smith_ready(self))
        return NULL;
    Py_ssize_t n = self->n, L = self->L;
    PyObject *st = PySequence_Fast(arg, "state: a sequence of 15 items");
    if (!st)
        return NULL;
    if (PySequence_Fast_GET_SIZE(st) != 15) {
        Py_DECREF(st);
        PyErr_SetString(PyExc_ValueError, "state: need 15 items (see Smith.state)");
        return NULL;
    }
    PyObject **it = PySequence_Fast_ITEMS(st);
    size_t nd = (size_t)n * 10 + (size_t)(4 * n) + (size_t)L * (size_t)n;
    double *tmp = PyMem_Malloc(nd * sizeof(double) + (size_t)n * sizeof(long) + 8);
    if (!tmp) {
        Py_DECREF(st);
        return PyErr_NoMemory();
    }
    long *rs = (long *)(tmp + nd);
    /* items 0-3, 6-11: n floats; 13, 14: 2n floats; 4: L rows of n; 5: head; 12: n ints */
    static const int fl[10] = {0, 1, 2, 3, 6, 7, 8, 9, 10, 11};
    static const char *const names[15] = {"xm1", "xm2", "xd1", "xd2", "hist", "head", "u",
                                          "i", "d", "yfb_prev", "e", "v", "rsat", "z1", "z2"};
    double *p = tmp;
    Py_ssize_t head = 0;
    int ok = 1;
    for (int k = 0; k < 10 && ok; k++, p += n)
        ok = read_channels(it[fl[k]], p, n, names[fl[k]]) == 0;
    if (ok)
        ok = read_channels(it[13], p, 2 * n, "z1") == 0 &&
             read_channels(it[14], p + 2 * n, 2 * n, "z2") == 0;
    double *hist = p + 4 * n;
    if (ok) {
        PyObject *rows = PySequence_Fast(it[4], "hist: a sequence of rows");
        ok = rows != NULL;
        if (ok && PySequence_Fast_GET_SIZE(rows) != L) {
            PyErr_Format(PyExc_ValueError, "hist: need %zd rows", L);
            ok = 0;
        }
        for (Py_ssize_t k = 0; ok && k < L; k++)
            ok = read_channels(PySequence_Fast_GET_ITEM(rows, k), hist + k * n, n, "hist") == 0;
        Py_XDECREF(rows);
    }
    if (ok) {
        head = PyNumber_AsSsize_t(it[5], PyExc_OverflowError);
        ok = !(head == -1 && PyErr_Occurred());
        if (ok && (head < 0 || head >= L)) {
            PyErr_Format(PyExc_ValueError, "head=%zd must be in 0..%zd", head, L - 1);
            ok = 0;
        }
    }
    if (ok) {
        PyObject *r = PySequence_Fast(it[12], "rsat: a sequence of ints");
        ok = r != NULL;
        if (ok && PySequence_Fast_GET_SIZE(r) != n) {
            PyErr_Format(PyExc_ValueError, "rsat: expected %zd channels", n);
            ok = 0;
        }
        for (Py_ssize_t i = 0; ok && i < n; i++) {
            rs[i] = PyLong_AsLong(PySequence_Fast_GET_ITEM(r, i));
            ok = !(rs[i] == -1 && PyErr_Occurred());
            if (ok && (rs[i] < -1 || rs[i] > 1)) {
                PyErr_SetString(PyExc_ValueError, "rsat: values in -1, 0, 1");
                ok = 0;
            }
        }
        Py_XDECREF(r);
    }
    Py_DECREF(st);
    if (!ok) {
        PyMem_Free(tmp);
        return NULL;
    }
    double *dst[10] = {self->xm1, self->xm2, self->xd1, self->xd2, self->u,
                       self->ii,  self->dd,  self->yprev, self->e, self->v};
    p = tmp;
    for (int k = 0; k < 10; k++, p += n)
        memcpy(dst[k], p, (size_t)n * sizeof(double));
    memcpy(self->z1, p, (size_t)(2 * n) * sizeof(double));
    memcpy(self->z2, p + 2 * n, (size_t)(2 * n) * sizeof(double));
    memcpy(self->hist, hist, (size_t)(L * n) * sizeof(double));
    for (Py_ssize_t i = 0; i < n; i++)
        self->rsat[i] = (int)rs[i];
    self->head = head;
    PyMem_Free(tmp);
    Py_RETURN_NONE;
}

static PyMethodDef Smith_methods[] = {
    {"step", (PyCFunction)(void (*)(void))Smith_step, METH_FASTCALL,
     "step(alpha_ref, alpha_meas, servo_sample_due) -> alpha_cmd_rad (SmithPredictor.step)."},
    {"reset", (PyCFunction)Smith_reset, METH_O, "reset(alpha): at rest at alpha."},
    {"set_gains", (PyCFunction)Smith_set_gains, METH_VARARGS,
     "set_gains(kp, ki, kd, tf_s): bumpless gain swap."},
    {"delayed_model_alpha", (PyCFunction)Smith_delayed, METH_NOARGS,
     "delayed_model_alpha() -> y_d (list of floats)."},
    {"state", (PyCFunction)Smith_state, METH_NOARGS,
     "state() -> (xm1, xm2, xd1, xd2, hist, head, u, i, d, yfb_prev, e, v, rsat, z1, z2)."},
    {"set_state", (PyCFunction)Smith_set_state, METH_O, "set_state(state): inverse of state()."},
    {NULL, NULL, 0, NULL},
};

static PyTypeObject SmithType = {
    PyVarObject_HEAD_INIT(NULL, 0).tp_name = "holofc._native.Smith",
    .tp_basicsize = sizeof(SmithObject),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "Smith(n_channels, delay_steps, n_sub, consts, gains, outputs): the Smith "
              "predictor with outer PID of the tilt servos (SmithPredictor).",
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)Smith_init,
    .tp_dealloc = (destructor)Smith_dealloc,
    .tp_methods = Smith_methods,
};
