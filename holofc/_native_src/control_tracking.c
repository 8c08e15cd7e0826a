/* holofc/_native_src/control_tracking.c: the weighted A^+ solve of (16), (23) and the tracking law (16)-(20)
 * (mirrors holofc/control/tracking.py; included by module.c, one translation unit). */

/* ------------------------------------------------------------------ weighted_solve */

/* weighted_solve(A, S, nu_minus_b, zb, u_out) -> info
 *
 * (16) with the weighting S (TrackingController._solve_qr, the same steps in numpy):
 * M = A S (6 x m), u = S (zb + M^+ (nu - b - M zb)) = S (M^+ (nu - b) + (I - M^+ M) zb),
 * the minimum-norm solution through a Householder QR of M^T = Q R: M^+ r = Q R^-T r.
 * QR, not Cholesky of M M^T, because M M^T squares the condition number (~3e6 for the
 * paper's unweighted inverse).  info = 0: solved into u_out; info = j + 1 when
 * |R_jj| < 1e-10 max|R_kk| (A lost rank, e.g. a propeller at w = 0): u_out untouched,
 * the caller falls back to the least-squares inverse and flags it. */
/* M = A S, r = nu - b - M zb, u = S (zb + M^+ r); returns info (see weighted_solve). */
static long weighted_solve_core(const double *A, int m, const double *S, const double *nu_b,
                                const double *zb, double *u)
{
    double Bt[2 * MAXR][6]; /* M^T, overwritten by the reflectors and R */
    double r[6];
    for (int i = 0; i < 6; i++) {
        double acc = 0.0;
        for (int c = 0; c < m; c++) {
            double v = A[i * m + c] * S[c];
            Bt[c][i] = v;
            acc += v * zb[c];
        }
        r[i] = nu_b[i] - acc;
    }
    /* Householder QR of Bt (m x 6): reflector j is I - 2 v_j v_j^T on rows j..m-1 */
    double V[6][2 * MAXR], Rd[6];
    for (int j = 0; j < 6; j++) {
        double nrm = 0.0;
        for (int i = j; i < m; i++)
            nrm += Bt[i][j] * Bt[i][j];
        nrm = sqrt(nrm);
        double alpha = Bt[j][j] > 0.0 ? -nrm : nrm;
        double vn = 0.0;
        for (int i = j; i < m; i++) {
            V[j][i] = Bt[i][j] - (i == j ? alpha : 0.0);
            vn += V[j][i] * V[j][i];
        }
        vn = sqrt(vn);
        if (vn > 0.0)
            for (int i = j; i < m; i++)
                V[j][i] /= vn;
        for (int c = j; c < 6; c++) {
            double dot = 0.0;
            for (int i = j; i < m; i++)
                dot += V[j][i] * Bt[i][c];
            for (int i = j; i < m; i++)
                Bt[i][c] -= 2.0 * V[j][i] * dot;
        }
        Rd[j] = Bt[j][j];
    }
    double rmax = 0.0;
    for (int j = 0; j < 6; j++)
        rmax = fmax(rmax, fabs(Rd[j]));
    for (int j = 0; j < 6; j++)
        if (!(fabs(Rd[j]) >= 1e-10 * rmax))
            return j + 1;
    /* R^T y = r (forward substitution; R is the upper triangle of Bt) */
    double z[2 * MAXR];
    for (int i = 0; i < 6; i++) {
        double e = r[i];
        for (int k = 0; k < i; k++)
            e -= Bt[k][i] * z[k];
        z[i] = e / Bt[i][i];
    }
    for (int i = 6; i < m; i++)
        z[i] = 0.0;
    /* Q [y; 0] = H_0 ... H_5 [y; 0] */
    for (int j = 5; j >= 0; j--) {
        double dot = 0.0;
        for (int i = j; i < m; i++)
            dot += V[j][i] * z[i];
        for (int i = j; i < m; i++)
            z[i] -= 2.0 * V[j][i] * dot;
    }
    for (int c = 0; c < m; c++)
        u[c] = (z[c] + zb[c]) * S[c];
    return 0;
}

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
    DecObject *dec;
    int n;
    double S[2 * MAXR], s_inv_w;
    double K[18], k_H; /* K_p1, K_p2, K_p3, K_w1, K_w2, K_w3 (3 each), k_H */
    double w_rest, k_h1, k_h2, gamma1, gamma2, x_floor;
    /* the output side (control): spin signs, spin-square range, tilt-rate maximum,
     * clip (1) or only flag (0, the ideal runs) */
    double sigma[MAXR], w_min, w_max, tr_max;
    int clip, has_limits;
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
    memcpy(self->K, k, sizeof(self->K));
    self->k_H = k[18];
    Py_RETURN_NONE;
}

static PyObject *Law_set_cost(LawObject *self, PyObject *args)
{
    double w_rest, k_h1, k_h2, g1, g2, xf;
    if (!PyArg_ParseTuple(args, "dddddd", &w_rest, &k_h1, &k_h2, &g1, &g2, &xf))
        return NULL;
    self->w_rest = w_rest, self->k_h1 = k_h1, self->k_h2 = k_h2;
    self->gamma1 = g1, self->gamma2 = g2, self->x_floor = xf;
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
    self->n = self->dec->m.n;
    if (read_doubles(S, self->S, 2 * self->n, "S") < 0)
        return -1;
    self->s_inv_w = s_inv_w;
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
static long law_inputs_core(const LawObject *self, const double *alpha, const double *w,
                            const double *R, const double *om, double *dec, const double *pd,
                            const double *vd, const double *ad, const double *jd,
                            const double *Rd, const double *oD, const double *odD,
                            const double *oddD, const double *p, const double *v, double *nu_b,
                            double *zb, double *u, double *e_p, double *e_R)
{
    int n = self->n, m = 2 * n;
    dec_update_core(&self->dec->m, alpha, w, R, om, dec);
    const double *A = dec, *b = dec + 6 * m, *pdd = b + 6, *od = pdd + 3;
    const double *Kp1 = self->K, *Kp2 = self->K + 3, *Kp3 = self->K + 6;
    const double *Kw1 = self->K + 9, *Kw2 = self->K + 12, *Kw3 = self->K + 15;
    double nu[6];
    /* (18): position, with p_dd from (24) */
    for (int i = 0; i < 3; i++) {
        e_p[i] = pd[i] - p[i];
        nu[i] = jd[i] + Kp1[i] * (ad[i] - pdd[i]) + Kp2[i] * (vd[i] - v[i]) + Kp3[i] * e_p[i];
    }
    /* (19)-(20): R_BD = R^T R_d; e_R; omega_d and its derivatives expressed in B */
    double E[3][3];
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++)
            E[i][j] = R[0 * 3 + i] * Rd[0 * 3 + j] + R[1 * 3 + i] * Rd[1 * 3 + j] +
                      R[2 * 3 + i] * Rd[2 * 3 + j];
    e_R[0] = 0.5 * (E[2][1] - E[1][2]);
    e_R[1] = 0.5 * (E[0][2] - E[2][0]);
    e_R[2] = 0.5 * (E[1][0] - E[0][1]);
    for (int i = 0; i < 3; i++) {
        double W0 = E[i][0] * oddD[0] + E[i][1] * oddD[1] + E[i][2] * oddD[2];
        double W1 = E[i][0] * odD[0] + E[i][1] * odD[1] + E[i][2] * odD[2];
        double W2 = E[i][0] * oD[0] + E[i][1] * oD[1] + E[i][2] * oD[2];
        nu[3 + i] = W0 + Kw1[i] * (W1 - od[i]) + Kw2[i] * (W2 - om[i]) + Kw3[i] * e_R[i];
    }
    /* (23): z = -k_H [grad H; 0] (NullspaceCost.grad), weighted: S^-1 z */
    for (int i = 0; i < n; i++) {
        double a = fabs(w[i]), g;
        if (a <= self->w_rest) {
            double x = self->gamma1 * a + self->gamma2;
            double t = tan(self->x_floor > x ? self->x_floor : x);
            g = self->k_h1 * 2.0 * t * (1.0 + t * t) * self->gamma1;
        } else {
            g = 2.0 * self->k_h2 * (a - self->w_rest);
        }
        zb[i] = -self->k_H * (w[i] >= 0 ? g : -g) * self->s_inv_w;
        zb[n + i] = 0.0;
    }
    for (int i = 0; i < 6; i++)
        nu_b[i] = nu[i] - b[i];
    double ut[2 * MAXR];
    long info = weighted_solve_core(A, m, self->S, nu_b, zb, ut);
    if (!info)
        memcpy(u, ut, (size_t)m * sizeof(double));
    return info;
}

/* step(alpha, w, R_WB, omega_B, dec_out, p_d, v_d, a_d, j_d, R_WD, omega_D, omega_dot_D,
 *      omega_ddot_D, p_W, v_W, nu_b_out, zb_out, u_out, e_p_out, e_R_out) -> info */
static PyObject *Law_step(LawObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (check_nargs(nargs, 20, "step") < 0)
        return NULL;
    int n = self->n, m = 2 * n;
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
    long info = law_inputs_core(self, alpha, w, R, om, o[0], pd, vd, ad, jd, Rd, oD, odD, oddD,
                                p, v, o[1], o[2], o[3], o[4], o[5]);
    return PyLong_FromLong(info);
}

static double law_H(const LawObject *self, const double *w)
{
    double H = 0.0;
    for (int i = 0; i < self->n; i++) {
        double a = fabs(w[i]);
        if (a <= self->w_rest) {
            double x = self->gamma1 * a + self->gamma2;
            double t = tan(self->x_floor > x ? self->x_floor : x);
            H += self->k_h1 * (t * t);
        } else {
            double d = a - self->w_rest;
            H += self->k_h2 * (d * d);
        }
    }
    return H;
}

static PyObject *Law_set_limits(LawObject *self, PyObject *args)
{
    PyObject *sigma;
    int clip;
    if (!PyArg_ParseTuple(args, "Odddp", &sigma, &self->w_min, &self->w_max, &self->tr_max,
                          &clip))
        return NULL;
    if (read_doubles(sigma, self->sigma, self->n, "sigma") < 0)
        return NULL;
    self->clip = clip;
    self->has_limits = 1;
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
static int law_output_core(const LawObject *self, const double *w_in, const double *u,
                           double dt, double *w_out, double *w_dot_out, double *w_alpha_out,
                           char *sp, char *tr, double *H)
{
    int n = self->n;
    double w[MAXR];
    memcpy(w, w_in, (size_t)n * sizeof(double));
    double w_dot[MAXR], w_alpha[MAXR];
    int sat = 0, finite = 1;
    for (int i = 0; i < 2 * n; i++)
        finite &= isfinite(u[i]) != 0;
    for (int i = 0; i < n; i++) {
        w_dot[i] = finite ? u[i] : 0.0;
        w_alpha[i] = finite ? u[n + i] : 0.0;
    }
    if (!finite)
        sat |= 16; /* SAT_NONFINITE */
    /* tilt-rate saturation (servo maximum speed, Sect. IV-A) */
    const double trm = self->tr_max;
    int any_tr = 0;
    for (int i = 0; i < n; i++) {
        double a = w_alpha[i];
        if (a > trm || a < -trm) {
            if (self->clip)
                w_alpha[i] = a > 0 ? trm : -trm;
            tr[i] = 1;
            any_tr = 1;
        } else {
            tr[i] = 0;
        }
    }
    if (any_tr)
        sat |= 4; /* SAT_TILT_RATE */
    /* dynamic extension: integrate w, keep each spin on its side and in range */
    int lo_any = 0, hi_any = 0;
    for (int i = 0; i < n; i++) {
        double sg = self->sigma[i];
        double mag = sg * (w[i] + w_dot[i] * dt);
        int flag = 0;
        if (mag < self->w_min) {
            lo_any = flag = 1;
            if (self->clip)
                mag = self->w_min;
        } else if (mag > self->w_max) {
            hi_any = flag = 1;
            if (self->clip)
                mag = self->w_max;
        }
        sp[i] = (char)flag;
        w_out[i] = sg * mag;
        if (flag && self->clip)
            w_dot[i] = (w_out[i] - w[i]) / dt;
    }
    if (lo_any)
        sat |= 1; /* SAT_SPIN_LOW */
    if (hi_any)
        sat |= 2; /* SAT_SPIN_HIGH */
    for (int i = 0; i < n; i++) {
        w_dot_out[i] = w_dot[i];
        w_alpha_out[i] = w_alpha[i];
    }
    *H = law_H(self, w_out);
    return sat;
}

static PyObject *Law_step(LawObject *self, PyObject *const *args, Py_ssize_t nargs);

static PyObject *Law_control(LawObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (check_nargs(nargs, 27, "control") < 0)
        return NULL;
    if (!self->has_limits) {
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
    int n = self->n;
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
    int sat = law_output_core(self, w, u, dt, o[0], o[1], o[2], o[3], o[4], &H);
    return Py_BuildValue("(lid)", 0L, sat, H);
}

/* H(w) = sum h(w_i) (21), NullspaceCost.H */
static PyObject *Law_H(LawObject *self, PyObject *arg)
{
    double w[MAXR];
    if (read_doubles(arg, w, self->n, "w") < 0)
        return NULL;
    return PyFloat_FromDouble(law_H(self, w));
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
