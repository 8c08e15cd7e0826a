"""`holofc emulate` from the outside, as the daemon sees it.

The emulator runs as a subprocess (the real command line); this test process
plays the daemon: it opens the two published ptys with pyserial exactly as
the daemon does (serial.Serial(path, 250000, timeout=0)), decodes with
FrameDecoder, and holds the Zenoh session that listens on an ephemeral loopback
port, which the emulator connects to (the deployed topology: the daemon
listens, the emulator and the ground tools connect; docs/zenoh_api.md).

Three emulator runs: a clean one (rates, contents, arm semantics, timeout,
STOP latch, tilt path, mocap/truth/status), one with the scheduled faults, one
with random corruption and drops. Plus one in-process run of EmulatedBoards
with the io package's SerialLink, the way the daemon will wire it.
"""

from __future__ import annotations

import asyncio
import json
import math
import os
import signal
import socket
import subprocess
import sys
import time

import numpy as np
import pytest
import serial

from holofc.io.zenoh_session import make_config, open_session
from holofc.params import Params
from holofc.protocol import mocap
from holofc.protocol.framing import Encoder, FrameDecoder, Link
from holofc.protocol.messages import (
    Arm,
    Disarm,
    ImuData,
    ImuStatus,
    SpinCmd,
    Stop,
    TiltCmd,
    UcState,
    UcStatus,
)
from holofc.protocol.scales import ALPHA_LSB_RAD, alpha_rad_to_code
from holofc.sim.world.emu_boards import RESET_PORF, RESET_WDRF
from holofc.sim.world.emulate import (
    EmulatedBoards,
    EmulatorConfig,
    decode_truth,
    status_key,
    truth_key,
)

pytestmark = pytest.mark.integration

VEHICLE = "emutest"
# 112 * 4 = 448 rad/s: the 8-bit code just under hover (w_rest = 449.85 rad/s), so the
# vehicle spins up to hover speed and stays on the ground.
HOVER_CODE = 112
MOTOR_TAU_S = Params().actuators.motor_tau_s
TICK_S = 0.002
# Times measured here include this process's own wake-up: on a loaded machine it can be
# late by several ms (the emulator's own schedule is checked exactly where it can be).
HOST_SLACK_S = 0.010


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Ground:
    """The test's Zenoh session (the daemon's role: it listens), recording what arrives."""

    def __init__(self):
        self.port = free_port()
        self.session = open_session(make_config(listen=f"tcp/127.0.0.1:{self.port}"))
        self.mocap: list[tuple[int, bytes]] = []   # (arrival monotonic ns, payload)
        self.truth: list[tuple[int, bytes]] = []
        self.status: list[tuple[int, bytes]] = []
        for key, sink in ((mocap.key(VEHICLE), self.mocap), (truth_key(VEHICLE), self.truth),
                          (status_key(VEHICLE), self.status)):
            self.session.declare_subscriber(
                key, lambda s, sink=sink: sink.append((time.monotonic_ns(),
                                                       s.payload.to_bytes())))

    @property
    def endpoint(self) -> str:
        return f"tcp/127.0.0.1:{self.port}"

    def start_ns(self) -> int:
        """CLOCK_MONOTONIC of the emulator's t = 0, from its truth samples."""
        tr = decode_truth(self.truth[-1][1])
        return tr.t_ns - round(tr.t_emu_s * 1e9)

    def close(self):
        self.session.close()


class Emulator:
    """`holofc emulate` in a subprocess, connecting to the test's Zenoh session."""

    def __init__(self, tmp_path, ground: Ground, *extra: str):
        self.imu_path = str(tmp_path / "dev" / "imu")
        self.uc_path = str(tmp_path / "dev" / "uc")
        cmd = [sys.executable, "-m", "holofc.cli", "emulate", "--imu-port", self.imu_path,
               "--uc-port", self.uc_path, "--vehicle", VEHICLE, "--zenoh-connect",
               ground.endpoint, "--status-json", "--seed", "1", *extra]
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                     text=True)
        deadline = time.monotonic() + 30
        while not (os.path.exists(self.imu_path) and os.path.exists(self.uc_path)):
            if self.proc.poll() is not None:
                raise AssertionError(f"emulator exited: {self.proc.communicate()[1]}")
            if time.monotonic() > deadline:
                self.proc.kill()
                raise AssertionError("emulator did not publish its ports in 30 s")
            time.sleep(0.01)

    def finish(self, terminate: bool = True, timeout_s: float = 30) -> dict:
        """SIGTERM (or wait for --duration), then the --status-json summary."""
        if terminate:
            self.proc.send_signal(signal.SIGTERM)
        out, err = self.proc.communicate(timeout=timeout_s)
        assert self.proc.returncode == 0, err
        self.stderr = err
        return json.loads(out)


class Host:
    """The daemon's side of both links: pyserial as the daemon opens them, pure decoders."""

    def __init__(self, emu: Emulator):
        self.imu = serial.Serial(emu.imu_path, 250000, timeout=0)
        self.uc = serial.Serial(emu.uc_path, 250000, timeout=0)
        self.imu_dec, self.uc_dec = FrameDecoder(), FrameDecoder()
        self.enc = Encoder(Link.HOST_TO_UC)
        self.imu_frames: list = []   # (arrival ns, Frame, garbage_bytes, lost) after the frame
        self.uc_frames: list = []    # (arrival ns, Frame)

    def close(self):
        self.imu.close()
        self.uc.close()

    def pump(self) -> None:
        t = time.monotonic_ns()
        try:
            data = self.imu.read(65536)
            data_uc = self.uc.read(65536)
        except serial.SerialException:  # the emulator has exited: its ptys hung up
            return
        if data:
            c = self.imu_dec.counters
            for f in self.imu_dec.feed(data):
                self.imu_frames.append((t, f, c.garbage_bytes, c.lost))
        if data_uc:
            for f in self.uc_dec.feed(data_uc):
                self.uc_frames.append((t, f))

    def send(self, msg, corrupt: bool = False) -> int:
        frame = bytearray(self.enc.encode(msg))
        if corrupt:
            frame[-1] ^= 0x10  # CRC byte: the board's decoder must refuse the frame
        try:
            self.uc.write(frame)
        except serial.SerialException:  # the emulator has exited
            pass
        return time.monotonic_ns()

    def run(self, seconds: float, spin=None, tilt=None, corrupt_spin=False,
            until=None) -> int | None:
        """Pump for `seconds`, sending SPIN_CMD at 250 Hz and TILT_CMD at 55 Hz if given.

        until(self) -> bool ends early; returns the send time of the last SPIN_CMD.
        """
        t_end = time.monotonic() + seconds
        next_spin = next_tilt = time.monotonic()
        last_spin_ns = None
        while time.monotonic() < t_end:
            now = time.monotonic()
            if spin is not None and now >= next_spin:
                last_spin_ns = self.send(SpinCmd(spin), corrupt=corrupt_spin)
                next_spin += 0.004
            if tilt is not None and now >= next_tilt:
                self.send(TiltCmd(tilt))
                next_tilt += 1 / 55
            self.pump()
            if until is not None and until(self):
                break
            time.sleep(0.0002)
        return last_spin_ns

    def uc_state(self) -> UcState | None:
        st = [f.msg for _, f in self.uc_frames if isinstance(f.msg, UcStatus)]
        return UcState(st[-1].state) if st else None

    def wait_uc_state(self, state: UcState, timeout_s: float, since: int = 0) -> int:
        """Arrival time of the first UC_STATUS with `state` after index `since`."""
        def hit(h):
            return any(isinstance(f.msg, UcStatus) and f.msg.state == state
                       for _, f in h.uc_frames[since:])
        self.run(timeout_s, until=hit)
        for t, f in self.uc_frames[since:]:
            if isinstance(f.msg, UcStatus) and f.msg.state == state:
                return t
        raise AssertionError(f"no UC_STATUS {state.name} within {timeout_s} s "
                             f"(last state {self.uc_state()})")

    def to_disarmed(self) -> None:
        """A known start: ARM leaves every state, DISARM then stops the motors."""
        n = len(self.uc_frames)
        self.send(Arm())
        self.send(Disarm())
        self.wait_uc_state(UcState.DISARMED, 0.5, since=n)

    def imu_data(self, since_ns: int = 0) -> list:
        return [(t, f) for t, f, _, _ in self.imu_frames
                if t >= since_ns and isinstance(f.msg, ImuData)]


# -- the clean run --------------------------------------------------------------------------
@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    ground = Ground()
    emu = Emulator(tmp_path_factory.mktemp("clean"), ground, "--start-p", "0.5,-0.25,0")
    host = Host(emu)
    host.run(0.3)  # the links settle; Zenoh connects
    yield emu, host, ground
    host.close()
    ground.close()
    if emu.proc.poll() is None:
        emu.proc.kill()


def test_imu_data_at_250_hz_and_status_at_10_hz(clean):
    """The rates on the board's own clock (IMU_STATUS's uptime_ms and frames_sent), which
    a stall of this machine cannot change; the wall-clock rates are printed."""
    emu, host, ground = clean

    def emu_missed() -> int:   # the emulator's own count of 2 ms steps it skipped
        return int(json.loads(ground.status[-1][1]).get("missed_ticks", 0)) \
            if ground.status else 0
    missed0 = emu_missed()
    t0 = time.monotonic_ns()

    def statuses():   # (index in the frame stream, arrival, message)
        return [(i, t, f.msg) for i, (t, f, _, _) in enumerate(host.imu_frames)
                if t >= t0 and isinstance(f.msg, ImuStatus)]
    # 2 s, and on a stalled machine until the board has counted >= 1.5 s (30 s at most)
    host.run(2.0)
    host.run(28.0, until=lambda h: len(statuses()) >= 16)
    t1 = time.monotonic_ns()
    st = statuses()
    assert len(st) >= 16, f"{len(st)} IMU_STATUS in {(t1 - t0) * 1e-9:.1f} s"
    (ia, ta, sa), (ib, tb, sb) = st[0], st[-1]
    up_s = (sb.uptime_ms - sa.uptime_ms) * 1e-3
    # the frames after the first status up to the last (frames_sent counts those before a
    # status, the status itself excluded), in stream order: one read may hold several
    between = host.imu_frames[ia + 1:ib]
    data = [t for t, f, _, _ in between if isinstance(f.msg, ImuData)]
    n_sta = len(st) - 1
    print(f"board clock: IMU_DATA {len(data) / up_s:.1f} Hz, IMU_STATUS {n_sta / up_s:.1f} Hz "
          f"over {up_s:.2f} s; wall clock: {len(data) / ((tb - ta) * 1e-9):.1f} Hz over "
          f"{(tb - ta) * 1e-9:.2f} s")
    # every frame the board counted between the two statuses arrived (data + statuses)
    assert (sb.frames_sent - sa.frames_sent) & 0xFFFF == len(between) + 1
    assert len(between) == len(data) + n_sta - 1
    n_st0 = len(ground.status)
    host.run(1.5, until=lambda h: len(ground.status) > n_st0)   # the next 1 Hz status
    missed = emu_missed() - missed0
    print(f"the emulator skipped {missed} steps meanwhile")
    # one frame each way at the two ends; a stalled emulator skips 2 ms steps (the board's
    # uptime goes on), each costing at most one frame
    assert -2 - missed <= len(data) - 250 * up_s <= 2
    assert -1 - missed <= n_sta - 10 * up_s <= 1
    c = host.imu_dec.counters
    assert c.crc_errors == 0 and c.lost == 0 and c.garbage_bytes == 0
    assert sb.reset_cause == RESET_PORF and sb.fw_version == 1 and sb.uptime_ms > 1000
    # UC_STATUS at 10 Hz too, on the same emulated clock (its arrivals between the two
    # IMU statuses: the other pty, so one more or less at each end)
    ucs = [t for t, f in host.uc_frames if ta < t < tb]
    assert abs(len(ucs) - 10 * up_s) <= 2


def test_frames_agree_with_the_plant_at_rest(clean):
    _, host, ground = clean
    host.to_disarmed()
    t0 = time.monotonic_ns()
    host.run(0.3)
    frames = [f.msg for _, f in host.imu_data(t0)]
    alpha = np.array([m.alpha_code for m in frames])
    assert abs(alpha.mean() - 512) < 1.0 and np.all(np.abs(alpha - 512) <= 8)  # pot noise
    assert np.all(np.array([m.spin_code for m in frames]) == 0)
    gyro = np.array([m.gyro_code for m in frames])
    assert np.all(np.abs(gyro - 512) <= 2)  # at rest: noise below 1 LSB (0.81 deg/s)
    tr = decode_truth(ground.truth[-1][1])
    assert tr.on_ground and tr.uc_state == UcState.DISARMED
    assert tr.p_W == pytest.approx((0.5, -0.25, 0.0))
    assert tr.q_WB == pytest.approx((1, 0, 0, 0)) and tr.alpha_rad == pytest.approx((0,) * 4)


def test_arm_and_spin_reach_the_command_within_the_motor_time_constant(clean):
    _, host, ground = clean
    host.to_disarmed()
    n = len(host.uc_frames)
    host.send(Arm())
    host.wait_uc_state(UcState.ARMED, 0.2, since=n)
    t_cmd = time.monotonic_ns()

    def settled(h) -> bool:   # the last 20 IMU frames (80 ms) at the command
        fr = h.imu_data(t_cmd)
        return len(fr) >= 100 and all(np.all(np.abs(np.array(f.msg.spin_code) - HOVER_CODE)
                                              <= 2) for _, f in fr[-20:])
    # 0.4 s, and on a stalled machine until the spins have settled (3 s at most)
    host.run(0.4, spin=(HOVER_CODE,) * 4)
    host.run(3.0, spin=(HOVER_CODE,) * 4, until=settled)
    frames = host.imu_data(t_cmd)
    t63 = next(t for t, f in frames if min(f.msg.spin_code) >= 0.632 * HOVER_CODE)
    rise_s = (t63 - t_cmd) / 1e9
    # a stall of the host or the emulator (an IMU frame arriving > 3 periods after the
    # one before it, up to the 63 % point) stretches the rise: then it is reported only
    gaps = np.diff([t for t, _ in frames if t <= t63] or [t_cmd]) / 1e9
    stalled = gaps.size > 0 and gaps.max() > 0.012
    print(f"spin 0 -> {HOVER_CODE * 4} rad/s: 63 % after {rise_s * 1e3:.1f} ms "
          f"(tau {MOTOR_TAU_S * 1e3:.0f} ms + BL-Ctrl write <= 4 ms + IMU period 4 ms)"
          + (f"; stalled (a {gaps.max() * 1e3:.0f} ms gap): not judged" if stalled else ""))
    if not stalled:
        assert 0.5 * MOTOR_TAU_S <= rise_s <= MOTOR_TAU_S + 0.008 + HOST_SLACK_S
    assert settled(host)
    assert host.uc_state() == UcState.ARMED
    tr = decode_truth(ground.truth[-1][1])
    assert tr.uc_state == UcState.ARMED and tr.on_ground
    assert np.abs(tr.wbar_rad_s) == pytest.approx([HOVER_CODE * 4.0] * 4, abs=1.0)
    assert tr.wbar_rad_s[1] < 0 < tr.wbar_rad_s[0]  # props 2 and 4 spin negative


def _timeout_once(host, corrupt: bool) -> float:
    host.to_disarmed()
    n = len(host.uc_frames)
    host.send(Arm())
    host.wait_uc_state(UcState.ARMED, 0.2, since=n)
    last_good = host.run(0.2, spin=(60,) * 4)
    n = len(host.uc_frames)
    if corrupt:  # keep the line busy, with frames that all fail their CRC
        host.run(0.25, spin=(60,) * 4, corrupt_spin=True,
                 until=lambda h: h.uc_state() == UcState.STOPPED_TIMEOUT)
    t_stop = host.wait_uc_state(UcState.STOPPED_TIMEOUT, 0.3, since=n)
    return (t_stop - last_good) / 1e9


# Load makes a measured timeout late, never early: either this reader wakes late, or the
# emulator does (its board then times out on time in emulated time, but the status
# reaches the wire after the catch-up). So: never early, and on time in most attempts.
TIMEOUT_MAX_S = 0.100 + 2 * TICK_S + HOST_SLACK_S


def test_no_spin_cmd_stops_the_motors_after_100_ms(clean):
    _, host, _ = clean
    dts = [_timeout_once(host, corrupt=False) for _ in range(3)]
    print("timeout after the last SPIN_CMD: " + ", ".join(f"{d * 1e3:.1f}" for d in dts) + " ms")
    assert min(dts) >= 0.099
    assert sorted(dts)[1] <= TIMEOUT_MAX_S


def test_only_corrupted_frames_time_out_too(clean):
    _, host, _ = clean
    before = [f.msg for _, f in host.uc_frames if isinstance(f.msg, UcStatus)][-1]
    dts = []
    while len(dts) < 3 and (not dts or dts[-1] > TIMEOUT_MAX_S):
        dts.append(_timeout_once(host, corrupt=True))
    print("timeout with only corrupted SPIN_CMDs arriving: "
          + ", ".join(f"{d * 1e3:.1f}" for d in dts) + " ms")
    assert min(dts) >= 0.099 and dts[-1] <= TIMEOUT_MAX_S
    host.run(0.15)  # the next periodic status carries the counters
    after = [f.msg for _, f in host.uc_frames if isinstance(f.msg, UcStatus)][-1]
    assert after.rx_crc_errors - before.rx_crc_errors >= 20  # ~25 bad frames in 100 ms
    assert after.timeouts >= before.timeouts + 1


def test_stop_latches_until_arm(clean):
    _, host, _ = clean
    host.to_disarmed()
    n = len(host.uc_frames)
    host.send(Arm())
    host.wait_uc_state(UcState.ARMED, 0.2, since=n)
    host.run(0.1, spin=(80,) * 4)
    n = len(host.uc_frames)
    t_stop = host.send(Stop())
    t_st = host.wait_uc_state(UcState.STOPPED_CMD, 0.1, since=n)
    assert (t_st - t_stop) / 1e9 < 2 * TICK_S + HOST_SLACK_S  # status on the change
    host.send(Disarm())
    t0 = time.monotonic_ns()
    host.run(0.4, spin=(80,) * 4)  # neither DISARM nor SPIN_CMD nor time leave STOPPED_CMD
    assert host.uc_state() == UcState.STOPPED_CMD
    late = host.imu_data(t0 + 300_000_000)  # 10 time constants after STOP
    assert late and all(max(f.msg.spin_code) == 0 for _, f in late)  # spun down
    n = len(host.uc_frames)
    host.send(Arm())
    host.wait_uc_state(UcState.ARMED, 0.1, since=n)
    host.to_disarmed()


def test_tilt_command_reaches_the_servos_after_the_transport_delay(clean):
    _, host, _ = clean
    host.to_disarmed()
    target = 0.3
    code, _ = alpha_rad_to_code(target)
    t_cmd = time.monotonic_ns()
    host.run(1.0, tilt=(code,) * 4)
    frames = host.imu_data(t_cmd)
    t_move = next(t for t, f in frames if min(f.msg.alpha_code) >= 512 + 10)
    delay_s = (t_move - t_cmd) / 1e9
    print(f"tilt step 0 -> {target} rad: first visible motion after {delay_s * 1e3:.1f} ms")
    assert 0.018 <= delay_s <= 0.080
    last = np.array([f.msg.alpha_code for _, f in frames[-25:]]).mean(axis=0)
    assert np.all(np.abs(last - code) <= 2.5)  # pot noise averaged
    host.run(0.6, tilt=(512,) * 4)  # back to level for the other tests


def test_mocap_truth_and_status_on_zenoh(clean):
    """The rates are judged on the emulator's own stamps and sequence numbers, which a
    stalled machine cannot change; what arrives in a wall-clock window and how old it is
    on arrival are printed, not asserted (a stall of the VM moves them)."""
    _, host, ground = clean
    n_m, n_t, n_s = len(ground.mocap), len(ground.truth), len(ground.status)
    t0 = time.monotonic()
    # at least 1 s of poses and two status messages (1 Hz), however slow the machine is
    host.run(20.0, until=lambda h: len(ground.mocap) - n_m >= 200
             and len(ground.status) - n_s >= 2)
    wall_s = time.monotonic() - t0
    m, t, s = ground.mocap[n_m:], ground.truth[n_t:], ground.status[n_s:]
    print(f"zenoh in {wall_s:.2f} s: {len(m)} poses, {len(t)} truth, {len(s)} status")
    assert len(m) >= 200 and len(s) >= 2, "the emulator stopped publishing"
    poses = [mocap.decode(p) for _, p in m]
    assert all(p.valid for p in poses)
    seq = np.array([p.seq for p in poses])
    stamp_ns = np.array([p.t_ns for p in poses])
    dseq = np.diff(seq)
    assert np.all(dseq >= 1)  # in order; a sample dropped under load leaves a gap
    # 200 Hz on the emulator's clock: a sequence step is 5 ms of its capture stamps on
    # average (each stamp falls on the 2 ms tick of the world: steps of 4 and 6 ms)
    assert (stamp_ns[-1] - stamp_ns[0]) / (seq[-1] - seq[0]) == pytest.approx(5e6, rel=0.01)
    # truth at 50 Hz on the emulated time, over the span the poses cover
    t_emu = np.array([decode_truth(p).t_emu_s for _, p in t])
    span = t_emu[(t_emu >= (stamp_ns[0] - ground.start_ns()) / 1e9)
                 & (t_emu <= (stamp_ns[-1] - ground.start_ns()) / 1e9)]
    assert np.median(np.diff(t_emu)) == pytest.approx(0.02, rel=0.02) and len(span) >= 40
    ages_ms = np.array([(ta - p.t_ns) / 1e6 for (ta, _), p in zip(m, poses, strict=True)])
    print(f"mocap age on arrival (same CLOCK_MONOTONIC): median {np.median(ages_ms):.2f} ms, "
          f"max {ages_ms.max():.2f} ms; {int(np.sum(dseq > 1))} gaps in seq")
    assert np.all(ages_ms > 0)  # stamped before it arrived: one clock
    p = np.array([q.p_W for q in poses])
    assert np.allclose(p.mean(axis=0), (0.5, -0.25, 0.0), atol=2e-4)  # 0.2 mm noise
    st = json.loads(s[-1][1])
    assert st["vehicle"] == VEHICLE and st["p_W"] == pytest.approx([0.5, -0.25, 0.0])
    assert st["uc_state"] in {x.name for x in UcState} and len(st["q_WB"]) == 4
    assert st["readers"] == {"imu": True, "uc": True}


def test_sigterm_ends_cleanly_with_a_summary(clean):
    emu, host, _ = clean
    s = emu.finish()
    assert not os.path.lexists(emu.imu_path) and not os.path.lexists(emu.uc_path)
    assert s["uc"]["timeouts"] >= 4 and s["uc"]["decoder"]["crc_errors"] >= 20
    assert s["imu"]["data_rate_hz"] == pytest.approx(250.0, rel=0.01)
    assert s["ticks"]["errors"] == 0
    assert s["plant"]["p_W"] == pytest.approx([0.5, -0.25, 0.0])
    for key in ("wakeups", "missed", "late_wakeups", "cost_us", "max_lateness_us"):
        assert key in s["ticks"]
    c = s["ticks"]["cost_us"]
    print(f"emulator tick cost p50 {c['p50']:.0f} us p99 {c['p99']:.0f} us, "
          f"missed ticks {s['ticks']['missed']} in {s['emulated_s']:.1f} s")


# -- scheduled faults -----------------------------------------------------------------------
T_GARBAGE, N_GARBAGE = 3.0, 300
T_STALL, D_STALL = 3.6, 0.3
T_RESET = 4.5
T_DROPOUT, D_DROPOUT = 4.0, 0.5
T_STUCK = 2.0
T_END = 6.5


@pytest.fixture(scope="module")
def faulty(tmp_path_factory):
    ground = Ground()
    emu = Emulator(tmp_path_factory.mktemp("faults"), ground, "--duration", str(T_END),
                   "--garbage-burst", f"{T_GARBAGE}:{N_GARBAGE}",
                   "--stall", f"{T_STALL}:{D_STALL}", "--imu-reset", str(T_RESET),
                   "--mocap-dropout", f"{T_DROPOUT}:{D_DROPOUT}",
                   "--stuck-servo", f"1:{T_STUCK}")
    host = Host(emu)
    host.run(0.3)
    while not ground.truth:
        host.run(0.05)
    start_ns = ground.start_ns()
    code, _ = alpha_rad_to_code(0.4)
    # tilt commands only after servo 1 is stuck (it keeps 0)
    host.run(T_STUCK + 0.3 - (time.monotonic_ns() - start_ns) / 1e9)
    while emu.proc.poll() is None:
        host.run(0.05, tilt=(code,) * 4)
    host.run(0.05)
    summary = emu.finish(terminate=False)
    host.close()
    ground.close()
    return host, ground, summary, start_ns, code


def _emu_t(ns: int, start_ns: int) -> float:
    return (ns - start_ns) / 1e9


def test_garbage_burst_then_resync_within_one_frame(faulty):
    host, _, s, start_ns, _ = faulty
    frames = host.imu_frames
    i = next(k for k, (_, _, g, _) in enumerate(frames) if g > 0)
    t, f, g, lost = frames[i]
    _, prev, _, lost_prev = frames[i - 1]
    assert abs(_emu_t(t, start_ns) - T_GARBAGE) < 0.1
    assert f.seq == (prev.seq + 1) & 0xFF and lost == lost_prev  # the next frame survived
    assert host.imu_dec.counters.garbage_bytes == N_GARBAGE == s["faults"]["injected"][
        "garbage_bytes"]
    assert host.imu_dec.counters.crc_errors == 0 or host.imu_dec.counters.resyncs >= 1


def test_stall_is_a_gap_and_the_board_kept_counting(faulty):
    host, _, s, start_ns, _ = faulty
    data = [(t, f) for t, f, _, _ in host.imu_frames if isinstance(f.msg, ImuData)]
    gaps = [(data[k + 1][0] - data[k][0], k) for k in range(len(data) - 1)]
    gap_ns, k = max(gaps)
    # the gap as this host's reader saw it: a stall of the machine moves its ends, so it
    # is printed and only bounded loosely; the board's SEQ and counters below are exact
    print(f"\nIMU stall of {D_STALL} s seen by the host as a {gap_ns / 1e9:.4f} s gap "
          f"(tolerance on a quiet machine {0.01 + HOST_SLACK_S} s)")
    assert D_STALL / 2 < gap_ns / 1e9 < D_STALL + 1.0
    # when: by the board's own count (250 Hz frames before the gap), not this host's
    # clock, which a stalled machine moves by seconds (2.6 s seen under load)
    t_board_s = (data[k][1].seq - data[0][1].seq) % 256 / 250.0 + 256 / 250.0 * (
        sum(1 for j in range(k) if data[j + 1][1].seq < data[j][1].seq))
    print(f"stall began at {t_board_s:.3f} s of the board's frames after the first one "
          f"(host clock {_emu_t(data[k][0], start_ns):.3f} s after start; injected at "
          f"{T_STALL} s)")
    # (its frames from the first one read, near the start; the seq also counts the
    # IMU_STATUS frames, hence the loose bound)
    assert abs(t_board_s - T_STALL) < 0.5
    stalled = s["faults"]["injected"]["imu_frames_stalled"]
    assert abs(stalled - (D_STALL * 250 + 3)) <= 2  # IMU_DATA and IMU_STATUS not sent
    assert (data[k + 1][1].seq - data[k][1].seq - 1) % 256 == stalled


def test_imu_reset_shows_reset_cause_and_sequence_restart(faulty):
    host, _, s, start_ns, _ = faulty
    stats = [(t, f) for t, f, _, _ in host.imu_frames if isinstance(f.msg, ImuStatus)]
    k = next(i for i, (_, f) in enumerate(stats) if f.msg.reset_cause == RESET_WDRF)
    assert all(f.msg.reset_cause == RESET_PORF for _, f in stats[:k])
    t_reset, st = stats[k]
    assert st.seq == 1 and st.msg.uptime_ms == 4 and st.msg.frames_sent == 1
    idx = next(i for i, (t, f, _, _) in enumerate(host.imu_frames) if t == t_reset
               and f.seq == 0)
    t_before = host.imu_frames[idx - 1][0]
    gap_ms = (host.imu_frames[idx][0] - t_before) / 1e6
    print(f"IMU reset: silent {gap_ms:.1f} ms (up to 4 ms since the last frame, 30 ms watchdog, "
          "1 ms boot on the 2 ms tick, 4 ms to the first frame)")
    assert 30 <= gap_ms <= 40 + HOST_SLACK_S * 1e3
    assert abs(_emu_t(t_before, start_ns) - T_RESET) < 0.1
    assert s["faults"]["injected"]["imu_resets"] == 1


def test_mocap_dropout_is_a_gap_of_samples(faulty):
    """The dropout is the one gap in the poses' capture times that their SEQ does not
    explain. A suppressed pose is not published and takes no SEQ; one Zenoh dropped (the
    publisher drops rather than block the tick, and a starved machine makes it drop runs
    of them) is a SEQ skipped, 5 ms a pose (4 or 6 on the 2 ms tick)."""
    _, ground, s, start_ns, _ = faulty
    poses = [mocap.decode(p) for _, p in ground.mocap]
    t = np.array([p.t_ns for p in poses], dtype=np.int64)
    seq = np.array([p.seq for p in poses], dtype=np.int64)
    gaps = np.diff(t) / 1e9
    dseq = np.diff(seq)
    assert np.all(dseq >= 1), "poses out of order or repeated"
    unexplained = gaps - 0.005 * dseq          # what the SEQ numbers do not account for
    k = int(np.argmax(unexplained))
    assert abs(unexplained[k] - D_DROPOUT) < 0.01 + 0.001 * dseq[k]
    assert abs(_emu_t(int(t[k]), start_ns) - T_DROPOUT) < 0.01
    others = np.delete(unexplained, k)
    assert np.all(np.abs(others) <= 0.001 * np.delete(dseq, k) + 0.0011), others.max()
    lost = int(np.sum(dseq - 1))
    print(f"mocap: {len(poses)} poses received, {lost} lost in transport")
    assert abs(s["faults"]["injected"]["mocap_samples_suppressed"] - 100) <= 1


def test_stuck_servo_does_not_follow(faulty):
    host, _, s, start_ns, code = faulty
    late = [f.msg.alpha_code for t, f in host.imu_data()
            if _emu_t(t, start_ns) > T_END - 1.0]
    a = np.array(late).mean(axis=0)
    print(f"alpha codes after 0.4 rad commanded, servo 1 stuck: {np.round(a, 1)}")
    assert abs(a[0] - 512) <= 2.5  # servo 1 stuck before the first tilt command
    assert np.all(np.abs(a[1:] - code) <= 2.5)
    assert s["faults"]["injected"]["servos_stuck"] == [1]
    assert s["plant"]["alpha_rad"][0] == pytest.approx(0.0, abs=2 * ALPHA_LSB_RAD)


# -- random corruption and drops ------------------------------------------------------------
CORRUPT, DROP = 0.02, 0.05


def test_corruption_and_drops_are_counted_by_the_host(tmp_path):
    ground = Ground()
    emu = Emulator(tmp_path, ground, "--duration", "4", "--corrupt-rate", str(CORRUPT),
                   "--drop-rate", str(DROP))
    host = Host(emu)
    while emu.proc.poll() is None:  # the host keeps the uC link busy too
        host.run(0.05, spin=(0, 0, 0, 0))
    host.run(0.05)
    s = emu.finish(terminate=False)
    host.close()
    ground.close()
    c = host.imu_dec.counters
    seen = c.ok + c.lost
    # IMU_DATA is 21 bytes: P(frame intact) = (1 - p)^21, and independently not dropped
    expect = 1.0 - (1.0 - DROP) * (1.0 - CORRUPT) ** 21
    frac = c.lost / seen
    sigma = math.sqrt(expect * (1 - expect) / seen)
    inj = s["faults"]["injected"]
    print(f"IMU link: {seen} frames, lost {c.lost} ({frac:.3f}, expected {expect:.3f}), "
          f"crc errors {c.crc_errors}; emulator dropped {inj['imu_frames_dropped']}, "
          f"corrupted {inj['imu_frames_corrupted']}")
    assert abs(frac - expect) < 4.5 * sigma
    assert c.crc_errors + c.bad_length + c.oversize + c.version_mismatch > 0.5 * (
        inj["imu_frames_corrupted"] - 10)
    assert c.lost <= inj["imu_frames_dropped"] + inj["imu_frames_corrupted"] + 2
    # host -> uC: the board's decoder sees the flipped bits
    assert s["uc"]["decoder"]["crc_errors"] > 0 and inj["uc_rx_bytes_corrupted"] > 0
    # uC -> host: UC_STATUS damaged on the way back
    u = host.uc_dec.counters
    assert inj["uc_tx_frames_corrupted"] > 0
    assert u.crc_errors + u.bad_length + u.oversize + u.version_mismatch + u.lost > 0


# -- in-process, wired like the daemon --------------------------------------------------------
def test_in_process_with_serial_link(tmp_path):
    """EmulatedBoards in the test's own asyncio loop; SerialLink reads the ptys."""
    from holofc.io.serial_link import SerialLink
    from holofc.io.timer import PeriodicTimer

    port = free_port()
    listener = open_session(make_config(listen=f"tcp/127.0.0.1:{port}"))
    # the board's command timeout at its widest: what is tested is that every SPIN_CMD
    # reaches the board, and a machine that stalls the loop for 100 ms (a clean-clone run
    # here did) would otherwise end the flight in STOPPED_TIMEOUT
    cfg = EmulatorConfig(imu_port=str(tmp_path / "imu"), uc_port=str(tmp_path / "uc"),
                         vehicle=VEHICLE, zenoh_connect=(f"tcp/127.0.0.1:{port}",),
                         duration_s=1.5, uc_cmd_timeout_ms=1000)
    imu_dec, uc_dec = FrameDecoder(), FrameDecoder()
    got = {"imu": [], "uc": []}

    async def main():
        emu = EmulatedBoards(Params(), cfg)
        emu.start()
        imu = SerialLink(cfg.imu_port, lambda d, t: got["imu"].extend(imu_dec.feed(d)))
        uc = SerialLink(cfg.uc_port, lambda d, t: got["uc"].extend(uc_dec.feed(d)))
        assert imu.start() and uc.start()
        enc = Encoder(Link.HOST_TO_UC)
        uc.write(enc.encode(Arm()))
        cmd = PeriodicTimer(0.004, lambda i, e, t: uc.write(enc.encode(SpinCmd((50,) * 4))))
        cmd.start()
        await emu.run()
        cmd.close()
        imu.close()
        uc.close()
        emu.close()
        return emu, cmd.wakeups

    try:
        emu, n_spin = asyncio.run(main())
    finally:
        listener.close()
    assert not os.path.lexists(cfg.imu_port) and not os.path.lexists(cfg.uc_port)
    s = emu.summary()
    # every SPIN_CMD written reached the board, bar those after its last read
    assert s["uc"]["state"] == "ARMED" and 0 <= n_spin + 1 - s["uc"]["decoder"]["ok"] <= 3
    assert s["uc"]["decoder"]["crc_errors"] == 0 and n_spin > 100
    n_data = sum(isinstance(f.msg, ImuData) for f in got["imu"])
    assert n_data >= 300 and imu_dec.counters.crc_errors == 0
    assert max(f.msg.spin_code[0] for f in got["imu"] if isinstance(f.msg, ImuData)) >= 49
    assert UcState.ARMED in {f.msg.state for f in got["uc"]}
    assert s["ticks"]["errors"] == 0 and s["mocap"]["published"] >= 250


# -- command line ---------------------------------------------------------------------------
@pytest.mark.parametrize("args,msg", [
    ((), "required"),
    (("--garbage-burst", "3"), "not of the form T:N"),
    (("--stall", "1:-2"), "duration -2 s is outside"),
    (("--stuck-servo", "0:1"), "servo 0 is outside [1, 4]"),
    (("--corrupt-rate", "2"), "outside [0, 1]"),
    (("--start-p", "1,2"), "X,Y,Z"),
    (("--start-p", "0,0,-1"), "below the ground"),
    (("--imu-reset", "abc"), "not a number"),
    (("--vehicle", "a/b"), "vehicle name"),
    (("--duration", "0"), "must be > 0"),
])
def test_bad_arguments_are_refused_with_a_message(args, msg, capsys, tmp_path):
    from holofc.cli import main

    base = ("--imu-port", str(tmp_path / "i"), "--uc-port", str(tmp_path / "u")) if args else ()
    with pytest.raises(SystemExit) as exc:
        main(["emulate", *base, *args])
    assert exc.value.code != 0
    err = capsys.readouterr().err + str(exc.value.code)
    assert msg in err
    assert not os.path.lexists(tmp_path / "i")
