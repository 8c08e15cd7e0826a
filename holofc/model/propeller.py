"""Propeller thrust and drag maps (25)-(26) of the signed-squared spin w = wbar |wbar|.

The controller uses ||T||(w) and ||tau||(w) directly and k_f, k_m as their
derivatives at the current w (Sect. IV-A); (26) is negative in the flight range, so
its magnitude is the drag (PAPER_NOTES 2).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from holofc.params import Params

__all__ = ["PropellerMaps", "signed_square", "signed_sqrt", "w_rest"]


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
        from scipy.optimize import brentq  # at construction only

        f = lambda a: n * float(self.thrust(a)) - mass_kg * g  # noqa: E731
        hi = 1.0
        while f(hi) < 0:
            hi *= 2.0
            if hi > 1e9:
                raise ValueError("thrust polynomial cannot carry the vehicle's weight")
        return brentq(f, 0.0, hi, xtol=1e-9, rtol=1e-14)


def w_rest(params: Params, maps: PropellerMaps | None = None) -> float:
    """Rest value of |w| [rad^2/s^2] for H (21): (22) or the polynomial's hover solution."""
    maps = maps or PropellerMaps.from_params(params)
    m, g = params.vehicle.mass_kg, params.vehicle.gravity_m_s2
    if params.propeller.w_rest_rule == "eq22":
        return m * g / (4.0 * float(maps.k_f(450.0 ** 2)))  # (22), k_f at 450 rad/s
    return maps.hover_w(m, g)

