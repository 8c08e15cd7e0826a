"""Propeller groups as data, and the matrices of the simplified model computed from them.

Each propeller group is a :class:`Rotor` record (STYLE 2): its origin O_Pi and tilt
axis X_Pi in F_B, its thrust axis Z_Pi at alpha = 0 and its spin sign. The paper's
layout (Sect. II-A) is ^B R_Pi = R_Z((i-1) pi/2) R_X(alpha_i), ^B O_Pi =
R_Z((i-1) pi/2) [L 0 0]^T; F(alpha), tau(alpha) of (11) and A, b of (14)-(15) follow
from the records, and the tests compare them with (11) written out by hand.

Thrust of propeller i along Z_Pi is sigma_i t(w_i) with t = sign(w)||T||(|w|) (25)
and sigma_i its spin sign (PAPER_NOTES 1); its drag torque on the body is
-d(w_i) Z_Pi with d = sign(w)||tau_ext||(|w|) (26). With t = k_f w, d = k_m w this is
exactly (11).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from holofc.params import Params

__all__ = ["Rotor", "rotors_from_params", "RotorSet"]


@dataclass(frozen=True)
class Rotor:
    """One propeller group P_i, in the body frame F_B."""

    position_B_m: tuple[float, float, float]  # ^B O_Pi
    tilt_axis_B: tuple[float, float, float]   # X_Pi (unit)
    thrust_axis0_B: tuple[float, float, float]  # Z_Pi at alpha_i = 0 (unit, normal to X_Pi)
    spin_sign: float                          # sigma_i: sign of wbar_i in hover
    thrust_scale: float = 1.0                 # true thrust / map (25): the simulator's
                                              # model mismatch (holofc.sim.plant.realism)


def rotors_from_params(params: Params) -> tuple[Rotor, ...]:
    """The paper's plus layout: group i at R_Z((i-1) pi/2) [L 0 0] (Sect. II-A)."""
    L = params.vehicle.arm_length_m
    out = []
    for i, sigma in enumerate(params.propeller.spin_sign):
        psi = i * math.pi / 2
        c, s = round(math.cos(psi), 15), round(math.sin(psi), 15)
        out.append(Rotor((L * c, L * s, 0.0), (c, s, 0.0), (0.0, 0.0, 1.0), float(sigma)))
    return tuple(out)


class RotorSet:
    """Per-rotor constant vectors as 3x4 arrays, and the alpha-dependent axes.

    Z_Pi(alpha) = cos(alpha) n + sin(alpha) (x cross n) is R_X(alpha) applied in the
    group's frame (Rodrigues with x normal to n).
    """

    def __init__(self, rotors: tuple[Rotor, ...]):
        self.rotors = rotors
        self.n = len(rotors)
        self.O = np.array([r.position_B_m for r in rotors]).T          # 3 x n
        self.x = np.array([r.tilt_axis_B for r in rotors]).T
        self.z0 = np.array([r.thrust_axis0_B for r in rotors]).T
        if np.any(np.abs(np.einsum("ij,ij->j", self.x, self.z0)) > 1e-12):
            raise ValueError("each rotor's thrust axis must be normal to its tilt axis")
        self.y0 = np.cross(self.x.T, self.z0.T).T                        # x cross n
        self.O_z0 = np.cross(self.O.T, self.z0.T).T
        self.O_y0 = np.cross(self.O.T, self.y0.T).T
        self.sigma = np.array([r.spin_sign for r in rotors])
        self.thrust_scale = np.array([r.thrust_scale for r in rotors])

    def axes(self, alpha: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Z_Pi(alpha) and dZ_Pi/dalpha_i, each 3 x n, in F_B."""
        c, s = np.cos(alpha), np.sin(alpha)
        return self.z0 * c + self.y0 * s, self.y0 * c - self.z0 * s

    def R_BP(self, alpha: np.ndarray) -> np.ndarray:
        """^B R_Pi for every group: n x 3 x 3 with columns X_Pi, Y_Pi, Z_Pi."""
        z, dz = self.axes(alpha)
        # Y_Pi = Z_Pi x X_Pi ; with Z = c n + s (x cross n): Y = -dZ/dalpha
        out = np.empty((self.n, 3, 3))
        out[:, :, 0] = self.x.T
        out[:, :, 1] = -dz.T
        out[:, :, 2] = z.T
        return out

    def allocation(self, alpha: np.ndarray, k_f: float, k_m: float) -> tuple[np.ndarray,
                                                                            np.ndarray]:
        """F(alpha) and tau(alpha) of (11) for constant k_f, k_m: 3 x n each."""
        z, _ = self.axes(alpha)
        c, s = np.cos(alpha), np.sin(alpha)
        O_z = self.O_z0 * c + self.O_y0 * s
        F = k_f * z * self.sigma
        tau = k_f * O_z * self.sigma - k_m * z
        return F, tau
