/* holofc/_native_src/model_body.c: the vehicle model (1')-(5) and the plant's RK4 step
 * (mirrors holofc/model/dynamics.py, holofc/sim/plant.py; included by module.c, one translation unit). */

/* ---------------------------------------------------------------------------- Body */

typedef struct {
    PyObject_HEAD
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
    HeldBuf h_step[3], h_inputs[5], h_rot[2]; /* step's, ideal_inputs' and rotation's */
    HeldBuf h_servo[2];                       /* servo_input's */
} BodyObject;

static void Body_dealloc(BodyObject *self)
{
    held_release_all(self->h_step, 3);
    held_release_all(self->h_inputs, 5);
    held_release_all(self->h_rot, 2);
    held_release_all(self->h_servo, 2);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

static int Body_init(BodyObject *self, PyObject *args, PyObject *kw)
{
    PyObject *rotors, *I_P, *I_B, *cT, *cQ;
    double inv_m, g;
    if (!PyArg_ParseTuple(args, "OOOddOO", &rotors, &I_P, &I_B, &inv_m, &g, &cT, &cQ))
        return -1;
    double r[MAXR][16];
    int n = read_records(rotors, 16, r);
    if (n < 0)
        return -1;
    for (int i = 0; i < n; i++) {
        for (int k = 0; k < 3; k++) {
            self->X[i][k] = r[i][k];
            self->z0[i][k] = r[i][3 + k];
            self->y0[i][k] = r[i][6 + k];
            self->oz0[i][k] = r[i][9 + k];
            self->oy0[i][k] = r[i][12 + k];
        }
        self->sigma[i] = r[i][15];
    }
    self->n = n;
    double ip[3], ib[3], t[3], q[3];
    if (read_doubles(I_P, ip, 3, "I_P") < 0 || read_doubles(I_B, ib, 3, "I_B") < 0 ||
        read_doubles(cT, t, 3, "c_T") < 0 || read_doubles(cQ, q, 3, "c_Q") < 0)
        return -1;
    self->Ixx = ip[0], self->Iyy = ip[1], self->Izz = ip[2];
    self->IBx = ib[0], self->IBy = ib[1], self->IBz = ib[2];
    self->inv_m = inv_m, self->g = g;
    self->c3 = t[0], self->c2 = t[1], self->c1 = t[2];
    self->d3 = q[0], self->d2 = q[1], self->d1 = q[2];
    self->has_servo = self->has_motor = 0;
    return 0;
}

static PyObject *Body_set_servo(BodyObject *self, PyObject *args)
{
    double b1, b0, a1, a0, rmax, amin, amax;
    int rl, es, hold;
    if (!PyArg_ParseTuple(args, "dddddddppp", &b1, &b0, &a1, &a0, &rmax, &amin, &amax, &rl,
                          &es, &hold))
        return NULL;
    self->b1 = b1, self->b0 = b0, self->a1 = a1, self->a0 = a0;
    self->rate_max = rmax, self->alpha_min = amin, self->alpha_max = amax;
    self->rate_limit = rl, self->end_stops = es, self->hold_x2 = hold;
    self->has_servo = 1;
    Py_RETURN_NONE;
}

static PyObject *Body_set_motor(BodyObject *self, PyObject *args)
{
    double tu, td, wmax;
    PyObject *dirs;
    if (!PyArg_ParseTuple(args, "dddO", &tu, &td, &wmax, &dirs))
        return NULL;
    if (read_doubles(dirs, self->dir, self->n, "directions") < 0)
        return NULL;
    self->tau_up = tu, self->tau_down = td, self->wbar_max = wmax;
    self->has_motor = 1;
    Py_RETURN_NONE;
}

/* J(alpha) x = b, J = I_B + n I_xx I + (I_zz - I_xx) Z Z^T, by cofactors (_solve_J). */
static void solve_J(const BodyObject *B, const double Z[6], double bx, double by, double bz,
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

/* VehicleModel.accelerations: out[0:13] = (v_W, p_ddot_W, q_dot, omega_dot_B). */
static void body_rhs(const BodyObject *B, const double *y, const double *ad_in,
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

/* ServoDynamics._rate: alpha_dot for one channel and its saturation sign. */
static double servo_rate(const BodyObject *B, double alpha, double x2, double u, int *sat)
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

/* Plant.derivative: the whole state derivative k[0:N] at y.  Ideal actuators: u = w_alpha
 * (tilt rate), v = w_dot (d/dt of the signed square).  Realistic: u = servo input
 * [rad], v = |wbar| setpoint [rad/s]. */
static void stage(const BodyObject *B, int realistic, const double *y, const double *u,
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

/* rhs(y, alpha_dot, alpha_ddot, wbar_dot, out) */
static PyObject *Body_rhs(BodyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (check_nargs(nargs, 5, "rhs") < 0)
        return NULL;
    int n = self->n;
    double y[13 + 2 * MAXR], ad[MAXR], add[MAXR], wbd[MAXR];
    if (read_doubles(args[0], y, 13 + 2 * n, "y") < 0 ||
        read_doubles(args[1], ad, n, "alpha_dot") < 0 ||
        read_doubles(args[2], add, n, "alpha_ddot") < 0 ||
        read_doubles(args[3], wbd, n, "wbar_dot") < 0)
        return NULL;
    Py_buffer vo;
    double *out = get_out(args[4], &vo, 13, "out");
    if (!out)
        return NULL;
    body_rhs(self, y, ad, add, wbd, out);
    PyBuffer_Release(&vo);
    Py_RETURN_NONE;
}

/* Z = sum_i z_i z_i^T (upper triangle xx xy xz yy yz zz), z_i the propeller axis at tilt
 * alpha_i: the propellers' share of the body inertia J(alpha) that solve_J inverts */
static void tilt_axes_outer(const BodyObject *self, const double *alpha, double Z[6])
{
    for (int k = 0; k < 6; k++)
        Z[k] = 0.0;
    for (int i = 0; i < self->n; i++) {
        const double *z0 = self->z0[i], *y0 = self->y0[i];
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

/* tilt_jump's rate change for delta_alpha_dot d at tilts alpha into x (solve_J). */
static void tilt_jump_into(const BodyObject *self, const double *alpha, const double *d,
                           double x[3])
{
    double Ixx = self->Ixx, bx = 0, by = 0, bz = 0;
    for (int i = 0; i < self->n; i++) {
        const double *X = self->X[i];
        bx -= Ixx * X[0] * d[i];
        by -= Ixx * X[1] * d[i];
        bz -= Ixx * X[2] * d[i];
    }
    double Z[6];
    tilt_axes_outer(self, alpha, Z);
    solve_J(self, Z, bx, by, bz, x);
}

/* tilt_jump(alpha, delta_alpha_dot) -> (dwx, dwy, dwz):  J d_omega = -I_xx sum X_Pi d_ad */
static PyObject *Body_tilt_jump(BodyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (check_nargs(nargs, 2, "tilt_jump") < 0)
        return NULL;
    int n = self->n;
    double alpha[MAXR], d[MAXR];
    if (read_doubles(args[0], alpha, n, "alpha") < 0 ||
        read_doubles(args[1], d, n, "delta_alpha_dot") < 0)
        return NULL;
    double x[3];
    tilt_jump_into(self, alpha, d, x);
    return Py_BuildValue("(ddd)", x[0], x[1], x[2]);
}

/* servo_input(y, servo_u, u) -> bool: Plant.set_servo_input. Where u differs from the
 * servos' input servo_u: the feedthrough's step of alpha_dot (ServoDynamics.velocity_jump,
 * rate limit and end stops as servo_rate), the body rate's momentum-conserving jump for
 * it (tilt_jump, when I_xx > 0 and a step is not 0) into y, and servo_u = u. False when
 * u equals servo_u (nothing changes). */
static PyObject *Body_servo_input(BodyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (check_nargs(nargs, 3, "servo_input") < 0)
        return NULL;
    if (!self->has_servo) {
        PyErr_SetString(PyExc_RuntimeError, "servo_input: set_servo first");
        return NULL;
    }
    int n = self->n;
    double u[MAXR];
    if (read_doubles(args[2], u, n, "u") < 0)
        return NULL;
    double *y = held_get(&self->h_servo[0], args[0], 13 + 3 * n, 'w', "y");
    double *su = y ? held_get(&self->h_servo[1], args[1], n, 'w', "servo_u") : NULL;
    if (!su)
        return NULL;
    int differ = 0;
    for (int i = 0; i < n; i++)
        differ |= u[i] != su[i];
    if (!differ)
        Py_RETURN_FALSE;
    const double *alpha = y + 13, *x2 = y + 13 + 2 * n;
    double d[MAXR];
    int sat, any = 0;
    for (int i = 0; i < n; i++) {
        d[i] = servo_rate(self, alpha[i], x2[i], u[i], &sat) -
               servo_rate(self, alpha[i], x2[i], su[i], &sat);
        any |= d[i] != 0.0;
    }
    if (self->Ixx > 0 && any) { /* Plant._apply_tilt_rate_jump */
        double dw[3];
        tilt_jump_into(self, alpha, d, dw);
        y[10] += dw[0];
        y[11] += dw[1];
        y[12] += dw[2];
    }
    memcpy(su, u, (size_t)n * sizeof(double));
    Py_RETURN_TRUE;
}

/* solve_inertia(alpha, b) -> J(alpha)^-1 b: the body-rate change of an angular impulse b
 * (body frame), VehicleModel.solve_inertia */
static PyObject *Body_solve_inertia(BodyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (check_nargs(nargs, 2, "solve_inertia") < 0)
        return NULL;
    int n = self->n;
    double alpha[MAXR], b[3];
    if (read_doubles(args[0], alpha, n, "alpha") < 0 || read_doubles(args[1], b, 3, "b") < 0)
        return NULL;
    double Z[6];
    tilt_axes_outer(self, alpha, Z);
    double x[3];
    solve_J(self, Z, b[0], b[1], b[2], x);
    return Py_BuildValue("(ddd)", x[0], x[1], x[2]);
}

/* rotation(y, R_out): R_WB of the state's quaternion y[6:10] into the 3x3 R_out
 * (so3.quat_to_R: normalized first, then the rows formula; Plant.R_WB). */
static PyObject *Body_rotation(BodyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (check_nargs(nargs, 2, "rotation") < 0)
        return NULL;
    double y[10];
    if (held_read(&self->h_rot[0], args[0], y, 10, "y") < 0)
        return NULL;
    double w = y[6], x = y[7], yy = y[8], z = y[9];
    double *R = held_get(&self->h_rot[1], args[1], 9, 'w', "R_out");
    if (!R)
        return NULL;
    double n = sqrt(w * w + x * x + yy * yy + z * z);
    quat_rows(w / n, x / n, yy / n, z / n, R);
    Py_RETURN_NONE;
}

/* ideal_inputs(y, w_alpha_held, w_dot_held, w_alpha, w_dot): Plant.set_ideal_inputs. The
 * body rate y[10:13] jumps by tilt_jump(alpha, w_alpha - w_alpha_held) when the tilt rate
 * steps (and the propellers have inertia), then the new inputs are held. */
static PyObject *Body_ideal_inputs(BodyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (check_nargs(nargs, 5, "ideal_inputs") < 0)
        return NULL;
    int n = self->n;
    double wa[MAXR], wd[MAXR], d[MAXR];
    HeldBuf *hb = self->h_inputs;
    if (held_read(&hb[3], args[3], wa, n, "w_alpha") < 0 ||
        held_read(&hb[4], args[4], wd, n, "w_dot") < 0)
        return NULL;
    double *y = held_get(&hb[0], args[0], 13 + 2 * n, 'w', "y");
    double *ha = y ? held_get(&hb[1], args[1], n, 'w', "w_alpha_held") : NULL;
    double *hd = ha ? held_get(&hb[2], args[2], n, 'w', "w_dot_held") : NULL;
    if (!hd)
        return NULL;
    int step = 0;
    for (int i = 0; i < n; i++) {
        d[i] = wa[i] - ha[i];
        step |= d[i] != 0.0;
    }
    if (self->Ixx > 0 && step) {
        double x[3];
        tilt_jump_into(self, y + 13, d, x);
        y[10] += x[0];
        y[11] += x[1];
        y[12] += x[2];
    }
    for (int i = 0; i < n; i++) {
        ha[i] = wa[i];
        hd[i] = wd[i];
    }
    Py_RETURN_NONE;
}

/* step(y, u, v, h, substeps, realistic): classical RK4 in place on y (Plant.step). */
static PyObject *Body_step(BodyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (check_nargs(nargs, 6, "step") < 0)
        return NULL;
    int n = self->n;
    double u[MAXR], v[MAXR];
    if (held_read(&self->h_step[1], args[1], u, n, "u") < 0 ||
        held_read(&self->h_step[2], args[2], v, n, "v") < 0)
        return NULL;
    double h = PyFloat_AsDouble(args[3]);
    long substeps = PyLong_AsLong(args[4]);
    int realistic = PyObject_IsTrue(args[5]);
    if (PyErr_Occurred() || realistic < 0)
        return NULL;
    if (substeps < 1) {
        PyErr_SetString(PyExc_ValueError, "substeps must be >= 1");
        return NULL;
    }
    if (realistic && !(self->has_servo && self->has_motor)) {
        PyErr_SetString(PyExc_RuntimeError, "realistic step: set_servo and set_motor first");
        return NULL;
    }
    int N = 13 + (realistic ? 3 : 2) * n; /* the servo states x2 only when realistic */
    double *yb = held_get(&self->h_step[0], args[0], N, 'w', "y");
    if (!yb)
        return NULL;
    double y[13 + 3 * MAXR], yt[13 + 3 * MAXR];
    double k1[13 + 3 * MAXR], k2[13 + 3 * MAXR], k3[13 + 3 * MAXR], k4[13 + 3 * MAXR];
    memcpy(y, yb, (size_t)N * sizeof(double));
    double hs = h / (double)substeps;
    for (long s = 0; s < substeps; s++) {
        double h2 = 0.5 * hs;
        stage(self, realistic, y, u, v, k1);
        for (int i = 0; i < N; i++)
            yt[i] = y[i] + h2 * k1[i];
        stage(self, realistic, yt, u, v, k2);
        for (int i = 0; i < N; i++)
            yt[i] = y[i] + h2 * k2[i];
        stage(self, realistic, yt, u, v, k3);
        for (int i = 0; i < N; i++)
            yt[i] = y[i] + hs * k3[i];
        stage(self, realistic, yt, u, v, k4);
        double h6 = hs / 6.0;
        for (int i = 0; i < N; i++)
            y[i] = y[i] + h6 * (k1[i] + 2.0 * (k2[i] + k3[i]) + k4[i]);
        double nq = 1.0 / sqrt(y[6] * y[6] + y[7] * y[7] + y[8] * y[8] + y[9] * y[9]);
        y[6] *= nq;
        y[7] *= nq;
        y[8] *= nq;
        y[9] *= nq;
    }
    if (realistic && self->end_stops) /* Plant._clamp_end_stops (np.clip: NaN stays) */
        for (int i = 0; i < n; i++) {
            if (y[13 + i] < self->alpha_min)
                y[13 + i] = self->alpha_min;
            else if (y[13 + i] > self->alpha_max)
                y[13 + i] = self->alpha_max;
        }
    memcpy(yb, y, (size_t)N * sizeof(double));
    int finite = 1; /* the state it leaves, all finite (what the emulator checks) */
    for (int i = 0; i < N; i++)
        finite &= isfinite(y[i]) != 0;
    return PyBool_FromLong(finite);
}

/* derivative(y, u, v, realistic, out): Plant.derivative at y into out[0:N]. */
static PyObject *Body_derivative(BodyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (check_nargs(nargs, 5, "derivative") < 0)
        return NULL;
    int n = self->n;
    int realistic = PyObject_IsTrue(args[3]);
    if (realistic < 0)
        return NULL;
    if (realistic && !(self->has_servo && self->has_motor)) {
        PyErr_SetString(PyExc_RuntimeError, "realistic: set_servo and set_motor first");
        return NULL;
    }
    int N = 13 + (realistic ? 3 : 2) * n;
    double y[13 + 3 * MAXR], u[MAXR], v[MAXR], k[13 + 3 * MAXR];
    if (read_doubles(args[0], y, N, "y") < 0 || read_doubles(args[1], u, n, "u") < 0 ||
        read_doubles(args[2], v, n, "v") < 0)
        return NULL;
    Py_buffer vo;
    double *out = get_out(args[4], &vo, N, "out");
    if (!out)
        return NULL;
    stage(self, realistic, y, u, v, k);
    memcpy(out, k, (size_t)N * sizeof(double));
    PyBuffer_Release(&vo);
    Py_RETURN_NONE;
}

static PyMethodDef Body_methods[] = {
    {"set_servo", (PyCFunction)Body_set_servo, METH_VARARGS,
     "set_servo(b1, b0, a1, a0, rate_max, alpha_min, alpha_max, rate_limit, end_stops, "
     "hold_x2): the servo (28) of the realistic step (ServoDynamics)."},
    {"set_motor", (PyCFunction)Body_set_motor, METH_VARARGS,
     "set_motor(tau_up, tau_down, wbar_max, directions): the BL-Ctrl lag (MotorLoop)."},
    {"rhs", (PyCFunction)(void (*)(void))Body_rhs, METH_FASTCALL,
     "rhs(y, alpha_dot, alpha_ddot, wbar_dot, out): VehicleModel.accelerations into out[0:13]."},
    {"tilt_jump", (PyCFunction)(void (*)(void))Body_tilt_jump, METH_FASTCALL,
     "tilt_jump(alpha, delta_alpha_dot) -> body-rate jump (3 floats)."},
    {"servo_input", (PyCFunction)(void (*)(void))Body_servo_input, METH_FASTCALL,
     "servo_input(y, servo_u, u) -> changed: Plant.set_servo_input (the rate's jump)."},
    {"solve_inertia", (PyCFunction)(void (*)(void))Body_solve_inertia, METH_FASTCALL,
     "solve_inertia(alpha, b) -> J(alpha)^-1 b (3 floats)."},
    {"derivative", (PyCFunction)(void (*)(void))Body_derivative, METH_FASTCALL,
     "derivative(y, u, v, realistic, out): the plant's state derivative (Plant.derivative)."},
    {"rotation", (PyCFunction)(void (*)(void))Body_rotation, METH_FASTCALL,
     "rotation(y, R_out): R_WB of y's quaternion (so3.quat_to_R) into R_out."},
    {"ideal_inputs", (PyCFunction)(void (*)(void))Body_ideal_inputs, METH_FASTCALL,
     "ideal_inputs(y, w_alpha_held, w_dot_held, w_alpha, w_dot): Plant.set_ideal_inputs."},
    {"step", (PyCFunction)(void (*)(void))Body_step, METH_FASTCALL,
     "step(y, u, v, h, substeps, realistic): RK4 in place on y, then (realistic) the tilts "
     "clamped to the end stops (Plant.step)."},
    {NULL, NULL, 0, NULL},
};

static PyTypeObject BodyType = {
    PyVarObject_HEAD_INIT(NULL, 0).tp_name = "holofc._native.Body",
    .tp_basicsize = sizeof(BodyObject),
    .tp_dealloc = (destructor)Body_dealloc,
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "Body(rotors, I_P, I_B_diag, inv_m, g, c_T, c_Q): the complete model (1')-(5).",
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)Body_init,
    .tp_methods = Body_methods,
};
