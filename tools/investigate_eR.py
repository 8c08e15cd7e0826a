"""Issue 4: why the daemon on emulated boards has ~2x the offline orientation error.

An offline closed loop like holofc.sim.closed_loop.run_sim (realistic), with knobs
that add, one at a time, what the emulated path does differently:

  --mission         fly the daemon's mission (ground, take-off, time-warped eight,
                    return, landing) and measure over the 'eight' phase only
  --imu-lat N       IMU_DATA reaches the FlightStack N ticks after it was sampled
  --mocap-lat N     a pose reaches it N ticks after capture (stamped with the capture time)
  --cmd-lat N       SPIN_CMD / TILT_CMD reach the uC board N ticks after they were computed
  --spin-board      the uC board writes the BL-Ctrl setpoints every 4 ms on its own
                    schedule (emu_boards.UcBoard), not when a SPIN_CMD arrives
  --spin-phase P    with --spin-board: which tick parity the board writes on (0/1)
  --tilt-extra S    extra transport delay on the tilt path (s), not known to the Smith model
  --jitter-us J     the controller's time stamp t_s jitters by U(0, J) us (wake-up latency)
  --mocap-stamp-jitter-us J  poses stamped on arrival: capture time + U(0, J) us
  --smith-delay S   the Smith predictor's delay model (default: the servo's 18 ms)
  --demo-metric     also compute e_R as holofc.ground.demo.truth_errors does (50 Hz truth,
                    R_d rebuilt from rpy, next reference sample)

Prints one JSON line: mean/max |e_P|, max roll/pitch/yaw e_R over the measured segment,
and the dominant frequency of roll/pitch e_R. With all knobs off it reproduces
`holofc sim eight --mode realistic --json` (same seed rule) to the last digit.

Findings (seed 0, one lap; e_R max roll/pitch, rms roll): offline 0.0255/0.0299, 0.0071;
--mission 0.0257/0.0287, 0.0063; --imu-lat 1 0.0339/0.0394, 0.0105; --cmd-lat 1
0.0283/0.0308, 0.0111; --cmd-lat 1 --spin-board --spin-phase 0 (the emulated path)
0.0394/0.0399, 0.0173 = the demo's 0.018-0.023 rms; --spin-phase 1 0.0283/0.0308, 0.0111.
The same knobs exist in SimConfig (imu/mocap/command_latency_ticks, bl_ctrl_*_ticks).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections import deque

import numpy as np

from holofc.control.mission import mission_for
from holofc.control.stack import FlightStack
from holofc.control.tracking import Reference
from holofc.control.trajectory import eight_shape
from holofc.model.actuators import DelayLine, MotorLoop, RateSampler, ServoDynamics
from holofc.model.so3 import rot_x, rot_y, rot_z, rpy_from_R
from holofc.params import GAIN_PRESETS, Params
from holofc.sim.plant import Plant
from holofc.sim.sensors_sim import SensorSuite


def _eR(R, Rd):
    E = R.T @ Rd - Rd.T @ R
    return 0.5 * E[2, 1], 0.5 * E[0, 2], 0.5 * E[1, 0]


def run(mission=False, imu_lat=0, mocap_lat=0, cmd_lat=0, spin_board=False, spin_phase=0,
        tilt_extra=0.0, jitter_us=0.0, seed=0, duration=None, demo_metric=False,
        smith_delay=None, record=False, mocap_stamp_jitter_us=0.0):
    params = Params()
    gains = GAIN_PRESETS["realistic"]
    a = params.actuators
    if smith_delay is not None:
        stack_params = params.replace(actuators=a.replace(servo_delay_s=smith_delay))
    else:
        stack_params = params
    dt = 1.0 / params.rates.control_hz
    servo = ServoDynamics.from_tf(a.servo_num, a.servo_den, rate_max_rad_s=a.tilt_rate_max_rad_s,
                                  alpha_min_rad=a.tilt_min_rad, alpha_max_rad=a.tilt_max_rad)
    motor = MotorLoop(a.motor_tau_s, params.propeller.wbar_max_rad_s, params.propeller.spin_sign)
    plant = Plant(params, realistic=True, servo=servo, motor=motor)
    stack = FlightStack(stack_params, gains)
    ctrl = stack.controller
    ref = Reference()
    if mission:
        plan = mission_for("eight", np.zeros(3))
        T = plan.duration_s
        plant.ground_z_m = 0.0
        plant.set_state(np.zeros(3), np.zeros(3), np.eye(3), np.zeros(3), np.zeros(4),
                        np.zeros(4))
    else:
        traj = eight_shape()
        if duration:
            traj.duration_s = duration
        T = traj.duration_s
        traj.sample(0.0, ref)
        wbar0 = np.sqrt(ctrl.w_rest) * ctrl.sigma
        plant.set_state(ref.p_W, ref.v_W, ref.R_WD, ref.omega_D, np.zeros(4), wbar0)
    n_ticks = int(round(T / dt))
    rng = np.random.default_rng(seed)
    jrng = np.random.default_rng(seed + 1000)
    sensors = SensorSuite(params, rng)
    mocap_s = RateSampler(params.rates.mocap_hz)
    imu_s = RateSampler(params.rates.imu_hz)
    spin_s = RateSampler(params.rates.spin_link_hz)
    tilt_s = RateSampler(a.servo_rate_hz)
    delay_s = a.servo_delay_s + tilt_extra
    delay = DelayLine(4, delay_s, capacity=int(delay_s / dt) + 64, initial=0.0)
    stack.estimator.seed(-1.0 / params.rates.mocap_hz, plant.p_W, plant.v_W, plant.R_WB)
    stack.on_imu(0.0, plant.alpha, np.abs(plant.wbar), plant.omega_B)
    stack.start(np.zeros(4))
    if not mission:
        plant.set_motor_setpoint(np.abs(wbar0))
    imu_q: deque = deque()
    mocap_q: deque = deque()
    spin_q: deque = deque()
    tilt_q: deque = deque()
    spin_code = np.abs(plant.wbar).copy()
    eP, eRs, rows = [], [], []
    demo_t, demo_truth, ref_t, ref_rpy = [], [], [], []
    for k in range(n_ticks):
        t = k * dt
        if mission:
            phase = plan.sample(t, ref)
        else:
            traj.sample(t, ref)
            phase = "eight"
        if imu_s.due(t):
            imu_q.append((k + imu_lat, t, *sensors.imu(plant)))
        if mocap_s.due(t):
            mocap_q.append((k + mocap_lat, t, *sensors.mocap(plant)))
        while imu_q and imu_q[0][0] <= k:
            _, ts, am, wm, gm = imu_q.popleft()
            stack.on_imu(ts, am, wm, gm)
        while mocap_q and mocap_q[0][0] <= k:
            _, ts, pm, qm = mocap_q.popleft()
            if mocap_stamp_jitter_us:  # stamped on arrival: capture + transport jitter
                ts = max(ts + jrng.uniform(0.0, mocap_stamp_jitter_us) * 1e-6,
                         stack.estimator.t_mocap_s + 1e-6)
            stack.on_mocap(ts, pm, qm)
        tc = t + (jrng.uniform(0.0, jitter_us) * 1e-6 if jitter_us else 0.0)
        if mission:  # the reference at the controller's time stamp, as the daemon samples it
            plan.sample(tc, ref)
        elif jitter_us:
            traj.sample(tc, ref)
        tilt_due = tilt_s.due(t)
        out = stack.step(tc, ref, tilt_due)
        if tilt_due:
            tilt_q.append((k + cmd_lat, sensors.link_alpha(out.alpha_cmd_rad)))
        if spin_s.due(t):
            spin_q.append((k + cmd_lat, sensors.link_spin(out.wbar_cmd_rad_s)))
        while tilt_q and tilt_q[0][0] <= k:
            delay.push(t, tilt_q.popleft()[1])
        while spin_q and spin_q[0][0] <= k:
            spin_code = spin_q.popleft()[1]
            if not spin_board:
                plant.set_motor_setpoint(spin_code)
        if spin_board and k % 2 == spin_phase:
            plant.set_motor_setpoint(spin_code)
        plant.set_servo_input(delay.value_at(t))
        if mission:  # errors at the reference of the tick time t
            plan.sample(t, ref)
        elif jitter_us:
            traj.sample(t, ref)
        if phase == "eight":
            R = plant.R_WB
            e = ref.p_W - plant.p_W
            eP.append(math.sqrt(float(e @ e)))
            eRs.append(_eR(R, ref.R_WD))
            if demo_metric:
                ref_t.append(tc)
                ref_rpy.append(rpy_from_R(ref.R_WD))
                if k % 10 == 0:
                    demo_t.append(t)
                    demo_truth.append(R.copy())
            if record:
                rows.append((t, *e, *eRs[-1], *plant.alpha, *out.alpha_des_rad))
        plant.step(dt, params.rates.plant_substeps)
        if not np.all(np.isfinite(plant.y)):
            break
    eP_a = np.array(eP)
    eR_a = np.abs(np.array(eRs))
    res = {"mission": mission, "imu_lat": imu_lat, "mocap_lat": mocap_lat, "cmd_lat": cmd_lat,
           "spin_board": spin_board, "spin_phase": spin_phase, "tilt_extra": tilt_extra,
           "jitter_us": jitter_us, "smith_delay": smith_delay, "seed": seed,
           "mocap_stamp_jitter_us": mocap_stamp_jitter_us,
           "n": len(eP), "eP_mean_mm": 1e3 * eP_a.mean(), "eP_max_mm": 1e3 * eP_a.max(),
           "eR_max": [round(float(v), 4) for v in eR_a.max(axis=0)],
           "eR_rms": [round(float(v), 4) for v in np.sqrt((eR_a ** 2).mean(axis=0))]}
    sig = np.array(eRs)[:, 0]
    sig = sig - sig.mean()
    f = np.fft.rfftfreq(len(sig), dt)
    spec = np.abs(np.fft.rfft(sig))
    band = f > 0.3
    res["roll_peak_hz"] = round(float(f[band][np.argmax(spec[band])]), 2)
    if demo_metric:
        rt = np.array(ref_t)
        Rd = [rot_z(y) @ rot_y(p) @ rot_x(r) for r, p, y in ref_rpy]
        j = np.clip(np.searchsorted(rt, np.array(demo_t)), 0, len(rt) - 1)
        m = np.abs(np.array([_eR(R, Rd[i]) for R, i in zip(demo_truth, j, strict=True)]))
        res["eR_max_demo_metric"] = [round(float(v), 4) for v in m.max(axis=0)]
    if record:
        res["_rows"] = np.array(rows)
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mission", action="store_true")
    ap.add_argument("--imu-lat", type=int, default=0)
    ap.add_argument("--mocap-lat", type=int, default=0)
    ap.add_argument("--cmd-lat", type=int, default=0)
    ap.add_argument("--spin-board", action="store_true")
    ap.add_argument("--spin-phase", type=int, default=0, choices=(0, 1))
    ap.add_argument("--tilt-extra", type=float, default=0.0)
    ap.add_argument("--smith-delay", type=float, default=None)
    ap.add_argument("--jitter-us", type=float, default=0.0)
    ap.add_argument("--mocap-stamp-jitter-us", type=float, default=0.0)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--duration", type=float, default=None)
    ap.add_argument("--demo-metric", action="store_true")
    a = ap.parse_args(argv)
    r = run(a.mission, a.imu_lat, a.mocap_lat, a.cmd_lat, a.spin_board, a.spin_phase,
            a.tilt_extra, a.jitter_us, a.seed, a.duration, a.demo_metric, a.smith_delay,
            mocap_stamp_jitter_us=a.mocap_stamp_jitter_us)
    json.dump(r, sys.stdout)
    sys.stdout.write("\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
