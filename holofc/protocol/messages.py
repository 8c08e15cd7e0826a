"""Message types of both serial links, as raw integer codes (docs/protocol.md, "Messages").

Each message is a frozen dataclass holding the codes that go on the wire; SI
conversion lives in ``scales.py``. Constructing a message checks every code
against its bound and raises ValueError naming the field, so a bad command
fails where it is made, not on the far side of a serial line.

Every payload is a list of LSB-first fixed-width fields (``bits.py``); the
layouts are declared once per class in ``LAYOUT`` and the TYPE/LEN table once
in ``MESSAGE_TABLE``; import fails if the two disagree.
"""

from __future__ import annotations

import operator
from dataclasses import dataclass
from enum import IntEnum
from typing import Any, ClassVar, NamedTuple

from .bits import packed_len

MAX_PAYLOAD_LEN = 32
ARM_MAGIC = (0x41, 0x52)  # "AR"


class PayloadError(ValueError):
    """A payload with a good CRC that does not decode (length, padding bits, value)."""


class UcState(IntEnum):
    """UC_STATUS.state codes."""

    DISARMED = 0
    ARMED = 1
    STOPPED_TIMEOUT = 2
    STOPPED_CMD = 3
    STOPPED_KILL = 4   # the RC kill input: latched until it is let go and ARM comes


class Field(NamedTuple):
    """One field of a payload layout: ``count`` codes of ``width`` bits each.

    ``max_code`` narrows the range below 2**width - 1; ``const`` fixes the value
    (magic bytes, reserved words). Decoding a value outside either is a PayloadError.
    """

    name: str
    width: int
    count: int = 1              # type: ignore[assignment]  # a field, over tuple.count
    max_code: int | None = None
    const: int | tuple[int, ...] | None = None

    @property
    def bound(self) -> int:
        return (1 << self.width) - 1 if self.max_code is None else self.max_code


def _as_code(value: Any, where: str, bound: int) -> int:
    try:
        code = operator.index(value)  # ints and numpy integers; refuses floats and str
    except TypeError:
        raise ValueError(f"{where} = {value!r} is not an integer code") from None
    if code < 0 or code > bound:
        raise ValueError(f"{where} = {code} out of range 0..{bound}")
    return code


class Message:
    """Behaviour shared by all messages; subclasses are frozen slotted dataclasses."""

    __slots__ = ()
    TYPE: ClassVar[int]
    LEN: ClassVar[int]
    NAME: ClassVar[str]
    LAYOUT: ClassVar[tuple[Field, ...]] = ()

    def __post_init__(self) -> None:
        cls_name = type(self).__name__
        for f in self.LAYOUT:
            value = getattr(self, f.name)
            if f.count == 1:
                norm: int | tuple[int, ...] = _as_code(value, f"{cls_name}.{f.name}", f.bound)
            else:
                try:
                    items = list(value)
                except TypeError:
                    raise ValueError(
                        f"{cls_name}.{f.name} must be a sequence of {f.count} codes"
                    ) from None
                if len(items) != f.count:
                    raise ValueError(
                        f"{cls_name}.{f.name} has {len(items)} codes, expected {f.count}"
                    )
                norm = tuple(
                    _as_code(v, f"{cls_name}.{f.name}[{k}]", f.bound) for k, v in enumerate(items)
                )
            if f.const is not None and norm != f.const:
                raise ValueError(f"{cls_name}.{f.name} = {norm!r} must be {f.const!r}")
            object.__setattr__(self, f.name, norm)

    def encode_payload(self) -> bytes:
        """Payload bytes (LEN of them), fields packed LSB-first."""
        acc = 0
        shift = 0
        for f in self.LAYOUT:
            value = getattr(self, f.name)
            if f.count == 1:
                acc |= value << shift
                shift += f.width
            else:
                for v in value:
                    acc |= v << shift
                    shift += f.width
        return acc.to_bytes(self.LEN, "little")

    @classmethod
    def decode_payload(cls, payload: bytes | bytearray | memoryview) -> Message:
        """Message from payload bytes; PayloadError on wrong length, padding or value."""
        if len(payload) != cls.LEN:
            raise PayloadError(f"{cls.NAME}: payload is {len(payload)} bytes, expected {cls.LEN}")
        acc = int.from_bytes(payload, "little")
        obj = object.__new__(cls)
        setattr_ = object.__setattr__
        for name, width, count, max_code, const in cls.LAYOUT:
            mask = (1 << width) - 1
            value: int | tuple[int, ...]
            if count == 1:
                code = acc & mask
                acc >>= width
                if max_code is not None and code > max_code:
                    raise PayloadError(f"{cls.NAME}.{name} = {code} out of range 0..{max_code}")
                value = code
            else:
                vals = []
                for _ in range(count):
                    vals.append(acc & mask)
                    acc >>= width
                value = tuple(vals)
            if const is not None and value != const:
                raise PayloadError(f"{cls.NAME}.{name} = {value!r} must be {const!r}")
            setattr_(obj, name, value)
        if acc:
            raise PayloadError(f"{cls.NAME}: non-zero padding bits")
        return obj

    def fields(self) -> dict[str, int | list[int]]:
        """Codes by field name, tuples as lists (the golden-vector ``fields`` object)."""
        out: dict[str, int | list[int]] = {}
        for f in self.LAYOUT:
            value = getattr(self, f.name)
            out[f.name] = list(value) if f.count > 1 else value
        return out

    @classmethod
    def from_fields(cls, fields: dict[str, Any]) -> Message:
        """Inverse of ``fields``; validates like the constructor."""
        return cls(**fields)


@dataclass(frozen=True, slots=True)
class ImuData(Message):
    """IMU board -> onboard computer, 250 Hz: measured tilt angles, spin speeds, body rates."""

    alpha_code: tuple[int, int, int, int]
    spin_code: tuple[int, int, int, int]
    gyro_code: tuple[int, int, int]
    LAYOUT: ClassVar[tuple[Field, ...]] = (
        Field("alpha_code", 10, 4),
        Field("spin_code", 8, 4),
        Field("gyro_code", 10, 3),
    )


@dataclass(frozen=True, slots=True)
class ImuStatus(Message):
    """IMU board -> onboard computer, 10 Hz: health counters (reset cause: AVR MCUSR bits)."""

    reset_cause: int
    fw_version: int
    uptime_ms: int
    i2c_errors: int
    adc_overruns: int
    frames_sent: int
    LAYOUT: ClassVar[tuple[Field, ...]] = (
        Field("reset_cause", 8),
        Field("fw_version", 8),
        Field("uptime_ms", 32),
        Field("i2c_errors", 16),
        Field("adc_overruns", 16),
        Field("frames_sent", 16),
    )


@dataclass(frozen=True, slots=True)
class SpinCmd(Message):
    """Onboard computer -> uC board, 250 Hz: desired spin speed magnitudes."""

    spin_code: tuple[int, int, int, int]
    LAYOUT: ClassVar[tuple[Field, ...]] = (Field("spin_code", 8, 4),)


@dataclass(frozen=True, slots=True)
class TiltCmd(Message):
    """Onboard computer -> uC board, 55 Hz: desired tilt angles."""

    alpha_code: tuple[int, int, int, int]
    LAYOUT: ClassVar[tuple[Field, ...]] = (Field("alpha_code", 10, 4),)


@dataclass(frozen=True, slots=True)
class Arm(Message):
    """Arm the motors; the magic guards against a stray byte pattern arming them."""

    magic: tuple[int, int] = ARM_MAGIC
    LAYOUT: ClassVar[tuple[Field, ...]] = (Field("magic", 8, 2, const=ARM_MAGIC),)


@dataclass(frozen=True, slots=True)
class Disarm(Message):
    """Disarm the motors (spin down)."""

    LAYOUT: ClassVar[tuple[Field, ...]] = ()


@dataclass(frozen=True, slots=True)
class Stop(Message):
    """Immediate motor stop, latched on the uC board until the next ARM."""

    LAYOUT: ClassVar[tuple[Field, ...]] = ()


@dataclass(frozen=True, slots=True)
class UcStatus(Message):
    """uC board -> onboard computer, 10 Hz and on every state change.

    i2c_errors: BL-Ctrl transfers that failed (NACK, lost arbitration, bus stuck and
    recovered); the u16 counters wrap. vbat_mv: the pack voltage, mean over the status
    period (0: not measured yet); rc_kill: the RC kill input is asserted now (debounced);
    kills: RC kill events since reset (u8, wraps)."""

    state: int
    reset_cause: int
    fw_version: int
    last_rx_seq: int
    rx_ok: int
    rx_crc_errors: int
    timeouts: int
    i2c_errors: int = 0
    vbat_mv: int = 0
    rc_kill: int = 0
    kills: int = 0
    LAYOUT: ClassVar[tuple[Field, ...]] = (
        Field("state", 8, max_code=max(UcState)),
        Field("reset_cause", 8),
        Field("fw_version", 8),
        Field("last_rx_seq", 8),
        Field("rx_ok", 16),
        Field("rx_crc_errors", 16),
        Field("timeouts", 16),
        Field("i2c_errors", 16),
        Field("vbat_mv", 16),
        Field("rc_kill", 8, max_code=1),
        Field("kills", 8),
    )

    @property
    def state_enum(self) -> UcState:
        return UcState(self.state)


class MessageSpec(NamedTuple):
    cls: type[Message]
    length: int


# The one TYPE -> (class, LEN) table (docs/protocol.md, "Messages").
MESSAGE_TABLE: dict[int, MessageSpec] = {
    0x01: MessageSpec(ImuData, 13),
    0x02: MessageSpec(ImuStatus, 12),
    0x10: MessageSpec(SpinCmd, 4),
    0x11: MessageSpec(TiltCmd, 5),
    0x20: MessageSpec(Arm, 2),
    0x21: MessageSpec(Disarm, 0),
    0x22: MessageSpec(Stop, 0),
    0x30: MessageSpec(UcStatus, 16),
}

_NAMES = {
    ImuData: "IMU_DATA", ImuStatus: "IMU_STATUS", SpinCmd: "SPIN_CMD", TiltCmd: "TILT_CMD",
    Arm: "ARM", Disarm: "DISARM", Stop: "STOP", UcStatus: "UC_STATUS",
}

for _type, (_cls, _len) in MESSAGE_TABLE.items():
    _bits = [f.width for f in _cls.LAYOUT for _ in range(f.count)]
    if packed_len(_bits) != _len or _len > MAX_PAYLOAD_LEN:
        raise ImportError(f"{_cls.__name__}: layout needs {packed_len(_bits)} bytes, table {_len}")
    _cls.TYPE = _type
    _cls.LEN = _len
    _cls.NAME = _NAMES[_cls]
del _type, _cls, _len, _bits

MESSAGE_BY_NAME: dict[str, type[Message]] = {
    spec.cls.NAME: spec.cls for spec in MESSAGE_TABLE.values()
}


def encode_payload(msg: Message) -> bytes:
    """Payload bytes of ``msg``."""
    return msg.encode_payload()


def decode_payload(msg_type: int, payload: bytes | bytearray | memoryview) -> Message:
    """Decode a payload of a known TYPE; PayloadError (a ValueError) otherwise."""
    spec = MESSAGE_TABLE.get(msg_type)
    if spec is None:
        raise PayloadError(f"unknown message type 0x{msg_type:02X}")
    return spec.cls.decode_payload(payload)


__all__ = [
    "ARM_MAGIC", "MAX_PAYLOAD_LEN", "MESSAGE_BY_NAME", "MESSAGE_TABLE", "Arm", "Disarm", "Field",
    "ImuData", "ImuStatus", "Message", "MessageSpec", "PayloadError", "SpinCmd", "Stop",
    "TiltCmd", "UcState", "UcStatus", "decode_payload", "encode_payload",
]
