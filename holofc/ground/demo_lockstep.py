"""holofc demo --lockstep: the demo's flight in lockstep (holofc.sim.lockstep), judged
against the demo's verdicts (holofc.verdicts), its report and figures.

The ground side of the lockstep flight: the simulator flies, this module judges and
reports, so that the simulator imports nothing of the ground station's.
"""

from __future__ import annotations

import json
import math
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from holofc.ground.demo_report import firmware_line
from holofc.ground.plot import PlotError, plot_flightlog
from holofc.params import Params
from holofc.sim.lockstep import LockstepConfig, default_duration_s, run_lockstep
from holofc.verdicts import ATTITUDE_LIMIT_RAD, TRACKING_LIMIT_M

__all__ = ["lockstep_demo", "format_lockstep_report", "json_safe"]


def lockstep_demo(scenario: str, duration_s: float | None, seed: int, params: Params,
                  keep_dir: str | None = None, failsafe: dict | None = None,
                  realism=None, boards: str = "python", trajectory: str | None = None) -> dict:
    """The demo's flight in lockstep: the report holofc demo --lockstep prints (the flight
    log's sha256 in it: the same seed and parameters give the same file). trajectory: a
    trajectory file's text, flown instead of the scenario (scenario "trajectory")."""
    if trajectory is not None:
        scenario, duration_s = "trajectory", None
    tmp = None
    if keep_dir is None:
        tmp = tempfile.TemporaryDirectory(prefix="holofc-lockstep-")
        run_dir = Path(tmp.name)
    else:
        run_dir = Path(keep_dir)
        run_dir.mkdir(parents=True, exist_ok=True)
    log_path = str(run_dir / f"lockstep-{scenario}-seed{seed}.mcap")
    cfg = LockstepConfig(scenario=scenario, duration_s=duration_s, seed=seed,
                         log_path=log_path, failsafe=dict(failsafe or {}), realism=realism,
                         boards=boards, trajectory=trajectory)
    t0 = time.perf_counter()
    cpu0 = time.process_time()
    res = run_lockstep(cfg, params)
    wall = time.perf_counter() - t0
    cpu = time.process_time() - cpu0
    truth = res.truth
    s = res.summary or {}
    tp = truth["position_error_m"]
    eR = truth["orientation_error_rad"]
    report: dict[str, Any] = {"mode": "lockstep", "boards": boards, "scenario": scenario,
                              "seed": seed, "realism": res.world.realism.name,
                              "scenario_requested_s": duration_s
                              if duration_s is not None
                              else default_duration_s(scenario, trajectory)}
    report.update(s)
    report.update({
        "outcome": res.outcome, "reason": res.reason, "truth": truth,
        "events": [{"t_s": t, "kind": k, "detail": d, "state": st}
                   for t, k, d, st in res.events],
        "counters": res.counters,
        # CPU time too: on a shared machine the wall clock counts the other processes
        "lockstep": {"sim_s": res.sim_s, "wall_s": wall, "cpu_s": cpu,
                     "realtime_factor": res.sim_s / wall if wall > 0 else None,
                     "realtime_factor_cpu": res.sim_s / cpu if cpu > 0 else None},
        "log_path": log_path if keep_dir else None, "log_sha256": res.log_sha256,
        "rows_sha256": res.rows_sha256,
        "checks": {
            "flew_and_landed": res.outcome == "completed",
            "no_failsafe": not res.counters["faults"] and res.counters["failsafe_events"] == 0,
            "tracking_truth": tp["mean"] is not None and tp["mean"] < TRACKING_LIMIT_M,
            "attitude_truth": max(eR.values()) < ATTITUDE_LIMIT_RAD,
            "no_internal_error": res.counters["internal_errors"] == 0,
        },
    })
    report["passed"] = all(report["checks"].values())
    if keep_dir:
        try:
            report["figures"] = [str(p) for p in plot_flightlog(
                log_path, str(run_dir / "figures"), scenario=scenario)]
        except PlotError as exc:
            report["figures_error"] = str(exc)
        (run_dir / "report.json").write_text(json.dumps(json_safe(report), indent=1) + "\n")
    if tmp is not None:
        tmp.cleanup()
    return report


def json_safe(o):
    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if isinstance(o, dict):
        return {str(k): json_safe(v) for k, v in o.items()}
    if isinstance(o, list | tuple):
        return [json_safe(v) for v in o]
    if isinstance(o, np.generic):
        return json_safe(o.item())
    return o


def format_lockstep_report(r: dict) -> str:
    t = r["truth"]
    failed = [k for k, v in r["checks"].items() if not v]
    ls = r["lockstep"]

    def mm(d, k):
        v = d.get(k) if d else None
        return "-" if v is None else f"{v * 1e3:.1f}"

    est = r.get("position_error_m") or {}
    eR = r.get("orientation_error_rad") or {}
    lines = [
        f"holofc demo --lockstep{' --boards firmware' if r.get('boards') == 'firmware' else ''}"
        f": {r['scenario']}, seed {r['seed']}, "
        f"{r['scenario_requested_s']:.1f} s of scenario: "
        + ("PASSED" if r["passed"] else f"FAILED ({', '.join(failed)})"),
        f"  outcome {r['outcome']}: {r['reason']}",
        "  tracking over the scenario      estimate          truth (plant)",
    ]
    for stat in ("mean", "max"):
        lines.append(f"    position error {stat:<4} [mm]     {mm(est, stat):<17} "
                     f"{mm(t['position_error_m'], stat)}")
    for axis in ("roll", "pitch", "yaw"):
        a = eR.get("max_" + axis)
        lines.append(f"    orientation error [rad] {axis:<5} "
                     f"{'-' if a is None else f'{a:.3f}':<17} "
                     f"{t['orientation_error_rad']['max_' + axis]:.3f}")
    c = r["counters"]
    lines += [
        f"  links: IMU frames ok {c['imu_decoder'].get('ok')}, CRC errors "
        f"{c['imu_decoder'].get('crc_errors')}, lost {c['imu_decoder'].get('lost')}; uC frames "
        f"sent {c['uc'].get('frames_sent')}; mocap rejected {sum(c['mocap_rejected'].values())}",
        f"  failsafe events {c['failsafe_events']}; faults {c['faults'] or 'none'}",
        *([f"  boards: {firmware_line(c['world'])}"] if r.get("boards") == "firmware" else []),
        f"  virtual time {ls['sim_s']:.1f} s in {ls['wall_s']:.1f} s wall "
        f"({ls['cpu_s']:.1f} s CPU): {ls['realtime_factor']:.1f}x real time "
        f"({ls['realtime_factor_cpu']:.1f}x by CPU time)",
        f"  flight log sha256 {r['log_sha256']} (rows {r.get('rows_sha256')})"
        + (f" ({r['log_path']})" if r.get("log_path") else " (removed: --keep DIR keeps it)"),
    ]
    if r.get("figures"):
        lines.append(f"  figures {', '.join(r['figures'])}")
    return "\n".join(lines)
