"""holofc._native (holofc/_native_src/*.c) against the numpy definitions it computes (the
oracle, and what runs without it); its argument checking; the HOLOFC_NATIVE switch."""

import os
import platform

import numpy as np
import pytest

from holofc import native as native_sel
from holofc.control.tracking import SAT_RANK, ControllerInput, Reference, TrackingController
from holofc.model.actuators import MotorLoop, ServoDynamics
from holofc.model.decoupling import Decoupling
from holofc.model.dynamics import BodyState, JointMotion, VehicleModel
from holofc.model.so3 import exp_so3, quat_to_R
from holofc.params import Params
from holofc.sim.plant.closed_loop import SimConfig, run_sim
from holofc.sim.plant.plant import IDX, Plant

P = Params()
SIGMA = np.array([1.0, -1.0, 1.0, -1.0])
nat = native_sel.native
needs_native = pytest.mark.skipif(nat is None, reason="HOLOFC_NATIVE=0: numpy paths only")


def test_native_module_is_built():
    """CI builds it (setup.py); a missing module would silently cost 4-10x in speed."""
    if os.environ.get("HOLOFC_NATIVE") == "0":
        pytest.skip("HOLOFC_NATIVE=0 selects the numpy paths on purpose")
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
def test_rhs_equals_the_reference_model():
    m = VehicleModel(P)
    body = Plant(P)._native
    rng = np.random.default_rng(3)
    for _ in range(200):
        y = _random_state(rng)
        ad, add, wbd = (rng.normal(scale=s, size=4) for s in (3.0, 50.0, 5e3))
        out_c = np.zeros(13)
        body.rhs(y, ad, add, wbd, out_c)
        st = BodyState(y[IDX.p], y[IDX.v], quat_to_R(y[IDX.q]), y[IDX.omega])
        p_dd, om_d = m.accelerations(st, y[IDX.alpha], y[IDX.wbar], JointMotion(ad, add, wbd))
        np.testing.assert_allclose(out_c[3:6], p_dd, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(out_c[10:13], om_d, rtol=1e-12,
                                   atol=1e-12 * np.abs(om_d).max())
        np.testing.assert_array_equal(out_c[:3], y[IDX.v])
        # and the tilt-rate jump
        d = rng.normal(size=4)
        np.testing.assert_allclose(body.tilt_jump(y[IDX.alpha], d),
                                   m.tilt_jump_domega(y[IDX.alpha], d), rtol=1e-12,
                                   atol=1e-18)


def _realistic_plant():
    servo = ServoDynamics.from_tf(P.actuators.servo_num, P.actuators.servo_den,
                                  rate_max_rad_s=P.actuators.tilt_rate_max_rad_s)
    motor = MotorLoop(P.actuators.motor_tau_s, P.propeller.wbar_max_rad_s,
                      directions=P.propeller.spin_sign)
    return Plant(P, realistic=True, servo=servo, motor=motor)


@needs_native
@pytest.mark.parametrize("realistic", [False, True])
def test_step_equals_the_reference_step(realistic, monkeypatch):
    """Whole RK4 steps: the compiled step against the numpy step (the Plant with its
    native body removed), inputs that drive the servo into its rate limit and end stops.
    The numpy derivative normalizes each RK4 stage's quaternion before it makes R of it,
    the compiled one takes it as it is (1e-8 apart per step at the rates flown here, far
    inside RK4's own error): here the numpy plant takes it as it is too, and each step
    starts both from the compiled state, so that what is compared is one step's rounding."""
    import holofc.sim.plant.plant as plant_mod
    from holofc.model.so3 import quat_to_R_rows

    monkeypatch.setattr(plant_mod, "quat_to_R",
                        lambda q: np.array(quat_to_R_rows(*map(float, q))).reshape(3, 3))
    rng = np.random.default_rng(11)
    plants = [(_realistic_plant() if realistic else Plant(P)) for _ in range(2)]
    c, py = plants
    py._native = None
    for pl in plants:
        pl.set_state([0, 0, 1], [0.1, -0.2, 0.05], exp_so3([0.3, 0.2, -0.1]),
                     [0.3, -0.2, 0.4], [0.4, -0.3, 1.5, -0.1], SIGMA * 470.0)
    saturated = 0
    for k in range(1500):
        py.y[:] = c.y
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
        np.testing.assert_allclose(c.y, py.y, rtol=1e-12, atol=1e-12, err_msg=f"step {k}")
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
def test_weighted_solve_equals_lapack_and_pinv(weighting):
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
    updates = [twin.update] + ([twin.update_native] if twin._native is not None else [])
    for update in updates:
        twin.A[:] = 0.0
        update(np.full(4, 0.3), SIGMA * 2.5e5, np.eye(3), np.zeros(3))
        np.testing.assert_allclose(twin.A, ref.A, rtol=1e-12)
        assert np.all(d.A == 0.0), "the copy shares no buffer with the original"


def _flown_pair(weighting="w_rest", limits=True):
    """Two controllers, compiled law and numpy law, and a state along the eight."""
    params = P.replace(controller=P.controller.replace(weighting=weighting))
    c = TrackingController(params, limits=limits)
    with native_sel.python_paths():
        py = TrackingController(params, limits=limits)
    assert py._law is None and py.model._native is None
    return params, c, py


@needs_native
@pytest.mark.parametrize("weighting,limits", [("w_rest", True), ("unweighted", True),
                                              ("w_rest", False)])
def test_law_step_equals_the_numpy_law(weighting, limits):
    """Whole controller steps along random states, references and live changes of the
    gains and of H's weights: the compiled law (Law.control: input side, solve, output
    side) equals _law_inputs (numpy) and the Python output side, saturation flags included
    (spins pushed to their limits every 50 steps)."""
    from holofc.control.nullspace import NullspaceCost
    from holofc.control.trajectory import eight_shape

    params, c, py = _flown_pair(weighting, limits)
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
        if k % 50 == 25:  # at the spins' limits: the output side clips or flags
            edge = c.w_min * 1.0001 if k % 100 == 25 else c.w_max * 0.9999
            for ctl in (c, py):
                ctl.reset(ctl.sigma * edge)
        oc = c.step(0.002, ref, x)
        op = py.step(0.002, ref, x)
        np.testing.assert_array_equal(oc.spin_saturated, op.spin_saturated, err_msg=str(k))
        np.testing.assert_array_equal(oc.tilt_rate_saturated, op.tilt_rate_saturated)
        assert c.w == py.w or np.allclose(c.w, py.w, rtol=1e-9, atol=0.0)
        for name in ("w", "w_dot", "w_alpha", "e_P_W", "e_R"):
            a, b = getattr(oc, name), getattr(op, name)
            np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9 * (np.abs(b).max() + 1e-12),
                                       err_msg=f"step {k}: {name}")
        assert oc.saturation == op.saturation
        assert oc.H == pytest.approx(op.H, rel=1e-8)  # steep near w_min: tan(.)^2
        np.testing.assert_allclose(c.model.A, py.model.A, rtol=1e-9, atol=1e-12)
    assert c.counters == py.counters
    cn = c.counters
    assert cn.tilt_rate > 0 and cn.spin_low > 0 and cn.spin_high > 0, cn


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


# ------------------------------------------------------------------ Smith predictor
def _smith_pair(**kw):
    """Two SmithPredictors with the same arguments: compiled (if built) and Python."""
    from holofc.control.servo import SmithPredictor

    c = SmithPredictor(**kw)
    with native_sel.python_paths():
        py = SmithPredictor(**kw)
    assert py._c is None
    return c, py


_SMITH_OUTS = ("alpha_cmd_rad", "predicted_alpha_rad", "mismatch_rad", "saturated",
               "saturation_count", "rate_saturated")


# CPython on 32-bit x86 (Debian i386) does its float arithmetic on the x87, every
# operation rounded twice (to the x87's 64-bit mantissa, then to 53 bits); the compiled
# paths use SSE2 (setup.py) and round once. There the two agree to within rounding, not
# to the bit; everywhere else (SSE2 on both sides) to the bit.
_X87_PYTHON = platform.machine() in ("i386", "i486", "i586", "i686")


def _same_state(a, b, what):
    """State lists of the compiled and the Python Smith predictor: the same (_X87_PYTHON:
    within rounding)."""
    if _X87_PYTHON and isinstance(a, list) and a and isinstance(a[0], float):
        assert a == pytest.approx(b, rel=1e-9, abs=1e-12), what
    else:
        assert a == b, what


def _smith_same(a, b, where):
    for name in _SMITH_OUTS:
        x, y = getattr(a, name), getattr(b, name)
        assert x.dtype == y.dtype, f"{where}: {name} dtype"
        if _X87_PYTHON and x.dtype.kind == "f":
            np.testing.assert_allclose(x, y, rtol=1e-12, atol=1e-12, err_msg=f"{where}: {name}")
        else:
            np.testing.assert_array_equal(x, y, err_msg=f"{where}: {name}")
    if _X87_PYTHON:
        assert a.delayed_model_alpha_rad == pytest.approx(b.delayed_model_alpha_rad,
                                                          rel=1e-12, abs=1e-12), where
    else:
        assert a.delayed_model_alpha_rad == b.delayed_model_alpha_rad, where


class _SmithDrive:
    """A long input sequence for a SmithPredictor: reference steps every 1 s, of
    alternating sign, every other pair far beyond the end stops; a plant (first-order lag of the
    command sent 18 ms earlier) measured with noise; the 55 Hz servo clock; inputs
    alternate between arrays, lists and tuples."""

    def __init__(self, n, seed=5):
        from holofc.model.actuators import RateSampler

        self.n = n
        self.rng = np.random.default_rng(seed)
        self.rs = RateSampler(55.0, phase_s=0.0013)
        self.y = np.zeros(n)
        self.sent = [np.zeros(n)] * 9
        self.ref = np.zeros(n)

    def inputs(self, k):
        if k % 500 == 0:  # each channel: +-2.2 rad, then +-(0.2..1.4) rad, and again
            j = k // 500
            big = (j // 2 + np.arange(self.n)) % 2 == 0
            self.ref = (-1.0) ** j * np.where(big, 2.2, self.rng.uniform(0.2, 1.4, self.n))
        meas = self.y + self.rng.normal(scale=0.01, size=self.n)
        due = self.rs.due(k * 0.002)
        if k % 3 == 1:
            return self.ref.tolist(), tuple(meas.tolist()), due
        return self.ref.copy(), meas, due

    def plant(self, u):
        self.sent.append(np.array(u))
        self.y += 0.08 * (self.sent.pop(0) - self.y)


@needs_native
@pytest.mark.parametrize("n, delay_s, rate", [(4, 0.018, 4.1), (4, 0.017, 4.1), (1, 0.0173, 4.1),
                                               (1, 0.018, None), (4, 0.0171, None),
                                               (4, 0.0, 4.1)])
def test_smith_equals_the_python_path(n, delay_s, rate):
    """6 s at 500 Hz through both paths, every output compared every step (bit for bit),
    with live gain changes (kd 0 -> 0.05 -> 0.1) and a reset in the middle; the sequence
    must reach the rate limit (and its substeps), both end stops, the anti-windup in both
    of its causes and command saturation, else the comparison would prove little."""
    from holofc.control.servo import PidGains

    c, py = _smith_pair(n_channels=n, delay_s=delay_s, model_rate_max_rad_s=rate)
    assert c._c is not None
    assert c.delay_steps == py.delay_steps and c.delay_frac_s == py.delay_frac_s
    assert (c.delay_frac_s == 0.0) == (delay_s in (0.018, 0.0))
    n_sub = [0]
    substeps = py._substeps

    def counted(*a):
        n_sub[0] += 1
        return substeps(*a)

    py._substeps = counted  # the Python twin counts the substepped model steps
    drive = _SmithDrive(n)
    seen = dict.fromkeys(("rate", "stop_hi", "stop_lo", "frozen_clip", "frozen_rate"), 0)
    hi = c.alpha_max_rad
    for k in range(3000):
        if k == 1000:
            g = PidGains(kp=8.0, ki=15.0, kd=0.05, tf_s=0.004)
            c.set_gains(g)
            py.set_gains(g)
        if k == 1800:  # a kd change: the filtered D state is rescaled
            g = PidGains(kp=5.0, ki=40.0, kd=0.1, tf_s=0.01)
            c.set_gains(g)
            py.set_gains(g)
            if _X87_PYTHON:
                assert c._d == pytest.approx(py._d, rel=1e-9, abs=1e-12)
                assert c._i == pytest.approx(py._i, rel=1e-9, abs=1e-12)
            else:
                assert c._d == py._d and c._i == py._i
        if k == 2200:
            meas = drive.y.copy()
            c.reset(meas)
            py.reset(meas)
            _smith_same(c, py, "after reset")
        r, y, due = drive.inputs(k)
        i_before = list(py._i)
        u = c.step(r, y, due)
        assert py.step(r, y, due) is py.alpha_cmd_rad
        assert u is c.alpha_cmd_rad
        _smith_same(c, py, f"step {k}")
        drive.plant(u)
        seen["rate"] += int(c.rate_saturated.any())
        seen["stop_hi"] += int((c.predicted_alpha_rad == hi).any())
        seen["stop_lo"] += int((c.predicted_alpha_rad == -hi).any())
        for ch in range(n):
            if py._i[ch] == i_before[ch] and py._e[ch] != 0.0:
                if abs(py._v[ch]) > hi:
                    seen["frozen_clip"] += 1
                elif py._rsat[ch] != 0:
                    seen["frozen_rate"] += 1
    # the whole state, not only the outputs
    for name in py._STATE:
        _same_state(getattr(c, name), getattr(py, name), name)
    _same_state(c._bw._z1, py._bw._z1, "_bw._z1")
    _same_state(c._bw._z2, py._bw._z2, "_bw._z2")
    assert c.saturation_count.sum() > 0 and seen["frozen_clip"] > 0
    assert seen["stop_hi"] > 0 and seen["stop_lo"] > 0, seen
    if rate is None:
        assert seen["rate"] == 0 and n_sub[0] == 0
    else:
        assert seen["rate"] > 0 and seen["frozen_rate"] > 0 and n_sub[0] > 0, (seen, n_sub)


@needs_native
def test_smith_scalar_and_odd_inputs_as_the_python_path():
    """_floats' forms: a scalar for every channel, a 0-d array, ints, strided and
    non-float64 arrays, memoryviews."""
    c, py = _smith_pair()
    base = np.linspace(-0.3, 0.4, 8)
    forms = [(0.3, 0.1), (np.float64(-0.2), 1), (np.array(0.25), [0, 0, 0, 0]),
             (base[::2], np.arange(4)), (np.arange(4, dtype=np.float32) / 7, memoryview(base[:4])),
             (True, (0.1, 0.2, 0.3, 0.4))]
    for k, (r, y) in enumerate(forms * 20):
        c.step(r, y, k % 3 == 0)
        py.step(r, y, k % 3 == 0)
        _smith_same(c, py, f"form {k % len(forms)}")
    c.reset(0.2)
    py.reset(0.2)
    _smith_same(c, py, "reset(scalar)")


def test_smith_copies_and_pickles_continue_identically():
    """deepcopy and pickle mid-sequence (of the predictor and of a whole FlightStack):
    the twin continues exactly as the original, with outputs of its own; a compiled
    predictor's pickle loads as a Python one where the module is not in use."""
    import copy
    import pickle

    from holofc.control.servo import PidGains
    from holofc.control.stack import FlightStack

    sp = _smith_pair(kd=0.02)[0]
    drive = _SmithDrive(4, seed=9)
    for k in range(700):
        r, y, due = drive.inputs(k)
        drive.plant(sp.step(r, y, due))
    with native_sel.python_paths():
        as_py = pickle.loads(pickle.dumps(sp))
    assert as_py._c is None
    twins = [copy.deepcopy(sp), pickle.loads(pickle.dumps(sp)), as_py,
             copy.deepcopy(copy.deepcopy(as_py))]
    for t in twins[:2]:
        assert (t._c is None) == (sp._c is None)
    for t in twins:
        assert t.alpha_cmd_rad is not sp.alpha_cmd_rad
        _smith_same(t, sp, "copied")
    for k in range(700, 1400):
        if k == 1000:
            for s in [sp] + twins:
                s.set_gains(PidGains(kp=6.0, ki=20.0, kd=0.04, tf_s=0.005))
        r, y, due = drive.inputs(k)
        u = sp.step(r, y, due).copy()
        for t in twins:
            np.testing.assert_array_equal(t.step(r, y, due), u)
            _smith_same(t, sp, f"twin at step {k}")
        drive.plant(u)
    stack = FlightStack(P)
    stack.smith.reset([0.1, -0.2, 0.3, 0.0])
    for k in range(100):
        stack.smith.step([0.5, -1.0, 2.0, 0.0], [0.1, -0.2, 0.3, 0.0], k % 9 == 0)
    for st2 in (copy.deepcopy(stack), pickle.loads(pickle.dumps(stack))):
        assert (st2.smith._c is None) == (stack.smith._c is None)
        a = copy.deepcopy(stack.smith)
        before = stack.smith.alpha_cmd_rad.copy()
        for k in range(50):
            st2.smith.step([0.5, -1.0, 2.0, 0.0], [0.2, -0.1, 0.3, 0.0], k % 9 == 0)
            a.step([0.5, -1.0, 2.0, 0.0], [0.2, -0.1, 0.3, 0.0], k % 9 == 0)
        _smith_same(st2.smith, a, "copied stack")
        np.testing.assert_array_equal(stack.smith.alpha_cmd_rad, before)


@needs_native
def test_smith_bad_arguments_raise_clear_errors():
    c, py = _smith_pair()
    for sp in (c, py):
        sp.step(np.full(4, 0.3), np.zeros(4), True)
    snap = c._native_state()
    bad = [(([0.0] * 3, np.zeros(4), True), ValueError, "channels"),
           ((np.zeros(4), np.zeros(5), True), ValueError, "channels"),
           ((np.zeros((4, 1)), np.zeros(4), True), (TypeError, ValueError), None),
           ((None, np.zeros(4), True), TypeError, None),
           ((["a"] * 4, np.zeros(4), True), ValueError, "float"),
           (([object()] * 4, np.zeros(4), True), TypeError, "float"),
           ((np.zeros(4, dtype=complex), np.zeros(4), True), TypeError, "complex"),
           ((np.zeros(4), np.zeros(4), np.ones(3)), ValueError, "ambiguous")]
    for args, exc, match in bad:
        for sp in (c, py):
            with pytest.raises(exc, match=match):
                sp.step(*args)
    with pytest.raises(TypeError, match="takes 3 arguments"):
        c._c.step(np.zeros(4), np.zeros(4))
    with pytest.raises(ValueError, match="channels"):
        c.reset([0.0, 1.0])
    with pytest.raises(AttributeError):  # as the Python path: not a PidGains
        c.set_gains(None)
    with pytest.raises(TypeError):
        c._c.set_gains("a", 1.0, 0.0, 0.0)
    # nothing changed by the refused calls (the compiled step reads all inputs first)
    assert c._native_state().keys() == snap.keys()
    for name in c._STATE:
        assert getattr(c, name) == snap[name], name
    # the state loader refuses what does not fit, whole
    st = c._c.state()
    for i, v in ((0, [0.0] * 3), (4, st[4][:-1]), (5, c._hist_len), (12, [2, 0, 0, 0]),
                 (13, [0.0] * 4)):
        broken = list(st)
        broken[i] = v
        with pytest.raises(ValueError):
            c._c.set_state(broken)
    with pytest.raises(ValueError, match="15 items"):
        c._c.set_state(st[:14])
    assert c._c.state() == st
    # the constructor checks its output arrays; an uninitialized object refuses to step
    outs = [np.zeros(4)] * 3 + [np.zeros(4, bool), np.zeros(4, np.int64), np.zeros(4, bool)]
    nat.Smith(4, 9, 10, [0.0] * 31, [1.0, 1.0, 0.0, 0.0], outs)
    for i, arr in ((0, np.zeros(3)), (3, np.zeros(4)), (4, np.zeros(4, np.int32)),
                   (1, np.zeros(8)[::2]), (2, np.zeros(4).astype("f4"))):
        wrong = list(outs)
        wrong[i] = arr
        with pytest.raises(TypeError, match="need a"):
            nat.Smith(4, 9, 10, [0.0] * 31, [1.0, 1.0, 0.0, 0.0], wrong)
    with pytest.raises(TypeError, match="writable"):
        ro = np.zeros(4)
        ro.flags.writeable = False
        nat.Smith(4, 9, 10, [0.0] * 31, [1.0, 1.0, 0.0, 0.0], [ro] + outs[1:])
    with pytest.raises(ValueError, match="consts"):
        nat.Smith(4, 9, 10, [0.0] * 30, [1.0, 1.0, 0.0, 0.0], outs)
    with pytest.raises(ValueError, match="delay_steps"):
        nat.Smith(4, -1, 10, [0.0] * 31, [1.0, 1.0, 0.0, 0.0], outs)
    with pytest.raises(ValueError, match="n_channels"):
        nat.Smith(-1, 9, 10, [0.0] * 31, [1.0, 1.0, 0.0, 0.0], outs)
    with pytest.raises(RuntimeError, match="not initialized"):
        nat.Smith.__new__(nat.Smith).step(np.zeros(4), np.zeros(4), True)
    with pytest.raises(RuntimeError, match="already initialized"):
        c._c.__init__(4, 9, 10, [0.0] * 31, [1.0, 1.0, 0.0, 0.0], outs)


@needs_native
def test_compiled_attribute_access_is_getattr_and_setattr():
    """The compiled code reads and writes the __slots__ attributes of registered classes
    (holofc.slotstate's SlotMeta registers every Slotted class) at their offsets
    (_native_src/bind_attr.c, attr_get / attr_set): what getattr / setattr give, through
    a class changed after the first access, a subclass, an unset slot, a property, a
    __getattr__ hook, a plain instance dict, an unregistered class and many types at
    once (the cache's collisions). slot_offset_c says which path was taken."""
    from holofc.slotstate import SlotMeta, Slotted

    get, put, off = nat.getattr_c, nat.setattr_c, nat.slot_offset_c

    class S(Slotted):
        __slots__ = ("a", "b", "__dict__")

    s = S()
    assert off(s, "a") >= 0 and off(s, "b") >= 0 and off(s, "c") == -1
    s.a = 1.5
    put(s, "b", [1, 2])
    assert get(s, "a") == 1.5 and s.b == [1, 2] and get(s, "b") is s.b
    for _ in range(3):          # the second reads come from the cache
        put(s, "a", get(s, "a") + 1.0)
    assert s.a == 4.5
    with pytest.raises(AttributeError):
        get(S(), "a")            # an unset slot: getattr's error
    put(s, "c", 7)               # not a slot: the instance dict
    assert get(s, "c") == 7 and s.__dict__ == {"c": 7}
    # the class changed after the cache has the slot (SlotMeta tells the compiled code):
    # a property now answers
    S.a = property(lambda self: "property", lambda self, v: setattr(self, "b", v))
    assert off(s, "a") == -1 and get(s, "a") == "property"
    put(s, "a", 9)
    assert s.b == 9
    del S.a                      # the slot's descriptor is gone with it: no attribute
    with pytest.raises(AttributeError):
        get(s, "a")

    class T(S):                  # a subclass shadowing a base's slot with a property
        __slots__ = ()
        b = property(lambda self: "T.b")

    t = T()
    assert off(t, "b") == -1 and get(t, "b") == "T.b"
    with pytest.raises(AttributeError):
        put(t, "b", 1)           # a read-only property refuses, as setattr does

    class Hook(Slotted):
        __slots__ = ("x",)

        def __getattr__(self, name):
            return f"hook {name}"

    h = Hook()
    assert off(h, "x") == -1     # not the generic getattr: the generic call
    assert get(h, "x") == "hook x" == h.x
    put(h, "x", 3)
    assert get(h, "x") == 3

    class Plain:                 # not registered: always the generic call, same answers
        __slots__ = ("a",)

    p = Plain()
    put(p, "a", 2.5)
    assert off(p, "a") == -1 and get(p, "a") == 2.5 == p.a
    # many types and names through the direct-mapped cache, read back and forth
    types = [SlotMeta(f"C{i}", (Slotted,), {"__slots__": ("v", "w")}) for i in range(300)]
    objs = [c() for c in types]
    for k in range(2):
        for i, o in enumerate(objs):
            put(o, "v" if k == 0 else "w", i + k)
        for i, o in enumerate(objs):
            assert (get(o, "v"), get(o, "w") if k else None) == (i, i + 1 if k else None)
    assert all(off(o, "v") >= 0 for o in objs)
    with pytest.raises(TypeError, match="str"):
        get(s, 3)
