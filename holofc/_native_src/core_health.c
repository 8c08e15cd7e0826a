/* holofc/_native_src/core_health.c: the flight core's health record
 * (mirrors holofc/core/health.py update_health_py; included by module.c, one translation unit). */

/* ------------------------------------------------------------------ core health */

/* Stack.health(core, t_ns, missed): update_health_py (holofc/core/health.py, the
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
    /* the health record's class: registered for the slot path (bind_attr.c's rule) */
    static PyTypeObject *health_type; /* (registered types are kept: not dangling) */
    if (!(h = attr_get(core, ch_str[CH_HEALTH])))
        goto done;
    if (Py_TYPE(h) != health_type) {
        if (slot_register_type(Py_TYPE(h)) < 0)
            goto done;
        health_type = Py_TYPE(h);
    }
    if (!(imu = attr_get(core, ch_str[CH_IMU])) ||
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
