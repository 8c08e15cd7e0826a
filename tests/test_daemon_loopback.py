"""The daemon against the emulated boards, end to end, as deployed (subprocesses).

`holofc emulate` publishes the two boards on ptys in a temporary directory and runs
the plant in real time; `holofc run` opens them and listens on an ephemeral loopback
Zenoh port; this test process is the ground station (queries, telemetry) and also
reads the emulator's truth (the emulator connects to both, as holofc demo does:
peers do not relay between other peers). Four runs: a clean flight (hover, then a
15 s eight), corrupted bytes and a daemon killed in flight, a mocap dropout, an IMU
link stall. Shorter mission segments than the defaults keep the file under 2 min.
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

from holofc.flightlog import read_flightlog
from holofc.ground.demo import SHARED_MACHINE_FAILSAFE, SHARED_MACHINE_UC_TIMEOUT_MS
from holofc.io.zenoh_session import keys, make_config, open_session
from holofc.protocol.messages import UcState
from holofc.sim.emulate import decode_truth, status_key, truth_key

pytestmark = pytest.mark.integration

VEHICLE = "lb1"
K = keys(VEHICLE)
MISSION = {"idle_s": 0.5, "takeoff_s": 2.5, "settle_s": 1.0, "ramp_s": 2.0, "land_s": 2.5}
# The test machine is shared (2 cores, other suites, emulator and daemon unprivileged):
# stalls of tens of ms happen there that the deployed daemon (SCHED_FIFO) does not see
# (in CI, 108 and 125 ms of both processes). The staleness, overrun and uC command-timeout
# bounds are widened here, as `holofc demo --shared-machine` does, so that only the
# injected faults trip them; the default bounds are tested on an injected clock
# (test_daemon_supervisor.py), and the board's own 100 ms timeout by the killed-daemon test.
LOADED_MACHINE_BOUNDS = {**SHARED_MACHINE_FAILSAFE, "uc_status_stale_s": 1.0}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def toml_value(v) -> str:
    return json.dumps(v) if not isinstance(v, bool) else ("true" if v else "false")


class Rig:
    """Emulator + daemon subprocesses and the ground session of one test."""

    def __init__(self, tmp: Path, emu_args=(), failsafe=None, mission=None, env=None,
                 uc_timeout_ms=SHARED_MACHINE_UC_TIMEOUT_MS):
        self.tmp = tmp
        self.d_port, self.g_port = free_port(), free_port()
        while self.g_port == self.d_port:
            self.g_port = free_port()
        self.session = open_session(make_config(listen=f"tcp/127.0.0.1:{self.g_port}",
                                                connect=f"tcp/127.0.0.1:{self.d_port}"))
        self.states, self.events, self.summaries, self.truth = [], [], [], []
        self.emu_status = []
        subs = [(K.telemetry("state"), self.states), (K.telemetry("event"), self.events),
                (K.telemetry("summary"), self.summaries), (status_key(VEHICLE), self.emu_status)]
        self._decl = []
        for key, sink in subs:
            self._decl.append(self.session.declare_subscriber(
                key, lambda s, sink=sink: sink.append(json.loads(s.payload.to_bytes()))))
        self._decl.append(self.session.declare_subscriber(
            truth_key(VEHICLE), lambda s: self.truth.append(decode_truth(s.payload.to_bytes()))))
        imu, uc = tmp / "imu.pty", tmp / "uc.pty"
        self.emu = subprocess.Popen(
            [sys.executable, "-m", "holofc.cli", "emulate", "--imu-port", str(imu), "--uc-port",
             str(uc), "--vehicle", VEHICLE, "--zenoh-connect", f"tcp/127.0.0.1:{self.d_port}",
             "--zenoh-connect", f"tcp/127.0.0.1:{self.g_port}", "--seed", "3",
             "--uc-timeout-ms", str(uc_timeout_ms), *emu_args],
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
                "failsafe": {**LOADED_MACHINE_BOUNDS, **(failsafe or {})},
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
        self.until_ok("cmd/arm", {}, 15)
        self.wait(lambda: self.last().get("links", {}).get("uc", {}).get("state") == "ARMED", 5,
                  "uC board ARMED")

    def state(self) -> str:
        return self.last().get("state", "")

    def kinds(self, kind):
        return [e for e in self.events if e["kind"] == kind]

    def close(self):
        for proc in (self.daemon, self.emu):
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        for proc in (self.daemon, self.emu):
            try:
                proc.wait(15)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(5)
        for d in self._decl:
            d.undeclare()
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


def truth_vs_log(rig: Rig, log, phase_code: int):
    """|p_truth - p_d| at each truth sample inside the phase (p_d interpolated from the log)."""
    sel = log["phase"] == phase_code
    t_log = log.t_ns[sel] / 1e9
    pd = np.column_stack([log[f"pd_{a}"][sel] for a in "xyz"])
    t_tr = np.array([s.t_ns / 1e9 for s in rig.truth])
    inside = (t_tr >= t_log[0]) & (t_tr <= t_log[-1])
    p_tr = np.array([s.p_W for s in rig.truth])[inside]
    pd_i = np.column_stack([np.interp(t_tr[inside], t_log, pd[:, i]) for i in range(3)])
    return np.linalg.norm(p_tr - pd_i, axis=1)


# ------------------------------------------------------------------------------------------
def test_clean_flight_hover_then_eight_tracks_and_counts(rig_factory):
    from holofc.daemon.logrow import PHASE_CODES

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
    # hover, back on the ground: FLYING -> ARMED
    assert rig.ask("cmd/fly", {"scenario": "hover", "duration_s": 2.0})["ok"] is True
    rig.wait(lambda: rig.state() == "FLYING", 2, "FLYING")
    rig.wait(lambda: rig.state() == "ARMED", 25, "hover flight landed")
    rig.wait(lambda: len(rig.summaries) == 1, 5, "hover summary")
    # the eight; a live multi-key set in the air (values as they are: one generation)
    rig.until_ok("cmd/fly", {"scenario": "eight", "duration_s": 15.0}, 5)
    rig.wait(lambda: rig.last().get("phase") == "eight", 10, "eight phase")
    gen0 = rig.last()["param_gen"]
    r = rig.ask("param/set", {"changes": {"gains.k_H": before["values"]["gains.k_H"],
                                          "nullspace.k_h2": before["values"]["nullspace.k_h2"],
                                          "controller.smith_kp": 8.0}})
    assert r["ok"] is True and r["in_force"]["nullspace.k_h2"] == before["values"]["nullspace.k_h2"]
    assert rig.ask("cmd/disarm", {})["ok"] is False  # not in the air
    rig.wait(lambda: rig.state() == "ARMED", 40, "eight flight landed")
    rig.wait(lambda: len(rig.summaries) == 2, 5, "eight summary")
    s = rig.summaries[-1]
    assert rig.ask("cmd/disarm", {})["ok"] is True
    rig.wait(lambda: rig.state() == "DISARMED", 2, "DISARMED")
    assert rig.ask("telemetry/summary") == s  # the last summary, on request
    assert rig.stop_daemon() == 0

    assert s["scenario"] == "eight" and s["failsafe_events"] == 0 and s["faults"] == []
    assert s["position_error_m"]["mean"] < 0.05, s["position_error_m"]
    fl = s["duration_s"]
    assert s["imu_frames"]["crc_errors"] == 0 and s["imu_frames"]["lost"] <= 2
    # IMU_DATA at 250 Hz (ok also counts IMU_STATUS at 10 Hz)
    assert 245 * fl <= s["imu_frames"]["imu_data"] <= 251 * fl, (s["imu_frames"], fl)
    assert s["imu_frames"]["ok"] > s["imu_frames"]["imu_data"]
    assert s["uc_frames_sent"] >= 290 * fl  # 250 Hz spin + 55 Hz tilt, less missed ticks
    assert s["mocap_samples"]["accepted"] >= 180 * fl and s["mocap_samples"]["rejected"] == 0
    for k in ("mocap_to_command", "imu_to_command"):
        assert 0 < s["latency_us"][k]["p50"] < 5000, s["latency_us"]
    assert set(s["loop_period_error_us"]) == {"p50", "p99", "max"}
    # against the emulator's truth, over the scenario segment
    log = rig.flight_log()
    assert log.complete
    err = truth_vs_log(rig, log, PHASE_CODES["eight"])
    assert err.size > 500 and err.mean() < 0.05, (err.mean(), err.max())
    assert truth_vs_log(rig, log, PHASE_CODES["hover"]).mean() < 0.05
    # the live set took effect at one tick: the generation column steps once
    gen = log["param_gen"]
    assert np.count_nonzero(np.diff(gen)) == 1 and gen[-1] == gen0 + 1
    # every tick logged while armed: ~500 rows/s, tick indices without gaps but the missed
    ticks = log["tick"]
    assert np.all(np.diff(ticks) == 1 + log["missed"][1:])


def test_corrupted_bytes_are_counted_and_a_killed_daemon_stops_the_motors(rig_factory):
    # the firmware's own command timeout, which this test measures
    rig = rig_factory("corrupt", emu_args=("--corrupt-rate", "3e-4"), uc_timeout_ms=100,
                      failsafe={"uc_timeout_s": 0.1})
    rig.arm()
    assert rig.ask("cmd/fly", {"scenario": "hover", "duration_s": 30.0})["ok"] is True
    rig.wait(lambda: rig.last().get("phase") == "hover", 10, "hover phase")
    time.sleep(3.0)
    s = rig.last()
    assert s["state"] == "FLYING" and s["failsafe_events"] == 0
    imu = s["links"]["imu"]
    assert imu["crc_errors"] + imu["bad_length"] + imu["version_mismatch"] > 0, imu
    assert imu["ok"] > 0
    p = np.array(rig.truth[-1].p_W)
    assert abs(p[2] - 1.0) < 0.1  # flying on, at the hover height
    # the daemon dies in flight: the uC board's 100 ms timeout stops the motors
    n0 = len(rig.truth)
    t_kill = time.monotonic_ns()
    os.kill(rig.daemon.pid, signal.SIGKILL)
    rig.daemon.wait(5)
    rig.wait(lambda: any(tr.uc_state == UcState.STOPPED_TIMEOUT for tr in rig.truth[n0:]), 3,
             "board timeout", daemon_may_exit=True)
    first = next(tr for tr in rig.truth[n0:] if tr.uc_state == UcState.STOPPED_TIMEOUT)
    before = [tr for tr in rig.truth[n0:] if tr.t_ns < first.t_ns]
    assert all(tr.uc_state == UcState.ARMED for tr in before)
    dt_ms = (first.t_ns - t_kill) / 1e6
    # 100 ms timeout + one 20 ms truth period + transport margin
    assert dt_ms <= 100 + 20 + 30, dt_ms
    print(f"\nmotors stopped {dt_ms:.1f} ms after SIGKILL (first truth sample showing it)")


def test_mocap_dropout_blind_landing_then_mocap_landing(rig_factory):
    rig = rig_factory("mocap", emu_args=("--mocap-dropout", "16:1.0"),
                      mission={"settle_s": 0.5})
    rig.arm()
    assert rig.ask("cmd/fly", {"scenario": "hover", "duration_s": 40.0})["ok"] is True
    rig.wait(lambda: rig.state() == "FAILSAFE", 25, "failsafe on the mocap dropout")
    fs = rig.kinds("failsafe")
    assert fs and fs[0]["detail"] == "mocap_stale -> BLIND", fs
    p0 = np.array(rig.truth[-1].p_W)
    assert p0[2] > 0.8, "the dropout must come in the hover"
    rig.wait(lambda: any("mocap back" in e["detail"] for e in rig.kinds("state")), 5,
             "landing continues on mocap")
    rig.wait(lambda: rig.last().get("action") == "STOP", 15, "landed, motors stopped")
    rig.wait(lambda: len(rig.summaries) == 1, 5, "summary")
    assert rig.summaries[0]["failsafe_events"] >= 1 and "mocap_stale" in \
        rig.summaries[0]["faults"]
    time.sleep(0.3)
    tr = rig.truth[-1]
    assert tr.on_ground and abs(tr.p_W[2]) < 0.02, (tr, rig.tail())
    assert np.linalg.norm(np.array(tr.p_W[:2]) - p0[:2]) < 0.5
    assert max(abs(t.p_W[2] - 0.0) for t in rig.truth[-5:]) < 0.02
    assert all(t.uc_state == UcState.STOPPED_CMD for t in rig.truth[-3:])
    assert rig.ask("cmd/disarm", {})["ok"] is True


def test_imu_stall_lands_on_mocap_rates(rig_factory):
    rig = rig_factory("stall", emu_args=("--stall", "16:0.5"), mission={"settle_s": 0.5})
    rig.arm()
    assert rig.ask("cmd/fly", {"scenario": "hover", "duration_s": 40.0})["ok"] is True
    rig.wait(lambda: rig.state() == "FAILSAFE", 25, "failsafe on the IMU stall")
    fs = rig.kinds("failsafe")
    assert fs and fs[0]["detail"] == "imu_stale -> LAND", fs
    n0 = len(rig.truth)
    rig.wait(lambda: rig.last().get("action") == "STOP", 15, "landed, motors stopped")
    during = rig.truth[n0:]
    tilt = [math.acos(min(1.0, 1 - 2 * (t.q_WB[1] ** 2 + t.q_WB[2] ** 2))) for t in during]
    assert max(tilt) < 0.35, max(tilt)
    time.sleep(0.3)
    tr = rig.truth[-1]
    assert tr.on_ground and abs(tr.p_W[2]) < 0.02
    rig.wait(lambda: len(rig.summaries) == 1, 5, "summary")
    assert "imu_stale" in rig.summaries[0]["faults"]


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
        assert rig.ask("cmd/fly", {"scenario": "hover", "duration_s": 30.0})["ok"] is True
        rig.wait(lambda: rig.last().get("phase") == "hover", 10, "hover phase")
        rig.daemon.send_signal(signal.SIGTERM)
        rig.wait(lambda: rig.last().get("phase") in ("brake", "descend"), 2, "landing in place")
        assert rig.daemon.wait(20) == 0
        kinds = [e["kind"] for e in rig.events]
        assert "shutdown" in kinds and "failsafe" not in kinds
        tr = rig.truth[-1]
        assert tr.on_ground and tr.uc_state == UcState.DISARMED
        assert rig.flight_log().complete  # closed on the way out
        time.sleep(0.3)
    finally:
        stop.set()
        reader.join(2)
        notify.close()
    assert msgs[0].startswith("READY=1")
    assert msgs.count("WATCHDOG=1") >= 10  # every 0.5 s of ticks, from the loop
    stopping = [i for i, m in enumerate(msgs) if m.startswith("STOPPING=1")]
    assert stopping and "landing" in msgs[stopping[0]]
    # the watchdog keeps coming from the loop while it lands
    assert msgs[stopping[0]:].count("WATCHDOG=1") >= 4
