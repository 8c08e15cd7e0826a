"""`holofc top`: the daemon's telemetry/state as a screen refreshed at ~5 Hz (plain ANSI).

The Zenoh callbacks only store the newest sample (one reference assignment, as
LatestSlot does); the screen is drawn from the main thread. render() is pure (telemetry
dict in, lines out) so that it is tested without a terminal. Fields the daemon does not
send show as "-": an older or newer daemon never crashes the view.
"""

from __future__ import annotations

import collections
import json
import math
import os
import select
import sys
import threading
import time
from typing import Any

from holofc.ground.client import EXIT_OK, NoReplyError, default_connect, open_ground_session
from holofc.io.zenoh_session import keys

__all__ = ["TelemetryWatch", "render", "run_top"]

_CLEAR = "\x1b[H\x1b[2J"
_HIDE_CURSOR, _SHOW_CURSOR = "\x1b[?25l", "\x1b[?25h"
_STATE_COLOUR = {"DISARMED": "\x1b[37m", "ARMED": "\x1b[33m", "FLYING": "\x1b[32m",
                 "FAILSAFE": "\x1b[31;1m", "KILLED": "\x1b[41;1m"}
_RESET = "\x1b[0m"


class TelemetryWatch:
    """Subscribes to telemetry/state and telemetry/event; keeps the newest and the last events."""

    def __init__(self, session, vehicle: str, max_events: int = 6):
        self.keys = keys(vehicle)
        self.latest: tuple[dict, float] | None = None  # (state, monotonic receive time)
        self.received = 0
        self.bad = 0  # samples that did not parse as a JSON object
        self.events: collections.deque = collections.deque(maxlen=max_events)
        self.got_state = threading.Event()
        self._subs = [
            session.declare_subscriber(self.keys.telemetry("state"), self._on_state),
            session.declare_subscriber(self.keys.telemetry("event"), self._on_event),
        ]

    @staticmethod
    def _parse(sample) -> dict | None:
        try:
            obj = json.loads(sample.payload.to_bytes())
        except (ValueError, UnicodeDecodeError):
            return None
        return obj if isinstance(obj, dict) else None

    def _on_state(self, sample) -> None:
        obj = self._parse(sample)
        if obj is None:
            self.bad += 1
            return
        self.latest = (obj, time.monotonic())
        self.received += 1
        self.got_state.set()

    def _on_event(self, sample) -> None:
        obj = self._parse(sample)
        if obj is None:
            self.bad += 1
            return
        self.events.append(obj)

    def close(self) -> None:
        for s in self._subs:
            try:
                s.undeclare()
            except Exception:  # the session may already be closing
                pass


def _num(v: Any, fmt: str = "{:.3f}") -> str:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        return "-" if v is None else str(v)
    return fmt.format(v)


def _vec(v: Any, fmt: str = "{:+.3f}") -> str:
    if isinstance(v, list | tuple):
        return "[" + " ".join(_num(x, fmt) for x in v) + "]"
    return _num(v, fmt)


def _get(d: Any, *path: str) -> Any:
    for p in path:
        if not isinstance(d, dict):
            return None
        d = d.get(p)
    return d


def _norm(v: Any) -> float | None:
    try:
        return math.sqrt(sum(float(x) ** 2 for x in v))
    except (TypeError, ValueError):
        return None


def _counters(d: Any) -> str:
    if not isinstance(d, dict):
        return "-"
    return "  ".join(f"{k} {_fmt_any(v)}" for k, v in d.items())


def _fmt_any(v: Any) -> str:
    if isinstance(v, bool):
        return "yes" if v else "NO"
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, dict | list):
        return json.dumps(v, separators=(",", ":"))
    return str(v)


def render(tel: dict | None, age_s: float | None, events=(), *, vehicle: str = "holo1",
           received: int = 0, bad: int = 0, colour: bool = True) -> list[str]:
    """The screen's lines for one telemetry/state object (docs/zenoh_api.md)."""
    head = f"holofc top  {vehicle}  samples {received}"
    if bad:
        head += f"  unparsable {bad}"
    if tel is None:
        return [head, "", "waiting for telemetry on "
                f"{keys(vehicle).telemetry('state')} ...", "", "q quits"]
    state = str(tel.get("state", "?"))
    shown = (f"{_STATE_COLOUR.get(state, '')}{state}{_RESET}" if colour else state)
    age = "-" if age_s is None else f"{age_s * 1e3:.0f} ms"
    stale = "  STALE" if age_s is not None and age_s > 1.0 else ""
    e_P = tel.get("e_P_W")
    lines = [
        head,
        f"state {shown}   action {tel.get('action', '-')}   phase {tel.get('phase') or '-'}   "
        f"t {_num(tel.get('t_s'), '{:.2f}')} s   telemetry age {age}{stale}",
        f"faults  {', '.join(map(str, tel['faults'])) if tel.get('faults') else 'none'}"
        f"   failsafe events {_fmt_any(tel.get('failsafe_events', '-'))}",
        "",
        f"p_W     {_vec(tel.get('p_W'))} m    p_d_W {_vec(tel.get('p_d_W'))} m",
        f"v_W     {_vec(tel.get('v_W'))} m/s  rpy   {_vec(tel.get('rpy'))} rad",
        f"|e_P|   {_num(_norm(e_P), '{:.4f}')} m  e_P {_vec(e_P, '{:+.4f}')}"
        f"   e_R {_vec(tel.get('e_R'), '{:+.4f}')} rad",
        f"alpha   {_vec(tel.get('alpha'))}  cmd {_vec(tel.get('alpha_cmd'))} rad",
        f"wbar    {_vec(tel.get('wbar'), '{:.0f}')}  cmd {_vec(tel.get('wbar_cmd'), '{:.0f}')}"
        " rad/s",
        f"H       {_num(tel.get('H'), '{:.4g}')}   saturation {_fmt_any(tel.get('saturation'))}",
        "",
    ]
    loop_ = tel.get("loop")
    loop: dict = loop_ if isinstance(loop_, dict) else {}
    pe, tc = loop.get("period_error_us") or {}, loop.get("tick_compute_us") or {}
    lines.append(f"loop    period error p50 {_num(_get(pe, 'p50'), '{:.0f}')}  "
                 f"p99 {_num(_get(pe, 'p99'), '{:.0f}')}  max {_num(_get(pe, 'max'), '{:.0f}')} us"
                 f"   compute p50 {_num(_get(tc, 'p50'), '{:.0f}')}  "
                 f"p99 {_num(_get(tc, 'p99'), '{:.0f}')} us"
                 f"   deadline misses {_fmt_any(loop.get('deadline_misses', '-'))}")
    links_ = tel.get("links")
    links: dict = links_ if isinstance(links_, dict) else {}
    for name in sorted(links) or ["imu", "uc"]:
        lines.append(f"{name:<7} {_counters(links.get(name))}")
    mocap = tel.get("mocap")
    lines.append(f"mocap   accepted {_fmt_any(_get(mocap, 'accepted'))}  rejected "
                 f"{_fmt_any(_get(mocap, 'rejected'))}  age {_num(_get(mocap, 'age_ms'), '{:.1f}')}"
                 " ms")
    if "zenoh_rejected" in tel:
        lines.append(f"zenoh   rejected {_fmt_any(tel['zenoh_rejected'])}")
    lines.append("")
    lines.append("events:")
    for ev in events:
        lines.append(f"  {_num(ev.get('t_s'), '{:9.2f}')}  {ev.get('kind', '?'):<12} "
                     f"{ev.get('state', ''):<9} {ev.get('detail', '')}")
    lines += ["", "q quits"]
    return lines


def _read_key(timeout_s: float) -> str | None:
    r, _, _ = select.select([sys.stdin], [], [], timeout_s)
    if r:
        ch = os.read(sys.stdin.fileno(), 1)
        return ch.decode("latin-1") if ch else "q"  # EOF quits too
    return None


def run_top(vehicle: str = "holo1", connect: str | None = None, config_file: str | None = None,
            once: bool = False, as_json: bool = False, timeout_s: float = 5.0,
            refresh_hz: float = 5.0) -> int:
    session = open_ground_session(connect=connect, config_file=config_file)
    watch = None
    try:
        watch = TelemetryWatch(session, vehicle)
        if once:
            if not watch.got_state.wait(timeout_s):
                where = connect or config_file or default_connect()
                extra = f" ({watch.bad} samples did not parse)" if watch.bad else ""
                raise NoReplyError(f"no telemetry on {watch.keys.telemetry('state')} within "
                              f"{timeout_s:g} s{extra}: is `holofc run` up at {where}?")
            assert watch.latest is not None     # got_state is set with it
            tel, t_recv = watch.latest
            if as_json:
                print(json.dumps(tel))
            else:
                print("\n".join(render(tel, time.monotonic() - t_recv, list(watch.events),
                                       vehicle=vehicle, received=watch.received,
                                       bad=watch.bad, colour=False)))
            return EXIT_OK
        return _interactive(watch, vehicle, refresh_hz)
    finally:
        if watch is not None:
            watch.close()
        session.close()


def _interactive(watch: TelemetryWatch, vehicle: str, refresh_hz: float) -> int:
    period_s = 1.0 / refresh_hz
    tty = sys.stdin.isatty()
    old = None
    if tty:
        import termios
        import tty as tty_mod

        old = termios.tcgetattr(sys.stdin.fileno())
        tty_mod.setcbreak(sys.stdin.fileno())  # single keys, no echo; Ctrl-C still a signal
    out = sys.stdout
    out.write(_HIDE_CURSOR)
    try:
        while True:
            latest = watch.latest
            tel, age = (latest[0], time.monotonic() - latest[1]) if latest else (None, None)
            lines = render(tel, age, list(watch.events), vehicle=vehicle,
                           received=watch.received, bad=watch.bad, colour=out.isatty())
            out.write(_CLEAR + "\n".join(lines) + "\n")
            out.flush()
            if tty:
                if (_read_key(period_s) or "").lower() == "q":
                    return EXIT_OK
            else:
                time.sleep(period_s)
    except KeyboardInterrupt:
        return EXIT_OK
    finally:
        out.write(_SHOW_CURSOR)
        out.flush()
        if old is not None:
            import termios

            termios.tcsetattr(sys.stdin.fileno(), termios.TCSADRAIN, old)
