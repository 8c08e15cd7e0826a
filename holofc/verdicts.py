"""What a flight must show, in one module both the simulator and the ground station import.

The demo's verdicts: its scenario lengths and the truth's bounds on tracking and attitude
(holofc demo, in real time and in lockstep). Below them, honest verdicts on a flight's
traces: `stable` only when nothing is growing, cycling or held in saturation at the end,
however short the run (issue 20, item 3).

closed_loop's own criteria (|e_P| > 0.5 m, |e_R| > 0.5 rad, saturation held 1 s without a
break, divergence) judge the run by what already happened; a vehicle that diverges slowly
meets none of them in a 3 s run (measured: servo 0.6x on `flight`, the eight: max |e_R|
0.19 rad and 95 % of the ticks saturated in its third second, |e_R| > 0.5 rad only at
3.39 s). This module judges the trend in the traces instead:

  unstable     the envelope grows: max |e_R| (roll, pitch) or max |e_P| over the last
               quarter of the judged span (at least MIN_GROWTH_SPAN_S long; no more of
               its judged samples than the first half has, the last ones) is more than
               GROWTH_RATIO times the one over its first half, and above a floor (E_R_FLOOR_RAD /
               E_P_FLOOR_M: growth of an
               error that is still small is noise, not divergence)
  oscillating  a limit cycle: the attitude error's fast part (e_R minus its centred
               OSC_WINDOW_S moving mean) swings by more than OSC_AMPLITUDE_RAD in the last
               quarter, and no less than in the first half (a decaying transient is not one)
  saturated    some saturation bit in more than SAT_FRACTION of the samples of the last
               quarter: a saturation that does not end
  stable       none of these (and closed_loop's criteria held)

The judged span starts after SETTLE_FRACTION of the run (at most SETTLE_MAX_S): the run-up's
transient is not a trend. Inputs are the 100 Hz traces (record_every = 5); cost: a few
array operations per run, nothing in the 500 Hz path.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["DEFAULT_DURATION_S", "TRACKING_LIMIT_M", "ATTITUDE_LIMIT_RAD", "VERDICTS", "judge",
           "judge_sim", "GROWTH_RATIO", "SAT_FRACTION"]

# -- what a demo flight must show (holofc demo, real time and lockstep) -----------------------
# The demo's scenario lengths: eight one lap (the trajectory's own 2 pi / 0.135 s), hover
# the mission's 20 s, rotate one period of the Sect. V-B1 sinusoid (2 pi 0.436 / 0.07 s).
_EIGHT_LAP_S = 2 * math.pi / 0.135
DEFAULT_DURATION_S = {"eight": _EIGHT_LAP_S, "hover": 20.0,
                      "rotate": 2 * math.pi * 0.436 / 0.07}
TRACKING_LIMIT_M = 0.05      # a demo flight that tracks worse than 5 cm (mean, truth) fails
# ... or whose true attitude is ever this far from R_d (the eight's own pitch swing is 0.17
# rad; the offline realistic runs stay below 0.02 rad): a stable flight stays well inside
ATTITUDE_LIMIT_RAD = 0.1

# -- honest growth verdicts on a flight's traces (closed_loop, sweep, campaign) ---------------

VERDICTS = ("stable", "unstable", "oscillating", "saturated")

SETTLE_FRACTION = 0.1
SETTLE_MAX_S = 1.0
GROWTH_RATIO = 2.0          # late envelope / early envelope
E_R_FLOOR_RAD = 0.12        # nominal eights on `flight`: max |e_R| 0.05-0.11 rad, 20 s
E_P_FLOOR_M = 0.04          # nominal: max |e_P| 2-3.5 cm
OSC_WINDOW_S = 0.5
# nominal: 0.02-0.035 rad on closed_loop's eights, up to 0.065 rad in the lockstep
# campaign's flights on the real IMU path (the demo's gains); 0.1 rad = 5.7 degrees
OSC_AMPLITUDE_RAD = 0.1
SAT_FRACTION = 0.3          # nominal: 0-2 % of the samples of a second; servo 0.74x: 43 %
MIN_SPAN_S = 0.4            # shorter judged spans: closed_loop's criteria only
# growth is a trend only over a span longer than the eight's run-up: its reference
# accelerates for ramp_s (4 s), and its error envelope with it (campaign seed 1234 flight
# 55 on `flight`: max |e_R| 0.042 -> 0.0995 rad over the 1.06 s judged before a fault)
MIN_GROWTH_SPAN_S = 2.0


def _moving_mean(x: np.ndarray, n: int) -> np.ndarray:
    """Centred moving mean over n samples (edges: over what is there)."""
    if n <= 1 or x.size == 0:
        return x.copy()
    c = np.concatenate(([0.0], np.cumsum(x)))
    i = np.arange(x.size)
    lo = np.clip(i - n // 2, 0, x.size)
    hi = np.clip(i + n // 2 + 1, 0, x.size)
    return (c[hi] - c[lo]) / (hi - lo)


def judge(t_s, e_P_m, e_R_rad, sat, *, mask=None) -> dict:
    """Verdict on one run's traces.

    t_s (n,), e_P_m (n,) |e_P|, e_R_rad (n, 2 or 3) (only roll and pitch are used: a yaw
    error is the slowest axis and has the most room), sat (n,) saturation bits; mask (n,)
    bool: the samples to judge (default all finite ones; the campaign leaves out the
    seconds after each fault). Returns {"verdict", "reason", and the figures}."""
    t = np.asarray(t_s, dtype=float)
    eP = np.asarray(e_P_m, dtype=float)
    eR_xy = np.asarray(e_R_rad, dtype=float)
    eR_xy = eR_xy[:, :2] if eR_xy.ndim == 2 else eR_xy[:, None]   # signed roll, pitch
    eR = np.max(np.abs(eR_xy), axis=1)
    s = np.asarray(sat) != 0
    ok = np.isfinite(t) & np.isfinite(eP) & np.isfinite(eR)
    if mask is not None:
        ok &= np.asarray(mask, dtype=bool)
    out = {"verdict": "stable", "reason": None, "judged_s": 0.0, "growth_e_R": None,
           "growth_e_P": None, "osc_amplitude_rad": None, "sat_fraction_late": None}
    if not ok.any():
        return out
    t_end = float(t[ok][-1])
    t_beg = float(t[ok][0])
    t0 = t_beg + min(SETTLE_FRACTION * (t_end - t_beg), SETTLE_MAX_S)
    span = t_end - t0
    out["judged_s"] = span
    if span < MIN_SPAN_S:
        return out
    early = ok & (t >= t0) & (t < t0 + 0.5 * span)
    late = ok & (t >= t0 + 0.75 * span)
    if not early.any() or not late.any():
        return out
    reasons = []
    # growth of the envelope, the two maxima over as many judged samples: a maximum grows
    # with the time it is taken over (gusts wander), and where faults leave little of the
    # first half to judge, the last quarter's max over more samples "grew" from noise
    # (campaign 2026 flight 687 on `flight`: 0.5 s judged early against 1.3 s late, |e_P|
    # 2.1 -> 4.4 cm while it wandered 1.3-5.2 cm and ended at 1.5 cm): the late window is
    # then its last judged samples, as many as the early one has
    n_e = int(early.sum())
    late_g = late
    if int(late.sum()) > n_e:
        late_g = np.zeros_like(late)
        late_g[np.flatnonzero(late)[-n_e:]] = True
    for name, x, floor in (("e_R", eR, E_R_FLOOR_RAD), ("e_P", eP, E_P_FLOOR_M)):
        a_e, a_l = float(x[early].max()), float(x[late_g].max())
        g = a_l / a_e if a_e > 0 else math.inf
        out[f"growth_{name}"] = g
        if g > GROWTH_RATIO and a_l > floor and span >= MIN_GROWTH_SPAN_S:
            reasons.append(("unstable", f"max |{name}| grows {g:.1f}x ({a_e:.3g} -> "
                            f"{a_l:.3g}) by t = {t_end:.2f} s"))
    # limit cycle: the fast part of the attitude error
    dt = float(np.median(np.diff(t[ok]))) if ok.sum() > 1 else 0.01
    n = max(1, int(round(OSC_WINDOW_S / dt)))
    osc = np.zeros_like(eR)
    # per signed component (|e_R| would rectify a swing into a mean and half of it)
    osc[ok] = np.max(np.stack([np.abs(c - _moving_mean(c, n)) for c in eR_xy[ok].T]),
                     axis=0)
    o_e, o_l = float(osc[early].max()), float(osc[late].max())
    out["osc_amplitude_rad"] = o_l
    if o_l > OSC_AMPLITUDE_RAD and o_l >= o_e:
        reasons.append(("oscillating", f"attitude swings {o_l:.3f} rad in the last quarter "
                        f"(first half {o_e:.3f})"))
    # saturation that does not end
    f = float(np.mean(s[late]))
    out["sat_fraction_late"] = f
    if f > SAT_FRACTION:
        reasons.append(("saturated", f"saturated in {f * 100:.0f} % of the last quarter"))
    if reasons:
        out["verdict"], out["reason"] = reasons[0]
    return out


def judge_sim(sim) -> dict:
    """judge() on a closed_loop SimResult's traces, combined with its own criteria: a run
    closed_loop already failed is `unstable` whatever its traces show."""
    s = sim.summary
    eP = np.sqrt(sim.col("eP_x") ** 2 + sim.col("eP_y") ** 2 + sim.col("eP_z") ** 2)
    eR = np.stack([sim.col("eR_x"), sim.col("eR_y"), sim.col("eR_z")], axis=1)
    v = judge(sim.col("t"), eP, eR, sim.col("saturation"))
    if not s["stable"]:
        v["verdict"], v["reason"] = "unstable", s["unstable_reason"]
    return v
