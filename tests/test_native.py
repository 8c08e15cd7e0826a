"""holofc._native (holofc/_native.c) against the Python float paths it transcribes and
against the numpy reference model; its argument checking; the HOLOFC_NATIVE switch."""

import os

import numpy as np
import pytest

from holofc import native as native_sel
from holofc.control.tracking import SAT_RANK, ControllerInput, Reference, TrackingController
from holofc.model.actuators import MotorLoop, ServoDynamics
from holofc.model.decoupling import Decoupling
from holofc.model.dynamics import VehicleModel
from holofc.model.fast_dynamics import ScalarDynamics
from holofc.model.so3 import exp_so3
from holofc.params import Params
from holofc.sim.closed_loop import SimConfig, run_sim
from holofc.sim.plant import IDX, Plant

P = Params()
SIGMA = np.array([1.0, -1.0, 1.0, -1.0])
nat = native_sel.native
needs_native = pytest.mark.skipif(nat is None, reason="HOLOFC_NATIVE=0: Python paths only")


def test_native_module_is_built():
    """CI builds it (setup.py); a missing module would silently cost 4-10x in speed."""
    if os.environ.get("HOLOFC_NATIVE") == "0":
        pytest.skip("HOLOFC_NATIVE=0 selects the Python paths on purpose")
    assert nat is not None, "holofc._native did not build or import: see pip's build log"


def test_switch_refuses_a_bad_value():
    assert native_sel.load("0") is None
    with pytest.raises(ValueError, match="HOLOFC_NATIVE='yes'.*0.*1"):
        native_sel.load("yes")


def _random_state(rng, n_extra=True):
    y = np.zeros(IDX.N)
    y[IDX.p] = rng.normal(size=3)
    y[IDX.v] = rng.normal(size=3)
    q = rng.normal(size=4)
    y[IDX.q] = q / np.linalg.norm(q)
    y[IDX.omega] = rng.normal(scale=2.0, size=3)
    y[IDX.alpha] = rng.uniform(-2.0, 2.0, 4)
    y[IDX.wbar] = SIGMA * rng.uniform(100.0, 700.0, 4) * rng.choice([1, -1], 4)
    y[IDX.x2] = rng.normal(scale=0.5, size=4)
    return y


@needs_native
def test_rhs_equals_the_float_path():
    m = VehicleModel(P)
    fast = ScalarDynamics(m)
    body = Plant(P)._native
    rng = np.random.default_rng(3)
    for _ in range(200):
        y = _random_state(rng)
        ad, add, wbd = (rng.normal(scale=s, size=4) for s in (3.0, 50.0, 5e3))
        out_py = [0.0] * 13
        fast.rhs(y.tolist(), ad.tolist(), add.tolist(), wbd.tolist(), out_py)
        out_c = np.zeros(13)
        body.rhs(y, ad, add, wbd, out_c)
        np.testing.assert_allclose(out_c, out_py, rtol=1e-14, atol=1e-14)
        # and the tilt-rate jump
        d = rng.normal(size=4)
        np.testing.assert_allclose(body.tilt_jump(y[IDX.alpha], d),
                                   fast.tilt_jump(y.tolist(), d.tolist()), rtol=1e-14,
                                   atol=1e-18)


def _realistic_plant():
    servo = ServoDynamics.from_tf(P.actuators.servo_num, P.actuators.servo_den,
                                  rate_max_rad_s=P.actuators.tilt_rate_max_rad_s)
    motor = MotorLoop(P.actuators.motor_tau_s, P.propeller.wbar_max_rad_s,
                      directions=P.propeller.spin_sign)
    return Plant(P, realistic=True, servo=servo, motor=motor)


@needs_native
@pytest.mark.parametrize("realistic", [False, True])
def test_step_equals_the_float_path(realistic):
    """Whole RK4 steps: the compiled step against the Python float step (the Plant with its
    native body removed), inputs that drive the servo into its rate limit and end stops."""
    rng = np.random.default_rng(11)
    plants = [(_realistic_plant() if realistic else Plant(P)) for _ in range(2)]
    c, py = plants
    py._native = None
    for pl in plants:
        pl.set_state([0, 0, 1], [0.1, -0.2, 0.05], exp_so3([0.3, 0.2, -0.1]),
                     [0.3, -0.2, 0.4], [0.4, -0.3, 1.5, -0.1], SIGMA * 470.0)
    saturated = 0
    for k in range(1500):
        if realistic:
            u = rng.uniform(-2.5, 2.5, 4) if k % 250 == 0 else c.servo_u
            cmd = rng.uniform(300.0, 800.0, 4)
            for pl in plants:
                pl.set_servo_input(u)
                pl.set_motor_setpoint(cmd)
            alpha = c.alpha
            saturated += int(np.any(np.abs(alpha) >= np.pi / 2 - 1e-9))
        else:
            wd, wa = SIGMA * rng.normal(scale=3e3, size=4), rng.normal(scale=0.3, size=4)
            for pl in plants:
                pl.set_ideal_inputs(wd, wa)
        for pl in plants:
            pl.step(0.002, substeps=2 if k % 2 else 1)
    np.testing.assert_allclose(c.y, py.y, rtol=1e-12, atol=1e-12)
    if realistic:
        assert saturated > 0, "the inputs never reached an end stop: the test lost its point"


@needs_native
def test_decoupling_equals_the_reference():
    rng = np.random.default_rng(7)
    a, b = Decoupling(P), Decoupling(P)
    assert a._native is not None
    for _ in range(100):
        alpha = rng.uniform(-2, 2, 4)
        w = SIGMA * rng.uniform(1e4, 5e5, 4) * rng.choice([1, -1], 4)
        R = exp_so3(rng.normal(size=3))
        om = rng.normal(size=3)
        a.update_native(alpha, w.tolist(), R, om)
        b.update(alpha, w, R, om)
        for name in ("A", "b", "p_ddot_W", "omega_dot_B", "F_B", "tau_B"):
            np.testing.assert_allclose(getattr(a, name), getattr(b, name), rtol=1e-12,
                                       atol=1e-12 * np.abs(getattr(b, name)).max() + 1e-300,
                                       err_msg=name)
        # a transposed (non-contiguous) rotation is read element by element, not misread
        a.update_native(alpha, w, np.ascontiguousarray(R.T).T, om)
        np.testing.assert_allclose(a.A, b.A, rtol=1e-12, atol=1e-9)


@needs_native
@pytest.mark.parametrize("weighting", ["w_rest", "unweighted"])
def test_weighted_solve_equals_python_and_pinv(weighting):
    params = P.replace(controller=P.controller.replace(weighting=weighting))
    ctrl = TrackingController(params)
    d = Decoupling(params)
    rng = np.random.default_rng(2)
    for _ in range(50):
        w = SIGMA * rng.uniform(1e5, 4e5, 4)
        d.update(rng.uniform(-1.5, 1.5, 4), w, exp_so3(rng.normal(size=3)), rng.normal(size=3))
        nu_b = rng.normal(size=6) * 5
        zb = np.concatenate([rng.normal(size=4) * 1e2, np.zeros(4)])
        u_c, u_py = np.zeros(8), np.zeros(8)
        assert nat.weighted_solve(d.A, ctrl.S, nu_b, zb, u_c) == 0
        assert ctrl._solve_qr(d.A, ctrl.S, nu_b, zb, u_py) == 0
        M = d.A * ctrl.S
        Mp = np.linalg.pinv(M)
        u_ref = (Mp @ nu_b + zb - Mp @ (M @ zb)) * ctrl.S
        scale = np.abs(u_ref).max()
        np.testing.assert_allclose(u_c, u_ref, atol=1e-9 * scale)
        np.testing.assert_allclose(u_c, u_py, atol=1e-9 * scale)
        # (17): A u = nu - b, to the conditioning of the problem (QR: cond(M), not cond^2)
        np.testing.assert_allclose(d.A @ u_c, nu_b, atol=1e-8 * np.abs(nu_b).max())


@pytest.mark.parametrize("use_native", [True, False])
def test_rank_loss_is_reported_and_flagged(use_native):
    """Arms 1 and 3 stopped (w = 0) with their axes level: A has rank 5. Both solvers
    report it, and the controller falls back to least squares and flags SAT_RANK."""
    if use_native and nat is None:
        pytest.skip("holofc._native not in use")
    if use_native:
        ctrl = TrackingController(P)
        solve = nat.weighted_solve
    else:  # the whole Python law, not only its solver
        with native_sel.python_paths():
            ctrl = TrackingController(P)
        solve = ctrl._solve_qr
    assert (ctrl._law is not None) == use_native
    d = Decoupling(P)
    w = SIGMA * np.array([0.0, 2.5e5, 0.0, 2.5e5])
    d.update(np.zeros(4), w, np.eye(3), np.zeros(3))
    assert np.linalg.matrix_rank(d.A) == 5
    u = np.full(8, 7.0)
    assert solve(d.A, ctrl.S, np.ones(6), np.zeros(8), u) > 0
    assert np.all(u == 7.0), "a refused solve must leave u_out untouched"
    ctrl.reset(w)
    out = ctrl.step(0.002, Reference(), ControllerInput())
    assert out.saturation & SAT_RANK
    assert ctrl.counters.rank == 1
    assert np.all(np.isfinite(out.w_alpha))


@needs_native
def test_bad_arguments_raise_clear_errors():
    body = Plant(P)._native
    with pytest.raises(TypeError, match="out: need a float64 array"):
        body.rhs(np.zeros(25), np.zeros(4), np.zeros(4), np.zeros(4), np.zeros(13).astype("f4"))
    with pytest.raises(ValueError, match="y: need 21"):
        body.rhs(np.zeros(10), np.zeros(4), np.zeros(4), np.zeros(4), np.zeros(13))
    with pytest.raises(TypeError, match="y: need a writable"):
        body.step((0.0,) * 25, np.zeros(4), np.zeros(4), 0.002, 1, False)
    with pytest.raises(ValueError, match="substeps"):
        body.step(np.zeros(25), np.zeros(4), np.zeros(4), 0.002, 0, False)
    with pytest.raises(RuntimeError, match="set_servo"):
        body.step(np.zeros(25), np.zeros(4), np.zeros(4), 0.002, 1, True)
    with pytest.raises(TypeError, match="A: need a C-contiguous 6 x m"):
        nat.weighted_solve(np.zeros((5, 8)), np.ones(8), np.zeros(6), np.zeros(8), np.zeros(8))
    with pytest.raises(TypeError):
        body.tilt_jump(["a"] * 4, np.zeros(4))
    with pytest.raises(ValueError, match="rotors"):
        nat.Body([], (1, 1, 1), (1, 1, 1), 1.0, 9.81, (0, 0, 1), (0, 0, 1))


def test_closed_loop_same_with_and_without_native(monkeypatch):
    """The ideal eight-shape, 1.5 s, flown by both paths: the same flight to ~1e-9."""
    if nat is None:
        pytest.skip("holofc._native not in use")
    cfg = SimConfig(scenario="eight", mode="ideal", duration_s=1.5)
    r_c = run_sim(cfg, P)
    monkeypatch.setattr(native_sel, "native", None)
    r_py = run_sim(cfg, P)
    for key in ("mean", "max"):
        assert r_c.summary["position_error_m"][key] == pytest.approx(
            r_py.summary["position_error_m"][key], rel=1e-6, abs=1e-12)
    assert r_c.summary["mean_spin_rad_s"] == pytest.approx(r_py.summary["mean_spin_rad_s"],
                                                           rel=1e-9)


def test_copies_and_pickles_carry_the_compiled_objects():
    """The emulator deep-copies its plant; a controller may be pickled for a worker."""
    import copy
    import pickle

    pl = _realistic_plant()
    pl.set_state([0, 0, 1], np.zeros(3), np.eye(3), np.zeros(3), np.full(4, 0.2),
                 SIGMA * 450.0)
    for twin in (copy.deepcopy(pl), pickle.loads(pickle.dumps(pl))):
        assert (twin._native is None) == (pl._native is None)
        twin.step(0.002)
        pl2 = copy.deepcopy(pl)
        pl2.step(0.002)
        np.testing.assert_array_equal(twin.y, pl2.y)
    ctrl = TrackingController(P)
    twin = pickle.loads(pickle.dumps(ctrl))
    a = ctrl.step(0.002, Reference(), ControllerInput()).w_alpha.copy()
    b = twin.step(0.002, Reference(), ControllerInput()).w_alpha
    np.testing.assert_array_equal(a, b)
    assert (twin.model._native is None) == (ctrl.model._native is None)


def test_copied_decoupling_writes_its_own_outputs():
    import copy

    d = Decoupling(P)
    twin = copy.deepcopy(d)
    ref = Decoupling(P)
    ref.update(np.full(4, 0.3), SIGMA * 2.5e5, np.eye(3), np.zeros(3))
    updates = [twin.update_fast] + ([twin.update_native] if twin._native is not None else [])
    for update in updates:
        twin.A[:] = 0.0
        update(np.full(4, 0.3), SIGMA * 2.5e5, np.eye(3), np.zeros(3))
        np.testing.assert_allclose(twin.A, ref.A, rtol=1e-12)
        assert np.all(d.A == 0.0), "the copy shares no buffer with the original"


def _flown_pair(weighting="w_rest"):
    """Two controllers, compiled law and Python law, and a state along the eight."""
    params = P.replace(controller=P.controller.replace(weighting=weighting))
    c = TrackingController(params)
    with native_sel.python_paths():
        py = TrackingController(params)
    assert py._law is None and py.model._native is None
    return params, c, py


@needs_native
@pytest.mark.parametrize("weighting", ["w_rest", "unweighted"])
def test_law_step_equals_the_python_law(weighting):
    """Whole controller steps along random states, references and live changes of the
    gains and of H's weights: the compiled input side equals _law_inputs_py."""
    from holofc.control.nullspace import NullspaceCost
    from holofc.control.trajectory import eight_shape

    params, c, py = _flown_pair(weighting)
    assert c._law is not None
    rng = np.random.default_rng(21)
    traj = eight_shape()
    ref = Reference()
    for k in range(300):
        traj.sample(0.37 * k, ref)
        x = ControllerInput()
        x.p_W[:] = ref.p_W + rng.normal(scale=0.05, size=3)
        x.v_W[:] = ref.v_W + rng.normal(scale=0.05, size=3)
        x.R_WB[:] = ref.R_WD @ exp_so3(rng.normal(scale=0.1, size=3))
        x.omega_B[:] = rng.normal(scale=0.3, size=3)
        x.alpha_rad[:] = rng.uniform(-1.0, 1.0, 4)
        if k == 100:  # live gain change
            g = params.gains.replace(K_w3=tuple(2.0 * v for v in params.gains.K_w3))
            c.set_gains(g)
            py.set_gains(g)
        if k == 200:  # live change of the H weights
            for ctl in (c, py):
                ctl.cost = NullspaceCost(ctl.w_min, ctl.w_rest, 9.0, 0.3)
        oc = c.step(0.002, ref, x)
        op = py.step(0.002, ref, x)
        for name in ("w", "w_dot", "w_alpha", "e_P_W", "e_R"):
            a, b = getattr(oc, name), getattr(op, name)
            np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9 * (np.abs(b).max() + 1e-12),
                                       err_msg=f"step {k}: {name}")
        assert oc.saturation == op.saturation
        assert oc.H == pytest.approx(op.H, rel=1e-8)  # steep near w_min: tan(.)^2
        np.testing.assert_allclose(c.model.A, py.model.A, rtol=1e-9, atol=1e-12)
    assert c.counters == py.counters


@needs_native
def test_law_argument_errors():
    _, c, _ = _flown_pair()
    args = [np.zeros(4), [0.0] * 4, np.eye(3), np.zeros(3), c.model._buf] + \
        [np.zeros(3)] * 4 + [np.eye(3)] + [np.zeros(3)] * 5 + \
        [np.zeros(6), np.zeros(8), np.zeros(8), np.zeros(3), np.zeros(3)]
    with pytest.raises(TypeError, match="step\\(\\) takes 20 arguments"):
        c._law.step(*args[:-1])
    bad = list(args)
    bad[17] = np.zeros(2)
    with pytest.raises(TypeError, match="u_out"):
        c._law.step(*bad)
    with pytest.raises(ValueError, match="gains"):
        c._law.set_gains([1.0] * 5)


def test_cli_refuses_a_bad_switch_with_a_message():
    import subprocess
    import sys

    env = dict(os.environ, HOLOFC_NATIVE="yes")
    r = subprocess.run([sys.executable, "-m", "holofc.cli", "sim", "hover", "--duration", "0.1"],
                       capture_output=True, text=True, env=env, timeout=60)
    assert r.returncode == 2
    assert "HOLOFC_NATIVE='yes': must be 0" in r.stderr and "Traceback" not in r.stderr
