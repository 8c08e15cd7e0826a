"""`holofc view`: the vehicle live in Foxglove (a Foxglove WebSocket server, foxglove-sdk).

Fed from the daemon's Zenoh telemetry (and the emulator's truth and the mocap poses when
they reach this session); Foxglove connects to ws://HOST:PORT/?token=T through the gate
(holofc.ground.view_gate: the token, the Origin, the operator and viewer roles), and the
layout in deploy/foxglove/holofc.json opens all of it (docs/operations.md, "Live view"):

  /tf                       foxglove.FrameTransforms  world -> <v>/base_link (the
                                                      estimate) -> <v>/prop1..4 (each
                                                      group at its arm, tilted by its
                                                      measured alpha); world ->
                                                      <v>/reference, world -> <v>/truth
                                                      (<v>/: ros2.frame_prefix(vehicle),
                                                      "holo1/": per-vehicle frames)
  /holofc/scene             foxglove.SceneUpdate      the body and arms; each propeller a
                                                      disc coloured by |w| and an arrow
                                                      along its thrust axis, as long as
                                                      its thrust (~ w^2)
  /holofc/pose              foxglove.PoseInFrame      the estimate
  /holofc/reference_pose    foxglove.PoseInFrame      p_d, R_d (while flying)
  /holofc/reference_path    foxglove.PosesInFrame     p_d over the last 60 s (2 Hz)
  /holofc/mocap_pose        foxglove.PoseInFrame      what motion capture sends (20 Hz)
  /holofc/truth_pose        foxglove.PoseInFrame      the emulator's true pose (20 Hz)
  /holofc/telemetry         JSON (its JSON Schema:    telemetry/state as it is: plots of
  holofc.ground.telemetry_schema)                     e_P_W, e_R, alpha, alpha_des, wbar,
                                                      wbar_cmd, H, loop, links, mocap
  /holofc/events            foxglove.Log              events, state changes, parameter
                                                      sets accepted and refused

Parameters: the server's parameters are the daemon's (param/list); Foxglove's Parameters
panel reads the live values, and a set goes to param/set as one transaction, validated
and applied at a tick boundary by the daemon exactly as `holofc param set`. A refusal
comes back as the values still in force, a status message with the daemon's reason
(Foxglove shows it) and an ERROR on /holofc/events.

Bad input loses nothing: telemetry or truth that does not parse, a parameter the daemon
does not have, a value of the wrong kind, are counted (View.counters) and told, never
raised into the server's or Zenoh's threads.
"""

from __future__ import annotations

import collections
import hmac
import json
import math
import secrets
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import foxglove
from foxglove import Capability, Parameter
from foxglove.channels import (
    FrameTransformsChannel,
    LogChannel,
    PoseInFrameChannel,
    PosesInFrameChannel,
    SceneUpdateChannel,
)
from foxglove.messages import (
    ArrowPrimitive,
    Color,
    CubePrimitive,
    CylinderPrimitive,
    FrameTransform,
    FrameTransforms,
    Log,
    LogLevel,
    Pose,
    PoseInFrame,
    PosesInFrame,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    Timestamp,
    Vector3,
)
from foxglove.websocket import ServerListener, StatusLevel

from holofc.ground.client import GroundClient, GroundError
from holofc.ground.telemetry_schema import telemetry_schema
from holofc.ground.view_gate import LOGIN_PARAM, Gate, load_tokens
from holofc.io.zenoh_session import keys
from holofc.protocol import ros2

__all__ = ["View", "ViewConfig", "LAYOUT_PATH", "TOPICS", "LOG_TOPICS", "build_layout"]

LAYOUT_PATH = Path(__file__).resolve().parents[2] / "deploy" / "foxglove" / "holofc.json"
TOPICS = ("/tf", "/holofc/scene", "/holofc/pose", "/holofc/reference_pose",
          "/holofc/reference_path", "/holofc/mocap_pose", "/holofc/truth_pose",
          "/holofc/telemetry", "/holofc/events")
WORLD = "world"             # shared by every vehicle (the mocap's); theirs are prefixed
THRUST_ARROW_M = 0.25       # arrow length at propeller.wbar_max_rad_s
PATH_S, PATH_HZ = 60.0, 10.0
SIDE_HZ = 20.0              # mocap and truth poses (they come at 200 and 50 Hz)


@dataclass
class ViewConfig:
    vehicle: str = "holo1"
    host: str = "127.0.0.1"     # loopback: only this machine (Foxglove desktop, a tunnel)
    port: int = 8765            # 0: any free port (View.port tells which)
    param_timeout_s: float = 2.0
    arm_length_m: float = 0.3
    # |w| drawn red, full thrust arrow: propeller.wbar_max_rad_s (750 rad/s by default;
    # the default vehicle hovers at ~450 rad/s: 0.6, a 0.09 m arrow)
    wbar_max_rad_s: float = 750.0
    name: str = "holofc"
    # the gate (holofc.ground.view_gate): pages allowed to open the view (their Origin),
    # where the role tokens live (None: the run directory, holofc.io.zenoh_session.run_dir)
    origins: tuple[str, ...] = ("https://app.foxglove.dev",)
    token_dir: str | None = None


def _ts(t_ns: int) -> Timestamp:
    return Timestamp(sec=t_ns // 1_000_000_000, nsec=t_ns % 1_000_000_000)


def _q(xyzw) -> Quaternion:
    return Quaternion(x=xyzw[0], y=xyzw[1], z=xyzw[2], w=xyzw[3])


def _v(p) -> Vector3:
    return Vector3(x=p[0], y=p[1], z=p[2])


def _vec(v: Any, n: int) -> list[float] | None:
    if isinstance(v, list) and len(v) == n and all(
            isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)
            for x in v):
        return [float(x) for x in v]
    return None


def _heat(w: float, w_max: float) -> Color:
    """|w| / w_max from grey (stopped) through blue to red."""
    f = max(0.0, min(1.0, abs(w) / w_max))
    if f < 1e-3:
        return Color(r=0.5, g=0.5, b=0.5, a=0.8)
    return Color(r=f, g=0.2 * (1 - f), b=1.0 - f, a=0.85)


class _Listener(ServerListener):
    def __init__(self, view: View):
        self.view = view

    def on_get_parameters(self, client, param_names, request_id=None):
        return self.view.get_parameters(param_names)

    def on_set_parameters(self, client, parameters, request_id=None):
        # the role check (view_gate): only a connection the gate logged in as operator sets
        v = self.view
        if any(p.name == LOGIN_PARAM for p in parameters):
            return v.login(client.id, parameters)
        if client.id not in v.operators:
            return v.refuse_role(parameters)
        return v.set_parameters(parameters)


class View:
    """The Foxglove server and the Zenoh subscriptions that feed it (see module doc).

    session: an open Zenoh session that reaches the daemon (the caller closes it);
    client: the GroundClient for param/* (default: one on the same session)."""

    def __init__(self, session, cfg: ViewConfig | None = None,
                 client: GroundClient | None = None):
        self.cfg = cfg = cfg or ViewConfig()
        self.session = session
        self.keys = keys(cfg.vehicle)
        self.client = client or GroundClient(session, cfg.vehicle)
        self.counters: collections.Counter[str] = collections.Counter()
        self.last_error = ""
        self._lock = threading.Lock()        # the param cache, between the server's threads
        self._rows: dict[str, dict] = {}     # param/list rows by key
        self._path: collections.deque = collections.deque(maxlen=int(PATH_S * PATH_HZ))
        self._next_path_ns = 0
        self._next_path_pub_ns = 0
        self._next_side_ns = {"mocap": 0, "truth": 0}
        self._last_state = None
        # the vehicle's frames, <vehicle>/base_link ... (ros2.frame_prefix): two vehicles'
        # /tf do not collide; the same names as the daemon's ROS 2 /tf and its flight log
        pre = ros2.frame_prefix(cfg.vehicle)
        self._tf = ros2.TFBuilder(cfg.arm_length_m, world=WORLD, prefix=pre)
        self.frames: dict[str, Any] = {"world": WORLD, "body": self._tf.frames[1],
                       "props": self._tf.frames[2:], "reference": pre + "reference",
                       "truth": pre + "truth"}
        self.ctx = foxglove.Context()
        c = self.ctx
        self.ch_tf = FrameTransformsChannel("/tf", context=c)
        self.ch_scene = SceneUpdateChannel("/holofc/scene", context=c)
        self.ch_pose = PoseInFrameChannel("/holofc/pose", context=c)
        self.ch_ref = PoseInFrameChannel("/holofc/reference_pose", context=c)
        self.ch_path = PosesInFrameChannel("/holofc/reference_path", context=c)
        self.ch_mocap = PoseInFrameChannel("/holofc/mocap_pose", context=c)
        self.ch_truth = PoseInFrameChannel("/holofc/truth_pose", context=c)
        # the real schema (holofc.ground.telemetry_schema): Foxglove completes plot paths
        self.ch_tel = foxglove.Channel("/holofc/telemetry", schema=telemetry_schema(),
                                       context=c)
        self.ch_events = LogChannel("/holofc/events", context=c)
        # the role tokens first: no server starts without them (view_gate)
        self.tokens = load_tokens(cfg.token_dir)
        self._login_secret = secrets.token_urlsafe(32)  # the gate's, in memory only
        self.operators: set[int] = set()                 # inner client ids logged in
        # the inner server on an ephemeral loopback port; the gate on the public one
        self.server = foxglove.start_server(
            name=cfg.name, host="127.0.0.1", port=0, context=c,
            capabilities=[Capability.Parameters], server_listener=_Listener(self))
        self._subs = []
        self.gate = None
        try:
            self.gate = Gate(cfg.host, cfg.port, self.server.port, self.tokens, cfg.origins,
                             self._login_secret, self.counters,
                             on_refuse=lambda m: self._log(time.time_ns(), LogLevel.Warning, m))
            from holofc.sim.world.emulate import decode_truth, truth_key

            self._decode_truth = decode_truth
            k = self.keys
            self._subs = [
                session.declare_subscriber(k.telemetry("state"), self._on_state),
                session.declare_subscriber(k.telemetry("event"), self._on_event),
                session.declare_subscriber(k.mocap_pose, self._on_mocap),
                session.declare_subscriber(truth_key(cfg.vehicle), self._on_truth),
            ]
        except Exception:
            self.close()
            raise

    @property
    def port(self) -> int:
        """The public port (the gate's)."""
        if self.gate is None:
            raise RuntimeError("the view is not started")
        return self.gate.port

    @property
    def inner_port(self) -> int:
        return self.server.port

    def url_for(self, role: str = "operator") -> str:
        return f"ws://{self.cfg.host}:{self.port}/?token={self.tokens[role]}"

    @property
    def url(self) -> str:
        """The operator's URL, token included (what Foxglove's Open connection takes)."""
        return self.url_for("operator")

    # -- roles (view_gate) ----------------------------------------------------------------
    def login(self, client_id: int, parameters) -> list[Parameter]:
        for p in parameters:
            if p.name == LOGIN_PARAM:
                try:
                    ok = hmac.compare_digest(str(p.get_value()).encode(),
                                             self._login_secret.encode())
                except Exception:  # noqa: BLE001 - a value the SDK cannot give back
                    ok = False
                if ok:
                    self.operators.add(client_id)
                    self.counters["operator_logins"] += 1
                else:
                    self.counters["bad_logins"] += 1
        return []

    def refuse_role(self, parameters) -> list[Parameter]:
        """A set from a connection that is not an operator's: nothing changes."""
        self.counters["param_refused_role"] += 1
        self._refuse("refused: this connection may not set parameters (viewer role: "
                     "connect with the operator token, holofc view prints its URL)")
        rows = dict(self._rows)
        return self._current([p.name for p in parameters], rows)

    def close(self) -> None:
        if self.gate is not None:
            self.gate.close()
        for s in self._subs:
            try:
                s.undeclare()
            except Exception:  # noqa: BLE001 - the session is closing already
                pass
        self._subs = []
        self.server.stop()

    # -- bad input, counted -------------------------------------------------------------
    def _bad(self, what: str, why: str) -> None:
        self.counters[f"bad_{what}"] += 1
        self.last_error = f"{what}: {why}"

    def _json_sample(self, sample, what: str) -> dict | None:
        try:
            obj = json.loads(sample.payload.to_bytes())
        except (ValueError, UnicodeDecodeError) as exc:
            self._bad(what, f"not JSON ({exc})")
            return None
        if not isinstance(obj, dict):
            self._bad(what, "not a JSON object")
            return None
        return obj

    # -- telemetry -> scene, plots ------------------------------------------------------
    def _on_state(self, sample) -> None:
        obj = self._json_sample(sample, "telemetry")
        if obj is None:
            return
        try:
            self.publish_state(obj, time.time_ns())
        except Exception as exc:  # noqa: BLE001 - never into Zenoh's thread
            self._bad("telemetry", f"{type(exc).__name__}: {exc}")

    def publish_state(self, tel: dict, t_ns: int) -> None:
        """One telemetry/state object to every channel it feeds."""
        self.counters["telemetry"] += 1
        self.ch_tel.log(tel, log_time=t_ns)
        state = tel.get("state")
        if state != self._last_state:
            if self._last_state is not None:
                self._log(t_ns, LogLevel.Info, f"state {self._last_state} -> {state} "
                          f"(phase {tel.get('phase')}, action {tel.get('action')})")
            self._last_state = state
        p, rpy = _vec(tel.get("p_W"), 3), _vec(tel.get("rpy"), 3)
        if p is None or rpy is None:
            self._bad("telemetry", "no finite p_W / rpy")
            return
        alpha = [a if isinstance(a, int | float) and math.isfinite(a) else 0.0
                 for a in (tel.get("alpha") or [0.0] * 4)][:4]
        alpha += [0.0] * (4 - len(alpha))
        wbar = _vec(tel.get("wbar"), 4) or [0.0] * 4
        ts = _ts(t_ns)
        qs = self._tf.quats(rpy, alpha)
        fr = self.frames
        body = fr["body"]
        tfs = [FrameTransform(timestamp=ts, parent_frame_id=WORLD, child_frame_id=body,
                              translation=_v(p), rotation=_q(qs[0]))]
        for i in range(4):
            x, y = self._tf.arm[i]
            tfs.append(FrameTransform(timestamp=ts, parent_frame_id=body,
                                      child_frame_id=fr["props"][i],
                                      translation=Vector3(x=x, y=y, z=0.0),
                                      rotation=_q(qs[1 + i])))
        self.ch_pose.log(PoseInFrame(timestamp=ts, frame_id=WORLD,
                                     pose=Pose(position=_v(p), orientation=_q(qs[0]))),
                         log_time=t_ns)
        pd, rpyd = _vec(tel.get("p_d_W"), 3), _vec(tel.get("rpy_d"), 3)
        if pd is not None:
            qd = ros2.quat_from_rpy(*rpyd) if rpyd is not None else (0.0, 0.0, 0.0, 1.0)
            tfs.append(FrameTransform(timestamp=ts, parent_frame_id=WORLD,
                                      child_frame_id=fr["reference"], translation=_v(pd),
                                      rotation=_q(qd)))
            self.ch_ref.log(PoseInFrame(timestamp=ts, frame_id=WORLD,
                                        pose=Pose(position=_v(pd), orientation=_q(qd))),
                            log_time=t_ns)
            if t_ns >= self._next_path_ns:
                self._next_path_ns = t_ns + int(1e9 / PATH_HZ)
                self._path.append(Pose(position=_v(pd), orientation=_q(qd)))
        if self._path and t_ns >= self._next_path_pub_ns:
            self._next_path_pub_ns = t_ns + 500_000_000
            self.ch_path.log(PosesInFrame(timestamp=ts, frame_id=WORLD,
                                          poses=list(self._path)), log_time=t_ns)
        self.ch_tf.log(FrameTransforms(transforms=tfs), log_time=t_ns)
        self.ch_scene.log(self._scene(ts, wbar), log_time=t_ns)

    def _scene(self, ts: Timestamp, wbar: list[float]) -> SceneUpdate:
        L = self.cfg.arm_length_m
        grey = Color(r=0.25, g=0.25, b=0.28, a=1.0)
        body = SceneEntity(
            timestamp=ts, frame_id=self.frames["body"], id="body", frame_locked=True,
            cubes=[CubePrimitive(pose=Pose(position=Vector3(), orientation=_q((0, 0, 0, 1))),
                                 size=Vector3(x=0.12, y=0.12, z=0.04), color=grey)]
            + [CubePrimitive(pose=Pose(position=Vector3(x=L / 2 * c, y=L / 2 * s, z=0.0),
                                       orientation=_q(ros2.quat_about_z(k * math.pi / 2))),
                             size=Vector3(x=L, y=0.015, z=0.015), color=grey)
               for k, (c, s) in enumerate(((1, 0), (0, 1), (-1, 0), (0, -1)))])
        ents = [body]
        up = _q(ros2.quat_mul(ros2.quat_about_z(0.0), (0.0, -math.sqrt(0.5), 0.0,
                                                        math.sqrt(0.5))))  # +x -> +z
        w_max = self.cfg.wbar_max_rad_s
        for i, w in enumerate(wbar):
            frac = min(1.0, (w / w_max) ** 2)   # thrust ~ w^2 (25)
            col = _heat(w, w_max)
            ents.append(SceneEntity(
                timestamp=ts, frame_id=self.frames["props"][i], id=f"prop{i + 1}",
                frame_locked=True,
                cylinders=[CylinderPrimitive(
                    pose=Pose(position=Vector3(z=0.03), orientation=_q((0, 0, 0, 1))),
                    size=Vector3(x=0.2, y=0.2, z=0.008), bottom_scale=1.0, top_scale=1.0,
                    color=col)],
                cubes=[CubePrimitive(pose=Pose(position=Vector3(), orientation=_q((0, 0, 0,
                                                                                   1))),
                                     size=Vector3(x=0.03, y=0.05, z=0.05), color=grey)],
                arrows=[ArrowPrimitive(
                    pose=Pose(position=Vector3(z=0.04), orientation=up),
                    shaft_length=max(0.01, THRUST_ARROW_M * frac), shaft_diameter=0.01,
                    head_length=0.03, head_diameter=0.025, color=col)]))
        return SceneUpdate(entities=ents)

    def _on_event(self, sample) -> None:
        obj = self._json_sample(sample, "event")
        if obj is None:
            return
        self.counters["events"] += 1
        kind = str(obj.get("kind"))
        level = LogLevel.Warning if kind in ("failsafe", "fault") else (
            LogLevel.Error if kind in ("error", "kill") else LogLevel.Info)
        self._log(time.time_ns(), level, f"{kind}: {obj.get('detail')} [{obj.get('state')}]")

    def _log(self, t_ns: int, level, message: str) -> None:
        self.ch_events.log(Log(timestamp=_ts(t_ns), level=level, message=message,
                               name=f"holofc/{self.cfg.vehicle}"), log_time=t_ns)

    # -- mocap and truth ------------------------------------------------------------------
    def _side_due(self, which: str, t_ns: int) -> bool:
        if t_ns < self._next_side_ns[which]:
            return False
        self._next_side_ns[which] = t_ns + int(1e9 / SIDE_HZ)
        return True

    def _on_mocap(self, sample) -> None:
        from holofc.protocol import mocap

        t = time.time_ns()
        if not self._side_due("mocap", t):
            return
        try:
            data = sample.payload.to_bytes()
            pose = (ros2.mocap_from_cdr if data[:4] == ros2.CDR_LE else mocap.decode)(data)
        except mocap.MocapDecodeError as exc:
            self._bad("mocap", str(exc))
            return
        self.counters["mocap"] += 1
        if not pose.valid:
            return
        w, x, y, z = pose.q_WB
        self.ch_mocap.log(PoseInFrame(timestamp=_ts(t), frame_id=WORLD,
                                      pose=Pose(position=_v(pose.p_W),
                                                orientation=_q((x, y, z, w)))), log_time=t)

    def _on_truth(self, sample) -> None:
        t = time.time_ns()
        if not self._side_due("truth", t):
            return
        try:
            tr = self._decode_truth(sample.payload.to_bytes())
        except ValueError as exc:
            self._bad("truth", str(exc))
            return
        self.counters["truth"] += 1
        w, x, y, z = tr.q_WB
        q = _q((x, y, z, w))
        ts = _ts(t)
        self.ch_truth.log(PoseInFrame(timestamp=ts, frame_id=WORLD,
                                      pose=Pose(position=_v(tr.p_W), orientation=q)),
                          log_time=t)
        self.ch_tf.log(FrameTransforms(transforms=[FrameTransform(
            timestamp=ts, parent_frame_id=WORLD, child_frame_id=self.frames["truth"],
            translation=_v(tr.p_W), rotation=q)]), log_time=t)

    # -- parameters ---------------------------------------------------------------------
    def _refresh(self) -> dict[str, dict]:
        rows = self.client.param_list(self.cfg.param_timeout_s)
        with self._lock:
            self._rows = {str(r["key"]): r for r in rows}
            return dict(self._rows)

    @staticmethod
    def _param(name: str, value: Any) -> Parameter:
        if isinstance(value, list) and all(isinstance(v, int | float) and not isinstance(v, bool)
                                           for v in value):
            value = [float(v) for v in value]   # Foxglove's float64_array
        return Parameter(name, value=value)

    def get_parameters(self, names: list[str]) -> list[Parameter]:
        try:
            rows = self._refresh()
        except GroundError as exc:
            self._status(f"parameters: {exc}", StatusLevel.Error)
            return []
        want = names or sorted(rows)
        self.counters["param_get"] += 1
        return [self._param(n, rows[n].get("value")) for n in want if n in rows]

    def _coerce(self, name: str, value: Any, row: dict) -> Any:
        """A Foxglove value in the shape the daemon's parameter has (Foxglove sends every
        number as float64); what does not fit is passed as it is: the daemon refuses it
        with the reason."""
        cur = row.get("value")
        if isinstance(cur, bool) or cur is None:
            return value
        if isinstance(cur, int) and isinstance(value, float) and value.is_integer():
            return int(value)
        if isinstance(cur, list) and isinstance(value, list | tuple):
            return [int(v) if isinstance(c, int) and not isinstance(c, bool)
                    and isinstance(v, float) and v.is_integer() else v
                    for v, c in zip(value, cur + [0.0] * (len(value) - len(cur)),
                                    strict=False)]
        return value

    def set_parameters(self, parameters: list[Parameter]) -> list[Parameter]:
        """One transaction of every parameter given (Foxglove's setParameters)."""
        self.counters["param_set"] += 1
        try:
            rows = self._refresh() if not self._rows else dict(self._rows)
        except GroundError as exc:
            self._refuse(f"parameters not set: {exc}")
            return []
        changes, unknown = {}, []
        for p in parameters:
            try:
                value = p.get_value()
            except Exception as exc:  # noqa: BLE001 - a value the SDK cannot give back
                self._refuse(f"{p.name}: unreadable value ({exc})")
                return self._current([q.name for q in parameters], rows)
            if p.name not in rows:
                unknown.append(p.name)
            else:
                changes[p.name] = self._coerce(p.name, value, rows[p.name])
        if unknown:
            self._refuse(f"refused: {', '.join(unknown)}: not a parameter of the daemon "
                         "(see holofc param list)")
            return self._current([q.name for q in parameters], rows)
        try:
            reply = self.client.param_set(changes, self.cfg.param_timeout_s)
        except GroundError as exc:
            reason = getattr(exc, "reply", {}).get("reason") if hasattr(exc, "reply") else None
            self._refuse(f"refused: {reason or exc}")
            return self._current(list(changes), self._refresh_quiet() or rows)
        self.counters["param_accepted"] += 1
        in_force = reply["in_force"]
        with self._lock:
            for k, v in in_force.items():
                if k in self._rows:
                    self._rows[k] = dict(self._rows[k], value=v)
        text = ", ".join(f"{k} = {json.dumps(v)}" for k, v in in_force.items())
        self._log(time.time_ns(), LogLevel.Info, f"param set accepted: {text}")
        self._status(f"set: {text}", StatusLevel.Info)
        out = [self._param(k, v) for k, v in in_force.items()]
        self.server.publish_parameter_values(out)
        return out

    def _refresh_quiet(self) -> dict | None:
        try:
            return self._refresh()
        except GroundError:
            return None

    def _current(self, names: list[str], rows: dict) -> list[Parameter]:
        return [self._param(n, rows[n].get("value")) for n in names if n in rows]

    def _refuse(self, message: str) -> None:
        self.counters["param_refused"] += 1
        self.last_error = message
        self._log(time.time_ns(), LogLevel.Error, message)
        self._status(message, StatusLevel.Error)

    def _status(self, message: str, level) -> None:
        try:
            self.server.publish_status(message, level)
        except Exception:  # noqa: BLE001 - the server stopped
            pass


# -- the layout -----------------------------------------------------------------------------


#: the flight log's topics the layout reads (holofc.flightlog: the row, /tf and the poses);
#: a live view's are TOPICS. Each plot has a live series (/holofc/telemetry, its JSON
#: schema) and the same figure from the log's row (/holofc/tick, holofc.daemon.logrow), so
#: one layout shows a flight live and in playback (tests/test_ground_view.py checks both).
LOG_TOPICS = ("/holofc/tick", "/tf", "/holofc/pose", "/holofc/reference_pose")


def build_layout() -> str:
    """The layout of deploy/foxglove/holofc.json (foxglove-sdk's foxglove.layouts): the 3D
    scene (live: the body, arms and propellers of /holofc/scene; live and in playback: the
    /tf frames, world -> <v>/base_link -> <v>/prop1..4 as axes, the estimate's and the
    reference's poses as arrows), plots, parameters, events."""
    import foxglove.layouts as fl

    def plot(title: str, series: Sequence[tuple[str | None, str | None, str]]) -> Any:
        """series: (telemetry path, log column, label); None: not in that source."""
        paths = []
        for live, col, lab in series:
            if live is not None:
                paths.append(fl.PlotSeries(value=f"/holofc/telemetry.{live}", label=lab))
            if col is not None:
                paths.append(fl.PlotSeries(value=f"/holofc/tick.{col}", label=f"{lab} (log)",
                                           line_style="dashed"))
        return fl.PlotPanel(title=title, config=fl.PlotConfig(paths=paths))

    xyz = "xyz"
    pose = fl.BaseRendererPoseTopicSettings
    three = fl.ThreeDeePanel(title="holocopter", config=fl.ThreeDeeConfig(
        follow_tf=WORLD, follow_mode="follow-position",
        # the arms are 0.3 m: frame axes of 0.1 m, small labels
        scene=fl.BaseRendererSceneSettings(transforms=fl.BaseRendererTransforms(
            visible=True, show_label=True, axis_size=0.1, label_size=0.05)),
        topics={
            "/holofc/scene": fl.BaseRendererSceneUpdateTopicSettings(visible=True),
            "/holofc/pose": pose(visible=True, type="arrow", color="#2b8cbe"),
            "/holofc/reference_pose": pose(visible=True, type="arrow", color="#31a354"),
            "/holofc/mocap_pose": pose(visible=True, type="axis", axis_scale=0.5),
            "/holofc/truth_pose": pose(visible=True, type="arrow", color="#de2d26"),
            "/holofc/reference_path": fl.BaseRendererPosesTopicSettings(
                visible=True, type="line", line_width=0.01)}))
    plots = fl.TabContainer(tabs=[
        fl.TabItem(title="errors", content=fl.SplitContainer(direction="column", items=[
            fl.SplitItem(content=plot("e_P [m] (18)", [(f"e_P_W[{i}]", f"e_p_{a}", f"e_P {a}")
                                                       for i, a in enumerate(xyz)])),
            fl.SplitItem(content=plot("e_R [rad] (19)", [(f"e_R[{i}]", f"e_r_{a}", f"e_R {a}")
                                                         for i, a in enumerate(xyz)]))])),
        fl.TabItem(title="tilts", content=plot(
            "alpha, alpha_des [rad]",
            [(f"alpha[{i}]", f"alpha_{i + 1}", f"alpha {i + 1}") for i in range(4)]
            + [(f"alpha_des[{i}]", f"alpha_des_{i + 1}", f"alpha_des {i + 1}")
               for i in range(4)])),
        fl.TabItem(title="spin", content=fl.SplitContainer(direction="column", items=[
            fl.SplitItem(content=plot(
                "w, w_des [rad/s]",
                [(f"wbar[{i}]", f"wbar_{i + 1}", f"w {i + 1}") for i in range(4)]
                + [(f"wbar_cmd[{i}]", f"wbar_cmd_{i + 1}", f"w_des {i + 1}")
                   for i in range(4)])),
            fl.SplitItem(content=plot("H(w) (21)", [("H", "h_cost", "H")]))])),
        # live: the last second's percentiles; the log: each tick's own figure
        fl.TabItem(title="loop", content=plot("loop [us]", [
            ("loop.period_error_us.p99", None, "period error p99"),
            ("loop.period_error_us.max", "period_error_us", "period error max"),
            ("loop.tick_compute_us.p99", "compute_prev_us", "tick compute p99"),
            ("loop.deadline_misses", None, "deadline misses"),
            (None, "missed", "deadlines missed before the tick")])),
        fl.TabItem(title="links", content=plot("link counters", [
            ("links.imu.crc_errors", "imu_crc_errors", "IMU CRC errors"),
            ("links.imu.lost", "imu_lost", "IMU lost"),
            ("mocap.accepted", "mocap_accepted", "mocap accepted"),
            ("mocap.rejected", "mocap_rejected", "mocap rejected"),
            ("mocap.age_ms", "mocap_age_ms", "mocap age [ms]"),
            ("zenoh_rejected", None, "Zenoh rejected")])),
    ])
    side = fl.SplitContainer(direction="column", items=[
        fl.SplitItem(proportion=2, content=fl.ParametersPanel(title="parameters")),
        fl.SplitItem(proportion=1, content=fl.LogPanel(title="events")),
    ])
    layout = fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=3, content=fl.SplitContainer(direction="column", items=[
            fl.SplitItem(proportion=3, content=three),
            fl.SplitItem(proportion=2, content=plots)])),
        fl.SplitItem(proportion=1, content=side)]))
    return json.dumps(json.loads(layout.to_json()), indent=1) + "\n"
