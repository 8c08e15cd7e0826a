"""Actuator models on the plant side: tilt servos, transport delay, sample clocks, motor loop.

Continuous-time pieces (``ServoDynamics``, ``MotorLoop``) are pure functions of state and
input, meant for the simulator's ODE right-hand side. ``DelayLine`` and ``RateSampler``
model the discrete links (PWM/serial) and are stepped with explicit times; nothing here
reads a clock.

Per-call work is done on plain Python floats: for four channels, a scalar loop is several
times cheaper than a chain of small numpy ufunc calls (see docs/servo.md, "Cost").
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from holofc.slotstate import Slotted

# Eq. (28): G_est(s) = (0.4 s + 6) / (0.06 s^2 + s + 6), identified at hover spin speed.
G_EST_NUM: tuple[float, float] = (0.4, 6.0)
G_EST_DEN: tuple[float, float, float] = (0.06, 1.0, 6.0)


def normalized_servo_tf(
    num: Sequence[float] = G_EST_NUM, den: Sequence[float] = G_EST_DEN
) -> tuple[float, float, float, float]:
    """(b1, b0, a1, a0) of (b1 s + b0)/(s^2 + a1 s + a0) from a 1st/2nd-order num/den."""
    if len(num) != 2 or len(den) != 3 or den[0] == 0.0:
        raise ValueError("servo model: need num=(n1, n0) and den=(d2, d1, d0) with d2 != 0")
    d2 = float(den[0])
    return float(num[0]) / d2, float(num[1]) / d2, float(den[1]) / d2, float(den[2]) / d2


_B1, _B0, _A1, _A0 = normalized_servo_tf()


def _floats(x) -> list[float]:
    """A list of floats from an ndarray or a sequence (cheap for 4 channels)."""
    return x.tolist() if isinstance(x, np.ndarray) else [float(v) for v in x]


@dataclass(frozen=True)
class ServoDynamics:
    """Tilt servo G(s) = (b1 s + b0)/(s^2 + a1 s + a0) (eq. (28) normalized), rate-limited.

    Observable canonical form with alpha as the first state (so alpha can be rate-limited
    and stopped directly):

        alpha_dot = clip(-a1 alpha + x2 + b1 u, +-rate_max)   (0 at an end stop, pushing out)
        x2_dot    = -a0 alpha + b0 u

    u is the commanded angle alpha_des as the servo receives it (after the link delay).
    The feedthrough b1 makes alpha_dot jump when u steps: see ``velocity_jump``.

    x2 integrates b0 u - a0 alpha, i.e. (for DC gain 1) the position error. While
    alpha_dot is clipped, hold_x2_when_clipped stops that integration whenever it would
    push further into the limit (conditional integration, as a servo's own position
    loop does). Without it a long rate-limited move stores a large overshoot and a servo
    driven into its end stop stays there for tens of seconds (docs/servo.md).
    """

    b1: float = _B1
    b0: float = _B0
    a1: float = _A1
    a0: float = _A0
    rate_max_rad_s: float = 4.1  # Sect. IV-A, Robbe S3150
    alpha_min_rad: float = -math.pi / 2  # Sect. IV-A, mechanical end stops
    alpha_max_rad: float = math.pi / 2
    rate_limit: bool = True
    end_stops: bool = True
    hold_x2_when_clipped: bool = True

    def __post_init__(self) -> None:
        if not (self.a1 > 0.0 and self.a0 > 0.0):
            raise ValueError(f"ServoDynamics: a1={self.a1}, a0={self.a0} must be > 0 (stable)")
        if self.b0 == 0.0:
            raise ValueError("ServoDynamics: b0 must be != 0 (no DC path)")
        if not self.rate_max_rad_s > 0.0:
            raise ValueError(f"ServoDynamics: rate_max_rad_s={self.rate_max_rad_s} must be > 0")
        if not self.alpha_min_rad < self.alpha_max_rad:
            raise ValueError("ServoDynamics: alpha_min_rad must be < alpha_max_rad")

    @classmethod
    def from_tf(cls, num: Sequence[float], den: Sequence[float], **kw) -> ServoDynamics:
        """Build from an un-normalized transfer function like (28)."""
        b1, b0, a1, a0 = normalized_servo_tf(num, den)
        return cls(b1=b1, b0=b0, a1=a1, a0=a0, **kw)

    @property
    def dc_gain(self) -> float:
        return self.b0 / self.a0

    def _rate(self, alpha: float, x2: float, u: float) -> tuple[float, int]:
        """(alpha_dot, sat) for one channel; sat = +1/-1: clipped or stopped going up/down."""
        v = -self.a1 * alpha + x2 + self.b1 * u
        sat = 0
        if self.rate_limit:
            r = self.rate_max_rad_s
            if v > r:
                v, sat = r, 1
            elif v < -r:
                v, sat = -r, -1
        if self.end_stops:
            if alpha >= self.alpha_max_rad and v > 0.0:
                v, sat = 0.0, 1
            elif alpha <= self.alpha_min_rad and v < 0.0:
                v, sat = 0.0, -1
        return v, sat

    def derivatives(self, alpha_rad, x2, u_rad, out=None):
        """(alpha_dot, alpha_ddot, x2_dot) for all channels.

        alpha_ddot is d(alpha_dot)/dt for constant u (the tilt acceleration the full
        dynamics (1)-(5) needs); it is 0 while alpha_dot is clipped or stopped.
        out: optional tuple of three float arrays to write into (no allocation).
        """
        al, x2l, ul = _floats(alpha_rad), _floats(x2), _floats(u_rad)
        n = len(al)
        ad, add, x2d = [0.0] * n, [0.0] * n, [0.0] * n
        a1, a0, b0 = self.a1, self.a0, self.b0
        hold = self.hold_x2_when_clipped
        for i in range(n):
            a, u = al[i], ul[i]
            v, sat = self._rate(a, x2l[i], u)
            xd = -a0 * a + b0 * u
            if sat and hold and xd * sat > 0.0:
                xd = 0.0
            ad[i] = v
            x2d[i] = xd
            add[i] = 0.0 if sat else -a1 * v + xd
        if out is None:
            return np.array(ad), np.array(add), np.array(x2d)
        out[0][:] = ad
        out[1][:] = add
        out[2][:] = x2d
        return out

    def velocity_jump(self, alpha_rad, x2, u_old_rad, u_new_rad, out=None):
        """alpha_dot(u_new) - alpha_dot(u_old) at fixed state (feedthrough b1, saturated).

        The simulator applies the matching momentum-conserving impulse to the propeller
        group when the delayed command steps.
        """
        al, x2l = _floats(alpha_rad), _floats(x2)
        uo, un = _floats(u_old_rad), _floats(u_new_rad)
        d = [self._rate(al[i], x2l[i], un[i])[0] - self._rate(al[i], x2l[i], uo[i])[0]
             for i in range(len(al))]
        if out is None:
            return np.array(d)
        out[:] = d
        return out

    def equilibrium_input(self, alpha_rad):
        """u that holds alpha at rest: u = (a0/b0) alpha (= alpha for DC gain 1)."""
        return np.asarray(alpha_rad, dtype=float) * (self.a0 / self.b0)

    def equilibrium_state(self, alpha_rad):
        """x2 at rest at alpha: x2 = (a1 - b1 a0/b0) alpha."""
        return np.asarray(alpha_rad, dtype=float) * (self.a1 - self.b1 * self.a0 / self.b0)

    def clip_alpha(self, alpha_rad, out=None):
        """Project alpha onto the end stops (the integrator may step slightly past one)."""
        if self.end_stops:
            return np.clip(alpha_rad, self.alpha_min_rad, self.alpha_max_rad, out=out)
        if out is None:
            return np.array(alpha_rad, dtype=float)
        out[:] = alpha_rad
        return out


class ServoLinkage:
    """Dead band and backlash between the tilt command a servo receives and the angle its
    propeller group is driven to (the simulator's model mismatch, holofc.sim.plant.realism).

    dead band d: the servo's position loop ignores a new command within d of the target
    it holds (a digital servo's dead band, a few us of pulse width);
    backlash b: the group follows that target through a play of total width b (gears and
    linkage): the angle moves only once the play is taken up, and stops b/2 short of the
    target after each reversal (a play operator, Krasnosel'skii-Pokrovskii).

    Both act on the command, the only input that changes between two servo updates, so
    the servo's continuous model (ServoDynamics) is left as it is. With d = b = 0 it
    passes the command through unchanged.
    """

    def __init__(self, n: int, dead_band_rad: float = 0.0, backlash_rad: float = 0.0) -> None:
        if not (dead_band_rad >= 0.0 and backlash_rad >= 0.0):
            raise ValueError(f"ServoLinkage: dead_band_rad={dead_band_rad}, backlash_rad="
                             f"{backlash_rad} must be >= 0")
        self.n = n
        self.dead_band_rad = float(dead_band_rad)
        self.half_play_rad = 0.5 * float(backlash_rad)
        self.target = [0.0] * n
        self.out = [0.0] * n

    @property
    def passthrough(self) -> bool:
        return self.dead_band_rad == 0.0 and self.half_play_rad == 0.0

    def reset(self, u_rad) -> None:
        """At rest on u (play centred)."""
        self.target = _floats(u_rad)
        self.out = list(self.target)

    def apply(self, u_rad) -> list[float]:
        """The angle the servo drives its group to, for command u (a new list)."""
        d, h = self.dead_band_rad, self.half_play_rad
        tgt, out = self.target, self.out
        for i, u in enumerate(_floats(u_rad)):
            if abs(u - tgt[i]) > d:
                tgt[i] = u
            t = tgt[i]
            if t > out[i] + h:
                out[i] = t - h
            elif t < out[i] - h:
                out[i] = t + h
        return list(out)


class DelayLine:
    """Transport delay with zero-order hold: value_at(t) = last value pushed at <= t - delay.

    Preallocated ring buffer of ``capacity`` samples. A query older than the oldest sample
    still held raises (the buffer was too small), instead of returning a wrong value.
    Times must be pushed in non-decreasing order; queries may go back in time (rejected
    integrator steps) as long as the sample is still held.
    """

    def __init__(
        self,
        n_channels: int,
        delay_s: float,
        capacity: int,
        initial=0.0,
        tol_s: float = 1e-9,
    ) -> None:
        if n_channels < 1:
            raise ValueError(f"DelayLine: n_channels={n_channels} must be >= 1")
        if not delay_s >= 0.0:
            raise ValueError(f"DelayLine: delay_s={delay_s} must be >= 0")
        if capacity < 2:
            raise ValueError(f"DelayLine: capacity={capacity} must be >= 2")
        self.n_channels = n_channels
        self.delay_s = float(delay_s)
        self.capacity = capacity
        self.tol_s = float(tol_s)
        self._times = [0.0] * capacity
        self._values = np.zeros((capacity, n_channels))
        self._initial = np.empty(n_channels)
        self._initial[:] = initial
        # read-only views handed out by value_at()
        self._values_ro = self._values.view()
        self._values_ro.flags.writeable = False
        self._initial_ro = self._initial.view()
        self._initial_ro.flags.writeable = False
        self._head = -1  # index of the newest sample
        self._count = 0  # samples held (<= capacity)
        self._overwritten = False

    def reset(self, initial=None) -> None:
        """Forget all samples; optionally change the value before the first push."""
        if initial is not None:
            self._initial[:] = initial
        self._head, self._count, self._overwritten = -1, 0, False

    def push(self, t_s: float, value) -> None:
        """Record value (length n_channels) as sent at t_s."""
        if self._count and t_s < self._times[self._head]:
            raise ValueError(
                f"DelayLine.push: t_s={t_s} is before the last push {self._times[self._head]}"
            )
        h = (self._head + 1) % self.capacity
        self._times[h] = t_s
        self._values[h] = value
        self._head = h
        if self._count < self.capacity:
            self._count += 1
        else:
            self._overwritten = True

    def value_at(self, t_s: float, out=None):
        """Value seen at the far end at t_s. Returns out, or a read-only view (do not keep)."""
        t_q = t_s - self.delay_s + self.tol_s
        times, cap = self._times, self.capacity
        i = self._head
        for _ in range(self._count):
            if times[i] <= t_q:
                row = self._values_ro[i]
                break
            i = (i - 1) % cap
        else:
            if self._overwritten:
                raise LookupError(
                    f"DelayLine.value_at: t_s={t_s} needs a sample older than the oldest held; "
                    f"capacity={cap} is too small for delay_s={self.delay_s}"
                )
            row = self._initial_ro
        if out is None:
            return row
        out[:] = row
        return out


class RateSampler(Slotted):
    """Fires once per period of a fixed-rate link (e.g. 55 Hz servo PWM), without drift.

    The k-th tick is at phase_s + k / rate_hz, computed from the integer k each time
    (never by accumulating a float period). due(t) is true at the first call with
    t >= the next tick; ticks that fall between two calls are counted in ``missed``.
    """

    __slots__ = ("rate_hz", "phase_s", "tol_s", "_k", "ticks", "missed", "__dict__")

    def __init__(self, rate_hz: float, phase_s: float = 0.0, tol_s: float = 1e-9) -> None:
        if not rate_hz > 0.0:
            raise ValueError(f"RateSampler: rate_hz={rate_hz} must be > 0")
        self.rate_hz = float(rate_hz)
        self.phase_s = float(phase_s)
        self.tol_s = float(tol_s)
        self.reset()

    @property
    def period_s(self) -> float:
        return 1.0 / self.rate_hz

    def reset(self) -> None:
        self._k = 0  # index of the next tick
        self.ticks = 0  # due() returned true this many times
        self.missed = 0  # ticks skipped because no call fell in their period

    def tick_time_s(self, k: int) -> float:
        return self.phase_s + k / self.rate_hz

    @property
    def next_due_s(self) -> float:
        return self.tick_time_s(self._k)

    def due(self, t_s: float) -> bool:
        t = t_s + self.tol_s
        if t < self.phase_s + self._k / self.rate_hz:
            return False
        k_now = math.floor((t - self.phase_s) * self.rate_hz)  # latest tick at or before t
        if k_now < self._k:  # float rounding at the boundary: the tick test above wins
            k_now = self._k
        self.missed += k_now - self._k
        self._k = k_now + 1
        self.ticks += 1
        return True


class MotorLoop:
    """BL-Ctrl speed loop (Sect. IV-B: a PID on the spin speed) as a first-order lag.

    wbar_dot_i = (d_i * clip(cmd_i, 0, wbar_max) - wbar_i) / tau, with the motor's spin
    direction d_i = +-1 fixed by wiring (PAPER_NOTES 1: propellers 2 and 4 spin negative).
    tau is tau_up_s when the speed magnitude rises and tau_down_s when it falls (ESCs
    without active braking spin down slower); both default to 30 ms (docs/servo.md).
    """

    def __init__(
        self,
        tau_up_s: float = 0.030,
        wbar_max_rad_s: float = 750.0,
        directions: Sequence[float] = (1.0, -1.0, 1.0, -1.0),
        tau_down_s: float | None = None,
    ) -> None:
        tau_down = tau_up_s if tau_down_s is None else tau_down_s
        if not (tau_up_s > 0.0 and tau_down > 0.0):
            raise ValueError(f"MotorLoop: tau_up_s={tau_up_s}, tau_down_s={tau_down} must be > 0")
        if not wbar_max_rad_s > 0.0:
            raise ValueError(f"MotorLoop: wbar_max_rad_s={wbar_max_rad_s} must be > 0")
        dirs = [float(d) for d in directions]
        if any(d not in (1.0, -1.0) for d in dirs):
            raise ValueError(f"MotorLoop: directions={directions} must be +1 or -1 each")
        self.tau_up_s = float(tau_up_s)
        self.tau_down_s = float(tau_down)
        self.wbar_max_rad_s = float(wbar_max_rad_s)
        self.directions = tuple(dirs)

    @property
    def n_motors(self) -> int:
        return len(self.directions)

    def target(self, wbar_cmd_magnitude_rad_s, out=None):
        """Signed steady-state speed for a commanded magnitude (clipped to [0, wbar_max])."""
        c = _floats(wbar_cmd_magnitude_rad_s)
        m = self.wbar_max_rad_s
        r = [d * min(max(ci, 0.0), m) for d, ci in zip(self.directions, c, strict=True)]
        if out is None:
            return np.array(r)
        out[:] = r
        return out

    def derivatives(self, wbar_rad_s, wbar_cmd_magnitude_rad_s, out=None):
        """wbar_dot for all motors (rad/s^2)."""
        w = _floats(wbar_rad_s)
        c = _floats(wbar_cmd_magnitude_rad_s)
        m, tu, td = self.wbar_max_rad_s, self.tau_up_s, self.tau_down_s
        r = [0.0] * len(w)
        for i, d in enumerate(self.directions):
            tgt = d * min(max(c[i], 0.0), m)
            tau = tu if abs(tgt) > abs(w[i]) else td
            r[i] = (tgt - w[i]) / tau
        if out is None:
            return np.array(r)
        out[:] = r
        return out
