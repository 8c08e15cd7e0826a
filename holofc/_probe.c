/* holofc._probe: count the work of a call, not its wall time (ARCHITECTURE.md, "count
 * work, don't time it"). Two counters, both around one call at a time:
 *
 *   instructions   valgrind's callgrind client requests: collection is toggled on for
 *                  the call only, and a dump after it closes the call's cost (the
 *                  harness, holofc.tickcount, reads each dump's totals and deletes it).
 *                  Outside valgrind the requests are a few no-op instructions.
 *   allocations    a wrapper around CPython's raw, mem and object allocators that
 *                  counts malloc / calloc / realloc calls (gross) while enabled; with
 *                  sys.getallocatedblocks() (net) and gc.callbacks (collections) this
 *                  is what the tick allocates.
 *
 * Built as an optional extension (setup.py) like holofc._native; where valgrind's
 * headers are missing it builds without the client requests (has_callgrind False).
 */
#define PY_SSIZE_T_CLEAN
#include <Python.h>
#include <stddef.h>

#if defined(__has_include)
#if __has_include(<valgrind/callgrind.h>)
#include <valgrind/callgrind.h>
#define HAVE_CALLGRIND 1
#endif
#endif
#ifndef HAVE_CALLGRIND
#define HAVE_CALLGRIND 0
#define RUNNING_ON_VALGRIND 0
#define CALLGRIND_TOGGLE_COLLECT
#define CALLGRIND_DUMP_STATS_AT(s) ((void)(s))
#define CALLGRIND_ZERO_STATS
#define CALLGRIND_START_INSTRUMENTATION
#endif

/* -- instructions ------------------------------------------------------------------ */

static PyObject *counted_call(PyObject *mod, PyObject *const *args, size_t nargsf,
                              PyObject *kwnames)
{
    Py_ssize_t nargs = PyVectorcall_NARGS(nargsf);
    if (nargs < 1) {
        PyErr_SetString(PyExc_TypeError, "counted_call(fn, *args): fn missing");
        return NULL;
    }
    CALLGRIND_TOGGLE_COLLECT;
    PyObject *r = PyObject_Vectorcall(args[0], args + 1, (size_t)(nargs - 1), kwnames);
    CALLGRIND_TOGGLE_COLLECT;
    return r;
}

static PyObject *cg_dump(PyObject *mod, PyObject *arg)
{
    const char *s = PyUnicode_AsUTF8(arg);
    if (s == NULL)
        return NULL;
    CALLGRIND_DUMP_STATS_AT(s);
    Py_RETURN_NONE;
}

static PyObject *cg_zero(PyObject *mod, PyObject *unused)
{
    CALLGRIND_ZERO_STATS;
    Py_RETURN_NONE;
}

static PyObject *cg_start(PyObject *mod, PyObject *unused)
{
    CALLGRIND_START_INSTRUMENTATION;
    Py_RETURN_NONE;
}

static PyObject *cg_toggle(PyObject *mod, PyObject *unused)
{
    CALLGRIND_TOGGLE_COLLECT;
    Py_RETURN_NONE;
}

static PyObject *on_valgrind(PyObject *mod, PyObject *unused)
{
    return PyLong_FromLong((long)RUNNING_ON_VALGRIND);
}

/* -- sections: where one callgrind run's instructions go -------------------------------
 *
 * Callgrind sees C functions, not Python ones. A Section(i, fn) is a callable (and, on
 * a class, a method: it binds like a function) that calls fn through section_i, one of
 * N_SECTIONS distinct C functions: the inclusive cost of section_i in a dump is what
 * the calls of fn cost, callees and all, in whatever thread they ran (holofc.daemoncount
 * wraps the daemon's parts so and reads every part from one run). Each section_i counts
 * its calls in its own slot, which also keeps the compiler from folding the identical
 * bodies into one symbol. Outside valgrind the cost is one extra C call. */

#define N_SECTIONS 24
static unsigned long long section_calls[N_SECTIONS];

typedef PyObject *(*section_fn)(PyObject *, PyObject *const *, size_t, PyObject *);

#define SECTION(i)                                                                      \
    static PyObject *section_##i(PyObject *fn, PyObject *const *args, size_t nargsf,   \
                                 PyObject *kwnames)                                    \
    {                                                                                  \
        section_calls[i]++;                                                            \
        return PyObject_Vectorcall(fn, args, nargsf, kwnames);                          \
    }
SECTION(0) SECTION(1) SECTION(2) SECTION(3) SECTION(4) SECTION(5) SECTION(6) SECTION(7)
SECTION(8) SECTION(9) SECTION(10) SECTION(11) SECTION(12) SECTION(13) SECTION(14)
SECTION(15) SECTION(16) SECTION(17) SECTION(18) SECTION(19) SECTION(20) SECTION(21)
SECTION(22) SECTION(23)
static const section_fn section_fns[N_SECTIONS] = {
    section_0, section_1, section_2, section_3, section_4, section_5, section_6, section_7,
    section_8, section_9, section_10, section_11, section_12, section_13, section_14,
    section_15, section_16, section_17, section_18, section_19, section_20, section_21,
    section_22, section_23};

typedef struct {
    PyObject_HEAD
    PyObject *fn;
    int index;
    vectorcallfunc vectorcall;
} SectionObject;

static PyObject *Section_vectorcall(PyObject *self, PyObject *const *args, size_t nargsf,
                                    PyObject *kwnames)
{
    SectionObject *s = (SectionObject *)self;
    return section_fns[s->index](s->fn, args, nargsf, kwnames);
}

static PyObject *Section_new(PyTypeObject *type, PyObject *args, PyObject *kw)
{
    int index;
    PyObject *fn;
    if (kw != NULL && PyDict_GET_SIZE(kw)) {
        PyErr_SetString(PyExc_TypeError, "Section(index, fn): no keywords");
        return NULL;
    }
    if (!PyArg_ParseTuple(args, "iO:Section", &index, &fn))
        return NULL;
    if (index < 0 || index >= N_SECTIONS) {
        PyErr_Format(PyExc_ValueError, "Section index %d: must be in [0, %d)", index,
                     N_SECTIONS);
        return NULL;
    }
    if (!PyCallable_Check(fn)) {
        PyErr_SetString(PyExc_TypeError, "Section(index, fn): fn must be callable");
        return NULL;
    }
    SectionObject *s = (SectionObject *)type->tp_alloc(type, 0);
    if (s == NULL)
        return NULL;
    Py_INCREF(fn);
    s->fn = fn;
    s->index = index;
    s->vectorcall = Section_vectorcall;
    return (PyObject *)s;
}

static void Section_dealloc(SectionObject *s)
{
    Py_XDECREF(s->fn);
    Py_TYPE(s)->tp_free((PyObject *)s);
}

static PyObject *Section_get(PyObject *self, PyObject *obj, PyObject *type)
{
    if (obj == NULL || obj == Py_None) {
        Py_INCREF(self);
        return self;
    }
    return PyMethod_New(self, obj);
}

static PyObject *Section_getfn(SectionObject *s, void *unused)
{
    Py_INCREF(s->fn);
    return s->fn;
}

static PyObject *Section_getindex(SectionObject *s, void *unused)
{
    return PyLong_FromLong(s->index);
}

static PyGetSetDef Section_getset[] = {
    {"fn", (getter)Section_getfn, NULL, "the wrapped callable", NULL},
    {"index", (getter)Section_getindex, NULL, "i of section_i", NULL},
    {NULL, NULL, NULL, NULL, NULL},
};

static PyTypeObject SectionType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "holofc._probe.Section",
    .tp_basicsize = sizeof(SectionObject),
    .tp_flags = Py_TPFLAGS_DEFAULT | Py_TPFLAGS_HAVE_VECTORCALL | Py_TPFLAGS_METHOD_DESCRIPTOR,
    .tp_doc = "Section(index, fn): fn called through the C function section_<index>.",
    .tp_new = Section_new,
    .tp_dealloc = (destructor)Section_dealloc,
    .tp_call = PyVectorcall_Call,
    .tp_vectorcall_offset = offsetof(SectionObject, vectorcall),
    .tp_descr_get = Section_get,
    .tp_getset = Section_getset,
};

static PyObject *section_counts(PyObject *mod, PyObject *unused)
{
    PyObject *t = PyTuple_New(N_SECTIONS);
    if (t == NULL)
        return NULL;
    for (int i = 0; i < N_SECTIONS; i++) {
        PyObject *v = PyLong_FromUnsignedLongLong(section_calls[i]);
        if (v == NULL) {
            Py_DECREF(t);
            return NULL;
        }
        PyTuple_SET_ITEM(t, i, v);
    }
    return t;
}

/* -- the virtual clock's read (holofc.io.vclock) -------------------------------------
 * Clock(buffer): calling it counts the read in int64 [1] of the buffer and returns
 * int64 [0]: what the driver set. In C so that the count of the daemon that reads it
 * carries ~100 instructions per read, as time.monotonic_ns() would, not a Python call. */

typedef struct {
    PyObject_HEAD
    Py_buffer view;
    vectorcallfunc vectorcall;
} ClockObject;

static PyObject *Clock_vectorcall(PyObject *self, PyObject *const *args, size_t nargsf,
                                  PyObject *kwnames)
{
    ClockObject *c = (ClockObject *)self;
    if (PyVectorcall_NARGS(nargsf) != 0 || kwnames != NULL) {
        PyErr_SetString(PyExc_TypeError, "Clock(): no arguments");
        return NULL;
    }
    volatile long long *v = (volatile long long *)c->view.buf;
    v[1] = v[1] + 1;
    return PyLong_FromLongLong(v[0]);
}

static PyObject *Clock_new(PyTypeObject *type, PyObject *args, PyObject *kw)
{
    PyObject *obj;
    if (!PyArg_ParseTuple(args, "O:Clock", &obj))
        return NULL;
    ClockObject *c = (ClockObject *)type->tp_alloc(type, 0);
    if (c == NULL)
        return NULL;
    if (PyObject_GetBuffer(obj, &c->view, PyBUF_WRITABLE) < 0) {
        Py_TYPE(c)->tp_free((PyObject *)c);
        return NULL;
    }
    if (c->view.len < 16 || ((uintptr_t)c->view.buf % 8) != 0) {
        PyBuffer_Release(&c->view);
        Py_TYPE(c)->tp_free((PyObject *)c);
        PyErr_SetString(PyExc_ValueError, "Clock(buffer): 16 writable, 8-aligned bytes");
        return NULL;
    }
    c->vectorcall = Clock_vectorcall;
    return (PyObject *)c;
}

static void Clock_dealloc(ClockObject *c)
{
    PyBuffer_Release(&c->view);
    Py_TYPE(c)->tp_free((PyObject *)c);
}

static PyTypeObject ClockType = {
    PyVarObject_HEAD_INIT(NULL, 0)
    .tp_name = "holofc._probe.Clock",
    .tp_basicsize = sizeof(ClockObject),
    .tp_flags = Py_TPFLAGS_DEFAULT | Py_TPFLAGS_HAVE_VECTORCALL,
    .tp_doc = "Clock(buffer): a call returns int64 [0] of buffer and adds 1 to int64 [1].",
    .tp_new = Clock_new,
    .tp_dealloc = (destructor)Clock_dealloc,
    .tp_call = PyVectorcall_Call,
    .tp_vectorcall_offset = offsetof(ClockObject, vectorcall),
};

/* -- allocations ------------------------------------------------------------------- */

static PyMemAllocatorEx saved[3];
static const PyMemAllocatorDomain domains[3] = {PYMEM_DOMAIN_RAW, PYMEM_DOMAIN_MEM,
                                                PYMEM_DOMAIN_OBJ};
static int installed = 0;
static int counting = 0;
static unsigned long long n_alloc = 0;

static void *c_malloc(void *ctx, size_t size)
{
    PyMemAllocatorEx *a = (PyMemAllocatorEx *)ctx;
    n_alloc += (unsigned long long)counting;
    return a->malloc(a->ctx, size);
}

static void *c_calloc(void *ctx, size_t nelem, size_t elsize)
{
    PyMemAllocatorEx *a = (PyMemAllocatorEx *)ctx;
    n_alloc += (unsigned long long)counting;
    return a->calloc(a->ctx, nelem, elsize);
}

static void *c_realloc(void *ctx, void *ptr, size_t size)
{
    PyMemAllocatorEx *a = (PyMemAllocatorEx *)ctx;
    n_alloc += (unsigned long long)(counting && ptr == NULL);
    return a->realloc(a->ctx, ptr, size);
}

static void c_free(void *ctx, void *ptr)
{
    PyMemAllocatorEx *a = (PyMemAllocatorEx *)ctx;
    a->free(a->ctx, ptr);
}

static PyObject *alloc_install(PyObject *mod, PyObject *unused)
{
    if (!installed) {
        for (int i = 0; i < 3; i++) {
            PyMem_GetAllocator(domains[i], &saved[i]);
            PyMemAllocatorEx w = {&saved[i], c_malloc, c_calloc, c_realloc, c_free};
            PyMem_SetAllocator(domains[i], &w);
        }
        installed = 1;
    }
    Py_RETURN_NONE;
}

static PyObject *alloc_counting(PyObject *mod, PyObject *arg)
{
    int on = PyObject_IsTrue(arg);
    if (on < 0)
        return NULL;
    if (on && !installed) {
        PyErr_SetString(PyExc_RuntimeError, "alloc_install() first");
        return NULL;
    }
    counting = on;
    Py_RETURN_NONE;
}

static PyObject *alloc_count(PyObject *mod, PyObject *unused)
{
    return PyLong_FromUnsignedLongLong(n_alloc);
}

static PyMethodDef methods[] = {
    {"counted_call", (PyCFunction)(void (*)(void))counted_call,
     METH_FASTCALL | METH_KEYWORDS,
     "counted_call(fn, *args): fn(*args) with callgrind's collection on around it."},
    {"cg_dump", cg_dump, METH_O, "cg_dump(reason): CALLGRIND_DUMP_STATS_AT."},
    {"cg_zero", cg_zero, METH_NOARGS, "CALLGRIND_ZERO_STATS."},
    {"cg_start", cg_start, METH_NOARGS,
     "CALLGRIND_START_INSTRUMENTATION (with --instr-atstart=no: what ran before, the "
     "imports, leaves no cost centres for the dumps to walk)."},
    {"cg_toggle", cg_toggle, METH_NOARGS, "CALLGRIND_TOGGLE_COLLECT."},
    {"on_valgrind", on_valgrind, METH_NOARGS, "RUNNING_ON_VALGRIND (0 outside it)."},
    {"section_counts", section_counts, METH_NOARGS,
     "Calls of each section_i so far (a tuple of N_SECTIONS ints)."},
    {"alloc_install", alloc_install, METH_NOARGS,
     "Wrap the raw, mem and object allocators with the counting ones (once)."},
    {"alloc_counting", alloc_counting, METH_O, "alloc_counting(on): count or not."},
    {"alloc_count", alloc_count, METH_NOARGS, "Allocations counted so far."},
    {NULL, NULL, 0, NULL},
};

static struct PyModuleDef moddef = {PyModuleDef_HEAD_INIT, "holofc._probe",
                                    "Instruction and allocation counts of one call.", -1,
                                    methods};

PyMODINIT_FUNC PyInit__probe(void)
{
    PyObject *m = PyModule_Create(&moddef);
    if (m == NULL)
        return NULL;
    if (PyModule_AddIntConstant(m, "has_callgrind", HAVE_CALLGRIND) < 0
        || PyModule_AddIntConstant(m, "N_SECTIONS", N_SECTIONS) < 0
        || PyType_Ready(&SectionType) < 0 || PyType_Ready(&ClockType) < 0) {
        Py_DECREF(m);
        return NULL;
    }
    Py_INCREF(&SectionType);
    if (PyModule_AddObject(m, "Section", (PyObject *)&SectionType) < 0) {
        Py_DECREF(&SectionType);
        Py_DECREF(m);
        return NULL;
    }
    Py_INCREF(&ClockType);
    if (PyModule_AddObject(m, "Clock", (PyObject *)&ClockType) < 0) {
        Py_DECREF(&ClockType);
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
