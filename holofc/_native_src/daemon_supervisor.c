/* holofc/_native_src/daemon_supervisor.c: the supervisor's quiet flying tick, compiled
 * (mirrors holofc/daemon/supervisor.py Supervisor.update for a FLYING tick with no fault
 * (its _flight_faults, _battery_low) and the reference under way; included by module.c,
 * one translation unit, after control_adapt.c whose helpers it uses).
 *
 * Every other tick (armed, failsafe, a kill, a fault, the shutdown's timeout, the
 * reference's end) returns NotImplemented before anything is written, and the caller
 * runs Supervisor.update, the definition (tests/test_native_adapt.py).  The only writes
 * of a quiet tick are the streaks' and the timers' of _flight_faults / _battery_low. */

enum { SV_STATE, SV_CFG, SV_KILL_SEEN, SV_SHUTTING, SV_T_SHUTDOWN, SV_OVERRUN, SV_NONFIN,
       SV_HOME_Z, SV_T_SAT, SV_T_BATT,
       /* the config's */
       SC_MOCAP_STALE, SC_IMU_STALE, SC_UC_TIMEOUT, SC_UC_STATUS_STALE, SC_OVERRUN_TICKS,
       SC_NONFIN_TICKS, SC_LANDED_H, SC_SAT_S, SC_POS_ERR, SC_BATT_V, SC_BATT_S,
       SC_SHUT_MAX,
       /* the health record's */
       SH_RC_KILL, SH_UC_STATE, SH_MOCAP_AGE, SH_OUTSIDE, SH_ATT_REF, SH_JUMP, SH_IMU_AGE,
       SH_UC_WRITE_AGE, SH_UC_UP, SH_UC_STATUS_AGE, SH_MISSED, SH_NONFIN, SH_Z, SH_SAT,
       SH_POS_ERR, SH_VBAT, SH_REF_DONE, SV_N };
static const char *const sv_names[SV_N] = {
    "state", "cfg", "_kill_seen", "shutting_down", "t_shutdown_s", "_overrun_streak",
    "_nonfinite_streak", "home_z_m", "_t_sat_start", "_t_batt_low",
    "mocap_stale_s", "imu_stale_s", "uc_timeout_s", "uc_status_stale_s", "overrun_ticks",
    "nonfinite_ticks", "landed_height_m", "saturation_s", "position_error_m",
    "battery_low_V", "battery_low_s", "shutdown_land_max_s",
    "rc_kill", "uc_state", "mocap_age_s", "outside_volume", "mocap_att_refusing",
    "mocap_jump", "imu_age_s", "uc_write_age_s", "uc_up", "uc_status_age_s", "missed",
    "nonfinite", "z_m", "saturated", "position_error_m", "vbat_V", "reference_done"};
static PyObject *sv_str[SV_N];

static int sv_init_names(void)
{
    return intern_names(sv_names, sv_str, SV_N);
}

/* o.name's truth (Python's `if o.name:`): 1 / 0, -1 an error */
static int sv_truth(PyObject *o, int k)
{
    PyObject *v = attr_get(o, sv_str[k]);
    if (!v)
        return -1;
    int r = PyObject_IsTrue(v);
    Py_DECREF(v);
    return r;
}

/* o.name as a number (a float, an int): 1 (in out), 0 another type, -1 an error */
static int sv_num(PyObject *o, int k, double *out)
{
    PyObject *v = attr_get(o, sv_str[k]);
    if (!v)
        return -1;
    int ok = 0;
    if (PyFloat_CheckExact(v)) {
        *out = PyFloat_AS_DOUBLE(v);
        ok = 1;
    } else if (PyLong_CheckExact(v)) {
        /* (an int compared with a float: exact in Python; here as long as it converts
         * exactly, which the supervisor's counts and thresholds do) */
        long long n = PyLong_AsLongLong(v);
        if (n == -1 && PyErr_Occurred()) {
            PyErr_Clear(); /* too large: the Python compares it */
        } else if (n > -(1LL << 53) && n < (1LL << 53)) {
            *out = (double)n;
            ok = 1;
        }
    }
    Py_DECREF(v);
    return ok;
}

/* o.name as an int (an int's subclass too: the UcState members, a bool; Python compares
 * and adds them as ints): 1 (in out), 0 another type, -1 an error */
static int sv_int(PyObject *o, int k, long long *out)
{
    PyObject *v = attr_get(o, sv_str[k]);
    if (!v)
        return -1;
    int ok = 0;
    if (PyLong_Check(v)) {
        *out = PyLong_AsLongLong(v);
        if (*out == -1 && PyErr_Occurred())
            PyErr_Clear(); /* too large: the Python's */
        else if (*out > -(1LL << 40) && *out < (1LL << 40))
            ok = 1;
    }
    Py_DECREF(v);
    return ok;
}

static int sv_set_int(PyObject *o, int k, long long v)
{
    PyObject *n = PyLong_FromLongLong(v);
    if (!n)
        return -1;
    int r = attr_set(o, sv_str[k], n);
    Py_DECREF(n);
    return r;
}

static int sv_set_float(PyObject *o, int k, double v)
{
    return attr_set_float(o, sv_str[k], v);
}

/* The config's thresholds, read once per config object: the supervisor's cfg is a
 * FailsafeSection, a frozen dataclass, whose values are fixed once it is made (a new
 * config is a new object: dataclasses.replace, a reload).  The object is held, so that
 * its address cannot be reused by another while it is the key. */
#define SV_NCFG (SC_SHUT_MAX - SC_MOCAP_STALE + 1)
static PyObject *sv_cfg_obj;
static double sv_cfg_val[SV_NCFG];

/* sv_cfg_val for c: 1, 0 (a threshold not a number: the method's), -1 an error */
static int sv_cfg(PyObject *c)
{
    if (c == sv_cfg_obj)
        return 1;
    PyObject *fp = PyObject_GetAttrString((PyObject *)Py_TYPE(c), "__dataclass_params__");
    if (!fp) {
        PyErr_Clear();
        return 0;
    }
    PyObject *fr = PyObject_GetAttrString(fp, "frozen");
    Py_DECREF(fp);
    int frozen = fr ? PyObject_IsTrue(fr) : -1;
    Py_XDECREF(fr);
    if (frozen <= 0) { /* not frozen: read per tick by the method */
        PyErr_Clear();
        return 0;
    }
    double v[SV_NCFG];
    for (int k = 0; k < SV_NCFG; k++) {
        int r = sv_num(c, SC_MOCAP_STALE + k, &v[k]);
        if (r <= 0)
            return r;
    }
    memcpy(sv_cfg_val, v, sizeof v);
    Py_INCREF(c);
    Py_XSETREF(sv_cfg_obj, c);
    return 1;
}
#define SVC(k) (sv_cfg_val[(k) - SC_MOCAP_STALE])

#define SV_TRY(x)                                                                         \
    do {                                                                                  \
        int r_ = (x);                                                                     \
        if (r_ < 0)                                                                       \
            return NULL;                                                                  \
        if (r_ == 0)                                                                      \
            Py_RETURN_NOTIMPLEMENTED;                                                     \
    } while (0)
/* a condition of the Python that ends the quiet tick: the method's case */
#define SV_NOT(x)                                                                         \
    do {                                                                                  \
        int r_ = (x);                                                                     \
        if (r_ < 0)                                                                       \
            return NULL;                                                                  \
        if (r_)                                                                           \
            Py_RETURN_NOTIMPLEMENTED;                                                     \
    } while (0)

/* sup_quiet(sup, t, h, FLYING, uc_armed, uc_killed) -> None (Supervisor.update(t, h)
 * done: a quiet flying tick) or NotImplemented (nothing done: the caller runs update).
 * FLYING: State.FLYING; uc_armed, uc_killed: the UcState values as ints. */
static PyObject *sup_quiet(PyObject *mod, PyObject *const *args, Py_ssize_t nargs)
{
    if (check_nargs(nargs, 6, "sup_quiet") < 0)
        return NULL;
    PyObject *sup = args[0], *t_o = args[1], *h = args[2], *flying = args[3];
    long long uc_armed = PyLong_AsLongLong(args[4]), uc_killed = PyLong_AsLongLong(args[5]);
    if (PyErr_Occurred())
        return NULL;
    if (!PyFloat_CheckExact(t_o))
        Py_RETURN_NOTIMPLEMENTED;
    double t = PyFloat_AS_DOUBLE(t_o);
    long long uc_state, missed, ovr, nonfin;
    SV_TRY(sv_int(h, SH_UC_STATE, &uc_state));
    /* (h.rc_kill or h.uc_state == _UC_KILLED or self._kill_seen): _rc_kill_tick's */
    SV_NOT(sv_truth(h, SH_RC_KILL));
    if (uc_state == uc_killed)
        Py_RETURN_NOTIMPLEMENTED;
    SV_NOT(sv_truth(sup, SV_KILL_SEEN));
    PyObject *s = attr_get(sup, sv_str[SV_STATE]);
    if (!s)
        return NULL;
    Py_DECREF(s); /* (compared by identity only; the supervisor holds it) */
    if (s != flying)
        Py_RETURN_NOTIMPLEMENTED;
    PyObject *c = attr_get(sup, sv_str[SV_CFG]);
    if (!c)
        return NULL;
    int cr = sv_cfg(c);
    Py_DECREF(c); /* (held by sv_cfg_obj from now on) */
    if (cr < 0)
        return NULL;
    if (cr == 0)
        Py_RETURN_NOTIMPLEMENTED;
    /* _flight_faults, in its order; any fault: the method's */
    if (uc_state >= 0 && uc_state != uc_armed)
        Py_RETURN_NOTIMPLEMENTED;
    double a, b;
    SV_TRY(sv_num(h, SH_MOCAP_AGE, &a));
    b = SVC(SC_MOCAP_STALE);
    if (a > b)
        Py_RETURN_NOTIMPLEMENTED;
    SV_NOT(sv_truth(h, SH_OUTSIDE));
    SV_NOT(sv_truth(h, SH_ATT_REF));
    SV_NOT(sv_truth(h, SH_JUMP));
    SV_TRY(sv_num(h, SH_IMU_AGE, &a));
    b = SVC(SC_IMU_STALE);
    if (a > b)
        Py_RETURN_NOTIMPLEMENTED;
    SV_TRY(sv_num(h, SH_UC_WRITE_AGE, &a));
    b = SVC(SC_UC_TIMEOUT);
    if (a > b)
        Py_RETURN_NOTIMPLEMENTED;
    int up = sv_truth(h, SH_UC_UP);
    if (up < 0)
        return NULL;
    if (!up)
        Py_RETURN_NOTIMPLEMENTED;
    SV_TRY(sv_num(h, SH_UC_STATUS_AGE, &a));
    b = SVC(SC_UC_STATUS_STALE);
    if (a > b)
        Py_RETURN_NOTIMPLEMENTED;
    /* self._overrun_streak = self._overrun_streak + h.missed if h.missed else 0 */
    SV_TRY(sv_int(h, SH_MISSED, &missed));
    SV_TRY(sv_int(sup, SV_OVERRUN, &ovr));
    ovr = missed ? ovr + missed : 0;
    b = SVC(SC_OVERRUN_TICKS);
    if ((double)ovr >= b)
        Py_RETURN_NOTIMPLEMENTED;
    /* the non-finite streak: any non-finite output is a fault (NONFINITE or _PERSISTENT) */
    SV_NOT(sv_truth(h, SH_NONFIN));
    nonfin = 0;
    b = SVC(SC_NONFIN_TICKS);
    if ((double)nonfin >= b)
        Py_RETURN_NOTIMPLEMENTED;
    /* saturation while airborne, held for saturation_s */
    double z, home, lh, tss;
    SV_TRY(sv_num(h, SH_Z, &z));
    SV_TRY(sv_num(sup, SV_HOME_Z, &home));
    lh = SVC(SC_LANDED_H);
    SV_TRY(sv_num(sup, SV_T_SAT, &tss));
    int airborne = z - home > lh, sat = sv_truth(h, SH_SAT);
    if (sat < 0)
        return NULL;
    int sat_timing = sat && airborne, sat_set = 0; /* sat_set: _t_sat_start = t */
    if (sat_timing) {
        if (tss == INFINITY) {
            tss = t;
            sat_set = 1;
        }
        b = SVC(SC_SAT_S);
        if (t - tss >= b)
            Py_RETURN_NOTIMPLEMENTED;
    }
    SV_TRY(sv_num(h, SH_POS_ERR, &a));
    b = SVC(SC_POS_ERR);
    if (a > b || !isfinite(a))
        Py_RETURN_NOTIMPLEMENTED;
    /* _battery_low */
    double bv, vbat, tbl;
    bv = SVC(SC_BATT_V);
    SV_TRY(sv_num(h, SH_VBAT, &vbat));
    SV_TRY(sv_num(sup, SV_T_BATT, &tbl));
    int batt_timing = !(bv <= 0.0 || !(0.0 < vbat && vbat < bv)), batt_set = 0;
    if (batt_timing) {
        if (tbl == INFINITY) {
            tbl = t;
            batt_set = 1;
        }
        b = SVC(SC_BATT_S);
        if (t - tbl >= b)
            Py_RETURN_NOTIMPLEMENTED;
    }
    /* update: the shutdown's timeout, then the reference's end (both the method's) */
    int shut = sv_truth(sup, SV_SHUTTING);
    if (shut < 0)
        return NULL;
    if (shut) {
        double ts, sm;
        SV_TRY(sv_num(sup, SV_T_SHUTDOWN, &ts));
        sm = SVC(SC_SHUT_MAX);
        if (t - ts > sm)
            Py_RETURN_NOTIMPLEMENTED;
    }
    SV_NOT(sv_truth(h, SH_REF_DONE));
    /* the quiet tick's writes, as _flight_faults and _battery_low make them */
    if (sv_set_int(sup, SV_OVERRUN, ovr) < 0 || sv_set_int(sup, SV_NONFIN, nonfin) < 0)
        return NULL;
    if (!sat_timing) {
        if (sv_set_float(sup, SV_T_SAT, INFINITY) < 0)
            return NULL;
    } else if (sat_set && attr_set(sup, sv_str[SV_T_SAT], t_o) < 0) {
        return NULL;
    }
    if (!batt_timing) {
        if (sv_set_float(sup, SV_T_BATT, INFINITY) < 0)
            return NULL;
    } else if (batt_set && attr_set(sup, sv_str[SV_T_BATT], t_o) < 0) {
        return NULL;
    }
    Py_RETURN_NONE;
}
#undef SV_TRY
#undef SV_NOT
