"""Firmware in the loop: both boards' real AVR ELFs under simavr, on one clock you drive.

``FirmwareBoards`` runs firmware/build/avr/uc_board.elf and imu_board.elf, as
flashed, in one simavr co-simulation (firmware/sim/cosim.c, loaded with ctypes):
both ATmega1284P at 20 MHz on one cycle clock, locked to the simulated time the
caller gives. Around them, the vehicle's parts:

- one I2C bus shared by both boards' TWI masters (START waits for a busy bus,
  arbitration by address, bit timing from TWBR), with the four BL-Ctrls as its
  slaves: the uC board's writes are the motor setpoints, the IMU board's reads
  return the speeds you set; faults: NACK, clock stretching, SDA held low;
- each board's UART to the host, timed on the wire (10 bit times a byte at
  250000 baud, the firmware's rate): the host's bytes enter the uC board one
  after the other from the moment you hand them over, the boards' bytes come
  out dated by their stop bit;
- the IMU board's ADC inputs, from the plant's tilt angles (servo
  potentiometers, ADC0..3) and body rates (ADXRS610, ADC4..6);
- the uC board's servo outputs, read from its timer compare registers.

Interface for a 500 Hz loop that steps ``holofc.sim.plant.plant.Plant``::

    fw = FirmwareBoards(imu_power_on_ns=1_850_000)  # builds the ELFs if needed; the
                                                    # IMU phase of fw_flight.IMU_PHASE_NS
    for k in range(1, n + 1):                      # t_ns = k * 2 ms
        step = fw.advance(t_ns, host_to_uc,        # the host's bytes: on the wire from now
                          alpha_rad=plant.alpha, omega_B_rad_s=plant.omega_B,
                          wbar_rad_s=plant.wbar)   # held on the sensors until t_ns
        step.imu_bytes, step.imu_times_ns          # IMU_DATA / IMU_STATUS, each byte's time
        step.uc_bytes, step.uc_times_ns            # UC_STATUS
        step.setpoints                             # [(t_ns, motor, code)] BL-Ctrl writes
        fw.motor_code                              # the setpoint each BL-Ctrl has now
        step.servo_pulse_us                        # 4 pulse widths now (0.0: output off);
                                                   # servo_alpha_rad(us) is the angle
        step.servo_changes                         # [(t_ns, 4 pulse widths)] as written
    fw.close()                                     # or: with FirmwareBoards() as fw:

Times are ns since both boards' t = 0 (their power-on; a board given a later
``*_power_on_ns`` stays in reset until then); ``advance`` only moves forward.
Inputs set between two calls act from the first one (zero-order hold).
``set_imu_codes(alpha_code, spin_code, gyro_code)`` takes the sensor codes of
``holofc.sim.plant.sensors_sim.SensorSuite.imu_codes`` instead of SI values (noise
and quantization as the emulated IMU board), ``set_adc_mv`` a raw voltage.
``reset(board)``, ``hang(board)``, ``set_blctrl_fault`` inject faults;
``stats(board)``, ``profile(board, symbol)`` measure (cycles per call of a
firmware function, main-loop maximum between watchdog kicks, deepest stack).
Everything is deterministic: the same calls give the same bytes at the same
times. ``holofc.sim.world.fw_host.HostRig`` is a host side for tests (encodes,
decodes, keeps everything with its time); ``holofc.sim.world.fw_flight`` flies the
FlightStack on it.

Speed (``python tools/fw_measure.py --only speed``, simulated seconds per CPU
second, both cores, 2 ms steps): 5.0x idle, 3.3x with SPIN_CMD at 250 Hz, 2.5x
with the plant and the FlightStack in the loop (the firmware sleeps between
interrupts; simavr skips a sleeping core ahead). Needs gcc-avr, avr-libc,
simavr, libsimavr-dev and libelf-dev (``FirmwareUnavailableError`` says what
is missing).
"""

from __future__ import annotations

import ctypes
import math
from dataclasses import dataclass, field
from pathlib import Path

from holofc.protocol import scales
from holofc.sim.world.fw_build import BUILD, FirmwareUnavailableError, build, load_library, missing

__all__ = ["FirmwareBoards", "FirmwareUnavailableError", "FwStep", "UC", "IMU", "HOST_BAUD",
           "build_firmware", "firmware_missing", "servo_alpha_rad", "adc_mv_for_code"]

UC, IMU = 0, 1
HOST_BAUD = 250000  # the firmware's rate (hal.h HAL_UART_BAUD); docs/protocol.md
NS_PER_CYCLE = 50   # 20 MHz
ADC_VREF_MV = 5000
# ADXRS610 full scale: +-300 deg/s (datasheet); the 10-bit code would reach 7.3 rad/s
GYRO_RANGE_RAD_S = math.radians(300.0)
# below half an 8-bit LSB (2 rad/s) a BL-Ctrl reads 0 (sensors_sim.STOPPED_MOTOR_RAD_S)
_STOPPED_RAD_S = 0.5 * scales.SPIN_LSB_RAD_S

UC_ELF = BUILD / "avr" / "uc_board.elf"
IMU_ELF = BUILD / "avr" / "imu_board.elf"
COSIM_LIB = BUILD / "sim" / "libholofc_cosim.so"


def firmware_missing() -> list[str]:
    """What `make -C firmware sim` needs and this machine lacks (empty: nothing)."""
    return missing("sim")


def build_firmware(target: str = "sim") -> None:
    """`make -C firmware <target>` (one build at a time; make skips what is up to date)."""
    build(target)


# -- the C side (firmware/sim/cosim.h) ----------------------------------------------------
class _Byte(ctypes.Structure):
    _fields_ = [("t_ns", ctypes.c_uint64), ("byte", ctypes.c_uint8)]


class _Setpoint(ctypes.Structure):
    _fields_ = [("t_ns", ctypes.c_uint64), ("board", ctypes.c_uint8), ("motor", ctypes.c_uint8),
                ("code", ctypes.c_uint8)]


class _Reset(ctypes.Structure):
    _fields_ = [("t_ns", ctypes.c_uint64), ("board", ctypes.c_uint8), ("mcusr", ctypes.c_uint8)]


class _Servo(ctypes.Structure):
    _fields_ = [("t_ns", ctypes.c_uint64), ("pulse_ns", ctypes.c_uint32 * 4)]


_LIB: ctypes.CDLL | None = None


def _lib() -> ctypes.CDLL:
    global _LIB
    if _LIB is None:
        vp, u64, sz, i = ctypes.c_void_p, ctypes.c_uint64, ctypes.c_size_t, ctypes.c_int
        u64p = ctypes.POINTER(u64)
        sigs = {
            "cosim_new": (vp, [ctypes.c_char_p, ctypes.c_char_p, u64p, ctypes.c_uint32,
                               ctypes.c_char_p, sz]),
            "cosim_free": (None, [vp]),
            "cosim_advance": (i, [vp, u64]),
            "cosim_now_ns": (u64, [vp]),
            "cosim_uart_send": (None, [vp, i, ctypes.c_char_p, sz]),
            "cosim_set_adc_mv": (None, [vp, i, ctypes.c_uint32]),
            "cosim_set_blctrl_speed": (None, [vp, i, ctypes.c_uint8]),
            "cosim_set_blctrl_fault": (None, [vp, i, i, ctypes.c_uint32, i]),
            "cosim_set_uc_kill": (None, [vp, i]),
            "cosim_set_uc_vbat_mv": (None, [vp, ctypes.c_uint32]),
            "cosim_reset": (None, [vp, i]),
            "cosim_hang": (None, [vp, i]),
            "cosim_take_uart": (sz, [vp, i, ctypes.POINTER(_Byte), sz]),
            "cosim_take_setpoints": (sz, [vp, ctypes.POINTER(_Setpoint), sz]),
            "cosim_take_resets": (sz, [vp, ctypes.POINTER(_Reset), sz]),
            "cosim_take_servos": (sz, [vp, ctypes.POINTER(_Servo), sz]),
            "cosim_servo_pulse_ns": (None, [vp, ctypes.POINTER(ctypes.c_uint32),
                                            ctypes.POINTER(ctypes.c_uint32)]),
            "cosim_stat_count": (sz, []),
            "cosim_stat_name": (ctypes.c_char_p, [sz]),
            "cosim_stats": (None, [vp, i, u64p]),
            "cosim_profile": (i, [vp, i, ctypes.c_char_p]),
            "cosim_profile_get": (None, [vp, i, i, u64p, u64p, u64p]),
        }
        _LIB = load_library(COSIM_LIB, sigs)
    return _LIB


# -- the sensors, as voltages ----------------------------------------------------------------
def adc_mv_for_code(code: int) -> int:
    """The input (mV, integer: simavr's unit) at which simavr's ADC reads ``code``.

    simavr converts with mv * 1023 / 5000 (truncated); the chip with V * 1024 / 5 V.
    Handing simavr the smallest millivolt value that reads ``code`` makes the simulated
    ADC return the code the chip returns for the sensor's voltage."""
    return math.ceil(code * ADC_VREF_MV / 1023)


def _alpha_code(alpha_rad: float) -> int:
    # servo potentiometer across the end stops, ratiometric to AVCC: -pi/2 at 0 V,
    # +pi/2 at 5 V; the IMU board's default calibration (0, 1023) maps ADC code to
    # alpha code 1:1, so the voltage of an angle is the one whose code is the
    # protocol's code of that angle (the ADC's half-LSB offset calibrated out)
    return scales.alpha_rad_to_code(alpha_rad)[0]


def _gyro_code(omega_rad_s: float) -> int:
    # ADXRS610: 2.5 V + 6 mV/(deg/s) ratiometric, clipped at its +-300 deg/s
    w = min(max(omega_rad_s, -GYRO_RANGE_RAD_S), GYRO_RANGE_RAD_S)
    return scales.gyro_rad_s_to_code(w)[0]


def _spin_code(wbar_rad_s: float) -> int:
    # a BL-Ctrl measures speed from commutations: a stopped motor reads 0
    if abs(wbar_rad_s) < _STOPPED_RAD_S:
        return 0
    return scales.spin_rad_s_to_code(abs(wbar_rad_s))[0]


def servo_alpha_rad(pulse_us: float) -> float | None:
    """The tilt angle a servo pulse commands (the uC board's mapping, firmware/README.md:
    1000 us at code 0, 2000 us at 1023, code -> angle by the protocol's scale); None
    when the output is off (0)."""
    if pulse_us <= 0.0:
        return None
    code = (pulse_us - 1000.0) * 1023.0 / 1000.0
    return (code - scales.ALPHA_CODE_OFFSET) * scales.ALPHA_LSB_RAD


@dataclass
class FwStep:
    """What the boards did between two advance() calls (times in ns since t = 0)."""

    t_ns: int
    uc_bytes: bytes = b""
    uc_times_ns: list[int] = field(default_factory=list)
    imu_bytes: bytes = b""
    imu_times_ns: list[int] = field(default_factory=list)
    setpoints: list[tuple[int, int, int]] = field(default_factory=list)  # (t_ns, motor, code)
    resets: list[tuple[int, int, int]] = field(default_factory=list)     # (t_ns, board, MCUSR)
    servo_pulse_us: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    # changes of the pulse widths, dated by the firmware's register writes (a change is
    # reported 20 us after its last write, so one just before t_ns comes with the next call)
    servo_changes: list[tuple[int, tuple[float, float, float, float]]] = field(
        default_factory=list)


class FirmwareBoards:
    """Both boards' ELFs in one simavr co-simulation (module docstring)."""

    def __init__(self, uc_elf: Path | str = UC_ELF, imu_elf: Path | str = IMU_ELF, *,
                 uc_power_on_ns: int = 0, imu_power_on_ns: int = 0, host_baud: int = HOST_BAUD,
                 build: bool = True) -> None:
        if build:
            build_firmware("sim")
        lib = _lib()
        err = ctypes.create_string_buffer(256)
        on = (ctypes.c_uint64 * 2)(uc_power_on_ns, imu_power_on_ns)
        self._c = lib.cosim_new(str(uc_elf).encode(), str(imu_elf).encode(), on, host_baud,
                                err, len(err))
        if not self._c:
            raise FirmwareUnavailableError(err.value.decode())
        self._lib = lib
        self._stat_names = [lib.cosim_stat_name(k).decode() for k in range(lib.cosim_stat_count())]
        self._bytes = (_Byte * 4096)()
        self._setpoints = (_Setpoint * 1024)()
        self._resets = (_Reset * 16)()
        self._servos = (_Servo * 64)()
        self._pulse = (ctypes.c_uint32 * 4)()
        self._period = ctypes.c_uint32()
        self._adc: list[int | None] = [None] * 8      # None: not set yet
        self._speeds: list[int | None] = [None] * 4
        self.motor_code = [0, 0, 0, 0]  # the last setpoint each BL-Ctrl got

    # -- life cycle --------------------------------------------------------------------------
    def close(self) -> None:
        if getattr(self, "_c", None):   # (not set when the build or cosim_new failed)
            self._lib.cosim_free(self._c)
            self._c = None

    def __enter__(self) -> FirmwareBoards:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self) -> None:
        self.close()

    @property
    def now_ns(self) -> int:
        return int(self._lib.cosim_now_ns(self._c))

    # -- inputs --------------------------------------------------------------------------------
    def send_uc(self, data: bytes) -> None:
        """Host -> uC board bytes, on the wire from now (or behind the last ones)."""
        if data:
            self._lib.cosim_uart_send(self._c, UC, bytes(data), len(data))

    def set_adc_mv(self, channel: int, mv: int) -> None:
        if self._adc[channel] != mv:
            self._adc[channel] = mv
            self._lib.cosim_set_adc_mv(self._c, channel, int(mv))

    def set_imu_codes(self, alpha_code, spin_code, gyro_code) -> None:
        """The sensors as codes (SensorSuite.imu_codes): potentiometers on ADC0..3, gyro X Y Z
        on ADC4..6 at the voltages that read those codes, BL-Ctrl speed reads."""
        for i in range(4):
            self.set_adc_mv(i, adc_mv_for_code(int(alpha_code[i])))
            code = int(spin_code[i])
            if self._speeds[i] != code:
                self._speeds[i] = code
                self._lib.cosim_set_blctrl_speed(self._c, i, code)
        for k in range(3):
            self.set_adc_mv(4 + k, adc_mv_for_code(int(gyro_code[k])))

    def set_sensors(self, alpha_rad, omega_B_rad_s, wbar_rad_s) -> None:
        """The sensors from the plant's state (no noise): potentiometers, ADXRS610, BL-Ctrls."""
        self.set_imu_codes([_alpha_code(float(a)) for a in alpha_rad],
                           [_spin_code(float(w)) for w in wbar_rad_s],
                           [_gyro_code(float(g)) for g in omega_B_rad_s])

    def set_blctrl_fault(self, motor: int, *, nack: bool = False, stretch_ns: int = 0,
                         hold_sda_clocks: int | None = None) -> None:
        """BL-Ctrl `motor` (0..3) stops answering (nack), stretches each byte by stretch_ns,
        or holds SDA low from the next idle moment of the bus: for ever (hold_sda_clocks
        = 0) or until it has seen that many SCL clocks (a slave cut off mid-byte)."""
        self._lib.cosim_set_blctrl_fault(self._c, motor, int(nack), int(stretch_ns),
                                         -1 if hold_sda_clocks is None else int(hold_sda_clocks))

    def set_uc_kill(self, asserted: bool) -> None:
        """The RC receiver's kill channel on the uC board's PB0 (True: pulled low, kill)."""
        self._lib.cosim_set_uc_kill(self._c, int(bool(asserted)))

    def set_uc_vbat(self, pack_V: float) -> None:
        """The pack voltage at the uC board's divider (ADC7)."""
        self._lib.cosim_set_uc_vbat_mv(self._c, max(0, int(round(pack_V * 1000.0))))

    def reset(self, board: int) -> None:
        """External reset (RESET pin): the board reboots with EXTRF."""
        self._lib.cosim_reset(self._c, board)

    def hang(self, board: int) -> None:
        """The board's main loop stops where it is (the watchdog should reset it)."""
        self._lib.cosim_hang(self._c, board)

    # -- the step --------------------------------------------------------------------------------
    def advance(self, t_ns: int, host_to_uc: bytes = b"", *, alpha_rad=None,
                omega_B_rad_s=None, wbar_rad_s=None) -> FwStep:
        """Queue host_to_uc (from now), hold the sensors given (if any), run both boards to
        t_ns, return what they did meanwhile."""
        if t_ns < self.now_ns:
            raise ValueError(f"t_ns = {t_ns} is before the boards' time {self.now_ns}")
        if alpha_rad is not None:
            self.set_sensors(alpha_rad, omega_B_rad_s, wbar_rad_s)
        self.send_uc(host_to_uc)
        rc = self._lib.cosim_advance(self._c, int(t_ns))
        step = FwStep(int(t_ns))
        step.uc_bytes, step.uc_times_ns = self._take_uart(UC)
        step.imu_bytes, step.imu_times_ns = self._take_uart(IMU)
        buf = self._setpoints
        while n := self._lib.cosim_take_setpoints(self._c, buf, len(buf)):
            for k in range(n):
                e = buf[k]
                step.setpoints.append((e.t_ns, e.motor, e.code))
                self.motor_code[e.motor] = e.code
            if n < len(buf):
                break
        while n := self._lib.cosim_take_resets(self._c, self._resets, len(self._resets)):
            step.resets += [(r.t_ns, r.board, r.mcusr) for r in self._resets[:n]]
            if n < len(self._resets):
                break
        while n := self._lib.cosim_take_servos(self._c, self._servos, len(self._servos)):
            for sv in self._servos[:n]:
                p = sv.pulse_ns
                step.servo_changes.append((sv.t_ns, (p[0] / 1000.0, p[1] / 1000.0,
                                                    p[2] / 1000.0, p[3] / 1000.0)))
            if n < len(self._servos):
                break
        step.servo_pulse_us = self.servo_pulse_us()
        if rc != 0:
            raise RuntimeError(f"simavr: the {('uC', 'IMU')[-1 - rc]} board's core crashed "
                               f"at {self.now_ns} ns")
        return step

    def _take_uart(self, board: int) -> tuple[bytes, list[int]]:
        buf = self._bytes
        data = bytearray()
        times: list[int] = []
        while n := self._lib.cosim_take_uart(self._c, board, buf, len(buf)):
            for k in range(n):
                data.append(buf[k].byte)
                times.append(buf[k].t_ns)
            if n < len(buf):
                break
        return bytes(data), times

    def servo_pulse_us(self) -> tuple[float, float, float, float]:
        """The uC board's four servo pulse widths now (OC1A OC1B OC3A OC3B); 0.0 = off."""
        self._lib.cosim_servo_pulse_ns(self._c, self._pulse, ctypes.byref(self._period))
        p = self._pulse
        return (p[0] / 1000.0, p[1] / 1000.0, p[2] / 1000.0, p[3] / 1000.0)

    @property
    def servo_period_us(self) -> float:
        self._lib.cosim_servo_pulse_ns(self._c, self._pulse, ctypes.byref(self._period))
        return self._period.value / 1000.0

    # -- measurements ----------------------------------------------------------------------------
    def stats(self, board: int) -> dict[str, int]:
        """Counters of a board and of the bus (cosim.c stat_names): cycles, resets,
        wdt_resets, loop_n / loop_max_cycles / loop_sum_cycles (between watchdog kicks),
        uart_byte_cycles (the firmware's baud), rx_lost (host bytes while the receiver
        was off), twi_starts / twi_arb_lost / twi_abandoned, crashed, bus_contests,
        bus_gpio_stops / bus_gpio_clocks (bus recoveries), bus_stuck, blctrl_writes /
        blctrl_reads, stack_max_bytes (the deepest stack seen)."""
        out = (ctypes.c_uint64 * len(self._stat_names))()
        self._lib.cosim_stats(self._c, board, out)
        return dict(zip(self._stat_names, out, strict=True))

    def profile(self, board: int, symbol: str) -> int:
        """Start counting the cycles of each call of `symbol` (a function of the board's
        ELF); returns the handle for profile_get. KeyError if the ELF has no such symbol."""
        slot = self._lib.cosim_profile(self._c, board, symbol.encode())
        if slot < 0:
            raise KeyError(f"{symbol!r} not in the {('uC', 'IMU')[board]} board's ELF "
                           "(or 8 profiles already)")
        return slot

    def profile_get(self, board: int, slot: int) -> tuple[int, int, int]:
        """(calls, total cycles, max cycles per call) of a profiled function."""
        v = [ctypes.c_uint64() for _ in range(3)]
        self._lib.cosim_profile_get(self._c, board, slot, *(ctypes.byref(x) for x in v))
        return v[0].value, v[1].value, v[2].value
