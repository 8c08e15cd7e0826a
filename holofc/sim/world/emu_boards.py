"""The two microcontroller boards' logic for the emulator: the firmware's own C, not a copy.

UcBoard runs firmware/uc_board/uc_logic.c and ImuBoard firmware/imu_board/
imu_logic.c, with firmware/common/protocol.c: the files the AVRs run, built for
the host (firmware/build/host/libholofc_logic.so, `make -C firmware logic`, done
here when missing or stale) and called through ctypes (firmware/sim/logic_py.c).
There is no second implementation of the boards' rules to keep in step; the
rules are in firmware/README.md ("Safety: states, timeout, watchdog", "IMU board
details"). What stays in Python is the interface: time as a Python int (the C
runs on its uint32 ms clock, which wraps after 49.7 days; negative start times
work), outputs as Python objects, the decoder's counters as DecoderCounters.

Differences from the boards themselves, and why they do not matter to the host:
- UcBoard.step takes everything read in a tick at once and feeds it to uc_step
  in UC_RX_CHUNK pieces at the same ms, as the main loop would if it had read
  them in one iteration.
- ImuBoard.frames takes the sensor readings as codes (the emulator's sensor
  models) where the board reads ADC sweeps and the BL-Ctrls: every BL-Ctrl
  answers, every period has fresh sweeps, so i2c_errors and adc_overruns stay 0.
The boards' HAL and timing are exercised by the firmware in the loop instead
(holofc.sim.world.fw_boards).

Both boards' states are plain C structs: copy.deepcopy and pickle copy their bytes.
"""

from __future__ import annotations

import ctypes

from holofc import native as native_sel
from holofc.protocol.framing import DecoderCounters
from holofc.protocol.messages import UcState, UcStatus
from holofc.sim.world import fw_build

__all__ = ["RESET_PORF", "RESET_EXTRF", "RESET_BORF", "RESET_WDRF", "RESET_MASK",
           "UcBoard", "UcOutput", "ImuBoard"]

# AVR MCUSR bits (docs/protocol.md, IMU_STATUS / UC_STATUS reset_cause)
RESET_PORF = 0x01
RESET_EXTRF = 0x02
RESET_BORF = 0x04
RESET_WDRF = 0x08
RESET_MASK = 0x0F

_ZERO4 = (0, 0, 0, 0)
_U32 = 0xFFFFFFFF
_WROTE_MOTORS, _TILT = 1, 2  # logic_py.c UC_PY_*
_COUNTERS = ("ok", "crc_errors", "resyncs", "garbage_bytes", "lost", "duplicates",
             "oversize", "bad_length", "version_mismatch", "unknown_type", "bad_payload")

_LIB: ctypes.CDLL | None = None
_UC_STATES = {int(s): s for s in UcState}
_ARMED_CODE = int(UcState.ARMED)


def _lib() -> ctypes.CDLL:
    global _LIB
    if _LIB is None:
        path = fw_build.ensure("logic", fw_build.BUILD / "host" / "libholofc_logic.so",
                               ["common/*", "uc_board/uc_logic.*", "imu_board/imu_logic.*",
                                "sim/logic_py.c"])
        vp, u8, u32, sz = ctypes.c_void_p, ctypes.c_uint8, ctypes.c_uint32, ctypes.c_size_t
        u8p, u16p, u32p = (ctypes.POINTER(t) for t in (u8, ctypes.c_uint16, u32))
        sigs = {
            "uc_py_size": (sz, []), "uc_py_tx_max": (sz, []),
            "uc_py_init": (None, [vp, u8, u32, u32]),
            "uc_py_step": (sz, [vp, u32, ctypes.c_char_p, sz, u8p, u8p, u16p, u8p, sz,
                                ctypes.POINTER(sz)]),
            "uc_py_view": (sz, [vp, u32p, sz]),
            "uc_py_inputs": (None, [vp, ctypes.c_int, ctypes.c_uint16, ctypes.c_uint16]),
            "uc_py_inputs_view": (sz, [vp, u32p, sz]),
            "uc_py_vbat_mv": (ctypes.c_uint16, [ctypes.c_uint16]),
            "imu_py_size": (sz, []),
            "imu_py_init": (None, [vp, u8, u32]),
            "imu_py_tick_due": (ctypes.c_int, [vp, u32]),
            "imu_py_frames": (sz, [vp, u32, u16p, u8p, u16p, u8p, sz]),
            "imu_py_view": (sz, [vp, u32p, sz]),
        }
        _LIB = fw_build.load_library(path, sigs)
    return _LIB


_BOARDS = None


def _boards():
    """holofc._native.Boards on the library: the same functions called by their
    addresses, without ctypes' argument conversion (~10 us a uC step); None where the
    compiled module is not in use (the boards then go through ctypes)."""
    global _BOARDS
    if native_sel.native is None:
        return None
    if _BOARDS is None:
        lib = _lib()

        def addr(fn) -> int:
            a = ctypes.cast(fn, ctypes.c_void_p).value
            assert a is not None   # a symbol of the loaded library: never NULL
            return a

        _BOARDS = native_sel.native.Boards(
            addr(lib.uc_py_step), addr(lib.uc_py_view), addr(lib.imu_py_tick_due),
            addr(lib.imu_py_frames), lib.uc_py_size(), lib.imu_py_size(), lib.uc_py_tx_max())
    return _BOARDS


def _view_field(k: int, doc: str) -> property:
    """UcBoard's field k of uc_py_view, as of its last step."""
    return property(lambda self: self._v[k], doc=doc)


class UcOutput:
    """One step's outputs (uc_out_t)."""

    __slots__ = ("write_motors", "motor_code", "tilt_changed", "tilt_code", "tx")

    def __init__(self) -> None:
        self.write_motors = False          # write motor_code to the BL-Ctrls now
        self.motor_code = _ZERO4           # 8-bit setpoints, 0 = stop
        self.tilt_changed = False          # a TILT_CMD arrived: servos take tilt_code
        self.tilt_code: tuple[int, ...] | None = None
        self.tx: list[bytes] = []          # UC_STATUS frames to send, in order


class _DecoderView:
    """The board's frame decoder, read-only: its counters and SEQ state, as of the
    board's last step."""

    __slots__ = ("_board",)

    def __init__(self, board: UcBoard) -> None:
        self._board = board

    @property
    def counters(self) -> DecoderCounters:
        return DecoderCounters(**dict(zip(_COUNTERS, self._board._v[12:23], strict=True)))

    @property
    def last_seq(self) -> int | None:
        v = self._board._v
        return v[24] if v[23] else None

    @property
    def pending(self) -> int:
        return self._board._v[25]


class UcBoard:
    """uC board state machine (firmware/uc_board/uc_logic.h), the firmware's C.

    DISARMED after any reset and after DISARM; ARMED: motors follow SPIN_CMD (0 until
    the first SPIN_CMD after ARM), written when it arrives and refreshed on a 4 ms grid;
    STOPPED_TIMEOUT: no accepted SPIN_CMD for cmd_timeout_ms (the window opens at the
    ARM that entered ARMED); STOPPED_CMD after STOP, latched until ARM; STOPPED_KILL
    when the RC kill input (set_inputs) has been held 2 ms, latched, ARM refused while
    held and 200 ms after. Only ARM starts the motors. Leaving ARMED writes zeros at once;
    UC_STATUS at 10 Hz and on every state change.
    """

    FW_VERSION = 2
    CMD_TIMEOUT_MS = 100
    KILL_DEBOUNCE_MS = 2      # uc_logic.h UC_KILL_DEBOUNCE_MS
    KILL_RELEASE_MS = 200     # UC_KILL_RELEASE_MS
    # the pack-voltage divider and ADC (uc_logic.h): V = code * 5 V / 1024 * 57 / 10
    VBAT_MV_PER_CODE = 5000.0 * 57.0 / (1024.0 * 10.0)
    MOTOR_PERIOD_MS = 4
    STATUS_PERIOD_MS = 100

    def __init__(self, reset_cause: int = RESET_PORF, now_ms: int = 0,
                 cmd_timeout_ms: int = CMD_TIMEOUT_MS):
        # cmd_timeout_ms: the firmware's UC_CMD_TIMEOUT_MS unless an emulator on a machine
        # that stalls for longer widens it (EmulatorConfig.uc_cmd_timeout_ms)
        lib = _lib()
        self.cmd_timeout_ms = cmd_timeout_ms
        self._s = ctypes.create_string_buffer(lib.uc_py_size())
        lib.uc_py_init(self._s, reset_cause & RESET_MASK, now_ms & _U32, cmd_timeout_ms)
        self._now_ms = now_ms
        self._tx = (ctypes.c_uint8 * 4096)()     # (the 4096 passed to uc_py_step)
        self._tx_len = ctypes.c_size_t()
        self._flags = ctypes.c_uint8()
        self._motor = (ctypes.c_uint8 * 4)()
        self._alpha = (ctypes.c_uint16 * 4)()
        self._view = (ctypes.c_uint32 * 32)()
        # bound once: ctypes' byref and attribute lookups cost more than the C they call
        self._step_c, self._view_c = lib.uc_py_step, lib.uc_py_view
        self._flags_ref, self._tx_len_ref = ctypes.byref(self._flags), ctypes.byref(self._tx_len)
        self._b = _boards()
        self.decoder = _DecoderView(self)
        self.tilt_code: tuple[int, ...] | None = None  # None: no TILT_CMD since reset
        self._read_view()

    def _read_view(self) -> None:
        """The C state's view (uc_py_view) through ctypes."""
        self._view_c(self._s, self._view, 32)
        self._v = tuple(self._view[:26])

    # the C state's fields, from its view at the last step (uc_py_view's order)
    @property
    def state(self) -> UcState:
        st = _UC_STATES.get(self._v[0])   # (DISARMED is 0, falsy: compared with None)
        return st if st is not None else UcState(self._v[0])   # unknown: its ValueError

    def motors_running(self) -> bool:
        """ARMED with a spin setpoint other than all-stopped, as of the last step (one
        call for what state and spin_code say: the truth monitor asks every step)."""
        v = self._v
        return v[0] == _ARMED_CODE and v[8:12] != _ZERO4

    reset_cause = _view_field(1, "the last reset's MCUSR bits")
    timeouts = _view_field(2, "command timeouts since reset")
    last_rx_seq = _view_field(3, "SEQ of the last frame accepted")
    state_changes = _view_field(4, "state changes since reset")
    tx_frames = _view_field(5, "UC_STATUS frames sent")

    @property
    def last_cmd_ms(self) -> int:
        # the C clock is a wrapping uint32; back to the caller's (Python int) time
        return self._now_ms - ((self._now_ms - self._v[6]) & _U32)

    i2c_errors = _view_field(7, "BL-Ctrl write errors")

    @property
    def spin_code(self) -> tuple[int, ...]:   # 4 codes
        return self._v[8:12]

    # -- the uC board's own inputs: the RC kill channel and the pack voltage ---------------
    def set_inputs(self, kill: bool, vbat_V: float | None, samples: int = 1) -> None:
        """The RC kill input's level (True: kill) and the pack voltage (None: no new
        conversion), as the board's main loop notes them before its next step. The
        voltage goes through the board's ADC: code = round(V / 27.83 mV), 0..1023."""
        code = 0
        if vbat_V is not None and samples > 0:
            code = min(1023, max(0, int(vbat_V * 1000.0 / self.VBAT_MV_PER_CODE + 0.5)))
        else:
            samples = 0
        _lib().uc_py_inputs(self._s, 1 if kill else 0, code, samples)

    def _inputs_view(self) -> tuple[int, ...]:
        v = (ctypes.c_uint32 * 5)()
        _lib().uc_py_inputs_view(self._s, v, 5)
        return tuple(v)

    @property
    def rc_kill(self) -> bool:
        """The debounced kill (as UC_STATUS.rc_kill reports it)."""
        return bool(self._inputs_view()[1])

    @property
    def kills(self) -> int:
        return self._inputs_view()[2]

    @property
    def arm_refused(self) -> int:
        return self._inputs_view()[3]

    @property
    def vbat_mv(self) -> int:
        return self._inputs_view()[4]

    def step(self, now_ms: int, rx: bytes | bytearray = b"") -> UcOutput:
        """Advance to now_ms and consume rx (uc_step, UC_RX_CHUNK bytes at a time)."""
        b = self._b
        if b is None:
            return self._step_ctypes(now_ms, rx)
        out = UcOutput()
        self._now_ms = now_ms
        flags, out.motor_code, tilt, out.tx, self._v = b.uc_step(self._s, now_ms, rx)
        if flags & _WROTE_MOTORS:
            out.write_motors = True
        if tilt is not None:
            out.tilt_changed = True
            out.tilt_code = self.tilt_code = tilt
        return out

    def _step_ctypes(self, now_ms: int, rx: bytes | bytearray) -> UcOutput:
        """step through ctypes (without the compiled module): the same C calls."""
        out = UcOutput()
        self._now_ms = now_ms
        data = bytes(rx)
        off = 0
        step = self._step_c
        while True:
            used = step(self._s, now_ms & _U32, data[off:] if off else data, len(data) - off,
                        self._flags_ref, self._motor, self._alpha, self._tx, 4096,
                        self._tx_len_ref)
            off += used
            flags = self._flags.value
            if flags & _WROTE_MOTORS:
                out.write_motors = True
            if flags & _TILT:
                out.tilt_changed = True
                out.tilt_code = self.tilt_code = tuple(self._alpha)
            n = self._tx_len.value
            if n:
                raw = bytes(self._tx[:n])
                k = 0
                while k < n:  # UC_STATUS frames, LEN byte at offset 5
                    end = k + 8 + raw[k + 5]
                    out.tx.append(raw[k:end])
                    k = end
            if off >= len(data):
                break
        out.motor_code = tuple(self._motor)
        self._read_view()
        return out

    def status(self) -> UcStatus:
        """The UC_STATUS the board would send now."""
        d = self.decoder.counters
        return UcStatus(state=int(self.state), reset_cause=self.reset_cause,
                        fw_version=self.FW_VERSION, last_rx_seq=self.last_rx_seq,
                        rx_ok=d.ok & 0xFFFF, rx_crc_errors=d.crc_errors & 0xFFFF,
                        timeouts=self.timeouts & 0xFFFF, i2c_errors=self.i2c_errors & 0xFFFF,
                        vbat_mv=self.vbat_mv, rc_kill=int(self.rc_kill), kills=self.kills & 0xFF)

    # copy.deepcopy / pickle: the C state is plain bytes (its out pointer is NULL
    # between steps)
    def __getstate__(self) -> dict:
        return {"s": bytes(self._s), "now_ms": self._now_ms, "tilt": self.tilt_code,
                "timeout": self.cmd_timeout_ms}

    def __setstate__(self, st: dict) -> None:
        type(self).__init__(self, RESET_PORF, st["now_ms"], st["timeout"])
        ctypes.memmove(self._s, st["s"], len(st["s"]))
        self.tilt_code = st["tilt"]
        self._read_view()


class ImuBoard:
    """IMU board framing and schedule (firmware/imu_board/imu_logic.h), the firmware's C.

    IMU_DATA every 4 ms, the first one 4 ms after boot; IMU_STATUS every 100 ms
    right after an IMU_DATA (the first one with the first IMU_DATA); one SEQ for
    both; frames_sent counts the frames sent before that IMU_STATUS. The readings
    (codes) come from the caller: the emulator's sensor models.
    """

    FW_VERSION = 1
    PERIOD_MS = 4
    STATUS_PERIOD_MS = 100
    # The real board's IMU path, sample to the last byte of IMU_DATA at the host (issue
    # 20): the latest ADC sweep's age (0.58 ms sweeps, the gyros last), the take and the
    # frame's build, 21 bytes at 250000 baud (0.84 ms). Measured in simavr:
    # fw_flight.imu_path_delay_us("firmware", gyro_bandwidth_hz=2500) = 1900 us, less the
    # co-simulation's 0.5 ms input hold (250 us on average), which a board does not have.
    # The python boards' frames leave this late (lockstep: LockstepConfig.imu_path).
    WIRE_NS = 21 * 40_000                 # IMU_DATA on the line
    PATH_NS = 1_650_000                   # sample -> last byte at the host, the wire in it

    def __init__(self, reset_cause: int = RESET_PORF, now_ms: int = 0):
        lib = _lib()
        self._s = ctypes.create_string_buffer(lib.imu_py_size())
        lib.imu_py_init(self._s, reset_cause & RESET_MASK, now_ms & _U32)
        self.reset_cause = reset_cause & RESET_MASK
        self.boot_ms = now_ms
        self.frames_sent = 0  # frames made since boot (the C one is the u16 on the wire)
        self._tx = (ctypes.c_uint8 * 96)()
        self._alpha = (ctypes.c_uint16 * 4)()
        self._spin = (ctypes.c_uint8 * 4)()
        self._gyro = (ctypes.c_uint16 * 3)()
        self._view = (ctypes.c_uint32 * 6)()
        self._b = _boards()

    @property
    def late_ticks(self) -> int:
        _lib().imu_py_view(self._s, self._view, 6)
        return self._view[2]

    def tick_due(self, now_ms: int) -> bool:
        """True when a 4 ms tick is due (imu_tick_due: skips missed ticks, no burst)."""
        if self._b is not None:
            return self._b.imu_tick_due(self._s, now_ms)
        return bool(_lib().imu_py_tick_due(self._s, now_ms & _U32))

    def frames(self, now_ms: int, alpha_code, spin_code, gyro_code) -> list[bytes]:
        """This tick's frames: IMU_DATA, and IMU_STATUS when due (imu_tick)."""
        if self._b is not None:   # the same checks and call, compiled
            out = self._b.imu_frames(self._s, now_ms, alpha_code, spin_code, gyro_code)
            self.frames_sent += len(out)
            return out
        for name, codes, n, top, arr in (("alpha_code", alpha_code, 4, 1023, self._alpha),
                                         ("spin_code", spin_code, 4, 255, self._spin),
                                         ("gyro_code", gyro_code, 3, 1023, self._gyro)):
            if len(codes) != n:
                raise ValueError(f"ImuBoard.frames: {name} has {len(codes)} codes, expected {n}")
            for k, c in enumerate(codes):
                if not 0 <= c <= top:
                    raise ValueError(f"ImuBoard.frames: {name}[{k}] = {c} out of range 0..{top}")
                arr[k] = c
        n = _lib().imu_py_frames(self._s, now_ms & _U32, self._alpha, self._spin, self._gyro,
                                 self._tx, len(self._tx))
        raw = bytes(self._tx[:n])
        out = [raw[:21]]  # IMU_DATA: 8 + 13 bytes
        if n > 21:
            out.append(raw[21:])  # IMU_STATUS
        self.frames_sent += len(out)
        return out

    def __getstate__(self) -> dict:
        return {"s": bytes(self._s), "boot": self.boot_ms, "cause": self.reset_cause,
                "sent": self.frames_sent}

    def __setstate__(self, st: dict) -> None:
        type(self).__init__(self, st["cause"], st["boot"])
        ctypes.memmove(self._s, st["s"], len(st["s"]))
        self.frames_sent = st["sent"]
