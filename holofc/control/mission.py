"""A flight as the daemon flies it: take off, fly a scenario of the paper, come back, land.

The paper's runs start in hover on the trajectory; a real flight starts on the ground.
A Mission strings segments together so that p_d and R_d stay C^3 across the joins:

  idle on the ground -> take-off (7th-order step in z) -> settle -> scenario (time-warped:
  its clock ramps from 0 to 1 and back, so the eight-shape starts and ends at rest)
  -> return to the hover point, level -> land -> idle.

Time warp t -> tau(t) with tau_dot a smooth step; by the chain rule
  p_d = P(tau), p_d' = P' tau', p_d'' = P'' tau'^2 + P' tau'', p_d''' = P''' tau'^3
  + 3 P'' tau' tau'' + P' tau''' and likewise for omega_d (omega_D(tau) tau' ...).
Pure: sample(t, ref) with t the mission time in seconds; no clock.

With holofc._native built, a Mission whose segments are all _Move, _Warped or AsIs over
an EightShape / FixedPoint path and a Sinusoid / SmoothStep / Constant angle (the
daemon's missions) samples in one compiled call, holofc._native.Mission: these fill
methods and Trajectory.values transcribed in their float order; the Python below stays
the definition and the fallback (tests/test_native_stack.py pins the two together).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from holofc import native as _native_sel
from holofc.control.tracking import Reference
from holofc.control.trajectory import (
    Constant,
    EightShape,
    FixedPoint,
    Sinusoid,
    SmoothStep,
    Trajectory,
    axis_angle,
    eight_shape,
    hover_at_attitude,
    rotate_sinusoid,
    step7,
    step7_integral,
)
from holofc.slotstate import CompiledSlotted

__all__ = ["Mission", "AsIs", "mission_for", "move_time_s", "MISSION_SCENARIOS",
           "mission_for_trajectory", "trajectory_flight", "TRAJECTORY_PHASE"]

MISSION_SCENARIOS = ("hover", "rotate", "eight")
#: the phase name of a trajectory file's segment (holofc.control.trajfile)
TRAJECTORY_PHASE = "trajectory"


@dataclass
class _Move:
    """From (p0, R0) to (p1, R1) at rest at both ends, over duration_s."""

    p0: np.ndarray
    p1: np.ndarray
    R0: np.ndarray
    R1: np.ndarray
    duration_s: float

    def __post_init__(self) -> None:
        self._k, self._th = axis_angle(self.R0.T @ self.R1)
        k = self._k
        K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
        # R_d(a) = R0 exp(a K) = R0 + sin(a) R0 K + (1 - cos(a)) R0 K^2 (Rodrigues)
        self._R0K, self._R0K2 = self.R0 @ K, self.R0 @ K @ K
        # the 500 Hz path works on floats (numpy costs ~1 us a call on 3-vectors)
        self._p0, self._d = self.p0.tolist(), (self.p1 - self.p0).tolist()
        self._kth = (k * self._th).tolist()
        self._still = self._th == 0.0

    def _native_spec(self) -> tuple:
        """(kind, consts) of holofc._native.Mission: T, p0, d, still, th, k th, R0, R0 K,
        R0 K^2."""
        rows = [float(v) for M in (self.R0, self._R0K, self._R0K2)
                for v in np.asarray(M, dtype=float).ravel()]
        return 0, (float(self.duration_s), *self._p0, *self._d, float(self._still),
                   float(self._th), *self._kth, *rows)

    def fill(self, t: float, ref: Reference) -> None:
        T = self.duration_s
        s, sd, sdd, sddd = step7(t / T) if T > 0 else (1.0, 0.0, 0.0, 0.0)
        (p0x, p0y, p0z), (dx, dy, dz) = self._p0, self._d
        iT = 1.0 / T if T > 0 else 0.0
        v, a, j = sd * iT, sdd * iT * iT, sddd * iT * iT * iT
        ref.p_W[:] = (p0x + dx * s, p0y + dy * s, p0z + dz * s)
        ref.v_W[:] = (dx * v, dy * v, dz * v)
        ref.a_W[:] = (dx * a, dy * a, dz * a)
        ref.j_W[:] = (dx * j, dy * j, dz * j)
        if self._still:
            ref.R_WD[:] = self.R0
            ref.omega_D[:] = ref.omega_dot_D[:] = ref.omega_ddot_D[:] = 0.0
            return
        ang = self._th * s
        R = ref.R_WD
        np.multiply(self._R0K, math.sin(ang), out=R)
        R += self.R0
        R += (1.0 - math.cos(ang)) * self._R0K2
        kx, ky, kz = self._kth
        ref.omega_D[:] = (kx * v, ky * v, kz * v)
        ref.omega_dot_D[:] = (kx * a, ky * a, kz * a)
        ref.omega_ddot_D[:] = (kx * j, ky * j, kz * j)


class _Warped:
    """A scenario trajectory shifted by offset_W and run on the warped clock tau(t)."""

    def __init__(self, traj: Trajectory, offset_W: np.ndarray, ramp_s: float):
        self.traj = traj
        self.offset_W = offset_W
        self._offset_l = np.asarray(offset_W, dtype=float).tolist()
        self.ramp_s = ramp_s
        # full speed in the middle; the two ramps together lose one ramp of scenario time
        self.duration_s = traj.duration_s + ramp_s

    def _native_spec(self) -> tuple | None:
        tr = _trajectory_spec(self.traj)
        if tr is None:
            return None
        return 1, (float(self.duration_s), float(self.ramp_s), *self._offset_l, *tr)

    def tau(self, t: float) -> tuple[float, float, float, float]:
        Tr, T = self.ramp_s, self.duration_s
        if t <= 0.0:
            return 0.0, 0.0, 0.0, 0.0
        if t >= T:
            return T - Tr, 0.0, 0.0, 0.0
        if t < Tr:
            s, sd, sdd, _ = step7(t / Tr)
            return Tr * step7_integral(t / Tr), s, sd / Tr, sdd / Tr ** 2
        if t <= T - Tr:
            return Tr / 2 + (t - Tr), 1.0, 0.0, 0.0
        u = (T - t) / Tr
        s, sd, sdd, _ = step7(u)
        return (T - Tr) - Tr * step7_integral(u), s, -sd / Tr, sdd / Tr ** 2

    def fill(self, t: float, ref: Reference) -> None:
        tau, td, tdd, tddd = self.tau(t)
        (px, py, pz), (vx, vy, vz), (ax, ay, az), (jx, jy, jz), R_WD, (wx, wy, wz), \
            (dx, dy, dz), (ex, ey, ez) = self.traj.values(tau)
        # chain rule (module docstring) on floats: 3-vectors cost numpy ~1 us a call
        td2, td3, c3 = td * td, td * td * td, 3.0 * td * tdd
        ox, oy, oz = self._offset_l
        ref.p_W[:] = (px + ox, py + oy, pz + oz)
        ref.v_W[:] = (vx * td, vy * td, vz * td)
        ref.a_W[:] = (ax * td2 + vx * tdd, ay * td2 + vy * tdd, az * td2 + vz * tdd)
        ref.j_W[:] = (jx * td3 + c3 * ax + vx * tddd, jy * td3 + c3 * ay + vy * tddd,
                      jz * td3 + c3 * az + vz * tddd)
        ref.R_WD.flat = R_WD  # type: ignore[misc]  # numpy's flat setter
        ref.omega_D[:] = (wx * td, wy * td, wz * td)
        ref.omega_dot_D[:] = (dx * td2 + wx * tdd, dy * td2 + wy * tdd, dz * td2 + wz * tdd)
        ref.omega_ddot_D[:] = (ex * td3 + c3 * dx + wx * tddd, ey * td3 + c3 * dy + wy * tddd,
                               ez * td3 + c3 * dz + wz * tddd)


class AsIs:
    """A trajectory as one mission segment, on its own clock (the paper's runs)."""

    def __init__(self, traj: Trajectory):
        self.traj = traj
        self.duration_s = traj.duration_s

    def _native_spec(self) -> tuple | None:
        tr = _trajectory_spec(self.traj)
        if tr is None:
            return None
        return 2, (float(self.duration_s), 0.0, 0.0, 0.0, 0.0, *tr)

    def fill(self, t: float, ref: Reference) -> None:
        self.traj.sample(t, ref)


def _trajectory_spec(traj) -> list[float] | None:
    """The consts of a Trajectory holofc._native.Mission computes (path kind and 5
    values, angle kind and 3, R0 / R0 K / R0 K^2 per entry, the axis), or None."""
    if type(traj) is not Trajectory:
        return None
    path, ang = traj.path, traj.angle
    if type(path) is EightShape:
        pc = [0.0, path.ax_m, path.ay_m, path.wx_rad_s, path.wy_rad_s, path.z_m]
    elif type(path) is FixedPoint:
        pc = [1.0, *(float(v) for v in path.p_W), 0.0, 0.0]
    else:
        return None
    if type(ang) is Sinusoid:
        ac = [0.0, ang.amplitude, ang.omega_rad_s, ang.t0]
    elif type(ang) is SmoothStep:
        ac = [1.0, ang.total, ang.t0, ang.duration]
    elif type(ang) is Constant:
        ac = [2.0, ang.value, 0.0, 0.0]
    else:
        return None
    return [float(v) for v in pc + ac] + [v for row in traj._rows for v in row] + \
        list(traj._axis_l)



class Segment(Protocol):
    """What a mission segment is to the mission: its length and its reference at a time."""

    duration_s: float

    def fill(self, t_s: float, ref: Reference) -> None: ...

class Mission(CompiledSlotted):
    """Segments back to back; sample(t) fills the reference and names the phase."""

    __slots__ = ("segments", "starts", "duration_s", "_c", "__dict__")

    def __init__(self, segments: list[tuple[str, Segment]]):
        self.segments = segments
        self.starts = []
        t = 0.0
        for _, seg in segments:
            self.starts.append(t)
            t += seg.duration_s
        self.duration_s = t
        self._c = self._make_native()

    def _make_native(self):
        """holofc._native.Mission over these segments, or None (one has no compiled form)."""
        nat = _native_sel.native
        if nat is None:
            return None
        specs = []
        for name, seg in self.segments:
            spec = getattr(seg, "_native_spec", None)
            spec = spec() if spec is not None else None
            if spec is None:
                return None
            specs.append((name, *spec))
        return nat.Mission(specs, [float(t) for t in self.starts])

    def phase(self, t: float) -> str:
        for (name, _), t0 in zip(reversed(self.segments), reversed(self.starts), strict=True):
            if t >= t0:
                return name
        return self.segments[0][0]

    def sample(self, t: float, ref: Reference) -> str:
        c = self._c
        if c is not None:  # one compiled call, the same computation as below
            return c.sample(t, ref)
        i = len(self.segments) - 1
        while i > 0 and t < self.starts[i]:
            i -= 1
        name, seg = self.segments[i]
        seg.fill(min(t - self.starts[i], seg.duration_s), ref)
        return name


#: the joining moves' limits (take-off, return, landing): a shorter segment is stretched
#: so that its 7th-order step stays inside them (peak speed 35/16 d/T, acceleration
#: 7.51 d/T^2; rotation likewise); a config's short ramp_s must not make the return from
#: the eight's end 0.8 m in 1 s (1.7 m/s, 5.7 m/s^2: saturated, then lost, in lockstep)
MOVE_SPEED_MAX_M_S = 1.0
MOVE_ACCEL_MAX_M_S2 = 2.0
MOVE_RATE_MAX_RAD_S = 1.0
MOVE_ANG_ACCEL_MAX_RAD_S2 = 2.0
_STEP7_PEAK_V = 35.0 / 16.0
_STEP7_PEAK_A = 7.5132


def move_time_s(distance_m: float, angle_rad: float, at_least_s: float) -> float:
    """The shortest duration >= at_least_s of a rest-to-rest 7th-order move within the
    MOVE_* limits."""
    d, a = abs(distance_m), abs(angle_rad)
    return max(at_least_s,
               _STEP7_PEAK_V * d / MOVE_SPEED_MAX_M_S,
               math.sqrt(_STEP7_PEAK_A * d / MOVE_ACCEL_MAX_M_S2),
               _STEP7_PEAK_V * a / MOVE_RATE_MAX_RAD_S,
               math.sqrt(_STEP7_PEAK_A * a / MOVE_ANG_ACCEL_MAX_RAD_S2))


def mission_for(scenario: str, start_p_W, height_m: float = 1.0, idle_s: float = 2.0,
                takeoff_s: float = 4.0, settle_s: float = 2.0, ramp_s: float = 4.0,
                duration_s: float | None = None, attitude: np.ndarray | None = None,
                land_s: float = 4.0) -> Mission:
    """The mission that flies one of the paper's scenarios from start_p_W (on the ground)."""
    if scenario not in MISSION_SCENARIOS:
        raise ValueError(f"scenario {scenario!r}: must be one of {', '.join(MISSION_SCENARIOS)}")
    p0 = np.array(start_p_W, dtype=float)
    hover = p0 + np.array([0.0, 0.0, height_m])
    eye = np.eye(3)
    if scenario == "eight":
        traj = eight_shape()
    elif scenario == "rotate":
        traj = rotate_sinusoid()
    else:
        traj = hover_at_attitude(eye if attitude is None else attitude, duration_s=20.0)
    if duration_s is not None:
        traj.duration_s = duration_s
    # The warp's two ramps each take half a ramp of scenario time, so they overlap when
    # the scenario is shorter than a ramp: the speed factor jumped from 1 to ~0 there
    # (`demo --lockstep --scenario eight --duration 0.5`: saturated, flipped, lost). A
    # shorter scenario gets ramps as long as itself, but never so short that the ramp's
    # acceleration (the scenario's speed at its ends times the step's peak slope over
    # the ramp) passes the joining moves' limits; below that the scenario is lengthened.
    a, b = traj.sample(0.0), traj.sample(traj.duration_s)
    v_end = max(float(np.linalg.norm(a.v_W)), float(np.linalg.norm(b.v_W)))
    w_end = max(float(np.linalg.norm(a.omega_D)), float(np.linalg.norm(b.omega_D)))
    ramp_min_s = max(_STEP7_PEAK_V * v_end / MOVE_ACCEL_MAX_M_S2,
                     _STEP7_PEAK_V * w_end / MOVE_ANG_ACCEL_MAX_RAD_S2)
    traj.duration_s = max(traj.duration_s, min(ramp_s, ramp_min_s))
    offset = hover - traj.sample(0.0).p_W
    scn = _Warped(traj, offset, min(ramp_s, traj.duration_s))
    end = Reference()
    scn.fill(scn.duration_s, end)
    return _around(p0, hover, height_m, [(scenario, scn)], end, idle_s, takeoff_s, settle_s,
                   ramp_s, land_s)


def _around(p0, hover, height_m: float, middle: list, end, idle_s: float, takeoff_s: float,
            settle_s: float, ramp_s: float, land_s: float) -> Mission:
    """A flight from p0 on the ground: idle, take off to hover (height_m above p0),
    settle, the middle segments (ending at the reference `end`), return level to hover,
    land, landed."""
    eye = np.eye(3)
    back = float(np.linalg.norm(hover - end.p_W))
    back_rad = axis_angle(end.R_WD.T)[1]
    return Mission([
        ("idle", _Move(p0, p0, eye, eye, idle_s)),
        ("takeoff", _Move(p0, hover, eye, eye, move_time_s(height_m, 0.0, takeoff_s))),
        ("settle", _Move(hover, hover, eye, eye, settle_s)),
        *middle,
        ("return", _Move(end.p_W.copy(), hover, end.R_WD.copy(), eye,
                         move_time_s(back, back_rad, ramp_s))),
        ("land", _Move(hover, p0, eye, eye, move_time_s(height_m, 0.0, land_s))),
        ("landed", _Move(p0, p0, eye, eye, 1.0)),
    ])


def _approach(traj, hover_p_W, ramp_s: float) -> list[tuple[str, Segment]]:
    """The move from level hover at hover_p_W to the trajectory's first pose (none when
    it starts there), within the MOVE_* limits."""
    first = traj.sample(0.0)
    hover = np.asarray(hover_p_W, dtype=float)
    d = float(np.linalg.norm(first.p_W - hover))
    ang = axis_angle(first.R_WD)[1]
    if d < 1e-6 and ang < 1e-6:
        return []
    return [("approach", _Move(hover, first.p_W.copy(), np.eye(3), first.R_WD.copy(),
                               move_time_s(d, ang, ramp_s)))]


def trajectory_flight(traj, hover_p_W, ramp_s: float = 4.0) -> Mission:
    """The part of a trajectory flight the feasibility check evaluates: from level hover
    at hover_p_W, the approach to the first pose, then the trajectory itself."""
    return Mission([*_approach(traj, hover_p_W, ramp_s), (TRAJECTORY_PHASE, AsIs(traj))])


def mission_for_trajectory(traj, start_p_W, height_m: float = 1.0, idle_s: float = 2.0,
                           takeoff_s: float = 4.0, settle_s: float = 2.0,
                           ramp_s: float = 4.0, land_s: float = 4.0) -> Mission:
    """A flight of a trajectory file (world coordinates, at rest at both ends): take off
    to height_m above start_p_W, settle, approach its first pose, fly it as it is
    (TRAJECTORY_PHASE), return level to the hover point, land."""
    p0 = np.array(start_p_W, dtype=float)
    hover = p0 + np.array([0.0, 0.0, height_m])
    middle = [*_approach(traj, hover, ramp_s), (TRAJECTORY_PHASE, AsIs(traj))]
    return _around(p0, hover, height_m, middle, traj.sample(traj.duration_s), idle_s,
                   takeoff_s, settle_s, ramp_s, land_s)


def scenario_waypoints(traj, ramp_s: float = 4.0, dt_s: float = 0.1):
    """A scenario as the daemon's mission flies it (on the warped clock, at rest at both
    ends, starting at its own p(0)) sampled every dt_s: (t, p_W, rpy) for a trajectory
    file (holofc/data/trajectories/eight_builtin.csv is eight_shape() so)."""
    from holofc.model.so3 import rpy_from_R
    seg = _Warped(traj, np.zeros(3), min(ramp_s, traj.duration_s))
    n = int(round(seg.duration_s / dt_s))
    t = np.arange(n + 1) * dt_s
    t[-1] = seg.duration_s
    ref = Reference()
    p, rpy = np.zeros((n + 1, 3)), np.zeros((n + 1, 3))
    for i, ti in enumerate(t):
        seg.fill(float(ti), ref)
        p[i] = ref.p_W
        rpy[i] = rpy_from_R(ref.R_WD)
    return t, p, rpy
