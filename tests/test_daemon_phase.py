"""The tick's phase lock to the IMU frames (holofc.daemon.phase) and PeriodicTimer.shift."""

import asyncio
import time

import pytest

from holofc.daemon.phase import ImuPhaseLock
from holofc.io.timer import PeriodicTimer

P = 2_000_000  # 500 Hz


def _simulate(arrival_phase_ns: int, lock: ImuPhaseLock, ticks: int = 20_000):
    """IMU frames every 4 ms at arrival_phase_ns; ticks every 2 ms at the lock's phase.
    Returns the lag of every consumed frame (arrival to the first tick at or after it) and
    the lock's move count after each tick."""
    tick_phase = 0
    lags, shifts = [], []
    for k in range(ticks):
        t_tick = k * P + tick_phase
        # the newest frame that arrived at or before this tick, consumed once
        n = (t_tick - arrival_phase_ns) // (2 * P)
        t_arr = n * 2 * P + arrival_phase_ns
        if t_arr >= 0 and t_tick - t_arr < P:  # arrived since the previous tick
            lags.append(t_tick - t_arr)
            lock.on_frame(t_tick - t_arr)
        tick_phase += lock.adjustment()
        shifts.append(lock.shifts)
    return lags, shifts


@pytest.mark.parametrize("arrival_us", [50, 900, 1700, 1950, 3100])
def test_lock_brings_the_lag_to_the_target_and_stays(arrival_us):
    lock = ImuPhaseLock(P, target_ns=400_000, max_step_ns=200_000)
    lags, shifts = _simulate(arrival_us * 1000, lock)
    tail = lags[-500:]
    assert all(abs(lag - 400_000) <= 50_000 for lag in tail), (min(tail), max(tail))
    # it got there in few moves of at most 200 us each (one per 0.5 s), within 10 s
    assert 0 < lock.shifts <= 12 or abs(lags[0] - 400_000) <= 50_000
    assert shifts[5000] == shifts[-1], "no more moves once locked (dead band)"


def test_lock_ignores_single_late_frames():
    lock = ImuPhaseLock(P, target_ns=400_000, max_step_ns=200_000, every_ticks=10, window=9)
    for _ in range(8):
        lock.on_frame(400_000)
    lock.on_frame(1_900_000)  # one frame late: the median does not move
    assert all(lock.adjustment() == 0 for _ in range(10))
    assert lock.last_median_ns == 400_000


def test_lock_refuses_bad_settings():
    with pytest.raises(ValueError, match="target"):
        ImuPhaseLock(P, target_ns=P, max_step_ns=100_000)
    with pytest.raises(ValueError, match="max step"):
        ImuPhaseLock(P, target_ns=0, max_step_ns=P)


def test_timer_shift_moves_the_deadlines():
    """Real time: a late wake-up skips tick numbers (the timer reports each one once, in
    order), so what is asserted is what a stalled machine cannot break: the grid moved
    by the shift, and no tick after it woke before its moved deadline."""
    async def main():
        wakes = []
        shifted = []

        def cb(i, exp, t_ns):
            wakes.append((i, t_ns))
            if i >= 5 and not shifted:
                timer.shift(500_000)  # half a period later
                shifted.append(i)
            if i >= 12 and not done.done():
                timer.close()
                done.set_result(None)

        loop = asyncio.get_running_loop()
        done = loop.create_future()
        timer = PeriodicTimer(0.002, cb, loop=loop)
        start = time.monotonic_ns() + 5_000_000
        timer.start(start)
        await asyncio.wait_for(done, 5.0)
        return wakes, timer, start

    wakes, timer, start = asyncio.run(main())
    idx = [i for i, _ in wakes]
    print(f"\ntimer shift: ticks woken {idx}")
    assert idx == sorted(set(idx)) and idx[-1] >= 12
    assert timer.start_ns == start + 500_000
    # after the shift, ticks wake on the moved grid (never before their deadline)
    k = next(n for n, i in enumerate(idx) if i >= 5)
    for i, t in wakes[k + 1:]:
        assert t >= start + 500_000 + i * P
    with pytest.raises(RuntimeError, match="not started"):
        timer.shift(1000)
