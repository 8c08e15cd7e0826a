"""holofc plot: figures from a small flight log written with FlightLog; clear errors otherwise."""

import math
import time

import numpy as np
import pytest

from holofc.cli import main
from holofc.flightlog import FlightLog
from holofc.ground.plot import FigureData, PlotError, flight_phases, plot_flightlog


def _write_log(path, columns, n=200, close=True, metadata=None):
    log = FlightLog(str(path), columns, flush_period_s=0.05, metadata=metadata,
                    strict_names=False)
    t0 = time.monotonic_ns()
    for i in range(n):
        t = i * 0.002
        row = []
        for c in columns:
            k = sum(map(ord, c)) % 7  # a distinct, smooth signal per column
            row.append(0.01 * math.sin(2 * math.pi * (0.5 + k) * t) + 0.001 * k)
        log.append(t0 + i * 2_000_000, row)
    if close:
        log.close()
    else:
        log.flush()  # what a crashed daemon leaves: rows, no summary
    return path


FULL = ([f"p_W_{a}" for a in "xyz"] + [f"p_d_W_{a}" for a in "xyz"]
        + [f"e_R_{a}" for a in "xyz"] + [f"rpy_{r}" for r in ("roll", "pitch", "yaw")]
        + [f"rpyd_{r}" for r in ("roll", "pitch", "yaw")] + [f"alpha_{i}" for i in range(1, 5)]
        + [f"wbar_{i}" for i in range(1, 5)] + ["H"])


def test_plot_writes_the_papers_figures(tmp_path, capsys):
    log = _write_log(tmp_path / "flight.mcap", FULL, metadata={"scenario": "eight"})
    out = tmp_path / "figs"
    assert main(["plot", str(log), "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    names = sorted(p.name for p in out.iterdir())
    assert names == ["flight_cost.png", "flight_errors.png", "flight_path.png"]
    for n in names:
        assert (out / n).stat().st_size > 10_000  # a drawn figure, not an empty file
        assert f"wrote {out / n}" in printed


def test_mapping_derives_position_error_and_spin_norm(tmp_path):
    from holofc.flightlog import read_flightlog

    log = read_flightlog(str(_write_log(tmp_path / "a.mcap", FULL)))
    d = FigureData(log, "hover", "flight log")
    assert d.missing == []
    np.testing.assert_allclose(d.col("eP_x"), log["p_d_W_x"] - log["p_W_x"])
    wbar = np.column_stack([log[f"wbar_{i}"] for i in range(1, 5)])
    np.testing.assert_allclose(d.col("w_norm"), np.linalg.norm(wbar ** 2, axis=1))
    assert d.col("t")[0] == 0 and d.col("t")[-1] == pytest.approx(199 * 0.002)


def test_partial_and_truncated_logs_still_plot(tmp_path):
    warnings = []
    log = _write_log(tmp_path / "part.mcap", ["e_P_W_x", "e_P_W_y", "e_P_W_z", "H"],
                     close=False)
    paths = plot_flightlog(str(log), str(tmp_path / "o"), warn=warnings.append)
    assert {p.name for p in paths} == {"part_errors.png", "part_cost.png"}
    assert warnings and "alpha_1" in warnings[0]


@pytest.mark.parametrize("content,msg", [
    (None, "no such file"),
    (b"", "not a readable holofc flight log"),
    (b"this is not an MCAP file at all" * 10, "not a readable holofc flight log"),
])
def test_missing_or_corrupt_file_is_a_clear_error(tmp_path, capsys, content, msg):
    path = tmp_path / "bad.mcap"
    if content is not None:
        path.write_bytes(content)
    with pytest.raises(PlotError, match=msg):
        plot_flightlog(str(path))
    assert main(["plot", str(path)]) == 2
    err = capsys.readouterr().err
    assert msg in err and "Traceback" not in err


def test_log_with_nothing_plottable_is_refused(tmp_path):
    log = _write_log(tmp_path / "x.mcap", ["foo", "bar"])
    with pytest.raises(PlotError, match="none of the plotted quantities"):
        plot_flightlog(str(log))
    empty = _write_log(tmp_path / "e.mcap", FULL, n=1)
    with pytest.raises(PlotError, match="nothing to plot"):
        plot_flightlog(str(empty))


@pytest.mark.parametrize("names", ["today", "before_ros2_names"])
def test_daemon_logs_of_both_column_sets_plot(tmp_path, names):
    """holofc plot reads the daemon's logs with the ROS 2-valid names (e_p_x, h_cost) and
    those written before them (eP_x, H): holofc.daemon.logrow.RENAMED."""
    from holofc.daemon import logrow
    from holofc.flightlog import read_flightlog

    old = {new: old for old, new in logrow.RENAMED.items()}
    cols = list(logrow.COLUMNS) if names == "today" else [old.get(c, c) for c in
                                                          logrow.COLUMNS]
    assert ("eP_x" in cols) == (names != "today")
    path = _write_log(tmp_path / f"{names}.mcap", cols)
    log = read_flightlog(str(path))
    d = FigureData(log, "hover", "flight log")
    assert d.missing == []
    src = "e_p_x" if names == "today" else "eP_x"
    np.testing.assert_array_equal(d.col("eP_x"), log[src])
    np.testing.assert_array_equal(d.col("H"), log["h_cost" if names == "today" else "H"])
    assert len(plot_flightlog(str(path), str(tmp_path / "figs"))) == 2


# -- phase markers, robust axes, the shared style (issue 24, item 7) ---------------------

from holofc import figstyle  # noqa: E402
from holofc.daemon.logrow import PHASE_CODES  # noqa: E402


@pytest.fixture(scope="module")
def failsafe_log(tmp_path_factory) -> str:
    """A short lockstep hover (seed 5) whose mocap drops out in flight: ARMED, FLYING,
    FAILSAFE, and the reference's idle, takeoff, settle, brake, descend, down (4 s wall)."""
    from holofc.sim.lockstep import LockstepConfig, run_lockstep
    from holofc.sim.world.emu_faults import FaultPlan

    path = str(tmp_path_factory.mktemp("plot") / "fs.mcap")
    cfg = LockstepConfig(scenario="hover", duration_s=1.0, seed=5, log_path=path,
                         mission={"idle_s": 0.5, "takeoff_s": 2.0, "settle_s": 0.5,
                                  "ramp_s": 1.0, "land_s": 2.0},
                         faults=FaultPlan(mocap_dropouts=((4.0, 0.6),)))
    # without the pre-takeoff servo identification: its 2 s would put the dropout in the
    # take-off, not the settle this test's phases need
    from holofc.params import Params
    p = Params()
    p = p.replace(controller=p.controller.replace(smith_preflight_ident=False))
    assert run_lockstep(cfg, p).summary is not None, "the lockstep flight did not end"
    return path


def _runs(t, codes):
    """(t_first, code) of each run of equal codes: a plain walk over the rows."""
    runs = []
    for ti, c in zip(t, codes, strict=True):
        if not runs or runs[-1][1] != c:
            runs.append((ti, c))
    return runs


def test_phase_spans_match_the_logs_state_changes(failsafe_log):
    from holofc.daemon.supervisor import State
    from holofc.flightlog import read_flightlog

    log = read_flightlog(failsafe_log)
    t = log.t_s
    states, phases = flight_phases(log, failsafe_log)
    runs = _runs(t.tolist(), log["state"].astype(int).tolist())
    assert [(s[0], s[2]) for s in states] == [(ti, State(c).name) for ti, c in runs]
    assert [s[2] for s in states] == ["ARMED", "FLYING", "FAILSAFE"]
    for a, b in zip(states, states[1:], strict=False):
        assert a[1] == b[0]          # contiguous: a span ends where the next begins
    assert states[0][0] == 0.0 and states[-1][1] == t[-1]
    names = {v: k for k, v in PHASE_CODES.items()}
    assert [(s[0], s[2]) for s in phases] == [(ti, names[c]) for ti, c in
                                             _runs(t.tolist(), log["phase"].astype(int))
                                             if c != -1]
    assert [s[2] for s in phases] == ["idle", "takeoff", "settle", "brake", "descend",
                                      "down"]


def test_marks_are_drawn_on_every_axis():
    from matplotlib.patches import Rectangle

    states = [(0.0, 1.0, "ARMED"), (1.0, 3.0, "FLYING"), (3.0, 4.0, "FAILSAFE"),
              (4.0, 5.0, "DISARMED")]
    phases = [(0.5, 1.5, "idle"), (1.5, 3.0, "takeoff"), (3.0, 5.0, "brake")]
    fig, axes = figstyle.figure(2, 1, sharex=True)
    key = figstyle.mark_phases(axes, states, phases)
    for ax in axes:
        spans = sorted((p.get_x(), p.get_x() + p.get_width()) for p in ax.patches
                       if isinstance(p, Rectangle))
        assert spans == [(0.0, 1.0), (1.0, 3.0), (3.0, 4.0)]   # DISARMED is not shaded
        assert [ln.get_xdata()[0] for ln in ax.lines] == [1.5, 3.0]
    assert [tx.get_text() for tx in key.get_texts()] == ["ARMED", "FLYING", "FAILSAFE"]
    assert [tx.get_text().strip() for tx in axes[0].texts] == ["idle", "takeoff", "brake"]
    figstyle.plt().close(fig)


def _sine(n=2000):
    t = np.arange(n) * 0.002
    return t, 3.0 + np.sin(2 * np.pi * 1.3 * t)


def test_a_trace_without_outliers_is_shown_whole():
    t, y = _sine()
    lo, hi, n_lo, n_hi = figstyle.robust_limits([y])
    span = y.max() - y.min()
    assert (n_lo, n_hi) == (0, 0)
    assert lo == pytest.approx(y.min() - figstyle.PAD * span)
    assert hi == pytest.approx(y.max() + figstyle.PAD * span)


def test_a_spike_does_not_move_the_axis_beyond_the_percentile_rule():
    t, y = _sine()
    clean = figstyle.robust_limits([y])
    spiked = y.copy()
    spiked[1500:1505] = 1e4            # a touchdown: 5 of 2000 samples, 10^4 times off
    lo, hi, n_lo, n_hi = figstyle.robust_limits([spiked])
    assert (n_lo, n_hi) == (0, 5)
    # the rule: nothing shown beyond the 99th percentile + MARGIN of the 1-99 span (+ PAD)
    q1, q99 = np.percentile(spiked, figstyle.PCT)
    assert hi <= q99 + (figstyle.MARGIN + figstyle.PAD * 2) * (q99 - q1)
    assert hi < 5.0 and lo == pytest.approx(clean[0], abs=1e-3)
    assert hi == pytest.approx(clean[1], abs=1e-3)   # as if the spike were not there
    fig, ax = figstyle.figure()
    ax.plot(t, spiked)
    assert figstyle.set_robust_ylim(ax, t, [spiked], unit=" x") == (lo, hi, 0, 5)
    assert ax.get_ylim() == pytest.approx((lo, hi))
    edge = [ln for ln in ax.lines if ln.get_marker() == "^"]
    assert len(edge) == 1 and list(edge[0].get_xdata()) == list(t[1500:1505])
    assert ax.texts[0].get_text() == "clipped: 5 samples above (to 1e+04 x)"
    figstyle.plt().close(fig)


@pytest.mark.slow
def test_the_touchdown_spike_of_a_flight_is_clipped_in_h(tmp_path):
    """The lockstep hover of the demo (seed 5, 42 s simulated, ~5 s wall): at touchdown H
    jumps past the rest of the flight (measured on main at ee7663c: 5 of 20851 samples, to
    2.79e10, 2.1x the 99th percentile); the axis follows the flight, the touchdown's
    samples, and only they, are clipped."""
    from holofc.flightlog import read_flightlog
    from holofc.sim.lockstep import LockstepConfig, run_lockstep

    path = str(tmp_path / "hover.mcap")
    assert run_lockstep(LockstepConfig(scenario="hover", seed=5, log_path=path)).summary
    log = read_flightlog(path)
    h, t = log["h_cost"], log.t_s
    lo, hi, n_lo, n_hi = figstyle.robust_limits([h])
    q1, q99 = np.nanpercentile(h, figstyle.PCT)
    assert hi <= q99 + (figstyle.MARGIN + figstyle.PAD * 2) * (q99 - q1)
    assert n_lo == 0 and 0 < n_hi < 0.01 * len(h) and np.nanmax(h) > hi
    above = t[h > hi]
    land = [s for s in flight_phases(log, path)[1] if s[2] in ("land", "landed")]
    assert land and above.min() >= land[0][0]   # every clipped sample is the touchdown's


def test_every_figure_is_drawn_in_the_style(failsafe_log, tmp_path):
    from PIL import Image

    paths = plot_flightlog(failsafe_log, str(tmp_path), scenario="eight")
    assert [p.name for p in paths] == ["fs_errors.png", "fs_cost.png", "fs_path.png"]
    w, h = figstyle.STYLE["figure.figsize"]
    for p in paths:
        im = Image.open(p)
        assert im.info.get("Software") == figstyle.SOFTWARE
        assert im.info["dpi"][0] == pytest.approx(figstyle.DPI, abs=0.01)
    assert Image.open(paths[0]).size == (round(w * figstyle.DPI), round(h * figstyle.DPI))
    # and a figure made outside the style's context is not stamped (the stamp means it)
    plt = figstyle.plt()
    fig = plt.figure()
    fig.savefig(tmp_path / "plain.png")
    plt.close(fig)
    assert Image.open(tmp_path / "plain.png").info.get("Software") != figstyle.SOFTWARE
