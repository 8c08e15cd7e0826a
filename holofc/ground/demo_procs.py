"""holofc demo's children: each `holofc ...` process in its own process group, killed by
the kernel if the demo dies (PR_SET_PDEATHSIG), stopped at exit and on signals; the
signals held while the demo cleans up; a process's CPU time and memory from /proc.
"""

from __future__ import annotations

import atexit
import contextlib
import os
import signal
import subprocess
import sys
from pathlib import Path

GRACE_S = 10.0               # SIGTERM to SIGKILL: the daemon closes its flight log meanwhile

# Runs a child with PR_SET_PDEATHSIG, then execs it: if the demo is killed (even SIGKILL)
# the kernel sends SIGTERM to the child. The ppid check closes the race with a demo that
# died before prctl.
_WRAPPER = (
    "import ctypes, os, signal, sys\n"
    "try:\n"
    "    ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGTERM))\n"
    "except (OSError, AttributeError):\n"
    "    pass\n"
    "if os.getppid() != int(sys.argv[1]):\n"
    "    sys.exit(70)\n"
    # the CPUs the child runs on (inherited by all its threads and kept across exec)
    "if sys.argv[2]:\n"
    "    os.sched_setaffinity(0, [int(c) for c in sys.argv[2].split(',')])\n"
    "os.execv(sys.argv[3], sys.argv[3:])\n"
)


class Child:
    """One `holofc ...` subprocess in its own process group, output to files in the run dir."""

    def __init__(self, name: str, argv: list[str], run_dir: Path,
                 cpus: tuple[int, ...] = ()):  # (): wherever the scheduler puts it
        self.name = name
        self.stderr_path = run_dir / f"{name}.stderr.txt"
        self.stdout_path = run_dir / f"{name}.stdout.txt"
        self.argv = argv
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        with open(self.stdout_path, "wb") as out, open(self.stderr_path, "wb") as err:
            self.proc = subprocess.Popen(
                [sys.executable, "-c", _WRAPPER, str(os.getpid()),
                 ",".join(map(str, cpus)), *argv],
                stdin=subprocess.DEVNULL, stdout=out, stderr=err, env=env, cwd=run_dir,
                start_new_session=True, close_fds=True)
        self.pgid = self.proc.pid  # start_new_session: the child leads its own group
        _LIVE.add(self)

    @property
    def alive(self) -> bool:
        return self.proc.poll() is None

    def tail(self, n: int = 15) -> str:
        try:
            lines = self.stderr_path.read_text(errors="replace").splitlines()
        except OSError:
            return "(no stderr)"
        return "\n".join(f"    {line}" for line in lines[-n:]) or "    (stderr empty)"

    def died_message(self) -> str:
        return (f"{self.name} exited early with code {self.proc.returncode}; its last stderr "
                f"lines:\n{self.tail()}")

    def stop(self, grace_s: float = GRACE_S) -> int | None:
        """SIGTERM to the group, SIGKILL after grace_s; the exit code (None if it had to be
        killed)."""
        code = self.proc.poll()
        if code is None:
            self._signal(signal.SIGTERM)
            try:
                code = self.proc.wait(grace_s)
            except subprocess.TimeoutExpired:
                code = None
        self._signal(signal.SIGKILL)  # whatever of its group is left
        if code is None:
            with contextlib.suppress(subprocess.TimeoutExpired):
                self.proc.wait(5)
        _LIVE.discard(self)
        return code

    def _signal(self, sig: int) -> None:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(self.pgid, sig)


def holofc_argv(args: list[str], params_path: str | None = None) -> list[str]:
    """`holofc ARGS` with this interpreter (the venv's, whatever PATH says)."""
    argv = [sys.executable, "-m", "holofc.cli"]
    if params_path:
        argv += ["--params", params_path]
    return argv + list(args)


_LIVE: set[Child] = set()


def _kill_leftovers() -> None:
    for c in list(_LIVE):
        c.stop(grace_s=2.0)


atexit.register(_kill_leftovers)


def proc_cpu_s(pid: int) -> float | None:
    """utime + stime of a process from /proc (every thread), in s; None if unreadable."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return None


def proc_report(pid: int, cpu0_s: float | None, flight_s: float) -> dict:
    """The daemon over the flight as /proc saw it from outside: its CPU time per 2 ms of
    the flight (every thread; /proc counts in clock ticks, 10 ms, hence a whole flight)
    and its memory at the landing, beside the daemon's own cpu_per_tick_us."""
    from holofc.io.rt import memory_mb

    cpu1 = proc_cpu_s(pid)
    per = ((cpu1 - cpu0_s) / (flight_s * 500.0) * 1e6
           if cpu0_s is not None and cpu1 is not None and flight_s > 0 else None)
    return {"cpu_per_2ms_us": per, "flight_s": flight_s,
            "memory_mb": memory_mb(f"/proc/{pid}/status")}


# -- signals --------------------------------------------------------------------------------


def _on_signal(signum, frame):
    raise KeyboardInterrupt(f"signal {signum}")


@contextlib.contextmanager
def signals_deferred():
    """SIGINT, SIGTERM and SIGHUP are held while the block runs (it is bounded: children
    get SIGKILL after their grace time); one that came is raised at its end, unless an
    exception is on its way already."""
    got: list[int] = []
    old = {}
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        with contextlib.suppress(ValueError):  # not the main thread
            old[sig] = signal.signal(sig, lambda signum, _frame: got.append(signum))
    try:
        yield
    finally:
        restore_signal_handlers(old)
    if got:
        raise KeyboardInterrupt(f"signal {got[0]}")


def install_signal_handlers():
    old = {}
    for sig in (signal.SIGTERM, signal.SIGHUP):
        with contextlib.suppress(ValueError):  # not the main thread: atexit still cleans up
            old[sig] = signal.signal(sig, _on_signal)
    return old


def restore_signal_handlers(old) -> None:
    for sig, h in old.items():
        with contextlib.suppress(ValueError):
            signal.signal(sig, h)
