"""One emulated serial endpoint: a pseudo-terminal whose slave is published at a path.

The emulator keeps the master; the daemon opens the slave through the symlink
with pyserial, exactly as it opens /dev/holofc-imu. The slave is put in raw mode
before the link appears (no echo, no line discipline), then the emulator closes
its own slave fd, so that, as on a real UART with the port closed:

- while nobody has the slave open, reading the master gives EIO: that is how
  the emulator knows no reader is attached (counted, not an error), and it then
  discards what the board sends instead of writing it (the kernel would buffer
  ~20 kB and hand it, stale, to the next opener; pyserial flushes on open, a
  plain os.open would not);
- a reader that has the port open but does not read fills the pty buffer
  (~20 kB, ~4 s of IMU traffic); then writes would block: they are non-blocking,
  and whatever the kernel does not take is dropped whole and counted. A frame the
  kernel took in part is finished on the next write (a cut frame would corrupt
  the stream).

Nothing here blocks: the master is O_NONBLOCK and every call returns at once.
"""

from __future__ import annotations

import errno
import os
import tty

__all__ = ["PtyPort", "PortError"]

_READ_CHUNK = 4096
_PTS_PREFIX = "/dev/pts/"


class PortError(RuntimeError):
    """The endpoint cannot be published (path taken by something that is not ours)."""


class PtyPort:
    """Master side of one pty, published as a symlink at link_path."""

    def __init__(self, link_path: str, name: str = ""):
        self.link_path = os.path.abspath(link_path)
        self.name = name or os.path.basename(link_path)
        self.master_fd = -1
        self.slave_path = ""
        self._pending = b""      # rest of a frame the kernel took in part
        self.reader_attached = False
        # counters
        self.bytes_written = 0
        self.bytes_read = 0
        self.writes = 0
        self.write_drops = 0          # chunks dropped: the reader is not reading (buffer full)
        self.writes_no_reader = 0     # chunks written while nobody had the port open (discarded)
        self.write_errors = 0
        self.read_errors = 0
        self.attaches = 0             # times a reader appeared
        self.last_error = ""

    # -- life cycle ------------------------------------------------------------------------
    def open(self) -> None:
        master, slave = os.openpty()
        try:
            tty.setraw(slave)  # raw before anyone can open it: no echo, no canonical mode
            self.slave_path = os.ttyname(slave)
        finally:
            os.close(slave)
        os.set_blocking(master, False)
        self.master_fd = master
        try:
            self._publish()
        except BaseException:
            os.close(master)
            self.master_fd = -1
            raise

    def _publish(self) -> None:
        path = self.link_path
        if os.path.lexists(path):
            if not os.path.islink(path):
                raise PortError(f"{path} exists and is not a symlink: refusing to replace it")
            target = os.readlink(path)
            if os.path.exists(path) and not target.startswith(_PTS_PREFIX):
                raise PortError(f"{path} is a symlink to {target}, not to a pty: "
                                "refusing to replace it")
            # a dangling link or one to a pty: left behind by an emulator that died
        os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
        tmp = f"{path}.tmp{os.getpid()}"
        if os.path.lexists(tmp):
            os.unlink(tmp)
        os.symlink(self.slave_path, tmp)
        os.replace(tmp, path)  # atomic: a reader never sees the path missing or half-made

    def close(self) -> None:
        """Remove the symlink (if it is still ours) and close the master."""
        try:
            if os.path.islink(self.link_path) and os.readlink(self.link_path) == self.slave_path:
                os.unlink(self.link_path)
        except OSError:
            pass  # gone already: nothing to clean up
        if self.master_fd >= 0:
            os.close(self.master_fd)
            self.master_fd = -1

    @property
    def is_open(self) -> bool:
        return self.master_fd >= 0

    # -- data ------------------------------------------------------------------------------
    def read(self) -> bytes:
        """Everything the reader has written since the last call (b"" if nothing)."""
        chunks = []
        while True:
            try:
                data = os.read(self.master_fd, _READ_CHUNK)
            except BlockingIOError:
                self._set_attached(True)
                break
            except OSError as e:
                if e.errno == errno.EIO:  # no slave open: nobody is attached
                    self._set_attached(False)
                else:
                    self.read_errors += 1
                    self.last_error = f"read: {e.strerror}"
                break
            if not data:
                self._set_attached(False)
                break
            self._set_attached(True)
            chunks.append(data)
            if len(data) < _READ_CHUNK:
                break
        if not chunks:
            return b""
        out = b"".join(chunks)
        self.bytes_read += len(out)
        return out

    def _set_attached(self, attached: bool) -> None:
        if attached and not self.reader_attached:
            self.attaches += 1
        self.reader_attached = attached

    def write(self, data: bytes) -> bool:
        """Queue data (whole frames); never blocks. False if dropped (counted)."""
        if not data:
            return True
        if self._pending and not self._flush_pending():
            self.write_drops += 1
            return False
        self.writes += 1
        if not self.reader_attached:
            # Nobody has the port open: the bytes go nowhere, as from a UART into an
            # unplugged cable. (The kernel would buffer ~20 kB and hand them, stale, to
            # the next reader that does not flush on open.)
            self.writes_no_reader += 1
            return True
        try:
            n = os.write(self.master_fd, data)
        except BlockingIOError:
            self.write_drops += 1
            return False
        except OSError as e:
            self.write_errors += 1
            self.last_error = f"write: {e.strerror}"
            return False
        self.bytes_written += n
        if n < len(data):
            self._pending = data[n:]
        return True

    def _flush_pending(self) -> bool:
        try:
            n = os.write(self.master_fd, self._pending)
        except BlockingIOError:
            return False
        except OSError as e:
            self.write_errors += 1
            self.last_error = f"write: {e.strerror}"
            self._pending = b""
            return True
        self.bytes_written += n
        self._pending = self._pending[n:]
        return not self._pending

    def counters(self) -> dict:
        return {"slave": self.slave_path, "reader_attached": self.reader_attached,
                "attaches": self.attaches, "bytes_written": self.bytes_written,
                "bytes_read": self.bytes_read, "writes": self.writes,
                "write_drops": self.write_drops, "writes_no_reader": self.writes_no_reader,
                "write_errors": self.write_errors, "read_errors": self.read_errors,
                "pending_bytes": len(self._pending)}
