"""holofc._native.FrameDecoder (the boards' decoder, firmware/common/protocol.c, compiled
in) against the readable definition, holofc/protocol/framing.py FrameDecoder: frames,
counters and decoder state, bit for bit, on golden, random and fuzzed byte streams in
random chunks; flush, reset, pickling; ImuInput's feed_si against its Python loop."""

import json
import math
import pickle
import random
from pathlib import Path

import pytest

from holofc import native as native_sel
from holofc.daemon.links import ImuInput, UcLink
from holofc.protocol.framing import Encoder, FrameDecoder, new_decoder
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

nat = native_sel.native
pytestmark = pytest.mark.skipif(nat is None, reason="HOLOFC_NATIVE=0: Python paths only")

GOLDEN = json.loads((Path(__file__).parent / "golden" / "protocol_vectors.json").read_text())


def _pair():
    c = new_decoder()
    assert type(c).__module__ == "holofc._native"
    return FrameDecoder(), c


def _same(py, c, out_py, out_c):
    assert out_py == out_c
    assert [type(f.msg) for f in out_py] == [type(f.msg) for f in out_c]
    assert py.state() == c.state()
    assert py.pending == c.pending and py.last_seq == c.last_seq
    assert py.counters.as_dict() == c.counters.as_dict()


def _random_msg(rng):
    k = rng.randrange(8)
    r10 = lambda n: [rng.randrange(1024) for _ in range(n)]  # noqa: E731
    r8 = lambda n: [rng.randrange(256) for _ in range(n)]  # noqa: E731
    if k == 0:
        return ImuData(r10(4), r8(4), r10(3))
    if k == 1:
        return ImuStatus(rng.randrange(256), rng.randrange(256), rng.randrange(2**32),
                         rng.randrange(65536), rng.randrange(65536), rng.randrange(65536))
    if k == 2:
        return SpinCmd(r8(4))
    if k == 3:
        return TiltCmd(r10(4))
    if k == 4:
        return Arm()
    if k == 5:
        return Disarm()
    if k == 6:
        return Stop()
    return UcStatus(rng.randrange(4), *r8(3), *[rng.randrange(65536) for _ in range(4)])


def _stream(rng, n_frames, corrupt):
    """Frames with SEQ gaps and repeats, and (corrupt) flipped, dropped, inserted bytes,
    bare syncs, bad headers, a state out of range and garbage runs."""
    enc = Encoder(seq=rng.randrange(256))
    out = bytearray()
    for _ in range(n_frames):
        f = bytearray(enc.encode(_random_msg(rng)))
        if rng.random() < 0.1:
            enc = Encoder(seq=(enc.next_seq + rng.choice((-1, 0, 3, 100))) & 0xFF)
        if corrupt:
            u = rng.random()
            if u < 0.1:
                f[rng.randrange(len(f))] ^= 1 << rng.randrange(8)
            elif u < 0.15:
                del f[rng.randrange(len(f)):]
            elif u < 0.2:
                f = bytearray(rng.randbytes(rng.randrange(1, 50)))
            elif u < 0.25:
                f = bytearray(b"\xa5\x5a" + bytes(f[2:]))
                f[rng.choice((2, 3, 5))] = rng.randrange(256)
            elif u < 0.3:
                f += b"\xa5" if rng.random() < 0.5 else b"\xa5\x5a"
            elif u < 0.33 and f[3] == UcStatus.TYPE:
                # a CRC-good UC_STATUS whose state is out of range: bad_payload
                from holofc.protocol.framing import _frame
                p = bytearray(f[6:-2])
                p[0] = 7
                f = bytearray(_frame(UcStatus.TYPE, f[4], bytes(p)))
            elif u < 0.36:
                from holofc.protocol.framing import _frame
                f = bytearray(_frame(rng.choice((0x00, 0x40, 0xFF)), f[4],
                                     rng.randbytes(rng.randrange(33))))
        out += f
    return bytes(out)


def _feed_both(py, c, data, rng, flush_p=0.0):
    k = 0
    while k < len(data):
        n = rng.choice((1, 1, 2, 3, 7, 13, 21, 40, 64, 200))
        chunk = data[k:k + n]
        k += n
        # the compiled feed takes bytes, bytearray and memoryview as the Python one does
        chunk_c = rng.choice((bytes, bytearray, memoryview))(chunk)
        _same(py, c, py.feed(chunk), c.feed(chunk_c))
        if rng.random() < flush_p:
            _same(py, c, py.flush(), c.flush())


@pytest.mark.parametrize("stream", GOLDEN["streams"], ids=[s["name"] for s in GOLDEN["streams"]])
def test_golden_streams(stream):
    data = bytes.fromhex(stream["bytes_hex"])
    rng = random.Random(stream["name"])
    for _ in range(3):
        py, c = _pair()
        _feed_both(py, c, data, rng)
        _same(py, c, py.flush(), c.flush())


def test_golden_frames():
    py, c = _pair()
    for fr in GOLDEN["frames"]:
        data = bytes.fromhex(fr["frame_hex"])
        py.reset()
        c.reset()
        _same(py, c, py.feed(data), c.feed(data))


@pytest.mark.parametrize("seed", range(40))
def test_random_and_fuzzed_streams(seed):
    rng = random.Random(seed)
    data = _stream(rng, 200, corrupt=seed % 4 != 0)
    py, c = _pair()
    _feed_both(py, c, data, rng, flush_p=0.05 if seed % 2 else 0.0)
    _same(py, c, py.flush(), c.flush())
    py.reset()
    c.reset()
    _same(py, c, [], [])
    _feed_both(py, c, data[::-1] + data, rng)


@pytest.mark.parametrize("seed", range(20))
def test_pure_garbage_never_raises(seed):
    rng = random.Random(1000 + seed)
    # bytes rich in the sync values and plausible headers
    alphabet = [0xA5, 0x5A, 0x02, 0x01, 0x30, 0x0D, 0x0C, 0x00, 0xFF]
    data = bytes(rng.choice(alphabet) if rng.random() < 0.7 else rng.randrange(256)
                 for _ in range(3000))
    py, c = _pair()
    _feed_both(py, c, data, rng, flush_p=0.1)


def test_pickle_and_state_round_trip():
    rng = random.Random(7)
    data = _stream(rng, 50, corrupt=True)
    py, c = _pair()
    _feed_both(py, c, data[: len(data) // 2 + 5], rng)
    c2 = pickle.loads(pickle.dumps(c))
    assert type(c2) is type(c) and c2.state() == c.state()
    with native_sel.python_paths():
        c3 = pickle.loads(pickle.dumps(c))  # restored where the Python paths run
    assert type(c3) is FrameDecoder and c3.state() == c.state()
    rest = data[len(data) // 2 + 5:]
    out_py = py.feed(rest)
    _same(py, c2, out_py, c2.feed(rest))
    _same(py, c3, out_py, c3.feed(rest))
    with pytest.raises(ValueError):
        c.set_state((b"", False, 300, 0, {}))
    with pytest.raises(TypeError):
        c.feed(12)


def _imu_bytes(rng, n):
    enc = Encoder(seq=0)
    out = bytearray()
    for _ in range(n):
        if rng.random() < 0.1:
            msg = ImuStatus(1, 2, rng.randrange(2**32), 3, 4, 5)
        elif rng.random() < 0.03:
            msg = SpinCmd([1, 2, 3, 4])  # wrong TYPE on this link
        else:
            msg = ImuData([rng.randrange(1024) for _ in range(4)],
                          [rng.randrange(256) for _ in range(4)],
                          [rng.randrange(1024) for _ in range(3)])
        f = bytearray(enc.encode(msg))
        if rng.random() < 0.05:
            f[rng.randrange(len(f))] ^= 0x10
        out += f
    return bytes(out)


@pytest.mark.parametrize("seed", range(6))
def test_imu_input_feed_si_matches_python_loop(seed):
    rng = random.Random(seed)
    data = _imu_bytes(rng, 300)
    imu_c = ImuInput()
    assert imu_c._feed_si
    with native_sel.python_paths():
        imu_py = ImuInput()
    assert not imu_py._feed_si
    k = 0
    t = 0
    while k < len(data):
        n = rng.choice((1, 5, 21, 42, 100))
        t += 1000
        imu_py.on_bytes(data[k:k + n], t)
        imu_c.on_bytes(data[k:k + n], t)
        k += n
        for name in ("alpha_rad", "wbar_rad_s", "omega_B_rad_s", "t_ns", "n_data", "status",
                     "t_status_ns", "wrong_type"):
            a, b = getattr(imu_py, name), getattr(imu_c, name)
            assert a == b and type(a) is type(b), name
        assert [x.hex() for x in imu_py.alpha_rad] == [x.hex() for x in imu_c.alpha_rad]
        assert imu_py.counters() == imu_c.counters()
    assert imu_c.n_data > 200


def test_uc_link_flush_if_idle():
    rng = random.Random(3)
    enc = Encoder(seq=5)
    frames = [enc.encode(UcStatus(1, 0, 3, 9, 100, 2, 0, 1)) for _ in range(3)]
    data = frames[0] + frames[1][:7] + frames[2]  # a cut frame swallowed into the next
    ucs = [UcLink()]
    with native_sel.python_paths():
        ucs.append(UcLink())
    assert type(ucs[0].decoder).__module__ == "holofc._native"
    assert type(ucs[1].decoder) is FrameDecoder
    for uc in ucs:
        uc.on_bytes(data[:-3], 0)
        uc.flush_if_idle(10**9, 10**6)
    a, b = ucs[1], ucs[0]
    assert a.status == b.status and a.state == b.state and a.counters() == b.counters()
    assert a.decoder.counters.truncated == b.decoder.counters.truncated == 1
    del rng


def test_counters_view_reads_live():
    c = new_decoder()
    v = c.counters
    assert c.counters is v and v.ok == 0
    c.feed(Encoder().encode(Disarm()) + Encoder().encode(Stop()))
    assert v.ok == 2 and v.as_dict()["ok"] == 2 and list(v.as_dict()) == list(
        FrameDecoder().counters.as_dict())


def _link_pair():
    nat_link = UcLink()
    with native_sel.python_paths():
        py_link = UcLink()
    assert nat_link._cmd is not None and py_link._cmd is None
    for link in (nat_link, py_link):
        link.write = lambda frames: True
    return nat_link, py_link


@pytest.mark.parametrize("seed", range(4))
def test_command_frames_match_the_python_encoding(seed):
    import numpy as np

    rng = random.Random(seed)
    special = [0.0, -0.0, 1.9999999999999998, 2.0, 1018.0, 1022.0, 1e300, -1e300, 0.5,
               math.pi / 2, -math.pi / 2, math.pi / 2 + 0.002, -math.pi, 5e-324]
    nat_link, py_link = _link_pair()
    for k in range(2000):
        vals = [rng.choice(special) if rng.random() < 0.2 else rng.uniform(-1100, 1100)
                for _ in range(4)]
        if rng.random() < 0.5:
            vals = [v / 700.0 for v in vals]  # tilt-sized
        if rng.random() < 0.02:
            vals[rng.randrange(4)] = rng.choice((math.nan, math.inf, -math.inf))
        if rng.random() < 0.01:
            vals = vals[:3]
        arg = np.array(vals) if k % 3 == 0 else vals
        t = 1000 * k
        for link in (nat_link, py_link):
            link.send_spin(arg, t)
            link.send_tilt(arg)
            link.send_spin_tilt(arg, arg[::-1], t)
            link.confirm(True)
        assert nat_link.counters() == py_link.counters()
        assert nat_link.encoder.next_seq == py_link.encoder.next_seq
        assert nat_link.t_spin_ok_ns == py_link.t_spin_ok_ns
    assert nat_link.encode_refused > 0 and nat_link.spin_saturated > 0
    assert nat_link.tilt_saturated > 0


def test_command_bytes_match():
    nat_link, py_link = _link_pair()
    sent_nat, sent_py = [], []
    nat_link.write = lambda frames: sent_nat.append(frames) or True
    py_link.write = lambda frames: sent_py.append(frames) or True
    rng = random.Random(11)
    for _ in range(500):
        w = [rng.uniform(-1030, 1030) for _ in range(4)]
        a = [rng.uniform(-1.6, 1.6) for _ in range(4)]
        for link in (nat_link, py_link):
            link.send_spin_tilt(w, a, 0)
            link.send_spin(w, 0)
            link.send_arm()
    assert sent_nat == sent_py and len(sent_nat) == 1500


def test_links_pickle_as_the_python_ones():
    """FlightCore.snapshot (the flight log's core_state) has the same bytes whichever
    decoder and encoder ran."""
    rng = random.Random(5)
    imu_data = _imu_bytes(rng, 40)
    enc = Encoder(seq=9)
    uc_data = b"".join(enc.encode(UcStatus(1, 0, 3, 9, 100, 2, 0, 1)) for _ in range(3))
    links = []
    for use_native in (True, False):
        if use_native:
            imu, uc = ImuInput(), UcLink()
        else:
            with native_sel.python_paths():
                imu, uc = ImuInput(), UcLink()
        imu.on_bytes(imu_data[:-7], 5)
        uc.on_bytes(uc_data[:-4], 6)
        uc.write = None
        uc.send_spin([100.0, 200.0, 300.0, 400.0], 7)
        links.append((imu, uc))
    (imu_n, uc_n), (imu_p, uc_p) = links
    assert pickle.dumps(imu_n) == pickle.dumps(imu_p)
    assert pickle.dumps(uc_n) == pickle.dumps(uc_p)
    imu2, uc2 = pickle.loads(pickle.dumps(imu_n)), pickle.loads(pickle.dumps(uc_n))
    assert imu2._feed_si and uc2._cmd is not None
    assert type(imu2.decoder).__module__ == type(uc2.decoder).__module__ == "holofc._native"
    imu2.on_bytes(imu_data[-7:], 8)
    imu_p.on_bytes(imu_data[-7:], 8)
    assert imu2.alpha_rad == imu_p.alpha_rad and imu2.counters() == imu_p.counters()
    uc2.on_bytes(uc_data[-4:], 9)
    uc_p.on_bytes(uc_data[-4:], 9)
    assert uc2.status == uc_p.status and uc2.counters() == uc_p.counters()


def test_compiled_mocap_decode_equals_the_python_decode():
    """_native.mocap_decode against protocol.mocap.decode on valid poses, their bytes
    flipped one at a time, wrong lengths, non-finite values and off-unit quaternions:
    the same MocapPose where decode accepts, None exactly where it raises."""
    import struct

    from holofc.protocol import mocap
    from holofc.protocol.mocap import MocapDecodeError, MocapPose

    rng = random.Random(17)
    payloads = []
    for k in range(300):
        q = [rng.gauss(0, 1) for _ in range(4)]
        n = math.sqrt(sum(v * v for v in q))
        q = [v / n for v in q]
        p = [rng.uniform(-5, 5) for _ in range(3)]
        good = mocap.encode(rng.randrange(2**32), rng.randrange(-2**63, 2**63), p, q,
                            valid=k % 7 != 0)
        payloads.append(good)
        b = bytearray(good)
        i = rng.randrange(len(b))
        b[i] ^= 1 << rng.randrange(8)
        payloads.append(bytes(b))
    vals = [0.1, 0.2, 0.3, 1.0, 0.0, 0.0, 0.0]
    for bad in (math.nan, math.inf, -math.inf, 3.4e38):
        for i in range(7):
            v = list(vals)
            v[i] = bad
            payloads.append(mocap.FORMAT.pack(1, 1, 0, 5, 6, *v))
    payloads += [mocap.FORMAT.pack(1, 1, 0, 5, 6, 0, 0, 0, 1.0 + d, 0, 0, 0)
                 for d in (9.99e-4, 1.001e-3, -1.001e-3, 0.5)]
    payloads += [b"", b"\x01" * 43, b"\x01" * 45, struct.pack("<BBHIq3f4f", 2, 1, 0, 1, 2,
                                                              *vals)]
    accepted = refused = 0
    for pl in payloads:
        got = nat.mocap_decode(pl, MocapPose)
        try:
            want = mocap.decode(pl)
        except MocapDecodeError:
            assert got is None, pl
            refused += 1
            continue
        assert got == want and type(got) is MocapPose, pl
        assert got.p_W == want.p_W and got.q_WB == want.q_WB  # bit for bit (== on floats)
        accepted += 1
    assert accepted > 250 and refused > 50, (accepted, refused)
    assert nat.mocap_decode(memoryview(payloads[0]), MocapPose) == mocap.decode(payloads[0])
    assert nat.mocap_decode("not bytes", MocapPose) is None
