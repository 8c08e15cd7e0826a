"""Mocap latency compensation: the pose is taken as what it is, a picture of the past.

A pose reaches the core L after its capture (exposure, processing, network: several to
more than 10 ms in a lab). The mocap link (holofc.daemon.links.MocapInput) dates poses
on our clock by the smallest arrival - capture seen, which makes the transport's
constant part invisible: without compensation the estimator takes a pose as current at
its arrival, the controller flies a state L old, and the loop loses phase. Measured
(docs/results.md, "Margin"): on the `flight` profile a 10 ms latency made a 20 s eight
diverge; 20 ms within 6 s.

Compensation (controller.mocap_latency_s = L, the pose age assumed at arrival):

- the pose is handed to the estimator stamped t_arrival - L, so that PoseEstimator.fill
  predicts it forward over its true age: p with v, R_WB with the gyro's rate
  (exp([omega_B (t - t_pose)]x)), the gyro being the one sensor that is current;
- the velocity, the numerical derivative of poses L old, is led by the acceleration
  over L: v(t) ~ v(t - L) + a L, with a = p_ddot_W of (24) + d, d the part of the
  acceleration the model misses (mass, thrust map), estimated as the 1 s low-pass of the
  poses' velocity derivative minus (24). Without the lead a 20 ms latency still diverged
  with the pose stamps shifted; with (24) alone the lead biased the velocity by the
  model's steady acceleration on a 5 % heavy vehicle (+3 mm of static error, measured).

L comes from the poses' stamps (controller.mocap_latency_source = "stamps"): with the
mocap PC's clock synchronised to ours (PTP, or the simulator) the link's offset, the
smallest arrival - capture seen, is the transport's constant part, the age to
compensate; it is followed at most SLEW_S per pose (a clock step or a bad stamp moves
the compensation slowly, never by a jump), and refused outside 0-50 ms (then the prior,
counted in `refused`). With "prior" L is controller.mocap_latency_s, a prior, not a
measurement: over-compensating costs some tracking, under-compensating control (one seed, `flight`,
20 s eight: L = 15 ms holds true latencies 0-25 ms at 14.3-17.1
mm mean |e_P|; L = 10 ms loses the 20 ms vehicle). Every update is finite-only: a
non-finite acceleration never reaches the velocity.
"""

from __future__ import annotations

import math

__all__ = ["MocapLatency", "LiftBias"]


class MocapLatency:
    """Pose-age compensation at latency_s (0: off, the paper's loop)."""

    SLEW_S = 1e-4      # the most the measured age moves the compensation per pose
    AGE_MAX_S = 0.05   # a measured age beyond this is no latency: the prior is kept

    __slots__ = ("latency_s", "prior_s", "from_stamps", "measured", "refused", "leads",
                 "skipped", "tau_s", "d_W", "_v_prev", "_t_prev")

    def __init__(self, latency_s: float = 0.0, tau_s: float = 1.0,
                 from_stamps: bool = False) -> None:
        if not (math.isfinite(latency_s) and 0.0 <= latency_s <= 0.1):
            raise ValueError(f"MocapLatency: latency_s={latency_s!r} must be in [0, 0.1] s")
        self.latency_s = float(latency_s)    # the age compensated now
        self.prior_s = float(latency_s)
        self.from_stamps = from_stamps
        self.measured = False                # a measured age has been followed
        self.refused = 0                     # measured ages outside [0, AGE_MAX_S]
        self.tau_s = float(tau_s)
        self.leads = 0      # velocity leads applied
        self.skipped = 0    # leads refused: a non-finite acceleration
        self.d_W = [0.0, 0.0, 0.0]   # unmodelled acceleration [m/s^2], world frame
        self._v_prev: list | None = None   # the last pose's velocity before its lead
        self._t_prev = -math.inf

    def observe(self, age_s: float | None) -> None:
        """The link's measured pose age (arrival - capture on a common clock; None: not
        known): followed, slew-limited, when from_stamps."""
        if not self.from_stamps or age_s is None:
            return
        if not (math.isfinite(age_s) and 0.0 <= age_s <= self.AGE_MAX_S):
            self.refused += 1
            return
        L = self.latency_s
        self.measured = True    # the first measurement: from the prior, slew-limited too
        # L + max(-step, min(step, age_s - L)) without the builtins' calls (per pose)
        step = self.SLEW_S
        e = age_s - L
        if e > step:
            e = step
        elif e < -step:
            e = -step
        self.latency_s = L + e

    def capture_time(self, t_arrival_s: float) -> float:
        """The pose's capture time on our clock, as far as L knows."""
        return t_arrival_s - self.latency_s

    def lead_velocity(self, est, p_ddot_W) -> None:
        """After the estimator took a pose: v += (p_ddot_W + d) L (finite-only).

        Once per accepted pose (200 Hz): plain floats, no numpy indexing (a numpy scalar
        read and an array slice assignment cost ~2-5k instructions each, counted by
        holofc.tickcount --sections); the arithmetic is the 3-vector expressions'
        element by element, in their order (bit for bit the same)."""
        L = self.latency_s
        if L <= 0.0:
            return
        try:        # the controller model's float64 array: its floats in one call
            ax, ay, az = p_ddot_W.tolist()
        except AttributeError:  # a sequence (tests)
            ax, ay, az = float(p_ddot_W[0]), float(p_ddot_W[1]), float(p_ddot_W[2])
        v0, v1, v2 = est._v
        t = est.t_pose_s
        isf = math.isfinite
        if not (isf(ax) and isf(ay) and isf(az) and isf(v0) and isf(v1) and isf(v2)):
            self.skipped += 1
            return
        d = self.d_W
        vp, dt = self._v_prev, t - self._t_prev
        if vp is not None and 0.0 < dt < 0.05:   # consecutive poses: d's low-pass
            k = dt / (self.tau_s + dt)
            d0, d1, d2 = d
            d = self.d_W = [d0 + k * ((v0 - vp[0]) / dt - ax - d0),
                            d1 + k * ((v1 - vp[1]) / dt - ay - d1),
                            d2 + k * ((v2 - vp[2]) / dt - az - d2)]
        self._v_prev, self._t_prev = [v0, v1, v2], t
        ax, ay, az = ax + d[0], ay + d[1], az + d[2]
        v0, v1, v2 = v0 + ax * L, v1 + ay * L, v2 + az * L
        est._v = [v0, v1, v2]
        m = est.v_W.data     # est.v_W[:] = v without numpy's indexing (a float64 3-vector)
        m[0], m[1], m[2] = v0, v1, v2
        self.leads += 1


class LiftBias:
    """The vertical acceleration the model (24) misses, b_z = LP_tau(v_z' - p_ddot_z), for
    (18) (issue 20, "Margin": the envelope's thrust map and mass).

    A vehicle whose true thrust / weight is r x the model's (mass +-10 %, thrust map (25)
    +-10 %: r 0.82-1.22) accelerates (r - 1)(p_ddot_z + g) more than (24) says. (18)
    compares p_dd_d with (24)'s p_dd, not with the true one, so the loop settles where
    K_p1 (r - 1) g = K_p3 e_z: e_z = K_p1 (r - 1) g / K_p3, 2.9 cm per 10 % with the
    realistic gains, / f^2 with the poles scaled by f (servo_adapt.pole_scale). Measured
    (sweep seed 99, 200 runs of the envelope): the mean |e_P| rose 0.29 m per unit of
    |log r| (correlation 0.89), the worst max 11.1 cm at r = 1.18, f = 0.75. (18) with
    p_dd = (24) + b_z e_z has the paper's error dynamics on the true acceleration at low
    frequency and (24)'s above 1 / tau: the static error is gone, the poles stay.

    Vertical only: the horizontal part of (24)'s miss is mostly the servo's lag behind
    alpha_des (the tilts (24) is evaluated at), a loop-internal signal; fed back it raised
    the attitude swings (measured: max |e_R| 0.108 -> 0.149 rad, one run `oscillating`),
    the vertical one did not. The low-pass's memory grows with the estimate's age, from
    TAU0_S to TAU_S: the mean of the samples since the reset first, so that the launch's
    dip is short, then a slow low-pass, so that a vehicle the model fits gets little
    noise. Measured (20 s eights, `flight` envelope runs 99/136, 99/20, 7/194, 7/102 and
    the datasheet eight over seeds 0-11): a fixed 1 s low-pass left 6 cm dips after the
    launch; a fixed 0.3 s one 5.3-6.0 cm and +7.9 % on the datasheet mean (1.296 ->
    1.398 mm); 0.1-0.25 s on all three axes lost control (the derivative's noise and lag
    inside the loop); growing 0.05 -> 2 s: dips 4.0-5.2 cm, datasheet 1.326 mm (+2.3 %).

    Per accepted pose (200 Hz): a few float operations. Samples after a gap (dt outside
    (0, 50 ms)), non-finite ones and ones whose miss exceeds OUTLIER_M_S2 (a re-anchored
    or reset velocity: a step, not an acceleration) are skipped and counted; the estimate
    is clamped to +-B_MAX_M_S2 (a thrust / weight 30 % off is no model error to fly on)."""

    TAU_S = 2.0
    TAU0_S = 0.05
    B_MAX_M_S2 = 0.3 * 9.81
    OUTLIER_M_S2 = 2.0 * 9.81

    __slots__ = ("tau_s", "b_z_m_s2", "skipped", "clamped", "_vz_prev", "_t_prev", "_age_s")

    def __init__(self, tau_s: float = TAU_S) -> None:
        if not (math.isfinite(tau_s) and tau_s > 0.0):
            raise ValueError(f"LiftBias: tau_s={tau_s!r} must be > 0")
        self.tau_s = float(tau_s)
        self.skipped = 0
        self.clamped = 0
        self.reset()

    def reset(self) -> None:
        """At the start of a flight: the estimate from 0, the derivative restarted."""
        self.b_z_m_s2 = 0.0
        self._age_s = 0.0
        self._vz_prev = math.nan
        self._t_prev = -math.inf

    def on_pose(self, t_pose_s: float, v_z_m_s: float, a_z_model_m_s2: float) -> None:
        """One accepted pose: its capture time, the estimator's vertical velocity (before
        the latency lead) and (24)'s vertical acceleration now."""
        vp, dt = self._vz_prev, t_pose_s - self._t_prev
        self._vz_prev, self._t_prev = v_z_m_s, t_pose_s
        if not 0.0 < dt < 0.05 or vp != vp:     # the first, or after a gap (vp: NaN)
            return
        miss = (v_z_m_s - vp) / dt - a_z_model_m_s2
        if not (math.isfinite(miss) and -self.OUTLIER_M_S2 < miss < self.OUTLIER_M_S2):
            self.skipped += 1
            return
        # the low-pass's memory grows with the estimate's age up to tau: the mean of the
        # samples since the reset first (the launch's transient), then the low-pass
        age = self._age_s = self._age_s + dt
        tau = self.tau_s if age >= self.tau_s else (age if age > self.TAU0_S else self.TAU0_S)
        b = self.b_z_m_s2 + dt / (tau + dt) * (miss - self.b_z_m_s2)
        lim = self.B_MAX_M_S2
        if b > lim or b < -lim:
            self.clamped += 1
            b = lim if b > 0.0 else -lim
        self.b_z_m_s2 = b
