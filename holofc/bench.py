"""`holofc bench`: what the flight code costs, measured here: step times and real-time
factors (wall clock), the core's tick and the whole daemon's, counted (instructions).

Wall-clock figures are medians and percentiles over many steps on whatever machine runs
it (a shared 2-core box in CI): compare ratios measured in one run, not absolute numbers
across runs. The counts (callgrind; holofc.tickcount, holofc.daemoncount) do not depend
on the machine's load. With --compare the Python (numpy) paths are measured in the same
run, for the ratio; with --sim-count the offline simulator is counted too (both take
minutes; the defaults, ~90 s).
"""

from __future__ import annotations

import os
import time

import numpy as np

from holofc import native as native_sel
from holofc import tickcount
from holofc.control.tracking import ControllerInput, TrackingController
from holofc.control.trajectory import eight_shape
from holofc.params import Params
from holofc.sim.plant.closed_loop import SimConfig, run_sim
from holofc.sim.plant.plant import Plant

__all__ = ["run_bench"]

SIM_COUNT_S = (0.5, 2.0)   # simulated seconds of the offline eights counted (callgrind)


def _pct(ns: np.ndarray) -> dict:
    us = ns / 1e3
    return {"p50": float(np.percentile(us, 50)), "p90": float(np.percentile(us, 90)),
            "p99": float(np.percentile(us, 99)), "max": float(us.max())}


def _controller_times(params: Params, steps: int) -> np.ndarray:
    """Controller step along the ideal eight-shape (state from the plant, as in flight)."""
    traj = eight_shape()
    ctrl = TrackingController(params)
    plant = Plant(params)
    ref = traj.sample(0.0)
    plant.set_state(ref.p_W, ref.v_W, ref.R_WD, ref.omega_D, np.zeros(4),
                    np.sqrt(ctrl.w_rest) * ctrl.sigma)
    x = ControllerInput()
    dt = 1.0 / params.rates.control_hz
    out = np.empty(steps, dtype=np.int64)
    clock = time.perf_counter_ns
    for k in range(steps):
        traj.sample(k * dt, ref)
        x.p_W[:] = plant.p_W
        x.v_W[:] = plant.v_W
        x.R_WB[:] = plant.R_WB
        x.omega_B[:] = plant.omega_B
        x.alpha_rad[:] = plant.alpha
        t0 = clock()
        c = ctrl.step(dt, ref, x)
        out[k] = clock() - t0
        plant.set_ideal_inputs(c.w_dot, c.w_alpha)
        plant.step(dt)
    return out


def _plant_times(params: Params, steps: int) -> np.ndarray:
    plant = Plant(params)
    plant.set_state([0, 0, 1], [0.1, 0, 0], np.eye(3), [0.01, 0.02, 0.0],
                    [0.05, -0.05, 0.02, 0.01], np.array([1, -1, 1, -1]) * 450.0)
    plant.set_ideal_inputs(np.array([1, -1, 1, -1]) * 100.0, [0.01, -0.01, 0.0, 0.0])
    dt = 1.0 / params.rates.control_hz
    out = np.empty(steps, dtype=np.int64)
    clock = time.perf_counter_ns
    for k in range(steps):
        t0 = clock()
        plant.step(dt)
        out[k] = clock() - t0
    return out


def _measure(params: Params, steps: int, duration_s: float) -> dict:
    ctrl = _controller_times(params, steps)
    plant = _plant_times(params, steps)
    rt, first = {}, {}
    for mode in ("ideal", "realistic"):
        # a short run first: the imports and first calls a mode makes once per process
        # (its wall time is reported beside the factor, not inside it)
        w = run_sim(SimConfig(scenario="eight", mode=mode, duration_s=0.2), params)
        first[f"{mode}_eight"] = w.summary["wall_time_s"]
        r = run_sim(SimConfig(scenario="eight", mode=mode, duration_s=duration_s), params)
        rt[f"{mode}_eight"] = r.summary["realtime_factor"]
    return {"controller_step_us": _pct(ctrl), "plant_step_us": _pct(plant),
            "realtime_factor": rt, "first_run_0_2s_wall_s": first}


def _ticks(native: bool, duration_s: float, sample: int, instructions: bool,
           sim: bool = False, say=None) -> dict:
    """The flight core's tick on the eight in lockstep, counted (holofc.tickcount):
    instructions per FLYING tick (callgrind) and allocations / GC collections; sim: the
    offline simulator's eights counted too (minutes)."""
    say = say or (lambda msg: None)
    out: dict = {}
    if instructions:
        say("core tick: the eight recorded in lockstep, then replayed under callgrind")
        r = tickcount.count_instructions(duration_s, native=native, sample=sample)
        out["tick_instructions"] = dict(r["flying"], ticks=r["flying_ticks"],
                                        sampled=r["sampled"],
                                        replay_mismatched_ticks=r["uc_tx_mismatched_ticks"])
        say(f"core tick counted: mean {r['flying']['mean'] / 1e3:.1f}k instructions")
    if sim and instructions:
        # the offline simulator's eight, everything inside run_sim counted, 0.5 s and 2 s
        # of it: the steady state (what each simulated second adds) and the set-up
        out["sim_instructions"] = {}
        for mode in ("ideal", "realistic"):
            c = tickcount.count_sim(mode, SIM_COUNT_S, native=native)
            out["sim_instructions"][f"{mode}_eight"] = {
                "per_sim_second": c["per_sim_second"], "per_step": c["per_step"],
                "setup": c["setup"], "durations_s": c["durations_s"]}
        say("offline simulator counted")
    return out


def _memory(native: bool, duration_s: float) -> dict:
    """count_memory in a process of its own: its allocation counter and gc callback count
    whatever their process does, and the other counts run beside it."""
    import json
    import subprocess
    import sys

    p = subprocess.run([sys.executable, "-m", "holofc.tickcount", "--memory", str(duration_s)],
                       env=tickcount._child_env(native), capture_output=True, text=True)
    if p.returncode != 0:
        raise RuntimeError(f"tick memory count failed ({p.returncode}): {p.stderr[-1500:]}")
    return {"tick_memory": json.loads(p.stdout)}


def _memory_said(native: bool, duration_s: float, say) -> dict:
    say("core tick: allocations and GC counted (a process of its own)")
    r = _memory(native, duration_s)
    say(f"core tick: {r['tick_memory']['alloc_blocks_per_tick']['mean']:.1f} blocks "
        "allocated per FLYING tick")
    return r


def _daemon(window_s: float, say) -> dict:
    """The whole daemon process counted (holofc.daemoncount): every thread, per tick."""
    from holofc import daemoncount

    r = daemoncount.count_daemon(window_s, runs=10, run_len=10,
                                 progress=lambda m: say(f"daemon: {m}"))
    say(f"daemon counted: mean {r['daemon_tick_instructions']['mean'] / 1e3:.1f}k "
        "instructions per tick")
    return {"daemon_tick_instructions": r["daemon_tick_instructions"],
            "daemon_sections": {k: round(v["per_tick"]) for k, v in r["sections"].items()},
            "daemon_count": {"window_ticks": r["window_ticks"], "wall_s": r["wall_s"],
                             "ticks_flown": r["ticks_flown"]}}


def run_bench(params: Params | None = None, steps: int = 5000, duration_s: float = 5.0,
              compare: bool = False, ticks: bool = True, tick_duration_s: float = 4.0,
              tick_sample: int = 100, daemon: bool = True, daemon_window_s: float = 2.0,
              sim_count: bool = False, progress=None) -> dict:
    """The figures of the paths in use (timed first, alone: they are wall clock), then the
    counts, which do not depend on the machine's load, side by side: the core's tick
    (tick_instructions, tick_memory) and the whole daemon (daemon_tick_instructions,
    daemon_sections) where valgrind is installed. About 90 s with the defaults.

    compare: also the Python (numpy) paths, timed and counted in the same run, and the
    ratios (several minutes); sim_count: the offline simulator's eights counted
    (sim_instructions, minutes). progress(msg): where the steps are told."""
    from concurrent.futures import ThreadPoolExecutor

    params = params or Params()
    t0 = time.monotonic()
    say = progress or (lambda msg: None)
    load = os.getloadavg()
    res = _measure(params, steps, duration_s)
    say(f"steps timed, real-time factors ideal {res['realtime_factor']['ideal_eight']:.0f}x, "
        f"realistic {res['realtime_factor']['realistic_eight']:.1f}x")
    cg = tickcount.have_valgrind()
    res.update(native=native_sel.native_enabled(), steps=steps, duration_s=duration_s)
    if ticks or daemon:
        jobs = []
        # side by side (no count depends on the load), two at a time on the two CPUs the
        # bench is planned for: the core's tick (the longest) and the daemon first, the
        # memory count (~13 s) when one of them is done. Three at once made the core's
        # count the last by ~60 s (122 s in all at load 6-7, 2026-12-25).
        with ThreadPoolExecutor(2) as ex:
            if ticks:
                jobs.append(ex.submit(_ticks, True, tick_duration_s, tick_sample, cg,
                                      sim_count, say))
            if daemon and cg:
                jobs.append(ex.submit(_daemon, daemon_window_s, say))
            if ticks:
                jobs.append(ex.submit(_memory_said, True, tick_duration_s, say))
            for f in jobs:
                res.update(f.result())
        if ticks:
            res["tick_flight"] = {"scenario": "eight", "duration_s": tick_duration_s,
                                  "instructions_counted": cg}
    if compare and native_sel.native_enabled():
        say("the Python (numpy) paths: timed, then counted (minutes)")
        with native_sel.python_paths():
            py = _measure(params, steps, duration_s)
        res["python_paths"] = py
        res["speedup"] = {
            "controller_step_p50": py["controller_step_us"]["p50"]
            / res["controller_step_us"]["p50"],
            "plant_step_p50": py["plant_step_us"]["p50"] / res["plant_step_us"]["p50"],
            "ideal_eight": res["realtime_factor"]["ideal_eight"]
            / py["realtime_factor"]["ideal_eight"],
            "realistic_eight": res["realtime_factor"]["realistic_eight"]
            / py["realtime_factor"]["realistic_eight"]}
        if ticks:
            with native_sel.python_paths():
                pt = _ticks(False, tick_duration_s, tick_sample, cg, sim_count, say)
            pt.update(_memory(False, tick_duration_s))
            py.update(pt)
            if "tick_instructions" in pt and "tick_instructions" in res:
                res["speedup"]["tick_instructions_mean"] = (
                    pt["tick_instructions"]["mean"] / res["tick_instructions"]["mean"])
    res.update(loadavg=[round(v, 2) for v in load], cpu_count=os.cpu_count(),
               bench_wall_s=round(time.monotonic() - t0, 1))
    return res
