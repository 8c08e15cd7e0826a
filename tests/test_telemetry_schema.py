"""telemetry/state against its JSON Schema (holofc.ground.telemetry_schema, the schema of
holofc view's /holofc/telemetry channel): every state the daemon publishes in a lockstep
hover, from DISARMED through the flight's phases to DISARMED again, built by the daemon's
own Daemon.state_obj on the lockstep's FlightCore; and the validator itself, on objects
that break the schema. tests/test_ground_view.py validates the real daemon's messages."""

from __future__ import annotations

import json
import types

from holofc.ground.telemetry_schema import telemetry_schema, validate


def _daemon_state_obj(core, t_s: float, timing, gc_watch, mocap_q) -> dict:
    """Daemon.state_obj (holofc/daemon/loop.py) on the lockstep's core: the daemon's
    additions (loop, gc, log_path, rpy_d, alpha_des, mocap.overwritten) by its own code."""
    from holofc.daemon.loop import Daemon

    shell = types.SimpleNamespace(core=core, _now_s=lambda: t_s, timing=timing, _inbox=None,
                                  mocap_q=mocap_q, gc_watch=gc_watch, log_path=None)
    return Daemon.state_obj(shell)


def test_every_state_of_a_lockstep_hover_validates():
    from holofc.daemon.loop import MocapQueue
    from holofc.daemon.telemetry import GcWatch, TimingStats, state_json_py
    from holofc.sim.lockstep import LockstepConfig, run_lockstep

    schema = telemetry_schema()
    timing, gc_watch, mocap_q = TimingStats(500), GcWatch(), MocapQueue()
    seen, bad, nxt = set(), [], [0.0]

    def after(core, world, t_s, out):
        timing.add_period(1000)       # loop figures to report (the shell's, not timed here)
        timing.add_compute(50_000, 40_000)
        if t_s >= nxt[0]:             # telemetry's 50 Hz
            nxt[0] = t_s + 0.02
            obj = json.loads(state_json_py(_daemon_state_obj(core, t_s, timing, gc_watch,
                                                             mocap_q)))
            seen.add((obj["state"], obj["phase"]))
            errs = validate(obj, schema)
            if errs and len(bad) < 5:
                bad.append((t_s, errs[:5]))
        return False

    res = run_lockstep(LockstepConfig(scenario="hover", duration_s=1.0, seed=1),
                       after_tick=after)
    assert res.outcome == "completed", res.reason
    assert not bad, bad
    # the flying branch (reference, errors, H non-null) and the ground's were both seen
    assert {("DISARMED", ""), ("ARMED", ""), ("FLYING", "hover"), ("FLYING", "land")} <= seen


def test_schema_refuses_what_it_should_and_names_paths_for_plots():
    schema = telemetry_schema()
    props = schema["properties"]
    # what the layout's plots read is in the schema (Foxglove's path completion)
    assert props["loop"]["properties"]["period_error_us"]["properties"]["p99"]
    assert props["links"]["properties"]["imu"]["properties"]["crc_errors"]
    assert props["e_P_W"]["maxItems"] == 3 and props["wbar_cmd"]["maxItems"] == 4
    assert validate({"state": "DISARMED"}, schema)          # most keys missing
    good = {"p_W": [0.0, 1.0, None]}
    assert validate(good, {"type": "object", "properties": {"p_W": props["p_W"]}}) == []
    sub = {"type": "object", "properties": {k: props[k] for k in ("p_W", "state", "H",
                                                                   "saturation")},
           "additionalProperties": False}
    errs = validate({"p_W": [0.0, 1.0], "state": "FLYNG", "H": "big", "saturation": 1.5,
                     "extra": 1}, sub)
    text = "\n".join(errs)
    assert "p_W: 2 items, at least 3" in text
    assert "state: 'FLYNG' not one of" in text
    assert "H: str big, expected number/null" in text
    assert "saturation: float 1.5, expected integer" in text
    assert "'extra' not in the schema" in text
    assert validate(True, {"type": "integer"}) and validate(float("nan"), {"type": "number"})
