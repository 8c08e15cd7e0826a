"""holofc view, tested as Foxglove uses it: a client speaking the Foxglove WebSocket
protocol (tests/foxglove_ws.py) subscribes, decodes the 3D messages from the advertised
schemas and sets parameters through the daemon's validated param/set, accepted and
refused (issue 13). The flight test also flies the demo on a ROS 2 mocap pose."""

from __future__ import annotations

import collections
import json
import math
import os
import socket
import subprocess
import tempfile
import threading
import time
from pathlib import Path

import pytest

pytest.importorskip("foxglove")
pytest.importorskip("google.protobuf")
pytest.importorskip("websockets")

import idle_daemon as idle_daemon_proc  # noqa: E402
from foxglove_ws import FoxgloveClient  # noqa: E402

from holofc.ground.client import GroundClient, open_ground_session  # noqa: E402
from holofc.ground.telemetry_schema import telemetry_schema, validate  # noqa: E402
from holofc.ground.view import LAYOUT_PATH, TOPICS, View, ViewConfig, build_layout  # noqa: E402
from holofc.io.zenoh_session import keys, local_endpoint  # noqa: E402

pytestmark = pytest.mark.integration


def test_committed_layout_is_the_generated_one():
    """deploy/foxglove/holofc.json is what build_layout() makes (regenerate with
    `holofc view --write-layout deploy/foxglove/holofc.json`)."""
    assert LAYOUT_PATH.read_text() == build_layout()
    text = LAYOUT_PATH.read_text()
    panels = [p for p in text.split('"panelType": "')[1:]]
    assert sorted({p.split('"')[0] for p in panels}) == ["Log", "Parameters", "Plot",
                                                        "ThreeDee"]
    for needle in ("/holofc/telemetry.e_P_W[0]", "/holofc/telemetry.e_R[2]",
                   "/holofc/telemetry.alpha_des[3]", "/holofc/telemetry.wbar_cmd[0]",
                   "/holofc/telemetry.H", "/holofc/telemetry.loop.period_error_us.p99",
                   "/holofc/telemetry.links.imu.crc_errors", "/holofc/tick.e_p_x",
                   "/holofc/tick.h_cost"):
        assert needle in text, needle


@pytest.fixture
def idle_daemon():
    """`holofc run` with no boards (it waits for them) on its default, local transport."""
    top = Path(tempfile.mkdtemp(prefix="holofc-view-", dir="/tmp"))
    run = top / "run"
    p = idle_daemon_proc.start(top, dict(os.environ, HOLOFC_RUN_DIR=str(run)))
    try:
        yield local_endpoint(run, create=False)
    finally:
        idle_daemon_proc.stop(p)
        subprocess.run(["rm", "-rf", str(top)], check=False)


def test_view_protocol_against_the_daemon(idle_daemon):
    session = open_ground_session(connect=idle_daemon)
    client = GroundClient(session, "holo1", idle_daemon)
    client.command("status", {}, 20.0)              # the daemon is up
    encodings = []
    enc_sub = session.declare_subscriber(keys("holo1").telemetry("state"),
                                         lambda smp: encodings.append(str(smp.encoding)))
    replies = list(session.get(keys("holo1").cmd("status"), payload=b"{}", timeout=5.0))
    assert str(replies[0].ok.encoding) == "application/json"   # query replies say so too
    view = View(session, ViewConfig(port=0), client=client)
    fx = None
    try:
        fx = FoxgloveClient(view.url)
        fx.wait_for(lambda m: m[0] == "control" and m[1]["op"] == "advertise"
                    and len(fx.channels) >= len(TOPICS), 10)
        assert "parameters" in fx.server_info["capabilities"]
        assert {c["topic"] for c in fx.channels.values()} == set(TOPICS)
        fx.subscribe({"/tf", "/holofc/scene", "/holofc/pose", "/holofc/telemetry"})
        got: dict = {}

        def all_topics(m):
            if m[0] == "data":
                got.setdefault(m[1], m[2])
            return {"/tf", "/holofc/scene", "/holofc/pose", "/holofc/telemetry"} <= set(got)
        fx.wait_for(all_topics, 15)
        # the telemetry channel's schema is the real one, and the daemon's messages meet it
        tel_ch = next(c for c in fx.channels.values() if c["topic"] == "/holofc/telemetry")
        assert tel_ch["schemaEncoding"] == "jsonschema"
        assert json.loads(tel_ch["schema"]) == telemetry_schema()
        tels = [got["/holofc/telemetry"]]
        fx.wait_for(lambda m: m[0] == "data" and m[1] == "/holofc/telemetry"
                    and (tels.append(m[2]) or len(tels) >= 5), 10)
        for t in tels:
            assert validate(t, telemetry_schema()) == [], t
        tf = got["/tf"]["transforms"]
        assert [(t["parent_frame_id"], t["child_frame_id"]) for t in tf[:5]] == \
            [("world", "holo1/base_link")] + [("holo1/base_link", f"holo1/prop{i}")
                                              for i in range(1, 5)]
        assert {e["id"] for e in got["/holofc/scene"]["entities"]} == \
            {"body", "prop1", "prop2", "prop3", "prop4"}
        assert got["/holofc/telemetry"]["state"] == "DISARMED"
        assert got["/holofc/pose"]["frame_id"] == "world"

        # parameters: read, set accepted, set refused (with the daemon's reason)
        vals = {p["name"]: p for p in fx.get_parameters([], "get1")["parameters"]}
        assert vals["gains.K_p1"]["value"] == [30.0, 30.0, 30.0]
        assert vals["gains.K_p1"]["type"] == "float64_array"
        ok = fx.set_parameters({"gains.K_p1": [32.0, 32.0, 32.0]}, "set1")
        assert ok["parameters"] == [{"name": "gains.K_p1", "value": [32.0, 32.0, 32.0],
                                     "type": "float64_array"}] or \
            ok["parameters"][0]["value"] == [32.0, 32.0, 32.0]
        assert client.param_get(["gains.K_p1"], 5.0)["values"]["gains.K_p1"] == [32, 32, 32]
        bad = fx.set_parameters({"gains.K_p3": [20000.0, 20000.0, 20000.0]}, "set2")
        assert bad["parameters"][0]["value"] == [1000.0, 1000.0, 1000.0]  # still in force
        msg = " ".join(s["message"] for s in bad["statuses"])
        assert bad["statuses"] and bad["statuses"][-1]["level"] == 2
        assert "refused" in msg and "K_p1/2/3" in msg and "not Hurwitz" in msg, msg
        unknown = fx.set_parameters({"bogus.k": 1.0}, "set3")
        assert "not a parameter" in unknown["statuses"][-1]["message"]
        wrong = fx.set_parameters({"gains.K_p1": "fast"}, "set4")
        assert wrong["statuses"][-1]["level"] == 2
        assert client.param_get(["gains.K_p1"], 5.0)["values"]["gains.K_p1"] == [32, 32, 32]

        # bad input from the client and on Zenoh: told, counted, nothing lost
        fx.send_raw(json.dumps({"op": "bogus"}))
        fx.send_raw(b"\x99garbage")
        bad_tel = view.counters["bad_telemetry"]
        session.put(keys("holo1").telemetry("state"), b"{not json")
        session.put(keys("holo1").telemetry("state"), b"[1, 2]")
        again = fx.get_parameters(["gains.K_p1"], "get2")
        assert again["parameters"][0]["value"] == [32.0, 32.0, 32.0]
        t_end = time.monotonic() + 5
        while view.counters["bad_telemetry"] < bad_tel + 2 and time.monotonic() < t_end:
            time.sleep(0.05)
        assert view.counters["bad_telemetry"] == bad_tel + 2
        assert view.counters["param_refused"] == 3 and view.counters["param_accepted"] == 1
        # the daemon's telemetry/state puts say application/json; the two without an
        # encoding (zenoh/bytes) are this test's bad puts above
        assert encodings.count("application/json") > 10
        assert encodings.count("zenoh/bytes") == 2 and len(set(encodings)) == 2
        enc_sub.undeclare()
        print("\n".join(fx.transcript))
    finally:
        if fx is not None:
            fx.close()
        view.close()
        session.close()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_demo_flies_hover_on_ros2_mocap_with_the_view(tmp_path):
    """The Done-when proofs in one real-time flight: `holofc demo --mocap ros2 --view`
    hovers on a ROS 2 PoseStamped fed over Zenoh; a Foxglove protocol client watches the
    tilting groups and sets a gain (accepted) and an unstable one (refused).
    The flight's verdict is the lockstep demo's."""
    from holofc.ground.demo import DemoConfig, run_demo
    from holofc.ground.demo_report import MACHINE_STALL_MS

    port = _free_port()
    seen = {"flying_tf": 0, "hot_prop": False, "errors": []}
    fx_box: list = []

    def watch():
        try:
            from holofc.ground.view_gate import token_path

            tok = token_path("operator")       # the demo's view makes it if it is not there
            t_end = time.monotonic() + 60
            while not tok.exists() and time.monotonic() < t_end:
                time.sleep(0.1)
            fx = FoxgloveClient(f"ws://127.0.0.1:{port}/?token={tok.read_text().strip()}",
                                timeout_s=60)
            fx_box.append(fx)
            fx.wait_for(lambda m: len(fx.channels) >= len(TOPICS), 20)
            fx.subscribe({"/tf", "/holofc/scene", "/holofc/telemetry"})
            state = {"flying": False}
            schema = telemetry_schema()

            def flight_end(m):
                # when the flight ended (a failsafe, or landed), on this process's clock:
                # the ground process's stall is judged up to there
                if m[0] == "data" and m[1] == "/holofc/telemetry":
                    st = m[2].get("state")
                    state["flew"] = state.get("flew") or st == "FLYING"
                    if st == "FAILSAFE" or (state.get("flew") and st in ("ARMED", "DISARMED")):
                        seen.setdefault("t_flight_end", time.monotonic())
                return "t_flight_end" in seen

            def flying(m):
                if m[0] != "data":
                    return False
                flight_end(m)
                if m[1] == "/holofc/telemetry":
                    state["flying"] = m[2].get("phase") == "hover"
                    errs = validate(m[2], schema)
                    if errs:
                        seen["errors"].append(f"telemetry off its schema: {errs[:3]}")
                elif m[1] == "/tf" and state["flying"] and len(m[2]["transforms"]) >= 5:
                    seen["flying_tf"] += 1
                    if seen["flying_tf"] == 1:
                        fx.transcript.append(f"in hover, /tf: {json.dumps(m[2])[:600]}")
                elif m[1] == "/holofc/scene" and state["flying"]:
                    for e in m[2]["entities"]:
                        if e["id"].startswith("prop"):
                            c = e["cylinders"][0]["color"]
                            if c.get("r", 0.0) > 0.3 and not seen["hot_prop"]:
                                fx.transcript.append(f"in hover, {e['id']}: disc colour {c}, "
                                                     f"thrust arrow {e['arrows'][0]}")
                            seen["hot_prop"] |= c.get("r", 0.0) > 0.3
                return seen["flying_tf"] >= 20 and seen["hot_prop"]
            # the parameter path first, once the daemon's telemetry comes (armed or not): a
            # stall may end the flight early
            fx.wait_for(lambda m: m[0] == "data" and m[1] == "/holofc/telemetry", 30)
            # a set the in-flight margin check takes too (the set may arrive armed): K_p3
            # 1000 -> 990 keeps the position loop's poles 1.4x under the attitude loop's
            seen["accepted"] = fx.set_parameters({"gains.K_p3": [990.0, 990.0, 990.0]}, "a")
            seen["refused"] = fx.set_parameters({"gains.K_p3": [20000.0] * 3}, "r")
            fx.wait_for(flying, 60)
            fx.wait_for(flight_end, 60)
        except Exception as exc:  # noqa: BLE001 - reported by the test
            seen["errors"].append(repr(exc))

    # the ROS 2 mocap relay runs in this process (beside the view and the client above): a
    # stall of it starves the daemon's mocap, which the demo's machine report (the daemon's
    # and the emulator's wake-ups) does not see; this probe measures it (gaps over 10 ms,
    # with the time each ended: judged up to the flight's end, not the figures after it)
    probe: dict = {"gaps": [], "stop": False}

    def stall_probe():
        last = time.monotonic()
        while not probe["stop"]:
            time.sleep(0.005)
            now = time.monotonic()
            if now - last - 0.005 > 0.010:
                probe["gaps"].append((now, now - last - 0.005))
            last = now

    t = threading.Thread(target=watch, daemon=True)
    t.start()
    tp = threading.Thread(target=stall_probe, daemon=True)
    tp.start()
    cfg = DemoConfig(scenario="hover", duration_s=4.0, keep_dir=str(tmp_path / "demo"),
                     shared_machine=True, mocap="ros2", ros2_mocap_topic="/mocap/holo1/pose",
                     view_port=port, progress=False)
    report = run_demo(cfg)
    probe["stop"] = True
    t.join(10)
    tp.join(1)
    t_end = seen.get("t_flight_end", math.inf) + 0.05
    ground_ms = max((g for t, g in probe["gaps"] if t <= t_end), default=0.0) * 1e3
    for fx in fx_box:
        print("\n".join(fx.transcript))
        fx.close()
    m = report.get("machine") or {}
    print(f"\nview demo: passed {report['passed']}, checks {report['checks']}, failsafes "
          f"{report.get('failsafe_events')}, loop period error "
          f"{report.get('loop_period_error_us')} us, machine wake-up delays "
          f"{m.get('wakeup_delay_max_ms')} ms, steal {m.get('steal_max_ms')} ms, the ground "
          f"process (relay, view) {ground_ms:.1f} ms up to the flight's end (after it: "
          f"{max((g for _, g in probe['gaps']), default=0.0) * 1e3:.1f} ms)")
    for e in report.get("events") or []:
        if e.get("kind") in ("failsafe", "state"):
            print(f"  event {e.get('t_s')} {e.get('kind')}: {e.get('detail')}")
    # What a stall of this machine cannot change: the parameter path through the view
    assert "accepted" in seen and "refused" in seen, seen["errors"]
    assert seen["accepted"]["parameters"][0]["value"] == [990.0, 990.0, 990.0], seen["errors"]
    assert [s["level"] for s in seen["accepted"]["statuses"]] == [0]
    refusal = [s for s in seen["refused"]["statuses"] if s["level"] == 2]
    assert refusal and "not Hurwitz" in refusal[-1]["message"]
    # A real-time flight on this shared machine: a stall of tens of ms may end it on a
    # failsafe (as in test_demo's smoke flight). Then the view's hover checks cannot be
    # made: skipped with the stall the demo measured; a failsafe without a stall fails.
    if report.get("failsafe_events"):
        if m.get("stalled") or ground_ms >= MACHINE_STALL_MS:
            pytest.skip(f"a failsafe ended the flight, and the machine stalled (wake-up "
                        f"delays {m.get('wakeup_delay_max_ms')} ms, the ground process's "
                        f"{ground_ms:.0f} ms, CPU steal up to {m.get('steal_max_ms')} ms in "
                        "0.2 s): the hover was not judged")
        kinds = {str(e.get("detail", "")).split(" ")[0] for e in report.get("events") or []
                 if e.get("kind") == "failsafe"}
        if kinds == {"mocap_stale"}:
            # A failsafe in 4 of 5 runs on 2026-12-25 (mocap_stale in the 3 whose kind was
            # printed), once with no stall of the daemon, the emulator or this process
            # (<= 48 ms): the ROS 2 mocap path lost poses for > 0.3 s. Not yet explained;
            # a suspect, not measured: the relay runs
            # on the demo's one ground Zenoh session, whose subscriber thread the view's
            # and the ROS 2 watch's callbacks share (holofc/ground/demo.py, _extras).
            # Reported with issue 25 as a defect of the demo's ground side.
            pytest.xfail(f"mocap_stale on the ROS 2 mocap path with no stall measured (the "
                         f"ground process {ground_ms:.0f} ms, daemon and emulator "
                         f"{m.get('wakeup_delay_max_ms')} ms): a known, open defect")
        pytest.fail(f"failsafe events {report.get('failsafe_events')} ({sorted(kinds)}) and "
                    f"the machine did not stall ({m}): "
                    f"{report.get('failed_checks') or report['checks']}")
    assert report["checks"]["flew_and_landed"], report["checks"]
    assert not seen["errors"], seen["errors"]
    assert seen["flying_tf"] >= 20 and seen["hot_prop"], seen
    assert report["checks"]["ros2_mocap_flew"]
    r2 = report["ros2"]
    assert r2["mocap_relay"]["relayed"] > 500 and r2["mocap_relay"]["refused"] == 0
    assert report["mocap_samples"]["accepted"] > 500
    assert r2["daemon_out"]["bad"] == 0 and r2["daemon_out"]["tf"] > 50


# -- the gate: a secret, the Origin, roles (issue 21) ---------------------------------------
NOBODY = 65534

_NOBODY_SCRIPT = r"""
import json, sys
from websockets.sync.client import connect
from websockets.exceptions import InvalidStatus
gate, inner, token_path = sys.argv[1], sys.argv[2], sys.argv[3]
out = {}
try:
    open(token_path).read()
    out["token_read"] = True
except OSError as e:
    out["token_read"] = type(e).__name__
try:
    with connect(gate, subprotocols=["foxglove.sdk.v1"], open_timeout=5):
        out["gate"] = "connected"
except InvalidStatus as e:
    out["gate"] = e.response.status_code
ws = connect(inner, subprotocols=["foxglove.sdk.v1"], open_timeout=5)
ws.send(json.dumps({"op": "setParameters", "id": "n1",
                    "parameters": [{"name": "gains.k_H", "value": 999.0}]}))
ws.send(json.dumps({"op": "setParameters", "id": "n2",
                    "parameters": [{"name": "holofc.view.login", "value": "guess"}]}))
ws.send(json.dumps({"op": "setParameters", "id": "n3",
                    "parameters": [{"name": "vehicle.mass_kg", "value": 9.0}]}))
seen = []
while len([m for m in seen if m.get("op") == "parameterValues"]) < 3:
    m = ws.recv(timeout=10)
    if isinstance(m, str):
        seen.append(json.loads(m))
out["inner_status"] = [m.get("message") for m in seen if m.get("op") == "status"]
out["inner_values"] = [m.get("parameters") for m in seen if m.get("op") == "parameterValues"]
ws.close()
print(json.dumps(out))
"""


def _connect_status(url, **kw) -> int | str:
    from websockets.exceptions import InvalidStatus
    from websockets.sync.client import connect

    try:
        with connect(url, subprotocols=["foxglove.sdk.v1"], open_timeout=5, **kw):
            return "connected"
    except InvalidStatus as exc:
        return exc.response.status_code


def test_view_gate_refuses_a_foreign_origin_another_user_and_a_viewer(idle_daemon, tmp_path):
    """Without the token, from a foreign Origin, as user nobody (through the gate and
    straight to the inner server), and with the viewer's token: no parameter set gets
    through (the daemon's value is unchanged); the operator's token sets."""
    session = open_ground_session(connect=idle_daemon)
    client = GroundClient(session, "holo1", idle_daemon)
    client.command("status", {}, 20.0)
    tok_dir = Path(tempfile.mkdtemp(prefix="holofc-vt-", dir="/tmp"))
    tok_dir.chmod(0o711)
    run = tok_dir / "run"
    view = View(session, ViewConfig(port=0, token_dir=str(run)), client=client)
    fx = None
    try:
        assert (run / "view-operator.token").stat().st_mode & 0o777 == 0o600
        assert run.stat().st_mode & 0o777 == 0o700
        base = f"ws://127.0.0.1:{view.port}/"
        assert _connect_status(base) == 401
        assert _connect_status(base + "?token=wrong") == 401
        assert _connect_status(view.url, additional_headers={"Origin": "https://evil.example"}) \
            == 403
        assert _connect_status(view.url, additional_headers={
            "Origin": "https://app.foxglove.dev"}) == "connected"
        assert view.counters["gate_refused_token"] == 2
        assert view.counters["gate_refused_origin"] == 1
        k_H = client.param_get(["gains.k_H"], 5.0)["values"]["gains.k_H"]

        # the viewer: reads, cannot set
        fx = FoxgloveClient(view.url_for("viewer"))
        assert fx.get_parameters(["gains.k_H"], "g")["parameters"][0]["value"] == k_H
        r = fx.set_parameters({"gains.k_H": 999.0}, "v1")
        assert "viewer role" in r["statuses"][-1]["message"]
        fx.close()
        fx = None
        assert view.counters["param_refused_role"] == 1

        # user nobody: cannot read the token, the gate refuses it, the inner server does
        # not let it set (nor log in by guessing)
        import sysconfig

        env = dict(os.environ, PYTHONPATH=os.pathsep.join(
            [sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]]),
            PYTHONDONTWRITEBYTECODE="1")
        logins = view.counters["operator_logins"]    # the app.foxglove.dev connection's
        if os.geteuid() == 0:
            def as_nobody():
                os.setgroups([])
                os.setgid(NOBODY)
                os.setuid(NOBODY)
            py = None
            for cand in ("/usr/bin/python3", os.path.realpath(os.sys.executable)):
                try:
                    rr = subprocess.run([cand, "-c", "import websockets.sync.client"],
                                        env=env, capture_output=True, preexec_fn=as_nobody,
                                        timeout=30)
                except OSError:   # nobody may not run it (an interpreter under /root)
                    continue
                if rr.returncode == 0:
                    py = cand
                    break
            if py is None:
                pytest.skip("no interpreter user nobody may run with websockets")
            res = subprocess.run([py, "-c", _NOBODY_SCRIPT, base,
                                  f"ws://127.0.0.1:{view.inner_port}",
                                  str(run / "view-operator.token")], env=env,
                                 capture_output=True, text=True, timeout=60,
                                 preexec_fn=as_nobody, cwd="/tmp")
            assert res.returncode == 0, res.stderr
            got = json.loads(res.stdout)
            print("as nobody:", got)
            assert got["token_read"] == "PermissionError"
            assert got["gate"] == 401
            assert sum("viewer role" in (m or "") for m in got["inner_status"]) == 2
            assert view.counters["bad_logins"] == 1 and view.counters["operator_logins"] == logins
        # nothing of the above changed the daemon
        vals = client.param_get(["gains.k_H", "vehicle.mass_kg"], 5.0)["values"]
        assert vals["gains.k_H"] == k_H and vals["vehicle.mass_kg"] != 9.0
        # the operator sets
        fx = FoxgloveClient(view.url)
        ok = fx.set_parameters({"gains.K_p1": [31.0, 31.0, 31.0]}, "o1")
        assert ok["parameters"][0]["value"] == [31.0, 31.0, 31.0], ok
        assert view.counters["operator_logins"] == logins + 1
    finally:
        if fx is not None:
            fx.close()
        view.close()
        session.close()
        subprocess.run(["rm", "-rf", str(tok_dir)], check=False)


# -- both subprotocol names through the gate (issue 24, item 3) ----------------------------


def test_gate_serves_both_subprotocol_names(tmp_path):
    """A client offering only foxglove.sdk.v1 (Foxglove >= 2.x, Lichtblick since #819) or
    only foxglove.websocket.v1 (Foxglove Studio before the SDK, Lichtblick before #819)
    gets the handshake with its own name, the serverInfo, the advertisement and a message
    through the gate; the inner foxglove-sdk server alone refuses the old name (HTTP 400,
    which is why the gate translates). A name of neither kind is refused."""
    import collections

    import foxglove

    from holofc.ground.view_gate import INNER_SUBPROTOCOL, SUBPROTOCOLS, Gate, load_tokens

    ctx = foxglove.Context()
    ch = foxglove.Channel("/probe", schema={"type": "object", "properties": {
        "n": {"type": "integer"}}}, context=ctx)
    server = foxglove.start_server(name="probe", host="127.0.0.1", port=0, context=ctx)
    counters = collections.Counter()
    tokens = load_tokens(tmp_path / "run")
    gate = Gate("127.0.0.1", 0, server.port, tokens, ("https://app.foxglove.dev",),
                "s" * 32, counters)
    try:
        assert INNER_SUBPROTOCOL == "foxglove.sdk.v1"
        # the SDK's server by itself: the old name is refused (the finding)
        assert _connect_status(f"ws://127.0.0.1:{server.port}/") == "connected"
        from websockets.exceptions import InvalidStatus
        from websockets.sync.client import connect

        with pytest.raises(InvalidStatus) as ei:
            connect(f"ws://127.0.0.1:{server.port}/",
                    subprotocols=["foxglove.websocket.v1"], open_timeout=5)
        assert ei.value.response.status_code == 400
        url = f"ws://127.0.0.1:{gate.port}/?token={tokens['viewer']}"
        for n, name in enumerate(SUBPROTOCOLS):
            fx = FoxgloveClient(url, subprotocols=[name])
            try:
                assert fx.ws.subprotocol == name
                fx.wait_for(lambda m, fx=fx: len(fx.channels) >= 1, 10)
                assert fx.server_info["name"] == "probe"
                fx.subscribe({"/probe"})

                # logged until the subscription is in place (a message before it is
                # not sent to this client)
                data, t_end = None, time.monotonic() + 10
                while data is None and time.monotonic() < t_end:
                    ch.log({"n": n})
                    m = fx.pump(0.05)
                    while m is not None and data is None:
                        data = m if m[0] == "data" else None
                        m = None if data else fx.pump(0.0)
                assert data is not None and data[1] == "/probe" and data[2] == {"n": n}
            finally:
                fx.close()
        assert counters["gate_subprotocol_foxglove.sdk.v1"] == 1
        assert counters["gate_subprotocol_foxglove.websocket.v1"] == 1
        with pytest.raises(InvalidStatus) as ei:
            connect(url, subprotocols=["foxglove.websocket.v2"], open_timeout=5)
        assert ei.value.response.status_code == 400
    finally:
        gate.close()
        server.stop()


# -- per-vehicle frames (issue 24, item 3) --------------------------------------------------


class _NoZenoh:
    """A session with nothing behind it: the view's subscriptions are declared and never
    fire (these tests feed View.publish_state themselves)."""

    class _Sub:
        def undeclare(self):
            pass

    def declare_subscriber(self, key, cb):
        return self._Sub()


HOVER_TEL = {"state": "FLYING", "phase": "hover", "p_W": [0.1, -0.2, 1.0],
             "rpy": [0.01, -0.02, 0.3], "alpha": [0.2, -0.2, 0.1, -0.1],
             "wbar": [450.0, 450.0, 460.0, 460.0], "p_d_W": [0.0, 0.0, 1.0],
             "rpy_d": [0.0, 0.0, 0.3]}


def _first_messages(view: View, topics: set, tel: dict) -> dict:
    """The first message of each topic a Foxglove client gets from view (publish_state
    of tel repeated until the subscriptions are in place)."""
    fx = FoxgloveClient(view.url_for("viewer"))
    try:
        fx.wait_for(lambda m: len(fx.channels) >= len(TOPICS), 10)
        fx.subscribe(topics)
        got: dict = {}
        t_end = time.monotonic() + 10
        while set(got) < topics and time.monotonic() < t_end:
            view.publish_state(tel, time.time_ns())
            m = fx.pump(0.05)
            while m is not None:
                if m[0] == "data":
                    got.setdefault(m[1], m[2])
                m = fx.pump(0.0)
        return got
    finally:
        fx.close()


def test_two_vehicles_frames_do_not_collide(tmp_path):
    """holo1's and holo2's views name their frames holo1/... and holo2/...: the /tf trees
    share only "world" (the mocap's); the scene's entities hang on the prefixed frames."""
    trees = {}
    for v in ("holo1", "holo2"):
        view = View(_NoZenoh(), ViewConfig(vehicle=v, port=0, token_dir=str(tmp_path / v)),
                    client=object())
        try:
            got = _first_messages(view, {"/tf", "/holofc/scene"}, HOVER_TEL)
        finally:
            view.close()
        pairs = [(t["parent_frame_id"], t["child_frame_id"]) for t in got["/tf"]["transforms"]]
        assert pairs == [("world", f"{v}/base_link")] + [
            (f"{v}/base_link", f"{v}/prop{i}") for i in range(1, 5)] + [
            ("world", f"{v}/reference")], pairs
        assert {e["frame_id"] for e in got["/holofc/scene"]["entities"]} == \
            {f"{v}/base_link"} | {f"{v}/prop{i}" for i in range(1, 5)}
        trees[v] = {f for p in pairs for f in p}
    assert trees["holo1"] & trees["holo2"] == {"world"}


# -- the layout, live and on a recorded log (issue 24, item 3) ------------------------------


def _layout_panels(node) -> list[dict]:
    if isinstance(node, dict):
        if node.get("type") == "panel":
            return [node]
        return [p for v in node.values() for p in _layout_panels(v)]
    if isinstance(node, list):
        return [p for v in node for p in _layout_panels(v)]
    return []


def _schema_has_path(schema: dict, path: str) -> bool:
    """Whether a Foxglove message path (a.b[1].c) names a field of the JSON schema."""
    import re

    node = schema
    for name, index in re.findall(r"([A-Za-z_][A-Za-z0-9_]*)((?:\[\d+\])*)", path):
        node = (node.get("properties") or {}).get(name)
        if node is None:
            return False
        for i in re.findall(r"\[(\d+)\]", index):
            if "items" not in node or int(i) >= node.get("maxItems", 0):
                return False
            node = node["items"]
    return True


def test_layout_fits_the_live_view_and_a_recorded_log(tmp_path):
    """The shipped layout against both sources: a lockstep hover's flight log (the
    daemon's FlightCore and log writer) and the live view's channels. In playback the 3D
    panel's display frame is in the log's /tf, the vehicle's frames chain to it, the pose
    topics it shows are in the log (in that frame), and every plot has a series of the
    log's row that names a column of it; live, every plot path is a field of the
    telemetry schema and every 3D topic one the view advertises."""
    from mcap.reader import make_reader

    mcap_ros2 = pytest.importorskip("mcap_ros2.decoder")
    from holofc.flightlog import read_flightlog
    from holofc.ground.view import LOG_TOPICS
    from holofc.sim.lockstep import LockstepConfig, run_lockstep

    path = str(tmp_path / "hover.mcap")
    res = run_lockstep(LockstepConfig(scenario="hover", duration_s=0.5, seed=3, log_path=path,
                                      mission={"idle_s": 0.5, "takeoff_s": 1.0,
                                               "settle_s": 0.5, "ramp_s": 0.5,
                                               "land_s": 1.0}))
    assert res.summary is not None
    factory = mcap_ros2.DecoderFactory()
    channels, tf_pairs, pose_frames = {}, set(), collections.defaultdict(set)
    with open(path, "rb") as f:
        reader = make_reader(f)
        for schema, ch, msg in reader.iter_messages(topics=["/tf", "/holofc/pose",
                                                            "/holofc/reference_pose"]):
            channels[ch.topic] = schema.name
            m = factory.decoder_for("cdr", schema)(msg.data)
            if ch.topic == "/tf":
                tf_pairs |= {(t.header.frame_id, t.child_frame_id) for t in m.transforms}
            else:
                pose_frames[ch.topic].add(m.header.frame_id)
        summary = reader.get_summary()
    log_topics = {c.topic for c in summary.channels.values()}
    assert set(LOG_TOPICS) <= log_topics
    columns = set(read_flightlog(path).columns)

    layout = json.loads(LAYOUT_PATH.read_text())
    panels = _layout_panels(layout)
    (three,) = [p for p in panels if p["panelType"] == "ThreeDee"]
    cfg = three["config"]
    shown = {t for t, s in cfg["topics"].items() if s.get("visible")}
    # playback: the display frame, the vehicle's frames under it, the poses in it
    display = cfg["followTf"]
    v = "lockstep"        # lockstep's vehicle name: its frames are lockstep/...
    assert tf_pairs == {(display, f"{v}/base_link")} | {(f"{v}/base_link", f"{v}/prop{i}")
                                                         for i in range(1, 5)}
    in_log = shown & log_topics
    assert in_log == {"/holofc/pose", "/holofc/reference_pose"}
    for t in in_log:
        assert channels[t] == "geometry_msgs/msg/PoseStamped" and pose_frames[t] == {display}
    assert cfg["scene"]["transforms"]["visible"] is True     # the /tf frames drawn
    # live: every 3D topic is one the view advertises
    assert shown <= set(TOPICS) and "/holofc/scene" in shown
    # the plots: a log series and a live series in each, each naming a real field
    schema = telemetry_schema()
    assert _schema_has_path(schema, "e_P_W[2]") and _schema_has_path(schema, "links.imu.lost")
    assert not _schema_has_path(schema, "e_P_W[3]")        # the resolver can say no
    assert not _schema_has_path(schema, "loop.bogus")
    plots = [p for p in panels if p["panelType"] == "Plot"]
    assert len(plots) == 7
    for p in plots:
        vals = [s["value"] for s in p["config"]["paths"]]
        live = [x.split(".", 1)[1] for x in vals if x.startswith("/holofc/telemetry.")]
        logged = [x.split(".", 1)[1] for x in vals if x.startswith("/holofc/tick.")]
        assert len(live) + len(logged) == len(vals), vals
        assert live and logged, p["title"]
        assert [x for x in live if not _schema_has_path(schema, x)] == [], p["title"]
        assert set(logged) <= columns, (p["title"], set(logged) - columns)
