"""`holofc demo` end to end: emulated boards + daemon + ground client, as `make demo` runs it.

Two short flights (hover 10 s, a 12 s piece of the eight), each ~35 s of wall time. Skipped,
with the reason, only while the daemon or the emulator module does not exist.
"""

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from holofc.ground.demo import missing_components

pytestmark = [pytest.mark.integration,
              pytest.mark.skipif(bool(missing_components()),
                                 reason="demo needs " + "; ".join(missing_components()))]

KEYS = ("position_error_m", "orientation_error_rad", "loop_period_error_us", "tick_compute_us",
        "deadline_misses", "imu_frames", "uc_frames_sent", "mocap_samples", "failsafe_events",
        "log_path", "truth", "checks", "passed", "timing_s", "exit_codes")


def _processes_mentioning(text):
    """Pids whose command line contains text (our run directory): leftovers of the demo."""
    found = []
    for pid in os.listdir("/proc"):
        if not pid.isdigit() or int(pid) == os.getpid():
            continue
        try:
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            continue
        if text in cmd:
            found.append((int(pid), cmd))
    return found


#: faults a stall of this shared VM raises on its own (a loop or emulator wake-up tens of ms
#: late; the uC board's command timeout behind a host stalled longer than it): a flight that
#: failed on these alone, with the loop starved or the machine seen to stop both processes,
#: is flown once more, and the retry is reported
TIMING_FAULTS = {"overrun", "imu_stale", "mocap_stale", "uc_timeout", "uc_not_armed"}


def _starved(report) -> float:
    """Fraction of the 500 Hz deadlines the daemon missed in the flight."""
    ticks = max(1.0, 500.0 * float(report.get("duration_s") or 0.0))
    return float(report.get("deadline_misses") or 0) / ticks


def _machine_stopped(report) -> bool:
    """The machine took a CPU away >= 50 ms (steal) or stopped both processes that long."""
    return bool((report.get("machine") or {}).get("stalled"))


def _machine(report) -> str:
    m = report.get("machine") or {}
    return (f"wake-up delays {m.get('wakeup_delay_max_ms')} ms, steal at most "
            f"{m.get('steal_max_ms')} ms in 0.2 s")


def _demo(tmp_path, *args):
    """Fly once; a flight whose loop was starved (> 1 % of deadlines missed) or stopped with
    the emulator (a stall of the shared machine, not the code) and that failed on timing
    faults only is flown once more; failing so twice, the test is skipped with the measured
    reason, since a real-time flight cannot be judged on a machine that does not keep real
    time. A flight that fails otherwise fails the test."""
    report, keep = _demo_once(tmp_path / "run", *args)
    for attempt in (1, 2):
        faults = set(report.get("faults") or [])
        starved = _starved(report)
        stopped = _machine_stopped(report)
        if report["passed"] and starved <= 0.01:
            break
        if not (starved > 0.01 or stopped) or not (faults and faults <= TIMING_FAULTS):
            break                      # real time kept, or a fault timing does not explain
        why = (f"{starved:.1%} of the deadlines missed, machine {_machine(report)}, faults "
               f"{sorted(faults)}")
        if attempt == 2:
            pytest.skip(f"the machine starved or stopped the 500 Hz loop twice ({why}): "
                        f"no real-time verdict")
        import warnings

        warnings.warn(f"demo flight starved or stopped by the machine ({why}): flown once "
                      f"more", stacklevel=2)
        report, keep = _demo_once(tmp_path / "run_retry", *args)
    failed = {k: v for k, v in report["checks"].items() if not v}
    assert not failed, (f"failed checks {sorted(failed)}; estimate "
                        f"{report['orientation_error_rad']}, truth {report['truth']}, failsafe "
                        f"events {report['failsafe_events']}, faults {report.get('faults')}, "
                        f"machine {_machine(report)}")
    return report, keep


#: The test machine is shared and stops processes for tens of ms at times (seen: 50-160 ms,
#: CPU steal; in CI 108 and 125 ms), which the deployed daemon under SCHED_FIFO on its own
#: board does not see; as in test_daemon_loopback.py the bounds a stall trips are widened
#: (--shared-machine: overrun 200 ms, stale links, the uC command timeout on both sides 300
#: ms) so the flight pipeline is tested, not the VM. The default bounds are tested on an
#: injected clock and in test_emulate_units.py.
LOADED_MACHINE = ("--shared-machine",)


def _demo_once(keep, *args):
    r = subprocess.run([sys.executable, "-m", "holofc.cli", "demo", *args, *LOADED_MACHINE,
                        "--json", "--keep", str(keep)], capture_output=True, text=True,
                       timeout=150)
    leftovers = _processes_mentioning(str(keep))
    assert not leftovers, f"processes left behind: {leftovers}"
    lines = r.stdout.strip().splitlines()
    assert len(lines) == 1, f"exit {r.returncode}\nstdout:\n{r.stdout}\nstderr:\n{r.stderr}"
    report = json.loads(lines[0])  # exactly one JSON object on stdout, also when a check fails
    assert "[demo" in r.stderr and "landed" in r.stderr  # progress goes to stderr
    failed = {k: v for k, v in report["checks"].items() if not v}
    assert r.returncode == (0 if report["passed"] else 1)
    if failed:
        print(f"demo failed checks {sorted(failed)}; stderr:\n{r.stderr[-3000:]}")
    return report, keep


def _check_flight(rep, scenario_s):
    for k in KEYS:
        assert k in rep, k
    assert rep["passed"] is True, rep["checks"]
    assert all(rep["checks"].values())
    assert rep["exit_codes"] == {"daemon": 0, "emulator": 0}
    # tracking: the daemon's own (estimate) and the emulator's truth
    assert rep["position_error_m"]["mean"] < 0.05
    assert rep["truth"]["position_error_m"]["mean"] < 0.05
    assert rep["truth"]["position_error_m"]["max"] < 0.15
    assert rep["truth"]["samples"] > 0.8 * 50 * scenario_s  # 50 Hz truth over the scenario
    assert max(rep["orientation_error_rad"].values()) < 0.1
    # no failsafe, links sane
    fs = rep["failsafe_events"]
    assert fs == 0 or fs == []
    flight_s = rep["timing_s"]["flight"]
    imu = rep["imu_frames"]
    assert imu["ok"] > 0.9 * 250 * flight_s  # IMU_DATA at 250 Hz
    assert imu["crc_errors"] == 0 and imu["lost"] <= 0.001 * imu["ok"] + 2
    assert rep["uc_frames_sent"] > 0.9 * 250 * flight_s
    assert rep["mocap_samples"]["accepted"] > 0.9 * 200 * flight_s
    assert rep["mocap_samples"]["rejected"] <= 0.01 * rep["mocap_samples"]["accepted"]
    lp = rep["loop_period_error_us"]
    assert lp["p50"] < 500 and rep["tick_compute_us"]["p50"] < 2000
    assert rep["deadline_misses"] <= 0.01 * 500 * flight_s


def test_demo_hover(tmp_path):
    rep, keep = _demo(tmp_path, "--scenario", "hover", "--duration", "10")
    assert rep["scenario"] == "hover"
    _check_flight(rep, 10.0)
    assert Path(rep["log_path"]).is_file() and rep["log_kept"] is True
    assert (keep / "daemon.toml").is_file()
    assert rep["figures"] and all(Path(p).is_file() for p in rep["figures"])


def test_demo_short_eight(tmp_path):
    rep, _ = _demo(tmp_path, "--scenario", "eight", "--duration", "12")
    assert rep["scenario"] == "eight"
    _check_flight(rep, 12.0)


def test_demo_reports_a_child_that_dies(tmp_path):
    """An emulator that exits at once (bad argument): the demo stops, names it, quotes its
    stderr, exits non-zero and leaves nothing running."""
    from holofc.ground.demo import DemoConfig, DemoError, run_demo

    keep = tmp_path / "run"
    cfg = DemoConfig(scenario="hover", duration_s=5, keep_dir=str(keep), progress=False,
                     extra_emulator_args=("--no-such-option",))
    t0 = time.monotonic()
    with pytest.raises(DemoError) as exc:
        run_demo(cfg)
    msg = str(exc.value)
    assert "emulator exited early with code 2" in msg and "--no-such-option" in msg
    assert time.monotonic() - t0 < 30
    assert not _processes_mentioning(str(keep))
