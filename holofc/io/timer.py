"""Periodic tick source for the control loop: a Linux timerfd in the asyncio loop.

Why timerfd (see ARCHITECTURE.md, "Timing"): asyncio's own timers wake through
epoll with a timeout rounded up to whole milliseconds, which gives 0.2-0.8 ms of
period error at 500 Hz. A timerfd armed on CLOCK_MONOTONIC with an absolute
first deadline and an interval makes the kernel fire at start + k * period (no
drift), wakes epoll exactly when it expires, and its 8-byte expiration count
tells how many deadlines passed since the last read: missed ticks are counted,
never replayed.

Python 3.13 has os.timerfd_create; on 3.11 the same two libc calls go through
ctypes.
"""

from __future__ import annotations

import asyncio
import ctypes
import ctypes.util
import errno
import os
import time
from collections.abc import Callable

import numpy as np

CLOCK_MONOTONIC = time.CLOCK_MONOTONIC
TFD_TIMER_ABSTIME = 1
TFD_NONBLOCK = os.O_NONBLOCK
TFD_CLOEXEC = os.O_CLOEXEC
_NS_PER_S = 1_000_000_000

# callback(tick_index, expirations, wake_time_ns)
TickCallback = Callable[[int, int, int], None]


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


class _Itimerspec(ctypes.Structure):
    _fields_ = [("it_interval", _Timespec), ("it_value", _Timespec)]


_libc = None


def _load_libc():
    global _libc
    if _libc is None:
        lib = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        lib.timerfd_create.argtypes = [ctypes.c_int, ctypes.c_int]
        lib.timerfd_create.restype = ctypes.c_int
        lib.timerfd_settime.argtypes = [
            ctypes.c_int, ctypes.c_int,
            ctypes.POINTER(_Itimerspec), ctypes.POINTER(_Itimerspec),
        ]
        lib.timerfd_settime.restype = ctypes.c_int
        _libc = lib
    return _libc


def timerfd_create() -> int:
    """A non-blocking, close-on-exec timerfd on CLOCK_MONOTONIC."""
    if hasattr(os, "timerfd_create"):  # Python >= 3.13
        return os.timerfd_create(CLOCK_MONOTONIC, flags=TFD_NONBLOCK | TFD_CLOEXEC)
    fd = _load_libc().timerfd_create(CLOCK_MONOTONIC, TFD_NONBLOCK | TFD_CLOEXEC)
    if fd < 0:
        e = ctypes.get_errno()
        raise OSError(e, f"timerfd_create: {os.strerror(e)}")
    return fd


def timerfd_settime_abs(fd: int, first_deadline_ns: int, interval_ns: int) -> None:
    """Arm fd: first expiry at absolute CLOCK_MONOTONIC time, then every interval_ns.

    A first_deadline_ns of 0 disarms the timer (timerfd semantics).
    """
    if hasattr(os, "timerfd_settime_ns"):  # Python >= 3.13
        os.timerfd_settime_ns(fd, flags=TFD_TIMER_ABSTIME,
                              initial=first_deadline_ns, interval=interval_ns)
        return
    spec = _Itimerspec()
    spec.it_value.tv_sec, spec.it_value.tv_nsec = divmod(first_deadline_ns, _NS_PER_S)
    spec.it_interval.tv_sec, spec.it_interval.tv_nsec = divmod(interval_ns, _NS_PER_S)
    if _load_libc().timerfd_settime(fd, TFD_TIMER_ABSTIME, ctypes.byref(spec), None) != 0:
        e = ctypes.get_errno()
        raise OSError(e, f"timerfd_settime: {os.strerror(e)}")


class PeriodicTimer:
    """Calls callback(tick_index, expirations, wake_time_ns) once per timerfd wake-up.

    tick_index is the index of the latest deadline passed (0 for the deadline at
    start_ns, k for start_ns + k * period); expirations > 1 means that
    expirations - 1 deadlines were missed: they are added to missed_ticks and the
    callback still runs once. Deadlines are absolute, so a late tick does not
    shift the following ones.

    Statistics kept without allocation per tick: the period error
    |t_wake - t_prev_wake - period| (last, max) and the lateness
    t_wake - deadline of the oldest deadline served, i.e. the first missed one
    (last, max). With record_capacity > 0 the period errors
    of the first record_capacity wake-ups are also stored (for benchmarks).
    """

    def __init__(self, period_s: float, callback: TickCallback, *,
                 loop: asyncio.AbstractEventLoop | None = None,
                 record_capacity: int = 0):
        if not period_s > 0.0:
            raise ValueError(f"period_s must be > 0, got {period_s!r}")
        self.period_ns = round(period_s * _NS_PER_S)
        self._callback = callback
        self._loop = loop
        self._fd = -1
        self.start_ns = 0
        self.tick_index = -1
        self.wakeups = 0
        self.missed_ticks = 0
        self.spurious_wakeups = 0
        self.last_wake_ns = 0
        self.last_period_error_ns = 0
        self.max_period_error_ns = 0
        self.last_lateness_ns = 0
        self.max_lateness_ns = 0
        self._record = np.zeros(record_capacity, dtype=np.int64)
        self._n_recorded = 0

    @property
    def period_s(self) -> float:
        return self.period_ns / _NS_PER_S

    @property
    def running(self) -> bool:
        return self._fd >= 0

    def fileno(self) -> int:
        return self._fd

    def deadline_ns(self, tick_index: int) -> int:
        """Absolute CLOCK_MONOTONIC deadline of tick tick_index."""
        return self.start_ns + tick_index * self.period_ns

    def start(self, start_ns: int | None = None) -> None:
        """Arm the timer; tick 0 fires at start_ns (default: one period from now)."""
        if self._fd >= 0:
            raise RuntimeError("PeriodicTimer already started")
        loop = self._loop or asyncio.get_running_loop()
        self._loop = loop
        if start_ns is None:
            start_ns = time.monotonic_ns() + self.period_ns
        self.start_ns = start_ns
        self.tick_index = -1
        self.last_wake_ns = 0
        fd = timerfd_create()
        try:
            timerfd_settime_abs(fd, start_ns, self.period_ns)
            loop.add_reader(fd, self._on_readable)
        except BaseException:
            os.close(fd)
            raise
        self._fd = fd

    def shift(self, delta_ns: int) -> None:
        """Move every future deadline by delta_ns (the tick indices keep counting): the
        next period is delta_ns longer (later) or shorter (earlier). For phase-locking the
        tick to another clock (holofc.daemon.phase)."""
        if self._fd < 0:
            raise RuntimeError("PeriodicTimer not started")
        if abs(delta_ns) >= self.period_ns:
            raise ValueError(f"shift {delta_ns} ns: must be below one period")
        self.start_ns += delta_ns
        timerfd_settime_abs(self._fd, self.deadline_ns(self.tick_index + 1), self.period_ns)

    def close(self) -> None:
        if self._fd < 0:
            return
        fd, self._fd = self._fd, -1
        assert self._loop is not None   # a timerfd (fd >= 0) was added to it by start()
        try:
            self._loop.remove_reader(fd)
        except (RuntimeError, ValueError):  # loop already closed
            pass
        os.close(fd)

    def __enter__(self) -> PeriodicTimer:
        if self._fd < 0:
            self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def period_errors_ns(self) -> np.ndarray:
        """Copy of the recorded period errors (first record_capacity wake-ups)."""
        return self._record[: self._n_recorded].copy()

    def _on_readable(self) -> None:
        try:
            raw = os.read(self._fd, 8)
        except BlockingIOError:
            self.spurious_wakeups += 1  # epoll said readable, count already consumed
            return
        except OSError as e:
            if e.errno == errno.EINTR:
                return
            raise
        # The clock after the read: the count covers every deadline passed before the
        # read returned, so this time is never before the newest one it reports (read
        # first, a preemption between the two let a tick look early; seen under load).
        self._wake(time.monotonic_ns(), int.from_bytes(raw, "little"))

    def _wake(self, t_wake_ns: int, expirations: int) -> None:
        """The wake-up's statistics, then the callback (holofc.io.vclock's timer shares
        them: a lockstep count of the daemon counts this code)."""
        # Lateness of the oldest deadline this wake-up serves (the first missed one).
        late = t_wake_ns - self.start_ns - (self.tick_index + 1) * self.period_ns
        self.last_lateness_ns = late
        if late > self.max_lateness_ns:
            self.max_lateness_ns = late
        self.tick_index += expirations
        self.missed_ticks += expirations - 1
        self.wakeups += 1
        if self.last_wake_ns:
            err = t_wake_ns - self.last_wake_ns - self.period_ns
            if err < 0:
                err = -err
            self.last_period_error_ns = err
            if err > self.max_period_error_ns:
                self.max_period_error_ns = err
            if self._n_recorded < self._record.shape[0]:
                self._record[self._n_recorded] = err
                self._n_recorded += 1
        self.last_wake_ns = t_wake_ns
        self._callback(self.tick_index, expirations, t_wake_ns)
