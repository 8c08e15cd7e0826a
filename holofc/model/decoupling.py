"""The simplified model (10)-(12) and the decoupling matrix A, drift b of (14)-(15).

With t_i = sign(w_i)||T||(|w_i|), d_i = sign(w_i)||tau_ext||(|w_i|) (25)-(26), the
body force and torque of the simplified model are

    F_B = sum sigma_i t_i Z_i,   tau_B = sum sigma_i t_i (O_i x Z_i) - d_i Z_i

(with t = k_f w, d = k_m w these are F(alpha) w and tau(alpha) w of (11)). Their
time derivatives give (14):

    A = [ R_WB/m [sigma k_f Z | sigma t dZ]                          ]
        [ I_B^-1 [sigma k_f OxZ - k_m Z | sigma t OxdZ - d dZ]       ]
    b = [ R_WB/m [omega_B]x F_B ; 0 ]         (the derivative of J_R, PAPER_NOTES 7)

with k_f = d||T||/d|w| and k_m = d||tau_ext||/d|w| at the current w (Sect. IV-A).
Everything here is preallocated: the controller calls it 500 times a second.
"""

from __future__ import annotations

import numpy as np

from holofc import native as _native_sel
from holofc.model.geometry import RotorSet, rotors_from_params
from holofc.model.propeller import PropellerMaps
from holofc.params import Params

__all__ = ["Decoupling"]


class Decoupling:
    """Evaluates (24) and A, b of (14)-(15) into preallocated arrays."""

    def __init__(self, params: Params):
        v = params.vehicle
        self.mass_kg = v.mass_kg
        self.g_W = np.array([0.0, 0.0, -v.gravity_m_s2])
        self.I_B_inv = np.diag(1.0 / np.array(v.I_B_diag_kg_m2))
        self.rotors = RotorSet(rotors_from_params(params))
        self.maps = PropellerMaps.from_params(params)
        n = self.rotors.n
        self._buf = np.zeros(12 * n + 18)
        self._views()
        self._O = self.rotors.O
        self._sigma = self.rotors.sigma
        rs = self.rotors
        # per-rotor constants as floats for the compiled update
        self._consts = [(tuple(rs.z0[:, i]), tuple(rs.y0[:, i]), tuple(rs.O_z0[:, i]),
                         tuple(rs.O_y0[:, i]), float(rs.sigma[i])) for i in range(n)]
        self._cT = tuple(float(c) for c in self.maps.c_T)
        self._cQ = tuple(float(c) * self.maps.drag_sign for c in self.maps.c_Q)
        self._IBi = tuple(float(self.I_B_inv[i, i]) for i in range(3))
        # compiled update when built (the controller's Law calls it from C); without it
        # the controller runs update() below
        self._native = self._make_native()

    def _views(self) -> None:
        """The outputs are views of one flat buffer, the layout holofc._native writes:
        A (6 x 2n) | b (6) | p_ddot_W (3) | omega_dot_B (3) | F_B (3) | tau_B (3)."""
        buf, n = self._buf, self.rotors.n
        m = 12 * n
        self.A = buf[:m].reshape(6, 2 * n)
        self.b = buf[m:m + 6]
        self.p_ddot_W = buf[m + 6:m + 9]
        self.omega_dot_B = buf[m + 9:m + 12]
        self.F_B = buf[m + 12:m + 15]
        self.tau_B = buf[m + 15:m + 18]

    # copies and pickles rebuild the views (numpy copies a view as a separate array)
    # and the compiled object
    _VIEWS = ("A", "b", "p_ddot_W", "omega_dot_B", "F_B", "tau_B")

    def __getstate__(self) -> dict:
        state = {k: v for k, v in self.__dict__.items() if k not in self._VIEWS}
        state["_native"] = state["_native"] is not None
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._views()
        self._native = self._make_native() if state["_native"] else None

    def _make_native(self):
        nat = _native_sel.native
        if nat is None:
            return None
        return nat.Decoupling([(*c[0], *c[1], *c[2], *c[3], c[4]) for c in self._consts],
                              self._cT, self._cQ, self._IBi, 1.0 / self.mass_kg, self.g_W)

    def wrench(self, alpha, w):
        """F_B and tau_B of the simplified model (10)-(11) at tilt alpha, spin w."""
        rs = self.rotors
        z, _ = rs.axes(alpha)
        st = self._sigma * self.maps.thrust(w)
        d = self.maps.drag(w)
        O_z = np.cross(self._O.T, z.T).T
        return z @ st, O_z @ st - z @ d

    def update(self, alpha, w, R_WB, omega_B) -> None:
        """Fill A, b (14)-(15) and the model accelerations (24) for this state."""
        rs = self.rotors
        c, s = np.cos(alpha), np.sin(alpha)
        z = rs.z0 * c + rs.y0 * s                 # Z_Pi(alpha)
        dz = rs.y0 * c - rs.z0 * s                # dZ_Pi/dalpha_i
        O_z = rs.O_z0 * c + rs.O_y0 * s           # O_i x Z_Pi
        O_dz = rs.O_y0 * c - rs.O_z0 * s          # O_i x dZ_Pi/dalpha_i
        maps = self.maps
        st = self._sigma * maps.thrust(w)         # sigma_i t_i
        skf = self._sigma * maps.k_f(w)           # sigma_i k_f(w_i)
        d = maps.drag(w)
        km = maps.k_m(w)
        F_B = z @ st
        tau_B = O_z @ st - z @ d
        self.F_B[:] = F_B
        self.tau_B[:] = tau_B
        Rm = R_WB * (1.0 / self.mass_kg)
        n = rs.n
        A = self.A
        A[:3, :n] = Rm @ (z * skf)
        A[:3, n:] = Rm @ (dz * st)
        A[3:, :n] = self.I_B_inv @ (O_z * skf - z * km)
        A[3:, n:] = self.I_B_inv @ (O_dz * st - dz * d)
        wx, wy, wz = omega_B
        fx, fy, fz = F_B
        self.b[:3] = Rm @ np.array([wy * fz - wz * fy, wz * fx - wx * fz, wx * fy - wy * fx])
        self.p_ddot_W[:] = self.g_W + Rm @ F_B     # (24), first row
        self.omega_dot_B[:] = self.I_B_inv @ tau_B  # (24), second row

    def update_native(self, alpha, w, R_WB, omega_B) -> None:
        """update() in C (holofc._native; tests pin the two together)."""
        self._native.update(alpha, w, R_WB, omega_B, self._buf)
