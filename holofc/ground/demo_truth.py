"""holofc demo's truth against the reference: the daemon's reference from its flight log
(or its telemetry), the emulator's true poses, the tracking and attitude errors.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

# -- truth vs reference -------------------------------------------------------------------


def _vec3(v: Any) -> list[float] | None:
    if isinstance(v, list) and len(v) == 3 and all(isinstance(x, int | float) for x in v):
        return [float(x) for x in v]
    return None


@dataclass
class ReferenceTrack:
    """The daemon's reference over the scenario segment, on CLOCK_MONOTONIC seconds."""

    t_s: np.ndarray
    p_d_W: np.ndarray                  # (n, 3)
    R_d: np.ndarray | None             # (n, 3, 3), or None when the source has no attitude
    source: str


def _R_from_rpy(rpy: np.ndarray) -> np.ndarray:
    """R = R_z(yaw) R_y(pitch) R_x(roll) for each row (the log's and rpy_from_R's order)."""
    from holofc.model.so3 import rot_x, rot_y, rot_z

    return np.array([rot_z(y) @ rot_y(p) @ rot_x(r) for r, p, y in rpy])


def reference_from_log(path: str, scenario: str) -> ReferenceTrack | None:
    """The reference from the daemon's flight log (500 Hz, p_d and R_d, tick times)."""
    from holofc.daemon.logrow import PHASE_CODES
    from holofc.flightlog import read_flightlog

    try:
        log = read_flightlog(path)
        p_d = np.column_stack([log[f"pd_{a}"] for a in "xyz"])
        rpy_d = np.column_stack([log[f"rpyd_{a}"] for a in ("roll", "pitch", "yaw")])
        # the scenario's rows that have a reference: after a failsafe STOP the phase name
        # stays but p_d is NaN, which made every error NaN (reported as null)
        sel = ((log["phase"] == PHASE_CODES[scenario]) & np.all(np.isfinite(p_d), axis=1)
               & np.all(np.isfinite(rpy_d), axis=1))
        p_d, rpy_d = p_d[sel], rpy_d[sel]
    except (OSError, ValueError, KeyError):
        return None
    if sel.sum() < 2:
        return None
    return ReferenceTrack(log.t_ns[sel] / 1e9, p_d, _R_from_rpy(rpy_d), "flight log")


def reference_from_telemetry(states: list[tuple[float, dict]],
                             scenario: str) -> ReferenceTrack | None:
    """The reference from telemetry/state (50 Hz p_d_W), timed by when it arrived here:
    on the loopback that is within a fraction of a millisecond of the tick."""
    rows = [(t_recv, _vec3(tel.get("p_d_W"))) for t_recv, tel in states
            if tel.get("phase") == scenario]
    rows = [r for r in rows if r[1] is not None]
    if len(rows) < 2:
        return None
    return ReferenceTrack(np.array([r[0] for r in rows]), np.array([r[1] for r in rows]),
                          None, "telemetry")


def truth_errors(ref: ReferenceTrack | None, truth: list, scenario: str) -> dict:
    """Errors of the emulator's true pose against the daemon's reference, over the scenario.

    Truth t_ns and the reference's times are both CLOCK_MONOTONIC: p_d is interpolated
    linearly at each truth instant (the reference is C^3 and sampled at 50-500 Hz, so the
    chord error is far below a millimetre); e_R (19) uses the nearest R_d.
    """
    out: dict[str, Any] = {"samples": 0, "position_error_m": None,
                           "orientation_error_rad": None,
                           "reference": None if ref is None else ref.source}
    if ref is None or not truth:
        out["note"] = (f"no {scenario} segment in the daemon's reference" if ref is None
                       else "no truth samples received")
        return out
    t_tr = np.array([s.t_ns / 1e9 for s in truth])
    idx = np.nonzero((t_tr >= ref.t_s[0]) & (t_tr <= ref.t_s[-1]))[0]
    if idx.size == 0:
        out["note"] = "truth and reference times do not overlap"
        return out
    p_tr = np.array([truth[i].p_W for i in idx])
    p_d = np.column_stack([np.interp(t_tr[idx], ref.t_s, ref.p_d_W[:, a]) for a in range(3)])
    e = np.linalg.norm(p_d - p_tr, axis=1)
    out["samples"] = int(idx.size)
    out["position_error_m"] = {"mean": float(e.mean()), "max": float(e.max())}
    if ref.R_d is None:
        out["note"] = "this reference has no attitude: orientation vs truth not computed"
        return out
    from holofc.model.so3 import quat_to_R

    j = np.clip(np.searchsorted(ref.t_s, t_tr[idx]), 0, len(ref.t_s) - 1)
    eR = np.empty((idx.size, 3))
    for n, (i, k) in enumerate(zip(idx, j, strict=True)):
        R, Rd = quat_to_R(truth[i].q_WB), ref.R_d[k]
        E = R.T @ Rd - Rd.T @ R  # (19): e_R = 1/2 [R^T R_d - R_d^T R]_v
        eR[n] = (0.5 * E[2, 1], 0.5 * E[0, 2], 0.5 * E[1, 0])
    m = np.abs(eR).max(axis=0)
    out["orientation_error_rad"] = {"max_roll": float(m[0]), "max_pitch": float(m[1]),
                                    "max_yaw": float(m[2])}
    return out


def save_truth(path: Path, truth: list) -> str:
    """The emulator's truth samples as arrays (t_ns, t_emu_s, p_W, v_W, q_WB, omega_B,
    alpha_rad, wbar_rad_s, uc_state, on_ground), for analysis next to the flight log."""
    np.savez(path, t_ns=np.array([s.t_ns for s in truth], dtype=np.int64),
             t_emu_s=np.array([s.t_emu_s for s in truth]),
             p_W=np.array([s.p_W for s in truth]), v_W=np.array([s.v_W for s in truth]),
             q_WB=np.array([s.q_WB for s in truth]),
             omega_B=np.array([s.omega_B for s in truth]),
             alpha_rad=np.array([s.alpha_rad for s in truth]),
             wbar_rad_s=np.array([s.wbar_rad_s for s in truth]),
             uc_state=np.array([int(s.uc_state) for s in truth]),
             on_ground=np.array([s.on_ground for s in truth]))
    return str(path)
