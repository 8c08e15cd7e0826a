"""`holofc plot LOG`: the paper-style figures of a flight log (Figs. 13-20's quantities).

The figures are those of the simulator (holofc.sim.plant.figures: e_P, e_R, alpha_i; H(w), |w|,
attitude; the eight's path), read through the same column names (eP_x, eR_x, alpha_1, H,
w_norm, rpy_roll, rpyd_roll, p_x, pd_x). A flight log names its columns as the daemon
chose; FigureData maps them onto the simulator's names (several spellings accepted,
derived where the log has the pieces: e_P = p_d - p, |w| from the signed squares or from
wbar). Logs of both column sets are read: the ROS 2-valid names of today (e_p_x, e_r_x,
h_cost) and those written before them (eP_x, eR_x, H; holofc.daemon.logrow.RENAMED).

What a flight log adds to the simulator's figures (drawn in holofc.figstyle's
style): the supervisor's states shaded (ARMED, FLYING, FAILSAFE, KILLED) and the
reference's phases (takeoff, settle, hover, eight, land, ...) as labelled lines, from
the log's state and phase columns; and robust y limits (figstyle.robust_limits), so one
touchdown spike does not squash H(w): the samples left outside are marked on the edge
and counted in a note on the axis.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from types import SimpleNamespace

import numpy as np

from holofc import figstyle
from holofc.flightlog import FlightLogData, read_flightlog
from holofc.sim.plant.figures import draw_figures

__all__ = ["PlotError", "FigureData", "flight_phases", "draw_figures", "plot_flightlog"]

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
    """A flight log seen through the SimResult interface that holofc.sim.plant.figures draws."""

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
            w_found = [x for x in w if x is not None]
            wbar_found = [x for x in wbar if x is not None]
            if len(w_found) == len(w):
                cols["w_norm"] = np.linalg.norm(np.column_stack(w_found), axis=1)
            elif len(wbar_found) == len(wbar):
                # w_i = wbar_i |wbar_i|: the signed squares (25)
                cols["w_norm"] = np.linalg.norm(np.column_stack(wbar_found) ** 2, axis=1)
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
    states, phases = flight_phases(log, str(p))
    return draw_figures(data, out, p.stem, states, phases)


def _code_names(path: str | None) -> dict[str, dict[int, str]]:
    """code -> name of the state and phase columns: the log's own tables (holofc_codes
    metadata), else today's (holofc.daemon.logrow.code_tables)."""
    tables: dict[str, dict[str, int]] = {}
    if path is not None:
        try:
            from mcap.reader import make_reader

            from holofc.flightlog import CODES_METADATA_NAME

            with open(path, "rb") as f:
                for m in make_reader(f).iter_metadata():
                    if m.name == CODES_METADATA_NAME:
                        tables = {k: json.loads(v) for k, v in m.metadata.items()}
        except Exception:  # noqa: BLE001 - a truncated file has no summary: use today's
            tables = {}
    if not all(isinstance(tables.get(k), dict) for k in ("state", "phase")):
        from holofc.daemon.logrow import code_tables

        tables = code_tables()
    return {k: {int(v): str(n) for n, v in tables[k].items()
                if isinstance(v, (int, float))} for k in ("state", "phase")}


def flight_phases(log: FlightLogData, path: str | None = None):
    """(states, phases): figstyle.phase_spans of the log's state and phase columns, in
    seconds since the first row ([] for a log without the column). Phase "none" (no
    reference: -1) is left out."""
    names = _code_names(path)
    t = log.t_s
    states = (figstyle.phase_spans(t, log.columns["state"], names["state"])
              if "state" in log.columns else [])
    phases = (figstyle.phase_spans(t, log.columns["phase"], names["phase"])
              if "phase" in log.columns else [])
    return states, [s for s in phases if s[2] != "none"]
