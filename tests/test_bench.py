"""`holofc bench`'s command line and report shape (the figures are the bench's to print,
never a pass/fail on their values here)."""

import json
import subprocess
import sys


def _bench(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "holofc.cli", "bench", *args],
                          capture_output=True, text=True, timeout=300)


def test_bench_without_counts_reports_its_timings_and_progress():
    p = _bench("--steps", "200", "--duration", "0.5", "--no-ticks", "--no-daemon", "--json")
    assert p.returncode == 0, p.stderr
    r = json.loads(p.stdout)
    assert {"controller_step_us", "plant_step_us", "realtime_factor", "bench_wall_s",
            "loadavg"} <= set(r)
    assert "python_paths" not in r and "sim_instructions" not in r   # behind flags now
    assert "[bench" in p.stderr and "done" in p.stderr


def test_bench_options_refuse_bad_values():
    for args, says in ((["--daemon-window", "0"], "--daemon-window"),
                       (["--tick-sample", "-1"], "--tick-sample")):
        p = _bench(*args)
        assert p.returncode == 2 and says in p.stderr, p.stderr
