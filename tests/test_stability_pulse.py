"""The in-flight parameter check's large-signal part (issue 21 item 4): the attitude loop
flown through a 0.8 rad tilt pulse with the servo path's real limits
(holofc.control.stability.tilt_pulse).

Campaign seed 2026 flight 590 drew C(s) = 3.0 + 2.0/s + 2.55 s/(0.70 s + 1); the linear
margins passed it (0.19x-2.7x, 36 ms) and the vehicle was lost 8 s later in a 0.8 rad
tilt. The pulse refuses it and passes the shipped set. Deterministic, ~2 s in all
(the campaign flight itself is behind --run-slow).
"""

from __future__ import annotations

import json
import math
import time

import numpy as np
import pytest

from holofc.control import stability
from holofc.control.stability import TILT_PULSE, check_gains, pulse_reference, tilt_pulse
from holofc.daemon.params_tx import flight_check, plan
from holofc.model.actuators import ServoDynamics
from holofc.params import GAIN_PRESETS, Params

SET_590 = {"controller.smith_kp": 2.997436, "controller.smith_ki": 1.986505,
           "controller.smith_kd": 2.54742472, "controller.smith_tf_s": 0.70458651}


@pytest.fixture(scope="module")
def params():
    p = Params()
    return p.replace(controller=p.controller.replace(gains_preset="realistic"),
                     gains=GAIN_PRESETS["realistic"])


def _kw(p):
    g = p.gains
    return (g.K_w1[0], g.K_w2[0], g.K_w3[0])


def _with(p, **ctl):
    return p.replace(controller=p.controller.replace(**ctl))


def test_the_590_set_passes_the_linear_margins_and_the_pulse_refuses_it(params):
    new, keys = plan(params, SET_590, live_only=True)
    # the linear part alone accepts it (its margins, measured: wide)
    _, margins, figs = check_gains(new, measure=True)
    assert all(not m.failures() for m in margins)
    att = next(m for m in margins if m.loop == "attitude")
    assert att.gain_lo < 0.25 and att.gain_hi > 2.5 and att.delay_s >= 0.03
    # the pulse does not settle: the loop sits at the tilt-rate limit and an end stop
    (pr,) = figs["pulse"]
    assert not pr.settled and pr.tail_limited
    assert pr.demand_max_rad == pytest.approx(math.pi / 2)   # asks for the end stop
    assert pr.rate_limit_s > 1.0 and pr.end_stop_s > 0.1
    assert pr.err_end_rad > 3 * TILT_PULSE["settled_rad"]
    why = flight_check(params, new, keys)
    assert why is not None and why.startswith("refused in flight")
    assert "0.8 rad tilt pulse" in why and "does not settle" in why
    assert "tilt-rate limit" in why and "end stop" in why


def test_the_shipped_sets_and_sets_that_fly_are_accepted(params):
    # the realistic preset with the shipped C(s) (kp 16, ki 15), the ideal preset, the
    # paper's kp 8, the softer K_w that test_integrity blends in, and C(s) sets flown
    # with the set taken on campaign flight 590's schedule (flight profile): completed
    flown = [{}, {"smith_kp": 8.0},
             {"smith_kp": 6.0, "smith_ki": 2.0, "smith_kd": 1.0, "smith_tf_s": 0.7},
             {"smith_kp": 6.945533, "smith_ki": 1.910774, "smith_kd": 1.6633993,
              "smith_tf_s": 0.60826962}]
    for ctl in flown:
        reasons, _, figs = check_gains(_with(params, **ctl))
        assert reasons == [], (ctl, reasons)
        assert all(pr.settled for pr in figs["pulse"])
    for name in ("ideal", "realistic"):
        assert check_gains(params.replace(gains=GAIN_PRESETS[name]))[0] == []
    soft = params.replace(gains=params.gains.replace(K_w1=(45.0,) * 3, K_w2=(675.0,) * 3,
                                                     K_w3=(3375.0,) * 3))
    assert check_gains(soft)[0] == []
    # the shipped set's pulse: no limit touched, the error small throughout
    pr = tilt_pulse("attitude", "x", _kw(params), params, m_meas=1)
    assert pr.settled and pr.rate_limit_s == 0.0 and pr.end_stop_s == 0.0
    assert pr.err_max_rad < 0.05 and pr.err_end_rad < 0.005


def test_sets_lost_on_the_flight_profile_are_refused(params):
    # each flown on campaign flight 590's schedule (flight profile) with the old check:
    # lost (attitude error > 3 rad); the linear margins pass every one
    for ctl in ({"smith_kp": 3.0, "smith_ki": 2.0, "smith_kd": 0.5, "smith_tf_s": 0.7},
                {"smith_kp": 6.0, "smith_ki": 2.0, "smith_kd": 2.55, "smith_tf_s": 0.7}):
        p = _with(params, **ctl)
        assert all(not m.failures() for m in check_gains(p, measure=True)[1])
        reasons = check_gains(p)[0]
        assert len(reasons) == 1 and "does not settle" in reasons[0], ctl


def test_the_limits_are_what_refuse_it(params):
    """Lift the rate limits and the end stops: the same loop settles (the refusal is the
    large-signal effect, not a linear instability the margins missed)."""
    p = _with(params, smith_kp=2.997436, smith_ki=1.986505, smith_kd=2.54742472,
              smith_tf_s=0.70458651, tilt_rate_clip=False)
    p = p.replace(actuators=p.actuators.replace(tilt_rate_max_rad_s=100.0,
                                                tilt_min_rad=-math.pi, tilt_max_rad=math.pi))
    long = dict(TILT_PULSE, settle_s=4.0)
    pr = tilt_pulse("attitude", "x", _kw(p), p, m_meas=1, pulse=long)
    assert pr.settled and pr.rate_limit_s == 0.0 and pr.end_stop_s == 0.0
    # it still asks for more tilt than the manoeuvre needs: what the limits cut off
    assert pr.demand_max_rad > 1.5 * TILT_PULSE["amplitude_rad"]


def test_small_pulses_are_linear(params):
    """Below every limit the loop is linear: the error scales with the pulse (amplitude
    and rate doubled: the same rise time, twice the reference)."""
    p = _with(params, smith_kp=2.997436, smith_ki=1.986505, smith_kd=2.54742472,
              smith_tf_s=0.70458651)
    small = [tilt_pulse("attitude", "x", _kw(p), p, m_meas=1,
                        pulse=dict(TILT_PULSE, amplitude_rad=a, rate_rad_s=25 * a))
             for a in (0.01, 0.02)]
    assert small[0].rate_limit_s == small[1].rate_limit_s == 0.0
    assert small[1].err_max_rad == pytest.approx(2.0 * small[0].err_max_rad, rel=1e-9)
    assert small[1].demand_max_rad == pytest.approx(2.0 * small[0].demand_max_rad, rel=1e-9)


def test_the_pulse_reference_rate_is_its_derivative():
    dt = 0.002
    r, rd = (np.array(x) for x in pulse_reference(dt, 0.8, 2.7, 0.2, 0.6, (1.0, 0.0)))
    # each tick's change of r is the trapezoid of r_dot over it (O(dt^3) where smooth,
    # O(dt^2) at the moves' ends, where r'' jumps by ~18 rad/s^2)
    assert np.max(np.abs(np.diff(r) - 0.5 * dt * (rd[:-1] + rd[1:]))) < 2e-5
    # (the rise a whole number of ticks: 233 for 232.7)
    assert np.max(rd) == pytest.approx(2.7, rel=2e-3) and np.max(r) == pytest.approx(0.8)
    assert r[0] == r[-1] == 0.0


def test_the_pulse_servo_is_the_plants_servo(params):
    """The pulse's servo (the flight's SmithPredictor model, rate limit and end stops)
    against the plant's servo (holofc.model.actuators.ServoDynamics), integrated
    independently (RK4, 20 substeps a tick) on the same held commands, through the rate
    limit: the same tilt."""
    a, c = params.actuators, params.controller
    dt = 1.0 / params.rates.control_hz
    sm = stability._servo_path(dt, a.servo_num, a.servo_den, a.servo_delay_s, 16.0, 15.0,
                               0.0, 0.004, a.tilt_rate_max_rad_s, c.butterworth_hz,
                               a.tilt_min_rad, a.tilt_max_rad)
    sv = ServoDynamics.from_tf(a.servo_num, a.servo_den, rate_max_rad_s=a.tilt_rate_max_rad_s)
    alpha, x2 = np.zeros(1), np.zeros(1)
    worst, n_sat, h = 0.0, 0, dt / 20

    def f(al, x, u):
        ad, _, x2d = sv.derivatives(al, x, u)
        return ad, x2d

    for i in range(900):                       # 1.2 rad steps: far into the rate limit
        ref = 1.2 if (i // 150) % 2 == 0 else -0.4
        sm.step([ref], sm.delayed_model_alpha_rad, i % 9 == 0)
        u = sm.alpha_cmd_rad.copy()            # held over this tick, as the model is
        for _ in range(20):
            k1 = f(alpha, x2, u)
            k2 = f(alpha + 0.5 * h * k1[0], x2 + 0.5 * h * k1[1], u)
            k3 = f(alpha + 0.5 * h * k2[0], x2 + 0.5 * h * k2[1], u)
            k4 = f(alpha + h * k3[0], x2 + h * k3[1], u)
            alpha = alpha + h / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
            x2 = x2 + h / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
        n_sat += bool(sm.rate_saturated[0])
        worst = max(worst, abs(float(sm.predicted_alpha_rad[0]) - float(alpha[0])))
    assert n_sat > 100                         # the rate limit was exercised
    assert worst < 5e-3, worst


def test_the_python_paths_give_the_same_verdict(params):
    from holofc.native import native_enabled, python_paths

    if not native_enabled():
        pytest.skip("holofc._native not built: the check already runs the Python paths")
    p = _with(params, smith_kp=2.997436, smith_ki=1.986505, smith_kd=2.54742472,
              smith_tf_s=0.70458651)
    with python_paths():
        py = stability._pulse("attitude", "x", tuple(map(float, _kw(p))),
                              stability._servo_key(p), 1,
                              tuple(sorted(TILT_PULSE.items())), None)
    nat = tilt_pulse("attitude", "x", _kw(p), p, m_meas=1)
    assert py.settled == nat.settled
    assert py.err_end_rad == pytest.approx(nat.err_end_rad, abs=1e-9)
    assert py.rate_limit_s == pytest.approx(nat.rate_limit_s, abs=1e-9)


def test_the_590_set_is_refused_in_flight_with_its_reason(params):
    from holofc.sim.lockstep import CoreFaults, LockstepConfig, run_lockstep

    mission = {"idle_s": 0.5, "takeoff_s": 2.5, "settle_s": 0.5, "ramp_s": 1.0,
               "land_s": 2.5}
    req = ((5.0, "param/set", json.dumps({"changes": SET_590}).encode()),)
    r = run_lockstep(LockstepConfig(scenario="hover", duration_s=6.0, seed=1,
                                    core_faults=CoreFaults(requests=req), mission=mission),
                     params)
    assert r.outcome == "completed", r.reason
    (reply,) = r.counters["extra_replies"]
    assert reply["ok"] is False and reply["state"] == "FLYING"
    assert "tilt pulse" in reply["reason"] and "does not settle" in reply["reason"]
    assert r.core.stack.smith.gains.kp == params.controller.smith_kp   # unchanged


def test_the_check_time(params):
    new, keys = plan(params, {"controller.smith_kp": 8.0}, live_only=True)
    stability._pulse_cached.cache_clear()
    t0 = time.perf_counter()
    assert flight_check(params, new, keys) is None
    t1 = time.perf_counter()
    flight_check(params, new, keys)
    t2 = time.perf_counter()
    # a figure, printed (holofc bench is where timing claims live)
    print(f"\nflight_check, a new C(s): {(t1 - t0) * 1e3:.1f} ms (its two pulses), "
          f"again: {(t2 - t1) * 1e3:.1f} ms (cached)")


@pytest.mark.slow
@pytest.mark.parametrize("realism", ["flight", None])
def test_campaign_flight_590_completes(realism):
    """The flight that found it: campaign seed 2026 flight 590 (an eight; lost with the
    set taken, on flight and on datasheet)."""
    from holofc.sim.campaign.campaign import fly

    r = fly(2026, 590, realism=realism)
    assert r["outcome"] == "completed" and not r["defect"], r["reason"]
