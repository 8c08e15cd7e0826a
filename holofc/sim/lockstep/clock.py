"""The core's timer on the virtual clock: its deadlines, the phase lock's shifts, stalls."""

from __future__ import annotations

__all__ = ["VirtualClock"]


class VirtualClock:
    """Tick k's deadline at start_ns + k * period_ns (start_ns: the seed's phase, moved by
    the phase lock's shifts). A stall (t0_ns, t1_ns), the daemon not running, lets the
    deadlines inside it pass: the tick that ends it runs at t1_ns, late, numbered by the
    deadlines passed (missed = how many were skipped), as on the real machine."""

    __slots__ = ("period_ns", "start_ns", "k_next", "stalls", "_i", "t_last_tick_ns")

    def __init__(self, period_ns: int, phase_ns: int, stalls_ns: list | tuple = ()):
        self.period_ns = period_ns
        self.start_ns = phase_ns          # tick 0's deadline
        self.k_next = 0                   # the next deadline's index
        self.stalls = sorted(stalls_ns)   # (t0_ns, t1_ns)
        self._i = 0                       # the first stall not yet over
        self.t_last_tick_ns: int | None = None

    def next_tick_ns(self) -> int:
        """When the core's next tick runs: its deadline, or the end of the stall it is in."""
        t_c = self.start_ns + self.k_next * self.period_ns
        stalls = self.stalls
        i = self._i
        while i < len(stalls) and stalls[i][1] <= t_c:
            i += 1
        if i < len(stalls) and stalls[i][0] <= t_c < stalls[i][1]:
            return stalls[i][1]
        return t_c

    def due(self, t_w: int) -> tuple[int, int, int, bool] | None:
        """The next tick if it runs by t_w: (t_tick_ns, k_tick, missed, late); None if its
        deadline is later, or a stall holds it past t_w (the world goes on without it)."""
        t_c = self.start_ns + self.k_next * self.period_ns
        if t_c > t_w:
            return None
        stalls = self.stalls
        n = len(stalls)
        while self._i < n and stalls[self._i][1] <= t_c:
            self._i += 1
        if self._i < n and stalls[self._i][0] <= t_c < stalls[self._i][1]:
            late = stalls[self._i][1]
            if late > t_w:
                return None
            self._i += 1
            k_tick = (late - self.start_ns) // self.period_ns
            return late, k_tick, k_tick - self.k_next, True
        return t_c, self.k_next, 0, False

    def period_error_ns(self, t_tick: int) -> int:
        """|this tick's interval - the period| (0 for the first tick)."""
        last = self.t_last_tick_ns
        return 0 if last is None else abs(t_tick - last - self.period_ns)

    def ticked(self, t_tick: int, k_tick: int, shift_ns: int = 0) -> None:
        """Tick k_tick ran at t_tick; the phase lock moved the timer by shift_ns."""
        if shift_ns:
            self.start_ns += shift_ns
        self.t_last_tick_ns = t_tick
        self.k_next = k_tick + 1
