"""Controller side of the tilt servos: (27) integration, 20 Hz Butterworth, Smith predictor.

Everything is stepped with an explicit dt at the controller rate (500 Hz by default) and
never reads a clock. State is kept as plain Python floats: for four channels a scalar
loop costs a few microseconds, a chain of small numpy calls several times more
(docs/servo.md, "Cost"). Outputs are written into preallocated numpy arrays that are
returned to the caller and overwritten by the next step (copy them to keep them).

SmithPredictor runs compiled when holofc._native is built (holofc.native): its state then
lives in a holofc._native.Smith, a transcription of the Python methods below, which stay
the definition and the fallback (tests/test_native.py pins the two together).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from holofc import native as _native_sel
from holofc.slotstate import Slotted

# Eq. (28), normalized: G_est(s) = (b1 s + b0) / (s^2 + a1 s + a0).
G_EST_B1 = 0.4 / 0.06
G_EST_B0 = 6.0 / 0.06
G_EST_A1 = 1.0 / 0.06
G_EST_A0 = 6.0 / 0.06


def _floats(x, n: int) -> list[float]:
    """n floats from a scalar, an ndarray or a sequence."""
    if isinstance(x, np.ndarray):
        if x.ndim == 0:
            return [float(x)] * n
        v = x.tolist()
    elif isinstance(x, (int, float)):
        return [float(x)] * n
    else:
        v = [float(e) for e in x]
    if len(v) != n:
        raise ValueError(f"expected {n} channels, got {len(v)}")
    return v


class TiltIntegrator:
    """Eq. (27): alpha_des(t) = alpha(t0) + integral of w_alpha; clipped to the end stops.

    Clipping is reported, never silent: ``clipped`` (per channel, this step) and
    ``clip_count`` (per channel, steps clipped since construction). reset() re-seeds from
    the measured angles (footnote 11).
    """

    def __init__(
        self,
        n_channels: int = 4,
        alpha_min_rad: float = -math.pi / 2,
        alpha_max_rad: float = math.pi / 2,
        clip_to_end_stops: bool = True,
        alpha0_rad=0.0,
    ) -> None:
        if not alpha_min_rad < alpha_max_rad:
            raise ValueError("TiltIntegrator: alpha_min_rad must be < alpha_max_rad")
        self.n_channels = n_channels
        self.alpha_min_rad = float(alpha_min_rad)
        self.alpha_max_rad = float(alpha_max_rad)
        self.clip_to_end_stops = clip_to_end_stops
        self.alpha_des_rad = np.zeros(n_channels)
        self.clipped = np.zeros(n_channels, dtype=bool)
        self.clip_count = np.zeros(n_channels, dtype=np.int64)
        self._a = [0.0] * n_channels
        self.reset(alpha0_rad)

    @property
    def clip_total(self) -> int:
        return int(self.clip_count.sum())

    def reset(self, alpha_meas_rad, clear_counters: bool = False) -> np.ndarray:
        """Start (27) again from the measured angles (clipped to the stops if enabled)."""
        a = _floats(alpha_meas_rad, self.n_channels)
        if self.clip_to_end_stops:
            lo, hi = self.alpha_min_rad, self.alpha_max_rad
            a = [min(max(v, lo), hi) for v in a]
        self._a = a
        self.alpha_des_rad[:] = a
        self.clipped[:] = False
        if clear_counters:
            self.clip_count[:] = 0
        return self.alpha_des_rad

    def step(self, w_alpha_rad_s, dt_s: float) -> np.ndarray:
        """alpha_des += w_alpha dt (27). Returns the internal alpha_des array."""
        if not dt_s >= 0.0:
            raise ValueError(f"TiltIntegrator.step: dt_s={dt_s} must be >= 0")
        w = _floats(w_alpha_rad_s, self.n_channels)
        a = self._a
        lo, hi = self.alpha_min_rad, self.alpha_max_rad
        clip = self.clip_to_end_stops
        flags = [False] * self.n_channels
        for i in range(self.n_channels):
            v = a[i] + w[i] * dt_s
            if clip:
                if v > hi:
                    v, flags[i] = hi, True
                elif v < lo:
                    v, flags[i] = lo, True
            a[i] = v
        self.alpha_des_rad[:] = a
        self.clipped[:] = flags
        if True in flags:
            self.clip_count += self.clipped
        return self.alpha_des_rad


def butterworth2_coefficients(fc_hz: float, fs_hz: float) -> tuple[tuple, tuple]:
    """(b0, b1, b2), (1, a1, a2) of the 2nd-order Butterworth low-pass, bilinear + prewarp.

    Same design as scipy.signal.butter(2, fc_hz, fs=fs_hz): the analog prototype
    wc^2 / (s^2 + sqrt(2) wc s + wc^2) with wc prewarped so the -3 dB point is at fc.
    """
    if not 0.0 < fc_hz < fs_hz / 2:
        raise ValueError(f"Butterworth2: need 0 < fc_hz={fc_hz} < fs_hz/2={fs_hz / 2}")
    k = math.tan(math.pi * fc_hz / fs_hz)
    k2 = k * k
    norm = 1.0 / (1.0 + math.sqrt(2.0) * k + k2)
    b0 = k2 * norm
    a1 = 2.0 * (k2 - 1.0) * norm
    a2 = (1.0 - math.sqrt(2.0) * k + k2) * norm
    return (b0, 2.0 * b0, b0), (1.0, a1, a2)


class Butterworth2(Slotted):
    """2nd-order Butterworth low-pass per channel (Sect. IV-C: 20 Hz on the measured alpha).

    Direct form II transposed; reset(value) puts every channel at steady state on value
    so a start-up does not ring.
    """

    __slots__ = ("b0", "b1", "b2", "a1", "a2", "fc_hz", "fs_hz", "n_channels", "y", "_z1",
                 "_z2", "__dict__")

    def __init__(self, fc_hz: float, fs_hz: float, n_channels: int = 4, initial=0.0) -> None:
        (self.b0, self.b1, self.b2), (_, self.a1, self.a2) = butterworth2_coefficients(
            fc_hz, fs_hz
        )
        self.fc_hz, self.fs_hz, self.n_channels = float(fc_hz), float(fs_hz), n_channels
        self.y = np.zeros(n_channels)
        self._z1 = [0.0] * n_channels
        self._z2 = [0.0] * n_channels
        self.reset(initial)

    def reset(self, value=0.0) -> None:
        v = _floats(value, self.n_channels)
        c2 = self.b2 - self.a2
        c1 = self.b1 - self.a1 + c2
        self._z1 = [c1 * x for x in v]
        self._z2 = [c2 * x for x in v]
        self.y[:] = v

    def step_floats(self, x: list[float]) -> list[float]:
        """One sample on plain floats (the allocation-light path SmithPredictor uses)."""
        b0, b1, b2, a1, a2 = self.b0, self.b1, self.b2, self.a1, self.a2
        z1, z2 = self._z1, self._z2
        y = [0.0] * len(x)
        for i, xi in enumerate(x):
            yi = b0 * xi + z1[i]
            z1[i] = b1 * xi - a1 * yi + z2[i]
            z2[i] = b2 * xi - a2 * yi
            y[i] = yi
        return y

    def step(self, x) -> np.ndarray:
        """Filter one sample per channel; returns the internal output array."""
        self.y[:] = self.step_floats(_floats(x, self.n_channels))
        return self.y


@dataclass(frozen=True)
class PidGains:
    """Outer PID C(s) of Fig. 11, on alpha (rad -> rad).

    C(s) = kp + ki/s + kd s/(tf_s s + 1), with the derivative taken on the fed-back
    (predicted) angle, not on the error, so reference steps do not kick it.
    """

    kp: float
    ki: float
    kd: float
    tf_s: float

    def __post_init__(self) -> None:
        for name in ("kp", "ki", "kd", "tf_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"PidGains.{name}={v} must be finite and >= 0")
        if self.kp == 0.0 and self.ki == 0.0:
            raise ValueError("PidGains: kp and ki cannot both be 0")


# Chosen by tools/servo_design.py (docs/servo.md, "Design of C(s)").
DEFAULT_PID = PidGains(kp=3.25, ki=30.0, kd=0.0, tf_s=0.004)


# Pade coefficients b_0..b_m of r_m(x) = p_m(x) / p_m(-x), and the largest 1-norms for
# which r_m is accurate to double precision (Higham 2005, "The scaling and squaring
# method for the matrix exponential revisited", Table 2.3 and eq. (2.1)).
_PADE = {
    3: (120.0, 60.0, 12.0, 1.0),
    5: (30240.0, 15120.0, 3360.0, 420.0, 30.0, 1.0),
    7: (17297280.0, 8648640.0, 1995840.0, 277200.0, 25200.0, 1512.0, 56.0, 1.0),
    9: (17643225600.0, 8821612800.0, 2075673600.0, 302702400.0, 30270240.0,
        2162160.0, 110880.0, 3960.0, 90.0, 1.0),
    13: (64764752532480000.0, 32382376266240000.0, 7771770303897600.0,
         1187353796428800.0, 129060195264000.0, 10559470521600.0, 670442572800.0,
         33522128640.0, 1323241920.0, 40840800.0, 960960.0, 16380.0, 182.0, 1.0),
}
_THETA = ((3, 1.495585217958292e-2), (5, 2.539398330063230e-1),
          (7, 9.504178996162932e-1), (9, 2.097847961257068e0))
_THETA13 = 5.371920351148152


def expm(a: np.ndarray) -> np.ndarray:
    """Matrix exponential e^a of a real square matrix: scaling and squaring with a
    diagonal Pade approximant of degree 3, 5, 7, 9 or 13 chosen by ||a||_1 (Higham
    2005, Algorithm 2.3, the algorithm of scipy.linalg.expm before 1.9). numpy only: the
    daemon's process (`holofc run`) loads no scipy. tests/test_servo_expm.py holds it to
    scipy.linalg.expm within 1e-12 on the servo models (the ZOH terms below)."""
    a = np.asarray(a, dtype=float)
    n = a.shape[0]
    if a.ndim != 2 or a.shape[1] != n:
        raise ValueError(f"expm: a square matrix is needed, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError("expm: the matrix has a NaN or an infinite entry")
    eye = np.eye(n)
    norm1 = float(np.abs(a).sum(axis=0).max()) if n else 0.0
    a2 = a @ a
    for m, theta in _THETA:
        if norm1 <= theta:
            b = _PADE[m]
            u = b[1] * eye
            v = b[0] * eye
            ak = eye
            for k in range(1, m // 2 + 1):   # even powers a^2k, shared by u and v
                ak = ak @ a2
                u = u + b[2 * k + 1] * ak
                v = v + b[2 * k] * ak
            u = a @ u
            return np.linalg.solve(v - u, v + u)
    # degree 13 on a / 2^s, then s squarings
    s = max(0, int(math.ceil(math.log2(norm1 / _THETA13))))
    a = a / 2.0 ** s
    a2 = a2 / 4.0 ** s
    a4 = a2 @ a2
    a6 = a4 @ a2
    b = _PADE[13]
    u = a @ (a6 @ (b[13] * a6 + b[11] * a4 + b[9] * a2)
             + b[7] * a6 + b[5] * a4 + b[3] * a2 + b[1] * eye)
    v = (a6 @ (b[12] * a6 + b[10] * a4 + b[8] * a2)
         + b[6] * a6 + b[4] * a4 + b[2] * a2 + b[0] * eye)
    r = np.linalg.solve(v - u, v + u)
    for _ in range(s):
        r = r @ r
    return r


def _zoh_terms(a1: float, a0: float, b1: float, b0: float, t_s: float):
    """(Phi, Gamma) of x' = A x + B u over t_s with u held: exact ZOH discretization,
    from e^(M t_s) with M = [[A, B], [0, 0]] (Van Loan's block form)."""
    m = np.zeros((3, 3))
    m[0, 0], m[0, 1], m[0, 2] = -a1, 1.0, b1
    m[1, 0], m[1, 2] = -a0, b0
    e = expm(m * t_s)
    return e[:2, :2], e[:2, 2]


class SmithPredictor:
    """Smith predictor with outer PID for the tilt servos (Sect. IV-C, Fig. 11).

    Per channel, at controller step k (period dt_s):

        y_m   = G_est u                 undelayed model output (prediction of alpha)
        y_d   = G_est e^{-T s} u        delayed model output
        y_fb  = y_m + B2(alpha_meas) - B2(y_d)
        u     = sat(C(s) (alpha_ref - y_fb))    sent to the servo when a sample is due

    B2 (20 Hz Butterworth) filters the measured angle and, identically, the delayed model
    branch: with a perfect model the two filtered signals cancel exactly and the loop is
    C G_est without delay; a mismatch still reaches the loop, filtered.

    The servo link transmits only at 55 Hz: the caller says with servo_sample_due whether
    this step's command is sent; in between the previous command is held, and the model
    is driven by that held command (what the servo actually receives). G_est is
    discretized exactly for a command held over each controller step; the delay T is
    split into whole steps and a fraction, handled exactly (modified z-transform).

    The model may include the servo's rate limit (model_rate_max_rad_s; None: the linear
    G_est of (28) alone) and its end stops, as ServoDynamics does: without them a large
    step makes the rate-limited servo lag the linear model and the loop overshoots
    (docs/servo.md). At the limit alpha moves at rate_max and x2 is integrated exactly, or
    held where it would push further into the limit, like ServoDynamics; a step that
    enters or leaves the limit is split into 10 substeps.

    Anti-windup (conditional integration): the integral stops while the command is
    clipped to an end stop, or the predicted servo is rate-saturated, in the direction
    the error pushes.

    With holofc._native (chosen at construction, holofc.native) the state lives in a
    compiled holofc._native.Smith and step, reset, set_gains and delayed_model_alpha_rad
    delegate to it; the state lists of the Python path (_xm1, _e, _hist, _bw, ...) can
    still be read, as a snapshot.
    """

    # the Python path's state: what the compiled object holds instead, and what copies
    # and pickles carry (in this form, whichever path made them)
    _STATE = ("_xm1", "_xm2", "_xd1", "_xd2", "_hist", "_head", "_u", "_i", "_d",
              "_yfb_prev", "_e", "_v", "_rsat")

    def __init__(
        self,
        n_channels: int = 4,
        dt_s: float = 0.002,
        delay_s: float = 0.018,
        kp: float = DEFAULT_PID.kp,
        ki: float = DEFAULT_PID.ki,
        kd: float = DEFAULT_PID.kd,
        tf_s: float = DEFAULT_PID.tf_s,
        b1: float = G_EST_B1,
        b0: float = G_EST_B0,
        a1: float = G_EST_A1,
        a0: float = G_EST_A0,
        model_rate_max_rad_s: float | None = 4.1,
        butter_fc_hz: float = 20.0,
        alpha_min_rad: float = -math.pi / 2,
        alpha_max_rad: float = math.pi / 2,
        alpha0_rad=0.0,
    ) -> None:
        if not dt_s > 0.0:
            raise ValueError(f"SmithPredictor: dt_s={dt_s} must be > 0")
        if not delay_s >= 0.0:
            raise ValueError(f"SmithPredictor: delay_s={delay_s} must be >= 0")
        if not alpha_min_rad < alpha_max_rad:
            raise ValueError("SmithPredictor: alpha_min_rad must be < alpha_max_rad")
        if not (a1 > 0.0 and a0 > 0.0 and b0 != 0.0):
            raise ValueError("SmithPredictor: G_est must be stable (a1, a0 > 0) with b0 != 0")
        if model_rate_max_rad_s is not None and not model_rate_max_rad_s > 0.0:
            raise ValueError(
                f"SmithPredictor: model_rate_max_rad_s={model_rate_max_rad_s} must be > 0"
            )
        self.n_channels = n_channels
        self.dt_s = float(dt_s)
        self.delay_s = float(delay_s)
        self.alpha_min_rad = float(alpha_min_rad)
        self.alpha_max_rad = float(alpha_max_rad)
        self.b1, self.b0, self.a1, self.a0 = float(b1), float(b0), float(a1), float(a0)
        self.model_rate_max_rad_s = model_rate_max_rad_s
        self._rmax = math.inf if model_rate_max_rad_s is None else float(model_rate_max_rad_s)
        self._gains = PidGains(kp, ki, kd, tf_s)

        # Undelayed model: x+ = Phi x + Gam u.
        phi, gam = _zoh_terms(a1, a0, b1, b0, dt_s)
        self._phi = tuple(float(v) for v in phi.ravel())
        self._gam = (float(gam[0]), float(gam[1]))
        # Delayed model: T = n dt + frac; x+ = Phi x + G0 u[k-n] + G1 u[k-n-1]
        # (u[k-n-1] acts over the first frac of the step, u[k-n] over the rest).
        n = int(math.floor(delay_s / dt_s + 1e-9))
        frac = max(delay_s - n * dt_s, 0.0)
        if frac < 1e-12:
            frac = 0.0
        phi_a, gam_a = _zoh_terms(a1, a0, b1, b0, dt_s - frac)
        _, gam_b = _zoh_terms(a1, a0, b1, b0, frac)
        g1 = phi_a @ gam_b
        self._g0 = (float(gam_a[0]), float(gam_a[1]))
        self._g1 = (float(g1[0]), float(g1[1]))
        self.delay_steps = n
        self.delay_frac_s = frac
        self._hist_len = n + 2
        # substeps for steps that enter or leave the rate limit
        self._n_sub = 10
        self._h_sub = dt_s / self._n_sub
        phi_s, gam_s = _zoh_terms(a1, a0, b1, b0, self._h_sub)
        self._phi_sub = tuple(float(v) for v in phi_s.ravel())
        self._gam_sub = (float(gam_s[0]), float(gam_s[1]))

        # B2 on [alpha_meas, y_d] as one 2n-channel filter.
        self.butter_fc_hz = float(butter_fc_hz)
        butterworth2_coefficients(butter_fc_hz, 1.0 / dt_s)  # refuses a bad fc on both paths

        # Outputs / diagnostics (overwritten every step).
        self.alpha_cmd_rad = np.zeros(n_channels)  # command held at the servos
        self.predicted_alpha_rad = np.zeros(n_channels)  # y_m(t_k + dt): undelayed prediction
        self.mismatch_rad = np.zeros(n_channels)  # B2(alpha_meas) - B2(y_d) at t_k
        self.saturated = np.zeros(n_channels, dtype=bool)  # last sent command was clipped
        self.saturation_count = np.zeros(n_channels, dtype=np.int64)  # clipped samples sent
        self.rate_saturated = np.zeros(n_channels, dtype=bool)  # model at its rate limit
        # the compiled predictor when built (its state replaces _bw and the _STATE lists)
        self._c = self._make_native()
        if self._c is None:
            self._bw = Butterworth2(butter_fc_hz, 1.0 / dt_s, 2 * n_channels)
        self.reset(alpha0_rad)

    # -- the compiled twin -----------------------------------------------------------------
    def _make_native(self):
        nat = _native_sel.native
        if nat is None:
            return None
        (b0, b1, b2), (_, a1, a2) = butterworth2_coefficients(self.butter_fc_hz, 1.0 / self.dt_s)
        consts = (self.dt_s, self.delay_frac_s, self._h_sub, self._rmax, self.a1, self.b1,
                  self.a0, self.b0, self.alpha_min_rad, self.alpha_max_rad, *self._phi,
                  *self._gam, *self._g0, *self._g1, *self._phi_sub, *self._gam_sub,
                  b0, b1, b2, a1, a2)
        g = self._gains
        return nat.Smith(self.n_channels, self.delay_steps, self._n_sub, consts,
                         (g.kp, g.ki, g.kd, g.tf_s),
                         (self.alpha_cmd_rad, self.predicted_alpha_rad, self.mismatch_rad,
                          self.saturated, self.saturation_count, self.rate_saturated))

    def _native_state(self) -> dict:
        """The compiled object's state as the Python path keeps it (lists, a Butterworth2)."""
        *lists, z1, z2 = self._c.state()
        state = dict(zip(self._STATE, lists, strict=True))
        bw = Butterworth2(self.butter_fc_hz, 1.0 / self.dt_s, 2 * self.n_channels)
        bw._z1, bw._z2 = z1, z2
        state["_bw"] = bw
        return state

    def __getattr__(self, name: str):
        # only reached for names not in __dict__: on the compiled path, the state lists
        c = self.__dict__.get("_c")
        if c is not None and (name in self._STATE or name == "_bw"):
            return self._native_state()[name]
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    # copies and pickles carry the Python path's state and rebuild the compiled object
    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        c = state.pop("_c")
        if c is not None:
            state.update(self._native_state())
        state["_c"] = c is not None
        return state

    def __setstate__(self, state: dict) -> None:
        state = dict(state)
        native = state.pop("_c", False)  # False: a pickle from before the compiled path
        self.__dict__.update(state)
        self._c = self._make_native() if native else None
        if self._c is not None:
            bw = self.__dict__.pop("_bw")
            self._c.set_state([self.__dict__.pop(k) for k in self._STATE] + [bw._z1, bw._z2])

    # -- gains ---------------------------------------------------------------------------
    @property
    def gains(self) -> PidGains:
        return self._gains

    def set_gains(self, gains: PidGains) -> None:
        """Swap gains at a tick boundary, bumplessly (the unclipped output is kept)."""
        if self._c is not None:
            self._c.set_gains(gains.kp, gains.ki, gains.kd, gains.tf_s)
            self._gains = gains
            return
        old = self._gains
        scale = gains.kd / old.kd if old.kd > 0.0 else 0.0
        for i in range(self.n_channels):
            d_new = self._d[i] * scale
            self._i[i] = self._v[i] - gains.kp * self._e[i] - d_new
            self._d[i] = d_new
        self._gains = gains

    # -- state ---------------------------------------------------------------------------
    @property
    def delayed_model_alpha_rad(self) -> list[float]:
        """y_d: the model's tilt delayed by T, i.e. the predicted *measured* angle (the
        daemon substitutes it for the measurement while the IMU link is silent)."""
        if self._c is not None:
            return self._c.delayed_model_alpha()
        return list(self._xd1)

    def reset(self, alpha_rad) -> None:
        """Everything at rest at alpha (model, delay history, filters, PID)."""
        if self._c is not None:
            self._c.reset(alpha_rad)
            return
        a = _floats(alpha_rad, self.n_channels)
        a = [min(max(v, self.alpha_min_rad), self.alpha_max_rad) for v in a]
        u = [v * self.a0 / self.b0 for v in a]
        x2 = [v * (self.a1 - self.b1 * self.a0 / self.b0) for v in a]
        self._xm1, self._xm2 = list(a), list(x2)
        self._xd1, self._xd2 = list(a), list(x2)
        self._hist = [list(u) for _ in range(self._hist_len)]  # ring of held commands
        self._head = 0
        self._u = list(u)  # held command
        self._i = list(u)  # integral state: output u at zero error
        self._d = [0.0] * self.n_channels
        self._yfb_prev = list(a)
        self._e = [0.0] * self.n_channels
        self._v = list(u)  # last unclipped PID output
        self._rsat = [0] * self.n_channels  # +1 / -1: model rate-saturated up / down
        self._bw.reset(a + a)
        self.alpha_cmd_rad[:] = u
        self.predicted_alpha_rad[:] = a
        self.mismatch_rad[:] = 0.0
        self.saturated[:] = False
        self.rate_saturated[:] = False

    def _sat_step(self, x1: float, x2: float, u: float, h: float, sat: int):
        """h at the rate limit in direction sat: x1 moves at +-rate_max, x2 by the trapezoid
        rule (exact for a constant rate) or held where it would push further out."""
        dx = sat * self._rmax * h
        x2_dot = -self.a0 * (x1 + 0.5 * dx) + self.b0 * u
        return x1 + dx, (x2 if x2_dot * sat > 0.0 else x2 + h * x2_dot)

    def _advance(self, x1: float, x2: float, ua: float, ub: float, ga, gb):
        """One model step with ua over [0, frac) and ub over [frac, dt) (ZOH terms ga, gb).

        Linear G_est when the rate stays inside the limit, the saturated solution when it
        stays at the limit, and 10 substeps (each linear or saturated by its start rate)
        on a step that enters or leaves the limit. Returns (x1, x2, sat), sat = +1/-1
        while at the rate limit.
        """
        p00, p01, p10, p11 = self._phi
        r = self._rmax
        a1, b1 = self.a1, self.b1
        n1 = p00 * x1 + p01 * x2 + ga[0] * ua + gb[0] * ub
        n2 = p10 * x1 + p11 * x2 + ga[1] * ua + gb[1] * ub
        sat = 0
        if r != math.inf:
            v0 = -a1 * x1 + x2 + b1 * ua
            if v0 > r or v0 < -r:
                s0 = 1 if v0 > 0.0 else -1
                m1, m2 = self._sat_step(x1, x2, ub, self.dt_s, s0)
                if (-a1 * m1 + m2 + b1 * ub) * s0 > r:  # at the limit the whole step
                    n1, n2, sat = m1, m2, s0
                else:
                    n1, n2, sat = self._substeps(x1, x2, ua, ub)
            elif abs(-a1 * n1 + n2 + b1 * ub) > r:  # enters the limit during the step
                n1, n2, sat = self._substeps(x1, x2, ua, ub)
        if n1 > self.alpha_max_rad:
            n1 = self.alpha_max_rad
        elif n1 < self.alpha_min_rad:
            n1 = self.alpha_min_rad
        return n1, n2, sat

    def _substeps(self, x1: float, x2: float, ua: float, ub: float):
        q00, q01, q10, q11 = self._phi_sub
        h0, h1 = self._gam_sub
        hs = self._h_sub
        r, a1, b1 = self._rmax, self.a1, self.b1
        sat = 0
        for j in range(self._n_sub):
            u = ua if (j + 0.5) * hs < self.delay_frac_s else ub
            v = -a1 * x1 + x2 + b1 * u
            if v > r or v < -r:
                sat = 1 if v > 0.0 else -1
                x1, x2 = self._sat_step(x1, x2, u, hs, sat)
            else:
                sat = 0
                x1, x2 = q00 * x1 + q01 * x2 + h0 * u, q10 * x1 + q11 * x2 + h1 * u
        return x1, x2, sat

    def step(self, alpha_ref_rad, alpha_meas_rad, servo_sample_due: bool) -> np.ndarray:
        """One controller step; returns the command to send (internal array, do not keep)."""
        if self._c is not None:
            return self._c.step(alpha_ref_rad, alpha_meas_rad, servo_sample_due)
        n = self.n_channels
        r = _floats(alpha_ref_rad, n)
        y = _floats(alpha_meas_rad, n)
        g = self._gains
        kp, ki, kd, tf = g.kp, g.ki, g.kd, g.tf_s
        dt = self.dt_s
        lo, hi = self.alpha_min_rad, self.alpha_max_rad
        d_keep = tf / (tf + dt)
        d_gain = kd / (tf + dt)

        filt = self._bw.step_floats(y + self._xd1)  # B2 on measured and on delayed model
        xm1 = self._xm1
        ii, dd, yprev, uu, ee, vv = self._i, self._d, self._yfb_prev, self._u, self._e, self._v
        rsat = self._rsat
        mism = [0.0] * n
        sat = [False] * n
        for c in range(n):
            mm = filt[c] - filt[n + c]
            mism[c] = mm
            yfb = xm1[c] + mm
            e = r[c] - yfb
            d = d_keep * dd[c] - d_gain * (yfb - yprev[c])  # D on -y_fb, filtered
            v = kp * e + ii[c] + d
            if v > hi:
                u_new, s, push = hi, True, e > 0.0
            elif v < lo:
                u_new, s, push = lo, True, e < 0.0
            else:
                u_new, s, push = v, False, False
            if not (push or (rsat[c] > 0 and e > 0.0) or (rsat[c] < 0 and e < 0.0)):
                ii[c] += ki * e * dt
            dd[c], yprev[c], ee[c], vv[c] = d, yfb, e, v
            if servo_sample_due:
                uu[c] = u_new
                sat[c] = s

        # Advance both model branches over [t_k, t_k+dt) with the held command.
        L = self._hist_len
        self._head = h = (self._head + 1) % L
        self._hist[h][:] = uu
        u_n = self._hist[(h - self.delay_steps) % L]  # u[k-n]
        u_n1 = self._hist[(h - self.delay_steps - 1) % L]  # u[k-n-1]
        xm2, xd1, xd2 = self._xm2, self._xd1, self._xd2
        adv = self._advance
        g_none, g_m, g_0, g_1 = (0.0, 0.0), self._gam, self._g0, self._g1
        for c in range(n):
            u = uu[c]
            xm1[c], xm2[c], rsat[c] = adv(xm1[c], xm2[c], u, u, g_none, g_m)
            xd1[c], xd2[c], _ = adv(xd1[c], xd2[c], u_n1[c], u_n[c], g_1, g_0)

        self.alpha_cmd_rad[:] = uu
        self.mismatch_rad[:] = mism
        self.predicted_alpha_rad[:] = xm1  # y_m at t_k + dt
        self.rate_saturated[:] = [s != 0 for s in rsat]
        if servo_sample_due:
            self.saturated[:] = sat
            if True in sat:
                self.saturation_count += self.saturated
        return self.alpha_cmd_rad
