"""holofc plot: figures from a small flight log written with FlightLog; clear errors otherwise."""

import math
import time

import numpy as np
import pytest

from holofc.cli import main
from holofc.flightlog import FlightLog
from holofc.ground.plot import FigureData, PlotError, plot_flightlog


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
