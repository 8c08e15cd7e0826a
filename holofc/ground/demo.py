"""`holofc demo`: emulated boards, the daemon and a ground client, one flight end to end.

Flow (progress on stderr, timings in the report):

  1. a ground Zenoh session listening on a free loopback port P_g and connecting to the
     daemon's P_d (peers do not relay between other peers, so the emulator, whose truth
     only the demo reads, connects to both);
  2. `holofc emulate` on two pty paths in the run directory, connecting to P_d and P_g;
     ready when both paths exist and its emulator/status reaches the ground session;
  3. `holofc run --config` with a generated config (those ptys, listening on P_d, the
     flight log in the run directory, no real-time privileges needed);
     ready when cmd/status answers and telemetry shows both links up and mocap fresh;
  4. arm (retried while the daemon's arming checks refuse, reason printed), fly the
     scenario, follow the phases until the daemon reports the landing (FLYING -> ARMED),
     disarm, take the flight's telemetry/summary;
  5. stop the daemon, then the emulator (SIGTERM to each process group, SIGKILL after a
     grace period), and compare the emulator's truth with the daemon's reference.

Children run in their own sessions (process groups), are killed by the kernel if the
demo dies (PR_SET_PDEATHSIG), and are stopped by atexit and on SIGTERM/SIGHUP/Ctrl-C.
A child that exits early or a step that times out ends the demo with what failed and
the child's last stderr lines.
"""

from __future__ import annotations

import atexit
import contextlib
import importlib.util
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from holofc.ground.client import (
    GroundClient,
    GroundError,
    NoReplyError,
    RefusedError,
    UsageError,
    open_ground_session,
)
from holofc.io.steal import StealMeter
from holofc.io.zenoh_session import keys, local_endpoint
from holofc.sim.world.fw_world import BOARDS, FW_CMD_TIMEOUT_MS
from holofc.verdicts import ATTITUDE_LIMIT_RAD, DEFAULT_DURATION_S, TRACKING_LIMIT_M

__all__ = ["DemoConfig", "DemoError", "run_demo", "format_report", "json_safe", "DEMO_SCENARIOS",
           "missing_components", "failed_checks"]

DEMO_SCENARIOS = ("hover", "rotate", "eight")
# Mission segments around the scenario with the daemon's [mission] defaults: idle 2,
# take-off 4, settle 2, clock ramp 4 (added to the scenario), return 4, land 4, s.
MISSION_OVERHEAD_S = 2 + 4 + 2 + 4 + 4 + 4
LANDING_MARGIN_S = 30.0      # beyond the expected flight time before the demo gives up
GRACE_S = 10.0               # SIGTERM to SIGKILL: the daemon closes its flight log meanwhile
MOCAP_FRESH_MS = 50.0        # "mocap fresh" for readiness: 10 periods at 200 Hz
# The machine took a CPU away (CPU steal, holofc.io.steal) or stopped the daemon and the
# emulator alike for this long: a failsafe that followed was the failsafe doing its job
MACHINE_STALL_MS = 50.0
# --shared-machine: the bounds a stall of a shared, non-real-time machine trips (this VM:
# 50-160 ms, CPU steal), widened so that the demo tests the flight, not the machine; the
# deployed bounds (docs/operations.md) are tested on an injected clock
SHARED_MACHINE_FAILSAFE = {"overrun_ticks": 100, "imu_stale_s": 0.2, "mocap_stale_s": 0.3,
                           "uc_timeout_s": 0.3, "uc_board_timeout_s": 0.3}
SHARED_MACHINE_UC_TIMEOUT_MS = 300   # the emulated board's, with failsafe.uc_timeout_s
# the two of them the firmware's board cannot follow (its timeout is in the ELF)
SHARED_MACHINE_UC_KEYS = ("uc_timeout_s", "uc_board_timeout_s")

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


class DemoError(Exception):
    """The demo failed; the message says which step, and the child's last stderr lines."""

    exit_code = 1


def missing_components() -> list[str]:
    """Modules the demo needs that are not installed (the daemon, the emulator)."""
    need = {"holofc.daemon.cli": "the daemon (holofc run)",
            "holofc.sim.world.emulate": "the emulator (holofc emulate)"}
    out = []
    for mod, what in need.items():
        try:
            found = importlib.util.find_spec(mod) is not None
        except (ImportError, ValueError):
            found = False
        if not found:
            out.append(f"{what}: module {mod} missing")
    return out


@dataclass
class DemoConfig:
    scenario: str = "eight"
    duration_s: float | None = None     # None: DEFAULT_DURATION_S[scenario]
    keep_dir: str | None = None         # keep config, stderr logs, flight log, figures here
    vehicle: str = "holo1"
    params_path: str | None = None      # parameter file for daemon and emulator
    progress: bool = True
    ready_timeout_s: float = 30.0       # each start-up step
    arm_timeout_s: float = 15.0         # arming retried while checks refuse
    seed: int = 0
    extra_emulator_args: tuple[str, ...] = ()
    # Real-time scheduling for the daemon (FIFO 50, Zenoh 40) and the emulator (45), as
    # deployed: None = when this process may (root, CAP_SYS_NICE or RLIMIT_RTPRIO). On a
    # loaded machine without it the loop overruns and the daemon lands on a failsafe.
    rt: bool | None = None
    # [failsafe] overrides for the daemon's config (validated by the daemon when it starts)
    failsafe: dict = field(default_factory=dict)
    # The daemon on a CPU of its own, the emulated world (emulator, this ground client) on
    # the others, as on the vehicle, where the flight computer runs the daemon alone.
    # Off by default: on the 2-CPU VM it did not shorten the tick and lengthened the
    # period error's tail (docs/operations.md, "The tick"). None = when 2+ CPUs allowed.
    pin_cpus: bool | None = False
    # Widen the bounds a machine stall trips (SHARED_MACHINE_FAILSAFE; `failsafe` still wins)
    shared_machine: bool = False
    # "ros2": the daemon takes mocap from a ROS 2 PoseStamped topic (rmw_zenoh keys, CDR),
    # which this process publishes from the emulator's poses as a ROS 2 mocap node would
    # (holofc.ground.mocap_relay); the daemon publishes its pose, TF and state as ROS 2 too
    mocap: str = "holofc"
    ros2_mocap_topic: str = "/mocap/holo1/pose"
    # a Foxglove live view (holofc.ground.view) on this port beside the flight; None: none
    view_port: int | None = None
    # the boards behind the ptys (holofc emulate --boards): "python" or "firmware" (both
    # ELFs in simavr, whose command timeout is the firmware's 100 ms: --shared-machine
    # cannot widen it)
    boards: str = "python"
    # cyclictest (rt-tests) beside the flight with the daemon's period, policy, priority and
    # CPUs: the daemon's timing as ratios to this machine's floor (holofc.io.cyclictest)
    baseline: bool = False
    # the realism profile the emulated boards fly (holofc.sim.plant.realism; None: datasheet)
    realism: str | None = None
    # a trajectory file's text flown instead of the scenario (holofc fly; scenario is then
    # "trajectory", the phase it flies in)
    trajectory: str | None = None

    def __post_init__(self) -> None:
        if self.trajectory is not None:
            from holofc.control.trajfile import TrajectoryFileError, parse_csv

            try:
                self._trajectory_s = float(parse_csv(self.trajectory).t_s[-1])
            except TrajectoryFileError as exc:
                raise UsageError(str(exc)) from None
            self.scenario = "trajectory"
            if self.duration_s is not None:
                raise UsageError("--duration applies to scenarios (a trajectory file has "
                                 "its own times)")
        elif self.scenario not in DEMO_SCENARIOS:
            raise UsageError(f"scenario {self.scenario!r}: one of {', '.join(DEMO_SCENARIOS)}")
        if self.duration_s is not None and not (math.isfinite(self.duration_s)
                                                and 0 < self.duration_s <= 600):
            raise UsageError(f"duration {self.duration_s!r} s: must be in (0, 600]")
        try:
            keys(self.vehicle)
        except ValueError as exc:
            raise UsageError(str(exc)) from None
        if self.params_path is not None and not Path(self.params_path).is_file():
            raise UsageError(f"params file {self.params_path}: no such file")
        if self.mocap not in ("holofc", "ros2"):
            raise UsageError(f"mocap {self.mocap!r}: holofc or ros2")
        if self.view_port is not None and not 0 <= self.view_port <= 65535:
            raise UsageError(f"view port {self.view_port}: must be in [0, 65535]")
        if self.realism is not None:
            from holofc.sim.plant.realism import load_realism

            try:
                load_realism(self.realism)
            except ValueError as exc:   # ParamError naming the profile or the field
                raise UsageError(str(exc)) from None
        if self.boards not in BOARDS:
            raise UsageError(f"boards {self.boards!r}: one of {', '.join(BOARDS)}")
        board_timeout = self.daemon_failsafe.get("uc_board_timeout_s", FW_CMD_TIMEOUT_MS / 1e3)
        if self.boards == "firmware" and board_timeout != FW_CMD_TIMEOUT_MS / 1e3:
            raise UsageError(f"--failsafe uc_board_timeout_s={board_timeout}: the firmware's "
                             f"command timeout is {FW_CMD_TIMEOUT_MS / 1e3:g} s "
                             "(UC_CMD_TIMEOUT_MS, in the ELF)")
        if self.pin_cpus and len(os.sched_getaffinity(0)) < 2:
            raise UsageError(f"--pin on needs 2 CPUs; this process may use only "
                             f"{sorted(os.sched_getaffinity(0))}")

    @property
    def daemon_failsafe(self) -> dict:
        """The [failsafe] overrides the daemon flies with (the firmware's board keeps its
        100 ms command timeout: the shared machine's wider uC timeouts are left out)."""
        if not self.shared_machine:
            return dict(self.failsafe)
        shared = dict(SHARED_MACHINE_FAILSAFE)
        if self.boards == "firmware":
            for k in SHARED_MACHINE_UC_KEYS:
                del shared[k]
        return {**shared, **self.failsafe}

    @property
    def emulator_args(self) -> tuple[str, ...]:
        shared = (("--uc-timeout-ms", str(SHARED_MACHINE_UC_TIMEOUT_MS))
                  if self.shared_machine and self.boards == "python" else ())
        boards = ("--boards", self.boards) if self.boards != "python" else ()
        realism = ("--realism", self.realism) if self.realism is not None else ()
        return boards + realism + shared + self.extra_emulator_args  # an extra argument wins

    @property
    def use_rt(self) -> bool:
        if self.rt is not None:
            return self.rt
        from holofc.io.rt import can_use_fifo

        return can_use_fifo()

    def cpu_plan(self) -> tuple[tuple[int, ...], tuple[int, ...]]:
        """(daemon CPUs, world CPUs); both () when not pinned."""
        allowed = sorted(os.sched_getaffinity(0))
        if self.pin_cpus is False or len(allowed) < 2:
            return (), ()
        return (allowed[-1],), tuple(allowed[:-1])

    @property
    def scenario_s(self) -> float:
        if self.trajectory is not None:
            return self._trajectory_s
        return self.duration_s if self.duration_s is not None else DEFAULT_DURATION_S[
            self.scenario]

    @property
    def expected_flight_s(self) -> float:
        return self.scenario_s + MISSION_OVERHEAD_S


# -- children -----------------------------------------------------------------------------


def _endpoints(run) -> tuple[str, str]:
    """The daemon's and the ground session's Unix sockets: in the run directory, or in a
    private temporary directory when its path is too long for a socket (--keep DIR). Only
    this user can connect (holofc.io.zenoh_session: the sockets are made 0600)."""
    d = run.run_dir
    if len(str(d / "ground.sock")) > 100:
        d = Path(tempfile.mkdtemp(prefix="holofc-demo-z-"))
        run.extra_dirs.append(d)
    return (local_endpoint(d, "daemon.sock", create=False),
            local_endpoint(d, "ground.sock", create=False))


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


# -- what the ground session hears ----------------------------------------------------------


class Observer:
    """Everything the demo subscribes to, stored by the Zenoh threads (append is atomic)."""

    def __init__(self, session, vehicle: str):
        from holofc.sim.world.emulate import decode_truth, status_key, truth_key

        self._decode_truth = decode_truth
        k = keys(vehicle)
        self.states: list[tuple[float, dict]] = []     # (receive monotonic s, telemetry)
        self.events: list[dict] = []
        self.summaries: list[dict] = []
        self.truth: list = []                          # holofc.sim.world.emulate.Truth
        self.emu_status: dict | None = None
        self.bad = {"state": 0, "event": 0, "summary": 0, "truth": 0, "status": 0}
        self._subs = [
            session.declare_subscriber(k.telemetry("state"), self._json("state", self._state)),
            session.declare_subscriber(k.telemetry("event"),
                                       self._json("event", self.events.append)),
            session.declare_subscriber(k.telemetry("summary"),
                                       self._json("summary", self.summaries.append)),
            session.declare_subscriber(truth_key(vehicle), self._on_truth),
            session.declare_subscriber(status_key(vehicle),
                                       self._json("status", self._set_status)),
        ]

    def _json(self, what: str, store):
        def cb(sample) -> None:
            try:
                obj = json.loads(sample.payload.to_bytes())
            except (ValueError, UnicodeDecodeError):
                obj = None
            if not isinstance(obj, dict):
                self.bad[what] += 1
                return
            store(obj)
        return cb

    def _state(self, obj: dict) -> None:
        self.states.append((time.monotonic(), obj))

    def _set_status(self, obj: dict) -> None:
        self.emu_status = obj

    def _on_truth(self, sample) -> None:
        try:
            self.truth.append(self._decode_truth(sample.payload.to_bytes()))
        except ValueError:
            self.bad["truth"] += 1

    @property
    def latest(self) -> dict | None:
        return self.states[-1][1] if self.states else None

    def close(self) -> None:
        for s in self._subs:
            with contextlib.suppress(Exception):
                s.undeclare()


# -- the run -------------------------------------------------------------------------------


class _Progress:
    def __init__(self, enabled: bool):
        self.enabled = enabled
        self.t0 = time.monotonic()

    def __call__(self, msg: str) -> None:
        if self.enabled:
            print(f"[demo {time.monotonic() - self.t0:6.1f} s] {msg}", file=sys.stderr,
                  flush=True)

    @property
    def elapsed_s(self) -> float:
        return time.monotonic() - self.t0


# Without --params the daemon flies the gains the offline realistic simulation flies on
# the same plant (Sect. V-B, GAIN_PRESETS["realistic"]); the built-in default preset is the
# ideal-actuator one of Sect. V-A, which the servo delay and noise of the emulated boards
# excite into a ~1.7 Hz roll/pitch oscillation (e_R ~0.13 rad instead of ~0.07 rad).
DEMO_PARAMS_TOML = ('# generated by holofc demo: the realistic gains (Sect. V-B), as '
                    '`holofc sim --mode realistic`\n[controller]\ngains_preset = "realistic"\n')


def _daemon_params(cfg: DemoConfig, run_dir: Path) -> str:
    if cfg.params_path:
        return str(Path(cfg.params_path).resolve())
    path = run_dir / "params.toml"
    path.write_text(DEMO_PARAMS_TOML)
    return str(path)


def _daemon_config(cfg: DemoConfig, run_dir: Path, imu: Path, uc: Path, endpoint: str,
                   rt: bool = False) -> str:
    params = _daemon_params(cfg, run_dir)
    return "\n".join([
        "# generated by holofc demo: emulated boards on ptys, Zenoh on Unix sockets of this "
        "user's, no RT rights",
        "[daemon]", f"vehicle = {json.dumps(cfg.vehicle)}", f"params = {json.dumps(params)}",
        f"params_save = {json.dumps(str(run_dir / 'params_saved.toml'))}",
        "[serial.imu]", f"path = {json.dumps(str(imu))}",
        "[serial.uc]", f"path = {json.dumps(str(uc))}",
        "[zenoh]", f"listen = [{json.dumps(endpoint)}]",
        *([f"mocap_topic = {json.dumps(cfg.ros2_mocap_topic)}"] if cfg.mocap == "ros2" else []),
        *(["ros2 = true"] if cfg.mocap == "ros2" else []),
        "[log]", f"dir = {json.dumps(str(run_dir / 'log'))}",
        # RT as deployed when permitted; else none (a refusal would only be printed).
        "[rt]", f"lock_memory = {'true' if rt else 'false'}",
        f"fifo_priority = {50 if rt else 0}", f"zenoh_fifo_priority = {40 if rt else 0}",
        *(["[failsafe]"] + [f"{k} = {json.dumps(v)}" for k, v in failsafe.items()]
          if (failsafe := cfg.daemon_failsafe) else []),
        "",
    ])


@dataclass
class _Run:
    cfg: DemoConfig
    say: _Progress
    run_dir: Path
    children: list[Child] = field(default_factory=list)
    marks: dict[str, float] = field(default_factory=dict)
    rt: bool = False
    daemon_cpus: tuple[int, ...] = ()
    world_cpus: tuple[int, ...] = ()
    steal: StealMeter = field(default_factory=StealMeter)   # over the flight
    steal_report: dict | None = None
    baseline: dict | None = None                            # cyclictest's, --baseline
    daemon_proc: dict | None = None                         # /proc's view of the daemon
    extra_dirs: list[Path] = field(default_factory=list)    # removed at the end
    closers: list = field(default_factory=list)             # the relay's, the view's close
    relay: Any = None                                       # holofc.ground.mocap_relay
    view: Any = None                                        # holofc.ground.view.View
    ros2_out: Any = None                                    # _Ros2Watch

    def check_children(self, step: str) -> None:
        for c in self.children:
            if not c.alive:
                raise DemoError(f"{step}: {c.died_message()}")

    def wait_for(self, step: str, pred, timeout_s: float, period_s: float = 0.05,
                 detail=lambda: ""):
        t_end = time.monotonic() + timeout_s
        while True:
            self.check_children(step)
            got = pred()
            if got:
                return got
            if time.monotonic() > t_end:
                more = detail()
                tails = "\n".join(f"  {c.name} stderr:\n{c.tail(8)}" for c in self.children)
                raise DemoError(f"{step}: timed out after {timeout_s:g} s"
                                f"{'; ' + more if more else ''}\n{tails}")
            time.sleep(period_s)

    def mark(self, name: str) -> None:
        self.marks[name] = round(self.say.elapsed_s, 2)


def _links_up(tel: dict) -> bool:
    links = tel.get("links")
    if not isinstance(links, dict):
        return False
    ups = [v.get("up") for v in links.values() if isinstance(v, dict) and "up" in v]
    return bool(ups) and all(ups)


def _mocap_age_ms(tel: dict) -> float:
    age = (tel.get("mocap") or {}).get("age_ms") if isinstance(tel.get("mocap"), dict) else None
    return float(age) if isinstance(age, int | float) and age is not None else math.inf


def _ready_detail(obs: Observer):
    def detail() -> str:
        tel = obs.latest
        if tel is None:
            return "no telemetry/state received from the daemon"
        return (f"last telemetry: state {tel.get('state')}, links "
                f"{json.dumps(tel.get('links'))[:300]}, mocap {json.dumps(tel.get('mocap'))}")
    return detail


def run_demo(cfg: DemoConfig) -> dict:
    """Fly cfg.scenario end to end; the report (DemoError on any failure)."""
    missing = missing_components()
    if missing:
        raise DemoError("cannot run: " + "; ".join(missing))
    say = _Progress(cfg.progress)
    if cfg.keep_dir:
        run_dir = Path(cfg.keep_dir).resolve()
        run_dir.mkdir(parents=True, exist_ok=True)
    else:
        run_dir = Path(tempfile.mkdtemp(prefix="holofc-demo-"))
    run = _Run(cfg, say, run_dir, rt=cfg.use_rt)
    run.daemon_cpus, run.world_cpus = cfg.cpu_plan()
    old_handlers = _install_signal_handlers()
    old_affinity = os.sched_getaffinity(0)
    session = obs = client = None
    failed = True
    try:
        if run.world_cpus:  # this thread and the ground session's threads, made after it
            os.sched_setaffinity(0, run.world_cpus)
        d_ep, g_ep = _endpoints(run)
        say(f"run directory {run_dir}; daemon Zenoh {d_ep}, ground {g_ep}; real-time "
            f"scheduling {'on' if run.rt else 'off'}; "
            + (f"daemon on CPU {_cpus(run.daemon_cpus)}, emulator and ground on CPU "
               f"{_cpus(run.world_cpus)}" if run.daemon_cpus else "CPUs not pinned"))
        session = open_ground_session(connect=d_ep, listen=g_ep)
        obs = Observer(session, cfg.vehicle)
        client = GroundClient(session, cfg.vehicle, d_ep)
        _extras(run, session, client, say)
        report = _fly(run, client, obs, d_ep, g_ep)
        _extras_report(run, report)
        failed = False
    except GroundError as exc:
        raise DemoError(str(exc)) from None
    except KeyboardInterrupt:
        # Ctrl-C / SIGTERM mid-flight: stop the motors now (it is an emulated vehicle)
        # rather than wait for the daemon's shutdown landing (up to 12 s) to end.
        if client is not None:
            with _signals_deferred():
                for name in ("kill", "disarm"):
                    with contextlib.suppress(GroundError):
                        client.command(name, {}, 1.0)
            say("interrupted: motors stopped (kill), disarmed")
        raise
    finally:
        # A second signal must not cut the clean-up short: a Zenoh subscriber left
        # declared keeps its callback thread, and the interpreter then never exits.
        with _signals_deferred():
            if run.steal_report is None:  # the flight did not land: stop the sampler
                run.steal.stop()
            codes = _stop_all(run)
            emu_summary = _emulator_summary(run)
            for x in run.closers:
                with contextlib.suppress(Exception):
                    x()
            if obs is not None:
                obs.close()
            if session is not None:
                with contextlib.suppress(Exception):
                    session.close()
            _restore_signal_handlers(old_handlers)
            with contextlib.suppress(OSError):
                os.sched_setaffinity(0, old_affinity)
            if failed and not cfg.keep_dir:  # what the children wrote is the evidence
                print(f"holofc demo: run directory kept for inspection: {run_dir}",
                      file=sys.stderr)
    try:
        return _finish(report, run, codes, emu_summary, obs)
    finally:
        if not cfg.keep_dir:
            shutil.rmtree(run_dir, ignore_errors=True)
        for d in run.extra_dirs:
            shutil.rmtree(d, ignore_errors=True)


def _finish(report: dict, run: _Run, codes: dict, emu_summary: dict | None,
            obs: Observer) -> dict:
    cfg, say = run.cfg, run.say
    report["exit_codes"] = codes
    if cfg.keep_dir and obs.truth:
        report["truth_path"] = save_truth(run.run_dir / "truth.npz", obs.truth)
    report["emulator"]["summary"] = emu_summary
    report["machine"] = machine_report(report, emu_summary, run.steal_report)
    # The flight log (closed now) has the reference at 500 Hz with R_d: preferred.
    ref = reference_from_log(report["log_path"], cfg.scenario) if report.get("log_path") else None
    if ref is not None:
        report["truth"] = truth_errors(ref, obs.truth, cfg.scenario)
        report["checks"]["tracking_truth"] = _tracking_ok(report["truth"])
        report["checks"]["attitude_truth"] = _attitude_ok(report["truth"])
    _figures(report, cfg, say)
    bad_exit = {k: v for k, v in codes.items() if v != 0}
    report["checks"]["clean_exit"] = not bad_exit
    report["passed"] = all(report["checks"].values())
    report["timing_s"]["total"] = round(say.elapsed_s, 2)
    say(f"done in {say.elapsed_s:.1f} s: {'PASSED' if report['passed'] else 'FAILED'}")
    return report


class _Ros2Watch:
    """The daemon's ROS 2 output as a ROS 2 node would see it: samples on its rmw_zenoh
    keys, each decoded (holofc.protocol.ros2), the ones that do not decode counted."""

    def __init__(self, session, vehicle: str):
        from holofc.io.zenoh_session import ros2_name
        from holofc.protocol import ros2

        v = ros2_name(vehicle)
        self.counts = {"pose": 0, "tf": 0, "state": 0, "bad": 0, "attachments": 0}
        self.last_state = None
        self._ros2 = ros2
        self._subs = [session.declare_subscriber(ros2.topic_key(0, t, typ), self._cb(n))
                      for n, t, typ in (("pose", f"/holofc/{v}/pose", ros2.POSE_STAMPED),
                                        ("tf", "/tf", ros2.TF_MESSAGE),
                                        ("state", f"/holofc/{v}/state",
                                         ros2.DIAGNOSTIC_STATUS))]

    def _cb(self, name: str):
        def cb(sample) -> None:
            data = sample.payload.to_bytes()
            try:
                if name == "pose":
                    self._ros2.decode_pose_stamped(data)
                elif data[:4] != self._ros2.CDR_LE:
                    raise ValueError("not CDR")
                if name == "state":
                    self.last_state = data
                if sample.attachment is not None:
                    self._ros2.decode_attachment(sample.attachment.to_bytes())
                    self.counts["attachments"] += 1
                self.counts[name] += 1
            except ValueError:
                self.counts["bad"] += 1
        return cb

    def close(self) -> None:
        for s in self._subs:
            with contextlib.suppress(Exception):
                s.undeclare()


def _extras(run: _Run, session, client: GroundClient, say: _Progress) -> None:
    """The ROS 2 mocap relay and the daemon's ROS 2 output watch (--mocap ros2), the
    Foxglove view (--view): all on the demo's ground session, which hears everything."""
    cfg = run.cfg
    if cfg.mocap == "ros2":
        from holofc.ground.mocap_relay import MocapRelay

        run.relay = MocapRelay(session, cfg.vehicle, cfg.ros2_mocap_topic)
        run.closers.append(run.relay.close)
        run.ros2_out = _Ros2Watch(session, cfg.vehicle)
        run.closers.append(run.ros2_out.close)
        say(f"ROS 2 mocap: the emulator's poses as geometry_msgs/PoseStamped on "
            f"{cfg.ros2_mocap_topic} (rmw_zenoh keys, CDR); the daemon takes only those")
    if cfg.view_port is not None:
        from holofc.ground.view import LAYOUT_PATH, View, ViewConfig
        from holofc.params import load_params

        vp = load_params(cfg.params_path)  # the vehicle's arm length and spin range
        try:
            run.view = View(session, ViewConfig(vehicle=cfg.vehicle, port=cfg.view_port,
                                                arm_length_m=vp.vehicle.arm_length_m,
                                                wbar_max_rad_s=vp.propeller.wbar_max_rad_s),
                            client=client)
        except (OSError, RuntimeError) as exc:
            raise DemoError(f"--view: cannot serve on port {cfg.view_port}: {exc}") from None
        run.closers.append(run.view.close)
        say(f"Foxglove live view: open connection {run.view.url} (layout {LAYOUT_PATH})")


def _extras_report(run: _Run, report: dict) -> None:
    if run.relay is not None:
        report["ros2"] = {"mocap_relay": run.relay.counters(),
                          "daemon_out": dict(run.ros2_out.counts)}
        report["checks"]["ros2_mocap_flew"] = (run.relay.relayed > 0
                                               and run.ros2_out.counts["pose"] > 0
                                               and run.ros2_out.counts["bad"] == 0)
    if run.view is not None:
        report["view"] = {"url": run.view.url.split("?")[0], "counters": dict(run.view.counters),
                          "last_problem": run.view.last_error}


def _stop_all(run: _Run) -> dict[str, int | None]:
    codes: dict[str, int | None] = {}
    # The daemon first: it closes its flight log while the emulator still answers.
    for c in sorted(run.children, key=lambda c: c.name != "daemon"):
        was_alive = c.alive
        code = c.stop()
        codes[c.name] = code
        if was_alive:
            run.say(f"stopped {c.name} (exit code {code})")
    return codes


def _fly(run: _Run, client: GroundClient, obs: Observer, d_ep: str, g_ep: str) -> dict:
    cfg, say, run_dir = run.cfg, run.say, run.run_dir
    imu, uc = run_dir / "imu.pty", run_dir / "uc.pty"

    # 1. emulated boards
    emu = Child("emulator", holofc_argv(
        ["emulate", "--imu-port", str(imu), "--uc-port", str(uc), "--vehicle", cfg.vehicle,
         "--zenoh-connect", d_ep, "--zenoh-connect", g_ep, "--seed", str(cfg.seed),
         "--status-json", *(["--rt"] if run.rt else []), *cfg.emulator_args],
        cfg.params_path), run_dir, cpus=run.world_cpus)
    run.children.append(emu)
    say(f"emulator started (pid {emu.proc.pid}); waiting for its ptys and status")
    run.wait_for("emulator start-up", lambda: imu.exists() and uc.exists(), cfg.ready_timeout_s)
    run.wait_for("emulator status on Zenoh", lambda: obs.emu_status is not None or obs.truth,
                 cfg.ready_timeout_s,
                 detail=lambda: f"nothing on holofc/{cfg.vehicle}/emulator/* at {g_ep}")
    run.mark("emulator_ready")
    say(f"emulator ready: IMU {imu} , uC {uc}")

    # 2. daemon
    conf_path = run_dir / "daemon.toml"
    conf_path.write_text(_daemon_config(cfg, run_dir, imu, uc, d_ep, rt=run.rt))
    daemon = Child("daemon", holofc_argv(["run", "--config", str(conf_path)]), run_dir,
                   cpus=run.daemon_cpus)
    run.children.append(daemon)
    say(f"daemon started (pid {daemon.proc.pid}); waiting for links up and mocap fresh")

    def status_ok():
        try:
            return client.command("status", {}, 0.5)
        except NoReplyError:
            return None
    st = run.wait_for("daemon start-up (cmd/status)", status_ok, cfg.ready_timeout_s, 0.2)
    say(f"daemon answers: state {st.get('state')}")

    def ready():
        tel = obs.latest
        return (tel is not None and _links_up(tel) and _mocap_age_ms(tel) < MOCAP_FRESH_MS
                and tel.get("state") == "DISARMED")
    run.wait_for("daemon ready (links up, mocap fresh)", ready, cfg.ready_timeout_s,
                 detail=_ready_detail(obs))
    run.mark("daemon_ready")
    say("daemon ready: both links up, mocap fresh")

    # 3. arm (the checks may need a moment: estimate settled, uC board answering)
    t_end = time.monotonic() + cfg.arm_timeout_s
    last_reason = None
    while True:
        run.check_children("arm")
        try:
            client.command("arm", {}, 2.0)
            break
        except RefusedError as exc:
            reason = exc.reply.get("reason")
            if reason != last_reason:
                say(f"arm refused: {reason}; retrying")
                last_reason = reason
            if time.monotonic() > t_end:
                raise DemoError(f"arm: still refused after {cfg.arm_timeout_s:g} s: "
                                f"{reason}") from None
            time.sleep(0.5)
    # The uC board confirms ARM with its next UC_STATUS (10 Hz); fly is refused until then.
    def uc_armed():
        tel = obs.latest or {}
        uc_link = (tel.get("links") or {}).get("uc") if isinstance(tel.get("links"), dict) else {}
        return tel.get("state") == "ARMED" and (uc_link or {}).get("state") == "ARMED"
    run.wait_for("uC board confirming ARM", uc_armed, 5.0, detail=_ready_detail(obs))
    run.mark("armed")
    say("armed (uC board confirms)")

    # 4. fly and follow the flight
    n_events_before = len(obs.events)
    n_summaries_before = len(obs.summaries)
    ct = None
    if cfg.baseline:
        from holofc.io.cyclictest import Cyclictest, CyclictestError

        try:
            ct = Cyclictest(period_us=2000, priority=50 if run.rt else 0,
                            cpus=run.daemon_cpus)
            ct.start()
        except CyclictestError as exc:
            raise DemoError(f"--baseline: {exc}") from None
    if cfg.trajectory is not None:   # the daemon checks it first (~1 s per 50 s of it)
        client.fly_trajectory(cfg.trajectory, 30.0)
    else:
        client.fly(cfg.scenario, cfg.scenario_s, None, 2.0)
    run.steal.start()
    t_fly = time.monotonic()
    proc0 = _proc_cpu_s(daemon.proc.pid)
    run.mark("fly")
    say(f"flying {cfg.scenario} ({cfg.scenario_s:.1f} s of scenario, about "
        f"{cfg.expected_flight_s:.0f} s with take-off and landing)")
    seen = {"flying": False, "failsafe": False}
    last = {"phase": None, "state": None, "t_print": 0.0, "n_events": len(obs.events)}

    def landed():
        # the daemon's events as they come: faults and failsafe decisions name their cause
        for ev in obs.events[last["n_events"]:]:
            if ev.get("kind") not in ("state", "cmd"):
                say(f"daemon event {ev.get('kind')}: {ev.get('detail')}")
        last["n_events"] = len(obs.events)
        tel = obs.latest
        if tel is None:
            return False
        state, phase = tel.get("state"), tel.get("phase")
        if state != last["state"] or phase != last["phase"]:
            say(f"state {state}, phase {phase}")
            last["state"], last["phase"] = state, phase
        now = time.monotonic()
        if now - last["t_print"] > 5.0 and state in ("FLYING", "FAILSAFE"):
            e = tel.get("e_P_W")
            e_mm = (1e3 * math.sqrt(sum(x * x for x in e))
                    if isinstance(e, list) and all(isinstance(x, int | float) for x in e)
                    else math.nan)
            z = (tel.get("p_W") or [None] * 3)[2] if isinstance(tel.get("p_W"), list) else None
            say(f"  {now - t_fly:5.1f} s into the flight: |e_P| {e_mm:.1f} mm, z "
                f"{z if z is None else round(z, 3)} m")
            last["t_print"] = now
        if state == "FLYING":
            seen["flying"] = True
        if state in ("FAILSAFE", "KILLED"):
            seen["failsafe"] = True
        if state == "KILLED":
            return True
        if seen["flying"] and state in ("ARMED", "DISARMED"):
            return True
        # A failsafe landing stays FAILSAFE on the ground: the flight's summary ends it.
        return seen["failsafe"] and len(obs.summaries) > n_summaries_before

    run.wait_for("flight (until landed)", landed, cfg.expected_flight_s + LANDING_MARGIN_S,
                 period_s=0.1, detail=_ready_detail(obs))
    run.mark("landed")
    run.daemon_proc = _proc_report(daemon.proc.pid, proc0, time.monotonic() - t_fly)
    run.steal_report = run.steal.stop()
    if ct is not None:
        run.baseline = ct.stop()
    say(f"landed after {time.monotonic() - t_fly:.1f} s")

    # 5. disarm, summary
    try:
        client.command("disarm", {}, 2.0)
        say("disarmed")
    except RefusedError as exc:
        # ARMED for long after landing disarms by itself (failsafe.armed_idle_s)
        if (obs.latest or {}).get("state") != "DISARMED":
            raise DemoError(f"disarm refused: {exc.reply.get('reason')}") from None
    summary = _flight_summary(run, client, obs, n_summaries_before)
    run.mark("summary")
    truth = truth_errors(reference_from_telemetry(obs.states, cfg.scenario), obs.truth,
                         cfg.scenario)
    events = obs.events[n_events_before:]
    return _report(cfg, summary, truth, events, run, seen, obs)


def _flight_summary(run: _Run, client: GroundClient, obs: Observer, n_before: int) -> dict:
    """The summary the daemon put at the end of the flight, or, if that sample was missed,
    the one it serves on request (a query on the same key)."""
    t_end = time.monotonic() + 3.0
    while len(obs.summaries) <= n_before and time.monotonic() < t_end:
        run.check_children("telemetry/summary")
        time.sleep(0.05)
    if len(obs.summaries) > n_before:
        return obs.summaries[-1]
    reply = client.query(client.keys.telemetry("summary"), {}, 5.0)
    if not isinstance(reply, dict) or reply.get("ok") is False or "scenario" not in reply:
        raise DemoError(f"no flight summary: telemetry/summary answered "
                        f"{json.dumps(reply)[:300]}")
    run.say("summary taken by query (the put was not received)")
    return reply


def _proc_cpu_s(pid: int) -> float | None:
    """utime + stime of a process from /proc (every thread), in s; None if unreadable."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError, IndexError):
        return None


def _proc_report(pid: int, cpu0_s: float | None, flight_s: float) -> dict:
    """The daemon over the flight as /proc saw it from outside: its CPU time per 2 ms of
    the flight (every thread; /proc counts in clock ticks, 10 ms, hence a whole flight)
    and its memory at the landing, beside the daemon's own cpu_per_tick_us."""
    from holofc.io.rt import memory_mb

    cpu1 = _proc_cpu_s(pid)
    per = ((cpu1 - cpu0_s) / (flight_s * 500.0) * 1e6
           if cpu0_s is not None and cpu1 is not None and flight_s > 0 else None)
    return {"cpu_per_2ms_us": per, "flight_s": flight_s,
            "memory_mb": memory_mb(f"/proc/{pid}/status")}


def machine_report(report: dict, emu_summary: dict | None, steal: dict | None) -> dict:
    """What the machine did to the flight: each process's longest wake-up delay (ms: the
    daemon's worst period error, the emulator's worst timer lateness) and the CPU steal
    over the flight (holofc.io.steal). `stalled`: a CPU was taken away for MACHINE_STALL_MS
    within 0.2 s, or both processes woke that late; a failsafe that followed (overrun, a
    stale link, the uC board's timeout) is then the failsafe doing its job."""
    d = (report.get("loop_period_error_us") or {}).get("max")
    e = ((emu_summary or {}).get("ticks") or {}).get("max_lateness_us")
    delays = {"daemon": float(d) / 1e3 if isinstance(d, (int, float)) else None,
              "emulator": float(e) / 1e3 if isinstance(e, (int, float)) else None}
    windows = (steal or {}).get("max_in_window_ms") or {}
    steal_max = max(windows.values(), default=None)
    both = all(v is not None and v >= MACHINE_STALL_MS for v in delays.values())
    stolen = steal_max is not None and steal_max >= MACHINE_STALL_MS
    return {"wakeup_delay_max_ms": delays, "steal": steal,
            "steal_max_ms": steal_max, "stalled": bool(both or stolen)}


def _cpus(cpus: tuple[int, ...]) -> str:
    return ",".join(map(str, cpus))


def _tracking_ok(truth: dict) -> bool:
    tp = truth.get("position_error_m") or {}
    return isinstance(tp.get("mean"), float) and tp["mean"] < TRACKING_LIMIT_M


def _attitude_ok(truth: dict) -> bool:
    eR = truth.get("orientation_error_rad")
    if not isinstance(eR, dict):
        return True  # not computed (telemetry has no R_d): the note in "truth" says so
    return max(eR.values()) < ATTITUDE_LIMIT_RAD


def baseline_ratios(ct: dict, summary: dict) -> dict:
    """The daemon's flight timing beside cyclictest's in the same run, and their ratios
    (daemon / cyclictest; None where cyclictest's figure is 0 or missing)."""
    late = summary.get("loop_lateness_us") or {}
    per = summary.get("loop_period_error_us") or {}

    def ratio(a, b):
        return (a / b) if isinstance(a, int | float) and isinstance(b, int | float) and b > 0 \
            else None

    return {"cyclictest_us": ct, "daemon_lateness_us": late, "daemon_period_error_us": per,
            "lateness_ratio": {k: ratio(late.get(k), ct.get(k)) for k in ("p50", "p99", "max")},
            "period_error_ratio": {k: ratio(per.get(k), ct.get(k))
                                   for k in ("p50", "p99", "max")}}


def _report(cfg: DemoConfig, summary: dict, truth: dict, events: list[dict], run: _Run,
            seen: dict, obs: Observer) -> dict:
    report: dict[str, Any] = {"scenario": cfg.scenario, "duration_s": cfg.scenario_s}
    report.update(summary)  # the daemon's summary keys, as docs/zenoh_api.md names them
    report["scenario"] = summary.get("scenario", cfg.scenario)
    report["scenario_requested_s"] = cfg.scenario_s  # the daemon's duration_s is the flight's
    report["truth"] = truth
    report["events"] = events
    report["emulator"] = {"status": obs.emu_status, "truth_samples": len(obs.truth),
                          "unparsable": obs.bad}
    m = run.marks
    report["realtime"] = run.rt
    report["boards"] = cfg.boards
    report["shared_machine"] = cfg.shared_machine
    report["failsafe_overrides"] = cfg.daemon_failsafe
    report["cpus"] = {"daemon": list(run.daemon_cpus), "world": list(run.world_cpus)}
    report["params"] = cfg.params_path or "built-in, controller.gains_preset = realistic"
    report["timing_s"] = {"emulator_ready": m.get("emulator_ready"),
                          "daemon_ready": m.get("daemon_ready"),
                          "armed": m.get("armed"),
                          "flight": (round(m["landed"] - m["fly"], 2)
                                     if "landed" in m and "fly" in m else None)}
    if cfg.keep_dir:
        report["run_dir"] = str(run.run_dir)
    failsafe = summary.get("failsafe_events")
    n_failsafe = (failsafe if isinstance(failsafe, int) else
                  len(failsafe) if isinstance(failsafe, list) else None)
    report["checks"] = {
        "flew_and_landed": bool(seen["flying"]) and not seen["failsafe"],
        "no_failsafe": n_failsafe == 0 and not seen["failsafe"],
        "tracking_truth": _tracking_ok(truth),
        "attitude_truth": _attitude_ok(truth),
    }
    if run.baseline is not None:
        report["baseline"] = baseline_ratios(run.baseline, summary)
    report["daemon_proc"] = run.daemon_proc
    return report


def _emulator_summary(run: _Run) -> dict | None:
    """The emulator's own accounting (--status-json prints it on exit), if it printed one."""
    for c in run.children:
        if c.name != "emulator":
            continue
        try:
            text = c.stdout_path.read_text(errors="replace").strip().splitlines()
            return json.loads(text[-1]) if text else None
        except (OSError, ValueError):
            return None
    return None


def _figures(report: dict, cfg: DemoConfig, say: _Progress) -> None:
    """With --keep: the paper-style figures of the flight log next to it."""
    log = report.get("log_path")
    if not cfg.keep_dir:
        report["log_kept"] = False  # the run directory is gone: use --keep DIR to keep it
        return
    report["log_kept"] = bool(log) and Path(log).is_file()
    if not report["log_kept"]:
        return
    from holofc.ground.plot import PlotError, plot_flightlog

    try:
        paths = plot_flightlog(log, str(Path(cfg.keep_dir).resolve() / "figures"),
                               scenario=cfg.scenario)
        report["figures"] = [str(p) for p in paths]
    except PlotError as exc:
        say(f"figures not drawn: {exc}")


# -- truth vs reference -------------------------------------------------------------------


def _vec3(v: Any) -> list[float] | None:
    if isinstance(v, list) and len(v) == 3 and all(isinstance(x, int | float) for x in v):
        return [float(x) for x in v]
    return None


@dataclass
class ReferenceTrack:
    """The daemon's reference over the scenario segment, on CLOCK_MONOTONIC seconds."""

    t_s: np.ndarray
    p_d_W: np.ndarray                  # (n, 3)
    R_d: np.ndarray | None             # (n, 3, 3), or None when the source has no attitude
    source: str


def _R_from_rpy(rpy: np.ndarray) -> np.ndarray:
    """R = R_z(yaw) R_y(pitch) R_x(roll) for each row (the log's and rpy_from_R's order)."""
    from holofc.model.so3 import rot_x, rot_y, rot_z

    return np.array([rot_z(y) @ rot_y(p) @ rot_x(r) for r, p, y in rpy])


def reference_from_log(path: str, scenario: str) -> ReferenceTrack | None:
    """The reference from the daemon's flight log (500 Hz, p_d and R_d, tick times)."""
    from holofc.daemon.logrow import PHASE_CODES
    from holofc.flightlog import read_flightlog

    try:
        log = read_flightlog(path)
        p_d = np.column_stack([log[f"pd_{a}"] for a in "xyz"])
        rpy_d = np.column_stack([log[f"rpyd_{a}"] for a in ("roll", "pitch", "yaw")])
        # the scenario's rows that have a reference: after a failsafe STOP the phase name
        # stays but p_d is NaN, which made every error NaN (reported as null)
        sel = ((log["phase"] == PHASE_CODES[scenario]) & np.all(np.isfinite(p_d), axis=1)
               & np.all(np.isfinite(rpy_d), axis=1))
        p_d, rpy_d = p_d[sel], rpy_d[sel]
    except (OSError, ValueError, KeyError):
        return None
    if sel.sum() < 2:
        return None
    return ReferenceTrack(log.t_ns[sel] / 1e9, p_d, _R_from_rpy(rpy_d), "flight log")


def reference_from_telemetry(states: list[tuple[float, dict]],
                             scenario: str) -> ReferenceTrack | None:
    """The reference from telemetry/state (50 Hz p_d_W), timed by when it arrived here:
    on the loopback that is within a fraction of a millisecond of the tick."""
    rows = [(t_recv, _vec3(tel.get("p_d_W"))) for t_recv, tel in states
            if tel.get("phase") == scenario]
    rows = [r for r in rows if r[1] is not None]
    if len(rows) < 2:
        return None
    return ReferenceTrack(np.array([r[0] for r in rows]), np.array([r[1] for r in rows]),
                          None, "telemetry")


def truth_errors(ref: ReferenceTrack | None, truth: list, scenario: str) -> dict:
    """Errors of the emulator's true pose against the daemon's reference, over the scenario.

    Truth t_ns and the reference's times are both CLOCK_MONOTONIC: p_d is interpolated
    linearly at each truth instant (the reference is C^3 and sampled at 50-500 Hz, so the
    chord error is far below a millimetre); e_R (19) uses the nearest R_d.
    """
    out: dict[str, Any] = {"samples": 0, "position_error_m": None,
                           "orientation_error_rad": None,
                           "reference": None if ref is None else ref.source}
    if ref is None or not truth:
        out["note"] = (f"no {scenario} segment in the daemon's reference" if ref is None
                       else "no truth samples received")
        return out
    t_tr = np.array([s.t_ns / 1e9 for s in truth])
    idx = np.nonzero((t_tr >= ref.t_s[0]) & (t_tr <= ref.t_s[-1]))[0]
    if idx.size == 0:
        out["note"] = "truth and reference times do not overlap"
        return out
    p_tr = np.array([truth[i].p_W for i in idx])
    p_d = np.column_stack([np.interp(t_tr[idx], ref.t_s, ref.p_d_W[:, a]) for a in range(3)])
    e = np.linalg.norm(p_d - p_tr, axis=1)
    out["samples"] = int(idx.size)
    out["position_error_m"] = {"mean": float(e.mean()), "max": float(e.max())}
    if ref.R_d is None:
        out["note"] = "this reference has no attitude: orientation vs truth not computed"
        return out
    from holofc.model.so3 import quat_to_R

    j = np.clip(np.searchsorted(ref.t_s, t_tr[idx]), 0, len(ref.t_s) - 1)
    eR = np.empty((idx.size, 3))
    for n, (i, k) in enumerate(zip(idx, j, strict=True)):
        R, Rd = quat_to_R(truth[i].q_WB), ref.R_d[k]
        E = R.T @ Rd - Rd.T @ R  # (19): e_R = 1/2 [R^T R_d - R_d^T R]_v
        eR[n] = (0.5 * E[2, 1], 0.5 * E[0, 2], 0.5 * E[1, 0])
    m = np.abs(eR).max(axis=0)
    out["orientation_error_rad"] = {"max_roll": float(m[0]), "max_pitch": float(m[1]),
                                    "max_yaw": float(m[2])}
    return out


def save_truth(path: Path, truth: list) -> str:
    """The emulator's truth samples as arrays (t_ns, t_emu_s, p_W, v_W, q_WB, omega_B,
    alpha_rad, wbar_rad_s, uc_state, on_ground), for analysis next to the flight log."""
    np.savez(path, t_ns=np.array([s.t_ns for s in truth], dtype=np.int64),
             t_emu_s=np.array([s.t_emu_s for s in truth]),
             p_W=np.array([s.p_W for s in truth]), v_W=np.array([s.v_W for s in truth]),
             q_WB=np.array([s.q_WB for s in truth]),
             omega_B=np.array([s.omega_B for s in truth]),
             alpha_rad=np.array([s.alpha_rad for s in truth]),
             wbar_rad_s=np.array([s.wbar_rad_s for s in truth]),
             uc_state=np.array([int(s.uc_state) for s in truth]),
             on_ground=np.array([s.on_ground for s in truth]))
    return str(path)


# -- signals --------------------------------------------------------------------------------


def _on_signal(signum, frame):
    raise KeyboardInterrupt(f"signal {signum}")


@contextlib.contextmanager
def _signals_deferred():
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
        _restore_signal_handlers(old)
    if got:
        raise KeyboardInterrupt(f"signal {got[0]}")


def _install_signal_handlers():
    old = {}
    for sig in (signal.SIGTERM, signal.SIGHUP):
        with contextlib.suppress(ValueError):  # not the main thread: atexit still cleans up
            old[sig] = signal.signal(sig, _on_signal)
    return old


def _restore_signal_handlers(old) -> None:
    for sig, h in old.items():
        with contextlib.suppress(ValueError):
            signal.signal(sig, h)


# -- text report ----------------------------------------------------------------------------


def _g(d: Any, *path, fmt="{:.3g}", scale=1.0) -> str:
    for p in path:
        d = d.get(p) if isinstance(d, dict) else None
    if isinstance(d, bool) or not isinstance(d, int | float):
        return "-" if d is None else str(d)
    return fmt.format(d * scale)


def _ratio(cpu: Any) -> str:
    if not isinstance(cpu, dict):
        return "-"
    p, c = cpu.get("process"), cpu.get("core_step")
    ok = all(isinstance(v, int | float) and math.isfinite(v) for v in (p, c)) and c > 0
    return f"{p / c:.1f}x" if ok else "-"


def failed_checks(report: dict) -> list[dict]:
    """[{"check", "reason"}] of the report's failed checks, each reason from the report's
    own figures (what `holofc demo --json` adds, so a tool reads why, not only FAILED)."""
    checks = report.get("checks") or {}
    truth = report.get("truth") or {}
    tp = truth.get("position_error_m") if isinstance(truth.get("position_error_m"), dict) \
        else None
    eR = truth.get("orientation_error_rad")

    def reason(name: str) -> str:
        if name == "flew_and_landed":
            st = report.get("final_state")
            return (f"the flight did not fly and land (final state {st}, failsafe events "
                    f"{report.get('failsafe_events')})")
        if name == "no_failsafe":
            return f"failsafe events: {json.dumps(report.get('failsafe_events'))}"
        if name == "tracking_truth":
            if not tp or not isinstance(tp.get("mean"), float):
                return f"position error vs truth not computed ({truth.get('note', '?')})"
            return (f"mean position error vs truth {tp['mean'] * 1e3:.1f} mm, limit "
                    f"{TRACKING_LIMIT_M * 1e3:.0f} mm")
        if name == "attitude_truth" and isinstance(eR, dict):
            return (f"largest orientation error vs truth {max(eR.values()):.3f} rad, limit "
                    f"{ATTITUDE_LIMIT_RAD} rad")
        if name == "clean_exit":
            bad = {k: v for k, v in (report.get("exit_codes") or {}).items() if v != 0}
            return f"exit codes {json.dumps(bad)} (None: killed after the grace period)"
        if name == "ros2_mocap_flew":
            return f"ROS 2 mocap and output: {json.dumps(report.get('ros2'))}"
        return "see the report's figures"
    return [{"check": k, "reason": reason(k)} for k, v in checks.items() if not v]


def json_safe(obj: Any) -> Any:
    """obj with NaN/inf as null (strict JSON for other tools; the daemon's summary may hold
    NaN for an empty statistic) and numpy scalars as Python numbers."""
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [json_safe(v) for v in obj]
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def firmware_line(fw: dict | None) -> str:
    """One line of the firmware world's counters (holofc emulate's summary["firmware"],
    lockstep's counters["world"])."""
    if not fw:
        return "firmware in simavr (no counters: the emulator printed no summary)"
    sa, ub, ib = fw.get("simavr") or {}, fw.get("uc_board") or {}, fw.get("imu_board") or {}
    n = "{:.0f}"
    return (f"firmware in simavr: main loop max uC {_g(sa, 'uc_loop_max_ms', fmt='{:.2f}')} / "
            f"IMU {_g(sa, 'imu_loop_max_ms', fmt='{:.2f}')} ms (watchdog 30), BL-Ctrl writes "
            f"{_g(sa, 'blctrl_writes', fmt='{:.0f}')}, reads {_g(sa, 'blctrl_reads', fmt='{:.0f}')}"
            f", bus contests {_g(sa, 'bus_contests', fmt='{:.0f}')}; I2C errors uC "
            f"{_g(ub, 'i2c_errors', fmt='{:.0f}')} / IMU {_g(ib, 'i2c_errors', fmt='{:.0f}')}, "
            f"ADC overruns {_g(ib, 'adc_overruns', fmt='{:.0f}')}, uC rx CRC errors "
            f"{_g(ub, 'rx_crc_errors', fmt='{:.0f}')}, watchdog resets uC "
            f"{_g(sa, 'uc_wdt_resets', fmt=n)} / IMU {_g(sa, 'imu_wdt_resets', fmt=n)}")


def format_report(r: dict) -> str:
    t = r.get("truth") or {}
    failed = [k for k, v in (r.get("checks") or {}).items() if not v]
    i = "{:.0f}"
    lines = [
        f"holofc demo: {r.get('scenario')}, {_g(r, 'scenario_requested_s', fmt='{:.1f}')} s of "
        f"scenario in a {_g(r, 'duration_s', fmt='{:.1f}')} s flight: "
        + ("PASSED" if r.get("passed") else f"FAILED ({', '.join(failed)})"),
        "  tracking over the scenario      estimate          truth (emulator)",
    ]
    for stat in ("mean", "max"):
        est = _g(r, "position_error_m", stat, fmt="{:.1f}", scale=1e3)
        tru = _g(t, "position_error_m", stat, fmt="{:.1f}", scale=1e3)
        lines.append(f"    position error {stat:<4} [mm]     {est:<17} {tru}")
    for axis in ("roll", "pitch", "yaw"):
        lines.append(f"    orientation error [rad] {axis:<5} "
                     f"{_g(r, 'orientation_error_rad', 'max_' + axis, fmt='{:.3f}'):<17} "
                     f"{_g(t, 'orientation_error_rad', 'max_' + axis, fmt='{:.3f}')}")
    lines += [
        f"  loop: period error p50 {_g(r, 'loop_period_error_us', 'p50', fmt=i)} / p99 "
        f"{_g(r, 'loop_period_error_us', 'p99', fmt=i)} / max "
        f"{_g(r, 'loop_period_error_us', 'max', fmt=i)} us, tick compute p50 "
        f"{_g(r, 'tick_compute_us', 'p50', fmt=i)} / p99 {_g(r, 'tick_compute_us', 'p99', fmt=i)}"
        f" us, deadline misses {_g(r, 'deadline_misses', fmt=i)}",
        f"  CPU per tick: process {_g(r, 'cpu_per_tick_us', 'process', fmt=i)} us (main "
        f"thread {_g(r, 'cpu_per_tick_us', 'main_thread', fmt=i)}, core step "
        f"{_g(r, 'cpu_per_tick_us', 'core_step', fmt=i)} us; process / core step "
        f"{_ratio(r.get('cpu_per_tick_us'))}); daemon RSS "
        f"{_g(r, 'daemon_rss_mb', 'rss', fmt=i)} MB (peak {_g(r, 'daemon_rss_mb', 'hwm', fmt=i)}"
        f"); /proc: {_g(r, 'daemon_proc', 'cpu_per_2ms_us', fmt=i)} us per 2 ms",
        f"  links: IMU frames ok {_g(r, 'imu_frames', 'ok', fmt=i)}, CRC errors "
        f"{_g(r, 'imu_frames', 'crc_errors', fmt=i)}, lost {_g(r, 'imu_frames', 'lost', fmt=i)};"
        f" uC frames sent {_g(r, 'uc_frames_sent', fmt=i)}; mocap accepted "
        f"{_g(r, 'mocap_samples', 'accepted', fmt=i)}, rejected "
        f"{_g(r, 'mocap_samples', 'rejected', fmt=i)}",
        f"  failsafe events {json.dumps(r.get('failsafe_events'))}; CPUs: "
        + (f"daemon {_cpus(cp['daemon'])}, emulator and ground {_cpus(cp['world'])}"
           if (cp := r.get("cpus") or {}).get("daemon") else "not pinned"),
        f"  time: daemon ready after {_g(r, 'timing_s', 'daemon_ready', fmt='{:.1f}')} s, flight "
        f"{_g(r, 'timing_s', 'flight', fmt='{:.1f}')} s, total "
        f"{_g(r, 'timing_s', 'total', fmt='{:.1f}')} s",
        f"  flight log {r.get('log_path')}" + ("" if r.get("log_kept") else
                                               " (removed with the run directory: --keep DIR)"),
    ]
    if r.get("boards") == "firmware":
        lines.append("  boards: " + firmware_line(((r.get("emulator") or {}).get("summary")
                                                  or {}).get("firmware")))
    if r.get("figures"):
        lines.append(f"  figures {', '.join(r['figures'])}")
    if r.get("ros2"):
        rl, out = r["ros2"]["mocap_relay"], r["ros2"]["daemon_out"]
        lines.append(f"  ROS 2: {rl['relayed']} PoseStamped relayed on {rl['topic']} "
                     f"({rl['refused']} refused); the daemon's pose {out['pose']}, tf "
                     f"{out['tf']}, state {out['state']} samples ({out['bad']} bad)")
    if r.get("view"):
        v = r["view"]
        lines.append(f"  Foxglove view {v['url']}: {json.dumps(v['counters'])}"
                     + (f"; last problem {v['last_problem']}" if v.get("last_problem") else ""))
    for f in r.get("failed_checks") or []:
        lines.append(f"  failed {f['check']}: {f['reason']}")
    m = r.get("machine") or {}
    if m:
        lines.append(f"  machine: longest wake-up delay daemon "
                     f"{_g(m, 'wakeup_delay_max_ms', 'daemon', fmt='{:.1f}')} ms, emulator "
                     f"{_g(m, 'wakeup_delay_max_ms', 'emulator', fmt='{:.1f}')} ms; CPU steal "
                     f"at most {_g(m, 'steal_max_ms', fmt=i)} ms in 0.2 s"
                     + ("; the bounds for a shared machine" if r.get("shared_machine") else ""))
    if m.get("stalled"):
        lines.append("  the machine stalled the flight (>= 50 ms)"
                     + (": a failsafe after such a stall is the failsafe doing its job "
                        "(README, 'holofc demo')" if failed else ""))
    b = r.get("baseline")
    if b:
        def trio(d):
            return " / ".join("-" if d.get(k) is None else f"{d[k]:.0f}" for k in
                              ("p50", "p99", "max"))

        def rat(d):
            return " / ".join("-" if d.get(k) is None else f"{d[k]:.2f}" for k in
                              ("p50", "p99", "max"))
        lines.append(f"  baseline (cyclictest, same run) wake-up lateness p50 / p99 / max: "
                     f"{trio(b['cyclictest_us'])} us; daemon {trio(b['daemon_lateness_us'])} "
                     f"us, ratio {rat(b['lateness_ratio'])}; daemon period error "
                     f"{trio(b['daemon_period_error_us'])} us, "
                     f"ratio {rat(b['period_error_ratio'])}")
    return "\n".join(lines)
