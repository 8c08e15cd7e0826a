"""FlightLog: MCAP round trip, readable by mcap's own reader, and crash loss bounded by 1 s."""

import os
import signal
import struct
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader

from holofc.flightlog import TOPIC, FlightLog, read_flightlog

REPO = Path(__file__).resolve().parents[1]
COLUMNS = ["p_w_x", "p_w_y", "p_w_z", "omega_b_x", "w_rad2_s2_0", "alpha_rad_0", "flags"]
T0_NS = 1_000_000_000_000  # a monotonic time: tick k at T0 + k * 2 ms
PERIOD_NS = 2_000_000


def _rows(n):
    k = np.arange(n, dtype=float)[:, None]
    return np.sin(0.01 * k + np.arange(len(COLUMNS))) * (1 + k)


def test_round_trip_append_and_commit(tmp_path):
    path = str(tmp_path / "f.mcap")
    rows = _rows(1234)
    with FlightLog(path, COLUMNS, metadata={"vehicle": "holo1"}) as log:
        i_flags = log.col("flags")
        for k, r in enumerate(rows):
            if k % 2:
                log.append(T0_NS + k * PERIOD_NS, r.tolist())
            else:
                log.row[:] = r
                log.row[i_flags] = r[i_flags]
                log.commit(T0_NS + k * PERIOD_NS)
    assert log.flushes >= 2  # 2.5 s of ticks: flushed every second, then at close

    data = read_flightlog(path)
    assert data.complete and len(data) == len(rows)
    for i, c in enumerate(COLUMNS):
        np.testing.assert_array_equal(data[c], rows[:, i])
    # int64: numpy's default integer is 32-bit on i386 (deploy/README.md)
    t_ns = T0_NS + np.arange(len(rows), dtype=np.int64) * PERIOD_NS
    np.testing.assert_array_equal(data.t_ns, t_ns)
    np.testing.assert_array_equal(data.log_time_ns - data.t_ns, log.wall_offset_ns)
    assert data.t_s[-1] == pytest.approx((len(rows) - 1) * 0.002)
    assert data.metadata["vehicle"] == "holo1"

    # mcap's own indexed reader: summary, chunk and message indexes, statistics.
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary.statistics.message_count == len(rows)
        schema = next(iter(summary.schemas.values()))
        assert schema.encoding == "ros2msg"
        assert schema.data.decode().splitlines()[1:] == [f"float64 {c}" for c in COLUMNS]
        channel = next(iter(summary.channels.values()))
        assert (channel.topic, channel.message_encoding) == (TOPIC, "cdr")
        msgs = list(reader.iter_messages(topics=[TOPIC]))
    assert len(msgs) == len(rows)
    # The CDR layout itself: little-endian encapsulation header, then packed float64s.
    _, _, m = msgs[17]
    assert m.data[:4] == b"\x00\x01\x00\x00"
    assert struct.unpack(f"<{len(COLUMNS)}d", m.data[4:]) == tuple(rows[17])
    assert m.publish_time == T0_NS + 17 * PERIOD_NS
    with open(path, "rb") as f:  # CRCs (chunks, footer) check out
        assert sum(1 for _ in StreamReader(f, validate_crcs=True).records) > len(rows)


@pytest.mark.parametrize("compression", ["lz4", "zstd"])
def test_compressed_chunks(tmp_path, compression):
    path = str(tmp_path / "c.mcap")
    rows = _rows(600)
    with FlightLog(path, COLUMNS, compression=compression) as log:
        for k, r in enumerate(rows):
            log.append(T0_NS + k * PERIOD_NS, r)
    np.testing.assert_array_equal(read_flightlog(path)["flags"], rows[:, -1])
    with open(path, "rb") as f:
        assert len(list(make_reader(f).iter_messages())) == len(rows)


_CRASHING_WRITER = textwrap.dedent("""
    import os, signal, sys
    sys.path.insert(0, {repo!r})
    from holofc.flightlog import FlightLog
    log = FlightLog({path!r}, {columns!r})
    for k in range({n}):
        log.append({t0} + k * {period}, [float(k)] * {ncol})
    os.kill(os.getpid(), signal.SIGKILL)  # no close(), no finalisation
""")


def test_killed_writer_loses_at_most_the_last_second(tmp_path):
    path = str(tmp_path / "crash.mcap")
    n = 1750  # 3.5 s of 500 Hz ticks
    script = _CRASHING_WRITER.format(repo=str(REPO), path=path, columns=COLUMNS, n=n,
                                     t0=T0_NS, period=PERIOD_NS, ncol=len(COLUMNS))
    proc = subprocess.run([sys.executable, "-c", script], timeout=60)
    assert proc.returncode == -signal.SIGKILL
    data = read_flightlog(path)
    assert not data.complete  # no summary: read by a linear scan up to the cut
    assert n - len(data) <= 500 + 1  # at most 1 s of rows lost
    assert len(data) >= 1500
    # What survived is exactly what was written, in order.
    np.testing.assert_array_equal(data["p_w_x"], np.arange(len(data), dtype=float))
    t_ns = T0_NS + np.arange(len(data), dtype=np.int64) * PERIOD_NS
    np.testing.assert_array_equal(data.t_ns, t_ns)


def test_cut_file_mid_chunk_is_read_up_to_the_cut(tmp_path):
    path = str(tmp_path / "cut.mcap")
    with FlightLog(path, COLUMNS) as log:
        for k in range(1600):
            log.append(T0_NS + k * PERIOD_NS, [float(k)] * len(COLUMNS))
    size = os.path.getsize(path)
    with open(path, "r+b") as f:
        f.truncate(int(size * 0.8))  # inside the third chunk
    data = read_flightlog(path)
    assert not data.complete
    assert 500 <= len(data) < 1600  # whole chunks only (one per second of ticks)
    np.testing.assert_array_equal(data["flags"], np.arange(len(data), dtype=float))


def test_full_buffer_is_flushed_without_auto_flush(tmp_path):
    path = str(tmp_path / "b.mcap")
    log = FlightLog(path, COLUMNS, auto_flush=False, rate_hz=100.0, flush_period_s=0.5)
    for k in range(1000):  # 10x the buffer's 100 rows, never flushed by hand
        log.append(T0_NS + k * PERIOD_NS, [float(k)] * len(COLUMNS))
    assert log.flushes >= 9
    assert log.maybe_flush(T0_NS + 10**10) is True
    log.close()
    np.testing.assert_array_equal(read_flightlog(path)["flags"], np.arange(1000.0))


def test_bad_columns_are_refused(tmp_path):
    path = str(tmp_path / "x.mcap")
    for bad in ([], ["ok", "ok"], ["1x"], ["a-b"], ["_x"], ["eP_x"], ["a__b"], ["a_"], ["H"]):
        with pytest.raises(ValueError):
            FlightLog(path, bad)
    with pytest.raises(ValueError):
        FlightLog(path, ["a"], compression="bzip2")
    for compiled in (False, None):   # the Python path, and the compiled one where built
        with FlightLog(path, ["a", "b"], compiled=compiled) as log:
            with pytest.raises(ValueError):
                log.append(T0_NS, [1.0])  # one value for two columns
            with pytest.raises(TypeError):
                log.append(T0_NS, [1.0, "x"])
            log.append(T0_NS, [1.0, 2.0])
        assert read_flightlog(path)["b"].tolist() == [2.0]


def test_compiled_records_are_the_python_paths_bytes(tmp_path, monkeypatch):
    """holofc._native.Chunk (holofc/_flightlog.c) writes the row, the scene and core_io
    records of a flight byte for byte as the Python path that defines them: a lockstep
    hover (the scene's poses, transforms and the reference pose in it, links and
    requests in core_io) logged both ways gives the same file."""
    pytest.importorskip("holofc._native")
    from holofc.core.corelog import FlightRecorder
    from holofc.sim.lockstep import LockstepConfig, run_lockstep

    shas = []
    for compiled in (None, False):
        monkeypatch.setattr(FlightRecorder, "compiled", compiled)
        path = str(tmp_path / f"hover-{compiled}.mcap")
        res = run_lockstep(LockstepConfig(scenario="hover", duration_s=0.5, seed=3,
                                          log_path=path,
                                          mission={"idle_s": 0.2, "takeoff_s": 1.0,
                                                   "settle_s": 0.2, "ramp_s": 0.5,
                                                   "land_s": 1.0}))
        assert res.summary is not None and res.log_sha256
        shas.append(res.log_sha256)
    assert shas[0] == shas[1]
    log = read_flightlog(path)
    assert len(log) > 1000 and log.complete
    from holofc.daemon.replay import load_log
    ticks = load_log(path).ticks      # core_io carried the flight's requests too
    assert any(t.inp.requests for t in ticks) and any(t.inp.mocap for t in ticks)
