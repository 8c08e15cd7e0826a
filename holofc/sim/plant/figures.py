"""Figures in the style of the paper's (Figs. 13-20) and the time series on disk.

draw_figures is the one drawing of a flight's figure set: the offline simulator's runs
and, through holofc.ground.plot, the flight logs (which add their states and phases).
"""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np

from holofc import figstyle
from holofc.sim.plant.closed_loop import SimResult

__all__ = ["write_outputs", "draw_figures"]

_RPY = ("roll", "pitch", "yaw")


def write_outputs(result: SimResult, out_dir: str | Path, fmt: str = "csv") -> list[Path]:
    """Write traces (CSV, NPZ, or none), the summary (JSON) and PNG figures; return paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    stem = f"{result.config.scenario}_{result.config.mode}"
    paths = []
    if fmt == "none":
        pass
    elif fmt == "npz":
        p = out / f"{stem}.npz"
        np.savez_compressed(p, columns=np.array(result.columns), data=result.data)
    else:
        p = out / f"{stem}.csv"
        with p.open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(result.columns)
            w.writerows(result.data.tolist())
    if fmt != "none":
        paths.append(p)
    p = out / f"{stem}_summary.json"
    p.write_text(json.dumps(result.summary, indent=2, default=float) + "\n")
    paths.append(p)
    paths += draw_figures(result, out, stem)
    return paths


def draw_figures(r, out: Path, stem: str, states=(), phases=()) -> list[Path]:
    """The simulator's figures of r (a SimResult or FigureData), in holofc's figure style,
    with the flight's states and phases marked and robust y limits; return the paths."""
    c = figstyle.COLORS
    t = r.col("t")
    title = f"{r.config.scenario} ({r.config.mode})"
    paths = []

    def panel(ax, traces, ylabel, scale=1.0, unit="", legend=True):
        for y, kw in traces:
            ax.plot(t, y * scale, **kw)
        figstyle.set_robust_ylim(ax, t, [y * scale for y, _ in traces], scale=scale,
                                 unit=unit)
        ax.set_ylabel(ylabel)
        if legend:
            ax.legend(loc="upper right")

    fig, ax = figstyle.figure(3, 1, sharex=True)
    panel(ax[0], [(r.col(f"eP_{a}"), {"color": c[i], "label": a})
                  for i, a in enumerate("xyz")], "e_P [mm]", 1e3, " mm")
    panel(ax[1], [(r.col(f"eR_{a}"), {"color": c[i], "label": n})
                  for i, (a, n) in enumerate(zip("xyz", _RPY, strict=True))],
          "e_R [rad]", unit=" rad")
    panel(ax[2], [(r.col(f"alpha_{i}"), {"color": c[i - 1], "label": f"alpha_{i}"})
                  for i in range(1, 5)], "alpha [rad]", unit=" rad")
    ax[2].set_xlabel("t [s]")
    figstyle.mark_phases(ax, states, phases)
    fig.suptitle(f"{title}: tracking errors and tilt angles")
    paths.append(figstyle.save(fig, out / f"{stem}_errors.png"))

    fig, ax = figstyle.figure(3, 1, sharex=True)
    panel(ax[0], [(r.col("H"), {"color": "tab:red"})], "H(w)", legend=False)
    panel(ax[1], [(r.col("w_norm"), {"color": "tab:red"})], "||w|| [rad^2/s^2]",
          unit=" rad^2/s^2", legend=False)
    att: list[tuple[np.ndarray, dict[str, object]]] = []   # (column, plot keywords)
    for i, a in enumerate(("roll", "pitch", "yaw")):
        att.append((r.col(f"rpy_{a}"), {"color": c[i], "label": a}))
        att.append((r.col(f"rpyd_{a}"), {"color": c[i], "ls": "--", "lw": 0.8}))
    panel(ax[2], att, "attitude [rad] (dashed: desired)", unit=" rad")
    ax[2].set_xlabel("t [s]")
    figstyle.mark_phases(ax, states, phases)
    fig.suptitle(f"{title}: H(w), ||w||, attitude")
    paths.append(figstyle.save(fig, out / f"{stem}_cost.png"))

    if r.config.scenario == "eight":
        fig, ax = figstyle.figure(figsize=(5.5, 5.5))
        ax.plot(r.col("pd_x"), r.col("pd_y"), "k--", lw=0.8, label="desired", zorder=3)
        ax.plot(r.col("p_x"), r.col("p_y"), color=c[0], label="flown")
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_aspect("equal")
        ax.legend()
        ax.set_title(f"{title}: path")
        paths.append(figstyle.save(fig, out / f"{stem}_path.png"))
    return paths
