"""Where the offline simulator's step goes, by compiled function: callgrind's view.

holofc.tickcount counts Python methods (sections). This counts the C functions under
them: the interpreter's (attribute lookup, float and list allocation, frames), numpy's
and holofc._native's. The eight is run under callgrind for SHORT and LONG simulated
seconds with collection on inside run_sim only; what the longer run adds per 2 ms step
is each function's steady state, inclusive (its callees in it), as with count_sim.

    python tools/sim_profile.py [--mode realistic|ideal] [--top 60] [--short 0.5 --long 2]

Needs valgrind (callgrind_annotate comes with it) and holofc._probe. Takes ~3 min.
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

CHILD = """
import sys
import scipy.linalg, scipy.optimize  # imported where first used: not the sim's step
from holofc import _probe
from holofc.params import Params
from holofc.sim.plant.closed_loop import SimConfig, run_sim
p = Params()
run_sim(SimConfig(scenario="eight", mode=sys.argv[1], duration_s=0.2), p)  # first calls
cfg = SimConfig(scenario="eight", mode=sys.argv[1], duration_s=float(sys.argv[2]))
_probe.cg_zero()
_probe.counted_call(run_sim, cfg, p)
_probe.cg_dump("sim")
"""

# a callgrind_annotate line: "  1,234 (12.3%)  file:function [object]"
_LINE = re.compile(r"^\s*([\d,]+)\s+\(\s*[\d.]+%\)\s+(.*)$")
_CHAIN = re.compile(r"PROGRAM TOTALS|events annotated|_PyEval_|pythonrun\.c|main\.c|"
                    r"counted_call|libc-start|libc_start|\(below main\)|^\?\?\?:0x")
_NOISE = re.compile(r"/tmp/python-build[^ ]*?/Python-[\d.]+/|\[[^]]*\]$")


def _run(mode: str, duration_s: float, out: str) -> str:
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1")
    cmd = ["valgrind", "--tool=callgrind", "--collect-atstart=no", "--dump-instr=no",
           f"--callgrind-out-file={out}", sys.executable, "-c", CHILD, mode, str(duration_s)]
    p = subprocess.run(cmd, env=env, capture_output=True, text=True)
    dump = f"{out}.1"           # the client request's dump (cg_dump)
    if p.returncode != 0 or not Path(dump).exists():
        raise SystemExit(f"callgrind run failed ({p.returncode}): {p.stderr[-1500:]}")
    return dump


def _inclusive(dump: str) -> dict[str, int]:
    txt = subprocess.run(["callgrind_annotate", "--inclusive=yes", "--threshold=100", dump],
                         capture_output=True, text=True, check=True).stdout
    return parse_annotate(txt)


def parse_annotate(txt: str) -> dict[str, int]:
    """{function: inclusive instructions} of callgrind_annotate's listing: one name per
    function (the build directory and object dropped, holofc's files by their repo
    path), the largest figure where a name repeats; call-tree lines and inlined header
    functions left out."""
    costs: dict[str, int] = {}
    for line in txt.splitlines():
        m = _LINE.match(line)
        if not m:
            continue
        name = _NOISE.sub("", m.group(2)).strip()
        name = re.sub(r"^\S*?/(holofc|firmware)/", r"\1/", name)   # one name per file
        if name.startswith("=>") or "pycore_" in name or "Include/" in name:
            continue         # call-tree lines; inlined header functions (in their callers)
        costs[name] = max(costs.get(name, 0), int(m.group(1).replace(",", "")))
    return costs


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--mode", choices=("realistic", "ideal"), default="realistic")
    ap.add_argument("--top", type=int, default=60)
    ap.add_argument("--short", type=float, default=0.5)
    ap.add_argument("--long", type=float, default=2.0)
    a = ap.parse_args(argv)
    if not 0 < a.short < a.long:
        ap.error("need 0 < --short < --long")
    with tempfile.TemporaryDirectory(prefix="holofc-prof-") as d:
        short = _inclusive(_run(a.mode, a.short, f"{d}/short"))
        long_ = _inclusive(_run(a.mode, a.long, f"{d}/long"))
    from holofc.params import Params

    steps = (a.long - a.short) * Params().rates.control_hz   # the world's 2 ms steps
    rows = sorted(((long_[k] - short.get(k, 0)) / steps, k) for k in long_)
    rows.reverse()
    total = (long_.get("PROGRAM TOTALS", 0) - short.get("PROGRAM TOTALS", 0)) / steps
    print(f"offline {a.mode} eight: {total / 1e3:.1f}k instructions a 2 ms step, "
          f"steady state ({a.short:g} s and {a.long:g} s under callgrind); "
          "inclusive, per step:")
    shown = 0
    for v, k in rows:
        if v < total * 0.005 or shown >= a.top:
            break
        if v >= total * 0.98 or _CHAIN.search(k):   # the interpreter's way to run_sim
            continue
        print(f"{v / 1e3:9.1f}k  {k[:110]}")
        shown += 1
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
