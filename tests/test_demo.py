"""`holofc demo`: in lockstep (deterministic, the demo's flight judged) and once in real time.

The real-time demo is the smoke flight of the emulated hardware as `make demo` runs it, with
the deployed failsafe bounds: on this shared machine a stall of tens of ms may end it on
a failsafe (docs/performance.md, "The tick, and what it costs"), so it asserts only what
such a stall cannot change (the demo ends, reports, leaves nothing running, the failsafes
act) and prints the loop's timing; and that `holofc replay` of its flight log gives the
flown commands bit for bit. The flights' verdicts (tracking, no failsafe) are the lockstep demo's.
"""

import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from holofc.ground.demo import missing_components

pytestmark = [pytest.mark.skipif(bool(missing_components()),
                                 reason="demo needs " + "; ".join(missing_components()))]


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


def _holofc(*args, timeout=150):
    return subprocess.run([sys.executable, "-m", "holofc.cli", *args], capture_output=True,
                          text=True, timeout=timeout)


# -- lockstep ---------------------------------------------------------------------------------
def test_lockstep_demo_passes_and_replays(tmp_path):
    a = _holofc("demo", "--lockstep", "--scenario", "eight", "--duration", "12", "--seed", "2",
                "--json", "--keep", str(tmp_path / "a"))
    assert a.returncode == 0, a.stderr
    ra = json.loads(a.stdout)
    assert ra["passed"] and all(ra["checks"].values()), ra["checks"]
    assert len(ra["log_sha256"]) == 64
    assert ra["truth"]["position_error_m"]["mean"] < 0.01
    assert ra["lockstep"]["sim_s"] > 20.0
    assert Path(ra["log_path"]).is_file() and ra["figures"]
    rep = _holofc("replay", ra["log_path"], "--json", timeout=120)
    assert rep.returncode == 0 and json.loads(rep.stdout)["identical"] is True
    # the same flight log from another process (hash seeds, import order): the text
    # report's sha256 against the JSON one's
    text = _holofc("demo", "--lockstep", "--scenario", "hover", "--duration", "3")
    js = _holofc("demo", "--lockstep", "--scenario", "hover", "--duration", "3", "--json")
    assert text.returncode == 0 and "PASSED" in text.stdout
    assert f"flight log sha256 {json.loads(js.stdout)['log_sha256']}" in text.stdout


def test_lockstep_demo_refuses_bad_arguments():
    r = _holofc("demo", "--lockstep", "--seed", "-1")
    assert r.returncode == 2 and "--seed" in r.stderr
    r = _holofc("demo", "--lockstep", "--failsafe", "overrun_ticks=1")
    assert r.returncode == 2 and "overrun_ticks" in r.stderr


# -- real time --------------------------------------------------------------------------------
@pytest.mark.integration
def test_real_time_demo_smoke_flight_and_its_replay(tmp_path):
    keep = tmp_path / "run"
    r = _holofc("demo", "--scenario", "hover", "--duration", "6", "--json", "--keep", str(keep))
    assert not _processes_mentioning(str(keep)), "processes left behind"
    lines = r.stdout.strip().splitlines()
    assert len(lines) == 1, f"exit {r.returncode}\nstdout:\n{r.stdout}\nstderr:\n{r.stderr}"
    rep = json.loads(lines[0])  # exactly one JSON object on stdout, also when a check fails
    assert "[demo" in r.stderr  # progress goes to stderr
    assert r.returncode == (0 if rep["passed"] else 1)
    m = rep.get("machine") or {}
    print(f"\nreal-time demo: passed {rep['passed']}, faults {rep.get('faults')}, loop period "
          f"error {rep.get('loop_period_error_us')} us, tick compute "
          f"{rep.get('tick_compute_us')} us, {rep.get('deadline_misses')} misses, machine "
          f"wake-up delays {m.get('wakeup_delay_max_ms')} ms, steal {m.get('steal_max_ms')} ms")
    assert rep["exit_codes"] == {"daemon": 0, "emulator": 0}
    # the flight completed, or a failsafe ended it (a stall of this machine)
    assert rep["checks"]["flew_and_landed"] or rep.get("failsafe_events"), rep["checks"]
    assert rep["imu_frames"]["crc_errors"] == 0
    # CPU per tick of the flight, the daemon's own clocks; /proc's outside view beside it
    cpu = rep["cpu_per_tick_us"]
    print(f"CPU per tick {cpu} us, daemon memory {rep['daemon_rss_mb']} MB, /proc "
          f"{rep['daemon_proc']}")
    assert cpu["ticks"] > 500 * 5 and cpu["process"] >= cpu["main_thread"] >= cpu["core_step"] > 0
    assert rep["daemon_rss_mb"]["rss"] > 10 and rep["daemon_proc"]["cpu_per_2ms_us"] > 0
    assert Path(rep["log_path"]).is_file() and rep["log_kept"] is True
    assert (keep / "daemon.toml").is_file()
    # the core flown again on what the real-time flight received: the same commands
    out = _holofc("replay", rep["log_path"], "--json", timeout=120)
    res = json.loads(out.stdout)
    assert out.returncode == 0 and res["identical"] is True, res
    assert res["ticks"] > 500 * 10


@pytest.mark.integration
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
    # the exit was seen (not a step's timeout, which names the step): the time is printed
    assert "emulator exited early with code 2" in msg and "--no-such-option" in msg
    print(f"\nthe demo stopped {time.monotonic() - t0:.1f} s after it started")
    assert not _processes_mentioning(str(keep))
