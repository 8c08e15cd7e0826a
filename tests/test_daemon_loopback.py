"""The daemon against the emulated boards, end to end, as deployed (subprocesses), in real time.

`holofc emulate` publishes the two boards on ptys in a temporary directory and runs the
plant in real time; `holofc run` opens them and listens on an ephemeral loopback Zenoh
port; this test process is the ground station (queries, telemetry) and also reads the
emulator's truth. What is tested here is the shell around the flight core: Zenoh requests
and replies, telemetry, the flight log and its replay, signals and sd_notify, a killed
daemon. The flights' outcomes under faults are tested in lockstep (test_lockstep.py,
deterministic); on this shared machine a stall of tens of ms trips the deployed bounds
(docs/operations.md), so these tests assert only what such a stall cannot change, and
print the loop's timing. Each flight is flown once: when a failsafe took it over and the
machine measurably stalled meanwhile (STALL_MS), the test cannot judge what it is about
and is skipped with the measured stall in the reason; a failsafe without a stall fails.
"""

from __future__ import annotations

import json
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from holofc.daemon.replay import load_log, replay
from holofc.flightlog import read_flightlog
from holofc.io.zenoh_session import keys, make_config, open_session
from holofc.protocol.messages import UcState
from holofc.sim.world.emulate import decode_truth, status_key, truth_key

pytestmark = pytest.mark.integration

VEHICLE = "lb1"
K = keys(VEHICLE)
MISSION = {"idle_s": 0.5, "takeoff_s": 2.5, "settle_s": 1.0, "ramp_s": 2.0, "land_s": 2.5}
# the deployed bounds a stall of this machine trips first: IMU stale after 50 ms, overrun
# after 25 missed 2 ms ticks (docs/operations.md, "Failsafes"): judged on the daemon's worst
# period error (one contiguous gap); the emulator's count of missed ticks is a sum over the
# window, judged against the uC board's 100 ms command timeout
STALL_MS = 50.0
EMU_STALL_MS = 100.0
EMU_TICK_MS = 2.0


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def toml_value(v) -> str:
    return json.dumps(v) if not isinstance(v, bool) else ("true" if v else "false")


class Rig:
    """Emulator + daemon subprocesses and the ground session of one test."""

    def __init__(self, tmp: Path, emu_args=(), failsafe=None, mission=None, env=None):
        self.tmp = tmp
        self.emu = self.daemon = self.session = None
        self._decl = []
        try:
            self._start(emu_args, failsafe, mission, env)
        except BaseException:
            self.close()   # a rig that never came up leaves no processes behind
            raise

    def _start(self, emu_args, failsafe, mission, env):
        tmp = self.tmp
        self.d_port, self.g_port = free_port(), free_port()
        while self.g_port == self.d_port:
            self.g_port = free_port()
        self.session = open_session(make_config(listen=f"tcp/127.0.0.1:{self.g_port}",
                                                connect=f"tcp/127.0.0.1:{self.d_port}"))
        self.states, self.events, self.summaries, self.truth = [], [], [], []
        self.emu_status = []
        subs = [(K.telemetry("state"), self.states), (K.telemetry("event"), self.events),
                (K.telemetry("summary"), self.summaries), (status_key(VEHICLE), self.emu_status)]
        for key, sink in subs:
            self._decl.append(self.session.declare_subscriber(
                key, lambda s, sink=sink: sink.append(json.loads(s.payload.to_bytes()))))
        self._decl.append(self.session.declare_subscriber(
            truth_key(VEHICLE), lambda s: self.truth.append(decode_truth(s.payload.to_bytes()))))
        imu, uc = tmp / "imu.pty", tmp / "uc.pty"
        self.emu = subprocess.Popen(
            [sys.executable, "-m", "holofc.cli", "emulate", "--imu-port", str(imu), "--uc-port",
             str(uc), "--vehicle", VEHICLE, "--zenoh-connect", f"tcp/127.0.0.1:{self.d_port}",
             "--zenoh-connect", f"tcp/127.0.0.1:{self.g_port}", "--seed", "3", *emu_args],
            stdout=subprocess.DEVNULL, stderr=open(tmp / "emu.err", "w"))
        self.wait(lambda: imu.exists() and uc.exists(), 30, "emulator ptys")
        self.log_dir = tmp / "log"
        # the gains the paper flew (Sects. V-B, VI): the ideal ones wobble with the links'
        # latencies (docs/operations.md, "Gains")
        (tmp / "params.toml").write_text('[controller]\ngains_preset = "realistic"\n')
        conf = {"daemon": {"vehicle": VEHICLE, "params": str(tmp / "params.toml"),
                           "params_save": str(tmp / "saved.toml")},
                "serial.imu": {"path": str(imu)}, "serial.uc": {"path": str(uc)},
                "zenoh": {"listen": [f"tcp/127.0.0.1:{self.d_port}"]},
                "log": {"dir": str(self.log_dir)},
                "rt": {"lock_memory": False, "fifo_priority": 0, "zenoh_fifo_priority": 0},
                "failsafe": dict(failsafe or {}),
                "mission": {**MISSION, **(mission or {})}}
        text = "".join(f"[{sec}]\n" + "".join(f"{k} = {toml_value(v)}\n" for k, v in t.items())
                       for sec, t in conf.items())
        (tmp / "daemon.toml").write_text(text)
        self.daemon_err = tmp / "daemon.err"
        self.daemon = subprocess.Popen(
            [sys.executable, "-m", "holofc.cli", "run", "--config", str(tmp / "daemon.toml")],
            stdout=subprocess.DEVNULL, stderr=open(self.daemon_err, "w"),
            env=None if env is None else {**os.environ, **env})
        self.wait(self.ready, 30, "daemon ready (links up, mocap fresh)")

    # -- helpers ---------------------------------------------------------------------------
    def wait(self, pred, timeout_s, what, daemon_may_exit=False):
        t_end = time.monotonic() + timeout_s
        while True:
            procs = [("emulator", self.emu)]
            if not daemon_may_exit:
                procs.append(("daemon", getattr(self, "daemon", None)))
            for name, proc in procs:
                if proc is not None and proc.poll() is not None:
                    raise AssertionError(f"{name} exited ({proc.returncode}) waiting for {what}:"
                                         f"\n{self.tail()}")
            v = pred()
            if v:
                return v
            if time.monotonic() > t_end:
                raise AssertionError(f"timed out waiting for {what}; last state "
                                     f"{self.last()}\n{self.tail()}")
            time.sleep(0.05)

    def tail(self) -> str:
        out = ["--- events"] + [f"{e['t_s']:.3f} {e['kind']}: {e['detail']}" for e in self.events]
        for f in ("daemon.err", "emu.err"):
            p = self.tmp / f
            if p.exists():
                out.append(f"--- {f}\n" + "\n".join(p.read_text().splitlines()[-25:]))
        return "\n".join(out)

    def last(self) -> dict:
        return self.states[-1] if self.states else {}

    def ready(self) -> bool:
        s = self.last()
        return (s.get("state") == "DISARMED" and s["links"]["imu"]["up"] and s["links"]["uc"]["up"]
                and (s["mocap"]["age_ms"] or math.inf) < 50)  # inf goes out as null

    def ask(self, path: str, obj=None, timeout_s=3.0):
        payload = None if obj is None else json.dumps(obj)
        for r in self.session.get(f"{K.root}/{path}", payload=payload, timeout=timeout_s):
            if r.ok is not None:
                return json.loads(r.ok.payload.to_bytes())
        raise AssertionError(f"no reply to {path}")

    def until_ok(self, path, obj, timeout_s):
        """Ask again while refused (the checks need the vehicle at rest); the last reply."""
        last = {}

        def attempt():
            last.update(self.ask(path, obj))
            return last if last["ok"] else None
        try:
            return self.wait(attempt, timeout_s, f"{path} accepted")
        except AssertionError as exc:
            raise AssertionError(f"{path} refused: {last.get('reason')}") from exc

    def arm(self):
        """Arm once, and see the board ARMED. The emulated board keeps the firmware's 100 ms
        command timeout here, so an emulator starved that long right after ARM times out
        and the daemon rightly disarms (uc_not_armed; or mocap_stale, its poses late):
        when the machine measurably stalled meanwhile, the test is skipped with the stall
        (Rig.skip_if_stalled); any other failure to arm fails it."""
        mark = self.mark()
        self.until_ok("cmd/arm", {}, 15)
        try:
            self.wait(lambda: self.last().get("links", {}).get("uc", {}).get("state")
                      == "ARMED", 5, "uC board ARMED")
        except AssertionError as exc:
            self.skip_if_stalled(mark, "arming was lost")
            raise AssertionError(f"not ARMED, and the machine did not stall "
                                 f"({self.stall(mark)})") from exc

    def mark(self) -> tuple[int, int]:
        """Where a stall measurement starts: the emulator's missed ticks, the states seen."""
        return self._emu_missed(), len(self.states)

    def stall(self, mark: tuple[int, int]) -> dict:
        """What this machine took from both processes since `mark`: the emulator's own
        count of 2 ms steps it missed (waiting for its next 1 Hz status), and the daemon's
        worst period error in the last-second windows of its states since."""
        missed0, n0 = mark
        time.sleep(1.2)                    # the emulator's next 1 Hz status
        emu_ms = (self._emu_missed() - missed0) * EMU_TICK_MS
        daemon_ms = max((float(s.get("loop", {}).get("period_error_us", {}).get("max") or 0.0)
                         for s in self.states[n0:]), default=0.0) / 1e3
        return {"emulator_missed_ms": emu_ms, "daemon_period_error_max_ms": daemon_ms,
                "stalled": daemon_ms >= STALL_MS or emu_ms >= EMU_STALL_MS}

    def skip_if_stalled(self, mark: tuple[int, int], what: str) -> None:
        """Skip, with the measured stall, when the machine stalled >= STALL_MS since mark."""
        st = self.stall(mark)
        if st["stalled"]:
            pytest.skip(f"{what} to this machine, not judged: it stalled (daemon period "
                        f"error up to {st['daemon_period_error_max_ms']:.1f} ms, >= "
                        f"{STALL_MS:.0f} ms trips the deployed bounds; the emulator missed "
                        f"{st['emulator_missed_ms']:.0f} ms of ticks in all)")

    def _emu_missed(self) -> int:
        return int(self.emu_status[-1].get("missed_ticks", 0)) if self.emu_status else 0

    def state(self) -> str:
        return self.last().get("state", "")

    def kinds(self, kind):
        return [e for e in self.events if e["kind"] == kind]

    def close(self):
        procs = [p for p in (self.daemon, self.emu) if p is not None]
        for proc in procs:
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        for proc in procs:
            try:
                proc.wait(15)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(5)
        for d in self._decl:
            d.undeclare()
        if self.session is not None:
            self.session.close()

    def stop_daemon(self) -> int:
        self.daemon.send_signal(signal.SIGTERM)
        return self.daemon.wait(20)

    def flight_log(self):
        logs = sorted(self.log_dir.glob("*.mcap"))
        assert logs, "no flight log"
        return read_flightlog(str(logs[-1]))


@pytest.fixture
def rig_factory(tmp_path):
    rigs = []

    def make(name, **kw):
        d = tmp_path / name
        d.mkdir()
        r = Rig(d, **kw)
        rigs.append(r)
        return r
    yield make
    for r in rigs:
        r.close()


def flight_ended(rig) -> bool:
    """Landed (ARMED again), or ended by a failsafe: a stall of this machine may do that."""
    s = rig.last()
    return s.get("state") == "ARMED" or s.get("action") == "STOP"


# ------------------------------------------------------------------------------------------
def test_requests_telemetry_log_and_replay_of_a_real_time_flight(rig_factory):
    rig = rig_factory("clean")
    # bad parameter sets: refused with a reason, nothing changed
    before = rig.ask("param/get", {"keys": ["gains.K_p1", "gains.k_H", "nullspace.k_h2"]})
    r = rig.ask("param/set", {"changes": {"gains.k_H": 0.5, "gains.K_p3": [1e6, 857, 857]}})
    assert r["ok"] is False and "not Hurwitz" in r["reason"]
    r = rig.ask("param/set", {"changes": {"nullspace.k_h2": 2.0, "gains.K_p1": "fast"}})
    assert r["ok"] is False and "gains.K_p1" in r["reason"]
    r = rig.ask("param/set", {"changes": {"gains.k_H": 2.0}, "extra": 1})
    assert r["ok"] is False and "unknown field 'extra'" in r["reason"]
    assert rig.ask("param/get", {"keys": ["gains.K_p1", "gains.k_H", "nullspace.k_h2"]}) == before
    rig.wait(lambda: rig.last()["zenoh_rejected"] == 1 and rig.last()["refused"] == 2, 1,
             "refusals counted")
    rig.arm()
    assert rig.ask("param/set", {"changes": {"vehicle.mass_kg": 1.4}})["reason"] == \
        "vehicle.mass_kg is not live-settable; edit the file and restart"
    # a short eight; a live multi-key set in the air (values as they are: one generation)
    rig.until_ok("cmd/fly", {"scenario": "eight", "duration_s": 6.0}, 5)
    rig.wait(lambda: rig.state() in ("FLYING", "FAILSAFE"), 3, "FLYING")
    rig.wait(lambda: rig.last().get("phase") in ("settle", "eight") or flight_ended(rig), 10,
             "in the air")
    gen0 = rig.last()["param_gen"]
    r = rig.ask("param/set", {"changes": {"gains.k_H": before["values"]["gains.k_H"],
                                          "nullspace.k_h2": before["values"]["nullspace.k_h2"],
                                          "controller.smith_kp": 8.0}})
    assert r["ok"] is True and r["in_force"]["nullspace.k_h2"] == before["values"]["nullspace.k_h2"]
    rig.wait(lambda: flight_ended(rig), 40, "the flight's end")
    rig.wait(lambda: len(rig.summaries) == 1, 5, "the flight's summary")
    s = rig.summaries[-1]
    print(f"\nreal-time flight: faults {s['faults']}, loop period error "
          f"{s['loop_period_error_us']} us, tick compute {s['tick_compute_us']} us, "
          f"{s['deadline_misses']} deadlines missed")
    assert rig.ask("cmd/disarm", {})["ok"] is True
    rig.wait(lambda: rig.state() == "DISARMED", 2, "DISARMED")
    assert rig.ask("telemetry/summary") == s  # the last summary, on request
    assert rig.stop_daemon() == 0
    assert s["scenario"] == "eight" and s["imu_frames"]["crc_errors"] == 0
    assert set(s["loop_period_error_us"]) == {"p50", "p99", "max"}
    logs = sorted(rig.log_dir.glob("*.mcap"))
    log = read_flightlog(str(logs[-1]))
    assert log.complete
    # the live set took effect at one tick: the generation column steps once
    gen = log["param_gen"]
    assert np.count_nonzero(np.diff(gen)) == 1 and gen[-1] == gen0 + 1
    # every tick logged while armed, tick indices without gaps but the missed ones
    assert np.all(np.diff(log["tick"]) == 1 + log["missed"][1:])
    # the flight core flown again on what the real-time flight received: the same commands
    rep = replay(load_log(str(logs[-1])))
    assert rep.identical, rep.first_difference
    assert rep.ticks == len(log) + 1  # every tick after the opening one; the last, no row
    assert rep.complete and rep.ticks == rep.ticks_in_log
    # a ROS 2 tool opens the real-time flight's log too (issue 24)
    from test_replay_integrity import anyreader_counts
    assert anyreader_counts(str(logs[-1]))["/holofc/tick"] == len(log)


def test_a_killed_daemon_stops_the_motors_through_the_boards_timeout(rig_factory):
    rig = rig_factory("kill")
    # the daemon dies at the first truth sample that shows the board ARMED with its motors
    # spinning (the take-off, or a failsafe's landing if a stall of this machine ended the
    # mission that early: the board's timeout is the same): a later kill would leave a
    # stall more time to end the flight first (the CI run of 2fcf51f waited for the hover
    # phase and a 1.2 s stall of the emulator's mocap had landed the vehicle by then)
    def spinning():
        tr = rig.truth[-1] if rig.truth else None
        return (tr is not None and tr.uc_state == UcState.ARMED
                and min(map(abs, tr.wbar_rad_s)) > 1.0
                and time.monotonic_ns() - tr.t_ns < 50_000_000 and tr)

    def spinning_or_stopped():
        # the spinning truth sample, or "stopped" once a failsafe stopped the motors
        stopped = rig.kinds("failsafe") and rig.last().get("action") == "STOP"
        return spinning() or ("stopped" if stopped else None)

    # flown once: a take-off that a failsafe stopped before the kill (the board's 100 ms
    # timeout after a stall: uc_not_armed) is skipped with the measured stall, or fails
    rig.arm()
    mark = rig.mark()
    assert rig.ask("cmd/fly", {"scenario": "hover", "duration_s": 30.0})["ok"] is True
    got = rig.wait(spinning_or_stopped, 10, "the board ARMED and the motors spinning")
    if got == "stopped":
        rig.skip_if_stalled(mark, "the take-off was lost")
        pytest.fail(f"a failsafe stopped the take-off and the machine did not stall "
                    f"({rig.stall(mark)}): {rig.tail()}")
    tr_kill = got
    n0 = len(rig.truth)
    t_kill = time.monotonic_ns()
    os.kill(rig.daemon.pid, signal.SIGKILL)
    rig.daemon.wait(5)
    rig.wait(lambda: any(tr.uc_state != UcState.ARMED for tr in rig.truth[n0:]), 3,
             "the board out of ARMED", daemon_may_exit=True)
    first = next(tr for tr in rig.truth[n0:] if tr.uc_state != UcState.ARMED)
    dt_ms = (first.t_ns - t_kill) / 1e6
    print(f"\nmotors stopped {dt_ms:.1f} ms after SIGKILL (first truth sample showing it; "
          f"the last one before the kill was {(t_kill - tr_kill.t_ns) / 1e6:.1f} ms old)")
    # the board timed out: nothing else stops it once the daemon is dead (a STOP the daemon
    # sent just before would read STOPPED_CMD), and the motors stay stopped
    assert first.uc_state == UcState.STOPPED_TIMEOUT, first.uc_state
    time.sleep(0.3)
    assert all(tr.uc_state == UcState.STOPPED_TIMEOUT for tr in rig.truth[-5:])
    # the board's 100 ms, counted from the last command it read (it dates bytes by when it
    # reads them: an emulator that stalls reads the last ones late, so only the lower
    # bound is exact here; the timing itself is measured in lockstep and under simavr)
    assert 100 - 5 <= dt_ms < 1000, dt_ms


def test_sigterm_in_flight_lands_then_exits_and_talks_to_systemd(rig_factory, tmp_path):
    # the unix datagram queue holds 10 messages (net.unix.max_dgram_qlen): read as systemd
    # does, while they come
    notify = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    notify.bind(str(tmp_path / "notify"))
    notify.settimeout(0.2)
    msgs, stop = [], threading.Event()

    def drain():
        while not stop.is_set():
            try:
                msgs.append(notify.recv(4096).decode())
            except TimeoutError:
                pass

    reader = threading.Thread(target=drain, daemon=True)
    reader.start()
    try:
        rig = rig_factory("sigterm", env={"NOTIFY_SOCKET": str(tmp_path / "notify"),
                                          "WATCHDOG_USEC": "1000000"})
        rig.arm()
        mark = rig.mark()
        assert rig.ask("cmd/fly", {"scenario": "hover", "duration_s": 30.0})["ok"] is True
        rig.wait(lambda: rig.state() in ("FLYING", "FAILSAFE"), 3, "FLYING")
        # SIGTERM in the hover, or as soon as a failsafe (a stall of this machine) has
        # taken the flight over: its landing may take longer than the wait
        rig.wait(lambda: rig.last().get("phase") == "hover" or flight_ended(rig)
                 or rig.kinds("failsafe"), 10, "hover phase")
        failsafe_first = bool(rig.kinds("failsafe"))
        rig.daemon.send_signal(signal.SIGTERM)
        assert rig.daemon.wait(20) == 0
        kinds = [e["kind"] for e in rig.events]
        assert "shutdown" in kinds
        tr = rig.truth[-1]
        assert tr.uc_state in (UcState.DISARMED, UcState.STOPPED_CMD)
        assert rig.flight_log().complete  # closed on the way out
        time.sleep(0.3)
    finally:
        stop.set()
        reader.join(2)
        notify.close()
    assert msgs[0].startswith("READY=1")
    stopping = [i for i, m in enumerate(msgs) if m.startswith("STOPPING=1")]
    assert stopping and "SIGTERM" in msgs[stopping[0]]
    # a failsafe before the SIGTERM: there was no landing in FLYING to judge
    if failsafe_first:
        rig.skip_if_stalled(mark, "the hover was lost")
        pytest.fail(f"a failsafe took the hover over and the machine did not stall "
                    f"({rig.stall(mark)}): {rig.tail()}")
    assert any(e["detail"].startswith("SIGTERM in FLYING: landing")
               for e in rig.kinds("shutdown"))
    # every 0.5 s of ticks, from the loop: arming, take-off and the hover are > 5 s of them
    assert msgs.count("WATCHDOG=1") >= 10
    # the watchdog keeps coming from the loop while it lands
    assert msgs[stopping[0]:].count("WATCHDOG=1") >= 4
