"""Honest verdicts (holofc.verdicts), the sweep's map and the campaign on any vehicle
(issue 20, items 3 and 4): deterministic runs, small sizes."""

import json

import numpy as np
import pytest

from holofc.params import ParamError, Params, controller_design
from holofc.sim.campaign.sweep import (
    SweepSpec,
    controller_kwargs,
    parse_axis,
    parse_dist,
    run_map,
    run_one,
    write_map,
)
from holofc.sim.plant.closed_loop import SimConfig, run_sim
from holofc.sim.plant.realism import load_realism
from holofc.verdicts import judge, judge_sim


# -- judge() on synthetic traces (the definitions, independent of any flight) ------------
def _traces(amp, sat=None, T=5.0, f_hz=3.0):
    t = np.arange(0.0, T, 0.01)
    eR = np.zeros((t.size, 3))
    eR[:, 0] = amp(t) * np.sin(2 * np.pi * f_hz * t)
    eP = 0.02 + 0.0 * t
    return t, eP, eR, np.zeros(t.size) if sat is None else sat(t)


def test_a_growing_oscillation_is_unstable_a_decaying_one_stable():
    v = judge(*_traces(lambda t: 0.02 * np.exp(0.6 * t)))   # 0.02 -> 0.4 rad in 5 s
    assert v["verdict"] == "unstable" and v["growth_e_R"] > 2, v
    v = judge(*_traces(lambda t: 0.2 * np.exp(-0.6 * t)))
    assert v["verdict"] == "stable", v
    # growth of an error still below the floor is noise, not a divergence
    v = judge(*_traces(lambda t: 0.001 * np.exp(0.6 * t)))
    assert v["verdict"] == "stable", v
    # nor is growth over a span no longer than a run-up: |e_P| 0.015 -> 0.08 m (above
    # its floor) judged over 1.44 s is stable, over 2.25 s unstable
    for T, want in ((1.6, "stable"), (2.5, "unstable")):
        t = np.arange(0.0, T, 0.01)
        v = judge(t, 0.015 * np.exp(0.67 * t * 2.5 / T), np.zeros((t.size, 3)),
                  np.zeros(t.size))
        assert v["growth_e_P"] > 2 and v["verdict"] == want, (T, v)


def test_a_limit_cycle_and_an_unending_saturation_fail():
    v = judge(*_traces(lambda t: 0.15 + 0.0 * t))             # 0.15 rad, never decays
    assert v["verdict"] == "oscillating", v
    v = judge(*_traces(lambda t: 0.01 + 0.0 * t, sat=lambda t: (t > 2.5).astype(float)))
    assert v["verdict"] == "saturated" and v["sat_fraction_late"] == 1.0, v
    # saturation that ended is no failure
    v = judge(*_traces(lambda t: 0.01 + 0.0 * t, sat=lambda t: (t < 2.5).astype(float)))
    assert v["verdict"] == "stable", v


# -- flights: a vehicle known to diverge slowly, and a nominal one --------------------------
#: the paper's controller as published (holofc.params.CONTROLLER_DESIGNS): the vehicle
#: that diverges slowly on a slow servo (holofc's controller holds 0.6x; test_margin.py)
PAPER = controller_design(Params(), "paper")


def _eight(k_servo, duration_s, params=None):
    r = load_realism("flight").with_value("servo.bandwidth_scale", k_servo)
    return run_sim(SimConfig(scenario="eight", mode="realistic", duration_s=duration_s,
                             seed=1, realism=r, record_every=5), params)


@pytest.mark.parametrize("k_servo, duration_s", [(0.6, 2.5), (0.7, 3.0)])
def test_a_slow_divergence_is_not_stable_in_a_short_run(k_servo, duration_s):
    """The servo 0.6x / 0.7x on `flight`, the paper's controller: closed_loop's criteria
    hold for 2.5 / 3 s (measured), the verdict sees the divergence; the nominal vehicle
    stays stable."""
    bad = _eight(k_servo, duration_s, PAPER)
    assert bad.summary["stable"]                       # the old verdict: `stable`
    v = judge_sim(bad)
    assert v["verdict"] in ("unstable", "oscillating", "saturated"), v
    good = judge_sim(_eight(1.0, duration_s))
    assert good["verdict"] == "stable", good


def test_the_sweep_reports_the_honest_verdict():
    spec = SweepSpec(scenario="eight", runs=1, seed=1, duration_s=3.0, base="flight",
                     vary=(parse_dist("servo.bandwidth_scale=choice:0.7"),))
    r = run_one(spec, 0, PAPER)
    assert not r["stable"] and r["verdict"] != "stable" and not r["lost_control"], r
    assert r["unstable_reason"]


def test_a_controller_switch_is_forwarded_or_refused():
    assert controller_kwargs(SimConfig, None) == {}
    if "controller" not in SimConfig.__dataclass_fields__:
        with pytest.raises(ParamError, match="no controller switch"):
            controller_kwargs(SimConfig, "paper")
    else:
        assert controller_kwargs(SimConfig, "paper") == {"controller": "paper"}


# -- the map ----------------------------------------------------------------------------------
def test_map_axes_are_parsed_and_checked():
    assert parse_axis("servo.bandwidth_scale") == ("servo.bandwidth_scale",
                                                   (0.6, 0.8, 1.0, 1.2, 1.4, 1.6))
    assert parse_axis("mocap.latency_s=0:0.01:3")[1] == (0.0, 0.005, 0.01)
    for bad in ("nope.x=0:1:2", "body.mass_scale=1:0.9:2", "servo.bandwidth_scale=0:1",
                "unknown.key"):
        with pytest.raises(ParamError):
            parse_axis(bad)


def test_a_2x2_map_of_short_runs(tmp_path):
    a1 = parse_axis("servo.bandwidth_scale=0.6:1.0:2")
    a2 = parse_axis("mocap.latency_s=0:0.015:2")
    res = run_map("eight", a1, a2, base="flight", duration_s=3.0, seed=1, workers=2,
                  controllers=("holofc", "paper"))
    d = write_map(res, tmp_path)
    assert (tmp_path / "map.png").stat().st_size > 10_000
    assert json.loads((tmp_path / "map.json").read_text()) == json.loads(json.dumps(
        {k: v for k, v in d.items() if k != "figures"}))
    pts = d["controllers"]["holofc"]["points"]
    assert [(p["servo.bandwidth_scale"], p["mocap.latency_s"]) for p in pts] == [
        (0.6, 0.0), (1.0, 0.0), (0.6, 0.015), (1.0, 0.015)]
    # the paper's controller: the slow servo fails at both latencies, the nominal one
    # holds at both (3 s runs); holofc's holds all four, on the same runs (seeds)
    paper = d["controllers"]["paper"]["points"]
    assert [p["verdict"] == "stable" for p in paper] == [False, True, False, True], paper
    assert [p["verdict"] for p in pts] == ["stable"] * 4, pts
    # each point is the run flown alone: the same seed and values
    r = run_one(res.sweeps["holofc"].spec, 2)
    assert r["e_P_max_m"] == pts[2]["e_P_max_m"] and r["seed"] == 1_000_002
    grid = res.grid("holofc", "e_P_max_m")
    assert grid.shape == (2, 2) and grid[1, 0] == pts[2]["e_P_max_m"]


# -- the campaign on any vehicle --------------------------------------------------------------
def test_campaign_vehicles_are_drawn_per_flight_reproducibly():
    from holofc.sim.campaign.campaign import draw_vehicle

    vary = (parse_dist("servo.bandwidth_scale=uniform:0.6:1.6"),
            parse_dist("mocap.latency_s=uniform:0:0.02"))
    r1, v1 = draw_vehicle(7, 3, "flight", vary)
    r2, v2 = draw_vehicle(7, 3, "flight", vary)
    _, v3 = draw_vehicle(7, 4, "flight", vary)
    assert v1 == v2 and v1 != v3
    assert r1.servo.bandwidth_scale == v1["servo.bandwidth_scale"] == r2.servo.bandwidth_scale
    assert 0.6 <= v1["servo.bandwidth_scale"] <= 1.6 and r1.name.endswith("/flight3")
    assert draw_vehicle(7, 3, "flight", ()) == ("flight", {})


def test_a_campaign_flight_on_a_drawn_vehicle_is_judged_by_controller():
    """Campaign seed 11, flight 3 (a hover) on `flight` with the servo 0.85x: the paper's
    controller loses it (a defect); holofc's completes it, stable (measured)."""
    from holofc.sim.campaign.campaign import fly
    vary = (parse_dist("servo.bandwidth_scale=choice:0.85"),)
    r = fly(11, 3, realism="flight", vary=vary, controller="paper")
    assert r["outcome"] == "lost_control" and r["defect"], r
    assert r["vehicle"] == {"servo.bandwidth_scale": 0.85}
    assert r["reproduce"] == ("holofc campaign --seed 11 --only 3 --realism flight --vary "
                              "servo.bandwidth_scale=choice:0.85 --keep DIR")
    ours = fly(11, 3, realism="flight", vary=vary)
    assert ours["outcome"] == "completed" and ours["verdict"] == "stable", ours
    assert not ours["defect"], ours

def test_campaign_on_dask_gives_the_local_flights():
    """(slow: 20-30 s for the cluster; the default run's tests/test_sweep.py checks the
    same engine, sweep.map_jobs, on dask)"""
    pytest.importorskip("dask.distributed")
    from holofc.sim.campaign.campaign import run_campaign

    vary = (parse_dist("body.mass_scale=uniform:0.95:1.05"),)
    a = run_campaign(2, seed=11, workers=1, vary=vary)   # in this process
    b = run_campaign(2, seed=11, workers=2, vary=vary, engine="dask")
    key = lambda rep: [(r["index"], r["outcome"], r["verdict"], r["vehicle"],  # noqa: E731
                        r["attitude_error_max_rad"]) for r in rep["results"]]
    assert key(a) == key(b) and b["engine"] == "dask"
