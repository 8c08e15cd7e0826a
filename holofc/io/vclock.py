"""The daemon's clock and timer driven from outside: `holofc run --lockstep DIR`.

What it is for: `holofc bench` counts every instruction of the daemon process under
valgrind's callgrind (holofc.daemoncount), where the process runs 50-100x slower than
native; on CLOCK_MONOTONIC and a timerfd it would miss every deadline and fly nothing
like a flight. So the driver (the emulated world and the ground station, in another
process, not counted) owns the time, and the daemon runs its own shell, unchanged but
for these two objects, in lockstep with it:

  clock  DIR/clock, two int64 mapped by both processes: [0] the virtual time in ns,
         which only the driver writes; [1] how many times the daemon read it, which
         only the daemon writes. The shell reads the time only through Daemon.clock (a
         serial read's arrival, a mocap sample's arrival, the tick), so the driver sets
         [0] to an item's arrival time, hands the item over (pty write, Zenoh put) and
         waits until [1] has moved: the daemon has stamped it, at that time.
  timer  DIR/control.sock (the driver listens): where the timerfd would wake the loop,
         a message (t_ns, tick index, flags) does, and the tick runs as the timerfd's
         wake-up runs it (holofc.io.timer.PeriodicTimer's interface: shift, the period
         error and lateness, 0 here); after the tick and the work it scheduled
         (call_soon: telemetry, events, the log's flush) an ack (the next deadline, the
         uC link's bytes written so far) tells the driver the tick is over. flags ask
         for callgrind's client requests at the wake-up, before the tick: instrument
         from here on, zero the counts, dump them (holofc._probe).

Never in flight: the daemon's clock there is CLOCK_MONOTONIC and its timer a timerfd.
"""

from __future__ import annotations

import asyncio
import mmap
import os
import socket
import struct
from collections.abc import Callable
from pathlib import Path
from types import ModuleType

from holofc.io.timer import PeriodicTimer

__all__ = ["VirtualClock", "LockstepTimer", "CLOCK_FILE", "CONTROL_SOCKET", "TICK", "ACK",
           "START", "ZERO", "DUMP"]

CLOCK_FILE = "clock"
CONTROL_SOCKET = "control.sock"
TICK = struct.Struct("<qqq")      # driver -> daemon: t_ns, tick index, flags
ACK = struct.Struct("<qq")        # daemon -> driver: next deadline ns, uC bytes written
FIRST = struct.Struct("<q")       # daemon -> driver once, at start: the first deadline
START, ZERO, DUMP = 1, 2, 4       # flags: callgrind instrumentation on, zero, dump


class VirtualClock:
    """The time in DIR/clock (see module doc); calling it counts the read (in C where
    holofc._probe is built: a read then costs the counted daemon about what
    time.monotonic_ns() would)."""

    __slots__ = ("_mm", "_v", "read")

    def __init__(self, path: str | Path, *, create: bool = False):
        flags = os.O_RDWR | (os.O_CREAT if create else 0)
        fd = os.open(path, flags, 0o600)
        try:
            if create:
                os.ftruncate(fd, 16)
            self._mm = mmap.mmap(fd, 16)
        finally:
            os.close(fd)
        self._v = memoryview(self._mm).cast("q")
        try:
            from holofc import _probe
            self.read = _probe.Clock(self._mm)
        except (ImportError, AttributeError):
            self.read = self._read

    def _read(self) -> int:
        v = self._v
        v[1] += 1
        return v[0]

    def __call__(self) -> int:
        return self.read()

    # the driver's side
    def set(self, t_ns: int) -> None:
        self._v[0] = t_ns

    @property
    def now_ns(self) -> int:
        return self._v[0]

    @property
    def reads(self) -> int:
        return self._v[1]

    def close(self) -> None:
        self.read = None
        self._v.release()
        self._mm.close()


class LockstepTimer(PeriodicTimer):
    """PeriodicTimer woken by the driver's tick messages instead of a timerfd (module
    doc): the same statistics and callback (PeriodicTimer._wake), the same shift.

    report() -> int: what the ack carries besides the next deadline (the daemon gives
    its uC link's bytes written)."""

    _loop: asyncio.AbstractEventLoop   # required here (PeriodicTimer's may be None)

    def __init__(self, period_s: float, callback: Callable[[int, int, int], None], *,
                 loop: asyncio.AbstractEventLoop, control: str | Path,
                 clock: Callable[[], int], report: Callable[[], int] = lambda: 0):
        super().__init__(period_s, callback, loop=loop)
        self._control = str(control)
        self._clock = clock
        self.report = report
        self._sock: socket.socket | None = None
        self._probe: ModuleType | None = None   # holofc._probe, on the first flags

    @property
    def running(self) -> bool:
        return self._sock is not None

    def fileno(self) -> int:
        return self._sock.fileno() if self._sock is not None else -1

    def start(self, start_ns: int | None = None) -> None:
        if self._sock is not None:
            raise RuntimeError("LockstepTimer already started")
        self.start_ns = self._clock() + self.period_ns if start_ns is None else start_ns
        self.tick_index = -1
        self.last_wake_ns = 0
        s = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            s.connect(self._control)
            s.sendall(FIRST.pack(self.start_ns))
            self._loop.add_reader(s.fileno(), self._on_readable)
        except BaseException:
            s.close()
            raise
        self._sock = s

    def shift(self, delta_ns: int) -> None:
        if abs(delta_ns) >= self.period_ns:
            raise ValueError(f"shift {delta_ns} ns: must be below one period")
        self.start_ns += delta_ns   # the next ack tells the driver the new deadline

    def close(self) -> None:
        s, self._sock = self._sock, None
        if s is not None:
            try:
                self._loop.remove_reader(s.fileno())
            except (RuntimeError, ValueError):
                pass
            s.close()

    def _on_readable(self) -> None:
        assert self._sock is not None   # the reader is removed before the socket goes
        msg = self._sock.recv(TICK.size, socket.MSG_WAITALL)
        if len(msg) < TICK.size:
            os._exit(0)   # the driver is gone: nothing to flush or land, it was a bench
        t_ns, tick_index, flags = TICK.unpack(msg)
        if flags:
            if self._probe is None:
                from holofc import _probe
                self._probe = _probe
            if flags & START:
                self._probe.cg_start()
            if flags & ZERO:
                self._probe.cg_zero()
            if flags & DUMP:
                self._probe.cg_dump("tick")
        self._wake(t_ns, max(1, tick_index - self.tick_index))
        # what the tick scheduled runs first (call_soon is FIFO); _ready: the private
        # queue of asyncio's BaseEventLoop, not in AbstractEventLoop's type
        if self._loop._ready:  # type: ignore[attr-defined]
            self._loop.call_soon(self._ack)
        else:                   # nothing: the loop would wait now, as after a timerfd tick
            self._ack()

    def _ack(self) -> None:
        if self._sock is not None:
            self._sock.sendall(ACK.pack(self.deadline_ns(self.tick_index + 1), self.report()))
