"""holofc sweep: per-seed results independent of the engine, reproducers that reproduce."""

import json

import numpy as np
import pytest

from holofc.params import ParamError
from holofc.sim.campaign.sweep import Dist, SweepSpec, parse_dist, run_one, run_sweep, write_report
from holofc.sim.plant.closed_loop import SimConfig, run_sim
from holofc.sim.plant.realism import load_realism

SPEC = SweepSpec(scenario="hover", runs=3, seed=7, duration_s=1.0,
                 vary=(parse_dist("body.mass_scale=uniform:0.95:1.05"),
                       parse_dist("servo.bandwidth_scale=uniform:0.8:1.2"),
                       parse_dist("mocap.latency_s=uniform:0:0.01")))


def test_draws_depend_on_the_run_only():
    a = SPEC.values(2)
    assert a == SPEC.values(2) and a != SPEC.values(1)
    assert 0.95 <= a["body.mass_scale"] <= 1.05
    assert SPEC.run_seed(2) == 7_000_002
    r = SPEC.realism(2)
    assert r.body.mass_scale == a["body.mass_scale"]
    rng = np.random.default_rng(0)
    x = [Dist("normal", (1.0, 0.1)).sample(rng) for _ in range(4000)]
    assert np.mean(x) == pytest.approx(1.0, abs=0.01) and np.std(x) == pytest.approx(0.1, rel=0.05)


def test_bad_distributions_are_refused():
    for bad in ("body.mass_scale", "body.mass_scale=uniform:1", "nope.x=uniform:0:1",
                "body.mass_scale=beta:1:2", "body.mass_scale=uniform:2:1"):
        with pytest.raises(ParamError):
            parse_dist(bad)


@pytest.mark.integration
def test_local_and_dask_give_the_same_runs_seed_by_seed(tmp_path):
    pytest.importorskip("dask.distributed")
    local = run_sweep(SPEC, engine="local", workers=2)
    dask = run_sweep(SPEC, engine="dask", workers=2)
    assert dask.engine_info["workers"] == 2
    assert local.per_seed() == dask.per_seed()
    assert [r["index"] for r in local.runs] == [0, 1, 2]
    # a run is the same flown alone, in this process
    assert run_one(SPEC, 1)["e_P_max_m"] == local.runs[1]["e_P_max_m"]
    s = write_report(local, tmp_path, k_worst=2)
    assert (tmp_path / "histograms.png").stat().st_size > 0
    assert (tmp_path / "worst_traces.png").stat().st_size > 0
    assert len(json.loads((tmp_path / "runs.json").read_text())) == 3
    # the worst run's reproducer: its profile file and seed fly the same run
    w = s["worst"][0]
    assert f"--seed {w['seed']}" in w["reproduce"] and w["profile"] in w["reproduce"]
    again = run_sim(SimConfig(scenario="hover", mode="realistic", duration_s=1.0,
                              seed=w["seed"], realism=load_realism(w["profile"]))).summary
    assert again["position_error_m"]["max"] == w["e_P_max_m"]


@pytest.mark.slow
def test_a_200_run_sweep_is_the_same_on_both_engines():
    pytest.importorskip("dask.distributed")
    spec = SweepSpec(scenario="hover", runs=200, seed=1, duration_s=1.0, vary=SPEC.vary)
    a = run_sweep(spec, engine="local")
    b = run_sweep(spec, engine="dask")
    assert a.per_seed() == b.per_seed()
    assert a.summary()["failure_rate"] == 0.0
