"""Fly the paper's Sect. II-C eight from a lab script (docs/trajectories.md, "Client").

    python examples/client_fly.py               # against a running daemon (holofc run)
    python examples/client_fly.py --lockstep    # FlightCore + emulated boards, virtual clock

Arms, flies the trajectory file (take-off, approach, the eight, return, landing), prints
what the daemon checked and the tracking, disarms. Exit 0 when the flight completed.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from holofc.client import RefusedError, Vehicle

FILE = Path(__file__).resolve().parent.parent / "holofc/data/trajectories/eight_builtin.csv"


def fly(v: Vehicle, path=FILE) -> dict:
    v.wait_ready(timeout_s=10.0)
    v.arm(retry_s=5.0)
    v.wait_armed_idle(timeout_s=5.0)
    try:
        reply = v.fly(path)
    except RefusedError as exc:          # not ARMED, or infeasible: the daemon says why
        print(f"refused: {exc}")
        v.disarm()
        raise
    m = reply["feasibility"]["maxima"]
    print(f"checked: max tilt {m['tilt_abs_max_deg']:.1f} deg, spins "
          f"{m['wbar_min_rad_s']:.0f}..{m['wbar_max_rad_s']:.0f} rad/s")
    v.wait_for_phase("trajectory", timeout_s=30.0)
    errors = []
    while True:                          # sample the tracking while on the trajectory
        tel = v.telemetry()
        if tel["phase"] != "trajectory":
            break
        errors.append(sum(e * e for e in tel["e_P_W"]) ** 0.5)
        v.sleep(0.5)
    v.wait_landed(timeout_s=120.0)
    v.disarm()
    mean = sum(errors) / len(errors)
    print(f"flown: {len(errors)} samples on the trajectory, mean |e_P| {mean * 1e3:.2f} mm, "
          f"max {max(errors) * 1e3:.2f} mm; state {v.status()}")
    return {"mean_e_P_m": mean, "max_e_P_m": max(errors), "samples": len(errors)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lockstep", action="store_true",
                    help="fly the emulated boards on a virtual clock (no daemon needed)")
    ap.add_argument("--seed", type=int, default=0, help="lockstep seed (default 0)")
    ap.add_argument("--vehicle", default="holo1", help="the daemon's vehicle name")
    args = ap.parse_args(argv)
    v = Vehicle.lockstep(seed=args.seed) if args.lockstep else Vehicle.connect(args.vehicle)
    with v:
        fly(v)
    return 0


if __name__ == "__main__":
    sys.exit(main())
