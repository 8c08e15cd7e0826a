"""One figure style for every figure holofc draws, and the two helpers a time series needs.

- STYLE (matplotlib rcParams) and figure()/save(): the size, fonts, grid, line widths,
  colour cycle and resolution every holofc figure shares; save() stamps the PNG with
  SOFTWARE (its "Software" text chunk), so a test or a reader sees which style drew it.
- robust_limits() / set_robust_ylim(): axis limits from percentiles, so that one sample
  far off (a touchdown spike in H(w), a glitch in a spin reading) does not squash the
  trace; the samples left outside are marked on the axis edge and counted in a note.
- phase_spans() / mark_phases(): the supervisor states of a flight log as shaded spans
  and the reference's phases as labelled vertical lines.

Who uses it: every figure holofc draws: the flight's figure set (holofc.sim.plant.figures,
for the offline simulator and, through holofc.ground.plot, the flight logs), the sweep's
histograms, worst traces and stability map (holofc.sim.campaign.sweep) and replay's difference
figure (holofc.daemon.replay). It sits at the top of the package so that sim, ground and
daemon share it without importing each other.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np

__all__ = ["STYLE", "SOFTWARE", "DPI", "COLORS", "STATE_COLORS", "PCT", "MARGIN",
           "plt", "style", "figure", "save", "robust_limits", "set_robust_ylim",
           "phase_spans", "mark_phases"]

#: written into every PNG's "Software" text chunk by save()
SOFTWARE = "holofc figstyle 1"
DPI = 110
#: the four propeller groups / the x, y, z (roll, pitch, yaw) components, in this order
COLORS = ("tab:blue", "tab:green", "tab:red", "tab:cyan")
#: supervisor states shaded behind the traces (DISARMED: not shaded)
STATE_COLORS = {"ARMED": "#c8c8c8", "FLYING": "#d2e4f5", "FAILSAFE": "#ffd59e",
                "KILLED": "#f4a6a6"}
STATE_ALPHA = 0.55

STYLE = {
    "figure.figsize": (7.5, 8.0),
    "figure.dpi": DPI,
    "savefig.dpi": DPI,
    "font.size": 9,
    "axes.titlesize": 10,
    "axes.labelsize": 9,
    "legend.fontsize": 8,
    "legend.framealpha": 0.85,
    "xtick.labelsize": 8,
    "ytick.labelsize": 8,
    "axes.grid": True,
    "grid.alpha": 0.35,
    "grid.linewidth": 0.6,
    "lines.linewidth": 1.0,
    "axes.prop_cycle": None,   # set below (needs matplotlib's cycler)
    "axes.spines.top": False,
    "axes.spines.right": False,
}

#: percentiles the robust limits start from, and the margin beyond them (in units of the
#: percentile span) inside which samples are still shown: see robust_limits
PCT = (1.0, 99.0)
MARGIN = 0.5
PAD = 0.05


def plt():
    """matplotlib.pyplot on the Agg backend (files only: no display on the vehicle or CI)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as pyplot

    return pyplot


def _rc() -> dict:
    from cycler import cycler

    return {**STYLE, "axes.prop_cycle": cycler(color=list(COLORS))}


@contextlib.contextmanager
def style():
    """Draw inside this context to draw in holofc's style."""
    pyplot = plt()
    with pyplot.rc_context(_rc()):
        yield pyplot


def figure(nrows: int = 1, ncols: int = 1, **kw):
    """(fig, axes) in holofc's style (the style's rcParams at creation and when saved)."""
    kw.setdefault("layout", "constrained")  # room for the suptitle, state key, notes
    with style() as pyplot:
        fig, ax = pyplot.subplots(nrows, ncols, **kw)
    fig._holofc_style = True  # noqa: SLF001 - save() checks figures were made here
    return fig, ax


def save(fig, path: str | Path) -> Path:
    """Write fig as a PNG in holofc's style (tight layout, DPI, Software stamp); close it."""
    p = Path(path)
    with style() as pyplot:
        if fig.get_layout_engine() is None:  # made elsewhere: matplotlib's tight layout
            fig.tight_layout()
        fig.savefig(p, dpi=DPI, metadata={"Software": SOFTWARE})
        pyplot.close(fig)
    return p


def robust_limits(values: Iterable[np.ndarray], pct: tuple[float, float] = PCT,
                  margin: float = MARGIN, pad: float = PAD):
    """(lo, hi, clipped_lo, clipped_hi) for an axis that shows the arrays in values.

    The rule: q_lo, q_hi = the pct percentiles of all finite samples pooled, s = q_hi -
    q_lo. Samples within [q_lo - margin s, q_hi + margin s] are kept; the limits are the
    kept samples' extent, padded by pad of its span on each side. A trace without outliers
    is therefore shown whole; a spike of a few samples (under 1 % of them) beyond the
    margin is left outside, and clipped_lo / clipped_hi count the samples below / above.
    No finite sample: None.
    """
    x = np.concatenate([np.asarray(v, dtype=float).ravel() for v in values] or [np.empty(0)])
    x = x[np.isfinite(x)]
    if x.size == 0:
        return None
    q_lo, q_hi = np.percentile(x, pct)
    s = q_hi - q_lo
    keep_lo, keep_hi = q_lo - margin * s, q_hi + margin * s
    kept = x[(x >= keep_lo) & (x <= keep_hi)]
    lo, hi = float(kept.min()), float(kept.max())
    span = hi - lo
    if span <= 0:  # a constant: a band around it (matplotlib's own rule would be the same)
        span = abs(hi) * 0.1 if hi != 0 else 1.0
    lo, hi = lo - pad * span, hi + pad * span
    return lo, hi, int(np.count_nonzero(x < lo)), int(np.count_nonzero(x > hi))


def set_robust_ylim(ax, t: np.ndarray, ys: Sequence[np.ndarray], scale: float = 1.0,
                    unit: str = "") -> tuple | None:
    """Set ax's y limits by robust_limits(ys); mark the samples outside on the edge.

    Samples beyond a limit are drawn as small triangles on that edge at their times, and a
    note in the axis says how many were clipped and the extreme value (scale: the factor
    the traces were drawn with, so the note is in the axis' unit). Returns the limits.
    """
    lim = robust_limits(ys)
    if lim is None:
        return None
    lo, hi, n_lo, n_hi = lim
    ax.set_ylim(lo, hi)
    notes = []
    for n, edge, pick, mark in ((n_hi, hi, np.greater, "^"), (n_lo, lo, np.less, "v")):
        if n == 0:
            continue
        t_parts, y_parts = [], []
        for y in ys:
            y = np.asarray(y, dtype=float)
            m = pick(y, edge) & np.isfinite(y)
            t_parts.append(np.asarray(t)[m])
            y_parts.append(y[m])
        ts, ext = np.concatenate(t_parts), np.concatenate(y_parts)
        ax.plot(ts, np.full(ts.shape, edge), ls="none", marker=mark, ms=4, color="k",
                clip_on=False, zorder=5)
        worst = ext.max() if mark == "^" else ext.min()
        notes.append(f"{n} sample{'s' if n != 1 else ''} {'above' if mark == '^' else 'below'}"
                     f" (to {_fmt(worst / scale)}{unit})")
    if notes:
        ax.text(0.01, 0.03, "clipped: " + "; ".join(notes), transform=ax.transAxes,
                ha="left", va="bottom", fontsize=7, zorder=6,
                bbox={"boxstyle": "round,pad=0.2", "fc": "white", "ec": "0.6", "alpha": 0.9})
    return lim


def _fmt(v: float) -> str:
    return f"{v:.3g}" if math.isfinite(v) else str(v)


def phase_spans(t: np.ndarray, codes: np.ndarray, names: dict[int, str]):
    """[(t_start, t_end, name), ...]: the runs of equal codes, in time order.

    A run starts at the first sample with a new code and ends where the next run starts
    (the last at the last sample). Codes not in names are called by their number; NaN
    codes (a row without the column) are left out.
    """
    t = np.asarray(t, dtype=float)
    c = np.asarray(codes, dtype=float)
    if t.size == 0:
        return []
    change = np.flatnonzero(np.diff(c) != 0) + 1  # NaN != NaN: every NaN row its own run
    starts = np.concatenate([[0], change])
    ends = np.concatenate([change, [t.size - 1]])
    spans: list = []
    for s, e in zip(starts, ends, strict=True):
        if not math.isfinite(c[s]):
            continue
        name = names.get(int(c[s]), str(int(c[s])))
        if spans and spans[-1][2] == name and spans[-1][1] == t[s]:
            spans[-1] = (spans[-1][0], float(t[e]), name)
        else:
            spans.append((float(t[s]), float(t[e]), name))
    return spans


def mark_phases(axes: Sequence, states=(), phases=(), label_axis=None):
    """Shade the supervisor-state spans on every axis and draw the reference-phase changes.

    states, phases: phase_spans() lists. States in STATE_COLORS are shaded (DISARMED and
    unknown states not) and named in a key above label_axis (default: the first axis), in
    capitals as the supervisor calls them; each phase start but the first is a dotted
    vertical line, every phase's name written at its start at the top of label_axis.
    Returns the key (a matplotlib Legend) or None.
    """
    from matplotlib.patches import Patch

    axes = list(axes)
    top = label_axis if label_axis is not None else axes[0]
    shown: list[str] = []
    for t0, t1, name in states:
        color = STATE_COLORS.get(name)
        if color is None:
            continue
        for ax in axes:
            ax.axvspan(t0, t1, color=color, alpha=STATE_ALPHA, lw=0, zorder=0)
        if name not in shown:
            shown.append(name)
    for t0, _, _ in phases[1:]:
        for ax in axes:
            ax.axvline(t0, color="0.45", ls=":", lw=0.8, zorder=1)
    for t0, _, name in phases:
        top.text(t0, 0.98, f"{name} ", transform=top.get_xaxis_transform(), ha="left",
                 va="top", fontsize=7, color="0.3", rotation=90, clip_on=True, zorder=6)
    if not shown:
        return None
    handles = [Patch(color=STATE_COLORS[n], alpha=STATE_ALPHA, label=n) for n in shown]
    # The key is the axis' legend (the layout makes room for that one); the traces'
    # legend, inside the axis, stays as an extra artist.
    traces = top.get_legend()
    key = top.legend(handles, shown, loc="lower right", bbox_to_anchor=(1.0, 1.0),
                     ncol=len(shown), frameon=False, fontsize=7, handlelength=1.2,
                     borderaxespad=0.1, columnspacing=1.0)
    if traces is not None:
        top.add_artist(traces)
    return key
