"""`holofc replay LOG.mcap`: fly the flight core again on the inputs a flight log recorded.

The log holds the core's state when it opened (attachment "core_state") and, per tick,
everything the core received and the bytes it sent (channel /holofc/core_io,
holofc.core.corelog). Replay restores the state and steps a core on each tick's
inputs with the tick's own time, index and missed deadlines. With the flight's own
parameters the commands must come out bit for bit as flown: every tick's uC bytes and
every column of the core's row are compared, and the first difference is reported.
With other parameters (--params: live-settable keys, what `holofc param set` could have
changed in flight) it shows what those would have commanded on the same inputs. Open
loop: the inputs are the ones the flown commands produced.
"""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field

import numpy as np

from holofc.core import corelog
from holofc.core.pipeline import FlightCore
from holofc.daemon import logrow
from holofc.daemon.params_tx import is_live
from holofc.params import ParamError, Params

__all__ = ["ReplayError", "ReplayResult", "load_log", "replay", "param_changes"]

_ROW_N = logrow.CORE_COLUMNS
_PARAM_GEN = logrow.col("param_gen")


class ReplayError(ValueError):
    """The log cannot be replayed (the message says why)."""


@dataclass
class LoggedFlight:
    snapshot: bytes
    ticks: list                    # corelog.CoreIo, in order, up to the first gap
    rows: dict                     # t_ns -> (row as floats, log_time)
    metadata: dict = field(default_factory=dict)
    ticks_in_log: int = 0          # core_io messages the log declares (its summary), or
                                   # found, for a log never closed
    truncated: bool = False        # the log was never closed (power cut, kill)
    damage: list = field(default_factory=list)   # what was found damaged (one line each)
    scene: dict = field(default_factory=dict)     # (topic, publish_time) -> bytes
    columns: list = field(default_factory=list)


@dataclass
class ReplayResult:
    identical: bool                # every compared value as flown (see compared)
    ticks: int                     # ticks replayed
    first_difference: dict | None
    commands_flown: np.ndarray     # ticks x 8: wbar_cmd (4), alpha_cmd (4) as logged
    commands_replayed: np.ndarray  # the same columns from the replay
    t_s: np.ndarray
    changed: list = field(default_factory=list)   # --params keys applied
    differing_ticks: int = 0
    max_abs_difference: dict = field(default_factory=dict)
    ticks_in_log: int = 0
    truncated: bool = False
    damage: list = field(default_factory=list)
    compared: dict = field(default_factory=dict)  # what was compared: name -> count

    @property
    def damaged(self) -> bool:
        return bool(self.damage)

    @property
    def complete(self) -> bool:
        """Every tick the log declares was replayed, from a log closed and undamaged."""
        return not self.truncated and not self.damage and self.ticks == self.ticks_in_log

    def as_dict(self) -> dict:
        return {"identical": self.identical, "complete": self.complete, "ticks": self.ticks,
                "ticks_in_log": self.ticks_in_log, "truncated": self.truncated,
                "damaged": self.damaged, "damage": self.damage,
                "first_difference": self.first_difference, "params_changed": self.changed,
                "differing_ticks": self.differing_ticks, "compared": self.compared,
                "max_abs_difference": self.max_abs_difference}


_SCENE_TOPICS = ("/tf", "/holofc/pose", "/holofc/reference_pose")


def load_log(path: str) -> LoggedFlight:
    """The snapshot, the core_io messages, the rows and the scene messages of a flight
    log, with what a scan found of its integrity (holofc.flightlog.scan_flightlog): the
    ticks stop at the first gap (a damaged chunk, the cut of a log never closed)."""
    from mcap.records import Attachment, Channel, Message, Metadata

    from holofc.flightlog import Gap, scan_flightlog

    try:
        scan = scan_flightlog(path)
    except OSError as exc:
        raise ReplayError(f"{path}: cannot read: {exc.strerror or exc}") from None
    except ValueError as exc:
        raise ReplayError(f"{path}: not an MCAP flight log: {exc}") from None
    snapshot = None
    media = None
    chans: dict[int, str] = {}
    ticks: list = []
    rows: dict = {}
    scene: dict = {}
    metadata: dict = {}
    damage = list(scan.damage)
    gap = False
    found = 0
    core_ch = None
    for rec in scan.records:
        if isinstance(rec, Gap):
            gap = gap or bool(ticks)
            continue
        if isinstance(rec, Channel):
            chans[rec.id] = rec.topic
            if rec.topic == corelog.TOPIC:
                core_ch = rec.id
        elif isinstance(rec, Attachment) and rec.name == corelog.SNAPSHOT_NAME:
            snapshot, media = rec.data, rec.media_type
        elif isinstance(rec, Metadata) and rec.name == "holofc_flightlog":
            metadata = dict(rec.metadata)
        elif isinstance(rec, Message):
            topic = chans.get(rec.channel_id)
            if topic == corelog.TOPIC:
                found += 1
                if gap:
                    continue
                try:
                    io = corelog.decode(rec.data)
                except ValueError as exc:
                    damage.append(f"core_io message {found}: {exc}")
                    gap = True
                    continue
                if ticks and io.tick != ticks[-1].tick + 1 + io.missed:
                    damage.append(f"core_io: tick {io.tick} follows tick {ticks[-1].tick} "
                                  f"with {io.missed} missed (ticks lost)")
                    gap = True
                    continue
                ticks.append(io)
            elif gap:
                continue
            elif topic == "/holofc/tick":
                rows[rec.publish_time] = (rec.data, rec.log_time)
            elif topic in _SCENE_TOPICS:
                scene[(topic, rec.publish_time)] = bytes(rec.data)
    if snapshot is None:
        raise ReplayError(f"{path}: no core_state attachment (a log from before replay "
                          "existed, or not a holofc flight log)")
    if media != corelog.SNAPSHOT_MEDIA_TYPE:
        raise ReplayError(f"{path}: its core_state is {media!r}, not {corelog.SNAPSHOT_MEDIA_TYPE}"
                          + (" (a Python pickle, as holofc wrote before: replay refuses it, "
                             "since loading it would run code from the file)"
                             if "pickle" in (media or "") else ""))
    if not ticks:
        raise ReplayError(f"{path}: no {corelog.TOPIC} messages to replay"
                          + (f" ({'; '.join(damage)})" if damage else ""))
    columns = logrow.COLUMNS
    if "columns" in metadata:
        try:
            columns = json.loads(metadata["columns"])
        except ValueError:
            damage.append("metadata: columns are not JSON")
    n = len(columns)
    out_rows = {}
    for t, (d, lt) in rows.items():
        if len(d) == 4 + 8 * n:
            out_rows[t] = (np.frombuffer(d, dtype="<f8", offset=4), lt)
        else:
            damage.append(f"row at t = {t} ns: {len(d)} bytes for {n} columns")
    counts = scan.counts
    in_log = found
    if counts is not None and core_ch is not None and core_ch in counts:
        in_log = int(counts[core_ch])
    return LoggedFlight(snapshot, ticks, out_rows, metadata, in_log, scan.truncated,
                        damage, scene, list(columns))


def param_changes(old: Params, new: Params) -> dict:
    """{key: value} of the parameters that differ (for apply_params)."""
    out = {}
    for sec in dataclasses.fields(Params):
        a, b = getattr(old, sec.name), getattr(new, sec.name)
        for f in dataclasses.fields(a):
            va, vb = getattr(a, f.name), getattr(b, f.name)
            if va != vb:
                out[f"{sec.name}.{f.name}"] = list(vb) if isinstance(vb, tuple) else vb
    return out


_CMD = [logrow.COLUMNS.index(c) for c in
        [f"wbar_cmd_{i}" for i in "1234"] + [f"alpha_cmd_{i}" for i in "1234"]]


def replay(flight: LoggedFlight, params: Params | None = None) -> ReplayResult:
    """Step a restored core through the logged ticks; compare with what was flown."""
    try:
        core = FlightCore.restore(flight.snapshot)
    except Exception as exc:  # another holofc's state layout, a damaged attachment
        raise ReplayError(f"the core_state attachment does not load here: "
                          f"{type(exc).__name__}: {exc}") from None
    changed: list = []
    if params is not None:
        ch = param_changes(core.params, params)
        not_live = [k for k in ch if not is_live(k)]
        if not_live:
            raise ReplayError(f"--params changes {', '.join(not_live)}: replay can change "
                              "live-settable parameters only (gains, nullspace, the Smith "
                              "predictor's C(s)), as a param/set in flight could")
        if ch:
            ok, why = core.apply_params(ch, in_flight_rules=False)  # a what-if, at once
            if not ok:
                raise ParamError(why)
            changed = sorted(ch)
    n = len(flight.ticks)
    flown = np.full((n, 8), np.nan)
    again = np.full((n, 8), np.nan)
    t_s = np.zeros(n)
    first = None
    differing = 0
    maxdiff = {}
    meta = flight.metadata
    wall_offset_ns = int(meta.get("wall_offset_ns", "0"))
    virtual = meta.get("clock") == "virtual"
    period_ns = round(1e9 / float(meta.get("rate_hz", "500")))
    cols = flight.columns or logrow.COLUMNS
    i_pe = cols.index("period_error_us") if "period_error_us" in cols else None
    i_cp = cols.index("compute_prev_us") if "compute_prev_us" in cols else None
    scene = None
    if flight.scene or meta.get("scene_hz"):
        from holofc.flightlog import SceneCheck

        scene = SceneCheck(cols, meta)
    compared = {"ticks": 0, "uc_tx": 0, "rows": 0, "row_values": 0, "timing": 0, "scene": 0}
    prev_t = None
    for i, io in enumerate(flight.ticks):
        out = core.step(io.t_ns, io.tick, io.missed, io.inp)
        t_s[i] = (io.t_ns - core.t0_ns) * 1e-9
        row = out.row
        got = flight.rows.get(io.t_ns)
        logged, log_time = got if got is not None else (None, None)
        if row is not None:
            again[i] = [row[k] for k in _CMD]
        if logged is not None:
            flown[i] = logged[_CMD]
        compared["ticks"] += 1
        diff = None

        def d(fld, a, b, _io=io, _i=i):
            return {"tick": _io.tick, "t_s": float(t_s[_i]), "field": fld, "flown": a,
                    "replayed": b}
        compared["uc_tx"] += 1
        if out.uc_tx != io.uc_tx:
            diff = d("uc_tx", io.uc_tx.hex(), out.uc_tx.hex())
        elif (row is None) != (logged is None):
            diff = d("row", "logged" if logged is not None else "none",
                     "made" if row is not None else "none")
        elif logged is not None:
            assert row is not None      # both or neither (the branch above)
            compared["rows"] += 1
            for k in range(_ROW_N):
                if changed and k == _PARAM_GEN:  # --params bumped the generation
                    continue
                compared["row_values"] += 1
                a, b = float(logged[k]), float(row[k])
                if a != b and not (math.isnan(a) and math.isnan(b)):
                    diff = d(cols[k], a, b)
                    break
            # the timing the shell added, as far as the log itself determines it
            if diff is None:
                compared["timing"] += 1
                if log_time != io.t_ns + wall_offset_ns:
                    diff = d("log_time", log_time, io.t_ns + wall_offset_ns)
                elif i_pe is not None and prev_t is not None and \
                        float(logged[i_pe]) != abs(io.t_ns - prev_t - period_ns) * 1e-3:
                    diff = d("period_error_us", float(logged[i_pe]),
                             abs(io.t_ns - prev_t - period_ns) * 1e-3)
                elif i_cp is not None and not (float(logged[i_cp]) == 0.0 if virtual else
                                               0.0 <= float(logged[i_cp]) < 1e9):
                    diff = d("compute_prev_us", float(logged[i_cp]),
                             "0 (virtual clock)" if virtual else "in [0, 1e9)")
            if scene is not None:
                scene.row(io.t_ns, [*row, *logged[_ROW_N:]])
        prev_t = io.t_ns
        if diff is not None:
            differing += 1
            if first is None:
                first = diff
        io.inp.clear()
    if scene is not None and n:
        # the scene messages of the replayed ticks: what the replayed rows give
        t_end = flight.ticks[-1].t_ns
        t_beg = flight.ticks[0].t_ns
        logged_sc = {k: v for k, v in flight.scene.items() if t_beg <= k[1] <= t_end}
        for key in sorted(set(logged_sc) | set(scene.out), key=lambda k: (k[1], k[0])):
            compared["scene"] += 1
            m_flown, m_replayed = logged_sc.get(key), scene.out.get(key)
            if m_flown != m_replayed:
                differing += 1
                if first is None:
                    first = {"tick": None, "t_s": (key[1] - core.t0_ns) * 1e-9,
                             "field": key[0],
                             "flown": "none" if m_flown is None else m_flown.hex(),
                             "replayed": "none" if m_replayed is None else m_replayed.hex()}
    for j, name in enumerate(logrow.COLUMNS[k] for k in _CMD):
        dd = np.abs(flown[:, j] - again[:, j])
        dd = dd[np.isfinite(dd)]
        maxdiff[name] = float(dd.max()) if dd.size else 0.0
    return ReplayResult(first is None, n, first, flown, again, t_s, changed, differing,
                        maxdiff, flight.ticks_in_log, flight.truncated, list(flight.damage),
                        compared)


# -- holofc replay -----------------------------------------------------------------------------
def cmd_replay(args, params) -> int:
    import json
    import sys

    from holofc.params import load_params

    try:
        other = load_params(args.replay_params) if args.replay_params else None
        flight = load_log(args.log)
        res = replay(flight, other)
    except (ReplayError, ParamError) as exc:
        print(f"holofc replay: {exc}", file=sys.stderr)
        return 2
    obj = res.as_dict()
    obj["log"] = args.log
    if args.out:
        obj["figure"] = str(_figure(res, args.out, args.log))
    if args.json:
        print(json.dumps(obj))
    else:
        what = ("the flight's parameters" if not res.changed
                else f"{args.replay_params} ({', '.join(res.changed)})")
        fd = res.first_difference or {}
        print(f"holofc replay: {res.ticks} ticks with {what}: "
              + ("commands identical on every tick replayed" if res.identical else
                 f"{res.differing_ticks} ticks differ; first at tick "
                 f"{fd['tick']} (t = {fd['t_s']:.3f} s), "
                 f"{fd['field']}: flown {fd['flown']}, "
                 f"replayed {fd['replayed']}"))
        if not res.complete:
            print(f"  the log is not whole: {res.ticks} of {res.ticks_in_log} ticks replayed"
                  + ("; it was never closed (cut: power loss or kill), read up to the cut"
                     if res.truncated else "")
                  + "".join(f"; {x}" for x in res.damage))
        if res.changed:
            print("  largest command difference: " + ", ".join(
                f"{k} {v:.3g}" for k, v in res.max_abs_difference.items()))
        if args.out:
            print(f"  figure {obj['figure']}")
    if not res.complete:   # a damaged or cut log is never a verified flight
        return 1
    if other is not None:
        return 0
    return 0 if res.identical else 1


def _figure(res: ReplayResult, out_dir: str, log: str):
    from pathlib import Path

    from holofc import figstyle

    d = Path(out_dir)
    d.mkdir(parents=True, exist_ok=True)
    fig, axes = figstyle.figure(2, 1, figsize=(9, 6), sharex=True)
    names = ["wbar_cmd", "alpha_cmd"]
    units = ["|wbar| command [rad/s]", "tilt command [rad]"]
    for a, (ax, unit) in enumerate(zip(axes, units, strict=True)):
        for i in range(4):
            c = a * 4 + i
            y_f = np.abs(res.commands_flown[:, c]) if a == 0 else res.commands_flown[:, c]
            y_r = np.abs(res.commands_replayed[:, c]) if a == 0 else res.commands_replayed[:, c]
            color = figstyle.COLORS[i]
            ax.plot(res.t_s, y_f, color=color, label=f"{names[a]}_{i + 1} flown")
            ax.plot(res.t_s, y_r, color=color, lw=0.8, ls="--", label="replayed")
        ax.set_ylabel(unit)
    axes[0].legend(ncol=4, fontsize=7)
    axes[1].set_xlabel("t [s] (the daemon's clock)")
    fig.suptitle(f"replay of {Path(log).name}" + (f": {', '.join(res.changed)}" if res.changed
                                                   else ""), fontsize=9)
    path = d / (Path(log).stem + "_replay.png")
    return figstyle.save(fig, path)
