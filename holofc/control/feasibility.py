"""Is a trajectory flyable? The controller's own law at zero tracking error, predicted.

The check flies the reference through the model and the allocation as the controller
would if it tracked perfectly: the state is set to the reference (p = p_d, v = v_d,
R_WB = R_d, omega_B = omega_d), the law (16)-(23) of holofc.control.tracking runs on
it (without clipping: limits=False flags only), and its outputs are integrated as the
dynamic extension integrates them (w from w_dot; alpha from w_alpha). The traces are
what the actuators would have to do:

  tilt angles alpha_i           within the end stops [tilt_min, tilt_max] (IV-A, +-90 deg)
  tilt rates w_alpha_i          |.| <= tilt_rate_max (4.1 rad/s, the servo's speed)
  spins wbar_i = sqrt|w_i|      within [wbar_min, wbar_max]
  spin rates wbar_dot_i         = w_dot_i / (2 wbar_i), |.| <= spin_rate_max (not in the
                                paper: a first-order speed loop of motor_tau_s = 0.03 s
                                lags a 3000 rad/s^2 ramp by 90 rad/s, a fifth of hover)
  null-space cost H (21)        <= H_max (H grows without bound as a spin nears wbar_min;
                                the default is H with one spin at 1.25 wbar_min, the
                                others at rest)
  singularity margin of A       sigma_min / sigma_max of A S (S the law's weighting)
                                >= sigma_ratio_min (the solver calls rank lost at 1e-10;
                                the default 1e-4 leaves a factor of 1e6)
  position p_d                  inside the flight volume [volume_min_m, volume_max_m]

Each sample steps the law by dt = 1 / rate_hz (100 Hz: the law's Euler integration at
10 ms stays within 1e-3 of the 500 Hz one on the eight, tests/test_trajectory_file.py).
FeasibilityCheck.advance(n) evaluates n samples, so the daemon spreads the check over
its ticks; check() runs it through.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from holofc.control.nullspace import NullspaceCost
from holofc.control.tracking import ControllerInput, Reference, TrackingController
from holofc.params import Params

__all__ = ["Limits", "Violation", "FeasibilityCheck", "FeasibilityReport", "check",
           "limits_from"]


@dataclass(frozen=True)
class Limits:
    tilt_min_rad: float
    tilt_max_rad: float
    tilt_rate_max_rad_s: float
    wbar_min_rad_s: float
    wbar_max_rad_s: float
    spin_rate_max_rad_s2: float
    H_max: float
    sigma_ratio_min: float
    volume_min_m: tuple[float, float, float]
    volume_max_m: tuple[float, float, float]

    def as_dict(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in vars(self).items()}


def limits_from(params: Params, volume_min_m=(-3.0, -3.0, -0.2),
                volume_max_m=(3.0, 3.0, 3.0), spin_rate_max_rad_s2: float = 3000.0,
                sigma_ratio_min: float = 1e-4) -> Limits:
    """The vehicle's limits from its parameters, and a flight volume."""
    from holofc.model.propeller import w_rest
    a, pp, ns = params.actuators, params.propeller, params.nullspace
    assert ns is not None          # Params.__post_init__ fills it from the presets
    wr = w_rest(params)
    cost = NullspaceCost(pp.wbar_min_rad_s ** 2, wr, ns.k_h2, ns.k_h1_ratio)
    H_max = cost.H(np.array([(1.25 * pp.wbar_min_rad_s) ** 2, wr, wr, wr]))
    return Limits(a.tilt_min_rad, a.tilt_max_rad, a.tilt_rate_max_rad_s, pp.wbar_min_rad_s,
                  pp.wbar_max_rad_s, spin_rate_max_rad_s2, float(H_max), sigma_ratio_min,
                  _xyz(volume_min_m), _xyz(volume_max_m))


def _xyz(v) -> tuple[float, float, float]:
    x, y, z = (float(c) for c in v)
    return (x, y, z)


@dataclass
class Violation:
    what: str          # tilt, tilt_rate, spin_low, spin_high, spin_rate, H, singular, volume
    t_s: float         # flight time of the first sample beyond the limit
    phase: str         # segment (approach / trajectory)
    value: float       # the worst value over the whole flight
    limit: float
    detail: str        # which actuator / axis
    why: str = ""

    def as_dict(self) -> dict:
        return dict(vars(self))


@dataclass
class FeasibilityReport:
    feasible: bool
    violations: list[Violation]
    maxima: dict
    limits: Limits
    duration_s: float
    traces: dict = field(default_factory=dict)   # name -> array (samples x k)

    @property
    def reason(self) -> str:
        if self.feasible:
            return ""
        return "; ".join(v.why for v in self.violations)

    def as_dict(self, traces: bool = False) -> dict:
        d = {"feasible": self.feasible, "reason": self.reason, "duration_s": self.duration_s,
             "violations": [v.as_dict() for v in self.violations], "maxima": self.maxima,
             "limits": self.limits.as_dict()}
        if traces:
            d["traces"] = {k: np.asarray(v).tolist() for k, v in self.traces.items()}
        return d


class FeasibilityCheck:
    """The check over mission (anything with sample(t, ref) -> phase and duration_s),
    started in level hover at rest at the mission's first sample."""

    def __init__(self, mission, params: Params, limits: Limits, rate_hz: float = 100.0,
                 t_offset_s: float = 0.0):
        self.mission = mission
        self.params = params
        self.limits = limits
        self.dt_s = 1.0 / rate_hz
        self.t_offset_s = t_offset_s      # reported times: flight time minus this
        self.n = int(math.floor(mission.duration_s / self.dt_s + 1e-9)) + 1
        self.k = 0
        self.ctrl = TrackingController(params, limits=False)
        self.ctrl.reset()
        self.ref = Reference()
        self.x = ControllerInput()
        self.alpha = np.zeros(4)
        n = self.n
        self._t = np.zeros(n)
        self._p = np.zeros((n, 3))
        self._rpy = np.zeros((n, 3))
        self._alpha = np.zeros((n, 4))
        self._alpha_rate = np.zeros((n, 4))
        self._wbar = np.zeros((n, 4))
        self._wbar_rate = np.zeros((n, 4))
        self._H = np.zeros(n)
        self._sigma = np.zeros(n)
        self._phase: list[str] = []
        self.S = self.ctrl.S

    @property
    def done(self) -> bool:
        return self.k >= self.n

    def advance(self, n_samples: int) -> bool:
        """Evaluate up to n_samples more; True when the whole flight is done."""
        ctrl, ref, x, dt = self.ctrl, self.ref, self.x, self.dt_s
        end = min(self.n, self.k + n_samples)
        for k in range(self.k, end):
            t = k * dt
            self._phase.append(self.mission.sample(t, ref))
            # zero tracking error: the state is the reference
            x.p_W[:] = ref.p_W
            x.v_W[:] = ref.v_W
            x.R_WB[:] = ref.R_WD
            x.omega_B[:] = ref.omega_D
            x.alpha_rad[:] = self.alpha
            w_before = np.array(ctrl.w)
            out = ctrl.step(dt, ref, x)
            A = ctrl.model.A
            sv = np.linalg.svd(A * self.S, compute_uv=False)
            self._sigma[k] = sv[-1] / sv[0] if sv[0] > 0 else 0.0
            wb = np.sqrt(np.abs(w_before))
            self._t[k] = t
            self._p[k] = ref.p_W
            R = ref.R_WD
            self._rpy[k] = (math.atan2(R[2, 1], R[2, 2]),
                            math.asin(max(-1.0, min(1.0, -R[2, 0]))),
                            math.atan2(R[1, 0], R[0, 0]))
            self._alpha[k] = self.alpha
            self._alpha_rate[k] = out.w_alpha
            self._wbar[k] = wb
            self._wbar_rate[k] = out.w_dot / np.maximum(2.0 * wb, 1e-9)
            self._H[k] = out.H
            self.alpha += out.w_alpha * dt
        self.k = end
        return self.done

    def report(self) -> FeasibilityReport:
        if not self.done:
            raise RuntimeError("the check has not run through")
        L = self.limits
        t = self._t - self.t_offset_s
        viol: list[Violation] = []
        lo_v, hi_v = np.array(L.volume_min_m), np.array(L.volume_max_m)

        def first(mask: np.ndarray) -> int | None:
            idx = np.flatnonzero(mask)
            return int(idx[0]) if idx.size else None

        def add(what, mask2d, values, worst_fn, limit, detail_fmt, why_fmt):
            mask = mask2d.any(axis=1) if mask2d.ndim == 2 else mask2d
            i = first(mask)
            if i is None:
                return
            j = int(np.flatnonzero(mask2d[i])[0]) if mask2d.ndim == 2 else 0
            worst = float(worst_fn(values))
            detail = detail_fmt.format(j=j + 1, ax="xyz"[j] if mask2d.ndim == 2 and j < 3 else "")
            viol.append(Violation(what, float(t[i]), self._phase[i], worst, float(limit), detail,
                                  why_fmt.format(t=t[i], ph=self._phase[i], d=detail, v=worst,
                                                 lim=limit)))

        al, ar, wb, wr = self._alpha, self._alpha_rate, self._wbar, self._wbar_rate
        deg = math.degrees
        add("tilt", (al > L.tilt_max_rad) | (al < L.tilt_min_rad), np.abs(al), np.max,
            max(L.tilt_max_rad, -L.tilt_min_rad), "alpha_{j}",
            "tilt {d} beyond its end stop at t = {t:.2f} s ({ph}): worst "
            + "{v:.3f} rad, end stop {lim:.3f} rad")
        add("tilt_rate", np.abs(ar) > L.tilt_rate_max_rad_s, np.abs(ar), np.max,
            L.tilt_rate_max_rad_s, "alpha_{j}",
            "tilt rate of {d} above the servo's maximum at t = {t:.2f} s ({ph}): worst "
            "{v:.2f} rad/s, limit {lim:.2f} rad/s")
        add("spin_low", wb < L.wbar_min_rad_s, wb, np.min, L.wbar_min_rad_s, "wbar_{j}",
            "spin {d} below wbar_min at t = {t:.2f} s ({ph}): lowest {v:.0f} rad/s, limit "
            "{lim:.0f} rad/s")
        add("spin_high", wb > L.wbar_max_rad_s, wb, np.max, L.wbar_max_rad_s, "wbar_{j}",
            "spin {d} above wbar_max at t = {t:.2f} s ({ph}): highest {v:.0f} rad/s, limit "
            "{lim:.0f} rad/s")
        add("spin_rate", np.abs(wr) > L.spin_rate_max_rad_s2, np.abs(wr), np.max,
            L.spin_rate_max_rad_s2, "wbar_{j}",
            "spin rate of {d} above the limit at t = {t:.2f} s ({ph}): worst {v:.0f} "
            "rad/s^2, limit {lim:.0f} rad/s^2")
        finite_H = np.where(np.isfinite(self._H), self._H, np.inf)
        add("H", finite_H > L.H_max, finite_H, np.max, L.H_max, "H",
            "null-space cost H above its limit at t = {t:.2f} s ({ph}): worst {v:.3g}, "
            "limit {lim:.3g}")
        add("singular", self._sigma < L.sigma_ratio_min, self._sigma, np.min, L.sigma_ratio_min,
            "A", "allocation A near singular at t = {t:.2f} s ({ph}): sigma_min/sigma_max "
            "{v:.2e}, limit {lim:.1e}")
        p = self._p
        add("volume", (p < lo_v) | (p > hi_v), p, lambda v: 0.0, 0.0, "{ax}",
            "leaves the flight volume in {d} at t = {t:.2f} s ({ph})")
        for v in viol:   # the volume's worst: the farthest outside, and the corner crossed
            if v.what == "volume":
                out = np.maximum(lo_v - p, 0.0) + np.maximum(p - hi_v, 0.0)
                v.value = float(out.max())
                ax = "xyz".index(v.detail)
                i = int(np.argmax(out[:, ax]))
                lim = hi_v[ax] if p[i, ax] > hi_v[ax] else lo_v[ax]
                v.limit = float(lim)
                v.why += (f": {v.detail} = {p[i, ax]:.3f} m at t = {t[i]:.2f} s, volume "
                          f"[{lo_v[ax]:g}, {hi_v[ax]:g}] m")
        maxima = {
            "tilt_abs_max_deg": deg(float(np.abs(al).max())),
            "tilt_rate_abs_max_rad_s": float(np.abs(ar).max()),
            "wbar_min_rad_s": float(wb.min()), "wbar_max_rad_s": float(wb.max()),
            "spin_rate_abs_max_rad_s2": float(np.abs(wr).max()),
            "H_max": float(np.max(self._H)),
            "sigma_ratio_min": float(self._sigma.min()),
            "p_min_m": p.min(axis=0).tolist(), "p_max_m": p.max(axis=0).tolist(),
            "roll_abs_max_deg": deg(float(np.abs(self._rpy[:, 0]).max())),
            "pitch_abs_max_deg": deg(float(np.abs(self._rpy[:, 1]).max())),
        }
        traces = {"t_s": t, "p_W": p, "rpy_rad": self._rpy, "alpha_rad": al,
                  "alpha_rate_rad_s": ar, "wbar_rad_s": wb, "wbar_rate_rad_s2": wr,
                  "H": self._H, "sigma_ratio": self._sigma}
        return FeasibilityReport(not viol, viol, maxima, L, float(self.mission.duration_s),
                                 traces)


def check(mission, params: Params, limits: Limits, rate_hz: float = 100.0,
          t_offset_s: float = 0.0) -> FeasibilityReport:
    c = FeasibilityCheck(mission, params, limits, rate_hz, t_offset_s)
    c.advance(c.n)
    return c.report()
