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

import contextlib
import importlib.util
import json
import math
import os
import shutil
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from holofc.ground.client import (
    GroundClient,
    GroundError,
    NoReplyError,
    RefusedError,
    UsageError,
    open_ground_session,
)
from holofc.ground.demo_procs import (
    Child,
    holofc_argv,
    install_signal_handlers,
    proc_cpu_s,
    proc_report,
    restore_signal_handlers,
    signals_deferred,
)
from holofc.ground.demo_report import (
    attitude_ok,
    cpu_list,
    flight_figures,
    flight_report,
    machine_report,
    tracking_ok,
)
from holofc.ground.demo_truth import (
    reference_from_log,
    reference_from_telemetry,
    save_truth,
    truth_errors,
)
from holofc.io.steal import StealMeter
from holofc.io.zenoh_session import keys, local_endpoint
from holofc.sim.world.fw_world import BOARDS, FW_CMD_TIMEOUT_MS
from holofc.verdicts import DEFAULT_DURATION_S

__all__ = ["DemoConfig", "DemoError", "run_demo", "DEMO_SCENARIOS", "missing_components"]

DEMO_SCENARIOS = ("hover", "rotate", "eight")
# Mission segments around the scenario with the daemon's [mission] defaults: idle 2,
# take-off 4, settle 2, clock ramp 4 (added to the scenario), return 4, land 4, s.
MISSION_OVERHEAD_S = 2 + 4 + 2 + 4 + 4 + 4
LANDING_MARGIN_S = 30.0      # beyond the expected flight time before the demo gives up
MOCAP_FRESH_MS = 50.0        # "mocap fresh" for readiness: 10 periods at 200 Hz
# --shared-machine: the bounds a stall of a shared, non-real-time machine trips (this VM:
# 50-160 ms, CPU steal), widened so that the demo tests the flight, not the machine; the
# deployed bounds (docs/operations.md) are tested on an injected clock
SHARED_MACHINE_FAILSAFE = {"overrun_ticks": 100, "imu_stale_s": 0.2, "mocap_stale_s": 0.3,
                           "uc_timeout_s": 0.3, "uc_board_timeout_s": 0.3}
SHARED_MACHINE_UC_TIMEOUT_MS = 300   # the emulated board's, with failsafe.uc_timeout_s
# the two of them the firmware's board cannot follow (its timeout is in the ELF)
SHARED_MACHINE_UC_KEYS = ("uc_timeout_s", "uc_board_timeout_s")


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
    old_handlers = install_signal_handlers()
    old_affinity = os.sched_getaffinity(0)
    session = obs = client = None
    failed = True
    try:
        if run.world_cpus:  # this thread and the ground session's threads, made after it
            os.sched_setaffinity(0, run.world_cpus)
        d_ep, g_ep = _endpoints(run)
        say(f"run directory {run_dir}; daemon Zenoh {d_ep}, ground {g_ep}; real-time "
            f"scheduling {'on' if run.rt else 'off'}; "
            + (f"daemon on CPU {cpu_list(run.daemon_cpus)}, emulator and ground on CPU "
               f"{cpu_list(run.world_cpus)}" if run.daemon_cpus else "CPUs not pinned"))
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
            with signals_deferred():
                for name in ("kill", "disarm"):
                    with contextlib.suppress(GroundError):
                        client.command(name, {}, 1.0)
            say("interrupted: motors stopped (kill), disarmed")
        raise
    finally:
        # A second signal must not cut the clean-up short: a Zenoh subscriber left
        # declared keeps its callback thread, and the interpreter then never exits.
        with signals_deferred():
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
            restore_signal_handlers(old_handlers)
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
        report["checks"]["tracking_truth"] = tracking_ok(report["truth"])
        report["checks"]["attitude_truth"] = attitude_ok(report["truth"])
    flight_figures(report, cfg, say)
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
    proc0 = proc_cpu_s(daemon.proc.pid)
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
    run.daemon_proc = proc_report(daemon.proc.pid, proc0, time.monotonic() - t_fly)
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
    return flight_report(cfg, summary, truth, events, run, seen, obs)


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
