"""Typed, frozen parameter sets of the holocopter and its controller.

Every value carries its unit, default, valid range and a description (PX4's
``*_params.yaml`` style). Values come from the paper (Ryll et al.) where it gives
them; where it does not (PAPER_NOTES 4) the choice and its reason are in the
description. Validation happens once, when a set is built (from defaults, a TOML
file or a live change): a bad value raises :class:`ParamError` naming the field
and the bound.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import re
import tomllib
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = [
    "ParamError",
    "Section",
    "param",
    "VehicleParams",
    "PropellerParams",
    "ActuatorParams",
    "SensorParams",
    "AeroParams",
    "RateParams",
    "NullspaceParams",
    "Gains",
    "ControllerParams",
    "Params",
    "GAIN_PRESETS",
    "CONTROLLER_DESIGNS",
    "controller_design",
    "NULLSPACE_PRESETS",
    "load_params",
    "params_from_dict",
    "params_to_toml",
    "describe",
]


class ParamError(ValueError):
    """A parameter value, type or key that is refused; the message names the key."""


def param(default: Any, unit: str, lo: float | None = None, hi: float | None = None,
      doc: str = "", choices: tuple[str, ...] | None = None) -> Any:
    """Declare a parameter: default, unit, inclusive range [lo, hi], description."""
    return field(default=default, metadata={"unit": unit, "lo": lo, "hi": hi, "doc": doc,
                                            "choices": choices})


def _check_value(where: str, name: str, value: Any, tp: Any, meta: Mapping[str, Any]) -> Any:
    """Check type and range of one value; return it normalized (lists -> tuples)."""
    key = f"{where}.{name}"
    origin = typing.get_origin(tp)
    if origin is tuple:
        n = len(typing.get_args(tp))
        if not isinstance(value, list | tuple) or len(value) != n:
            raise ParamError(f"{key}: expected a list of {n} numbers, got {value!r}")
        return tuple(_check_scalar(f"{key}[{i}]", v, float, meta) for i, v in enumerate(value))
    return _check_scalar(key, value, tp, meta)


def _check_scalar(key: str, value: Any, tp: Any, meta: Mapping[str, Any]) -> Any:
    if tp is bool:
        if not isinstance(value, bool):
            raise ParamError(f"{key}: expected true/false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ParamError(f"{key}: expected an integer, got {value!r}")
    elif tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ParamError(f"{key}: expected a number, got {value!r}")
        try:
            value = float(value)
        except OverflowError:  # a 400-digit integer: no float holds it
            raise ParamError(f"{key}: {str(value)[:20]}... ({len(str(value))} digits) is "
                             "too large for a number") from None
        if not math.isfinite(value):
            raise ParamError(f"{key}: must be finite, got {value!r}")
    elif tp is str:
        if not isinstance(value, str):
            raise ParamError(f"{key}: expected a string, got {value!r}")
        choices = meta.get("choices")
        if choices and value not in choices:
            raise ParamError(f"{key}: must be one of {', '.join(choices)}; got {value!r}")
        return value
    lo, hi, unit = meta.get("lo"), meta.get("hi"), meta.get("unit", "")
    if lo is not None and value < lo:
        raise ParamError(f"{key} = {value!r} {unit} is below its minimum {lo!r} {unit}")
    if hi is not None and value > hi:
        raise ParamError(f"{key} = {value!r} {unit} is above its maximum {hi!r} {unit}")
    return value


@functools.cache
def _type_hints(cls: type) -> dict:
    """The fields' types, evaluated once per class: typing.get_type_hints compiles each
    string annotation again on every call (most of a Params()'s construction before)."""
    return typing.get_type_hints(cls)


# Section is the base of the sections' dataclasses, not one itself: its methods reach
# dataclasses' functions through these names (typed for any of its subclasses)
_fields: Any = dataclasses.fields
_replace: Any = dataclasses.replace


class Section:
    """Base of every parameter set: validates its fields when built.

    Other typed configuration (the daemon's) reuses it: subclass as a frozen dataclass,
    set SECTION, declare fields with param().
    """

    SECTION = ""

    def __post_init__(self) -> None:
        cls: type = type(self)
        hints = _type_hints(cls)
        for f in _fields(self):
            if not f.metadata:
                continue
            v = _check_value(self.SECTION, f.name, getattr(self, f.name), hints[f.name],
                             f.metadata)
            object.__setattr__(self, f.name, v)
        self._check_relations()

    def _check_relations(self) -> None:
        """Constraints between fields (overridden where there are any)."""

    @classmethod
    def from_dict(cls, d: dict, where: str | None = None, base: Any = None) -> Any:
        """The section of table d: the keys d names, the others from base (a section of
        this class; None: the fields' defaults). Unknown keys are refused."""
        where = where or cls.SECTION
        if not isinstance(d, dict):
            raise ParamError(f"{where}: expected a table, got {d!r}")
        names = {f.name for f in _fields(cls)}
        for k, v in d.items():
            if k not in names:
                shown = repr(k) if _CONTROL_RE.search(str(k)) else k  # one line, always
                raise ParamError(f"{where}.{shown}: unknown key (known: "
                                 f"{', '.join(sorted(names))})")
            for x in (v if isinstance(v, list | tuple) else (v,)):
                if isinstance(x, str) and _CONTROL_RE.search(x):
                    raise ParamError(f"{where}.{k} = {x!r}: control characters (newline, NUL, "
                                     "...) are refused")
        # replace() builds through __init__: the whole section is validated again
        return cls(**d) if base is None else _replace(base, **d)

    def replace(self, **changes: Any) -> Any:
        return _replace(self, **changes)

    def to_dict(self) -> dict:
        return {f.name: (list(v) if isinstance(v := getattr(self, f.name), tuple) else v)
                for f in _fields(self)}


# --------------------------------------------------------------------------------------
@dataclass(frozen=True)
class VehicleParams(Section):
    SECTION = "vehicle"
    mass_kg: float = param(1.32, "kg", 0.1, 20.0,
                       "total mass of body and propeller groups (Sect. IV-A)")
    gravity_m_s2: float = param(9.81, "m/s^2", 9.7, 9.9, "gravitational acceleration g in (5)")
    I_B_diag_kg_m2: tuple[float, float, float] = param(
        (0.0154, 0.0154, 0.0263), "kg m^2", 1e-5, 10.0,
        "principal inertia of body B from the CAD model (Sect. IV-A)")
    I_P_diag_kg_m2: tuple[float, float, float] = param(
        (8.450e-5, 8.450e-5, 4.580e-5), "kg m^2", 0.0, 1e-2,
        "inertia of one propeller group P_i in F_Pi (Sect. IV-A); 0 gives the simplified model")
    arm_length_m: float = param(
        0.30, "m", 0.05, 2.0,
        "L, distance O_B to O_Pi. Not in the paper: MikroKopter frames for 10-inch props "
        "(the prototype's base, Sect. IV-A) measure 550-620 mm motor to motor, so L ~ 0.30 m")


@dataclass(frozen=True)
class PropellerParams(Section):
    SECTION = "propeller"
    thrust_poly: tuple[float, float, float] = param(
        (4.94e-18, 9.62e-13, 1.56e-5), "N per (rad^2/s^2)^k", -1.0, 1.0,
        "coefficients of |w|^3, |w|^2, |w| in (25): ||T|| = c3|w|^3 + c2|w|^2 + c1|w|")
    drag_poly: tuple[float, float, float] = param(
        (-5.41e-19, 2.50e-13, -2.53e-7), "N m per (rad^2/s^2)^k", -1.0, 1.0,
        "coefficients of (26); it evaluates negative in the flight range, so its magnitude is "
        "the drag torque and k_m = |d||tau||/dw| (PAPER_NOTES 2)")
    spin_sign: tuple[float, float, float, float] = param(
        (1.0, -1.0, 1.0, -1.0), "-", -1.0, 1.0,
        "sign of each propeller's spin in hover; 2 and 4 counter-rotate with mirrored blades "
        "and still push along +Z_Pi (PAPER_NOTES 1)")
    wbar_min_rad_s: float = param(126.0, "rad/s", 1.0, 1000.0,
                              "minimum spin |wbar| kept by H (21), Fig. 6 (PAPER_NOTES 3)")
    wbar_max_rad_s: float = param(
        750.0, "rad/s", 100.0, 1020.0,
        "maximum spin: ~10 N per propeller from (25), about the 1 kgf a Roxxy 2827-35 with an "
        "EPP1045 gives on 3S; the 8-bit link tops out at 1020 rad/s")
    w_rest_rule: str = param(
        "polynomial", "-", doc="how w_rest is found: 'polynomial' solves 4 ||T||(w) = m g with "
        "(25) (449.85 rad/s); 'eq22' uses (22) with k_f linearised at 450 rad/s (441.6 rad/s) "
        "(PAPER_NOTES 15)", choices=("polynomial", "eq22"))

    def _check_relations(self) -> None:
        if self.wbar_min_rad_s >= self.wbar_max_rad_s:
            raise ParamError("propeller.wbar_min_rad_s must be below propeller.wbar_max_rad_s")
        if any(abs(s) != 1.0 for s in self.spin_sign):
            raise ParamError(f"propeller.spin_sign: each entry must be +1 or -1, got "
                             f"{self.spin_sign!r}")


@dataclass(frozen=True)
class ActuatorParams(Section):
    SECTION = "actuators"
    servo_num: tuple[float, float] = param((0.4, 6.0), "-", -100.0, 100.0,
                                       "numerator (s^1, s^0) of G_est (28)")
    servo_den: tuple[float, float, float] = param((0.06, 1.0, 6.0), "-", 1e-6, 100.0,
                                              "denominator (s^2, s^1, s^0) of G_est (28)")
    servo_delay_s: float = param(0.018, "s", 0.0, 0.2,
                             "round-trip transport delay T of the tilt command (Sect. IV-B)")
    servo_rate_hz: float = param(55.0, "Hz", 1.0, 2000.0,
                             "servo update rate: 55 Hz in Sect. IV-B/V-B3, 70 Hz in V-B "
                             "(PAPER_NOTES 5); swept in Fig. 19")
    tilt_rate_max_rad_s: float = param(4.1, "rad/s", 0.1, 100.0, "servo maximum speed (Sect. IV-A)")
    tilt_min_rad: float = param(-math.pi / 2, "rad", -math.pi, 0.0, "mechanical end stop (IV-A)")
    tilt_max_rad: float = param(math.pi / 2, "rad", 0.0, math.pi, "mechanical end stop (IV-A)")
    motor_tau_s: float = param(
        0.03, "s", 0.001, 0.5,
        "time constant of the BL-Ctrl speed loop (not in the paper; docs/servo.md)")


@dataclass(frozen=True)
class AeroParams(Section):
    """Blade-element values for (6)-(9). The paper takes them 'from literature' without
    listing them; these are of the order of those Bouabdallah's thesis (the paper's [33])
    uses for a small-quadrotor rotor, with the EPP1045's radius and pitch."""

    SECTION = "aero"
    enabled: bool = param(False, "-", doc="add hub force and rolling moment (6)-(9) to the plant")
    air_density_kg_m3: float = param(1.225, "kg/m^3", 0.5, 1.5, "rho in (6)-(9)")
    radius_m: float = param(0.127, "m", 0.01, 1.0, "R: EPP1045 is a 10-inch propeller")
    solidity: float = param(0.11, "-", 0.01, 0.5,
                        "sigma = 2 c / (pi R): two blades of ~22 mm chord at 75 % radius")
    lift_slope: float = param(5.7, "1/rad", 1.0, 7.0, "a: blade section lift slope")
    drag_coefficient: float = param(0.12, "-", 0.0, 1.0,
                                "C_d bar: average blade drag coefficient; high end of the range "
                                "for a blade at Re ~ 5e4, where profile drag rises")
    pitch_root_rad: float = param(0.26, "rad", 0.0, 1.0, "theta_0: pitch of incidence")
    twist_rad: float = param(0.05, "rad", -1.0, 1.0, "theta_tw: twist pitch")


@dataclass(frozen=True)
class SensorParams(Section):
    SECTION = "sensors"
    gyro_noise_density_rad_s_sqrt_hz: float = param(
        math.radians(0.05), "rad/s/sqrt(Hz)", 0.0, 1.0, "ADXRS610 rate noise density (datasheet)")
    gyro_bandwidth_hz: float = param(40.0, "Hz", 1.0, 2500.0,
                                 "gyro output filter bandwidth (ADXRS610 with its filter cap)")
    gyro_bias_walk_rad_s_sqrt_s: float = param(3e-5, "rad/s/sqrt(s)", 0.0, 1.0,
                                           "gyro bias random walk (docs/servo.md)")
    pot_noise_rad: float = param(0.005, "rad", 0.0, 0.5,
                             "tilt potentiometer noise (1 sigma, 1.6 ADC counts) before the 20 Hz "
                             "Butterworth; an estimate (docs/servo.md)")
    mocap_position_noise_m: float = param(2e-4, "m", 0.0, 0.1,
                                      "Vicon position noise (1 sigma; Merriaux et al. 2017)")
    mocap_angle_noise_rad: float = param(1.5e-3, "rad", 0.0, 0.2,
                                     "Vicon orientation noise (1 sigma, small body-frame rotation)")
    motor_speed_noise_rad_s: float = param(2.0, "rad/s", 0.0, 100.0,
                                       "BL-Ctrl speed ripple about its setpoint (1 sigma)")


@dataclass(frozen=True)
class RateParams(Section):
    SECTION = "rates"
    control_hz: float = param(500.0, "Hz", 50.0, 2000.0, "controller rate on the Q7 board (IV-B)")
    imu_hz: float = param(250.0, "Hz", 10.0, 2000.0, "IMU board frame rate (IV-B)")
    mocap_hz: float = param(200.0, "Hz", 10.0, 1000.0, "motion capture rate (IV-B)")
    spin_link_hz: float = param(250.0, "Hz", 10.0, 2000.0, "spin setpoints to the uC board (IV-B)")
    tilt_link_hz: float = param(55.0, "Hz", 1.0, 2000.0, "tilt setpoints to the uC board (IV-B)")
    plant_substeps: int = param(1, "-", 1, 64,
                            "plant RK4 steps per control tick in the simulator; 1 and 4 agree to "
                            "1e-12 on the ideal eight-shape")


@dataclass(frozen=True)
class NullspaceParams(Section):
    SECTION = "nullspace"
    k_h2: float = param(
        5.0, "1/s per rad^2/s^2", 1e-9, 1e3,
        "weight of (|w| - w_rest)^2 above w_rest in (21). Not in the paper. It sets how hard "
        "the null-space term pulls w back to w_rest (about 2 k_H k_h2 = 10/s before the "
        "projection): 0.5 leaves the tilts of a noisy hover drifting almost as without (23) "
        "(Fig. 20); 20 reorients the groups so fast in the ideal flip that e_P reaches 1 cm "
        "(docs/results.md)")
    k_h1_ratio: float = param(
        0.1, "-", 1e-4, 100.0,
        "k_h1 of (21) as k_h1 = ratio k_h2 / gamma1^2 (ratio 1: h is C2 at w_rest). Not in the "
        "paper; 0.1 is calibrated on Table III's theta = pi/2 row (470 vs 465 rad/s; ratio 1 "
        "gives 516), the one parameter set from the paper's results (docs/results.md)")


#: H's weights (21) per allocation law (controller.weighting): a parameter set's
#: [nullspace] starts from them (flown as they are without the section; a partial
#: section changes only the keys it names, see params_from_dict). The shipped k_h2 = 5, ratio 0.1
#: suit the w_rest-weighted
#: inverse; with the paper's unweighted inverse they make the ideal pi flip diverge at
#: 10.4 s (e_P 5 m), while k_h2 = 1, ratio 1 (h twice differentiable at w_rest) flies it
#: (docs/results.md, "Weights per law"; tests/test_sim_realism.py).
NULLSPACE_PRESETS: dict[str, NullspaceParams] = {
    "w_rest": NullspaceParams(),
    "unweighted": NullspaceParams(k_h2=1.0, k_h1_ratio=1.0),
}


@dataclass(frozen=True)
class Gains(Section):
    """Gains of (18) and (20), diagonal per axis, and the null-space step k_H of (23).

    Immutable: live retuning swaps one Gains object between two controller steps.
    The fields' defaults are the ideal preset (Sect. V-A); what a parameter set flies by
    default is GAIN_PRESETS[controller.gains_preset] (realistic), and a [gains] table
    changes that preset's keys, not these defaults (params_from_dict).
    """

    SECTION = "gains"
    K_p1: tuple[float, float, float] = param((28.5, 28.5, 28.5), "1/s", 0.0, 1e4,
                                         "(18), on p_dd error")
    K_p2: tuple[float, float, float] = param((271.0, 271.0, 271.0), "1/s^2", 0.0, 1e6,
                                         "(18), on p_d error")
    K_p3: tuple[float, float, float] = param((857.0, 857.0, 857.0), "1/s^3", 0.0, 1e8,
                                         "(18), on p error")
    K_w1: tuple[float, float, float] = param((45.0, 45.0, 45.0), "1/s", 0.0, 1e4,
                                         "(20), on omega_dot error")
    K_w2: tuple[float, float, float] = param((675.0, 675.0, 675.0), "1/s^2", 0.0, 1e6,
                                         "(20), on omega error")
    K_w3: tuple[float, float, float] = param((3375.0, 3375.0, 3375.0), "1/s^3", 0.0, 1e8,
                                         "(20), on e_R (19)")
    k_H: float = param(1.0, "-", 0.0, 1e3, "null-space step (23); 0 switches it off")

    def _check_relations(self) -> None:
        # s^3 + k1 s^2 + k2 s + k3 is Hurwitz iff k1, k2, k3 > 0 and k1 k2 > k3 (Routh).
        for name, (k1s, k2s, k3s) in (("K_p", (self.K_p1, self.K_p2, self.K_p3)),
                                      ("K_w", (self.K_w1, self.K_w2, self.K_w3))):
            for axis, (k1, k2, k3) in enumerate(zip(k1s, k2s, k3s, strict=True)):
                if not (k1 > 0 and k2 > 0 and k3 > 0 and k1 * k2 > k3):
                    raise ParamError(
                        f"gains.{name}1/2/3 axis {'xyz'[axis]}: s^3 + {k1:g} s^2 + {k2:g} s + "
                        f"{k3:g} is not Hurwitz (need all > 0 and k1*k2 > k3: "
                        f"{k1 * k2:g} vs {k3:g})")


def _diag3(v: float) -> tuple[float, float, float]:
    return (v, v, v)


#: Gains of the paper's experiments. Sect. V-A1 gives (28.5, 271, 857), (45, 675, 3375):
#: triple poles at 9.5 and 15. Sects. V-B, VI give (30, 300, 1000), (55.5, 1027, 6331):
#: triple poles at 10 and 18.5. The ideal eight-shape gains are not given (PAPER_NOTES 4):
#: we use the rotation-on-the-spot ones.
GAIN_PRESETS: dict[str, Gains] = {
    "ideal": Gains(),
    "realistic": Gains(K_p1=_diag3(30.0), K_p2=_diag3(300.0), K_p3=_diag3(1000.0),
                       K_w1=_diag3(55.5), K_w2=_diag3(1027.0), K_w3=_diag3(6331.0), k_H=1.0),
}


@dataclass(frozen=True)
class ControllerParams(Section):
    SECTION = "controller"
    gains_preset: str = param(
        "realistic", "-", doc="the gains [gains] starts from (flown as they are without "
        "[gains]; a partial [gains] changes only the keys it names): 'realistic' (Sects. V-B "
        "and VI, tuned on the prototype) or 'ideal' (Sect. V-A); `holofc sim` picks the preset "
        "of its --mode", choices=("ideal", "realistic"))
    weighting: str = param(
        "w_rest", "-",
        doc="pseudo-inverse of (16): 'unweighted' is the paper's Moore-Penrose inverse; 'w_rest' "
        "scales w_dot by w_rest so that rad^2/s^3 and rad/s weigh alike (PAPER_NOTES 14)",
        choices=("unweighted", "w_rest"))
    tilt_feedback: str = param(
        "desired", "-", doc="alpha used in A, b and (24): 'desired' (alpha_des of (27), as the "
        "paper's Smith-predictor scheme does, Sect. IV-C) or 'measured' (filtered)",
        choices=("desired", "measured"))
    spin_feedback: str = param(
        "integrated", "-", doc="spins that A, b, (24) and grad H are evaluated at: "
        "'integrated' (the dynamic extension's own w) or 'measured' (the IMU board's 8-bit "
        "spin readings, Sect. IV-A); docs/results.md measures both",
        choices=("integrated", "measured"))
    smith_predictor: bool = param(True, "-", doc="realistic runs: Smith predictor of Fig. 11 on")
    butterworth_hz: float = param(20.0, "Hz", 1.0, 200.0, "cut-off of the filter on measured alpha")
    smith_kp: float = param(16.0, "-", 0.0, 100.0,
                        "outer PID C(s) of the Smith predictor (Fig. 11), proportional gain; "
                        "8 was chosen in the realistic eight-shape (docs/servo.md); 16 keeps "
                        "control of a servo 0.6x its model and of twice its delay, where 8 "
                        "loses it (docs/results.md, 'Margin')")
    smith_ki: float = param(15.0, "1/s", 0.0, 1e4, "C(s) integral gain")
    smith_kd: float = param(0.0, "s", 0.0, 10.0, "C(s) derivative gain")
    smith_tf_s: float = param(0.004, "s", 1e-4, 1.0, "C(s) derivative filter time constant")
    smith_delay_scale: float = param(
        1.4, "-", 0.1, 5.0,
        "the Smith predictor's model delay / actuators.servo_delay_s. The 18 ms of Sect. IV-B "
        "is 'about'; a predictor delay too short by 2x loses control within 2 s, one too long "
        "by 2x does not: 1.4 (25 ms) centres the mismatch of true delays 0.5-2x the nominal "
        "in what the loop tolerates (docs/results.md, 'Margin'); the paper: 1")
    smith_delay_adapt: bool = param(
        True, "-", doc="identify the servo's delay online from the tilt readbacks and move "
        "the Smith predictor's model delay to it, one control tick at a time within "
        "0.5-2.5x its configured delay (holofc.control.servo_adapt); the paper: off")
    smith_scale_adapt: bool = param(
        False, "-", doc="with smith_delay_adapt: identify the servo's time scale k too (G(s) "
        "= G_est(s / k), 0.4-2) and fly the predictor's model at it (holofc.control."
        "servo_adapt.ServoModelAdapter). Off: on `flight` it finds a 0.6x servo (0.600) but "
        "puts the 0.9x one at 0.95-1.5 and a 2x-delayed one at 1.9 (docs/results.md, "
        "'Margin'); the delay alone keeps the envelope")
    smith_preflight_ident: bool = param(
        True, "-", doc="armed on the ground and idle, fly a 0.2 rad tilt doublet and fit "
        "the servo's time scale k and delay from the potentiometers (holofc.control."
        "servo_adapt.ServoPreflightIdent); the Smith predictor's model is set to them and "
        "the position poles scaled by f <= 1 (servo_adapt.pole_scale) and the attitude poles by "
        "min(1, 1.1 f); take-off is refused until it "
        "is done, or when the fit is poor or outside k 0.6-1.6 or the delay above 2x (+10 ms "
        "of the readings' path). Keeps a 0.6-0.7x, 1.7-2x-delayed servo (docs/results.md, "
        "'Margin'); the paper: off")
    mocap_latency_s: float = param(
        0.015, "s", 0.0, 0.1,
        "pose age assumed at its arrival (holofc.control.latency): the pose is predicted "
        "forward over it with the gyro and the velocity led by the model's acceleration (24). "
        "Over-compensating is benign, under-compensating is not: 15 ms holds true latencies "
        "0-25 ms (docs/results.md, 'Margin'); 0: the paper's loop, a pose taken as current")
    mocap_latency_source: str = param(
        "stamps", "-", doc="where the pose age comes from: 'stamps' (arrival - capture on a "
        "common clock, the mocap link's smallest transport seen: the mocap PC synchronised "
        "to ours, PTP or the simulator; slew-limited, mocap_latency_s until measured and "
        "whenever the measurement is outside 0-50 ms) or 'prior' (mocap_latency_s always)",
        choices=("stamps", "prior"))
    lift_bias: bool = param(
        True, "-", doc="estimate the vertical acceleration the model (24) misses (thrust map, "
        "mass: a low-pass of the poses' vertical velocity derivative minus (24)) and "
        "compare p_dd_d with (24)'s p_dd plus it in (18) (holofc.control.latency.LiftBias): "
        "without it a thrust / weight 10 % off settles 3 cm low or high; the paper: off")
    tilt_rate_clip: bool = param(
        True, "-", doc="clip the tilt rates w_alpha of (16) at actuators.tilt_rate_max_rad_s "
        "(flagged either way). Not in the paper's controller (`--controller paper` flies "
        "without it)")
    velocity_filter_hz: float = param(
        15.0, "Hz", 1.0, 100.0,
        "cut-off of the 2nd-order filter on the differentiated mocap position (Sect. IV-B)")


@dataclass(frozen=True)
class Params:
    """All parameter sets; one immutable object for a vehicle and its controller."""

    vehicle: VehicleParams = field(default_factory=VehicleParams)
    propeller: PropellerParams = field(default_factory=PropellerParams)
    actuators: ActuatorParams = field(default_factory=ActuatorParams)
    sensors: SensorParams = field(default_factory=SensorParams)
    aero: AeroParams = field(default_factory=AeroParams)
    rates: RateParams = field(default_factory=RateParams)
    nullspace: NullspaceParams | None = None   # None: NULLSPACE_PRESETS[weighting]
    controller: ControllerParams = field(default_factory=ControllerParams)
    gains: Gains | None = None

    def __post_init__(self) -> None:
        if self.gains is None:
            object.__setattr__(self, "gains", GAIN_PRESETS[self.controller.gains_preset])
        if self.nullspace is None:
            object.__setattr__(self, "nullspace", NULLSPACE_PRESETS[self.controller.weighting])

    def replace(self, **changes: Any) -> Params:
        return dataclasses.replace(self, **changes)


#: `--controller NAME` (holofc sim, holofc sweep): the controller settings of a design,
#: applied over a parameter set by controller_design(). "holofc": the shipped defaults
#: (margin: latency compensation, the predictor's delay centred, C(s) at kp 16). "paper":
#: the paper's controller as published: its Moore-Penrose allocation (16) with the
#: unweighted law's H weights, the realistic gains of Sects. V-B/VI, the Smith predictor on
#: the nominal delay with the kp the realistic eight was tuned at, poses taken as current,
#: no tilt-rate clip.
CONTROLLER_DESIGNS: dict[str, dict[str, Any]] = {
    "holofc": {},
    "paper": {"weighting": "unweighted", "gains_preset": "realistic", "smith_kp": 8.0,
              "smith_delay_scale": 1.0, "smith_delay_adapt": False,
              "smith_preflight_ident": False, "mocap_latency_s": 0.0,
              "mocap_latency_source": "prior",
              "tilt_rate_clip": False, "lift_bias": False},
}


def controller_design(params: Params, name: str) -> Params:
    """params with the controller of design `name` (CONTROLLER_DESIGNS); "holofc" returns
    params unchanged. The paper's design also takes its law's H weights and gains."""
    if name not in CONTROLLER_DESIGNS:
        raise ParamError(f"controller {name!r}: must be one of {', '.join(CONTROLLER_DESIGNS)}")
    over = CONTROLLER_DESIGNS[name]
    if not over:
        return params
    c = params.controller.replace(**over)
    return params.replace(controller=c, nullspace=NULLSPACE_PRESETS[c.weighting],
                          gains=GAIN_PRESETS[c.gains_preset])


_SECTIONS: dict[str, type[Section]] = {
    "vehicle": VehicleParams, "propeller": PropellerParams, "actuators": ActuatorParams,
    "sensors": SensorParams, "aero": AeroParams, "rates": RateParams, "nullspace": NullspaceParams,
    "controller": ControllerParams, "gains": Gains,
}


def _preset_bases(ctrl: ControllerParams) -> dict[str, Section]:
    """What [gains] and [nullspace] start from under these controller settings: the
    presets Params() flies without the sections."""
    return {"gains": GAIN_PRESETS[ctrl.gains_preset],
            "nullspace": NULLSPACE_PRESETS[ctrl.weighting]}


def params_from_dict(d: dict, source: str = "<dict>") -> Params:
    """Build :class:`Params` from nested tables; unknown sections or keys are refused.

    Every key left out keeps the value Params() gives it under the same [controller]:
    in [gains] and [nullspace] that is the preset controller.gains_preset and
    controller.weighting select (GAIN_PRESETS, NULLSPACE_PRESETS), whether the table is
    absent or names some keys only. So {} and a table naming only defaults give Params().
    """
    if not isinstance(d, dict):
        raise ParamError(f"{source}: expected a table of sections")
    for name in d:
        if name not in _SECTIONS:
            raise ParamError(f"{source}: unknown section [{name}] (known: "
                             f"{', '.join(_SECTIONS)})")
    kwargs: dict[str, Any] = {}
    try:
        # [controller] first, whatever the file's order: it picks the presets' bases
        if "controller" in d:
            kwargs["controller"] = ControllerParams.from_dict(d["controller"])
        bases = _preset_bases(kwargs.get("controller") or ControllerParams())
        for name, table in d.items():
            if name != "controller":
                kwargs[name] = _SECTIONS[name].from_dict(table, base=bases.get(name))
    except TypeError as exc:  # pragma: no cover - from_dict checks keys first
        raise ParamError(f"{source}: {exc}") from exc
    for name, base in bases.items():
        kwargs.setdefault(name, base)
    return Params(**kwargs)


#: the deepest nesting of tables and arrays a holofc TOML file may have (the deepest
#: holofc writes is 2: a section and an array); deeper is refused before it is parsed
TOML_MAX_DEPTH = 16
_CONTROL_RE = re.compile(r"[\x00-\x08\x0a-\x1f\x7f]")


def _depth_ok(text: str) -> bool:
    """Whether the brackets outside strings and comments nest at most TOML_MAX_DEPTH deep
    (a cheap scan: tomllib recurses per level and a deep file is a RecursionError)."""
    depth = 0
    i, n = 0, len(text)
    while i < n:
        c = text[i]
        if c in "\"'":
            q3 = text[i:i + 3]
            if q3 in ('"""', "'''"):
                j = text.find(q3, i + 3)
                i = n if j < 0 else j + 3
                continue
            j = i + 1
            while j < n and text[j] != c and text[j] != "\n":
                j += 2 if (c == '"' and text[j] == "\\") else 1
            i = j + 1
            continue
        if c == "#":
            j = text.find("\n", i)
            i = n if j < 0 else j
            continue
        if c in "[{":
            depth += 1
            if depth > TOML_MAX_DEPTH:
                return False
        elif c in "]}":
            depth = max(0, depth - 1)
        i += 1
    return True


def _check_strings(obj: Any, where: str, source: str) -> None:
    """No control characters (newline, NUL, ...) in any key or string value."""
    if isinstance(obj, dict):
        for k, v in obj.items():
            if _CONTROL_RE.search(k):
                raise ParamError(f"{source}: key {k!r} in {where or 'the top table'} has a "
                                 "control character")
            _check_strings(v, f"{where}.{k}" if where else k, source)
    elif isinstance(obj, list):
        for v in obj:
            _check_strings(v, where, source)
    elif isinstance(obj, str) and _CONTROL_RE.search(obj):
        bad = _CONTROL_RE.search(obj)
        assert bad is not None
        raise ParamError(f"{source}: {where}: a string with a control character "
                         f"({bad.group()!r})")


def read_toml(path: str | Path) -> tuple[dict, str]:
    """A holofc TOML file (parameters or the daemon's config) as (table, its text);
    ParamError with one line on anything that is not a sound file: unreadable, not
    UTF-8, not TOML, an integer too long to read (Python's 4300-digit limit), nesting
    deeper than TOML_MAX_DEPTH, control characters in keys or strings."""
    path = Path(path)
    if "\x00" in str(path):
        raise ParamError(f"{str(path)!r}: a path with a NUL character")
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ParamError(f"{path}: cannot read: {exc.strerror or exc}") from exc
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ParamError(f"{path}: not UTF-8 text (byte {exc.start}: "
                         f"{raw[exc.start:exc.start + 1]!r})") from None
    if not _depth_ok(text):
        raise ParamError(f"{path}: not valid TOML here: tables or arrays nested deeper "
                         f"than {TOML_MAX_DEPTH}")
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ParamError(f"{path}: not valid TOML: {exc}") from exc
    except ValueError as exc:  # int("9" * 5000): Python's integer string limit
        raise ParamError(f"{path}: not valid TOML here: {exc}") from None
    except RecursionError:
        raise ParamError(f"{path}: not valid TOML here: nested too deep") from None
    _check_strings(data, "", str(path))
    return data, text


def load_params(path: str | Path | None = None) -> Params:
    """Load a TOML parameter file (sections as in ``holofc/data/default.toml``).

    Keys left out keep their defaults (in [gains] and [nullspace]: the presets the
    file's [controller] selects; params_from_dict). None gives the defaults, Params().
    """
    if path is None:
        return Params()
    data, _text = read_toml(path)
    return params_from_dict(data, source=str(path))


_TOML_ESC = {"\\": "\\\\", '"': '\\"', "\n": "\\n", "\t": "\\t", "\r": "\\r",
             "\b": "\\b", "\f": "\\f"}


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        # a TOML basic string: backslash, quote and every control character escaped
        # (a raw newline or NUL would end the string or the file's validity)
        return '"' + "".join(_TOML_ESC.get(ch) or (f"\\u{ord(ch):04x}" if
                                                   _CONTROL_RE.match(ch) else ch)
                             for ch in v) + '"'
    if isinstance(v, float) and not math.isfinite(v):
        return "nan" if math.isnan(v) else ("inf" if v > 0 else "-inf")
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    return repr(v)


#: first line of every params file holofc writes; param/save overwrites only such files
PARAMS_HEADER = "# holofc parameters"


def params_to_toml(params: Params, with_docs: bool = True) -> str:
    """Write every parameter as TOML, each preceded by its unit, range and description."""
    out: list[str] = [PARAMS_HEADER + " (units in the comments). Written by holofc "
                      "(`holofc param defaults` prints the defaults).", ""]
    for name in _SECTIONS:
        section = getattr(params, name)
        out.append(f"[{name}]")
        for f in dataclasses.fields(section):
            m = f.metadata
            if with_docs and m:
                rng = ""
                if m.get("choices"):
                    rng = " one of " + "|".join(m["choices"])
                elif m.get("lo") is not None or m.get("hi") is not None:
                    rng = f" range [{m.get('lo')}, {m.get('hi')}]"
                out.append(f"# {m.get('doc', '')} [{m.get('unit', '')}]{rng}")
            out.append(f"{f.name} = {_toml_value(getattr(section, f.name))}")
        out.append("")
    return "\n".join(out)


def describe(params: Params) -> list[dict]:
    """One row per parameter: key, value, unit, range and description (for `param list`)."""
    rows = []
    for name in _SECTIONS:
        section = getattr(params, name)
        for f in dataclasses.fields(section):
            m = f.metadata
            v = getattr(section, f.name)
            rows.append({"key": f"{name}.{f.name}", "value": list(v) if isinstance(v, tuple)
                         else v, "unit": m.get("unit"), "lo": m.get("lo"), "hi": m.get("hi"),
                         "choices": list(m["choices"]) if m.get("choices") else None,
                         "doc": m.get("doc")})
    return rows
