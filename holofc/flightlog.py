"""Flight log: one MCAP file per flight, one message per control tick.

Format. Every channel is ROS 2: schema encoding "ros2msg", message encoding "cdr",
field names valid for ROS 2 (lower_snake_case), so strict readers decode every
message (mcap-ros2-support, rosbags; tests/test_flightlog_strict.py) and Foxglove,
PlotJuggler and `ros2 bag` open the file as it is, with no ROS installed.

  /holofc/tick   holofc_msgs/msg/TickRow, one message per control tick: one
                 `float64 <column>` per column (names given at construction, by the
                 daemon: holofc.daemon.logrow); the 4-byte CDR little-endian header
                 00 01 00 00 and the row's float64 values, packed (8-byte aligned from
                 the header's end, so no padding);
  the scene, for 3D playback (when the columns have the pose groups, as the daemon's
  do; scene_hz, default 50 Hz, every rate_hz / scene_hz rows):
  /tf                      tf2_msgs/msg/TFMessage: world -> <v>/base_link (the estimate),
                           <v>/base_link -> <v>/prop1..prop4 (each group at its arm,
                           tilted by its measured alpha: holofc.protocol.ros2.TFBuilder);
                           <v>/ is frame_prefix (the daemon's: ros2.frame_prefix of the
                           vehicle, "holo1/"; metadata scene_frame_prefix), "" by default;
  /holofc/pose             geometry_msgs/msg/PoseStamped, the estimate in "world";
  /holofc/reference_pose   geometry_msgs/msg/PoseStamped, p_d and R_d while the controller
                           runs;
  further channels declared by the caller (the core's /holofc/core_io).

log_time is wall-clock ns (the tick's monotonic time plus an offset fixed at open, so
it never jumps); publish_time is the tick's time.monotonic_ns(); the scene messages'
header.stamp is the log_time. Metadata "holofc_flightlog" (columns, rate, clock) and,
for the daemon's columns, "holofc_codes": the integer codes of the state, action,
phase and uc_state columns by name (JSON objects). read_flightlog() returns the columns
as numpy arrays.

Why this shape, measured on this machine, 40 columns, 500 Hz (per-tick numbers
"cold" are from tools/bench_timer.py --log-columns 40, where ticks are 2 ms
apart as in the daemon; "warm" from a tight loop):
  - mcap.Writer.add_message per row: 3.6 us warm, ~14-18 us cold per tick
    (it builds Python objects per message), plus 0.3-0.8 ms for the chunk,
    once a second;
  - per-row JSON messages (json/jsonschema): ~35 us per tick warm, 4x the size;
  - a 500-row block as one message: ~1 us per tick, but a block is not a time
    series that Foxglove or PlotJuggler can plot.
So the tick puts its row, already as an MCAP Message record, straight into the
chunk's buffer, and the file stays plottable. Where holofc._native is built the
records are made in C (holofc/_flightlog.c: a tick's row, scene and core_io in one
call, 11k instructions against 102k for this module's Python path, which stays their
definition and writes the same bytes). Once per flush_period_s of tick time the
records become one Chunk record plus its MessageIndex records, compressed with zstd
(level 1: the demo's records 2.27x smaller, 434 kB/s to ~198 kB/s) and written by the
executor's thread when one is given (the daemon's worker: neither on the tick), else
at once. The records follow the MCAP spec; the summary (schemas, channels,
statistics, chunk and metadata indexes) is written by close(), with mcap.records, and
mcap's own indexed reader reads the files (tests/test_flightlog.py). Call
commit()/append() after the tick has sent its commands, so that a flush, when due,
lands in the slack of that period.

Crash safety: nothing is buffered outside the chunk buffer (and, for the
milliseconds a chunk takes to compress, the executor's queue), so a killed
process loses at most the last flush_period_s. There is no fsync (it can
block for tens of ms on flash): after a power cut, what the kernel had not
yet written back is lost too. A file that was never closed has no summary:
read_flightlog() scans it linearly and stops at the first incomplete record,
as `mcap recover` does.
"""

from __future__ import annotations

import json
import math
import os
import re
import struct
import time
import zlib
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from mcap.data_stream import RecordBuilder
from mcap.exceptions import McapError
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Message,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)
from mcap.stream_reader import StreamReader

if TYPE_CHECKING:
    from concurrent.futures import Future

TOPIC = "/holofc/tick"
SCHEMA_NAME = "holofc_msgs/msg/TickRow"
METADATA_NAME = "holofc_flightlog"
CODES_METADATA_NAME = "holofc_codes"
TF_TOPIC = "/tf"
POSE_TOPIC = "/holofc/pose"
REFERENCE_POSE_TOPIC = "/holofc/reference_pose"
WORLD_FRAME = "world"
#: the columns the scene is made of (holofc.daemon.logrow's names)
SCENE_COLUMNS = {"p": ("p_x", "p_y", "p_z"), "rpy": ("rpy_roll", "rpy_pitch", "rpy_yaw"),
                 "pd": ("pd_x", "pd_y", "pd_z"),
                 "rpyd": ("rpyd_roll", "rpyd_pitch", "rpyd_yaw"),
                 "alpha": ("alpha_1", "alpha_2", "alpha_3", "alpha_4")}
CODED_COLUMNS = ("state", "action", "phase")
MCAP_MAGIC = b"\x89MCAP0\r\n"
_CDR_LE_HEADER = b"\x00\x01\x00\x00"
# The ROS 2 msg field-name rule (rosidl), which mcap-ros2-support enforces; and the rule
# of the logs of before (Foxglove's grammar: eP_x, H), for strict_names=False.
_COLUMN_RE = re.compile(r"^(?!.*__)(?!.*_$)[a-z][a-z0-9_]*$")
_LEGACY_COLUMN_RE = re.compile(r"^[A-Za-z][A-Za-z0-9_]*$")
# Message record: opcode u8, length u64, channel u16, sequence u32, log_time u64, publish_time u64.
_MSG_HEADER = struct.Struct("<BQHIQQ")
_MSG_OVERHEAD = _MSG_HEADER.size - 9  # what the record length counts besides the data
_LOG_TIME_OFFSET = 15                 # byte offset of log_time in a Message record
_CHANNEL_ID = 1
_SCHEMA_ID = 1


def _compressor(name: str):
    if name == "none":
        return ""
    if name == "lz4":
        import lz4.frame
        return lz4.frame.compress
    if name == "zstd":
        import zstandard
        # level -1 (zstd's fast mode): a 1 s chunk of the eight's log (409 kB, 74 of a
        # demo's) in 2.38 ms against level 1's 3.63 ms (level -3: 1.90 ms), 2.23x smaller
        # against 2.28x (2.08x): the writer's CPU (issue 22). Level 3 was 2.33x for 12.1M
        # instructions against level 1's 9.1M (callgrind, one 416 kB chunk).
        return zstandard.ZstdCompressor(level=-1).compress
    raise ValueError(f"compression {name!r}: one of ['lz4', 'none', 'zstd']")


def ros2msg_schema(columns: Sequence[str]) -> bytes:
    lines = ["# holofc flight log: one message per control tick, SI units"]
    lines += [f"float64 {c}" for c in columns]
    return ("\n".join(lines) + "\n").encode()


def _check_columns(columns: Sequence[str], strict: bool = True) -> list[str]:
    columns = list(columns)
    if not columns:
        raise ValueError("columns: at least one column is needed")
    rule = _COLUMN_RE if strict else _LEGACY_COLUMN_RE
    for c in columns:
        if not isinstance(c, str) or not rule.match(c):
            raise ValueError(f"column {c!r}: not a ROS 2 field name (lower_snake_case, "
                             f"{rule.pattern})" if strict else
                             f"column {c!r}: must match {rule.pattern}")
    dup = {c for c in columns if columns.count(c) > 1}
    if dup:
        raise ValueError(f"columns: duplicated {sorted(dup)}")
    return columns


def _record(rec) -> bytes:
    b = RecordBuilder()
    rec.write(b)
    return b.end()


class FlightLog:
    """Per-tick rows into an MCAP file (see module doc). Not thread-safe: the loop's.

    In the tick, either
        log.append(t_ns, values)           # len(columns) floats: one struct.pack_into
    or
        log.row[i] = value; ...            # fill the preallocated numpy row in place
        log.commit(t_ns)                   # and copy it into the chunk
    Other channels (declared at construction with ``channels``: (topic, schema name,
    ros2msg schema text)) take already encoded CDR messages: log.write(channel_id, t_ns,
    data). Attachments (log.attach) and further metadata records (log.add_metadata) go
    outside the chunks, at once.

    clock="virtual": the tick times are a simulated clock (lockstep): log_time is the
    tick time itself and no wall-clock time is written, so the same flight gives the
    same file, byte for byte.

    scene (None: when the columns have SCENE_COLUMNS) adds the 3D channels at scene_hz;
    arm_length_m (None: the metadata's params_toml, else the default parameters') places
    the propeller groups. strict_names=False accepts the column names of the logs of
    before (eP_x, H), which strict ROS 2 readers refuse: for tests that write such logs.
    """

    def __init__(self, path: str, columns: Sequence[str], *,
                 flush_period_s: float = 1.0, rate_hz: float = 500.0,
                 compression: str = "zstd", auto_flush: bool = True,
                 metadata: dict[str, str] | None = None,
                 channels: Sequence[tuple[str, str, bytes]] = (),
                 clock: str = "monotonic", scene: bool | None = None,
                 scene_hz: float = 50.0, arm_length_m: float | None = None,
                 strict_names: bool = True, executor=None, compiled: bool | None = None,
                 frame_prefix: str = ""):
        self.columns = _check_columns(columns, strict_names)
        has_scene = all(c in self.columns for g in SCENE_COLUMNS.values() for c in g)
        if scene and not has_scene:
            missing = [c for g in SCENE_COLUMNS.values() for c in g if c not in self.columns]
            raise ValueError(f"scene: the columns lack {', '.join(missing)}")
        scene_on = has_scene if scene is None else scene
        if scene_on and not 0 < scene_hz <= rate_hz:
            raise ValueError(f"scene_hz {scene_hz!r}: must be in (0, rate_hz = {rate_hz}]")
        if not flush_period_s > 0:
            raise ValueError(f"flush_period_s must be > 0, got {flush_period_s!r}")
        if not rate_hz > 0:
            raise ValueError(f"rate_hz must be > 0, got {rate_hz!r}")
        if clock not in ("monotonic", "virtual"):
            raise ValueError(f"clock {clock!r}: 'monotonic' or 'virtual'")
        self._compress = _compressor(compression)
        self.compression = "" if compression == "none" else compression
        self.path = path
        self.flush_period_ns = int(flush_period_s * 1e9)
        self.auto_flush = auto_flush
        n = len(self.columns)
        self._index = {c: i for i, c in enumerate(self.columns)}
        # The message data (CDR header + row), which numpy views in place.
        self._buf = bytearray(_CDR_LE_HEADER + bytes(8 * n))
        self.row = np.frombuffer(self._buf, dtype="<f8", offset=4)
        self.row_bytes = len(self._buf)
        self._msg_len = _MSG_OVERHEAD + self.row_bytes
        self._rec_bytes = _MSG_HEADER.size + self.row_bytes
        self._full = struct.Struct(f"<BQHIQQ4s{n}d")  # a whole Message record, for append()
        # Room for two flush periods of rows (more is appended when other channels or a
        # late flush need it); a flush empties it.
        self._chunk = bytearray(max(16, int(2 * rate_hz * flush_period_s)) * self._rec_bytes)
        self._cap = len(self._chunk)
        self._used = 0              # bytes of records in the chunk buffer
        self._n_msgs = 0            # records in the chunk buffer
        self._idx: dict[int, list[int]] = {}  # channel -> [log_time, offset, ...] this chunk
        self._t_first_ns = 0        # log_time range of the chunk buffer
        self._t_last_ns = 0
        if clock == "virtual":
            self.wall_offset_ns = 0
            wall_ns = None
        else:
            mono_ns, wall_ns = time.monotonic_ns(), time.time_ns()
            self.wall_offset_ns = wall_ns - mono_ns
        self.clock = clock
        self.rows_written = 0
        self._counts: dict[int, int] = {_CHANNEL_ID: 0}
        self._seq: dict[int, int] = {}
        self.flushes = 0
        self.last_flush_cost_ns = 0
        self.max_flush_cost_ns = 0
        self._next_flush_ns: int | None = None
        self._chunk_indexes: list[ChunkIndex] = []
        self._attachment_indexes: list[AttachmentIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._msg_start_ns = 0
        self._msg_end_ns = 0
        self._closed = False

        self._schemas = [Schema(id=_SCHEMA_ID, name=SCHEMA_NAME, encoding="ros2msg",
                                data=ros2msg_schema(self.columns))]
        self._channels = [Channel(id=_CHANNEL_ID, topic=TOPIC, message_encoding="cdr",
                                  schema_id=_SCHEMA_ID, metadata={})]
        self.channel_ids: dict[str, int] = {TOPIC: _CHANNEL_ID}
        for k, (topic, schema_name, schema_data) in enumerate(channels, start=2):
            if topic in self.channel_ids:
                raise ValueError(f"channel {topic!r} declared twice")
            self._schemas.append(Schema(id=k, name=schema_name, encoding="ros2msg",
                                        data=schema_data))
            self._channels.append(Channel(id=k, topic=topic, message_encoding="cdr",
                                          schema_id=k, metadata={}))
            self.channel_ids[topic] = k
            self._counts[k] = 0
        if scene_on:
            from holofc.protocol import ros2

            k = len(self._channels) + 1
            for topic, typ in ((TF_TOPIC, ros2.TF_MESSAGE), (POSE_TOPIC, ros2.POSE_STAMPED),
                               (REFERENCE_POSE_TOPIC, ros2.POSE_STAMPED)):
                sid = next((sc.id for sc in self._schemas if sc.name == typ.name), None)
                if sid is None:
                    sid = len(self._schemas) + 1
                    self._schemas.append(Schema(id=sid, name=typ.name, encoding="ros2msg",
                                                data=typ.definition.encode()))
                self._channels.append(Channel(id=k, topic=topic, message_encoding="cdr",
                                              schema_id=sid, metadata={}))
                self.channel_ids[topic] = k
                self._counts[k] = 0
                k += 1
        self._scene = None
        if scene_on:
            self._scene = _Scene(self, scene_hz, rate_hz,
                                 arm_length_m or _arm_length((metadata or {}).get("params_toml")),
                                 frame_prefix)
        # the records made in C (holofc/_flightlog.c: the same bytes as the Python path
        # below, which stays their definition); compiled=None: where holofc._native is
        self.chunk = None
        if compiled is None or compiled:
            from holofc import native as _native_sel

            nat = _native_sel.native
            if nat is None and compiled:
                raise RuntimeError("compiled=True: holofc._native is not in use")
            if nat is not None:
                self.chunk = nat.Chunk(len(self._channels), _CHANNEL_ID, n, self.wall_offset_ns)
                if self._scene is not None:
                    self._scene.compile(self.chunk)
        self._executor = executor
        self._error: BaseException | None = None
        self._pending: list[Future[None]] = []   # the executor's futures not yet seen done
        meta = {"columns": json.dumps(self.columns), "format": "ros2msg/cdr float64 rows",
                "wall_offset_ns": str(self.wall_offset_ns), "rate_hz": str(rate_hz),
                "clock": clock}
        if wall_ns is not None:
            meta["started_wall_ns"] = str(wall_ns)
        if self._scene is not None:   # what replay needs to derive the scene again
            meta["scene_hz"] = repr(float(scene_hz))
            meta["scene_arm_length_m"] = repr(float(self._scene.tf_arm_length_m))
            meta["scene_frame_prefix"] = frame_prefix
        meta.update(metadata or {})
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_CLOEXEC, 0o644)
        self._pos = 0
        head = MCAP_MAGIC + _record(Header(profile="ros2", library=_library()))
        # Schemas and channels outside chunks, first: a linear reader knows them at once.
        self._emit(self._write, head + b"".join(_record(r) for r in self._schemas)
                   + b"".join(_record(r) for r in self._channels))
        self.add_metadata(METADATA_NAME, meta)
        if all(c in self.columns for c in CODED_COLUMNS):
            from holofc.daemon.logrow import code_tables

            self.add_metadata(CODES_METADATA_NAME,
                              {k: json.dumps(v) for k, v in code_tables().items()})

    def col(self, name: str) -> int:
        """Index of column name in row (look it up once, at set-up)."""
        return self._index[name]

    # -- tick path -----------------------------------------------------------------
    # With the compiled chunk (self.chunk) the records are made there; below, the Python
    # path is their definition (the same bytes: tests/test_flightlog.py).

    def _room(self, n: int, t_ns: int) -> int:
        """Offset for a record of n bytes in the chunk buffer (grown if it must)."""
        off = self._used
        if off + n > len(self._chunk):
            self._chunk.extend(bytes(max(n, len(self._chunk) // 2)))
        return off

    def _indexed(self, channel: int, log_ns: int, off: int, n: int) -> None:
        lst = self._idx.get(channel)
        if lst is None:
            lst = self._idx[channel] = []
        lst.append(log_ns)
        lst.append(off)
        self._used = off + n
        if self._n_msgs == 0:
            self._t_first_ns = log_ns
        self._t_last_ns = log_ns
        self._n_msgs += 1
        self._counts[channel] += 1

    def booked(self, t_ns: int) -> None:
        """After a tick's records: the flush period starts with the first, and with
        auto_flush the chunk goes out once it has passed (append, commit and write call
        it themselves unless flush=False: a tick's records stay in one chunk)."""
        nxt = self._next_flush_ns
        if nxt is None:
            self._next_flush_ns = t_ns + self.flush_period_ns
        elif self.auto_flush and t_ns >= nxt:
            self._flush(t_ns)
            return
        c = self.chunk
        if (c.used if c is not None else self._used) > self._cap:
            self._flush(t_ns)   # two periods' room full: out now, also without auto_flush

    def append(self, t_ns: int, values: Sequence[float], flush: bool = True) -> None:
        """Log values (len(columns) floats) for the tick at t_ns (time.monotonic_ns())."""
        c = self.chunk
        if c is not None:
            c.row(t_ns, values)
        else:
            if len(values) != len(self.columns):   # refused before anything is written
                raise ValueError(f"row: {len(values)} values for {len(self.columns)} columns")
            off = self._room(self._rec_bytes, t_ns)
            log_ns = t_ns + self.wall_offset_ns
            try:
                self._full.pack_into(self._chunk, off, Opcode.MESSAGE, self._msg_len,
                                     _CHANNEL_ID, (self.rows_written + 1) & 0xFFFFFFFF, log_ns,
                                     t_ns, _CDR_LE_HEADER, *values)
            except struct.error as exc:   # not a number: the row is not booked
                raise TypeError(f"row: {exc}") from None
            self.rows_written += 1
            self._indexed(_CHANNEL_ID, log_ns, off, self._rec_bytes)
            sc = self._scene
            if sc is not None:
                c = sc.countdown = sc.countdown - 1
                if c == sc.half or c <= 0:
                    sc.write(t_ns, log_ns, values, c)
        if flush:
            self.booked(t_ns)

    def commit(self, t_ns: int) -> None:
        """Log the current content of row for the tick at t_ns (time.monotonic_ns())."""
        self.append(t_ns, self.row.tolist())

    def write(self, channel: int, t_ns: int, data: bytes, flush: bool = True) -> None:
        """One encoded message (CDR, with its 4-byte header) on a declared channel."""
        if channel not in self._counts or channel == _CHANNEL_ID:
            raise ValueError(f"channel {channel}: not a declared message channel")
        c = self.chunk
        if c is not None:
            c.message(channel, t_ns, data)
        else:
            n = _MSG_HEADER.size + len(data)
            off = self._room(n, t_ns)
            log_ns = t_ns + self.wall_offset_ns
            seq = self._seq.get(channel, 0) + 1
            self._seq[channel] = seq
            _MSG_HEADER.pack_into(self._chunk, off, Opcode.MESSAGE, _MSG_OVERHEAD + len(data),
                                  channel, seq & 0xFFFFFFFF, log_ns, t_ns)
            self._chunk[off + _MSG_HEADER.size: off + n] = data
            self._indexed(channel, log_ns, off, n)
        if flush:
            self.booked(t_ns)

    def flush_due(self, t_ns: int) -> bool:
        """Whether maybe_flush(t_ns) would write (a cheap test for the tick)."""
        return self._next_flush_ns is not None and t_ns >= self._next_flush_ns

    def maybe_flush(self, t_ns: int) -> bool:
        """With auto_flush=False: call when convenient (e.g. loop.call_soon after the tick)."""
        if self._next_flush_ns is not None and t_ns >= self._next_flush_ns:
            self._flush(t_ns)
            return True
        return False

    # -- outside the chunks -----------------------------------------------------------

    def attach(self, name: str, media_type: str, data: bytes, t_ns: int = 0) -> None:
        """An MCAP attachment (e.g. the flight core's state when the log opened)."""
        log_ns = t_ns + self.wall_offset_ns if t_ns else 0
        self._emit(self._write_indexed, _record(Attachment(
            log_time=log_ns, create_time=log_ns, name=name, media_type=media_type, data=data)),
            lambda off, n: self._attachment_indexes.append(AttachmentIndex(
                offset=off, length=n, log_time=log_ns, create_time=log_ns,
                data_size=len(data), name=name, media_type=media_type)))

    def add_metadata(self, name: str, metadata: dict[str, str]) -> None:
        """A metadata record (str -> str), e.g. the parameters at each change."""
        self._emit(self._write_indexed, _record(Metadata(name=name, metadata=dict(metadata))),
                   lambda off, n: self._metadata_indexes.append(
                       MetadataIndex(offset=off, length=n, name=name)))

    # -- the file: written here, or by the executor's thread in submission order ------

    def _emit(self, fn, *args) -> None:
        """fn(*args) on the file: at once, or on the executor (then its error, if any,
        is raised by the next call here, by flush or by close)."""
        if self._error is not None:
            err, self._error = self._error, None
            raise err
        ex = self._executor
        if ex is None:
            fn(*args)
            return
        if self._pending:
            self._pending = [f for f in self._pending if not f.done()]
        self._pending.append(ex.submit(self._run, fn, args))

    def _run(self, fn, args) -> None:
        if self._error is not None:
            return                      # the file failed: what follows is not written
        try:
            fn(*args)
        except BaseException as exc:    # OSError mostly: kept for the loop's next call
            self._error = exc

    def _wait(self) -> None:
        """Everything handed to the executor written (close, flush)."""
        for f in self._pending:
            f.result()
        self._pending = []
        if self._error is not None:
            err, self._error = self._error, None
            raise err

    def _write(self, *parts) -> None:
        for data in parts:
            view = memoryview(data)
            while view:
                n = os.write(self._fd, view)
                view = view[n:]
            self._pos += len(data)

    def _write_indexed(self, rec: bytes, index) -> None:
        off = self._pos
        self._write(rec)
        index(off, len(rec))

    def _flush(self, t_ns: int | None) -> None:
        """Hand the chunk's records over; t_ns (tick time) restarts the flush period."""
        t0 = time.perf_counter_ns()
        if t_ns is not None:
            self._next_flush_ns = t_ns + self.flush_period_ns
        c = self.chunk
        if c is not None:
            taken = c.take()
            if taken is None:
                return
            records, idx, _n, t_first, t_last = taken
        else:
            if self._n_msgs == 0:
                return
            records = bytes(memoryview(self._chunk)[:self._used])
            idx = tuple((ch, np.array(self._idx[ch], dtype="<u8").tobytes())
                        for ch in sorted(self._idx))
            t_first, t_last = self._t_first_ns, self._t_last_ns
            self._n_msgs = 0
            self._used = 0
            self._idx = {}
        self._emit(self._write_chunk, records, idx, t_first, t_last)
        if not self._msg_start_ns:
            self._msg_start_ns = t_first
        self._msg_end_ns = t_last
        self.flushes += 1
        self.last_flush_cost_ns = time.perf_counter_ns() - t0
        if self.last_flush_cost_ns > self.max_flush_cost_ns:
            self.max_flush_cost_ns = self.last_flush_cost_ns

    def _write_chunk(self, records: bytes, idx: tuple, t_first: int, t_last: int) -> None:
        """One Chunk record (compressed) and its MessageIndex records, at the file's end."""
        compressed = self._compress(records) if self._compress else records
        comp = self.compression.encode()
        head = struct.pack("<BQQQQI", Opcode.CHUNK, 0, t_first, t_last, len(records),
                           zlib.crc32(records))
        head += struct.pack("<I", len(comp)) + comp + struct.pack("<Q", len(compressed))
        chunk_len = len(head) + len(compressed)
        head = head[:1] + struct.pack("<Q", chunk_len - 9) + head[9:]
        # Message indexes: (log_time, offset in the chunk's records) per channel.
        chunk_start = self._pos
        parts = []
        offsets = {}
        pos = chunk_start + chunk_len
        for ch, body in idx:
            part = struct.pack("<BQHI", Opcode.MESSAGE_INDEX, 6 + len(body), ch,
                               len(body)) + body
            offsets[ch] = pos
            pos += len(part)
            parts.append(part)
        index = b"".join(parts)
        self._write(head, compressed, index)
        self._chunk_indexes.append(ChunkIndex(
            message_start_time=t_first, message_end_time=t_last,
            chunk_start_offset=chunk_start, chunk_length=chunk_len,
            message_index_offsets=offsets, message_index_length=len(index),
            compression=self.compression, compressed_size=len(compressed),
            uncompressed_size=len(records)))

    def flush(self) -> None:
        """Write the rows collected so far now (not for the tick path)."""
        self._flush(None)
        self._wait()

    def close(self) -> None:
        """Last chunk, then the summary section and footer (not for the tick path)."""
        if self._closed:
            return
        self._closed = True
        try:
            self._flush(None)
            counts = dict(self._counts)
            if self.chunk is not None:
                cc = self.chunk.counts()
                counts = {ch: cc[ch] for ch in counts}
                self.rows_written = self.chunk.rows
                if self._scene is not None:
                    self._scene.skipped = self.chunk.skipped
            self._emit(self._write_end, counts)
            self._wait()
        finally:
            os.close(self._fd)

    def _write_end(self, counts: dict) -> None:
        self._write(_record(DataEnd(data_section_crc=0)))
        self._write_summary(counts)

    def _write_summary(self, counts: dict) -> None:
        summary_start = self._pos
        groups: list[tuple[Opcode, Sequence[object]]] = [
            (Opcode.SCHEMA, self._schemas),
            (Opcode.CHANNEL, self._channels),
            (Opcode.STATISTICS, [Statistics(
                message_count=sum(counts.values()), schema_count=len(self._schemas),
                channel_count=len(self._channels),
                attachment_count=len(self._attachment_indexes),
                metadata_count=len(self._metadata_indexes),
                chunk_count=len(self._chunk_indexes),
                message_start_time=self._msg_start_ns, message_end_time=self._msg_end_ns,
                channel_message_counts=counts)]),
            (Opcode.CHUNK_INDEX, self._chunk_indexes),
            (Opcode.ATTACHMENT_INDEX, self._attachment_indexes),
            (Opcode.METADATA_INDEX, self._metadata_indexes),
        ]
        body = bytearray()
        offsets = []
        for opcode, recs in groups:
            if not recs:
                continue
            group_start = summary_start + len(body)
            for r in recs:
                body += _record(r)
            offsets.append(SummaryOffset(group_opcode=opcode, group_start=group_start,
                                         group_length=summary_start + len(body) - group_start))
        summary_offset_start = summary_start + len(body)
        for o in offsets:
            body += _record(o)
        # The footer's CRC covers the summary and the footer up to the CRC field.
        footer_head = struct.pack("<BQQQ", Opcode.FOOTER, 20, summary_start, summary_offset_start)
        crc = zlib.crc32(footer_head, zlib.crc32(body))
        footer = _record(Footer(summary_start=summary_start,
                                summary_offset_start=summary_offset_start, summary_crc=crc))
        self._write(bytes(body) + footer + MCAP_MAGIC)

    def __enter__(self) -> FlightLog:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def _library() -> str:
    """The Header's library: holofc's version and commit (holofc.version)."""
    from holofc.version import version_string

    return f"holofc.flightlog {version_string()}"


def _arm_length(params_toml: str | None) -> float:
    """vehicle.arm_length_m of the flight's parameters (the metadata's params_toml), or
    the built-in default's."""
    import tomllib

    from holofc.params import Params

    try:
        v = tomllib.loads(params_toml)["vehicle"]["arm_length_m"] if params_toml else None
    except (tomllib.TOMLDecodeError, KeyError, TypeError):
        v = None
    return float(v) if isinstance(v, int | float) and v > 0 else Params().vehicle.arm_length_m


class _Scene:
    """The 3D playback channels, made from the row every `every` rows (see module doc)."""

    def __init__(self, fl: FlightLog | SceneCheck, scene_hz: float, rate_hz: float,
                 arm_length_m: float, frame_prefix: str = ""):
        from holofc.protocol import ros2

        self.fl = fl
        # every `every` rows: the transforms on one row, the poses half a period later (so
        # that no tick pays for both)
        self.every = max(1, round(rate_hz / scene_hz))
        self.half = self.every // 2
        self.countdown = 1                       # the first row has its transforms
        self.tf = ros2.TFBuilder(arm_length_m, world=WORLD_FRAME, prefix=frame_prefix)
        self.tf_arm_length_m = arm_length_m
        ix = {k: [fl.col(c) for c in cols] for k, cols in SCENE_COLUMNS.items()}
        self.i_p, self.i_rpy, self.i_pd = ix["p"], ix["rpy"], ix["pd"]
        self.i_rpyd, self.i_alpha = ix["rpyd"], ix["alpha"]
        self.pose = ros2.PoseBuilder(WORLD_FRAME).encode
        self.quat = ros2.quat_from_rpy
        self.ch_tf = fl.channel_ids[TF_TOPIC]
        self.ch_pose = fl.channel_ids[POSE_TOPIC]
        self.ch_ref = fl.channel_ids[REFERENCE_POSE_TOPIC]
        self.skipped = 0                         # rows whose estimate was not finite

    def compile(self, chunk) -> None:
        """The same scene made by the compiled chunk (holofc/_flightlog.c): the
        columns, the TFBuilder's and PoseBuilder's message layouts as templates."""
        from holofc.protocol import ros2

        tf = self.tf
        pose = ros2.PoseBuilder(WORLD_FRAME)
        chunk.set_scene(self.ch_tf, self.ch_pose, self.ch_ref, self.every, self.half,
                        [*self.i_p, *self.i_rpy, *self.i_pd, *self.i_rpyd, *self.i_alpha],
                        tf.encode(0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0,) * tf.n),
                        [o for pair in tf.offsets for o in pair],
                        [v for q in tf._psi for v in q],
                        pose.encode(0, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)), pose.offsets)

    def write(self, t_ns: int, log_ns: int, row: Sequence[float], c: int) -> None:
        fl = self.fl
        if c == self.half:
            p = [row[i] for i in self.i_p]
            rpy = [row[i] for i in self.i_rpy]
            if math.isfinite(sum(p) + sum(rpy)):
                fl.write(self.ch_pose, t_ns, self.pose(log_ns, p, self.quat(*rpy)), False)
            pd = [row[i] for i in self.i_pd]
            rpyd = [row[i] for i in self.i_rpyd]
            if math.isfinite(sum(pd) + sum(rpyd)):
                fl.write(self.ch_ref, t_ns, self.pose(log_ns, pd, self.quat(*rpyd)), False)
        if c <= 0:
            self.countdown = self.every
            p = [row[i] for i in self.i_p]
            rpy = [row[i] for i in self.i_rpy]
            if not math.isfinite(sum(p) + sum(rpy)):
                self.skipped += 1
                return
            # an alpha not measured yet (NaN) is drawn untilted rather than not at all
            alpha = [a if math.isfinite(a) else 0.0 for a in (row[i] for i in self.i_alpha)]
            fl.write(self.ch_tf, t_ns, self.tf.encode(log_ns, p, rpy, alpha), False)


@dataclass
class FlightLogData:
    """What read_flightlog returns: the columns by name, and the tick times."""

    t_ns: np.ndarray                      # time.monotonic_ns() of each tick (publish_time)
    log_time_ns: np.ndarray               # wall-clock ns (log_time)
    columns: dict[str, np.ndarray]
    metadata: dict[str, str] = field(default_factory=dict)
    complete: bool = True                 # False: the file ended early (never closed)

    def __getitem__(self, name: str) -> np.ndarray:
        return self.columns[name]

    def __len__(self) -> int:
        return int(self.t_ns.shape[0])

    @property
    def t_s(self) -> np.ndarray:
        """Seconds since the first row."""
        return (self.t_ns - self.t_ns[0]) / 1e9 if len(self) else self.t_ns.astype(float)


def read_flightlog(path: str, topic: str = TOPIC) -> FlightLogData:
    """Columns of a flight log as numpy arrays; tolerates a truncated (crashed) file."""
    column_names: list[str] | None = None
    metadata: dict[str, str] = {}
    channel_ids: set[int] = set()
    schemas: dict[int, Schema] = {}
    datas: list[bytes] = []
    log_times: list[int] = []
    pub_times: list[int] = []
    complete = True
    with open(path, "rb") as f:
        records = StreamReader(f).records
        while True:
            try:
                rec = next(records)
            except StopIteration:
                break
            except (McapError, struct.error):
                # A record cut short (mcap raises EndOfFile before decompressing a
                # chunk): the writer did not finish. Keep what came before.
                complete = False
                break
            if isinstance(rec, Message):
                if rec.channel_id in channel_ids:
                    datas.append(rec.data)
                    log_times.append(rec.log_time)
                    pub_times.append(rec.publish_time)
            elif isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                if rec.topic == topic and rec.message_encoding == "cdr":
                    channel_ids.add(rec.id)
                    schema = schemas.get(rec.schema_id)
                    if schema is not None:
                        column_names = _columns_from_schema(schema.data)
            elif isinstance(rec, Metadata) and rec.name == METADATA_NAME:
                metadata = dict(rec.metadata)
    if column_names is None and "columns" in metadata:
        column_names = json.loads(metadata["columns"])
    if column_names is None:
        raise ValueError(f"{path}: no {topic} channel with a ros2msg schema")
    n = len(column_names)
    row_bytes = 4 + 8 * n
    bad = [i for i, d in enumerate(datas) if len(d) != row_bytes]
    if bad:
        raise ValueError(f"{path}: message {bad[0]} is {len(datas[bad[0]])} bytes, "
                         f"expected {row_bytes} for {n} columns")
    table = np.frombuffer(b"".join(datas), dtype=np.uint8).reshape(len(datas), row_bytes)
    values = table[:, 4:].copy().view("<f8").reshape(len(datas), n)
    return FlightLogData(
        t_ns=np.array(pub_times, dtype=np.int64),
        log_time_ns=np.array(log_times, dtype=np.int64),
        columns={c: np.ascontiguousarray(values[:, i]) for i, c in enumerate(column_names)},
        metadata=metadata,
        complete=complete,
    )


def _columns_from_schema(data: bytes) -> list[str]:
    names = []
    for line in data.decode().splitlines():
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        typ, name = line.split()[:2]
        if typ != "float64":
            raise ValueError(f"schema field {name!r}: type {typ}, only float64 is read")
        names.append(name)
    return names


# -- integrity: what `holofc replay` checks before it believes a log ----------------------
@dataclass
class Gap:
    """Where a scan lost records: a damaged chunk (skipped) or the stream's end."""

    offset: int                           # byte offset in the file
    reason: str


@dataclass
class LogScan:
    """Every record a scan could read, in file order (a Gap where some were lost), and
    what it found of the file's integrity (scan_flightlog)."""

    records: list = field(default_factory=list)
    truncated: bool = False               # no valid footer: the writer never finished
    damage: list = field(default_factory=list)   # one line per damaged part (empty: none)
    counts: dict | None = None            # channel id -> messages, from the summary
    chunks: int = 0                       # chunks read whole, CRC checked

    @property
    def damaged(self) -> bool:
        return bool(self.damage)


def _decompress(compression: str, data: bytes, size: int) -> bytes:
    if compression == "":
        return bytes(data)
    if compression == "zstd":
        import zstandard

        return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    if compression == "lz4":
        import lz4.frame

        return lz4.frame.decompress(data)
    raise ValueError(f"chunk compression {compression!r}")


def _read_summary(data: bytes, scan: LogScan) -> None:
    """The footer, the summary CRC and the Statistics record's message counts."""
    n = len(data)
    flen = 1 + 8 + 20
    if n < len(MCAP_MAGIC) * 2 + flen or data[-len(MCAP_MAGIC):] != MCAP_MAGIC:
        scan.truncated = True
        return
    f0 = n - len(MCAP_MAGIC) - flen
    op, ln, summary_start, summary_offset_start, crc = struct.unpack_from("<BQQQI", data, f0)
    if op != Opcode.FOOTER or ln != 20:
        scan.truncated = True
        return
    if not 0 < summary_start <= f0:
        scan.damage.append(f"footer: summary start {summary_start} outside the file")
        return
    if crc and zlib.crc32(data[summary_start:f0 + 1 + 8 + 16]) != crc:
        scan.damage.append("summary: CRC mismatch")
        return
    try:
        for rec in _parse_records(data[summary_start:f0]):
            if isinstance(rec, Statistics):
                scan.counts = dict(rec.channel_message_counts)
    except (McapError, struct.error, ValueError) as exc:
        scan.damage.append(f"summary: unreadable: {exc}")


def _io_bytes(b: bytes):
    import io

    return io.BytesIO(b)


def _parse_records(buf: bytes) -> list:
    """The records of buf (whole records, no magic), with mcap's record parser; raises
    McapError / struct.error / ValueError on a malformed one."""
    sr = StreamReader(_io_bytes(buf), skip_magic=True)
    st = sr._stream
    out = []
    n = len(buf)
    while st.count < n:
        if n - st.count < 9:
            raise ValueError("record header cut short")
        op = st.read1()
        ln = st.read8()
        if st.count + ln > n:
            raise ValueError(f"record of {ln} bytes runs past its container")
        c = st.count
        rec = sr._read_record(op, ln)
        pad = ln - (st.count - c)
        if pad < 0:
            raise ValueError("record longer than its length")
        if pad:
            st.read(pad)
        if rec is not None:
            out.append(rec)
    return out


def _message_offsets(raw: bytes) -> dict:
    """channel -> [(log_time, offset)] of the Message records in a chunk's records."""
    out: dict = {}
    i, n = 0, len(raw)
    while i + 9 <= n:
        op, ln = struct.unpack_from("<BQ", raw, i)
        if op == Opcode.MESSAGE and i + 23 <= n:
            ch = struct.unpack_from("<H", raw, i + 9)[0]
            t = struct.unpack_from("<Q", raw, i + _LOG_TIME_OFFSET)[0]
            out.setdefault(ch, []).append((t, i))
        i += 9 + ln
    return out


def scan_flightlog(path: str) -> LogScan:
    """Read a flight log record by record, checking what can be checked: each chunk's
    CRC (a damaged chunk is reported and skipped, the scan goes on after it), the
    summary's CRC and counts, and whether the file was closed (its footer). Raises
    OSError when the file cannot be read, ValueError when it is not an MCAP file."""
    from mcap.records import Chunk, MessageIndex
    from mcap.records import DataEnd as _DataEnd

    with open(path, "rb") as f:
        data = f.read()
    if data[:len(MCAP_MAGIC)] != MCAP_MAGIC:
        raise ValueError("not an MCAP file (no magic)")
    scan = LogScan()
    _read_summary(data, scan)
    pos = len(MCAP_MAGIC)
    end = len(data)
    ended = False
    expect_index: dict | None = None      # the last chunk's messages: channel -> [(t, off)]
    chunk_pos = 0
    while pos < end:
        if end - pos < 9:
            scan.records.append(Gap(pos, "record cut short"))
            break
        op, ln = struct.unpack_from("<BQ", data, pos)
        if pos + 9 + ln > end:
            scan.records.append(Gap(pos, "record cut short"))
            if not scan.truncated:
                scan.damage.append(f"offset {pos}: a record's length runs past the file's end")
            break
        body = data[pos:pos + 9 + ln]
        try:
            recs = _parse_records(body)
        except (McapError, struct.error, ValueError, UnicodeDecodeError) as exc:
            scan.damage.append(f"offset {pos}: unreadable record (opcode {op:#x}): {exc}")
            scan.records.append(Gap(pos, "unreadable record"))
            pos += 9 + ln
            continue
        for rec in recs:
            if isinstance(rec, Chunk):
                try:
                    raw = _decompress(rec.compression, rec.data, rec.uncompressed_size)
                    if len(raw) != rec.uncompressed_size:
                        raise ValueError(f"{len(raw)} bytes, {rec.uncompressed_size} declared")
                    if rec.uncompressed_crc and zlib.crc32(raw) != rec.uncompressed_crc:
                        raise ValueError("CRC mismatch")
                    inner = _parse_records(raw)
                except Exception as exc:  # noqa: BLE001  any decoder's error is damage
                    scan.damage.append(f"chunk at offset {pos}: {type(exc).__name__}: {exc}")
                    scan.records.append(Gap(pos, "damaged chunk"))
                    continue
                scan.chunks += 1
                scan.records.extend(inner)
                expect_index, chunk_pos = _message_offsets(raw), pos
            elif isinstance(rec, MessageIndex):
                # not covered by any CRC: checked against the chunk it indexes
                got = [tuple(x) for x in rec.records]
                if expect_index is None or got != expect_index.get(rec.channel_id):
                    scan.damage.append(f"message index at offset {pos} (channel "
                                       f"{rec.channel_id}) does not match the chunk at "
                                       f"offset {chunk_pos}")
                continue
            elif isinstance(rec, _DataEnd):
                ended = True
            else:
                scan.records.append(rec)
        pos += 9 + ln
        if ended:
            break
    if not ended and not scan.truncated:
        scan.damage.append("the data section ends without its DataEnd record")
    if scan.truncated and (not scan.records or not isinstance(scan.records[-1], Gap)):
        scan.records.append(Gap(pos, "file ends (never closed)"))
    return scan


class SceneCheck:
    """The scene messages a flight log's rows give (the Python definition, _Scene), to
    compare with the ones in the log: (topic, publish_time) -> message bytes."""

    def __init__(self, columns: Sequence[str], metadata: dict[str, str]):
        self.columns = list(columns)
        self._index = {c: i for i, c in enumerate(self.columns)}
        self.channel_ids = {TF_TOPIC: 1, POSE_TOPIC: 2, REFERENCE_POSE_TOPIC: 3}
        self._topic = {v: k for k, v in self.channel_ids.items()}
        self.wall_offset_ns = int(metadata.get("wall_offset_ns", "0"))
        rate_hz = float(metadata.get("rate_hz", "500"))
        scene_hz = float(metadata.get("scene_hz", "50"))
        self.out: dict[tuple[str, int], bytes] = {}
        arm = metadata.get("scene_arm_length_m")
        # the logs before per-vehicle frames have no scene_frame_prefix: base_link, prop1..
        self._scene = _Scene(self, scene_hz, rate_hz, float(arm) if arm else
                             _arm_length(metadata.get("params_toml")),
                             metadata.get("scene_frame_prefix", ""))

    def col(self, name: str) -> int:
        return self._index[name]

    def write(self, channel: int, t_ns: int, data: bytes, flush: bool = False) -> None:
        self.out[(self._topic[channel], t_ns)] = bytes(data)

    def row(self, t_ns: int, values: Sequence[float]) -> None:
        """The next row appended (in order, every row of the log)."""
        sc = self._scene
        c = sc.countdown = sc.countdown - 1
        if c == sc.half or c <= 0:
            sc.write(t_ns, t_ns + self.wall_offset_ns, values, c)
