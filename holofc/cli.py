"""The `holofc` command.

Arguments are parsed here and nowhere else; every subcommand calls an importable
function with finished arguments (STYLE 11). Bad arguments exit non-zero with a
message saying what is wrong.
"""

from __future__ import annotations

import argparse
import json
import math
import sys

__all__ = ["main", "build_parser"]


def _positive_float(name: str, lo: float = 0.0, hi: float = math.inf, inclusive_lo=False):
    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name}: {text!r} is not a number") from None
        ok_lo = v >= lo if inclusive_lo else v > lo
        if not (math.isfinite(v) and ok_lo and v <= hi):
            rng = f"{'[' if inclusive_lo else '('}{lo:g}, {hi:g}]"
            raise argparse.ArgumentTypeError(f"{name}: {text} is outside {rng}")
        return v
    return parse


def _attitude(text: str):
    from holofc.model.so3 import parse_attitude

    try:
        return parse_attitude(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def _int_arg(name: str, lo: int, hi: int):
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name}: {text!r} is not an integer") from None
        if not lo <= v <= hi:
            raise argparse.ArgumentTypeError(f"{name}: {v} is outside [{lo}, {hi}]")
        return v
    return parse


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="holofc", description="Flight control for the holocopter "
                                 "(quadrotor with tilting propellers).")
    ap.add_argument("--params", metavar="TOML", help="parameter file (default: built-in)")
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND")

    s = sub.add_parser("sim", help="offline closed-loop simulation of a scenario of the paper")
    s.add_argument("scenario", choices=("hover", "rotate", "eight"))
    s.add_argument("--mode", choices=("ideal", "realistic"), default="ideal")
    s.add_argument("--servo-rate", type=_positive_float("--servo-rate", 1.0, 2000.0,
                                                        inclusive_lo=True),
                   metavar="HZ", help="servo update rate (realistic; default 55 Hz)")
    s.add_argument("--servo-delay", type=_positive_float("--servo-delay", 0.0, 200.0,
                                                         inclusive_lo=True),
                   metavar="MS", help="servo transport delay (realistic; default 18 ms)")
    s.add_argument("--no-nullspace", action="store_true", help="k_H = 0: no null-space term (23)")
    s.add_argument("--attitude", type=_attitude, metavar="SPEC",
                   help="hover target, a product read left to right: 'ry:90,rz:45' = "
                        "R_Y(90 deg) R_Z(45 deg)")
    s.add_argument("--duration", type=_positive_float("--duration", 0.0, 3600.0), metavar="S")
    s.add_argument("--seed", type=_int_arg("--seed", 0, 2 ** 32 - 1), default=0)
    s.add_argument("--out", metavar="DIR", help="write figures (PNG), traces and summary here")
    s.add_argument("--format", choices=("csv", "npz", "none"), default="csv",
                   help="trace format (none: figures and summary only)")
    s.add_argument("--json", action="store_true", help="print one JSON object on stdout")

    b = sub.add_parser("bench", help="controller and plant step times, real-time factors")
    b.add_argument("--steps", type=_int_arg("--steps", 100, 10 ** 7), default=20000)
    b.add_argument("--duration", type=_positive_float("--duration", 0.0, 3600.0), default=20.0,
                   metavar="S", help="simulated seconds of each eight-shape run")
    b.add_argument("--no-compare", action="store_true",
                   help="skip measuring the Python float paths beside the compiled ones")
    b.add_argument("--json", action="store_true")

    p = sub.add_parser("params", help="print the default parameters as TOML, or check a file")
    p.add_argument("--check", metavar="TOML", help="validate this file and print it back")
    return ap


def _load_params(path):
    from holofc.params import ParamError, load_params

    try:
        return load_params(path)
    except ParamError as exc:
        raise SystemExit(f"holofc: {exc}") from None


def cmd_sim(args, params) -> int:
    from holofc.sim.closed_loop import SimConfig, run_sim

    if args.attitude is not None and args.scenario != "hover":
        raise SystemExit("holofc: --attitude applies to the hover scenario only")
    if args.mode == "ideal" and (args.servo_rate or args.servo_delay is not None):
        raise SystemExit("holofc: --servo-rate/--servo-delay apply to --mode realistic "
                         "(the ideal mode has no servo model)")
    cfg = SimConfig(scenario=args.scenario, mode=args.mode, duration_s=args.duration,
                    servo_rate_hz=args.servo_rate,
                    servo_delay_s=None if args.servo_delay is None else args.servo_delay / 1e3,
                    nullspace=not args.no_nullspace, attitude=args.attitude, seed=args.seed,
                    progress=True)
    result = run_sim(cfg, params)
    if args.out:
        from holofc.sim.figures import write_outputs

        paths = write_outputs(result, args.out, args.format)
        if not args.json:
            for path in paths:
                print(f"wrote {path}")
    s = result.summary
    if args.json:
        print(json.dumps(s, default=float))
    else:
        e, r = s["position_error_m"], s["orientation_error_rad"]
        print(f"{s['scenario']} ({s['mode']}), {s['duration_s']:.1f} s, "
              f"{'stable' if s['stable'] else 'UNSTABLE'}")
        print(f"  position error  mean {e['mean'] * 1e3:.4g} mm  max {e['max'] * 1e3:.4g} mm")
        print(f"  orientation err max roll {r['max_roll']:.4f}  pitch {r['max_pitch']:.4f}  "
              f"yaw {r['max_yaw']:.4f} rad")
        print(f"  mean spin (last 1 s) {s['mean_spin_rad_s']:.1f} rad/s   H {s['H_final']:.4g}")
        print(f"  wall {s['wall_time_s']:.2f} s, {s['realtime_factor']:.1f}x real time")
    return 0 if s["stable"] else 3


def cmd_bench(args, params) -> int:
    from holofc.bench import run_bench

    res = run_bench(params, steps=args.steps, duration_s=args.duration,
                    compare=not args.no_compare)
    if args.json:
        print(json.dumps(res))
        return 0

    def show(r: dict, label: str) -> None:
        c, p = r["controller_step_us"], r["plant_step_us"]
        print(f"{label}:")
        print(f"  controller step  p50 {c['p50']:.1f} us  p99 {c['p99']:.1f} us  "
              f"max {c['max']:.1f} us  ({res['steps']} steps)")
        print(f"  plant step       p50 {p['p50']:.1f} us  p99 {p['p99']:.1f} us  "
              "(ideal, 1 RK4)")
        rt = r["realtime_factor"]
        print(f"  real-time factor ideal eight {rt['ideal_eight']:.1f}x, realistic eight "
              f"{rt['realistic_eight']:.1f}x ({res['duration_s']:.0f} s each)")

    show(res, "compiled inner loops (holofc._native)" if res["native"]
         else "Python float paths (holofc._native not in use)")
    if "python_paths" in res:
        show(res["python_paths"], "Python float paths, same run")
        sp = res["speedup"]
        print(f"  ratio: controller {sp['controller_step_p50']:.1f}x, plant "
              f"{sp['plant_step_p50']:.1f}x, ideal eight {sp['ideal_eight']:.1f}x, "
              f"realistic eight {sp['realistic_eight']:.1f}x")
    print(f"load average at start {res['loadavg']}")
    return 0


def cmd_params(args, params) -> int:
    from holofc.params import params_to_toml

    if args.check:
        params = _load_params(args.check)
    print(params_to_toml(params))
    return 0


COMMANDS = {"sim": cmd_sim, "bench": cmd_bench, "params": cmd_params}

#: Modules that add subcommands: each has register(subparsers) -> {name: handler}, where
#: handler(args, params) -> exit code. One line per module; parsing stays in this file's
#: parser tree.
SUBCOMMAND_MODULES: tuple[str, ...] = (
    "holofc.ground.cli",
    "holofc.sim.emulate",
    "holofc.daemon.cli",
    "holofc.daemon.replay",
)


def _register_modules(sub) -> dict:
    import importlib

    handlers = {}
    for name in SUBCOMMAND_MODULES:
        handlers.update(importlib.import_module(name).register(sub))
    return handlers


def _local_defaults(args) -> None:
    """Zenoh endpoints nobody gave: the daemon's private Unix socket (holofc.io.zenoh_session),
    for the emulator as for the ground tools (which look it up themselves)."""
    if args.command == "emulate" and not (args.zenoh_connect or args.zenoh_listen
                                          or args.zenoh_config):
        from holofc.io.zenoh_session import local_endpoint

        args.zenoh_connect = [local_endpoint(create=False)]


def main(argv: list[str] | None = None) -> int:
    try:  # the environment's choice of inner loops, refused before anything runs
        from holofc import native  # noqa: F401
    except ValueError as exc:
        print(f"holofc: {exc}", file=sys.stderr)
        return 2
    parser = build_parser()
    COMMANDS.update(_register_modules(parser._subparsers._group_actions[0]))
    args = parser.parse_args(argv)
    _local_defaults(args)
    params = _load_params(args.params)
    try:
        return COMMANDS[args.command](args, params)
    except KeyboardInterrupt:
        print("holofc: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
