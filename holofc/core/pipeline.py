"""The flight core: everything the vehicle computes between input bytes and command bytes.

One object, one step per tick, no clock, port or socket (ARCHITECTURE.md, "one flight
core, every clock"). The caller gathers what arrived since the last tick into a
CoreInput (serial reads and Zenoh samples with their arrival times, link state changes,
ground requests) and calls

    out = core.step(t_ns, tick, missed, inp)

with the tick's time on the caller's clock (CLOCK_MONOTONIC in the daemon, a virtual
clock in lockstep and offline), the timer's tick index and the deadlines missed before
it. The CoreOutput says what to do: bytes for the uC link, replies to requests, events,
the flight-log row and when to open or close the log, when telemetry is due, how far to
move the tick's phase. Per tick, in this order:

  links     link state changes (a reopened port forgets its partial frame)
  inputs    IMU and uC bytes through the decoders; poses through the mocap checks into
            the estimator (FlightStack.on_imu / on_mocap)
  health    ages, link states, the estimate -> Health
  requests  ground commands and parameter transactions, decided on this tick's health
            (a parameter set takes effect here, at one tick boundary, or not at all)
  decide    Supervisor.update -> the Action, and its entry work
  act       reference (mission / landing), dead reckoning and IMU substitution when an
            input is missing, FlightStack.step -> SPIN_CMD (250 Hz) / TILT_CMD (servo
            rate), or ARM / STOP
  after     the log row, the phase lock

The same object flies in the daemon (holofc.daemon.loop, real time), in lockstep with
the emulated boards (holofc.sim.lockstep: tests, fault campaigns, `holofc demo
--lockstep`), in the offline simulator and in `holofc replay`, which feeds it the inputs a
flight log recorded. Given the same inputs it produces the same outputs, bit for bit.

The stages live in their modules: holofc.core.inputs (links, poses, missing inputs),
holofc.core.health, holofc.core.requests (GroundRequests: commands, parameter
transactions, shutdown), holofc.core.flights (FlyJobs: cmd/fly, trajectory checks),
holofc.core.report (summary, telemetry/state), holofc.core.row (the log row); CoreInput
and CoreOutput are holofc.core.inout's. The parts that have state of their own
(requests, flights) are objects of their own; the rest are functions of the core.

Seams: core.step is an attribute (run_step, bound at construction) that a measuring
wrapper may replace (holofc.tickcount does); the class has no instance dict, so
nothing else is patched onto an instance.
"""

from __future__ import annotations

import math

import numpy as np

from holofc.control.mission import Mission
from holofc.control.servo_adapt import ServoPreflightIdent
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
from holofc.core import corestate, report
from holofc.core.flights import FlyJobs
from holofc.core.health import board_inputs, integrity_health, update_health_py
from holofc.core.inout import CoreInput, CoreOutput
from holofc.core.inputs import (
    ImuStandIn,
    align_spin,
    dead_reckon,
    imu_returned,
    on_link,
    on_pose,
    reacquire,
    substitute_imu,
)
from holofc.core.requests import GroundRequests
from holofc.core.row import open_log, row
from holofc.daemon.config import DaemonConfig, check_against_params
from holofc.daemon.links import DeadReckoner, ImuInput, MocapInput, RateFromPose, UcLink
from holofc.daemon.phase import ImuPhaseLock
from holofc.daemon.reference import land_in_place
from holofc.daemon.services import CheckWorker
from holofc.daemon.supervisor import (
    _UC_ARMED,
    _UC_KILLED,
    Action,
    Event,
    Health,
    State,
    Supervisor,
)
from holofc.daemon.telemetry import FlightStats
from holofc.model.actuators import RateSampler
from holofc.params import Params
from holofc.slotstate import Slotted, get_state, set_state

try:    # the supervisor's quiet tick, compiled (used where the compiled Stack is)
    from holofc._native import sup_quiet as _sup_quiet_c
except ImportError:     # not built: stack._c is None, Supervisor.update runs
    _sup_quiet_c = None

__all__ = ["FlightCore"]

_SAT_TRACKING = SAT_SPIN_LOW | SAT_SPIN_HIGH | SAT_TILT_RATE | SAT_RANK
_ZERO4 = [0.0, 0.0, 0.0, 0.0]
_STOP_REPEAT_NS = 100_000_000      # STOP again every 0.1 s while stopped (a lost frame)
_UC_IDLE_FLUSH_NS = 20_000_000     # give up a cut UC_STATUS after 20 ms of silence
_SHUTDOWN_EXIT_TICKS = 5           # after the exit is allowed: DISARM / STOP reach the wire
# members the tick compares with, bound once (State.X is ~0.14 us on CPython 3.11)
_BLIND, _MISSION = Action.BLIND, Action.MISSION


class FlightCore(Slotted):
    """The vehicle's decisions and computations for one tick at a time (module doc)."""

    # in slots: read every tick, and pickled at every log open (holofc.slotstate). No
    # instance dict: what a test or the tick counter changes goes through a seam, the
    # step slot (module doc) or the parts' own objects
    __slots__ = ("cfg", "params", "t0_ns", "period_ns", "sup", "health", "imu", "uc", "mocap",
                 "flight", "requests", "flights", "stack", "_spin_align", "spin_sampler",
                 "_imu_parity", "_spin_parity", "spin_rephases", "tilt_sampler",
                 "rates_from_pose", "_dr_after_s", "_gyro_after_s", "_mocap_period_ns", "ref",
                 "x", "plan", "plan_t0_s", "phase", "scenario", "hover_p_W", "param_gen",
                 "last_summary", "internal_errors", "last_internal_error", "logging",
                 "phase_lock", "dr", "mocap_reseeds", "mocap_reacquired", "mocap_jumps",
                 "_t_pose_seen_ns", "imu_substituted_ticks", "imu_standin", "ticks", "t_s",
                 "_tx", "_exited",
                 "_out", "_prev_action", "_imu_seen", "_lat_imu_ns", "_lat_mocap_ns",
                 "_t_good_mocap_ns", "_t_run_start_ns", "_cmd_wbar", "_cmd_alpha",
                 "_spin_sent", "_tilt_sent", "_last_pose", "_next_stop_ns", "_next_tel_ns",
                 "_tel_period_ns", "_ready_sent", "_exit_ticks", "_w2_hover", "_vol_lo",
                 "_vol_hi", "_uc_status_seen", "servo_ident", "step")
    # stages kept in their modules, bound as methods (holofc.tickcount counts them by
    # these names; tests/test_native_stack.py calls the readable health and row)
    _on_pose, _update_health_py, _row = on_pose, update_health_py, row

    def __init__(self, cfg: DaemonConfig, params: Params, *, t0_ns: int = 0,
                 check_worker: CheckWorker | None = None):
        check_against_params(cfg, params)
        self.cfg = cfg
        self.params = params
        self.t0_ns = t0_ns
        self.period_ns = round(1e9 / cfg.daemon.rate_hz)
        self.sup = Supervisor(cfg.failsafe)
        self.health = Health()
        self._uc_status_seen = None     # the UC_STATUS _board_inputs read last
        self.imu = ImuInput()
        self.uc = UcLink()
        self.uc.write = self._queue_tx
        self.mocap = MocapInput()
        self.flight = FlightStats()
        # commands, parameter transactions (check_worker: where in-flight sets are checked)
        self.requests = GroundRequests(self, check_worker)
        self.flights = FlyJobs(self)           # cmd/fly: scenarios, trajectory checks
        # the pre-takeoff servo identification of this arming (servo_adapt), or None
        self.servo_ident: ServoPreflightIdent | None = None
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
        self.last_summary: dict | None = None
        self.internal_errors = 0
        self.last_internal_error = ""
        self.logging = False               # a flight log is open (rows are produced)
        dc = cfg.daemon
        self.phase_lock = (ImuPhaseLock(self.period_ns, round(dc.imu_phase_target_us * 1e3),
                                        round(dc.imu_phase_max_step_us * 1e3))
                           if dc.imu_phase_lock and self._spin_align else None)
        self.dr = DeadReckoner()
        self.mocap_reseeds = 0             # a pose accepted after dead reckoning bridged a gap
        self.mocap_reacquired = 0          # estimator restarted on the ground (_reacquire)
        self.mocap_jumps = 0               # re-anchored on mocap in flight (-> landing)
        self._t_pose_seen_ns: int | None = None  # arrival of the last pose MocapInput passed
        self.imu_substituted_ticks = 0     # ticks flown on pose rates and modelled tilts
        self.imu_standin = ImuStandIn()    # softer attitude gains while substituted
        self.ticks = 0
        self.t_s = 0.0                     # time of the current / last tick
        self._tx = bytearray()            # this tick's frames for the uC link
        self._exited = False
        self._out = CoreOutput()
        self._prev_action = Action.OFF
        self._imu_seen = 0
        self._lat_imu_ns = 0
        self._lat_mocap_ns = 0
        self._t_good_mocap_ns: int | None = None   # arrival of the last accepted pose
        self._t_run_start_ns = 0
        self._cmd_wbar = [0.0] * 4
        self._cmd_alpha = [0.0] * 4
        self._spin_sent = 0
        self._tilt_sent = 0
        self._last_pose = None
        self._next_stop_ns = 0
        self._next_tel_ns = 0
        self._tel_period_ns = int(1e9 / dc.telemetry_hz)
        self._ready_sent = False
        self._exit_ticks = -1
        # the tick: run_step, or a wrapper of it (holofc.tickcount measures through it)
        self.step = self.run_step

    # -- configuration -------------------------------------------------------------------
    def _install_stack(self, stack: FlightStack) -> None:
        self.stack = stack
        si = getattr(self, "servo_ident", None)
        if si is not None and si.ok:  # a new parameter set flies the identified servo too
            stack.apply_servo_ident(si.result["k"], si.result["delay_s"])
        r = stack.params.rates
        # SPIN_CMD on the ticks right after an IMU frame (both 250 Hz, every other tick at
        # 500 Hz): the spin command then answers the newest gyro reading ~1 ms after it
        # arrived instead of up to 4 ms; only when the rates allow it (_align_spin)
        self._spin_align = (math.isclose(r.spin_link_hz, r.imu_hz)
                            and math.isclose(2 * r.spin_link_hz, r.control_hz))
        self.spin_sampler = RateSampler(r.spin_link_hz)
        self._imu_parity = [0, 0]
        self._spin_parity = -1
        self.spin_rephases = 0
        self.tilt_sampler = RateSampler(r.tilt_link_hz)
        self.rates_from_pose = RateFromPose(r.mocap_hz)
        # dead reckoning takes over once 2.5 pose periods are missing (one lost sample is
        # bridged by the estimator's own extrapolation)
        self._dr_after_s = 2.5 / r.mocap_hz
        self._gyro_after_s = 2.5 / r.imu_hz  # likewise for the gyros (10 ms at 250 Hz)
        self._mocap_period_ns = 1e9 / r.mocap_hz
        # issue 21: the flight volume (poses beyond it by its margin are refused by the
        # estimator; an estimate outside it is the volume failsafe), and the hover's
        # sum of squared spins (landed's thrust evidence: sum wbar_cmd^2 / this)
        fs = self.cfg.failsafe
        m = fs.volume_margin_m
        est = stack.estimator
        est.volume_lo_m = [v - m for v in fs.volume_lo_m]
        est.volume_hi_m = [v + m for v in fs.volume_hi_m]
        self._vol_lo, self._vol_hi = list(fs.volume_lo_m), list(fs.volume_hi_m)
        from holofc.model.propeller import w_rest
        self._w2_hover = 4.0 * w_rest(stack.params)

    # -- the step -----------------------------------------------------------------------
    def run_step(self, t_ns: int, tick: int, missed: int, inp: CoreInput) -> CoreOutput:
        """One tick at t_ns (the caller's clock) with what arrived since the last one."""
        out = self._out
        out.clear()
        t_s = (t_ns - self.t0_ns) * 1e-9
        self.t_s = t_s
        self.ticks += 1
        self.uc.confirm(inp.uc_written > 0)  # the last tick's frames: written or not
        try:
            self._control(t_s, t_ns, missed, tick, inp)
        except Exception as exc:  # a bug: motors stopped, counted, the loop goes on
            self._internal_error(t_s, t_ns, exc)
        if self.logging:
            out.row = self._row(t_s, tick, missed)
        if self.phase_lock is not None:
            out.timer_shift_ns = self.phase_lock.adjustment()
        if t_ns >= self._next_tel_ns:
            self._next_tel_ns = max(self._next_tel_ns + self._tel_period_ns, t_ns)
            out.telemetry_due = True
        if self.sup.events:
            out.events.extend(self.sup.events)
            self.sup.events.clear()
        if (self._exit_ticks < 0 and not self._exited and self.sup.shutting_down
                and self.sup.shutdown_done):
            self._exit_ticks = _SHUTDOWN_EXIT_TICKS
        if self._exit_ticks >= 0:
            self._exit_ticks -= 1
            if self._exit_ticks < 0:
                out.exit = self._exited = True
        if self._tx:
            out.uc_tx = bytes(self._tx)
            self._tx.clear()
            if self._spin_sent == 1:  # the inputs this SPIN_CMD answers (latency figures)
                out.lat_imu_ns, out.lat_mocap_ns = self._lat_imu_ns, self._lat_mocap_ns
                self._lat_imu_ns = self._lat_mocap_ns = 0
        return out

    def _internal_error(self, t_s: float, t_ns: int, exc: Exception) -> None:
        self.internal_errors += 1
        self.last_internal_error = f"{type(exc).__name__}: {exc}"
        self.sup.internal_error(t_s, self.last_internal_error)
        try:
            if self.sup.action is Action.STOP:  # after whatever the broken tick queued
                self.uc.send_spin(_ZERO4, t_ns)
                self.uc.send_stop()
                self._next_stop_ns = t_ns + _STOP_REPEAT_NS
            self._prev_action = self.sup.action
        except Exception:  # pragma: no cover - best effort; the board's timeout follows
            pass

    # -- the uC link's output ------------------------------------------------------------
    def _queue_tx(self, frames: bytes) -> bool:
        """UcLink.write: frames go out with this tick's uc_tx (the shell writes them)."""
        self._tx += frames
        return True

    # -- the tick body ------------------------------------------------------------------
    def _control(self, t_s: float, t_ns: int, missed: int, tick: int, inp: CoreInput) -> None:
        st = self.stack
        sup = self.sup
        h = self.health
        imu = self.imu
        uc = self.uc
        fs = self.cfg.failsafe
        h.mocap_jump = False
        # -- links and bytes
        for t_ev, link, up, reason in inp.links:
            on_link(self, t_ev, link, up, reason)
        for t_arr, data in inp.imu:
            imu.on_bytes(data, t_arr)
        for t_arr, data in inp.uc:
            uc.on_bytes(data, t_arr)
        if imu.n_data != self._imu_seen:
            self._imu_seen = imu.n_data
            st.on_imu((imu.t_ns - self.t0_ns) * 1e-9, imu.alpha_rad, imu.wbar_rad_s,
                      imu.omega_B_rad_s)
            si = self.servo_ident
            if si is not None and si.result is None:
                si.on_reading((imu.t_ns - self.t0_ns) * 1e-9, imu.alpha_rad)
            self._lat_imu_ns = imu.t_ns
            if self.phase_lock is not None:
                self.phase_lock.on_frame(t_ns - imu.t_ns)
            if self._spin_align:
                align_spin(self, tick)
        for t_arr, payload in inp.mocap:
            self._on_pose(t_ns, t_arr, payload)
        self._update_health(t_ns, missed)
        integrity_health(self, t_ns)
        if not sup.action.flying:
            if self.stack.estimator.has_pose and h.mocap_age_s > fs.mocap_stale_s:
                reacquire(self, t_ns)
            h.nonfinite = False
            h.saturated = False
            h.position_error_m = 0.0
            h.reference_done = False
        # -- requests: between the inputs and the decision, at this tick boundary
        rq = self.requests
        for req in inp.requests:
            rq.handle(req)
        if rq.busy:   # a blend under way, or an in-flight set's check
            rq.tick(t_s)
        if self.flights.job is not None:
            self.flights.advance(t_s)
        # -- decide (a quiet flying tick compiled where the stack is: sup_quiet, the same
        # decisions; NotImplemented: any other tick, Supervisor.update's)
        if (self.stack._c is None or type(sup) is not Supervisor
                or _sup_quiet_c(sup, t_s, h, State.FLYING, _UC_ARMED, _UC_KILLED)
                is NotImplemented):
            sup.update(t_s, h)
        act = sup.action
        if act is not self._prev_action:
            self._enter(act, self._prev_action, t_s, t_ns)
            self._prev_action = act
        elif h.mocap_jump and act in (Action.LAND, Action.BLIND):
            self._enter(act, act, t_s, t_ns)  # landing already: from where mocap says
        if sup.flight_ended:
            sup.flight_ended = False
            report.end_flight(self)
        # -- act
        tilt_due = self.tilt_sampler.due(t_s)
        if self._spin_align:
            spin_due = (tick & 1) == (self._spin_parity if self._spin_parity >= 0 else 0)
        else:
            spin_due = self.spin_sampler.due(t_s)
        self._spin_sent = self._tilt_sent = 0
        if act.flying:
            self._fly_tick(t_s, t_ns, missed, act, spin_due, tilt_due)
        elif act is Action.IDLE:
            si = self.servo_ident
            if si is not None and si.result is None:
                self._servo_ident_tick(si, t_s, t_ns, spin_due, tilt_due)
            else:
                self._send_commands(spin_due, tilt_due, _ZERO4, _ZERO4, t_ns)
        elif act is Action.STOP:
            if t_ns >= self._next_stop_ns:
                self._next_stop_ns = t_ns + _STOP_REPEAT_NS
                uc.send_stop()
        if tilt_due:  # a cheap, low-rate check: a UC_STATUS cut short by a board reset
            uc.flush_if_idle(t_ns, _UC_IDLE_FLUSH_NS)
        if not self._ready_sent and uc.up and imu.up:
            self._ready_sent = True
            self._out.ready = True
            self.event("ready", "both links up")

    def _update_health(self, t_ns: int, missed: int) -> None:
        """Ages, link states and the estimate into self.health (what the supervisor
        decides on). After a stall of the loop itself (missed deadlines) the inputs of
        the stall may still wait in the kernel's buffers, read only after this tick:
        their ages count from the end of the stall (the overrun failsafe judges it).
        Where the stack is compiled, one call of it (Stack.health) does the same
        operations; tests/test_native_stack.py holds the two together."""
        if self.uc.status is not self._uc_status_seen:  # at 10 Hz: a new UC_STATUS
            board_inputs(self)
        c = self.stack._c
        if c is not None:
            c.health(self, t_ns, missed)
            return
        self._update_health_py(t_ns, missed)

    def _fly_tick(self, t_s: float, t_ns: int, missed: int, act: Action, spin_due: bool,
                  tilt_due: bool) -> None:
        """The motors run: the reference, the stack's step and the commands due."""
        st = self.stack
        h = self.health
        if missed:
            st.catch_up(missed)  # the servo path over the ticks the stall skipped
        if act is _BLIND or h.mocap_age_s > self._dr_after_s:
            dead_reckon(self, t_s)
        if h.imu_age_s > self._gyro_after_s:
            substitute_imu(self, t_s, h)
        elif self.imu_standin.nominal is not None:
            imu_returned(self)  # the gains softened while substituted blend back
        plan = self.plan   # (FLYING: a plan is set)
        self.phase = plan.sample(t_s - self.plan_t0_s, self.ref)  # type: ignore[union-attr]
        h.reference_done = t_s - self.plan_t0_s >= plan.duration_s  # type: ignore[union-attr]
        out = st.step(t_s, self.ref, tilt_due)
        cout = out.control
        c = st._c
        if c is not None:  # the lines below in one compiled call
            wc, ac, finite, _, h.position_error_m, e_R = c.outputs()
        else:
            wc, ac = out.wbar_cmd_rad_s.tolist(), out.alpha_cmd_rad.tolist()
            # summed in numpy's order for 4 elements (0 + w0 + w1 + w2 + w3)
            finite = math.isfinite((0.0 + wc[0] + wc[1] + wc[2] + wc[3])
                                   + (0.0 + ac[0] + ac[1] + ac[2] + ac[3]))
            ex, ey, ez = cout.e_P_W.tolist()
            h.position_error_m = math.sqrt(ex * ex + ey * ey + ez * ez)
            e_R = cout.e_R.tolist()
        sat = cout.saturation
        h.nonfinite = (not finite) or bool(sat & SAT_NONFINITE)
        h.saturated = bool(sat & _SAT_TRACKING)
        if finite:  # otherwise the last finite command is sent again (its thrust over
            self._cmd_wbar = wc   # the weight, Health.thrust_frac, is telemetry's only:
            self._cmd_alpha = ac  # computed there from _cmd_wbar, report.state_obj)
        self._send_commands(spin_due, tilt_due, self._cmd_wbar, self._cmd_alpha, t_ns)
        if self.phase == self.scenario and act is _MISSION:
            self.flight.add(t_s, h.position_error_m, e_R)

    def _servo_ident_tick(self, si: ServoPreflightIdent, t_s: float, t_ns: int,
                          spin_due: bool, tilt_due: bool) -> None:
        """Armed and idle on the ground: the identification's doublet to the servos (the
        spins at zero), then its fit (one stage a tick), applied to the stack."""
        if si.finished(t_s):
            if not si.fit_stage():   # one stage a tick: the loop keeps its period
                self._send_commands(spin_due, tilt_due, _ZERO4, _ZERO4, t_ns)
                return
            r = si.result
            assert r is not None   # fit_stage() set it
            if r["ok"]:
                self.stack.apply_servo_ident(r["k"], r["delay_s"])
                self.event("servo_ident", f"k {r['k']:.3f}, delay {r['delay_s'] * 1e3:.2f} ms, "
                                          f"rms {r['rms_rad'] * 1e3:.1f} mrad")
            else:
                self.event("servo_ident", r["reason"])
            self._send_commands(spin_due, tilt_due, _ZERO4, _ZERO4, t_ns)
            return
        u = si.command(t_s)
        alpha = [u, u, u, u]
        self._send_commands(spin_due, tilt_due, _ZERO4, alpha, t_ns)
        if self._tilt_sent == 1:
            si.on_sent(t_s, alpha)

    def servo_ident_refusal(self) -> str | None:
        """Why a take-off must wait or is refused by the servo identification, or None."""
        si = self.servo_ident
        if not self.stack.params.controller.smith_preflight_ident or self.stack.smith is None:
            return None
        if si is None or si.result is None:
            return ("servo identification under way (armed and idle: a "
                    f"{ServoPreflightIdent.AMPLITUDE_RAD} rad tilt doublet, "
                    f"{ServoPreflightIdent.HOLD_S + 3 * ServoPreflightIdent.STEP_S:.2f} s)")
        if not si.ok:
            return si.result["reason"]
        return None

    # -- inputs -------------------------------------------------------------------------
    @property
    def shutdown_done(self) -> bool:
        return self.sup.shutdown_done

    # -- actions ------------------------------------------------------------------------
    def _send_commands(self, spin_due: bool, tilt_due: bool, wbar, alpha, t_ns: int) -> None:
        """SPIN_CMD and/or TILT_CMD as due; both due: one write for the two frames."""
        uc = self.uc
        if spin_due:
            if tilt_due:
                s_ok, t_ok = uc.send_spin_tilt(wbar, alpha, t_ns)
                self._tilt_sent = 1 if t_ok else -1
                self._spin_sent = self._queued(s_ok)
            else:
                self._spin_sent = self._queued(uc.send_spin(wbar, t_ns))
        elif tilt_due:
            self._tilt_sent = self._queued(uc.send_tilt(alpha))

    @staticmethod
    def _queued(ok: bool | None) -> int:
        """The log's spin_sent / tilt_sent: 1 handed to the link, -1 refused (None: by
        the encoder, a non-finite command; False: the link)."""
        return 1 if ok else -1

    def _enter(self, act: Action, prev: Action, t_s: float, t_ns: int) -> None:
        """Entry work of an action (frames, references, estimates, the flight log)."""
        uc = self.uc
        fs = self.cfg.failsafe
        st = self.stack
        out = self._out
        if act is Action.OFF:
            uc.send_disarm()
            if self.logging:
                self.logging = False
                out.log_close = True
        elif act is Action.IDLE:
            if prev is Action.OFF:
                sm = st.smith
                self.servo_ident = None
                if sm is not None and st.params.controller.smith_preflight_ident:
                    coef = getattr(st, "_servo_coef0", None) or (sm.b1, sm.b0, sm.a1, sm.a0)
                    self.servo_ident = ServoPreflightIdent(
                        coef, st.params.actuators.servo_delay_s)
                open_log(self)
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
            dead_reckon(self, t_s)
            dr = self.dr
            # no hold at the end: the blind landing cannot see the ground, it stops there
            self._set_plan(land_in_place(dr.p, dr.v, dr.R, self.sup.home_z_m,
                                         brake_s=fs.brake_s,
                                         descent_speed_m_s=fs.descent_speed_m_s,
                                         margin_m=fs.touchdown_margin_m, hold_s=0.0,
                                         blind=True), t_s)
        elif act is Action.LAND:
            if prev is Action.BLIND and self._last_pose is not None:
                # mocap is back (poses that agreed with the dead reckoning, which has
                # followed them since, _on_pose): the landing goes on mocap from here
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
        # in flight a pose repeating the last bit for bit is refused (estimator._screen)
        st.estimator.in_flight = act.flying
        out.status = f"{self.sup.state.name} {act.name}"

    def _set_plan(self, plan_: Mission, t_s: float) -> None:
        self.plan = plan_
        self.plan_t0_s = t_s

    # -- events, summaries, telemetry (holofc.core.report) -------------------------------
    def event(self, kind: str, detail: str) -> None:
        """An event for telemetry/event and the text log (not for the tick's hot path)."""
        self.sup.events.append(Event(self.t_s, kind, detail, self.sup.state.name))

    def summary(self) -> dict:
        """The flight's summary as far as the core knows it (the shell adds timing)."""
        return report.summary(self)

    def state_obj(self) -> dict:
        """telemetry/state as far as the core knows it (the shell adds loop timing, GC)."""
        return report.state_obj(self)

    # -- what the shell and the simulators ask of the parts ------------------------------
    @property
    def services(self):
        """The ground requests' parser and its counters (holofc.daemon.services)."""
        return self.requests.services

    def apply_params(self, changes: dict, *, in_flight_rules: bool = True) -> tuple[bool, str]:
        """param/set's transaction (GroundRequests.apply_params)."""
        return self.requests.apply_params(changes, in_flight_rules=in_flight_rules)

    def fly_mission(self, t_s: float, scenario: str, mission: Mission, hover_p_W) -> tuple:
        """Start a flight on a prepared Mission (FlyJobs.fly_mission)."""
        return self.flights.fly_mission(t_s, scenario, mission, hover_p_W)

    # -- replay (holofc.core.corestate) --------------------------------------------------
    def snapshot(self) -> bytes:
        """The whole state between two ticks (holofc.core.corestate: versioned JSON with a
        SHA-256, no pickle): a flight log stores it when it opens, and `holofc replay`
        restores it to fly the logged inputs again."""
        return corestate.dumps(self)

    @staticmethod
    def restore(data: bytes) -> FlightCore:
        """A snapshot back into a core; corestate.StateError when data is not one (a
        crafted or damaged document is refused, and runs nothing)."""
        return corestate.loads(data, expect=FlightCore)

    def __getstate__(self) -> dict:
        state = get_state(self)
        state["_out"] = None            # per-tick scratch
        state["uc_write"] = None
        del state["step"]               # run_step, or a measuring wrapper: not state
        return state

    def __setstate__(self, state: dict) -> None:
        state = dict(state)
        state.pop("uc_write", None)
        if "_services_counts" in state:  # a snapshot of before the split (holofc 12-2026)
            _state_before_split(state)
        state.setdefault("servo_ident", None)   # a snapshot of before the identification
        set_state(self, state)
        self._out = CoreOutput()
        self.requests.core = self.flights.core = self
        self.step = self.run_step
        self.uc.write = self._queue_tx


def _state_before_split(state: dict) -> None:
    """The core's state as holofc.daemon.core.FlightCore kept it (requests, blend and fly
    job on the core itself) into the parts' objects, in place."""
    rq = GroundRequests.__new__(GroundRequests)
    rq.__setstate__({"rid": state.pop("_rid", -1), "blend": state.pop("_blend", None),
                     "services_counts": state.pop("_services_counts")})
    fl = FlyJobs.__new__(FlyJobs)
    fl.__setstate__({"job": None, "trajectory": state.pop("trajectory", None)})
    state.pop("services", None)
    state.pop("_fly_job", None)
    state.setdefault("_uc_status_seen", None)
    state["requests"], state["flights"] = rq, fl
