/*
 * The daemon shell's compiled parts (included by _native_src/module.c), each with its Python
 * definition:
 *
 *   stat_add     <- holofc/daemon/telemetry.py  _stat_add_py / _add_to (a Stat's ring
 *                   and 1 us histograms, several figures per call)
 *   state_json   <- holofc/daemon/telemetry.py  state_json_py (telemetry/state as compact
 *                   JSON, floats to 9 significant digits, non-finite as null)
 *
 * Why (holofc.daemoncount at 2c9dfca, per tick of the eight): the timing statistics'
 * Python cost 26k instructions a tick, telemetry/state's json.dumps 574k a publish
 * (57k a tick at 50 Hz), most of it float repr's shortest round-trip digits (dtoa's
 * bignum arithmetic: ~10k a float).
 */

/* -- stat_add -------------------------------------------------------------------------- */

enum { ST_RING_SIZE, ST_RING_I, ST_RING_N, ST_N_BINS, ST_RUN_N, ST_RUN_MAX, ST_FL_N,
       ST_FL_MAX, ST_HEAD };

/* stat_add(buf, v_ns, buf, v_ns, ...): each v_ns >= 0 into its Stat buffer */
static PyObject *stat_add(PyObject *mod, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs % 2) {
        PyErr_SetString(PyExc_TypeError, "stat_add(buf, v_ns, ...): pairs");
        return NULL;
    }
    for (Py_ssize_t a = 0; a < nargs; a += 2) {
        long long v = PyLong_AsLongLong(args[a + 1]);
        if (v == -1 && PyErr_Occurred())
            return NULL;
        if (v < 0)
            continue;
        Py_buffer view;
        if (PyObject_GetBuffer(args[a], &view, PyBUF_WRITABLE) < 0)
            return NULL;
        long long *b = (long long *)view.buf;
        Py_ssize_t n = view.len / 8;
        if (n < ST_HEAD || (uintptr_t)view.buf % 8 ||
            n < ST_HEAD + b[ST_RING_SIZE] + 2 * b[ST_N_BINS] || b[ST_RING_SIZE] < 0 ||
            b[ST_N_BINS] < 1 || b[ST_RING_I] < 0 || b[ST_RING_I] >= (b[ST_RING_SIZE] ? b[ST_RING_SIZE] : 1)) {
            PyBuffer_Release(&view);
            PyErr_SetString(PyExc_ValueError, "stat_add: not a Stat buffer");
            return NULL;
        }
        long long rs = b[ST_RING_SIZE];
        if (rs) {
            long long i = b[ST_RING_I];
            b[ST_HEAD + i] = v;
            b[ST_RING_I] = i + 1 == rs ? 0 : i + 1;
            if (b[ST_RING_N] < rs)
                b[ST_RING_N]++;
        }
        long long nb = b[ST_N_BINS], k = v / 1000;
        if (k >= nb)
            k = nb - 1;
        long long base = ST_HEAD + rs;
        b[base + k]++;
        b[base + nb + k]++;
        b[ST_RUN_N]++;
        b[ST_FL_N]++;
        if (v > b[ST_RUN_MAX])
            b[ST_RUN_MAX] = v;
        if (v > b[ST_FL_MAX])
            b[ST_FL_MAX] = v;
        PyBuffer_Release(&view);
    }
    Py_RETURN_NONE;
}

/* -- state_json ------------------------------------------------------------------------ */

typedef struct {
    char *p;
    Py_ssize_t n, cap;
    PyObject *dflt;
} JBuf;

static int jb_room(JBuf *j, Py_ssize_t k)
{
    void *p = j->p;
    int r = buf_reserve(&p, &j->cap, j->n + k, 4096);   /* (_flightlog.c) */
    j->p = p;
    return r;
}

static int jb_put(JBuf *j, const char *s, Py_ssize_t k)
{
    if (jb_room(j, k) < 0)
        return -1;
    memcpy(j->p + j->n, s, (size_t)k);
    j->n += k;
    return 0;
}

/* a str as json.dumps (ensure_ascii) writes it */
static int jb_str(JBuf *j, PyObject *s)
{
    Py_ssize_t len = PyUnicode_GET_LENGTH(s);
    if (PyUnicode_IS_ASCII(s)) {   /* (the keys, the states' names) nothing to escape: */
        const unsigned char *a = PyUnicode_1BYTE_DATA(s);   /* the bytes as they are */
        Py_ssize_t i = 0;
        while (i < len && a[i] >= ' ' && a[i] <= '~' && a[i] != '\\' && a[i] != '"')
            i++;
        if (i == len) {
            if (jb_room(j, 2 + len) < 0)
                return -1;
            char *o = j->p + j->n;
            *o++ = '"';
            memcpy(o, a, (size_t)len);
            o[len] = '"';
            j->n += 2 + len;
            return 0;
        }
    }
    int kind = PyUnicode_KIND(s);
    const void *data = PyUnicode_DATA(s);
    if (jb_room(j, 2 + 6 * len) < 0)   /* at most \uXXXX per code unit... */
        return -1;
    char *o = j->p + j->n;
    *o++ = '"';
    static const char hex[] = "0123456789abcdef";
    for (Py_ssize_t i = 0; i < len; i++) {
        Py_UCS4 c = PyUnicode_READ(kind, data, i);
        if (c >= ' ' && c <= '~' && c != '\\' && c != '"') {
            *o++ = (char)c;
            continue;
        }
        *o++ = '\\';
        switch (c) {
        case '\\': *o++ = '\\'; continue;
        case '"': *o++ = '"'; continue;
        case '\b': *o++ = 'b'; continue;
        case '\f': *o++ = 'f'; continue;
        case '\n': *o++ = 'n'; continue;
        case '\r': *o++ = 'r'; continue;
        case '\t': *o++ = 't'; continue;
        }
        if (c >= 0x10000) {   /* ...and a surrogate pair (12) for the 2 of a wide one */
            Py_ssize_t at = o - j->p;
            j->n = at;
            if (jb_room(j, 12 + 6 * (len - i)) < 0)
                return -1;
            o = j->p + at;
            Py_UCS4 v = c - 0x10000, hi = 0xd800 | ((v >> 10) & 0x3ff), lo = 0xdc00 | (v & 0x3ff);
            *o++ = 'u';
            *o++ = hex[(hi >> 12) & 15]; *o++ = hex[(hi >> 8) & 15];
            *o++ = hex[(hi >> 4) & 15]; *o++ = hex[hi & 15];
            *o++ = '\\';
            c = lo;
        }
        *o++ = 'u';
        *o++ = hex[(c >> 12) & 15]; *o++ = hex[(c >> 8) & 15];
        *o++ = hex[(c >> 4) & 15]; *o++ = hex[c & 15];
    }
    *o++ = '"';
    j->n = o - j->p;
    return 0;
}

static int jb_value(JBuf *j, PyObject *o, int depth);

/* format(v, ".9g") without dtoa where one rounding decides it: s = |v| 10^(8 - e) is one
 * correctly rounded product or quotient (10^k exact for k <= 22), so within 2^-53
 * relative, i.e. 1.2e-7 absolute below 1e9, of the exact |v| 10^(8 - e); away from a
 * tie (|frac(s) - 1/2| > 1e-6) its nearest integer is the exact value's, the 9 digits
 * that dtoa's correct rounding gives. Else (near a tie, e out of 10^+-22, 0, subnormal
 * or huge) -1: the caller asks dtoa. Why: PyOS_double_to_string(v, 'g', 9) is ~1k
 * instructions a float (dtoa's multiple precision), telemetry/state has ~100 floats
 * at 50 Hz; this is ~100. tests/test_telemetry_schema.py holds it to format() on
 * millions of doubles of every exponent and on ties. */
static const double g9_p10[23] = {1e0, 1e1, 1e2, 1e3, 1e4, 1e5, 1e6, 1e7, 1e8, 1e9, 1e10,
                                  1e11, 1e12, 1e13, 1e14, 1e15, 1e16, 1e17, 1e18, 1e19,
                                  1e20, 1e21, 1e22};

static double g9_scale(double a, int p)
{
    return p >= 0 ? a * g9_p10[p] : a / g9_p10[-p];
}

static int g9_fast(double v, char *out)
{
    double a = fabs(v);
    if (!(a >= 1e-280 && a <= 1e280))
        return -1;
    int e = (int)floor(log10(a));
    int p = 8 - e;
    if (p > 22 || p < -22)
        return -1;
    double s = g9_scale(a, p);
    if (s >= 1e9 || s < 1e8) {   /* log10's floor one off: once more, else dtoa */
        e += s >= 1e9 ? 1 : -1;
        p = 8 - e;
        if (p > 22 || p < -22)
            return -1;
        s = g9_scale(a, p);
        if (s >= 1e9 || s < 1e8)
            return -1;
    }
    double fl = floor(s), fr = s - fl;   /* exact: s < 2^30 */
    if (fabs(fr - 0.5) <= 1e-6)
        return -1;
    long long d = (long long)fl + (fr > 0.5);
    if (d == 1000000000LL) {   /* 999999999.5...: 1.00000000 of the next decade */
        d = 100000000LL;
        e++;
    }
    char dig[9];
    for (int i = 8; i >= 0; i--) {
        dig[i] = (char)('0' + d % 10);
        d /= 10;
    }
    int nd = 9;   /* trailing zeros go ('g' without '#') */
    while (nd > 1 && dig[nd - 1] == '0')
        nd--;
    char *o = out;
    if (v < 0)
        *o++ = '-';
    if (e >= -4 && e < 9) {   /* fixed: P - 1 - e decimals, stripped */
        if (e >= 0) {
            for (int i = 0; i <= e; i++)
                *o++ = dig[i];
            if (nd > e + 1) {
                *o++ = '.';
                for (int i = e + 1; i < nd; i++)
                    *o++ = dig[i];
            }
        } else {
            *o++ = '0';
            *o++ = '.';
            for (int i = 0; i < -e - 1; i++)
                *o++ = '0';
            for (int i = 0; i < nd; i++)
                *o++ = dig[i];
        }
    } else {                  /* d.dddddddde+XX, the exponent at least 2 digits */
        *o++ = dig[0];
        if (nd > 1) {
            *o++ = '.';
            for (int i = 1; i < nd; i++)
                *o++ = dig[i];
        }
        *o++ = 'e';
        *o++ = e < 0 ? '-' : '+';
        int x = e < 0 ? -e : e;
        if (x >= 100)
            *o++ = (char)('0' + x / 100);
        *o++ = (char)('0' + x / 10 % 10);
        *o++ = (char)('0' + x % 10);
    }
    *o = 0;
    return (int)(o - out);
}

/* g9(v) -> str: the fast path alone (None where it gives way to dtoa), for the tests */
static PyObject *g9(PyObject *mod, PyObject *arg)
{
    double v = PyFloat_AsDouble(arg);
    if (v == -1.0 && PyErr_Occurred())
        return NULL;
    char buf[32];
    int k = g9_fast(v, buf);
    if (k < 0)
        Py_RETURN_NONE;
    return PyUnicode_FromStringAndSize(buf, k);
}

static int jb_float(JBuf *j, double v)
{
    if (!isfinite(v))
        return jb_put(j, "null", 4);
    /* format(v, ".9g"), and ".0" where that reads as an int (a float stays a float) */
    char buf[32];
    int k = g9_fast(v, buf);
    if (k >= 0) {
        int r = jb_put(j, buf, k);
        if (r == 0 && !strpbrk(buf, ".en"))
            r = jb_put(j, ".0", 2);
        return r;
    }
    char *s = PyOS_double_to_string(v, 'g', 9, 0, NULL);
    if (!s)
        return -1;
    Py_ssize_t ks = (Py_ssize_t)strlen(s);
    int r = jb_put(j, s, ks);
    if (r == 0 && !strpbrk(s, ".en"))
        r = jb_put(j, ".0", 2);
    PyMem_Free(s);
    return r;
}

static int jb_value(JBuf *j, PyObject *o, int depth)
{
    if (depth > 64) {
        PyErr_SetString(PyExc_ValueError, "state_json: nested too deep");
        return -1;
    }
    if (o == Py_None)
        return jb_put(j, "null", 4);
    if (o == Py_True)
        return jb_put(j, "true", 4);
    if (o == Py_False)
        return jb_put(j, "false", 5);
    if (PyUnicode_Check(o))
        return jb_str(j, o);
    if (PyLong_Check(o)) {   /* int and its subclasses (IntEnum): the number, as json */
        int ovf = 0;
        long long v = PyLong_AsLongLongAndOverflow(o, &ovf);
        if (!ovf && !(v == -1 && PyErr_Occurred())) {   /* int.__repr__'s digits, here */
            char d[24], *e = d + sizeof d, *p = e;
            unsigned long long u = v < 0 ? 0ULL - (unsigned long long)v : (unsigned long long)v;
            do {
                *--p = (char)('0' + u % 10);
                u /= 10;
            } while (u);
            if (v < 0)
                *--p = '-';
            return jb_put(j, p, e - p);
        }
        PyErr_Clear();
        PyObject *s = PyLong_Type.tp_repr(o);
        if (!s)
            return -1;
        Py_ssize_t k;
        const char *c = PyUnicode_AsUTF8AndSize(s, &k);
        int r = c ? jb_put(j, c, k) : -1;
        Py_DECREF(s);
        return r;
    }
    if (PyFloat_Check(o))
        return jb_float(j, PyFloat_AS_DOUBLE(o));
    if (PyList_Check(o) || PyTuple_Check(o)) {
        PyObject *f = PySequence_Fast(o, "");
        if (!f)
            return -1;
        Py_ssize_t n = PySequence_Fast_GET_SIZE(f);
        int r = jb_put(j, "[", 1);
        for (Py_ssize_t i = 0; i < n && r == 0; i++) {
            if (i)
                r = jb_put(j, ",", 1);
            if (r == 0)
                r = jb_value(j, PySequence_Fast_GET_ITEM(f, i), depth + 1);
        }
        Py_DECREF(f);
        return r < 0 ? -1 : jb_put(j, "]", 1);
    }
    if (PyDict_Check(o)) {
        if (jb_put(j, "{", 1) < 0)
            return -1;
        Py_ssize_t pos = 0, i = 0;
        PyObject *k, *v;
        while (PyDict_Next(o, &pos, &k, &v)) {
            if (!PyUnicode_Check(k)) {
                PyErr_Format(PyExc_TypeError, "state_json: a key that is not a str (%s)",
                             Py_TYPE(k)->tp_name);
                return -1;
            }
            if ((i++ && jb_put(j, ",", 1) < 0) || jb_str(j, k) < 0 || jb_put(j, ":", 1) < 0)
                return -1;
            Py_INCREF(v);    /* the default may run Python code */
            int r = jb_value(j, v, depth + 1);
            Py_DECREF(v);
            if (r < 0)
                return -1;
        }
        return jb_put(j, "}", 1);
    }
    if (j->dflt == NULL || j->dflt == Py_None) {
        PyErr_Format(PyExc_TypeError, "state_json: %s is not JSON", Py_TYPE(o)->tp_name);
        return -1;
    }
    PyObject *d = PyObject_CallOneArg(j->dflt, o);
    if (!d)
        return -1;
    int r = jb_value(j, d, depth + 1);
    Py_DECREF(d);
    return r;
}

/* state_json(obj, default=None) -> bytes */
static PyObject *state_json(PyObject *mod, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs < 1 || nargs > 2) {
        PyErr_SetString(PyExc_TypeError, "state_json(obj, default=None)");
        return NULL;
    }
    JBuf j = {NULL, 0, 0, nargs > 1 ? args[1] : NULL};
    PyObject *out = NULL;
    if (jb_value(&j, args[0], 0) == 0)
        out = PyBytes_FromStringAndSize(j.p, j.n);
    PyMem_Free(j.p);
    return out;
}

static PyMethodDef shell_methods[] = {
    {"g9", (PyCFunction)g9, METH_O,
     "g9(v) -> str | None: format(v, '.9g') by state_json's fast path (None: dtoa's)."},
    {"stat_add", (PyCFunction)(void (*)(void))stat_add, METH_FASTCALL,
     "stat_add(buf, v_ns, ...): each v_ns >= 0 into its Stat buffer (telemetry.Stat)."},
    {"state_json", (PyCFunction)(void (*)(void))state_json, METH_FASTCALL,
     "state_json(obj, default=None) -> bytes: compact JSON, floats to 9 significant "
     "digits, non-finite numbers as null (telemetry.state_json_py)."},
    {NULL, NULL, 0, NULL},
};

static int shell_init_module(PyObject *m)
{
    return PyModule_AddFunctions(m, shell_methods);
}
