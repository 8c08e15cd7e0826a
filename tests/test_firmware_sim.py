"""Firmware in the loop: both boards' AVR ELFs, as flashed, in simavr (holofc.sim.world.fw_boards).

The host side of each test is a few lines of Python on a simulated clock: it hands
bytes to the uC board's UART, reads what both boards send, and watches the BL-Ctrl
bus. Everything is deterministic (the same inputs give the same bytes at the same
cycle), so times are asserted to the microsecond where the firmware fixes them.

Frames are encoded and decoded with holofc.protocol: the Python codec against the C
codec on a live link.
"""

from __future__ import annotations

import math

import pytest

from holofc.protocol import scales
from holofc.sim.world.fw_boards import IMU, UC, firmware_missing

_missing = firmware_missing()
pytestmark = [
    pytest.mark.firmware,
    pytest.mark.skipif(bool(_missing), reason=f"firmware in the loop needs: {', '.join(_missing)}"
                       " (apt-get install gcc-avr avr-libc simavr libsimavr-dev libelf-dev)"),
]

if not _missing:
    from holofc.protocol import (
        Arm,
        Disarm,
        Encoder,
        FrameDecoder,
        Link,
        SpinCmd,
        Stop,
        TiltCmd,
        UcState,
    )
    from holofc.protocol.framing import encode_frame
    from holofc.sim.world.fw_boards import FirmwareBoards, build_firmware
    from holofc.sim.world.fw_host import MS, HostRig

PORF, EXTRF, WDRF = 0x01, 0x02, 0x08


@pytest.fixture(scope="module")
def built() -> None:
    build_firmware("sim")


@pytest.fixture
def rig(built):
    fw = FirmwareBoards(build=False)
    try:
        yield HostRig(fw)
    finally:
        fw.close()


def arm(rig: HostRig) -> int:
    return rig.arm()


def test_boot_status_baud_and_blctrl_refresh(rig):
    rig.run(1300)
    times = [t for t, _ in rig.statuses if t <= 1000 * MS]
    assert len(times) == 10  # 10 Hz, the first at boot
    assert all(abs((b - a) - 100 * MS) < MS for a, b in zip(times, times[1:], strict=False))
    st = rig.statuses[0][1]
    assert st.state == UcState.DISARMED and st.reset_cause == PORF and st.fw_version == 2
    assert st.i2c_errors == 0
    # both UARTs at 250000 baud exactly: 10 bit times of 80 cycles (20 MHz / 250000)
    assert rig.fw.stats(UC)["uart_byte_cycles"] == rig.fw.stats(IMU)["uart_byte_cycles"] == 800
    # zeros to every BL-Ctrl, 250 a second, while disarmed
    last_second = [m for t, m, c in rig.setpoints if 200 * MS <= t < 1200 * MS]
    assert [last_second.count(i) for i in range(4)] == [250] * 4
    assert all(c == 0 for _, _, c in rig.setpoints)
    assert [r[1:] for r in rig.resets] == [(UC, PORF), (IMU, PORF)]


def test_arm_disarm_stop_transitions(rig):
    rig.run(20)
    rig.send(SpinCmd((50, 50, 50, 50)))  # not armed: ignored
    rig.run(10)
    assert rig.motors_at(rig.t_ns) == (0, 0, 0, 0)
    arm(rig)
    rig.run(100, spin=(10, 20, 30, 40))
    assert rig.motors_at(rig.t_ns) == (10, 20, 30, 40)
    rig.send(Stop())
    t_stop, st = rig.wait_state(UcState.STOPPED_CMD)
    rig.run(10)
    assert rig.motors_at(rig.t_ns) == (0, 0, 0, 0)
    # STOP latches: DISARM and SPIN_CMD do not leave it, only ARM does
    rig.send(Disarm())
    rig.run(100, spin=(60, 60, 60, 60))
    assert rig.motors_at(rig.t_ns) == (0, 0, 0, 0)
    assert rig.statuses[-1][1].state == UcState.STOPPED_CMD
    arm(rig)
    rig.run(50, spin=(70, 71, 72, 73))
    assert rig.motors_at(rig.t_ns) == (70, 71, 72, 73)
    rig.send(Disarm())
    rig.wait_state(UcState.DISARMED)
    rig.run(10)
    assert rig.motors_at(rig.t_ns) == (0, 0, 0, 0)
    assert rig.statuses[-1][1].rx_crc_errors == 0 and rig.uc_dec.counters.lost == 0


def test_motor_stop_100_ms_after_the_last_spin_cmd(rig):
    rig.run(10)
    arm(rig)
    rig.run(200, spin=(100, 100, 100, 100))
    assert rig.motors_at(rig.t_ns) == (100,) * 4
    rig.run(150)
    delay = rig.stop_delay_ms(rig.spin_in_ns[-1])
    # 100 ms judged on the ms clock (0.8 ms tick), then four writes of ~0.11 ms
    assert 100.0 <= delay <= 101.5, delay
    print(f"motor stop {delay:.3f} ms (simulated) after the last SPIN_CMD")
    rig.run(100, spin=(100, 100, 100, 100))  # only ARM restarts them
    assert rig.motors_at(rig.t_ns) == (0, 0, 0, 0)


def test_motor_stop_under_a_stream_of_bad_crc_frames(rig):
    rig.run(10)
    arm(rig)
    rig.run(100, spin=(80, 80, 80, 80))
    t_last = rig.spin_in_ns[-1]
    for k in range(60):  # 240 ms of damaged SPIN_CMD at 250 Hz: none may count
        frame = bytearray(rig.enc.encode(SpinCmd((200, 200, 200, 200))))
        frame[6 + k % 4] ^= 0x10
        rig.send_raw(bytes(frame))
        rig.run(4)
    delay = rig.stop_delay_ms(t_last)
    assert 100.0 <= delay <= 101.5, delay
    print(f"motor stop {delay:.3f} ms after the last valid SPIN_CMD, bad CRCs all along")
    assert max(c for _, _, c in rig.setpoints) == 80  # 200 never reached a BL-Ctrl
    rig.run(110)
    assert rig.statuses[-1][1].rx_crc_errors == 60


def test_arm_while_armed_does_not_keep_the_motors_on(rig):
    rig.run(10)
    arm(rig)
    rig.run(40, spin=(90, 90, 90, 90))
    t_last = rig.spin_in_ns[-1]
    for _ in range(20):  # a host that retries ARM every 10 ms, and nothing else
        rig.send(Arm())
        rig.run(10)
    delay = rig.stop_delay_ms(t_last)
    assert 100.0 <= delay <= 101.5, delay


def test_250_blctrl_writes_a_second_with_a_jittery_host(rig):
    """SPIN_CMD at 250 Hz with the host's tick jitter (+-0.6 ms) and a TILT_CMD behind
    every 4.5th: one write per command and motor, no refresh in between."""
    rig.run(10)
    arm(rig)
    jitter = [0, 600, -600, 300, -300, 450, -150, 0, 500, -450]  # us, deterministic
    t0 = rig.t_ns
    for k in range(400):
        due = t0 + k * 4 * MS + jitter[k % len(jitter)] * 1000 + MS
        rig.step(due - rig.t_ns)
        rig.send(SpinCmd((60, 61, 62, 63)))
        if k % 9 in (4, 8):
            rig.send(TiltCmd((500, 510, 520, 530)))
    rig.run(4)
    window = [m for t, m, c in rig.setpoints if t0 + 300 * MS <= t < t0 + 1300 * MS]
    assert [window.count(i) for i in range(4)] == [250] * 4
    assert rig.statuses[-1][1].state == UcState.ARMED


def test_bus_recovery_when_a_blctrl_holds_sda_low(rig):
    """A BL-Ctrl cut off mid-byte holds SDA low until it has seen 5 SCL clocks: both
    boards' transfers time out (200 us), recover the bus (clocks + STOP), count the
    error, and the zeros that stop the motors still reach every BL-Ctrl."""
    rig.run(10)
    arm(rig)
    rig.run(100, spin=(100, 100, 100, 100))
    t_last = rig.spin_in_ns[-1]
    rig.fw.set_blctrl_fault(2, hold_sda_clocks=5)
    rig.run(150)
    bus = rig.fw.stats(UC)
    assert bus["bus_gpio_stops"] >= 1 and bus["bus_stuck"] == 0
    delay = rig.stop_delay_ms(t_last)
    assert 100.0 <= delay <= 102.0, delay
    print(f"motor stop {delay:.3f} ms after the last SPIN_CMD, a BL-Ctrl having held SDA low")
    rig.run(100)
    # counted by the board(s) whose transfer met the stuck bus, in UC_STATUS / IMU_STATUS
    imu_errors = [f.msg.i2c_errors for _, f in rig.imu_frames if f.type == 0x02][-1]
    assert rig.statuses[-1][1].i2c_errors + imu_errors >= 1
    # the IMU board's reads waited out the recovery (or failed once): its stream goes on
    t_imu = [t for t, f in rig.imu_frames if f.type == 0x01]
    assert max(b - a for a, b in zip(t_imu, t_imu[1:], strict=False)) < 5 * MS
    n = len(rig.setpoints)
    rig.run(40)
    assert len(rig.setpoints) - n == 40  # the bus works again: 4 zeros every 4 ms


def test_a_bus_held_low_for_ever_costs_bounded_time(rig):
    """SDA held low for good: every transfer fails after its bounded wait and recovery,
    the main loops stay far inside the 30 ms watchdog (no reset), errors are reported."""
    rig.run(10)
    arm(rig)
    rig.run(40, spin=(100, 100, 100, 100))
    rig.fw.set_blctrl_fault(1, hold_sda_clocks=0)
    before = {b: rig.fw.stats(b)["loop_max_cycles"] for b in (UC, IMU)}
    rig.run(300, spin=(100, 100, 100, 100))
    for b in (UC, IMU):
        st = rig.fw.stats(b)
        assert st["resets"] == 0 and st["bus_stuck"] == 1
        loop_ms = st["loop_max_cycles"] / 20_000
        assert loop_ms < 5.0, (b, loop_ms)  # watchdog: 30 ms
        print(f"board {b}: loop max {loop_ms:.2f} ms with the bus stuck "
              f"(before: {before[b] / 20_000:.2f} ms)")
    assert rig.statuses[-1][1].i2c_errors > 100
    assert rig.statuses[-1][1].state == UcState.ARMED  # the link is fine; the bus is not


@pytest.mark.parametrize("stretch_us, ok", [(100, True), (1000, False)])
def test_clock_stretching_blctrls_cost_bounded_time(rig, stretch_us, ok):
    """100 us of stretching a byte fits the 200 us wait; 1 ms does not: every transfer
    then fails (counted) and the loops stay bounded, far from the watchdog."""
    rig.run(10)
    arm(rig)
    for i in range(4):
        rig.fw.set_blctrl_fault(i, stretch_ns=stretch_us * 1000)
    rig.run(200, spin=(30, 30, 30, 30))
    for b in (UC, IMU):
        st = rig.fw.stats(b)
        assert st["loop_max_cycles"] / 20_000 < 5.0 and st["resets"] == 0
    if ok:
        assert rig.motors_at(rig.t_ns) == (30,) * 4
        assert rig.statuses[-1][1].i2c_errors == 0
    else:
        assert rig.statuses[-1][1].i2c_errors > 100
    print(f"stretching {stretch_us} us a byte: loop max "
          f"{rig.fw.stats(UC)['loop_max_cycles'] / 20_000:.2f} ms (uC), "
          f"{rig.fw.stats(IMU)['loop_max_cycles'] / 20_000:.2f} ms (IMU)")


def test_a_restarted_host_is_heard_at_seq_0(rig):
    """The board's last SEQ is 0 and the host restarts (SEQ 0 again): a SPIN_CMD would be
    a duplicate (dropped, 1 in 256 before this rule hit the STOP too); the restarted
    host's session opener, STOP or DISARM, is taken."""
    rig.enc = Encoder(Link.HOST_TO_UC, seq=254)
    rig.run(10)
    arm(rig)                                           # ARM: SEQ 254
    rig.run(8, spin=(40, 40, 40, 40))                  # SEQ 255, 0
    assert rig.motors_at(rig.t_ns) == (40,) * 4
    rig.enc = Encoder(Link.HOST_TO_UC)                 # the host restarts
    rig.send(SpinCmd((41, 41, 41, 41)))                # SEQ 0 again: a duplicate
    rig.run(10)
    assert rig.motors_at(rig.t_ns) == (40,) * 4
    rig.enc = Encoder(Link.HOST_TO_UC)
    rig.send(Stop())                                   # SEQ 0: never a duplicate
    rig.wait_state(UcState.STOPPED_CMD, within_ms=10)
    rig.run(5)
    assert rig.motors_at(rig.t_ns) == (0, 0, 0, 0)


def test_a_command_cut_by_its_a5_byte_does_not_swallow_the_stop(rig):
    rig.run(10)
    arm(rig)
    rig.run(20, spin=(70, 70, 70, 70))
    seq = rig.enc.next_seq
    k = next(k for k in range(256) if encode_frame(SpinCmd((k, 0, 0, 0)), seq)[-1] == 0xA5)
    cut = encode_frame(SpinCmd((k, 0, 0, 0)), seq)[:-1]
    rig.enc = Encoder(Link.HOST_TO_UC, seq=(seq + 1) & 0xFF)
    rig.send_raw(cut)
    rig.send(Stop())
    rig.wait_state(UcState.STOPPED_CMD, within_ms=10)


def test_external_reset_while_flying(rig):
    rig.run(10)
    arm(rig)
    rig.run(100, spin=(90, 91, 92, 93))
    assert rig.motors_at(rig.t_ns) == (90, 91, 92, 93)
    t_reset = rig.t_ns
    rig.fw.reset(UC)
    rig.run(200, spin=(90, 91, 92, 93))  # the host keeps streaming
    assert [(b, m) for t, b, m in rig.resets if 0 <= t - t_reset < 1000] == [(UC, EXTRF)]
    zero = rig.first_all_zero_after(t_reset)
    assert zero - t_reset < 2 * MS  # C start-up + init, then four writes
    assert all(c == 0 for t, _, c in rig.setpoints if t > t_reset)
    boot = [st for t, st in rig.statuses if t > t_reset]
    assert boot[0].state == UcState.DISARMED and boot[0].reset_cause == EXTRF
    print(f"zeros {(zero - t_reset) / 1000:.0f} us after the external reset")
    arm(rig)
    rig.run(40, spin=(5, 6, 7, 8))
    assert rig.motors_at(rig.t_ns) == (5, 6, 7, 8)


def test_watchdog_resets_a_hung_uc_board(rig):
    rig.run(10)
    arm(rig)
    rig.run(100, spin=(120, 120, 120, 120))
    t_hang = rig.t_ns
    rig.fw.hang(UC)
    rig.run(100, spin=(120, 120, 120, 120))
    wdt = [t for t, b, m in rig.resets if b == UC and m & WDRF]
    assert wdt, "the watchdog did not reset the hung firmware"
    wdt_ms = (wdt[0] - t_hang) / MS
    assert 29.0 <= wdt_ms <= 34.0, wdt_ms  # WDTO_30MS: 4096 cycles of the 128 kHz oscillator
    zero_ms = (rig.first_all_zero_after(t_hang) - t_hang) / MS
    assert zero_ms < wdt_ms + 2.0  # C start-up + init, then four writes
    boot = [st for t, st in rig.statuses if t > wdt[0]]
    assert boot[0].reset_cause == WDRF and boot[0].state == UcState.DISARMED
    print(f"watchdog reset {wdt_ms:.2f} ms after the hang, zeros {zero_ms:.2f} ms after it")


def test_imu_board_stream_from_the_adc_and_the_blctrls(rig):
    # raw inputs: pots at 1..4 V, gyro X at 2.5 V, Y at 0 V, Z at 5 V (simavr's ADC
    # scales by 1023: 1 V reads 204; the SI inputs below correct for that)
    for ch, mv in enumerate((1000, 2000, 3000, 4000, 2500, 0, 5000)):
        rig.fw.set_adc_mv(ch, mv)
    for i, code in enumerate((10, 20, 30, 40)):
        rig.fw._lib.cosim_set_blctrl_speed(rig.fw._c, i, code)
    rig.run(1250)
    data = [(t, f.msg) for t, f in rig.imu_frames if f.type == 0x01 and t <= 1000 * MS]
    status = [(t, f.msg) for t, f in rig.imu_frames if f.type == 0x02 and t <= 1000 * MS]
    assert rig.imu_dec.counters.lost == 0 and rig.imu_dec.counters.crc_errors == 0
    assert len(data) == 249 and len(status) == 10  # 250 Hz, the first after 4 ms of ADC
    gaps = [b[0] - a[0] for a, b in zip(data, data[1:], strict=False)]
    assert 3_000_000 <= min(gaps) and max(gaps) <= 5_000_000  # 4 ms, +-0.8 ms tick jitter
    msg = data[-1][1]
    assert msg.alpha_code == (204, 409, 613, 818)
    assert msg.gyro_code == (511, 0, 1023)
    assert msg.spin_code == (10, 20, 30, 40)
    st = status[-1][1]
    assert st.reset_cause == PORF and st.i2c_errors == 0 and st.adc_overruns == 0
    # SI inputs: the codes of the protocol's scales (and the ADXRS610's clipping)
    alpha, omega, wbar = (0.3, -0.7, 1.2, 0.0), (0.5, -2.0, 9.0), (400.0, -412.0, 1.0, 99.0)
    rig.fw.set_sensors(alpha, omega, wbar)
    rig.run(20)
    msg = [f.msg for _, f in rig.imu_frames if f.type == 0x01][-1]
    assert list(msg.alpha_code) == [scales.alpha_rad_to_code(a)[0] for a in alpha]
    assert list(msg.gyro_code) == [scales.gyro_rad_s_to_code(w)[0] for w in (0.5, -2.0)] + [881]
    assert msg.spin_code == (100, 103, 0, 25)


def test_servo_pulses_follow_tilt_cmd(rig):
    from holofc.sim.world.fw_boards import servo_alpha_rad
    rig.run(20)
    assert rig.fw.servo_pulse_us() == (0.0, 0.0, 0.0, 0.0)  # no pulse before a TILT_CMD
    rig.send(TiltCmd((0, 1023, 511, 512)))
    rig.run(4)
    pulses = rig.fw.servo_pulse_us()
    # 1000 us + code * 1000 us / 1023, on the timer's 0.4 us grid
    assert pulses == pytest.approx((1000.0, 2000.0, 1499.6, 1500.4), abs=1e-9)
    assert rig.fw.servo_period_us == pytest.approx(18181.6)
    # back to angles: the ends exactly, and within a code (3.07 mrad) in between
    assert servo_alpha_rad(pulses[0]) == pytest.approx(-math.pi / 2)
    assert servo_alpha_rad(pulses[1]) == pytest.approx(math.pi / 2)
    assert abs(servo_alpha_rad(pulses[3]) - scales.alpha_code_to_rad(512)) < scales.ALPHA_LSB_RAD
    assert servo_alpha_rad(0.0) is None


def test_same_inputs_same_bytes(built):
    """Deterministic: two runs of the same host traffic give the same bytes, same times."""
    runs = []
    for _ in range(2):
        with FirmwareBoards(build=False) as fw:
            r = HostRig(fw)
            r.run(10)
            arm(r)
            r.run(60, spin=(50, 60, 70, 80))
            runs.append((r.statuses, [(t, f) for t, f in r.imu_frames], r.setpoints))
    assert runs[0] == runs[1]


def test_imu_path_delay(built):
    """How old the body rate is when the host reads it: a 5 Hz sine on the X gyro's
    ADXRS610, read at the host's 2 ms ticks with the IMU board's phase as fw_flight (and
    the daemon's phase lock) sets it: the latest ADC sweep (0.58 ms each; the 4 ms mean
    before issue 20 was 2 ms of age, measured 3.x ms here), 21 bytes at 250000 baud
    (0.84 ms), the wait for the tick. Measured: 1.9 ms."""
    import numpy as np

    from holofc.sim.world.fw_flight import IMU_PHASE_NS

    amp, f = 3.0, 5.0
    with FirmwareBoards(build=False, imu_power_on_ns=IMU_PHASE_NS) as fw:
        dec = FrameDecoder()
        t_read, rate = [], []
        for k in range(1, 701):
            t = k * 2e-3  # the plant's state at the end of the step, held on the ADC
            s = fw.advance(k * 2 * MS, alpha_rad=[0.0] * 4, wbar_rad_s=[0.0] * 4,
                           omega_B_rad_s=[amp * math.sin(2 * math.pi * f * t), 0.0, 0.0])
            for fr in dec.feed(s.imu_bytes):
                if fr.type == 0x01 and k > 100:
                    t_read.append(t)
                    rate.append(scales.gyro_code_to_rad_s(fr.msg.gyro_code[0]))
    t_read, rate = np.array(t_read), np.array(rate)
    delays = np.arange(0.0, 8e-3, 1e-4)
    err = [np.mean((rate - amp * np.sin(2 * math.pi * f * (t_read - d))) ** 2) for d in delays]
    delay_ms = delays[int(np.argmin(err))] * 1e3
    print(f"IMU path delay {delay_ms:.1f} ms (rms {math.sqrt(min(err)):.4f} rad/s)")
    assert 1.5 <= delay_ms <= 2.3


def test_hostile_bytes_at_line_rate_do_not_stall_the_board(rig):
    """The line full of false headers (VERSION right, one every 6 bytes): of an unknown
    TYPE with LEN 32 (refused at the header since issue 24; each waited for 40 bytes
    and cost a CRC before) and of IMU_DATA (each waits for 21 bytes and costs a CRC):
    the board keeps its loop short and stops the motors 100 ms after the last valid
    SPIN_CMD."""
    rig.run(10)
    arm(rig)
    rig.run(40, spin=(90, 90, 90, 90))
    t_last = rig.spin_in_ns[-1]
    units = (bytes((0xA5, 0x5A, 0x02, 0x7E, 0x00, 0x20)),
             bytes((0xA5, 0x5A, 0x02, 0x01, 0x00, 0x0D)))
    for k in range(100):  # 200 ms at 250000 baud: 50 bytes per 2 ms
        rig.send_raw((units[k // 50] * 9)[:50])
        rig.step()
    delay = rig.stop_delay_ms(t_last)
    assert 100.0 <= delay <= 101.5, delay
    assert rig.fw.stats(UC)["loop_max_cycles"] / 20_000 < 5.0
    assert rig.fw.stats(UC)["rx_lost"] == 0


@pytest.mark.parametrize("junk", ["a55a037f0b20", "a55a03550b21"])
def test_a_junk_header_does_not_swallow_the_stop(rig, junk):
    """Issue 24: a header of an unknown TYPE (LEN 32) or an impossible LEN right before the
    STOP, and nothing after it: the AVR image refuses the header at once and stops the
    motors within 10 ms, not through the 100 ms SPIN_CMD timeout."""
    rig.run(10)
    arm(rig)
    rig.run(20, spin=(70, 70, 70, 70))
    rig.send_raw(bytes.fromhex(junk))
    rig.send(Stop())
    t0 = rig.t_ns
    t_stop, _st = rig.wait_state(UcState.STOPPED_CMD, within_ms=10)
    print(f"STOP behind junk {junk}: STOPPED_CMD {(t_stop - t0) / MS:.3f} ms after")


def test_rc_kill_stops_the_motors_whatever_the_host_sends(rig):
    """The RC receiver's kill channel on PB0 (issue 21): the motors at 0 on the BL-Ctrl bus
    within 20 ms of the pin going low while the host streams SPIN_CMD and ARM at 250 Hz;
    UC_STATUS says STOPPED_KILL with rc_kill; ARM is refused while the switch is on and
    for 200 ms after; then ARM is taken."""
    rig.run(10)
    arm(rig)
    rig.run(100, spin=(120, 120, 120, 120))
    assert rig.motors_at(rig.t_ns) == (120,) * 4
    delays = []
    for k in range(5):   # at five phases of the ms tick and the command stream
        rig.run(0.37 * k + 0.11, spin=(120, 120, 120, 120))
        t_kill = rig.t_ns
        rig.fw.set_uc_kill(True)
        for _ in range(10):
            rig.send(Arm())
            rig.run(4, spin=(120, 120, 120, 120))
        delays.append((rig.first_all_zero_after(t_kill) - t_kill) / MS)
        kill_st = [st for t, st in rig.statuses if t > t_kill and st.state ==
                   UcState.STOPPED_KILL]
        assert kill_st and kill_st[0].rc_kill == 1 and kill_st[0].kills == k + 1
        assert rig.motors_at(rig.t_ns) == (0, 0, 0, 0)
        rig.fw.set_uc_kill(False)
        rig.run(150, spin=(120, 120, 120, 120))
        rig.send(Arm())
        rig.run(10, spin=(120, 120, 120, 120))
        assert rig.statuses[-1][1].state == UcState.STOPPED_KILL   # < 200 ms: still refused
        rig.run(60, spin=(120, 120, 120, 120))
        arm(rig)
        rig.run(20, spin=(120, 120, 120, 120))
        assert rig.motors_at(rig.t_ns) == (120,) * 4
    print(f"RC kill to all four BL-Ctrls at 0 (simavr): {min(delays):.3f} .. "
          f"{max(delays):.3f} ms over {len(delays)} phases")
    assert max(delays) <= 20.0
    assert max(delays) < 4.0   # the debounce (2 ms), the ms tick and four I2C writes


def test_pack_voltage_in_uc_status(rig):
    rig.fw.set_uc_vbat(15.2)
    rig.run(250)
    st = rig.statuses[-1][1]
    # 15.2 V -> code round(15200 * 10240 / 285000) = 546 -> 546 * 27.832 mV = 15196 mV
    assert st.vbat_mv == 15196, st
    rig.fw.set_uc_vbat(12.0)
    rig.run(250)
    assert abs(rig.statuses[-1][1].vbat_mv - 12000) <= 15
