"""The health stage of the flight core's tick: what the supervisor decides on.

Ages of the inputs, link states and the estimate's height, speed, tilt and rate into
core.health (holofc.daemon.supervisor.Health). Where the stack is compiled, one call of
it does update_health_py's operations (_native.Stack.health(core, t_ns, missed), which
reads the core's attributes health, imu, uc, cfg, period_ns, _t_good_mocap_ns and
_t_run_start_ns by name); tests/test_native_stack.py holds the two together. Functions
of the core's state: the health has no state of its own beyond core.health.
"""

from __future__ import annotations

import math

__all__ = ["board_inputs", "integrity_health", "update_health_py"]


def board_inputs(core) -> None:
    """The uC board's own inputs from its latest UC_STATUS: the pack voltage and the
    RC kill (the supervisor's battery watch and kill handling)."""
    st = core._uc_status_seen = core.uc.status
    h = core.health
    h.vbat_V = st.vbat_mv * 1e-3
    h.rc_kill = bool(st.rc_kill)


def integrity_health(core, t_ns: int) -> None:
    """Issue 21's health (Python, a few comparisons a tick): poses arriving and
    refused (3 in a row, the last one within 3 periods), a frozen stream (arming only),
    the estimate outside the flight volume."""
    h = core.health
    est = core.stack.estimator
    seen = core._t_pose_seen_ns
    h.mocap_refusing = (est.refused_run >= 3 and seen is not None
                        and t_ns - seen <= 3 * core._mocap_period_ns)
    h.mocap_att_refusing = est.att_refused_run >= 3
    n_frozen = core.cfg.failsafe.arm_frozen_poses    # poses repeating: no arming
    h.mocap_frozen = n_frozen > 0 and est.frozen_run >= n_frozen
    p, lo, hi = est._p, core._vol_lo, core._vol_hi
    h.outside_volume = not (lo[0] <= p[0] <= hi[0] and lo[1] <= p[1] <= hi[1]
                            and lo[2] <= p[2] <= hi[2])


def update_health_py(core, t_ns: int, missed: int) -> None:
    h = core.health
    imu = core.imu
    uc = core.uc
    fs = core.cfg.failsafe
    stall_ns = missed * core.period_ns if missed else 0
    h.imu_age_s = max(0, t_ns - imu.t_ns - stall_ns) * 1e-9 if imu.n_data else math.inf
    t_good = core._t_good_mocap_ns
    h.mocap_age_s = (max(0, t_ns - t_good - stall_ns) * 1e-9
                     if t_good is not None else math.inf)
    h.mocap_run_s = ((t_good - core._t_run_start_ns) * 1e-9
                     if h.mocap_age_s <= fs.mocap_stale_s else 0.0)
    h.uc_up = uc.up
    h.uc_status_age_s = ((t_ns - uc.t_status_ns) * 1e-9 if uc.t_status_ns is not None
                         else math.inf)
    h.uc_state = uc.state
    h.uc_write_age_s = ((t_ns - uc.t_spin_ok_ns) * 1e-9 if uc.t_spin_ok_ns is not None
                        else math.inf)
    h.missed = missed
    est = core.stack.estimator  # its floats, written with its arrays (estimator.py)
    p = est._p
    vx, vy, vz = est._v
    h.z_m = p[2]
    h.speed_m_s = math.sqrt(vx * vx + vy * vy + vz * vz)
    h.tilt_rad = math.acos(max(-1.0, min(1.0, est._R[8])))  # R_WB[2, 2]
    wx, wy, wz = est._w
    h.rate_rad_s = math.sqrt(wx ** 2 + wy ** 2 + wz ** 2)
    h.finite = math.isfinite(h.z_m + h.speed_m_s + h.tilt_rad + (p[0] + p[1]))
