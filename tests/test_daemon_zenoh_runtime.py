"""The daemon's Zenoh thread pools (issue 22): one Tokio worker, rx-0, for all of them
unless the environment sets ZENOH_RUNTIME (then the environment's)."""

from __future__ import annotations

import ast
import os
import subprocess
import sys

CODE = """
import asyncio, os, time
from holofc.daemon.config import config_from_dict
from holofc.params import load_params
from holofc.daemon.loop import Daemon
cfg = config_from_dict({"serial": {"imu": {"path": "/nonexistent/imu"},
                                   "uc": {"path": "/nonexistent/uc"}}})
d = Daemon(cfg, load_params(None))
d._open_zenoh(asyncio.new_event_loop())   # the daemon's session: its Unix socket only
time.sleep(0.3)
print(os.environ.get("ZENOH_RUNTIME"))
print(sorted(open(f"/proc/self/task/{t}/comm").read().strip()
             for t in os.listdir("/proc/self/task")))
d._session.close()
"""

ZENOH_POOLS = ("rx-", "tx-", "acc-", "net-", "app-")


def _threads(tmp_path, runtime: str | None) -> tuple[str, list[str]]:
    run_dir = tmp_path / "run"
    run_dir.mkdir(mode=0o700)
    env = dict(os.environ, HOLOFC_RUN_DIR=str(run_dir))
    env.pop("ZENOH_RUNTIME", None)
    if runtime is not None:
        env["ZENOH_RUNTIME"] = runtime
    out = subprocess.run([sys.executable, "-c", CODE], env=env, capture_output=True,
                         text=True, timeout=60, check=True).stdout.strip().splitlines()
    names = ast.literal_eval(out[-1])
    return out[-2], [n for n in names if n.startswith(ZENOH_POOLS)]


def test_the_daemon_runs_zenoh_on_one_worker(tmp_path):
    from holofc.io.zenoh_session import DAEMON_ZENOH_RUNTIME

    runtime, zenoh_threads = _threads(tmp_path, None)
    assert runtime == DAEMON_ZENOH_RUNTIME
    assert zenoh_threads == ["rx-0"], zenoh_threads


def test_the_environments_zenoh_runtime_wins(tmp_path):
    runtime, zenoh_threads = _threads(tmp_path, "(rx: (worker_threads: 2))")
    assert runtime == "(rx: (worker_threads: 2))"
    # Zenoh's own pools for the rest: its acceptor and housekeeping threads are back
    assert {"acc-0", "net-0"} <= set(zenoh_threads), zenoh_threads
