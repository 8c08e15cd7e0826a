"""The Smith predictor's ZOH terms without scipy (holofc.control.servo.expm), held to
scipy.linalg.expm on the servo models the daemon builds, and `holofc run`'s process
loading no scipy for them (issue 22: lighter imports in the daemon)."""

import subprocess
import sys

import numpy as np
import pytest
from scipy.linalg import expm as scipy_expm

from holofc.control import servo


def _m(a1, a0, b1, b0):
    m = np.zeros((3, 3))
    m[0, 0], m[0, 1], m[0, 2] = -a1, 1.0, b1
    m[1, 0], m[1, 2] = -a0, b0
    return m


def _rel_err(a):
    want = scipy_expm(a)
    return float(np.abs(servo.expm(a) - want).max() / max(1.0, np.abs(want).max()))


G_EST = (servo.G_EST_A1, servo.G_EST_A0, servo.G_EST_B1, servo.G_EST_B0)


@pytest.mark.parametrize("t_s", [0.002, 0.002 - 0.0, 0.0002, 0.001, 0.0018, 1e-9])
def test_zoh_terms_match_scipy_on_g_est(t_s):
    # the predictor's steps: dt, dt - frac, frac (delay 18 ms: frac 0), the 10 substeps
    assert _rel_err(_m(*G_EST) * t_s) < 1e-12


@pytest.mark.parametrize("k", [0.25, 0.5, 0.8, 1.0, 1.3, 2.0, 4.0])
def test_zoh_terms_match_scipy_on_servo_adapt_scalings(k):
    # servo_adapt's regressor models: G_est with its time scaled by k (a1 k, a0 k^2, ...)
    a1, a0, b1, b0 = G_EST
    for dt in (0.002, 0.0182, 0.05):
        assert _rel_err(_m(a1 * k, a0 * k * k, b1 * k, b0 * k * k) * dt) < 1e-12, (k, dt)


def test_expm_every_pade_degree_and_squaring_against_scipy():
    # 1-norms from 1e-3 to 40: degrees 3, 5, 7, 9 and 13 with up to 3 squarings
    rng = np.random.default_rng(22)
    for scale in (1e-3, 0.01, 0.2, 0.9, 2.0, 5.0, 40.0):
        for _ in range(5):
            a = rng.normal(size=(3, 3))
            a *= scale / np.abs(a).sum(axis=0).max()
            assert _rel_err(a) < 1e-12 * max(1.0, scale), scale
    assert np.array_equal(servo.expm(np.zeros((3, 3))), np.eye(3))


def test_expm_refuses_bad_input():
    with pytest.raises(ValueError, match="square"):
        servo.expm(np.zeros((2, 3)))
    with pytest.raises(ValueError, match="NaN"):
        servo.expm(np.full((2, 2), np.nan))


def test_smith_predictor_terms_match_scipy_zoh():
    # the predictor's discretised model against scipy's own ZOH (cont2discrete), per term
    from scipy.signal import cont2discrete

    sp = servo.SmithPredictor(4, dt_s=0.002, delay_s=0.0185)
    a1, a0, b1, b0 = G_EST
    a = np.array([[-a1, 1.0], [-a0, 0.0]])
    b = np.array([[b1], [b0]])
    c, d = np.eye(2), np.zeros((2, 1))
    for t_s, phi_got, gam_got in ((0.002, sp._phi, sp._gam), (0.0002, sp._phi_sub, sp._gam_sub)):
        phi, gam, *_ = cont2discrete((a, b, c, d), t_s, method="zoh")
        assert np.allclose(np.ravel(phi_got), phi.ravel(), rtol=0, atol=1e-12)
        assert np.allclose(gam_got, gam.ravel(), rtol=0, atol=1e-12)
    assert sp.delay_frac_s == pytest.approx(0.0005)


def test_the_daemon_process_loads_no_scipy():
    # the daemon as `holofc run` builds it (holofc.daemon.cli -> loop.Daemon), its warm-up
    # included (the tick's, the telemetry's and the row's first calls)
    code = (
        "import sys\n"
        "from holofc.daemon import cli\n"
        "from holofc.daemon.config import config_from_dict\n"
        "from holofc.params import load_params\n"
        "from holofc.daemon.loop import Daemon\n"
        "cfg = config_from_dict({'serial': {'imu': {'path': '/nonexistent/imu'},\n"
        "                                   'uc': {'path': '/nonexistent/uc'}}})\n"
        "Daemon(cfg, load_params(None))._warm_up()\n"
        "print(sorted(m for m in sys.modules if m.split('.')[0] in\n"
        "             ('scipy', 'matplotlib', 'pandas')))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True).stdout.strip().splitlines()[-1]
    assert out == "[]", out
