"""The campaign flights that carry a `param_draw` (an in-flight parameter set drawn from
the whole accepted space), flown one by one as `holofc campaign --only` flies them.

    .venv/bin/python tools/param_draw_flights.py [--seed 2026] [--flights 1000]
        [--realism flight] [--list] [--no-pulse]

--list: only the schedule (holofc.sim.campaign.campaign.draw_flight, nothing flown):
each flight's set and the in-flight check's verdict on it, with and without the tilt
pulse (holofc.control.stability.tilt_pulse) -- the sets are checked against the shipped
parameters, where each campaign flight starts. --no-pulse: fly with the check as it was
before the pulse (the linear margins only), for the before/after figures of
docs/operations.md ("Parameter sets in flight"). Prints one line per flight and the
outcomes, the losses and the defects.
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


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seed", type=int, default=2026)
    ap.add_argument("--flights", type=int, default=1000)
    ap.add_argument("--realism", default=None)
    ap.add_argument("--list", action="store_true")
    ap.add_argument("--no-pulse", action="store_true")
    a = ap.parse_args()
    p = Params()
    p = p.replace(controller=p.controller.replace(gains_preset="realistic"),
                  gains=GAIN_PRESETS["realistic"])
    found = []
    for i in range(a.flights):
        for f in draw_flight(a.seed, i).faults:
            if f.kind == "param_draw":
                found.append((i, f.params["changes"]))
    if a.list:
        changed = 0
        for i, ch in found:
            new, keys = plan(p, ch, live_only=True)
            with_pulse = flight_check(p, new, keys)
            saved = stability.PulseResult.failures
            stability.PulseResult.failures = _no_pulse
            try:
                without = flight_check(p, new, keys)
            finally:
                stability.PulseResult.failures = saved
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
