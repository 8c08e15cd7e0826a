"""A flight log that cannot execute and cannot lie (issue 24): the core's state as data
(holofc.core.corestate, never pickle), a crafted log runs nothing, a flipped byte and a cut
log are reported (JSON and exit code), and replay compares the derived channels and
the timing columns too."""

from __future__ import annotations

import json
import os
import pickle
import shutil
import subprocess
import sys

import numpy as np
import pytest

from holofc.core import corelog, corestate
from holofc.core.pipeline import FlightCore
from holofc.daemon.replay import ReplayError, load_log, replay
from holofc.flightlog import FlightLog, scan_flightlog


@pytest.fixture(scope="module")
def flight_log(tmp_path_factory) -> str:
    from holofc.sim.lockstep import LockstepConfig, run_lockstep

    path = str(tmp_path_factory.mktemp("integrity") / "hover.mcap")
    cfg = LockstepConfig(scenario="hover", duration_s=0.5, seed=7, log_path=path,
                         mission={"idle_s": 0.2, "takeoff_s": 1.0, "settle_s": 0.2,
                                  "ramp_s": 0.5, "land_s": 1.0})
    assert run_lockstep(cfg).summary is not None
    return path


def _replay_cli(path: str) -> tuple[int, dict]:
    exe = os.path.join(os.path.dirname(sys.executable), "holofc")
    p = subprocess.run([exe, "replay", path, "--json"], capture_output=True, text=True,
                       timeout=120)
    return p.returncode, (json.loads(p.stdout) if p.stdout.strip() else {"stderr": p.stderr})


def test_whole_log_replays_identically_and_completely(flight_log):
    rc, obj = _replay_cli(flight_log)
    assert rc == 0, obj
    assert obj["identical"] and obj["complete"]
    assert obj["ticks"] == obj["ticks_in_log"] > 1000
    assert not obj["truncated"] and not obj["damaged"]
    c = obj["compared"]
    # every row's values, its timing and the scene were compared, not skipped
    assert c["rows"] == c["timing"] > 1000 and c["scene"] > 100


def test_state_is_data_and_round_trips(flight_log):
    fl = load_log(flight_log)
    head = fl.snapshot.split(b"\n", 1)[0]
    assert json.loads(head)["format"] == "holofc-core-state"
    core = FlightCore.restore(fl.snapshot)
    assert core.snapshot() == fl.snapshot          # nothing lost or reordered
    with pytest.raises(corestate.StateError, match="SHA-256"):
        FlightCore.restore(fl.snapshot[:-3] + b"1]}")


def _memory_order(a: np.ndarray) -> list[int]:
    """a's axes by decreasing stride: the order its memory runs in."""
    return sorted(range(a.ndim), key=lambda i: -abs(a.strides[i]))


def test_arrays_keep_their_memory_order():
    """An F-ordered matrix, a permuted 3-D array and a strided view come back with their
    values and their layout (numpy's last bits depend on it); C-ordered ones are written
    as before (no "ax": older documents read the same)."""
    base = np.arange(24.0).reshape(2, 3, 4)
    arrays = [np.asfortranarray(np.arange(12.0).reshape(3, 4)), base.transpose(2, 0, 1),
              base[:, ::2, :].transpose(1, 2, 0), np.arange(6.0).reshape(2, 3)]
    doc = corestate.dumps(arrays)
    body = json.loads(doc.split(b"\n", 1)[1])
    assert [("ax" in n) for n in body["l"]] == [True, True, True, False]
    back = corestate.loads(doc)
    for a, b in zip(arrays, back, strict=True):
        assert b.shape == a.shape and np.array_equal(a, b)
        assert _memory_order(b) == _memory_order(a)
    assert back[0].flags.f_contiguous and not back[0].flags.c_contiguous
    assert back[3].flags.c_contiguous
    assert corestate.dumps(back) == doc


def test_restored_numpy_decoupling_computes_the_same_bits():
    """The cause of a numpy-path replay that flew apart from tick 501 on (alpha_des_2 in
    the last bit, then ~1 rad of alpha_cmd): the rotors' geometry is F-ordered
    (RotorSet: np.array(...).T) and a C-ordered copy of it makes Decoupling.update's
    matmuls round differently (on this machine's BLAS 122 of 200 states differ). A
    restored one must give the original's bits."""
    from holofc import native
    from holofc.model.decoupling import Decoupling
    from holofc.params import Params

    with native.python_paths():
        dec = Decoupling(Params())
    assert dec._native is None and dec.rotors.z0.flags.f_contiguous

    def run(d) -> np.ndarray:
        rng = np.random.default_rng(1)
        out = []
        for _ in range(200):
            alpha = rng.uniform(-1.0, 1.0, 4)
            w = rng.uniform(200.0, 900.0, 4) * np.array([1.0, -1.0, 1.0, -1.0])
            R_WB = np.linalg.qr(rng.normal(size=(3, 3)))[0]
            d.update(alpha, w, R_WB, rng.normal(size=3))
            out.append(d._buf.copy())
        return np.array(out)

    again = corestate.loads(corestate.dumps(dec))
    assert again._native is None
    assert run(again).tobytes() == run(dec).tobytes()


def _doc(body: dict) -> bytes:
    import hashlib

    raw = json.dumps(body).encode()
    return json.dumps({"format": corestate.FORMAT, "version": corestate.VERSION,
                       "sha256": hashlib.sha256(raw).hexdigest()}).encode() + b"\n" + raw


@pytest.mark.parametrize("body", [
    {"o": "os:system", "id": 0, "s": None},
    {"o": "builtins:eval", "id": 0, "s": None},
    {"cls": "subprocess:Popen"},
    {"e": "holofc.core.pipeline:os.system", "v": 1},
    {"m": [{"o": "holofc.daemon.supervisor:Supervisor", "id": 0, "s": None}, "__init__"]},
    {"nd": ["|O8", [1], "AAAAAAAAAAA="], "id": 0},
    {"nd": ["<f8", [1, 1], "AAAAAAAAAAA="], "ax": [0, 0], "id": 0},   # not a permutation
    {"nd": ["<f8", [1, 1], "AAAAAAAAAAA="], "ax": [1, True], "id": 0},
    {"nd": ["<f8", [1], "AAAAAAAAAAA="], "ax": [1, 0], "id": 0},      # axes of another ndim
    {"f": 1.0, "ax": [1, 0]},                                         # axes of no array
])
def test_crafted_state_is_refused_and_runs_nothing(body):
    with pytest.raises(corestate.StateError):
        corestate.loads(_doc(body))


class _Evil:
    def __init__(self, path):
        self.path = path

    def __reduce__(self):
        return (os.system, (f"touch {self.path}",))


def test_crafted_log_runs_nothing(tmp_path, flight_log):
    """A log whose core_state is a pickle that would create a file (as a crafted log
    did, issue 24) is refused, and the file is never made; so is one whose state names
    a function instead of a holofc class."""
    marker = tmp_path / "pwned"
    for media, data in ((("application/x-python-pickle"), pickle.dumps(_Evil(marker))),
                        (corelog.SNAPSHOT_MEDIA_TYPE,
                         _doc({"o": "os:system", "id": 0, "s": ["touch " + str(marker)]}))):
        path = str(tmp_path / "crafted.mcap")
        fl = FlightLog(path, ["a"], channels=[(corelog.TOPIC, corelog.SCHEMA_NAME,
                                               corelog.SCHEMA)], clock="virtual")
        fl.attach(corelog.SNAPSHOT_NAME, media, data, 1)
        from holofc.core.inout import CoreInput
        fl.write(fl.channel_ids[corelog.TOPIC], 1, corelog.encode(1, 1, 0, CoreInput(), b""))
        fl.close()
        with pytest.raises(ReplayError):
            replay(load_log(path))
        rc, obj = _replay_cli(path)
        assert rc == 2 and "holofc replay:" in obj["stderr"]
        assert not marker.exists()


def _chunk_after(data: bytes, at: int) -> int:
    """Offset of the first Chunk record (opcode 6) at or after byte `at`."""
    import struct

    pos = 8
    while pos < len(data):
        op, ln = struct.unpack_from("<BQ", data, pos)
        if op == 6 and pos >= at:
            return pos
        pos += 9 + ln
    raise AssertionError("no chunk")


@pytest.mark.parametrize("where", ["middle byte", "inside a chunk"])
def test_flipped_byte_mid_file_is_reported(tmp_path, flight_log, where):
    bad = tmp_path / "flipped.mcap"
    data = bytearray(open(flight_log, "rb").read())
    k = len(data) // 2
    if where == "inside a chunk":
        k = _chunk_after(data, k) + 200       # in its compressed records
    data[k] ^= 0x10
    bad.write_bytes(data)
    scan = scan_flightlog(str(bad))
    assert scan.damaged and not scan.truncated
    rc, obj = _replay_cli(str(bad))
    assert rc == 1, obj
    assert obj["damaged"] and not obj["complete"] and not obj["truncated"]
    assert obj["damage"]
    if where == "inside a chunk":   # the ticks after the damage are not replayed ...
        assert obj["ticks"] < obj["ticks_in_log"]
    # ... and in no case is it read as an identical flight that is merely shorter
    assert not (obj["identical"] and obj["complete"])


def test_log_cut_in_half_is_read_up_to_the_cut_and_says_so(tmp_path, flight_log):
    cut = tmp_path / "cut.mcap"
    data = open(flight_log, "rb").read()
    cut.write_bytes(data[:len(data) // 2])
    rc, obj = _replay_cli(str(cut))
    assert rc == 1, obj
    assert obj["truncated"] and not obj["complete"]
    assert obj["identical"]                       # what is there replays as flown
    full = load_log(flight_log)
    assert 0 < obj["ticks"] < full.ticks_in_log


def test_derived_channels_and_timing_are_compared(tmp_path, flight_log):
    fl = load_log(flight_log)
    # one /tf message changed: the replayed rows give the logged one, not this
    key = next(k for k in sorted(fl.scene, key=lambda k: k[1]) if k[0] == "/tf")
    fl.scene[key] = fl.scene[key][:-1] + bytes([fl.scene[key][-1] ^ 1])
    r = replay(fl)
    assert not r.identical and r.first_difference["field"] == "/tf"
    # a row's log_time shifted
    fl = load_log(flight_log)
    t = sorted(fl.rows)[100]
    row, lt = fl.rows[t]
    fl.rows[t] = (row, lt + 1)
    r = replay(fl)
    assert not r.identical and r.first_difference["field"] == "log_time"
    # the period error column
    fl = load_log(flight_log)
    t = sorted(fl.rows)[200]
    row, lt = fl.rows[t]
    row = np.array(row)
    row[fl.columns.index("period_error_us")] += 0.5
    fl.rows[t] = (row, lt)
    r = replay(fl)
    assert not r.identical and r.first_difference["field"] == "period_error_us"


def test_missing_file_exit_code(tmp_path):
    rc, obj = _replay_cli(str(tmp_path / "none.mcap"))
    assert rc == 2 and "cannot read" in obj["stderr"]


def test_copy_of_log_is_unchanged_by_replay(tmp_path, flight_log):
    cp = tmp_path / "copy.mcap"
    shutil.copy(flight_log, cp)
    before = cp.read_bytes()
    replay(load_log(str(cp)))
    assert cp.read_bytes() == before


# -- ROS 2 tools ----------------------------------------------------------------------------
def anyreader_counts(path: str) -> dict:
    """Messages per topic as rosbags' AnyReader reads (and deserialises) them: what
    refused the logs while their header's profile was empty ("Profile is not ros2")."""
    import collections
    from pathlib import Path

    rosbags_hl = pytest.importorskip("rosbags.highlevel")
    from rosbags.typesys import Stores, get_typestore

    counts: collections.Counter = collections.Counter()
    with rosbags_hl.AnyReader([Path(path)],
                              default_typestore=get_typestore(Stores.ROS2_JAZZY)) as r:
        for conn, _t, raw in r.messages():
            r.deserialize(raw, conn.msgtype)
            counts[conn.topic] += 1
    return dict(counts)


def test_anyreader_opens_a_lockstep_log(flight_log):
    from holofc.flightlog import read_flightlog

    c = anyreader_counts(flight_log)
    assert c["/holofc/tick"] == len(read_flightlog(flight_log))
    assert c["/holofc/core_io"] == load_log(flight_log).ticks_in_log
    assert {"/tf", "/holofc/pose", "/holofc/reference_pose"} <= set(c)


def test_anyreader_opens_a_campaign_flights_log(tmp_path):
    from holofc.sim.campaign.campaign import fly

    path = str(tmp_path / "campaign.mcap")
    r = fly(3, 0, log_path=path)
    assert os.path.exists(path), r
    assert anyreader_counts(path)["/holofc/tick"] > 1000
    rep = replay(load_log(path))
    assert rep.identical and rep.complete, rep.as_dict()


def test_software_metadata(flight_log):
    from mcap.reader import make_reader

    from holofc.version import commit

    with open(flight_log, "rb") as f:
        reader = make_reader(f)
        assert reader.get_header().profile == "ros2"
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    sw = meta[corelog.SOFTWARE_METADATA_NAME]
    assert sw["commit"] == commit() and sw["commit"] in sw["version"]
    assert "[gains]" in sw["params_toml"]
    assert set(sw) == {"version", "commit", "config_path", "config_toml", "params_toml"}


def test_state_that_is_not_declared_is_refused_on_encoding_with_its_path():
    from holofc.daemon.supervisor import Supervisor

    sup = Supervisor.__new__(Supervisor)
    object.__setattr__(sup, "events", [open])  # a builtin function: not state
    with pytest.raises(corestate.StateError, match=r"\$\.Supervisor\['events'\]\[0\]"):
        corestate.dumps(sup)


def test_rosbags_convert_takes_the_log(tmp_path, flight_log):
    """rosbags-convert (a ROS 2 tool) turns the log into a rosbag2 SQLite bag whose every
    message AnyReader reads back (it refused the log while the profile was empty)."""
    exe = os.path.join(os.path.dirname(sys.executable), "rosbags-convert")
    if not os.path.exists(exe):
        pytest.skip("rosbags-convert not installed (the test extras)")
    out = tmp_path / "bag"
    p = subprocess.run([exe, "--src", flight_log, "--dst", str(out), "--dst-storage",
                        "sqlite3"], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    assert anyreader_counts(str(out)) == anyreader_counts(flight_log)
