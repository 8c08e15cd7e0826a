"""Missions: continuous references with exact derivatives across every join."""

import numpy as np
import pytest

from holofc.control.mission import mission_for
from holofc.control.tracking import Reference
from holofc.model.so3 import vee


@pytest.mark.parametrize("scenario,duration_s", [
    ("eight", 12.0), ("rotate", 12.0), ("hover", 12.0),
    # shorter than the warp's 4 s ramp: the two ramps overlapped and the speed factor
    # jumped from 1 to ~0 (demo --lockstep --scenario eight --duration 0.5 flipped)
    ("eight", 0.5), ("eight", 0.01), ("rotate", 0.3)])
def test_mission_reference_is_smooth_and_differentiated_exactly(scenario, duration_s):
    m = mission_for(scenario, (0.3, -0.2, 0.0), duration_s=duration_s)
    h = 1e-4
    ts = np.concatenate([np.linspace(0.01, m.duration_s - 0.01, 400), np.array(m.starts[1:])])
    for t in ts:
        r0, rp, rm = Reference(), Reference(), Reference()
        m.sample(t, r0)
        m.sample(t + h, rp)
        m.sample(t - h, rm)
        np.testing.assert_allclose((rp.p_W - rm.p_W) / (2 * h), r0.v_W, atol=2e-6)
        np.testing.assert_allclose((rp.v_W - rm.v_W) / (2 * h), r0.a_W, atol=2e-6)
        # at a join the snap jumps: the central difference of a is off by snap h / 4
        np.testing.assert_allclose((rp.a_W - rm.a_W) / (2 * h), r0.j_W, atol=3e-4)
        np.testing.assert_allclose(vee(r0.R_WD.T @ (rp.R_WD - rm.R_WD) / (2 * h)), r0.omega_D,
                                   atol=2e-6)
        np.testing.assert_allclose((rp.omega_D - rm.omega_D) / (2 * h), r0.omega_dot_D, atol=2e-6)
        np.testing.assert_allclose((rp.omega_dot_D - rm.omega_dot_D) / (2 * h), r0.omega_ddot_D,
                                   atol=3e-4)


def test_mission_starts_and_ends_on_the_ground_at_rest():
    m = mission_for("eight", (1.0, 2.0, 0.0))
    r = Reference()
    for t in (0.0, m.duration_s):
        m.sample(t, r)
        np.testing.assert_allclose(r.p_W, (1.0, 2.0, 0.0), atol=1e-12)
        np.testing.assert_allclose(r.v_W, 0.0, atol=1e-12)
        np.testing.assert_allclose(r.R_WD, np.eye(3), atol=1e-12)
    assert m.sample(m.starts[3] + 10.0, r) == "eight"
    assert r.p_W[2] == pytest.approx(1.0)
    with pytest.raises(ValueError, match="scenario"):
        mission_for("loop", (0, 0, 0))


@pytest.mark.parametrize("duration_s", [0.01, 0.5, 3.0])
def test_a_short_scenario_keeps_the_joining_moves_limits(duration_s):
    """However short the scenario asked for, its warped reference stays within the
    joining moves' acceleration limit (a scenario too short for that is lengthened)."""
    from holofc.control.mission import MOVE_ACCEL_MAX_M_S2

    m = mission_for("eight", (0.0, 0.0, 0.0), duration_s=duration_s)
    i = [name for name, _ in m.segments].index("eight")
    t0, seg = m.starts[i], m.segments[i][1]
    assert seg.traj.duration_s >= duration_s
    r = Reference()
    a_max = dv_max = 0.0
    dt = 1e-3
    v_prev = None
    for t in np.arange(t0, t0 + seg.duration_s + 0.2, dt):   # into the return
        m.sample(t, r)
        a_max = max(a_max, float(np.linalg.norm(r.a_W)))
        if v_prev is not None:     # the velocity is continuous: no jump between samples
            dv_max = max(dv_max, float(np.linalg.norm(r.v_W - v_prev)))
        v_prev = r.v_W.copy()
    assert a_max <= MOVE_ACCEL_MAX_M_S2 * 1.01, a_max
    assert dv_max <= MOVE_ACCEL_MAX_M_S2 * dt * 1.01, dv_max
