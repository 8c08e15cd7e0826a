"""Propeller thrust and drag maps (25)-(26) of the signed-squared spin w = wbar |wbar|.

The controller uses ||T||(w) and ||tau||(w) directly and k_f, k_m as their
derivatives at the current w (Sect. IV-A); (26) is negative in the flight range, so
its magnitude is the drag (PAPER_NOTES 2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from holofc.params import Params

__all__ = ["PropellerMaps", "signed_square", "signed_sqrt", "w_rest", "brent_root"]


def signed_square(wbar):
    """w = wbar |wbar| (Sect. III-A)."""
    return wbar * np.abs(wbar)


def signed_sqrt(w):
    """wbar = sign(w) sqrt(|w|)."""
    return np.sign(w) * np.sqrt(np.abs(w))


@dataclass(frozen=True)
class PropellerMaps:
    """||T||(|w|) of (25) and ||tau_ext||(|w|) of (26) with their derivatives."""

    c_T: tuple[float, float, float]  # |w|^3, |w|^2, |w|
    c_Q: tuple[float, float, float]
    drag_sign: float  # +1 if (26) is positive in the flight range, -1 if negative

    @classmethod
    def from_params(cls, params: Params) -> PropellerMaps:
        pp = params.propeller
        c_Q = pp.drag_poly
        w_probe = 450.0 ** 2
        q = c_Q[0] * w_probe ** 3 + c_Q[1] * w_probe ** 2 + c_Q[2] * w_probe
        return cls(c_T=pp.thrust_poly, c_Q=c_Q, drag_sign=-1.0 if q < 0 else 1.0)

    def thrust(self, w):
        """Signed thrust sign(w) ||T||(|w|) [N] (25); vectorized."""
        a = np.abs(w)
        c3, c2, c1 = self.c_T
        return np.sign(w) * (((c3 * a + c2) * a + c1) * a)

    def k_f(self, w):
        """d||T||/d|w| [N/(rad^2/s^2)] at w (Sect. IV-A)."""
        a = np.abs(w)
        c3, c2, c1 = self.c_T
        return (3.0 * c3 * a + 2.0 * c2) * a + c1

    def drag(self, w):
        """Signed drag sign(w) ||tau_ext||(|w|) [N m] (26), magnitude per PAPER_NOTES 2."""
        a = np.abs(w)
        c3, c2, c1 = self.c_Q
        return np.sign(w) * self.drag_sign * (((c3 * a + c2) * a + c1) * a)

    def k_m(self, w):
        """d||tau_ext||/d|w| [N m/(rad^2/s^2)] at w."""
        a = np.abs(w)
        c3, c2, c1 = self.c_Q
        return self.drag_sign * ((3.0 * c3 * a + 2.0 * c2) * a + c1)

    def hover_w(self, mass_kg: float, g: float, n: int = 4) -> float:
        """|w| at which n propellers carry m g with the polynomial (25)."""
        f = lambda a: n * float(self.thrust(a)) - mass_kg * g  # noqa: E731
        hi = 1.0
        while f(hi) < 0:
            hi *= 2.0
            if hi > 1e9:
                raise ValueError("thrust polynomial cannot carry the vehicle's weight")
        return brent_root(f, 0.0, hi, xtol=1e-9, rtol=1e-14)


def brent_root(f, xa: float, xb: float, xtol: float = 2e-12, rtol: float = 4 * 2.0 ** -52,
               maxiter: int = 100) -> float:
    """A root of f in [xa, xb] (f(xa), f(xb) of opposite signs) by Brent's method: inverse
    quadratic interpolation or the secant where it steps well inside the bracket,
    bisection otherwise, to |step| < (xtol + rtol |x|) / 2.

    Here so that the daemon's process need not import scipy.optimize (whose brentq it
    replaces at the vehicle's construction): it takes the same steps in the same float
    operations as scipy's (Brent 1973, in the form of scipy/optimize/Zeros/brentq.c), and
    tests/test_model.py holds it to scipy.optimize.brentq bit for bit."""
    x_prev, x_cur = float(xa), float(xb)
    f_prev, f_cur = float(f(x_prev)), float(f(x_cur))
    if f_prev * f_cur > 0:
        raise ValueError("brent_root: f(xa) and f(xb) must have opposite signs")
    if f_prev == 0:
        return x_prev
    if f_cur == 0:
        return x_cur
    x_blk = f_blk = s_prev = s_cur = 0.0
    for _ in range(maxiter):
        if f_prev != 0 and f_cur != 0 and (math.copysign(1.0, f_prev)
                                           != math.copysign(1.0, f_cur)):
            x_blk, f_blk = x_prev, f_prev        # the bracket's other end
            s_prev = s_cur = x_cur - x_prev
        if abs(f_blk) < abs(f_cur):              # x_cur: the better of the two ends
            x_prev, x_cur, x_blk = x_cur, x_blk, x_cur
            f_prev, f_cur, f_blk = f_cur, f_blk, f_cur
        delta = (xtol + rtol * abs(x_cur)) / 2
        s_bis = (x_blk - x_cur) / 2
        if f_cur == 0 or abs(s_bis) < delta:
            return x_cur
        if abs(s_prev) > delta and abs(f_cur) < abs(f_prev):
            if x_prev == x_blk:                  # the secant
                s_try = -f_cur * (x_cur - x_prev) / (f_cur - f_prev)
            else:                                # inverse quadratic interpolation
                d_prev = (f_prev - f_cur) / (x_prev - x_cur)
                d_blk = (f_blk - f_cur) / (x_blk - x_cur)
                s_try = -f_cur * (f_blk * d_blk - f_prev * d_prev) / (
                    d_blk * d_prev * (f_blk - f_prev))
            if 2 * abs(s_try) < min(abs(s_prev), 3 * abs(s_bis) - delta):
                s_prev, s_cur = s_cur, s_try     # a good short step
            else:
                s_prev = s_cur = s_bis
        else:
            s_prev = s_cur = s_bis
        x_prev, f_prev = x_cur, f_cur
        x_cur += s_cur if abs(s_cur) > delta else (delta if s_bis > 0 else -delta)
        f_cur = float(f(x_cur))
    raise RuntimeError(f"brent_root: no convergence in {maxiter} iterations")


def w_rest(params: Params, maps: PropellerMaps | None = None) -> float:
    """Rest value of |w| [rad^2/s^2] for H (21): (22) or the polynomial's hover solution."""
    maps = maps or PropellerMaps.from_params(params)
    m, g = params.vehicle.mass_kg, params.vehicle.gravity_m_s2
    if params.propeller.w_rest_rule == "eq22":
        return m * g / (4.0 * float(maps.k_f(450.0 ** 2)))  # (22), k_f at 450 rad/s
    return maps.hover_w(m, g)

