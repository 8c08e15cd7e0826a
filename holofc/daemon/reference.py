"""Landing references that start where the vehicle (or its reference) is, for the loop.

A 7th-order Hermite move per axis joins the start's position, velocity, acceleration
and jerk to a rest at the end, so a landing that cuts a scenario short keeps p_d C^3
(what the controller's (18) needs: p_d up to its third derivative). Attitude moves
from R0 to R1 along the geodesic with a 7th-order step (omega_d with two derivatives
for (20)); its start rate is not matched (the scenarios that get cut short fly level).

Plans are holofc.control.mission.Mission objects: sample(t, ref) -> phase name.
Pure: no clock.
"""

from __future__ import annotations

import math

import numpy as np

from holofc.control.mission import Mission, Segment, move_time_s
from holofc.control.tracking import Reference
from holofc.control.trajectory import axis_angle, step7
from holofc.model.so3 import rot_z

__all__ = ["HermiteMove", "Hold", "land_in_place", "return_and_land", "descent_time_s",
           "PEAK_SPEED_FACTOR", "brake_time_s", "LEVEL_RATE_MAX_RAD_S"]

#: peak speed of the 7th-order rest-to-rest step over distance d in time T: 35/16 d/T
PEAK_SPEED_FACTOR = 35.0 / 16.0

# End conditions p(1), p'(1), p''(1), p'''(1) of sum_k c_k u^k for k = 4..7.
_END = np.array([[1.0, 1.0, 1.0, 1.0],
                 [4.0, 5.0, 6.0, 7.0],
                 [12.0, 20.0, 30.0, 42.0],
                 [24.0, 60.0, 120.0, 210.0]])
_END_INV = np.linalg.inv(_END)



class HermiteMove:
    """From (p0, v0, a0, j0, R0) to (p1, R1) at rest (or moving at v1, with no
    acceleration or jerk), over duration_s."""

    def __init__(self, p0, v0, a0, j0, p1, R0, R1, duration_s: float, v1=None):
        if not duration_s > 0.0:
            raise ValueError(f"duration_s = {duration_s!r} must be > 0")
        T = float(duration_s)
        self.duration_s = T
        p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
        c = np.zeros((8, 3))
        c[0] = p0
        c[1] = np.asarray(v0, float) * T
        c[2] = np.asarray(a0, float) * T * T / 2.0
        c[3] = np.asarray(j0, float) * T ** 3 / 6.0
        # what c4..c7 must add at u = 1 so that p = p1, v = v1 (0) and a = j = 0 there
        head = np.array([[1, 1, 1, 1], [0, 1, 2, 3], [0, 0, 2, 6], [0, 0, 0, 6]], float)
        v_end = np.zeros(3) if v1 is None else np.asarray(v1, float) * T
        need = np.stack([p1, v_end, np.zeros(3), np.zeros(3)]) - head @ c[:4]
        c[4:] = _END_INV @ need
        # per derivative order d and axis: coefficients of the u-polynomial, highest first
        # (d/du^d of sum c_k u^k), for Horner on plain floats in fill()
        self._poly = []
        for d in range(4):
            rows = []
            for ax in range(3):
                co = [c[k, ax] * math.perm(k, d) for k in range(d, 8)]
                rows.append([float(x) for x in reversed(co)])
            self._poly.append(rows)
        self.R0 = np.array(R0, float)
        self.R1 = np.array(R1, float)
        self._k, self._th = axis_angle(self.R0.T @ self.R1)
        k = self._k
        self._K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
        self._KK = self._K @ self._K
        self._rotates = abs(self._th) > 1e-12

    def fill(self, t: float, ref: Reference) -> None:
        T = self.duration_s
        u = min(max(t / T, 0.0), 1.0)
        scale = 1.0
        for d, out in enumerate((ref.p_W, ref.v_W, ref.a_W, ref.j_W)):
            vals = []
            for co in self._poly[d]:
                acc = 0.0
                for x in co:
                    acc = acc * u + x
                vals.append(acc * scale)
            out[:] = vals
            scale /= T  # d/dt = (1/T) d/du
        if not self._rotates:
            ref.R_WD[:] = self.R0
            ref.omega_D[:] = 0.0
            ref.omega_dot_D[:] = 0.0
            ref.omega_ddot_D[:] = 0.0
            return
        s, sd, sdd, sddd = step7(u)
        a = self._th * s
        ref.R_WD[:] = self.R0 @ (np.eye(3) + math.sin(a) * self._K
                                 + (1.0 - math.cos(a)) * self._KK)
        kt = self._k * self._th
        ref.omega_D[:] = kt * (sd / T)
        ref.omega_dot_D[:] = kt * (sdd / T ** 2)
        ref.omega_ddot_D[:] = kt * (sddd / T ** 3)


class Hold(HermiteMove):
    """Stay at (p, R) for duration_s."""

    def __init__(self, p, R, duration_s: float):
        z = np.zeros(3)
        super().__init__(p, z, z, z, p, R, R, duration_s)


def _level(R: np.ndarray) -> np.ndarray:
    """The level attitude with R's heading."""
    return rot_z(math.atan2(R[1, 0], R[0, 0]))


def descent_time_s(dz_m: float, peak_speed_m_s: float) -> float:
    """Duration of a 7th-order descent over dz_m whose peak speed is peak_speed_m_s."""
    return max(1.0, PEAK_SPEED_FACTOR * abs(dz_m) / peak_speed_m_s)


#: peak rate of the failsafe landing's levelling (the brake's 7th-order step peaks at
#: 35/16 angle / T): a trajectory file may fly tilted (roll -23 deg, pitch 12 deg in
#: campaign --kind trajectories seed 23 flight 144), and levelling that in brake_s = 1 s
#: (peak 1 rad/s, the tilts swinging 45 deg in 0.5 s) while blind let the dead reckoning
#: drift 7 cm; the mocap's return then drove the tilt rates into saturation and a growing
#: oscillation (lost in 3 of 4 seeds; 0 of 3 levelling in 2 s)
LEVEL_RATE_MAX_RAD_S = 0.5
#: ... but never longer than this: brake + a 1 m descent must stay inside blind_max_s (8 s)
LEVEL_MAX_S = 3.0


def brake_time_s(R_WB, brake_s: float) -> float:
    """The brake's duration: brake_s, longer for a tilted start (LEVEL_RATE_MAX_RAD_S),
    at most max(brake_s, LEVEL_MAX_S)."""
    ang = axis_angle(np.asarray(R_WB, float).T @ _level(np.asarray(R_WB, float)))[1]
    return max(brake_s, min(LEVEL_MAX_S, PEAK_SPEED_FACTOR * ang / LEVEL_RATE_MAX_RAD_S))


#: the blind landing's touchdown (issue 21 item 1): from BLIND_TOUCHDOWN_ABOVE_M above
#: the take-off height (by dead reckoning) the descent goes on at a constant
#: BLIND_TOUCHDOWN_M_S, to margin_m + BLIND_TOUCHDOWN_BELOW_M below it, with no
#: deceleration at the end. Why: dead reckoning's z is off by 0.1-0.5 m after a whole
#: blind landing; a descent that decelerates to rest at its end (the 7th-order step)
#: lifted a vehicle that had already touched down off the ground again (thrust 1.03 of
#: the weight: 0.10 m up when the motors stopped, a 1.42 m/s fall; 20 s frozen stream,
#: datasheet, seed 1), and one that was still above reached the ground at the step's
#: peak speed instead of a slow one.
BLIND_TOUCHDOWN_M_S = 0.25
BLIND_TOUCHDOWN_ABOVE_M = 0.25
BLIND_TOUCHDOWN_BELOW_M = 0.25


def land_in_place(p_W, v_W, R_WB, ground_z_m: float, *, brake_s: float,
                  descent_speed_m_s: float, margin_m: float, hold_s: float = 1.0,
                  blind: bool = False) -> Mission:
    """Failsafe / shutdown landing: brake to rest, level, descend to below the ground.

    The brake lasts brake_time_s (brake_s unless the start is tilted by more than
    brake_s LEVEL_RATE_MAX_RAD_S / (35/16), 0.23 rad at 1 s) and ends at p + v T / 2 (a
    steady deceleration covers that distance); the descent ends margin_m under
    ground_z_m so that the vehicle sits down for sure, then holds there for hold_s (0:
    the plan ends with the descent).
    """
    p0 = np.asarray(p_W, float)
    v0 = np.asarray(v_W, float)
    R0 = np.asarray(R_WB, float)
    R1 = _level(R0)
    z = np.zeros(3)
    brake_s = brake_time_s(R0, brake_s)
    p1 = p0 + v0 * (brake_s / 2.0)
    p2 = np.array([p1[0], p1[1], ground_z_m - margin_m])
    segments: list[tuple[str, Segment]] = [
        ("brake", HermiteMove(p0, v0, z, z, p1, R0, R1, brake_s))]
    if blind and p1[2] > ground_z_m + BLIND_TOUCHDOWN_ABOVE_M:
        # down to BLIND_TOUCHDOWN_ABOVE_M arriving at -BLIND_TOUCHDOWN_M_S, then on at
        # that speed through the ground (see BLIND_TOUCHDOWN_M_S)
        vt = np.array([0.0, 0.0, -BLIND_TOUCHDOWN_M_S])
        pa = np.array([p1[0], p1[1], ground_z_m + BLIND_TOUCHDOWN_ABOVE_M])
        pb = np.array([p1[0], p1[1], ground_z_m - margin_m - BLIND_TOUCHDOWN_BELOW_M])
        t_down = descent_time_s(p1[2] - pa[2], descent_speed_m_s)
        segments.append(("descend", HermiteMove(p1, z, z, z, pa, R1, R1, t_down, v1=vt)))
        # (named "descend" too: the flight log's PHASE_CODES has no other name for it)
        segments.append(("descend", HermiteMove(pa, vt, z, z, pb, R1, R1,
                                                  (pa[2] - pb[2]) / BLIND_TOUCHDOWN_M_S,
                                                  v1=vt)))
    else:
        segments.append(("descend", HermiteMove(p1, z, z, z, p2, R1, R1,
                                                descent_time_s(p1[2] - p2[2],
                                                               descent_speed_m_s))))
    if hold_s > 0.0:
        segments.append(("down", Hold(p2, R1, hold_s)))
    return Mission(segments)


def return_and_land(ref_now: Reference, hover_p_W, ground_z_m: float, *, return_s: float,
                    land_s: float) -> Mission:
    """The `land` command: from the current reference back to the hover point, land.

    Starts from the reference's own p, v, a, j (the join is C^3 in position) and ends
    at the take-off height, as the mission's own landing does.
    """
    hover = np.asarray(hover_p_W, float)
    eye = np.eye(3)
    ground = np.array([hover[0], hover[1], ground_z_m])
    z = np.zeros(3)
    # within the mission's move limits (a longer way back takes longer than return_s);
    # the start's speed counts as distance to brake from
    d = float(np.linalg.norm(hover - ref_now.p_W) + np.linalg.norm(ref_now.v_W) * return_s)
    t_ret = move_time_s(d, axis_angle(ref_now.R_WD.T)[1], return_s)
    return Mission([
        ("return", HermiteMove(ref_now.p_W, ref_now.v_W, ref_now.a_W, ref_now.j_W, hover,
                               ref_now.R_WD, eye, t_ret)),
        ("land", HermiteMove(hover, z, z, z, ground, eye, eye,
                             move_time_s(hover[2] - ground_z_m, 0.0, land_s))),
        ("landed", Hold(ground, eye, 1.0)),
    ])
