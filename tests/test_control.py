"""Controller, trajectories and null-space cost against independent computations."""

import math

import numpy as np
import pytest

from holofc.control.nullspace import NullspaceCost
from holofc.control.tracking import (
    SAT_SPIN_LOW,
    SAT_TILT_RATE,
    ControllerInput,
    Reference,
    TrackingController,
)
from holofc.control.trajectory import (
    JerkLimitedMove,
    Sinusoid,
    SmoothStep,
    eight_shape,
    hover_at_attitude,
    rotate_on_spot,
    rotate_sinusoid,
)
from holofc.model.decoupling import Decoupling
from holofc.model.so3 import exp_so3, parse_attitude, rot_y, rot_z, vee
from holofc.params import GAIN_PRESETS, Params

P = Params()


# ---- trajectories ----------------------------------------------------------------------
def fd_check(f, t, h=1e-4, rtol=1e-5, atol=1e-7):
    x0 = f(t)
    for k in range(3):
        d_num = (f(t + h)[k] - f(t - h)[k]) / (2 * h)
        assert d_num == pytest.approx(x0[k + 1], rel=rtol, abs=atol), f"derivative {k + 1}"


@pytest.mark.parametrize("profile", [SmoothStep(1.3, 1.0, 4.0), JerkLimitedMove(math.pi, 0.49,
                                     0.16, 2.0), JerkLimitedMove(0.3, 0.49, 0.16), Sinusoid(0.17,
                                     0.294)])
def test_profiles_have_exact_derivatives(profile):
    for t in np.linspace(0.05, 20.0, 97):
        fd_check(profile, float(t))


def test_rotation_profile_respects_the_papers_limits():
    """Sect. V-A1: pi rotation, max speed 0.49 rad/s, max acceleration 0.16 rad/s^2."""
    prof = JerkLimitedMove(math.pi, 0.49, 0.16, 2.0)
    ts = np.linspace(0, 2.0 + prof.duration + 1, 20001)
    vals = np.array([prof(float(t)) for t in ts])
    assert vals[-1, 0] == pytest.approx(math.pi, abs=1e-12)
    assert np.abs(vals[:, 1]).max() == pytest.approx(0.49, rel=1e-3)
    assert np.abs(vals[:, 2]).max() == pytest.approx(0.16, rel=1e-3)
    assert np.all(np.diff(vals[:, 0]) >= -1e-15)


def test_eight_shape_matches_eq29_and_the_stated_maxima():
    traj = eight_shape()
    ts = np.linspace(0, traj.duration_s, 5001)
    ref = Reference()
    v, a, pitch, pitch_rate = [], [], [], []
    for t in ts:
        traj.sample(float(t), ref)
        np.testing.assert_allclose(ref.p_W, [0.5 * math.sin(0.135 * t), 0.7 * math.sin(0.27 * t),
                                             1.0], atol=1e-15)
        v.append(np.linalg.norm(ref.v_W))
        a.append(np.linalg.norm(ref.a_W))
        pitch.append(math.atan2(ref.R_WD[0, 2], ref.R_WD[0, 0]))
        pitch_rate.append(ref.omega_D[1])
    assert max(v) == pytest.approx(0.20, abs=0.005)      # v_max = 0.20 m/s
    assert max(a) == pytest.approx(0.05, abs=0.005)      # a_max = 0.05 m/s^2
    assert max(pitch) == pytest.approx(0.17, abs=1e-4)   # theta_max = 0.17 rad
    assert max(pitch_rate) == pytest.approx(0.05, abs=1e-4)


@pytest.mark.parametrize("traj", [eight_shape(), rotate_on_spot(), rotate_sinusoid(),
                                  hover_at_attitude(parse_attitude("ry:90,rz:45"))])
def test_trajectory_derivatives_by_finite_differences(traj):
    """p to the third derivative; omega_d = [R_d^T dR_d/dt]_v and two derivatives."""
    h = 1e-4
    for t in (0.7, 2.5, 3.3, 9.1, 17.0):
        r0, rp, rm = traj.sample(t), traj.sample(t + h), traj.sample(t - h)
        np.testing.assert_allclose((rp.p_W - rm.p_W) / (2 * h), r0.v_W, atol=1e-7)
        np.testing.assert_allclose((rp.v_W - rm.v_W) / (2 * h), r0.a_W, atol=1e-7)
        np.testing.assert_allclose((rp.a_W - rm.a_W) / (2 * h), r0.j_W, atol=1e-7)
        Rdot = (rp.R_WD - rm.R_WD) / (2 * h)
        np.testing.assert_allclose(vee(r0.R_WD.T @ Rdot), r0.omega_D, atol=1e-7)
        np.testing.assert_allclose((rp.omega_D - rm.omega_D) / (2 * h), r0.omega_dot_D, atol=1e-7)
        np.testing.assert_allclose((rp.omega_dot_D - rm.omega_dot_D) / (2 * h), r0.omega_ddot_D,
                                   atol=1e-7)


def test_hover_at_attitude_reaches_and_holds_the_target():
    R_T = parse_attitude("ry:90,rz:45")
    traj = hover_at_attitude(R_T)
    np.testing.assert_allclose(traj.sample(0.0).R_WD, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(traj.sample(6.0).R_WD, R_T, atol=1e-12)
    np.testing.assert_allclose(traj.sample(19.0).omega_D, 0.0, atol=1e-15)


def test_attitude_spec_is_a_product_read_left_to_right():
    np.testing.assert_allclose(parse_attitude("ry:90,rz:45"),
                               rot_y(math.pi / 2) @ rot_z(math.pi / 4), atol=1e-15)
    for bad in ("ry", "rq:10", "ry:ten", "ry:nan", "ry:90,,rz:3"):
        with pytest.raises(ValueError, match="attitude"):
            parse_attitude(bad)


# ---- null-space cost -------------------------------------------------------------------
def test_nullspace_cost_shape_and_gradient():
    w_min, w_rest = 126.0 ** 2, 450.0 ** 2
    c = NullspaceCost(w_min, w_rest, 0.5, 1.0)
    assert c.H(np.full(4, w_rest)) == 0.0
    # C1 at w_rest and barrier at w_min (Fig. 6)
    assert c.h(np.array([w_rest * 1.001]))[0] == pytest.approx(
        c.h(np.array([w_rest * 0.999]))[0], rel=1e-2)
    assert c.h(np.array([w_min * 1.0001]))[0] > 1e3 * c.h(np.array([0.5 * (w_min + w_rest)]))[0]
    rng = np.random.default_rng(0)
    for _ in range(50):
        w = np.array([1, -1, 1, -1]) * rng.uniform(1.2 * w_min, 3 * w_rest, 4)
        g = c.grad(w)
        for i in range(4):
            dw = np.zeros(4)
            dw[i] = 1e-3 * abs(w[i])
            fd = (c.H(w + dw) - c.H(w - dw)) / (2 * dw[i])
            assert g[i] == pytest.approx(fd, rel=1e-4)


# ---- the law -----------------------------------------------------------------------------
def flown_state(params, t_end, rng):
    """Fly the ideal eight-shape to t_end, then perturb the state a little: a state that
    is consistent (tilts and spins where the trajectory needs them) but not exact (mm, mrad)."""
    from holofc.sim.plant.plant import Plant

    traj = eight_shape()
    ctrl = TrackingController(params)
    plant = Plant(params)
    ref = traj.sample(0.0)
    plant.set_state(ref.p_W, ref.v_W, ref.R_WD, ref.omega_D, np.zeros(4),
                    np.sqrt(ctrl.w_rest) * ctrl.sigma)
    x = ControllerInput()
    dt = 0.002
    for k in range(int(t_end / dt)):
        traj.sample(k * dt, ref)
        x.p_W[:], x.v_W[:], x.R_WB[:] = plant.p_W, plant.v_W, plant.R_WB
        x.omega_B[:], x.alpha_rad[:] = plant.omega_B, plant.alpha
        out = ctrl.step(dt, ref, x)
        plant.set_ideal_inputs(out.w_dot, out.w_alpha)
        plant.step(dt)
    traj.sample(int(t_end / dt) * dt, ref)
    x.p_W[:] = plant.p_W + rng.normal(size=3) * 1e-3
    x.v_W[:] = plant.v_W + rng.normal(size=3) * 1e-3
    x.R_WB[:] = plant.R_WB @ exp_so3(rng.normal(size=3) * 1e-3)
    x.omega_B[:] = plant.omega_B + rng.normal(size=3) * 1e-3
    x.alpha_rad[:] = plant.alpha
    return ctrl, x, ref


def test_law_linearizes_the_output_dynamics():
    """(16)-(17): the commanded [w_dot; w_alpha] gives A u + b = nu exactly, for both
    inverses, and the null-space part lies in null(A)."""
    rng = np.random.default_rng(1)
    for weighting in ("w_rest", "unweighted"):
        params = P.replace(controller=P.controller.replace(weighting=weighting))
        for t_end in (0.5, 3.0, 7.0):
            ctrl, x, ref = flown_state(params, t_end, rng)
            w0 = np.array(ctrl.w)                  # w before the step
            out = ctrl.step(1e-9, ref, x)   # tiny dt: no spin saturation from integration
            assert out.saturation == 0
            d = Decoupling(params)
            d.update(x.alpha_rad, w0, x.R_WB, x.omega_B)
            u = np.concatenate([out.w_dot, out.w_alpha])
            nu = d.A @ u + d.b
            # nu recomputed independently from (18)-(20)
            g = ctrl.gains
            e_p = ref.p_W - x.p_W
            R_BD = x.R_WB.T @ ref.R_WD
            e_R = 0.5 * vee(R_BD - R_BD.T)    # (19); vee of a skew matrix
            nu_p = (ref.j_W + np.array(g.K_p1) * (ref.a_W - d.p_ddot_W)
                    + np.array(g.K_p2) * (ref.v_W - x.v_W) + np.array(g.K_p3) * e_p)
            nu_r = (R_BD @ ref.omega_ddot_D
                    + np.array(g.K_w1) * (R_BD @ ref.omega_dot_D - d.omega_dot_B)
                    + np.array(g.K_w2) * (R_BD @ ref.omega_D - x.omega_B)
                    + np.array(g.K_w3) * e_R)
            nu_ref = np.concatenate([nu_p, nu_r])
            # Cholesky of (A S)(A S)^T squares the condition number: 1e-6 relative
            np.testing.assert_allclose(nu, nu_ref, rtol=1e-6, atol=1e-6 * np.abs(nu_ref).max())


def test_nullspace_term_does_not_disturb_the_outputs():
    rng = np.random.default_rng(2)
    ctrl0, x, ref = flown_state(P, 3.0, rng)
    w_off = (np.array(ctrl0.w) * np.array([1.04, 0.97, 1.02, 0.98])).tolist()
    outs = []
    for k_H in (0.0, 1.0):
        ctrl = TrackingController(P, GAIN_PRESETS["ideal"].replace(k_H=k_H))
        ctrl.reset(w_off)
        o = ctrl.step(1e-9, ref, x)
        assert o.saturation == 0
        outs.append(np.concatenate([o.w_dot, o.w_alpha]))
    d = Decoupling(P)
    d.update(x.alpha_rad, np.array(w_off), x.R_WB, x.omega_B)
    du = outs[1] - outs[0]
    assert np.linalg.norm(du) > 100.0                        # the term acts ...
    np.testing.assert_allclose(d.A @ du, 0.0, atol=1e-9 * np.linalg.norm(du))  # ... unseen
    # and it decreases H to first order
    gH = TrackingController(P).cost.grad(np.array(w_off))
    assert gH @ du[:4] < 0


def test_gains_swap_between_steps_and_refuse_unstable_sets():
    from holofc.params import Gains, ParamError

    ctrl = TrackingController(P)
    new = GAIN_PRESETS["realistic"]
    ctrl.set_gains(new)
    assert ctrl.gains is new
    with pytest.raises(ParamError, match="not Hurwitz"):
        Gains(K_w1=(10.0, 10.0, 10.0), K_w2=(10.0, 10.0, 10.0), K_w3=(200.0, 200.0, 200.0))
    with pytest.raises(ParamError, match="K_p"):
        Gains(K_p3=(-1.0, 1.0, 1.0))


def test_saturation_is_reported_not_silent():
    ctrl = TrackingController(P)
    x = ControllerInput()
    ref = Reference()
    ref.p_W[:] = (5.0, 0.0, 0.0)           # absurd sideways step: tilt rates beyond 4.1 rad/s
    sat_bits = 0
    for _ in range(50):
        out = ctrl.step(0.002, ref, x)
        sat_bits |= out.saturation
        assert np.all(np.abs(out.w_alpha) <= P.actuators.tilt_rate_max_rad_s + 1e-12)
        mags = np.array([1, -1, 1, -1]) * out.w
        assert np.all(mags >= P.propeller.wbar_min_rad_s ** 2 - 1e-6)
        assert np.all(mags <= P.propeller.wbar_max_rad_s ** 2 + 1e-6)
    assert sat_bits & SAT_TILT_RATE
    assert ctrl.counters.tilt_rate > 0
    # pushing the spins down hard hits the low bound, flagged too
    ctrl = TrackingController(P)
    ref = Reference()
    ref.p_W[:] = (0.0, 0.0, -50.0)
    bits = 0
    for _ in range(400):
        bits |= ctrl.step(0.002, ref, ControllerInput()).saturation
    assert bits & SAT_SPIN_LOW and ctrl.counters.spin_low > 0


def test_exp_so3_matches_scipy():
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(7)
    for scale in (1e-10, 1e-5, 0.3, 3.0):
        for _ in range(20):
            v = rng.normal(size=3) * scale
            np.testing.assert_allclose(exp_so3(v), Rotation.from_rotvec(v).as_matrix(),
                                       atol=1e-14)
