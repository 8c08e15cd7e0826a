/* holofc/_native_src/bind_attr.c: attribute access of the binding layer
 * (mirrors holofc/slotstate.py, whose classes register here; included by module.c). */

/* ---------------------------------------------------------------- attribute access */

/* attr_get / attr_set: PyObject_GetAttr / PyObject_SetAttr, and for an attribute kept in
 * a __slots__ slot of a registered class (the per-tick classes: holofc.slotstate) the
 * slot itself, read or written at its offset.  The generic path costs ~150-250
 * instructions per attribute (the type's MRO lookup through its cache, the descriptor
 * call, a float or bool boxed or looked up); the compiled tick reads and writes ~90 of
 * them (tickcount's profile in docs/operations.md).
 *
 * Public CPython API only.  The rule that makes an offset safe to keep:
 *   - a class is registered (register_slots(cls), which slotstate.SlotMeta does for
 *     every Slotted class when it is created); an unregistered type always takes the
 *     generic call;
 *   - a registered class, or a base of it, is not changed afterwards except through
 *     SlotMeta's __setattr__ / __delattr__ (a test's monkeypatch goes through them),
 *     which call slots_changed(): every cached offset is dropped and looked up again.
 *     (type.__setattr__(cls, ...) called directly would bypass that: don't);
 *   - likewise a record class the compiled code writes into that its caller hands it,
 *     registered by that call when it first sees the type (slot_register_type): the
 *     core's health record (Stack.health: holofc.daemon.supervisor.Health, a
 *     dataclass(slots=True), set on its instance only, never changed as a class).
 * The slot path is taken only where the generic one would reach the same slot: a type
 * with the generic tp_getattro / tp_setattro whose attribute resolves (type lookup, the
 * MRO) to a writable object member descriptor of a base of the type (what __slots__
 * makes).  Each (type, name) is resolved once and cached; an unset slot, or anything
 * else: the generic call (and its error).  The cache's size: a lockstep eight's tick and
 * world make ~240 attr_get / attr_set calls on some 200 (type, name) pairs; with 256
 * direct-mapped entries 33 of them per tick collided (a resolution each, ~0.5k
 * instructions), with 4096 the whole flight had 86 misses, but which pairs collide
 * depends on where the objects are (the tick's count moved by ~1k between builds that
 * did not touch its code); two ways per set keep any two colliding pairs resident. */
#define SLOT_SETS 4096 /* sets of SLOT_WAYS entries; a miss costs a lookup */
#define SLOT_WAYS 2
#define SLOT_CACHE_N (SLOT_SETS * SLOT_WAYS)
typedef struct {
    PyTypeObject *type; /* owned: its address cannot be reused while it is a key */
    PyObject *name;     /* owned, likewise */
    Py_ssize_t offset;  /* the slot's offset, or -1: not a slot (the generic call) */
} SlotEntry;
static SlotEntry slot_cache[SLOT_CACHE_N];
static PyObject *slot_types; /* {type: None}: the registered classes (owned) */

#ifdef Py_T_OBJECT_EX /* 3.12: structmember.h's names moved to descrobject.h */
#define SLOT_T_OBJECT_EX Py_T_OBJECT_EX
#define SLOT_READONLY Py_READONLY
#else
#define SLOT_T_OBJECT_EX T_OBJECT_EX
#define SLOT_READONLY READONLY
#endif

/* The offset of t's slot `name`, or -1 (the generic call); never fails (a lookup error
 * is cleared: the generic call will raise it again). */
static Py_ssize_t slot_resolve(PyTypeObject *t, PyObject *name)
{
    if (t->tp_getattro != PyObject_GenericGetAttr || t->tp_setattro != PyObject_GenericSetAttr)
        return -1;
    int reg = slot_types ? PyDict_Contains(slot_types, (PyObject *)t) : 0;
    if (reg <= 0) {
        if (reg < 0)
            PyErr_Clear();
        return -1;
    }
    /* the class attribute as the instance lookup sees it: a member descriptor found
     * along the MRO comes back as itself (its __get__ with no instance); owned by a base
     * of t, not by the metatype (type's own members, e.g. __base__) */
    PyObject *d = PyObject_GetAttr((PyObject *)t, name);
    if (!d) {
        PyErr_Clear();
        return -1;
    }
    Py_ssize_t off = -1;
    if (Py_IS_TYPE(d, &PyMemberDescr_Type) && PyType_IsSubtype(t, PyDescr_TYPE(d))) {
        PyMemberDef *m = ((PyMemberDescrObject *)d)->d_member;
        if (m->type == SLOT_T_OBJECT_EX && !(m->flags & SLOT_READONLY))
            off = m->offset;
    }
    Py_DECREF(d);
    return off;
}

static void slot_cache_clear(void)
{
    for (int i = 0; i < SLOT_CACHE_N; i++) {
        SlotEntry *e = &slot_cache[i];
        e->offset = -1;
        Py_CLEAR(e->name);
        PyTypeObject *t = e->type;
        e->type = NULL;
        Py_XDECREF(t);
    }
}

static Py_ssize_t slot_offset(PyObject *o, PyObject *name)
{
    PyTypeObject *t = Py_TYPE(o);
    uintptr_t h = (((uintptr_t)t >> 4) ^ ((uintptr_t)name >> 3)) * (uintptr_t)0x9E3779B1u;
    SlotEntry *e = &slot_cache[((h >> 8) & (SLOT_SETS - 1)) * SLOT_WAYS];
    if (e[0].type == t && e[0].name == name)
        return e[0].offset;
    if (e[1].type == t && e[1].name == name)
        return e[1].offset;
    Py_ssize_t off = slot_resolve(t, name);
    /* the newest in way 0, way 0's in way 1, way 1's out */
    PyTypeObject *old_t = e[1].type;
    PyObject *old_n = e[1].name;
    e[1] = e[0];
    Py_INCREF(t);
    Py_INCREF(name);
    e[0].type = t;
    e[0].name = name;
    e[0].offset = off;
    /* released last: a type's dealloc may run code that comes back here */
    Py_XDECREF(old_n);
    Py_XDECREF(old_t);
    return off;
}

/* o.name, a new reference (NULL with an exception set) */
static PyObject *attr_get(PyObject *o, PyObject *name)
{
    Py_ssize_t off = slot_offset(o, name);
    if (off >= 0) {
        PyObject *v = *(PyObject **)((char *)o + off);
        if (v) {
            Py_INCREF(v);
            return v;
        }
    }
    return PyObject_GetAttr(o, name); /* (an unset slot: its AttributeError) */
}

/* o.name = v (v borrowed), 0 or -1 with an exception set */
static int attr_set(PyObject *o, PyObject *name, PyObject *v)
{
    Py_ssize_t off = slot_offset(o, name);
    if (off >= 0 && v) {
        PyObject **slot = (PyObject **)((char *)o + off);
        Py_INCREF(v);
        Py_XSETREF(*slot, v);
        return 0;
    }
    return PyObject_SetAttr(o, name, v);
}

/* o.name = float(d) */
static int attr_set_float(PyObject *o, PyObject *name, double d)
{
    PyObject *v = PyFloat_FromDouble(d);
    if (!v)
        return -1;
    int rc = attr_set(o, name, v);
    Py_DECREF(v);
    return rc;
}

/* strs[k] = the interned names[k], for the k not yet made (0, or -1 with an error) */
static int intern_names(const char *const *names, PyObject **strs, int n)
{
    for (int k = 0; k < n; k++)
        if (!strs[k] && !(strs[k] = PyUnicode_InternFromString(names[k])))
            return -1;
    return 0;
}

/* Register t (a borrowed reference kept: registered types live on); 0 or -1. */
static int slot_register_type(PyTypeObject *t)
{
    if (!slot_types && !(slot_types = PyDict_New()))
        return -1;
    if (PyDict_SetItem(slot_types, (PyObject *)t, Py_None) < 0)
        return -1;
    slot_cache_clear(); /* (an entry made before: -1) */
    return 0;
}

/* register_slots(cls): cls's slots are read at their offsets from now on (the rule
 * above); slots_changed(): a registered class changed, every offset is looked up
 * again; slot_offset_c(o, name): the offset attr_get uses, or -1 (for the tests). */
static PyObject *register_slots(PyObject *mod, PyObject *cls)
{
    if (!PyType_Check(cls)) {
        PyErr_SetString(PyExc_TypeError, "register_slots: need a class");
        return NULL;
    }
    if (slot_register_type((PyTypeObject *)cls) < 0)
        return NULL;
    Py_RETURN_NONE;
}

static PyObject *slots_changed(PyObject *mod, PyObject *unused)
{
    slot_cache_clear();
    Py_RETURN_NONE;
}

static PyObject *slot_offset_c(PyObject *mod, PyObject *const *args, Py_ssize_t nargs)
{
    if (nargs != 2 || !PyUnicode_Check(args[1])) {
        PyErr_SetString(PyExc_TypeError, "slot_offset_c(o, name): name a str");
        return NULL;
    }
    PyObject *name = args[1];
    Py_INCREF(name);
    PyUnicode_InternInPlace(&name); /* as the compiled code's names are */
    Py_ssize_t off = slot_offset(args[0], name);
    Py_DECREF(name);
    return PyLong_FromSsize_t(off);
}
