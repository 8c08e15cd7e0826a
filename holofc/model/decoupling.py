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

import math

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
        # per-rotor constants as floats for update_fast
        self._consts = [(tuple(rs.z0[:, i]), tuple(rs.y0[:, i]), tuple(rs.O_z0[:, i]),
                         tuple(rs.O_y0[:, i]), float(rs.sigma[i])) for i in range(n)]
        self._cT = tuple(float(c) for c in self.maps.c_T)
        self._cQ = tuple(float(c) * self.maps.drag_sign for c in self.maps.c_Q)
        self._IBi = tuple(float(self.I_B_inv[i, i]) for i in range(3))
        self._A_rows = [[0.0] * (2 * n) for _ in range(6)]
        # compiled update when built (the controller's Law calls it from C)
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
        """update_fast() in C (holofc._native; tests pin the two together)."""
        self._native.update(alpha, w, R_WB, omega_B, self._buf)

    def update_fast(self, alpha, w, R_WB, omega_B) -> None:
        """update() on floats: the same equations, ~4x cheaper (tests pin them together).

        alpha, w: sequences of floats; R_WB: 3x3 array; omega_B: 3 floats.
        """
        # numpy scalars would make every float operation below ~10x dearer
        if isinstance(alpha, np.ndarray):
            alpha = alpha.tolist()
        if isinstance(w, np.ndarray):
            w = w.tolist()
        if isinstance(omega_B, np.ndarray):
            omega_B = omega_B.tolist()
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = R_WB.tolist()
        c3, c2, c1 = self._cT
        d3, d2, d1 = self._cQ
        ix, iy, iz = self._IBi
        im = 1.0 / self.mass_kg
        n = self.rotors.n
        rows = self._A_rows
        A0, A1, A2, A3, A4, A5 = rows
        Fx = Fy = Fz = Tx = Ty = Tz = 0.0
        for i, (z0, y0, oz0, oy0, sg) in enumerate(self._consts):
            c, s = math.cos(alpha[i]), math.sin(alpha[i])
            wi = w[i]
            a = abs(wi)
            sgn = 1.0 if wi >= 0.0 else -1.0
            st = sg * sgn * ((c3 * a + c2) * a + c1) * a          # sigma t(w), (25)
            skf = sg * ((3.0 * c3 * a + 2.0 * c2) * a + c1)       # sigma k_f(w)
            d = sgn * ((d3 * a + d2) * a + d1) * a                # d(w), (26)
            km = (3.0 * d3 * a + 2.0 * d2) * a + d1               # k_m(w)
            zx = z0[0] * c + y0[0] * s
            zy = z0[1] * c + y0[1] * s
            zz = z0[2] * c + y0[2] * s
            dzx = y0[0] * c - z0[0] * s
            dzy = y0[1] * c - z0[1] * s
            dzz = y0[2] * c - z0[2] * s
            ozx = oz0[0] * c + oy0[0] * s
            ozy = oz0[1] * c + oy0[1] * s
            ozz = oz0[2] * c + oy0[2] * s
            odx = oy0[0] * c - oz0[0] * s
            ody = oy0[1] * c - oz0[1] * s
            odz = oy0[2] * c - oz0[2] * s
            Fx += st * zx
            Fy += st * zy
            Fz += st * zz
            Tx += st * ozx - d * zx
            Ty += st * ozy - d * zy
            Tz += st * ozz - d * zz
            # columns of A (14): w_dot part (i), w_alpha part (n + i)
            ux, uy, uz = zx * skf * im, zy * skf * im, zz * skf * im
            A0[i] = r00 * ux + r01 * uy + r02 * uz
            A1[i] = r10 * ux + r11 * uy + r12 * uz
            A2[i] = r20 * ux + r21 * uy + r22 * uz
            A3[i] = ix * (ozx * skf - zx * km)
            A4[i] = iy * (ozy * skf - zy * km)
            A5[i] = iz * (ozz * skf - zz * km)
            ux, uy, uz = dzx * st * im, dzy * st * im, dzz * st * im
            j = n + i
            A0[j] = r00 * ux + r01 * uy + r02 * uz
            A1[j] = r10 * ux + r11 * uy + r12 * uz
            A2[j] = r20 * ux + r21 * uy + r22 * uz
            A3[j] = ix * (odx * st - dzx * d)
            A4[j] = iy * (ody * st - dzy * d)
            A5[j] = iz * (odz * st - dzz * d)
        self.A[:] = rows
        wx, wy, wz = omega_B
        cx, cy, cz = wy * Fz - wz * Fy, wz * Fx - wx * Fz, wx * Fy - wy * Fx
        b = self.b
        b[0] = (r00 * cx + r01 * cy + r02 * cz) * im
        b[1] = (r10 * cx + r11 * cy + r12 * cz) * im
        b[2] = (r20 * cx + r21 * cy + r22 * cz) * im
        b[3] = b[4] = b[5] = 0.0
        pdd = self.p_ddot_W
        g = self.g_W
        pdd[0] = g[0] + (r00 * Fx + r01 * Fy + r02 * Fz) * im
        pdd[1] = g[1] + (r10 * Fx + r11 * Fy + r12 * Fz) * im
        pdd[2] = g[2] + (r20 * Fx + r21 * Fy + r22 * Fz) * im
        od = self.omega_dot_B
        od[0], od[1], od[2] = ix * Tx, iy * Ty, iz * Tz
        self.F_B[:] = (Fx, Fy, Fz)
        self.tau_B[:] = (Tx, Ty, Tz)
