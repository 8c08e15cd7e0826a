"""Pose estimator: bad mocap samples are rejected and counted, never used."""

import math

import numpy as np
import pytest

from holofc.control.estimator import PoseEstimator
from holofc.control.tracking import ControllerInput
from holofc.model.so3 import R_to_quat, exp_so3

Q0 = (1.0, 0.0, 0.0, 0.0)


def feed_line(est, v=(0.3, -0.2, 0.1), n=200, rate=200.0):
    for k in range(n):
        t = k / rate
        assert est.on_mocap(t, np.array(v) * t, Q0)
    return n / rate


def test_velocity_by_filtered_differentiation_converges():
    est = PoseEstimator()
    t_end = feed_line(est)
    x = ControllerInput()
    est.fill(t_end, x)
    np.testing.assert_allclose(x.v_W, (0.3, -0.2, 0.1), atol=1e-6)
    # extrapolated between samples with the estimated velocity
    np.testing.assert_allclose(x.p_W, np.array((0.3, -0.2, 0.1)) * (t_end + 1 / 200 - 1 / 200),
                               atol=1e-4)


@pytest.mark.parametrize("p,q,counter", [
    ((math.nan, 0.0, 0.0), Q0, "rejected_nonfinite"),
    ((0.0, 0.0, 0.0), (math.inf, 0, 0, 0), "rejected_nonfinite"),
    ((0.0, 0.0, 0.0), (3.0, 0.0, 0.0, 0.0), "rejected_invalid"),
    ((2.0, 0.0, 0.0), Q0, "rejected_jump"),
])
def test_bad_samples_are_rejected_and_change_nothing(p, q, counter):
    est = PoseEstimator()
    t = feed_line(est, n=50)
    before = (est.p_W.copy(), est.v_W.copy(), est.R_WB.copy(), est.t_mocap_s)
    assert not est.on_mocap(t, p, q)
    assert getattr(est.counters, counter) == 1
    np.testing.assert_array_equal(est.p_W, before[0])
    np.testing.assert_array_equal(est.v_W, before[1])
    assert est.t_mocap_s == before[3]


def test_out_of_order_and_duplicate_timestamps_are_rejected():
    est = PoseEstimator()
    feed_line(est, n=10)
    last = 9 / 200.0
    p_last = np.array((0.3, -0.2, 0.1)) * last   # (all zero would be the zero screen's)
    assert not est.on_mocap(last, p_last, Q0)              # the last one again
    assert not est.on_mocap(last - 0.5, p_last, Q0)        # older
    assert est.counters.rejected_out_of_order == 2
    assert not est.on_mocap(last + 0.005, p_last, Q0, valid=False)   # tracking lost
    assert est.counters.rejected_invalid == 1
    assert est.counters.accepted == 10


def test_zero_pose_is_screened_on_both_paths_once_a_real_pose_was_taken():
    # an occluded body's bridge sends (0, 0, 0) and the identity: refused after a real
    # pose, on the compiled take path as on the readable one (_seen_real on both)
    est = PoseEstimator()
    t = feed_line(est, n=20)
    assert not est.on_mocap(t, (0.0, 0.0, 0.0), Q0)
    assert est.counters.rejected_zero == 1
    # not the identity: no zero pose, the norm decides (rejected_invalid)
    assert not est.on_mocap(t + 0.005, (0.0, 0.0, 0.0), (3.0, 0.0, 0.0, 0.0))
    assert est.counters.rejected_zero == 1 and est.counters.rejected_invalid == 1


def test_attitude_jump_is_rejected_and_gyro_propagates_between_samples():
    est = PoseEstimator()
    est.seed(0.0, (0, 0, 0), (0, 0, 0), np.eye(3))
    assert not est.on_mocap(0.005, (0, 0, 0), R_to_quat(exp_so3([1.0, 0, 0])))
    assert est.counters.rejected_jump == 1
    est.on_gyro(0.0, (0.0, 0.0, 0.5))
    x = ControllerInput()
    est.fill(0.004, x)
    np.testing.assert_allclose(x.R_WB, exp_so3([0, 0, 0.5 * 0.004]), atol=1e-12)


def test_float_paths_match_an_independent_scipy_computation():
    """The per-tick float arithmetic (quaternion -> R, the attitude-jump angle, the
    filtered velocity, exp([omega dt]x) propagation) against scipy's Rotation and
    lfilter on the same samples."""
    from scipy.signal import butter, lfilter
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(7)
    rate, fc = 200.0, 15.0
    est = PoseEstimator(rate, fc)
    n = 400
    t = np.arange(n) / rate
    p = np.stack([0.4 * np.sin(1.3 * t), 0.3 * np.cos(0.7 * t), 1.0 + 0.1 * t], axis=1)
    p += rng.normal(0.0, 1e-4, p.shape)
    rotvec = np.stack([0.2 * np.sin(t), 0.1 * np.cos(2 * t), 0.5 * t], axis=1)
    rots = Rotation.from_rotvec(rotvec)
    q_xyzw = rots.as_quat() * 1.01  # not unit: the estimator normalizes
    x = ControllerInput()
    omega = np.array([0.3, -0.2, 0.5])
    est.on_gyro(0.0, omega)
    for k in range(n):
        assert est.on_mocap(t[k], p[k], np.r_[q_xyzw[k, 3], q_xyzw[k, :3]])
    np.testing.assert_allclose(est.R_WB, rots[-1].as_matrix(), atol=1e-14)
    b, a = butter(2, fc, fs=rate)
    v_ref = lfilter(b, a, np.diff(p, axis=0) * rate, axis=0)[-1]
    # the filter starts at rest on 0 (first difference after the second pose)
    np.testing.assert_allclose(est.v_W, v_ref, rtol=1e-9, atol=1e-12)
    dt = 0.0037
    est.fill(t[-1] + dt, x)
    R_ref = rots[-1].as_matrix() @ Rotation.from_rotvec(omega * dt).as_matrix()
    np.testing.assert_allclose(x.R_WB, R_ref, atol=1e-14)
    np.testing.assert_allclose(x.p_W, p[-1] + v_ref * dt, rtol=1e-9, atol=1e-12)
    np.testing.assert_array_equal(x.omega_B, omega)


def test_a_pose_captured_before_a_seed_but_after_the_last_pose_is_taken():
    # dead reckoning seeds the estimate at each tick's time; a pose that comes late is
    # still newer than the last pose taken: predicted back to from the seed, gated, taken
    v = np.array((0.3, -0.2, 0.1))
    est = PoseEstimator()
    last = feed_line(est, v=v, n=50) - 1 / 200.0
    t_seed = last + 0.030                      # a 30 ms gap bridged by seeds
    est.seed(t_seed, v * t_seed, v, np.eye(3))
    t_pose = last + 0.020                      # captured 10 ms before the seed
    assert est.on_mocap(t_pose, v * t_pose, Q0)
    assert est.counters.rejected_out_of_order == 0 and est.counters.after_gap == 1  # > 12.5 ms
    assert est.t_mocap_s == t_pose             # the estimate is anchored on the pose again
    x = ControllerInput()
    est.fill(t_seed, x)
    np.testing.assert_allclose(x.p_W, v * t_seed, atol=1e-9)
    # a pose off the seed's prediction by more than the gate is still refused, and the
    # last pose again is out of order
    assert not est.on_mocap(t_pose + 0.005, v * (t_pose + 0.005) + (0.5, 0, 0), Q0)
    assert not est.on_mocap(t_pose, v * t_pose, Q0)
    assert est.counters.rejected_out_of_order == 1
