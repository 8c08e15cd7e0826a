"""The campaign flights that carry a `param_draw` (an in-flight parameter set drawn from
the whole accepted space), flown one by one as `holofc campaign --only` flies them.

    .venv/bin/python tools/param_draw_flights.py [--seed 2026] [--flights 1000]
        [--realism flight] [--list] [--no-pulse]
    .venv/bin/python tools/param_draw_flights.py --draws 5000 --draw-seed 11
    .venv/bin/python tools/param_draw_flights.py --fly-set '{"controller.smith_kp": 6}'
        [--only 590] [--realism flight] [--no-pulse]

--list: only the schedule (holofc.sim.campaign.campaign.draw_flight, nothing flown):
each flight's set and the in-flight check's verdict on it, with and without the tilt
pulse (holofc.control.stability.tilt_pulse) -- the sets are checked against the shipped
parameters, where each campaign flight starts. --no-pulse: fly with the check as it was
before the pulse (the linear margins only), for the before/after figures of
docs/operations.md ("Parameter sets in flight"). Prints one line per flight and the
outcomes, the losses and the defects.

--draws N: N sets from param_draw's generator (holofc.sim.campaign.campaign._param_draw,
numpy generator --draw-seed), nothing flown: how many the check refuses with and
without the pulse, and the sets only the pulse refuses. --fly-set JSON: fly flight
--only's schedule (default 590) with its param_draw replaced by this set.
"""

from __future__ import annotations

import argparse
import json
from collections import Counter

from holofc.control import stability
from holofc.daemon.params_tx import flight_check, plan
from holofc.params import GAIN_PRESETS, Params
from holofc.sim.campaign.campaign import draw_flight, fly


def _no_pulse(self, pulse=None) -> list[str]:
    return []


def _verdicts(p, ch) -> tuple[str | None, str | None]:
    """The check's reply on the set ch from p: (with the pulse, without it)."""
    new, keys = plan(p, ch, live_only=True)
    with_pulse = flight_check(p, new, keys)
    saved = stability.PulseResult.failures
    stability.PulseResult.failures = _no_pulse
    try:
        return with_pulse, flight_check(p, new, keys)
    finally:
        stability.PulseResult.failures = saved


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--flights", type=int, default=1000)
    ap.add_argument("--realism", default=None)
    ap.add_argument("--list", action="store_true")
    ap.add_argument("--no-pulse", action="store_true")
    ap.add_argument("--draws", type=int, default=0)
    ap.add_argument("--draw-seed", type=int, default=7)
    ap.add_argument("--fly-set", default=None)
    ap.add_argument("--only", type=int, default=590)
    a = ap.parse_args()
    p = Params()
    p = p.replace(controller=p.controller.replace(gains_preset="realistic"),
                  gains=GAIN_PRESETS["realistic"])
    if a.draws:
        import numpy as np

        from holofc.sim.campaign.campaign import _param_draw

        rng = np.random.default_rng(a.draw_seed)
        n_with = n_without = 0
        for _ in range(a.draws):
            ch = _param_draw(rng, 8.0)[0]["changes"]
            w, wo = _verdicts(p, ch)
            n_with += w is not None
            n_without += wo is not None
            if w is not None and wo is None:
                print("refused by the pulse only:", json.dumps(ch))
        print(f"{a.draws} draws (generator seed {a.draw_seed}): refused {n_without} without "
              f"the pulse, {n_with} with it")
        return
    if a.fly_set is not None:
        import holofc.sim.campaign.campaign as camp

        if a.no_pulse:
            stability.PulseResult.failures = _no_pulse
        ch = json.loads(a.fly_set)
        draw = camp.draw_flight

        def with_set(seed, index):
            f = draw(seed, index)
            for x in f.faults:
                if x.kind == "param_draw":
                    x.params["changes"] = dict(ch)
            return f
        camp.draw_flight = with_set
        r = fly(a.seed, a.only, realism=a.realism)
        print(a.only, json.dumps(ch), r["outcome"], "DEFECT" if r["defect"] else "",
              r["reason"][:100], f"attitude error max {r['attitude_error_max_rad']:.3f} rad")
        return
    found = []
    for i in range(a.flights):
        for f in draw_flight(a.seed, i).faults:
            if f.kind == "param_draw":
                found.append((i, f.params["changes"]))
    if a.list:
        changed = 0
        for i, ch in found:
            with_pulse, without = _verdicts(p, ch)
            changed += (with_pulse is None) != (without is None)
            print(i, json.dumps(ch), "accepted" if with_pulse is None else "refused",
                  "(without the pulse: " + ("accepted" if without is None else "refused")
                  + ")")
        print(f"{len(found)} flights with a param_draw of {a.flights}; verdicts the pulse "
              f"changes: {changed}")
        return
    if a.no_pulse:
        stability.PulseResult.failures = _no_pulse
    rows = []
    for i, _ in found:
        r = fly(a.seed, i, realism=a.realism)
        rows.append(r)
        print(i, r["outcome"], "DEFECT" if r["defect"] else "", r["reason"][:100])
    lost = [r["index"] for r in rows if r["outcome"] == "lost_control"]
    defects = [r["index"] for r in rows if r["defect"]]
    print(f"{len(rows)} flights: {dict(Counter(r['outcome'] for r in rows))}; "
          f"lost {len(lost)} {lost}; defects {len(defects)} {defects}")


if __name__ == "__main__":
    main()
