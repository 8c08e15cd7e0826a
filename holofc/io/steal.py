"""CPU steal time: the hypervisor's own account of the time it took this VM's CPUs away.

On the shared development VM a vCPU is now and then not run for 50-160 ms. Every process
on it stops, whatever its priority: the daemon misses deadlines, the emulated boards go
silent, and the failsafes act as they must. /proc/stat counts that time per CPU as
"steal" (8th value, in USER_HZ ticks, 10 ms here), so a flight can say whether its
failsafe followed such a stall. On bare metal (the Atom board) steal stays 0.

StealMeter samples /proc/stat on a thread (20 Hz) and keeps, per CPU, the total over the
measurement and the largest amount within any WINDOW_S: a stall accounted in pieces over
consecutive samples still counts as one.
"""

from __future__ import annotations

import os
import threading
from collections import deque

__all__ = ["read_steal_ticks", "StealMeter"]

PROC_STAT = "/proc/stat"
_TICK_S = 1.0 / os.sysconf("SC_CLK_TCK")


def read_steal_ticks(path: str = PROC_STAT) -> dict[str, int]:
    """{"cpu0": steal ticks, ...} for each CPU; {} when the file or the column is missing."""
    out: dict[str, int] = {}
    try:
        with open(path) as f:
            for line in f:
                if not line.startswith("cpu") or line[3:4] == " ":
                    continue  # the "cpu " total line, and everything after the CPU lines
                fields = line.split()
                if len(fields) > 8 and fields[8].isdigit():
                    out[fields[0]] = int(fields[8])
    except OSError:
        return {}
    return out


class StealMeter:
    """Steal time per CPU between start() and stop(), sampled every period_s."""

    WINDOW_S = 0.2

    def __init__(self, period_s: float = 0.05, path: str = PROC_STAT):
        self.period_s = period_s
        self.path = path
        self._start: dict[str, int] = {}
        self._last: dict[str, int] = {}
        self._recent: dict[str, deque] = {}
        self._max_window: dict[str, int] = {}
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.samples = 0

    def start(self, thread: bool = True) -> None:
        """Take the first reading; with thread, sample every period_s until stop()."""
        self._start = self._last = read_steal_ticks(self.path)
        n = max(1, round(self.WINDOW_S / self.period_s))
        self._recent = {cpu: deque(maxlen=n) for cpu in self._start}
        self._max_window = dict.fromkeys(self._start, 0)
        if thread:
            self._thread = threading.Thread(target=self._run, name="steal-meter", daemon=True)
            self._thread.start()

    def _run(self) -> None:
        while not self._stop.wait(self.period_s):
            self.sample()

    def sample(self) -> None:
        """One reading (the thread calls it; tests call it by hand)."""
        now = read_steal_ticks(self.path)
        for cpu, ticks in now.items():
            if cpu not in self._recent:
                continue  # a CPU brought online meanwhile: not measured
            recent = self._recent[cpu]
            recent.append(ticks - self._last.get(cpu, ticks))
            self._max_window[cpu] = max(self._max_window[cpu], sum(recent))
        self._last = now
        self.samples += 1

    def stop(self) -> dict:
        """{"total_ms": {cpu: ms}, "max_in_window_ms": {cpu: ms}, "window_s", "samples"}."""
        if self._thread is not None:
            self._stop.set()
            self._thread.join(timeout=1.0)
            self._thread = None
        self.sample()
        ms = 1e3 * _TICK_S
        return {"total_ms": {c: round((self._last.get(c, t) - t) * ms, 1)
                             for c, t in self._start.items()},
                "max_in_window_ms": {c: round(v * ms, 1) for c, v in self._max_window.items()},
                "window_s": self.WINDOW_S, "samples": self.samples}
