"""Timing statistics, flight statistics and rate-limited text logging for the loop.

The tick only stores numbers in preallocated arrays (a Stat per figure: the last second's
ring, for telemetry/state, and 1 us bins over the run and the flight, for the summary);
percentiles are computed at most once a second for telemetry and at the end of a flight,
never per tick.
"""

from __future__ import annotations

import gc
import json
import logging
import math
import time
from array import array

import numpy as np

from holofc.slotstate import Slotted

__all__ = ["Stat", "TimingStats", "FlightStats", "RateLimitedLog", "pct", "GcWatch",
           "state_json_py", "state_json_fn"]

# Stat's buffer: a header of 8 int64, the ring, the run's bins, the flight's bins
_RING_SIZE, _RING_I, _RING_N, _N_BINS, _RUN_N, _RUN_MAX, _FL_N, _FL_MAX = range(8)
_HEAD = 8


class Stat:
    """One per-tick figure in ns: the last ring_size samples (0: none), and counts in
    1 us bins from 0 to n_bins - 1 us (the last bin collects the rest) over the run and
    over the flight, with their counts and maxima, all in one int64 buffer (array.array;
    read as numpy, zero-copy). add() is the definition of holofc._native.stat_add, which
    the tick calls: one compiled call for several figures (the Python form of the two
    1 us histograms and a ring cost the tick 26k instructions, holofc.daemoncount)."""

    __slots__ = ("buf", "_np", "ring_size", "n_bins")

    def __init__(self, ring_size: int = 0, n_bins: int = 20000):
        self.ring_size = ring_size
        self.n_bins = n_bins
        self.buf = array("q", bytes(8 * (_HEAD + ring_size + 2 * n_bins)))
        self.buf[_RING_SIZE] = ring_size
        self.buf[_N_BINS] = n_bins
        self._np = np.frombuffer(self.buf, dtype=np.int64)

    def add(self, v_ns: int) -> None:
        _add_to(self.buf, v_ns)

    def ring(self) -> np.ndarray:
        """The last second's samples (in no particular order)."""
        return self._np[_HEAD:_HEAD + self.buf[_RING_N]]

    def bins(self, flight: bool) -> np.ndarray:
        base = _HEAD + self.ring_size + (self.n_bins if flight else 0)
        return self._np[base:base + self.n_bins]

    def n(self, flight: bool) -> int:
        return self.buf[_FL_N if flight else _RUN_N]

    def max_ns(self, flight: bool) -> int:
        return self.buf[_FL_MAX if flight else _RUN_MAX]

    def start_flight(self) -> None:
        self.bins(True)[:] = 0
        self.buf[_FL_N] = self.buf[_FL_MAX] = 0

    def percentile_us(self, q: float, flight: bool) -> float:
        """The q-th percentile, to the middle of its 1 us bin (nan when empty)."""
        n = self.n(flight)
        if n == 0:
            return math.nan
        cs = np.cumsum(self.bins(flight))
        k = int(np.searchsorted(cs, q / 100.0 * n, side="left"))
        return min(k, self.n_bins - 1) + 0.5

    def summary(self, flight: bool) -> dict:
        n = self.n(flight)
        return {"p50": self.percentile_us(50, flight), "p99": self.percentile_us(99, flight),
                "max": self.max_ns(flight) / 1e3 if n else math.nan}


def _add_to(b: array, v_ns: int) -> None:
    """v_ns into a Stat buffer: the definition of holofc._native.stat_add."""
    rs = b[_RING_SIZE]
    if rs:
        i = b[_RING_I]
        b[_HEAD + i] = v_ns
        b[_RING_I] = 0 if i + 1 == rs else i + 1
        if b[_RING_N] < rs:
            b[_RING_N] += 1
    nb = b[_N_BINS]
    k = v_ns // 1000
    k = nb - 1 if k >= nb else 0 if k < 0 else k
    base = _HEAD + rs
    b[base + k] += 1
    b[base + nb + k] += 1
    b[_RUN_N] += 1
    b[_FL_N] += 1
    if v_ns > b[_RUN_MAX]:
        b[_RUN_MAX] = v_ns
    if v_ns > b[_FL_MAX]:
        b[_FL_MAX] = v_ns


def _stat_add_py(*pairs) -> None:
    """stat_add(buf, v_ns, buf, v_ns, ...) of Stat buffers: each v_ns >= 0 added, a
    negative one skipped (the definition of holofc._native.stat_add)."""
    for k in range(0, len(pairs), 2):
        if pairs[k + 1] >= 0:
            _add_to(pairs[k], pairs[k + 1])


def _stat_add():
    from holofc import native as native_sel

    nat = native_sel.native
    return nat.stat_add if nat is not None else _stat_add_py


def state_json_py(obj, default=None) -> bytes:
    """telemetry/state's JSON: compact (no spaces), floats to 9 significant digits (as
    format(v, ".9g"), with ".0" where that looks like an int, so that a float stays a
    float), non-finite numbers as null, strings as json.dumps writes them (ASCII),
    default(o) for anything else. The definition of holofc._native.state_json: repr's
    17 shortest digits cost ~10k instructions a float, and nothing the ground station
    shows needs more than 9."""
    out: list[str] = []

    def enc(o, depth: int) -> None:
        if depth > 64:
            raise ValueError("state_json: nested too deep")
        if o is None:
            out.append("null")
        elif o is True:
            out.append("true")
        elif o is False:
            out.append("false")
        elif isinstance(o, str):
            out.append(json.dumps(o))
        elif isinstance(o, int):
            out.append(int.__repr__(o))
        elif isinstance(o, float):
            if not math.isfinite(o):
                out.append("null")
            else:
                t = format(float(o), ".9g")
                out.append(t if any(c in t for c in ".en") else t + ".0")
        elif isinstance(o, list | tuple):
            out.append("[")
            for i, v in enumerate(o):
                if i:
                    out.append(",")
                enc(v, depth + 1)
            out.append("]")
        elif isinstance(o, dict):
            out.append("{")
            for i, (k, v) in enumerate(o.items()):
                if not isinstance(k, str):
                    raise TypeError(f"state_json: a key that is not a str ({type(k).__name__})")
                out.append(("," if i else "") + json.dumps(k) + ":")
                enc(v, depth + 1)
            out.append("}")
        elif default is not None:
            enc(default(o), depth + 1)
        else:
            raise TypeError(f"state_json: {type(o).__name__} is not JSON")

    enc(obj, 0)
    return "".join(out).encode()


def state_json_fn():
    """The compiled state_json where holofc._native is in use, else its definition."""
    from holofc import native as native_sel

    nat = native_sel.native
    return nat.state_json if nat is not None else state_json_py


def pct(values_ns: np.ndarray, qs=(50, 99)) -> list[float]:
    """Nearest-rank percentiles in us of ns samples (nan when empty).

    np.partition instead of np.percentile: ~10x cheaper on the 500-sample rings."""
    n = values_ns.size
    if n == 0:
        return [math.nan for _ in qs]
    ks = [min(n - 1, max(0, math.ceil(q / 100.0 * n) - 1)) for q in qs]
    part = np.partition(values_ns, ks)
    return [float(part[k]) / 1e3 for k in ks]


class TimingStats:
    """Per tick: period error, lateness, compute and CPU time (tick()); per command:
    input-to-command latencies (latency()). last_second() is computed once a second
    (telemetry asks at 50 Hz for figures of the last second)."""

    def __init__(self, rate_hz: float):
        n = max(1, int(round(rate_hz)))  # one second of ticks
        self.period = Stat(n)
        self.lateness = Stat()
        self.compute = Stat(n)
        self.cpu = Stat(n)
        self.latencies = {"mocap": Stat(), "imu": Stat()}
        self.stats = {"period": self.period, "lateness": self.lateness,
                      "compute": self.compute, "cpu": self.cpu, **self.latencies}
        self._add = _stat_add()
        self._bp, self._bl, self._bc, self._bu = (self.period.buf, self.lateness.buf,
                                                  self.compute.buf, self.cpu.buf)
        self._bi, self._bm = self.latencies["imu"].buf, self.latencies["mocap"].buf
        self.deadline_misses = 0       # since start
        self.flight_misses = 0
        self.ticks = 0
        self.max_period_error_ns = 0
        self.core_cpu_ns = 0           # FlightCore.step's thread CPU time, this flight
        self._cpu0 = (0, 0)            # process and loop-thread CPU time at its start
        self._last_second: dict | None = None
        self._last_second_tick = 0
        self._rate = n

    def tick(self, missed: int, period_err_ns: int, lateness_ns: int, compute_ns: int,
             cpu_ns: int) -> None:
        """One tick's figures (period_err_ns < 0: none yet, the first wake-up)."""
        if missed:
            self.deadline_misses += missed
            self.flight_misses += missed
        if period_err_ns > self.max_period_error_ns:
            self.max_period_error_ns = period_err_ns
        self.ticks += 1
        self._add(self._bp, period_err_ns, self._bl, lateness_ns, self._bc, compute_ns,
                  self._bu, cpu_ns)

    def latency(self, imu_ns: int, mocap_ns: int) -> None:
        """Input-to-command latencies of a command sent (< 0: that input not in it)."""
        self._add(self._bi, imu_ns, self._bm, mocap_ns)

    # (the single figures: tests and tools)
    def add_period(self, err_ns: int) -> None:
        self._add(self._bp, err_ns)
        if err_ns > self.max_period_error_ns:
            self.max_period_error_ns = err_ns

    def add_lateness(self, ns: int) -> None:
        self._add(self._bl, ns)

    def add_compute(self, ns: int, cpu_ns: int = -1) -> None:
        self._add(self._bc, ns, self._bu, cpu_ns)

    def add_latency(self, which: str, ns: int) -> None:
        self._add(self.latencies[which].buf, ns)

    def add_missed(self, n: int) -> None:
        self.deadline_misses += n
        self.flight_misses += n

    def start_flight(self, process_ns: int = 0, thread_ns: int = 0) -> None:
        """A flight starts: its histograms from zero; the CPU times (time.process_time_ns,
        the loop thread's time.thread_time_ns) that cpu_per_tick counts from."""
        for s in self.stats.values():
            s.start_flight()
        self.flight_misses = 0
        self.core_cpu_ns = 0
        self._cpu0 = (process_ns, thread_ns)

    def cpu_per_tick(self, process_ns: int, thread_ns: int) -> dict:
        """CPU time per tick of this flight [us], means: the whole process (every thread:
        Zenoh's, the log writer's), the loop's thread, FlightCore.step within it."""
        n = self.compute.n(True)
        if not n:
            return {"process": math.nan, "main_thread": math.nan, "core_step": math.nan,
                    "ticks": 0}
        p0, t0 = self._cpu0
        return {"process": (process_ns - p0) / n / 1e3, "main_thread": (thread_ns - t0) / n / 1e3,
                "core_step": self.core_cpu_ns / n / 1e3, "ticks": n}

    def last_second(self) -> dict:
        """The last second's figures, worked out again once a second of ticks."""
        if self._last_second is None or self.ticks - self._last_second_tick >= self._rate:
            self._last_second_tick = self.ticks
            pe = self.period.ring()
            p50, p99 = pct(pe)
            c50, c99 = pct(self.compute.ring())
            u50, u99 = pct(self.cpu.ring())
            self._last_second = {
                "period_error_us": {"p50": p50, "p99": p99,
                                    "max": float(pe.max()) / 1e3 if pe.size else math.nan},
                "tick_compute_us": {"p50": c50, "p99": c99},
                "tick_cpu_us": {"p50": u50, "p99": u99}}
        return {**self._last_second, "deadline_misses": self.deadline_misses}

    def report(self, flight: bool) -> dict:
        s = self.stats
        comp = self.compute.summary(flight)
        return {
            "loop_period_error_us": s["period"].summary(flight),
            "loop_lateness_us": s["lateness"].summary(flight),
            "tick_compute_us": {"p50": comp["p50"], "p99": comp["p99"], "max": comp["max"]},
            "tick_cpu_us": self.cpu.summary(flight),
            "deadline_misses": self.flight_misses if flight else self.deadline_misses,
            "latency_us": {"mocap_to_command": _p(s["mocap"], flight),
                           "imu_to_command": _p(s["imu"], flight)},
            "ticks": self.compute.n(flight),
        }


def _p(st: Stat, flight: bool) -> dict:
    return {"p50": st.percentile_us(50, flight), "p99": st.percentile_us(99, flight),
            "n": st.n(flight)}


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
