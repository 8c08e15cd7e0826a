"""`holofc run` with no boards (it waits for them) on its default, local transport: what
the local-only and the view tests talk to."""

from __future__ import annotations

import subprocess
import sys
import textwrap
from pathlib import Path


def write_config(top: Path) -> Path:
    """A daemon config with no [zenoh] (the local default) and ports nobody opens."""
    cfg = top / "daemon.toml"
    cfg.write_text(textwrap.dedent(f"""\
        # no [zenoh]: the default, local transport
        [daemon]
        vehicle = "holo1"
        [serial.imu]
        path = "{top}/no-imu-board"
        [serial.uc]
        path = "{top}/no-uc-board"
        [log]
        dir = "{top}/log"
        [rt]
        lock_memory = false
        fifo_priority = 0
        zenoh_fifo_priority = 0
        """))
    return cfg


def start(top: Path, env: dict) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "holofc.cli", "run", "--config",
                             str(write_config(top))], env=env, cwd=top,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def stop(p: subprocess.Popen) -> None:
    p.terminate()
    try:
        p.wait(15)
    except subprocess.TimeoutExpired:
        p.kill()
        p.wait(5)
