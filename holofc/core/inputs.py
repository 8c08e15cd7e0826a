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

__all__ = ["on_link", "on_pose", "reacquire", "align_spin", "substitute_imu", "dead_reckon"]

_BLIND = Action.BLIND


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
        return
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


def substitute_imu(core, t_s: float, h) -> None:
    """The IMU is late: body rates from the poses, tilt angles from the servo model.

    A frozen alpha measurement would make the Smith predictor integrate a mismatch
    that is not there, and the loop diverges within half a second (offline realistic
    loop, 0.5 s stall: diverged at 0.4 s with the last measurement held; roll std
    0.009 rad with the model's delayed output, y_d of Fig. 11, in its place).
    """
    st = core.stack
    if h.mocap_age_s <= core._dr_after_s:
        st.estimator.on_gyro(t_s, core.rates_from_pose.omega_B_rad_s)
    sm = st.smith
    y_d = sm.delayed_model_alpha_rad if sm is not None else None  # y_d of Fig. 11
    st.alpha_meas_rad[:] = y_d if y_d is not None else st.out.alpha_des_rad
    core.imu_substituted_ticks += 1


def dead_reckon(core, t_s: float) -> None:
    """No pose for a while: the estimate comes from the DeadReckoner (gyros, (24))."""
    st = core.stack
    dr = core.dr
    if not dr.active:
        st.estimator.fill(t_s, core.x)  # extrapolated over the gap so far (< 13 ms)
        dr.start(t_s, core.x.p_W, core.x.v_W, core.x.R_WB)
    else:
        dr.advance(t_s, st.estimator.omega_B, st.controller.model.p_ddot_W)
    st.estimator.seed(t_s, dr.p, dr.v, dr.R)
