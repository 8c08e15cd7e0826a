"""Stalls of this machine: a SCHED_FIFO sleeper's wake-up gaps and the CPUs' steal time.

Two measurements side by side, each line timestamped, for as long as asked:
  gap    a thread that sleeps 1 ms in a loop (SCHED_FIFO 60 when permitted, else normal
         priority) prints every gap between two wake-ups longer than --gap-ms;
  steal  a 20 Hz reader of /proc/stat (holofc.io.steal) prints every CPU whose steal time
         grew by --steal-ms or more within one 50 ms sample: the hypervisor did not run
         that vCPU for that long.
A gap with steal beside it is the hypervisor; a gap without steal is something else (the
guest's own scheduling, or steal that was not accounted). docs/performance.md, "The tick,
and what it costs", has what this gave on 2026-12-13. At the end: counts, and the steal per
CPU over the run.

    python tools/stall_probe.py --seconds 600
    python tools/stall_probe.py --seconds 60 --gap-ms 5 --steal-ms 20

Prints; nothing passes or fails.
"""

from __future__ import annotations

import argparse
import os
import sys
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from holofc.io.steal import read_steal_ticks  # noqa: E402

TICK_MS = 1e3 / os.sysconf("SC_CLK_TCK")


def _stamp() -> str:
    return time.strftime("%H:%M:%S")


def _sleeper(end: float, gap_s: float, gaps: list, longest: list) -> None:
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(60))
        policy = "SCHED_FIFO 60"
    except (PermissionError, OSError):
        policy = "normal priority (SCHED_FIFO refused)"
    print(f"{_stamp()} sleeper at {policy}", flush=True)
    last = time.monotonic()
    while last < end:
        time.sleep(0.001)
        now = time.monotonic()
        if now - last > longest[0]:
            longest[0] = now - last
        if now - last > gap_s:
            gaps.append(now - last)
            print(f"{_stamp()} gap   {1e3 * (now - last):6.1f} ms", flush=True)
        last = now


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=600.0)
    ap.add_argument("--gap-ms", type=float, default=20.0)
    ap.add_argument("--steal-ms", type=float, default=30.0)
    a = ap.parse_args(argv)
    if not (a.seconds > 0 and a.gap_ms > 0 and a.steal_ms > 0):
        ap.error("--seconds, --gap-ms and --steal-ms must be > 0")
    end = time.monotonic() + a.seconds
    gaps: list[float] = []
    longest = [0.0]  # the longest gap of all, printed or not
    t = threading.Thread(target=_sleeper, args=(end, a.gap_ms / 1e3, gaps, longest),
                         daemon=True)
    t.start()
    first = prev = read_steal_ticks()
    if not first:
        print("no steal column in /proc/stat: gaps only", flush=True)
    bursts = 0
    while time.monotonic() < end:
        time.sleep(0.05)
        cur = read_steal_ticks()
        for cpu, ticks in cur.items():
            d_ms = (ticks - prev.get(cpu, ticks)) * TICK_MS
            if d_ms >= a.steal_ms:
                bursts += 1
                print(f"{_stamp()} steal {cpu} +{d_ms:.0f} ms in 50 ms", flush=True)
        prev = cur
    t.join(timeout=1.0)
    total = {c: round((prev.get(c, v) - v) * TICK_MS) for c, v in first.items()}
    print(f"{a.seconds:g} s: {len(gaps)} gaps > {a.gap_ms:g} ms (longest gap "
          f"{1e3 * longest[0]:.1f} ms), {bursts} steal bursts >= {a.steal_ms:g} ms;"
          f" steal per CPU {total} ms", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
