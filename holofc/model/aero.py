"""Second-order rotor aerodynamics (6)-(9): hub force F_H and rolling moment tau_R.

The paper neglects them after showing ||T||/||F_H|| ~ 600 and ||tau_ext||/||tau_R||
~ 30 along the eight-shape (Fig. 5); the simulator can include them
(`aero.enabled`) to check that claim. Directions are not given by the paper: F_H
opposes the rotor's in-plane velocity; tau_R acts about that velocity's direction,
with the sign of the spin (the advancing blade lifts more).
"""

from __future__ import annotations

import math

import numpy as np

from holofc.params import AeroParams

__all__ = ["RotorAero"]


class RotorAero:
    def __init__(self, p: AeroParams):
        self.p = p
        self.area_m2 = math.pi * p.radius_m ** 2

    def inflow_velocity(self, thrust_N, v_inplane_m_s):
        """v1 of (6) [m/s] (momentum theory's sign, PAPER_NOTES 17)."""
        p = self.p
        T = np.abs(thrust_N)
        V = np.asarray(v_inplane_m_s, dtype=float)
        c = T / (2 * p.air_density_kg_m3 * self.area_m2)
        return np.sqrt(-V * V / 2 + np.sqrt((V * V / 2) ** 2 + c * c))

    def coefficients(self, thrust_N, wbar_rad_s, v_inplane_m_s, v_axial_m_s):
        """(||F_H||, ||tau_R||) per rotor from (6)-(9); arrays of equal length."""
        p = self.p
        rho, A, R = p.air_density_kg_m3, self.area_m2, p.radius_m
        T = np.abs(thrust_N)
        V = np.asarray(v_inplane_m_s, dtype=float)
        # (6), inflow velocity, with momentum theory's sign (PAPER_NOTES 17): T = 2 rho A
        # v1 sqrt(V^2 + v1^2) gives v1^4 + V^2 v1^2 - (T / 2 rho A)^2 = 0, whose positive
        # root has -V^2/2 under the outer root (the paper prints +V^2/2, which makes v1
        # grow with V instead of falling from sqrt(T / 2 rho A) at hover)
        v1 = self.inflow_velocity(T, V)
        tip = np.maximum(np.abs(wbar_rad_s) * R, 1e-9)
        lam = (v1 - v_axial_m_s) / tip            # (8)
        mu = V / tip
        sa = p.solidity * p.lift_slope
        C_H = sa * (mu * p.drag_coefficient / (4 * p.lift_slope)
                    + 0.25 * lam * mu * (p.pitch_root_rad - p.twist_rad / 2))        # (7)
        C_R = sa * (-mu * (p.pitch_root_rad / 6 - p.twist_rad / 8 - lam / 8))       # (9)
        q = rho * A * tip * tip
        return np.abs(C_H) * q, np.abs(C_R) * q * R

    def body_wrench(self, model, body, alpha, wbar, z, y):
        """Force and torque on the body (F_B) from all rotors, for VehicleModel."""
        rs = model.rotors
        v_B = body.R_WB.T @ body.v_W
        # velocity of each rotor hub in F_B: v_B + omega x O_i
        v_hub = v_B[:, None] + np.cross(body.omega_B, rs.O.T).T
        vx = np.einsum("ij,ij->j", v_hub, rs.x)
        vy = np.einsum("ij,ij->j", v_hub, y)
        vz = np.einsum("ij,ij->j", v_hub, z)
        V = np.hypot(vx, vy)
        thrust = model.thrust_N(wbar)
        F_H, tau_R = self.coefficients(thrust, wbar, V, vz)
        with np.errstate(invalid="ignore", divide="ignore"):
            ux = np.where(V > 1e-9, vx / V, 0.0)
            uy = np.where(V > 1e-9, vy / V, 0.0)
        dir_B = rs.x * ux + y * uy                  # in-plane unit velocity, in F_B
        force = -(dir_B * F_H).sum(axis=1)
        torque = (dir_B * (np.sign(wbar) * tau_R)).sum(axis=1) + np.cross(
            rs.O.T, (-(dir_B * F_H)).T).sum(axis=0)
        return force, torque
