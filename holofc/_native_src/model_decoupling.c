/* holofc/_native_src/model_decoupling.c: the decoupling map (14)-(15), (24)
 * (mirrors holofc/model/decoupling.py; included by module.c, one translation unit).
 * Plain C on the map's constants (DecModel) and double arrays; its Python type,
 * holofc._native.Decoupling, is in bind_model.c. */

/* ---------------------------------------------------------------------- Decoupling */

typedef struct {
    int n;
    double z0[MAXR][3], y0[MAXR][3], oz0[MAXR][3], oy0[MAXR][3], sigma[MAXR];
    double c3, c2, c1, d3, d2, d1;
    double ix, iy, iz, inv_m, gW[3];
} DecModel;

/* update(alpha, w, R_WB, omega_B, out): Decoupling.update.  out (flat float64):
 * A (6 x 2n, row-major) | b (6) | p_ddot_W (3) | omega_dot_B (3) | F_B (3) | tau_B (3). */
static void dec_update_core(const DecModel *D, const double *alpha, const double *w,
                            const double *R, const double *om, double *o)
{
    int n = D->n, m = 2 * n;
    double r00 = R[0], r01 = R[1], r02 = R[2], r10 = R[3], r11 = R[4], r12 = R[5];
    double r20 = R[6], r21 = R[7], r22 = R[8];
    double c3 = D->c3, c2 = D->c2, c1 = D->c1, d3 = D->d3, d2 = D->d2,
           d1 = D->d1;
    double ix = D->ix, iy = D->iy, iz = D->iz;
    double im = D->inv_m;
    double *A0 = o, *A1 = o + m, *A2 = o + 2 * m, *A3 = o + 3 * m, *A4 = o + 4 * m,
           *A5 = o + 5 * m;
    double Fx = 0, Fy = 0, Fz = 0, Tx = 0, Ty = 0, Tz = 0;
    for (int i = 0; i < n; i++) {
        const double *z0 = D->z0[i], *y0 = D->y0[i], *oz0 = D->oz0[i],
                     *oy0 = D->oy0[i];
        double sg = D->sigma[i];
        double c = cos(alpha[i]), s = sin(alpha[i]);
        double wi = w[i];
        double a = fabs(wi);
        double sgn = wi >= 0.0 ? 1.0 : -1.0;
        double st = sg * sgn * ((c3 * a + c2) * a + c1) * a;  /* sigma t(w), (25) */
        double skf = sg * ((3.0 * c3 * a + 2.0 * c2) * a + c1); /* sigma k_f(w) */
        double d = sgn * ((d3 * a + d2) * a + d1) * a;        /* d(w), (26) */
        double km = (3.0 * d3 * a + 2.0 * d2) * a + d1;       /* k_m(w) */
        double zx = z0[0] * c + y0[0] * s;
        double zy = z0[1] * c + y0[1] * s;
        double zz = z0[2] * c + y0[2] * s;
        double dzx = y0[0] * c - z0[0] * s;
        double dzy = y0[1] * c - z0[1] * s;
        double dzz = y0[2] * c - z0[2] * s;
        double ozx = oz0[0] * c + oy0[0] * s;
        double ozy = oz0[1] * c + oy0[1] * s;
        double ozz = oz0[2] * c + oy0[2] * s;
        double odx = oy0[0] * c - oz0[0] * s;
        double ody = oy0[1] * c - oz0[1] * s;
        double odz = oy0[2] * c - oz0[2] * s;
        Fx += st * zx;
        Fy += st * zy;
        Fz += st * zz;
        Tx += st * ozx - d * zx;
        Ty += st * ozy - d * zy;
        Tz += st * ozz - d * zz;
        double ux = zx * skf * im, uy = zy * skf * im, uz = zz * skf * im;
        A0[i] = r00 * ux + r01 * uy + r02 * uz;
        A1[i] = r10 * ux + r11 * uy + r12 * uz;
        A2[i] = r20 * ux + r21 * uy + r22 * uz;
        A3[i] = ix * (ozx * skf - zx * km);
        A4[i] = iy * (ozy * skf - zy * km);
        A5[i] = iz * (ozz * skf - zz * km);
        ux = dzx * st * im, uy = dzy * st * im, uz = dzz * st * im;
        int j = n + i;
        A0[j] = r00 * ux + r01 * uy + r02 * uz;
        A1[j] = r10 * ux + r11 * uy + r12 * uz;
        A2[j] = r20 * ux + r21 * uy + r22 * uz;
        A3[j] = ix * (odx * st - dzx * d);
        A4[j] = iy * (ody * st - dzy * d);
        A5[j] = iz * (odz * st - dzz * d);
    }
    double wx = om[0], wy = om[1], wz = om[2];
    double cx = wy * Fz - wz * Fy, cy = wz * Fx - wx * Fz, cz = wx * Fy - wy * Fx;
    double *b = o + 6 * m, *pdd = b + 6, *od = pdd + 3, *F = od + 3, *T = F + 3;
    b[0] = (r00 * cx + r01 * cy + r02 * cz) * im;
    b[1] = (r10 * cx + r11 * cy + r12 * cz) * im;
    b[2] = (r20 * cx + r21 * cy + r22 * cz) * im;
    b[3] = b[4] = b[5] = 0.0;
    pdd[0] = D->gW[0] + (r00 * Fx + r01 * Fy + r02 * Fz) * im;
    pdd[1] = D->gW[1] + (r10 * Fx + r11 * Fy + r12 * Fz) * im;
    pdd[2] = D->gW[2] + (r20 * Fx + r21 * Fy + r22 * Fz) * im;
    od[0] = ix * Tx, od[1] = iy * Ty, od[2] = iz * Tz;
    F[0] = Fx, F[1] = Fy, F[2] = Fz;
    T[0] = Tx, T[1] = Ty, T[2] = Tz;
}
