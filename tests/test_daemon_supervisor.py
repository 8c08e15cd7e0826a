"""Supervisor: transitions, arming checks and failsafe decisions on an injected clock."""

import math
import re
from pathlib import Path

import pytest

from holofc.daemon.config import FailsafeSection
from holofc.daemon.supervisor import (
    FAULT_ACTION,
    TRANSITIONS,
    Action,
    Fault,
    Health,
    State,
    Supervisor,
)
from holofc.protocol.messages import UcState

DT = 0.002
REPO = Path(__file__).resolve().parents[1]


def good() -> Health:
    return Health(imu_age_s=0.002, mocap_age_s=0.003, mocap_run_s=5.0, uc_up=True,
                  uc_status_age_s=0.05, uc_state=UcState.DISARMED, uc_write_age_s=0.002,
                  vbat_V=15.8)


class Clock:
    def __init__(self):
        self.t = 100.0

    def run(self, sup: Supervisor, h: Health, seconds: float) -> None:
        for _ in range(int(round(seconds / DT))):
            self.t += DT
            sup.update(self.t, h)


def flying(cfg=None):
    sup = Supervisor(cfg or FailsafeSection())
    clk = Clock()
    h = good()
    assert sup.arm(clk.t, h) == (True, "")
    h.uc_state = UcState.ARMED
    clk.run(sup, h, 0.1)
    assert sup.fly(clk.t, h) == (True, "")
    assert (sup.state, sup.action) == (State.FLYING, Action.MISSION)
    h.z_m = 1.0
    return sup, clk, h


@pytest.mark.parametrize("field, value, match", [
    ("uc_up", False, "uC link not alive"),
    ("uc_status_age_s", 0.6, "uC link not alive"),
    ("imu_age_s", 0.06, "IMU link not alive"),
    ("mocap_age_s", 0.2, "mocap not fresh"),
    ("finite", False, "estimate not finite"),
    ("z_m", 0.5, "not on the ground"),
    ("tilt_rad", 0.3, "not level"),
    ("speed_m_s", 0.2, "moving"),
    ("rate_rad_s", 0.5, "rotating"),
    ("vbat_V", 0.0, "no pack voltage measured"),
    ("vbat_V", 14.7, "battery: pack at 14.70 V, below 14.8 V"),
    ("rc_kill", True, "RC kill: the kill switch is on"),
])
def test_arm_refused_names_the_failed_check_and_changes_nothing(field, value, match):
    sup = Supervisor(FailsafeSection())
    h = good()
    setattr(h, field, value)
    ok, why = sup.arm(0.0, h)
    assert not ok and re.search(match, why)
    assert (sup.state, sup.action) == (State.DISARMED, Action.OFF)


def test_arm_fly_land_mission_complete_disarm():
    sup, clk, h = flying()
    assert sup.disarm(clk.t)[0] is False  # not in the air
    assert sup.arm(clk.t, h)[0] is False  # not twice
    clk.run(sup, h, 1.0)
    assert sup.state is State.FLYING
    assert sup.land(clk.t) == (True, "")
    h.reference_done = True
    h.z_m = 0.0
    clk.run(sup, h, DT)
    assert (sup.state, sup.action) == (State.ARMED, Action.IDLE)
    assert sup.flight_ended
    assert sup.disarm(clk.t) == (True, "")
    assert (sup.state, sup.action) == (State.DISARMED, Action.OFF)
    assert sup.table_violations == 0 and sup.failsafe_events == 0


def test_mission_end_in_the_air_waits_then_idles():
    sup, clk, h = flying()
    h.reference_done = True
    clk.run(sup, h, 2.9)
    assert sup.state is State.FLYING  # not landed (z = 1 m): hold the last reference
    clk.run(sup, h, 0.2)
    assert sup.state is State.ARMED


def test_uc_board_must_confirm_arming_and_armed_idle_disarms():
    sup = Supervisor(FailsafeSection())
    clk = Clock()
    h = good()
    sup.arm(clk.t, h)
    clk.run(sup, h, 0.49)
    assert sup.state is State.ARMED
    clk.run(sup, h, 0.02)
    assert sup.state is State.DISARMED and sup.fault_counts["uc_not_armed"] == 1
    sup.arm(clk.t, h)
    h.uc_state = UcState.ARMED
    assert sup.fly_check(h) is None
    clk.run(sup, h, 29.9)
    assert sup.state is State.ARMED
    clk.run(sup, h, 0.2)
    assert sup.state is State.DISARMED and sup.fault_counts["armed_idle"] == 1


def test_fly_needs_the_board_armed():
    sup = Supervisor(FailsafeSection())
    h = good()
    sup.arm(0.0, h)
    ok, why = sup.fly(0.01, h)
    assert not ok and "has not reported ARMED" in why


def test_link_loss_on_the_ground_disarms():
    sup = Supervisor(FailsafeSection())
    clk = Clock()
    h = good()
    sup.arm(clk.t, h)
    h.uc_state = UcState.ARMED
    h.mocap_age_s = 0.11
    clk.run(sup, h, DT)
    assert sup.state is State.DISARMED and sup.action is Action.OFF


def test_mocap_stale_bound_blind_landing_then_stop():
    sup, clk, h = flying()
    h.mocap_age_s = 0.1  # at the bound: not yet
    clk.run(sup, h, DT)
    assert sup.state is State.FLYING
    h.mocap_age_s = 0.1 + 1e-6
    h.mocap_run_s = 0.0
    clk.run(sup, h, DT)
    assert (sup.state, sup.action) == (State.FAILSAFE, Action.BLIND)
    assert sup.faults == {Fault.MOCAP_STALE} and sup.failsafe_events == 1
    assert [e.kind for e in sup.events].count("failsafe") == 1
    clk.run(sup, h, 1.0)
    assert sup.action is Action.BLIND
    h.reference_done = True  # the blind descent has ended (below the ground)
    clk.run(sup, h, DT)
    assert (sup.state, sup.action) == (State.FAILSAFE, Action.STOP)
    assert sup.flight_ended
    assert sup.disarm(clk.t) == (True, "")
    assert sup.state is State.DISARMED and sup.table_violations == 0


def test_blind_landing_has_a_time_bound():
    sup, clk, h = flying()
    h.mocap_age_s = math.inf
    clk.run(sup, h, DT)
    t0 = clk.t
    clk.run(sup, h, 7.99)
    assert sup.action is Action.BLIND
    clk.run(sup, h, 0.02)
    assert sup.action is Action.STOP and clk.t - t0 <= 8.01
    assert Fault.LAND_TIMEOUT in sup.faults


def test_blind_landing_continues_on_mocap_when_it_returns():
    sup, clk, h = flying()
    h.mocap_age_s, h.mocap_run_s = 0.2, 0.0
    clk.run(sup, h, DT)
    assert sup.action is Action.BLIND
    h.mocap_age_s, h.mocap_run_s = 0.004, 0.1
    clk.run(sup, h, DT)
    assert sup.action is Action.BLIND  # not yet mocap_recover_s of unbroken poses
    h.mocap_run_s = 0.2
    clk.run(sup, h, DT)
    assert (sup.state, sup.action) == (State.FAILSAFE, Action.LAND)


def test_imu_silent_lands_on_mocap_and_both_silent_stop():
    sup, clk, h = flying()
    h.imu_age_s = 0.051
    clk.run(sup, h, DT)
    assert (sup.state, sup.action) == (State.FAILSAFE, Action.LAND)
    h.mocap_age_s = 0.2
    clk.run(sup, h, DT)
    assert sup.action is Action.STOP  # neither position nor rates
    sup2, clk2, h2 = flying()
    h2.imu_age_s = h2.mocap_age_s = 1.0
    clk2.run(sup2, h2, DT)
    assert sup2.action is Action.STOP


def test_uc_link_lost_lands_and_the_boards_timeout_stops():
    sup, clk, h = flying()
    h.uc_up = False
    clk.run(sup, h, DT)
    assert sup.action is Action.LAND and Fault.UC_LOST in sup.faults
    h.uc_write_age_s = 0.099
    clk.run(sup, h, DT)
    assert sup.action is Action.LAND
    h.uc_write_age_s = 0.101
    clk.run(sup, h, DT)
    assert sup.action is Action.STOP and Fault.UC_TIMEOUT in sup.faults


def test_board_not_armed_in_flight_stops():
    sup, clk, h = flying()
    h.uc_state = UcState.STOPPED_TIMEOUT
    clk.run(sup, h, DT)
    assert (sup.state, sup.action) == (State.FAILSAFE, Action.STOP)


def test_overrun_streak():
    sup, clk, h = flying()
    h.missed = 1
    clk.run(sup, h, 24 * DT)
    assert sup.state is State.FLYING  # 24 missed deadlines in a row
    h.missed = 0
    clk.run(sup, h, DT)  # a clean tick resets the streak
    h.missed = 8
    clk.run(sup, h, 3 * DT)
    assert sup.state is State.FLYING
    clk.run(sup, h, DT)  # 32 in a row
    assert sup.action is Action.LAND and Fault.OVERRUN in sup.faults


def test_nonfinite_lands_then_stops_when_it_persists():
    sup, clk, h = flying()
    h.nonfinite = True
    clk.run(sup, h, DT)
    assert sup.action is Action.LAND and Fault.NONFINITE in sup.faults
    clk.run(sup, h, 23 * DT)
    assert sup.action is Action.LAND
    clk.run(sup, h, DT)  # 25 ticks in a row
    assert sup.action is Action.STOP


def test_saturation_bound():
    sup, clk, h = flying()
    h.saturated = True
    h.z_m = 0.01  # on the ground: expected, not counted
    clk.run(sup, h, 1.0)
    assert sup.state is State.FLYING
    h.z_m = 1.0
    clk.run(sup, h, 0.49)
    assert sup.state is State.FLYING
    clk.run(sup, h, 0.02)
    assert sup.action is Action.LAND and Fault.SATURATION in sup.faults
    clk.run(sup, h, 1.0)
    assert sup.action is Action.LAND  # saturation while landing is not escalated


def test_tracking_error_lands_and_a_diverging_landing_stops():
    sup, clk, h = flying()
    h.position_error_m = 1.01
    clk.run(sup, h, DT)
    assert sup.action is Action.LAND
    clk.run(sup, h, DT)
    assert sup.action is Action.STOP


def test_landing_ends_in_stop_when_landed_and_has_a_bound():
    sup, clk, h = flying()
    h.imu_age_s = 0.06
    clk.run(sup, h, DT)
    assert sup.action is Action.LAND
    h.imu_age_s = 0.002
    h.reference_done = True
    clk.run(sup, h, 1.0)
    assert sup.action is Action.LAND  # not landed yet (z = 1 m), within 3 s
    h.z_m = 0.02
    clk.run(sup, h, DT)
    assert sup.action is Action.STOP
    sup2, clk2, h2 = flying()
    h2.imu_age_s = 0.06
    clk2.run(sup2, h2, 14.9)
    assert sup2.action is Action.LAND
    clk2.run(sup2, h2, 0.2)
    assert sup2.action is Action.STOP and Fault.LAND_TIMEOUT in sup2.faults


def test_kill_from_every_state_is_latched_until_disarm():
    for setup in ("disarmed", "armed", "flying", "failsafe"):
        sup, clk, h = flying()
        if setup == "disarmed":
            sup = Supervisor(FailsafeSection())
        elif setup == "armed":
            sup = Supervisor(FailsafeSection())
            sup.arm(clk.t, good())
        elif setup == "failsafe":
            h.imu_age_s = 1.0
            clk.run(sup, h, DT)
        assert sup.kill(clk.t) == (True, "")
        assert (sup.state, sup.action) == (State.KILLED, Action.STOP)
        h = good()
        clk.run(sup, h, 1.0)
        assert sup.state is State.KILLED
        assert sup.arm(clk.t, h)[0] is False and sup.fly(clk.t, h)[0] is False
        assert sup.disarm(clk.t) == (True, "")
        assert sup.state is State.DISARMED and sup.table_violations == 0


def test_shutdown_lands_then_allows_the_exit():
    sup, clk, h = flying()
    sup.request_shutdown(clk.t)
    assert sup.state is State.FLYING and not sup.shutdown_done
    assert sup.arm(clk.t, h)[0] is False
    h.reference_done, h.z_m = True, 0.0
    clk.run(sup, h, DT)
    assert sup.state is State.ARMED and not sup.shutdown_done
    clk.run(sup, h, DT)
    assert sup.state is State.DISARMED and sup.shutdown_done
    sup2, clk2, h2 = flying()
    sup2.request_shutdown(clk2.t)
    clk2.run(sup2, h2, 12.1)
    assert sup2.action is Action.STOP and sup2.shutdown_done


def test_every_fault_has_an_action_and_the_table_is_documented():
    assert set(FAULT_ACTION) == set(Fault) - {Fault.ARMED_IDLE}
    text = (REPO / "docs" / "operations.md").read_text()
    for (frm, event), to in TRANSITIONS.items():
        row = f"| {frm.name} | {event} | {to.name} |"
        assert row in text, row
    for f in Fault:
        assert f"`{f.value}`" in text, f.value


def test_rc_kill_kills_from_every_state_and_rearm_needs_release_then_disarm():
    for setup in ("disarmed", "armed", "flying", "failsafe"):
        sup, clk, h = flying()
        if setup == "disarmed":
            sup, h = Supervisor(FailsafeSection()), good()
        elif setup == "armed":
            sup, h = Supervisor(FailsafeSection()), good()
            assert sup.arm(clk.t, h)[0]
        elif setup == "failsafe":
            h.imu_age_s = 1.0
            clk.run(sup, h, DT)
            h.imu_age_s = 0.002
        # the board reports the kill (UC_STATUS.rc_kill, state STOPPED_KILL)
        h.rc_kill, h.uc_state = True, UcState.STOPPED_KILL
        clk.run(sup, h, DT)
        assert (sup.state, sup.action) == (State.KILLED, Action.STOP), setup
        assert sup.fault_counts["rc_kill"] == 1
        h.z_m = 0.0                       # (it fell)
        # the operator disarms with the switch still on: DISARMED, and not killed again
        clk.run(sup, h, 0.5)
        assert sup.disarm(clk.t) == (True, "")
        clk.run(sup, h, 0.5)
        assert sup.state is State.DISARMED
        ok, why = sup.arm(clk.t, h)
        assert not ok and "RC kill" in why
        # switch off: the board still says STOPPED_KILL (ARM clears it): arming is allowed
        h.rc_kill = False
        clk.run(sup, h, 0.3)
        assert sup.arm(clk.t, h) == (True, ""), setup
        assert sup.table_violations == 0


def test_battery_low_sustained_lands_and_a_short_sag_does_not():
    sup, clk, h = flying()
    h.vbat_V = 13.0                       # below battery_low_V = 13.6 V
    clk.run(sup, h, 0.9)                  # under battery_low_s = 1 s
    h.vbat_V = 15.0
    clk.run(sup, h, 0.1)
    assert sup.state is State.FLYING
    h.vbat_V = 13.0
    clk.run(sup, h, 0.99)
    assert sup.state is State.FLYING
    clk.run(sup, h, 0.02)
    assert (sup.state, sup.action) == (State.FAILSAFE, Action.LAND)
    assert "battery_low" in sup.faults
    clk.run(sup, h, 2.0)                  # still low while landing: it keeps landing
    assert sup.action is Action.LAND
