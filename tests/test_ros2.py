"""holofc.protocol.ros2: CDR bytes, type hashes and rmw_zenoh keys against rosbags (a
well-kept pure-Python ROS 2 implementation), and the mocap decoding's refusals."""

from __future__ import annotations

import math
import struct
import time

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from holofc.protocol import mocap, ros2

rosbags_typesys = pytest.importorskip("rosbags.typesys")
from rosbags.typesys import Stores, get_typestore  # noqa: E402

STORE = get_typestore(Stores.ROS2_JAZZY)
finite = st.floats(-1e6, 1e6, allow_nan=False)
t_ns = st.integers(0, (2 ** 31 - 1) * 10 ** 9)  # builtin_interfaces/Time: int32 seconds


def _rosbags_pose(t: int, frame: str, p, q):
    T = STORE.types
    sec, nsec = divmod(t, 10 ** 9)
    return T["geometry_msgs/msg/PoseStamped"](
        header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=sec,
                                                                              nanosec=nsec),
                                        frame_id=frame),
        pose=T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=p[0], y=p[1], z=p[2]),
            orientation=T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3])))


@pytest.mark.parametrize("typ", list(ros2.MSG_TYPES.values()), ids=lambda t: t.name)
def test_type_hashes_are_rosbags_rihs01(typ):
    assert STORE.hash_rihs01(typ.name) == typ.hash


def test_std_msgs_string_hash_is_rmw_zenohs_example():
    # rmw_zenoh's design document: 0/chatter/std_msgs::msg::dds_::String_/RIHS01_df66...
    assert STORE.hash_rihs01("std_msgs/msg/String") == (
        "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18")


@settings(max_examples=60, deadline=None)
@given(t=t_ns, frame=st.text(st.characters(codec="utf-8", exclude_characters="\x00"),
                             max_size=20),
       p=st.tuples(finite, finite, finite), q=st.tuples(finite, finite, finite, finite))
def test_pose_stamped_bytes_are_rosbags(t, frame, p, q):
    ours = ros2.encode_pose_stamped(t, frame, p, q)
    assert ours == STORE.serialize_cdr(_rosbags_pose(t, frame, p, q),
                                       "geometry_msgs/msg/PoseStamped")
    sec, nsec, f, pp, qq = ros2.decode_pose_stamped(ours)
    assert (sec * 10 ** 9 + nsec, f, pp, qq) == (t, frame, p, q)
    if frame:
        assert ros2.PoseBuilder(frame).encode(t, p, q) == ours


@settings(max_examples=40, deadline=None)
@given(t=t_ns, p=st.tuples(finite, finite, finite),
       rpy=st.tuples(*[st.floats(-3.2, 3.2)] * 3), alpha=st.tuples(*[st.floats(-1.6, 1.6)] * 4))
def test_tf_message_bytes_are_rosbags(t, p, rpy, alpha):
    tf = ros2.TFBuilder(0.3)
    ours = tf.encode(t, p, rpy, alpha)
    msg = STORE.deserialize_cdr(ours, "tf2_msgs/msg/TFMessage")
    assert STORE.serialize_cdr(msg, "tf2_msgs/msg/TFMessage") == ours
    assert [x.child_frame_id for x in msg.transforms] == ["base_link", "prop1", "prop2",
                                                          "prop3", "prop4"]
    generic = ros2.encode_tf_message(
        (t, x.header.frame_id, x.child_frame_id,
         (x.transform.translation.x, x.transform.translation.y, x.transform.translation.z),
         (x.transform.rotation.x, x.transform.rotation.y, x.transform.rotation.z,
          x.transform.rotation.w)) for x in msg.transforms)
    assert generic == ours


def test_vehicle_frames_carry_the_vehicle_prefix():
    """Per-vehicle frames (issue 24): <v>/base_link, <v>/prop1..4 under the shared world,
    bytes still what rosbags reads and writes; the prefix is a ROS 2 name token."""
    assert ros2.frame_prefix("holo1") == "holo1/"
    assert ros2.frame_prefix("9 lab-b") == "_9_lab_b/"
    assert ros2.frame_prefix("") == ""
    tf = ros2.TFBuilder(0.3, prefix=ros2.frame_prefix("holo2"))
    ours = tf.encode(123_000_000_456, (1.0, 2.0, 3.0), (0.1, 0.2, 0.3), (0.1, -0.1, 0.2, 0.0))
    msg = STORE.deserialize_cdr(ours, "tf2_msgs/msg/TFMessage")
    assert STORE.serialize_cdr(msg, "tf2_msgs/msg/TFMessage") == ours
    assert [(x.header.frame_id, x.child_frame_id) for x in msg.transforms] == \
        [("world", "holo2/base_link")] + [("holo2/base_link", f"holo2/prop{i}")
                                          for i in range(1, 5)]
    # the same transforms as the unprefixed builder, names aside
    plain = STORE.deserialize_cdr(ros2.TFBuilder(0.3).encode(
        123_000_000_456, (1.0, 2.0, 3.0), (0.1, 0.2, 0.3), (0.1, -0.1, 0.2, 0.0)),
        "tf2_msgs/msg/TFMessage")
    assert [x.transform for x in msg.transforms] == [x.transform for x in plain.transforms]


def test_quaternions_are_the_rotation_matrices_of_the_model():
    from holofc.model.so3 import quat_to_R, rot_x, rot_y, rot_z

    r, p, y = 0.3, -0.2, 1.1
    x, yy, z, w = ros2.quat_from_rpy(r, p, y)
    R = rot_z(y) @ rot_y(p) @ rot_x(r)
    assert abs(quat_to_R((w, x, yy, z)) - R).max() < 1e-12
    # group 2: R_Z(pi/2) R_X(alpha) (holofc.model.geometry)
    a = 0.4
    x, yy, z, w = ros2.quat_mul(ros2.quat_about_z(math.pi / 2), ros2.quat_about_x(a))
    assert abs(quat_to_R((w, x, yy, z)) - rot_z(math.pi / 2) @ rot_x(a)).max() < 1e-12


def test_diagnostic_status_bytes_are_rosbags():
    ours = ros2.encode_diagnostic_status(2, "holofc/holo1", "FAILSAFE", "holo1",
                                         [("state", "FAILSAFE"), ("phase", "land"),
                                          ("mocap_age_ms", "12.5")])
    msg = STORE.deserialize_cdr(ours, "diagnostic_msgs/msg/DiagnosticStatus")
    assert msg.level == 2 and msg.message == "FAILSAFE"
    assert [(kv.key, kv.value) for kv in msg.values][1] == ("phase", "land")
    assert STORE.serialize_cdr(msg, "diagnostic_msgs/msg/DiagnosticStatus") == ours


def test_mocap_from_a_ros2_pose_and_its_refusals():
    q = (0.0, 0.0, math.sin(0.2), math.cos(0.2))            # x y z w
    data = ros2.encode_pose_stamped(1_700_000_000_250_000_000, "world", (1.0, 2.0, 0.5), q)
    assert data[:4] == b"\x00\x01\x00\x00" and mocap.SIZE == 44
    pose = ros2.mocap_from_cdr(data)
    assert pose.valid and pose.t_ns == 1_700_000_000_250_000_000
    assert pose.p_W == (1.0, 2.0, 0.5)
    assert pose.q_WB == (q[3], q[0], q[1], q[2])          # holofc's (w, x, y, z)
    assert pose.seq == (pose.t_ns // 1000) & 0xFFFF_FFFF
    lost = ros2.mocap_from_cdr(ros2.encode_pose_stamped(5, "world", (0, 0, 0), (0, 0, 0, 0)))
    assert not lost.valid
    bad = {
        "not CDR LE": b"\x00\x00\x00\x00" + data[4:],
        "short": data[:40],
        "trailing": data + b"\x01",
        "norm": ros2.encode_pose_stamped(5, "w", (0, 0, 0), (0, 0, 0, 2.0)),
        "nan": ros2.encode_pose_stamped(5, "w", (math.nan, 0, 0), (0, 0, 0, 1.0)),
        "no NUL": data[:16] + b"worldX" + data[22:],
        "string length": data[:12] + struct.pack("<I", 10 ** 6) + data[16:],
        "nanosec": data[:8] + struct.pack("<I", 10 ** 9) + data[12:],
        "empty": b"",
    }
    for why, d in bad.items():
        with pytest.raises(mocap.MocapDecodeError):
            ros2.mocap_from_cdr(d)
        assert why


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=120))
def test_any_bytes_decode_or_refuse_cleanly(data):
    try:
        pose = ros2.mocap_from_cdr(b"\x00\x01\x00\x00" + data)
    except mocap.MocapDecodeError:
        return
    assert all(math.isfinite(v) for v in (*pose.p_W, *pose.q_WB))


def test_rmw_zenoh_keys_and_attachment():
    k = ros2.topic_key(0, "/holofc/holo1/pose", ros2.POSE_STAMPED)
    assert k == ("0/holofc/holo1/pose/geometry_msgs::msg::dds_::PoseStamped_/"
                 "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8")
    assert ros2.topic_key_any_hash(7, "/vrpn_mocap/holo1/pose", ros2.POSE_STAMPED) == (
        "7/vrpn_mocap/holo1/pose/geometry_msgs::msg::dds_::PoseStamped_/*")
    for bad in ("pose", "/a//b", "/a/", "/a*", ""):
        with pytest.raises(ValueError):
            ros2.topic_key(0, bad, ros2.POSE_STAMPED)
    with pytest.raises(ValueError):
        ros2.topic_key(233, "/a", ros2.POSE_STAMPED)
    tok = ros2.liveliness_publisher(0, "abc123", 0, 1, "holofc_holo1", "/holofc/holo1/pose",
                                    ros2.POSE_STAMPED)
    assert tok == ("@ros2_lv/0/abc123/0/1/MP/%/%/holofc_holo1/%holofc%holo1%pose/"
                   "geometry_msgs::msg::dds_::PoseStamped_/" + ros2.POSE_STAMPED.hash
                   + "/::,10:,:,:,,")
    assert ros2.liveliness_node(0, "abc123", 0, "holofc_holo1") == \
        "@ros2_lv/0/abc123/0/0/NN/%/%/holofc_holo1"
    g = ros2.gid(tok)
    att = ros2.attachment(1, 1_700_000_000_000_000_000, g)
    assert len(att) == 33 and att[16] == 16
    assert ros2.decode_attachment(att) == (1, 1_700_000_000_000_000_000, g)


def test_ros2_node_on_zenoh_tokens_keys_attachment_and_encoding(tmp_path):
    """What a ROS 2 node on rmw_zenoh sees of holofc's: liveliness tokens of the node and
    its publisher, samples on the topic key with the 33-byte attachment, CDR that decodes."""
    import threading

    from holofc.io.zenoh_session import Ros2Node, local_endpoint, make_config, open_session

    ep = local_endpoint(tmp_path / "run")
    a = open_session(make_config(listen=ep))
    b = open_session(make_config(connect=ep))
    node = None
    try:
        got, ready = [], threading.Event()

        def on_sample(s):
            got.append((str(s.key_expr), s.payload.to_bytes(), s.attachment.to_bytes(),
                        str(s.encoding)))
            ready.set()
        key = ros2.topic_key_any_hash(0, "/holofc/holo1/pose", ros2.POSE_STAMPED)
        sub = b.declare_subscriber(key, on_sample)
        node = Ros2Node(a, "holofc_holo1")
        pub = node.publisher("/holofc/holo1/pose", ros2.POSE_STAMPED)
        data = ros2.encode_pose_stamped(1_700_000_000_000_000_000, "world", (1, 2, 3),
                                        (0, 0, 0, 1))
        t_end = time.monotonic() + 10
        while not ready.is_set() and time.monotonic() < t_end:
            pub.put(data)
            ready.wait(0.1)
        assert got, "no sample on the rmw_zenoh key"
        k, payload, att, enc = got[0]
        assert k == ros2.topic_key(0, "/holofc/holo1/pose", ros2.POSE_STAMPED)
        assert payload == data and enc == "application/cdr;geometry_msgs/msg/PoseStamped"
        seq, ts, g = ros2.decode_attachment(att)
        assert seq >= 1 and abs(ts - time.time_ns()) < 60e9 and g == pub.gid
        tokens = sorted(str(r.ok.key_expr) for r in b.liveliness().get("@ros2_lv/0/**",
                                                                        timeout=5.0)
                        if r.ok is not None)
        zid = str(a.zid())
        assert f"@ros2_lv/0/{zid}/0/0/NN/%/%/holofc_holo1" in tokens
        assert ros2.liveliness_publisher(0, zid, 0, 1, "holofc_holo1", "/holofc/holo1/pose",
                                         ros2.POSE_STAMPED) in tokens
        sub.undeclare()
    finally:
        if node is not None:
            node.close()
        b.close()
        a.close()


def test_daemon_ros2_tf_names_the_vehicles_frames():
    """The daemon's ROS 2 output (holofc.daemon.loop.Ros2Out) puts /tf with the vehicle's
    frames: two daemons on one ROS domain give one tree, joined at world."""
    from holofc.daemon.loop import Ros2Out

    class _Pub:
        def __init__(self, topic):
            self.topic, self.data = topic, []

        def put(self, data):
            self.data.append(bytes(data))

    class _Node:
        def __init__(self):
            self.pubs = {}

        def publisher(self, topic, typ):
            return self.pubs.setdefault(topic, _Pub(topic))

    frames = {}
    for v in ("holo1", "lab-b 2"):
        node = _Node()
        Ros2Out(node, v, 0.3).publish({
            "p_W": [0.0, 0.0, 1.0], "rpy": [0.0, 0.1, 0.2], "alpha": [0.1, 0.2, 0.3, 0.4],
            "p_d_W": None, "state": "FLYING", "links": {}, "mocap": {}})
        (tf,) = node.pubs["/tf"].data
        msg = STORE.deserialize_cdr(tf, "tf2_msgs/msg/TFMessage")
        frames[v] = [(x.header.frame_id, x.child_frame_id) for x in msg.transforms]
    assert frames["holo1"] == [("world", "holo1/base_link")] + [
        ("holo1/base_link", f"holo1/prop{i}") for i in range(1, 5)]
    assert frames["lab-b 2"][0] == ("world", "lab_b_2/base_link")
    assert {f for p in frames["holo1"] for f in p} & {f for p in frames["lab-b 2"]
                                                      for f in p} == {"world"}
