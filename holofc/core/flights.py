"""Starting flights: cmd/fly with a scenario or a trajectory file, and fly_mission.

A trajectory file is parsed, fitted and checked over the ticks after the request (one
stage a tick, holofc.control.trajfile and holofc.control.feasibility), so that no tick
holds the work of a whole file; the request's reply waits for the check. FlyJobs holds
that job and the trajectory being flown; the flight's own state (plan, reference,
scenario, statistics) is the core's (holofc.core.pipeline), which the tick reads.
"""

from __future__ import annotations

import json
import math

import numpy as np

from holofc.control import feasibility, trajfile
from holofc.control.mission import (
    MISSION_SCENARIOS,
    TRAJECTORY_PHASE,
    Mission,
    mission_for,
    mission_for_trajectory,
    trajectory_flight,
)
from holofc.control.tracking import Reference
from holofc.model.so3 import parse_attitude
from holofc.slotstate import Slotted, get_state, set_state

__all__ = ["FlyJobs"]


class FlyJobs(Slotted):
    """The flights of one core: its own state is the trajectory check under way (job)
    and the trajectory of the flight (trajectory)."""

    __slots__ = ("core", "job", "trajectory")

    def __init__(self, core):
        self.core = core
        # a trajectory file being checked before it flies (fly_trajectory): [stage, work,
        # trajectory, finish, mission, hover point, None]
        self.job: list | None = None
        self.trajectory: trajfile.FileTrajectory | None = None

    def cmd_fly(self, t_s: float, args: dict) -> tuple[bool, str]:
        core = self.core
        sup = core.sup
        why = sup.fly_check(core.health)
        if why:
            return False, why
        scenario = args["scenario"]
        if scenario not in MISSION_SCENARIOS:
            return False, f"scenario {scenario!r}: one of {', '.join(MISSION_SCENARIOS)}"
        mc = core.cfg.mission
        dur = args.get("duration_s")
        if dur is not None and dur > mc.max_duration_s:
            return False, (f"duration_s = {dur} s is above mission.max_duration_s = "
                           f"{mc.max_duration_s} s")
        att = None
        if args.get("attitude") is not None:
            if scenario != "hover":
                return False, "attitude applies to the hover scenario only"
            try:
                att = parse_attitude(args["attitude"])
            except ValueError as exc:
                return False, str(exc)
        start = core.stack.estimator.p_W.copy()
        try:
            mission = mission_for(scenario, start, height_m=mc.height_m, idle_s=mc.idle_s,
                                  takeoff_s=mc.takeoff_s, settle_s=mc.settle_s,
                                  ramp_s=mc.ramp_s, duration_s=dur, attitude=att,
                                  land_s=mc.land_s)
        except ValueError as exc:
            return False, str(exc)
        return self.fly_mission(t_s, scenario, mission, start + np.array([0.0, 0.0, mc.height_m]))

    def fly_trajectory(self, text: str, finish) -> None:
        """cmd/fly with a trajectory file (docs/trajectories.md): parsed here, fitted over
        the next ticks (one stage a tick: holofc.control.trajfile.FileTrajectory.staged),
        then checked through the model and the allocation (holofc.control.feasibility),
        check_samples_per_tick samples a tick, and flown if it passes; finish(ok, reason,
        verdict) replies then (the reply waits for the check)."""
        core = self.core
        why = core.sup.fly_check(core.health)
        if not why and self.job is not None:
            why = "a trajectory is being checked already"
        mc = core.cfg.mission
        if not why and len(text.encode()) > mc.max_trajectory_bytes:
            why = (f"trajectory: {len(text.encode())} bytes, more than "
                   f"mission.max_trajectory_bytes = {mc.max_trajectory_bytes}")
        if why:
            core.event("cmd", f"fly: refused: {why}")
            finish(False, why, None)
            return
        # parsed over the next ticks too (trajfile.PARSE_LINES_PER_STAGE lines a tick:
        # a 2000-line file parsed in one tick held it ~6-8 ms)
        self.job = ["parse", trajfile.parse_staged(text, "trajectory"), None, finish,
                         None, None, None]

    def _start_fit(self, wp, finish) -> None:
        """The parse is done: the duration limit, then the fit over the next ticks."""
        core = self.core
        mc = core.cfg.mission
        if wp.t_s[-1] > mc.max_duration_s:
            self.job = None
            why = (f"trajectory lasts {wp.t_s[-1]} s, more than mission.max_duration_s = "
                   f"{mc.max_duration_s} s")
            core.event("cmd", f"fly: refused: {why}")
            finish(False, why, None)
            return
        traj, stages = trajfile.FileTrajectory.staged(wp)
        self.job = ["fit", stages, traj, finish, None, None, None]
        core.event("cmd", f"fly: trajectory {wp.sha256[:12]} ({len(wp.t_s)} waypoints, "
                          f"{wp.t_s[-1]:.1f} s): fitting and checking")

    def advance(self, t_s: float) -> None:
        core = self.core
        try:
            self._job_step(t_s)
        except Exception as exc:  # a bug in the fit or the check: refused, counted; the
            # motors stay as they are (an internal error in step() would stop them)
            finish = self.job[3] if self.job is not None else None
            self.job = None
            core.internal_errors += 1
            core.last_internal_error = f"{type(exc).__name__}: {exc}"
            why = f"internal error checking the trajectory: {type(exc).__name__}: {exc}"
            core.event("error", f"fly: {why}")
            if finish is not None:
                finish(False, why, None)

    def fly_after_ident(self, args: dict, finish) -> None:
        """cmd/fly with a scenario while the pre-takeoff servo identification runs: taken
        (and replied to) at the tick it ends (servo_adapt.ServoPreflightIdent)."""
        self.job = ["ident", args, None, finish, None, None, None]

    def _job_step(self, t_s: float) -> None:
        core = self.core
        job = self.job
        assert job is not None   # (called only while a job runs)
        kind, work, traj, finish = job[0], job[1], job[2], job[3]
        if kind == "ident":   # waiting for the servo identification (fly_after_ident)
            si = core.servo_ident
            if si is not None and si.result is None and core.sup.state.name == "ARMED":
                return
            self.job = None
            ok, why = self.cmd_fly(t_s, work)
            core.event("cmd", f"fly: {'ok' if ok else 'refused'}{': ' + why if why else ''}")
            finish(ok, why, None)
            return
        if kind == "parse":   # one stage of the parse a tick
            try:
                next(work)
                return
            except StopIteration as stop:
                self._start_fit(stop.value, finish)
                return
            except trajfile.TrajectoryFileError as exc:
                self.job = None
                core.event("cmd", f"fly: refused: {exc}")
                finish(False, str(exc), None)
                return
        if kind == "fit":   # one stage of the fit a tick
            try:
                next(work)
                return
            except StopIteration:
                pass
            except trajfile.TrajectoryFileError as exc:
                self.job = None
                core.event("cmd", f"fly: refused: {exc}")
                finish(False, str(exc), None)
                return
            mc = core.cfg.mission
            start = core.stack.estimator.p_W.copy()
            hover = start + np.array([0.0, 0.0, mc.height_m])
            mission = mission_for_trajectory(traj, start, height_m=mc.height_m,
                                             idle_s=mc.idle_s, takeoff_s=mc.takeoff_s,
                                             settle_s=mc.settle_s, ramp_s=mc.ramp_s,
                                             land_s=mc.land_s)
            flight = trajectory_flight(traj, hover, mc.ramp_s)
            limits = feasibility.limits_from(core.params, core._vol_lo, core._vol_hi)
            check = feasibility.FeasibilityCheck(flight, core.params, limits,
                                                 t_offset_s=flight.starts[-1])
            self.job = ["check", check, traj, finish, mission, hover, None]
            return
        check, mission, hover = work, job[4], job[5]
        if not check.advance(core.cfg.mission.check_samples_per_tick):
            return
        self.job = None
        rep = check.report()
        if not rep.feasible:
            why = f"infeasible: {rep.reason}"
            core.event("cmd", f"fly: refused: {why}")
            finish(False, why, rep.as_dict())
            return
        ok, why = self.fly_mission(t_s, TRAJECTORY_PHASE, mission, hover)
        if ok:
            self.trajectory = traj
            # the file flown, as it was sent: a metadata record of the flight log
            # (docs/trajectories.md); the shell writes it with this tick's row
            wp = traj.waypoints
            core._out.log_metadata.append(("holofc_trajectory", {
                "t_s": repr(t_s), "sha256": wp.sha256, "csv": wp.text,
                "hover_p_W": json.dumps(np.asarray(hover).tolist()),
                "feasibility": json.dumps(rep.as_dict())}))
        core.event("cmd", f"fly: {'ok' if ok else 'refused'}{': ' + why if why else ''}")
        finish(ok, why, rep.as_dict())

    def fly_mission(self, t_s: float, scenario: str, mission: Mission, hover_p_W) -> tuple:
        """Start a flight on a prepared Mission (cmd/fly builds one from the scenario; the
        offline simulator passes the paper's trajectory as it is): the supervisor's fly
        checks, then (27), the Smith predictor and the flight statistics start."""
        core = self.core
        why = (core.sup.fly_check(core.health) or core.servo_ident_refusal()
               or self._volume_check(mission))
        if why:
            return False, why
        ok, why = core.sup.fly(t_s, core.health)
        if not ok:
            return ok, why
        self._begin_flight(t_s, scenario, mission, hover_p_W)
        return True, ""

    def _volume_check(self, mission: Mission) -> str | None:
        """The mission's reference inside the flight volume, sampled every 0.1 s (at most
        2000 samples, ~20 ms for the longest mission): None, or the first point outside."""
        core = self.core
        fs = core.cfg.failsafe
        dur = mission.duration_s
        n = max(2, min(2000, int(math.ceil(dur / 0.1)) + 1))
        ref = Reference()
        for k in range(n):
            t = dur * k / (n - 1)
            mission.sample(t, ref)
            why = fs.outside_volume(ref.p_W.tolist())
            if why:
                return (f"the mission's reference leaves the flight volume at t = {t:.2f} s: "
                        f"{why} ([failsafe] volume_*)")
        return None

    def _begin_flight(self, t_s: float, scenario: str, mission: Mission, hover_p_W) -> None:
        core = self.core
        core.scenario = scenario
        core._out.flight_started = True
        core.hover_p_W = np.asarray(hover_p_W, dtype=float)
        st = core.stack
        st.start()  # (27) and the Smith predictor from the measured tilt angles
        core.ref = Reference()
        core._set_plan(mission, t_s)
        core.flight.reset(scenario, t_s)
        dc = core.imu.decoder.counters
        est = st.estimator
        est.reset_stats()
        core.flight.start_counts = {
            "imu_ok": dc.ok, "imu_data": core.imu.n_data, "imu_crc": dc.crc_errors,
            "imu_lost": dc.lost, "uc_sent": core.uc.frames_sent,
            "mocap_acc": est.counters.accepted,
            "mocap_rej": est.counters.rejected + core.mocap.n_rejected,
            "failsafe": core.sup.failsafe_events}


    # -- state (holofc.core.corestate) ---------------------------------------------------
    def __getstate__(self) -> dict:
        state = get_state(self)
        del state["core"]           # set again by the core's __setstate__
        state["job"] = None         # a check under way replies through a closure
        return state

    def __setstate__(self, state: dict) -> None:
        set_state(self, state)
        self.core = None            # the core's __setstate__ sets it
