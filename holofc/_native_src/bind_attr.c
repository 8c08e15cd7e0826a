/* holofc/_native_src/bind_attr.c: attribute access of the binding layer
 * (mirrors holofc/slotstate.py; included by module.c, one translation unit). */

/* ---------------------------------------------------------------- attribute access */

/* attr_get / attr_set: PyObject_GetAttr / PyObject_SetAttr, and for an attribute kept in
 * a __slots__ slot (the per-tick classes: holofc.slotstate) the slot itself, read or
 * written at its offset.  The generic path costs ~150-250 instructions per attribute
 * (the type's MRO lookup through its cache, the descriptor call, a float or bool boxed
 * or looked up); the compiled tick reads and writes ~90 of them (tickcount's profile in
 * docs/operations.md).  The slot path is taken only where the generic one would reach
 * the same slot: a type with the generic tp_getattro / tp_setattro whose attribute
 * resolves to a writable object member descriptor (what __slots__ makes).  Each (type,
 * name) is looked up once and then checked by the type's version tag, which CPython
 * changes whenever the type or a base is modified, so a class attribute or property
 * added later is seen.  An unset slot, or anything else: the generic call (and its
 * error). */
#define SLOT_CACHE_N 256 /* direct-mapped; a collision only costs a lookup */
typedef struct {
    PyTypeObject *type;   /* not owned: the version tag identifies it (unique per type) */
    PyObject *name;       /* owned: its address cannot be reused while it is a key */
    unsigned int version; /* the type's tp_version_tag when the entry was made */
    Py_ssize_t offset;    /* the slot's offset, or -1: not a slot (the generic call) */
} SlotEntry;
static SlotEntry slot_cache[SLOT_CACHE_N];

static Py_ssize_t slot_offset(PyObject *o, PyObject *name)
{
    PyTypeObject *t = Py_TYPE(o);
    uintptr_t h = (((uintptr_t)t >> 4) ^ ((uintptr_t)name >> 3)) * (uintptr_t)0x9E3779B1u;
    SlotEntry *e = &slot_cache[(h >> 8) & (SLOT_CACHE_N - 1)];
    if (e->type == t && e->name == name && e->version != 0 && e->version == t->tp_version_tag)
        return e->offset;
    if (t->tp_getattro != PyObject_GenericGetAttr || t->tp_setattro != PyObject_GenericSetAttr)
        return -1;
    PyObject *d = _PyType_Lookup(t, name); /* borrowed; assigns the version tag */
    unsigned int version = t->tp_version_tag;
    if (version == 0 || !PyType_HasFeature(t, Py_TPFLAGS_VALID_VERSION_TAG))
        return -1; /* (no tag: nothing to validate an entry by) */
    Py_ssize_t off = -1;
    if (d && Py_IS_TYPE(d, &PyMemberDescr_Type)) {
        PyMemberDef *m = ((PyMemberDescrObject *)d)->d_member;
        if (m->type == T_OBJECT_EX && !(m->flags & READONLY))
            off = m->offset;
    }
    Py_INCREF(name);
    Py_XSETREF(e->name, name);
    e->type = t;
    e->version = version;
    e->offset = off;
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
