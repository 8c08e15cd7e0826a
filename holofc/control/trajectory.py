"""Reference trajectories with exact derivatives (p_d to the third, omega_d to the second).

Attitude references are R_d(t) = R_0 exp(theta(t) k) about a fixed unit axis k, so
omega_d = k theta_dot, omega_d_dot = k theta_ddot, omega_d_ddot = k theta_dddot
(omega_d = [R_d^T R_d_dot]_v, desired frame). Angle profiles give theta and three
derivatives analytically.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from holofc.control.tracking import Reference
from holofc.model.so3 import exp_so3

__all__ = ["step7", "step7_integral", "SmoothStep", "JerkLimitedMove", "Sinusoid", "Constant",
           "FixedPoint", "EightShape",
           "Trajectory", "hover_at_attitude", "rotate_on_spot", "rotate_sinusoid", "eight_shape",
           "axis_angle"]

_ZERO3 = (0.0, 0.0, 0.0)


# ---- scalar profiles: value(t) -> (x, x_d, x_dd, x_ddd) ---------------------------------
def step7(u: float) -> tuple[float, float, float, float]:
    """The 7th-order rest-to-rest step on [0, 1] (35u^4 - 84u^5 + 70u^6 - 20u^7), whose
    first three derivatives vanish at both ends, and those derivatives (w.r.t. u)."""
    if u <= 0.0:
        return 0.0, 0.0, 0.0, 0.0
    if u >= 1.0:
        return 1.0, 0.0, 0.0, 0.0
    u2, u3, u4 = u * u, u ** 3, u ** 4
    return (35 * u4 - 84 * u4 * u + 70 * u4 * u2 - 20 * u4 * u3,
            140 * u3 - 420 * u4 + 420 * u4 * u - 140 * u4 * u2,
            420 * u2 - 1680 * u3 + 2100 * u4 - 840 * u4 * u,
            840 * u - 5040 * u2 + 8400 * u3 - 4200 * u4)


def step7_integral(u: float) -> float:
    """Integral of step7 from 0 to u (u clipped to [0, 1])."""
    u = min(max(u, 0.0), 1.0)
    return 7 * u ** 5 - 14 * u ** 6 + 10 * u ** 7 - 2.5 * u ** 8

@dataclass(frozen=True)
class Constant:
    value: float = 0.0

    def __call__(self, t: float) -> tuple[float, float, float, float]:
        return self.value, 0.0, 0.0, 0.0


@dataclass(frozen=True)
class SmoothStep:
    """0 -> total over [t0, t0 + duration] with the 7th-order polynomial whose first
    three derivatives vanish at both ends (so omega_d_ddot is continuous)."""

    total: float
    t0: float
    duration: float

    def __call__(self, t: float) -> tuple[float, float, float, float]:
        T = self.duration
        x, xd, xdd, xddd = step7((t - self.t0) / T)
        A = self.total
        return A * x, A * xd / T, A * xdd / T ** 2, A * xddd / T ** 3


@dataclass(frozen=True)
class JerkLimitedMove:
    """0 -> total with speed up to v_max and acceleration up to a_max (Sect. V-A1:
    0.49 rad/s, 0.16 rad/s^2). Acceleration and deceleration are sin^2 pulses of
    length T_a = 2 v_max / a_max (continuous jerk), with a cruise in between; if the
    move is too short for v_max, the pulses are shortened to keep a_max."""

    total: float
    v_max: float
    a_max: float
    t0: float = 0.0

    @property
    def _shape(self) -> tuple[float, float, float, float]:
        sgn = 1.0 if self.total >= 0 else -1.0
        dist = abs(self.total)
        Ta = 2.0 * self.v_max / self.a_max
        d_acc = self.v_max * Ta / 2.0          # distance covered by one pulse
        if 2 * d_acc <= dist:
            return sgn, Ta, (dist - 2 * d_acc) / self.v_max, self.a_max
        # no cruise: pulse length T with a_max, reaching v = a_max T / 2 and covering a T^2/4
        Ta = math.sqrt(2.0 * dist / self.a_max)
        return sgn, Ta, 0.0, self.a_max

    @property
    def duration(self) -> float:
        _, Ta, Tc, _ = self._shape
        return 2 * Ta + Tc

    def __call__(self, t: float) -> tuple[float, float, float, float]:
        sgn, Ta, Tc, a = self._shape
        tau = t - self.t0
        if tau <= 0:
            return 0.0, 0.0, 0.0, 0.0
        w = math.pi / Ta
        v_top = a * Ta / 2.0
        d_pulse = v_top * Ta / 2.0

        def pulse(u: float) -> tuple[float, float, float, float]:
            # acceleration a sin^2(w u) on [0, Ta], integrated from rest at 0
            acc = a * math.sin(w * u) ** 2
            jerk = a * w * math.sin(2 * w * u)
            vel = a * (u / 2.0 - math.sin(2 * w * u) / (4 * w))
            pos = a * (u * u / 4.0 + (math.cos(2 * w * u) - 1.0) / (8 * w * w))
            return pos, vel, acc, jerk

        if tau < Ta:
            x, v, ac, j = pulse(tau)
        elif tau < Ta + Tc:
            x, v, ac, j = d_pulse + v_top * (tau - Ta), v_top, 0.0, 0.0
        elif tau < 2 * Ta + Tc:
            u = tau - Ta - Tc
            px, pv, pa, pj = pulse(u)
            x = d_pulse + v_top * Tc + v_top * u - px
            v, ac, j = v_top - pv, -pa, -pj
        else:
            x, v, ac, j = 2 * d_pulse + v_top * Tc, 0.0, 0.0, 0.0
        return sgn * x, sgn * v, sgn * ac, sgn * j


@dataclass(frozen=True)
class Sinusoid:
    """A sin(Omega (t - t0)) for t >= t0 (0 before)."""

    amplitude: float
    omega_rad_s: float
    t0: float = 0.0

    def __call__(self, t: float) -> tuple[float, float, float, float]:
        tau = t - self.t0
        if tau < 0:
            return 0.0, 0.0, 0.0, 0.0
        A, W = self.amplitude, self.omega_rad_s
        s, c = math.sin(W * tau), math.cos(W * tau)
        return A * s, A * W * c, -A * W * W * s, -A * W ** 3 * c


# ---- position paths ----------------------------------------------------------------------
@dataclass(frozen=True)
class FixedPoint:
    p_W: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def values(self, t: float) -> tuple:
        """p, v, a, j at t as float triples."""
        p = self.p_W
        return (float(p[0]), float(p[1]), float(p[2])), _ZERO3, _ZERO3, _ZERO3

    def fill(self, t: float, ref: Reference) -> None:
        _fill_path(self.values(t), ref)


@dataclass(frozen=True)
class EightShape:
    """(29): p_d = [0.5 sin(0.135 t), 0.7 sin(0.27 t), 1] m; 1.0 m x 1.4 m at z = 1 m."""

    ax_m: float = 0.5
    ay_m: float = 0.7
    wx_rad_s: float = 0.135
    wy_rad_s: float = 0.27
    z_m: float = 1.0

    def values(self, t: float) -> tuple:
        """p, v, a, j at t as float triples."""
        a, b, wx, wy = self.ax_m, self.ay_m, self.wx_rad_s, self.wy_rad_s
        sx, cx = math.sin(wx * t), math.cos(wx * t)
        sy, cy = math.sin(wy * t), math.cos(wy * t)
        return ((a * sx, b * sy, self.z_m), (a * wx * cx, b * wy * cy, 0.0),
                (-a * wx * wx * sx, -b * wy * wy * sy, 0.0),
                (-a * wx ** 3 * cx, -b * wy ** 3 * cy, 0.0))

    def fill(self, t: float, ref: Reference) -> None:
        _fill_path(self.values(t), ref)


def _fill_path(pvaj: tuple, ref: Reference) -> None:
    ref.p_W[:], ref.v_W[:], ref.a_W[:], ref.j_W[:] = pvaj


# ---- trajectory = position path + attitude profile ---------------------------------------
class Trajectory:
    """p_d(t) from a path, R_d(t) = R_0 exp(theta(t) k)."""

    def __init__(self, path, angle, axis=(0.0, 1.0, 0.0), R0=None, name: str = "",
                 duration_s: float = 30.0):
        self.path = path
        self.angle = angle
        k = np.asarray(axis, dtype=float)
        nk = float(np.linalg.norm(k))
        self.axis = k / nk if nk > 0 else np.array([0.0, 1.0, 0.0])
        self.R0 = np.eye(3) if R0 is None else np.asarray(R0, dtype=float)
        self.name = name
        self.duration_s = duration_s
        kx, ky, kz = self.axis
        K = np.array([[0.0, -kz, ky], [kz, 0.0, -kx], [-ky, kx, 0.0]])
        # R_d = R0 exp(th K) = R0 + sin(th) R0 K + (1 - cos(th)) R0 K^2 (Rodrigues)
        self._R0K = self.R0 @ K
        self._R0K2 = self.R0 @ K @ K
        # row-major floats for sample(), which runs every tick (numpy ~1 us a call)
        self._rows = tuple(zip(self.R0.ravel().tolist(), self._R0K.ravel().tolist(),
                               self._R0K2.ravel().tolist(), strict=True))
        self._axis_l = self.axis.tolist()

    def values(self, t: float) -> tuple:
        """(p, v, a, j, R_WD row-major, omega_D, omega_dot_D, omega_ddot_D) at t, floats:
        what sample() writes into a Reference (the daemon's mission reads them as they
        are, every tick)."""
        p, v, a, j = self.path.values(t)
        th, thd, thdd, thddd = self.angle(t)
        s, c1 = math.sin(th), 1.0 - math.cos(th)
        kx, ky, kz = self._axis_l
        return (p, v, a, j, [rk * s + r0 + c1 * rk2 for r0, rk, rk2 in self._rows],
                (kx * thd, ky * thd, kz * thd), (kx * thdd, ky * thdd, kz * thdd),
                (kx * thddd, ky * thddd, kz * thddd))

    def sample(self, t: float, ref: Reference | None = None) -> Reference:
        ref = ref if ref is not None else Reference()
        (ref.p_W[:], ref.v_W[:], ref.a_W[:], ref.j_W[:], ref.R_WD.reshape(-1)[:], ref.omega_D[:],
         ref.omega_dot_D[:], ref.omega_ddot_D[:]) = self.values(t)
        return ref


def axis_angle(R: np.ndarray) -> tuple[np.ndarray, float]:
    """Unit axis and angle in [0, pi] of a rotation matrix (log map)."""
    c = max(-1.0, min(1.0, (np.trace(R) - 1.0) / 2.0))
    th = math.acos(c)
    if th < 1e-9:
        return np.array([0.0, 0.0, 1.0]), 0.0
    if math.pi - th < 1e-6:
        # R = 2 k k^T - I near pi
        B = (R + np.eye(3)) / 2.0
        k = np.sqrt(np.maximum(np.diag(B), 0.0))
        i = int(np.argmax(k))
        k = B[:, i] / k[i]
        return k / np.linalg.norm(k), th
    k = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) / (2 * math.sin(th))
    return k, th


# ---- the paper's scenarios -----------------------------------------------------------------
def hover_at_attitude(R_target: np.ndarray, p_W=(0.0, 0.0, 0.0), t0_s: float = 1.0,
                      ramp_s: float = 4.0, duration_s: float = 20.0) -> Trajectory:
    """Level hover, then a smooth 7th-order move to R_target in ramp_s, then held."""
    k, th = axis_angle(np.asarray(R_target, dtype=float))
    assert np.allclose(exp_so3(k * th), R_target, atol=1e-6), "attitude log map failed"
    return Trajectory(FixedPoint(tuple(p_W)), SmoothStep(th, t0_s, ramp_s), axis=k,
                      name="hover", duration_s=duration_s)


def rotate_on_spot(t0_s: float = 2.0, total_rad: float = math.pi, v_max: float = 0.49,
                   a_max: float = 0.16, axis=(0.0, 1.0, 0.0),
                   duration_s: float = 30.0) -> Trajectory:
    """Sect. V-A1: a pi rotation on the spot about Y_B (the text's axis; PAPER_NOTES 6),
    max speed 0.49 rad/s and acceleration 0.16 rad/s^2."""
    return Trajectory(FixedPoint(), JerkLimitedMove(total_rad, v_max, a_max, t0_s), axis=axis,
                      name="rotate", duration_s=duration_s)


def rotate_sinusoid(amplitude_rad: float = 0.436, rate_max_rad_s: float = 0.07,
                    duration_s: float = 60.0) -> Trajectory:
    """Sect. V-B1: R_d = R_Y(theta(t)), theta sinusoidal, 0.436 rad and 0.07 rad/s."""
    return Trajectory(FixedPoint(), Sinusoid(amplitude_rad, rate_max_rad_s / amplitude_rad),
                      axis=(0.0, 1.0, 0.0), name="rotate", duration_s=duration_s)


def eight_shape(pitch_amplitude_rad: float = 0.17, pitch_rate_max_rad_s: float = 0.05,
                duration_s: float = 2 * math.pi / 0.135) -> Trajectory:
    """Sect. V-A2: the eight-shape (29) with a pitch sinusoid of 0.17 rad, 0.05 rad/s
    (then 0.0147 rad/s^2: the paper states 0.02). One lap is 2 pi / 0.135 = 46.5 s."""
    return Trajectory(EightShape(), Sinusoid(pitch_amplitude_rad,
                                             pitch_rate_max_rad_s / pitch_amplitude_rad),
                      axis=(0.0, 1.0, 0.0), name="eight", duration_s=duration_s)
