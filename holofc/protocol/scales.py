"""SI <-> wire codes (docs/protocol.md, "Scales"). SI at the edge of the codec.

Every function takes a Python scalar (fast path through ``math``) or
anything array-like (numpy path, same shape out). SI -> code rounds half up,
``floor(x + 0.5)``, the same in Python and C, then saturates to the code range;
it returns ``(code, saturated)`` so that a clipped command is never silent.
``saturated`` is True exactly where the unclipped code fell outside the range,
i.e. where the round trip error may exceed half an LSB. Non-finite input raises
ValueError: a NaN must not become a motor command. Code -> SI refuses codes
outside the range.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

from .messages import ImuData, SpinCmd, TiltCmd

# Tilt angle alpha_i: 10 bit, alpha = (code - 511.5) * pi/1023, -pi/2 .. +pi/2.
ALPHA_CODE_MAX = 1023
ALPHA_LSB_RAD = math.pi / 1023  # 3.0710 mrad
ALPHA_CODE_OFFSET = 511.5
# Spin speed magnitude |wbar_i|: 8 bit, 4 rad/s per code, 0 .. 1020 rad/s.
SPIN_CODE_MAX = 255
SPIN_LSB_RAD_S = 4.0
# Body rate omega_B: ADXRS610 (6 mV/(deg/s)) on a 10-bit ADC, 5 V reference, zero at 512.
GYRO_CODE_MAX = 1023
GYRO_CODE_ZERO = 512
GYRO_LSB_RAD_S = (5.0 / 1024.0) / 0.006 * math.pi / 180.0  # 0.81380 deg/s = 0.0142035 rad/s

_SCALAR = (int, float)


def _check_finite_scalar(x: float, name: str) -> None:
    if not math.isfinite(x):
        raise ValueError(f"{name} = {x!r} is not finite")


def _check_finite_array(x: np.ndarray, name: str) -> None:
    if not np.all(np.isfinite(x)):
        raise ValueError(f"{name} contains non-finite values")


def _quantize(x: Any, scale: float, offset: float, code_max: int, name: str) -> tuple[Any, Any]:
    """code = floor(x * scale + offset + 0.5), saturated to 0..code_max."""
    if isinstance(x, _SCALAR):
        _check_finite_scalar(x, name)
        code = math.floor(x * scale + offset + 0.5)
        if code < 0:
            return 0, True
        if code > code_max:
            return code_max, True
        return code, False
    arr = np.asarray(x, dtype=np.float64)
    _check_finite_array(arr, name)
    raw = np.floor(arr * scale + (offset + 0.5))
    saturated = (raw < 0) | (raw > code_max)
    return np.clip(raw, 0, code_max).astype(np.int64), saturated


def _dequantize(code: Any, lsb: float, offset: float, code_max: int, name: str) -> Any:
    """x = (code - offset) * lsb; refuses codes outside 0..code_max."""
    if isinstance(code, int):
        if code < 0 or code > code_max:
            raise ValueError(f"{name} = {code} out of range 0..{code_max}")
        return (code - offset) * lsb
    arr = np.asarray(code)
    if arr.dtype.kind not in "iu":
        raise ValueError(f"{name} must hold integer codes, got dtype {arr.dtype}")
    if arr.size and (arr.min() < 0 or arr.max() > code_max):
        raise ValueError(f"{name} has codes out of range 0..{code_max}")
    return (arr - offset) * lsb


def alpha_rad_to_code(alpha_rad: Any) -> tuple[Any, Any]:
    """Tilt angle [rad] -> (10-bit code, saturated). Positive about X_Pi (paper Fig. 3)."""
    return _quantize(alpha_rad, 1.0 / ALPHA_LSB_RAD, ALPHA_CODE_OFFSET, ALPHA_CODE_MAX,
                     "alpha_rad")


def alpha_code_to_rad(code: Any) -> Any:
    """10-bit code -> tilt angle [rad], (code - 511.5) * pi/1023."""
    return _dequantize(code, ALPHA_LSB_RAD, ALPHA_CODE_OFFSET, ALPHA_CODE_MAX, "alpha_code")


def spin_rad_s_to_code(wbar_rad_s: Any) -> tuple[Any, Any]:
    """Spin speed [rad/s] -> (8-bit code of its magnitude, saturated).

    The sign is dropped: each motor's direction is fixed by its wiring and is not sent.
    """
    if isinstance(wbar_rad_s, _SCALAR):
        return _quantize(abs(wbar_rad_s), 1.0 / SPIN_LSB_RAD_S, 0.0, SPIN_CODE_MAX, "wbar_rad_s")
    return _quantize(np.abs(np.asarray(wbar_rad_s, dtype=np.float64)), 1.0 / SPIN_LSB_RAD_S, 0.0,
                     SPIN_CODE_MAX, "wbar_rad_s")


def spin_code_to_rad_s(code: Any) -> Any:
    """8-bit code -> spin speed magnitude [rad/s], code * 4."""
    return _dequantize(code, SPIN_LSB_RAD_S, 0.0, SPIN_CODE_MAX, "spin_code")


def gyro_rad_s_to_code(omega_rad_s: Any) -> tuple[Any, Any]:
    """Body rate [rad/s] -> (10-bit code, saturated), code = floor(omega/LSB + 0.5) + 512."""
    return _quantize(omega_rad_s, 1.0 / GYRO_LSB_RAD_S, GYRO_CODE_ZERO, GYRO_CODE_MAX,
                     "omega_rad_s")


def gyro_code_to_rad_s(code: Any) -> Any:
    """10-bit code -> body rate [rad/s], (code - 512) * LSB."""
    return _dequantize(code, GYRO_LSB_RAD_S, GYRO_CODE_ZERO, GYRO_CODE_MAX, "gyro_code")


def _codes(fn: Any, values: Sequence[float], n: int, name: str) -> tuple[Any, tuple]:
    # the codes as a list of n ints, which the messages' fixed-length fields take as they
    # are (Any: a list is not the tuple type the fields declare)
    values = list(values)
    if len(values) != n:
        raise ValueError(f"{name} has {len(values)} values, expected {n}")
    pairs = [fn(float(v)) for v in values]
    return [c for c, _ in pairs], tuple(s for _, s in pairs)


def tilt_cmd_from_rad(alpha_rad: Sequence[float]) -> tuple[TiltCmd, tuple[bool, ...]]:
    """TILT_CMD from 4 desired tilt angles [rad]; also which of them saturated."""
    codes, sat = _codes(alpha_rad_to_code, alpha_rad, 4, "alpha_rad")
    return TiltCmd(codes), sat


def spin_cmd_from_rad_s(wbar_rad_s: Sequence[float]) -> tuple[SpinCmd, tuple[bool, ...]]:
    """SPIN_CMD from 4 desired spin speeds [rad/s] (magnitudes sent); which saturated."""
    codes, sat = _codes(spin_rad_s_to_code, wbar_rad_s, 4, "wbar_rad_s")
    return SpinCmd(codes), sat


# The daemon's per-tick path: payload bytes straight from SI, no message object. Same
# expression as _quantize (x * scale + offset + 0.5, floor, saturate), hence the same codes.
_SPIN_SCALE = 1.0 / SPIN_LSB_RAD_S
_ALPHA_SCALE = 1.0 / ALPHA_LSB_RAD
_isfinite = math.isfinite
_floor = math.floor


def spin_cmd_payload(wbar_rad_s: Sequence[float]) -> tuple[bytes, bool]:
    """SPIN_CMD payload (4 bytes) from 4 signed spin speeds [rad/s], and whether any code
    saturated: the bytes of ``spin_cmd_from_rad_s(w)[0].encode_payload()``, ~10x cheaper.
    ValueError on a non-finite value or a count other than 4."""
    w0, w1, w2, w3 = wbar_rad_s
    codes = []
    sat = False
    for x in (float(w0), float(w1), float(w2), float(w3)):
        if not _isfinite(x):
            raise ValueError(f"wbar_rad_s = {x!r} is not finite")
        code = _floor(abs(x) * _SPIN_SCALE + 0.0 + 0.5)
        if code > SPIN_CODE_MAX:
            code = SPIN_CODE_MAX
            sat = True
        codes.append(code)
    return bytes(codes), sat


def tilt_cmd_payload(alpha_rad: Sequence[float]) -> tuple[bytes, bool]:
    """TILT_CMD payload (5 bytes: four 10-bit codes LSB-first) from 4 tilt angles [rad], and
    whether any code saturated: the bytes of ``tilt_cmd_from_rad(a)[0].encode_payload()``.
    ValueError on a non-finite value or a count other than 4."""
    a0, a1, a2, a3 = alpha_rad
    acc = 0
    shift = 0
    sat = False
    for x in (float(a0), float(a1), float(a2), float(a3)):
        if not _isfinite(x):
            raise ValueError(f"alpha_rad = {x!r} is not finite")
        code = _floor(x * _ALPHA_SCALE + ALPHA_CODE_OFFSET + 0.5)
        if code < 0:
            code = 0
            sat = True
        elif code > ALPHA_CODE_MAX:
            code = ALPHA_CODE_MAX
            sat = True
        acc |= code << shift
        shift += 10
    return acc.to_bytes(5, "little"), sat


def imu_data_from_si(alpha_rad: Sequence[float], wbar_rad_s: Sequence[float],
                     omega_B_rad_s: Sequence[float]) -> tuple[ImuData, tuple[bool, ...]]:
    """IMU_DATA as the IMU board would send it (for the emulated board).

    Returns the message and 11 saturation flags in wire order (alpha, spin, gyro).
    """
    a, sa = _codes(alpha_rad_to_code, alpha_rad, 4, "alpha_rad")
    s, ss = _codes(spin_rad_s_to_code, wbar_rad_s, 4, "wbar_rad_s")
    g, sg = _codes(gyro_rad_s_to_code, omega_B_rad_s, 3, "omega_B_rad_s")
    return ImuData(a, s, g), sa + ss + sg


def imu_data_to_si(msg: ImuData) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(alpha_rad[4], |wbar|_rad_s[4], omega_B_rad_s[3]) from an IMU_DATA message."""
    alpha = np.array([(c - ALPHA_CODE_OFFSET) * ALPHA_LSB_RAD for c in msg.alpha_code])
    wbar = np.array([c * SPIN_LSB_RAD_S for c in msg.spin_code])
    omega = np.array([(c - GYRO_CODE_ZERO) * GYRO_LSB_RAD_S for c in msg.gyro_code])
    return alpha, wbar, omega


__all__ = [
    "ALPHA_CODE_MAX", "ALPHA_CODE_OFFSET", "ALPHA_LSB_RAD", "GYRO_CODE_MAX", "GYRO_CODE_ZERO",
    "GYRO_LSB_RAD_S", "SPIN_CODE_MAX", "SPIN_LSB_RAD_S", "alpha_code_to_rad", "alpha_rad_to_code",
    "gyro_code_to_rad_s", "gyro_rad_s_to_code", "imu_data_from_si", "imu_data_to_si",
    "spin_cmd_from_rad_s", "spin_cmd_payload", "spin_code_to_rad_s", "spin_rad_s_to_code",
    "tilt_cmd_from_rad", "tilt_cmd_payload",
]
