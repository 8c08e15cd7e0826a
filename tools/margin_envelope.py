"""One-axis envelope of the realistic eight (issue 20, "Margin"): each mismatch alone at
fixed points of its range, around a realism profile, a few seeds each.

    python tools/margin_envelope.py [--seeds 3] [--duration 20] [--realism flight]
                                    [--controller holofc|paper] [--workers 2]

Point (KEY, v, s) flies `holofc sweep eight --runs 1 --seed s --realism PROFILE --vary
KEY=uniform:v:v` (run seed s * 1e6); prints one row per run and the failures' count.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from multiprocessing import Pool

from holofc.params import Params, controller_design
from holofc.sim.campaign.sweep import SweepSpec, parse_dist, run_one

AXES = {"servo.bandwidth_scale": [0.6, 0.7, 0.8, 1.2, 1.6],
        "servo.delay_scale": [0.5, 1.0, 1.5, 2.0],
        "mocap.latency_s": [0.0, 0.005, 0.01, 0.015, 0.02],
        "body.mass_scale": [0.9, 1.1],
        "propeller.thrust_scale": [0.9, 1.1]}


def _job(a):
    key, v, seed, dur, base, controller = a
    spec = SweepSpec(scenario="eight", runs=1, seed=seed, duration_s=dur, base=base,
                     vary=((key, parse_dist(f"{key}=uniform:{v}:{v}")[1]),))
    return key, v, seed, run_one(spec, 0, controller_design(Params(), controller))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--duration", type=float, default=20.0)
    ap.add_argument("--realism", default="flight")
    ap.add_argument("--controller", choices=("holofc", "paper"), default="holofc")
    ap.add_argument("--workers", type=int, default=2)
    a = ap.parse_args(argv)
    jobs = [(k, v, s, a.duration, a.realism, a.controller)
            for k, vs in AXES.items() for v in vs for s in range(a.seeds)]
    t0 = time.time()
    with Pool(a.workers) as pool:
        res = pool.map(_job, jobs)
    n_fail, worst = 0, 0.0
    for k, v, s, r in res:
        ok = r["stable"]
        n_fail += not ok
        if ok:
            worst = max(worst, r["e_P_max_m"])
        mm = lambda x: math.nan if x is None else 1e3 * x  # noqa: E731
        print(f"{k:24s} {v:6.3f} seed {s}  {'ok  ' if ok else 'FAIL'}  "
              f"mean {mm(r['e_P_mean_m']):7.2f}"
              f"  max {mm(r['e_P_max_m']):8.2f} mm  {'' if ok else r['unstable_reason']}")
    print(f"{a.controller} on {a.realism}: {n_fail} of {len(res)} fail; worst max |e_P| of the "
          f"others {worst * 1e3:.1f} mm; wall {time.time() - t0:.0f} s")
    return 0 if n_fail == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
