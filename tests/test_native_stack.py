"""holofc._native.Stack, FlightStack.step in one compiled call, against the Python step
(control/stack.py): the same arrays written, on random measurement streams, with live
gain, cost and Smith-gain changes, the measured-feedback variants, the rank-loss path,
and through pickles (FlightCore.snapshot / restore pickle the stack mid-flight)."""

import math
import pickle
import platform

import numpy as np
import pytest

from holofc import native as native_sel
from holofc.control.nullspace import NullspaceCost
from holofc.control.servo import PidGains
from holofc.control.stack import FlightStack
from holofc.control.tracking import SAT_RANK, ControllerInput, Reference
from holofc.control.trajectory import eight_shape
from holofc.model.so3 import R_to_quat, exp_so3
from holofc.params import Params

P = Params()
nat = native_sel.native
pytestmark = pytest.mark.skipif(nat is None, reason="HOLOFC_NATIVE=0: numpy paths only")

# CPython on 32-bit x86 (Debian i386) computes on the x87, each operation rounded twice;
# the compiled paths use SSE2 (setup.py) and round once: there "bit for bit" becomes
# "within rounding", accumulated over the streams (tests/test_native.py, _X87_PYTHON)
_X87_PYTHON = platform.machine() in ("i386", "i486", "i586", "i686")


def _same(x, y, err_msg=""):
    """The compiled path against the Python one: bit for bit (within rounding on x87)."""
    if _X87_PYTHON:
        np.testing.assert_allclose(np.asarray(x, float), np.asarray(y, float), rtol=1e-9,
                                   atol=1e-12, err_msg=err_msg)
    else:
        np.testing.assert_array_equal(x, y, err_msg=err_msg)


def _same_tree(a, b, where=""):
    """Nested dicts / lists / floats (estimator state), as _same does arrays."""
    if not _X87_PYTHON:
        assert a == b, where
    elif isinstance(a, dict):
        assert a.keys() == b.keys(), where
        for k in a:
            _same_tree(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, list | tuple):
        assert len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _same_tree(x, y, f"{where}[{i}]")
    elif isinstance(a, float):
        assert a == pytest.approx(b, rel=1e-9, abs=1e-12), where
    else:
        assert a == b, where


def _params(tilt="desired", spin="integrated", smith=True, stops_rad=None):
    c = P.controller.replace(tilt_feedback=tilt, spin_feedback=spin, smith_predictor=smith)
    p = P.replace(controller=c)
    if stops_rad is not None:
        p = p.replace(actuators=p.actuators.replace(tilt_min_rad=-stops_rad,
                                                    tilt_max_rad=stops_rad))
    return p


def _stacks(params):
    """(compiled step, the Python step on the same compiled Law / Smith, the numpy
    definitions throughout)."""
    c = FlightStack(params, params.gains)
    py = FlightStack(params, params.gains)
    py._c = None  # stack.py's step around the compiled Law and Smith
    with native_sel.python_paths():
        npy = FlightStack(params, params.gains)
    assert c._c is not None and npy._c is None and npy.controller._law is None
    return c, py, npy


def _arrays(st: FlightStack) -> dict:
    """Everything a step writes (copies), by name."""
    x, out, cout, t = st.x, st.out, st.controller.out, st.tilt
    d = {f"x.{k}": getattr(x, k) for k in ("p_W", "v_W", "R_WB", "omega_B", "alpha_rad",
                                            "w_meas")}
    d.update({f"out.{k}": getattr(out, k) for k in ("alpha_des_rad", "alpha_cmd_rad",
                                                      "wbar_cmd_rad_s")})
    d.update({f"c.{k}": getattr(cout, k) for k in ("w", "w_dot", "w_alpha", "e_P_W", "e_R",
                                                     "spin_saturated", "tilt_rate_saturated")})
    d.update({"c.H": np.array(cout.H), "c.saturation": np.array(cout.saturation),
              "tilt.clipped": t.clipped, "tilt.clip_count": t.clip_count,
              "filt.y": st.alpha_filter.y, "model.buf": st.controller.model._buf})
    if st.smith is not None:
        sm = st.smith
        for k in ("alpha_cmd_rad", "predicted_alpha_rad", "mismatch_rad", "saturated",
                  "saturation_count", "rate_saturated"):
            d[f"smith.{k}"] = getattr(sm, k)
    return {k: np.array(v, copy=True) for k, v in d.items()}


class _Drive:
    """A measurement stream along the eight: IMU every other tick, mocap at 200 Hz
    (every 2.5 ticks), noisy and now and then off (out of the tilt range, the spins near
    zero, a refused pose), the reference along the trajectory; fed alike to all stacks."""

    def __init__(self, seed: int):
        self.rng = np.random.default_rng(seed)
        self.traj = eight_shape()
        self.ref = Reference()
        self.k = 0

    def tick(self, stacks) -> tuple[float, Reference, bool]:
        rng, k = self.rng, self.k
        self.k += 1
        t = 0.002 * k
        self.traj.sample(t, self.ref)
        if k % 2 == 0:
            alpha = rng.uniform(-1.2, 1.2, 4) if k % 97 else rng.uniform(-3.0, 3.0, 4)
            wbar = rng.uniform(300.0, 700.0, 4)
            omega = rng.normal(scale=0.5, size=3)
            if k % 4 == 2:  # the daemon's ImuInput hands lists of floats
                alpha, wbar, omega = alpha.tolist(), wbar.tolist(), omega.tolist()
            for st in stacks:
                st.on_imu(t - 0.0007, alpha, wbar, omega)
        if k % 5 in (0, 3):
            p = self.ref.p_W + rng.normal(scale=0.002, size=3)
            q = R_to_quat(self.ref.R_WD @ exp_so3(rng.normal(scale=0.01, size=3)))
            for st in stacks:
                st.on_mocap(t - 0.004, p, q, valid=k % 61 != 0)
        return t, self.ref, bool(rng.random() < 0.4)


def _live_change(k: int, stacks) -> None:
    """Gains, H's weights and the Smith PID changed at tick boundaries (param/set)."""
    if k == 120:
        g = P.gains.replace(K_w3=tuple(1.5 * v for v in P.gains.K_w3))
        for st in stacks:
            st.set_gains(g)
    if k == 240:
        for st in stacks:
            c = st.controller
            c.cost = NullspaceCost(c.w_min, c.w_rest, 9.0, 0.3)
    if k == 300:
        for st in stacks:
            if st.smith is not None:
                st.smith.set_gains(PidGains(2.0, 5.0, 0.01, 0.02))


@pytest.mark.parametrize("tilt,spin,smith", [("desired", "integrated", True),
                                             ("measured", "measured", True),
                                             ("desired", "measured", False)])
def test_compiled_step_equals_the_python_step(tilt, spin, smith):
    """Bit for bit against stack.py's step on the same compiled Law and Smith: the C code
    does the Python floats' operations in their order (-ffp-contract=off), so any
    difference is a transcription error. Against the numpy definitions throughout, to
    1e-9 relative: the numpy law's solve (LAPACK dgels) rounds differently from the
    compiled QR by ~1e-13, and (27), the Smith predictor and w integrate that over 400
    steps; an error in a term would be off by far more than 1e-9."""
    # end stops at +-0.05 rad: (27) and the Smith predictor clip there now and then
    c, py, npy = _stacks(_params(tilt, spin, smith, stops_rad=0.05))
    drive = _Drive(7)
    for st in (c, py, npy):
        st.start(np.full(4, 0.02))
    for k in range(400):
        _live_change(k, (c, py, npy))
        t, ref, due = drive.tick((c, py, npy))
        for st in (c, py, npy):
            st.step(t, ref, due)
        ac, ap, an = _arrays(c), _arrays(py), _arrays(npy)
        for name in ac:
            _same(ac[name], ap[name], err_msg=f"tick {k}: {name}")
            if ac[name].dtype.kind in "bi":
                np.testing.assert_array_equal(ac[name], an[name], err_msg=f"tick {k}: {name}")
            elif name != "model.buf":  # A's entries are ~1e5 apart: by rows below
                b = an[name]
                np.testing.assert_allclose(ac[name], b, rtol=1e-9,
                                           atol=1e-9 * (np.abs(b).max() + 1e-12),
                                           err_msg=f"tick {k}: {name}")
        np.testing.assert_allclose(c.controller.model.A, npy.controller.model.A, rtol=1e-9,
                                   atol=1e-12)
        assert c.controller.counters == py.controller.counters == npy.controller.counters
        _same_tree(_est_state(c.estimator), _est_state(py.estimator), f"tick {k}: estimator")
        # Stack.outputs (FlightCore._fly_tick's compiled reading) against its Python form
        wc, ac, fin, e, e_norm, e_R = c._c.outputs()
        w_l, a_l = c.out.wbar_cmd_rad_s.tolist(), c.out.alpha_cmd_rad.tolist()
        assert (wc, ac, e, e_R) == (w_l, a_l, c.controller.out.e_P_W.tolist(),
                                    c.controller.out.e_R.tolist())
        assert fin == math.isfinite((0.0 + w_l[0] + w_l[1] + w_l[2] + w_l[3])
                                    + (0.0 + a_l[0] + a_l[1] + a_l[2] + a_l[3]))
        assert e_norm == math.sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2])
        assert c.t_imu_s == py.t_imu_s
    assert c.tilt.clip_total > 0, "the stream should reach the end stops"
    assert c.controller.counters.tilt_rate > 0
    # the Python objects' own state, after a sync, is the Python path's
    c._sync()
    _same_tree(c.alpha_filter._z1, py.alpha_filter._z1)
    _same_tree(c.alpha_filter._z2, py.alpha_filter._z2)
    _same_tree(c.tilt._a, py.tilt._a)
    _same_tree(c.controller.w, py.controller.w)


@pytest.mark.parametrize("native_after", [True, False])
def test_pickled_mid_flight_continues_identically(native_after):
    """A snapshot (pickle) mid-flight, restored, flies on as the original: bit for bit
    with the compiled step; to 1e-9 when restored onto the numpy definitions (the state
    it carries is the Python path's: B2's z1, z2 and (27)'s floats synced from C)."""
    params = _params()
    c = FlightStack(params, params.gains)
    drive = _Drive(11)
    c.start(np.full(4, 0.05))
    for _ in range(150):
        c.step(*drive.tick([c]))
    blob = pickle.dumps(c)
    if native_after:
        twin = pickle.loads(blob)
        assert twin._c is not None
    else:
        with native_sel.python_paths():
            twin = pickle.loads(blob)
        assert twin._c is None
    for k in range(200):
        _live_change(k + 150, (c, twin))
        t, ref, due = drive.tick((c, twin))
        c.step(t, ref, due)
        twin.step(t, ref, due)
        a, b = _arrays(c), _arrays(twin)
        for name in a:
            if native_after or a[name].dtype.kind in "bi":
                np.testing.assert_array_equal(a[name], b[name], err_msg=f"tick {k}: {name}")
            elif name != "model.buf":
                np.testing.assert_allclose(a[name], b[name], rtol=1e-9,
                                           atol=1e-9 * (np.abs(b[name]).max() + 1e-12),
                                           err_msg=f"tick {k}: {name}")


def test_rank_loss_takes_the_least_squares_path():
    """Arms 1 and 3 stopped with their axes level (A of rank 5): the compiled step hands
    the tick to tracking.py's least-squares path and finishes the servo side; the same
    as the Python step, SAT_RANK flagged and counted."""
    params = _params()
    c, py, _ = _stacks(params)
    w = np.array(params.propeller.spin_sign, float) * np.array([0.0, 2.5e5, 0.0, 2.5e5])
    ref = Reference()
    for st in (c, py):
        st.on_imu(0.0, np.zeros(4), np.zeros(4), np.zeros(3))
        st.on_mocap(0.0, np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]))
        st.start(np.zeros(4), w)
        st.step(0.002, ref, True)
    assert c.out.control.saturation & SAT_RANK
    assert c.controller.counters == py.controller.counters
    assert c.controller.counters.rank == 1
    a, b = _arrays(c), _arrays(py)
    for name in a:
        _same(a[name], b[name], err_msg=name)


def test_bad_arguments_raise_clear_errors():
    st = FlightStack(P, P.gains)
    args = list(st._native_args())
    with pytest.raises(TypeError):
        nat.Stack(None, *args[1:])
    short = list(args)
    short[4] = args[4][:-1]
    with pytest.raises(ValueError, match="need 26 arrays"):
        nat.Stack(*short)
    wrong = list(args)
    wrong[4] = (np.zeros(4, dtype=np.float32),) + args[4][1:]
    with pytest.raises(TypeError, match="alpha_meas_rad"):
        nat.Stack(*wrong)
    with pytest.raises(RuntimeError, match="not initialized"):
        nat.Stack.__new__(nat.Stack).step(0.0, Reference(), True)
    with pytest.raises(AttributeError):
        st._c.step(0.002, object(), True)
    # a Reference holding sequences instead of float64 arrays is read, not bound
    ref, lref = Reference(), Reference()
    eight_shape().sample(1.0, ref)
    for name in ("p_W", "v_W", "a_W", "j_W", "R_WD", "omega_D", "omega_dot_D",
                 "omega_ddot_D"):
        setattr(lref, name, getattr(ref, name).ravel().tolist())
    twin = FlightStack(P, P.gains)
    st.step(0.002, ref, True)
    twin.step(0.002, lref, True)
    a, b = _arrays(st), _arrays(twin)
    for name in a:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)


# -- the mission's reference, compiled (holofc._native.Mission) ------------------------
def _missions():
    from holofc.control.mission import AsIs, Mission, mission_for
    from holofc.control.trajectory import hover_at_attitude, rotate_sinusoid
    from holofc.model.so3 import rot_x, rot_y

    tilted = rot_y(0.3) @ rot_x(-0.2)
    return {
        "eight": mission_for("eight", [0.3, -0.2, 0.0]),
        "eight short": mission_for("eight", [0.0, 0.0, 0.0], duration_s=0.5, ramp_s=4.0),
        "rotate": mission_for("rotate", [0.0, 0.0, 0.05]),
        "hover tilted": mission_for("hover", [1.0, 0.0, 0.0], attitude=tilted),
        "as is": Mission([("eight", AsIs(eight_shape())),
                          ("hover", AsIs(hover_at_attitude(tilted)))]),
        "rotate as is": Mission([("rotate", AsIs(rotate_sinusoid()))]),
    }


def _sample_times(m, rng):
    """Across the whole mission and past both ends, every segment's joins exactly and
    just beside them (the branches of step7, tau and the segment search)."""
    t = list(rng.uniform(-1.0, m.duration_s + 1.0, 400))
    for t0 in m.starts + [m.duration_s]:
        t += [t0, np.nextafter(t0, -np.inf), np.nextafter(t0, np.inf), t0 + 1e-9]
    for (_, seg), t0 in zip(m.segments, m.starts, strict=True):
        r = getattr(seg, "ramp_s", None)
        if r is not None:  # _Warped's ramps
            t += [t0 + r, t0 + seg.duration_s - r, t0 + 0.5 * r]
    return t


@pytest.mark.parametrize("name", list(_missions()))
def test_compiled_mission_equals_the_python_mission(name):
    """Bit for bit (the same float operations in the same order, x ** k as pow()): any
    difference would be a transcription error, so no tolerance."""
    import copy

    m = _missions()[name]
    assert m._c is not None
    py = copy.copy(m)
    py._c = None
    rng = np.random.default_rng(5)
    rc, rp = Reference(), Reference()
    for t in _sample_times(m, rng):
        assert m.sample(t, rc) == py.sample(t, rp), t
        for k in ("p_W", "v_W", "a_W", "j_W", "R_WD", "omega_D", "omega_dot_D",
                  "omega_ddot_D"):
            _same(getattr(rc, k), getattr(rp, k), err_msg=f"{t} {k}")
    twin = pickle.loads(pickle.dumps(m))
    assert twin._c is not None
    r2 = Reference()
    for t in (0.5, 9.0, 30.0):
        assert twin.sample(t, r2) == m.sample(t, rc)
        np.testing.assert_array_equal(r2.j_W, rc.j_W)


def test_mission_with_other_segments_stays_python():
    """A landing plan (HermiteMove) has no compiled form: the Python path samples it."""
    from holofc.daemon.reference import land_in_place

    plan = land_in_place(np.zeros(3), np.ones(3), np.eye(3), 0.0, brake_s=1.0,
                         descent_speed_m_s=0.5, margin_m=0.05)
    assert plan._c is None
    assert plan.sample(0.5, Reference()) == "brake"
    with pytest.raises(TypeError, match="p_W"):  # a Reference of lists: not written
        ref = Reference()
        ref.p_W = [0.0, 0.0, 0.0]
        _missions()["eight"].sample(1.0, ref)


# -- the estimator's pose update, compiled (holofc._native.mocap_take) -----------------
_EST_STATE = ("_p", "_v", "_R", "_w", "_p_pose", "t_mocap_s", "t_pose_s", "t_gyro_s",
              "_n_pose", "reanchor_jump_m", "last_innovation_m", "last_innovation_rad",
              "refused_run", "counters", "stats")


def _est_state(e) -> dict:
    d = {k: getattr(e, k) for k in _EST_STATE}
    d.update(off=[(t, list(p), list(R)) for t, p, R in e._off], z1=list(e._vfilt._z1),
             z2=list(e._vfilt._z2), p_W=e.p_W.tolist(), v_W=e.v_W.tolist(),
             R_WB=e.R_WB.tolist(), omega_B=e.omega_B.tolist())
    return d


def test_compiled_pose_update_equals_the_python_method():
    """A 200 Hz pose stream along the eight with gyro readings between, and now and then
    every case on_mocap distinguishes: invalid, non-finite, a non-unit quaternion, out
    of order, too early, a gap (bridged by a seed), a pose captured just before a seed,
    a jump off the gate, a train of them that re-anchors, the first pose after a reset.
    Each call's result and the whole estimator state after it equal the Python method's
    bit for bit (within rounding on x87 Python): the compiled take
    does the same float operations in the same order, and leaves every other case to
    the method itself."""
    from holofc.control.estimator import PoseEstimator

    # re-anchoring's physics bounds opened (they are tests/test_integrity.py's): the
    # 0.3 m track below re-anchors, as a track after a long dead-reckoned gap does
    kw = {"reanchor_a_m_s2": 1e4, "reanchor_max_m": 1.0}
    c = PoseEstimator(**kw)
    with native_sel.python_paths():
        py = PoseEstimator(**kw)
    assert c._take_c is not None and py._take_c is None
    for e in (c, py):
        e.in_flight = True
        e.volume_lo_m, e.volume_hi_m = [-5.0, -5.0, -1.0], [5.0, 5.0, 5.0]
    rng = np.random.default_rng(3)
    traj, ref = eight_shape(), Reference()
    t, taken, kinds, last = 0.0, 0, set(), None
    for k in range(1500):
        t += 0.005
        traj.sample(t, ref)
        p = ref.p_W + rng.normal(scale=2e-4, size=3)
        q = R_to_quat(ref.R_WD @ exp_so3(rng.normal(scale=1.5e-3, size=3)))
        w = rng.normal(scale=0.05, size=3) + ref.omega_D
        for e in (c, py):
            e.on_gyro(t - 0.002, w)
        tt, valid, kind = t, True, k % 50
        if kind == 7:
            valid = False
        elif kind == 9:
            p = p.copy()
            p[1] = math.nan
        elif kind == 11:
            q = q * 1.7
        elif kind == 13:
            tt = t - 0.02  # out of order
        elif kind == 15:
            tt = t - 0.004  # within half a period of the last pose
        elif kind == 17:
            p = p + 0.5  # off the gate
        elif kind in (20, 21, 22, 23, 24):  # a consistent track off the estimate
            p = p + 0.3 + 0.001 * kind
        elif kind == 26:
            p, q = np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0])  # an occluded body's zeros
        elif kind == 27:
            p = p + 3e38  # absurd
        elif kind == 28:
            p = p + np.array([0.0, 9.0, 0.0])  # outside the volume
        elif kind == 46 and last is not None:
            tt, p, q = t, last[0], last[1]  # the previous pose bit for bit: frozen
        elif kind == 30:  # a gap bridged by the caller's seed
            t += 0.05
            for e in (c, py):
                e.seed(t - 0.005, ref.p_W, ref.v_W, ref.R_WD)
            tt = t
        elif kind == 35:  # a seed after the pose's capture, no gap: dead reckoning's
            for e in (c, py):   # seed at the tick time, the pose 1 ms older (dt < 0)
                e.seed(t + 0.001, ref.p_W, ref.v_W, ref.R_WD)
        elif kind == 40 and k % 200 == 40:
            for e in (c, py):
                e.reset()
        args = (tt, p if k % 3 else p.tolist(), q if k % 2 else tuple(q), valid)
        last = (p, q)
        rc, rp = c.on_mocap(*args), py.on_mocap(*args)
        assert rc == rp, k
        assert rc or kind != 35, k   # newer than the last pose: taken, behind a seed too
        kinds.add(kind)
        taken += rc
        _same_tree(_est_state(c), _est_state(py), str(k))
        xc, xp = ControllerInput(), ControllerInput()
        c.fill(t + 0.001, xc)
        py.fill(t + 0.001, xp)
        _same(xc.R_WB, xp.R_WB)
    cn = c.counters
    assert taken > 1000 and cn.reanchored > 0 and cn.after_gap > 0 and cn.rejected_jump > 0
    assert cn.rejected_early > 0 and cn.rejected_out_of_order > 0 and cn.rejected_invalid > 0
    assert cn.rejected_nonfinite > 0
    assert min(cn.rejected_zero, cn.rejected_absurd, cn.rejected_volume, cn.rejected_frozen) > 0
    twin = pickle.loads(pickle.dumps(c))
    assert twin._take_c is not None
    with native_sel.python_paths():
        assert pickle.loads(pickle.dumps(c))._take_c is None


def test_compiled_log_row_equals_the_python_row(tmp_path):
    """FlightCore._row: Stack.row against the readable _row_columns, on every logged
    tick of a short lockstep hover (flying and idle layouts), same values and length."""
    from holofc.daemon import logrow
    from holofc.sim.lockstep import LockstepConfig, run_lockstep

    i_missed = logrow.col("missed")
    seen = {"flying": 0, "idle": 0}

    def after(core, world, t_s, out):
        row = out.row
        if row is None:
            return False
        st = core.stack
        assert st._c is not None
        c, st._c = st._c, None
        try:
            ref_row = core._row(row[0], row[1], row[i_missed])
        finally:
            st._c = c
        assert len(row) == len(ref_row) == logrow.CORE_COLUMNS
        assert [type(v) for v in row] == [type(v) for v in ref_row]
        _same(np.array(row, float), np.array(ref_row, float), err_msg=f"t = {t_s}")
        seen["flying" if core.sup.action.flying else "idle"] += 1
        return False

    res = run_lockstep(LockstepConfig(scenario="hover", duration_s=1.0, seed=3,
                                      log_path=str(tmp_path / "f.mcap")), after_tick=after)
    assert res.outcome == "completed"
    assert seen["flying"] > 1000 and seen["idle"] > 0, seen


def test_compiled_health_and_pose_rate_equal_the_python_methods(monkeypatch):
    """Stack.health against FlightCore._update_health_py and pose_rate against the Python
    RateFromPose.on_pose, on every tick of a hover with a mocap dropout (dead reckoning,
    stale ages), an emulator stall (missed deadlines) and the ground before and after."""
    import copy
    import dataclasses

    from holofc.daemon.links import RateFromPose
    from holofc.sim.lockstep import LockstepConfig, run_lockstep
    from holofc.sim.world.emu_faults import FaultPlan

    counts = {"health": 0, "pose": 0, "inf_age": 0, "missed": 0}

    def install(core, t_s):
        if "installed" in counts:
            return
        counts["installed"] = True
        cls = type(core)

        compiled = cls._update_health

        def health(self, t_ns, missed):
            if self is not core:
                compiled(self, t_ns, missed)
                return
            compiled(core, t_ns, missed)                     # compiled
            c_vals = dataclasses.astuple(core.health)
            saved, core.health = core.health, copy.copy(core.health)
            try:
                core._update_health_py(t_ns, missed)
                py_vals = dataclasses.astuple(core.health)
            finally:
                core.health = saved
            assert [type(v) for v in c_vals] == [type(v) for v in py_vals]
            _same_tree(list(c_vals), list(py_vals), f"health at {t_ns}")
            counts["health"] += 1
            counts["inf_age"] += any(isinstance(v, float) and math.isinf(v) for v in c_vals)
            counts["missed"] += missed > 0

        rfp = core.rates_from_pose
        twin = copy.deepcopy(rfp)
        twin._c = False

        def on_pose(t_s, R_rows):
            RateFromPose.on_pose(rfp, t_s, R_rows)
            RateFromPose.on_pose(twin, t_s, R_rows)
            _same_tree(rfp.omega_B_rad_s, twin.omega_B_rad_s, f"rate at {t_s}")
            _same_tree([rfp._R, rfp._t_s, rfp.samples, rfp._filt._z1, rfp._filt._z2],
                       [twin._R, twin._t_s, twin.samples, twin._filt._z1, twin._filt._z2])
            counts["pose"] += 1

        # on the class (the core has no instance dict), for this test only
        monkeypatch.setattr(cls, "_update_health", health)
        rfp.on_pose = on_pose

    from holofc.sim.lockstep import CoreFaults

    faults = FaultPlan(mocap_dropouts=((5.0, 0.06),))
    core_faults = CoreFaults(stalls=((6.0, 0.03),), link_losses=(("uc", 6.5, 0.02),))
    run_lockstep(LockstepConfig(scenario="hover", duration_s=2.0, seed=5, faults=faults,
                                core_faults=core_faults), core_hook=install)
    assert counts["health"] > 2000 and counts["pose"] > 800, counts
    assert counts["inf_age"] > 0 and counts["missed"] > 0, counts
