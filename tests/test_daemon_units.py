"""Flight-core pieces without ports: link adapters, mocap checks, dead reckoning, landing
references, timing statistics, the flight log's column set, and the core's ticks on bytes."""

import math

import numpy as np
import pytest
from core_rig import CoreRig

from holofc.control.tracking import Reference
from holofc.core.pipeline import FlightCore
from holofc.daemon import logrow
from holofc.daemon.config import config_from_dict
from holofc.daemon.links import DeadReckoner, ImuInput, MocapInput, RateFromPose, UcLink
from holofc.daemon.reference import HermiteMove, land_in_place, return_and_land
from holofc.daemon.supervisor import Action, State
from holofc.daemon.telemetry import Stat, TimingStats
from holofc.model.so3 import exp_so3, rot_x, rot_z
from holofc.params import Params
from holofc.protocol import mocap
from holofc.protocol.framing import Encoder, FrameDecoder, Link
from holofc.protocol.messages import ImuStatus, SpinCmd, Stop, TiltCmd, UcStatus
from holofc.protocol.scales import imu_data_from_si


def test_imu_input_decodes_to_si_and_counts_garbage():
    imu = ImuInput()
    enc = Encoder(Link.IMU_TO_HOST)
    msg, _ = imu_data_from_si([0.1, -0.2, 0.0, 0.3], [400.0, 404.0, 0.0, 1000.0],
                              [0.5, -0.25, 1.0])
    imu.on_bytes(b"\x00\x13" + enc.encode(msg), 123)
    assert imu.n_data == 1 and imu.t_ns == 123
    np.testing.assert_allclose(imu.alpha_rad, [0.1, -0.2, 0.0, 0.3], atol=2e-3)
    np.testing.assert_allclose(imu.wbar_rad_s, [400.0, 404.0, 0.0, 1000.0], atol=2.0)
    np.testing.assert_allclose(imu.omega_B_rad_s, [0.5, -0.25, 1.0], atol=0.008)
    bad = bytearray(enc.encode(msg))
    bad[8] ^= 0x40
    imu.on_bytes(bytes(bad), 200)
    imu.on_bytes(enc.encode(ImuStatus(1, 2, 3, 4, 5, 6)), 300)
    c = imu.counters()
    assert imu.n_data == 1 and c["crc_errors"] == 1 and c["garbage_bytes"] >= 2
    assert imu.status is not None and imu.t_status_ns == 300
    imu.on_bytes(Encoder().encode(SpinCmd((1, 2, 3, 4))), 400)  # wrong direction
    assert imu.counters()["wrong_type"] == 1


def test_uc_link_frames_status_and_refusals():
    uc = UcLink()
    sent = []
    uc.write = lambda b: sent.append(b) or True
    assert uc.send_spin([450.0, -450.0, 1030.0, 0.0], 77) is True
    assert uc.t_spin_ok_ns is None and uc.frames_sent == 0  # handed over, not written yet
    uc.confirm(True)
    assert uc.t_spin_ok_ns == 77 and uc.spin_saturated == 1 and uc.frames_sent == 1
    assert uc.send_tilt([0.0, 0.1, -0.1, 2.0]) is True and uc.tilt_saturated == 1
    assert uc.send_spin([math.nan, 0.0, 0.0, 0.0], 88) is None and uc.encode_refused == 1
    uc.send_stop()
    uc.confirm(True)
    frames = FrameDecoder().feed(b"".join(sent))
    assert [type(f.msg) for f in frames] == [SpinCmd, TiltCmd, Stop]
    assert [f.seq for f in frames] == [0, 1, 2]  # one SEQ for every frame sent
    assert frames[0].msg.spin_code == (113, 113, 255, 0)  # 112.5 rounds half up
    # both due: one write, the same bytes as send_spin then send_tilt
    other = UcLink()
    other.encoder = Encoder(Link.HOST_TO_UC, seq=uc.encoder.next_seq)
    ref = []
    other.write = lambda b: ref.append(b) or True
    sent.clear()
    w, a = [450.0, -300.0, 2000.0, 10.0], [0.0, 0.1, -0.1, 2.0]
    assert uc.send_spin_tilt(w, a, 80) == (True, True) and len(sent) == 1
    uc.confirm(True)
    other.send_spin(w, 80)
    other.send_tilt(a)
    assert sent[0] == b"".join(ref) and uc.t_spin_ok_ns == 80
    assert uc.frames_sent == 5 and uc.spin_saturated == 2 and uc.tilt_saturated == 2
    assert uc.send_spin_tilt([math.nan] * 4, a, 81) == (None, True)
    uc.confirm(True)
    assert uc.t_spin_ok_ns == 80
    uc.write = lambda b: False
    assert uc.send_spin([0.0] * 4, 99) is False and uc.t_spin_ok_ns == 80
    assert uc.frames_failed == 1
    assert uc.send_spin_tilt(w, a, 99) == (False, False) and uc.frames_failed == 3
    uc.write = lambda b: True   # taken, but the shell reports the write failed
    assert uc.send_spin([0.0] * 4, 100) is True
    uc.confirm(False)
    assert uc.frames_failed == 4 and uc.t_spin_ok_ns == 80
    status = Encoder().encode(UcStatus(1, 1, 1, 2, 10, 0, 0))
    uc.on_state(True, "opened")
    uc.on_bytes(status[:7], 1000)
    assert uc.state == -1
    uc.flush_if_idle(2000, 10_000)  # not idle long enough: kept
    uc.on_bytes(status[7:], 3000)
    assert uc.state == 1 and uc.t_status_ns == 3000
    uc.on_state(False, "gone")
    assert uc.state == -1  # unknown until the board reports again


def test_mocap_input_rejects_by_reason_and_maps_the_senders_clock():
    m = MocapInput(late_s=0.05)
    now = 10_000_000_000
    offset = 5_000_000_000  # the sender's clock is 5 s behind ours

    def put(seq, t_cap, arrival, valid=True, payload=None, t_now=None):
        return m.on_payload(payload if payload is not None else
                            mocap.encode(seq, t_cap, [0.1, 0.2, 0.3], [1.0, 0.0, 0.0, 0.0],
                                         valid), arrival, arrival if t_now is None else t_now)

    p = put(1, now - offset, now + 400_000)
    assert p is not None and m.t_local_ns == now + 400_000  # first offset: this latency
    p = put(2, now - offset + 5_000_000, now + 5_200_000)  # faster transport this time
    assert p is not None and m.offset_ns == offset + 200_000
    assert put(2, now - offset + 10_000_000, now + 10_300_000) is None  # same seq
    assert put(3, now - offset + 4_000_000, now + 10_400_000) is None  # older capture
    assert put(4, now - offset + 15_000_000, now + 15_300_000, valid=False) is None
    assert put(5, 0, 0, payload=b"\x01" * 44) is None
    assert put(6, 0, 0, payload=b"short") is None
    # waited 60 ms in the queue: the loop stalled
    assert put(7, now - offset + 20_000_000, now, t_now=now + 60_000_000) is None
    assert m.rejected == {"decode": 2, "invalid": 1, "duplicate": 1, "out_of_order": 1,
                          "late": 1, "stamp": 0}
    assert m.n_rejected == 6 and m.last_error == "mocap pose is 5 bytes, expected 44"


def test_a_pose_stamped_off_the_senders_clock_changes_nothing_and_a_step_resyncs():
    """One pose an hour ahead (or behind) is refused ("stamp") and later poses are taken
    as before; a step of the sender's clock is followed after resync_n poses agree."""
    m = MocapInput(late_s=0.05, resync_n=10)
    t, period = 1_000_000_000, 5_000_000
    cap = 7_000_000_000  # the sender's clock

    def pose(seq, t_cap, t_arr):
        return m.on_payload(mocap.encode(seq, t_cap, [0.0, 0.0, 1.0], [1, 0, 0, 0]), t_arr, t_arr)

    for k in range(5):
        assert pose(k, cap + k * period, t + k * period + 150_000) is not None
    k = 5
    for ahead in (3600 * 10**9, -600 * 10**9):  # an hour ahead, ten minutes behind
        assert pose(100 + k, cap + k * period + ahead, t + k * period + 150_000) is None
        k += 1
        assert pose(k, cap + k * period, t + k * period + 150_000) is not None
        k += 1
    assert m.rejected["stamp"] == 2 and m.clock_steps == 0
    local = m.t_local_ns
    cap -= 40 * 10**9  # the sender's clock steps 40 s back
    results = [pose(k + j, cap + (k + j) * period, t + (k + j) * period + 150_000)
               for j in range(12)]
    assert results[:9] == [None] * 9 and all(r is not None for r in results[9:])
    assert m.clock_steps == 1 and m.rejected["stamp"] == 2 + 9
    # after the resync, local times go on from where they were (one period apart)
    assert m.t_local_ns - local == pytest.approx((9 + 3) * period + 0, abs=period)


def test_rate_from_pose_recovers_a_constant_rate():
    r = RateFromPose(200.0, 60.0)
    w = np.array([0.4, -0.3, 1.2])
    R = np.eye(3)
    for k in range(200):
        r.on_pose(k * 0.005, R.ravel().tolist())
        R = R @ exp_so3(w * 0.005)
    np.testing.assert_allclose(r.omega_B_rad_s, w, atol=1e-4)


def test_dead_reckoner_integrates_gyro_and_acceleration():
    d = DeadReckoner()
    d.start(0.0, [0.0, 0.0, 1.0], [0.5, 0.0, 0.0], rot_z(0.3))
    w = np.array([0.2, -0.1, 0.4])
    R = rot_z(0.3)
    for k in range(1, 251):
        d.advance(k * 0.002, w, [0.0, 0.0, -2.0])
        R = R @ exp_so3(w * 0.002)
    np.testing.assert_allclose(d.R, R, atol=1e-12)
    np.testing.assert_allclose(d.v, [0.5, 0.0, -1.0], atol=1e-12)
    np.testing.assert_allclose(d.p, [0.25, 0.0, 1.0 - 0.25], atol=2e-3)  # 0.5 a t^2, Euler


def test_hermite_move_joins_the_start_c3_and_ends_at_rest():
    m = HermiteMove([0.0, 0.0, 1.0], [1.0, 0.5, 0.0], [0.2, 0.0, -0.1], [0.0, 0.0, 3.0],
                    [2.0, 0.0, 0.5], rot_x(0.2), np.eye(3), 2.0)
    r0, rp, rm = Reference(), Reference(), Reference()
    m.fill(0.0, r0)
    np.testing.assert_allclose([r0.p_W, r0.v_W, r0.a_W, r0.j_W],
                               [[0, 0, 1], [1, 0.5, 0], [0.2, 0, -0.1], [0, 0, 3]], atol=1e-12)
    m.fill(2.0, r0)
    np.testing.assert_allclose(r0.p_W, [2.0, 0.0, 0.5], atol=1e-12)
    np.testing.assert_allclose([r0.v_W, r0.a_W, r0.j_W], 0.0, atol=1e-9)
    np.testing.assert_allclose(r0.R_WD, np.eye(3), atol=1e-12)
    h = 1e-5
    for t in (0.3, 1.0, 1.7):
        m.fill(t, r0)
        m.fill(t + h, rp)
        m.fill(t - h, rm)
        np.testing.assert_allclose((rp.p_W - rm.p_W) / (2 * h), r0.v_W, atol=1e-7)
        np.testing.assert_allclose((rp.v_W - rm.v_W) / (2 * h), r0.a_W, atol=1e-6)
        np.testing.assert_allclose((rp.a_W - rm.a_W) / (2 * h), r0.j_W, atol=1e-5)


def test_landing_plans():
    plan = land_in_place([1.0, 2.0, 1.5], [0.4, 0.0, 0.0], rot_z(0.7) @ rot_x(0.1), 0.0,
                         brake_s=1.0, descent_speed_m_s=0.5, margin_m=0.05, hold_s=0.0)
    r = Reference()
    assert plan.sample(plan.duration_s, r) == "descend"
    np.testing.assert_allclose(r.p_W, [1.2, 2.0, -0.05], atol=1e-12)
    np.testing.assert_allclose(r.R_WD, rot_z(0.7), atol=1e-12)  # level, heading kept
    ts = np.linspace(0, plan.duration_s, 2001)
    vz = []
    for t in ts:
        plan.sample(t, r)
        vz.append(r.v_W[2])
    assert max(-v for v in vz) == pytest.approx(0.5, rel=0.01)  # the peak descent speed
    now = Reference()
    now.p_W[:] = [0.5, 0.0, 1.0]
    now.v_W[:] = [0.3, 0.1, 0.0]
    plan = return_and_land(now, [0.0, 0.0, 1.0], 0.0, return_s=2.0, land_s=3.0)
    assert plan.sample(0.0, r) == "return" and np.allclose(r.v_W, [0.3, 0.1, 0.0])
    assert plan.sample(plan.duration_s, r) == "landed"
    np.testing.assert_allclose(r.p_W, [0.0, 0.0, 0.0], atol=1e-12)


def test_timing_statistics():
    st = Stat(4, n_bins=100)
    for v in range(10):
        st.add(v)
    assert sorted(st.ring()) == [6, 7, 8, 9]
    h = Stat(0, n_bins=100)
    for us in range(1, 101):
        h.add(us * 1000)
    h.add(10**9)  # beyond the last bin: clipped there, max exact
    assert h.percentile_us(50, False) == pytest.approx(50.5, abs=1.0)
    assert h.summary(False)["max"] == 1e6 and h.summary(True)["max"] == 1e6
    h.start_flight()
    assert h.n(True) == 0 and h.n(False) == 101
    ts = TimingStats(500.0)
    ts.add_period(5000)
    ts.add_compute(100_000)
    ts.add_missed(2)
    s = ts.last_second()
    assert s["period_error_us"]["max"] == 5.0 and s["deadline_misses"] == 2
    ts.start_flight()
    assert ts.report(flight=True)["deadline_misses"] == 0
    assert ts.report(flight=False)["deadline_misses"] == 2


def test_compiled_stat_add_is_its_definition():
    """holofc._native.stat_add (holofc/_shell.c) leaves a Stat's buffer as the Python
    definition does, value for value (ring wrap-around, clipping, negatives skipped)."""
    from holofc.daemon import telemetry

    nat = pytest.importorskip("holofc._native")
    rng = np.random.default_rng(4)
    a, b = Stat(7, n_bins=50), Stat(7, n_bins=50)
    c, d = Stat(0, n_bins=3), Stat(0, n_bins=3)
    for v in rng.integers(-2000, 80_000, 500).tolist():
        nat.stat_add(a.buf, v, c.buf, v // 7)
        telemetry._stat_add_py(b.buf, v, d.buf, v // 7)
    assert a.buf == b.buf and c.buf == d.buf
    with pytest.raises(ValueError):
        nat.stat_add(bytearray(16), 3)
    with pytest.raises(TypeError):
        nat.stat_add(a.buf)


def test_compiled_state_json_is_its_definition():
    """holofc._native.state_json (holofc/_shell.c) writes telemetry/state as its Python
    definition does; json reads it back, to 9 significant digits."""
    import json
    import math

    from holofc.daemon.telemetry import state_json_py

    nat = pytest.importorskip("holofc._native")
    rng = np.random.default_rng(5)
    floats = [*(rng.standard_normal(200) * 10.0 ** rng.integers(-12, 12, 200)).tolist(),
              0.0, -0.0, 1.0, 452.0, 1e16, 1e-320, 5e-324, math.nan, -math.inf]
    obj = {"f": floats, "n": [0, -3, 2**70, True, False, None], "nested": {"t": (1.5, "a")},
           "s": "x\n\t\"\\\x01\x7f\u00e9\U0001f600", "np": np.float64(0.1), "arr": np.arange(3)}
    dflt = lambda o: o.tolist()  # noqa: E731
    assert nat.state_json(obj, dflt) == state_json_py(obj, dflt)
    back = json.loads(nat.state_json(obj, dflt))
    for x, y in zip(back["f"], floats, strict=True):
        if math.isfinite(y):
            assert isinstance(x, float) and x == pytest.approx(y, rel=5e-9, abs=0)
        else:
            assert x is None
    assert back["s"] == obj["s"] and back["arr"] == [0, 1, 2]
    for bad in ({1: 2}, {"x": object()}):
        with pytest.raises(TypeError):
            nat.state_json(bad)
        with pytest.raises(TypeError):
            state_json_py(bad)


def test_log_columns_are_unique_and_grouped():
    assert len(set(logrow.COLUMNS)) == len(logrow.COLUMNS)
    assert logrow.COLUMNS[logrow.slice_of("p")] == ["p_x", "p_y", "p_z"]
    assert logrow.COLUMNS[logrow.col("param_gen")] == "param_gen"
    assert {"idle", "takeoff", "eight", "land", "brake", "descend"} <= set(logrow.PHASE_CODES)


def test_the_core_on_bytes_arms_flies_and_kills():
    """The core's ticks on real frames: IMU_DATA every other tick, a pose every 2.5 ticks,
    UC_STATUS at 10 Hz; the bytes it sends decode to ARM, SPIN_CMD at 250 Hz, TILT_CMD at
    55 Hz, STOP; the rows it makes fill the flight log's columns."""
    # the rig's tilt readings are constant: no pre-takeoff servo identification on them
    # (tests/test_servo_preflight.py flies that)
    p = Params()
    p = p.replace(controller=p.controller.replace(smith_preflight_ident=False))
    rig = CoreRig(FlightCore(config_from_dict({"log": {"dir": "/nonexistent"}}), p))
    d = rig.core
    imu_enc, uc_enc = Encoder(Link.IMU_TO_HOST), Encoder(Link.UC_TO_HOST)
    msg, _ = imu_data_from_si([0.0] * 4, [450.0] * 4, [0.0] * 3)
    rig.inp.links += [(0, "imu", True, "opened"), (0, "uc", True, "opened")]
    rows = []

    def ticks(n, board_state=1):
        for _ in range(n):
            t = rig.t_ns
            if rig.tick % 2 == 0:
                rig.inp.imu.append((t, imu_enc.encode(msg)))
            if rig.tick % 5 in (1, 3):
                # a pose's last bits change as a real one's do (a frozen stream is
                # refused in flight: the estimator's _screen)
                rig.inp.mocap.append((t, mocap.encode(rig.tick, t, [1e-7 * (rig.tick % 13),
                                                                    0.0, 0.0],
                                                      [1, 0, 0, 0])))
            if rig.tick % 50 == 0:
                rig.inp.uc.append((t, uc_enc.encode(UcStatus(board_state, 1, 1, 0, 0, 0, 0,
                                                                    vbat_mv=15800))))
            out = rig.step()
            if out.row is not None:
                rows.append(out.row)

    ticks(50, board_state=0)
    assert d.requests.command("arm", {}) == (True, "")
    ticks(1)
    assert d.logging and rig.out.row is not None
    ticks(50)  # the board reports ARMED
    assert d.requests.command("fly", {"scenario": "hover", "duration_s": 2.0}) == (True, "")
    rig.tx.clear()
    ticks(500)  # one second
    assert d.sup.state is State.FLYING and d.phase in ("idle", "takeoff")
    frames = FrameDecoder().feed(b"".join(b for _, b in rig.tx))
    kinds = [type(f.msg).__name__ for f in frames]
    assert kinds.count("SpinCmd") == 250 and 54 <= kinds.count("TiltCmd") <= 56
    assert d.requests.command("kill", {}) == (True, "")
    rig.tx.clear()
    ticks(1)
    kinds = [type(f.msg).__name__ for f in FrameDecoder().feed(rig.tx[0][1])]
    assert kinds == ["SpinCmd", "Stop"]  # at the next tick: spin 0, then STOP
    assert FrameDecoder().feed(rig.tx[0][1])[0].msg.spin_code == (0, 0, 0, 0)
    assert d.sup.action is Action.STOP
    assert d.requests.command("disarm", {})[0] is True
    ticks(1)
    assert not d.logging and rig.out.log_close
    assert all(len(r) == logrow.CORE_COLUMNS for r in rows)
    states = {r[logrow.col("state")] for r in rows}
    assert states == {State.ARMED, State.FLYING, State.KILLED}
    # IMU frames were consumed on even ticks: the spin commands stay there
    assert d._spin_parity == 0 and d.spin_rephases == 1


def test_a_slow_first_pose_does_not_make_the_next_ones_early():
    """The first pose 15 ms in transit, the next ones 0.1 ms: the clock offset comes down
    1 ms a pose, so the poses' local spacing never drops under half a period. (30 ms,
    beyond step_tol, would count as a stamp off the sender's clock until 10 agree.)"""
    rig = CoreRig(FlightCore(config_from_dict({"log": {"enabled": False}}), Params()))
    period = 5_000_000
    for k in range(20):
        t_cap = k * period
        lat = 15_000_000 if k == 0 else 100_000
        rig.t_ns = t_cap + lat + 10_000
        rig.inp.mocap.append((t_cap + lat, mocap.encode(k, t_cap, [0.0, 0.0, 0.0],
                                                         [1, 0, 0, 0])))
        rig.step()
    c = rig.core.stack.estimator.counters
    assert c.rejected_early == 0 and c.accepted == 20
