"""Message classes: validation, payload round trip of every field, layouts vs the docs."""

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_protocol_crc_bits import pack_bitstring

from holofc.protocol.messages import (
    MESSAGE_BY_NAME,
    MESSAGE_TABLE,
    Arm,
    Disarm,
    ImuData,
    ImuStatus,
    PayloadError,
    SpinCmd,
    Stop,
    TiltCmd,
    UcState,
    UcStatus,
    decode_payload,
)

# Written from the tables of docs/protocol.md, independently of messages.LAYOUT:
# TYPE -> (name, LEN, [(field, count, width, max)]).
DOC_LAYOUTS = {
    0x01: ("IMU_DATA", 13, [("alpha_code", 4, 10, 1023), ("spin_code", 4, 8, 255),
                            ("gyro_code", 3, 10, 1023)]),
    0x02: ("IMU_STATUS", 12, [("reset_cause", 1, 8, 255), ("fw_version", 1, 8, 255),
                              ("uptime_ms", 1, 32, 2**32 - 1), ("i2c_errors", 1, 16, 65535),
                              ("adc_overruns", 1, 16, 65535), ("frames_sent", 1, 16, 65535)]),
    0x10: ("SPIN_CMD", 4, [("spin_code", 4, 8, 255)]),
    0x11: ("TILT_CMD", 5, [("alpha_code", 4, 10, 1023)]),
    0x20: ("ARM", 2, [("magic", 2, 8, 255)]),
    0x21: ("DISARM", 0, []),
    0x22: ("STOP", 0, []),
    0x30: ("UC_STATUS", 16, [("state", 1, 8, 4), ("reset_cause", 1, 8, 255),
                             ("fw_version", 1, 8, 255), ("last_rx_seq", 1, 8, 255),
                             ("rx_ok", 1, 16, 65535), ("rx_crc_errors", 1, 16, 65535),
                             ("timeouts", 1, 16, 65535), ("i2c_errors", 1, 16, 65535),
                             ("vbat_mv", 1, 16, 65535), ("rc_kill", 1, 8, 1),
                             ("kills", 1, 8, 255)]),
}
CONST = {("ARM", "magic"): [0x41, 0x52]}


def test_table_matches_docs():
    assert set(MESSAGE_TABLE) == set(DOC_LAYOUTS)
    for msg_type, (name, length, layout) in DOC_LAYOUTS.items():
        spec = MESSAGE_TABLE[msg_type]
        assert spec.cls.NAME == name
        assert spec.cls.TYPE == msg_type
        assert spec.cls.LEN == spec.length == length
        assert [(f.name, f.count, f.width) for f in spec.cls.LAYOUT] == \
            [(n, c, w) for n, c, w, _ in layout]
        assert MESSAGE_BY_NAME[name] is spec.cls


def _fields_strategy(name, layout):
    parts = {}
    for field, count, _width, top in layout:
        if (name, field) in CONST:
            parts[field] = st.just(CONST[(name, field)])
        elif count == 1:
            parts[field] = st.integers(0, top)
        else:
            parts[field] = st.lists(st.integers(0, top), min_size=count, max_size=count)
    return st.fixed_dictionaries(parts)


ANY_MESSAGE = st.sampled_from(sorted(DOC_LAYOUTS)).flatmap(
    lambda t: st.tuples(st.just(t), _fields_strategy(DOC_LAYOUTS[t][0], DOC_LAYOUTS[t][2])))


@settings(max_examples=300, derandomize=True)
@given(ANY_MESSAGE)
def test_round_trip_matches_independent_packing(case):
    msg_type, fields = case
    name, length, layout = DOC_LAYOUTS[msg_type]
    msg = MESSAGE_TABLE[msg_type].cls.from_fields(fields)
    payload = msg.encode_payload()
    values, widths = [], []
    for field, count, width, _ in layout:
        vals = fields[field] if count > 1 else [fields[field]]
        values += vals
        widths += [width] * count
    assert payload == pack_bitstring(values, widths, length)
    back = decode_payload(msg_type, payload)
    assert back == msg
    assert back.fields() == fields


def _extreme(layout, name, pick):
    out = {}
    for field, count, _w, top in layout:
        value = CONST.get((name, field))
        if value is None:
            value = [pick(top)] * count if count > 1 else pick(top)
        out[field] = value
    return out


@pytest.mark.parametrize("msg_type", sorted(DOC_LAYOUTS))
@pytest.mark.parametrize("pick", [lambda top: 0, lambda top: top], ids=["zeros", "max"])
def test_extremes_round_trip(msg_type, pick):
    name, length, layout = DOC_LAYOUTS[msg_type]
    fields = _extreme(layout, name, pick)
    msg = MESSAGE_TABLE[msg_type].cls.from_fields(fields)
    payload = msg.encode_payload()
    assert len(payload) == length
    assert decode_payload(msg_type, payload).fields() == fields


def test_known_payload_bytes():
    assert SpinCmd([1, 2, 3, 4]).encode_payload() == b"\x01\x02\x03\x04"
    assert TiltCmd([1023, 0, 0, 0]).encode_payload() == b"\xff\x03\x00\x00\x00"
    assert Arm().encode_payload() == b"AR"
    assert Disarm().encode_payload() == b"" == Stop().encode_payload()
    st_ = ImuStatus(1, 2, 0x04030201, 0x0605, 0x0807, 0x0A09)
    assert st_.encode_payload() == bytes([1, 2, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10])
    # IMU_DATA: the gyro Z code ends at bit 101; bits 102, 103 are the zero padding.
    imu = ImuData([0] * 4, [0] * 4, [0, 0, 1023])
    assert imu.encode_payload()[-1] == 0x3F


@pytest.mark.parametrize("make, text", [
    (lambda: ImuData([0, 0, 0, 1024], [0] * 4, [0] * 3),
     r"ImuData.alpha_code\[3\] = 1024 .*0\.\.1023"),
    (lambda: ImuData([0] * 4, [0, 256, 0, 0], [0] * 3), r"ImuData.spin_code\[1\] = 256 .*0\.\.255"),
    (lambda: ImuData([0] * 4, [0] * 4, [-1, 0, 0]), r"ImuData.gyro_code\[0\] = -1"),
    (lambda: ImuData([0] * 3, [0] * 4, [0] * 3), r"ImuData.alpha_code has 3 codes, expected 4"),
    (lambda: ImuData(0, [0] * 4, [0] * 3), r"ImuData.alpha_code must be a sequence"),
    (lambda: SpinCmd([0.5, 0, 0, 0]), r"SpinCmd.spin_code\[0\] = 0.5 is not an integer"),
    (lambda: ImuStatus(0, 0, 2**32, 0, 0, 0), r"ImuStatus.uptime_ms = 4294967296 .*4294967295"),
    (lambda: UcStatus(5, 0, 0, 0, 0, 0, 0), r"UcStatus.state = 5 out of range 0\.\.4"),
    (lambda: UcStatus(0, 0, 0, 0, 0, 0, 0, rc_kill=2), r"UcStatus.rc_kill = 2 out of range 0\.\.1"),
    (lambda: UcStatus(0, 0, 0, 0, 0, 0, 0, i2c_errors=65536), r"UcStatus.i2c_errors = 65536"),
    (lambda: Arm((0x41, 0x41)), r"Arm.magic = \(65, 65\) must be \(65, 82\)"),
])
def test_validation_names_field_and_bound(make, text):
    with pytest.raises(ValueError, match=text):
        make()


def test_messages_are_frozen_and_normalized():
    msg = SpinCmd([1, 2, 3, 4])
    assert msg.spin_code == (1, 2, 3, 4)
    assert hash(msg) == hash(SpinCmd((1, 2, 3, 4)))
    with pytest.raises(AttributeError):
        msg.spin_code = (0, 0, 0, 0)  # type: ignore[misc]


def test_numpy_integers_accepted():
    np = pytest.importorskip("numpy")
    msg = TiltCmd(np.array([1, 2, 3, 1023]))
    assert msg.alpha_code == (1, 2, 3, 1023)
    assert all(type(c) is int for c in msg.alpha_code)


@pytest.mark.parametrize("msg_type, payload", [
    (0x01, bytes(12) + b"\x40"),            # padding bit 102 set
    (0x01, bytes(12)),                      # wrong length
    (0x20, b"AX"),                          # bad magic
    (0x30, b"\x05" + bytes(15)),            # state 5
    (0x30, bytes(14) + b"\x02\x00"),        # rc_kill 2
    (0x30, bytes(12)),                      # the v2 length
    (0x21, b"\x00"),                        # DISARM has no payload
    (0x7F, b""),                            # unknown type
])
def test_decode_refuses(msg_type, payload):
    with pytest.raises(PayloadError):
        decode_payload(msg_type, payload)


def test_uc_status_i2c_errors_is_the_last_u16():
    # v1 had reserved = 0 here; v2 counts the failed BL-Ctrl transfers
    msg = decode_payload(0x30, bytes(10) + b"\x02\x01" + bytes(4))
    assert msg.i2c_errors == 0x0102 and UcStatus(0, 0, 0, 0, 0, 0, 0).i2c_errors == 0


def test_uc_status_v3_battery_and_kill():
    # v3: vbat_mv u16 LE, rc_kill u8, kills u8 after i2c_errors
    msg = decode_payload(0x30, b"\x04" + bytes(11) + b"\x82\x3b\x01\x07")
    assert (msg.state_enum, msg.vbat_mv, msg.rc_kill, msg.kills) == (
        UcState.STOPPED_KILL, 15234, 1, 7)


def test_uc_state_enum():
    assert UcStatus(2, 0, 0, 0, 0, 0, 0).state_enum is UcState.STOPPED_TIMEOUT
