/* holofc/_native_src/protocol_mocap.c: the mocap payload's decode
 * (mirrors holofc/protocol/mocap.py; included by module.c, one translation unit). */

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
