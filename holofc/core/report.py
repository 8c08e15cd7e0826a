"""What the flight core tells the ground: the flight's summary and telemetry/state.

Functions of the core's state (no state of their own), called off the tick's hot path:
at the end of a flight (end_flight, summary) and at the telemetry rate (state_obj,
holofc.daemon.loop publishes it with the shell's own figures added).
"""

from __future__ import annotations

from holofc.core.inout import UC_STATE_NAMES
from holofc.model.so3 import rpy_from_R

__all__ = ["end_flight", "summary", "phase_report", "state_obj"]

_ZERO4 = [0.0, 0.0, 0.0, 0.0]


def end_flight(core) -> None:
    """A flight ended (landed, failsafe stop, kill): its summary goes out."""
    s = summary(core)
    core.last_summary = s
    core._out.summary = s
    core.event("summary", f"{s['scenario']}: {s['duration_s']:.1f} s, mean error "
                          f"{s['position_error_m']['mean']:.4f} m")


def summary(core) -> dict:
    """The flight's summary as far as the core knows it (the shell adds timing)."""
    fl = core.flight
    start = fl.start_counts
    dc = core.imu.decoder.counters
    est = core.stack.estimator
    s = {"scenario": fl.scenario, "duration_s": core.t_s - fl.t_start_s}
    s.update(fl.errors())
    s.update({
        "imu_frames": {"ok": dc.ok - start.get("imu_ok", 0),
                       "imu_data": core.imu.n_data - start.get("imu_data", 0),
                       "crc_errors": dc.crc_errors - start.get("imu_crc", 0),
                       "lost": dc.lost - start.get("imu_lost", 0)},
        "uc_frames_sent": core.uc.frames_sent - start.get("uc_sent", 0),
        "mocap_samples": {
            "accepted": est.counters.accepted - start.get("mocap_acc", 0),
            "rejected": (est.counters.rejected + core.mocap.n_rejected
                         - start.get("mocap_rej", 0))},
        "failsafe_events": core.sup.failsafe_events - start.get("failsafe", 0),
        "faults": sorted(f.value for f in core.sup.faults),
        "final_state": core.sup.state.name,
        "imu_phase": phase_report(core),
        "estimator_status": est.status(),
    })
    return s


def phase_report(core) -> dict:
    pl = core.phase_lock
    if pl is None:
        return {"locked": False}
    return {"locked": True, "target_us": pl.target_ns / 1e3, "shifts": pl.shifts,
            "shifted_us": pl.shifted_ns / 1e3,
            "lag_median_us": None if pl.last_median_ns < 0 else pl.last_median_ns / 1e3}


def state_obj(core) -> dict:
    """telemetry/state as far as the core knows it (the shell adds loop timing, GC)."""
    st = core.stack
    sup = core.sup
    flying = sup.action.flying
    est = st.estimator
    x = st.x
    h = core.health
    c = st.out.control
    imu_c = core.imu.counters()
    imu_c["up"] = core.imu.up
    imu_c["substituted_ticks"] = core.imu_substituted_ticks
    uc_c = core.uc.counters()
    uc_c["up"] = core.uc.up
    uc_c["state"] = UC_STATE_NAMES.get(core.uc.state, "UNKNOWN")
    uc_c["vbat_V"] = core.health.vbat_V
    uc_c["rc_kill"] = core.health.rc_kill
    uc_c["spin_rephases"] = core.spin_rephases
    return {
        "t_s": core.t_s,
        "state": sup.state.name,
        "action": sup.action.name,
        "phase": core.phase,
        "p_W": (x.p_W if flying else est.p_W).tolist(),
        "v_W": (x.v_W if flying else est.v_W).tolist(),
        "rpy": list(rpy_from_R(x.R_WB if flying else est.R_WB)),
        "omega_B": est.omega_B.tolist(),
        "p_d_W": core.ref.p_W.tolist() if flying else None,
        "e_P_W": c.e_P_W.tolist() if flying else None,
        "e_R": c.e_R.tolist() if flying else None,
        "alpha": st.alpha_meas_rad.tolist(),
        "alpha_cmd": list(core._cmd_alpha),
        "wbar": st.wbar_meas_rad_s.tolist(),
        "wbar_cmd": list(core._cmd_wbar) if flying else list(_ZERO4),
        "H": c.H if flying else None,
        "saturation": c.saturation if flying else 0,
        "links": {"imu": imu_c, "uc": uc_c},
        "mocap": {"accepted": est.counters.accepted,
                  "rejected": est.counters.rejected + core.mocap.n_rejected,
                  "rejected_by_reason": dict(
                      core.mocap.rejected, nonfinite=est.counters.rejected_nonfinite,
                      estimator_out_of_order=est.counters.rejected_out_of_order,
                      jump=est.counters.rejected_jump,
                      estimator_invalid=est.counters.rejected_invalid),
                  "age_ms": h.mocap_age_s * 1e3, "reseeded": core.mocap_reseeds,
                  "dead_reckoning": core.dr.active},
        "estimator_status": est.status(),
        "thrust_frac": _thrust_frac(core) if flying else 0.0,
        "faults": sorted(f.value for f in sup.faults),
        "failsafe_events": sup.failsafe_events,
        "refused": core.requests.services.refused,
        "zenoh_rejected": core.requests.services.rejected,
        "param_gen": core.param_gen,
        "internal_errors": core.internal_errors,
        "servo_ident": servo_ident_obj(core),
    }


def _thrust_frac(core) -> float:
    """The last finite command's thrust over the weight (sum wbar_cmd^2 / the hover's;
    tilts ~0 on the ground) into core.health.thrust_frac: for telemetry only (the
    supervisor does not read it), so at telemetry's rate, not on every tick."""
    wc = core._cmd_wbar
    h = core.health
    h.thrust_frac = (wc[0] * wc[0] + wc[1] * wc[1] + wc[2] * wc[2]
                     + wc[3] * wc[3]) / core._w2_hover
    return h.thrust_frac


def servo_ident_obj(core) -> dict:
    """The pre-takeoff servo identification of this arming (holofc.control.servo_adapt):
    state "off" (none), "running", "ok" or "refused", with its fit."""
    si = core.servo_ident
    if si is None:
        return {"state": "off"}
    r = si.result
    if r is None:
        return {"state": "running"}
    return {"state": "ok" if r["ok"] else "refused", "k": r["k"],
            "delay_ms": r["delay_s"] * 1e3, "rms_mrad": r["rms_rad"] * 1e3,
            "pole_scale": getattr(core.stack, "ident_pole_scale", None),
            "reason": r["reason"]}
