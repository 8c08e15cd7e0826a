"""The simulated vehicle: complete model (1)-(5) plus actuator dynamics, integrated.

State y (25 floats): p_W(3), v_W(3), q_WB(4: w x y z), omega_B(3), alpha(4), wbar(4),
servo internal state x2(4). Inputs are held over a step (zero-order hold, as the
daemon and the boards do):

- ideal actuators (Sect. V-A): alpha_dot = w_alpha and w(t) = w_k + w_dot_k (t - t_k)
  exactly, as the controller commands them, no limits (the paper's ideal runs);
- realistic actuators (Sect. V-B): the servo (28) fed by the delayed, sampled tilt
  command, with its rate limit and end stops, and the BL-Ctrl speed loop fed by the
  8-bit spin setpoint.

A step of the tilt rate (a new w_alpha, or a servo command through the feedthrough
of (28)) is an impulsive internal torque: the body rate jumps so that the total
angular momentum is conserved (VehicleModel.tilt_jump_domega), then the ODE is
integrated with classical RK4.
"""

from __future__ import annotations

import math

import numpy as np

from holofc import native as native_sel
from holofc.model.dynamics import BodyState, JointMotion, VehicleModel
from holofc.model.so3 import R_to_quat, quat_to_R
from holofc.params import Params

__all__ = ["Plant", "IDX"]


class IDX:
    p = slice(0, 3)
    v = slice(3, 6)
    q = slice(6, 10)
    omega = slice(10, 13)
    alpha = slice(13, 17)
    wbar = slice(17, 21)
    x2 = slice(21, 25)
    N = 25


def _quat_dot(q, omega, out):
    qw, qx, qy, qz = q
    wx, wy, wz = omega
    out[0] = -0.5 * (qx * wx + qy * wy + qz * wz)
    out[1] = 0.5 * (qw * wx + qy * wz - qz * wy)
    out[2] = 0.5 * (qw * wy + qz * wx - qx * wz)
    out[3] = 0.5 * (qw * wz + qx * wy - qy * wx)


class Plant:
    """Complete model and actuators, stepped with a fixed-step RK4."""

    def __init__(self, params: Params, realistic: bool = False, model: VehicleModel | None = None,
                 servo=None, motor=None):
        self.params = params
        if model is None:
            aero = None
            if params.aero.enabled:
                from holofc.model.aero import RotorAero
                aero = RotorAero(params.aero)
            model = VehicleModel(params, aero=aero)
        self.model = model
        self.realistic = realistic
        self.servo = servo    # holofc.model.actuators.ServoDynamics (realistic)
        self.motor = motor    # holofc.model.actuators.MotorLoop (realistic)
        if realistic and (servo is None or motor is None):
            raise ValueError("a realistic plant needs a servo and a motor model")
        self.y = np.zeros(IDX.N)
        self.y[IDX.q] = (1.0, 0.0, 0.0, 0.0)
        self.t_s = 0.0
        n = self.model.rotors.n
        # held inputs
        self.w_alpha = np.zeros(n)        # ideal: tilt rate [rad/s]
        self.w_dot = np.zeros(n)          # ideal: d/dt of the signed square
        self.servo_u = np.zeros(n)        # realistic: delayed tilt command [rad]
        self.motor_cmd = np.zeros(n)      # realistic: |wbar| setpoint [rad/s]
        self.external_force_W = None
        self.external_torque_B = None
        # where the motion-capture markers' origin O_B is from the centre of mass, in F_B
        # (0: the model's CoM at O_B, Sect. II-A; a realism profile's CoM offset c gives -c)
        self.marker_offset_B = np.zeros(3)
        # flat ground at z = ground_z_m (None: free flight, the paper's simulations)
        self.ground_z_m: float | None = None
        self.on_ground = False
        self._dy = np.zeros(IDX.N)
        self._body = BodyState(np.zeros(3), np.zeros(3), np.eye(3), np.zeros(3))
        self._k = [np.zeros(IDX.N) for _ in range(4)]
        self._ytmp = np.zeros(IDX.N)
        # the compiled RK4 step (holofc._native) when built; else, and with the aero
        # terms or a non-diagonal I_B (which the compiled body has not), the numpy
        # definition (step_reference)
        self._native = self._native_body()
        self._motor_put = self._motor_writer()

    # copies and pickles rebuild the compiled body from the constants (the emulator
    # deep-copies its plant for the warm-up)
    def __getstate__(self) -> dict:
        state = self.__dict__.copy()
        state["_native"] = state["_native"] is not None
        state.pop("_motor_put", None)
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._native = self._native_body() if state["_native"] else None
        self._motor_put = self._motor_writer()

    def _motor_writer(self):
        """put(0, w1, .., wn) into motor_cmd, compiled (holofc._native.Rows on it as one
        row), or None: set_motor_setpoint's `motor_cmd[:] = list` cost ~4k instructions
        in numpy's sequence assignment, at the uC board's 250 Hz spin commands."""
        nat = native_sel.native
        return None if nat is None else nat.Rows(self.motor_cmd.reshape(1, -1)).put

    @property
    def _use_reference(self) -> bool:
        return self._native is None

    def _native_body(self):
        nat = native_sel.native
        m = self.model
        I_B = m.I_B
        if nat is None or m.aero is not None or np.any(I_B != np.diag(np.diag(I_B))):
            return None
        rs = m.rotors
        # one flat tuple of floats per rotor: X_Pi, z0, y0, O x z0, O x y0, and the
        # thrust's factor sigma_i (times the rotor's thrust_scale, 1 for the nominal model)
        rotors = [tuple(float(v) for v in (*rs.x[:, i], *rs.z0[:, i], *rs.y0[:, i],
                                           *rs.O_z0[:, i], *rs.O_y0[:, i],
                                           rs.sigma[i] * rs.thrust_scale[i]))
                  for i in range(rs.n)]
        body = nat.Body(rotors, tuple(float(v) for v in m.I_P),
                        tuple(float(I_B[i, i]) for i in range(3)), 1.0 / m.mass_kg,
                        -float(m.g_W[2]), tuple(float(c) for c in m.maps.c_T),
                        tuple(float(c) * m.maps.drag_sign for c in m.maps.c_Q))
        if self.realistic:
            sv, mo = self.servo, self.motor
            body.set_servo(sv.b1, sv.b0, sv.a1, sv.a0, sv.rate_max_rad_s, sv.alpha_min_rad,
                           sv.alpha_max_rad, sv.rate_limit, sv.end_stops,
                           sv.hold_x2_when_clipped)
            body.set_motor(mo.tau_up_s, mo.tau_down_s, mo.wbar_max_rad_s, mo.directions)
        return body

    # -- state access ----------------------------------------------------------------------
    def set_state(self, p_W, v_W, R_WB, omega_B, alpha, wbar) -> None:
        y = self.y
        y[IDX.p] = p_W
        y[IDX.v] = v_W
        y[IDX.q] = R_to_quat(np.asarray(R_WB, dtype=float))
        y[IDX.omega] = omega_B
        y[IDX.alpha] = alpha
        y[IDX.wbar] = wbar
        if self.realistic:
            y[IDX.x2] = self.servo.equilibrium_state(np.asarray(alpha, dtype=float))
            self.servo_u[:] = alpha
            self.motor_cmd[:] = np.abs(wbar)

    @property
    def p_W(self) -> np.ndarray:
        return self.y[IDX.p]

    @property
    def v_W(self) -> np.ndarray:
        return self.y[IDX.v]

    @property
    def p_origin_W(self) -> np.ndarray:
        """Position of O_B, the body frame's origin the mocap reports (= p_W unless the
        centre of mass is offset)."""
        off = self.marker_offset_B
        if not off.any():
            return self.y[IDX.p]
        return self.y[IDX.p] + self.R_WB @ off

    @property
    def R_WB(self) -> np.ndarray:
        """R_WB of the state's quaternion: a new array (rotation_into)."""
        R = np.empty((3, 3))
        self.rotation_into(R)
        return R

    def rotation_into(self, R_out: np.ndarray) -> None:
        """R_WB into the 3x3 float64 array R_out (so3.quat_to_R; compiled when built, and
        then without allocating)."""
        if self._native is None:
            R_out[:] = quat_to_R(self.y[IDX.q])
        else:
            self._native.rotation(self.y, R_out)

    @property
    def q_WB(self) -> np.ndarray:
        return self.y[IDX.q]

    @property
    def omega_B(self) -> np.ndarray:
        return self.y[IDX.omega]

    @property
    def alpha(self) -> np.ndarray:
        return self.y[IDX.alpha]

    @property
    def wbar(self) -> np.ndarray:
        return self.y[IDX.wbar]

    def joint_motion(self, y=None) -> JointMotion:
        """alpha_dot, alpha_ddot, wbar_dot of the actuators at state y (default: now)."""
        y = self.y if y is None else y
        alpha, wbar = y[IDX.alpha], y[IDX.wbar]
        if self.realistic:
            ad, add, _ = self.servo.derivatives(alpha, y[IDX.x2], self.servo_u)
            wd = self.motor.derivatives(wbar, self.motor_cmd)
            return JointMotion(ad, add, wd)
        n = len(alpha)
        return JointMotion(self.w_alpha.copy(), np.zeros(n),
                           self.w_dot / (2.0 * np.maximum(np.abs(wbar), 1e-6)))

    def angular_momentum_W(self) -> np.ndarray:
        """Total angular momentum about O_B, world frame (conserved without torques)."""
        jm = self.joint_motion()
        L_B = self.model.angular_momentum_B(self.omega_B, self.alpha, jm.alpha_dot, self.wbar)
        return self.R_WB @ L_B

    # -- inputs ----------------------------------------------------------------------------
    def set_ideal_inputs(self, w_dot, w_alpha) -> None:
        """Ideal actuators: tilt rate w_alpha and spin-square rate w_dot for the next step."""
        if self._native is not None:  # the same, compiled: one call
            self._native.ideal_inputs(self.y, self.w_alpha, self.w_dot, w_alpha, w_dot)
            return
        new = np.asarray(w_alpha, dtype=float)
        self._apply_tilt_rate_jump(new - self.w_alpha)
        self.w_alpha[:] = new
        self.w_dot[:] = w_dot

    def set_servo_input(self, u_rad) -> None:
        """Realistic: the (already delayed) tilt command now seen by the servos; a step
        of it steps alpha_dot through the servo's feedthrough, and the body rate jumps
        to conserve the momentum (compiled: Body.servo_input, the lines below)."""
        if self._native is not None and self.realistic:
            self._native.servo_input(self.y, self.servo_u, u_rad)
            return
        self.set_servo_input_reference(u_rad)

    def set_servo_input_reference(self, u_rad) -> None:
        """set_servo_input's definition (ServoDynamics.velocity_jump, tilt_jump)."""
        u = np.asarray(u_rad, dtype=float)
        if np.any(u != self.servo_u):
            y = self.y
            dad = self.servo.velocity_jump(y[IDX.alpha], y[IDX.x2], self.servo_u, u)
            self._apply_tilt_rate_jump(dad)
            self.servo_u[:] = u

    def set_motor_model(self, motor) -> None:
        """Realistic: a new BL-Ctrl model from now on (a sagging battery's limits)."""
        self.motor = motor
        if self._native is not None:
            self._native.set_motor(motor.tau_up_s, motor.tau_down_s, motor.wbar_max_rad_s,
                                   motor.directions)

    def apply_impulse(self, impulse_W, angular_impulse_B) -> None:
        """Add a force and a torque held over the coming step as their impulses (N s in W,
        N m s in B): v jumps by I/m, omega_B by J(alpha)^-1 L. First-order splitting of a
        slowly varying disturbance (wind gusts), exact in the limit of short steps; the
        compiled RK4 step carries no external wrench."""
        y = self.y
        m = self.model.mass_kg
        ix, iy, iz = impulse_W
        y[3] += ix / m
        y[4] += iy / m
        y[5] += iz / m
        lx, ly, lz = (float(v) for v in angular_impulse_B)
        if lx or ly or lz:
            if self._native is not None:
                dw = self._native.solve_inertia(y[IDX.alpha], (lx, ly, lz))
            else:
                dw = self.model.solve_inertia(y[IDX.alpha], np.array([lx, ly, lz]))
            y[10] += dw[0]
            y[11] += dw[1]
            y[12] += dw[2]

    def set_motor_setpoint(self, wbar_cmd_rad_s) -> None:
        """Realistic: |wbar| setpoints received by the BL-Ctrls (n numbers)."""
        put = self._motor_put
        if put is not None and len(wbar_cmd_rad_s) == self.motor_cmd.shape[0]:
            put(0, *wbar_cmd_rad_s)
        else:
            self.motor_cmd[:] = wbar_cmd_rad_s

    def _apply_tilt_rate_jump(self, delta_alpha_dot) -> None:
        if self.model.I_P[0] > 0 and np.any(delta_alpha_dot != 0.0):
            y = self.y
            if self._use_reference:
                y[IDX.omega] += self.model.tilt_jump_domega(y[IDX.alpha], delta_alpha_dot)
            else:
                dw = self._native.tilt_jump(y[IDX.alpha], delta_alpha_dot)
                y[10] += dw[0]
                y[11] += dw[1]
                y[12] += dw[2]

    # -- dynamics --------------------------------------------------------------------------
    def derivative(self, y: np.ndarray, out: np.ndarray) -> np.ndarray:
        body = self._body
        body.p_W = y[IDX.p]
        body.v_W = y[IDX.v]
        body.R_WB = quat_to_R(y[IDX.q])
        body.omega_B = y[IDX.omega]
        jm = self.joint_motion(y)
        p_ddot, omega_dot = self.model.accelerations(
            body, y[IDX.alpha], y[IDX.wbar], jm, self.external_force_W, self.external_torque_B)
        out[IDX.p] = y[IDX.v]
        out[IDX.v] = p_ddot
        _quat_dot(y[IDX.q], y[IDX.omega], out[IDX.q])
        out[IDX.omega] = omega_dot
        out[IDX.alpha] = jm.alpha_dot
        out[IDX.wbar] = jm.wbar_dot
        if self.realistic:
            _, _, x2d = self.servo.derivatives(y[IDX.alpha], y[IDX.x2], self.servo_u)
            out[IDX.x2] = x2d
        else:
            out[IDX.x2] = 0.0
        return out

    def step(self, dt: float, substeps: int = 1) -> bool:
        """Advance dt with `substeps` classical RK4 steps; inputs held. Returns whether
        the integration left every state finite (before the ground's contact, which
        only sets the height and the velocity)."""
        body = self._native   # (None: the reference; _use_reference, read inline here)
        if body is None:
            return self.step_reference(dt, substeps)
        if self.realistic:   # the end stops' clamp included
            finite = body.step(self.y, self.servo_u, self.motor_cmd, dt, substeps, True)
        else:
            finite = body.step(self.y, self.w_alpha, self.w_dot, dt, substeps, False)
        self._ground_contact(dt)
        self.t_s += dt
        return finite

    # how fast the landing gear rolls a body that touched down tilted onto its feet (rad/s;
    # a ~0.3 m gear under gravity: a 0.1 rad tilt settles in ~30 ms)
    GEAR_LEVELLING_RAD_S = 3.0

    def _ground_contact(self, dt: float) -> None:
        """Flat ground: the vehicle cannot sink below it (a descent ends there, at rest),
        and while the thrust does not lift it, it stays put, its heading kept, rolled level
        by the gear at GEAR_LEVELLING_RAD_S (no sliding model: enough for take-off and
        landing in the emulator). The levelling is a rotation the gyro and the mocap see
        as one motion; a body set level (and to heading 0) in one step jumped in attitude
        (a 0.07 rad touchdown tilt is off the estimator's 0.055 rad gate between two poses:
        a re-anchoring, and the mocap_jump failsafe in the landing)."""
        if self.ground_z_m is None:
            self.on_ground = False
            return
        y = self.y
        if y[2] > self.ground_z_m + 1e-6:
            self.on_ground = False
            return
        if self._use_reference:
            body = self._body
            body.p_W, body.v_W = y[IDX.p], y[IDX.v]
            body.R_WB, body.omega_B = quat_to_R(y[IDX.q]), y[IDX.omega]
            z_ddot = self.model.accelerations(body, y[IDX.alpha], y[IDX.wbar],
                                              self.joint_motion())[0][2]
        else:
            k = self._k[0]
            if self.realistic:
                self._native.derivative(y, self.servo_u, self.motor_cmd, True, k)
            else:
                self._native.derivative(y, self.w_alpha, self.w_dot, False, k)
            z_ddot = k[5]
        if y[5] < 0.0:
            # touchdown: the gear stops the descent (inelastic), whatever the thrust does
            y[2] = self.ground_z_m
            y[3:6] = 0.0
        if z_ddot <= 0.0:
            y[2] = self.ground_z_m
            y[3:6] = 0.0
            self._level_on_gear(dt)
            self.on_ground = True
        else:
            self.on_ground = False

    def _level_on_gear(self, dt: float) -> None:
        """omega_B of the gear rolling the body towards level about the horizontal axis
        z_B x z_W (heading kept): GEAR_LEVELLING_RAD_S, or what levels it within the next
        step of dt. The next step's integration turns the body (the attitude and the gyro
        agree); only this rate is kept of the body's own (the ground takes the torques)."""
        y = self.y
        R = quat_to_R(y[IDX.q])
        z_B = R[:, 2]
        axis = np.array([z_B[1], -z_B[0], 0.0])     # z_B x e_z, world frame
        s = float(np.linalg.norm(axis))
        if s < 1e-12 or dt <= 0.0:
            y[IDX.omega] = 0.0
            return
        tilt = math.atan2(s, float(z_B[2]))
        rate = min(self.GEAR_LEVELLING_RAD_S, tilt / dt)
        y[IDX.omega] = R.T @ (axis * (rate / s))     # omega_B (body frame)

    def step_reference(self, dt: float, substeps: int = 1) -> bool:
        """The RK4 step on the numpy definition (VehicleModel): what runs without
        holofc._native, and what tests compare the compiled step with. Returns whether
        the integrated state (before the ground's contact) is all finite."""
        h = dt / substeps
        y, yt = self.y, self._ytmp
        k1, k2, k3, k4 = self._k
        f = self.derivative
        for _ in range(substeps):
            f(y, k1)
            np.multiply(k1, 0.5 * h, out=yt)
            yt += y
            f(yt, k2)
            np.multiply(k2, 0.5 * h, out=yt)
            yt += y
            f(yt, k3)
            np.multiply(k3, h, out=yt)
            yt += y
            f(yt, k4)
            y += (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
            q = y[IDX.q]
            q /= math.sqrt(float(q @ q))
        if self.realistic:
            self._clamp_end_stops()
        finite = bool(np.isfinite(y).all())
        self._ground_contact(dt)
        self.t_s += dt
        return finite

    def _clamp_end_stops(self) -> None:
        lo, hi = self.servo.alpha_min_rad, self.servo.alpha_max_rad
        if self.servo.end_stops:
            a = self.y[IDX.alpha]
            np.clip(a, lo, hi, out=a)
