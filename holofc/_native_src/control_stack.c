/* holofc/_native_src/control_stack.c: the flight stack's step, its filter state and its log row
 * (mirrors holofc/control/stack.py; included by module.c, one translation unit). */

/* --------------------------------------------------------------------------- Stack */

/* FlightStack.step (holofc/control/stack.py) in one call: the estimate at the tick time
 * (PoseEstimator.fill: p extrapolated with v, R_WB exp([omega_B dt]x)), B2 on the measured
 * tilt angles (Butterworth2.step_floats), the measured spins' signed squares, the law
 * (16)-(23) with its output side (Law: law_inputs_core, law_output_core), (27)
 * (TiltIntegrator.step), the Smith predictor (smith_step_core) and the spins' signed
 * square roots.  The float operations are those of the Python forms in their order.
 *
 * State: what the Python objects keep as numpy arrays is read and written in place
 * through buffers bound once at construction (the arrays are preallocated and never
 * replaced: stack.py, tracking.py); (27)'s alpha_des is TiltIntegrator.alpha_des_rad
 * itself; the controller's w (the dynamic extension) is ControlOutput.w; B2's z1, z2 live
 * here (filter_state / set_filter_state carry them to and from Butterworth2 for pickles
 * and start()).  The Law and the Smith objects are the controller's and the predictor's
 * own, so that set_gains, a new cost and Smith.set_gains/reset act on this step too.  The
 * estimator's floats (_p, _v, _R, _w, t_mocap_s, _n_pose) are read from it every step:
 * on_mocap / on_gyro / seed replace them.  The Reference is the caller's: its 8 arrays
 * are looked up every step and their buffers rebound when an array is not the one bound
 * last (a new Reference per flight). */

enum { /* the bound arrays, in the order of Stack(...)'s `arrays` */
    SA_ALPHA_MEAS, SA_WBAR_MEAS,                          /* FlightStack (n) */
    SA_X_P, SA_X_V, SA_X_R, SA_X_OM, SA_X_ALPHA, SA_X_WMEAS, /* ControllerInput */
    SA_DEC, SA_NU_B, SA_ZB, SA_U,                         /* Decoupling._buf, the law's */
    SA_E_P, SA_E_R, SA_W, SA_W_DOT, SA_W_ALPHA, SA_SPIN_SAT, SA_TR_SAT, /* ControlOutput */
    SA_TILT_DES, SA_TILT_CLIPPED, SA_TILT_COUNT,          /* TiltIntegrator */
    SA_FILT_Y,                                            /* Butterworth2.y */
    SA_ALPHA_DES, SA_ALPHA_CMD, SA_WBAR_CMD,              /* StackOutput */
    SA_N
};
static const char *const stack_array_names[SA_N] = {
    "alpha_meas_rad", "wbar_meas_rad_s", "x.p_W", "x.v_W", "x.R_WB", "x.omega_B",
    "x.alpha_rad", "x.w_meas", "Decoupling._buf", "_nu_b", "_zb", "_u", "e_P_W", "e_R", "w",
    "w_dot", "w_alpha", "spin_saturated", "tilt_rate_saturated", "tilt.alpha_des_rad",
    "tilt.clipped", "tilt.clip_count", "alpha_filter.y", "alpha_des_rad", "alpha_cmd_rad",
    "wbar_cmd_rad_s"};
/* 'd' float64 (at least the length), '?' bool, 'q' int64 (1-d, exactly the length) */
static const char stack_array_kind[SA_N] = {'d', 'd', 'd', 'd', 'd', 'd', 'd', 'd', 'd', 'd',
                                            'd', 'd', 'd', 'd', 'd', 'd', 'd', '?', '?', 'd',
                                            '?', 'q', 'd', 'd', 'd', 'd'};

#define SR_N 8 /* the Reference's arrays */
static const char *const stack_ref_names[SR_N] = {
    "p_W", "v_W", "a_W", "j_W", "R_WD", "omega_D", "omega_dot_D", "omega_ddot_D"};
enum { SE_P, SE_V, SE_R, SE_W, SE_T, SE_N_POSE, SE_N }; /* the estimator's attributes */
static const char *const stack_est_names[SE_N] = {"_p", "_v", "_R", "_w", "t_mocap_s",
                                                  "_n_pose"};

typedef struct {
    PyObject_HEAD
    LawObject *law;
    SmithObject *smith; /* NULL: no Smith predictor (controller.smith_predictor off) */
    PyObject *est, *cout;
    int n, ok;
    double dt;                        /* control period [s] */
    double tilt_lo, tilt_hi;          /* end stops [rad] of (27) */
    int tilt_clip, meas_alpha, meas_spin_x, meas_spin_law;
    double bb0, bb1, bb2, ba1, ba2;   /* B2 on measured alpha: (b0, b1, b2), (1, a1, a2) */
    double bz1[MAXR], bz2[MAXR];      /* its state (Butterworth2._z1, _z2) */
    double sigma[MAXR];               /* spin signs */
    Py_buffer ab[SA_N], sb[SO_N];     /* held for the object's life */
    void *a[SA_N], *so[SO_N];
    int n_ab, n_sb;                   /* how many of ab, sb are held */
    HeldBuf ref_held[SR_N];           /* the Reference's arrays, held (see HeldBuf) */
    const double *rp[SR_N];
    double rcopy[SR_N][9];            /* a Reference array that is not a float64 buffer */
    PyObject *ref_str[SR_N], *est_str[SE_N], *str_H, *str_sat;
} StackObject;

static void stack_release(StackObject *self)
{
    for (int k = 0; k < self->n_ab; k++)
        PyBuffer_Release(&self->ab[k]);
    for (int k = 0; k < self->n_sb; k++)
        PyBuffer_Release(&self->sb[k]);
    self->n_ab = self->n_sb = 0;
    held_release_all(self->ref_held, SR_N);
}

static void Stack_dealloc(StackObject *self)
{
    stack_release(self);
    Py_XDECREF(self->law);
    Py_XDECREF(self->smith);
    Py_XDECREF(self->est);
    Py_XDECREF(self->cout);
    for (int k = 0; k < SR_N; k++)
        Py_XDECREF(self->ref_str[k]);
    for (int k = 0; k < SE_N; k++)
        Py_XDECREF(self->est_str[k]);
    Py_XDECREF(self->str_H);
    Py_XDECREF(self->str_sat);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

/* Bind one array: float64 C-contiguous of >= len values, or a 1-d bool / int64 of len. */
static void *stack_bind(PyObject *o, Py_buffer *v, Py_ssize_t len, char kind, const char *what)
{
    if (kind == 'd')
        return get_out(o, v, len, what);
    return get_out_kind(o, v, len, kind, what);
}

/* Stack(law, smith or None, estimator, control_output, arrays, consts, flags, sigma)
 *   arrays: the SA_N arrays above; consts: dt, tilt_min, tilt_max, B2 b0, b1, b2, a1, a2;
 *   flags: clip_to_end_stops, tilt_feedback measured, spin_feedback measured (stack's,
 *   controller's); sigma: n spin signs */
static int Stack_init(StackObject *self, PyObject *args, PyObject *kw)
{
    PyObject *law, *smith, *est, *cout, *arrays, *consts, *flags, *sigma;
    if (!PyArg_ParseTuple(args, "O!OOOOOOO", &LawType, &law, &smith, &est, &cout, &arrays,
                          &consts, &flags, &sigma))
        return -1;
    if (self->law) {
        PyErr_SetString(PyExc_RuntimeError, "Stack: already initialized");
        return -1;
    }
    if (smith != Py_None && !PyObject_TypeCheck(smith, &SmithType)) {
        PyErr_SetString(PyExc_TypeError, "Stack: smith must be a Smith or None");
        return -1;
    }
    LawObject *L = (LawObject *)law;
    if (!L->l.has_limits) {
        PyErr_SetString(PyExc_RuntimeError, "Stack: the law's set_limits() first");
        return -1;
    }
    int n = L->l.n;
    if (smith != Py_None && (((SmithObject *)smith)->s.n != n || !((SmithObject *)smith)->s.mem)) {
        PyErr_SetString(PyExc_ValueError, "Stack: the Smith predictor's channels != the law's");
        return -1;
    }
    double c[8], f[4];
    if (read_doubles(consts, c, 8, "consts") < 0 || read_doubles(flags, f, 4, "flags") < 0 ||
        read_doubles(sigma, self->sigma, n, "sigma") < 0)
        return -1;
    if (!(c[0] > 0.0) || !(c[1] < c[2])) {
        PyErr_SetString(PyExc_ValueError, "Stack: need dt > 0 and tilt_min < tilt_max");
        return -1;
    }
    PyObject *seq = PySequence_Fast(arrays, "arrays: a sequence");
    if (!seq)
        return -1;
    if (PySequence_Fast_GET_SIZE(seq) != SA_N) {
        Py_DECREF(seq);
        PyErr_Format(PyExc_ValueError, "arrays: need %d arrays", SA_N);
        return -1;
    }
    for (int k = 0; k < SA_N; k++) {
        Py_ssize_t len = k == SA_X_R ? 9 : k == SA_X_P || k == SA_X_V || k == SA_X_OM ||
                                                   k == SA_E_P || k == SA_E_R ? 3
                         : k == SA_DEC ? 12 * n + 18 : k == SA_NU_B ? 6
                         : k == SA_ZB || k == SA_U ? 2 * n : n;
        self->a[k] = stack_bind(PySequence_Fast_GET_ITEM(seq, k), &self->ab[k], len,
                                stack_array_kind[k], stack_array_names[k]);
        if (!self->a[k]) {
            Py_DECREF(seq);
            stack_release(self);
            return -1;
        }
        self->n_ab = k + 1;
    }
    Py_DECREF(seq);
    if (smith != Py_None) {
        SmithObject *S = (SmithObject *)smith;
        for (int k = 0; k < SO_N; k++) {
            self->so[k] = get_out_kind(S->out[k], &self->sb[k], n, smith_out_kind[k],
                                       smith_out_names[k]);
            if (!self->so[k]) {
                stack_release(self);
                return -1;
            }
            self->n_sb = k + 1;
        }
    }
    for (int k = 0; k < SR_N; k++)
        if (!(self->ref_str[k] = PyUnicode_InternFromString(stack_ref_names[k])))
            return -1;
    for (int k = 0; k < SE_N; k++)
        if (!(self->est_str[k] = PyUnicode_InternFromString(stack_est_names[k])))
            return -1;
    if (!(self->str_H = PyUnicode_InternFromString("H")) ||
        !(self->str_sat = PyUnicode_InternFromString("saturation")))
        return -1;
    self->n = n;
    self->dt = c[0], self->tilt_lo = c[1], self->tilt_hi = c[2];
    self->bb0 = c[3], self->bb1 = c[4], self->bb2 = c[5], self->ba1 = c[6], self->ba2 = c[7];
    self->tilt_clip = f[0] != 0.0, self->meas_alpha = f[1] != 0.0;
    self->meas_spin_x = f[2] != 0.0, self->meas_spin_law = f[3] != 0.0;
    memset(self->bz1, 0, sizeof(self->bz1));
    memset(self->bz2, 0, sizeof(self->bz2));
    Py_INCREF(law);
    self->law = L;
    if (smith != Py_None) {
        Py_INCREF(smith);
        self->smith = (SmithObject *)smith;
    }
    Py_INCREF(est);
    self->est = est;
    Py_INCREF(cout);
    self->cout = cout;
    self->ok = 1;
    return 0;
}

static int stack_ready(const StackObject *self)
{
    if (!self->ok) {
        PyErr_SetString(PyExc_RuntimeError, "Stack: not initialized");
        return 0;
    }
    return 1;
}

/* n floats of an attribute: a list of floats (the estimator's) directly, else any
 * sequence or float64 buffer */
static int stack_floats(PyObject *o, double *dst, Py_ssize_t n, const char *what)
{
    if (PyList_CheckExact(o) && PyList_GET_SIZE(o) == n) {
        Py_ssize_t i = 0;
        for (; i < n && PyFloat_CheckExact(PyList_GET_ITEM(o, i)); i++)
            dst[i] = PyFloat_AS_DOUBLE(PyList_GET_ITEM(o, i));
        if (i == n)
            return 0;
    }
    return read_doubles(o, dst, n, what);
}

/* n floats of attribute `name` of o (stack_floats' rules) */
static int attr_floats(PyObject *o, PyObject *name, double *dst, Py_ssize_t n,
                       const char *what)
{
    PyObject *v = attr_get(o, name);
    if (!v)
        return -1;
    int rc = stack_floats(v, dst, n, what);
    Py_DECREF(v);
    return rc;
}

/* The Reference's 8 arrays: the bound buffers where they are still the same objects */
static int stack_ref(StackObject *self, PyObject *ref)
{
    for (int k = 0; k < SR_N; k++) {
        PyObject *o = attr_get(ref, self->ref_str[k]);
        if (!o)
            return -1;
        Py_ssize_t len = k == 4 ? 9 : 3;
        const double *p = held_get(&self->ref_held[k], o, len, 'r', stack_ref_names[k]);
        if (!p) { /* not a float64 array: copied every step */
            if (read_doubles(o, self->rcopy[k], len, stack_ref_names[k]) < 0) {
                Py_DECREF(o);
                return -1;
            }
            p = self->rcopy[k];
        }
        self->rp[k] = p;
        Py_DECREF(o);
    }
    return 0;
}

/* PoseEstimator.fill: the estimate at t_s into x (p, v, R, omega) */
static int stack_fill(StackObject *self, double t_s)
{
    double p[3], v[3], R[9], w[3];
    PyObject *o[SE_N];
    int k = 0, rc = -1;
    for (; k < SE_N; k++)
        if (!(o[k] = attr_get(self->est, self->est_str[k])))
            goto done;
    double t_m = PyFloat_AsDouble(o[SE_T]);
    if (t_m == -1.0 && PyErr_Occurred())
        goto done;
    int has_pose = PyObject_IsTrue(o[SE_N_POSE]);
    if (has_pose < 0 || stack_floats(o[SE_P], p, 3, "_p") < 0 ||
        stack_floats(o[SE_V], v, 3, "_v") < 0 || stack_floats(o[SE_R], R, 9, "_R") < 0 ||
        stack_floats(o[SE_W], w, 3, "_w") < 0)
        goto done;
    double d = t_s - t_m;
    double dt = has_pose && d > 0.0 ? d : 0.0; /* max(0.0, t_s - t_mocap_s) */
    double *xp = self->a[SA_X_P], *xv = self->a[SA_X_V], *xR = self->a[SA_X_R];
    double *xw = self->a[SA_X_OM];
    for (int i = 0; i < 3; i++) {
        xp[i] = p[i] + v[i] * dt;
        xv[i] = v[i];
        xw[i] = w[i];
    }
    if (dt > 0.0) {
        /* exp_so3_rows: Rodrigues, I + a K + b K^2 with K = [omega_B dt]x */
        double x = w[0] * dt, y = w[1] * dt, z = w[2] * dt;
        double th2 = x * x + y * y + z * z, a, b;
        if (th2 < 1e-16) {
            a = 1.0 - th2 / 6.0, b = 0.5 - th2 / 24.0;
        } else {
            double th = sqrt(th2);
            a = sin(th) / th, b = (1.0 - cos(th)) / th2;
        }
        const double E[9] = {1.0 - b * (y * y + z * z), b * x * y - a * z, b * x * z + a * y,
                             b * x * y + a * z, 1.0 - b * (x * x + z * z), b * y * z - a * x,
                             b * x * z - a * y, b * y * z + a * x, 1.0 - b * (x * x + y * y)};
        for (int i = 0; i < 3; i++) /* mul33_rows(R, E) */
            for (int j = 0; j < 3; j++)
                xR[3 * i + j] = R[3 * i] * E[j] + R[3 * i + 1] * E[3 + j] + R[3 * i + 2] * E[6 + j];
    } else {
        memcpy(xR, R, sizeof(R));
    }
    rc = 0;
done:
    while (k-- > 0)
        Py_DECREF(o[k]);
    return rc;
}

/* After the law: (27), the Smith predictor, the signed square roots (the end of
 * FlightStack.step) */
static void stack_servo(StackObject *self, int due)
{
    int n = self->n;
    const double dt = self->dt, lo = self->tilt_lo, hi = self->tilt_hi;
    const double *w_alpha = self->a[SA_W_ALPHA], *w = self->a[SA_W];
    double *a = self->a[SA_TILT_DES]; /* alpha_des of (27), TiltIntegrator's state */
    unsigned char *clipped = self->a[SA_TILT_CLIPPED];
    int64_t *count = self->a[SA_TILT_COUNT];
    double *des = self->a[SA_ALPHA_DES], *cmd = self->a[SA_ALPHA_CMD];
    double *wbar = self->a[SA_WBAR_CMD];
    int any = 0;
    for (int i = 0; i < n; i++) { /* (27): alpha_des += w_alpha dt, clipped to the stops */
        double v = a[i] + w_alpha[i] * dt;
        int flag = 0;
        if (self->tilt_clip) {
            if (v > hi)
                v = hi, flag = 1;
            else if (v < lo)
                v = lo, flag = 1;
        }
        a[i] = v;
        clipped[i] = (unsigned char)flag;
        any |= flag;
    }
    for (int i = 0; i < n; i++) {
        if (any)
            count[i] += clipped[i];
        des[i] = a[i];
    }
    if (self->smith) {
        smith_step_core(&self->smith->s, a, self->a[SA_ALPHA_MEAS], due, self->so);
        memcpy(cmd, self->so[SO_CMD], (size_t)n * sizeof(double));
    } else {
        memcpy(cmd, a, (size_t)n * sizeof(double));
    }
    for (int i = 0; i < n; i++) /* the spins from their signed squares */
        wbar[i] = w[i] >= 0.0 ? sqrt(w[i]) : -sqrt(-w[i]);
}

/* step(t_s, ref, tilt_due) -> the saturation bits (>= 0), or -info when A lost rank:
 * then the law's input side is done and the caller takes tracking.py's least-squares
 * path and calls servo(tilt_due) */
static PyObject *Stack_step(StackObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (check_nargs(nargs, 3, "step") < 0 || !stack_ready(self))
        return NULL;
    double t_s = PyFloat_AsDouble(args[0]);
    if (t_s == -1.0 && PyErr_Occurred())
        return NULL;
    int due = PyObject_IsTrue(args[2]);
    if (due < 0 || stack_ref(self, args[1]) < 0 || stack_fill(self, t_s) < 0)
        return NULL;
    int n = self->n;
    void **a = self->a;
    const double *am = a[SA_ALPHA_MEAS], *wm = a[SA_WBAR_MEAS];
    double *fy = a[SA_FILT_Y], *xa = a[SA_X_ALPHA], *xwm = a[SA_X_WMEAS];
    /* B2 on the measured tilt angles (Sect. IV-C) */
    double b0 = self->bb0, b1 = self->bb1, b2 = self->bb2, a1 = self->ba1, a2 = self->ba2;
    for (int i = 0; i < n; i++) {
        double xi = am[i];
        double yi = b0 * xi + self->bz1[i];
        self->bz1[i] = b1 * xi - a1 * yi + self->bz2[i];
        self->bz2[i] = b2 * xi - a2 * yi;
        fy[i] = yi;
    }
    /* the angles A, b, (24) are evaluated at: filtered measured, or (27)'s alpha_des */
    memcpy(xa, self->meas_alpha ? fy : (double *)a[SA_TILT_DES], (size_t)n * sizeof(double));
    if (self->meas_spin_x) /* Sect. IV-A: the model at the measured spins */
        for (int i = 0; i < n; i++)
            xwm[i] = self->sigma[i] * wm[i] * wm[i];
    double *w = a[SA_W]; /* the dynamic extension's w (ControlOutput.w) */
    const double *const *rp = self->rp;
    long info = law_inputs_core(&self->law->l, xa, self->meas_spin_law ? xwm : w, a[SA_X_R],
                                a[SA_X_OM], a[SA_DEC], rp[0], rp[1], rp[2], rp[3], rp[4], rp[5],
                                rp[6], rp[7], a[SA_X_P], a[SA_X_V], a[SA_NU_B], a[SA_ZB],
                                a[SA_U], a[SA_E_P], a[SA_E_R]);
    if (info)
        return PyLong_FromLong(-info);
    double H;
    int sat = law_output_core(&self->law->l, w, a[SA_U], self->dt, w, a[SA_W_DOT], a[SA_W_ALPHA],
                              a[SA_SPIN_SAT], a[SA_TR_SAT], &H);
    PyObject *Ho = PyFloat_FromDouble(H), *so = PyLong_FromLong(sat);
    int bad = !Ho || !so || attr_set(self->cout, self->str_H, Ho) < 0 ||
              attr_set(self->cout, self->str_sat, so) < 0;
    Py_XDECREF(Ho);
    if (bad) {
        Py_XDECREF(so);
        return NULL;
    }
    stack_servo(self, due);
    return so;
}

/* servo(tilt_due): (27), the Smith predictor, the spins, after tracking.py's rank-loss path */
static PyObject *Stack_servo(StackObject *self, PyObject *arg)
{
    if (!stack_ready(self))
        return NULL;
    int due = PyObject_IsTrue(arg);
    if (due < 0)
        return NULL;
    stack_servo(self, due);
    Py_RETURN_NONE;
}

/* filter_state() -> (z1, z2): B2's state as Butterworth2 keeps it */
static PyObject *Stack_filter_state(StackObject *self, PyObject *unused)
{
    if (!stack_ready(self))
        return NULL;
    return Py_BuildValue("(NN)", smith_list(self->bz1, self->n), smith_list(self->bz2, self->n));
}

/* set_filter_state(z1, z2): from Butterworth2 (its reset, a pickle) */
static PyObject *Stack_set_filter_state(StackObject *self, PyObject *args)
{
    PyObject *z1, *z2;
    double t1[MAXR], t2[MAXR];
    if (!PyArg_ParseTuple(args, "OO", &z1, &z2) || !stack_ready(self))
        return NULL;
    if (read_channels(z1, t1, self->n, "z1") < 0 || read_channels(z2, t2, self->n, "z2") < 0)
        return NULL;
    memcpy(self->bz1, t1, sizeof(t1));
    memcpy(self->bz2, t2, sizeof(t2));
    Py_RETURN_NONE;
}

/* row(head, ref, cmd_alpha, cmd_wbar, tail) -> the flight log's row, FlightCore._row's
 * tuple (holofc/core/row.py, the readable form the tests hold this to): head's items,
 * 49 columns of the estimate, reference, errors, tilt and spin (logrow.GROUPS p .. saturation),
 * then tail's items.  ref None: a tick without a reference (the estimator's floats, NaN where
 * the reference would be).  The estimate is the step's input x (flying) or the estimator's
 * floats _p, _v, _R, _w, which it writes with its arrays.  rpy as so3.rpy_from_rows. */
static PyObject *row_nan, *row_zero; /* the shared NaN and 0.0 of the idle columns */
static PyObject *str_rp, *str_rv, *str_rR, *str_rw;

static void row_rpy(const double *R, double *o)
{
    double v = -R[6];
    double m = v < 1.0 ? v : 1.0; /* min(1.0, v), Python's order (NaN -> 1.0) */
    m = m > -1.0 ? m : -1.0;      /* max(-1.0, m) */
    o[0] = atan2(R[7], R[8]);
    o[1] = asin(m);
    o[2] = atan2(R[3], R[0]);
}

static int row_put(PyObject *t, Py_ssize_t *k, const double *v, int n)
{
    for (int i = 0; i < n; i++) {
        PyObject *f = PyFloat_FromDouble(v[i]);
        if (!f)
            return -1;
        PyTuple_SET_ITEM(t, (*k)++, f);
    }
    return 0;
}

static void row_same(PyObject *t, Py_ssize_t *k, PyObject *o, int n)
{
    for (int i = 0; i < n; i++) {
        Py_INCREF(o);
        PyTuple_SET_ITEM(t, (*k)++, o);
    }
}

static PyObject *Stack_row(StackObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (check_nargs(nargs, 5, "row") < 0 || !stack_ready(self))
        return NULL;
    PyObject *head = args[0], *ref = args[1], *tail = args[4];
    if (!PyTuple_Check(head) || !PyTuple_Check(tail)) {
        PyErr_SetString(PyExc_TypeError, "row: head and tail must be tuples");
        return NULL;
    }
    if (self->n != 4) {
        PyErr_SetString(PyExc_ValueError, "row: the log has 4 rotors' columns");
        return NULL;
    }
    int flying = ref != Py_None;
    double ca[4], cw[4], om[3], est[18], rpy[3];
    if (stack_floats(args[2], ca, 4, "cmd_alpha") < 0 ||
        stack_floats(args[3], cw, 4, "cmd_wbar") < 0 || attr_floats(self->est, str_rw, om, 3, "_w") < 0)
        return NULL;
    PyObject *H = NULL, *sat = NULL;
    if (flying) {
        if (stack_ref(self, ref) < 0 || !(H = attr_get(self->cout, self->str_H)))
            return NULL;
        if (!(sat = attr_get(self->cout, self->str_sat))) {
            Py_DECREF(H);
            return NULL;
        }
    } else if (attr_floats(self->est, str_rp, est, 3, "_p") < 0 ||
               attr_floats(self->est, str_rv, est + 3, 3, "_v") < 0 ||
               attr_floats(self->est, str_rR, est + 6, 9, "_R") < 0) {
        return NULL;
    }
    Py_ssize_t nh = PyTuple_GET_SIZE(head), nt = PyTuple_GET_SIZE(tail), k = 0;
    PyObject *t = PyTuple_New(nh + 49 + nt);
    if (!t)
        goto fail;
    for (Py_ssize_t i = 0; i < nh; i++) {
        PyObject *o = PyTuple_GET_ITEM(head, i);
        Py_INCREF(o);
        PyTuple_SET_ITEM(t, k++, o);
    }
    void **a = self->a;
    if (flying) {
        const double *const *rp = self->rp;
        if (row_put(t, &k, a[SA_X_P], 3) < 0 || row_put(t, &k, a[SA_X_V], 3) < 0)
            goto fail;
        row_rpy(a[SA_X_R], rpy);
        if (row_put(t, &k, rpy, 3) < 0 || row_put(t, &k, om, 3) < 0 ||
            row_put(t, &k, rp[0], 3) < 0 || row_put(t, &k, rp[1], 3) < 0)
            goto fail;
        row_rpy(rp[4], rpy);
        if (row_put(t, &k, rpy, 3) < 0 || row_put(t, &k, a[SA_E_P], 3) < 0 ||
            row_put(t, &k, a[SA_E_R], 3) < 0 || row_put(t, &k, a[SA_ALPHA_MEAS], 4) < 0 ||
            row_put(t, &k, a[SA_ALPHA_DES], 4) < 0 || row_put(t, &k, ca, 4) < 0 ||
            row_put(t, &k, a[SA_WBAR_MEAS], 4) < 0 || row_put(t, &k, cw, 4) < 0)
            goto fail;
        PyTuple_SET_ITEM(t, k++, H);
        PyTuple_SET_ITEM(t, k++, sat);
        H = sat = NULL;
    } else {
        row_rpy(est + 6, rpy);
        if (row_put(t, &k, est, 6) < 0 || row_put(t, &k, rpy, 3) < 0 ||
            row_put(t, &k, om, 3) < 0)
            goto fail;
        row_same(t, &k, row_nan, 15);
        if (row_put(t, &k, a[SA_ALPHA_MEAS], 4) < 0)
            goto fail;
        row_same(t, &k, row_nan, 4);
        if (row_put(t, &k, ca, 4) < 0 || row_put(t, &k, a[SA_WBAR_MEAS], 4) < 0)
            goto fail;
        row_same(t, &k, row_zero, 4);
        row_same(t, &k, row_nan, 2);
    }
    for (Py_ssize_t i = 0; i < nt; i++) {
        PyObject *o = PyTuple_GET_ITEM(tail, i);
        Py_INCREF(o);
        PyTuple_SET_ITEM(t, k++, o);
    }
    return t;
fail:
    /* a tuple's unset items are NULL: its dealloc skips them */
    Py_XDECREF(t);
    Py_XDECREF(H);
    Py_XDECREF(sat);
    return NULL;
}

/* on_imu(t_s, alpha, wbar, omega_B): FlightStack.on_imu's arrays and the estimator's
 * on_gyro (omega_B[:] = omega_B, _w = its floats, t_gyro_s = t_s) in one call. */
static PyObject *str_omega_B, *str_t_gyro;

static PyObject *Stack_on_imu(StackObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (check_nargs(nargs, 4, "on_imu") < 0 || !stack_ready(self))
        return NULL;
    int n = self->n;
    double al[MAXR], wb[MAXR], om[3];
    if (stack_floats(args[1], al, n, "alpha_rad") < 0 ||
        stack_floats(args[2], wb, n, "wbar_abs_rad_s") < 0 ||
        stack_floats(args[3], om, 3, "omega_B_rad_s") < 0)
        return NULL;
    if (!PyFloat_Check(args[0]) && !PyLong_Check(args[0])) {
        PyErr_SetString(PyExc_TypeError, "on_imu: t_s must be a number");
        return NULL;
    }
    PyObject *arr = attr_get(self->est, str_omega_B);
    if (!arr)
        return NULL;
    Py_buffer b;
    double *d = get_out(arr, &b, 3, "estimator.omega_B");
    Py_DECREF(arr);
    if (!d)
        return NULL;
    PyObject *wl = smith_list(om, 3);
    if (!wl) {
        PyBuffer_Release(&b);
        return NULL;
    }
    memcpy(d, om, sizeof(om));
    PyBuffer_Release(&b);
    int bad = attr_set(self->est, self->est_str[SE_W], wl) < 0 ||
              attr_set(self->est, str_t_gyro, args[0]) < 0;
    Py_DECREF(wl);
    if (bad)
        return NULL;
    memcpy(self->a[SA_ALPHA_MEAS], al, (size_t)n * sizeof(double));
    memcpy(self->a[SA_WBAR_MEAS], wb, (size_t)n * sizeof(double));
    Py_RETURN_NONE;
}

/* outputs() -> (wbar_cmd, alpha_cmd, finite, e_P_W, |e_P_W|, e_R): the step's commands
 * and errors as FlightCore._fly_tick reads them (lists of floats; finite: the commands'
 * sum, in numpy's order for 4 elements, is finite; the norm's sum in Python's order). */
static PyObject *Stack_outputs(StackObject *self, PyObject *unused)
{
    if (!stack_ready(self))
        return NULL;
    if (self->n != 4) {
        PyErr_SetString(PyExc_ValueError, "outputs: 4 rotors");
        return NULL;
    }
    const double *wc = self->a[SA_WBAR_CMD], *ac = self->a[SA_ALPHA_CMD];
    const double *e = self->a[SA_E_P], *eR = self->a[SA_E_R];
    double sw = 0.0 + wc[0] + wc[1] + wc[2] + wc[3], sa = 0.0 + ac[0] + ac[1] + ac[2] + ac[3];
    int finite = isfinite(sw + sa);
    double norm = sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2]);
    return tuple_of(6, (PyObject *[]){smith_list(wc, 4), smith_list(ac, 4),
                                       Py_NewRef(finite ? Py_True : Py_False),
                                       smith_list(e, 3), PyFloat_FromDouble(norm),
                                       smith_list(eR, 3)});
}

static PyObject *Stack_health(StackObject *self, PyObject *const *args, Py_ssize_t nargs);

static PyMethodDef Stack_methods[] = {
    {"step", (PyCFunction)(void (*)(void))Stack_step, METH_FASTCALL,
     "step(t_s, ref, tilt_due) -> saturation bits, or -info (A lost rank: servo() next)."},
    {"servo", (PyCFunction)Stack_servo, METH_O,
     "servo(tilt_due): (27), the Smith predictor and the spins from ControlOutput."},
    {"filter_state", (PyCFunction)Stack_filter_state, METH_NOARGS,
     "filter_state() -> (z1, z2) of B2 on the measured alpha."},
    {"set_filter_state", (PyCFunction)Stack_set_filter_state, METH_VARARGS,
     "set_filter_state(z1, z2)."},
    {"health", (PyCFunction)(void (*)(void))Stack_health, METH_FASTCALL,
     "health(core, t_ns, missed): FlightCore._update_health of this stack's core."},
    {"outputs", (PyCFunction)Stack_outputs, METH_NOARGS,
     "outputs() -> (wbar_cmd, alpha_cmd, finite, e_P_W, |e_P_W|, e_R) as lists / floats."},
    {"on_imu", (PyCFunction)(void (*)(void))Stack_on_imu, METH_FASTCALL,
     "on_imu(t_s, alpha, wbar, omega_B): FlightStack.on_imu in one call."},
    {"row", (PyCFunction)(void (*)(void))Stack_row, METH_FASTCALL,
     "row(head, ref, cmd_alpha, cmd_wbar, tail) -> the flight log's row (FlightCore._row)."},
    {NULL, NULL, 0, NULL},
};

static PyTypeObject StackType = {
    PyVarObject_HEAD_INIT(NULL, 0).tp_name = "holofc._native.Stack",
    .tp_basicsize = sizeof(StackObject),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "Stack(law, smith, estimator, control_output, arrays, consts, flags, sigma): "
              "FlightStack.step in one call.",
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)Stack_init,
    .tp_dealloc = (destructor)Stack_dealloc,
    .tp_methods = Stack_methods,
};
