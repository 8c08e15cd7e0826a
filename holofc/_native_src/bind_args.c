/* holofc/_native_src/bind_args.c: argument and result conversion: tuples, float64 buffers, held buffers
 * (mirrors no Python module: the binding layer's helpers; included by module.c, one translation unit). */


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
