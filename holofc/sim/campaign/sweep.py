"""Monte Carlo sweeps of the realistic simulation: `holofc sweep`.

N runs of one scenario, each with its own seed and its own draw of the varied realism
fields (holofc.sim.plant.realism) from their distributions, e.g.

    holofc sweep eight --runs 1000 --duration 5 \\
        --vary body.mass_scale=uniform:0.95:1.05 \\
        --vary servo.bandwidth_scale=uniform:0.8:1.2 --vary mocap.latency_s=uniform:0:0.01

Run i flies seed `seed * 1_000_000 + i` with the values drawn from the generator
[seed, i, 5]: a run depends on (spec, i) only, never on which process or machine flies
it or in which order, so the local pool and a Dask cluster give the same result seed by
seed (tests/test_sweep.py checks that). Engines:

  local   a process pool on this machine's cores (the default)
  dask    dask.distributed: a LocalCluster (one single-threaded worker process per core)
          or, with --scheduler ADDRESS, the cluster behind that scheduler (many machines;
          every worker needs holofc installed)

Dask's LocalCluster starts its workers with multiprocessing's "spawn", which imports the
caller's main module again in each worker: a script that calls run_sweep(engine="dask")
must keep its work under `if __name__ == "__main__":` (the `holofc` command does).

The report (stdout, and summary.json / runs.json / figures under --out) gives the
distributions of mean and max |e_P| and max |e_R|, the failure rate, and the worst runs
with the command that flies each again (its realism profile written as TOML beside it).
A run is `stable` only when closed_loop's criteria held and its traces show no growing
envelope, limit cycle or saturation that does not end (holofc.verdicts): a 3 s run of
a vehicle that diverges slowly is a failure, not `stable`.

`holofc sweep --map KEY1 KEY2` flies a grid over two realism fields instead of draws
(run_map: every grid point with the same seed for every controller) and draws the
stability region (map.png: colour max |e_P|, a mark where the verdict is not stable,
a cross where control is lost) with the numbers in map.json.

`controller` (SweepSpec, run_map) is forwarded untouched to the flight's SimConfig when
set (None: holofc's controller, SimConfig's default); a SimConfig without that field
refuses it with a clear error.
"""

from __future__ import annotations

import json
import math
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from holofc.params import ParamError, Params
from holofc.sim.plant.realism import Realism, load_realism, realism_to_toml

__all__ = ["Dist", "SweepSpec", "run_one", "run_sweep", "SweepResult", "parse_dist",
           "DEFAULT_VARY", "ENGINES", "cmd_sweep", "map_jobs", "run_map", "parse_axis",
           "MAP_AXES", "controller_kwargs", "MapResult"]

ENGINES = ("local", "dask")

#: the issue's example: mass +-5 %, servo pole +-20 %, mocap latency 0-10 ms
DEFAULT_VARY = ("body.mass_scale=uniform:0.95:1.05", "servo.bandwidth_scale=uniform:0.8:1.2",
                "mocap.latency_s=uniform:0:0.01")


@dataclass(frozen=True)
class Dist:
    """A distribution of one realism field: uniform:lo:hi, normal:mean:sigma (clipped to
    the field's range by its validation: out-of-range draws are refused, so keep sigma
    well inside), or choice:a:b:... ."""

    kind: str
    args: tuple[float, ...]

    def __post_init__(self) -> None:
        n = {"uniform": 2, "normal": 2}.get(self.kind)
        if self.kind == "choice":
            if not self.args:
                raise ParamError("choice: needs at least one value")
        elif n is None:
            raise ParamError(f"distribution {self.kind!r}: one of uniform, normal, choice")
        elif len(self.args) != n:
            raise ParamError(f"{self.kind}: needs {n} numbers, got {len(self.args)}")
        if self.kind == "uniform" and not self.args[0] <= self.args[1]:
            raise ParamError(f"uniform:{self.args[0]}:{self.args[1]}: lo must be <= hi")
        if self.kind == "normal" and not self.args[1] >= 0:
            raise ParamError("normal: sigma must be >= 0")

    def sample(self, rng: np.random.Generator) -> float:
        if self.kind == "uniform":
            return float(rng.uniform(self.args[0], self.args[1]))
        if self.kind == "normal":
            return float(self.args[0] + self.args[1] * rng.standard_normal())
        return float(self.args[int(rng.integers(len(self.args)))])

    def text(self) -> str:
        return ":".join([self.kind, *(f"{a:g}" for a in self.args)])


def parse_dist(text: str) -> tuple[str, Dist]:
    """'section.field=kind:a:b' -> (key, Dist)."""
    key, eq, spec = text.partition("=")
    if not eq:
        raise ParamError(f"--vary {text!r}: expected KEY=KIND:A:B, e.g. "
                         "body.mass_scale=uniform:0.95:1.05")
    kind, *rest = spec.split(":")
    try:
        args = tuple(float(a) for a in rest)
    except ValueError:
        raise ParamError(f"--vary {text!r}: the distribution's arguments must be "
                         "numbers") from None
    Realism().with_value(key.strip(), Dist(kind, args).sample(np.random.default_rng(0))
                         if kind != "choice" else args[0])  # the key must exist
    return key.strip(), Dist(kind, args)


@dataclass(frozen=True)
class SweepSpec:
    scenario: str = "eight"
    runs: int = 100
    seed: int = 0
    duration_s: float | None = 10.0
    base: str = "datasheet"                   # realism profile name or TOML path
    vary: tuple[tuple[str, Dist], ...] = ()
    servo_rate_hz: float | None = None
    servo_delay_s: float | None = None
    controller: str | None = None             # forwarded to SimConfig(controller=) when set
    # explicit values per run (the map's grid) instead of draws from `vary`
    points: tuple[tuple[tuple[str, float], ...], ...] | None = None

    def __post_init__(self) -> None:
        if self.points is not None and len(self.points) != self.runs:
            raise ParamError(f"points: {len(self.points)} given for {self.runs} runs")
        if not 1 <= self.runs <= 10 ** 6:
            raise ParamError(f"runs = {self.runs}: must be in [1, 1e6]")
        if not 0 <= self.seed < 4000:
            raise ParamError(f"seed = {self.seed}: must be in [0, 4000) (run seeds are "
                             "seed * 1e6 + i, below 2**32)")

    def run_seed(self, i: int) -> int:
        return self.seed * 1_000_000 + i

    def values(self, i: int) -> dict[str, float]:
        if self.points is not None:
            return dict(self.points[i])
        rng = np.random.default_rng([self.seed, i, 5])
        return {k: d.sample(rng) for k, d in self.vary}  # in the spec's order

    def realism(self, i: int) -> Realism:
        r = load_realism(self.base)
        for k, v in self.values(i).items():
            r = r.with_value(k, v)
        return r.replace(name=f"{r.name}+sweep{self.seed}/run{i}")

    def as_dict(self) -> dict:
        return {"scenario": self.scenario, "runs": self.runs, "seed": self.seed,
                "duration_s": self.duration_s, "base": self.base,
                "vary": {k: d.text() for k, d in self.vary},
                "servo_rate_hz": self.servo_rate_hz, "servo_delay_s": self.servo_delay_s,
                **({"controller": self.controller} if self.controller is not None else {}),
                **({"points": [dict(p) for p in self.points]} if self.points is not None
                   else {})}


def controller_kwargs(cls, controller: str | None) -> dict:
    """{"controller": controller} for a flight config class that has the field; {} for
    None (the class's default, holofc's controller); a clear error otherwise."""
    if controller is None:
        return {}
    if "controller" not in getattr(cls, "__dataclass_fields__", {}):
        raise ParamError(f"controller {controller!r}: {cls.__name__} has no controller "
                         "switch in this build (issue 20, item 5)")
    return {"controller": controller}


def run_one(spec: SweepSpec, i: int, params: Params | None = None) -> dict:
    """Fly run i of the sweep (a pure function of its arguments: any process may run it)."""
    from holofc.sim.plant.closed_loop import LaunchRefusedError, SimConfig, run_sim
    from holofc.verdicts import judge_sim

    try:
        realism = spec.realism(i)
    except ParamError as exc:  # a draw outside the field's range
        return {"index": i, "seed": spec.run_seed(i), "values": spec.values(i),
                "stable": False, "verdict": "refused",
                "unstable_reason": f"draw refused: {exc}", "lost_control": False,
                "e_P_mean_m": None, "e_P_max_m": None, "e_R_max_rad": None, "wall_s": 0.0}
    # 100 Hz traces: the verdict judges their trend (a few arrays of 100 Hz rows)
    cfg = SimConfig(scenario=spec.scenario, mode="realistic", duration_s=spec.duration_s,
                    seed=spec.run_seed(i), realism=realism, servo_rate_hz=spec.servo_rate_hz,
                    servo_delay_s=spec.servo_delay_s, record_every=5,
                    **controller_kwargs(SimConfig, spec.controller))
    t0 = time.perf_counter()
    try:
        sim = run_sim(cfg, params)
    except LaunchRefusedError as exc:  # e.g. the servo identification's: a failed run, not a crash
        return {"index": i, "seed": spec.run_seed(i), "values": spec.values(i),
                "stable": False, "verdict": "refused", "unstable_reason": str(exc),
                "lost_control": False, "e_P_mean_m": None, "e_P_max_m": None,
                "e_R_max_rad": None, "wall_s": time.perf_counter() - t0}
    s = sim.summary
    v = judge_sim(sim)
    o = s["orientation_error_rad"]
    return {"index": i, "seed": spec.run_seed(i), "values": spec.values(i),
            "stable": v["verdict"] == "stable", "verdict": v["verdict"],
            "unstable_reason": v["reason"],
            # closed_loop's criteria failed: |e_P| > 0.5 m, |e_R| > 0.5 rad, diverged, or
            # saturated 1 s without a break
            "lost_control": not s["stable"], "closed_loop_reason": s["unstable_reason"],
            "growth_e_R": v["growth_e_R"], "growth_e_P": v["growth_e_P"],
            "osc_amplitude_rad": v["osc_amplitude_rad"],
            "sat_fraction_late": v["sat_fraction_late"],
            "e_P_mean_m": s["position_error_m"]["mean"], "e_P_max_m": s["position_error_m"]["max"],
            "e_R_max_rad": max(o["max_roll"], o["max_pitch"], o["max_yaw"]),
            "duration_s": s["duration_s"], "wall_s": time.perf_counter() - t0}


def _run_one_star(args):
    return run_one(*args)


class _Progress:
    def __init__(self, total: int, enabled: bool):
        self.total, self.enabled = total, enabled and sys.stderr.isatty()
        self.n = self.failed = 0
        self.t0 = time.perf_counter()

    def update(self, r: dict) -> None:
        self.n += 1
        self.failed += not r["stable"]
        if not self.enabled:
            return
        el = time.perf_counter() - self.t0
        rate = self.n / el if el > 0 else 0.0
        eta = (self.total - self.n) / rate if rate > 0 else math.inf
        bar = int(40 * self.n / self.total)
        sys.stderr.write(f"\r[{'#' * bar}{'.' * (40 - bar)}] {self.n}/{self.total}  "
                         f"{rate:5.2f} runs/s  failed {self.failed}  ETA {eta:6.0f} s ")
        sys.stderr.flush()

    def close(self) -> None:
        if self.enabled:
            sys.stderr.write("\n")


def map_jobs(fn, jobs: list[tuple], *, engine: str = "local", workers: int | None = None,
             address: str | None = None, on_result=None, what: str = "holofc sweep"
             ) -> tuple[list, dict]:
    """fn(*job) for every job on the engine, results in completion order (the caller
    sorts them), on_result(r) as each arrives; fn must be a module-level function (it is
    pickled by name) and each job a pure function of its arguments. Shared by the sweep,
    the map and the campaign."""
    if engine not in ENGINES:
        raise ParamError(f"engine {engine!r}: one of {', '.join(ENGINES)}")
    workers = workers or os.cpu_count() or 1
    out: list = []
    if engine == "local":
        from concurrent.futures import ProcessPoolExecutor, as_completed

        with ProcessPoolExecutor(max_workers=workers) as ex:
            for f in as_completed([ex.submit(fn, *j) for j in jobs]):
                r = f.result()
                out.append(r)
                if on_result is not None:
                    on_result(r)
        return out, {"workers": workers}
    try:
        from dask.distributed import Client, LocalCluster
        from dask.distributed import as_completed as dask_as_completed
    except ImportError:
        raise SystemExit(f"{what} --engine dask needs dask.distributed: "
                         "pip install 'holofc[sweep]'") from None
    cluster = None
    if address is None:
        # one single-threaded worker process per core: the runs are CPU-bound Python
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                               dashboard_address=None)
        client = Client(cluster)
    else:
        client = Client(address)
    try:
        info = {"scheduler": client.scheduler.address,
                "workers": len(client.scheduler_info()["workers"])}
        futs = client.map(fn, *zip(*jobs, strict=True), pure=False) if jobs else []
        for f in dask_as_completed(futs):
            r = f.result()
            out.append(r)
            if on_result is not None:
                on_result(r)
    finally:
        client.close()
        if cluster is not None:
            cluster.close()
    return out, info


@dataclass
class SweepResult:
    spec: SweepSpec
    runs: list[dict]
    engine: str
    wall_s: float
    engine_info: dict = field(default_factory=dict)

    @property
    def runs_per_s(self) -> float:
        return len(self.runs) / self.wall_s if self.wall_s > 0 else math.inf

    def per_seed(self) -> list[tuple]:
        """What must agree between engines: every run's seed, draws and results."""
        return [(r["seed"], tuple(sorted(r["values"].items())), r["stable"],
                 r.get("verdict"), r["unstable_reason"], r["e_P_mean_m"], r["e_P_max_m"],
                 r["e_R_max_rad"])
                for r in self.runs]

    def worst(self, k: int) -> list[dict]:
        """Failed runs first, then by max |e_P|."""
        key = lambda r: (r["stable"], -(r["e_P_max_m"] or math.inf))  # noqa: E731
        return sorted(self.runs, key=key)[:k]

    def summary(self, k_worst: int = 5) -> dict:
        def stats(name):
            v = np.array([r[name] for r in self.runs if r["stable"] and r[name] is not None])
            if v.size == 0:
                return None
            return {"mean": float(v.mean()), "p50": float(np.percentile(v, 50)),
                    "p95": float(np.percentile(v, 95)), "max": float(v.max())}
        n_fail = sum(not r["stable"] for r in self.runs)
        verdicts: dict[str, int] = {}
        for r in self.runs:
            verdicts[r.get("verdict", "?")] = verdicts.get(r.get("verdict", "?"), 0) + 1
        return {"spec": self.spec.as_dict(), "engine": self.engine, **self.engine_info,
                "runs": len(self.runs), "failed": n_fail, "verdicts": verdicts,
                "lost_control": sum(bool(r.get("lost_control")) for r in self.runs),
                "failure_rate": n_fail / len(self.runs), "wall_s": self.wall_s,
                "runs_per_s": self.runs_per_s,
                "e_P_mean_m": stats("e_P_mean_m"), "e_P_max_m": stats("e_P_max_m"),
                "e_R_max_rad": stats("e_R_max_rad"),
                "worst": [{k: r.get(k) for k in ("index", "seed", "values", "stable",
                                                  "verdict", "unstable_reason", "e_P_max_m",
                                                  "e_R_max_rad")}
                          for r in self.worst(k_worst)]}


def run_sweep(spec: SweepSpec, params: Params | None = None, *, engine: str = "local",
              workers: int | None = None, address: str | None = None,
              progress: bool = False) -> SweepResult:
    bar = _Progress(spec.runs, progress)
    t0 = time.perf_counter()
    runs, info = map_jobs(run_one, [(spec, i, params) for i in range(spec.runs)],
                          engine=engine, workers=workers, address=address,
                          on_result=bar.update)
    wall = time.perf_counter() - t0
    bar.close()
    runs.sort(key=lambda r: r["index"])
    return SweepResult(spec, runs, engine, wall, info)


def reproducer(spec: SweepSpec, r: dict, toml_path: str) -> str:
    cmd = [f"holofc sim {spec.scenario} --mode realistic --realism {toml_path}",
           f"--seed {r['seed']}"]
    if spec.duration_s is not None:
        cmd.append(f"--duration {spec.duration_s:g}")
    if spec.servo_rate_hz is not None:
        cmd.append(f"--servo-rate {spec.servo_rate_hz:g}")
    if spec.servo_delay_s is not None:
        cmd.append(f"--servo-delay {spec.servo_delay_s * 1e3:g}")
    return " ".join(cmd)


def write_report(res: SweepResult, out_dir: str | Path, params: Params | None = None,
                 k_worst: int = 5) -> dict:
    """summary.json, runs.json, worst/run_NNNN.toml, histograms.png, worst_traces.png."""
    from holofc import figstyle
    from holofc.sim.plant.closed_loop import SimConfig, run_sim

    out = Path(out_dir)
    (out / "worst").mkdir(parents=True, exist_ok=True)
    summary = res.summary(k_worst)
    for w in summary["worst"]:
        path = out / "worst" / f"run_{w['index']:06d}.toml"
        path.write_text(realism_to_toml(res.spec.realism(w["index"])))
        w["profile"] = str(path)
        w["reproduce"] = reproducer(res.spec, w, str(path))
    (out / "runs.json").write_text(json.dumps(res.runs, indent=1))
    fig, axs = figstyle.figure(1, 3, figsize=(13, 3.6))
    for ax, (name, scale, label) in zip(axs, (("e_P_mean_m", 100, "mean |e_P| [cm]"),
                                              ("e_P_max_m", 100, "max |e_P| [cm]"),
                                              ("e_R_max_rad", 1, "max |e_R| [rad]")),
                                         strict=True):
        v = [r[name] * scale for r in res.runs if r["stable"] and r[name] is not None]
        ax.hist(v, bins=min(50, max(5, len(v) // 10)), color=figstyle.COLORS[0])
        ax.set_xlabel(label)
        ax.set_ylabel("runs")
    fig.suptitle(f"holofc sweep {res.spec.scenario}: {len(res.runs)} runs, "
                 f"{summary['failed']} failed (base {res.spec.base})")
    figstyle.save(fig, out / "histograms.png")
    summary["figures"] = [str(out / "histograms.png")]
    if summary["worst"]:
        w = summary["worst"][0]
        cfg = SimConfig(scenario=res.spec.scenario, mode="realistic",
                        duration_s=res.spec.duration_s, seed=w["seed"],
                        realism=res.spec.realism(w["index"]),
                        servo_rate_hz=res.spec.servo_rate_hz,
                        servo_delay_s=res.spec.servo_delay_s, record_every=5)
        sim = run_sim(cfg, params)
        fig, axs = figstyle.figure(3, 1, sharex=True)
        t = sim.col("t")
        c = figstyle.COLORS
        e_p = [sim.col(f"eP_{a}") * 100 for a in "xyz"]
        e_r = [sim.col(f"eR_{a}") for a in "xyz"]
        alpha = [sim.col(f"alpha_{i}") for i in range(1, 5)]
        for ax, ys, labels, unit in ((axs[0], e_p, "xyz", " cm"), (axs[1], e_r, "xyz", " rad"),
                                     (axs[2], alpha, [f"alpha_{i}" for i in range(1, 5)],
                                      " rad")):
            for i, (y, label) in enumerate(zip(ys, labels, strict=True)):
                ax.plot(t, y, color=c[i], label=label)
            figstyle.set_robust_ylim(ax, t, ys, unit=unit)
            ax.legend(loc="upper right")
        axs[0].set_ylabel("e_P [cm]")
        axs[1].set_ylabel("e_R [rad]")
        axs[2].set_ylabel("alpha [rad]")
        axs[2].set_xlabel("t [s]")
        fig.suptitle(f"worst run {w['index']} (seed {w['seed']}): {w['reproduce']}", fontsize=8)
        figstyle.save(fig, out / "worst_traces.png")
        summary["figures"].append(str(out / "worst_traces.png"))
    (out / "summary.json").write_text(json.dumps(summary, indent=1))
    return summary


# -- the stability map: a grid over two realism fields ---------------------------------
#: default ranges of `--map KEY` (lo, hi, points): the issue's envelope
MAP_AXES = {"servo.bandwidth_scale": (0.6, 1.6, 6), "mocap.latency_s": (0.0, 0.02, 5),
            "servo.delay_scale": (0.5, 2.0, 4), "body.mass_scale": (0.9, 1.1, 3),
            "propeller.thrust_scale": (0.9, 1.1, 3)}
#: the controllers a map can show side by side: the designs of holofc.params
#: CONTROLLER_DESIGNS ("holofc": the parameters as given; "paper": the paper's controller
#: as published, applied to them by controller_design)
MAP_CONTROLLERS = ("holofc", "paper")


def parse_axis(text: str) -> tuple[str, tuple[float, ...]]:
    """'KEY' (MAP_AXES's range) or 'KEY=LO:HI:N' -> (key, the N grid values)."""
    key, eq, spec = text.partition("=")
    key = key.strip()
    if eq:
        try:
            lo_s, hi_s, n_s = spec.split(":")
            lo, hi, n = float(lo_s), float(hi_s), int(n_s)
        except ValueError:
            raise ParamError(f"--map {text!r}: expected KEY or KEY=LO:HI:N, e.g. "
                             "servo.bandwidth_scale=0.6:1.6:6") from None
    elif key in MAP_AXES:
        lo, hi, n = MAP_AXES[key]
    else:
        raise ParamError(f"--map {key!r}: no default range; give KEY=LO:HI:N "
                         f"(defaults for {', '.join(MAP_AXES)})")
    if not (1 <= n <= 100 and lo <= hi and (n > 1 or lo == hi)):
        raise ParamError(f"--map {text!r}: need 1 <= N <= 100 and LO <= HI")
    vals = tuple(float(f"{v:.12g}") for v in np.linspace(lo, hi, n))   # 1.2, not 1.2000000000000002
    for v in (vals[0], vals[-1]):
        Realism().with_value(key, v)   # the key exists and the range is allowed
    return key, vals


@dataclass
class MapResult:
    axes: tuple[tuple[str, tuple[float, ...]], tuple[str, tuple[float, ...]]]
    controllers: tuple[str, ...]
    sweeps: dict            # controller name -> SweepResult (run i = grid point i)

    def grid(self, controller: str, name: str) -> np.ndarray:
        """(len(axis 2), len(axis 1)) array of one run field (None -> nan)."""
        (_, v1), (_, v2) = self.axes
        runs = self.sweeps[controller].runs
        out = np.full((len(v2), len(v1)), np.nan)
        for r in runs:
            i = r["index"]
            x = r.get(name)
            out[i // len(v1), i % len(v1)] = np.nan if x is None else float(x)
        return out

    def as_dict(self) -> dict:
        (k1, v1), (k2, v2) = self.axes
        any_spec = next(iter(self.sweeps.values())).spec
        out = {"axes": {k1: list(v1), k2: list(v2)}, "x": k1, "y": k2,
               "scenario": any_spec.scenario, "duration_s": any_spec.duration_s,
               "base": any_spec.base, "seed": any_spec.seed, "controllers": {}}
        for c in self.controllers:
            res = self.sweeps[c]
            out["controllers"][c] = {
                "failed": sum(not r["stable"] for r in res.runs),
                "lost_control": sum(bool(r.get("lost_control")) for r in res.runs),
                "wall_s": res.wall_s,
                "points": [{"index": r["index"], **r["values"], "verdict": r.get("verdict"),
                            "lost_control": r.get("lost_control"),
                            "reason": r["unstable_reason"], "e_P_max_m": r["e_P_max_m"],
                            "e_P_mean_m": r["e_P_mean_m"], "e_R_max_rad": r["e_R_max_rad"]}
                           for r in res.runs]}
        return out


def run_map(scenario: str, axis1, axis2, *, base: str = "flight", duration_s: float = 20.0,
            seed: int = 0, controllers=("holofc",), params: Params | None = None,
            engine: str = "local", workers: int | None = None, address: str | None = None,
            progress: bool = False) -> MapResult:
    """Fly every point of axis1 x axis2 (row-major, axis1 fastest) with each controller;
    grid point i flies seed `seed * 1e6 + i` for every controller (the same runs)."""
    (k1, v1), (k2, v2) = axis1, axis2
    if k1 == k2:
        raise ParamError(f"--map: two different fields, not {k1} twice")
    pts = tuple(((k1, a), (k2, b)) for b in v2 for a in v1)
    sweeps = {}
    from holofc.params import controller_design

    for c in controllers:
        if c not in MAP_CONTROLLERS:
            raise ParamError(f"controller {c!r}: one of {', '.join(MAP_CONTROLLERS)}")
    for c in controllers:
        spec = SweepSpec(scenario=scenario, runs=len(pts), seed=seed, duration_s=duration_s,
                         base=base, points=pts)
        sweeps[c] = run_sweep(spec, controller_design(params or Params(), c), engine=engine,
                              workers=workers, address=address, progress=progress)
    return MapResult(((k1, v1), (k2, v2)), tuple(controllers), sweeps)


def write_map(res: MapResult, out_dir: str | Path) -> dict:
    """map.png (one panel per controller: colour max |e_P|, 'x' control lost, 'o' another
    failed verdict) and map.json (the numbers) in out_dir."""
    from matplotlib.colors import LogNorm

    from holofc import figstyle

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    d = res.as_dict()
    (k1, v1), (k2, v2) = res.axes
    cap_m = DIVERGED_MAP_CAP_M
    n = len(res.controllers)
    fig, axs = figstyle.figure(1, n, figsize=(5.2 * n + 1.2, 4.4), squeeze=False)
    norm = LogNorm(vmin=0.005 * 100, vmax=cap_m * 100)
    im = None
    for ax, c in zip(axs[0], res.controllers, strict=True):
        e = np.clip(res.grid(c, "e_P_max_m"), 0.005, cap_m) * 100
        im = ax.pcolormesh(_edges(v1), _edges(v2), e, cmap="viridis", norm=norm,
                           shading="flat")
        runs = {r["index"]: r for r in res.sweeps[c].runs}
        ey = _edges(v2)
        for i, r in runs.items():
            x, y = v1[i % len(v1)], v2[i // len(v1)]
            j = i // len(v1)
            y_txt = y - 0.3 * (ey[j + 1] - ey[j])     # the number below the mark
            if r.get("lost_control"):
                ax.plot(x, y, "x", color="red", ms=12, mew=2.5)
            elif not r["stable"]:
                ax.plot(x, y, "o", mfc="none", mec="orange", ms=12, mew=2)
            emax = r["e_P_max_m"]
            if emax is not None and not r.get("lost_control"):
                ax.text(x, y_txt, f"{emax * 100:.1f}", ha="center", va="center", fontsize=7,
                        color="white")
        nf = d["controllers"][c]["failed"]
        nl = d["controllers"][c]["lost_control"]
        ax.set_title(f"{c}: {nf} of {len(runs)} fail ({nl} lose control)", fontsize=9)
        ax.set_xlabel(k1)
        ax.set_ylabel(k2)
    fig.colorbar(im, ax=axs[0].tolist(), label="max |e_P| [cm] (capped)")
    fig.suptitle(f"stability map: {d['scenario']} {d['duration_s']:g} s on {d['base']}, "
                 "x = control lost, o = growing / cycling / saturated", fontsize=9)
    figstyle.save(fig, out / "map.png")
    (out / "map.json").write_text(json.dumps(d, indent=1))
    d["figures"] = [str(out / "map.png"), str(out / "map.json")]
    return d


DIVERGED_MAP_CAP_M = 0.5    # the colour scale's top: closed_loop's |e_P| failure bound


def _edges(v) -> np.ndarray:
    """Cell edges around grid values (pcolormesh 'flat')."""
    v = np.asarray(v, dtype=float)
    if v.size == 1:
        w = abs(v[0]) * 0.1 or 0.5
        return np.array([v[0] - w, v[0] + w])
    mid = 0.5 * (v[1:] + v[:-1])
    return np.concatenate(([2 * v[0] - mid[0]], mid, [2 * v[-1] - mid[-1]]))


# -- CLI (the parser: holofc.cli, verb `sweep`) -----------------------------------------
def _default_map_controllers() -> str:
    """holofc's, and the paper's beside it."""
    return ",".join(MAP_CONTROLLERS)


def cmd_map(args, params) -> int:
    try:
        a1, a2 = (parse_axis(a) for a in args.map)
        load_realism(args.realism)
        ctrls = tuple(c.strip() for c in (args.map_controllers
                                          or _default_map_controllers()).split(",") if c.strip())
        res = run_map(args.scenario, a1, a2, base=args.realism, duration_s=args.duration,
                      seed=args.seed, controllers=ctrls, params=params, engine=args.engine,
                      workers=args.workers, address=args.scheduler, progress=True)
    except ParamError as exc:
        raise SystemExit(f"holofc: {exc}") from None
    d = write_map(res, args.out or "sweep-map")
    if args.json:
        print(json.dumps(d))
        return 0
    (k1, v1), (k2, v2) = res.axes
    for c in res.controllers:
        cd = d["controllers"][c]
        print(f"map {c}: {len(v1)} x {len(v2)} ({k1} x {k2}), {cd['failed']} fail, "
              f"{cd['lost_control']} lose control, {cd['wall_s']:.0f} s")
        grid = res.grid(c, "e_P_max_m")
        print("  max |e_P| [cm], rows " + k2 + ", columns " + k1 + " "
              + " ".join(f"{v:g}" for v in v1))
        for j, b in enumerate(v2):
            cells = []
            for i in range(len(v1)):
                r = res.sweeps[c].runs[j * len(v1) + i]
                mark = "x" if r.get("lost_control") else ("o" if not r["stable"] else " ")
                cells.append(f"{grid[j, i] * 100:6.1f}{mark}")
            print(f"  {b:8g} " + " ".join(cells))
    for f in d["figures"]:
        print(f"wrote {f}")
    return 0


def cmd_sweep(args, params) -> int:
    if args.scheduler and args.engine != "dask":
        raise SystemExit("holofc: --scheduler needs --engine dask")
    if getattr(args, "map", None):
        return cmd_map(args, params)
    try:
        vary = tuple(parse_dist(v) for v in (args.vary or DEFAULT_VARY))
        load_realism(args.realism)
        spec = SweepSpec(scenario=args.scenario, runs=args.runs, seed=args.seed,
                         duration_s=args.duration, base=args.realism, vary=vary,
                         servo_rate_hz=args.servo_rate,
                         servo_delay_s=None if args.servo_delay is None
                         else args.servo_delay / 1e3)
    except ParamError as exc:
        raise SystemExit(f"holofc: {exc}") from None
    res = run_sweep(spec, params, engine=args.engine, workers=args.workers,
                    address=args.scheduler, progress=True)
    if args.out:
        s = write_report(res, args.out, params, args.worst)
    else:
        s = res.summary(args.worst)
    if args.json:
        print(json.dumps(s))
        return 0
    print(f"sweep {spec.scenario}: {s['runs']} runs on {res.engine} ({s.get('workers')} "
          f"workers), {s['wall_s']:.1f} s, {s['runs_per_s']:.2f} runs/s")
    print(f"  failed {s['failed']} ({s['failure_rate'] * 100:.1f} %): "
          + ", ".join(f"{k} {v}" for k, v in sorted(s["verdicts"].items()))
          + f"; control lost in {s['lost_control']}")
    for name, scale, unit in (("e_P_mean_m", 100, "cm"), ("e_P_max_m", 100, "cm"),
                              ("e_R_max_rad", 1, "rad")):
        st = s[name]
        if st:
            print(f"  {name:12s} p50 {st['p50'] * scale:.3g}  p95 {st['p95'] * scale:.3g}  "
                  f"max {st['max'] * scale:.3g} {unit}")
    for w in s["worst"]:
        emax = "-" if w["e_P_max_m"] is None else f"{w['e_P_max_m'] * 100:.3g} cm"
        print(f"  worst run {w['index']} seed {w['seed']}: "
              f"{'stable' if w['stable'] else w['verdict'] + ': ' + str(w['unstable_reason'])}"
              f", max |e_P| {emax}, "
              + ", ".join(f"{k}={v:.4g}" for k, v in w["values"].items()))
        if "reproduce" in w:
            print(f"    {w['reproduce']}")
    if args.out:
        for f in s["figures"]:
            print(f"wrote {f}")
    return 0
