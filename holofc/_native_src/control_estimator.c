/* holofc/_native_src/control_estimator.c: the pose estimator's mocap take
 * (mirrors holofc/control/estimator.py; included by module.c, one translation unit). */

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
       MA_INNOV_RAD, MA_IN_FLIGHT, MA_VOL_LO, MA_VOL_HI, MA_LAST_RAW, MA_FROZEN_RUN,
       MA_SEEN_REAL, MA_REFUSED_RUN, MA_STATS, MA_T_ATT, MA_ATT_RUN, MA_DRIFT, MA_GYRO_FS,
       MA_T_GYRO_SAT, MA_S_N, MA_S_POS_RATIO, MA_S_ATT_RATIO, MA_S_MAX_POS_RATIO,
       MA_S_MAX_ATT_RATIO, MA_S_SUM_M, MA_S_SUM_RAD, MA_S_MAX_M, MA_S_MAX_RAD, MA_N };
static const char *const mocap_attr_names[MA_N] = {
    "_p", "_v", "_R", "_w", "_p_pose", "t_mocap_s", "t_pose_s", "_n_pose", "min_spacing_s",
    "_gap_s", "margin_m", "v_unc_m_s", "a_unc_m_s2", "margin_rad", "w_unc_rad_s",
    "dw_unc_rad_s2", "gate_max_m", "gate_max_rad", "_vfilt", "p_W", "v_W", "R_WB", "_off",
    "counters", "reanchor_jump_m", "last_innovation_m", "_z1", "_z2", "b0", "b1", "b2", "a1",
    "a2", "accepted", "last_innovation_rad", "in_flight", "volume_lo_m", "volume_hi_m",
    "_last_raw", "frozen_run", "_seen_real", "refused_run", "stats", "t_att_s",
    "att_refused_run", "gyro_drift_rad_s", "gyro_full_scale_rad_s", "_t_gyro_sat_s", "n",
    "pos_ratio", "att_ratio", "max_pos_ratio", "max_att_ratio", "sum_innov_m",
    "sum_innov_rad", "max_innov_m", "max_innov_rad"};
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

/* 3 exact floats of a list or tuple (the flight volume's bounds), 1; anything else 0 */
static int mocap_exact3(PyObject *o, double *d)
{
    if (!(PyList_CheckExact(o) || PyTuple_CheckExact(o)) || PySequence_Fast_GET_SIZE(o) < 3)
        return 0;
    PyObject **it = PySequence_Fast_ITEMS(o);
    for (int i = 0; i < 3; i++) {
        if (!PyFloat_CheckExact(it[i]))
            return 0;
        d[i] = PyFloat_AS_DOUBLE(it[i]);
    }
    return 1;
}

/* PoseEstimator._screen's verdict on a finite pose, without its side effects: 1 passes
 * (*same: the previous pose's floats equal, its tuple comparison; *seen: _seen_real),
 * 0 refused, or a state this does not read (the method decides and counts), -1 error.
 * Its checks in its order: beyond ABSURD_M, outside the flight volume, the zero pose
 * after a real one, a frozen repeat in flight. */
static int mocap_screen(PyObject *est, const double *p, const double *q, int *same, int *seen)
{
    for (int i = 0; i < 3; i++)
        if (!(-1.0e4 < p[i] && p[i] < 1.0e4)) /* _ABSURD_LO < p < ABSURD_M */
            return 0;
    PyObject *lo = attr_get(est, mocap_str[MA_VOL_LO]);
    PyObject *hi = lo ? attr_get(est, mocap_str[MA_VOL_HI]) : NULL;
    if (!hi) {
        Py_XDECREF(lo);
        return -1;
    }
    int rc = 1;
    if (lo != Py_None && hi != Py_None) {
        double l[3], h[3];
        rc = mocap_exact3(lo, l) && mocap_exact3(hi, h);
        for (int i = 0; rc && i < 3; i++)
            if (!(l[i] <= p[i] && p[i] <= h[i]))
                rc = 0;
    }
    Py_DECREF(lo);
    Py_DECREF(hi);
    if (rc <= 0)
        return rc;
    PyObject *o = attr_get(est, mocap_str[MA_SEEN_REAL]);
    if (!o)
        return -1;
    *seen = PyObject_IsTrue(o);
    Py_DECREF(o);
    if (*seen < 0)
        return -1;
    if (p[0] == 0.0 && p[1] == 0.0 && p[2] == 0.0 && q[0] == 1.0 && q[1] == 0.0 &&
        q[2] == 0.0 && q[3] == 0.0 && *seen)
        return 0;
    PyObject *raw = attr_get(est, mocap_str[MA_LAST_RAW]);
    if (!raw)
        return -1;
    *same = 0;
    if (raw != Py_None) {
        if (!PyTuple_CheckExact(raw) || PyTuple_GET_SIZE(raw) != 7)
            rc = 0;
        int eq = 1;
        for (int i = 0; rc && i < 7; i++) {
            PyObject *f = PyTuple_GET_ITEM(raw, i);
            if (!PyFloat_CheckExact(f))
                rc = 0;
            else if (PyFloat_AS_DOUBLE(f) != (i < 3 ? p[i] : q[i - 3]))
                eq = 0;
        }
        *same = rc && eq;
    }
    Py_DECREF(raw);
    if (rc <= 0)
        return rc;
    if (*same) {
        PyObject *fl = attr_get(est, mocap_str[MA_IN_FLIGHT]);
        if (!fl)
            return -1;
        int in_flight = PyObject_IsTrue(fl);
        Py_DECREF(fl);
        if (in_flight < 0)
            return -1;
        if (in_flight)
            return 0; /* frozen in flight: refused */
    }
    return 1;
}

/* o.name = o.name + 1 for an int attribute (or 0 when reset), 0 or -1 */
static int mocap_count(PyObject *o, int k, int reset)
{
    long n = 0;
    if (!reset) {
        PyObject *v = attr_get(o, mocap_str[k]);
        if (!v)
            return -1;
        n = PyLong_AsLong(v);
        Py_DECREF(v);
        if (n == -1 && PyErr_Occurred())
            return -1;
        n += 1;
    }
    PyObject *v = PyLong_FromLong(n);
    if (!v)
        return -1;
    int rc = attr_set(o, mocap_str[k], v);
    Py_DECREF(v);
    return rc;
}

/* PoseEstimator._accepted: the taken pose's innovations and test ratios into stats */
static int mocap_stats(PyObject *est, double innov, double dth, double lim_m, double lim_r)
{
    PyObject *s = attr_get(est, mocap_str[MA_STATS]);
    if (!s)
        return -1;
    int err = 0;
    double sm = mocap_float(s, MA_S_SUM_M, &err), sr = mocap_float(s, MA_S_SUM_RAD, &err);
    double mm = mocap_float(s, MA_S_MAX_M, &err), mr = mocap_float(s, MA_S_MAX_RAD, &err);
    double mpr = mocap_float(s, MA_S_MAX_POS_RATIO, &err);
    double mar = mocap_float(s, MA_S_MAX_ATT_RATIO, &err);
    double r = lim_m > 0.0 ? innov / lim_m : 0.0, ra = lim_r > 0.0 ? dth / lim_r : 0.0;
    int rc = err ? -1 : 0;
    if (!rc)
        rc = mocap_count(s, MA_S_N, 0) < 0 || mocap_set_float(s, MA_S_POS_RATIO, r) < 0 ||
             mocap_set_float(s, MA_S_ATT_RATIO, ra) < 0 ||
             mocap_set_float(s, MA_S_SUM_M, sm + innov) < 0 ||
             mocap_set_float(s, MA_S_SUM_RAD, sr + dth) < 0 ||
             (innov > mm && mocap_set_float(s, MA_S_MAX_M, innov) < 0) ||
             (dth > mr && mocap_set_float(s, MA_S_MAX_RAD, dth) < 0) ||
             (r > mpr && mocap_set_float(s, MA_S_MAX_POS_RATIO, r) < 0) ||
             (ra > mar && mocap_set_float(s, MA_S_MAX_ATT_RATIO, ra) < 0)
                 ? -1 : 0;
    Py_DECREF(s);
    return rc;
}

/* mocap_take(estimator, t_s, p_W, q_WB[, valid]) -> True (taken as on_mocap takes it)
 * or None (nothing changed: the Python method decides).
 * With valid (the whole method, from its start): the pose checks, _screen (its side
 * effects: _last_raw, frozen_run), the gate, the take and _accepted's statistics,
 * t_att_s, _seen_real; an input it cannot read is None too (the method raises its
 * error).  Without (the method's own call after its _screen): the gate and the take,
 * the caller does the rest. */
static PyObject *mocap_take(PyObject *mod, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 4 && nargs != 5) {
        PyErr_Format(PyExc_TypeError, "mocap_take() takes 4 or 5 arguments (%zd given)", nargs);
        return NULL;
    }
    const int whole = nargs == 5;
    PyObject *est = args[0];
    if (whole) {
        int valid = PyObject_IsTrue(args[4]);
        if (valid <= 0) { /* invalid (or its truth an error): the method's */
            PyErr_Clear();
            Py_RETURN_NONE;
        }
    }
    double t_s = PyFloat_AsDouble(args[1]);
    if (t_s == -1.0 && PyErr_Occurred())
        goto bad_input;
    double p[3], q[4];
    /* 3 and 4 values exactly (a scalar or another length: the Python method's error) */
    Py_ssize_t lp = PyObject_Length(args[2]), lq = lp == 3 ? PyObject_Length(args[3]) : -1;
    if (lp != 3 || lq != 4) {
        PyErr_Clear();
        Py_RETURN_NONE;
    }
    if (read_channels(args[2], p, 3, "p_W") < 0 || read_channels(args[3], q, 4, "q_WB") < 0)
        goto bad_input;
    if (!(isfinite(t_s) && isfinite(p[0]) && isfinite(p[1]) && isfinite(p[2]) &&
          isfinite(q[0]) && isfinite(q[1]) && isfinite(q[2]) && isfinite(q[3])))
        Py_RETURN_NONE;
    int same = 0, seen = 1;
    if (whole) {
        int sc = mocap_screen(est, p, q, &same, &seen);
        if (sc < 0)
            return NULL;
        if (sc == 0)
            Py_RETURN_NONE; /* refused by the screen (the method counts it) */
    }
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
    double gap_s = mocap_float(est, MA_GAP, &err), t_att = mocap_float(est, MA_T_ATT, &err);
    double drift = mocap_float(est, MA_DRIFT, &err), fs = mocap_float(est, MA_GYRO_FS, &err);
    if (err)
        return NULL;
    double lim = mm + dt_pose * (vu + 0.5 * au * dt_pose);
    lim = lim < gm ? lim : gm; /* min(gate_max_m, ...) */
    if (innov > lim)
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
    /* min(gate_max_rad, step bound + the gyros' drift since the last attitude taken);
     * _accepted's test ratio is against the step bound alone */
    double limr0 = mr + dt_pose * (wu + 0.5 * du * dt_pose), limr = limr0 + drift * (t_p - t_att);
    limr = limr < gr ? limr : gr;
    limr0 = limr0 < gr ? limr0 : gr;
    if (!(dth <= limr) || dt_pose > gap_s)
        Py_RETURN_NONE; /* off the gate (a re-anchoring?), the attitude refused, or a gap */
    const int sat = fabs(wa[0]) >= fs || fabs(wa[1]) >= fs || fabs(wa[2]) >= fs;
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
    PyObject *np1 = PyLong_FromLong(n_pose + 1);
    PyObject *ts = PyFloat_CheckExact(args[1]) ? Py_NewRef(args[1]) : PyFloat_FromDouble(t_s);
    double raw[7] = {p[0], p[1], p[2], q[0], q[1], q[2], q[3]};
    PyObject *rawt = whole ? num_tuple(raw, NULL, 7) : NULL;
    int ok = pl && vl && Rl && off && cn && np1 && ts && (rawt || !whole);
    if (ok && !PyList_Check(off)) {
        PyErr_SetString(PyExc_TypeError, "_off: a list");
        ok = 0;
    }
    ok = ok && mocap_set_float(est, MA_REANCHOR, 0.0) == 0 &&
             mocap_set_float(est, MA_INNOV, innov) == 0 &&
             mocap_set_float(est, MA_INNOV_RAD, dth) == 0 &&
             (!sat || attr_set(est, mocap_str[MA_T_GYRO_SAT], ts) == 0) &&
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
             mocap_count(cn, MA_ACCEPTED, 0) == 0;
    /* the whole method: _screen's record, _accepted, and on_mocap's lines after _take */
    ok = ok && (!whole ||
                (attr_set(est, mocap_str[MA_LAST_RAW], rawt) == 0 &&
                 mocap_count(est, MA_FROZEN_RUN, !same) == 0 &&
                 (seen || !(p[0] != 0.0 || p[1] != 0.0 || p[2] != 0.0) ||
                  attr_set(est, mocap_str[MA_SEEN_REAL], Py_True) == 0) &&
                 mocap_count(est, MA_REFUSED_RUN, 1) == 0 &&
                 mocap_stats(est, innov, dth, lim, limr0) == 0 &&
                 attr_set(est, mocap_str[MA_T_ATT], ts) == 0 &&
                 mocap_count(est, MA_ATT_RUN, 1) == 0));
    Py_XDECREF(pl), Py_XDECREF(vl), Py_XDECREF(Rl), Py_XDECREF(off), Py_XDECREF(cn);
    Py_XDECREF(np1), Py_XDECREF(ts), Py_XDECREF(rawt);
    if (ok) {
        Py_INCREF(Py_True);
        res = Py_True;
    }
done:
    Py_XDECREF(z1l);
    Py_XDECREF(z2l);
    return res;
bad_input: /* the whole method: its own conversion raises the error */
    if (!whole)
        return NULL;
    PyErr_Clear();
    Py_RETURN_NONE;
}
