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
rebuilt half the way towards it (at most MAX_TICKS control ticks) (never outside [lo, hi] x its configured delay), its
state carried over (models, PID, filters, the command history re-laid for the new
length) and the sums restarted: the regression is about the model flown.

Cost: a few float operations per IMU sample (250 Hz); a rebuild (three matrix
exponentials) at most every hold_s. Every update is finite-only.
"""

from __future__ import annotations

import copy
import math

__all__ = ["ServoDelayAdapter", "rebuild_smith"]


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

    def on_imu(self, t_s: float, alpha_meas, y_d) -> float | None:
        """One tilt reading; returns the predictor's new delay when it should change."""
        yp, dt = self._yd_prev, t_s - self._t_prev
        yd = [float(v) for v in y_d]
        am = [float(v) for v in alpha_meas]
        self._yd_prev, self._t_prev = yd, t_s
        if yp is None or not 0.0 < dt < 0.05:
            return None
        if not (all(map(math.isfinite, am)) and all(map(math.isfinite, yd))):
            self.skipped += 1
            return None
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
        # the slope on the deviations from the means: cov(e, g) / var(g)
        var = sgg - sg * sg / sw
        self._t_since += dt
        if var < self.min_excitation:
            return None
        d = -(seg - se * sg / sw) / var
        self.d_hat_s = d
        if self._t_since < self.hold_s or abs(d) < self.dt_tick_s:
            return None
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


def rebuild_smith(old, delay_s: float):
    """A SmithPredictor like `old` with model delay delay_s, in old's state: its models,
    PID, filters and counters, the command history re-laid newest first (padded with the
    oldest command when it grows)."""
    from holofc.control.servo import SmithPredictor

    g = old.gains
    new = SmithPredictor(old.n_channels, dt_s=old.dt_s, delay_s=delay_s, kp=g.kp, ki=g.ki,
                         kd=g.kd, tf_s=g.tf_s, b1=old.b1, b0=old.b0, a1=old.a1, a0=old.a0,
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
    for name in ("alpha_cmd_rad", "predicted_alpha_rad", "mismatch_rad", "saturated",
                 "saturation_count", "rate_saturated"):
        st[name] = getattr(old, name).copy()
    new.__setstate__(st)
    return new
