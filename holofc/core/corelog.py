"""The flight core's inputs and command bytes in the flight log, for `holofc replay`.

Channel "/holofc/core_io", one message per tick while the log is open: the tick's time,
index and missed deadlines, everything the shell gave the core (serial reads and mocap
payloads with their arrival times, link changes, requests) and the bytes the core sent
to the uC board. Schema encoding ros2msg, message encoding CDR (little endian, XCDR1:
each primitive aligned to its size from the end of the 4-byte header), so generic MCAP
tools read it; decode() is the reader replay uses. The rare items (link changes,
requests, whose payloads are arbitrary bytes) go as one JSON string with the payloads in
hex. The log also carries, as the attachment "core_state", the core's state from the end
of the tick before its first core_io message, as data (holofc.core.corestate: versioned JSON
with its SHA-256, media type corestate.MEDIA_TYPE; never pickle, so a log runs no code):
replay restores it and feeds the messages one by one. The metadata record
"holofc_software" says what wrote the log: holofc's version and commit, the config
file's path and content, the parameters at open.
"""

from __future__ import annotations

import json
import struct
from typing import TYPE_CHECKING

from holofc.core import corestate
from holofc.core.inout import CoreInput, Request
from holofc.protocol import ros2
from holofc.version import commit, version_string

if TYPE_CHECKING:
    from holofc.flightlog import FlightLog

__all__ = ["TOPIC", "SCHEMA_NAME", "SCHEMA", "SNAPSHOT_NAME", "SNAPSHOT_MEDIA_TYPE",
           "SOFTWARE_METADATA_NAME", "encode", "decode", "CoreIo", "FlightRecorder"]

TOPIC = "/holofc/core_io"
SCHEMA_NAME = "holofc_msgs/msg/CoreIo"
SNAPSHOT_NAME = "core_state"
SNAPSHOT_MEDIA_TYPE = corestate.MEDIA_TYPE
SOFTWARE_METADATA_NAME = "holofc_software"
SCHEMA = b"""# holofc flight core I/O of one tick: what the core received, and the bytes it sent
# to the uC board (holofc replay feeds the inputs to the core again)
int64 t_ns            # tick time, the daemon's CLOCK_MONOTONIC (lockstep: virtual) [ns]
int64 tick            # timer tick index
int32 missed          # deadlines missed before this tick
int32 uc_written      # the previous tick's uc_tx: 1 written, -1 refused, 0 none
int64[] imu_t_ns      # IMU link reads: arrival times [ns]
uint32[] imu_len      # their lengths; the bytes follow one after the other
uint8[] imu_data
int64[] uc_t_ns       # uC link reads
uint32[] uc_len
uint8[] uc_data
int64[] mocap_t_ns    # mocap payloads: arrival times [ns]
uint32[] mocap_len
uint8[] mocap_data
string other          # JSON {"links": [[t_ns, link, up, reason]], "requests": [[rid, path, hex]]}
uint8[] uc_tx         # frames the core sent to the uC board this tick
"""

_HEAD = struct.Struct("<4sqqii")       # CDR header, t_ns, tick, missed, uc_written
_CDR_LE = b"\x00\x01\x00\x00"


class CoreIo:
    """One decoded message: the tick's arguments, its CoreInput, the flown uc_tx."""

    __slots__ = ("t_ns", "tick", "missed", "inp", "uc_tx")

    def __init__(self, t_ns: int, tick: int, missed: int, inp: CoreInput, uc_tx: bytes):
        self.t_ns, self.tick, self.missed, self.inp, self.uc_tx = t_ns, tick, missed, inp, uc_tx


def _pad(buf: bytearray, align: int) -> None:
    r = (len(buf) - 4) % align
    if r:
        buf += bytes(align - r)


def _chunks(buf: bytearray, items) -> None:
    """(t_ns, bytes) items as int64[] times, uint32[] lengths, uint8[] data."""
    n = len(items)
    _pad(buf, 4)
    buf += struct.pack("<I", n)
    if n:
        _pad(buf, 8)
        buf += struct.pack(f"<{n}q", *[t for t, _ in items])
    buf += struct.pack("<I", n)
    if n:
        buf += struct.pack(f"<{n}I", *[len(d) for _, d in items])
    data = b"".join(bytes(d) for _, d in items)
    buf += struct.pack("<I", len(data))
    buf += data


def other_json(inp: CoreInput) -> bytes:
    """The message's `other` string (without its NUL): the tick's link changes and
    requests as JSON, payloads in hex; b"" when there are none (most ticks)."""
    if not (inp.links or inp.requests):
        return b""
    return json.dumps({
        "links": [[t, link, bool(up), reason] for t, link, up, reason in inp.links],
        "requests": [[r.rid, r.path, None if r.payload is None else bytes(r.payload).hex()]
                     for r in inp.requests]}, separators=(",", ":")).encode()


def encode(t_ns: int, tick: int, missed: int, inp: CoreInput, uc_tx: bytes) -> bytes:
    """The CDR message of one tick (inp as FlightCore.step read it). The definition of
    holofc._native.Chunk.core_io, which writes the same bytes into the flight log's
    chunk (holofc/_flightlog.c)."""
    buf = bytearray(_HEAD.pack(_CDR_LE, t_ns, tick, missed, inp.uc_written))
    _chunks(buf, inp.imu)
    _chunks(buf, inp.uc)
    _chunks(buf, inp.mocap)
    raw = other_json(inp)
    _pad(buf, 4)
    buf += struct.pack("<I", len(raw) + 1)
    buf += raw + b"\x00"
    _pad(buf, 4)
    buf += struct.pack("<I", len(uc_tx))
    buf += uc_tx
    return bytes(buf)


class _Reader:
    __slots__ = ("d", "i")

    def __init__(self, data: bytes, start: int):
        self.d, self.i = data, start

    def align(self, a: int) -> None:
        r = (self.i - 4) % a
        if r:
            self.i += a - r

    def u32(self) -> int:
        self.align(4)
        (v,) = struct.unpack_from("<I", self.d, self.i)
        self.i += 4
        return v

    def array(self, code: str, size: int) -> tuple:
        n = self.u32()
        if not n:
            return ()
        self.align(size)
        v = struct.unpack_from(f"<{n}{code}", self.d, self.i)
        self.i += n * size
        return v

    def raw(self) -> bytes:
        n = self.u32()
        v = self.d[self.i:self.i + n]
        if len(v) != n:
            raise ValueError("core_io message cut short")
        self.i += n
        return bytes(v)

    def chunks(self) -> list:
        ts = self.array("q", 8)
        lens = self.array("I", 4)
        data = self.raw()
        if len(ts) != len(lens) or sum(lens) != len(data):
            raise ValueError("core_io message: chunk times, lengths and data disagree")
        out, k = [], 0
        for t, n in zip(ts, lens, strict=True):
            out.append((t, data[k:k + n]))
            k += n
        return out


def decode(data: bytes) -> CoreIo:
    """A core_io message back into the tick's arguments; ValueError if malformed."""
    try:
        hdr, t_ns, tick, missed, uc_written = _HEAD.unpack_from(data, 0)
        if hdr != _CDR_LE:
            raise ValueError(f"core_io message: CDR header {hdr.hex()}, expected 00010000")
        r = _Reader(data, _HEAD.size)
        inp = CoreInput()
        inp.uc_written = uc_written
        inp.imu.extend(r.chunks())
        inp.uc.extend(r.chunks())
        inp.mocap.extend(r.chunks())
        other = r.raw()
        if not other.endswith(b"\x00"):
            raise ValueError("core_io message: string without its NUL")
        other = other[:-1]
        if other:
            obj = json.loads(other)
            for t, link, up, reason in obj["links"]:
                inp.links.append((int(t), str(link), bool(up), str(reason)))
            for rid, path, hexd in obj["requests"]:
                inp.requests.append(Request(int(rid), str(path),
                                            None if hexd is None else bytes.fromhex(hexd)))
        uc_tx = r.raw()
    except (struct.error, KeyError, TypeError) as exc:
        raise ValueError(f"core_io message malformed: {exc}") from None
    return CoreIo(t_ns, tick, missed, inp, uc_tx)


class FlightRecorder:
    """The flight log as the flight core asks for it (CoreOutput.log_open / row /
    log_close), with what replay needs: the core's state when the log opened, every
    tick's core_io, the parameters at each change. The daemon and lockstep both use it.

    clock: "monotonic" (the daemon) or "virtual" (lockstep: the file depends on the
    flight only, so two runs with the same seed give the same bytes). executor: where
    the file is written and the chunks compressed (the daemon's worker thread, so that
    neither runs on the tick; None: at once, as lockstep does). The chunks are zstd
    (level 1: 2.3x smaller than the records, ~2.5 ms a second of flight here).
    """

    #: FlightLog's compiled: None where holofc._native is (False: the Python path, which
    #: writes the same bytes: tests/test_flightlog.py)
    compiled: bool | None = None

    def __init__(self, *, columns, rate_hz: float, flush_period_s: float = 1.0,
                 clock: str = "monotonic", auto_flush: bool = False, executor=None,
                 compression: str = "zstd"):
        self.columns = columns
        self.rate_hz = rate_hz
        self.flush_period_s = flush_period_s
        self.clock = clock
        self.auto_flush = auto_flush
        self.executor = executor
        self.compression = compression
        self.log: FlightLog | None = None   # open(): the flight log being written
        self.path = ""
        self._ch = 0
        self.software = version_string()   # read now: not at the first log open
    def open(self, path: str, metadata: dict, snapshot: bytes, t_ns: int) -> None:
        """A new file; snapshot: FlightCore.snapshot() after the tick that opened it."""
        from holofc.flightlog import FlightLog

        config_toml = metadata.get("config_toml", "")
        metadata = {k: v for k, v in metadata.items() if k != "config_toml"}
        fl = FlightLog(path, self.columns, flush_period_s=self.flush_period_s,
                       rate_hz=self.rate_hz, auto_flush=self.auto_flush, metadata=metadata,
                       channels=[(TOPIC, SCHEMA_NAME, SCHEMA)], clock=self.clock,
                       compression=self.compression, executor=self.executor,
                       compiled=self.compiled,
                       # the vehicle's frames, as the view and the daemon's ROS 2 /tf name them
                       frame_prefix=ros2.frame_prefix(str(metadata.get("vehicle", ""))))
        try:
            fl.add_metadata(SOFTWARE_METADATA_NAME, {
                "version": self.software, "commit": commit(),
                "config_path": str(metadata.get("config", "")),
                "config_toml": str(config_toml),
                "params_toml": str(metadata.get("params_toml", ""))})
            fl.attach(SNAPSHOT_NAME, SNAPSHOT_MEDIA_TYPE, snapshot, t_ns)
        except BaseException:
            fl.close()
            raise
        self.log = fl
        self.path = path
        self._ch = fl.channel_ids[TOPIC]

    def tick(self, t_ns: int, tick: int, missed: int, inp: CoreInput, out, timing: tuple,
             params_toml=None) -> None:
        """The row (the core's columns + the shell's timing) and the tick's core_io;
        params_toml(): the parameters in force, called when this tick changed them."""
        fl = self.log
        assert fl is not None   # called only while a log is open (open())
        c = fl.chunk
        if c is not None:   # compiled: no Python object of the tick's made here
            if out.row is not None:
                c.row(t_ns, out.row, *timing)
            c.core_io(self._ch, t_ns, tick, missed, inp.uc_written, inp.imu, inp.uc,
                      inp.mocap, other_json(inp) if inp.links or inp.requests else b"",
                      out.uc_tx)
        else:
            if out.row is not None:
                fl.append(t_ns, out.row + timing, flush=False)
            fl.write(self._ch, t_ns, encode(t_ns, tick, missed, inp, out.uc_tx), flush=False)
        fl.booked(t_ns)
        for name, md in out.log_metadata:   # e.g. the trajectory file a fly started
            fl.add_metadata(name, md)
        if params_toml is not None:
            for ev in out.events:
                if ev.kind == "param":
                    fl.add_metadata("holofc_params", {"t_ns": str(t_ns), "event": ev.detail,
                                                      "params_toml": params_toml()})

    def flush_due(self, t_ns: int) -> bool:
        return self.log is not None and self.log.flush_due(t_ns)

    def maybe_flush(self, t_ns: int) -> None:
        if self.log is not None:
            self.log.maybe_flush(t_ns)

    def close(self) -> None:
        fl, self.log = self.log, None
        if fl is not None:
            fl.close()
