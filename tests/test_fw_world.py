"""The firmware world's pieces that need no simavr: cutting the boards' bytes into timed
chunks, the boards as their status frames tell them, and `--boards` on the command line
(bad values refused with a message, the firmware's fixed command timeout, a machine
without the AVR toolchain told what to install)."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from holofc.cli import main
from holofc.ground.client import UsageError
from holofc.ground.demo import SHARED_MACHINE_FAILSAFE, DemoConfig
from holofc.params import Params
from holofc.protocol.framing import Encoder, FrameDecoder, Link
from holofc.protocol.messages import ImuData, ImuStatus, UcState, UcStatus
from holofc.sim.lockstep import LockstepConfig, Transport
from holofc.sim.world import fw_build
from holofc.sim.world.emulate import EmulatorConfig
from holofc.sim.world.fw_world import FirmwareUcView, FirmwareWorld, _Chunker, make_world

BYTE_NS = 40_000   # 250000 baud, 10 bits


def _imu_frames(n: int) -> list[bytes]:
    enc = Encoder(Link.IMU_TO_HOST)
    out = []
    for k in range(n):
        out.append(enc.encode(ImuData((k % 1024,) * 4, (k % 256,) * 4, (512, 512, 512))))
        if k % 3 == 2:
            out.append(enc.encode(ImuStatus(1, 1, k, 0, 0, k)))
    return out


def _on_the_wire(frames: list[bytes], gap_ns: int = 4_000_000) -> tuple[bytes, list[int]]:
    """Frames back to back at 250000 baud, one frame every gap_ns; each byte's stop bit."""
    data, times = bytearray(), []
    t = 0
    for fr in frames:
        t += gap_ns
        for k in range(len(fr)):
            data.append(fr[k])
            times.append(t + (k + 1) * BYTE_NS)
    return bytes(data), times


def test_chunks_are_the_frames_dated_by_their_last_byte():
    frames = _imu_frames(9)
    data, times = _on_the_wire(frames)
    ch = _Chunker()
    out = []
    for lo in range(0, len(data), 7):   # in the pieces simavr hands over
        out += ch.feed(data[lo:lo + 7], times[lo:lo + 7])
    assert [d for _, d in out] == frames
    assert [t for t, _ in out] == [times[sum(map(len, frames[:k + 1])) - 1]
                                   for k in range(len(frames))]


def test_a_frame_cut_by_a_reset_goes_out_when_the_line_idles_and_costs_no_other():
    a, b = _imu_frames(2)[:2]
    cut = a[:9]                      # the board reset after 9 bytes
    data, times = _on_the_wire([cut, b])
    out = _Chunker().feed(data, times)
    assert b"".join(d for _, d in out) == data      # nothing lost, nothing added
    assert out[-1][1] == b                           # the next frame whole, at its end
    dec = FrameDecoder()
    assert [f.msg for d in (d for _, d in out) for f in dec.feed(d)] == \
        [FrameDecoder().feed(b)[0].msg]


@settings(max_examples=60, deadline=None)
@given(st.lists(st.one_of(st.sampled_from(_imu_frames(4)), st.binary(min_size=1, max_size=30)),
                min_size=1, max_size=12), st.integers(1, 40))
def test_any_byte_stream_comes_out_whole_and_in_order(pieces, cut):
    data, times = _on_the_wire(pieces, gap_ns=2_000_000)
    ch = _Chunker()
    out = []
    for lo in range(0, len(data), cut):
        out += ch.feed(data[lo:lo + cut], times[lo:lo + cut])
    # the last partial chunk waits for the line to go idle: an idle byte later it is out
    out += ch.feed(b"\x00", [times[-1] + 1_000_000])
    got = b"".join(d for _, d in out)
    assert got[:-1] == data and got[-1:] == b"\x00"
    assert [t for t, _ in out] == sorted(t for t, _ in out)


def test_uc_view_unwraps_the_u16_counters_and_counts_state_changes():
    v = FirmwareUcView()
    for st_, ok in ((0, 65530), (1, 3), (1, 9), (2, 9)):
        v.on_status(UcStatus(st_, 1, 1, 7, ok, 0, 1 if st_ == 2 else 0, 0))
    assert v.decoder.counters.ok == 65530 + 9 + 6 + 0      # 65530 -> 3 wrapped: + 9
    assert v.state == UcState.STOPPED_TIMEOUT and v.state_changes == 2 and v.timeouts == 1
    v.board_reset()                     # the board's counters restart at 0
    v.on_status(UcStatus(0, 8, 1, 0, 4, 0, 0, 0))
    assert v.decoder.counters.ok == 65545 + 4 and v.tx_frames == 5


# -- the command line and the configurations ------------------------------------------------
def test_boards_values_are_refused_with_a_message(capsys):
    with pytest.raises(SystemExit) as e:
        main(["emulate", "--imu-port", "/tmp/a", "--uc-port", "/tmp/b", "--boards", "simavr"])
    assert e.value.code == 2 and "invalid choice: 'simavr'" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        main(["demo", "--lockstep", "--boards", "avr"])
    assert e.value.code == 2 and "--boards" in capsys.readouterr().err
    with pytest.raises(ValueError, match="boards 'x'"):
        LockstepConfig(boards="x")
    with pytest.raises(ValueError, match="boards = 'x'"):
        EmulatorConfig("/tmp/a", "/tmp/b", boards="x")
    with pytest.raises(ValueError, match="boards 'x'"):
        make_world("x", Params())


def test_the_firmware_keeps_its_own_command_timeout(capsys):
    with pytest.raises(ValueError, match="UC_CMD_TIMEOUT_MS"):
        EmulatorConfig("/tmp/a", "/tmp/b", boards="firmware", uc_cmd_timeout_ms=300)
    with pytest.raises(ValueError, match="UC_CMD_TIMEOUT_MS"):
        FirmwareWorld(Params(), uc_cmd_timeout_ms=300)    # refused before simavr is touched
    with pytest.raises(ValueError, match="simavr times the bytes"):
        LockstepConfig(boards="firmware", transport=Transport.UART)
    assert main(["demo", "--lockstep", "--boards", "firmware", "--failsafe",
                 "uc_board_timeout_s=0.3"]) == 2
    assert "UC_CMD_TIMEOUT_MS" in capsys.readouterr().err
    with pytest.raises(UsageError, match="UC_CMD_TIMEOUT_MS"):
        DemoConfig(boards="firmware", failsafe={"uc_board_timeout_s": 0.3})


def test_the_demo_on_the_firmware_widens_no_uc_timeout_on_a_shared_machine():
    fw = DemoConfig(boards="firmware", shared_machine=True)
    assert fw.emulator_args == ("--boards", "firmware")
    assert "uc_timeout_s" not in fw.daemon_failsafe
    assert "uc_board_timeout_s" not in fw.daemon_failsafe
    assert fw.daemon_failsafe["overrun_ticks"] == SHARED_MACHINE_FAILSAFE["overrun_ticks"]
    py = DemoConfig(shared_machine=True)
    assert py.emulator_args == ("--uc-timeout-ms", "300")
    assert py.daemon_failsafe == SHARED_MACHINE_FAILSAFE


def test_without_the_avr_toolchain_boards_firmware_says_what_to_install(monkeypatch, capsys):
    monkeypatch.setattr(fw_build, "missing", lambda target: ["avr-gcc", "libsimavr-dev"])
    with pytest.raises(fw_build.FirmwareUnavailableError, match="avr-gcc, libsimavr-dev"):
        FirmwareWorld(Params())
    assert main(["demo", "--lockstep", "--boards", "firmware", "--scenario", "hover"]) == 1
    err = capsys.readouterr().err
    assert "--boards firmware" in err and "apt-get install gcc-avr" in err
    assert main(["emulate", "--imu-port", "/tmp/holofc-t-imu", "--uc-port", "/tmp/holofc-t-uc",
                 "--boards", "firmware", "--zenoh-listen", "tcp/127.0.0.1:0"]) == 1
    assert "avr-gcc" in capsys.readouterr().err


def test_boards_and_realism_go_together_to_the_emulator_and_the_lockstep_flight():
    cfg = DemoConfig(boards="firmware", realism="paper-sim")
    args = cfg.emulator_args
    assert args[:2] == ("--boards", "firmware") and "--realism" in args
    assert args[args.index("--realism") + 1] == "paper-sim"
    ls = LockstepConfig(boards="firmware", realism="flight")
    d = ls.as_dict()
    assert d["boards"] == "firmware" and d["realism"] == "flight"
    em = EmulatorConfig("/tmp/imu", "/tmp/uc", boards="firmware", realism="flight")
    assert em.boards == "firmware" and em.realism == "flight"
