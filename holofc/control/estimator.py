"""State estimate for the controller from motion capture and the IMU board (Sect. IV-B).

- p_W and R_WB from motion capture (200 Hz). A pose that is non-finite, not newer
  than the last one, sooner after it than half a mocap period, or off the motion model
  (a gate around the prediction that grows with the time since the last accepted pose)
  is rejected and counted, never used: no single pose can poison the estimate.
- v_W by numerical differentiation of consecutive accepted poses (never over less than
  half a period), filtered by a 2nd-order Butterworth (the paper differentiates
  numerically; the filter and its cut-off are ours). After a gap (the caller dead-
  reckoned meanwhile and seeded the estimate), the pose is taken with the seeded
  velocity and the filter restarts from it.
- omega_B from the gyros (250 Hz).
- Between mocap samples, p_W is extrapolated with v_W and R_WB propagated with the
  gyro rate, so the controller sees the pose at the tick time, not 0-5 ms old.

Nothing here reads a clock: the caller passes sample times.

With holofc._native built (chosen at construction), a pose the gate takes is taken by
holofc._native.mocap_take: on_mocap's checks, gate and _take transcribed in their float
order; every other case (a refusal, a gap, the first pose, an off-gate pose that may
re-anchor) returns to the method below, the definition (tests/test_native_stack.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from holofc import native as _native_sel
from holofc.control.servo import Butterworth2
from holofc.control.tracking import ControllerInput
from holofc.model.so3 import exp_so3_rows, mul33_rows, quat_to_R_rows
from holofc.slotstate import Slotted, get_state, set_state

#: the default of [failsafe] arm_frozen_poses: poses in a row equal bit for bit that
#: refuse arming (0.1 s at 200 Hz): no real mocap
#: repeats a pose (its noise changes the last bits every sample); a frozen tracker or
#: bridge with fresh seq and stamps does (issue 21). Not a refusal of the poses on the
#: ground (a noise-free simulator at rest repeats them), only of arming on them.
FROZEN_ARM_N = 20

__all__ = ["PoseEstimator", "FROZEN_ARM_N", "MocapCounters", "InnovationStats", "ABSURD_M"]


@dataclass(slots=True)
class MocapCounters(Slotted):
    accepted: int = 0
    after_gap: int = 0             # accepted after a gap the caller bridged
    rejected_nonfinite: int = 0
    rejected_out_of_order: int = 0
    rejected_early: int = 0        # within half a period of the last accepted pose
    rejected_jump: int = 0         # off the motion model's prediction
    rejected_invalid: int = 0
    reanchored: int = 0            # taken on a consistent track after refusals
    # values the vehicle's own physics contradicts (issue 21): refused before any gate
    rejected_absurd: int = 0       # a coordinate beyond ABSURD_M (+-3e38: no room is so big)
    rejected_volume: int = 0       # outside the declared flight volume and its margin
    rejected_zero: int = 0         # exactly (0, 0, 0) with the identity (an occluded body)
    rejected_frozen: int = 0       # bit for bit the previous pose (no real mocap repeats)
    reanchor_refused: int = 0      # a consistent track the gyros / dead reckoning deny
    rejected_attitude: int = 0     # in flight: the position taken, the attitude the gyros'

    @property
    def rejected(self) -> int:
        return (self.rejected_nonfinite + self.rejected_out_of_order + self.rejected_early
                + self.rejected_jump + self.rejected_invalid + self.rejected_absurd
                + self.rejected_volume + self.rejected_zero + self.rejected_frozen)


#: a coordinate beyond this is no pose of any lab (a bridge's uninitialised float is 3e38)
ABSURD_M = 1.0e4
_ABSURD_LO = -ABSURD_M


@dataclass(slots=True)
class InnovationStats(Slotted):
    """The taken poses' innovations and test ratios (innovation / gate) since the last
    reset_stats (the flight core's: each flight's start), the longest run of refused poses."""

    n: int = 0
    pos_ratio: float = 0.0
    att_ratio: float = 0.0
    max_pos_ratio: float = 0.0
    max_att_ratio: float = 0.0
    sum_innov_m: float = 0.0
    sum_innov_rad: float = 0.0
    max_innov_m: float = 0.0
    max_innov_rad: float = 0.0
    refused_run_max: int = 0


class PoseEstimator(Slotted):
    """Mocap + gyro -> ControllerInput (without alpha, which the servo path provides).

    The gate (on_mocap): a pose at t is compared with the estimate's prediction there,
    p0 + v (t - t0) and R0 exp([omega_B (t - t0)]x), and refused when it is off by more
    than margin + v_unc dt + a_unc dt^2 / 2 (position) or margin_rad + w_unc dt +
    dw_unc dt^2 / 2 (attitude), with dt the time since the last accepted pose: the
    prediction's own error bound (velocity and rate errors, the largest acceleration).
    At 200 Hz that is 1.3 cm and 0.055 rad, against the poses' 0.2 mm / 1.5 mrad noise;
    after 100 ms without a pose 5.5 cm and 0.25 rad; never more than gate_max_m and
    gate_max_rad: a pose further from where the vehicle was reckoned to be is not taken in
    flight at all (the failsafe lands blind; on the ground the core restarts the estimate,
    FlightCore._reacquire). The defaults are bounds of this vehicle (a ~10 m/s^2
    translational authority, Sect. IV-A's 4.1 rad/s servos) with margin."""

    TRACK_N = 4    # poses off the gate but consistent with one another: a re-anchoring

    # in slots: read every tick (holofc.slotstate)
    __slots__ = ("mocap_rate_hz", "min_spacing_s", "_gap_s", "_vfilt", "margin_m", "v_unc_m_s",
                 "a_unc_m_s2", "margin_rad", "w_unc_rad_s", "dw_unc_rad_s2", "gate_max_m",
                 "gate_max_rad", "counters", "_take_c", "t_mocap_s", "t_pose_s", "t_gyro_s",
                 "p_W", "v_W", "R_WB", "omega_B", "_p", "_v", "_R", "_w", "_p_pose", "_n_pose",
                 "_off", "reanchor_jump_m", "last_innovation_m", "last_innovation_rad",
                 "in_flight", "volume_lo_m", "volume_hi_m", "reanchor_a_m_s2",
                 "reanchor_max_m", "reanchor_max_rad", "refused_run", "_last_raw",
                 "_seen_real", "stats", "t_att_s", "att_refused_run", "gyro_drift_rad_s",
                 "gyro_full_scale_rad_s", "_t_gyro_sat_s", "frozen_run", "__dict__")

    def __init__(self, mocap_rate_hz: float = 200.0, velocity_filter_hz: float = 15.0,
                 margin_m: float = 0.01, v_unc_m_s: float = 0.3, a_unc_m_s2: float = 5.0,
                 margin_rad: float = 0.05, w_unc_rad_s: float = 1.0,
                 dw_unc_rad_s2: float = 20.0, gate_max_m: float = 0.1,
                 gate_max_rad: float = 0.3, reanchor_a_m_s2: float = 1.5,
                 reanchor_max_m: float = 0.5, reanchor_max_rad: float = 0.2,
                 gyro_drift_rad_s: float = 0.05, gyro_full_scale_rad_s: float = 6.9):
        self.mocap_rate_hz = mocap_rate_hz
        self.min_spacing_s = 0.5 / mocap_rate_hz
        self._gap_s = 2.5 / mocap_rate_hz   # beyond: a gap (dead reckoning bridged it)
        self._vfilt = Butterworth2(velocity_filter_hz, mocap_rate_hz, 3)
        self.margin_m, self.v_unc_m_s, self.a_unc_m_s2 = margin_m, v_unc_m_s, a_unc_m_s2
        self.margin_rad, self.w_unc_rad_s, self.dw_unc_rad_s2 = (margin_rad, w_unc_rad_s,
                                                                 dw_unc_rad_s2)
        self.gate_max_m, self.gate_max_rad = gate_max_m, gate_max_rad
        # re-anchoring (_off_gate) also needs the track to agree with the physics: its
        # position within margin_m + v_unc dt + reanchor_a dt^2 / 2 of the prediction
        # (the dead reckoning's (24) acceleration error, dt since the last accepted pose)
        # and never more than reanchor_max_m; its attitude within the gyro bound and
        # never more than reanchor_max_rad of the gyro-propagated attitude
        self.reanchor_a_m_s2 = reanchor_a_m_s2
        self.reanchor_max_m = reanchor_max_m
        self.reanchor_max_rad = reanchor_max_rad
        # the flight volume and its margin, [x, y, z] lo / hi in m (None: unbounded);
        # set by the flight core from [failsafe] (FlightCore._install_stack)
        self.volume_lo_m: list | None = None
        self.volume_hi_m: list | None = None
        self.in_flight = False        # set by the flight core: the motors fly the vehicle
        # the gyros' attitude drift bound (bias, scale): how far the attitude propagated
        # on them alone may have gone from the truth per second (the attitude gate grows
        # by it while poses are taken for their position only)
        self.gyro_drift_rad_s = gyro_drift_rad_s
        # 95 % of the IMU board's gyro range (512 codes of 0.0142 rad/s: 7.27 rad/s):
        # beyond it the gyro-propagated attitude is the doubtful one
        self.gyro_full_scale_rad_s = gyro_full_scale_rad_s
        self._t_gyro_sat_s = -math.inf
        self._seen_real = False       # a pose not exactly zero was ever taken (kept by reset)
        self.counters = MocapCounters()
        self.stats = InnovationStats()
        self._take_c = None if _native_sel.native is None else _native_sel.native.mocap_take
        self.reset()

    # pickles say whether the compiled take was in use, not which function it was
    def __getstate__(self) -> dict:
        state = get_state(self)
        state["_take_c"] = state.get("_take_c") is not None
        return state

    def __setstate__(self, state: dict) -> None:
        state = dict(state)
        native = state.pop("_take_c", False)  # absent: a pickle from before it
        set_state(self, state)
        nat = _native_sel.native
        self._take_c = nat.mocap_take if native and nat is not None else None

    def reset(self) -> None:
        """No estimate: the next pose is taken as it is (start-up, re-acquisition on the
        ground)."""
        self.t_mocap_s = -math.inf   # time of the estimate's anchor (a pose or a seed)
        self.t_pose_s = -math.inf    # capture time of the last accepted pose
        self.t_gyro_s = -math.inf
        self.t_att_s = -math.inf     # capture time of the last pose whose attitude was taken
        self.att_refused_run = 0     # poses in a row taken for their position only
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
        self._p_pose = [0.0, 0.0, 0.0]   # the last accepted pose's position
        self._n_pose = 0
        self._off: list = []             # the latest poses refused in a row (a track?)
        self.reanchor_jump_m = 0.0       # set by a re-anchoring on_mocap, else 0
        self.last_innovation_m = 0.0
        self.last_innovation_rad = 0.0
        self.refused_run = 0             # poses refused in a row since the last one taken
        self._last_raw: tuple | None = None   # the last finite pose received (p + q floats)
        self.frozen_run = 0              # poses in a row equal bit for bit to the one before
        self._vfilt.reset(0.0)

    # -- inputs --------------------------------------------------------------------------
    def on_gyro(self, t_s: float, omega_B) -> None:
        self.omega_B[:] = omega_B
        self._w = self.omega_B.tolist()
        self.t_gyro_s = t_s

    def on_mocap(self, t_s: float, p_W, q_WB, valid: bool = True) -> bool:
        """Feed one pose (q_WB = w, x, y, z); returns whether it was accepted (taken, or
        re-anchored on: then reanchor_jump_m > 0)."""
        # compiled (holofc._native.mocap_take with valid): this whole method for a pose
        # it takes (checks, _screen, gate, _take, _accepted); None: nothing was changed
        if self._take_c is not None and self._take_c(self, t_s, p_W, q_WB, valid):
            return True
        c = self.counters
        if not valid:
            self.reanchor_jump_m = 0.0
            c.rejected_invalid += 1
            self._refused()
            return False
        # the links' poses are tuples: their floats without _floats' comprehension (per
        # pose, 200 Hz; ~0.8 us less here), the same float() of each element
        if type(p_W) is tuple and len(p_W) == 3:
            px, py, pz = p_W
            p = [float(px), float(py), float(pz)]
        else:
            p = _floats(p_W, 3)
        if type(q_WB) is tuple and len(q_WB) == 4:
            qw, qx, qy, qz = q_WB
            q = [float(qw), float(qx), float(qy), float(qz)]
        else:
            q = _floats(q_WB, 4)
        px, py, pz = p
        qw, qx, qy, qz = q
        isf = math.isfinite
        if not (isf(t_s) and isf(px) and isf(py) and isf(pz) and isf(qw) and isf(qx)
                and isf(qy) and isf(qz)):
            self.reanchor_jump_m = 0.0
            c.rejected_nonfinite += 1
            self._refused()
            return False
        # values no vehicle can have: refused before the gate, whatever it would say
        # (Python only, once per pose: a few comparisons, not on the 500 Hz tick)
        if self._screen(p, q):
            self.reanchor_jump_m = 0.0
            self._refused()
            return False
        tp = self.t_pose_s
        if self._take_c is not None and self._take_c(self, t_s, p, q):
            # the compiled take skips _take: what the zero screen needs is kept here
            if not self._seen_real and (px != 0.0 or py != 0.0 or pz != 0.0):
                self._seen_real = True
            self._accepted(t_s - tp, self.last_innovation_m, self.last_innovation_rad)
            self.t_att_s = t_s
            self.att_refused_run = 0
            return True  # taken, as below; otherwise nothing was changed
        self.reanchor_jump_m = 0.0
        nq = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        if not 0.5 < nq < 1.5:
            c.rejected_invalid += 1
            self._refused()
            return False
        # out of order: not newer than the last pose taken. A seed (dead reckoning
        # anchors the estimate at each tick's time) is no pose: a pose captured before
        # it but after the last pose is news, predicted back to from the seed (dt < 0
        # below, bounded by how late the links let a pose be); refusing it locked mocap
        # out for as long as the poses came late (tests/test_lockstep.py, "late after")
        if t_s <= self.t_pose_s:
            c.rejected_out_of_order += 1
            self._refused()
            return False
        R = quat_to_R_rows(qw / nq, qx / nq, qy / nq, qz / nq)
        gap = False
        if self._n_pose > 0:
            dt_pose = t_s - self.t_pose_s
            if dt_pose < self.min_spacing_s:  # no mocap sends twice within half a period
                c.rejected_early += 1
                self._refused()
                return False
            # the prediction at t_s from the anchor (a pose, or the caller's seed)
            dt = t_s - self.t_mocap_s
            (px, py, pz), (vx, vy, vz) = self._p, self._v
            ex, ey, ez = p[0] - (px + vx * dt), p[1] - (py + vy * dt), p[2] - (pz + vz * dt)
            innov = math.sqrt(ex * ex + ey * ey + ez * ez)
            self.last_innovation_m = innov
            lim_m = min(self.gate_max_m, self.margin_m + dt_pose * (
                self.v_unc_m_s + 0.5 * self.a_unc_m_s2 * dt_pose))
            if innov > lim_m:
                return self._off_gate(t_s, p, R, innov, dt, dt_pose, lim_m)
            P = self._prediction_R(dt)
            dth = _angle_rows(P, R)
            self.last_innovation_rad = dth
            # the attitude gate: the prediction's step error, and the gyros' drift since
            # the last pose whose attitude was taken (0 unless poses were taken for
            # their position only, below)
            lim_rad = min(self.gate_max_rad, self.margin_rad + dt_pose * (
                self.w_unc_rad_s + 0.5 * self.dw_unc_rad_s2 * dt_pose)
                + self.gyro_drift_rad_s * (self.t_pose_s - self.t_att_s))
            att_ok = dth <= lim_rad
            wx, wy, wz = self._w
            fs = self.gyro_full_scale_rad_s
            if abs(wx) >= fs or abs(wy) >= fs or abs(wz) >= fs:
                self._t_gyro_sat_s = t_s
            # the gyros at their full scale within the last second: their attitude is the
            # doubtful one (a violent motion), a consistent track may re-anchor it
            doubt = t_s - self._t_gyro_sat_s < 1.0
            if not att_ok and (doubt or not self.in_flight):
                return self._off_gate(t_s, p, R, innov, dt, dt_pose, lim_m, doubt)
            gap = dt_pose > self._gap_s
            if gap:  # bridged by the caller's seeds: their velocity, the filter from it
                v = [vx, vy, vz]
                self._vfilt.reset(np.asarray(v))
            else:
                p0 = self._p_pose
                v = self._vfilt.step_floats([(p[0] - p0[0]) / dt_pose,
                                             (p[1] - p0[1]) / dt_pose,
                                             (p[2] - p0[2]) / dt_pose])
            self._v = v
            self.v_W[:] = v
            self._accepted(dt_pose, innov, dth)
            if not att_ok:
                # in flight: the position agrees with the prediction, the attitude is one
                # the gyros did not see (a yaw offset, a flip): the position is taken,
                # the attitude stays the gyros' (PX4 fuses them apart too)
                c.rejected_attitude += 1
                self.att_refused_run += 1
                self._take(t_s, p, P)
                if gap:
                    c.after_gap += 1
                return True
        self._take(t_s, p, R)
        self.t_att_s = t_s
        self.att_refused_run = 0
        if gap:
            c.after_gap += 1
        return True

    def _screen(self, p: list, q: list) -> bool:
        """A pose the vehicle cannot have, whatever the estimate: True (counted) to refuse.

        - a coordinate beyond ABSURD_M (+-3e38 from a bridge's uninitialised float);
        - outside the flight volume and its margin (volume_lo_m / volume_hi_m: the
          room's walls; the core's failsafe lands before the vehicle gets there);
        - exactly (0, 0, 0) with the identity quaternion once a real pose was seen (what
          a bridge forwards for an occluded body; a noise-free simulation may start at
          the origin exactly, a real pose is never all zero bits);
        - in flight, the previous pose bit for bit: a frozen stream with fresh stamps
          (a real pose's noise changes its last bits every sample; a noise-free
          simulator's vehicle at rest on the ground repeats, hence in flight only)."""
        c = self.counters
        px, py, pz = p
        if not (_ABSURD_LO < px < ABSURD_M and _ABSURD_LO < py < ABSURD_M
                and _ABSURD_LO < pz < ABSURD_M):
            c.rejected_absurd += 1
            return True
        lo, hi = self.volume_lo_m, self.volume_hi_m
        if lo is not None and hi is not None and not (lo[0] <= px <= hi[0] and lo[1] <= py <= hi[1]
                                   and lo[2] <= pz <= hi[2]):
            c.rejected_volume += 1
            return True
        if (px == 0.0 and py == 0.0 and pz == 0.0 and q[0] == 1.0 and q[1] == 0.0
                and q[2] == 0.0 and q[3] == 0.0 and self._seen_real):
            c.rejected_zero += 1
            return True
        raw = (*p, *q)
        same = raw == self._last_raw
        self._last_raw = raw
        # counted on the ground too: arming needs a stream that moves (FROZEN_ARM_N)
        self.frozen_run = self.frozen_run + 1 if same else 0
        if same and self.in_flight:
            c.rejected_frozen += 1
            return True
        return False

    def _prediction_R(self, dt: float) -> list:
        """The gyro prediction R0 exp([omega_B dt]x), rows."""
        wx, wy, wz = self._w
        return mul33_rows(self._R, exp_so3_rows(wx * dt, wy * dt, wz * dt))

    def _angle_to_prediction(self, R: list, dt: float) -> float:
        """The angle between the pose's R and the gyro prediction R0 exp([omega_B dt]x)."""
        return _angle_rows(self._prediction_R(dt), R)

    def _refused(self) -> None:
        self.refused_run += 1
        s = self.stats
        if self.refused_run > s.refused_run_max:
            s.refused_run_max = self.refused_run

    def _accepted(self, dt_pose: float, innov_m: float, innov_rad: float) -> None:
        """Innovation statistics of a pose the gate took (PX4's estimator_status: the
        innovations and their test ratios, innovation / gate, < 1 when taken)."""
        self.refused_run = 0
        s = self.stats
        s.n += 1
        # min(gate, bound) as comparisons (per pose: no builtins' calls), the gates of
        # on_mocap and of the compiled take
        g = self.gate_max_m
        lim_m = self.margin_m + dt_pose * (self.v_unc_m_s + 0.5 * self.a_unc_m_s2 * dt_pose)
        if not lim_m < g:
            lim_m = g
        g = self.gate_max_rad
        lim_rad = self.margin_rad + dt_pose * (self.w_unc_rad_s
                                               + 0.5 * self.dw_unc_rad_s2 * dt_pose)
        if not lim_rad < g:
            lim_rad = g
        s.pos_ratio = r = innov_m / lim_m if lim_m > 0.0 else 0.0
        s.att_ratio = ra = innov_rad / lim_rad if lim_rad > 0.0 else 0.0
        s.sum_innov_m += innov_m
        s.sum_innov_rad += innov_rad
        if innov_m > s.max_innov_m:
            s.max_innov_m = innov_m
        if innov_rad > s.max_innov_rad:
            s.max_innov_rad = innov_rad
        if r > s.max_pos_ratio:
            s.max_pos_ratio = r
        if ra > s.max_att_ratio:
            s.max_att_ratio = ra

    def _take(self, t_s: float, p: list, R: list) -> None:
        self._p = p
        self._p_pose = p
        self._R = R
        self.p_W[:] = p
        self.R_WB.flat = R  # type: ignore[misc,assignment]  # numpy's flat setter
        self.t_mocap_s = t_s
        self.t_pose_s = t_s
        self._n_pose += 1
        self._off.clear()
        self.counters.accepted += 1
        self.refused_run = 0
        if not self._seen_real and (p[0] != 0.0 or p[1] != 0.0 or p[2] != 0.0):
            self._seen_real = True

    def _off_gate(self, t_s: float, p: list, R: list, innov_m: float, dt: float,
                  dt_pose: float, lim_m: float, gyro_doubt: bool = False) -> bool:
        """A pose off the prediction: refused, unless it completes a track of TRACK_N
        such poses in a row that agree with one another (a constant velocity through
        them within margin_m, attitude steps within margin_rad) AND with the physics:
        the track's attitude within reanchor_max_rad of what the gyros integrated (they
        saw every rotation the vehicle made: a yaw offset, a pi flip are not one), its
        position within what the dead reckoning's acceleration error (24) can have
        drifted since the last accepted pose, margin_m + v_unc dt + reanchor_a dt^2 / 2
        (never beyond reanchor_max_m: zeros, a 2 m offset are not taken in the air),
        its velocity within v_unc + reanchor_a dt of the estimate's. Then the estimate
        was wrong (a gyro at its full scale during a violent motion, dead reckoning
        over a gap), not the poses, and it is re-anchored on the track
        (reanchor_jump_m says by how much; the flight core lands on it). A single
        outlier, or a train of them between good poses, never forms such a track."""
        self.refused_run += 1
        s = self.stats
        if self.refused_run > s.refused_run_max:
            s.refused_run_max = self.refused_run
        off = self._off
        if off and not self.min_spacing_s <= t_s - off[-1][0] <= self._gap_s:
            off.clear()
        off.append((t_s, p, R))
        if len(off) > self.TRACK_N:
            del off[0]
        if len(off) < self.TRACK_N or not self._consistent(off):
            self.counters.rejected_jump += 1
            return False
        (t0, p0, _), (t1, p1, _) = off[0], off[-1]
        v = [(p1[i] - p0[i]) / (t1 - t0) for i in range(3)]
        # the physics: attitude vs the gyros, position and velocity vs dead reckoning
        dth = self._angle_to_prediction(R, dt)
        self.last_innovation_rad = dth
        lim_rad = math.pi if gyro_doubt else min(self.reanchor_max_rad, self.margin_rad
                                                 + dt_pose * (self.w_unc_rad_s + 0.5
                                                              * self.dw_unc_rad_s2 * dt_pose))
        a = self.reanchor_a_m_s2
        lim_p = min(self.reanchor_max_m, self.margin_m + dt_pose * (
            self.v_unc_m_s + 0.5 * a * dt_pose))
        ve = self._v
        dv = math.sqrt((v[0] - ve[0]) ** 2 + (v[1] - ve[1]) ** 2 + (v[2] - ve[2]) ** 2)
        if dth > lim_rad or innov_m > lim_p or dv > self.v_unc_m_s + a * dt_pose:
            self.counters.rejected_jump += 1
            self.counters.reanchor_refused += 1
            return False
        self._take(t_s, p, R)
        self._v = v
        self.v_W[:] = v
        self._vfilt.reset(np.asarray(v))
        self.reanchor_jump_m = innov_m
        self.counters.reanchored += 1
        return True

    def _consistent(self, off: list) -> bool:
        for k in range(2, len(off)):
            (ta, pa, _), (tb, pb, Rb), (tc, pc, Rc) = off[k - 2], off[k - 1], off[k]
            f = (tc - tb) / (tb - ta)
            e = math.sqrt(sum((pc[i] - (pb[i] + (pb[i] - pa[i]) * f)) ** 2 for i in range(3)))
            if e > self.margin_m:
                return False
            tr = sum(Rb[i] * Rc[i] for i in range(9))
            if math.acos(max(-1.0, min(1.0, (tr - 1.0) / 2.0))) > self.margin_rad:
                return False
        return True

    def reset_stats(self) -> None:
        self.stats = InnovationStats()

    def status(self) -> dict:
        """estimator_status (telemetry, the flight summary): counters and innovations."""
        s = self.stats
        n = max(1, s.n)
        return {"accepted": self.counters.accepted, "refused_run": self.refused_run,
                "refused_run_max": s.refused_run_max,
                "innovation_m": self.last_innovation_m,
                "innovation_rad": self.last_innovation_rad,
                "pos_test_ratio": s.pos_ratio, "att_test_ratio": s.att_ratio,
                "pos_test_ratio_max": s.max_pos_ratio, "att_test_ratio_max": s.max_att_ratio,
                "innovation_m_mean": s.sum_innov_m / n, "innovation_m_max": s.max_innov_m,
                "innovation_rad_mean": s.sum_innov_rad / n,
                "innovation_rad_max": s.max_innov_rad,
                "rejected": {k: getattr(self.counters, k) for k in (
                    "rejected_jump", "rejected_absurd", "rejected_volume", "rejected_zero",
                    "rejected_frozen", "reanchor_refused", "reanchored",
                    "rejected_attitude")}, "attitude_refused_run": self.att_refused_run}

    def seed(self, t_s: float, p_W, v_W, R_WB) -> None:
        """Anchor the estimate at a known state (dead reckoning, a simulation's start);
        the last accepted pose stays what the gate's bound grows from."""
        self.p_W[:] = p_W
        self.v_W[:] = v_W
        self.R_WB[:] = R_WB
        self._p = self.p_W.tolist()
        self._v = self.v_W.tolist()
        self._R = self.R_WB.ravel().tolist()
        self.t_mocap_s = t_s
        if self._n_pose == 0:   # nothing to differentiate against yet: this is the pose
            self._p_pose = list(self._p)
            self.t_pose_s = t_s
            self.t_att_s = t_s
            self._n_pose = 1
        self._vfilt.reset(np.asarray(v_W, dtype=float))

    # -- output --------------------------------------------------------------------------
    @property
    def has_pose(self) -> bool:
        """Whether a pose (or a seed) anchors the estimate (False after reset())."""
        return self._n_pose > 0

    def mocap_age_s(self, t_s: float) -> float:
        return t_s - self.t_pose_s

    def fill(self, t_s: float, x: ControllerInput) -> None:
        """The estimate at time t_s into x (p, v, R, omega): p extrapolated with v, R
        propagated with omega_B over the time since the anchor, R_WB exp([omega_B dt]x)."""
        dt = max(0.0, t_s - self.t_mocap_s) if self._n_pose else 0.0
        (px, py, pz), (vx, vy, vz) = self._p, self._v
        x.p_W[:] = (px + vx * dt, py + vy * dt, pz + vz * dt)
        x.v_W[:] = self._v
        if dt > 0.0:
            wx, wy, wz = self._w
            R_now = mul33_rows(self._R, exp_so3_rows(wx * dt, wy * dt, wz * dt))
            x.R_WB.flat = R_now  # type: ignore[misc,assignment]  # numpy's flat setter
        else:
            x.R_WB.flat = self._R  # type: ignore[misc,assignment]  # numpy's flat setter
        x.omega_B[:] = self._w


def _angle_rows(P: list, R: list) -> float:
    """The angle between two rotations (rows): trace(P^T R) = sum of P_ij R_ij."""
    tr = (P[0] * R[0] + P[1] * R[1] + P[2] * R[2] + P[3] * R[3] + P[4] * R[4]
          + P[5] * R[5] + P[6] * R[6] + P[7] * R[7] + P[8] * R[8])
    return math.acos(max(-1.0, min(1.0, (tr - 1.0) / 2.0)))


def _floats(v, n: int) -> list[float]:
    if isinstance(v, np.ndarray):
        f = v.tolist()
    else:
        f = [float(e) for e in v]
    if len(f) != n:
        raise ValueError(f"expected {n} values, got {len(f)}")
    return f
