/* holofc/_native_src/model_body.c: the vehicle model (1')-(5) and the plant's RK4 step
 * (mirrors holofc/model/dynamics.py, holofc/sim/plant/plant.py; included by module.c, one
 * translation unit). Plain C on the model's constants (BodyModel) and double arrays;
 * its Python type, holofc._native.Body, is in bind_model.c. */

/* ---------------------------------------------------------------------------- Body */

typedef struct {
    int n;
    /* per rotor: X_Pi, z0, y0, O x z0, O x y0 (B frame), sigma */
    double X[MAXR][3], z0[MAXR][3], y0[MAXR][3], oz0[MAXR][3], oy0[MAXR][3], sigma[MAXR];
    double Ixx, Iyy, Izz, IBx, IBy, IBz, inv_m, g;
    double c3, c2, c1, d3, d2, d1; /* thrust (25), drag (26) x drag_sign */
    /* realistic actuators (ServoDynamics, MotorLoop) */
    int has_servo, rate_limit, end_stops, hold_x2;
    double b1, b0, a1, a0, rate_max, alpha_min, alpha_max;
    int has_motor;
    double tau_up, tau_down, wbar_max, dir[MAXR];
} BodyModel;

static void solve_J(const BodyModel *B, const double Z[6], double bx, double by, double bz,
                    double x[3])
{
    double Ixx = B->Ixx, base = B->n * Ixx, k = B->Izz - Ixx;
    double a11 = B->IBx + base + k * Z[0];
    double a22 = B->IBy + base + k * Z[3];
    double a33 = B->IBz + base + k * Z[5];
    double a12 = k * Z[1], a13 = k * Z[2], a23 = k * Z[4];
    double c11 = a22 * a33 - a23 * a23;
    double c12 = a13 * a23 - a12 * a33;
    double c13 = a12 * a23 - a13 * a22;
    double c22 = a11 * a33 - a13 * a13;
    double c23 = a12 * a13 - a11 * a23;
    double c33 = a11 * a22 - a12 * a12;
    double inv_det = 1.0 / (a11 * c11 + a12 * c12 + a13 * c13);
    x[0] = (c11 * bx + c12 * by + c13 * bz) * inv_det;
    x[1] = (c12 * bx + c22 * by + c23 * bz) * inv_det;
    x[2] = (c13 * bx + c23 * by + c33 * bz) * inv_det;
}

static void body_rhs(const BodyModel *B, const double *y, const double *ad_in,
                     const double *add_in, const double *wbd_in, double *out)
{
    double qw = y[6], qx = y[7], qy = y[8], qz = y[9];
    double wx = y[10], wy = y[11], wz = y[12];
    double Ixx = B->Ixx, Iyy = B->Iyy, Izz = B->Izz;
    double c3 = B->c3, c2 = B->c2, c1 = B->c1, d3 = B->d3, d2 = B->d2, d1 = B->d1;
    double Fx = 0, Fy = 0, Fz = 0, Tx = 0, Ty = 0, Tz = 0;
    double Z[6] = {0, 0, 0, 0, 0, 0}; /* xx xy xz yy yz zz */
    for (int i = 0; i < B->n; i++) {
        const double *X = B->X[i], *z0 = B->z0[i], *y0 = B->y0[i];
        const double *oz = B->oz0[i], *oy = B->oy0[i];
        double a = y[13 + i], wb = y[17 + i], ad = ad_in[i];
        double c = cos(a), s = sin(a);
        double zx = z0[0] * c + y0[0] * s;
        double zy = z0[1] * c + y0[1] * s;
        double zz = z0[2] * c + y0[2] * s;
        double yx = z0[0] * s - y0[0] * c;
        double yy = z0[1] * s - y0[1] * c;
        double yz = z0[2] * s - y0[2] * c;
        double w_x = X[0] * wx + X[1] * wy + X[2] * wz;
        double w_y = yx * wx + yy * wy + yz * wz;
        double w_z = zx * wx + zy * wy + zz * wz;
        double Ox = w_x + ad;
        double wPz = w_z + wb;
        double hx = Ixx * Ox, hy = Iyy * w_y, hz = Izz * wPz;
        double aq = wPz * wPz;
        double tau_ext_z = -copysign(((d3 * aq + d2) * aq + d1) * aq, wPz);
        double r_x = Ixx * add_in[i] + (w_y * hz - w_z * hy);
        double r_y = Iyy * ad * w_z + (w_z * hx - Ox * hz);
        double r_z = Izz * (wbd_in[i] - ad * w_y) + (Ox * hy - w_y * hx) - tau_ext_z;
        double aw = wb * wb;
        double f = B->sigma[i] * copysign(((c3 * aw + c2) * aw + c1) * aw, wb);
        Tx += f * (oz[0] * c + oy[0] * s) - (X[0] * r_x + yx * r_y + zx * r_z);
        Ty += f * (oz[1] * c + oy[1] * s) - (X[1] * r_x + yy * r_y + zy * r_z);
        Tz += f * (oz[2] * c + oy[2] * s) - (X[2] * r_x + yz * r_y + zz * r_z);
        Fx += f * zx;
        Fy += f * zy;
        Fz += f * zz;
        Z[0] += zx * zx;
        Z[1] += zx * zy;
        Z[2] += zx * zz;
        Z[3] += zy * zy;
        Z[4] += zy * zz;
        Z[5] += zz * zz;
    }
    double IBx = B->IBx, IBy = B->IBy, IBz = B->IBz;
    Tx -= wy * IBz * wz - wz * IBy * wy;
    Ty -= wz * IBx * wx - wx * IBz * wz;
    Tz -= wx * IBy * wy - wy * IBx * wx;
    double dw[3];
    solve_J(B, Z, Tx, Ty, Tz, dw);
    double Rq[9];
    quat_rows(qw, qx, qy, qz, Rq);
    double r00 = Rq[0], r01 = Rq[1], r02 = Rq[2], r10 = Rq[3], r11 = Rq[4], r12 = Rq[5];
    double r20 = Rq[6], r21 = Rq[7], r22 = Rq[8];
    double im = B->inv_m;
    out[0] = y[3];
    out[1] = y[4];
    out[2] = y[5];
    out[3] = (r00 * Fx + r01 * Fy + r02 * Fz) * im;
    out[4] = (r10 * Fx + r11 * Fy + r12 * Fz) * im;
    out[5] = (r20 * Fx + r21 * Fy + r22 * Fz) * im - B->g;
    out[6] = -0.5 * (qx * wx + qy * wy + qz * wz);
    out[7] = 0.5 * (qw * wx + qy * wz - qz * wy);
    out[8] = 0.5 * (qw * wy + qz * wx - qx * wz);
    out[9] = 0.5 * (qw * wz + qx * wy - qy * wx);
    out[10] = dw[0];
    out[11] = dw[1];
    out[12] = dw[2];
}

static double servo_rate(const BodyModel *B, double alpha, double x2, double u, int *sat)
{
    double v = -B->a1 * alpha + x2 + B->b1 * u;
    *sat = 0;
    if (B->rate_limit) {
        double r = B->rate_max;
        if (v > r)
            v = r, *sat = 1;
        else if (v < -r)
            v = -r, *sat = -1;
    }
    if (B->end_stops) {
        if (alpha >= B->alpha_max && v > 0.0)
            v = 0.0, *sat = 1;
        else if (alpha <= B->alpha_min && v < 0.0)
            v = 0.0, *sat = -1;
    }
    return v;
}

static void stage(const BodyModel *B, int realistic, const double *y, const double *u,
                  const double *v, double *k)
{
    int n = B->n;
    double ad[MAXR], add[MAXR], wd[MAXR];
    if (realistic) {
        double a1 = B->a1, a0 = B->a0, b0 = B->b0;
        for (int i = 0; i < n; i++) {
            double a = y[13 + i];
            int sat;
            double r = servo_rate(B, a, y[21 + i], u[i], &sat);
            double xd = -a0 * a + b0 * u[i];
            if (sat && B->hold_x2 && xd * sat > 0.0)
                xd = 0.0;
            ad[i] = r;
            k[21 + i] = xd;
            add[i] = sat ? 0.0 : -a1 * r + xd;
            /* MotorLoop.derivatives */
            double w = y[17 + i];
            double cmd = v[i];
            double tgt = B->dir[i] * fmin(fmax(cmd, 0.0), B->wbar_max);
            double tau = fabs(tgt) > fabs(w) ? B->tau_up : B->tau_down;
            wd[i] = (tgt - w) / tau;
        }
    } else {
        for (int i = 0; i < n; i++) {
            ad[i] = u[i];
            add[i] = 0.0;
            double w = fabs(y[17 + i]);
            wd[i] = v[i] / (2.0 * (w > 1e-6 ? w : 1e-6));
        }
    }
    body_rhs(B, y, ad, add, wd, k);
    for (int i = 0; i < n; i++) {
        k[13 + i] = ad[i];
        k[17 + i] = wd[i];
    }
}

static void tilt_axes_outer(const BodyModel *B, const double *alpha, double Z[6])
{
    for (int k = 0; k < 6; k++)
        Z[k] = 0.0;
    for (int i = 0; i < B->n; i++) {
        const double *z0 = B->z0[i], *y0 = B->y0[i];
        double c = cos(alpha[i]), s = sin(alpha[i]);
        double zx = z0[0] * c + y0[0] * s;
        double zy = z0[1] * c + y0[1] * s;
        double zz = z0[2] * c + y0[2] * s;
        Z[0] += zx * zx;
        Z[1] += zx * zy;
        Z[2] += zx * zz;
        Z[3] += zy * zy;
        Z[4] += zy * zz;
        Z[5] += zz * zz;
    }
}

static void tilt_jump_into(const BodyModel *B, const double *alpha, const double *d,
                           double x[3])
{
    double Ixx = B->Ixx, bx = 0, by = 0, bz = 0;
    for (int i = 0; i < B->n; i++) {
        const double *X = B->X[i];
        bx -= Ixx * X[0] * d[i];
        by -= Ixx * X[1] * d[i];
        bz -= Ixx * X[2] * d[i];
    }
    double Z[6];
    tilt_axes_outer(B, alpha, Z);
    solve_J(B, Z, bx, by, bz, x);
}

/* Plant.set_servo_input on the state y (13 + 3n) and the servos' input su (n): where u
 * differs from su, the feedthrough's step of alpha_dot (ServoDynamics.velocity_jump,
 * rate limit and end stops as servo_rate), the body rate's momentum-conserving jump for
 * it (tilt_jump, when I_xx > 0 and a step is not 0) into y, and su = u. 0 when u equals
 * su (nothing changes), else 1. */
static int body_servo_input(const BodyModel *B, double *y, double *su, const double *u)
{
    int n = B->n;
    int differ = 0;
    for (int i = 0; i < n; i++)
        differ |= u[i] != su[i];
    if (!differ)
        return 0;
    const double *alpha = y + 13, *x2 = y + 13 + 2 * n;
    double d[MAXR];
    int sat, any = 0;
    for (int i = 0; i < n; i++) {
        d[i] = servo_rate(B, alpha[i], x2[i], u[i], &sat) -
               servo_rate(B, alpha[i], x2[i], su[i], &sat);
        any |= d[i] != 0.0;
    }
    if (B->Ixx > 0 && any) { /* Plant._apply_tilt_rate_jump */
        double dw[3];
        tilt_jump_into(B, alpha, d, dw);
        y[10] += dw[0];
        y[11] += dw[1];
        y[12] += dw[2];
    }
    memcpy(su, u, (size_t)n * sizeof(double));
    return 1;
}

/* Plant.set_ideal_inputs on the state y (13 + 2n) and the held inputs ha, hd (n each): the
 * body rate y[10:13] jumps by tilt_jump(alpha, wa - ha) when the tilt rate steps (and
 * the propellers have inertia), then ha = wa, hd = wd. */
static void body_ideal_inputs(const BodyModel *B, double *y, double *ha, double *hd,
                              const double *wa, const double *wd)
{
    int n = B->n;
    double d[MAXR];
    int step = 0;
    for (int i = 0; i < n; i++) {
        d[i] = wa[i] - ha[i];
        step |= d[i] != 0.0;
    }
    if (B->Ixx > 0 && step) {
        double x[3];
        tilt_jump_into(B, y + 13, d, x);
        y[10] += x[0];
        y[11] += x[1];
        y[12] += x[2];
    }
    for (int i = 0; i < n; i++) {
        ha[i] = wa[i];
        hd[i] = wd[i];
    }
}

/* Plant.step: classical RK4 in place on the state y (13 + 2n, realistic 13 + 3n: the
 * servo states x2 too), the inputs u, v held, substeps steps of h / substeps; then
 * (realistic) the tilts clamped to the end stops (Plant._clamp_end_stops, np.clip: NaN
 * stays). Returns whether the state it leaves is all finite (what the emulator checks). */
static int body_step(const BodyModel *B, int realistic, double *y, const double *u,
                     const double *v, double h, long substeps)
{
    int n = B->n, N = 13 + (realistic ? 3 : 2) * n;
    double yt[13 + 3 * MAXR];
    double k1[13 + 3 * MAXR], k2[13 + 3 * MAXR], k3[13 + 3 * MAXR], k4[13 + 3 * MAXR];
    double hs = h / (double)substeps;
    for (long s = 0; s < substeps; s++) {
        double h2 = 0.5 * hs;
        stage(B, realistic, y, u, v, k1);
        for (int i = 0; i < N; i++)
            yt[i] = y[i] + h2 * k1[i];
        stage(B, realistic, yt, u, v, k2);
        for (int i = 0; i < N; i++)
            yt[i] = y[i] + h2 * k2[i];
        stage(B, realistic, yt, u, v, k3);
        for (int i = 0; i < N; i++)
            yt[i] = y[i] + hs * k3[i];
        stage(B, realistic, yt, u, v, k4);
        double h6 = hs / 6.0;
        for (int i = 0; i < N; i++)
            y[i] = y[i] + h6 * (k1[i] + 2.0 * (k2[i] + k3[i]) + k4[i]);
        double nq = 1.0 / sqrt(y[6] * y[6] + y[7] * y[7] + y[8] * y[8] + y[9] * y[9]);
        y[6] *= nq;
        y[7] *= nq;
        y[8] *= nq;
        y[9] *= nq;
    }
    if (realistic && B->end_stops) /* Plant._clamp_end_stops (np.clip: NaN stays) */
        for (int i = 0; i < n; i++) {
            if (y[13 + i] < B->alpha_min)
                y[13 + i] = B->alpha_min;
            else if (y[13 + i] > B->alpha_max)
                y[13 + i] = B->alpha_max;
        }
    int finite = 1; /* the state it leaves, all finite (what the emulator checks) */
    for (int i = 0; i < N; i++)
        finite &= isfinite(y[i]) != 0;
    return finite;
}
