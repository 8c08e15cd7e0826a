"""The inputs stage of the flight core's tick: link changes, poses, the spin's phase.

IMU and uC bytes go through their decoders (holofc.daemon.links) in the tick itself;
here is what else the inputs do to the core: a link's state change, a pose through the
mocap checks into the estimator (and what it tells dead reckoning and the landing), the
ground's restart of the estimator, the tick parity SPIN_CMD follows, and in flight
what stands in for a missing input (pose rates and modelled tilts for the IMU, dead
reckoning for the poses). Functions of the core's state (the C reads some of it by
name: holofc.core.health).
"""

from __future__ import annotations

from holofc.daemon.supervisor import Action, State
from holofc.params import Gains
from holofc.slotstate import Slotted

__all__ = ["on_link", "on_pose", "reacquire", "align_spin", "substitute_imu", "imu_returned",
           "ImuStandIn", "soft_gains", "dead_reckon"]

_BLIND = Action.BLIND
#: a pose refused in attitude and tilt with the IMU lost this recently (s: ten mocap
#: periods): nothing measures the attitude, the stand-in rates come from the model
_UNMEASURED_S = 0.05
#: a blind landing this close to its end (s: more than two mocap periods at 200 Hz, so a
#: pose arrives in it) may be landed on a refused track instead (on_pose)
_BLIND_END_S = 0.012
#: a blind landing whose dead reckoning is below the take-off height (+ _BLIND_LOW_M)
#: reckons extra lift growing at BLIND_LIFT_M_S3 to BLIND_LIFT_MAX_M_S2 (20 % of g) (why:
#: dead_reckon). Campaign seed 7 flight 113 (`flight`, an 18 s frozen stream): down at
#: 15.3 s, 2.4 s before the reckoning, lifted off again on the model's weight and an
#: upward gust, motors stopped 0.36 m up; 2 m/s^3 lands it, touching down again at 0.90
#: m/s (1.5: stopped 0.05 m up at 0.81 m/s). Lockstep seeds 1-6, 20 s frozen / 60 s
#: zeros on `datasheet`: touchdowns <= 0.32 m/s (were <= 0.28), motors stopped at 0.000 m
#: (were <= 0.004 m); `flight` unchanged
_BLIND_LOW_M = 0.0
BLIND_LIFT_M_S3 = 2.0
BLIND_LIFT_MAX_M_S2 = 2.0


def on_link(core, t_ns: int, link: str, up: bool, reason: str) -> None:
    if link == "imu":
        core.imu.on_state(up, reason)
    elif link == "uc":
        core.uc.on_state(up, reason)
        if up and core.sup.state is State.DISARMED:
            core.uc.send_disarm()  # a known board state after (re)start
    else:  # pragma: no cover - the shell names the links
        return
    core.event("link", f"{link} {'up' if up else 'down'}: {reason}")


def on_pose(core, t_ns: int, t_arr_ns: int, payload) -> None:
    m = core.mocap
    pose = m.on_payload(payload, t_arr_ns, t_ns)
    if pose is None:
        return
    core._t_pose_seen_ns = t_arr_ns
    st = core.stack
    est = st.estimator
    t_pose = (m.t_local_ns - core.t0_ns) * 1e-9
    # gated against the estimate, which dead reckoning anchors while poses are missing:
    # a pose after a gap must agree with where the vehicle was reckoned to be
    # the pose's age for the latency compensation: the link's smallest arrival -
    # capture seen (the transport on a common clock; holofc.control.latency)
    if not st.on_mocap(t_pose, pose.p_W, pose.q_WB, True, m.offset_ns * 1e-9):
        if core.sup.action is not _BLIND or core.plan is None:
            return
        t_tick = (t_ns - core.t0_ns) * 1e-9
        if t_tick < core.plan_t0_s + core.plan.duration_s - _BLIND_END_S:
            return
        # the blind landing ends here (the supervisor stops the motors on this tick): if
        # poses consistent with one another and with the gyros say the vehicle is still
        # in the air, it is landed on them instead (PoseEstimator.take_refused_track)
        fs = core.cfg.failsafe
        if not est.take_refused_track(t_pose, core.sup.home_z_m + 2.0 * fs.landed_height_m):
            return
        core.health.reference_done = False   # the landing is planned again from them
        core.event("mocap", f"blind landing's end: poses {est.reanchor_jump_m:.2f} m from "
                            "dead reckoning say airborne: landing on them")
    if est.reanchor_jump_m and core.sup.action.flying:
        # the poses agree with one another, not with the estimate: it was wrong (the
        # supervisor lands on it; a landing already under way is planned again from
        # where mocap says, so that its reference does not lie the jump away)
        core.health.mocap_jump = True
        core.mocap_jumps += 1
    if core.sup.action is _BLIND:
        # blind landing: the dead reckoning follows the poses that agree with it (the
        # landing goes on mocap once they have agreed for mocap_recover_s)
        core._last_pose = pose
        core.dr.start(t_pose, est.p_W, est.v_W, est.R_WB)
    elif core.dr.active:
        core.dr.stop()
        core.mocap_reseeds += 1
    if est.att_step:   # the tilt taken again with the IMU lost: no rate across the step
        est.att_step = False
        core.rates_from_pose._R = None
    core.rates_from_pose.on_pose(t_pose, est._R)
    core._lat_mocap_ns = t_arr_ns
    last = core._t_good_mocap_ns
    if last is None or t_arr_ns - last > 3 * core._mocap_period_ns:
        core._t_run_start_ns = t_arr_ns
    core._t_good_mocap_ns = t_arr_ns


def reacquire(core, t_ns: int) -> None:
    """On the ground only: poses arrive but none has passed the estimator's gate for
    mocap_stale_s (the vehicle was carried, mocap was recalibrated, the estimate was
    wrong): the estimator starts again from the next pose. In flight this never
    happens; there the failsafe lands blind instead."""
    seen, good = core._t_pose_seen_ns, core._t_good_mocap_ns
    if seen is None or t_ns - seen > 3 * core._mocap_period_ns:
        return  # no poses arriving: nothing to start from
    if good is not None and (t_ns - good) * 1e-9 <= core.cfg.failsafe.mocap_stale_s:
        return
    core.stack.estimator.reset()
    core.mocap_reacquired += 1
    core.event("mocap", "no pose passed the gate on the ground: estimator restarted")


def align_spin(core, tick: int) -> None:
    """Count which tick parity the IMU frames are consumed on; every 250 frames, send
    SPIN_CMD on the ticks of the winning parity (>= 80 %). A re-phase makes one spin
    interval 2 or 6 ms: harmless against the board's 100 ms timeout."""
    c = core._imu_parity
    c[tick & 1] += 1
    n = c[0] + c[1]
    if n < 250:
        return
    q = 0 if c[0] >= 0.8 * n else 1 if c[1] >= 0.8 * n else -1
    c[0] = c[1] = 0
    if q < 0 or q == core._spin_parity:
        return
    core._spin_parity = q
    core.spin_rephases += 1


#: the attitude loop's poles (20) per body axis x, y, z while the IMU is substituted, over
#: the nominal ones (K_w1 x l, K_w2 x l^2, K_w3 x l^3: a triple pole p goes to l p,
#: Hurwitz whatever l > 0). Yaw only: softening roll and pitch too lost more flights on
#: tools/imu_substitute_bench.py (seeds 0-35, position nominal: all axes 0.6 27/36,
#: 0.85 11/36, 1.2 17/36, against 2/36 nominal); yaw 0.6 lost 3/72 against 10/72.
SOFT_ATTITUDE_SCALE = (1.0, 1.0, 0.6)
#: the position loop's poles (18) likewise (attitude before position: the position loop
#: asks for less tilt while the attitude runs on stand-ins): with yaw 0.6, 0/72 lost
SOFT_POSITION_SCALE = 0.7
#: after the IMU returns, the nominal gains come back over this time, a step every
#: SOFT_BLEND_EVERY_S (a step of K_w excites the servo path; params_tx blends the same way)
SOFT_BLEND_S = 0.5
SOFT_BLEND_EVERY_S = 0.02
#: no flying tick for this long: the flight ended softened, the nominal gains at once
_FLIGHT_GAP_S = 0.1


def soft_gains(g: Gains, scale) -> Gains:
    """g with the attitude law's (20) poles scaled per body axis by scale[0:3] and the
    position law's (18) by scale[3] (all axes); k_H unchanged."""
    def sc(K, ls, n):
        return tuple(k * l ** n for k, l in zip(K, ls, strict=True))
    w, p = scale[0:3], (scale[3],) * 3
    return g.replace(K_w1=sc(g.K_w1, w, 1), K_w2=sc(g.K_w2, w, 2), K_w3=sc(g.K_w3, w, 3),
                     K_p1=sc(g.K_p1, p, 1), K_p2=sc(g.K_p2, p, 2), K_p3=sc(g.K_p3, p, 3))


def _toward(scale, s: float) -> tuple:
    """The scale a blend holds at s in [0, 1] (per loop and axis, linear in the pole)."""
    return tuple(l + s * (1.0 - l) for l in scale)


class ImuStandIn(Slotted):
    """The gains while the IMU is substituted (issue 21, campaign 21/112).

    On pose rates (12-18 ms late, 0.25 rad/s rms noise against the gyro's 0.024) and
    modelled tilts, the nominal attitude poles (18.5 /s) grow a yaw oscillation (2.2 Hz,
    to 3.2 rad/s at 0.82x pack voltage) that flips the vehicle after the IMU is back.
    Softer yaw and position poles while substituted (attitude before position),
    blended back to the nominal ones once it returns.
    nominal is None when nothing is softened. A set the ground sends meanwhile (the
    controller's gains are then not the ones this object applied) wins: softening
    ends, or starts again from the new set."""

    __slots__ = ("scale", "blend_s", "nominal", "applied", "t_back_s", "t_last_s",
                 "_t_next_s", "softened")

    def __init__(self, scale=None, blend_s: float = SOFT_BLEND_S):
        """scale: (x, y, z attitude, position) pole factors (None: the module's)."""
        if scale is None:
            scale = (*SOFT_ATTITUDE_SCALE, SOFT_POSITION_SCALE)
        self.scale = tuple(float(v) for v in scale)
        self.blend_s = blend_s
        self.nominal: Gains | None = None   # the gains to return to (None: not softened)
        self.applied: Gains | None = None   # the Gains object this object last set
        self.t_back_s: float | None = None  # when the IMU returned (None: substituted)
        self.t_last_s = 0.0        # the last flying tick seen
        self._t_next_s = 0.0       # next blend step
        self.softened = 0          # stalls flown on softened gains

    def on_substituted(self, ctrl, t_s: float) -> None:
        if self.scale == (1.0, 1.0, 1.0, 1.0):
            return
        g = ctrl.gains
        if self.nominal is None or g is not self.applied:
            self.nominal = g       # first substituted tick, or a new set from the ground
            self.softened += 1
            self._set(ctrl, soft_gains(g, self.scale))
        elif self.t_back_s is not None:  # back to the soft gains in a new stall
            self._set(ctrl, soft_gains(self.nominal, self.scale))
        self.t_back_s = None
        self.t_last_s = t_s

    def on_fresh(self, ctrl, t_s: float) -> None:
        """The IMU is fresh on a flying tick while softened: blend back."""
        nom = self.nominal
        if nom is None:
            return
        if ctrl.gains is not self.applied:     # the ground set gains: theirs stand
            self.nominal = None
            return
        if t_s - self.t_last_s > _FLIGHT_GAP_S:  # a new flight: nominal at once
            self._end(ctrl)
            return
        self.t_last_s = t_s
        if self.t_back_s is None:
            self.t_back_s = t_s
            self._t_next_s = t_s
        if t_s < self._t_next_s:
            return
        self._t_next_s = t_s + SOFT_BLEND_EVERY_S
        s = (t_s - self.t_back_s) / self.blend_s if self.blend_s > 0.0 else 1.0
        if s >= 1.0:
            self._end(ctrl)
            return
        self._set(ctrl, soft_gains(nom, _toward(self.scale, s)))

    def _set(self, ctrl, g) -> None:
        ctrl.set_gains(g)
        self.applied = g

    def _end(self, ctrl) -> None:
        if self.nominal is not None:
            self._set(ctrl, self.nominal)
        self.nominal = None


def imu_returned(core) -> None:
    """A flying tick on a fresh IMU after a substitution: the gains blend back."""
    core.imu_standin.on_fresh(core.stack.controller, core.t_s)


def substitute_imu(core, t_s: float, h) -> None:
    """The IMU is late: body rates from the poses, tilt angles from the servo model.

    A frozen alpha measurement would make the Smith predictor integrate a mismatch
    that is not there, and the loop diverges within half a second (offline realistic
    loop, 0.5 s stall: diverged at 0.4 s with the last measurement held; roll std
    0.009 rad with the model's delayed output, y_d of Fig. 11, in its place).
    """
    st = core.stack
    est = st.estimator
    if t_s - est.t_att_unmeasured_s <= _UNMEASURED_S:
        # the poses' attitude and tilt refused: their rates are differences of the
        # estimate itself (frozen at their last value); the model's (24) angular
        # acceleration from the commands propagates the last rates instead
        dt = core.period_ns * 1e-9
        wx, wy, wz = est._w
        ax, ay, az = st.controller.model.omega_dot_B.tolist()
        est.on_gyro(t_s, (wx + ax * dt, wy + ay * dt, wz + az * dt))
    elif h.mocap_age_s <= core._dr_after_s:
        est.on_gyro(t_s, core.rates_from_pose.omega_B_rad_s)
    sm = st.smith
    y_d = sm.delayed_model_alpha_rad if sm is not None else None  # y_d of Fig. 11
    st.alpha_meas_rad[:] = y_d if y_d is not None else st.out.alpha_des_rad
    est.t_gyro_lost_s = t_s   # attitude-refused poses give their tilt meanwhile
    core.imu_substituted_ticks += 1
    core.imu_standin.on_substituted(st.controller, t_s)


def dead_reckon(core, t_s: float) -> None:
    """No pose for a while: the estimate comes from the DeadReckoner (gyros, (24))."""
    st = core.stack
    dr = core.dr
    if not dr.active:
        st.estimator.fill(t_s, core.x)  # extrapolated over the gap so far (< 13 ms)
        dr.start(t_s, core.x.p_W, core.x.v_W, core.x.R_WB)
    else:
        a_W = st.controller.model.p_ddot_W
        if core.sup.action is _BLIND and dr.p[2] < core.sup.home_z_m + _BLIND_LOW_M:
            # a blind landing past its reckoned touchdown: the reckoning takes lift the
            # model does not give, growing at BLIND_LIFT_M_S3, so the position loop takes
            # that much thrust off and a vehicle the reckoning has lost (gusts, the
            # thrust map) sinks instead of climbing on the model's weight. A correct
            # reckoning is down already: its touchdown is unchanged
            t_low = dr.__dict__.setdefault("t_low_s", t_s)
            lift = min(BLIND_LIFT_M_S3 * (t_s - t_low), BLIND_LIFT_MAX_M_S2)
            a_W = (float(a_W[0]), float(a_W[1]), float(a_W[2]) + lift)
        elif "t_low_s" in dr.__dict__:
            del dr.__dict__["t_low_s"]
        dr.advance(t_s, st.estimator.omega_B, a_W)
    st.estimator.seed(t_s, dr.p, dr.v, dr.R)
