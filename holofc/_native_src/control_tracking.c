/* holofc/_native_src/control_tracking.c: the weighted A^+ solve of (16), (23) and the tracking law (16)-(20)
 * (mirrors holofc/control/tracking.py; included by module.c, one translation unit).
 * Plain C on LawModel and double arrays; the Python types (weighted_solve, Law) are in
 * bind_control.c. */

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

/* The law's constants (Law's input and output sides; bind_control.c says what the
 * compiled part of TrackingController.step is). */
typedef struct {
    const DecModel *dec; /* the decoupling map's constants (owned by the Law object's) */
    int n;
    double S[2 * MAXR], s_inv_w;
    double K[18], k_H; /* K_p1, K_p2, K_p3, K_w1, K_w2, K_w3 (3 each), k_H */
    double w_rest, k_h1, k_h2, gamma1, gamma2, x_floor;
    /* the output side (control): spin signs, spin-square range, tilt-rate maximum,
     * clip (1) or only flag (0, the ideal runs) */
    double sigma[MAXR], w_min, w_max, tr_max;
    int clip, has_limits;
} LawModel;

static long law_inputs_core(const LawModel *self, const double *alpha, const double *w,
                            const double *R, const double *om, double *dec, const double *pd,
                            const double *vd, const double *ad, const double *jd,
                            const double *Rd, const double *oD, const double *odD,
                            const double *oddD, const double *p, const double *v, double *nu_b,
                            double *zb, double *u, double *e_p, double *e_R)
{
    int n = self->n, m = 2 * n;
    dec_update_core(self->dec, alpha, w, R, om, dec);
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

static double law_H(const LawModel *self, const double *w)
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

static int law_output_core(const LawModel *self, const double *w_in, const double *u,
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
