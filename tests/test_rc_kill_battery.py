"""The uC board's own inputs flown (issue 21): the RC receiver's kill channel and the pack
voltage, in lockstep on the emulated boards (the firmware's C logic) and the kill on both
AVR ELFs in simavr; the time to motors stopped measured on each."""

from __future__ import annotations

import pytest

from holofc.params import GAIN_PRESETS, Params
from holofc.sim.lockstep import LockstepConfig, run_lockstep
from holofc.sim.world.emu_faults import FaultPlan

MISSION = {"idle_s": 0.5, "takeoff_s": 2.5, "settle_s": 0.5, "ramp_s": 1.0, "land_s": 2.5}


def _no_ident(p):
    """The pre-takeoff servo identification off: the kill times below are set for a
    take-off right after arming (tests/test_servo_preflight.py flies the identification)."""
    return p.replace(controller=p.controller.replace(smith_preflight_ident=False))


@pytest.fixture(scope="module")
def params():
    p = Params()
    return p.replace(controller=p.controller.replace(gains_preset="realistic"),
                     gains=GAIN_PRESETS["realistic"])


def test_rc_kill_in_a_hover_stops_the_motors_in_the_air_and_the_core_is_killed(params):
    res = run_lockstep(LockstepConfig(scenario="hover", duration_s=8.0, seed=3,
                                      faults=FaultPlan(rc_kills=((6.0, 1.0),)),
                                      mission=MISSION), params)
    stop = res.truth["motors_stopped"]
    # the board's 2 ms debounce on the emulator's 2 ms steps: the next step's write is 0
    t_stop_ms = (stop["t_s"] - 6.0) * 1e3
    print(f"lockstep RC kill: motors stopped {t_stop_ms:.1f} ms after the switch, at "
          f"{stop['height_m']:.2f} m")
    assert res.outcome == "stopped_failsafe" and 0.0 < t_stop_ms <= 20.0
    assert t_stop_ms <= 4.0
    assert stop["height_m"] > 0.9
    kills = [e for e in res.events if e[1] == "state" and "rc kill" in e[2]]
    assert len(kills) == 1 and 6.0 < kills[0][0] < 6.02 and "FLYING -> KILLED" in kills[0][2]
    assert res.counters["world"]["faults"]["rc_kill_ticks"] > 0     # (the run ends at disarm)
    assert res.counters["table_violations"] == 0


def test_low_battery_lands_and_the_core_will_not_arm_on_it(params):
    res = run_lockstep(LockstepConfig(scenario="hover", duration_s=8.0, seed=3,
                                      faults=FaultPlan(battery_drops=((6.0, 0.82),)),
                                      mission=MISSION), params)
    ev = [e for e in res.events if e[1] == "failsafe"]
    # 16.0 V x 0.82 = 13.1 V: below 13.6 V from the first UC_STATUS after 6.0 s, 1 s long
    assert res.outcome == "landed_failsafe", (res.outcome, res.reason)
    assert res.counters["faults"] == ["battery_low"]
    assert ev and 7.0 <= ev[0][0] < 7.11 and "battery_low -> LAND" in ev[0][2]
    assert res.truth["motors_stopped"]["height_m"] < 0.02          # landed, then stopped
    assert res.truth["touchdowns"][-1]["speed_m_s"] < 0.5
    # on the ground at 13.1 V: arming is refused with the reason
    low = run_lockstep(LockstepConfig(scenario="hover", duration_s=2.0, seed=3,
                                      faults=FaultPlan(battery_drops=((0.0, 0.9),)),
                                      mission=MISSION, max_s=2.0), params)
    # 14.4 V through the board's ADC: code 517, 517 x 27.832 mV = 14.39 V
    assert low.outcome == "not_flown" and "battery: pack at 14.39 V, below 14.8 V" in low.reason


def test_the_realism_sag_drives_the_battery_watch(params):
    from dataclasses import replace

    from holofc.sim.plant.realism import load_realism

    r = load_realism("datasheet")
    r = replace(r, name="sag", battery=replace(r.battery, sag_per_min=0.5))
    # V = 16 V (1 - 0.5 t / 60 s): below 13.6 V from t = 18 s, landing from ~19 s
    res = run_lockstep(LockstepConfig(scenario="hover", duration_s=30.0, seed=3, realism=r,
                                      mission=MISSION), params)
    ev = [e for e in res.events if e[1] == "failsafe"]
    assert res.outcome == "landed_failsafe" and res.counters["faults"] == ["battery_low"]
    assert ev and 19.0 <= ev[0][0] < 19.2, ev
    assert res.truth["touchdowns"][-1]["speed_m_s"] < 0.5


@pytest.mark.firmware
def test_rc_kill_on_the_firmware_in_lockstep():
    from holofc.sim.world.fw_boards import firmware_missing

    missing = firmware_missing()
    if missing:
        pytest.skip(f"firmware in the loop needs: {', '.join(missing)}")
    from holofc.sim.world.fw_flight import demo_params

    res = run_lockstep(LockstepConfig(scenario="hover", duration_s=2.0, seed=0,
                                      boards="firmware",
                                      faults=FaultPlan(rc_kills=((3.3, 0.5),)),
                                      mission={"idle_s": 0.5, "takeoff_s": 2.0,
                                               "settle_s": 0.5, "ramp_s": 0.5,
                                               "land_s": 2.0}),
                       _no_ident(demo_params()), until_s=3.6)
    w = res.counters["world"]
    stop = res.truth["motors_stopped"]
    print(f"simavr lockstep RC kill: all four BL-Ctrls at 0 {w['rc_kill_stop_ms']} ms after "
          f"the pin; the plant's motors stopped at {stop}")
    assert len(w["rc_kill_stop_ms"]) == 1 and 0.0 < w["rc_kill_stop_ms"][0] < 4.0
    assert stop["height_m"] > 0.5 and 3.3 <= stop["t_s"] < 3.32
    kills = [e for e in res.events if e[1] == "state" and "rc kill" in e[2]]
    assert len(kills) == 1 and "-> KILLED" in kills[0][2]


def test_fault_plan_kinds_are_checked():
    from holofc.sim.world.emu_faults import parse_time_fraction

    assert parse_time_fraction("6:0.8") == (6.0, 0.8)
    for bad, match in (("6:0", "outside"), ("6:1.5", "outside"), ("x:0.5", "not a number"),
                       ("6", "form T:F")):
        with pytest.raises(ValueError, match=match):
            parse_time_fraction(bad)
    with pytest.raises(ValueError, match="battery_drops"):
        FaultPlan(battery_drops=((1.0, 0.0),))
    with pytest.raises(ValueError, match="rc_kills"):
        FaultPlan(rc_kills=((1.0, -1.0),))
    p = FaultPlan(rc_kills=((5.0, 1.0), (1.0, 0.5)))
    assert p.rc_kills == ((1.0, 0.5), (5.0, 1.0)) and p.any
    assert p.as_dict()["rc_kills"] == [[1.0, 0.5], [5.0, 1.0]]


@pytest.mark.firmware
def test_a_campaign_rc_kill_on_the_firmware():
    """Campaign seed 20, flight 0 through both ELFs: the kill switch held 1.3 s in the
    hover; the board stops the motors, the core is KILLED: the promised outcome."""
    from holofc.sim.world.fw_boards import firmware_missing

    missing = firmware_missing()
    if missing:
        pytest.skip(f"firmware in the loop needs: {', '.join(missing)}")
    from holofc.sim.campaign.campaign import fly

    r = fly(20, 0, boards="firmware")
    print(r["outcome"], r["reason"], r["motors_stopped"])
    assert not r["defect"], r
    assert r["outcome"] == "stopped_failsafe" and "rc kill" in r["reason"]
    t_kill = r["faults"][0]["t_s"]
    assert r["faults"][0]["kind"] == "rc_kill"
    assert 0.0 < r["motors_stopped"]["t_s"] - t_kill < 0.02, (t_kill, r["motors_stopped"])
    assert r["motors_stopped"]["height_m"] > 0.9
