"""Emulated onboard sensors and motion capture, as the boards would report them.

Each reading is the true plant state plus noise (holofc.model.sensors), then
quantized with the protocol's own scales (holofc.protocol.scales), so the
simulator's controller sees exactly the resolution of the serial links.
"""

from __future__ import annotations

import math

import numpy as np

from holofc import native as native_sel
from holofc.model.sensors import (
    GyroModel,
    MocapNoise,
    NormalStream,
    PotentiometerNoise,
    WhiteNoise,
)
from holofc.model.so3 import R_to_quat
from holofc.params import Params
from holofc.protocol import scales
from holofc.sim.plant.plant import IDX, Plant

__all__ = ["SensorSuite", "GYRO_CLIP_RAD_S", "STOPPED_MOTOR_RAD_S"]

#: ADXRS610 full scale: +-300 deg/s (the 10-bit code would reach 7.3 rad/s)
GYRO_CLIP_RAD_S = math.radians(300.0)
#: below half an 8-bit LSB (2 rad/s) a BL-Ctrl reads 0
STOPPED_MOTOR_RAD_S = 0.5 * scales.SPIN_LSB_RAD_S


class SensorSuite:
    """IMU board (tilt 10 bit, spin 8 bit, gyro 10 bit) and mocap for one plant.

    The models draw from one NormalStream on rng: the same numbers as from rng itself.
    imu_codes and mocap are compiled (holofc._native.Sensors, which reads the stream's
    block) where the module is built and the suite is the emulator's (quantized,
    constructed outside native.python_paths()); the methods below them are their
    definition."""

    def __init__(self, params: Params, rng: np.random.Generator, noise: bool = True,
                 quantization: bool = True, pot_offset_sigma_rad: float = 0.0,
                 gyro_bias_initial_sigma_rad_s: float = 0.0):
        s = params.sensors
        k = 1.0 if noise else 0.0
        # the models take any standard_normal source; holofc.model.sensors types their
        # rng as a Generator, which NormalStream stands in for (the ignores below)
        normals = self.normals = NormalStream(rng)
        self.quantization = quantization
        self.imu_dt_s = 1.0 / params.rates.imu_hz
        self.gyro = GyroModel(rng=normals,  # type: ignore[arg-type]
                              noise_density_rad_s_sqrt_hz=k * s.gyro_noise_density_rad_s_sqrt_hz,
                              bandwidth_hz=s.gyro_bandwidth_hz,
                              bias_walk_rad_s_sqrt_s=k * s.gyro_bias_walk_rad_s_sqrt_s,
                              bias_initial_sigma_rad_s=gyro_bias_initial_sigma_rad_s)
        # the offsets and the turn-on bias are drawn in every case (zero sigma: zero), so
        # the noise that follows is the same numbers whatever they are
        self.pot = PotentiometerNoise(rng=normals,  # type: ignore[arg-type]
                                      sigma_rad=k * s.pot_noise_rad,
                                      offset_sigma_rad=pot_offset_sigma_rad)
        self.spin = WhiteNoise(k * s.motor_speed_noise_rad_s, 4,
                               rng=normals)  # type: ignore[arg-type]
        self.mocap_noise = MocapNoise(rng=normals,  # type: ignore[arg-type]
                                      sigma_position_m=k * s.mocap_position_noise_m,
                                      sigma_angle_rad=k * s.mocap_angle_noise_rad)
        # the compiled kernel's type (a type pickles by name, a module would not)
        self._Sensors = None if native_sel.native is None else native_sel.native.Sensors
        self._kernel = None
        self._plant: Plant | None = None   # the plant the kernel was built for
        # "step": the gyro's output filter sees the true rate held over each sample period
        # (GyroModel's exact ZOH discretization); "linear": the rate linear between two
        # samples, the analog filter's lag (1 / (2 pi B) = 3.98 ms at 40 Hz) at any sample
        # rate. At the IMU board's 4 ms "step" lags 2.30 ms, 1.7 ms less than the chip
        # (measured, fw_flight.imu_path_delay_us); the worlds set "linear" (issue 20).
        self.gyro_hold = "step"
        self._om_prev: np.ndarray | None = None
        self._foh: tuple[float | None, float] = (None, 0.0)   # (dt, k) of the pre-adjustment below

    def __getstate__(self) -> dict:
        st = self.__dict__.copy()
        st["_kernel"] = st["_plant"] = None   # rebuilt from the models on first use
        return st

    def _build_kernel(self):
        """holofc._native.Sensors on this suite's constants (the models' arrays are its
        state and the stream's block its noise)."""
        g, dt = self.gyro, self.imu_dt_s
        a = g_k = g_sigma = 0.0
        white = g.noise_density * math.sqrt(0.5 / dt) if dt > 0.0 else 0.0
        if g.bandwidth_hz is not None:   # the values GyroModel.measure computes
            g_sigma = g.noise_std_rad_s
            a = math.exp(-2.0 * math.pi * g.bandwidth_hz * dt)
            g_k = g_sigma * math.sqrt(1.0 - a * a)
        walk = g.bias.sigma_walk * math.sqrt(dt)
        m = self.mocap_noise
        return self._Sensors(
            len(self.normals.block),
            (IDX.p.start, IDX.q.start, IDX.omega.start, IDX.alpha.start, IDX.wbar.start),
            self.pot.noise.sigma, self.pot.offset_rad, self.spin.sigma,
            (g.bandwidth_hz is not None, g_sigma, a, g_k, white), walk,
            (m.sigma_position_m, m.sigma_angle_rad), self._plant.marker_offset_B,
            (1.0 / scales.ALPHA_LSB_RAD, scales.ALPHA_CODE_OFFSET, 1.0 / scales.SPIN_LSB_RAD_S,
             1.0 / scales.GYRO_LSB_RAD_S, float(scales.GYRO_CODE_ZERO), GYRO_CLIP_RAD_S,
             STOPPED_MOTOR_RAD_S))

    def _compiled(self, plant) -> bool:
        """Whether this call runs compiled: the module is there, the codes are quantized
        and the plant is a sim.plant.Plant. The kernel is built for one plant, reading
        its marker offset then (the world sets it before the first reading)."""
        if plant is self._plant:
            return True
        if self._Sensors is None or not self.quantization or not isinstance(plant, Plant):
            return False
        self._plant = plant
        self._kernel = self._build_kernel()
        return True

    def _gyro_linear(self, plant) -> None:
        """gyro_hold "linear": move the filter's state so that the ZOH update that follows
        (y = a y + (1 - a) x_k, GyroModel and its compiled twin alike) gives the exact
        first-order response to a rate linear from x_{k-1} to x_k:
        y_k = a y_{k-1} + (1 - a) x_k - c (x_k - x_{k-1}), c = (tau / dt)(1 - a) - a;
        i.e. y_{k-1} -= (c / a) (x_k - x_{k-1}). Three floats per IMU frame."""
        g = self.gyro
        om = plant.omega_B
        if g.bandwidth_hz is None or not g._started or self._om_prev is None:
            self._om_prev = np.array(om, dtype=float)
            return
        dt = self.imu_dt_s
        if self._foh[0] != dt:
            tau = 1.0 / (2.0 * math.pi * g.bandwidth_hz)
            a = math.exp(-dt / tau)
            self._foh = (dt, ((tau / dt) * (1.0 - a) - a) / a)
        k = self._foh[1]
        prev = self._om_prev
        for i in range(3):
            x = float(om[i])
            g._y[i] -= k * (x - prev[i])
            prev[i] = x

    def imu_codes(self, plant):
        """IMU_DATA codes as the IMU board would send them (noise, then its ADCs and the
        BL-Ctrls' 8-bit readings): tilt 10 bit, spin 8 bit, gyro 10 bit; three sequences
        of ints (tuples compiled, lists from imu_codes_reference)."""
        if self.gyro_hold == "linear":
            self._gyro_linear(plant)
        if self._compiled(plant):
            g, nrm = self.gyro, self.normals
            first = not g._started
            r = self._kernel.imu(plant.y, nrm.block, nrm.at, g._y, g._e, g.bias.bias, first)
            if r is None:
                nrm.refill()
                r = self._kernel.imu(plant.y, nrm.block, nrm.at, g._y, g._e, g.bias.bias, first)
            g._started = True
            return r
        return self.imu_codes_reference(plant)

    def imu_codes_reference(self, plant) -> tuple[list[int], list[int], list[int]]:
        """imu_codes' definition (numpy models, scales' quantization; imu_codes moves the
        gyro filter's state first when gyro_hold is "linear")."""
        a = self.pot.measure(plant.alpha).tolist()
        w = (np.abs(plant.wbar) + self.spin.sample()).tolist()
        g = self.gyro.measure(plant.omega_B, self.imu_dt_s).tolist()
        ac = [scales.alpha_rad_to_code(v)[0] for v in a]
        wc = [scales.spin_rad_s_to_code(v)[0] for v in w]
        # a BL-Ctrl measures speed from commutations: a stopped motor reads 0
        for i, wt in enumerate(plant.wbar.tolist()):
            if -STOPPED_MOTOR_RAD_S < wt < STOPPED_MOTOR_RAD_S:
                wc[i] = 0
        c = GYRO_CLIP_RAD_S
        gc = [scales.gyro_rad_s_to_code(-c if v < -c else c if v > c else v)[0] for v in g]
        return ac, wc, gc

    def imu(self, plant) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(alpha_rad, |wbar| rad/s, omega_B rad/s) as decoded from an IMU_DATA frame."""
        if not self.quantization:
            if self.gyro_hold == "linear":
                self._gyro_linear(plant)
            a = self.pot.measure(plant.alpha)
            w = np.abs(plant.wbar) + self.spin.sample()
            g = self.gyro.measure(plant.omega_B, self.imu_dt_s)
            return a.copy(), np.abs(w), g.copy()
        ac, wc, gc = self.imu_codes(plant)
        return (np.array([scales.alpha_code_to_rad(c) for c in ac]),
                np.array([scales.spin_code_to_rad_s(c) for c in wc]),
                np.array([scales.gyro_code_to_rad_s(c) for c in gc]))

    def mocap(self, plant):
        """(p_W, q_WB) with Vicon-like noise (tuples of floats where compiled)."""
        if self._compiled(plant):
            nrm = self.normals
            r = self._kernel.mocap(plant.y, nrm.block, nrm.at)
            if r is None:
                nrm.refill()
                r = self._kernel.mocap(plant.y, nrm.block, nrm.at)
            return r
        return self.mocap_reference(plant)

    def mocap_reference(self, plant) -> tuple[np.ndarray, np.ndarray]:
        """mocap's definition: (p_W, q_WB) arrays."""
        p, R = self.mocap_noise.measure(plant.p_origin_W, plant.R_WB)
        return np.array(p), R_to_quat(np.asarray(R))

    def link_alpha(self, alpha_cmd_rad) -> np.ndarray:
        """Tilt command as the uC board decodes it from TILT_CMD (10 bit)."""
        if not self.quantization:
            return np.clip(alpha_cmd_rad, -math.pi / 2, math.pi / 2)
        codes, _ = scales.alpha_rad_to_code(alpha_cmd_rad)
        return scales.alpha_code_to_rad(codes)

    def link_spin(self, wbar_cmd_rad_s) -> np.ndarray:
        """|wbar| setpoints as the uC board decodes them from SPIN_CMD (8 bit)."""
        if not self.quantization:
            return np.clip(np.abs(wbar_cmd_rad_s), 0.0, 1020.0)
        codes, _ = scales.spin_rad_s_to_code(wbar_cmd_rad_s)
        return scales.spin_code_to_rad_s(codes)
