"""Random feasible trajectories for the campaign (holofc campaign --kind trajectories).

Flight i of campaign seed S flies, instead of the hover or the piece of the eight, a
trajectory file drawn from SeedSequence([S, i, 23]) (its own stream: the fault schedule
is the one the fault campaign draws for the same flight), under those faults:

  waypoints  4-6, at t = 0, then every 1.5-2.5 s (SCENARIO_S = 8 s in all)
  positions  in the box BOX_MIN_M .. BOX_MAX_M (inside the default flight volume with a
             margin), each step at most STEP_SPEED_M_S times its time step (the spline's
             peak speed stays near 1 m/s)
  attitude   roll and pitch in +-ROLL_PITCH_MAX_RAD, yaw a random walk of at most
             YAW_STEP_MAX_RAD a step (it may pass +-pi: no wrap in the file format)

A draw that `holofc plan`'s check (from hover at (0, 0, height)) refuses is drawn again,
up to 50 times: the flights sample the feasibility set, not its outside (the daemon
checks them again before it flies them).
"""

from __future__ import annotations

import math

import numpy as np

from holofc.control import feasibility, trajfile
from holofc.control.mission import trajectory_flight

__all__ = ["draw_trajectory", "BOX_MIN_M", "BOX_MAX_M", "SCENARIO_S"]

SCENARIO_S = 8.0
BOX_MIN_M = (-1.5, -1.5, 0.6)
BOX_MAX_M = (1.5, 1.5, 1.8)
STEP_SPEED_M_S = 0.5
ROLL_PITCH_MAX_RAD = 0.5
YAW_STEP_MAX_RAD = 1.0
_TRIES = 50
_STREAM = 23


def _draw(rng) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    n = int(rng.integers(4, 7))
    dt = rng.uniform(1.5, 2.5, size=n - 1)
    t = np.concatenate([[0.0], np.cumsum(dt)])
    t *= SCENARIO_S / t[-1]
    lo, hi = np.array(BOX_MIN_M), np.array(BOX_MAX_M)
    p = np.zeros((n, 3))
    p[0] = rng.uniform(lo, hi)
    for i in range(1, n):
        step = rng.normal(size=3)
        step *= rng.uniform(0.0, STEP_SPEED_M_S * (t[i] - t[i - 1])) / np.linalg.norm(step)
        p[i] = np.clip(p[i - 1] + step, lo, hi)
    rpy = np.zeros((n, 3))
    rpy[:, :2] = rng.uniform(-ROLL_PITCH_MAX_RAD, ROLL_PITCH_MAX_RAD, size=(n, 2))
    rpy[:, 2] = rng.uniform(-math.pi, math.pi) + np.concatenate(
        [[0.0], np.cumsum(rng.uniform(-YAW_STEP_MAX_RAD, YAW_STEP_MAX_RAD, size=n - 1))])
    return t, p, rpy


def draw_trajectory(campaign_seed: int, index: int, params, height_m: float = 1.0,
                    volume=((-3.0, -3.0, -0.2), (3.0, 3.0, 3.0))) -> tuple[str, int]:
    """(the trajectory file's text, draws it took) of flight `index`."""
    rng = np.random.default_rng(np.random.SeedSequence([campaign_seed, index, _STREAM]))
    limits = feasibility.limits_from(params, *volume)
    for k in range(1, _TRIES + 1):
        t, p, rpy = _draw(rng)
        lines = ["t,x,y,z,roll,pitch,yaw"] + [
            ",".join(f"{v:.6f}" for v in (t[i], *p[i], *rpy[i])) for i in range(len(t))]
        text = "\n".join(lines) + "\n"
        try:
            traj = trajfile.from_text(text, f"campaign {campaign_seed}/{index}")
        except trajfile.TrajectoryFileError:
            continue
        flight = trajectory_flight(traj, (0.0, 0.0, height_m))
        if feasibility.check(flight, params, limits, t_offset_s=flight.starts[-1]).feasible:
            return text, k
    raise RuntimeError(f"campaign {campaign_seed}, flight {index}: no feasible trajectory "
                       f"in {_TRIES} draws")
