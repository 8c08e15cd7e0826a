"""State estimate for the controller from motion capture and the IMU board (Sect. IV-B).

- p_W and R_WB from motion capture (200 Hz). A pose that is non-finite, not newer
  than the last one, or an implausible jump is rejected and counted, never used.
- v_W by numerical differentiation of p_W, filtered by a 2nd-order Butterworth
  (the paper differentiates numerically; the filter and its cut-off are ours).
- omega_B from the gyros (250 Hz).
- Between mocap samples, p_W is extrapolated with v_W and R_WB propagated with the
  gyro rate, so the controller sees the pose at the tick time, not 0-5 ms old.

Nothing here reads a clock: the caller passes sample times.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from holofc.control.servo import Butterworth2
from holofc.control.tracking import ControllerInput
from holofc.model.so3 import exp_so3_rows, mul33_rows, quat_to_R_rows

__all__ = ["PoseEstimator", "MocapCounters"]


@dataclass
class MocapCounters:
    accepted: int = 0
    rejected_nonfinite: int = 0
    rejected_out_of_order: int = 0
    rejected_jump: int = 0
    rejected_invalid: int = 0

    @property
    def rejected(self) -> int:
        return (self.rejected_nonfinite + self.rejected_out_of_order + self.rejected_jump
                + self.rejected_invalid)


class PoseEstimator:
    """Mocap + gyro -> ControllerInput (without alpha, which the servo path provides)."""

    def __init__(self, mocap_rate_hz: float = 200.0, velocity_filter_hz: float = 15.0,
                 max_speed_m_s: float = 5.0, jump_margin_m: float = 0.05,
                 max_rate_rad_s: float = 10.0, jump_margin_rad: float = 0.3):
        self.mocap_rate_hz = mocap_rate_hz
        self._vfilt = Butterworth2(velocity_filter_hz, mocap_rate_hz, 3)
        self.max_speed_m_s = max_speed_m_s
        self.jump_margin_m = jump_margin_m
        self.max_rate_rad_s = max_rate_rad_s
        self.jump_margin_rad = jump_margin_rad
        self.counters = MocapCounters()
        self.reset()

    def reset(self) -> None:
        self.t_mocap_s = -math.inf
        self.t_gyro_s = -math.inf
        # the estimate as arrays (read by the daemon, the tests) and as floats (the
        # per-tick arithmetic: ~1 us per numpy call on 3-vectors), written together by
        # on_gyro, on_mocap and seed only: the arrays are for reading
        self.p_W = np.zeros(3)
        self.v_W = np.zeros(3)
        self.R_WB = np.eye(3)
        self.omega_B = np.zeros(3)
        self._p = [0.0, 0.0, 0.0]
        self._v = [0.0, 0.0, 0.0]
        self._R = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]  # R_WB row-major
        self._w = [0.0, 0.0, 0.0]
        self._n_pose = 0
        self._vfilt.reset(0.0)

    # -- inputs --------------------------------------------------------------------------
    def on_gyro(self, t_s: float, omega_B) -> None:
        self.omega_B[:] = omega_B
        self._w = self.omega_B.tolist()
        self.t_gyro_s = t_s

    def on_mocap(self, t_s: float, p_W, q_WB, valid: bool = True) -> bool:
        """Feed one pose (q_WB = w, x, y, z); returns whether it was accepted."""
        c = self.counters
        if not valid:
            c.rejected_invalid += 1
            return False
        p = _floats(p_W, 3)
        qw, qx, qy, qz = _floats(q_WB, 4)
        isf = math.isfinite
        if not (isf(t_s) and isf(p[0]) and isf(p[1]) and isf(p[2]) and isf(qw) and isf(qx)
                and isf(qy) and isf(qz)):
            c.rejected_nonfinite += 1
            return False
        nq = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        if not 0.5 < nq < 1.5:
            c.rejected_invalid += 1
            return False
        if t_s <= self.t_mocap_s:
            c.rejected_out_of_order += 1
            return False
        R = quat_to_R_rows(qw / nq, qx / nq, qy / nq, qz / nq)
        if self._n_pose > 0:
            dt = t_s - self.t_mocap_s
            p0 = self._p
            if math.dist(p, p0) > self.max_speed_m_s * dt + self.jump_margin_m:
                c.rejected_jump += 1
                return False
            # the angle between the two attitudes: trace(R0^T R) = sum of R0_ij R_ij
            R0 = self._R
            tr = (R0[0] * R[0] + R0[1] * R[1] + R0[2] * R[2] + R0[3] * R[3] + R0[4] * R[4]
                  + R0[5] * R[5] + R0[6] * R[6] + R0[7] * R[7] + R0[8] * R[8])
            dth = math.acos(max(-1.0, min(1.0, (tr - 1.0) / 2.0)))
            if dth > self.max_rate_rad_s * dt + self.jump_margin_rad:
                c.rejected_jump += 1
                return False
            v = self._vfilt.step_floats([(p[0] - p0[0]) / dt, (p[1] - p0[1]) / dt,
                                         (p[2] - p0[2]) / dt])
            self._v = v
            self.v_W[:] = v
        self._p = p
        self._R = R
        self.p_W[:] = p
        self.R_WB.flat = R
        self.t_mocap_s = t_s
        self._n_pose += 1
        c.accepted += 1
        return True

    def seed(self, t_s: float, p_W, v_W, R_WB) -> None:
        """Start from a known state (simulation on the trajectory, or a tested hover)."""
        self.p_W[:] = p_W
        self.v_W[:] = v_W
        self.R_WB[:] = R_WB
        self._p = self.p_W.tolist()
        self._v = self.v_W.tolist()
        self._R = self.R_WB.ravel().tolist()
        self.t_mocap_s = t_s
        self._n_pose = 1
        self._vfilt.reset(np.asarray(v_W, dtype=float))

    # -- output --------------------------------------------------------------------------
    def mocap_age_s(self, t_s: float) -> float:
        return t_s - self.t_mocap_s

    def fill(self, t_s: float, x: ControllerInput) -> None:
        """The estimate at time t_s into x (p, v, R, omega): p extrapolated with v, R
        propagated with omega_B over the time since the pose, R_WB exp([omega_B dt]x)."""
        dt = max(0.0, t_s - self.t_mocap_s) if self._n_pose else 0.0
        (px, py, pz), (vx, vy, vz) = self._p, self._v
        x.p_W[:] = (px + vx * dt, py + vy * dt, pz + vz * dt)
        x.v_W[:] = self._v
        if dt > 0.0:
            wx, wy, wz = self._w
            x.R_WB.flat = mul33_rows(self._R, exp_so3_rows(wx * dt, wy * dt, wz * dt))
        else:
            x.R_WB.flat = self._R
        x.omega_B[:] = self._w


def _floats(v, n: int) -> list[float]:
    if isinstance(v, np.ndarray):
        f = v.tolist()
    else:
        f = [float(e) for e in v]
    if len(f) != n:
        raise ValueError(f"expected {n} values, got {len(f)}")
    return f
