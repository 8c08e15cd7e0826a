"""Zenoh queryables param/* and cmd/* (docs/zenoh_api.md): JSON in, decision, JSON out.

Queries reach handle_query() on the loop, between ticks (LoopInbox). A payload that
does not parse, is not an object, or has unknown or missing fields is refused with
"ok": false and a reason, changes nothing and is counted (rejected). Decisions are
the host's (the FlightCore's): services only parse, check shapes and format replies, so
they are tested with a fake host. param/save hands the file to the host, whose shell
writes it on a worker thread (fsync may block for tens of ms) and replies from there.
param/set in flight: the host checks the set's closed-loop margins on a CheckWorker
(holofc.control.stability, 1.5-3 ms, ~54 ms seen under load: not in a tick) and replies
when it has decided (host.set_params calls done(ok, reason) then).
"""

from __future__ import annotations

import concurrent.futures
import json
import math
import sys
from collections.abc import Callable
from typing import Any, Protocol

from holofc.daemon.params_tx import param_rows, param_value
from holofc.params import ParamError, Params

__all__ = ["RequestError", "parse_object", "Services", "Host", "CheckWorker", "COMMANDS",
           "PARAM_OPS"]

COMMANDS = ("arm", "disarm", "kill", "fly", "land", "status")
PARAM_OPS = ("list", "get", "set", "save")

#: the largest trajectory file cmd/fly takes (holofc.control.trajfile.MAX_BYTES; the
#: daemon's [mission] max_trajectory_bytes may be lower)
TRAJECTORY_MAX_BYTES = 256 * 1024

#: fields of each request: name -> required
_FIELDS: dict[str, dict[str, bool]] = {
    "param/list": {},
    "param/get": {"keys": True},
    "param/set": {"changes": True},
    "param/save": {"path": False},
    "cmd/arm": {}, "cmd/disarm": {}, "cmd/kill": {}, "cmd/land": {}, "cmd/status": {},
    "cmd/fly": {"scenario": False, "duration_s": False, "attitude": False,
                "trajectory": False},
}


class RequestError(ValueError):
    """A malformed request (the message is the reply's reason)."""


def parse_object(payload: bytes | None, fields: dict[str, bool]) -> dict:
    """The request object; RequestError naming the problem."""
    if not payload:
        obj: Any = {}
    else:
        try:
            obj = json.loads(payload.decode("utf-8"))
        except UnicodeDecodeError as exc:
            raise RequestError(f"payload is not UTF-8: {exc}") from None
        except ValueError as exc:
            raise RequestError(f"payload is not JSON: {exc}") from None
    if not isinstance(obj, dict):
        raise RequestError(f"payload must be a JSON object, got {type(obj).__name__}")
    unknown = sorted(set(obj) - set(fields))
    if unknown:
        known = ", ".join(fields) or "none"
        raise RequestError(f"unknown field {unknown[0]!r} (known: {known})")
    missing = [f for f, required in fields.items() if required and f not in obj]
    if missing:
        raise RequestError(f"missing field {missing[0]!r}")
    return obj


#: the interpreter's switch interval while a check runs on the worker: the tick's thread,
#: waking from its timer, waits this long at most for the GIL (CPython's default, 5 ms,
#: made the ticks during a check late by the check's whole 2-5 ms: nothing gained)
CHECK_SWITCH_INTERVAL_S = 0.0002


class CheckWorker:
    """One thread for the checks a request needs that are too slow for a tick (the
    in-flight margin check of a param/set): submit(fn, *args) -> a Future. The thread
    starts at the first submit (a daemon that never sets a parameter in flight has none)
    and ends with the process (or close())."""

    def __init__(self):
        self._ex: concurrent.futures.ThreadPoolExecutor | None = None

    def submit(self, fn: Callable, *args) -> concurrent.futures.Future:
        if self._ex is None:
            self._ex = concurrent.futures.ThreadPoolExecutor(
                1, thread_name_prefix="holofc-check")
        return self._ex.submit(_yielding, fn, args)

    def close(self) -> None:
        if self._ex is not None:
            self._ex.shutdown(wait=True)
            self._ex = None


def _yielding(fn: Callable, args: tuple):
    """fn(*args) with the GIL handed back to the tick's thread within
    CHECK_SWITCH_INTERVAL_S (the previous interval again afterwards)."""
    prev = sys.getswitchinterval()
    sys.setswitchinterval(CHECK_SWITCH_INTERVAL_S)
    try:
        return fn(*args)
    finally:
        sys.setswitchinterval(prev)


class Host(Protocol):
    """What the services need from the daemon."""

    @property
    def params(self) -> Params: ...

    def state_name(self) -> str: ...
    def set_params(self, changes: dict, done: Callable[[bool, str], None]) -> None: ...
    def command(self, name: str, args: dict) -> tuple[bool, str]: ...
    def save_path(self, requested: str | None) -> tuple[str | None, str]: ...
    def save(self, params: Params, path: str) -> None: ...
    def fly_trajectory(self, text: str, finish: Callable[[bool, str, Any], None]) -> None: ...
    def fly_waits(self) -> bool: ...
    def fly_after_ident(self, args: dict, finish: Callable[[bool, str, Any], None]) -> None: ...


class Services:
    def __init__(self, host: Host):
        self.host = host
        self.rejected = 0         # malformed requests (zenoh_rejected in telemetry)
        self.refused = 0          # well-formed, refused by a check (reason in the reply)
        self.handled = 0
        self.last_reason = ""

    # -- entry ---------------------------------------------------------------------------
    def handle(self, path: str, payload: bytes | None,
               reply: Callable[[Any], None]) -> None:
        """path: 'param/set', 'cmd/arm', ...; reply(obj) is called once (maybe later)."""
        self.handled += 1
        fields = _FIELDS.get(path)
        if fields is None:
            self._reject(reply, f"unknown request {path!r} (param/{{{','.join(PARAM_OPS)}}}, "
                         f"cmd/{{{','.join(COMMANDS)}}})", path)
            return
        try:
            obj = parse_object(payload, fields)
        except RequestError as exc:
            self._reject(reply, str(exc), path)
            return
        kind, name = path.split("/", 1)
        if kind == "cmd":
            self._cmd(name, obj, reply)
        else:
            getattr(self, f"_param_{name}")(obj, reply)

    def _reject(self, reply, reason: str, path: str) -> None:
        self.rejected += 1
        self.last_reason = reason
        base = {"ok": False, "reason": reason}
        if path.startswith("cmd/"):
            base["state"] = self.host.state_name()
        elif path == "param/get":
            base["values"] = {}
        elif path == "param/set":
            base["in_force"] = {}
        elif path == "param/save":
            base["path"] = None
        reply(base)

    def _refuse(self, reason: str) -> None:
        self.refused += 1
        self.last_reason = reason

    # -- params ----------------------------------------------------------------------------
    def _param_list(self, obj: dict, reply) -> None:
        reply(param_rows(self.host.params))  # the contract's reply is the list itself

    def _param_get(self, obj: dict, reply) -> None:
        keys = obj["keys"]
        if not isinstance(keys, list) or not all(isinstance(k, str) for k in keys):
            self._reject(reply, "keys: expected a list of strings", "param/get")
            return
        values = {}
        try:
            for k in keys:
                values[k] = param_value(self.host.params, k)
        except ParamError as exc:
            self._refuse(str(exc))
            reply({"ok": False, "values": {}, "reason": str(exc)})
            return
        reply({"ok": True, "values": values, "reason": ""})

    def _param_set(self, obj: dict, reply) -> None:
        changes = obj["changes"]
        if not isinstance(changes, dict) or not changes:
            self._reject(reply, "changes: expected a non-empty object {key: value}", "param/set")
            return

        def done(ok: bool, reason: str) -> None:   # now, or when the host has decided
            if not ok:
                self._refuse(reason)
                reply({"ok": False, "in_force": {}, "reason": reason})
                return
            in_force = {k: param_value(self.host.params, k) for k in changes}
            reply({"ok": True, "in_force": in_force, "reason": ""})

        self.host.set_params(changes, done)

    def _param_save(self, obj: dict, reply) -> None:
        requested = obj.get("path")
        if requested is not None and not isinstance(requested, str):
            self._reject(reply, "path: expected a string", "param/save")
            return
        path, reason = self.host.save_path(requested)
        if path is None:
            self._refuse(reason)
            reply({"ok": False, "path": requested, "reason": reason})
            return
        # the host writes the file off the loop and replies to the request itself
        self.host.save(self.host.params, path)  # immutable: what is in force is saved

    # -- commands --------------------------------------------------------------------------
    def _cmd(self, name: str, obj: dict, reply) -> None:
        if name == "fly":
            why = _check_fly(obj)
            if why:
                self._reject(reply, why, "cmd/fly")
                return
            # parsed, fitted and checked by the host, which replies when it knows; a
            # scenario while the servos are identified: replied when that ends
            def finish(ok: bool, reason: str, feasibility: Any) -> None:
                if not ok:
                    self._refuse(reason)
                rep = {"ok": ok, "state": self.host.state_name(), "reason": reason}
                if feasibility is not None:
                    rep["feasibility"] = feasibility
                reply(rep)

            if "trajectory" in obj:
                self.host.fly_trajectory(obj["trajectory"], finish)
                return
            waits = getattr(self.host, "fly_waits", None)   # (hosts without the servo
            if waits is not None and waits():                 # identification: never)
                self.host.fly_after_ident(obj, finish)
                return
        ok, reason = self.host.command(name, obj)
        if not ok:
            self._refuse(reason)
        reply({"ok": ok, "state": self.host.state_name(), "reason": reason})


def _check_fly(obj: dict) -> str | None:
    if "trajectory" in obj:
        tr = obj["trajectory"]
        if "scenario" in obj or "duration_s" in obj or "attitude" in obj:
            return "trajectory: give a trajectory or a scenario (with duration_s, attitude)"
        if not isinstance(tr, str) or not tr:
            return "trajectory: expected the trajectory file's text (CSV, docs/trajectories.md)"
        if len(tr) > TRAJECTORY_MAX_BYTES:
            return f"trajectory: {len(tr)} characters, more than {TRAJECTORY_MAX_BYTES}"
        return None
    sc = obj.get("scenario")
    if not isinstance(sc, str):
        return "scenario: expected a string (hover, rotate, eight) or a trajectory"
    d = obj.get("duration_s")
    if d is not None and (isinstance(d, bool) or not isinstance(d, int | float)
                          or not math.isfinite(d) or d <= 0):
        return f"duration_s: expected a positive number of seconds, got {d!r}"
    a = obj.get("attitude")
    if a is not None and not isinstance(a, str):
        return "attitude: expected a string such as 'ry:45'"
    return None
