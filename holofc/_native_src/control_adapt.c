/* holofc/_native_src/control_adapt.c: the per-sample parts of the servo's delay
 * identification and of the mocap latency compensation, compiled (mirrors
 * holofc/control/servo_adapt.py ServoDelayAdapter.on_imu and holofc/control/latency.py
 * MocapLatency.lead_velocity; included by module.c, one translation unit).
 *
 * Both are the Python methods transcribed on the same floats in the same order (IEEE
 * double, no contraction: setup.py's -ffp-contract=off), so they agree to the last bit
 * (tests/test_native_adapt.py).  Everything is read and checked first; a case the
 * transcription does not cover (another type or length, a division the Python would
 * raise on) returns NotImplemented before anything is written, and the caller runs the
 * Python method, the definition (FlightStack.on_imu / on_mocap). */

enum { AD_YD_PREV, AD_T_PREV, AD_SKIPPED, AD_TAU, AD_SEG, AD_SGG, AD_SG, AD_SE, AD_SW,
       AD_T_SINCE, AD_MIN_EXC, AD_D_HAT, AD_HOLD, AD_DT_TICK, AD_MOVE,
       LT_L, LT_SKIPPED, LT_TAU, LT_D_W, LT_V_PREV, LT_T_PREV, LT_LEADS, LT_V, LT_T_POSE,
       LT_V_W, LT_DATA, AD_N };
static const char *const ad_names[AD_N] = {
    "_yd_prev", "_t_prev", "skipped", "tau_s", "_seg", "_sgg", "_sg", "_se", "_sw",
    "_t_since", "min_excitation", "d_hat_s", "hold_s", "dt_tick_s", "_move",
    "latency_s", "skipped", "tau_s", "d_W", "_v_prev", "_t_prev", "leads", "_v", "t_pose_s",
    "v_W", "data"};
static PyObject *ad_str[AD_N];

static int ad_init_names(void)
{
    return intern_names(ad_names, ad_str, AD_N);
}

/* o.name as a double: a float or an int (what the Python arithmetic would take); 1 ok,
 * 0 another type (the caller's NotImplemented), -1 an error */
static int ad_num(PyObject *o, int k, double *out)
{
    PyObject *v = attr_get(o, ad_str[k]);
    if (!v)
        return -1;
    int ok = 0;
    if (PyFloat_CheckExact(v)) {
        *out = PyFloat_AS_DOUBLE(v);
        ok = 1;
    } else if (PyLong_CheckExact(v)) {
        *out = PyLong_AsDouble(v);
        ok = (*out == -1.0 && PyErr_Occurred()) ? -1 : 1;
    }
    Py_DECREF(v);
    return ok;
}

/* o.name as a float exactly (a state the Python keeps as floats); 1, 0 or -1 as above */
static int ad_float(PyObject *o, int k, double *out)
{
    PyObject *v = attr_get(o, ad_str[k]);
    if (!v)
        return -1;
    int ok = PyFloat_CheckExact(v);
    if (ok)
        *out = PyFloat_AS_DOUBLE(v);
    Py_DECREF(v);
    return ok;
}

/* a list of n exact floats: 1 (values in out), 0 anything else */
static int ad_list_floats(PyObject *l, Py_ssize_t n, double *out)
{
    if (!PyList_CheckExact(l) || PyList_GET_SIZE(l) != n)
        return 0;
    for (Py_ssize_t i = 0; i < n; i++) {
        PyObject *v = PyList_GET_ITEM(l, i);
        if (!PyFloat_CheckExact(v))
            return 0;
        out[i] = PyFloat_AS_DOUBLE(v);
    }
    return 1;
}

/* o.name = a new float (0 or -1) */
static int ad_set_float(PyObject *o, int k, double v)
{
    return attr_set_float(o, ad_str[k], v);
}

/* o.name += 1 on an int counter (0 or -1) */
static int ad_count(PyObject *o, int k)
{
    PyObject *n = attr_get(o, ad_str[k]);
    if (!n)
        return -1;
    PyObject *one = PyLong_FromLong(1);
    PyObject *n1 = one ? PyNumber_Add(n, one) : NULL;
    Py_DECREF(n);
    Py_XDECREF(one);
    if (!n1)
        return -1;
    int r = attr_set(o, ad_str[k], n1);
    Py_DECREF(n1);
    return r;
}

/* The adapter's and the compensation's classes are registered for the slot path on first
 * sight (bind_attr.c's rule, as core_health.c does the health record's): plain __slots__
 * classes, their instances' attributes set, the classes never changed at run time.  Their
 * generic getattr from C cost more than the Python's specialised LOAD_ATTR (measured). */
static int ad_register(PyObject *o, PyTypeObject **seen)
{
    if (Py_TYPE(o) == *seen)
        return 0;
    if (slot_register_type(Py_TYPE(o)) < 0)
        return -1;
    *seen = Py_TYPE(o); /* (registered types are kept: not dangling) */
    return 0;
}
static PyTypeObject *ad_type_seen, *lt_type_seen, *est_type_seen;

#define AD_TRY(x)                                                                         \
    do {                                                                                  \
        int r_ = (x);                                                                     \
        if (r_ < 0)                                                                       \
            return NULL;                                                                  \
        if (r_ == 0)                                                                      \
            Py_RETURN_NOTIMPLEMENTED;                                                     \
    } while (0)

/* servo_delay_imu(adapter, t_s, alpha_meas, y_d) -> ServoDelayAdapter.on_imu's result
 * (None or the predictor's new delay, from adapter._move), or NotImplemented (nothing
 * done: the caller runs the method).  Covered: four servos, the readings lists of floats
 * (the IMU decoder's, the Smith predictor's), t_s a float, the state as on_imu keeps it. */
static PyObject *servo_delay_imu(PyObject *mod, PyObject *const *args, Py_ssize_t nargs)
{
    if (check_nargs(nargs, 4, "servo_delay_imu") < 0)
        return NULL;
    PyObject *ad = args[0], *t_o = args[1], *am_o = args[2], *yd_o = args[3];
    if (ad_register(ad, &ad_type_seen) < 0)
        return NULL;
    double am[4], yd[4], yp[4] = {0.0, 0.0, 0.0, 0.0}, t_prev;
    if (!PyFloat_CheckExact(t_o) || !ad_list_floats(am_o, 4, am) || !ad_list_floats(yd_o, 4, yd))
        Py_RETURN_NOTIMPLEMENTED;
    double t_s = PyFloat_AS_DOUBLE(t_o);
    PyObject *yp_o = attr_get(ad, ad_str[AD_YD_PREV]);
    if (!yp_o)
        return NULL;
    int have_yp = yp_o != Py_None, ok = !have_yp || ad_list_floats(yp_o, 4, yp);
    Py_DECREF(yp_o);
    if (!ok)
        Py_RETURN_NOTIMPLEMENTED;
    AD_TRY(ad_float(ad, AD_T_PREV, &t_prev));
    double dt = t_s - t_prev;
    /* self._yd_prev, self._t_prev = y_d[:], t_s */
    int early = !have_yp || !(0.0 < dt && dt < 0.05);
    int skip = !early && !(isfinite(am[0]) && isfinite(am[1]) && isfinite(am[2]) &&
                           isfinite(am[3]) && isfinite(yd[0]) && isfinite(yd[1]) &&
                           isfinite(yd[2]) && isfinite(yd[3]));
    if (early || skip) {
        if (skip && ad_count(ad, AD_SKIPPED) < 0)
            return NULL;
        PyObject *copy = PyList_GetSlice(yd_o, 0, 4);
        if (!copy)
            return NULL;
        int r = attr_set(ad, ad_str[AD_YD_PREV], copy);
        Py_DECREF(copy);
        if (r < 0 || attr_set(ad, ad_str[AD_T_PREV], t_o) < 0)
            return NULL;
        Py_RETURN_NONE;
    }
    double tau, seg, sgg, sg, se, sw, t_since, min_exc, hold, dt_tick;
    AD_TRY(ad_num(ad, AD_TAU, &tau));
    AD_TRY(ad_float(ad, AD_SEG, &seg));
    AD_TRY(ad_float(ad, AD_SGG, &sgg));
    AD_TRY(ad_float(ad, AD_SG, &sg));
    AD_TRY(ad_float(ad, AD_SE, &se));
    AD_TRY(ad_float(ad, AD_SW, &sw));
    AD_TRY(ad_float(ad, AD_T_SINCE, &t_since));
    AD_TRY(ad_num(ad, AD_MIN_EXC, &min_exc));
    AD_TRY(ad_num(ad, AD_HOLD, &hold));
    AD_TRY(ad_num(ad, AD_DT_TICK, &dt_tick));
    if (tau == 0.0) /* the Python's ZeroDivisionError */
        Py_RETURN_NOTIMPLEMENTED;
    /* y_d' and the mismatch (with the pot's offset), per servo */
    double g0 = (yd[0] - yp[0]) / dt, g1 = (yd[1] - yp[1]) / dt;
    double g2 = (yd[2] - yp[2]) / dt, g3 = (yd[3] - yp[3]) / dt;
    double e0 = am[0] - yd[0], e1 = am[1] - yd[1], e2 = am[2] - yd[2], e3 = am[3] - yd[3];
    double k = exp(-dt / tau);
    seg = seg * k + e0 * g0 * dt + e1 * g1 * dt + e2 * g2 * dt + e3 * g3 * dt;
    sgg = sgg * k + g0 * g0 * dt + g1 * g1 * dt + g2 * g2 * dt + g3 * g3 * dt;
    sg = sg * k + g0 * dt + g1 * dt + g2 * dt + g3 * dt;
    se = se * k + e0 * dt + e1 * dt + e2 * dt + e3 * dt;
    sw = sw * k + dt + dt + dt + dt;
    if (sw == 0.0) /* (not with dt > 0 and a finite sw: the Python's ZeroDivisionError) */
        Py_RETURN_NOTIMPLEMENTED;
    double var = sgg - sg * sg / sw;
    t_since += dt;
    int excited = !(var < min_exc);
    if (excited && var == 0.0) /* min_excitation <= 0: the Python's ZeroDivisionError */
        Py_RETURN_NOTIMPLEMENTED;
    /* the state, in on_imu's order (nothing below is refused) */
    PyObject *copy = PyList_GetSlice(yd_o, 0, 4);
    if (!copy)
        return NULL;
    int r = attr_set(ad, ad_str[AD_YD_PREV], copy);
    Py_DECREF(copy);
    if (r < 0 || attr_set(ad, ad_str[AD_T_PREV], t_o) < 0 ||
        ad_set_float(ad, AD_SEG, seg) < 0 || ad_set_float(ad, AD_SGG, sgg) < 0 ||
        ad_set_float(ad, AD_SG, sg) < 0 || ad_set_float(ad, AD_SE, se) < 0 ||
        ad_set_float(ad, AD_SW, sw) < 0 || ad_set_float(ad, AD_T_SINCE, t_since) < 0)
        return NULL;
    if (!excited)
        Py_RETURN_NONE;
    double d = -(seg - se * sg / sw) / var;
    if (ad_set_float(ad, AD_D_HAT, d) < 0)
        return NULL;
    if (t_since < hold || fabs(d) < dt_tick)
        Py_RETURN_NONE;
    /* return self._move(d): the rebuild's decision (rare), in Python */
    PyObject *d_o = PyFloat_FromDouble(d);
    if (!d_o)
        return NULL;
    PyObject *res = PyObject_CallMethodOneArg(ad, ad_str[AD_MOVE], d_o);
    Py_DECREF(d_o);
    return res;
}

/* a C-contiguous float64 buffer of n values: 1 (the view held in v), 0 anything else
 * (no view held, no error) */
static int ad_f64_view(PyObject *o, Py_buffer *v, Py_ssize_t n, int writable)
{
    if (!PyObject_CheckBuffer(o))
        return 0;
    if (PyObject_GetBuffer(o, v, (writable ? PyBUF_WRITABLE : 0) | PyBUF_FORMAT |
                                     PyBUF_C_CONTIGUOUS) < 0) {
        PyErr_Clear();
        return 0;
    }
    if (!is_f64(v) || v->ndim != 1 || v->len != n * (Py_ssize_t)sizeof(double)) {
        PyBuffer_Release(v);
        return 0;
    }
    return 1;
}

/* latency_lead(latency, est, p_ddot_W) -> None (MocapLatency.lead_velocity done), or
 * NotImplemented (nothing done: the caller runs the method).  Covered: p_ddot_W a float64
 * 3-vector (the controller model's), est._v a list of three floats, est.v_W.data a
 * writable float64 3-vector (what lead_velocity writes through), the state as the method
 * keeps it. */
static PyObject *latency_lead(PyObject *mod, PyObject *const *args, Py_ssize_t nargs)
{
    if (check_nargs(nargs, 3, "latency_lead") < 0)
        return NULL;
    PyObject *lat = args[0], *est = args[1], *pdd = args[2];
    if (ad_register(lat, &lt_type_seen) < 0)
        return NULL;
    (void)est_type_seen; /* (the estimator: a Slotted class, registered by SlotMeta) */
    double L;
    AD_TRY(ad_float(lat, LT_L, &L));
    if (L <= 0.0)
        Py_RETURN_NONE;
    double a[3], v[3], d[3], vp[3] = {0.0, 0.0, 0.0}, t, t_prev, tau = 0.0;
    Py_buffer pb;
    if (!ad_f64_view(pdd, &pb, 3, 0))
        Py_RETURN_NOTIMPLEMENTED;
    memcpy(a, pb.buf, sizeof a); /* (p_ddot_W.tolist(): the same doubles) */
    PyBuffer_Release(&pb);
    PyObject *o = attr_get(est, ad_str[LT_V]);
    if (!o)
        return NULL;
    int ok = ad_list_floats(o, 3, v);
    Py_DECREF(o);
    if (!ok)
        Py_RETURN_NOTIMPLEMENTED;
    PyObject *t_o = attr_get(est, ad_str[LT_T_POSE]);
    if (!t_o)
        return NULL;
    ok = PyFloat_CheckExact(t_o);
    t = ok ? PyFloat_AS_DOUBLE(t_o) : 0.0;
    if (!ok) {
        Py_DECREF(t_o);
        Py_RETURN_NOTIMPLEMENTED;
    }
    if (!(isfinite(a[0]) && isfinite(a[1]) && isfinite(a[2]) && isfinite(v[0]) &&
          isfinite(v[1]) && isfinite(v[2]))) {
        Py_DECREF(t_o);
        if (ad_count(lat, LT_SKIPPED) < 0)
            return NULL;
        Py_RETURN_NONE;
    }
    /* the rest read and checked before anything is written */
    PyObject *d_o = NULL, *vp_o = NULL, *vw_o = NULL, *data = NULL;
    PyObject *res = NULL;
    Py_buffer mb;
    int have_mb = 0, r;
#define LT_CHECK(x)                                                                       \
    do {                                                                                  \
        r = (x);                                                                          \
        if (r < 0)                                                                        \
            goto done;                                                                    \
        if (r == 0) {                                                                     \
            res = Py_NewRef(Py_NotImplemented);                                           \
            goto done;                                                                    \
        }                                                                                 \
    } while (0)
    LT_CHECK((d_o = attr_get(lat, ad_str[LT_D_W])) ? 1 : -1);
    LT_CHECK(ad_list_floats(d_o, 3, d));
    LT_CHECK((vp_o = attr_get(lat, ad_str[LT_V_PREV])) ? 1 : -1);
    int have_vp = vp_o != Py_None;
    if (have_vp)
        LT_CHECK(ad_list_floats(vp_o, 3, vp));
    LT_CHECK(ad_float(lat, LT_T_PREV, &t_prev));
    double dt = t - t_prev;
    int lowpass = have_vp && 0.0 < dt && dt < 0.05;
    if (lowpass) {
        LT_CHECK(ad_num(lat, LT_TAU, &tau));
        if (tau + dt == 0.0) /* the Python's ZeroDivisionError */
            LT_CHECK(0);
    }
    LT_CHECK((vw_o = attr_get(est, ad_str[LT_V_W])) ? 1 : -1);
    LT_CHECK((data = attr_get(vw_o, ad_str[LT_DATA])) ? 1 : -1);
    LT_CHECK(ad_f64_view(data, &mb, 3, 1));
    have_mb = 1;
    /* consecutive poses: d's low-pass */
    if (lowpass) {
        double k = dt / (tau + dt), nd[3];
        nd[0] = d[0] + k * ((v[0] - vp[0]) / dt - a[0] - d[0]);
        nd[1] = d[1] + k * ((v[1] - vp[1]) / dt - a[1] - d[1]);
        nd[2] = d[2] + k * ((v[2] - vp[2]) / dt - a[2] - d[2]);
        PyObject *nl = smith_list(nd, 3);
        if (!nl)
            goto done;
        r = attr_set(lat, ad_str[LT_D_W], nl);
        Py_DECREF(nl);
        if (r < 0)
            goto done;
        d[0] = nd[0], d[1] = nd[1], d[2] = nd[2];
    }
    PyObject *vl = smith_list(v, 3);
    if (!vl)
        goto done;
    r = attr_set(lat, ad_str[LT_V_PREV], vl);
    Py_DECREF(vl);
    if (r < 0 || attr_set(lat, ad_str[LT_T_PREV], t_o) < 0)
        goto done;
    double ax = a[0] + d[0], ay = a[1] + d[1], az = a[2] + d[2];
    double nv[3] = {v[0] + ax * L, v[1] + ay * L, v[2] + az * L};
    PyObject *nvl = smith_list(nv, 3);
    if (!nvl)
        goto done;
    r = attr_set(est, ad_str[LT_V], nvl);
    Py_DECREF(nvl);
    if (r < 0)
        goto done;
    memcpy(mb.buf, nv, sizeof nv);
    if (ad_count(lat, LT_LEADS) < 0)
        goto done;
    res = Py_NewRef(Py_None);
done:
#undef LT_CHECK
    if (have_mb)
        PyBuffer_Release(&mb);
    Py_XDECREF(data);
    Py_XDECREF(vw_o);
    Py_XDECREF(vp_o);
    Py_XDECREF(d_o);
    Py_DECREF(t_o);
    return res;
}
#undef AD_TRY
