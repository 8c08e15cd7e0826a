"""Issue 21, campaign 21 flight 112: an IMU stall during a low-battery landing, flown on
pose rates and modelled tilts, flipped the vehicle. While the IMU is substituted the
yaw attitude and the position poles are softened (holofc.core.inputs.ImuStandIn),
blended back after.

The bench (tools/imu_substitute_bench.py) re-flies the flight's faults on other world
seeds in lockstep; the default run flies the campaign's own seed with and without the
softening, the 72-seed bench is behind --run-slow."""

import importlib.util
import pathlib

import numpy as np
import pytest

from holofc.core import inputs
from holofc.params import GAIN_PRESETS

_TOOL = pathlib.Path(__file__).resolve().parents[1] / "tools" / "imu_substitute_bench.py"


def _bench():
    spec = importlib.util.spec_from_file_location("imu_substitute_bench", _TOOL)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _coeffs(g, name, ax):
    return [1.0] + [getattr(g, f"{name}{i}")[ax] for i in (1, 2, 3)]


def test_soft_gains_scale_the_yaw_and_position_poles():
    g = GAIN_PRESETS["realistic"]   # K_w: a triple pole near -18.5, K_p: -10
    s = inputs.soft_gains(g, (1.0, 1.0, 0.6, 0.7))
    for name, lams in (("K_w", (1.0, 1.0, 0.6)), ("K_p", (0.7, 0.7, 0.7))):
        for ax, lam in enumerate(lams):
            # the polynomial whose roots are lam x the nominal roots (numpy, not the code)
            want = np.real(np.poly(lam * np.roots(_coeffs(g, name, ax))))
            assert np.allclose(_coeffs(s, name, ax), want, rtol=1e-6), (name, ax)
    assert np.all(np.roots(_coeffs(s, "K_w", 2)).real < -10.0)  # Hurwitz, yaw ~ -11.1 /s
    assert np.all(np.roots(_coeffs(s, "K_p", 0)).real < -6.5)   # position ~ -7 /s
    assert s.k_H == g.k_H


class _Ctrl:
    def __init__(self, g):
        self.gains = g
        self.sets = 0

    def set_gains(self, g):
        self.gains = g
        self.sets += 1


def test_stand_in_blends_back_to_the_nominal_gains():
    g = GAIN_PRESETS["realistic"]
    c = _Ctrl(g)
    si = inputs.ImuStandIn((1.0, 1.0, 0.6, 0.7), blend_s=0.5)
    dt = 0.002
    for k in range(100):                    # 0.2 s substituted
        si.on_substituted(c, k * dt)
    assert c.gains.K_w3[2] == pytest.approx(6331.0 * 0.6 ** 3)
    assert c.gains.K_p3[0] == pytest.approx(1000.0 * 0.7 ** 3)
    assert c.sets == 1                      # set once, not every tick
    yaw, t = [], 0.2
    while si.nominal is not None:
        si.on_fresh(c, t)
        yaw.append(c.gains.K_w1[2])
        t += dt
    assert c.gains is g                     # the very nominal object back
    assert 0.5 <= t - 0.2 <= 0.5 + 0.02 + 2 * dt
    assert all(b >= a for a, b in zip(yaw, yaw[1:], strict=False))   # monotone blend
    assert c.sets <= 0.5 / inputs.SOFT_BLEND_EVERY_S + 2


def test_a_set_from_the_ground_wins_over_the_softening():
    g = GAIN_PRESETS["realistic"]
    c = _Ctrl(g)
    si = inputs.ImuStandIn((1.0, 1.0, 0.6, 0.7))
    si.on_substituted(c, 0.0)
    new = GAIN_PRESETS["ideal"]
    c.set_gains(new)                        # e.g. a GainBlend step of requests
    si.on_fresh(c, 0.002)
    assert si.nominal is None and c.gains is new


def test_a_new_flight_starts_on_the_nominal_gains():
    g = GAIN_PRESETS["realistic"]
    c = _Ctrl(g)
    si = inputs.ImuStandIn((1.0, 1.0, 0.6, 0.7))
    si.on_substituted(c, 1.0)               # the flight ended while substituted
    si.on_fresh(c, 5.0)                     # the next flight's first fresh tick
    assert si.nominal is None and c.gains is g


def test_flight_112_kept_with_yaw_and_position_softened(monkeypatch):
    b = _bench()
    r = b.fly_seed(0)                        # as deployed (servo identification on)
    assert r["imu_substituted_ticks"] > 100
    assert r["outcome"] != "lost_control", r
    # the controller the campaign lost it with (no pre-takeoff identification, which
    # since then also keeps this seed): kept by the softening alone
    r = b.fly_seed(0, ident=False)
    assert r["outcome"] != "lost_control", r
    # the counterfactual on world seed base + 4: since the emulated board's ADC converts
    # every step (holofc/sim/world/world.py _uc_inputs; it had reported a sag step and
    # the drop's mean for good), seed 0 keeps nominal gains too (landed_failsafe on
    # battery_low); of seeds 0-23, 4, 8, 12 and 14 lose on nominal gains, none softened
    r = b.fly_seed(4, ident=False)
    assert r["outcome"] != "lost_control", r
    monkeypatch.setattr(inputs, "SOFT_ATTITUDE_SCALE", (1.0, 1.0, 1.0))
    monkeypatch.setattr(inputs, "SOFT_POSITION_SCALE", 1.0)
    before = b.fly_seed(4, ident=False)      # nominal gains: lost
    assert before["outcome"] == "lost_control", before


@pytest.mark.slow
def test_bench_72_seeds():
    # (measured without the later servo identification, as the fix was made)
    lost = [r["k"] for r in _bench().bench(72, ident=False) if r["outcome"] == "lost_control"]
    assert len(lost) <= 2, lost             # measured 0/72 (nominal gains: 10/72)
