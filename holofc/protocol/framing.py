"""Frame codec of both serial links (docs/protocol.md, "Framing" and "Decoder rules").

``encode_frame`` builds one frame; ``Encoder`` keeps a sender's SEQ counter;
``FrameDecoder.feed(bytes) -> list[Frame]`` is the receiver. All of it is pure:
no port, no clock, no thread; the transport hands bytes in and takes frames out.

The decoder never raises on any input, never accepts a frame whose CRC fails,
and after a rejected header or CRC drops only SYNC0 and hunts again from the
next byte, so a corrupted frame cannot swallow the good frame behind it. The
last one or two bytes of an accepted frame, when they read SYNC0 (SYNC1), are
also tried as the start of the next frame: a frame cut short by exactly those
bytes was completed by the next frame's sync, which must not cost that frame
(docs/protocol.md, rule 6). The hunt uses ``bytearray.find`` (C speed); Python
code runs once per candidate frame, not once per byte. Results do not depend
on how the stream is chunked.
"""

from __future__ import annotations

from binascii import crc_hqx
from dataclasses import dataclass, fields
from enum import Enum
from typing import NamedTuple

from holofc import native as _native_sel

from .messages import MAX_PAYLOAD_LEN, MESSAGE_TABLE, Message, PayloadError

SYNC0 = 0xA5
SYNC1 = 0x5A
SYNC = bytes((SYNC0, SYNC1))
VERSION = 0x03  # 3: UC_STATUS vbat_mv, rc_kill, kills, STOPPED_KILL (2: i2c_errors)
HEADER_LEN = 6  # SYNC0 SYNC1 VERSION TYPE SEQ LEN
OVERHEAD = 8  # header + CRC16
MAX_FRAME_LEN = OVERHEAD + MAX_PAYLOAD_LEN


class Frame(NamedTuple):
    """One accepted frame: message TYPE, sender SEQ and the decoded message."""

    type: int
    seq: int
    msg: Message


@dataclass(slots=True)
class DecoderCounters:
    """Decoder event counts (docs/protocol.md, "Decoder rules"); all only ever increase."""

    ok: int = 0  # frames accepted and returned
    crc_errors: int = 0  # full frame, CRC mismatch
    resyncs: int = 0  # hunts for SYNC0 SYNC1 that skipped at least one byte
    garbage_bytes: int = 0  # bytes discarded outside CRC-good frames
    lost: int = 0  # frames missing from the SEQ sequence
    duplicates: int = 0  # CRC-good frames with SEQ == previous SEQ (dropped)
    oversize: int = 0  # header with LEN > 32
    bad_length: int = 0  # header of a known TYPE with the wrong LEN
    version_mismatch: int = 0  # header with VERSION != 1
    unknown_type: int = 0  # header of a TYPE not in the table (refused at the header)
    bad_payload: int = 0  # CRC-good frame whose payload does not decode (dropped)
    truncated: int = 0  # incomplete frame given up by flush() (line went idle)

    def as_dict(self) -> dict[str, int]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


def encode_frame(msg: Message, seq: int) -> bytes:
    """Complete frame for ``msg`` with sender sequence number ``seq`` (0..255)."""
    if not 0 <= seq <= 255:
        raise ValueError(f"seq = {seq} out of range 0..255")
    return _frame(msg.TYPE, seq, msg.encode_payload())


def _frame(msg_type: int, seq: int, payload: bytes) -> bytes:
    """SYNC, the body (VERSION TYPE SEQ LEN payload) and its CRC-16/CCITT-FALSE."""
    body = bytes((VERSION, msg_type, seq, len(payload))) + payload
    crc = crc_hqx(body, 0xFFFF)
    return SYNC + body + bytes((crc >> 8, crc & 0xFF))


class Link(Enum):
    """The three directions of the two serial links, with the TYPEs each carries."""

    IMU_TO_HOST = "imu_to_host"
    HOST_TO_UC = "host_to_uc"
    UC_TO_HOST = "uc_to_host"

    @property
    def types(self) -> frozenset[int]:
        return _LINK_TYPES[self]


_LINK_TYPES = {
    Link.IMU_TO_HOST: frozenset({0x01, 0x02}),
    Link.HOST_TO_UC: frozenset({0x10, 0x11, 0x20, 0x21, 0x22}),
    Link.UC_TO_HOST: frozenset({0x30}),
}


class Encoder:
    """A sender: encodes messages with its own SEQ, +1 per frame, wrapping 255 -> 0.

    With ``link`` given, refuses messages that link does not carry (a SPIN_CMD on
    the IMU link is a wiring bug, better caught at the sender).
    """

    __slots__ = ("_allowed", "_seq", "frames_sent")

    def __init__(self, link: Link | None = None, seq: int = 0) -> None:
        if not 0 <= seq <= 255:
            raise ValueError(f"seq = {seq} out of range 0..255")
        self._allowed = None if link is None else link.types
        self._seq = seq
        self.frames_sent = 0

    @property
    def next_seq(self) -> int:
        """SEQ the next frame will carry."""
        return self._seq

    def encode(self, msg: Message) -> bytes:
        if self._allowed is not None and msg.TYPE not in self._allowed:
            raise ValueError(f"{msg.NAME} is not carried on this link")
        frame = encode_frame(msg, self._seq)
        self._seq = (self._seq + 1) & 0xFF
        self.frames_sent += 1
        return frame

    def advance(self) -> None:
        """A frame built elsewhere at ``next_seq`` (holofc._native.cmd_frame, the uC link's
        compiled commands) went out: SEQ and count move on as ``encode`` moves them."""
        self._seq = (self._seq + 1) & 0xFF
        self.frames_sent += 1

    def encode_payload(self, msg_type: int, payload: bytes) -> bytes:
        """Frame for a payload already packed (e.g. scales.spin_cmd_payload): the same bytes
        as ``encode(msg)`` for the message whose ``encode_payload()`` is ``payload``, without
        building the message. The per-tick path of the daemon's commands."""
        if self._allowed is not None and msg_type not in self._allowed:
            raise ValueError(f"TYPE 0x{msg_type:02X} is not carried on this link")
        n = len(payload)
        if _LENGTHS.get(msg_type) != n:
            raise ValueError(f"TYPE 0x{msg_type:02X}: payload of {n} bytes does not match "
                             "the message table")
        frame = _frame(msg_type, self._seq, payload)
        self._seq = (self._seq + 1) & 0xFF
        self.frames_sent += 1
        return frame


_LENGTHS = {t: spec.length for t, spec in MESSAGE_TABLE.items()}

# DISARM and STOP only ever stop the motors: a repeated SEQ does not drop them, so the
# first frame of a restarted host (SEQ 0 again) is never lost (docs/protocol.md, rule 4).
_NEVER_DUPLICATE = frozenset({0x21, 0x22})

# TYPE -> (LEN, decode_payload) for the hot loop.
_DECODE = {t: (spec.length, spec.cls.decode_payload) for t, spec in MESSAGE_TABLE.items()}


class FrameDecoder:
    """Receiver of one link: ``feed(bytes) -> list[Frame]``, with ``counters``.

    Keeps at most one incomplete frame (< 40 bytes) between calls.
    """

    __slots__ = ("_buf", "_hunting", "_last_seq", "_shared", "counters")

    def __init__(self) -> None:
        self._buf = bytearray()
        self._hunting = False  # inside a hunt that has already skipped a byte
        self._last_seq: int | None = None
        self._shared = 0  # leading bytes of _buf that also ended the last accepted frame
        self.counters = DecoderCounters()

    @property
    def last_seq(self) -> int | None:
        """SEQ of the last CRC-good frame, None before the first one."""
        return self._last_seq

    @property
    def pending(self) -> int:
        """Bytes buffered, waiting for the rest of a frame (not counting the last bytes of
        an accepted frame kept because they read SYNC0 [SYNC1], rule 6)."""
        return len(self._buf) - self._shared

    def state(self) -> tuple:
        """(buffered bytes, hunting, last_seq, shared, counters dict): everything the next
        feed depends on (what tests compare with the compiled decoder's state())."""
        return (bytes(self._buf), self._hunting, self._last_seq, self._shared,
                self.counters.as_dict())

    def set_state(self, state: tuple) -> None:
        """Inverse of ``state()``."""
        buf, hunting, last_seq, shared, counts = state
        self._buf = bytearray(buf)
        self._hunting = bool(hunting)
        self._last_seq = last_seq
        self._shared = shared
        self.counters = DecoderCounters(**counts)

    def reset(self) -> None:
        """Forget buffered bytes and the SEQ history (e.g. after reopening the port)."""
        self._buf.clear()
        self._hunting = False
        self._last_seq = None
        self._shared = 0

    def flush(self) -> list[Frame]:
        """The line went idle: give up any incomplete frame and decode what is behind it.

        A frame cut short (sender reset mid-frame) holds back the frames after it
        until LEN + 8 bytes have arrived; on a busy link the next frames push it
        through, but the last command before a silence (a STOP) would wait. The
        transport calls this when no byte has arrived for a while (the decoder
        has no clock). Each given-up frame counts ``truncated``; the buffer ends empty.
        """
        out = self.feed(b"")
        buf = self._buf
        c = self.counters
        while buf:
            if buf.startswith(SYNC):
                c.truncated += 1
            del buf[0]
            if self._shared:  # part of an accepted frame: not garbage
                self._shared -= 1
            else:
                c.garbage_bytes += 1
                if not self._hunting:
                    self._hunting = True
                    c.resyncs += 1
            out += self.feed(b"")
        return out

    def feed(self, data: bytes | bytearray | memoryview) -> list[Frame]:
        """Consume ``data``; return the frames completed by it, in stream order."""
        buf = self._buf
        buf += data
        n = len(buf)
        c = self.counters
        out: list[Frame] = []
        i = 0
        find = buf.find
        shared = self._shared
        while True:
            if shared:
                # buf[i] (and buf[i + 1] when shared == 2) also ended the last good frame:
                # a start only if they read SYNC0 SYNC1; otherwise dropped, counted nowhere
                if buf[i] != SYNC0:
                    i += 1
                    shared -= 1
                    continue
                if n - i < 2:
                    break
                if buf[i + 1] != SYNC1:
                    i += 1
                    shared -= 1
                    continue
            else:
                j = find(SYNC, i)
                if j < 0:
                    # No sync pair: discard everything except a trailing SYNC0.
                    keep_from = n - 1 if n > i and buf[n - 1] == SYNC0 else n
                    if keep_from > i:
                        c.garbage_bytes += keep_from - i
                        if not self._hunting:
                            self._hunting = True
                            c.resyncs += 1
                    i = keep_from
                    break
                if j > i:
                    c.garbage_bytes += j - i
                    if not self._hunting:
                        c.resyncs += 1
                self._hunting = False
                i = j
            if n - i < HEADER_LEN:
                break
            length = buf[i + 5]
            if buf[i + 2] != VERSION:
                bad = "version_mismatch"
            elif length > MAX_PAYLOAD_LEN:
                bad = "oversize"
            else:
                msg_type = buf[i + 3]
                entry = _DECODE.get(msg_type)
                if entry is None:
                    # refused at the header (rule 2): waiting for LEN + 8 bytes of a junk
                    # header would hold back the STOP behind it (issue 24)
                    bad = "unknown_type"
                elif entry[0] != length:
                    bad = "bad_length"
                else:
                    end = i + OVERHEAD + length
                    if end > n:
                        break  # wait for the rest of the frame
                    if crc_hqx(buf[i + 2 : end - 2], 0xFFFF) == (buf[end - 2] << 8 | buf[end - 1]):
                        seq = buf[i + 4]
                        start = i
                        # the frame's last bytes may be the sync of the next one (rule 6)
                        if buf[end - 2] == SYNC0 and buf[end - 1] == SYNC1:
                            shared = 2
                        else:
                            shared = 1 if buf[end - 1] == SYNC0 else 0
                        i = end - shared
                        last = self._last_seq
                        if last is not None:
                            if seq != last:
                                c.lost += (seq - last - 1) & 0xFF
                            elif msg_type not in _NEVER_DUPLICATE:
                                c.duplicates += 1
                                continue
                        self._last_seq = seq
                        try:
                            msg = entry[1](buf[start + HEADER_LEN : end - 2])
                        except PayloadError:
                            c.bad_payload += 1
                            continue
                        c.ok += 1
                        out.append(Frame(msg_type, seq, msg))
                        continue
                    bad = "crc_errors"
            if shared:
                # a start tried on the bytes of the last good frame: dropped silently, the
                # bytes behind it are hunted as usual
                i += 1
                shared -= 1
                continue
            # Rejected header or CRC: drop SYNC0 only, hunt again from the next byte.
            setattr(c, bad, getattr(c, bad) + 1)
            c.garbage_bytes += 1
            c.resyncs += 1
            self._hunting = True
            i += 1
        self._shared = shared
        if i:
            del buf[:i]
        return out


def native_codec():
    """holofc._native with the codec's classes and scales registered (the decoder builds
    these Frames and messages; cmd_frame and feed_si use scales.py's figures), or None when
    the Python paths are in use."""
    global _registered
    mod = _native_sel.native
    if mod is not None and not _registered:
        from . import scales as sc

        mod.codec_register(Frame, {t: spec.cls for t, spec in MESSAGE_TABLE.items()},
                           (sc.ALPHA_CODE_OFFSET, sc.ALPHA_LSB_RAD, sc.SPIN_LSB_RAD_S,
                            sc.GYRO_CODE_ZERO, sc.GYRO_LSB_RAD_S),
                           (sc._SPIN_SCALE, sc._ALPHA_SCALE, sc.ALPHA_CODE_OFFSET))
        _registered = True
    return mod


def new_decoder():
    """A link's receiver: holofc._native.FrameDecoder (the boards' decoder,
    firmware/common/protocol.c, compiled in) when the compiled paths are in use, else
    FrameDecoder. Same frames, counters and state on every stream
    (tests/test_native_codec.py); the compiled one also has feed_si (links.ImuInput)."""
    mod = native_codec()
    return FrameDecoder() if mod is None else mod.FrameDecoder()


_registered = False


def as_python_decoder(dec) -> FrameDecoder:
    """``dec`` as the Python FrameDecoder with its state (``dec`` itself if it is one): what
    the links pickle, so that a snapshot (the flight log's core_state) has the same bytes
    whichever decoder ran."""
    if type(dec) is FrameDecoder:
        return dec
    py = FrameDecoder()
    py.set_state(dec.state())
    return py


def as_decoder_in_use(dec):
    """``dec`` (a Python FrameDecoder) as the kind new_decoder() gives, same state."""
    new = new_decoder()
    if type(new) is FrameDecoder:
        return dec
    new.set_state(dec.state())
    return new


def _decoder_from_state(state: tuple):
    """Unpickling of a compiled decoder (its __reduce__): the kind new_decoder() gives."""
    dec = new_decoder()
    dec.set_state(state)
    return dec


__all__ = [
    "HEADER_LEN", "MAX_FRAME_LEN", "OVERHEAD", "SYNC", "SYNC0", "SYNC1", "VERSION",
    "DecoderCounters", "Encoder", "Frame", "FrameDecoder", "Link", "encode_frame",
    "as_decoder_in_use", "as_python_decoder", "native_codec", "new_decoder",
]
