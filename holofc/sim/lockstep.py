"""Lockstep: the flight core and the emulated boards on one virtual clock, deterministically.

What `holofc demo` flies in real time over pseudo-terminals and Zenoh, flown here in one
process on a virtual clock (as PX4's and ArduPilot's SITL lockstep do): the same
EmulatedWorld (plant, sensors, the boards' logic, faults) and the same FlightCore, the
byte streams through the real codecs, a ground script that arms, flies and disarms
through the core's request interface. Nothing reads a clock; the randomness (sensor
noise, transport jitter, faults) comes from the seed, so the same seed and parameters
give the same flight and the same flight log, byte for byte, at any CPU speed.

The timeline, in ns of virtual time (world step j at t_j = j * 2 ms):

  world.sense(j)      IMU bytes and the mocap pose leave at t_j; each path adds its
                      latency (Transport: base + seeded jitter, FIFO per path)
  core tick k         at its timer's deadline (phase set by the seed, moved by the phase
                      lock); takes what arrived by then; its uC bytes leave compute_ns
                      later and arrive after the uC path's latency
  world.actuate(j)    the uC board takes the bytes that arrived by t_j, the plant moves on

with ties in that order: with every latency 0 and the core's phase 0 (Transport.PAPER),
the core reads the sensors and its commands act within the same step, the paper's loop.
A stall of the loop (CoreFaults.stalls) is the daemon not running: its deadlines pass,
what arrives meanwhile waits in the kernel's buffers and is read, stamped with the
wake-up time, by the tick that ends the stall (missed > 0), as on the real machine.

run_lockstep(LockstepConfig, params) -> LockstepResult; holofc.sim.campaign flies many.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from holofc import native as native_sel
from holofc.core import corelog
from holofc.core.inout import CoreInput, Request
from holofc.core.pipeline import FlightCore
from holofc.daemon import logrow
from holofc.daemon.config import DaemonConfig, config_from_dict
from holofc.daemon.supervisor import Action, State
from holofc.model.so3 import quat_to_R_rows
from holofc.params import Params, params_to_toml
from holofc.protocol import mocap
from holofc.protocol.messages import UcState
from holofc.sim.emu_boards import ImuBoard
from holofc.sim.emu_faults import FaultPlan
from holofc.sim.fw_world import BOARDS, make_world
from holofc.sim.world import IMU_PATHS, STEP_NS, EmulatedWorld

__all__ = ["Transport", "CoreFaults", "LockstepConfig", "LockstepResult", "run_lockstep",
           "GroundScript", "OUTCOMES", "lockstep_daemon_config"]

_UART_NS_PER_BYTE = 40_000   # 250000 baud 8N1: 10 bits per byte
_FOREIGN_SEQ = 0x4000_0000   # an injected pose's seq: another sender's numbering

#: flight outcomes (holofc.sim.campaign judges them against the faults flown)
OUTCOMES = ("completed", "landed_failsafe", "stopped_failsafe", "not_flown", "lost_control")


@dataclass(frozen=True)
class Transport:
    """Latency of each path: base + uniform jitter in [0, jitter), in ns (FIFO per path).

    PTY (default): what the emulator's pseudo-terminals and loopback Zenoh give on this
    machine's kind (no baud rate on a pty; Zenoh one-way ~150 us median, ARCHITECTURE.md);
    UART: the boards' 250000 baud (each byte 40 us) on top; PAPER: none (the paper's
    simulations: sensors read and commands applied within the same 2 ms step).
    """

    imu_ns: int = 60_000
    imu_jitter_ns: int = 80_000
    uc_ns: int = 60_000
    uc_jitter_ns: int = 80_000
    mocap_ns: int = 150_000
    mocap_jitter_ns: int = 100_000
    compute_ns: int = 150_000      # tick wake-up to the uC write (the daemon's p50 ~130 us)
    uart: bool = False             # add the bytes' transmission time at 250000 baud

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


Transport.PTY = Transport()
Transport.UART = Transport(uart=True)
Transport.PAPER = Transport(0, 0, 0, 0, 0, 0, 0)


@dataclass(frozen=True)
class CoreFaults:
    """Faults between the world and the core (the world's own: FaultPlan). Times in s.

    stalls          (t, d): the daemon does not run for d (its deadlines pass)
    link_losses     (link, t, d): "imu" | "uc" port gone for d (down, then up again)
    uc_blackouts    (t, d): host -> uC bytes lost for d (a loose wire: the board times out)
    mocap           (kind, t, a, b): pose-stream faults, kind one of
                    glitch_off_grid (a = offset m, an extra pose b s after a grid pose,
                    default 2.5 ms),
                    glitch (a = offset m, one grid pose displaced),
                    offset (a = offset m along x, for b s),
                    future (a = s ahead: one pose stamped in the future, tracking lost),
                    past (a = s behind: one pose stamped in the past),
                    clock_step (a = s: the sender's clock steps by a from t on),
                    lag (a = s: the poses captured in [t, t + b) leave a s late, as
                    behind a busy network or a mocap PC that fell behind),
                    duplicate (the pose at t sent twice), reorder (two poses swapped);
                    values well formed and wrong (issue 21), each for b s from t:
                    zeros ((0, 0, 0) and the identity, valid: an occluded body),
                    frozen (the pose at t again and again, fresh seq and stamps),
                    yaw (a rad about z), flip (a rad about the body's x; pi: upside
                    down), volume (a m along x: outside the flight volume), absurd
                    (a m on every axis, e.g. 3e38), second_source (another body a m
                    along x, its own numbering, captured 2.5 ms after each grid pose)
    requests        (t, path, payload bytes): extra ground requests (e.g. bad param sets)
    """

    stalls: tuple = ()
    link_losses: tuple = ()
    uc_blackouts: tuple = ()
    mocap: tuple = ()
    requests: tuple = ()

    @property
    def any(self) -> bool:
        return bool(self.stalls or self.link_losses or self.uc_blackouts or self.mocap
                    or self.requests)

    def as_dict(self) -> dict:
        def enc(v):
            if isinstance(v, bytes):
                return v.decode("utf-8", "backslashreplace")
            if isinstance(v, tuple | list):
                return [enc(x) for x in v]
            return v
        return {k: enc(getattr(self, k)) for k in ("stalls", "link_losses", "uc_blackouts",
                                                   "mocap", "requests")}


@dataclass(frozen=True)
class LockstepConfig:
    scenario: str = "eight"
    duration_s: float | None = None      # the scenario's; None: the demo's (one eight lap)
    attitude: str | None = None          # hover at an attitude, e.g. "ry:20"
    seed: int = 0
    transport: Transport = Transport.PTY
    core_phase_ns: int | None = None     # the core's first deadline; None: from the seed
    faults: FaultPlan = field(default_factory=FaultPlan)
    core_faults: CoreFaults = field(default_factory=CoreFaults)
    failsafe: dict = field(default_factory=dict)   # [failsafe] overrides
    mission: dict = field(default_factory=dict)    # [mission] overrides
    daemon: dict = field(default_factory=dict)     # [daemon] overrides
    sensor_noise: bool = True
    # the vehicle's departure from the nominal model (holofc.sim.realism: a profile name,
    # a TOML path or a Realism; None: "datasheet"); its mocap latency and jitter are added
    # to the mocap path's
    realism: Any = None
    log_path: str | None = None          # write the flight log (MCAP) here
    max_s: float | None = None           # give up after this much virtual time
    start_s: float = 0.5                 # the ground script's first look
    # behind the links: "python" (EmulatedWorld, the boards' C logic, bytes at each 2 ms
    # step) or "firmware" (FirmwareWorld: both ELFs in simavr, each chunk at its time)
    boards: str = "python"
    # the IMU board's path (EmulatedWorld.imu_path): "real" (the firmware's: the python
    # boards' frames reach the link ImuBoard.PATH_NS after their sample, the gyro filter's
    # analog lag) or "instant" (the frame at the sample: the paper's loop, before issue 20)
    imu_path: str = "real"
    # a trajectory file's text (holofc.control.trajfile), flown instead of the scenario
    # (cmd/fly {"trajectory": ...}); scenario is then "trajectory"
    trajectory: str | None = None

    def __post_init__(self) -> None:
        from holofc.control.mission import MISSION_SCENARIOS, TRAJECTORY_PHASE

        if self.boards not in BOARDS:
            raise ValueError(f"boards {self.boards!r}: one of {', '.join(BOARDS)}")
        if self.imu_path not in IMU_PATHS:
            raise ValueError(f"imu_path {self.imu_path!r}: one of {', '.join(IMU_PATHS)}")
        if self.boards == "firmware" and self.transport.uart:
            raise ValueError("transport.uart with boards='firmware': simavr times the bytes "
                             "on the wire itself (the path would add them a second time)")

        if self.trajectory is not None:
            object.__setattr__(self, "scenario", TRAJECTORY_PHASE)
            if self.attitude is not None or self.duration_s is not None:
                raise ValueError("attitude and duration_s apply to scenarios, not to a "
                                 "trajectory file (its own times)")
        elif self.scenario not in MISSION_SCENARIOS:
            raise ValueError(f"scenario {self.scenario!r}: one of {', '.join(MISSION_SCENARIOS)}")
        if not 0 <= self.seed < 2 ** 32:
            raise ValueError(f"seed = {self.seed}: must be in [0, 2**32)")
        if self.duration_s is not None and not 0 < self.duration_s <= 3600:
            raise ValueError(f"duration_s = {self.duration_s!r}: must be in (0, 3600]")

    def as_dict(self) -> dict:
        return {"scenario": self.scenario, "duration_s": self.duration_s,
                "attitude": self.attitude, "seed": self.seed,
                "transport": self.transport.as_dict(), "core_phase_ns": self.core_phase_ns,
                "faults": self.faults.as_dict(), "core_faults": self.core_faults.as_dict(),
                "failsafe": dict(self.failsafe), "mission": dict(self.mission),
                "daemon": dict(self.daemon), "sensor_noise": self.sensor_noise,
                "realism": _realism_name(self.realism),
                # (the Python boards' flight logs stay as they were, byte for byte)
                **({"boards": self.boards} if self.boards != "python" else {}),
                **({"imu_path": self.imu_path} if self.imu_path != "real" else {}),
                **({"trajectory_sha256": hashlib.sha256(self.trajectory.encode()).hexdigest()}
                   if self.trajectory is not None else {})}


def _realism_name(r) -> str | None:
    return r if r is None or isinstance(r, str) else getattr(r, "name", str(r))


def lockstep_daemon_config(cfg: LockstepConfig, vehicle: str = "lockstep") -> DaemonConfig:
    """The daemon configuration the core flies in lockstep (deployed bounds unless
    cfg.failsafe overrides them; no real-time settings: there is no real time)."""
    d = {"daemon": {"vehicle": vehicle, **cfg.daemon},
         "rt": {"lock_memory": False, "fifo_priority": 0, "zenoh_fifo_priority": 0,
                "gc_freeze": False, "cpu_dma_latency_us": -1},
         "log": {"enabled": cfg.log_path is not None, "dir": "/nonexistent"},
         "failsafe": dict(cfg.failsafe), "mission": dict(cfg.mission)}
    return config_from_dict(d, source="<lockstep>")


@dataclass
class LockstepResult:
    outcome: str
    reason: str
    summary: dict | None                  # the core's flight summary
    truth: dict                           # tracking and safety figures against the plant
    events: list                          # (t_s, kind, detail, state)
    counters: dict
    sim_s: float
    log_path: str | None = None
    log_sha256: str | None = None
    # the rows alone (times and columns): the file's sha256 also covers the metadata,
    # which names the commit, so only this one can show that a change kept the flight
    rows_sha256: str | None = None
    config: dict = field(default_factory=dict)
    core: Any = field(default=None, repr=False)    # the core and the world as they ended
    world: Any = field(default=None, repr=False)

    def as_dict(self) -> dict:
        return {"outcome": self.outcome, "reason": self.reason, "summary": self.summary,
                "truth": self.truth, "events": self.events, "counters": self.counters,
                "sim_s": self.sim_s, "log_path": self.log_path, "log_sha256": self.log_sha256,
                "rows_sha256": self.rows_sha256,
                "config": self.config}


# -- the ground station of a lockstep flight ------------------------------------------------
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
            if core.uc.state == UcState.ARMED:
                args = ({"scenario": self.scenario} if self.trajectory is None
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


# -- transport -------------------------------------------------------------------------------
class _Path:
    """One direction of one link: FIFO items with arrival times (ns)."""

    __slots__ = ("q", "last", "base", "jitter", "uart", "rng", "_draws", "_k")

    def __init__(self, base: int, jitter: int, uart: bool, rng):
        self.q: deque = deque()
        self.last = 0
        self.base, self.jitter, self.uart, self.rng = base, jitter, uart, rng
        self._draws: list = []   # jitter drawn 4096 at a time (a numpy call costs ~3 us)
        self._k = 0

    def send(self, t_ns: int, data) -> None:
        lat = self.base
        if self.jitter:
            if self._k == len(self._draws):
                self._draws = self.rng.integers(0, self.jitter, 4096).tolist()
                self._k = 0
            lat += self._draws[self._k]
            self._k += 1
        if self.uart:
            lat += len(data) * _UART_NS_PER_BYTE
        t_arr = t_ns + lat
        if t_arr < self.last:    # FIFO: not before the item ahead of it
            t_arr = self.last
        self.last = t_arr
        self.q.append((t_arr, data))

    def take(self, t_ns: int, into: list, stamp_ns: int | None = None) -> None:
        """Items arrived by t_ns into `into`; stamp_ns: read late, all stamped then."""
        q = self.q
        while q and q[0][0] <= t_ns:
            t_arr, data = q.popleft()
            into.append((t_arr if stamp_ns is None else stamp_ns, data))


def _join_reads(items: list) -> list:
    """Serial reads stamped alike are one read (the kernel hands over all it has)."""
    if len(items) < 2:
        return items
    out = [items[0]]
    for t, d in items[1:]:
        if t == out[-1][0]:
            out[-1] = (t, out[-1][1] + d)
        else:
            out.append((t, d))
    return out


class _MocapFaults:
    """The pose stream's faults (CoreFaults.mocap) between the world and the core."""

    def __init__(self, specs: tuple):
        self.specs = sorted(specs, key=lambda s: s[1])
        self.clock_step_ns = 0
        self._held = None
        self.injected = 0

    def apply(self, t_s: float, payload: bytes, t_cap_ns: int) -> list[tuple[int, bytes]]:
        """[(send time offset ns, payload)] for one grid pose at t_s."""
        out = [(0, payload)]
        if self.clock_step_ns:
            out = [(0, _restamp(payload, self.clock_step_ns))]
        for kind, t0, a, b in self.specs:
            if kind in _VALUE_FAULTS:
                if t0 <= t_s < t0 + b:
                    out = self._value_fault(kind, a, out, t0)
                continue
            if kind == "offset":
                if t0 <= t_s < t0 + b:
                    out = [(0, _displace(p, a)) for _, p in out]
                continue
            if kind == "lag":
                if t0 <= t_s < t0 + b:
                    out = [(dt + int(a * 1e9), p) for dt, p in out]
                continue
            if kind == "clock_step":
                if t_s >= t0 and not self.clock_step_ns and not getattr(self, "_stepped", 0):
                    self.clock_step_ns = int(a * 1e9)
                    self._stepped = 1
                    self.injected += 1
                    out = [(0, _restamp(payload, self.clock_step_ns))]
                continue
            if not (t0 <= t_s < t0 + 0.005 - 1e-12):   # a one-off fault: the pose at t0
                continue
            self.injected += 1
            p = out[-1][1]
            if kind == "glitch":
                out[-1] = (0, _displace(p, a))
            elif kind == "glitch_off_grid":
                dt = int((b or 2.5e-3) * 1e9)   # b: its capture time after the grid pose
                out.append((dt, _displace(_restamp(p, dt), a, seq_add=_FOREIGN_SEQ)))
            elif kind == "future":
                out.append((100_000, _restamp(p, int(a * 1e9), valid=False, seq_add=_FOREIGN_SEQ)))
            elif kind == "past":
                out.append((100_000, _restamp(p, -int(a * 1e9), seq_add=_FOREIGN_SEQ)))
            elif kind == "duplicate":
                out.append((50_000, p))
            elif kind == "reorder":
                self._held = p          # sent after the next one
                out = []
        if self._held is not None and out and out[0][1] is not self._held:
            out.append((10_000, self._held))
            self._held = None
        return out


    def _value_fault(self, kind: str, a: float, out: list, t0: float) -> list:
        """Issue 21's value-level faults: poses well formed, fresh and wrong."""
        if kind == "second_source":
            _, p = out[-1]
            return [*out, (2_500_000, _displace(_restamp(p, 2_500_000), a,
                                                seq_add=_FOREIGN_SEQ))]
        res = []
        for dt, p in out:
            m = mocap.decode(p)
            pos, q = m.p_W, m.q_WB
            if kind == "zeros":
                pos, q = (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)
            elif kind == "frozen":
                held = getattr(self, "_frozen", None)
                if held is None or held[0] != t0:
                    self._frozen = held = (t0, pos, q)
                pos, q = held[1], held[2]
            elif kind == "yaw":   # q_WB <- q_z(a) q_WB: the world yaw a off
                q = _qmul((math.cos(a / 2), 0.0, 0.0, math.sin(a / 2)), q)
            elif kind == "flip":  # q_WB <- q_WB q_x(a): about the body's x
                q = _qmul(q, (math.cos(a / 2), math.sin(a / 2), 0.0, 0.0))
            elif kind == "volume":
                pos = (pos[0] + a, pos[1], pos[2])
            elif kind == "absurd":
                pos = (a, -a, a)
            res.append((dt, mocap.encode(m.seq, m.t_ns, pos, q, m.valid)))
        self.injected += 1
        return res


_VALUE_FAULTS = frozenset({"zeros", "frozen", "yaw", "flip", "volume", "absurd",
                           "second_source"})


def _qmul(a, b) -> tuple:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw)


def _restamp(payload: bytes, dt_ns: int, valid: bool | None = None, seq_add: int = 0) -> bytes:
    p = mocap.decode(payload)
    return mocap.encode((p.seq + seq_add) & 0xFFFFFFFF, p.t_ns + dt_ns, p.p_W, p.q_WB,
                        p.valid if valid is None else valid)


def _displace(payload: bytes, dx_m: float, seq_add: int = 0) -> bytes:
    p = mocap.decode(payload)
    return mocap.encode((p.seq + seq_add) & 0xFFFFFFFF, p.t_ns,
                        (p.p_W[0] + dx_m, p.p_W[1], p.p_W[2]), p.q_WB, p.valid)


# -- the run -----------------------------------------------------------------------------------
def _default_duration(scenario: str, trajectory: str | None = None) -> float:
    from holofc.ground.demo import DEFAULT_DURATION_S

    if trajectory is not None:
        from holofc.control.trajfile import parse_csv

        return float(parse_csv(trajectory).t_s[-1])
    return DEFAULT_DURATION_S[scenario]


def run_lockstep(cfg: LockstepConfig, params: Params | None = None, *,
                 script=None, core_hook=None,
                 after_tick=None, until_s: float | None = None) -> LockstepResult:
    """Fly cfg's scenario from the ground, start to disarm (GroundScript), or what
    `script` does (poll(t_s, core) -> Request | None, on_reply(rid, obj), state "done"
    to end; the offline simulator's LaunchScript flies the paper's trajectory).

    core_hook(core, t_s) is called before each core tick (tests use it to break things
    inside the core), after_tick(core, world, t_s, out) -> stop? after it; neither may
    read clocks or draw random numbers. until_s: end there (virtual time)."""
    params = params or Params()
    dcfg = lockstep_daemon_config(cfg)
    duration = (cfg.duration_s if cfg.duration_s is not None
                else _default_duration(cfg.scenario, cfg.trajectory))
    rng = np.random.default_rng([cfg.seed, 2])   # transport and phase: their own stream
    tr = cfg.transport
    # the emulated board's command timeout is the one the daemon is told the board has
    world = make_world(cfg.boards, params, seed=cfg.seed, faults=cfg.faults,
                       sensor_noise=cfg.sensor_noise, realism=cfg.realism,
                       uc_cmd_timeout_ms=round(dcfg.failsafe.uc_board_timeout_s * 1000),
                       imu_path=cfg.imu_path)
    # a timed world (the firmware) dates each chunk of bytes; EmulatedWorld's come out
    # at the step's instant
    timed = hasattr(world, "sense_timed")
    core = FlightCore(dcfg, params, t0_ns=0)
    if script is not None and hasattr(script, "attach"):
        script.attach(world, core)
    period = core.period_ns
    phase = (cfg.core_phase_ns if cfg.core_phase_ns is not None
             else int(rng.integers(0, period)))
    # the python boards' own IMU path (ImuBoard.PATH_NS, the wire in it unless the
    # transport's uart adds the bytes' time itself); the firmware times its own
    board_ns = 0 if timed else world.imu_path_ns
    if board_ns and tr.uart:
        board_ns -= ImuBoard.WIRE_NS
    imu_p = _Path(tr.imu_ns + board_ns, tr.imu_jitter_ns, tr.uart, rng)
    ucd_p = _Path(tr.uc_ns, tr.uc_jitter_ns, tr.uart, rng)    # host -> uC board
    ucu_p = _Path(tr.uc_ns, tr.uc_jitter_ns, tr.uart, rng)    # uC board -> host
    rm = world.realism.mocap  # the mocap system's own latency and jitter (realism)
    moc_p = _Path(tr.mocap_ns + int(round(rm.latency_s * 1e9)),
                  tr.mocap_jitter_ns + int(round(rm.jitter_s * 1e9)), False, rng)
    mfaults = _MocapFaults(cfg.core_faults.mocap)
    cf = cfg.core_faults
    stalls = sorted((int(t * 1e9), int((t + d) * 1e9)) for t, d in cf.stalls)
    n_stalls = len(stalls)
    link_ev = deque(sorted([(int(t * 1e9), link, False) for link, t, d in cf.link_losses]
                           + [(int((t + d) * 1e9), link, True) for link, t, d in cf.link_losses],
                           key=lambda e: (e[0], e[1])))
    link_down = {"imu": False, "uc": False}
    blackouts = [(int(t * 1e9), int((t + d) * 1e9)) for t, d in cf.uc_blackouts]
    extra_req = deque(sorted(((int(t * 1e9), path, payload) for t, path, payload in cf.requests),
                             key=lambda r: r[0]))
    if script is None:
        script = GroundScript(cfg.scenario, cfg.duration_s, cfg.attitude, cfg.start_s,
                              cfg.trajectory)
    inp = CoreInput()
    inp.links.append((0, "imu", True, "opened"))
    inp.links.append((0, "uc", True, "opened"))
    recorder = None
    if cfg.log_path is not None:
        recorder = corelog.FlightRecorder(columns=logrow.COLUMNS, rate_hz=dcfg.daemon.rate_hz,
                                          flush_period_s=dcfg.log.flush_period_s,
                                          clock="virtual", auto_flush=True)
    mon = _TruthMonitor(world, core)
    max_s = until_s if until_s is not None else cfg.max_s if cfg.max_s is not None else (
        cfg.start_s + 10.0 + duration + _mission_overhead_s(dcfg) + 40.0)
    n_steps = int(max_s * 1e9 // STEP_NS)
    k_next = 0                      # the core timer's next deadline index
    start_ns = phase                # its tick 0 (moved by the phase lock)
    t_last_tick_ns = None
    rid_base = 1_000_000            # extra requests' reply ids (not the script's)
    stall_i = 0
    ext_replies: list = []
    events: list = []
    done_at: int | None = None
    stop = False

    def next_tick_ns() -> int:
        """When the core's next tick runs: its deadline, or the end of the stall it is in."""
        t_c = start_ns + k_next * period
        i = stall_i
        while i < len(stalls) and stalls[i][1] <= t_c:
            i += 1
        if i < len(stalls) and stalls[i][0] <= t_c < stalls[i][1]:
            return stalls[i][1]
        return t_c

    def run_ticks(t_w: int) -> None:
        """The core's ticks due by t_w."""
        nonlocal k_next, start_ns, t_last_tick_ns, rid_base, stall_i, stop
        while True:
            t_c = start_ns + k_next * period
            if t_c > t_w:
                break
            # a stall: the deadlines inside it pass; the tick that ends it runs late
            late = None
            while stall_i < n_stalls and stalls[stall_i][1] <= t_c:
                stall_i += 1
            if stall_i < n_stalls and stalls[stall_i][0] <= t_c < stalls[stall_i][1]:
                late = stalls[stall_i][1]
                if late > t_w:
                    return         # still stalled at t_w: the world goes on without it
                stall_i += 1
            t_tick = t_c if late is None else late
            k_tick = k_next if late is None else (late - start_ns) // period
            missed = k_tick - k_next
            while link_ev and link_ev[0][0] <= t_tick:
                t_ev, link, up = link_ev.popleft()
                link_down[link] = not up
                inp.links.append((t_ev if late is None else t_tick, link, up,
                                  "reopened" if up else "lost (injected)"))
            stamp = None if late is None else t_tick   # read late: all stamped then
            if imu_p.q:       # (most ticks find a path empty: no call then)
                imu_p.take(t_tick, inp.imu, stamp)
            if ucu_p.q:
                ucu_p.take(t_tick, inp.uc, stamp)
            if link_down["imu"]:
                inp.imu.clear()
            if link_down["uc"]:
                inp.uc.clear()
            if len(inp.imu) > 1:
                inp.imu[:] = _join_reads(inp.imu)
            if len(inp.uc) > 1:
                inp.uc[:] = _join_reads(inp.uc)
            if moc_p.q:
                moc_p.take(t_tick, inp.mocap, stamp)
            if len(inp.mocap) > 16:     # the shell's bounded queue (MocapQueue)
                del inp.mocap[:-16]
            t_s = t_tick * 1e-9
            req = script.poll(t_s, core)
            if req is not None:
                inp.requests.append(req)
            while extra_req and extra_req[0][0] <= t_tick:
                _, path, payload = extra_req.popleft()
                rid_base += 1
                inp.requests.append(Request(rid_base, path, payload))
            if core_hook is not None:
                core_hook(core, t_s)
            out = core.step(t_tick, k_tick, missed, inp)
            written = 0
            if out.uc_tx:
                if link_down["uc"]:
                    written = -1
                else:
                    written = 1
                    t_send = t_tick + tr.compute_ns
                    if not blackouts or not any(a <= t_send < b for a, b in blackouts):
                        ucd_p.send(t_send, out.uc_tx)
            if recorder is not None:
                if out.log_open is not None:
                    recorder.open(cfg.log_path, dict(out.log_open, seed=str(cfg.seed),
                                                     lockstep=json.dumps(cfg.as_dict())),
                                  core.snapshot(), t_tick)
                elif recorder.log is not None:
                    pe = 0 if t_last_tick_ns is None else abs(t_tick - t_last_tick_ns - period)
                    recorder.tick(t_tick, k_tick, missed, inp, out, (pe * 1e-3, 0.0),
                                  lambda: params_to_toml(core.params))
            inp.clear()
            inp.uc_written = written
            if out.events:
                events.extend(out.events)
            for rid, obj in out.replies:
                if rid > 1_000_000:
                    ext_replies.append((rid, obj, core.sup.state.name))
                else:
                    script.on_reply(rid, obj)
            if out.log_close and recorder is not None:
                recorder.close()
            if out.timer_shift_ns:
                start_ns += out.timer_shift_ns
            t_last_tick_ns = t_tick
            k_next = k_tick + 1
            mon.after_tick(t_s)
            if after_tick is not None and after_tick(core, world, t_s, out):
                stop = True

    def to_host(path: _Path, link: str, chunks: list) -> None:
        """A timed world's chunks [(t_ns, bytes)] onto a path, each leaving at its time."""
        if not link_down[link]:
            for t_ns, data in chunks:
                path.send(t_ns, data)

    def from_host() -> list:
        """Everything the core has sent to the uC board, with its arrival time (a timed
        world puts the bytes on the board's line then)."""
        items = list(ucd_p.q)
        ucd_p.q.clear()
        return items

    for j in range(n_steps):
        t_w = j * STEP_NS
        # 1. the world's outputs at t_j
        if timed:
            imu_chunks, pose = world.sense_timed(j)
            to_host(imu_p, "imu", imu_chunks)
        else:
            imu_b, pose = world.sense(j)
            if imu_b and not link_down["imu"]:
                imu_p.send(t_w, imu_b)
        if pose is not None:
            for dt_send, p in mfaults.apply(t_w * 1e-9, pose, t_w):
                moc_p.send(t_w + dt_send, p)
        # 2. the core's ticks due by t_j
        run_ticks(t_w)
        # 3. the uC board and the physics
        if timed:
            # the boards stop at each of the core's ticks inside the step: the tick reads
            # what they sent by then, its bytes reach the board when they arrive
            t_end = t_w + STEP_NS
            while (t_next := next_tick_ns()) < t_end:
                imu_chunks, uc_chunks = world.run_boards(t_next, from_host())
                to_host(imu_p, "imu", imu_chunks)
                to_host(ucu_p, "uc", uc_chunks)
                run_ticks(t_next)
            to_host(ucu_p, "uc", world.actuate_timed(j, from_host()))
        else:
            rx: list = []
            if ucd_p.q:
                ucd_p.take(t_w, rx)
            tx = world.actuate(j, rx[0][1] if len(rx) == 1 else b"".join(d for _, d in rx))
            if tx and not link_down["uc"]:
                ucu_p.send(t_w, tx)
        mon.after_step(t_w)
        if script.state == "done" and done_at is None:
            done_at = j
        if done_at is not None and j - done_at >= 100:  # 0.2 s for the last frames
            break
        if stop:
            break
    if recorder is not None:
        recorder.close()
    sim_s = (j + 1) * STEP_NS * 1e-9
    res = _judge(cfg, core, world, script, mon, sim_s, events, until_s)
    res.counters["extra_replies"] = [dict(obj, state=st) if isinstance(obj, dict) else obj
                                     for _, obj, st in ext_replies]
    res.counters["mocap_faults_injected"] = mfaults.injected
    res.core, res.world = core, world
    if cfg.log_path is not None and Path(cfg.log_path).exists():
        res.log_path = cfg.log_path
        res.log_sha256 = hashlib.sha256(Path(cfg.log_path).read_bytes()).hexdigest()
        res.rows_sha256 = rows_sha256(cfg.log_path)
    return res


def rows_sha256(log_path: str) -> str:
    """sha256 of a flight log's rows: tick times, then each column (name, dtype, bytes)."""
    from holofc.flightlog import read_flightlog
    data = read_flightlog(log_path)
    h = hashlib.sha256(data.t_ns.astype("<i8").tobytes())
    for name in sorted(data.columns):
        col = data.columns[name]
        h.update(name.encode() + str(col.dtype).encode() + col.tobytes())
    return h.hexdigest()


def _mission_overhead_s(dcfg: DaemonConfig) -> float:
    m = dcfg.mission
    return m.idle_s + m.takeoff_s + m.settle_s + 2 * m.ramp_s + m.land_s


class _TruthMonitor:
    """What only the plant knows: tracking against the true state, attitude error, where
    and how fast the motors stopped, how hard the vehicle touched down."""

    LOC_ATTITUDE_RAD = 0.5       # the loss-of-control bounds
    LOC_STOP_HEIGHT_M = 0.3
    CRASH_SPEED_M_S = 2.5        # a touchdown faster than a 0.3 m free fall (2.4 m/s)
    CRASH_TILT_RAD = 0.5

    def __init__(self, world: EmulatedWorld, core: FlightCore):
        self.world, self.core = world, core
        nat = native_sel.native   # the errors compiled, or their definition
        self._errors = _truth_errors_py if nat is None else nat.truth_errors
        self.ground_z = world.plant.ground_z_m
        self.max_att_err = 0.0
        self.t_max_att_err = None
        self.e_sum = 0.0
        self.e_max = 0.0
        self.n = 0
        self.eR_max = [0.0, 0.0, 0.0]
        self.airborne = False
        self.max_height = 0.0
        self.stop = None             # (t_s, height_m, speed_m_s) when the motors stopped
        self.touchdowns = []         # (t_s, vertical speed m/s, tilt rad)
        self._prev_vz = 0.0
        self._prev_qxy = (0.0, 0.0)    # the quaternion's x, y before this step (its tilt)
        self._prev_ground = True
        self._k = 0

    def after_tick(self, t_s: float) -> None:
        core = self.core
        if not core.sup.action.flying:
            return
        self._k += 1
        if self._k % 5:          # every 5th tick (100 Hz) is plenty
            return
        ref = core.ref
        y = self.world.plant.y
        e = self._errors(y, ref.R_WD, ref.p_W)
        ang = e[0]
        if ang > self.max_att_err:
            self.max_att_err = ang
            self.t_max_att_err = t_s
        if core.phase == core.scenario and core.sup.action is Action.MISSION:
            en = e[1]
            self.e_sum += en
            self.n += 1
            if en > self.e_max:
                self.e_max = en
            m = self.eR_max
            for i in range(3):
                a = abs(e[2 + i])
                if a > m[i]:
                    m[i] = a

    def after_step(self, t_ns: int) -> None:
        w = self.world
        pl = w.plant
        y = pl.y.tolist()       # floats: one call where each y[i] read costs about as much
        z = y[2]
        h = z - (self.ground_z if self.ground_z is not None else 0.0)
        if h > 0.05:
            self.airborne = True
        if h > self.max_height:
            self.max_height = h
        if self.airborne and self.stop is None and not w.uc.motors_running():
            self.stop = (t_ns * 1e-9, h, math.sqrt(y[3] * y[3] + y[4] * y[4] + y[5] * y[5]))
        if self.ground_z is None:   # free flight: no touchdowns to judge
            return
        if pl.on_ground and not self._prev_ground:  # touched down in this step
            # the tilt before it: the angle between Z_B and Z_W, cos = R_33 = 1 - 2 (qx^2
            # + qy^2) (worked out here only, not every step)
            qx, qy = self._prev_qxy
            tilt = math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (qx * qx + qy * qy))))
            self.touchdowns.append((t_ns * 1e-9, -self._prev_vz, tilt))
        self._prev_ground = pl.on_ground
        self._prev_vz = y[5]
        self._prev_qxy = (y[7], y[8])


def _truth_errors_py(y, R_WD, p_W) -> tuple[float, float, float, float, float]:
    """(angle of R_WB^T R_WD, |p_W - p|, e_R = 0.5 vee(M - M^T) of M = R_WB^T R_WD) on the
    plant's state y: the truth monitor's errors, the definition of _native.truth_errors."""
    y = y.tolist()
    R = quat_to_R_rows(y[6], y[7], y[8], y[9])
    D = np.ravel(R_WD).tolist()
    # cos of the angle of R^T R_d: (trace(R^T R_d) - 1) / 2, the trace a sum over R * R_d
    c = ((R[0] * D[0] + R[1] * D[1] + R[2] * D[2] + R[3] * D[3] + R[4] * D[4]
          + R[5] * D[5] + R[6] * D[6] + R[7] * D[7] + R[8] * D[8]) - 1.0) / 2.0
    px, py, pz = np.ravel(p_W).tolist()
    ex, ey, ez = px - y[0], py - y[1], pz - y[2]

    def m(a: int, b: int) -> float:   # (R^T R_d)[a, b]
        return R[a] * D[b] + R[3 + a] * D[3 + b] + R[6 + a] * D[6 + b]

    return (math.acos(max(-1.0, min(1.0, c))), math.sqrt(ex * ex + ey * ey + ez * ez),
            0.5 * (m(2, 1) - m(1, 2)), 0.5 * (m(0, 2) - m(2, 0)), 0.5 * (m(1, 0) - m(0, 1)))


def _judge(cfg, core, world, script, mon, sim_s, event_list, until_s) -> LockstepResult:
    sup = core.sup
    events = [(e.t_s, e.kind, e.detail, e.state) for e in event_list]
    truth = {
        "position_error_m": {"mean": mon.e_sum / mon.n if mon.n else None,
                             "max": mon.e_max if mon.n else None},
        "orientation_error_rad": {"max_roll": mon.eR_max[0], "max_pitch": mon.eR_max[1],
                                  "max_yaw": mon.eR_max[2]},
        "attitude_error_max_rad": mon.max_att_err, "t_attitude_error_max_s": mon.t_max_att_err,
        "max_height_m": mon.max_height,
        "motors_stopped": None if mon.stop is None else
        {"t_s": mon.stop[0], "height_m": mon.stop[1], "speed_m_s": mon.stop[2]},
        "touchdowns": [{"t_s": t, "speed_m_s": v, "tilt_rad": a} for t, v, a in mon.touchdowns],
        "diverged": world.diverged,
    }
    faults = sorted(f.value for f in sup.faults)
    first_stop = _first_stop_cause(event_list)
    # -- the outcome
    if world.diverged:
        outcome, reason = "lost_control", "the plant diverged"
    elif mon.max_att_err > _TruthMonitor.LOC_ATTITUDE_RAD:
        outcome, reason = "lost_control", (f"attitude error {mon.max_att_err:.2f} rad at "
                                           f"{mon.t_max_att_err:.2f} s")
    elif mon.stop is not None and mon.stop[1] > _TruthMonitor.LOC_STOP_HEIGHT_M:
        # (the fall that follows is the stop's; the campaign judges whether it was promised)
        outcome = "stopped_failsafe"
        reason = (f"motors stopped at {mon.stop[1]:.2f} m ({first_stop or 'no fault'})")
    elif any(v > _TruthMonitor.CRASH_SPEED_M_S or a > _TruthMonitor.CRASH_TILT_RAD
             for _, v, a in mon.touchdowns):
        t, v, a = max(mon.touchdowns, key=lambda x: x[1])
        outcome, reason = "lost_control", f"crash: touchdown at {v:.2f} m/s, tilt {a:.2f} rad"
    elif not script.flew:
        outcome = "not_flown"
        reason = ("arming refused: " + script.arm_refusals[-1] if script.arm_refusals
                  else f"never armed ({script.state})")
    elif script.state != "done" and script.t_end_s is None and until_s is None:
        outcome, reason = "lost_control", f"the flight did not end (script {script.state})"
    elif sup.failsafe_events or faults:
        outcome = "landed_failsafe"
        reason = "failsafe: " + ",".join(faults)
    else:
        outcome, reason = "completed", "mission complete"
    counters = {
        "world": world.counters(),
        "imu_decoder": core.imu.decoder.counters.as_dict(),
        "uc": core.uc.counters(),
        "mocap_rejected": dict(core.mocap.rejected),
        "estimator": dataclasses.asdict(core.stack.estimator.counters),
        "services": {"rejected": core.services.rejected, "refused": core.services.refused},
        "internal_errors": core.internal_errors,
        "failsafe_events": sup.failsafe_events,
        "faults": faults, "first_stop_cause": first_stop,
        "table_violations": sup.table_violations,
        "final_state": sup.state.name, "final_action": sup.action.name,
        "mocap_reseeds": core.mocap_reseeds,
        "imu_substituted_ticks": core.imu_substituted_ticks,
        "ticks": core.ticks,
    }
    return LockstepResult(outcome, reason, core.last_summary, truth, events, counters, sim_s,
                          config=cfg.as_dict())


def _first_stop_cause(events) -> str | None:
    """The event that first stopped the motors in flight (a failsafe -> STOP), if any."""
    for e in events:
        if e.kind == "failsafe" and e.detail.endswith("-> STOP"):
            return e.detail
        if e.kind == "state" and e.detail.endswith(", STOP"):
            return e.detail
    return None


def result_digest(res: LockstepResult) -> str:
    """A short fingerprint of what a flight did (outcome, counters, figures)."""
    blob = json.dumps([res.outcome, res.counters, res.truth], sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


# -- holofc demo --lockstep -------------------------------------------------------------------
def lockstep_demo(scenario: str, duration_s: float | None, seed: int, params: Params,
                  keep_dir: str | None = None, failsafe: dict | None = None,
                  realism=None, boards: str = "python", trajectory: str | None = None) -> dict:
    """The demo's flight in lockstep: the report holofc demo --lockstep prints (the flight
    log's sha256 in it: the same seed and parameters give the same file). trajectory: a
    trajectory file's text, flown instead of the scenario (scenario "trajectory")."""
    if trajectory is not None:
        scenario, duration_s = "trajectory", None
    import tempfile
    import time

    from holofc.ground.demo import ATTITUDE_LIMIT_RAD, TRACKING_LIMIT_M

    tmp = None
    if keep_dir is None:
        tmp = tempfile.TemporaryDirectory(prefix="holofc-lockstep-")
        run_dir = Path(tmp.name)
    else:
        run_dir = Path(keep_dir)
        run_dir.mkdir(parents=True, exist_ok=True)
    log_path = str(run_dir / f"lockstep-{scenario}-seed{seed}.mcap")
    cfg = LockstepConfig(scenario=scenario, duration_s=duration_s, seed=seed,
                         log_path=log_path, failsafe=dict(failsafe or {}), realism=realism,
                         boards=boards, trajectory=trajectory)
    t0 = time.perf_counter()
    cpu0 = time.process_time()
    res = run_lockstep(cfg, params)
    wall = time.perf_counter() - t0
    cpu = time.process_time() - cpu0
    truth = res.truth
    s = res.summary or {}
    tp = truth["position_error_m"]
    eR = truth["orientation_error_rad"]
    report: dict[str, Any] = {"mode": "lockstep", "boards": boards, "scenario": scenario,
                              "seed": seed, "realism": res.world.realism.name,
                              "scenario_requested_s": duration_s
                              if duration_s is not None
                              else _default_duration(scenario, trajectory)}
    report.update(s)
    report.update({
        "outcome": res.outcome, "reason": res.reason, "truth": truth,
        "events": [{"t_s": t, "kind": k, "detail": d, "state": st}
                   for t, k, d, st in res.events],
        "counters": res.counters,
        # CPU time too: on a shared machine the wall clock counts the other processes
        "lockstep": {"sim_s": res.sim_s, "wall_s": wall, "cpu_s": cpu,
                     "realtime_factor": res.sim_s / wall if wall > 0 else None,
                     "realtime_factor_cpu": res.sim_s / cpu if cpu > 0 else None},
        "log_path": log_path if keep_dir else None, "log_sha256": res.log_sha256,
        "rows_sha256": res.rows_sha256,
        "checks": {
            "flew_and_landed": res.outcome == "completed",
            "no_failsafe": not res.counters["faults"] and res.counters["failsafe_events"] == 0,
            "tracking_truth": tp["mean"] is not None and tp["mean"] < TRACKING_LIMIT_M,
            "attitude_truth": max(eR.values()) < ATTITUDE_LIMIT_RAD,
            "no_internal_error": res.counters["internal_errors"] == 0,
        },
    })
    report["passed"] = all(report["checks"].values())
    if keep_dir:
        from holofc.ground.plot import PlotError, plot_flightlog

        try:
            report["figures"] = [str(p) for p in plot_flightlog(
                log_path, str(run_dir / "figures"), scenario=scenario)]
        except PlotError as exc:
            report["figures_error"] = str(exc)
        (run_dir / "report.json").write_text(json.dumps(_json_safe(report), indent=1) + "\n")
    if tmp is not None:
        tmp.cleanup()
    return report


def _json_safe(o):
    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if isinstance(o, dict):
        return {str(k): _json_safe(v) for k, v in o.items()}
    if isinstance(o, list | tuple):
        return [_json_safe(v) for v in o]
    if isinstance(o, np.generic):
        return _json_safe(o.item())
    return o


def format_lockstep_report(r: dict) -> str:
    from holofc.ground.demo import firmware_line

    t = r["truth"]
    failed = [k for k, v in r["checks"].items() if not v]
    ls = r["lockstep"]

    def mm(d, k):
        v = d.get(k) if d else None
        return "-" if v is None else f"{v * 1e3:.1f}"

    est = r.get("position_error_m") or {}
    eR = r.get("orientation_error_rad") or {}
    lines = [
        f"holofc demo --lockstep{' --boards firmware' if r.get('boards') == 'firmware' else ''}"
        f": {r['scenario']}, seed {r['seed']}, "
        f"{r['scenario_requested_s']:.1f} s of scenario: "
        + ("PASSED" if r["passed"] else f"FAILED ({', '.join(failed)})"),
        f"  outcome {r['outcome']}: {r['reason']}",
        "  tracking over the scenario      estimate          truth (plant)",
    ]
    for stat in ("mean", "max"):
        lines.append(f"    position error {stat:<4} [mm]     {mm(est, stat):<17} "
                     f"{mm(t['position_error_m'], stat)}")
    for axis in ("roll", "pitch", "yaw"):
        a = eR.get("max_" + axis)
        lines.append(f"    orientation error [rad] {axis:<5} "
                     f"{'-' if a is None else f'{a:.3f}':<17} "
                     f"{t['orientation_error_rad']['max_' + axis]:.3f}")
    c = r["counters"]
    lines += [
        f"  links: IMU frames ok {c['imu_decoder'].get('ok')}, CRC errors "
        f"{c['imu_decoder'].get('crc_errors')}, lost {c['imu_decoder'].get('lost')}; uC frames "
        f"sent {c['uc'].get('frames_sent')}; mocap rejected {sum(c['mocap_rejected'].values())}",
        f"  failsafe events {c['failsafe_events']}; faults {c['faults'] or 'none'}",
        *([f"  boards: {firmware_line(c['world'])}"] if r.get("boards") == "firmware" else []),
        f"  virtual time {ls['sim_s']:.1f} s in {ls['wall_s']:.1f} s wall "
        f"({ls['cpu_s']:.1f} s CPU): {ls['realtime_factor']:.1f}x real time "
        f"({ls['realtime_factor_cpu']:.1f}x by CPU time)",
        f"  flight log sha256 {r['log_sha256']} (rows {r.get('rows_sha256')})"
        + (f" ({r['log_path']})" if r.get("log_path") else " (removed: --keep DIR keeps it)"),
    ]
    if r.get("figures"):
        lines.append(f"  figures {', '.join(r['figures'])}")
    return "\n".join(lines)
