"""Margin (issue 20): the controller keeps control over a vehicle unlike its model.

Deterministic (lockstep on a virtual clock, fixed seeds); a few seconds in all.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from holofc.control.estimator import PoseEstimator
from holofc.control.latency import MocapLatency
from holofc.control.tracking import ControllerInput, Reference, TrackingController
from holofc.params import CONTROLLER_DESIGNS, ParamError, Params, controller_design
from holofc.sim.plant.closed_loop import SimConfig, run_sim
from holofc.sim.plant.realism import load_realism


def _main_controller(P: Params) -> Params:
    """The controller main flew before the margin work (kp 8, the nominal predictor
    delay, poses taken as current, no pre-takeoff servo identification)."""
    return P.replace(controller=P.controller.replace(smith_kp=8.0, smith_delay_scale=1.0,
                                                     mocap_latency_s=0.0,
                                                     mocap_latency_source="prior",
                                                     smith_preflight_ident=False))


def test_slow_servo_and_late_mocap_keep_control():
    # the servo 0.7x its model and the poses 15 ms late (on the flight profile): the
    # controller before the margin work flipped within 3.5 s; this one tracks
    r = (load_realism("flight").with_value("servo.bandwidth_scale", 0.7)
         .with_value("mocap.latency_s", 0.015))
    P = Params()
    cfg = SimConfig(scenario="eight", mode="realistic", duration_s=6.0, seed=7, realism=r,
                    record_every=10 ** 6)
    s = run_sim(cfg, P).summary
    assert s["stable"], s["unstable_reason"]
    assert s["position_error_m"]["max"] < 0.06
    old = run_sim(cfg, _main_controller(P)).summary
    assert not old["stable"] and "e_R" in old["unstable_reason"]


def test_paper_design_flies_without_the_clip():
    P = Params()
    pp = controller_design(P, "paper")
    assert controller_design(P, "holofc") is P
    c = pp.controller
    assert (c.weighting, c.tilt_rate_clip, c.mocap_latency_s, c.mocap_latency_source,
            c.smith_delay_scale) == \
        ("unweighted", False, 0.0, "prior", 1.0)
    assert pp.nullspace.k_h2 == 1.0 and pp.gains.K_p3 == (1000.0, 1000.0, 1000.0)
    with pytest.raises(ParamError):
        controller_design(P, "nope")
    assert set(CONTROLLER_DESIGNS) == {"holofc", "paper"}
    # a demand far beyond the servo's 4.1 rad/s: holofc's law clips, the paper's does not
    outs = {}
    for name, p in (("holofc", P), ("paper", pp)):
        ctrl = TrackingController(p)
        ref = Reference()
        ref.R_WD = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])  # 90 deg roll
        x = ControllerInput()
        x.omega_B[:] = (10.0, 0.0, 0.0)   # spinning 10 rad/s off the reference
        outs[name] = np.abs(ctrl.step(0.002, ref, x).w_alpha).max()
    tr_max = P.actuators.tilt_rate_max_rad_s
    assert outs["holofc"] == pytest.approx(tr_max)
    assert outs["paper"] > 2 * tr_max


def test_latency_compensation_predicts_the_pose_forward():
    # a pose 15 ms old of a vehicle moving at 1 m/s: taken at its capture time, the
    # estimate at arrival is where the vehicle is now, not where it was
    lat = MocapLatency(0.015)
    est = PoseEstimator(200.0, 15.0)
    x = ControllerInput()
    v = 1.0
    for k in range(200):
        t_arr = k * 0.005
        p = [v * (t_arr - 0.015), 0.0, 1.0]
        assert est.on_mocap(lat.capture_time(t_arr), p, [1.0, 0.0, 0.0, 0.0])
        lat.lead_velocity(est, [0.0, 0.0, 0.0])
    est.fill(t_arr, x)
    assert x.p_W[0] == pytest.approx(v * t_arr, abs=2e-4)
    raw = PoseEstimator(200.0, 15.0)
    for k in range(200):
        raw.on_mocap(k * 0.005, [v * (k * 0.005 - 0.015), 0.0, 1.0], [1.0, 0.0, 0.0, 0.0])
    raw.fill(t_arr, x)
    assert x.p_W[0] == pytest.approx(v * (t_arr - 0.015), abs=2e-4)


def test_latency_lead_learns_the_unmodelled_acceleration_and_refuses_nan():
    # the model says 0.5 m/s^2 up (a heavy vehicle's extra thrust) while the poses hover:
    # the lead must not turn that into a velocity (d estimates -0.5 within a few tau)
    lat = MocapLatency(0.015, tau_s=1.0)
    est = PoseEstimator(200.0, 15.0)
    for k in range(1200):
        t = k * 0.005
        est.on_mocap(lat.capture_time(t), [0.0, 0.0, 1.0], [1.0, 0.0, 0.0, 0.0])
        lat.lead_velocity(est, [0.0, 0.0, 0.5])
    assert lat.d_W[2] == pytest.approx(-0.5, abs=0.01)
    assert abs(est.v_W[2]) < 2e-4
    n = lat.skipped
    lat.lead_velocity(est, [math.nan, 0.0, 0.0])
    assert lat.skipped == n + 1 and all(map(math.isfinite, est.v_W))
    with pytest.raises(ValueError):
        MocapLatency(-0.001)


def test_latency_follows_the_stamps_slew_limited_and_refuses_nonsense():
    lat = MocapLatency(0.015, from_stamps=True)
    lat.observe(None)
    assert lat.latency_s == 0.015 and not lat.measured
    for _ in range(10):
        lat.observe(0.005)
    assert lat.latency_s == pytest.approx(0.015 - 10 * MocapLatency.SLEW_S)
    for _ in range(200):
        lat.observe(0.005)
    assert lat.latency_s == pytest.approx(0.005) and lat.measured
    for bad in (math.nan, -0.001, 3600.0):
        lat.observe(bad)
    assert lat.refused == 3 and lat.latency_s == pytest.approx(0.005)
    prior = MocapLatency(0.015, from_stamps=False)
    prior.observe(0.005)
    assert prior.latency_s == 0.015


def test_delay_identification_finds_a_longer_servo_delay():
    # a servo 16 ms later than the predictor's model: the readbacks are y_d 16 ms late;
    # the adapter moves the model's delay to it, a control tick at a time
    from holofc.control.servo_adapt import ServoDelayAdapter

    ad = ServoDelayAdapter(0.018, 0.002)
    f = [0.7, 1.1, 1.7, 2.3]                       # a tilt motion per servo [Hz]

    def y(t):
        return [0.3 * math.sin(2 * math.pi * fi * t + i) for i, fi in enumerate(f)]

    true_extra = 0.016
    for k in range(250 * 20):                       # 20 s of 250 Hz readings
        t = k * 0.004
        extra = true_extra - (ad.delay_s - 0.018)   # the model follows: less is left
        new = ad.on_imu(t, [v + 0.01 for v in y(t - extra)], y(t))   # 0.01 rad pot offset
        if new is not None:
            assert abs(new - 0.018) <= 2.5 * 0.018
    assert ad.delay_s == pytest.approx(0.018 + true_extra, abs=0.0025)
    assert 2 <= ad.rebuilds <= 20
    n = ad.skipped
    ad.on_imu(t + 0.004, [math.nan] * 4, y(t))
    ad.on_imu(t + 0.008, [0.0] * 4, y(t))
    assert ad.skipped == n + 1


@pytest.mark.parametrize("native", [True, False])
def test_rebuilt_predictor_carries_its_state(native, monkeypatch):
    # the rebuilt predictor with the same delay steps exactly as the one it replaces
    from holofc import native as native_sel
    from holofc.control.servo import SmithPredictor
    from holofc.control.servo_adapt import rebuild_smith

    if not native:
        monkeypatch.setattr(native_sel, "native", None)
    elif native_sel.native is None:
        pytest.skip("holofc._native not built")
    a = SmithPredictor(4, delay_s=0.025)
    rng = np.random.default_rng(3)
    for k in range(300):
        a.step(0.3 * np.sin(0.05 * k + np.arange(4)), rng.normal(0, 0.01, 4), k % 9 == 0)
    b = rebuild_smith(a, 0.025)
    c = rebuild_smith(a, 0.031)                     # longer: the history re-laid, padded
    assert (a._c is None) == (not native) and (b._c is None) == (not native)
    for k in range(300, 400):
        r, m, due = 0.3 * np.sin(0.05 * k + np.arange(4)), rng.normal(0, 0.01, 4), k % 9 == 0
        ua, ub = a.step(r, m, due).copy(), b.step(r, m, due).copy()
        uc = c.step(r, m, due)
        np.testing.assert_array_equal(ua, ub)
        assert np.all(np.isfinite(uc)) and np.max(np.abs(uc - ua)) < 0.5
    assert c.delay_steps == 15 and len(c._hist) == 17


def test_time_scale_identification_finds_a_slow_servo():
    # controller.smith_scale_adapt (off by default): a servo 0.6x its model, no other
    # mismatch but the datasheet's noise; k moves from 1 most of the way to it (0.600 on
    # the IMU path before main's 4 ms ADC averaging, 0.70 with it: the longer path's lag
    # is taken partly as time scale)
    P = Params()
    P = P.replace(controller=P.controller.replace(smith_scale_adapt=True))
    r = load_realism("datasheet").with_value("servo.bandwidth_scale", 0.6)
    s = run_sim(SimConfig(scenario="eight", mode="realistic", duration_s=8.0, seed=2,
                          realism=r, record_every=10 ** 6), P).summary
    assert s["stable"] and 0.55 < s["smith_k"] < 0.75


# -- the lift bias (holofc.control.latency.LiftBias) -----------------------------------------
def test_lift_bias_learns_the_vertical_miss_and_skips_bad_samples():
    from holofc.control.latency import LiftBias

    lb = LiftBias()
    # a vehicle falling 0.9 m/s^2 faster than (24) says, poses at 200 Hz: v_z = v0 + a t
    # with (24)'s a_z = -0.2 and the truth -1.1 (independent: the mean of a constant)
    dt, a_model, a_true = 0.005, -0.2, -1.1
    miss = a_true - a_model
    for n in range(61):
        lb.on_pose(n * dt, 0.3 + a_true * n * dt, a_model)
    # 0.3 s of samples: most of the way already (the memory growing from TAU0_S: the
    # prior 0 weighs as ~TAU0_S of samples), from the side of 0
    assert 0.85 < lb.b_z_m_s2 / miss < 0.95
    for n in range(61, 2001):
        lb.on_pose(n * dt, 0.3 + a_true * n * dt, a_model)
    assert lb.b_z_m_s2 == pytest.approx(miss, abs=1e-3)   # 10 s: e^-4 of 0.07 left
    # after a gap no derivative; a velocity step (a re-anchor) and NaN are skipped
    b = lb.b_z_m_s2
    lb.on_pose(11.0, 5.0, a_model)
    lb.on_pose(11.005, 50.0, a_model)
    lb.on_pose(11.010, math.nan, a_model)
    assert lb.b_z_m_s2 == b and lb.skipped == 2
    # clamped at B_MAX_M_S2: a thrust/weight 30 % off is no model error
    lb.reset()
    assert lb.b_z_m_s2 == 0.0
    for n in range(400):
        lb.on_pose(n * dt, -5.0 * n * dt, 0.0)
    assert lb.b_z_m_s2 == -LiftBias.B_MAX_M_S2 and lb.clamped > 0
    with pytest.raises(ValueError):
        LiftBias(tau_s=0.0)


def _heavy_eight(lift_bias: bool):
    # 10 % heavy and 10 % short of thrust: thrust / weight 0.82x the model's
    r = (load_realism("flight").with_value("body.mass_scale", 1.1)
         .with_value("propeller.thrust_scale", 0.9))
    P = Params()
    P = P.replace(controller=P.controller.replace(lift_bias=lift_bias))
    cfg = SimConfig(scenario="eight", mode="realistic", duration_s=4.0, seed=3, realism=r)
    sim = run_sim(cfg, P)
    t = sim.col("t")
    return sim.summary, float(np.abs(sim.col("eP_z")[t > 2.0]).mean())


def test_lift_bias_removes_the_static_error_of_a_heavy_vehicle():
    """(18) with (24)'s p_dd settles K_p1 (r - 1) g / K_p3 off (r the thrust / weight
    against the model's: 0.82 -> 5.3 cm at f = 1); with the lift bias it does not
    (measured: mean |e_z| over 2-4 s 7.55 cm without, 0.92 cm with; max |e_P| 9.2 / 2.9
    cm)."""
    s0, ez0 = _heavy_eight(False)
    s1, ez1 = _heavy_eight(True)
    assert s0["stable"] and s1["stable"]
    assert ez0 > 0.05
    assert ez1 < 0.015
    assert s1["position_error_m"]["max"] < 0.5 * s0["position_error_m"]["max"]
    assert not controller_design(Params(), "paper").controller.lift_bias


ENVELOPE = ("servo.bandwidth_scale=uniform:0.6:1.6", "servo.delay_scale=uniform:0.5:2",
            "mocap.latency_s=uniform:0:0.02", "body.mass_scale=uniform:0.9:1.1",
            "propeller.thrust_scale=uniform:0.9:1.1")


@pytest.mark.parametrize("index, duration_s, max_m", [(184, 4.0, 0.045), (112, 4.0, 0.04),
                                                     (911, 20.0, 0.075)])
def test_envelope_runs_that_were_worst_or_refused(index, duration_s, max_m):
    """Runs of the envelope sweep (docs/results.md, seed 99), 4 s instead of 20: 184
    (servo 0.73x, 1.77x late, thrust / weight 1.18x) was the worst of 200 at 11.1 cm
    (measured in 4 s: max 9.6 cm without the lift bias, 2.9 cm with); 112 (0.66x, 0.59x
    late) was refused by the servo identification (a fitted 6.5 ms) and crashed the
    sweep (now 1.9 cm); 911 (0.61x, 1.97x late, 20 s) was the one failure of 1000 with
    the attitude poles scaled like the position's (`oscillating`, 0.132 rad swings; at
    1.1 f: stable, 6.7 cm)."""
    from holofc.sim.campaign.sweep import SweepSpec, parse_dist, run_one

    spec = SweepSpec(scenario="eight", runs=1000, seed=99, duration_s=duration_s,
                     base="flight", vary=tuple(parse_dist(v) for v in ENVELOPE))
    r = run_one(spec, index)
    assert r["verdict"] == "stable", r
    assert r["e_P_max_m"] < max_m, r


def test_servo_identification_scales_position_by_f_attitude_less():
    """apply_servo_ident on a slow, late servo: the position poles by f (gains f, f^2,
    f^3), the attitude poles by min(1, 1.1 f); a servo like the model's leaves both."""
    from holofc.control.stack import FlightStack

    P = Params()
    st = FlightStack(P)
    g0 = st.controller.gains
    st.apply_servo_ident(0.6, 0.0355)
    f, fw = st.ident_pole_scale, st.ident_pole_scale_att
    assert 0.5 < f < 0.8 and fw == pytest.approx(1.1 * f)
    g = st.controller.gains
    for n, (a, b) in enumerate(((g.K_p1, g0.K_p1), (g.K_p2, g0.K_p2), (g.K_p3, g0.K_p3)), 1):
        assert a == pytest.approx(tuple(x * f ** n for x in b))
    for n, (a, b) in enumerate(((g.K_w1, g0.K_w1), (g.K_w2, g0.K_w2), (g.K_w3, g0.K_w3)), 1):
        assert a == pytest.approx(tuple(x * fw ** n for x in b))
    st2 = FlightStack(P)
    st2.apply_servo_ident(1.0, P.actuators.servo_delay_s)
    assert st2.ident_pole_scale == 1.0 and st2.controller.gains == g0


def test_gains_set_in_flight_keep_the_identified_pole_scales():
    """A parameter set in flight (params_tx: stack.set_gains with tuned gains) keeps the
    identification's scaling: the gains installed are the new tuned ones scaled."""
    from holofc.control.stack import FlightStack

    P = Params()
    st = FlightStack(P)
    st.apply_servo_ident(0.6, 0.0355)
    f, fw = st.ident_pole_scale, st.ident_pole_scale_att
    assert f < 1.0
    new = P.gains.replace(k_H=2.0, K_p1=(20.0, 20.0, 20.0))
    st.set_gains(new)
    g = st.controller.gains
    assert g.k_H == 2.0
    assert g.K_p1 == pytest.approx((20.0 * f,) * 3)
    assert g.K_w3 == pytest.approx(tuple(x * fw ** 3 for x in new.K_w3))
    st2 = FlightStack(P)                # no identification: installed as given
    st2.set_gains(new)
    assert st2.controller.gains == new
