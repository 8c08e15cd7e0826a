"""Phase lock of the 500 Hz tick to the IMU board's 250 Hz frames.

The daemon's timer and the IMU board's clock are independent, so the time from an
IMU_DATA's arrival to the tick that uses it is any of 0-2 ms and drifts. Its SPIN_CMD then
reaches the uC board's next read one read period later when the tick comes late, and the
emulated flights' attitude error grew with it (measured: docs/performance.md, "Phase lock
to the IMU frames"; issue 4). The lock measures that lag on every tick that
consumes a new frame and, twice a second, moves the timer's phase by at most max_step
toward target: a moved deadline lengthens or shortens one period by the step (kept small
and rare so the period-error statistics keep their meaning; each move is counted).

Pure: the caller passes the lags; adjustment() says how far to move the timer.
"""

from __future__ import annotations

from holofc.slotstate import Slotted

__all__ = ["ImuPhaseLock"]


class ImuPhaseLock(Slotted):
    __slots__ = ("period_ns", "target_ns", "max_step_ns", "every_ticks", "_lags", "_n",
                 "_ticks", "shifts", "shifted_ns", "last_median_ns", "__dict__")

    def __init__(self, period_ns: int, target_ns: int, max_step_ns: int,
                 every_ticks: int = 250, window: int = 63):
        if not 0 <= target_ns < period_ns:
            raise ValueError(f"target {target_ns} ns must be in [0, period {period_ns} ns)")
        if not 0 < max_step_ns <= period_ns // 2:
            raise ValueError(f"max step {max_step_ns} ns must be in (0, period / 2]")
        self.period_ns = period_ns
        self.target_ns = target_ns
        self.max_step_ns = max_step_ns
        self.every_ticks = every_ticks
        self._lags = [0] * window      # ring of the latest lags [ns]
        self._n = 0
        self._ticks = 0
        self.shifts = 0                # timer moves so far
        self.shifted_ns = 0            # their sum (signed)
        self.last_median_ns = -1       # lag median at the last decision (-1: none yet)

    def on_frame(self, lag_ns: int) -> None:
        """Lag from an IMU_DATA's arrival to the wake-up of the tick that consumed it."""
        if lag_ns < 0:
            return
        # a frame consumed one or more ticks late counts by its phase within a period
        self._lags[self._n % len(self._lags)] = lag_ns % self.period_ns
        self._n += 1

    def adjustment(self) -> int:
        """Called once per tick: ns to move the timer's deadlines by (negative: earlier),
        0 most of the time. A decision needs a full window of lags since the last move."""
        self._ticks += 1
        if self._ticks < self.every_ticks or self._n < len(self._lags):
            return 0
        self._ticks = 0
        lags = sorted(self._lags)
        med = lags[len(lags) // 2]
        self.last_median_ns = med
        err = med - self.target_ns
        # the shorter way round the period: a lag just above 0 and one just below a
        # period are both near an arrival
        half = self.period_ns // 2
        if err > half:
            err -= self.period_ns
        elif err < -half:
            err += self.period_ns
        if abs(err) < self.max_step_ns // 4:  # dead band: no move for small errors
            return 0
        step = max(-self.max_step_ns, min(self.max_step_ns, -err))
        self._n = 0  # lags from before the move no longer describe the phase
        self.shifts += 1
        self.shifted_ns += step
        return step
