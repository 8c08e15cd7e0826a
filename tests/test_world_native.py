"""The emulated world's compiled calls (holofc/_world.c) against their Python forms:
SensorSuite's IMU codes and mocap pose (Sensors), the mocap encoder (mocap_encode) and
the boards' logic called by address (Boards) instead of through ctypes. The noise both
read is one NormalStream, itself held to the Generator's own draws."""

from __future__ import annotations

import copy
import dataclasses
import math
import pickle
import struct

import numpy as np
import pytest

from holofc import native as native_sel
from holofc.model.sensors import NormalStream
from holofc.params import Params
from holofc.protocol import mocap
from holofc.protocol.framing import Encoder, Link
from holofc.protocol.messages import Arm, Disarm, SpinCmd, Stop, TiltCmd
from holofc.sim.plant.plant import IDX, Plant
from holofc.sim.plant.sensors_sim import SensorSuite
from holofc.sim.world import emu_boards
from holofc.sim.world.emu_boards import RESET_WDRF, ImuBoard, UcBoard

nat = native_sel.native
needs_native = pytest.mark.skipif(nat is None, reason="holofc._native is not built")


def test_normal_stream_is_the_generators_own_sequence():
    """Blocks, out= arrays, sizes and scalars, across refills and a partial tail: the
    numbers a Generator gives one at a time, in order."""
    ref = np.random.default_rng(11)
    s = NormalStream(np.random.default_rng(11), n_block=37)
    got, want = [], []
    rng = np.random.default_rng(0)
    for _ in range(400):
        m = int(rng.integers(0, 9))
        kind = int(rng.integers(0, 3))
        if kind == 0:
            buf = np.empty(m)
            s.standard_normal(out=buf)
            got.extend(buf)
        elif kind == 1:
            got.extend(s.standard_normal(m))
        else:
            got.append(s.standard_normal())
            m = 1
        want.extend(ref.standard_normal(m))
        if rng.random() < 0.05:
            s.refill()   # an early refill (as the compiled path's) keeps the unread ones
    assert got == want
    with pytest.raises(ValueError, match="n_block"):
        NormalStream(ref, n_block=4)
    # an out the Generator would refuse is refused, and nothing is drawn
    at = int(s.at[0])
    with pytest.raises(ValueError, match="C-contiguous"):
        s.standard_normal(out=np.empty((4, 2))[:, 0])
    with pytest.raises(TypeError, match="float64"):
        s.standard_normal(out=np.empty(4, dtype=np.float32))
    assert int(s.at[0]) == at
    assert s.standard_normal() == ref.standard_normal()


def _suite(py: bool, **kw) -> SensorSuite:
    kw.setdefault("pot_offset_sigma_rad", 0.01)
    kw.setdefault("gyro_bias_initial_sigma_rad_s", 0.02)
    if py:
        with native_sel.python_paths():
            return SensorSuite(Params(), np.random.default_rng(3), **kw)
    return SensorSuite(Params(), np.random.default_rng(3), **kw)


def _random_state(plant: Plant, rng, k: int) -> None:
    y = plant.y
    y[:] = rng.normal(size=IDX.N)
    y[IDX.q] /= np.linalg.norm(y[IDX.q])
    y[IDX.wbar] *= 400.0
    y[IDX.omega] *= 3.0 if k % 5 else 9.0     # past the gyro's +-300 deg/s clip
    if k % 7 == 0:
        y[17] = 0.3                            # a stopped motor reads 0
    if k % 11 == 0:
        y[13] = 2.0                            # a pot past its code range
        y[19] = 1500.0                         # a spin past 255 codes


@needs_native
@pytest.mark.parametrize("kw", [{}, {"noise": False}])
def test_compiled_sensors_equal_their_definition(kw):
    """The same codes on 3000 random plant states (clipped gyros, saturated codes,
    stopped motors), the mocap pose to rounding (numpy's matmul sums in its own way),
    with a marker offset; and the two take turns on one stream without a difference."""
    py, c = _suite(True, **kw), _suite(False, **kw)
    assert py._Sensors is None and c._Sensors is not None
    plant = Plant(Params())
    plant.marker_offset_B = np.array([0.01, -0.02, 0.005])
    turns = _suite(False, **kw)
    rng = np.random.default_rng(1)
    worst = 0.0
    for k in range(3000):
        _random_state(plant, rng, k)
        want = py.imu_codes(plant)
        assert tuple(map(tuple, c.imu_codes(plant))) == tuple(map(tuple, want))
        f = turns.imu_codes_reference if k % 3 == 0 else turns.imu_codes
        assert tuple(map(tuple, f(plant))) == tuple(map(tuple, want))
        p0, q0 = py.mocap(plant)
        for s in (c, turns):
            p, q = s.mocap(plant)
            worst = max(worst, np.abs(np.subtract(p, p0)).max(), np.abs(np.subtract(q, q0)).max())
    assert worst < 1e-14
    # the gyro's filter and bias states are the same arrays, stepped alike: to the bit on
    # x86-64; on i386 CPython's x87 arithmetic rounds some of numpy's operations twice
    for a, b in ((py.gyro._y, c.gyro._y), (py.gyro._e, c.gyro._e),
                 (py.gyro.bias.bias, c.gyro.bias.bias)):
        np.testing.assert_allclose(a, b, rtol=1e-14, atol=0)
    assert c.normals.at[0] != len(c.normals.block) and py.gyro._started and c.gyro._started


@needs_native
def test_compiled_sensors_white_gyro_and_refusals():
    """A gyro without the output filter; a non-finite state raises the definition's
    ValueError after drawing the same numbers; a short block reads nothing."""
    py, c = _suite(True), _suite(False)
    for s in (py, c):
        s.gyro.bandwidth_hz = None
    plant = Plant(Params())
    rng = np.random.default_rng(5)
    for k in range(200):
        _random_state(plant, rng, k)
        assert tuple(map(tuple, c.imu_codes(plant))) == tuple(map(tuple, py.imu_codes(plant)))
    plant.y[14] = math.nan
    for s in (py, c):
        with pytest.raises(ValueError, match="alpha_rad = nan is not finite"):
            s.imu_codes(plant)
    plant.y[14] = 0.0
    assert tuple(map(tuple, c.imu_codes(plant))) == tuple(map(tuple, py.imu_codes(plant)))
    nrm = c.normals
    nrm.at[0] = len(nrm.block) - 3
    k = c._kernel
    g = c.gyro
    assert k.imu(plant.y, nrm.block, nrm.at, g._y, g._e, g.bias.bias, False) is None
    assert k.mocap(plant.y, nrm.block, nrm.at) is None
    assert nrm.at[0] == len(nrm.block) - 3
    nrm.at[0] = -1
    with pytest.raises(ValueError, match="outside its block"):
        k.mocap(plant.y, nrm.block, nrm.at)


@needs_native
def test_sensor_suite_copies_rebuild_their_kernel():
    c = _suite(False)
    plant = Plant(Params())
    c.imu_codes(plant)
    for copier in (copy.deepcopy, lambda o: pickle.loads(pickle.dumps(o))):
        clone = copier(c)
        assert clone._kernel is None
        assert clone.imu_codes(plant) == c.imu_codes(plant)


def _poses(n: int):
    rng = np.random.default_rng(2)
    for k in range(n):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        yield k * 977, int(rng.integers(-2**62, 2**62)), tuple(rng.normal(size=3) * 5), tuple(q)


@needs_native
def test_compiled_mocap_encode_equals_encode():
    for seq, t_ns, p, q in _poses(500):
        assert nat.mocap_encode(seq, t_ns, p, q, True) == mocap.encode(seq, t_ns, p, q)
        assert nat.mocap_encode(seq, t_ns, p, (2, 0, 0, 0), False) == mocap.encode(
            seq, t_ns, p, (2, 0, 0, 0), valid=False)
    assert nat.mocap_encode(2**32 - 1, -2**63, np.zeros(3), np.array([1.0, 0, 0, 0]),
                            True) == mocap.encode(2**32 - 1, -2**63, [0, 0, 0], [1, 0, 0, 0])
    # every payload encode refuses gives None (and encode says why)
    q1 = (1.0, 0.0, 0.0, 0.0)
    refused = [(-1, 0, (0, 0, 0), q1), (2**32, 0, (0, 0, 0), q1), (0, 2**63, (0, 0, 0), q1),
               (0, 0, (0, 0), q1), (0, 0, (0, 0, 0), (1, 0, 0)), (0, 0, (math.nan, 0, 0), q1),
               (0, 0, (0, 0, 0), (1.0, 0, 0, math.inf)), (0, 0, (1e39, 0, 0), q1),
               (0, 0, (0, 0, 0), (1.0011, 0, 0, 0)), (1.0, 0, (0, 0, 0), q1)]
    for seq, t_ns, p, q in refused:
        assert nat.mocap_encode(seq, t_ns, p, q, True) is None
        with pytest.raises((ValueError, struct.error)):
            mocap.encode(seq, t_ns, p, q)
    assert nat.mocap_encode(0, 0, (0, 0, 0), (1.0009, 0, 0, 0), True) == mocap.encode(
        0, 0, (0, 0, 0), (1.0009, 0, 0, 0))


def _ctypes_twin(board):
    """The same board through ctypes (emu_boards' path without the compiled module)."""
    twin = copy.deepcopy(board)
    twin._b = None
    return twin


@needs_native
def test_compiled_uc_board_equals_its_ctypes_path():
    """Commands, garbage, a long burst (more than one uc_py_step call), timeouts and
    resets of the window: the same outputs, state and decoder counters each step."""
    uc = UcBoard(now_ms=-3, cmd_timeout_ms=100)
    assert uc._b is not None
    twin = _ctypes_twin(uc)
    h = Encoder(Link.HOST_TO_UC)
    rng = np.random.default_rng(4)
    msgs = [Arm(), SpinCmd((100, 101, 102, 103)), TiltCmd((1, 512, 1000, 3)), Stop(), Disarm()]
    attrs = ("state", "reset_cause", "timeouts", "last_rx_seq", "state_changes", "tx_frames",
             "last_cmd_ms", "i2c_errors", "spin_code", "tilt_code")
    for t in range(0, 3000, 2):
        r = rng.random()
        rx = b""
        if (t // 250) % 3 == 2:
            pass                  # 250 ms of silence: the board's command timeout
        elif r < 0.5:
            rx = b"".join(h.encode(msgs[int(rng.integers(0, 5))])
                          for _ in range(int(rng.integers(1, 4))))
        elif r < 0.55:
            rx = rng.bytes(int(rng.integers(1, 300)))
        elif r < 0.56:
            rx = b"".join(h.encode(SpinCmd((7, 7, 7, 7))) for _ in range(400))  # ~5 kB
        a, b = uc.step(t, rx), twin.step(t, bytearray(rx))
        assert (a.write_motors, a.motor_code, a.tilt_changed, a.tilt_code, a.tx) == (
            b.write_motors, b.motor_code, b.tilt_changed, b.tilt_code, b.tx)
        for name in attrs:
            assert getattr(uc, name) == getattr(twin, name), name
        assert dataclasses.astuple(uc.decoder.counters) == dataclasses.astuple(
            twin.decoder.counters)
        assert (uc.decoder.last_seq, uc.decoder.pending) == (
            twin.decoder.last_seq, twin.decoder.pending)
    assert uc.timeouts > 0 and uc.decoder.counters.crc_errors + uc.decoder.counters.resyncs > 0


@needs_native
def test_compiled_imu_board_equals_its_ctypes_path():
    imu = ImuBoard(RESET_WDRF, 5)
    twin = _ctypes_twin(imu)
    rng = np.random.default_rng(6)
    for t in range(5, 2000):
        due = imu.tick_due(t)
        assert due == twin.tick_due(t)
        if due:
            codes = (list(rng.integers(0, 1024, 4)), tuple(rng.integers(0, 256, 4)),
                     [int(v) for v in rng.integers(0, 1024, 3)])
            assert imu.frames(t, *codes) == twin.frames(t, *codes)
    assert imu.frames_sent == twin.frames_sent > 400 and imu.late_ticks == twin.late_ticks
    for bad, msg in ((([0] * 3, [0] * 4, [0] * 3)), "alpha_code has 3 codes, expected 4"), \
                    ((([0] * 4, [0, 256, 0, 0], [0] * 3)), r"spin_code\[1\] = 256 out of range"):
        for board in (imu, twin):
            with pytest.raises(ValueError, match=msg):
                board.frames(2000, *bad)


@needs_native
def test_boards_refuse_a_state_of_the_wrong_size():
    b = emu_boards._boards()
    with pytest.raises(ValueError, match="state buffer"):
        b.uc_view(bytearray(4))
    with pytest.raises(BufferError):
        b.imu_tick_due(b"read-only", 0)
    with pytest.raises(ValueError, match="NULL"):
        type(b)(0, 1, 1, 1, 1, 1, 1)
    with pytest.raises(TypeError, match="takes 3 arguments"):
        b.uc_step(bytearray(4096), 0)
    # the sensors' kernel refuses a state layout that would read past the plant's 25
    with pytest.raises(ValueError, match="state index"):
        nat.Sensors(64, (0, 6, 10, 13, 22), [0] * 4, [0] * 4, [0] * 4, (True, 0, 0, 0, 0),
                    [0] * 3, (0, 0), [0] * 3, (1, 0, 1, 1, 0, 1, 0))


def test_plant_step_says_whether_its_state_stayed_finite():
    """What the emulated world's divergence check reads, compiled and reference alike."""
    plants = [Plant(Params())]
    with native_sel.python_paths():
        plants.append(Plant(Params()))
    for plant in plants:
        plant.set_state([0, 0, 1], [0, 0, 0], np.eye(3), [0, 0, 0], np.zeros(4),
                        np.array([1, -1, 1, -1]) * 450.0)
        assert plant.step(0.002, 2) is True
        plant.y[11] = math.inf
        with np.errstate(invalid="ignore", over="ignore"):   # the numpy model's inf - inf
            assert plant.step(0.002, 2) is False


def _realistic_plant() -> Plant:
    from holofc.model.actuators import MotorLoop, ServoDynamics

    p = Params()
    a = p.actuators
    servo = ServoDynamics.from_tf(a.servo_num, a.servo_den, rate_max_rad_s=a.tilt_rate_max_rad_s,
                                  alpha_min_rad=a.tilt_min_rad, alpha_max_rad=a.tilt_max_rad)
    motor = MotorLoop(a.motor_tau_s, p.propeller.wbar_max_rad_s, p.propeller.spin_sign)
    return Plant(p, realistic=True, servo=servo, motor=motor)


@needs_native
def test_compiled_servo_input_equals_its_definition():
    """Plant.set_servo_input (Body.servo_input) against set_servo_input_reference on
    random states and commands: rate-limited steps, tilts at the end stops, equal
    inputs (nothing changes)."""
    plant = _realistic_plant()
    ref = copy.deepcopy(plant)
    assert plant._native is not None
    rng = np.random.default_rng(8)
    lo, hi = plant.servo.alpha_min_rad, plant.servo.alpha_max_rad
    for k in range(2000):
        y = rng.normal(size=IDX.N)
        y[IDX.q] /= np.linalg.norm(y[IDX.q])
        y[IDX.alpha] = rng.uniform(lo - 0.1, hi + 0.1, 4)
        if k % 4 == 0:
            y[13] = hi                      # at an end stop
        u_old = rng.uniform(lo, hi, 4)
        u = u_old.copy() if k % 9 == 0 else u_old + rng.normal(size=4) * (3.0 if k % 3 else 0.02)
        for pl in (plant, ref):
            pl.y[:] = y
            pl.servo_u[:] = u_old
        plant.set_servo_input(u.tolist())
        ref.set_servo_input_reference(u)
        assert np.array_equal(plant.servo_u, ref.servo_u)
        np.testing.assert_allclose(plant.y, ref.y, rtol=0, atol=1e-15)


@needs_native
def test_compiled_truth_errors_equal_their_definition():
    """The lockstep truth monitor's errors (attitude angle, |e_P|, e_R), compiled and
    defined, on random states and references: an attitude equal to the reference's
    (angle 0) and half a turn from it (pi) among them."""
    from holofc.model.so3 import quat_to_R
    from holofc.sim.lockstep import truth_errors_py

    rng = np.random.default_rng(9)
    for k in range(3000):
        y = rng.normal(size=IDX.N)
        y[IDX.q] /= np.linalg.norm(y[IDX.q])
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        R_WD = quat_to_R(q if k % 10 else y[IDX.q])   # identical attitude: angle 0
        if k % 17 == 0:
            R_WD = quat_to_R(np.array([0.0, *y[7:10]]) / np.linalg.norm(y[7:10])) @ \
                quat_to_R(y[IDX.q])                     # a half turn: angle pi
        p_W = rng.normal(size=3)
        # the same operations in the same order: the same floats on x86-64 (SSE2 on both
        # sides); i386's CPython rounds some of them twice (x87), the last bit apart
        # (the angle compared by its cosine: near 0, acos turns an ulp into 1e-8 rad)
        got, want = nat.truth_errors(y, R_WD, p_W), truth_errors_py(y, R_WD, p_W)
        assert math.cos(got[0]) == pytest.approx(math.cos(want[0]), rel=0, abs=1e-15)
        np.testing.assert_allclose(got[1:], want[1:], rtol=1e-14, atol=1e-15)
