"""Timing statistics, flight statistics and rate-limited text logging for the loop.

The tick only stores numbers in preallocated arrays (Ring: the last second, for
telemetry/state; Hist: 1 us bins over a whole flight or run, for the summary);
percentiles are computed at the telemetry rate or at the end of a flight, never per
tick.
"""

from __future__ import annotations

import gc
import logging
import math
import time
from array import array

import numpy as np

from holofc.slotstate import Slotted

__all__ = ["Ring", "Hist", "TimingStats", "FlightStats", "RateLimitedLog", "pct", "GcWatch"]


class Ring:
    """The last n int64 samples (ns). Stored in an array.array (a Python-level store
    costs ~40 ns there against ~150 ns into a numpy array); read as numpy, zero-copy."""

    __slots__ = ("a", "_np", "i", "n", "size")

    def __init__(self, n: int):
        self.a = array("q", bytes(8 * n))
        self._np = np.frombuffer(self.a, dtype=np.int64)
        self.size = n
        self.i = 0
        self.n = 0

    def push(self, v: int) -> None:
        i = self.i
        self.a[i] = v
        i += 1
        self.i = 0 if i == self.size else i
        if self.n < self.size:
            self.n += 1

    def values(self) -> np.ndarray:
        return self._np[: self.n]

    def clear(self) -> None:
        self.i = self.n = 0


def pct(values_ns: np.ndarray, qs=(50, 99)) -> list[float]:
    """Nearest-rank percentiles in us of ns samples (nan when empty).

    np.partition instead of np.percentile: ~10x cheaper on the 500-sample rings, and this
    runs at the telemetry rate in the slack after a tick."""
    n = values_ns.size
    if n == 0:
        return [math.nan for _ in qs]
    ks = [min(n - 1, max(0, math.ceil(q / 100.0 * n) - 1)) for q in qs]
    part = np.partition(values_ns, ks)
    return [float(part[k]) / 1e3 for k in ks]


class Hist:
    """Counts in 1 us bins from 0 to n_bins - 1 us (the last bin collects the rest).
    Counts in an array.array (cheap to increment from Python), read as numpy."""

    __slots__ = ("c", "_np", "n", "max_ns", "nb")

    def __init__(self, n_bins: int = 20000):
        self.c = array("q", bytes(8 * n_bins))
        self._np = np.frombuffer(self.c, dtype=np.int64)
        self.nb = n_bins
        self.n = 0
        self.max_ns = 0

    def add(self, v_ns: int) -> None:
        b = v_ns // 1000
        if b >= self.nb:
            b = self.nb - 1
        elif b < 0:
            b = 0
        self.c[b] += 1
        self.n += 1
        if v_ns > self.max_ns:
            self.max_ns = v_ns

    def reset(self) -> None:
        self._np[:] = 0
        self.n = 0
        self.max_ns = 0

    def percentile_us(self, q: float) -> float:
        """The q-th percentile, to the middle of its 1 us bin (nan when empty)."""
        if self.n == 0:
            return math.nan
        cs = np.cumsum(self._np)
        k = int(np.searchsorted(cs, q / 100.0 * self.n, side="left"))
        return min(k, self.nb - 1) + 0.5

    def summary(self) -> dict:
        return {"p50": self.percentile_us(50), "p99": self.percentile_us(99),
                "max": self.max_ns / 1e3 if self.n else math.nan}


def _add2(pair: tuple[Hist, Hist], v_ns: int) -> None:
    """Hist.add on the run's and the flight's histogram."""
    run, fl = pair
    run.add(v_ns)
    fl.add(v_ns)


class TimingStats:
    """Per tick: period error and compute time; per command: input-to-command latencies."""

    def __init__(self, rate_hz: float):
        n = max(1, int(round(rate_hz)))  # one second of ticks
        self.period_ring = Ring(n)
        self.compute_ring = Ring(n)
        self.cpu_ring = Ring(n)
        self.hists = {k: (Hist(), Hist()) for k in ("period", "lateness", "compute", "cpu",
                                                    "mocap", "imu")}
        self._period = self.hists["period"]
        self._lateness = self.hists["lateness"]
        self._compute = self.hists["compute"]
        self._cpu = self.hists["cpu"]
        self.deadline_misses = 0       # since start
        self.flight_misses = 0
        self.ticks = 0
        self.max_period_error_ns = 0
        self.core_cpu_ns = 0           # FlightCore.step's thread CPU time, this flight
        self._cpu0 = (0, 0)            # process and loop-thread CPU time at its start

    def add_period(self, err_ns: int) -> None:
        self.period_ring.push(err_ns)
        _add2(self._period, err_ns)
        if err_ns > self.max_period_error_ns:
            self.max_period_error_ns = err_ns

    def add_lateness(self, ns: int) -> None:
        """How late a wake-up came after its deadline (what cyclictest measures)."""
        _add2(self._lateness, ns)

    def add_compute(self, ns: int, cpu_ns: int = -1) -> None:
        """Wall time of a tick (wake-up to end) and, if given, the thread's CPU time in it."""
        self.compute_ring.push(ns)
        _add2(self._compute, ns)
        if cpu_ns >= 0:
            self.cpu_ring.push(cpu_ns)
            _add2(self._cpu, cpu_ns)

    def add_latency(self, which: str, ns: int) -> None:
        _add2(self.hists[which], ns)

    def add_missed(self, n: int) -> None:
        self.deadline_misses += n
        self.flight_misses += n

    def start_flight(self, process_ns: int = 0, thread_ns: int = 0) -> None:
        """A flight starts: its histograms from zero; the CPU times (time.process_time_ns,
        the loop thread's time.thread_time_ns) that cpu_per_tick counts from."""
        for _, fl in self.hists.values():
            fl.reset()
        self.flight_misses = 0
        self.core_cpu_ns = 0
        self._cpu0 = (process_ns, thread_ns)

    def cpu_per_tick(self, process_ns: int, thread_ns: int) -> dict:
        """CPU time per tick of this flight [us], means: the whole process (every thread:
        Zenoh's, the log writer's), the loop's thread, FlightCore.step within it."""
        n = self._compute[1].n
        if not n:
            return {"process": math.nan, "main_thread": math.nan, "core_step": math.nan,
                    "ticks": 0}
        p0, t0 = self._cpu0
        return {"process": (process_ns - p0) / n / 1e3, "main_thread": (thread_ns - t0) / n / 1e3,
                "core_step": self.core_cpu_ns / n / 1e3, "ticks": n}

    def last_second(self) -> dict:
        pe = self.period_ring.values()
        p50, p99 = pct(pe)
        c50, c99 = pct(self.compute_ring.values())
        u50, u99 = pct(self.cpu_ring.values())
        return {"period_error_us": {"p50": p50, "p99": p99,
                                    "max": float(pe.max()) / 1e3 if pe.size else math.nan},
                "tick_compute_us": {"p50": c50, "p99": c99},
                "tick_cpu_us": {"p50": u50, "p99": u99},
                "deadline_misses": self.deadline_misses}

    def report(self, flight: bool) -> dict:
        i = 1 if flight else 0
        h = {k: v[i] for k, v in self.hists.items()}
        comp = h["compute"].summary()
        return {
            "loop_period_error_us": h["period"].summary(),
            "loop_lateness_us": h["lateness"].summary(),
            "tick_compute_us": {"p50": comp["p50"], "p99": comp["p99"], "max": comp["max"]},
            "tick_cpu_us": h["cpu"].summary(),
            "deadline_misses": self.flight_misses if flight else self.deadline_misses,
            "latency_us": {"mocap_to_command": _p(h["mocap"]), "imu_to_command": _p(h["imu"])},
            "ticks": h["compute"].n,
        }


def _p(h: Hist) -> dict:
    return {"p50": h.percentile_us(50), "p99": h.percentile_us(99), "n": h.n}


class FlightStats(Slotted):
    """Tracking errors over the scenario segment (the summary's errors, against the estimate)."""

    __slots__ = ("scenario", "t_start_s", "n", "e_sum", "e_max", "eR_max", "t_scn_start",
                 "t_scn_end", "start_counts", "__dict__")

    def __init__(self) -> None:
        self.reset("", 0.0)

    def reset(self, scenario: str, t_s: float) -> None:
        self.scenario = scenario
        self.t_start_s = t_s
        self.n = 0
        self.e_sum = 0.0
        self.e_max = 0.0
        self.eR_max = [0.0, 0.0, 0.0]
        self.t_scn_start = math.nan
        self.t_scn_end = math.nan
        self.start_counts: dict = {}

    def add(self, t_s: float, e_m: float, e_R) -> None:
        """One tick of the scenario: |e_P| in m (Health.position_error_m), e_R as 3 floats.
        Written out (no loop, no abs()): it runs every tick; the loop form counted 5.3k
        instructions a call, this one 2.5k (docs/operations.md)."""
        if self.n == 0:
            self.t_scn_start = t_s
        self.t_scn_end = t_s
        self.n += 1
        self.e_sum += e_m
        if e_m > self.e_max:
            self.e_max = e_m
        m = self.eR_max
        r0, r1, r2 = e_R
        if r0 < 0.0:
            r0 = -r0
        if r1 < 0.0:
            r1 = -r1
        if r2 < 0.0:
            r2 = -r2
        if r0 > m[0]:
            m[0] = r0
        if r1 > m[1]:
            m[1] = r1
        if r2 > m[2]:
            m[2] = r2

    def errors(self) -> dict:
        mean = self.e_sum / self.n if self.n else math.nan
        return {"position_error_m": {"mean": mean, "max": self.e_max if self.n else math.nan},
                "orientation_error_rad": {"max_roll": self.eR_max[0],
                                          "max_pitch": self.eR_max[1],
                                          "max_yaw": self.eR_max[2]},
                "scenario_s": (self.t_scn_end - self.t_scn_start) if self.n else 0.0}


class RateLimitedLog:
    """logger.log(...) at most once per period_s per key; the next one says how many were
    suppressed. Formatting happens only for messages that are printed."""

    def __init__(self, logger: logging.Logger, period_s: float = 1.0):
        self.logger = logger
        self.period_s = period_s
        self._last: dict[str, float] = {}
        self._suppressed: dict[str, int] = {}

    def log(self, key: str, level: int, fmt: str, *args) -> None:
        now = time.monotonic()
        last = self._last.get(key)
        if last is not None and now - last < self.period_s:
            self._suppressed[key] = self._suppressed.get(key, 0) + 1
            return
        self._last[key] = now
        n = self._suppressed.pop(key, 0)
        if n:
            fmt += " (%d more suppressed)"
            args = (*args, n)
        self.logger.log(level, fmt, *args)


class GcWatch:
    """Counts cyclic-GC collections per generation and their longest pause (a collection
    runs inside whatever allocation triggers it, i.e. maybe inside a tick)."""

    def __init__(self) -> None:
        self.collections = [0, 0, 0]
        self.max_pause_ns = [0, 0, 0]
        self._t0 = 0

    def __call__(self, phase: str, info: dict) -> None:
        if phase == "start":
            self._t0 = time.perf_counter_ns()
            return
        g = info.get("generation", 0)
        dt = time.perf_counter_ns() - self._t0
        self.collections[g] += 1
        if dt > self.max_pause_ns[g]:
            self.max_pause_ns[g] = dt

    def install(self) -> None:
        if self not in gc.callbacks:
            gc.callbacks.append(self)

    def remove(self) -> None:
        if self in gc.callbacks:
            gc.callbacks.remove(self)

    def report(self) -> dict:
        return {"collections": list(self.collections),
                "max_pause_us": [v / 1e3 for v in self.max_pause_ns]}
