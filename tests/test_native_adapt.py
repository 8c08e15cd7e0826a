"""holofc._native.servo_delay_imu and latency_lead against the Python methods they
transcribe (ServoDelayAdapter.on_imu, control/servo_adapt.py; MocapLatency.lead_velocity,
control/latency.py): the same results and the same state, bit for bit, on random
streams with gaps, non-finite readings and rebuilds; NotImplemented (nothing written)
where they leave the case to the method; and FlightStack's wiring, compiled against
HOLOFC_NATIVE=0's Python path."""

import math
import platform
import struct

import numpy as np
import pytest

from holofc import native as native_sel
from holofc.control.latency import MocapLatency
from holofc.control.servo_adapt import ServoDelayAdapter

nat = native_sel.native
pytestmark = [
    pytest.mark.skipif(nat is None, reason="HOLOFC_NATIVE=0: numpy paths only"),
    # CPython on x87 rounds twice (tests/test_native.py, _X87_PYTHON): no bit parity there
    pytest.mark.skipif(platform.machine() in ("i386", "i486", "i586", "i686"),
                       reason="x87 CPython: within rounding only"),
]


def _bits(v):
    """A value with its floats as their bits (0.0 and -0.0 differ, NaN equals NaN)."""
    if type(v) is float:
        return ("f", struct.pack("<d", v))
    if isinstance(v, list | tuple):
        return type(v).__name__, tuple(_bits(x) for x in v)
    if isinstance(v, np.ndarray):
        return "a", v.tobytes()
    return v


def _state(o, names):
    return {n: _bits(getattr(o, n)) for n in names}


AD_SLOTS = ServoDelayAdapter.__slots__


def _reading(rng, t, scale, lag_s=0.008):
    """Tilts [rad] as lists of floats (the IMU decoder's, the Smith predictor's): the
    readback lag_s behind the model, with an offset and noise."""
    yd = [float(scale * math.sin(8.0 * t + c)) for c in range(4)]
    am = [float(scale * math.sin(8.0 * (t - lag_s) + c) + rng.normal(0.0, 2e-3) + 0.01)
          for c in range(4)]
    return am, yd


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_servo_delay_imu_is_on_imu(seed):
    rng = np.random.default_rng(seed)
    kw = dict(lo=0.5, hi=2.5, tau_s=float(rng.uniform(0.2, 3.0)),
              hold_s=float(rng.uniform(0.0, 0.2)), min_excitation=float(rng.uniform(0.0, 1.0)))
    py, c = ServoDelayAdapter(0.018, 0.002, **kw), ServoDelayAdapter(0.018, 0.002, **kw)
    t, moved, counted = 0.0, 0, 0
    for i in range(3000):
        # 250 Hz with jitter; now and then a gap (> 50 ms) or a step back in time
        r = rng.random()
        t += 0.004 * rng.uniform(0.5, 1.5) if r > 0.01 else (0.08 if r > 0.005 else -0.01)
        am, yd = _reading(rng, t, 0.4 if i % 700 < 500 else 0.0)
        if rng.random() < 0.01:   # a bad readback (y_d, the model's, is finite: a
            # non-finite y_d is kept as y_d before and poisons the sums, in both)
            am[int(rng.integers(4))] = float(rng.choice([math.nan, math.inf, -math.inf]))
        got = nat.servo_delay_imu(c, t, am, yd)
        want = py.on_imu(t, am, yd)
        assert got is not NotImplemented, i
        assert _bits(got) == _bits(want), i
        assert _state(c, AD_SLOTS) == _state(py, AD_SLOTS), i
        moved += want is not None
    counted = py.skipped
    # the stream moved the predictor and skipped readings (the test exercised both)
    assert moved > 0 and counted > 0 and py.rebuilds == moved


def test_servo_delay_imu_leaves_other_cases():
    ad = ServoDelayAdapter(0.018, 0.002)
    ad.on_imu(0.0, [0.0] * 4, [0.0] * 4)
    before = _state(ad, AD_SLOTS)
    for args in ((0.004, (0.0,) * 4, [0.0] * 4),          # not lists
                 (0.004, [0.0] * 3, [0.0] * 3),           # three servos
                 (0.004, [0, 0, 0, 0], [0.0] * 4),        # ints
                 (np.float64(0.004), [0.0] * 4, [0.0] * 4)):  # not a float
        assert nat.servo_delay_imu(ad, *args) is NotImplemented
        assert _state(ad, AD_SLOTS) == before
    ad.tau_s = 0.0      # the method's ZeroDivisionError, not the twin's
    assert nat.servo_delay_imu(ad, 0.004, [0.1] * 4, [0.0] * 4) is NotImplemented
    with pytest.raises(ZeroDivisionError):
        ad.on_imu(0.004, [0.1] * 4, [0.0] * 4)


class _Est:
    """What lead_velocity reads and writes of a PoseEstimator."""

    def __init__(self):
        self.v_W = np.zeros(3)
        self._v = [0.0, 0.0, 0.0]
        self.t_pose_s = 0.0


LAT_SLOTS = MocapLatency.__slots__


@pytest.mark.parametrize("seed", [0, 1])
def test_latency_lead_is_lead_velocity(seed):
    rng = np.random.default_rng(seed)
    kw = dict(latency_s=float(rng.uniform(0.0, 0.03)), tau_s=float(rng.uniform(0.1, 2.0)))
    py, c = MocapLatency(**kw), MocapLatency(**kw)
    ep, ec = _Est(), _Est()
    t = 0.0
    for i in range(2000):
        r = rng.random()
        t += 0.005 * rng.uniform(0.5, 1.5) if r > 0.01 else 0.07
        v = [float(x) for x in rng.normal(0.0, 1.0, 3)]
        a = rng.normal(0.0, 3.0, 3)
        if rng.random() < 0.01:
            (a if rng.random() < 0.5 else v)[int(rng.integers(3))] = math.nan
        if rng.random() < 0.02:     # the age moved (observe) or switched off
            L = float(rng.choice([0.0, rng.uniform(0.0, 0.03)]))
            py.latency_s = c.latency_s = L
        for e in (ep, ec):
            e._v, e.t_pose_s = list(v), t
            e.v_W[:] = v
        want = py.lead_velocity(ep, a.copy())
        got = nat.latency_lead(c, ec, a.copy())
        assert got is None and want is None, i
        assert _state(c, LAT_SLOTS) == _state(py, LAT_SLOTS), i
        assert _bits(ec._v) == _bits(ep._v) and ec.v_W.tobytes() == ep.v_W.tobytes(), i
    assert py.leads > 100 and py.skipped > 0


def test_latency_lead_leaves_other_cases():
    lat, e = MocapLatency(0.01), _Est()
    before = _state(lat, LAT_SLOTS)
    assert nat.latency_lead(lat, e, [0.0, 0.0, 0.0]) is NotImplemented      # a sequence
    assert nat.latency_lead(lat, e, np.zeros((3, 1))) is NotImplemented     # not a 3-vector
    assert nat.latency_lead(lat, e, np.zeros(3, np.float32)) is NotImplemented
    e._v = (0.0, 0.0, 0.0)
    assert nat.latency_lead(lat, e, np.zeros(3)) is NotImplemented          # _v not a list
    e._v = [0.0, 0.0, 0.0]
    e.v_W = np.zeros(3)
    e.v_W.flags.writeable = False
    assert nat.latency_lead(lat, e, np.zeros(3)) is NotImplemented          # read-only v_W
    assert _state(lat, LAT_SLOTS) == before


def _stack(params, native: bool):
    from holofc.control.stack import FlightStack
    if native:
        return FlightStack(params)
    with native_sel.python_paths():
        return FlightStack(params)


def test_stack_wiring_against_python_paths():
    """FlightStack.on_imu / on_mocap with the delay identification and the latency
    compensation: compiled (the twins) and HOLOFC_NATIVE=0's Python path the same."""
    from holofc.params import Params
    P = Params()
    c = P.controller
    params = P.replace(controller=c.__class__(**{**c.__dict__, "smith_delay_adapt": True,
                                                  "smith_scale_adapt": False,
                                                  "mocap_latency_s": 0.01}))
    sc, sp = _stack(params, True), _stack(params, False)
    assert sc._c is not None and sp._c is None
    assert type(sc.servo_adapt) is ServoDelayAdapter and sc.latency.latency_s == 0.01
    rng = np.random.default_rng(3)
    for s in (sc, sp):
        s.start()
    q = [1.0, 0.0, 0.0, 0.0]
    for i in range(400):
        t = 0.004 * (i + 1)
        am = [float(0.3 * math.sin(5.0 * t + k) + rng.normal(0.0, 1e-3)) for k in range(4)]
        w = [800.0] * 4
        om = [float(x) for x in rng.normal(0.0, 0.05, 3)]
        p = [float(0.1 * math.sin(t)), 0.0, float(1.0 + 0.01 * t)]
        for s in (sc, sp):
            s.on_imu(t, list(am), list(w), list(om))
            if i % 2 == 0:
                s.on_mocap(t, list(p), list(q))
    assert _state(sc.servo_adapt, AD_SLOTS) == _state(sp.servo_adapt, AD_SLOTS)
    assert _state(sc.latency, LAT_SLOTS) == _state(sp.latency, LAT_SLOTS)
    assert sc.latency.leads > 100
    assert _bits(sc.estimator._v) == _bits(sp.estimator._v)
    assert sc.estimator.v_W.tobytes() == sp.estimator.v_W.tobytes()


def _sup_fields(sup):
    import dataclasses
    return {f.name: _bits(getattr(sup, f.name)) if f.name != "events" else
            [repr(e) for e in sup.events] for f in dataclasses.fields(sup)}


@pytest.mark.parametrize("seed", [0, 1])
def test_sup_quiet_is_update(seed):
    """sup_quiet against Supervisor.update on random health records around the
    thresholds: where it takes the tick, the same state; elsewhere nothing written."""
    import copy

    from holofc.daemon.config import FailsafeSection
    from holofc.daemon.supervisor import _UC_ARMED, _UC_KILLED, Health, State, Supervisor
    from holofc.protocol.messages import UcState

    rng = np.random.default_rng(seed)
    cfg = FailsafeSection()
    sup = Supervisor(cfg)
    t = 100.0
    h = Health(imu_age_s=0.002, mocap_age_s=0.003, mocap_run_s=5.0, uc_up=True,
               uc_status_age_s=0.05, uc_state=int(UcState.DISARMED), uc_write_age_s=0.002,
               vbat_V=15.8)
    assert sup.arm(t, h) == (True, "")
    h.uc_state = _UC_ARMED
    for _ in range(50):
        t += 0.002
        sup.update(t, h)
    assert sup.fly(t, h) == (True, "")
    taken = fell = 0
    for i in range(3000):
        if sup.state is not State.FLYING:     # a fault ended the flight: fly again
            sup = Supervisor(cfg)
            h = Health(imu_age_s=0.002, mocap_age_s=0.003, mocap_run_s=5.0, uc_up=True,
                       uc_status_age_s=0.05, uc_state=_UC_ARMED, uc_write_age_s=0.002,
                       vbat_V=15.8)
            sup.state = State.FLYING
        t += 0.002
        r = rng.random(12)
        h.z_m = float(rng.uniform(0.0, 1.5))
        h.saturated = bool(r[0] < 0.3)
        h.vbat_V = float(rng.choice([15.8, 13.0, 0.0])) if r[1] < 0.05 else h.vbat_V
        h.missed = int(rng.integers(1, 3)) if r[2] < 0.05 else 0
        h.position_error_m = float(rng.uniform(0.0, 0.3)) if r[3] < 0.1 else 0.01
        h.mocap_age_s = float(rng.uniform(0.0, 0.2)) if r[4] < 0.02 else 0.003
        h.nonfinite = bool(r[5] < 0.005)
        h.reference_done = bool(r[6] < 0.005)
        h.uc_state = _UC_ARMED if r[7] > 0.003 else int(rng.choice([_UC_KILLED, 0, -1]))
        h.mocap_jump = bool(r[8] < 0.003)
        if r[9] < 0.002:
            sup.shutting_down, sup.t_shutdown_s = True, t
        a, b = copy.deepcopy(sup), copy.deepcopy(sup)
        before = _sup_fields(a)
        got = nat.sup_quiet(a, t, h, State.FLYING, _UC_ARMED, _UC_KILLED)
        if got is NotImplemented:
            assert _sup_fields(a) == before, i
            a.update(t, h)
            fell += 1
        else:
            assert got is None
            taken += 1
        b.update(t, h)
        assert _sup_fields(a) == _sup_fields(b), i
        sup = b
    assert taken > 1000 and fell > 30


def test_sup_quiet_config_by_object():
    """The thresholds are read once per config object (a frozen dataclass): a new config
    (dataclasses.replace) is read anew; a config that is not frozen is the method's."""
    import dataclasses

    from holofc.daemon.config import FailsafeSection
    from holofc.daemon.supervisor import _UC_ARMED, _UC_KILLED, Health, State, Supervisor

    cfg = FailsafeSection()
    sup = Supervisor(cfg, state=State.FLYING)
    h = Health(imu_age_s=0.002, mocap_age_s=0.003, uc_up=True, uc_status_age_s=0.05,
               uc_state=_UC_ARMED, uc_write_age_s=0.002, position_error_m=0.08, z_m=1.0)
    args = (State.FLYING, _UC_ARMED, _UC_KILLED)
    assert nat.sup_quiet(sup, 1.0, h, *args) is None
    assert cfg.position_error_m > 0.08
    sup.cfg = dataclasses.replace(cfg, position_error_m=0.05)   # TRACKING now
    assert nat.sup_quiet(sup, 1.002, h, *args) is NotImplemented
    sup.cfg = cfg
    assert nat.sup_quiet(sup, 1.004, h, *args) is None

    @dataclasses.dataclass
    class Loose:      # the same thresholds, not frozen
        pass
    loose = Loose()
    for f in dataclasses.fields(cfg):
        setattr(loose, f.name, getattr(cfg, f.name))
    sup.cfg = loose
    assert nat.sup_quiet(sup, 1.006, h, *args) is NotImplemented
