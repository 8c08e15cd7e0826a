"""Issue 21, campaign seed 21 flight 112: an IMU stall (8.08-8.78 s) during a low-battery
landing (pack at 0.82x), re-flown with the same faults on other world seeds.

The flight's fault schedule (draw_flight(21, 112)) is kept; only the lockstep seed (the
world's noise, the vehicle's draws) changes, seed k = base seed + k. Deterministic:
lockstep on a virtual clock. Prints one line per seed and the count lost.

    python tools/imu_substitute_bench.py [--seeds 36] [--json]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys

CAMPAIGN_SEED, INDEX = 21, 112


def fly_seed(k: int, realism: str = "flight", ident: bool = True) -> dict:
    """Flight 112's faults on world seed base + k (k = 0: the campaign's own flight);
    ident False: without the pre-takeoff servo identification (the controller the
    campaign lost it with)."""
    from holofc.params import GAIN_PRESETS, Params
    from holofc.sim.campaign.campaign import _configure, draw_flight
    from holofc.sim.lockstep import run_lockstep

    flight = draw_flight(CAMPAIGN_SEED, INDEX)
    cfg = _configure(flight, None, "python", realism)
    cfg = dataclasses.replace(cfg, seed=flight.seed + k)
    params = Params()
    params = params.replace(controller=params.controller.replace(gains_preset="realistic"),
                            gains=GAIN_PRESETS["realistic"])
    params = params.replace(controller=params.controller.replace(smith_preflight_ident=ident))
    res = run_lockstep(cfg, params)
    t = res.truth or {}
    return {"k": k, "seed": cfg.seed, "outcome": res.outcome, "reason": res.reason,
            "attitude_error_max_rad": t.get("attitude_error_max_rad"),
            "imu_substituted_ticks": (res.counters or {}).get("imu_substituted_ticks")}


def bench(n_seeds: int, realism: str = "flight", first: int = 0,
          ident: bool = True) -> list[dict]:
    return [fly_seed(k, realism, ident) for k in range(first, first + n_seeds)]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=36)
    ap.add_argument("--first", type=int, default=0)
    ap.add_argument("--realism", default="flight")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--no-ident", action="store_true",
                    help="without the pre-takeoff servo identification")
    a = ap.parse_args(argv)
    rows = bench(a.seeds, a.realism, a.first, ident=not a.no_ident)
    lost = [r for r in rows if r["outcome"] == "lost_control"]
    if a.json:
        print(json.dumps({"rows": rows, "lost": len(lost), "n": len(rows)}))
    else:
        for r in rows:
            print(f"k={r['k']:3d} seed={r['seed']} {r['outcome']:16s} "
                  f"att_max={r['attitude_error_max_rad']:.3f} {r['reason']}")
        print(f"lost {len(lost)}/{len(rows)}: k = {[r['k'] for r in lost]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
