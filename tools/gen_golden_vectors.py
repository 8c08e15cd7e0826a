"""Write tests/golden/protocol_vectors.json, the vectors that pin the Python and C codecs.

Deterministic: a fixed-seed splitmix64 generator (same numbers on every Python
version, unlike ``random``), fixed frame lists and hand-written expectations.
Each stream's expected counters are stated here from how the stream is built,
and checked against the Python decoder (fed whole and byte by byte) before the
file is written, so the file never disagrees with the Python codec.

Usage: python tools/gen_golden_vectors.py [--out PATH]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from holofc.protocol.crc import crc16  # noqa: E402
from holofc.protocol.framing import SYNC0, SYNC1, VERSION, FrameDecoder, encode_frame  # noqa: E402
from holofc.protocol.messages import (  # noqa: E402
    Arm,
    Disarm,
    ImuData,
    ImuStatus,
    Message,
    SpinCmd,
    Stop,
    TiltCmd,
    UcStatus,
)

DEFAULT_OUT = REPO / "tests" / "golden" / "protocol_vectors.json"
EXPECT_KEYS = (
    "ok", "crc_errors", "resyncs", "lost", "duplicates", "oversize", "bad_length",
    "version_mismatch", "unknown_type",
)


class SplitMix64:
    """Tiny PRNG whose output is fixed by its definition (easy to port to C if needed)."""

    def __init__(self, seed: int) -> None:
        self.state = seed & 0xFFFF_FFFF_FFFF_FFFF

    def next64(self) -> int:
        self.state = (self.state + 0x9E37_79B9_7F4A_7C15) & 0xFFFF_FFFF_FFFF_FFFF
        z = self.state
        z = ((z ^ (z >> 30)) * 0xBF58_476D_1CE4_E5B9) & 0xFFFF_FFFF_FFFF_FFFF
        z = ((z ^ (z >> 27)) * 0x94D0_49BB_1331_11EB) & 0xFFFF_FFFF_FFFF_FFFF
        return z ^ (z >> 31)

    def below(self, n: int) -> int:
        """Integer in 0..n-1 (modulo bias is irrelevant here)."""
        return self.next64() % n

    def bytes(self, n: int, avoid_sync0: bool = False) -> bytes:
        out = bytearray()
        while len(out) < n:
            b = self.below(256)
            if avoid_sync0 and b == SYNC0:
                continue
            out.append(b)
        return bytes(out)


def raw_frame(version: int, msg_type: int, seq: int, length: int, payload: bytes,
              good_crc: bool = True) -> bytes:
    """A frame with arbitrary header values (for the broken frames of the streams)."""
    body = bytes((version, msg_type, seq, length)) + payload
    crc = crc16(body)
    if not good_crc:
        crc ^= 0x0001
    return b"\xa5\x5a" + body + bytes((crc >> 8, crc & 0xFF))


class Golden:
    def __init__(self) -> None:
        self.frames: list[dict] = []
        self._index: dict[tuple[int, int, bytes], int] = {}
        self.streams: list[dict] = []

    def frame(self, name: str, msg: Message, seq: int) -> int:
        """Add a frame (once) and return its index; the bytes are made by the codec."""
        payload = msg.encode_payload()
        key = (msg.TYPE, seq, payload)
        if key in self._index:
            return self._index[key]
        self._index[key] = len(self.frames)
        self.frames.append({
            "name": name, "type": msg.TYPE, "seq": seq, "fields": msg.fields(),
            "payload_hex": payload.hex(), "frame_hex": encode_frame(msg, seq).hex(),
        })
        return self._index[key]

    def frame_bytes(self, idx: int) -> bytes:
        return bytes.fromhex(self.frames[idx]["frame_hex"])

    def stream(self, name: str, parts: list[int | bytes], accepted: list[int],
               **counts: int) -> None:
        """Stream of ``parts`` (frame indices or raw bytes); ``accepted`` frames come out."""
        unknown = set(counts) - set(EXPECT_KEYS)
        if unknown:
            raise ValueError(f"{name}: unknown counters {unknown}")
        data = b"".join(self.frame_bytes(p) if isinstance(p, int) else p for p in parts)
        expect: dict = {"frames": accepted}
        expect.update({k: counts.get(k, 0) for k in EXPECT_KEYS})
        self._check(name, data, expect)
        self.streams.append({"name": name, "bytes_hex": data.hex(), "expect": expect})

    def _check(self, name: str, data: bytes, expect: dict) -> None:
        for chunk in (len(data) or 1, 1):
            dec = FrameDecoder()
            got = []
            for k in range(0, len(data), chunk):
                got += dec.feed(data[k:k + chunk])
            got_idx = [self._index[(f.type, f.seq, f.msg.encode_payload())] for f in got]
            counters = dec.counters.as_dict()
            got_expect = {"frames": got_idx, **{k: counters[k] for k in EXPECT_KEYS}}
            if got_expect != expect:
                raise SystemExit(f"stream {name!r} (chunk {chunk}): expected {expect}, "
                                 f"decoder gave {got_expect}")


def _with_crc_tail(n: int, make) -> Message:
    """The first SPIN_CMD-like message (codes counted up) whose frame at SEQ 20 ends in
    SYNC0 (n = 1) or SYNC0 SYNC1 (n = 2): the truncation cases of decoder rule 6."""
    tail = bytes((SYNC0,)) if n == 1 else bytes((SYNC0, SYNC1))
    for k in range(1 << 24):
        msg = make([k & 0xFF, (k >> 8) & 0xFF, k >> 16, 0])
        if encode_frame(msg, 20).endswith(tail):
            return msg
    raise SystemExit("no frame with that CRC tail")


def imu(rng: SplitMix64) -> ImuData:
    return ImuData([rng.below(1024) for _ in range(4)], [rng.below(256) for _ in range(4)],
                   [rng.below(1024) for _ in range(3)])


def build() -> dict:
    V = VERSION  # noqa: N806 (the protocol's VERSION byte in the raw frames below)
    rng = SplitMix64(0x401C0F7E)
    g = Golden()

    crc_data = [b"", b"123456789", b"\x00", b"\xff", b"A", bytes(range(256)),
                b"\x01\x01\x00\x0d", b"\x00" * 32, b"\xff" * 32]
    crc_data += [rng.bytes(1 + rng.below(40)) for _ in range(8)]
    crc16_vectors = [{"data_hex": d.hex(), "crc": crc16(d)} for d in crc_data]

    # Every message type: all zeros, all max codes, mixed.
    g.frame("imu_data_zeros", ImuData([0] * 4, [0] * 4, [0] * 3), 0)
    g.frame("imu_data_max", ImuData([1023] * 4, [255] * 4, [1023] * 3), 255)
    g.frame("imu_data_mixed", ImuData([0, 1023, 511, 512], [255, 0, 1, 128],
                                      [512, 1, 1022]), 0x5A)
    g.frame("imu_data_alternating", ImuData([0x2AA, 0x155, 0x2AA, 0x155], [0xAA, 0x55, 0xAA, 0x55],
                                            [0x155, 0x2AA, 0x155]), 0xA5)
    for k in range(4):
        g.frame(f"imu_data_random_{k}", imu(rng), rng.below(256))
    g.frame("imu_status_zeros", ImuStatus(0, 0, 0, 0, 0, 0), 0)
    g.frame("imu_status_max", ImuStatus(255, 255, 0xFFFF_FFFF, 0xFFFF, 0xFFFF, 0xFFFF), 255)
    g.frame("imu_status_mixed", ImuStatus(0x09, 3, 123_456_789, 17, 2, 40_000), 77)
    g.frame("spin_cmd_zeros", SpinCmd([0] * 4), 0)
    g.frame("spin_cmd_max", SpinCmd([255] * 4), 255)
    g.frame("spin_cmd_mixed", SpinCmd([0, 255, 100, 1]), 3)
    g.frame("spin_cmd_sync_in_payload", SpinCmd([0xA5, 0x5A, 0, 0]), 9)
    g.frame("tilt_cmd_zeros", TiltCmd([0] * 4), 0)
    g.frame("tilt_cmd_max", TiltCmd([1023] * 4), 255)
    g.frame("tilt_cmd_mixed", TiltCmd([0, 1023, 511, 512]), 128)
    g.frame("arm", Arm(), 1)
    g.frame("disarm", Disarm(), 2)
    g.frame("stop", Stop(), 254)
    g.frame("uc_status_zeros", UcStatus(0, 0, 0, 0, 0, 0, 0), 0)
    g.frame("uc_status_max", UcStatus(4, 255, 255, 255, 0xFFFF, 0xFFFF, 0xFFFF, 0xFFFF, 0xFFFF,
                                      1, 255), 255)
    g.frame("uc_status_mixed", UcStatus(1, 0x02, 4, 200, 51_234, 3, 1), 31)
    g.frame("uc_status_rc_kill", UcStatus(4, 0x01, 2, 17, 1234, 0, 0, 5, 15_234, 1, 3), 32)

    def imu_seq(seq: int) -> int:
        return g.frame(f"imu_data_seq_{seq}", imu(rng), seq)

    g.stream("empty", [], [])
    g.stream("single_frame", [0], [0], ok=1)

    # One sender per link, consecutive SEQ.
    imu_link = [g.frame("imu_link_data_seq_40", imu(rng), 40),
                g.frame("imu_link_status_seq_41", ImuStatus(0x01, 1, 1000, 0, 0, 250), 41),
                g.frame("imu_link_data_seq_42", imu(rng), 42)]
    g.stream("imu_link_mixed_types", imu_link, imu_link, ok=3)
    up = [g.frame("uplink_spin_seq_0", SpinCmd([10, 20, 30, 40]), 0),
          g.frame("uplink_tilt_seq_1", TiltCmd([500, 510, 520, 530]), 1),
          g.frame("uplink_arm_seq_2", Arm(), 2),
          g.frame("uplink_disarm_seq_3", Disarm(), 3),
          g.frame("uplink_stop_seq_4", Stop(), 4)]
    g.stream("uc_downlink_all_types", up, up, ok=5)
    g.stream("sync_in_payload_good", [g._index[(0x10, 9, bytes([0xA5, 0x5A, 0, 0]))]],
             [g._index[(0x10, 9, bytes([0xA5, 0x5A, 0, 0]))]], ok=1)

    # Garbage.
    f = imu_seq(100)
    g.stream("garbage_before_frame", [rng.bytes(9, avoid_sync0=True), f], [f], ok=1, resyncs=1)
    g.stream("garbage_with_sync0_before_frame", [b"\x00\xa5\x13\xa5\xa5\x00\x5a\x5a\xa5", f], [f],
             ok=1, resyncs=1)
    g.stream("run_of_sync0_before_frame", [b"\xa5" * 5, f], [f], ok=1, resyncs=1)
    f0, f1 = imu_seq(101), imu_seq(102)
    g.stream("garbage_between_frames", [f, rng.bytes(13, avoid_sync0=True), f0, f1],
             [f, f0, f1], ok=3, resyncs=1)
    g.stream("lone_sync_pair_before_frame", [b"\xa5\x5a", f], [f], ok=1, resyncs=1,
             version_mismatch=1)

    # Corrupted CRC / payload between good frames: the bad one is lost.
    a, b_, c = imu_seq(0), imu_seq(1), imu_seq(2)
    bad = bytearray(g.frame_bytes(b_))
    bad[-1] ^= 0x01
    g.stream("crc_corrupted_between_good", [a, bytes(bad), c], [a, c], ok=2, crc_errors=1,
             resyncs=1, lost=1)
    bad = bytearray(g.frame_bytes(b_))
    bad[10] ^= 0x10
    g.stream("payload_bit_flip_between_good", [a, bytes(bad), c], [a, c], ok=2, crc_errors=1,
             resyncs=1, lost=1)
    bad = bytearray(g.frame_bytes(b_))
    bad[4] ^= 0x80  # SEQ flipped: caught by the CRC too
    g.stream("seq_bit_flip_between_good", [a, bytes(bad), c], [a, c], ok=2, crc_errors=1,
             resyncs=1, lost=1)

    # Truncated frames followed by a good one.
    a, b_, c = imu_seq(3), imu_seq(4), imu_seq(5)
    g.stream("truncated_frame_then_good", [a, g.frame_bytes(b_)[:11], c], [a, c], ok=2,
             crc_errors=1, resyncs=1, lost=1)
    # "A5 5A 01 01" + next frame's "A5 5A": SEQ = A5, LEN = 5A = 90 -> oversize.
    g.stream("truncated_header_then_good", [a, g.frame_bytes(b_)[:4], c], [a, c], ok=2,
             oversize=1, resyncs=1, lost=1)
    sp = g.frame("spin_cmd_seq_6", SpinCmd([1, 2, 3, 4]), 6)
    g.stream("truncated_short_frame_then_good", [g.frame_bytes(sp)[:9], c], [c], ok=1,
             crc_errors=1, resyncs=1)

    # Corrupted LEN (header rejected at once, the frame behind is not swallowed).
    a, c = imu_seq(10), imu_seq(12)
    payload = bytes.fromhex(g.frames[imu_seq(11)]["payload_hex"])
    g.stream("corrupted_len_short", [a, raw_frame(V, 0x01, 11, 12, payload[:12]), c], [a, c],
             ok=2, bad_length=1, resyncs=1, lost=1)
    g.stream("corrupted_len_long", [a, raw_frame(V, 0x01, 11, 14, payload + b"\x00"), c], [a, c],
             ok=2, bad_length=1, resyncs=1, lost=1)
    g.stream("corrupted_len_zero", [a, raw_frame(V, 0x01, 11, 0, b""), c], [a, c],
             ok=2, bad_length=1, resyncs=1, lost=1)
    g.stream("oversize_len", [a, raw_frame(V, 0x01, 11, 200, payload), c], [a, c],
             ok=2, oversize=1, resyncs=1, lost=1)
    g.stream("oversize_len_33", [a, raw_frame(V, 0x7E, 11, 33, bytes(33)), c], [a, c],
             ok=2, oversize=1, resyncs=1, lost=1)

    # Version refusal (even with a good CRC); 1 is the protocol before UC_STATUS.i2c_errors,
    # 2 the one before UC_STATUS.vbat_mv / rc_kill / kills.
    g.stream("wrong_version_1", [a, raw_frame(1, 0x01, 11, 13, payload), c], [a, c],
             ok=2, version_mismatch=1, resyncs=1, lost=1)
    g.stream("wrong_version_2", [a, raw_frame(2, 0x01, 11, 13, payload), c], [a, c],
             ok=2, version_mismatch=1, resyncs=1, lost=1)
    g.stream("wrong_version_4", [a, raw_frame(4, 0x01, 11, 13, payload), c], [a, c],
             ok=2, version_mismatch=1, resyncs=1, lost=1)
    g.stream("wrong_version_0", [a, raw_frame(0, 0x01, 11, 13, payload), c], [a, c],
             ok=2, version_mismatch=1, resyncs=1, lost=1)

    # Unknown TYPE: refused at its header whatever its CRC (rule 2: waiting for its LEN + 8
    # bytes held back the frames behind it, a STOP included, issue 24); its SEQ is not
    # seen, so the next frame counts one lost.
    g.stream("unknown_type", [a, raw_frame(V, 0x7F, 11, 3, b"\x01\x02\x03"), c], [a, c],
             ok=2, unknown_type=1, resyncs=1, lost=1)
    g.stream("unknown_type_max_len", [a, raw_frame(V, 0x55, 11, 32, rng.bytes(32)), c], [a, c],
             ok=2, unknown_type=1, resyncs=1, lost=1)
    g.stream("unknown_type_bad_crc", [a, raw_frame(V, 0x7F, 11, 3, b"\x01\x02\x03", False), c],
             [a, c], ok=2, unknown_type=1, resyncs=1, lost=1)

    # Good CRC, payload does not decode (bad_payload): dropped, SEQ counts as received.
    g.stream("imu_data_padding_bits_set",
             [a, raw_frame(V, 0x01, 11, 13, payload[:12] + bytes([payload[12] | 0xC0])), c],
             [a, c], ok=2)
    g.stream("arm_bad_magic", [a, raw_frame(V, 0x20, 11, 2, b"AX"), c], [a, c], ok=2)
    g.stream("uc_status_state_out_of_range",
             [a, raw_frame(V, 0x30, 11, 16, bytes([5]) + bytes(15)), c], [a, c], ok=2)
    g.stream("uc_status_rc_kill_out_of_range",
             [a, raw_frame(V, 0x30, 11, 16, bytes(14) + bytes([2, 0])), c], [a, c], ok=2)
    g.stream("uc_status_old_len_12",
             [a, raw_frame(V, 0x30, 11, 12, bytes(12)), c], [a, c],
             ok=2, bad_length=1, resyncs=1, lost=1)
    i2c = g.frame("uc_status_i2c_errors_seq_11", UcStatus(1, 0, 2, 9, 100, 0, 0, 0x0102), 11)
    g.stream("uc_status_i2c_errors", [a, i2c, c], [a, i2c, c], ok=3)

    # A false sync inside the payload of a corrupted frame: after the CRC error the
    # hunt stops at the false "A5 5A 00 00", refuses VERSION 0 and hunts on.
    spf = g._index[(0x10, 9, bytes([0xA5, 0x5A, 0, 0]))]
    bad = bytearray(g.frame_bytes(spf))
    bad[-1] ^= 0x01
    g.stream("false_sync_in_corrupted_payload", [bytes(bad), spf], [spf], ok=1, crc_errors=1,
             version_mismatch=1, resyncs=2)

    # Sequence accounting.
    w = [imu_seq(s) for s in (254, 255, 0, 1)]
    g.stream("seq_wrap_254_255_0_1", w, w, ok=4)
    gap = [imu_seq(s) for s in (10, 11, 14)]
    g.stream("gap_lost_2", gap, gap, ok=3, lost=2)
    gw = [imu_seq(253), imu_seq(2)]
    g.stream("gap_across_wrap_lost_4", gw, gw, ok=2, lost=4)
    d = [imu_seq(s) for s in (20, 21, 22)]
    g.stream("duplicate", [d[0], d[1], d[1], d[2]], d, ok=3, duplicates=1)
    dw = [imu_seq(255), imu_seq(0)]
    g.stream("duplicate_across_wrap", [dw[0], dw[0], dw[1]], dw, ok=2, duplicates=1)
    dg = [imu_seq(254), imu_seq(1)]
    g.stream("duplicate_then_gap_across_wrap", [dg[0], dg[0], dg[1]], dg, ok=2, duplicates=1,
             lost=2)
    run = [imu_seq(s & 0xFF) for s in range(250, 262)]
    g.stream("run_across_wrap", run, run, ok=len(run))

    # DISARM and STOP are never duplicates (rule 4): a restarted host starts at SEQ 0
    # again and opens with one of them, so its first frame cannot be dropped.
    sp0 = g.frame("spin_cmd_seq_0_before_restart", SpinCmd([40, 41, 42, 43]), 0)
    dis0, arm1 = g.frame("disarm_seq_0", Disarm(), 0), g.frame("arm_seq_1", Arm(), 1)
    g.stream("host_restart_disarm_same_seq", [sp0, dis0, arm1], [sp0, dis0, arm1], ok=3)
    st7 = g.frame("stop_seq_7", Stop(), 7)
    g.stream("stop_same_seq_twice", [st7, st7], [st7, st7], ok=2)
    sp7 = g.frame("spin_cmd_seq_7", SpinCmd([7, 7, 7, 7]), 7)
    g.stream("spin_after_stop_same_seq_dropped", [st7, sp7], [st7], ok=1, duplicates=1)

    # A frame cut short by exactly its last byte (or its last two), when they were SYNC0
    # (SYNC0 SYNC1): the next frame's sync completes it, its CRC passes, and the same
    # bytes start the next frame too (rule 6). The frame behind must not be lost.
    cut1 = g.frame("spin_cmd_crc_ends_a5", _with_crc_tail(1, lambda v: SpinCmd(v)), 20)
    cut2 = g.frame("spin_cmd_crc_a55a", _with_crc_tail(2, lambda v: SpinCmd(v)), 20)
    stop21 = g.frame("stop_seq_21", Stop(), 21)
    sp22 = g.frame("spin_cmd_seq_22", SpinCmd([9, 8, 7, 6]), 22)
    g.stream("cut_by_last_byte_a5_then_stop", [g.frame_bytes(cut1)[:-1], stop21],
             [cut1, stop21], ok=2)
    g.stream("cut_by_crc_a55a_then_stop", [g.frame_bytes(cut2)[:-2], stop21, sp22],
             [cut2, stop21, sp22], ok=3)
    g.stream("ends_a5_then_frame", [cut1, stop21], [cut1, stop21], ok=2)
    g.stream("ends_a55a_then_frame", [cut2, stop21], [cut2, stop21], ok=2)
    g.stream("ends_a5_then_garbage_then_frame", [cut1, b"\x5a\x07\x07", stop21],
             [cut1, stop21], ok=2, resyncs=1)

    # A junk header (unknown TYPE, or LEN over 32) with the STOP right behind it and nothing
    # after: the STOP decodes at once, not once LEN + 8 bytes have come (issue 24).
    stop12 = g.frame("stop_seq_12", Stop(), 12)
    g.stream("stop_behind_unknown_type_header",
             [bytes((SYNC0, SYNC1, V, 0x7F, 0x0B, 0x20)), stop12],
             [stop12], ok=1, unknown_type=1, resyncs=1)
    g.stream("stop_behind_oversize_header",
             [bytes((SYNC0, SYNC1, V, 0x7F, 0x0B, 0x21)), stop12],
             [stop12], ok=1, oversize=1, resyncs=1)

    return {"version": 1, "crc16": crc16_vectors, "frames": g.frames, "streams": g.streams}


def render(doc: dict) -> str:
    return json.dumps(doc, indent=1) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=DEFAULT_OUT, help="output JSON path")
    args = parser.parse_args(argv)
    text = render(build())
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text, encoding="ascii")
    print(f"wrote {args.out} ({len(text)} bytes)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
