"""Pickling for the per-tick classes that keep their attributes in __slots__.

Why slots: on CPython 3.11 an attribute read specialises only while the instance keeps
its values inline. Pickling an instance (the flight log's snapshot of the core at every
log open, i.e. every flight of the daemon) or unpickling one (`holofc replay`, the tick
counter's restored core) materialises its __dict__, and every read after that takes the
slow path: the tick got slower after one pickle.dumps of the core (docs/performance.md).
A slot is read the same way before and after.

The state moves as a plain {name: value} dict, which is also what these classes pickled
as before they had slots, so older snapshots still load.

The compiled code (holofc._native) reads and writes these classes' slots at their
offsets, without the generic attribute lookup; it does so only for the classes
registered with it, which SlotMeta (the metaclass of Slotted) does when each class is
created. The rule that keeps the offsets right: a Slotted class is changed after its
creation only through setattr / delattr on it (SlotMeta's, which tell the compiled code
to look its offsets up again), never through type.__setattr__ directly.
"""

from __future__ import annotations

import functools
from typing import Any

from holofc import native as _native_sel

__all__ = ["CompiledSlotted", "SlotMeta", "Slotted", "get_state", "set_state", "slot_names"]

# the compiled module when it is built and not ruled out (HOLOFC_NATIVE=0), else None
_C = _native_sel.load()


@functools.cache
def slot_names(cls: type) -> tuple[str, ...]:
    """Every slot along cls's MRO (not __dict__ / __weakref__), base classes first."""
    names: list[str] = []
    for c in reversed(cls.__mro__):
        s = c.__dict__.get("__slots__", ())
        for n in (s,) if isinstance(s, str) else s:
            if n not in ("__dict__", "__weakref__") and n not in names:
                names.append(n)
    return tuple(names)


def get_state(obj) -> dict:
    """{name: value} of the slots that are set, and of the instance dict if it has one."""
    state = {}
    cls: type = type(obj)
    for n in slot_names(cls):
        try:
            state[n] = getattr(obj, n)
        except AttributeError:  # a slot never set
            pass
    d = getattr(obj, "__dict__", None)
    if d:
        state.update(d)
    return state


def set_state(obj, state) -> None:
    """The inverse of get_state; also takes object.__getstate__'s (dict, slots) pair."""
    if isinstance(state, tuple):
        d, s = state
        state = {**(d or {}), **(s or {})}
    for k, v in state.items():
        object.__setattr__(obj, k, v)


class SlotMeta(type):
    """Registers each class with the compiled code's slot access (holofc._native's
    register_slots), and tells it when a class attribute is set or deleted (a property
    or a monkeypatch may now answer where a slot did): see the module's docstring."""

    def __init__(cls, name, bases, namespace, **kw):
        super().__init__(name, bases, namespace, **kw)
        if _C is not None:
            _C.register_slots(cls)

    def __setattr__(cls, name, value):
        super().__setattr__(name, value)
        if _C is not None:
            _C.slots_changed()

    def __delattr__(cls, name):
        super().__delattr__(name)
        if _C is not None:
            _C.slots_changed()


class Slotted(metaclass=SlotMeta):
    """Base of a __slots__ class: pickles its state as a dict (get_state / set_state)."""

    __slots__ = ()

    def __getstate__(self) -> dict:
        return get_state(self)

    def __setstate__(self, state) -> None:
        set_state(self, state)


class CompiledSlotted(Slotted):
    """A Slotted class with a compiled twin in ``_c`` (made by its ``_make_native()``, None
    on the Python path): pickled as whether the twin was in use, made again on loading."""

    __slots__ = ()
    _c: Any                     # a slot of the subclass that has the twin

    def _make_native(self) -> object:      # the subclass's
        raise NotImplementedError

    def __getstate__(self) -> dict:
        state = get_state(self)
        state["_c"] = state.get("_c") is not None
        return state

    def __setstate__(self, state) -> None:
        state = dict(state)
        native = state.pop("_c", False)  # absent: a pickle from before the compiled path
        set_state(self, state)
        self._c = self._make_native() if native else None
