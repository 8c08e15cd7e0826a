"""Trajectory files (holofc.control.trajfile) and their feasibility check
(holofc.control.feasibility), against independent computations: finite differences of
the sampled reference, the built-in eight's analytic reference, the paper's hover limit."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from holofc.control import feasibility, trajfile
from holofc.control.mission import _Warped, scenario_waypoints, trajectory_flight
from holofc.control.tracking import Reference
from holofc.control.trajectory import eight_shape
from holofc.ground.plan import plan
from holofc.params import Params

DATA = trajfile.__file__.rsplit("/control/", 1)[0] + "/data/trajectories/"
VOL = ((-3.0, -3.0, -0.2), (3.0, 3.0, 3.0))


def _csv(rows, header="t,x,y,z,roll,pitch,yaw") -> str:
    return header + "\n" + "\n".join(",".join(repr(float(v)) for v in r) for r in rows) + "\n"


def _R(v) -> np.ndarray:
    return np.array(v[4]).reshape(3, 3)


@pytest.mark.parametrize("text, where", [
    ("", "empty"),
    ("t,x,y,z,roll,pitch\n0,0,0,1,0,0\n1,0,0,1,0,0\n", "missing yaw"),
    ("t,x,y,z,roll,pitch,yaw,speed\n", "unknown column 'speed'"),
    ("t,x,y,z,roll,pitch,yaw,vx\n", "vx,vy,vz all three"),
    ("t,x,y,z,roll,pitch,yaw\n0,0,0,1,0,0,0\n", "at least 2 waypoints"),
    ("t,x,y,z,roll,pitch,yaw\n0.5,0,0,1,0,0,0\n1,0,0,1,0,0,0\n", "first waypoint's t must be 0"),
    ("t,x,y,z,roll,pitch,yaw\n0,0,0,1,0,0,0\n2,0,0,1,0,0,0\n1,0,0,1,0,0,0\n", "t must increase"),
    ("t,x,y,z,roll,pitch,yaw\n0,0,0,1,0,0,0\n1,0,nan,1,0,0,0\n", "finite"),
    ("t,x,y,z,roll,pitch,yaw\n0,0,0,1,0,0,0\n1,0,x,1,0,0,0\n", "'x' is not a number"),
    ("t,x,y,z,roll,pitch,yaw\n0,0,0,1,0,0,0\n1,0,1,0,0,0\n", ":3: 6 values"),
    ("t,x,y,z,roll,pitch,yaw,vx,vy,vz\n0,0,0,1,0,0,0,0,0,0\n1,1,0,1,0,0,0,0.5,0,0\n",
     "at rest"),
    ("t,x,y,z,roll,pitch,yaw\n0,0,0,1,0,0,0\n1,0,0,1,0,0,3.1\n", "deg apart in attitude"),
])
def test_bad_files_say_where(text, where):
    with pytest.raises(trajfile.TrajectoryFileError, match=where.replace("(", r"\(")):
        trajfile.from_text(text, "f.csv")


def test_size_limit():
    row = "1,0,0,1,0,0,0\n"
    text = "t,x,y,z,roll,pitch,yaw\n" + row * (trajfile.MAX_BYTES // len(row) + 1)
    with pytest.raises(trajfile.TrajectoryFileError, match="bytes, more than the limit"):
        trajfile.parse_csv(text)


def _wavy() -> trajfile.FileTrajectory:
    t = np.arange(0.0, 12.01, 0.75)
    rows = [(tt, 0.5 * math.sin(0.4 * tt), 0.3 * math.cos(0.3 * tt) - 0.3, 1.0 + 0.1 * tt,
             0.3 * math.sin(0.5 * tt), -0.2 * math.sin(0.35 * tt), 0.6 * tt) for tt in t]
    return trajfile.from_text(_csv(rows)), rows


def test_spline_interpolates_and_rests_at_both_ends():
    tr, rows = _wavy()
    for r in rows:
        v = tr.values(r[0])
        np.testing.assert_allclose(v[0], r[1:4], atol=1e-8)
        np.testing.assert_allclose(_R(v), trajfile.R_from_rpy(*r[4:]), atol=1e-8)
    for t in (0.0, tr.duration_s, -1.0, tr.duration_s + 3.0):
        v = tr.values(t)
        for k in (1, 2, 3, 5, 6, 7):
            np.testing.assert_allclose(v[k], 0.0, atol=1e-9)


def test_derivatives_are_those_of_the_sampled_reference():
    """v, a, j and omega_d, its two derivatives, against central differences of the
    sampled p_d and R_d (omega_d = [R_d^T dR_d/dt]_v, desired frame)."""
    tr, _ = _wavy()
    h = 1e-5
    for t in (0.37, 3.3, 6.1, 8.999, 11.2):
        a, b, c = tr.values(t - h), tr.values(t + h), tr.values(t)
        for k in range(3):   # p -> v -> a -> j
            fd = (np.array(b[k]) - np.array(a[k])) / (2 * h)
            np.testing.assert_allclose(c[k + 1], fd, atol=1e-6)
        W = _R(c).T @ (_R(b) - _R(a)) / (2 * h)
        np.testing.assert_allclose(c[5], [W[2, 1], W[0, 2], W[1, 0]], atol=1e-7)
        for k in (5, 6):
            fd = (np.array(b[k]) - np.array(a[k])) / (2 * h)
            np.testing.assert_allclose(c[k + 1], fd, atol=1e-5)
        np.testing.assert_allclose(_R(c) @ _R(c).T, np.eye(3), atol=1e-12)


def test_continuous_across_the_knots():
    tr, rows = _wavy()
    e = 1e-9
    for r in rows[1:-1]:
        a, b = tr.values(r[0] - e), tr.values(r[0] + e)
        for va, vb in zip(a, b, strict=True):
            np.testing.assert_allclose(va, vb, atol=1e-6)


def test_no_wrap_at_pi():
    """yaw 3.0 -> -3.0 is 0.28 rad the short way, not a 6 rad spin; a yaw ramp through
    +-pi and on to 2.5 pi is as smooth as any other."""
    tr = trajfile.from_text(_csv([(0, 0, 0, 1, 0, 0, 3.0), (4, 0, 0, 1, 0, 0, -3.0)]))
    w = max(abs(tr.values(t)[5][2]) for t in np.linspace(0, 4, 81))
    assert w < 0.2   # 0.283 rad in 4 s: peak 2.19 x 0.283 / 4 = 0.155 rad/s
    yaws = np.linspace(0.0, 2.5 * math.pi, 9)
    tr = trajfile.from_text(_csv([(2 * i, 0, 0, 1, 0, 0, y) for i, y in enumerate(yaws)]))
    ts = np.linspace(0.0, 16.0, 3201)
    rates = np.array([tr.values(t)[5][2] for t in ts])
    assert rates[1:-1].min() > 0.0 and rates.max() < 1.0   # one way round
    # the turn integrates to 2.5 pi: no spin the other way at +-pi (trapezoid, 5 ms)
    assert float(np.sum((rates[1:] + rates[:-1]) / 2) * 0.005) == pytest.approx(2.5 * math.pi,
                                                                             abs=1e-4)
    for i, y in enumerate(yaws):
        np.testing.assert_allclose(_R(tr.values(2.0 * i)), trajfile.R_from_rpy(0, 0, y),
                                   atol=1e-8)


def test_velocity_columns_are_flown_through():
    rows = [(0, 0, 0, 1, 0, 0, 0, 0, 0, 0), (2, 1, 0, 1, 0, 0, 0, 0.8, 0.2, 0),
            (4, 1.5, 1, 1.2, 0, 0.1, 0, 0, 0.5, 0.1), (6, 1, 1.5, 1, 0, 0, 0, 0, 0, 0)]
    tr = trajfile.from_text(_csv(rows, "t,x,y,z,roll,pitch,yaw,vx,vy,vz"))
    assert tr.continuity == "C3"
    for r in rows:
        v = tr.values(r[0] + (1e-12 if r[0] == 0 else 0))
        np.testing.assert_allclose(v[0], r[1:4], atol=1e-9)
        np.testing.assert_allclose(v[1], r[7:10], atol=1e-7)
    for t in (2.0, 4.0):   # p, v, a, j continuous at the inner knots
        a, b = tr.values(t - 1e-9), tr.values(t + 1e-9)
        for k in range(4):
            np.testing.assert_allclose(a[k], b[k], atol=1e-5)


def test_eight_file_is_the_builtin_eight():
    """eight_builtin.csv regenerates from scenario_waypoints, and its spline is the
    daemon's warped eight (analytic, holofc.control.trajectory) to within 1e-6 m and
    1e-6 rad, and to 1e-4 in v, a, j and omega_d."""
    t, p, rpy = scenario_waypoints(eight_shape(), 4.0, 0.1)
    shipped = trajfile.load(DATA + "eight_builtin.csv")
    np.testing.assert_allclose(shipped.waypoints.t_s, t, atol=1e-9)
    np.testing.assert_allclose(shipped.waypoints.p_W, p, atol=1e-8)
    np.testing.assert_allclose(shipped.waypoints.rpy_rad, rpy, atol=1e-8)
    seg = _Warped(eight_shape(), np.zeros(3), 4.0)
    assert shipped.duration_s == pytest.approx(seg.duration_s)
    ref = Reference()
    for tt in np.linspace(0.0, seg.duration_s, 157):
        seg.fill(float(tt), ref)
        v = shipped.values(float(tt))
        np.testing.assert_allclose(v[0], ref.p_W, atol=1e-6)
        np.testing.assert_allclose(_R(v), ref.R_WD, atol=1e-6)
        for got, want in ((v[1], ref.v_W), (v[2], ref.a_W), (v[3], ref.j_W),
                          (v[5], ref.omega_D), (v[6], ref.omega_dot_D)):
            np.testing.assert_allclose(got, want, atol=1e-4)


def test_shipped_examples_parse():
    for name in ("eight_builtin", "paper_sect2c_eight", "hover_roll80_pitch80", "leaves_volume"):
        tr = trajfile.load(DATA + name + ".csv")
        assert tr.duration_s > 0


@pytest.fixture(scope="module")
def params():
    return Params()


def test_refused_hover_roll80_pitch80(params):
    rep = plan(trajfile.load(DATA + "hover_roll80_pitch80.csv"), params, *VOL)
    assert not rep.feasible
    assert rep.violations[0].what == "tilt"
    assert "beyond its end stop" in rep.reason


def test_refused_leaving_the_volume(params):
    rep = plan(trajfile.load(DATA + "leaves_volume.csv"), params, *VOL)
    assert not rep.feasible
    assert [v.what for v in rep.violations] == ["volume"]
    assert "x = 4.500 m" in rep.reason and "volume [-3, 3] m" in rep.reason


def test_hover_limit_is_the_papers_55_deg(params):
    """The paper (Sect. IV-A): about +-55 deg of roll in hover. The check, through the
    controller's allocation, says 55 deg holds and 60 deg puts a tilt past its stop."""
    def hover(deg):
        r = math.radians(deg)
        return plan(trajfile.from_text(_csv([(0, 0, 0, 1, r, 0, 0), (5, 0, 0, 1, r, 0, 0)])),
                    params, *VOL)
    assert hover(55).feasible
    rep = hover(60)
    assert not rep.feasible and rep.violations[0].what == "tilt"


def test_paper_eight_feasible_and_check_rate_independent(params):
    """The Sect. II-C eight is feasible; the check's 100 Hz integration of the law agrees
    with 500 Hz within 1e-3 rad on the tilts (over its first 15 s)."""
    tr = trajfile.load(DATA + "eight_builtin.csv")
    flight = trajectory_flight(tr, tr.sample(0.0).p_W)
    lim = feasibility.limits_from(params, *VOL)
    full = feasibility.check(flight, params, lim, 100.0)
    assert full.feasible
    assert 15.0 < full.maxima["tilt_abs_max_deg"] < 30.0
    tr.duration_s = 15.0
    flight = trajectory_flight(tr, tr.sample(0.0).p_W)
    r100 = feasibility.check(flight, params, lim, 100.0)
    r500 = feasibility.check(flight, params, lim, 500.0)
    a100 = np.asarray(r100.traces["alpha_rad"])
    a500 = np.asarray(r500.traces["alpha_rad"])[::5][:len(a100)]
    assert np.abs(a100 - a500).max() < 1e-3


def test_spread_check_equals_one_go(params):
    tr = trajfile.load(DATA + "leaves_volume.csv")
    flight = trajectory_flight(tr, tr.sample(0.0).p_W)
    lim = feasibility.limits_from(params, *VOL)
    c = feasibility.FeasibilityCheck(flight, params, lim)
    steps = 0
    while not c.advance(7):
        steps += 1
    assert steps == math.ceil(c.n / 7) - 1
    a, b = c.report(), feasibility.check(flight, params, lim)
    assert a.reason == b.reason
    np.testing.assert_array_equal(a.traces["alpha_rad"], b.traces["alpha_rad"])


def test_pickles_refit():
    import pickle

    tr, _ = _wavy()
    tr2 = pickle.loads(pickle.dumps(tr))
    assert tr2.values(3.3) == tr.values(3.3)


def test_plan_cli_exit_codes_json_and_figures(tmp_path, capsys):
    from holofc.cli import main

    assert main(["plan", DATA + "leaves_volume.csv", "--json"]) == 1
    d = json.loads(capsys.readouterr().out)
    assert d["feasible"] is False and d["violations"][0]["what"] == "volume"
    short = tmp_path / "pass.csv"
    short.write_text(_csv([(0, 0, 0, 1, 0, 0, 0), (3, 0.3, 0, 1.1, 0, 0.15, 0.4)]))
    # a smaller volume from the command line refuses it
    assert main(["plan", str(short), "--volume-max", "0.2,3,3"]) == 1
    assert "leaves the flight volume in x" in capsys.readouterr().out
    assert main(["plan", str(short), "--out", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "FEASIBLE" in out
    for name in ("plan_path.png", "plan_actuators.png"):
        assert (tmp_path / name).stat().st_size > 10_000
    bad = tmp_path / "bad.csv"
    bad.write_text("t,x,y,z,roll,pitch,yaw\n0,0,0,1,0,0,0\n")
    assert main(["plan", str(bad)]) == 2
    assert "at least 2 waypoints" in capsys.readouterr().err


def test_sim_flies_a_file():
    from holofc.sim.plant.closed_loop import SimConfig, run_sim

    tr = trajfile.from_text(_csv([(0, 0, 0, 1, 0, 0, 0), (3, 0.3, 0, 1.1, 0, 0.15, 0.4)]))
    s = run_sim(SimConfig(trajectory=tr)).summary
    assert s["scenario"] == "trajectory" and s["stable"]
    assert s["duration_s"] == pytest.approx(3.0)
    assert s["position_error_m"]["max"] < 1e-5   # ideal mode: the model is the plant


# ---- the numpy fit is scipy's spline; the daemon's process loads no scipy (issue 22) --
def _scipy_ref(t, y, v=None):
    from scipy.interpolate import BPoly, make_interp_spline
    def spl(t, y):
        z = np.zeros(y.shape[1:])
        return make_interp_spline(t, y, k=7, bc_type=([(1, z), (2, z), (3, z)],) * 2)
    if v is None:
        return spl(t, y)
    sv = spl(t, v)
    a, j = sv.derivative(1)(t), sv.derivative(2)(t)
    a[0] = a[-1] = j[0] = j[-1] = 0.0
    return BPoly.from_derivatives(t, np.stack([y, v, a, j], axis=1))


def _fit_vs_scipy(t, y, v=None) -> float:
    """max over derivatives 0..3 of |ours - scipy| / max|scipy| on 20 samples a segment."""
    import math

    from holofc.control import trajfile as tf
    ours = tf._spline7(t, y) if v is None else tf._hermite7(t, y, v)
    ref = _scipy_ref(t, y, v)
    ts = np.linspace(0.0, t[-1], 20 * len(t))
    i = np.clip(np.searchsorted(t, ts, side="right") - 1, 0, len(t) - 2)
    u = ts - t[i]
    worst = 0.0
    for d in range(4):
        k = np.arange(d, 8)
        fac = np.array([math.perm(kk, d) for kk in k], float)
        o = np.einsum("sk,skc->sc", fac * u[:, None] ** (k - d), ours.coef[i][:, d:, :])
        r = ref(ts, d)
        scale = max(np.abs(r).max(), np.abs(ref(ts, 0)).max())  # constant channels: |y|
        worst = max(worst, float(np.abs(o - r).max() / scale))
    return worst


def test_numpy_fit_is_scipys_spline_on_shipped_files():
    import glob

    from holofc.control import trajfile as tf
    for f in sorted(glob.glob(DATA + "*.csv")):
        wp = tf.parse_csv(open(f).read(), f)
        # measured 2e-9 (position) and 3e-8..3e-7 (quaternions, eights); tolerance 1e-6
        assert _fit_vs_scipy(wp.t_s, wp.p_W, wp.v_W) < 1e-6, f
        assert _fit_vs_scipy(wp.t_s, tf._quats(wp.rpy_rad, f)) < 1e-6, f


def test_numpy_fit_is_scipys_spline_on_random_waypoints():
    rng = np.random.default_rng(23)
    for n in (2, 3, 4, 5, 9, 60):
        t = np.cumsum(np.r_[0.0, rng.uniform(0.05, 0.5, n - 1)])
        y = np.cumsum(rng.normal(0.0, 0.1, (n, 3)), axis=0)
        v = rng.normal(0.0, 0.3, (n, 3))
        v[0] = v[-1] = 0.0
        assert _fit_vs_scipy(t, y) < 1e-9, n
        assert _fit_vs_scipy(t, y, v) < 1e-9, n


def test_daemon_modules_and_a_fit_load_no_scipy():
    import subprocess
    import sys
    code = ("import sys; import holofc.core.pipeline; from holofc.control import trajfile, "
            "feasibility; tr = trajfile.load(%r); tr.sample(1.0); "
            "print(sorted(m for m in sys.modules if m.split('.')[0] == 'scipy'))"
            % (DATA + "eight_builtin.csv"))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.strip()
    assert out == "[]", out


def test_parse_staged_bounds_lines_per_stage():
    from holofc.control import trajfile as tf
    text = open(DATA + "eight_builtin.csv").read()
    gen = tf.parse_staged(text, "eight", lines_per_stage=100)
    stages = 0
    while True:
        try:
            next(gen)
            stages += 1
        except StopIteration as stop:
            wp = stop.value
            break
    assert stages == text.count("\n") // 100
    assert np.array_equal(wp.p_W, tf.parse_csv(text).p_W)
