"""SI <-> code conversions: round trips within half an LSB, saturation, signs, scalar == array."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from holofc.protocol import scales as sc
from holofc.protocol.messages import ImuData

QUANT = [  # (to_code, to_si, lsb, code_max, si_min, si_max)
    (sc.alpha_rad_to_code, sc.alpha_code_to_rad, math.pi / 1023, 1023, -math.pi / 2,
     math.pi / 2),
    (sc.spin_rad_s_to_code, sc.spin_code_to_rad_s, 4.0, 255, 0.0, 1020.0),
    (sc.gyro_rad_s_to_code, sc.gyro_code_to_rad_s, sc.GYRO_LSB_RAD_S, 1023,
     -512 * sc.GYRO_LSB_RAD_S, 511 * sc.GYRO_LSB_RAD_S),
]
IDS = ["alpha", "spin", "gyro"]


def test_constants_match_the_docs():
    assert sc.ALPHA_LSB_RAD == pytest.approx(3.0710e-3, abs=1e-7)
    assert math.degrees(sc.GYRO_LSB_RAD_S) == pytest.approx(0.81380, abs=1e-5)
    assert sc.GYRO_LSB_RAD_S == pytest.approx(0.0142035, abs=1e-7)
    assert sc.alpha_code_to_rad(0) == pytest.approx(-math.pi / 2)
    assert sc.alpha_code_to_rad(1023) == pytest.approx(math.pi / 2)
    assert sc.spin_code_to_rad_s(255) == 1020.0
    assert sc.gyro_code_to_rad_s(512) == 0.0


@pytest.mark.parametrize("to_code, to_si, lsb, code_max, lo, hi", QUANT, ids=IDS)
def test_every_code_round_trips(to_code, to_si, lsb, code_max, lo, hi):
    codes = np.arange(code_max + 1)
    si = to_si(codes)
    back, sat = to_code(si)
    np.testing.assert_array_equal(back, codes)
    assert not sat.any()
    assert si[0] == pytest.approx(lo) and si[-1] == pytest.approx(hi)
    for c in (0, 1, code_max // 2, code_max):  # scalar path too
        assert to_code(to_si(c)) == (c, False)


@pytest.mark.parametrize("to_code, to_si, lsb, code_max, lo, hi", QUANT, ids=IDS)
def test_si_round_trip_within_half_lsb(to_code, to_si, lsb, code_max, lo, hi):
    x = np.random.default_rng(7).uniform(lo - 0.49 * lsb, hi + 0.49 * lsb, 20_000)
    codes, sat = to_code(x)
    assert not sat.any()
    assert np.max(np.abs(to_si(codes) - x)) <= 0.5 * lsb * (1 + 1e-9)


@pytest.mark.parametrize("to_code, to_si, lsb, code_max, lo, hi", QUANT, ids=IDS)
def test_saturation_is_reported(to_code, to_si, lsb, code_max, lo, hi):
    assert to_code(hi + 0.6 * lsb) == (code_max, True)
    assert to_code(hi + 1e6) == (code_max, True)
    assert to_code(hi + 0.4 * lsb) == (code_max, False)
    codes, sat = to_code(np.array([hi + 10 * lsb, (lo + hi) / 2, hi]))
    assert codes[0] == code_max and list(sat) == [True, False, False]
    if lo < 0:  # signed quantities also saturate at the bottom
        assert to_code(lo - 0.6 * lsb) == (0, True)
        assert to_code(lo - 0.4 * lsb) == (0, False)


@settings(max_examples=200, derandomize=True)
@given(st.floats(-2000, 2000, allow_nan=False))
def test_scalar_and_array_paths_agree(x):
    for to_code, *_ in QUANT:
        c, s = to_code(x)
        ca, sa = to_code(np.array([x]))
        assert (c, s) == (int(ca[0]), bool(sa[0]))
        assert type(c) is int and type(s) is bool


def test_rounding_is_half_up():
    # Exactly half way between codes rounds up, in Python and in C: floor(x + 0.5).
    assert sc.spin_rad_s_to_code(2.0) == (1, False)
    assert sc.spin_rad_s_to_code(6.0) == (2, False)
    assert sc.alpha_rad_to_code(0.0) == (512, False)  # alpha 0 lies between 511 and 512
    assert sc.gyro_rad_s_to_code(-0.5 * sc.GYRO_LSB_RAD_S)[0] == 512


def test_sign_conventions():
    assert sc.alpha_rad_to_code(0.1)[0] > 512 > sc.alpha_rad_to_code(-0.1)[0]
    assert sc.alpha_code_to_rad(600) > 0 > sc.alpha_code_to_rad(400)
    assert sc.gyro_rad_s_to_code(0.5)[0] > 512 > sc.gyro_rad_s_to_code(-0.5)[0]
    assert sc.gyro_code_to_rad_s(513) > 0 > sc.gyro_code_to_rad_s(511)
    # Spin: magnitude only; the motor's direction is fixed by wiring.
    assert sc.spin_rad_s_to_code(-400.0) == sc.spin_rad_s_to_code(400.0) == (100, False)
    assert sc.spin_code_to_rad_s(100) == 400.0


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
def test_non_finite_refused(bad):
    for to_code, *_ in QUANT:
        with pytest.raises(ValueError, match="not finite|non-finite"):
            to_code(bad)
        with pytest.raises(ValueError, match="non-finite"):
            to_code(np.array([0.0, bad]))


def test_codes_out_of_range_refused():
    with pytest.raises(ValueError, match=r"alpha_code = 1024 out of range 0\.\.1023"):
        sc.alpha_code_to_rad(1024)
    with pytest.raises(ValueError, match="spin_code"):
        sc.spin_code_to_rad_s(np.array([0, 256]))
    with pytest.raises(ValueError, match="integer codes"):
        sc.gyro_code_to_rad_s(np.array([1.5]))


def test_command_helpers_report_saturation():
    msg, sat = sc.spin_cmd_from_rad_s([400.0, -400.0, 2000.0, 0.0])
    assert msg.spin_code == (100, 100, 255, 0) and sat == (False, False, True, False)
    msg, sat = sc.tilt_cmd_from_rad([0.0, 1.0, -3.0, math.pi / 2])
    assert msg.alpha_code[2] == 0 and sat == (False, False, True, False)
    with pytest.raises(ValueError, match="expected 4"):
        sc.tilt_cmd_from_rad([0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="not finite"):
        sc.spin_cmd_from_rad_s([0.0, math.nan, 0.0, 0.0])


_EDGES = [0.0, -0.0, 1.999999, 2.0, 2.0000001, 1019.9, 1020.0, 1022.0, 1e9, -1e9,
          math.pi / 2, -math.pi / 2, 1.5707, 1.58, -1.58, 0.5 * math.pi / 1023]


@settings(max_examples=300, deadline=None)
@given(st.lists(st.one_of(st.floats(-1200.0, 1200.0), st.floats(-2.0, 2.0),
                          st.sampled_from(_EDGES)), min_size=4, max_size=4))
def test_command_payload_fast_paths_match_the_messages(values):
    """The daemon's per-tick payloads are the bytes of the message path, saturation too."""
    msg, sat = sc.spin_cmd_from_rad_s(values)
    assert sc.spin_cmd_payload(values) == (msg.encode_payload(), any(sat))
    msg, sat = sc.tilt_cmd_from_rad(values)
    assert sc.tilt_cmd_payload(values) == (msg.encode_payload(), any(sat))


def test_command_payload_fast_paths_at_every_half_code():
    for k in range(1024):  # x exactly on (or next to) the rounding boundary of code k
        for x in ((k - 0.5 - 511.5) * sc.ALPHA_LSB_RAD, (k - 511.5) * sc.ALPHA_LSB_RAD):
            a = [x, -x, 0.0, x]
            assert sc.tilt_cmd_payload(a)[0] == sc.tilt_cmd_from_rad(a)[0].encode_payload()
    for k in range(260):
        w = [(k - 0.5) * 4.0, (k + 0.5) * 4.0, -k * 4.0, k * 4.0 - 1e-9]
        assert sc.spin_cmd_payload(w)[0] == sc.spin_cmd_from_rad_s(w)[0].encode_payload()
    for f in (sc.spin_cmd_payload, sc.tilt_cmd_payload):
        with pytest.raises(ValueError, match="not finite"):
            f([0.0, math.nan, 0.0, 0.0])
        with pytest.raises(ValueError, match="not finite"):
            f([0.0, 0.0, 0.0, -math.inf])
        with pytest.raises(ValueError):
            f([0.0, 0.0, 0.0])


def test_imu_data_si_round_trip():
    alpha = [-1.5, -0.2, 0.3, 1.5]
    wbar = [100.0, 300.0, 500.0, 1019.0]
    omega = [-3.0, 0.01, 6.0]
    msg, sat = sc.imu_data_from_si(alpha, wbar, omega)
    assert isinstance(msg, ImuData) and not any(sat) and len(sat) == 11
    a, w, o = sc.imu_data_to_si(msg)
    np.testing.assert_allclose(a, alpha, atol=sc.ALPHA_LSB_RAD / 2)
    np.testing.assert_allclose(w, wbar, atol=sc.SPIN_LSB_RAD_S / 2)
    np.testing.assert_allclose(o, omega, atol=sc.GYRO_LSB_RAD_S / 2)
    _, sat = sc.imu_data_from_si(alpha, wbar, [0.0, 0.0, 10.0])
    assert sat == (False,) * 10 + (True,)
