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
    if (PyModule_AddIntConstant(m, "has_callgrind", HAVE_CALLGRIND) < 0) {
        Py_DECREF(m);
        return NULL;
    }
    return m;
}
