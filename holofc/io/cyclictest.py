"""cyclictest (rt-tests) beside a flight: this machine's own timer floor, measured in the same run.

A 500 Hz loop on a shared VM wakes up late for reasons the loop cannot help (the
hypervisor, other tenants) and for its own (a long callback, the GIL, a collection). To tell
them apart, `holofc demo --baseline` runs cyclictest with the daemon's period, policy and
priority during the flight and reports the daemon's wake-up lateness and period error as
ratios to cyclictest's: a ratio near 1 says the daemon is as good as this machine allows.

Cyclictest measures, per wake-up of a clock_nanosleep(TIMER_ABSTIME) loop, how late it woke
(its "latency"); the daemon's PeriodicTimer records the same quantity for its timerfd
(last_lateness_ns), and the period error |interval - period| besides.
"""

from __future__ import annotations

import math
import os
import shutil
import signal
import subprocess
import tempfile
from pathlib import Path

__all__ = ["Cyclictest", "CyclictestError", "hist_percentiles"]


class CyclictestError(RuntimeError):
    """cyclictest is missing or did not run (the message says what to install / why)."""


def hist_percentiles(counts: dict[int, int], overflows: int = 0,
                     qs=(50, 99)) -> dict:
    """Nearest-rank percentiles (us) and max of a 1 us histogram {bin_us: count}."""
    n = sum(counts.values()) + overflows
    out: dict = {"n": n}
    if n == 0:
        return {**out, **{f"p{q}": None for q in qs}, "max": None}
    bins = sorted(counts)
    for q in qs:
        rank = max(1, math.ceil(q / 100.0 * n))
        acc = 0
        val = None
        for b in bins:
            acc += counts[b]
            if acc >= rank:
                val = float(b)
                break
        out[f"p{q}"] = val  # None: in the overflow bin
    return out


class Cyclictest:
    """One cyclictest process: start(), then stop() -> {p50, p99, max, n} in us."""

    def __init__(self, period_us: int = 2000, priority: int = 0, cpus=(), bins: int = 30000):
        exe = shutil.which("cyclictest")
        if exe is None:
            raise CyclictestError("cyclictest not found: install rt-tests "
                                  "(apt-get install rt-tests)")
        self._dir = tempfile.TemporaryDirectory(prefix="holofc-cyclictest-")
        self.hist = Path(self._dir.name) / "hist"
        self.argv = [exe, "-q", "-m", "-i", str(period_us), "-h", str(bins),
                     f"--histfile={self.hist}"]
        if priority > 0:
            self.argv += ["-p", str(priority)]
        if cpus:
            self.argv += ["-a", ",".join(str(c) for c in cpus)]
        self.proc: subprocess.Popen | None = None

    def start(self) -> None:
        self.proc = subprocess.Popen(self.argv, stdout=subprocess.DEVNULL,
                                     stderr=subprocess.PIPE, start_new_session=True)

    def stop(self) -> dict:
        p = self.proc
        if p is None:
            raise CyclictestError("not started")
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGINT)  # it writes the histogram on SIGINT
        try:
            _, err = p.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
            _, err = p.communicate()
            raise CyclictestError("cyclictest did not stop on SIGINT") from None
        try:
            text = self.hist.read_text()
        except OSError:
            raise CyclictestError(f"cyclictest wrote no histogram (exit {p.returncode}): "
                                  f"{err.decode(errors='replace').strip()[-300:]}") from None
        finally:
            self._dir.cleanup()
        counts: dict[int, int] = {}
        mx = None
        overflows = 0
        for line in text.splitlines():
            if line.startswith("# Max Latencies:"):
                mx = float(line.split(":")[1].split()[0])
            elif line.startswith("# Histogram Overflows:"):
                overflows = int(line.split(":")[1].split()[0])
            elif line and not line.startswith("#"):
                b, c = line.split()[:2]
                if int(c):
                    counts[int(b)] = int(c)
        res = hist_percentiles(counts, overflows)
        res["max"] = mx
        res["argv"] = " ".join(self.argv[1:])
        return res
