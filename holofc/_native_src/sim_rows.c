/* holofc/_native_src/sim_rows.c: the simulator's per-tick record rows
 * (mirrors holofc/sim/plant/closed_loop.py; included by module.c, one translation unit). */

/* --------------------------------------------------------------------------- Rows */

/* Rows(block): put(i, *parts) copies the parts (floats, or float64 arrays whose
 * buffers are held from one call to the next) one after another into row i of the
 * 2-d float64 array block: the simulator's per-tick record (closed_loop._Errors), one
 * call where numpy's item assignments cost ~1.5k instructions each. */
#define ROWS_MAXP 16
typedef struct {
    PyObject_HEAD
    PyObject *block;
    Py_buffer bv;
    Py_ssize_t n_rows, width;
    HeldBuf held[ROWS_MAXP];
} RowsObject;

static void Rows_dealloc(RowsObject *self)
{
    held_release_all(self->held, ROWS_MAXP);
    if (self->block) {
        PyBuffer_Release(&self->bv);
        Py_CLEAR(self->block);
    }
    Py_TYPE(self)->tp_free((PyObject *)self);
}

static int Rows_init(RowsObject *self, PyObject *args, PyObject *kw)
{
    PyObject *block;
    if (kw && PyDict_Size(kw)) {
        PyErr_SetString(PyExc_TypeError, "Rows() takes no keyword arguments");
        return -1;
    }
    if (!PyArg_ParseTuple(args, "O", &block))
        return -1;
    if (self->block) {
        PyErr_SetString(PyExc_RuntimeError, "Rows: already initialized");
        return -1;
    }
    Py_buffer v;
    if (PyObject_GetBuffer(block, &v, PyBUF_C_CONTIGUOUS | PyBUF_FORMAT | PyBUF_WRITABLE) < 0)
        return -1;
    if (!is_f64(&v) || v.ndim != 2) {
        PyBuffer_Release(&v);
        PyErr_SetString(PyExc_TypeError, "Rows: need a writable C-contiguous 2-d float64 array");
        return -1;
    }
    self->bv = v;
    self->n_rows = v.shape[0];
    self->width = v.shape[1];
    Py_INCREF(block);
    self->block = block;
    return 0;
}

/* put(i, *parts) */
static PyObject *Rows_put(RowsObject *self, PyObject *const *args, Py_ssize_t nargs)
{
    if (!self->block) {
        PyErr_SetString(PyExc_RuntimeError, "Rows: not initialized");
        return NULL;
    }
    if (nargs < 1 || nargs - 1 > ROWS_MAXP) {
        PyErr_Format(PyExc_TypeError, "put(i, *parts): 1 to %d parts", ROWS_MAXP);
        return NULL;
    }
    Py_ssize_t i = PyLong_AsSsize_t(args[0]);
    if (i == -1 && PyErr_Occurred())
        return NULL;
    if (i < 0 || i >= self->n_rows) {
        PyErr_Format(PyExc_IndexError, "put: row %zd of %zd", i, self->n_rows);
        return NULL;
    }
    /* every part checked before any is written: a refused put leaves the row as it was */
    double num[ROWS_MAXP];
    const double *src[ROWS_MAXP];
    Py_ssize_t len[ROWS_MAXP], k = 0;
    for (Py_ssize_t a = 1; a < nargs; a++) {
        PyObject *o = args[a];
        if (PyFloat_Check(o) || PyLong_Check(o)) {
            num[a - 1] = PyFloat_AsDouble(o);
            if (num[a - 1] == -1.0 && PyErr_Occurred())
                return NULL;
            src[a - 1] = &num[a - 1];
            len[a - 1] = 1;
        } else {
            HeldBuf *h = &self->held[a - 1];
            if (!(src[a - 1] = held_get(h, o, 0, 'r', "part"))) {
                if (!PyErr_Occurred())
                    PyErr_Format(PyExc_TypeError, "put: part %zd is neither a number nor a "
                                 "C-contiguous float64 array", a);
                return NULL;
            }
            len[a - 1] = h->view.len / (Py_ssize_t)sizeof(double);
        }
        k += len[a - 1];
        if (k > self->width)
            goto too_wide;
    }
    double *row = (double *)self->bv.buf + i * self->width;
    for (Py_ssize_t a = 0, at = 0; a < nargs - 1; at += len[a], a++)
        memcpy(row + at, src[a], (size_t)len[a] * sizeof(double));
    Py_RETURN_NONE;
too_wide:
    PyErr_Format(PyExc_ValueError, "put: the parts are wider than the row's %zd values",
                 self->width);
    return NULL;
}

static PyMethodDef Rows_methods[] = {
    {"put", (PyCFunction)(void (*)(void))Rows_put, METH_FASTCALL,
     "put(i, *parts): the parts (numbers, float64 arrays) one after another into row i."},
    {NULL, NULL, 0, NULL},
};

static PyTypeObject RowsType = {
    PyVarObject_HEAD_INIT(NULL, 0).tp_name = "holofc._native.Rows",
    .tp_basicsize = sizeof(RowsObject),
    .tp_flags = Py_TPFLAGS_DEFAULT,
    .tp_doc = "Rows(block): put(i, *parts) into row i of a 2-d float64 array.",
    .tp_new = PyType_GenericNew,
    .tp_init = (initproc)Rows_init,
    .tp_dealloc = (destructor)Rows_dealloc,
    .tp_methods = Rows_methods,
};
