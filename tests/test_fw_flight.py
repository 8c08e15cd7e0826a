"""Closed loop on the firmware: the FlightStack flies the plant through both AVR ELFs in
simavr (holofc.sim.world.fw_flight), beside the same flight on the emulated boards."""

from __future__ import annotations

import pytest

from holofc.protocol.messages import UcState
from holofc.sim.world.fw_boards import firmware_missing
from holofc.sim.world.fw_flight import FlightConfig, fly

_missing = firmware_missing()
needs_firmware = pytest.mark.skipif(bool(_missing), reason="firmware in the loop needs: "
                                    + ", ".join(_missing))


def _links_clean(s: dict) -> None:
    for link in ("host_imu_link", "host_uc_link"):
        c = s[link]
        assert c["crc_errors"] == c["lost"] == c["duplicates"] == c["garbage_bytes"] == 0, link
    uc, imu = s["uc_status"], s["imu_status"]
    assert uc["state"] == UcState.ARMED and s["uc_not_armed_ticks"] == 0
    assert uc["timeouts"] == uc["rx_crc_errors"] == uc["i2c_errors"] == 0
    assert imu["i2c_errors"] == imu["adc_overruns"] == 0


@pytest.mark.firmware
@needs_firmware
def test_hover_flown_on_the_firmware_in_the_loop():
    fw = fly(FlightConfig("hover", 2.0, "firmware"))
    assert fw["stable"]
    _links_clean(fw)
    assert fw["imu_data_frames"] >= 497  # 250 Hz for 2 s
    print(f"hover 2 s on the firmware: {fw['position_error_m']}, {fw['orientation_error_rad']},"
          f" {fw['simavr']}, x{fw['realtime_factor']} of real time")
    assert fw["position_error_m"]["max"] < 0.005
    assert max(fw["orientation_error_rad"].values()) < 0.05
    sim = fw["simavr"]
    assert sim["uc_loop_max_ms"] < 5.0 and sim["imu_loop_max_ms"] < 5.0  # watchdog: 30 ms
    # 250 writes a second and motor, 2 s plus the pre-flight
    assert 4 * 250 * 2 <= sim["blctrl_writes"] <= 4 * 250 * 2.1


@pytest.mark.firmware
@pytest.mark.slow
@needs_firmware
def test_eight_shape_on_the_firmware_beside_the_emulated_boards():
    """The firmware's IMU path takes ~1.9 ms that this loop's emulated boards' does not
    (its latest ADC sweep and 0.84 ms on the wire: tests/test_firmware_sim.py::
    test_imu_path_delay): the eight tracks within 1.5x of them given one tick of that
    delay, and no better than them without it."""
    fw = fly(FlightConfig("eight", None, "firmware"))
    logic = fly(FlightConfig("eight", None, "logic"))
    delayed = fly(FlightConfig("eight", None, "logic", imu_delay_ticks=1))
    for s in (fw, logic, delayed):
        assert s["stable"]
        _links_clean(s)
        print(s["boards"], s["imu_delay_ticks"], s["position_error_m"],
              s["orientation_error_rad"], s.get("simavr"), s["realtime_factor"])
    for key in ("position_error_m", "orientation_error_rad"):
        worst = max(fw[key].values())
        assert worst <= 1.5 * max(delayed[key].values())
        assert worst >= max(logic[key].values())


# -- the daemon's flight core on the firmware, in lockstep (holofc.sim.world.fw_world) -----------
if not _missing:
    from holofc.params import Params
    from holofc.protocol import Arm, Disarm, Encoder, FrameDecoder, Link, SpinCmd, TiltCmd
    from holofc.protocol.messages import ImuData, ImuStatus, UcStatus
    from holofc.sim.lockstep import LockstepConfig, result_digest, run_lockstep
    from holofc.sim.world.emu_faults import FaultPlan
    from holofc.sim.world.fw_boards import IMU
    from holofc.sim.world.fw_flight import demo_params, imu_path_delay_us, lockstep_flight
    from holofc.sim.world.fw_world import FirmwareWorld

MS = 1_000_000
STEP = 2 * MS
# a short mission around the scenario (the defaults take 20 s): idle, take-off, settle,
# clock ramp, return, landing
SHORT_MISSION = {"idle_s": 0.5, "takeoff_s": 2.0, "settle_s": 0.5, "ramp_s": 0.5,
                 "land_s": 2.0}


@pytest.mark.firmware
@needs_firmware
def test_the_flight_core_takes_off_hovers_and_lands_on_the_firmware_in_lockstep():
    res = run_lockstep(LockstepConfig(scenario="hover", duration_s=2.0, seed=0,
                                      boards="firmware", mission=SHORT_MISSION), demo_params())
    t, c = res.truth, res.counters
    w = c["world"]
    print(res.outcome, t["position_error_m"], t["orientation_error_rad"], w["simavr"])
    assert res.outcome == "completed" and c["failsafe_events"] == 0 and not c["faults"]
    assert t["max_height_m"] > 0.9                                 # took off to ~1 m
    assert t["motors_stopped"]["height_m"] < 0.02                  # ... and landed
    assert t["touchdowns"][-1]["speed_m_s"] < 0.5
    assert t["position_error_m"]["mean"] < 0.006
    assert max(t["orientation_error_rad"].values()) < 0.1
    # the links: every frame whole, none lost, both directions
    imu, uc = c["imu_decoder"], c["uc"]
    assert imu["crc_errors"] == imu["lost"] == imu["garbage_bytes"] == 0
    # every frame the board sent was decoded, but for one still on the wire when the run
    # ended (a 15-byte frame is 0.6 ms of the 250 kbaud line)
    emitted = w["imu_data_emitted"] + w["imu_status_emitted"]
    assert emitted == w["imu_frames_out"] and 0 <= emitted - imu["ok"] <= 1
    assert abs(w["imu_data_emitted"] - res.sim_s * 250) <= 2
    assert uc["rx_crc_errors"] == uc["rx_lost"] == uc["frames_failed"] == 0
    assert 0 <= w["uc_status_out"] - uc["rx_ok"] <= 1 and uc["rx_ok"] > 0   # (one on the wire)
    # the boards as they report themselves: every command taken, nothing timed out
    assert uc["board_timeouts"] == uc["board_rx_crc_errors"] == uc["board_i2c_errors"] == 0
    assert uc["frames_sent"] - 40 <= uc["board_rx_ok"] <= uc["frames_sent"]
    assert w["imu_board"] == {"i2c_errors": 0, "adc_overruns": 0, "reset_cause": 1}
    assert w["board_resets"] == [[0, 0, 1], [0, 1, 1]]             # power-on only
    sim = w["simavr"]
    assert sim["uc_rx_lost"] == sim["uc_wdt_resets"] == sim["imu_wdt_resets"] == 0
    assert sim["uc_loop_max_ms"] < 5.0 and sim["imu_loop_max_ms"] < 5.0   # watchdog: 30 ms
    # 250 BL-Ctrl writes a second and motor, armed or not; as many speed reads
    assert abs(sim["blctrl_writes"] - 4 * 250 * res.sim_s) <= 8
    assert abs(sim["blctrl_reads"] - 4 * 250 * res.sim_s) <= 8


@pytest.mark.firmware
@needs_firmware
def test_lockstep_on_the_firmware_is_deterministic():
    def flight():
        res = run_lockstep(LockstepConfig(scenario="hover", duration_s=2.0, seed=5,
                                          boards="firmware"), demo_params(), until_s=1.5)
        return result_digest(res), res.world.plant.y.tobytes(), res.core.ticks

    a, b = flight(), flight()
    assert a == b and a[2] > 700


def _host_world(**kw):
    """A FirmwareWorld with a small host: DISARM, ARM at 2 ms, the IMU link decoded."""
    w = FirmwareWorld(Params(), ground_z_m=None, start_p_W=(0.0, 0.0, 1.0),
                      sensor_noise=False, **kw)
    rec = {"setpoints": [], "servo": []}
    collect = w._collect

    def spy(step):   # what the boards did, with its times, before the world takes it in
        rec["setpoints"] += step.setpoints
        rec["servo"] += step.servo_changes
        collect(step)

    w._collect = spy
    return w, rec


@pytest.mark.firmware
@needs_firmware
def test_the_boards_bytes_come_out_as_frames_at_their_time_never_earlier():
    w, rec = _host_world()
    enc = Encoder(Link.HOST_TO_UC)
    dec = FrameDecoder()
    imu_t, spin_at = [], None
    try:
        for j in range(200):
            t = j * STEP
            chunks, _ = w.sense_timed(j)
            for t_ns, data in chunks:
                assert t - STEP < t_ns <= t                # sent in the last step, not later
                frames = dec.feed(data)
                assert len(frames) == 1                    # one chunk, one frame
                if isinstance(frames[0].msg, ImuData):
                    imu_t.append(t_ns)
            rx = b""
            if j == 1:
                rx = enc.encode(Disarm()) + enc.encode(Arm())
            elif j == 100:
                spin_at = t + 300_000                      # arrives 0.3 ms into the step
                w.actuate_timed(j, [(spin_at, enc.encode(SpinCmd((100, 110, 120, 130))))])
                continue
            elif j == 120:
                w.actuate_timed(j, [(t, enc.encode(TiltCmd((100, 300, 700, 900))))])
                continue
            elif j % 2 == 0:                               # SPIN_CMD at 250 Hz
                rx = enc.encode(SpinCmd((60,) * 4) if j < 100 else
                                SpinCmd((100, 110, 120, 130)))
            uc = w.actuate(j, rx)                          # (the plain interface)
            for f in FrameDecoder().feed(uc):
                assert isinstance(f.msg, UcStatus)
        assert w.uc.state == UcState.ARMED and w.uc.timeouts == 0
        # IMU_DATA every 4 ms, each dated by its last byte: the firmware's own jitter (the
        # main loop's work when the 4 ms tick comes) within 0.2 ms, no drift
        gaps = [b - a for a, b in zip(imu_t, imu_t[1:], strict=False)]
        print("IMU_DATA intervals [us]: min", min(gaps) / 1e3, "max", max(gaps) / 1e3)
        assert all(abs(g - 4 * MS) < 200_000 for g in gaps), gaps
        assert abs((imu_t[-1] - imu_t[0]) / (len(imu_t) - 1) - 4 * MS) < 10_000
        # the SPIN_CMD: on the line from its arrival, 12 bytes at 40 us, then the bus
        first = min(t for t, m, c in rec["setpoints"] if t > spin_at)
        assert spin_at + 12 * 40_000 < first < spin_at + 1_500_000
        assert [c for t, m, c in sorted(rec["setpoints"]) if t >= first][:4] == \
            [100, 110, 120, 130]
        assert list(w.plant.motor_cmd) == [400.0, 440.0, 480.0, 520.0]
        # the TILT_CMD: the servos take it at the register write, 18 ms later the plant
        t_servo, pulses = rec["servo"][-1]
        assert 120 * STEP < t_servo < 120 * STEP + 2 * MS
        assert pulses[0] == pytest.approx(1000 + 100 * 1000 / 1023, abs=0.4)
        assert w.plant.servo_u[0] == pytest.approx(
            (100 - 511.5) * 3.141592653589793 / 1023, abs=2e-3)
    finally:
        w.close()


@pytest.mark.firmware
@needs_firmware
def test_faults_act_on_the_firmware_world():
    plan = FaultPlan(imu_resets=(0.2,), garbage_bursts=((0.4, 40),), stalls=((0.5, 0.04),),
                     corrupt_rate=0.002, drop_rate=0.02)
    w, _ = _host_world(faults=plan)
    enc = Encoder(Link.HOST_TO_UC)
    dec, uc_dec = FrameDecoder(), FrameDecoder()
    statuses, uc_statuses = [], []
    try:
        for j in range(400):     # 0.8 s; SPIN_CMD at 250 Hz from 4 ms
            chunks, _ = w.sense_timed(j)
            for _, data in chunks:
                statuses += [f.msg for f in dec.feed(data) if isinstance(f.msg, ImuStatus)]
            rx = enc.encode(Disarm()) + enc.encode(Arm()) if j == 1 else (
                enc.encode(SpinCmd((50,) * 4)) if j > 1 and j % 2 == 0 else b"")
            for _, data in w.actuate_timed(j, [(j * STEP, rx)] if rx else []):
                uc_statuses += [f.msg for f in uc_dec.feed(data)]
        f = w.faults.counters
        # the IMU board hung at 0.2 s: its own watchdog reset it (WDRF), it booted again
        resets = [r for r in w.board_resets if r[1] == IMU and r[2] == 0x08]
        assert len(resets) == 1 and 200 * MS + 30 * MS < resets[0][0] < 200 * MS + 34 * MS
        assert f.imu_resets == 1 and 7 <= w.imu_frames_missed_in_reset <= 10
        assert any(s.reset_cause == 0x08 for s in statuses)
        # garbage between frames, a stalled line, dropped and corrupted frames: the host's
        # decoder sees each and loses only those frames
        assert f.garbage_bursts == 1 and f.garbage_bytes == 40
        assert 9 <= f.imu_frames_stalled <= 11 and f.imu_frames_dropped > 0
        assert dec.counters.garbage_bytes >= 40 and dec.counters.crc_errors >= 1
        assert dec.counters.lost >= f.imu_frames_stalled + f.imu_frames_dropped
        # corrupted host bytes: the uC board's decoder counts CRC errors (UC_STATUS) and
        # stays ARMED (no 25 frames in a row lost)
        assert f.uc_rx_bytes_corrupted > 0
        assert uc_statuses[-1].rx_crc_errors > 0 and uc_statuses[-1].state == 1
        assert w.uc.decoder.counters.crc_errors == uc_statuses[-1].rx_crc_errors
    finally:
        w.close()


@pytest.mark.firmware
@needs_firmware
def test_the_python_boards_model_the_firmwares_imu_path():
    """A body rate's way to the host, open loop (the plant on rails at 2 Hz), issue 20: the
    firmware sends its latest ADC sweep (not the 4 ms mean: 2 ms older), 0.84 ms of bytes,
    behind the co-simulation's 0.5 ms input hold (0.25 ms); the python boards' frames leave
    ImuBoard.PATH_NS after their sample, the firmware's path without that hold. The gyro
    model's 40 Hz filter, fed a rate linear between samples, lags its analog 3.98 ms at
    either sample rate (the python boards sampled it at 250 Hz with the rate held: 2.3 ms,
    the 'instant' path)."""
    from holofc.sim.world.emu_boards import ImuBoard

    py, fw = imu_path_delay_us("python"), imu_path_delay_us("firmware")
    py_b = imu_path_delay_us("python", gyro_bandwidth_hz=2500.0)
    fw_b = imu_path_delay_us("firmware", gyro_bandwidth_hz=2500.0)
    old, old_b = (imu_path_delay_us("python", imu_path="instant"),
                  imu_path_delay_us("python", gyro_bandwidth_hz=2500.0, imu_path="instant"))
    print(f"IMU path delay [us]: python {py} ({py_b} without the gyro filter), firmware {fw} "
          f"({fw_b}); python instant {old} ({old_b})")
    # measured: python 5600 (1750), firmware 5850 (1975), instant 2300 (0); the firmware
    # before issue 20: 7475 (3700)
    assert 1500 <= fw_b <= 2300                       # was 3700 with the 4 ms ADC mean
    assert abs(py_b - ImuBoard.PATH_NS / 1000) <= 150     # the 2500 Hz filter: 64 us
    assert abs((fw_b - 250) - py_b) <= 150 and abs((fw - 250) - py) <= 150
    assert 5000 <= fw <= 6300
    assert old_b == 0 and 2000 <= old <= 2600


@pytest.mark.firmware
@pytest.mark.slow
@needs_firmware
def test_the_eight_through_the_flight_core_on_the_firmware_beside_the_python_boards():
    """One lap in lockstep (holofc demo --lockstep [--boards firmware]), issue 20: the
    firmware in the loop tracks within 1.3x of the python boards modelling its IMU path
    (truth mean |e_P|; measured 2.80 vs 2.92 mm); the python boards with the instant path
    of before track better than both (1.56 mm)."""
    fw = lockstep_flight("eight", None, "firmware")
    py = lockstep_flight("eight", None, "python")
    instant = lockstep_flight("eight", None, "python", imu_path="instant")
    for r in (fw, py, instant):
        print(r["boards"], r["imu_path"], r["outcome"], r["position_error_m"],
              r["orientation_error_rad"], r["realtime_factor_cpu"])
        assert r["outcome"] == "completed" and r["failsafe_events"] == 0
        il, ul = r["host_imu_link"], r["host_uc_link"]
        assert il["crc_errors"] == il["lost"] == ul["rx_crc_errors"] == ul["rx_lost"] == 0
        assert ul["board_timeouts"] == ul["board_i2c_errors"] == 0
    assert fw["board"]["imu_board"] == {"i2c_errors": 0, "adc_overruns": 0, "reset_cause": 1}
    m_fw, m_py = fw["position_error_m"]["mean"], py["position_error_m"]["mean"]
    assert m_fw <= 1.3 * m_py and m_py <= 1.3 * m_fw
    assert instant["position_error_m"]["mean"] < min(m_fw, m_py)


@pytest.mark.firmware
@needs_firmware
def test_holofc_emulate_on_the_firmware_a_late_wakeup_times_the_board_out_by_its_clock(
        tmp_path):
    """EmulatedBoards with --boards firmware, stepped by hand (ptys, no timer, no Zenoh):
    the host's ARM through the pty arms the ELF; a wake-up 120 ms late runs simavr through
    every period (its cycle clock is the emulator's), and the firmware, with no SPIN_CMD
    in 100 ms after the last one, stops the motors by itself (STOPPED_TIMEOUT in its
    UC_STATUS)."""
    import time

    import serial

    from holofc.sim.world.emulate import EmulatedBoards, EmulatorConfig

    emu = EmulatedBoards(Params(), EmulatorConfig(str(tmp_path / "imu"), str(tmp_path / "uc"),
                                                  boards="firmware"))
    emu.imu_port.open()
    emu.uc_port.open()
    enc = Encoder(Link.HOST_TO_UC)
    dec = FrameDecoder()
    try:
        with serial.Serial(emu.uc_port.link_path, 250000, timeout=0) as uc:
            for k in range(5):                    # booted (its UART on after ~1 ms)
                emu._on_tick(k, 1, k * STEP)
            uc.write(enc.encode(Disarm()) + enc.encode(Arm()) + enc.encode(SpinCmd((60,) * 4)))
            time.sleep(0.01)
            for k in range(5, 10):                # read at tick 5, on the line from 10 ms
                emu._on_tick(k, 1, k * STEP)
            assert emu.uc.state == UcState.ARMED and emu.plant.motor_cmd[0] == 240.0
            # a host write taken between ticks (the read callback) runs the boards to now,
            # never past the next tick not yet run (after a stall its catch-up does that)
            uc.write(enc.encode(SpinCmd((61,) * 4)))
            time.sleep(0.01)
            emu.start_ns = time.monotonic_ns() - 10 * 10**9     # "now" is 10 s in
            emu._on_uc_readable()
            assert emu.uc_reads_early == 1 and emu.world.boards.now_ns == 10 * STEP
            emu._on_tick(70, 61, 70 * STEP)       # 120 ms late
            time.sleep(0.01)
            states = [f.msg.state for f in dec.feed(uc.read(4096))]
        assert emu.world.boards.now_ns == 70 * STEP and emu.late_wakeups == 1
        assert emu.uc.state == UcState.STOPPED_TIMEOUT and emu.uc.timeouts == 1
        assert states[-1] == UcState.STOPPED_TIMEOUT and UcState.ARMED in states
        assert list(emu.plant.motor_cmd) == [0.0] * 4
        s = emu.summary()
        assert s["boards"] == "firmware" and s["uc"]["timeouts"] == 1
        assert s["imu"]["data_emitted"] == 34     # every 4 ms from ~5.6 ms: none skipped
        assert s["firmware"]["simavr"]["uc_loop_max_ms"] < 5.0 and s["ticks"]["errors"] == 0
    finally:
        emu.close()


@pytest.mark.firmware
@needs_firmware
def test_the_firmware_world_flies_the_realism_profiles_environment():
    """FirmwareWorld steps its plant itself (behind the boards' sensor periods): the
    realism profile's wind still acts, once per 2 ms step as on EmulatedWorld. Falling
    free with the motors off, the "flight" profile's gusts (0.3 N) move the body sideways,
    the data-sheet profile's calm does not; the same seed gives the same drift."""
    import numpy as np

    from holofc.params import Params
    from holofc.sim.world.fw_world import FirmwareWorld

    def drift(realism: str) -> np.ndarray:
        w = FirmwareWorld(Params(), seed=4, ground_z_m=None, realism=realism)
        try:
            for j in range(100):                 # 0.2 s
                w.sense_timed(j)
                w.actuate_timed(j)
            return np.array(w.plant.v_W[:2], dtype=float)   # v_W x, y
        finally:
            w.close()

    calm, windy = drift("datasheet"), drift("flight")
    assert np.all(np.abs(calm) < 1e-9), calm
    # 0.3 N sigma on ~1.3 kg for 0.2 s: ~5 cm/s; at least 1 mm/s on one axis
    assert np.max(np.abs(windy)) > 1e-3, windy
    assert np.array_equal(windy, drift("flight"))


@pytest.mark.firmware
@needs_firmware
def test_a_campaign_flight_stopped_by_the_firmwares_own_command_timeout():
    """Campaign seed 11, flight 10 on the firmware: the uC link blacked out for 465 ms in
    the hover; the ELF's own 100 ms timeout stops the motors (UC_STATUS says so, the core
    goes to FAILSAFE/STOP on uc_not_armed): the outcome the failsafes promise. (Flight 39
    until the campaign had 20 kinds: adding a kind changes the draws.)"""
    from holofc.sim.campaign.campaign import fly

    r = fly(11, 10, boards="firmware")
    print(r["outcome"], r["reason"], r["failsafes"], r["motors_stopped"])
    assert not r["defect"], r
    assert r["outcome"] == "stopped_failsafe" and "uc_not_armed" in r["reason"]
    assert r["reproduce"] == "holofc campaign --seed 11 --only 10 --boards firmware --keep DIR"


@pytest.mark.firmware
@pytest.mark.slow
@needs_firmware
def test_a_firmware_campaign_has_no_defect():
    """30 campaign flights through both ELFs (bit errors on both links, the IMU board's
    watchdog resets, uC blackouts, loop stalls, ...): every outcome the promised one."""
    from holofc.sim.campaign.campaign import run_campaign

    rep = run_campaign(30, seed=11, workers=2, boards="firmware")
    print({k: rep[k] for k in ("flights", "faults", "outcomes", "wall_s", "flights_per_s")})
    assert rep["defects"] == 0, [(d["index"], d["reason"]) for d in rep["defect_flights"]]
    assert rep["boards"] == "firmware" and rep["flights"] == 30
