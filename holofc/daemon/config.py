"""The daemon's site configuration (the TOML that `holofc run --config` reads).

Every key is declared once, with unit, default, range and reason, through
holofc.params' Section/param(), so the file is validated the way parameter files
are: an unknown section or key, a wrong type or a value out of range is refused
with a ParamError that names the key and the bound. Lists of strings or integers
(Zenoh endpoints, CPUs) are checked here, since param() knows only scalars and
fixed-length tuples of numbers.

Physical and controller parameters are not here: [daemon] params names their file.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from holofc.params import ParamError, Params, Section, param

__all__ = [
    "DaemonConfig", "DaemonSection", "SerialImuSection", "SerialUcSection", "ZenohSection",
    "LogSection", "RtSection", "FailsafeSection", "MissionSection", "load_config",
    "config_from_dict", "check_against_params", "config_to_toml", "LIST_DOCS",
]

#: documentation of the list-valued keys (param() metadata holds only scalar bounds)
LIST_DOCS = {
    "zenoh.listen": "endpoints to listen on; default (connect empty): the private Unix socket "
                    "unixsock-stream/<run dir>/zenoh.sock (holofc.io.zenoh_session)",
    "zenoh.connect": "endpoints to connect to (routers, the ground station)",
    "rt.cpus": "CPUs to pin the daemon (all its threads) to after start-up, e.g. [1]; "
               "empty: no pinning",
}


def _str_list(key: str, value: Any) -> tuple[str, ...]:
    if not isinstance(value, list | tuple) or not all(isinstance(v, str) and v for v in value):
        raise ParamError(f"{key}: expected a list of non-empty strings, got {value!r}")
    return tuple(value)


def _int_list(key: str, value: Any, lo: int, hi: int) -> tuple[int, ...]:
    if not isinstance(value, list | tuple):
        raise ParamError(f"{key}: expected a list of integers, got {value!r}")
    for v in value:
        if isinstance(v, bool) or not isinstance(v, int):
            raise ParamError(f"{key}: expected a list of integers, got {value!r}")
        if not lo <= v <= hi:
            raise ParamError(f"{key}: entry {v} is outside [{lo}, {hi}]")
    return tuple(value)


@dataclass(frozen=True)
class DaemonSection(Section):
    SECTION = "daemon"
    vehicle: str = param("holo1", "-", doc="vehicle name: Zenoh keys are holofc/<vehicle>/...")
    rate_hz: float = param(500.0, "Hz", 50.0, 2000.0,
                           "control loop rate (timerfd); must equal rates.control_hz of the "
                           "parameters, which sets the controller's step")
    params: str = param("", "-", doc="parameter file (sections as holofc/data/default.toml); "
                        "empty: the built-in defaults")
    params_save: str = param("", "-", doc="where param/save writes; empty: the params file. "
                             "A save request may name another file in the same directory only")
    telemetry_hz: float = param(50.0, "Hz", 1.0, 250.0, "rate of telemetry/state")
    imu_phase_lock: bool = param(True, "-", doc="move the tick's phase so that it wakes "
                                 "imu_phase_target_us after the IMU frames arrive "
                                 "(holofc.daemon.phase); only when control_hz = 2 imu_hz")
    imu_phase_target_us: float = param(400.0, "us", 0.0, 1500.0,
                                       "IMU_DATA arrival to the tick that uses it: room for "
                                       "the arrival's jitter, the command out soon after")
    imu_phase_max_step_us: float = param(200.0, "us", 10.0, 500.0,
                                         "largest move of the tick's phase (one per 0.5 s at "
                                         "most; that period is this much longer or shorter)")

    def _check_relations(self) -> None:
        if not self.vehicle or set(self.vehicle) & set("/*$#?@ "):
            raise ParamError(f"daemon.vehicle = {self.vehicle!r}: must be non-empty, without "
                             "/ * $ # ? @ or spaces")
        if self.telemetry_hz > self.rate_hz / 2:
            raise ParamError(f"daemon.telemetry_hz = {self.telemetry_hz} Hz is above its maximum "
                             f"daemon.rate_hz / 2 = {self.rate_hz / 2} Hz")


# Both links are 250000 8N1: exact at the AVRs' 20 MHz and on an FTDI adapter (3 MHz / 12);
# 115200 (protocol version 1) sat 1.36 % off on the AVR (docs/protocol.md, "Baud rate").
_BAUD_DOC = "baud rate; fixed at 250000 by the boards' firmware (docs/protocol.md)"


@dataclass(frozen=True)
class SerialImuSection(Section):
    SECTION = "serial.imu"
    path: str = param("/dev/holofc-imu", "-", doc="IMU board port (udev symlink or pty)")
    baudrate: int = param(250000, "baud", 250000, 250000, _BAUD_DOC)
    reopen_period_s: float = param(0.2, "s", 0.01, 5.0, "retry period after the port is lost")


@dataclass(frozen=True)
class SerialUcSection(Section):
    SECTION = "serial.uc"
    path: str = param("/dev/holofc-uc", "-", doc="uC board port (udev symlink or pty)")
    baudrate: int = param(250000, "baud", 250000, 250000, _BAUD_DOC)
    reopen_period_s: float = param(0.2, "s", 0.01, 5.0, "retry period after the port is lost")


@dataclass(frozen=True)
class ZenohSection(Section):
    SECTION = "zenoh"
    config: str = param("", "-", doc="Zenoh JSON5 config file (deploy/zenoh-onboard.json5: TLS, "
                        "access control); empty: peer on a Unix socket only this user can "
                        "reach, scouting off")
    mode: str = param("peer", "-", doc="session mode (overrides the file's)",
                      choices=("peer", "client", "router"))
    listen: tuple[str, ...] = field(default=(), metadata={})
    connect: tuple[str, ...] = field(default=(), metadata={})
    ros2: bool = param(False, "-", doc="ROS 2 over Zenoh as rmw_zenoh (docs/zenoh_api.md): "
                       "/holofc/<vehicle>/pose, reference_pose, state and /tf at telemetry_hz")
    ros2_domain_id: int = param(0, "-", 0, 232, "ROS_DOMAIN_ID of the ROS 2 topics")
    mocap_topic: str = param("", "-", doc="take mocap from this ROS 2 geometry_msgs/PoseStamped "
                             "topic (e.g. /vrpn_mocap/holo1/pose) instead of "
                             "holofc/<vehicle>/mocap/pose; empty: the holofc pose")

    def _check_relations(self) -> None:
        object.__setattr__(self, "listen", _str_list("zenoh.listen", self.listen))
        object.__setattr__(self, "connect", _str_list("zenoh.connect", self.connect))
        if self.mocap_topic:
            from holofc.protocol import ros2

            try:
                ros2.topic_key_any_hash(self.ros2_domain_id, self.mocap_topic,
                                        ros2.POSE_STAMPED)
            except ValueError as exc:
                raise ParamError(f"zenoh.mocap_topic: {exc}") from None


@dataclass(frozen=True)
class LogSection(Section):
    SECTION = "log"
    dir: str = param("/var/log/holofc", "-", doc="flight logs: one MCAP file per arming")
    enabled: bool = param(True, "-", doc="write the flight log")
    flush_period_s: float = param(1.0, "s", 0.1, 10.0,
                                  "flight log chunk period: a crash loses at most this much")
    level: str = param("info", "-", doc="text log level (stderr, i.e. the journal)",
                       choices=("debug", "info", "warning", "error"))
    rate_limit_s: float = param(1.0, "s", 0.0, 60.0,
                                "the same text message at most once per this period")


@dataclass(frozen=True)
class RtSection(Section):
    SECTION = "rt"
    lock_memory: bool = param(True, "-", doc="mlockall before the links open (holofc.io.rt)")
    lock_on_fault: bool = param(True, "-", doc="with lock_memory: lock each page when it is "
                                "first touched (MCL_ONFAULT), not every mapping at once "
                                "(thread stacks, OpenBLAS's buffers; the resident sizes are in "
                                "docs/performance.md); the start-up's warm-up touches the tick")
    fifo_priority: int = param(50, "-", 0, 99, "SCHED_FIFO priority of the loop after start-up; "
                               "0: stay SCHED_OTHER")
    zenoh_fifo_priority: int = param(40, "-", 0, 99,
                                     "SCHED_FIFO for Zenoh's threads (set before the session "
                                     "opens, below the loop's); 0: off")
    cpus: tuple[int, ...] = field(default=(), metadata={})
    gc_freeze: bool = param(True, "-", doc="gc.freeze() after start-up")
    cpu_dma_latency_us: int = param(0, "us", -1, 2_000_000,
                                    "PM QoS request on /dev/cpu_dma_latency held while the "
                                    "daemon runs: idle CPUs stay in states that wake within "
                                    "this (0: polling idle; ticks start with warm caches, "
                                    "holofc.io.rt.CpuLatencyRequest); -1: no request")

    def _check_relations(self) -> None:
        object.__setattr__(self, "cpus", _int_list("rt.cpus", self.cpus, 0, 1023))
        if self.fifo_priority and self.zenoh_fifo_priority >= self.fifo_priority:
            raise ParamError(f"rt.zenoh_fifo_priority = {self.zenoh_fifo_priority} must be below "
                             f"rt.fifo_priority = {self.fifo_priority} (the loop preempts Zenoh)")


@dataclass(frozen=True)
class FailsafeSection(Section):
    """Bounds of the supervisor (docs/operations.md gives each one's action and reason)."""

    SECTION = "failsafe"
    mocap_stale_s: float = param(0.1, "s", 0.02, 1.0,
                                 "no accepted pose for this long: 20 samples at 200 Hz. In flight "
                                 "-> blind landing on gyro attitude and model dead reckoning")
    imu_stale_s: float = param(0.05, "s", 0.012, 0.5,
                               "no IMU_DATA for this long: 12 frames at 250 Hz. In flight -> "
                               "landing on body rates from the poses")
    uc_status_stale_s: float = param(0.55, "s", 0.15, 2.0,
                                     "no UC_STATUS (10 Hz) for this long: the uC link is "
                                     "lost. 5 statuses in a row: at a bit error rate of "
                                     "1e-3 (12 % of frames lost) 3 in a row ended 3 of 200 "
                                     "campaign flights on uc_lost; 5 in a row: 0.12^5 = 2.5e-5 "
                                     "per status")
    uc_board_timeout_s: float = param(0.1, "s", 0.02, 1.0,
                                      "the uC board's own command timeout: the firmware's "
                                      "UC_CMD_TIMEOUT_MS (100 ms, firmware/README.md); other "
                                      "only for an emulated board built so (holofc emulate "
                                      "--uc-timeout-ms)")
    uc_timeout_s: float = param(0.1, "s", 0.02, 1.0,
                                "no SPIN_CMD written for this long: the uC board's own command "
                                "timeout has stopped the motors -> stop. At most "
                                "uc_board_timeout_s: beyond it the board has stopped them "
                                "already")
    overrun_ticks: int = param(25, "-", 2, 1000,
                               "missed deadlines in a row (50 ms at 500 Hz, half the uC board's "
                               "command timeout) -> landing while the loop still runs")
    nonfinite_ticks: int = param(25, "-", 1, 1000,
                                 "ticks in a row with a non-finite controller output before the "
                                 "landing gives way to a motor stop (50 ms)")
    saturation_s: float = param(0.5, "s", 0.01, 10.0,
                                "controller saturated (spin, tilt rate, rank) without a break "
                                "for this long -> landing")
    position_error_m: float = param(1.0, "m", 0.05, 10.0,
                                    "position error |p_d - p| beyond this -> landing; during a "
                                    "landing -> motor stop")
    descent_speed_m_s: float = param(0.5, "m/s", 0.05, 2.0,
                                     "peak vertical speed of failsafe and shutdown landings")
    brake_s: float = param(1.0, "s", 0.2, 5.0,
                           "time to bring the reference to rest before a failsafe descent")
    touchdown_margin_m: float = param(0.05, "m", 0.0, 0.5,
                                      "a blind landing's reference ends this far below the "
                                      "take-off height (dead reckoning drifts: the vehicle must "
                                      "sit down before the motors stop)")
    landed_height_m: float = param(0.06, "m", 0.01, 0.5,
                                   "landed: within this of the take-off height and slow")
    landed_speed_m_s: float = param(0.15, "m/s", 0.01, 1.0, "landed: slower than this")
    # the flight volume (issue 21): a box the vehicle may be in; mocap poses beyond it
    # by volume_margin_m are refused (the room's walls), an estimate outside it lands,
    # a mission reference outside it is refused before take-off
    volume_x_min_m: float = param(-4.0, "m", -1e3, 1e3, "flight volume: x from")
    volume_x_max_m: float = param(4.0, "m", -1e3, 1e3, "flight volume: x to")
    volume_y_min_m: float = param(-4.0, "m", -1e3, 1e3, "flight volume: y from")
    volume_y_max_m: float = param(4.0, "m", -1e3, 1e3, "flight volume: y to")
    volume_z_min_m: float = param(-1.0, "m", -1e3, 1e3, "flight volume: z from")
    volume_z_max_m: float = param(4.0, "m", -1e3, 1e3, "flight volume: z to")
    volume_margin_m: float = param(1.0, "m", 0.0, 100.0,
                                   "poses this far outside the volume are refused as "
                                   "impossible (no vehicle gets there before the volume "
                                   "failsafe lands it)")
    land_max_s: float = param(15.0, "s", 1.0, 120.0,
                              "a failsafe landing that has not landed after this stops motors")
    blind_max_s: float = param(8.0, "s", 0.5, 30.0,
                               "a blind landing (no mocap) stops motors after this at the "
                               "latest: brake and descent from 1 m take 1 + 4.7 s")
    mocap_recover_s: float = param(0.2, "s", 0.02, 5.0,
                                   "poses accepted without a gap for this long end a blind "
                                   "landing: the landing continues on mocap")
    arm_max_height_m: float = param(0.3, "m", 0.0, 5.0,
                                    "arming: the vehicle must be on the ground (z below this)")
    arm_max_tilt_rad: float = param(0.17, "rad", 0.0, 1.0, "arming: level within 10 deg")
    arm_max_speed_m_s: float = param(0.1, "m/s", 0.0, 1.0, "arming: at rest")
    arm_max_rate_rad_s: float = param(0.3, "rad/s", 0.0, 5.0, "arming: gyro rates at rest")
    arm_confirm_s: float = param(0.5, "s", 0.1, 5.0,
                                 "the uC board must report ARMED within this after ARM")
    armed_idle_s: float = param(30.0, "s", 1.0, 3600.0,
                                "ARMED without fly for this long disarms")
    shutdown_land_max_s: float = param(12.0, "s", 1.0, 60.0,
                                       "SIGTERM in flight: land, stop motors after this at the "
                                       "latest (below the unit's TimeoutStopSec)")
    # -- the battery watch (the uC board's UC_STATUS.vbat_mv; docs/operations.md) ----------
    battery_low_V: float = param(13.6, "V", 0.0, 60.0,
                                 "pack voltage below this (3.4 V a cell of a 4S pack under the "
                                 "hover load) for battery_low_s in flight -> landing; 0: off")
    battery_low_s: float = param(1.0, "s", 0.1, 30.0,
                                 "how long the pack must stay below battery_low_V: a motor "
                                 "step sags a pack for ~0.1 s, a worn pack stays low")
    battery_arm_min_V: float = param(14.8, "V", 0.0, 60.0,
                                     "arming and fly refused below this (3.7 V a cell at rest) "
                                     "or with no voltage measured yet; 0: off")


    @property
    def volume_lo_m(self) -> tuple[float, float, float]:
        return (self.volume_x_min_m, self.volume_y_min_m, self.volume_z_min_m)

    @property
    def volume_hi_m(self) -> tuple[float, float, float]:
        return (self.volume_x_max_m, self.volume_y_max_m, self.volume_z_max_m)

    def outside_volume(self, p_W, margin_m: float = 0.0) -> str | None:
        """None if p_W is inside the volume (grown by margin_m), else what is outside."""
        for i, ax in enumerate("xyz"):
            lo, hi = self.volume_lo_m[i] - margin_m, self.volume_hi_m[i] + margin_m
            if not lo <= p_W[i] <= hi:
                return f"{ax} = {p_W[i]:.3g} m outside [{lo:.3g}, {hi:.3g}] m"
        return None

    def _check_relations(self) -> None:
        if self.battery_arm_min_V and self.battery_arm_min_V < self.battery_low_V:
            raise ParamError(f"failsafe.battery_arm_min_V = {self.battery_arm_min_V} V is below "
                             f"failsafe.battery_low_V = {self.battery_low_V} V: a vehicle "
                             "could arm on a pack that lands it at once")
        for ax in "xyz":
            lo, hi = getattr(self, f"volume_{ax}_min_m"), getattr(self, f"volume_{ax}_max_m")
            if not lo < hi:
                raise ParamError(f"failsafe.volume_{ax}_min_m = {lo} m must be below "
                                 f"failsafe.volume_{ax}_max_m = {hi} m")
        if self.uc_timeout_s > self.uc_board_timeout_s:
            raise ParamError(f"failsafe.uc_timeout_s = {self.uc_timeout_s} s is above "
                             f"failsafe.uc_board_timeout_s = {self.uc_board_timeout_s} s: the "
                             "board stops the motors after its own timeout, the daemon must "
                             "not wait longer than that to know it")


@dataclass(frozen=True)
class MissionSection(Section):
    """Arguments of holofc.control.mission.mission_for (a `fly` may override duration_s)."""

    SECTION = "mission"
    height_m: float = param(1.0, "m", 0.2, 5.0, "hover height above the take-off point")
    idle_s: float = param(2.0, "s", 0.0, 30.0, "on the ground with the controller running")
    takeoff_s: float = param(4.0, "s", 1.0, 30.0, "take-off (7th-order step in z)")
    settle_s: float = param(2.0, "s", 0.0, 30.0, "hover before the scenario")
    ramp_s: float = param(4.0, "s", 0.5, 30.0, "scenario clock ramp; also the return time")
    land_s: float = param(4.0, "s", 1.0, 30.0, "landing (7th-order step in z)")
    max_duration_s: float = param(600.0, "s", 1.0, 3600.0, "longest scenario a fly may ask for")
    max_trajectory_bytes: int = param(262144, "B", 1024, 262144,
                                      "largest trajectory file cmd/fly accepts")
    check_samples_per_tick: int = param(10, "-", 1, 1000,
                                        "feasibility samples (10 ms of trajectory each) "
                                        "evaluated per tick before a trajectory flies: the "
                                        "check is spread over ticks, off the 2 ms budget")


@dataclass(frozen=True)
class DaemonConfig:
    daemon: DaemonSection = field(default_factory=DaemonSection)
    serial_imu: SerialImuSection = field(default_factory=SerialImuSection)
    serial_uc: SerialUcSection = field(default_factory=SerialUcSection)
    zenoh: ZenohSection = field(default_factory=ZenohSection)
    log: LogSection = field(default_factory=LogSection)
    rt: RtSection = field(default_factory=RtSection)
    failsafe: FailsafeSection = field(default_factory=FailsafeSection)
    mission: MissionSection = field(default_factory=MissionSection)
    source: str = "<defaults>"
    source_text: str = field(default="", compare=False, repr=False)  # the file as read (logged)

    def replace(self, **changes: Any) -> DaemonConfig:
        return dataclasses.replace(self, **changes)


_TOP = {"daemon": DaemonSection, "zenoh": ZenohSection, "log": LogSection, "rt": RtSection,
        "failsafe": FailsafeSection, "mission": MissionSection}
_SERIAL = {"imu": SerialImuSection, "uc": SerialUcSection}


def config_from_dict(d: dict, source: str = "<dict>") -> DaemonConfig:
    """DaemonConfig from nested tables; ParamError naming the key on anything refused."""
    if not isinstance(d, dict):
        raise ParamError(f"{source}: expected a table of sections")
    kw: dict[str, Any] = {}
    for name, table in d.items():
        if name == "serial":
            if not isinstance(table, dict):
                raise ParamError(f"{source}: [serial] must hold [serial.imu] and [serial.uc]")
            for link, sub in table.items():
                cls = _SERIAL.get(link)
                if cls is None:
                    raise ParamError(f"{source}: unknown section [serial.{link}] (known: "
                                     "serial.imu, serial.uc)")
                kw[f"serial_{link}"] = _section(cls, sub, source)
            continue
        cls = _TOP.get(name)  # type: ignore[assignment]  # one Section class or another
        if cls is None:
            raise ParamError(f"{source}: unknown section [{name}] (known: "
                             f"{', '.join([*_TOP, 'serial.imu', 'serial.uc'])})")
        kw[name] = _section(cls, table, source)
    return DaemonConfig(**kw, source=source)


def _section(cls: type[Section], table: Any, source: str) -> Any:
    try:
        return cls.from_dict(table)
    except ParamError as exc:
        raise ParamError(f"{source}: {exc}") from None


def load_config(path: str | Path) -> DaemonConfig:
    """Read and validate a config file; relative paths in it stay as written."""
    from holofc.params import read_toml

    data, text = read_toml(path)
    return dataclasses.replace(config_from_dict(data, source=str(path)), source_text=text)


def check_against_params(cfg: DaemonConfig, params: Params) -> None:
    """Relations between the site config and the parameters (checked at start-up)."""
    r = params.rates
    if not math.isclose(cfg.daemon.rate_hz, r.control_hz, rel_tol=1e-9):
        raise ParamError(f"daemon.rate_hz = {cfg.daemon.rate_hz} Hz must equal rates.control_hz "
                         f"= {r.control_hz} Hz of the parameters (the controller's step)")
    for name in ("spin_link_hz", "tilt_link_hz"):
        hz = getattr(r, name)
        if hz > r.control_hz:
            raise ParamError(f"rates.{name} = {hz} Hz is above rates.control_hz = "
                             f"{r.control_hz} Hz: commands are sent from the control tick")
    if cfg.daemon.telemetry_hz > r.control_hz / 2:
        raise ParamError(f"daemon.telemetry_hz = {cfg.daemon.telemetry_hz} Hz is above its "
                         f"maximum rates.control_hz / 2")


def _toml(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml(x) for x in v) + "]"
    return repr(v)


def config_to_toml(cfg: DaemonConfig) -> str:
    """The whole configuration as TOML with each key's unit, range and doc (operations.md)."""
    out = []
    for attr in ("daemon", "serial_imu", "serial_uc", "zenoh", "log", "rt", "failsafe",
                 "mission"):
        sec = getattr(cfg, attr)
        out.append(f"[{sec.SECTION}]")
        for f in dataclasses.fields(sec):
            m = f.metadata
            key = f"{sec.SECTION}.{f.name}"
            if m:
                rng = (" one of " + "|".join(m["choices"]) if m.get("choices") else
                       f" range [{m['lo']}, {m['hi']}]" if m.get("lo") is not None else "")
                out.append(f"# {m.get('doc', '')} [{m.get('unit', '')}]{rng}")
            elif key in LIST_DOCS:
                out.append(f"# {LIST_DOCS[key]}")
            out.append(f"{f.name} = {_toml(getattr(sec, f.name))}")
        out.append("")
    return "\n".join(out)
