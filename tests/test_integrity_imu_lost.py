"""Issue 21: the IMU lost while the mocap attitude is refused, and the RC kill's verdict.

Campaign 2026 flights 14, 144 and 811 lost the vehicle: a yaw lie (the poses' attitude
refused, their position taken), then an IMU stall or link loss; the attitude came from
pose rates that were differences of the gyro prediction itself, nothing measured it,
and the vehicle flipped. Now the poses' tilt (untouched by a world yaw offset) is taken
with their yaw brought back by the held offset (PoseEstimator._tilt_only). Lockstep
flights of a few seconds each; they fail with the tilt not taken (checked when written:
GYRO_LOST_WINDOW_S = -inf loses each).
"""

from __future__ import annotations

import math

import pytest

from holofc.control.estimator import PoseEstimator
from holofc.model.so3 import quat_to_R_rows
from holofc.params import GAIN_PRESETS, Params
from holofc.sim.campaign.campaign import FaultSpec, _judge_kill
from holofc.sim.lockstep import CoreFaults, LockstepConfig, run_lockstep
from holofc.sim.world.emu_faults import FaultPlan

MISSION = {"idle_s": 0.5, "takeoff_s": 2.5, "settle_s": 0.5, "ramp_s": 1.0, "land_s": 2.5}


@pytest.fixture(scope="module")
def params():
    p = Params()
    return p.replace(controller=p.controller.replace(gains_preset="realistic"),
                     gains=GAIN_PRESETS["realistic"])


def _fly(params, yaw_rad, imu, realism=None, seed=1, scenario="hover"):
    """A yaw lie from 5 s for 7 s; imu = ("stall" | "link", t, d): the IMU lost."""
    how, t, d = imu
    stalls = ((t, d),) if how == "stall" else ()
    losses = (("imu", t, d),) if how == "link" else ()
    cfg = LockstepConfig(scenario=scenario, duration_s=8.0, seed=seed, mission=dict(MISSION),
                         faults=FaultPlan(stalls=stalls),
                         core_faults=CoreFaults(mocap=(("yaw", 5.0, yaw_rad, 7.0),),
                                                link_losses=losses), realism=realism)
    return run_lockstep(cfg, params)


@pytest.mark.parametrize("yaw_rad, imu, realism, seed", [
    (2.6, ("stall", 6.5, 0.9), None, 1),          # flight 14: 2.6 rad, a 0.89 s stall
    (-1.7, ("link", 6.5, 0.31), None, 1),         # flight 144: -1.7 rad, a 0.31 s loss
    (-3.0, ("stall", 6.5, 0.9), "flight", 1),
    (2.0, ("link", 11.0, 0.5), "flight", 1042),   # the tilt step after 6 s of gyro drift
])
def test_a_yaw_lie_then_the_imu_lost_lands_it(params, yaw_rad, imu, realism, seed):
    r = _fly(params, yaw_rad, imu, realism, seed)
    tr = r.truth
    assert r.outcome == "landed_failsafe", r.reason
    assert "mocap_attitude" in r.counters["faults"]
    assert tr["attitude_error_max_rad"] < 0.5, tr["attitude_error_max_rad"]
    assert tr["motors_stopped"]["height_m"] < 0.05, tr["motors_stopped"]
    assert all(t["speed_m_s"] < 1.0 for t in tr["touchdowns"]), tr["touchdowns"]
    est = r.counters["estimator"]
    # the tilt was what measured the attitude while the gyros were missing
    assert est["tilt_taken"] >= 0.8 * imu[2] * 200, est
    assert est["reanchored"] == 0   # the lying track was never re-anchored on


def _R(yaw, roll):
    """R_WB = R_z(yaw) R_x(roll), rows."""
    cy, sy, cr, sr = math.cos(yaw), math.sin(yaw), math.cos(roll), math.sin(roll)
    return [cy, -sy * cr, sy * sr, sy, cy * cr, -cy * sr, 0.0, sr, cr]


def test_tilt_only_takes_the_tilt_and_keeps_the_yaw_offset_held():
    est = PoseEstimator()
    P = _R(0.3, 0.02)                           # the estimate: yaw 0.3, roll 0.02
    truth = _R(0.31, 0.05)                      # the vehicle
    lie = _R(0.31 + 2.6, 0.05)                  # q_z(2.6) R: a world yaw lie
    # first pose of the run: the offset learned (2.61 rad), the yaw the estimate's
    R1 = est._tilt_only(0.0, P, lie, 0.2)
    assert est.att_step and est._yaw_off_rad == pytest.approx(2.61, abs=1e-9)
    assert R1[6:9] == pytest.approx(truth[6:9], abs=1e-12)          # the pose's tilt
    assert math.atan2(R1[3], R1[0]) == pytest.approx(0.3, abs=1e-9)  # the estimate's yaw
    # the vehicle yaws 0.1 rad on: the estimate follows the mocap's rotation
    est.att_step = False
    R2 = est._tilt_only(0.005, R1, _R(0.41 + 2.6, 0.05), 0.2)
    assert not est.att_step
    assert math.atan2(R2[3], R2[0]) == pytest.approx(0.4, abs=1e-9)
    # a flip changes the tilt: not taken (nothing measures attitude)
    R3 = est._tilt_only(0.01, R2, _R(0.41, 0.05 + 2.0), 0.2)
    assert R3 is R2 and est.counters.tilt_refused == 1
    assert est.t_att_unmeasured_s == 0.01
    # a rotation matrix still (orthonormal rows)
    for i in range(3):
        for j in range(3):
            d = sum(R2[3 * i + k] * R2[3 * j + k] for k in range(3))
            assert d == pytest.approx(1.0 if i == j else 0.0, abs=1e-12)


def test_quat_rows_agree_with_the_test_rotation():
    # _R's convention is R_WB's (holofc.model.so3): q = (cos y/2, 0, 0, sin y/2) is R_z(y)
    y = 0.7
    assert quat_to_R_rows(math.cos(y / 2), 0.0, 0.0, math.sin(y / 2)) == pytest.approx(
        _R(y, 0.0), abs=1e-12)


# -- the RC kill's verdict (campaign 2026 flight 646, flight profile) -------------------------
KILL = FaultSpec("rc_kill", 9.5893, {"d_s": 1.727}, "stopped_failsafe")
CRASH = "crash: touchdown at 2.25 m/s, tilt 0.55 rad"
STOPPED = {"t_s": 9.592, "height_m": 0.27, "speed_m_s": 0.41}
FALL = [{"t_s": 9.80, "speed_m_s": 2.25, "tilt_rad": 0.55}]
EVENTS = [(9.5893, "state", "FAILSAFE -> KILLED (kill: rc kill), STOP", "KILLED"),
          (9.79, "state", "KILLED -> DISARMED (disarm: command), OFF", "DISARMED")]


def test_the_fall_after_a_kill_is_the_kills():
    out, why = _judge_kill(KILL, "lost_control", CRASH,
                           {"motors_stopped": STOPPED, "touchdowns": FALL}, EVENTS)
    assert out == "stopped_failsafe" and "2.7 ms" in why and CRASH in why


@pytest.mark.parametrize("truth, events, reason", [
    ({"motors_stopped": dict(STOPPED, t_s=9.62), "touchdowns": FALL}, EVENTS, CRASH),  # late
    ({"motors_stopped": None, "touchdowns": FALL}, EVENTS, CRASH),                     # never
    ({"motors_stopped": STOPPED, "touchdowns": [dict(FALL[0], t_s=9.5)]}, EVENTS, CRASH),
    ({"motors_stopped": STOPPED, "touchdowns": FALL},                 # re-armed, not released
     EVENTS + [(10.0, "state", "DISARMED -> ARMED (arm: checks passed), IDLE", "ARMED")], CRASH),
    ({"motors_stopped": STOPPED, "touchdowns": FALL},                 # armed, never disarmed
     EVENTS[:1] + [(11.5, "state", "KILLED -> ARMED (arm), IDLE", "ARMED")], CRASH),
    ({"motors_stopped": STOPPED, "touchdowns": FALL}, EVENTS, "attitude error 3.1 rad at 9 s"),
])
def test_a_kill_hides_no_other_loss(truth, events, reason):
    out, _ = _judge_kill(KILL, "lost_control", reason, truth, events)
    assert out == "lost_control"


# -- a blind landing's end with the poses saying airborne (campaign 2026 flight 710) ---------
def test_a_blind_landing_that_ends_in_the_air_lands_on_the_poses(params):
    """A 1.86 s volume lie in the flight profile's gusts: dead reckoning 0.7 m off when it
    ended, the true poses refused at reanchor_max_m to the blind landing's end, which
    stopped the motors 0.91 m up (4 m from dead reckoning). Now it lands on them."""
    from holofc.sim.campaign.campaign import _configure, draw_flight

    r = run_lockstep(_configure(draw_flight(2026, 710), realism="flight"), params)
    assert r.outcome == "landed_failsafe", r.reason
    assert r.truth["motors_stopped"]["height_m"] < 0.05, r.truth["motors_stopped"]
    assert all(t["speed_m_s"] < 1.0 for t in r.truth["touchdowns"]), r.truth["touchdowns"]
    assert r.counters["estimator"]["blind_end_taken"] == 1
    assert any("say airborne" in e[2] for e in r.events)


def test_a_refused_track_is_taken_only_current_and_airborne():
    est = PoseEstimator()
    I = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    est.refused_track = (1.0, [0.5, 0.2, 0.05], I, [0.0, 0.0, 0.0], 0.7)
    assert not est.take_refused_track(1.0, 0.12)       # down by the poses: stop as planned
    est.refused_track = (1.0, [0.5, 0.2, 0.9], I, [0.0, 0.0, 0.1], 0.7)
    assert not est.take_refused_track(1.1, 0.12)       # not current (over a gap)
    assert est.take_refused_track(1.005, 0.12)
    assert est.p_W.tolist() == [0.5, 0.2, 0.9] and est.reanchor_jump_m == 0.7
    assert est.refused_track is None and est.counters.blind_end_taken == 1


# -- the growth verdict over a masked span (campaign 2026 flight 687) -------------------------
def test_growth_compares_maxima_over_as_many_judged_samples():
    import numpy as np

    from holofc.verdicts import judge

    t = np.arange(0.0, 10.0, 0.01)
    mask = ~((t >= 1.5) & (t < 7.0))   # faults leave 0.5 s of the first half to judge
    # a wander (gusts): 2 cm early, a 5 cm excursion in the last quarter, 1.5 cm at the end
    e_P = np.full(t.size, 0.02)
    e_P[(t >= 8.0) & (t < 9.4)] = 0.05
    e_P[t >= 9.5] = 0.015
    e_R = np.full((t.size, 3), 0.01)
    sat = np.zeros(t.size)
    v = judge(t, e_P, e_R, sat, mask=mask)
    assert v["verdict"] == "stable", v     # was: "grows 2.5x" (0.5 s against 2.25 s)
    # a real growth is still one, however short the baseline
    v = judge(t, 0.01 * np.exp(0.35 * t), e_R, sat, mask=mask)
    assert v["verdict"] == "unstable", v


@pytest.mark.parametrize("compiled", [False, True])
def test_pose_rates_are_no_gyro_at_full_scale(compiled):
    """A pose taken while the core stands in for the gyros (t_gyro_lost_s recent) does
    not mark them saturated, however fast the stand-in rates; the compiled take
    (holofc._native.mocap_take) and the method agree."""
    from holofc import native as native_sel

    if compiled and native_sel.native is None:
        pytest.skip("holofc._native not built")
    out = []
    for lost in (False, True):
        est = PoseEstimator()
        if not compiled:
            est._take_c = None
        est.in_flight = True
        w = 8.0                                   # rad/s about z, over the 6.9 full scale
        for k in range(6):
            t = 1.0 + k * 0.005
            est.on_gyro(t, [0.0, 0.0, w])
            if lost:
                est.t_gyro_lost_s = t
            y = w * (t - 1.0)
            q = (math.cos(y / 2), 0.0, 0.0, math.sin(y / 2))
            assert est.on_mocap(t, (0.1 * k * 0.005, 0.0, 1.0), q)
        out.append(est._t_gyro_sat_s)
    assert out[0] > 1.0 and out[1] == -math.inf, out


# -- a blind landing that touched down long before its reckoning (campaign 7 flight 113) -----
def test_a_blind_landing_down_before_its_reckoning_stays_down(params):
    """An 18 s frozen stream on `flight`: blind on dead reckoning alone, down at 15.2 s
    while the reckoning was 0.68 m up; on the model's weight and an upward gust it lifted
    off again and the blind landing's end stopped the motors 0.36 m up (0.35 m/s). Past
    the reckoned touchdown the reckoning now takes lift off (core.inputs.BLIND_LIFT_M_S3):
    it sinks back, stopped on the ground. Fails with BLIND_LIFT_M_S3 = 0 (or 1.5)."""
    from holofc.sim.campaign.campaign import _configure, draw_flight

    r = run_lockstep(_configure(draw_flight(7, 113), realism="flight"), params)
    assert r.outcome == "landed_failsafe", r.reason
    assert r.truth["motors_stopped"]["height_m"] < 0.02, r.truth["motors_stopped"]
    assert all(t["speed_m_s"] < 1.1 for t in r.truth["touchdowns"]), r.truth["touchdowns"]
