"""The emulated vehicle and its boards on emulated time: no port, no clock, no Zenoh.

EmulatedWorld is what sits behind the serial links and the mocap stream: the plant
(complete model, servo with transport delay, BL-Ctrl speed loop), the sensor models,
the two boards' logic (holofc.sim.world.emu_boards: the firmware's state machines), the motion
capture publisher and the fault injector. One step is 2 ms of emulated time, in two
halves so that a caller can put the flight core between them:

  sense(j)          the IMU board (every 4 ms): sensors sampled from the plant at t_j,
                    IMU_DATA (and IMU_STATUS every 100 ms) -> bytes for the IMU link,
                    after the fault injector; mocap (200 Hz): a pose payload true for t_j
  actuate(j, rx)    the uC board takes the bytes the host sent (rx), on its ms clock;
                    BL-Ctrl set-points to the motor loop, TILT_CMD angles through the
                    delay line to the servo input -> UC_STATUS bytes for the host;
                    then the plant moves on to t_j + 2 ms

The vehicle departs from the nominal params as a realism profile says (realism=,
holofc.sim.plant.realism; default "datasheet": servo = G_est (28), data-sheet noise, no
mismatch): true mass, inertia, CoM, propeller maps, servo dynamics, dead band and
backlash, motor lag, sensor noise and offsets, battery sag, wind gusts.

holofc emulate (holofc.sim.world.emulate) steps it from a timerfd in real time and carries the
bytes over pseudo-terminals and Zenoh; holofc.sim.lockstep steps it on one virtual
clock with the flight core. Same seed, same faults, same bytes.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from collections.abc import Callable

import numpy as np

from holofc import native as native_sel
from holofc.model.actuators import (
    DelayLine,
    MotorLoop,
    RateSampler,
    ServoDynamics,
    ServoLinkage,
)
from holofc.params import Params
from holofc.protocol import mocap
from holofc.protocol.scales import ALPHA_CODE_OFFSET, ALPHA_LSB_RAD, SPIN_LSB_RAD_S
from holofc.sim.plant.plant import IDX as _IDX
from holofc.sim.plant.plant import Plant
from holofc.sim.plant.sensors_sim import SensorSuite
from holofc.sim.world.emu_boards import RESET_PORF, RESET_WDRF, ImuBoard, UcBoard
from holofc.sim.world.emu_faults import FaultInjector, FaultPlan

__all__ = ["EmulatedWorld", "STEP_NS", "IMU_WDT_MS", "IMU_BOOT_MS"]

STEP_NS = 2_000_000   # one world step: 2 ms (the emulator's timer, the plant's step)
IMU_WDT_MS = 30       # firmware: WDTO_30MS, a hung main loop is reset after 30 ms
IMU_BOOT_MS = 1       # fuses: 16K CK + 14 CK start-up, ~1 ms (firmware/README.md, "Flashing")


#: EmulatedWorld's IMU path models (its imu_path)
IMU_PATHS = ("real", "instant")


def _minus3(a, b: np.ndarray) -> tuple[float, float, float]:
    """a - b for 3-vectors, as a tuple of Python floats."""
    x, y, z = (float(v) for v in np.array(a) - b)
    return (x, y, z)


class EmulatedWorld:
    def __init__(self, params: Params, *, seed: int = 0, start_p_W=(0.0, 0.0, 0.0),
                 ground_z_m: float | None = 0.0, sensor_noise: bool = True,
                 faults: FaultPlan | None = None, uc_phase_ms: int = 0,
                 uc_cmd_timeout_ms: int = UcBoard.CMD_TIMEOUT_MS, servo=None,
                 delay_s: float | None = None, realism=None, imu_path: str = "real"):
        if imu_path not in IMU_PATHS:
            raise ValueError(f"imu_path {imu_path!r}: one of {', '.join(IMU_PATHS)}")
        self.params = params
        # "real": the IMU board's path as the firmware has it (issue 20): the gyro filter's
        # analog lag, and the frames leave ImuBoard.PATH_NS after their sample (the
        # lockstep adds imu_path_ns to the IMU link); "instant": the frame out at the
        # sample and the gyro filter at 4 ms steps (the paper's loop, the old emulator)
        self.imu_path = imu_path
        self.imu_path_ns = ImuBoard.PATH_NS if imu_path == "real" else 0
        # the compiled mocap encoder (a builtin function copies and pickles by name)
        self._encode_c = None if native_sel.native is None else native_sel.native.mocap_encode
        self.dt_s = STEP_NS / 1e9
        self._seed = seed
        self._sensor_noise = sensor_noise
        self._servo_arg, self._delay_arg = servo, delay_s
        # the vehicle itself (plant, servos, motors, sensors, servo delay): the nominal
        # params as the realism profile departs from them (holofc.sim.plant.realism)
        self._build_vehicle(realism)
        # faults draw from their own stream: the same seed gives the same sensor noise
        # whichever faults are on
        self.faults = FaultInjector(faults or FaultPlan(), np.random.default_rng([seed, 1]))
        self.mocap_s = RateSampler(params.rates.mocap_hz)
        # start = power-on reset of both boards; the uC board's came uc_phase_ms earlier
        self.uc = UcBoard(RESET_PORF, -uc_phase_ms, uc_cmd_timeout_ms)
        self.imu = ImuBoard(RESET_PORF, 0)
        self.plant.ground_z_m = ground_z_m  # starts resting on the ground (None: free)
        self.plant.set_state(np.array(start_p_W, dtype=float), np.zeros(3), np.eye(3),
                             np.zeros(3), np.zeros(4), np.zeros(4))
        # rails(t_s) -> (p_W, v_W, R_WB, omega_B, wbar): the plant is moved along a given
        # motion instead of by its dynamics (the offline simulator's run-up before the
        # paper's trajectory starts); None: free
        self.rails: Callable[[float], tuple] | None = None
        self._imu_boot_ms: int | None = None   # set while the IMU board hangs / reboots
        self._stuck: list[float | None] = [None, None, None, None]
        self._servo_u = np.zeros(4)
        self._tilt_pending: deque[float] = deque()  # push times not yet out of the delay
        self._mocap_seq = 0
        self.mocap_clock_ns = 0  # the mocap PC's clock at world time 0 (its poses' t_ns)
        self.t_s = 0.0
        self.diverged = False
        self.diverged_t_s: float | None = None
        # counters
        self.imu_data_emitted = 0
        self.imu_status_emitted = 0
        self.imu_frames_out = 0            # frames that left the board (not lost by faults)
        self.imu_frames_missed_in_reset = 0
        self.sensor_errors = 0
        self.mocap_published = 0
        self.mocap_errors = 0
        self.uc_status_out = 0

    def _build_vehicle(self, realism) -> None:
        """Plant, servo and motor models, sensors and the servo delay line from the params
        and the realism profile (None: "datasheet", the nominal models and data-sheet
        noise). An explicit servo= or delay_s= of the constructor wins over the profile's
        servo dynamics / is scaled by its delay_scale."""
        from holofc.model.dynamics import VehicleModel
        from holofc.model.geometry import RotorSet, rotors_from_params
        from holofc.sim.plant import realism as rz

        r = self.realism = rz.load_realism(realism)
        tp = self.truth_params = rz.truth_params(self.params, r)
        ta = tp.actuators
        servo = self._servo_arg
        if servo is None:
            servo = ServoDynamics.from_tf(ta.servo_num, ta.servo_den,
                                          rate_max_rad_s=ta.tilt_rate_max_rad_s,
                                          alpha_min_rad=ta.tilt_min_rad,
                                          alpha_max_rad=ta.tilt_max_rad)
        a = self.params.actuators
        self._motor0 = MotorLoop(a.motor_tau_s * r.motor.tau_scale,
                                 self.params.propeller.wbar_max_rad_s,
                                 self.params.propeller.spin_sign,
                                 tau_down_s=a.motor_tau_s * r.motor.tau_down_scale)
        self.draws = rz.draw(r, self._seed)
        com = np.array(r.body.com_offset_m, dtype=float)
        rotors = RotorSet(tuple(
            dataclasses.replace(rot, position_B_m=_minus3(rot.position_B_m, com),
                                thrust_scale=self.draws.thrust_scale[i])
            for i, rot in enumerate(rotors_from_params(tp))))
        aero = None
        if tp.aero.enabled:
            from holofc.model.aero import RotorAero
            aero = RotorAero(tp.aero)
        model = VehicleModel(tp, aero=aero, rotors=rotors)
        self.plant = Plant(tp, realistic=True, servo=servo, motor=self._motor0, model=model)
        self.plant.marker_offset_B = -com
        self._substeps = tp.rates.plant_substeps
        noise = self._sensor_noise and r.noise
        self.sensors = SensorSuite(
            tp, np.random.default_rng(self._seed), noise=noise,
            pot_offset_sigma_rad=r.servo.pot_offset_sigma_rad if noise else 0.0,
            gyro_bias_initial_sigma_rad_s=r.gyro.bias_initial_sigma_rad_s if noise else 0.0)
        if self.imu_path == "real":
            self.sensors.gyro_hold = "linear"
        delay_s = (ta.servo_delay_s if self._delay_arg is None
                   else self._delay_arg * r.servo.delay_scale)
        self.delay = DelayLine(4, delay_s, capacity=int(delay_s / self.dt_s) + 64,
                               initial=0.0)  # servos hold 0 until the first TILT_CMD
        self.linkage = ServoLinkage(4, r.servo.dead_band_rad, r.servo.backlash_rad)
        w = r.wind
        self._gusts = w.gust_force_sigma_N > 0.0 or w.gust_torque_sigma_Nm > 0.0
        self._gust_rng = np.random.default_rng(list(self.draws.wind_rng_seed))
        sigma = [w.gust_force_sigma_N] * 3 + [w.gust_torque_sigma_Nm] * 3
        self._gust_a = math.exp(-self.dt_s / w.gust_tau_s)
        self._gust_k = [sg * math.sqrt(1.0 - self._gust_a ** 2) for sg in sigma]
        # force W (N), torque B (N m): the Gauss-Markov state, started in its stationary
        # distribution
        self._gust = [0.0] * 6
        if self._gusts:
            self._gust = [sg * v for sg, v in zip(sigma, self._gust_rng.standard_normal(6),
                                                  strict=True)]
        self._sag_per_s = r.battery.sag_per_min / 60.0
        self._sag_applied = 1.0
        self._pack_full_V = r.battery.pack_full_V
        self._board_in: tuple[bool, int] | None = None  # (kill, ADC code) last given the uC

    def _environment(self, t: float) -> None:
        """The battery's sag and the wind over the coming step (realism profile)."""
        plant = self.plant
        if self._sag_per_s > 0.0 or self.faults.plan.battery_drops:
            v = self.battery_fraction(t)                    # V / V0
            if abs(v - self._sag_applied) > 1e-3:           # every ~0.1 % of sag
                m0 = self._motor0
                plant.set_motor_model(MotorLoop(m0.tau_up_s / v, m0.wbar_max_rad_s * v,
                                                m0.directions, tau_down_s=m0.tau_down_s / v))
                self._sag_applied = v
        if self._gusts:   # first-order Gauss-Markov, exact for the 2 ms step
            g, a, k = self._gust, self._gust_a, self._gust_k
            n = self._gust_rng.standard_normal(6).tolist()
            for i in range(6):
                g[i] = a * g[i] + k[i] * n[i]
            dt = self.dt_s
            plant.apply_impulse((g[0] * dt, g[1] * dt, g[2] * dt), (g[3] * dt, g[4] * dt,
                                                                     g[5] * dt))

    def battery_fraction(self, t: float) -> float:
        """V / V0 of the pack at t: the profile's sag and the battery_drops faults."""
        v = max(0.5, 1.0 - self._sag_per_s * t)
        if self.faults.plan.battery_drops:
            v = min(v, self.faults.battery_factor(t))
        return v

    def battery_V(self, t: float) -> float:
        return self._pack_full_V * self.battery_fraction(t)

    def _uc_inputs(self, t: float) -> None:
        """The uC board's kill input and pack voltage at t, given to the board when they
        change (its ADC code or the kill level): the board keeps the last."""
        plan = self.faults.plan
        kill = bool(plan.rc_kills) and self.faults.rc_kill(t)
        v = self.battery_V(t)
        code = min(1023, max(0, int(v * 1000.0 / UcBoard.VBAT_MV_PER_CODE + 0.5)))
        # while the voltage is modelled, one conversion a step as the board's ADC makes
        # them continuously: its UC_STATUS reports the mean of a period's conversions and
        # keeps the last mean when a period has none, so a conversion on change only froze
        # a mean across a drop (15.92 V and 12.44 V: 14.17 V reported for good, over
        # battery_low_V; campaign 2026 flight 423 on `flight` never landed on its drop)
        if self._board_in != (kill, code) or plan.battery_drops or self._sag_per_s:
            self._board_in = (kill, code)
            self.uc.set_inputs(kill, v)

    # -- the two halves of a step ---------------------------------------------------------
    def sense(self, j: int) -> tuple[bytes, bytes | None]:
        """(bytes on the IMU link, mocap payload or None) at t_j = j * 2 ms."""
        t = j * self.dt_s
        self.t_s = t
        now_ms = (j * STEP_NS) // 1_000_000
        f = self.faults
        plan = f.plan
        imu_out = b""
        if plan.imu_resets and f.imu_reset_due(t):
            # main loop hangs; the watchdog resets the board, which boots ~1 ms later
            self._imu_boot_ms = now_ms + IMU_WDT_MS + IMU_BOOT_MS
        if self._imu_boot_ms is not None and now_ms >= self._imu_boot_ms:
            self.imu = ImuBoard(RESET_WDRF, now_ms)  # boots on this tick
            self._imu_boot_ms = None
        if self.imu.tick_due(now_ms):
            codes = self._imu_codes()  # sampled in every case: noise streams as offline
            if self._imu_boot_ms is not None:
                self.imu_frames_missed_in_reset += 1
                f.counters.imu_frames_missed_in_reset += 1
            elif codes is not None:
                imu_out = self._imu_bytes(now_ms, t, codes)
        elif plan.garbage_bursts:
            imu_out = f.garbage_due(t)
        pose = self._mocap(t, j) if self.mocap_s.due(t) else None
        return imu_out, pose

    def actuate(self, j: int, rx: bytes = b"", board_ms: int | None = None) -> bytes:
        """The uC board with the host's bytes, then physics to t_j + 2 ms; UC_STATUS out.

        board_ms: the board's ms clock when it reads rx (default t_j): a late reader
        dates bytes by when it read them, as the firmware judges its timeout first."""
        t = j * self.dt_s
        now_ms = (j * STEP_NS) // 1_000_000
        f = self.faults
        plan = f.plan
        plant = self.plant
        if rx and plan.corrupt_rate:
            rx = f.uc_rx_bytes(rx)
        if self._board_in is None or plan.rc_kills or plan.battery_drops or self._sag_per_s:
            self._uc_inputs(t)
        out = self.uc.step(now_ms if board_ms is None or board_ms < now_ms else board_ms, rx)
        tx = b""
        if out.tx:
            self.uc_status_out += len(out.tx)
            tx = (b"".join(f.uc_tx_frame(fr) for fr in out.tx) if plan.corrupt_rate
                  else b"".join(out.tx))
        if out.tilt_changed:
            assert out.tilt_code is not None   # set with tilt_changed (a TILT_CMD)
            self.delay.push(t, [(c - ALPHA_CODE_OFFSET) * ALPHA_LSB_RAD for c in out.tilt_code])
            self._tilt_pending.append(t)
        if out.write_motors:
            mc = out.motor_code
            plant.set_motor_setpoint([mc[0] * SPIN_LSB_RAD_S, mc[1] * SPIN_LSB_RAD_S,
                                      mc[2] * SPIN_LSB_RAD_S, mc[3] * SPIN_LSB_RAD_S])
        # The servo input changes only when a command leaves the delay line (DelayLine's
        # own test, same tolerance) or a servo sticks: only then is the plant told.
        changed = False
        pend = self._tilt_pending
        t_out = t - self.delay.delay_s + self.delay.tol_s
        while pend and pend[0] <= t_out:
            pend.popleft()
            changed = True
        if plan.stuck_servos:
            for i in f.servos_sticking(t):
                self._stuck[i - 1] = float(plant.servo_u[i - 1])  # keeps what it had
                changed = True
        if changed:
            u = self.delay.value_at(t)
            if not self.linkage.passthrough:   # dead band and backlash (realism profile)
                u = self.linkage.apply(u)
            if plan.stuck_servos and any(s is not None for s in self._stuck):
                u0 = u
                u = self._servo_u
                u[:] = u0
                for i, s in enumerate(self._stuck):
                    if s is not None:
                        u[i] = s
            plant.set_servo_input(u)
        if self.rails is not None:
            p, v, R, w, wbar = self.rails(t + self.dt_s)
            # the body moved along the rails; the servos follow their commands (the
            # pre-takeoff identification's doublet: holofc.control.servo_adapt)
            plant.step(self.dt_s, self._substeps)
            y = plant.y
            a, x2, u = y[_IDX.alpha].copy(), y[_IDX.x2].copy(), plant.servo_u.copy()
            plant.set_state(p, v, R, w, a, wbar)
            y[_IDX.x2] = x2
            plant.servo_u[:] = u
        elif not self.diverged:
            if self._sag_per_s > 0.0 or self._gusts or plan.battery_drops:
                self._environment(t)
            if not plant.step(self.dt_s, self._substeps):
                self.diverged = True
                self.diverged_t_s = t
        return tx

    # -- pieces ---------------------------------------------------------------------------
    def _imu_codes(self):
        """(alpha, spin, gyro) codes of one IMU_DATA from the sensor models, or None."""
        if self.diverged:  # no physics any more: nothing the board could measure
            self.sensor_errors += 1
            return None
        try:
            return self.sensors.imu_codes(self.plant)
        except ValueError:  # non-finite plant state: nothing sensible to send
            self.sensor_errors += 1
            return None

    def _imu_bytes(self, now_ms: int, t: float, codes) -> bytes:
        f = self.faults
        plan = f.plan
        frames = self.imu.frames(now_ms, *codes)
        self.imu_data_emitted += 1
        self.imu_status_emitted += len(frames) - 1
        chunk = f.garbage_due(t) if plan.garbage_bursts else b""
        if plan.corrupt_rate or plan.drop_rate or plan.stalls:
            sent = [x for x in (f.imu_frame(fr, t) for fr in frames) if x is not None]
        else:
            sent = frames
        self.imu_frames_out += len(sent)
        return chunk + b"".join(sent)

    def _mocap(self, t: float, j: int) -> bytes | None:
        """The pose payload true for t (capture time on the world's clock: j * 2 ms)."""
        try:
            p, q = self.sensors.mocap(self.plant)  # drawn even in a dropout (as offline)
            if self.faults.plan.mocap_dropouts and self.faults.mocap_suppressed(t):
                return None
            t_ns = self.mocap_clock_ns + j * STEP_NS
            payload: bytes | None
            if self.diverged:
                payload = mocap.encode(self._mocap_seq, t_ns, (0.0, 0.0, 0.0),
                                       (1.0, 0.0, 0.0, 0.0), valid=False)
            else:
                # the compiled encoder, or (where it would refuse) encode, which says why
                enc = self._encode_c
                payload = enc(self._mocap_seq, t_ns, p, q, True) if enc is not None else None
                if payload is None:
                    payload = mocap.encode(self._mocap_seq, t_ns, p, q)
        except ValueError:
            self.mocap_errors += 1
            return None
        self._mocap_seq += 1
        self.mocap_published += 1
        return payload

    def counters(self) -> dict:
        return {"imu_data_emitted": self.imu_data_emitted,
                "imu_status_emitted": self.imu_status_emitted,
                "imu_frames_out": self.imu_frames_out,
                "imu_frames_missed_in_reset": self.imu_frames_missed_in_reset,
                "sensor_errors": self.sensor_errors, "mocap_published": self.mocap_published,
                "mocap_errors": self.mocap_errors, "uc_status_out": self.uc_status_out,
                "uc_state": self.uc.state.name, "uc_timeouts": self.uc.timeouts,
                "diverged": self.diverged, "faults": self.faults.counters.as_dict()}
