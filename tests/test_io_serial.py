"""SerialLink over real pseudo-terminals: round trip, bounded output, unplug and replug."""

import asyncio
import os
import time

import pytest

from holofc.io.serial_link import SerialLink

pytestmark = pytest.mark.integration


class Pty:
    """A pty pair whose slave is reached through a symlink, like the emulated boards'."""

    def __init__(self, link_path):
        self.master, slave = os.openpty()
        self.slave_path = os.ttyname(slave)
        os.close(slave)  # only the link holds the slave open
        os.set_blocking(self.master, False)
        tmp = f"{link_path}.tmp"
        os.symlink(self.slave_path, tmp)
        os.replace(tmp, link_path)  # atomic re-point, as a replugged udev symlink

    def read_all(self):
        out = bytearray()
        while True:
            try:
                chunk = os.read(self.master, 65536)
            except (BlockingIOError, OSError):
                return bytes(out)
            if not chunk:
                return bytes(out)
            out += chunk

    def close(self):
        if self.master >= 0:
            os.close(self.master)
            self.master = -1


async def _until(pred, timeout_s=3.0):
    t_end = time.monotonic() + timeout_s
    while not pred():
        if time.monotonic() > t_end:
            raise AssertionError("condition not reached in time")
        await asyncio.sleep(0.005)


class Recorder:
    def __init__(self):
        self.data = bytearray()
        self.times = []
        self.states = []

    def on_bytes(self, data, t_ns):
        self.data += data
        self.times.append(t_ns)

    def on_state(self, up, reason):
        self.states.append((up, reason))


def test_round_trip_both_directions(tmp_path):
    link_path = str(tmp_path / "imu")
    pty = Pty(link_path)
    rec = Recorder()

    async def main():
        link = SerialLink(link_path, rec.on_bytes, on_state=rec.on_state, baudrate=500000)
        assert link.start()
        payload = bytes(range(256)) * 4  # every byte value, raw termios must not touch them
        os.write(pty.master, payload)
        await _until(lambda: len(rec.data) >= len(payload))
        assert bytes(rec.data) == payload
        assert all(t > 0 for t in rec.times)
        frame = b"\x00\x7e\x0d\x0a\x11\x13\xff frame"  # CR, LF, XON, XOFF pass unchanged
        assert link.write(frame)
        got = bytearray()

        def have():
            got.extend(pty.read_all())
            return len(got) >= len(frame)
        await _until(have)
        assert bytes(got) == frame
        assert link.bytes_in == len(payload) and link.bytes_out == len(frame)
        link.close()
        assert not link.is_up

    try:
        asyncio.run(main())
    finally:
        pty.close()
    assert rec.states[0][0] is True


def test_output_is_bounded_and_drops_whole_frames(tmp_path):
    link_path = str(tmp_path / "uc")
    pty = Pty(link_path)
    rec = Recorder()
    frames = [b"<%06d>" % i for i in range(40000)]  # 320 kB: more than the kernel buffers

    async def main():
        link = SerialLink(link_path, rec.on_bytes, max_out_bytes=256)
        link.start()
        worst_s = 0.0
        accepted = []
        for f in frames:  # nobody reads the master: the kernel buffer fills up
            t0 = time.perf_counter()
            if link.write(f):
                accepted.append(f)
            worst_s = max(worst_s, time.perf_counter() - t0)
            assert link.out_pending <= 256 + len(f)
        assert link.write_drops > 0
        # never blocked on a full device: the fd is non-blocking (a blocking write would
        # hang here, not return late); the slowest write is printed, not judged
        assert not os.get_blocking(link._fd)
        print(f"\nslowest write to the full device: {worst_s * 1e3:.2f} ms")
        got = bytearray()

        def drained():
            got.extend(pty.read_all())
            return link.out_pending == 0 and len(got) == link.bytes_out
        await _until(drained)
        link.close()
        return accepted, bytes(got)

    try:
        accepted, got = asyncio.run(main())
    finally:
        pty.close()
    # What arrived is exactly the accepted frames, in order, none cut.
    assert got == b"".join(accepted)
    assert len(accepted) < len(frames)


def test_unplug_is_detected_and_replug_at_same_path_reopens(tmp_path):
    link_path = str(tmp_path / "imu")
    pty = Pty(link_path)
    rec = Recorder()

    async def main():
        nonlocal pty
        link = SerialLink(link_path, rec.on_bytes, on_state=rec.on_state, reopen_period_s=0.05)
        link.start()
        os.write(pty.master, b"before")
        await _until(lambda: bytes(rec.data) == b"before")

        pty.close()  # unplug: the slave hangs up
        await _until(lambda: not link.is_up)
        assert link.disconnects == 1
        assert rec.states[-1][0] is False
        assert not link.write(b"lost")  # counted, not raised
        assert link.writes_while_down == 1
        await asyncio.sleep(0.2)  # a few failed attempts on the stale path
        assert link.reopen_attempts >= 2
        assert not link.is_up

        pty = Pty(link_path)  # replug: a new device behind the same symlink
        await _until(lambda: link.is_up)
        assert rec.states[-1][0] is True
        os.write(pty.master, b"after")
        await _until(lambda: bytes(rec.data) == b"beforeafter")
        assert link.write(b"ok")
        got = bytearray()

        def have():
            got.extend(pty.read_all())
            return got == b"ok"
        await _until(have)
        link.close()
        n = link.reopen_attempts
        await asyncio.sleep(0.15)
        assert link.reopen_attempts == n  # closed for good: no more attempts

    try:
        asyncio.run(main())
    finally:
        pty.close()
    assert [s for s, _ in rec.states] == [True, False, True]


def test_missing_device_at_start_is_retried(tmp_path):
    link_path = str(tmp_path / "later")
    rec = Recorder()

    async def main():
        link = SerialLink(link_path, rec.on_bytes, on_state=rec.on_state, reopen_period_s=0.05)
        assert not link.start()
        assert "open" in link.last_error
        await asyncio.sleep(0.12)
        pty = Pty(link_path)
        try:
            await _until(lambda: link.is_up)
            os.write(pty.master, b"hi")
            await _until(lambda: bytes(rec.data) == b"hi")
        finally:
            link.close()
            pty.close()
        assert link.reopen_attempts >= 2

    asyncio.run(main())
