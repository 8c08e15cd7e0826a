"""Closed-loop stability margins of a gain set, for parameter sets in flight (issue 21).

A set that passes the range and Hurwitz checks of holofc.params can still lose the
vehicle: the Hurwitz test of (18) and (20) assumes the commanded jerk acts at once,
while the tilts reach it through the servo path (Fig. 11): the PID C(s) around the
servo model G_est of (28) (the Smith predictor), the servo link's 55 Hz hold and its
transport delay T, the 500 Hz controller. This module builds that loop as a linear
periodic discrete-time system and measures its margins; params_tx refuses a set in
flight whose margins are below REQUIRED (and says which and by how much).

Per axis (loop "attitude" for K_w of (20), "position" for K_p of (18)), one controller
tick dt (k -> k+1), nominal model (the Smith predictor's correction cancels, Fig. 11):

  u_k     = -(k1 a_m + k2 v_m + k3 e_m)      the jerk of (18)/(20) on the measured
                                             error and its rate, m ticks old (the
                                             estimate's latency), and the acceleration
                                             the model gives: from alpha_des = q (the
                                             default tilt_feedback "desired") or from
                                             the measured alpha, m ticks old
  q_k+1   = q_k + dt u_k                     (27): the tilt reference integrates it
  C(z)    PID on q - y_m exactly as SmithPredictor.step (I forward, D on -y_fb
          filtered by tf), its output held for HOLD ticks (the 55 Hz link: 9 ticks)
  G_est   ZOH-discretised (28) driven by the held command: y_m
  alpha   = y_m delayed by T (the servo's transport delay; + extra ticks for the
            delay margin), scaled by g (the gain margin: force per tilt, inertia)
  a, v, e the error's acceleration = alpha, integrated exactly over the tick

The loop is periodic (the hold), so its stability is that of the monodromy matrix
over one hold period: spectral radius < 1. Margins: the range of g in [g_lo, g_hi]
where it stays stable (bisection), and the extra delay it takes at g = 1.

The spin path (motor_tau_s ~ 20 ms, no hold) is faster than the tilt path: the tilt
path is the binding one and the only one checked (docs/operations.md, "Flight integrity").

The null-space step k_H of (23) is a gradient descent at the controller rate on H,
whose curvature at w_rest is ~2 k_h2: its rate lam = 2 k_H k_h2 must leave the discrete
step stable (lam dt < 2) with a gain margin of 2 (lam dt <= 1), and stay below the tilt
path's bandwidth (the null-space motion moves the tilts): lam <= NULLSPACE_MAX_RATE.

Large signal (tilt_pulse): the linear margins say nothing about the limits. The attitude
loop is also flown through a 0.8 rad tilt pulse (TILT_PULSE) in the same loop with the
real nonlinearities -- the flight's SmithPredictor (its PID, anti-windup, 55 Hz hold,
rate-limited model and end stops), the jerk command clipped at the servo's 4.1 rad/s
(controller.tilt_rate_clip) and (27) clipped at the end stops -- and must settle. It is
what refuses C(s) = 3.0 + 2.0/s + 2.55 s/(0.70 s + 1) (campaign seed 2026, flight 590:
linear margins 0.19x-2.7x and 36 ms, lost 8 s after the set).

Cost: numpy and one scalar loop, ~2-6 ms for the linear margins and ~2 ms (min; 5-7 ms
median on the loaded 2-CPU machine) per distinct (K_w, C(s)) for the pulse, which is
cached; it runs in the parameter transaction (param/set while flying, on the services'
worker), never in a tick's control path.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

__all__ = ["LoopMargins", "REQUIRED", "loop_margins", "check_gains", "slowest_pole",
           "TILT_PULSE", "PulseResult", "tilt_pulse", "pulse_reference"]

#: the margins a set must keep in flight: the loop gain may be 2x lower (6 dB) or 1.25x
#: higher (1.9 dB: the paper's realistic K_w have 1.32x, 2.4 dB, in this model) and the
#: loop take 10 ms more delay (the realistic K_w: 12 ms); the attitude loop's slowest
#: pole of (20) at least 1.4x the position loop's fastest of (18) (the presets: 1.68x,
#: 1.46x): a slow attitude loop rotates the position loop's force away (K_w = 1/1/0.5,
#: Hurwitz, crashed at 5.6 m/s; K_p poles 5.9/16.8/17.8 against K_w's 16.8-19.4 flipped
#: it on the flight profile, K_p 293/6548/35727 on the datasheet one); and the position
#: loop's slowest pole at least 1/s: slower ones (K_p 4.5/4.46/1.2, 8.6/9.2/2.4,
#: 1.68/0.87/0.14: 0.2-0.4/s) ended on the tracking failsafe (1 m) on the flight profile
#: The position loop's static offset per model acceleration error, K_p1/K_p3 [s^2], at
#: most 0.1 s^2: (18) takes the error's acceleration from the model (alpha_des), so a
#: model that is wrong by da (mass, thrust map) balances at k1 da + k3 e = 0, a standing
#: e = (K_p1/K_p3) da. Measured (lockstep, datasheet, K_p 8.04/18.8/13.7 from 11.2 s,
#: e_z at 15 s): body.mass_scale 1.04 -> 0.224 m, 1.08 -> 0.446 m against 0.588 s^2 x
#: g (1 - 1/m) = 0.222, 0.427 m; on the flight profile (+2 % mass, -2 % thrust) that set
#: sagged 0.37 m (campaign seed 7 flight 812, verdict unstable). 0.1 s^2 keeps a 10 %
#: model error (0.98 m/s^2) within 0.1 m and the flight profile's (0.385 m/s^2) within
#: 3.9 cm, under the demo's 5 cm mean tracking limit (verdicts.TRACKING_LIMIT_M); the
#: presets have 0.030 (realistic), 0.033 (ideal). Seed 7 flight 230's set (0.24 s^2)
#: flew 6.9 cm mean, 11.9 cm max when taken (1.25 / 2.5 cm refused).
REQUIRED = {"gain_lo": 0.5, "gain_hi": 1.25, "delay_s": 0.010, "separation": 1.4,
            "position_min_pole_1_s": 1.0, "position_offset_s2": 0.1}
#: the null-space step's rate bound [1/s]: the shipped k_H = 1, k_h2 = 5 give 10/s; in
#: lockstep (flight realism) k_h2 = 23.8 and 47.5 (47.6/s, 95/s) flipped the vehicle
#: within 4 s of the set, and k_h2 = 11.2 (22/s) at its landing (campaign seed 21,
#: flight 17): 1.5x the shipped rate
NULLSPACE_MAX_RATE = 15.0


@dataclass(frozen=True)
class LoopMargins:
    loop: str
    axis: str
    stable: bool
    rho: float            # spectral radius of the monodromy at g = 1 (< 1: stable)
    gain_lo: float        # the smallest loop-gain factor that is still stable
    gain_hi: float        # the largest
    delay_s: float        # the extra delay still stable at g = 1

    def failures(self, req: dict | None = None) -> list[str]:
        req = REQUIRED if req is None else req
        name = f"{self.loop} loop, axis {self.axis}"
        if not self.stable:
            return [f"{name}: unstable (spectral radius {self.rho:.4f} >= 1 with the servo "
                    "path's delay and hold)"]
        out = []
        if self.gain_lo > req["gain_lo"]:
            out.append(f"{name}: lower gain margin {_db(self.gain_lo):.1f} dB, below "
                       f"{_db(req['gain_lo']):.1f} dB (unstable with {1 / self.gain_lo:.2f}x "
                       "less loop gain)")
        if self.gain_hi < req["gain_hi"]:
            out.append(f"{name}: upper gain margin {_db(self.gain_hi):.1f} dB, below "
                       f"{_db(req['gain_hi']):.1f} dB")
        if self.delay_s < req["delay_s"]:
            out.append(f"{name}: delay margin {self.delay_s * 1e3:.0f} ms, below "
                       f"{req['delay_s'] * 1e3:.0f} ms")
        return out


def _db(g: float) -> float:
    return 20.0 * math.log10(g) if g > 0 else -math.inf


def _gest_zoh(params, dt: float):
    a = params.actuators
    return _gest_zoh_cached(tuple(a.servo_num), tuple(a.servo_den), dt)


@functools.lru_cache(maxsize=8)
def _gest_zoh_cached(num: tuple, den: tuple, dt: float):
    """(28) ZOH-discretised, as the Smith predictor's model (expm: ~8 ms, hence cached)."""
    from holofc.control.servo import _zoh_terms

    b1, b0 = num
    d2, d1, d0 = den
    # normalised as holofc.control.servo's G_EST_*: (b1 s + b0) / (s^2 + a1 s + a0)
    phi, gam = _zoh_terms(d1 / d2, d0 / d2, b1 / d2, b0 / d2, dt)
    return np.asarray(phi), np.asarray(gam)


def _monodromy(k: tuple, g: float, extra: int, *, phi, gam, dt: float, kp: float,
               ki: float, kd: float, tf: float, hold: int, n_delay: int, m_meas: int,
               a_desired: bool):
    """The loop's state transition over one hold period (see the module doc)."""
    k1, k2, k3 = k
    nd = n_delay + extra
    # state: [xm1, xm2, I, D, yprev, uh, q, a, v, e, dl_1..dl_nd (y_m delayed),
    #         ma_1..ma_m, mv_1..mv_m, me_1..me_m (measurement delays)]
    ix = {"xm1": 0, "xm2": 1, "I": 2, "D": 3, "yp": 4, "uh": 5, "q": 6, "a": 7, "v": 8,
          "e": 9}
    base = 10
    dl0 = base
    ma0 = dl0 + nd
    mv0 = ma0 + m_meas
    me0 = mv0 + m_meas
    n = me0 + m_meas
    d_keep, d_gain = tf / (tf + dt), kd / (tf + dt)

    def tick(sample: bool) -> np.ndarray:
        T = np.zeros((n, n))
        # the measured error signals (m ticks old; m = 0: this tick's)
        def meas(sig: str, d0: int) -> np.ndarray:
            row = np.zeros(n)
            if m_meas == 0:
                row[ix[sig]] = 1.0
            else:
                row[d0 + m_meas - 1] = 1.0
            return row
        # the acceleration in A, b and (24): alpha_des of (27) (tilt_feedback "desired",
        # the model's: q itself, no delay, no g) or the measured one
        a_fb = _unit(n, ix["q"]) if a_desired else meas("a", ma0)
        u = -(k1 * a_fb + k2 * meas("v", mv0) + k3 * meas("e", me0))
        # PID on r - y_fb, y_fb = xm1 (nominal): as SmithPredictor.step, this tick
        r_row = np.zeros(n)
        r_row[ix["q"]] = 1.0
        y_row = np.zeros(n)
        y_row[ix["xm1"]] = 1.0
        e_row = r_row - y_row
        d_row = np.zeros(n)
        d_row[ix["D"]] = d_keep
        d_row -= d_gain * (y_row - _unit(n, ix["yp"]))
        v_row = kp * e_row + _unit(n, ix["I"]) + d_row
        uh_row = v_row if sample else _unit(n, ix["uh"])
        T[ix["I"]] = _unit(n, ix["I"]) + ki * dt * e_row
        T[ix["D"]] = d_row
        T[ix["yp"]] = y_row
        T[ix["uh"]] = uh_row
        # the model driven by the held command (the new one on a sample tick)
        T[ix["xm1"]] = phi[0, 0] * _unit(n, 0) + phi[0, 1] * _unit(n, 1) + gam[0] * uh_row
        T[ix["xm2"]] = phi[1, 0] * _unit(n, 0) + phi[1, 1] * _unit(n, 1) + gam[1] * uh_row
        T[ix["q"]] = _unit(n, ix["q"]) + dt * u
        # the servo's angle: y_m nd ticks old, times g; a := it, v, e integrate it
        alpha = g * (_unit(n, dl0 + nd - 1) if nd > 0 else _unit(n, 0))
        T[ix["a"]] = alpha
        T[ix["v"]] = _unit(n, ix["v"]) + dt * _unit(n, ix["a"])
        T[ix["e"]] = _unit(n, ix["e"]) + dt * _unit(n, ix["v"]) + 0.5 * dt * dt * _unit(n, ix["a"])
        for j in range(nd):
            T[dl0 + j] = _unit(n, 0) if j == 0 else _unit(n, dl0 + j - 1)
        for sig, d0 in (("a", ma0), ("v", mv0), ("e", me0)):
            for j in range(m_meas):
                T[d0 + j] = _unit(n, ix[sig]) if j == 0 else _unit(n, d0 + j - 1)
        return T

    Ts, Tn = tick(True), tick(False)
    M = Ts
    for _ in range(hold - 1):
        M = Tn @ M
    return M


def _unit(n: int, i: int) -> np.ndarray:
    v = np.zeros(n)
    v[i] = 1.0
    return v


def _rho(M: np.ndarray) -> float:
    ev = np.linalg.eigvals(M)
    r = float(np.max(np.abs(ev)))
    return r if math.isfinite(r) else math.inf


def _loop_kw(params, m_meas: int) -> dict:
    dt = 1.0 / params.rates.control_hz
    c = params.controller
    phi, gam = _gest_zoh(params, dt)
    hold = max(1, round(params.rates.control_hz / params.rates.tilt_link_hz))
    n_delay = max(0, round(params.actuators.servo_delay_s / dt))
    return dict(phi=phi, gam=gam, dt=dt, kp=c.smith_kp, ki=c.smith_ki, kd=c.smith_kd,
                tf=c.smith_tf_s, hold=hold, n_delay=n_delay, m_meas=m_meas,
                a_desired=c.tilt_feedback == "desired")


def loop_margins(loop: str, axis: str, k: tuple, params, *, m_meas: int,
                 req: dict | None = None) -> LoopMargins:
    """The margins of one axis' loop with gains k = (k1, k2, k3). With req: only whether
    each required margin holds (4 evaluations, ~2 ms: the flight check), the margins
    then read as the required value where it holds; else measured by bisection."""
    kw = _loop_kw(params, m_meas)
    dt = kw["dt"]

    def stable(g: float, extra: int = 0) -> bool:
        return _rho(_monodromy(k, g, extra, **kw)) < 1.0

    rho = _rho(_monodromy(k, 1.0, 0, **kw))
    if not rho < 1.0:
        return LoopMargins(loop, axis, False, rho, math.nan, math.nan, 0.0)
    if req is not None:
        lo, hi, dm = req["gain_lo"], req["gain_hi"], req["delay_s"]
        n_extra = math.ceil(dm / dt - 1e-9)
        return LoopMargins(loop, axis, True, rho,
                           lo if stable(lo) else 1.0, hi if stable(hi) else 1.0,
                           dm if stable(1.0, n_extra) else 0.0)
    # gain range by bisection in log g (stable at 1; look down to 1/64 and up to 64)
    lo = _edge(stable, 1.0, 1.0 / 64.0)
    hi = _edge(stable, 1.0, 64.0)
    # delay margin: extra ticks at g = 1 (up to 50 ms)
    extra = 0
    while extra < round(0.05 / dt) and stable(1.0, extra + 1):
        extra += 1
    return LoopMargins(loop, axis, True, rho, lo, hi, extra * dt)


def slowest_pole(k: tuple) -> float:
    """|Re| of the slowest root of s^3 + k1 s^2 + k2 s + k3 [1/s] (its error dynamics)."""
    r = np.roots([1.0, k[0], k[1], k[2]])
    return float(np.min(-r.real))


def fastest_pole(k: tuple) -> float:
    """|s| of the fastest root of s^3 + k1 s^2 + k2 s + k3 [1/s]."""
    return float(np.max(np.abs(np.roots([1.0, k[0], k[1], k[2]]))))


def _edge(stable, g_in: float, g_out: float, iters: int = 8) -> float:
    """The stable end of [g_in, g_out] nearest the stability edge (log bisection)."""
    if stable(g_out):
        return g_out
    a, b = math.log(g_in), math.log(g_out)
    for _ in range(iters):
        m = 0.5 * (a + b)
        if stable(math.exp(m)):
            a = m
        else:
            b = m
    return math.exp(a)


# -- large signal: a tilt manoeuvre through the real limits ----------------------------------
#: the tilt manoeuvre every in-flight set must fly through in the nonlinear servo-path
#: model (tilt_pulse): the reference tilt goes 0 -> A -> 0 (targets, in units of A),
#: each move a raised cosine of peak rate rate_rad_s, hold_s after each, then settle_s;
#: by the end the tilt error must be within settled_rad and the loop off the tilt-rate
#: limit and the end stops over the last tail_s. A = 0.8 rad is the flight's size (the
#: realistic eight on the flight profile tilts to 0.80 rad, at up to 3.8 rad/s: 99th
#: percentile of the 20 ms mean rate; campaign seed 2026 flight 590, shipped C(s)). The
#: rate is calibrated on C(s) sets flown on that flight's schedule (flight profile, each
#: taken): the 6 lost fail the pulse from 1.6-2.6 rad/s on, the 15 that flew only from
#: 2.8-4.15 rad/s, the shipped set from 4.55. C(s) = 3.0 + 2.0/s + 2.55 s/(0.70 s + 1)
#: passed the linear margins (0.19x-2.7x, 36 ms) and lost flight 590 8 s after the set,
#: in its 0.8 rad tilt: the D term on the measured side (kd/tf = 3.6 above 1/tf) takes
#: back most of the tilt the PID asks for, so (20) asks for 2x the tilt at more than
#: the servo's 4.1 rad/s, and the jerk loop, a triple integrator, winds up against the
#: rate limit and the end stops (docs/operations.md, "Parameter sets in flight").
TILT_PULSE = {"amplitude_rad": 0.8, "rate_rad_s": 2.7, "hold_s": 0.2, "settle_s": 0.6,
           "settled_rad": 0.1, "tail_s": 0.3, "targets": (1.0, 0.0)}


@dataclass(frozen=True)
class PulseResult:
    loop: str
    axis: str
    settled: bool
    err_end_rad: float     # max |alpha - r| over the last tail_s (the settled test)
    err_max_rad: float     # max |alpha - r| over the whole run
    demand_max_rad: float  # max |alpha_des|: the tilt the loop asked for (A: the need)
    rate_limit_s: float    # time the tilt-rate command spent at the limit
    end_stop_s: float      # time alpha_des spent at an end stop
    tail_limited: bool     # at the rate limit or an end stop in the last tail_s

    def failures(self, pulse: dict | None = None) -> list[str]:
        d = TILT_PULSE if pulse is None else pulse
        if self.settled:
            return []
        lim = []
        if self.rate_limit_s > 0.0:
            lim.append(f"{self.rate_limit_s:.2f} s at the tilt-rate limit")
        if self.end_stop_s > 0.0:
            lim.append(f"{self.end_stop_s:.2f} s at an end stop")
        how = (f"it asks for up to {self.demand_max_rad:.2f} rad of tilt"
               + (f" ({', '.join(lim)})" if lim else ""))
        return [f"{self.loop} loop, axis {self.axis}: a {d['amplitude_rad']:g} rad tilt "
                f"pulse at {d['rate_rad_s']:g} rad/s (the flight's size) does not settle "
                f"through the servo path's limits: {how}; the tilt error is "
                f"{self.err_end_rad:.2f} rad {d['settle_s']:g} s after it (limit "
                f"{d['settled_rad']:g} rad)" + (", still at a limit" if self.tail_limited
                                               else "")]


@functools.lru_cache(maxsize=8)
def pulse_reference(dt: float, amplitude_rad: float, rate_rad_s: float, hold_s: float,
                    settle_s: float, targets: tuple = (1.0, 0.0)) -> tuple[tuple, tuple]:
    """(r, r_dot) per tick of the pulse (TILT_PULSE): the reference tilt from 0 through
    targets (in units of the amplitude), each move a raised cosine of peak rate
    rate_rad_s, hold_s after each, settle_s after the last; one tick at rest first."""
    r, rd = [0.0], [0.0]
    a0 = 0.0
    for tgt in targets:
        a1 = amplitude_rad * tgt
        rise = abs(a1 - a0) * math.pi / (2.0 * rate_rad_s)   # raised cosine: peak rate R
        n_rise = max(1, round(rise / dt))
        w = math.pi / n_rise
        for j in range(n_rise):
            r.append(a0 + (a1 - a0) * 0.5 * (1.0 - math.cos(w * j)))
            rd.append((a1 - a0) * 0.5 * w / dt * math.sin(w * j))
        n_hold = round(hold_s / dt)
        r += [a1] * n_hold
        rd += [0.0] * n_hold
        a0 = a1
    n_settle = round(settle_s / dt)
    r += [a0] * n_settle
    rd += [0.0] * n_settle
    return tuple(r), tuple(rd)


def _servo_path(dt, num, den, delay_s, kp, ki, kd, tf_s, rate_max, bw_hz, lo, hi):
    """The flight's Smith predictor (holofc.control.servo.SmithPredictor, one channel) with
    the set's C(s), the model's rate limit and end stops: what flies, not a re-derivation."""
    from holofc.control.servo import SmithPredictor
    from holofc.model.actuators import normalized_servo_tf

    b1, b0, a1, a0 = normalized_servo_tf(num, den)
    return SmithPredictor(1, dt_s=dt, delay_s=delay_s, kp=kp, ki=ki, kd=kd, tf_s=tf_s,
                          b1=b1, b0=b0, a1=a1, a0=a0, model_rate_max_rad_s=rate_max,
                          butter_fc_hz=bw_hz, alpha_min_rad=lo, alpha_max_rad=hi)


def tilt_pulse(loop: str, axis: str, k: tuple, params, *, m_meas: int,
               pulse: dict | None = None, trace: list | None = None) -> PulseResult:
    """One axis' loop (gains k of (18)/(20)) flying the tilt pulse TILT_PULSE through the
    servo path's real limits, per 500 Hz tick in the flight stack's order:

      w       = r_dot - (k1 (q - r) + k2 v_m + k3 e_m)   the jerk of (18)/(20): the
                model's acceleration from alpha_des = q (tilt_feedback "desired") against
                the reference's r, the error's rate and value m ticks old; clipped at
                actuators.tilt_rate_max_rad_s (controller.tilt_rate_clip, (16))
      q       = q + dt w, clipped at the end stops        (27), TiltIntegrator
      servo   SmithPredictor.step(q, ...), sent at the 55 Hz hold: its PID with
              anti-windup, its output clipped at the end stops, its model G_est with the
              rate limit; the servo nominal (its measured tilt the model's delayed one:
              the B2 mismatch path cancels exactly, as in the linear check)
      alpha   the model's tilt y_m delayed by the servo's transport delay T
      a, v, e the error's acceleration alpha - r, integrated exactly over the tick

    loop_margins checks this loop without the limits (and with the PID on the tick's q
    before its update). trace: a list to append (t, r, q, alpha, w) per tick to."""
    d = TILT_PULSE if pulse is None else pulse
    key = _servo_key(params)
    kk = tuple(float(x) for x in k)
    dd = tuple(sorted((n, tuple(v) if isinstance(v, list) else v) for n, v in d.items()))
    if trace is None:   # a pure function of these: a k_H-only set costs nothing more
        return _pulse_cached(loop, axis, kk, key, int(m_meas), dd)
    return _pulse(loop, axis, kk, key, int(m_meas), dd, trace)


def _servo_key(params) -> tuple:
    """What tilt_pulse reads of params (its cache key)."""
    a, c, r = params.actuators, params.controller, params.rates
    return (r.control_hz, r.tilt_link_hz, tuple(a.servo_num), tuple(a.servo_den),
            a.servo_delay_s, c.smith_delay_scale, c.smith_kp, c.smith_ki, c.smith_kd,
            c.smith_tf_s, c.butterworth_hz, a.tilt_rate_max_rad_s, c.tilt_rate_clip,
            a.tilt_min_rad, a.tilt_max_rad)


@functools.lru_cache(maxsize=64)
def _pulse_cached(loop: str, axis: str, k: tuple, key: tuple, m_meas: int,
                  d: tuple) -> PulseResult:
    return _pulse(loop, axis, k, key, m_meas, d, None)


def _pulse(loop: str, axis: str, k: tuple, key: tuple, m_meas: int, d_items: tuple,
           trace: list | None) -> PulseResult:
    (control_hz, link_hz, num, den, delay_s, delay_scale, kp, ki, kd, tf, bw_hz, rate_max,
     rate_clip, lo, hi) = key
    d = dict(d_items)
    dt = 1.0 / control_hz
    hold = max(1, round(control_hz / link_hz))
    nd = max(0, round(delay_s / dt))
    rmax = rate_max if rate_clip else math.inf
    k1, k2, k3 = k
    R, RD = pulse_reference(dt, d["amplitude_rad"], d["rate_rad_s"], d["hold_s"],
                            d["settle_s"], tuple(d["targets"]))
    n = len(R)
    i_tail = n - max(1, round(d["tail_s"] / dt))
    sm = _servo_path(dt, num, den, delay_s * delay_scale, kp, ki, kd, tf, rate_max, bw_hz,
                     lo, hi)
    step = sm.step
    pred = sm.predicted_alpha_rad          # the model's y_m(t_k + dt) after each step
    ym = [0.0] * (n + nd + 1)              # y_m per tick, nd ticks of rest before
    m = max(0, int(m_meas))
    vh, eh = [0.0] * max(1, m), [0.0] * max(1, m)   # the measurement's delay rings
    q = v = e = 0.0
    qin, yin = [0.0], [0.0]
    err_max = err_end = demand = 0.0
    n_rate = n_stop = 0
    tail_lim = False
    half_dt2 = 0.5 * dt * dt
    for i in range(n):
        r = R[i]
        ae = ym[i] - r                     # ym[i]: y_m(t_i - T) (offset by nd)
        if m:
            j = i % m
            vm, em = vh[j], eh[j]
            vh[j], eh[j] = v, e
        else:
            vm, em = v, e
        w = RD[i] - (k1 * (q - r) + k2 * vm + k3 * em)
        lim = False
        if w > rmax:
            w, lim = rmax, True
            n_rate += 1
        elif w < -rmax:
            w, lim = -rmax, True
            n_rate += 1
        q += dt * w
        if q > hi:
            q, lim = hi, True
            n_stop += 1
        elif q < lo:
            q, lim = lo, True
            n_stop += 1
        qin[0] = q
        yin[0] = sm.delayed_model_alpha_rad[0]
        step(qin, yin, i % hold == 0)
        ym[i + nd + 1] = pred[0]
        e += dt * v + half_dt2 * ae
        v += dt * ae
        if ae < 0.0:
            ae = -ae
        if ae > err_max:
            err_max = ae
        if q > demand or -q > demand:
            demand = abs(q)
        if i >= i_tail:
            if ae > err_end:
                err_end = ae
            if lim:
                tail_lim = True
        if trace is not None:
            trace.append((i * dt, r, q, ym[i], w))
    settled = err_end <= d["settled_rad"] and not tail_lim   # (NaN: not settled)
    return PulseResult(loop, axis, settled, err_end, err_max, demand, n_rate * dt,
                       n_stop * dt, tail_lim)


def check_gains(params, req: dict = REQUIRED, *, measure: bool = False,
                pulse: dict | None = None) -> tuple[list[str], list[LoopMargins], dict]:
    """(reasons to refuse, the margins of every distinct loop, the other figures) for
    params' gains, Smith predictor and null-space step, and, when those hold, the
    attitude loop's tilt pulse through the servo path's limits (tilt_pulse; figs
    "pulse"). measure: bisect each margin and run the pulse whatever the rest says (for
    the docs and tests; ~20x the flight check's cost). pulse: TILT_PULSE's replacement."""
    g = params.gains
    margins: list[LoopMargins] = []
    seen: dict = {}
    poles, fast = {}, {}
    # the estimate's latency per loop: attitude from the gyros (250 Hz: ~1 tick),
    # position from mocap (~5 ms of transport and capture: 3 ticks)
    for loop, ks, m in (("attitude", (g.K_w1, g.K_w2, g.K_w3), 1),
                        ("position", (g.K_p1, g.K_p2, g.K_p3), 3)):
        for i, axis in enumerate("xyz"):
            kk = (ks[0][i], ks[1][i], ks[2][i])
            poles[(loop, axis)] = slowest_pole(kk)
            fast[(loop, axis)] = fastest_pole(kk)
            key = (loop, kk)
            if key not in seen:
                seen[key] = loop_margins(loop, axis, kk, params, m_meas=m,
                                         req=None if measure else req)
                margins.append(seen[key])
    reasons = [r for lm in margins for r in lm.failures(req)]
    pmin = min(poles[("position", a)] for a in "xyz")
    if pmin < req["position_min_pole_1_s"]:
        reasons.append(f"the position loop's slowest pole ({pmin:.3g}/s) is below "
                       f"{req['position_min_pole_1_s']:g}/s: it would not hold the "
                       "reference within the tracking bound")
    # the standing offset a model acceleration error leaves (REQUIRED's comment)
    off = max(g.K_p1[i] / g.K_p3[i] if g.K_p3[i] > 0.0 else math.inf for i in range(3))
    off_max = req.get("position_offset_s2", math.inf)
    if off > off_max:
        reasons.append(f"the position loop's offset per model acceleration error K_p1/K_p3 "
                       f"({off:.3g} s^2) is above {off_max:g} s^2: a 10 % thrust or mass "
                       f"error would hold it {off * 0.981:.2f} m off the reference")
    # timescale separation: every pole of (20) faster than every pole of (18) by 1.4x
    amin = min(poles[("attitude", a)] for a in "xyz")
    fp = max(fast[("position", a)] for a in "xyz")
    fa = min(fast[("attitude", a)] for a in "xyz")
    sep = amin / fp
    if sep < req["separation"]:
        reasons.append(f"the attitude loop's slowest pole ({amin:.3g}/s) is not "
                       f"{req['separation']:g}x the position loop's fastest ({fp:.3g}/s): "
                       f"ratio {sep:.2f}")
    dt = 1.0 / params.rates.control_hz
    lam = 2.0 * g.k_H * params.nullspace.k_h2
    if lam * dt > 1.0:
        reasons.append(f"null-space step: rate 2 k_H k_h2 = {lam:.4g}/s is {lam * dt:.3g} "
                       "per tick, above 1 (the gradient step at 500 Hz diverges at 2)")
    elif lam > NULLSPACE_MAX_RATE:
        reasons.append(f"null-space step: rate 2 k_H k_h2 = {lam:.4g}/s above "
                       f"{NULLSPACE_MAX_RATE:g}/s (faster than the tilt servo path follows)")
    # large signal: the attitude loop through the servo path's limits (tilt_pulse),
    # once every other check holds (a set they refuse is refused for them)
    pulses: list[PulseResult] = []
    if measure or not reasons:
        done: set = set()
        for i, axis in enumerate("xyz"):
            kk = (g.K_w1[i], g.K_w2[i], g.K_w3[i])
            if kk not in done:
                done.add(kk)
                pulses.append(tilt_pulse("attitude", axis, kk, params, m_meas=1,
                                         pulse=pulse))
        if not reasons:
            reasons += [r for pr in pulses for r in pr.failures(pulse)]
    figs = {"nullspace_rate_1_s": lam, "nullspace_rate_dt": lam * dt,
            "nullspace_max_rate_1_s": NULLSPACE_MAX_RATE, "separation": sep,
            "fastest_position_1_s": fp, "fastest_attitude_1_s": fa,
            "position_offset_s2": off, "pulse": pulses}
    return reasons, margins, figs
