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
