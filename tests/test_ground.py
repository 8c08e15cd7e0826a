"""Ground clients (holofc param, cmd, top) against a fake daemon that follows docs/zenoh_api.md.

The fake listens on an ephemeral loopback port and serves param/* and cmd/* with the
contract's payloads; the clients run in-process through holofc.cli.main, as a user runs
them, and are checked on exit codes, stdout and stderr.
"""

import json
import os
import select
import socket
import subprocess
import sys
import threading
import time

import pytest

from holofc.cli import main
from holofc.ground.client import UsageError as GroundUsageError
from holofc.ground.client import parse_assignments, parse_value
from holofc.ground.top import render
from holofc.io.zenoh_session import keys, make_config, open_session

pytestmark = pytest.mark.integration


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class FakeDaemon:
    """param/* and cmd/* queryables with the contract's replies; publishes telemetry/state."""

    LIVE = {"gains.K_p1", "gains.K_p2", "nullspace.k_h2"}

    def __init__(self, vehicle="holo1"):
        self.endpoint = f"tcp/127.0.0.1:{_free_port()}"
        self.k = keys(vehicle)
        self.session = open_session(make_config(listen=self.endpoint))
        self.values = {"gains.K_p1": [30.0, 30.0, 30.0], "gains.K_p2": [20.0, 20.0, 20.0],
                       "nullspace.k_h2": 5.0, "controller.inverse": "dposv",
                       "daemon.rate_hz": 500.0}
        self.state = "DISARMED"
        self.queries = []  # (key, payload) as received
        self.reply_raw = None  # bytes to reply instead of JSON (a broken daemon)
        self._subs = [
            self.session.declare_queryable(self.k.param, self._on_param),
            self.session.declare_queryable(self.k.cmd_all, self._on_cmd),
            # a queryable that never answers: the client must time out
            self.session.declare_queryable(self.k.root + "/silent/**", lambda q: None),
        ]
        self._stop = threading.Event()
        self._pub_thread = None

    # -- queryables ----------------------------------------------------------------

    def _payload(self, query):
        raw = query.payload.to_bytes() if query.payload is not None else b""
        return json.loads(raw) if raw else {}

    def _reply(self, query, obj):
        data = self.reply_raw if self.reply_raw is not None else json.dumps(obj).encode()
        query.reply(query.key_expr, data)

    def _on_param(self, query):
        key = str(query.key_expr)
        body = self._payload(query)
        self.queries.append((key, body))
        what = key.rsplit("/", 1)[1]
        if what == "list":
            rows = [{"key": k, "value": v, "unit": "", "lo": 0, "hi": 1000, "choices": None,
                     "doc": "", "live": k in self.LIVE} for k, v in self.values.items()]
            self._reply(query, rows)
        elif what == "get":
            unknown = [k for k in body["keys"] if k not in self.values]
            if unknown:
                self._reply(query, {"ok": False, "values": {},
                                    "reason": f"unknown parameter {unknown[0]}"})
            else:
                self._reply(query, {"ok": True, "values": {k: self.values[k]
                                                           for k in body["keys"]},
                                    "reason": ""})
        elif what == "set":
            changes = body["changes"]
            for k, v in changes.items():
                if k not in self.values:
                    return self._reply(query, {"ok": False, "in_force": {},
                                               "reason": f"unknown parameter {k}"})
                if k not in self.LIVE and self.state == "FLYING":
                    return self._reply(query, {"ok": False, "in_force": {}, "reason":
                                               f"{k} is not live-settable; edit the file and "
                                               "restart"})
                if isinstance(v, list) and any(x <= 0 for x in v):
                    return self._reply(query, {"ok": False, "in_force": {}, "reason":
                                               f"{k}: every gain must be > 0 (Hurwitz)"})
            self.values.update(changes)  # all or nothing: checked above first
            self._reply(query, {"ok": True, "in_force": dict(changes), "reason": ""})
        elif what == "save":
            self._reply(query, {"ok": True, "path": body.get("path", "/etc/holofc/params.toml"),
                                "reason": ""})

    def _on_cmd(self, query):
        key = str(query.key_expr)
        body = self._payload(query)
        self.queries.append((key, body))
        name = key.rsplit("/", 1)[1]
        ok, reason = True, ""
        if name == "arm":
            ok = self.state == "DISARMED"
            reason = "" if ok else f"not DISARMED (state {self.state})"
            if ok:
                self.state = "ARMED"
        elif name == "fly":
            if self.state != "ARMED":
                ok, reason = False, f"fly needs ARMED (state {self.state})"
            else:
                self.state = "FLYING"
        elif name in ("disarm", "kill"):
            self.state = "DISARMED" if name == "disarm" else "KILLED"
        self._reply(query, {"ok": ok, "state": self.state, "reason": reason})

    # -- telemetry -------------------------------------------------------------------

    def start_telemetry(self, payload=None, rate_hz=50.0):
        pub = self.session.declare_publisher(self.k.telemetry("state"))

        def run():
            i = 0
            while not self._stop.is_set():
                tel = payload if payload is not None else {
                    "t_s": 100.0 + i / rate_hz, "state": self.state, "phase": "idle",
                    "p_W": [0.0, 0.0, 0.05], "e_P_W": [0.001, 0.0, 0.0], "e_R": [0, 0, 0],
                    "loop": {"period_error_us": {"p50": 12, "p99": 40, "max": 90},
                             "tick_compute_us": {"p50": 300, "p99": 600},
                             "deadline_misses": 0},
                    "links": {"imu": {"ok": i, "crc_errors": 0, "up": True},
                              "uc": {"sent": i, "state": "run"}},
                    "mocap": {"accepted": i, "rejected": 0, "age_ms": 3.0}}
                pub.put(tel if isinstance(tel, bytes) else json.dumps(tel).encode())
                i += 1
                time.sleep(1.0 / rate_hz)

        self._pub_thread = threading.Thread(target=run, daemon=True)
        self._pub_thread.start()

    def close(self):
        self._stop.set()
        if self._pub_thread is not None:
            self._pub_thread.join(2)
        for s in self._subs:
            s.undeclare()
        self.session.close()


@pytest.fixture
def fake():
    d = FakeDaemon()
    yield d
    d.close()


def run_cli(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def link(fake):
    return ("--zenoh-connect", fake.endpoint)


# -- values ----------------------------------------------------------------------------


@pytest.mark.parametrize("text,value", [
    ("2.5", 2.5), ("[30,30,30]", [30, 30, 30]), ("true", True), ("false", False),
    ('"dposv"', "dposv"), ("dposv", "dposv"), ("-1e-3", -1e-3), ("  7 ", 7),
])
def test_values_are_json_literals_or_bare_words(text, value):
    assert parse_value(text) == value


@pytest.mark.parametrize("text,msg", [
    ("[30,30", "not a valid JSON value"), ("NaN", "not a valid JSON value"),
    ("True", "lower case"), ("", "empty value"), ("1.2.3", "not a valid JSON value"),
])
def test_bad_values_are_refused_with_the_reason(text, msg):
    with pytest.raises(GroundUsageError, match=msg):
        parse_value(text)


def test_assignments_need_key_equals_value_once_each():
    assert parse_assignments(["gains.K_p1=[1,2,3]", "nullspace.k_h2=5"]) == {
        "gains.K_p1": [1, 2, 3], "nullspace.k_h2": 5}
    for bad, msg in ((["gains.K_p1"], "not KEY=VALUE"), (["K_p1=3"], "section.name"),
                     (["a.b=1", "a.b=2"], "twice"), (["a/b.c=1"], "section.name")):
        with pytest.raises(GroundUsageError, match=msg):
            parse_assignments(bad)


# -- param -----------------------------------------------------------------------------


def test_param_list_get_set_save(fake, capsys):
    code, out, err = run_cli(capsys, "param", "list", *link(fake))
    assert code == 0, err
    assert "gains.K_p1" in out and "live" in out
    code, out, _ = run_cli(capsys, "param", "list", "--json", *link(fake))
    assert code == 0 and {r["key"] for r in json.loads(out)} == set(fake.values)

    code, out, _ = run_cli(capsys, "param", "get", "gains.K_p1", "nullspace.k_h2", *link(fake))
    assert code == 0
    assert "gains.K_p1 = [30.0, 30.0, 30.0]" in out and "nullspace.k_h2 = 5.0" in out

    code, out, _ = run_cli(capsys, "param", "set", "gains.K_p1=[40,40,41]", "nullspace.k_h2=2",
                           "--json", *link(fake))
    assert code == 0
    reply = json.loads(out)
    assert reply["ok"] is True and reply["in_force"] == {"gains.K_p1": [40, 40, 41],
                                                         "nullspace.k_h2": 2}
    # one transaction: both changes in one query
    sets = [b for k, b in fake.queries if k.endswith("/param/set")]
    assert sets == [{"changes": {"gains.K_p1": [40, 40, 41], "nullspace.k_h2": 2}}]

    code, out, _ = run_cli(capsys, "param", "save", "--path", "/tmp/x.toml", *link(fake))
    assert code == 0 and "saved to /tmp/x.toml" in out


def test_param_refusals_exit_1_with_the_daemons_reason(fake, capsys):
    code, out, err = run_cli(capsys, "param", "set", "gains.K_p1=[40,40,40]",
                             "gains.K_p2=[1,-1,1]", *link(fake))
    assert code == 1
    assert "refused" in err and "gains.K_p2" in err and "Hurwitz" in err
    assert fake.values["gains.K_p1"] == [30.0, 30.0, 30.0]  # none took effect
    code, out, err = run_cli(capsys, "param", "get", "gains.nope", "--json", *link(fake))
    assert code == 1 and "unknown parameter gains.nope" in err
    assert json.loads(out)["ok"] is False  # --json still prints the reply


def test_bad_key_value_exits_2_before_any_query(fake, capsys):
    for arg, msg in (("gains.K_p1", "not KEY=VALUE"), ("gains.K_p1=[1,2", "not a valid JSON"),
                     ("nodot=1", "section.name")):
        code, out, err = run_cli(capsys, "param", "set", arg, *link(fake))
        assert code == 2 and msg in err, (arg, err)
    assert fake.queries == []
    with pytest.raises(SystemExit) as exc:  # argparse: missing KEY
        main(["param", "get", *link(fake)])
    assert exc.value.code == 2


def test_reply_that_is_not_json_exits_4(fake, capsys):
    fake.reply_raw = b"\xff not json"
    code, out, err = run_cli(capsys, "cmd", "status", *link(fake))
    assert code == 4 and "not JSON" in err
    fake.reply_raw = b'{"state": "ARMED"}'  # JSON, but no "ok"
    code, out, err = run_cli(capsys, "cmd", "status", *link(fake))
    assert code == 4 and '"ok"' in err


# -- cmd -------------------------------------------------------------------------------


def test_cmd_sequence_and_refusal(fake, capsys):
    code, out, err = run_cli(capsys, "cmd", "fly", "eight", *link(fake))
    assert code == 1 and "fly needs ARMED" in err
    code, out, _ = run_cli(capsys, "cmd", "arm", *link(fake))
    assert code == 0 and "state ARMED" in out
    code, out, _ = run_cli(capsys, "cmd", "fly", "hover", "--duration", "12", "--attitude",
                           "ry:45", "--json", *link(fake))
    assert code == 0 and json.loads(out)["state"] == "FLYING"
    assert fake.queries[-1] == ("holofc/holo1/cmd/fly",
                                {"scenario": "hover", "duration_s": 12.0, "attitude": "ry:45"})
    code, out, _ = run_cli(capsys, "cmd", "status", "--json", *link(fake))
    assert code == 0 and json.loads(out) == {"ok": True, "state": "FLYING", "reason": ""}
    for name in ("land", "kill", "disarm"):
        code, out, err = run_cli(capsys, "cmd", name, *link(fake))
        assert code == 0, err


def test_cmd_usage_errors_exit_2(fake, capsys):
    for argv in (("cmd", "fly", "loop"), ("cmd", "fly", "hover", "--attitude", "rw:3"),
                 ("cmd", "fly", "hover", "--duration", "-1"), ("cmd", "jump"),
                 ("cmd", "arm", "--timeout", "x")):
        with pytest.raises(SystemExit) as exc:
            main([*argv, *link(fake)])
        assert exc.value.code == 2
    code, _, err = run_cli(capsys, "cmd", "arm", "--vehicle", "a/b", *link(fake))
    assert code == 2 and "vehicle name" in err
    assert fake.queries == []


def test_no_reply_exits_3_naming_the_key(fake, capsys):
    # another vehicle: nothing serves the key, connected to a peer
    t0 = time.monotonic()
    code, out, err = run_cli(capsys, "cmd", "arm", "--vehicle", "holo9", "--timeout", "0.5",
                             *link(fake))
    assert code == 3 and "no daemon answered on holofc/holo9/cmd/arm" in err
    with capsys.disabled():         # the figure to the terminal, past the CLI's capture
        print(f"\nexit 3 after {time.monotonic() - t0:.2f} s (--timeout 0.5)")
    # nothing listening at all
    code, out, err = run_cli(capsys, "param", "list", "--timeout", "0.3",
                             "--zenoh-connect", f"tcp/127.0.0.1:{_free_port()}")
    assert code == 3 and "no daemon answered on holofc/holo1/param/list" in err
    assert "no Zenoh peer is connected" in err


def test_a_queryable_that_never_answers_times_out(fake):
    from holofc.ground.client import GroundClient, NoReplyError, open_ground_session

    s = open_ground_session(connect=fake.endpoint)
    try:
        c = GroundClient(s, "holo1")
        t0 = time.monotonic()
        with pytest.raises(NoReplyError, match="silent/x"):
            c.query(c.keys.root + "/silent/x", {}, 0.5)
        # it waited for the timeout (a stall only makes the wait longer: printed)
        waited_s = time.monotonic() - t0
        assert waited_s > 0.4
        print(f"\nNoReplyError after {waited_s:.2f} s (timeout 0.5 s)")
    finally:
        s.close()


def test_bad_zenoh_config_is_a_usage_error(tmp_path, capsys):
    bad = tmp_path / "z.json5"
    bad.write_text("{ mode: 'nonsense' ")
    code, _, err = run_cli(capsys, "cmd", "status", "--zenoh-config", str(bad))
    assert code == 2 and "cannot open a Zenoh session" in err


# -- top -------------------------------------------------------------------------------


def test_top_once_json_prints_one_telemetry_object(fake, capsys):
    fake.start_telemetry()
    code, out, err = run_cli(capsys, "top", "--once", "--json", "--timeout", "5", *link(fake))
    assert code == 0, err
    tel = json.loads(out)  # exactly one object on stdout
    assert tel["state"] == "DISARMED" and tel["loop"]["deadline_misses"] == 0
    code, out, err = run_cli(capsys, "top", "--once", "--timeout", "5", *link(fake))
    assert code == 0 and "DISARMED" in out and "deadline misses 0" in out


def test_top_once_without_telemetry_exits_3(fake, capsys):
    code, out, err = run_cli(capsys, "top", "--once", "--json", "--timeout", "0.5", *link(fake))
    assert code == 3 and "no telemetry on holofc/holo1/telemetry/state" in err
    assert out == ""


def test_top_skips_samples_that_do_not_parse(fake, capsys):
    fake.start_telemetry(payload=b"garbage")
    code, out, err = run_cli(capsys, "top", "--once", "--json", "--timeout", "0.5", *link(fake))
    assert code == 3 and "did not parse" in err


def test_render_tolerates_missing_and_odd_fields():
    assert "waiting for telemetry" in "\n".join(render(None, None))
    lines = "\n".join(render({"state": "FLYING", "p_W": [1, "x", None], "loop": 3,
                              "links": {"imu": {"up": False}}}, 2.0, colour=False))
    assert "FLYING" in lines and "STALE" in lines and "up NO" in lines
    full = {"t_s": 1.5, "state": "ARMED", "phase": "takeoff", "p_W": [0, 0, 1],
            "e_P_W": [0.003, 0.004, 0], "mocap": {"accepted": 10, "rejected": 1, "age_ms": 4.2}}
    text = "\n".join(render(full, 0.01, [{"t_s": 1.0, "kind": "arm", "detail": "checks ok",
                                          "state": "ARMED"}], colour=False))
    assert "|e_P|   0.0050 m" in text and "age 4.2 ms" in text and "checks ok" in text


def test_top_interactive_on_a_terminal_quits_on_q(fake):
    """`holofc top` on a pty: draws frames with the telemetry, restores the terminal, exits 0."""
    fake.start_telemetry()
    master, slave = os.openpty()
    p = subprocess.Popen([sys.executable, "-m", "holofc.cli", "top", "--zenoh-connect",
                          fake.endpoint], stdin=slave, stdout=slave, stderr=slave,
                         start_new_session=True)
    os.close(slave)
    out = b""
    t_end = time.monotonic() + 15
    try:
        while b"deadline misses 0" not in out and time.monotonic() < t_end:
            if select.select([master], [], [], 0.2)[0]:
                out += os.read(master, 65536)
        assert b"deadline misses 0" in out, out[-2000:]
        assert out.count(b"\x1b[H\x1b[2J") >= 1  # frames are redrawn in place
        os.write(master, b"q")
        assert p.wait(10) == 0
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
        os.close(master)
