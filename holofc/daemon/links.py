"""The flight core's three inputs/outputs, between bytes and SI: IMU link, uC link, mocap.

Each class is fed the bytes (serial reads, Zenoh payloads) with their arrival times by
the flight core (holofc.core.pipeline) and read by its tick; none of them reads a clock or
touches a port. All of them count what they refuse, by reason, and never raise on bad
input.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from holofc import native as _native_sel
from holofc.control.servo import Butterworth2
from holofc.protocol.framing import (
    Encoder,
    Link,
    as_decoder_in_use,
    as_python_decoder,
    native_codec,
    new_decoder,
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
from holofc.protocol.mocap import MocapDecodeError, MocapPose
from holofc.protocol.mocap import decode as decode_mocap
from holofc.protocol.ros2 import CDR_LE, mocap_from_cdr
from holofc.protocol.scales import (
    ALPHA_CODE_OFFSET,
    ALPHA_LSB_RAD,
    GYRO_CODE_ZERO,
    GYRO_LSB_RAD_S,
    SPIN_LSB_RAD_S,
    spin_cmd_payload,
    tilt_cmd_payload,
)
from holofc.slotstate import Slotted, get_state, set_state

__all__ = ["ImuInput", "UcLink", "MocapInput", "RateFromPose", "MOCAP_REASONS"]

_IMU_DATA = ImuData.TYPE
_IMU_STATUS = ImuStatus.TYPE
_UC_STATUS = UcStatus.TYPE
_SPIN_CMD = SpinCmd.TYPE
_TILT_CMD = TiltCmd.TYPE


class ImuInput(Slotted):
    """IMU board -> latest sample in SI (alpha [rad], |wbar| [rad/s], omega_B [rad/s])."""

    __slots__ = ("decoder", "_feed_si", "_others", "alpha_rad", "wbar_rad_s", "omega_B_rad_s",
                 "t_ns", "n_data", "status", "t_status_ns", "wrong_type", "up",
                 "state_changes", "last_reason", "__dict__")

    def __init__(self) -> None:
        self.decoder = new_decoder()
        # the compiled decoder puts IMU_DATA straight into the SI lists (on_bytes's loop)
        self._feed_si = hasattr(self.decoder, "feed_si")
        self._others: list = []  # feed_si's other frames (IMU_STATUS, wrong TYPE)
        self.alpha_rad = [0.0] * 4
        self.wbar_rad_s = [0.0] * 4
        self.omega_B_rad_s = [0.0] * 3
        self.t_ns = 0          # arrival (read wake-up) of the latest IMU_DATA
        self.n_data = 0        # IMU_DATA accepted since start
        self.status: ImuStatus | None = None
        self.t_status_ns: int | None = None   # arrival of the latest IMU_STATUS (None: none)
        self.wrong_type = 0    # good frames that do not belong on this link
        self.up = False
        self.state_changes = 0
        self.last_reason = ""

    # pickled (FlightCore.snapshot, the flight log's core_state) as before the compiled
    # decoder: the Python FrameDecoder's state, no feed_si fields; restored as in use here
    def __getstate__(self) -> dict:
        d = {k: v for k, v in get_state(self).items() if k not in ("_feed_si", "_others")}
        d["decoder"] = as_python_decoder(self.decoder)
        return d

    def __setstate__(self, state: dict) -> None:
        set_state(self, state)
        self.decoder = as_decoder_in_use(self.decoder)
        self._feed_si = hasattr(self.decoder, "feed_si")
        self._others = []

    def on_bytes(self, data: bytes, t_ns: int) -> None:
        if self._feed_si:
            others = self._others
            n = self.decoder.feed_si(data, self.alpha_rad, self.wbar_rad_s,
                                     self.omega_B_rad_s, others)
            if n:
                self.t_ns = t_ns
                self.n_data += n
            if others:
                self._on_frames(others, t_ns)
                others.clear()
            return
        self._on_frames(self.decoder.feed(data), t_ns)

    def _on_frames(self, frames, t_ns: int) -> None:
        for fr in frames:
            t = fr.type
            if t == _IMU_DATA:
                m = fr.msg
                a, s, g = m.alpha_code, m.spin_code, m.gyro_code
                al, wb, om = self.alpha_rad, self.wbar_rad_s, self.omega_B_rad_s
                for i in range(4):
                    al[i] = (a[i] - ALPHA_CODE_OFFSET) * ALPHA_LSB_RAD
                    wb[i] = s[i] * SPIN_LSB_RAD_S
                for i in range(3):
                    om[i] = (g[i] - GYRO_CODE_ZERO) * GYRO_LSB_RAD_S
                self.t_ns = t_ns
                self.n_data += 1
            elif t == _IMU_STATUS:
                self.status = fr.msg
                self.t_status_ns = t_ns
            else:
                self.wrong_type += 1

    def on_state(self, up: bool, reason: str) -> None:
        self.up = up
        self.state_changes += 1
        self.last_reason = reason
        if up:
            self.decoder.reset()  # a reopened port: forget the partial frame and SEQ

    def counters(self) -> dict:
        d = self.decoder.counters.as_dict()
        d["wrong_type"] = self.wrong_type
        return d


class UcLink(Slotted):
    """Commands to the uC board (one Encoder: one SEQ) and its UC_STATUS back."""

    __slots__ = ("encoder", "decoder", "_cmd", "write", "up", "state", "status", "t_status_ns",
                 "t_rx_ns", "t_spin_ok_ns", "frames_sent", "frames_failed", "_pending",
                 "_pending_spin_ns", "encode_refused", "wrong_type", "spin_saturated",
                 "tilt_saturated", "state_changes", "last_reason", "_arm", "_disarm", "_stop",
                 "__dict__")

    def __init__(self) -> None:
        self.encoder = Encoder(Link.HOST_TO_UC)
        self.decoder = new_decoder()
        # holofc._native (cmd_frame: spin_cmd_payload + encode_payload in one call) or None
        self._cmd = native_codec()
        self.write: Callable[[bytes], bool] | None = None   # SerialLink.write, by the loop
        self.up = False
        self.state = -1            # UcState of the last UC_STATUS since the link came up
        self.status: UcStatus | None = None
        self.t_status_ns: int | None = None   # arrival of the latest UC_STATUS (None: none)
        self.t_rx_ns = 0
        self.t_spin_ok_ns: int | None = None  # last SPIN_CMD the link took (queued then)
        self.frames_sent = 0       # taken by the link
        self.frames_failed = 0     # refused by the link (down, buffer full)
        self._pending = 0          # frames given to write() whose fate confirm() tells
        self._pending_spin_ns = -1  # time of the pending SPIN_CMD (-1: none pending)
        self.encode_refused = 0    # non-finite commands (never reach the wire)
        self.wrong_type = 0
        self.spin_saturated = 0    # SPIN_CMDs with a clipped code
        self.tilt_saturated = 0
        self.state_changes = 0
        self.last_reason = ""
        self._arm = Arm()
        self._disarm = Disarm()
        self._stop = Stop()

    # pickled as before the compiled codec (same snapshot bytes): no _cmd, the Python
    # FrameDecoder's state; restored as in use here, as ImuInput
    def __getstate__(self) -> dict:
        d = {k: v for k, v in get_state(self).items() if k != "_cmd"}
        d["decoder"] = as_python_decoder(self.decoder)
        return d

    def __setstate__(self, state: dict) -> None:
        set_state(self, state)
        self.decoder = as_decoder_in_use(self.decoder)
        self._cmd = native_codec()

    # -- input -----------------------------------------------------------------------------
    def on_bytes(self, data: bytes, t_ns: int) -> None:
        self.t_rx_ns = t_ns
        for fr in self.decoder.feed(data):
            if fr.type == _UC_STATUS:
                self.status = fr.msg
                self.state = fr.msg.state
                self.t_status_ns = t_ns
            else:
                self.wrong_type += 1

    def on_state(self, up: bool, reason: str) -> None:
        self.up = up
        self.state_changes += 1
        self.last_reason = reason
        self.state = -1  # unknown until the board reports again
        if up:
            self.decoder.reset()

    def flush_if_idle(self, t_ns: int, idle_ns: int) -> None:
        """Give up a partial frame after idle_ns of silence (a cut UC_STATUS)."""
        if self.decoder.pending and t_ns - self.t_rx_ns > idle_ns:
            for fr in self.decoder.flush():
                if fr.type == _UC_STATUS:
                    self.status = fr.msg
                    self.state = fr.msg.state
                    self.t_status_ns = t_ns

    # -- output ----------------------------------------------------------------------------
    # write(frames) -> bool hands frames to the transport (the flight core queues them for
    # the shell, which writes them after the tick); confirm(written) then says whether
    # they reached the link, and only then are they counted sent and a SPIN_CMD dated.
    def _send(self, msg) -> bool:
        return self._write(self.encoder.encode(msg), 1)

    def _write(self, frames: bytes, n: int) -> bool:
        if self.write is not None and self.write(frames):
            self._pending += n
            return True
        self.frames_failed += n
        return False

    def confirm(self, written: bool) -> None:
        """The frames handed over since the last confirm: written by the link or not."""
        n, t_spin = self._pending, self._pending_spin_ns
        self._pending, self._pending_spin_ns = 0, -1
        if written:
            self.frames_sent += n
            if t_spin >= 0:
                self.t_spin_ok_ns = t_spin
        else:
            self.frames_failed += n

    def _spin_frame(self, wbar_rad_s) -> bytes | None:
        if self._cmd is not None:
            return self._cmd_frame(_SPIN_CMD, wbar_rad_s)
        try:
            payload, sat = spin_cmd_payload(wbar_rad_s)
        except ValueError:
            self.encode_refused += 1
            return None
        if sat:
            self.spin_saturated += 1
        return self.encoder.encode_payload(_SPIN_CMD, payload)

    def _cmd_frame(self, msg_type: int, values) -> bytes | None:
        """_spin_frame / _tilt_frame's frame in one compiled call (the same bytes)."""
        enc = self.encoder
        try:
            frame, sat = self._cmd.cmd_frame(msg_type, values, enc.next_seq)
        except ValueError:
            self.encode_refused += 1
            return None
        if sat:
            if msg_type == _SPIN_CMD:
                self.spin_saturated += 1
            else:
                self.tilt_saturated += 1
        enc.advance()
        return frame

    def _tilt_frame(self, alpha_rad) -> bytes | None:
        if self._cmd is not None:
            return self._cmd_frame(_TILT_CMD, alpha_rad)
        try:
            payload, sat = tilt_cmd_payload(alpha_rad)
        except ValueError:
            self.encode_refused += 1
            return None
        if sat:
            self.tilt_saturated += 1
        return self.encoder.encode_payload(_TILT_CMD, payload)

    def send_spin(self, wbar_rad_s, t_ns: int) -> bool | None:
        """SPIN_CMD from 4 signed speeds; None if refused (non-finite), else written?"""
        frame = self._spin_frame(wbar_rad_s)
        if frame is None:
            return None
        ok = self._write(frame, 1)
        if ok:
            self._pending_spin_ns = t_ns
        return ok

    def send_tilt(self, alpha_rad) -> bool | None:
        frame = self._tilt_frame(alpha_rad)
        if frame is None:
            return None
        return self._write(frame, 1)

    def send_spin_tilt(self, wbar_rad_s, alpha_rad, t_ns: int) -> tuple[bool | None, bool | None]:
        """SPIN_CMD then TILT_CMD in one write (one syscall instead of two; the same bytes
        on the wire as send_spin then send_tilt). Each: None refused, else written?"""
        spin = self._spin_frame(wbar_rad_s)
        tilt = self._tilt_frame(alpha_rad)
        if spin is None or tilt is None:
            s_ok = None if spin is None else self._write(spin, 1)
            t_ok = None if tilt is None else self._write(tilt, 1)
        else:
            s_ok = t_ok = self._write(spin + tilt, 2)
        if s_ok:
            self._pending_spin_ns = t_ns
        return s_ok, t_ok

    def send_arm(self) -> bool:
        return self._send(self._arm)

    def send_disarm(self) -> bool:
        return self._send(self._disarm)

    def send_stop(self) -> bool:
        return self._send(self._stop)

    def counters(self) -> dict:
        d = {f"rx_{k}": v for k, v in self.decoder.counters.as_dict().items()}
        d.update(frames_sent=self.frames_sent, frames_failed=self.frames_failed,
                 encode_refused=self.encode_refused, wrong_type=self.wrong_type,
                 spin_saturated=self.spin_saturated, tilt_saturated=self.tilt_saturated)
        st = self.status
        if st is not None:
            d.update(board_rx_ok=st.rx_ok, board_rx_crc_errors=st.rx_crc_errors,
                     board_timeouts=st.timeouts, board_reset_cause=st.reset_cause,
                     board_i2c_errors=st.i2c_errors)
        return d


#: why a mocap sample was not fed to the estimator (the estimator adds its own reasons)
MOCAP_REASONS = ("decode", "invalid", "duplicate", "out_of_order", "late", "stamp")


class MocapInput(Slotted):
    """Mocap payloads, checked, with their capture time on the receiver's clock.

    The sender's clock (the Vicon PC's) is not ours: t_local = t_capture + offset, with
    offset the smallest arrival - capture seen (the fastest transport; reached at most
    1 ms a pose), allowed to creep up slowly (clock drift). Differences of t_local are
    then the sender's sample spacing, without the transport's jitter, which the
    estimator differentiates.

    A pose whose stamp disagrees with that offset by more than the transport can explain
    (captured after it arrived, beyond step_tol; or more than late_s before) is refused
    ("stamp") and changes nothing: a single pose stamped an hour ahead cannot make every
    later pose look out of order. Only when resync_n poses in a row agree on a new offset
    (within 5 ms) is it taken: the sender's clock has stepped (counted in clock_steps).
    """

    __slots__ = ("late_ns", "step_tol_ns", "resync_n", "drift_gain", "rejected", "n_rejected",
                 "received", "clock_steps", "last_error", "offset_ns", "_last_seq",
                 "_last_capture_ns", "_cand", "t_arrival_ns", "t_local_ns", "_c", "__dict__")

    def __init__(self, late_s: float = 0.05, drift_gain: float = 1e-3,
                 step_tol_s: float = 0.02, resync_n: int = 10) -> None:
        self.late_ns = int(late_s * 1e9)
        self.step_tol_ns = int(step_tol_s * 1e9)
        self.resync_n = resync_n
        self.drift_gain = drift_gain
        self.rejected = dict.fromkeys(MOCAP_REASONS, 0)
        self.n_rejected = 0
        self.received = 0
        self.clock_steps = 0
        self.last_error = ""
        self.offset_ns: int | None = None
        self._last_seq: int | None = None
        self._last_capture_ns: int | None = None
        self._cand: list[int] = []   # arrival - capture of consecutive off-offset poses
        self.t_arrival_ns = 0     # arrival of the last sample that passed the checks
        self.t_local_ns = 0       # its capture time on our clock
        self._c = _native_sel.native is not None  # holofc._native.mocap_decode: decoding

    def __setstate__(self, state: dict) -> None:
        set_state(self, state)
        if "n_rejected" not in state:  # a pickle from when it was a sum (a property)
            self.n_rejected = sum(self.rejected.values())
        self._c = state.get("_c", False) and _native_sel.native is not None

    def _refuse(self, reason: str) -> None:
        self.rejected[reason] += 1
        self.n_rejected += 1   # their sum, read every tick (the log row)

    def on_payload(self, payload, t_arr_ns: int, t_now_ns: int) -> MocapPose | None:
        """The pose if it passes decode, validity, order and time checks, else None."""
        self.received += 1
        try:
            # a holofc pose is 44 bytes from 0x01; a ROS 2 PoseStamped (CDR) starts 00 01 00 00
            if payload[:4] == CDR_LE:
                pose = mocap_from_cdr(payload)
            else:  # compiled where chosen (None: refused, and decode says why)
                nat = _native_sel.native
                pose = ((nat.mocap_decode(payload, MocapPose)
                         if self._c and nat is not None else None)
                        or decode_mocap(payload))
        except MocapDecodeError as exc:
            self._refuse("decode")
            self.last_error = str(exc)
            return None
        except (TypeError, ValueError) as exc:  # not bytes at all
            self._refuse("decode")
            self.last_error = f"{type(exc).__name__}: {exc}"
            return None
        if self._last_seq is not None and pose.seq == self._last_seq:
            self._refuse("duplicate")
            return None
        self._last_seq = pose.seq
        if not pose.valid:  # tracking lost: its stamp and values mean nothing
            self._refuse("invalid")
            return None
        if t_now_ns - t_arr_ns > self.late_ns:  # waited in the queue: the loop was stalled
            self._refuse("late")
            return None
        d = t_arr_ns - pose.t_ns
        off = self.offset_ns
        if off is not None and not off - self.step_tol_ns <= d <= off + self.late_ns:
            if not self._resync(d):
                self._refuse("stamp")
                self.last_error = (f"pose seq {pose.seq} stamped {(off - d) * 1e-9:+.3f} s "
                                   "off the sender's clock")
                return None
        else:
            self._cand.clear()
            if self._last_capture_ns is not None and pose.t_ns <= self._last_capture_ns:
                self._refuse("out_of_order")
                return None
            if off is None:
                self.offset_ns = d
            elif d < off:
                # toward a faster transport, by at most 1 ms a pose: a sudden drop would
                # shrink the poses' local spacing by as much (under half a period: "early")
                self.offset_ns = max(d, off - 1_000_000)
            else:
                self.offset_ns = off + int((d - off) * self.drift_gain)
        self._last_capture_ns = pose.t_ns
        self.t_arrival_ns = t_arr_ns
        assert self.offset_ns is not None   # set above, or by _resync
        self.t_local_ns = pose.t_ns + self.offset_ns
        return pose

    def _resync(self, d: int) -> bool:
        """d off the offset: a step of the sender's clock once resync_n agree."""
        c = self._cand
        if c and abs(d - c[0]) > 5_000_000:
            c.clear()
        c.append(d)
        if len(c) < self.resync_n:
            return False
        self.offset_ns = min(c)
        self.clock_steps += 1
        c.clear()
        return True

    def counters(self) -> dict:
        return dict(self.rejected, received=self.received, clock_steps=self.clock_steps)


class RateFromPose(Slotted):
    """Body rate from consecutive poses, for when the gyros are silent (IMU failsafe).

    omega_B = vee(R_prev^T R - R^T R_prev) / (2 dt): the small-angle log of the relative
    rotation, exact to O(|dtheta|^3) at 200 Hz; then a 2nd-order Butterworth at 60 Hz.
    The poses' 1.5 mrad noise gives ~0.4 rad/s of raw rate noise, but the attitude loop
    minds delay far more than noise: hovering on these rates in the realistic offline
    loop (realistic gains, one tick of IMU latency), roll std was 0.012 rad with the
    gyros, 0.012 unfiltered, 0.017 at 60 Hz, 0.024 at 40 Hz, 0.044 at 20 Hz.
    """

    __slots__ = ("_filt", "omega_B_rad_s", "_R", "_t_s", "samples", "_c", "__dict__")

    def __init__(self, rate_hz: float = 200.0, cutoff_hz: float = 60.0) -> None:
        self._filt = Butterworth2(cutoff_hz, rate_hz, 3)
        self.omega_B_rad_s = [0.0, 0.0, 0.0]
        self._R: list | None = None   # the last pose's R_WB, 9 floats row-major
        self._t_s = -math.inf
        self.samples = 0
        self._c = _native_sel.native is not None  # holofc._native.pose_rate: on_pose

    def __setstate__(self, state: dict) -> None:
        R = state.get("_R")
        if R is not None and len(R) == 3:  # a pickle from when R was kept as 3 rows
            state["_R"] = [v for row in R for v in row]
        set_state(self, state)
        self._c = state.get("_c", False) and _native_sel.native is not None

    def on_pose(self, t_s: float, R_rows: list) -> None:
        """A pose's R_WB as 9 floats row-major (PoseEstimator._R). With holofc._native
        built this is one compiled call (pose_rate), the same operations as below."""
        nat = _native_sel.native
        if self._c and nat is not None:
            nat.pose_rate(self, t_s, R_rows)
            return
        R = list(R_rows)
        P = self._R
        dt = t_s - self._t_s
        self._R = R
        self._t_s = t_s
        if P is None or not 0.0 < dt < 0.1:
            return
        # M = P^T R, only the six off-diagonal entries the vee needs:
        # M[i][j] = P[0][i] R[0][j] + P[1][i] R[1][j] + P[2][i] R[2][j]
        p00, p01, p02, p10, p11, p12, p20, p21, p22 = P
        r00, r01, r02, r10, r11, r12, r20, r21, r22 = R
        m21 = p02 * r01 + p12 * r11 + p22 * r21
        m12 = p01 * r02 + p11 * r12 + p21 * r22
        m02 = p00 * r02 + p10 * r12 + p20 * r22
        m20 = p02 * r00 + p12 * r10 + p22 * r20
        m10 = p01 * r00 + p11 * r10 + p21 * r20
        m01 = p00 * r01 + p10 * r11 + p20 * r21
        dt2 = 2 * dt
        w = [(m21 - m12) / dt2, (m02 - m20) / dt2, (m10 - m01) / dt2]
        if all(map(math.isfinite, w)):
            self.omega_B_rad_s = self._filt.step_floats(w)
            self.samples += 1


class DeadReckoner(Slotted):
    """The pose while mocap is missing: attitude integrated from the gyros, position and
    velocity from the acceleration the model predicts for the commands, (24).

    Started from the estimator's last state (start), advanced every tick (advance):
    R <- R exp([omega_B dt]x) (Rodrigues), v <- v + a_W dt, p <- p + v dt. Without
    position feedback the errors of the thrust model integrate twice: it only bridges
    gaps (failsafe bounds in docs/operations.md). Plain floats: ~5 us a tick.
    """

    __slots__ = ("active", "t_s", "p", "v", "R", "starts", "__dict__")

    def __init__(self) -> None:
        self.active = False
        self.t_s = 0.0
        self.p = [0.0, 0.0, 0.0]
        self.v = [0.0, 0.0, 0.0]
        self.R = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]
        self.starts = 0

    def start(self, t_s: float, p_W, v_W, R_WB) -> None:
        self.active = True
        self.t_s = t_s
        self.p = [float(x) for x in p_W]
        self.v = [float(x) for x in v_W]
        self.R = [[float(x) for x in row] for row in R_WB]
        self.starts += 1

    def stop(self) -> None:
        self.active = False

    def advance(self, t_s: float, omega_B, a_W) -> None:
        dt = t_s - self.t_s
        self.t_s = t_s
        if not 0.0 < dt < 0.1:
            return
        wx, wy, wz = (float(omega_B[0]) * dt, float(omega_B[1]) * dt, float(omega_B[2]) * dt)
        th2 = wx * wx + wy * wy + wz * wz
        if th2 < 1e-16:
            s, c = 1.0, 0.5
        else:
            th = math.sqrt(th2)
            s, c = math.sin(th) / th, (1.0 - math.cos(th)) / th2
        # E = I + s K + c K^2 with K = [w]x (Rodrigues)
        E = [[1.0 - c * (wy * wy + wz * wz), -s * wz + c * wx * wy, s * wy + c * wx * wz],
             [s * wz + c * wx * wy, 1.0 - c * (wx * wx + wz * wz), -s * wx + c * wy * wz],
             [-s * wy + c * wx * wz, s * wx + c * wy * wz, 1.0 - c * (wx * wx + wy * wy)]]
        R = self.R
        self.R = [[R[i][0] * E[0][j] + R[i][1] * E[1][j] + R[i][2] * E[2][j] for j in range(3)]
                  for i in range(3)]
        v, p = self.v, self.p
        for i in range(3):
            v[i] += float(a_W[i]) * dt
            p[i] += v[i] * dt
