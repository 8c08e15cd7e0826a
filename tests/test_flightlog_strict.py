"""A flight log that strict ROS 2 readers open: every message of a lockstep flight's log
decoded by mcap-ros2-support and by rosbags, the scene channels checked against the row,
the code tables in the metadata (issue 13, "Flight logs any MCAP tool opens")."""

from __future__ import annotations

import collections
import json
import math

import numpy as np
import pytest

mcap_ros2 = pytest.importorskip("mcap_ros2.decoder")
rosbags_typesys = pytest.importorskip("rosbags.typesys")

from mcap.reader import make_reader  # noqa: E402

from holofc.daemon import logrow  # noqa: E402
from holofc.flightlog import (  # noqa: E402
    CODES_METADATA_NAME,
    POSE_TOPIC,
    REFERENCE_POSE_TOPIC,
    TF_TOPIC,
    TOPIC,
    FlightLog,
    read_flightlog,
)
from holofc.protocol import ros2  # noqa: E402


@pytest.fixture(scope="module")
def flight_log(tmp_path_factory) -> str:
    """A short lockstep hover (seconds of wall time, deterministic from the seed)."""
    from holofc.sim.lockstep import LockstepConfig, run_lockstep

    path = str(tmp_path_factory.mktemp("strict") / "hover.mcap")
    cfg = LockstepConfig(scenario="hover", duration_s=1.0, seed=5, log_path=path,
                         mission={"idle_s": 0.5, "takeoff_s": 2.0, "settle_s": 0.5,
                                  "ramp_s": 1.0, "land_s": 2.0})
    res = run_lockstep(cfg)
    assert res.summary is not None, "the lockstep flight did not end"
    return path


def _strict_decode_all(path: str) -> tuple[collections.Counter, dict]:
    """Every message through mcap-ros2-support's decoder: it refuses invalid field names
    and any byte layout that does not match the schema."""
    factory = mcap_ros2.DecoderFactory()
    counts: collections.Counter = collections.Counter()
    first: dict = {}
    decoders: dict = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages():
            assert schema.encoding == "ros2msg" and channel.message_encoding == "cdr", \
                channel.topic
            dec = decoders.get(channel.id)
            if dec is None:
                dec = decoders[channel.id] = factory.decoder_for("cdr", schema)
            msg = dec(message.data)
            counts[channel.topic] += 1
            first.setdefault(channel.topic, [])
            if len(first[channel.topic]) < 400:
                first[channel.topic].append((message.log_time, msg))
    return counts, first


def test_every_message_decodes_with_mcap_ros2_support(flight_log):
    counts, msgs = _strict_decode_all(flight_log)
    log = read_flightlog(flight_log)
    n = len(log)
    assert n > 1000
    assert counts[TOPIC] == n
    assert counts["/holofc/core_io"] >= n
    # the scene at 50 Hz beside the 500 Hz row
    for topic in (TF_TOPIC, POSE_TOPIC):
        assert abs(counts[topic] - n / 10) <= 2, (topic, counts[topic], n)
    assert 0 < counts[REFERENCE_POSE_TOPIC] <= counts[POSE_TOPIC]
    # the decoded row is the row read_flightlog gives, field by field (ROS 2 names)
    t0, row = msgs[TOPIC][100]
    for c in logrow.COLUMNS:
        v = getattr(row, c)
        assert (math.isnan(v) and math.isnan(log[c][100])) or v == log[c][100], c


def test_scene_matches_the_row(flight_log):
    _, msgs = _strict_decode_all(flight_log)
    log = read_flightlog(flight_log)
    by_log_time = {int(t): i for i, t in enumerate(log.log_time_ns)}
    flying = 0
    for t, tfm in msgs[TF_TOPIC]:
        i = by_log_time[t]
        names = [(x.header.frame_id, x.child_frame_id) for x in tfm.transforms]
        # the vehicle's frames (lockstep's vehicle: "lockstep"), "world" shared
        assert names == [("world", "lockstep/base_link")] + [
            ("lockstep/base_link", f"lockstep/prop{k}") for k in range(1, 5)]
        body = tfm.transforms[0].transform
        p = [log[f"p_{a}"][i] for a in "xyz"]
        assert [body.translation.x, body.translation.y, body.translation.z] == p
        q = ros2.quat_from_rpy(*(log[f"rpy_{a}"][i] for a in ("roll", "pitch", "yaw")))
        r = body.rotation
        assert np.allclose([r.x, r.y, r.z, r.w], q, atol=1e-12)
        assert tfm.transforms[0].header.stamp.sec * 10**9 + \
            tfm.transforms[0].header.stamp.nanosec == t
        for k in range(4):
            a = log[f"alpha_{k + 1}"][i]
            if not math.isfinite(a):
                continue
            rot = tfm.transforms[1 + k].transform.rotation
            # R_Z(k pi/2) R_X(alpha): the tilt is the rotation's angle about the arm
            expect = ros2.quat_mul(ros2.quat_about_z(k * math.pi / 2), ros2.quat_about_x(a))
            assert np.allclose([rot.x, rot.y, rot.z, rot.w], expect, atol=1e-12)
            tr = tfm.transforms[1 + k].transform.translation
            assert math.hypot(tr.x, tr.y) == pytest.approx(0.3)
        if abs(log["alpha_1"][i]) > 1e-3:
            flying += 1
    assert flying > 0, "no transform with a tilted group: the tilts are not in the scene"
    for t, ps in msgs[REFERENCE_POSE_TOPIC]:
        i = by_log_time[t]
        pos = ps.pose.position
        assert [pos.x, pos.y, pos.z] == [log[f"pd_{a}"][i] for a in "xyz"]
        assert ps.header.frame_id == "world"


def test_code_tables_in_the_metadata(flight_log):
    with open(flight_log, "rb") as f:
        meta = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    codes = {k: json.loads(v) for k, v in meta[CODES_METADATA_NAME].items()}
    assert codes == logrow.code_tables()
    assert codes["state"]["FLYING"] == 2 and codes["phase"]["hover"] == logrow.PHASE_CODES["hover"]
    log = read_flightlog(flight_log)
    assert set(np.unique(log["state"]).astype(int)) <= set(codes["state"].values())
    assert set(np.unique(log["phase"]).astype(int)) <= set(codes["phase"].values())


def test_rosbags_reads_every_message_too(flight_log):
    """A second, independent strict reader: rosbags' CDR deserializer with the log's own
    schemas registered (ROS 2 Jazzy definitions for the standard types)."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    counts: collections.Counter = collections.Counter()
    with open(flight_log, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        for schema in summary.schemas.values():
            if schema.name.startswith("holofc_msgs/"):
                store.register(get_types_from_msg(schema.data.decode(), schema.name))
        for schema, channel, message in reader.iter_messages():
            msg = store.deserialize_cdr(message.data, schema.name)
            # and the bytes come back the same: the layout is the one rosbags writes
            assert store.serialize_cdr(msg, schema.name) == message.data, channel.topic
            counts[channel.topic] += 1
    assert counts[TOPIC] == len(read_flightlog(flight_log))
    assert set(counts) == {TOPIC, "/holofc/core_io", TF_TOPIC, POSE_TOPIC,
                           REFERENCE_POSE_TOPIC}


def test_old_column_names_are_refused_at_open(tmp_path):
    """What made mcap-ros2-support refuse the logs of before (issue 13)."""
    for bad in ("eP_x", "H", "e__p", "p_"):
        with pytest.raises(ValueError, match="ROS 2 field name"):
            FlightLog(str(tmp_path / "x.mcap"), ["ok", bad])
    assert all(logrow.ROS2_FIELD_RE.match(c) for c in logrow.COLUMNS)
    assert set(logrow.RENAMED.values()) <= set(logrow.COLUMNS)


def test_scene_is_off_without_the_pose_columns(tmp_path):
    path = str(tmp_path / "plain.mcap")
    with FlightLog(path, ["a", "b"]) as fl:
        for k in range(50):
            fl.append(k * 2_000_000, (k, -k))
    with open(path, "rb") as f:
        topics = {c.topic for c in make_reader(f).get_summary().channels.values()}
    assert topics == {TOPIC}
    with pytest.raises(ValueError, match="lack p_x"):
        FlightLog(str(tmp_path / "y.mcap"), ["a"], scene=True)
