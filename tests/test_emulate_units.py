"""Emulated boards without ptys or Zenoh: the uC and IMU board logic against the firmware's
rules (firmware/README.md), fault parsing, the truth codec, the pty endpoint."""

import os
import time

import numpy as np
import pytest
import serial
from hypothesis import given, settings
from hypothesis import strategies as st

from holofc.protocol.framing import Encoder, FrameDecoder, Link
from holofc.protocol.messages import (
    Arm,
    Disarm,
    ImuData,
    ImuStatus,
    SpinCmd,
    Stop,
    TiltCmd,
    UcState,
    UcStatus,
)
from holofc.sim.world.emu_boards import RESET_PORF, RESET_WDRF, ImuBoard, UcBoard
from holofc.sim.world.emu_faults import (
    FaultInjector,
    FaultPlan,
    parse_servo_time,
    parse_time_count,
    parse_time_duration,
)
from holofc.sim.world.emu_pty import PortError, PtyPort
from holofc.sim.world.emulate import EmulatorConfig, decode_truth, encode_truth


def statuses(out):
    dec = FrameDecoder()
    return [f.msg for f in dec.feed(b"".join(out.tx))]


class Host:
    """The onboard computer's side of the uC link: one SEQ counter for all frames."""

    def __init__(self):
        self.enc = Encoder(Link.HOST_TO_UC)

    def __call__(self, *msgs) -> bytes:
        return b"".join(self.enc.encode(m) for m in msgs)


SPIN = SpinCmd((100, 101, 102, 103))


# -- uC board ---------------------------------------------------------------------------------
def test_reset_reports_at_once_and_keeps_motors_stopped_until_arm():
    uc, h = UcBoard(RESET_PORF, 0), Host()
    out = uc.step(0)
    (st,) = statuses(out)
    assert st.state == UcState.DISARMED and st.reset_cause == RESET_PORF
    assert out.write_motors and out.motor_code == (0, 0, 0, 0)
    out = uc.step(2, h(SPIN))  # SPIN_CMD before ARM does nothing
    assert uc.state == UcState.DISARMED and out.motor_code == (0, 0, 0, 0)
    out = uc.step(4, h(Arm()))
    (st,) = statuses(out)
    assert st.state == UcState.ARMED and out.motor_code == (0, 0, 0, 0)  # 0 until SPIN_CMD
    out = uc.step(6, h(SPIN))
    assert out.motor_code == SPIN.spin_code and out.write_motors  # written when it arrives
    assert not uc.step(8).write_motors  # the 4 ms refresh restarts from the command
    assert uc.step(10).write_motors


def test_timeout_is_100_ms_after_the_last_spin_cmd_not_99():
    uc, h = UcBoard(), Host()
    uc.step(0, h(Arm()))
    uc.step(10, h(SPIN))
    assert uc.step(109).motor_code == SPIN.spin_code
    out = uc.step(110)
    assert uc.state == UcState.STOPPED_TIMEOUT and out.write_motors
    assert out.motor_code == (0, 0, 0, 0) and uc.timeouts == 1
    assert [s.state for s in statuses(out)] == [UcState.STOPPED_TIMEOUT]


def test_arm_opens_the_window_and_tilt_corrupt_and_duplicate_frames_do_not_refresh_it():
    uc, h = UcBoard(), Host()
    uc.step(0, h(Arm()))
    uc.step(2, h(SPIN))
    for t_ms in range(4, 102, 2):
        tilt = h(TiltCmd((600, 600, 600, 600)))
        bad = bytearray(h(SPIN))
        bad[-1] ^= 0x01  # CRC broken
        out = uc.step(t_ms, tilt + bytes(bad) + tilt)  # the tilt twice: a duplicate
        assert uc.state == UcState.ARMED
        assert out.tilt_changed and out.tilt_code == (600, 600, 600, 600)
    uc.step(102)
    assert uc.state == UcState.STOPPED_TIMEOUT
    c = uc.decoder.counters
    assert c.crc_errors == 49 and c.duplicates == 49


def test_the_command_timeout_can_be_widened():
    uc, h = UcBoard(cmd_timeout_ms=300), Host()
    uc.step(0, h(Arm()))
    uc.step(10, h(SPIN))
    assert uc.step(309).motor_code == SPIN.spin_code and uc.state == UcState.ARMED
    uc.step(310)
    assert uc.state == UcState.STOPPED_TIMEOUT and uc.timeouts == 1


def test_a_stalled_loop_is_not_excused_by_buffered_bytes():
    uc, h = UcBoard(), Host()
    uc.step(0, h(Arm()))
    uc.step(150, h(SPIN))  # the loop stalled 150 ms with a SPIN_CMD waiting
    assert uc.state == UcState.STOPPED_TIMEOUT and uc.timeouts == 1


def test_stop_latches_until_arm():
    uc, h = UcBoard(), Host()
    uc.step(0, h(Arm(), SPIN))
    out = uc.step(2, h(Stop()))
    assert uc.state == UcState.STOPPED_CMD and out.write_motors and out.motor_code == (0,) * 4
    for t_ms, frames in ((4, h(Disarm())), (6, h(SPIN)), (500, b"")):
        uc.step(t_ms, frames)
        assert uc.state == UcState.STOPPED_CMD
    uc.step(502, h(Arm()))
    assert uc.state == UcState.ARMED


def test_four_state_changes_in_one_chunk_give_four_statuses():
    uc, h = UcBoard(), Host()
    uc.step(0)
    out = uc.step(2, h(Arm(), Disarm(), Arm(), Stop()))
    assert [s.state for s in statuses(out)] == [UcState.ARMED, UcState.DISARMED,
                                                UcState.ARMED, UcState.STOPPED_CMD]
    assert uc.last_rx_seq == 3


def test_uc_status_at_10_hz_with_counters():
    uc, h = UcBoard(), Host()
    n = 0
    for t_ms in range(0, 1000, 2):
        n += len(uc.step(t_ms, h(TiltCmd((1, 2, 3, 4))) if t_ms == 500 else b"").tx)
    assert n == 10
    st = uc.status()
    assert isinstance(st, UcStatus) and st.rx_ok == 1 and st.last_rx_seq == 0


# -- IMU board --------------------------------------------------------------------------------
def test_imu_board_schedule_sequence_and_status():
    imu = ImuBoard(RESET_WDRF, 1000)
    dec = FrameDecoder()
    got = []
    for now in range(1000, 1401):
        if imu.tick_due(now):
            got += dec.feed(b"".join(imu.frames(now, (512,) * 4, (0,) * 4, (512,) * 3)))
    data = [f for f in got if isinstance(f.msg, ImuData)]
    stat = [f for f in got if isinstance(f.msg, ImuStatus)]
    assert len(data) == 100 and len(stat) == 4  # 4 ms and 100 ms, the first at boot + 4 ms
    assert got[0].seq == 0 and got[1].seq == 1 and isinstance(got[1].msg, ImuStatus)
    assert stat[0].msg.reset_cause == RESET_WDRF and stat[0].msg.uptime_ms == 4
    assert stat[0].msg.frames_sent == 1
    assert dec.counters.lost == 0 and dec.counters.ok == 104


# -- faults -----------------------------------------------------------------------------------
@pytest.mark.parametrize("fn,text,msg", [
    (parse_time_count, "3", "form T:N"),
    (parse_time_count, "x:3", "not a number"),
    (parse_time_count, "1:0", "outside [1, 65536]"),
    (parse_time_count, "-1:5", "outside [0"),
    (parse_time_duration, "1:0", "duration 0 s is outside"),
    (parse_time_duration, "1:nan", "not finite"),
    (parse_servo_time, "5:1", "servo 5 is outside [1, 4]"),
    (parse_servo_time, "a:1", "not an integer"),
])
def test_fault_specs_refused_with_a_message(fn, text, msg):
    with pytest.raises(ValueError, match=msg.replace("[", r"\[").replace("(", r"\(")):
        fn(text)


def test_fault_plan_sorts_and_validates():
    plan = FaultPlan(stuck_servos=((2, 5.0), (1, 3.0)), garbage_bursts=((4.0, 1), (2.0, 3)))
    assert plan.stuck_servos == ((1, 3.0), (2, 5.0))
    assert plan.garbage_bursts[0] == (2.0, 3)
    with pytest.raises(ValueError, match="drop_rate"):
        FaultPlan(drop_rate=1.5)


def test_corruption_rate_and_counting():
    inj = FaultInjector(FaultPlan(corrupt_rate=0.01), np.random.default_rng(3))
    data = bytes(100_000)
    out, k = inj.corrupt(data)
    flipped = sum(1 for b in out if b)
    assert flipped == k and 800 < k < 1200
    ones = sum(1 for b in out if bin(b).count("1") == 1)
    assert ones >= 0.98 * k  # one bit per hit byte, bar the rare byte hit twice


def test_scheduled_faults_fire_once_in_time_order():
    inj = FaultInjector(FaultPlan(garbage_bursts=((1.0, 5), (1.0, 7)), imu_resets=(2.0,),
                                  stalls=((3.0, 0.5),), stuck_servos=((3, 1.5),)),
                        np.random.default_rng(0))
    assert inj.garbage_due(0.9) == b"" and len(inj.garbage_due(1.0)) == 12
    assert inj.garbage_due(1.1) == b""
    assert not inj.imu_reset_due(1.9) and inj.imu_reset_due(2.0) and not inj.imu_reset_due(9)
    assert inj.servos_sticking(1.6) == [3] and inj.servos_sticking(2.0) == []
    assert inj.imu_frame(b"abc", 3.2) is None and inj.imu_frame(b"abc", 3.5) == b"abc"
    assert inj.counters.imu_frames_stalled == 1


# -- truth codec, config ----------------------------------------------------------------------
def test_truth_round_trip():
    y = np.arange(25, dtype=float) * 0.5
    data = encode_truth(7, 123456789, 1.25, UcState.ARMED, True, False, y.tolist())
    assert len(data) == 192
    tr = decode_truth(data)
    assert tr.seq == 7 and tr.t_ns == 123456789 and tr.t_emu_s == 1.25
    assert tr.uc_state == UcState.ARMED and tr.on_ground and not tr.diverged
    assert tr.p_W == (0.0, 0.5, 1.0) and tr.q_WB == (3.0, 3.5, 4.0, 4.5)
    assert tr.wbar_rad_s == (8.5, 9.0, 9.5, 10.0)
    with pytest.raises(ValueError, match="expected 192"):
        decode_truth(data[:-1])


def test_uc_board_motor_grid_phase():
    """uc_phase_ms: the uC board's 4 ms BL-Ctrl grid relative to the IMU board's samples."""
    for phase, writes in ((0, [0, 4, 8, 12]), (2, [0, 2, 6, 10, 14])):
        b = UcBoard(RESET_PORF, -phase)
        assert [m for m in range(0, 16, 2) if b.step(m).write_motors] == writes


@pytest.mark.parametrize("phase", [0, 2])
def test_spin_cmd_reaches_the_motors_on_the_step_that_reads_it(tmp_path, phase):
    """Issue 4: a SPIN_CMD sent after the IMU_DATA of tick j is read at tick j + 1 and
    written to the motors then, whatever the phase of the uC board's 4 ms refresh grid.
    Waiting for that grid (the boards' grids aligned, uc_phase_ms 0) put the motors 4 ms
    after the gyro sample (offline: 0 ms) and doubled the daemon's attitude error on
    emulated boards."""
    emu = _hand_stepped(tmp_path, uc_phase_ms=phase)
    try:
        with serial.Serial(emu.uc_port.link_path, 250000, timeout=0) as uc:
            h = Host()
            uc.write(h(Arm(), SpinCmd((10, 10, 10, 10))))
            time.sleep(0.01)
            for k in range(3):  # ARMED, first setpoints written; IMU_DATA at 4 ms = tick 2
                emu._on_tick(k, 1, 0)
            assert emu.imu_data_emitted == 1
            assert emu.plant.motor_cmd[0] == pytest.approx(10 * 4.0)
            uc.write(h(SpinCmd((50, 50, 50, 50))))  # the host's answer to that frame
            time.sleep(0.01)
            emu._on_tick(3, 1, 0)  # tick j + 1 = 3 reads it and writes it
            assert emu.plant.motor_cmd[0] == pytest.approx(50 * 4.0)
    finally:
        emu.close()


def test_config_refuses_bad_values():
    with pytest.raises(ValueError, match="uc_phase_ms"):
        EmulatorConfig("/tmp/a", "/tmp/b", uc_phase_ms=4)
    for bad in (19, 1001, 100.0):
        with pytest.raises(ValueError, match="uc_cmd_timeout_ms"):
            EmulatorConfig("/tmp/a", "/tmp/b", uc_cmd_timeout_ms=bad)
    with pytest.raises(ValueError, match="below the ground"):
        EmulatorConfig("/tmp/a", "/tmp/b", start_p_W=(0.0, 0.0, -1.0))
    with pytest.raises(ValueError, match="vehicle"):
        EmulatorConfig("/tmp/a", "/tmp/b", vehicle="a/b")
    with pytest.raises(ValueError, match="different"):
        EmulatorConfig("/tmp/a", "/tmp/a")


# -- pty endpoint -----------------------------------------------------------------------------
def test_pty_without_reader_discards_and_never_blocks(tmp_path):
    port = PtyPort(str(tmp_path / "dev" / "imu"))
    port.open()
    try:
        assert os.readlink(port.link_path) == port.slave_path
        # never blocks: the master is non-blocking (a blocking write on a full pty would
        # hang here); how long the writes took is printed, not judged
        assert not os.get_blocking(port.master_fd)
        t0 = time.monotonic()
        port.read()
        assert not port.reader_attached
        for _ in range(10_000):  # 210 kB: ten times the pty buffer
            assert port.write(bytes(21))
        print(f"\n10000 writes without a reader: {(time.monotonic() - t0) * 1e3:.1f} ms")
        assert port.writes_no_reader == 10_000
        with serial.Serial(port.link_path, 250000, timeout=0) as ser:
            assert ser.in_waiting == 0  # nothing stale waiting for a late reader
            port.read()
            assert port.reader_attached and port.attaches == 1
            port.write(b"\xa5\x5a")
            time.sleep(0.01)
            assert ser.read(10) == b"\xa5\x5a"
            ser.write(b"hello")
            time.sleep(0.01)
            assert port.read() == b"hello"
            # a reader that does not read: the buffer fills, writes drop, nothing blocks
            t0 = time.monotonic()
            ok = sum(port.write(bytes(21)) for _ in range(5000))
            print(f"5000 writes to a reader that does not read: "
                  f"{(time.monotonic() - t0) * 1e3:.1f} ms")
            assert port.write_drops > 0 and ok + port.write_drops == 5000
    finally:
        port.close()
    assert not os.path.lexists(port.link_path)


def test_pty_replaces_a_stale_link_and_refuses_other_files(tmp_path):
    link = tmp_path / "uc"
    os.symlink("/dev/pts/999999", link)  # left by a dead emulator
    port = PtyPort(str(link))
    port.open()
    assert os.readlink(link) == port.slave_path
    port.close()
    link.write_text("not a link")
    with pytest.raises(PortError, match="not a symlink"):
        PtyPort(str(link)).open()
    link.unlink()
    os.symlink(str(tmp_path), link)  # a link to something real that is not a pty
    with pytest.raises(PortError, match="not to a pty"):
        PtyPort(str(link)).open()


# -- EmulatedBoards stepped by hand (ptys, no timer, no Zenoh) ---------------------------------
def _hand_stepped(tmp_path, **kw):
    from holofc.params import Params
    from holofc.sim.world.emulate import EmulatedBoards

    emu = EmulatedBoards(Params(), EmulatorConfig(str(tmp_path / "imu"), str(tmp_path / "uc"),
                                                  **kw))
    emu.imu_port.open()
    emu.uc_port.open()
    return emu


def _arm_then_spin_cmd_120_ms_late(emu, uc):
    """ARM read at tick 0; a SPIN_CMD then waits while the next wake-up comes 120 ms late."""
    h = Host()
    uc.write(h(Arm()))
    time.sleep(0.01)
    emu._on_tick(0, 1, 0)
    assert emu.uc.state == UcState.ARMED
    uc.write(h(SPIN))
    time.sleep(0.01)
    emu._on_tick(60, 60, 0)


def test_a_late_wakeup_steps_every_elapsed_period_and_applies_bytes_last(tmp_path):
    emu = _hand_stepped(tmp_path)
    try:
        with serial.Serial(emu.uc_port.link_path, 250000, timeout=0) as uc:
            _arm_then_spin_cmd_120_ms_late(emu, uc)  # the board timed out before the bytes
            assert emu.plant.t_s == pytest.approx(61 * 0.002)
            assert emu.late_wakeups == 1 and emu.uc.state == UcState.STOPPED_TIMEOUT
            assert emu.imu_data_emitted == 30  # IMU_DATA at 4, 8, ..., 120 ms: all sent
    finally:
        emu.close()


def test_a_widened_command_timeout_rides_out_the_same_late_wakeup(tmp_path):
    """uc_cmd_timeout_ms = 300 (the demo tests' setting on this VM): the same 120 ms late
    wake-up leaves the board ARMED and the SPIN_CMD that waited reaches the motors; 300 ms
    without a command still stops them."""
    emu = _hand_stepped(tmp_path, uc_cmd_timeout_ms=300)
    try:
        with serial.Serial(emu.uc_port.link_path, 250000, timeout=0) as uc:
            _arm_then_spin_cmd_120_ms_late(emu, uc)
            assert emu.uc.state == UcState.ARMED and emu.uc.timeouts == 0
            assert emu.plant.motor_cmd[0] == pytest.approx(SPIN.spin_code[0] * 4.0)
            emu._on_tick(209, 149, 0)  # 418 ms: 298 ms after the command, read at 120 ms
            assert emu.uc.state == UcState.ARMED
            emu._on_tick(210, 1, 0)  # 300 ms after it
            assert emu.uc.state == UcState.STOPPED_TIMEOUT and emu.uc.timeouts == 1
    finally:
        emu.close()


def test_a_diverged_plant_stops_physics_and_sends_invalid_mocap(tmp_path):
    emu = _hand_stepped(tmp_path)
    try:
        emu._on_tick(0, 1, 0)
        emu.plant.y[3] = float("nan")
        for k in range(1, 20):
            emu._on_tick(k, 1, 0)
        assert emu.diverged and emu.tick_errors == 0
        assert emu.sensor_errors >= 4 and emu.mocap_published >= 3
        assert emu.summary()["plant"]["diverged"] is True
    finally:
        emu.close()


def test_same_seed_same_sensor_noise_whatever_the_faults(tmp_path):
    a = _hand_stepped(tmp_path / "a", seed=7)
    b = _hand_stepped(tmp_path / "b", seed=7,
                      faults=FaultPlan(corrupt_rate=0.1, drop_rate=0.5))
    try:
        for k in range(50):
            a._on_tick(k, 1, 0)
            b._on_tick(k, 1, 0)
        assert a.sensors.imu(a.plant)[0].tolist() == b.sensors.imu(b.plant)[0].tolist()
    finally:
        a.close()
        b.close()


# -- uC board: properties over arbitrary traffic ----------------------------------------------
_MSGS = st.sampled_from([Arm(), Disarm(), Stop(), SPIN, SpinCmd((0, 0, 0, 0)),
                         TiltCmd((0, 1023, 512, 7))])
_CHUNK = st.tuples(st.integers(0, 60),  # ms since the last step
                   st.lists(st.one_of(_MSGS, st.binary(max_size=12)), max_size=4),
                   st.booleans())        # corrupt one byte of the chunk


@settings(max_examples=200, deadline=None)
@given(st.lists(_CHUNK, max_size=40))
def test_uc_board_invariants_under_any_traffic(chunks):
    uc, h = UcBoard(), Host()
    now = 0
    uc.step(now)
    for dt_ms, items, corrupt in chunks:
        now += dt_ms
        data = bytearray(b"".join(h(x) if not isinstance(x, bytes) else x for x in items))
        if corrupt and data:
            data[len(data) // 2] ^= 0x04
        before = uc.state
        arms_before = uc.decoder.counters.ok
        out = uc.step(now, bytes(data))
        # motors turn only when ARMED, and then within 100 ms of the last SPIN_CMD / ARM
        if uc.state != UcState.ARMED:
            assert out.motor_code == (0, 0, 0, 0)
        else:
            assert now - uc.last_cmd_ms < UcBoard.CMD_TIMEOUT_MS
        # STOPPED_CMD is left only through an accepted frame (an ARM)
        if before == UcState.STOPPED_CMD and uc.decoder.counters.ok == arms_before:
            assert uc.state == UcState.STOPPED_CMD
        # every UC_STATUS decodes and carries the state it reports
        for msg in statuses(out):
            assert msg.state in tuple(UcState)


def test_start_freezes_the_start_up_objects_before_the_timer_is_armed(tmp_path, monkeypatch):
    """The collection takes ~28 ms here: done after the timer was armed (before this fix)
    it made the first tick 17-38 ms late, the emulator's worst lateness in every demo."""
    import asyncio
    import socket

    import holofc.io.rt as rt
    from holofc.io.rt import RtResult
    from holofc.params import Params
    from holofc.sim.world.emulate import EmulatedBoards

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    emu = EmulatedBoards(Params(), EmulatorConfig(
        str(tmp_path / "imu"), str(tmp_path / "uc"), zenoh_listen=(f"tcp/127.0.0.1:{port}",)))
    seen = []
    monkeypatch.setattr(rt, "freeze_gc",
                        lambda: seen.append(emu.timer) or RtResult("gc", True, "test"))

    async def main():
        emu.start(freeze_gc=True)
        emu.close()

    asyncio.run(main())
    assert seen == [None]  # frozen once, with no timer armed yet
    assert any(r.name == "gc" for r in emu.rt_results)


def test_a_tilted_touchdown_rolls_level_on_the_gear_with_its_heading_and_gyro():
    """The plant's ground: a body that touches down tilted 0.085 rad at heading 0.8 rad is
    rolled level by the gear at Plant.GEAR_LEVELLING_RAD_S, its heading kept, and its
    omega_B is the rotation the attitude goes through (finite differences of R_WB), so
    the estimator's gyro propagation and the next poses agree. (It was set level and to
    heading 0 in one step: a jump off the mocap gate, the mocap_jump failsafe.)"""
    from scipy.spatial.transform import Rotation

    from holofc.model.so3 import exp_so3, rot_z
    from holofc.params import Params
    from holofc.sim.plant.plant import Plant
    from holofc.sim.world.world import EmulatedWorld

    plant = EmulatedWorld(Params(), sensor_noise=False).plant
    plant.ground_z_m = 0.0
    R0 = rot_z(0.8) @ exp_so3([0.08, -0.03, 0.0])
    plant.set_state(np.zeros(3), np.array([0.0, 0.0, -0.3]), R0, np.zeros(3), np.zeros(4),
                    np.zeros(4))
    dt = 5e-4
    tilts, rates = [], []
    heading0 = None
    for k in range(100):
        R_a, w_a = plant.R_WB.copy(), plant.omega_B.copy()
        plant.step(dt, 1)
        R_b = plant.R_WB.copy()
        assert plant.on_ground
        zb = R_b[:, 2]
        tilts.append(float(np.arccos(min(1.0, zb[2]))))
        # heading: R_WB = S Rz(h), S the swing that tilts e_z onto z_B about e_z x z_B
        ax = np.cross([0.0, 0.0, 1.0], zb)
        swing = (Rotation.from_rotvec(ax / np.linalg.norm(ax) * np.arccos(min(1.0, zb[2])))
                 if np.linalg.norm(ax) > 1e-12 else Rotation.identity())
        twist = swing.as_matrix().T @ R_b
        h = float(np.arctan2(twist[1, 0], twist[0, 0]))
        heading0 = h if heading0 is None else heading0
        assert abs(h - heading0) < 1e-6
        # the rotation over the step as the gyro says (omega_B) and as R_WB changed
        turn_B = Rotation.from_matrix(R_a.T @ R_b).as_rotvec() / dt
        rates.append(float(np.linalg.norm(turn_B)))
        if k > 0:     # the gyro's rate (set by the last contact) is the turn of this step
            np.testing.assert_allclose(turn_B, w_a, atol=1e-3)
    tilt = np.array(tilts)
    tilt0 = np.arccos(R0[2, 2])
    # the touchdown step sets the gear's rate; the next ones turn at it
    assert tilt[0] == pytest.approx(tilt0, abs=1e-9)
    assert tilt[1] == pytest.approx(tilt0 - Plant.GEAR_LEVELLING_RAD_S * dt, abs=1e-5)
    assert np.all(np.diff(tilt) <= 1e-9) and tilt[-1] < 1e-9     # level after ~30 ms
    assert max(rates) <= Plant.GEAR_LEVELLING_RAD_S * 1.01
    assert np.array_equal(plant.omega_B, np.zeros(3))
