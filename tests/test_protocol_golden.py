"""Golden vectors: the committed file matches the codec, and its generator reproduces it."""

import json
import random
import subprocess
import sys
from pathlib import Path

import pytest

from holofc.protocol.crc import crc16
from holofc.protocol.framing import FrameDecoder, encode_frame
from holofc.protocol.messages import MESSAGE_TABLE

REPO = Path(__file__).resolve().parents[1]
GOLDEN = REPO / "tests" / "golden" / "protocol_vectors.json"
DOC = json.loads(GOLDEN.read_text())
EXPECT_KEYS = ["ok", "crc_errors", "resyncs", "lost", "duplicates", "oversize", "bad_length",
               "version_mismatch", "unknown_type"]
REQUIRED_STREAMS = [
    "garbage_before_frame", "crc_corrupted_between_good", "truncated_frame_then_good",
    "corrupted_len_short", "oversize_len", "wrong_version_1", "unknown_type",
    "seq_wrap_254_255_0_1", "gap_lost_2", "duplicate", "host_restart_disarm_same_seq",
    "stop_same_seq_twice", "cut_by_last_byte_a5_then_stop", "cut_by_crc_a55a_then_stop",
]


def test_format():
    assert DOC["version"] == 1
    assert set(DOC) == {"version", "crc16", "frames", "streams"}
    for v in DOC["crc16"]:
        assert set(v) == {"data_hex", "crc"}
    for f in DOC["frames"]:
        assert set(f) == {"name", "type", "seq", "fields", "payload_hex", "frame_hex"}
    for s in DOC["streams"]:
        assert set(s) == {"name", "bytes_hex", "expect"}
        assert set(s["expect"]) == {"frames", *EXPECT_KEYS}
    names = {s["name"] for s in DOC["streams"]}
    assert set(REQUIRED_STREAMS) <= names
    assert {f["type"] for f in DOC["frames"]} == set(MESSAGE_TABLE)


def test_crc_vectors():
    datas = [bytes.fromhex(v["data_hex"]) for v in DOC["crc16"]]
    assert b"" in datas and b"123456789" in datas
    for v in DOC["crc16"]:
        assert crc16(bytes.fromhex(v["data_hex"])) == v["crc"]
    assert {bytes.fromhex(v["data_hex"]): v["crc"] for v in DOC["crc16"]}[b"123456789"] == 0x29B1


@pytest.mark.parametrize("frame", DOC["frames"], ids=[f["name"] for f in DOC["frames"]])
def test_frame_encode_and_decode(frame):
    cls = MESSAGE_TABLE[frame["type"]].cls
    msg = cls.from_fields(frame["fields"])
    assert msg.encode_payload().hex() == frame["payload_hex"]
    assert encode_frame(msg, frame["seq"]).hex() == frame["frame_hex"]
    dec = FrameDecoder()
    out = dec.feed(bytes.fromhex(frame["frame_hex"]))
    assert len(out) == 1
    assert (out[0].type, out[0].seq, out[0].msg.fields()) == \
        (frame["type"], frame["seq"], frame["fields"])
    assert dec.counters.ok == 1 and dec.pending == 0


def _decode(data: bytes, chunks: list[int]) -> tuple[list, dict]:
    dec = FrameDecoder()
    out, k = [], 0
    for size in chunks:
        out += dec.feed(data[k:k + size])
        k += size
    out += dec.feed(data[k:])
    return out, dec.counters.as_dict()


@pytest.mark.parametrize("stream", DOC["streams"], ids=[s["name"] for s in DOC["streams"]])
def test_stream(stream):
    data = bytes.fromhex(stream["bytes_hex"])
    want = [DOC["frames"][i] for i in stream["expect"]["frames"]]
    rng = random.Random(stream["name"])
    for chunks in ([], [1] * len(data), [rng.randint(1, 30) for _ in range(len(data))]):
        out, counters = _decode(data, chunks)
        assert [(f.type, f.seq, f.msg.fields()) for f in out] == \
            [(w["type"], w["seq"], w["fields"]) for w in want]
        assert {k: counters[k] for k in EXPECT_KEYS} == \
            {k: stream["expect"][k] for k in EXPECT_KEYS}


def test_generator_reproduces_committed_file(tmp_path):
    out = tmp_path / "vectors.json"
    subprocess.run([sys.executable, str(REPO / "tools" / "gen_golden_vectors.py"), "--out",
                    str(out)], check=True, capture_output=True, cwd=tmp_path)
    assert out.read_bytes() == GOLDEN.read_bytes()
