"""`holofc replay LOG.mcap`: fly the flight core again on the inputs a flight log recorded.

The log holds the core's state when it opened (attachment "core_state") and, per tick,
everything the core received and the bytes it sent (channel /holofc/core_io,
holofc.daemon.corelog). Replay restores the state and steps a core on each tick's
inputs with the tick's own time, index and missed deadlines. With the flight's own
parameters the commands must come out bit for bit as flown: every tick's uC bytes and
every column of the core's row are compared, and the first difference is reported.
With other parameters (--params: live-settable keys, what `holofc param set` could have
changed in flight) it shows what those would have commanded on the same inputs. Open
loop: the inputs are the ones the flown commands produced.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import numpy as np

from holofc.daemon import corelog, logrow
from holofc.daemon.core import FlightCore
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
    ticks: list                    # corelog.CoreIo, in order
    rows: dict                     # t_ns -> row tuple (floats)
    metadata: dict = field(default_factory=dict)


@dataclass
class ReplayResult:
    identical: bool
    ticks: int
    first_difference: dict | None
    commands_flown: np.ndarray     # ticks x 8: wbar_cmd (4), alpha_cmd (4) as logged
    commands_replayed: np.ndarray  # the same columns from the replay
    t_s: np.ndarray
    changed: list = field(default_factory=list)   # --params keys applied
    differing_ticks: int = 0
    max_abs_difference: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        return {"identical": self.identical, "ticks": self.ticks,
                "first_difference": self.first_difference, "params_changed": self.changed,
                "differing_ticks": self.differing_ticks,
                "max_abs_difference": self.max_abs_difference}


def load_log(path: str) -> LoggedFlight:
    """The snapshot, the core_io messages and the core's rows of a flight log."""
    from mcap.exceptions import McapError
    from mcap.records import Attachment, Channel, Message, Metadata
    from mcap.stream_reader import StreamReader

    snapshot = None
    chans: dict[int, str] = {}
    ticks = []
    raw_rows: dict[int, bytes] = {}
    metadata: dict = {}
    try:
        with open(path, "rb") as f:
            for rec in StreamReader(f).records:
                if isinstance(rec, Channel):
                    chans[rec.id] = rec.topic
                elif isinstance(rec, Attachment) and rec.name == corelog.SNAPSHOT_NAME:
                    snapshot = rec.data
                elif isinstance(rec, Metadata) and rec.name == "holofc_flightlog":
                    metadata = dict(rec.metadata)
                elif isinstance(rec, Message):
                    topic = chans.get(rec.channel_id)
                    if topic == corelog.TOPIC:
                        ticks.append(corelog.decode(rec.data))
                    elif topic == "/holofc/tick":
                        raw_rows[rec.publish_time] = rec.data
    except OSError as exc:
        raise ReplayError(f"{path}: cannot read: {exc.strerror or exc}") from None
    except (McapError, ValueError) as exc:
        if not ticks:
            raise ReplayError(f"{path}: not a readable MCAP flight log: {exc}") from None
        # a log cut short (crash): replay what is there
    if snapshot is None:
        raise ReplayError(f"{path}: no core_state attachment (a log from before replay "
                          "existed, or not a holofc flight log)")
    if not ticks:
        raise ReplayError(f"{path}: no {corelog.TOPIC} messages to replay")
    n = len(logrow.COLUMNS)
    rows = {}
    for t, d in raw_rows.items():
        if len(d) == 4 + 8 * n:
            rows[t] = np.frombuffer(d, dtype="<f8", offset=4)
    return LoggedFlight(snapshot, ticks, rows, metadata)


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
    except Exception as exc:  # unpickling: another holofc version, a damaged attachment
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
    for i, io in enumerate(flight.ticks):
        out = core.step(io.t_ns, io.tick, io.missed, io.inp)
        t_s[i] = (io.t_ns - core.t0_ns) * 1e-9
        row = out.row
        logged = flight.rows.get(io.t_ns)
        if row is not None:
            again[i] = [row[k] for k in _CMD]
        if logged is not None:
            flown[i] = logged[_CMD]
        diff = None
        if out.uc_tx != io.uc_tx:
            diff = {"tick": io.tick, "t_s": float(t_s[i]), "field": "uc_tx",
                    "flown": io.uc_tx.hex(), "replayed": out.uc_tx.hex()}
        elif logged is not None and row is not None:
            for k in range(_ROW_N):
                if changed and k == _PARAM_GEN:  # --params bumped the generation
                    continue
                a, b = float(logged[k]), float(row[k])
                if a != b and not (math.isnan(a) and math.isnan(b)):
                    diff = {"tick": io.tick, "t_s": float(t_s[i]), "field": logrow.COLUMNS[k],
                            "flown": a, "replayed": b}
                    break
        if diff is not None:
            differing += 1
            if first is None:
                first = diff
        io.inp.clear()
    for j, name in enumerate(logrow.COLUMNS[k] for k in _CMD):
        d = np.abs(flown[:, j] - again[:, j])
        d = d[np.isfinite(d)]
        maxdiff[name] = float(d.max()) if d.size else 0.0
    return ReplayResult(first is None, n, first, flown, again, t_s, changed, differing, maxdiff)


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
        print(f"holofc replay: {res.ticks} ticks with {what}: "
              + ("commands identical on every tick" if res.identical else
                 f"{res.differing_ticks} ticks differ; first at tick "
                 f"{res.first_difference['tick']} (t = {res.first_difference['t_s']:.3f} s), "
                 f"{res.first_difference['field']}: flown {res.first_difference['flown']}, "
                 f"replayed {res.first_difference['replayed']}"))
        if res.changed:
            print("  largest command difference: " + ", ".join(
                f"{k} {v:.3g}" for k, v in res.max_abs_difference.items()))
        if args.out:
            print(f"  figure {obj['figure']}")
    if other is not None:
        return 0
    return 0 if res.identical else 1


def _figure(res: ReplayResult, out_dir: str, log: str):
    from pathlib import Path

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d = Path(out_dir)
    d.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    names = ["wbar_cmd", "alpha_cmd"]
    units = ["|wbar| command [rad/s]", "tilt command [rad]"]
    for a, (ax, unit) in enumerate(zip(axes, units, strict=True)):
        for i in range(4):
            c = a * 4 + i
            y_f = np.abs(res.commands_flown[:, c]) if a == 0 else res.commands_flown[:, c]
            y_r = np.abs(res.commands_replayed[:, c]) if a == 0 else res.commands_replayed[:, c]
            ax.plot(res.t_s, y_f, color=f"C{i}", lw=1.0, label=f"{names[a]}_{i + 1} flown")
            ax.plot(res.t_s, y_r, color=f"C{i}", lw=0.8, ls="--", label="replayed")
        ax.set_ylabel(unit)
        ax.grid(alpha=0.3)
    axes[0].legend(ncol=4, fontsize=7)
    axes[1].set_xlabel("t [s] (the daemon's clock)")
    fig.suptitle(f"replay of {Path(log).name}" + (f": {', '.join(res.changed)}" if res.changed
                                                   else ""), fontsize=9)
    path = d / (Path(log).stem + "_replay.png")
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
