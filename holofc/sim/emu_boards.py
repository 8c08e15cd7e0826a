"""The two microcontroller boards' logic, in Python, mirroring the firmware line by line.

UcBoard mirrors firmware/uc_board/uc_logic.c and ImuBoard mirrors
firmware/imu_board/imu_logic.c (firmware/README.md, "Safety: states, timeout,
watchdog" and "IMU board details"). Both are pure: time comes in as now_ms,
bytes as a buffer, outputs go out; no port, no clock. The emulator feeds them
from the ptys; tests feed them directly.

What differs from the C, and why it does not matter to the host:
- uc_step consumes at most 32 bytes per call (the AVR main loop runs every
  < 1 ms); UcBoard.step takes everything read in a 2 ms tick at once. The
  order inside a call is the same (timeout first, then the bytes, then the
  motor and status schedules), and each state change still gives one UC_STATUS.
- A state-change UC_STATUS reports rx_ok / rx_crc_errors as of the end of the
  chunk (the C decoder reports them as of that frame).
- Time is a Python int: no uint32 wrap after 49.7 days.
"""

from __future__ import annotations

from holofc.protocol.framing import Encoder, FrameDecoder, Link
from holofc.protocol.messages import ImuData, ImuStatus, UcState, UcStatus

__all__ = ["RESET_PORF", "RESET_EXTRF", "RESET_BORF", "RESET_WDRF", "RESET_MASK",
           "UcBoard", "UcOutput", "ImuBoard"]

# AVR MCUSR bits (docs/protocol.md, IMU_STATUS / UC_STATUS reset_cause)
RESET_PORF = 0x01
RESET_EXTRF = 0x02
RESET_BORF = 0x04
RESET_WDRF = 0x08
RESET_MASK = 0x0F

_T_SPIN, _T_TILT, _T_ARM, _T_DISARM, _T_STOP = 0x10, 0x11, 0x20, 0x21, 0x22
_ZERO4 = (0, 0, 0, 0)


def _due(now_ms: int, next_ms: int, period_ms: int) -> tuple[bool, int]:
    """(due, next deadline): uc_logic.c / imu_logic.c due(), no burst after a stall."""
    if now_ms < next_ms:
        return False, next_ms
    next_ms += period_ms
    if now_ms >= next_ms:
        next_ms = now_ms + period_ms
    return True, next_ms


class UcOutput:
    """One step's outputs (uc_out_t)."""

    __slots__ = ("write_motors", "motor_code", "tilt_changed", "tilt_code", "tx")

    def __init__(self) -> None:
        self.write_motors = False          # write motor_code to the BL-Ctrls now
        self.motor_code = _ZERO4           # 8-bit setpoints, 0 = stop
        self.tilt_changed = False          # a TILT_CMD arrived: servos take tilt_code
        self.tilt_code: tuple[int, ...] | None = None
        self.tx: list[bytes] = []          # UC_STATUS frames to send, in order


class UcBoard:
    """uC board state machine (firmware/uc_board/uc_logic.h).

    DISARMED after any reset and after DISARM; ARMED: motors follow SPIN_CMD (0
    until the first SPIN_CMD after ARM), written when it arrives and refreshed 4 ms
    after the last write; STOPPED_TIMEOUT: no accepted SPIN_CMD
    (or ARM) for 100 ms; STOPPED_CMD after STOP, latched until ARM. Only ARM starts
    the motors. Leaving ARMED writes zeros at once; UC_STATUS at 10 Hz and on every
    state change.
    """

    FW_VERSION = 1
    CMD_TIMEOUT_MS = 100
    MOTOR_PERIOD_MS = 4
    STATUS_PERIOD_MS = 100

    def __init__(self, reset_cause: int = RESET_PORF, now_ms: int = 0,
                 cmd_timeout_ms: int = CMD_TIMEOUT_MS):
        # cmd_timeout_ms: the firmware's UC_CMD_TIMEOUT_MS unless an emulator on a machine
        # that stalls for longer widens it (EmulatorConfig.uc_cmd_timeout_ms)
        self.cmd_timeout_ms = cmd_timeout_ms
        self.decoder = FrameDecoder()
        self.state = UcState.DISARMED  # after any reset: stopped until an explicit ARM
        self.reset_cause = reset_cause & RESET_MASK
        self._enc = Encoder(Link.UC_TO_HOST)
        self.last_cmd_ms = now_ms
        self._next_motor_ms = now_ms   # write zeros at once
        self._next_status_ms = now_ms  # tell the host about the reset at once
        self.spin_code = _ZERO4
        self.tilt_code: tuple[int, ...] | None = None  # None: no TILT_CMD since reset
        self.timeouts = 0
        self.last_rx_seq = 0
        self.state_changes = 0
        self.tx_frames = 0
        self._now_ms = now_ms
        self._out: UcOutput | None = None

    def step(self, now_ms: int, rx: bytes | bytearray = b"") -> UcOutput:
        """Advance to now_ms and consume rx (uc_step)."""
        out = UcOutput()
        self._out = out
        self._now_ms = now_ms
        # The timeout is judged before the bytes: bytes that waited while the loop
        # stalled do not excuse the stall.
        if (self.state == UcState.ARMED
                and now_ms - self.last_cmd_ms >= self.cmd_timeout_ms):
            self.timeouts += 1
            self._set_state(UcState.STOPPED_TIMEOUT)
        if rx:
            for frame in self.decoder.feed(rx):
                self._on_frame(frame.type, frame.seq, frame.msg)
        due, self._next_motor_ms = _due(now_ms, self._next_motor_ms, self.MOTOR_PERIOD_MS)
        if due:
            out.write_motors = True
        due, self._next_status_ms = _due(now_ms, self._next_status_ms, self.STATUS_PERIOD_MS)
        if due:
            self._emit_status()
        out.motor_code = self.spin_code if self.state == UcState.ARMED else _ZERO4
        self._out = None
        return out

    def status(self) -> UcStatus:
        d = self.decoder.counters
        return UcStatus(state=int(self.state), reset_cause=self.reset_cause,
                        fw_version=self.FW_VERSION, last_rx_seq=self.last_rx_seq,
                        rx_ok=d.ok & 0xFFFF, rx_crc_errors=d.crc_errors & 0xFFFF,
                        timeouts=self.timeouts & 0xFFFF)

    def _emit_status(self) -> None:
        self._out.tx.append(self._enc.encode(self.status()))
        self.tx_frames += 1

    def _set_state(self, state: UcState) -> None:
        if self.state == state:
            return
        self.state = state
        self.state_changes += 1
        # Entering ARMED: 0 until the first SPIN_CMD; any other state: motors stop.
        self.spin_code = _ZERO4
        if state == UcState.ARMED:
            self.last_cmd_ms = self._now_ms  # the 100 ms window starts at ARM
        else:
            self._out.write_motors = True    # stop now, not at the next 4 ms tick
        self._emit_status()

    def _on_frame(self, msg_type: int, seq: int, msg) -> None:
        self.last_rx_seq = seq
        if msg_type == _T_SPIN:
            if self.state == UcState.ARMED:
                self.spin_code = msg.spin_code
                self.last_cmd_ms = self._now_ms
                # written now, the 4 ms refresh restarting from here (uc_logic.c: waiting
                # for the grid added up to 4 ms of spin latency, issue 4)
                self._out.write_motors = True
                self._next_motor_ms = self._now_ms + self.MOTOR_PERIOD_MS
        elif msg_type == _T_TILT:
            # Servos follow in every state: tilting with stopped props is harmless.
            self.tilt_code = msg.alpha_code
            self._out.tilt_changed = True
            self._out.tilt_code = msg.alpha_code
        elif msg_type == _T_ARM:
            if self.state == UcState.ARMED:
                self.last_cmd_ms = self._now_ms
            else:
                self._set_state(UcState.ARMED)
        elif msg_type == _T_DISARM:
            if self.state != UcState.STOPPED_CMD:  # STOP latches until ARM
                self._set_state(UcState.DISARMED)
        elif msg_type == _T_STOP:
            self._set_state(UcState.STOPPED_CMD)
        # IMU_* or UC_STATUS on this link: valid frames, not for us


class ImuBoard:
    """IMU board framing and schedule (firmware/imu_board/imu_logic.h).

    IMU_DATA every 4 ms, the first one 4 ms after boot; IMU_STATUS every 100 ms
    right after an IMU_DATA (the first one with the first IMU_DATA); one SEQ for
    both; frames_sent counts the frames sent before that IMU_STATUS. The readings
    (codes) come from the caller: the emulator's sensor models.
    """

    FW_VERSION = 1
    PERIOD_MS = 4
    STATUS_PERIOD_MS = 100

    def __init__(self, reset_cause: int = RESET_PORF, now_ms: int = 0):
        self.reset_cause = reset_cause & RESET_MASK
        self._enc = Encoder(Link.IMU_TO_HOST)
        self.boot_ms = now_ms
        self._next_tick_ms = now_ms + self.PERIOD_MS  # one period for the first ADC sweeps
        self._next_status_ms = now_ms + self.PERIOD_MS
        self.late_ticks = 0

    @property
    def frames_sent(self) -> int:
        return self._enc.frames_sent

    def tick_due(self, now_ms: int) -> bool:
        """True when a 4 ms tick is due (imu_tick_due: skips missed ticks, no burst)."""
        if now_ms < self._next_tick_ms:
            return False
        self._next_tick_ms += self.PERIOD_MS
        if now_ms >= self._next_tick_ms:
            self.late_ticks += 1
            self._next_tick_ms = now_ms + self.PERIOD_MS
        return True

    def frames(self, now_ms: int, alpha_code, spin_code, gyro_code) -> list[bytes]:
        """This tick's frames: IMU_DATA, and IMU_STATUS when due (imu_tick)."""
        out = [self._enc.encode(ImuData(alpha_code, spin_code, gyro_code))]
        due, self._next_status_ms = _due(now_ms, self._next_status_ms, self.STATUS_PERIOD_MS)
        if due:
            out.append(self._enc.encode(ImuStatus(
                reset_cause=self.reset_cause, fw_version=self.FW_VERSION,
                uptime_ms=(now_ms - self.boot_ms) & 0xFFFFFFFF, i2c_errors=0, adc_overruns=0,
                frames_sent=self._enc.frames_sent & 0xFFFF)))
        return out
