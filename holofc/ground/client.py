"""Query the daemon's param/* and cmd/* queryables (docs/zenoh_api.md) and check the replies.

One GroundClient per process owns one Zenoh session. A query has four outcomes,
which the CLI maps to exit codes:

  the daemon accepted            -> the reply object         (exit 0)
  the daemon refused ("ok": false) -> RefusedError, with its reason (exit 1)
  nobody answered within timeout -> NoReplyError, naming the key   (exit 3)
  the reply does not parse       -> BadReplyError, saying why      (exit 4)

Bad input on our side (a KEY=VALUE that is not one) is a UsageError (exit 2) and never
reaches the wire.
"""

from __future__ import annotations

import json
import math
import re
import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import zenoh

from holofc.io.zenoh_session import keys, local_endpoint, make_config, open_session

__all__ = [
    "EXIT_OK", "EXIT_REFUSED", "EXIT_USAGE", "EXIT_NO_REPLY", "EXIT_BAD_REPLY",
    "GroundError", "UsageError", "RefusedError", "NoReplyError", "BadReplyError",
    "GroundClient", "parse_assignment", "parse_value", "check_param_key", "open_ground_session",
    "DEFAULT_CONNECT", "default_connect", "COMMANDS",
]

EXIT_OK, EXIT_REFUSED, EXIT_USAGE, EXIT_NO_REPLY, EXIT_BAD_REPLY = 0, 1, 2, 3, 4
#: where the tools look for the daemon without --zenoh-connect / --zenoh-config: its
#: private Unix socket in this user's run directory (holofc.io.zenoh_session)
DEFAULT_CONNECT = "unixsock-stream/<run dir>/zenoh.sock"


def default_connect() -> str:
    """The daemon's local socket for this user (the run directory is not created)."""
    return local_endpoint(create=False)
_RETRY_PERIOD_S = 0.05
COMMANDS = ("arm", "disarm", "kill", "land", "status", "fly")
# section.name as holofc params prints them (e.g. gains.K_p1, nullspace.k_h2)
_PARAM_KEY_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)+$")


class GroundError(Exception):
    """A failed ground operation; exit_code is what the CLI returns."""

    exit_code = EXIT_REFUSED


class UsageError(GroundError):
    exit_code = EXIT_USAGE


class RefusedError(GroundError):
    """The daemon answered "ok": false; reply is the whole reply object."""

    exit_code = EXIT_REFUSED

    def __init__(self, message: str, reply: Mapping[str, Any]):
        super().__init__(message)
        self.reply = dict(reply)


class NoReplyError(GroundError):
    exit_code = EXIT_NO_REPLY


class BadReplyError(GroundError):
    exit_code = EXIT_BAD_REPLY


# -- values on the command line -----------------------------------------------------


def _no_constant(name: str):
    raise ValueError(f"{name} is not a finite number")


def parse_value(text: str) -> Any:
    """A VALUE as typed: a JSON literal (2.5, [30,30,30], true, "x"), else a bare string.

    Text that looks like a number or a list but is not valid JSON is refused (a typo in
    [30,30 must not become the string "[30,30"); NaN and Infinity are refused.
    """
    stripped = text.strip()
    if not stripped:
        raise UsageError("empty value (write a number, a list like [1,2,3], true/false or a "
                         "string)")
    try:
        return json.loads(stripped, parse_constant=_no_constant)
    except ValueError as exc:
        detail = str(exc)
    if stripped in ("True", "False"):
        raise UsageError(f"{text!r}: write true/false in lower case (JSON)")
    if stripped[0] in "[{\"-+.0123456789" or stripped.lower() in ("nan", "inf", "infinity",
                                                                    "-inf"):
        raise UsageError(f"{text!r} is not a valid JSON value ({detail})")
    return stripped  # a bare word: a string parameter such as a choice


def check_param_key(key: str) -> str:
    if not _PARAM_KEY_RE.match(key):
        raise UsageError(f"{key!r} is not a parameter key: expected section.name, e.g. "
                         f"gains.K_p1 (see `holofc param list`)")
    return key


def parse_assignment(text: str) -> tuple[str, Any]:
    """KEY=VALUE -> (key, value) with parse_value; UsageError with the reason otherwise."""
    key, sep, value = text.partition("=")
    if not sep:
        raise UsageError(f"{text!r} is not KEY=VALUE (example: gains.K_p1=[30,30,30])")
    return check_param_key(key.strip()), parse_value(value)


def parse_assignments(items: Iterable[str]) -> dict[str, Any]:
    changes: dict[str, Any] = {}
    for item in items:
        key, value = parse_assignment(item)
        if key in changes:
            raise UsageError(f"{key} is given twice in one transaction")
        changes[key] = value
    if not changes:
        raise UsageError("nothing to set: give at least one KEY=VALUE")
    return changes


# -- session ------------------------------------------------------------------------


def open_ground_session(connect: str | list[str] | None = None, config_file: str | None = None,
                        listen: str | list[str] | None = None) -> zenoh.Session:
    """A session that connects to the daemon (default: its local socket, default_connect())
    or follows a file.

    Without a file the session listens nowhere unless listen is given (the demo listens so
    that the emulator can reach it directly: peers do not relay between other peers).
    """
    try:
        if config_file is not None:
            conf = make_config(mode=None, scouting=None, config_file=config_file,
                               connect=connect, listen=listen)
        else:
            conf = make_config(connect=connect or default_connect(), listen=listen or [])
        return open_session(conf)
    except (zenoh.ZError, OSError) as exc:
        where = f"Zenoh config {config_file}" if config_file else f"endpoint {connect}"
        raise UsageError(f"cannot open a Zenoh session ({where}): {exc}") from None


@dataclass
class GroundClient:
    """Queries of one vehicle's daemon over session (which the caller closes)."""

    session: zenoh.Session
    vehicle: str = "holo1"
    endpoint_hint: str = ""

    def __post_init__(self) -> None:
        if not self.endpoint_hint:
            try:
                self.endpoint_hint = default_connect()
            except OSError:
                self.endpoint_hint = DEFAULT_CONNECT
        try:
            self.keys = keys(self.vehicle)
        except ValueError as exc:
            raise UsageError(str(exc)) from None

    # -- raw query ------------------------------------------------------------------

    def query(self, key: str, payload: Any, timeout_s: float) -> Any:
        """Send payload (JSON) to the queryable on key; the first reply, parsed from JSON."""
        data = json.dumps(payload).encode()
        first = None
        t_end = time.monotonic() + timeout_s
        try:
            while True:
                remaining_s = t_end - time.monotonic()
                for reply in self.session.get(key, payload=data, timeout=max(remaining_s, 0.01)):
                    first = reply
                    break
                # No queryable known yet (the session or the daemon has just started): Zenoh
                # ends such a query at once, and nothing was delivered, so asking again is safe.
                if first is not None or t_end - time.monotonic() < _RETRY_PERIOD_S:
                    break
                time.sleep(_RETRY_PERIOD_S)
        except zenoh.ZError as exc:
            raise NoReplyError(f"query on {key} failed: {exc}") from None
        if first is None:
            raise NoReplyError(self._no_reply_message(key, timeout_s))
        if first.ok is None:
            err = first.err
            text = err.payload.to_bytes().decode("utf-8", "replace") if err is not None else ""
            # An error reply is an answer: treat it as a refusal whose reason is its text.
            return {"ok": False, "reason": f"error reply: {text or '(empty)'}"}
        raw = first.ok.payload.to_bytes()
        try:
            return json.loads(raw.decode("utf-8"))
        except (UnicodeDecodeError, ValueError):
            shown = raw[:120].decode("utf-8", "replace")
            raise BadReplyError(f"the reply on {key} is not JSON: {shown!r}") from None

    def _no_reply_message(self, key: str, timeout_s: float) -> str:
        try:
            peers = list(self.session.info.peers_zid())
        except Exception:  # info is only for the message; never hide the real failure
            peers = None
        if peers == []:
            return (f"no daemon answered on {key} within {timeout_s:g} s: no Zenoh peer is "
                    f"connected (is `holofc run` listening on {self.endpoint_hint}?)")
        return (f"no daemon answered on {key} within {timeout_s:g} s (a Zenoh peer is "
                f"connected, but nothing serves this key: wrong --vehicle "
                f"{self.vehicle!r}, or the daemon is busy?)")

    def _object_reply(self, key: str, payload: Any, timeout_s: float,
                      required: tuple[str, ...] = ()) -> dict:
        reply = self.query(key, payload, timeout_s)
        if not isinstance(reply, dict) or not isinstance(reply.get("ok"), bool):
            raise BadReplyError(f"the reply on {key} is not an object with a boolean \"ok\": "
                           f"{json.dumps(reply)[:200]}")
        if not reply["ok"]:
            reason = reply.get("reason") or "(no reason given)"
            raise RefusedError(f"refused: {reason}", reply)
        missing = [f for f in required if f not in reply]
        if missing:
            raise BadReplyError(f"the reply on {key} lacks {', '.join(missing)}: "
                           f"{json.dumps(reply)[:200]}")
        return reply

    # -- parameters -----------------------------------------------------------------

    def param_list(self, timeout_s: float) -> list[dict]:
        key = self.keys.param_key("list")
        reply = self.query(key, {}, timeout_s)
        if isinstance(reply, dict) and reply.get("ok") is False:
            raise RefusedError(f"refused: {reply.get('reason') or '(no reason given)'}", reply)
        if not isinstance(reply, list) or not all(isinstance(r, dict) and "key" in r
                                                  for r in reply):
            raise BadReplyError(f"the reply on {key} is not a list of {{\"key\", \"value\", ...}}: "
                           f"{json.dumps(reply)[:200]}")
        return reply

    def param_get(self, names: list[str], timeout_s: float) -> dict:
        for n in names:
            check_param_key(n)
        reply = self._object_reply(self.keys.param_key("get"), {"keys": list(names)}, timeout_s,
                                   ("values",))
        if not isinstance(reply["values"], dict):
            raise BadReplyError(f"\"values\" in the reply is not an object: {reply['values']!r}")
        return reply

    def param_set(self, changes: Mapping[str, Any], timeout_s: float) -> dict:
        reply = self._object_reply(self.keys.param_key("set"), {"changes": dict(changes)},
                                   timeout_s, ("in_force",))
        if not isinstance(reply["in_force"], dict):
            raise BadReplyError(f"\"in_force\" in the reply is not an object: "
                                f"{reply['in_force']!r}")
        return reply

    def param_save(self, path: str | None, timeout_s: float) -> dict:
        payload = {} if path is None else {"path": path}
        return self._object_reply(self.keys.param_key("save"), payload, timeout_s)

    # -- commands -------------------------------------------------------------------

    def command(self, name: str, payload: Mapping[str, Any] | None, timeout_s: float) -> dict:
        if name not in COMMANDS:
            raise UsageError(f"command {name!r}: one of {', '.join(COMMANDS)}")
        return self._object_reply(self.keys.cmd(name), dict(payload or {}), timeout_s)

    def fly(self, scenario: str, duration_s: float | None, attitude: str | None,
            timeout_s: float) -> dict:
        payload: dict[str, Any] = {"scenario": scenario}
        if duration_s is not None:
            if not (math.isfinite(duration_s) and duration_s > 0):
                raise UsageError(f"duration {duration_s!r} s: must be a positive number")
            payload["duration_s"] = duration_s
        if attitude is not None:
            payload["attitude"] = attitude
        return self.command("fly", payload, timeout_s)

    def fly_trajectory(self, text: str, timeout_s: float) -> dict:
        """cmd/fly {"trajectory": text}: the daemon replies once it has checked the file
        (about 1 s per 50 s of trajectory), with its verdict under "feasibility"."""
        from holofc.daemon.services import TRAJECTORY_MAX_BYTES

        if not isinstance(text, str) or not text:
            raise UsageError("trajectory: expected the file's text")
        if len(text) > TRAJECTORY_MAX_BYTES:
            raise UsageError(f"trajectory: {len(text)} characters, more than the daemon "
                             f"takes ({TRAJECTORY_MAX_BYTES})")
        return self.command("fly", {"trajectory": text}, timeout_s)
