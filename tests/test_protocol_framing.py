"""Frame decoder: fuzzing, corruption, resync, sequence accounting, chunking invariance."""

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from holofc.protocol.framing import (
    MAX_FRAME_LEN,
    SYNC0,
    Encoder,
    Frame,
    FrameDecoder,
    Link,
    encode_frame,
)
from holofc.protocol.messages import (
    Arm,
    Disarm,
    ImuData,
    ImuStatus,
    SpinCmd,
    Stop,
    TiltCmd,
    UcStatus,
)

FUZZ = settings(max_examples=150, derandomize=True, deadline=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])

codes10 = st.lists(st.integers(0, 1023), min_size=4, max_size=4)
codes8 = st.lists(st.integers(0, 255), min_size=4, max_size=4)
messages = st.one_of(
    st.builds(ImuData, codes10, codes8, st.lists(st.integers(0, 1023), min_size=3, max_size=3)),
    st.builds(ImuStatus, st.integers(0, 255), st.integers(0, 255), st.integers(0, 2**32 - 1),
              st.integers(0, 65535), st.integers(0, 65535), st.integers(0, 65535)),
    st.builds(SpinCmd, codes8),
    st.builds(TiltCmd, codes10),
    st.just(Arm()), st.just(Disarm()), st.just(Stop()),
    st.builds(UcStatus, st.integers(0, 4), st.integers(0, 255), st.integers(0, 255),
              st.integers(0, 255), st.integers(0, 65535), st.integers(0, 65535),
              st.integers(0, 65535), st.integers(0, 65535), st.integers(0, 65535),
              st.integers(0, 1), st.integers(0, 255)),
)


def decode_all(data: bytes, chunks=None) -> tuple[list[Frame], FrameDecoder]:
    dec = FrameDecoder()
    out: list[Frame] = []
    if chunks is None:
        out += dec.feed(data)
    else:
        k = 0
        for size in chunks:
            out += dec.feed(data[k:k + size])
            k += size
        out += dec.feed(data[k:])
    return out, dec


def sent_stream(msgs, seq0):
    enc = Encoder(seq=seq0)
    frames, encoded = [], []
    for m in msgs:
        frames.append(Frame(m.TYPE, enc.next_seq, m))
        encoded.append(enc.encode(m))
    return frames, encoded


def assert_subsequence(got, sent):
    """Every decoded frame equals a sent one, in order; returns the matched indices."""
    idx, k = [], 0
    for f in got:
        while k < len(sent) and sent[k] != f:
            k += 1
        assert k < len(sent), f"decoded frame {f} was never sent (or out of order)"
        idx.append(k)
        k += 1
    return idx


# -- random input --------------------------------------------------------------------------

@FUZZ
@given(st.binary(max_size=600), st.lists(st.integers(1, 64), max_size=40))
def test_random_bytes_never_raise_and_accept_only_real_frames(data, chunks):
    got, dec = decode_all(data, chunks)
    c = dec.counters
    assert c.ok == len(got)
    assert dec.pending < MAX_FRAME_LEN
    for f in got:  # an accepted frame's exact bytes are in the input
        assert encode_frame(f.msg, f.seq) in data
    whole, dec_whole = decode_all(data)
    assert whole == got and dec_whole.counters == c  # chunking does not matter


@FUZZ
@given(st.lists(st.one_of(messages, st.binary(min_size=1, max_size=12)), max_size=25),
       st.lists(st.integers(1, 50), max_size=30))
def test_mixed_frames_and_garbage_chunking_invariant(parts, chunks):
    enc = Encoder()
    data = b"".join(p if isinstance(p, bytes) else enc.encode(p) for p in parts)
    got, dec = decode_all(data, chunks)
    got1, dec1 = decode_all(data, [1] * len(data))
    assert got == got1 and dec.counters == dec1.counters


def test_feed_accepts_buffer_types():
    frame = encode_frame(SpinCmd([1, 2, 3, 4]), 0)
    for kind in (bytes, bytearray, memoryview):
        got, _ = decode_all(b"")
        dec = FrameDecoder()
        assert len(dec.feed(kind(frame))) == 1


# -- garbage, resync ------------------------------------------------------------------------

@FUZZ
@given(st.lists(st.tuples(st.binary(max_size=40), st.lists(messages, min_size=1, max_size=4)),
                min_size=1, max_size=8),
       st.integers(0, 255), st.lists(st.integers(1, 30), max_size=30))
def test_resync_within_one_frame_after_garbage(bursts, seq0, chunks):
    """Arbitrary garbage, then frames: every frame after the garbage comes out, the first too."""
    enc = Encoder(seq=seq0)
    sent, data = [], b""
    for garbage, msgs in bursts:
        data += garbage
        for m in msgs:
            sent.append(Frame(m.TYPE, enc.next_seq, m))
            data += enc.encode(m)
    got, dec = decode_all(data, chunks)
    assert got == sent
    assert dec.counters.lost == 0 and dec.counters.duplicates == 0


@FUZZ
@given(st.lists(st.tuples(st.binary(max_size=30).map(lambda b: b.replace(b"\xa5", b"\x00")),
                          st.lists(messages, min_size=1, max_size=3)), min_size=1, max_size=8))
def test_garbage_without_sync0_is_counted_exactly(bursts):
    enc = Encoder()
    data, n_garbage, n_bursts, n_frames = b"", 0, 0, 0
    for garbage, msgs in bursts:
        data += garbage
        n_garbage += len(garbage)
        n_bursts += bool(garbage)
        for m in msgs:
            data += enc.encode(m)
            n_frames += 1
    got, dec = decode_all(data)
    assert len(got) == n_frames
    assert dec.counters.garbage_bytes == n_garbage
    assert dec.counters.resyncs == n_bursts


def test_trailing_sync0_is_kept_until_next_byte():
    frame = encode_frame(Disarm(), 7)
    dec = FrameDecoder()
    assert dec.feed(b"\x00\x00" + frame[:1]) == []
    assert dec.pending == 1 and dec.counters.garbage_bytes == 2
    assert len(dec.feed(frame[1:])) == 1
    assert dec.counters.resyncs == 1


def test_hunt_spanning_feeds_counts_one_resync():
    dec = FrameDecoder()
    dec.feed(b"\x01\x02")
    dec.feed(b"\x03\xa5")
    dec.feed(b"\x04")
    got = dec.feed(encode_frame(Stop(), 0))
    assert len(got) == 1
    assert dec.counters.resyncs == 1 and dec.counters.garbage_bytes == 5


# -- corruption -----------------------------------------------------------------------------

def flip_bits(data: bytes, ber: float, rng: np.random.Generator) -> tuple[bytes, np.ndarray]:
    bits = np.unpackbits(np.frombuffer(data, dtype=np.uint8))
    flips = rng.random(bits.size) < ber
    damaged = np.packbits(bits ^ flips).tobytes()
    return damaged, flips.reshape(-1, 8).any(axis=1)


def check_bit_errors(msgs, seq0, seed, chunks, ber=1e-3):
    """Nothing corrupted is accepted, every undamaged frame is, losses are exact.

    Returns (frames damaged, frames received) so callers can check the test bit.
    """
    sent, encoded = sent_stream(msgs, seq0)
    data = b"".join(encoded)
    damaged, byte_hit = flip_bits(data, ber, np.random.default_rng(seed))
    got, dec = decode_all(damaged, chunks)
    # A damaged header's LEN can make the decoder wait for more bytes than the stream
    # has left, holding back the undamaged frames at its end: the transport's idle flush
    # gives that candidate up (docs/protocol.md, "flush()").
    got += dec.flush()
    idx = assert_subsequence(got, sent)
    # Every frame whose bytes were all left alone is recovered.
    k, undamaged = 0, []
    for i, frame_bytes in enumerate(encoded):
        if not byte_hit[k:k + len(frame_bytes)].any():
            undamaged.append(i)
        k += len(frame_bytes)
    assert set(undamaged) <= set(idx)
    c = dec.counters
    assert c.ok == len(got) and c.duplicates == 0
    if idx:  # frames missing between the first and last received (< 256 of them)
        assert c.lost == (idx[-1] - idx[0] + 1) - len(idx)
    if len(idx) < len(sent):
        assert c.resyncs > 0 or dec.pending > 0
    # Byte accounting: accepted frames + discarded + buffered = everything fed.
    # (a flipped TYPE bit is an unknown_type header now, refused like a bad LEN: rule 2)
    assert c.bad_payload == 0
    assert sum(len(encoded[i]) for i in idx) + c.garbage_bytes + dec.pending == len(damaged)
    return len(sent) - len(undamaged), len(got)


@FUZZ
@given(st.lists(messages, min_size=20, max_size=150), st.integers(0, 255),
       st.integers(0, 2**32 - 1), st.lists(st.integers(1, 64), max_size=40))
def test_bit_errors_ber_1e3(msgs, seq0, seed, chunks):
    check_bit_errors(msgs, seq0, seed, chunks)


@pytest.mark.parametrize("ber", [1e-3, 1e-2])
def test_bit_errors_long_streams(ber):
    """Long mixed streams (several SEQ wraps): the damage is real and is all caught."""
    rng = np.random.default_rng(1234)
    kinds = [
        lambda: ImuData(rng.integers(0, 1024, 4), rng.integers(0, 256, 4),
                        rng.integers(0, 1024, 3)),
        lambda: ImuStatus(*rng.integers(0, 256, 2), int(rng.integers(0, 2**32)),
                          *rng.integers(0, 65536, 3)),
        lambda: SpinCmd(rng.integers(0, 256, 4)),
        lambda: TiltCmd(rng.integers(0, 1024, 4)),
        Arm, Disarm, Stop,
        lambda: UcStatus(int(rng.integers(0, 4)), *rng.integers(0, 256, 3),
                         *rng.integers(0, 65536, 3)),
    ]
    total_damaged = total_got = 0
    for seed in range(5):
        msgs = [kinds[int(k)]() for k in rng.integers(0, len(kinds), 1500)]
        chunks = [int(v) for v in rng.integers(1, 100, 600)]
        damaged, got = check_bit_errors(msgs, seed, seed, chunks, ber)
        total_damaged += damaged
        total_got += got
    # ~110 bits per frame on average: P(frame hit) = 1 - (1 - ber)**110, 10 % or 67 %.
    assert total_damaged > (300 if ber == 1e-3 else 4000)
    assert total_got >= 5 * 1500 - total_damaged


@FUZZ
@given(st.lists(st.tuples(messages, st.integers(0, 100)), min_size=1, max_size=20),
       st.integers(0, 255))
def test_truncated_frames(items, seq0):
    """Frames cut short (as by a sender reset) are never accepted; the next good one is.

    (A cut frame spliced with the next one passes the CRC with probability 2**-16 per
    splice; with the derandomized examples here none does.)
    """
    enc = Encoder(seq=seq0)
    data, good = b"", []
    for m, cut in items:
        f = enc.encode(m)
        if cut < len(f) - 1 and cut % 2:  # truncate about half of them
            data += f[:max(1, cut % (len(f) - 1))]
        else:
            data += f
            good.append(Frame(m.TYPE, f[4], m))
    got, dec = decode_all(data)
    # A truncated frame holds back what follows until LEN + 8 bytes have arrived:
    # at the end of the stream that is up to one frame; flush() gives it up.
    assert good[:len(got)] == got and len(got) >= len(good) - 1
    got += dec.flush()
    assert got == good
    assert dec.pending == 0
    # On a live link the frames that follow push it through without a flush.
    tail = [Stop()] * 5
    got, dec = decode_all(data + b"".join(enc.encode(m) for m in tail))
    assert got[:len(good)] == good and len(got) >= len(good) + 4


@pytest.mark.parametrize("cut_msg", [SpinCmd([1, 2, 3, 4]), TiltCmd([5, 6, 7, 8]), Arm(),
                                     Disarm(), Stop()])
@pytest.mark.parametrize("after", [Stop(), Disarm(), Arm(), SpinCmd([0] * 4)])
def test_uc_link_truncated_command_resolved_by_next_frame(cut_msg, after):
    """On the uC link one following frame always pushes a cut command through."""
    for seq in (0, 0x5A, 0xA5, 255):
        cut = encode_frame(cut_msg, seq)
        nxt = encode_frame(after, (seq + 1) & 0xFF)
        for k in range(1, len(cut)):
            got, _ = decode_all(cut[:k] + nxt)
            assert got == [Frame(after.TYPE, (seq + 1) & 0xFF, after)], (k, seq)


def _spin_ending_with(tail: bytes, seq: int) -> SpinCmd:
    for k in range(1 << 24):
        msg = SpinCmd([k & 0xFF, (k >> 8) & 0xFF, k >> 16, 0])
        if encode_frame(msg, seq).endswith(tail):
            return msg
    raise AssertionError("no such frame")


@pytest.mark.parametrize("tail", [b"\xa5", b"\xa5\x5a"], ids=["a5", "a55a"])
@pytest.mark.parametrize("after", [Stop(), Disarm(), SpinCmd([0] * 4)])
def test_cut_by_its_sync_valued_tail_keeps_the_frame_behind(tail, after):
    """Rule 6 (the regression of issue 10): a frame cut short by exactly its last byte,
    that byte 0xA5 (or by its CRC, A5 5A), is completed by the next frame's sync; the next
    frame must still come out. Before the fix the STOP behind such a cut was lost."""
    cut = _spin_ending_with(tail, 20)
    cut_bytes = encode_frame(cut, 20)
    nxt = encode_frame(after, 21)
    last = encode_frame(Stop(), 22)
    for whole in (False, True):  # whole: the same bytes, not cut: nothing changes
        data = (cut_bytes if whole else cut_bytes[:-len(tail)]) + nxt + last
        for chunks in (None, [1] * len(data), [len(cut_bytes) - 1, 3]):
            got, dec = decode_all(data, chunks)
            assert got == [Frame(0x10, 20, cut), Frame(after.TYPE, 21, after),
                           Frame(0x22, 22, Stop())]
            c = dec.counters
            assert (c.garbage_bytes, c.resyncs, c.crc_errors, c.lost, dec.pending) == (0,) * 5


def test_a_frame_ending_in_a5_before_garbage_counts_the_garbage_only():
    cut = _spin_ending_with(b"\xa5", 3)
    got, dec = decode_all(encode_frame(cut, 3) + b"\x5a\x01\x02" + encode_frame(Stop(), 4))
    assert [f.seq for f in got] == [3, 4]
    c = dec.counters
    assert (c.garbage_bytes, c.resyncs, c.version_mismatch, c.crc_errors) == (3, 1, 0, 0)
    assert dec.flush() == [] and c.truncated == 0


@FUZZ
@given(st.lists(st.tuples(messages, st.integers(1, 3)), min_size=1, max_size=30),
       st.lists(st.integers(1, 40), max_size=30))
def test_a_cut_never_costs_the_frame_behind_it(items, chunks):
    """Cut each frame by 1..3 bytes and follow it by STOP: every STOP comes out, whatever
    the cut bytes were (barring a 2**-16 CRC collision: none in these examples)."""
    enc = Encoder()
    data, stops = b"", []
    for m, cut in items:
        data += enc.encode(m)[:-cut]
        stops.append(enc.next_seq)
        data += enc.encode(Stop())
    got, _ = decode_all(data, chunks)
    assert [f.seq for f in got if f.type == Stop.TYPE] == stops


def test_stop_and_disarm_are_never_duplicates():
    """Rule 4: a host restarted at SEQ 0 opens with DISARM or STOP, which a repeated SEQ
    does not drop; any other frame with the last SEQ is a duplicate."""
    data = (encode_frame(TiltCmd([1, 2, 3, 4]), 0) + encode_frame(Disarm(), 0)
            + encode_frame(Stop(), 0) + encode_frame(Arm(), 1) + encode_frame(Arm(), 1))
    got, dec = decode_all(data)
    assert [type(f.msg) for f in got] == [TiltCmd, Disarm, Stop, Arm]
    assert dec.counters.duplicates == 1 and dec.counters.lost == 0


def test_flush_gives_up_incomplete_frame():
    enc = Encoder()
    imu = enc.encode(ImuData([1] * 4, [2] * 4, [3] * 3))
    stop = enc.encode(Stop())
    dec = FrameDecoder()
    assert dec.feed(imu[:7] + stop) == []  # 15 bytes < 21: still waiting
    got = dec.flush()
    assert [f.msg for f in got] == [Stop()]
    c = dec.counters
    assert (c.truncated, c.resyncs, c.crc_errors, dec.pending) == (1, 1, 0, 0)
    assert dec.flush() == [] and c.truncated == 1
    dec.feed(b"\x00\xa5")  # a lone SYNC0 is garbage, not a truncated frame
    dec.flush()
    assert c.truncated == 1 and dec.pending == 0


@FUZZ
@given(st.lists(messages, min_size=3, max_size=20), st.data())
def test_corrupted_len(msgs, data):
    """A frame whose LEN byte is overwritten is refused without losing its neighbours."""
    sent, encoded = sent_stream(msgs, 0)
    k = data.draw(st.integers(0, len(msgs) - 1))
    true_len = encoded[k][5]
    new_len = data.draw(st.integers(0, 255).filter(lambda v: v != true_len))
    bad = bytearray(encoded[k])
    bad[5] = new_len
    stream = b"".join(encoded[:k]) + bytes(bad) + b"".join(encoded[k + 1:])
    got, dec = decode_all(stream)
    assert got == sent[:k] + sent[k + 1:]
    c = dec.counters
    if new_len > 32:
        assert c.oversize == 1
    else:
        assert c.bad_length == 1
    assert c.lost == (1 if 0 < k < len(msgs) - 1 else 0)


@pytest.mark.parametrize("offset", range(2, 21))
def test_every_single_byte_error_is_caught(offset):
    """Any damage to one byte of an IMU_DATA frame (after SYNC) never yields a wrong frame."""
    enc = Encoder()
    a = enc.encode(ImuData([1, 2, 3, 4], [5, 6, 7, 8], [9, 10, 11]))
    b = bytearray(enc.encode(ImuData([100, 200, 300, 400], [50, 60, 70, 80], [90, 100, 110])))
    c_ = enc.encode(Stop())
    for xor in (0x01, 0x80, 0xFF, 0x5A):
        bad = bytearray(b)
        bad[offset] ^= xor
        got, dec = decode_all(a + bytes(bad) + c_)
        assert [f.seq for f in got] == [0, 2]
        assert dec.counters.lost == 1


# -- sequence accounting --------------------------------------------------------------------

@FUZZ
@given(st.integers(0, 255),
       st.lists(st.one_of(st.integers(1, 255), st.just("dup")), max_size=60))
def test_lost_and_duplicates_exact_across_wrap(seq0, steps):
    frames, seq = [encode_frame(SpinCmd([0, 0, 0, 0]), seq0)], seq0
    lost = dups = 0
    for step in steps:
        if step == "dup":
            dups += 1
        else:
            lost += step - 1
            seq = (seq + step) & 0xFF
        frames.append(encode_frame(SpinCmd([seq, 0, 0, 0]), seq))
    got, dec = decode_all(b"".join(frames))
    assert dec.counters.lost == lost
    assert dec.counters.duplicates == dups
    assert dec.counters.ok == len(got) == 1 + len(steps) - dups


def test_seq_wrap_no_loss():
    enc = Encoder(seq=250)
    data = b"".join(enc.encode(Disarm()) for _ in range(600))
    got, dec = decode_all(data, [7] * 2000)
    assert len(got) == 600 and dec.counters.lost == 0
    assert [f.seq for f in got[:8]] == [250, 251, 252, 253, 254, 255, 0, 1]


def test_reset_forgets_seq():
    dec = FrameDecoder()
    dec.feed(encode_frame(Stop(), 10))
    dec.reset()
    dec.feed(encode_frame(Stop(), 200))
    assert dec.counters.lost == 0 and dec.last_seq == 200


# -- encoder --------------------------------------------------------------------------------

def test_encoder_seq_wraps_and_counts():
    enc = Encoder(seq=254)
    seqs = [enc.encode(Stop())[4] for _ in range(4)]
    assert seqs == [254, 255, 0, 1]
    assert enc.frames_sent == 4 and enc.next_seq == 2


def test_encoder_link_refuses_foreign_messages():
    enc = Encoder(Link.HOST_TO_UC)
    enc.encode(SpinCmd([0] * 4))
    with pytest.raises(ValueError, match="IMU_DATA is not carried"):
        enc.encode(ImuData([0] * 4, [0] * 4, [0] * 3))
    assert enc.next_seq == 1
    assert Link.IMU_TO_HOST.types == {0x01, 0x02}
    assert Link.UC_TO_HOST.types == {0x30}


def test_encoder_encode_payload_is_encode_without_the_message():
    a, b = Encoder(Link.HOST_TO_UC, seq=254), Encoder(Link.HOST_TO_UC, seq=254)
    for msg in (SpinCmd([1, 2, 3, 255]), TiltCmd([0, 511, 512, 1023]), Stop(), SpinCmd([0] * 4)):
        assert b.encode_payload(msg.TYPE, msg.encode_payload()) == a.encode(msg)
    assert b.next_seq == a.next_seq == 2 and b.frames_sent == 4
    with pytest.raises(ValueError, match="not carried"):
        b.encode_payload(ImuData.TYPE, bytes(13))
    with pytest.raises(ValueError, match="does not match"):
        b.encode_payload(SpinCmd.TYPE, bytes(5))
    assert b.next_seq == 2  # a refused payload takes no SEQ


def test_encode_frame_layout():
    f = encode_frame(SpinCmd([1, 2, 3, 4]), 0x33)
    assert f[:6] == bytes([SYNC0, 0x5A, 0x03, 0x10, 0x33, 0x04])
    assert f[6:10] == b"\x01\x02\x03\x04" and len(f) == 12
    with pytest.raises(ValueError, match="seq = 256"):
        encode_frame(Stop(), 256)
