"""tools/servo_study.py: the paper's servo-rate study (Fig. 19) for both controllers.

Small and deterministic (two rates, one seed, 3 s of the eight per run); the full study
(46.5 s eights, five rates, seeds 0-2) is the command in docs/results.md.
"""

import importlib.util
import math
import sys
from pathlib import Path

import pytest


def _tool():
    path = Path(__file__).resolve().parents[1] / "tools" / "servo_study.py"
    spec = importlib.util.spec_from_file_location("servo_study", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules["servo_study"] = mod   # its dataclass looks its module up there
    spec.loader.exec_module(mod)
    return mod


def test_delay_is_one_pwm_frame():
    """T(f) = 18 ms at 55 Hz, one frame: 1/f within 1.5 % (18 ms against 18.2 ms) at
    every rate (an independent reading of the paper's 'correspondingly decreasing
    delays')."""
    st = _tool()
    assert st.delay_for_rate(55.0) == pytest.approx(0.018)
    for f in (70.0, 100.0, 250.0, 500.0):
        assert st.delay_for_rate(f) == pytest.approx(1.0 / f, rel=0.015)
    with pytest.raises(ValueError):
        st.delay_for_rate(0.0)


def test_study_flies_both_controllers_at_the_rates_asked(tmp_path):
    st = _tool()
    res = st.study(rates=(55.0, 500.0), controllers=("paper", "holofc"), seeds=(0,),
                   duration_s=3.0)
    assert len(res["runs"]) == 4
    for r in res["runs"]:
        # the flight flew the rate and delay of its row (servo and predictor read them)
        assert r["flown_rate_hz"] == r["rate_hz"]
        assert r["flown_delay_s"] == pytest.approx(st.delay_for_rate(r["rate_hz"]))
        assert r["stable"], r
        assert r["duration_s"] == pytest.approx(3.0)
        # paper-sim's floor: millimetres (Fig. 19's 500 Hz point is 3 mm)
        assert 0.0005 < r["mean_m"] < 0.01 and r["max_m"] >= r["mean_m"]
    by = {(r["controller"], r["rate_hz"]): r for r in res["runs"]}
    # the two controllers are different laws: their runs differ
    assert by["paper", 55.0]["mean_m"] != by["holofc", 55.0]["mean_m"]
    for c in ("paper", "holofc"):
        assert res["ratio_lo_hi"][c] == pytest.approx(
            by[c, 55.0]["mean_m"] / by[c, 500.0]["mean_m"])
        assert math.isfinite(res["ratio_lo_hi"][c])
    txt = st.table(res)
    assert "| 55 Hz | 18.00 ms | 4.2 cm |" in txt and "| 500 Hz | 1.98 ms | 0.3 cm |" in txt
    png = st.figure(res, tmp_path / "s.png")
    assert png.stat().st_size > 1000


def test_cli_refuses_bad_input(capsys):
    st = _tool()
    for argv in (["--rates", "0,55"], ["--controllers", "pid"], ["--seeds", "x"],
                 ["--duration", "-1"]):
        with pytest.raises(SystemExit) as e:
            st.main(argv)
        assert e.value.code == 2
    assert "error" in capsys.readouterr().err
