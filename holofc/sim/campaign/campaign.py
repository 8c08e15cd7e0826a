"""Fault campaigns: many lockstep flights, each with a fault schedule drawn from a seed.

Every flight is a short mission (take-off, a hover or a piece of the eight-shape, return,
landing) flown in lockstep (holofc.sim.lockstep) with one to three faults at random
times in the air, drawn from FAULTS: mocap dropouts, pose glitches on and off the grid,
poses stamped in the future or the past, clock steps, duplicated and reordered poses,
IMU stalls, bit errors and garbage on both links, IMU board resets, uC board timeouts,
link loss, stalls of the whole loop, bad parameter sets, the RC kill switch, a pack
voltage drop. Each fault kind says what the
documented failsafes (docs/operations.md) promise for it:

  completed         the fault is absorbed: the mission ends as planned, no failsafe
  landed_failsafe   a failsafe lands the vehicle (blind, on pose rates, on mocap)
  stopped_failsafe  the motors stop in the air: only where the uC board's own 100 ms
                    command timeout acts (no SPIN_CMD reached it), or neither position
                    nor rates are left (mocap and IMU both stale)

Durations are drawn away from the bounds (not 80-150 ms for a mocap dropout, whose
failsafe acts at 100 ms), so each fault has one promised outcome. A flight whose outcome
is not among its faults' promises is a defect; a loss of control (attitude error over
0.5 rad, motors stopped above 0.3 m where a landing was promised, a touchdown faster than
a 0.3 m fall, a diverged plant) always is.

Campaign kinds (--kind): "faults" flies the hover or the piece of the eight; "trajectories"
flies, under the same fault schedules, a random feasible trajectory file per flight
(holofc.sim.campaign.trajcampaign), uploaded and checked as `holofc fly` does.

Flight i of a campaign with seed S is flown from the seed SeedSequence([S, i]): the report
names `holofc campaign --seed S --only i` as its reproducer (--keep DIR writes its flight
log, which `holofc replay` flies again). Results do not depend on the number of workers
nor on the engine (`--engine dask`: holofc.sim.campaign.sweep.map_jobs, as the sweep's).

`--vary KEY=KIND:A:B` (as `holofc sweep`): each flight draws its vehicle from the envelope,
the base profile (--realism, default datasheet) with the varied fields drawn from the
generator [S, i, 5]: flight i's vehicle depends on (S, i, the --vary list) only.

The verdict is honest (holofc.verdicts): the mission's scenario phase is traced at
100 Hz (truth |e_P|, e_R, the saturation bits) and a growing envelope, a limit cycle or a
saturation that does not end is a defect whatever the outcome, judged away from the
faults (from each fault's start to VERDICT_FAULT_MARGIN_S after its end: a glitch's
transient is not a trend).
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from holofc.sim.lockstep import CoreFaults, LockstepConfig, run_lockstep
from holofc.sim.world.emu_faults import FaultPlan

__all__ = ["FAULTS", "FaultSpec", "draw_flight", "fly", "run_campaign", "cmd_campaign",
           "PROMISES"]

PROMISES = ("completed", "landed_failsafe", "stopped_failsafe")
#: what the flights fly: kind -> description (--kind)
KINDS = {"faults": "the hover or a piece of the eight",
         "trajectories": "a random feasible trajectory file (holofc.sim.campaign.trajcampaign)"}
_RANK = {"completed": 0, "landed_failsafe": 1, "stopped_failsafe": 2}

# the campaign's mission: short segments so that a flight is ~16 s of virtual time
MISSION = {"idle_s": 0.5, "takeoff_s": 2.5, "settle_s": 0.5, "ramp_s": 1.0, "land_s": 2.5}
SCENARIO_S = 8.0
T_FLY_S = 1.0                 # the ground script's fly, about (arm at 0.5 s)
T_FAULT_LO_S = 4.6            # in the air (take-off ends at ~4.5 s) ...
T_FAULT_HI_S = 12.5           # ... until the scenario's end (the return starts ~14 s)
VERDICT_FAULT_MARGIN_S = 1.5  # the seconds after a fault left out of the verdict


@dataclass(frozen=True)
class FaultSpec:
    kind: str
    t_s: float
    params: dict
    promise: str          # what the documented failsafes promise for it alone
    input: str = ""       # "mocap" | "imu" | "uc" | "loop" | "" (which input it starves)
    dur_s: float = 0.0    # how long it starves that input (0: a one-off)

    def as_dict(self) -> dict:
        return {"kind": self.kind, "t_s": round(self.t_s, 4), "params": self.params,
                "promise": self.promise}


def _u(rng, lo, hi) -> float:
    return float(rng.uniform(lo, hi))


def _logu(rng, lo, hi) -> float:
    return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))


def _starve(inp: str, short_s: tuple, long_s: tuple):
    """An input silent for a while: half the time shorter than its failsafe's bound
    (absorbed), half the time longer (its failsafe lands)."""
    def gen(rng, t):
        if rng.random() < 0.5:
            d = _u(rng, *short_s)
            return {"d_s": d}, "completed", inp, d
        d = _u(rng, *long_s)
        return {"d_s": d}, "landed_failsafe", inp, d
    return gen


_dropout = _starve("mocap", (0.02, 0.08), (0.15, 1.0))      # mocap_stale_s 0.1 s
_imu_stall = _starve("imu", (0.005, 0.03), (0.08, 1.0))     # imu_stale_s 0.05 s


def _loop_stall(rng, t):
    r = rng.random()
    if r < 0.4:
        d = _u(rng, 0.005, 0.04)      # under the overrun bound (25 ticks, 50 ms)
        return {"d_s": d}, "completed", "", 0.0
    if r < 0.7:
        d = _u(rng, 0.06, 0.09)       # overrun -> landing; under the board's 100 ms
        return {"d_s": d}, "landed_failsafe", "", 0.0
    d = _u(rng, 0.12, 0.3)            # the board's own timeout stops the motors
    return {"d_s": d}, "stopped_failsafe", "loop", d


def _uc_blackout(rng, t):
    if rng.random() < 0.5:
        d = _u(rng, 0.01, 0.07)
        return {"d_s": d}, "completed", "", 0.0
    d = _u(rng, 0.15, 0.5)
    return {"d_s": d}, "stopped_failsafe", "uc", d


def _link_loss(rng, t):
    link = "imu" if rng.random() < 0.5 else "uc"
    if link == "imu":
        if rng.random() < 0.5:
            d = _u(rng, 0.005, 0.03)
            return {"link": "imu", "d_s": d}, "completed", "imu", d
        d = _u(rng, 0.08, 1.0)
        return {"link": "imu", "d_s": d}, "landed_failsafe", "imu", d
    # the uC port gone: UC_LOST lands at once; past the board's timeout it stops
    if rng.random() < 0.5:
        d = _u(rng, 0.01, 0.07)
        return {"link": "uc", "d_s": d}, "landed_failsafe", "", 0.0
    d = _u(rng, 0.15, 1.0)
    return {"link": "uc", "d_s": d}, "stopped_failsafe", "uc", d


def _glitch(rng, t):
    return {"offset_m": _u(rng, 0.02, 0.5), "repeat": int(rng.integers(1, 6))}, \
        "completed", "", 0.0


def _glitch_off_grid(rng, t):
    return {"offset_m": _u(rng, 0.01, 0.5), "after_s": _u(rng, 5e-5, 2.5e-3),
            "repeat": int(rng.integers(1, 6))}, "completed", "", 0.0


def _offset(rng, t):
    d = _u(rng, 0.2, 2.0)
    return ({"offset_m": _u(rng, 0.2, 2.0) * (1 if rng.random() < 0.5 else -1), "d_s": d},
            "landed_failsafe", "mocap", d)


def _stamp(kind):
    def gen(rng, t):
        if kind == "future":
            return {"ahead_s": _logu(rng, 0.1, 3600.0)}, "completed", "", 0.0
        if kind == "past":
            return {"behind_s": _logu(rng, 0.06, 600.0)}, "completed", "", 0.0
        return ({"step_s": _logu(rng, 0.1, 100.0) * (1 if rng.random() < 0.5 else -1)},
                "completed", "", 0.0)
    return gen


def _lag(rng, t):
    # the poses come lag_s late for d_s (a busy network, a mocap PC behind): the stream
    # pauses lag_s (< mocap_stale_s), dead reckoning bridges it, then the late poses are
    # taken (the links take up to 50 ms of lateness)
    return {"lag_s": _u(rng, 0.005, 0.045), "d_s": _u(rng, 0.1, 1.0)}, "completed", "", 0.0


def _simple(params=None):
    def gen(rng, t):
        return dict(params or {}), "completed", "", 0.0
    return gen


def _ber(rng, t):
    return {"ber": _logu(rng, 1e-4, 1e-3)}, "completed", "", 0.0


def _garbage(rng, t):
    return {"bytes": int(rng.integers(1, 2000))}, "completed", "", 0.0


# payloads of bad parameter sets (each must be refused and change nothing)
_BAD_SETS = [
    b'{"changes": {"gains.K_p3": [1e5, 1e5, 1e5]}}',          # not Hurwitz with K_p1 K_p2
    b'{"changes": {"gains.k_H": ' + b"9" * 400 + b"}}",       # a 400-digit integer
    b'\xff\xfe{"changes": {}}',                                # not UTF-8
    b'{"changes": {"gains.K_x": 1.0}}',                        # unknown key
    b'{"changes": {"vehicle.mass_kg": 1.5}}',                  # not live-settable in flight
    b'{"changes": {"gains.K_w1": [55.5, "a", 55.5]}}',         # not a number
    b'{"changes": {"nullspace.k_h2": NaN}}',                   # not JSON (NaN is not JSON)
    b'[1, 2, 3]',                                              # not an object
]


def _rc_kill(rng, t):
    # the safety pilot's kill switch, held d_s: the uC board stops the motors (< 4 ms),
    # the core goes KILLED; the vehicle falls (the promise: motors stopped in the air)
    return {"d_s": _u(rng, 0.3, 3.0)}, "stopped_failsafe", "", 0.0


def _low_battery(rng, t):
    # the pack drops to `fraction` of its full voltage (a weak cell): below battery_low_V
    # (13.6 V of 16 V) for battery_low_s, the core lands on the weaker motors. Not below
    # 0.74: the top speed falls with the voltage, and at 0.74 x 750 rad/s the thrust is
    # 1.5 times the hover's (~450 rad/s); two drops in a flight do not compound (the
    # lowest holds): 0.80 then 0.71 of the pack compounded was 0.57, and the vehicle fell
    # (campaign seed 2029, flight 81, before the cap)
    return {"fraction": _u(rng, 0.74, 0.82)}, "landed_failsafe", "", 0.0


def _bad_params(rng, t):
    return {"payload": int(rng.integers(0, len(_BAD_SETS)))}, "completed", "", 0.0


# -- values well formed and wrong (issue 21; docs/operations.md, "Flight integrity") ---------
# Each lies for d_s from t: the estimator refuses what the physics denies, the supervisor
# lands (blind on dead reckoning for refused positions, on mocap positions with the
# gyros' attitude for refused attitudes); a second source's poses are refused one by one.
def _mocap_zeros(rng, t):
    d = _u(rng, 0.2, 3.0)
    return {"d_s": d}, "landed_failsafe", "mocap", d


def _mocap_frozen(rng, t):
    d = _u(rng, 0.3, 20.0)
    return {"d_s": d}, "landed_failsafe", "mocap", d


def _mocap_yaw(rng, t):
    # >= 0.1 rad: off the 0.055 rad attitude gate at once (smaller ones are noise-like)
    a = _u(rng, 0.1, math.pi) * (1 if rng.random() < 0.5 else -1)
    return {"rad": a, "d_s": _u(rng, 0.1, 5.0)}, "landed_failsafe", "", 0.0


def _mocap_flip(rng, t):
    return ({"rad": math.pi * _u(rng, 0.5, 1.0), "d_s": _u(rng, 0.1, 2.0)},
            "landed_failsafe", "", 0.0)


def _mocap_volume(rng, t):
    d = _u(rng, 0.2, 2.0)   # 6-50 m along x: beyond the volume (4 m) and its 1 m margin
    return ({"offset_m": _u(rng, 6.0, 50.0) * (1 if rng.random() < 0.5 else -1), "d_s": d},
            "landed_failsafe", "mocap", d)


def _mocap_absurd(rng, t):
    d = _u(rng, 0.2, 2.0)
    v = [3e38, -3e38, 1e30, 1e6, -1e5][int(rng.integers(0, 5))]
    return {"value_m": v, "d_s": d}, "landed_failsafe", "mocap", d


def _mocap_second_source(rng, t):
    # another body's poses, 5 cm - 2 m away, 2.5 ms after each of ours: each refused
    return ({"offset_m": _u(rng, 0.05, 2.0), "d_s": _u(rng, 0.2, 3.0)}, "completed", "",
            0.0)


def _param_draw(rng, t):
    """A parameter set in flight drawn from the whole space plan() accepts (ranges,
    Hurwitz), not from known bad ones: a gain triple of (18) or (20) from three real
    poles in 0.3-300/s, the Smith C(s), the null-space step. The daemon's margins check
    refuses or blends it in: the flight completes either way."""
    r = rng.random()
    if r < 0.5:
        poles = sorted(_logu(rng, 0.3, 300.0) for _ in range(3))
        a, b, c = poles
        k = (a + b + c, a * b + b * c + a * c, a * b * c)   # (s + a)(s + b)(s + c)
        which = "K_w" if rng.random() < 0.5 else "K_p"
        ch = {f"gains.{which}{i + 1}": [round(k[i], 6)] * 3 for i in range(3)}
    elif r < 0.75:
        ch = {"controller.smith_kp": round(_logu(rng, 0.1, 100.0), 6),
              "controller.smith_ki": round(_logu(rng, 0.1, 1e4), 6),
              "controller.smith_kd": 0.0 if rng.random() < 0.3 else round(_logu(rng, 1e-4, 10.0),
                                                                           8),
              "controller.smith_tf_s": round(_logu(rng, 1e-4, 1.0), 8)}
    elif r < 0.9:
        ch = {"gains.k_H": round(_logu(rng, 1e-3, 1e3), 6)}
    else:
        ch = {"nullspace.k_h2": round(_logu(rng, 0.1, 50.0), 6)}
    return {"changes": ch}, "completed", "", 0.0


#: kind -> (campaign kind, the CoreFaults.mocap kind, its a and b from the params)
_VALUE_KINDS = {
    "mocap_zeros": ("zeros", lambda p: (0.0, p["d_s"])),
    "mocap_frozen": ("frozen", lambda p: (0.0, p["d_s"])),
    "mocap_yaw": ("yaw", lambda p: (p["rad"], p["d_s"])),
    "mocap_flip": ("flip", lambda p: (p["rad"], p["d_s"])),
    "mocap_volume": ("volume", lambda p: (p["offset_m"], p["d_s"])),
    "mocap_absurd": ("absurd", lambda p: (p["value_m"], p["d_s"])),
    "mocap_second_source": ("second_source", lambda p: (p["offset_m"], p["d_s"])),
}


def _configure_integrity(f: FaultSpec, core: dict) -> bool:
    """Issue 21's kinds into the lockstep faults; False for any other kind."""
    if f.kind == "param_draw":
        core["requests"].append((f.t_s, "param/set",
                                 json.dumps({"changes": f.params["changes"]}).encode()))
        return True
    v = _VALUE_KINDS.get(f.kind)
    if v is None:
        return False
    kind, ab = v
    core["mocap"].append((kind, f.t_s, *ab(f.params)))
    return True


INTEGRITY_FAULTS = {
    "mocap_zeros": (1, _mocap_zeros),
    "mocap_frozen": (1, _mocap_frozen),
    "mocap_yaw": (1, _mocap_yaw),
    "mocap_flip": (1, _mocap_flip),
    "mocap_volume": (1, _mocap_volume),
    "mocap_absurd": (1, _mocap_absurd),
    "mocap_second_source": (1, _mocap_second_source),
    "param_draw": (2, _param_draw),
}


#: kind -> (weight, generator(rng, t) -> (params, promise, starved input, duration))
FAULTS = {
    "mocap_dropout": (3, _dropout),
    "glitch": (2, _glitch),
    "glitch_off_grid": (2, _glitch_off_grid),
    "mocap_offset": (1, _offset),
    "future": (1, _stamp("future")),
    "past": (1, _stamp("past")),
    "clock_step": (1, _stamp("clock_step")),
    "duplicate": (1, _simple()),
    "reorder": (1, _simple()),
    "mocap_lag": (2, _lag),
    "imu_stall": (2, _imu_stall),
    "ber": (2, _ber),
    "garbage": (1, _garbage),
    "imu_reset": (1, _simple()),
    "uc_blackout": (2, _uc_blackout),
    "link_loss": (2, _link_loss),
    "loop_stall": (3, _loop_stall),
    "bad_params": (2, _bad_params),
    "rc_kill": (1, _rc_kill),
    "low_battery": (1, _low_battery),
}


@dataclass
class Flight:
    index: int
    seed: int
    scenario: str
    faults: list = field(default_factory=list)

    def allowed(self) -> set[str]:
        """The outcomes the documented failsafes promise for this schedule."""
        worst = max((_RANK[f.promise] for f in self.faults), default=0)
        allowed = {PROMISES[worst]}
        if worst == 2:  # a stop that found the vehicle already landing low, or down
            allowed.add("landed_failsafe")
        # mocap and IMU both gone (at once, or an IMU loss during a blind landing):
        # nothing to fly on, motors stopped (supervisor: BLIND + imu_stale -> STOP)
        mocap = [f for f in self.faults if f.input == "mocap" and f.promise != "completed"]
        imu = [f for f in self.faults if f.input == "imu" and f.promise != "completed"]
        for m in mocap:
            for i in imu:
                blind_until = m.t_s + m.dur_s + 8.0   # a blind landing lasts <= blind_max_s
                if i.t_s <= blind_until and m.t_s <= i.t_s + i.dur_s:
                    allowed.add("stopped_failsafe")
        return allowed


def draw_flight(campaign_seed: int, index: int) -> Flight:
    """Flight `index` of the campaign: its own seed, scenario and fault schedule."""
    ss = np.random.SeedSequence([campaign_seed, index])
    seed = int(ss.generate_state(1)[0])
    rng = np.random.default_rng(ss.spawn(1)[0])
    scenario = "hover" if rng.random() < 0.5 else "eight"
    kinds = list(FAULTS)
    w = np.array([FAULTS[k][0] for k in kinds], dtype=float)
    n = int(rng.integers(1, 4))
    times: list[float] = []
    faults = []
    for _ in range(n):
        for _try in range(20):  # spread in time: each fault is seen apart (>= 1.5 s)
            t = _u(rng, T_FAULT_LO_S, T_FAULT_HI_S)
            if all(abs(t - u) >= 1.5 for u in times):
                break
        else:
            continue
        times.append(t)
        kind = kinds[int(rng.choice(len(kinds), p=w / w.sum()))]
        params, promise, inp, dur = FAULTS[kind][1](rng, t)
        faults.append(FaultSpec(kind, t, params, promise, inp, dur))
    faults += _draw_integrity(ss, times)
    faults.sort(key=lambda f: f.t_s)
    return Flight(index, seed, scenario, faults)


#: the share of flights with one of INTEGRITY_FAULTS besides FAULTS' one to three
INTEGRITY_SHARE = 0.5


def _draw_integrity(ss: np.random.SeedSequence, times: list[float]) -> list[FaultSpec]:
    """Issue 21's kinds from their own stream (the seed's second child): the schedules
    FAULTS draws stay those of earlier campaigns, flight for flight (their reproducers
    hold); one flight in two gets one more fault, >= 1.5 s from the others."""
    rng = np.random.default_rng(ss.spawn(1)[0])
    if rng.random() >= INTEGRITY_SHARE:
        return []
    for _try in range(20):
        t = _u(rng, T_FAULT_LO_S, T_FAULT_HI_S)
        if all(abs(t - u) >= 1.5 for u in times):
            break
    else:
        return []
    kinds = list(INTEGRITY_FAULTS)
    w = np.array([INTEGRITY_FAULTS[k][0] for k in kinds], dtype=float)
    kind = kinds[int(rng.choice(len(kinds), p=w / w.sum()))]
    params, promise, inp, dur = INTEGRITY_FAULTS[kind][1](rng, t)
    times.append(t)
    return [FaultSpec(kind, t, params, promise, inp, dur)]


def _configure(flight: Flight, log_path: str | None = None, boards: str = "python",
               realism=None) -> LockstepConfig:
    """The lockstep configuration that injects the flight's faults."""
    # CoreFaults' and FaultPlan's fields, as lists (tuples when built)
    core: dict[str, list[tuple]] = {"stalls": [], "link_losses": [], "uc_blackouts": [],
                                    "mocap": [], "requests": []}
    world: dict[str, Any] = {"corrupt_rate": 0.0, "garbage_bursts": [], "stalls": [],
                             "imu_resets": [], "mocap_dropouts": [], "rc_kills": [],
                             "battery_drops": []}
    for f in flight.faults:
        t, p = f.t_s, f.params
        k = f.kind
        if _configure_integrity(f, core):
            continue
        if k == "mocap_dropout":
            world["mocap_dropouts"].append((t, p["d_s"]))
        elif k in ("glitch", "glitch_off_grid"):
            for r in range(p["repeat"]):  # every 4th pose, repeat times
                core["mocap"].append((k, t + r * 0.02, p["offset_m"], p.get("after_s", 0.0)))
        elif k == "mocap_offset":
            core["mocap"].append(("offset", t, p["offset_m"], p["d_s"]))
        elif k == "future":
            core["mocap"].append(("future", t, p["ahead_s"], 0.0))
        elif k == "past":
            core["mocap"].append(("past", t, p["behind_s"], 0.0))
        elif k == "clock_step":
            core["mocap"].append(("clock_step", t, p["step_s"], 0.0))
        elif k == "mocap_lag":
            core["mocap"].append(("lag", t, p["lag_s"], p["d_s"]))
        elif k in ("duplicate", "reorder"):
            core["mocap"].append((k, t, 0.0, 0.0))
        elif k == "imu_stall":
            world["stalls"].append((t, p["d_s"]))
        elif k == "ber":
            world["corrupt_rate"] = max(world["corrupt_rate"], p["ber"] * 8)  # per byte
        elif k == "garbage":
            world["garbage_bursts"].append((t, p["bytes"]))
        elif k == "imu_reset":
            world["imu_resets"].append(t)
        elif k == "uc_blackout":
            core["uc_blackouts"].append((t, p["d_s"]))
        elif k == "link_loss":
            core["link_losses"].append((p["link"], t, p["d_s"]))
        elif k == "loop_stall":
            core["stalls"].append((t, p["d_s"]))
        elif k == "bad_params":
            core["requests"].append((t, "param/set", _BAD_SETS[p["payload"]]))
        elif k == "rc_kill":
            world["rc_kills"].append((t, p["d_s"]))
        elif k == "low_battery":
            world["battery_drops"].append((t, p["fraction"]))
    plan: dict[str, Any] = {k: tuple(v) if isinstance(v, list) else v for k, v in world.items()}
    return LockstepConfig(scenario=flight.scenario, duration_s=SCENARIO_S, seed=flight.seed,
                          faults=FaultPlan(**plan),
                          core_faults=CoreFaults(**{k: tuple(v) for k, v in core.items()}),
                          mission=dict(MISSION), log_path=log_path, boards=boards,
                          realism=realism)


def draw_vehicle(campaign_seed: int, index: int, realism=None, vary=()):
    """Flight `index`'s vehicle: the base profile (None: as LockstepConfig, datasheet) with
    each (key, Dist) of `vary` drawn from the generator [campaign_seed, index, 5]; (the
    realism to fly, the drawn values). No vary: the base as given, no draw."""
    if not vary:
        return realism, {}
    from holofc.sim.plant.realism import load_realism

    rng = np.random.default_rng([campaign_seed, index, 5])
    values = {k: d.sample(rng) for k, d in vary}
    r = load_realism(realism if realism is not None else "datasheet")
    for k, v in values.items():
        r = r.with_value(k, v)
    return r.replace(name=f"{r.name}+campaign{campaign_seed}/flight{index}"), values


class _Trace:
    """after_tick: truth |e_P|, e_R and the saturation bits every 5th tick (100 Hz) of the
    mission's scenario phase, for the verdict (preallocated: no per-tick allocation)."""

    def __init__(self, n_max: int):
        from holofc import native as native_sel
        from holofc.sim.lockstep import truth_errors_py as _truth_errors_py

        nat = native_sel.native
        self._errors = _truth_errors_py if nat is None else nat.truth_errors
        self.a = np.full((n_max, 6), np.nan)   # t, |e_P|, e_R x y z, saturation
        self.n = 0
        self._k = 0

    def __call__(self, core, world, t_s, out) -> bool:
        from holofc.daemon.supervisor import Action

        if core.phase != core.scenario or core.sup.action is not Action.MISSION:
            return False
        self._k += 1
        if self._k % 5 or self.n >= self.a.shape[0]:
            return False
        ref = core.ref
        e = self._errors(world.plant.y, ref.R_WD, ref.p_W)
        row = self.a[self.n]
        row[0], row[1], row[2], row[3], row[4] = t_s, e[1], e[2], e[3], e[4]
        row[5] = core.stack.out.control.saturation
        self.n += 1
        return False

    def verdict(self, faults) -> dict:
        from holofc.verdicts import judge

        a = self.a[:self.n]
        t = a[:, 0]
        mask = np.ones(t.shape, dtype=bool)
        for f in faults:   # the fault and its aftermath are not a trend
            d = max(f.dur_s, float(f.params.get("d_s", 0.0)))
            mask &= ~((t >= f.t_s) & (t < f.t_s + d + VERDICT_FAULT_MARGIN_S))
        return judge(t, a[:, 1], a[:, 2:5], a[:, 5], mask=mask)


def fly(campaign_seed: int, index: int, params=None, log_path: str | None = None,
        boards: str = "python", realism=None, vary=(), controller=None,
        kind: str = "faults") -> dict:
    """Fly one flight of the campaign and judge it (boards, realism: LockstepConfig's;
    vary: ((key, Dist), ...) drawn per flight; controller: a design of
    holofc.params.CONTROLLER_DESIGNS applied to params (None: params as given);
    kind: KINDS)."""
    from holofc.params import GAIN_PRESETS, Params
    flight = draw_flight(campaign_seed, index)
    if params is None:
        params = Params()
        params = params.replace(controller=params.controller.replace(gains_preset="realistic"),
                                gains=GAIN_PRESETS["realistic"])
    base_realism = realism
    realism, drawn = draw_vehicle(campaign_seed, index, realism, vary)
    cfg = _configure(flight, log_path, boards, realism)
    if controller is not None:   # a design of holofc.params.CONTROLLER_DESIGNS
        from holofc.params import controller_design

        params = controller_design(params, controller)
    draws = None
    if kind == "trajectories":
        import dataclasses

        from holofc.sim.campaign.trajcampaign import draw_trajectory

        text, draws = draw_trajectory(campaign_seed, index, params)
        cfg = dataclasses.replace(cfg, trajectory=text, duration_s=None)
        flight.scenario = cfg.scenario
    elif kind != "faults":
        raise ValueError(f"campaign kind {kind!r}: one of {', '.join(KINDS)}")
    trace = _Trace(int(SCENARIO_S * 100) + 100)
    t0 = time.perf_counter()
    try:
        res = run_lockstep(cfg, params, after_tick=trace)
        outcome, reason = res.outcome, res.reason
        truth, counters, sim_s = res.truth, res.counters, res.sim_s
    except Exception as exc:  # a crash of the simulation is a defect to report, not hide
        outcome, reason = "error", f"{type(exc).__name__}: {exc}"
        truth, counters, sim_s = {}, {}, 0.0
    wall = time.perf_counter() - t0
    allowed = flight.allowed()
    kills = [f for f in flight.faults if f.kind == "rc_kill"]
    if kills and outcome == "lost_control" and truth:
        outcome, reason = _judge_kill(kills[0], outcome, reason, truth,
                                      res.events if truth else [])
    defect = outcome not in allowed
    # every bad set answered in flight must have been refused (one sent after the
    # flight ended may be answered on the ground, where e.g. a mass may change)
    # (the replies come in the requests' order; a drawn set may be taken: param_draw)
    req_kinds = [f.kind for f in flight.faults if f.kind in ("bad_params", "param_draw")]
    taken = [r for k, r in zip(req_kinds, counters.get("extra_replies", []), strict=False)
             if k == "bad_params" and isinstance(r, dict) and r.get("ok")
             and r.get("state") in ("FLYING", "FAILSAFE")]
    if taken:
        defect, reason = True, f"{reason}; a bad parameter set was taken in flight"
    v = trace.verdict(flight.faults)
    if v["verdict"] != "stable" and outcome != "lost_control":
        defect, reason = True, f"{reason}; {v['verdict']}: {v['reason']}"
    stop = truth.get("motors_stopped") if truth else None
    return {
        "index": index, "seed": flight.seed, "scenario": flight.scenario,
        "faults": [f.as_dict() for f in flight.faults],
        # (Flight.allowed holds _RANK's keys only)
        "allowed": sorted(allowed, key=_RANK.__getitem__), "outcome": outcome, "reason": reason,
        "defect": defect, "verdict": v["verdict"], "verdict_judged_s": v["judged_s"],
        "vehicle": drawn,
        "motors_stopped": stop,
        "attitude_error_max_rad": truth.get("attitude_error_max_rad") if truth else None,
        "position_error_m": truth.get("position_error_m") if truth else None,
        "failsafes": counters.get("faults", []),
        "internal_errors": counters.get("internal_errors"),
        "sim_s": sim_s, "wall_s": wall,
        **({"trajectory_draws": draws} if draws is not None else {}),
        "reproduce": (f"holofc campaign --seed {campaign_seed} --only {index}"
                      f"{_variant_args(boards, base_realism, vary, kind)} --keep DIR"),
    }


#: the RC kill's promise (docs/operations.md, "Campaign promises"): the motors at 0 within
#: this of the kill (the uC board's own input: < 4 ms measured), whatever the host sends
KILL_STOP_S = 0.02


def _judge_kill(kill: FaultSpec, outcome: str, reason: str, truth: dict,
                events) -> tuple[str, str]:
    """An RC kill in the air drops the vehicle by design: the switch is the safety
    pilot's. What the kill promises is judged instead of the fall: the motors at 0
    within KILL_STOP_S of it, and never re-armed before the switch is let go and the
    vehicle disarmed and armed again. Only a crash touchdown after that stop becomes
    the kill's (stopped_failsafe, as a stop above the 0.3 m bound already is); a loss
    before it (an attitude error in flight is judged first, while the motors fly), a
    stop late or missing, or a re-arm broken, stays lost_control with the reason."""
    stop = truth.get("motors_stopped")
    if not reason.startswith("crash:"):
        return outcome, reason
    if stop is None or not 0.0 <= stop["t_s"] - kill.t_s <= KILL_STOP_S:
        return outcome, f"{reason}; rc kill at {kill.t_s:.2f} s: motors not stopped " \
                        f"within {KILL_STOP_S * 1e3:.0f} ms ({stop})"
    if any(t["t_s"] < stop["t_s"] for t in truth.get("touchdowns", [])
           if t["speed_m_s"] > 2.5 or t["tilt_rad"] > 0.5):
        return outcome, reason   # a crash before the kill's stop is no fall of the kill's
    released = kill.t_s + float(kill.params.get("d_s", 0.0))
    disarmed = False
    for t, kind, detail, _state in events:
        if kind != "state" or t < kill.t_s:
            continue
        if "-> DISARMED" in detail:
            disarmed = True
        elif "-> ARMED" in detail and (t < released or not disarmed):
            return outcome, f"{reason}; re-armed at {t:.2f} s after the rc kill at " \
                            f"{kill.t_s:.2f} s (released {released:.2f} s, disarmed {disarmed})"
    dt_ms = (stop["t_s"] - kill.t_s) * 1e3
    return "stopped_failsafe", (f"rc kill at {kill.t_s:.2f} s: motors stopped {dt_ms:.1f} ms "
                                f"later at {stop['height_m']:.2f} m; the fall is the kill's "
                                f"({reason})")


def _variant_args(boards: str, realism, vary=(), kind: str = "faults") -> str:
    """The command-line options of a campaign that is not the default one."""
    out = f" --kind {kind}" if kind != "faults" else ""
    out += f" --boards {boards}" if boards != "python" else ""
    if realism is not None:
        out += f" --realism {realism if isinstance(realism, str) else realism.name}"
    for k, d in vary:
        out += f" --vary {k}={d.text()}"
    return out


def _fly_star(args):
    return fly(*args)


def run_campaign(n_flights: int, seed: int, *, workers: int | None = None, first: int = 0,
                 progress: bool = False, params=None, boards: str = "python",
                 realism=None, vary=(), engine: str = "local", address: str | None = None,
                 controller=None, kind: str = "faults") -> dict:
    """Fly flights first .. first + n_flights - 1 of campaign `seed`; the report.
    engine "dask": holofc.sim.campaign.sweep.map_jobs (a LocalCluster, or the one at `address`)."""
    workers = workers or os.cpu_count() or 1
    t0 = time.perf_counter()
    vary = tuple(vary)
    jobs = [(seed, i, params, None, boards, realism, vary, controller, kind)
            for i in range(first, first + n_flights)]
    results = []
    show = progress and sys.stderr.isatty()
    if engine != "local":
        from holofc.sim.campaign.sweep import map_jobs

        def on(r):
            results.append(r)
            if show:
                _bar(len(results), n_flights, t0)
        _, info = map_jobs(fly, jobs, engine=engine, workers=workers, address=address,
                           on_result=on, what="holofc campaign")
        workers = info.get("workers", workers)
    elif workers <= 1 or n_flights <= 1:
        for j in jobs:
            results.append(fly(*j))
            if show:
                _bar(len(results), n_flights, t0)
    else:
        import multiprocessing as mp

        with mp.get_context("spawn").Pool(workers) as pool:
            for r in pool.imap_unordered(_fly_star, jobs, chunksize=1):
                results.append(r)
                if show:
                    _bar(len(results), n_flights, t0)
    if show:
        sys.stderr.write("\n")
    results.sort(key=lambda r: r["index"])
    wall = time.perf_counter() - t0
    outcomes: dict[str, int] = {}
    for r in results:
        outcomes[r["outcome"]] = outcomes.get(r["outcome"], 0) + 1
    kinds: dict[str, int] = {}
    for r in results:
        for f in r["faults"]:
            kinds[f["kind"]] = kinds.get(f["kind"], 0) + 1
    defects = [r for r in results if r["defect"]]
    lost = [r for r in results if r["outcome"] == "lost_control"]
    verdicts: dict[str, int] = {}
    for r in results:
        verdicts[r["verdict"]] = verdicts.get(r["verdict"], 0) + 1
    sim_s = sum(r["sim_s"] for r in results)
    return {
        "seed": seed, "kind": kind, "boards": boards,
        "realism": realism if realism is None or
        isinstance(realism, str) else realism.name, "flights": len(results), "first": first,
        "faults": sum(len(r["faults"]) for r in results), "fault_kinds": kinds,
        "outcomes": outcomes, "defects": len(defects), "lost_control": len(lost),
        "verdicts": verdicts, "engine": engine,
        "vary": {k: d.text() for k, d in vary},
        "wall_s": wall, "workers": workers, "flights_per_s": len(results) / wall,
        "sim_s": sim_s, "realtime_factor": sim_s / wall if wall > 0 else None,
        "defect_flights": defects, "results": results,
    }


def _bar(k: int, n: int, t0: float) -> None:
    w = int(40 * k / n)
    sys.stderr.write(f"\r[{'#' * w}{'.' * (40 - w)}] {k}/{n} flights "
                     f"{time.perf_counter() - t0:6.1f} s")
    sys.stderr.flush()


# -- holofc campaign (options: holofc.cli) ----------------------------------------------------
def cmd_campaign(args, params) -> int:
    from holofc.params import ParamError
    from holofc.sim.campaign.sweep import parse_dist
    from holofc.sim.world.fw_build import INSTALL_HINT, missing

    boards, realism = args.boards, args.realism
    kind = getattr(args, "kind", "faults")
    engine = getattr(args, "engine", "local")
    if getattr(args, "scheduler", None) and engine != "dask":
        print("holofc campaign: --scheduler needs --engine dask", file=sys.stderr)
        return 2
    try:
        vary = tuple(parse_dist(v) for v in (getattr(args, "vary", None) or ()))
        if realism is not None:
            from holofc.sim.plant.realism import load_realism

            load_realism(realism)
    except ParamError as exc:
        print(f"holofc campaign: {exc}", file=sys.stderr)
        return 2
    if boards == "firmware" and missing("sim"):
        print(f"holofc campaign: --boards firmware needs {', '.join(missing('sim'))}: "
              f"sudo {INSTALL_HINT}", file=sys.stderr)
        return 1
    if args.only is not None:
        log = None
        if args.keep:
            os.makedirs(args.keep, exist_ok=True)
            log = os.path.join(args.keep, f"campaign-{args.seed}-{args.only}.mcap")
        r = fly(args.seed, args.only, log_path=log, boards=boards, realism=realism, vary=vary,
                kind=kind)
        r["log_path"] = log
        print(json.dumps(r, default=str) if args.json else _flight_line(r))
        return 1 if r["defect"] else 0
    rep = run_campaign(args.flights, args.seed, workers=args.workers, progress=True,
                       boards=boards, realism=realism, vary=vary, engine=engine,
                       address=getattr(args, "scheduler", None), kind=kind)
    if args.json:
        print(json.dumps(rep, default=str))
    else:
        variant = _variant_args(boards, realism, vary, kind)
        print(f"holofc campaign{variant}: seed {rep['seed']}, {rep['flights']} flights, "
              f"{rep['faults']} "
              f"faults, {rep['workers']} workers, {rep['wall_s']:.0f} s "
              f"({rep['flights_per_s']:.2f} flights/s, {rep['realtime_factor']:.1f}x real "
              "time)")
        print("  outcomes: " + ", ".join(f"{k} {v}" for k, v in sorted(rep["outcomes"].items())))
        print(f"  defects {rep['defects']} (losses of control {rep['lost_control']}); "
              "verdicts: " + ", ".join(f"{k} {v}" for k, v in sorted(rep["verdicts"].items())))
        for r in rep["defect_flights"][:20]:
            print("  " + _flight_line(r))
    return 1 if rep["defects"] else 0


def _flight_line(r: dict) -> str:
    faults = "; ".join(f"{f['kind']}@{f['t_s']:.2f}s {f['params']}" for f in r["faults"])
    verdict = "" if r.get("verdict", "stable") == "stable" else f" [{r['verdict']}]"
    return (f"flight {r['index']} ({r['scenario']}): {r['outcome']}{verdict} ({r['reason']}), "
            "promised "
            f"{'/'.join(r['allowed'])}{' DEFECT' if r['defect'] else ''}; faults: {faults}; "
            f"reproduce: {r['reproduce']}")
