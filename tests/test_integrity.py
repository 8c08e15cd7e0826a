"""Flight integrity (issue 21): inputs that are well formed and wrong, flown in lockstep.

Each case was a loss of the vehicle on main at 2c9dfca (the issue lists them): zero
poses "landed" it at 1 m, a yaw offset or a flip was taken though the gyros saw no
rotation, +-3e38 m started a landing at 3e38, a frozen stream drifted it 12 m, four
refused poses that agreed among themselves re-anchored it anywhere, and parameter sets
that passed "in range, Hurwitz" crashed it. Now each ends completed or in a safe landing:
never the motors stopped in the air, a tilt over 0.5 rad, or a crash. A few seconds each.
"""

from __future__ import annotations

import json
import time

import pytest

from holofc.control.stability import REQUIRED, check_gains
from holofc.daemon.config import FailsafeSection
from holofc.daemon.supervisor import Action, Health, State, Supervisor
from holofc.params import GAIN_PRESETS, Params
from holofc.sim.lockstep import CoreFaults, LockstepConfig, run_lockstep

MISSION = {"idle_s": 0.5, "takeoff_s": 2.5, "settle_s": 0.5, "ramp_s": 1.0, "land_s": 2.5}
T_AIR = 6.0


@pytest.fixture(scope="module")
def params():
    p = Params()
    return p.replace(controller=p.controller.replace(gains_preset="realistic"),
                     gains=GAIN_PRESETS["realistic"])


def fly(params, scenario="hover", mocap=(), requests=(), **kw):
    kw.setdefault("mission", MISSION)
    return run_lockstep(LockstepConfig(scenario=scenario, duration_s=kw.pop("duration", 6.0),
                                       seed=kw.pop("seed", 1),
                                       core_faults=CoreFaults(mocap=mocap, requests=requests),
                                       **kw), params)


def safe(r, max_stop_m=0.05, max_touchdown_m_s=1.0):
    """Never the motors stopped in the air, a tilt over 0.5 rad, a hard touchdown."""
    tr = r.truth
    assert r.outcome in ("completed", "landed_failsafe"), r.reason
    assert tr["attitude_error_max_rad"] < 0.5
    assert tr["motors_stopped"]["height_m"] < max_stop_m, tr["motors_stopped"]
    assert all(t["speed_m_s"] < max_touchdown_m_s for t in tr["touchdowns"]), tr["touchdowns"]


# -- mocap against the vehicle's physics ------------------------------------------------------
@pytest.mark.parametrize("scenario", ["hover", "eight"])
def test_zero_poses_are_refused_and_never_land_it_in_the_air(params, scenario):
    """Was: the estimate jumped to z = 0, the daemon "landed", STOP at 1.0 m."""
    r = fly(params, scenario, mocap=(("zeros", T_AIR, 0.0, 3.0),), duration=8.0)
    safe(r)
    assert r.counters["faults"] == ["mocap_inconsistent"]
    est = r.counters["estimator"]
    # the true poses after: taken at once (latency-compensated prediction within the
    # gate) or after a re-anchoring consistent with the physics
    assert est["rejected_zero"] >= 590 and est["reanchored"] <= 1
    # the inputs healthy again: it may arm
    assert r.core.sup.state is State.DISARMED
    assert r.core.sup.arm_check(r.core.health) is None


@pytest.mark.parametrize("kind, rad", [("yaw", 0.5), ("yaw", 3.14159), ("flip", 3.14159)])
def test_an_attitude_the_gyros_did_not_see_is_refused(params, kind, rad):
    """Was: a 0.5 rad yaw held, or a pi flip for 0.5 s, taken: STOP at 1.1 m or a flip.
    Now the poses are taken for their position only (the attitude stays the gyros'), and
    the vehicle lands on mocap z (mocap_attitude)."""
    r = fly(params, mocap=((kind, T_AIR, rad, 20.0 if rad < 1 else 0.5),))
    safe(r, max_stop_m=0.01)
    assert r.counters["faults"] == ["mocap_attitude"]
    assert r.counters["estimator"]["rejected_attitude"] > 50


def test_absurd_coordinates_are_refused(params):
    """Was: +-3e38 m taken, a landing planned from z = 3e38, STOP at 1.1 m."""
    r = fly(params, mocap=(("absurd", T_AIR, 3e38, 2.0),))
    safe(r)
    assert r.counters["estimator"]["rejected_absurd"] >= 390
    assert r.counters["faults"] == ["mocap_inconsistent"]


def test_it_cannot_be_armed_again_while_the_poses_lie(params):
    """Was: re-armed at once after the zero-pose "landing". Zeros that go on after the
    blind landing: every pose refused on the ground too, arming refused."""
    r = fly(params, mocap=(("zeros", T_AIR, 0.0, 60.0),))
    # a whole blind landing on dead reckoning (6.6 s). With the constant-speed touchdown
    # (reference.BLIND_TOUCHDOWN_M_S) seed 1 stops at 0.003 m, touching down at 0.13 m/s
    # (seeds 1-6: <= 0.003 m, <= 0.22 m/s); before it 0.03-0.20 m and 0.8-2.0 m/s
    assert r.outcome == "landed_failsafe", r.reason
    safe(r, max_stop_m=0.02, max_touchdown_m_s=0.35)
    assert r.truth["attitude_error_max_rad"] < 0.1
    core = r.core
    assert core.sup.state is State.DISARMED
    why = core.sup.arm_check(core.health)
    assert why is not None and why.startswith("mocap not fresh"), why


def test_a_frozen_stream_is_stale(params):
    """Was: the same pose with fresh seq and stamps taken for 20 s, 12 m of drift."""
    r = fly(params, mocap=(("frozen", T_AIR, 0.0, 20.0),))
    # a whole blind landing on dead reckoning. Its descent used to decelerate to rest
    # 5 cm under the take-off height: the vehicle, down 0.9 s before the reference,
    # was lifted 0.10 m off the ground again and fell from there when the motors
    # stopped (1.42 m/s). Now it goes through the ground at a constant 0.25 m/s
    # (reference.BLIND_TOUCHDOWN_M_S): stopped at 0.000 m, touchdowns 0.00 and 0.05 m/s
    # (seeds 1-6: stopped <= 0.014 m, touchdowns <= 0.52 m/s)
    safe(r, max_stop_m=0.02, max_touchdown_m_s=0.35)
    assert r.counters["estimator"]["rejected_frozen"] > 1000
    assert r.counters["faults"] == ["mocap_inconsistent"]
    assert r.truth["position_error_m"]["max"] < 0.5


def test_a_frozen_stream_on_the_flight_profile(params):
    """The same on the `flight` vehicle, whose hover needs ~1.04-1.1 of the model's
    thrust (thrust map -2 %, mass +2 %, gusts): dead reckoning takes the model's
    acceleration for the truth, the controller holds the model's weight and the
    vehicle sinks, down within 2 s of the fault at 1.12 m/s (seeds 1-6: 0.83-1.14 m/s),
    before the descent's touchdown phase. A bound a regression breaks, not the 0.5 m/s
    promised: what is left of issue 21 item 1 (docs/operations.md)."""
    r = fly(params, mocap=(("frozen", T_AIR, 0.0, 20.0),), realism="flight")
    safe(r, max_stop_m=0.02, max_touchdown_m_s=1.3)
    assert r.counters["faults"] == ["mocap_inconsistent"]


def test_it_cannot_be_armed_on_a_frozen_stream(params):
    """A frozen stream that goes on after the blind landing: on the ground its poses are
    not refused (a noise-free simulator at rest repeats its pose), but arming on them is,
    with a reply that names it."""
    r = fly(params, mocap=(("frozen", T_AIR, 0.0, 60.0),), duration=6.0)
    assert r.outcome in ("completed", "landed_failsafe"), r.reason
    core = r.core
    assert core.sup.state is State.DISARMED
    why = core.sup.arm_check(core.health)
    assert why is not None and why.startswith("mocap frozen"), why
    ok, reply = core.sup.arm(99.0, core.health)
    assert not ok and "bit for bit" in reply


def test_the_frozen_arm_check_needs_a_run_of_repeats():
    """One repeated pose is not a frozen stream; FROZEN_ARM_N in a row are."""
    from holofc.control.estimator import FROZEN_ARM_N, PoseEstimator
    est = PoseEstimator()
    q = (1.0, 0.0, 0.0, 0.0)
    for k in range(30):   # moving: the last bits change
        est.on_mocap(k * 0.005, (0.1, 0.2, 0.01 + 1e-7 * k), q)
    assert est.frozen_run == 0
    for k in range(30, 30 + FROZEN_ARM_N):
        est.on_mocap(k * 0.005, (0.1, 0.2, 0.5), q)
    assert est.frozen_run == FROZEN_ARM_N - 1
    est.on_mocap(0.5, (0.1, 0.2, 0.5), q)
    assert est.frozen_run >= FROZEN_ARM_N


def test_poses_outside_the_volume_are_refused(params):
    r = fly(params, mocap=(("volume", T_AIR, 10.0, 1.0),))
    safe(r)
    assert r.counters["estimator"]["rejected_volume"] >= 190


def test_a_second_source_is_refused_pose_by_pose(params):
    """Another body 0.5 m away, 2.5 ms after each of ours: refused one by one, the
    flight goes on (no run of refusals: ours are taken between)."""
    r = fly(params, "eight", mocap=(("second_source", T_AIR, 0.5, 2.0),), duration=8.0)
    assert r.outcome == "completed", r.reason
    assert r.core.stack.estimator.stats.refused_run_max <= 2


def test_a_jump_no_acceleration_can_make_never_re_anchors(params):
    """Was: 4 refused poses that agreed with one another re-anchored the estimate on
    them, whatever they said. A 0.3 m offset held 2 s: refused (dead reckoning cannot
    have drifted 0.3 m in 20 ms), a blind landing; the true poses after it agree with
    the dead reckoning and re-anchor it."""
    r = fly(params, mocap=(("offset", T_AIR, 0.3, 2.0),))
    safe(r)
    est = r.counters["estimator"]
    assert est["reanchor_refused"] > 100 and est["reanchored"] >= 1
    assert r.core.summary()["estimator_status"]["refused_run_max"] >= 20


# -- the flight volume ----------------------------------------------------------------------
def test_a_mission_outside_the_volume_is_refused_before_take_off(params):
    r = fly(params, failsafe={"volume_z_max_m": 0.8})
    assert r.outcome == "not_flown"
    refusals = [e[2] for e in r.events if e[1] == "cmd" and e[2].startswith("fly: refused")]
    assert refusals and "leaves the flight volume" in refusals[0]
    assert "z = 0.8" in refusals[0] or "z = 0.9" in refusals[0] or "z = 1" in refusals[0]


def test_leaving_the_volume_is_a_failsafe(params):
    """The volume ends 5 mm from the hover point; mocap (taken: within the gate) puts
    the vehicle 8 mm along x: outside, the volume failsafe lands where it is."""
    r = fly(params, failsafe={"volume_x_max_m": 0.005},
            mocap=(("offset", T_AIR, 0.008, 0.5),))
    safe(r)
    assert r.counters["faults"][0] == "volume"
    fs = [e for e in r.events if e[1] == "failsafe"]
    assert fs[0][0] - T_AIR < 0.01


# -- landed needs evidence besides mocap z ----------------------------------------------------
def test_landed_is_not_believed_from_refused_or_stale_poses():
    sup = Supervisor(FailsafeSection())
    h = Health(finite=True, z_m=0.0, speed_m_s=0.0, mocap_age_s=0.005)
    assert sup.landed(h)
    h.mocap_refusing = True
    assert not sup.landed(h)
    h.mocap_refusing, h.mocap_age_s = False, 0.2
    assert not sup.landed(h)


def test_inconsistent_mocap_is_never_a_stop_in_the_air():
    from holofc.daemon.supervisor import FAULT_ACTION, Fault

    assert FAULT_ACTION[Fault.MOCAP_INCONSISTENT] is Action.BLIND
    assert FAULT_ACTION[Fault.MOCAP_ATTITUDE] is Action.LAND
    assert FAULT_ACTION[Fault.VOLUME] is Action.LAND


# -- parameter sets in flight -------------------------------------------------------------------
_KNOWN_BAD = [
    {"controller.smith_kd": 10.0},
    {"gains.K_w1": [300.0] * 3, "gains.K_w2": [3e4] * 3, "gains.K_w3": [1e6] * 3},
    {"gains.K_w1": [1.0] * 3, "gains.K_w2": [1.0] * 3, "gains.K_w3": [0.5] * 3},
    {"gains.k_H": 1000.0},
]


def test_the_stability_check_refuses_the_known_bad_sets_and_passes_the_presets(params):
    for name in ("ideal", "realistic"):
        reasons, margins, _ = check_gains(params.replace(gains=GAIN_PRESETS[name]))
        assert reasons == [], (name, reasons)
    for bad in _KNOWN_BAD:
        by_sec: dict = {}
        for k, v in bad.items():
            sec, key = k.split(".")
            by_sec.setdefault(sec, {})[key] = tuple(v) if isinstance(v, list) else v
        p = params.replace(**{sec: getattr(params, sec).replace(**ch)
                              for sec, ch in by_sec.items()})
        reasons, _, _ = check_gains(p)
        assert reasons, bad
    # the realistic preset's own margins (bisection; docs/operations.md quotes them)
    _, m, figs = check_gains(params, measure=True)
    att = next(x for x in m if x.loop == "attitude")
    # (1.63x with the Smith PID's kp 16 of issue 20; 1.32x at kp 8)
    assert REQUIRED["gain_hi"] <= att.gain_hi < 2.0 and att.delay_s >= REQUIRED["delay_s"]
    assert figs["separation"] == pytest.approx(1.68, abs=0.01)
    # it runs in the parameter transaction: its time is a figure, printed (holofc bench
    # is where timing claims live)
    t0 = time.perf_counter()
    check_gains(params)
    print(f"\ncheck_gains: {(time.perf_counter() - t0) * 1e3:.1f} ms")


def test_known_bad_sets_are_refused_in_flight_and_a_good_one_blends_in(params):
    reqs = tuple((T_AIR + 0.3 * i, "param/set", json.dumps({"changes": c}).encode())
                 for i, c in enumerate(_KNOWN_BAD))
    good = {"gains.K_w1": [45.0] * 3, "gains.K_w2": [675.0] * 3, "gains.K_w3": [3375.0] * 3}
    reqs += ((T_AIR + 1.5, "param/set", json.dumps({"changes": good}).encode()),)
    r = fly(params, requests=reqs, duration=8.0)
    assert r.outcome == "completed", r.reason
    replies = r.counters["extra_replies"]
    assert [x["ok"] for x in replies] == [False] * 4 + [True]
    assert all("margins" in x["reason"] for x in replies[:4])
    assert "unstable" in replies[0]["reason"] and "null-space" in replies[3]["reason"]
    assert r.core.stack.controller.gains.K_w1 == (45.0,) * 3   # the blend has ended
    # (0.15 rad at the touchdown with the softer K_w, 17.7 s; 0.03 without the set)
    assert r.truth["attitude_error_max_rad"] < 0.25   # 0.215 rad measured (0.5: lost)


def test_frozen_arming_check_is_off_only_for_noise_free_poses():
    """Noise-free poses repeat bit for bit at rest: lockstep turns the frozen-stream
    arming check off for them (else no noise-free flight could arm), and only for them."""
    from holofc.control.estimator import FROZEN_ARM_N
    from holofc.sim.lockstep.config import LockstepConfig, lockstep_daemon_config

    def n(**kw):
        return lockstep_daemon_config(LockstepConfig(**kw)).failsafe.arm_frozen_poses

    assert n() == FROZEN_ARM_N == 20
    assert n(realism="flight") == FROZEN_ARM_N
    assert n(sensor_noise=False) == 0 and n(realism="ideal") == 0
    assert n(sensor_noise=False, failsafe={"arm_frozen_poses": 5}) == 5
