"""The ground verbs' handlers: param, cmd, top, view, plot, demo (their options: holofc.cli).

Exit codes of param and cmd: 0 accepted, 1 refused (the daemon's reason is printed),
2 usage error, 3 no reply within --timeout, 4 a reply that does not parse.
"""

from __future__ import annotations

import json
import sys
from typing import Any

from holofc.ground.client import (
    EXIT_OK,
    EXIT_USAGE,
    GroundClient,
    GroundError,
    RefusedError,
    UsageError,
    open_ground_session,
    parse_assignments,
)

__all__ = ["cmd_param", "cmd_cmd", "cmd_top", "cmd_view", "cmd_plot", "cmd_demo"]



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


def _param_diff(args) -> int:
    """`holofc param diff A [B]`: the keys whose values differ (B: the built-in defaults
    when left out); exit 0 when none differ, 1 when some do, 2 when a file is refused."""
    from holofc.daemon.replay import param_changes
    from holofc.params import ParamError, load_params

    try:
        a = load_params(args.file)
        b = load_params(args.other) if args.other else load_params(None)
    except ParamError as exc:
        print(f"holofc param diff: {exc}", file=sys.stderr)
        return EXIT_USAGE
    ch = param_changes(a, b)
    name_b = args.other or "defaults"
    for key in sorted(ch):
        sec, f = key.split(".", 1)
        va = getattr(getattr(a, sec), f)
        print(f"{key}: {json.dumps(list(va) if isinstance(va, tuple) else va)} ({args.file}) "
              f"-> {json.dumps(ch[key])} ({name_b})")
    return 1 if ch else EXIT_OK


def cmd_param(args, params) -> int:
    if args.param_action == "diff":
        return _param_diff(args)
    if args.param_action in ("defaults", "check"):  # files: no daemon needed
        from holofc.params import ParamError, load_params, params_to_toml

        if args.param_action == "check":
            try:
                params = load_params(args.file)
            except ParamError as exc:
                print(f"holofc param check: {exc}", file=sys.stderr)
                return EXIT_USAGE
        elif args.params is None:
            params = load_params(None)
        print(params_to_toml(params))
        return EXIT_OK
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


def cmd_fly(args, params) -> int:
    """holofc fly FILE: upload a trajectory file, the daemon checks it and flies it."""
    session = None
    try:
        try:
            with open(args.file, encoding="utf-8") as fh:
                text = fh.read()
        except (OSError, UnicodeDecodeError) as exc:
            raise UsageError(f"{args.file}: cannot read: {exc}") from None
        session, client = _client(args)
        reply = client.fly_trajectory(text, args.timeout)
        if args.json:
            _print_json(reply)
        else:
            print(f"fly {args.file}: ok, state {reply.get('state', '?')}")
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
        return EXIT_USAGE  # the file refused: 2, as every verb (README)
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
                                            arm_length_m=params.vehicle.arm_length_m,
                                            wbar_max_rad_s=params.propeller.wbar_max_rad_s))
        except (OSError, RuntimeError, ValueError) as exc:  # the port in use, a bad host
            print(f"holofc view: cannot serve on {args.host}:{args.port}: {exc}",
                  file=sys.stderr)
            return 1
        from holofc.ground.view import LAYOUT_PATH
        from holofc.ground.view_gate import token_path

        print(f"holofc view: Foxglove, open connection {view.url} (layout {LAYOUT_PATH}); "
              f"vehicle {args.vehicle}; Ctrl-C stops", file=sys.stderr, flush=True)
        print(f"holofc view: that URL carries the operator's token (may set parameters); "
              f"a viewer's URL: ?token=<{token_path('viewer', view.cfg.token_dir)}>; "
              f"pages allowed: {', '.join(view.cfg.origins)}", file=sys.stderr, flush=True)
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
        trajectory = None
        if args.trajectory is not None:
            from holofc.control.trajfile import TrajectoryFileError, load

            try:
                trajectory = load(args.trajectory).waypoints.text
            except TrajectoryFileError as exc:
                raise UsageError(str(exc)) from None
        args.trajectory_text = trajectory
        if args.lockstep:
            return _demo_lockstep(args, params, failsafe)
        cfg = DemoConfig(scenario=args.scenario, duration_s=args.duration, keep_dir=args.keep,
                         trajectory=trajectory,
                         vehicle=args.vehicle, params_path=args.params,
                         rt={"auto": None, "on": True, "off": False}[args.rt],
                         pin_cpus={"auto": None, "on": True, "off": False}[args.pin],
                         extra_emulator_args=tuple(args.emulator_arg), failsafe=failsafe,
                         shared_machine=args.shared_machine, mocap=args.mocap,
                         ros2_mocap_topic=f"/mocap/{args.vehicle}/pose",
                         view_port=args.view_port if args.view else None,
                         baseline=args.baseline, realism=args.realism,
                         boards=args.boards)
    except UsageError as exc:
        print(f"holofc demo: {exc}", file=sys.stderr)
        return EXIT_USAGE
    try:
        report = run_demo(cfg)
    except DemoError as exc:
        print(f"holofc demo: FAILED: {exc}", file=sys.stderr)
        if args.json:  # the same shape as a report: a tool reads passed and why
            _print_json({"scenario": args.scenario, "passed": False, "error": str(exc),
                         "failed_checks": [{"check": "completed", "reason": str(exc)}]})
        return exc.exit_code
    from holofc.ground.demo_report import failed_checks, format_report, json_safe

    report["failed_checks"] = failed_checks(report)
    if args.json:
        print(json.dumps(json_safe(report), allow_nan=False))
    else:
        print(format_report(report))
    return EXIT_OK if report.get("passed", True) else 1


def _demo_lockstep(args, params, failsafe: dict) -> int:
    from holofc.daemon.config import FailsafeSection
    from holofc.ground.demo_lockstep import format_lockstep_report, json_safe, lockstep_demo
    from holofc.params import GAIN_PRESETS, ParamError

    if not 0 <= args.seed < 2 ** 32:
        print(f"holofc demo: --seed {args.seed}: must be in [0, 2**32)", file=sys.stderr)
        return EXIT_USAGE
    try:
        FailsafeSection.from_dict(failsafe)
    except ParamError as exc:
        print(f"holofc demo: --failsafe: {exc}", file=sys.stderr)
        return EXIT_USAGE
    if args.realism is not None:
        from holofc.sim.plant.realism import load_realism

        try:
            load_realism(args.realism)
        except ParamError as exc:
            print(f"holofc demo: {exc}", file=sys.stderr)
            return EXIT_USAGE
    if not args.params:  # as the real-time demo: the realistic gain preset (Sect. V-B)
        params = params.replace(controller=params.controller.replace(gains_preset="realistic"),
                                gains=GAIN_PRESETS["realistic"])
    from holofc.sim.world.fw_build import FirmwareUnavailableError

    try:
        report = lockstep_demo(args.scenario, args.duration, args.seed, params,
                               keep_dir=args.keep, failsafe=failsafe, realism=args.realism,
                               boards=args.boards, trajectory=args.trajectory_text)
    except ValueError as exc:   # e.g. a --failsafe the firmware's board cannot follow
        print(f"holofc demo: --boards {args.boards}: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except FirmwareUnavailableError as exc:
        print(f"holofc demo: --boards firmware: {exc}", file=sys.stderr)
        return 1
    from holofc.ground.demo_report import failed_checks

    report["failed_checks"] = failed_checks(report)
    if args.json:
        print(json.dumps(json_safe(report), allow_nan=False))
    else:
        print(format_lockstep_report(report))
    return EXIT_OK if report["passed"] else 1
