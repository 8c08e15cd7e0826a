"""holofc._native.mocap_take with valid, PoseEstimator.on_mocap's whole accept path in one
compiled call (the checks, _screen, the gates, _take, _accepted), against the Python
method (HOLOFC_NATIVE=0's path): every result and the estimator's whole state after each
pose equal bit for bit, on random and adversarial pose streams (NaN, inf, zeros, frozen
repeats, out of the volume and beyond ABSURD_M, flips, yaw offsets, saturated gyros,
seeds, gaps, resets, ground and flight), and bad inputs raise the method's own error."""

import math
import platform
import struct

import numpy as np
import pytest

from holofc import native as native_sel
from holofc.control.estimator import PoseEstimator
from holofc.control.tracking import Reference
from holofc.control.trajectory import eight_shape
from holofc.model.so3 import R_to_quat, exp_so3

nat = native_sel.native
pytestmark = pytest.mark.skipif(nat is None, reason="HOLOFC_NATIVE=0: numpy paths only")
# x87 Python (i386) rounds twice: there the gates' floats may differ in the last bit
# (tests/test_native_stack.py, _X87_PYTHON); the stream's verdicts are compared only
_X87_PYTHON = platform.machine() in ("i386", "i486", "i586", "i686")


def _bits(v):
    """A state value with its floats as their bits (0.0 vs -0.0, NaN payloads differ)."""
    if isinstance(v, float):
        return ("f", struct.pack("<d", v))
    if isinstance(v, np.ndarray):
        return ("a", v.dtype.str, v.shape, v.tobytes())
    if isinstance(v, list | tuple):
        return (type(v).__name__, tuple(_bits(e) for e in v))
    if hasattr(v, "__dataclass_fields__"):
        return (type(v).__name__, tuple((k, _bits(getattr(v, k))) for k in v.__dataclass_fields__))
    return (type(v).__name__, v)


def _state(e: PoseEstimator) -> dict:
    names = [n for n in PoseEstimator.__slots__ if n not in ("__dict__", "_take_c", "_vfilt")]
    d = {n: _bits(getattr(e, n)) for n in names}
    d["z"] = _bits((e._vfilt._z1, e._vfilt._z2))
    d["dict"] = _bits(sorted(e.__dict__.items()))
    return d


def _pair(**kw):
    c = PoseEstimator(**kw)
    with native_sel.python_paths():
        py = PoseEstimator(**kw)
    assert c._take_c is not None and py._take_c is None
    return c, py


def _compare(c, py, args, where):
    """One on_mocap on both; the same result (or the same exception) and state."""
    try:
        rp = py.on_mocap(*args)
    except Exception as exc:  # noqa: BLE001 -- the compiled call must raise the same
        with pytest.raises(type(exc)):
            c.on_mocap(*args)
        return None
    rc = c.on_mocap(*args)
    assert rc == rp, where
    if _X87_PYTHON:
        assert c.counters == py.counters, where
    else:
        sc, sp = _state(c), _state(py)
        for k in sp:
            assert sc[k] == sp[k], (f"{where}: {k} {getattr(c, k, None)!r} vs "
                                    f"{getattr(py, k, None)!r}")
    return rp


def _flight(seed: int, n: int, kinds: dict, ground_every: int = 0) -> dict:
    """n poses along the eight at 200 Hz, gyros between; kinds[k % 60] what pose k is."""
    c, py = _pair(reanchor_a_m_s2=1e4, reanchor_max_m=1.0)
    for e in (c, py):
        e.volume_lo_m, e.volume_hi_m = [-3.0, -3.0, -1.0], [3.0, 3.0, 4.0]
    rng = np.random.default_rng(seed)
    traj, ref = eight_shape(), Reference()
    t, last, seen = 0.0, None, {"taken": 0}
    for k in range(n):
        t += 0.005
        traj.sample(t, ref)
        for e in (c, py):
            e.in_flight = not (ground_every and (k // ground_every) % 2)
        p = ref.p_W + rng.normal(scale=2e-4, size=3)
        q = R_to_quat(ref.R_WD @ exp_so3(rng.normal(scale=1.5e-3, size=3)))
        w = rng.normal(scale=0.05, size=3) + ref.omega_D
        kind = kinds.get(k % 60)
        if kind == "saturated":
            w = w + np.array([7.5, 0.0, 0.0])
        for e in (c, py):
            e.on_gyro(t - 0.002, w)
        tt, valid = t, True
        if kind is None:
            pass
        elif kind == "invalid":
            valid = [False, 0, np.bool_(False)][k % 3]
        elif kind == "nan":
            p = p.copy()
            p[k % 3] = math.nan
        elif kind == "inf":
            q = q.copy()
            q[k % 4] = -math.inf if k % 2 else math.inf
        elif kind == "t_nan":
            tt = math.nan
        elif kind == "zeros":
            p, q = np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0])
        elif kind == "neg_zeros":
            p, q = np.array([-0.0, 0.0, -0.0]), np.array([1.0, -0.0, 0.0, 0.0])
        elif kind == "absurd":
            p = p + [3e38, 1e4, -1e4][k % 3]
        elif kind == "edge":   # exactly on the volume's bound (inside: <=)
            p = p.copy()
            p[k % 3] = [3.0, -3.0, 4.0][k % 3]
        elif kind == "volume":
            p = p + np.array([0.0, 0.0, 9.0])
        elif kind == "frozen" and last is not None:
            p, q = last
        elif kind == "flip":   # pi about x: the gyros did not see it
            q = R_to_quat(ref.R_WD @ exp_so3(np.array([math.pi, 0.0, 0.0])))
        elif kind == "neg_q":  # the same rotation, the other sign
            q = -q
        elif kind == "yaw":
            q = R_to_quat(ref.R_WD @ exp_so3(np.array([0.0, 0.0, 0.2])))
        elif kind == "scaled_q":
            q = q * [1.7, 0.4, 1.2][k % 3]
        elif kind == "jump":
            p = p + 0.5
        elif kind == "track":
            p = p + 0.3
        elif kind == "early":
            tt = t - 0.0042
        elif kind == "late":
            tt = t - 0.02
        elif kind == "gap":
            t += 0.05
            tt = t
            for e in (c, py):
                e.seed(t - 0.005, ref.p_W, ref.v_W, ref.R_WD)
        elif kind == "seed_after":
            for e in (c, py):
                e.seed(t + 0.001, ref.p_W, ref.v_W, ref.R_WD)
        elif kind == "reset":
            for e in (c, py):
                e.reset()
        elif kind == "volume_none":
            for e in (c, py):
                e.volume_lo_m = e.volume_hi_m = None
        elif kind == "volume_back":
            for e in (c, py):
                e.volume_lo_m, e.volume_hi_m = [-3.0, -3.0, -1.0], [3.0, 3.0, 4.0]
        # the argument forms the callers pass: arrays, lists, tuples, float32, ints
        form = k % 5
        if form == 1:
            pa, qa = p.tolist(), tuple(q.tolist())
        elif form == 2:
            pa, qa = tuple(p.tolist()), q.tolist()
        elif form == 3:
            pa, qa = p.astype(np.float32), q.astype(np.float32)
        else:
            pa, qa = p, q
        if kind == "int_t":
            tt = int(t * 1000) / 1000.0 if k % 2 else int(t) + 10**3
        r = _compare(c, py, (tt, pa, qa, valid), f"pose {k} ({kind})")
        seen["taken"] += bool(r)
        seen.setdefault(kind, 0)
        seen[kind] += 1
        last = (p, q)
    seen["counters"] = py.counters
    seen["stats"] = py.stats
    return seen


_ADVERSARIAL = {3: "invalid", 5: "nan", 7: "inf", 9: "t_nan", 11: "zeros", 13: "absurd",
                15: "volume", 17: "frozen", 18: "frozen", 19: "flip", 21: "neg_q",
                23: "yaw", 25: "scaled_q", 27: "jump", 30: "track", 31: "track",
                32: "track", 33: "track", 35: "early", 37: "late", 39: "gap",
                41: "seed_after", 43: "saturated", 44: "saturated", 45: "edge",
                47: "neg_zeros", 49: "volume_none", 50: "zeros", 51: "volume_back",
                53: "int_t", 55: "saturated", 56: "yaw", 58: "frozen"}


def test_the_compiled_accept_path_equals_the_method_bit_for_bit():
    """Every kind, in flight and on the ground (frozen repeats refused only in flight),
    the 0.3 m track re-anchoring (the method's: the compiled call leaves it), a reset and
    its first pose, the drift-widened attitude gate after position-only takes."""
    seen = _flight(3, 2400, {**_ADVERSARIAL, 59: "reset"}, ground_every=300)
    cn = seen["counters"]
    assert seen["taken"] > 1300
    assert min(cn.rejected_zero, cn.rejected_absurd, cn.rejected_volume, cn.rejected_frozen,
               cn.rejected_nonfinite, cn.rejected_invalid, cn.rejected_early,
               cn.rejected_out_of_order, cn.rejected_jump, cn.rejected_attitude,
               cn.after_gap, cn.reanchored) > 0, cn


def test_random_streams_equal_the_method():
    """Kinds drawn at random, three seeds: the order of refusals and takes varies."""
    names = sorted(set(_ADVERSARIAL.values()))
    for seed in (1, 2, 5):
        rng = np.random.default_rng(seed)
        kinds = {int(k): names[int(rng.integers(len(names)))]
                 for k in rng.choice(60, size=20, replace=False)}
        seen = _flight(seed, 600, kinds, ground_every=int(rng.integers(50, 200)))
        assert seen["taken"] > 200


def test_the_compiled_call_takes_the_plain_pose_and_nothing_else():
    """The compiled call itself: True for a pose on the prediction (the method is not
    run), None and no change for each kind it leaves to the method."""
    c, _ = _pair()
    c.volume_lo_m, c.volume_hi_m = [-3.0, -3.0, -1.0], [3.0, 3.0, 4.0]
    c.in_flight = True
    q0 = (1.0, 0.0, 0.0, 0.0)
    assert c.on_mocap(0.0, (0.0, 0.0, 1.0), q0)   # the first pose: the method's
    take = nat.mocap_take
    assert take(c, 0.005, (0.0001, 0.0, 1.0), q0, True) is True
    assert c.counters.accepted == 2 and c.stats.n == 1 and c.t_att_s == 0.005
    before = _state(c)
    for args in [(0.010, (0.0001, 0.0, 1.0), q0, True),        # frozen in flight
                 (0.010, (0.0002, 0.0, 1.0), q0, False),       # invalid
                 (0.010, (0.0002, 0.0, 9.0), q0, True),        # outside the volume
                 (0.010, (0.5, 0.0, 1.0), q0, True),           # off the gate
                 (0.010, (0.0002, 0.0, 1.0), (0.0, 1.0, 0.0, 0.0), True),  # a flip
                 (0.006, (0.0002, 0.0, 1.0), q0, True),        # early
                 (0.200, (0.0002, 0.0, 1.0), q0, True),        # a gap
                 (0.010, (0.0002, 0.0), q0, True),             # two values
                 (0.010, ("x", 0.0, 1.0), q0, True)]:          # not numbers
        assert take(c, *args) is None, args
        assert _state(c) == before, args
    c.in_flight = False    # on the ground a repeat is taken, and counted for arming
    assert take(c, 0.010, (0.0001, 0.0, 1.0), q0, True) is True
    assert c.frozen_run == 1 and c.counters.rejected_frozen == 0


def test_bad_inputs_raise_the_methods_errors():
    c, py = _pair()
    for e in (c, py):
        e.on_mocap(0.0, (0.0, 0.0, 1.0), (1.0, 0.0, 0.0, 0.0))
    for args in [(0.005, (0.0, 0.0), (1.0, 0.0, 0.0, 0.0)),
                 (0.005, ("a", 0.0, 1.0), (1.0, 0.0, 0.0, 0.0)),
                 (0.005, (0.0, 0.0, 1.0), [1.0, 0.0, 0.0]),
                 (0.005, None, (1.0, 0.0, 0.0, 0.0)),
                 ("t", (0.0, 0.0, 1.0), (1.0, 0.0, 0.0, 0.0))]:
        with pytest.raises(Exception) as ep:
            py.on_mocap(*args)
        with pytest.raises(ep.type):
            c.on_mocap(*args)
    assert _state(c) == _state(py)
