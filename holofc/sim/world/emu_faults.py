"""Fault injection for the emulated boards: what to inject (FaultPlan) and doing it (FaultInjector).

A FaultPlan is plain data, validated once (ValueError naming the option and the
bound); the parse_* functions turn the command line's "T:N" strings into it.
The FaultInjector applies the plan on the emulator's tick with its own seeded
generator (so sensor noise does not depend on which faults are on) and counts
every fault it injects. Nothing here reads a clock: times are emulated seconds
from the emulator's start, passed in.

Faults (docs/emulator.md, "Faults"):

- corrupt_rate P: each byte on either link, in either direction, has one random
  bit flipped with probability P, as the receiving side sees it.
- drop_rate P: each frame on the IMU link is lost with probability P (the board
  numbered it, so the host counts it as lost by SEQ).
- garbage_bursts (T, N): N random bytes on the IMU line at T, between two frames.
- stalls (T, D): the IMU line is silent in [T, T + D) (the board keeps running and
  numbering frames; a loose connector, not a hung board).
- imu_resets T: the IMU board's main loop hangs at T, its 30 ms watchdog resets it
  (reset_cause WDRF), it boots DISARMED-style: SEQ from 0, first frame 4 ms later.
- mocap_dropouts (T, D): no mocap publication in [T, T + D).
- stuck_servos (I, T): servo I (1..4) stops following commands at T; it keeps the
  command it had then (so its angle settles there).
- rc_kills (T, D): the RC receiver's kill channel is asserted at the uC board's kill
  input in [T, T + D) (the safety pilot's switch; the host is not told).
- battery_drops (T, F): from T the pack voltage is at most F (0 < F <= 1) times its
  full voltage V0 (a weak cell, a loose balance lead; several drops do not compound, the
  lowest F reached holds): the BL-Ctrls' top speed falls with it, and the uC board's ADC
  reads it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["FaultPlan", "FaultInjector", "parse_time_count", "parse_time_duration",
           "parse_servo_time", "parse_time", "parse_rate", "parse_time_fraction"]

MAX_TIME_S = 1e6          # ~11.5 days: anything later is a typo
MAX_GARBAGE_BYTES = 65536  # one burst; more would only fill the pty buffer


def _finite(text: str, what: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise ValueError(f"{what}: {text!r} is not a number") from None
    if not math.isfinite(v):
        raise ValueError(f"{what}: {text!r} is not finite")
    return v


def parse_time(text: str, what: str = "T") -> float:
    """Seconds from emulator start, in [0, 1e6]."""
    t = _finite(text.strip(), what)
    if not 0.0 <= t <= MAX_TIME_S:
        raise ValueError(f"{what}: time {t:g} s is outside [0, {MAX_TIME_S:g}] s")
    return t


def parse_rate(text: str, what: str = "P") -> float:
    """A probability in [0, 1]."""
    p = _finite(text.strip(), what)
    if not 0.0 <= p <= 1.0:
        raise ValueError(f"{what}: {p:g} is outside [0, 1]")
    return p


def _split2(text: str, what: str, form: str) -> tuple[str, str]:
    parts = text.split(":")
    if len(parts) != 2 or not parts[0].strip() or not parts[1].strip():
        raise ValueError(f"{what}: {text!r} is not of the form {form}")
    return parts[0], parts[1]


def parse_time_count(text: str, what: str = "--garbage-burst") -> tuple[float, int]:
    """'T:N' -> (T seconds, N bytes), N in 1..65536."""
    a, b = _split2(text, what, "T:N (seconds:bytes)")
    t = parse_time(a, what)
    try:
        n = int(b)
    except ValueError:
        raise ValueError(f"{what}: byte count {b!r} is not an integer") from None
    if not 1 <= n <= MAX_GARBAGE_BYTES:
        raise ValueError(f"{what}: byte count {n} is outside [1, {MAX_GARBAGE_BYTES}]")
    return t, n


def parse_time_duration(text: str, what: str = "--stall") -> tuple[float, float]:
    """'T:D' -> (T, D) seconds, D in (0, 1e6]."""
    a, b = _split2(text, what, "T:D (seconds:seconds)")
    t = parse_time(a, what)
    d = _finite(b, what)
    if not 0.0 < d <= MAX_TIME_S:
        raise ValueError(f"{what}: duration {d:g} s is outside (0, {MAX_TIME_S:g}] s")
    return t, d


def parse_time_fraction(text: str, what: str = "--battery-drop") -> tuple[float, float]:
    """'T:F' -> (T seconds, F in (0, 1]): the pack's voltage from T on is F times what it was."""
    a, b = _split2(text, what, "T:F (seconds:fraction)")
    t = parse_time(a, what)
    fr = _finite(b, what)
    if not 0.0 < fr <= 1.0:
        raise ValueError(f"{what}: fraction {fr:g} is outside (0, 1]")
    return t, fr


def parse_servo_time(text: str, what: str = "--stuck-servo") -> tuple[int, float]:
    """'I:T' -> (servo 1..4, T seconds)."""
    a, b = _split2(text, what, "I:T (servo 1-4:seconds)")
    try:
        i = int(a)
    except ValueError:
        raise ValueError(f"{what}: servo {a!r} is not an integer") from None
    if not 1 <= i <= 4:
        raise ValueError(f"{what}: servo {i} is outside [1, 4]")
    return i, parse_time(b, what)


@dataclass(frozen=True)
class FaultPlan:
    """Faults to inject; times in emulated seconds from the emulator's start."""

    corrupt_rate: float = 0.0
    drop_rate: float = 0.0
    garbage_bursts: tuple[tuple[float, int], ...] = ()
    stalls: tuple[tuple[float, float], ...] = ()
    imu_resets: tuple[float, ...] = ()
    mocap_dropouts: tuple[tuple[float, float], ...] = ()
    stuck_servos: tuple[tuple[int, float], ...] = ()
    rc_kills: tuple[tuple[float, float], ...] = ()
    battery_drops: tuple[tuple[float, float], ...] = ()

    def __post_init__(self) -> None:
        for name in ("corrupt_rate", "drop_rate"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and 0.0 <= v <= 1.0):
                raise ValueError(f"FaultPlan.{name} = {v!r} must be in [0, 1]")
        # normalise to sorted tuples (the injector walks them in time order)
        for t, n in self.garbage_bursts:
            if not (0.0 <= t <= MAX_TIME_S and 1 <= n <= MAX_GARBAGE_BYTES):
                raise ValueError(f"FaultPlan.garbage_bursts: ({t}, {n}) out of range")
        for t, fr in self.battery_drops:
            if not (0.0 <= t <= MAX_TIME_S and 0.0 < fr <= 1.0):
                raise ValueError(f"FaultPlan.battery_drops: ({t}, {fr}) out of range")
        for name in ("stalls", "mocap_dropouts", "rc_kills"):
            for t, d in getattr(self, name):
                if not (0.0 <= t <= MAX_TIME_S and 0.0 < d <= MAX_TIME_S):
                    raise ValueError(f"FaultPlan.{name}: ({t}, {d}) out of range")
        for t in self.imu_resets:
            if not 0.0 <= t <= MAX_TIME_S:
                raise ValueError(f"FaultPlan.imu_resets: {t} out of range")
        for i, t in self.stuck_servos:
            if not (1 <= i <= 4 and 0.0 <= t <= MAX_TIME_S):
                raise ValueError(f"FaultPlan.stuck_servos: ({i}, {t}) out of range")
        for name in ("garbage_bursts", "stalls", "mocap_dropouts", "rc_kills", "battery_drops"):
            object.__setattr__(self, name, tuple(sorted(
                tuple(x) for x in getattr(self, name))))
        object.__setattr__(self, "stuck_servos", tuple(sorted(
            (tuple(x) for x in self.stuck_servos), key=lambda x: (x[1], x[0]))))
        object.__setattr__(self, "imu_resets", tuple(sorted(float(t) for t in self.imu_resets)))

    @property
    def any(self) -> bool:
        return bool(self.corrupt_rate or self.drop_rate or self.garbage_bursts or self.stalls
                    or self.imu_resets or self.mocap_dropouts or self.stuck_servos
                    or self.rc_kills or self.battery_drops)

    def as_dict(self) -> dict:
        return {"corrupt_rate": self.corrupt_rate, "drop_rate": self.drop_rate,
                "garbage_bursts": [list(x) for x in self.garbage_bursts],
                "stalls": [list(x) for x in self.stalls],
                "imu_resets": list(self.imu_resets),
                "mocap_dropouts": [list(x) for x in self.mocap_dropouts],
                "stuck_servos": [list(x) for x in self.stuck_servos],
                "rc_kills": [list(x) for x in self.rc_kills],
                "battery_drops": [list(x) for x in self.battery_drops]}


@dataclass
class FaultCounters:
    """What was injected (all only increase)."""

    imu_bytes_corrupted: int = 0       # IMU board -> host
    imu_frames_corrupted: int = 0      # frames written with at least one flipped bit
    uc_tx_bytes_corrupted: int = 0     # uC board -> host (UC_STATUS)
    uc_tx_frames_corrupted: int = 0
    uc_rx_bytes_corrupted: int = 0     # host -> uC board, before the board's decoder
    imu_frames_dropped: int = 0        # drop_rate
    imu_frames_stalled: int = 0        # emitted by the board during a stall, not sent
    garbage_bursts: int = 0
    garbage_bytes: int = 0
    imu_resets: int = 0
    imu_frames_missed_in_reset: int = 0  # board hung or booting: not emitted at all
    mocap_samples_suppressed: int = 0
    servos_stuck: list = field(default_factory=list)  # servo numbers 1..4, in order stuck
    rc_kill_ticks: int = 0             # emulator steps with the kill input asserted
    battery_drops: int = 0

    def as_dict(self) -> dict:
        return dict(vars(self), servos_stuck=list(self.servos_stuck))


class FaultInjector:
    """Applies a FaultPlan; called from the emulator's tick with emulated time t_s."""

    def __init__(self, plan: FaultPlan, rng: np.random.Generator):
        self.plan = plan
        self.rng = rng
        self.counters = FaultCounters()
        self._garbage_i = 0
        self._reset_i = 0
        self._stuck_i = 0

    # -- byte and frame faults -----------------------------------------------------------
    def corrupt(self, data: bytes) -> tuple[bytes, int]:
        """data with per-byte single-bit flips at corrupt_rate; (bytes, bytes flipped)."""
        p = self.plan.corrupt_rate
        if p <= 0.0 or not data:
            return data, 0
        n = len(data)
        k = int(self.rng.binomial(n, p))
        if k == 0:
            return data, 0
        buf = bytearray(data)
        # positions may repeat: a byte hit twice is one corrupted byte (or, rarely, restored)
        pos = self.rng.integers(0, n, k).tolist()
        bits = self.rng.integers(0, 8, k).tolist()
        for i, b in zip(pos, bits, strict=True):
            buf[i] ^= 1 << b
        return bytes(buf), len(set(pos))

    def imu_frame(self, frame: bytes, t_s: float) -> bytes | None:
        """The IMU frame as it reaches the host: None if lost (stall or drop)."""
        c = self.counters
        if self.plan.stalls and self.in_window(self.plan.stalls, t_s):
            c.imu_frames_stalled += 1
            return None
        if self.plan.drop_rate > 0.0 and self.rng.random() < self.plan.drop_rate:
            c.imu_frames_dropped += 1
            return None
        out, k = self.corrupt(frame)
        if k:
            c.imu_bytes_corrupted += k
            c.imu_frames_corrupted += 1
        return out

    def uc_tx_frame(self, frame: bytes) -> bytes:
        out, k = self.corrupt(frame)
        if k:
            self.counters.uc_tx_bytes_corrupted += k
            self.counters.uc_tx_frames_corrupted += 1
        return out

    def uc_rx_bytes(self, data: bytes) -> bytes:
        out, k = self.corrupt(data)
        self.counters.uc_rx_bytes_corrupted += k
        return out

    # -- scheduled events ----------------------------------------------------------------
    def garbage_due(self, t_s: float) -> bytes:
        """Random bytes of every burst whose time has come (b"" if none)."""
        bursts = self.plan.garbage_bursts
        out = b""
        while self._garbage_i < len(bursts) and bursts[self._garbage_i][0] <= t_s:
            n = bursts[self._garbage_i][1]
            out += self.rng.bytes(n)
            self._garbage_i += 1
            self.counters.garbage_bursts += 1
            self.counters.garbage_bytes += n
        return out

    def imu_reset_due(self, t_s: float) -> bool:
        """True once for each reset time reached (several at once count once each)."""
        resets = self.plan.imu_resets
        due = False
        while self._reset_i < len(resets) and resets[self._reset_i] <= t_s:
            self._reset_i += 1
            self.counters.imu_resets += 1
            due = True
        return due

    def servos_sticking(self, t_s: float) -> list[int]:
        """Servo numbers (1..4) that get stuck now."""
        stuck = self.plan.stuck_servos
        out = []
        while self._stuck_i < len(stuck) and stuck[self._stuck_i][1] <= t_s:
            i = stuck[self._stuck_i][0]
            self._stuck_i += 1
            if i not in self.counters.servos_stuck:
                self.counters.servos_stuck.append(i)
                out.append(i)
        return out

    def rc_kill(self, t_s: float) -> bool:
        """The RC kill input is asserted at t_s."""
        if self.plan.rc_kills and self.in_window(self.plan.rc_kills, t_s):
            self.counters.rc_kill_ticks += 1
            return True
        return False

    def battery_factor(self, t_s: float) -> float:
        """The pack voltage's cap (a fraction of V0) from the drops that have happened by
        t_s: the lowest of them (they do not compound)."""
        k = 1.0
        n = 0
        for t0, fr in self.plan.battery_drops:
            if t0 <= t_s:
                k = min(k, fr)
                n += 1
        self.counters.battery_drops = max(self.counters.battery_drops, n)
        return k

    def mocap_suppressed(self, t_s: float) -> bool:
        if self.plan.mocap_dropouts and self.in_window(self.plan.mocap_dropouts, t_s):
            self.counters.mocap_samples_suppressed += 1
            return True
        return False

    @staticmethod
    def in_window(windows: tuple[tuple[float, float], ...], t_s: float) -> bool:
        for t0, d in windows:
            if t0 <= t_s < t0 + d:
                return True
        return False
