"""Trajectory tracking controller (16)-(23) with the dynamic extension on w.

Per step (dt = 1/500 s on the vehicle):

  p_ddd_r   = p_ddd_d + K_p1(p_dd_d - p_dd) + K_p2(p_d_d - p_d) + K_p3(p_d - p)     (18)
  e_R       = 1/2 [R^T R_d - R_d^T R]_v                                           (19)
  omega_dd_r = omega_dd_d + K_w1(omega_d_d - omega_dot) + K_w2(omega_d - omega) + K_w3 e_R (20)
  [w_dot; w_alpha] = A^+ ([p_ddd_r; omega_dd_r] - b) + (I - A^+ A) z                 (16)
  z         = -k_H [grad H(w); 0]                                                 (23)

with p_dd and omega_dot from the model (24), not from differentiated measurements,
and w integrated from w_dot (the dynamic extension: w is this object's state).
omega_d and its derivatives are expressed in the body frame through R_B^T R_d before
they are compared with omega_B (PAPER_NOTES 13); at zero error they are unchanged.

A^+ is the Moore-Penrose inverse ('unweighted', the paper) or the inverse weighted by
S = diag(w_rest I_4, I_4) ('w_rest', PAPER_NOTES 14): u = S (A S)^+ (nu - b) +
S N S^-1 z with N = I - (A S)^+ (A S), which is still a projection onto null(A), so
k_H keeps its meaning. Both are computed as u = S (zb + M^+ (nu - b - M zb)), M = A S,
zb = S^-1 z, with M^+ by Householder (LAPACK dgels in _solve_qr; in C: holofc._native).

Saturation is never silent: tilt rates beyond the servo's maximum and spins outside
[wbar_min, wbar_max] are clipped and flagged per propeller in the output and counted.
With limits=False (the ideal runs of Sect. V-A, which have no actuator limits) nothing
is clipped; the same flags and counters then say where the prototype's limits would
have been exceeded.

The spins the model is evaluated at (A, b, (24), and grad H of (23)) are the
controller's own integrated w by default; controller.spin_feedback = "measured" takes
the measured spins instead (Sect. IV-A: k_f, k_m "evaluated upon the measured w_i"),
as ControllerInput.w_meas. The dynamic extension integrates its own w either way.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from holofc import native as native_sel
from holofc.control.nullspace import NullspaceCost
from holofc.model.decoupling import Decoupling
from holofc.model.propeller import w_rest as compute_w_rest
from holofc.params import Gains, Params
from holofc.slotstate import Slotted

__all__ = ["Reference", "ControllerInput", "ControlOutput", "TrackingController",
           "SAT_SPIN_LOW", "SAT_SPIN_HIGH", "SAT_TILT_RATE", "SAT_RANK", "SAT_NONFINITE"]

# bits of ControlOutput.saturation
SAT_SPIN_LOW = 1
SAT_SPIN_HIGH = 2
SAT_TILT_RATE = 4
SAT_RANK = 8
SAT_NONFINITE = 16


def _v3() -> np.ndarray:
    return np.zeros(3)


@dataclass(slots=True)
class Reference(Slotted):
    """Desired trajectory sample: p_d and 3 derivatives (W), R_d and omega_d with 2
    derivatives (omega_d = [R_d^T R_d_dot]_v, in the desired frame)."""

    p_W: np.ndarray = field(default_factory=_v3)
    v_W: np.ndarray = field(default_factory=_v3)
    a_W: np.ndarray = field(default_factory=_v3)
    j_W: np.ndarray = field(default_factory=_v3)
    R_WD: np.ndarray = field(default_factory=lambda: np.eye(3))
    omega_D: np.ndarray = field(default_factory=_v3)
    omega_dot_D: np.ndarray = field(default_factory=_v3)
    omega_ddot_D: np.ndarray = field(default_factory=_v3)


@dataclass(slots=True)
class ControllerInput(Slotted):
    """Estimated state the controller needs (Sect. III-D, items 1-2) and the tilt
    angles it evaluates A, b and (24) at (alpha_des in the paper's scheme, IV-C)."""

    p_W: np.ndarray = field(default_factory=_v3)
    v_W: np.ndarray = field(default_factory=_v3)
    R_WB: np.ndarray = field(default_factory=lambda: np.eye(3))
    omega_B: np.ndarray = field(default_factory=_v3)
    alpha_rad: np.ndarray = field(default_factory=lambda: np.zeros(4))
    # measured spins as signed squares [rad^2/s^2] (spin_feedback = "measured")
    w_meas: np.ndarray = field(default_factory=lambda: np.zeros(4))


@dataclass(slots=True)
class ControlOutput(Slotted):
    """What one step produces. The arrays are reused by the next step: copy to keep."""

    w: np.ndarray = field(default_factory=lambda: np.zeros(4))        # signed squares
    w_dot: np.ndarray = field(default_factory=lambda: np.zeros(4))
    w_alpha: np.ndarray = field(default_factory=lambda: np.zeros(4))  # tilt rates [rad/s]
    e_P_W: np.ndarray = field(default_factory=_v3)                    # p_d - p
    e_R: np.ndarray = field(default_factory=_v3)                      # (19)
    H: float = 0.0
    saturation: int = 0                                               # SAT_* bits
    spin_saturated: np.ndarray = field(default_factory=lambda: np.zeros(4, dtype=bool))
    tilt_rate_saturated: np.ndarray = field(default_factory=lambda: np.zeros(4, dtype=bool))


@dataclass
class SaturationCounters:
    spin_low: int = 0
    spin_high: int = 0
    tilt_rate: int = 0
    rank: int = 0
    nonfinite: int = 0


class TrackingController:
    """The control law (16)-(23). Gains are an immutable object swapped between steps."""

    def __init__(self, params: Params, gains: Gains | None = None, limits: bool = True):
        self.params = params
        self.limits = limits          # False: flag, never clip (the ideal runs)
        self.use_measured_spin = params.controller.spin_feedback == "measured"
        self.model = Decoupling(params)
        pp = params.propeller
        self.w_rest = compute_w_rest(params, self.model.maps)
        self.w_min = pp.wbar_min_rad_s ** 2
        self.w_max = pp.wbar_max_rad_s ** 2
        ns = params.nullspace
        assert ns is not None          # Params.__post_init__ fills it from the presets
        self._law = None
        self.cost = NullspaceCost(self.w_min, self.w_rest, ns.k_h2, ns.k_h1_ratio)
        self.sigma = np.array(pp.spin_sign)
        # controller.tilt_rate_clip False (the paper's controller): no clip, and so no flag
        # either (the compiled law clips and flags at one bound: here +inf)
        self.tilt_rate_max = (params.actuators.tilt_rate_max_rad_s
                              if params.controller.tilt_rate_clip else math.inf)
        n = self.model.rotors.n
        self.n = n
        w_scale = self.w_rest if params.controller.weighting == "w_rest" else 1.0
        self.S = np.concatenate([np.full(n, w_scale), np.ones(n)])
        self.S_inv = 1.0 / self.S
        self.counters = SaturationCounters()
        self.out = ControlOutput()
        gains = gains if gains is not None else params.gains
        assert gains is not None        # Params.__post_init__ fills it from the presets
        self._gains = gains
        self._K = self._gain_arrays(self._gains)
        # preallocated work arrays
        self._nu = np.zeros(6)
        self._zb = np.zeros(2 * n)
        self._s_inv_w = 1.0 / w_scale
        self.sigma_l = self.sigma.tolist()
        self._nu_b = np.zeros(6)
        self._rhs = np.zeros(2 * n)
        self._u = np.zeros(2 * n)
        # the compiled law when built (Law.step = _law_inputs in C, its solve
        # holofc._native.weighted_solve = _solve_qr); else the numpy definition below
        self._law = self._make_law()
        self.reset()

    # -- gains ---------------------------------------------------------------------------
    @property
    def gains(self) -> Gains:
        return self._gains

    def set_gains(self, gains: Gains) -> None:
        """Swap the gains; takes effect at the next step (one reference assignment)."""
        arrays = self._gain_arrays(gains)
        if self._law is not None:
            self._law.set_gains(self._flat_gains(arrays))
        self._gains, self._K = gains, arrays

    @staticmethod
    def _flat_gains(K: tuple) -> list[float]:
        return [float(v) for k in K[:6] for v in k] + [K[6]]

    @property
    def cost(self) -> NullspaceCost:
        """H of (21); assigning a new NullspaceCost takes effect at the next step."""
        return self._cost

    @cost.setter
    def cost(self, cost: NullspaceCost) -> None:
        self._cost = cost
        law = getattr(self, "_law", None)
        if law is not None:
            law.set_cost(*self._cost_consts(cost))

    @staticmethod
    def _cost_consts(c: NullspaceCost) -> tuple:
        return (c.w_rest, c.k_h1, c.k_h2, c.gamma1, c.gamma2, c._x_floor)

    # copies and pickles rebuild the compiled law (its Decoupling is the model's)
    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_law"] = state["_law"] is not None
        return state

    def __setstate__(self, state: dict) -> None:
        state = dict(state)
        w = state.pop("w", None)  # a pickle from before w lived in out.w
        self.__dict__.update(state)
        if w is not None:
            self.out.w[:] = w
        self._law = self._make_law() if state["_law"] else None

    def _make_law(self):
        nat = native_sel.native
        if nat is None or self.model._native is None:
            return None
        law = nat.Law(self.model._native, self.S, self._s_inv_w, self._flat_gains(self._K),
                      self._cost_consts(self._cost))
        law.set_limits(self.sigma_l, self.w_min, self.w_max, self.tilt_rate_max, self.limits)
        return law

    def _gain_arrays(self, g: Gains) -> tuple:
        return (g.K_p1, g.K_p2, g.K_p3, g.K_w1, g.K_w2, g.K_w3, float(g.k_H))

    # -- state ---------------------------------------------------------------------------
    def reset(self, w0=None) -> None:
        """Start the dynamic extension at w0 (signed squares); default hover w_rest."""
        self.w = (self.sigma * self.w_rest if w0 is None else np.array(w0, dtype=float)).tolist()
        self.out.w_dot[:] = 0.0
        self.out.w_alpha[:] = 0.0

    @property
    def w(self) -> list[float]:
        """The dynamic extension's state, signed squares [rad^2/s^2]: kept in out.w (the
        compiled FlightStack step integrates it there), read as a list of floats."""
        return self.out.w.tolist()

    @w.setter
    def w(self, w) -> None:
        self.out.w[:] = w

    # -- the law -------------------------------------------------------------------------
    def step(self, dt: float, ref: Reference, x: ControllerInput) -> ControlOutput:
        """One control step; returns self.out (overwritten by the next step).

        One compiled call when holofc._native is built; else the numpy definition
        (_law_inputs, _solve_qr) and the output side below on floats.
        """
        m = self.model
        out = self.out
        w = self.w
        # the spins A, b, (24) and grad H are evaluated at (Sect. IV-A)
        w_eval = x.w_meas if self.use_measured_spin else w
        self._w_eval = w_eval
        law = self._law
        if law is not None:
            # one compiled call: the input side, the solve and the output side below
            info, sat, H = law.control(x.alpha_rad, w_eval, x.R_WB, x.omega_B, m._buf, ref.p_W,
                                       ref.v_W, ref.a_W, ref.j_W, ref.R_WD, ref.omega_D,
                                       ref.omega_dot_D, ref.omega_ddot_D, x.p_W, x.v_W,
                                       self._nu_b, self._zb, self._u, out.e_P_W, out.e_R,
                                       w, dt, out.w, out.w_dot, out.w_alpha,
                                       out.spin_saturated, out.tilt_rate_saturated)
            if info == 0:
                if sat:
                    self._count(sat)
                out.saturation = sat  # w: written into out.w
                out.H = H
                return out
        else:
            self._w_eval = np.array(w_eval, dtype=float)
            info = self._law_inputs(ref, x)
        return self._output_side(info, w, dt)

    def _output_side(self, info: int, w: list[float], dt: float) -> ControlOutput:
        """The rest of step() after the law's input side (info: the solver's): the
        least-squares path when A lost rank, then the saturation and the dynamic
        extension on floats. The compiled FlightStack step calls it when A lost rank."""
        m = self.model
        out = self.out
        n = self.n
        zb = self._zb
        sat = 0
        if info == 0:
            u = self._u.tolist()
        else:  # A lost rank (a propeller at w = 0): least squares, flagged
            M = m.A * self.S
            if np.isfinite(M).all() and np.isfinite(self._nu_b).all():
                sat |= SAT_RANK
                self.counters.rank += 1
                Mp = np.linalg.pinv(M, rcond=1e-10)
                u = ((Mp @ self._nu_b + zb - Mp @ (M @ zb)) * self.S).tolist()
            else:  # non-finite inputs (the solver said so): no SVD of NaNs, flagged below
                u = [math.nan] * (2 * n)
        w_dot = u[:n]
        w_alpha = u[n:]
        if not all(map(math.isfinite, u)):
            sat |= SAT_NONFINITE
            self.counters.nonfinite += 1
            w_dot = [0.0] * n
            w_alpha = [0.0] * n
        # tilt-rate saturation (servo maximum speed, Sect. IV-A)
        tr_max = self.tilt_rate_max
        tr_flags = out.tilt_rate_saturated
        any_tr = False
        clip = self.limits
        for i in range(n):
            a = w_alpha[i]
            if a > tr_max or a < -tr_max:
                if clip:
                    w_alpha[i] = tr_max if a > 0 else -tr_max
                tr_flags[i] = any_tr = True
            else:
                tr_flags[i] = False
        if any_tr:
            sat |= SAT_TILT_RATE
            self.counters.tilt_rate += 1
        # dynamic extension: integrate w, keep each spin on its side and in range
        sp_flags = out.spin_saturated
        lo_any = hi_any = False
        w_new = [0.0] * n
        for i in range(n):
            sg = self.sigma_l[i]
            mag = sg * (w[i] + w_dot[i] * dt)
            sp_flags[i] = False
            if mag < self.w_min:
                lo_any = sp_flags[i] = True
                if clip:
                    mag = self.w_min
            elif mag > self.w_max:
                hi_any = sp_flags[i] = True
                if clip:
                    mag = self.w_max
            w_new[i] = sg * mag
            if sp_flags[i] and clip:
                w_dot[i] = (w_new[i] - w[i]) / dt
        if lo_any:
            sat |= SAT_SPIN_LOW
            self.counters.spin_low += 1
        if hi_any:
            sat |= SAT_SPIN_HIGH
            self.counters.spin_high += 1
        self.w = w_new
        out.w[:] = w_new
        out.w_dot[:] = w_dot
        out.w_alpha[:] = w_alpha
        out.saturation = sat
        out.H = self.cost.H(np.array(w_new)) if self._law is None else self._law.H(w_new)
        return out

    def _count(self, sat: int) -> None:
        c = self.counters
        if sat & SAT_NONFINITE:
            c.nonfinite += 1
        if sat & SAT_TILT_RATE:
            c.tilt_rate += 1
        if sat & SAT_SPIN_LOW:
            c.spin_low += 1
        if sat & SAT_SPIN_HIGH:
            c.spin_high += 1

    def _law_inputs(self, ref: Reference, x: ControllerInput) -> int:
        """(16)-(20), (23) up to the solve, in numpy: A, b, (24) into the model, nu - b,
        S^-1 z and u into self._nu_b, self._zb, self._u, e_P and e_R into self.out.
        Returns the solver's info. holofc._native.Law.step is the same law in C."""
        Kp1, Kp2, Kp3, Kw1, Kw2, Kw3 = (np.asarray(k) for k in self._K[:6])
        k_H = self._K[6]
        m = self.model
        n = self.n
        w = self._w_eval
        R = x.R_WB
        m.update(x.alpha_rad, w, R, x.omega_B)
        # (18): position, with p_dd from (24)
        e_p = ref.p_W - x.p_W
        nu = self._nu
        nu[:3] = ref.j_W + Kp1 * (ref.a_W - m.p_ddot_W) + Kp2 * (ref.v_W - x.v_W) + Kp3 * e_p
        # (19)-(20): orientation on SO(3); omega_d and derivatives expressed in B
        R_BD = R.T @ ref.R_WD
        E = R_BD - R_BD.T
        e_R = 0.5 * np.array([E[2, 1], E[0, 2], E[1, 0]])
        nu[3:] = (R_BD @ ref.omega_ddot_D + Kw1 * (R_BD @ ref.omega_dot_D - m.omega_dot_B)
                  + Kw2 * (R_BD @ ref.omega_D - x.omega_B) + Kw3 * e_R)
        # (23): z = -k_H [grad H; 0], and its weighted image S^-1 z
        zb = self._zb
        zb[:n] = -k_H * self.cost.grad(w) * self._s_inv_w
        # (16) with weighting S
        np.subtract(nu, m.b, out=self._nu_b)
        self.out.e_P_W[:] = e_p
        self.out.e_R[:] = e_R
        return self._solve_qr(m.A, self.S, self._nu_b, zb, self._u)

    def _solve_qr(self, A, S, nu_b, zb, u_out) -> int:
        """(16) with the weighting S: M = A S, u = S (zb + M^+ (nu - b - M zb)), the
        minimum-norm solution by a Householder factorization (LAPACK dgels: M = L Q).
        Householder rather than a Cholesky of M M^T, which squares the condition number
        (~3e6 for the paper's unweighted inverse). Returns 0 (solved into u_out) or
        j + 1 when |L_jj| < 1e-10 max|L_kk| (A lost rank). holofc._native.weighted_solve
        is the same computation in C (a QR of M^T)."""
        M = A * S
        rhs = self._rhs
        rhs[:6] = nu_b - M @ zb
        from scipy.linalg.lapack import dgels  # here: the compiled path never needs scipy

        lq, x, info = dgels(M, rhs)
        d = np.abs(np.diag(lq))
        low = np.flatnonzero(~(d >= 1e-10 * d.max()))
        if info != 0 or low.size:
            return int(low[0]) + 1 if low.size else int(abs(info))
        np.multiply(x + zb, S, out=u_out)
        return 0

    def H(self) -> float:
        return self.cost.H(self.w)

