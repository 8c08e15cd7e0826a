"""Null-space cost H(w) of (21) and its gradient for (23).

h(w_i) = k_h1 tan^2(gamma1 |w_i| + gamma2)   for w_min < |w_i| <= w_rest
         k_h2 (|w_i| - w_rest)^2             for |w_i| > w_rest
gamma1 = pi / (2 (w_rest - w_min)), gamma2 = -gamma1 w_rest. h -> inf as |w| -> w_min;
below w_min, where (21) is undefined, h and its gradient are held at their value a
hair above w_min so that the controller keeps pushing |w| up and never divides by 0.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["NullspaceCost"]


class NullspaceCost:
    def __init__(self, w_min: float, w_rest: float, k_h2: float, k_h1_ratio: float = 1.0):
        if not 0 < w_min < w_rest:
            raise ValueError(f"need 0 < w_min < w_rest, got w_min={w_min}, w_rest={w_rest}")
        self.w_min = w_min
        self.w_rest = w_rest
        self.gamma1 = math.pi / (2.0 * (w_rest - w_min))
        self.gamma2 = -self.gamma1 * w_rest
        self.k_h2 = k_h2
        # k_h1 gamma1^2 = k_h2 makes h C2 at w_rest (same curvature on both sides);
        # the ratio scales the low side (params.NullspaceParams.k_h1_ratio)
        self.k_h1 = k_h1_ratio * k_h2 / self.gamma1 ** 2
        # keep the tan argument short of -pi/2 (|w| just above w_min)
        self._x_floor = -math.pi / 2 + 1e-3

    def _x(self, a):
        return np.maximum(self.gamma1 * a + self.gamma2, self._x_floor)

    def h(self, w) -> np.ndarray:
        a = np.abs(w)
        low = self.k_h1 * np.tan(self._x(a)) ** 2
        high = self.k_h2 * (a - self.w_rest) ** 2
        return np.where(a <= self.w_rest, low, high)

    def H(self, w) -> float:
        """H(w) = sum h(w_i) (21)."""
        return float(np.sum(self.h(w)))

    def grad(self, w, out: np.ndarray | None = None) -> np.ndarray:
        """dH/dw (signed: h depends on |w|)."""
        a = np.abs(w)
        x = self._x(a)
        t = np.tan(x)
        low = self.k_h1 * 2.0 * t * (1.0 + t * t) * self.gamma1
        high = 2.0 * self.k_h2 * (a - self.w_rest)
        g = np.sign(w) * np.where(a <= self.w_rest, low, high)
        if out is not None:
            out[:] = g
            return out
        return g
