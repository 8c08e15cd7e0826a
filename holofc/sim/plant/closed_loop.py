"""Offline closed loop: the controller against the complete model, on a virtual clock.

Two modes (Sect. V):

- ideal (V-A): the TrackingController at 500 Hz on the true state of the complete
  model (1)-(5); ideal actuators (alpha_dot = w_alpha, w integrated exactly); no
  noise, no delays, no end stops.
- realistic (V-B): the flight core the daemon runs (holofc.core.pipeline.FlightCore:
  estimator, controller, (27), Smith predictor, and the supervisor with its failsafes)
  in lockstep with the emulated boards (holofc.sim.lockstep): sensors at their rates
  and resolutions through the boards' serial frames (mocap 200 Hz with noise, IMU
  250 Hz: tilt 10 bit, spin 8 bit, gyro 10 bit, with noise), commands through the uC
  board (spin 8 bit at 250 Hz, tilt 10 bit at the servo rate) into the servo (28) with
  transport delay, rate limit and end stops and the BL-Ctrl speed loop. The paper's
  runs start in hover on the trajectory: the vehicle is moved along it (on rails)
  while the core arms, as it would after a take-off, and is released at t = 0, when
  the core starts flying the trajectory as it is (FlightCore.fly_mission). The paths
  add no latency by default (Transport.PAPER: the sensors read and the commands
  applied within the same 2 ms step, the paper's loop); *_latency_ticks add some.

Errors are measured against the true state, not the estimate.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from holofc import native as native_sel
from holofc.control.mission import AsIs, Mission
from holofc.control.servo_adapt import ServoPreflightIdent
from holofc.control.tracking import ControllerInput, Reference, TrackingController
from holofc.control.trajectory import (
    Trajectory,
    eight_shape,
    hover_at_attitude,
    rotate_on_spot,
    rotate_sinusoid,
)
from holofc.model.so3 import rpy_from_R
from holofc.params import GAIN_PRESETS, Params
from holofc.sim.plant.plant import IDX, Plant

if TYPE_CHECKING:
    from holofc.control.trajfile import FileTrajectory

__all__ = ["SimConfig", "SimResult", "build_trajectory", "run_sim", "SCENARIOS", "MODES",
           "LaunchRefusedError"]

SCENARIOS = ("hover", "rotate", "eight")

# `stable` means all of these held over the whole run (the criteria): a run that
# chatters at 0.6 m is not stable, though it never reaches the 5 m where it is stopped.
UNSTABLE_E_P_M = 0.5       # |e_P|
UNSTABLE_E_R_RAD = 0.5     # any component of e_R (19)
SAT_HELD_S = 1.0           # realistic: some saturation bit set for this long without a break
DIVERGED_E_P_M = 5.0       # the run is stopped here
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
    # realistic: latencies on the paths between the boards and the core, in 2 ms ticks
    # (holofc.sim.lockstep.Transport). All 0: the paper's loop, sensors read and commands
    # applied within the same tick; the emulator on ptys is about command_latency_ticks=1.
    imu_latency_ticks: int = 0            # IMU_DATA reaches the core N ticks after sampling
    mocap_latency_ticks: int = 0          # a pose reaches it N ticks after capture
    command_latency_ticks: int = 0        # SPIN_CMD/TILT_CMD reach the uC board N ticks later
    # realistic: how the simulated vehicle departs from the controller's model: a profile
    # name (holofc.sim.plant.realism.PROFILES), a TOML path or a Realism; the paper-sim and flight
    # profiles are calibrated in docs/results.md
    realism: object = "datasheet"
    # a trajectory file (holofc.control.trajfile) flown instead of the scenario: a path
    # or a FileTrajectory; scenario is then "trajectory" (its phase name)
    trajectory: object = None

    def __post_init__(self) -> None:
        if self.trajectory is not None:
            self.scenario = "trajectory"
            if self.attitude is not None:
                raise ValueError("attitude applies to the hover scenario, not to a "
                                 "trajectory file")
        elif self.scenario not in SCENARIOS:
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
        for name in ("imu_latency_ticks", "mocap_latency_ticks", "command_latency_ticks"):
            v = getattr(self, name)
            if not (isinstance(v, int) and 0 <= v <= 50):
                raise ValueError(f"{name} = {v!r}: must be an integer in [0, 50]")
        if self.mode == "ideal" and self.realism not in ("datasheet", None):
            raise ValueError("realism profiles apply to the realistic mode (the ideal mode "
                             "is the controller on the true state of the nominal model)")
        if self.mode == "realistic" and not self.quantization:
            raise ValueError("quantization=False: the realistic loop runs the boards' serial "
                             "frames, whose codes are the quantization")


@dataclass
class SimResult:
    config: SimConfig
    columns: tuple[str, ...]
    data: np.ndarray                     # rows x columns
    summary: dict = field(default_factory=dict)

    def col(self, name: str) -> np.ndarray:
        return self.data[:, self.columns.index(name)]


def build_trajectory(cfg: SimConfig) -> Trajectory | FileTrajectory:
    """The paper's scenario for this mode (Sects. V-A, V-B, VI-A, Table III), or the
    trajectory file of cfg.trajectory."""
    if cfg.trajectory is not None:
        from holofc.control import trajfile

        ftraj = (cfg.trajectory if isinstance(cfg.trajectory, trajfile.FileTrajectory)
                 else trajfile.load(cfg.trajectory))
        if cfg.duration_s is not None:
            ftraj.duration_s = min(ftraj.duration_s, cfg.duration_s)
        return ftraj
    traj: Trajectory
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


class _Errors:
    """True tracking errors and the recorded traces, per control tick (both modes).

    add() only copies the tick's state into a block; every BLOCK ticks (and at flush())
    the block is evaluated in a few array operations: the per-tick cost is the copies,
    not the errors. A run that diverged is therefore stopped at the end of its block (at
    most BLOCK - 1 ticks late); its statistics stop exactly at the tick it diverged."""

    BLOCK = 1000

    def __init__(self, cfg: SimConfig, n_ticks: int, dt: float, plant):
        self.cfg = cfg
        self.data = np.full((n_ticks // cfg.record_every + 1, len(COLUMNS)), np.nan)
        self.n_rec = 0
        self.eP_sum = self.eP_sq = self.eP_max = 0.0
        self.eR_max = [0.0, 0.0, 0.0]
        self.n_err = 0                # ticks evaluated and kept
        self.spin_sum = 0.0           # mean |wbar| over the last second: its sum and count
        self.spin_n = 0
        self.last_second_from = n_ticks - int(round(1.0 / dt))
        self.sat_ticks = 0
        self.sat_run = 0                  # consecutive saturated ticks
        self.sat_run_limit = int(round(SAT_HELD_S / dt))
        self.stable = True
        self.unstable_reason: str | None = None   # first criterion that failed, with its time
        self.count_saturation = cfg.mode == "realistic"  # ideal runs clip nothing
        self.diverged = False
        # where the mocap markers' origin O_B is from the CoM (the error is O_B's, as
        # measured; 0 unless a realism profile offsets the CoM)
        self._offset_B = np.array(plant.marker_offset_B, dtype=float)
        # the block's columns: t, y, R_WB (row-major), p_d, R_WD, alpha_des, H, saturation
        ny, na = plant.y.shape[0], len(plant.alpha)
        widths = (("t", 1), ("y", ny), ("R", 9), ("pd", 3), ("Rd", 9), ("ad", na), ("H", 1),
                  ("sat", 1))
        self._col = {}
        c = 0
        for name, w in widths:
            self._col[name] = slice(c, c + w)
            c += w
        self._block = np.zeros((self.BLOCK, c))
        nat = native_sel.native
        self._put = nat.Rows(self._block).put if nat is not None else self._put_py
        self._i = 0

    def _put_py(self, i: int, *parts) -> None:
        """Rows.put on numpy: the parts one after another into row i of the block."""
        row = self._block[i]
        k = 0
        for part in parts:
            a = np.ravel(part)
            row[k:k + a.size] = a
            k += a.size

    def _fail(self, t: float, why: str) -> None:
        if self.stable:
            self.stable = False
            self.unstable_reason = f"{why} at t = {t:.3f} s"

    def add(self, t: float, y, R, ref: Reference, alpha_des, H: float, sat: int) -> bool:
        """One tick at t: the plant's state y and R_WB before it moves on, the reference,
        the commanded tilts; False when the run diverged (known at the block's end)."""
        i = self._i
        self._put(i, t, y, R, ref.p_W, ref.R_WD, alpha_des, H, sat)
        self._i = i + 1
        if i + 1 < self.BLOCK:
            return True
        return self.flush()

    def flush(self) -> bool:
        """Evaluate the ticks added since the last block; False when the run diverged."""
        n = self._i
        self._i = 0
        if n == 0 or self.diverged:
            return not self.diverged
        b, col = self._block[:n], self._col
        t, y, pd, ad, H = b[:, 0], b[:, col["y"]], b[:, col["pd"]], b[:, col["ad"]], b[:, col["H"]]
        R = b[:, col["R"]].reshape(n, 3, 3)
        Rd = b[:, col["Rd"]].reshape(n, 3, 3)
        sat = b[:, col["sat"].start].astype(np.int64)
        # products written out elementwise, not matmul: numpy hands matmul to BLAS, whose
        # i386 OpenBLAS kernels round by the arrays' alignment (the same run twice
        # differed there, deploy/README.md); these are the same operations every run
        o = self._offset_B
        pW = y[:, 0:3]
        if o.any():
            pW = pW + np.stack([R[:, i, 0] * o[0] + R[:, i, 1] * o[1] + R[:, i, 2] * o[2]
                                for i in range(3)], axis=1)
        e_p = pd - pW
        enorm = np.sqrt(e_p[:, 0] ** 2 + e_p[:, 1] ** 2 + e_p[:, 2] ** 2)

        def bd(a: int, b: int) -> np.ndarray:   # (R^T R_WD)[a, b] per tick
            return R[:, 0, a] * Rd[:, 0, b] + R[:, 1, a] * Rd[:, 1, b] + R[:, 2, a] * Rd[:, 2, b]

        # e_R (19): vee of the skew part of R_BD = R^T R_WD
        e_R = 0.5 * np.stack((bd(2, 1) - bd(1, 2), bd(0, 2) - bd(2, 0), bd(1, 0) - bd(0, 1)),
                             axis=1)
        with np.errstate(invalid="ignore"):
            bad = ~np.isfinite(enorm) | (enorm > DIVERGED_E_P_M)
        n_keep = int(np.argmax(bad)) if bad.any() else n
        # saturation runs, tick by tick (rarely any): up to and including a diverged tick
        n_sat = min(n_keep + 1, n)
        first = []   # (tick, order, why): the earliest failure is the one reported
        if not sat[:n_sat].any():
            self.sat_run = 0
        else:
            held = None
            for j, sj in enumerate(sat[:n_sat].tolist()):
                if sj:
                    self.sat_ticks += 1
                    self.sat_run += 1
                    if held is None and self.sat_run > self.sat_run_limit:
                        held = j
                else:
                    self.sat_run = 0
            if held is not None and self.count_saturation:
                first.append((held, 0, f"saturated for more than {SAT_HELD_S:g} s"))
        if n_keep < n:
            first.append((n_keep, 1, f"diverged (|e_P| > {DIVERGED_E_P_M:g} m)"))
        en, eR = enorm[:n_keep], np.abs(e_R[:n_keep])
        for order, hit, why in ((2, en > UNSTABLE_E_P_M, f"|e_P| > {UNSTABLE_E_P_M:g} m"),
                                (3, eR.max(axis=1, initial=0.0) > UNSTABLE_E_R_RAD,
                                 f"|e_R| > {UNSTABLE_E_R_RAD:g} rad")):
            if hit.any():
                first.append((int(np.argmax(hit)), order, why))
        if first:
            j, _, why = min(first)
            self._fail(float(t[j]), why)
        if n_keep:
            self.eP_sum += float(np.sum(en))
            self.eP_sq += float(np.sum(en * en))
            self.eP_max = max(self.eP_max, float(np.max(en)))
            m = eR.max(axis=0)
            self.eR_max = [max(self.eR_max[i], float(m[i])) for i in range(3)]
        k0 = self.n_err
        ks = np.arange(k0, k0 + n_keep)
        last = ks >= self.last_second_from
        if last.any():
            self.spin_sum += float(np.sum(np.mean(np.abs(y[:n_keep, 17:21][last]), axis=1)))
            self.spin_n += int(np.count_nonzero(last))
        js = np.flatnonzero(ks % self.cfg.record_every == 0)
        if js.size:
            rows = self.data[self.n_rec:self.n_rec + js.size]
            yj = y[js]
            rows[:, 0] = t[js]
            rows[:, 1:4] = pW[js]
            rows[:, 4:7] = pd[js]
            rows[:, 7:10] = e_p[js]
            rows[:, 10:13] = e_R[js]
            rows[:, 13:16] = rpy_from_R(R[js])
            rows[:, 16:19] = rpy_from_R(Rd[js])
            rows[:, 19:23] = yj[:, 13:17]
            rows[:, 23:27] = ad[js]
            rows[:, 27:31] = yj[:, 17:21]
            rows[:, 31] = H[js, 0]
            rows[:, 32] = np.hypot.reduce(yj[:, 17:21] * np.abs(yj[:, 17:21]), axis=1)
            rows[:, 33] = sat[js]
            self.n_rec += js.size
        self.n_err += n_keep
        if n_keep < n:
            self.diverged = True
            return False
        return True

    def summary(self, n_ticks: int, dt: float, plant) -> dict:
        self.flush()
        n = self.n_err
        mean = self.eP_sum / n if n else math.nan
        std = math.sqrt(max(self.eP_sq / n - mean * mean, 0.0)) if n else math.nan
        finite = bool(np.all(np.isfinite(plant.y)))
        stable = bool(self.stable and finite and n == n_ticks)
        reason = self.unstable_reason
        if not stable and reason is None:
            reason = "non-finite state" if not finite else "ended early"
        return {"duration_s": round(n * dt, 6),
                "stable": stable, "unstable_reason": reason,
                "position_error_m": {"mean": mean, "max": self.eP_max, "std": std},
                "orientation_error_rad": {"max_roll": self.eR_max[0],
                                          "max_pitch": self.eR_max[1],
                                          "max_yaw": self.eR_max[2]},
                "mean_spin_rad_s": self.spin_sum / self.spin_n if self.spin_n else math.nan,
                "final_alpha_rad": plant.alpha.tolist(),
                "final_rpy_rad": list(rpy_from_R(plant.R_WB)),
                "saturated_ticks": self.sat_ticks}


def run_sim(cfg: SimConfig, params: Params | None = None) -> SimResult:
    """Run one scenario; returns traces and the summary of the issue's --json output."""
    params = params or Params()
    traj = build_trajectory(cfg)
    dt = 1.0 / params.rates.control_hz
    n_ticks = int(round(traj.duration_s / dt))
    gains = _gains(params, cfg)
    t_wall0 = time.perf_counter()
    if cfg.mode == "realistic":
        summary, err, plant = _run_realistic(cfg, params.replace(gains=gains), traj, n_ticks, dt)
    else:
        summary, err, plant = _run_ideal(cfg, params, gains, traj, n_ticks, dt)
    wall = time.perf_counter() - t_wall0
    out: dict[str, Any] = {"scenario": cfg.scenario, "mode": cfg.mode}
    out.update(err.summary(n_ticks, dt, plant))
    out.update(summary)
    sim_time = err.n_err * dt
    out.update({"nullspace": cfg.nullspace, "seed": cfg.seed, "wall_time_s": wall,
                "realtime_factor": sim_time / wall if wall > 0 else math.inf})
    return SimResult(cfg, tuple(COLUMNS), err.data[:err.n_rec], out)


def _run_ideal(cfg, params, gains, traj, n_ticks, dt):
    plant = Plant(params)
    # the paper's ideal runs have no actuator limits: nothing clipped; the flags and
    # saturation_counters say where the prototype's limits would have been exceeded
    ctrl = TrackingController(params, gains, limits=False)
    # the trajectory as the daemon's missions sample it (one compiled call when built)
    mission = Mission([(cfg.scenario, AsIs(traj))])
    # start on the trajectory (so the eight-shape has no initial velocity error)
    ref = Reference()
    mission.sample(0.0, ref)
    wbar0 = np.sqrt(ctrl.w_rest) * ctrl.sigma
    plant.set_state(ref.p_W, ref.v_W, ref.R_WD, ref.omega_D, np.zeros(4), wbar0)
    err = _Errors(cfg, n_ticks, dt, plant)
    # the controller reads the true state where the plant keeps it: views into y (the
    # ideal run's measurement is the state), and R_WB written once a tick
    y = plant.y
    x = ControllerInput()
    x.p_W, x.v_W, x.omega_B, x.alpha_rad = y[IDX.p], y[IDX.v], y[IDX.omega], y[IDX.alpha]
    R = x.R_WB
    measured_spin = ctrl.use_measured_spin
    substeps = params.rates.plant_substeps
    t_wall0 = time.perf_counter()
    show = cfg.progress and sys.stderr.isatty()
    for k in range(n_ticks):
        t = k * dt
        mission.sample(t, ref)
        plant.rotation_into(R)
        if measured_spin:
            wb = plant.wbar
            x.w_meas[:] = wb * np.abs(wb)
        cout = ctrl.step(dt, ref, x)
        plant.set_ideal_inputs(cout.w_dot, cout.w_alpha)
        if not err.add(t, y, R, ref, x.alpha_rad, cout.H, cout.saturation):
            break
        plant.step(dt, substeps)
        if show and k % 500 == 0:
            _progress(k / n_ticks, t_wall0)
    if show:
        _progress(1.0, t_wall0)
        sys.stderr.write("\n")
    return ({"H_final": float(ctrl.H()),
             "limits_exceeded_counters": vars(ctrl.counters).copy(),
             "servo_rate_hz": None, "servo_delay_s": None, "realism": None}, err, plant)


class LaunchRefusedError(RuntimeError):
    """The core refused the realistic run's launch (its reason in the message: e.g. the
    pre-takeoff servo identification's); a sweep counts the run as refused."""


class LaunchScript:
    """The paper's run-up (module doc): arm on rails, release and fly at t_launch_s.

    The core arms as in any flight (its checks, the uC board's ARMED report); the
    simulator's daemon config lets it arm in the air and in motion."""

    def __init__(self, traj: Trajectory, scenario: str, wbar0, t_launch_s: float = 0.4,
                 t_arm_s: float = 0.1):
        self.traj, self.scenario, self.wbar0 = traj, scenario, np.asarray(wbar0, float)
        self.t_launch_s, self.t_arm_s = t_launch_s, t_arm_s
        self.state = "rails"
        self.flew = False
        self.t_end_s = None
        self.arm_refusals: list[str] = []
        self._ref = Reference()
        self._armed = False
        self._asked = False

    def rails(self, t_s: float):
        """The vehicle's state on the trajectory at simulator time t_s (before launch)."""
        ref = self._ref
        self.traj.sample(t_s - self.t_launch_s, ref)
        return ref.p_W, ref.v_W, ref.R_WD, ref.omega_D, self.wbar0

    def attach(self, world, core) -> None:
        self.world = world
        world.plant.ground_z_m = None  # free flight, as in the paper's simulations
        world.rails = self.rails
        world.plant.set_state(*self.rails(0.0)[:4], np.zeros(4), self.wbar0)

    def on_reply(self, rid: int, obj) -> None:
        self._asked = False
        if obj.get("ok"):
            self._armed = True
        else:
            self.arm_refusals.append(obj.get("reason", ""))

    def poll(self, t_s: float, core):
        if self.state != "rails":   # every tick of the flight: nothing more to do
            return None
        from holofc.core.inout import Request
        from holofc.protocol.messages import UcState

        if not self._armed:
            if t_s >= self.t_arm_s and not self._asked:
                self._asked = True
                return Request(1, "cmd/arm", None)
            return None
        if t_s + 1e-9 >= self.t_launch_s:
            if core.uc.state != UcState.ARMED:
                raise RuntimeError("the uC board did not report ARMED before the launch")
            mission = Mission([(self.scenario, AsIs(self.traj))])
            ok, why = core.fly_mission(t_s, self.scenario, mission, self.rails(t_s)[0])
            if not ok:
                raise LaunchRefusedError(f"the simulator's launch was refused: {why}")
            self.world.rails = None
            self.state = "flying"
            self.flew = True
        return None


def _run_realistic(cfg, params, traj, n_ticks, dt):
    from holofc.sim.lockstep import LockstepConfig, Transport, run_lockstep
    from holofc.sim.plant.realism import load_realism

    realism = load_realism(cfg.realism)
    a = params.actuators
    servo_rate = cfg.servo_rate_hz or a.servo_rate_hz
    servo_delay = a.servo_delay_s if cfg.servo_delay_s is None else cfg.servo_delay_s
    params = params.replace(actuators=a.replace(servo_delay_s=servo_delay,
                                                servo_rate_hz=servo_rate),
                            rates=params.rates.replace(tilt_link_hz=servo_rate))
    tick = 2_000_000
    # (the realism profile's mocap latency and jitter lockstep adds to the mocap path)
    transport = Transport(imu_ns=cfg.imu_latency_ticks * tick, imu_jitter_ns=0,
                          uc_ns=cfg.command_latency_ticks * tick, uc_jitter_ns=0,
                          mocap_ns=cfg.mocap_latency_ticks * tick, mocap_jitter_ns=0,
                          compute_ns=0)
    ctrl = TrackingController(params, params.gains)  # for w_rest and the spin signs
    wbar0 = np.sqrt(ctrl.w_rest) * ctrl.sigma
    ref0 = Reference()
    traj.sample(0.0, ref0)
    if math.acos(max(-1.0, min(1.0, float(ref0.R_WD[2, 2])))) > 1.0:
        raise ValueError("realistic runs arm as the daemon does: the trajectory must start "
                         "within 1 rad of level")
    # armed on the rails, the servos' pre-takeoff identification first (its doublet,
    # then the launch; holofc.control.servo_adapt.ServoPreflightIdent)
    c = params.controller
    t_ident = (ServoPreflightIdent.HOLD_S + 3 * ServoPreflightIdent.STEP_S + 0.05
               if c.smith_preflight_ident and c.smith_predictor else 0.0)
    script = LaunchScript(traj, cfg.scenario, wbar0, t_launch_s=0.4 + t_ident)
    t_launch = script.t_launch_s
    lcfg = LockstepConfig(scenario="hover", seed=cfg.seed, transport=transport,
                          core_phase_ns=0, sensor_noise=cfg.noise, realism=realism,
                          # the run-up arms in the air and in motion, near the trajectory
                          failsafe={"arm_max_height_m": 5.0, "arm_max_speed_m_s": 1.0,
                                    "arm_max_rate_rad_s": 5.0, "arm_max_tilt_rad": 1.0},
                          daemon={"imu_phase_lock": False})
    show = cfg.progress and sys.stderr.isatty()
    t_wall0 = time.perf_counter()
    state = {"k": 0, "err": None,   # the errors are measured on the world's plant
             "R": np.zeros((3, 3))}

    def after_tick(core, world, t_s, out) -> bool:
        if script.state != "flying":
            return False
        k = state["k"]
        if k >= n_ticks:
            return True
        plant = world.plant
        err = state["err"]
        if err is None:
            err = state["err"] = _Errors(cfg, n_ticks, dt, plant)
        st = core.stack
        c = st.out.control
        state["k"] = k + 1
        if show and k % 500 == 0:
            _progress(k / n_ticks, t_wall0)
        R = state["R"]
        plant.rotation_into(R)
        return not err.add(t_s - t_launch, plant.y, R, core.ref, st.out.alpha_des_rad, c.H,
                           c.saturation)

    res = run_lockstep(lcfg, params, script=script, after_tick=after_tick,
                       until_s=t_launch + traj.duration_s + 0.01)
    if show:
        _progress(1.0, t_wall0)
        sys.stderr.write("\n")
    core = res.core
    st = core.stack
    err = state["err"]
    if err is None:
        raise RuntimeError("the simulated flight never left the rails")
    summary = {
        "H_final": float(st.controller.H()),
        "saturation_counters": vars(st.controller.counters).copy(),
        "servo_rate_hz": servo_rate, "servo_delay_s": servo_delay,
        "realism": realism.name,
        "mocap": {"accepted": st.estimator.counters.accepted,
                  "rejected": st.estimator.counters.rejected + core.mocap.n_rejected},
        "tilt_clip_steps": int(st.tilt.clip_total),
        # the margin's adaptations at the end (holofc.control.latency, servo_adapt)
        "smith_delay_s": None if st.smith is None else st.smith.delay_s,
        "smith_delay_rebuilds": 0 if st.servo_adapt is None else st.servo_adapt.rebuilds,
        "smith_k": getattr(st.servo_adapt, "k", None),
        "mocap_latency_compensated_s": st.latency.latency_s,
        "latency_ticks": {"imu": cfg.imu_latency_ticks, "mocap": cfg.mocap_latency_ticks,
                          "command": cfg.command_latency_ticks},
        "supervisor": {"final_state": core.sup.state.name,
                       "failsafe_events": core.sup.failsafe_events,
                       "faults": sorted(f.value for f in core.sup.faults)},
    }
    return summary, err, res.world.plant
