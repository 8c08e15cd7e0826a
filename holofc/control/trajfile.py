"""Trajectory files: waypoints t,x,y,z,roll,pitch,yaw (+ vx,vy,vz) -> a smooth reference.

File (CSV, docs/trajectories.md): a header naming the columns, then one waypoint a row;
`#` starts a comment. t in s (strictly increasing, first 0), x y z in m in the world
frame W (absolute, z up), roll pitch yaw in rad with

    R_WB = R_Z(yaw) R_Y(pitch) R_X(roll)

Optional columns vx vy vz (m/s, all three) give the velocity at the waypoint.

The reference (what (18) and (20) need: p_d with 3 derivatives, R_d with omega_d and 2
derivatives, continuous):

- position, no velocity columns: the interpolating spline of degree 7 through the
  waypoints, at rest at both ends (v = a = j = 0): C^6, and the spline that minimises
  the integral of |snap|^2 among all C^3 interpolants with those ends (the minimum-snap
  interpolant; de Boor, A Practical Guide to Splines, ch. XIII).
- position with vx vy vz: per segment the 7th-degree Hermite polynomial through p_i, v_i
  with a_i, j_i the derivatives of the degree-7 spline through the v_i: C^3.
- orientation: the waypoints' unit quaternions, each one's sign chosen next to the one
  before (so yaw 3.1 -> -3.1 is 0.08 rad, not a turn; a yaw ramp through +-pi just goes
  on), the same degree-7 spline through their 4 components at rest at both ends, then
  normalised: q_hat = q / |q|. R_d = R(q_hat); omega_d = 2 [q_hat^* (x) q_hat']_v
  (desired frame), omega_d' = 2 [q_hat^* (x) q_hat'']_v, omega_d'' = 2 [q_hat'^* (x)
  q_hat'' + q_hat^* (x) q_hat''']_v: C^5, no Euler angle anywhere past the file, so no
  singularity and no wrap. Consecutive waypoints must be less than 170 deg apart (the
  short way is taken) and |q| must stay away from 0 (checked: >= 0.5).

Sampling: the pieces are stored as Taylor coefficients per segment (8 x 7 floats); a
sample finds its segment by bisection and evaluates the 4 derivative rows with one
4x8 @ 8x7 product, then the quaternion algebra on floats (Python-only, no C twin:
measured cost in docs/trajectories.md). FileTrajectory has the interface of
holofc.control.trajectory.Trajectory (values, sample, duration_s, name), so it is a
mission segment on every clock.
"""

from __future__ import annotations

import bisect
import hashlib
import io
import math
from dataclasses import dataclass

import numpy as np

from holofc.control.tracking import Reference
from holofc.model.so3 import rot_x, rot_y, rot_z

__all__ = ["TrajectoryFileError", "Waypoints", "FileTrajectory", "parse_csv", "load",
           "from_text", "parse_staged", "write_csv", "R_from_rpy", "MAX_WAYPOINTS", "MAX_BYTES",
           "MAX_ROT_STEP_RAD"]

#: what a file may hold (the daemon fits it on its loop thread: docs/trajectories.md)
MAX_WAYPOINTS = 2000
MAX_BYTES = 256 * 1024
MAX_DURATION_S = 3600.0
#: consecutive waypoints' relative rotation (the short way is taken; near pi it is ambiguous)
MAX_ROT_STEP_RAD = math.radians(170.0)
_COLS = ("t", "x", "y", "z", "roll", "pitch", "yaw")
_VCOLS = ("vx", "vy", "vz")
_DEG = 7


class TrajectoryFileError(ValueError):
    """A trajectory file that cannot be flown as written (the message says where)."""


def R_from_rpy(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """R_WB = R_Z(yaw) R_Y(pitch) R_X(roll) (the file's convention)."""
    return rot_z(yaw) @ rot_y(pitch) @ rot_x(roll)


@dataclass
class Waypoints:
    t_s: np.ndarray            # (n,)
    p_W: np.ndarray            # (n, 3)
    rpy_rad: np.ndarray        # (n, 3)
    v_W: np.ndarray | None     # (n, 3) or None
    name: str = "trajectory"
    text: str = ""             # the file as read (the flight log keeps it)

    @property
    def sha256(self) -> str:
        return hashlib.sha256(self.text.encode()).hexdigest()


#: lines parsed per stage of parse_staged (~0.6 ms here: a 2000-line file in 8 ticks)
PARSE_LINES_PER_STAGE = 250


def parse_csv(text: str, name: str = "trajectory") -> Waypoints:
    """Waypoints from CSV text; TrajectoryFileError naming the line on anything wrong."""
    gen = parse_staged(text, name)
    while True:
        try:
            next(gen)
        except StopIteration as stop:
            return stop.value


def parse_staged(text: str, name: str = "trajectory",
                 lines_per_stage: int = PARSE_LINES_PER_STAGE):
    """parse_csv as a generator: each next() parses at most lines_per_stage lines (so the
    daemon spreads a 2000-line file over its ticks, like the fit); the Waypoints are the
    StopIteration's value (`return`), TrajectoryFileError from the stage that refuses."""
    if len(text.encode()) > MAX_BYTES:
        raise TrajectoryFileError(f"{name}: {len(text.encode())} bytes, more than the limit "
                                  f"of {MAX_BYTES}")
    header = None
    rows: list[list[float]] = []
    for lineno, raw in enumerate(io.StringIO(text), start=1):
        if lineno % lines_per_stage == 0:
            yield
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        cells = [c.strip() for c in line.split(",")]
        if header is None:
            header = [c.lower() for c in cells]
            missing = [c for c in _COLS if c not in header]
            if missing:
                raise TrajectoryFileError(
                    f"{name}:{lineno}: header must name {','.join(_COLS)} (optional "
                    f"{','.join(_VCOLS)}); missing {','.join(missing)}")
            unknown = [c for c in header if c not in _COLS + _VCOLS]
            if unknown:
                raise TrajectoryFileError(f"{name}:{lineno}: unknown column {unknown[0]!r}")
            if len(set(header)) != len(header):
                raise TrajectoryFileError(f"{name}:{lineno}: a column is named twice")
            nv = sum(c in header for c in _VCOLS)
            if nv not in (0, 3):
                raise TrajectoryFileError(f"{name}:{lineno}: velocity columns are vx,vy,vz "
                                          "all three or none")
            continue
        if len(cells) != len(header):
            raise TrajectoryFileError(f"{name}:{lineno}: {len(cells)} values, the header has "
                                      f"{len(header)}")
        try:
            vals = [float(c) for c in cells]
        except ValueError:
            bad = next(c for c in cells if not _is_float(c))
            raise TrajectoryFileError(f"{name}:{lineno}: {bad!r} is not a number") from None
        if not all(math.isfinite(v) for v in vals):
            raise TrajectoryFileError(f"{name}:{lineno}: values must be finite")
        rows.append(vals)
        if len(rows) > MAX_WAYPOINTS:
            raise TrajectoryFileError(f"{name}: more than {MAX_WAYPOINTS} waypoints")
    if header is None:
        raise TrajectoryFileError(f"{name}: empty (no header)")
    if len(rows) < 2:
        raise TrajectoryFileError(f"{name}: needs at least 2 waypoints, has {len(rows)}")
    a = np.array(rows)
    col = {c: a[:, header.index(c)] for c in header}
    wp = Waypoints(col["t"].copy(), np.stack([col["x"], col["y"], col["z"]], axis=1),
                   np.stack([col["roll"], col["pitch"], col["yaw"]], axis=1),
                   np.stack([col["vx"], col["vy"], col["vz"]], axis=1) if "vx" in col else None,
                   name=name, text=text)
    _check_times(wp)
    return wp


def _is_float(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False


def _check_times(wp: Waypoints) -> None:
    t = wp.t_s
    if t[0] != 0.0:
        raise TrajectoryFileError(f"{wp.name}: the first waypoint's t must be 0, is {t[0]!r}")
    dt = np.diff(t)
    if np.any(dt <= 0.0):
        i = int(np.flatnonzero(dt <= 0.0)[0])
        raise TrajectoryFileError(f"{wp.name}: t must increase: waypoint {i + 2} at "
                                  f"{t[i + 1]!r} s after {t[i]!r} s")
    if np.any(dt < 0.01):
        i = int(np.flatnonzero(dt < 0.01)[0])
        raise TrajectoryFileError(f"{wp.name}: waypoints {i + 1} and {i + 2} are "
                                  f"{dt[i]:.4f} s apart (at least 0.01 s)")
    if t[-1] > MAX_DURATION_S:
        raise TrajectoryFileError(f"{wp.name}: lasts {t[-1]} s, more than {MAX_DURATION_S} s")
    if wp.v_W is not None and (np.any(wp.v_W[0] != 0.0) or np.any(wp.v_W[-1] != 0.0)):
        raise TrajectoryFileError(f"{wp.name}: the first and last waypoints must be at rest "
                                  "(vx = vy = vz = 0): the flight joins them at rest")


def write_csv(path, t_s, p_W, rpy_rad, v_W=None, comment: str = "") -> None:
    """Write waypoints in the file format (what `holofc plan` reads)."""
    lines = [f"# {c}" for c in comment.splitlines()] if comment else []
    lines.append("t,x,y,z,roll,pitch,yaw" + (",vx,vy,vz" if v_W is not None else ""))
    for i in range(len(t_s)):
        vals = [t_s[i], *p_W[i], *rpy_rad[i]] + (list(v_W[i]) if v_W is not None else [])
        lines.append(",".join(f"{float(v):.9g}" for v in vals))
    with open(path, "w") as fh:
        fh.write("\n".join(lines) + "\n")


# ---- fitting (numpy only: the daemon must not load scipy, issue 22) -------------------
def _unit_hermite() -> tuple[np.ndarray, np.ndarray]:
    """On u in [0, 1]: Minv, the map from the Hermite data z = [g, g', g'', g''' at 0,
    the same at 1] to the coefficients of g(u) = sum_k c_k u^k (k <= 7), and K1, the
    Gram matrix of the snap energy int_0^1 g''''(u)^2 du in terms of z (z^T K1 z)."""
    M = np.zeros((8, 8))
    for d in range(4):
        M[d, d] = math.factorial(d)                        # g^(d)(0) = d! c_d
        for k in range(d, 8):
            M[4 + d, k] = math.perm(k, d)                  # g^(d)(1) = sum k!/(k-d)! c_k
    Q = np.zeros((8, 8))
    for j in range(4, 8):
        for k in range(4, 8):
            Q[j, k] = math.perm(j, 4) * math.perm(k, 4) / (j + k - 7)
    Minv = np.linalg.inv(M)
    return Minv, Minv.T @ Q @ Minv


_MINV, _K1 = _unit_hermite()
_POW = np.array([0, 1, 2, 3, 0, 1, 2, 3])


def _drain(gen):
    """Run a staged computation to its end; its return value."""
    while True:
        try:
            next(gen)
        except StopIteration as stop:
            return stop.value


def _block_tridiag_solve(Dg: np.ndarray, Up: np.ndarray, b: np.ndarray):
    """x of the symmetric positive definite block-tridiagonal system (3x3 blocks)
    Dg[i] x_i + Up[i] x_i+1 + Up[i-1]^T x_i-1 = b_i (b (m, 3, C)), by block cyclic
    reduction: eliminate the odd-indexed unknowns (a symmetric permutation: each Schur
    complement stays SPD, so no pivoting is needed), recurse on the even ones, back
    substitute; log2(m) vectorised levels, no Python loop over the knots. m is padded
    with decoupled identity blocks to 2^k + 1 so every odd unknown has two neighbours."""
    m = len(Dg)
    size = 2
    while size < m:
        size = 2 * size - 1      # 2, 3, 5, 9, 17, ...: 2^k + 1
    if size > m:
        pad = size - m
        Dg = np.concatenate([Dg, np.broadcast_to(np.eye(3), (pad, 3, 3))])
        Up = np.concatenate([Up, np.zeros((pad, 3, 3))])
        b = np.concatenate([b, np.zeros((pad,) + b.shape[1:])])
    Up = Up[:size - 1]
    x = yield from _cyclic_reduce(Dg, Up, b)
    return x[:m]


def _cyclic_reduce(Dg, Up, b):
    """A generator (one next() a level, so the daemon spreads the solve over its ticks);
    the solution is its return value."""
    m = len(Dg)
    if m == 2:
        A = np.block([[Dg[0], Up[0]], [Up[0].T, Dg[1]]])
        return np.linalg.solve(A, b.reshape(6, -1)).reshape(b.shape)
    Do = Dg[1::2]                       # odd rows j: neighbours j-1, j+1 (both even)
    Ul = Up[0::2]                       # A[j-1, j] (so A[j, j-1] = Ul^T)
    Ur = Up[1::2]                       # A[j, j+1]
    UlT = np.swapaxes(Ul, 1, 2)
    # Do^-1 [A[j, j-1], A[j, j+1], b_j] in one batched solve
    sol = np.linalg.solve(Do, np.concatenate([UlT, Ur, b[1::2]], axis=2))
    XL, XR, XB = sol[:, :, :3], sol[:, :, 3:6], sol[:, :, 6:]
    De = Dg[0::2].copy()
    be = b[0::2].copy()
    # even i = j-1 (left of odd j) loses A[i, j] Do^-1 A[j, i..]: A[i, j] = Ul[j]
    De[:-1] -= Ul @ XL
    be[:-1] -= Ul @ XB
    # even i = j+1 (right of odd j) loses A[i, j] Do^-1 ...: A[i, j] = Ur^T
    UrT = np.swapaxes(Ur, 1, 2)
    De[1:] -= UrT @ XR
    be[1:] -= UrT @ XB
    Ue = -(Ul @ XR)                     # new A[j-1, j+1]
    yield
    xe = yield from _cyclic_reduce(De, Ue, be)
    yield
    xo = XB - XL @ xe[:-1] - XR @ xe[1:]
    x = np.empty_like(b)
    x[0::2], x[1::2] = xe, xo
    return x


class _Spline7:
    """The degree-7 interpolating spline of y(t) (y (n, C)) with the 1st to 3rd
    derivatives given at every knot (dy (n, 3, C): dy[:, d-1] = y^(d)), as Taylor
    coefficients coef[i, k, c] = y_c^(k)(t_i) / k! on each segment [t_i, t_i+1)."""

    def __init__(self, t: np.ndarray, y: np.ndarray, dy: np.ndarray):
        h = np.diff(t)
        S = h[:, None] ** _POW[None, :]                                  # (seg, 8)
        z = np.concatenate([y[:-1, None], dy[:-1], y[1:, None], dy[1:]], axis=1)
        g = _MINV @ (S[:, :, None] * z)          # g(u), u = s/h
        self.coef = g / (h[:, None] ** np.arange(8)[None, :])[:, :, None]
        self.dy = dy


def _spline7(t: np.ndarray, y: np.ndarray) -> _Spline7:
    return _drain(_spline7_staged(t, y))


def _spline7_staged(t: np.ndarray, y: np.ndarray):
    """The degree-7 interpolating spline of y(t), at rest at both ends (3 zero
    derivatives each side: the (k-1)/2 = 3 conditions a degree-7 spline takes), C^6: the
    minimiser of int |y''''|^2 among the C^3 interpolants with those ends, so its knot
    derivatives (1st to 3rd) solve the stationarity equations of that energy (the jumps
    of y^(4), y^(5), y^(6) vanish: C^6), a block-tridiagonal SPD system. The same spline
    as scipy.interpolate.make_interp_spline(t, y, k=7, bc_type=((1,0),(2,0),(3,0)) both
    ends) (tests/test_trajectory_file.py compares them)."""
    t = np.asarray(t, float)
    y = np.asarray(y, float)
    n = len(t)
    if n < 2:
        raise TrajectoryFileError("needs at least 2 waypoints")
    C = y.shape[1]
    dy = np.zeros((n, 3, C))
    if n > 2:
        h = np.diff(t)
        # per segment K = h^-7 S K1 S (S = diag(h^d), d the derivative order of z)
        S = h[:, None] ** _POW[None, :]
        K = _K1[None] * S[:, :, None] * S[:, None, :] / h[:, None, None] ** 7
        yield
        Lx, Rx = slice(1, 4), slice(5, 8)
        # unknowns x_i = dy_i at the interior knots i = 1..n-2; scaled x = P xh with
        # P_i = diag(hbar_i^(3.5 - d)) so every block is O(1) whatever h (conditioning)
        hbar = 0.5 * (h[:-1] + h[1:])                                    # (n-2,)
        P = hbar[:, None] ** (3.5 - np.arange(1, 4)[None, :])            # (n-2, 3)
        Dg = K[:-1, Rx, Rx] + K[1:, Lx, Lx]
        Up = K[1:-1, Lx, Rx]
        b = -(K[:-1, Rx, 0, None] * y[:-2, None] + (K[:-1, Rx, 4] + K[1:, Lx, 0])[:, :, None]
              * y[1:-1, None] + K[1:, Lx, 4, None] * y[2:, None])     # (n-2, 3, C)
        Dg = P[:, :, None] * Dg * P[:, None, :]
        Up = P[:-1, :, None] * Up * P[1:, None, :]
        b = P[:, :, None] * b
        # (the system's condition number is large for degree 7: measured differences to
        # scipy's B-spline solve in docs/trajectories.md; refinement with a long-double
        # residual was tried and did not change them)
        yield
        xh = yield from _block_tridiag_solve(Dg, Up, b)
        dy[1:-1] = P[:, :, None] * xh
        yield
    return _Spline7(t, y, dy)


def _hermite7(t: np.ndarray, p: np.ndarray, v: np.ndarray) -> _Spline7:
    return _drain(_hermite7_staged(t, p, v))


def _hermite7_staged(t: np.ndarray, p: np.ndarray, v: np.ndarray):
    """The C^3 piecewise degree-7 Hermite through p_i, v_i, with a_i, j_i from the
    degree-7 spline through the v_i (at rest at both ends)."""
    sv = yield from _spline7_staged(t, v)
    dp = np.stack([v, sv.dy[:, 0], sv.dy[:, 1]], axis=1)     # v, a = v', j = v''
    return _Spline7(np.asarray(t, float), np.asarray(p, float), dp)


def _quats(rpy: np.ndarray, name: str) -> np.ndarray:
    """Unit quaternions (w, x, y, z) of R_Z(yaw) R_Y(pitch) R_X(roll), each one's sign
    next to the one before (vectorised: the daemon fits on its loop thread)."""
    h = 0.5 * np.asarray(rpy, float)
    cr, sr = np.cos(h[:, 0]), np.sin(h[:, 0])
    cp, sp = np.cos(h[:, 1]), np.sin(h[:, 1])
    cy, sy = np.cos(h[:, 2]), np.sin(h[:, 2])
    q = np.stack([cy * cp * cr + sy * sp * sr, cy * cp * sr - sy * sp * cr,
                  cy * sp * cr + sy * cp * sr, sy * cp * cr - cy * sp * sr], axis=1)
    dots = np.einsum("ij,ij->i", q[1:], q[:-1])
    # the same rotation, next to the one before (no wrap): flip where the dot is negative
    sign = np.concatenate([[1.0], np.cumprod(np.where(dots < 0.0, -1.0, 1.0))])
    q *= sign[:, None]
    ang = 2.0 * np.arccos(np.minimum(1.0, np.abs(dots)))
    bad = np.flatnonzero(ang > MAX_ROT_STEP_RAD)
    if bad.size:
        i = int(bad[0]) + 1
        raise TrajectoryFileError(
            f"{name}: waypoints {i} and {i + 1} are {math.degrees(ang[i - 1]):.1f} deg apart "
            f"in attitude (at most {math.degrees(MAX_ROT_STEP_RAD):.0f}: add waypoints "
            "between them; the short way round is taken)")
    return q


class FileTrajectory:
    """A trajectory from waypoints (module docstring): values(t), sample(t, ref) as
    holofc.control.trajectory.Trajectory; constant before 0 and after the end."""

    def __init__(self, wp: Waypoints):
        for _ in self._fit(wp):
            pass

    @classmethod
    def staged(cls, wp: Waypoints):
        """(the trajectory, a generator): each next() does one stage of the fit (the
        quaternions, the spline system's assembly, one level of its cyclic reduction
        down and up, the Taylor tables, the |q| check 400 segments a stage: ~33 stages,
        each <= ~3 ms, for 2000 waypoints), so a loop can spread it over its ticks; the trajectory
        is usable once
        the generator is exhausted (TrajectoryFileError from a stage that refuses it)."""
        obj = cls.__new__(cls)
        return obj, obj._fit(wp)

    def _fit(self, wp: Waypoints):
        self.waypoints = wp
        self.name = "trajectory"
        t = np.asarray(wp.t_s, float)
        self.duration_s = float(t[-1])   # a mission may cut it short
        self._t_end = float(t[-1])       # the spline's end: held at rest after it
        q = _quats(wp.rpy_rad, wp.name)
        yield
        if wp.v_W is None:   # one solve for the 7 channels (the matrix depends on t only)
            f = yield from _spline7_staged(t, np.concatenate([wp.p_W, q], axis=1))
            fp, fq = _Spline7.__new__(_Spline7), _Spline7.__new__(_Spline7)
            fp.coef, fq.coef = f.coef[:, :, :3], f.coef[:, :, 3:]
        else:
            fp = yield from _hermite7_staged(t, wp.p_W, wp.v_W)
            fq = yield from _spline7_staged(t, q)
        yield
        # per segment: 8 Taylor coefficients x (3 position + 4 quaternion) channels
        self._C = np.concatenate([fp.coef, fq.coef], axis=2)
        yield
        self._knots = t[:-1].tolist()
        self._t = t
        self.continuity = "C3" if wp.v_W is not None else "C6"
        k = np.arange(_DEG + 1)
        # derivative d of u^k: k!/(k-d)! u^(k-d) (0 for k < d)
        self._E = np.array([[max(kk - d, 0) for kk in k] for d in range(4)], dtype=float)
        self._D = np.array([[math.perm(kk, d) if kk >= d else 0 for kk in k]
                            for d in range(4)], dtype=float)
        self._B = np.empty((4, _DEG + 1))
        yield from self._check_norm()

    def _check_norm(self, segments_per_stage: int = 400):
        """|q| of the attitude spline on 16 points a segment (the normalisation needs it
        away from 0), numpy evaluations of segments_per_stage segments a stage."""
        h = np.diff(self._t)
        qn = math.inf
        for a in range(0, len(h), segments_per_stage):
            if a:
                yield
            hs = h[a:a + segments_per_stage]
            u = np.linspace(0.0, 1.0, 16)[None, :] * hs[:, None]         # (seg, 16)
            U = u[:, :, None] ** np.arange(_DEG + 1)[None, None, :]       # (seg, 16, 8)
            q = np.einsum("suk,skc->suc", U, self._C[a:a + len(hs), :, 3:])  # (seg, 16, 4)
            qn = min(qn, float(np.sqrt((q * q).sum(axis=2)).min()))
        self.min_quat_norm = qn
        if qn < 0.5:
            raise TrajectoryFileError(
                f"{self.waypoints.name}: the attitude spline passes near |q| = 0 "
                f"(min {qn:.2f}): add waypoints where the attitude turns fast")

    @property
    def sha256(self) -> str:
        return self.waypoints.sha256

    def _rows(self, t: float) -> list[list[float]]:
        """[f, f', f'', f'''] at t, each 7 floats (x y z qw qx qy qz)."""
        knots = self._knots
        if t <= 0.0:
            i, u = 0, 0.0
        elif t >= self._t_end:
            i = len(knots) - 1
            u = self._t_end - knots[i]
        else:
            i = bisect.bisect_right(knots, t) - 1
            u = t - knots[i]
        B = self._B
        np.power(u, self._E, out=B)
        B *= self._D
        rows = (B @ self._C[i]).tolist()
        if t <= 0.0 or t >= self._t_end:   # held at rest outside [0, T]
            for r in rows[1:]:
                r[:] = [0.0] * 7
        return rows

    def values(self, t: float) -> tuple:
        """(p, v, a, j, R_WD row-major, omega_D, omega_dot_D, omega_ddot_D) at t."""
        f0, f1, f2, f3 = self._rows(t)
        # q_hat = s q with s = g^(-1/2), g = q.q (module docstring), Leibniz to 3rd order;
        # unrolled on floats (the 500 Hz path: generator sums cost ~1 us each)
        a0, a1, a2, a3 = f0[3], f0[4], f0[5], f0[6]
        b0, b1, b2, b3 = f1[3], f1[4], f1[5], f1[6]
        c0, c1, c2, c3 = f2[3], f2[4], f2[5], f2[6]
        d0, d1, d2, d3 = f3[3], f3[4], f3[5], f3[6]
        g = a0 * a0 + a1 * a1 + a2 * a2 + a3 * a3
        ab = a0 * b0 + a1 * b1 + a2 * b2 + a3 * b3
        g1 = 2.0 * ab
        g2 = 2.0 * (b0 * b0 + b1 * b1 + b2 * b2 + b3 * b3 + a0 * c0 + a1 * c1 + a2 * c2
                    + a3 * c3)
        g3 = 2.0 * (3.0 * (b0 * c0 + b1 * c1 + b2 * c2 + b3 * c3)
                    + a0 * d0 + a1 * d1 + a2 * d2 + a3 * d3)
        s = g ** -0.5
        s3 = s * s * s
        s5 = s3 * s * s
        s7 = s5 * s * s
        sd = -0.5 * s3 * g1
        sdd = 0.75 * s5 * g1 * g1 - 0.5 * s3 * g2
        sddd = -1.875 * s7 * g1 * g1 * g1 + 2.25 * s5 * g1 * g2 - 0.5 * s3 * g3
        sd2, sd3, sdd3 = 2.0 * sd, 3.0 * sd, 3.0 * sdd
        w, x, y, z = s * a0, s * a1, s * a2, s * a3
        h1 = (sd * a0 + s * b0, sd * a1 + s * b1, sd * a2 + s * b2, sd * a3 + s * b3)
        h2 = (sdd * a0 + sd2 * b0 + s * c0, sdd * a1 + sd2 * b1 + s * c1,
              sdd * a2 + sd2 * b2 + s * c2, sdd * a3 + sd2 * b3 + s * c3)
        h3 = (sddd * a0 + sdd3 * b0 + sd3 * c0 + s * d0, sddd * a1 + sdd3 * b1 + sd3 * c1 + s * d1,
              sddd * a2 + sdd3 * b2 + sd3 * c2 + s * d2, sddd * a3 + sdd3 * b3 + sd3 * c3 + s * d3)
        h0 = (w, x, y, z)
        R = [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
             2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
             2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]
        om = _conj_mul_v(h0, h1)
        omd = _conj_mul_v(h0, h2)
        e1, e2 = _conj_mul_v(h1, h2), _conj_mul_v(h0, h3)
        return (f0[:3], f1[:3], f2[:3], f3[:3], R,
                (2.0 * om[0], 2.0 * om[1], 2.0 * om[2]),
                (2.0 * omd[0], 2.0 * omd[1], 2.0 * omd[2]),
                (2.0 * (e1[0] + e2[0]), 2.0 * (e1[1] + e2[1]), 2.0 * (e1[2] + e2[2])))

    def sample(self, t: float, ref: Reference | None = None) -> Reference:
        ref = ref if ref is not None else Reference()
        (ref.p_W[:], ref.v_W[:], ref.a_W[:], ref.j_W[:], ref.R_WD.reshape(-1)[:], ref.omega_D[:],
         ref.omega_dot_D[:], ref.omega_ddot_D[:]) = self.values(t)
        return ref

    # pickles (the flight log's snapshot of the core) carry the waypoints and refit
    def __getstate__(self) -> dict:
        return {"waypoints": self.waypoints}

    def __setstate__(self, state: dict) -> None:
        type(self).__init__(self, state["waypoints"])


def _conj_mul_v(a, b) -> tuple[float, float, float]:
    """Vector part of a^* (x) b (Hamilton, (w, x, y, z))."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    # a^* = (aw, -ax, -ay, -az)
    return (aw * bx - ax * bw - (ay * bz - az * by),
            aw * by - ay * bw - (az * bx - ax * bz),
            aw * bz - az * bw - (ax * by - ay * bx))


def from_text(text: str, name: str = "trajectory") -> FileTrajectory:
    """Parse and fit; TrajectoryFileError on anything that cannot be flown as written."""
    return FileTrajectory(parse_csv(text, name))


def load(path) -> FileTrajectory:
    try:
        with open(path, encoding="utf-8") as fh:
            text = fh.read(MAX_BYTES + 1)
    except OSError as exc:
        raise TrajectoryFileError(f"{path}: cannot read: {exc.strerror}") from None
    except UnicodeDecodeError:
        raise TrajectoryFileError(f"{path}: not UTF-8 text") from None
    return from_text(text, str(path))
