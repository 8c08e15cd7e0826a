"""`holofc emulate`: the IMU board and the uC board on pseudo-terminals, physics in real time.

The flight daemon opens the two published pty paths with pyserial exactly as it
opens the real boards' adapters and reads mocap poses from Zenoh, so it runs
unchanged with no hardware (ARCHITECTURE.md, "one controller, three clocks").
Behind the ptys runs the same plant and the same sensor models as the offline
simulator (holofc.sim.plant.closed_loop.run_sim, realistic mode): Plant with the
servo (28) and the BL-Ctrl speed loop, the 18 ms tilt DelayLine, SensorSuite
for IMU readings (noise, 10/8-bit codes) and mocap noise. Only the clock
differs: a timerfd at 500 Hz with absolute deadlines (holofc.io.timer).

Per tick j (emulated time t = j * 2 ms, CLOCK_MONOTONIC start_ns + j * 2 ms), in
run_sim's order:
 1. IMU board (every 4 ms): sensors sampled from the plant at t, IMU_DATA (and
    IMU_STATUS every 100 ms) written to the IMU pty, after the fault injector;
 2. mocap (200 Hz, RateSampler as run_sim): pose with Vicon noise published on
    holofc/<vehicle>/mocap/pose, t_ns = the monotonic time the pose is true for;
 3. uC board: the bytes the host wrote since the last tick go through the
    firmware's state machine (holofc.sim.world.emu_boards.UcBoard); BL-Ctrl setpoints
    (written at 250 Hz, zeros at once when leaving ARMED) go to the motor loop,
    TILT_CMD angles through the DelayLine to the servo input;
 4. truth at 50 Hz, status at 1 Hz on Zenoh;
 5. plant.step(2 ms).
A late wake-up (the timerfd's expiration count > 1) runs one such step per
elapsed period, so emulated time keeps tracking wall time; the host's bytes
are applied at the last of them, dated by the board's ms clock at the wake-up
(as the firmware judges its timeout before bytes that waited in a buffer).
Reference: docs/emulator.md.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import os
import signal
import struct
import sys
import time
import traceback
from collections import deque
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, NamedTuple, cast

import numpy as np

from holofc.model.actuators import RateSampler
from holofc.params import Params
from holofc.protocol import mocap
from holofc.protocol.messages import UcState
from holofc.sim.world.emu_boards import ImuBoard, UcBoard
from holofc.sim.world.emu_faults import (
    FaultInjector,
    FaultPlan,
    parse_time,
)
from holofc.sim.world.emu_pty import PortError, PtyPort
from holofc.sim.world.fw_build import FirmwareUnavailableError
from holofc.sim.world.fw_world import BOARDS, FW_CMD_TIMEOUT_MS, FirmwareWorld, make_world
from holofc.sim.world.world import IMU_BOOT_MS, IMU_WDT_MS, EmulatedWorld  # noqa: F401

if TYPE_CHECKING:
    from holofc.io.timer import PeriodicTimer

__all__ = ["EmulatorConfig", "EmulatedBoards", "EmulatorError", "Truth", "TRUTH_FORMAT",
           "decode_truth", "encode_truth", "truth_key", "status_key", "cmd_emulate"]

TICK_HZ = 500.0
TRUTH_HZ = 50.0
STATUS_HZ = 1.0
# ADXRS610 full scale (datasheet: +-300 deg/s); inside the 10-bit ADC's range, so the
# emulated board clips here (docs/protocol.md, "Scales").
IMU_READ_EVERY = 10      # ticks between looks at the IMU pty (nobody should write to it)
MAX_CATCHUP_TICKS = 500  # a stall longer than 1 s jumps emulated time (counted)
COST_RING = 1 << 16      # tick costs kept for the percentiles (131 s at 500 Hz)
DEFAULT_ZENOH_CONNECT = "tcp/127.0.0.1:7447"  # the daemon's default listen endpoint
RT_LOOP_PRIORITY = 45    # below the daemon's 50: the daemon is what is under test
RT_ZENOH_PRIORITY = 30   # below the daemon's Zenoh threads (40)

# Truth sample (little-endian, 192 bytes): version u8 = 1, uc_state u8, flags u8 (bit 0
# on ground, bit 1 plant diverged), reserved u8, seq u32, t_ns i64 (CLOCK_MONOTONIC of the
# instant the state is true for), t_emu_s f64, p_W[3], v_W[3], q_WB[4] (w x y z),
# omega_B[3], alpha_rad[4], wbar_rad_s[4] (signed) as f64.
TRUTH_FORMAT = struct.Struct("<BBBBIqd3d3d4d3d4d4d")
TRUTH_VERSION = 1


class EmulatorError(RuntimeError):
    """The emulator cannot start (message says why)."""


def truth_key(vehicle: str) -> str:
    """holofc/<vehicle>/emulator/truth (docs/zenoh_api.md)."""
    from holofc.io.zenoh_session import keys

    return f"{keys(vehicle).root}/emulator/truth"


def status_key(vehicle: str) -> str:
    """holofc/<vehicle>/emulator/status (docs/zenoh_api.md)."""
    from holofc.io.zenoh_session import keys

    return f"{keys(vehicle).root}/emulator/status"


class Truth(NamedTuple):
    """One true-state sample of the emulated vehicle (not what the sensors report)."""

    seq: int
    t_ns: int
    t_emu_s: float
    uc_state: UcState
    on_ground: bool
    diverged: bool
    p_W: tuple[float, float, float]
    v_W: tuple[float, float, float]
    q_WB: tuple[float, float, float, float]
    omega_B: tuple[float, float, float]
    alpha_rad: tuple[float, float, float, float]
    wbar_rad_s: tuple[float, float, float, float]


def encode_truth(seq: int, t_ns: int, t_emu_s: float, uc_state: int, on_ground: bool,
                 diverged: bool, y) -> bytes:
    """Truth payload from the plant's state vector y (holofc.sim.plant.plant.IDX order)."""
    flags = (1 if on_ground else 0) | (2 if diverged else 0)
    return TRUTH_FORMAT.pack(TRUTH_VERSION, int(uc_state), flags, 0, seq & 0xFFFFFFFF, t_ns,
                             t_emu_s, *y[0:21])


def decode_truth(data: bytes | bytearray | memoryview) -> Truth:
    """Truth from a payload of holofc/<vehicle>/emulator/truth; ValueError if malformed."""
    if len(data) != TRUTH_FORMAT.size:
        raise ValueError(f"truth sample is {len(data)} bytes, expected {TRUTH_FORMAT.size}")
    v = TRUTH_FORMAT.unpack(data)
    if v[0] != TRUTH_VERSION:
        raise ValueError(f"truth sample version {v[0]}, this reader speaks {TRUTH_VERSION}")
    if v[1] > max(UcState):
        raise ValueError(f"truth sample uc_state {v[1]} unknown")
    return Truth(seq=v[4], t_ns=v[5], t_emu_s=v[6], uc_state=UcState(v[1]),
                 on_ground=bool(v[2] & 1), diverged=bool(v[2] & 2), p_W=v[7:10],
                 v_W=v[10:13], q_WB=v[13:17], omega_B=v[17:20], alpha_rad=v[20:24],
                 wbar_rad_s=v[24:28])


@dataclass(frozen=True)
class EmulatorConfig:
    """Everything the emulator needs besides the physical parameters."""

    imu_port: str
    uc_port: str
    vehicle: str = "holo1"
    zenoh_connect: tuple[str, ...] = ()
    zenoh_listen: tuple[str, ...] = ()
    zenoh_config: str | None = None
    seed: int = 0
    start_p_W: tuple[float, float, float] = (0.0, 0.0, 0.0)
    duration_s: float | None = None   # emulated seconds; None: until close()
    sensor_noise: bool = True
    rt: bool = False
    faults: FaultPlan = field(default_factory=FaultPlan)
    ground_z_m: float = 0.0
    # The uC board's 4 ms BL-Ctrl write grid relative to the IMU board's 4 ms sample grid
    # (ms, 0-3): the two boards boot independently, so on the vehicle this is arbitrary.
    # With 0 both grids coincide and a SPIN_CMD sent after an IMU_DATA waits a full period.
    uc_phase_ms: int = 0
    # The uC board's command timeout (firmware: UC_CMD_TIMEOUT_MS = 100). A stall of the
    # machine that runs the emulator stops the daemon too, and the board, catching up,
    # times out as it would for a host stalled that long; a machine known to stall longer
    # than 100 ms widens it (with the daemon's failsafe.uc_timeout_s) to test the rest.
    uc_cmd_timeout_ms: int = UcBoard.CMD_TIMEOUT_MS
    # the vehicle's departure from the nominal model (holofc.sim.plant.realism: a profile name or
    # a TOML path; None: "datasheet"); its mocap latency and jitter delay the poses
    realism: str | None = None
    # behind the ptys: "python" (the boards' C logic through ctypes, bytes at each 2 ms
    # tick) or "firmware" (both AVR ELFs in simavr, its cycle clock on the emulator's
    # time: holofc.sim.world.fw_world)
    boards: str = "python"

    def __post_init__(self) -> None:
        from holofc.io.zenoh_session import keys

        keys(self.vehicle)  # ValueError naming the vehicle if it cannot be a key chunk
        if self.boards not in BOARDS:
            raise ValueError(f"boards = {self.boards!r}: one of {', '.join(BOARDS)}")
        if self.boards == "firmware" and self.uc_cmd_timeout_ms != FW_CMD_TIMEOUT_MS:
            raise ValueError(f"uc_cmd_timeout_ms = {self.uc_cmd_timeout_ms}: the firmware's "
                             f"command timeout is {FW_CMD_TIMEOUT_MS} ms (UC_CMD_TIMEOUT_MS, "
                             "compiled into the ELF); only the python boards can widen it")
        if len(self.start_p_W) != 3 or not all(math.isfinite(v) for v in self.start_p_W):
            raise ValueError(f"start_p_W = {self.start_p_W!r}: need 3 finite numbers (m)")
        if self.start_p_W[2] < self.ground_z_m:
            raise ValueError(f"start_p_W z = {self.start_p_W[2]:g} m is below the ground "
                             f"(z = {self.ground_z_m:g} m)")
        if self.duration_s is not None and not (0.0 < self.duration_s <= 1e6):
            raise ValueError(f"duration_s = {self.duration_s!r}: must be in (0, 1e6] s")
        if not (isinstance(self.uc_phase_ms, int) and 0 <= self.uc_phase_ms < 4):
            raise ValueError(f"uc_phase_ms = {self.uc_phase_ms!r}: must be an integer in [0, 3]")
        if not (isinstance(self.uc_cmd_timeout_ms, int) and 20 <= self.uc_cmd_timeout_ms <= 1000):
            raise ValueError(f"uc_cmd_timeout_ms = {self.uc_cmd_timeout_ms!r}: must be an "
                             f"integer in [20, 1000] ms")
        if not 0 <= self.seed < 2 ** 32:
            raise ValueError(f"seed = {self.seed}: must be in [0, 2**32)")
        if os.path.abspath(self.imu_port) == os.path.abspath(self.uc_port):
            raise ValueError("imu_port and uc_port must be different paths")
        if self.realism is not None:
            from holofc.sim.plant.realism import load_realism

            load_realism(self.realism)  # ParamError (a ValueError) naming the profile or field
        object.__setattr__(self, "zenoh_connect", tuple(self.zenoh_connect))
        object.__setattr__(self, "zenoh_listen", tuple(self.zenoh_listen))


def _percentiles_us(ns: np.ndarray) -> dict:
    if ns.size == 0:
        return {"p50": None, "p99": None, "max": None, "mean": None, "n": 0}
    us = ns / 1e3
    return {"p50": float(np.percentile(us, 50)), "p99": float(np.percentile(us, 99)),
            "max": float(us.max()), "mean": float(us.mean()), "n": int(us.size)}


class EmulatedBoards:
    """Both boards, the plant and the mocap publisher, on one asyncio loop.

    Use inside a running loop:
        emu = EmulatedBoards(params, EmulatorConfig(imu_port=..., uc_port=...))
        emu.start()           # ptys published, Zenoh open, timer armed
        await emu.run()       # until config.duration_s (emulated) or emu.stop()
        emu.close()           # symlinks removed, Zenoh closed; emu.summary() stays valid
    session: a Zenoh session to publish on (not closed here); None opens one from config.
    """

    def __init__(self, params: Params, config: EmulatorConfig, *, session=None):
        self.params = params
        self.config = config
        # the vehicle and the boards: holofc.sim.world.world, or the firmware in simavr
        # (holofc.sim.world.fw_world; FirmwareUnavailableError without its toolchain); lockstep
        # steps the same worlds
        self.world = make_world(config.boards, params, seed=config.seed,
                                start_p_W=config.start_p_W, ground_z_m=config.ground_z_m,
                                sensor_noise=config.sensor_noise, faults=config.faults,
                                uc_phase_ms=config.uc_phase_ms,
                                uc_cmd_timeout_ms=config.uc_cmd_timeout_ms,
                                realism=config.realism)
        self._fw = isinstance(self.world, FirmwareWorld)
        self._uc_watched = False     # the uC pty's fd is in the loop (firmware world)
        self._loop: asyncio.AbstractEventLoop | None = None
        self.uc_reads_early = 0      # host bytes taken between ticks (firmware world)
        # the mocap system's own latency (realism), in whole steps: poses wait here
        rm = self.world.realism.mocap
        self._mocap_lat_ns, self._mocap_jit_ns = (round(rm.latency_s * 1e9),
                                                  round(rm.jitter_s * 1e9))
        self._mocap_rng = np.random.default_rng([config.seed, 3])
        self._mocap_q: deque = deque()
        # the python IMU board's own path (EmulatedWorld.imu_path_ns, issue 20): its frames
        # go onto the pty at the first tick at or after that long past their sample (the
        # next tick: 2 ms for the 1.65 ms path)
        self._imu_q: deque = deque()
        self.tick_hz = TICK_HZ
        self.period_ns = round(1e9 / TICK_HZ)
        self.dt_s = self.period_ns / 1e9
        self.truth_s = RateSampler(TRUTH_HZ)
        self.status_s = RateSampler(STATUS_HZ, phase_s=1.0 / STATUS_HZ)  # t = 0: in start()
        self.imu_port = PtyPort(config.imu_port, "imu")
        self.uc_port = PtyPort(config.uc_port, "uc")
        self._session = session
        self._own_session = session is None
        self._pubs: list = []
        self._pub_mocap = self._pub_truth = self._pub_status = None
        self.timer: PeriodicTimer | None = None
        self.start_ns = 0
        self._next_j = 0
        self._t_emu_s = 0.0
        self._truth_seq = 0
        self._costs = np.zeros(COST_RING, dtype=np.int64)
        self._n_costs = 0
        self._plant_ns = 0
        self._plant_steps = 0
        self.finished = asyncio.Event()
        self._closed = False
        self._t_wall0 = 0.0
        self.rt_results: list = []
        self._diverged_told = False
        # counters of the transport (the world counts what the boards emit)
        self.imu_frames_written = 0
        self.imu_stray_bytes = 0       # the host wrote to the IMU link (it never should)
        self.truth_published = 0
        self.status_published = 0
        self.uc_status_written = 0
        self.late_wakeups = 0
        self.skipped_ticks = 0
        self.tick_errors = 0
        self.last_tick_error = ""
        self.zenoh_errors = 0

    # the world's parts, for tests and reports
    plant = property(lambda self: self.world.plant)
    sensors = property(lambda self: self.world.sensors)
    faults = property(lambda self: self.world.faults)
    uc = property(lambda self: self.world.uc)
    imu = property(lambda self: self.world.imu)
    diverged = property(lambda self: self.world.diverged)
    imu_data_emitted = property(lambda self: self.world.imu_data_emitted)
    mocap_published = property(lambda self: self.world.mocap_published)
    sensor_errors = property(lambda self: self.world.sensor_errors)
    mocap_errors = property(lambda self: self.world.mocap_errors)

    # -- life cycle ------------------------------------------------------------------------
    def start(self, freeze_gc: bool = False) -> None:
        """Publish the ptys, open Zenoh, arm the timer. Call from inside the running loop.

        freeze_gc: collect and gc.freeze() the start-up objects just before the timer is
        armed (the CLI does): the collection takes ~28 ms, which the first tick would
        otherwise wait, and it would then be the run's worst lateness."""
        if self.timer is not None:
            raise RuntimeError("EmulatedBoards already started")
        from holofc.io.timer import PeriodicTimer

        loop = asyncio.get_running_loop()
        self._loop = loop
        try:
            self.imu_port.open()
            self.uc_port.open()
            self._open_zenoh()
        except (PortError, OSError, ValueError) as exc:
            self.close()
            raise EmulatorError(str(exc)) from exc
        except Exception as exc:  # zenoh.ZError (bad endpoint, config) is not an OSError
            self.close()
            raise EmulatorError(f"Zenoh: {exc}") from exc
        if self.config.rt:
            from holofc.io.rt import set_fifo_priority

            self.rt_results.append(set_fifo_priority(RT_LOOP_PRIORITY))
        self._warm_up()
        if freeze_gc:
            from holofc.io.rt import freeze_gc as _freeze

            self.rt_results.append(_freeze())
        self.timer = PeriodicTimer(self.dt_s, self._on_tick, loop=loop)
        self.timer.start()
        self.start_ns = self.timer.start_ns
        self.world.mocap_clock_ns = self.start_ns  # poses stamped on CLOCK_MONOTONIC
        self._publish_status(0.0, self.start_ns)  # "up"; the periodic ones follow from 1 s
        self._t_wall0 = time.monotonic()

    def _open_zenoh(self) -> None:
        import zenoh

        from holofc.io.zenoh_session import keys, make_config, open_session

        c = self.config
        if self._session is None:
            connect = list(c.zenoh_connect)
            listen = list(c.zenoh_listen)
            if c.zenoh_config is not None:
                conf = make_config(mode=None, scouting=None, listen=listen or None,
                                   connect=connect or None, config_file=c.zenoh_config)
            else:
                if not connect and not listen:
                    connect = [DEFAULT_ZENOH_CONNECT]
                conf = make_config(listen=listen or None, connect=connect or None)
            if c.rt:
                from holofc.io.rt import set_fifo_priority

                # Zenoh's threads, created by open, inherit this priority
                self.rt_results.append(set_fifo_priority(RT_ZENOH_PRIORITY))
            self._session = open_session(conf)
            self._own_session = True
        k = keys(c.vehicle)
        drop = zenoh.CongestionControl.DROP  # never block the tick on a slow subscriber
        self._pub_mocap = self._session.declare_publisher(k.mocap_pose, congestion_control=drop,
                                                          express=True)
        self._pub_truth = self._session.declare_publisher(truth_key(c.vehicle),
                                                          congestion_control=drop)
        self._pub_status = self._session.declare_publisher(status_key(c.vehicle),
                                                           congestion_control=drop)
        self._pubs = [self._pub_mocap, self._pub_truth, self._pub_status]

    def stop(self) -> None:
        """Ask run() to return (e.g. from a signal handler)."""
        self.finished.set()

    async def run(self) -> None:
        """Wait until duration_s of emulated time has passed or stop() is called."""
        await self.finished.wait()

    def close(self) -> None:
        """Stop the timer, remove the symlinks, close Zenoh (if ours). Idempotent."""
        if self._closed:
            return
        self._closed = True
        self._t_wall_end = time.monotonic()
        if self.timer is not None:
            self.timer.close()
        if self._uc_watched:
            self._unwatch_uc()
        self.imu_port.close()
        self.uc_port.close()
        for pub in self._pubs:
            try:
                pub.undeclare()
            except Exception:  # session already closed: nothing left to release
                pass
        self._pubs = []
        if self._own_session and self._session is not None:
            self._session.close()
        self._session = None
        self.finished.set()
        if isinstance(self.world, FirmwareWorld):
            self._fw_counters = self.world.counters()   # summary() after simavr is gone
            self.world.close()

    # -- the tick --------------------------------------------------------------------------
    def _on_tick(self, tick_index: int, expirations: int, wake_ns: int) -> None:
        t0 = time.perf_counter_ns()
        try:
            if expirations > 1:
                self.late_wakeups += 1
            first, last = self._next_j, tick_index
            if last - first + 1 > MAX_CATCHUP_TICKS:
                self.skipped_ticks += last - first + 1 - MAX_CATCHUP_TICKS
                first = last - MAX_CATCHUP_TICKS + 1
            rx = self.uc_port.read()
            if tick_index % IMU_READ_EVERY == 0:
                stray = self.imu_port.read()  # tells whether a reader is attached
                if stray:
                    self.imu_stray_bytes += len(stray)
            # (corrupt_rate acts on rx inside the world, as in lockstep: not here again)
            for j in range(first, last):
                self._step(j, b"")
            # The uC board reads the bytes at the wake-up, on its ms clock (hal_millis),
            # not at the deadline before it: a late wake must not date a command early.
            self._step(last, rx, (wake_ns - self.start_ns) // 1_000_000)
            self._next_j = last + 1
        except Exception as exc:  # a bug must not kill the boards: counted, shown once
            self.tick_errors += 1
            self.last_tick_error = f"{type(exc).__name__}: {exc}"
            if self.tick_errors == 1:
                traceback.print_exc(file=sys.stderr)
            self._next_j = tick_index + 1
        self._costs[self._n_costs & (COST_RING - 1)] = time.perf_counter_ns() - t0
        self._n_costs += 1

    def _step(self, j: int, rx: bytes, board_ms: int | None = None) -> None:
        if self._fw:
            self._step_firmware(j, rx, board_ms)
            return
        t = j * self.dt_s
        self._t_emu_s = t
        mono_ns = self.start_ns + j * self.period_ns
        w = self.world
        imu_bytes, pose = w.sense(j)                 # 1. IMU board, 2. mocap
        if w.imu_path_ns:
            if imu_bytes:
                self._imu_q.append((mono_ns + w.imu_path_ns, imu_bytes, w.imu_frames_out))
            iq = self._imu_q
            while iq and iq[0][0] <= mono_ns:
                _, data, n_out = iq.popleft()
                if self.imu_port.write(data):
                    self.imu_frames_written = n_out
        elif imu_bytes and self.imu_port.write(imu_bytes):
            self.imu_frames_written = w.imu_frames_out
        if pose is not None:
            if self._mocap_lat_ns or self._mocap_jit_ns:
                jit = int(self._mocap_rng.integers(0, self._mocap_jit_ns + 1))
                self._mocap_q.append((mono_ns + self._mocap_lat_ns + jit, pose))
            else:
                self._put(self._pub_mocap, pose)
        q = self._mocap_q
        while q and q[0][0] <= mono_ns:
            self._put(self._pub_mocap, q.popleft()[1])
        if self.truth_s.due(t):                      # 4. ground truth for demos and tests
            self._publish_truth(t, mono_ns)
        if self.status_s.due(t):
            self._publish_status(t, mono_ns)
        p0 = time.perf_counter_ns()
        tx = w.actuate(j, rx, board_ms)              # 3. uC board, 5. physics
        self._plant_ns += time.perf_counter_ns() - p0
        self._plant_steps += 1
        if tx and self.uc_port.write(tx):
            self.uc_status_written = w.uc_status_out
        if w.diverged and not self._diverged_told:
            self._diverged_told = True
            print(f"holofc emulate: plant state not finite at t = {w.diverged_t_s:.3f} s; "
                  "physics stopped, IMU silent, mocap invalid", file=sys.stderr)
        if (self.config.duration_s is not None and t + self.dt_s >= self.config.duration_s
                and not self.finished.is_set()):
            self.finished.set()

    # -- the firmware: simavr runs to the wall clock, the host's bytes enter at their time ---
    def _step_firmware(self, j: int, rx: bytes, board_ms: int | None) -> None:
        """Tick j of the firmware world: both boards and the plant to t_j (never ahead of
        the wall clock), what they sent by then onto the ptys, the pose true for t_j; bytes
        the host wrote that no read callback took (_on_uc_readable) enter the uC board's
        line now (board_ms: the wake-up's, as the python board dates them)."""
        t = j * self.dt_s
        self._t_emu_s = t
        mono_ns = self.start_ns + j * self.period_ns
        w = cast(FirmwareWorld, self.world)   # the firmware's step (self._fw)
        p0 = time.perf_counter_ns()
        imu_chunks, pose = w.sense_timed(j)
        t_rx = j * self.period_ns if board_ms is None else max(j * self.period_ns,
                                                               board_ms * 1_000_000)
        more_imu, uc_chunks = w.run_boards(j * self.period_ns, [(t_rx, rx)] if rx else [])
        self._plant_ns += time.perf_counter_ns() - p0
        self._plant_steps += 1
        self._write_chunks(imu_chunks + more_imu, uc_chunks)
        if pose is not None:
            self._put(self._pub_mocap, pose)
        if self.truth_s.due(t):
            self._publish_truth(t, mono_ns)
        if self.status_s.due(t):
            self._publish_status(t, mono_ns)
        if w.diverged and not self._diverged_told:
            self._diverged_told = True
            print(f"holofc emulate: plant state not finite at t = {w.diverged_t_s:.3f} s; "
                  "physics stopped", file=sys.stderr)
        if (self.config.duration_s is not None and t >= self.config.duration_s
                and not self.finished.is_set()):
            self.finished.set()
        if self._loop is not None and not self._uc_watched and self.uc_port.reader_attached:
            # a daemon has the uC port open: take its bytes as they come, not at the tick
            self._loop.add_reader(self.uc_port.master_fd, self._on_uc_readable)
            self._uc_watched = True

    def _on_uc_readable(self) -> None:
        """The host wrote to the uC board: the boards run to now (emulated: the monotonic
        clock since start) and the bytes enter the line at that time, as a UART would take
        them; what the boards sent meanwhile goes out at once."""
        try:
            rx = self.uc_port.read()
            if not rx:
                if not self.uc_port.reader_attached:   # the daemon closed the port
                    self._unwatch_uc()
                return
            # never past the next tick not yet run: after a stall its catch-up steps the
            # boards, the plant and the poses through the stall in order
            t_ns = min(time.monotonic_ns() - self.start_ns, self._next_j * self.period_ns)
            self.uc_reads_early += 1
            # (watched in the firmware world only: _step_firmware)
            fw = cast(FirmwareWorld, self.world)
            imu_chunks, uc_chunks = fw.run_boards(t_ns, [(t_ns, rx)])
            self._write_chunks(imu_chunks, uc_chunks)
        except Exception as exc:  # as in the tick: counted, shown once, the loop goes on
            self.tick_errors += 1
            self.last_tick_error = f"{type(exc).__name__}: {exc}"
            if self.tick_errors == 1:
                traceback.print_exc(file=sys.stderr)

    def _unwatch_uc(self) -> None:
        if self._uc_watched:
            assert self._loop is not None   # watched from the loop's tick (_step_firmware)
            self._loop.remove_reader(self.uc_port.master_fd)
            self._uc_watched = False

    def _write_chunks(self, imu_chunks, uc_chunks) -> None:
        w = self.world
        if imu_chunks and self.imu_port.write(b"".join(d for _, d in imu_chunks)):
            self.imu_frames_written = w.imu_frames_out
        if uc_chunks and self.uc_port.write(b"".join(d for _, d in uc_chunks)):
            self.uc_status_written = w.uc_status_out

    def _warm_up(self) -> None:
        """Run the tick's code paths once on a scratch copy of the world before the timer
        starts. Without it the first ticks pay for first calls (measured: 15 ms, then
        3.7 ms). A copy, so that the plant and the noise streams are left as they were.
        """
        import copy

        from holofc.protocol.framing import Encoder, Link
        from holofc.protocol.messages import Arm, SpinCmd, TiltCmd

        if isinstance(self.world, FirmwareWorld):
            # simavr's state cannot be copied: the plant, sensors and codecs warm up on a
            # scratch EmulatedWorld (the same Python code paths); the C needs no warm-up
            w = EmulatedWorld(self.params, seed=self.config.seed,
                              start_p_W=self.config.start_p_W,
                              ground_z_m=self.config.ground_z_m)
        else:
            w = copy.deepcopy(self.world)
        enc = Encoder(Link.HOST_TO_UC)
        rx = (enc.encode(Arm()) + enc.encode(SpinCmd((1, 1, 1, 1)))
              + enc.encode(TiltCmd((512, 512, 512, 512))))
        for j in range(3):
            w.sense(j)
            w.actuate(j, rx if j == 0 else b"")
        encode_truth(0, 0, 0.0, w.uc.state, True, False, w.plant.y.tolist())
        FaultInjector(FaultPlan(corrupt_rate=0.5), np.random.default_rng(0)).corrupt(bytes(21))
        # (no read of the ports here: the bytes a fast daemon already wrote belong to tick 0)

    def _publish_truth(self, t: float, mono_ns: int) -> None:
        y = self.plant.y.tolist()
        payload = encode_truth(self._truth_seq, mono_ns, t, self.uc.state, self.plant.on_ground,
                               self.diverged, y)
        self._put(self._pub_truth, payload)
        self._truth_seq += 1
        self.truth_published += 1

    def _publish_status(self, t: float, mono_ns: int) -> None:
        self._put(self._pub_status, json.dumps(self.status(t, mono_ns)).encode())
        self.status_published += 1

    def _put(self, pub, payload: bytes) -> None:
        if pub is None:
            return
        try:
            pub.put(payload)
        except Exception:  # zenoh.ZError while the session shuts down: counted
            self.zenoh_errors += 1

    # -- reports ---------------------------------------------------------------------------
    def status(self, t_emu_s: float | None = None, t_ns: int | None = None) -> dict:
        """The 1 Hz status (also published on holofc/<vehicle>/emulator/status)."""
        pl = self.plant
        return {
            "version": 1, "vehicle": self.config.vehicle,
            "t_ns": time.monotonic_ns() if t_ns is None else t_ns,
            "t_emu_s": self._t_emu_s if t_emu_s is None else t_emu_s,
            "start_ns": self.start_ns,
            "uc_state": self.uc.state.name,
            "p_W": pl.p_W.tolist(), "q_WB": pl.q_WB.tolist(), "on_ground": bool(pl.on_ground),
            "diverged": self.diverged,
            "readers": {"imu": self.imu_port.reader_attached,
                        "uc": self.uc_port.reader_attached},
            "imu_data_emitted": self.imu_data_emitted, "mocap_published": self.mocap_published,
            "uc_rx_ok": self.uc.decoder.counters.ok,
            "missed_ticks": self.timer.missed_ticks if self.timer else 0,
            "tick_errors": self.tick_errors,
            "faults": self.faults.counters.as_dict(),
        }

    def tick_costs_ns(self) -> np.ndarray:
        n = min(self._n_costs, COST_RING)
        return self._costs[:n].copy()

    def summary(self) -> dict:
        """Everything counted, for --status-json and tests."""
        pl = self.plant
        tm = self.timer
        end = getattr(self, "_t_wall_end", None) or time.monotonic()
        emu_s = self._next_j * self.dt_s
        return {
            "vehicle": self.config.vehicle,
            "emulated_s": emu_s,
            "wall_s": end - self._t_wall0 if self._t_wall0 else 0.0,
            "ticks": {
                "rate_hz": self.tick_hz,
                "wakeups": tm.wakeups if tm else 0,
                "missed": tm.missed_ticks if tm else 0,   # deadlines passed without a wake-up
                "late_wakeups": self.late_wakeups,        # wake-ups that served > 1 deadline
                "skipped": self.skipped_ticks,            # periods not emulated (stall > 1 s)
                "max_lateness_us": tm.max_lateness_ns / 1e3 if tm else 0.0,
                "cost_us": _percentiles_us(self.tick_costs_ns()),
                "plant_step_us_mean": (self._plant_ns / self._plant_steps / 1e3
                                       if self._plant_steps else None),
                "errors": self.tick_errors, "last_error": self.last_tick_error,
            },
            "imu": {
                "data_emitted": self.imu_data_emitted,
                "status_emitted": self.world.imu_status_emitted,
                "frames_written": self.imu_frames_written,
                "data_rate_hz": self.imu_data_emitted / emu_s if emu_s > 0 else None,
                "missed_in_reset": self.world.imu_frames_missed_in_reset,
                "board_late_ticks": self.imu.late_ticks, "sensor_errors": self.sensor_errors,
                "stray_bytes_from_host": self.imu_stray_bytes,
                "port": self.imu_port.counters(),
            },
            "uc": {
                "state": self.uc.state.name, "state_changes": self.uc.state_changes,
                "timeouts": self.uc.timeouts, "last_rx_seq": self.uc.last_rx_seq,
                "status_emitted": self.uc.tx_frames, "status_written": self.uc_status_written,
                "decoder": self.uc.decoder.counters.as_dict(),
                "port": self.uc_port.counters(),
            },
            "mocap": {"published": self.mocap_published, "errors": self.mocap_errors,
                      "key": mocap.key(self.config.vehicle)},
            "truth": {"published": self.truth_published, "key": truth_key(self.config.vehicle)},
            "status": {"published": self.status_published,
                       "key": status_key(self.config.vehicle)},
            "zenoh_errors": self.zenoh_errors,
            "faults": {"plan": self.faults.plan.as_dict(),
                       "injected": self.faults.counters.as_dict()},
            "plant": {"p_W": pl.p_W.tolist(), "v_W": pl.v_W.tolist(), "q_WB": pl.q_WB.tolist(),
                      "omega_B": pl.omega_B.tolist(), "alpha_rad": pl.alpha.tolist(),
                      "wbar_rad_s": pl.wbar.tolist(), "on_ground": bool(pl.on_ground),
                      "diverged": self.diverged},
            "rt": [str(r) for r in self.rt_results],
            "boards": self.config.boards,
            **({"firmware": dict(self._firmware_summary(), uc_reads_early=self.uc_reads_early)}
               if isinstance(self.world, FirmwareWorld) else {}),
        }

    def _firmware_summary(self) -> dict:
        """The firmware world's own counters: UC_STATUS / IMU_STATUS as the boards
        reported them, resets, simavr's (loop maxima, bus, BL-Ctrl transfers)."""
        c = getattr(self, "_fw_counters", None) or self.world.counters()
        return {k: c[k] for k in ("uc_board", "imu_board", "board_resets", "simavr",
                                  "uc_rx_bytes")}


# -- command line ----------------------------------------------------------------------------
def _arg(parse, *extra):
    def wrapped(text: str):
        try:
            return parse(text, *extra)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(str(exc)) from None
    return wrapped


def _parse_start_p(text: str, what: str = "--start-p") -> tuple[float, float, float]:
    parts = text.split(",")
    if len(parts) != 3:
        raise ValueError(f"{what}: {text!r} is not of the form X,Y,Z (metres)")
    out = []
    for p in parts:
        try:
            v = float(p)
        except ValueError:
            raise ValueError(f"{what}: {p.strip()!r} is not a number") from None
        if not math.isfinite(v):
            raise ValueError(f"{what}: {p.strip()!r} is not finite")
        out.append(v)
    return out[0], out[1], out[2]


def _parse_duration(text: str, what: str = "--duration") -> float:
    d = parse_time(text, what)
    if d <= 0.0:
        raise ValueError(f"{what}: {d:g} s must be > 0")
    return d


def _parse_seed(text: str, what: str = "--seed") -> int:
    try:
        v = int(text)
    except ValueError:
        raise ValueError(f"{what}: {text!r} is not an integer") from None
    if not 0 <= v < 2 ** 32:
        raise ValueError(f"{what}: {v} is outside [0, 2**32 - 1]")
    return v


def _parse_vehicle(text: str, what: str = "--vehicle") -> str:
    from holofc.io.zenoh_session import keys

    keys(text)  # ValueError with the reason
    return text


def config_from_args(args) -> EmulatorConfig:
    plan = FaultPlan(corrupt_rate=args.corrupt_rate, drop_rate=args.drop_rate,
                     garbage_bursts=tuple(args.garbage_burst), stalls=tuple(args.stall),
                     imu_resets=tuple(args.imu_reset),
                     mocap_dropouts=tuple(args.mocap_dropout),
                     stuck_servos=tuple(args.stuck_servo),
                     rc_kills=tuple(args.rc_kill), battery_drops=tuple(args.battery_drop))
    return EmulatorConfig(imu_port=args.imu_port, uc_port=args.uc_port, vehicle=args.vehicle,
                          zenoh_connect=tuple(args.zenoh_connect),
                          zenoh_listen=tuple(args.zenoh_listen), zenoh_config=args.zenoh_config,
                          seed=args.seed, start_p_W=tuple(args.start_p),
                          duration_s=args.duration, sensor_noise=not args.no_noise, rt=args.rt,
                          faults=plan, uc_phase_ms=args.uc_phase_ms,
                          uc_cmd_timeout_ms=args.uc_timeout_ms, realism=args.realism,
                          boards=args.boards)


async def _run_cli(params: Params, cfg: EmulatorConfig, status_json: bool) -> int:
    from holofc.io.rt import lock_memory

    loop = asyncio.get_running_loop()
    rt_pre = [lock_memory()] if cfg.rt else []  # before the ptys and Zenoh exist
    try:
        emu = EmulatedBoards(params, cfg)
    except FirmwareUnavailableError as exc:
        print(f"holofc emulate: --boards firmware: {exc}", file=sys.stderr)
        return 1
    emu.rt_results.extend(rt_pre)
    try:
        emu.start(freeze_gc=True)  # start-up objects are never scanned again
    except EmulatorError as exc:
        print(f"holofc emulate: {exc}", file=sys.stderr)
        return 1
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, emu.stop)
    if cfg.boards == "firmware":
        print("holofc emulate: the boards are the firmware: both AVR ELFs in simavr "
              "(firmware/build/avr), its clock on the emulator's", file=sys.stderr)
    print(f"holofc emulate: IMU board {cfg.imu_port} -> {emu.imu_port.slave_path}, uC board "
          f"{cfg.uc_port} -> {emu.uc_port.slave_path}; mocap on {mocap.key(cfg.vehicle)}, "
          f"truth on {truth_key(cfg.vehicle)}", file=sys.stderr, flush=True)
    for r in emu.rt_results:
        print(f"holofc emulate: {r}", file=sys.stderr)
    try:
        await emu.run()
    finally:
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.remove_signal_handler(sig)
        emu.close()
    s = emu.summary()
    if status_json:
        print(json.dumps(s), flush=True)
    c = s["ticks"]["cost_us"]
    print(f"holofc emulate: {s['emulated_s']:.2f} s emulated, {s['imu']['data_emitted']} "
          f"IMU_DATA, {s['mocap']['published']} poses, uC {s['uc']['state']}, tick "
          f"p50 {c['p50'] or 0:.0f} us p99 {c['p99'] or 0:.0f} us, "
          f"missed ticks {s['ticks']['missed']}", file=sys.stderr)
    return 0 if s["ticks"]["errors"] == 0 else 4


def cmd_emulate(args, params: Params) -> int:
    try:
        cfg = config_from_args(args)
    except ValueError as exc:
        raise SystemExit(f"holofc emulate: {exc}") from None
    if params.rates.imu_hz != 1000.0 / ImuBoard.PERIOD_MS:
        print(f"holofc emulate: note: params rates.imu_hz = {params.rates.imu_hz:g} Hz, the "
              f"emulated IMU board sends at {1000 / ImuBoard.PERIOD_MS:g} Hz like the firmware",
              file=sys.stderr)
    return asyncio.run(_run_cli(params, cfg, args.status_json))
