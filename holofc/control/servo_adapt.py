"""Online identification of the servo's delay from the tilt readbacks; the Smith
predictor follows it (issue 20, "Margin").

The Smith predictor (Fig. 11) cancels the servo's delay only as far as its model's
delay T is the servo's: the 18 ms of Sect. IV-B is "about", and a lab's servo and link
differ by tens of percent. With the true delay T + d, the measured angle is the delayed
model's output d later:

    alpha_meas(t) ~ y_d(t - d) ~ y_d(t) - d y_d'(t)                       (first order)

so d is the least-squares slope of the mismatch e = alpha_meas - y_d on -y_d', pooled
over the four servos with exponential forgetting (tau_s). The potentiometers' offsets
(a constant e per servo) are taken out by regressing on the deviations from the
mismatch's own running mean. Once the excitation (sum y_d'^2) suffices and the estimate
has stood away from the model by more than one control tick for hold_s, the predictor is
rebuilt half the way towards it (at most MAX_TICKS control ticks; never outside [lo, hi]
x its configured delay), its state carried over (models, PID, filters, the command history re-laid
for the new
length) and the sums restarted: the regression is about the model flown.

Cost: a few float operations per IMU sample (250 Hz); a rebuild (three matrix
exponentials) at most every hold_s. Every update is finite-only.
"""

from __future__ import annotations

import copy
import math

__all__ = ["ServoDelayAdapter", "ServoModelAdapter", "ServoPreflightIdent", "fit_servo_response",
           "rebuild_smith"]


class ServoDelayAdapter:
    MAX_TICKS = 4   # the largest move of the model's delay per rebuild, in control ticks

    __slots__ = ("dt_tick_s", "delay_s", "lo_s", "hi_s", "tau_s", "hold_s", "min_excitation",
                 "_see", "_seg", "_sgg", "_sg", "_se", "_sw", "_yd_prev", "_t_prev",
                 "_t_since", "d_hat_s", "rebuilds", "skipped")

    def __init__(self, delay_s: float, dt_tick_s: float, lo: float = 0.5, hi: float = 2.5,
                 tau_s: float = 2.0, hold_s: float = 0.25, min_excitation: float = 2.0):
        self.dt_tick_s = dt_tick_s
        self.delay_s = float(delay_s)       # the predictor's delay now
        self.lo_s, self.hi_s = lo * delay_s, hi * delay_s
        self.tau_s, self.hold_s = tau_s, hold_s
        self.min_excitation = min_excitation  # sum of y_d'^2 dt [rad^2/s] over the window
        self.rebuilds = 0
        self.skipped = 0
        self.d_hat_s = 0.0
        self._yd_prev: list | None = None
        self._t_prev = -math.inf
        self._t_since = 0.0
        self._restart()

    def _restart(self) -> None:
        self._seg = self._sgg = self._sg = self._se = self._sw = self._see = 0.0

    def _reading(self, t_s: float, alpha_meas, y_d, u=()):
        """(y_d before, y_d, alpha_meas, dt) of one reading as floats, or None: the first,
        one after a gap (dt outside (0, 50 ms)), or one not finite (counted in skipped;
        u: the command's values, checked too)."""
        yp, dt = self._yd_prev, t_s - self._t_prev
        yd = [float(v) for v in y_d]
        am = [float(v) for v in alpha_meas]
        self._yd_prev, self._t_prev = yd, t_s
        if yp is None or not 0.0 < dt < 0.05:
            return None
        if not (all(map(math.isfinite, am)) and all(map(math.isfinite, yd))
                and all(map(math.isfinite, u))):
            self.skipped += 1
            return None
        return yp, yd, am, dt

    def on_imu(self, t_s: float, alpha_meas, y_d) -> float | None:
        """One tilt reading; returns the predictor's new delay when it should change."""
        if not (type(y_d) is list and type(alpha_meas) is list and len(y_d) == 4
                and len(alpha_meas) == 4):
            return self._on_imu_n(t_s, alpha_meas, y_d)
        # four servos, the readings as lists of floats (the IMU decoder's, the Smith
        # predictor's): _reading and the channel loop below unrolled, the same operations
        # in the same order (per IMU sample, 250 Hz: no comprehension, map or tuple)
        yp, dt = self._yd_prev, t_s - self._t_prev
        self._yd_prev, self._t_prev = y_d[:], t_s
        if yp is None or not 0.0 < dt < 0.05:
            return None
        a0, a1, a2, a3 = alpha_meas
        y0, y1, y2, y3 = y_d
        isf = math.isfinite
        if not (isf(a0) and isf(a1) and isf(a2) and isf(a3) and isf(y0) and isf(y1)
                and isf(y2) and isf(y3)):
            self.skipped += 1
            return None
        g0, g1 = (y0 - yp[0]) / dt, (y1 - yp[1]) / dt           # y_d'
        g2, g3 = (y2 - yp[2]) / dt, (y3 - yp[3]) / dt
        e0, e1, e2, e3 = a0 - y0, a1 - y1, a2 - y2, a3 - y3     # the mismatch (+ offset)
        k = math.exp(-dt / self.tau_s)
        self._seg = seg = (self._seg * k + e0 * g0 * dt + e1 * g1 * dt + e2 * g2 * dt
                           + e3 * g3 * dt)
        self._sgg = sgg = (self._sgg * k + g0 * g0 * dt + g1 * g1 * dt + g2 * g2 * dt
                           + g3 * g3 * dt)
        self._sg = sg = self._sg * k + g0 * dt + g1 * dt + g2 * dt + g3 * dt
        self._se = se = self._se * k + e0 * dt + e1 * dt + e2 * dt + e3 * dt
        self._sw = sw = self._sw * k + dt + dt + dt + dt
        # _follow's tests inline (most samples end at them)
        var = sgg - sg * sg / sw
        self._t_since += dt
        if var < self.min_excitation:
            return None
        d = -(seg - se * sg / sw) / var
        self.d_hat_s = d
        if self._t_since < self.hold_s or abs(d) < self.dt_tick_s:
            return None
        return self._move(d)

    def _on_imu_n(self, t_s: float, alpha_meas, y_d) -> float | None:
        """on_imu for any number of channels and any sequences."""
        got = self._reading(t_s, alpha_meas, y_d)
        if got is None:
            return None
        yp, yd, am, dt = got
        k = math.exp(-dt / self.tau_s)
        seg, sgg, sg, se, sw = (self._seg * k, self._sgg * k, self._sg * k, self._se * k,
                                self._sw * k)
        for c in range(len(yd)):
            g = (yd[c] - yp[c]) / dt          # y_d'
            e = am[c] - yd[c]                 # the mismatch (with the pot's offset)
            seg += e * g * dt
            sgg += g * g * dt
            sg += g * dt
            se += e * dt
            sw += dt
        self._seg, self._sgg, self._sg, self._se, self._sw = seg, sgg, sg, se, sw
        return self._follow(dt, seg, sgg, sg, se, sw)

    def _follow(self, dt: float, seg: float, sgg: float, sg: float, se: float,
                sw: float) -> float | None:
        """The slope from the sums, and the predictor's new delay when it should move."""
        # the slope on the deviations from the means: cov(e, g) / var(g)
        var = sgg - sg * sg / sw
        self._t_since += dt
        if var < self.min_excitation:
            return None
        d = -(seg - se * sg / sw) / var
        self.d_hat_s = d
        if self._t_since < self.hold_s or abs(d) < self.dt_tick_s:
            return None
        return self._move(d)

    def _move(self, d: float) -> float | None:
        """The predictor's delay half the way towards the estimate d (or None)."""
        # half the estimate, at most MAX_TICKS control ticks a rebuild
        lim = self.MAX_TICKS * self.dt_tick_s
        step = max(-lim, min(lim, 0.5 * d))
        new = min(self.hi_s, max(self.lo_s, self.delay_s + step))
        if new == self.delay_s:
            return None
        self.delay_s = new
        self._t_since = 0.0
        self._restart()
        self.rebuilds += 1
        return new


def rebuild_smith(old, delay_s: float, coef: tuple | None = None):
    """A SmithPredictor like `old` with model delay delay_s (and G_est's normalised
    coefficients (b1, b0, a1, a0) = coef, None: old's), in old's state: its models, PID,
    filters and counters, the command history re-laid newest first (padded with the
    oldest command when it grows). With new coefficients x2 is moved so that the models'
    outputs keep their slope (x1' = -a1 x1 + x2 + b1 u)."""
    from holofc.control.servo import SmithPredictor

    g = old.gains
    b1, b0, a1, a0 = (old.b1, old.b0, old.a1, old.a0) if coef is None else coef
    new = SmithPredictor(old.n_channels, dt_s=old.dt_s, delay_s=delay_s, kp=g.kp, ki=g.ki,
                         kd=g.kd, tf_s=g.tf_s, b1=b1, b0=b0, a1=a1, a0=a0,
                         model_rate_max_rad_s=old.model_rate_max_rad_s,
                         butter_fc_hz=old.butter_fc_hz, alpha_min_rad=old.alpha_min_rad,
                         alpha_max_rad=old.alpha_max_rad)
    st_old = old.__getstate__()
    st = new.__getstate__()
    for key in SmithPredictor._STATE + ("_bw",):   # copies: the Python path's lists are
        st[key] = copy.deepcopy(st_old[key])       # the old object's own
    hist, head, L = st_old["_hist"], st_old["_head"], len(st_old["_hist"])
    chron = [list(hist[(head - i) % L]) for i in range(L)]          # newest first
    L2 = st["_hist_len"]
    chron = (chron + [chron[-1]] * L2)[:L2]
    ring = [chron[(-j) % L2] for j in range(L2)]                     # head at 0
    st["_hist"], st["_head"] = ring, 0
    if coef is not None:
        da1, db1, u = a1 - old.a1, b1 - old.b1, st["_u"]
        for x1, x2 in (("_xm1", "_xm2"), ("_xd1", "_xd2")):
            st[x2] = [v2 + da1 * v1 - db1 * uc for v1, v2, uc in zip(st[x1], st[x2], u,
                                                                      strict=True)]
    for name in ("alpha_cmd_rad", "predicted_alpha_rad", "mismatch_rad", "saturated",
                 "saturation_count", "rate_saturated"):
        st[name] = getattr(old, name).copy()
    new.__setstate__(st)
    return new


class ServoModelAdapter(ServoDelayAdapter):
    """The delay and the time scale k of the servo (G(s) = G_est(s / k)) from the
    readbacks. Beside -y_d' (the delay's regressor) the mismatch is regressed on the
    time scale's sensitivity sigma = (y_k - y_k(1-eps)) / eps, the difference of two copies
    of the delayed model at the predictor's k and 5 % slower, driven by the commands sent
    (sampled at the readings' rate: a regressor, not the predictor's model):

        e = alpha_meas - y_d ~ -dT y_d' + dk/k sigma

    Both are estimated from one 2 x 2 least-squares system (exponential forgetting, the
    offsets removed) and followed half-way a rebuild (at most MAX_TICKS ticks of delay and
    K_STEP of k), k within [k_lo, k_hi]."""

    EPS = 0.05
    K_STEP = 0.05

    __slots__ = ("k", "k_lo", "k_hi", "coef", "_m", "_ucmd", "_sgs", "_sss", "_ses", "_ss",
                 "_dt_m", "_zoh")

    def __init__(self, delay_s: float, dt_tick_s: float, coef: tuple, k_lo: float = 0.4,
                 k_hi: float = 2.0, **kw):
        self.coef = tuple(float(c) for c in coef)   # (b1, b0, a1, a0) of G_est at k = 1
        self.k, self.k_lo, self.k_hi = 1.0, k_lo, k_hi
        # the two regressor models' states [[x1, x2] per channel] x 2
        self._m: list | None = None
        self._ucmd: list = []   # (t, u) of the commands sent, newest last
        self._dt_m = 0.0
        self._zoh: tuple | None = None     # (dt, the ZOH terms at k and k (1 - EPS))
        super().__init__(delay_s, dt_tick_s, **kw)

    def _restart(self) -> None:
        super()._restart()
        self._sgs = self._sss = self._ses = self._ss = 0.0

    def _terms(self, dt: float):
        """ZOH terms of the two regressor models over dt (cached per dt)."""
        dt = round(dt, 5)   # the readings' spacing to 10 us: one expm per rebuild, not per
        if self._zoh is not None and self._zoh[0] == dt:   # reading (their times jitter)
            return self._zoh[1]
        from holofc.control.servo import _zoh_terms

        b1, b0, a1, a0 = self.coef
        out = []
        for k in (self.k, self.k * (1.0 - self.EPS)):
            phi, gam = _zoh_terms(a1 * k, a0 * k * k, b1 * k, b0 * k * k, dt)
            out.append((tuple(float(v) for v in phi.ravel()), (float(gam[0]), float(gam[1]))))
        self._zoh = (dt, out)
        return out

    def on_imu_cmd(self, t_s: float, alpha_meas, y_d, u_cmd) -> tuple | None:
        """One reading with the command held at the servos; returns (delay_s, k) when the
        predictor should change."""
        uc = self._ucmd
        uc.append((t_s, [float(v) for v in u_cmd]))
        horizon = t_s - self.delay_s - 0.05
        while len(uc) > 2 and uc[1][0] < horizon:
            del uc[0]
        got = self._reading(t_s, alpha_meas, y_d, uc[-1][1])
        if got is None:
            return None
        yp, yd, am, dt = got
        # the command the servo acts on now: sent delay_s ago
        td = t_s - self.delay_s
        u = uc[0][1]
        for tc, uv in uc:
            if tc <= td:
                u = uv
            else:
                break
        b1, b0, a1, a0 = self.coef
        n = len(yd)
        if self._m is None:   # at rest on the delayed model's output
            self._m = [[[v, v * (a1 - b1 * a0 / b0)] for v in yd] for _ in range(2)]
        (pa, ga), (pb, gb) = self._terms(dt)
        sig = [0.0] * n
        for j, (p, g) in enumerate(((pa, ga), (pb, gb))):
            m = self._m[j]
            for c in range(n):
                x1, x2 = m[c]
                m[c] = [p[0] * x1 + p[1] * x2 + g[0] * u[c], p[2] * x1 + p[3] * x2 + g[1] * u[c]]
        for c in range(n):
            sig[c] = (self._m[0][c][0] - self._m[1][c][0]) / self.EPS
        kf = math.exp(-dt / self.tau_s)
        seg, sgg, sg, se, sw = (self._seg * kf, self._sgg * kf, self._sg * kf, self._se * kf,
                                self._sw * kf)
        sgs, sss, ses, ss = self._sgs * kf, self._sss * kf, self._ses * kf, self._ss * kf
        for c in range(n):
            g = (yd[c] - yp[c]) / dt
            e = am[c] - yd[c]
            s = sig[c]
            seg += e * g * dt
            sgg += g * g * dt
            sg += g * dt
            se += e * dt
            sw += dt
            sgs += g * s * dt
            sss += s * s * dt
            ses += e * s * dt
            ss += s * dt
        self._seg, self._sgg, self._sg, self._se, self._sw = seg, sgg, sg, se, sw
        self._sgs, self._sss, self._ses, self._ss = sgs, sss, ses, ss
        self._t_since += dt
        # centred second moments: the pots' offsets out
        cgg = sgg - sg * sg / sw
        css = sss - ss * ss / sw
        cgs = sgs - sg * ss / sw
        ceg = seg - se * sg / sw
        ces = ses - se * ss / sw
        det = cgg * css - cgs * cgs
        if cgg < self.min_excitation or not det > 1e-3 * cgg * css:
            return None
        # [cgg cgs; cgs css] [-dT; dk] = [ceg; ces]
        m_dT = (ceg * css - cgs * ces) / det
        dk = (cgg * ces - cgs * ceg) / det
        dT = -m_dT
        self.d_hat_s = dT
        if self._t_since < self.hold_s or (abs(dT) < self.dt_tick_s and abs(dk) < 0.02):
            return None
        # the delay first: k only once the delay's estimate is within a tick (the two
        # regressors are correlated; moved together, a large delay error went into k)
        lim = self.MAX_TICKS * self.dt_tick_s
        new_T, new_k = self.delay_s, self.k
        if abs(dT) >= self.dt_tick_s:
            new_T = min(self.hi_s, max(self.lo_s, self.delay_s + max(-lim, min(lim, 0.5 * dT))))
        else:
            new_k = min(self.k_hi, max(self.k_lo, self.k * (
                1.0 + max(-self.K_STEP, min(self.K_STEP, 0.5 * dk)))))
        if new_T == self.delay_s and new_k == self.k:
            return None
        self.delay_s, self.k = new_T, new_k
        self._zoh = None
        self._t_since = 0.0
        self._restart()
        self.rebuilds += 1
        return new_T, new_k


# -- the pre-takeoff identification (issue 20, the envelope's slow-and-late corner) ------

class ServoPreflightIdent:
    """Identify the servo's time scale k (G(s) = G_est(s / k)) and its delay T (command
    sent -> potentiometer reading) on the ground, armed and idle, before take-off.

    The servos fly a doublet, the same on all four: 0 for HOLD_S, +A for STEP_S, -A for
    STEP_S, 0 for STEP_S (a ~0.2 rad tilt with no lift: the props at idle). The readings
    (250 Hz) are fitted by least squares to the model's response, superposed steps

        alpha_c(t_i) = y0_c + sum_j du_jc s_1(k (t_i - t_j - T))                 (28)

    with s_1 G_est's unit step response, t_j the sends where the command changed, y0_c
    a free offset per servo (the potentiometers' calibration) and the steps times a free
    gain (a play in the linkage takes part of each reversal); (k, T) from a coarse grid,
    then finer ones around its best. Why: on a servo 0.6-0.7x as fast as its model and
    1.7-2x as late, the loop tuned for the model loses control however well the Smith
    predictor follows (measured: the true model set in the predictor still lost 3 of 3,
    docs/results.md); the attitude and position poles scaled by k keep it.

    Cost: the fit is one numpy computation after the doublet (~tens of ms, measured in
    tests/test_servo_preflight.py), on the ground with the motors idle; the per-reading
    work is two list appends."""

    HOLD_S = 0.25
    STEP_S = 0.5
    AMPLITUDE_RAD = 0.2
    K_RANGE = (0.6, 1.6)        # the envelope of issue 20; outside: take-off refused
    DELAY_RANGE = (0.5, 2.0)    # x actuators.servo_delay_s, plus PATH_ALLOW_S (refused
                                # above; below: clamped, benign)
    PATH_ALLOW_S = 0.010        # the readings' own path (IMU board, link) on top
    GAIN_RANGE = (0.7, 1.3)     # the fitted step gain (1: the model's DC gain; a play
                                # of 0.02 rad on the 0.2 rad doublet: ~0.95)
    TOLERANCE = 0.10            # a fit this far outside a range is clamped, not refused
                                # (the 0.02 rad backlash of `flight` puts a 0.6x servo at
                                # 0.57x, measured)
    RMS_MAX = 0.3               # residual rms / AMPLITUDE_RAD above this: a poor fit (a
                                # stuck servo: ~0.75; the emulated one 0.03; a real-time
                                # daemon on a loaded machine, ms stalls: 0.19, measured)

    def __init__(self, coef: tuple, delay_nominal_s: float):
        self.coef = tuple(float(c) for c in coef)   # (b1, b0, a1, a0) of G_est
        self.delay_nominal_s = float(delay_nominal_s)
        self.t0_s: float | None = None
        self.sends: list = []     # (t_s, [alpha_cmd x 4]) of the TILT_CMDs sent
        self.reads: list = []     # (t_s, [alpha_meas x 4])
        self.result: dict | None = None
        self._stages = None       # the staged fit under way

    def __getstate__(self) -> dict:   # a snapshot mid-fit restarts the fit (a generator
        st = dict(self.__dict__)      # does not pickle)
        st["_stages"] = None
        return st

    @property
    def duration_s(self) -> float:
        return self.HOLD_S + 3 * self.STEP_S

    @property
    def done(self) -> bool:
        return self.result is not None

    @property
    def ok(self) -> bool:
        return self.result is not None and self.result["ok"]

    def command(self, t_s: float) -> float:
        """The doublet's tilt command [rad] at t_s (starting the schedule at the first)."""
        if self.t0_s is None:
            self.t0_s = t_s
        u = t_s - self.t0_s - self.HOLD_S
        if u < 0.0 or u >= 3 * self.STEP_S:
            return 0.0
        return self.AMPLITUDE_RAD if u < self.STEP_S else (
            -self.AMPLITUDE_RAD if u < 2 * self.STEP_S else 0.0)

    def on_sent(self, t_s: float, alpha_cmd) -> None:
        self.sends.append((t_s, [float(v) for v in alpha_cmd]))

    def on_reading(self, t_s: float, alpha_meas) -> None:
        if self.t0_s is not None:
            self.reads.append((t_s, [float(v) for v in alpha_meas]))

    def finished(self, t_s: float) -> bool:
        """The doublet is over (and the servos settled a step's length after it)."""
        return self.t0_s is not None and t_s - self.t0_s >= self.duration_s

    def fit(self) -> dict:
        """(k, delay_s, rms) of the readings; result["ok"] False with a reason when the fit
        is poor or outside the envelope."""
        while not self.fit_stage():
            pass
        assert self.result is not None
        return self.result

    def fit_stage(self) -> bool:
        """One stage of the fit (the flight core: one a tick, ~0.2 s in all); True once
        the result is set."""
        if self.result is not None:
            return True
        stages = self._stages
        if stages is None:
            stages = self._stages = fit_servo_response_staged(self.sends, self.reads,
                                                              self.coef)
        try:
            next(stages)
            return False
        except StopIteration as stop:
            self._stages = None
            self._judge(stop.value)
            return True

    def _judge(self, r: dict) -> dict:
        self.result = r
        if not r["ok"]:
            return r
        k_lo, k_hi = self.K_RANGE
        d_lo = self.DELAY_RANGE[0] * self.delay_nominal_s
        d_hi = self.DELAY_RANGE[1] * self.delay_nominal_s + self.PATH_ALLOW_S
        tol = self.TOLERANCE
        g_lo, g_hi = self.GAIN_RANGE
        if not g_lo <= r["gain"] <= g_hi:
            r["ok"], r["reason"] = False, (
                f"servo identification: the servos moved {r['gain']:.2f} x the doublet "
                f"(expected {g_lo}-{g_hi}: stuck, disconnected or a wrong sign)")
        elif r["rms_rad"] > self.RMS_MAX * self.AMPLITUDE_RAD:
            r["ok"], r["reason"] = False, (
                f"servo identification: poor fit (rms {r['rms_rad'] * 1e3:.1f} mrad > "
                f"{self.RMS_MAX * self.AMPLITUDE_RAD * 1e3:.1f} mrad of a "
                f"{self.AMPLITUDE_RAD} rad doublet)")
        elif not k_lo * (1 - tol) <= r["k"] <= k_hi * (1 + tol):
            r["ok"], r["reason"] = False, (
                f"servo identification: time scale {r['k']:.2f} outside the envelope "
                f"{k_lo}-{k_hi} x the model")
        elif r["delay_s"] > d_hi * (1 + tol):
            # (a delay below the envelope is benign, no fault: flown at d_lo below, the
            # predictor never below its configured delay. Refusing it refused vehicles of
            # the envelope: a 0.66x servo 0.59x late fitted 0.62x / 6.5 ms, sweep seed
            # 99 runs 112 and 122)
            r["ok"], r["reason"] = False, (
                f"servo identification: delay {r['delay_s'] * 1e3:.1f} ms above "
                f"{d_hi * 1e3:.1f} ms")
        r["k"] = min(k_hi, max(k_lo, r["k"]))
        r["delay_s"] = min(d_hi, max(d_lo, r["delay_s"]))
        return r


_STEP_TABLE: dict = {}


def _step_response(coef: tuple, dt_s: float = 2.5e-4, t_max_s: float = 4.0):
    """G_est's unit step response on a grid (exact ZOH steps; cached per coef)."""
    key = (coef, dt_s, t_max_s)
    tab = _STEP_TABLE.get(key)
    if tab is None:
        import numpy as np

        # x' = A x + B u, y = x1 (the observable form of servo.py): the unit step's
        # x(t) = A^-1 (e^(A t) - I) B, e^(A t) = V e^(w t) V^-1 (A's eigenvalues w; a
        # repeated pair would need the Jordan form: nudged apart, 1e-9 relative)
        b1, b0, a1, a0 = coef
        A = np.array([[-a1, 1.0], [-a0, 0.0]])
        if abs(a1 * a1 - 4.0 * a0) < 1e-9 * a1 * a1:
            A[1, 0] *= 1.0 + 1e-8
        w, V = np.linalg.eig(A)
        AiB = np.linalg.solve(A, np.array([b1, b0]))
        c = np.linalg.solve(V, AiB.astype(complex))
        t = np.arange(int(t_max_s / dt_s) + 1) * dt_s
        y = (np.exp(np.outer(t, w)) @ (V[0] * c)).real - AiB[0]
        tab = _STEP_TABLE[key] = (dt_s, y)
    return tab


def fit_servo_response(sends, reads, coef: tuple) -> dict:
    """Least-squares (k, T) of the readings against (28)'s superposed steps (see
    ServoPreflightIdent); dict with ok, reason, k, delay_s, rms_rad, n_reads."""
    gen = fit_servo_response_staged(sends, reads, coef)
    while True:
        try:
            next(gen)
        except StopIteration as stop:
            return stop.value


#: delay candidates evaluated per stage of the staged fit (~25k interpolations: well
#: under a control tick, so that the loop keeps its period while it fits)
FIT_T_PER_STAGE = 8


def fit_servo_response_staged(sends, reads, coef: tuple):
    """fit_servo_response as a generator: one stage (FIT_T_PER_STAGE delay candidates of
    one k) per next(); its result is StopIteration's value."""
    import numpy as np

    out = {"ok": False, "reason": "", "k": math.nan, "delay_s": math.nan,
           "rms_rad": math.nan, "gain": math.nan, "n_reads": len(reads)}
    if len(reads) < 50 or len(sends) < 2:
        out["reason"] = (f"servo identification: too few samples ({len(reads)} readings, "
                         f"{len(sends)} commands)")
        return out
    ts = np.array([t for t, _ in sends])
    us = np.array([u for _, u in sends])
    tr = np.array([t for t, _ in reads])
    ar = np.array([a for _, a in reads])
    if not (np.isfinite(us).all() and np.isfinite(ar).all() and np.isfinite(tr).all()):
        out["reason"] = "servo identification: non-finite readings or commands"
        return out
    du = np.diff(us, axis=0, prepend=us[:1] * 0.0)
    # the servo held us[0] before the first send: at rest there (the offset takes it)
    du[0] = 0.0
    keep = np.abs(du).max(axis=1) > 0.0
    tj, du = ts[keep], du[keep]
    if len(tj) < 2:
        out["reason"] = "servo identification: the command did not move"
        return out
    dt_tab, s1 = _step_response(tuple(float(c) for c in coef))
    lag = tr[:, None] - tj[None, :]                  # (N, J) reading - send [s]
    ac = ar - ar.mean(axis=0)                        # the readings, centred per servo

    def cost(k: float, T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        tau = k * (lag[None, :, :] - T[:, None, None])            # (nT, N, J)
        s = np.interp(tau.ravel(), np.arange(len(s1)) * dt_tab, s1, left=0.0,
                      right=s1[-1]).reshape(tau.shape)
        y = s @ du                                                 # (nT, N, 4)
        y -= y.mean(axis=1, keepdims=True)                         # y0_c: the offsets
        # a gain g on the steps (a play in the linkage takes part of each reversal): the
        # least-squares g of the centred readings on the centred model, pooled
        g = (y * ac[None]).sum(axis=(1, 2)) / np.maximum((y * y).sum(axis=(1, 2)), 1e-30)
        r = ac[None] - g[:, None, None] * y
        return (r * r).mean(axis=(1, 2)), g

    kg = np.arange(0.4, 2.0001, 0.1)
    Tg = np.arange(0.0, 0.0801, 0.002)
    best = [math.inf, 0.0, 0.0, 0.0]

    def search(ks, Ts):
        for k in ks:
            for j in range(0, len(Ts), FIT_T_PER_STAGE):
                Tc = Ts[j:j + FIT_T_PER_STAGE]
                c, g = cost(float(k), Tc)
                i = int(np.argmin(c))
                if c[i] < best[0]:
                    best[:] = float(c[i]), float(k), float(Tc[i]), float(g[i])
                yield

    yield from search(kg, Tg)
    # finer around the best, twice (coarse: 17 x 41 candidates, then 11 x 9 and 9 x 5)
    for dk, nk, dT, nT in ((0.02, 5, 0.0005, 4), (0.005, 4, 0.00025, 2)):
        _, k0, T0, _ = best
        yield from search(k0 + dk * np.arange(-nk, nk + 1),
                          np.maximum(0.0, T0 + dT * np.arange(-nT, nT + 1)))
    out.update(ok=True, k=best[1], delay_s=best[2], rms_rad=math.sqrt(best[0]), gain=best[3])
    return out


def servo_phase_lag_rad(w_rad_s: float, coef: tuple, k: float, delay_s: float) -> float:
    """The phase lag [rad] of e^(-s T) G_est(s / k) at s = j w (G_est = (b1 s + b0) /
    (s^2 + a1 s + a0), coef = (b1, b0, a1, a0))."""
    import cmath

    b1, b0, a1, a0 = coef
    s = 1j * w_rad_s / k
    return w_rad_s * delay_s - cmath.phase((b1 * s + b0) / (s * s + a1 * s + a0))


def pole_scale(coef: tuple, k: float, delay_s: float, delay_ref_s: float, w_c_rad_s: float,
               lag_ratio: float = 1.05) -> float:
    """The factor f <= 1 on the loop's poles that keeps the servo's phase lag at the
    crossover f w_c within lag_ratio x the model's (k = 1, delay_ref_s) at w_c: a slower
    and later servo gets a slower loop, one within 5 % of the model's lag the tuned one.
    (Measured on `flight` eights: 0.62-0.71x servos 1.7-1.9x late, lost at 1.00, kept at
    0.70; a 0.7x one with its nominal delay keeps 0.88.)"""
    ref = lag_ratio * servo_phase_lag_rad(w_c_rad_s, coef, 1.0, delay_ref_s)
    if servo_phase_lag_rad(w_c_rad_s, coef, k, delay_s) <= ref:
        return 1.0
    lo, hi = 0.2, 1.0
    for _ in range(40):   # the lag rises with w: bisection
        m = 0.5 * (lo + hi)
        if servo_phase_lag_rad(m * w_c_rad_s, coef, k, delay_s) > ref:
            hi = m
        else:
            lo = m
    return lo
