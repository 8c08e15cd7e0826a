"""Flight states, their transitions, arming checks and failsafe decisions.

Pure: no clock, no I/O. The loop fills a Health snapshot each tick and calls
update(t_s, health); commands (arm, fly, land, disarm, kill) come in between ticks
and are decided at once. What the loop must do is the Action: which reference and
estimate the controller runs on, or which frames go to the uC board. Every state
change goes through TRANSITIONS, the one table (docs/operations.md prints it).

Failsafe actions only escalate (LAND < BLIND < STOP), with one exception: a blind
landing that gets mocap back continues as a landing on mocap.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import IntEnum, StrEnum

from holofc.daemon.config import FailsafeSection
from holofc.protocol.messages import UcState
from holofc.slotstate import Slotted

__all__ = ["State", "Action", "Fault", "Health", "Supervisor", "TRANSITIONS", "FAULT_ACTION",
           "Event"]


class State(IntEnum):
    DISARMED = 0
    ARMED = 1
    FLYING = 2
    FAILSAFE = 3
    KILLED = 4


class Action(IntEnum):
    """What the loop does this tick."""

    OFF = 0      # nothing to the uC board (DISARM sent on entry)
    IDLE = 1     # ARM sent on entry, SPIN_CMD 0 at the spin rate (keeps the board armed)
    MISSION = 2  # the controller on the mission (or a commanded landing) with the estimate
    LAND = 3     # the controller on a landing reference from the estimate
    BLIND = 4    # the controller on a landing reference, estimate dead-reckoned (no mocap)
    STOP = 5     # SPIN_CMD 0 and STOP on entry, STOP repeated: motors stopped, latched

    flying: bool  # the controller flies the vehicle (MISSION, LAND, BLIND); set below


# A plain attribute of each member, not a property: the tick reads it several times, and
# on CPython 3.11 a property of an enum member cost 0.8 us (three member lookups through
# EnumType.__getattr__'s hook, ~0.14 us each), the attribute 0.06 us.
for _a in Action:
    _a.flying = _a in (Action.MISSION, Action.LAND, Action.BLIND)
del _a


class Fault(StrEnum):
    MOCAP_STALE = "mocap_stale"
    MOCAP_JUMP = "mocap_jump"
    IMU_STALE = "imu_stale"
    UC_LOST = "uc_lost"
    UC_NOT_ARMED = "uc_not_armed"
    UC_TIMEOUT = "uc_timeout"
    OVERRUN = "overrun"
    NONFINITE = "nonfinite"
    NONFINITE_PERSISTENT = "nonfinite_persistent"
    SATURATION = "saturation"
    TRACKING = "tracking"
    LAND_TIMEOUT = "land_timeout"
    INTERNAL = "internal"
    ARMED_IDLE = "armed_idle"
    SHUTDOWN_TIMEOUT = "shutdown_timeout"
    BATTERY_LOW = "battery_low"
    RC_KILL = "rc_kill"
    # issue 21: inputs that are well formed and wrong
    MOCAP_INCONSISTENT = "mocap_inconsistent"   # poses arrive, the physics refuses them
    VOLUME = "volume"                           # the estimate left the flight volume
    MOCAP_ATTITUDE = "mocap_attitude"           # positions agree, attitudes the gyros deny
    NOT_DOWN = "not_down"                       # the mission's landing ended, not down


#: Action taken in flight for each fault. Order of severity: LAND < BLIND < STOP.
FAULT_ACTION: dict[Fault, Action] = {
    Fault.MOCAP_STALE: Action.BLIND,          # no position: dead reckoning, descend
    Fault.MOCAP_JUMP: Action.LAND,            # the estimate was wrong: land where mocap says
    Fault.IMU_STALE: Action.LAND,             # no gyro: body rates from the poses, descend
    Fault.UC_LOST: Action.LAND,               # commands may not arrive: descend meanwhile
    Fault.UC_NOT_ARMED: Action.STOP,          # the board has stopped the motors already
    Fault.UC_TIMEOUT: Action.STOP,            # no SPIN_CMD got out for the board's timeout
    Fault.OVERRUN: Action.LAND,               # the loop is late: descend while it still runs
    Fault.NONFINITE: Action.LAND,             # the controller held its last command: descend
    Fault.NONFINITE_PERSISTENT: Action.STOP,  # nothing valid to fly on
    Fault.SATURATION: Action.LAND,            # no authority left to track: descend
    Fault.TRACKING: Action.LAND,              # far off the reference: descend where it is
    Fault.LAND_TIMEOUT: Action.STOP,          # a landing that does not end: stop
    Fault.INTERNAL: Action.STOP,              # an exception in the tick: trust nothing
    Fault.SHUTDOWN_TIMEOUT: Action.STOP,      # SIGTERM landing out of time
    Fault.BATTERY_LOW: Action.LAND,           # the pack sags for good: land while it can
    Fault.RC_KILL: Action.STOP,               # the uC board stopped the motors (-> KILLED)
    # mocap says what the gyros and the model (24) deny: hold on dead reckoning, land
    # blind (never a STOP in the air: the poses may be the liars, the IMU is not)
    Fault.MOCAP_INCONSISTENT: Action.BLIND,
    Fault.VOLUME: Action.LAND,                # outside the declared box: land where it is
    Fault.MOCAP_ATTITUDE: Action.LAND,        # land on mocap positions, gyro attitude
    Fault.NOT_DOWN: Action.LAND,              # never idle in the air: land from where it is
}
_SEVERITY = {Action.LAND: 1, Action.BLIND: 2, Action.STOP: 3}
# the members update() compares with every tick, bound once (a member lookup such as
# State.FLYING is ~0.14 us on CPython 3.11, a global ~0.015 us)
_ARMED, _FLYING, _FAILSAFE = State.ARMED, State.FLYING, State.FAILSAFE
_UC_ARMED = int(UcState.ARMED)  # a plain int: the comparison with uc_state is int vs int
_UC_KILLED = int(UcState.STOPPED_KILL)

#: (from, event) -> to. The only state changes there are.
TRANSITIONS: dict[tuple[State, str], State] = {
    (State.DISARMED, "arm"): State.ARMED,
    (State.DISARMED, "kill"): State.KILLED,
    (State.ARMED, "disarm"): State.DISARMED,
    (State.ARMED, "fly"): State.FLYING,
    (State.ARMED, "fault"): State.DISARMED,
    (State.ARMED, "kill"): State.KILLED,
    (State.FLYING, "land"): State.FLYING,
    (State.FLYING, "shutdown"): State.FLYING,
    (State.FLYING, "landed"): State.ARMED,
    (State.FLYING, "fault"): State.FAILSAFE,
    (State.FLYING, "kill"): State.KILLED,
    (State.FAILSAFE, "fault"): State.FAILSAFE,
    (State.FAILSAFE, "recover"): State.FAILSAFE,
    (State.FAILSAFE, "landed"): State.FAILSAFE,
    (State.FAILSAFE, "disarm"): State.DISARMED,
    (State.FAILSAFE, "kill"): State.KILLED,
    (State.KILLED, "disarm"): State.DISARMED,
    (State.KILLED, "kill"): State.KILLED,
}


@dataclass(slots=True)
class Health:
    """What the loop measured this tick (ages in s; -1 / inf where never seen)."""

    imu_age_s: float = math.inf
    mocap_age_s: float = math.inf       # since the last accepted pose
    mocap_run_s: float = 0.0            # poses accepted without a stale gap for this long
    uc_up: bool = False
    uc_status_age_s: float = math.inf
    uc_state: int = -1                  # UcState of the last UC_STATUS since the link is up
    uc_write_age_s: float = 0.0         # since the last SPIN_CMD the link took
    missed: int = 0                     # deadlines missed before this tick
    mocap_jump: bool = False            # the estimate was re-anchored on mocap this tick
    nonfinite: bool = False             # controller output not finite this tick
    saturated: bool = False             # controller saturation flags this tick
    position_error_m: float = 0.0
    reference_done: bool = False        # the mission / landing reference has ended
    # the estimate (for arming and landed)
    finite: bool = True
    z_m: float = 0.0
    speed_m_s: float = 0.0
    tilt_rad: float = 0.0
    rate_rad_s: float = 0.0
    # the uC board's own inputs, from its last UC_STATUS (core._board_inputs)
    vbat_V: float = 0.0                 # pack voltage; 0: not measured
    rc_kill: bool = False               # the RC kill input is held
    # issue 21: evidence besides mocap z
    mocap_refusing: bool = False        # poses arrive and the estimator refuses them
    mocap_att_refusing: bool = False    # poses taken for their position only (attitude)
    outside_volume: bool = False        # the estimate is outside the flight volume
    thrust_frac: float = 1.0            # commanded thrust / weight (spins^2 / hover's)
    mocap_frozen: bool = False          # the poses repeat bit for bit (FROZEN_ARM_N)


@dataclass(slots=True)
class Event:
    t_s: float
    kind: str      # "state", "failsafe", "cmd", ...
    detail: str
    state: str


@dataclass(slots=True)
class Supervisor(Slotted):
    cfg: FailsafeSection
    state: State = State.DISARMED
    action: Action = Action.OFF
    faults: set = field(default_factory=set)             # active in this flight
    fault_counts: dict = field(default_factory=lambda: {f.value: 0 for f in Fault})
    failsafe_events: int = 0
    table_violations: int = 0
    home_z_m: float = 0.0                                 # estimate z at arming
    t_state_s: float = 0.0
    t_action_s: float = 0.0
    t_armed_s: float = 0.0
    t_ref_done_s: float = math.inf
    shutting_down: bool = False
    t_shutdown_s: float = math.inf
    flight_ended: bool = False                            # set when a flight ends (summary)
    events: list = field(default_factory=list)            # drained by the loop
    _overrun_streak: int = 0
    _nonfinite_streak: int = 0
    _t_sat_start: float = math.inf
    _t_batt_low: float = math.inf       # since when the pack has been below battery_low_V
    _kill_seen: bool = False            # the RC kill evidence of the last tick

    # -- helpers -------------------------------------------------------------------------
    def _event(self, t: float, kind: str, detail: str) -> None:
        self.events.append(Event(t, kind, detail, self.state.name))

    def _go(self, t: float, event: str, to: State, action: Action, detail: str) -> None:
        expected = TRANSITIONS.get((self.state, event))
        if expected is not to:
            self.table_violations += 1  # a bug: tests assert none happen
        was, self.state = self.state, to
        if to is not was:
            self.t_state_s = t
        motors_flew = self.action.flying
        self._set_action(t, action)
        self._event(t, "state", f"{was.name} -> {to.name} ({event}: {detail}), {action.name}")
        if motors_flew and not action.flying:
            self.flight_ended = True  # landed, stopped or killed: the loop publishes a summary

    def _set_action(self, t: float, action: Action) -> None:
        if action is not self.action:
            self.action = action
            self.t_action_s = t

    def landed(self, h: Health) -> bool:
        """On the ground: mocap z and speed say so, AND mocap is consistent with the
        physics (fresh, no pose refused in a row: a frozen or zero stream, a pose the
        gyros or the model (24) deny is no evidence), AND the descent time has passed:
        landed is asked only once the landing reference, planned from the height the
        landing started at, is done (update, _failsafe_tick). The commanded thrust is
        no evidence with these references (they end at the take-off height: the
        controller holds ~1.0 of the weight on the ground as in the air, measured
        0.99-1.01 in a lockstep hover's last 3 s): it is in Health for telemetry."""
        c = self.cfg
        return (h.finite and h.z_m - self.home_z_m < c.landed_height_m
                and h.speed_m_s < c.landed_speed_m_s and not h.mocap_refusing
                and h.mocap_age_s <= c.mocap_stale_s)

    def _down(self, h: Health) -> bool:
        """The reference has held the ground for 3 s: down if consistent mocap puts the
        vehicle near the take-off height (the speed and thrust of landed() may be
        noisy there); otherwise the landing's own timeout decides."""
        c = self.cfg
        return (h.finite and h.z_m - self.home_z_m < 2.0 * c.landed_height_m
                and not h.mocap_refusing and h.mocap_age_s <= c.mocap_stale_s)

    # -- arming ----------------------------------------------------------------------------
    def arm_check(self, h: Health) -> str | None:
        """None if the vehicle may arm, else the reason naming the failed check."""
        c = self.cfg
        if not h.uc_up or h.uc_status_age_s > c.uc_status_stale_s:
            return (f"uC link not alive (up {h.uc_up}, last UC_STATUS {h.uc_status_age_s:.3g} s "
                    f"ago, bound {c.uc_status_stale_s} s)")
        if h.imu_age_s > c.imu_stale_s:
            return f"IMU link not alive (last IMU_DATA {h.imu_age_s:.3g} s ago, bound " \
                   f"{c.imu_stale_s} s)"
        if h.mocap_age_s > c.mocap_stale_s:
            return f"mocap not fresh (last pose {h.mocap_age_s:.3g} s ago, bound " \
                   f"{c.mocap_stale_s} s)"
        if h.mocap_frozen:
            return ("mocap frozen: the poses repeat bit for bit with fresh seq and stamps "
                    "(a stalled tracker or bridge; real poses' noise changes every sample)")
        if not h.finite:
            return "estimate not finite"
        if h.z_m > c.arm_max_height_m:
            return f"not on the ground: z = {h.z_m:.3f} m above {c.arm_max_height_m} m"
        if h.tilt_rad > c.arm_max_tilt_rad:
            return f"not level: tilt {h.tilt_rad:.3f} rad above {c.arm_max_tilt_rad} rad"
        if h.speed_m_s > c.arm_max_speed_m_s:
            return f"moving: speed {h.speed_m_s:.3f} m/s above {c.arm_max_speed_m_s} m/s"
        if h.rate_rad_s > c.arm_max_rate_rad_s:
            return f"rotating: {h.rate_rad_s:.3f} rad/s above {c.arm_max_rate_rad_s} rad/s"
        if h.mocap_refusing:
            return "mocap not consistent: poses arrive and the estimator refuses them"
        if h.outside_volume:
            return "outside the flight volume ([failsafe] volume_*)"
        return self._board_inputs_check(h)

    # -- the uC board's own inputs: the RC kill and the pack voltage ---------------------
    def _board_inputs_check(self, h: Health) -> str | None:
        """Arming and fly: the RC kill let go, a pack voltage measured and high enough."""
        c = self.cfg
        if h.rc_kill:   # (a STOPPED_KILL board with the switch let go: ARM clears it)
            return "RC kill: the kill switch is on (the uC board refuses ARM until it is off)"
        if c.battery_arm_min_V > 0.0:
            if h.vbat_V <= 0.0:
                return "battery: no pack voltage measured by the uC board yet"
            if h.vbat_V < c.battery_arm_min_V:
                return (f"battery: pack at {h.vbat_V:.2f} V, below {c.battery_arm_min_V} V "
                        f"(failsafe.battery_arm_min_V)")
        return None

    def _rc_kill_tick(self, t: float, h: Health) -> bool:
        """The RC kill (the board's kill input, or its STOPPED_KILL state) as it comes on:
        KILLED at once, from any state; True when it did. Edge-triggered, so a disarm while
        the switch is still on is not undone (the arm check refuses instead)."""
        seen = h.rc_kill or h.uc_state == _UC_KILLED
        rising = seen and not self._kill_seen
        self._kill_seen = seen
        if rising and self.state is not State.KILLED:
            self.fault_counts[Fault.RC_KILL.value] += 1
            self.kill(t, "rc kill: the uC board stopped the motors")
            return True
        return False

    def _battery_low(self, t: float, h: Health) -> bool:
        """The pack below battery_low_V for battery_low_s (in flight)."""
        c = self.cfg
        if c.battery_low_V <= 0.0 or not 0.0 < h.vbat_V < c.battery_low_V:
            self._t_batt_low = math.inf
            return False
        if self._t_batt_low == math.inf:
            self._t_batt_low = t
        return t - self._t_batt_low >= c.battery_low_s

    # -- commands (between ticks) --------------------------------------------------------
    def arm(self, t: float, h: Health) -> tuple[bool, str]:
        if self.state is not State.DISARMED:
            return False, f"state is {self.state.name}: arm needs DISARMED"
        if self.shutting_down:
            return False, "shutting down"
        why = self.arm_check(h)
        if why is not None:
            return False, why
        self.home_z_m = h.z_m
        self.t_armed_s = t
        self.faults.clear()
        self._go(t, "arm", State.ARMED, Action.IDLE, "checks passed")
        return True, ""

    def fly_check(self, h: Health) -> str | None:
        if self.state is not State.ARMED:
            return f"state is {self.state.name}: fly needs ARMED"
        if self.shutting_down:
            return "shutting down"
        if h.uc_state != UcState.ARMED:
            return "the uC board has not reported ARMED yet"
        why = self.arm_check(h)
        return None if why is None else why

    def fly(self, t: float, h: Health) -> tuple[bool, str]:
        why = self.fly_check(h)
        if why is not None:
            return False, why
        self.faults.clear()
        self.t_ref_done_s = math.inf
        self._reset_streaks()
        self._go(t, "fly", State.FLYING, Action.MISSION, "mission started")
        return True, ""

    def land(self, t: float) -> tuple[bool, str]:
        if self.state is State.FAILSAFE and self.action.flying:
            return True, f"already landing (failsafe {self.action.name})"
        if self.state is not State.FLYING:
            return False, f"state is {self.state.name}: not flying"
        self.t_ref_done_s = math.inf
        self._go(t, "land", State.FLYING, Action.MISSION, "return and land")
        return True, ""

    def disarm(self, t: float) -> tuple[bool, str]:
        if self.state is State.DISARMED:
            return True, "already DISARMED"
        if self.state is State.FLYING or (self.state is State.FAILSAFE and self.action.flying):
            return False, f"state is {self.state.name} in the air: land first, or kill"
        self._go(t, "disarm", State.DISARMED, Action.OFF, "command")
        return True, ""

    def kill(self, t: float, detail: str = "command") -> tuple[bool, str]:
        self._go(t, "kill", State.KILLED, Action.STOP, detail)
        return True, ""

    def request_shutdown(self, t: float) -> None:
        """SIGTERM/SIGINT: land if flying, then the loop may exit (shutdown_done)."""
        if self.shutting_down:
            return
        self.shutting_down = True
        self.t_shutdown_s = t
        if self.state is State.FLYING:
            self.t_ref_done_s = math.inf
            self._go(t, "shutdown", State.FLYING, Action.MISSION, "land in place, then exit")
        else:
            self._event(t, "shutdown", f"exit from {self.state.name}")

    @property
    def shutdown_done(self) -> bool:
        return self.shutting_down and not self.action.flying and self.state is not State.ARMED

    # -- per tick ------------------------------------------------------------------------
    def _reset_streaks(self) -> None:
        self._overrun_streak = 0
        self._nonfinite_streak = 0
        self._t_sat_start = math.inf

    def _flight_faults(self, t: float, h: Health) -> list[Fault]:
        """Faults present this tick while the motors run (in detection order)."""
        c = self.cfg
        out = []
        if h.uc_state >= 0 and h.uc_state != _UC_ARMED:
            out.append(Fault.UC_NOT_ARMED)
        if h.mocap_age_s > c.mocap_stale_s:
            # stale because poses are refused (the physics denies them) or none arrive
            out.append(Fault.MOCAP_INCONSISTENT if h.mocap_refusing else Fault.MOCAP_STALE)
        if h.outside_volume:
            out.append(Fault.VOLUME)
        if h.mocap_att_refusing:
            out.append(Fault.MOCAP_ATTITUDE)
        if h.mocap_jump:
            out.append(Fault.MOCAP_JUMP)
        if h.imu_age_s > c.imu_stale_s:
            out.append(Fault.IMU_STALE)
        if h.uc_write_age_s > c.uc_timeout_s:
            out.append(Fault.UC_TIMEOUT)
        elif not h.uc_up or h.uc_status_age_s > c.uc_status_stale_s:
            out.append(Fault.UC_LOST)
        self._overrun_streak = self._overrun_streak + h.missed if h.missed else 0
        if self._overrun_streak >= c.overrun_ticks:
            out.append(Fault.OVERRUN)
        self._nonfinite_streak = self._nonfinite_streak + 1 if h.nonfinite else 0
        if self._nonfinite_streak >= c.nonfinite_ticks:
            out.append(Fault.NONFINITE_PERSISTENT)
        elif self._nonfinite_streak:
            out.append(Fault.NONFINITE)
        # on the ground (take-off idle, after touch-down) the controller cannot reach its
        # accelerations against the ground contact: saturation there is expected
        airborne = h.z_m - self.home_z_m > c.landed_height_m
        if h.saturated and airborne:
            if self._t_sat_start == math.inf:
                self._t_sat_start = t
            if t - self._t_sat_start >= c.saturation_s:
                out.append(Fault.SATURATION)
        else:
            self._t_sat_start = math.inf
        if h.position_error_m > c.position_error_m or not math.isfinite(h.position_error_m):
            out.append(Fault.TRACKING)
        if self._battery_low(t, h):
            out.append(Fault.BATTERY_LOW)
        return out

    def _worst(self, faults: list[Fault]) -> Action:
        act = max((FAULT_ACTION[f] for f in faults), key=_SEVERITY.__getitem__)
        if ((Fault.MOCAP_STALE in faults or Fault.MOCAP_INCONSISTENT in faults)
                and Fault.IMU_STALE in faults):
            act = Action.STOP  # neither position nor rates: nothing to fly on
        return act

    def _record(self, t: float, faults: list[Fault], action: Action) -> None:
        for f in faults:
            if f not in self.faults:
                self.faults.add(f)
                self.fault_counts[f.value] += 1
                self._event(t, "failsafe", f"{f.value} -> {action.name}")

    def update(self, t: float, h: Health) -> None:
        """Decide this tick's state and action from the health snapshot."""
        c = self.cfg
        if (h.rc_kill or h.uc_state == _UC_KILLED or self._kill_seen) and self._rc_kill_tick(t, h):
            return
        s = self.state
        if s is _ARMED:
            why = None
            if h.mocap_age_s > c.mocap_stale_s:
                why = Fault.MOCAP_STALE
            elif h.imu_age_s > c.imu_stale_s:
                why = Fault.IMU_STALE
            elif not h.uc_up or h.uc_status_age_s > c.uc_status_stale_s:
                why = Fault.UC_LOST
            elif t - self.t_armed_s > c.arm_confirm_s and h.uc_state != _UC_ARMED:
                why = Fault.UC_NOT_ARMED
            elif t - self.t_state_s > c.armed_idle_s:
                why = Fault.ARMED_IDLE
            if why is not None:
                self.fault_counts[why.value] += 1
                self._go(t, "fault", State.DISARMED, Action.OFF, why.value)
            elif self.shutting_down:
                self._go(t, "disarm", State.DISARMED, Action.OFF, "shutdown")
            return
        if s is _FLYING:
            faults = self._flight_faults(t, h)
            if self.shutting_down and t - self.t_shutdown_s > c.shutdown_land_max_s:
                faults.append(Fault.SHUTDOWN_TIMEOUT)
            if faults:
                act = self._worst(faults)
                self.failsafe_events += 1
                self._go(t, "fault", State.FAILSAFE, act, ",".join(f.value for f in faults))
                self._record(t, faults, act)
                return
            if h.reference_done:
                if self.t_ref_done_s == math.inf:
                    self.t_ref_done_s = t
                # landed, or the reference has held the ground for 3 s: motors to idle
                if self.landed(h) or (t - self.t_ref_done_s > 3.0 and self._down(h)):
                    self._go(t, "landed", State.ARMED, Action.IDLE, "mission complete")
                    self.t_armed_s = t
                elif t - self.t_ref_done_s > 3.0:
                    # not down by consistent mocap 3 s after the landing's end: motors to
                    # idle here would drop it (issue 21: zero poses "landed" at 1 m)
                    self.failsafe_events += 1
                    self._go(t, "fault", State.FAILSAFE, Action.LAND, Fault.NOT_DOWN.value)
                    self._record(t, [Fault.NOT_DOWN], Action.LAND)
            return
        if s is _FAILSAFE and self.action.flying:
            self._failsafe_tick(t, h)

    def _failsafe_tick(self, t: float, h: Health) -> None:
        c = self.cfg
        faults = self._flight_faults(t, h)
        act = self.action
        if act is Action.LAND:
            # saturation and overruns are expected or moot while landing; a landing that
            # diverges (tracking) has nothing better to fall back on than stopping
            faults = [f for f in faults if f not in (Fault.SATURATION, Fault.OVERRUN,
                                                     Fault.UC_LOST, Fault.NONFINITE,
                                                     Fault.VOLUME)]
        elif act is Action.BLIND:
            # the estimate is the dead reckoning: tracking and mocap are moot
            faults = [f for f in faults if f in (Fault.UC_NOT_ARMED, Fault.UC_TIMEOUT,
                                                 Fault.IMU_STALE, Fault.NONFINITE_PERSISTENT)]
        worst = act
        if faults:
            worst = self._worst(faults)
            if act is Action.LAND and Fault.TRACKING in faults:
                worst = Action.STOP
            if act is Action.BLIND and Fault.IMU_STALE in faults:
                worst = Action.STOP
        if self.shutting_down and t - self.t_shutdown_s > c.shutdown_land_max_s:
            faults.append(Fault.SHUTDOWN_TIMEOUT)
            worst = Action.STOP
        limit = c.land_max_s if act is Action.LAND else c.blind_max_s
        if t - self.t_action_s > limit:
            faults.append(Fault.LAND_TIMEOUT)
            worst = Action.STOP
        if _SEVERITY[worst] > _SEVERITY[act]:
            self._go(t, "fault", State.FAILSAFE, worst, ",".join(f.value for f in faults))
            self._record(t, faults, worst)
            return
        if (act is Action.BLIND and h.mocap_run_s >= c.mocap_recover_s
                and h.mocap_age_s <= c.mocap_stale_s):
            self._go(t, "recover", State.FAILSAFE, Action.LAND, "mocap back: land on mocap")
            return
        if h.reference_done:
            if self.t_ref_done_s == math.inf:
                self.t_ref_done_s = t
            # BLIND cannot see the ground: its reference ends below it, then stop
            if (act is Action.BLIND or self.landed(h)
                    or (t - self.t_ref_done_s > 3.0 and self._down(h))):
                self._go(t, "landed", State.FAILSAFE, Action.STOP, "landed: motors stopped")
        else:
            self.t_ref_done_s = math.inf

    def internal_error(self, t: float, detail: str) -> None:
        """An exception in the tick: motors stopped if they run, else disarm."""
        self.fault_counts[Fault.INTERNAL.value] += 1
        if self.state in (State.FLYING, State.FAILSAFE) and self.action is not Action.STOP:
            self.failsafe_events += 1
            self._go(t, "fault", State.FAILSAFE, Action.STOP, f"internal: {detail}")
            self.faults.add(Fault.INTERNAL)
        elif self.state is State.ARMED:
            self._go(t, "fault", State.DISARMED, Action.OFF, f"internal: {detail}")
