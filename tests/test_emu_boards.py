"""The emulated boards are the firmware's own C logic (holofc.sim.world.emu_boards over
libholofc_logic.so): what the Python interface adds (int time, copies, counters) and the
issue-10 rules seen through it. The board rules themselves are tested in C
(firmware/test/test_uc.c, test_imu.c) and in tests/test_emulate_units.py."""

from __future__ import annotations

import copy
import pickle

import pytest

from holofc.protocol.framing import Encoder, FrameDecoder, Link, encode_frame
from holofc.protocol.messages import Arm, Disarm, ImuData, SpinCmd, Stop, TiltCmd, UcState
from holofc.sim.world.emu_boards import RESET_EXTRF, ImuBoard, UcBoard

SPIN = SpinCmd((100, 101, 102, 103))


class Host:
    def __init__(self, seq: int = 0):
        self.enc = Encoder(Link.HOST_TO_UC, seq=seq)

    def __call__(self, *msgs) -> bytes:
        return b"".join(self.enc.encode(m) for m in msgs)


def statuses(out):
    return [f.msg for f in FrameDecoder().feed(b"".join(out.tx))]


def test_arm_while_armed_does_not_refresh_the_window():
    uc, h = UcBoard(), Host()
    uc.step(0, h(Arm()))
    uc.step(10, h(SPIN))
    for t in range(20, 110, 10):
        uc.step(t, h(Arm()))
        assert uc.state == UcState.ARMED and uc.last_cmd_ms == 10
    uc.step(110)
    assert uc.state == UcState.STOPPED_TIMEOUT and uc.timeouts == 1


def test_time_before_zero_and_across_the_uint32_wrap():
    for t0 in (-7, 2**32 - 50):  # the emulator boots the uC board uc_phase_ms before 0
        uc, h = UcBoard(now_ms=t0), Host()
        uc.step(t0, h(Arm()))
        uc.step(t0 + 60, h(SPIN))
        assert uc.last_cmd_ms == t0 + 60
        assert uc.step(t0 + 159).motor_code == SPIN.spin_code
        uc.step(t0 + 160)
        assert uc.state == UcState.STOPPED_TIMEOUT


def test_copies_run_on_as_the_original():
    uc, h = UcBoard(RESET_EXTRF, 3, cmd_timeout_ms=300), Host()
    uc.step(4, h(Arm(), SPIN, TiltCmd((1, 2, 3, 4))))
    clones = [copy.deepcopy(uc), pickle.loads(pickle.dumps(uc))]
    traffic = [(6, h(SPIN)), (400, b""), (402, h(Arm(), SPIN, Stop(), Disarm()))]
    for board in [uc, *clones]:
        board.trace = [(o.write_motors, o.motor_code, o.tx) for o in
                       (board.step(t, data) for t, data in traffic)]
    assert clones[0].trace == clones[1].trace == uc.trace
    assert clones[0].tilt_code == uc.tilt_code == (1, 2, 3, 4)
    assert clones[0].decoder.counters == uc.decoder.counters
    assert uc.cmd_timeout_ms == clones[1].cmd_timeout_ms == 300


def test_status_reports_the_decoder_and_i2c_counters():
    uc, h = UcBoard(), Host()
    arm = h(Arm())
    bad = bytearray(h(SPIN))
    bad[7] ^= 1
    uc.step(0, arm + bytes(bad) + h(TiltCmd((0, 0, 0, 0))))
    st = uc.status()
    assert (st.rx_ok, st.rx_crc_errors, st.i2c_errors, st.last_rx_seq) == (2, 1, 0, 2)
    assert uc.decoder.counters.lost == 1 and uc.decoder.last_seq == 2
    assert uc.decoder.pending == 0


def test_a_restarted_host_opens_with_disarm_at_the_same_seq():
    uc = UcBoard()
    old = Host(seq=255)
    uc.step(0, old(Arm(), SPIN))  # SEQ 255, 0: the board's last SEQ is 0
    new = Host()                  # restarted: SEQ 0 again
    out = uc.step(2, new(Disarm(), Arm(), SPIN))
    assert [s.state for s in statuses(out)] == [UcState.DISARMED, UcState.ARMED]
    assert out.motor_code == SPIN.spin_code and uc.decoder.counters.duplicates == 0


def test_a_frame_cut_by_its_last_a5_byte_does_not_hide_the_stop():
    uc, h = UcBoard(), Host()
    uc.step(0, h(Arm()))
    seq = h.enc.next_seq
    k = next(k for k in range(256) if encode_frame(SpinCmd((k, 1, 2, 3)), seq)[-1] == 0xA5)
    cut = encode_frame(SpinCmd((k, 1, 2, 3)), seq)[:-1]
    h.enc = Encoder(Link.HOST_TO_UC, seq=seq + 1)
    out = uc.step(2, cut + h(Stop()))
    assert [s.state for s in statuses(out)] == [UcState.STOPPED_CMD]


def test_many_state_changes_in_one_step_all_reported():
    uc, h = UcBoard(), Host()
    uc.step(0)
    msgs = [Arm(), Stop(), Arm(), Disarm()] * 6
    out = uc.step(2, h(*msgs))  # 24 changes, fed to the C 16 bytes at a time
    assert len(statuses(out)) == 24 and uc.state_changes == 24 and uc.tx_frames == 25


def test_imu_board_frames_and_refusals():
    imu = ImuBoard(now_ms=1000)
    assert not imu.tick_due(1003) and imu.tick_due(1004)
    frames = imu.frames(1004, (1, 2, 3, 1023), (0, 255, 7, 8), (512, 0, 1023))
    got = FrameDecoder().feed(b"".join(frames))
    assert got[0].msg == ImuData((1, 2, 3, 1023), (0, 255, 7, 8), (512, 0, 1023))
    assert got[1].msg.uptime_ms == 4 and imu.frames_sent == 2
    assert imu.tick_due(1020) and imu.late_ticks == 1  # 12 ms late: skipped, counted
    with pytest.raises(ValueError, match=r"alpha_code\[0\] = 1024"):
        imu.frames(1024, (1024, 0, 0, 0), (0,) * 4, (512,) * 3)
    with pytest.raises(ValueError, match="gyro_code has 2 codes"):
        imu.frames(1024, (0,) * 4, (0,) * 4, (512,) * 2)
    clone = copy.deepcopy(imu)
    assert clone.frames(1028, (5,) * 4, (5,) * 4, (5,) * 3) == \
        imu.frames(1028, (5,) * 4, (5,) * 4, (5,) * 3)


@pytest.mark.parametrize("junk", [bytes.fromhex("a55a037f0b20"),   # unknown TYPE, LEN 32
                                  bytes.fromhex("a55a03550b21"),   # LEN 33: impossible
                                  bytes.fromhex("a55a03ee0b20") + b"\x00\x13"])
def test_a_junk_header_does_not_swallow_the_stop_behind_it(junk):
    """Issue 24: a header of an unknown TYPE used to wait for its LEN + 8 bytes, and the
    STOP behind it (the host's last frame) waited with it: the kill acted through the
    100 ms timeout. Refused at the header, the STOP acts in the same step."""
    uc, h = UcBoard(), Host()
    uc.step(0, h(Arm()))
    uc.step(1, h(SpinCmd((90, 90, 90, 90))))
    out = uc.step(2, junk + h(Stop()))
    assert [s.state for s in statuses(out)] == [UcState.STOPPED_CMD]
