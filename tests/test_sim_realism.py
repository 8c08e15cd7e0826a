"""Realism profiles (holofc.sim.plant.realism) and the mismatch they put into the emulated world,
each source checked against an independent computation; and the issue-12 defects."""

import dataclasses
import math

import numpy as np
import pytest

from holofc.model.actuators import ServoLinkage
from holofc.model.aero import RotorAero
from holofc.params import ParamError, Params, params_from_dict
from holofc.sim.plant.closed_loop import SimConfig, run_sim
from holofc.sim.plant.realism import (
    PROFILES,
    Realism,
    check_sections_documented,
    load_realism,
    realism_from_dict,
    realism_to_toml,
    truth_params,
)
from holofc.sim.world.world import EmulatedWorld


# -- profiles ----------------------------------------------------------------------------
def test_every_shipped_profile_loads_and_round_trips_through_toml():
    import tomllib

    for name in PROFILES:
        r = load_realism(name)
        assert r.name == name
        back = realism_from_dict(tomllib.loads(realism_to_toml(r)))
        assert back == r
    assert load_realism("datasheet") == Realism(name="datasheet",
                                                description=load_realism("datasheet").description)


def test_every_field_has_a_unit_and_a_description():
    assert check_sections_documented() == []


def test_bad_profiles_are_refused_with_the_field_named(tmp_path):
    with pytest.raises(ParamError, match="servo.bandwidth_scale"):
        realism_from_dict({"servo": {"bandwidth_scale": 0.0}})
    with pytest.raises(ParamError, match="unknown key"):
        realism_from_dict({"servo": {"bandwith_scale": 1.0}})
    with pytest.raises(ParamError, match="not one of"):
        load_realism(str(tmp_path / "missing.toml"))
    with pytest.raises(ParamError, match="body.mass_scale"):
        Realism().with_value("body.mass_scale", 3.0)


def test_datasheet_world_is_the_world_without_a_profile():
    """realism=None and "datasheet" build the same vehicle: the same bytes for the same
    commands (what every existing test and the emulator flew)."""
    P = Params()
    a, b = EmulatedWorld(P, seed=4), EmulatedWorld(P, seed=4, realism="datasheet")
    for j in range(300):
        assert a.sense(j) == b.sense(j)
        assert a.actuate(j) == b.actuate(j)
    assert np.array_equal(a.plant.y, b.plant.y)


# -- each source against an independent computation ---------------------------------------
def test_servo_bandwidth_scale_scales_the_poles_and_zero():
    """G(s) = G_est(s / k): poles and zero of the truth are k times (28)'s (numpy roots)."""
    P = Params()
    k = 0.7
    tp = truth_params(P, Realism().with_value("servo.bandwidth_scale", k))
    a = P.actuators
    assert np.allclose(np.sort_complex(np.roots(tp.actuators.servo_den)),
                       np.sort_complex(k * np.roots(a.servo_den)))
    assert np.allclose(np.roots(tp.actuators.servo_num), k * np.roots(a.servo_num))
    # DC gain kept
    assert tp.actuators.servo_num[1] / tp.actuators.servo_den[2] == pytest.approx(1.0)


def test_linkage_dead_band_and_backlash():
    lk = ServoLinkage(1, dead_band_rad=0.01, backlash_rad=0.04)
    lk.reset([0.0])
    assert lk.apply([0.005]) == [0.0]             # inside the dead band: held
    assert lk.apply([0.1]) == [pytest.approx(0.08)]   # moved, b/2 = 0.02 short
    assert lk.apply([0.09]) == [pytest.approx(0.08)]  # reversal inside the play: no motion
    assert lk.apply([0.0]) == [pytest.approx(0.02)]   # taken up the other way
    assert ServoLinkage(2).apply([0.3, -0.2]) == [0.3, -0.2]


def _hover_world(realism, seed=0):
    """A world hovering level at the nominal hover speed, servos at 0."""
    from holofc.model.propeller import PropellerMaps

    P = Params()
    w = EmulatedWorld(P, seed=seed, ground_z_m=None, realism=realism)
    wr = PropellerMaps.from_params(P).hover_w(P.vehicle.mass_kg, P.vehicle.gravity_m_s2)
    wbar = math.sqrt(wr) * np.array(P.propeller.spin_sign)
    w.plant.ground_z_m = None
    w.plant.set_state(np.zeros(3), np.zeros(3), np.eye(3), np.zeros(3), np.zeros(4), wbar)
    return w, P


def test_mass_and_thrust_scales_change_the_hover_acceleration_as_newton_says():
    """Nominal hover thrust m g: with true mass s_m m and thrust s_T T, a_z = g (s_T/s_m - 1)."""
    r = Realism().with_value("body.mass_scale", 1.05).with_value("propeller.thrust_scale", 0.97)
    w, P = _hover_world(r)
    k = np.zeros(25)
    w.plant.derivative(w.plant.y, k)
    assert k[5] == pytest.approx(P.vehicle.gravity_m_s2 * (0.97 / 1.05 - 1.0), rel=1e-9)


def test_per_propeller_thrust_errors_give_the_torque_of_their_arms():
    """Thrust f_i (1 + e_i) at the arm ends: roll/pitch torque L (f_2 e_2 - f_4 e_4), ...
    (plus arm x direction), against the body's own acceleration."""
    r = Realism().with_value("propeller.thrust_sigma", 0.05)
    w, P = _hover_world(r, seed=7)
    s = np.array(w.draws.thrust_scale)
    assert np.std(s) > 0.0 and np.all(np.abs(s - 1) < 0.25)
    f = P.vehicle.mass_kg * P.vehicle.gravity_m_s2 / 4 * s     # each propeller's thrust
    L = P.vehicle.arm_length_m
    # rotors at +x, +y, -x, -y (Sect. II-A): tau = sum O_i x f_i z
    tau = np.array([L * (f[1] - f[3]), L * (f[2] - f[0]), 0.0])
    m = w.plant.model
    J = m.total_inertia(m.rotors.axes(np.zeros(4))[0])
    k = np.zeros(25)
    w.plant.derivative(w.plant.y, k)
    expected = np.linalg.solve(J, tau)
    assert np.allclose(k[10:12], expected[:2], rtol=1e-9, atol=1e-12)


def test_com_offset_moves_the_arms_and_the_marker_origin():
    c = (0.01, -0.005, 0.02)
    w, P = _hover_world(Realism().with_value("body.com_offset_m", c))
    pl = w.plant
    R = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])    # R_Z(90 deg)
    pl.set_state(np.array([1.0, 2.0, 3.0]), np.zeros(3), R, np.zeros(3), np.zeros(4), pl.wbar)
    assert np.allclose(pl.p_origin_W, np.array([1.0, 2.0, 3.0]) - R @ np.array(c))
    # equal thrusts about an offset CoM: torque = -c x F (F = total thrust along Z_B)
    F = np.array([0.0, 0.0, P.vehicle.mass_kg * P.vehicle.gravity_m_s2])
    pl.set_state(np.zeros(3), np.zeros(3), np.eye(3), np.zeros(3), np.zeros(4), pl.wbar)
    k = np.zeros(25)
    pl.derivative(pl.y, k)
    m = pl.model
    J = m.total_inertia(m.rotors.axes(np.zeros(4))[0])
    tau = -np.cross(np.array(c), F)
    assert np.allclose(k[10:12], np.linalg.solve(J, tau)[:2], rtol=1e-6)


def test_an_impulse_changes_the_momenta_by_itself():
    w, P = _hover_world(None)
    pl = w.plant
    L0 = pl.angular_momentum_W()
    v0 = pl.v_W.copy()
    pl.apply_impulse([0.1, -0.2, 0.05], [0.001, 0.002, -0.003])
    assert np.allclose(pl.v_W - v0, np.array([0.1, -0.2, 0.05]) / P.vehicle.mass_kg)
    assert np.allclose(pl.angular_momentum_W() - L0, [0.001, 0.002, -0.003], atol=1e-12)


def test_gusts_have_the_stationary_spread_and_correlation_they_are_given():
    r = (Realism().with_value("wind.gust_force_sigma_N", 0.4)
         .with_value("wind.gust_tau_s", 0.2))
    w, _ = _hover_world(r, seed=3)
    xs = []
    for j in range(20000):
        w._environment(j * w.dt_s)
        xs.append(w._gust[0])
    xs = np.array(xs)
    assert np.std(xs) == pytest.approx(0.4, rel=0.15)
    lag = int(0.2 / w.dt_s)   # correlation e^-1 at one tau
    rho = np.corrcoef(xs[:-lag], xs[lag:])[0, 1]
    assert rho == pytest.approx(math.exp(-1), abs=0.12)


def test_battery_sag_lowers_the_top_speed():
    w, P = _hover_world(Realism().with_value("battery.sag_per_min", 0.1))
    w._environment(60.0)          # one minute: V = 0.9 V0
    assert w.plant.motor.wbar_max_rad_s == pytest.approx(0.9 * P.propeller.wbar_max_rad_s)
    assert w.plant.motor.tau_up_s == pytest.approx(P.actuators.motor_tau_s / 0.9)


def test_the_realism_reaches_the_realistic_closed_loop():
    """The same seed, one mismatch: a 5 % heavier vehicle sits lower. In equilibrium the
    thrust carries the true weight, so the model (24) predicts a_m = (s_m - 1) g upward
    while the vehicle stands still, and (18) without integral action settles at
    K_p1 (0 - a_m) + K_p3 e_z = 0: e_z = K_p1 (s_m - 1) g / K_p3 (the paper's (18):
    controller.lift_bias off; holofc's lift bias takes the miss out, to < 1 mm)."""
    from holofc.params import Params

    P = Params()
    paper18 = P.replace(controller=P.controller.replace(lift_bias=False))
    cfg = dict(scenario="hover", mode="realistic", duration_s=6.0, noise=False)
    heavy_r = load_realism("ideal").with_value("body.mass_scale", 1.05)
    base = run_sim(SimConfig(**cfg, realism="ideal"), paper18)
    heavy = run_sim(SimConfig(**cfg, realism=heavy_r), paper18)
    assert base.summary["realism"] == "ideal" and heavy.summary["stable"]
    expected = 30.0 * 0.05 * 9.81 / 1000.0          # realistic gains K_p1 = 30, K_p3 = 1000
    ez = heavy.col("eP_z")[-50:].mean() - base.col("eP_z")[-50:].mean()
    assert ez == pytest.approx(expected, rel=0.05)
    lifted = run_sim(SimConfig(**cfg, realism=heavy_r), P)
    assert lifted.summary["stable"]
    assert abs(lifted.col("eP_z")[-50:].mean() - base.col("eP_z")[-50:].mean()) < 0.001


# -- the defects of issue 12 --------------------------------------------------------------
def test_eq6_inflow_satisfies_momentum_theory():
    """v1 of (6) solves T = 2 rho A v1 sqrt(V^2 + v1^2), is sqrt(T / 2 rho A) at hover
    and falls with V (PAPER_NOTES 17)."""
    aero = RotorAero(Params().aero)
    rho, A = Params().aero.air_density_kg_m3, aero.area_m2
    T = 3.2
    V = np.array([0.0, 0.5, 2.0, 8.0])
    v1 = aero.inflow_velocity(T, V)
    assert np.allclose(2 * rho * A * v1 * np.sqrt(V ** 2 + v1 ** 2), T, rtol=1e-12)
    assert v1[0] == pytest.approx(math.sqrt(T / (2 * rho * A)))
    assert np.all(np.diff(v1) < 0)


def test_stable_means_small_errors_not_merely_bounded():
    """eq22's w_rest with the unweighted law chatters in a level hover and grows to
    decimetres: not stable, and the summary says why."""
    P = params_from_dict({"controller": {"weighting": "unweighted"},
                          "nullspace": {"k_h2": 5.0, "k_h1_ratio": 0.1},
                          "propeller": {"w_rest_rule": "eq22"}})
    s = run_sim(SimConfig(scenario="hover", duration_s=20.0), P).summary
    assert not s["stable"]
    assert "|e_" in s["unstable_reason"]
    assert s["position_error_m"]["max"] < 5.0     # not stopped by the 5 m divergence test
    assert run_sim(SimConfig(scenario="hover", duration_s=20.0)).summary["stable"]


def test_the_unweighted_law_flies_the_flip_with_its_own_weights():
    """NULLSPACE_PRESETS: the unweighted law gets k_h2 = 1, ratio 1 and flies the ideal
    pi flip; with the w_rest law's weights (5, 0.1) it diverges."""
    P = params_from_dict({"controller": {"weighting": "unweighted"}})
    assert (P.nullspace.k_h2, P.nullspace.k_h1_ratio) == (1.0, 1.0)
    assert params_from_dict({}).nullspace == Params().nullspace   # the w_rest law: as before
    ok = run_sim(SimConfig(scenario="rotate"), P).summary
    assert ok["stable"], ok["unstable_reason"]
    bad = run_sim(SimConfig(scenario="rotate"), params_from_dict(
        {"controller": {"weighting": "unweighted"},
         "nullspace": {"k_h2": 5.0, "k_h1_ratio": 0.1}})).summary
    assert not bad["stable"]


def test_ideal_runs_clip_nothing():
    """The ideal flip asks the tilts for more than the servo's 4.1 rad/s; an ideal run
    flies it as asked (Sect. V-A has no limits) and counts where the limits were passed."""
    from holofc.control.tracking import ControllerInput, Reference, TrackingController

    P = Params()
    free, clipped = TrackingController(P, limits=False), TrackingController(P)
    ref, x = Reference(), ControllerInput()
    ref.j_W[:] = (0.0, 400.0, 0.0)               # a jerk step the tilts must answer
    a = free.step(0.002, ref, x).w_alpha.copy()
    b = clipped.step(0.002, ref, x).w_alpha
    assert np.max(np.abs(a)) > 4.1
    assert np.max(np.abs(b)) == pytest.approx(4.1)
    assert free.counters.tilt_rate == clipped.counters.tilt_rate == 1


def test_measured_spins_feed_the_model_when_asked():
    """spin_feedback = measured: A, b and (24) at x.w_meas (Sect. IV-A), not at the
    integrated w; in the ideal loop the two are the same spins."""
    from holofc.control.tracking import ControllerInput, Reference, TrackingController

    Pm = params_from_dict({"controller": {"spin_feedback": "measured"}})
    c_int, c_meas = TrackingController(Params()), TrackingController(Pm)
    x, ref = ControllerInput(), Reference()
    x.w_meas[:] = np.array(c_int.w) * 1.1
    c_int.step(0.002, ref, x)
    c_meas.step(0.002, ref, x)
    A_expected = c_int.model.A.copy()
    c_int.model.update(x.alpha_rad, x.w_meas, x.R_WB, x.omega_B)
    assert np.allclose(c_meas.model.A, c_int.model.A, rtol=1e-12)
    assert not np.allclose(A_expected, c_int.model.A)
    a = run_sim(SimConfig(scenario="eight", duration_s=10.0)).summary
    b = run_sim(SimConfig(scenario="eight", duration_s=10.0), Pm).summary
    assert b["orientation_error_rad"]["max_roll"] == pytest.approx(
        a["orientation_error_rad"]["max_roll"], rel=1e-3)


def test_realism_profiles_are_refused_in_the_ideal_mode():
    with pytest.raises(ValueError, match="realistic mode"):
        SimConfig(mode="ideal", realism="flight")


def test_profile_fields_cover_the_sources_of_the_issue():
    names = {f"{s}.{f.name}" for s in ("servo", "motor", "propeller", "body", "mocap", "gyro",
                                        "battery", "wind")
             for f in dataclasses.fields(getattr(Realism(), s))}
    for key in ("servo.bandwidth_scale", "servo.dead_band_rad", "servo.backlash_rad",
                "servo.rate_max_scale", "servo.pot_offset_sigma_rad", "motor.tau_scale",
                "propeller.thrust_sigma", "body.mass_scale", "body.inertia_scale",
                "body.com_offset_m", "mocap.latency_s", "mocap.jitter_s",
                "gyro.bias_initial_sigma_rad_s", "gyro.bias_walk_scale",
                "battery.sag_per_min", "wind.gust_force_sigma_N"):
        assert key in names
