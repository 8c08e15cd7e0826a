"""The paper's results, as the offline simulator reproduces them.

Default run: short runs of the ideal results and of the realistic ones that carry a
qualitative claim. `--run-slow`: the full realistic runs and the Fig. 19 sweep (the
numbers of docs/results.md; `make results` writes them).
"""

import numpy as np
import pytest

from holofc.model.so3 import parse_attitude
from holofc.sim.plant.closed_loop import SimConfig, run_sim


@pytest.mark.parametrize("spec,paper", [(None, 450.0), ("ry:45", 504.0), ("ry:90", 465.0),
                                        ("ry:90,rz:45", 530.0)])
def test_table_iii_mean_spin(spec, paper):
    att = None if spec is None else parse_attitude(spec)
    r = run_sim(SimConfig(scenario="hover", mode="ideal", attitude=att, duration_s=14.0))
    assert r.summary["stable"]
    assert r.summary["mean_spin_rad_s"] == pytest.approx(paper, rel=0.02)


def test_ideal_eight_shape_errors():
    """Fig. 16: max e_R ~0.0035 rad (gyroscopic torque of the tilting groups), e_P tiny."""
    r = run_sim(SimConfig(scenario="eight", mode="ideal", duration_s=15.0))
    s = r.summary
    eR = max(s["orientation_error_rad"].values())
    assert 0.0025 < eR < 0.005
    assert s["orientation_error_rad"]["max_roll"] == pytest.approx(eR)
    assert s["position_error_m"]["max"] < 0.28e-3


def test_ideal_rotation_on_the_spot_with_and_without_nullspace():
    """Fig. 13: H and ||w|| lower with (23); two propellers reorient; errors back to 0."""
    with_ns = run_sim(SimConfig(scenario="rotate", mode="ideal"))
    without = run_sim(SimConfig(scenario="rotate", mode="ideal", nullspace=False))
    assert with_ns.summary["stable"] and without.summary["stable"]
    assert np.mean(with_ns.col("H")) < 0.5 * np.mean(without.col("H"))
    assert with_ns.col("w_norm")[-1] < without.col("w_norm")[-1]
    a_with = np.array(with_ns.summary["final_alpha_rad"])
    a_without = np.array(without.summary["final_alpha_rad"])
    # after the flip, with (23) all four groups end 'upright' (|alpha| > pi/2, Fig. 14);
    # without it two of them (1 and 3) stay pointing along +Z_B, i.e. down
    assert np.all(np.abs(a_with) > np.pi / 2)
    assert np.sum(np.abs(a_without) < np.pi / 2) == 2
    assert np.sum(np.abs(a_with - a_without) > 1.0) == 2
    tail = with_ns.col("t") > with_ns.col("t")[-1] - 1.0
    assert np.max(np.linalg.norm(with_ns.data[tail][:, 7:10], axis=1)) < 1e-4
    assert np.max(np.abs(with_ns.data[tail][:, 10:13])) < 1e-3
    rpy = with_ns.summary["final_rpy_rad"]
    assert abs(abs(rpy[0]) - np.pi) < 1e-3 and abs(abs(rpy[2]) - np.pi) < 1e-3  # flipped


def test_realistic_hover_nullspace_keeps_tilts_near_zero():
    """Fig. 20: without (23), noise lets alpha drift away from 0 and H grow."""
    w = run_sim(SimConfig(scenario="hover", mode="realistic", duration_s=40.0))
    n = run_sim(SimConfig(scenario="hover", mode="realistic", duration_s=40.0, nullspace=False))
    assert w.summary["stable"] and n.summary["stable"]
    amax_w = np.max(np.abs(w.data[-1000:, 19:23]))   # last 10 s
    amax_n = np.max(np.abs(n.data[-1000:, 19:23]))
    assert amax_n > 1.5 * amax_w
    assert n.summary["H_final"] > 1.3 * w.summary["H_final"]


def test_realistic_eight_shape_short():
    r = run_sim(SimConfig(scenario="eight", mode="realistic", duration_s=12.0))
    s = r.summary
    assert s["stable"]
    assert s["position_error_m"]["max"] < 0.05
    assert max(s["orientation_error_rad"].values()) < 0.1
    assert s["mocap"]["rejected"] == 0


@pytest.mark.slow
def test_realistic_runs_full_length():
    for scen in ("eight", "rotate"):
        r = run_sim(SimConfig(scenario=scen, mode="realistic"))
        assert r.summary["stable"], scen
        assert r.summary["position_error_m"]["max"] < 0.05


@pytest.mark.slow
def test_servo_rate_sweep_error_falls_with_rate():
    """Fig. 19: mean error falls as the servo rate rises (delay scaled with it)."""
    means = []
    for hz in (55.0, 200.0, 500.0):
        r = run_sim(SimConfig(scenario="eight", mode="realistic", servo_rate_hz=hz,
                              servo_delay_s=0.018 * 55.0 / hz))
        assert r.summary["stable"]
        means.append(r.summary["position_error_m"]["mean"])
    assert means[0] > means[1] > means[2]


# -- realism profiles (issue 12): calibrated rows and one prediction ----------------------
def _e_P(profile, scenario, **kw):
    s = run_sim(SimConfig(scenario=scenario, mode="realistic", realism=profile, **kw)).summary
    assert s["stable"], s["unstable_reason"]
    return s["position_error_m"]["mean"], s["position_error_m"]["max"]


def test_profiles_order_the_errors_short():
    """8 s of the realistic rotation: ideal < datasheet < paper-sim (paper-sim adds the
    actuators' noise, a 0.1 N body force, to the data-sheet vehicle)."""
    e = {p: _e_P(p, "rotate", duration_s=8.0) for p in ("ideal", "datasheet", "paper-sim")}
    assert e["ideal"][0] < e["datasheet"][0] < e["paper-sim"][0]


def _paper_ctrl_e_P(profile, scenario, rate_hz=55.0, **kw):
    from holofc.params import Params, controller_design
    cfg = SimConfig(scenario=scenario, mode="realistic", realism=profile, servo_rate_hz=rate_hz,
                    servo_delay_s=0.018 * 55.0 / rate_hz, **kw)
    s = run_sim(cfg, controller_design(Params(), "paper")).summary
    assert s["stable"], s["unstable_reason"]
    return s["position_error_m"]["mean"], s["position_error_m"]["max"]


@pytest.mark.slow
def test_paper_sim_profile_matches_its_calibration_row():
    """paper-sim's one calibrated magnitude (the actuators' noise) was set on Fig. 19's
    500 Hz point: the paper's controller, eight, 500 Hz / 1.98 ms: mean |e_P| 0.3 cm +-30 %."""
    mean, _ = _paper_ctrl_e_P("paper-sim", "eight", rate_hz=500.0)
    assert mean == pytest.approx(0.003, rel=0.3)


@pytest.mark.slow
def test_paper_sim_does_not_reach_the_papers_realistic_runs():
    """What docs/results.md ("paper-sim") states: on the profile the paper describes, its
    controller at 55 Hz flies the eight and the rotation at millimetres, not Fig. 17/18's
    centimetres (3.4 / 1.6 cm mean): no modelled mechanism makes centimetres in a stable
    regime. A change that gets there must update the documentation."""
    for scenario, paper_mean in (("eight", 0.034), ("rotate", 0.016)):
        mean, _ = _paper_ctrl_e_P("paper-sim", scenario)
        assert mean < 0.4 * paper_mean, scenario


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason=(
    "flight's calibration is stale: it was set on an earlier controller; on 129b208 the "
    "eight gave 1.59/4.25 cm, now 1.43/3.84 cm (the paper's controller 1.46/3.77), against "
    "the paper's 2.2/3.9 cm. Recalibrating changes every flight-profile campaign figure; "
    "see docs/results.md and issue 20's note"))
def test_flight_profile_matches_its_calibration_row():
    """flight was calibrated on the eight-shape flight (Fig. 25): 2.2/3.9 cm within +-30 %."""
    mean, mx = _e_P("flight", "eight")
    assert mean == pytest.approx(0.022, rel=0.3) and mx == pytest.approx(0.039, rel=0.3)
