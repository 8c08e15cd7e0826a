"""The transport between the world and the core: each path's latency (base + seeded
jitter, FIFO), the serial reads, the pose stream's faults, the links' losses."""

from __future__ import annotations

import math
from collections import deque

from holofc.protocol import mocap
from holofc.sim.lockstep.config import CoreFaults, Transport

_UART_NS_PER_BYTE = 40_000   # 250000 baud 8N1: 10 bits per byte
_FOREIGN_SEQ = 0x4000_0000   # an injected pose's seq: another sender's numbering


class LinkPath:
    """One direction of one link: FIFO items with arrival times (ns)."""

    __slots__ = ("q", "last", "base", "jitter", "uart", "rng", "_draws", "_k")

    def __init__(self, base: int, jitter: int, uart: bool, rng):
        self.q: deque = deque()
        self.last = 0
        self.base, self.jitter, self.uart, self.rng = base, jitter, uart, rng
        self._draws: list = []   # jitter drawn 4096 at a time (a numpy call costs ~3 us)
        self._k = 0

    def send(self, t_ns: int, data) -> None:
        lat = self.base
        if self.jitter:
            if self._k == len(self._draws):
                self._draws = self.rng.integers(0, self.jitter, 4096).tolist()
                self._k = 0
            lat += self._draws[self._k]
            self._k += 1
        if self.uart:
            lat += len(data) * _UART_NS_PER_BYTE
        t_arr = t_ns + lat
        if t_arr < self.last:    # FIFO: not before the item ahead of it
            t_arr = self.last
        self.last = t_arr
        self.q.append((t_arr, data))

    def take(self, t_ns: int, into: list, stamp_ns: int | None = None) -> None:
        """Items arrived by t_ns into `into`; stamp_ns: read late, all stamped then."""
        q = self.q
        while q and q[0][0] <= t_ns:
            t_arr, data = q.popleft()
            into.append((t_arr if stamp_ns is None else stamp_ns, data))


def join_reads(items: list) -> list:
    """Serial reads stamped alike are one read (the kernel hands over all it has)."""
    if len(items) < 2:
        return items
    out = [items[0]]
    for t, d in items[1:]:
        if t == out[-1][0]:
            out[-1] = (t, out[-1][1] + d)
        else:
            out.append((t, d))
    return out


class MocapFaults:
    """The pose stream's faults (CoreFaults.mocap) between the world and the core."""

    def __init__(self, specs: tuple):
        self.specs = sorted(specs, key=lambda s: s[1])
        self.clock_step_ns = 0
        self._held: bytes | None = None   # a "reorder" pose, sent after the next one
        self.injected = 0

    def apply(self, t_s: float, payload: bytes, t_cap_ns: int) -> list[tuple[int, bytes]]:
        """[(send time offset ns, payload)] for one grid pose at t_s."""
        out = [(0, payload)]
        if self.clock_step_ns:
            out = [(0, _restamp(payload, self.clock_step_ns))]
        for kind, t0, a, b in self.specs:
            if kind in _VALUE_FAULTS:
                if t0 <= t_s < t0 + b:
                    out = self._value_fault(kind, a, out, t0)
                continue
            if kind == "offset":
                if t0 <= t_s < t0 + b:
                    out = [(0, _displace(p, a)) for _, p in out]
                continue
            if kind == "lag":
                if t0 <= t_s < t0 + b:
                    out = [(dt + int(a * 1e9), p) for dt, p in out]
                continue
            if kind == "clock_step":
                if t_s >= t0 and not self.clock_step_ns and not getattr(self, "_stepped", 0):
                    self.clock_step_ns = int(a * 1e9)
                    self._stepped = 1
                    self.injected += 1
                    out = [(0, _restamp(payload, self.clock_step_ns))]
                continue
            if not (t0 <= t_s < t0 + 0.005 - 1e-12):   # a one-off fault: the pose at t0
                continue
            self.injected += 1
            p = out[-1][1]
            if kind == "glitch":
                out[-1] = (0, _displace(p, a))
            elif kind == "glitch_off_grid":
                dt = int((b or 2.5e-3) * 1e9)   # b: its capture time after the grid pose
                out.append((dt, _displace(_restamp(p, dt), a, seq_add=_FOREIGN_SEQ)))
            elif kind == "future":
                out.append((100_000, _restamp(p, int(a * 1e9), valid=False, seq_add=_FOREIGN_SEQ)))
            elif kind == "past":
                out.append((100_000, _restamp(p, -int(a * 1e9), seq_add=_FOREIGN_SEQ)))
            elif kind == "duplicate":
                out.append((50_000, p))
            elif kind == "reorder":
                self._held = p          # sent after the next one
                out = []
        if self._held is not None and out and out[0][1] is not self._held:
            out.append((10_000, self._held))
            self._held = None
        return out


    def _value_fault(self, kind: str, a: float, out: list, t0: float) -> list:
        """Issue 21's value-level faults: poses well formed, fresh and wrong."""
        if kind == "second_source":
            _, p = out[-1]
            return [*out, (2_500_000, _displace(_restamp(p, 2_500_000), a,
                                                seq_add=_FOREIGN_SEQ))]
        res = []
        for dt, p in out:
            m = mocap.decode(p)
            pos, q = m.p_W, m.q_WB
            if kind == "zeros":
                pos, q = (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0)
            elif kind == "frozen":
                held = getattr(self, "_frozen", None)
                if held is None or held[0] != t0:
                    self._frozen = held = (t0, pos, q)
                pos, q = held[1], held[2]
            elif kind == "yaw":   # q_WB <- q_z(a) q_WB: the world yaw a off
                q = _qmul((math.cos(a / 2), 0.0, 0.0, math.sin(a / 2)), q)
            elif kind == "flip":  # q_WB <- q_WB q_x(a): about the body's x
                q = _qmul(q, (math.cos(a / 2), math.sin(a / 2), 0.0, 0.0))
            elif kind == "volume":
                pos = (pos[0] + a, pos[1], pos[2])
            elif kind == "absurd":
                pos = (a, -a, a)
            res.append((dt, mocap.encode(m.seq, m.t_ns, pos, q, m.valid)))
        self.injected += 1
        return res


_VALUE_FAULTS = frozenset({"zeros", "frozen", "yaw", "flip", "volume", "absurd",
                           "second_source"})


def _qmul(a, b) -> tuple:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz, aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx, aw * bz + ax * by - ay * bx + az * bw)


def _restamp(payload: bytes, dt_ns: int, valid: bool | None = None, seq_add: int = 0) -> bytes:
    p = mocap.decode(payload)
    return mocap.encode((p.seq + seq_add) & 0xFFFFFFFF, p.t_ns + dt_ns, p.p_W, p.q_WB,
                        p.valid if valid is None else valid)


def _displace(payload: bytes, dx_m: float, seq_add: int = 0) -> bytes:
    p = mocap.decode(payload)
    return mocap.encode((p.seq + seq_add) & 0xFFFFFFFF, p.t_ns,
                        (p.p_W[0] + dx_m, p.p_W[1], p.p_W[2]), p.q_WB, p.valid)


class Links:
    """The paths between the world and the core, as the daemon's links see them: the IMU
    board's bytes, the uC board's both ways and the pose stream (Transport's latencies;
    CoreFaults' link losses, uC blackouts and pose faults on the way).

    board_ns: the python boards' own IMU path (ImuBoard.PATH_NS), added to the IMU path's
    base; mocap_ns, mocap_jitter_ns: the mocap system's own (realism), added to the pose
    path's. All paths draw their jitter from rng, in the order the bytes are sent.
    """

    def __init__(self, tr: Transport, cf: CoreFaults, rng, board_ns: int = 0,
                 mocap_ns: int = 0, mocap_jitter_ns: int = 0):
        self.imu = LinkPath(tr.imu_ns + board_ns, tr.imu_jitter_ns, tr.uart, rng)
        self.uc_down = LinkPath(tr.uc_ns, tr.uc_jitter_ns, tr.uart, rng)    # host -> uC board
        self.uc_up = LinkPath(tr.uc_ns, tr.uc_jitter_ns, tr.uart, rng)      # uC board -> host
        self.mocap = LinkPath(tr.mocap_ns + mocap_ns, tr.mocap_jitter_ns + mocap_jitter_ns,
                              False, rng)
        self.mocap_faults = MocapFaults(cf.mocap)
        self.compute_ns = tr.compute_ns
        # (t_ns, link, up): each loss is a down, then an up d later
        self.link_events = deque(sorted(
            [(int(t * 1e9), link, False) for link, t, d in cf.link_losses]
            + [(int((t + d) * 1e9), link, True) for link, t, d in cf.link_losses],
            key=lambda e: (e[0], e[1])))
        self.down = {"imu": False, "uc": False}
        self.blackouts = [(int(t * 1e9), int((t + d) * 1e9)) for t, d in cf.uc_blackouts]

    # -- the world's side
    def sense(self, t_w: int, imu_b: bytes, pose: bytes | None) -> None:
        """A world step's outputs at t_w: the IMU bytes (unless the link is down), the pose
        through the pose stream's faults."""
        if imu_b and not self.down["imu"]:
            self.imu.send(t_w, imu_b)
        self.pose(t_w, pose)

    def pose(self, t_w: int, pose: bytes | None) -> None:
        if pose is not None:
            for dt_send, p in self.mocap_faults.apply(t_w * 1e-9, pose, t_w):
                self.mocap.send(t_w + dt_send, p)

    def to_host(self, path: LinkPath, link: str, chunks: list) -> None:
        """A timed world's chunks [(t_ns, bytes)] onto a path, each leaving at its time."""
        if not self.down[link]:
            for t_ns, data in chunks:
                path.send(t_ns, data)

    def from_host(self) -> list:
        """Everything the core has sent to the uC board, with its arrival time (a timed
        world puts the bytes on the board's line then)."""
        items = list(self.uc_down.q)
        self.uc_down.q.clear()
        return items

    def to_board(self, t_w: int) -> bytes:
        """The bytes that reached the uC board by t_w, in one piece."""
        rx: list = []
        if self.uc_down.q:
            self.uc_down.take(t_w, rx)
        return rx[0][1] if len(rx) == 1 else b"".join(d for _, d in rx)

    def from_board(self, t_w: int, tx: bytes) -> None:
        if tx and not self.down["uc"]:
            self.uc_up.send(t_w, tx)

    # -- the core's side
    def deliver(self, t_tick: int, late: bool, inp) -> None:
        """Into the core's input (CoreInput) what arrived by t_tick: the links' state
        changes, the serial reads (joined as the kernel hands them over), the poses (the
        shell's bounded queue). late: the tick that ends a stall, all stamped with t_tick."""
        ev = self.link_events
        while ev and ev[0][0] <= t_tick:
            t_ev, link, up = ev.popleft()
            self.down[link] = not up
            inp.links.append((t_tick if late else t_ev, link, up,
                              "reopened" if up else "lost (injected)"))
        stamp = t_tick if late else None   # read late: all stamped then
        if self.imu.q:       # (most ticks find a path empty: no call then)
            self.imu.take(t_tick, inp.imu, stamp)
        if self.uc_up.q:
            self.uc_up.take(t_tick, inp.uc, stamp)
        if self.down["imu"]:
            inp.imu.clear()
        if self.down["uc"]:
            inp.uc.clear()
        if len(inp.imu) > 1:
            inp.imu[:] = join_reads(inp.imu)
        if len(inp.uc) > 1:
            inp.uc[:] = join_reads(inp.uc)
        if self.mocap.q:
            self.mocap.take(t_tick, inp.mocap, stamp)
        if len(inp.mocap) > 16:     # the shell's bounded queue (MocapQueue)
            del inp.mocap[:-16]

    def send_uc(self, t_tick: int, uc_tx: bytes) -> int:
        """The core's uC bytes of the tick at t_tick, written compute_ns later (lost in a
        blackout); the write's result as the shell reports it: 1 written, -1 link down."""
        if self.down["uc"]:
            return -1
        t_send = t_tick + self.compute_ns
        bo = self.blackouts
        if not bo or not any(a <= t_send < b for a, b in bo):
            self.uc_down.send(t_send, uc_tx)
        return 1
