"""Throughput and per-frame cost of the serial codec, against the 250 Hz link rate.

For IMU_DATA (21-byte frames) and SPIN_CMD (12-byte frames): encode with an
``Encoder``, decode with a ``FrameDecoder`` fed one frame per call (what a
serial read at 250 Hz delivers) and fed a whole batch per call (a backlog).
Each figure is measured over ``--repeats`` batches of ``--batch`` frames; the
per-frame cost is batch time / batch size, reported as median and p99 over the
batches (the machine is shared: medians, not means). frames/s and the ratio to
the link rate come from the median.

Usage: python tools/bench_codec.py [--batch N] [--repeats R] [--json]
"""

from __future__ import annotations

import argparse
import gc
import json
import platform
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from holofc.protocol.framing import Encoder, FrameDecoder  # noqa: E402
from holofc.protocol.messages import ImuData, Message, SpinCmd  # noqa: E402
from holofc.protocol.scales import spin_cmd_from_rad_s  # noqa: E402

LINK_RATE_HZ = 250.0
LINK_BYTES_PER_S = 25000.0  # 250000 baud, 8N1: 10 bits per byte


def _messages(kind: str, n: int) -> list[Message]:
    rng = np.random.default_rng(0)
    if kind == "IMU_DATA":
        return [ImuData(rng.integers(0, 1024, 4), rng.integers(0, 256, 4),
                        rng.integers(0, 1024, 3)) for _ in range(n)]
    return [SpinCmd(rng.integers(0, 256, 4)) for _ in range(n)]


def _time_batches(run_batch: Callable[[], None], batch: int, repeats: int) -> dict[str, float]:
    run_batch()  # warm up
    per_frame_us = []
    gc.collect()
    for _ in range(repeats):
        t0 = time.perf_counter_ns()
        run_batch()
        per_frame_us.append((time.perf_counter_ns() - t0) / 1e3 / batch)
    arr = np.array(per_frame_us)
    median = float(np.median(arr))
    return {
        "median_us": round(median, 3),
        "p99_us": round(float(np.percentile(arr, 99)), 3),
        "frames_per_s": round(1e6 / median),
        "x_link_rate": round(1e6 / median / LINK_RATE_HZ),
    }


def bench(batch: int = 1000, repeats: int = 50) -> dict:
    results: dict = {
        "python": platform.python_version(), "machine": platform.machine(),
        "batch": batch, "repeats": repeats, "link_rate_hz": LINK_RATE_HZ, "results": {},
    }
    for kind in ("IMU_DATA", "SPIN_CMD"):
        msgs = _messages(kind, batch)
        enc = Encoder()
        frames = [enc.encode(m) for m in msgs]
        stream = b"".join(frames)
        row: dict = {"frame_bytes": len(frames[0])}

        def encode_batch(msgs=msgs) -> None:
            e = Encoder()
            for m in msgs:
                e.encode(m)

        def decode_per_frame(frames=frames) -> None:
            d = FrameDecoder()
            for f in frames:
                d.feed(f)
            assert d.counters.ok == len(frames)

        def decode_batch(stream=stream) -> None:
            d = FrameDecoder()
            assert len(d.feed(stream)) == batch

        row["encode"] = _time_batches(encode_batch, batch, repeats)
        row["decode_one_frame_per_feed"] = _time_batches(decode_per_frame, batch, repeats)
        row["decode_batch_per_feed"] = _time_batches(decode_batch, batch, repeats)
        if kind == "SPIN_CMD":
            wbar = [[float(v) for v in np.random.default_rng(k).uniform(0, 1000, 4)]
                    for k in range(batch)]

            def encode_from_si(wbar=wbar) -> None:
                e = Encoder()
                for w in wbar:
                    e.encode(spin_cmd_from_rad_s(w)[0])

            row["encode_from_si"] = _time_batches(encode_from_si, batch, repeats)
        results["results"][kind] = row
    # Worst input for the decoder: a sync pair every 2 bytes, each one a header to refuse.
    nasty = b"\xa5\x5a" * (batch * 10)
    chunks = [nasty[k:k + 64] for k in range(0, len(nasty), 64)]

    def decode_nasty(chunks=chunks) -> None:
        d = FrameDecoder()
        for ch in chunks:
            d.feed(ch)

    r = _time_batches(decode_nasty, len(nasty), max(5, repeats // 5))
    bps = 1e6 / r["median_us"]
    results["adversarial_sync_pairs"] = {
        "bytes_per_s": round(bps), "x_link_bytes_per_s": round(bps / LINK_BYTES_PER_S),
    }
    return results


def _print_table(res: dict) -> None:
    print(f"holofc codec benchmark (Python {res['python']}, {res['machine']}, "
          f"{res['repeats']} batches of {res['batch']} frames; "
          f"link rate {res['link_rate_hz']:.0f} Hz)")
    print(f"{'message':<10} {'operation':<28} {'median us':>10} {'p99 us':>8} "
          f"{'frames/s':>10} {'x link':>8}")
    for kind, row in res["results"].items():
        for op, r in row.items():
            if not isinstance(r, dict):
                continue
            print(f"{kind:<10} {op:<28} {r['median_us']:>10.2f} {r['p99_us']:>8.2f} "
                  f"{r['frames_per_s']:>10} {r['x_link_rate']:>8}")
    adv = res["adversarial_sync_pairs"]
    print(f"decoder on A5 5A A5 5A ... (a header to refuse every 2 bytes): "
          f"{adv['bytes_per_s']} B/s = {adv['x_link_bytes_per_s']} x the 11520 B/s line rate")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--batch", type=int, default=1000, help="frames per timed batch")
    parser.add_argument("--repeats", type=int, default=50, help="timed batches per figure")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    args = parser.parse_args(argv)
    if args.batch < 1 or args.repeats < 1:
        parser.error("--batch and --repeats must be >= 1")
    res = bench(args.batch, args.repeats)
    if args.json:
        print(json.dumps(res))
    else:
        _print_table(res)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
