/*
 * The emulated world's per-step calls, compiled (included by _native_src/module.c). Each has a
 * Python form that stays the readable definition and the fallback:
 *
 *   Sensors.imu     <- holofc/sim/sensors_sim.py SensorSuite.imu_codes: PotentiometerNoise,
 *                      WhiteNoise, GyroModel and RandomWalkBias (holofc/model/sensors.py)
 *                      then the scales' quantization (holofc/protocol/scales.py)
 *   Sensors.mocap   <- SensorSuite.mocap: Plant.p_origin_W, MocapNoise.measure, R_to_quat
 *   mocap_encode    <- holofc/protocol/mocap.py encode (None where it would refuse: the
 *                      Python form then says why)
 *   truth_errors    <- holofc/sim/lockstep.py _truth_errors_py (the truth monitor's errors)
 *   Boards          <- holofc/sim/emu_boards.py's ctypes calls into the boards' own C
 *                      (firmware/sim/logic_py.c): the same functions, called through
 *                      their addresses instead of ctypes' argument conversion
 *
 * The noise is the suite's NormalStream's (holofc/model/sensors.py): a block of the
 * Generator's standard normals and the index of the next unread one, the draws the
 * Python models take in the same order. A call that would read past the block returns
 * None and reads nothing; the caller refills the block and calls again.
 * tests/test_world_native.py holds every call to its Python form.
 */

/* ------------------------------------------------------------------- Sensors */

enum { SH_Y, SH_BLOCK, SH_AT, SH_GY, SH_GE, SH_GB, SH_N };
#define IMU_NORMALS 14 /* pot 4, spin 4, gyro filter or white 3, bias walk 3 */
#define MOCAP_NORMALS 6

typedef struct {
    PyObject_HEAD
    Py_ssize_t n_block;
    int i_p, i_q, i_omega, i_alpha, i_wbar;    /* Plant.y's layout (plant.IDX) */
    double pot_sigma[4], pot_offset[4], spin_sigma[4];
    int filtered;                              /* GyroModel.bandwidth_hz is not None */
    double g_sigma, g_a, g_k, g_white, walk[3];
    double sp, sr, marker[3];
    int marker_on;
    /* scales: alpha, spin, gyro code = floor(x * scale + offset + 0.5) into 0..max */
    double alpha_scale, alpha_offset, spin_scale, gyro_scale, gyro_offset;
    double gyro_clip, stopped;
    HeldBuf h[SH_N];
} SensorsObject;

static void Sensors_dealloc(SensorsObject *self)
{
    held_release_all(self->h, SH_N);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

/* Sensors(n_block, idx(p, q, omega, alpha, wbar), pot_sigma, pot_offset, spin_sigma,
 *         gyro(filtered, sigma, a, k, white), walk, mocap(sp, sr), marker, scales) */
static int Sensors_init(SensorsObject *self, PyObject *args, PyObject *kw)
{
    Py_ssize_t nb;
    int ip, iq, io, ia, iw, filt;
    PyObject *pot_s, *pot_o, *spin_s, *walk, *marker;
    double gs, ga, gk, gw, sp, sr, as, ao, ss, gsc, go, gc, st;
    if (!PyArg_ParseTuple(args, "n(iiiii)OOO(pdddd)O(dd)O(ddddddd)", &nb, &ip, &iq, &io, &ia,
                          &iw, &pot_s, &pot_o, &spin_s, &filt, &gs, &ga, &gk, &gw, &walk, &sp,
                          &sr, &marker, &as, &ao, &ss, &gsc, &go, &gc, &st))
        return -1;
    if (nb < IMU_NORMALS) {
        PyErr_SetString(PyExc_ValueError, "Sensors: the block holds fewer normals than a frame");
        return -1;
    }
    /* the fields read from the 25-value state: p 3, q 4, omega 3, alpha 4, wbar 4 */
    if (ip < 0 || ip + 3 > 25 || iq < 0 || iq + 4 > 25 || io < 0 || io + 3 > 25 ||
        ia < 0 || ia + 4 > 25 || iw < 0 || iw + 4 > 25) {
        PyErr_SetString(PyExc_ValueError, "Sensors: a state index outside the plant's 25 values");
        return -1;
    }
    if (read_doubles(pot_s, self->pot_sigma, 4, "pot_sigma") < 0 ||
        read_doubles(pot_o, self->pot_offset, 4, "pot_offset") < 0 ||
        read_doubles(spin_s, self->spin_sigma, 4, "spin_sigma") < 0 ||
        read_doubles(walk, self->walk, 3, "walk") < 0 ||
        read_doubles(marker, self->marker, 3, "marker") < 0)
        return -1;
    held_release_all(self->h, SH_N);
    self->n_block = nb;
    self->i_p = ip, self->i_q = iq, self->i_omega = io, self->i_alpha = ia, self->i_wbar = iw;
    self->filtered = filt;
    self->g_sigma = gs, self->g_a = ga, self->g_k = gk, self->g_white = gw;
    self->sp = sp, self->sr = sr;
    self->marker_on = self->marker[0] != 0.0 || self->marker[1] != 0.0 || self->marker[2] != 0.0;
    self->alpha_scale = as, self->alpha_offset = ao, self->spin_scale = ss;
    self->gyro_scale = gsc, self->gyro_offset = go, self->gyro_clip = gc, self->stopped = st;
    return 0;
}

/* The plant's state (25 floats, read) and the block's next n normals, or NULL: with an
 * exception when an argument does not qualify, without one when the block is short. */
static const double *sensors_normals(SensorsObject *self, PyObject *block, PyObject *at,
                                     int n, int64_t **at_out)
{
    const double *b = held_get(&self->h[SH_BLOCK], block, self->n_block, 'r', "block");
    if (!b) {
        if (!PyErr_Occurred())
            PyErr_SetString(PyExc_TypeError, "block: need a C-contiguous float64 array");
        return NULL;
    }
    int64_t *a = held_get(&self->h[SH_AT], at, 1, 'q', "at");
    if (!a)
        return NULL;
    if (*a < 0 || *a > self->n_block) {
        PyErr_Format(PyExc_ValueError, "NormalStream index %lld outside its block",
                     (long long)*a);
        return NULL;
    }
    if (*a + n > self->n_block)
        return NULL;
    *at_out = a;
    return b + *a;
}

static const double *sensors_state(SensorsObject *self, PyObject *y)
{
    const double *p = held_get(&self->h[SH_Y], y, 25, 'r', "y");
    if (!p && !PyErr_Occurred())
        PyErr_SetString(PyExc_TypeError, "y: need the plant's C-contiguous float64 state");
    return p;
}

/* _quantize's scalar form: floor(x * scale + offset + 0.5) saturated to 0..max; -1 with
 * ValueError for a value that is not finite (scales._check_finite_scalar's message). */
static long quantize(double x, double scale, double offset, long max, const char *name)
{
    if (!isfinite(x)) {
        PyObject *r = PyFloat_FromDouble(x);
        if (r) {
            PyObject *s = PyObject_Repr(r);
            if (s)
                PyErr_Format(PyExc_ValueError, "%s = %U is not finite", name, s);
            Py_XDECREF(s);
            Py_DECREF(r);
        }
        return -1;
    }
    double c = floor(x * scale + offset + 0.5);
    return c < 0.0 ? 0 : c > (double)max ? max : (long)c;
}

/* imu(y, block, at, gyro_y, gyro_e, bias, first) -> ((alpha codes), (spin), (gyro)) or None
 * (the block is short). SensorSuite.imu_codes with the draws in its order: the pots'
 * noise, the spins', the gyro filter's (first: its stationary start), the bias walk's.
 * The gyro's filter and bias arrays are updated in place, as GyroModel.measure does. */
static PyObject *Sensors_imu(SensorsObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (check_nargs(nargs, 7, "Sensors.imu") < 0)
        return NULL;
    const double *y = sensors_state(self, args[0]);
    if (!y)
        return NULL;
    int64_t *at = NULL;
    const double *n = sensors_normals(self, args[1], args[2], IMU_NORMALS, &at);
    if (!n)
        return PyErr_Occurred() ? NULL : Py_NewRef(Py_None);
    double *gy = held_get(&self->h[SH_GY], args[3], 3, 'w', "gyro_y");
    double *ge = gy ? held_get(&self->h[SH_GE], args[4], 3, 'w', "gyro_e") : NULL;
    double *gb = ge ? held_get(&self->h[SH_GB], args[5], 3, 'w', "bias") : NULL;
    int first = gb ? PyObject_IsTrue(args[6]) : -1;
    if (first < 0)
        return NULL;
    double a[4], w[4], g[3];
    for (int i = 0; i < 4; i++)   /* PotentiometerNoise.measure */
        a[i] = y[self->i_alpha + i] + n[i] * self->pot_sigma[i] + self->pot_offset[i];
    for (int i = 0; i < 4; i++)   /* |wbar| + WhiteNoise.sample */
        w[i] = fabs(y[self->i_wbar + i]) + n[4 + i] * self->spin_sigma[i];
    const double *om = y + self->i_omega;
    for (int i = 0; i < 3; i++) { /* GyroModel.measure, then RandomWalkBias.step */
        double d = n[8 + i];
        if (!self->filtered) {
            g[i] = om[i] + d * self->g_white;
        } else {
            if (first) {
                gy[i] = om[i];
                ge[i] = d * self->g_sigma;
            } else {
                gy[i] = gy[i] * self->g_a;
                gy[i] = gy[i] + (1.0 - self->g_a) * om[i];
                ge[i] = ge[i] * self->g_a;
                ge[i] = ge[i] + d * self->g_k;
            }
            g[i] = gy[i] + ge[i];
        }
        gb[i] = gb[i] + n[11 + i] * self->walk[i];
        g[i] = g[i] + gb[i];
    }
    *at += IMU_NORMALS;
    long long ac[4], wc[4], gc[3];
    for (int i = 0; i < 4; i++)
        if ((ac[i] = quantize(a[i], self->alpha_scale, self->alpha_offset, 1023,
                              "alpha_rad")) < 0)
            return NULL;
    for (int i = 0; i < 4; i++) {
        if ((wc[i] = quantize(fabs(w[i]), self->spin_scale, 0.0, 255, "wbar_rad_s")) < 0)
            return NULL;
        double wt = y[self->i_wbar + i]; /* a BL-Ctrl reads a stopped motor as 0 */
        if (-self->stopped < wt && wt < self->stopped)
            wc[i] = 0;
    }
    for (int i = 0; i < 3; i++) {
        double c = self->gyro_clip, v = g[i];
        v = v < -c ? -c : v > c ? c : v;
        if ((gc[i] = quantize(v, self->gyro_scale, self->gyro_offset, 1023,
                              "omega_rad_s")) < 0)
            return NULL;
    }
    PyObject *ta = num_tuple(NULL, ac, 4), *tw = ta ? num_tuple(NULL, wc, 4) : NULL;
    PyObject *tg = tw ? num_tuple(NULL, gc, 3) : NULL;
    if (!tg) {
        Py_XDECREF(ta);
        Py_XDECREF(tw);
        return NULL;
    }
    return tuple_of(3, (PyObject *[]){ta, tw, tg});
}

/* sensors.py _exp_so3_into: Rodrigues' formula, row-major */
static void exp_so3_rows(double wx, double wy, double wz, double R[9])
{
    double th2 = wx * wx + wy * wy + wz * wz, a, b;
    if (th2 < 1e-16) {
        a = 1.0 - th2 / 6.0, b = 0.5 - th2 / 24.0;
    } else {
        double th = sqrt(th2);
        a = sin(th) / th, b = (1.0 - cos(th)) / th2;
    }
    R[0] = 1.0 - b * (wy * wy + wz * wz);
    R[4] = 1.0 - b * (wx * wx + wz * wz);
    R[8] = 1.0 - b * (wx * wx + wy * wy);
    R[1] = -a * wz + b * wx * wy;
    R[3] = a * wz + b * wx * wy;
    R[2] = a * wy + b * wx * wz;
    R[6] = -a * wy + b * wx * wz;
    R[5] = -a * wx + b * wy * wz;
    R[7] = a * wx + b * wy * wz;
}

/* so3.R_to_quat (Shepperd's method, w >= 0) */
static void R_to_quat_rows(const double *R, double q[4])
{
    double tr = R[0] + R[4] + R[8], s;
    if (tr > 0) {
        s = sqrt(tr + 1.0) * 2;
        q[0] = 0.25 * s, q[1] = (R[7] - R[5]) / s, q[2] = (R[2] - R[6]) / s;
        q[3] = (R[3] - R[1]) / s;
    } else if (R[0] > R[4] && R[0] > R[8]) {
        s = sqrt(1.0 + R[0] - R[4] - R[8]) * 2;
        q[0] = (R[7] - R[5]) / s, q[1] = 0.25 * s, q[2] = (R[1] + R[3]) / s;
        q[3] = (R[2] + R[6]) / s;
    } else if (R[4] > R[8]) {
        s = sqrt(1.0 + R[4] - R[0] - R[8]) * 2;
        q[0] = (R[2] - R[6]) / s, q[1] = (R[1] + R[3]) / s, q[2] = 0.25 * s;
        q[3] = (R[5] + R[7]) / s;
    } else {
        s = sqrt(1.0 + R[8] - R[0] - R[4]) * 2;
        q[0] = (R[3] - R[1]) / s, q[1] = (R[2] + R[6]) / s, q[2] = (R[5] + R[7]) / s;
        q[3] = 0.25 * s;
    }
    if (!(q[0] >= 0))
        for (int i = 0; i < 4; i++)
            q[i] = -q[i];
}

/* mocap(y, block, at) -> ((p_W), (q_WB)) or None (the block is short): the origin O_B's
 * position (Plant.p_origin_W) and R_WB with MocapNoise's draws, as a quaternion. */
static PyObject *Sensors_mocap(SensorsObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (check_nargs(nargs, 3, "Sensors.mocap") < 0)
        return NULL;
    const double *y = sensors_state(self, args[0]);
    if (!y)
        return NULL;
    int64_t *at = NULL;
    const double *d = sensors_normals(self, args[1], args[2], MOCAP_NORMALS, &at);
    if (!d)
        return PyErr_Occurred() ? NULL : Py_NewRef(Py_None);
    const double *q = y + self->i_q;
    double R[9], dR[9], Rm[9], p[3], qm[4];
    quat_rows(q[0], q[1], q[2], q[3], R);
    for (int i = 0; i < 3; i++) {
        p[i] = y[self->i_p + i];
        if (self->marker_on)
            p[i] = p[i] + (R[3 * i] * self->marker[0] + R[3 * i + 1] * self->marker[1] +
                           R[3 * i + 2] * self->marker[2]);
        p[i] = p[i] + self->sp * d[i];
    }
    exp_so3_rows(self->sr * d[3], self->sr * d[4], self->sr * d[5], dR);
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++)
            Rm[3 * i + j] = R[3 * i] * dR[j] + R[3 * i + 1] * dR[3 + j] + R[3 * i + 2] * dR[6 + j];
    R_to_quat_rows(Rm, qm);
    *at += MOCAP_NORMALS;
    PyObject *tp = num_tuple(p, NULL, 3), *tq = tp ? num_tuple(qm, NULL, 4) : NULL;
    if (!tq) {
        Py_XDECREF(tp);
        return NULL;
    }
    return tuple_of(2, (PyObject *[]){tp, tq});
}

static PyMethodDef Sensors_methods[] = {
    {"imu", (PyCFunction)(void (*)(void))Sensors_imu, METH_FASTCALL,
     "imu(y, block, at, gyro_y, gyro_e, bias, first) -> (alpha, spin, gyro codes) or None."},
    {"mocap", (PyCFunction)(void (*)(void))Sensors_mocap, METH_FASTCALL,
     "mocap(y, block, at) -> (p_W, q_WB) or None (the block is short)."},
    {NULL, NULL, 0, NULL},
};

static PyTypeObject SensorsType = {
    PyVarObject_HEAD_INIT(NULL, 0).tp_name = "holofc._native.Sensors",
    .tp_basicsize = sizeof(SensorsObject),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "SensorSuite's IMU codes and mocap pose on the plant's state (sensors_sim.py).",
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)Sensors_init,
    .tp_dealloc = (destructor)Sensors_dealloc,
    .tp_methods = Sensors_methods,
};

/* -------------------------------------------------------------- mocap encode */

static void le_u32(unsigned char *b, uint32_t v)
{
    b[0] = (unsigned char)v, b[1] = (unsigned char)(v >> 8), b[2] = (unsigned char)(v >> 16);
    b[3] = (unsigned char)(v >> 24);
}

static void le_f32(unsigned char *b, float f)
{
    uint32_t u;
    memcpy(&u, &f, 4);
    le_u32(b, u);
}

/* mocap_encode(seq, t_ns, p_W, q_WB, valid) -> the 44-byte payload, or None where
 * protocol.mocap.encode raises (it says why): seq in 0..2**32-1, t_ns an int64, three
 * and four finite floats that fit float32, and when valid a quaternion norm within
 * QUAT_NORM_TOL (1e-3) of 1, summed in its order. */
static PyObject *mocap_encode(PyObject *mod, PyObject *const *args, Py_ssize_t nargs)
{
    if (check_nargs(nargs, 5, "mocap_encode") < 0)
        return NULL;
    if (!PyLong_Check(args[0]) || !PyLong_Check(args[1]))
        Py_RETURN_NONE;
    int overflow = 0;
    long long seq = PyLong_AsLongLongAndOverflow(args[0], &overflow);
    if (seq == -1 && PyErr_Occurred())
        return NULL;
    if (overflow || seq < 0 || seq > 0xFFFFFFFFLL)
        Py_RETURN_NONE;
    long long t_ns = PyLong_AsLongLongAndOverflow(args[1], &overflow);
    if (t_ns == -1 && PyErr_Occurred())
        return NULL;
    if (overflow)
        Py_RETURN_NONE;
    double v[7];
    for (int k = 0; k < 2; k++) {
        PyObject *s = PySequence_Fast(args[2 + k], "p_W / q_WB");
        if (!s)
            return NULL;
        Py_ssize_t want = k ? 4 : 3;
        if (PySequence_Fast_GET_SIZE(s) != want) {
            Py_DECREF(s);
            Py_RETURN_NONE;
        }
        for (Py_ssize_t i = 0; i < want; i++) {
            double d = PyFloat_AsDouble(PySequence_Fast_GET_ITEM(s, i));
            if (d == -1.0 && PyErr_Occurred()) {
                Py_DECREF(s);
                return NULL;
            }
            v[(k ? 3 : 0) + i] = d;
        }
        Py_DECREF(s);
    }
    int valid = PyObject_IsTrue(args[4]);
    if (valid < 0)
        return NULL;
    for (int i = 0; i < 7; i++)
        if (!isfinite(v[i]) || isinf((float)v[i]))
            Py_RETURN_NONE;
    if (valid) {
        double *q = v + 3;
        if (fabs(sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]) - 1.0) > 1e-3)
            Py_RETURN_NONE;
    }
    unsigned char b[44];
    b[0] = 1; /* VERSION */
    b[1] = valid ? 1 : 0;
    b[2] = b[3] = 0;
    le_u32(b + 4, (uint32_t)seq);
    le_u32(b + 8, (uint32_t)((uint64_t)t_ns & 0xFFFFFFFFu));
    le_u32(b + 12, (uint32_t)((uint64_t)t_ns >> 32));
    for (int i = 0; i < 7; i++)
        le_f32(b + 16 + 4 * i, (float)v[i]);
    return PyBytes_FromStringAndSize((const char *)b, 44);
}

/* -------------------------------------------------------------------- Boards */

/* firmware/sim/logic_py.c's prototypes (its states are opaque here, as in ctypes) */
typedef size_t (*uc_py_step_fn)(void *s, uint32_t now_ms, const uint8_t *rx, size_t n,
                                uint8_t *flags, uint8_t motor_code[4], uint16_t alpha_code[4],
                                uint8_t *tx, size_t tx_cap, size_t *tx_len);
typedef size_t (*view_fn)(const void *s, uint32_t *out, size_t cap);
typedef int (*imu_py_tick_due_fn)(void *s, uint32_t now_ms);
typedef size_t (*imu_py_frames_fn)(void *s, uint32_t now_ms, const uint16_t alpha_code[4],
                                   const uint8_t spin_code[4], const uint16_t gyro_code[3],
                                   uint8_t *tx, size_t cap);

#define UC_VIEW_N 26
#define BOARD_TX 4096 /* what emu_boards' ctypes path passes uc_py_step */

typedef struct {
    PyObject_HEAD
    uc_py_step_fn uc_step;
    view_fn uc_view;
    imu_py_tick_due_fn imu_tick_due;
    imu_py_frames_fn imu_frames;
    size_t uc_size, imu_size;
    size_t uc_tx_max;
} BoardsObject;

static void *fn_address(PyObject *o, const char *what)
{
    void *p = PyLong_AsVoidPtr(o);
    if (!p && !PyErr_Occurred())
        PyErr_Format(PyExc_ValueError, "Boards: %s is a NULL address", what);
    return p;
}

/* Boards(uc_py_step, uc_py_view, imu_py_tick_due, imu_py_frames, uc_size, imu_size,
 * uc_tx_max): the addresses of the loaded logic library's functions and its sizes */
static int Boards_init(BoardsObject *self, PyObject *args, PyObject *kw)
{
    PyObject *a[4];
    Py_ssize_t us, is, tm;
    if (!PyArg_ParseTuple(args, "OOOOnnn", &a[0], &a[1], &a[2], &a[3], &us, &is, &tm))
        return -1;
    void *p[4];
    static const char *const names[4] = {"uc_py_step", "uc_py_view", "imu_py_tick_due",
                                         "imu_py_frames"};
    for (int i = 0; i < 4; i++)
        if (!(p[i] = fn_address(a[i], names[i])))
            return -1;
    if (us <= 0 || is <= 0 || tm <= 0 || tm > BOARD_TX) {
        PyErr_SetString(PyExc_ValueError, "Boards: bad sizes");
        return -1;
    }
    self->uc_step = (uc_py_step_fn)p[0];
    self->uc_view = (view_fn)p[1];
    self->imu_tick_due = (imu_py_tick_due_fn)p[2];
    self->imu_frames = (imu_py_frames_fn)p[3];
    self->uc_size = (size_t)us, self->imu_size = (size_t)is, self->uc_tx_max = (size_t)tm;
    return 0;
}

/* a board's state: a writable buffer of exactly its struct's size */
static void *board_state(PyObject *o, Py_buffer *v, size_t size, const char *what)
{
    if (PyObject_GetBuffer(o, v, PyBUF_WRITABLE | PyBUF_C_CONTIGUOUS) < 0)
        return NULL;
    if ((size_t)v->len < size) {
        PyBuffer_Release(v);
        PyErr_Format(PyExc_ValueError, "%s: the state buffer is %zd bytes, the board's %zu",
                     what, v->len, size);
        return NULL;
    }
    return v->buf;
}

/* A Boards call's common arguments: nargs checked, args[1] the ms clock into *now (the
 * Python int's low 32 bits, as emu_boards' now_ms & 0xFFFFFFFF), args[0] the state held
 * in *sv (released by the caller). NULL with an exception. */
static void *board_begin(PyObject *const *args, Py_ssize_t nargs, Py_ssize_t want,
                         const char *what, size_t size, Py_buffer *sv, uint32_t *now)
{
    if (check_nargs(nargs, want, what) < 0)
        return NULL;
    unsigned long long u = PyLong_AsUnsignedLongLongMask(args[1]);
    if (u == (unsigned long long)-1 && PyErr_Occurred())
        return NULL;
    *now = (uint32_t)u;
    return board_state(args[0], sv, size, what);
}

static PyObject *uc_view_tuple(BoardsObject *self, const void *s)
{
    uint32_t v[UC_VIEW_N];
    size_t n = self->uc_view(s, v, UC_VIEW_N);
    if (n != UC_VIEW_N)
        return PyErr_Format(PyExc_RuntimeError, "uc_py_view gave %zu values, expected %d", n,
                            UC_VIEW_N);
    long long k[UC_VIEW_N];
    for (int i = 0; i < UC_VIEW_N; i++)
        k[i] = v[i];
    return num_tuple(NULL, k, UC_VIEW_N);
}

/* uc_view(state) -> the 26 values of uc_py_view */
static PyObject *Boards_uc_view(BoardsObject *self, PyObject *st)
{
    Py_buffer v;
    void *s = board_state(st, &v, self->uc_size, "uc_view");
    if (!s)
        return NULL;
    PyObject *r = uc_view_tuple(self, s);
    PyBuffer_Release(&v);
    return r;
}

/* uc_step(state, now_ms, rx) -> (flags, motor codes, tilt codes or None, [UC_STATUS
 * frames], view): UcBoard.step's loop of uc_py_step calls over rx, at now_ms, and the
 * state's view after it */
static PyObject *Boards_uc_step(BoardsObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    Py_buffer sv, rv;
    uint32_t now;
    void *s = board_begin(args, nargs, 3, "Boards.uc_step", self->uc_size, &sv, &now);
    if (!s)
        return NULL;
    if (PyObject_GetBuffer(args[2], &rv, PyBUF_SIMPLE) < 0) {
        PyBuffer_Release(&sv);
        return NULL;
    }
    const uint8_t *rx = rv.buf;
    size_t len = (size_t)rv.len, off = 0;
    uint8_t flags_all = 0, motor[4] = {0, 0, 0, 0};
    uint16_t alpha[4] = {0, 0, 0, 0};
    uint8_t tx[BOARD_TX];
    PyObject *frames = PyList_New(0), *res = NULL;
    if (!frames)
        goto done;
    do {
        uint8_t flags = 0;
        size_t n = 0;
        off += self->uc_step(s, now, rx + off, len - off, &flags, motor, alpha, tx, BOARD_TX, &n);
        flags_all |= flags;
        for (size_t k = 0; k < n;) { /* UC_STATUS frames, LEN at offset 5 */
            size_t end = n - k < 8 ? n + 1 : k + 8 + tx[k + 5];
            if (end > n) {
                PyErr_SetString(PyExc_RuntimeError, "uc_py_step: a frame runs past its tx");
                goto done;
            }
            PyObject *f = PyBytes_FromStringAndSize((const char *)tx + k, (Py_ssize_t)(end - k));
            if (!f || PyList_Append(frames, f) < 0) {
                Py_XDECREF(f);
                goto done;
            }
            Py_DECREF(f);
            k = end;
        }
    } while (off < len);
    long long mc[4] = {motor[0], motor[1], motor[2], motor[3]};
    long long ac[4] = {alpha[0], alpha[1], alpha[2], alpha[3]};
    PyObject *tm = num_tuple(NULL, mc, 4);
    PyObject *ta = tm ? (flags_all & 2 ? num_tuple(NULL, ac, 4) : Py_NewRef(Py_None)) : NULL;
    PyObject *vw = ta ? uc_view_tuple(self, s) : NULL;
    if (!vw) {
        Py_XDECREF(tm);
        Py_XDECREF(ta);
        goto done;
    }
    res = tuple_of(5, (PyObject *[]){PyLong_FromLong(flags_all), tm, ta, Py_NewRef(frames), vw});
done:
    Py_XDECREF(frames);
    PyBuffer_Release(&rv);
    PyBuffer_Release(&sv);
    return res;
}

/* imu_tick_due(state, now_ms) -> bool */
static PyObject *Boards_imu_tick_due(BoardsObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    Py_buffer sv;
    uint32_t now;
    void *s = board_begin(args, nargs, 2, "Boards.imu_tick_due", self->imu_size, &sv, &now);
    if (!s)
        return NULL;
    int due = self->imu_tick_due(s, now);
    PyBuffer_Release(&sv);
    return PyBool_FromLong(due);
}

static int board_codes(PyObject *o, long *dst, int n, long top, const char *name)
{
    PyObject *s = PySequence_Fast(o, name);
    if (!s)
        return -1;
    Py_ssize_t len = PySequence_Fast_GET_SIZE(s);
    if (len != n) {
        Py_DECREF(s);
        PyErr_Format(PyExc_ValueError, "ImuBoard.frames: %s has %zd codes, expected %d", name,
                     len, n);
        return -1;
    }
    for (int k = 0; k < n; k++) {
        long c = PyLong_AsLong(PySequence_Fast_GET_ITEM(s, k));
        if (c == -1 && PyErr_Occurred()) {
            Py_DECREF(s);
            return -1;
        }
        if (c < 0 || c > top) {
            Py_DECREF(s);
            PyErr_Format(PyExc_ValueError, "ImuBoard.frames: %s[%d] = %ld out of range 0..%ld",
                         name, k, c, top);
            return -1;
        }
        dst[k] = c;
    }
    Py_DECREF(s);
    return 0;
}

/* imu_frames(state, now_ms, alpha codes, spin codes, gyro codes) -> [IMU_DATA] or
 * [IMU_DATA, IMU_STATUS]: ImuBoard.frames's imu_py_frames call, with its range checks */
static PyObject *Boards_imu_frames(BoardsObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    Py_buffer sv;
    uint32_t now;
    void *s = board_begin(args, nargs, 5, "Boards.imu_frames", self->imu_size, &sv, &now);
    if (!s)
        return NULL;
    long a[4], w[4], g[3];
    if (board_codes(args[2], a, 4, 1023, "alpha_code") < 0 ||
        board_codes(args[3], w, 4, 255, "spin_code") < 0 ||
        board_codes(args[4], g, 3, 1023, "gyro_code") < 0) {
        PyBuffer_Release(&sv);
        return NULL;
    }
    uint16_t ac[4], gc[3];
    uint8_t wc[4], tx[96];
    for (int i = 0; i < 4; i++)
        ac[i] = (uint16_t)a[i], wc[i] = (uint8_t)w[i];
    for (int i = 0; i < 3; i++)
        gc[i] = (uint16_t)g[i];
    size_t n = self->imu_frames(s, now, ac, wc, gc, tx, sizeof tx);
    PyBuffer_Release(&sv);
    if (n < 21 || n > sizeof tx)
        return PyErr_Format(PyExc_RuntimeError, "imu_py_frames wrote %zu bytes", n);
    PyObject *d = PyBytes_FromStringAndSize((const char *)tx, 21); /* IMU_DATA: 8 + 13 */
    PyObject *st = d && n > 21 ? PyBytes_FromStringAndSize((const char *)tx + 21,
                                                           (Py_ssize_t)(n - 21)) : NULL;
    if (!d || (n > 21 && !st)) {
        Py_XDECREF(d);
        return NULL;
    }
    return st ? Py_BuildValue("[NN]", d, st) : Py_BuildValue("[N]", d);
}

static PyMethodDef Boards_methods[] = {
    {"uc_step", (PyCFunction)(void (*)(void))Boards_uc_step, METH_FASTCALL,
     "uc_step(state, now_ms, rx) -> (flags, motor, tilt or None, frames, view)."},
    {"uc_view", (PyCFunction)Boards_uc_view, METH_O, "uc_view(state) -> uc_py_view's 26."},
    {"imu_tick_due", (PyCFunction)(void (*)(void))Boards_imu_tick_due, METH_FASTCALL,
     "imu_tick_due(state, now_ms) -> bool."},
    {"imu_frames", (PyCFunction)(void (*)(void))Boards_imu_frames, METH_FASTCALL,
     "imu_frames(state, now_ms, alpha, spin, gyro codes) -> [IMU_DATA(, IMU_STATUS)]."},
    {NULL, NULL, 0, NULL},
};

static PyTypeObject BoardsType = {
    PyVarObject_HEAD_INIT(NULL, 0).tp_name = "holofc._native.Boards",
    .tp_basicsize = sizeof(BoardsObject),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "The boards' logic library (firmware/sim/logic_py.c) called by address.",
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)Boards_init,
    .tp_methods = Boards_methods,
};

/* -------------------------------------------------------------- truth errors */

/* truth_errors(y, R_WD, p_W) -> (angle, |e_P|, e_R x, y, z): holofc/sim/lockstep.py
 * _TruthMonitor's errors on the plant's state y (25 floats) against the reference: the
 * angle of R_WB^T R_WD from its trace (clipped into acos's domain), |p_W - p| and
 * e_R = 0.5 vee(M - M^T) of M = R_WB^T R_WD, summed in _truth_errors_py's order. */
static PyObject *truth_errors(PyObject *mod, PyObject *const *args, Py_ssize_t nargs)
{
    if (check_nargs(nargs, 3, "truth_errors") < 0)
        return NULL;
    double y[25], D[9], p[3], R[9];
    if (read_doubles(args[0], y, 25, "y") < 0 || read_doubles(args[1], D, 9, "R_WD") < 0 ||
        read_doubles(args[2], p, 3, "p_W") < 0)
        return NULL;
    quat_rows(y[6], y[7], y[8], y[9], R);
    double c = ((R[0] * D[0] + R[1] * D[1] + R[2] * D[2] + R[3] * D[3] + R[4] * D[4] +
                 R[5] * D[5] + R[6] * D[6] + R[7] * D[7] + R[8] * D[8]) - 1.0) / 2.0;
    double ang = acos(c < -1.0 ? -1.0 : c > 1.0 ? 1.0 : c);
    double ex = p[0] - y[0], ey = p[1] - y[1], ez = p[2] - y[2];
    double en = sqrt(ex * ex + ey * ey + ez * ez);
#define TM(a, b) (R[a] * D[b] + R[3 + (a)] * D[3 + (b)] + R[6 + (a)] * D[6 + (b)])
    double e0 = 0.5 * (TM(2, 1) - TM(1, 2)), e1 = 0.5 * (TM(0, 2) - TM(2, 0));
    double e2 = 0.5 * (TM(1, 0) - TM(0, 1));
#undef TM
    return num_tuple((const double[]){ang, en, e0, e1, e2}, NULL, 5);
}
