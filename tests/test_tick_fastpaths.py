"""The tick's cheap rewrites (issue 22, item 6) against the formulas they replaced.

ServoDelayAdapter.on_imu (four channels unrolled), MocapLatency.lead_velocity (plain
floats) and PoseEstimator.on_mocap (pose tuples without _floats) must give the same
floats, bit for bit, as the element-by-element forms written out here (the code of
main at 8c86aaf, as a reference). Random inputs from a fixed seed; well under a second.
"""

from __future__ import annotations

import math

import numpy as np

from holofc.control.estimator import PoseEstimator
from holofc.control.latency import MocapLatency
from holofc.control.servo_adapt import ServoDelayAdapter


def _ref_sums(state: dict, t_s: float, am: list, yd: list, tau_s: float):
    """The adapter's sums as the loop over channels computed them (8c86aaf), or None."""
    yp, dt = state["yd"], t_s - state["t"]
    state["yd"], state["t"] = [float(v) for v in yd], t_s
    if yp is None or not 0.0 < dt < 0.05:
        return None
    if not (all(map(math.isfinite, am)) and all(map(math.isfinite, yd))):
        return None
    k = math.exp(-dt / tau_s)
    seg, sgg, sg, se, sw = (state[n] * k for n in ("seg", "sgg", "sg", "se", "sw"))
    for c in range(len(yd)):
        g = (yd[c] - yp[c]) / dt
        e = am[c] - yd[c]
        seg += e * g * dt
        sgg += g * g * dt
        sg += g * dt
        se += e * dt
        sw += dt
    state.update(seg=seg, sgg=sgg, sg=sg, se=se, sw=sw)
    return seg, sgg, sg, se, sw


def test_delay_adapter_unrolled_is_the_loop_bit_for_bit():
    rng = np.random.default_rng(22)
    fast = ServoDelayAdapter(0.018, 0.002, hold_s=1e9)   # never rebuilds: sums only
    gen = ServoDelayAdapter(0.018, 0.002, hold_s=1e9)
    ref = {"yd": None, "t": -math.inf, "seg": 0.0, "sgg": 0.0, "sg": 0.0, "se": 0.0,
           "sw": 0.0}
    t = 0.0
    checked = 0
    for i in range(600):
        t += 0.004 + rng.normal(0.0, 2e-4) + (0.08 if i == 300 else 0.0)   # one gap
        yd = rng.normal(0.0, 0.3, 4).tolist()
        am = (np.asarray(yd) + rng.normal(0.01, 0.02, 4)).tolist()
        if i in (100, 101):
            am[2] = math.nan                                   # skipped, counted
        fast.on_imu(t, am, yd)
        gen._on_imu_n(t, am, yd)                               # the general path
        want = _ref_sums(ref, t, am, yd, fast.tau_s)
        got = (fast._seg, fast._sgg, fast._sg, fast._se, fast._sw)
        assert got == (gen._seg, gen._sgg, gen._sg, gen._se, gen._sw)
        if want is not None:
            assert got == want
            assert fast.d_hat_s == gen.d_hat_s
            checked += 1
    assert checked > 500 and fast.skipped == gen.skipped == 2
    assert fast.d_hat_s != 0.0 and fast._t_since == gen._t_since


def test_delay_adapter_other_sequences_take_the_general_path():
    a = ServoDelayAdapter(0.018, 0.002)
    a.on_imu(0.0, np.zeros(4), np.zeros(4))          # arrays: _on_imu_n
    a.on_imu(0.004, (0.1, 0.0, 0.0, 0.0), [0.0] * 4)  # a tuple
    assert a._sw == 4 * 0.004 and a._yd_prev == [0.0] * 4


def _ref_lead(lat: MocapLatency, v: list, t: float, a: tuple, prev: list):
    """lead_velocity's arithmetic as 8c86aaf wrote it (lists, a comprehension)."""
    L = lat.latency_s
    d = prev[0]
    vp, dt = prev[1], t - prev[2]
    if vp is not None and 0.0 < dt < 0.05:
        k = dt / (lat.tau_s + dt)
        d = [d[i] + k * ((v[i] - vp[i]) / dt - a[i] - d[i]) for i in range(3)]
    prev[:] = [d, list(v), t]
    ax, ay, az = a[0] + d[0], a[1] + d[1], a[2] + d[2]
    return [v[0] + ax * L, v[1] + ay * L, v[2] + az * L]


def test_lead_velocity_is_the_vector_form_bit_for_bit():
    rng = np.random.default_rng(7)
    lat = MocapLatency(0.015, tau_s=1.0)
    est = PoseEstimator()
    prev = [[0.0, 0.0, 0.0], None, -math.inf]
    t = 0.0
    for i in range(200):
        t += 0.005 + (0.1 if i == 120 else 0.0)
        v = rng.normal(0.0, 1.0, 3).tolist()
        a = rng.normal(0.0, 2.0, 3)
        est._v, est.t_pose_s = list(v), t
        want = _ref_lead(lat, v, t, tuple(a.tolist()), prev)
        lat.lead_velocity(est, a if i % 2 else a.tolist())   # array or sequence
        assert est._v == want and est.v_W.tolist() == want
        assert lat.d_W == prev[0]
    assert lat.leads == 200 and lat.skipped == 0
    est._v = [math.nan, 0.0, 0.0]
    lat.lead_velocity(est, np.zeros(3))
    assert lat.skipped == 1 and math.isnan(est._v[0])


def test_pose_tuples_and_arrays_take_the_same_poses():
    rng = np.random.default_rng(3)
    a, b = PoseEstimator(), PoseEstimator()
    t = 0.0
    for i in range(100):
        t += 0.005
        p = (0.001 * i + rng.normal(0.0, 1e-4), rng.normal(0.0, 1e-4), 1.0)
        q = (1.0, rng.normal(0.0, 1e-3), 0.0, 0.0)
        if i == 50:
            p = (math.inf, 0.0, 1.0)
        ok_a = a.on_mocap(t, p, q)
        ok_b = b.on_mocap(t, np.array(p), np.array(q))
        assert ok_a == ok_b
        assert (a._p, a._v, a._R) == (b._p, b._v, b._R)
    assert a.counters.rejected_nonfinite == b.counters.rejected_nonfinite == 1
    assert a.counters.accepted == b.counters.accepted >= 98
    assert a.status() == b.status()
