"""The host's side of FirmwareBoards for tests and measurements: a few lines of the daemon.

``HostRig`` steps the co-simulation 2 ms at a time (the daemon's tick), encodes the
frames it is given for the uC board (one SEQ counter, as UcLink), decodes what both
boards send, and keeps everything with its simulated time: UC_STATUS, IMU frames,
BL-Ctrl setpoints, resets, and when each SPIN_CMD was complete at the board (the
host's bytes go out back to back, 10 bit times of 250000 baud each).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from holofc.protocol import Arm, Encoder, FrameDecoder, Link, SpinCmd, UcState
from holofc.sim.world.fw_boards import HOST_BAUD, FirmwareBoards

__all__ = ["HostRig", "MS", "TICK_NS", "BYTE_NS"]

MS = 1_000_000
TICK_NS = 2 * MS
BYTE_NS = 10 * 1_000_000_000 // HOST_BAUD  # 40 us


def _frames(dec: FrameDecoder, data: bytes, times: list[int]):
    """(frame, time of its last byte) for every frame completed by `data`."""
    out = []
    for b, t in zip(data, times, strict=True):
        out += [(f, t) for f in dec.feed(bytes((b,)))]
    return out


@dataclass
class HostRig:
    fw: FirmwareBoards
    enc: Encoder = field(default_factory=lambda: Encoder(Link.HOST_TO_UC))
    uc_dec: FrameDecoder = field(default_factory=FrameDecoder)
    imu_dec: FrameDecoder = field(default_factory=FrameDecoder)
    statuses: list = field(default_factory=list)    # (t_ns, UcStatus)
    imu_frames: list = field(default_factory=list)  # (t_ns, Frame)
    setpoints: list = field(default_factory=list)   # (t_ns, motor, code)
    resets: list = field(default_factory=list)      # (t_ns, board, mcusr)
    pending: list = field(default_factory=list)     # (bytes, a valid SPIN_CMD?)
    spin_in_ns: list = field(default_factory=list)  # last byte of each valid SPIN_CMD in
    line_free_ns: int = 0

    @property
    def t_ns(self) -> int:
        return self.fw.now_ns

    def send(self, *msgs) -> None:
        """Frames for the uC board, on the wire at the next step."""
        for m in msgs:
            self.pending.append((self.enc.encode(m), isinstance(m, SpinCmd)))

    def send_raw(self, data: bytes) -> None:
        self.pending.append((data, False))

    def run(self, ms: float, spin=None, every_ms: float = 4.0) -> None:
        """Advance `ms`; with `spin`, a SPIN_CMD every `every_ms` (250 Hz)."""
        end = self.t_ns + round(ms * MS)
        next_spin = self.t_ns
        while self.t_ns < end:
            if spin is not None and self.t_ns >= next_spin:
                self.send(SpinCmd(spin))
                next_spin += round(every_ms * MS)
            self.step(min(TICK_NS, end - self.t_ns))

    def step(self, dt_ns: int = TICK_NS) -> None:
        for chunk, spin in self.pending:  # when each SPIN_CMD is complete at the board
            self.line_free_ns = max(self.line_free_ns, self.t_ns) + BYTE_NS * len(chunk)
            if spin:
                self.spin_in_ns.append(self.line_free_ns)
        data = b"".join(chunk for chunk, _ in self.pending)
        self.pending = []
        s = self.fw.advance(self.t_ns + dt_ns, data)
        self.setpoints += s.setpoints
        self.resets += s.resets
        self.statuses += [(t, f.msg) for f, t in _frames(self.uc_dec, s.uc_bytes, s.uc_times_ns)]
        self.imu_frames += [(t, f) for f, t in _frames(self.imu_dec, s.imu_bytes,
                                                        s.imu_times_ns)]

    def wait_state(self, state: UcState, within_ms: float = 50.0):
        """Step until a UC_STATUS reports `state`; its (t_ns, UcStatus)."""
        start = len(self.statuses)
        end = self.t_ns + round(within_ms * MS)
        while self.t_ns < end:
            self.step()
            for t, st in self.statuses[start:]:
                if st.state == state:
                    return t, st
        raise AssertionError(f"no UC_STATUS with state {state!r} within {within_ms} ms")

    def arm(self) -> int:
        self.send(Arm())
        return self.wait_state(UcState.ARMED)[0]

    def motors_at(self, t_ns: int) -> tuple[int, ...]:
        """The setpoints the BL-Ctrls had at t_ns."""
        m = [0, 0, 0, 0]
        for t, i, code in self.setpoints:
            if t <= t_ns:
                m[i] = code
        return tuple(m)

    def first_all_zero_after(self, t_ns: int) -> int:
        """When every BL-Ctrl had got 0 after t_ns."""
        m = list(self.motors_at(t_ns))
        for t, i, code in self.setpoints:
            if t > t_ns:
                m[i] = code
                if m == [0, 0, 0, 0]:
                    return t
        raise AssertionError("the motors never all got 0")

    def stop_delay_ms(self, t_last_ns: int) -> float:
        """Motors all at 0 this long after t_last_ns (the last valid SPIN_CMD in); checks
        that the STOPPED_TIMEOUT status followed at once."""
        zero_ns = self.first_all_zero_after(t_last_ns)
        stopped = [(t, st) for t, st in self.statuses
                   if t > t_last_ns and st.state == UcState.STOPPED_TIMEOUT]
        assert stopped and 0 < stopped[0][0] - zero_ns < 3 * MS, stopped[:1]
        return (zero_ns - t_last_ns) / MS
