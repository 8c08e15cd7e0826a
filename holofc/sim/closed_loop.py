"""Offline closed loop: the controller against the complete model, on a virtual clock.

Two modes (Sect. V):

- ideal (V-A): the TrackingController at 500 Hz on the true state of the complete
  model (1)-(5); ideal actuators (alpha_dot = w_alpha, w integrated exactly); no
  noise, no delays, no end stops.
- realistic (V-B): the FlightStack the daemon runs (estimator, controller, (27),
  Smith predictor) fed by emulated sensors at their rates and resolutions (mocap
  200 Hz with noise, IMU 250 Hz: tilt 10 bit, spin 8 bit, gyro 10 bit, with noise),
  commanding through the links (spin 8 bit at 250 Hz, tilt 10 bit at the servo
  rate) into the servo (28) with transport delay, rate limit and end stops and the
  BL-Ctrl speed loop.

Errors are measured against the true state, not the estimate.
"""

from __future__ import annotations

import math
import sys
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from holofc.control.stack import FlightStack
from holofc.control.tracking import ControllerInput, Reference, TrackingController
from holofc.control.trajectory import (
    Trajectory,
    eight_shape,
    hover_at_attitude,
    rotate_on_spot,
    rotate_sinusoid,
)
from holofc.model.actuators import DelayLine, MotorLoop, RateSampler, ServoDynamics
from holofc.model.so3 import rpy_from_R
from holofc.params import GAIN_PRESETS, Params
from holofc.sim.plant import Plant
from holofc.sim.sensors_sim import SensorSuite

__all__ = ["SimConfig", "SimResult", "build_trajectory", "run_sim", "SCENARIOS", "MODES"]

SCENARIOS = ("hover", "rotate", "eight")
MODES = ("ideal", "realistic")

# columns recorded every `record_every` ticks
COLUMNS = (["t"] + [f"p_{a}" for a in "xyz"] + [f"pd_{a}" for a in "xyz"]
           + [f"eP_{a}" for a in "xyz"] + [f"eR_{a}" for a in "xyz"]
           + [f"rpy_{a}" for a in ("roll", "pitch", "yaw")]
           + [f"rpyd_{a}" for a in ("roll", "pitch", "yaw")]
           + [f"alpha_{i}" for i in range(1, 5)] + [f"alpha_des_{i}" for i in range(1, 5)]
           + [f"wbar_{i}" for i in range(1, 5)] + ["H", "w_norm", "saturation"])


@dataclass
class SimConfig:
    scenario: str = "eight"
    mode: str = "ideal"
    duration_s: float | None = None       # default: the scenario's own
    servo_rate_hz: float | None = None    # default: params.actuators.servo_rate_hz
    servo_delay_s: float | None = None    # default: params.actuators.servo_delay_s
    nullspace: bool = True                # k_H = 0 when False
    attitude: np.ndarray | None = None    # hover scenario target R
    seed: int = 0
    record_every: int = 5                 # 100 Hz traces at 500 Hz control
    noise: bool = True                    # realistic: sensor noise (off for ablations)
    quantization: bool = True             # realistic: 8/10-bit links (off for ablations)
    progress: bool = False
    # realistic: the emulated path's latencies, to compare with `holofc demo` (issue 4).
    # All 0: the paper's loop, sensors read and commands applied within the same tick.
    imu_latency_ticks: int = 0            # IMU_DATA reaches the stack N ticks after sampling
    mocap_latency_ticks: int = 0          # a pose reaches it N ticks after capture (same t)
    command_latency_ticks: int = 0        # SPIN_CMD/TILT_CMD reach the uC board N ticks later
    # > 0: the uC board writes the BL-Ctrl setpoints every N ticks (firmware: 4 ms = 2), on
    # the ticks k with k % N == phase, instead of when a SPIN_CMD arrives; phase 0 is the
    # emulator's default, where those ticks are the IMU board's sample ticks
    bl_ctrl_period_ticks: int = 0
    bl_ctrl_phase_ticks: int = 0

    def __post_init__(self) -> None:
        if self.scenario not in SCENARIOS:
            raise ValueError(f"scenario {self.scenario!r}: must be one of {', '.join(SCENARIOS)}")
        if self.mode not in MODES:
            raise ValueError(f"mode {self.mode!r}: must be one of {', '.join(MODES)}")
        if self.duration_s is not None and not (0 < self.duration_s <= 3600):
            raise ValueError(f"duration {self.duration_s!r} s: must be in (0, 3600]")
        if self.servo_rate_hz is not None and not (1 <= self.servo_rate_hz <= 2000):
            raise ValueError(f"servo rate {self.servo_rate_hz!r} Hz: must be in [1, 2000]")
        if self.servo_delay_s is not None and not (0 <= self.servo_delay_s <= 0.2):
            raise ValueError(f"servo delay {self.servo_delay_s!r} s: must be in [0, 0.2]")
        if self.record_every < 1:
            raise ValueError("record_every must be >= 1")
        for name in ("imu_latency_ticks", "mocap_latency_ticks", "command_latency_ticks",
                     "bl_ctrl_period_ticks"):
            v = getattr(self, name)
            if not (isinstance(v, int) and 0 <= v <= 50):
                raise ValueError(f"{name} = {v!r}: must be an integer in [0, 50]")
        if not (isinstance(self.bl_ctrl_phase_ticks, int)
                and 0 <= self.bl_ctrl_phase_ticks < max(1, self.bl_ctrl_period_ticks)):
            raise ValueError(f"bl_ctrl_phase_ticks = {self.bl_ctrl_phase_ticks!r}: must be an "
                             "integer in [0, bl_ctrl_period_ticks)")


@dataclass
class SimResult:
    config: SimConfig
    columns: tuple[str, ...]
    data: np.ndarray                     # rows x columns
    summary: dict = field(default_factory=dict)

    def col(self, name: str) -> np.ndarray:
        return self.data[:, self.columns.index(name)]


def build_trajectory(cfg: SimConfig) -> Trajectory:
    """The paper's scenario for this mode (Sects. V-A, V-B, VI-A, Table III)."""
    if cfg.scenario == "eight":
        traj = eight_shape()
    elif cfg.scenario == "rotate":
        traj = rotate_on_spot() if cfg.mode == "ideal" else rotate_sinusoid()
    else:
        R = np.eye(3) if cfg.attitude is None else cfg.attitude
        traj = hover_at_attitude(R)
    if cfg.duration_s is not None:
        traj.duration_s = cfg.duration_s
    return traj


def _progress(frac: float, t0: float) -> None:
    bar = int(frac * 40)
    el = time.perf_counter() - t0
    sys.stderr.write(f"\r[{'#' * bar}{'.' * (40 - bar)}] {frac * 100:5.1f}%  {el:6.1f} s")
    sys.stderr.flush()


def _gains(params: Params, cfg: SimConfig):
    g = GAIN_PRESETS["ideal" if cfg.mode == "ideal" else "realistic"]
    return g if cfg.nullspace else g.replace(k_H=0.0)


def run_sim(cfg: SimConfig, params: Params | None = None) -> SimResult:
    """Run one scenario; returns traces and the summary of the issue's --json output."""
    params = params or Params()
    traj = build_trajectory(cfg)
    dt = 1.0 / params.rates.control_hz
    n_ticks = int(round(traj.duration_s / dt))
    realistic = cfg.mode == "realistic"
    gains = _gains(params, cfg)

    a = params.actuators
    servo_rate = cfg.servo_rate_hz or a.servo_rate_hz
    servo_delay = a.servo_delay_s if cfg.servo_delay_s is None else cfg.servo_delay_s
    if realistic:
        params = params.replace(actuators=a.replace(servo_delay_s=servo_delay,
                                                    servo_rate_hz=servo_rate),
                                rates=params.rates.replace(tilt_link_hz=servo_rate))
        a = params.actuators
        servo = ServoDynamics.from_tf(a.servo_num, a.servo_den,
                                      rate_max_rad_s=a.tilt_rate_max_rad_s,
                                      alpha_min_rad=a.tilt_min_rad, alpha_max_rad=a.tilt_max_rad)
        motor = MotorLoop(a.motor_tau_s, params.propeller.wbar_max_rad_s,
                          params.propeller.spin_sign)
        plant = Plant(params, realistic=True, servo=servo, motor=motor)
    else:
        plant = Plant(params)

    # start on the trajectory (so the eight-shape has no initial velocity error)
    ref = Reference()
    traj.sample(0.0, ref)
    if realistic:
        stack = FlightStack(params, gains)
        ctrl = stack.controller
    else:
        ctrl = TrackingController(params, gains)
    wbar0 = np.sqrt(ctrl.w_rest) * ctrl.sigma
    plant.set_state(ref.p_W, ref.v_W, ref.R_WD, ref.omega_D, np.zeros(4), wbar0)

    rec_rows = n_ticks // cfg.record_every + 1
    data = np.full((rec_rows, len(COLUMNS)), np.nan)
    n_rec = 0
    eP_sum = 0.0
    eP_sq = 0.0
    eP_max = 0.0
    eR_max = [0.0, 0.0, 0.0]
    n_err = 0
    spin_hist = []          # mean |wbar| over the last second
    last_second = int(round(1.0 / dt))
    sat_ticks = 0
    stable = True
    x = ControllerInput()

    if realistic:
        rng = np.random.default_rng(cfg.seed)
        sensors = SensorSuite(params, rng, noise=cfg.noise, quantization=cfg.quantization)
        mocap_s = RateSampler(params.rates.mocap_hz)
        imu_s = RateSampler(params.rates.imu_hz)
        spin_s = RateSampler(params.rates.spin_link_hz)
        tilt_s = RateSampler(servo_rate)
        delay = DelayLine(4, servo_delay, capacity=int(servo_delay / dt) + 64, initial=0.0)
        # as if tracked before the run: the last pose one mocap period before t = 0
        stack.estimator.seed(-1.0 / params.rates.mocap_hz, plant.p_W, plant.v_W, plant.R_WB)
        stack.on_imu(0.0, plant.alpha, np.abs(plant.wbar), plant.omega_B)
        stack.start(np.zeros(4))
        plant.set_motor_setpoint(np.abs(wbar0))
        # the emulated path's latencies (SimConfig): queues of (due tick, payload); with
        # all latencies 0 (the paper's loop) every item is taken in the tick it was made
        lat_imu, lat_mocap = cfg.imu_latency_ticks, cfg.mocap_latency_ticks
        lat_cmd, bl_n, bl_ph = (cfg.command_latency_ticks, cfg.bl_ctrl_period_ticks,
                                cfg.bl_ctrl_phase_ticks)
        imu_q: deque = deque()
        mocap_q: deque = deque()
        spin_q: deque = deque()
        tilt_q: deque = deque()
        spin_set = np.abs(wbar0)

    t_wall0 = time.perf_counter()
    show = cfg.progress and sys.stderr.isatty()
    for k in range(n_ticks):
        t = k * dt
        traj.sample(t, ref)
        if realistic:
            if imu_s.due(t):
                imu_q.append((k + lat_imu, t, *sensors.imu(plant)))
            if mocap_s.due(t):
                mocap_q.append((k + lat_mocap, t, *sensors.mocap(plant)))
            while imu_q and imu_q[0][0] <= k:
                _, ts, am, wm, gm = imu_q.popleft()
                stack.on_imu(ts, am, wm, gm)
            while mocap_q and mocap_q[0][0] <= k:
                _, ts, pm, qm = mocap_q.popleft()
                stack.on_mocap(ts, pm, qm)
            tilt_due = tilt_s.due(t)
            out = stack.step(t, ref, tilt_due)
            cout = out.control
            if tilt_due:
                tilt_q.append((k + lat_cmd, sensors.link_alpha(out.alpha_cmd_rad)))
            if spin_s.due(t):
                spin_q.append((k + lat_cmd, sensors.link_spin(out.wbar_cmd_rad_s)))
            while tilt_q and tilt_q[0][0] <= k:
                delay.push(t, tilt_q.popleft()[1])
            while spin_q and spin_q[0][0] <= k:
                spin_set = spin_q.popleft()[1]
                if not bl_n:
                    plant.set_motor_setpoint(spin_set)
            if bl_n and k % bl_n == bl_ph:
                plant.set_motor_setpoint(spin_set)
            plant.set_servo_input(delay.value_at(t))
            alpha_des = out.alpha_des_rad
        else:
            x.p_W[:] = plant.p_W
            x.v_W[:] = plant.v_W
            x.R_WB[:] = R = plant.R_WB
            x.omega_B[:] = plant.omega_B
            x.alpha_rad[:] = plant.alpha
            cout = ctrl.step(dt, ref, x)
            plant.set_ideal_inputs(cout.w_dot, cout.w_alpha)
            alpha_des = plant.alpha
        if cout.saturation:
            sat_ticks += 1
        # true errors at t (before the plant moves on)
        if realistic:
            R = plant.R_WB
        pW = plant.p_W
        e_p = ref.p_W - pW
        enorm = math.sqrt(float(e_p @ e_p))
        R_BD = R.T @ ref.R_WD
        e_R = (0.5 * (R_BD[2, 1] - R_BD[1, 2]), 0.5 * (R_BD[0, 2] - R_BD[2, 0]),
               0.5 * (R_BD[1, 0] - R_BD[0, 1]))
        if not math.isfinite(enorm) or enorm > 5.0:
            stable = False
            break
        eP_sum += enorm
        eP_sq += enorm * enorm
        n_err += 1
        if enorm > eP_max:
            eP_max = enorm
        for i in range(3):
            if abs(e_R[i]) > eR_max[i]:
                eR_max[i] = abs(e_R[i])
        if k >= n_ticks - last_second:
            spin_hist.append(float(np.mean(np.abs(plant.wbar))))
        if k % cfg.record_every == 0:
            row = data[n_rec]
            row[0] = t
            row[1:4] = pW
            row[4:7] = ref.p_W
            row[7:10] = e_p
            row[10:13] = e_R
            row[13:16] = rpy_from_R(R)
            row[16:19] = rpy_from_R(ref.R_WD)
            row[19:23] = plant.alpha
            row[23:27] = alpha_des
            row[27:31] = plant.wbar
            row[31] = cout.H
            w_true = plant.wbar * np.abs(plant.wbar)
            row[32] = math.sqrt(float(w_true @ w_true))
            row[33] = cout.saturation
            n_rec += 1
        plant.step(dt, params.rates.plant_substeps)
        if show and k % 500 == 0:
            _progress(k / n_ticks, t_wall0)
    wall = time.perf_counter() - t_wall0
    if show:
        _progress(1.0, t_wall0)
        sys.stderr.write("\n")
    data = data[:n_rec]
    sim_time = n_err * dt
    mean = eP_sum / n_err if n_err else math.nan
    std = math.sqrt(max(eP_sq / n_err - mean * mean, 0.0)) if n_err else math.nan
    finite = np.all(np.isfinite(plant.y))
    summary = {
        "scenario": cfg.scenario,
        "mode": cfg.mode,
        "duration_s": round(sim_time, 6),
        "stable": bool(stable and finite and n_err == n_ticks),
        "position_error_m": {"mean": mean, "max": eP_max, "std": std},
        "orientation_error_rad": {"max_roll": eR_max[0], "max_pitch": eR_max[1],
                                  "max_yaw": eR_max[2]},
        "mean_spin_rad_s": float(np.mean(spin_hist)) if spin_hist else math.nan,
        "final_alpha_rad": plant.alpha.tolist(),
        "final_rpy_rad": list(rpy_from_R(plant.R_WB)),
        "H_final": float(ctrl.H()),
        "saturated_ticks": sat_ticks,
        "saturation_counters": vars(ctrl.counters).copy(),
        "servo_rate_hz": servo_rate if realistic else None,
        "servo_delay_s": servo_delay if realistic else None,
        "nullspace": cfg.nullspace,
        "seed": cfg.seed,
        "wall_time_s": wall,
        "realtime_factor": sim_time / wall if wall > 0 else math.inf,
    }
    if realistic:
        summary["mocap"] = {"accepted": stack.estimator.counters.accepted,
                            "rejected": stack.estimator.counters.rejected}
        summary["tilt_clip_steps"] = int(stack.tilt.clip_total)
        summary["latency_ticks"] = {"imu": cfg.imu_latency_ticks, "mocap": cfg.mocap_latency_ticks,
                                    "command": cfg.command_latency_ticks,
                                    "bl_ctrl_period": cfg.bl_ctrl_period_ticks,
                                    "bl_ctrl_phase": cfg.bl_ctrl_phase_ticks}
    return SimResult(cfg, tuple(COLUMNS), data, summary)
