/* holofc/_native_src/daemon_links.c: the body rate from two poses
 * (mirrors holofc/daemon/links.py RateFromPose; included by module.c, one translation unit). */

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
