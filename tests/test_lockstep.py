"""The flight core in lockstep with the emulated boards: deterministic flights, replay, every
failsafe flown through the core, and the loss-of-control paths found on the emulated
boards (issue 9) as regressions.

Each flight is a short mission (take-off 2.5 s, a few seconds of hover or eight, landing)
on a virtual clock from a seed: the same bytes through the same codecs as the real-time
daemon, no wall clock anywhere, so every assertion here holds on any machine.
"""

from __future__ import annotations

import hashlib
import math

import numpy as np
import pytest

from holofc.core.inout import SHUTDOWN_PATH
from holofc.daemon.replay import load_log, replay
from holofc.daemon.supervisor import Action, State
from holofc.params import GAIN_PRESETS, Params
from holofc.sim.lockstep import CoreFaults, LockstepConfig, run_lockstep
from holofc.sim.world.emu_faults import FaultPlan

MISSION = {"idle_s": 0.5, "takeoff_s": 2.5, "settle_s": 0.5, "ramp_s": 1.0, "land_s": 2.5}
T_AIR = 6.0     # a time in the scenario (fly at ~1 s, take-off until ~4.5 s)


@pytest.fixture(scope="module")
def params():
    p = Params()
    return p.replace(controller=p.controller.replace(gains_preset="realistic"),
                     gains=GAIN_PRESETS["realistic"])


def fly(params, scenario="hover", duration=6.0, seed=1, **kw):
    kw.setdefault("mission", MISSION)
    hook = kw.pop("core_hook", None)
    until = kw.pop("until_s", None)
    return run_lockstep(LockstepConfig(scenario=scenario, duration_s=duration, seed=seed, **kw),
                        params, core_hook=hook, until_s=until)


def events(res, kind=None):
    return [e for e in res.events if kind is None or e[1] == kind]


def test_the_realism_profiles_mocap_latency_reaches_the_core(params):
    # the flight profile's mocap system takes 5 ms plus up to 2 ms more (holofc.sim.plant.realism);
    # the core's clock-offset estimate (the fastest arrival - capture seen) grows by the 5 ms
    offsets = {}
    for realism in ("datasheet", "flight"):
        res = fly(params, duration=2.0, realism=realism, until_s=2.0)
        offsets[realism] = res.core.mocap.offset_ns
        assert res.core.mocap.n_rejected == 0
    assert (offsets["flight"] - offsets["datasheet"]) * 1e-9 == pytest.approx(5e-3, abs=2e-4)


# -- determinism and replay ------------------------------------------------------------------
def test_same_seed_same_flight_log_and_replay_is_bit_identical(params, tmp_path):
    a = fly(params, seed=5, duration=3.0, log_path=str(tmp_path / "a.mcap"))
    b = fly(params, seed=5, duration=3.0, log_path=str(tmp_path / "b.mcap"))
    c = fly(params, seed=6, duration=3.0, log_path=str(tmp_path / "c.mcap"))
    assert a.outcome == b.outcome == c.outcome == "completed"
    assert a.log_sha256 == b.log_sha256 != c.log_sha256
    assert a.log_sha256 == hashlib.sha256((tmp_path / "a.mcap").read_bytes()).hexdigest()
    # the rows' digest: the same flight, whatever the metadata (it names the commit)
    assert a.rows_sha256 == b.rows_sha256 != c.rows_sha256
    r = replay(load_log(str(tmp_path / "a.mcap")))
    assert r.identical and r.first_difference is None and r.ticks > 5000
    # other gains change the commands; replay says where first
    other = params.replace(gains=params.gains.replace(K_p3=(1200.0, 1200.0, 1200.0)))
    r2 = replay(load_log(str(tmp_path / "a.mcap")), other)
    assert not r2.identical and r2.changed == ["gains.K_p3"]
    assert r2.max_abs_difference["wbar_cmd_1"] > 0.0


def test_a_mission_with_a_short_ramp_is_stretched_not_lost(params):
    """ramp_s = 1 s made the return from the eight's end 0.8 m in 1 s: saturation, a
    landing, then rejected poses and a blind fly-away to 62 m (found by the campaign)."""
    r = fly(params, scenario="eight", duration=8.0)
    assert r.outcome == "completed", r.reason
    assert r.truth["attitude_error_max_rad"] < 0.15


# -- the loss-of-control paths of issue 9 ----------------------------------------------------
def test_one_pose_off_the_grid_cannot_poison_the_estimate(params):
    """A pose 4 cm off, 0.1 ms after a grid pose: was a 400 m/s raw velocity, a flip and
    the motors stopped at 2.8 m."""
    r = fly(params, scenario="eight", duration=8.0,
            core_faults=CoreFaults(mocap=(("glitch_off_grid", T_AIR, 0.04, 1e-4),)))
    assert r.outcome == "completed", r.reason
    assert r.counters["estimator"]["rejected_early"] == 1
    # the real IMU path (issue 20): 0.117 rad measured; 0.1 held on the instant path
    assert r.truth["attitude_error_max_rad"] < 0.15


def test_one_pose_stamped_an_hour_ahead_changes_nothing(params):
    """Was: every later pose out of order, a blind landing, arming refused until restart.
    (The injected pose is flagged tracking-lost, as the issue found it.)"""
    r = fly(params, core_faults=CoreFaults(mocap=(("future", T_AIR, 3600.0, 0.0),)))
    assert r.outcome == "completed", r.reason
    assert r.counters["faults"] == []
    core = r.core
    assert core.sup.state is State.DISARMED
    assert core.sup.arm_check(core.health) is None  # may arm again at once
    r = fly(params, core_faults=CoreFaults(mocap=(("past", T_AIR, 1.0, 0.0),)))
    assert r.outcome == "completed" and r.counters["mocap_rejected"]["stamp"] == 1


@pytest.mark.parametrize("lag_s", [0.02, 0.045])
def test_poses_that_come_late_after_a_gap_are_taken(params, lag_s):
    """Was (CI on 2fcf51f, the real-time kill and SIGTERM flights): the emulator fell
    behind, its poses paused and then came lag_s late; dead reckoning bridged the pause
    and re-seeded the estimator at every tick's time, so every late pose looked older
    than the estimate and was refused as out of order: no pose for mocap_stale_s, a blind
    landing with mocap streaming. A pose newer than the last one taken is news, however
    late (the links refuse beyond 50 ms)."""
    r = fly(params, scenario="eight", duration=8.0,
            core_faults=CoreFaults(mocap=(("lag", T_AIR, lag_s, 0.5),)))
    assert r.outcome == "completed", r.reason
    assert r.counters["faults"] == []
    assert r.counters["estimator"]["rejected_out_of_order"] == 0
    assert r.core.mocap_reseeds >= 1      # dead reckoning bridged the pause, poses took over


@pytest.mark.parametrize("step_s", [40.0, -40.0])
def test_a_step_of_the_mocap_clock_is_followed(params, step_s):
    r = fly(params, core_faults=CoreFaults(mocap=(("clock_step", T_AIR, step_s, 0.0),)))
    assert r.outcome == "completed", r.reason
    assert r.core.mocap.clock_steps == 1


@pytest.mark.parametrize("offset_m", [0.3, 2.0])
def test_a_persistent_mocap_offset_is_never_taken_silently(params, offset_m):
    """Was: a 0.3 m offset refused three times, then taken with no fault (the estimator
    restarted from the next pose after 12.5 ms); then (issue 21) re-anchored on at once
    whatever it said. Now a jump no acceleration of the vehicle can have made in 20 ms
    is refused (mocap_inconsistent): dead reckoning holds, then lands blind, within
    mocap_stale_s (0.1 s) of the first offset pose."""
    r = fly(params, scenario="eight", duration=8.0,
            core_faults=CoreFaults(mocap=(("offset", T_AIR, offset_m, 2.0),)))
    assert r.outcome == "landed_failsafe", r.reason
    assert r.counters["faults"][0] == "mocap_inconsistent"
    assert r.counters["estimator"]["reanchor_refused"] > 0
    assert r.truth["attitude_error_max_rad"] < 0.2
    fs = events(r, "failsafe")
    assert fs and fs[0][0] - T_AIR < 0.12


def test_mocap_back_after_a_blind_stretch_replans_the_landing(params):
    """Campaign seed 2026, flight 418: mocap 1.5 m off (a landing on it), then a 1 s
    dropout in which the offset ended; the true poses re-anchored the dead reckoning
    1.5 m away from the blind landing's reference, which was not planned again: the
    vehicle chased it, flipped and crashed 6 m away. Now the offset is refused (no
    acceleration makes 1.55 m in 20 ms: a blind landing), and the true poses after the
    dropout, within what the dead reckoning can have drifted, re-anchor it: the landing
    starts again from where mocap says."""
    r = fly(params, scenario="eight", duration=8.0,
            faults=FaultPlan(mocap_dropouts=((6.74, 0.99),)),
            core_faults=CoreFaults(mocap=(("offset", 5.23, -1.55, 1.58),)))
    assert r.outcome == "landed_failsafe", r.reason
    assert r.truth["attitude_error_max_rad"] < 0.3
    stop = r.truth["motors_stopped"]
    assert stop["height_m"] < 0.1 and r.core.mocap_jumps >= 1
    assert r.counters["faults"][0] == "mocap_inconsistent"


def test_a_glitch_train_between_good_poses_is_refused(params):
    specs = tuple(("glitch", T_AIR + 0.02 * k, 0.3, 0.0) for k in range(10))
    r = fly(params, core_faults=CoreFaults(mocap=specs))
    assert r.outcome == "completed", r.reason
    assert r.counters["estimator"]["rejected_jump"] == 10
    assert r.counters["estimator"]["reanchored"] == 0


@pytest.mark.parametrize("stall_s, outcome, fault", [
    (0.04, "completed", None),          # under the overrun bound: flown through
    (0.07, "landed_failsafe", "overrun"),
    (0.15, "stopped_failsafe", "uc_not_armed"),  # the board's own 100 ms timeout
])
def test_a_stall_of_the_loop(params, stall_s, outcome, fault):
    r = fly(params, scenario="eight", duration=8.0,
            core_faults=CoreFaults(stalls=((T_AIR, stall_s),)))
    assert r.outcome == outcome, r.reason
    if fault:
        assert fault in r.counters["faults"]
    assert r.truth["attitude_error_max_rad"] < 0.5


# -- every failsafe flown through the core ---------------------------------------------------
@pytest.mark.parametrize("name, kw, outcome, fault", [
    ("mocap dropout", {"faults": FaultPlan(mocap_dropouts=((T_AIR, 0.5),))},
     "landed_failsafe", "mocap_stale"),
    ("imu stall", {"faults": FaultPlan(stalls=((T_AIR, 0.3),))}, "landed_failsafe",
     "imu_stale"),
    ("uc port lost", {"core_faults": CoreFaults(link_losses=(("uc", T_AIR, 0.05),))},
     "landed_failsafe", "uc_lost"),
    ("uc port gone", {"core_faults": CoreFaults(link_losses=(("uc", T_AIR, 0.5),))},
     "stopped_failsafe", "uc_timeout"),
    ("uc bytes lost", {"core_faults": CoreFaults(uc_blackouts=((T_AIR, 0.3),))},
     "stopped_failsafe", "uc_not_armed"),
    ("both stale", {"faults": FaultPlan(mocap_dropouts=((T_AIR, 0.5),),
                                        stalls=((T_AIR, 0.5),))},
     "stopped_failsafe", "imu_stale"),
])
def test_each_input_failsafe(params, name, kw, outcome, fault):
    r = fly(params, **kw)
    assert r.outcome == outcome, (name, r.reason)
    assert fault in r.counters["faults"], (name, r.counters["faults"])
    assert r.counters["table_violations"] == 0


def test_saturation_lands(params):
    r = fly(params, attitude="ry:70", mission=dict(MISSION, ramp_s=2.0))
    assert r.outcome == "landed_failsafe" and r.counters["faults"] == ["saturation"]


def test_tracking_lands_and_a_landing_that_does_not_end_stops(params):
    from holofc.control.mission import Mission
    from holofc.daemon.reference import Hold

    def hook(core, t_s):  # a broken mission: the reference 2 m away at once
        if core.sup.action is Action.MISSION and core.phase == "hover" and t_s > T_AIR:
            core._set_plan(Mission([("hover", Hold(core.ref.p_W + [2.0, 0.0, 0.0],
                                                   np.eye(3), 30.0))]), t_s)

    r = fly(params, core_hook=hook, failsafe={"land_max_s": 1.0})
    assert "tracking" in r.counters["faults"] and "land_timeout" in r.counters["faults"]
    assert "land_timeout" in r.counters["first_stop_cause"]


@pytest.mark.parametrize("ticks, fault, outcome", [
    (3, "nonfinite", "landed_failsafe"),
    (40, "nonfinite_persistent", "stopped_failsafe"),
])
def test_nonfinite_controller_output(params, ticks, fault, outcome):
    """A non-finite estimate for `ticks` ticks: the controller holds its state and the last
    finite command goes out; then it flies on (a landing), or stops when it lasts."""
    left = {"n": 0}

    def hook(core, t_s):
        st = core.stack
        est = st.estimator
        if t_s > T_AIR and left["n"] == 0:
            step = st.step

            # the estimator's rate is NaN while the stack fills the controller's input
            # (inside the compiled FlightStack step too, which reads est._w)
            def broken(t, ref, due):
                if left["n"] > ticks:
                    return step(t, ref, due)
                left["n"] += 1
                saved = est._w
                est._w = [math.nan] * 3
                try:
                    return step(t, ref, due)
                finally:
                    est._w = saved
            st.step = broken

    r = fly(params, core_hook=hook)
    assert fault in r.counters["faults"] and r.outcome == outcome, r.reason
    assert r.counters["internal_errors"] == 0
    assert r.counters["uc"]["encode_refused"] == 0  # the last finite command went out


def test_an_exception_in_the_tick_stops_the_motors_and_the_loop_goes_on(params):
    at = {}

    def hook(core, t_s):
        if t_s > T_AIR and not at:
            at["tick"] = core.ticks

            def boom(*a, **k):
                raise ZeroDivisionError("injected")
            core.stack.step = boom

    r = fly(params, core_hook=hook)
    assert r.counters["internal_errors"] >= 1 and "internal" in r.counters["faults"]
    assert r.outcome == "stopped_failsafe"
    assert r.world.uc.state.name == "STOPPED_CMD"  # the core's STOP reached the board
    assert r.core.ticks > at["tick"] + 100  # and the loop went on to the disarm
    assert r.core.sup.state is State.DISARMED


def test_shutdown_in_flight_lands_then_exits(params):
    r = fly(params, core_faults=CoreFaults(
        requests=((T_AIR, SHUTDOWN_PATH, b'{"signal": "SIGTERM"}'),)))
    kinds = [e[1] for e in r.events]
    assert "shutdown" in kinds and r.counters["faults"] == []
    assert r.core._exited and r.core.sup.state is State.DISARMED
    assert r.truth["motors_stopped"]["height_m"] < 0.1


def test_bad_parameter_sets_in_flight_are_refused_and_fly_on(params):
    bad = [b'{"changes": {"gains.K_p3": [1e5, 1e5, 1e5]}}',
           b'{"changes": {"gains.k_H": ' + b"9" * 400 + b"}}",
           b'\xff\xfe{"changes": {}}', b'{"changes": {"vehicle.mass_kg": 1.5}}']
    r = fly(params, core_faults=CoreFaults(
        requests=tuple((T_AIR + 0.1 * k, "param/set", p) for k, p in enumerate(bad))))
    assert r.outcome == "completed"
    replies = r.counters["extra_replies"]
    assert len(replies) == 4 and not any(x["ok"] for x in replies)
    assert "too large for a number" in replies[1]["reason"]
    assert "not UTF-8" in replies[2]["reason"]
    assert r.core.param_gen == 0


def test_an_eight_shorter_than_its_ramp_flies_and_lands(params):
    """`holofc demo --lockstep --scenario eight --duration 0.5` lost control (attitude
    error 3.04 rad): the warp's ramps overlapped and the reference speed jumped."""
    res = run_lockstep(LockstepConfig(scenario="eight", duration_s=0.5, seed=0), params)
    assert res.outcome == "completed", (res.outcome, res.reason)


# -- a short campaign ------------------------------------------------------------------------
def test_a_short_campaign_has_no_defect():
    from holofc.sim.campaign.campaign import FAULTS, INTEGRITY_FAULTS, run_campaign

    # 30 flights of seed 20 draw every one of the 20 fault kinds (holofc.sim.campaign.campaign
    # .FAULTS; seed 11 drew all 18 before rc_kill and low_battery, not low_battery); the
    # 1000-flight campaign runs with --run-slow
    rep = run_campaign(30, seed=20, workers=2)
    bad = [(d["index"], d["outcome"], d["reason"], d["allowed"], d["faults"])
           for d in rep["defect_flights"]]
    assert rep["defects"] == 0, bad
    assert rep["flights"] == 30 and sum(rep["outcomes"].values()) == 30
    # (issue 21's kinds come from their own stream: tests/test_integrity.py flies each)
    assert set(rep["fault_kinds"]) - set(INTEGRITY_FAULTS) == set(FAULTS)
    assert rep["outcomes"].get("completed", 0) > 0 and rep["outcomes"].get("landed_failsafe", 0) > 0


@pytest.mark.slow
def test_a_long_campaign_has_no_defect():
    from holofc.sim.campaign.campaign import run_campaign

    rep = run_campaign(1000, seed=9)
    assert rep["defects"] == 0, [(d["index"], d["reason"]) for d in rep["defect_flights"]]
