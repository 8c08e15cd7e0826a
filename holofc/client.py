"""holofc.client: fly the holocopter from a Python script (docs/trajectories.md, "Client").

    from holofc.client import Vehicle

    with Vehicle.connect("holo1") as v:            # the daemon over Zenoh
        v.wait_ready()                             # links up, mocap fresh
        v.arm(retry_s=5.0)
        v.wait_armed_idle()                        # the uC board confirms
        reply = v.fly("holofc/data/trajectories/paper_sect2c_eight.csv")
        print(reply["feasibility"]["maxima"])      # what the daemon checked
        v.wait_for_phase("trajectory")             # taken off, on the trajectory
        print(v.telemetry()["e_P_W"])
        summary = v.wait_landed()                  # flown, returned, landed: ARMED
        v.disarm()

A fly takes off to [mission] height_m above where the vehicle stands, moves to the
trajectory's first pose, flies it, returns level to the hover point and lands; land()
cuts it short (return and land), kill() stops the motors. fly() returns once the daemon
has checked the trajectory (tilts, tilt rates, spins, H, the singularity margin of A,
the flight volume: the check of `holofc plan`) and started it, or raises RefusedError
with the daemon's reason (not ARMED, infeasible: where and why). fly_poses() flies a
list of poses (t, x, y, z, roll, pitch, yaw) as a trajectory file.

Vehicle.lockstep(...) is the same API on a virtual clock: the daemon's FlightCore and the
emulated boards in lockstep (holofc.sim.lockstep), deterministic from a seed; virtual
time passes only while the script waits (sleep, wait_*), so a script is a test
(tests/test_client.py flies the example above so).

The low-level query client (GroundClient and its errors) stays importable from
holofc.ground.client, as before; it is re-exported here.
"""

from __future__ import annotations

import json
import threading
import time
from collections.abc import Callable, Iterable, Mapping
from typing import Any

from holofc.ground.client import (
    EXIT_BAD_REPLY,
    EXIT_NO_REPLY,
    EXIT_OK,
    EXIT_REFUSED,
    EXIT_USAGE,
    BadReplyError,
    GroundClient,
    GroundError,
    NoReplyError,
    RefusedError,
    UsageError,
)

__all__ = ["Vehicle", "ZenohLink", "LockstepLink", "poses_to_csv", "GroundClient",
           "GroundError", "RefusedError", "NoReplyError", "BadReplyError", "UsageError",
           "EXIT_OK", "EXIT_REFUSED", "EXIT_USAGE", "EXIT_NO_REPLY", "EXIT_BAD_REPLY"]

_LANDED_STATES = ("ARMED", "DISARMED", "KILLED")


def poses_to_csv(poses: Iterable) -> str:
    """A trajectory file's text from poses: (t, x, y, z, roll, pitch, yaw) tuples or
    mappings with those keys (s, m, rad; R_WB = R_Z(yaw) R_Y(pitch) R_X(roll))."""
    cols = ("t", "x", "y", "z", "roll", "pitch", "yaw")
    lines = [",".join(cols)]
    for i, p in enumerate(poses):
        vals = [p[c] for c in cols] if isinstance(p, Mapping) else list(p)
        if len(vals) != 7:
            raise UsageError(f"pose {i + 1}: expected t, x, y, z, roll, pitch, yaw, got "
                             f"{len(vals)} values")
        try:
            lines.append(",".join(repr(float(v)) for v in vals))
        except (TypeError, ValueError):
            raise UsageError(f"pose {i + 1}: values must be numbers: {vals!r}") from None
    return "\n".join(lines) + "\n"


def _trajectory_text(trajectory) -> str:
    """The file's text from a path, a text, a FileTrajectory or Waypoints."""
    from holofc.control import trajfile

    if isinstance(trajectory, trajfile.FileTrajectory):
        return trajectory.waypoints.text
    if isinstance(trajectory, trajfile.Waypoints):
        return trajectory.text
    if isinstance(trajectory, str) and "\n" in trajectory:
        return trajectory
    try:
        with open(trajectory, encoding="utf-8") as fh:
            return fh.read()
    except (OSError, UnicodeDecodeError, TypeError) as exc:
        raise UsageError(f"trajectory {trajectory!r}: not a file's text and not a readable "
                         f"file: {exc}") from None


# -- links: how requests reach a daemon -------------------------------------------------
class ZenohLink:
    """A running daemon over Zenoh (holofc run; holofc demo)."""

    def __init__(self, vehicle: str = "holo1", connect: str | list[str] | None = None,
                 config_file: str | None = None):
        from holofc.ground.client import open_ground_session

        self.session = open_ground_session(connect=connect, config_file=config_file)
        hint = connect or (config_file and f"the endpoints of {config_file}") or ""
        self.client = GroundClient(self.session, vehicle, hint if isinstance(hint, str) else "")
        self._state: dict | None = None
        self._got = threading.Event()
        self._sub = self.session.declare_subscriber(self.client.keys.telemetry("state"),
                                                    self._on_state)

    def _on_state(self, sample) -> None:
        try:
            obj = json.loads(sample.payload.to_bytes())
        except (ValueError, UnicodeDecodeError):
            return
        if isinstance(obj, dict):
            self._state = obj
            self._got.set()

    def request(self, path: str, obj: dict, timeout_s: float) -> Any:
        kind, name = path.split("/", 1)
        key = self.client.keys.cmd(name) if kind == "cmd" else self.client.keys.param_key(name)
        return self.client.query(key, obj, timeout_s)

    def telemetry(self, timeout_s: float = 2.0) -> dict:
        if not self._got.wait(timeout_s):
            raise NoReplyError(f"no telemetry/state within {timeout_s:g} s")
        assert self._state is not None     # _got is set with it
        return dict(self._state)

    def sleep(self, s: float) -> None:
        time.sleep(s)

    def now(self) -> float:
        return time.monotonic()

    def close(self) -> None:
        try:
            self._sub.undeclare()
        finally:
            self.session.close()


class _Bridge:
    """The lockstep ground script that hands control to the client's thread and back:
    exactly one of the two runs at a time, so a flight is deterministic."""

    def __init__(self):
        self.state = "client"
        self.flew = False
        self.arm_refusals: list[str] = []
        self.t_end_s = None
        self._to_sim = threading.Semaphore(0)
        self._to_client = threading.Semaphore(0)
        self._action: tuple = ()
        self._result: Any = None
        self._rid = 0
        self._waiting = False
        self._reply_ready = False
        self._sleep_until: float | None = None
        self._closed = False
        self.error: BaseException | None = None

    # the client's side ----------------------------------------------------------------
    def call(self, action: tuple) -> Any:
        self._action = action
        self._to_sim.release()
        self._to_client.acquire()
        if self.error is not None:
            raise GroundError(f"the lockstep flight ended: {self.error!r}")
        return self._result

    # the simulation's side (run_lockstep's thread) -------------------------------------
    def _yield(self, result) -> tuple:
        self._result = result
        self._to_client.release()
        self._to_sim.acquire()
        return self._action

    def on_reply(self, rid: int, obj) -> None:
        if self._waiting and rid == self._rid:
            self._waiting = False
            self._reply_ready = True
            self._result = obj
            if isinstance(obj, dict) and obj.get("ok") and self._action[1] == "cmd/fly":
                self.flew = True

    def poll(self, t_s: float, core):
        from holofc.core.inout import Request

        self._t = t_s
        if self._closed or self._waiting:
            return None
        if self._sleep_until is not None:
            if t_s < self._sleep_until:
                return None
            self._sleep_until = None
            act = self._yield(t_s)
        elif self._reply_ready:
            self._reply_ready = False
            act = self._yield(self._result)
        else:   # the first poll: the client starts
            act = self._yield(None)
        while True:
            kind = act[0]
            if kind == "req":
                self._rid += 1
                self._waiting = True
                return Request(self._rid, act[1], json.dumps(act[2]).encode())
            if kind == "sleep":
                self._sleep_until = t_s + act[1]
                return None
            if kind == "tel":
                act = self._yield(core.state_obj())
            elif kind == "now":
                act = self._yield(t_s)
            else:   # close
                self._closed = True
                self.state = "done"
                self.t_end_s = t_s
                return None


class LockstepLink:
    """The daemon's FlightCore and the emulated boards on a virtual clock."""

    def __init__(self, seed: int = 0, params=None, max_s: float = 900.0, **lockstep_kw):
        from holofc.sim.lockstep import LockstepConfig, run_lockstep

        self.bridge = _Bridge()
        self.result = None
        cfg = LockstepConfig(seed=seed, max_s=max_s, **lockstep_kw)

        def run():
            try:
                self.result = run_lockstep(cfg, params, script=self.bridge)
            except BaseException as exc:   # handed to the client's next call
                self.bridge.error = exc
            finally:
                self.bridge.error = self.bridge.error or RuntimeError("virtual time is over")
                self.bridge._to_client.release()

        self._thread = threading.Thread(target=run, name="holofc-lockstep", daemon=True)
        self._thread.start()
        self.bridge._to_client.acquire()   # the first tick's poll hands over
        if self.bridge.error is not None:
            raise GroundError(f"the lockstep flight did not start: {self.bridge.error!r}")

    def request(self, path: str, obj: dict, timeout_s: float) -> Any:
        return self.bridge.call(("req", path, obj))

    def telemetry(self, timeout_s: float = 2.0) -> dict:
        return self.bridge.call(("tel",))

    def sleep(self, s: float) -> None:
        self.bridge.call(("sleep", float(s)))

    def now(self) -> float:
        return self.bridge.call(("now",))

    def close(self) -> None:
        if self._thread.is_alive() and not self.bridge._closed:
            self.bridge._action = ("close",)
            self.bridge._to_sim.release()
        self._thread.join()


# -- the vehicle ------------------------------------------------------------------------
class Vehicle:
    """One vehicle's daemon, over a link (ZenohLink or LockstepLink)."""

    def __init__(self, link, timeout_s: float = 5.0):
        self.link = link
        self.timeout_s = timeout_s

    @classmethod
    def connect(cls, vehicle: str = "holo1", connect: str | list[str] | None = None,
                config_file: str | None = None, timeout_s: float = 5.0) -> Vehicle:
        """The daemon of `vehicle` over Zenoh (default: its local socket)."""
        return cls(ZenohLink(vehicle, connect, config_file), timeout_s)

    @classmethod
    def lockstep(cls, seed: int = 0, params=None, **lockstep_kw) -> Vehicle:
        """FlightCore and emulated boards in lockstep (holofc.sim.lockstep.LockstepConfig
        keywords: faults, realism, log_path, ...)."""
        return cls(LockstepLink(seed, params, **lockstep_kw))

    def __enter__(self) -> Vehicle:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self.link.close()

    # -- requests ---------------------------------------------------------------------
    def _cmd(self, name: str, obj: dict | None = None, timeout_s: float | None = None) -> dict:
        reply = self.link.request(f"cmd/{name}", dict(obj or {}),
                                  self.timeout_s if timeout_s is None else timeout_s)
        if not isinstance(reply, dict) or not isinstance(reply.get("ok"), bool):
            raise BadReplyError(f"cmd/{name}: reply is not an object with \"ok\": {reply!r}")
        if not reply["ok"]:
            raise RefusedError(f"{name} refused: {reply.get('reason') or '(no reason)'}", reply)
        return reply

    def status(self) -> str:
        """The supervisor's state: DISARMED, ARMED, FLYING, FAILSAFE, KILLED."""
        return self._cmd("status")["state"]

    def arm(self, retry_s: float = 0.0) -> dict:
        """Arm; a refusal is tried again every 0.5 s for retry_s (the checks want fresh
        IMU frames and poses, level and at rest: docs/operations.md)."""
        t_end = self.link.now() + retry_s
        while True:
            try:
                return self._cmd("arm")
            except RefusedError:
                if self.link.now() + 0.5 > t_end:
                    raise
                self.sleep(0.5)

    def disarm(self) -> dict:
        return self._cmd("disarm")

    def kill(self) -> dict:
        return self._cmd("kill")

    def land(self) -> dict:
        """Cut the flight short: return to the hover point and land."""
        return self._cmd("land")

    def fly(self, trajectory, timeout_s: float = 60.0) -> dict:
        """Take off, fly a trajectory file (a path, its text, a FileTrajectory), come back
        and land. Returns the daemon's reply once it has checked the file and started
        (its "feasibility" holds the check's maxima and limits); RefusedError otherwise."""
        return self._cmd("fly", {"trajectory": _trajectory_text(trajectory)}, timeout_s)

    def fly_poses(self, poses: Iterable, timeout_s: float = 60.0) -> dict:
        """fly() of poses (t, x, y, z, roll, pitch, yaw): the first at t = 0 and at rest,
        the spline through them as for a file (docs/trajectories.md)."""
        return self.fly(poses_to_csv(poses), timeout_s)

    def fly_scenario(self, scenario: str, duration_s: float | None = None,
                     attitude: str | None = None) -> dict:
        """One of the paper's built-in scenarios (hover, rotate, eight)."""
        obj: dict[str, Any] = {"scenario": scenario}
        if duration_s is not None:
            obj["duration_s"] = duration_s
        if attitude is not None:
            obj["attitude"] = attitude
        return self._cmd("fly", obj)

    def get_params(self, *keys: str) -> dict:
        reply = self.link.request("param/get", {"keys": list(keys)}, self.timeout_s)
        if not reply.get("ok"):
            raise RefusedError(f"param/get refused: {reply.get('reason')}", reply)
        return reply["values"]

    def set_params(self, changes: Mapping[str, Any]) -> dict:
        """One transaction: all changes take effect at one tick, or none (the reason)."""
        reply = self.link.request("param/set", {"changes": dict(changes)}, self.timeout_s)
        if not reply.get("ok"):
            raise RefusedError(f"param/set refused: {reply.get('reason')}", reply)
        return reply["in_force"]

    # -- telemetry and waiting -----------------------------------------------------------
    def telemetry(self) -> dict:
        """The latest telemetry/state (docs/zenoh_api.md): state, phase, p_W, e_P_W, ..."""
        return self.link.telemetry()

    def sleep(self, s: float) -> None:
        self.link.sleep(s)

    def wait_until(self, cond: Callable[[dict], bool], timeout_s: float,
                   every_s: float = 0.1, what: str = "condition") -> dict:
        """Telemetry every every_s until cond(telemetry) holds; the telemetry then."""
        t_end = self.link.now() + timeout_s
        while True:
            tel = self.telemetry()
            if cond(tel):
                return tel
            if self.link.now() >= t_end:
                raise GroundError(f"{what} not reached within {timeout_s:g} s (state "
                                  f"{tel.get('state')}, phase {tel.get('phase')!r})")
            self.sleep(every_s)

    def wait_ready(self, timeout_s: float = 10.0) -> dict:
        """Both links up and a pose from the motion capture (what arming needs)."""
        def ready(t: dict) -> bool:
            links, moc = t.get("links", {}), t.get("mocap", {})
            imu = links.get("imu", {})
            return bool(imu.get("up") and imu.get("ok", 0) > 0 and links.get("uc", {}).get("up")
                        and moc.get("age_ms") is not None and moc["age_ms"] < 50.0)

        return self.wait_until(ready, timeout_s, what="ready")

    def wait_armed_idle(self, timeout_s: float = 5.0) -> dict:
        """ARMED, the uC board's motors armed and the pre-takeoff servo identification
        over (a fly is taken from here)."""
        return self.wait_until(lambda t: t.get("state") == "ARMED"
                               and t.get("links", {}).get("uc", {}).get("state") == "ARMED"
                               and t.get("servo_ident", {}).get("state") != "running",
                               timeout_s,
                               every_s=0.05, what="armed")

    def wait_for_phase(self, phase: str, timeout_s: float = 60.0) -> dict:
        return self.wait_until(lambda t: t.get("phase") == phase, timeout_s,
                               what=f"phase {phase!r}")

    def wait_landed(self, timeout_s: float = 600.0) -> dict:
        """Until the flight has ended (ARMED after landing, or DISARMED / KILLED)."""
        return self.wait_until(lambda t: t.get("state") in _LANDED_STATES, timeout_s,
                               every_s=0.2, what="landed")
