"""One serial port in the asyncio loop: non-blocking bytes in and out, survives unplugging.

pyserial opens and configures the port (raw termios, baud rate, exclusive
lock); the data path then uses os.read / os.write on its fd directly, because
pyserial's write() with write_timeout=0 retries EAGAIN in a busy loop, and its
read() adds a select() per call. The loop wakes us through add_reader on the
fd; every read takes what the kernel has and hands it to on_bytes(data, t_ns)
(t_ns: time.monotonic_ns() at wake-up, or the given clock's), which should be a pure decoder's feed.

Writes never block: what the kernel does not take goes into a bounded output
buffer drained by add_writer; a frame that does not fit is dropped whole (a
partial frame would corrupt the stream) and counted.

A device that goes away (EIO, EOF, a closed pty master, USB unplugged) is
closed and counted, on_state(False, reason) is called, and the path is
re-opened every reopen_period_s by non-blocking attempts scheduled on the loop;
on success on_state(True, reason). The path may be a symlink (udev's
/dev/holofc-imu, the emulators' /tmp/holofc/imu): it is resolved at every
attempt, so a re-pointed link is followed.
"""

from __future__ import annotations

import asyncio
import os
import time
from collections.abc import Callable

import serial

BytesCallback = Callable[[bytes, int], None]
StateCallback = Callable[[bool, str], None]


class SerialLink:
    def __init__(self, path: str, on_bytes: BytesCallback, *,
                 baudrate: int = 250000,
                 on_state: StateCallback | None = None,
                 loop: asyncio.AbstractEventLoop | None = None,
                 max_out_bytes: int = 1024,
                 reopen_period_s: float = 0.2,
                 read_chunk_bytes: int = 4096,
                 exclusive: bool = True,
                 low_latency: bool = True,
                 name: str | None = None,
                 clock: Callable[[], int] = time.monotonic_ns):
        self.path = path
        self.name = name or os.path.basename(path)
        self.baudrate = baudrate
        self._on_bytes = on_bytes
        self._on_state = on_state
        self._clock = clock
        self._loop = loop
        self.max_out_bytes = max_out_bytes
        self.reopen_period_s = reopen_period_s
        self._read_chunk = read_chunk_bytes
        self._exclusive = exclusive
        self._low_latency = low_latency
        self._ser: serial.Serial | None = None
        self._fd = -1
        self._out = bytearray()
        self._writer_armed = False
        self._reopen_handle: asyncio.TimerHandle | None = None
        self._closed = True
        # Counters (monotonic over the link's life, for telemetry).
        self.bytes_in = 0
        self.bytes_out = 0
        self.reads = 0
        self.write_drops = 0       # frames dropped: output buffer full
        self.writes_while_down = 0  # frames dropped: no device
        self.reopen_attempts = 0
        self.disconnects = 0
        self.last_error = ""
        self.last_rx_ns = 0
        self.low_latency_set = False

    # -- state -------------------------------------------------------------------

    @property
    def is_up(self) -> bool:
        return self._fd >= 0

    @property
    def out_pending(self) -> int:
        return len(self._out)

    def counters(self) -> dict[str, int]:
        return {
            "bytes_in": self.bytes_in, "bytes_out": self.bytes_out,
            "write_drops": self.write_drops, "writes_while_down": self.writes_while_down,
            "reopen_attempts": self.reopen_attempts, "disconnects": self.disconnects,
            "out_pending": len(self._out),
        }

    def start(self) -> bool:
        """First open attempt; on failure retries are scheduled. Returns is_up."""
        if self._loop is None:
            self._loop = asyncio.get_running_loop()
        self._closed = False
        self._try_open(first=True)
        return self.is_up

    def close(self) -> None:
        """Close for good (no more reopen attempts)."""
        self._closed = True
        if self._reopen_handle is not None:
            self._reopen_handle.cancel()
            self._reopen_handle = None
        self._teardown()

    async def __aenter__(self) -> SerialLink:
        self.start()
        return self

    async def __aexit__(self, *exc) -> None:
        self.close()

    # -- output ------------------------------------------------------------------

    def write(self, frame: bytes) -> bool:
        """Queue one frame; never blocks. False if dropped (counted)."""
        if self._fd < 0:
            self.writes_while_down += 1
            return False
        if self._out:
            # Keep byte order: queue behind what is pending, or drop whole.
            if len(self._out) + len(frame) > self.max_out_bytes:
                self.write_drops += 1
                return False
            self._out += frame
            return True
        try:
            n = os.write(self._fd, frame)
        except BlockingIOError:
            n = 0
        except OSError as e:
            self._lost(f"write: {e.strerror or e}")
            return False
        self.bytes_out += n
        if n < len(frame):
            rest = len(frame) - n
            if n == 0 and rest > self.max_out_bytes:
                self.write_drops += 1
                return False
            # A started frame is always finished, even past max_out_bytes.
            self._out += memoryview(frame)[n:]
            self._arm_writer()
        return True

    def _arm_writer(self) -> None:
        if not self._writer_armed:
            assert self._loop is not None   # set by start()
            self._loop.add_writer(self._fd, self._on_writable)
            self._writer_armed = True

    def _on_writable(self) -> None:
        try:
            n = os.write(self._fd, self._out)
        except BlockingIOError:
            return
        except OSError as e:
            self._lost(f"write: {e.strerror or e}")
            return
        self.bytes_out += n
        del self._out[:n]
        if not self._out:
            assert self._loop is not None   # set by start()
            self._loop.remove_writer(self._fd)
            self._writer_armed = False

    # -- input -------------------------------------------------------------------

    def _on_readable(self) -> None:
        t_ns = self._clock()
        while self._fd >= 0:
            try:
                data = os.read(self._fd, self._read_chunk)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as e:
                self._lost(f"read: {e.strerror or e}")
                return
            if not data:
                # Readable with nothing to read: hang-up (USB gone, pty master closed).
                self._lost("read: end of file (device gone)")
                return
            self.reads += 1
            self.bytes_in += len(data)
            self.last_rx_ns = t_ns
            self._on_bytes(data, t_ns)
            if len(data) < self._read_chunk:
                return  # drained: a short read means the kernel buffer is empty

    # -- open / lose / reopen ----------------------------------------------------

    def _try_open(self, first: bool = False) -> None:
        self._reopen_handle = None
        if self._closed or self._fd >= 0:
            return
        if not first:
            self.reopen_attempts += 1
        ser = serial.Serial(baudrate=self.baudrate, timeout=0, write_timeout=0,
                            exclusive=self._exclusive)
        ser.port = self.path
        try:
            ser.open()  # O_NONBLOCK open + termios set-up: no wait
        except (serial.SerialException, OSError, ValueError) as e:
            self.last_error = f"open {self.path}: {e}"
            self._schedule_reopen()
            return
        self.low_latency_set = False
        if self._low_latency:
            try:
                ser.set_low_latency_mode(True)  # FTDI: latency_timer 16 ms -> 1 ms
                self.low_latency_set = True
            except (OSError, ValueError, AttributeError, NotImplementedError):
                pass  # ptys and many drivers do not support it
        self._ser = ser
        self._fd = ser.fileno()
        self._out.clear()
        self._writer_armed = False
        assert self._loop is not None   # set by start()
        self._loop.add_reader(self._fd, self._on_readable)
        self.last_error = ""
        if self._on_state is not None:
            self._on_state(True, f"opened {self.path}")

    def _schedule_reopen(self) -> None:
        if not self._closed and self._reopen_handle is None:
            assert self._loop is not None   # set by start()
            self._reopen_handle = self._loop.call_later(self.reopen_period_s, self._try_open)

    def _teardown(self) -> None:
        fd, self._fd = self._fd, -1
        if fd >= 0 and self._loop is not None and not self._loop.is_closed():
            self._loop.remove_reader(fd)
            if self._writer_armed:
                self._loop.remove_writer(fd)
        self._writer_armed = False
        self._out.clear()
        ser, self._ser = self._ser, None
        if ser is not None:
            try:
                ser.close()
            except (OSError, serial.SerialException):
                pass  # closing a vanished device may fail; the fd is gone either way

    def _lost(self, reason: str) -> None:
        if self._fd < 0:
            return
        self.disconnects += 1
        self.last_error = reason
        self._teardown()
        if self._on_state is not None:
            self._on_state(False, reason)
        self._schedule_reopen()

