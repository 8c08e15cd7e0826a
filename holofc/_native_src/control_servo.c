/* holofc/_native_src/control_servo.c: the Smith predictor of the tilt servos
 * (mirrors holofc/control/servo.py; included by module.c, one translation unit).
 * Plain C on SmithState (constants, state and scratch; no PyObject); its Python type,
 * holofc._native.Smith, and the output buffers are in bind_control.c. */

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
} SmithState;

static void smith_sat_step(const SmithState *S, double x1, double x2, double u, double h,
                           int sat, double *o1, double *o2)
{
    double dx = (double)sat * S->rmax * h;
    double x2_dot = -S->a0 * (x1 + 0.5 * dx) + S->b0 * u;
    *o1 = x1 + dx;
    *o2 = x2_dot * (double)sat > 0.0 ? x2 : x2 + h * x2_dot;
}

static int smith_substeps(const SmithState *S, double x1, double x2, double ua, double ub,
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

static int smith_advance(const SmithState *S, double x1, double x2, double ua, double ub,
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

static void smith_step_core(SmithState *self, const double *r, const double *y, int due,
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
