"""Live parameters and commands: request checks, all-or-nothing transactions, atomic save.

Requests go into the flight core as the daemon hands them over (a CoreInput's requests,
decided at the next tick); param/save is written as the daemon's worker writes it.
"""

import os

import pytest
from core_rig import CoreRig

from holofc.core.pipeline import FlightCore
from holofc.daemon.config import config_from_dict
from holofc.daemon.params_tx import is_live, param_rows, plan, save_params
from holofc.daemon.services import RequestError, parse_object
from holofc.daemon.supervisor import Action, State
from holofc.params import ParamError, Params, load_params


@pytest.fixture
def daemon(tmp_path):
    pfile = tmp_path / "params.toml"
    save_params(Params(), pfile)
    (tmp_path / "daemon.toml").write_text(f'[daemon]\nparams = "{pfile}"\n[log]\nenabled = false\n')
    cfg = config_from_dict({"daemon": {"params": str(pfile)}, "log": {"enabled": False}},
                           source=str(tmp_path / "daemon.toml"))
    rig = CoreRig(FlightCore(cfg, load_params(pfile)))
    rig.step()
    return rig


def ask(rig, path, obj=None, raw=None):
    return rig.ask(path, obj, raw)


def snapshot(rig):
    d = rig.core
    st = d.stack
    return (d.params, d.param_gen, st.controller.gains, st.controller.cost,
            st.smith.gains if st.smith else None, st)


def test_parse_object_refuses_what_is_not_a_request():
    assert parse_object(None, {"path": False}) == {}
    assert parse_object(b'{"keys": []}', {"keys": True}) == {"keys": []}
    for payload, match in [(b"\xff", "not UTF-8"), (b"{", "not JSON"), (b"[1]", "JSON object"),
                           (b'{"x": 1}', "unknown field 'x'"), (b"{}", "missing field 'keys'")]:
        with pytest.raises(RequestError, match=match):
            parse_object(payload, {"keys": True})


def test_bad_payloads_are_refused_counted_and_change_nothing(daemon):
    d = daemon
    before = snapshot(d)
    cases = [("param/set", b"not json"), ("param/set", b"[]"), ("param/set", b'{"chages": {}}'),
             ("param/set", b'{"changes": {}}'), ("param/get", b'{"keys": "gains.k_H"}'),
             ("cmd/arm", b'{"force": true}'), ("cmd/fly", b"{}"),
             ("cmd/fly", b'{"scenario": "eight", "duration_s": -1}'),
             ("cmd/fly", b'{"scenario": "eight", "duration_s": true}'),
             ("cmd/selfdestruct", b"{}"), ("param/**", None)]
    for path, raw in cases:
        r = ask(d, path, raw=raw or b"")
        assert r["ok"] is False and r["reason"], (path, raw)
        if path.startswith("cmd/"):
            assert r["state"] == "DISARMED"
    assert d.core.services.rejected == len(cases)
    assert snapshot(d) == before


def test_param_list_and_get(daemon):
    rows = ask(daemon, "param/list")
    assert isinstance(rows, list)
    by_key = {r["key"]: r for r in rows}
    assert set(by_key["gains.K_p1"]) == {"key", "value", "unit", "lo", "hi", "choices", "doc",
                                         "live"}
    assert by_key["gains.K_p1"]["live"] and by_key["nullspace.k_h2"]["live"]
    assert by_key["controller.smith_kp"]["live"] and not by_key["vehicle.mass_kg"]["live"]
    r = ask(daemon, "param/get", {"keys": ["gains.k_H", "vehicle.mass_kg"]})
    assert r == {"ok": True, "values": {"gains.k_H": 1.0, "vehicle.mass_kg": 1.32},
                 "reason": ""}
    r = ask(daemon, "param/get", {"keys": ["gains.nope"]})
    assert r["ok"] is False and "gains.nope: unknown key" in r["reason"]


@pytest.mark.parametrize("changes, match", [
    ({"gains.k_H": 2.0, "gains.K_p3": [1e5, 857.0, 857.0]}, "not Hurwitz"),
    ({"gains.k_H": 2.0, "nullspace.k_h2": -1.0}, r"nullspace\.k_h2 = -1\.0 .* below its minimum"),
    ({"gains.k_H": 2.0, "gains.K_p1": 30.0}, r"gains\.K_p1: expected a list of 3 numbers"),
    ({"gains.k_H": 2.0, "controller.smith_kp": "8"}, r"controller\.smith_kp: expected a number"),
    ({"gains.k_H": 2.0, "controller.smith_ki": float("nan")}, "must be finite"),
    ({"gains.k_H": 2.0, "gains.k_X": 1.0}, r"gains\.k_X: unknown key"),
    ({"gains.k_H": 2.0, "weather.wind": 1.0}, "unknown section 'weather'"),
    ({"gains.k_H": 2.0, "k_H": 1.0}, "a key is section.name"),
])
def test_a_set_with_one_bad_value_changes_nothing(daemon, changes, match):
    d = daemon
    before = snapshot(d)
    r = ask(d, "param/set", {"changes": changes})
    assert r["ok"] is False and r["in_force"] == {}
    assert __import__("re").search(match, r["reason"]), r["reason"]
    assert snapshot(d) == before
    assert d.core.services.refused == 1


def test_a_good_multi_key_set_takes_effect_at_once(daemon):
    rig = daemon
    d = rig.core
    st = d.stack
    old_cost, old_gains = st.controller.cost, st.controller.gains
    changes = {"gains.K_p1": [31.0, 31.0, 31.0], "gains.K_p2": [310.0, 310.0, 310.0],
               "gains.K_p3": [1050.0, 1050.0, 1050.0], "nullspace.k_h2": 2.0,
               "controller.smith_kp": 6.0}
    assert d.params.gains.K_p1 != (31.0,) * 3 and d.params.nullspace.k_h2 != 2.0
    r = ask(rig, "param/set", {"changes": changes})
    assert r == {"ok": True, "in_force": changes, "reason": ""}
    assert d.param_gen == 1  # one generation: one tick boundary
    assert d.stack is st  # live keys swap objects inside the running stack
    assert st.controller.gains is d.params.gains and st.controller.gains is not old_gains
    assert st.controller.gains.K_p3 == (1050.0,) * 3
    assert st.controller.cost is not old_cost and st.controller.cost.k_h2 == 2.0
    assert st.smith.gains.kp == 6.0
    assert ask(rig, "param/get", {"keys": ["nullspace.k_h2"]})["values"] == {"nullspace.k_h2": 2.0}


def test_non_live_keys_only_while_disarmed(daemon):
    rig = daemon
    d = rig.core
    r = ask(rig, "param/set", {"changes": {"controller.velocity_filter_hz": 10.0}})
    assert r["ok"] is True and d.stack.params.controller.velocity_filter_hz == 10.0  # rebuilt
    for state, action in ((State.ARMED, Action.IDLE), (State.FLYING, Action.MISSION)):
        # the supervisor put there by hand: apply_params asks it only for its state
        d.sup.state, d.sup.action = state, action
        before = snapshot(rig)
        ok, why = d.apply_params({"gains.k_H": 0.5, "vehicle.mass_kg": 1.5})
        assert ok is False
        assert why == "vehicle.mass_kg is not live-settable; edit the file and restart"
        assert snapshot(rig) == before
        assert d.apply_params({"gains.k_H": 0.5})[0] is True
    d.sup.state, d.sup.action = State.DISARMED, Action.OFF
    r = ask(rig, "param/set", {"changes": {"rates.control_hz": 400.0}})
    assert r["ok"] is False and "must equal rates.control_hz" in r["reason"]
    assert is_live("gains.K_w3") and not is_live("controller.tilt_feedback")


def test_plan_is_pure():
    p = Params()
    new, keys = plan(p, {"gains.k_H": 3.0}, live_only=True)
    assert p.gains.k_H == 1.0 and new.gains.k_H == 3.0 and keys == ["gains.k_H"]
    with pytest.raises(ParamError, match="non-empty"):
        plan(p, {}, live_only=True)
    assert {r["key"] for r in param_rows(p)} >= {"gains.K_p1", "rates.control_hz"}


def test_save_is_atomic_and_reloads_equal(daemon, tmp_path):
    rig = daemon
    d = rig.core
    ask(rig, "param/set", {"changes": {"gains.k_H": 0.25, "nullspace.k_h2": 3.0}})
    target = d.cfg.daemon.params
    r = ask(rig, "param/save", {})
    assert r == {"ok": True, "path": target, "reason": ""}
    assert load_params(target) == d.params
    assert [f for f in os.listdir(tmp_path) if f.endswith(".tmp")] == []
    other = str(tmp_path / "other.toml")
    assert ask(rig, "param/save", {"path": other})["ok"] is True
    assert load_params(other) == d.params
    for bad in ("relative.toml", "/etc/holofc-evil.toml", str(tmp_path / "x.txt"),
                str(tmp_path / "sub" / ".." / "y.toml"),
                # control characters: a NUL made the worker raise and no reply came (issue 24)
                str(tmp_path / "a\x00b.toml"), str(tmp_path / "a\nb.toml")):
        r = ask(rig, "param/save", {"path": bad})
        assert r["ok"] is False and r["reason"], bad
        assert not os.path.exists(bad if bad.startswith("/") else tmp_path / bad)


def test_save_never_writes_over_the_config_or_a_foreign_file(daemon, tmp_path):
    rig = daemon
    cfg_file = tmp_path / "daemon.toml"
    before = cfg_file.read_text()
    r = ask(rig, "param/save", {"path": str(cfg_file)})
    assert r["ok"] is False and "the daemon's configuration" in r["reason"]
    assert cfg_file.read_text() == before
    foreign = tmp_path / "notes.toml"
    foreign.write_text("# my notes\nx = 1\n")
    r = ask(rig, "param/save", {"path": str(foreign)})
    assert r["ok"] is False and "not a holofc params file" in r["reason"]
    assert foreign.read_text() == "# my notes\nx = 1\n"


def test_a_failed_save_leaves_the_file_as_it_was(daemon, tmp_path, monkeypatch):
    d = daemon
    target = d.core.cfg.daemon.params
    old = open(target).read()
    ask(d, "param/set", {"changes": {"gains.k_H": 0.75}})

    def boom(src, dst):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "replace", boom)
    r = ask(d, "param/save", {})
    assert r["ok"] is False and "No space left" in r["reason"]
    assert open(target).read() == old
    assert [f for f in os.listdir(tmp_path) if f.endswith(".tmp")] == []


def test_commands_refused_with_reasons(daemon):
    d = daemon
    r = ask(d, "cmd/arm", {})
    assert r["ok"] is False and r["state"] == "DISARMED" and "uC link not alive" in r["reason"]
    r = ask(d, "cmd/fly", {"scenario": "eight"})
    assert r["ok"] is False and "fly needs ARMED" in r["reason"]
    assert ask(d, "cmd/land", {})["ok"] is False
    assert ask(d, "cmd/status")["ok"] is True
    assert ask(d, "cmd/disarm", {})["ok"] is True
    r = ask(d, "cmd/kill", {})
    assert r == {"ok": True, "state": "KILLED", "reason": ""}
    assert ask(d, "cmd/disarm", {})["state"] == "DISARMED"
