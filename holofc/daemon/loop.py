"""The daemon: the asyncio shell around the flight core (docs/operations.md).

Everything the vehicle decides is in holofc.core.pipeline.FlightCore; this module only
moves bytes and reads the clock. One asyncio loop on one thread runs the timerfd tick
(holofc.io.timer), the two serial links (add_reader) and the Zenoh queries handed over
by LoopInbox; Zenoh's own threads only append mocap payloads to a bounded queue. Between
ticks, whatever arrives is appended to a CoreInput with its arrival time; per tick:

  step      FlightCore.step(t, tick, missed, inputs) -> CoreOutput
  write     the output's frames to the uC link (non-blocking: SerialLink)
  reply     to the queries the core answered; param/save on a worker thread
  log       the row and the tick's inputs (core_io, for `holofc replay`) into the
            in-memory chunk of the flight log; open / close it when the core says
  after     timing into rings, the watchdog ping, the phase shift; then, once the tick
            is timed, telemetry, events and the log's hand-over to the worker, in the
            slack of the period (the same wake-up: no second pass of the loop).

Nothing here blocks: serial writes are non-blocking, the flight log is an in-memory
chunk (compressed and written by the worker), Zenoh puts happen after the tick, file
saves on the worker.
"""

from __future__ import annotations

import asyncio
import collections
import concurrent.futures
import copy
import itertools
import json
import logging
import math
import os
import signal
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, TypeGuard

import numpy as np

from holofc.core import corelog
from holofc.core.inout import SHUTDOWN_PATH, CoreInput, Request
from holofc.core.pipeline import FlightCore
from holofc.daemon import logrow
from holofc.daemon.params_tx import save_params
from holofc.daemon.telemetry import GcWatch, RateLimitedLog, TimingStats, state_json_fn
from holofc.io import rt
from holofc.io.sdnotify import SdNotifier
from holofc.io.serial_link import SerialLink
from holofc.io.timer import PeriodicTimer
from holofc.io.zenoh_session import (
    DAEMON_ZENOH_RUNTIME,
    JSON,
    LoopInbox,
    Ros2Node,
    keys,
    make_config,
    open_session,
    ros2_name,
)
from holofc.model.so3 import rpy_from_R
from holofc.params import ParamError, Params, params_to_toml
from holofc.protocol import ros2

if TYPE_CHECKING:
    import zenoh

__all__ = ["Daemon", "MocapQueue"]

log = logging.getLogger("holofc.daemon")


class MocapQueue:
    """Mocap payloads from Zenoh's thread to the tick, in arrival order, bounded.

    deque.append and popleft are atomic under the GIL: no lock (a Zenoh thread preempted
    while holding one would stall the tick), no loop wake-up per sample. Past maxlen
    samples not yet taken (the loop stalled) the oldest go, counted in overwritten.
    """

    def __init__(self, maxlen: int = 16, clock=time.monotonic_ns):
        self._clock = clock
        self._q: collections.deque = collections.deque(maxlen=maxlen)
        self._puts = itertools.count(1)
        self._n_put = 0
        self._n_taken = 0

    def __call__(self, sample) -> None:  # the Zenoh subscriber callback
        t_ns = self._clock()
        self._q.append((t_ns, sample.payload.to_bytes()))
        self._n_put = next(self._puts)

    def put(self, payload: bytes, t_ns: int | None = None) -> None:
        """Store a payload directly (tests, emulators in the same process)."""
        self._q.append((self._clock() if t_ns is None else t_ns, payload))
        self._n_put = next(self._puts)

    def drain(self, into: list) -> None:
        q = self._q
        while q:
            into.append(q.popleft())
            self._n_taken += 1

    @property
    def overwritten(self) -> int:
        return max(0, self._n_put - self._n_taken - len(self._q))


class Daemon:
    """`holofc run`: construct with a validated config and parameters, then run().

    clock (ns) and make_timer(period_s, callback, loop) are CLOCK_MONOTONIC and the
    timerfd's PeriodicTimer; `holofc run --lockstep` (holofc bench's count of the whole
    daemon) gives the virtual ones of holofc.io.vclock instead."""

    def __init__(self, cfg, params: Params, *, environ: dict[str, str] | None = None,
                 clock=time.monotonic_ns, make_timer=None):
        self.cfg = cfg
        self.keys = keys(cfg.daemon.vehicle)
        self.clock = clock
        self._make_timer = make_timer or (lambda period_s, cb, loop:
                                          PeriodicTimer(period_s, cb, loop=loop))
        self.t0_ns = clock()
        self.core = FlightCore(cfg, params, t0_ns=self.t0_ns)
        self.inp = CoreInput()
        self.mocap_q = MocapQueue(clock=clock)
        self.timing = TimingStats(cfg.daemon.rate_hz)
        self._state_json = state_json_fn()
        self.gc_watch = GcWatch()
        self.cpu_latency = rt.CpuLatencyRequest()
        self.sd = SdNotifier(environ)
        self.rlog = RateLimitedLog(log, cfg.log.rate_limit_s)
        self.recorder = corelog.FlightRecorder(columns=logrow.COLUMNS, rate_hz=cfg.daemon.rate_hz,
                                               flush_period_s=cfg.log.flush_period_s)
        # the log's chunks are compressed and written by the worker thread (run() makes
        # it before any FIFO priority: it stays SCHED_OTHER, below the loop)
        self.log_path = ""
        self.log_failures = 0
        self.last_summary: dict | None = None
        self.query_reply_errors = 0
        self.publish_errors = 0
        self.save_refusals = 0
        self._err_last: tuple | None = None
        self._shell_events: list = []      # the shell's own (start, rt, log): not the core's
        self.after_max_ns: dict[str, int] = {}  # longest post-tick work per kind (_after)
        self._queries: dict[int, tuple] = {}
        self._rids = itertools.count(1)
        self._compute_prev_ns = 0
        self._loop: asyncio.AbstractEventLoop | None = None
        self._done: asyncio.Future | None = None
        self._session: zenoh.Session | None = None
        self._inbox: LoopInbox | None = None
        self._pubs: dict = {}
        self._decls: list = []
        self._ros2_node: Ros2Node | None = None
        self._ros2: Ros2Out | None = None
        self.timer: PeriodicTimer | None = None
        self.imu_link: SerialLink | None = None
        self.uc_link: SerialLink | None = None
        self.executor: concurrent.futures.ThreadPoolExecutor | None = None
        self.rt_results: list[str] = []

    @property
    def params(self) -> Params:
        return self.core.params

    def _now_s(self) -> float:
        return (self.clock() - self.t0_ns) * 1e-9

    # -- run -----------------------------------------------------------------------------------
    async def run(self) -> int:
        """Start everything in the documented order, tick until shut down; exit code."""
        loop = asyncio.get_running_loop()
        self._loop = loop
        self._done = loop.create_future()
        cfg = self.cfg
        # 1. memory locked before any I/O opens (holofc.io.rt: later locking stalls)
        if cfg.rt.lock_memory:
            self._rt(rt.lock_memory(on_fault=cfg.rt.lock_on_fault))
        # the worker for param/save exists before any FIFO priority: it stays SCHED_OTHER
        self.executor = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="holofc-io")
        self.executor.submit(lambda: None).result()
        self.recorder.executor = self.executor
        # 2. Zenoh's threads inherit the priority of the thread that opens the session
        if cfg.rt.zenoh_fifo_priority:
            self._rt(rt.set_fifo_priority(cfg.rt.zenoh_fifo_priority))
        try:
            self._open_zenoh(loop)
        except Exception as exc:  # zenoh.ZError, OSError: bad config, port in use
            log.error("cannot open the Zenoh session: %s", exc)
            self.executor.shutdown(wait=False)
            return 1
        # 3. links (they retry on their own when the boards are not there yet)
        inp = self.inp
        ci, cu = cfg.serial_imu, cfg.serial_uc
        self.imu_link = SerialLink(ci.path, lambda d, t: inp.imu.append((t, d)),
                                   baudrate=ci.baudrate, on_state=self._link_state("imu"),
                                   loop=loop, reopen_period_s=ci.reopen_period_s, name="imu",
                                   clock=self.clock)
        self.uc_link = SerialLink(cu.path, lambda d, t: inp.uc.append((t, d)),
                                  baudrate=cu.baudrate, on_state=self._link_state("uc"),
                                  loop=loop, reopen_period_s=cu.reopen_period_s, name="uc",
                                  clock=self.clock)
        self.imu_link.start()
        self.uc_link.start()
        # 4. warm-up: first calls of the tick's code paths, on a copy of the core
        self._warm_up()
        # 5. affinity, the loop's FIFO priority, the GC frozen: after start-up
        if cfg.rt.cpus:
            self._rt(rt.set_cpu_affinity(cfg.rt.cpus))
        if cfg.rt.fifo_priority:
            self._rt(rt.set_fifo_priority(cfg.rt.fifo_priority))
        if cfg.rt.gc_freeze:
            self._rt(rt.freeze_gc())

        if cfg.rt.cpu_dma_latency_us >= 0:
            self._rt(self.cpu_latency.hold(cfg.rt.cpu_dma_latency_us))
        self.gc_watch.install()
        for sig in (signal.SIGTERM, signal.SIGINT):
            loop.add_signal_handler(sig, self._on_signal, sig.name)
        self.timer = self._make_timer(1.0 / cfg.daemon.rate_hz, self._tick, loop)
        self.timer.start()
        self._event("start", f"vehicle {cfg.daemon.vehicle}, {cfg.daemon.rate_hz:g} Hz, "
                             f"config {cfg.source}")
        from holofc import native

        if not native.native_enabled():
            # flies, slower: ~3.6x the compiled tick's instructions (README, "Install")
            log.warning("holofc._native is not in use (not built, or HOLOFC_NATIVE=0): the "
                        "tick runs the numpy definitions, ~1.5M instructions against ~0.41M")
            self._event("native", "holofc._native not in use: numpy paths")
        try:
            await self._done
        finally:
            self._shutdown()
        return 0

    def _rt(self, res) -> None:
        self.rt_results.append(str(res))
        (log.info if res.ok else log.warning)("rt: %s", res)
        self._event("rt", str(res))

    def _event(self, kind: str, detail: str) -> None:
        """An event of the shell's (kept out of the core: replay must not see it)."""
        from holofc.daemon.supervisor import Event

        self._shell_events.append(Event(self._now_s(), kind, detail,
                                        self.core.sup.state.name))

    def _open_zenoh(self, loop) -> None:
        z = self.cfg.zenoh
        # read by Zenoh when it builds its pools, at the session's open (the first here)
        os.environ.setdefault("ZENOH_RUNTIME", DAEMON_ZENOH_RUNTIME)
        conf = make_config(mode=z.mode, listen=list(z.listen) or None,
                           connect=list(z.connect) or None, scouting=None if z.config else False,
                           config_file=z.config or None)
        s = open_session(conf)
        self._session = s
        k = self.keys
        self._inbox = LoopInbox(loop, self._on_query, max_pending=64)
        self._decls = [
            s.declare_queryable(k.param, self._inbox),
            s.declare_queryable(k.cmd_all, self._inbox),
            s.declare_queryable(k.telemetry("summary"), self._inbox),
        ]
        if z.ros2 or z.mocap_topic:
            self._ros2_node = Ros2Node(s, f"holofc_{ros2_name(self.cfg.daemon.vehicle)}",
                                       z.ros2_domain_id)
        if z.mocap_topic:  # a ROS 2 PoseStamped: the same queue, the same checks
            assert self._ros2_node is not None   # made just above
            self._ros2_node.subscriber(z.mocap_topic, ros2.POSE_STAMPED, self.mocap_q)
        else:
            self._decls.append(s.declare_subscriber(k.mocap_pose, self.mocap_q))
        self._pubs = {n: s.declare_publisher(k.telemetry(n), encoding=JSON)
                      for n in ("state", "event", "summary")}
        if z.ros2:
            assert self._ros2_node is not None   # made just above
            self._ros2 = Ros2Out(self._ros2_node, self.cfg.daemon.vehicle,
                                 self.params.vehicle.arm_length_m)

    def _warm_up(self) -> None:
        """First calls of the step, the telemetry and the row on a deep copy of the core
        (the real one is left as it was): without it the first ticks pay for them."""
        from holofc.protocol import mocap

        core = copy.deepcopy(self.core)
        inp = CoreInput()
        t = self.t0_ns
        inp.mocap.append((t, mocap.encode(0, t, (0.0, 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))))
        for k in range(3):
            core.step(t + k * core.period_ns, k, 0, inp)
            inp.clear()
        core.stack.start()
        from holofc.control.mission import mission_for
        from holofc.control.tracking import Reference
        ref = Reference()
        mission_for("eight", np.zeros(3)).sample(1.0, ref)
        core.stack.step(0.0, ref, True)
        self._state_json(core.state_obj(), _json_default)
        corelog.encode(t, 0, 0, inp, b"")

    # -- inputs (between ticks) -----------------------------------------------------------------
    def _link_state(self, name: str):
        def on_state(up: bool, reason: str) -> None:
            self.inp.links.append((self.clock(), name, up, reason))
        return on_state

    def _on_query(self, query) -> None:
        key = str(query.key_expr)
        root = self.keys.root + "/"
        path = key[len(root):] if key.startswith(root) else key
        if path == "telemetry/summary":  # the shell's own: no decision, nothing recorded
            self._reply(query, key, self.last_summary if self.last_summary is not None else
                        {"ok": False, "reason": "no flight has ended yet"})
            return
        payload = query.payload.to_bytes() if query.payload is not None else None
        rid = next(self._rids)
        self._queries[rid] = (query, key)
        self.inp.requests.append(Request(rid, path, payload))

    def _reply(self, query, key: str, obj) -> None:
        try:
            query.reply(key, json.dumps(_clean(obj), default=_json_default), encoding=JSON)
        except Exception as exc:  # a wildcard key cannot be replied on, session closing
            self.query_reply_errors += 1
            self.rlog.log("reply", logging.WARNING, "reply on %s failed: %r", key, exc)
        finally:
            query.drop()

    def _reply_rid(self, rid: int, obj) -> None:
        q = self._queries.pop(rid, None)
        if q is not None:
            self._reply(q[0], q[1], obj)

    def _on_signal(self, name: str) -> None:
        self.inp.requests.append(Request(-1, SHUTDOWN_PATH, json.dumps({"signal": name})
                                         .encode()))

    # -- the tick ------------------------------------------------------------------------------
    def _tick(self, tick_index: int, expirations: int, t_ns: int) -> None:
        cpu0 = time.thread_time_ns()  # CPU time vs wall time tells preemption from work
        timing = self.timing
        timer = self.timer
        assert timer is not None   # it is what calls this tick
        missed = expirations - 1
        inp = self.inp
        self.mocap_q.drain(inp.mocap)
        out = self.core.step(t_ns, tick_index, missed, inp)
        # (the step's CPU with the queue's drain before it: one clock read fewer a tick)
        timing.core_cpu_ns += time.thread_time_ns() - cpu0
        written = 0
        if out.uc_tx:
            assert self.uc_link is not None   # opened by run() before the timer starts
            written = 1 if self.uc_link.write(out.uc_tx) else -1
            if written > 0 and (out.lat_imu_ns or out.lat_mocap_ns):
                t_sent = self.clock()
                timing.latency(t_sent - out.lat_imu_ns if out.lat_imu_ns else -1,
                               t_sent - out.lat_mocap_ns if out.lat_mocap_ns else -1)
        if out.log_open is not None:
            self._open_log(out.log_open, t_ns)
        elif self.recorder.log is not None:
            self._log(t_ns, tick_index, missed, out)
        inp.clear()
        inp.uc_written = written
        for rid, obj in out.replies:
            self._reply_rid(rid, obj)
        for rid, params, path in out.saves:
            assert self.executor is not None   # made by run() before the timer starts
            self.executor.submit(self._save, rid, params, path)
        if out.flight_started:
            timing.start_flight(time.process_time_ns(), time.thread_time_ns())
        if out.log_close:
            self._close_log()
        if out.ready:
            self.sd.ready("links up, Zenoh open")
        if out.stopping:
            self.sd.stopping(out.stopping)
        if out.status:
            self.sd.status(out.status)
        if out.timer_shift_ns:
            timer.shift(out.timer_shift_ns)
        self.sd.watchdog_due(t_ns)
        # what runs once the tick is timed, in this wake-up (no loop pass)
        after: list[tuple[str, Callable[..., None], tuple[Any, ...]]] | None = None
        if out.telemetry_due:
            after = [("telemetry", self._publish_state, ())]
        if out.events or self._shell_events:
            after = after or []
            after.append(("events", self._publish_events,
                          ([*self._shell_events, *out.events],)))
            self._shell_events = []
        if out.summary is not None:
            after = after or []
            after.append(("summary", self._end_flight, (out.summary,)))
        # the log's chunk never in the same slack as the telemetry JSON: both after one
        # tick could outlast the period (the next tick, 2 ms later, flushes)
        if self.recorder.flush_due(t_ns) and not out.telemetry_due:
            after = after or []
            after.append(("log_flush", self._maybe_flush, (t_ns,)))
        if out.exit:
            assert self._done is not None   # made by run() before the timer starts
            if not self._done.done():
                self._done.set_result(None)
        c = self.clock() - t_ns
        timing.tick(missed, timer.last_period_error_ns if timer.wakeups > 1 else -1,
                    timer.last_lateness_ns, c, time.thread_time_ns() - cpu0)
        self._compute_prev_ns = c
        if after is not None:
            for name, fn, args in after:
                self._after(name, fn, *args)

    def _after(self, name: str, fn, *args) -> None:
        """Work scheduled after a tick, timed: its longest run per kind is in the summary
        (a long one delays the next wake-up: the loop's own share of its lateness)."""
        t0 = time.perf_counter_ns()
        try:
            fn(*args)
        finally:
            dt = time.perf_counter_ns() - t0
            if dt > self.after_max_ns.get(name, 0):
                self.after_max_ns[name] = dt

    # -- flight log ----------------------------------------------------------------------------
    def _log(self, t_ns: int, tick: int, missed: int, out) -> None:
        try:
            assert self.timer is not None   # it is what calls the tick that logs
            self.recorder.tick(t_ns, tick, missed, self.inp, out,
                               (self.timer.last_period_error_ns * 1e-3,
                                self._compute_prev_ns * 1e-3),
                               lambda: params_to_toml(self.core.params))
        except Exception as exc:
            self.log_failures += 1
            self.rlog.log("flightlog", logging.ERROR, "flight log row: %r", exc)

    def _open_log(self, metadata: dict, t_ns: int) -> None:
        lc = self.cfg.log
        stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime())
        path = Path(lc.dir) / f"{self.cfg.daemon.vehicle}-{stamp}-{os.getpid()}.mcap"
        n = 1
        while path.exists():
            n += 1
            path = path.with_name(f"{self.cfg.daemon.vehicle}-{stamp}-{os.getpid()}-{n}.mcap")
        try:
            Path(lc.dir).mkdir(parents=True, exist_ok=True)
            # the core as it is after this tick: replay starts from here with the next one
            self.recorder.open(str(path), metadata, self.core.snapshot(), t_ns)
        except (OSError, ValueError) as exc:
            self.log_failures += 1
            self._event("error", f"flight log not opened: {exc}")
            return
        self.log_path = str(path)
        self._event("log", f"flight log {path}")

    def _maybe_flush(self, t_ns: int) -> None:
        try:
            self.recorder.maybe_flush(t_ns)
        except OSError as exc:
            self.log_failures += 1
            self.rlog.log("flightlog", logging.ERROR, "flight log write failed: %s", exc)
            self._close_log()

    def _close_log(self) -> None:
        try:
            self.recorder.close()
        except OSError as exc:
            self.log_failures += 1
            self._event("error", f"flight log close failed: {exc}")

    # -- param/save (worker thread) ------------------------------------------------------------
    def _save(self, rid: int, params: Params, path: str) -> None:
        try:
            save_params(params, path, protect=(self.cfg.source,))
            obj = {"ok": True, "path": path, "reason": ""}
        except (OSError, ParamError, ValueError) as exc:  # every request gets a reply
            why = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
            obj = {"ok": False, "path": path, "reason": f"cannot write {path}: {why}"}
            self.save_refusals += 1
        assert self._loop is not None   # set by run() before any save is submitted
        try:
            self._loop.call_soon_threadsafe(self._reply_rid, rid, obj)
        except RuntimeError:  # pragma: no cover - loop closed: shutting down
            pass

    # -- after the tick ------------------------------------------------------------------------
    def _end_flight(self, core_summary: dict) -> None:
        """A flight ended (landed, failsafe stop, kill): its summary, with the timing."""
        rep = self.timing.report(flight=True)
        s = dict(core_summary)
        s.update({"loop_period_error_us": rep["loop_period_error_us"],
                  "loop_lateness_us": rep["loop_lateness_us"],
                  "tick_compute_us": rep["tick_compute_us"], "tick_cpu_us": rep["tick_cpu_us"],
                  "deadline_misses": rep["deadline_misses"], "latency_us": rep["latency_us"],
                  "gc": self.gc_watch.report(), "log_path": self.log_path,
                  "after_tick_max_us": {k: v / 1e3 for k, v in self.after_max_ns.items()},
                  "cpu_per_tick_us": self.timing.cpu_per_tick(time.process_time_ns(),
                                                              time.thread_time_ns()),
                  "daemon_rss_mb": rt.memory_mb()})
        self.last_summary = s
        if self._pubs:
            self._publish("summary", s)

    def summary(self) -> dict | None:
        return self.last_summary

    def state_obj(self) -> dict:
        obj = self.core.state_obj()
        obj["t_s"] = self._now_s()
        obj["loop"] = self.timing.last_second()
        obj["zenoh_rejected"] += self._inbox.dropped if self._inbox is not None else 0
        obj["mocap"]["overwritten"] = self.mocap_q.overwritten
        obj["gc"] = self.gc_watch.report()
        obj["log_path"] = self.log_path
        core = self.core
        flying = core.sup.action.flying
        obj["rpy_d"] = list(rpy_from_R(core.ref.R_WD)) if flying else None
        obj["alpha_des"] = core.stack.out.alpha_des_rad.tolist() if flying else None
        return obj

    def _publish(self, name: str, obj) -> None:
        try:
            self._pubs[name].put(json.dumps(obj, default=_json_default, allow_nan=False))
        except (ValueError, TypeError):
            self._pubs[name].put(json.dumps(_clean(obj), default=_json_default))
        except Exception as exc:  # zenoh.ZError: session closing
            self.publish_errors += 1
            self.rlog.log("publish", logging.WARNING, "publish %s: %r", name, exc)

    def _publish_state(self) -> None:
        if self._pubs:
            obj = self.state_obj()
            try:   # compact, 9 significant digits: docs/zenoh_api.md, "telemetry/state"
                self._pubs["state"].put(self._state_json(obj, _json_default))
            except Exception as exc:  # zenoh.ZError: session closing; not JSON
                self.publish_errors += 1
                self.rlog.log("publish", logging.WARNING, "publish state: %r", exc)
            if self._ros2 is not None:
                try:
                    self._ros2.publish(obj)
                except Exception as exc:  # zenoh.ZError: session closing; a value out of range
                    self.publish_errors += 1
                    self.rlog.log("ros2", logging.WARNING, "ROS 2 publish: %r", exc)
        self._log_input_errors()

    def _log_input_errors(self) -> None:
        """Bad input is counted in the tick and told here, at most once per rate_limit_s."""
        core = self.core
        dc = core.imu.decoder.counters
        uc = core.uc
        inbox_dropped = self._inbox.dropped if self._inbox is not None else 0
        now = (dc.crc_errors + dc.resyncs + dc.lost + dc.bad_payload,
               core.mocap.n_rejected + core.stack.estimator.counters.rejected,
               uc.frames_failed + uc.encode_refused + uc.decoder.counters.crc_errors,
               core.services.rejected + inbox_dropped, core.internal_errors)
        last = self._err_last or now
        self._err_last = now
        if now[0] > last[0]:
            self.rlog.log("imu-errors", logging.WARNING, "IMU link: %s",
                          {k: v for k, v in dc.as_dict().items() if v and k != "ok"})
        if now[1] > last[1]:
            self.rlog.log("mocap-errors", logging.WARNING, "mocap refused: %s (last: %s)",
                          {k: v for k, v in core.mocap.rejected.items() if v},
                          core.mocap.last_error)
        if now[2] > last[2]:
            self.rlog.log("uc-errors", logging.WARNING,
                          "uC link: %d frames not written, %d refused, %d CRC errors in",
                          uc.frames_failed, uc.encode_refused, uc.decoder.counters.crc_errors)
        if now[3] > last[3]:
            self.rlog.log("zenoh-errors", logging.WARNING, "Zenoh requests refused: %d (%s)",
                          now[3], core.services.last_reason)
        if now[4] > last[4]:
            self.rlog.log("internal", logging.ERROR, "exception in the tick (%d so far): %s",
                          now[4], core.last_internal_error)

    def _publish_events(self, evs) -> None:
        for ev in evs:
            log.info("event %s: %s [%s]", ev.kind, ev.detail, ev.state)
            if self._pubs:
                self._publish("event", {"t_s": ev.t_s, "kind": ev.kind, "detail": ev.detail,
                                        "state": ev.state})

    # -- shutdown ------------------------------------------------------------------------------
    def _shutdown(self) -> None:
        self.sd.stopping("shutting down")
        self.gc_watch.remove()
        self.cpu_latency.release()
        if self.timer is not None:
            self.timer.close()
        self._publish_events([*self._shell_events, *self.core.sup.events])
        self._close_log()
        for link in (self.imu_link, self.uc_link):
            if link is not None:
                link.close()
        if self._ros2_node is not None:
            self._ros2_node.close()
        for d in self._decls:
            try:
                d.undeclare()
            except Exception:  # pragma: no cover - session already closing
                pass
        if self._session is not None:
            try:
                self._session.close()
            except Exception:  # pragma: no cover
                pass
        if self.executor is not None:
            self.executor.shutdown(wait=True)
        self.sd.close()
        log.info("stopped (%s)", self.core.sup.state.name)


class Ros2Out:
    """The daemon's state as ROS 2 topics (rmw_zenoh, holofc.protocol.ros2), from the
    telemetry/state object, at telemetry_hz, after the tick like the JSON telemetry:

      /holofc/<v>/pose            geometry_msgs/PoseStamped   the estimate, frame "world"
      /holofc/<v>/reference_pose  geometry_msgs/PoseStamped   p_d, R_d (while flying)
      /tf                         tf2_msgs/TFMessage          world -> <v>/base_link ->
                                                              <v>/prop1..4
      /holofc/<v>/state           diagnostic_msgs/DiagnosticStatus  state, action, phase, ...

    header.stamp is the wall clock (ROS's convention). Measured with the loopback test's
    daemon: one publish() of the four messages ~70 us, at 50 Hz."""

    LEVEL = {"DISARMED": 0, "ARMED": 0, "FLYING": 0, "FAILSAFE": 1, "KILLED": 2}

    def __init__(self, node: Ros2Node, vehicle: str, arm_length_m: float):
        v = ros2_name(vehicle)
        self.vehicle = vehicle
        self.pose = node.publisher(f"/holofc/{v}/pose", ros2.POSE_STAMPED)
        self.ref = node.publisher(f"/holofc/{v}/reference_pose", ros2.POSE_STAMPED)
        self.tf = node.publisher("/tf", ros2.TF_MESSAGE)
        self.state = node.publisher(f"/holofc/{v}/state", ros2.DIAGNOSTIC_STATUS)
        # the vehicle's frames as in the view and the flight log (<v>/base_link, ...)
        self.tf_builder = ros2.TFBuilder(arm_length_m, prefix=ros2.frame_prefix(vehicle))
        self.pose_builder = ros2.PoseBuilder("world")
        self.published = 0

    def publish(self, obj: dict) -> None:
        t = time.time_ns()
        p, rpy = obj.get("p_W"), obj.get("rpy")
        alpha = [a if isinstance(a, float) and math.isfinite(a) else 0.0
                 for a in obj.get("alpha") or (0.0,) * 4]
        if _finite(p) and _finite(rpy):
            self.tf.put(self.tf_builder.encode(t, p, rpy, alpha))
            self.pose.put(self.pose_builder.encode(t, p, ros2.quat_from_rpy(*rpy)))
        pd, rpyd = obj.get("p_d_W"), obj.get("rpy_d")
        if _finite(pd) and _finite(rpyd):
            self.ref.put(self.pose_builder.encode(t, pd, ros2.quat_from_rpy(*rpyd)))
        links = obj.get("links") or {}
        mocap = obj.get("mocap") or {}
        state = str(obj.get("state"))
        self.state.put(ros2.encode_diagnostic_status(
            self.LEVEL.get(state, 3), f"holofc/{self.vehicle}", state, self.vehicle,
            [("state", state), ("action", str(obj.get("action"))),
             ("phase", str(obj.get("phase"))),
             ("imu_up", str((links.get("imu") or {}).get("up"))),
             ("uc_up", str((links.get("uc") or {}).get("up"))),
             ("mocap_age_ms", f"{mocap.get('age_ms')}"),
             ("failsafe_events", str(obj.get("failsafe_events"))),
             ("param_gen", str(obj.get("param_gen")))]))
        self.published += 1


def _finite(v: object) -> TypeGuard[Sequence[float]]:
    return isinstance(v, list | tuple) and len(v) == 3 and all(
        isinstance(x, int | float) and math.isfinite(x) for x in v)


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.integer | np.floating):
        return o.item()
    raise TypeError(f"not JSON: {type(o).__name__}")


def _clean(o):
    """NaN / inf -> None, for strict JSON."""
    if isinstance(o, np.floating):
        o = float(o)
    if isinstance(o, float):
        return o if math.isfinite(o) else None
    if isinstance(o, dict):
        return {k: _clean(v) for k, v in o.items()}
    if isinstance(o, list | tuple):
        return [_clean(v) for v in o]
    return o
