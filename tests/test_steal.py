"""holofc.io.steal: per-CPU steal time from /proc/stat, on written files and on this machine."""

import os
import time

import pytest

from holofc.io.steal import StealMeter, read_steal_ticks

TICK_MS = 1e3 / os.sysconf("SC_CLK_TCK")


def _stat(path, steal0, steal1):
    # user nice system idle iowait irq softirq steal guest guest_nice
    path.write_text(f"cpu  10 0 5 100 0 0 0 {steal0 + steal1} 0 0\n"
                    f"cpu0 5 0 2 50 0 0 0 {steal0} 0 0\n"
                    f"cpu1 5 0 3 50 0 0 0 {steal1} 0 0\n"
                    "intr 12345 0 0\nctxt 999\n")


def test_read_steal_ticks_takes_the_per_cpu_lines_only(tmp_path):
    f = tmp_path / "stat"
    _stat(f, 7, 11)
    assert read_steal_ticks(str(f)) == {"cpu0": 7, "cpu1": 11}
    assert read_steal_ticks(str(tmp_path / "missing")) == {}
    f.write_text("cpu  1 2 3\ncpu0 1 2 3\n")  # an old kernel without the column
    assert read_steal_ticks(str(f)) == {}


def test_a_stall_accounted_over_two_samples_counts_as_one(tmp_path):
    f = tmp_path / "stat"
    _stat(f, 100, 200)
    m = StealMeter(period_s=0.05, path=str(f))
    m.start(thread=False)               # sampled by hand
    for s0, s1 in ((103, 200), (106, 201), (106, 201), (106, 201), (106, 201), (107, 201)):
        _stat(f, s0, s1)
        m.sample()
    r = m.stop()
    # cpu0: 3 + 3 ticks in consecutive 50 ms samples, within the 0.2 s window
    assert r["max_in_window_ms"] == {"cpu0": pytest.approx(6 * TICK_MS),
                                     "cpu1": pytest.approx(1 * TICK_MS)}
    assert r["total_ms"] == {"cpu0": pytest.approx(7 * TICK_MS),
                             "cpu1": pytest.approx(1 * TICK_MS)}
    assert r["window_s"] == 0.2


def test_the_meter_runs_on_this_machine():
    m = StealMeter(period_s=0.01)
    m.start()
    time.sleep(0.1)
    r = m.stop()
    assert r["samples"] >= 3
    cpus = read_steal_ticks()
    assert set(r["total_ms"]) == set(cpus) and all(v >= 0 for v in r["total_ms"].values())
