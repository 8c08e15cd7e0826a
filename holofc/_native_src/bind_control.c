/* holofc/_native_src/bind_control.c: the Python type of the Smith predictor (binding
 * layer: construction from the class's constants and arrays, the outputs bound through
 * their buffers, state in and out as lists; the math is in control_servo.c), of the
 * tracking law and its solve (the math in control_tracking.c), and the typed-buffer
 * helpers the control types share. Included by module.c. */

/* ------------------------------------------------------------- weighted_solve, Law */

/* weighted_solve(A, S, nu_minus_b, zb, u_out) -> info
 *
 * (16) with the weighting S (TrackingController._solve_qr, the same steps in numpy):
 * M = A S (6 x m), u = S (zb + M^+ (nu - b - M zb)) = S (M^+ (nu - b) + (I - M^+ M) zb),
 * the minimum-norm solution through a Householder QR of M^T = Q R: M^+ r = Q R^-T r.
 * QR, not Cholesky of M M^T, because M M^T squares the condition number (~3e6 for the
 * paper's unweighted inverse).  info = 0: solved into u_out; info = j + 1 when
 * |R_jj| < 1e-10 max|R_kk| (A lost rank, e.g. a propeller at w = 0): u_out untouched,
 * the caller falls back to the least-squares inverse and flags it. */
static PyObject *weighted_solve(PyObject *mod, PyObject *const *args, Py_ssize_t nargs)
{
    if (check_nargs(nargs, 5, "weighted_solve") < 0)
        return NULL;
    Py_buffer va;
    if (PyObject_GetBuffer(args[0], &va, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | PyBUF_ND) < 0)
        return NULL;
    if (!is_f64(&va) || va.ndim != 2 || va.shape[0] != 6 || va.shape[1] < 6 ||
        va.shape[1] > 2 * MAXR) {
        PyBuffer_Release(&va);
        PyErr_SetString(PyExc_TypeError, "A: need a C-contiguous 6 x m float64 array, m >= 6");
        return NULL;
    }
    int m = (int)va.shape[1];
    double A[6 * 2 * MAXR], S[2 * MAXR], r[6], zb[2 * MAXR];
    memcpy(A, va.buf, (size_t)(6 * m) * sizeof(double));
    PyBuffer_Release(&va);
    if (read_doubles(args[1], S, m, "S") < 0 || read_doubles(args[2], r, 6, "nu_minus_b") < 0 ||
        read_doubles(args[3], zb, m, "zb") < 0)
        return NULL;
    Py_buffer vu;
    double *u = get_out(args[4], &vu, m, "u_out");
    if (!u)
        return NULL;
    double ut[2 * MAXR];
    long info = weighted_solve_core(A, m, S, r, zb, ut);
    if (!info)
        memcpy(u, ut, (size_t)m * sizeof(double));
    PyBuffer_Release(&vu);
    return PyLong_FromLong(info);
}

/* ----------------------------------------------------------------------------- Law */

/* The input side of TrackingController.step, (16)-(20) and (23): A, b and (24) for this
 * state, nu of (18) and (20) with e_R of (19), z of (23) from grad H (21)
 * (NullspaceCost.grad), and the weighted solve.  The saturation, the dynamic
 * extension and the counters stay in Python (tracking.py): they are cheap there and
 * are the part people change. */
typedef struct {
    PyObject_HEAD
    LawModel l;      /* the law's constants (plain C) */
    DecObject *dec;  /* owned: l.dec points into it */
    HeldBuf held[27]; /* control's (and step's) arguments, by position */
} LawObject;

static void *get_out_kind(PyObject *o, Py_buffer *v, Py_ssize_t n, char kind, const char *what);

static void Law_dealloc(LawObject *self)
{
    held_release_all(self->held, 27);
    Py_XDECREF(self->dec);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

static PyObject *Law_set_gains(LawObject *self, PyObject *arg)
{
    double k[19];
    if (read_doubles(arg, k, 19, "gains (K_p1..K_w3 flat, k_H)") < 0)
        return NULL;
    memcpy(self->l.K, k, sizeof(self->l.K));
    self->l.k_H = k[18];
    Py_RETURN_NONE;
}

static PyObject *Law_set_cost(LawObject *self, PyObject *args)
{
    double w_rest, k_h1, k_h2, g1, g2, xf;
    if (!PyArg_ParseTuple(args, "dddddd", &w_rest, &k_h1, &k_h2, &g1, &g2, &xf))
        return NULL;
    self->l.w_rest = w_rest, self->l.k_h1 = k_h1, self->l.k_h2 = k_h2;
    self->l.gamma1 = g1, self->l.gamma2 = g2, self->l.x_floor = xf;
    Py_RETURN_NONE;
}

static int Law_init(LawObject *self, PyObject *args, PyObject *kw)
{
    PyObject *dec, *S, *gains, *cost;
    double s_inv_w;
    if (!PyArg_ParseTuple(args, "O!OdOO", &DecType, &dec, &S, &s_inv_w, &gains, &cost))
        return -1;
    Py_INCREF(dec);
    Py_XSETREF(self->dec, (DecObject *)dec);
    self->l.dec = &self->dec->m;
    self->l.n = self->dec->m.n;
    if (read_doubles(S, self->l.S, 2 * self->l.n, "S") < 0)
        return -1;
    self->l.s_inv_w = s_inv_w;
    PyObject *r = Law_set_gains(self, gains);
    if (!r)
        return -1;
    Py_DECREF(r);
    r = Law_set_cost(self, cost);
    if (!r)
        return -1;
    Py_DECREF(r);
    return 0;
}

/* (16)-(20), (23) up to and with the solve (TrackingController._law_inputs, _solve_qr):
 * A, b, (24) into dec, nu - b, S^-1 z, u (when solved), e_P, e_R.  Returns the solver's
 * info (0: solved).  Shared by Law.step, Law.control and Stack.step. */
/* step(alpha, w, R_WB, omega_B, dec_out, p_d, v_d, a_d, j_d, R_WD, omega_D, omega_dot_D,
 *      omega_ddot_D, p_W, v_W, nu_b_out, zb_out, u_out, e_p_out, e_R_out) -> info */
static PyObject *Law_step(LawObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (check_nargs(nargs, 20, "step") < 0)
        return NULL;
    int n = self->l.n, m = 2 * n;
    double alpha[MAXR], w[MAXR], R[9], om[3];
    double pd[3], vd[3], ad[3], jd[3], Rd[9], oD[3], odD[3], oddD[3], p[3], v[3];
    HeldBuf *hb = self->held;
    if (held_read(&hb[0], args[0], alpha, n, "alpha") < 0 ||
        held_read(&hb[1], args[1], w, n, "w") < 0 ||
        held_read(&hb[2], args[2], R, 9, "R_WB") < 0 ||
        held_read(&hb[3], args[3], om, 3, "omega_B") < 0 ||
        held_read(&hb[5], args[5], pd, 3, "p_d") < 0 ||
        held_read(&hb[6], args[6], vd, 3, "v_d") < 0 ||
        held_read(&hb[7], args[7], ad, 3, "a_d") < 0 ||
        held_read(&hb[8], args[8], jd, 3, "j_d") < 0 ||
        held_read(&hb[9], args[9], Rd, 9, "R_WD") < 0 ||
        held_read(&hb[10], args[10], oD, 3, "omega_D") < 0 ||
        held_read(&hb[11], args[11], odD, 3, "omega_dot_D") < 0 ||
        held_read(&hb[12], args[12], oddD, 3, "omega_ddot_D") < 0 ||
        held_read(&hb[13], args[13], p, 3, "p_W") < 0 ||
        held_read(&hb[14], args[14], v, 3, "v_W") < 0)
        return NULL;
    const char *names[6] = {"dec_out", "nu_b_out", "zb_out", "u_out", "e_p_out", "e_R_out"};
    const int idx[6] = {4, 15, 16, 17, 18, 19};
    const Py_ssize_t need[6] = {6 * m + 18, 6, m, m, 3, 3};
    double *o[6];
    for (int i = 0; i < 6; i++)
        if (!(o[i] = held_get(&hb[idx[i]], args[idx[i]], need[i], 'w', names[i])))
            return NULL;
    long info = law_inputs_core(&self->l, alpha, w, R, om, o[0], pd, vd, ad, jd, Rd, oD, odD, oddD,
                                p, v, o[1], o[2], o[3], o[4], o[5]);
    return PyLong_FromLong(info);
}

static PyObject *Law_set_limits(LawObject *self, PyObject *args)
{
    PyObject *sigma;
    int clip;
    if (!PyArg_ParseTuple(args, "Odddp", &sigma, &self->l.w_min, &self->l.w_max, &self->l.tr_max,
                          &clip))
        return NULL;
    if (read_doubles(sigma, self->l.sigma, self->l.n, "sigma") < 0)
        return NULL;
    self->l.clip = clip;
    self->l.has_limits = 1;
    Py_RETURN_NONE;
}

/* control(<the 20 arguments of step>, w, dt, w_out, w_dot_out, w_alpha_out,
 *         spin_saturated_out, tilt_rate_saturated_out) -> (info, saturation bits, H)
 *
 * The whole of TrackingController.step in one call: step() (the input side and the
 * solve), then, when it solved (info 0), the output side as tracking.py writes it:
 * non-finite u zeroed and flagged, tilt rates clipped to the servo maximum, the dynamic
 * extension w + w_dot dt kept on its side and in [w_min, w_max] (w_dot made consistent
 * with a clipped w), the flags per propeller, H (21) at the new w.  info != 0 (A lost
 * rank): nothing written after step(); the caller takes its least-squares path. */
/* The output side of TrackingController.step on a solved u (control() below): u non-finite
 * -> zeroed and flagged, tilt rates clipped, the dynamic extension integrated and kept in
 * range; returns the SAT_* bits, H (21) at the new w into *H.  w is copied first: w_out
 * may be the same array (Stack.step keeps w in ControlOutput.w). */
static PyObject *Law_step(LawObject *self, PyObject *const *args, Py_ssize_t nargs);

static PyObject *Law_control(LawObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (check_nargs(nargs, 27, "control") < 0)
        return NULL;
    if (!self->l.has_limits) {
        PyErr_SetString(PyExc_RuntimeError, "control: set_limits() first");
        return NULL;
    }
    PyObject *r = Law_step(self, args, 20);
    if (!r)
        return NULL;
    long info = PyLong_AsLong(r);
    Py_DECREF(r);
    if (info != 0)
        return Py_BuildValue("(lid)", info, 0, 0.0);
    int n = self->l.n;
    double w[MAXR], u[2 * MAXR];
    if (held_read(&self->held[20], args[20], w, n, "w") < 0 ||
        held_read(&self->held[17], args[17], u, 2 * n, "u") < 0)
        return NULL;
    double dt = PyFloat_AsDouble(args[21]);
    if (dt == -1.0 && PyErr_Occurred())
        return NULL;
    void *o[5];
    const char kinds[5] = {'d', 'd', 'd', '?', '?'};
    const char *names[5] = {"w_out", "w_dot_out", "w_alpha_out", "spin_saturated_out",
                            "tilt_rate_saturated_out"};
    for (int i = 0; i < 5; i++)
        if (!(o[i] = held_get(&self->held[22 + i], args[22 + i], n, kinds[i], names[i])))
            return NULL;
    double H;
    int sat = law_output_core(&self->l, w, u, dt, o[0], o[1], o[2], o[3], o[4], &H);
    return Py_BuildValue("(lid)", 0L, sat, H);
}

/* H(w) = sum h(w_i) (21), NullspaceCost.H */
static PyObject *Law_H(LawObject *self, PyObject *arg)
{
    double w[MAXR];
    if (read_doubles(arg, w, self->l.n, "w") < 0)
        return NULL;
    return PyFloat_FromDouble(law_H(&self->l, w));
}

static PyMethodDef Law_methods[] = {
    {"set_gains", (PyCFunction)Law_set_gains, METH_O,
     "set_gains(19 floats: K_p1, K_p2, K_p3, K_w1, K_w2, K_w3 (3 each), k_H)."},
    {"set_cost", (PyCFunction)Law_set_cost, METH_VARARGS,
     "set_cost(w_rest, k_h1, k_h2, gamma1, gamma2, x_floor): H of (21)."},
    {"step", (PyCFunction)(void (*)(void))Law_step, METH_FASTCALL,
     "step(alpha, w, R_WB, omega_B, dec_out, p_d, v_d, a_d, j_d, R_WD, omega_D, omega_dot_D, "
     "omega_ddot_D, p_W, v_W, nu_b_out, zb_out, u_out, e_p_out, e_R_out) -> info."},
    {"H", (PyCFunction)Law_H, METH_O, "H(w): the null-space cost (21)."},
    {"set_limits", (PyCFunction)Law_set_limits, METH_VARARGS,
     "set_limits(sigma, w_min, w_max, tilt_rate_max, clip): the output side of control()."},
    {"control", (PyCFunction)(void (*)(void))Law_control, METH_FASTCALL,
     "control(<step's 20 arguments>, w, dt, w_out, w_dot_out, w_alpha_out, "
     "spin_saturated_out, tilt_rate_saturated_out) -> (info, saturation, H)."},
    {NULL, NULL, 0, NULL},
};

static PyTypeObject LawType = {
    PyVarObject_HEAD_INIT(NULL, 0).tp_name = "holofc._native.Law",
    .tp_basicsize = sizeof(LawObject),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "Law(decoupling, S, s_inv_w, gains, cost): the input side of (16)-(23).",
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)Law_init,
    .tp_dealloc = (destructor)Law_dealloc,
    .tp_methods = Law_methods,
};

/* --------------------------------------------------------------------------- Smith */

typedef struct {
    PyObject_HEAD
    SmithState s; /* the predictor's constants and state (plain C) */
    PyObject *out[SO_N]; /* the class's output arrays (written through their buffers) */
} SmithObject;

static void Smith_dealloc(SmithObject *self)
{
    PyMem_Free(self->s.mem);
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
    if (self->s.mem) { /* the state's memory stays where a running step() expects it */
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
    self->s.mem = mem;
    double *p = mem;
    double **per[] = {&self->s.xm1, &self->s.xm2, &self->s.xd1, &self->s.xd2, &self->s.u, &self->s.ii,
                      &self->s.dd, &self->s.yprev, &self->s.e, &self->s.v, &self->s.r, &self->s.y,
                      &self->s.mism};
    for (size_t k = 0; k < sizeof(per) / sizeof(per[0]); k++)
        *per[k] = p, p += n;
    self->s.z1 = p, p += 2 * n;
    self->s.z2 = p, p += 2 * n;
    self->s.x = p, p += 2 * n;
    self->s.filt = p, p += 2 * n;
    self->s.hist = p, p += L * n;
    self->s.rsat = (int *)p;
    self->s.sat = (unsigned char *)(self->s.rsat + n);
    for (int k = 0; k < SO_N; k++) {
        PyObject *o = PySequence_Fast_GET_ITEM(seq, k);
        Py_INCREF(o);
        Py_XSETREF(self->out[k], o);
    }
    Py_DECREF(seq);
    self->s.n = n, self->s.ds = ds, self->s.L = L, self->s.head = 0, self->s.n_sub = n_sub;
    self->s.dt = c[0], self->s.frac = c[1], self->s.h_sub = c[2], self->s.rmax = c[3];
    self->s.a1 = c[4], self->s.b1 = c[5], self->s.a0 = c[6], self->s.b0 = c[7];
    self->s.lo = c[8], self->s.hi = c[9];
    memcpy(self->s.phi, c + 10, sizeof(self->s.phi));
    memcpy(self->s.gam, c + 14, sizeof(self->s.gam));
    memcpy(self->s.g0, c + 16, sizeof(self->s.g0));
    memcpy(self->s.g1, c + 18, sizeof(self->s.g1));
    memcpy(self->s.phi_sub, c + 20, sizeof(self->s.phi_sub));
    memcpy(self->s.gam_sub, c + 24, sizeof(self->s.gam_sub));
    self->s.bb0 = c[26], self->s.bb1 = c[27], self->s.bb2 = c[28], self->s.ba1 = c[29], self->s.ba2 = c[30];
    self->s.kp = g[0], self->s.ki = g[1], self->s.kd = g[2], self->s.tf = g[3];
    return 0;
}

static int smith_ready(const SmithObject *self)
{
    if (!self->s.mem) {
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
        o[k] = get_out_kind(self->out[k], &vb[k], self->s.n, smith_out_kind[k],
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
/* _substeps: n_sub steps, each linear or saturated by its start rate; returns sat */
/* _advance: one model step, ua over [0, frac) and ub over [frac, dt); returns sat */
/* SmithPredictor.step on r (alpha_ref), y (alpha_meas) into the outputs o[SO_N];
 * shared by Smith.step and Stack.step */
/* step(alpha_ref, alpha_meas, servo_sample_due) -> alpha_cmd_rad (the bound array) */
static PyObject *Smith_step(SmithObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (check_nargs(nargs, 3, "step") < 0 || !smith_ready(self))
        return NULL;
    Py_ssize_t n = self->s.n;
    double *r = self->s.r, *y = self->s.y;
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
    smith_step_core(&self->s, r, y, due, o);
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
    Py_ssize_t n = self->s.n;
    double *a = self->s.r;
    if (read_channels(arg, a, n, "alpha_rad") < 0)
        return NULL;
    Py_buffer vb[SO_N];
    void *o[SO_N];
    if (smith_get_outs(self, vb, o) < 0)
        return NULL;
    double lo = self->s.lo, hi = self->s.hi, a0 = self->s.a0, b0 = self->s.b0, a1 = self->s.a1,
           b1 = self->s.b1;
    double c2 = self->s.bb2 - self->s.ba2; /* Butterworth2.reset: steady state on the value */
    double c1 = self->s.bb1 - self->s.ba1 + c2;
    for (Py_ssize_t c = 0; c < n; c++) {
        double v = a[c];
        v = lo > v ? lo : v; /* min(max(v, lo), hi) */
        v = hi < v ? hi : v;
        double u = v * a0 / b0;
        double x2 = v * (a1 - b1 * a0 / b0);
        self->s.xm1[c] = self->s.xd1[c] = v;
        self->s.xm2[c] = self->s.xd2[c] = x2;
        for (Py_ssize_t k = 0; k < self->s.L; k++)
            self->s.hist[k * n + c] = u;
        self->s.u[c] = self->s.ii[c] = self->s.v[c] = u;
        self->s.dd[c] = self->s.e[c] = 0.0;
        self->s.yprev[c] = v;
        self->s.rsat[c] = 0;
        self->s.z1[c] = self->s.z1[n + c] = c1 * v;
        self->s.z2[c] = self->s.z2[n + c] = c2 * v;
        ((double *)o[SO_CMD])[c] = u;
        ((double *)o[SO_PRED])[c] = v;
        ((double *)o[SO_MISM])[c] = 0.0;
        ((unsigned char *)o[SO_SAT])[c] = 0;
        ((unsigned char *)o[SO_RSAT])[c] = 0;
    }
    self->s.head = 0;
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
    double scale = self->s.kd > 0.0 ? kd / self->s.kd : 0.0;
    for (Py_ssize_t i = 0; i < self->s.n; i++) {
        double d_new = self->s.dd[i] * scale;
        self->s.ii[i] = self->s.v[i] - kp * self->s.e[i] - d_new;
        self->s.dd[i] = d_new;
    }
    self->s.kp = kp, self->s.ki = ki, self->s.kd = kd, self->s.tf = tf;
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
    return smith_list(self->s.xd1, self->s.n);
}

/* state() -> (xm1, xm2, xd1, xd2, hist, head, u, i, d, yfb_prev, e, v, rsat, z1, z2):
 * the Python class's state lists (hist: L lists of n, the ring; z1, z2: B2's, 2n) */
static PyObject *Smith_state(SmithObject *self, PyObject *unused)
{
    if (!smith_ready(self))
        return NULL;
    Py_ssize_t n = self->s.n;
    PyObject *hist = PyList_New(self->s.L), *rs = PyList_New(n);
    if (!hist || !rs)
        goto fail;
    for (Py_ssize_t k = 0; k < self->s.L; k++) {
        PyObject *row = smith_list(self->s.hist + k * n, n);
        if (!row)
            goto fail;
        PyList_SET_ITEM(hist, k, row);
    }
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *s = PyLong_FromLong(self->s.rsat[i]);
        if (!s)
            goto fail;
        PyList_SET_ITEM(rs, i, s);
    }
    return Py_BuildValue("(NNNNNnNNNNNNNNN)", smith_list(self->s.xm1, n), smith_list(self->s.xm2, n),
                         smith_list(self->s.xd1, n), smith_list(self->s.xd2, n), hist, self->s.head,
                         smith_list(self->s.u, n), smith_list(self->s.ii, n),
                         smith_list(self->s.dd, n), smith_list(self->s.yprev, n),
                         smith_list(self->s.e, n), smith_list(self->s.v, n), rs,
                         smith_list(self->s.z1, 2 * n), smith_list(self->s.z2, 2 * n));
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
    Py_ssize_t n = self->s.n, L = self->s.L;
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
    double *dst[10] = {self->s.xm1, self->s.xm2, self->s.xd1, self->s.xd2, self->s.u,
                       self->s.ii,  self->s.dd,  self->s.yprev, self->s.e, self->s.v};
    p = tmp;
    for (int k = 0; k < 10; k++, p += n)
        memcpy(dst[k], p, (size_t)n * sizeof(double));
    memcpy(self->s.z1, p, (size_t)(2 * n) * sizeof(double));
    memcpy(self->s.z2, p + 2 * n, (size_t)(2 * n) * sizeof(double));
    memcpy(self->s.hist, hist, (size_t)(L * n) * sizeof(double));
    for (Py_ssize_t i = 0; i < n; i++)
        self->s.rsat[i] = (int)rs[i];
    self->s.head = head;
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
