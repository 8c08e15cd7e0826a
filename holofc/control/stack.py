"""The vehicle-side computation between measurements and commands, as one object.

FlightStack = estimator + tracking controller (16)-(23) + the servo path of
Sect. IV-C ((27), Smith predictor with C(s), Butterworth on measured alpha). The
offline simulator's realistic mode and the daemon (on emulated boards or in flight)
step this same object; only who calls on_imu / on_mocap / step, and when, differs
(ARCHITECTURE.md, "one controller, three clocks").

With holofc._native built (holofc.native, chosen at construction) step() is one
compiled call, holofc._native.Stack: the estimator's fill, B2 on the measured tilt,
the law (16)-(23) (the controller's own compiled Law), (27), the Smith predictor (its
own compiled Smith) and the spins' square roots, in the float order of the Python
definitions below, which stay the readable form and the fallback (tests/test_native.py
pins the two together). It writes the same arrays the Python path writes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from holofc import native as _native_sel
from holofc.control.estimator import PoseEstimator
from holofc.control.latency import LiftBias, MocapLatency
from holofc.control.servo import Butterworth2, SmithPredictor, TiltIntegrator
from holofc.control.servo_adapt import (
    ServoDelayAdapter,
    ServoModelAdapter,
    pole_scale,
    rebuild_smith,
)
from holofc.control.tracking import ControllerInput, ControlOutput, Reference, TrackingController
from holofc.params import Gains, Params
from holofc.slotstate import CompiledSlotted, Slotted

try:    # the per-sample twins (used where the compiled Stack is, self._c)
    from holofc._native import latency_lead as _lead_c
    from holofc._native import servo_delay_imu as _servo_imu_c
except ImportError:     # not built: self._c is None, the Python methods run
    _lead_c = _servo_imu_c = None

__all__ = ["FlightStack", "StackOutput"]


def _G_EST(params: Params) -> tuple:
    """(b1, b0, a1, a0) of (28) normalised."""
    from holofc.model.actuators import normalized_servo_tf
    a = params.actuators
    return tuple(float(c) for c in normalized_servo_tf(a.servo_num, a.servo_den))


@dataclass(slots=True)
class StackOutput(Slotted):
    """Commands of one step (arrays reused by the next step)."""

    control: ControlOutput
    alpha_des_rad: np.ndarray = field(default_factory=lambda: np.zeros(4))   # (27)
    alpha_cmd_rad: np.ndarray = field(default_factory=lambda: np.zeros(4))   # to the servos
    wbar_cmd_rad_s: np.ndarray = field(default_factory=lambda: np.zeros(4))  # signed


class FlightStack(CompiledSlotted):
    ATT_POLE_RATIO = 1.1   # attitude / position pole scale after the servo identification
    # in slots: read every tick, and pickled at every log open (holofc.slotstate)
    __slots__ = ("params", "dt_s", "controller", "estimator", "tilt", "smith", "alpha_filter",
                 "use_measured_alpha", "use_measured_spin", "_sigma", "alpha_meas_rad",
                 "wbar_meas_rad_s", "t_imu_s", "x", "out", "_c", "latency", "servo_adapt",
                 "lift", "_ref_lift", "_ref_lift_a", "__dict__")

    def __init__(self, params: Params, gains: Gains | None = None):
        self.params = params
        a, c, r = params.actuators, params.controller, params.rates
        self.dt_s = 1.0 / r.control_hz
        self.controller = TrackingController(params, gains)
        self.estimator = PoseEstimator(r.mocap_hz, c.velocity_filter_hz)
        self.latency = MocapLatency(c.mocap_latency_s,
                                    from_stamps=c.mocap_latency_source == "stamps")
        # the vertical acceleration (24) misses, in (18) (holofc.control.latency.LiftBias):
        # the law is handed the reference with p_dd_d,z - b_z, i.e. (18)'s K_p1 term on
        # (24)'s p_dd + b_z (a copy of the reference that shares all but a_W)
        self.lift = LiftBias() if c.lift_bias else None
        self._ref_lift = Reference()
        self._ref_lift_a = self._ref_lift.a_W.data   # its a_W written without numpy indexing
        self.tilt = TiltIntegrator(4, a.tilt_min_rad, a.tilt_max_rad, clip_to_end_stops=True)
        # the predictor's delay: the nominal T times smith_delay_scale (params; 'Margin')
        self.smith = (SmithPredictor(4, dt_s=self.dt_s,
                                     delay_s=a.servo_delay_s * c.smith_delay_scale,
                                     kp=c.smith_kp, ki=c.smith_ki, kd=c.smith_kd,
                                     tf_s=c.smith_tf_s, butter_fc_hz=c.butterworth_hz,
                                     model_rate_max_rad_s=a.tilt_rate_max_rad_s,
                                     alpha_min_rad=a.tilt_min_rad, alpha_max_rad=a.tilt_max_rad)
                      if c.smith_predictor else None)
        sm = self.smith
        self.servo_adapt = None
        if sm is not None and c.smith_delay_adapt:
            self.servo_adapt = (ServoModelAdapter(sm.delay_s, self.dt_s,
                                                  (sm.b1, sm.b0, sm.a1, sm.a0))
                                if c.smith_scale_adapt else
                                ServoDelayAdapter(sm.delay_s, self.dt_s))
        # measured alpha, filtered (used when controller.tilt_feedback = 'measured')
        self.alpha_filter = Butterworth2(c.butterworth_hz, r.control_hz, 4)
        self.use_measured_alpha = c.tilt_feedback == "measured"
        self.use_measured_spin = c.spin_feedback == "measured"
        self._sigma = [float(v) for v in params.propeller.spin_sign]
        self.alpha_meas_rad = np.zeros(4)
        self.wbar_meas_rad_s = np.zeros(4)
        self.t_imu_s = -np.inf
        self.x = ControllerInput()
        self.out = StackOutput(self.controller.out)
        self._c = self._make_native()

    # -- the compiled step ---------------------------------------------------------------
    def _make_native(self):
        """holofc._native.Stack bound to this stack's arrays, or None (the Python path)."""
        nat = _native_sel.native
        ctrl, sm = self.controller, self.smith
        if nat is None or ctrl._law is None or (sm is not None and sm._c is None):
            return None
        c = nat.Stack(*self._native_args())
        c.set_filter_state(self.alpha_filter._z1, self.alpha_filter._z2)
        return c

    def _native_args(self) -> tuple:
        ctrl, sm = self.controller, self.smith
        x, out, cout, t, bw = self.x, self.out, ctrl.out, self.tilt, self.alpha_filter
        arrays = (self.alpha_meas_rad, self.wbar_meas_rad_s, x.p_W, x.v_W, x.R_WB, x.omega_B,
                  x.alpha_rad, x.w_meas, ctrl.model._buf, ctrl._nu_b, ctrl._zb, ctrl._u,
                  cout.e_P_W, cout.e_R, cout.w, cout.w_dot, cout.w_alpha, cout.spin_saturated,
                  cout.tilt_rate_saturated, t.alpha_des_rad, t.clipped, t.clip_count, bw.y,
                  out.alpha_des_rad, out.alpha_cmd_rad, out.wbar_cmd_rad_s)
        return (ctrl._law, None if sm is None else sm._c, self.estimator, cout, arrays,
                (self.dt_s, t.alpha_min_rad, t.alpha_max_rad, bw.b0, bw.b1, bw.b2, bw.a1, bw.a2),
                (t.clip_to_end_stops, self.use_measured_alpha, self.use_measured_spin,
                 ctrl.use_measured_spin), self._sigma)

    def _sync(self) -> None:
        """The compiled step's state into the Python objects' (B2's z1, z2 and (27)'s
        float list), as the Python path keeps it."""
        if self._c is not None:
            bw = self.alpha_filter
            bw._z1, bw._z2 = self._c.filter_state()
            self.tilt._a = self.tilt.alpha_des_rad.tolist()

    # copies and pickles carry the Python path's state and rebuild the compiled object
    def __getstate__(self) -> dict:
        self._sync()
        state = super().__getstate__()
        state.pop("_ref_lift_a", None)   # a memoryview of _ref_lift.a_W: made on loading
        return state

    def __setstate__(self, state) -> None:
        super().__setstate__(state)
        if "latency" not in state:  # a pickle from before the latency compensation
            self.latency = MocapLatency(0.0)
        if "servo_adapt" not in state:  # ... and before the delay identification
            self.servo_adapt = None
        if "lift" not in state:  # ... and before the lift bias
            self.lift = None
        if "_ref_lift" not in state:
            self._ref_lift = Reference()
        self._ref_lift_a = self._ref_lift.a_W.data

    # -- measurements --------------------------------------------------------------------
    def on_imu(self, t_s: float, alpha_rad, wbar_abs_rad_s, omega_B_rad_s) -> None:
        c = self._c
        if c is not None:  # one compiled call, the same as below (estimator.on_gyro too)
            c.on_imu(t_s, alpha_rad, wbar_abs_rad_s, omega_B_rad_s)
        else:
            self.alpha_meas_rad[:] = alpha_rad
            self.wbar_meas_rad_s[:] = wbar_abs_rad_s
            self.estimator.on_gyro(t_s, omega_B_rad_s)
        self.t_imu_s = t_s
        ad = self.servo_adapt
        if ad is not None:  # the servo's delay from the readbacks (servo_adapt)
            sm = self.smith
            assert sm is not None      # an adapter is made only with the Smith predictor
            coef = None
            if type(ad) is ServoDelayAdapter:   # (exactly: a subclass has its own on_imu)
                # compiled with the stack (holofc._native.servo_delay_imu, the same floats
                # in on_imu's order); NotImplemented: a case it leaves to the method
                yd = sm.delayed_model_alpha_rad
                delay = (NotImplemented if self._c is None else
                         _servo_imu_c(ad, t_s, alpha_rad, yd))
                if delay is NotImplemented:
                    delay = ad.on_imu(t_s, alpha_rad, yd)
            elif isinstance(ad, ServoModelAdapter):
                new = ad.on_imu_cmd(t_s, alpha_rad, sm.delayed_model_alpha_rad, sm.alpha_cmd_rad)
                delay = None
                if new is not None:
                    delay, k = new
                    b1, b0, a1, a0 = ad.coef
                    coef = (b1 * k, b0 * k * k, a1 * k, a0 * k * k)   # G_est(s / k)
            else:
                delay = ad.on_imu(t_s, alpha_rad, sm.delayed_model_alpha_rad)
            if delay is not None:
                self._sync()
                self.smith = rebuild_smith(sm, delay, coef)
                if self._c is not None:
                    self._c = self._make_native()

    def on_mocap(self, t_s: float, p_W, q_WB, valid: bool = True,
                 age_s: float | None = None) -> bool:
        """A pose dated t_s on our clock (its arrival, as far as the mocap link can tell):
        taken as captured the compensated latency earlier, its velocity led over that age
        (holofc.control.latency); age_s: the link's measured arrival - capture (None: not
        known, the prior stays)."""
        lat = self.latency
        lat.observe(age_s)
        ok = self.estimator.on_mocap(lat.capture_time(t_s), p_W, q_WB, valid)
        if ok:
            est, pdd = self.estimator, self.controller.model.p_ddot_W
            lb = self.lift
            if lb is not None:   # (the velocity before the latency lead below)
                lb.on_pose(est.t_pose_s, est._v[2], float(pdd[2]))
            # compiled with the stack (holofc._native.latency_lead, lead_velocity's floats
            # in its order); NotImplemented: a case it leaves to the method
            if (self._c is None or type(lat) is not MocapLatency
                    or _lead_c(lat, est, pdd) is NotImplemented):
                lat.lead_velocity(est, pdd)
        return ok

    # -- control -------------------------------------------------------------------------
    def start(self, alpha_meas_rad=None, w0=None) -> None:
        """Seed (27) with the measured tilt angles (alpha(t0)) and the dynamic extension."""
        a0 = self.alpha_meas_rad if alpha_meas_rad is None else np.asarray(alpha_meas_rad, float)
        self.tilt.reset(a0)
        if self.smith is not None:
            self.smith.reset(a0)
        self.alpha_filter.reset(a0)
        if self._c is not None:
            self._c.set_filter_state(self.alpha_filter._z1, self.alpha_filter._z2)
        self.controller.reset(w0)
        if self.lift is not None:
            self.lift.reset()
        self.out.alpha_des_rad[:] = a0
        self.out.alpha_cmd_rad[:] = a0

    def step(self, t_s: float, ref: Reference, tilt_due: bool) -> StackOutput:
        """One 500 Hz step at time t_s; tilt_due: this step's tilt command is sent."""
        lb = self.lift
        if lb is not None:   # (18) on (24) + b_z: the reference's p_dd_d,z - b_z
            sh = self._ref_lift
            sh.p_W, sh.v_W, sh.j_W, sh.R_WD = ref.p_W, ref.v_W, ref.j_W, ref.R_WD
            sh.omega_D, sh.omega_dot_D, sh.omega_ddot_D = (ref.omega_D, ref.omega_dot_D,
                                                           ref.omega_ddot_D)
            a = ref.a_W
            ax, ay, az = (a.tolist() if type(a) is np.ndarray else   # (or a sequence)
                          (float(a[0]), float(a[1]), float(a[2])))
            m = self._ref_lift_a
            m[0], m[1], m[2] = ax, ay, az - lb.b_z_m_s2  # type: ignore[assignment]  # float64
            ref = sh
        c = self._c
        if c is not None:  # one compiled call, the same computation as below
            sat = c.step(t_s, ref, tilt_due)
            if sat:
                if sat < 0:  # A lost rank: tracking.py's least-squares path, then the servos
                    ctrl = self.controller
                    ctrl._output_side(-sat, ctrl.w, self.dt_s)
                    c.servo(tilt_due)
                else:
                    self.controller._count(sat)
            return self.out
        x = self.x
        self.estimator.fill(t_s, x)
        a_filt = self.alpha_filter.step(self.alpha_meas_rad)
        x.alpha_rad[:] = a_filt if self.use_measured_alpha else self.tilt.alpha_des_rad
        if self.use_measured_spin:  # Sect. IV-A: the model at the measured spins
            x.w_meas[:] = [sg * v * v for sg, v in zip(self._sigma,
                                                       self.wbar_meas_rad_s.tolist(),
                                                       strict=True)]
        cout = self.controller.step(self.dt_s, ref, x)
        alpha_des = self.tilt.step(cout.w_alpha, self.dt_s)                     # (27)
        out = self.out
        out.alpha_des_rad[:] = alpha_des
        if self.smith is not None:
            out.alpha_cmd_rad[:] = self.smith.step(alpha_des, self.alpha_meas_rad, tilt_due)
        else:
            out.alpha_cmd_rad[:] = alpha_des
        # signed square root of the signed squares w, on floats (3 numpy calls cost more)
        sqrt = math.sqrt
        out.wbar_cmd_rad_s[:] = [sqrt(v) if v >= 0.0 else -sqrt(-v) for v in cout.w.tolist()]
        return out

    def catch_up(self, n_ticks: int) -> None:
        """The loop missed n_ticks steps (a stall): the servos held the last TILT_CMD that
        long, so the Smith predictor's model is advanced n_ticks with that command held
        (a step with no sample due), as the servos were, instead of resuming the stall
        behind them. (The ring the demo showed after a 100 ms stall is not this: it is a
        lightly damped mode of the loop that a stall excites; docs/operations.md.)"""
        sm = self.smith
        if sm is None or n_ticks <= 0:
            return
        a_des, a_meas = self.out.alpha_des_rad, self.alpha_meas_rad
        for _ in range(min(n_ticks, 1000)):
            sm.step(a_des, a_meas, False)

    def set_gains(self, gains: Gains) -> None:
        """The law's gains, tuned values: the pre-takeoff identification's pole scales
        (apply_servo_ident) stay applied on them. (A parameter set in flight names the
        tuned gains; installed as they are it undid the scaling: measured, campaign seed
        2026 flights 231 and 452 on the envelope, a k_H or K_p set on a 1.9x-late servo
        lost control or saturated.)"""
        if "_gains0" in self.__dict__:
            self._gains0 = gains
        self.controller.set_gains(self._pole_scaled(gains))

    def _pole_scaled(self, g: Gains) -> Gains:
        """g with the position poles of (18) scaled by ident_pole_scale f and those of (20)
        by ident_pole_scale_att (gains x f, f^2, f^3); g itself when both are 1."""
        f = getattr(self, "ident_pole_scale", 1.0)
        f_w = getattr(self, "ident_pole_scale_att", 1.0)
        if f == 1.0 and f_w == 1.0:
            return g

        def sc(v, n, x):
            return tuple(y * x ** n for y in v)
        return g.replace(K_p1=sc(g.K_p1, 1, f), K_p2=sc(g.K_p2, 2, f), K_p3=sc(g.K_p3, 3, f),
                         K_w1=sc(g.K_w1, 1, f_w), K_w2=sc(g.K_w2, 2, f_w),
                         K_w3=sc(g.K_w3, 3, f_w))

    def apply_servo_ident(self, k: float, delay_s: float) -> None:
        """The pre-takeoff identification's servo (servo_adapt.ServoPreflightIdent): the
        Smith predictor's model G_est(s / k) delayed delay_s, the online adaptation
        restarted from it, and the poles of (18) and (20) scaled by f <= 1 (the gains
        by f, f^2, f^3; servo_adapt.pole_scale: the servo's phase lag at the crossover
        kept within 5 % of the model's). Measured: 0.62-0.71x servos with 1.7-1.9x
        delays are lost with the predictor's model right, kept with the poles at 0.7x."""
        sm = self.smith
        if sm is not None:
            # never below the configured delay: a predictor late is benign, one early by
            # the fit's error is not (smith_delay_scale's reason; measured: the datasheet
            # eight at the identified ~19 ms flew 19 % worse at its max than at 25 ms)
            self._delay0_s = getattr(self, "_delay0_s", None) or sm.delay_s
            delay_pred_s = max(delay_s, self._delay0_s)
            b1, b0, a1, a0 = self._servo_coef0 = getattr(self, "_servo_coef0", None) or (
                sm.b1, sm.b0, sm.a1, sm.a0)
            self._sync()
            self.smith = rebuild_smith(sm, delay_pred_s,
                                       (b1 * k, b0 * k * k, a1 * k, a0 * k * k))
            ad = self.servo_adapt
            if ad is not None:
                ad.delay_s = delay_pred_s
                if isinstance(ad, ServoModelAdapter):
                    ad.k = k
                    ad._zoh = None
                ad._restart()
            if self._c is not None:
                self._c = self._make_native()
        # the poles: the attitude loop's crossover ~ its triple pole K_w1 / 3 (20); the
        # model's lag at the nominal delay + 2 ms of the readings' path as the reference
        g = self._gains0 = getattr(self, "_gains0", None) or self.controller._gains
        coef0 = getattr(self, "_servo_coef0", None) or _G_EST(self.params)
        self.ident_pole_scale = f = pole_scale(
            coef0, k, delay_s, self.params.actuators.servo_delay_s + 0.002,
            min(g.K_w1) / 3.0)
        # the attitude poles less slowed than the position's (f_w = min(1, 1.1 f)): the
        # cascade keeps its separation. Measured (envelope runs 99/911, 99/744: servo
        # 0.61x / 0.68x, 1.97x / 1.91x late, f 0.65): f on both oscillated (0.132 rad
        # swings) / 8.0 cm max; 0.9 f on attitude lost 911; 1.1 f: stable, 6.7 / 6.4 cm
        self.ident_pole_scale_att = min(1.0, self.ATT_POLE_RATIO * f)
        if f < 1.0:
            self.controller.set_gains(self._pole_scaled(g))
