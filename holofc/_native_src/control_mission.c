/* holofc/_native_src/control_mission.c: the mission's reference sample
 * (mirrors holofc/control/mission.py, trajectory.py; included by module.c, one translation unit). */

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
