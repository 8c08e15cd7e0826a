"""The offline simulator's per-tick path: the error accounting evaluated in blocks
(closed_loop._Errors) against a tick-by-tick reference written out here, Rows.put
against its numpy form, and the compiled plant helpers the ideal loop calls
(Body.rotation, Body.ideal_inputs) with their held buffers."""

import math

import numpy as np
import pytest

from holofc import native as native_sel
from holofc.control.tracking import ControllerInput, Reference, TrackingController
from holofc.model.so3 import exp_so3, quat_to_R, rpy_from_R
from holofc.params import Params
from holofc.sim.plant import closed_loop as cl
from holofc.sim.plant.closed_loop import COLUMNS, SimConfig, _Errors
from holofc.sim.plant.plant import IDX, Plant

P = Params()
nat = native_sel.native
needs_native = pytest.mark.skipif(nat is None, reason="HOLOFC_NATIVE=0: numpy paths only")
DT = 0.002


class _Reference:
    """Tick by tick, as closed_loop._Errors.add evaluated every tick until the errors were
    evaluated in blocks: the readable form the block evaluation is held to."""

    def __init__(self, cfg, n_ticks, offset_B):
        self.cfg, self.off = cfg, np.asarray(offset_B, float)
        self.rows, self.k, self.n_err = [], 0, 0
        self.eP = []
        self.eR_max = [0.0, 0.0, 0.0]
        self.sat_ticks = self.sat_run = 0
        self.limit = int(round(cl.SAT_HELD_S / DT))
        self.reason = None
        self.spin = []
        self.last_from = n_ticks - int(round(1.0 / DT))

    def fail(self, t, why):
        if self.reason is None:
            self.reason = f"{why} at t = {t:.3f} s"

    def add(self, t, y, R, pd, Rd, ad, H, sat) -> bool:
        if sat:
            self.sat_ticks += 1
            self.sat_run += 1
            if self.cfg.mode == "realistic" and self.sat_run > self.limit:
                self.fail(t, f"saturated for more than {cl.SAT_HELD_S:g} s")
        else:
            self.sat_run = 0
        pW = y[0:3] + R @ self.off
        e_p = pd - pW
        en = math.sqrt(sum(float(e) ** 2 for e in e_p))
        RBD = R.T @ Rd
        eR = 0.5 * np.array([RBD[2, 1] - RBD[1, 2], RBD[0, 2] - RBD[2, 0],
                             RBD[1, 0] - RBD[0, 1]])
        if not math.isfinite(en) or en > cl.DIVERGED_E_P_M:
            self.fail(t, f"diverged (|e_P| > {cl.DIVERGED_E_P_M:g} m)")
            return False
        if en > cl.UNSTABLE_E_P_M:
            self.fail(t, f"|e_P| > {cl.UNSTABLE_E_P_M:g} m")
        if np.abs(eR).max() > cl.UNSTABLE_E_R_RAD:
            self.fail(t, f"|e_R| > {cl.UNSTABLE_E_R_RAD:g} rad")
        self.eP.append(en)
        self.eR_max = [max(a, abs(float(b))) for a, b in zip(self.eR_max, eR, strict=True)]
        if self.k >= self.last_from:
            self.spin.append(float(np.mean(np.abs(y[17:21]))))
        if self.k % self.cfg.record_every == 0:
            w = y[17:21] * np.abs(y[17:21])
            self.rows.append([t, *pW, *pd, *e_p, *eR, *rpy_from_R(R), *rpy_from_R(Rd),
                              *y[13:17], *ad, *y[17:21], H, math.hypot(*w), sat])
        self.k += 1
        self.n_err += 1
        return True


class _FakePlant:
    def __init__(self, offset_B):
        self.y = np.zeros(IDX.N)
        self.marker_offset_B = np.asarray(offset_B, float)

    @property
    def alpha(self):
        return self.y[IDX.alpha]

    @property
    def R_WB(self):
        return quat_to_R(self.y[IDX.q])


def _fly(mode, n_ticks, diverge_at, sat_runs, offset_B, seed, grow_m=0.6):
    """Synthetic ticks into both: errors that grow, leave the stable bounds and (when
    diverge_at) the 5 m bound; saturation in runs, one longer than SAT_HELD_S."""
    rng = np.random.default_rng(seed)
    cfg = SimConfig(scenario="eight", mode=mode, record_every=5)
    plant = _FakePlant(offset_B)
    err = _Errors(cfg, n_ticks, DT, plant)
    ref_acc = _Reference(cfg, n_ticks, offset_B)
    ref = Reference()
    stop_block = stop_ref = None
    for k in range(n_ticks):
        t = k * DT
        ref.p_W[:] = rng.normal(size=3)
        ref.R_WD[:] = exp_so3(rng.uniform(-0.05, 0.05, 3))
        grow = grow_m * k / n_ticks
        y = plant.y
        y[:] = rng.normal(size=IDX.N)
        y[IDX.p] = ref.p_W + rng.uniform(-1.0, 1.0, 3) * (grow + 1e-3) / math.sqrt(3)
        if diverge_at is not None and k >= diverge_at:
            y[0] += 6.0
        R = exp_so3(rng.uniform(-1.0, 1.0, 3) * 0.35 * k / n_ticks)
        ad = rng.normal(size=4)
        H = float(rng.normal())
        sat = int(any(a <= k < b for a, b in sat_runs))
        if stop_ref is None and not ref_acc.add(t, y.copy(), R, ref.p_W.copy(),
                                                ref.R_WD.copy(), ad, H, sat):
            stop_ref = k
        if stop_block is None and not err.add(t, y, R, ref, ad, H, sat):
            stop_block = k
        if stop_block is not None:
            break
    summary = err.summary(n_ticks, DT, plant)
    return err, summary, ref_acc, stop_block, stop_ref


@pytest.mark.parametrize("mode,diverge_at,offset,grow_m", [
    ("ideal", None, (0.0, 0.0, 0.0), 0.6),        # stable
    ("ideal", None, (0.0, 0.0, 0.0), 2.0),        # |e_P| > 0.5 m
    ("realistic", None, (0.01, -0.02, 0.03), 0.6),  # saturated too long
    ("realistic", 1317, (0.0, 0.0, 0.0), 0.6),
    ("ideal", 250, (0.02, 0.0, -0.01), 0.6),      # diverged
])
def test_block_evaluation_equals_the_tick_by_tick_reference(mode, diverge_at, offset, grow_m):
    n = 3 * _Errors.BLOCK - 270   # not a multiple of the block: the last one is partial
    runs = [(40, 90), (180, 260), (600, 1150)]   # the last is > 1 s: a failure when realistic
    err, s, ref, stop_block, stop_ref = _fly(mode, n, diverge_at, runs, offset, 5, grow_m)
    assert err.n_err == ref.n_err
    assert s["duration_s"] == pytest.approx(ref.n_err * DT)
    assert s["unstable_reason"] == ref.reason
    assert s["saturated_ticks"] == ref.sat_ticks
    pe = s["position_error_m"]
    assert pe["mean"] == pytest.approx(np.mean(ref.eP), rel=1e-12)
    assert pe["max"] == pytest.approx(max(ref.eP), rel=1e-12)
    assert pe["std"] == pytest.approx(np.std(ref.eP), rel=1e-6)
    oe = s["orientation_error_rad"]
    assert [oe["max_roll"], oe["max_pitch"], oe["max_yaw"]] == pytest.approx(ref.eR_max,
                                                                             rel=1e-12)
    data = err.data[:err.n_rec]
    np.testing.assert_allclose(data, np.array(ref.rows).reshape(-1, len(COLUMNS)),
                               rtol=1e-12, atol=1e-14)
    if diverge_at is None:
        assert stop_block is None and s["mean_spin_rad_s"] == pytest.approx(
            np.mean(ref.spin), rel=1e-12)
    else:
        # the reference stops at the tick; the blocks by the end of the one it is in
        assert stop_ref == diverge_at and diverge_at <= stop_block < diverge_at + _Errors.BLOCK
        assert not s["stable"]
    if mode == "realistic" and diverge_at is None:
        assert s["unstable_reason"].startswith("saturated for more than")
    if grow_m > 1.0:
        assert s["unstable_reason"].startswith("|e_P| > 0.5 m")


def test_rows_put_equals_its_numpy_form_and_refuses_bad_parts():
    if nat is None:
        pytest.skip("holofc._native not in use")
    block_c, block_py = np.zeros((4, 14)), np.zeros((4, 14))
    err = _Errors.__new__(_Errors)       # only _put_py, on the second block
    err._block = block_py
    rows = nat.Rows(block_c)
    a, b = np.arange(3.0), np.arange(9.0).reshape(3, 3)
    rows.put(1, 0.5, a, b, 7)
    err._put_py(1, 0.5, a, b, 7)
    np.testing.assert_array_equal(block_c, block_py)
    # the same place, a different array (and the first one changed): the new one is read
    a[:] = -1.0
    c = np.full(3, 2.0)
    rows.put(2, 0.5, c, b, 7)
    err._put_py(2, 0.5, c, b, 7)
    rows.put(3, 0.5, a, b, 7)
    err._put_py(3, 0.5, a, b, 7)
    np.testing.assert_array_equal(block_c, block_py)
    with pytest.raises(IndexError, match="row 4 of 4"):
        rows.put(4, 1.0)
    with pytest.raises(ValueError, match="wider than the row's 14"):
        rows.put(0, b, b)
    with pytest.raises(TypeError, match="part 1 is neither"):
        rows.put(0, "x")
    with pytest.raises(TypeError, match="part 1 is neither"):
        rows.put(0, np.zeros(3, dtype=np.float32))
    with pytest.raises(TypeError, match="2-d float64"):
        nat.Rows(np.zeros(3))
    # a refused put writes nothing: the parts before the bad one are not half-written
    before = block_c.copy()
    with pytest.raises(TypeError, match="part 3 is neither"):
        rows.put(1, 9.0, c, "x")
    with pytest.raises(ValueError, match="wider"):
        rows.put(2, 9.0, b, b)
    np.testing.assert_array_equal(block_c, before)


@needs_native
def test_rotation_equals_quat_to_R_and_writes_in_place():
    body = Plant(P)._native
    rng = np.random.default_rng(2)
    y = np.zeros(IDX.N)
    R, R2 = np.zeros((3, 3)), np.zeros((3, 3))
    for _ in range(200):
        y[IDX.q] = rng.normal(size=4) * rng.uniform(0.5, 2.0)   # not normalized
        body.rotation(y, R)
        np.testing.assert_allclose(R, quat_to_R(y[IDX.q]), rtol=0, atol=1e-15)
    body.rotation(y, R2)            # another output array in the same place
    np.testing.assert_array_equal(R2, R)
    y2 = y.copy()
    y2[IDX.q] = (1.0, 0.0, 0.0, 0.0)  # another state array
    body.rotation(y2, R)
    np.testing.assert_array_equal(R, np.eye(3))
    with pytest.raises(TypeError, match="R_out"):
        body.rotation(y, np.zeros(8))


@needs_native
def test_ideal_inputs_and_step_follow_replaced_arrays():
    """The held buffers: after a plant's arrays are replaced by other objects, the
    compiled calls read and write the new ones, as a fresh plant would."""
    a, b = Plant(P), Plant(P)
    for pl in (a, b):
        pl.set_state([0, 0, 1], [0.1, 0, 0], exp_so3([0.1, 0.2, 0.0]), [0.1, 0, 0.2],
                     [0.1, -0.1, 0.2, 0.0], np.array([1, -1, 1, -1]) * 450.0)
    a.set_ideal_inputs(np.full(4, 50.0), [0.1, 0.2, -0.1, 0.0])
    a.step(0.002)
    old_y = a.y
    a.y = a.y.copy()                # a new object in the same place
    a.w_alpha = a.w_alpha.copy()
    frozen = old_y.copy()
    b.y[:] = a.y
    b.w_alpha[:] = a.w_alpha
    b.w_dot[:] = a.w_dot
    for pl in (a, b):
        pl.set_ideal_inputs(np.full(4, -30.0), [0.3, -0.2, 0.1, 0.05])
        pl.step(0.002)
    np.testing.assert_array_equal(a.y, b.y)
    np.testing.assert_array_equal(old_y, frozen)   # the replaced array was left alone


@needs_native
def test_controller_reads_replaced_input_arrays():
    """TrackingController.step with a ControllerInput whose arrays were replaced (the
    ideal loop binds them to views of the plant's state) equals a fresh controller."""
    c1, c2 = TrackingController(P), TrackingController(P)
    ref = Reference()
    ref.p_W[:] = (0.1, -0.1, 1.0)
    x1, x2 = ControllerInput(), ControllerInput()
    c1.step(DT, ref, x1)            # x1's arrays are held now
    x1.p_W = np.array([0.05, 0.0, 0.98])
    x2.p_W[:] = x1.p_W
    c2.w = c1.w                      # the dynamic extension: the one state of the law
    o1 = c1.step(DT, ref, x1).w_dot.copy()
    o2 = c2.step(DT, ref, x2).w_dot
    np.testing.assert_array_equal(o1, o2)
