"""Building the firmware's host libraries and AVR images on demand (``make -C firmware``).

The emulated boards (emu_boards) load the boards' logic as a host library, the
firmware-in-the-loop co-simulation (fw_boards) loads simavr with both ELFs: both
are built from firmware/ by its Makefile, here, when missing or older than their
sources. One build at a time (a lock file), make skips what is up to date.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import fcntl
import shutil
import subprocess
from pathlib import Path

__all__ = ["FIRMWARE", "BUILD", "FirmwareUnavailableError", "build", "missing", "ensure",
           "load_library"]

FIRMWARE = Path(__file__).resolve().parents[3] / "firmware"
BUILD = FIRMWARE / "build"
INSTALL_HINT = "apt-get install gcc-avr avr-libc simavr libsimavr-dev libelf-dev"


class FirmwareUnavailableError(RuntimeError):
    """The tools or the firmware sources a build needs are missing, or the build failed."""


def missing(target: str) -> list[str]:
    """What `make -C firmware <target>` needs and this machine lacks (empty: nothing).
    Targets: logic (host C compiler), sim (also avr-gcc, libsimavr-dev, libelf-dev)."""
    need = ["make", "cc"] + (["avr-gcc"] if target == "sim" else [])
    out = [t for t in need if shutil.which(t) is None]
    if target == "sim":
        if not Path("/usr/include/simavr/sim_avr.h").exists():
            out.append("libsimavr-dev")
        if ctypes.util.find_library("simavr") is None:
            out.append("simavr (libsimavr.so)")
        if not Path("/usr/include/libelf.h").exists():
            out.append("libelf-dev")
    if not (FIRMWARE / "Makefile").exists():
        out.append("the firmware/ sources")
    return out


def build(target: str) -> None:
    """`make -C firmware <target>`; FirmwareUnavailableError if it cannot or fails."""
    lacking = missing(target)
    if lacking:
        raise FirmwareUnavailableError(f"make -C firmware {target} needs: {', '.join(lacking)}"
                                       f" ({INSTALL_HINT})")
    BUILD.mkdir(parents=True, exist_ok=True)
    with open(BUILD / ".build.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        res = subprocess.run(["make", "-C", str(FIRMWARE), target], capture_output=True,
                             text=True, timeout=600)
    if res.returncode != 0:
        raise FirmwareUnavailableError(f"make -C firmware {target} failed:\n"
                                       f"{res.stdout}{res.stderr}")


def ensure(target: str, product: Path, sources: list[str]) -> Path:
    """`product`, built by `target` first if it is missing or older than a source (globs
    relative to firmware/) or the Makefile: no make run when it is up to date."""
    if product.exists():
        newest = max((p.stat().st_mtime for g in [*sources, "Makefile"]
                      for p in FIRMWARE.glob(g)), default=0.0)
        if product.stat().st_mtime >= newest:
            return product
    build(target)
    return product


def load_library(path: Path, signatures: dict) -> ctypes.CDLL:
    """A built library with each function's (restype, argtypes) set from `signatures`."""
    lib = ctypes.CDLL(str(path))
    for name, (res, args) in signatures.items():
        fn = getattr(lib, name)
        fn.restype = res
        fn.argtypes = args
    return lib
