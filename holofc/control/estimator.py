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
from holofc.model.so3 import exp_so3, quat_to_R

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
        self.p_W = np.zeros(3)
        self.v_W = np.zeros(3)
        self.R_WB = np.eye(3)
        self.omega_B = np.zeros(3)
        self._n_pose = 0
        self._vfilt.reset(0.0)

    # -- inputs --------------------------------------------------------------------------
    def on_gyro(self, t_s: float, omega_B) -> None:
        self.omega_B[:] = omega_B
        self.t_gyro_s = t_s

    def on_mocap(self, t_s: float, p_W, q_WB, valid: bool = True) -> bool:
        """Feed one pose (q_WB = w, x, y, z); returns whether it was accepted."""
        c = self.counters
        if not valid:
            c.rejected_invalid += 1
            return False
        p = [float(v) for v in p_W]
        q = [float(v) for v in q_WB]
        if not (math.isfinite(t_s) and all(map(math.isfinite, p)) and all(map(math.isfinite, q))):
            c.rejected_nonfinite += 1
            return False
        nq = math.sqrt(sum(v * v for v in q))
        if not 0.5 < nq < 1.5:
            c.rejected_invalid += 1
            return False
        if t_s <= self.t_mocap_s:
            c.rejected_out_of_order += 1
            return False
        R = quat_to_R(q)
        if self._n_pose > 0:
            dt = t_s - self.t_mocap_s
            dp = math.dist(p, self.p_W)
            if dp > self.max_speed_m_s * dt + self.jump_margin_m:
                c.rejected_jump += 1
                return False
            cos_th = (float(np.trace(self.R_WB.T @ R)) - 1.0) / 2.0
            dth = math.acos(max(-1.0, min(1.0, cos_th)))
            if dth > self.max_rate_rad_s * dt + self.jump_margin_rad:
                c.rejected_jump += 1
                return False
            v_raw = [(p[i] - self.p_W[i]) / dt for i in range(3)]
            self.v_W[:] = self._vfilt.step_floats(v_raw)
        self.p_W[:] = p
        self.R_WB[:] = R
        self.t_mocap_s = t_s
        self._n_pose += 1
        c.accepted += 1
        return True

    def seed(self, t_s: float, p_W, v_W, R_WB) -> None:
        """Start from a known state (simulation on the trajectory, or a tested hover)."""
        self.p_W[:] = p_W
        self.v_W[:] = v_W
        self.R_WB[:] = R_WB
        self.t_mocap_s = t_s
        self._n_pose = 1
        self._vfilt.reset(np.asarray(v_W, dtype=float))

    # -- output --------------------------------------------------------------------------
    def mocap_age_s(self, t_s: float) -> float:
        return t_s - self.t_mocap_s

    def fill(self, t_s: float, x: ControllerInput) -> None:
        """The estimate at time t_s into x (p, v, R, omega)."""
        dt = max(0.0, t_s - self.t_mocap_s) if self._n_pose else 0.0
        # floats, not numpy expressions: this runs every tick (~1 us per numpy call)
        (px, py, pz), (vx, vy, vz) = self.p_W.tolist(), self.v_W.tolist()
        x.p_W[:] = (px + vx * dt, py + vy * dt, pz + vz * dt)
        x.v_W[:] = self.v_W
        if dt > 0.0:
            wx, wy, wz = self.omega_B.tolist()
            np.matmul(self.R_WB, exp_so3((wx * dt, wy * dt, wz * dt)), out=x.R_WB)
        else:
            x.R_WB[:] = self.R_WB
        x.omega_B[:] = self.omega_B
