"""Subcommands param, cmd, top, plot, demo (registered by holofc.cli via SUBCOMMAND_MODULES).

Exit codes of param and cmd: 0 accepted, 1 refused (the daemon's reason is printed),
2 usage error, 3 no reply within --timeout, 4 a reply that does not parse.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any

from holofc.ground.client import (
    DEFAULT_CONNECT,
    EXIT_OK,
    EXIT_USAGE,
    GroundClient,
    GroundError,
    RefusedError,
    UsageError,
    open_ground_session,
    parse_assignments,
)

__all__ = ["register"]

SCENARIOS = ("hover", "rotate", "eight")


def _number(name: str, lo: float, hi: float):
    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name}: {text!r} is not a number") from None
        if not (math.isfinite(v) and lo < v <= hi):
            raise argparse.ArgumentTypeError(f"{name}: {text} is outside ({lo:g}, {hi:g}]")
        return v
    return parse


def _attitude_spec(text: str) -> str:
    # Checked here so that a typo is a usage error; the daemon gets the text as typed.
    from holofc.model.so3 import parse_attitude

    try:
        parse_attitude(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


def _link_options(timeout_s: float) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(add_help=False)
    p.add_argument("--vehicle", default="holo1", metavar="NAME",
                   help="vehicle name in the keys holofc/<NAME>/... (default holo1)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--zenoh-connect", metavar="EP", default=None,
                   help=f"Zenoh endpoint of the daemon (default {DEFAULT_CONNECT})")
    g.add_argument("--zenoh-config", metavar="FILE", default=None,
                   help="Zenoh JSON5 config (e.g. deploy/zenoh-ground.json5) instead")
    p.add_argument("--timeout", type=_number("--timeout", 0.0, 3600.0), default=timeout_s,
                   metavar="S", help=f"seconds to wait for the reply (default {timeout_s:g})")
    p.add_argument("--json", action="store_true", help="print the reply as one JSON object")
    return p


def register(sub) -> dict:
    link = _link_options(2.0)

    p = sub.add_parser("param", help="list, get, set (one transaction) or save the daemon's "
                       "parameters over Zenoh")
    ps = p.add_subparsers(dest="param_action", required=True, metavar="ACTION")
    ps.add_parser("list", parents=[link], help="every parameter with value, unit, range")
    g = ps.add_parser("get", parents=[link], help="values of the given keys")
    g.add_argument("keys", nargs="+", metavar="KEY", help="section.name, e.g. gains.K_p1")
    s = ps.add_parser("set", parents=[link],
                      help="KEY=VALUE... as one transaction (all or none take effect)")
    s.add_argument("changes", nargs="+", metavar="KEY=VALUE",
                   help="VALUE is JSON: 2.5, [30,30,30], true, \"text\" (or a bare word)")
    v = ps.add_parser("save", parents=[link], help="write the parameters in force to the file")
    v.add_argument("--path", default=None, metavar="P",
                   help="file to write (default: the daemon's params file)")

    c = sub.add_parser("cmd", help="arm, disarm, kill, land, status, fly: commands to the daemon")
    cs = c.add_subparsers(dest="cmd_action", required=True, metavar="COMMAND")
    for name, text in (("arm", "arm (refused unless links alive, mocap fresh, level)"),
                       ("disarm", "stop the motors (from ARMED or after landing)"),
                       ("kill", "stop the motors at the next tick, from any state (latched)"),
                       ("land", "cut the scenario short: return to the hover point, land"),
                       ("status", "print the supervisor state")):
        cs.add_parser(name, parents=[link], help=text)
    f = cs.add_parser("fly", parents=[link], help="fly a scenario (from ARMED)")
    f.add_argument("scenario", choices=SCENARIOS)
    f.add_argument("--duration", type=_number("--duration", 0.0, 3600.0), default=None,
                   metavar="S", help="scenario duration (default: the scenario's own)")
    f.add_argument("--attitude", type=_attitude_spec, default=None, metavar="SPEC",
                   help="hover attitude, e.g. 'ry:45' (R_Y(45 deg))")

    t = sub.add_parser("top", parents=[_link_options(5.0)],
                       help="live view of the daemon's telemetry (q or Ctrl-C quits)")
    t.add_argument("--once", action="store_true",
                   help="print one telemetry/state sample and exit (with --json: as JSON)")
    t.add_argument("--rate", type=_number("--rate", 0.0, 50.0), default=5.0, metavar="HZ",
                   help="screen refresh rate (default 5 Hz)")

    lp = sub.add_parser("plot", help="figures of a flight log (MCAP) in the paper's style")
    lp.add_argument("log", metavar="LOG", help="flight log written by the daemon (.mcap)")
    lp.add_argument("--out", default=None, metavar="DIR",
                    help="directory for the PNGs (default: next to the log)")

    w = sub.add_parser("view", help="Foxglove live view: 3D scene, plots, events, the "
                       "daemon's parameters (foxglove-sdk WebSocket server)",
                       description="Serve the daemon's telemetry (and the emulator's truth "
                       "and the mocap poses when they reach this session) to Foxglove over "
                       "its WebSocket protocol; the Parameters panel sets the daemon's "
                       "parameters through param/set. Open Foxglove, connect to the printed "
                       "ws:// URL, import the layout deploy/foxglove/holofc.json.")
    w.add_argument("--vehicle", default="holo1", metavar="NAME",
                   help="vehicle name in the keys holofc/<NAME>/... (default holo1)")
    wg = w.add_mutually_exclusive_group()
    wg.add_argument("--zenoh-connect", metavar="EP", default=None,
                    help=f"Zenoh endpoint of the daemon (default {DEFAULT_CONNECT})")
    wg.add_argument("--zenoh-config", metavar="FILE", default=None,
                    help="Zenoh JSON5 config (e.g. deploy/zenoh-ground.json5) instead")
    w.add_argument("--zenoh-listen", metavar="EP", default=None,
                   help="also listen here, for an emulator to connect to (its truth reaches "
                   "only the sessions it connects to), e.g. unixsock-stream//tmp/v.sock")
    w.add_argument("--host", default="127.0.0.1", metavar="ADDR",
                   help="address the WebSocket server binds (default 127.0.0.1: this machine "
                   "only)")
    w.add_argument("--port", type=int, default=8765, metavar="N",
                   help="WebSocket port (default 8765, Foxglove's; 0: any free port)")
    w.add_argument("--timeout", type=_number("--timeout", 0.0, 60.0), default=2.0,
                   metavar="S", help="seconds to wait for the daemon's param/* replies "
                   "(default 2)")
    w.add_argument("--write-layout", metavar="PATH", default=None,
                   help="write the Foxglove layout (as deploy/foxglove/holofc.json) to PATH "
                   "and exit")

    d = sub.add_parser("demo", help="emulated boards + daemon + ground client: fly a scenario "
                       "end to end and report")
    d.add_argument("--scenario", choices=SCENARIOS, default="eight")
    d.add_argument("--duration", type=_number("--duration", 0.0, 600.0), default=None,
                   metavar="S", help="scenario duration (default: eight 46.5 s = one lap, "
                   "hover 10 s, rotate its own)")
    d.add_argument("--json", action="store_true", help="print the report as one JSON object")
    d.add_argument("--keep", default=None, metavar="DIR",
                   help="keep the config, logs, flight log and figures in DIR")
    d.add_argument("--vehicle", default="holo1", metavar="NAME")
    d.add_argument("--rt", choices=("auto", "on", "off"), default="auto",
                   help="SCHED_FIFO for daemon and emulator as deployed (auto: when "
                   "permitted)")
    d.add_argument("--pin", choices=("auto", "on", "off"), default="off",
                   help="the daemon on a CPU of its own, emulator and ground client on the "
                   "others, as on the vehicle (auto: when 2+ CPUs are allowed; default off, "
                   "see docs/operations.md)")
    d.add_argument("--emulator-arg", action="append", default=[], metavar="ARG",
                   help="pass ARG to `holofc emulate` (repeatable; one argument each: "
                   "--emulator-arg=--uc-phase-ms --emulator-arg=1.0)")
    d.add_argument("--failsafe", action="append", default=[], metavar="KEY=VALUE",
                   help="override a [failsafe] bound of the daemon's config (repeatable), "
                   "e.g. overrun_ticks=100 on a machine that stalls; the daemon validates it")
    d.add_argument("--lockstep", action="store_true",
                   help="fly it in lockstep instead: the emulated boards and the daemon's "
                   "flight core in one process on a virtual clock (holofc.sim.lockstep), "
                   "deterministic from --seed, faster than real time; the report gives the "
                   "flight log's sha256")
    d.add_argument("--seed", type=int, default=0, metavar="N",
                   help="--lockstep: the seed of sensor noise, transport jitter and the "
                   "tick's phase (default 0)")
    d.add_argument("--shared-machine", action="store_true",
                   help="widen the bounds a stall of a shared, non-real-time machine trips: "
                   "overrun 200 ms, IMU stale 0.2 s, mocap stale 0.3 s, uC command timeout "
                   "0.3 s on the daemon and the emulated board (make demo and the tests; "
                   "--failsafe still wins)")
    d.add_argument("--mocap", choices=("holofc", "ros2"), default="holofc",
                   help="ros2: the daemon takes mocap from a ROS 2 PoseStamped topic (rmw_zenoh "
                   "keys, CDR) that the demo publishes from the emulator's poses, and "
                   "publishes its pose, TF and state as ROS 2 (default holofc: the 44-byte "
                   "pose)")
    d.add_argument("--view", action="store_true",
                   help="serve the flight to Foxglove (holofc view) while it flies")
    d.add_argument("--view-port", type=int, default=8765, metavar="N",
                   help="--view: WebSocket port (default 8765; 0: any free port)")
    return {"param": cmd_param, "cmd": cmd_cmd, "top": cmd_top, "plot": cmd_plot,
            "demo": cmd_demo, "view": cmd_view}


# -- output -------------------------------------------------------------------------


def _fmt(v: Any) -> str:
    return json.dumps(v) if not isinstance(v, str) else v


def _print_json(obj: Any) -> None:
    print(json.dumps(obj))


def _fail(args, exc: GroundError) -> int:
    if isinstance(exc, RefusedError) and getattr(args, "json", False):
        _print_json(exc.reply)
    print(f"holofc {args.command}: {exc}", file=sys.stderr)
    return exc.exit_code


def _client(args):
    session = open_ground_session(connect=args.zenoh_connect, config_file=args.zenoh_config)
    hint = args.zenoh_connect or (args.zenoh_config and f"the endpoints of {args.zenoh_config}")
    return session, GroundClient(session, args.vehicle, hint or "")


def _range(row: dict) -> str:
    if row.get("choices"):
        return "|".join(map(str, row["choices"]))
    lo, hi = row.get("lo"), row.get("hi")
    if lo is None and hi is None:
        return ""
    return f"[{'' if lo is None else lo:}, {'' if hi is None else hi}]"


def cmd_param(args, params) -> int:
    session = None
    try:
        if args.param_action == "set":
            changes = parse_assignments(args.changes)  # before any network: exit 2 fast
        session, client = _client(args)
        if args.param_action == "list":
            rows = client.param_list(args.timeout)
            if args.json:
                _print_json(rows)
            else:
                w = max((len(str(r["key"])) for r in rows), default=10)
                wv = min(40, max((len(_fmt(r.get("value"))) for r in rows), default=10))
                wu = min(16, max((len(str(r.get("unit") or "")) for r in rows), default=4))
                for r in rows:
                    live = "live" if r.get("live") else ""
                    print(f"{r['key']:<{w}}  {_fmt(r.get('value')):<{wv}}  "
                          f"{r.get('unit') or '':<{wu}}  {_range(r):<24} {live}".rstrip())
        elif args.param_action == "get":
            reply = client.param_get(args.keys, args.timeout)
            if args.json:
                _print_json(reply)
            else:
                for k in args.keys:
                    print(f"{k} = {_fmt(reply['values'].get(k, '(not in the reply)'))}")
        elif args.param_action == "set":
            reply = client.param_set(changes, args.timeout)
            if args.json:
                _print_json(reply)
            else:
                for k, val in reply["in_force"].items():
                    print(f"{k} = {_fmt(val)}  (in force)")
        else:
            reply = client.param_save(args.path, args.timeout)
            if args.json:
                _print_json(reply)
            else:
                print(f"saved to {reply.get('path') or args.path or '(the daemon did not say)'}")
        return EXIT_OK
    except GroundError as exc:
        return _fail(args, exc)
    finally:
        if session is not None:
            session.close()


def cmd_cmd(args, params) -> int:
    session = None
    try:
        session, client = _client(args)
        if args.cmd_action == "fly":
            reply = client.fly(args.scenario, args.duration, args.attitude, args.timeout)
        else:
            reply = client.command(args.cmd_action, {}, args.timeout)
        if args.json:
            _print_json(reply)
        else:
            extra = f" ({reply['reason']})" if reply.get("reason") else ""
            print(f"{args.cmd_action}: ok, state {reply.get('state', '?')}{extra}")
        return EXIT_OK
    except GroundError as exc:
        return _fail(args, exc)
    finally:
        if session is not None:
            session.close()


def cmd_top(args, params) -> int:
    from holofc.ground.top import run_top

    try:
        return run_top(vehicle=args.vehicle, connect=args.zenoh_connect,
                       config_file=args.zenoh_config, once=args.once, as_json=args.json,
                       timeout_s=args.timeout, refresh_hz=args.rate)
    except GroundError as exc:
        return _fail(args, exc)


def cmd_plot(args, params) -> int:
    from holofc.ground.plot import PlotError, plot_flightlog

    try:
        paths = plot_flightlog(args.log, args.out)
    except PlotError as exc:
        print(f"holofc plot: {exc}", file=sys.stderr)
        return 1
    for p in paths:
        print(f"wrote {p}")
    return EXIT_OK


def cmd_view(args, params) -> int:
    from holofc.ground.view import View, ViewConfig, build_layout

    if args.write_layout:
        from pathlib import Path

        Path(args.write_layout).write_text(build_layout())
        print(f"wrote {args.write_layout}")
        return EXIT_OK
    if not 0 <= args.port <= 65535:
        print(f"holofc view: --port {args.port}: must be in [0, 65535]", file=sys.stderr)
        return EXIT_USAGE
    import signal
    import threading

    try:
        session = open_ground_session(connect=args.zenoh_connect,
                                      config_file=args.zenoh_config, listen=args.zenoh_listen)
    except GroundError as exc:
        return _fail(args, exc)
    done = threading.Event()
    old = {sig: signal.signal(sig, lambda *_: done.set())
           for sig in (signal.SIGINT, signal.SIGTERM)}
    view = None
    try:
        try:
            view = View(session, ViewConfig(vehicle=args.vehicle, host=args.host,
                                            port=args.port, param_timeout_s=args.timeout,
                                            arm_length_m=params.vehicle.arm_length_m))
        except (OSError, RuntimeError, ValueError) as exc:  # the port in use, a bad host
            print(f"holofc view: cannot serve on {args.host}:{args.port}: {exc}",
                  file=sys.stderr)
            return 1
        from holofc.ground.view import LAYOUT_PATH

        print(f"holofc view: Foxglove, open connection {view.url} (layout {LAYOUT_PATH}); "
              f"vehicle {args.vehicle}; Ctrl-C stops", file=sys.stderr, flush=True)
        while not done.wait(5.0):
            if view.counters["telemetry"] == 0:
                print("holofc view: no telemetry/state yet from the daemon", file=sys.stderr)
        print(f"holofc view: stopped; {dict(view.counters)}"
              + (f"; last problem: {view.last_error}" if view.last_error else ""),
              file=sys.stderr)
        return EXIT_OK
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)
        if view is not None:
            view.close()
        session.close()


def cmd_demo(args, params) -> int:
    from holofc.ground.demo import DemoConfig, DemoError, run_demo

    try:
        failsafe = {}
        for item in args.failsafe:
            key, sep, value = item.partition("=")
            if not sep or not key.strip():
                raise UsageError(f"--failsafe {item!r}: expected KEY=VALUE")
            try:
                failsafe[key.strip()] = json.loads(value)
            except ValueError:
                raise UsageError(f"--failsafe {item!r}: {value!r} is not a number") from None
        if args.lockstep:
            return _demo_lockstep(args, params, failsafe)
        cfg = DemoConfig(scenario=args.scenario, duration_s=args.duration, keep_dir=args.keep,
                         vehicle=args.vehicle, params_path=args.params,
                         rt={"auto": None, "on": True, "off": False}[args.rt],
                         pin_cpus={"auto": None, "on": True, "off": False}[args.pin],
                         extra_emulator_args=tuple(args.emulator_arg), failsafe=failsafe,
                         shared_machine=args.shared_machine, mocap=args.mocap,
                         ros2_mocap_topic=f"/mocap/{args.vehicle}/pose",
                         view_port=args.view_port if args.view else None)
    except UsageError as exc:
        print(f"holofc demo: {exc}", file=sys.stderr)
        return EXIT_USAGE
    try:
        report = run_demo(cfg)
    except DemoError as exc:
        print(f"holofc demo: FAILED: {exc}", file=sys.stderr)
        return exc.exit_code
    from holofc.ground.demo import format_report, json_safe

    if args.json:
        print(json.dumps(json_safe(report), allow_nan=False))
    else:
        print(format_report(report))
    return EXIT_OK if report.get("passed", True) else 1


def _demo_lockstep(args, params, failsafe: dict) -> int:
    from holofc.daemon.config import FailsafeSection
    from holofc.params import GAIN_PRESETS, ParamError
    from holofc.sim.lockstep import _json_safe, format_lockstep_report, lockstep_demo

    if not 0 <= args.seed < 2 ** 32:
        print(f"holofc demo: --seed {args.seed}: must be in [0, 2**32)", file=sys.stderr)
        return EXIT_USAGE
    try:
        FailsafeSection.from_dict(failsafe)
    except ParamError as exc:
        print(f"holofc demo: --failsafe: {exc}", file=sys.stderr)
        return EXIT_USAGE
    if not args.params:  # as the real-time demo: the realistic gain preset (Sect. V-B)
        params = params.replace(controller=params.controller.replace(gains_preset="realistic"),
                                gains=GAIN_PRESETS["realistic"])
    report = lockstep_demo(args.scenario, args.duration, args.seed, params,
                           keep_dir=args.keep, failsafe=failsafe)
    if args.json:
        print(json.dumps(_json_safe(report), allow_nan=False))
    else:
        print(format_lockstep_report(report))
    return EXIT_OK if report["passed"] else 1
