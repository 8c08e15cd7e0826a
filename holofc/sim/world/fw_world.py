"""The emulated vehicle flown by the real firmware: EmulatedWorld with its two boards
replaced by both AVR ELFs under simavr (holofc.sim.world.fw_boards.FirmwareBoards).

FirmwareWorld keeps EmulatedWorld's plant, sensor models, servo delay line, motion
capture and fault plan, and wires the firmware in where the boards' logic was:

- the plant follows the boards in sensor periods (0.5 ms): at each period's end the
  SensorSuite's codes of the plant go onto the IMU board's ADC inputs
  (potentiometers, gyros) and BL-Ctrl speed reads, held for the next period (the
  firmware's ADC sweeps all the time and sends its latest sweep);
- the uC board's BL-Ctrl setpoints go into the plant's motor loop at the time each
  write was acknowledged on the bus (the plant steps in pieces between them);
- the uC board's servo pulse widths, dated by the firmware's timer-register writes,
  become angles (the firmware's code -> pulse mapping inverted) that enter the
  servo delay line at that time, as the emulated board's TILT_CMD angles do;
- the host's bytes enter the uC board's UART at their arrival time (back to back at
  250000 baud, simavr's timing); the boards' bytes come out cut into frames, each
  dated by the stop bit of its last byte.

simavr's cycle clock is the world's time: step j runs both boards from t_j to t_j+1.

Two interfaces. EmulatedWorld's (`sense(j)`, `actuate(j, rx)`): bytes at the step's
instant, never before the boards sent them: sense(j) gives the IMU bytes and
actuate(j) the UC_STATUS bytes sent before t_j (later ones wait for the next call);
rx enters the uC board's line at t_j. The timed one (holofc.sim.lockstep, and
holofc emulate, which runs the boards to each tick and to each host write), chunks
as (t_ns, bytes):

  sense_timed(j)        -> (IMU chunks sent since the last call, mocap payload | None)
  run_boards(t, rx)     -> (IMU chunks, UC chunks) sent by t, t_j <= t <= t_j+1: the
                           boards stop at t (lockstep runs the core's tick there)
  actuate_timed(j, rx)  -> UC chunks: the boards to t_j+1, then the plant
  rx: [(t_arr_ns, bytes)] the host's bytes, on the uC board's line from max(t_arr, now)

Faults (FaultPlan): corrupt_rate (every chunk of both links, both directions),
drop_rate and stalls (IMU frames), garbage_bursts (IMU line, whole, between two
frames), imu_resets (the IMU board's main loop hangs: its own watchdog resets it),
mocap_dropouts and stuck_servos (the world's, as in EmulatedWorld) all act. Not
here: the uC board's command timeout is the firmware's (100 ms, UC_CMD_TIMEOUT_MS;
another uc_cmd_timeout_ms is refused: the ELF is what flies) and `board_ms` (the
firmware keeps its own clock).

`uc` and `imu` are the boards as the host can know them: the last UC_STATUS /
IMU_STATUS each sent (state, counters, reset cause), the BL-Ctrls' setpoints as
`uc.spin_code`; `boards` is the FirmwareBoards itself (stats, faults of the bus).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from holofc.protocol.framing import HEADER_LEN, MAX_FRAME_LEN, OVERHEAD, SYNC0, SYNC1, FrameDecoder
from holofc.protocol.messages import ImuData, ImuStatus, UcState, UcStatus
from holofc.protocol.scales import SPIN_LSB_RAD_S
from holofc.sim.world.emu_boards import RESET_PORF
from holofc.sim.world.fw_boards import IMU, UC, FirmwareBoards, FwStep, servo_alpha_rad
from holofc.sim.world.world import STEP_NS, EmulatedWorld

__all__ = ["FirmwareWorld", "FW_CMD_TIMEOUT_MS", "BOARDS", "SENSOR_PERIOD_NS", "make_world"]

#: firmware/uc_board/uc_logic.h UC_CMD_TIMEOUT_MS: compiled into the ELF
FW_CMD_TIMEOUT_MS = 100
#: the worlds a flight can have behind the links (holofc emulate / demo --boards)
BOARDS = ("python", "firmware")
_IMU_PERIOD_NS = 4_000_000
# a byte more than this after the one before it starts a new chunk (back to back: 40 us)
_LINE_IDLE_NS = 100_000
_NS_PER_CYCLE = 50        # simavr's clock: 20 MHz
# The plant follows the boards, and the sensors the plant, in periods of this length:
# the ADC's inputs are held for a period (a 0.5 ms hold delays them by 0.25 ms on average;
# the ADC sweeps its 7 channels every 0.58 ms)
SENSOR_PERIOD_NS = 500_000


def _on_cycle(t_ns: int) -> int:
    """t_ns rounded up to the boards' cycle grid (simavr cannot stop between cycles)."""
    return -(-int(t_ns) // _NS_PER_CYCLE) * _NS_PER_CYCLE


def make_world(boards: str, params, **kw) -> EmulatedWorld:
    """The world behind the links: "python" (EmulatedWorld: the firmware's C logic via
    ctypes, bytes at the step's instant) or "firmware" (FirmwareWorld: the ELFs)."""
    if boards == "python":
        return EmulatedWorld(params, **kw)
    if boards == "firmware":
        return FirmwareWorld(params, **kw)
    raise ValueError(f"boards {boards!r}: one of {', '.join(BOARDS)}")


class _Chunker:
    """A board's UART output cut into frames, each dated by its last byte's stop bit.

    Frames are found by their header (SYNC0 SYNC1 ... LEN); bytes that cannot start a
    frame (a frame cut by a reset) go out as they are, and a partial frame is let go
    when the line has been idle for _LINE_IDLE_NS. Only the cut matters: the host's
    decoder sees the same bytes in the same order."""

    __slots__ = ("buf", "t_last")

    def __init__(self) -> None:
        self.buf = bytearray()
        self.t_last = 0

    def feed(self, data: bytes, times: list[int]) -> list[tuple[int, bytes]]:
        out: list[tuple[int, bytes]] = []
        buf = self.buf
        for b, t in zip(data, times, strict=True):
            if buf and t - self.t_last > _LINE_IDLE_NS:
                out.append((self.t_last, bytes(buf)))
                buf.clear()
            buf.append(b)
            self.t_last = t
            n = len(buf)
            if (n == 1 and b != SYNC0) or (n == 2 and b != SYNC1):
                keep = b == SYNC0 and n == 2   # A5 A5: the second may start the frame
                out.append((t, bytes(buf[:-1] if keep else buf)))
                del buf[:-1 if keep else n]
            elif n >= HEADER_LEN:
                need = OVERHEAD + buf[5]
                if need > MAX_FRAME_LEN:
                    out.append((t, bytes(buf)))
                    buf.clear()
                elif n == need:
                    out.append((t, bytes(buf)))
                    buf.clear()
        return out


@dataclass
class ReportedDecoderCounters:
    """The uC board's decoder counters as UC_STATUS reports them (rx_ok, rx_crc_errors,
    unwrapped from u16); the firmware does not report its other decoder counters."""

    ok: int = 0
    crc_errors: int = 0

    def as_dict(self) -> dict:
        return {"ok": self.ok, "crc_errors": self.crc_errors, "source": "UC_STATUS"}


class _ReportedDecoder:
    __slots__ = ("counters", "last_seq")

    def __init__(self) -> None:
        self.counters = ReportedDecoderCounters()
        self.last_seq: int | None = None


class _U16:
    """A u16 counter of a status frame, unwrapped; restarts from 0 with a board reset."""

    __slots__ = ("raw", "total")

    def __init__(self) -> None:
        self.raw = 0
        self.total = 0

    def update(self, raw: int) -> int:
        self.total += (raw - self.raw) & 0xFFFF
        self.raw = raw
        return self.total

    def board_reset(self) -> None:
        self.raw = 0


class FirmwareUcView:
    """The uC board as its UC_STATUS frames tell it (and the BL-Ctrls' setpoints)."""

    cmd_timeout_ms = FW_CMD_TIMEOUT_MS

    def __init__(self) -> None:
        self.state = UcState.DISARMED       # boots DISARMED (firmware/README.md)
        self.reset_cause = RESET_PORF
        self.last_rx_seq = 0
        self.spin_code: tuple[int, ...] = (0, 0, 0, 0)   # what each BL-Ctrl was last told
        self.state_changes = 0
        self.tx_frames = 0                  # UC_STATUS frames the board sent
        self.decoder = _ReportedDecoder()
        self._u16 = {k: _U16() for k in ("rx_ok", "rx_crc_errors", "timeouts", "i2c_errors")}
        self.timeouts = 0
        self.i2c_errors = 0
        self.last_status: UcStatus | None = None

    def motors_running(self) -> bool:
        """ARMED with a spin setpoint other than all-stopped (UcBoard.motors_running)."""
        return self.state == UcState.ARMED and self.spin_code != (0, 0, 0, 0)

    def on_status(self, st: UcStatus) -> None:
        self.tx_frames += 1
        state = UcState(st.state)
        if state != self.state:
            self.state_changes += 1
            self.state = state
        self.reset_cause = st.reset_cause
        self.last_rx_seq = st.last_rx_seq
        self.decoder.last_seq = st.last_rx_seq
        u = self._u16
        self.decoder.counters.ok = u["rx_ok"].update(st.rx_ok)
        self.decoder.counters.crc_errors = u["rx_crc_errors"].update(st.rx_crc_errors)
        self.timeouts = u["timeouts"].update(st.timeouts)
        self.i2c_errors = u["i2c_errors"].update(st.i2c_errors)
        self.last_status = st

    def board_reset(self) -> None:
        for c in self._u16.values():
            c.board_reset()


class FirmwareImuView:
    """The IMU board as its IMU_STATUS frames tell it."""

    late_ticks = None   # imu_logic's count: not in IMU_STATUS

    def __init__(self) -> None:
        self.reset_cause = RESET_PORF
        self.frames_sent = 0
        self._u16 = {k: _U16() for k in ("i2c_errors", "adc_overruns")}
        self.i2c_errors = 0
        self.adc_overruns = 0
        self.last_status: ImuStatus | None = None

    def on_status(self, st: ImuStatus) -> None:
        self.reset_cause = st.reset_cause
        self.frames_sent = st.frames_sent
        self.i2c_errors = self._u16["i2c_errors"].update(st.i2c_errors)
        self.adc_overruns = self._u16["adc_overruns"].update(st.adc_overruns)
        self.last_status = st

    def board_reset(self) -> None:
        for c in self._u16.values():
            c.board_reset()


class FirmwareWorld(EmulatedWorld):
    """EmulatedWorld with both boards' ELFs in simavr (module docstring)."""

    # the boards as their status frames tell them: views that answer what EmulatedWorld
    # reads of a UcBoard / ImuBoard, not subclasses of them (hence the ignores)
    uc: FirmwareUcView  # type: ignore[assignment]
    imu: FirmwareImuView  # type: ignore[assignment]

    def __init__(self, params, *, uc_phase_ms: int = 0,
                 uc_cmd_timeout_ms: int = FW_CMD_TIMEOUT_MS, imu_power_on_ns: int | None = None,
                 sensor_period_ns: int = SENSOR_PERIOD_NS, firmware_build: bool = True,
                 **world_kw):
        if not (isinstance(sensor_period_ns, int) and sensor_period_ns > 0
                and STEP_NS % sensor_period_ns == 0 and sensor_period_ns % _NS_PER_CYCLE == 0):
            raise ValueError(f"sensor_period_ns = {sensor_period_ns!r}: must divide the 2 ms "
                             "step and be a whole number of 50 ns cycles")
        if uc_cmd_timeout_ms != FW_CMD_TIMEOUT_MS:
            raise ValueError(f"uc_cmd_timeout_ms = {uc_cmd_timeout_ms}: the firmware's command "
                             f"timeout is its UC_CMD_TIMEOUT_MS = {FW_CMD_TIMEOUT_MS} ms, "
                             "compiled into the ELF")
        super().__init__(params, uc_phase_ms=uc_phase_ms, uc_cmd_timeout_ms=uc_cmd_timeout_ms,
                         **world_kw)
        # the ELFs time their own IMU path (ADC, build, UART): nothing to add on the link;
        # the gyro filter keeps imu_path's hold ("real": linear, the analog lag)
        self.imu_path_ns = 0
        # the ADC sweeps all the time: the sensors follow the plant every sensor period
        # (the gyro model's filter and bias walk per call)
        self.sensor_period_ns = sensor_period_ns
        self.sensors.imu_dt_s = sensor_period_ns * 1e-9
        self._t_plant_ns = 0     # the plant's time: the boards' rounded down to a period
        # as EmulatedWorld: the uC board powered up uc_phase_ms before the IMU board
        if imu_power_on_ns is None:
            imu_power_on_ns = uc_phase_ms * 1_000_000
        self.boards = FirmwareBoards(imu_power_on_ns=imu_power_on_ns, build=firmware_build)
        self.uc = FirmwareUcView()
        self.imu = FirmwareImuView()
        self._host: deque[tuple[int, bytes]] = deque()     # host -> uC, by arrival time
        # (t_ns, bytes) after faults
        self._out: dict[int, deque[tuple[int, bytes]]] = {IMU: deque(), UC: deque()}
        self._chunker = {IMU: _Chunker(), UC: _Chunker()}
        self._dec = {IMU: FrameDecoder(), UC: FrameDecoder()}  # what the boards sent
        self._resets_ns = [round(t * 1e9) for t in self.faults.plan.imu_resets]
        # the uC board's own inputs change at these times (kill switch, pack drops)
        plan = self.faults.plan
        self._uc_in_ns = sorted({round(t * 1e9) for t, d in plan.rc_kills}
                                | {round((t + d) * 1e9) for t, d in plan.rc_kills}
                                | {round(t * 1e9) for t, _ in plan.battery_drops})
        self._uc_in = (False, -1.0)
        self.rc_kill_asserted_ns: list[int] = []   # when the kill input went low
        self.rc_kill_stops_ns: list[int] = []      # when all four BL-Ctrls had 0 after it
        self._kill_zeroed: dict[int, int] = {}
        self._setpoints: list[tuple[int, int, int]] = []   # this step's (t_ns, motor, code)
        self._servo_rad = [0.0, 0.0, 0.0, 0.0]
        self._tilt_push_ns: deque[int] = deque()           # pushes not yet out of the delay
        self._imu_data_last_ns: int | None = None
        self._imu_gap_from_ns: int | None = None           # last IMU_DATA before a reset
        self.uc_rx_bytes = 0
        self.board_resets: list[tuple[int, int, int]] = []  # (t_ns, board, MCUSR)
        self._uc_inputs_fw(0)
        self._sample_sensors()

    def _uc_inputs_fw(self, t_ns: int) -> None:
        """The kill input and the pack voltage at t_ns onto the uC board's pins."""
        t = t_ns * 1e-9
        kill = bool(self.faults.plan.rc_kills) and self.faults.rc_kill(t)
        v = round(self.battery_V(t), 3)
        if (kill, v) != self._uc_in:
            if kill and not self._uc_in[0]:
                self.rc_kill_asserted_ns.append(t_ns)
            if kill != self._uc_in[0]:
                self.boards.set_uc_kill(kill)
            if v != self._uc_in[1]:
                self.boards.set_uc_vbat(v)
            self._uc_in = (kill, v)

    # -- life cycle ----------------------------------------------------------------------------
    def close(self) -> None:
        self.boards.close()

    def __deepcopy__(self, memo):
        raise TypeError("FirmwareWorld cannot be copied: simavr's state lives in C")

    # -- EmulatedWorld's interface -------------------------------------------------------------
    def sense(self, j: int) -> tuple[bytes, bytes | None]:
        chunks, pose = self.sense_timed(j)
        return b"".join(d for _, d in chunks), pose

    def actuate(self, j: int, rx: bytes = b"", board_ms: int | None = None) -> bytes:
        """The UC_STATUS bytes sent before t_j; rx on the uC board's line from t_j, the
        boards and the plant to t_j+1. board_ms: not used (the firmware has its own
        clock)."""
        self._environment(j * self.dt_s)   # battery sag and wind over the step (realism)
        out = self._take(UC, j * STEP_NS)
        if rx:
            self.send_uc(j * STEP_NS, rx)
        self._run_to((j + 1) * STEP_NS)
        return b"".join(d for _, d in out)

    # -- the timed interface ---------------------------------------------------------------------
    def sense_timed(self, j: int) -> tuple[list[tuple[int, bytes]], bytes | None]:
        """The IMU chunks sent by t_j, and the mocap pose true for t_j (the boards' sensor
        inputs follow the plant by themselves, every sensor_period_ns)."""
        t_ns = j * STEP_NS
        t = t_ns * 1e-9
        self.t_s = t
        self._run_to(t_ns)
        if self.faults.plan.garbage_bursts:
            self._garbage(t_ns)
        pose = self._mocap(t, j) if self.mocap_s.due(t) else None
        return self._take(IMU, t_ns), pose

    def send_uc(self, t_arr_ns: int, data: bytes) -> None:
        """The host's bytes reach the uC board's line at t_arr_ns (now if earlier)."""
        if data:
            if self._host and t_arr_ns < self._host[-1][0]:
                t_arr_ns = self._host[-1][0]   # one line: FIFO
            self._host.append((t_arr_ns, bytes(data)))

    def run_boards(self, t_ns: int, rx=()) -> tuple[list, list]:
        """Host chunks rx [(t_arr_ns, bytes)] queued; both boards to t_ns; the IMU and UC
        chunks sent by then."""
        for t_arr, data in rx:
            self.send_uc(t_arr, data)
        self._run_to(t_ns)
        return self._take(IMU, t_ns), self._take(UC, t_ns)

    def actuate_timed(self, j: int, rx=()) -> list[tuple[int, bytes]]:
        """Host chunks rx queued; the boards and the plant to t_j+1; the UC chunks sent by
        then."""
        self._environment(j * self.dt_s)   # battery sag and wind over the step (realism)
        for t_arr, data in rx:
            self.send_uc(t_arr, data)
        self._run_to((j + 1) * STEP_NS)
        return self._take(UC, (j + 1) * STEP_NS)

    # -- the boards -----------------------------------------------------------------------------
    def _take(self, board: int, t_ns: int) -> list[tuple[int, bytes]]:
        q = self._out[board]
        out = []
        while q and q[0][0] <= t_ns:
            out.append(q.popleft())
        return out

    def _run_to(self, t_ns: int) -> None:
        """Both boards to t_ns, the plant behind them to the last sensor period boundary:
        the host's bytes onto the line at their times, the IMU board hung at each
        imu_resets time (its watchdog does the rest), the sensors sampled at each
        boundary."""
        fw = self.boards
        target = _on_cycle(t_ns)
        while True:
            self._due_now()
            now = fw.now_ns
            while now >= self._t_plant_ns + self.sensor_period_ns:
                self._plant_period()
            if now >= target:
                return
            t_stop = min(target, self._t_plant_ns + self.sensor_period_ns)
            if self._host:
                t_stop = min(t_stop, _on_cycle(self._host[0][0]))
            if self._resets_ns:
                t_stop = min(t_stop, _on_cycle(self._resets_ns[0]))
            if self._uc_in_ns:
                t_stop = min(t_stop, _on_cycle(self._uc_in_ns[0]))
            self._collect(fw.advance(t_stop))

    def _due_now(self) -> None:
        """What is due at the boards' time: host bytes onto the line, IMU board hangs."""
        fw = self.boards
        now = fw.now_ns
        while self._host and self._host[0][0] <= now:
            data = self._host.popleft()[1]
            if self.faults.plan.corrupt_rate:
                data = self.faults.uc_rx_bytes(data)
            self.uc_rx_bytes += len(data)
            fw.send_uc(data)
        while self._resets_ns and self._resets_ns[0] <= now:
            self._resets_ns.pop(0)
            self.faults.imu_reset_due(now * 1e-9)   # counts it
            if self._imu_gap_from_ns is None:
                self._imu_gap_from_ns = self._imu_data_last_ns
            fw.hang(IMU)
        while self._uc_in_ns and self._uc_in_ns[0] <= now:
            self._uc_in_ns.pop(0)
            self._uc_inputs_fw(now)

    def _kill_stop(self, setpoints) -> None:
        """The first time since the last kill assertion that every BL-Ctrl has been
        written 0 (the setpoint's I2C byte acknowledged): the kill's time to motors
        stopped, measured on the firmware's own bus."""
        t_kill = self.rc_kill_asserted_ns[-1]
        zeroed = self._kill_zeroed
        for t_ns, motor, code in setpoints:
            if t_ns < t_kill:
                continue
            if code == 0:
                zeroed.setdefault(motor, t_ns)
            else:
                zeroed.pop(motor, None)
        if len(zeroed) == 4:
            self.rc_kill_stops_ns.append(max(zeroed.values()))
            zeroed.clear()

    def _collect(self, step: FwStep) -> None:
        """One advance's outputs: setpoints and servo changes for the plant, resets, the
        boards' bytes cut into chunks (faults applied) for the host."""
        if step.setpoints:
            self._setpoints += step.setpoints
            self.uc.spin_code = tuple(self.boards.motor_code)
            if self.rc_kill_asserted_ns and len(self.rc_kill_stops_ns) < len(
                    self.rc_kill_asserted_ns):
                self._kill_stop(step.setpoints)
        for t_ns, pulses in step.servo_changes:
            self._servo_change(t_ns, pulses)
        for r in step.resets:
            self.board_resets.append(r)
            _, board, _ = r
            if board == IMU:
                self.imu.board_reset()
                if self._imu_gap_from_ns is None:
                    self._imu_gap_from_ns = self._imu_data_last_ns
            else:
                self.uc.board_reset()
        if step.imu_bytes:
            self._imu_chunks(self._chunker[IMU].feed(step.imu_bytes, step.imu_times_ns))
        if step.uc_bytes:
            self._uc_chunks(self._chunker[UC].feed(step.uc_bytes, step.uc_times_ns))

    def _imu_chunks(self, chunks) -> None:
        f = self.faults
        plan = f.plan
        faulty = plan.corrupt_rate or plan.drop_rate or plan.stalls
        out = self._out[IMU]
        for t_ns, data in chunks:
            for fr in self._dec[IMU].feed(data):
                m = fr.msg
                if isinstance(m, ImuData):
                    self.imu_data_emitted += 1
                    if self._imu_gap_from_ns is not None:   # the first frame after a reset
                        gap = t_ns - self._imu_gap_from_ns
                        missed = max(0, round(gap / _IMU_PERIOD_NS) - 1)
                        self.imu_frames_missed_in_reset += missed
                        f.counters.imu_frames_missed_in_reset += missed
                        self._imu_gap_from_ns = None
                    self._imu_data_last_ns = t_ns
                elif isinstance(m, ImuStatus):
                    self.imu_status_emitted += 1
                    self.imu.on_status(m)
            if plan.garbage_bursts:
                self._garbage(t_ns)
            if faulty:
                data = f.imu_frame(data, t_ns * 1e-9)
                if data is None:
                    continue
            self.imu_frames_out += 1
            out.append((t_ns, data))

    def _garbage(self, t_ns: int) -> None:
        g = self.faults.garbage_due(t_ns * 1e-9)
        if g:
            self._out[IMU].append((t_ns, g))

    def _uc_chunks(self, chunks) -> None:
        f = self.faults
        out = self._out[UC]
        for t_ns, data in chunks:
            for fr in self._dec[UC].feed(data):
                if isinstance(fr.msg, UcStatus):
                    self.uc_status_out += 1
                    self.uc.on_status(fr.msg)
            if f.plan.corrupt_rate:
                data = f.uc_tx_frame(data)
            out.append((t_ns, data))

    def _servo_change(self, t_ns: int, pulses_us) -> None:
        """New pulse widths -> the servos' angles into the delay line at their time; an
        output switched off (reset) leaves its servo where it was (no pulse, no torque
        to move it: the plant's servo keeps its last input)."""
        rad = list(self._servo_rad)
        for i, p in enumerate(pulses_us):
            a = servo_alpha_rad(p)
            if a is not None:
                rad[i] = a
        if rad != self._servo_rad:
            self._servo_rad = rad
            self.delay.push(t_ns * 1e-9, rad)
            self._tilt_push_ns.append(t_ns)

    # -- the plant -----------------------------------------------------------------------------
    def _plant_period(self) -> None:
        """The plant over one sensor period [t0, t1) behind the boards, each BL-Ctrl setpoint
        and each servo command leaving the delay line at its own time; then the sensors
        of the plant at t1 onto the boards' inputs (held for the next period)."""
        t0 = self._t_plant_ns
        t1 = t0 + self.sensor_period_ns
        self._t_plant_ns = t1
        plant = self.plant
        f = self.faults
        if f.plan.stuck_servos:
            for i in f.servos_sticking(t0 * 1e-9):
                self._stuck[i - 1] = float(plant.servo_u[i - 1])  # keeps what it had
                self._set_servo(t0)
        # input changes inside the period, in time order: (t_ns, kind, data)
        events: list[tuple[int, int, object]] = []
        delay_ns = self.delay.delay_s * 1e9
        tol_ns = self.delay.tol_s * 1e9
        pend = self._tilt_push_ns
        while pend and pend[0] + delay_ns - tol_ns < t1:
            t_out = pend.popleft() + delay_ns
            events.append((max(t0, math.ceil(t_out - tol_ns)), 1, t_out))
        if self._setpoints:
            later = []
            for e in self._setpoints:
                if e[0] < t1:
                    events.append((max(t0, e[0]), 0, (e[1], e[2])))
                else:
                    later.append(e)
            self._setpoints = later
        events.sort(key=lambda e: (e[0], e[1]))
        if self.rails is not None:
            for _, kind, data in events:
                self._apply(kind, data)
            p, v, R, w, wbar = self.rails(t1 * 1e-9)
            plant.set_state(p, v, R, w, np.zeros(4), wbar)
        else:
            t = t0
            for t_ev, kind, data in events:
                if t_ev > t:
                    self._step_plant(t_ev - t)
                    t = t_ev
                self._apply(kind, data)
            if t1 > t:
                self._step_plant(t1 - t)
        self._sample_sensors()

    def _sample_sensors(self) -> None:
        codes = self._imu_codes()   # None: the plant diverged (the inputs stay)
        if codes is not None:
            self.boards.set_imu_codes(*codes)

    def _apply(self, kind: int, data) -> None:
        if kind == 0:
            motor, code = data
            cmd = self.plant.motor_cmd.copy()
            cmd[motor] = code * SPIN_LSB_RAD_S
            self.plant.set_motor_setpoint(cmd)
        else:
            self._set_servo(data)

    def _set_servo(self, t_ns: float) -> None:
        """The servo input at t_ns: the delay line's output then, stuck servos keeping
        theirs."""
        u = np.array(self.delay.value_at(t_ns * 1e-9), dtype=float)
        if not self.linkage.passthrough:   # dead band and backlash (realism profile)
            u = np.array(self.linkage.apply(u), dtype=float)
        for i, s in enumerate(self._stuck):
            if s is not None:
                u[i] = s
        self.plant.set_servo_input(u)

    def _step_plant(self, dt_ns: int) -> None:
        if self.diverged:
            return
        dt = dt_ns * 1e-9
        if not self.plant.step(dt, max(1, math.ceil(self._substeps * dt / self.dt_s - 1e-9))):
            self.diverged = True
            self.diverged_t_s = self._t_plant_ns * 1e-9

    # -- reports -----------------------------------------------------------------------------------
    def counters(self) -> dict:
        c = super().counters()
        uc, imu = self.boards.stats(UC), self.boards.stats(IMU)
        c.update({
            "boards": "firmware", "uc_rx_bytes": self.uc_rx_bytes,
            "uc_board": {"state_changes": self.uc.state_changes,
                         "rx_ok": self.uc.decoder.counters.ok,
                         "rx_crc_errors": self.uc.decoder.counters.crc_errors,
                         "i2c_errors": self.uc.i2c_errors, "reset_cause": self.uc.reset_cause},
            "imu_board": {"i2c_errors": self.imu.i2c_errors,
                          "adc_overruns": self.imu.adc_overruns,
                          "reset_cause": self.imu.reset_cause},
            "board_resets": [list(r) for r in self.board_resets],
            # the RC kill's time to motors stopped: kill pin low -> all four BL-Ctrls at 0
            "rc_kill_stop_ms": [(b - a) / 1e6 for a, b in zip(self.rc_kill_asserted_ns,
                                                              self.rc_kill_stops_ns,
                                                              strict=False)],
            "simavr": simavr_counters(uc, imu),
        })
        return c


def simavr_counters(uc: dict, imu: dict) -> dict:
    """The co-simulation's counters a flight reports (FirmwareBoards.stats of both)."""
    return {
        "uc_loop_max_ms": uc["loop_max_cycles"] / 20_000,
        "imu_loop_max_ms": imu["loop_max_cycles"] / 20_000,
        "uc_resets": uc["resets"], "imu_resets": imu["resets"],
        "uc_wdt_resets": uc["wdt_resets"], "imu_wdt_resets": imu["wdt_resets"],
        "uc_rx_lost": uc["rx_lost"],
        "bus_contests": uc["bus_contests"], "uc_arb_lost": uc["twi_arb_lost"],
        "imu_arb_lost": imu["twi_arb_lost"], "uc_twi_abandoned": uc["twi_abandoned"],
        "imu_twi_abandoned": imu["twi_abandoned"], "bus_recoveries": uc["bus_gpio_stops"],
        "blctrl_writes": uc["blctrl_writes"], "blctrl_reads": uc["blctrl_reads"],
        "cycles": uc["cycles"],
    }
