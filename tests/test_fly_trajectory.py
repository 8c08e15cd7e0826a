"""Trajectory files through the daemon: cmd/fly {"trajectory": ...} parsed by the
services, checked by the FlightCore over ticks, refused with the reason or flown, and
recorded in the flight log; and the Python client (holofc.client) that sends them,
flown in lockstep (deterministic from the seed)."""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import pytest

from holofc.client import RefusedError, Vehicle, poses_to_csv
from holofc.control import trajfile
from holofc.daemon.services import Services
from holofc.params import Params

ROOT = Path(__file__).resolve().parent.parent
DATA = ROOT / "holofc/data/trajectories"
#: the campaign's short mission (idle 0.5, take-off 2.5, ...): a flight in ~1 s of CPU
SHORT = {"idle_s": 0.5, "takeoff_s": 2.5, "settle_s": 0.5, "ramp_s": 1.0, "land_s": 2.5}
#: a 5 s pass: 0.4 m along x and back up 0.2 m, pitching 0.2 rad and yawing 0.5 rad
POSES = [(0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0), (2.5, 0.4, 0.1, 1.1, 0.0, 0.2, 0.3),
         (5.0, 0.3, 0.0, 1.2, 0.0, 0.0, 0.5)]


class _Host:
    params = Params()

    def __init__(self):
        self.flown = []

    def state_name(self):
        return "ARMED"

    def command(self, name, args):
        return True, ""

    def fly_trajectory(self, text, finish):
        self.flown.append(text)
        finish(False, "infeasible: because", {"feasible": False})


def test_services_route_and_refuse():
    host = _Host()
    s = Services(host)
    replies = []
    s.handle("cmd/fly", json.dumps({"trajectory": "t,x\n"}).encode(), replies.append)
    assert host.flown == ["t,x\n"]
    assert replies[-1] == {"ok": False, "state": "ARMED", "reason": "infeasible: because",
                           "feasibility": {"feasible": False}}
    assert s.refused == 1
    for bad, why in (({"trajectory": "x", "scenario": "eight"}, "a trajectory or a scenario"),
                     ({"trajectory": 3}, "the trajectory file's text"),
                     ({"trajectory": "x" * (256 * 1024 + 1)}, "more than"),
                     ({}, "or a trajectory")):
        s.handle("cmd/fly", json.dumps(bad).encode(), replies.append)
        assert replies[-1]["ok"] is False and why in replies[-1]["reason"]
    assert s.rejected == 4 and len(host.flown) == 1


def test_daemon_refuses_with_the_reason_then_flies():
    """Not ARMED, a hover at roll 80 deg pitch 80 deg, a file leaving the flight volume:
    each refused by the daemon with its reason (and nothing flies); then a pass flies,
    the vehicle lands, and the trajectory's phase was flown."""
    text = poses_to_csv(POSES)
    with Vehicle.lockstep(seed=5, mission=SHORT) as v:
        with pytest.raises(RefusedError, match="fly needs ARMED"):
            v.fly(text)
        v.wait_ready()
        v.arm(retry_s=5.0)
        v.wait_armed_idle()
        with pytest.raises(RefusedError, match=r"infeasible: tilt alpha_\d beyond its end "
                                               "stop") as exc:
            v.fly(DATA / "hover_roll80_pitch80.csv")
        assert exc.value.reply["state"] == "ARMED"
        assert exc.value.reply["feasibility"]["maxima"]["tilt_abs_max_deg"] > 90.0
        with pytest.raises(RefusedError, match="leaves the flight volume in x"):
            v.fly(DATA / "leaves_volume.csv")
        assert v.status() == "ARMED"
        reply = v.fly_poses(POSES)
        assert reply["ok"] and reply["state"] == "FLYING"
        assert reply["feasibility"]["feasible"]
        tel = v.wait_for_phase("trajectory", timeout_s=20.0)
        assert tel["state"] == "FLYING"
        v.wait_landed(timeout_s=30.0)
        v.disarm()
    res = v.link.result
    assert res.outcome == "completed"
    assert res.summary["scenario"] == "trajectory"
    assert res.truth["position_error_m"]["mean"] < 0.01


def test_flight_log_records_the_trajectory(tmp_path):
    from holofc.daemon.logrow import PHASE_CODES
    from holofc.flightlog import read_flightlog
    from holofc.sim.lockstep import LockstepConfig, run_lockstep

    text = poses_to_csv(POSES)
    log = tmp_path / "t.mcap"
    res = run_lockstep(LockstepConfig(trajectory=text, seed=2, mission=SHORT,
                                      log_path=str(log)))
    assert res.outcome == "completed"
    from mcap.reader import make_reader

    with open(log, "rb") as f:
        meta = [m.metadata for m in make_reader(f).iter_metadata() if m.name == "holofc_trajectory"]
    assert len(meta) == 1
    assert meta[0]["csv"] == text
    assert meta[0]["sha256"] == trajfile.parse_csv(text).sha256
    assert json.loads(meta[0]["feasibility"])["feasible"] is True
    data = read_flightlog(str(log))
    assert (data["phase"] == PHASE_CODES["trajectory"]).sum() >= 5.0 * 500 - 2


def _example():
    spec = importlib.util.spec_from_file_location("client_fly", ROOT / "examples/client_fly.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_client_example_flies_in_lockstep_deterministically():
    """examples/client_fly.py's fly(), as documented, against the emulated boards in
    lockstep (a 5 s pass here; the whole eight: test_client_example_eight, slow): the
    same seed gives the same flight."""
    ex = _example()
    path = poses_to_csv(POSES)
    out = []
    for _ in range(2):
        with Vehicle.lockstep(seed=11, mission=SHORT) as v:
            out.append(ex.fly(v, path))
    assert out[0] == out[1]
    assert out[0]["samples"] >= 9 and out[0]["mean_e_P_m"] < 0.01


@pytest.mark.slow
def test_client_example_eight():
    """The example as documented: `python examples/client_fly.py --lockstep`."""
    assert _example().main(["--lockstep", "--seed", "0"]) == 0


@pytest.mark.slow
def test_eight_file_tracks_as_the_builtin_eight_in_lockstep():
    """Done-when of issue 23: the built-in eight as a file within 5 % of the built-in
    eight's mean |e_P| (truth), over 8 seeds (one seed's spread is ~+-8 %)."""
    from holofc.sim.lockstep import LockstepConfig, run_lockstep

    text = (DATA / "eight_builtin.csv").read_text()
    e8, ef = [], []
    for seed in range(8):
        e8.append(run_lockstep(LockstepConfig(scenario="eight", seed=seed))
                  .truth["position_error_m"]["mean"])
        ef.append(run_lockstep(LockstepConfig(trajectory=text, seed=seed))
                  .truth["position_error_m"]["mean"])
    assert math.isclose(sum(ef), sum(e8), rel_tol=0.05)


# -- over Zenoh: holofc fly FILE and Vehicle.connect against the contract's fake daemon ----
@pytest.fixture
def fake_daemon():
    from test_ground import FakeDaemon

    d = FakeDaemon()
    yield d
    d.close()


def test_holofc_fly_uploads_the_file(fake_daemon, capsys, tmp_path):
    from holofc.cli import main

    f = tmp_path / "pass.csv"
    f.write_text(poses_to_csv(POSES))
    link = ("--zenoh-connect", fake_daemon.endpoint)
    assert main(["fly", str(f), *link]) == 1          # DISARMED: refused, the reason
    assert "fly needs ARMED" in capsys.readouterr().err
    assert main(["cmd", "arm", *link]) == 0
    assert main(["fly", str(f), "--json", *link]) == 0
    assert json.loads(capsys.readouterr().out.splitlines()[-1])["state"] == "FLYING"
    assert fake_daemon.queries[-1] == ("holofc/holo1/cmd/fly", {"trajectory": f.read_text()})
    assert main(["fly", str(tmp_path / "none.csv"), *link]) == 2   # unreadable: usage


def test_vehicle_over_zenoh(fake_daemon):
    tel = {"state": "DISARMED", "phase": "", "links": {"imu": {"up": True, "ok": 10},
                                                       "uc": {"up": True, "state": "ARMED"}},
           "mocap": {"age_ms": 3.0}}
    fake_daemon.start_telemetry(payload=tel)
    with Vehicle.connect(connect=fake_daemon.endpoint) as v:
        assert v.wait_ready(timeout_s=5.0)["links"]["imu"]["up"]
        v.arm()
        assert v.fly_poses(POSES)["state"] == "FLYING"
        tel["state"] = "FLYING"   # the fake publishes what it is given
        assert v.wait_until(lambda t: t["state"] == "FLYING", 5.0)["state"] == "FLYING"
    assert fake_daemon.queries[-1][1] == {"trajectory": poses_to_csv(POSES)}


def test_a_bug_in_the_check_refuses_and_keeps_the_loop(monkeypatch):
    """An exception inside the staged fit or the check (a bug, not a bad file) refuses
    the fly with the reason, counts an internal error and leaves the vehicle ARMED."""
    from holofc.control import feasibility

    def broken(self, n):
        raise ZeroDivisionError("boom")

    monkeypatch.setattr(feasibility.FeasibilityCheck, "advance", broken)
    with Vehicle.lockstep(seed=5, mission=SHORT) as v:
        v.wait_ready()
        v.arm(retry_s=5.0)
        v.wait_armed_idle()
        with pytest.raises(RefusedError, match="internal error checking the trajectory: "
                                               "ZeroDivisionError: boom"):
            v.fly_poses(POSES)
        tel = v.telemetry()
        assert tel["state"] == "ARMED" and tel["internal_errors"] == 1
        v.disarm()


def test_core_state_mid_trajectory_restores():
    """The core's state (holofc.core.corestate, the flight log's snapshot) taken while on a
    trajectory restores to the same reference (the file is refitted from its waypoints)."""
    from holofc.control.tracking import Reference
    from holofc.core.pipeline import FlightCore
    from holofc.sim.lockstep import LockstepConfig, run_lockstep

    got = {}

    def after(core, world, t_s, out):
        if core.phase == "trajectory" and "snap" not in got:
            got["snap"], got["t"] = core.snapshot(), t_s - core.plan_t0_s
            got["p"] = Reference()
            core.plan.sample(got["t"] + 1.0, got["p"])
        return False

    run_lockstep(LockstepConfig(trajectory=poses_to_csv(POSES), seed=1, mission=SHORT),
                 after_tick=after, until_s=8.0)
    core = FlightCore.restore(got["snap"])
    r = Reference()
    assert core.plan.sample(got["t"] + 1.0, r) == "trajectory"
    assert r.p_W.tolist() == got["p"].p_W.tolist()
    assert r.omega_ddot_D.tolist() == got["p"].omega_ddot_D.tolist()
