"""The pre-takeoff servo identification (holofc.control.servo_adapt.ServoPreflightIdent):
it recovers a known time scale and delay from an emulated servo (independent of the fit's
step-response table: the plant's ServoDynamics integrated by explicit Euler at 50 us,
with its rate limit, a transport delay, backlash, 10-bit potentiometers with offsets and
noise, commands at 55 Hz, readings at 250 Hz), and refuses what is outside the envelope."""

from __future__ import annotations

import numpy as np
import pytest

from holofc.control.servo_adapt import ServoPreflightIdent
from holofc.model.actuators import ServoDynamics, normalized_servo_tf
from holofc.params import Params

P = Params()
A = P.actuators
COEF = normalized_servo_tf(A.servo_num, A.servo_den)     # (b1, b0, a1, a0) of G_est


def _emulate(k: float, delay_s: float, seed: int = 0, backlash_rad: float = 0.02):
    """Fly the doublet on a servo G_est(s / k) delayed delay_s; returns the identifier."""
    b1, b0, a1, a0 = COEF
    servo = ServoDynamics(b1=b1 * k, b0=b0 * k * k, a1=a1 * k, a0=a0 * k * k,
                          rate_max_rad_s=A.tilt_rate_max_rad_s * 1.5,
                          alpha_min_rad=A.tilt_min_rad, alpha_max_rad=A.tilt_max_rad)
    rng = np.random.default_rng(seed)
    offs = rng.normal(0.0, 0.01, 4)
    ident = ServoPreflightIdent(COEF, A.servo_delay_s)
    dt = 5e-5
    n = int((ident.duration_s + 0.05) / dt)
    alpha, x2 = np.zeros(4), np.zeros(4)
    out_play = np.zeros(4)
    held, pending = np.zeros(4), []          # (t_apply, value)
    lsb = (A.tilt_max_rad - A.tilt_min_rad) / 1023
    for i in range(n):
        t = i * dt
        if i % round(1 / (55 * dt)) == 0:     # a TILT_CMD at 55 Hz
            u = ident.command(t)
            ident.on_sent(t, [u] * 4)
            pending.append((t + delay_s, np.full(4, u)))
        while pending and pending[0][0] <= t + 1e-12:
            held = pending.pop(0)[1]
        ad, _, x2d = servo.derivatives(alpha, x2, held)
        alpha = alpha + dt * ad
        x2 = x2 + dt * x2d
        # backlash: the group follows the gear within half the play
        h = backlash_rad / 2
        out_play = np.clip(out_play, alpha - h, alpha + h)
        if i % round(1 / (250 * dt)) == 0 and t > 0:
            meas = out_play + offs + rng.normal(0.0, 0.002, 4)
            ident.on_reading(t, np.round(meas / lsb) * lsb)
    return ident


@pytest.mark.parametrize("k, delay_s", [(1.0, 0.018), (0.62, 0.036), (1.5, 0.010),
                                        (0.8, 0.027)])
def test_identifies_scale_and_delay(k, delay_s):
    ident = _emulate(k, delay_s, backlash_rad=0.0)
    assert ident.finished(ident.duration_s + 0.01)
    r = ident.fit()
    assert r["ok"], r["reason"]
    assert abs(r["k"] / k - 1) < 0.03, r
    assert abs(r["delay_s"] - delay_s) < 0.0025, r


def test_backlash_biases_towards_slower():
    """A 0.02 rad play on the servo's output (not in the fitted model) makes it look a
    little slower and later (measured: 1.0x/18 ms -> 0.97x/23.5 ms, 0.62x/36 ms ->
    0.60x/44.5 ms): the benign side, lower poles and a longer predictor delay."""
    for k, d in ((1.0, 0.018), (0.62, 0.036)):
        r = _emulate(k, d, backlash_rad=0.02).fit()
        assert r["ok"], r["reason"]
        assert 0.9 * k <= r["k"] <= 1.01 * k, r
        assert d - 0.001 <= r["delay_s"] <= d + 0.010, r
        assert 0.85 < r["gain"] < 1.0, r


def test_refuses_outside_the_envelope():
    r = _emulate(0.4, 0.018).fit()
    assert not r["ok"] and "time scale" in r["reason"], r
    r = _emulate(1.0, 0.060).fit()
    assert not r["ok"] and "delay" in r["reason"], r


def test_a_short_delay_is_flown_not_refused():
    """A delay below the envelope is no fault (the predictor never goes below its
    configured delay): a slow servo with a short delay is accepted, its delay clamped to
    the envelope's 0.5x (the sweep's runs 112, 122 of seed 99 were refused before)."""
    r = _emulate(0.65, 0.002, backlash_rad=0.0).fit()
    assert r["ok"], r["reason"]
    assert 0.5 * A.servo_delay_s <= r["delay_s"] < 0.015, r
    # the sweep's fit (0.62x / 6.5 ms), judged: flown at 9 ms
    r = ServoPreflightIdent(COEF, A.servo_delay_s)._judge(
        {"ok": True, "reason": "", "k": 0.62, "delay_s": 0.0065, "rms_rad": 0.0056,
         "gain": 0.98, "n_reads": 438})
    assert r["ok"] and r["delay_s"] == 0.5 * A.servo_delay_s, r


def test_refuses_a_servo_that_does_not_follow():
    ident = ServoPreflightIdent(COEF, A.servo_delay_s)
    rng = np.random.default_rng(1)
    for i in range(int(ident.duration_s * 250)):
        t = i / 250
        ident.on_sent(t, [ident.command(t)] * 4)
        ident.on_reading(t, rng.normal(0.0, 0.05, 4))   # a stuck servo, noisy pots
    r = ident.fit()
    assert not r["ok"] and "moved" in r["reason"], r


def _corner_flight(ident: bool):
    from holofc.sim.plant.closed_loop import SimConfig, run_sim
    from holofc.sim.plant.realism import load_realism

    r = (load_realism("flight").with_value("servo.bandwidth_scale", 0.70)
         .with_value("servo.delay_scale", 1.82))
    p = Params()
    p = p.replace(controller=p.controller.replace(smith_preflight_ident=ident))
    cfg = SimConfig(scenario="eight", mode="realistic", duration_s=6.0, seed=5000006,
                    realism=r, record_every=10 ** 6)
    return run_sim(cfg, p)


def test_the_corner_flight_completes():
    """The envelope's corner (issue 20): a servo 0.70x its model and 1.82x late, the
    `flight` eight. Without the identification it is lost (saturated > 1 s at 3.0 s);
    with it, it completes (measured: max |e_P| 4-6 cm over 20 s)."""
    s = _corner_flight(False).summary
    assert not s["stable"], s["position_error_m"]
    sim = _corner_flight(True)
    s = sim.summary
    assert s["stable"], s["unstable_reason"]
    assert s["position_error_m"]["max"] < 0.08
