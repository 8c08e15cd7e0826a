/*
 * holofc._native: the simulator's and the controller's inner loops, compiled.
 *
 * Each function here computes the equations of a Python definition that stays in the
 * tree as the readable form and the fallback when this module is not built
 * (HOLOFC_NATIVE=0 selects it on purpose):
 *
 *   Body.rhs        <- holofc/model/dynamics.py  VehicleModel.accelerations   (1')-(5)
 *                      (diagonal I_B, no aero terms; J(alpha) solved by cofactors)
 *   Body.tilt_jump  <- VehicleModel.tilt_jump_domega (momentum-conserving rate jump)
 *   Body.solve_inertia <- VehicleModel.solve_inertia (an angular impulse's rate change)
 *   Body.servo_input <- holofc/sim/plant.py  Plant.set_servo_input (ServoDynamics.velocity_jump,
 *                      then the tilt jump)
 *   Body.step       <- holofc/sim/plant.py  Plant.step_reference / Plant.derivative (RK4,
 *                      inputs held; servo (28) with rate limit and end stops, BL-Ctrl lag)
 *   Decoupling.update <- holofc/model/decoupling.py  Decoupling.update   (14)-(15), (24)
 *   weighted_solve  <- TrackingController._solve_qr, the A^+ step of (16), (23)
 *   Law.step        <- TrackingController.step up to the solve, (16)-(20), (23)
 *                      (TrackingController._law_inputs)
 *   Smith.step      <- holofc/control/servo.py  SmithPredictor.step (with _advance,
 *                      _substeps, _sat_step and B2's Butterworth2.step_floats); Smith.reset,
 *                      .set_gains <- SmithPredictor.reset, .set_gains
 *   Stack.step      <- holofc/control/stack.py  FlightStack.step: PoseEstimator.fill, B2 on
 *                      the measured alpha (Butterworth2), Law.control's computation, (27)
 *                      (TiltIntegrator.step), Smith.step's, the spins' square roots
 *   FrameDecoder    <- holofc/protocol/framing.py  FrameDecoder, the boards' own decoder
 *                      (firmware/common/protocol.c, via _codec.c); feed_si <- links.py
 *                      ImuInput.on_bytes
 *   mocap_take      <- holofc/control/estimator.py  PoseEstimator.on_mocap, the pose taken
 *                      through the gate (every other case returns to the Python method)
 *   Sensors, Boards, mocap_encode <- the emulated world's sensors, boards and mocap
 *                      publisher (holofc/sim/sensors_sim.py, emu_boards.py; _world.c's
 *                      header lists them)
 *   Mission.sample  <- holofc/control/mission.py  Mission.sample over _Move, _Warped, AsIs
 *                      (with Trajectory.values, EightShape / FixedPoint, Sinusoid /
 *                      SmoothStep / Constant, step7, step7_integral: trajectory.py)
 *
 * Where a Python form is on floats (the Smith predictor, the law's output side) the
 * operations are done in its order, and the extension is built with -ffp-contract=off,
 * so that the results agree with it to the last bit or so; against the numpy
 * definitions they agree to rounding (1e-12 to 1e-14).  tests/test_native.py and
 * tests/test_model.py pin them together.  Change both or neither.
 *
 * Arrays are passed as objects with the buffer protocol (numpy float64 arrays,
 * C-contiguous); read-only inputs may also be sequences of floats.
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <math.h>
#include <stdint.h>
#include <string.h>

#include <structmember.h>

#define MAXR 8 /* propeller groups */

/* A tuple of n new references, stolen; NULL (the others released) if any is NULL, with
 * its exception set. Py_BuildValue's "(N..)" without the format's parsing: that cost
 * 3.1k instructions a realistic step over its ~4.5 calls (tools/sim_profile.py). */
static PyObject *tuple_of(Py_ssize_t n, PyObject *const *items)
{
    PyObject *t = NULL;
    for (Py_ssize_t i = 0; i < n; i++)
        if (!items[i])
            goto fail;
    if (!(t = PyTuple_New(n)))
        goto fail;
    for (Py_ssize_t i = 0; i < n; i++)
        PyTuple_SET_ITEM(t, i, items[i]);
    return t;
fail:
    for (Py_ssize_t i = 0; i < n; i++)
        Py_XDECREF(items[i]);
    return NULL;
}

/* A tuple of n numbers: floats from d, or (d NULL) ints from k. */
static PyObject *num_tuple(const double *d, const long long *k, int n)
{
    PyObject *t = PyTuple_New(n);
    if (!t)
        return NULL;
    for (int i = 0; i < n; i++) {
        PyObject *o = d ? PyFloat_FromDouble(d[i]) : PyLong_FromLongLong(k[i]);
        if (!o) {
            Py_DECREF(t);
            return NULL;
        }
        PyTuple_SET_ITEM(t, i, o);
    }
    return t;
}

/* ---------------------------------------------------------------- attribute access */

/* attr_get / attr_set: PyObject_GetAttr / PyObject_SetAttr, and for an attribute kept in
 * a __slots__ slot (the per-tick classes: holofc.slotstate) the slot itself, read or
 * written at its offset.  The generic path costs ~150-250 instructions per attribute
 * (the type's MRO lookup through its cache, the descriptor call, a float or bool boxed
 * or looked up); the compiled tick reads and writes ~90 of them (tickcount's profile in
 * docs/operations.md).  The slot path is taken only where the generic one would reach
 * the same slot: a type with the generic tp_getattro / tp_setattro whose attribute
 * resolves to a writable object member descriptor (what __slots__ makes).  Each (type,
 * name) is looked up once and then checked by the type's version tag, which CPython
 * changes whenever the type or a base is modified, so a class attribute or property
 * added later is seen.  An unset slot, or anything else: the generic call (and its
 * error). */
#define SLOT_CACHE_N 256 /* direct-mapped; a collision only costs a lookup */
typedef struct {
    PyTypeObject *type;   /* not owned: the version tag identifies it (unique per type) */
    PyObject *name;       /* owned: its address cannot be reused while it is a key */
    unsigned int version; /* the type's tp_version_tag when the entry was made */
    Py_ssize_t offset;    /* the slot's offset, or -1: not a slot (the generic call) */
} SlotEntry;
static SlotEntry slot_cache[SLOT_CACHE_N];

static Py_ssize_t slot_offset(PyObject *o, PyObject *name)
{
    PyTypeObject *t = Py_TYPE(o);
    uintptr_t h = (((uintptr_t)t >> 4) ^ ((uintptr_t)name >> 3)) * (uintptr_t)0x9E3779B1u;
    SlotEntry *e = &slot_cache[(h >> 8) & (SLOT_CACHE_N - 1)];
    if (e->type == t && e->name == name && e->version != 0 && e->version == t->tp_version_tag)
        return e->offset;
    if (t->tp_getattro != PyObject_GenericGetAttr || t->tp_setattro != PyObject_GenericSetAttr)
        return -1;
    PyObject *d = _PyType_Lookup(t, name); /* borrowed; assigns the version tag */
    unsigned int version = t->tp_version_tag;
    if (version == 0 || !PyType_HasFeature(t, Py_TPFLAGS_VALID_VERSION_TAG))
        return -1; /* (no tag: nothing to validate an entry by) */
    Py_ssize_t off = -1;
    if (d && Py_IS_TYPE(d, &PyMemberDescr_Type)) {
        PyMemberDef *m = ((PyMemberDescrObject *)d)->d_member;
        if (m->type == T_OBJECT_EX && !(m->flags & READONLY))
            off = m->offset;
    }
    Py_INCREF(name);
    Py_XSETREF(e->name, name);
    e->type = t;
    e->version = version;
    e->offset = off;
    return off;
}

/* o.name, a new reference (NULL with an exception set) */
static PyObject *attr_get(PyObject *o, PyObject *name)
{
    Py_ssize_t off = slot_offset(o, name);
    if (off >= 0) {
        PyObject *v = *(PyObject **)((char *)o + off);
        if (v) {
            Py_INCREF(v);
            return v;
        }
    }
    return PyObject_GetAttr(o, name); /* (an unset slot: its AttributeError) */
}

/* o.name = v (v borrowed), 0 or -1 with an exception set */
static int attr_set(PyObject *o, PyObject *name, PyObject *v)
{
    Py_ssize_t off = slot_offset(o, name);
    if (off >= 0 && v) {
        PyObject **slot = (PyObject **)((char *)o + off);
        Py_INCREF(v);
        Py_XSETREF(*slot, v);
        return 0;
    }
    return PyObject_SetAttr(o, name, v);
}

/* ---------------------------------------------------------------- argument helpers */

static int is_f64(const Py_buffer *v)
{
    const char *f = v->format;
    return f && (strcmp(f, "d") == 0 || strcmp(f, "@d") == 0 || strcmp(f, "=d") == 0 ||
                 strcmp(f, "<d") == 0);
}

/* Copy n doubles from a float64 buffer (any strides) or a sequence of numbers into dst. */
static int read_doubles(PyObject *o, double *dst, Py_ssize_t n, const char *what)
{
    Py_ssize_t nbytes = n * (Py_ssize_t)sizeof(double);
    if (PyObject_CheckBuffer(o)) {
        Py_buffer v;
        if (PyObject_GetBuffer(o, &v, PyBUF_FULL_RO) == 0) {
            int rc = 1; /* 1: not usable as a buffer, try the sequence protocol */
            if (is_f64(&v)) {
                if (PyBuffer_IsContiguous(&v, 'C') && v.len >= nbytes) {
                    memcpy(dst, v.buf, (size_t)nbytes);
                    rc = 0;
                } else if (v.len == nbytes) {
                    rc = PyBuffer_ToContiguous(dst, &v, nbytes, 'C');
                } else {
                    PyErr_Format(PyExc_ValueError, "%s: need %zd float64 values, got %zd",
                                 what, n, v.len / (Py_ssize_t)sizeof(double));
                    rc = -1;
                }
            }
            PyBuffer_Release(&v);
            if (rc <= 0)
                return rc;
        } else {
            PyErr_Clear();
        }
    }
    PyObject *seq = PySequence_Fast(o, what);
    if (!seq)
        return -1;
    if (PySequence_Fast_GET_SIZE(seq) < n) {
        Py_DECREF(seq);
        PyErr_Format(PyExc_ValueError, "%s: need %zd values", what, n);
        return -1;
    }
    PyObject **items = PySequence_Fast_ITEMS(seq);
    for (Py_ssize_t i = 0; i < n; i++) {
        double d = PyFloat_AsDouble(items[i]);
        if (d == -1.0 && PyErr_Occurred()) {
            Py_DECREF(seq);
            return -1;
        }
        dst[i] = d;
    }
    Py_DECREF(seq);
    return 0;
}

/* A writable float64 C-contiguous buffer of at least n doubles. */
static double *get_out(PyObject *o, Py_buffer *v, Py_ssize_t n, const char *what)
{
    if (PyObject_GetBuffer(o, v, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | PyBUF_WRITABLE) < 0) {
        PyErr_Format(PyExc_TypeError, "%s: need a writable float64 array", what);
        return NULL;
    }
    if (!is_f64(v) || v->len < n * (Py_ssize_t)sizeof(double)) {
        PyBuffer_Release(v);
        PyErr_Format(PyExc_TypeError, "%s: need a float64 array of >= %zd values", what, n);
        return NULL;
    }
    return (double *)v->buf;
}

static int check_nargs(Py_ssize_t nargs, Py_ssize_t want, const char *name)
{
    if (nargs != want) {
        PyErr_Format(PyExc_TypeError, "%s() takes %zd arguments (%zd given)", name, want, nargs);
        return -1;
    }
    return 0;
}

/* Per-rotor records: a sequence of 1..MAXR records of `width` floats each into
 * out[i][0..width-1]; returns the number of records, or -1 with an exception set. */
static int read_records(PyObject *rotors, int width, double out[MAXR][16])
{
    PyObject *seq = PySequence_Fast(rotors, "rotors: a sequence of float records");
    if (!seq)
        return -1;
    Py_ssize_t n = PySequence_Fast_GET_SIZE(seq);
    if (n < 1 || n > MAXR) {
        Py_DECREF(seq);
        PyErr_Format(PyExc_ValueError, "rotors: 1..%d records, got %zd", MAXR, n);
        return -1;
    }
    for (Py_ssize_t i = 0; i < n; i++) {
        if (read_doubles(PySequence_Fast_GET_ITEM(seq, i), out[i], width, "rotor record") < 0) {
            Py_DECREF(seq);
            return -1;
        }
    }
    Py_DECREF(seq);
    return (int)n;
}

/* so3.quat_to_R_rows: R of a unit quaternion (w, x, y, z), row-major (no normalizing) */
static void quat_rows(double w, double x, double y, double z, double R[9])
{
    R[0] = 1 - 2 * (y * y + z * z);
    R[1] = 2 * (x * y - w * z);
    R[2] = 2 * (x * z + w * y);
    R[3] = 2 * (x * y + w * z);
    R[4] = 1 - 2 * (x * x + z * z);
    R[5] = 2 * (y * z - w * x);
    R[6] = 2 * (x * z - w * y);
    R[7] = 2 * (y * z + w * x);
    R[8] = 1 - 2 * (x * x + y * y);
}

/* A buffer held from one call to the next. Acquiring a numpy array's buffer costs
 * ~600 instructions (numpy builds its format and shape info each time): a method
 * called every tick with the same arrays keeps each argument's buffer, and acquires
 * it again only when a different object comes in that place. The reference held keeps
 * the object alive (its identity cannot be reused) and the export keeps numpy from
 * resizing it, so the pointer stays valid. */
typedef struct {
    PyObject *obj;
    Py_buffer view;
    char kind;     /* 'r' read (float64, >= n), 'w' write (float64, >= n), or get_out_kind's */
    Py_ssize_t n;
} HeldBuf;

static void held_release(HeldBuf *h)
{
    if (h->obj) {
        PyBuffer_Release(&h->view);
        Py_CLEAR(h->obj);
    }
}

static void *get_out_kind(PyObject *o, Py_buffer *v, Py_ssize_t n, char kind, const char *what);

/* The held pointer for o, acquiring it when o is not the object held (kind as in
 * HeldBuf; n the values needed). NULL with an exception when o does not qualify; with
 * kind 'r', NULL without one when o is no C-contiguous float64 buffer (read it as a
 * sequence instead). */
static void *held_get(HeldBuf *h, PyObject *o, Py_ssize_t n, char kind, const char *what)
{
    if (o == h->obj && n <= h->n && kind == h->kind)
        return h->view.buf;
    held_release(h);
    Py_buffer v;
    void *p;
    if (kind == 'r') {
        if (!PyObject_CheckBuffer(o))
            return NULL;
        if (PyObject_GetBuffer(o, &v, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT) < 0) {
            PyErr_Clear();
            return NULL;
        }
        if (!is_f64(&v) || v.len < n * (Py_ssize_t)sizeof(double)) {
            PyBuffer_Release(&v);
            return NULL;
        }
        p = v.buf;
    } else if (kind == 'w') {
        p = get_out(o, &v, n, what);
    } else {
        p = get_out_kind(o, &v, n, kind, what);
    }
    if (!p)
        return NULL;
    h->view = v;
    h->obj = o;
    Py_INCREF(o);
    h->kind = kind;
    h->n = n;
    return p;
}

/* read_doubles through a held buffer: numpy arrays once, sequences every time */
static int held_read(HeldBuf *h, PyObject *o, double *dst, Py_ssize_t n, const char *what)
{
    const double *p = held_get(h, o, n, 'r', what);
    if (p) {
        memcpy(dst, p, (size_t)n * sizeof(double));
        return 0;
    }
    return read_doubles(o, dst, n, what);
}

static void held_release_all(HeldBuf *h, int n)
{
    for (int i = 0; i < n; i++)
        held_release(&h[i]);
}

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

/* ---------------------------------------------------------------------- Decoupling */

typedef struct {
    PyObject_HEAD
    int n;
    double z0[MAXR][3], y0[MAXR][3], oz0[MAXR][3], oy0[MAXR][3], sigma[MAXR];
    double c3, c2, c1, d3, d2, d1;
    double ix, iy, iz, inv_m, gW[3];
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
            self->z0[i][k] = r[i][k];
            self->y0[i][k] = r[i][3 + k];
            self->oz0[i][k] = r[i][6 + k];
            self->oy0[i][k] = r[i][9 + k];
        }
        self->sigma[i] = r[i][12];
    }
    self->n = n;
    double t[3], q[3], ib[3];
    if (read_doubles(cT, t, 3, "c_T") < 0 || read_doubles(cQ, q, 3, "c_Q") < 0 ||
        read_doubles(IBi, ib, 3, "I_B_inv") < 0 || read_doubles(gW, self->gW, 3, "g_W") < 0)
        return -1;
    self->c3 = t[0], self->c2 = t[1], self->c1 = t[2];
    self->d3 = q[0], self->d2 = q[1], self->d1 = q[2];
    self->ix = ib[0], self->iy = ib[1], self->iz = ib[2];
    self->inv_m = inv_m;
    return 0;
}

/* update(alpha, w, R_WB, omega_B, out): Decoupling.update.  out (flat float64):
 * A (6 x 2n, row-major) | b (6) | p_ddot_W (3) | omega_dot_B (3) | F_B (3) | tau_B (3). */
static void dec_update_core(const DecObject *self, const double *alpha, const double *w,
                            const double *R, const double *om, double *o)
{
    int n = self->n, m = 2 * n;
    double r00 = R[0], r01 = R[1], r02 = R[2], r10 = R[3], r11 = R[4], r12 = R[5];
    double r20 = R[6], r21 = R[7], r22 = R[8];
    double c3 = self->c3, c2 = self->c2, c1 = self->c1, d3 = self->d3, d2 = self->d2,
           d1 = self->d1;
    double ix = self->ix, iy = self->iy, iz = self->iz;
    double im = self->inv_m;
    double *A0 = o, *A1 = o + m, *A2 = o + 2 * m, *A3 = o + 3 * m, *A4 = o + 4 * m,
           *A5 = o + 5 * m;
    double Fx = 0, Fy = 0, Fz = 0, Tx = 0, Ty = 0, Tz = 0;
    for (int i = 0; i < n; i++) {
        const double *z0 = self->z0[i], *y0 = self->y0[i], *oz0 = self->oz0[i],
                     *oy0 = self->oy0[i];
        double sg = self->sigma[i];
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
    pdd[0] = self->gW[0] + (r00 * Fx + r01 * Fy + r02 * Fz) * im;
    pdd[1] = self->gW[1] + (r10 * Fx + r11 * Fy + r12 * Fz) * im;
    pdd[2] = self->gW[2] + (r20 * Fx + r21 * Fy + r22 * Fz) * im;
    od[0] = ix * Tx, od[1] = iy * Ty, od[2] = iz * Tz;
    F[0] = Fx, F[1] = Fy, F[2] = Fz;
    T[0] = Tx, T[1] = Ty, T[2] = Tz;
}

static PyObject *Dec_update(DecObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (check_nargs(nargs, 5, "update") < 0)
        return NULL;
    int n = self->n, m = 2 * n;
    double alpha[MAXR], w[MAXR], R[9], om[3];
    if (read_doubles(args[0], alpha, n, "alpha") < 0 || read_doubles(args[1], w, n, "w") < 0 ||
        read_doubles(args[2], R, 9, "R_WB") < 0 || read_doubles(args[3], om, 3, "omega_B") < 0)
        return NULL;
    Py_buffer vo;
    double *o = get_out(args[4], &vo, 6 * m + 18, "out");
    if (!o)
        return NULL;
    dec_update_core(self, alpha, w, R, om, o);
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
    self->n = self->dec->n;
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
    PyObject_HEAD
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
    PyObject *out[SO_N];
} SmithObject;

static void Smith_dealloc(SmithObject *self)
{
    PyMem_Free(self->mem);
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
    if (self->mem) { /* the state's memory stays where a running step() expects it */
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
    self->mem = mem;
    double *p = mem;
    double **per[] = {&self->xm1, &self->xm2, &self->xd1, &self->xd2, &self->u, &self->ii,
                      &self->dd, &self->yprev, &self->e, &self->v, &self->r, &self->y,
                      &self->mism};
    for (size_t k = 0; k < sizeof(per) / sizeof(per[0]); k++)
        *per[k] = p, p += n;
    self->z1 = p, p += 2 * n;
    self->z2 = p, p += 2 * n;
    self->x = p, p += 2 * n;
    self->filt = p, p += 2 * n;
    self->hist = p, p += L * n;
    self->rsat = (int *)p;
    self->sat = (unsigned char *)(self->rsat + n);
    for (int k = 0; k < SO_N; k++) {
        PyObject *o = PySequence_Fast_GET_ITEM(seq, k);
        Py_INCREF(o);
        Py_XSETREF(self->out[k], o);
    }
    Py_DECREF(seq);
    self->n = n, self->ds = ds, self->L = L, self->head = 0, self->n_sub = n_sub;
    self->dt = c[0], self->frac = c[1], self->h_sub = c[2], self->rmax = c[3];
    self->a1 = c[4], self->b1 = c[5], self->a0 = c[6], self->b0 = c[7];
    self->lo = c[8], self->hi = c[9];
    memcpy(self->phi, c + 10, sizeof(self->phi));
    memcpy(self->gam, c + 14, sizeof(self->gam));
    memcpy(self->g0, c + 16, sizeof(self->g0));
    memcpy(self->g1, c + 18, sizeof(self->g1));
    memcpy(self->phi_sub, c + 20, sizeof(self->phi_sub));
    memcpy(self->gam_sub, c + 24, sizeof(self->gam_sub));
    self->bb0 = c[26], self->bb1 = c[27], self->bb2 = c[28], self->ba1 = c[29], self->ba2 = c[30];
    self->kp = g[0], self->ki = g[1], self->kd = g[2], self->tf = g[3];
    return 0;
}

static int smith_ready(const SmithObject *self)
{
    if (!self->mem) {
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
        o[k] = get_out_kind(self->out[k], &vb[k], self->n, smith_out_kind[k],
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
static void smith_sat_step(const SmithObject *S, double x1, double x2, double u, double h,
                           int sat, double *o1, double *o2)
{
    double dx = (double)sat * S->rmax * h;
    double x2_dot = -S->a0 * (x1 + 0.5 * dx) + S->b0 * u;
    *o1 = x1 + dx;
    *o2 = x2_dot * (double)sat > 0.0 ? x2 : x2 + h * x2_dot;
}

/* _substeps: n_sub steps, each linear or saturated by its start rate; returns sat */
static int smith_substeps(const SmithObject *S, double x1, double x2, double ua, double ub,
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

/* _advance: one model step, ua over [0, frac) and ub over [frac, dt); returns sat */
static int smith_advance(const SmithObject *S, double x1, double x2, double ua, double ub,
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

/* SmithPredictor.step on r (alpha_ref), y (alpha_meas) into the outputs o[SO_N];
 * shared by Smith.step and Stack.step */
static void smith_step_core(SmithObject *self, const double *r, const double *y, int due,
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

/* step(alpha_ref, alpha_meas, servo_sample_due) -> alpha_cmd_rad (the bound array) */
static PyObject *Smith_step(SmithObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (check_nargs(nargs, 3, "step") < 0 || !smith_ready(self))
        return NULL;
    Py_ssize_t n = self->n;
    double *r = self->r, *y = self->y;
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
    smith_step_core(self, r, y, due, o);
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
    Py_ssize_t n = self->n;
    double *a = self->r;
    if (read_channels(arg, a, n, "alpha_rad") < 0)
        return NULL;
    Py_buffer vb[SO_N];
    void *o[SO_N];
    if (smith_get_outs(self, vb, o) < 0)
        return NULL;
    double lo = self->lo, hi = self->hi, a0 = self->a0, b0 = self->b0, a1 = self->a1,
           b1 = self->b1;
    double c2 = self->bb2 - self->ba2; /* Butterworth2.reset: steady state on the value */
    double c1 = self->bb1 - self->ba1 + c2;
    for (Py_ssize_t c = 0; c < n; c++) {
        double v = a[c];
        v = lo > v ? lo : v; /* min(max(v, lo), hi) */
        v = hi < v ? hi : v;
        double u = v * a0 / b0;
        double x2 = v * (a1 - b1 * a0 / b0);
        self->xm1[c] = self->xd1[c] = v;
        self->xm2[c] = self->xd2[c] = x2;
        for (Py_ssize_t k = 0; k < self->L; k++)
            self->hist[k * n + c] = u;
        self->u[c] = self->ii[c] = self->v[c] = u;
        self->dd[c] = self->e[c] = 0.0;
        self->yprev[c] = v;
        self->rsat[c] = 0;
        self->z1[c] = self->z1[n + c] = c1 * v;
        self->z2[c] = self->z2[n + c] = c2 * v;
        ((double *)o[SO_CMD])[c] = u;
        ((double *)o[SO_PRED])[c] = v;
        ((double *)o[SO_MISM])[c] = 0.0;
        ((unsigned char *)o[SO_SAT])[c] = 0;
        ((unsigned char *)o[SO_RSAT])[c] = 0;
    }
    self->head = 0;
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
    double scale = self->kd > 0.0 ? kd / self->kd : 0.0;
    for (Py_ssize_t i = 0; i < self->n; i++) {
        double d_new = self->dd[i] * scale;
        self->ii[i] = self->v[i] - kp * self->e[i] - d_new;
        self->dd[i] = d_new;
    }
    self->kp = kp, self->ki = ki, self->kd = kd, self->tf = tf;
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
    return smith_list(self->xd1, self->n);
}

/* state() -> (xm1, xm2, xd1, xd2, hist, head, u, i, d, yfb_prev, e, v, rsat, z1, z2):
 * the Python class's state lists (hist: L lists of n, the ring; z1, z2: B2's, 2n) */
static PyObject *Smith_state(SmithObject *self, PyObject *unused)
{
    if (!smith_ready(self))
        return NULL;
    Py_ssize_t n = self->n;
    PyObject *hist = PyList_New(self->L), *rs = PyList_New(n);
    if (!hist || !rs)
        goto fail;
    for (Py_ssize_t k = 0; k < self->L; k++) {
        PyObject *row = smith_list(self->hist + k * n, n);
        if (!row)
            goto fail;
        PyList_SET_ITEM(hist, k, row);
    }
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *s = PyLong_FromLong(self->rsat[i]);
        if (!s)
            goto fail;
        PyList_SET_ITEM(rs, i, s);
    }
    return Py_BuildValue("(NNNNNnNNNNNNNNN)", smith_list(self->xm1, n), smith_list(self->xm2, n),
                         smith_list(self->xd1, n), smith_list(self->xd2, n), hist, self->head,
                         smith_list(self->u, n), smith_list(self->ii, n),
                         smith_list(self->dd, n), smith_list(self->yprev, n),
                         smith_list(self->e, n), smith_list(self->v, n), rs,
                         smith_list(self->z1, 2 * n), smith_list(self->z2, 2 * n));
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
    Py_ssize_t n = self->n, L = self->L;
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
    double *dst[10] = {self->xm1, self->xm2, self->xd1, self->xd2, self->u,
                       self->ii,  self->dd,  self->yprev, self->e, self->v};
    p = tmp;
    for (int k = 0; k < 10; k++, p += n)
        memcpy(dst[k], p, (size_t)n * sizeof(double));
    memcpy(self->z1, p, (size_t)(2 * n) * sizeof(double));
    memcpy(self->z2, p + 2 * n, (size_t)(2 * n) * sizeof(double));
    memcpy(self->hist, hist, (size_t)(L * n) * sizeof(double));
    for (Py_ssize_t i = 0; i < n; i++)
        self->rsat[i] = (int)rs[i];
    self->head = head;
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
    if (!L->has_limits) {
        PyErr_SetString(PyExc_RuntimeError, "Stack: the law's set_limits() first");
        return -1;
    }
    int n = L->n;
    if (smith != Py_None && (((SmithObject *)smith)->n != n || !((SmithObject *)smith)->mem)) {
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

/* o.name = float(d) */
static int attr_set_float(PyObject *o, PyObject *name, double d)
{
    PyObject *v = PyFloat_FromDouble(d);
    if (!v)
        return -1;
    int rc = attr_set(o, name, v);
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
        smith_step_core(self->smith, a, self->a[SA_ALPHA_MEAS], due, self->so);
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
    long info = law_inputs_core(self->law, xa, self->meas_spin_law ? xwm : w, a[SA_X_R],
                                a[SA_X_OM], a[SA_DEC], rp[0], rp[1], rp[2], rp[3], rp[4], rp[5],
                                rp[6], rp[7], a[SA_X_P], a[SA_X_V], a[SA_NU_B], a[SA_ZB],
                                a[SA_U], a[SA_E_P], a[SA_E_R]);
    if (info)
        return PyLong_FromLong(-info);
    double H;
    int sat = law_output_core(self->law, w, a[SA_U], self->dt, w, a[SA_W_DOT], a[SA_W_ALPHA],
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
 * tuple (holofc/daemon/core.py, the readable form the tests hold this to): head's items,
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

/* ------------------------------------------------------------------------- Mission */

/* Mission.sample (holofc/control/mission.py) for the segments of the nominal flight: the
 * rest-to-rest move _Move.fill, the time-warped scenario _Warped.fill (tau, the chain
 * rule) and AsIs, over a Trajectory (Trajectory.values: R_0 exp(theta k) by Rodrigues)
 * whose path is EightShape (29) or FixedPoint and whose angle is Sinusoid, SmoothStep or
 * Constant, with step7 / step7_integral.  Written into the Reference's 8 arrays (bound
 * as Stack binds them).  The operations are the Python floats' in their order; x ** k
 * is pow() as Python's float power is.  A mission with another segment (a landing's
 * HermiteMove) stays on the Python path (Mission._make_native). */

enum { SEG_MOVE, SEG_WARPED, SEG_ASIS };
enum { PATH_EIGHT, PATH_FIXED };
enum { ANG_SINUSOID, ANG_SMOOTH, ANG_CONSTANT };

typedef struct {
    int kind, path, ang, still;
    double start, dur;            /* segment start on the mission clock, duration [s] */
    /* _Move */
    double p0[3], d[3], th, kth[3], R0[9], R0K[9], R0K2[9];
    /* _Warped (ramp, offset) and AsIs: the Trajectory */
    double Tr, off[3];
    double pc[5];                 /* EightShape: a, b, wx, wy, z; FixedPoint: p */
    double ac[3];                 /* Sinusoid: A, W, t0; SmoothStep: total, t0, T; value */
    double rows[27];              /* per R entry: r0, rk, rk2 (Trajectory._rows) */
    double axis[3];
} MissionSeg;

#define MISSION_SEG_CONSTS 48     /* the longest consts record (_Warped) */

typedef struct {
    PyObject_HEAD
    int nseg;
    MissionSeg *seg;
    PyObject **names;
    HeldBuf held[SR_N];           /* the Reference's arrays, held (see HeldBuf) */
    double *rp[SR_N];
    PyObject *ref_str[SR_N];
} MissionObject;

static void mission_unbind(MissionObject *self)
{
    held_release_all(self->held, SR_N);
}

static void Mission_dealloc(MissionObject *self)
{
    mission_unbind(self);
    if (self->names)
        for (int i = 0; i < self->nseg; i++)
            Py_XDECREF(self->names[i]);
    PyMem_Free(self->names);
    PyMem_Free(self->seg);
    for (int k = 0; k < SR_N; k++)
        Py_XDECREF(self->ref_str[k]);
    Py_TYPE(self)->tp_free((PyObject *)self);
}

/* Mission(segments, starts): segments a sequence of (name, kind, consts) with kind 0
 * _Move, 1 _Warped, 2 AsIs (consts: see _native_spec in mission.py) */
static int Mission_init(MissionObject *self, PyObject *args, PyObject *kw)
{
    PyObject *segs, *starts;
    if (!PyArg_ParseTuple(args, "OO", &segs, &starts))
        return -1;
    if (self->seg) {
        PyErr_SetString(PyExc_RuntimeError, "Mission: already initialized");
        return -1;
    }
    PyObject *seq = PySequence_Fast(segs, "segments: a sequence of (name, kind, consts)");
    if (!seq)
        return -1;
    Py_ssize_t n = PySequence_Fast_GET_SIZE(seq);
    if (n < 1 || n > 10000) {
        Py_DECREF(seq);
        PyErr_SetString(PyExc_ValueError, "Mission: 1..10000 segments");
        return -1;
    }
    MissionSeg *sg = PyMem_Calloc((size_t)n, sizeof(MissionSeg));
    PyObject **names = PyMem_Calloc((size_t)n, sizeof(PyObject *));
    double *st = PyMem_Calloc((size_t)n, sizeof(double));
    if (!sg || !names || !st) {
        PyMem_Free(sg), PyMem_Free(names), PyMem_Free(st);
        Py_DECREF(seq);
        PyErr_NoMemory();
        return -1;
    }
    self->seg = sg, self->names = names, self->nseg = (int)n;
    int ok = read_doubles(starts, st, n, "starts") == 0;
    for (Py_ssize_t i = 0; ok && i < n; i++) {
        PyObject *name;
        int kind;
        PyObject *consts;
        ok = PyArg_ParseTuple(PySequence_Fast_GET_ITEM(seq, i), "UiO;segment: (name, kind, "
                              "consts)", &name, &kind, &consts);
        if (!ok)
            break;
        Py_INCREF(name);
        names[i] = name;
        MissionSeg *s = &sg[i];
        s->kind = kind;
        s->start = st[i];
        double c[MISSION_SEG_CONSTS];
        if (kind == SEG_MOVE) { /* T, p0, d, still, th, kth, R0, R0K, R0K2 */
            ok = read_doubles(consts, c, 39, "_Move consts") == 0;
            if (!ok)
                break;
            s->dur = c[0];
            memcpy(s->p0, c + 1, sizeof(s->p0));
            memcpy(s->d, c + 4, sizeof(s->d));
            s->still = c[7] != 0.0, s->th = c[8];
            memcpy(s->kth, c + 9, sizeof(s->kth));
            memcpy(s->R0, c + 12, sizeof(s->R0));
            memcpy(s->R0K, c + 21, sizeof(s->R0K));
            memcpy(s->R0K2, c + 30, sizeof(s->R0K2));
        } else if (kind == SEG_WARPED || kind == SEG_ASIS) {
            /* duration, ramp, offset (3), path kind, path (5), angle kind, angle (3),
             * rows (27), axis (3) */
            ok = read_doubles(consts, c, 45, "trajectory consts") == 0;
            if (!ok)
                break;
            s->dur = c[0], s->Tr = c[1];
            memcpy(s->off, c + 2, sizeof(s->off));
            s->path = (int)c[5];
            memcpy(s->pc, c + 6, sizeof(s->pc));
            s->ang = (int)c[11];
            memcpy(s->ac, c + 12, sizeof(s->ac));
            memcpy(s->rows, c + 15, sizeof(s->rows));
            memcpy(s->axis, c + 42, sizeof(s->axis));
            if ((s->path != PATH_EIGHT && s->path != PATH_FIXED) ||
                (s->ang != ANG_SINUSOID && s->ang != ANG_SMOOTH && s->ang != ANG_CONSTANT)) {
                PyErr_SetString(PyExc_ValueError, "Mission: unknown path or angle kind");
                ok = 0;
            }
        } else {
            PyErr_Format(PyExc_ValueError, "Mission: unknown segment kind %d", kind);
            ok = 0;
        }
    }
    PyMem_Free(st);
    Py_DECREF(seq);
    for (int k = 0; ok && k < SR_N; k++)
        ok = (self->ref_str[k] = PyUnicode_InternFromString(stack_ref_names[k])) != NULL;
    return ok ? 0 : -1;
}

/* step7: the 7th-order rest-to-rest step and its derivatives (trajectory.py) */
static void step7(double u, double o[4])
{
    if (u <= 0.0) {
        o[0] = o[1] = o[2] = o[3] = 0.0;
        return;
    }
    if (u >= 1.0) {
        o[0] = 1.0, o[1] = o[2] = o[3] = 0.0;
        return;
    }
    double u2 = u * u, u3 = pow(u, 3.0), u4 = pow(u, 4.0);
    o[0] = 35.0 * u4 - 84.0 * u4 * u + 70.0 * u4 * u2 - 20.0 * u4 * u3;
    o[1] = 140.0 * u3 - 420.0 * u4 + 420.0 * u4 * u - 140.0 * u4 * u2;
    o[2] = 420.0 * u2 - 1680.0 * u3 + 2100.0 * u4 - 840.0 * u4 * u;
    o[3] = 840.0 * u - 5040.0 * u2 + 8400.0 * u3 - 4200.0 * u4;
}

static double step7_integral(double u)
{
    u = 0.0 > u ? 0.0 : u; /* min(max(u, 0.0), 1.0), NaN kept as Python's max keeps it */
    u = 1.0 < u ? 1.0 : u;
    return 7.0 * pow(u, 5.0) - 14.0 * pow(u, 6.0) + 10.0 * pow(u, 7.0) - 2.5 * pow(u, 8.0);
}

/* Trajectory.values(t): p, v, a, j (3 each), R_WD (9), omega_D and two derivatives */
static void traj_values(const MissionSeg *s, double t, double p[3], double v[3], double a[3],
                        double j[3], double R[9], double w[3], double wd[3], double wdd[3])
{
    const double *c = s->pc;
    if (s->path == PATH_EIGHT) { /* (29) */
        double A = c[0], B = c[1], wx = c[2], wy = c[3];
        double sx = sin(wx * t), cx = cos(wx * t), sy = sin(wy * t), cy = cos(wy * t);
        p[0] = A * sx, p[1] = B * sy, p[2] = c[4];
        v[0] = A * wx * cx, v[1] = B * wy * cy, v[2] = 0.0;
        a[0] = -A * wx * wx * sx, a[1] = -B * wy * wy * sy, a[2] = 0.0;
        j[0] = -A * pow(wx, 3.0) * cx, j[1] = -B * pow(wy, 3.0) * cy, j[2] = 0.0;
    } else {
        for (int i = 0; i < 3; i++)
            p[i] = c[i], v[i] = a[i] = j[i] = 0.0;
    }
    double th, thd, thdd, thddd;
    const double *g = s->ac;
    if (s->ang == ANG_SINUSOID) {
        double tau = t - g[2];
        if (tau < 0) {
            th = thd = thdd = thddd = 0.0;
        } else {
            double A = g[0], W = g[1], sn = sin(W * tau), cs = cos(W * tau);
            th = A * sn, thd = A * W * cs, thdd = -A * W * W * sn, thddd = -A * pow(W, 3.0) * cs;
        }
    } else if (s->ang == ANG_SMOOTH) {
        double T = g[2], x[4];
        step7((t - g[1]) / T, x);
        double A = g[0];
        th = A * x[0], thd = A * x[1] / T, thdd = A * x[2] / pow(T, 2.0);
        thddd = A * x[3] / pow(T, 3.0);
    } else {
        th = g[0], thd = thdd = thddd = 0.0;
    }
    double sn = sin(th), c1 = 1.0 - cos(th);
    for (int i = 0; i < 9; i++) { /* R0 exp(th K) = R0 + sin(th) R0 K + (1 - cos(th)) R0 K^2 */
        const double *r = s->rows + 3 * i;
        R[i] = r[1] * sn + r[0] + c1 * r[2];
    }
    for (int i = 0; i < 3; i++) {
        w[i] = s->axis[i] * thd;
        wd[i] = s->axis[i] * thdd;
        wdd[i] = s->axis[i] * thddd;
    }
}

/* _Warped.tau: the scenario's clock and its derivatives at mission-segment time t */
static void warped_tau(const MissionSeg *s, double t, double o[4])
{
    double Tr = s->Tr, T = s->dur, x[4];
    if (t <= 0.0) {
        o[0] = o[1] = o[2] = o[3] = 0.0;
    } else if (t >= T) {
        o[0] = T - Tr, o[1] = o[2] = o[3] = 0.0;
    } else if (t < Tr) {
        step7(t / Tr, x);
        o[0] = Tr * step7_integral(t / Tr), o[1] = x[0], o[2] = x[1] / Tr;
        o[3] = x[2] / pow(Tr, 2.0);
    } else if (t <= T - Tr) {
        o[0] = Tr / 2.0 + (t - Tr), o[1] = 1.0, o[2] = o[3] = 0.0;
    } else {
        double u = (T - t) / Tr;
        step7(u, x);
        o[0] = (T - Tr) - Tr * step7_integral(u), o[1] = x[0], o[2] = -x[1] / Tr;
        o[3] = x[2] / pow(Tr, 2.0);
    }
}

static void seg_fill(const MissionSeg *s, double t, double *const r[SR_N])
{
    double *p = r[0], *v = r[1], *a = r[2], *j = r[3], *R = r[4];
    double *w = r[5], *wd = r[6], *wdd = r[7];
    if (s->kind == SEG_MOVE) { /* _Move.fill */
        double T = s->dur, x[4];
        if (T > 0)
            step7(t / T, x);
        else
            x[0] = 1.0, x[1] = x[2] = x[3] = 0.0;
        double iT = T > 0 ? 1.0 / T : 0.0;
        double vv = x[1] * iT, aa = x[2] * iT * iT, jj = x[3] * iT * iT * iT;
        for (int i = 0; i < 3; i++) {
            p[i] = s->p0[i] + s->d[i] * x[0];
            v[i] = s->d[i] * vv;
            a[i] = s->d[i] * aa;
            j[i] = s->d[i] * jj;
        }
        if (s->still) {
            memcpy(R, s->R0, sizeof(s->R0));
            for (int i = 0; i < 3; i++)
                w[i] = wd[i] = wdd[i] = 0.0;
            return;
        }
        double ang = s->th * x[0], sn = sin(ang), c1 = 1.0 - cos(ang);
        for (int i = 0; i < 9; i++)
            R[i] = s->R0K[i] * sn + s->R0[i] + c1 * s->R0K2[i];
        for (int i = 0; i < 3; i++) {
            w[i] = s->kth[i] * vv;
            wd[i] = s->kth[i] * aa;
            wdd[i] = s->kth[i] * jj;
        }
        return;
    }
    if (s->kind == SEG_ASIS) { /* AsIs.fill: Trajectory.sample */
        traj_values(s, t, p, v, a, j, R, w, wd, wdd);
        return;
    }
    double tt[4], P[3], V[3], A[3], J[3], W[3], D[3], E[3]; /* _Warped.fill */
    warped_tau(s, t, tt);
    double td = tt[1], tdd = tt[2], tddd = tt[3];
    traj_values(s, tt[0], P, V, A, J, R, W, D, E);
    double td2 = td * td, td3 = td * td * td, c3 = 3.0 * td * tdd; /* the chain rule */
    for (int i = 0; i < 3; i++) {
        p[i] = P[i] + s->off[i];
        v[i] = V[i] * td;
        a[i] = A[i] * td2 + V[i] * tdd;
        j[i] = J[i] * td3 + c3 * A[i] + V[i] * tddd;
        w[i] = W[i] * td;
        wd[i] = D[i] * td2 + W[i] * tdd;
        wdd[i] = E[i] * td3 + c3 * D[i] + W[i] * tddd;
    }
}

/* sample(t, ref) -> the phase name (Mission.sample) */
static PyObject *Mission_sample(MissionObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (check_nargs(nargs, 2, "sample") < 0)
        return NULL;
    if (!self->seg) {
        PyErr_SetString(PyExc_RuntimeError, "Mission: not initialized");
        return NULL;
    }
    double t = PyFloat_AsDouble(args[0]);
    if (t == -1.0 && PyErr_Occurred())
        return NULL;
    for (int k = 0; k < SR_N; k++) { /* the Reference's arrays: rebound when replaced */
        PyObject *o = attr_get(args[1], self->ref_str[k]);
        if (!o)
            return NULL;
        double *d = held_get(&self->held[k], o, k == 4 ? 9 : 3, 'w', stack_ref_names[k]);
        Py_DECREF(o);
        if (!d)
            return NULL;
        self->rp[k] = d;
    }
    int i = self->nseg - 1;
    while (i > 0 && t < self->seg[i].start)
        i--;
    const MissionSeg *s = &self->seg[i];
    double ts = t - s->start;
    seg_fill(s, s->dur < ts ? s->dur : ts, self->rp); /* min(t - start, duration) */
    Py_INCREF(self->names[i]);
    return self->names[i];
}

static PyMethodDef Mission_methods[] = {
    {"sample", (PyCFunction)(void (*)(void))Mission_sample, METH_FASTCALL,
     "sample(t, ref) -> phase name (Mission.sample)."},
    {NULL, NULL, 0, NULL},
};

static PyTypeObject MissionType = {
    PyVarObject_HEAD_INIT(NULL, 0).tp_name = "holofc._native.Mission",
    .tp_basicsize = sizeof(MissionObject),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "Mission(segments, starts): Mission.sample of _Move / _Warped / AsIs segments.",
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)Mission_init,
    .tp_dealloc = (destructor)Mission_dealloc,
    .tp_methods = Mission_methods,
};

/* --------------------------------------------------------------------------- Rows */

/* Rows(block): put(i, *parts) copies the parts (floats, or float64 arrays whose
 * buffers are held from one call to the next) one after another into row i of the
 * 2-d float64 array block: the simulator's per-tick record (closed_loop._Errors), one
 * call where numpy's item assignments cost ~1.5k instructions each. */
#define ROWS_MAXP 16
typedef struct {
    PyObject_HEAD
    PyObject *block;
    Py_buffer bv;
    Py_ssize_t n_rows, width;
    HeldBuf held[ROWS_MAXP];
} RowsObject;

static void Rows_dealloc(RowsObject *self)
{
    held_release_all(self->held, ROWS_MAXP);
    if (self->block) {
        PyBuffer_Release(&self->bv);
        Py_CLEAR(self->block);
    }
    Py_TYPE(self)->tp_free((PyObject *)self);
}

static int Rows_init(RowsObject *self, PyObject *args, PyObject *kw)
{
    PyObject *block;
    if (kw && PyDict_Size(kw)) {
        PyErr_SetString(PyExc_TypeError, "Rows() takes no keyword arguments");
        return -1;
    }
    if (!PyArg_ParseTuple(args, "O", &block))
        return -1;
    if (self->block) {
        PyErr_SetString(PyExc_RuntimeError, "Rows: already initialized");
        return -1;
    }
    Py_buffer v;
    if (PyObject_GetBuffer(block, &v, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | PyBUF_WRITABLE) < 0)
        return -1;
    if (!is_f64(&v) || v.ndim != 2) {
        PyBuffer_Release(&v);
        PyErr_SetString(PyExc_TypeError, "Rows: need a writable C-contiguous 2-d float64 array");
        return -1;
    }
    self->bv = v;
    self->n_rows = v.shape[0];
    self->width = v.shape[1];
    Py_INCREF(block);
    self->block = block;
    return 0;
}

/* put(i, *parts) */
static PyObject *Rows_put(RowsObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (!self->block) {
        PyErr_SetString(PyExc_RuntimeError, "Rows: not initialized");
        return NULL;
    }
    if (nargs < 1 || nargs - 1 > ROWS_MAXP) {
        PyErr_Format(PyExc_TypeError, "put(i, *parts): 1 to %d parts", ROWS_MAXP);
        return NULL;
    }
    Py_ssize_t i = PyLong_AsSsize_t(args[0]);
    if (i == -1 && PyErr_Occurred())
        return NULL;
    if (i < 0 || i >= self->n_rows) {
        PyErr_Format(PyExc_IndexError, "put: row %zd of %zd", i, self->n_rows);
        return NULL;
    }
    /* every part checked before any is written: a refused put leaves the row as it was */
    double num[ROWS_MAXP];
    const double *src[ROWS_MAXP];
    Py_ssize_t len[ROWS_MAXP], k = 0;
    for (Py_ssize_t a = 1; a < nargs; a++) {
        PyObject *o = args[a];
        if (PyFloat_Check(o) || PyLong_Check(o)) {
            num[a - 1] = PyFloat_AsDouble(o);
            if (num[a - 1] == -1.0 && PyErr_Occurred())
                return NULL;
            src[a - 1] = &num[a - 1];
            len[a - 1] = 1;
        } else {
            HeldBuf *h = &self->held[a - 1];
            if (!(src[a - 1] = held_get(h, o, 0, 'r', "part"))) {
                if (!PyErr_Occurred())
                    PyErr_Format(PyExc_TypeError, "put: part %zd is neither a number nor a "
                                 "C-contiguous float64 array", a);
                return NULL;
            }
            len[a - 1] = h->view.len / (Py_ssize_t)sizeof(double);
        }
        k += len[a - 1];
        if (k > self->width)
            goto too_wide;
    }
    double *row = (double *)self->bv.buf + i * self->width;
    for (Py_ssize_t a = 0, at = 0; a < nargs - 1; at += len[a], a++)
        memcpy(row + at, src[a], (size_t)len[a] * sizeof(double));
    Py_RETURN_NONE;
too_wide:
    PyErr_Format(PyExc_ValueError, "put: the parts are wider than the row's %zd values",
                 self->width);
    return NULL;
}

static PyMethodDef Rows_methods[] = {
    {"put", (PyCFunction)(void (*)(void))Rows_put, METH_FASTCALL,
     "put(i, *parts): the parts (numbers, float64 arrays) one after another into row i."},
    {NULL, NULL, 0, NULL},
};

static PyTypeObject RowsType = {
    PyVarObject_HEAD_INIT(NULL, 0).tp_name = "holofc._native.Rows",
    .tp_basicsize = sizeof(RowsObject),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "Rows(block): put(i, *parts) into row i of a 2-d float64 array.",
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)Rows_init,
    .tp_dealloc = (destructor)Rows_dealloc,
    .tp_methods = Rows_methods,
};

/* -------------------------------------------------------------------------- mocap */

/* PoseEstimator.on_mocap (holofc/control/estimator.py), the pose the gate takes: valid,
 * finite, a unit-ish quaternion, newer than the anchor and the last pose, at least half
 * a period after it, within the position and attitude gates around the prediction, no
 * gap; then the velocity by differences through the Butterworth (_vfilt.step_floats) and
 * _take.  Any other case (a refusal, a gap, the first pose, an off-gate pose that may
 * re-anchor) changes nothing here and returns None: the Python method decides it.  The
 * state stays the estimator's attributes (read and written here; lists replaced as
 * _take replaces them, B2's z1, z2 updated in place as step_floats does). */

enum { MA_P, MA_V, MA_R, MA_W, MA_P_POSE, MA_T_MOCAP, MA_T_POSE, MA_N_POSE, MA_MIN_SP,
       MA_GAP, MA_MARGIN_M, MA_V_UNC, MA_A_UNC, MA_MARGIN_RAD, MA_W_UNC, MA_DW_UNC,
       MA_GATE_M, MA_GATE_RAD, MA_VFILT, MA_P_W, MA_V_W, MA_R_WB, MA_OFF, MA_COUNTERS,
       MA_REANCHOR, MA_INNOV, MA_Z1, MA_Z2, MA_B0, MA_B1, MA_B2, MA_A1, MA_A2, MA_ACCEPTED,
       MA_INNOV_RAD, MA_N };
static const char *const mocap_attr_names[MA_N] = {
    "_p", "_v", "_R", "_w", "_p_pose", "t_mocap_s", "t_pose_s", "_n_pose", "min_spacing_s",
    "_gap_s", "margin_m", "v_unc_m_s", "a_unc_m_s2", "margin_rad", "w_unc_rad_s",
    "dw_unc_rad_s2", "gate_max_m", "gate_max_rad", "_vfilt", "p_W", "v_W", "R_WB", "_off",
    "counters", "reanchor_jump_m", "last_innovation_m", "_z1", "_z2", "b0", "b1", "b2", "a1",
    "a2", "accepted", "last_innovation_rad"};
static PyObject *mocap_str[MA_N];

static double mocap_float(PyObject *o, int k, int *err)
{
    PyObject *v = attr_get(o, mocap_str[k]);
    if (!v) {
        *err = 1;
        return 0.0;
    }
    double d = PyFloat_AsDouble(v);
    Py_DECREF(v);
    if (d == -1.0 && PyErr_Occurred())
        *err = 1;
    return d;
}

static int mocap_floats(PyObject *o, int k, double *dst, Py_ssize_t n)
{
    return attr_floats(o, mocap_str[k], dst, n, mocap_attr_names[k]);
}

static int mocap_set_float(PyObject *o, int k, double d)
{
    return attr_set_float(o, mocap_str[k], d);
}

/* arr[:] = v for a float64 array attribute (p_W, v_W, R_WB: the estimator's arrays,
 * the same objects pose after pose, so their buffers are held: see HeldBuf) */
static HeldBuf mocap_held[MA_N];

static int mocap_put(PyObject *o, int k, const double *v, Py_ssize_t n)
{
    PyObject *a = attr_get(o, mocap_str[k]);
    if (!a)
        return -1;
    double *d = held_get(&mocap_held[k], a, n, 'w', mocap_attr_names[k]);
    Py_DECREF(a);
    if (!d)
        return -1;
    memcpy(d, v, (size_t)n * sizeof(double));
    return 0;
}

/* the 3 state floats of B2's z1 or z2 list, read, or written in place (new floats) */
static int mocap_zlist(PyObject *l, double *z, int write)
{
    if (!PyList_CheckExact(l) || PyList_GET_SIZE(l) != 3) {
        PyErr_SetString(PyExc_TypeError, "_vfilt: z1, z2 must be lists of 3 floats");
        return -1;
    }
    for (int i = 0; i < 3; i++) {
        if (write) {
            PyObject *f = PyFloat_FromDouble(z[i]);
            if (!f)
                return -1;
            PyList_SetItem(l, i, f); /* steals f, drops the old item */
        } else {
            z[i] = PyFloat_AsDouble(PyList_GET_ITEM(l, i));
            if (z[i] == -1.0 && PyErr_Occurred())
                return -1;
        }
    }
    return 0;
}

/* mocap_take(estimator, t_s, p_W, q_WB) -> True (taken as on_mocap takes it) or None */
static PyObject *mocap_take(PyObject *mod, PyObject *const *args, Py_ssize_t nargs)
{
    if (check_nargs(nargs, 4, "mocap_take") < 0)
        return NULL;
    PyObject *est = args[0];
    double t_s = PyFloat_AsDouble(args[1]);
    if (t_s == -1.0 && PyErr_Occurred())
        return NULL;
    double p[3], q[4];
    /* 3 and 4 values exactly (a scalar or another length: the Python method's error) */
    Py_ssize_t lp = PyObject_Length(args[2]), lq = lp == 3 ? PyObject_Length(args[3]) : -1;
    if (lp != 3 || lq != 4) {
        PyErr_Clear();
        Py_RETURN_NONE;
    }
    if (read_channels(args[2], p, 3, "p_W") < 0 || read_channels(args[3], q, 4, "q_WB") < 0)
        return NULL;
    if (!(isfinite(t_s) && isfinite(p[0]) && isfinite(p[1]) && isfinite(p[2]) &&
          isfinite(q[0]) && isfinite(q[1]) && isfinite(q[2]) && isfinite(q[3])))
        Py_RETURN_NONE;
    double nq = sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3]);
    if (!(0.5 < nq && nq < 1.5))
        Py_RETURN_NONE;
    int err = 0;
    double t_m = mocap_float(est, MA_T_MOCAP, &err), t_p = mocap_float(est, MA_T_POSE, &err);
    if (err)
        return NULL;
    if (t_s <= t_p) /* out of order: not newer than the last pose (a seed is no pose) */
        Py_RETURN_NONE;
    PyObject *np_o = attr_get(est, mocap_str[MA_N_POSE]);
    if (!np_o)
        return NULL;
    long n_pose = PyLong_AsLong(np_o);
    Py_DECREF(np_o);
    if (n_pose == -1 && PyErr_Occurred())
        return NULL;
    if (n_pose <= 0) /* the first pose: taken as it is, by the Python method */
        Py_RETURN_NONE;
    double dt_pose = t_s - t_p;
    double min_sp = mocap_float(est, MA_MIN_SP, &err);
    if (err)
        return NULL;
    if (dt_pose < min_sp)
        Py_RETURN_NONE;
    /* quat_to_R_rows of the normalized quaternion */
    double R[9];
    quat_rows(q[0] / nq, q[1] / nq, q[2] / nq, q[3] / nq, R);
    /* the prediction at t_s from the anchor, and the position gate */
    double dt = t_s - t_m, pa[3], va[3], Ra[9], wa[3], pp[3];
    if (mocap_floats(est, MA_P, pa, 3) < 0 || mocap_floats(est, MA_V, va, 3) < 0 ||
        mocap_floats(est, MA_R, Ra, 9) < 0 || mocap_floats(est, MA_W, wa, 3) < 0 ||
        mocap_floats(est, MA_P_POSE, pp, 3) < 0)
        return NULL;
    double ex = p[0] - (pa[0] + va[0] * dt), ey = p[1] - (pa[1] + va[1] * dt),
           ez = p[2] - (pa[2] + va[2] * dt);
    double innov = sqrt(ex * ex + ey * ey + ez * ez);
    double gm = mocap_float(est, MA_GATE_M, &err), mm = mocap_float(est, MA_MARGIN_M, &err),
           vu = mocap_float(est, MA_V_UNC, &err), au = mocap_float(est, MA_A_UNC, &err);
    double gr = mocap_float(est, MA_GATE_RAD, &err), mr = mocap_float(est, MA_MARGIN_RAD, &err),
           wu = mocap_float(est, MA_W_UNC, &err), du = mocap_float(est, MA_DW_UNC, &err);
    double gap_s = mocap_float(est, MA_GAP, &err);
    if (err)
        return NULL;
    double lim = mm + dt_pose * (vu + 0.5 * au * dt_pose);
    if (innov > (lim < gm ? lim : gm)) /* min(gate_max_m, ...) */
        Py_RETURN_NONE;
    /* the attitude gate: the angle between R_WB exp([omega_B dt]x) and the pose */
    double ax = wa[0] * dt, ay = wa[1] * dt, az = wa[2] * dt;
    double th2 = ax * ax + ay * ay + az * az, a, b;
    if (th2 < 1e-16) {
        a = 1.0 - th2 / 6.0, b = 0.5 - th2 / 24.0;
    } else {
        double th = sqrt(th2);
        a = sin(th) / th, b = (1.0 - cos(th)) / th2;
    }
    const double E[9] = {1.0 - b * (ay * ay + az * az), b * ax * ay - a * az,
                         b * ax * az + a * ay, b * ax * ay + a * az,
                         1.0 - b * (ax * ax + az * az), b * ay * az - a * ax,
                         b * ax * az - a * ay, b * ay * az + a * ax,
                         1.0 - b * (ax * ax + ay * ay)};
    double tr = 0.0;
    for (int i = 0; i < 3; i++)
        for (int j = 0; j < 3; j++) {
            double P = Ra[3 * i] * E[j] + Ra[3 * i + 1] * E[3 + j] + Ra[3 * i + 2] * E[6 + j];
            tr = (i == 0 && j == 0) ? P * R[0] : tr + P * R[3 * i + j];
        }
    double c = (tr - 1.0) / 2.0;
    c = c < 1.0 ? c : 1.0; /* max(-1.0, min(1.0, c)), NaN -> 1.0 as there */
    c = c > -1.0 ? c : -1.0;
    double dth = acos(c);
    double limr = mr + dt_pose * (wu + 0.5 * du * dt_pose);
    if (dth > (limr < gr ? limr : gr) || dt_pose > gap_s)
        Py_RETURN_NONE; /* off the gate (a re-anchoring?) or a gap: the Python method */
    /* taken: v by differences through B2 (Butterworth2.step_floats), then _take */
    PyObject *vf = attr_get(est, mocap_str[MA_VFILT]);
    if (!vf)
        return NULL;
    PyObject *z1l = attr_get(vf, mocap_str[MA_Z1]);
    PyObject *z2l = z1l ? attr_get(vf, mocap_str[MA_Z2]) : NULL;
    double bb0 = mocap_float(vf, MA_B0, &err), bb1 = mocap_float(vf, MA_B1, &err),
           bb2 = mocap_float(vf, MA_B2, &err), ba1 = mocap_float(vf, MA_A1, &err),
           ba2 = mocap_float(vf, MA_A2, &err);
    Py_DECREF(vf);
    double z1[3], z2[3], v[3];
    PyObject *res = NULL;
    if (!z2l || err || mocap_zlist(z1l, z1, 0) < 0 || mocap_zlist(z2l, z2, 0) < 0)
        goto done;
    for (int i = 0; i < 3; i++) {
        double xi = (p[i] - pp[i]) / dt_pose;
        double yi = bb0 * xi + z1[i];
        z1[i] = bb1 * xi - ba1 * yi + z2[i];
        z2[i] = bb2 * xi - ba2 * yi;
        v[i] = yi;
    }
    PyObject *pl = smith_list(p, 3), *vl = smith_list(v, 3), *Rl = smith_list(R, 9);
    PyObject *off = attr_get(est, mocap_str[MA_OFF]);
    PyObject *cn = attr_get(est, mocap_str[MA_COUNTERS]);
    PyObject *acc = cn ? attr_get(cn, mocap_str[MA_ACCEPTED]) : NULL;
    long n_acc = acc ? PyLong_AsLong(acc) : -1;
    PyObject *acc1 = n_acc == -1 && PyErr_Occurred() ? NULL : PyLong_FromLong(n_acc + 1);
    PyObject *np1 = PyLong_FromLong(n_pose + 1);
    PyObject *ts = PyFloat_CheckExact(args[1]) ? Py_NewRef(args[1]) : PyFloat_FromDouble(t_s);
    int ok = pl && vl && Rl && off && acc1 && np1 && ts;
    if (ok && !PyList_Check(off)) {
        PyErr_SetString(PyExc_TypeError, "_off: a list");
        ok = 0;
    }
    ok = ok && mocap_set_float(est, MA_REANCHOR, 0.0) == 0 &&
             mocap_set_float(est, MA_INNOV, innov) == 0 &&
             mocap_set_float(est, MA_INNOV_RAD, dth) == 0 &&
             mocap_zlist(z1l, z1, 1) == 0 && mocap_zlist(z2l, z2, 1) == 0 &&
             attr_set(est, mocap_str[MA_V], vl) == 0 &&
             mocap_put(est, MA_V_W, v, 3) == 0 &&
             attr_set(est, mocap_str[MA_P], pl) == 0 &&
             attr_set(est, mocap_str[MA_P_POSE], pl) == 0 &&
             attr_set(est, mocap_str[MA_R], Rl) == 0 &&
             mocap_put(est, MA_P_W, p, 3) == 0 && mocap_put(est, MA_R_WB, R, 9) == 0 &&
             attr_set(est, mocap_str[MA_T_MOCAP], ts) == 0 &&
             attr_set(est, mocap_str[MA_T_POSE], ts) == 0 &&
             attr_set(est, mocap_str[MA_N_POSE], np1) == 0 &&
             PyList_SetSlice(off, 0, PyList_GET_SIZE(off), NULL) == 0 &&
             attr_set(cn, mocap_str[MA_ACCEPTED], acc1) == 0;
    Py_XDECREF(pl), Py_XDECREF(vl), Py_XDECREF(Rl), Py_XDECREF(off), Py_XDECREF(cn);
    Py_XDECREF(acc), Py_XDECREF(acc1), Py_XDECREF(np1), Py_XDECREF(ts);
    if (ok) {
        Py_INCREF(Py_True);
        res = Py_True;
    }
done:
    Py_XDECREF(z1l);
    Py_XDECREF(z2l);
    return res;
}

/* the serial links' codec: the boards' decoder (firmware/common/protocol.c) */
#include "_codec.c"

/* ---------------------------------------------------------------- mocap decode */

/* mocap_decode(payload, MocapPose) -> MocapPose, or None: holofc.protocol.mocap.decode
 * (the readable form, and the one that says what is wrong) for a payload that passes
 * all of its checks: 44 bytes "<BBHIq3f4f", version 1, no unknown flag, reserved 0,
 * every value finite, and when valid a quaternion norm within 1e-3 of 1 (its sum in
 * Python's order).  Any payload it refuses gives None: the caller decodes it in Python
 * for the error.  The frozen dataclass's fields are set as its __init__ sets them
 * (object.__setattr__). */
static PyObject *md_str[5];
static const char *const md_names[5] = {"seq", "t_ns", "p_W", "q_WB", "valid"};

static uint32_t md_u32(const unsigned char *b)
{
    return (uint32_t)b[0] | (uint32_t)b[1] << 8 | (uint32_t)b[2] << 16 | (uint32_t)b[3] << 24;
}

static PyObject *mocap_decode(PyObject *mod, PyObject *const *args, Py_ssize_t nargs)
{
    if (check_nargs(nargs, 2, "mocap_decode") < 0)
        return NULL;
    PyObject *cls = args[1];
    if (!PyType_Check(cls)) {
        PyErr_SetString(PyExc_TypeError, "mocap_decode: the second argument is the pose class");
        return NULL;
    }
    Py_buffer b;
    if (PyObject_GetBuffer(args[0], &b, PyBUF_SIMPLE) < 0) {
        PyErr_Clear();
        Py_RETURN_NONE; /* not bytes: the Python decode says so */
    }
    const unsigned char *d = b.buf;
    if (b.len != 44 || d[0] != 1 || (d[1] & ~1u) || d[2] || d[3]) {
        PyBuffer_Release(&b);
        Py_RETURN_NONE;
    }
    uint32_t seq = md_u32(d + 4);
    uint64_t tu = (uint64_t)md_u32(d + 8) | (uint64_t)md_u32(d + 12) << 32;
    int64_t t_ns;
    memcpy(&t_ns, &tu, sizeof t_ns);
    double v[7];
    for (int i = 0; i < 7; i++) {
        uint32_t u = md_u32(d + 16 + 4 * i);
        float f;
        memcpy(&f, &u, sizeof f);
        v[i] = (double)f;
    }
    int valid = d[1] & 1;
    PyBuffer_Release(&b);
    for (int i = 0; i < 7; i++)
        if (!isfinite(v[i]))
            Py_RETURN_NONE;
    if (valid && fabs(sqrt(v[3] * v[3] + v[4] * v[4] + v[5] * v[5] + v[6] * v[6]) - 1.0) > 1e-3)
        Py_RETURN_NONE;
    PyTypeObject *tp = (PyTypeObject *)cls;
    PyObject *o = tp->tp_alloc(tp, 0);
    if (!o)
        return NULL;
    PyObject *f[5] = {PyLong_FromUnsignedLong(seq), PyLong_FromLongLong(t_ns),
                      num_tuple(v, NULL, 3), num_tuple(v + 3, NULL, 4),
                      valid ? Py_True : Py_False};
    Py_INCREF(f[4]);
    int bad = 0;
    for (int i = 0; i < 5; i++) {
        if (!f[i] || (!bad && PyObject_GenericSetAttr(o, md_str[i], f[i]) < 0))
            bad = 1;
        Py_XDECREF(f[i]);
    }
    if (bad) {
        Py_DECREF(o);
        return NULL;
    }
    return o;
}

/* ------------------------------------------------------------------ core health */

/* Stack.health(core, t_ns, missed): FlightCore._update_health (holofc/daemon/core.py, the
 * readable form the tests hold this to) in one call, for the core whose stack this is: the ages of the IMU data, the pose
 * and the uC link (their int ns as Python's int arithmetic gives them, exact in int64),
 * and the estimate's height, speed, tilt and rate from the estimator's floats, into
 * core.health.  Python's float operations in their order; min/max as Python's. */
enum { CH_HEALTH, CH_IMU, CH_UC, CH_CFG, CH_FS, CH_STALE, CH_PERIOD,
       CH_T_GOOD, CH_T_RUN, CH_IMU_T, CH_IMU_N, CH_UC_UP, CH_UC_T_STATUS, CH_UC_STATE,
       CH_UC_T_SPIN, CH_P, CH_V, CH_R, CH_W,
       CH_H_IMU_AGE, CH_H_MOCAP_AGE, CH_H_MOCAP_RUN, CH_H_UC_UP, CH_H_UC_STATUS_AGE,
       CH_H_UC_STATE, CH_H_UC_WRITE_AGE, CH_H_MISSED, CH_H_Z, CH_H_SPEED, CH_H_TILT,
       CH_H_RATE, CH_H_FINITE, CH_N };
static const char *const ch_names[CH_N] = {
    "health", "imu", "uc", "cfg", "failsafe", "mocap_stale_s",
    "period_ns", "_t_good_mocap_ns", "_t_run_start_ns", "t_ns", "n_data", "up",
    "t_status_ns", "state", "t_spin_ok_ns", "_p", "_v", "_R", "_w",
    "imu_age_s", "mocap_age_s", "mocap_run_s", "uc_up", "uc_status_age_s", "uc_state",
    "uc_write_age_s", "missed", "z_m", "speed_m_s", "tilt_rad", "rate_rad_s", "finite"};
static PyObject *ch_str[CH_N];

/* an int attribute (-1 with *none set: None) */
static int ch_ns(PyObject *o, int k, long long *v, int *none)
{
    PyObject *a = attr_get(o, ch_str[k]);
    if (!a)
        return -1;
    if (none && a == Py_None) {
        *none = 1;
        *v = 0;
        Py_DECREF(a);
        return 0;
    }
    if (none)
        *none = 0;
    int overflow = 0;
    *v = PyLong_AsLongLongAndOverflow(a, &overflow);
    Py_DECREF(a);
    if (overflow || (*v == -1 && PyErr_Occurred())) {
        if (!PyErr_Occurred())
            PyErr_Format(PyExc_OverflowError, "health: %s beyond int64", ch_names[k]);
        return -1;
    }
    return 0;
}

static int ch_set(PyObject *h, int k, double d)
{
    return attr_set_float(h, ch_str[k], d);
}

static int ch_copy(PyObject *from, int k_from, PyObject *to, int k_to)
{
    PyObject *v = attr_get(from, ch_str[k_from]);
    if (!v)
        return -1;
    int rc = attr_set(to, ch_str[k_to], v);
    Py_DECREF(v);
    return rc;
}

static PyObject *ch_get2(PyObject *o, int k1, int k2)
{
    PyObject *a = attr_get(o, ch_str[k1]);
    if (!a)
        return NULL;
    PyObject *b = attr_get(a, ch_str[k2]);
    Py_DECREF(a);
    return b;
}

static PyObject *Stack_health(StackObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (check_nargs(nargs, 3, "health") < 0 || !stack_ready(self))
        return NULL;
    PyObject *core = args[0], *missed_o = args[2];
    long long t_ns, missed;
    int overflow = 0;
    t_ns = PyLong_AsLongLongAndOverflow(args[1], &overflow);
    if (overflow || (t_ns == -1 && PyErr_Occurred()))
        goto bad_int;
    missed = PyLong_AsLongLongAndOverflow(missed_o, &overflow);
    if (overflow || (missed == -1 && PyErr_Occurred()))
        goto bad_int;
    PyObject *h = NULL, *imu = NULL, *uc = NULL, *fs = NULL, *res = NULL;
    PyObject *est = self->est; /* the core's stack.estimator */
    if (!(h = attr_get(core, ch_str[CH_HEALTH])) ||
        !(imu = attr_get(core, ch_str[CH_IMU])) ||
        !(uc = attr_get(core, ch_str[CH_UC])) || !(fs = ch_get2(core, CH_CFG, CH_FS)))
        goto done;
    long long period, imu_t, imu_n, t_good, t_run, t_status, t_spin;
    int no_good, no_status, no_spin;
    if (ch_ns(core, CH_PERIOD, &period, NULL) < 0 || ch_ns(imu, CH_IMU_T, &imu_t, NULL) < 0 ||
        ch_ns(imu, CH_IMU_N, &imu_n, NULL) < 0 ||
        ch_ns(core, CH_T_GOOD, &t_good, &no_good) < 0 ||
        ch_ns(core, CH_T_RUN, &t_run, NULL) < 0 ||
        ch_ns(uc, CH_UC_T_STATUS, &t_status, &no_status) < 0 ||
        ch_ns(uc, CH_UC_T_SPIN, &t_spin, &no_spin) < 0)
        goto done;
    PyObject *so = attr_get(fs, ch_str[CH_STALE]);
    if (!so)
        goto done;
    double stale = PyFloat_AsDouble(so);
    Py_DECREF(so);
    if (stale == -1.0 && PyErr_Occurred())
        goto done;
    double p[3], v[3], R[9], w[3];
    if (attr_floats(est, ch_str[CH_P], p, 3, "_p") < 0 ||
        attr_floats(est, ch_str[CH_V], v, 3, "_v") < 0 ||
        attr_floats(est, ch_str[CH_R], R, 9, "_R") < 0 ||
        attr_floats(est, ch_str[CH_W], w, 3, "_w") < 0)
        goto done;
    long long stall = missed ? missed * period : 0;
    double imu_age = INFINITY, mocap_age = INFINITY, run = 0.0;
    if (imu_n) {
        long long d = t_ns - imu_t - stall;
        imu_age = (double)(d > 0 ? d : 0) * 1e-9;
    }
    if (!no_good) {
        long long d = t_ns - t_good - stall;
        mocap_age = (double)(d > 0 ? d : 0) * 1e-9;
    }
    if (mocap_age <= stale && !no_good)
        run = (double)(t_good - t_run) * 1e-9;
    double st_age = no_status ? INFINITY : (double)(t_ns - t_status) * 1e-9;
    double wr_age = no_spin ? INFINITY : (double)(t_ns - t_spin) * 1e-9;
    double speed = sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2]);
    double c = R[8] < 1.0 ? R[8] : 1.0; /* min(1.0, R22) */
    c = c > -1.0 ? c : -1.0;             /* max(-1.0, .) */
    double tilt = acos(c);
    double rate = sqrt(w[0] * w[0] + w[1] * w[1] + w[2] * w[2]);
    int finite = isfinite(p[2] + speed + tilt + (p[0] + p[1]));
    if (ch_set(h, CH_H_IMU_AGE, imu_age) < 0 || ch_set(h, CH_H_MOCAP_AGE, mocap_age) < 0 ||
        ch_set(h, CH_H_MOCAP_RUN, run) < 0 || ch_copy(uc, CH_UC_UP, h, CH_H_UC_UP) < 0 ||
        ch_set(h, CH_H_UC_STATUS_AGE, st_age) < 0 ||
        ch_copy(uc, CH_UC_STATE, h, CH_H_UC_STATE) < 0 ||
        ch_set(h, CH_H_UC_WRITE_AGE, wr_age) < 0 ||
        attr_set(h, ch_str[CH_H_MISSED], missed_o) < 0 || ch_set(h, CH_H_Z, p[2]) < 0 ||
        ch_set(h, CH_H_SPEED, speed) < 0 || ch_set(h, CH_H_TILT, tilt) < 0 ||
        ch_set(h, CH_H_RATE, rate) < 0 ||
        attr_set(h, ch_str[CH_H_FINITE], finite ? Py_True : Py_False) < 0)
        goto done;
    res = Py_None;
    Py_INCREF(res);
done:
    Py_XDECREF(h);
    Py_XDECREF(imu);
    Py_XDECREF(uc);
    Py_XDECREF(fs);
    return res;
bad_int:
    if (!PyErr_Occurred())
        PyErr_SetString(PyExc_OverflowError, "health: t_ns / missed beyond int64");
    return NULL;
}

/* ---------------------------------------------------------------- rate from pose */

/* pose_rate(rfp, t_s, R_WB_rows) : RateFromPose.on_pose (holofc/daemon/links.py, the
 * readable form) on its attributes: the vee of the relative rotation over 2 dt, then its
 * Butterworth2 (_filt: b0..a2, _z1, _z2 updated as step_floats does). R_WB_rows: the 9
 * floats row-major (the estimator's _R). */
enum { PR_R, PR_T, PR_FILT, PR_OMEGA, PR_SAMPLES, PR_N };
static const char *const pr_names[PR_N] = {"_R", "_t_s", "_filt", "omega_B_rad_s", "samples"};
static PyObject *pr_str[PR_N];

static PyObject *pose_rate(PyObject *mod, PyObject *const *args, Py_ssize_t nargs)
{
    if (check_nargs(nargs, 3, "pose_rate") < 0)
        return NULL;
    PyObject *o = args[0];
    double t_s = PyFloat_AsDouble(args[1]);
    if (t_s == -1.0 && PyErr_Occurred())
        return NULL;
    double R[9], P[9];
    if (stack_floats(args[2], R, 9, "R_WB rows") < 0)
        return NULL;
    PyObject *prev = attr_get(o, pr_str[PR_R]);
    if (!prev)
        return NULL;
    int have_prev = prev != Py_None;
    if (have_prev && stack_floats(prev, P, 9, "RateFromPose._R") < 0) {
        Py_DECREF(prev);
        return NULL;
    }
    Py_DECREF(prev);
    PyObject *to = attr_get(o, pr_str[PR_T]);
    if (!to)
        return NULL;
    double t_prev = PyFloat_AsDouble(to);
    Py_DECREF(to);
    if (t_prev == -1.0 && PyErr_Occurred())
        return NULL;
    double dt = t_s - t_prev;
    PyObject *Rl = smith_list(R, 9), *tso = PyFloat_FromDouble(t_s);
    int bad = !Rl || !tso || attr_set(o, pr_str[PR_R], Rl) < 0 ||
              attr_set(o, pr_str[PR_T], tso) < 0;
    Py_XDECREF(Rl);
    Py_XDECREF(tso);
    if (bad)
        return NULL;
    if (!have_prev || !(0.0 < dt && dt < 0.1))
        Py_RETURN_NONE;
    /* M = P^T R, the six off-diagonal entries: M[i][j] = sum_k P[k][i] R[k][j] */
#define M_(i, j) (P[(i)] * R[(j)] + P[3 + (i)] * R[3 + (j)] + P[6 + (i)] * R[6 + (j)])
    double m21 = M_(2, 1), m12 = M_(1, 2), m02 = M_(0, 2), m20 = M_(2, 0), m10 = M_(1, 0),
           m01 = M_(0, 1);
#undef M_
    double dt2 = 2 * dt;
    double x[3] = {(m21 - m12) / dt2, (m02 - m20) / dt2, (m10 - m01) / dt2};
    if (!(isfinite(x[0]) && isfinite(x[1]) && isfinite(x[2])))
        Py_RETURN_NONE;
    PyObject *filt = attr_get(o, pr_str[PR_FILT]);
    if (!filt)
        return NULL;
    double b[5], z1[3], z2[3];
    int err = 0;
    for (int k = 0; k < 5; k++)
        b[k] = mocap_float(filt, MA_B0 + k, &err);
    PyObject *z1l = err ? NULL : attr_get(filt, mocap_str[MA_Z1]);
    PyObject *z2l = z1l ? attr_get(filt, mocap_str[MA_Z2]) : NULL;
    PyObject *res = NULL;
    if (!z2l || mocap_zlist(z1l, z1, 0) < 0 || mocap_zlist(z2l, z2, 0) < 0)
        goto done;
    double y[3];
    for (int i = 0; i < 3; i++) { /* Butterworth2.step_floats, in its order */
        double yi = b[0] * x[i] + z1[i];
        z1[i] = b[1] * x[i] - b[3] * yi + z2[i];
        z2[i] = b[2] * x[i] - b[4] * yi;
        y[i] = yi;
    }
    if (mocap_zlist(z1l, z1, 1) < 0 || mocap_zlist(z2l, z2, 1) < 0)
        goto done;
    PyObject *yl = smith_list(y, 3);
    if (!yl || attr_set(o, pr_str[PR_OMEGA], yl) < 0) {
        Py_XDECREF(yl);
        goto done;
    }
    Py_DECREF(yl);
    PyObject *n = attr_get(o, pr_str[PR_SAMPLES]);
    long nv = n ? PyLong_AsLong(n) : -1;
    Py_XDECREF(n);
    PyObject *n1 = nv == -1 && PyErr_Occurred() ? NULL : PyLong_FromLong(nv + 1);
    if (!n1 || attr_set(o, pr_str[PR_SAMPLES], n1) < 0) {
        Py_XDECREF(n1);
        goto done;
    }
    Py_DECREF(n1);
    res = Py_None;
    Py_INCREF(res);
done:
    Py_DECREF(filt);
    Py_XDECREF(z1l);
    Py_XDECREF(z2l);
    return res;
}

#include "_world.c"
#include "_flightlog.c"
#include "_shell.c"

/* getattr_c(o, name) / setattr_c(o, name, v): attr_get / attr_set from Python, so that
 * the tests can hold the slot path to getattr / setattr (tests/test_native.py) */
static int attr_args(PyObject *const *args, Py_ssize_t nargs, Py_ssize_t want, const char *fn)
{
    if (check_nargs(nargs, want, fn) < 0)
        return -1;
    if (!PyUnicode_Check(args[1])) {
        PyErr_Format(PyExc_TypeError, "%s: the name must be a str", fn);
        return -1;
    }
    return 0;
}

static PyObject *getattr_c(PyObject *mod, PyObject *const *args, Py_ssize_t nargs)
{
    if (attr_args(args, nargs, 2, "getattr_c") < 0)
        return NULL;
    return attr_get(args[0], args[1]);
}

static PyObject *setattr_c(PyObject *mod, PyObject *const *args, Py_ssize_t nargs)
{
    if (attr_args(args, nargs, 3, "setattr_c") < 0)
        return NULL;
    if (attr_set(args[0], args[1], args[2]) < 0)
        return NULL;
    Py_RETURN_NONE;
}

static PyMethodDef module_methods[] = {
    {"getattr_c", (PyCFunction)(void (*)(void))getattr_c, METH_FASTCALL,
     "getattr_c(o, name): getattr as the compiled code reads attributes (slots direct)."},
    {"setattr_c", (PyCFunction)(void (*)(void))setattr_c, METH_FASTCALL,
     "setattr_c(o, name, v): setattr as the compiled code writes attributes."},
    {"codec_register", (PyCFunction)codec_register, METH_VARARGS,
     "codec_register(Frame, {TYPE: cls}, si_scales, cmd_scales): what the codec builds."},
    {"cmd_frame", (PyCFunction)(void (*)(void))cmd_frame, METH_FASTCALL,
     "cmd_frame(TYPE, values, seq) -> (frame, saturated): SPIN_CMD / TILT_CMD from SI."},
    {"weighted_solve", (PyCFunction)(void (*)(void))weighted_solve, METH_FASTCALL,
     "weighted_solve(A, S, nu_minus_b, zb, u_out) -> info: the weighted A^+ step of (16)."},
    {"mocap_decode", (PyCFunction)(void (*)(void))mocap_decode, METH_FASTCALL,
     "mocap_decode(payload, MocapPose) -> MocapPose, or None (protocol.mocap.decode "
     "says why)."},
    {"pose_rate", (PyCFunction)(void (*)(void))pose_rate, METH_FASTCALL,
     "pose_rate(rate_from_pose, t_s, R_WB_rows): RateFromPose.on_pose in one call."},
    {"mocap_encode", (PyCFunction)(void (*)(void))mocap_encode, METH_FASTCALL,
     "mocap_encode(seq, t_ns, p_W, q_WB, valid) -> payload, or None (protocol.mocap.encode "
     "says why)."},
    {"truth_errors", (PyCFunction)(void (*)(void))truth_errors, METH_FASTCALL,
     "truth_errors(y, R_WD, p_W) -> (angle, |e_P|, e_R): lockstep's truth monitor."},
    {"mocap_take", (PyCFunction)(void (*)(void))mocap_take, METH_FASTCALL,
     "mocap_take(estimator, t_s, p_W, q_WB) -> True (taken as PoseEstimator.on_mocap "
     "takes it) or None (the Python method decides)."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef native_module = {
    PyModuleDef_HEAD_INIT, "holofc._native",
    "Compiled inner loops of the holofc simulator and controller (see the source's header).",
    -1, module_methods,
};

PyMODINIT_FUNC PyInit__native(void)
{
    if (PyType_Ready(&BodyType) < 0 || PyType_Ready(&DecType) < 0 ||
        PyType_Ready(&LawType) < 0 || PyType_Ready(&SmithType) < 0 ||
        PyType_Ready(&StackType) < 0 || PyType_Ready(&MissionType) < 0 ||
        PyType_Ready(&RowsType) < 0 || PyType_Ready(&SensorsType) < 0 ||
        PyType_Ready(&BoardsType) < 0)
        return NULL;
    for (int k = 0; k < MA_N; k++)
        if (!mocap_str[k] && !(mocap_str[k] = PyUnicode_InternFromString(mocap_attr_names[k])))
            return NULL;
    for (int k = 0; k < CH_N; k++)
        if (!ch_str[k] && !(ch_str[k] = PyUnicode_InternFromString(ch_names[k])))
            return NULL;
    for (int k = 0; k < PR_N; k++)
        if (!pr_str[k] && !(pr_str[k] = PyUnicode_InternFromString(pr_names[k])))
            return NULL;
    for (int k = 0; k < 5; k++)
        if (!md_str[k] && !(md_str[k] = PyUnicode_InternFromString(md_names[k])))
            return NULL;
    if (!row_nan && (!(row_nan = PyFloat_FromDouble(Py_NAN)) ||
                     !(row_zero = PyFloat_FromDouble(0.0)) ||
                     !(str_rp = PyUnicode_InternFromString("_p")) ||
                     !(str_rv = PyUnicode_InternFromString("_v")) ||
                     !(str_rR = PyUnicode_InternFromString("_R")) ||
                     !(str_rw = PyUnicode_InternFromString("_w")) ||
                     !(str_omega_B = PyUnicode_InternFromString("omega_B")) ||
                     !(str_t_gyro = PyUnicode_InternFromString("t_gyro_s"))))
        return NULL;
    PyObject *m = PyModule_Create(&native_module);
    if (!m)
        return NULL;
    Py_INCREF(&BodyType);
    Py_INCREF(&DecType);
    Py_INCREF(&LawType);
    Py_INCREF(&SmithType);
    Py_INCREF(&StackType);
    Py_INCREF(&MissionType);
    Py_INCREF(&RowsType);
    Py_INCREF(&SensorsType);
    Py_INCREF(&BoardsType);
    if (PyModule_AddObject(m, "Body", (PyObject *)&BodyType) < 0 ||
        PyModule_AddObject(m, "Decoupling", (PyObject *)&DecType) < 0 ||
        PyModule_AddObject(m, "Law", (PyObject *)&LawType) < 0 ||
        PyModule_AddObject(m, "Smith", (PyObject *)&SmithType) < 0 ||
        PyModule_AddObject(m, "Stack", (PyObject *)&StackType) < 0 ||
        PyModule_AddObject(m, "Mission", (PyObject *)&MissionType) < 0 ||
        PyModule_AddObject(m, "Rows", (PyObject *)&RowsType) < 0 ||
        PyModule_AddObject(m, "Sensors", (PyObject *)&SensorsType) < 0 ||
        PyModule_AddObject(m, "Boards", (PyObject *)&BoardsType) < 0) {
        Py_DECREF(m);
        return NULL;
    }
    if (codec_init_module(m) < 0 || flightlog_init_module(m) < 0 ||
        shell_init_module(m) < 0) {
        Py_DECREF(m);
        return NULL;
    }
    PyModule_AddIntConstant(m, "MAX_ROTORS", MAXR);
    return m;
}
