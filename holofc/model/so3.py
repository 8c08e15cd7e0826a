"""Rotations: elementary matrices, hat/vee maps, quaternions, attitude specs.

Convention (paper, Sect. II-A): R_WB maps body-frame vectors into the world frame;
R_X, R_Y, R_Z are the canonical rotations of footnote 3.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["rot_x", "rot_y", "rot_z", "skew", "vee", "exp_so3", "exp_so3_rows", "mul33_rows",
           "quat_to_R", "quat_to_R_rows", "R_to_quat", "parse_attitude", "rpy_from_R",
           "rpy_from_rows", "orthonormalize"]


def rot_x(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rot_z(a: float) -> np.ndarray:
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def skew(v) -> np.ndarray:
    """[v]x such that [v]x u = v x u."""
    x, y, z = v
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def vee(S: np.ndarray) -> np.ndarray:
    """Inverse of skew for the skew part of S."""
    return np.array([S[2, 1] - S[1, 2], S[0, 2] - S[2, 0], S[1, 0] - S[0, 1]]) * 0.5


def exp_so3(phi) -> np.ndarray:
    """Rodrigues' formula: the rotation by angle |phi| about phi/|phi|."""
    x, y, z = (float(v) for v in phi)
    return np.array(exp_so3_rows(x, y, z)).reshape(3, 3)


def exp_so3_rows(x: float, y: float, z: float) -> list[float]:
    """exp_so3 on floats, row-major (the estimator runs it every tick)."""
    th2 = x * x + y * y + z * z
    if th2 < 1e-16:
        a, b = 1.0 - th2 / 6.0, 0.5 - th2 / 24.0
    else:
        th = math.sqrt(th2)
        a, b = math.sin(th) / th, (1.0 - math.cos(th)) / th2
    # I + a K + b K^2, K = [phi]x, K^2 = phi phi^T - th2 I
    return [1.0 - b * (y * y + z * z), b * x * y - a * z, b * x * z + a * y,
            b * x * y + a * z, 1.0 - b * (x * x + z * z), b * y * z - a * x,
            b * x * z - a * y, b * y * z + a * x, 1.0 - b * (x * x + y * y)]


def mul33_rows(A: list[float], B: list[float]) -> list[float]:
    """A B for row-major 3x3 float lists."""
    a0, a1, a2, a3, a4, a5, a6, a7, a8 = A
    b0, b1, b2, b3, b4, b5, b6, b7, b8 = B
    return [a0 * b0 + a1 * b3 + a2 * b6, a0 * b1 + a1 * b4 + a2 * b7, a0 * b2 + a1 * b5 + a2 * b8,
            a3 * b0 + a4 * b3 + a5 * b6, a3 * b1 + a4 * b4 + a5 * b7, a3 * b2 + a4 * b5 + a5 * b8,
            a6 * b0 + a7 * b3 + a8 * b6, a6 * b1 + a7 * b4 + a8 * b7, a6 * b2 + a7 * b5 + a8 * b8]


def orthonormalize(R: np.ndarray) -> np.ndarray:
    """Nearest rotation matrix (polar decomposition via SVD)."""
    U, _, Vt = np.linalg.svd(R)
    D = np.diag([1.0, 1.0, np.linalg.det(U @ Vt)])
    return U @ D @ Vt


def quat_to_R(q) -> np.ndarray:
    """Unit quaternion (w, x, y, z) to rotation matrix (normalized first)."""
    w, x, y, z = (float(v) for v in q)
    n = math.sqrt(w * w + x * x + y * y + z * z)
    return np.array(quat_to_R_rows(w / n, x / n, y / n, z / n)).reshape(3, 3)


def quat_to_R_rows(w: float, x: float, y: float, z: float) -> list[float]:
    """quat_to_R of a unit quaternion on floats, row-major (no normalization)."""
    return [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]


def R_to_quat(R: np.ndarray) -> np.ndarray:
    """Rotation matrix to unit quaternion (w, x, y, z) with w >= 0 (Shepperd's method)."""
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr > 0:
        s = math.sqrt(tr + 1.0) * 2
        q = [0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s]
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        s = math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2]) * 2
        q = [(R[2, 1] - R[1, 2]) / s, 0.25 * s, (R[0, 1] + R[1, 0]) / s, (R[0, 2] + R[2, 0]) / s]
    elif R[1, 1] > R[2, 2]:
        s = math.sqrt(1.0 + R[1, 1] - R[0, 0] - R[2, 2]) * 2
        q = [(R[0, 2] - R[2, 0]) / s, (R[0, 1] + R[1, 0]) / s, 0.25 * s, (R[1, 2] + R[2, 1]) / s]
    else:
        s = math.sqrt(1.0 + R[2, 2] - R[0, 0] - R[1, 1]) * 2
        q = [(R[1, 0] - R[0, 1]) / s, (R[0, 2] + R[2, 0]) / s, (R[1, 2] + R[2, 1]) / s, 0.25 * s]
    qa = np.array(q)
    return qa if qa[0] >= 0 else -qa


def rpy_from_R(R: np.ndarray):
    """Roll, pitch, yaw with R = R_Z(yaw) R_Y(pitch) R_X(roll); of a stack of
    rotations (n x 3 x 3), an n x 3 array (the simulator's recorded traces)."""
    R = np.asarray(R, dtype=float)
    if R.ndim == 3:   # rpy_from_rows' steps on arrays
        pitch = np.arcsin(np.clip(-R[:, 2, 0], -1.0, 1.0))
        return np.stack((np.arctan2(R[:, 2, 1], R[:, 2, 2]), pitch,
                         np.arctan2(R[:, 1, 0], R[:, 0, 0])), axis=1)
    return rpy_from_rows(R.tolist())


def rpy_from_rows(R: list[list[float]]) -> tuple[float, float, float]:
    """rpy_from_R of a nested list (R.tolist(): the daemon's log row, every tick)."""
    r2 = R[2]
    pitch = math.asin(max(-1.0, min(1.0, -r2[0])))
    return math.atan2(r2[1], r2[2]), pitch, math.atan2(R[1][0], R[0][0])


_ELEMENTARY = {"rx": rot_x, "ry": rot_y, "rz": rot_z}


def parse_attitude(spec: str) -> np.ndarray:
    """Parse 'ry:90,rz:45' into R_Y(90 deg) R_Z(45 deg): a product read left to right.

    Explicit products avoid the ambiguity of Table III (PAPER_NOTES 8). Degrees only
    here, at the command line.
    """
    R = np.eye(3)
    text = spec.strip()
    if not text or text.lower() in ("level", "identity", "i"):
        return R
    for part in text.split(","):
        axis, sep, value = part.strip().partition(":")
        fn = _ELEMENTARY.get(axis.strip().lower())
        if fn is None or not sep:
            raise ValueError(f"attitude {spec!r}: term {part.strip()!r} is not AXIS:DEGREES with "
                             f"AXIS one of rx, ry, rz (example: ry:90,rz:45)")
        try:
            deg = float(value)
        except ValueError:
            raise ValueError(f"attitude {spec!r}: {value.strip()!r} is not a number of "
                             f"degrees") from None
        if not math.isfinite(deg):
            raise ValueError(f"attitude {spec!r}: angle must be finite")
        R = R @ fn(math.radians(deg))
    return R
