"""An in-flight param/set's margin check runs on the services' worker, off the tick
(holofc.core.requests): the request's tick only plans the set, the verdict is taken a
fixed CHECK_S later on every clock, and the reply goes out then. In lockstep a hover."""

from __future__ import annotations

import json
import sys

import pytest

from holofc.core.requests import CHECK_S
from holofc.daemon.services import CHECK_SWITCH_INTERVAL_S, CheckWorker
from holofc.daemon.supervisor import State
from holofc.params import GAIN_PRESETS, Params
from holofc.sim.lockstep import CoreFaults, LockstepConfig, run_lockstep

MISSION = {"idle_s": 0.5, "takeoff_s": 2.5, "settle_s": 0.5, "ramp_s": 1.0, "land_s": 2.5}
T_AIR = 5.0
SOFT = {"gains.K_w1": [45.0] * 3, "gains.K_w2": [675.0] * 3, "gains.K_w3": [3375.0] * 3}


@pytest.fixture(scope="module")
def flown():
    p = Params()
    p = p.replace(controller=p.controller.replace(gains_preset="realistic"),
                  gains=GAIN_PRESETS["realistic"])
    reqs = ((T_AIR, "param/set", json.dumps({"changes": SOFT}).encode()),
            # while the first is checked: refused, not queued
            (T_AIR + 0.02, "param/set", json.dumps({"changes": {"gains.k_H": 0.5}}).encode()),
            (T_AIR + 0.5, "param/set", json.dumps({"changes": {"gains.k_H": 1000.0}}).encode()))
    seen = []   # per tick: (core.ticks, param/set requests, replies, K_w1[0], state)

    def hook(core, t_s):
        if seen or core.step != core.run_step:
            return
        step = core.step

        def watched(t_ns, tick, missed, inp):
            n_req = sum(r.path == "param/set" for r in inp.requests)
            out = step(t_ns, tick, missed, inp)
            seen.append((core.ticks, n_req, [obj for _, obj in out.replies],
                         core.stack.controller.gains.K_w1[0], core.sup.state))
            return out
        core.step = watched     # the core's documented seam (holofc.core.pipeline)
        seen.append((core.ticks, 0, [], core.stack.controller.gains.K_w1[0], None))

    r = run_lockstep(LockstepConfig(scenario="hover", duration_s=4.0, seed=2,
                                    core_faults=CoreFaults(requests=reqs), mission=MISSION),
                     p, core_hook=hook)
    return r, seen[1:]


def test_the_verdict_is_taken_check_s_after_the_request(flown):
    r, seen = flown
    assert r.outcome == "completed", r.reason
    req = [(k, n) for k, n, _, _, _ in seen if n]
    assert [n for _, n in req] == [1, 1, 1]
    state = {k: st for k, _, _, _, st in seen}
    assert all(state[k] is State.FLYING for k, _ in req)
    replies = {k: rep for k, _, rep, _, _ in seen if rep}
    delay = round(CHECK_S * 500)
    k0, k1, k2 = (k for k, _ in req)
    # the second set, sent while the first is checked, is refused on its own tick
    assert replies[k1] == [{"ok": False, "in_force": {},
                            "reason": "a parameter set is being checked already; send it "
                                      "again"}]
    # no reply on the request's tick; the verdict exactly `delay` ticks later
    assert k0 not in replies and k2 not in replies
    assert replies[k0 + delay][0]["ok"] is True
    assert replies[k0 + delay][0]["in_force"]["gains.K_w1"] == [45.0] * 3
    assert replies[k2 + delay][0]["ok"] is False
    assert "null-space step" in replies[k2 + delay][0]["reason"]
    # the gains hold until the verdict, then blend in (over BLEND_S) to the new set
    kw = {k: w for k, _, _, w, _ in seen}
    kw0 = GAIN_PRESETS["realistic"].K_w1[0]
    assert kw[k0 + delay - 1] == kw[k0] == kw0
    first_step = next(k for k in sorted(kw) if k > k0 + delay and kw[k] != kw0)
    assert first_step <= k0 + delay + 10       # BLEND_EVERY ticks
    assert min(kw0, 45.0) < kw[first_step] < max(kw0, 45.0)
    assert r.core.stack.controller.gains.K_w1 == (45.0,) * 3


def test_the_worker_hands_the_gil_back_and_restores_the_interval():
    w = CheckWorker()
    prev = sys.getswitchinterval()
    try:
        seen = w.submit(sys.getswitchinterval).result(timeout=10)
    finally:
        w.close()
    assert seen == pytest.approx(CHECK_SWITCH_INTERVAL_S)
    assert sys.getswitchinterval() == prev
