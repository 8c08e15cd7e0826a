"""The complete model of dynamics.py unrolled into scalar Python, for the simulator.

numpy pays about a microsecond per call on 3- and 4-vectors, and the right-hand
side of (1')-(5) needs ~60 such calls: this module computes the very same equations
(see dynamics.py for the derivation) with floats, about 5x faster. It is checked
against VehicleModel.accelerations to 1e-12 in tests/test_model.py; change both or
neither.
"""

from __future__ import annotations

import math

from holofc.model.dynamics import VehicleModel

__all__ = ["ScalarDynamics"]


class ScalarDynamics:
    """Right-hand side of the body equations with prescribed joint motion, on floats."""

    def __init__(self, model: VehicleModel):
        rs = model.rotors
        self.n = rs.n
        # one flat tuple of floats per rotor: X_Pi, z0, y0, O x z0, O x y0, and the
        # thrust's factor sigma_i (times the rotor's thrust_scale, 1 for the nominal model)
        self.rotors = [
            tuple(float(v) for v in (*rs.x[:, i], *rs.z0[:, i], *rs.y0[:, i],
                                     *rs.O_z0[:, i], *rs.O_y0[:, i],
                                     rs.sigma[i] * rs.thrust_scale[i]))
            for i in range(rs.n)]
        self.Ixx, self.Iyy, self.Izz = (float(v) for v in model.I_P)
        self.IBx, self.IBy, self.IBz = (float(model.I_B[i, i]) for i in range(3))
        if any(abs(model.I_B[i, j]) > 0 for i in range(3) for j in range(3) if i != j):
            raise ValueError("ScalarDynamics assumes a diagonal I_B (principal axes)")
        self.inv_m = 1.0 / model.mass_kg
        self.g = -float(model.g_W[2])
        self.cT = tuple(float(c) for c in model.maps.c_T)
        self.cQ = tuple(float(c) * model.maps.drag_sign for c in model.maps.c_Q)

    def rhs(self, y: list, alpha_dot: list, alpha_ddot: list, wbar_dot: list,
            out: list) -> None:
        """Fill out[0:13] with (v_W, p_ddot_W, q_dot, omega_dot_B) for state y (list).

        y: p(3) v(3) q(4) omega(3) alpha(4) wbar(4) ... (the Plant's layout).
        """
        qw, qx, qy, qz = y[6], y[7], y[8], y[9]
        wx, wy, wz = y[10], y[11], y[12]
        Ixx, Iyy, Izz = self.Ixx, self.Iyy, self.Izz
        c3, c2, c1 = self.cT
        d3, d2, d1 = self.cQ
        Fx = Fy = Fz = 0.0
        Tx = Ty = Tz = 0.0
        Zxx = Zxy = Zxz = Zyy = Zyz = Zzz = 0.0
        i = 0
        for (X0, X1, X2, z00, z01, z02, y00, y01, y02,
             oz0, oz1, oz2, oy0, oy1, oy2, sigma) in self.rotors:
            a = y[13 + i]
            wb = y[17 + i]
            ad = alpha_dot[i]
            c, s = math.cos(a), math.sin(a)
            # Z_Pi = c z0 + s y0 ; Y_Pi = Z_Pi x X_Pi = s z0 - c y0 (= -dZ/dalpha)
            zx = z00 * c + y00 * s
            zy = z01 * c + y01 * s
            zz = z02 * c + y02 * s
            yx = z00 * s - y00 * c
            yy = z01 * s - y01 * c
            yz = z02 * s - y02 * c
            w_x = X0 * wx + X1 * wy + X2 * wz
            w_y = yx * wx + yy * wy + yz * wz
            w_z = zx * wx + zy * wy + zz * wz
            Ox = w_x + ad
            wPz = w_z + wb
            hx, hy, hz = Ixx * Ox, Iyy * w_y, Izz * wPz
            # drag (2), (26): tau_ext_z = -sign(wPz) ||tau||(wPz^2)
            aq = wPz * wPz
            tau_ext_z = -math.copysign(((d3 * aq + d2) * aq + d1) * aq, wPz)
            # r_i = I_P(-[ad e_x]x R^T w + [add 0 wbd]) + Omega x h - tau_ext
            r_x = Ixx * alpha_ddot[i] + (w_y * hz - w_z * hy)
            r_y = Iyy * ad * w_z + (w_z * hx - Ox * hz)
            r_z = Izz * (wbar_dot[i] - ad * w_y) + (Ox * hy - w_y * hx) - tau_ext_z
            # thrust (3), (25): sigma sign(w) ||T||(|w|), |w| = wbar^2
            aw = wb * wb
            f = sigma * math.copysign(((c3 * aw + c2) * aw + c1) * aw, wb)
            Tx += f * (oz0 * c + oy0 * s) - (X0 * r_x + yx * r_y + zx * r_z)
            Ty += f * (oz1 * c + oy1 * s) - (X1 * r_x + yy * r_y + zy * r_z)
            Tz += f * (oz2 * c + oy2 * s) - (X2 * r_x + yz * r_y + zz * r_z)
            Fx += f * zx
            Fy += f * zy
            Fz += f * zz
            Zxx += zx * zx
            Zxy += zx * zy
            Zxz += zx * zz
            Zyy += zy * zy
            Zyz += zy * zz
            Zzz += zz * zz
            i += 1
        IBx, IBy, IBz = self.IBx, self.IBy, self.IBz
        # - omega x I_B omega
        Tx -= wy * IBz * wz - wz * IBy * wy
        Ty -= wz * IBx * wx - wx * IBz * wz
        Tz -= wx * IBy * wy - wy * IBx * wx
        dwx, dwy, dwz = self._solve_J(Zxx, Zxy, Zxz, Zyy, Zyz, Zzz, Tx, Ty, Tz)
        # (5): p_ddot = g + R_WB F_B / m
        r00 = 1 - 2 * (qy * qy + qz * qz)
        r01 = 2 * (qx * qy - qw * qz)
        r02 = 2 * (qx * qz + qw * qy)
        r10 = 2 * (qx * qy + qw * qz)
        r11 = 1 - 2 * (qx * qx + qz * qz)
        r12 = 2 * (qy * qz - qw * qx)
        r20 = 2 * (qx * qz - qw * qy)
        r21 = 2 * (qy * qz + qw * qx)
        r22 = 1 - 2 * (qx * qx + qy * qy)
        im = self.inv_m
        out[0] = y[3]
        out[1] = y[4]
        out[2] = y[5]
        out[3] = (r00 * Fx + r01 * Fy + r02 * Fz) * im
        out[4] = (r10 * Fx + r11 * Fy + r12 * Fz) * im
        out[5] = (r20 * Fx + r21 * Fy + r22 * Fz) * im - self.g
        out[6] = -0.5 * (qx * wx + qy * wy + qz * wz)
        out[7] = 0.5 * (qw * wx + qy * wz - qz * wy)
        out[8] = 0.5 * (qw * wy + qz * wx - qx * wz)
        out[9] = 0.5 * (qw * wz + qx * wy - qy * wx)
        out[10] = dwx
        out[11] = dwy
        out[12] = dwz

    def tilt_jump(self, y: list, delta_alpha_dot: list) -> tuple[float, float, float]:
        """Body-rate jump conserving L when the tilt rates jump (VehicleModel.tilt_jump_domega):
        J(alpha) d_omega = -I_xx sum_i X_Pi d_alpha_dot_i."""
        Ixx = self.Ixx
        bx = by = bz = 0.0
        for (X0, X1, X2, *_rest), d in zip(self.rotors, delta_alpha_dot, strict=True):
            bx -= Ixx * X0 * d
            by -= Ixx * X1 * d
            bz -= Ixx * X2 * d
        return self.solve_inertia(y[13:13 + self.n], bx, by, bz)

    def solve_inertia(self, alpha: list, bx: float, by: float, bz: float):
        """J(alpha)^-1 b: the body-rate change of an angular impulse b (body frame)."""
        Zxx = Zxy = Zxz = Zyy = Zyz = Zzz = 0.0
        for (_X0, _X1, _X2, z00, z01, z02, y00, y01, y02, *_rest), a in zip(
                self.rotors, alpha, strict=True):
            c, s = math.cos(a), math.sin(a)
            zx = z00 * c + y00 * s
            zy = z01 * c + y01 * s
            zz = z02 * c + y02 * s
            Zxx += zx * zx
            Zxy += zx * zy
            Zxz += zx * zz
            Zyy += zy * zy
            Zyz += zy * zz
            Zzz += zz * zz
        return self._solve_J(Zxx, Zxy, Zxz, Zyy, Zyz, Zzz, bx, by, bz)

    def _solve_J(self, Zxx, Zxy, Zxz, Zyy, Zyz, Zzz, bx, by, bz):
        """Solve J(alpha) x = b with J = I_B + n I_xx I + (I_zz - I_xx) Z Z^T (symmetric
        3x3, by cofactors); Z Z^T is given by its six sums."""
        Ixx = self.Ixx
        base = self.n * Ixx
        k = self.Izz - Ixx
        a11 = self.IBx + base + k * Zxx
        a22 = self.IBy + base + k * Zyy
        a33 = self.IBz + base + k * Zzz
        a12, a13, a23 = k * Zxy, k * Zxz, k * Zyz
        c11 = a22 * a33 - a23 * a23
        c12 = a13 * a23 - a12 * a33
        c13 = a12 * a23 - a13 * a22
        c22 = a11 * a33 - a13 * a13
        c23 = a12 * a13 - a11 * a23
        c33 = a11 * a22 - a12 * a12
        inv_det = 1.0 / (a11 * c11 + a12 * c12 + a13 * c13)
        return ((c11 * bx + c12 * by + c13 * bz) * inv_det,
                (c12 * bx + c22 * by + c23 * bz) * inv_det,
                (c13 * bx + c23 * by + c33 * bz) * inv_det)
