"""What a lockstep flight is: its configuration (scenario, seed, transport latencies, the
faults between the world and the core) and its result."""

from __future__ import annotations

import dataclasses
import hashlib
from dataclasses import dataclass, field
from typing import Any, ClassVar

from holofc.daemon.config import DaemonConfig, config_from_dict
from holofc.sim.world.emu_faults import FaultPlan
from holofc.sim.world.fw_world import BOARDS
from holofc.sim.world.world import IMU_PATHS
from holofc.verdicts import DEFAULT_DURATION_S

#: flight outcomes (holofc.sim.campaign.campaign judges them against the faults flown)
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

    # the named transports, set below the class (ClassVar: not dataclass fields)
    PTY: ClassVar[Transport]
    UART: ClassVar[Transport]
    PAPER: ClassVar[Transport]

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
    # the vehicle's departure from the nominal model (holofc.sim.plant.realism: a profile name,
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


def default_duration_s(scenario: str, trajectory: str | None = None) -> float:
    """The scenario's length when none is given: the demo's (holofc.verdicts), or the
    trajectory file's own."""
    if trajectory is not None:
        from holofc.control.trajfile import parse_csv

        return float(parse_csv(trajectory).t_s[-1])
    return DEFAULT_DURATION_S[scenario]


def mission_overhead_s(dcfg: DaemonConfig) -> float:
    m = dcfg.mission
    return m.idle_s + m.takeoff_s + m.settle_s + 2 * m.ramp_s + m.land_s
