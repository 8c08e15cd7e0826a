"""The ground station of a lockstep flight: the script that arms, flies and disarms
through the core's requests, and the injected requests (CoreFaults.requests) beside it."""

from __future__ import annotations

import json
from collections import deque

from holofc.core.inout import Request
from holofc.core.pipeline import FlightCore
from holofc.daemon.supervisor import Action, State
from holofc.protocol.messages import UcState


class GroundScript:
    """Arm when ready, fly the scenario, disarm after it: holofc demo's ground steps,
    through the core's requests (JSON payloads, as Zenoh queries carry them)."""

    def __init__(self, scenario: str, duration_s: float | None, attitude: str | None,
                 start_s: float, trajectory: str | None = None):
        self.scenario = scenario
        self.trajectory = trajectory
        self.duration_s = duration_s
        self.attitude = attitude
        self.state = "wait_ready"
        self._t_next_s = start_s
        self._rid = 0
        self._pending: dict[int, str] = {}
        self.replies: list = []
        self.arm_refusals: list[str] = []
        self.t_fly_s: float | None = None
        self.t_end_s: float | None = None
        self.flew = False

    def _req(self, path: str, obj: dict | None = None) -> Request:
        self._rid += 1
        self._pending[self._rid] = path
        return Request(self._rid, path, None if obj is None else json.dumps(obj).encode())

    def on_reply(self, rid: int, obj) -> None:
        path = self._pending.pop(rid, None)
        self.replies.append((path, obj))
        if path == "cmd/arm":
            if obj.get("ok"):
                self.state = "wait_uc_armed"
            else:
                self.arm_refusals.append(obj.get("reason", ""))
                self.state = "wait_ready"
        elif path == "cmd/fly":
            if obj.get("ok"):
                self.state = "flying"
                self.flew = True
            else:
                self.state = "done"
        elif path == "cmd/disarm" and obj.get("ok"):
            self.state = "done"

    def poll(self, t_s: float, core: FlightCore) -> Request | None:
        if t_s < self._t_next_s or self._pending:
            return None
        st = self.state
        sup = core.sup
        h = core.health
        if st == "wait_ready":
            if core.imu.up and core.uc.up and h.mocap_age_s < 0.05 and h.imu_age_s < 0.05:
                self._t_next_s = t_s + 0.5  # a refused arm is tried again 0.5 s later
                return self._req("cmd/arm")
            return None
        if st == "wait_uc_armed":
            if sup.state is not State.ARMED:   # disarmed meanwhile (a fault): try again
                self.state = "wait_ready"
                return None
            si = core.servo_ident
            if si is not None and si.result is None:   # the pre-takeoff identification
                return None
            if core.uc.state == UcState.ARMED:
                args: dict[str, object] = (
                    {"scenario": self.scenario} if self.trajectory is None
                    else {"trajectory": self.trajectory})
                if self.duration_s is not None:
                    args["duration_s"] = self.duration_s
                if self.attitude is not None:
                    args["attitude"] = self.attitude
                self.t_fly_s = t_s
                return self._req("cmd/fly", args)
            return None
        if st == "flying":
            ended = (sup.state in (State.ARMED, State.KILLED, State.DISARMED)
                     or (sup.state is State.FAILSAFE and sup.action is Action.STOP))
            if ended:
                self.t_end_s = t_s
                self.state = "disarm"
                self._t_next_s = t_s + 0.2
            return None
        if st == "disarm":
            if sup.state is State.DISARMED:
                self.state = "done"
                return None
            self._t_next_s = t_s + 0.2
            return self._req("cmd/disarm")
        return None


class GroundRequests:
    """The ground's requests of a lockstep flight: the script's (poll / on_reply) and the
    injected ones (CoreFaults.requests: (t_s, path, payload)), each at its time. The
    injected requests' reply ids start above EXTRA_RID, apart from the script's; their
    replies are kept with the supervisor's state when they came."""

    EXTRA_RID = 1_000_000

    def __init__(self, script, requests: tuple = ()):
        self.script = script
        self._extra = deque(sorted(((int(t * 1e9), path, payload)
                                    for t, path, payload in requests), key=lambda r: r[0]))
        self._rid = self.EXTRA_RID
        self.extra_replies: list = []       # (rid, reply, state name)

    def poll(self, t_tick: int, t_s: float, core, into: list) -> None:
        """The requests due at t_tick into `into` (CoreInput.requests)."""
        req = self.script.poll(t_s, core)
        if req is not None:
            into.append(req)
        ex = self._extra
        while ex and ex[0][0] <= t_tick:
            _, path, payload = ex.popleft()
            self._rid += 1
            into.append(Request(self._rid, path, payload))

    def on_replies(self, replies, state_name: str) -> None:
        for rid, obj in replies:
            if rid > self.EXTRA_RID:
                self.extra_replies.append((rid, obj, state_name))
            else:
                self.script.on_reply(rid, obj)
