"""Fly the plant on the boards in lockstep: the firmware in simavr, or the emulated boards.

Two ways. `fly` is a small 500 Hz loop on one virtual clock around the FlightStack (the
controller alone), the first proof of the firmware in the loop. `lockstep_flight` flies
the daemon's whole flight core (holofc.sim.lockstep, as `holofc demo --lockstep`) on
holofc.sim.world.fw_world.FirmwareWorld or on the python boards, and `imu_path_delay_us`
measures how late each world's IMU link delivers a body rate; `--compare` puts the
eight-shape's figures side by side (firmware/README.md, docs/emulator.md):

    python -m holofc.sim.world.fw_flight --lockstep --compare --scenario eight

`fly`, per tick t = k * 2 ms:

1. the boards run to t: with ``boards="firmware"`` both ELFs in simavr
   (holofc.sim.world.fw_boards) with the sensor codes sampled at the IMU rate held on
   their inputs and the host's bytes of the last tick on the uC board's wire; with
   ``boards="logic"`` the emulated boards (holofc.sim.world.emu_boards, the firmware's C
   logic, bytes delivered at once, as holofc emulate does);
2. the host decodes IMU_DATA into the FlightStack, mocap at 200 Hz;
3. FlightStack.step; SPIN_CMD at 250 Hz and TILT_CMD at the servo rate encoded for
   the next tick (the daemon's order: DISARM, ARM, then commands);
4. BL-Ctrl setpoints into the plant's motors, servo commands (pulse widths read
   from the uC board's timers, or its TILT_CMD codes) through the servo delay into
   the plant; plant.step.

Before t = 0 the boards boot and arm for ``PREFLIGHT_MS`` with the plant held at
the start pose (as on a stand); errors are the true state against the reference.

    python -m holofc.sim.world.fw_flight --scenario hover --duration 5 --boards firmware
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from holofc.control.stack import FlightStack
from holofc.control.tracking import Reference
from holofc.model.actuators import DelayLine, MotorLoop, RateSampler, ServoDynamics
from holofc.params import GAIN_PRESETS, Params
from holofc.protocol import Arm, Disarm, Encoder, FrameDecoder, Link, scales
from holofc.protocol.messages import ImuData, ImuStatus, SpinCmd, TiltCmd, UcState, UcStatus
from holofc.sim.plant.closed_loop import SimConfig, build_trajectory
from holofc.sim.plant.plant import Plant
from holofc.sim.plant.sensors_sim import SensorSuite
from holofc.sim.world.emu_boards import ImuBoard, UcBoard
from holofc.sim.world.fw_boards import IMU, UC, FirmwareBoards, servo_alpha_rad

__all__ = ["FlightConfig", "fly", "PREFLIGHT_MS"]

PREFLIGHT_MS = 60  # boot (< 2 ms), DISARM, ARM, hover SPIN_CMDs before the plant moves
IMU_PHASE_NS = 1_850_000  # the IMU board's power-on after the uC board's (see fly)
BOARDS = ("firmware", "logic")


@dataclass
class FlightConfig:
    scenario: str = "hover"        # hover, rotate, eight (closed_loop's realistic ones)
    duration_s: float | None = 2.0  # None: the scenario's own
    boards: str = "firmware"       # firmware (simavr) or logic (the emulated boards)
    seed: int = 0
    noise: bool = True
    # logic boards only: their IMU frames reach the host this many ticks late (the
    # firmware's IMU path takes ~1.9 ms more: its latest ADC sweep, 0.84 ms on the wire)
    imu_delay_ticks: int = 0

    def __post_init__(self) -> None:
        if self.boards not in BOARDS:
            raise ValueError(f"boards {self.boards!r}: must be one of {', '.join(BOARDS)}")
        if self.imu_delay_ticks and self.boards != "logic":
            raise ValueError("imu_delay_ticks is for boards='logic' (the firmware has its own)")


class _LogicBoards:
    """The emulated boards behind the same calls as FirmwareBoards (bytes at once)."""

    def __init__(self, imu_delay_ticks: int = 0) -> None:
        self.uc, self.imu = UcBoard(), ImuBoard()
        self.imu_queue = [b""] * imu_delay_ticks  # bytes per tick, oldest first
        self.codes: tuple | None = None   # set_imu_codes' (alpha, spin, gyro)
        self.motor_code = [0, 0, 0, 0]
        self.tilt_code: tuple[int, ...] | None = None

    def set_imu_codes(self, *codes) -> None:
        self.codes = codes

    def advance(self, t_ns: int, host: bytes):
        now_ms = t_ns // 1_000_000
        imu = b""
        if self.imu.tick_due(now_ms):
            assert self.codes is not None   # fly sets the codes before the first advance
            imu = b"".join(self.imu.frames(now_ms, *self.codes))
        if self.imu_queue:
            self.imu_queue.append(imu)
            imu = self.imu_queue.pop(0)
        out = self.uc.step(now_ms, host)
        if out.write_motors:
            self.motor_code = list(out.motor_code)
        if out.tilt_changed:
            self.tilt_code = out.tilt_code
        return imu, b"".join(out.tx)


def fly(cfg: FlightConfig, params: Params | None = None) -> dict:
    """Run one flight; returns its summary (tracking, link and board counters, speed)."""
    params = params or Params()
    a = params.actuators
    traj = build_trajectory(SimConfig(scenario=cfg.scenario, mode="realistic",
                                      duration_s=cfg.duration_s))
    dt = 1.0 / params.rates.control_hz
    dt_ns = round(dt * 1e9)
    n_ticks = int(round(traj.duration_s / dt))
    servo = ServoDynamics.from_tf(a.servo_num, a.servo_den, rate_max_rad_s=a.tilt_rate_max_rad_s,
                                  alpha_min_rad=a.tilt_min_rad, alpha_max_rad=a.tilt_max_rad)
    motor = MotorLoop(a.motor_tau_s, params.propeller.wbar_max_rad_s, params.propeller.spin_sign)
    plant = Plant(params, realistic=True, servo=servo, motor=motor)
    stack = FlightStack(params, GAIN_PRESETS["realistic"])
    ref = Reference()
    traj.sample(0.0, ref)
    wbar0 = np.sqrt(stack.controller.w_rest) * stack.controller.sigma
    plant.set_state(ref.p_W, ref.v_W, ref.R_WD, ref.omega_D, np.zeros(4), wbar0)
    plant.set_motor_setpoint(np.abs(wbar0))
    sensors = SensorSuite(params, np.random.default_rng(cfg.seed), noise=cfg.noise)
    if cfg.boards == "firmware":
        sensors.imu_dt_s = dt  # sampled every tick (the gyro model's bias walk per call)
    delay = DelayLine(4, a.servo_delay_s, capacity=int(a.servo_delay_s / dt) + 64, initial=0.0)

    boards: FirmwareBoards | _LogicBoards
    if cfg.boards == "firmware":
        # the IMU board's 4 ms frames complete 1.8-2.0 ms after a host tick when both
        # boards boot at 0 (the ms tick, 21 bytes at 250000 baud), some just after the
        # next one: booted 1.85 ms later they complete 0.1-0.3 ms before a host tick, as
        # the daemon's phase lock puts them
        boards = FirmwareBoards(imu_power_on_ns=IMU_PHASE_NS)
    else:
        boards = _LogicBoards(cfg.imu_delay_ticks)
    enc = Encoder(Link.HOST_TO_UC)
    imu_dec, uc_dec = FrameDecoder(), FrameDecoder()
    last: dict[str, Any] = {"uc": None, "imu": None, "imu_data": 0, "not_armed_ticks": 0}
    servo_cmd: list[tuple[float | None, ...] | None] = [None]

    def run_boards(t_ns: int, host: bytes, t_s: float, flying: bool = True) -> None:
        """Boards to t_ns (their clock), host time t_s; IMU_DATA to the stack if flying."""
        cmd: tuple[float | None, ...] | None
        if isinstance(boards, FirmwareBoards):   # cfg.boards == "firmware"
            step = boards.advance(t_ns, host)
            imu_bytes, uc_bytes = step.imu_bytes, step.uc_bytes
            cmd = tuple(servo_alpha_rad(p) for p in step.servo_pulse_us)
            motor_code = boards.motor_code
        else:
            imu_bytes, uc_bytes = boards.advance(t_ns, host)
            cmd = (None if boards.tilt_code is None
                   else tuple(scales.alpha_code_to_rad(c) for c in boards.tilt_code))
            motor_code = boards.motor_code
        for f in imu_dec.feed(imu_bytes):
            m = f.msg
            if isinstance(m, ImuData) and flying:
                last["imu_data"] += 1
                stack.on_imu(t_s, [scales.alpha_code_to_rad(c) for c in m.alpha_code],
                             [scales.spin_code_to_rad_s(c) for c in m.spin_code],
                             [scales.gyro_code_to_rad_s(c) for c in m.gyro_code])
            elif isinstance(m, ImuStatus):
                last["imu"] = m
        for f in uc_dec.feed(uc_bytes):
            if isinstance(f.msg, UcStatus):
                last["uc"] = f.msg
        plant.set_motor_setpoint([c * scales.SPIN_LSB_RAD_S for c in motor_code])
        if cmd is not None and cmd != servo_cmd[0] and None not in cmd:
            servo_cmd[0] = cmd
            delay.push(t_s, list(cmd))

    # -- pre-flight: boot, DISARM (the session opener), ARM, hover commands; plant held --
    spin_hover = SpinCmd(scales.spin_rad_s_to_code(wbar0)[0].tolist())
    tilt_zero = TiltCmd(scales.alpha_rad_to_code(np.zeros(4))[0].tolist())
    codes = sensors.imu_codes(plant)
    boards.set_imu_codes(*codes)
    for k in range(PREFLIGHT_MS * 1_000_000 // dt_ns):
        host = b""
        if k == 1:
            host = enc.encode(Disarm()) + enc.encode(Arm())
        elif k >= 2 and k % 2 == 0:
            host = enc.encode(spin_hover) + (enc.encode(tilt_zero) if k == 2 else b"")
        run_boards((k + 1) * dt_ns, host, (k + 1) * dt - PREFLIGHT_MS / 1000, flying=False)
    t0_ns = PREFLIGHT_MS * 1_000_000  # the boards' time at the flight's t = 0
    if last["uc"] is None or last["uc"].state != UcState.ARMED:
        raise RuntimeError(f"the uC board did not arm before the flight: {last['uc']}")

    # -- the flight --
    stack.estimator.seed(-1.0 / params.rates.mocap_hz, plant.p_W, plant.v_W, plant.R_WB)
    stack.on_imu(0.0, plant.alpha, np.abs(plant.wbar), plant.omega_B)
    stack.start(np.zeros(4))
    mocap_s = RateSampler(params.rates.mocap_hz)
    imu_s = RateSampler(params.rates.imu_hz)
    spin_s = RateSampler(params.rates.spin_link_hz)
    tilt_s = RateSampler(a.servo_rate_hz)
    host = b""
    e_sum = e_max = 0.0
    eR_max = [0.0, 0.0, 0.0]
    n_err = 0
    stable = True
    wall0 = time.perf_counter()
    for k in range(n_ticks):
        t = k * dt
        traj.sample(t, ref)
        if cfg.boards == "firmware" or imu_s.due(t):
            # the firmware's ADC sweeps all the time (its IMU_DATA the latest sweep): its
            # inputs follow the plant every tick; the emulated board samples at 250 Hz
            boards.set_imu_codes(*sensors.imu_codes(plant))
        run_boards(t0_ns + k * dt_ns, host, t)
        if mocap_s.due(t):
            stack.on_mocap(t, *sensors.mocap(plant))
        tilt_due = tilt_s.due(t)
        out = stack.step(t, ref, tilt_due)
        host = b""
        if spin_s.due(t):
            host += enc.encode_payload(SpinCmd.TYPE, scales.spin_cmd_payload(
                out.wbar_cmd_rad_s.tolist())[0])
        if tilt_due:
            host += enc.encode_payload(TiltCmd.TYPE, scales.tilt_cmd_payload(
                out.alpha_cmd_rad.tolist())[0])
        if last["uc"] is not None and last["uc"].state != UcState.ARMED:
            last["not_armed_ticks"] += 1
        e_p = ref.p_W - plant.p_W
        en = math.sqrt(float(e_p @ e_p))
        R_BD = plant.R_WB.T @ ref.R_WD
        e_R = (0.5 * (R_BD[2, 1] - R_BD[1, 2]), 0.5 * (R_BD[0, 2] - R_BD[2, 0]),
               0.5 * (R_BD[1, 0] - R_BD[0, 1]))
        if not math.isfinite(en) or en > 5.0:
            stable = False
            break
        e_sum += en
        e_max = max(e_max, en)
        n_err += 1
        for i in range(3):
            eR_max[i] = max(eR_max[i], abs(e_R[i]))
        plant.set_servo_input(delay.value_at(t))
        plant.step(dt, params.rates.plant_substeps)
    wall_s = time.perf_counter() - wall0
    sim_s = n_err * dt
    summary = {
        "scenario": cfg.scenario, "boards": cfg.boards, "imu_delay_ticks": cfg.imu_delay_ticks,
        "duration_s": round(sim_s, 6),
        "stable": stable and n_err == n_ticks,
        "position_error_m": {"mean": e_sum / n_err if n_err else math.nan, "max": e_max},
        "orientation_error_rad": {"max_roll": eR_max[0], "max_pitch": eR_max[1],
                                  "max_yaw": eR_max[2]},
        "imu_data_frames": last["imu_data"],
        "uc_not_armed_ticks": last["not_armed_ticks"],
        "host_imu_link": imu_dec.counters.as_dict(),
        "host_uc_link": uc_dec.counters.as_dict(),
        "uc_status": None if last["uc"] is None else last["uc"].fields(),
        "imu_status": None if last["imu"] is None else last["imu"].fields(),
        "wall_s": round(wall_s, 3), "realtime_factor": round(sim_s / wall_s, 3) if wall_s else None,
    }
    if isinstance(boards, FirmwareBoards):   # cfg.boards == "firmware"
        uc, imu = boards.stats(UC), boards.stats(IMU)
        summary["simavr"] = {
            "uc_loop_max_ms": uc["loop_max_cycles"] / 20_000,
            "imu_loop_max_ms": imu["loop_max_cycles"] / 20_000,
            "bus_contests": uc["bus_contests"], "uc_arb_lost": uc["twi_arb_lost"],
            "imu_arb_lost": imu["twi_arb_lost"], "bus_recoveries": uc["bus_gpio_stops"],
            "blctrl_writes": uc["blctrl_writes"], "blctrl_reads": uc["blctrl_reads"],
        }
        boards.close()
    return summary


# -- the daemon's flight core on the boards, in lockstep (holofc.sim.lockstep) ------------
def demo_params() -> Params:
    """The parameters `holofc demo --lockstep` flies without --params (realistic gains)."""
    p = Params()
    return p.replace(controller=p.controller.replace(gains_preset="realistic"),
                     gains=GAIN_PRESETS["realistic"])


def lockstep_flight(scenario: str = "eight", duration_s: float | None = None,
                    boards: str = "firmware", *, seed: int = 0, imu_delay_us: int = 0,
                    params: Params | None = None, imu_path: str = "real") -> dict:
    """One `holofc demo --lockstep` flight (ground script, FlightCore, the demo's gains) on
    the boards given; imu_delay_us is added to the IMU path's latency (python boards: the
    firmware's own IMU path delay, measured by imu_path_delay_us). Its figures: tracking
    against the plant, the links' and the boards' counters, the speed."""
    from holofc.sim.lockstep import LockstepConfig, Transport, run_lockstep

    if imu_delay_us and boards != "python":
        raise ValueError("imu_delay_us is for boards='python' (the firmware has its own)")
    tr = Transport.PTY
    if imu_delay_us:
        tr = dataclasses.replace(tr, imu_ns=tr.imu_ns + int(imu_delay_us) * 1000)
    cfg = LockstepConfig(scenario=scenario, duration_s=duration_s, seed=seed, transport=tr,
                         boards=boards, imu_path=imu_path)
    wall0, cpu0 = time.perf_counter(), time.process_time()
    res = run_lockstep(cfg, params or demo_params())
    wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    c = res.counters
    w = c["world"]
    row = {
        "boards": boards, "imu_delay_us": imu_delay_us, "imu_path": imu_path,
        "scenario": scenario, "seed": seed,
        "outcome": res.outcome, "reason": res.reason,
        "position_error_m": res.truth["position_error_m"],
        "orientation_error_rad": res.truth["orientation_error_rad"],
        "host_imu_link": {k: c["imu_decoder"][k] for k in ("ok", "crc_errors", "lost",
                                                           "garbage_bytes", "duplicates")},
        "host_uc_link": {k: c["uc"][k] for k in ("frames_sent", "rx_ok", "rx_crc_errors",
                                                 "rx_lost", "board_rx_ok",
                                                 "board_rx_crc_errors", "board_timeouts",
                                                 "board_i2c_errors")},
        "board": {"uc_state": w["uc_state"], "uc_timeouts": w["uc_timeouts"],
                  "imu_data_emitted": w["imu_data_emitted"],
                  "uc_status_out": w["uc_status_out"]},
        "failsafe_events": c["failsafe_events"], "faults": c["faults"],
        "sim_s": res.sim_s, "wall_s": round(wall, 2), "cpu_s": round(cpu, 2),
        "realtime_factor": round(res.sim_s / wall, 3), "realtime_factor_cpu": round(
            res.sim_s / cpu, 3),
    }
    if boards == "firmware":
        row["board"].update(uc_board=w["uc_board"], imu_board=w["imu_board"],
                            simavr=w["simavr"], board_resets=w["board_resets"])
        res.world.close()
    return row


def imu_path_delay_us(boards: str, *, f_hz: float = 2.0, gyro_bandwidth_hz: float | None = None,
                      seconds: float = 3.0, imu_path: str = "real") -> int:
    """How late a body rate reaches the host over the IMU link, open loop: the plant on
    rails turning about x at A sin(2 pi f t), each IMU_DATA decoded when its last byte
    arrives (the firmware: dated by simavr; python: at its 2 ms step), the delay that fits
    the decoded gyro codes best (25 us grid). gyro_bandwidth_hz: the gyro model's output
    filter (default 40 Hz; 2500 Hz takes it out and leaves the boards' own path);
    imu_path: the world's (EmulatedWorld.imu_path; the python boards' frames leave
    world.imu_path_ns after their step)."""
    from holofc.protocol.messages import ImuData as _ImuData
    from holofc.sim.world.fw_world import FirmwareWorld, make_world

    params = Params()
    if gyro_bandwidth_hz is not None:
        params = params.replace(sensors=params.sensors.replace(
            gyro_bandwidth_hz=gyro_bandwidth_hz))
    amp = 1.0   # rad/s: 70 codes of the gyro's 10 bits

    def rails(t_s: float):
        w = amp * math.sin(2 * math.pi * f_hz * t_s)
        return np.array([0.0, 0.0, 1.0]), np.zeros(3), np.eye(3), np.array([w, 0.0, 0.0]), \
            np.zeros(4)

    world = make_world(boards, params, sensor_noise=False, ground_z_m=None,
                       start_p_W=(0.0, 0.0, 1.0), imu_path=imu_path)
    world.rails = rails
    dec = FrameDecoder()
    got: list[tuple[float, float]] = []
    fw = world if isinstance(world, FirmwareWorld) else None   # timed: its chunks dated
    for j in range(int(seconds / 0.002)):
        if fw is not None:
            chunks, _ = fw.sense_timed(j)
        else:   # the python boards' frames leave their own path late (EmulatedWorld)
            data, _ = world.sense(j)
            chunks = [(j * 2_000_000 + world.imu_path_ns, data)] if data else []
        for t_ns, data in chunks:
            for f in dec.feed(data):
                if isinstance(f.msg, _ImuData):
                    got.append((t_ns * 1e-9, scales.gyro_code_to_rad_s(f.msg.gyro_code[0])))
        fw.actuate_timed(j) if fw is not None else world.actuate(j)
    if fw is not None:
        fw.close()
    a = np.array(got[len(got) // 10:])   # after the filter's start
    best = min(range(0, 15000, 25), key=lambda d_us: float(np.mean(
        (a[:, 1] - amp * np.sin(2 * math.pi * f_hz * (a[:, 0] - d_us * 1e-6))) ** 2)))
    return best


def compare_table(rows: list[dict]) -> str:
    """The eight's figures side by side (markdown)."""
    lines = ["| boards | outcome | position error mean / max [mm] | max roll / pitch / yaw "
             "[mrad] | IMU frames ok / CRC / lost | uC frames sent / board rx ok / timeouts / "
             "I2C errors | real time (wall, CPU) |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        pe, oe, il, ul = (r["position_error_m"], r["orientation_error_rad"],
                          r["host_imu_link"], r["host_uc_link"])
        name = r["boards"] + (f" + {r['imu_delay_us'] / 1000:g} ms IMU delay"
                              if r["imu_delay_us"] else "")
        if r.get("imu_path", "real") != "real":
            name += f" (IMU path {r['imu_path']})"
        mm = (f"{pe['mean'] * 1e3:.2f} / {pe['max'] * 1e3:.2f}" if pe["mean"] is not None
              else "-")
        lines.append(
            f"| {name} | {r['outcome']} | {mm} | {oe['max_roll'] * 1e3:.1f} / "
            f"{oe['max_pitch'] * 1e3:.1f} / {oe['max_yaw'] * 1e3:.1f} | {il['ok']} / "
            f"{il['crc_errors']} / {il['lost']} | {ul['frames_sent']} / {ul['board_rx_ok']} / "
            f"{ul['board_timeouts']} / {ul['board_i2c_errors']} | {r['realtime_factor']:.2f}x, "
            f"{r['realtime_factor_cpu']:.2f}x |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--scenario", default="hover", choices=("hover", "rotate", "eight"))
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="seconds (default: the scenario's own)")
    p.add_argument("--boards", default="firmware", choices=(*BOARDS, "python"),
                   help="firmware, logic (this loop); --lockstep: firmware or python")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--imu-delay-ticks", type=int, default=0, metavar="N",
                   help="logic boards: IMU frames N ticks late")
    p.add_argument("--lockstep", action="store_true",
                   help="fly the daemon's flight core in lockstep (holofc demo --lockstep) "
                   "instead of this loop's FlightStack")
    p.add_argument("--imu-delay-us", type=int, default=0, metavar="US",
                   help="--lockstep, python boards: add US to the IMU path's latency")
    p.add_argument("--compare", action="store_true",
                   help="--lockstep: the python boards (IMU path instant, as before issue 20, "
                   "and real), and the firmware, with the IMU path delays measured open loop "
                   "first: a table")
    p.add_argument("--imu-path", default="real", choices=("real", "instant"),
                   help="--lockstep, python boards: the IMU board's path (default real)")
    args = p.parse_args(argv)
    if args.compare:
        delays = {b: {"with_gyro_model": imu_path_delay_us(b),
                      "boards_only": imu_path_delay_us(b, gyro_bandwidth_hz=2500.0)}
                  for b in ("python", "firmware")}
        print(json.dumps({"imu_path_delay_us": delays}), flush=True)
        rows = []
        for boards, path in (("python", "instant"), ("python", "real"), ("firmware", "real")):
            rows.append(lockstep_flight(args.scenario, args.duration, boards, seed=args.seed,
                                        imu_path=path))
            print(json.dumps(rows[-1]), flush=True)
        print(compare_table(rows))
        return 0 if all(r["outcome"] == "completed" for r in rows) else 1
    if args.lockstep:
        if args.boards not in ("python", "firmware"):
            p.error("--lockstep: --boards python or firmware")
        r = lockstep_flight(args.scenario, args.duration, args.boards, seed=args.seed,
                            imu_delay_us=args.imu_delay_us, imu_path=args.imu_path)
        print(json.dumps(r, indent=1))
        return 0 if r["outcome"] == "completed" else 1
    if args.boards == "python":
        p.error("--boards python: with --lockstep (this loop's emulated boards are 'logic')")
    s = fly(FlightConfig(args.scenario, args.duration, args.boards, args.seed,
                         imu_delay_ticks=args.imu_delay_ticks))
    print(json.dumps(s, indent=1))
    return 0 if s["stable"] else 1


if __name__ == "__main__":
    raise SystemExit(main())
