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
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field

import numpy as np

from holofc import corestate
from holofc.control import feasibility, trajfile
from holofc.control.mission import (
    MISSION_SCENARIOS,
    TRAJECTORY_PHASE,
    Mission,
    mission_for,
    mission_for_trajectory,
    trajectory_flight,
)
from holofc.control.estimator import FROZEN_ARM_N as _FROZEN_ARM_N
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
from holofc.daemon.params_tx import BLEND_S, GainBlend, flight_check, is_live, plan, prepare
from holofc.daemon.phase import ImuPhaseLock
from holofc.daemon.reference import Hold, land_in_place, return_and_land
from holofc.daemon.services import Services
from holofc.daemon.supervisor import Action, Event, Health, State, Supervisor
from holofc.daemon.telemetry import FlightStats
from holofc.model.actuators import RateSampler
from holofc.model.so3 import parse_attitude, rpy_from_R, rpy_from_rows
from holofc.params import ParamError, Params, params_to_toml
from holofc.slotstate import Slotted, get_state, set_state

__all__ = ["FlightCore", "CoreInput", "CoreOutput", "Request", "SHUTDOWN_PATH",
           "UC_STATE_NAMES"]

SHUTDOWN_PATH = "sys/shutdown"     # a request the shell makes of SIGTERM / SIGINT
UC_STATE_NAMES = {0: "DISARMED", 1: "ARMED", 2: "STOPPED_TIMEOUT", 3: "STOPPED_CMD",
                  4: "STOPPED_KILL"}

_SAT_TRACKING = SAT_SPIN_LOW | SAT_SPIN_HIGH | SAT_TILT_RATE | SAT_RANK
_ZERO4 = [0.0, 0.0, 0.0, 0.0]
_NAN = float("nan")
_NAN2, _NAN4, _NAN15 = [_NAN] * 2, [_NAN] * 4, [_NAN] * 15  # no reference while not flying
_STOP_REPEAT_NS = 100_000_000      # STOP again every 0.1 s while stopped (a lost frame)
_UC_IDLE_FLUSH_NS = 20_000_000     # give up a cut UC_STATUS after 20 ms of silence
_LANDING_PHASES = frozenset({"return", "land", "landed", "brake", "descend", "down"})
_PHASE_CODES = logrow.PHASE_CODES
_SHUTDOWN_EXIT_TICKS = 5           # after the exit is allowed: DISARM / STOP reach the wire
_KILL_EXIT_TICKS = 3
# members the tick compares with, bound once (State.X is ~0.14 us on CPython 3.11)
_BLIND, _MISSION = Action.BLIND, Action.MISSION


@dataclass(slots=True)
class Request:
    """A ground request (Zenoh query) or the shell's shutdown request."""

    rid: int                 # the shell's handle for the reply
    path: str                # "param/set", "cmd/arm", ..., SHUTDOWN_PATH
    payload: bytes | None    # the query's payload, as received


@dataclass(slots=True)
class CoreInput:
    """What arrived since the last tick, in arrival order per list. The shell appends,
    the core reads it in step(), the shell clears it (after logging it for replay)."""

    imu: list = field(default_factory=list)       # (t_arrival_ns, bytes) serial reads
    uc: list = field(default_factory=list)        # (t_arrival_ns, bytes)
    mocap: list = field(default_factory=list)     # (t_arrival_ns, payload bytes)
    links: list = field(default_factory=list)     # (t_ns, "imu" | "uc", up, reason)
    requests: list = field(default_factory=list)  # Request
    uc_written: int = 0      # the last tick's uc_tx: 1 written, -1 refused, 0 none

    def clear(self) -> None:
        # (a test of a list costs a fraction of a call; most ticks most lists are empty)
        if self.imu:
            self.imu.clear()
        if self.uc:
            self.uc.clear()
        if self.mocap:
            self.mocap.clear()
        if self.links:
            self.links.clear()
        if self.requests:
            self.requests.clear()
        self.uc_written = 0

    @property
    def empty(self) -> bool:
        return not (self.imu or self.uc or self.mocap or self.links or self.requests)


@dataclass(slots=True)
class CoreOutput:
    """What one step asks of the shell (reused: valid until the next step)."""

    uc_tx: bytes = b""                # frames for the uC link, to write now
    replies: list = field(default_factory=list)   # (rid, reply object)
    log_metadata: list = field(default_factory=list)  # (name, {str: str}) for the flight log
    saves: list = field(default_factory=list)     # (rid, Params, path): param/save jobs
    events: list = field(default_factory=list)    # Event, new this tick
    row: tuple | None = None          # the flight-log row of this tick (log open)
    log_open: dict | None = None      # open a flight log: its metadata (str -> str)
    log_close: bool = False           # close the flight log (after this tick's row)
    telemetry_due: bool = False       # publish telemetry/state (core.state_obj())
    summary: dict | None = None       # a flight ended: its summary (core part)
    flight_started: bool = False      # a fly command started a flight this tick
    timer_shift_ns: int = 0           # move the following deadlines by this much
    ready: bool = False               # both links up for the first time (sd_notify READY)
    status: str = ""                  # new state / action text (sd_notify STATUS)
    stopping: str = ""                # a shutdown began: what it does (sd_notify STOPPING)
    exit: bool = False                # shutdown complete: the shell may exit now
    lat_imu_ns: int = 0               # arrival of the IMU frame this SPIN_CMD answers
    lat_mocap_ns: int = 0             # arrival of the pose this SPIN_CMD answers

    def clear(self) -> None:
        self.uc_tx = b""
        if self.replies:   # (as CoreInput.clear)
            self.replies.clear()
        if self.saves:
            self.saves.clear()
        if self.log_metadata:
            self.log_metadata.clear()
        if self.events:
            self.events.clear()
        self.row = None
        self.log_open = None
        self.log_close = False
        self.telemetry_due = False
        self.summary = None
        self.flight_started = False
        self.timer_shift_ns = 0
        self.ready = False
        self.status = ""
        self.stopping = ""
        self.exit = False
        self.lat_imu_ns = 0
        self.lat_mocap_ns = 0


class FlightCore(Slotted):
    """The vehicle's decisions and computations for one tick at a time (module doc)."""

    # in slots: read every tick, and pickled at every log open (holofc.slotstate); the
    # instance dict stays for what tests and the tick counter patch in
    __slots__ = ("cfg", "params", "t0_ns", "period_ns", "sup", "health", "imu", "uc", "mocap",
                 "flight", "services", "stack", "_spin_align", "spin_sampler", "_imu_parity",
                 "_spin_parity", "spin_rephases", "tilt_sampler", "rates_from_pose",
                 "_dr_after_s", "_gyro_after_s", "_mocap_period_ns", "ref", "x", "plan",
                 "plan_t0_s", "phase", "scenario", "hover_p_W", "param_gen", "last_summary",
                 "internal_errors", "last_internal_error", "logging", "phase_lock", "dr",
                 "mocap_reseeds", "mocap_reacquired", "mocap_jumps", "_t_pose_seen_ns",
                 "imu_substituted_ticks", "ticks", "t_s", "_tx", "_rid", "_exited", "_out",
                 "_prev_action", "_imu_seen", "_lat_imu_ns", "_lat_mocap_ns", "_t_good_mocap_ns",
                 "_t_run_start_ns", "_cmd_wbar", "_cmd_alpha", "_spin_sent", "_tilt_sent",
                 "_last_pose", "_next_stop_ns", "_next_tel_ns", "_tel_period_ns", "_ready_sent",
                 "_exit_ticks", "_w2_hover", "_vol_lo", "_vol_hi", "_blend", "__dict__")

    def __init__(self, cfg: DaemonConfig, params: Params, *, t0_ns: int = 0):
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
        self.services = Services(self)
        self.stack: FlightStack
        self._install_stack(FlightStack(params, params.gains))
        self.ref = Reference()
        self.x = ControllerInput()
        self.plan: Mission | None = None
        self.plan_t0_s = 0.0
        # a trajectory file being checked before it flies (fly_trajectory): (check,
        # mission, trajectory, hover point, finish); the trajectory of this flight
        self._fly_job: tuple | None = None
        self.trajectory: trajfile.FileTrajectory | None = None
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
        self.ticks = 0
        self.t_s = 0.0                     # time of the current / last tick
        self._tx = bytearray()            # this tick's frames for the uC link
        self._rid = -1                     # the request being handled (param/save)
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
        self._blend: GainBlend | None = None   # an accepted in-flight set going in

    # -- configuration -------------------------------------------------------------------
    def _install_stack(self, stack: FlightStack) -> None:
        self.stack = stack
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
    def step(self, t_ns: int, tick: int, missed: int, inp: CoreInput) -> CoreOutput:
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
            self._on_link(t_ev, link, up, reason)
        for t_arr, data in inp.imu:
            imu.on_bytes(data, t_arr)
        for t_arr, data in inp.uc:
            uc.on_bytes(data, t_arr)
        if imu.n_data != self._imu_seen:
            self._imu_seen = imu.n_data
            st.on_imu((imu.t_ns - self.t0_ns) * 1e-9, imu.alpha_rad, imu.wbar_rad_s,
                      imu.omega_B_rad_s)
            self._lat_imu_ns = imu.t_ns
            if self.phase_lock is not None:
                self.phase_lock.on_frame(t_ns - imu.t_ns)
            if self._spin_align:
                self._align_spin(tick)
        for t_arr, payload in inp.mocap:
            self._on_pose(t_ns, t_arr, payload)
        self._update_health(t_ns, missed)
        self._integrity_health(t_ns)
        if not sup.action.flying:
            if self.stack.estimator.has_pose and h.mocap_age_s > fs.mocap_stale_s:
                self._reacquire(t_ns)
            h.nonfinite = False
            h.saturated = False
            h.position_error_m = 0.0
            h.reference_done = False
        # -- requests: between the inputs and the decision, at this tick boundary
        for req in inp.requests:
            self._on_request(req)
        if self._blend is not None:
            self._blend.step(t_s, st)
            if self._blend.done:
                self._blend = None
        if self._fly_job is not None:
            self._advance_fly_job(t_s)
        # -- decide
        sup.update(t_s, h)
        act = sup.action
        if act is not self._prev_action:
            self._enter(act, self._prev_action, t_s, t_ns)
            self._prev_action = act
        elif h.mocap_jump and act in (Action.LAND, Action.BLIND):
            self._enter(act, act, t_s, t_ns)  # landing already: from where mocap says
        if sup.flight_ended:
            sup.flight_ended = False
            self._end_flight()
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
            self._board_inputs()
        c = self.stack._c
        if c is not None:
            c.health(self, t_ns, missed)
            return
        self._update_health_py(t_ns, missed)

    def _board_inputs(self) -> None:
        """The uC board's own inputs from its latest UC_STATUS: the pack voltage and the
        RC kill (the supervisor's battery watch and kill handling)."""
        st = self._uc_status_seen = self.uc.status
        h = self.health
        h.vbat_V = st.vbat_mv * 1e-3
        h.rc_kill = bool(st.rc_kill)

    def _integrity_health(self, t_ns: int) -> None:
        """Issue 21's health (Python, a few comparisons a tick): poses arriving and
        refused (3 in a row, the last one within 3 periods), the estimate outside the
        flight volume."""
        h = self.health
        est = self.stack.estimator
        seen = self._t_pose_seen_ns
        h.mocap_refusing = (est.refused_run >= 3 and seen is not None
                            and t_ns - seen <= 3 * self._mocap_period_ns)
        h.mocap_att_refusing = est.att_refused_run >= 3
        h.mocap_frozen = est.frozen_run >= _FROZEN_ARM_N
        p, lo, hi = est._p, self._vol_lo, self._vol_hi
        h.outside_volume = not (lo[0] <= p[0] <= hi[0] and lo[1] <= p[1] <= hi[1]
                                and lo[2] <= p[2] <= hi[2])

    def _update_health_py(self, t_ns: int, missed: int) -> None:
        h = self.health
        imu = self.imu
        uc = self.uc
        fs = self.cfg.failsafe
        stall_ns = missed * self.period_ns if missed else 0
        h.imu_age_s = max(0, t_ns - imu.t_ns - stall_ns) * 1e-9 if imu.n_data else math.inf
        t_good = self._t_good_mocap_ns
        h.mocap_age_s = (max(0, t_ns - t_good - stall_ns) * 1e-9
                         if t_good is not None else math.inf)
        h.mocap_run_s = ((t_good - self._t_run_start_ns) * 1e-9
                         if h.mocap_age_s <= fs.mocap_stale_s else 0.0)
        h.uc_up = uc.up
        h.uc_status_age_s = ((t_ns - uc.t_status_ns) * 1e-9 if uc.t_status_ns is not None
                             else math.inf)
        h.uc_state = uc.state
        h.uc_write_age_s = ((t_ns - uc.t_spin_ok_ns) * 1e-9 if uc.t_spin_ok_ns is not None
                            else math.inf)
        h.missed = missed
        est = self.stack.estimator  # its floats, written with its arrays (estimator.py)
        p = est._p
        vx, vy, vz = est._v
        h.z_m = p[2]
        h.speed_m_s = math.sqrt(vx * vx + vy * vy + vz * vz)
        h.tilt_rad = math.acos(max(-1.0, min(1.0, est._R[8])))  # R_WB[2, 2]
        wx, wy, wz = est._w
        h.rate_rad_s = math.sqrt(wx ** 2 + wy ** 2 + wz ** 2)
        h.finite = math.isfinite(h.z_m + h.speed_m_s + h.tilt_rad + (p[0] + p[1]))

    def _fly_tick(self, t_s: float, t_ns: int, missed: int, act: Action, spin_due: bool,
                  tilt_due: bool) -> None:
        """The motors run: the reference, the stack's step and the commands due."""
        st = self.stack
        h = self.health
        if missed:
            st.catch_up(missed)  # the servo path over the ticks the stall skipped
        if act is _BLIND or h.mocap_age_s > self._dr_after_s:
            self._dead_reckon(t_s)
        if h.imu_age_s > self._gyro_after_s:
            self._substitute_imu(t_s, h)
        self.phase = self.plan.sample(t_s - self.plan_t0_s, self.ref)
        h.reference_done = t_s - self.plan_t0_s >= self.plan.duration_s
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
        if finite:  # otherwise the last finite command is sent again
            self._cmd_wbar = wc
            self._cmd_alpha = ac
            # landed's evidence: the commanded thrust over the weight (tilts ~0 there)
            h.thrust_frac = (wc[0] * wc[0] + wc[1] * wc[1] + wc[2] * wc[2]
                             + wc[3] * wc[3]) / self._w2_hover
        self._send_commands(spin_due, tilt_due, self._cmd_wbar, self._cmd_alpha, t_ns)
        if self.phase == self.scenario and act is _MISSION:
            self.flight.add(t_s, h.position_error_m, e_R)

    # -- inputs -------------------------------------------------------------------------
    def _on_link(self, t_ns: int, link: str, up: bool, reason: str) -> None:
        if link == "imu":
            self.imu.on_state(up, reason)
        elif link == "uc":
            self.uc.on_state(up, reason)
            if up and self.sup.state is State.DISARMED:
                self.uc.send_disarm()  # a known board state after (re)start
        else:  # pragma: no cover - the shell names the links
            return
        self.event("link", f"{link} {'up' if up else 'down'}: {reason}")

    def _on_pose(self, t_ns: int, t_arr_ns: int, payload) -> None:
        m = self.mocap
        pose = m.on_payload(payload, t_arr_ns, t_ns)
        if pose is None:
            return
        self._t_pose_seen_ns = t_arr_ns
        st = self.stack
        est = st.estimator
        t_pose = (m.t_local_ns - self.t0_ns) * 1e-9
        # gated against the estimate, which dead reckoning anchors while poses are missing:
        # a pose after a gap must agree with where the vehicle was reckoned to be
        # the pose's age for the latency compensation: the link's smallest arrival -
        # capture seen (the transport on a common clock; holofc.control.latency)
        if not st.on_mocap(t_pose, pose.p_W, pose.q_WB, True, m.offset_ns * 1e-9):
            return
        if est.reanchor_jump_m and self.sup.action.flying:
            # the poses agree with one another, not with the estimate: it was wrong (the
            # supervisor lands on it; a landing already under way is planned again from
            # where mocap says, so that its reference does not lie the jump away)
            self.health.mocap_jump = True
            self.mocap_jumps += 1
        if self.sup.action is _BLIND:
            # blind landing: the dead reckoning follows the poses that agree with it (the
            # landing goes on mocap once they have agreed for mocap_recover_s)
            self._last_pose = pose
            self.dr.start(t_pose, est.p_W, est.v_W, est.R_WB)
        elif self.dr.active:
            self.dr.stop()
            self.mocap_reseeds += 1
        self.rates_from_pose.on_pose(t_pose, est._R)
        self._lat_mocap_ns = t_arr_ns
        last = self._t_good_mocap_ns
        if last is None or t_arr_ns - last > 3 * self._mocap_period_ns:
            self._t_run_start_ns = t_arr_ns
        self._t_good_mocap_ns = t_arr_ns

    def _reacquire(self, t_ns: int) -> None:
        """On the ground only: poses arrive but none has passed the estimator's gate for
        mocap_stale_s (the vehicle was carried, mocap was recalibrated, the estimate was
        wrong): the estimator starts again from the next pose. In flight this never
        happens; there the failsafe lands blind instead."""
        seen, good = self._t_pose_seen_ns, self._t_good_mocap_ns
        if seen is None or t_ns - seen > 3 * self._mocap_period_ns:
            return  # no poses arriving: nothing to start from
        if good is not None and (t_ns - good) * 1e-9 <= self.cfg.failsafe.mocap_stale_s:
            return
        self.stack.estimator.reset()
        self.mocap_reacquired += 1
        self.event("mocap", "no pose passed the gate on the ground: estimator restarted")

    def _align_spin(self, tick: int) -> None:
        """Count which tick parity the IMU frames are consumed on; every 250 frames, send
        SPIN_CMD on the ticks of the winning parity (>= 80 %). A re-phase makes one spin
        interval 2 or 6 ms: harmless against the board's 100 ms timeout."""
        c = self._imu_parity
        c[tick & 1] += 1
        n = c[0] + c[1]
        if n < 250:
            return
        q = 0 if c[0] >= 0.8 * n else 1 if c[1] >= 0.8 * n else -1
        c[0] = c[1] = 0
        if q < 0 or q == self._spin_parity:
            return
        self._spin_parity = q
        self.spin_rephases += 1

    # -- requests -----------------------------------------------------------------------
    def _on_request(self, req: Request) -> None:
        replies = self._out.replies
        rid = req.rid
        if req.path == SHUTDOWN_PATH:
            self._shutdown_request(req.payload)
            return

        def reply(obj, _rid=rid) -> None:
            replies.append((_rid, obj))

        self._rid = rid
        try:
            self.services.handle(req.path, req.payload, reply)
        except Exception as exc:  # a bug in a handler must not end the loop
            self.internal_errors += 1
            self.last_internal_error = f"{type(exc).__name__}: {exc}"
            reply({"ok": False, "reason": f"internal error: {type(exc).__name__}: {exc}"})

    # Services' host interface (holofc.daemon.services.Host)
    def state_name(self) -> str:
        return self.sup.state.name

    def apply_params(self, changes: dict, *, in_flight_rules: bool = True) -> tuple[bool, str]:
        """param/set: all changes at this tick boundary, or none. Not DISARMED (armed,
        flying, landing): live keys only, the closed loop they give checked for margins
        (params_tx.flight_check), and gains and C(s) blended in over BLEND_S.
        in_flight_rules False (holofc replay's what-if: the set as if it had been in
        force): live keys only, taken at once, unchecked."""
        disarmed = self.sup.state is State.DISARMED
        if not in_flight_rules and not disarmed:
            try:
                new, keys_ = plan(self.params, changes, live_only=True)
                prep = prepare(self.stack, self.params, new, keys_, rebuild=False)
            except ParamError as exc:
                return False, str(exc)
            prep.commit(self.stack, self._install_stack)
            self.params = new
            self.param_gen += 1
            return True, ""
        blend = self._blend
        if blend is not None and not blend.done:  # a blend under way: from where it is
            old = blend.current(self.t_s)
        else:
            old = self.params
        try:
            new, keys_ = plan(self.params, changes, live_only=not disarmed)
            if disarmed:
                check_against_params(self.cfg, new)
            else:
                why = flight_check(old, new, keys_)
                if why:
                    raise ParamError(why)
            rebuild = disarmed and any(not is_live(k) for k in keys_)
            prep = prepare(self.stack, self.params, new, keys_, rebuild=rebuild)
        except ParamError as exc:
            return False, str(exc)
        if disarmed:
            prep.commit(self.stack, self._install_stack)
            self._blend = None
        else:
            # the null-space cost at once (its step is the rate k_H, blended as a gain);
            # gains and C(s) from old to new over BLEND_S
            prep.gains = prep.pid = None
            prep.commit(self.stack, self._install_stack)
            self._blend = GainBlend(old, new, self.t_s)
        self.params = new
        self.param_gen += 1
        self.event("param", f"generation {self.param_gen}: {', '.join(keys_)}"
                            + (" (controller rebuilt)" if rebuild else "")
                            + ("" if disarmed else f" (blended in over {BLEND_S:g} s)"))
        return True, ""

    def save_path(self, requested: str | None) -> tuple[str | None, str]:
        d = self.cfg.daemon
        default = d.params_save or d.params
        if not default:
            return None, "no params file configured ([daemon] params or params_save)"
        if requested is None:
            return default, ""
        if any(ord(ch) < 0x20 or ord(ch) == 0x7F for ch in requested):
            # a NUL made the writer raise on the worker, and no reply came (issue 24)
            return None, f"path {requested!r}: control characters (NUL, newline, ...) refused"
        if not requested.startswith("/") or not requested.endswith(".toml"):
            return None, f"path {requested!r}: must be an absolute path ending in .toml"
        allowed = default.rsplit("/", 1)[0] or "/"
        parent = requested.rsplit("/", 1)[0] or "/"
        if parent != allowed or "/../" in requested or "/./" in requested:
            return None, f"path {requested!r}: only files in {allowed} may be written"
        return requested, ""

    def save(self, params: Params, path: str) -> None:
        """param/save: the shell writes the file (I/O) and replies to the request."""
        self._out.saves.append((self._rid, params, path))

    def command(self, name: str, args: dict) -> tuple[bool, str]:
        t_s = self.t_s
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
        return self.fly_mission(t_s, scenario, mission, start + np.array([0.0, 0.0, mc.height_m]))

    def fly_trajectory(self, text: str, finish) -> None:
        """cmd/fly with a trajectory file (docs/trajectories.md): parsed here, fitted over
        the next ticks (one stage a tick: holofc.control.trajfile.FileTrajectory.staged),
        then checked through the model and the allocation (holofc.control.feasibility),
        check_samples_per_tick samples a tick, and flown if it passes; finish(ok, reason,
        verdict) replies then (the reply waits for the check)."""
        why = self.sup.fly_check(self.health)
        if not why and self._fly_job is not None:
            why = "a trajectory is being checked already"
        mc = self.cfg.mission
        if not why and len(text.encode()) > mc.max_trajectory_bytes:
            why = (f"trajectory: {len(text.encode())} bytes, more than "
                   f"mission.max_trajectory_bytes = {mc.max_trajectory_bytes}")
        if why:
            self.event("cmd", f"fly: refused: {why}")
            finish(False, why, None)
            return
        # parsed over the next ticks too (trajfile.PARSE_LINES_PER_STAGE lines a tick:
        # a 2000-line file parsed in one tick held it ~6-8 ms)
        self._fly_job = ["parse", trajfile.parse_staged(text, "trajectory"), None, finish,
                         None, None, None]

    def _start_fit(self, wp, finish) -> None:
        """The parse is done: the duration limit, then the fit over the next ticks."""
        mc = self.cfg.mission
        if wp.t_s[-1] > mc.max_duration_s:
            self._fly_job = None
            why = (f"trajectory lasts {wp.t_s[-1]} s, more than mission.max_duration_s = "
                   f"{mc.max_duration_s} s")
            self.event("cmd", f"fly: refused: {why}")
            finish(False, why, None)
            return
        traj, stages = trajfile.FileTrajectory.staged(wp)
        self._fly_job = ["fit", stages, traj, finish, None, None, None]
        self.event("cmd", f"fly: trajectory {wp.sha256[:12]} ({len(wp.t_s)} waypoints, "
                          f"{wp.t_s[-1]:.1f} s): fitting and checking")

    def _advance_fly_job(self, t_s: float) -> None:
        try:
            self._fly_job_step(t_s)
        except Exception as exc:  # a bug in the fit or the check: refused, counted; the
            # motors stay as they are (an internal error in step() would stop them)
            finish = self._fly_job[3] if self._fly_job is not None else None
            self._fly_job = None
            self.internal_errors += 1
            self.last_internal_error = f"{type(exc).__name__}: {exc}"
            why = f"internal error checking the trajectory: {type(exc).__name__}: {exc}"
            self.event("error", f"fly: {why}")
            if finish is not None:
                finish(False, why, None)

    def _fly_job_step(self, t_s: float) -> None:
        job = self._fly_job
        kind, work, traj, finish = job[0], job[1], job[2], job[3]
        if kind == "parse":   # one stage of the parse a tick
            try:
                next(work)
                return
            except StopIteration as stop:
                self._start_fit(stop.value, finish)
                return
            except trajfile.TrajectoryFileError as exc:
                self._fly_job = None
                self.event("cmd", f"fly: refused: {exc}")
                finish(False, str(exc), None)
                return
        if kind == "fit":   # one stage of the fit a tick
            try:
                next(work)
                return
            except StopIteration:
                pass
            except trajfile.TrajectoryFileError as exc:
                self._fly_job = None
                self.event("cmd", f"fly: refused: {exc}")
                finish(False, str(exc), None)
                return
            mc = self.cfg.mission
            start = self.stack.estimator.p_W.copy()
            hover = start + np.array([0.0, 0.0, mc.height_m])
            mission = mission_for_trajectory(traj, start, height_m=mc.height_m,
                                             idle_s=mc.idle_s, takeoff_s=mc.takeoff_s,
                                             settle_s=mc.settle_s, ramp_s=mc.ramp_s,
                                             land_s=mc.land_s)
            flight = trajectory_flight(traj, hover, mc.ramp_s)
            limits = feasibility.limits_from(self.params, self._vol_lo, self._vol_hi)
            check = feasibility.FeasibilityCheck(flight, self.params, limits,
                                                 t_offset_s=flight.starts[-1])
            self._fly_job = ["check", check, traj, finish, mission, hover, None]
            return
        check, mission, hover = work, job[4], job[5]
        if not check.advance(self.cfg.mission.check_samples_per_tick):
            return
        self._fly_job = None
        rep = check.report()
        if not rep.feasible:
            why = f"infeasible: {rep.reason}"
            self.event("cmd", f"fly: refused: {why}")
            finish(False, why, rep.as_dict())
            return
        ok, why = self.fly_mission(t_s, TRAJECTORY_PHASE, mission, hover)
        if ok:
            self.trajectory = traj
            # the file flown, as it was sent: a metadata record of the flight log
            # (docs/trajectories.md); the shell writes it with this tick's row
            wp = traj.waypoints
            self._out.log_metadata.append(("holofc_trajectory", {
                "t_s": repr(t_s), "sha256": wp.sha256, "csv": wp.text,
                "hover_p_W": json.dumps(np.asarray(hover).tolist()),
                "feasibility": json.dumps(rep.as_dict())}))
        self.event("cmd", f"fly: {'ok' if ok else 'refused'}{': ' + why if why else ''}")
        finish(ok, why, rep.as_dict())

    def fly_mission(self, t_s: float, scenario: str, mission: Mission, hover_p_W) -> tuple:
        """Start a flight on a prepared Mission (cmd/fly builds one from the scenario; the
        offline simulator passes the paper's trajectory as it is): the supervisor's fly
        checks, then (27), the Smith predictor and the flight statistics start."""
        why = self.sup.fly_check(self.health) or self._volume_check(mission)
        if why:
            return False, why
        ok, why = self.sup.fly(t_s, self.health)
        if not ok:
            return ok, why
        self._begin_flight(t_s, scenario, mission, hover_p_W)
        return True, ""

    def _volume_check(self, mission: Mission) -> str | None:
        """The mission's reference inside the flight volume, sampled every 0.1 s (at most
        2000 samples, ~20 ms for the longest mission): None, or the first point outside."""
        fs = self.cfg.failsafe
        dur = mission.duration_s
        n = max(2, min(2000, int(math.ceil(dur / 0.1)) + 1))
        ref = Reference()
        for k in range(n):
            t = dur * k / (n - 1)
            mission.sample(t, ref)
            why = fs.outside_volume(ref.p_W.tolist())
            if why:
                return (f"the mission's reference leaves the flight volume at t = {t:.2f} s: "
                        f"{why} ([failsafe] volume_*)")
        return None

    def _begin_flight(self, t_s: float, scenario: str, mission: Mission, hover_p_W) -> None:
        self.scenario = scenario
        self._out.flight_started = True
        self.hover_p_W = np.asarray(hover_p_W, dtype=float)
        st = self.stack
        st.start()  # (27) and the Smith predictor from the measured tilt angles
        self.ref = Reference()
        self._set_plan(mission, t_s)
        self.flight.reset(scenario, t_s)
        dc = self.imu.decoder.counters
        est = st.estimator
        est.reset_stats()
        self.flight.start_counts = {
            "imu_ok": dc.ok, "imu_data": self.imu.n_data, "imu_crc": dc.crc_errors,
            "imu_lost": dc.lost, "uc_sent": self.uc.frames_sent,
            "mocap_acc": est.counters.accepted,
            "mocap_rej": est.counters.rejected + self.mocap.n_rejected,
            "failsafe": self.sup.failsafe_events}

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

    def _shutdown_request(self, payload: bytes | None) -> None:
        """SIGTERM / SIGINT (via the shell): land if flying, then exit; a second: kill."""
        try:
            name = json.loads(payload or b"{}").get("signal", "signal")
        except (ValueError, AttributeError):
            name = "signal"
        t_s = self.t_s
        sup = self.sup
        if sup.shutting_down:
            self.event("shutdown", f"second {name}: motors stopped, exiting")
            if sup.state is not State.KILLED:
                sup.kill(t_s, f"second {name}")
            self._exit_ticks = max(self._exit_ticks, _KILL_EXIT_TICKS)
            return
        self._out.stopping = f"{name}: {'landing' if sup.action.flying else 'exiting'}"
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
        y_d = sm.delayed_model_alpha_rad if sm is not None else None  # y_d of Fig. 11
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

    def _open_log(self) -> None:
        if not self.cfg.log.enabled or self.logging:
            return
        self.logging = True
        self._out.log_open = {"vehicle": self.cfg.daemon.vehicle, "config": self.cfg.source,
                              "config_toml": self.cfg.source_text,
                              "params_toml": params_to_toml(self.params),
                              "param_gen": str(self.param_gen)}


    # -- events, summaries, telemetry ------------------------------------------------------
    def event(self, kind: str, detail: str) -> None:
        """An event for telemetry/event and the text log (not for the tick's hot path)."""
        self.sup.events.append(Event(self.t_s, kind, detail, self.sup.state.name))

    def _end_flight(self) -> None:
        """A flight ended (landed, failsafe stop, kill): its summary goes out."""
        s = self.summary()
        self.last_summary = s
        self._out.summary = s
        self.event("summary", f"{s['scenario']}: {s['duration_s']:.1f} s, mean error "
                              f"{s['position_error_m']['mean']:.4f} m")

    def summary(self) -> dict:
        """The flight's summary as far as the core knows it (the shell adds timing)."""
        fl = self.flight
        start = fl.start_counts
        dc = self.imu.decoder.counters
        est = self.stack.estimator
        s = {"scenario": fl.scenario, "duration_s": self.t_s - fl.t_start_s}
        s.update(fl.errors())
        s.update({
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
            "imu_phase": self._phase_report(),
            "estimator_status": est.status(),
        })
        return s

    def _phase_report(self) -> dict:
        pl = self.phase_lock
        if pl is None:
            return {"locked": False}
        return {"locked": True, "target_us": pl.target_ns / 1e3, "shifts": pl.shifts,
                "shifted_us": pl.shifted_ns / 1e3,
                "lag_median_us": None if pl.last_median_ns < 0 else pl.last_median_ns / 1e3}

    def state_obj(self) -> dict:
        """telemetry/state as far as the core knows it (the shell adds loop timing, GC)."""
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
        uc_c["state"] = UC_STATE_NAMES.get(self.uc.state, "UNKNOWN")
        uc_c["vbat_V"] = self.health.vbat_V
        uc_c["rc_kill"] = self.health.rc_kill
        uc_c["spin_rephases"] = self.spin_rephases
        return {
            "t_s": self.t_s,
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
            "estimator_status": est.status(),
            "thrust_frac": h.thrust_frac if flying else 0.0,
            "faults": sorted(f.value for f in sup.faults),
            "failsafe_events": sup.failsafe_events,
            "refused": self.services.refused,
            "zenoh_rejected": self.services.rejected,
            "param_gen": self.param_gen,
            "internal_errors": self.internal_errors,
        }

    # -- the flight log's row -----------------------------------------------------------
    def _row(self, t_s: float, tick: int, missed: int) -> tuple:
        """One row in logrow.GROUPS order, as one tuple (plain floats: no numpy scalar
        per column). The shell's timing columns are its own (FlightLog). The 49 columns
        between head and tail are one compiled call where the stack is compiled
        (_native.Stack.row); _row_columns is their readable form, held to it by
        tests/test_native_stack.py."""
        st = self.stack
        sup = self.sup
        act = sup.action
        est = st.estimator
        h = self.health
        dc = self.imu.decoder.counters
        ec = est.counters
        uc = self.uc
        head = (t_s, tick, sup.state, act, _PHASE_CODES.get(self.phase, -1))
        tail = (self._spin_sent, self._tilt_sent, missed, h.imu_age_s * 1e3,
                h.mocap_age_s * 1e3, dc.ok, dc.crc_errors, dc.lost, ec.accepted,
                ec.rejected + self.mocap.n_rejected, uc.frames_sent, uc.state,
                sup.failsafe_events, self.param_gen)
        c = st._c
        if c is not None:
            return c.row(head, self.ref if act.flying else None, self._cmd_alpha,
                         self._cmd_wbar, tail)
        return self._row_columns(head, tail, act.flying)

    def _row_columns(self, head: tuple, tail: tuple, flying: bool) -> tuple:
        st = self.stack
        est = st.estimator
        if flying:
            x = st.x
            out = st.out
            c = out.control
            ref = self.ref
            return (*head, *x.p_W.tolist(), *x.v_W.tolist(), *rpy_from_rows(x.R_WB.tolist()),
                    *est.omega_B.tolist(), *ref.p_W.tolist(), *ref.v_W.tolist(),
                    *rpy_from_rows(ref.R_WD.tolist()), *c.e_P_W.tolist(), *c.e_R.tolist(),
                    *st.alpha_meas_rad.tolist(), *out.alpha_des_rad.tolist(),
                    *self._cmd_alpha, *st.wbar_meas_rad_s.tolist(), *self._cmd_wbar, c.H,
                    c.saturation, *tail)
        return (*head, *est.p_W.tolist(), *est.v_W.tolist(),
                *rpy_from_rows(est.R_WB.tolist()), *est.omega_B.tolist(), *_NAN15,
                *st.alpha_meas_rad.tolist(), *_NAN4, *self._cmd_alpha,
                *st.wbar_meas_rad_s.tolist(), *_ZERO4, *_NAN2, *tail)

    # -- replay ---------------------------------------------------------------------------
    def snapshot(self) -> bytes:
        """The whole state between two ticks (holofc.corestate: versioned JSON with a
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
        state["_fly_job"] = None        # a check under way replies through a closure
        state["services"] = None        # rebuilt: it holds a reference back to the core
        state["_services_counts"] = (self.services.rejected, self.services.refused,
                                     self.services.handled)
        state["uc_write"] = None
        state.pop("step", None)         # a measuring wrapper (holofc.tickcount), not state
        return state

    def __setstate__(self, state: dict) -> None:
        counts = state.pop("_services_counts")
        state.pop("uc_write", None)
        set_state(self, state)
        self._out = CoreOutput()
        self.services = Services(self)
        self.services.rejected, self.services.refused, self.services.handled = counts
        self.uc.write = self._queue_tx
