"""Zenoh on the loopback: config, keys, hand-off to the loop, pub/sub, query/reply,
and the access control of deploy/zenoh-onboard.json5 (mutual TLS, certificate CN)
plus the user/password alternative. Scouting is off everywhere; ports are ephemeral.
"""

import asyncio
import json
import shutil
import socket
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest
import zenoh

from holofc.io.zenoh_session import (
    LatestSlot,
    LoopInbox,
    keys,
    listening_locators,
    make_config,
    open_session,
)

pytestmark = pytest.mark.integration

REPO = Path(__file__).resolve().parents[1]
ONBOARD = str(REPO / "deploy" / "zenoh-onboard.json5")
GROUND = str(REPO / "deploy" / "zenoh-ground.json5")


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait(pred, timeout_s=3.0, period_s=0.01):
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        if pred():
            return True
        time.sleep(period_s)
    return pred()


# -- config and keys ---------------------------------------------------------------


def test_keys_are_namespaced_and_validated():
    k = keys("holo1")
    assert k.mocap_pose == "holofc/holo1/mocap/pose"
    assert k.telemetry("state") == "holofc/holo1/telemetry/state"
    assert k.telemetry_all == "holofc/holo1/telemetry/**"
    assert k.param == "holofc/holo1/param/**"
    assert k.param_key("k_p") == "holofc/holo1/param/k_p"
    assert k.cmd("arm") == "holofc/holo1/cmd/arm"
    for bad in ["", "a/b", "*", "x y", "$v"]:
        with pytest.raises(ValueError):
            keys(bad)
    with pytest.raises(ValueError):
        k.cmd("a/**")


def test_make_config_defaults_local_socket_peer_without_scouting(tmp_path, monkeypatch):
    run = tmp_path / "run"
    monkeypatch.setenv("HOLOFC_RUN_DIR", str(run))
    conf = make_config()
    assert json.loads(conf.get_json("mode")) == "peer"
    assert json.loads(conf.get_json("listen/endpoints")) == [
        f"unixsock-stream/{run}/zenoh.sock"]
    assert (run.stat().st_mode & 0o777) == 0o700  # made private before anyone listens
    assert json.loads(conf.get_json("scouting/multicast/enabled")) is False
    assert json.loads(conf.get_json("scouting/gossip/enabled")) is False
    # Connecting only: no listening at all (zenoh's default would be tcp/[::]:0).
    conf = make_config(connect="tcp/127.0.0.1:7000")
    assert json.loads(conf.get_json("listen/endpoints")) == []
    assert json.loads(conf.get_json("connect/endpoints")) == ["tcp/127.0.0.1:7000"]
    conf = make_config(extra_json5={"transport/auth/usrpwd/user": "ground"})
    assert json.loads(conf.get_json("transport/auth/usrpwd/user")) == "ground"
    # A file is the base; only what is passed overrides it.
    conf = make_config(config_file=ONBOARD, mode=None, scouting=None)
    assert json.loads(conf.get_json("listen/endpoints")) == ["tls/0.0.0.0:7448"]
    assert json.loads(conf.get_json("access_control/enabled")) is True
    with pytest.raises(zenoh.ZError):
        make_config(mode="bogus")
    with pytest.raises(zenoh.ZError):
        make_config(listen="not-an-endpoint")


def test_latest_slot_counts_overwritten_samples():
    slot = LatestSlot()
    assert slot.take() is None
    slot.put(b"a", 1)
    slot.put(b"b", 2)
    slot.put(b"c", 3)
    assert slot.take() == (b"c", 3, 3)
    assert slot.overwritten == 2
    assert slot.take() is None
    slot.put(b"d", 4)
    assert slot.take()[0] == b"d" and slot.overwritten == 2


# -- pub/sub and query/reply -------------------------------------------------------


def test_pubsub_and_query_reply_into_the_loop():
    k = keys("holo1")
    vehicle = open_session(make_config(listen="tcp/127.0.0.1:0",
                                       extra_json5={"adminspace/enabled": True}))
    try:
        locators = listening_locators(vehicle)
        assert locators and locators[0].startswith("tcp/127.0.0.1:")
        ground = open_session(make_config(connect=locators))
    except BaseException:
        vehicle.close()
        raise
    loop_thread = threading.get_ident()
    params, queries_seen = [], []

    async def main():
        loop = asyncio.get_running_loop()
        pose = LatestSlot()

        def on_param(item):
            assert threading.get_ident() == loop_thread  # handled on the loop
            params.append(item)

        def on_query(query):
            assert threading.get_ident() == loop_thread
            queries_seen.append(str(query.key_expr))
            query.reply(k.cmd("arm"), b"armed")

        subs = [
            vehicle.declare_subscriber(k.mocap_pose, pose),
            vehicle.declare_subscriber(k.param, LoopInbox(loop, on_param)),
            vehicle.declare_queryable(k.cmd_all, LoopInbox(loop, on_query)),
        ]
        pub = ground.declare_publisher(k.mocap_pose)
        # Publish until the subscription has propagated and a sample is taken.
        t_end = time.monotonic() + 3
        got = None
        i = 0
        while got is None and time.monotonic() < t_end:
            pub.put(b"pose %d" % i)
            i += 1
            await asyncio.sleep(0.01)
            got = pose.take()
        assert got is not None and got[0].startswith(b"pose ")
        for j in range(5):
            pub.put(b"burst %d" % j)
        await asyncio.sleep(0.2)
        last = pose.take()
        assert last[0] == b"burst 4"  # only the newest is kept
        assert pose.overwritten >= 1

        ground.put(k.param_key("k_p"), b"2.5")
        t_end = time.monotonic() + 3
        while not params and time.monotonic() < t_end:
            await asyncio.sleep(0.01)
        assert params[0][0] == "holofc/holo1/param/k_p" and params[0][1] == b"2.5"

        # The getter blocks on its replies: keep that off the loop.
        replies = await loop.run_in_executor(
            None, lambda: [r.ok.payload.to_bytes() for r in ground.get(k.cmd("arm"), timeout=3)
                           if r.ok is not None])
        assert replies == [b"armed"]
        assert queries_seen == ["holofc/holo1/cmd/arm"]
        for s in subs:
            s.undeclare()

    try:
        asyncio.run(main())
    finally:
        ground.close()
        vehicle.close()


_OTHER_PROCESS = textwrap.dedent("""
    import sys, time
    sys.path.insert(0, {repo!r})
    from holofc.io.zenoh_session import keys, make_config, open_session
    k = keys("holo1")
    s = open_session(make_config(connect={endpoint!r}))
    s.declare_queryable(k.param, lambda q: q.reply(k.param_key("k_p"), b"2.5"))
    pub = s.declare_publisher(k.telemetry("state"))
    for i in range(300):
        pub.put(b"state %d" % i)
        time.sleep(0.01)
    s.close()
""")


def test_two_processes_exchange_publication_and_query():
    k = keys("holo1")
    port = _free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    here = open_session(make_config(listen=endpoint))
    got = []
    sub = here.declare_subscriber(k.telemetry_all, lambda s: got.append(s.payload.to_bytes()))
    proc = subprocess.Popen([sys.executable, "-c",
                             _OTHER_PROCESS.format(repo=str(REPO), endpoint=endpoint)])
    try:
        assert _wait(lambda: len(got) >= 3, timeout_s=10)
        assert got[0].startswith(b"state ")
        replies = []
        assert _wait(lambda: replies.extend(
            r.ok.payload.to_bytes() for r in here.get(k.param, timeout=1) if r.ok) or replies,
            timeout_s=5)
        assert replies[0] == b"2.5"
    finally:
        proc.kill()
        proc.wait()
        sub.undeclare()
        here.close()


# -- access control ----------------------------------------------------------------


def _openssl(*args):
    subprocess.run(["openssl", *args], check=True, capture_output=True)


@pytest.fixture(scope="module")
def pki(tmp_path_factory):
    """A CA, the vehicle's server certificate and client certificates, made with openssl."""
    if shutil.which("openssl") is None:
        pytest.skip("openssl not installed: cannot make test certificates")
    d = tmp_path_factory.mktemp("pki")
    ec = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"]

    def ca(name):
        _openssl("req", "-x509", *ec, "-days", "2", "-subj", f"/CN={name}",
                 "-keyout", str(d / f"{name}-key.pem"), "-out", str(d / f"{name}.pem"))

    def cert(cn, ca_name="ca"):
        ext = d / f"{cn}.ext"
        ext.write_text("subjectAltName=DNS:localhost,IP:127.0.0.1\nbasicConstraints=CA:FALSE\n"
                       "extendedKeyUsage=serverAuth,clientAuth\n")
        _openssl("req", *ec, "-subj", f"/CN={cn}", "-keyout", str(d / f"{cn}-key.pem"),
                 "-out", str(d / f"{cn}.csr"))
        _openssl("x509", "-req", "-in", str(d / f"{cn}.csr"), "-CA", str(d / f"{ca_name}.pem"),
                 "-CAkey", str(d / f"{ca_name}-key.pem"), "-CAcreateserial", "-days", "2",
                 "-extfile", str(ext), "-out", str(d / f"{cn}.pem"))

    ca("ca")
    ca("rogue-ca")
    for cn in ["holofc-vehicle", "holofc-ground", "holofc-vicon", "holofc-viewer",
               "holofc-ros2"]:
        cert(cn)
    cert("holofc-ground-forged", ca_name="rogue-ca")
    return d


def _onboard(pki, port):
    return make_config(config_file=ONBOARD, mode=None, scouting=None,
                       listen=f"tls/127.0.0.1:{port}", extra_json5={
                           "transport/link/tls/root_ca_certificate": str(pki / "ca.pem"),
                           "transport/link/tls/listen_private_key":
                               str(pki / "holofc-vehicle-key.pem"),
                           "transport/link/tls/listen_certificate":
                               str(pki / "holofc-vehicle.pem"),
                       })


def _ground(pki, port, cn):
    extra = {"transport/link/tls/root_ca_certificate": str(pki / "ca.pem"),
             "connect/timeout_ms": 500}
    if cn is not None:
        extra["transport/link/tls/connect_private_key"] = str(pki / f"{cn}-key.pem")
        extra["transport/link/tls/connect_certificate"] = str(pki / f"{cn}.pem")
    else:  # no client certificate at all
        extra["transport/link/tls/enable_mtls"] = False
    return make_config(config_file=GROUND, mode=None, scouting=None,
                       connect=f"tls/localhost:{port}", extra_json5=extra)


class _Vehicle:
    """The vehicle side: records what reaches its param/cmd/mocap subscribers."""

    def __init__(self, conf):
        self.k = keys("holo1")
        self.session = open_session(conf)
        self.received = []
        s = self.session
        s.declare_subscriber("holofc/holo1/**", self._on_sample)
        s.declare_queryable(self.k.cmd_all, lambda q: q.reply(self.k.cmd("arm"), b"armed"))
        self.telemetry = s.declare_publisher(self.k.telemetry("state"))

    def _on_sample(self, sample):
        self.received.append((str(sample.key_expr), sample.payload.to_bytes()))

    def from_(self, tag):
        return [key for key, payload in self.received if payload == tag]

    def close(self):
        self.session.close()


def _try_as(vehicle, conf, tag):
    """Connect with conf, try a put on param and mocap, a cmd query, and a telemetry
    subscription; report what got through. A refused connection is reported too."""
    k = vehicle.k
    try:
        client = open_session(conf)
    except zenoh.ZError:
        return {"connected": False}
    try:
        if not _wait(lambda: list(client.info.peers_zid()) or list(client.info.routers_zid()),
                     timeout_s=2):
            return {"connected": False}
        telemetry = []
        client.declare_subscriber(k.telemetry_all, lambda s: telemetry.append(1))
        for _ in range(15):  # repeated: declarations take a moment to propagate
            client.put(k.param_key("k_p"), tag)
            client.put(k.mocap_pose, tag)
            vehicle.telemetry.put(b"state")
            time.sleep(0.02)
        replies = [r.ok.payload.to_bytes() for r in client.get(k.cmd("arm"), timeout=0.5)
                   if r.ok is not None]
        time.sleep(0.1)
        got = vehicle.from_(tag)
        return {"connected": True,
                "param": k.param_key("k_p") in got,
                "mocap": k.mocap_pose in got,
                "cmd_reply": replies == [b"armed"],
                "telemetry": bool(telemetry)}
    finally:
        client.close()


def test_access_control_mtls_only_ground_may_change_params(pki):
    port = _free_port()
    vehicle = _Vehicle(_onboard(pki, port))
    try:
        ground = _try_as(vehicle, _ground(pki, port, "holofc-ground"), b"ground")
        vicon = _try_as(vehicle, _ground(pki, port, "holofc-vicon"), b"vicon")
        viewer = _try_as(vehicle, _ground(pki, port, "holofc-viewer"), b"viewer")
        forged = _try_as(vehicle, _ground(pki, port, "holofc-ground-forged"), b"forged")
        anonymous = _try_as(vehicle, _ground(pki, port, None), b"anon")
    finally:
        vehicle.close()
    assert ground == {"connected": True, "param": True, "mocap": False, "cmd_reply": True,
                      "telemetry": True}
    assert vicon == {"connected": True, "param": False, "mocap": True, "cmd_reply": False,
                     "telemetry": True}
    assert viewer == {"connected": True, "param": False, "mocap": False, "cmd_reply": False,
                      "telemetry": True}
    # Same CN, but signed by another CA; and no certificate: no link at all.
    assert forged == {"connected": False}
    assert anonymous == {"connected": False}


def test_access_control_ros2_bridge_sees_holofc_ros2_topics_only(pki):
    """Issue 24: the shipped ACL let no rmw_zenoh node see anything. A ROS 2 bridge (an
    rmw_zenohd with the certificate CN holofc-ros2, deploy/zenoh-ros2-bridge.json5) sees
    the daemon's ROS 2 topics and liveliness tokens, sends the mocap topic, and nothing
    else: no holofc/** (telemetry JSON, param, cmd), no other node's tokens, no put into
    holofc's own ROS 2 topics."""
    from holofc.protocol import ros2

    port = _free_port()
    vehicle = open_session(_onboard(pki, port))
    pose_key = ros2.topic_key(0, "/holofc/holo1/pose", ros2.POSE_STAMPED)
    tf_key = ros2.topic_key(0, "/tf", ros2.TF_MESSAGE)
    mocap_key = ros2.topic_key(0, "/vrpn_mocap/holo1/pose", ros2.POSE_STAMPED)
    zid = str(vehicle.info.zid)
    ours = ros2.liveliness_node(0, zid, 0, "holofc_holo1")
    other = ros2.liveliness_node(0, zid, 1, "someone_else")
    got_vehicle: list = []
    for ke in ("*/vrpn_mocap/**", "*/holofc/**", "holofc/**"):
        vehicle.declare_subscriber(ke, lambda s: got_vehicle.append(str(s.key_expr)),
                                   allowed_origin=zenoh.Locality.REMOTE)
    tokens = [vehicle.liveliness().declare_token(ours),
              vehicle.liveliness().declare_token(other)]
    bridge = open_session(_ground(pki, port, "holofc-ros2"))
    try:
        assert _wait(lambda: list(bridge.info.routers_zid()) or list(bridge.info.peers_zid()))
        seen: list = []
        live: list = []
        # what rmw_zenoh nodes declare (their topics), and holofc's own keys
        for ke in ("*/holofc/**", "*/tf/**", "holofc/**"):
            bridge.declare_subscriber(ke, lambda s: seen.append(str(s.key_expr)),
                                      allowed_origin=zenoh.Locality.REMOTE)
        bridge.liveliness().declare_subscriber("@ros2_lv/**", history=True,
                                               handler=lambda s: live.append(str(s.key_expr)))
        for _ in range(15):
            vehicle.put(pose_key, b"p")
            vehicle.put(tf_key, b"t")
            vehicle.put("holofc/holo1/telemetry/state", b"{}")
            bridge.put(mocap_key, b"m")
            bridge.put(pose_key, b"forged")
            bridge.put("holofc/holo1/param/k_p", b"1")
            time.sleep(0.02)
        replies = [str(r.ok.key_expr) for r in bridge.liveliness().get("@ros2_lv/**",
                                                                      timeout=0.5)
                   if r.ok is not None]
        time.sleep(0.1)
    finally:
        bridge.close()
        for t in tokens:
            t.undeclare()
        vehicle.close()
    assert pose_key in seen and tf_key in seen
    assert not any(k.startswith("holofc/") for k in seen), seen
    assert ours in live and other not in live
    assert ours in replies and other not in replies
    assert mocap_key in got_vehicle
    assert pose_key not in got_vehicle and "holofc/holo1/param/k_p" not in got_vehicle


def test_access_control_user_password_alternative(tmp_path):
    """The same rules with subjects named by user/password authentication over tcp."""
    (tmp_path / "users.txt").write_text("holofc-ground:g-secret\nholofc-viewer:v-secret\n")
    acl = json.loads(make_config(config_file=ONBOARD).get_json("access_control"))
    acl["subjects"] = [{"id": "anyone", "usernames": ["holofc-ground", "holofc-viewer",
                                                      "holofc-vicon"]},
                       {"id": "ground", "usernames": ["holofc-ground"]},
                       {"id": "vicon", "usernames": ["holofc-vicon"]},
                       {"id": "ros2", "usernames": ["holofc-ros2"]}]
    port = _free_port()
    ep = f"tcp/127.0.0.1:{port}"
    vehicle = _Vehicle(make_config(listen=ep, extra_json5={
        "transport/auth/usrpwd/dictionary_file": str(tmp_path / "users.txt"),
        "access_control": acl}))

    def client(user, password):
        extra = {"connect/timeout_ms": 500}
        if user:
            extra["transport/auth/usrpwd/user"] = user
            extra["transport/auth/usrpwd/password"] = password
        return make_config(mode="client", connect=ep, extra_json5=extra)

    try:
        ground = _try_as(vehicle, client("holofc-ground", "g-secret"), b"ground")
        viewer = _try_as(vehicle, client("holofc-viewer", "v-secret"), b"viewer")
        wrong = _try_as(vehicle, client("holofc-ground", "guess"), b"wrong")
        anonymous = _try_as(vehicle, client(None, None), b"anon")
        # A subscription to ** is not under holofc/**: refused, it gets nothing.
        wide = open_session(client("holofc-viewer", "v-secret"))
        narrow = open_session(client("holofc-viewer", "v-secret"))
        got = {"**": 0, "telemetry": 0}
        wide.declare_subscriber("**", lambda s: got.__setitem__("**", got["**"] + 1))
        narrow.declare_subscriber(vehicle.k.telemetry_all,
                                  lambda s: got.__setitem__("telemetry", got["telemetry"] + 1))
        for _ in range(20):
            vehicle.telemetry.put(b"state")
            time.sleep(0.02)
        wide.close()
        narrow.close()
    finally:
        vehicle.close()
    assert got["telemetry"] > 0 and got["**"] == 0
    assert ground["param"] and ground["cmd_reply"]
    assert viewer["connected"] and not viewer["param"] and not viewer["cmd_reply"]
    assert viewer["telemetry"]
    assert wrong == {"connected": False}
    assert anonymous == {"connected": False}


def test_holofc_param_over_tls_with_the_deploy_configs(pki, tmp_path):
    """`holofc param get` as an operator runs it, with deploy/zenoh-ground.json5 and the
    ground certificate: answered over mTLS. With the viewer's certificate the same command
    gets no answer (the vehicle's access control drops the query) and says so."""
    port = _free_port()
    vehicle = _Vehicle(_onboard(pki, port))
    asked = []

    def on_param(q):
        asked.append(str(q.key_expr))
        q.reply(str(q.key_expr), json.dumps({"ok": True, "values": {"gains.K_p1": [1, 2, 3]}}))

    vehicle.session.declare_queryable(vehicle.k.param, on_param)

    def run_as(cn):
        conf = tmp_path / f"zenoh-{cn}.json5"
        conf.write_text(str(_ground(pki, port, cn)))
        return subprocess.run([sys.executable, "-m", "holofc.cli", "param", "get", "gains.K_p1",
                               "--zenoh-config", str(conf), "--timeout", "3", "--json"],
                              capture_output=True, text=True, timeout=60)

    try:
        ground = run_as("holofc-ground")
        viewer = run_as("holofc-viewer")
    finally:
        vehicle.close()
    assert ground.returncode == 0, ground.stderr
    assert json.loads(ground.stdout)["values"] == {"gains.K_p1": [1, 2, 3]}
    assert viewer.returncode != 0
    assert "no daemon answered" in viewer.stderr
    assert asked == [vehicle.k.param_key("get")], "only the ground's query reached the vehicle"
