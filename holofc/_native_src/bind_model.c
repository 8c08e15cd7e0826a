/* holofc/_native_src/bind_model.c: the Python types of the model's math (binding layer:
 * arguments and held buffers in, results out; the math is in model_body.c and
 * model_decoupling.c). Included by module.c, one translation unit. */

/* ---------------------------------------------------------------------------- Body */

typedef struct {
    PyObject_HEAD
    BodyModel m; /* the model's constants (model_body.c) */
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
            self->m.X[i][k] = r[i][k];
            self->m.z0[i][k] = r[i][3 + k];
            self->m.y0[i][k] = r[i][6 + k];
            self->m.oz0[i][k] = r[i][9 + k];
            self->m.oy0[i][k] = r[i][12 + k];
        }
        self->m.sigma[i] = r[i][15];
    }
    self->m.n = n;
    double ip[3], ib[3], t[3], q[3];
    if (read_doubles(I_P, ip, 3, "I_P") < 0 || read_doubles(I_B, ib, 3, "I_B") < 0 ||
        read_doubles(cT, t, 3, "c_T") < 0 || read_doubles(cQ, q, 3, "c_Q") < 0)
        return -1;
    self->m.Ixx = ip[0], self->m.Iyy = ip[1], self->m.Izz = ip[2];
    self->m.IBx = ib[0], self->m.IBy = ib[1], self->m.IBz = ib[2];
    self->m.inv_m = inv_m, self->m.g = g;
    self->m.c3 = t[0], self->m.c2 = t[1], self->m.c1 = t[2];
    self->m.d3 = q[0], self->m.d2 = q[1], self->m.d1 = q[2];
    self->m.has_servo = self->m.has_motor = 0;
    return 0;
}

static PyObject *Body_set_servo(BodyObject *self, PyObject *args)
{
    double b1, b0, a1, a0, rmax, amin, amax;
    int rl, es, hold;
    if (!PyArg_ParseTuple(args, "dddddddppp", &b1, &b0, &a1, &a0, &rmax, &amin, &amax, &rl,
                          &es, &hold))
        return NULL;
    self->m.b1 = b1, self->m.b0 = b0, self->m.a1 = a1, self->m.a0 = a0;
    self->m.rate_max = rmax, self->m.alpha_min = amin, self->m.alpha_max = amax;
    self->m.rate_limit = rl, self->m.end_stops = es, self->m.hold_x2 = hold;
    self->m.has_servo = 1;
    Py_RETURN_NONE;
}

static PyObject *Body_set_motor(BodyObject *self, PyObject *args)
{
    double tu, td, wmax;
    PyObject *dirs;
    if (!PyArg_ParseTuple(args, "dddO", &tu, &td, &wmax, &dirs))
        return NULL;
    if (read_doubles(dirs, self->m.dir, self->m.n, "directions") < 0)
        return NULL;
    self->m.tau_up = tu, self->m.tau_down = td, self->m.wbar_max = wmax;
    self->m.has_motor = 1;
    Py_RETURN_NONE;
}

/* J(alpha) x = b, J = I_B + n I_xx I + (I_zz - I_xx) Z Z^T, by cofactors (_solve_J). */
/* VehicleModel.accelerations: out[0:13] = (v_W, p_ddot_W, q_dot, omega_dot_B). */
/* ServoDynamics._rate: alpha_dot for one channel and its saturation sign. */
/* Plant.derivative: the whole state derivative k[0:N] at y.  Ideal actuators: u = w_alpha
 * (tilt rate), v = w_dot (d/dt of the signed square).  Realistic: u = servo input
 * [rad], v = |wbar| setpoint [rad/s]. */
/* rhs(y, alpha_dot, alpha_ddot, wbar_dot, out) */
static PyObject *Body_rhs(BodyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (check_nargs(nargs, 5, "rhs") < 0)
        return NULL;
    int n = self->m.n;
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
    body_rhs(&self->m, y, ad, add, wbd, out);
    PyBuffer_Release(&vo);
    Py_RETURN_NONE;
}

/* Z = sum_i z_i z_i^T (upper triangle xx xy xz yy yz zz), z_i the propeller axis at tilt
 * alpha_i: the propellers' share of the body inertia J(alpha) that solve_J inverts */
/* tilt_jump's rate change for delta_alpha_dot d at tilts alpha into x (solve_J). */
/* tilt_jump(alpha, delta_alpha_dot) -> (dwx, dwy, dwz):  J d_omega = -I_xx sum X_Pi d_ad */
static PyObject *Body_tilt_jump(BodyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (check_nargs(nargs, 2, "tilt_jump") < 0)
        return NULL;
    int n = self->m.n;
    double alpha[MAXR], d[MAXR];
    if (read_doubles(args[0], alpha, n, "alpha") < 0 ||
        read_doubles(args[1], d, n, "delta_alpha_dot") < 0)
        return NULL;
    double x[3];
    tilt_jump_into(&self->m, alpha, d, x);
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
    if (!self->m.has_servo) {
        PyErr_SetString(PyExc_RuntimeError, "servo_input: set_servo first");
        return NULL;
    }
    int n = self->m.n;
    double u[MAXR];
    if (read_doubles(args[2], u, n, "u") < 0)
        return NULL;
    double *y = held_get(&self->h_servo[0], args[0], 13 + 3 * n, 'w', "y");
    double *su = y ? held_get(&self->h_servo[1], args[1], n, 'w', "servo_u") : NULL;
    if (!su)
        return NULL;
    return PyBool_FromLong(body_servo_input(&self->m, y, su, u));
}

/* solve_inertia(alpha, b) -> J(alpha)^-1 b: the body-rate change of an angular impulse b
 * (body frame), VehicleModel.solve_inertia */
static PyObject *Body_solve_inertia(BodyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (check_nargs(nargs, 2, "solve_inertia") < 0)
        return NULL;
    int n = self->m.n;
    double alpha[MAXR], b[3];
    if (read_doubles(args[0], alpha, n, "alpha") < 0 || read_doubles(args[1], b, 3, "b") < 0)
        return NULL;
    double Z[6];
    tilt_axes_outer(&self->m, alpha, Z);
    double x[3];
    solve_J(&self->m, Z, b[0], b[1], b[2], x);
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
    int n = self->m.n;
    double wa[MAXR], wd[MAXR];
    HeldBuf *hb = self->h_inputs;
    if (held_read(&hb[3], args[3], wa, n, "w_alpha") < 0 ||
        held_read(&hb[4], args[4], wd, n, "w_dot") < 0)
        return NULL;
    double *y = held_get(&hb[0], args[0], 13 + 2 * n, 'w', "y");
    double *ha = y ? held_get(&hb[1], args[1], n, 'w', "w_alpha_held") : NULL;
    double *hd = ha ? held_get(&hb[2], args[2], n, 'w', "w_dot_held") : NULL;
    if (!hd)
        return NULL;
    body_ideal_inputs(&self->m, y, ha, hd, wa, wd);
    Py_RETURN_NONE;
}

/* step(y, u, v, h, substeps, realistic): classical RK4 in place on y (Plant.step). */
static PyObject *Body_step(BodyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (check_nargs(nargs, 6, "step") < 0)
        return NULL;
    int n = self->m.n;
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
    if (realistic && !(self->m.has_servo && self->m.has_motor)) {
        PyErr_SetString(PyExc_RuntimeError, "realistic step: set_servo and set_motor first");
        return NULL;
    }
    int N = 13 + (realistic ? 3 : 2) * n; /* the servo states x2 only when realistic */
    double *yb = held_get(&self->h_step[0], args[0], N, 'w', "y");
    if (!yb)
        return NULL;
    double y[13 + 3 * MAXR];
    memcpy(y, yb, (size_t)N * sizeof(double));
    int finite = body_step(&self->m, realistic, y, u, v, h, substeps);
    memcpy(yb, y, (size_t)N * sizeof(double));
    return PyBool_FromLong(finite);
}

/* derivative(y, u, v, realistic, out): Plant.derivative at y into out[0:N]. */
static PyObject *Body_derivative(BodyObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (check_nargs(nargs, 5, "derivative") < 0)
        return NULL;
    int n = self->m.n;
    int realistic = PyObject_IsTrue(args[3]);
    if (realistic < 0)
        return NULL;
    if (realistic && !(self->m.has_servo && self->m.has_motor)) {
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
    stage(&self->m, realistic, y, u, v, k);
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

/* ---------------------------------------------------------------------- Decoupling */

typedef struct {
    PyObject_HEAD
    DecModel m; /* the map's constants (model_decoupling.c) */
} DecObject;

static int Dec_init(DecObject *self, PyObject *args, PyObject *kw)
{
    PyObject *rotors, *cT, *cQ, *IBi, *gW;
    double inv_m;
    if (!PyArg_ParseTuple(args, "OOOOdO", &rotors, &cT, &cQ, &IBi, &inv_m, &gW))
        return -1;
    double r[MAXR][16];
    int n = read_records(rotors, 13, r);
    if (n < 0)
        return -1;
    for (int i = 0; i < n; i++) {
        for (int k = 0; k < 3; k++) {
            self->m.z0[i][k] = r[i][k];
            self->m.y0[i][k] = r[i][3 + k];
            self->m.oz0[i][k] = r[i][6 + k];
            self->m.oy0[i][k] = r[i][9 + k];
        }
        self->m.sigma[i] = r[i][12];
    }
    self->m.n = n;
    double t[3], q[3], ib[3];
    if (read_doubles(cT, t, 3, "c_T") < 0 || read_doubles(cQ, q, 3, "c_Q") < 0 ||
        read_doubles(IBi, ib, 3, "I_B_inv") < 0 || read_doubles(gW, self->m.gW, 3, "g_W") < 0)
        return -1;
    self->m.c3 = t[0], self->m.c2 = t[1], self->m.c1 = t[2];
    self->m.d3 = q[0], self->m.d2 = q[1], self->m.d1 = q[2];
    self->m.ix = ib[0], self->m.iy = ib[1], self->m.iz = ib[2];
    self->m.inv_m = inv_m;
    return 0;
}

static PyObject *Dec_update(DecObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (check_nargs(nargs, 5, "update") < 0)
        return NULL;
    int n = self->m.n, m = 2 * n;
    double alpha[MAXR], w[MAXR], R[9], om[3];
    if (read_doubles(args[0], alpha, n, "alpha") < 0 || read_doubles(args[1], w, n, "w") < 0 ||
        read_doubles(args[2], R, 9, "R_WB") < 0 || read_doubles(args[3], om, 3, "omega_B") < 0)
        return NULL;
    Py_buffer vo;
    double *o = get_out(args[4], &vo, 6 * m + 18, "out");
    if (!o)
        return NULL;
    dec_update_core(&self->m, alpha, w, R, om, o);
    PyBuffer_Release(&vo);
    Py_RETURN_NONE;
}

static PyMethodDef Dec_methods[] = {
    {"update", (PyCFunction)(void (*)(void))Dec_update, METH_FASTCALL,
     "update(alpha, w, R_WB, omega_B, out): A, b (14)-(15), (24), F_B, tau_B into out."},
    {NULL, NULL, 0, NULL},
};

static PyTypeObject DecType = {
    PyVarObject_HEAD_INIT(NULL, 0).tp_name = "holofc._native.Decoupling",
    .tp_basicsize = sizeof(DecObject),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "Decoupling(rotors, c_T, c_Q, I_B_inv_diag, inv_m, g_W): A, b of (14)-(15).",
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)Dec_init,
    .tp_methods = Dec_methods,
};
