"""The judge of a lockstep flight: what only the plant knows (the truth monitor), the
outcome against it, the flight log's fingerprint."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math

import numpy as np

from holofc import native as native_sel
from holofc.core.pipeline import FlightCore
from holofc.daemon.supervisor import Action
from holofc.model.so3 import quat_to_R_rows
from holofc.sim.lockstep.config import LockstepResult
from holofc.sim.world.world import EmulatedWorld


def rows_sha256(log_path: str) -> str:
    """sha256 of a flight log's rows: tick times, then each column (name, dtype, bytes)."""
    from holofc.flightlog import read_flightlog
    data = read_flightlog(log_path)
    h = hashlib.sha256(data.t_ns.astype("<i8").tobytes())
    for name in sorted(data.columns):
        col = data.columns[name]
        h.update(name.encode() + str(col.dtype).encode() + col.tobytes())
    return h.hexdigest()




class TruthMonitor:
    """What only the plant knows: tracking against the true state, attitude error, where
    and how fast the motors stopped, how hard the vehicle touched down."""

    LOC_ATTITUDE_RAD = 0.5       # the loss-of-control bounds
    LOC_STOP_HEIGHT_M = 0.3
    CRASH_SPEED_M_S = 2.5        # a touchdown faster than a 0.3 m free fall (2.4 m/s)
    CRASH_TILT_RAD = 0.5

    def __init__(self, world: EmulatedWorld, core: FlightCore):
        self.world, self.core = world, core
        nat = native_sel.native   # the errors compiled, or their definition
        self._errors = truth_errors_py if nat is None else nat.truth_errors
        self.ground_z = world.plant.ground_z_m
        self.max_att_err = 0.0
        self.t_max_att_err: float | None = None
        self.e_sum = 0.0
        self.e_max = 0.0
        self.n = 0
        self.eR_max = [0.0, 0.0, 0.0]
        self.airborne = False
        self.max_height = 0.0
        # (t_s, height_m, speed_m_s) when the motors stopped
        self.stop: tuple[float, float, float] | None = None
        self.touchdowns: list[tuple[float, float, float]] = []  # (t_s, vz m/s, tilt rad)
        self._prev_vz = 0.0
        self._prev_qxy = (0.0, 0.0)    # the quaternion's x, y before this step (its tilt)
        self._prev_ground = True
        self._k = 0

    def after_tick(self, t_s: float) -> None:
        core = self.core
        if not core.sup.action.flying:
            return
        self._k += 1
        if self._k % 5:          # every 5th tick (100 Hz) is plenty
            return
        ref = core.ref
        y = self.world.plant.y
        e = self._errors(y, ref.R_WD, ref.p_W)
        ang = e[0]
        if ang > self.max_att_err:
            self.max_att_err = ang
            self.t_max_att_err = t_s
        if core.phase == core.scenario and core.sup.action is Action.MISSION:
            en = e[1]
            self.e_sum += en
            self.n += 1
            if en > self.e_max:
                self.e_max = en
            m = self.eR_max
            for i in range(3):
                a = abs(e[2 + i])
                if a > m[i]:
                    m[i] = a

    def after_step(self, t_ns: int) -> None:
        w = self.world
        pl = w.plant
        y = pl.y.tolist()       # floats: one call where each y[i] read costs about as much
        z = y[2]
        h = z - (self.ground_z if self.ground_z is not None else 0.0)
        if h > 0.05:
            self.airborne = True
        if h > self.max_height:
            self.max_height = h
        if self.airborne and self.stop is None and not w.uc.motors_running():
            self.stop = (t_ns * 1e-9, h, math.sqrt(y[3] * y[3] + y[4] * y[4] + y[5] * y[5]))
        if self.ground_z is None:   # free flight: no touchdowns to judge
            return
        if pl.on_ground and not self._prev_ground:  # touched down in this step
            # the tilt before it: the angle between Z_B and Z_W, cos = R_33 = 1 - 2 (qx^2
            # + qy^2) (worked out here only, not every step)
            qx, qy = self._prev_qxy
            tilt = math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (qx * qx + qy * qy))))
            self.touchdowns.append((t_ns * 1e-9, -self._prev_vz, tilt))
        self._prev_ground = pl.on_ground
        self._prev_vz = y[5]
        self._prev_qxy = (y[7], y[8])


def truth_errors_py(y, R_WD, p_W) -> tuple[float, float, float, float, float]:
    """(angle of R_WB^T R_WD, |p_W - p|, e_R = 0.5 vee(M - M^T) of M = R_WB^T R_WD) on the
    plant's state y: the truth monitor's errors, the definition of _native.truth_errors."""
    y = y.tolist()
    R = quat_to_R_rows(y[6], y[7], y[8], y[9])
    D = np.ravel(R_WD).tolist()
    # cos of the angle of R^T R_d: (trace(R^T R_d) - 1) / 2, the trace a sum over R * R_d
    c = ((R[0] * D[0] + R[1] * D[1] + R[2] * D[2] + R[3] * D[3] + R[4] * D[4]
          + R[5] * D[5] + R[6] * D[6] + R[7] * D[7] + R[8] * D[8]) - 1.0) / 2.0
    px, py, pz = np.ravel(p_W).tolist()
    ex, ey, ez = px - y[0], py - y[1], pz - y[2]

    def m(a: int, b: int) -> float:   # (R^T R_d)[a, b]
        return R[a] * D[b] + R[3 + a] * D[3 + b] + R[6 + a] * D[6 + b]

    return (math.acos(max(-1.0, min(1.0, c))), math.sqrt(ex * ex + ey * ey + ez * ez),
            0.5 * (m(2, 1) - m(1, 2)), 0.5 * (m(0, 2) - m(2, 0)), 0.5 * (m(1, 0) - m(0, 1)))


def judge(cfg, core, world, script, mon, sim_s, event_list, until_s) -> LockstepResult:
    sup = core.sup
    events = [(e.t_s, e.kind, e.detail, e.state) for e in event_list]
    truth = {
        "position_error_m": {"mean": mon.e_sum / mon.n if mon.n else None,
                             "max": mon.e_max if mon.n else None},
        "orientation_error_rad": {"max_roll": mon.eR_max[0], "max_pitch": mon.eR_max[1],
                                  "max_yaw": mon.eR_max[2]},
        "attitude_error_max_rad": mon.max_att_err, "t_attitude_error_max_s": mon.t_max_att_err,
        "max_height_m": mon.max_height,
        "motors_stopped": None if mon.stop is None else
        {"t_s": mon.stop[0], "height_m": mon.stop[1], "speed_m_s": mon.stop[2]},
        "touchdowns": [{"t_s": t, "speed_m_s": v, "tilt_rad": a} for t, v, a in mon.touchdowns],
        "diverged": world.diverged,
    }
    faults = sorted(f.value for f in sup.faults)
    first_stop = first_stop_cause(event_list)
    # -- the outcome
    if world.diverged:
        outcome, reason = "lost_control", "the plant diverged"
    elif mon.max_att_err > TruthMonitor.LOC_ATTITUDE_RAD:
        outcome, reason = "lost_control", (f"attitude error {mon.max_att_err:.2f} rad at "
                                           f"{mon.t_max_att_err:.2f} s")
    elif mon.stop is not None and mon.stop[1] > TruthMonitor.LOC_STOP_HEIGHT_M:
        # (the fall that follows is the stop's; the campaign judges whether it was promised)
        outcome = "stopped_failsafe"
        reason = (f"motors stopped at {mon.stop[1]:.2f} m ({first_stop or 'no fault'})")
    elif any(v > TruthMonitor.CRASH_SPEED_M_S or a > TruthMonitor.CRASH_TILT_RAD
             for _, v, a in mon.touchdowns):
        t, v, a = max(mon.touchdowns, key=lambda x: x[1])
        outcome, reason = "lost_control", f"crash: touchdown at {v:.2f} m/s, tilt {a:.2f} rad"
    elif not script.flew:
        outcome = "not_flown"
        reason = ("arming refused: " + script.arm_refusals[-1] if script.arm_refusals
                  else f"never armed ({script.state})")
    elif script.state != "done" and script.t_end_s is None and until_s is None:
        outcome, reason = "lost_control", f"the flight did not end (script {script.state})"
    elif sup.failsafe_events or faults:
        outcome = "landed_failsafe"
        reason = "failsafe: " + ",".join(faults)
    else:
        outcome, reason = "completed", "mission complete"
    counters = {
        "world": world.counters(),
        "imu_decoder": core.imu.decoder.counters.as_dict(),
        "uc": core.uc.counters(),
        "mocap_rejected": dict(core.mocap.rejected),
        "estimator": dataclasses.asdict(core.stack.estimator.counters),
        "services": {"rejected": core.services.rejected, "refused": core.services.refused},
        "internal_errors": core.internal_errors,
        "failsafe_events": sup.failsafe_events,
        "faults": faults, "first_stop_cause": first_stop,
        "table_violations": sup.table_violations,
        "final_state": sup.state.name, "final_action": sup.action.name,
        "mocap_reseeds": core.mocap_reseeds,
        "imu_substituted_ticks": core.imu_substituted_ticks,
        "ticks": core.ticks,
    }
    return LockstepResult(outcome, reason, core.last_summary, truth, events, counters, sim_s,
                          config=cfg.as_dict())


def first_stop_cause(events) -> str | None:
    """The event that first stopped the motors in flight (a failsafe -> STOP), if any."""
    for e in events:
        if e.kind == "failsafe" and e.detail.endswith("-> STOP"):
            return e.detail
        if e.kind == "state" and e.detail.endswith(", STOP"):
            return e.detail
    return None


def result_digest(res: LockstepResult) -> str:
    """A short fingerprint of what a flight did (outcome, counters, figures)."""
    blob = json.dumps([res.outcome, res.counters, res.truth], sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]
