"""Best-effort real-time set-up for the daemon process.

Each function tries one thing and returns an RtResult saying whether it took
effect and, if not, why (EPERM in an unprivileged container is normal, and the
loop runs anyway, only with more jitter). None of them raises on refusal.

Order matters (ARCHITECTURE.md, "Timing"): lock memory before I/O starts
(locking later stalled 8-38 ms), freeze the GC after start-up, then set the
scheduler.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import errno
import gc
import math
import os
import resource
from dataclasses import dataclass

MCL_CURRENT = 1
MCL_FUTURE = 2
MCL_ONFAULT = 4     # Linux 4.4: lock pages as they are faulted in, do not populate
_CAP_IPC_LOCK = 14
_CAP_SYS_NICE = 23


@dataclass(frozen=True)
class RtResult:
    name: str
    ok: bool
    reason: str

    def __str__(self) -> str:
        return f"{self.name}: {'ok' if self.ok else 'not applied'} ({self.reason})"


def _has_capability(bit: int) -> bool:
    """Whether the effective capability set holds capability number bit."""
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("CapEff:"):
                    return bool(int(line.split()[1], 16) >> bit & 1)
    except OSError:
        pass
    return False


def _errno_reason(e: int | None) -> str:
    # OSError.errno is None when Python code raises OSError(msg): os.strerror(None)
    # would raise TypeError out of the reason we report
    if e is None:
        return "OSError without errno"
    return f"{errno.errorcode.get(e, e)}: {os.strerror(e)}"


def lock_memory(future: bool = True, on_fault: bool = False) -> RtResult:
    """mlockall(MCL_CURRENT [| MCL_FUTURE] [| MCL_ONFAULT]): no page faults on the tick
    path once it has run.

    Without on_fault every mapping is made resident at once: every thread's whole stack
    (8 MB for a pthread), OpenBLAS's 32 MB buffers, every page of every library. With it
    a page is locked when first touched: what the process uses stays resident, the rest
    is not read in (the daemon's warm-up touches the tick's paths first; a path touched
    for the first time later faults once). A kernel without MCL_ONFAULT (before 4.4)
    refuses it: then everything is locked, as without on_fault.

    With MCL_FUTURE under a finite RLIMIT_MEMLOCK and without CAP_IPC_LOCK,
    later allocations (mmap, thread stacks, numpy buffers) would fail with
    ENOMEM once the limit is reached; that is worse than page faults, so it is
    refused here with a reason (the unit sets LimitMEMLOCK=infinity).
    """
    name = "mlockall"
    soft, _hard = resource.getrlimit(resource.RLIMIT_MEMLOCK)
    if future and soft != resource.RLIM_INFINITY and not _has_capability(_CAP_IPC_LOCK):
        return RtResult(name, False, f"RLIMIT_MEMLOCK={soft} bytes and no CAP_IPC_LOCK: "
                                     "MCL_FUTURE would make later allocations fail")
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
    except OSError as e:
        return RtResult(name, False, f"libc not loadable: {e}")
    flags = MCL_CURRENT | (MCL_FUTURE if future else 0)
    names = "MCL_CURRENT|MCL_FUTURE" if future else "MCL_CURRENT"
    if on_fault:
        if libc.mlockall(flags | MCL_ONFAULT) == 0:
            return RtResult(name, True, names + "|MCL_ONFAULT")
        if ctypes.get_errno() != errno.EINVAL:
            return RtResult(name, False, _errno_reason(ctypes.get_errno()))
        names += " (MCL_ONFAULT refused by this kernel)"
    if libc.mlockall(flags) != 0:
        return RtResult(name, False, _errno_reason(ctypes.get_errno()))
    return RtResult(name, True, names)


def memory_mb(status: str = "/proc/self/status") -> dict:
    """This process's resident memory [MB]: now (VmRSS) and its peak (VmHWM); with
    mlockall, what is locked (VmLck). NaN where /proc does not say."""
    out = {"rss": math.nan, "hwm": math.nan, "locked": math.nan}
    names = {"VmRSS:": "rss", "VmHWM:": "hwm", "VmLck:": "locked"}
    try:
        with open(status) as f:
            for line in f:
                k = names.get(line[:6])
                if k is not None:
                    out[k] = int(line.split()[1]) / 1024.0
    except (OSError, ValueError, IndexError):
        pass
    return out


def set_fifo_priority(priority: int = 50) -> RtResult:
    """SCHED_FIFO at priority for the calling thread (Linux: per thread).

    Threads created afterwards inherit it; those that exist keep theirs. Use it
    twice in the daemon: set_fifo_priority(40) before zenoh.open, so that Zenoh's
    threads (created by the open) inherit FIFO 40, then set_fifo_priority(50)
    from the loop's thread. Why: a Zenoh thread runs our Python callbacks and
    so holds the GIL; if it is SCHED_OTHER, an ordinary process can preempt it
    while it holds the GIL, and the FIFO loop then waits for the GIL
    (priority inversion). Measured with tools/bench_timer.py --daemon-shaped
    --rt on a loaded 2-vCPU machine, 4 runs of 10 s each: Zenoh threads
    SCHED_OTHER: 1-16 missed ticks, max period error 2.7-5.3 ms; at FIFO 40:
    none missed, max 0.2-0.7 ms.
    """
    name = f"SCHED_FIFO({priority})"
    if not hasattr(os, "sched_setscheduler"):
        return RtResult(name, False, "os.sched_setscheduler not available")
    lo = os.sched_get_priority_min(os.SCHED_FIFO)
    hi = os.sched_get_priority_max(os.SCHED_FIFO)
    if not lo <= priority <= hi:
        return RtResult(name, False, f"priority {priority} outside [{lo}, {hi}]")
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except OSError as e:
        return RtResult(name, False, _errno_reason(e.errno))
    return RtResult(name, True, "set")


def set_cpu_affinity(cpus: set[int] | list[int]) -> RtResult:
    """Pin the process, every thread of it, to cpus (e.g. one core kept free of other work).

    sched_setaffinity(0) would pin the calling thread only: the threads already running
    (Zenoh's, the executor's) are pinned one by one (/proc/self/task); threads started
    later inherit the mask of the thread that starts them.
    """
    cpus = set(cpus)
    name = f"affinity{sorted(cpus)}"
    try:
        available = os.sched_getaffinity(0)
        if not cpus or not cpus <= available:
            return RtResult(name, False, f"cpus not in allowed set {sorted(available)}")
        n = 0
        for tid in os.listdir("/proc/self/task"):
            try:
                os.sched_setaffinity(int(tid), cpus)
                n += 1
            except ProcessLookupError:  # the thread ended meanwhile
                pass
    except OSError as e:
        return RtResult(name, False, _errno_reason(e.errno))
    return RtResult(name, True, f"set on {n} threads")


class CpuLatencyRequest:
    """A PM QoS request on /dev/cpu_dma_latency, held while this object is open.

    The kernel keeps idle CPUs out of states whose exit latency exceeds max_us while the
    file stays open (cyclictest does the same by default). Why: idle between two ticks
    (~1.8 ms), the CPU sinks into a deep idle state (or, in a VM, the guest halts its vCPU)
    and the next tick starts with cold caches: tools/bench_tick.py --pace-us 1500 measured
    tick CPU p50 163-190 us against 135-140 us with the request at 0 us, p99 320-434
    against 305-318 (warm, back-to-back ticks: 115 / 236 us) on 2026-12-12, and no
    difference a day later (docs/operations.md). The price is power: the idle CPUs poll
    instead of sleeping.
    """

    def __init__(self, path: str = "/dev/cpu_dma_latency") -> None:
        self.path = path
        self._fd: int | None = None

    def hold(self, max_us: int) -> RtResult:
        name = f"cpu_dma_latency({max_us} us)"
        if not 0 <= max_us <= 2_000_000:
            return RtResult(name, False, "max_us must be in [0, 2000000]")
        self.release()
        try:
            fd = os.open(self.path, os.O_WRONLY)
        except OSError as e:
            return RtResult(name, False, f"{self.path}: {_errno_reason(e.errno)}")
        try:
            os.write(fd, max_us.to_bytes(4, "little", signed=True))
        except OSError as e:
            os.close(fd)
            return RtResult(name, False, f"{self.path}: {_errno_reason(e.errno)}")
        self._fd = fd
        return RtResult(name, True, "held while the daemon runs")

    @property
    def held(self) -> bool:
        return self._fd is not None

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


def freeze_gc(disable: bool = False) -> RtResult:
    """gc.freeze(): objects made at start-up are never scanned again.

    disable=True also turns the cyclic collector off (reference counting still
    frees acyclic garbage); only for a loop that is known to make no cycles.
    """
    gc.collect()
    gc.freeze()
    if disable:
        gc.disable()
    return RtResult("gc", True, f"frozen {gc.get_freeze_count()} objects"
                    + (", collector disabled" if disable else ""))


def apply_all(*, lock: bool = True, fifo_priority: int | None = 50,
              cpus: set[int] | None = None, gc_freeze: bool = True,
              gc_disable: bool = False) -> list[RtResult]:
    """Everything above in this order; returns one result per step tried.

    For the daemon, in this order: lock_memory() before links and sessions
    open; set_fifo_priority(40) just before zenoh.open (see there); once
    everything is open and warmed up (one controller step run, so that BLAS
    buffers are mapped): set_cpu_affinity, set_fifo_priority(50), freeze_gc.
    """
    results = []
    if lock:
        results.append(lock_memory())
    if cpus:
        results.append(set_cpu_affinity(cpus))
    if fifo_priority is not None:
        results.append(set_fifo_priority(fifo_priority))
    if gc_freeze:
        results.append(freeze_gc(gc_disable))
    return results


def can_use_fifo() -> bool:
    """Cheap check, without changing anything: root, CAP_SYS_NICE or RLIMIT_RTPRIO > 0."""
    if os.geteuid() == 0 or _has_capability(_CAP_SYS_NICE):
        return True
    return resource.getrlimit(resource.RLIMIT_RTPRIO)[0] > 0
