"""The model against independent computations: (11) by hand, finite differences,
conservation laws, equilibria, scipy's integrator, and the simplified model."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from holofc.model.decoupling import Decoupling
from holofc.model.dynamics import BodyState, JointMotion, VehicleModel
from holofc.model.geometry import RotorSet, rotors_from_params
from holofc.model.propeller import PropellerMaps, brent_root, w_rest
from holofc.model.so3 import exp_so3, rot_x, rot_z
from holofc.params import Params
from holofc.sim.plant.plant import IDX, Plant

P = Params()
SIGMA = np.array([1.0, -1.0, 1.0, -1.0])


def paper_F_tau(alpha, L, kf, km):
    """(11) exactly as printed in the paper."""
    s, c = np.sin(alpha), np.cos(alpha)
    s1, s2, s3, s4 = s
    c1, c2, c3, c4 = c
    F = np.array([[0, -kf * s2, 0, kf * s4],
                  [-kf * s1, 0, kf * s3, 0],
                  [kf * c1, -kf * c2, kf * c3, -kf * c4]])
    tau = np.array([[0, -L * kf * c2 - km * s2, 0, L * kf * c4 + km * s4],
                    [-L * kf * c1 + km * s1, 0, L * kf * c3 - km * s3, 0],
                    [-L * kf * s1 - km * c1, L * kf * s2 - km * c2, -L * kf * s3 - km * c3,
                     L * kf * s4 - km * c4]])
    return F, tau


def random_state(rng):
    alpha = rng.uniform(-1.5, 1.5, 4)
    w = SIGMA * rng.uniform(126.0 ** 2, 700.0 ** 2, 4)
    R = exp_so3(rng.normal(size=3))
    omega = rng.normal(scale=0.5, size=3)
    return alpha, w, R, omega


def test_allocation_matches_eq11_by_hand():
    rs = RotorSet(rotors_from_params(P))
    rng = np.random.default_rng(0)
    kf, km, L = 1.56e-5, 2.2e-7, P.vehicle.arm_length_m
    for _ in range(20):
        alpha = rng.uniform(-math.pi, math.pi, 4)
        F, tau = rs.allocation(alpha, kf, km)
        F_ref, tau_ref = paper_F_tau(alpha, L, kf, km)
        np.testing.assert_allclose(F, F_ref, atol=1e-18)
        np.testing.assert_allclose(tau, tau_ref, atol=1e-18)


def test_rotor_frames_follow_the_paper():
    """^B R_Pi = R_Z((i-1) pi/2) R_X(alpha_i), ^B O_Pi = R_Z((i-1) pi/2) [L 0 0]."""
    rs = RotorSet(rotors_from_params(P))
    alpha = np.array([0.3, -0.7, 1.1, 0.2])
    R_BP = rs.R_BP(alpha)
    for i in range(4):
        ref = rot_z(i * math.pi / 2) @ rot_x(alpha[i])
        np.testing.assert_allclose(R_BP[i], ref, atol=1e-15)
        np.testing.assert_allclose(rs.O[:, i], rot_z(i * math.pi / 2) @ [0.3, 0, 0], atol=1e-15)


def test_counter_rotation_hovers_without_yaw_torque():
    """PAPER_NOTES 1: at alpha = 0, w = (w_r, -w_r, w_r, -w_r) gives 4 k_f w_r up, no torque."""
    dec = Decoupling(P)
    wr = 2.0e5
    F, tau = dec.wrench(np.zeros(4), SIGMA * wr)
    T = float(PropellerMaps.from_params(P).thrust(wr))
    np.testing.assert_allclose(F, [0, 0, 4 * T], rtol=1e-12)
    np.testing.assert_allclose(tau, 0.0, atol=1e-15)


def test_polynomials_and_w_rest():
    maps = PropellerMaps.from_params(P)
    # (26) is negative in the flight range; its magnitude is the drag (PAPER_NOTES 2)
    raw = -5.41e-19 * 450.0 ** 6 + 2.50e-13 * 450.0 ** 4 - 2.53e-7 * 450.0 ** 2
    assert raw < 0 and float(maps.drag(450.0 ** 2)) == pytest.approx(-raw)
    # k_f, k_m are the derivatives of the maps (finite differences)
    for w in (1e4, 2e5, 5e5):
        h = 1.0
        assert float(maps.k_f(w)) == pytest.approx(
            (float(maps.thrust(w + h)) - float(maps.thrust(w - h))) / (2 * h), rel=1e-7)
        assert float(maps.k_m(w)) == pytest.approx(
            (float(maps.drag(w + h)) - float(maps.drag(w - h))) / (2 * h), rel=1e-7)
    # PAPER_NOTES 15: polynomial hover 449.85 rad/s, (22) linearised at 450 rad/s 441.6 rad/s
    assert math.sqrt(w_rest(P)) == pytest.approx(449.855, abs=0.01)
    p22 = P.replace(propeller=P.propeller.replace(w_rest_rule="eq22"))
    assert math.sqrt(w_rest(p22)) == pytest.approx(441.64, abs=0.01)
    assert 4 * float(maps.thrust(w_rest(P))) == pytest.approx(1.32 * 9.81, rel=1e-10)


def test_brent_root_is_scipys_brentq_bit_for_bit():
    """propeller.brent_root takes scipy.optimize.brentq's steps (the daemon's process does
    not import scipy.optimize for it): the same root to the last bit on hover-thrust
    cubics and on a transcendental equation, and the same refusal of a bad bracket."""
    from scipy.optimize import brentq

    rng = np.random.default_rng(1)
    for _ in range(3000):
        c3, c2, c1 = rng.uniform(-1, 1, 3) * 10.0 ** rng.integers(-12, -3, 3)
        c3, c1 = abs(c3), abs(c1)
        mg = rng.uniform(0.1, 50)

        def f(a, c3=c3, c2=c2, c1=c1, mg=mg):
            return 4 * ((c3 * a + c2) * a + c1) * a - mg
        hi = 1.0
        while f(hi) < 0:
            hi *= 2
        assert brent_root(f, 0.0, hi, xtol=1e-9, rtol=1e-14) == brentq(
            f, 0.0, hi, xtol=1e-9, rtol=1e-14)
        k = rng.uniform(0.1, 3)
        assert brent_root(lambda x, k=k: math.cos(x) - k * x, 0.0, 2.0) == brentq(
            lambda x, k=k: math.cos(x) - k * x, 0.0, 2.0)
    with pytest.raises(ValueError):
        brent_root(lambda x: x * x + 1, -1.0, 1.0)
    p = Params()
    maps = PropellerMaps.from_params(p)
    m, g = p.vehicle.mass_kg, p.vehicle.gravity_m_s2
    assert 4 * float(maps.thrust(maps.hover_w(m, g))) == pytest.approx(m * g, rel=1e-12)


def test_A_and_b_against_finite_differences():
    """A [w_dot; w_alpha] + b is the time derivative of (24) along the state (14)."""
    dec = Decoupling(P)
    rng = np.random.default_rng(1)
    for _ in range(10):
        alpha, w, R, omega = random_state(rng)
        w_dot = rng.normal(scale=2e4, size=4)
        w_alpha = rng.normal(scale=0.5, size=4)
        dec.update(alpha, w, R, omega)
        pred = dec.A @ np.concatenate([w_dot, w_alpha]) + dec.b

        def acc(h, alpha=alpha, w=w, R=R, omega=omega, w_dot=w_dot, w_alpha=w_alpha):
            d = Decoupling(P)
            d.update(alpha + h * w_alpha, w + h * w_dot, R @ exp_so3(omega * h), omega)
            return np.concatenate([d.p_ddot_W, d.omega_dot_B])

        h = 1e-5
        fd = (acc(h) - acc(-h)) / (2 * h)
        np.testing.assert_allclose(pred, fd, rtol=1e-6, atol=1e-6 * np.abs(fd).max())


def test_rank_of_A():
    """rank(A) = 6 with all w_i != 0 ([28] in the paper), lower when one w_i = 0."""
    dec = Decoupling(P)
    rng = np.random.default_rng(3)
    for _ in range(50):
        alpha, w, R, omega = random_state(rng)
        dec.update(alpha, w, R, omega)
        assert np.linalg.matrix_rank(dec.A) == 6
    # one propeller stopped: its tilt column vanishes (no thrust to turn) ...
    for i in range(4):
        alpha, w, R, omega = random_state(rng)
        w[i] = 0.0
        dec.update(alpha, w, R, omega)
        np.testing.assert_array_equal(dec.A[:, 4 + i], 0.0)
        assert np.linalg.matrix_rank(dec.A[:, 4:]) == 3
    # ... but with the dynamic extension the seven other columns still span R^6 in
    # general (w_dot_i keeps acting through k_f(0) > 0): all w_i != 0 guarantees rank 6,
    # one w_i = 0 does not lose it. Level, with both propellers of the X arm stopped,
    # nothing can push along Y_B: rank 5.
    w = SIGMA * 2e5
    w[0] = w[2] = 0.0
    dec.update(np.zeros(4), w, np.eye(3), np.zeros(3))
    assert np.linalg.matrix_rank(dec.A) == 5


# ---- complete model --------------------------------------------------------------------
def body(p=(0, 0, 0), v=(0, 0, 0), R=None, omega=(0, 0, 0)):
    return BodyState(np.array(p, float), np.array(v, float),
                     np.eye(3) if R is None else R, np.array(omega, float))


def no_joint_motion():
    return JointMotion(np.zeros(4), np.zeros(4), np.zeros(4))


def test_hover_equilibrium():
    m = VehicleModel(P)
    wbar = SIGMA * math.sqrt(w_rest(P))
    pdd, wd = m.accelerations(body(), np.zeros(4), wbar, no_joint_motion())
    np.testing.assert_allclose(pdd, 0.0, atol=1e-12)
    np.testing.assert_allclose(wd, 0.0, atol=1e-12)


def test_free_fall():
    m = VehicleModel(P)
    R = exp_so3([0.3, -0.2, 0.5])
    pdd, wd = m.accelerations(body(R=R), np.array([0.1, 0.2, -0.3, 0.4]), np.zeros(4),
                              no_joint_motion())
    np.testing.assert_allclose(pdd, [0, 0, -9.81], atol=1e-15)
    np.testing.assert_allclose(wd, 0.0, atol=1e-15)


def no_aero_params():
    return P.replace(propeller=P.propeller.replace(thrust_poly=(0.0, 0.0, 0.0),
                                                   drag_poly=(0.0, 0.0, 0.0)))


def test_torque_free_tumbling_conserves_momentum_with_tilting_spinning_rotors():
    """No thrust, no drag: the total angular momentum (world frame) is constant while
    the groups spin at 450 rad/s and tilt at constant rates (catches PAPER_NOTES 11)."""
    plant = Plant(no_aero_params())
    plant.set_state([0, 0, 0], [0, 0, 0], exp_so3([0.2, 0.1, -0.3]), [0.4, -0.3, 0.8],
                    [0.1, -0.2, 0.3, 0.0], SIGMA * 450.0)
    plant.set_ideal_inputs(np.zeros(4), [0.7, -0.4, 0.2, 0.5])
    L0 = plant.angular_momentum_W()
    for _ in range(500):
        plant.step(0.002, substeps=4)
    L1 = plant.angular_momentum_W()
    np.testing.assert_allclose(L1, L0, rtol=0, atol=1e-10 * np.linalg.norm(L0))
    # the literal form of (1) (omega_Pi x I_P omega_Pi) would change L by ~1e-3 here


def test_torque_free_fixed_tilt_conserves_momentum_and_energy():
    """With fixed tilts and constant spins the body is a gyrostat: |L|, L_W and
    E' = 1/2 omega^T J omega are conserved (the spin motors do no work on E')."""
    plant = Plant(no_aero_params())
    alpha = np.array([0.3, -0.5, 0.2, 0.9])
    plant.set_state([0, 0, 0], [0, 0, 0], np.eye(3), [1.0, -0.5, 0.7], alpha, SIGMA * 450.0)
    z, _ = plant.model.rotors.axes(alpha)
    J = plant.model.total_inertia(z)

    def energy():
        w = plant.omega_B
        return 0.5 * w @ J @ w

    L0, E0 = plant.angular_momentum_W(), energy()
    for _ in range(1000):
        plant.step(0.002, substeps=2)
    np.testing.assert_allclose(plant.angular_momentum_W(), L0, atol=1e-10 * np.linalg.norm(L0))
    assert energy() == pytest.approx(E0, rel=1e-9)


def test_tilt_rate_step_conserves_momentum():
    """A jump of the tilt rates is an internal impulse: L is unchanged across it."""
    plant = Plant(no_aero_params())
    plant.set_state([0, 0, 0], [0, 0, 0], np.eye(3), [0.1, 0.2, 0.3], np.zeros(4), SIGMA * 450)
    L0 = plant.angular_momentum_W()
    plant.set_ideal_inputs(np.zeros(4), [2.0, -1.0, 3.0, 0.5])
    np.testing.assert_allclose(plant.angular_momentum_W(), L0, atol=1e-14)


def test_gyroscopic_torque_of_a_tilting_rotor_has_the_derived_sign():
    """PAPER_NOTES 11: body held still, rotor 1 spinning at 450 rad/s tilting at 0.7 rad/s.
    The body applies tau_P1 = Omega x (I_P omega_P1) = -I_zz wbar alpha_dot about Y_B to the
    group (-0.0144 N m; the literal omega_P x I_P omega_P would give +0.0122 N m)."""
    m = VehicleModel(no_aero_params())
    jm = JointMotion(np.array([0.7, 0, 0, 0]), np.zeros(4), np.zeros(4))
    wbar = np.array([450.0, 0, 0, 0])
    _, wd = m.accelerations(body(), np.zeros(4), wbar, jm)
    z, _ = m.rotors.axes(np.zeros(4))
    tau_on_body = m.total_inertia(z) @ wd
    tau_P1 = -tau_on_body
    Ixx, _, Izz = m.I_P
    assert tau_P1[1] == pytest.approx(-Izz * 450.0 * 0.7, rel=1e-12)
    assert tau_P1[1] == pytest.approx(-0.0144, abs=2e-4)
    literal = 0.7 * 450.0 * (Ixx - Izz)
    assert literal == pytest.approx(0.0122, abs=2e-4)
    np.testing.assert_allclose(tau_P1[[0, 2]], 0.0, atol=1e-15)


def test_simplified_model_is_the_limit_of_the_complete_one():
    """As I_P -> 0 the complete model tends to (10) plus the omega x I_B omega term it
    drops (PAPER_NOTES 9); the difference scales with I_P."""
    rng = np.random.default_rng(4)
    alpha, w, R, omega = random_state(rng)
    wbar = np.sign(w) * np.sqrt(np.abs(w))
    jm = JointMotion(rng.normal(size=4), rng.normal(size=4) * 10, rng.normal(size=4) * 100)
    dec = Decoupling(P)
    dec.update(alpha, w, R, np.zeros(3))
    I_B = np.diag(P.vehicle.I_B_diag_kg_m2)
    errs = []
    for scale in (1.0, 1e-2, 1e-4):
        Ip = tuple(v * scale for v in P.vehicle.I_P_diag_kg_m2)
        m = VehicleModel(P.replace(vehicle=P.vehicle.replace(I_P_diag_kg_m2=Ip)))
        pdd, wd = m.accelerations(body(R=R, omega=omega), alpha, wbar, jm)
        np.testing.assert_allclose(pdd, dec.p_ddot_W, rtol=1e-12, atol=1e-12)
        # drag in the complete model uses omega_Piz = wbar + Z.omega (2)
        z, _ = m.rotors.axes(alpha)
        wPz = wbar + omega @ z
        drag_corr = -z @ (m.maps.drag(wPz * np.abs(wPz)) - m.maps.drag(w))
        simple = dec.omega_dot_B + np.linalg.solve(I_B, -np.cross(omega, I_B @ omega) + drag_corr)
        errs.append(np.linalg.norm(wd - simple))
    assert errs[1] < 2e-2 * errs[0] and errs[2] < 2e-2 * errs[1]
    assert errs[2] < 1e-3 * errs[0]


def test_fixed_step_integrator_matches_solve_ivp():
    plant = Plant(P)
    plant.set_state([0, 0, 1], [0.1, 0, 0], exp_so3([0.1, 0.2, 0.0]), [0.2, -0.1, 0.05],
                    [0.1, -0.1, 0.2, 0.05], SIGMA * 455.0)
    plant.set_ideal_inputs(SIGMA * 3e3, [0.2, -0.1, 0.05, 0.3])
    y0 = plant.y.copy()

    def f(t, y):
        out = np.zeros(IDX.N)
        plant.derivative(y, out)
        return out

    sol = solve_ivp(f, (0.0, 1.0), y0, method="DOP853", rtol=1e-12, atol=1e-12)
    for _ in range(500):
        plant.step(0.002)
    y_ref = sol.y[:, -1]
    y_ref[IDX.q] /= np.linalg.norm(y_ref[IDX.q])
    np.testing.assert_allclose(plant.y[:21], y_ref[:21], atol=1e-8)


def test_plant_step_matches_reference_step():
    """The compiled step (when built) against the numpy definition."""
    rng = np.random.default_rng(5)
    a, b = Plant(P), Plant(P)
    for pl in (a, b):
        pl.set_state([0, 0, 1], [0.1, -0.2, 0.05], exp_so3([0.3, 0.2, -0.1]), [0.3, -0.2, 0.4],
                     [0.4, -0.3, 0.2, -0.1], SIGMA * 470.0)
    for _ in range(50):
        wd, wa = SIGMA * rng.normal(scale=3e3, size=4), rng.normal(scale=0.3, size=4)
        a.set_ideal_inputs(wd, wa)
        b.set_ideal_inputs(wd, wa)
        a.step(0.002)
        b.step_reference(0.002)
    np.testing.assert_allclose(a.y, b.y, rtol=1e-11, atol=1e-12)


def test_compiled_tilt_jump_and_impulse_match_reference():
    body = Plant(P)._native
    if body is None:
        pytest.skip("holofc._native not in use: the plant runs the numpy definition")
    m = VehicleModel(P)
    rng = np.random.default_rng(9)
    for _ in range(20):
        alpha = rng.uniform(-2, 2, 4)
        dad = rng.normal(size=4)
        np.testing.assert_allclose(body.tilt_jump(alpha, dad), m.tilt_jump_domega(alpha, dad),
                                   rtol=1e-12, atol=1e-18)
        L = rng.normal(size=3)
        np.testing.assert_allclose(body.solve_inertia(alpha, L), m.solve_inertia(alpha, L),
                                   rtol=1e-12, atol=1e-18)

