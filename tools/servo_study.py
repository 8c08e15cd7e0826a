#!/usr/bin/env python3
"""The paper's servo-rate study (Sect. V-B3, Fig. 19), for the paper's controller and
holofc's, on one realism profile.

The paper re-flies its realistic eight-shape (V-B2) "by employing increasing control
frequencies and correspondingly decreasing delays for the servo motor PWM while keeping
all the other parameters (e.g., control gains) constant", and reports the mean and the
standard deviation of ||e_P|| per rate (55 Hz: 4.2 cm, 500 Hz: 0.3 cm). The delay of a
rate is one PWM frame: the paper's 18 ms at 55 Hz is one 55 Hz period (18.2 ms), so
T(f) = 18 ms * 55 Hz / f (1.98 ms at 500 Hz). Both the world's servo and the Smith
predictor's model take T(f) (SimConfig.servo_delay_s sets actuators.servo_delay_s, which
both read): the paper keeps the predictor matched to the servo it simulates.

    nice -n 10 python tools/servo_study.py --seeds 0,1,2 --out docs/figures/servo_study
    python tools/servo_study.py --rates 55,500 --controllers paper --seeds 0 --duration 8

Prints a markdown table (mean over the seeds of each run's mean / std of ||e_P||, the
largest max, and how many runs lost stability) and the 55/500 Hz ratio of the mean per
controller; --out writes servo_study.json and servo_study.png (Fig. 19's axes).
A run that fails its stability verdict is counted in `failed` and left out of the means.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

#: the paper's servo rates of Fig. 19 that it states in the text (the others are read
#: off the figure only); mean ||e_P|| [m]
PAPER_MEAN_M = {55.0: 0.042, 500.0: 0.003}
#: the transport delay at 55 Hz (Sect. IV-B, V-B) and the rate it belongs to
T55_S, F55_HZ = 0.018, 55.0
RATES_HZ = (55.0, 70.0, 100.0, 250.0, 500.0)
CONTROLLERS = ("paper", "holofc")


def delay_for_rate(rate_hz: float) -> float:
    """The servo transport delay at a PWM rate: one frame, 18 ms at 55 Hz [s]."""
    if not rate_hz > 0.0:
        raise ValueError(f"servo rate {rate_hz!r} Hz: must be > 0")
    return T55_S * F55_HZ / rate_hz


@dataclass(frozen=True)
class Run:
    controller: str
    rate_hz: float
    seed: int
    scenario: str
    realism: str
    duration_s: float | None


def fly(run: Run) -> dict:
    """One realistic flight of the study; the summary's numbers it reports."""
    from holofc.params import Params, controller_design
    from holofc.sim.plant.closed_loop import SimConfig, run_sim

    T = delay_for_rate(run.rate_hz)
    cfg = SimConfig(scenario=run.scenario, mode="realistic", realism=run.realism,
                    seed=run.seed, duration_s=run.duration_s, servo_rate_hz=run.rate_hz,
                    servo_delay_s=T)
    s = run_sim(cfg, controller_design(Params(), run.controller)).summary
    e = s["position_error_m"]
    return {"controller": run.controller, "rate_hz": run.rate_hz, "seed": run.seed,
            "delay_s": T, "flown_rate_hz": s["servo_rate_hz"],
            "flown_delay_s": s["servo_delay_s"], "stable": s["stable"],
            "unstable_reason": s["unstable_reason"], "mean_m": e["mean"], "std_m": e["std"],
            "max_m": e["max"], "duration_s": s["duration_s"],
            "max_rpy_rad": [s["orientation_error_rad"][k]
                            for k in ("max_roll", "max_pitch", "max_yaw")]}


def _mean(runs: list[dict], key: str) -> float:
    return sum(r[key] for r in runs) / len(runs) if runs else math.nan


def study(rates=RATES_HZ, controllers=CONTROLLERS, seeds=(0,), scenario: str = "eight",
          realism: str = "paper-sim", duration_s: float | None = None,
          workers: int = 1) -> dict:
    """Every (controller, rate, seed) flown; per (controller, rate) the means over the
    stable seeds. Deterministic: each run is its seed's lockstep flight, whatever the
    number of workers."""
    runs = [Run(c, float(f), int(s), scenario, str(realism), duration_s)
            for c in controllers for f in rates for s in seeds]
    if workers > 1:
        with ProcessPoolExecutor(max_workers=workers) as ex:
            flown = list(ex.map(fly, runs))
    else:
        flown = [fly(r) for r in runs]
    rows = []
    for c in controllers:
        for f in rates:
            rs = [r for r in flown if r["controller"] == c and r["rate_hz"] == float(f)]
            ok = [r for r in rs if r["stable"]]
            rows.append({"controller": c, "rate_hz": float(f), "delay_s": delay_for_rate(f),
                         "runs": len(rs), "failed": len(rs) - len(ok),
                         "mean_m": _mean(ok, "mean_m"), "std_m": _mean(ok, "std_m"),
                         "max_m": max((r["max_m"] for r in ok), default=math.nan),
                         "paper_mean_m": PAPER_MEAN_M.get(float(f))})
    ratio = {}
    for c in controllers:
        by = {r["rate_hz"]: r for r in rows if r["controller"] == c}
        lo, hi = by.get(min(rates)), by.get(max(rates))
        ratio[c] = (lo["mean_m"] / hi["mean_m"]
                    if lo and hi and hi["mean_m"] and math.isfinite(hi["mean_m"]) else math.nan)
    return {"scenario": scenario, "realism": str(realism), "duration_s": duration_s,
            "seeds": list(seeds), "rates_hz": [float(f) for f in rates],
            "controllers": list(controllers), "rows": rows, "runs": flown,
            "ratio_lo_hi": ratio,
            "delay_rule": "T = 18 ms * 55 Hz / f (one PWM frame), servo and predictor"}


def _cm(x: float) -> str:
    return "-" if x is None or not math.isfinite(x) else f"{x * 100:.2f}"


def table(res: dict) -> str:
    """The study as markdown: one row per rate, one column group per controller."""
    cs = res["controllers"]
    head = ["servo rate", "delay", "paper mean"] + [
        f"`{c}` mean / std / max [cm] (failed)" for c in cs]
    out = ["| " + " | ".join(head) + " |", "| " + " | ".join(["---"] * len(head)) + " |"]
    for f in res["rates_hz"]:
        cells = [f"{f:g} Hz", f"{delay_for_rate(f) * 1e3:.2f} ms"]
        pm = PAPER_MEAN_M.get(f)
        cells.append(f"{pm * 100:.1f} cm" if pm else "(Fig. 19)")
        for c in cs:
            r = next(r for r in res["rows"] if r["controller"] == c and r["rate_hz"] == f)
            cells.append(f"{_cm(r['mean_m'])} / {_cm(r['std_m'])} / {_cm(r['max_m'])} "
                         f"({r['failed']} of {r['runs']})")
        out.append("| " + " | ".join(cells) + " |")
    lo, hi = min(res["rates_hz"]), max(res["rates_hz"])
    if lo == hi:
        return "\n".join(out)
    out.append("")
    out.append(f"{lo:g}/{hi:g} Hz ratio of the mean ||e_P||: " + ", ".join(
        f"{c} {res['ratio_lo_hi'][c]:.2f}" for c in cs) + " (paper, 55/500 Hz: 14).")
    return "\n".join(out)


def figure(res: dict, path: str | Path) -> Path:
    """Fig. 19's axes: mean and std of ||e_P|| against the servo rate, per controller,
    with the paper's two stated points."""
    from holofc import figstyle

    fig, ax = figstyle.figure(1, 1, figsize=(6.4, 4.0))
    marks = {"paper": "o", "holofc": "s"}
    for k, c in enumerate(res["controllers"]):
        rs = [r for r in res["rows"] if r["controller"] == c]
        f = [r["rate_hz"] for r in rs]
        col = figstyle.COLORS[k % len(figstyle.COLORS)]
        ax.plot(f, [r["mean_m"] * 100 for r in rs], "-" + marks.get(c, "^"), color=col,
                label=f"--controller {c}: mean")
        ax.plot(f, [r["std_m"] * 100 for r in rs], "--" + marks.get(c, "^"), color=col,
                mfc="none", label=f"--controller {c}: std")
    pf = sorted(PAPER_MEAN_M)
    ax.plot(pf, [PAPER_MEAN_M[f] * 100 for f in pf], "k*", ms=11,
            label="paper, Fig. 19 (mean, as stated)")
    from matplotlib.ticker import FormatStrFormatter, NullFormatter

    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.xaxis.set_minor_formatter(NullFormatter())
    ax.set_xticks(res["rates_hz"])
    ax.set_xticklabels([f"{f:g}" for f in res["rates_hz"]])
    ax.yaxis.set_major_formatter(FormatStrFormatter("%g"))
    ax.yaxis.set_minor_formatter(FormatStrFormatter("%g"))
    ax.set_xlabel("servo PWM rate [Hz] (delay 18 ms x 55 Hz / rate)")
    ax.set_ylabel("||e_P|| [cm]")
    ax.set_title(f"servo-rate study, {res['scenario']}, --realism {res['realism']}, "
                 f"seeds {','.join(str(s) for s in res['seeds'])}")
    ax.legend(loc="best")
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    figstyle.save(fig, p)
    return p


def _floats(text: str) -> tuple[float, ...]:
    try:
        v = tuple(float(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{text!r}: expected numbers separated by commas") from None
    if not v or not all(1.0 <= x <= 2000.0 for x in v):
        raise argparse.ArgumentTypeError(f"{text!r}: rates in [1, 2000] Hz")
    return v


def _ints(text: str) -> tuple[int, ...]:
    try:
        v = tuple(int(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{text!r}: expected integers separated by commas") from None
    if not v or not all(0 <= x <= 3999 for x in v):
        raise argparse.ArgumentTypeError(f"{text!r}: seeds in [0, 3999]")
    return v


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rates", type=_floats, default=RATES_HZ, metavar="HZ,HZ,...",
                    help="servo PWM rates (default 55,70,100,250,500)")
    ap.add_argument("--controllers", default=",".join(CONTROLLERS), metavar="LIST",
                    help="of paper,holofc (default both)")
    ap.add_argument("--seeds", type=_ints, default=(0,), metavar="N,N,...",
                    help="seeds flown per rate (default 0)")
    ap.add_argument("--scenario", choices=("eight", "rotate", "hover"), default="eight",
                    help="the paper's study flies the eight (default)")
    ap.add_argument("--realism", default="paper-sim", metavar="PROFILE",
                    help="realism profile or TOML file (default paper-sim)")
    ap.add_argument("--duration", type=float, default=None, metavar="S",
                    help="simulated seconds per run (default: the scenario's own, 46.5 s)")
    ap.add_argument("--workers", type=int, default=1, metavar="N",
                    help="processes (default 1; the runs are deterministic either way)")
    ap.add_argument("--out", metavar="DIR", help="write servo_study.json and servo_study.png")
    ap.add_argument("--json", action="store_true", help="print the result as JSON")
    a = ap.parse_args(argv)
    cs = tuple(c.strip() for c in a.controllers.split(",") if c.strip())
    bad = [c for c in cs if c not in CONTROLLERS]
    if bad or not cs:
        ap.error(f"--controllers: of {', '.join(CONTROLLERS)} (got {a.controllers!r})")
    if a.duration is not None and not 0.0 < a.duration <= 3600.0:
        ap.error("--duration: in (0, 3600] s")
    if not 1 <= a.workers <= 64:
        ap.error("--workers: 1-64")
    res = study(a.rates, cs, a.seeds, a.scenario, a.realism, a.duration, a.workers)
    if a.out:
        out = Path(a.out)
        out.mkdir(parents=True, exist_ok=True)
        (out / "servo_study.json").write_text(json.dumps(res, indent=1) + "\n")
        figure(res, out / "servo_study.png")
    if a.json:
        print(json.dumps(res))
    else:
        print(table(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
