"""The daemon: wiring, start-up order, the control tick, shutdown (docs/operations.md).

One asyncio loop on one thread runs everything that touches the controller: the
timerfd tick (holofc.io.timer), the two serial links (add_reader), and the Zenoh
queries handed over by LoopInbox. Zenoh's own threads only store samples
(LatestSlot) or schedule handlers (LoopInbox). Per tick, in this order:

  inputs    newest IMU_DATA -> FlightStack.on_imu; newest pose -> checks -> on_mocap
  health    ages, link states, last tick's controller flags -> Supervisor.update
  action    reference (mission / landing) and estimate (mocap / dead reckoning)
            -> FlightStack.step -> SPIN_CMD (250 Hz) / TILT_CMD (55 Hz), or ARM / STOP
  after     timing into rings, the flight log row, the watchdog ping; telemetry, events
            and the log's chunk flush are scheduled right after the tick (call_soon),
            in the slack of the period, so the tick itself stays short.

Nothing in the tick blocks: serial writes are non-blocking (SerialLink), the flight
log is an in-memory chunk, Zenoh puts happen after the tick, file saves on a worker.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import json
import logging
import math
import os
import signal
import time
from pathlib import Path

import numpy as np

from holofc.control.mission import MISSION_SCENARIOS, Mission, mission_for
from holofc.control.stack import FlightStack
from holofc.control.tracking import (
    SAT_NONFINITE,
    SAT_RANK,
    SAT_SPIN_HIGH,
    SAT_SPIN_LOW,
    SAT_TILT_RATE,
    ControllerInput,
    Reference,
)
from holofc.daemon import logrow
from holofc.daemon.config import DaemonConfig, check_against_params
from holofc.daemon.links import DeadReckoner, ImuInput, MocapInput, RateFromPose, UcLink
from holofc.daemon.params_tx import is_live, plan, prepare
from holofc.daemon.phase import ImuPhaseLock
from holofc.daemon.reference import Hold, land_in_place, return_and_land
from holofc.daemon.services import Services
from holofc.daemon.supervisor import Action, Event, Health, State, Supervisor
from holofc.daemon.telemetry import FlightStats, GcWatch, RateLimitedLog, TimingStats
from holofc.flightlog import FlightLog
from holofc.io import rt
from holofc.io.sdnotify import SdNotifier
from holofc.io.serial_link import SerialLink
from holofc.io.timer import PeriodicTimer
from holofc.io.zenoh_session import LatestSlot, LoopInbox, keys, make_config, open_session
from holofc.model.actuators import RateSampler
from holofc.model.so3 import parse_attitude, quat_to_R, rpy_from_R, rpy_from_rows
from holofc.params import ParamError, Params, params_to_toml

__all__ = ["Daemon"]

log = logging.getLogger("holofc.daemon")

_SAT_TRACKING = SAT_SPIN_LOW | SAT_SPIN_HIGH | SAT_TILT_RATE | SAT_RANK
_ZERO4 = [0.0, 0.0, 0.0, 0.0]
_NAN = float("nan")
_NAN2, _NAN4, _NAN15 = [_NAN] * 2, [_NAN] * 4, [_NAN] * 15  # no reference while not flying
_STOP_REPEAT_NS = 100_000_000      # STOP again every 0.1 s while stopped (a lost frame)
_UC_IDLE_FLUSH_NS = 20_000_000     # give up a cut UC_STATUS after 20 ms of silence
_LANDING_PHASES = frozenset({"return", "land", "landed", "brake", "descend", "down"})
_PHASE_CODES = logrow.PHASE_CODES


class Daemon:
    """`holofc run`: construct with a validated config and parameters, then run()."""

    def __init__(self, cfg: DaemonConfig, params: Params, *,
                 environ: dict[str, str] | None = None):
        check_against_params(cfg, params)
        self.cfg = cfg
        self.params = params
        self.keys = keys(cfg.daemon.vehicle)
        self.sup = Supervisor(cfg.failsafe)
        self.health = Health()
        self.imu = ImuInput()
        self.uc = UcLink()
        self.mocap_slot = LatestSlot()
        self.mocap = MocapInput(self.mocap_slot)
        self.timing = TimingStats(cfg.daemon.rate_hz)
        self.flight = FlightStats()
        self.gc_watch = GcWatch()
        self.cpu_latency = rt.CpuLatencyRequest()
        self.phase_lock: ImuPhaseLock | None = None
        self.services = Services(self)
        self.sd = SdNotifier(environ)
        self.rlog = RateLimitedLog(log, cfg.log.rate_limit_s)
        self.t0_ns = time.monotonic_ns()
        self.stack: FlightStack
        self._install_stack(FlightStack(params, params.gains))
        self.ref = Reference()
        self.x = ControllerInput()
        self.plan: Mission | None = None
        self.plan_t0_s = 0.0
        self.phase = ""
        self.scenario = ""
        self.hover_p_W = np.zeros(3)
        self.param_gen = 0
        self.flightlog = None
        self.log_path = ""
        self.log_failures = 0
        self.last_summary: dict | None = None
        self.internal_errors = 0
        self.query_reply_errors = 0
        self.publish_errors = 0
        self._err_last: tuple | None = None
        # per-tick state
        self._prev_action = Action.OFF
        self._imu_seen = 0
        self._lat_imu_ns = 0
        self._lat_mocap_ns = 0
        self._t_good_mocap_ns = 0
        self._t_run_start_ns = 0
        self._cmd_wbar = [0.0] * 4
        self._cmd_alpha = [0.0] * 4
        self._spin_sent = 0
        self._tilt_sent = 0
        self._last_pose = None
        self._next_stop_ns = 0
        self._compute_prev_ns = 0
        self._next_tel_ns = 0
        self._tel_period_ns = int(1e9 / cfg.daemon.telemetry_hz)
        self.dr = DeadReckoner()
        self.mocap_reseeds = 0     # estimator restarted from a pose after a gap
        self.imu_substituted_ticks = 0  # ticks flown on pose rates and modelled tilts
        self._last_pose_t_s = 0.0
        self._ready_sent = False
        self._exit_ticks = -1
        self._loop: asyncio.AbstractEventLoop | None = None
        self._done: asyncio.Future | None = None
        self._session = None
        self._pubs: dict = {}
        self._decls: list = []
        self.timer: PeriodicTimer | None = None
        self.imu_link: SerialLink | None = None
        self.uc_link: SerialLink | None = None
        self.executor: concurrent.futures.ThreadPoolExecutor | None = None
        self.rt_results: list[str] = []
        self.zenoh_locators: list[str] = []

    # -- helpers -------------------------------------------------------------------------------
    def _now_s(self) -> float:
        return (time.monotonic_ns() - self.t0_ns) * 1e-9

    def event(self, kind: str, detail: str) -> None:
        """An event for telemetry/event and the text log (not for the tick's hot path)."""
        self.sup.events.append(Event(self._now_s(), kind, detail, self.sup.state.name))

    def state_name(self) -> str:
        return self.sup.state.name

    def _install_stack(self, stack: FlightStack) -> None:
        self.stack = stack
        r = stack.params.rates
        self.spin_sampler = RateSampler(r.spin_link_hz)
        # SPIN_CMD on the ticks right after an IMU frame (both 250 Hz, every other tick at
        # 500 Hz): the spin command then answers the newest gyro reading ~1 ms after it
        # arrived instead of up to 4 ms; only when the rates allow it
        self._spin_align = (math.isclose(r.spin_link_hz, r.imu_hz)
                            and math.isclose(2 * r.spin_link_hz, r.control_hz))
        self._imu_parity = [0, 0]
        self._spin_parity = -1
        self.spin_rephases = 0
        self.tilt_sampler = RateSampler(r.tilt_link_hz)
        self.rates_from_pose = RateFromPose(r.mocap_hz)
        # dead reckoning takes over once 2.5 pose periods are missing (one lost sample is
        # bridged by the estimator's own extrapolation)
        self._dr_after_s = 2.5 / r.mocap_hz
        self._gyro_after_s = 2.5 / r.imu_hz  # likewise for the gyros (10 ms at 250 Hz)

    # -- run -----------------------------------------------------------------------------------
    async def run(self) -> int:
        """Start everything in the documented order, tick until shut down; exit code."""
        loop = asyncio.get_running_loop()
        self._loop = loop
        self._done = loop.create_future()
        cfg = self.cfg
        # 1. memory locked before any I/O opens (holofc.io.rt: later locking stalls)
        if cfg.rt.lock_memory:
            self._rt(rt.lock_memory())
        # the worker for param/save exists before any FIFO priority: it stays SCHED_OTHER
        self.executor = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="holofc-io")
        self.executor.submit(lambda: None).result()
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
        ci, cu = cfg.serial_imu, cfg.serial_uc
        self.imu_link = SerialLink(ci.path, self.imu.on_bytes, baudrate=ci.baudrate,
                                   on_state=self._on_imu_state, loop=loop,
                                   reopen_period_s=ci.reopen_period_s, name="imu")
        self.uc_link = SerialLink(cu.path, self.uc.on_bytes, baudrate=cu.baudrate,
                                  on_state=self._on_uc_state, loop=loop,
                                  reopen_period_s=cu.reopen_period_s, name="uc")
        self.uc.write = self.uc_link.write
        self.imu_link.start()
        self.uc_link.start()
        # 4. warm-up: first calls of the controller, references and JSON out of the tick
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
        self.timer = PeriodicTimer(1.0 / cfg.daemon.rate_hz, self._tick, loop=loop)
        dc = cfg.daemon
        if dc.imu_phase_lock and self._spin_align:
            self.phase_lock = ImuPhaseLock(self.timer.period_ns,
                                           round(dc.imu_phase_target_us * 1e3),
                                           round(dc.imu_phase_max_step_us * 1e3))
        self.timer.start()
        self.event("start", f"vehicle {cfg.daemon.vehicle}, {cfg.daemon.rate_hz:g} Hz, "
                            f"config {cfg.source}")
        try:
            await self._done
        finally:
            self._shutdown()
        return 0

    def _rt(self, res) -> None:
        self.rt_results.append(str(res))
        (log.info if res.ok else log.warning)("rt: %s", res)
        self.event("rt", str(res))

    def _open_zenoh(self, loop) -> None:
        z = self.cfg.zenoh
        conf = make_config(mode=z.mode, listen=list(z.listen) or None,
                           connect=list(z.connect) or None, scouting=None if z.config else False,
                           config_file=z.config or None)
        s = open_session(conf)
        self._session = s
        k = self.keys
        inbox = LoopInbox(loop, self._on_query, max_pending=64)
        self._inbox = inbox
        self._decls = [
            s.declare_subscriber(k.mocap_pose, self.mocap_slot),
            s.declare_queryable(k.param, inbox),
            s.declare_queryable(k.cmd_all, inbox),
            s.declare_queryable(k.telemetry("summary"), inbox),
        ]
        self._pubs = {n: s.declare_publisher(k.telemetry(n)) for n in ("state", "event",
                                                                       "summary")}

    def _warm_up(self) -> None:
        st = self.stack
        ref = Reference()
        ref.p_W[2] = 0.0
        st.estimator.seed(0.0, np.zeros(3), np.zeros(3), np.eye(3))
        st.start(np.zeros(4))
        st.step(0.0, ref, True)
        st.estimator.reset()
        st.start(np.zeros(4))
        m = mission_for("eight", np.zeros(3))
        m.sample(1.0, ref)
        land_in_place(np.zeros(3), np.zeros(3), np.eye(3), 0.0, brake_s=1.0,
                      descent_speed_m_s=0.4, margin_m=0.05).sample(0.5, ref)
        json.dumps(self._state_obj())

    # -- links ---------------------------------------------------------------------------------
    def _on_imu_state(self, up: bool, reason: str) -> None:
        self.imu.on_state(up, reason)
        self.event("link", f"imu {'up' if up else 'down'}: {reason}")

    def _on_uc_state(self, up: bool, reason: str) -> None:
        self.uc.on_state(up, reason)
        self.event("link", f"uc {'up' if up else 'down'}: {reason}")
        if up and self.sup.state is State.DISARMED:
            self.uc.send_disarm()  # a known board state after (re)start

    # -- the tick ------------------------------------------------------------------------------
    def _tick(self, tick_index: int, expirations: int, t_ns: int) -> None:
        cpu0 = time.thread_time_ns()  # CPU time vs wall time tells preemption from work
        timing = self.timing
        timer = self.timer
        missed = expirations - 1
        if missed:
            timing.add_missed(missed)
        if timer.wakeups > 1:
            timing.add_period(timer.last_period_error_ns)
        t_s = (t_ns - self.t0_ns) * 1e-9
        try:
            self._control(t_s, t_ns, missed, tick_index)
        except Exception as exc:  # a bug: motors stopped, counted, loop alive
            self.internal_errors += 1
            self.sup.internal_error(t_s, f"{type(exc).__name__}: {exc}")
            self.rlog.log("tick", logging.ERROR, "exception in the tick: %r", exc)
            try:
                if self.sup.action is Action.STOP:
                    self.uc.send_spin(_ZERO4, t_ns)
                    self.uc.send_stop()
            except Exception:  # pragma: no cover - best effort
                pass
        if self.flightlog is not None:
            try:
                self._log_row(t_s, tick_index, missed, t_ns)
            except Exception as exc:
                self.log_failures += 1
                self.rlog.log("flightlog", logging.ERROR, "flight log row: %r", exc)
        self.sd.watchdog_due(t_ns)
        if self.phase_lock is not None:
            shift = self.phase_lock.adjustment()
            if shift:
                timer.shift(shift)
        loop = self._loop
        if t_ns >= self._next_tel_ns:
            self._next_tel_ns = max(self._next_tel_ns + self._tel_period_ns, t_ns)
            loop.call_soon(self._publish_state)
        if self.sup.events:
            loop.call_soon(self._publish_events)
        fl = self.flightlog
        if fl is not None and fl.auto_flush is False and fl.flush_due(t_ns):
            loop.call_soon(self._maybe_flush, t_ns)
        if self._exit_ticks >= 0:
            self._exit_ticks -= 1
            if self._exit_ticks < 0 and not self._done.done():
                self._done.set_result(None)
        c = time.monotonic_ns() - t_ns
        timing.add_compute(c, time.thread_time_ns() - cpu0)
        self._compute_prev_ns = c

    def _control(self, t_s: float, t_ns: int, missed: int, tick: int = 0) -> None:
        st = self.stack
        sup = self.sup
        h = self.health
        imu = self.imu
        fs = self.cfg.failsafe
        # -- inputs
        if imu.n_data != self._imu_seen:
            self._imu_seen = imu.n_data
            st.on_imu((imu.t_ns - self.t0_ns) * 1e-9, imu.alpha_rad, imu.wbar_rad_s,
                      imu.omega_B_rad_s)
            self._lat_imu_ns = imu.t_ns
            if self.phase_lock is not None:
                self.phase_lock.on_frame(t_ns - imu.t_ns)
            if self._spin_align:
                self._align_spin(tick)
        pose = self.mocap.take(t_ns)
        if pose is not None:
            m = self.mocap
            t_pose = (m.t_local_ns - self.t0_ns) * 1e-9
            good = True
            if sup.action is Action.BLIND:
                self._last_pose, self._last_pose_t_s = pose, t_pose  # for the recovery
            elif self.dr.active:
                # back after a gap: the estimator restarts from this pose with the
                # dead-reckoned velocity (on_mocap would refuse it: older than the seed)
                R = quat_to_R(pose.q_WB)
                st.estimator.seed(t_pose, pose.p_W, self.dr.v, R)
                self.dr.stop()
                self.mocap_reseeds += 1
                self.rates_from_pose.on_pose(t_pose, st.estimator.R_WB)
                self._lat_mocap_ns = m.t_arrival_ns
            else:
                good = st.on_mocap(t_pose, pose.p_W, pose.q_WB, True)
                if good:
                    self.rates_from_pose.on_pose(t_pose, st.estimator.R_WB)
                    self._lat_mocap_ns = m.t_arrival_ns
            if good:
                if m.t_arrival_ns - self._t_good_mocap_ns > 3 * 1e9 / st.params.rates.mocap_hz:
                    self._t_run_start_ns = m.t_arrival_ns
                self._t_good_mocap_ns = m.t_arrival_ns
        # -- health. After a stall of the loop itself (missed deadlines) the inputs of the
        # stall may still wait in the kernel's buffers, read only after this tick: their
        # ages count from the end of the stall (the overrun failsafe judges the stall).
        stall_ns = missed * self.timer.period_ns if missed else 0
        h.imu_age_s = max(0, t_ns - imu.t_ns - stall_ns) * 1e-9 if imu.n_data else math.inf
        h.mocap_age_s = (max(0, t_ns - self._t_good_mocap_ns - stall_ns) * 1e-9
                         if self._t_good_mocap_ns else math.inf)
        h.mocap_run_s = ((self._t_good_mocap_ns - self._t_run_start_ns) * 1e-9
                         if h.mocap_age_s <= fs.mocap_stale_s else 0.0)
        uc = self.uc
        h.uc_up = uc.up
        h.uc_status_age_s = (t_ns - uc.t_status_ns) * 1e-9 if uc.t_status_ns else math.inf
        h.uc_state = uc.state
        h.uc_write_age_s = (t_ns - uc.t_spin_ok_ns) * 1e-9 if uc.t_spin_ok_ns else math.inf
        h.missed = missed
        est = st.estimator
        p = est.p_W.tolist()
        vx, vy, vz = est.v_W.tolist()
        h.z_m = p[2]
        h.speed_m_s = math.sqrt(vx * vx + vy * vy + vz * vz)
        h.tilt_rad = math.acos(max(-1.0, min(1.0, float(est.R_WB[2, 2]))))
        wx, wy, wz = est.omega_B.tolist()
        h.rate_rad_s = math.sqrt(wx ** 2 + wy ** 2 + wz ** 2)
        h.finite = math.isfinite(h.z_m + h.speed_m_s + h.tilt_rad + (p[0] + p[1]))
        if not sup.action.flying:
            h.nonfinite = False
            h.saturated = False
            h.position_error_m = 0.0
            h.reference_done = False
        # -- decide
        sup.update(t_s, h)
        act = sup.action
        if act is not self._prev_action:
            self._enter(act, self._prev_action, t_s, t_ns)
            self._prev_action = act
        if sup.flight_ended:
            sup.flight_ended = False
            self._loop.call_soon(self._end_flight)
        # -- act
        spin_due = self.spin_sampler.due(t_s)
        tilt_due = self.tilt_sampler.due(t_s)
        self._spin_sent = self._tilt_sent = 0
        if act.flying:
            if act is Action.BLIND or h.mocap_age_s > self._dr_after_s:
                self._dead_reckon(t_s)
            if h.imu_age_s > self._gyro_after_s:
                self._substitute_imu(t_s, h)
            self.phase = self.plan.sample(t_s - self.plan_t0_s, self.ref)
            h.reference_done = t_s - self.plan_t0_s >= self.plan.duration_s
            out = st.step(t_s, self.ref, tilt_due)
            cout = out.control
            wc, ac = out.wbar_cmd_rad_s.tolist(), out.alpha_cmd_rad.tolist()
            # summed in numpy's order for 4 elements (0 + w0 + w1 + w2 + w3)
            finite = math.isfinite((0.0 + wc[0] + wc[1] + wc[2] + wc[3])
                                   + (0.0 + ac[0] + ac[1] + ac[2] + ac[3]))
            h.nonfinite = (not finite) or bool(cout.saturation & SAT_NONFINITE)
            h.saturated = bool(cout.saturation & _SAT_TRACKING)
            ex, ey, ez = e = cout.e_P_W.tolist()
            h.position_error_m = math.sqrt(ex * ex + ey * ey + ez * ez)
            if finite:  # otherwise the last finite command is sent again
                self._cmd_wbar = wc
                self._cmd_alpha = ac
            self._send_commands(spin_due, tilt_due, self._cmd_wbar, self._cmd_alpha, t_ns)
            if self.phase == self.scenario and act is Action.MISSION:
                self.flight.add(t_s, e, cout.e_R.tolist())
        elif act is Action.IDLE:
            self._send_commands(spin_due, tilt_due, _ZERO4, _ZERO4, t_ns)
        elif act is Action.STOP:
            if t_ns >= self._next_stop_ns:
                self._next_stop_ns = t_ns + _STOP_REPEAT_NS
                uc.send_stop()
        if tilt_due:  # a cheap, low-rate check: a UC_STATUS cut short by a board reset
            uc.flush_if_idle(t_ns, _UC_IDLE_FLUSH_NS)
        if not self._ready_sent and uc.up and imu.up:
            self._ready_sent = True
            self.sd.ready("links up, Zenoh open")
            self.event("ready", "both links up and the Zenoh session open")

    def _align_spin(self, tick: int) -> None:
        """Count which tick parity the IMU frames are consumed on; every 250 frames, put
        the spin sampler's grid just before the ticks of the winning parity (>= 80 %).

        Sampler times: tick n wakes at t = d + n dt + lateness (d: timer start minus the
        daemon's t0, lateness >= 0), so a grid point d + (q - 1/2) dt + k 2 dt fires on
        the ticks of parity q. A re-phase makes one spin interval 2 or 6 ms: harmless
        against the board's 100 ms timeout."""
        c = self._imu_parity
        c[tick & 1] += 1
        n = c[0] + c[1]
        if n < 250:
            return
        q = 0 if c[0] >= 0.8 * n else 1 if c[1] >= 0.8 * n else -1
        c[0] = c[1] = 0
        if q < 0 or q == self._spin_parity or self.timer is None:
            return
        dt = 1.0 / self.cfg.daemon.rate_hz
        d = (self.timer.start_ns - self.t0_ns) * 1e-9
        phase = (d + (q - 0.5) * dt) % (2 * dt)
        self.spin_sampler = RateSampler(self.stack.params.rates.spin_link_hz, phase_s=phase)
        self._spin_parity = q
        self.spin_rephases += 1

    def _send_commands(self, spin_due: bool, tilt_due: bool, wbar, alpha, t_ns: int) -> None:
        """SPIN_CMD and/or TILT_CMD as due; both due: one write for the two frames."""
        if spin_due:
            if tilt_due:
                s_ok, t_ok = self.uc.send_spin_tilt(wbar, alpha, t_ns)
                self._tilt_sent = 1 if t_ok else -1
                self._spin_sent = self._spin_written(s_ok)
            else:
                self._spin_sent = self._send_spin(wbar, t_ns)
        elif tilt_due:
            self._tilt_sent = 1 if self.uc.send_tilt(alpha) else -1

    def _send_spin(self, wbar, t_ns: int) -> int:
        return self._spin_written(self.uc.send_spin(wbar, t_ns))

    def _spin_written(self, ok: bool | None) -> int:
        """1 and the input-to-command latencies if the SPIN_CMD was written, else -1."""
        if not ok:
            return -1
        t_sent = time.monotonic_ns()
        timing = self.timing
        if self._lat_imu_ns:
            timing.add_latency("imu", t_sent - self._lat_imu_ns)
            self._lat_imu_ns = 0
        if self._lat_mocap_ns:
            timing.add_latency("mocap", t_sent - self._lat_mocap_ns)
            self._lat_mocap_ns = 0
        return 1

    def _substitute_imu(self, t_s: float, h: Health) -> None:
        """The IMU is late: body rates from the poses, tilt angles from the servo model.

        A frozen alpha measurement would make the Smith predictor integrate a mismatch
        that is not there, and the loop diverges within half a second (offline realistic
        loop, 0.5 s stall: diverged at 0.4 s with the last measurement held; roll std
        0.009 rad with the model's delayed output, y_d of Fig. 11, in its place).
        """
        st = self.stack
        if h.mocap_age_s <= self._dr_after_s:
            st.estimator.on_gyro(t_s, self.rates_from_pose.omega_B_rad_s)
        sm = st.smith
        # y_d, the delayed model output of the Smith predictor
        y_d = sm.delayed_model_alpha_rad if sm is not None else None
        st.alpha_meas_rad[:] = y_d if y_d is not None else st.out.alpha_des_rad
        self.imu_substituted_ticks += 1

    def _dead_reckon(self, t_s: float) -> None:
        """No pose for a while: the estimate comes from the DeadReckoner (gyros, (24))."""
        st = self.stack
        dr = self.dr
        if not dr.active:
            st.estimator.fill(t_s, self.x)  # extrapolated over the gap so far (< 13 ms)
            dr.start(t_s, self.x.p_W, self.x.v_W, self.x.R_WB)
        else:
            dr.advance(t_s, st.estimator.omega_B, st.controller.model.p_ddot_W)
        st.estimator.seed(t_s, dr.p, dr.v, dr.R)

    def _enter(self, act: Action, prev: Action, t_s: float, t_ns: int) -> None:
        """Entry work of an action (frames, references, estimates)."""
        uc = self.uc
        fs = self.cfg.failsafe
        st = self.stack
        if act is Action.OFF:
            uc.send_disarm()
            self._close_log()
        elif act is Action.IDLE:
            if prev is Action.OFF:
                self._open_log()
                # ARM opens the board's 100 ms command window: a SPIN_CMD follows at once
                uc.send_arm()
                uc.send_spin(_ZERO4, t_ns)
            self.plan = None
            self.phase = ""
        elif act is Action.STOP:
            uc.send_spin(_ZERO4, t_ns)
            uc.send_stop()
            self._next_stop_ns = t_ns + _STOP_REPEAT_NS
        elif act is Action.BLIND:
            self._dead_reckon(t_s)
            dr = self.dr
            # no hold at the end: the blind landing cannot see the ground, it stops there
            self._set_plan(land_in_place(dr.p, dr.v, dr.R, self.sup.home_z_m,
                                         brake_s=fs.brake_s,
                                         descent_speed_m_s=fs.descent_speed_m_s,
                                         margin_m=fs.touchdown_margin_m, hold_s=0.0), t_s)
        elif act is Action.LAND:
            if prev is Action.BLIND and self._last_pose is not None:
                # mocap is back: continue from the last pose, with the dead-reckoned speed
                pose = self._last_pose
                st.estimator.seed(self._last_pose_t_s, pose.p_W, self.dr.v,
                                  quat_to_R(pose.q_WB))
                self.dr.stop()
                self.mocap_reseeds += 1
                self._last_pose = None
            st.estimator.fill(t_s, self.x)
            # mocap sees the ground: descend to the take-off height, landed() stops the motors
            self._set_plan(land_in_place(self.x.p_W, self.x.v_W, self.x.R_WB,
                                         self.sup.home_z_m, brake_s=fs.brake_s,
                                         descent_speed_m_s=fs.descent_speed_m_s,
                                         margin_m=0.0), t_s)
        if not act.flying:
            self.dr.stop()
        self.sd.status(f"{self.sup.state.name} {act.name}")

    def _set_plan(self, plan_: Mission, t_s: float) -> None:
        self.plan = plan_
        self.plan_t0_s = t_s

    # -- after the tick ------------------------------------------------------------------------
    def _log_row(self, t_s: float, tick: int, missed: int, t_ns: int) -> None:
        """One row in logrow.GROUPS order, built as one tuple for one struct.pack_into in
        FlightLog.append (plain floats from tolist(): no numpy scalar per column)."""
        st = self.stack
        sup = self.sup
        act = sup.action
        est = st.estimator
        h = self.health
        dc = self.imu.decoder.counters
        ec = est.counters
        uc = self.uc
        head = (t_s, tick, sup.state, act, _PHASE_CODES.get(self.phase, -1))
        tail = (self._spin_sent, self._tilt_sent, self.timer.last_period_error_ns * 1e-3,
                missed, self._compute_prev_ns * 1e-3, h.imu_age_s * 1e3, h.mocap_age_s * 1e3,
                dc.ok, dc.crc_errors, dc.lost, ec.accepted, ec.rejected + self.mocap.n_rejected,
                uc.frames_sent, uc.state, sup.failsafe_events, self.param_gen)
        if act.flying:
            x = st.x
            out = st.out
            c = out.control
            ref = self.ref
            self.flightlog.append(t_ns, (
                *head, *x.p_W.tolist(), *x.v_W.tolist(), *rpy_from_rows(x.R_WB.tolist()),
                *est.omega_B.tolist(), *ref.p_W.tolist(), *ref.v_W.tolist(),
                *rpy_from_rows(ref.R_WD.tolist()), *c.e_P_W.tolist(), *c.e_R.tolist(),
                *st.alpha_meas_rad.tolist(), *out.alpha_des_rad.tolist(), *self._cmd_alpha,
                *st.wbar_meas_rad_s.tolist(), *self._cmd_wbar, c.H, c.saturation, *tail))
        else:
            self.flightlog.append(t_ns, (
                *head, *est.p_W.tolist(), *est.v_W.tolist(),
                *rpy_from_rows(est.R_WB.tolist()), *est.omega_B.tolist(), *_NAN15,
                *st.alpha_meas_rad.tolist(), *_NAN4, *self._cmd_alpha,
                *st.wbar_meas_rad_s.tolist(), *_ZERO4, *_NAN2, *tail))

    def _maybe_flush(self, t_ns: int) -> None:
        fl = self.flightlog
        if fl is None:
            return
        try:
            fl.maybe_flush(t_ns)
        except OSError as exc:
            self.log_failures += 1
            self.rlog.log("flightlog", logging.ERROR, "flight log write failed: %s", exc)
            self._close_log()

    def _open_log(self) -> None:
        lc = self.cfg.log
        if not lc.enabled or self.flightlog is not None:
            return
        stamp = time.strftime("%Y%m%d-%H%M%S", time.gmtime())
        path = Path(lc.dir) / f"{self.cfg.daemon.vehicle}-{stamp}-{os.getpid()}.mcap"
        n = 1
        while path.exists():
            n += 1
            path = path.with_name(f"{self.cfg.daemon.vehicle}-{stamp}-{os.getpid()}-{n}.mcap")
        try:
            Path(lc.dir).mkdir(parents=True, exist_ok=True)
            self.flightlog = FlightLog(str(path), logrow.COLUMNS,
                                       flush_period_s=lc.flush_period_s,
                                       rate_hz=self.cfg.daemon.rate_hz, auto_flush=False,
                                       metadata={"vehicle": self.cfg.daemon.vehicle,
                                                 "config": self.cfg.source,
                                                 "params_toml": params_to_toml(self.params)})
        except (OSError, ValueError) as exc:
            self.log_failures += 1
            self.event("error", f"flight log not opened: {exc}")
            return
        self.log_path = str(path)
        self.event("log", f"flight log {path}")

    def _close_log(self) -> None:
        fl, self.flightlog = self.flightlog, None
        if fl is not None:
            try:
                fl.close()
            except OSError as exc:
                self.log_failures += 1
                self.event("error", f"flight log close failed: {exc}")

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
            self._publish("state", self._state_obj())
        self._log_input_errors()

    def _log_input_errors(self) -> None:
        """Bad input is counted in the tick and told here, at most once per rate_limit_s."""
        dc = self.imu.decoder.counters
        uc = self.uc
        now = (dc.crc_errors + dc.resyncs + dc.lost + dc.bad_payload,
               self.mocap.n_rejected + self.stack.estimator.counters.rejected,
               uc.frames_failed + uc.encode_refused + uc.decoder.counters.crc_errors,
               self.services.rejected + self._inbox_dropped())
        last = self._err_last or now
        self._err_last = now
        if now[0] > last[0]:
            self.rlog.log("imu-errors", logging.WARNING, "IMU link: %s",
                          {k: v for k, v in dc.as_dict().items() if v and k != "ok"})
        if now[1] > last[1]:
            self.rlog.log("mocap-errors", logging.WARNING, "mocap refused: %s (last: %s)",
                          {k: v for k, v in self.mocap.rejected.items() if v},
                          self.mocap.last_error)
        if now[2] > last[2]:
            self.rlog.log("uc-errors", logging.WARNING,
                          "uC link: %d frames not written, %d refused, %d CRC errors in",
                          uc.frames_failed, uc.encode_refused, uc.decoder.counters.crc_errors)
        if now[3] > last[3]:
            self.rlog.log("zenoh-errors", logging.WARNING, "Zenoh requests refused: %d (%s)",
                          now[3], self.services.last_reason)

    def _publish_events(self) -> None:
        evs, self.sup.events = self.sup.events, []
        for ev in evs:
            log.info("event %s: %s [%s]", ev.kind, ev.detail, ev.state)
            if self._pubs:
                self._publish("event", {"t_s": ev.t_s, "kind": ev.kind, "detail": ev.detail,
                                        "state": ev.state})

    def _state_obj(self) -> dict:
        st = self.stack
        sup = self.sup
        flying = sup.action.flying
        est = st.estimator
        x = st.x
        h = self.health
        c = st.out.control
        imu_c = self.imu.counters()
        imu_c["up"] = self.imu.up
        imu_c["substituted_ticks"] = self.imu_substituted_ticks
        uc_c = self.uc.counters()
        uc_c["up"] = self.uc.up
        uc_c["state"] = _UC_STATE_NAMES.get(self.uc.state, "UNKNOWN")
        uc_c["spin_rephases"] = self.spin_rephases
        return {
            "t_s": self._now_s(),
            "state": sup.state.name,
            "action": sup.action.name,
            "phase": self.phase,
            "p_W": (x.p_W if flying else est.p_W).tolist(),
            "v_W": (x.v_W if flying else est.v_W).tolist(),
            "rpy": list(rpy_from_R(x.R_WB if flying else est.R_WB)),
            "omega_B": est.omega_B.tolist(),
            "p_d_W": self.ref.p_W.tolist() if flying else None,
            "e_P_W": c.e_P_W.tolist() if flying else None,
            "e_R": c.e_R.tolist() if flying else None,
            "alpha": st.alpha_meas_rad.tolist(),
            "alpha_cmd": list(self._cmd_alpha),
            "wbar": st.wbar_meas_rad_s.tolist(),
            "wbar_cmd": list(self._cmd_wbar) if flying else list(_ZERO4),
            "H": c.H if flying else None,
            "saturation": c.saturation if flying else 0,
            "loop": self.timing.last_second(),
            "links": {"imu": imu_c, "uc": uc_c},
            "mocap": {"accepted": est.counters.accepted,
                      "rejected": est.counters.rejected + self.mocap.n_rejected,
                      "rejected_by_reason": dict(
                          self.mocap.rejected, nonfinite=est.counters.rejected_nonfinite,
                          estimator_out_of_order=est.counters.rejected_out_of_order,
                          jump=est.counters.rejected_jump,
                          estimator_invalid=est.counters.rejected_invalid),
                      "age_ms": h.mocap_age_s * 1e3, "reseeded": self.mocap_reseeds,
                      "dead_reckoning": self.dr.active},
            "faults": sorted(f.value for f in sup.faults),
            "failsafe_events": sup.failsafe_events,
            "zenoh_rejected": self.services.rejected + self._inbox_dropped(),
            "refused": self.services.refused,
            "param_gen": self.param_gen,
            "internal_errors": self.internal_errors,
            "gc": self.gc_watch.report(),
            "log_path": self.log_path,
        }

    def _inbox_dropped(self) -> int:
        inbox = getattr(self, "_inbox", None)
        return inbox.dropped if inbox is not None else 0

    def _end_flight(self) -> None:
        """A flight ended (landed, failsafe stop, kill): publish its summary."""
        s = self.summary()
        self.last_summary = s
        if self._pubs:
            self._publish("summary", s)
        self.event("summary", f"{s['scenario']}: {s['duration_s']:.1f} s, mean error "
                              f"{s['position_error_m']['mean']:.4f} m")

    def summary(self) -> dict:
        fl = self.flight
        start = fl.start_counts
        dc = self.imu.decoder.counters
        est = self.stack.estimator
        rep = self.timing.report(flight=True)
        s = {"scenario": fl.scenario, "duration_s": self._now_s() - fl.t_start_s}
        s.update(fl.errors())
        s.update({
            "loop_period_error_us": rep["loop_period_error_us"],
            "tick_compute_us": rep["tick_compute_us"],
            "tick_cpu_us": rep["tick_cpu_us"],
            "deadline_misses": rep["deadline_misses"],
            "imu_frames": {"ok": dc.ok - start.get("imu_ok", 0),
                           "imu_data": self.imu.n_data - start.get("imu_data", 0),
                           "crc_errors": dc.crc_errors - start.get("imu_crc", 0),
                           "lost": dc.lost - start.get("imu_lost", 0)},
            "uc_frames_sent": self.uc.frames_sent - start.get("uc_sent", 0),
            "mocap_samples": {
                "accepted": est.counters.accepted - start.get("mocap_acc", 0),
                "rejected": (est.counters.rejected + self.mocap.n_rejected
                             - start.get("mocap_rej", 0))},
            "failsafe_events": self.sup.failsafe_events - start.get("failsafe", 0),
            "faults": sorted(f.value for f in self.sup.faults),
            "final_state": self.sup.state.name,
            "log_path": self.log_path,
            "latency_us": rep["latency_us"],
            "gc": self.gc_watch.report(),
            "imu_phase": self._phase_report(),
        })
        return s

    def _phase_report(self) -> dict:
        pl = self.phase_lock
        if pl is None:
            return {"locked": False}
        return {"locked": True, "target_us": pl.target_ns / 1e3, "shifts": pl.shifts,
                "shifted_us": pl.shifted_ns / 1e3,
                "lag_median_us": None if pl.last_median_ns < 0 else pl.last_median_ns / 1e3}

    # -- between ticks: services' host interface ------------------------------------------------
    def _on_query(self, query) -> None:
        key = str(query.key_expr)
        root = self.keys.root + "/"
        path = key[len(root):] if key.startswith(root) else key

        def reply(obj, _q=query, _key=key) -> None:
            try:
                _q.reply(_key, json.dumps(_clean(obj), default=_json_default))
            except Exception as exc:  # a wildcard key cannot be replied on, session closing
                self.query_reply_errors += 1
                self.rlog.log("reply", logging.WARNING, "reply on %s failed: %r", _key, exc)
            finally:
                _q.drop()

        if path == "telemetry/summary":
            reply(self.last_summary if self.last_summary is not None else
                  {"ok": False, "reason": "no flight has ended yet"})
            return
        payload = query.payload.to_bytes() if query.payload is not None else None
        try:
            self.services.handle(path, payload, reply)
        except Exception as exc:  # a bug in a handler must not end the loop
            self.internal_errors += 1
            self.rlog.log("service", logging.ERROR, "handling %s: %r", path, exc)
            reply({"ok": False, "reason": f"internal error: {type(exc).__name__}: {exc}"})
        if path.startswith(("cmd/", "param/set")) and self.services.last_reason:
            self.rlog.log("svc-" + path, logging.INFO, "%s: %s", path, self.services.last_reason)
            self.services.last_reason = ""

    def apply_params(self, changes: dict) -> tuple[bool, str]:
        """param/set: all changes at this tick boundary, or none."""
        disarmed = self.sup.state is State.DISARMED
        try:
            new, keys_ = plan(self.params, changes, live_only=not disarmed)
            if disarmed:
                check_against_params(self.cfg, new)
            rebuild = disarmed and any(not is_live(k) for k in keys_)
            prep = prepare(self.stack, self.params, new, keys_, rebuild=rebuild)
        except ParamError as exc:
            return False, str(exc)
        prep.commit(self.stack, self._install_stack)
        self.params = new
        self.param_gen += 1
        self.event("param", f"generation {self.param_gen}: {', '.join(keys_)}"
                            + (" (controller rebuilt)" if rebuild else ""))
        return True, ""

    def save_path(self, requested: str | None) -> tuple[str | None, str]:
        d = self.cfg.daemon
        default = d.params_save or d.params
        if not default:
            return None, "no params file configured ([daemon] params or params_save)"
        if requested is None:
            return default, ""
        req = Path(requested)
        if not req.is_absolute() or req.suffix != ".toml":
            return None, f"path {requested!r}: must be an absolute path ending in .toml"
        allowed = Path(default).resolve().parent
        if req.resolve().parent != allowed:
            return None, f"path {requested!r}: only files in {allowed} may be written"
        return str(req), ""

    def run_blocking(self, fn) -> None:
        self.executor.submit(fn)

    def command(self, name: str, args: dict) -> tuple[bool, str]:
        t_s = self._now_s()
        sup = self.sup
        if name == "status":
            return True, ""
        if name == "arm":
            ok, why = sup.arm(t_s, self.health)
        elif name == "disarm":
            ok, why = sup.disarm(t_s)
        elif name == "kill":
            ok, why = sup.kill(t_s)
        elif name == "fly":
            ok, why = self._cmd_fly(t_s, args)
        elif name == "land":
            ok, why = self._cmd_land(t_s)
        else:  # pragma: no cover - services checks the names
            return False, f"unknown command {name!r}"
        self.event("cmd", f"{name}: {'ok' if ok else 'refused'}{': ' + why if why else ''}")
        return ok, why

    def _cmd_fly(self, t_s: float, args: dict) -> tuple[bool, str]:
        sup = self.sup
        why = sup.fly_check(self.health)
        if why:
            return False, why
        scenario = args["scenario"]
        if scenario not in MISSION_SCENARIOS:
            return False, f"scenario {scenario!r}: one of {', '.join(MISSION_SCENARIOS)}"
        mc = self.cfg.mission
        dur = args.get("duration_s")
        if dur is not None and dur > mc.max_duration_s:
            return False, (f"duration_s = {dur} s is above mission.max_duration_s = "
                           f"{mc.max_duration_s} s")
        att = None
        if args.get("attitude") is not None:
            if scenario != "hover":
                return False, "attitude applies to the hover scenario only"
            try:
                att = parse_attitude(args["attitude"])
            except ValueError as exc:
                return False, str(exc)
        start = self.stack.estimator.p_W.copy()
        try:
            mission = mission_for(scenario, start, height_m=mc.height_m, idle_s=mc.idle_s,
                                  takeoff_s=mc.takeoff_s, settle_s=mc.settle_s,
                                  ramp_s=mc.ramp_s, duration_s=dur, attitude=att,
                                  land_s=mc.land_s)
        except ValueError as exc:
            return False, str(exc)
        ok, why = sup.fly(t_s, self.health)
        if not ok:
            return ok, why
        self.scenario = scenario
        self.hover_p_W = start + np.array([0.0, 0.0, mc.height_m])
        st = self.stack
        st.start()  # (27) and the Smith predictor from the measured tilt angles
        self.ref = Reference()
        self._set_plan(mission, self._now_s())
        self.timing.start_flight()
        self.flight.reset(scenario, t_s)
        dc = self.imu.decoder.counters
        est = st.estimator
        self.flight.start_counts = {
            "imu_ok": dc.ok, "imu_data": self.imu.n_data, "imu_crc": dc.crc_errors,
            "imu_lost": dc.lost,
            "uc_sent": self.uc.frames_sent, "mocap_acc": est.counters.accepted,
            "mocap_rej": est.counters.rejected + self.mocap.n_rejected,
            "failsafe": sup.failsafe_events}
        return True, ""

    def _cmd_land(self, t_s: float) -> tuple[bool, str]:
        sup = self.sup
        if sup.state is State.FLYING and self.phase in _LANDING_PHASES:
            return True, "already landing"
        ok, why = sup.land(t_s)
        if not ok or sup.state is not State.FLYING:
            return ok, why
        if self.phase == "idle":  # still on the ground: end the mission here
            self._set_plan(Mission([("landed", Hold(self.ref.p_W.copy(), np.eye(3), 1.0))]),
                           t_s)
        else:
            self._set_plan(return_and_land(self.ref, self.hover_p_W, self.sup.home_z_m,
                                           return_s=self.cfg.mission.ramp_s,
                                           land_s=self.cfg.mission.land_s), t_s)
        return True, ""

    # -- signals and shutdown ------------------------------------------------------------------
    def _on_signal(self, name: str) -> None:
        t_s = self._now_s()
        sup = self.sup
        if sup.shutting_down:
            self.event("shutdown", f"second {name}: motors stopped, exiting")
            if sup.state is not State.KILLED:
                sup.kill(t_s, f"second {name}")
            self._exit_ticks = max(self._exit_ticks, 3)
            return
        self.sd.stopping(f"{name}: {'landing' if sup.action.flying else 'exiting'}")
        was_flying = sup.state is State.FLYING
        sup.request_shutdown(t_s)
        if was_flying and self.phase not in _LANDING_PHASES:
            fs = self.cfg.failsafe
            self._set_plan(land_in_place(self.ref.p_W, self.ref.v_W, self.ref.R_WD,
                                         sup.home_z_m, brake_s=fs.brake_s,
                                         descent_speed_m_s=fs.descent_speed_m_s,
                                         margin_m=0.0), t_s)
        self.event("shutdown", f"{name} in {sup.state.name}: "
                               + ("landing first" if sup.action.flying else "exiting"))
        self._watch_shutdown()

    def _watch_shutdown(self) -> None:
        """Poll (10 Hz, on the loop) until the supervisor allows the exit."""
        if self.sup.shutdown_done:
            if self._exit_ticks < 0:
                self._exit_ticks = 5  # let DISARM / STOP frames reach the wire
            return
        self._loop.call_later(0.1, self._watch_shutdown)

    def _shutdown(self) -> None:
        self.sd.stopping("shutting down")
        self.gc_watch.remove()
        self.cpu_latency.release()
        if self.timer is not None:
            self.timer.close()
        self._publish_events()
        self._close_log()
        for link in (self.imu_link, self.uc_link):
            if link is not None:
                link.close()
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
        log.info("stopped (%s)", self.sup.state.name)


_UC_STATE_NAMES = {0: "DISARMED", 1: "ARMED", 2: "STOPPED_TIMEOUT", 3: "STOPPED_CMD"}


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
