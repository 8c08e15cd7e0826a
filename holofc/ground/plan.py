"""`holofc plan FILE`: is a trajectory file flyable, where and why not, and its figures.

The same check the daemon runs before it flies a file (holofc.control.feasibility), on
the same fit (holofc.control.trajfile), from level hover at the first waypoint's
position (the daemon's flight starts from its own hover point: the approach to the
first pose is then a move as well, checked by the daemon). Exit codes: 0 feasible,
1 infeasible, 2 a file that cannot be read or fitted.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np

from holofc.control import feasibility, trajfile
from holofc.control.mission import trajectory_flight
from holofc.params import Params

__all__ = ["plan", "plot_plan", "cmd_plan", "format_plan"]


def plan(traj: trajfile.FileTrajectory, params: Params, volume_min_m, volume_max_m,
         ramp_s: float = 4.0, rate_hz: float = 100.0) -> feasibility.FeasibilityReport:
    """The feasibility report of traj flown from level hover at its first position."""
    flight = trajectory_flight(traj, traj.sample(0.0).p_W, ramp_s)
    limits = feasibility.limits_from(params, volume_min_m, volume_max_m)
    return feasibility.check(flight, params, limits, rate_hz, t_offset_s=flight.starts[-1])


def format_plan(name: str, traj, rep: feasibility.FeasibilityReport) -> str:
    m, L = rep.maxima, rep.limits
    wp = traj.waypoints
    lines = [f"{name}: {len(wp.t_s)} waypoints, {traj.duration_s:.2f} s, reference "
             f"{traj.continuity}: {'FEASIBLE' if rep.feasible else 'INFEASIBLE'}"]
    for v in rep.violations:
        lines.append(f"  - {v.why}")
    lines += [
        f"  tilt       max |alpha|     {m['tilt_abs_max_deg']:7.1f} deg   (end stops "
        f"{math.degrees(L.tilt_min_rad):.0f} .. {math.degrees(L.tilt_max_rad):.0f} deg)",
        f"  tilt rate  max             {m['tilt_rate_abs_max_rad_s']:7.2f} rad/s (limit "
        f"{L.tilt_rate_max_rad_s:g})",
        f"  spins      {m['wbar_min_rad_s']:6.0f} .. {m['wbar_max_rad_s']:6.0f} rad/s   "
        f"(limits {L.wbar_min_rad_s:g} .. {L.wbar_max_rad_s:g})",
        f"  spin rate  max             {m['spin_rate_abs_max_rad_s2']:7.0f} rad/s^2 (limit "
        f"{L.spin_rate_max_rad_s2:g})",
        f"  H          max             {m['H_max']:10.3g}  (limit {L.H_max:.3g})",
        f"  A S        min sigma ratio {m['sigma_ratio_min']:10.3g}  (limit "
        f"{L.sigma_ratio_min:g})",
        f"  volume     p in [{', '.join(f'{v:.2f}' for v in m['p_min_m'])}] .. "
        f"[{', '.join(f'{v:.2f}' for v in m['p_max_m'])}] m, allowed "
        f"{list(L.volume_min_m)} .. {list(L.volume_max_m)}",
    ]
    return "\n".join(lines)


def plot_plan(rep: feasibility.FeasibilityReport, out_dir, name: str = "plan") -> list[str]:
    """plan_path.png (the path and attitude) and plan_actuators.png (the predicted
    actuator traces against their limits; violations marked)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    tr, L = rep.traces, rep.limits
    t = np.asarray(tr["t_s"])
    p = np.asarray(tr["p_W"])
    bad_t = [v.t_s for v in rep.violations]
    paths = []

    fig, ax = plt.subplots(1, 3, figsize=(15, 4.5))
    ax[0].plot(p[:, 0], p[:, 1])
    lo, hi = L.volume_min_m, L.volume_max_m
    ax[0].plot([lo[0], hi[0], hi[0], lo[0], lo[0]], [lo[1], lo[1], hi[1], hi[1], lo[1]], "k--",
               lw=0.8, label="flight volume")
    ax[0].set_xlabel("x [m]")
    ax[0].set_ylabel("y [m]")
    ax[0].set_aspect("equal", adjustable="datalim")
    ax[0].set_title(f"{name}: path (top view)")
    ax[0].legend(loc="best", fontsize=8)
    for i, c in enumerate("xyz"):
        ax[1].plot(t, p[:, i], label=c)
    ax[1].set_xlabel("t [s] (0: first waypoint)")
    ax[1].set_ylabel("p_d [m]")
    ax[1].legend(fontsize=8)
    rpy = np.degrees(np.asarray(tr["rpy_rad"]))
    for i, c in enumerate(("roll", "pitch", "yaw")):
        ax[2].plot(t, rpy[:, i], label=c)
    ax[2].set_xlabel("t [s]")
    ax[2].set_ylabel("R_d as roll, pitch, yaw [deg]")
    ax[2].legend(fontsize=8)
    for a in ax[1:]:
        for tb in bad_t:
            a.axvline(tb, color="r", lw=0.8)
    fig.tight_layout()
    f = out / "plan_path.png"
    fig.savefig(f, dpi=100)
    plt.close(fig)
    paths.append(str(f))

    fig, ax = plt.subplots(3, 2, figsize=(13, 10), sharex=True)
    panels = [
        (ax[0, 0], np.degrees(tr["alpha_rad"]), "tilt alpha_i [deg]",
         (math.degrees(L.tilt_min_rad), math.degrees(L.tilt_max_rad))),
        (ax[0, 1], tr["alpha_rate_rad_s"], "tilt rate [rad/s]",
         (-L.tilt_rate_max_rad_s, L.tilt_rate_max_rad_s)),
        (ax[1, 0], tr["wbar_rad_s"], "spin |wbar_i| [rad/s]", (L.wbar_min_rad_s, L.wbar_max_rad_s)),
        (ax[1, 1], tr["wbar_rate_rad_s2"], "spin rate [rad/s^2]",
         (-L.spin_rate_max_rad_s2, L.spin_rate_max_rad_s2)),
    ]
    for a, y, label, (lo_, hi_) in panels:
        y = np.asarray(y)
        for i in range(y.shape[1]):
            a.plot(t, y[:, i], label=f"{i + 1}")
        a.axhline(lo_, color="k", ls="--", lw=0.8)
        a.axhline(hi_, color="k", ls="--", lw=0.8)
        a.set_ylabel(label)
        a.legend(fontsize=7, ncol=4)
    ax[2, 0].semilogy(t, np.maximum(np.asarray(tr["H"]), 1e-12))
    ax[2, 0].axhline(L.H_max, color="k", ls="--", lw=0.8)
    ax[2, 0].set_ylabel("null-space cost H (21)")
    ax[2, 1].semilogy(t, np.maximum(np.asarray(tr["sigma_ratio"]), 1e-16))
    ax[2, 1].axhline(L.sigma_ratio_min, color="k", ls="--", lw=0.8)
    ax[2, 1].set_ylabel("sigma_min / sigma_max of A S")
    for a in ax.ravel():
        for tb in bad_t:
            a.axvline(tb, color="r", lw=0.8)
    for a in ax[2]:
        a.set_xlabel("t [s] (0: first waypoint; before: the approach)")
    fig.suptitle(f"{name}: predicted actuators ({'feasible' if rep.feasible else 'INFEASIBLE'})")
    fig.tight_layout()
    f = out / "plan_actuators.png"
    fig.savefig(f, dpi=100)
    plt.close(fig)
    paths.append(str(f))
    return paths


def _volume(args) -> tuple[tuple, tuple]:
    from holofc.daemon.config import FailsafeSection, load_config

    # the one flight volume: [failsafe] volume_* (the daemon's config, else the defaults)
    fs = load_config(args.config).failsafe if args.config else FailsafeSection()
    return (tuple(args.volume_min) if args.volume_min else fs.volume_lo_m,
            tuple(args.volume_max) if args.volume_max else fs.volume_hi_m)


def cmd_plan(args, params) -> int:
    from holofc.params import ParamError

    params = params or Params()
    try:
        vmin, vmax = _volume(args)
        traj = trajfile.load(args.file)
    except (trajfile.TrajectoryFileError, ParamError) as exc:
        if args.json:
            print(json.dumps({"feasible": False, "reason": str(exc), "error": "file"}))
        print(f"holofc plan: {exc}", file=sys.stderr)
        return 2
    rep = plan(traj, params, vmin, vmax)
    paths = plot_plan(rep, args.out, Path(args.file).name) if args.out else []
    if args.json:
        d = rep.as_dict()
        d.update({"file": str(args.file), "sha256": traj.sha256,
                  "waypoints": len(traj.waypoints.t_s), "continuity": traj.continuity,
                  "figures": paths})
        print(json.dumps(d))
    else:
        print(format_plan(str(args.file), traj, rep))
        for p in paths:
            print(f"wrote {p}")
    return 0 if rep.feasible else 1
