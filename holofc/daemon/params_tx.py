"""Parameter transactions: validate every change of a set together, apply all or none.

plan() builds the complete new Params (each touched section re-validated as a whole:
type, range, relations, and for gains the Hurwitz test of (18) and (20)) without
touching anything in force; prepare() builds every object the controller will swap
in (Gains, NullspaceCost, PidGains, or a whole new FlightStack when disarmed). Only
then does commit() swap references, which cannot fail halfway. The loop calls
commit() between two ticks, so the whole set takes effect at one tick boundary.

save_params(): temporary file in the target directory, fsync, rename, fsync of the
directory: a reader sees the old file or the new one, never a part.
"""

from __future__ import annotations

import dataclasses
import os
import tempfile
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from holofc.control.nullspace import NullspaceCost
from holofc.control.servo import PidGains
from holofc.control.stack import FlightStack
from holofc.params import PARAMS_HEADER, ParamError, Params, describe, params_to_toml

__all__ = ["LIVE_SECTIONS", "LIVE_KEYS", "is_live", "plan", "Prepared", "prepare",
           "param_rows", "param_value", "save_params", "flight_check", "blend_params",
           "GainBlend", "BLEND_S"]

#: sections whose every field may change in flight (docs/zenoh_api.md, "Parameters")
LIVE_SECTIONS = frozenset({"gains", "nullspace"})
#: other fields that may change in flight: the Smith predictor's C(s)
LIVE_KEYS = frozenset({"controller.smith_kp", "controller.smith_ki", "controller.smith_kd",
                       "controller.smith_tf_s"})
_SECTION_NAMES = tuple(f.name for f in dataclasses.fields(Params))


def is_live(key: str) -> bool:
    return key.split(".", 1)[0] in LIVE_SECTIONS or key in LIVE_KEYS


def _split(key: Any, params: Params) -> tuple[str, str]:
    if not isinstance(key, str) or key.count(".") != 1:
        raise ParamError(f"{key!r}: a key is section.name (e.g. gains.K_p1)")
    sec, name = key.split(".")
    if sec not in _SECTION_NAMES:
        raise ParamError(f"{key}: unknown section {sec!r} (known: {', '.join(_SECTION_NAMES)})")
    names = [f.name for f in dataclasses.fields(getattr(params, sec))]
    if name not in names:
        raise ParamError(f"{key}: unknown key (known in {sec}: {', '.join(names)})")
    return sec, name


def param_value(params: Params, key: Any) -> Any:
    """The JSON-ready value of key in params; ParamError if there is no such key."""
    sec, name = _split(key, params)
    v = getattr(getattr(params, sec), name)
    return list(v) if isinstance(v, tuple) else v


def param_rows(params: Params) -> list[dict]:
    """param/list: describe() plus whether each key is live-settable."""
    rows = describe(params)
    for r in rows:
        r["live"] = is_live(r["key"])
    return rows


def plan(params: Params, changes: Mapping, *, live_only: bool) -> tuple[Params, list[str]]:
    """The Params that the changes give, or ParamError with the reason; nothing applied."""
    if not isinstance(changes, Mapping) or not changes:
        raise ParamError("changes: expected a non-empty object {key: value}")
    by_section: dict[str, dict[str, Any]] = {}
    for key, value in changes.items():
        sec, name = _split(key, params)
        if live_only and not is_live(key):
            # (mass, inertia, geometry, rates build the model (24) and the decoupling:
            # ground-only, changed while DISARMED; the reply's wording is the API's)
            raise ParamError(f"{key} is not live-settable; edit the file and restart")
        by_section.setdefault(sec, {})[name] = value
    new_sections = {}
    for sec, ch in by_section.items():
        try:
            new_sections[sec] = getattr(params, sec).replace(**ch)
        except TypeError as exc:  # pragma: no cover - names were checked above
            raise ParamError(f"{sec}: {exc}") from None
    return params.replace(**new_sections), list(changes)


@dataclass
class Prepared:
    """Everything built for one transaction; commit() only assigns."""

    params: Params
    keys: list[str]
    stack: FlightStack | None = None       # disarmed: a whole new stack
    gains: Any = None
    cost: NullspaceCost | None = None
    pid: PidGains | None = None

    def commit(self, stack: FlightStack, install_stack: Callable[[FlightStack], None]) -> None:
        if self.stack is not None:
            install_stack(self.stack)
            return
        if self.gains is not None:
            stack.set_gains(self.gains)
        if self.cost is not None:
            stack.controller.cost = self.cost
        if self.pid is not None and stack.smith is not None:
            stack.smith.set_gains(self.pid)
        stack.params = self.params


def prepare(stack: FlightStack, old: Params, new: Params, keys: list[str], *,
            rebuild: bool) -> Prepared:
    """Build what commit() swaps in; ParamError if any of it cannot be built."""
    p = Prepared(new, keys)
    if rebuild:
        try:
            p.stack = FlightStack(new, new.gains)
        except (ValueError, ArithmeticError) as exc:
            raise ParamError(f"the controller cannot be built with these values: {exc}") from None
        return p
    if new.gains != old.gains:
        p.gains = new.gains
    if new.nullspace != old.nullspace:
        c = stack.controller
        ns = new.nullspace
        assert ns is not None   # Params.__post_init__ fills it from the presets
        try:
            p.cost = NullspaceCost(c.w_min, c.w_rest, ns.k_h2, ns.k_h1_ratio)
        except (ValueError, ArithmeticError) as exc:
            raise ParamError(f"nullspace: {exc}") from None
    oc, nc = old.controller, new.controller
    if (oc.smith_kp, oc.smith_ki, oc.smith_kd, oc.smith_tf_s) != \
            (nc.smith_kp, nc.smith_ki, nc.smith_kd, nc.smith_tf_s):
        p.pid = PidGains(nc.smith_kp, nc.smith_ki, nc.smith_kd, nc.smith_tf_s)
    return p


# -- in flight (issue 21): a gain set is checked for margins, then blended in -----------------
#: keys whose change in flight is checked with holofc.control.stability (the loops)
_LOOP_SECTIONS = frozenset({"gains", "nullspace"})
BLEND_S = 1.0          # accepted gains go from the old to the new set over this long
BLEND_EVERY = 10       # ticks between two blend steps (50 Hz at 500 Hz)


def flight_check(old: Params, new: Params, keys: list[str]) -> str | None:
    """None if a set that passed plan() may take effect in flight, else why not: the
    closed loops it gives (holofc.control.stability: the servo path with the Smith
    predictor, its delay and hold, 500 Hz, the attitude and position loops, the
    null-space step) and those of the blend's midpoint keep the required margins, and
    the attitude loop settles after a 0.8 rad tilt pulse through the servo path's rate
    limits and end stops (stability.tilt_pulse).
    In flight it runs on the services' CheckWorker thread, off the tick (1.5-3 ms on a
    quiet machine, + ~2 ms per new (K_w, C(s)) for the pulse, new set and midpoint;
    holofc.core.requests takes its verdict CHECK_S after the request)."""
    from holofc.control.stability import check_gains

    if not any(k.split(".", 1)[0] in _LOOP_SECTIONS or k in LIVE_KEYS for k in keys):
        return None
    reasons, _, _ = check_gains(new)
    if not reasons:
        mid = blend_params(old, new, 0.5)
        if mid != new:
            reasons = [f"the blend's midpoint: {r}" for r in check_gains(mid)[0]]
    if reasons:
        return ("refused in flight, the closed loop would lose its margins: "
                + "; ".join(reasons))
    return None


def _lerp_gains(a, b, s: float):
    """Gains from a (s = 0) to b (s = 1): K_* per coefficient geometrically (k1 k2 / k3
    then moves geometrically too: every intermediate (18), (20) stays Hurwitz), k_H
    linearly (it may be 0)."""
    ch = {}
    for f in dataclasses.fields(a):
        va, vb = getattr(a, f.name), getattr(b, f.name)
        if va == vb:
            continue
        if isinstance(va, tuple):
            ch[f.name] = tuple(x ** (1.0 - s) * y ** s for x, y in zip(va, vb, strict=True))
        else:
            ch[f.name] = va + (vb - va) * s
    return a.replace(**ch) if ch else a


def blend_params(old: Params, new: Params, s: float) -> Params:
    """The parameters a blend holds at s in [0, 1]: gains and the Smith C(s) between
    old and new, everything else new's."""
    if s >= 1.0:
        return new
    oc, nc = old.controller, new.controller
    ctl = nc.replace(**{k: getattr(oc, k) + (getattr(nc, k) - getattr(oc, k)) * s
                        for k in ("smith_kp", "smith_ki", "smith_kd", "smith_tf_s")})
    return new.replace(gains=_lerp_gains(old.gains, new.gains, s), controller=ctl)


class GainBlend:
    """An accepted set's gains going in over BLEND_S: every BLEND_EVERY ticks the stack
    gets blend_params(old, new, s), s = elapsed / BLEND_S (a step of K_w or of C(s)
    excites the servo path: the blend keeps each step small)."""

    def __init__(self, old: Params, new: Params, t_s: float):
        self.old, self.new, self.t0_s = old, new, t_s
        self.n = 0
        self.done = False

    def step(self, t_s: float, stack: FlightStack) -> None:
        self.n += 1
        if self.n % BLEND_EVERY:
            return
        s = min(1.0, (t_s - self.t0_s) / BLEND_S)
        cur = blend_params(self.old, self.new, s)
        assert cur.gains is not None   # Params.__post_init__ fills it from the presets
        stack.set_gains(cur.gains)
        if stack.smith is not None:
            c = cur.controller
            stack.smith.set_gains(PidGains(c.smith_kp, c.smith_ki, c.smith_kd, c.smith_tf_s))
        self.done = s >= 1.0

    def current(self, t_s: float) -> Params:
        return blend_params(self.old, self.new, min(1.0, (t_s - self.t0_s) / BLEND_S))


def save_params(params: Params, path: str | Path, *, protect: tuple[str, ...] = ()) -> Path:
    """Write params to path atomically (temp file in the same directory, fsync, rename).

    Never over a file holofc did not write as a params file (its first line is not
    PARAMS_HEADER), nor over any path in protect (the daemon's config): ParamError."""
    if any(ord(ch) < 0x20 or ord(ch) == 0x7F for ch in str(path)):
        raise ParamError(f"{str(path)!r}: a path with control characters (NUL, newline, ...)")
    path = Path(path)
    for other in protect:
        if other and other[0] != "<" and Path(other).resolve() == path.resolve():
            raise ParamError(f"{path} is the daemon's configuration, not a params file")
    if path.exists():
        try:
            with path.open("rb") as fh:
                first = fh.readline(200)
        except OSError as exc:
            raise ParamError(f"{path}: cannot read it to check it: {exc.strerror}") from None
        if not first.startswith(PARAMS_HEADER.encode()):
            raise ParamError(f"{path} exists and is not a holofc params file (its first line "
                             f"is not {PARAMS_HEADER!r}): not overwritten")
    directory = path.parent
    text = params_to_toml(params)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=directory)
    try:
        with os.fdopen(fd, "w", encoding="utf-8") as fh:
            fh.write(text)
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o640)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise
    dfd = os.open(directory, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(dfd)  # the rename itself survives a power cut
    finally:
        os.close(dfd)
    return path
