"""Realism profiles: how the simulated vehicle differs from the model the controller flies.

The controller (holofc.core.pipeline.FlightCore) is built from the nominal Params; the
emulated world (holofc.sim.world.world.EmulatedWorld) builds its plant, servos, motors and
sensors from the same Params *and* a Realism profile, which says, source by source, how
the truth departs from the nominal values. With every scale 1 and every offset 0
(profile "datasheet") the world is the one holofc always had: the servo is G_est (28),
the motors the 30 ms BL-Ctrl lag, the noise the data-sheet values of [sensors].

Each field is a mismatch with its unit, range and where its magnitude comes from
(STYLE 6); the TOML files in holofc/data/realism/ carry the same comments, and a lab
copies one and edits it:

    holofc sim eight --mode realistic --realism paper-sim
    holofc sim eight --mode realistic --realism ./my_vehicle.toml

Scales multiply the nominal value (so a profile works with any --params file); offsets
and the environment (wind, battery) are absolute. Quantities drawn once per run (the
per-propeller thrust errors, potentiometer offsets, the gyro's turn-on bias) come from
the run's seed, on a stream of their own ([seed, 3]); the sensor noise keeps its stream
([seed]), so a profile that only changes magnitudes draws the same numbers.

Sources and magnitudes are discussed in docs/servo.md, "Model mismatch".
"""

from __future__ import annotations

import dataclasses
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from holofc.params import ParamError, Params, Section, _toml_value, param

__all__ = ["Realism", "ServoTruth", "MotorTruth", "PropellerTruth", "BodyTruth", "MocapTruth",
           "GyroTruth", "BatteryTruth", "WindTruth", "PROFILES", "load_realism",
           "realism_from_dict", "realism_to_toml", "truth_params", "Draws", "draw"]

#: the profiles shipped in holofc/data/realism/<name>.toml
PROFILES = ("ideal", "datasheet", "paper-sim", "flight")


@dataclass(frozen=True)
class ServoTruth(Section):
    SECTION = "servo"
    bandwidth_scale: float = param(
        1.0, "-", 0.05, 5.0,
        "time scale of the true servo against G_est (28): G(s) = G_est(s / k), poles and zero "
        "times k. < 1: slower than the predictor's model. (28) was fitted to one 45 deg "
        "step at hover spin (Fig. 10); the paper does not give the fit's error")
    damping_scale: float = param(
        1.0, "-", 0.1, 5.0,
        "damping ratio of the true servo against G_est's 0.83 (a1 scaled at fixed wn)")
    delay_scale: float = param(
        1.0, "-", 0.0, 5.0,
        "true transport delay / the predictor's T (18 ms, 'about' in Sect. IV-B)")
    rate_max_scale: float = param(1.0, "-", 0.05, 5.0,
                                  "true maximum tilt rate / actuators.tilt_rate_max_rad_s "
                                  "(4.1 rad/s, Sect. IV-A), which the predictor assumes")
    dead_band_rad: float = param(
        0.0, "rad", 0.0, 0.2,
        "the servo ignores a command within this of the one it holds (a servo's dead band; "
        "not given by the paper or measured here)")
    backlash_rad: float = param(0.0, "rad", 0.0, 0.2,
                                "total play of the gear train and the tilt linkage (a play "
                                "operator on the angle the group follows)")
    pot_noise_scale: float = param(1.0, "-", 0.0, 100.0,
                                   "potentiometer noise / sensors.pot_noise_rad")
    pot_offset_sigma_rad: float = param(
        0.0, "rad", 0.0, 0.2,
        "1-sigma per-servo offset of the potentiometer reading (calibration), drawn per run")


@dataclass(frozen=True)
class MotorTruth(Section):
    SECTION = "motor"
    tau_scale: float = param(1.0, "-", 0.05, 20.0,
                             "speed-loop time constant / actuators.motor_tau_s when speeding up")
    tau_down_scale: float = param(
        1.0, "-", 0.05, 20.0, "the same when slowing down (an ESC without active braking "
        "coasts down: 1.5-3x slower)")
    speed_noise_scale: float = param(1.0, "-", 0.0, 100.0,
                                     "speed ripple / sensors.motor_speed_noise_rad_s")


@dataclass(frozen=True)
class PropellerTruth(Section):
    SECTION = "propeller"
    thrust_scale: float = param(
        1.0, "-", 0.5, 1.5, "true thrust map / (25) for every propeller (air density, "
        "the test stand's 0.45 m height: Fig. 8)")
    thrust_sigma: float = param(
        0.0, "-", 0.0, 0.2,
        "1-sigma relative thrust error of each propeller, drawn per run (blade and motor "
        "spread; (25) is one fit for all four)")
    drag_scale: float = param(1.0, "-", 0.5, 1.5, "true drag torque / (26)")


@dataclass(frozen=True)
class BodyTruth(Section):
    SECTION = "body"
    mass_scale: float = param(1.0, "-", 0.5, 1.5,
                              "true mass / vehicle.mass_kg (1.32 kg nominal, Sect. IV-A)")
    inertia_scale: tuple[float, float, float] = param(
        (1.0, 1.0, 1.0), "-", 0.3, 3.0,
        "true I_B / vehicle.I_B_diag_kg_m2 per axis (the paper's are from CAD, Sect. IV-A)")
    com_offset_m: tuple[float, float, float] = param(
        (0.0, 0.0, 0.0), "m", -0.05, 0.05,
        "true centre of mass in F_B (the model puts it at O_B, Sect. II-A); the mocap "
        "marker tree reports O_B")


@dataclass(frozen=True)
class MocapTruth(Section):
    SECTION = "mocap"
    position_noise_scale: float = param(1.0, "-", 0.0, 1000.0,
                                        "position noise / sensors.mocap_position_noise_m")
    angle_noise_scale: float = param(1.0, "-", 0.0, 1000.0,
                                     "orientation noise / sensors.mocap_angle_noise_rad")
    latency_s: float = param(0.0, "s", 0.0, 0.1,
                             "capture to arrival at the core, on top of SimConfig's "
                             "mocap_latency_ticks (processing and network)")
    jitter_s: float = param(0.0, "s", 0.0, 0.05, "uniform extra latency in [0, jitter)")


@dataclass(frozen=True)
class GyroTruth(Section):
    SECTION = "gyro"
    noise_scale: float = param(1.0, "-", 0.0, 1000.0,
                               "rate noise / sensors.gyro_noise_density_rad_s_sqrt_hz "
                               "(vibration of the frame adds to the data sheet's density)")
    bias_walk_scale: float = param(1.0, "-", 0.0, 1000.0,
                                   "bias random walk / sensors.gyro_bias_walk_rad_s_sqrt_s")
    bias_initial_sigma_rad_s: float = param(
        0.0, "rad/s", 0.0, 0.5,
        "1-sigma turn-on bias left after the start-up calibration, drawn per run")


@dataclass(frozen=True)
class BatteryTruth(Section):
    SECTION = "battery"
    sag_per_min: float = param(
        0.0, "1/min", 0.0, 0.5,
        "fall of the pack voltage per minute of flight, relative: the BL-Ctrl's top speed "
        "falls with it and its speed loop slows as V0/V (not in the paper)")
    pack_full_V: float = param(
        16.0, "V", 6.0, 30.0,
        "pack voltage at the start of a flight under the hover load (a 4S LiPo at 4.0 V a "
        "cell): V0 of the sag, what the uC board's ADC reads times V/V0")


@dataclass(frozen=True)
class WindTruth(Section):
    SECTION = "wind"
    gust_force_sigma_N: float = param(
        0.0, "N", 0.0, 20.0,
        "1-sigma of a gust force on the body, per world axis (first-order Gauss-Markov); "
        "indoor draughts and the vehicle's own recirculation")
    gust_torque_sigma_Nm: float = param(0.0, "N m", 0.0, 2.0,
                                        "1-sigma of a gust torque per body axis")
    gust_tau_s: float = param(1.0, "s", 0.01, 100.0, "correlation time of the gusts")


_SECTIONS: dict[str, type[Section]] = {
    "servo": ServoTruth, "motor": MotorTruth, "propeller": PropellerTruth, "body": BodyTruth,
    "mocap": MocapTruth, "gyro": GyroTruth, "battery": BatteryTruth, "wind": WindTruth,
}


@dataclass(frozen=True)
class Realism:
    """A complete profile: one frozen section per source of mismatch."""

    name: str = "datasheet"
    description: str = ""
    noise: bool = True        # False: every noise source off (the "ideal" profile)
    servo: ServoTruth = field(default_factory=ServoTruth)
    motor: MotorTruth = field(default_factory=MotorTruth)
    propeller: PropellerTruth = field(default_factory=PropellerTruth)
    body: BodyTruth = field(default_factory=BodyTruth)
    mocap: MocapTruth = field(default_factory=MocapTruth)
    gyro: GyroTruth = field(default_factory=GyroTruth)
    battery: BatteryTruth = field(default_factory=BatteryTruth)
    wind: WindTruth = field(default_factory=WindTruth)

    def replace(self, **changes: Any) -> Realism:
        return dataclasses.replace(self, **changes)

    def with_value(self, key: str, value: Any) -> Realism:
        """A copy with one field changed, key 'section.field' (validated)."""
        sec, _, name = key.partition(".")
        if sec not in _SECTIONS or not name:
            raise ParamError(f"realism key {key!r}: expected section.field with section one "
                             f"of {', '.join(_SECTIONS)}")
        table = getattr(self, sec).to_dict()
        if name not in table:
            raise ParamError(f"realism.{key}: unknown key (known: {', '.join(sorted(table))})")
        table[name] = value
        return self.replace(**{sec: _SECTIONS[sec].from_dict(table, f"realism.{sec}")})

    def get(self, key: str) -> Any:
        sec, _, name = key.partition(".")
        return getattr(getattr(self, sec), name)


def realism_from_dict(d: dict, source: str = "<dict>") -> Realism:
    if not isinstance(d, dict):
        raise ParamError(f"{source}: expected a table")
    kw: dict[str, Any] = {}
    for k, v in d.items():
        if k in ("name", "description"):
            if not isinstance(v, str):
                raise ParamError(f"{source}: {k} must be a string")
            kw[k] = v
        elif k == "noise":
            if not isinstance(v, bool):
                raise ParamError(f"{source}: noise must be true/false")
            kw[k] = v
        elif k in _SECTIONS:
            kw[k] = _SECTIONS[k].from_dict(v, f"realism.{k}")
        else:
            raise ParamError(f"{source}: unknown section or key {k!r} (known: name, "
                             f"description, noise, {', '.join(_SECTIONS)})")
    return Realism(**kw)


def load_realism(name_or_path: str | Path | Realism | None) -> Realism:
    """A shipped profile by name (PROFILES), a TOML file, or a Realism as it is.
    None: "datasheet" (what EmulatedWorld always built)."""
    if isinstance(name_or_path, Realism):
        return name_or_path
    if name_or_path is None:
        return Realism()
    text = str(name_or_path)
    if text in PROFILES:
        data = (resources.files("holofc") / "data" / "realism" / f"{text}.toml").read_bytes()
        source = f"realism profile {text}"
    else:
        path = Path(text)
        try:
            data = path.read_bytes()
        except OSError as exc:
            raise ParamError(f"--realism {text}: not one of {', '.join(PROFILES)} and "
                             f"cannot read it as a file ({exc.strerror})") from None
        source = str(path)
    try:
        d = tomllib.loads(data.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ParamError(f"{source}: not valid TOML: {exc}") from None
    d.setdefault("name", Path(text).stem if text not in PROFILES else text)
    return realism_from_dict(d, source)


def realism_to_toml(r: Realism, with_docs: bool = True) -> str:
    """The profile as TOML, each field with its unit, range and source (a lab's template)."""
    out = ["# holofc realism profile (holofc/sim/plant/realism.py; docs/servo.md, "
           "'Model mismatch')",
           f"name = {_toml_value(r.name)}", f"description = {_toml_value(r.description)}",
           f"noise = {_toml_value(r.noise)}", ""]
    for sec in _SECTIONS:
        s = getattr(r, sec)
        out.append(f"[{sec}]")
        for f in dataclasses.fields(s):
            m = f.metadata
            if with_docs and m:
                out.append(f"# {m.get('doc', '')} [{m.get('unit', '')}] range "
                           f"[{m.get('lo')}, {m.get('hi')}]")
            out.append(f"{f.name} = {_toml_value(getattr(s, f.name))}")
        out.append("")
    return "\n".join(out)


# -- what a profile means for the world -----------------------------------------------------
@dataclass(frozen=True)
class Draws:
    """The per-run random part of a profile (from the seed's stream [seed, 3])."""

    thrust_scale: tuple[float, float, float, float]   # per propeller, times the map (25)
    wind_rng_seed: tuple[int, int]                     # the gust process's own stream


def draw(r: Realism, seed: int) -> Draws:
    rng = np.random.default_rng([seed, 3])
    e = rng.standard_normal(4)
    p = r.propeller
    s1, s2, s3, s4 = (float(p.thrust_scale * (1.0 + p.thrust_sigma * x)) for x in e)
    return Draws(thrust_scale=(s1, s2, s3, s4), wind_rng_seed=(seed, 4))


def truth_params(params: Params, r: Realism) -> Params:
    """The nominal parameters with the profile's scales applied: the vehicle the world
    flies (mass, inertia, propeller maps, servo, motor, sensors). The controller keeps
    `params`. Per-run draws (Draws) and the CoM offset act in the world itself."""
    v, pp, a, s = params.vehicle, params.propeller, params.actuators, params.sensors
    b = r.body
    vehicle = v.replace(mass_kg=v.mass_kg * b.mass_scale,
                        I_B_diag_kg_m2=tuple(i * k for i, k in zip(v.I_B_diag_kg_m2,
                                                                   b.inertia_scale,
                                                                   strict=True)))
    propeller = pp.replace(drag_poly=tuple(c * r.propeller.drag_scale for c in pp.drag_poly))
    # G(s) = G_est(s / k): every coefficient of s^j in num and den times k^-j, then the
    # damping: a1 times damping_scale at fixed a0 (normalised by den[0] below)
    k = r.servo.bandwidth_scale
    n1, n0 = a.servo_num
    d2, d1, d0 = a.servo_den
    n1, d2, d1 = n1 / k, d2 / (k * k), d1 / k
    d1 *= r.servo.damping_scale
    actuators = a.replace(servo_num=(n1, n0), servo_den=(d2, d1, d0),
                          servo_delay_s=a.servo_delay_s * r.servo.delay_scale,
                          tilt_rate_max_rad_s=a.tilt_rate_max_rad_s * r.servo.rate_max_scale)
    z = 1.0 if r.noise else 0.0
    g = r.gyro
    sensors = s.replace(
        gyro_noise_density_rad_s_sqrt_hz=z * s.gyro_noise_density_rad_s_sqrt_hz * g.noise_scale,
        gyro_bias_walk_rad_s_sqrt_s=z * s.gyro_bias_walk_rad_s_sqrt_s * g.bias_walk_scale,
        pot_noise_rad=z * s.pot_noise_rad * r.servo.pot_noise_scale,
        mocap_position_noise_m=z * s.mocap_position_noise_m * r.mocap.position_noise_scale,
        mocap_angle_noise_rad=z * s.mocap_angle_noise_rad * r.mocap.angle_noise_scale,
        motor_speed_noise_rad_s=z * s.motor_speed_noise_rad_s * r.motor.speed_noise_scale)
    return params.replace(vehicle=vehicle, propeller=propeller, actuators=actuators,
                          sensors=sensors)


def check_sections_documented() -> list[str]:
    """Fields without a unit or a description (tests keep this list empty)."""
    bad = []
    for name, cls in _SECTIONS.items():
        # (every Section subclass is a dataclass, Section itself is not: no type says both)
        for f in dataclasses.fields(cls):  # type: ignore[arg-type]
            if not f.metadata.get("doc") or not f.metadata.get("unit"):
                bad.append(f"{name}.{f.name}")
    return bad

