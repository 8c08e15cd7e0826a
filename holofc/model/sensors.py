"""Sensor noise models: gyro (ADXRS610), tilt potentiometers, motion capture (Vicon Bonita).

Every model draws from a numpy Generator passed in as ``rng=`` (seeded by the caller:
runs are reproducible) and is stepped with an explicit dt; nothing reads a clock. Quantization
is not modelled here: the protocol codec's scales do it (holofc.protocol.scales).
Defaults and their sources: docs/servo.md, "Sensor noise".

Draws go into preallocated buffers (Generator.standard_normal(out=...)); methods
return internal arrays that the next call overwrites (copy them to keep them).
"""

from __future__ import annotations

import math

import numpy as np

# ADXRS610 datasheet: rate noise density 0.05 deg/s/sqrt(Hz).
ADXRS610_NOISE_DENSITY_RAD_S_SQRT_HZ = math.radians(0.05)
# Output low-pass set by R_OUT = 180 kOhm and C_OUT on the board; 40 Hz assumed (22 nF).
GYRO_BANDWIDTH_HZ = 40.0
# Rate-grade MEMS in-run bias drift 10-1000 deg/h; a walk reaching ~50 deg/h in 60 s.
GYRO_BIAS_WALK_RAD_S_SQRT_S = 3e-5
# Servo potentiometer on the IMU board's 10-bit ADC in flight: ~1.6 LSB of pi/1023 rad.
POT_NOISE_RAD = 0.005
# Vicon (Merriaux et al., Sensors 2017): static jitter < 0.025 mm, dynamic error < 2 mm.
MOCAP_POSITION_NOISE_M = 2e-4
MOCAP_ANGLE_NOISE_RAD = 1.5e-3


def _check_sigma(name: str, sigma) -> np.ndarray:
    s = np.array(sigma, dtype=float, ndmin=1)
    if not np.all(np.isfinite(s)) or np.any(s < 0.0):
        raise ValueError(f"{name}: sigma={sigma} must be finite and >= 0")
    return s


class NormalStream:
    """A Generator's standard normals, drawn a block at a time and read in order.

    Generator.standard_normal fills an array with the same numbers, in the same order, as
    as many one-at-a-time draws, so that every model reading this stream gets exactly the
    numbers it would get from the Generator itself. What the block adds is that compiled
    code can read them too (holofc._native.Sensors reads `block` from index `at[0]`), and
    a Python model and the compiled path can take turns on one stream.

    Only standard_normal is offered: a stream shared with other kinds of draws would not
    keep their order."""

    __slots__ = ("rng", "block", "at")

    def __init__(self, rng: np.random.Generator, n_block: int = 4096) -> None:
        if n_block < 16:
            raise ValueError(f"NormalStream: n_block={n_block} must be >= 16")
        self.rng = rng
        self.block = np.empty(n_block)
        self.at = np.array([n_block], dtype=np.int64)   # the next unread normal (none yet)

    def refill(self) -> None:
        """Keep the unread normals, move them to the front and draw behind them."""
        k, n = int(self.at[0]), len(self.block)
        left = n - k
        if left:
            self.block[:left] = self.block[k:].copy()
        self.rng.standard_normal(out=self.block[left:])
        self.at[0] = 0

    def standard_normal(self, size=None, out: np.ndarray | None = None):
        """As Generator.standard_normal (float64; size an int or None, or out)."""
        if out is None:
            m = 1 if size is None else int(size)
            dst = np.empty(m)
        else:   # as the Generator: a float64, C-contiguous, writable out, or nothing drawn
            if not isinstance(out, np.ndarray) or out.dtype != np.float64:
                raise TypeError("NormalStream.standard_normal: out must be a float64 array")
            if not (out.flags.c_contiguous and out.flags.writeable):
                raise ValueError("NormalStream.standard_normal: out must be C-contiguous "
                                 "and writable")
            dst, m = out, out.size
        n = len(self.block)
        done = 0
        while done < m:
            k = int(self.at[0])
            if k == n:
                self.refill()
                k = 0
            take = min(m - done, n - k)
            dst.reshape(-1)[done:done + take] = self.block[k:k + take]
            self.at[0] = k + take
            done += take
        if out is None and size is None:
            return float(dst[0])
        return dst


class WhiteNoise:
    """Zero-mean Gaussian white noise, per-channel sigma (scalar or length n)."""

    def __init__(self, sigma, n: int, *, rng: np.random.Generator) -> None:
        s = _check_sigma("WhiteNoise", sigma)
        self.sigma = np.broadcast_to(s, (n,)).copy()
        self.n = n
        self.rng = rng
        self._buf = np.zeros(n)

    def sample(self) -> np.ndarray:
        """One draw per channel (internal array)."""
        self.rng.standard_normal(out=self._buf)
        self._buf *= self.sigma
        return self._buf


class RandomWalkBias:
    """Bias b with db = sigma_walk dW: after t seconds std(b - b0) = sigma_walk sqrt(t).

    sigma_walk in [unit]/sqrt(s) (the "rate random walk" of a gyro). The initial bias is
    drawn once with initial_sigma (0: a bias calibrated at start-up).
    """

    def __init__(
        self, sigma_walk_per_sqrt_s, n: int, *, rng: np.random.Generator, initial_sigma=0.0
    ) -> None:
        self.sigma_walk = np.broadcast_to(_check_sigma("RandomWalkBias", sigma_walk_per_sqrt_s),
                                          (n,)).copy()
        self.initial_sigma = np.broadcast_to(
            _check_sigma("RandomWalkBias initial", initial_sigma), (n,)).copy()
        self.n = n
        self.rng = rng
        self.bias = np.zeros(n)
        self._buf = np.zeros(n)
        self.reset()

    def reset(self) -> None:
        self.rng.standard_normal(out=self.bias)
        self.bias *= self.initial_sigma

    def step(self, dt_s: float) -> np.ndarray:
        """Advance by dt_s; returns the bias (internal array)."""
        if not dt_s >= 0.0:
            raise ValueError(f"RandomWalkBias.step: dt_s={dt_s} must be >= 0")
        self.rng.standard_normal(out=self._buf)
        self._buf *= self.sigma_walk * math.sqrt(dt_s)
        self.bias += self._buf
        return self.bias


class GyroModel:
    """Rate gyro (3 x ADXRS610): first-order output filter, white rate noise, bias walk.

    measured = LP_B(omega_true + n) + b, where n has one-sided density noise_density and
    LP_B is the single-pole filter at bandwidth_hz that R_OUT C_OUT forms on the chip's
    output. Exactly discretized for omega_true held over dt: the filtered noise is an
    AR(1) with stationary std noise_density sqrt(pi/2 B) (the datasheet's
    density x sqrt(1.6 B)). bandwidth_hz=None: no filter, white noise band-limited to
    the sample rate (std = density sqrt(1 / (2 dt))).
    """

    def __init__(
        self,
        *,
        rng: np.random.Generator,
        noise_density_rad_s_sqrt_hz: float = ADXRS610_NOISE_DENSITY_RAD_S_SQRT_HZ,
        bandwidth_hz: float | None = GYRO_BANDWIDTH_HZ,
        bias_walk_rad_s_sqrt_s: float = GYRO_BIAS_WALK_RAD_S_SQRT_S,
        bias_initial_sigma_rad_s: float = 0.0,
        n: int = 3,
    ) -> None:
        _check_sigma("GyroModel noise density", noise_density_rad_s_sqrt_hz)
        if bandwidth_hz is not None and not bandwidth_hz > 0.0:
            raise ValueError(f"GyroModel: bandwidth_hz={bandwidth_hz} must be > 0 or None")
        self.noise_density = float(noise_density_rad_s_sqrt_hz)
        self.bandwidth_hz = bandwidth_hz
        self.n = n
        self.rng = rng
        self.bias = RandomWalkBias(bias_walk_rad_s_sqrt_s, n, rng=rng,
                                   initial_sigma=bias_initial_sigma_rad_s)
        self.omega_meas = np.zeros(n)
        self._y = np.zeros(n)  # filtered true rate
        self._e = np.zeros(n)  # filtered noise
        self._buf = np.zeros(n)
        self._started = False

    @property
    def noise_std_rad_s(self) -> float:
        """Stationary std of the rate noise at the output (excluding bias)."""
        if self.bandwidth_hz is None:
            raise ValueError("GyroModel: without a bandwidth the std depends on dt")
        return self.noise_density * math.sqrt(math.pi / 2.0 * self.bandwidth_hz)

    def reset(self) -> None:
        self._started = False
        self.bias.reset()

    def measure(self, omega_true_rad_s, dt_s: float) -> np.ndarray:
        """Reading after dt_s since the last one (internal array)."""
        rng, buf = self.rng, self._buf
        if self.bandwidth_hz is None:
            rng.standard_normal(out=buf)
            buf *= self.noise_density * math.sqrt(0.5 / dt_s) if dt_s > 0.0 else 0.0
            np.add(omega_true_rad_s, buf, out=self.omega_meas)
        else:
            sigma = self.noise_std_rad_s
            if not self._started:  # start at steady state: no filter transient
                self._y[:] = omega_true_rad_s
                rng.standard_normal(out=self._e)
                self._e *= sigma
                self._started = True
            else:
                a = math.exp(-2.0 * math.pi * self.bandwidth_hz * dt_s)
                self._y *= a
                self._y += (1.0 - a) * np.asarray(omega_true_rad_s)
                rng.standard_normal(out=buf)
                buf *= sigma * math.sqrt(1.0 - a * a)
                self._e *= a
                self._e += buf
            np.add(self._y, self._e, out=self.omega_meas)
        self.omega_meas += self.bias.step(dt_s)
        return self.omega_meas


class PotentiometerNoise:
    """Tilt angle as read from the servo potentiometer: alpha + white noise (+ offset).

    The paper needed a 20 Hz Butterworth on these readings (Sect. IV-C). offset_sigma_rad
    draws a fixed per-servo calibration offset once (0 by default).
    """

    def __init__(
        self,
        *,
        rng: np.random.Generator,
        sigma_rad=POT_NOISE_RAD,
        n: int = 4,
        offset_sigma_rad: float = 0.0,
    ) -> None:
        self.noise = WhiteNoise(sigma_rad, n, rng=rng)
        _check_sigma("PotentiometerNoise offset", offset_sigma_rad)
        self.offset_rad = rng.standard_normal(n) * offset_sigma_rad
        self.alpha_meas = np.zeros(n)

    def measure(self, alpha_true_rad) -> np.ndarray:
        np.add(alpha_true_rad, self.noise.sample(), out=self.alpha_meas)
        self.alpha_meas += self.offset_rad
        return self.alpha_meas


def _exp_so3_into(wx: float, wy: float, wz: float, out: np.ndarray) -> None:
    """Rodrigues' formula on plain floats (3-vector -> rotation matrix), into out."""
    th2 = wx * wx + wy * wy + wz * wz
    if th2 < 1e-16:
        a, b = 1.0 - th2 / 6.0, 0.5 - th2 / 24.0
    else:
        th = math.sqrt(th2)
        a, b = math.sin(th) / th, (1.0 - math.cos(th)) / th2
    out[0, 0] = 1.0 - b * (wy * wy + wz * wz)
    out[1, 1] = 1.0 - b * (wx * wx + wz * wz)
    out[2, 2] = 1.0 - b * (wx * wx + wy * wy)
    out[0, 1] = -a * wz + b * wx * wy
    out[1, 0] = a * wz + b * wx * wy
    out[0, 2] = a * wy + b * wx * wz
    out[2, 0] = -a * wy + b * wx * wz
    out[1, 2] = -a * wx + b * wy * wz
    out[2, 1] = a * wx + b * wy * wz


class MocapNoise:
    """Motion-capture pose noise: p + N(0, sigma_p^2 I), R_WB Exp(delta), delta ~ N(0, sigma_r^2 I).

    delta is a small rotation in the body frame (right perturbation), so sigma_r is the
    per-axis angle error of the marker-tree fit.
    """

    def __init__(
        self,
        *,
        rng: np.random.Generator,
        sigma_position_m: float = MOCAP_POSITION_NOISE_M,
        sigma_angle_rad: float = MOCAP_ANGLE_NOISE_RAD,
    ) -> None:
        _check_sigma("MocapNoise position", sigma_position_m)
        _check_sigma("MocapNoise angle", sigma_angle_rad)
        self.rng = rng
        self.sigma_position_m = float(sigma_position_m)
        self.sigma_angle_rad = float(sigma_angle_rad)
        self.p_W = np.zeros(3)
        self.R_WB = np.eye(3)
        self._d = np.zeros(6)
        self._dR = np.eye(3)

    def measure(self, p_W, R_WB) -> tuple[np.ndarray, np.ndarray]:
        """(p_W, R_WB) with noise (internal arrays)."""
        d = self._d
        self.rng.standard_normal(out=d)
        sp, sr = self.sigma_position_m, self.sigma_angle_rad
        self.p_W[0] = p_W[0] + sp * d[0]
        self.p_W[1] = p_W[1] + sp * d[1]
        self.p_W[2] = p_W[2] + sp * d[2]
        _exp_so3_into(sr * d[3], sr * d[4], sr * d[5], self._dR)
        np.matmul(R_WB, self._dR, out=self.R_WB)
        return self.p_W, self.R_WB
