"""holofc demo's report: the checks a flight must pass (holofc.verdicts' bounds), what the
machine did to it (stalls, steal), the timing beside cyclictest's, the figures of the
flight log, and the text printed at the end.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from holofc.verdicts import ATTITUDE_LIMIT_RAD, TRACKING_LIMIT_M

if TYPE_CHECKING:
    from holofc.ground.demo import DemoConfig, Observer, _Progress, _Run

# The machine took a CPU away (CPU steal, holofc.io.steal) or stopped the daemon and the
# emulator alike for this long: a failsafe that followed was the failsafe doing its job
MACHINE_STALL_MS = 50.0


def machine_report(report: dict, emu_summary: dict | None, steal: dict | None) -> dict:
    """What the machine did to the flight: each process's longest wake-up delay (ms: the
    daemon's worst period error, the emulator's worst timer lateness) and the CPU steal
    over the flight (holofc.io.steal). `stalled`: a CPU was taken away for MACHINE_STALL_MS
    within 0.2 s, or both processes woke that late; a failsafe that followed (overrun, a
    stale link, the uC board's timeout) is then the failsafe doing its job."""
    d = (report.get("loop_period_error_us") or {}).get("max")
    e = ((emu_summary or {}).get("ticks") or {}).get("max_lateness_us")
    delays = {"daemon": float(d) / 1e3 if isinstance(d, (int, float)) else None,
              "emulator": float(e) / 1e3 if isinstance(e, (int, float)) else None}
    windows = (steal or {}).get("max_in_window_ms") or {}
    steal_max = max(windows.values(), default=None)
    both = all(v is not None and v >= MACHINE_STALL_MS for v in delays.values())
    stolen = steal_max is not None and steal_max >= MACHINE_STALL_MS
    return {"wakeup_delay_max_ms": delays, "steal": steal,
            "steal_max_ms": steal_max, "stalled": bool(both or stolen)}


def cpu_list(cpus: tuple[int, ...]) -> str:
    return ",".join(map(str, cpus))


def tracking_ok(truth: dict) -> bool:
    tp = truth.get("position_error_m") or {}
    return isinstance(tp.get("mean"), float) and tp["mean"] < TRACKING_LIMIT_M


def attitude_ok(truth: dict) -> bool:
    eR = truth.get("orientation_error_rad")
    if not isinstance(eR, dict):
        return True  # not computed (telemetry has no R_d): the note in "truth" says so
    return max(eR.values()) < ATTITUDE_LIMIT_RAD


def baseline_ratios(ct: dict, summary: dict) -> dict:
    """The daemon's flight timing beside cyclictest's in the same run, and their ratios
    (daemon / cyclictest; None where cyclictest's figure is 0 or missing)."""
    late = summary.get("loop_lateness_us") or {}
    per = summary.get("loop_period_error_us") or {}

    def ratio(a, b):
        return (a / b) if isinstance(a, int | float) and isinstance(b, int | float) and b > 0 \
            else None

    return {"cyclictest_us": ct, "daemon_lateness_us": late, "daemon_period_error_us": per,
            "lateness_ratio": {k: ratio(late.get(k), ct.get(k)) for k in ("p50", "p99", "max")},
            "period_error_ratio": {k: ratio(per.get(k), ct.get(k))
                                   for k in ("p50", "p99", "max")}}


def flight_report(cfg: DemoConfig, summary: dict, truth: dict, events: list[dict], run: _Run,
            seen: dict, obs: Observer) -> dict:
    report: dict[str, Any] = {"scenario": cfg.scenario, "duration_s": cfg.scenario_s}
    report.update(summary)  # the daemon's summary keys, as docs/zenoh_api.md names them
    report["scenario"] = summary.get("scenario", cfg.scenario)
    report["scenario_requested_s"] = cfg.scenario_s  # the daemon's duration_s is the flight's
    report["truth"] = truth
    report["events"] = events
    report["emulator"] = {"status": obs.emu_status, "truth_samples": len(obs.truth),
                          "unparsable": obs.bad}
    m = run.marks
    report["realtime"] = run.rt
    report["boards"] = cfg.boards
    report["shared_machine"] = cfg.shared_machine
    report["failsafe_overrides"] = cfg.daemon_failsafe
    report["cpus"] = {"daemon": list(run.daemon_cpus), "world": list(run.world_cpus)}
    report["params"] = cfg.params_path or "built-in, controller.gains_preset = realistic"
    report["timing_s"] = {"emulator_ready": m.get("emulator_ready"),
                          "daemon_ready": m.get("daemon_ready"),
                          "armed": m.get("armed"),
                          "flight": (round(m["landed"] - m["fly"], 2)
                                     if "landed" in m and "fly" in m else None)}
    if cfg.keep_dir:
        report["run_dir"] = str(run.run_dir)
    failsafe = summary.get("failsafe_events")
    n_failsafe = (failsafe if isinstance(failsafe, int) else
                  len(failsafe) if isinstance(failsafe, list) else None)
    report["checks"] = {
        "flew_and_landed": bool(seen["flying"]) and not seen["failsafe"],
        "no_failsafe": n_failsafe == 0 and not seen["failsafe"],
        "tracking_truth": tracking_ok(truth),
        "attitude_truth": attitude_ok(truth),
    }
    if run.baseline is not None:
        report["baseline"] = baseline_ratios(run.baseline, summary)
    report["daemon_proc"] = run.daemon_proc
    return report


def flight_figures(report: dict, cfg: DemoConfig, say: _Progress) -> None:
    """With --keep: the paper-style figures of the flight log next to it."""
    log: str | None = report.get("log_path")
    if not cfg.keep_dir:
        report["log_kept"] = False  # the run directory is gone: use --keep DIR to keep it
        return
    report["log_kept"] = bool(log and Path(log).is_file())
    if not log or not report["log_kept"]:
        return
    from holofc.ground.plot import PlotError, plot_flightlog

    try:
        paths = plot_flightlog(log, str(Path(cfg.keep_dir).resolve() / "figures"),
                               scenario=cfg.scenario)
        report["figures"] = [str(p) for p in paths]
    except PlotError as exc:
        say(f"figures not drawn: {exc}")


# -- text report ----------------------------------------------------------------------------


def _g(d: Any, *path, fmt="{:.3g}", scale=1.0) -> str:
    for p in path:
        d = d.get(p) if isinstance(d, dict) else None
    if isinstance(d, bool) or not isinstance(d, int | float):
        return "-" if d is None else str(d)
    return fmt.format(d * scale)


def _ratio(cpu: Any) -> str:
    if not isinstance(cpu, dict):
        return "-"
    p, c = cpu.get("process"), cpu.get("core_step")
    if (isinstance(p, int | float) and math.isfinite(p)
            and isinstance(c, int | float) and math.isfinite(c) and c > 0):
        return f"{p / c:.1f}x"
    return "-"


def failed_checks(report: dict) -> list[dict]:
    """[{"check", "reason"}] of the report's failed checks, each reason from the report's
    own figures (what `holofc demo --json` adds, so a tool reads why, not only FAILED)."""
    checks = report.get("checks") or {}
    truth = report.get("truth") or {}
    tp = truth.get("position_error_m") if isinstance(truth.get("position_error_m"), dict) \
        else None
    eR = truth.get("orientation_error_rad")

    def reason(name: str) -> str:
        if name == "flew_and_landed":
            st = report.get("final_state")
            return (f"the flight did not fly and land (final state {st}, failsafe events "
                    f"{report.get('failsafe_events')})")
        if name == "no_failsafe":
            return f"failsafe events: {json.dumps(report.get('failsafe_events'))}"
        if name == "tracking_truth":
            if not tp or not isinstance(tp.get("mean"), float):
                return f"position error vs truth not computed ({truth.get('note', '?')})"
            return (f"mean position error vs truth {tp['mean'] * 1e3:.1f} mm, limit "
                    f"{TRACKING_LIMIT_M * 1e3:.0f} mm")
        if name == "attitude_truth" and isinstance(eR, dict):
            return (f"largest orientation error vs truth {max(eR.values()):.3f} rad, limit "
                    f"{ATTITUDE_LIMIT_RAD} rad")
        if name == "clean_exit":
            bad = {k: v for k, v in (report.get("exit_codes") or {}).items() if v != 0}
            return f"exit codes {json.dumps(bad)} (None: killed after the grace period)"
        if name == "ros2_mocap_flew":
            return f"ROS 2 mocap and output: {json.dumps(report.get('ros2'))}"
        return "see the report's figures"
    return [{"check": k, "reason": reason(k)} for k, v in checks.items() if not v]


def json_safe(obj: Any) -> Any:
    """obj with NaN/inf as null (strict JSON for other tools; the daemon's summary may hold
    NaN for an empty statistic) and numpy scalars as Python numbers."""
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [json_safe(v) for v in obj]
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def firmware_line(fw: dict | None) -> str:
    """One line of the firmware world's counters (holofc emulate's summary["firmware"],
    lockstep's counters["world"])."""
    if not fw:
        return "firmware in simavr (no counters: the emulator printed no summary)"
    sa, ub, ib = fw.get("simavr") or {}, fw.get("uc_board") or {}, fw.get("imu_board") or {}
    n = "{:.0f}"
    return (f"firmware in simavr: main loop max uC {_g(sa, 'uc_loop_max_ms', fmt='{:.2f}')} / "
            f"IMU {_g(sa, 'imu_loop_max_ms', fmt='{:.2f}')} ms (watchdog 30), BL-Ctrl writes "
            f"{_g(sa, 'blctrl_writes', fmt='{:.0f}')}, reads {_g(sa, 'blctrl_reads', fmt='{:.0f}')}"
            f", bus contests {_g(sa, 'bus_contests', fmt='{:.0f}')}; I2C errors uC "
            f"{_g(ub, 'i2c_errors', fmt='{:.0f}')} / IMU {_g(ib, 'i2c_errors', fmt='{:.0f}')}, "
            f"ADC overruns {_g(ib, 'adc_overruns', fmt='{:.0f}')}, uC rx CRC errors "
            f"{_g(ub, 'rx_crc_errors', fmt='{:.0f}')}, watchdog resets uC "
            f"{_g(sa, 'uc_wdt_resets', fmt=n)} / IMU {_g(sa, 'imu_wdt_resets', fmt=n)}")


def format_report(r: dict) -> str:
    t = r.get("truth") or {}
    failed = [k for k, v in (r.get("checks") or {}).items() if not v]
    i = "{:.0f}"
    lines = [
        f"holofc demo: {r.get('scenario')}, {_g(r, 'scenario_requested_s', fmt='{:.1f}')} s of "
        f"scenario in a {_g(r, 'duration_s', fmt='{:.1f}')} s flight: "
        + ("PASSED" if r.get("passed") else f"FAILED ({', '.join(failed)})"),
        "  tracking over the scenario      estimate          truth (emulator)",
    ]
    for stat in ("mean", "max"):
        est = _g(r, "position_error_m", stat, fmt="{:.1f}", scale=1e3)
        tru = _g(t, "position_error_m", stat, fmt="{:.1f}", scale=1e3)
        lines.append(f"    position error {stat:<4} [mm]     {est:<17} {tru}")
    for axis in ("roll", "pitch", "yaw"):
        lines.append(f"    orientation error [rad] {axis:<5} "
                     f"{_g(r, 'orientation_error_rad', 'max_' + axis, fmt='{:.3f}'):<17} "
                     f"{_g(t, 'orientation_error_rad', 'max_' + axis, fmt='{:.3f}')}")
    lines += [
        f"  loop: period error p50 {_g(r, 'loop_period_error_us', 'p50', fmt=i)} / p99 "
        f"{_g(r, 'loop_period_error_us', 'p99', fmt=i)} / max "
        f"{_g(r, 'loop_period_error_us', 'max', fmt=i)} us, tick compute p50 "
        f"{_g(r, 'tick_compute_us', 'p50', fmt=i)} / p99 {_g(r, 'tick_compute_us', 'p99', fmt=i)}"
        f" us, deadline misses {_g(r, 'deadline_misses', fmt=i)}",
        f"  CPU per tick: process {_g(r, 'cpu_per_tick_us', 'process', fmt=i)} us (main "
        f"thread {_g(r, 'cpu_per_tick_us', 'main_thread', fmt=i)}, core step "
        f"{_g(r, 'cpu_per_tick_us', 'core_step', fmt=i)} us; process / core step "
        f"{_ratio(r.get('cpu_per_tick_us'))}); daemon RSS "
        f"{_g(r, 'daemon_rss_mb', 'rss', fmt=i)} MB (peak {_g(r, 'daemon_rss_mb', 'hwm', fmt=i)}"
        f"); /proc: {_g(r, 'daemon_proc', 'cpu_per_2ms_us', fmt=i)} us per 2 ms",
        f"  links: IMU frames ok {_g(r, 'imu_frames', 'ok', fmt=i)}, CRC errors "
        f"{_g(r, 'imu_frames', 'crc_errors', fmt=i)}, lost {_g(r, 'imu_frames', 'lost', fmt=i)};"
        f" uC frames sent {_g(r, 'uc_frames_sent', fmt=i)}; mocap accepted "
        f"{_g(r, 'mocap_samples', 'accepted', fmt=i)}, rejected "
        f"{_g(r, 'mocap_samples', 'rejected', fmt=i)}",
        f"  failsafe events {json.dumps(r.get('failsafe_events'))}; CPUs: "
        + (f"daemon {cpu_list(cp['daemon'])}, emulator and ground {cpu_list(cp['world'])}"
           if (cp := r.get("cpus") or {}).get("daemon") else "not pinned"),
        f"  time: daemon ready after {_g(r, 'timing_s', 'daemon_ready', fmt='{:.1f}')} s, flight "
        f"{_g(r, 'timing_s', 'flight', fmt='{:.1f}')} s, total "
        f"{_g(r, 'timing_s', 'total', fmt='{:.1f}')} s",
        f"  flight log {r.get('log_path')}" + ("" if r.get("log_kept") else
                                               " (removed with the run directory: --keep DIR)"),
    ]
    if r.get("boards") == "firmware":
        lines.append("  boards: " + firmware_line(((r.get("emulator") or {}).get("summary")
                                                  or {}).get("firmware")))
    if r.get("figures"):
        lines.append(f"  figures {', '.join(r['figures'])}")
    if r.get("ros2"):
        rl, out = r["ros2"]["mocap_relay"], r["ros2"]["daemon_out"]
        lines.append(f"  ROS 2: {rl['relayed']} PoseStamped relayed on {rl['topic']} "
                     f"({rl['refused']} refused); the daemon's pose {out['pose']}, tf "
                     f"{out['tf']}, state {out['state']} samples ({out['bad']} bad)")
    if r.get("view"):
        v = r["view"]
        lines.append(f"  Foxglove view {v['url']}: {json.dumps(v['counters'])}"
                     + (f"; last problem {v['last_problem']}" if v.get("last_problem") else ""))
    for f in r.get("failed_checks") or []:
        lines.append(f"  failed {f['check']}: {f['reason']}")
    m = r.get("machine") or {}
    if m:
        lines.append(f"  machine: longest wake-up delay daemon "
                     f"{_g(m, 'wakeup_delay_max_ms', 'daemon', fmt='{:.1f}')} ms, emulator "
                     f"{_g(m, 'wakeup_delay_max_ms', 'emulator', fmt='{:.1f}')} ms; CPU steal "
                     f"at most {_g(m, 'steal_max_ms', fmt=i)} ms in 0.2 s"
                     + ("; the bounds for a shared machine" if r.get("shared_machine") else ""))
    if m.get("stalled"):
        lines.append("  the machine stalled the flight (>= 50 ms)"
                     + (": a failsafe after such a stall is the failsafe doing its job "
                        "(README, 'holofc demo')" if failed else ""))
    b = r.get("baseline")
    if b:
        def trio(d):
            return " / ".join("-" if d.get(k) is None else f"{d[k]:.0f}" for k in
                              ("p50", "p99", "max"))

        def rat(d):
            return " / ".join("-" if d.get(k) is None else f"{d[k]:.2f}" for k in
                              ("p50", "p99", "max"))
        lines.append(f"  baseline (cyclictest, same run) wake-up lateness p50 / p99 / max: "
                     f"{trio(b['cyclictest_us'])} us; daemon {trio(b['daemon_lateness_us'])} "
                     f"us, ratio {rat(b['lateness_ratio'])}; daemon period error "
                     f"{trio(b['daemon_period_error_us'])} us, "
                     f"ratio {rat(b['period_error_ratio'])}")
    return "\n".join(lines)
