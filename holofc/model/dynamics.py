"""Complete 5-body dynamics (1)-(5): body B plus four propeller groups P_i.

The tilt angles alpha_i and spins wbar_i are prescribed joint motions (the servo and
motor models, or the ideal actuators, give alpha_dot, alpha_ddot and wbar_dot); this
module computes the body's accelerations from them, including the propeller groups'
inertia, their gyroscopic coupling and the reactions of tilt and spin accelerations.

Derivation (PAPER_NOTES 11). F_Pi does not spin with the propeller; it turns with
Omega_i = R_i^T omega_B + [alpha_dot_i 0 0]^T (R_i = ^B R_Pi). The propeller's rate
in F_Pi is omega_Pi = Omega_i + [0 0 wbar_i]^T and, I_P being axisymmetric about
Z_Pi, its angular momentum in F_Pi is h_i = I_P omega_Pi. Euler's equation in the
rotating frame F_Pi gives the torque tau_Pi that the body applies to the group,

    tau_Pi = I_P d/dt(omega_Pi) + Omega_i x (I_P omega_Pi) - tau_ext_i            (1')

(the paper's (1) writes omega_Pi x I_P omega_Pi, which has the wrong size and sign
for a tilting, spinning rotor), with d/dt(omega_Pi) = R_i^T omega_B_dot
- [alpha_dot_i e_x]x R_i^T omega_B + [alpha_ddot_i 0 wbar_dot_i]^T. Putting (1') into
(4) and moving omega_B_dot to the left:

    J(alpha) omega_B_dot = -omega_B x I_B omega_B + sum_i f_i O_i x Z_i - sum_i R_i r_i
    J(alpha) = I_B + sum_i R_i I_P R_i^T
    r_i = I_P(-[alpha_dot_i e_x]x R_i^T omega_B + [alpha_ddot_i 0 wbar_dot_i]^T)
          + Omega_i x h_i - tau_ext_i

and (5) for the translation. The total angular momentum about O_B,
L = J omega_B + sum_i R_i I_P [alpha_dot_i 0 wbar_i]^T, is conserved when no external
torque acts; the tests check it. I_B is taken to include the groups' masses at O_Pi
(the paper lumps the tilt mechanism into B and puts each group's barycenter at O_Pi).

Thrust f_i = sigma_i sign(w_i)||T||(|w_i|) along Z_Pi with w_i = wbar_i|wbar_i| (3),
(25); drag tau_ext_i = -sign(omega_Piz)||tau_ext||(omega_Piz^2) about Z_Pi (2), (26).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from holofc.model.geometry import RotorSet, rotors_from_params
from holofc.model.propeller import PropellerMaps
from holofc.params import Params

__all__ = ["BodyState", "VehicleModel", "JointMotion"]


@dataclass
class JointMotion:
    """Prescribed joint motion over an integration step (all arrays of 4)."""

    alpha_dot: np.ndarray
    alpha_ddot: np.ndarray
    wbar_dot: np.ndarray


@dataclass
class BodyState:
    """Configuration and velocity of the rigid body (world frame W, body frame B)."""

    p_W: np.ndarray
    v_W: np.ndarray
    R_WB: np.ndarray
    omega_B: np.ndarray


class VehicleModel:
    """Mass, inertias, rotor records and propeller maps; pure functions of the state."""

    def __init__(self, params: Params, aero=None, rotors: RotorSet | None = None):
        v = params.vehicle
        self.params = params
        self.mass_kg = v.mass_kg
        self.g_W = np.array([0.0, 0.0, -v.gravity_m_s2])
        self.I_B = np.diag(v.I_B_diag_kg_m2)
        self.I_P = np.array(v.I_P_diag_kg_m2)
        if abs(self.I_P[0] - self.I_P[1]) > 1e-15:
            raise ValueError("vehicle.I_P_diag_kg_m2: the propeller group must be axisymmetric "
                             "about Z_Pi (I_xx == I_yy)")
        # rotors: the records as built from params, or given (a realism profile's shifted
        # centre of mass and per-propeller thrust errors, holofc.sim.plant.realism)
        self.rotors = rotors if rotors is not None else RotorSet(rotors_from_params(params))
        self.maps = PropellerMaps.from_params(params)
        self.aero = aero  # optional hub force / rolling moment (6)-(9)

    # -- pieces shared by the dynamics and the momentum bookkeeping ---------------------
    def total_inertia(self, z: np.ndarray) -> np.ndarray:
        """J(alpha) = I_B + sum R_i I_P R_i^T = I_B + 4 I_xx I + (I_zz - I_xx) Z Z^T."""
        Ixx, _, Izz = self.I_P
        return self.I_B + self.rotors.n * Ixx * np.eye(3) + (Izz - Ixx) * (z @ z.T)

    def angular_momentum_B(self, omega_B, alpha, alpha_dot, wbar) -> np.ndarray:
        """L about O_B in F_B: J omega_B + sum R_i I_P [alpha_dot 0 wbar]^T."""
        z, _ = self.rotors.axes(alpha)
        Ixx, _, Izz = self.I_P
        return (self.total_inertia(z) @ omega_B + Ixx * (self.rotors.x @ alpha_dot)
                + Izz * (z @ wbar))

    def tilt_jump_domega(self, alpha, delta_alpha_dot) -> np.ndarray:
        """Body-rate jump that conserves L when alpha_dot jumps (a servo command step)."""
        z, _ = self.rotors.axes(alpha)
        return -np.linalg.solve(self.total_inertia(z),
                                self.I_P[0] * (self.rotors.x @ delta_alpha_dot))

    def solve_inertia(self, alpha, b) -> np.ndarray:
        """J(alpha)^-1 b: the body-rate change of an angular impulse b (body frame)."""
        z, _ = self.rotors.axes(alpha)
        return np.linalg.solve(self.total_inertia(z), b)

    def thrust_N(self, wbar):
        """f_i along Z_Pi (3), (25) (times each rotor's thrust_scale, 1 unless a
        realism profile says otherwise)."""
        rs = self.rotors
        return rs.sigma * rs.thrust_scale * self.maps.thrust(wbar * np.abs(wbar))

    # -- the dynamics -------------------------------------------------------------------
    def accelerations(self, body: BodyState, alpha, wbar, joints: JointMotion,
                      external_force_W=None, external_torque_B=None):
        """p_ddot (W) and omega_B_dot (B) of the complete model (1)-(5).

        Returns (p_ddot_W, omega_dot_B).
        """
        rs = self.rotors
        Ixx, Iyy, Izz = self.I_P
        omega = body.omega_B
        z, dz = rs.axes(alpha)
        y = -dz                                          # Y_Pi = Z_Pi x X_Pi
        x = rs.x
        # Omega_i in F_Pi: (X.omega + alpha_dot, Y.omega, Z.omega)
        wx = omega @ x
        wy = omega @ y
        wz = omega @ z
        Ox = wx + joints.alpha_dot
        Oy = wy
        Oz = wz
        wPz = Oz + wbar                                  # omega_Piz, the propeller's own rate
        hx, hy, hz = Ixx * Ox, Iyy * Oy, Izz * wPz       # h_i = I_P omega_Pi
        gx = Oy * hz - Oz * hy                           # Omega_i x h_i
        gy = Oz * hx - Ox * hz
        gz = Ox * hy - Oy * hx
        tau_ext_z = -self.maps.drag(wPz * np.abs(wPz))   # (2) with (26)
        ad = joints.alpha_dot
        r_x = Ixx * joints.alpha_ddot + gx
        r_y = Iyy * ad * wz + gy
        r_z = -Izz * ad * wy + Izz * joints.wbar_dot + gz - tau_ext_z
        f = self.thrust_N(wbar)                          # (3), (25)
        O_z = np.cross(rs.O.T, z.T).T
        torque = (-np.cross(omega, self.I_B @ omega) + O_z @ f
                  - (x @ r_x + y @ r_y + z @ r_z))
        force_B = z @ f
        if self.aero is not None:
            fa_B, ta_B = self.aero.body_wrench(self, body, alpha, wbar, z, y)
            force_B = force_B + fa_B
            torque = torque + ta_B
        if external_torque_B is not None:
            torque = torque + external_torque_B
        omega_dot = np.linalg.solve(self.total_inertia(z), torque)
        p_ddot = self.g_W + (body.R_WB @ force_B) / self.mass_kg      # (5)
        if external_force_W is not None:
            p_ddot = p_ddot + external_force_W / self.mass_kg
        return p_ddot, omega_dot
