"""The flight core's tick time around in-flight param/set requests, in lockstep.

A hover (realistic gains, seed 0) gets N param/set requests in flight, alternating
between two sets that pass the margin check (each blended in over 1 s) and, every
third, one that fails it (gains.k_H = 1000). FlightCore.step is wrapped through its
seam (core.step) with a perf_counter_ns timer; printed: the wall time of the ticks
that handled a request, of the ticks that took a verdict (holofc.core.requests:
CHECK_S after the request; on main the verdict is the request's own tick), and of
all other flying ticks, p50 / max in us, and the replies.

    .venv/bin/python tools/param_set_tick.py [--requests 12] [--seed 0] [--pace]

--pace: each tick starts no earlier than 2 ms after the one before on the wall clock
(the lockstep world's work included), sleeping in between as the daemon's timer does:
the worker's check then meets the ticks as in real time (without it the lockstep runs
~5x faster than real time, and the verdict tick waits for the check).
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from holofc.daemon.supervisor import State
from holofc.params import GAIN_PRESETS, Params
from holofc.sim.lockstep import CoreFaults, LockstepConfig, run_lockstep

MISSION = {"idle_s": 0.5, "takeoff_s": 2.5, "settle_s": 0.5, "ramp_s": 1.0, "land_s": 2.5}
T_AIR = 6.0
SPACING_S = 1.3


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--requests", type=int, default=12)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--pace", action="store_true")
    a = ap.parse_args()
    p = Params()
    p = p.replace(controller=p.controller.replace(gains_preset="realistic"),
                  gains=GAIN_PRESETS["realistic"])
    g = p.gains
    soft = {"gains.K_w1": [45.0] * 3, "gains.K_w2": [675.0] * 3, "gains.K_w3": [3375.0] * 3}
    back = {"gains.K_w1": list(g.K_w1), "gains.K_w2": list(g.K_w2),
            "gains.K_w3": list(g.K_w3)}
    bad = {"gains.k_H": 1000.0}
    sets, k = [], 0
    for i in range(a.requests):
        if i % 3 == 2:
            sets.append(bad)
        else:
            sets.append(soft if k % 2 == 0 else back)
            k += 1
    reqs = tuple((T_AIR + SPACING_S * i, "param/set", json.dumps({"changes": c}).encode())
                 for i, c in enumerate(sets))
    dur = T_AIR + SPACING_S * a.requests + 1.0
    times: list[tuple[int, bool, bool, int]] = []   # (ns, request tick, flying, tick)
    installed = []

    def hook(core, t_s):
        if installed:
            return
        installed.append(True)
        step = core.step
        deadline = [time.perf_counter_ns()]

        def timed(t_ns, tick, missed, inp):
            if a.pace:
                deadline[0] += 2_000_000
                wait = deadline[0] - time.perf_counter_ns()
                if wait > 0:
                    time.sleep(wait * 1e-9)
            has_req = any(r.path == "param/set" for r in inp.requests)
            t0 = time.perf_counter_ns()
            out = step(t_ns, tick, missed, inp)
            dt = time.perf_counter_ns() - t0
            times.append((dt, has_req, core.sup.state is State.FLYING, core.ticks))
            return out
        core.step = timed

    r = run_lockstep(LockstepConfig(scenario="hover", duration_s=dur, seed=a.seed,
                                    core_faults=CoreFaults(requests=reqs), mission=MISSION),
                     p, core_hook=hook)
    replies = r.counters["extra_replies"]
    req_ticks = [t for _, q, _, t in times if q]
    try:
        from holofc.core.requests import CHECK_S
        delay = round(CHECK_S * 500)
    except ImportError:      # before the check moved off the tick: decided at once
        delay = 0
    verdict_ticks = {t + delay for t in req_ticks} if delay else set()

    def stats(xs):
        xs = np.array(xs) / 1e3
        return f"n {len(xs)} p50 {np.median(xs):.0f} us max {xs.max():.0f} us"

    print("outcome", r.outcome, "rows_sha256", r.rows_sha256)
    print("request ticks:", stats([d for d, q, _, _ in times if q]),
          "each (us):", [round(d / 1e3) for d, q, _, _ in times if q])
    if verdict_ticks:
        print("verdict ticks:", stats([d for d, _, _, t in times if t in verdict_ticks]))
    print("other flying ticks:", stats([d for d, q, f, t in times
                                        if f and not q and t not in verdict_ticks]))
    print("replies ok:", [x["ok"] for x in replies])
    print("refusal:", next((x["reason"][:90] for x in replies if not x["ok"]), None))


if __name__ == "__main__":
    main()
