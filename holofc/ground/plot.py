"""`holofc plot LOG`: the paper-style figures of a flight log, drawn by holofc.sim.figures.

The simulator's figures read named columns (eP_x, eR_x, alpha_1, H, w_norm, rpy_roll,
rpyd_roll, p_x, pd_x); a flight log names its columns as the daemon chose. FigureData
maps the log's columns onto the simulator's names (several spellings accepted, derived
where the log has the pieces: e_P = p_d - p, |w| from the signed squares or from wbar),
so there is one plotting code for simulated and flown runs. Logs of both column sets
are read: the ROS 2-valid names of today (e_p_x, e_r_x, h_cost) and those written before
them (eP_x, eR_x, H; holofc.daemon.logrow.RENAMED).
"""

from __future__ import annotations

import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from holofc.flightlog import FlightLogData, read_flightlog

__all__ = ["PlotError", "FigureData", "plot_flightlog"]

_AXES = "xyz"
_RPY = ("roll", "pitch", "yaw")


class PlotError(Exception):
    """A log that cannot be plotted; the message says which file and why."""


def _spellings(kind: str, i: int) -> list[str]:
    """Column names a log may use for component i of quantity kind (0-based i)."""
    a, r = _AXES[i] if i < 3 else "", _RPY[i] if i < 3 else ""
    n = i + 1
    table = {
        "p": [f"p_{a}", f"p_W_{a}", f"p_W{i}", f"p{i}"],
        "pd": [f"pd_{a}", f"p_d_{a}", f"p_d_W_{a}", f"p_d_W{i}", f"pd{i}"],
        "eP": [f"e_p_{a}", f"eP_{a}", f"e_P_{a}", f"e_P_W_{a}", f"e_P_W{i}", f"eP{i}"],
        "eR": [f"e_r_{a}", f"eR_{a}", f"e_R_{a}", f"e_R{i}", f"eR{i}", f"e_R_{r}"],
        "rpy": [f"rpy_{r}", r, f"rpy{i}"],
        "rpyd": [f"rpyd_{r}", f"rpy_d_{r}", f"{r}_d", f"rpyd{i}", f"rpy_d{i}"],
        "alpha": [f"alpha_{n}", f"alpha{n}", f"alpha_rad_{n}"],
        "w": [f"w_{n}", f"w{n}", f"w_rad2_s2_{n}"],
        "wbar": [f"wbar_{n}", f"wbar{n}", f"wbar_rad_s_{n}"],
    }
    return table[kind]


class FigureData:
    """A flight log seen through the SimResult interface that holofc.sim.figures draws."""

    def __init__(self, log: FlightLogData, scenario: str, label: str):
        self.config = SimpleNamespace(scenario=scenario, mode=label)
        self.log = log
        self.missing: list[str] = []
        n = len(log)
        cols: dict[str, np.ndarray] = {"t": log.t_s}

        def find(kind: str, i: int) -> np.ndarray | None:
            for name in _spellings(kind, i):
                if name in log.columns:
                    return log.columns[name]
            return None

        for i, a in enumerate(_AXES):
            for kind in ("p", "pd", "eP", "eR"):
                v = find(kind, i)
                if v is not None:
                    cols[f"{kind}_{a}"] = v
            if f"eP_{a}" not in cols and f"p_{a}" in cols and f"pd_{a}" in cols:
                cols[f"eP_{a}"] = cols[f"pd_{a}"] - cols[f"p_{a}"]  # (16): e_P = p_d - p
            for kind in ("rpy", "rpyd"):
                v = find(kind, i)
                if v is not None:
                    cols[f"{kind}_{_RPY[i]}"] = v
        w = [find("w", i) for i in range(4)]
        wbar = [find("wbar", i) for i in range(4)]
        for i in range(4):
            v = find("alpha", i)
            if v is not None:
                cols[f"alpha_{i + 1}"] = v
        for name, spellings in (("H", ("h_cost", "H")), ("w_norm", ("w_norm",)),
                                ("saturation", ("saturation",))):
            for sp in spellings:
                if sp in log.columns:
                    cols[name] = log.columns[sp]
                    break
        if "w_norm" not in cols:
            if all(x is not None for x in w):
                cols["w_norm"] = np.linalg.norm(np.column_stack(w), axis=1)
            elif all(x is not None for x in wbar):
                # w_i = wbar_i |wbar_i|: the signed squares (25)
                cols["w_norm"] = np.linalg.norm(np.column_stack(wbar) ** 2, axis=1)
        wanted = ([f"{k}_{a}" for k in ("eP", "eR") for a in _AXES]
                  + [f"alpha_{i}" for i in range(1, 5)] + ["H", "w_norm"]
                  + [f"{k}_{r}" for k in ("rpy", "rpyd") for r in _RPY])
        if scenario == "eight":
            wanted += ["p_x", "p_y", "pd_x", "pd_y"]
        self.missing = [c for c in wanted if c not in cols]
        nan = np.full(n, math.nan)
        for c in self.missing:
            cols[c] = nan  # drawn as nothing: one missing quantity does not lose the others
        self.columns = tuple(cols)
        self._cols = cols

    def col(self, name: str) -> np.ndarray:
        return self._cols[name]


def _scenario_from_phases(log: FlightLogData) -> str | None:
    """The scenario a daemon log flew, from its phase codes (holofc.daemon.logrow)."""
    if "phase" not in log.columns:
        return None
    try:
        from holofc.daemon.logrow import PHASE_CODES
    except ImportError:
        return None
    codes = set(np.unique(log.columns["phase"]).tolist())
    for name in ("eight", "rotate", "hover"):
        if PHASE_CODES.get(name) in codes:
            return name
    return None


def plot_flightlog(path: str, out_dir: str | None = None, scenario: str | None = None,
                   warn=None) -> list[Path]:
    """Read the log at path and write the figures as PNGs into out_dir; return the paths."""
    p = Path(path)
    if not p.exists():
        raise PlotError(f"{path}: no such file")
    if not p.is_file():
        raise PlotError(f"{path}: not a file")
    try:
        log = read_flightlog(str(p))
    except Exception as exc:  # mcap raises several kinds; all mean "not a flight log"
        raise PlotError(f"{path}: not a readable holofc flight log "
                        f"({type(exc).__name__}: {exc})") from None
    if len(log) < 2:
        why = "" if log.complete else " (the file ends early: the writer did not finish)"
        raise PlotError(f"{path}: {len(log)} rows, nothing to plot{why}")
    if scenario is None:
        scenario = log.metadata.get("scenario") or _scenario_from_phases(log) or "flight"
    data = FigureData(log, scenario, "flight log" if log.complete else "flight log, truncated")
    usable = [c for c in data.columns if c != "t" and c not in data.missing]
    if not usable:
        raise PlotError(f"{path}: none of the plotted quantities is in the log (columns: "
                        f"{', '.join(list(log.columns)[:20])})")
    if data.missing and warn is not None:
        warn(f"{path}: not in the log, left empty: {', '.join(data.missing)}")
    out = Path(out_dir) if out_dir else p.parent
    out.mkdir(parents=True, exist_ok=True)
    from holofc.sim.figures import _figures  # the simulator's figures, not a copy of them

    return _figures(data, out, p.stem)
