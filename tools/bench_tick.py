"""Per-section cost of the daemon's tick, in one process, on the emulated boards.

The daemon (holofc.daemon.loop.Daemon, its real tick) and the emulator's boards and
plant (holofc.sim.emulate.EmulatedBoards) run in this process on virtual time: every
2 ms period the emulator steps once (IMU frames into the IMU pty, a pose into the
daemon's LatestSlot every 5 ms), the daemon reads its two ptys through SerialLink as it
does in flight, then ticks 1 ms later. The uC pty carries the daemon's real writes to
the emulated uC board, so the write syscalls are the ones the daemon pays. The daemon
module's clock is virtual time plus the real time spent inside the current tick, so its
own statistics (tick compute and CPU time, latencies) are those of the tick's work.

With sections on (default), methods on the tick's path are wrapped with
perf_counter_ns accumulators (~0.2 us of overhead per wrapped call): per call p50/p99,
calls per tick and the mean per tick, over the FLYING ticks only, plus the rest of the
tick (total minus the outer sections). --no-sections gives the totals without wrappers.
The tick wall time is also split by what the tick had to do (a pose accepted, a TILT_CMD
written, both, neither): whether the tail is one kind of tick or all of them.

    .venv/bin/python tools/bench_tick.py                      # eight, 10 s of scenario
    .venv/bin/python tools/bench_tick.py --duration 30 --json
    .venv/bin/python tools/bench_tick.py --no-sections        # totals only

Back-to-back ticks run with warmer caches than the daemon's (2 ms apart, another
process in between): the figures are lower than in `holofc demo`, the shares similar.
Prints medians and percentiles; nothing passes or fails.
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import select
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

try:
    import holofc  # noqa: F401
except ModuleNotFoundError:  # run from a checkout without `pip install -e .`
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import holofc.daemon.loop as loopmod
from holofc.control import mission as mission_mod
from holofc.daemon.config import config_from_dict
from holofc.daemon.loop import Daemon
from holofc.daemon.supervisor import State
from holofc.io.serial_link import SerialLink
from holofc.params import Params
from holofc.sim.emulate import EmulatedBoards, EmulatorConfig

PERIOD_NS = 2_000_000
TICK_OFFSET_NS = 1_000_000     # the daemon ticks half a period after the emulator
MOCAP_TRANSPORT_NS = 300_000   # pose arrival after its capture (Zenoh on loopback)


class _VClock:
    """Stands in for the `time` module inside holofc.daemon.loop: virtual time plus the
    real time elapsed since the current tick began."""

    def __init__(self) -> None:
        self.v_ns = 0
        self.r_ns = time.perf_counter_ns()
        self.thread_time_ns = time.thread_time_ns
        self.perf_counter_ns = time.perf_counter_ns
        self.strftime = time.strftime
        self.gmtime = time.gmtime
        self.monotonic = time.monotonic
        self.time_ns = time.time_ns

    def set(self, v_ns: int) -> None:
        self.v_ns = v_ns
        self.r_ns = time.perf_counter_ns()

    def monotonic_ns(self) -> int:
        return self.v_ns + (time.perf_counter_ns() - self.r_ns)


class _Timer:
    """What the tick reads of PeriodicTimer."""

    def __init__(self, start_ns: int) -> None:
        self.start_ns = start_ns
        self.period_ns = PERIOD_NS
        self.wakeups = 0
        self.last_period_error_ns = 0

    def close(self) -> None:
        pass


class _Loop:
    """What the daemon asks of its asyncio loop; call_soon work runs after the tick."""

    def __init__(self) -> None:
        self.soon: list = []

    def call_soon(self, fn, *args):
        self.soon.append((fn, args))

    def call_later(self, _delay, fn, *args):
        return None

    def add_reader(self, *_a) -> None:
        pass

    def remove_reader(self, *_a) -> None:
        pass

    def add_writer(self, *_a) -> None:
        pass

    def remove_writer(self, *_a) -> None:
        pass

    def is_closed(self) -> bool:
        return False


class _Pub:
    def __init__(self) -> None:
        self.puts = 0
        self.bytes = 0

    def put(self, payload) -> None:
        self.puts += 1
        self.bytes += len(payload)


class Sections:
    """perf_counter_ns around wrapped callables; per-call samples while recording."""

    def __init__(self) -> None:
        self.samples: dict[str, list[int]] = {}
        self.tick_sum: dict[str, int] = {}
        self.outer: set[str] = set()
        self.recording = False

    def wrap(self, name: str, fn, outer: bool = True):
        samples = self.samples.setdefault(name, [])
        self.tick_sum.setdefault(name, 0)
        if outer:
            self.outer.add(name)
        pc = time.perf_counter_ns

        def wrapped(*args, **kw):
            t0 = pc()
            try:
                return fn(*args, **kw)
            finally:
                if self.recording:
                    dt = pc() - t0
                    samples.append(dt)
                    self.tick_sum[name] += dt
        return wrapped

    def tick_outer_ns(self) -> int:
        return sum(self.tick_sum[n] for n in self.outer)

    def reset_tick(self) -> None:
        for k in self.tick_sum:
            self.tick_sum[k] = 0


def _pcts(ns) -> dict:
    a = np.asarray(ns, dtype=np.float64) / 1e3
    if a.size == 0:
        return {"n": 0, "p50": math.nan, "p99": math.nan, "mean": math.nan}
    return {"n": int(a.size), "p50": float(np.percentile(a, 50)),
            "p99": float(np.percentile(a, 99)), "mean": float(a.mean())}


def run(scenario: str, duration_s: float, sections: bool, seed: int = 0,
        pace_us: float = 0.0) -> dict:
    params = Params()
    tmp = tempfile.TemporaryDirectory(prefix="bench_tick-")
    d_tmp = Path(tmp.name)
    clock = _VClock()
    loopmod.time = clock  # the daemon module's clock only
    try:
        emu = EmulatedBoards(params, EmulatorConfig(imu_port=str(d_tmp / "imu"),
                                                    uc_port=str(d_tmp / "uc"), seed=seed))
        cfg = config_from_dict({"log": {"dir": str(d_tmp / "log")},
                                "serial": {"imu": {"path": str(d_tmp / "imu")},
                                           "uc": {"path": str(d_tmp / "uc")}}})
        d = Daemon(cfg, params)
        return _run(emu, d, clock, scenario, duration_s, sections, pace_us * 1e-6)
    finally:
        loopmod.time = time
        tmp.cleanup()


def _run(emu: EmulatedBoards, d: Daemon, clock: _VClock, scenario: str, duration_s: float,
         sections: bool, pace_s: float = 0.0) -> dict:
    t0 = 10_000_000_000
    clock.set(t0)
    loop = _Loop()
    d._loop = loop
    d.t0_ns = t0
    d.timer = timer = _Timer(t0 + TICK_OFFSET_NS)
    d._pubs = {n: _Pub() for n in ("state", "event", "summary")}
    mocap_slot = d.mocap_slot
    v_arrival = [t0]

    def put(pub, payload):
        if pub == "mocap":
            mocap_slot.put(payload, v_arrival[0] + MOCAP_TRANSPORT_NS)

    emu._pub_mocap, emu._pub_truth, emu._pub_status = "mocap", "truth", "status"
    emu._put = put
    emu.imu_port.open()
    emu.uc_port.open()
    emu.start_ns = t0
    emu._warm_up()
    imu_link = SerialLink(d.cfg.serial_imu.path, lambda b, _t: d.imu.on_bytes(b, v_arrival[0]),
                          on_state=d._on_imu_state, loop=loop, name="imu")
    uc_link = SerialLink(d.cfg.serial_uc.path, lambda b, _t: d.uc.on_bytes(b, v_arrival[0]),
                         on_state=d._on_uc_state, loop=loop, name="uc")
    d.imu_link, d.uc_link = imu_link, uc_link
    d.uc.write = uc_link.write
    imu_link.start()
    uc_link.start()
    d._warm_up()
    links = (imu_link, uc_link)

    sec = Sections() if sections else None
    if sec is not None:
        st = d.stack
        st.on_imu = sec.wrap("on_imu", st.on_imu)
        st.on_mocap = sec.wrap("on_mocap (estimator)", st.on_mocap)
        st.step = sec.wrap("FlightStack.step", st.step)
        d.mocap.take = sec.wrap("mocap.take (decode+checks)", d.mocap.take)
        d.rates_from_pose.on_pose = sec.wrap("RateFromPose.on_pose", d.rates_from_pose.on_pose)
        d.sup.update = sec.wrap("Supervisor.update", d.sup.update)
        cmds = "commands: encode + write"
        if hasattr(d, "_send_commands"):   # SPIN_CMD and/or TILT_CMD, latency statistics
            d._send_commands = sec.wrap(cmds, d._send_commands)
        else:                              # before it existed (same work, two calls)
            d._send_spin = sec.wrap(cmds, d._send_spin)
            d.uc.send_tilt = sec.wrap(cmds, d.uc.send_tilt)
        uc_link.write = sec.wrap("  of which SerialLink.write", uc_link.write, outer=False)
        d.uc.write = uc_link.write
        d._log_row = sec.wrap("flight log row", d._log_row)
        d.flight.add = sec.wrap("FlightStats.add", d.flight.add)
        d.sd.watchdog_due = sec.wrap("watchdog", d.sd.watchdog_due)
        d.timing.add_compute = sec.wrap("timing.add_compute", d.timing.add_compute)
        d.timing.add_period = sec.wrap("timing.add_period", d.timing.add_period)
        mission_mod.Mission.sample = sec.wrap("reference (Mission.sample)",
                                              mission_mod.Mission.sample)
    read_ns: list[int] = []
    soon_ns: dict[str, list[int]] = {}
    tick_wall: list[int] = []
    tick_cpu: list[int] = []
    rest_ns: list[int] = []
    kind_wall: dict[str, list[int]] = {}   # tick wall by what the tick had to do
    acc = d.stack.estimator.counters
    gc.collect()
    gc.freeze()
    d.gc_watch.install()

    phase = "wait"
    t_phase_ns = t0
    flight_ticks = 0
    j = 0
    max_ticks = int((duration_s + 120.0) * 500)
    try:
        while j < max_ticks:
            t_emu = t0 + j * PERIOD_NS
            # the emulator's period: the uC board takes what the daemon wrote
            clock.set(t_emu)
            rx = emu.uc_port.read()
            if j % 10 == 0:
                emu.imu_port.read()  # how the emulator sees that a reader is attached
            v_arrival[0] = t_emu
            emu._step(j, rx)
            # the daemon's readers (outside the tick, on the loop thread)
            r0 = time.perf_counter_ns()
            v_arrival[0] = t_emu + 100_000
            ready, _, _ = select.select([lk._fd for lk in links if lk.is_up], [], [], 0)
            for lk in links:  # only when readable, as epoll would call them
                if lk.is_up and lk._fd in ready:
                    lk._on_readable()
            if uc_link.out_pending:
                uc_link._on_writable()
            read_dt = time.perf_counter_ns() - r0
            # the tick
            t_ns = t_emu + TICK_OFFSET_NS
            timer.wakeups += 1
            flying = d.sup.state is State.FLYING
            if sec is not None:
                sec.recording = flying
                sec.reset_tick()
            clock.set(t_ns)
            if pace_s:  # idle before the tick, as the real loop sleeps until its deadline
                time.sleep(pace_s)
            n_acc = acc.accepted
            c0 = time.thread_time_ns()
            w0 = time.perf_counter_ns()
            d._tick(j, 1, t_ns)
            w1 = time.perf_counter_ns()
            c1 = time.thread_time_ns()
            if flying:
                flight_ticks += 1
                tick_wall.append(w1 - w0)
                tick_cpu.append(c1 - c0)
                kind = ("pose" if acc.accepted != n_acc else "no pose") + (
                    ", TILT_CMD" if d._tilt_sent else "")
                kind_wall.setdefault(kind, []).append(w1 - w0)
                read_ns.append(read_dt)
                if sec is not None:
                    rest_ns.append(w1 - w0 - sec.tick_outer_ns())
            if sec is not None:
                sec.recording = False
            # after the tick: call_soon work (telemetry JSON, events, log flush)
            soon, loop.soon = loop.soon, []
            for fn, args in soon:
                s0 = time.perf_counter_ns()
                fn(*args)
                if flying:
                    soon_ns.setdefault(getattr(fn, "__name__", str(fn)), []).append(
                        time.perf_counter_ns() - s0)
            # the ground station
            t_rel_s = (t_ns - t_phase_ns) * 1e-9
            if phase == "wait" and t_rel_s > 1.0:
                ok, why = d.command("arm", {})
                if not ok:
                    raise RuntimeError(f"arm refused: {why}")
                phase, t_phase_ns = "armed", t_ns
            elif phase == "armed" and t_rel_s > 0.3:
                ok, why = d.command("fly", {"scenario": scenario, "duration_s": duration_s})
                if not ok:
                    raise RuntimeError(f"fly refused: {why}")
                phase, t_phase_ns = "flying", t_ns
            elif phase == "flying" and d.sup.state is not State.FLYING:
                break
            j += 1
    finally:
        d.gc_watch.remove()
        gc.unfreeze()
        d._close_log()
        imu_link.close()
        uc_link.close()
        emu.imu_port.close()
        emu.uc_port.close()
    summ = d.last_summary or {}
    rep = d.timing.report(flight=True)
    out = {
        "scenario": scenario, "duration_s": duration_s, "flight_ticks": flight_ticks,
        "final_state": d.sup.state.name, "sections_on": sections,
        "position_error_mean_mm": (summ.get("position_error_m", {}).get("mean", math.nan)
                                   * 1e3),
        "tick_wall_us": _pcts(tick_wall), "tick_cpu_us": _pcts(tick_cpu),
        "tick_wall_by_kind_us": {k: _pcts(v) for k, v in sorted(kind_wall.items())},
        "daemon_tick_compute_us": rep["tick_compute_us"],
        "latency_us": rep["latency_us"],
        "readers_us": _pcts(read_ns),
        "after_tick_us": {k: _pcts(v) for k, v in soon_ns.items()},
        "gc": d.gc_watch.report(),
    }
    if sec is not None:
        rows = {}
        for name, s in sec.samples.items():
            p = _pcts(s)
            p["calls_per_tick"] = len(s) / flight_ticks if flight_ticks else math.nan
            p["per_tick_mean"] = sum(s) / 1e3 / flight_ticks if flight_ticks else math.nan
            rows[name] = p
        rows["rest of the tick"] = dict(_pcts(rest_ns), calls_per_tick=1.0,
                                        per_tick_mean=float(np.mean(rest_ns)) / 1e3
                                        if rest_ns else math.nan)
        out["sections_us"] = rows
    return out


def _print(r: dict) -> None:
    def f(x):
        return "   -  " if x is None or (isinstance(x, float) and math.isnan(x)) else f"{x:6.1f}"

    print(f"bench_tick: {r['scenario']} {r['duration_s']:g} s, {r['flight_ticks']} flying ticks,"
          f" final {r['final_state']}, position error mean {r['position_error_mean_mm']:.1f} mm")
    tw, tc = r["tick_wall_us"], r["tick_cpu_us"]
    print(f"  tick wall  p50 {f(tw['p50'])} p99 {f(tw['p99'])} mean {f(tw['mean'])} us"
          f"   (cpu p50 {f(tc['p50'])} p99 {f(tc['p99'])})")
    for kind, p in r["tick_wall_by_kind_us"].items():
        print(f"    {kind:18s} {p['n'] / max(1, r['flight_ticks']):5.1%} of ticks: "
              f"p50 {f(p['p50'])} p99 {f(p['p99'])} us")
    lat = r["latency_us"]
    print(f"  latency imu->cmd p50 {lat['imu_to_command']['p50']:.0f} us, "
          f"mocap->cmd p50 {lat['mocap_to_command']['p50']:.0f} us (virtual clock)")
    if "sections_us" in r:
        print(f"  {'section':34s} {'calls/tick':>10s} {'p50':>6s} {'p99':>6s} {'us/tick':>7s}")
        for name, p in r["sections_us"].items():
            print(f"  {name:34s} {p['calls_per_tick']:10.2f} {f(p['p50'])} {f(p['p99'])} "
                  f"{f(p['per_tick_mean'])}")
    rd = r["readers_us"]
    print(f"  outside the tick: readers p50 {f(rd['p50'])} p99 {f(rd['p99'])}; after the tick:"
          + ", ".join(f" {k} p50 {f(v['p50'])} p99 {f(v['p99'])} (n {v['n']})"
                      for k, v in r["after_tick_us"].items()))
    print(f"  gc {r['gc']}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="eight", choices=("eight", "hover", "rotate"))
    ap.add_argument("--duration", type=float, default=10.0, help="scenario seconds")
    ap.add_argument("--no-sections", action="store_true", help="no wrappers: totals only")
    ap.add_argument("--repeat", type=int, default=1, help="runs (each printed)")
    ap.add_argument("--pace-us", type=float, default=0.0, metavar="US",
                    help="sleep US before each tick (the real loop idles until its deadline; "
                         "0: ticks back to back, warm caches)")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    if not 0.0 <= a.pace_us <= 100_000.0:
        ap.error(f"--pace-us {a.pace_us}: must be in [0, 100000]")
    results = []
    for _ in range(a.repeat):
        r = run(a.scenario, a.duration, not a.no_sections, pace_us=a.pace_us)
        results.append(r)
        if not a.json:
            _print(r)
    if a.json:
        print(json.dumps(results if a.repeat > 1 else results[0], indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
