"""Pieces of `holofc demo` that need no daemon: child processes are stopped (also when they
ignore SIGTERM, and by the kernel when the demo itself is killed), truth vs reference,
the generated daemon config, argument checks."""

import math
import os
import signal
import subprocess
import sys
import textwrap
import time
from collections import namedtuple
from pathlib import Path

import numpy as np
import pytest

from holofc.ground.client import UsageError
from holofc.ground.demo import DemoConfig, _daemon_config
from holofc.ground.demo_procs import Child
from holofc.ground.demo_truth import ReferenceTrack, truth_errors

REPO = Path(__file__).resolve().parents[1]


def _gone(pid, timeout_s=5.0):
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return True
        # a zombie of ours counts as gone once reaped elsewhere; check its state
        try:
            if Path(f"/proc/{pid}/stat").read_text().split()[2] == "Z":
                return True
        except OSError:
            return True
        time.sleep(0.05)
    return False


def test_child_stops_on_sigterm_and_reports_code(tmp_path):
    c = Child("sleeper", [sys.executable, "-c", "import time; time.sleep(60)"], tmp_path)
    assert c.alive
    # -SIGTERM: it died of the SIGTERM, within the grace (after it: SIGKILL's code)
    t0 = time.monotonic()
    assert c.stop(grace_s=5) == -signal.SIGTERM
    assert not c.alive
    print(f"\nstopped in {(time.monotonic() - t0) * 1e3:.0f} ms")


def test_child_that_ignores_sigterm_is_killed_with_its_group(tmp_path):
    code = textwrap.dedent("""
        import signal, subprocess, sys, time
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        g = subprocess.Popen([sys.executable, "-c",
                              "import signal, time; signal.signal(signal.SIGTERM, "
                              "signal.SIG_IGN); time.sleep(60)"])
        print(g.pid, flush=True)
        time.sleep(60)
    """)
    c = Child("stubborn", [sys.executable, "-c", code], tmp_path)
    t_end = time.monotonic() + 5
    while not c.stdout_path.read_text().strip() and time.monotonic() < t_end:
        time.sleep(0.05)
    grandchild = int(c.stdout_path.read_text())
    assert c.stop(grace_s=0.5) is None  # had to be killed
    assert _gone(grandchild), "the child's own child survived"


def test_children_die_with_a_killed_demo(tmp_path):
    """SIGKILL the demo process: PR_SET_PDEATHSIG makes the kernel stop the child."""
    script = textwrap.dedent(f"""
        import sys, time
        sys.path.insert(0, {str(REPO)!r})
        from pathlib import Path
        from holofc.ground.demo_procs import Child
        c = Child("sleeper", [sys.executable, "-c", "import time; time.sleep(60)"],
                  Path({str(tmp_path)!r}))
        time.sleep(0.5)  # let the wrapper exec
        print(c.proc.pid, flush=True)
        time.sleep(60)
    """)
    demo = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    pid = int(demo.stdout.readline())
    os.kill(pid, 0)  # the child runs
    demo.send_signal(signal.SIGKILL)
    demo.wait(5)
    assert _gone(pid), "child of a SIGKILLed demo still alive"


def test_child_died_message_carries_its_stderr(tmp_path):
    c = Child("broken", [sys.executable, "-c",
                         "import sys; print('cannot open /dev/nothing', file=sys.stderr); "
                         "sys.exit(3)"], tmp_path)
    c.proc.wait(10)
    msg = c.died_message()
    assert "broken exited early with code 3" in msg and "cannot open /dev/nothing" in msg
    c.stop()


Truth = namedtuple("Truth", "t_ns p_W q_WB")


def _q_about_y(a):
    return (math.cos(a / 2), 0.0, math.sin(a / 2), 0.0)


def test_truth_errors_interpolate_the_reference_and_use_e_R():
    t = np.linspace(100.0, 110.0, 501)
    p_d = np.column_stack([np.sin(t), np.cos(t), np.full_like(t, 1.0)])
    pitch = 0.1 * np.sin(t)
    from holofc.model.so3 import rot_y

    R_d = np.array([rot_y(a) for a in pitch])
    ref = ReferenceTrack(t, p_d, R_d, "test")
    # truth at 50 Hz between the reference's samples, offset 2 cm in x, pitched 0.01 rad more
    tt = np.arange(100.0, 110.0, 0.02) + 0.007
    truth = [Truth(int(x * 1e9), (math.sin(x) + 0.02, math.cos(x), 1.0),
                   _q_about_y(0.1 * math.sin(x) + 0.01)) for x in tt]
    truth.append(Truth(int(200e9), (9.0, 9.0, 9.0), (1.0, 0, 0, 0)))  # outside: ignored
    out = truth_errors(ref, truth, "eight")
    assert out["samples"] == len(tt) - (tt[-1] > 110)
    assert out["position_error_m"]["mean"] == pytest.approx(0.02, abs=2e-4)
    assert out["position_error_m"]["max"] == pytest.approx(0.02, abs=5e-4)
    o = out["orientation_error_rad"]
    # nearest R_d: 0.01 rad plus up to one reference step of the sinusoid (0.1 * 0.02 rad)
    assert 0.009 < o["max_pitch"] < 0.013 and o["max_roll"] < 1e-9 and o["max_yaw"] < 1e-9


def test_truth_errors_say_why_when_nothing_to_compare():
    assert "no eight segment" in truth_errors(None, [], "eight")["note"]
    ref = ReferenceTrack(np.array([1.0, 2.0]), np.zeros((2, 3)), None, "telemetry")
    out = truth_errors(ref, [Truth(int(5e9), (0, 0, 0), (1, 0, 0, 0))], "eight")
    assert out["position_error_m"] is None and "do not overlap" in out["note"]
    out = truth_errors(ref, [Truth(int(1.5e9), (0, 0, 0.01), (1, 0, 0, 0))], "eight")
    assert out["position_error_m"]["mean"] == pytest.approx(0.01)
    assert out["orientation_error_rad"] is None and "no attitude" in out["note"]


def test_generated_daemon_config_is_valid_toml_for_the_ptys(tmp_path):
    import tomllib

    cfg = DemoConfig(scenario="hover", duration_s=10)
    text = _daemon_config(cfg, tmp_path, tmp_path / "imu.pty", tmp_path / "uc.pty",
                          f"unixsock-stream/{tmp_path}/daemon.sock")
    d = tomllib.loads(text)
    assert d["serial"]["imu"]["path"] == str(tmp_path / "imu.pty")
    assert d["zenoh"]["listen"] == [f"unixsock-stream/{tmp_path}/daemon.sock"]
    assert d["rt"]["fifo_priority"] == 0 and d["rt"]["lock_memory"] is False
    # no --params: the realistic gains, in a file the daemon loads
    from holofc.params import GAIN_PRESETS, load_params

    assert load_params(d["daemon"]["params"]).gains == GAIN_PRESETS["realistic"]
    try:
        from holofc.daemon.config import config_from_dict
    except ImportError:
        return  # the daemon's schema is not there yet; the TOML itself parsed
    config_from_dict(d, "demo")  # the daemon accepts what the demo writes
    rt = tomllib.loads(_daemon_config(cfg, tmp_path, tmp_path / "i", tmp_path / "u",
                                      "tcp/127.0.0.1:1", rt=True))
    assert rt["rt"]["fifo_priority"] > rt["rt"]["zenoh_fifo_priority"] > 0
    config_from_dict(rt, "demo --rt on")


@pytest.mark.parametrize("kw,msg", [
    ({"scenario": "loop"}, "scenario"), ({"duration_s": 0}, "duration"),
    ({"duration_s": math.inf}, "duration"), ({"vehicle": "a b"}, "vehicle"),
    ({"params_path": "/nonexistent.toml"}, "no such file"),
])
def test_demo_config_refuses_bad_values(kw, msg):
    with pytest.raises(UsageError, match=msg):
        DemoConfig(**kw)


def test_demo_default_durations_make_a_sensible_run():
    eight = DemoConfig()
    assert eight.scenario_s == pytest.approx(46.54, abs=0.01)  # one lap
    assert 60 < eight.expected_flight_s < 75


def test_save_truth_writes_the_samples_as_arrays(tmp_path):
    from holofc.ground.demo_truth import save_truth
    from holofc.protocol.messages import UcState
    from holofc.sim.world.emulate import Truth as EmuTruth

    samples = [EmuTruth(seq=i, t_ns=10**9 + i * 20_000_000, t_emu_s=0.02 * i,
                        uc_state=UcState.ARMED, on_ground=i == 0, diverged=False,
                        p_W=(0.0, 0.0, 0.1 * i), v_W=(0.0, 0.0, 5.0), q_WB=(1.0, 0.0, 0.0, 0.0),
                        omega_B=(0.0, 0.0, 0.0), alpha_rad=(0.0,) * 4, wbar_rad_s=(450.0,) * 4)
               for i in range(3)]
    path = save_truth(tmp_path / "truth.npz", samples)
    z = np.load(path)
    assert z["t_ns"].tolist() == [10**9, 10**9 + 20_000_000, 10**9 + 40_000_000]
    assert z["p_W"].shape == (3, 3) and z["p_W"][2, 2] == pytest.approx(0.2)
    assert z["q_WB"].shape == (3, 4) and z["on_ground"].tolist() == [True, False, False]


def test_reference_from_log_skips_rows_without_a_reference(tmp_path):
    """After a failsafe STOP mid-scenario the log keeps the phase code with p_d = NaN: those
    rows are not the reference (they made the demo's truth errors NaN, reported as null)."""
    from holofc.daemon.logrow import COLUMNS, PHASE_CODES
    from holofc.flightlog import FlightLog
    from holofc.ground.demo_truth import reference_from_log

    path = str(tmp_path / "f.mcap")
    ix = {c: i for i, c in enumerate(COLUMNS)}
    with FlightLog(path, COLUMNS) as log:
        for k in range(20):
            row = [0.0] * len(COLUMNS)
            row[ix["phase"]] = PHASE_CODES["eight"]
            row[ix["pd_x"]] = 0.01 * k
            if k >= 15:  # stopped: no reference any more
                for c in ("pd_x", "pd_y", "pd_z", "rpyd_roll", "rpyd_pitch", "rpyd_yaw"):
                    row[ix[c]] = math.nan
            log.append(10**9 + k * 2_000_000, row)
    ref = reference_from_log(path, "eight")
    assert ref is not None and len(ref.t_s) == 15 and np.all(np.isfinite(ref.p_d_W))
    truth = [Truth(10**9 + k * 2_000_000, (0.01 * k, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))
             for k in range(20)]
    out = truth_errors(ref, truth, "eight")
    assert out["samples"] == 15 and out["position_error_m"]["max"] == pytest.approx(0.0, abs=1e-12)


def test_cpu_plan_gives_the_daemon_a_cpu_of_its_own(monkeypatch):
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {0, 1, 3})
    assert DemoConfig(pin_cpus=None).cpu_plan() == ((3,), (0, 1))
    assert DemoConfig(pin_cpus=True).cpu_plan() == ((3,), (0, 1))
    assert DemoConfig().cpu_plan() == ((), ())            # default: not pinned
    monkeypatch.setattr(os, "sched_getaffinity", lambda pid: {2})
    assert DemoConfig(pin_cpus=None).cpu_plan() == ((), ())  # auto: nothing to split
    with pytest.raises(UsageError, match="needs 2 CPUs"):
        DemoConfig(pin_cpus=True)


def test_child_runs_on_the_cpus_it_is_given(tmp_path):
    cpu = sorted(os.sched_getaffinity(0))[0]
    c = Child("affinity", [sys.executable, "-c",
                           "import os; print(sorted(os.sched_getaffinity(0)))"], tmp_path,
              cpus=(cpu,))
    assert c.proc.wait(10) == 0
    assert c.stdout_path.read_text().strip() == f"[{cpu}]"


def test_demo_cli_passes_pin_and_emulator_args(monkeypatch):
    import holofc.ground.demo as demo
    from holofc.cli import main

    seen = {}

    def fake_run_demo(cfg):
        seen["cfg"] = cfg
        raise demo.DemoError("stop here")

    monkeypatch.setattr(demo, "run_demo", fake_run_demo)
    code = main(["demo", "--pin", "off", "--emulator-arg=--uc-phase-ms",
                 "--emulator-arg", "1.0"])
    assert code != 0
    assert seen["cfg"].pin_cpus is False
    assert seen["cfg"].extra_emulator_args == ("--uc-phase-ms", "1.0")
    assert seen["cfg"].shared_machine is False
    main(["demo", "--shared-machine", "--failsafe", "imu_stale_s=0.1"])
    assert seen["cfg"].shared_machine is True
    assert seen["cfg"].daemon_failsafe["imu_stale_s"] == 0.1
    assert seen["cfg"].daemon_failsafe["uc_timeout_s"] == 0.3


def test_signals_during_the_clean_up_are_held_then_raised():
    """A second SIGTERM/Ctrl-C must not cut the demo's clean-up short (a Zenoh subscriber
    left declared keeps a thread that stops the interpreter from exiting)."""
    from holofc.ground.demo_procs import signals_deferred

    before = signal.getsignal(signal.SIGTERM)
    steps = []
    with pytest.raises(KeyboardInterrupt):
        with signals_deferred():
            os.kill(os.getpid(), signal.SIGTERM)
            os.kill(os.getpid(), signal.SIGINT)
            steps.append("after the signals")   # the block ran on
    assert steps == ["after the signals"]
    assert signal.getsignal(signal.SIGTERM) is before
    # an exception already on its way is the one that leaves the block
    with pytest.raises(RuntimeError):
        with signals_deferred():
            os.kill(os.getpid(), signal.SIGTERM)
            raise RuntimeError("clean-up failed")
    with signals_deferred():  # no signal: nothing raised
        pass


def test_a_stall_of_the_machine_is_named_in_the_report():
    """The CI flight of 2026-12-13 (aa3bacc): the daemon's worst period error 123 ms and the
    emulator's worst lateness 117 ms, then uc_timeout: the report says the machine stalled
    the flight. So does steal time >= 50 ms in 0.2 s on one CPU alone; a late wake-up of
    one process alone, with no steal, is not called the machine's."""
    from holofc.ground.demo_report import format_report, machine_report

    emu = {"ticks": {"max_lateness_us": 116615.2}}
    late = {"loop_period_error_us": {"max": 123000.0}}
    quiet = {"total_ms": {"cpu0": 0.0, "cpu1": 10.0}, "max_in_window_ms": {"cpu0": 0.0,
                                                                          "cpu1": 10.0}}
    m = machine_report(late, emu, quiet)
    assert m["wakeup_delay_max_ms"] == {"daemon": 123.0, "emulator": pytest.approx(116.6152)}
    assert m["stalled"] is True and m["steal_max_ms"] == 10.0
    assert machine_report({"loop_period_error_us": {"max": 4800.0}}, emu, quiet)["stalled"] \
        is False
    stolen = {"total_ms": {"cpu0": 60.0}, "max_in_window_ms": {"cpu0": 60.0}}
    assert machine_report({"loop_period_error_us": {"max": 4800.0}}, None, stolen)["stalled"]
    nothing = machine_report({}, None, None)
    assert nothing["stalled"] is False and nothing["steal_max_ms"] is None
    r = {"scenario": "eight", "passed": False, "checks": {"no_failsafe": False},
         "machine": m, "shared_machine": True}
    text = format_report(r)
    assert "FAILED (no_failsafe)" in text
    assert "daemon 123.0 ms, emulator 116.6 ms; CPU steal at most 10 ms" in text
    assert "the bounds for a shared machine" in text
    assert "stalled the flight" in text and "failsafe doing its job" in text
    r["machine"] = machine_report({"loop_period_error_us": {"max": 4800.0}}, emu, quiet)
    assert "stalled the flight" not in format_report(r)


def test_shared_machine_widens_the_bounds_and_explicit_ones_win(tmp_path):
    from holofc.ground.demo import SHARED_MACHINE_FAILSAFE

    cfg = DemoConfig(shared_machine=True, failsafe={"overrun_ticks": 50},
                     extra_emulator_args=("--uc-timeout-ms", "150"))
    assert cfg.daemon_failsafe == {**SHARED_MACHINE_FAILSAFE, "overrun_ticks": 50}
    assert cfg.emulator_args == ("--uc-timeout-ms", "300", "--uc-timeout-ms", "150")
    text = _daemon_config(cfg, tmp_path, tmp_path / "imu", tmp_path / "uc", 7447)
    assert "uc_timeout_s = 0.3" in text and "overrun_ticks = 50" in text
    plain = DemoConfig()
    assert plain.daemon_failsafe == {} and plain.emulator_args == ()
    assert "[failsafe]" not in _daemon_config(plain, tmp_path, tmp_path / "i", tmp_path / "u",
                                              7447)
