"""The `holofc` command.

Every verb and option is declared here and nowhere else (build_parser); each verb calls
an importable function with finished arguments (STYLE 11), imported when the verb runs.
Every option has a help text and every verb an example (`holofc VERB -h`); --params may
come before or after the verb. Bad arguments exit 2 with a message saying what is wrong.
"""

from __future__ import annotations

import argparse
import json
import math
import os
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


def _number(name: str, lo: float, hi: float):
    """A float in (lo, hi]."""
    return _positive_float(name, lo, hi)


def _attitude_spec(text: str) -> str:
    # Checked here so that a typo is a usage error; the daemon gets the text as typed.
    _attitude(text)
    return text


def _xyz(name: str):
    def parse(text: str) -> tuple[float, float, float]:
        parts = text.split(",")
        try:
            v = tuple(float(x) for x in parts)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name}: {text!r} is not X,Y,Z in m") from None
        if len(v) != 3 or not all(math.isfinite(x) for x in v):
            raise argparse.ArgumentTypeError(f"{name}: {text!r} is not X,Y,Z in m")
        return v
    return parse


def _port(text: str) -> int:
    return _int_arg("--port", 0, 65535)(text)


_FMT = argparse.RawDescriptionHelpFormatter


def _verb(sub, name: str, help: str, example: str, description: str | None = None,
          parents=(), **kw) -> argparse.ArgumentParser:
    """A verb with its help, a description and an example (`holofc VERB -h` shows it)."""
    ex = "\n".join(f"  {line}" for line in example.strip().splitlines())
    return sub.add_parser(name, help=help, description=description or help,
                          epilog=f"example:\n{ex}", formatter_class=_FMT,
                          parents=list(parents), **kw)


def _params_option(p: argparse.ArgumentParser, text: str) -> None:
    """--params after the verb, as before it (holofc --params F VERB = holofc VERB --params F)."""
    p.add_argument("--params", dest="params_after", default=argparse.SUPPRESS,
                   metavar="TOML", help=text)


def _link_options(timeout_s: float, json_help: str = "print the reply as one JSON object"
                  ) -> argparse.ArgumentParser:
    from holofc.ground.client import DEFAULT_CONNECT

    p = argparse.ArgumentParser(add_help=False)
    p.add_argument("--vehicle", default="holo1", metavar="NAME",
                   help="vehicle name in the keys holofc/<NAME>/... (default holo1)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--zenoh-connect", metavar="EP", default=None,
                   help=f"Zenoh endpoint of the daemon (default {DEFAULT_CONNECT}; e.g. "
                   "tcp/192.168.1.10:7447)")
    g.add_argument("--zenoh-config", metavar="FILE", default=None,
                   help="Zenoh JSON5 config (e.g. deploy/zenoh-ground.json5) instead")
    p.add_argument("--timeout", type=_number("--timeout", 0.0, 3600.0), default=timeout_s,
                   metavar="S", help=f"seconds to wait for the reply (default {timeout_s:g})")
    p.add_argument("--json", action="store_true", help=json_help)
    return p


def build_parser(run_only: bool = False) -> argparse.ArgumentParser:
    """Every verb and option of `holofc`, here and nowhere else (run_only: `holofc run`'s
    alone, for the daemon's process)."""
    from holofc.version import version_string

    ap = argparse.ArgumentParser(
        prog="holofc", formatter_class=_FMT,
        description="Flight control for the holocopter (quadrotor with tilting propellers).",
        epilog="examples:\n  holofc demo                      fly one lap of the eight, "
        "emulated, and report\n  holofc sim hover --mode realistic\n  holofc run --config "
        "/etc/holofc/holofc.toml\n  holofc param list\n  holofc VERB -h                   "
        "every option of a verb, with an example")
    ap.add_argument("--version", action="version", version=f"holofc {version_string()}",
                    help="print the version and exit")
    ap.add_argument("--params", metavar="TOML",
                    help="parameter file (default: built-in); may also follow the verb")
    sub = ap.add_subparsers(dest="command", required=True, metavar="COMMAND")
    if not run_only:
        _add_offline(sub)
        _add_ground(sub)
        _add_emulate(sub)
    _add_run(sub)
    if not run_only:
        _add_replay(sub)
    return ap


def _add_offline(sub) -> None:
    s = _verb(sub, "sim", "offline closed-loop simulation of a scenario of the paper",
              "holofc sim eight --mode realistic --out out/eight\n"
              "holofc sim --trajectory holofc/data/trajectories/eight_builtin.csv")
    s.add_argument("scenario", choices=("hover", "rotate", "eight"), nargs="?",
                   help="the paper's scenario (Sect. V): hover, rotate or eight")
    s.add_argument("--trajectory", metavar="FILE",
                   help="fly a trajectory file (docs/trajectories.md) instead of a scenario")
    s.add_argument("--mode", choices=("ideal", "realistic"), default="ideal",
                   help="ideal actuators (Sect. V-A) or servo rate, delay and noise (V-B); "
                   "default ideal")
    s.add_argument("--servo-rate", type=_positive_float("--servo-rate", 1.0, 2000.0,
                                                        inclusive_lo=True),
                   metavar="HZ", help="servo update rate (realistic; default 55 Hz)")
    s.add_argument("--servo-delay", type=_positive_float("--servo-delay", 0.0, 200.0,
                                                         inclusive_lo=True),
                   metavar="MS", help="servo transport delay (realistic; default 18 ms)")
    s.add_argument("--realism", metavar="PROFILE", default="datasheet",
                   help="realistic: how the simulated vehicle departs from the controller's "
                        "model: ideal, datasheet (default), paper-sim, flight, or a TOML file "
                        "(holofc/data/realism/*.toml are templates)")
    s.add_argument("--controller", choices=("holofc", "paper"), default="holofc",
                   help="realistic: the controller flown: holofc's (default: latency "
                        "compensation, margin on the servo) or the paper's as published "
                        "(Moore-Penrose allocation, its gains, no tilt-rate clip)")
    s.add_argument("--no-nullspace", action="store_true", help="k_H = 0: no null-space term (23)")
    s.add_argument("--attitude", type=_attitude, metavar="SPEC",
                   help="hover target, a product read left to right: 'ry:90,rz:45' = "
                        "R_Y(90 deg) R_Z(45 deg)")
    s.add_argument("--duration", type=_positive_float("--duration", 0.0, 3600.0), metavar="S",
                   help="simulated seconds (default: the scenario's own length)")
    s.add_argument("--seed", type=_int_arg("--seed", 0, 2 ** 32 - 1), default=0, metavar="N",
                   help="seed of the sensor noise (realistic; default 0)")
    s.add_argument("--out", metavar="DIR", help="write figures (PNG), traces and summary here")
    s.add_argument("--format", choices=("csv", "npz", "none"), default="csv",
                   help="trace format (none: figures and summary only; default csv)")
    s.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    _params_option(s, "parameter file (default: built-in)")

    pl = _verb(sub, "plan", "is a trajectory file flyable? Checked through the model and the "
               "allocation; where and why not; figures",
               "holofc plan holofc/data/trajectories/paper_sect2c_eight.csv --out out/plan\n"
               "holofc plan my.csv --json --config /etc/holofc/holofc.toml",
               description="Fit the trajectory file (docs/trajectories.md) and fly it, "
               "predicted, through the controller's law at zero error: tilts, tilt rates, "
               "spins and their rates, the null-space cost H, the singularity margin of A "
               "and the flight volume against their limits. Exit 0 feasible, 1 infeasible "
               "(each reason printed), 2 a file that cannot be read or fitted.")
    pl.add_argument("file", metavar="FILE", help="trajectory file (CSV t,x,y,z,roll,pitch,yaw)")
    pl.add_argument("--json", action="store_true", help="print the verdict as one JSON object")
    pl.add_argument("--out", metavar="DIR", help="write plan_path.png and plan_actuators.png")
    pl.add_argument("--config", metavar="TOML", help="the daemon's config: its [mission] "
                    "flight volume (default: the built-in volume)")
    pl.add_argument("--volume-min", type=_xyz("--volume-min"), metavar="X,Y,Z",
                    help="flight volume's lower corner [m] (overrides --config)")
    pl.add_argument("--volume-max", type=_xyz("--volume-max"), metavar="X,Y,Z",
                    help="flight volume's upper corner [m] (overrides --config)")
    _params_option(pl, "parameter file (default: built-in)")

    b = _verb(sub, "bench", "what the flight code costs here: step times, real-time factors, "
              "the core's and the whole daemon's instructions per tick",
              "holofc bench --json\nholofc bench --compare --sim-count   # minutes")
    b.add_argument("--steps", type=_int_arg("--steps", 100, 10 ** 7), default=5000,
                   metavar="N", help="controller and plant steps timed (default 5000)")
    b.add_argument("--duration", type=_positive_float("--duration", 0.0, 3600.0), default=5.0,
                   metavar="S", help="simulated seconds of each eight-shape run (default 5)")
    b.add_argument("--compare", action="store_true",
                   help="also the Python (numpy) paths, timed and counted in the same run, "
                        "and the ratios (several minutes)")
    b.add_argument("--no-compare", action="store_true",
                   help="no Python paths (the default now; kept for older scripts)")
    b.add_argument("--sim-count", action="store_true",
                   help="also count the offline simulator's eights (instructions per "
                        "simulated second, set-up; minutes)")
    b.add_argument("--no-ticks", action="store_true",
                   help="skip counting the flight core's tick (instructions under valgrind, "
                        "allocations, GC) on the eight in lockstep")
    b.add_argument("--no-daemon", action="store_true",
                   help="skip counting the whole daemon (holofc run under callgrind on a "
                        "virtual clock: every thread, per tick)")
    b.add_argument("--tick-duration", type=_positive_float("--tick-duration", 0.0, 600.0),
                   default=4.0, metavar="S",
                   help="seconds of the eight in the counted lockstep flight, the demo's "
                        "mission around them (default 4)")
    b.add_argument("--tick-sample", type=_int_arg("--tick-sample", 0, 10 ** 6), default=100,
                   metavar="N", help="FLYING ticks counted on their own for p50/p99 (the "
                   "mean is over all; 0: every tick, each dump slow under callgrind; "
                   "default 100)")
    b.add_argument("--daemon-window", type=_positive_float("--daemon-window", 0.0, 60.0),
                   default=2.0, metavar="S",
                   help="seconds of FLYING ticks of the eight the whole daemon is counted "
                        "over (default 2; ~10 s of the bench's time per second)")
    b.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    _params_option(b, "parameter file (default: built-in)")

    w = _verb(sub, "sweep", "Monte Carlo: many realistic runs over parameter distributions "
              "and seeds, on local cores or a Dask cluster",
              "holofc sweep eight --runs 1000 --duration 5 --out out/sweep\n"
              "holofc sweep eight --runs 1000 --engine dask --vary "
              "body.mass_scale=uniform:0.95:1.05")
    w.add_argument("scenario", choices=("hover", "rotate", "eight"),
                   help="the paper's scenario, flown in the realistic mode")
    w.add_argument("--runs", type=_int_arg("--runs", 1, 10 ** 6), default=100, metavar="N",
                   help="number of runs (default 100)")
    w.add_argument("--seed", type=_int_arg("--seed", 0, 3999), default=0, metavar="N",
                   help="sweep seed: run i flies seed N*1e6+i (default 0)")
    w.add_argument("--duration", type=_positive_float("--duration", 0.0, 3600.0), default=10.0,
                   metavar="S", help="simulated seconds per run (default 10)")
    w.add_argument("--realism", default="datasheet", metavar="PROFILE",
                   help="base profile (name or TOML) the varied fields are drawn around")
    w.add_argument("--vary", action="append", metavar="KEY=KIND:A:B",
                   help="a realism field and its distribution (repeatable; uniform:lo:hi, "
                        "normal:mean:sigma, choice:a:b...), e.g. body.mass_scale=uniform:0.95:"
                        "1.05; default: mass +-5 %%, servo time scale +-20 %%, mocap latency "
                        "0-10 ms")
    w.add_argument("--servo-rate", type=_positive_float("--servo-rate", 1.0, 2000.0,
                                                        inclusive_lo=True), metavar="HZ",
                   help="servo update rate of every run (default 55 Hz)")
    w.add_argument("--servo-delay", type=_positive_float("--servo-delay", 0.0, 200.0,
                                                         inclusive_lo=True), metavar="MS",
                   help="servo transport delay of every run (default 18 ms)")
    w.add_argument("--controller", choices=("holofc", "paper"), default="holofc",
                   help="realistic: the controller flown: holofc's (default: latency "
                        "compensation, margin on the servo) or the paper's as published "
                        "(Moore-Penrose allocation, its gains, no tilt-rate clip)")
    w.add_argument("--engine", choices=("local", "dask"), default="local",
                   help="local process pool (default) or dask.distributed")
    w.add_argument("--scheduler", metavar="ADDRESS",
                   help="with --engine dask: a running scheduler (tcp://host:8786); default: "
                        "a LocalCluster on this machine")
    w.add_argument("--workers", type=_int_arg("--workers", 1, 4096), metavar="N",
                   help="processes (local) or LocalCluster workers (default: the cores)")
    w.add_argument("--worst", type=_int_arg("--worst", 0, 1000), default=5, metavar="K",
                   help="worst runs to list with their reproducer (default 5)")
    w.add_argument("--out", metavar="DIR", help="summary.json, runs.json, figures, the worst "
                   "runs' profiles (with --map: map.png, map.json; default sweep-map)")
    w.add_argument("--map", nargs=2, metavar=("KEY1", "KEY2"),
                   help="fly a grid over two realism fields instead of draws (KEY or "
                        "KEY=LO:HI:N; e.g. servo.bandwidth_scale mocap.latency_s) and draw "
                        "the stability region (colour max |e_P|, x where control is lost); "
                        "--vary and --runs are not used")
    w.add_argument("--map-controllers", metavar="LIST",
                   help="with --map: the controllers side by side, of holofc,paper "
                        "(default: both)")
    w.add_argument("--json", action="store_true", help="print the summary as one JSON object")
    _params_option(w, "parameter file (default: built-in)")

    p = _verb(sub, "params", "deprecated: use `holofc param defaults` or `holofc param check "
              "FILE`", "holofc param defaults > my.toml")
    p.add_argument("--check", metavar="TOML", help="validate this file and print it back "
                   "(now: holofc param check TOML)")


def _add_ground(sub) -> None:
    from holofc.ground.client import DEFAULT_CONNECT

    scenarios = ("hover", "rotate", "eight")
    link = _link_options(2.0)

    p = _verb(sub, "param", "the parameters: the daemon's live (list, get, set, save) and "
              "files (defaults, check)",
              "holofc param set gains.K_p1=[32,32,32] gains.k_H=0.8\n"
              "holofc param defaults > params.toml && holofc param check params.toml",
              description="Live: list, get, set (one transaction: all or none take effect, "
              "validated by the daemon) or save the daemon's parameters over Zenoh. Files: "
              "print the built-in defaults, or check a parameter file. Exit codes: 0 "
              "accepted, 1 refused (the daemon's reason is printed), 2 usage error, 3 no "
              "reply within --timeout, 4 a reply that does not parse.")
    ps = p.add_subparsers(dest="param_action", required=True, metavar="ACTION")
    _verb(ps, "list", "every parameter with value, unit, range (live)",
          "holofc param list --json", parents=[link])
    g = _verb(ps, "get", "values of the given keys (live)", "holofc param get gains.K_p1",
              parents=[link])
    g.add_argument("keys", nargs="+", metavar="KEY", help="section.name, e.g. gains.K_p1")
    s = _verb(ps, "set", "KEY=VALUE... as one transaction (all or none take effect; live)",
              "holofc param set gains.K_p1=[32,32,32]", parents=[link])
    s.add_argument("changes", nargs="+", metavar="KEY=VALUE",
                   help="VALUE is JSON: 2.5, [30,30,30], true, \"text\" (or a bare word)")
    v = _verb(ps, "save", "write the parameters in force to the daemon's file (live)",
              "holofc param save", parents=[link])
    v.add_argument("--path", default=None, metavar="P",
                   help="file to write (default: the daemon's params file)")
    _verb(ps, "defaults", "print the built-in parameters as TOML (a file to edit)",
          "holofc param defaults > params.toml")
    ck = _verb(ps, "check", "validate a parameter file and print it back",
               "holofc param check /etc/holofc/params.toml")
    ck.add_argument("file", metavar="TOML", help="the parameter file to check")
    df = _verb(ps, "diff", "the parameters that differ between two files (or a file and "
               "the defaults); exit 1 if any",
               "holofc param diff old.toml new.toml")
    df.add_argument("file", metavar="TOML", help="a parameter file")
    df.add_argument("other", metavar="TOML2", nargs="?", default=None,
                    help="the other file (default: the built-in defaults)")

    c = _verb(sub, "cmd", "arm, disarm, kill, land, status, fly: commands to the daemon",
              "holofc cmd arm && holofc cmd fly eight --duration 30")
    cs = c.add_subparsers(dest="cmd_action", required=True, metavar="COMMAND")
    for name, text in (("arm", "arm (refused unless links alive, mocap fresh, level)"),
                       ("disarm", "stop the motors (from ARMED or after landing)"),
                       ("kill", "stop the motors at the next tick, from any state (latched)"),
                       ("land", "cut the scenario short: return to the hover point, land"),
                       ("status", "print the supervisor state")):
        _verb(cs, name, text, f"holofc cmd {name}", parents=[link])
    f = _verb(cs, "fly", "fly a scenario (from ARMED)", "holofc cmd fly hover --attitude ry:20",
              parents=[link])
    f.add_argument("scenario", choices=scenarios, help="hover, rotate or eight")
    f.add_argument("--duration", type=_number("--duration", 0.0, 3600.0), default=None,
                   metavar="S", help="scenario duration (default: the scenario's own)")
    f.add_argument("--attitude", type=_attitude_spec, default=None, metavar="SPEC",
                   help="hover attitude, e.g. 'ry:45' (R_Y(45 deg))")

    fl = _verb(sub, "fly", "send a trajectory file to the daemon and fly it (from ARMED)",
               "holofc cmd arm && holofc fly holofc/data/trajectories/paper_sect2c_eight.csv",
               description="Upload the file over Zenoh (cmd/fly, at most 256 KiB). The daemon "
               "fits it, checks it as `holofc plan` does (from its own hover point) and flies "
               "it, or refuses it with the reason: while not ARMED, or infeasible. Exit "
               "codes as `holofc cmd`.", parents=[_link_options(30.0)])
    fl.add_argument("file", metavar="FILE", help="trajectory file (docs/trajectories.md)")

    t = _verb(sub, "top", "live view of the daemon's telemetry in the terminal (q or Ctrl-C "
              "quits)", "holofc top --rate 10",
              parents=[_link_options(5.0, "with --once: print the sample as JSON")])
    t.add_argument("--once", action="store_true",
                   help="print one telemetry/state sample and exit (with --json: as JSON)")
    t.add_argument("--rate", type=_number("--rate", 0.0, 50.0), default=5.0, metavar="HZ",
                   help="screen refresh rate (default 5 Hz)")

    w = _verb(sub, "view", "Foxglove live view: 3D scene, plots, events, the daemon's "
              "parameters (foxglove-sdk WebSocket server)",
              "holofc view --port 8765    # then Foxglove: open connection ws://127.0.0.1:8765",
              description="Serve the daemon's telemetry (and the emulator's truth and the "
              "mocap poses when they reach this session) to Foxglove over its WebSocket "
              "protocol; the Parameters panel sets the daemon's parameters through param/set. "
              "Open Foxglove, connect to the printed ws:// URL, import the layout "
              "deploy/foxglove/holofc.json.")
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
    w.add_argument("--port", type=_port, default=8765, metavar="N",
                   help="WebSocket port (default 8765, Foxglove's; 0: any free port)")
    w.add_argument("--timeout", type=_number("--timeout", 0.0, 60.0), default=2.0,
                   metavar="S", help="seconds to wait for the daemon's param/* replies "
                   "(default 2)")
    w.add_argument("--write-layout", metavar="PATH", default=None,
                   help="write the Foxglove layout (as deploy/foxglove/holofc.json) to PATH "
                   "and exit")

    lp = _verb(sub, "plot", "figures of a flight log (MCAP) in the paper's style",
               "holofc plot /var/log/holofc/holo1-20261217-101500-1234.mcap --out figs")
    lp.add_argument("log", metavar="LOG", help="flight log written by the daemon (.mcap)")
    lp.add_argument("--out", default=None, metavar="DIR",
                    help="directory for the PNGs (default: next to the log)")

    d = _verb(sub, "demo", "emulated boards + daemon + ground client: fly a scenario end to "
              "end and report", "holofc demo --scenario hover --duration 10 --view\n"
              "holofc demo --lockstep --seed 3 --json")
    d.add_argument("--scenario", choices=scenarios, default="eight",
                   help="hover, rotate or eight (default eight)")
    d.add_argument("--trajectory", metavar="FILE", default=None,
                   help="fly this trajectory file instead of the scenario "
                   "(docs/trajectories.md)")
    d.add_argument("--duration", type=_number("--duration", 0.0, 600.0), default=None,
                   metavar="S", help="scenario duration (default: eight 46.5 s = one lap, "
                   "hover 20 s, rotate its own)")
    d.add_argument("--json", action="store_true",
                   help="print the report as one JSON object (with failed_checks and their "
                   "reasons, also when the demo could not fly)")
    d.add_argument("--keep", default=None, metavar="DIR",
                   help="keep the config, logs, flight log and figures in DIR")
    d.add_argument("--vehicle", default="holo1", metavar="NAME",
                   help="vehicle name in the keys holofc/<NAME>/... (default holo1)")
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
    _world_options(d, "also with --lockstep")
    d.add_argument("--baseline", action="store_true",
                   help="run cyclictest (rt-tests) beside the flight with the daemon's period, "
                   "policy, priority and CPUs, and report the daemon's wake-up lateness and "
                   "period error as ratios to it: how close the loop comes to this machine's "
                   "floor (docs/performance.md, \"The tick, and what it costs\")")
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
    d.add_argument("--view-port", type=_port, default=8765, metavar="N",
                   help="--view: WebSocket port (default 8765; 0: any free port)")
    _params_option(d, "parameter file for the daemon and the emulator (default: built-in, "
                   "the realistic gain preset)")


def _add_emulate(sub) -> None:
    from holofc.sim.world import emulate as em
    from holofc.sim.world.emu_faults import (
        parse_rate,
        parse_servo_time,
        parse_time,
        parse_time_count,
        parse_time_duration,
        parse_time_fraction,
    )

    a = em._arg
    e = _verb(sub, "emulate", "emulated IMU and uC boards on ptys, physics in real time, "
              "mocap on Zenoh", "holofc emulate --imu-port /tmp/holofc/imu --uc-port "
              "/tmp/holofc/uc --mocap-dropout 20:1.5",
              description="Publish the two boards' serial endpoints as pseudo-terminals at the "
              "given paths and drive them with the full plant and sensor models in real time; "
              "publish motion-capture poses, ground truth and status on Zenoh. Times of "
              "faults are seconds from the emulator's start. See docs/emulator.md.")
    e.add_argument("--imu-port", required=True, metavar="PATH",
                   help="symlink to create for the IMU board's pty (e.g. /tmp/holofc/imu)")
    e.add_argument("--uc-port", required=True, metavar="PATH",
                   help="symlink to create for the uC board's pty (e.g. /tmp/holofc/uc)")
    e.add_argument("--vehicle", type=a(em._parse_vehicle), default="holo1", metavar="NAME",
                   help="Zenoh keys holofc/NAME/... (default holo1)")
    e.add_argument("--zenoh-connect", action="append", default=[], metavar="EP",
                   help="endpoint to connect to (repeatable; default: the daemon's local "
                        "socket, unixsock-stream/<run dir>/zenoh.sock, when neither "
                        "--zenoh-connect, --zenoh-listen nor --zenoh-config is given)")
    e.add_argument("--zenoh-listen", action="append", default=[], metavar="EP",
                   help="endpoint to listen on (repeatable)")
    e.add_argument("--zenoh-config", metavar="FILE", help="Zenoh JSON5 configuration file")
    e.add_argument("--seed", type=a(em._parse_seed), default=0, metavar="N",
                   help="noise and fault seed (default 0)")
    e.add_argument("--start-p", type=a(em._parse_start_p), default=(0.0, 0.0, 0.0),
                   metavar="X,Y,Z", help="initial position p_W in m (default 0,0,0: on the "
                   "ground, which is at z = 0)")
    e.add_argument("--duration", type=a(em._parse_duration), metavar="S",
                   help="stop after S emulated seconds (default: until SIGINT/SIGTERM)")
    e.add_argument("--rt", action="store_true",
                   help="mlockall, SCHED_FIFO (loop 45, Zenoh threads 30: below the daemon's)")
    e.add_argument("--no-noise", action="store_true", help="sensors without noise (codes only)")
    e.add_argument("--uc-phase-ms", type=int, choices=range(4), default=0, metavar="MS",
                   help="the uC board's 4 ms BL-Ctrl write grid this many ms before the IMU "
                   "board's sample grid (0-3, default 0: the grids coincide)")
    e.add_argument("--uc-timeout-ms", type=int, default=em.UcBoard.CMD_TIMEOUT_MS, metavar="MS",
                   help="the uC board's command timeout (20-1000 ms; default "
                   f"{em.UcBoard.CMD_TIMEOUT_MS}, the firmware's UC_CMD_TIMEOUT_MS): wider "
                   "only on a machine that stalls longer than that")
    _realism_option(e)
    e.add_argument("--boards", choices=em.BOARDS, default="python",
                   help="python: the boards' C logic through ctypes, bytes at each 2 ms tick "
                   "(default); firmware: both AVR ELFs in simavr on the emulator's clock, "
                   "byte-timed UARTs, the BL-Ctrl bus, servo pulses (needs gcc-avr, avr-libc, "
                   "simavr, libsimavr-dev, libelf-dev; --uc-timeout-ms stays 100)")
    e.add_argument("--status-json", action="store_true",
                   help="print one JSON summary on stdout at the end")
    g = e.add_argument_group("faults (times T in seconds from the emulator's start)")
    g.add_argument("--corrupt-rate", type=a(parse_rate, "--corrupt-rate"), default=0.0,
                   metavar="P", help="per-byte probability of a bit flip, both links, both "
                   "directions")
    g.add_argument("--drop-rate", type=a(parse_rate, "--drop-rate"), default=0.0,
                   metavar="P", help="per-frame probability that an IMU frame is not sent")
    g.add_argument("--garbage-burst", type=a(parse_time_count, "--garbage-burst"),
                   action="append", default=[], metavar="T:N",
                   help="N random bytes on the IMU line at T (repeatable)")
    g.add_argument("--stall", type=a(parse_time_duration, "--stall"), action="append",
                   default=[], metavar="T:D", help="IMU line silent from T for D s (repeatable)")
    g.add_argument("--imu-reset", type=a(parse_time, "--imu-reset"), action="append",
                   default=[], metavar="T",
                   help="IMU board watchdog reset at T: SEQ from 0, reset_cause WDRF (repeatable)")
    g.add_argument("--mocap-dropout", type=a(parse_time_duration, "--mocap-dropout"),
                   action="append", default=[], metavar="T:D",
                   help="no mocap publications from T for D s (repeatable)")
    g.add_argument("--stuck-servo", type=a(parse_servo_time, "--stuck-servo"),
                   action="append", default=[], metavar="I:T",
                   help="servo I (1-4) stops following commands at T (repeatable)")
    g.add_argument("--rc-kill", type=a(parse_time_duration, "--rc-kill"), action="append",
                   default=[], metavar="T:D",
                   help="the RC kill switch on at the uC board from T for D s (repeatable)")
    g.add_argument("--battery-drop", type=a(parse_time_fraction, "--battery-drop"),
                   action="append", default=[], metavar="T:F",
                   help="the pack voltage F (0..1] times what it was from T (repeatable)")
    _params_option(e, "parameter file of the emulated vehicle (default: built-in)")


def _add_run(sub) -> None:
    p = _verb(sub, "run", "the flight-control daemon (systemd's ExecStart)",
              "holofc run --config /etc/holofc/holofc.toml --check",
              description="Run the 500 Hz flight-control daemon: serial links to the IMU and "
              "uC boards, mocap and ground station over Zenoh (docs/operations.md). Exit "
              "codes: 0 clean shutdown, 1 could not start, 2 configuration or parameters "
              "refused.")
    p.add_argument("--config", required=True, metavar="TOML",
                   help="site configuration (deploy/holofc.toml)")
    p.add_argument("--check", action="store_true",
                   help="validate the configuration and parameters, print them, exit")
    p.add_argument("--lockstep", metavar="DIR", default=None,
                   help="take the time and the ticks from DIR's clock and control socket "
                   "instead of CLOCK_MONOTONIC and a timerfd (holofc bench counts the whole "
                   "daemon so, under callgrind; never in flight)")
    _params_option(p, "parameter file; overrides [daemon] params of the config")


def _add_replay(sub) -> None:
    r = _verb(sub, "replay", "fly the flight core again on the inputs a flight log recorded",
              "holofc replay /var/log/holofc/holo1-20261217-101500-1234.mcap --json\n"
              "holofc replay LOG.mcap --params softer.toml --out figs",
              description="Restore the flight core's state from a flight log (MCAP) and step "
              "it through the logged ticks' inputs: with the flight's parameters the commands "
              "must be the flown ones, bit for bit (the first difference is reported); with "
              "--params FILE, what those (live-settable) parameters would have commanded on "
              "the same inputs.")
    r.add_argument("log", metavar="LOG.mcap", help="a flight log of holofc run or holofc demo")
    r.add_argument("--json", action="store_true", help="one JSON object on stdout")
    r.add_argument("--out", metavar="DIR",
                   help="a figure of the flown and the replayed commands in DIR")
    _params_option(r, "fly these parameters instead of the flight's (live-settable keys "
                   "only)")

    c = _verb(sub, "campaign", "fault campaign: many lockstep flights with random fault "
              "schedules, each judged against what the failsafes promise",
              "holofc campaign --flights 200 --seed 7 --json > campaign.json\n"
              "holofc campaign --seed 7 --only 42 --keep out/   # re-fly flight 42, keep its log\n"
              "holofc campaign --flights 50 --boards firmware --realism flight",
              description="Fly N short missions in lockstep (holofc.sim.lockstep), each with "
              "1-3 faults drawn from the seed, and judge each outcome against what the "
              "documented failsafes promise (docs/operations.md); a loss of control or an "
              "outcome not promised is a defect (exit 1). Flight I of seed S is the same "
              "whatever the number of workers.")
    c.add_argument("--flights", type=_int_arg("--flights", 1, 1_000_000), default=50,
                   metavar="N", help="number of flights (default 50)")
    c.add_argument("--seed", type=_int_arg("--seed", 0, 2 ** 32 - 1), default=0, metavar="S",
                   help="campaign seed (default 0)")
    c.add_argument("--only", type=_int_arg("--only", 0, 10 ** 9), default=None, metavar="I",
                   help="fly only flight I of the campaign (its reproducer)")
    c.add_argument("--workers", type=_int_arg("--workers", 1, 256), default=None, metavar="K",
                   help="processes (default: one per CPU); results do not depend on it")
    c.add_argument("--keep", default=None, metavar="DIR",
                   help="with --only: write the flight's log (MCAP) in DIR, for holofc replay")
    c.add_argument("--kind", choices=("faults", "trajectories"), default="faults",
                   help="what each flight flies: faults (the hover or a piece of the eight; "
                   "default) or trajectories (a random feasible trajectory file, checked and "
                   "flown as holofc fly does), under the same fault schedules")
    c.add_argument("--vary", action="append", metavar="KEY=KIND:A:B",
                   help="as holofc sweep: each flight draws this realism field from the "
                        "distribution (repeatable), around --realism; flight I's vehicle "
                        "depends on the seed, I and the list only")
    c.add_argument("--engine", choices=("local", "dask"), default="local",
                   help="local process pool (default) or dask.distributed")
    c.add_argument("--scheduler", metavar="ADDRESS",
                   help="with --engine dask: a running scheduler (default: a LocalCluster)")
    _world_options(c, "slower than python: docs/emulator.md")
    c.add_argument("--json", action="store_true", help="the whole report as one JSON object")


def _realism_option(p) -> None:
    p.add_argument("--realism", default=None, metavar="PROFILE",
                   help="the vehicle's departure from the nominal model: a profile (ideal, "
                   "datasheet, paper-sim, flight) or a TOML file (holofc/data/realism/; "
                   "default datasheet; holofc.sim.plant.realism)")


def _world_options(p, boards_note: str) -> None:
    """--realism and --boards: the vehicle and the boards a world flies (demo, campaign)."""
    from holofc.sim.world.fw_world import BOARDS

    _realism_option(p)
    p.add_argument("--boards", choices=BOARDS, default="python",
                   help="the boards behind the links: python (their C logic through ctypes, "
                   "default) or firmware (both AVR ELFs in simavr, byte-timed UARTs, the "
                   "BL-Ctrl bus; needs gcc-avr, avr-libc, simavr, libsimavr-dev, libelf-dev); "
                   + boards_note)


def _load_params(path):
    from holofc.params import ParamError, load_params

    try:
        return load_params(path)
    except ParamError as exc:
        raise SystemExit(f"holofc: {exc}") from None


def cmd_sim(args, params) -> int:
    from holofc.sim.plant.closed_loop import SimConfig, run_sim

    if (args.scenario is None) == (args.trajectory is None):
        raise SystemExit("holofc: sim needs a scenario (hover, rotate, eight) or "
                         "--trajectory FILE, not both")
    if args.attitude is not None and args.scenario != "hover":
        raise SystemExit("holofc: --attitude applies to the hover scenario only")
    traj = None
    if args.trajectory is not None:
        from holofc.control.trajfile import TrajectoryFileError, load

        try:
            traj = load(args.trajectory)
        except TrajectoryFileError as exc:
            raise SystemExit(f"holofc: {exc}") from None
    if args.mode == "ideal" and (args.servo_rate or args.servo_delay is not None):
        raise SystemExit("holofc: --servo-rate/--servo-delay apply to --mode realistic "
                         "(the ideal mode has no servo model)")
    if args.mode == "ideal" and args.realism != "datasheet":
        raise SystemExit("holofc: --realism applies to --mode realistic (the ideal mode has "
                         "no plant mismatch)")
    from holofc.params import ParamError
    from holofc.sim.plant.realism import load_realism

    try:
        realism = load_realism(args.realism)
    except ParamError as exc:
        raise SystemExit(f"holofc: {exc}") from None
    cfg = SimConfig(scenario=args.scenario or "trajectory", trajectory=traj,
                    mode=args.mode, duration_s=args.duration,
                    realism=realism if args.mode == "realistic" else "datasheet",
                    servo_rate_hz=args.servo_rate,
                    servo_delay_s=None if args.servo_delay is None else args.servo_delay / 1e3,
                    nullspace=not args.no_nullspace, attitude=args.attitude, seed=args.seed,
                    progress=True)
    result = run_sim(cfg, params)
    if args.out:
        from holofc.sim.plant.figures import write_outputs

        paths = write_outputs(result, args.out, args.format)
        if not args.json:
            for path in paths:
                print(f"wrote {path}")
    s = result.summary
    if args.json:
        print(json.dumps(s, default=float))
    else:
        e, r = s["position_error_m"], s["orientation_error_rad"]
        real = f", realism {s['realism']}" if s.get("realism") else ""
        print(f"{s['scenario']} ({s['mode']}{real}), {s['duration_s']:.1f} s, "
              f"{'stable' if s['stable'] else 'UNSTABLE: ' + str(s['unstable_reason'])}")
        print(f"  position error  mean {e['mean'] * 1e3:.4g} mm  max {e['max'] * 1e3:.4g} mm")
        print(f"  orientation err max roll {r['max_roll']:.4f}  pitch {r['max_pitch']:.4f}  "
              f"yaw {r['max_yaw']:.4f} rad")
        print(f"  mean spin (last 1 s) {s['mean_spin_rad_s']:.1f} rad/s   H {s['H_final']:.4g}")
        print(f"  wall {s['wall_time_s']:.2f} s, {s['realtime_factor']:.1f}x real time")
    return 0 if s["stable"] else 3


def cmd_bench(args, params) -> int:
    import time

    from holofc.bench import run_bench

    t0 = time.monotonic()

    def say(msg: str) -> None:   # progress on stderr, the report on stdout
        print(f"[bench {time.monotonic() - t0:6.1f} s] {msg}", file=sys.stderr, flush=True)

    say("timing the controller and plant steps, the offline eights")
    res = run_bench(params, steps=args.steps, duration_s=args.duration,
                    compare=args.compare and not args.no_compare, ticks=not args.no_ticks,
                    tick_duration_s=args.tick_duration, tick_sample=args.tick_sample,
                    daemon=not args.no_daemon, daemon_window_s=args.daemon_window,
                    sim_count=args.sim_count, progress=say)
    say("done")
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
        fr = r.get("first_run_0_2s_wall_s", {})
        print(f"  real-time factor ideal eight {rt['ideal_eight']:.1f}x, realistic eight "
              f"{rt['realistic_eight']:.1f}x ({res['duration_s']:.0f} s each, after a 0.2 s "
              f"run of each: {fr.get('ideal_eight', math.nan):.2f} s and "
              f"{fr.get('realistic_eight', math.nan):.2f} s wall)")
        ti = r.get("tick_instructions")
        if ti:
            print(f"  core tick        mean {ti['mean'] / 1e3:.1f}k  p50 {ti['p50'] / 1e3:.1f}k  "
                  f"p99 {ti['p99'] / 1e3:.1f}k instructions ({ti['ticks']} FLYING ticks, "
                  f"{ti['sampled']} on their own)")
        dt = r.get("daemon_tick_instructions")
        if dt:
            print(f"  whole daemon     mean {dt['mean'] / 1e3:.1f}k  p50 {dt['p50'] / 1e3:.1f}k  "
                  f"p99 {dt['p99'] / 1e3:.1f}k instructions per tick, every thread "
                  f"({r['daemon_count']['window_ticks']} FLYING ticks, {dt['sampled']} on "
                  "their own); of it:")
            for name, v in r["daemon_sections"].items():
                print(f"    {name:14s} {v / 1e3:8.1f}k")
        si = r.get("sim_instructions")
        if si:
            i, k = si["ideal_eight"], si["realistic_eight"]
            print(f"  offline sim      ideal eight {i['per_sim_second'] / 1e6:.1f}M, realistic "
                  f"eight {k['per_sim_second'] / 1e6:.1f}M instructions per simulated s "
                  f"(steady; set-up {i['setup'] / 1e6:.0f}M and {k['setup'] / 1e6:.0f}M)")
        tm = r.get("tick_memory")
        if tm:
            print(f"  core tick        {tm['alloc_blocks_per_tick']['mean']:.1f} blocks "
                  f"allocated, {tm['net_blocks_per_tick']['mean']:+.2f} net, "
                  f"{tm['gc_collections_flying']} GC collections in "
                  f"{tm['flying_ticks']} FLYING ticks")
            ret = tm.get("retained") or {}
            if "blocks" in ret:
                print(f"  core memory      {ret['blocks']:+d} blocks ({ret['bytes']:+d} bytes) "
                      f"retained over {ret['flying_ticks_between']} FLYING ticks")

    show(res, "compiled inner loops (holofc._native)" if res["native"]
         else "Python (numpy) paths (holofc._native not in use)")
    if "python_paths" in res:
        show(res["python_paths"], "Python (numpy) paths, same run")
        sp = res["speedup"]
        print(f"  ratio: controller {sp['controller_step_p50']:.1f}x, plant "
              f"{sp['plant_step_p50']:.1f}x, ideal eight {sp['ideal_eight']:.1f}x, "
              f"realistic eight {sp['realistic_eight']:.1f}x")
    tf = res.get("tick_flight")
    if tf and not tf["instructions_counted"]:
        print("instructions not counted: valgrind (Debian package) and holofc._probe "
              "built with valgrind/callgrind.h are needed")
    print(f"load average at start {res['loadavg']}; {res['bench_wall_s']:.0f} s")
    return 0


def cmd_params(args, params) -> int:
    from holofc.params import params_to_toml

    if args.check:
        params = _load_params(args.check)
    print(params_to_toml(params))
    return 0


#: verb -> "module:function"; each handler(args, params) -> exit code, with finished
#: arguments (STYLE 11), imported only when its verb runs
COMMANDS: dict[str, str] = {
    "sim": "holofc.cli:cmd_sim", "bench": "holofc.cli:cmd_bench",
    "params": "holofc.cli:cmd_params", "param": "holofc.ground.cli:cmd_param",
    "cmd": "holofc.ground.cli:cmd_cmd", "top": "holofc.ground.cli:cmd_top",
    "view": "holofc.ground.cli:cmd_view", "plot": "holofc.ground.cli:cmd_plot",
    "demo": "holofc.ground.cli:cmd_demo", "emulate": "holofc.sim.world.emulate:cmd_emulate",
    "run": "holofc.daemon.cli:cmd_run", "replay": "holofc.daemon.replay:cmd_replay",
    "campaign": "holofc.sim.campaign.campaign:cmd_campaign",
    "plan": "holofc.ground.plan:cmd_plan", "fly": "holofc.ground.cli:cmd_fly",
    "sweep": "holofc.sim.campaign.sweep:cmd_sweep",
}

#: Modules that bring verbs of their own: register(subparsers) -> {name: handler}. New
#: verbs belong in build_parser() above; this hook is for work in progress elsewhere.
SUBCOMMAND_MODULES: tuple[str, ...] = ()


def _register_modules(sub) -> dict:
    import importlib

    handlers = {}
    for name in SUBCOMMAND_MODULES:
        handlers.update(importlib.import_module(name).register(sub))
    return handlers


def _handler(command: str, extra: dict):
    if command in extra:
        return extra[command]
    import importlib

    mod, fn = COMMANDS[command].split(":")
    return getattr(importlib.import_module(mod), fn)


def _settle_params(parser, args) -> None:
    """--params before or after the verb: one file, the same meaning (the verb's)."""
    after = getattr(args, "params_after", None)
    if after is not None:
        if args.params is not None and args.params != after:
            parser.error(f"--params given twice ({args.params} before the verb, {after} "
                         "after it): give it once")
        args.params = after
    # the daemon's and replay's own names for it
    if args.command == "run":
        args.run_params = args.params
    elif args.command == "replay":
        args.replay_params = args.params


def _local_defaults(args) -> None:
    """Zenoh endpoints nobody gave: the daemon's private Unix socket (holofc.io.zenoh_session),
    for the emulator as for the ground tools (which look it up themselves)."""
    if args.command == "emulate" and not (args.zenoh_connect or args.zenoh_listen
                                          or args.zenoh_config):
        from holofc.io.zenoh_session import local_endpoint

        args.zenoh_connect = [local_endpoint(create=False)]


def _verb_of(argv: list[str]) -> str | None:
    """The verb of a command line before it is parsed (global options skipped)."""
    it = iter(argv)
    for a in it:
        if a == "--params":
            next(it, None)
        elif not a.startswith("-"):
            return a
    return None


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    verb = _verb_of(argv)
    if verb == "run":
        # before numpy loads: BLAS on the loop's thread only. The tick's matrices are 6 x 8
        # at most; OpenBLAS's own threads would only spin and take CPU from the loop
        for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
            os.environ.setdefault(var, "1")
    try:  # the environment's choice of inner loops, refused before anything runs
        from holofc import native  # noqa: F401
    except ValueError as exc:
        print(f"holofc: {exc}", file=sys.stderr)
        return 2
    # the daemon's process builds only its own verb: the others' options import the
    # emulator, the ground tools and scipy with them (holofc run loads none of those)
    parser = build_parser(run_only=verb == "run")
    extra = _register_modules(parser._subparsers._group_actions[0])  # type: ignore[union-attr]
    args = parser.parse_args(argv)
    _settle_params(parser, args)
    _local_defaults(args)
    if args.command == "params":
        print("holofc params is deprecated: use `holofc param defaults` (print the built-in "
              "parameters) or `holofc param check FILE`", file=sys.stderr)
    # replay's --params are the ones to fly instead (the flight's own otherwise); run
    # loads its own (the config may name them; a refusal is its exit code 2)
    params = _load_params(None if args.command in ("replay", "run") else args.params)
    if getattr(args, "controller", "holofc") != "holofc":  # sim, sweep: --controller paper
        from holofc.params import controller_design

        params = controller_design(params, args.controller)
    try:
        return _handler(args.command, extra)(args, params)
    except KeyboardInterrupt:
        print("holofc: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
