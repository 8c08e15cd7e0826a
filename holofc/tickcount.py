"""What one tick of the flight core costs, counted: instructions, allocations, collections.

Wall time on a shared VM says little about the Atom Z5xx the vehicle carries
(docs/performance.md, "Counted, not timed"); instructions do not depend on the machine's
load or clock. The harness is the lockstep flight (holofc.sim.lockstep): the eight-shape
flown from the ground, start to disarm, with the emulated boards. Each call of FlightCore.step is
counted on its own:

  instructions   the flight is flown natively and the core's inputs recorded; a child
                 under valgrind's callgrind flies the core alone on them (record_flight)
                 with collection off; the compiled holofc._probe turns it on around the
                 step only (CALLGRIND_TOGGLE_COLLECT) and dumps after it; the child reads
                 each dump's total and deletes it. Figures: Ir (instructions executed,
                 interpreter, numpy and holofc._native included) per FLYING tick.
  allocations    a native run (no valgrind): blocks allocated during the step (holofc.
                 _probe's counting allocator: malloc/calloc of the raw, mem and object
                 domains), net blocks (sys.getallocatedblocks after - before) and GC
                 collections that started inside a FLYING step (gc.callbacks).

  retained       tracemalloc snapshots, FLYING ticks apart, of what holofc's flight-side
                 code allocated and still holds (count_retained): the "0 net
                 allocations" figure (the step's own net count includes the row and
                 bytes it hands to the shell, which frees them after the step).
  sections       where a tick's instructions go (count_sections): each named callable
                 of the core (its path from the core: "_on_pose", "stack.step",
                 "sup.update") through a C function of its own (holofc._probe.Section),
                 its inclusive cost read from one callgrind child's dump.

The flight is flown with the flight log open, as the daemon flies: the core makes its
log row every tick. count_ticks() returns instructions and memory; `holofc bench`
reports them as tick_instructions and tick_memory. HOLOFC_NATIVE=0 in the child's
environment counts the numpy paths. From the command line:

  python -m holofc.tickcount [DURATION_S]                     count_ticks, JSON
  python -m holofc.tickcount --sections [DURATION_S [NAMES]]  count_sections, a table
  python -m holofc.tickcount --sim MODE [DURATION_S [NAMES]]  count_sim: the offline
                 simulator's eight, steady state, set-up and per-step sections
"""

from __future__ import annotations

import gc
import json
import os
import pickle
import platform
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

__all__ = ["count_ticks", "count_instructions", "count_memory", "stats", "have_valgrind"]


def _child_env(native: bool | None) -> dict:
    """A counted child's environment: the paths chosen (None: as in this process) and
    BLAS on one thread. OpenBLAS's worker threads spin while they wait, and valgrind runs
    a process's threads one at a time, so a spinning worker's instructions were counted
    as the simulator's: the realistic run's set-up (one scipy.linalg.expm) counted 0.5G
    to 27G on the same commit. The flight code's matrices are 6 x 8 at most."""
    env = dict(os.environ)
    if native is not None:
        env["HOLOFC_NATIVE"] = "1" if native else "0"
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        env.setdefault(var, "1")
    return env


def _precompile() -> None:
    """Byte-compile holofc's modules before a child is counted: a module the child
    imports lazily whose .pyc is stale would otherwise be compiled under callgrind and
    counted (a bench right after an edit counted the realistic simulator's 2 s at 11.0G
    instructions instead of 1.0G)."""
    import compileall

    compileall.compile_dir(str(Path(__file__).resolve().parent), quiet=2)


def have_valgrind() -> bool:
    """valgrind on PATH and holofc._probe built with callgrind's client requests."""
    try:
        from holofc import _probe
    except ImportError:
        return False
    return bool(_probe.has_callgrind) and shutil.which("valgrind") is not None


def stats(v) -> dict:
    """mean, p50, p99, max (and n) of a sequence of per-tick figures."""
    a = np.asarray(v, dtype=float)
    if a.size == 0:
        return {"n": 0, "mean": None, "p50": None, "p99": None, "max": None}
    return {"n": int(a.size), "mean": float(a.mean()), "p50": float(np.percentile(a, 50)),
            "p99": float(np.percentile(a, 99)), "max": float(a.max())}


def _dump_total(path: str) -> int:
    """The "totals: N" of a callgrind dump (its last line; Python reading the whole file
    line by line is slow under valgrind), and the file removed."""
    with open(path, "rb") as f:
        f.seek(max(0, os.fstat(f.fileno()).st_size - 64))
        tail = f.read()
    os.unlink(path)
    k = tail.rfind(b"totals:")
    if k < 0:
        raise RuntimeError(f"{path}: no totals line")
    return int(tail[k + 7:].split()[0])


def _lockstep_cfg(duration_s: float | None, seed: int, log_path: str | None):
    """The eight with the flight log open, as the daemon flies: the core makes its log
    row every tick (the shell's writing of it is not the core's and is not counted)."""
    from holofc.sim.lockstep import LockstepConfig

    return LockstepConfig(scenario="eight", duration_s=duration_s, seed=seed,
                          log_path=log_path)


def _fly(duration_s, seed, wrap) -> tuple:
    """The eight in lockstep, with FlightCore.step replaced by wrap(core, step) on the
    first tick; returns (LockstepResult, flying flags per tick)."""
    from holofc.daemon.supervisor import State
    from holofc.sim.lockstep import run_lockstep

    flying: list[bool] = []
    installed: list = []

    def hook(core, t_s):
        if not installed:
            core.step = wrap(core, core.step)
            installed.append(True)

    def after(core, world, t_s, out):
        flying.append(core.sup.state is State.FLYING)
        return False

    with tempfile.TemporaryDirectory(prefix="holofc-tick-") as d:
        res = run_lockstep(_lockstep_cfg(duration_s, seed, str(Path(d) / "flight.mcap")),
                           core_hook=hook, after_tick=after)
    return res, flying


# -- instructions -------------------------------------------------------------------
# Under callgrind the emulated world would cost ~1000x its native time and every dump
# walks every cost centre of the process; so the flight is flown natively first, the
# core's inputs of every tick recorded with the core's snapshot before its first tick,
# and the child under valgrind flies the core alone on those inputs (as `holofc replay`
# does: the same inputs give the same outputs, checked tick by tick on the uC bytes),
# with instrumentation started after the imports and the unpickling.
def record_flight(path: str | Path, duration_s: float | None = None, seed: int = 0) -> dict:
    """Fly the eight in lockstep and write what the core saw: its snapshot before tick
    one, then per tick (t_ns, tick, missed, CoreInput) and what it sent to the uC."""
    ticks: list = []
    snap: list = []
    flying: list[bool] = []
    sent: list[bytes] = []

    def wrap(core, step):
        snap.append(core.snapshot())

        def recording_step(t_ns, tick, missed, inp):
            ticks.append((t_ns, tick, missed, pickle.dumps(inp)))
            out = step(t_ns, tick, missed, inp)
            sent.append(out.uc_tx)
            return out
        return recording_step

    res, flying = _fly(duration_s, seed, wrap)
    with open(path, "wb") as f:
        pickle.dump({"snapshot": snap[0], "ticks": ticks, "flying": flying, "uc_tx": sent,
                     "outcome": res.outcome, "sim_s": res.sim_s}, f,
                    protocol=pickle.HIGHEST_PROTOCOL)
    return {"outcome": res.outcome, "sim_s": res.sim_s, "ticks": len(ticks)}


def _load_recorded(rec_path: str) -> tuple:
    """Under callgrind: the recorded flight, the core restored from its snapshot, and
    the per-tick inputs unpickled."""
    from holofc import _probe
    from holofc.core.pipeline import FlightCore

    if not _probe.on_valgrind():
        raise RuntimeError("not under valgrind")
    with open(rec_path, "rb") as f:
        rec = pickle.load(f)
    core = FlightCore.restore(rec["snapshot"])
    return rec, core, [(t, k, m, pickle.loads(b)) for t, k, m, b in rec["ticks"]]


def _child_instructions(rec_path: str, out_prefix: str, sample: int, seed: int) -> dict:
    """Under callgrind: the recorded ticks, FLYING ones counted. A dump costs several
    steps (callgrind walks every cost centre of the process; docs/performance.md), so the
    per-tick figures come from a sample of FLYING ticks drawn at random (seeded: a
    fixed stride would alias with the 2-tick spin, 2.5-tick mocap and ~9-tick tilt
    periods), each closed by a dump of its own; the ticks between two samples are
    counted too and dumped as one block, so that the total, hence the mean, is exact.
    sample <= 0: every FLYING tick on its own."""
    from holofc import _probe
    from holofc import native as native_sel

    rec, core, inputs = _load_recorded(rec_path)
    flying = rec["flying"]
    n_fly = sum(flying)
    picked = np.zeros(len(inputs), dtype=bool)
    if sample <= 0 or sample >= n_fly:
        picked[:] = flying
    else:
        idx = np.flatnonzero(flying)
        picked[np.random.default_rng([seed, 11]).choice(idx, sample, replace=False)] = True
    sent = rec["uc_tx"]
    pid = os.getpid()
    dumps = [0]

    def read_dump() -> int:
        dumps[0] += 1
        return _dump_total(f"{out_prefix}.{pid}.{dumps[0]}")

    sampled: list[int] = []
    total = 0
    pending = 0               # FLYING ticks counted since the last dump
    mismatched = 0
    counted, dump, step = _probe.counted_call, _probe.cg_dump, core.step
    gc.collect()
    _probe.cg_start()
    _probe.cg_zero()
    for i, (t_ns, tick, missed, inp) in enumerate(inputs):
        if picked[i] and pending:
            dump("block")
            total += read_dump()
            pending = 0
        if flying[i]:
            out = counted(step, t_ns, tick, missed, inp)
            pending += 1
        else:
            out = step(t_ns, tick, missed, inp)
        if picked[i]:
            dump("tick")
            ir = read_dump()
            sampled.append(ir)
            total += ir
            pending = 0
        if out.uc_tx != sent[i]:
            mismatched += 1
    if pending:
        dump("block")
        total += read_dump()
    return {"sampled": sampled, "total": total, "flying_ticks": n_fly, "ticks": len(inputs),
            "outcome": rec["outcome"], "sim_s": rec["sim_s"],
            "native": native_sel.native_enabled(), "uc_tx_mismatched_ticks": mismatched}


def count_instructions(duration_s: float | None = None, seed: int = 0, *,
                       native: bool = True, sample: int = 1000,
                       valgrind: str = "valgrind") -> dict:
    """Instructions per FLYING tick of FlightCore.step over the eight in lockstep
    (callgrind, on the recorded inputs; native=False: the numpy paths)."""
    if not have_valgrind():
        raise RuntimeError("tick instructions need valgrind and holofc._probe built with "
                           "valgrind/callgrind.h (Debian: apt-get install valgrind)")
    from holofc import native as native_sel

    _precompile()
    with tempfile.TemporaryDirectory(prefix="holofc-cg-") as d:
        rec = str(Path(d) / "flight.pickle")
        if native and native_sel.native_enabled():
            record_flight(rec, duration_s, seed)
        else:
            with native_sel.python_paths():
                record_flight(rec, duration_s, seed)
        prefix = str(Path(d) / "cg")
        result = str(Path(d) / "result.json")
        env = _child_env(native)
        cmd = [valgrind, "--tool=callgrind", "--instr-atstart=no", "--collect-atstart=no",
               f"--callgrind-out-file={prefix}.%p", "--dump-line=no", "--dump-instr=no",
               sys.executable, "-m", "holofc.tickcount", "--child", rec, prefix, result,
               str(sample), str(seed)]
        p = subprocess.run(cmd, env=env, capture_output=True, text=True)
        if p.returncode != 0 or not Path(result).exists():
            raise RuntimeError(f"callgrind run failed ({p.returncode}): {p.stderr[-2000:]}")
        r = json.loads(Path(result).read_text())
    st = stats(r["sampled"])
    st["mean"] = r["total"] / r["flying_ticks"] if r["flying_ticks"] else None  # exact
    st["mean_sampled"] = float(np.mean(r["sampled"])) if r["sampled"] else None
    return {"native": r["native"], "outcome": r["outcome"], "sim_s": r["sim_s"],
            "ticks": r["ticks"], "flying_ticks": r["flying_ticks"], "sampled": len(r["sampled"]),
            "uc_tx_mismatched_ticks": r["uc_tx_mismatched_ticks"],
            "total_flying": r["total"], "flying": st}


# -- sections -----------------------------------------------------------------------
# Where a tick's instructions go: each section (a method of the core or of one of its
# parts, named by its path from the core: "_on_pose", "stack.step", "sup.update") is
# wrapped, on its class, in a holofc._probe.Section, which calls it through a C function
# of its own (section_<i>); one callgrind child flies the recorded ticks with collection
# on during FLYING steps only, and each section's inclusive cost in the dump (what its
# calls cost, callees included) over the FLYING ticks is its share of the mean. "step"
# is the whole tick, for the shares to be read against. (Until 2026-12-24 each section
# had a child of its own: 16 callgrind runs for the table.)
SECTIONS = ("step", "_control", "_row", "_on_pose", "mocap.on_payload", "stack.on_mocap",
            "rates_from_pose.on_pose", "imu.on_bytes", "stack.on_imu", "_update_health",
            "sup.update", "_fly_tick", "plan.sample", "stack.step", "_send_commands",
            "flight.add")


def _resolve(core, path: str):
    *owner_path, name = path.split(".")
    owner = core
    for part in owner_path:
        owner = getattr(owner, part)
    return owner, name


def _child_sections(rec_path: str, sections: list[str], out_prefix: str) -> dict:
    from holofc import _probe
    from holofc.daemoncount import parse_dump

    rec, core, inputs = _load_recorded(rec_path)
    flying = rec["flying"]
    counted = _probe.counted_call
    if len(sections) > _probe.N_SECTIONS:
        raise ValueError(f"at most {_probe.N_SECTIONS} sections in one run")
    pending = dict(enumerate(sections))
    where: dict[int, str] = {}

    def install() -> None:
        """At the FLYING ticks where the owners exist (core.plan is set inside the first
        one), on their classes (an object replaced later, core.plan by a landing, is of
        the same class: counted too; calls_per_tick says how often)."""
        for i, path in list(pending.items()):
            if path == "step":
                continue
            try:
                owner, name = _resolve(core, path)
            except AttributeError:
                continue                # not there yet: the next FLYING tick tries again
            if owner is None:
                continue
            cls = type(owner)
            inner = getattr(cls, name, None)
            if inner is None or name in getattr(owner, "__dict__", {}):
                where[i] = f"{path}: an instance attribute, not a method"
                del pending[i]
                continue
            setattr(cls, name, _probe.Section(i, inner))
            where[i] = f"{cls.__module__}.{cls.__qualname__}.{name}"
            del pending[i]

    step_i = sections.index("step") if "step" in sections else None
    if step_i is not None:
        pending.pop(step_i)
        step = _probe.Section(step_i, core.step)
    else:
        step = core.step
    calls = [0] * _probe.N_SECTIONS     # the calls inside FLYING steps (collected)
    counts = _probe.section_counts
    gc.collect()
    _probe.cg_start()
    _probe.cg_zero()
    for i, (t_ns, tick, missed, inp) in enumerate(inputs):
        if flying[i]:
            if pending:
                install()
            c0 = counts()
            counted(step, t_ns, tick, missed, inp)
            for k, (a, b) in enumerate(zip(c0, counts(), strict=True)):
                if b != a:
                    calls[k] += b - a
        else:
            core.step(t_ns, tick, missed, inp)
    _probe.cg_dump("sections")
    total, incl = parse_dump(f"{out_prefix}.{os.getpid()}.1")
    os.unlink(f"{out_prefix}.{os.getpid()}.1")
    rows = {}
    for i, path in enumerate(sections):
        rows[path] = {"total": incl.get(f"section_{i}", 0), "calls": calls[i],
                      "where": where.get(i, "core.step" if i == step_i else "not found")}
    return {"total": total, "sections": rows, "flying_ticks": sum(flying)}


def count_sections(sections=SECTIONS, duration_s: float | None = 8.0, seed: int = 0, *,
                   valgrind: str = "valgrind") -> dict:
    """Instructions per FLYING tick spent inside each section (see SECTIONS), on one
    recorded flight, in one callgrind child."""
    if not have_valgrind():
        raise RuntimeError("needs valgrind and holofc._probe with callgrind's requests")
    _precompile()
    with tempfile.TemporaryDirectory(prefix="holofc-cg-") as d:
        rec = str(Path(d) / "flight.pickle")
        info = record_flight(rec, duration_s, seed)
        prefix = str(Path(d) / "cg")
        result = str(Path(d) / "result.json")
        cmd = [valgrind, "--tool=callgrind", "--instr-atstart=no", "--collect-atstart=no",
               f"--callgrind-out-file={prefix}.%p", "--dump-line=no", "--dump-instr=no",
               sys.executable, "-m", "holofc.tickcount", "--section", rec,
               json.dumps(list(sections)), prefix, result]
        p = subprocess.run(cmd, env=_child_env(None), capture_output=True, text=True)
        if p.returncode != 0 or not Path(result).exists():
            raise RuntimeError(f"callgrind run failed ({p.returncode}): {p.stderr[-2000:]}")
        r = json.loads(Path(result).read_text())
    n = r["flying_ticks"]
    out = {"scenario": "eight", "duration_s": duration_s, "seed": seed,
           "outcome": info["outcome"], "ticks": info["ticks"], "flying_ticks": n,
           "total_per_tick": r["total"] / n if n else None, "sections": {}}
    for path, v in r["sections"].items():
        if v["where"] == "not found" or v["where"].endswith("not a method"):
            out["sections"][path] = {"error": v["where"]}
            continue
        out["sections"][path] = {
            "per_tick": v["total"] / n if n else None, "calls_per_tick": v["calls"] / n,
            "per_call": v["total"] / v["calls"] if v["calls"] else None, "where": v["where"]}
    return out


# -- the offline simulator ------------------------------------------------------------
#: the offline simulator's parts per step (count_sim): module:Class.method, called once a
#: 2 ms step (the errors once a flying tick)
SIM_SECTIONS = ("holofc.sim.world.world:EmulatedWorld.sense",
                "holofc.sim.world.world:EmulatedWorld.actuate",
                "holofc.core.pipeline:FlightCore.run_step",
                "holofc.sim.plant.closed_loop:_Errors.add",
                "holofc.sim.lockstep.judge:TruthMonitor.after_tick",
                "holofc.sim.lockstep.judge:TruthMonitor.after_step")


def _sim_section_target(spec: str):
    import importlib

    mod_name, sep, attr = spec.partition(":")
    cls_name, dot, meth = attr.partition(".")
    if not (sep and dot and mod_name and cls_name and meth):
        raise ValueError(f"section {spec!r}: must be module:Class.method")
    try:
        cls = getattr(importlib.import_module(mod_name), cls_name)
    except (ImportError, AttributeError) as exc:
        raise ValueError(f"section {spec!r}: {exc}") from None
    if not callable(getattr(cls, meth, None)):
        raise ValueError(f"section {spec!r}: {cls_name} has no method {meth!r}")
    return cls, meth


def _child_sim(mode: str, duration_s: float, out_prefix: str, section: str = "") -> dict:
    from holofc import _probe
    from holofc import native as native_sel
    from holofc.sim.plant.closed_loop import SimConfig, run_sim

    if not _probe.on_valgrind():
        raise RuntimeError("not under valgrind")
    cfg = SimConfig(scenario="eight", mode=mode, duration_s=duration_s)
    import scipy.linalg  # noqa: F401  imported where first used: not counted as the sim's
    import scipy.optimize  # noqa: F401
    calls = [0]
    counted = _probe.counted_call
    if section:
        # collection on inside the section's method only (wrapped on its class)
        cls, meth = _sim_section_target(section)
        inner = getattr(cls, meth)

        def measured(self, *args):
            calls[0] += 1
            return counted(inner, self, *args)

        setattr(cls, meth, measured)
        _probe.cg_zero()
        r = run_sim(cfg)
    else:
        _probe.cg_zero()
        r = counted(run_sim, cfg)
    _probe.cg_dump("sim")
    ir = _dump_total(f"{out_prefix}.{os.getpid()}.1")
    sim_s = r.summary["realtime_factor"] * r.summary["wall_time_s"]   # the ticks flown
    return {"mode": mode, "instructions": ir, "sim_s": sim_s, "section": section,
            "calls": calls[0], "native": native_sel.native_enabled()}


def sim_countable() -> bool:
    """Whether the simulator can be counted here. Not on i386: valgrind runs x87 long
    doubles at double precision, and scipy.special's import (run_sim needs it, through
    propeller.hover_w) aborts there in boost's erfc_inv<long double>."""
    return platform.machine() not in ("i386", "i486", "i586", "i686")


def count_sim_instructions(mode: str, duration_s: float = 5.0, *, native: bool = True,
                           section: str = "", valgrind: str = "valgrind",
                           precompile: bool = True) -> dict:
    """Instructions of the offline simulator's eight (run_sim, set-up included:
    everything inside the call; or inside `section`, a SIM_SECTIONS entry, only),
    counted under callgrind, and per simulated second."""
    if not have_valgrind():
        raise RuntimeError("needs valgrind and holofc._probe with callgrind's requests")
    if not sim_countable():
        raise RuntimeError("the simulator cannot be counted on i386: under valgrind "
                           "scipy.special's import aborts (x87 long double at double "
                           "precision); count it on x86-64")
    if section:
        _sim_section_target(section)
    if precompile:
        _precompile()
    with tempfile.TemporaryDirectory(prefix="holofc-cg-") as d:
        prefix = str(Path(d) / "cg")
        result = str(Path(d) / "result.json")
        env = _child_env(native)
        cmd = [valgrind, "--tool=callgrind", "--collect-atstart=no",
               f"--callgrind-out-file={prefix}.%p", "--dump-line=no", "--dump-instr=no",
               sys.executable, "-m", "holofc.tickcount", "--sim", mode, str(duration_s),
               prefix, result, section]
        p = subprocess.run(cmd, env=env, capture_output=True, text=True)
        if p.returncode != 0 or not Path(result).exists():
            raise RuntimeError(f"callgrind run failed ({p.returncode}): {p.stderr[-2000:]}")
        r = json.loads(Path(result).read_text())
    r["per_sim_second"] = r["instructions"] / r["sim_s"]
    return r


def count_sim(mode: str, durations_s: tuple[float, float] = (0.5, 2.0), *,
              sections=(), native: bool = True, workers: int | None = None) -> dict:
    """The simulator's steady state and set-up, from two runs of different length: the
    instructions per simulated second of the longer minus the shorter (what a longer run
    adds), and the set-up they leave (construction, imports made inside, the run-up on
    the rails before t = 0). The same for each section (SIM_SECTIONS entries), per
    simulated second and per 2 ms step. Children run in parallel."""
    from concurrent.futures import ThreadPoolExecutor

    t1, t2 = durations_s
    if not (0 < t1 < t2):
        raise ValueError(f"durations {durations_s!r}: need 0 < short < long")
    for sec in sections:
        _sim_section_target(sec)
    _precompile()    # once, not by each of the children's threads at the same time
    jobs = [(sec, t) for sec in ("", *sections) for t in (t1, t2)]
    with ThreadPoolExecutor(max_workers=workers or os.cpu_count() or 1) as ex:
        runs = list(ex.map(lambda j: count_sim_instructions(mode, j[1], native=native,
                                                            section=j[0], precompile=False),
                           jobs))
    from holofc.params import Params

    steps_per_s = Params().rates.control_hz      # the world's 2 ms steps
    out: dict = {"mode": mode, "durations_s": [t1, t2], "native": native, "sections": {}}
    for k, sec in enumerate(("", *sections)):
        a, b = runs[2 * k], runs[2 * k + 1]
        steady = (b["instructions"] - a["instructions"]) / (b["sim_s"] - a["sim_s"])
        fig = {"per_sim_second": steady, "per_step": steady / steps_per_s,
               "setup": a["instructions"] - steady * a["sim_s"],
               "instructions": [a["instructions"], b["instructions"]]}
        if sec:
            out["sections"][sec] = fig
        else:
            out.update(fig)
    return out


# -- allocations and collections (native, no valgrind) ---------------------------------
def count_memory(duration_s: float | None = None, seed: int = 0) -> dict:
    """Allocations and GC collections of FlightCore.step per FLYING tick (this process,
    holofc.native as selected)."""
    from holofc import _probe

    _probe.alloc_install()
    gross: list[int] = []
    net: list[int] = []
    gcs = [0, 0]        # collections inside a step: all ticks, FLYING ticks
    in_step = [False]
    collected: list[bool] = []

    def on_gc(phase, info):
        if phase == "start" and in_step[0]:
            gcs[0] += 1
            collected[-1] = True

    count, blocks, counting = _probe.alloc_count, sys.getallocatedblocks, _probe.alloc_counting

    def wrap(core, step):
        def measured_step(t_ns, tick, missed, inp):
            collected.append(False)
            in_step[0] = True
            b0 = blocks()
            counting(True)
            n0 = count()
            r = step(t_ns, tick, missed, inp)
            n1 = count()
            counting(False)
            b1 = blocks()
            in_step[0] = False
            gross.append(n1 - n0)
            net.append(b1 - b0)
            return r
        return measured_step

    gc.callbacks.append(on_gc)
    try:
        res, flying = _fly(duration_s, seed, wrap)
    finally:
        gc.callbacks.remove(on_gc)
        _probe.alloc_counting(False)
    fly = np.asarray(flying, dtype=bool)
    g, n, c = np.asarray(gross), np.asarray(net), np.asarray(collected)
    return {"outcome": res.outcome, "ticks": int(fly.size), "flying_ticks": int(fly.sum()),
            "alloc_blocks_per_tick": stats(g[fly]), "net_blocks_per_tick": stats(n[fly]),
            "net_blocks_flying_total": int(n[fly].sum()),
            "gc_collections_flying": int(c[fly].sum()), "gc_collections_all": int(c.sum()),
            "retained": count_retained(duration_s, seed)}


# the shell's and the world's files: what they allocate is not the core's
_NOT_CORE = ("/sim/", "/flightlog.py", "/core/corelog.py", "/tickcount.py")


def count_retained(duration_s: float | None = None, seed: int = 0,
                   skip_ticks: int = 500) -> dict:
    """Memory the flight core keeps while FLYING, with tracemalloc: the blocks allocated
    by holofc's flight-side code (not the lockstep shell, the flight log writer or the
    emulated world) alive at FLYING tick skip_ticks + 1000 k (the last such) minus those
    alive at FLYING tick skip_ticks, per FLYING tick between the two. (net_blocks_per_tick
    counts inside the step only, so it includes the outputs the step hands to the shell,
    the log row and the uC bytes, which the shell frees after the step.)"""
    import tracemalloc

    from holofc.daemon.supervisor import State
    from holofc.sim.lockstep import run_lockstep

    first: list = []     # (FLYING tick, snapshot) at skip_ticks
    latest: list = []    # the same every 1000 FLYING ticks after it, the last one kept
    n = [0]

    def after(core, world, t_s, out):
        if core.sup.state is State.FLYING:
            n[0] += 1
            if n[0] == skip_ticks:
                first[:] = [n[0], tracemalloc.take_snapshot()]
            elif n[0] > skip_ticks and (n[0] - skip_ticks) % 1000 == 0:
                latest[:] = [n[0], tracemalloc.take_snapshot()]
        return False

    was = tracemalloc.is_tracing()
    tracemalloc.start(1)
    try:
        with tempfile.TemporaryDirectory(prefix="holofc-tick-") as d:
            res = run_lockstep(_lockstep_cfg(duration_s, seed, str(Path(d) / "f.mcap")),
                               after_tick=after)
    finally:
        if not was:
            tracemalloc.stop()
    if not latest:
        return {"outcome": res.outcome, "error": f"fewer than {skip_ticks + 1000} FLYING ticks"}
    (k0, a), (k1, b) = first, latest
    blocks = size = 0
    where: dict[str, int] = {}
    pkg = str(Path(__file__).resolve().parent)
    for st in b.compare_to(a, "lineno"):
        f = st.traceback[0].filename
        if not f.startswith(pkg) or any(x in f[len(pkg):] for x in _NOT_CORE):
            continue
        blocks += st.count_diff
        size += st.size_diff
        if st.count_diff:
            key = f"holofc{f[len(pkg):]}:{st.traceback[0].lineno}"
            where[key] = where.get(key, 0) + st.count_diff
    ticks = k1 - k0
    return {"outcome": res.outcome, "flying_ticks_between": ticks, "blocks": blocks,
            "bytes": size, "blocks_per_tick": blocks / ticks if ticks else None,
            "largest": sorted(where.items(), key=lambda kv: -abs(kv[1]))[:5]}


def count_ticks(duration_s: float | None = None, seed: int = 0, *, native: bool = True,
                instructions: bool = True, sample: int = 1000) -> dict:
    """tick_instructions (callgrind) and tick_memory (native) of the same flight."""
    out: dict = {"scenario": "eight", "duration_s": duration_s, "seed": seed}
    if instructions:
        out["tick_instructions"] = count_instructions(duration_s, seed, native=native,
                                                      sample=sample)
    from holofc import native as native_sel

    if native == native_sel.native_enabled():
        out["tick_memory"] = count_memory(duration_s, seed)
    else:
        with native_sel.python_paths():
            out["tick_memory"] = count_memory(duration_s, seed)
    return out


def _check_sections(names) -> None:
    """ValueError unless each name starts at something a FlightCore has (its parts and
    methods: "_on_pose", "stack.step"); the rest of a path is looked up in the child."""
    from holofc.core.pipeline import FlightCore
    from holofc.slotstate import slot_names

    for name in names:
        head = name.split(".", 1)[0]
        if not head or not (hasattr(FlightCore, head) or head in slot_names(FlightCore)):
            raise ValueError(f"section {name!r}: FlightCore has no {head!r} "
                             f"(e.g. {', '.join(SECTIONS[:4])})")


def _main(argv: list[str]) -> int:
    """python -m holofc.tickcount [DURATION_S] | --sections [DURATION_S [NAMES]] |
    --sim MODE [DURATION_S [NAMES]]"""
    import argparse
    import math

    def seconds(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number of seconds") from None
        if not (math.isfinite(v) and v > 0.0):
            raise argparse.ArgumentTypeError(f"{text!r}: must be a positive number of seconds")
        return v

    ap = argparse.ArgumentParser(prog="python -m holofc.tickcount",
                                 description="the flight core's tick, counted (module doc)")
    ap.add_argument("--sections", action="store_true",
                    help="instructions per FLYING tick inside named parts of the core")
    ap.add_argument("--sim", choices=("ideal", "realistic"),
                    help="the offline simulator's eight instead: instructions per simulated "
                         "second, steady state and set-up, and per step inside NAMES "
                         f"(module:Class.method; default: {','.join(SIM_SECTIONS)})")
    ap.add_argument("duration_s", nargs="?", type=seconds,
                    help="seconds of the eight (default: the demo's whole eight; "
                         "with --sections 8)")
    ap.add_argument("names", nargs="?", help="with --sections: comma-separated paths from "
                    f"the core (default: {','.join(SECTIONS)})")
    a = ap.parse_args(argv)
    if a.sim is not None:
        if a.sections:
            ap.error("--sim and --sections: one at a time")
        t2 = 2.0 if a.duration_s is None else a.duration_s
        names: tuple[str, ...] | list[str] = (
            SIM_SECTIONS if a.names is None else [n.strip() for n in a.names.split(",")])
        try:
            for n in names:
                _sim_section_target(n)
            if t2 <= 0.5:
                raise ValueError(f"duration {t2:g} s: the steady state is the difference "
                                 "from a 0.5 s run, so more than 0.5 s")
        except ValueError as exc:
            ap.error(str(exc))
        r = count_sim(a.sim, (0.5, t2), sections=names)
        print(f"offline {a.sim} eight, 0.5 s and {t2:g} s: {r['per_sim_second'] / 1e6:.1f}M "
              f"instructions per simulated second ({r['per_step'] / 1e3:.1f}k per 2 ms step), "
              f"set-up {r['setup'] / 1e6:.0f}M")
        for name, v in r["sections"].items():
            print(f"  {name:48s} {v['per_step'] / 1e3:8.1f}k /step")
        return 0
    if not a.sections:
        if a.names is not None:
            ap.error("NAMES only with --sections")
        print(json.dumps(count_ticks(a.duration_s), indent=1))
        return 0
    dur = 8.0 if a.duration_s is None else a.duration_s
    names = SECTIONS if a.names is None else [n.strip() for n in a.names.split(",")]
    try:
        _check_sections(names)
    except ValueError as exc:
        ap.error(str(exc))
    r = count_sections(names, dur)
    print(f"instructions per FLYING tick, eight {dur:g} s in lockstep, "
          f"{r['flying_ticks']} FLYING ticks of {r['ticks']} ({r['outcome']})")
    for name, v in r["sections"].items():
        if "error" in v:
            print(f"  {name:26s} {v['error']}")
        else:
            per_call = f"{v['per_call']:10.0f}" if v["per_call"] is not None else " " * 10
            print(f"  {name:26s} {v['per_tick']:10.0f} /tick {v['calls_per_tick']:7.3f} "
                  f"calls/tick {per_call} /call")
    return 0


if __name__ == "__main__":
    if len(sys.argv) == 7 and sys.argv[1] == "--child":
        r = _child_instructions(sys.argv[2], sys.argv[3], int(sys.argv[5]), int(sys.argv[6]))
        Path(sys.argv[4]).write_text(json.dumps(r))
    elif len(sys.argv) == 3 and sys.argv[1] == "--memory":   # holofc bench's, beside others
        print(json.dumps(count_memory(float(sys.argv[2]))))
    elif len(sys.argv) == 6 and sys.argv[1] == "--section":
        r = _child_sections(sys.argv[2], json.loads(sys.argv[3]), sys.argv[4])
        Path(sys.argv[5]).write_text(json.dumps(r))
    elif len(sys.argv) == 7 and sys.argv[1] == "--sim":
        r = _child_sim(sys.argv[2], float(sys.argv[3]), sys.argv[4], sys.argv[6])
        Path(sys.argv[5]).write_text(json.dumps(r))
    else:
        sys.exit(_main(sys.argv[1:]))
