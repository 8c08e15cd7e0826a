"""Issue 21, campaign seed 7 flight 812: a slow position-gain set (K_p 8.04/18.8/13.7,
poles 1.65/1.81/4.58 per s) passed the in-flight check and the vehicle sagged 0.37 m on
the flight profile (verdict unstable). Not gusts (0.32 m with them off): (18) takes the
error's acceleration from the model, so a model acceleration error da leaves a standing
e = (K_p1/K_p3) da (0.588 s^2 x 0.385 m/s^2 = 0.23 m). The check now bounds K_p1/K_p3
(stability.REQUIRED["position_offset_s2"])."""

from __future__ import annotations

import pytest

from holofc.control.stability import REQUIRED, check_gains
from holofc.params import GAIN_PRESETS, Params

SET_812 = (8.036748, 18.822567, 13.668534)      # seed 7 flight 812: 0.588 s^2
SET_230 = (14.821481, 57.492191, 61.656455)     # seed 7 flight 230: 0.240 s^2, 6.9 cm mean
SET_181 = (17.420763, 97.949433, 176.493175)    # seed 7 flight 181: 0.0987 s^2, flew fine


@pytest.fixture(scope="module")
def params():
    p = Params()
    return p.replace(controller=p.controller.replace(gains_preset="realistic"),
                     gains=GAIN_PRESETS["realistic"])


def _with_kp(params, k):
    return params.replace(gains=params.gains.replace(
        K_p1=(k[0],) * 3, K_p2=(k[1],) * 3, K_p3=(k[2],) * 3))


def test_the_offset_bound_refuses_the_slow_sets_and_says_why(params):
    for k in (SET_812, SET_230):
        reasons, _, figs = check_gains(_with_kp(params, k))
        assert figs["position_offset_s2"] == pytest.approx(k[0] / k[2])
        # the other checks pass these sets: the bound is what refuses them
        assert len(reasons) == 1 and "K_p1/K_p3" in reasons[0], reasons
        assert f"{k[0] / k[2] * 0.981:.2f} m" in reasons[0]
    reasons, _, figs = check_gains(_with_kp(params, SET_181))
    assert reasons == [] and figs["position_offset_s2"] < REQUIRED["position_offset_s2"]
    for name in GAIN_PRESETS:
        off = check_gains(params.replace(gains=GAIN_PRESETS[name]))[2]["position_offset_s2"]
        assert off <= REQUIRED["position_offset_s2"] / 3.0, (name, off)
    # a caller's own requirements without the key: no bound (as before)
    req = {k: v for k, v in REQUIRED.items() if k != "position_offset_s2"}
    assert check_gains(_with_kp(params, SET_812), req)[0] == []


def test_flight_812_refuses_the_set_in_flight_and_tracks(params):
    """The campaign flight itself (flight profile, ~1 s): the set is refused and the
    hover keeps its few cm (taken: mean 9.9 cm, max 0.42 m, verdict unstable)."""
    from holofc.sim.campaign.campaign import fly

    r = fly(7, 812, realism="flight")
    assert not r["defect"] and r["outcome"] == "completed", r["reason"]
    assert r["verdict"] == "stable"
    assert r["position_error_m"]["max"] < 0.05, r["position_error_m"]
