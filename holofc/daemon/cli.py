"""`holofc run --config FILE [--params FILE] [--check]`: the process systemd starts.

Its options are declared in holofc.cli. Exit codes: 0 clean shutdown, 1 the
daemon could not start (Zenoh session, ...), 2 the configuration or the parameters
were refused (the message names the key and the bound).
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import sys

__all__ = ["cmd_run", "main_run"]

EXIT_OK = 0
EXIT_START_FAILED = 1
EXIT_CONFIG = 2


def _err(msg: str) -> None:
    print(f"holofc run: {msg}", file=sys.stderr)


def cmd_run(args: argparse.Namespace, params) -> int:
    from holofc.daemon.config import check_against_params, config_to_toml, load_config
    from holofc.params import ParamError, load_params

    try:
        cfg = load_config(args.config)
        source = args.run_params or getattr(args, "params", None) or cfg.daemon.params or None
        if args.run_params or not getattr(args, "params", None):
            params = load_params(source)
        check_against_params(cfg, params)
    except ParamError as exc:
        _err(str(exc))
        return EXIT_CONFIG
    if args.check:
        print(config_to_toml(cfg))
        print(f"# parameters: {source or 'built-in defaults'} (valid)")
        return EXIT_OK
    if source and source != cfg.daemon.params:
        cfg = cfg.replace(daemon=cfg.daemon.replace(params=str(source)))
    return main_run(cfg, params, lockstep=getattr(args, "lockstep", None))


def main_run(cfg, params, environ=None, lockstep: str | None = None) -> int:
    """Run the daemon until SIGTERM/SIGINT (importable: tests and tools call this).

    lockstep: a directory whose clock and control socket drive the daemon's time
    (holofc.io.vclock: holofc bench's count of the whole daemon), not CLOCK_MONOTONIC."""
    from holofc.daemon.loop import Daemon

    logging.basicConfig(level=getattr(logging, cfg.log.level.upper()), stream=sys.stderr,
                        format="%(levelname)s %(name)s: %(message)s")
    kw = {}
    if lockstep is not None:
        from pathlib import Path

        from holofc.io import vclock

        clock = vclock.VirtualClock(Path(lockstep) / vclock.CLOCK_FILE).read
        box: list = []
        kw = {"clock": clock, "make_timer": lambda period_s, cb, loop: vclock.LockstepTimer(
            period_s, cb, loop=loop, control=Path(lockstep) / vclock.CONTROL_SOCKET,
            clock=clock, report=lambda: box[0].uc_link.bytes_out)}
    try:
        daemon = Daemon(cfg, params, environ=environ, **kw)
    except ValueError as exc:  # ParamError included: relations between config and params
        _err(str(exc))
        return EXIT_CONFIG
    if lockstep is not None:
        box.append(daemon)
    try:
        return asyncio.run(daemon.run())
    except OSError as exc:
        _err(f"cannot start: {exc}")
        return EXIT_START_FAILED
