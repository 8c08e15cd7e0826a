"""The flight core's state as data: a declared, versioned encoding that runs no code.

Why not pickle: a flight log carries the core's state (attachment "core_state") so that
`holofc replay` can fly the logged inputs again, and logs travel between labs. Unpickling
a log runs whatever the log names (a crafted log created a file, issue 24). This encoding
is JSON (parsed by the json module, which builds only dicts, lists, strings and numbers)
with typed nodes; the only classes it can make are holofc's own state classes, named by
module and qualified name, and they are made as pickle would make them (cls.__new__ and
the class's own __setstate__ or a plain attribute update): no function from the log is
ever called, no module outside holofc is imported.

Document (UTF-8 JSON object):
  {"format": "holofc-core-state", "version": 1, "sha256": <hex of the body's bytes>,
   "body": <node>}
written as the header line, a newline, then the body's JSON (so the hash covers exactly
the bytes parsed). A node is one of
  null, true, false, an integer, a string          the value itself
  [node, ...]                                       a tuple
  {"f": number | "<16 hex digits>"}                 float (non-finite ones as IEEE bytes,
                                                    big-endian, so NaN payloads survive)
  {"l": [node, ...], "id": n}                       list
  {"d": [[key, value], ...], "id": n}               dict (keys are nodes)
  {"set": [...], "id": n} / {"fset": [...]}         set / frozenset
  {"b": base64} / {"ba": base64, "id": n}           bytes / bytearray
  {"c": [re, im]}                                   complex
  {"nd": [dtype, shape, base64], "ro": bool, "id": n}  numpy array (C order, numeric
                                                    dtypes only, never object)
  {"nd": [...], "ax": [axis, ...], "ro": .., "id": n}  one that is not C-ordered (a
                                                    Fortran-ordered 3x4): its axes from
                                                    the largest stride down, the data in
                                                    that order; restored in that layout
  {"ns": [dtype, base64]}                           numpy scalar
  {"dt": dtype}                                     numpy dtype
  {"e": "module:Qualname", "v": node}               an Enum member of a holofc class
  {"cls": "module:Qualname"}                        a holofc class itself
  {"o": "module:Qualname", "id": n, "s": node}      an instance of a holofc class, its
                                                    state (what __getstate__ gives)
  {"m": [node, name]}                               a bound method of a holofc object (a
                                                    function of its class, by name)
  {"r": n}                                          the node with that id again (shared
                                                    references and cycles keep their shape)
Anything else is refused, with its path in the document, on encoding and decoding.

Why an array keeps its memory order: numpy's results depend on it in the last bit (a
Fortran-ordered 3 x 4 times a vector runs another BLAS kernel than its C-ordered copy;
elementwise results inherit the layout), so a core restored with C-ordered copies of the
rotors' F-ordered geometry (holofc.model.geometry.RotorSet: np.array(...).T) flew the numpy
path's replay apart from the flight from its first tilt command. "ax" is written only for
such arrays: a document without it reads as before.
"""

from __future__ import annotations

import base64
import copyreg
import enum
import functools
import hashlib
import importlib
import inspect
import json
import math
import re
import struct
import sys
import types

import numpy as np

__all__ = ["FORMAT", "VERSION", "MEDIA_TYPE", "StateError", "dumps", "loads"]

FORMAT = "holofc-core-state"
VERSION = 1
MEDIA_TYPE = "application/vnd.holofc.core-state+json;version=1"

_MODULE_RE = re.compile(r"^holofc(\.[A-Za-z_][A-Za-z0-9_]*)*$")
_QUALNAME_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*$")
_DTYPE_KINDS = "biufc"        # bool, int, uint, float, complex: plain bytes, no objects
_MAX_DEPTH = 200              # a core's state is ~12 deep; JSON's own parser stops at ~1000


class StateError(ValueError):
    """The state cannot be encoded, or a document is not a valid core state."""


def _is_holofc_class(cls) -> bool:
    return isinstance(cls, type) and bool(_MODULE_RE.match(getattr(cls, "__module__", "")))


def _name(cls: type) -> str:
    return f"{cls.__module__}:{cls.__qualname__}"


# -- encoding ----------------------------------------------------------------------------
class _Encoder:
    def __init__(self):
        self.ids: dict[int, int] = {}
        self.keep: list = []          # the objects whose id() is memoised stay alive

    def _memo(self, o) -> tuple[int, dict | None]:
        k = id(o)
        n = self.ids.get(k)
        if n is not None:
            return n, {"r": n}
        n = self.ids[k] = len(self.ids)
        self.keep.append(o)
        return n, None

    def enc(self, o, path: str | None, depth: int = 0):
        """The node of o. path: where o is, for the error messages; None on the fast first
        pass (dumps() walks again with paths only to word an error)."""
        t: type = type(o)
        if t is float:
            if o - o == 0.0:             # finite (inf - inf and nan - nan are nan)
                return {"f": o}
            return {"f": struct.pack(">d", o).hex()}
        if o is None or t is int or t is str or t is bool:
            return o
        if depth > _MAX_DEPTH:
            raise StateError(f"{path}: nested deeper than {_MAX_DEPTH}")
        d = depth + 1
        tr = path is not None
        if t is tuple:
            return [self.enc(v, f"{path}[{i}]" if tr else None, d) for i, v in enumerate(o)]
        if t is dict or t is list or t is np.ndarray or t is bytearray or t is set:
            n, ref = self._memo(o)
            if ref is not None:
                return ref
            if t is dict:
                return {"d": [[self.enc(k, f"{path}.key" if tr else None, d),
                               self.enc(v, f"{path}[{k!r}]" if tr else None, d)]
                              for k, v in o.items()], "id": n}
            if t is list:
                return {"l": [self.enc(v, f"{path}[{i}]" if tr else None, d)
                              for i, v in enumerate(o)], "id": n}
            if t is np.ndarray:
                if o.dtype.kind not in _DTYPE_KINDS or o.dtype.fields is not None:
                    raise StateError(f"{path}: array of dtype {o.dtype} (only plain numeric "
                                     "dtypes)")
                ax = _axes(o)
                data = o if ax is None else o.transpose(ax)   # C order of the layout's
                node = {"nd": [o.dtype.str, list(o.shape),
                               base64.b64encode(np.ascontiguousarray(data).tobytes()).decode()],
                        "ro": not o.flags.writeable, "id": n}
                if ax is not None:
                    node["ax"] = ax
                return node
            if t is bytearray:
                return {"ba": base64.b64encode(o).decode(), "id": n}
            return {"set": [self.enc(v, f"{path}{{}}" if tr else None, d) for v in o], "id": n}
        if t is bytes:
            return {"b": base64.b64encode(o).decode()}
        if t is complex:
            return {"c": [self.enc(o.real, path, d), self.enc(o.imag, path, d)]}
        if t is frozenset:
            return {"fset": [self.enc(v, f"{path}{{}}" if tr else None, d) for v in o]}
        name = _holofc_name(t)
        if name is not None and not issubclass(t, enum.Enum):
            if t is not types.MethodType:
                n, ref = self._memo(o)
                if ref is not None:
                    return ref
                rv = o.__reduce_ex__(4)
                # copyreg.__newobj__ (what protocol 2+ reduces to) is not in typeshed's stub
                if (type(rv) is not tuple or len(rv) < 2
                        or rv[0] is not copyreg.__newobj__  # type: ignore[attr-defined]
                        or len(rv[1]) != 1 or rv[1][0] is not t
                        or any(x is not None for x in rv[3:])):
                    raise StateError(f"{path}: {name} reduces to something other than its "
                                     "class and its state")
                state = rv[2] if len(rv) > 2 else None
                return {"o": name, "id": n,
                        "s": self.enc(state, f"{path}.{t.__name__}" if tr else None, d)}
        if isinstance(o, np.generic) and t.__module__ == "numpy":
            if o.dtype.kind not in _DTYPE_KINDS:
                raise StateError(f"{path}: numpy scalar of dtype {o.dtype} (not numeric)")
            return {"ns": [o.dtype.str, base64.b64encode(o.tobytes()).decode()]}
        if t is np.dtype or isinstance(o, np.dtype):
            if o.kind not in _DTYPE_KINDS or o.fields is not None:
                raise StateError(f"{path}: dtype {o} (only plain numeric dtypes)")
            return {"dt": o.str}
        if isinstance(o, enum.Enum):
            if name is None:
                raise StateError(f"{path}: enum {t.__module__}.{t.__qualname__} is not holofc's")
            return {"e": name, "v": self.enc(o.value, path, d)}
        if isinstance(o, type):
            if _holofc_name(o) is None:
                raise StateError(f"{path}: class {o.__module__}.{o.__qualname__} is not holofc's")
            return {"cls": _name(o)}
        # (mypy does not see type[Any], the class of an untyped object, as Hashable)
        if t is types.MethodType and _holofc_name(type(o.__self__)) is not None:  # type: ignore[arg-type]
            # a bound method of a holofc object (the uC link's write -> the core's queue)
            fname = o.__func__.__name__
            if getattr(type(o.__self__), fname, None) is not o.__func__:
                raise StateError(f"{path}: method {fname} is not its class's own")
            return {"m": [self.enc(o.__self__, path, d), fname]}
        raise StateError(f"{path}: a {t.__module__}.{t.__qualname__} is not part of a "
                         "core state this encoding declares")


def _axes(a: np.ndarray) -> list[int] | None:
    """a's axes from the largest stride to the smallest (the order its memory runs in),
    None when that is C order (the node's default)."""
    if a.ndim < 2 or a.flags.c_contiguous:
        return None
    ax = sorted(range(a.ndim), key=lambda i: -abs(a.strides[i]))   # stable on ties
    return None if ax == list(range(a.ndim)) else ax


@functools.lru_cache(maxsize=1024)
def _holofc_name(cls: type) -> str | None:
    """"module:qualname" of a holofc class, None for any other type (cached per type)."""
    return _name(cls) if _is_holofc_class(cls) else None


def dumps(obj) -> bytes:
    """The document of obj (a FlightCore, or any holofc state object)."""
    try:
        tree = _Encoder().enc(obj, None)
    except StateError:
        _Encoder().enc(obj, "$")      # again, to say where (this raises with the path)
        raise
    body = json.dumps(tree, separators=(",", ":"), allow_nan=False,
                      ensure_ascii=True).encode()
    head = json.dumps({"format": FORMAT, "version": VERSION,
                       "sha256": hashlib.sha256(body).hexdigest()},
                      separators=(",", ":")).encode()
    return head + b"\n" + body


# -- decoding ----------------------------------------------------------------------------
#: classes that moved, by their old name: a snapshot written before the move still loads
#: (the flight core left holofc.daemon.core for holofc.core.pipeline in 12-2026; its
#: __setstate__ takes the state as that version kept it)
MOVED = {"holofc.daemon.core:FlightCore": "holofc.core.pipeline:FlightCore"}


def _class(name, path: str) -> type:
    """A holofc class by "module:qualname": only modules of the holofc package are
    imported (holofc's own code), and only a class is returned."""
    if not isinstance(name, str) or name.count(":") != 1:
        raise StateError(f"{path}: class name {name!r} is not module:qualname")
    name = MOVED.get(name, name)
    mod, qual = name.split(":")
    if not _MODULE_RE.match(mod) or not _QUALNAME_RE.match(qual):
        raise StateError(f"{path}: {name!r} does not name a holofc class")
    try:
        m = sys.modules.get(mod) or importlib.import_module(mod)
    except ImportError:
        raise StateError(f"{path}: no module {mod} in this holofc") from None
    cls: object = m
    for part in qual.split("."):
        cls = getattr(cls, part, None)
    if not isinstance(cls, type) or cls.__module__ != mod:
        raise StateError(f"{path}: {name} is not a class of this holofc")
    return cls


def _b64(s, path: str) -> bytes:
    if not isinstance(s, str):
        raise StateError(f"{path}: base64 data is not a string")
    try:
        return base64.b64decode(s, validate=True)
    except ValueError:
        raise StateError(f"{path}: bad base64 data") from None


def _dtype(s, path: str) -> np.dtype:
    if not isinstance(s, str) or not re.fullmatch(r"[<>|=][biufc][0-9]{1,2}", s):
        raise StateError(f"{path}: dtype {s!r} is not a plain numeric dtype")
    return np.dtype(s)


class _Decoder:
    def __init__(self):
        self.memo: dict[int, object] = {}

    def _reg(self, node: dict, obj, path: str):
        n = node.get("id")
        if type(n) is not int or n in self.memo:
            raise StateError(f"{path}: missing or repeated id {n!r}")
        self.memo[n] = obj
        return obj

    def dec(self, x, path: str, depth: int = 0):
        if depth > _MAX_DEPTH:
            raise StateError(f"{path}: nested deeper than {_MAX_DEPTH}")
        d = depth + 1
        if x is None or type(x) in (bool, int, str):
            return x
        if type(x) is list:
            return tuple(self.dec(v, f"{path}[{i}]", d) for i, v in enumerate(x))
        if type(x) is not dict:
            raise StateError(f"{path}: a {type(x).__name__} is not a node")
        keys = set(x) - {"id", "ro", "ax"}
        if (len(keys) != 1 and not (keys == {"e", "v"} or keys == {"o", "s"})) \
                or ("ax" in x and "nd" not in x):
            raise StateError(f"{path}: node with keys {sorted(x)}")
        if "f" in x:
            v = x["f"]
            if type(v) is float:
                return v
            if type(v) is int:
                return float(v)
            if isinstance(v, str) and re.fullmatch(r"[0-9a-f]{16}", v):
                return struct.unpack(">d", bytes.fromhex(v))[0]
            raise StateError(f"{path}: bad float {v!r}")
        if "r" in x:
            try:
                return self.memo[x["r"]]
            except (KeyError, TypeError):
                raise StateError(f"{path}: reference to no earlier node ({x['r']!r})") from None
        if "l" in x:
            out = self._reg(x, [], path)
            items = self._seq(x["l"], path)
            out.extend(self.dec(v, f"{path}[{i}]", d) for i, v in enumerate(items))
            return out
        if "d" in x:
            out = self._reg(x, {}, path)
            for kv in self._seq(x["d"], path):
                if type(kv) is not list or len(kv) != 2:
                    raise StateError(f"{path}: dict item is not [key, value]")
                k = self.dec(kv[0], f"{path}.key", d)
                try:
                    out[k] = self.dec(kv[1], f"{path}[{k!r}]", d)
                except TypeError:
                    raise StateError(f"{path}: unhashable dict key") from None
            return out
        if "set" in x or "fset" in x:
            members = self._seq(x.get("set", x.get("fset")), path)
            items = [self.dec(v, f"{path}{{}}", d) for v in members]
            try:
                return self._reg(x, set(items), path) if "set" in x else frozenset(items)
            except TypeError:
                raise StateError(f"{path}: unhashable set item") from None
        if "b" in x:
            return _b64(x["b"], path)
        if "ba" in x:
            return self._reg(x, bytearray(_b64(x["ba"], path)), path)
        if "c" in x:
            re_im = self._seq(x["c"], path)
            if len(re_im) != 2:
                raise StateError(f"{path}: complex is not [re, im]")
            a, b = (self.dec(v, path, d) for v in re_im)
            if type(a) is not float or type(b) is not float:
                raise StateError(f"{path}: complex parts are not floats")
            return complex(a, b)
        if "nd" in x:
            spec = self._seq(x["nd"], path)
            if len(spec) != 3:
                raise StateError(f"{path}: array is not [dtype, shape, data]")
            dt = _dtype(spec[0], path)
            shape = spec[1]
            if (type(shape) is not list or len(shape) > 32
                    or any(type(s) is not int or s < 0 for s in shape)):
                raise StateError(f"{path}: bad array shape {shape!r}")
            raw = _b64(spec[2], path)
            if len(raw) != dt.itemsize * math.prod(shape):
                raise StateError(f"{path}: array data of {len(raw)} bytes for shape {shape} "
                                 f"of {dt}")
            ax = x.get("ax")
            if ax is None:
                arr = np.frombuffer(bytearray(raw), dtype=dt).reshape(shape)
            else:                   # the data in ax's order: the flight's layout again
                if type(ax) is not list or any(type(i) is not int for i in ax) \
                        or sorted(ax) != list(range(len(shape))):
                    raise StateError(f"{path}: array axes {ax!r} are not a permutation of "
                                     f"{len(shape)} axes")
                arr = np.frombuffer(bytearray(raw), dtype=dt).reshape(
                    [shape[i] for i in ax]).transpose(np.argsort(ax))
            if x.get("ro") is True:
                arr.flags.writeable = False
            return self._reg(x, arr, path)
        if "ns" in x:
            spec = self._seq(x["ns"], path)
            if len(spec) != 2:
                raise StateError(f"{path}: numpy scalar is not [dtype, data]")
            dt = _dtype(spec[0], path)
            raw = _b64(spec[1], path)
            if len(raw) != dt.itemsize:
                raise StateError(f"{path}: numpy scalar of {len(raw)} bytes for {dt}")
            return np.frombuffer(raw, dtype=dt)[0]
        if "dt" in x:
            return _dtype(x["dt"], path)
        if "e" in x:
            cls = _class(x["e"], path)
            if not issubclass(cls, enum.Enum):
                raise StateError(f"{path}: {x['e']} is not an enum")
            try:
                return cls(self.dec(x["v"], path, d))
            except ValueError:
                raise StateError(f"{path}: {x['v']!r} is not a member of {x['e']}") from None
        if "cls" in x:
            return _class(x["cls"], path)
        if "m" in x:
            spec = self._seq(x["m"], path)
            if len(spec) != 2 or type(spec[1]) is not str or not spec[1].isidentifier():
                raise StateError(f"{path}: method is not [object, name]")
            owner = self.dec(spec[0], path, d)
            name = spec[1]
            # only a plain function defined on a holofc class, looked up without running
            # any descriptor but the function's own binding
            fn = inspect.getattr_static(type(owner), name, None)
            if (not _is_holofc_class(type(owner)) or not isinstance(fn, types.FunctionType)
                    or name.startswith("__")):
                raise StateError(f"{path}: {name!r} is not a method of a holofc object")
            return types.MethodType(fn, owner)
        if "o" in x:
            cls = _class(x["o"], path)
            if issubclass(cls, (enum.Enum, BaseException)):
                raise StateError(f"{path}: {x['o']} is not a state class")
            obj = self._reg(x, cls.__new__(cls), path)
            state = self.dec(x["s"], f"{path}.{cls.__name__}", d)
            self._build(obj, state, path)
            return obj
        raise StateError(f"{path}: unknown node {sorted(x)}")

    @staticmethod
    def _seq(v, path: str) -> list:
        if type(v) is not list:
            raise StateError(f"{path}: expected a list, got a {type(v).__name__}")
        return v

    @staticmethod
    def _build(obj, state, path: str) -> None:
        """What pickle's BUILD does: the class's __setstate__, else the instance dict
        and the slots updated (names checked: strings, no dunder names)."""
        if state is None:
            return
        setstate = getattr(type(obj), "__setstate__", None)
        try:
            if setstate is not None:
                obj.__setstate__(state)
                return
            slots = None
            if type(state) is tuple and len(state) == 2:
                state, slots = state
            for part in (state, slots):
                if part is None:
                    continue
                if type(part) is not dict:
                    raise StateError(f"{path}: state of a {type(obj).__name__} is not a dict")
                for k in part:
                    if type(k) is not str or k.startswith("__"):
                        raise StateError(f"{path}: attribute name {k!r}")
            if state:
                obj.__dict__.update(state)
            for k, v in (slots or {}).items():
                object.__setattr__(obj, k, v)
        except StateError:
            raise
        except (AttributeError, TypeError, ValueError, KeyError, IndexError) as exc:
            raise StateError(f"{path}: a {type(obj).__name__} does not take this state: "
                             f"{type(exc).__name__}: {exc}") from None


def loads(data: bytes, expect: type | None = None):
    """The object of a document; StateError when it is not one this holofc reads (another
    format or version, a hash that does not match, a node or class it does not declare)."""
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise StateError("a core state is bytes")
    data = bytes(data)
    head, sep, body = data.partition(b"\n")
    if not sep:
        raise StateError("not a holofc core state (no header line)")
    try:
        h = json.loads(head)
    except (ValueError, RecursionError):
        raise StateError("not a holofc core state (header is not JSON)") from None
    if not isinstance(h, dict) or h.get("format") != FORMAT:
        raise StateError("not a holofc core state (format)")
    if h.get("version") != VERSION:
        raise StateError(f"core state version {h.get('version')!r}; this holofc reads "
                         f"version {VERSION}")
    if h.get("sha256") != hashlib.sha256(body).hexdigest():
        raise StateError("core state damaged: its SHA-256 does not match")
    try:
        tree = json.loads(body)
    except RecursionError:
        raise StateError("core state nested too deep") from None
    except ValueError as exc:
        raise StateError(f"core state body is not JSON: {exc}") from None
    obj = _Decoder().dec(tree, "$")
    if expect is not None and type(obj) is not expect:
        raise StateError(f"not a {expect.__name__} state: a {type(obj).__name__}")
    return obj
