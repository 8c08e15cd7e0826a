"""The JSON Schema of telemetry/state (docs/zenoh_api.md), for `holofc view`'s
/holofc/telemetry channel: Foxglove completes plot paths from it (`/holofc/telemetry.
loop.period_error_us.p99`), and tests hold the daemon's output to it.

Derived from what the daemon publishes: FlightCore.state_obj (holofc/core/pipeline.py) and
Daemon.state_obj's additions (holofc/daemon/loop.py: t_s, loop, gc, log_path, rpy_d,
alpha_des, mocap.overwritten); the names of states, actions, phases, uC states, faults and
counters are read from the code that makes them, so the schema follows a rename. Every
object is closed (additionalProperties false): a key the daemon starts to publish without
a line here fails tests/test_ground_view.py, which validates every message it sees.

Numbers: telemetry writes a non-finite float as null (telemetry.state_json_py), so every
float may be null; counters are integers. The validator here is the small subset of JSON
Schema 2020-12 the schema uses (type, properties, required, additionalProperties, items,
minItems, maxItems, enum), so no dependency is added for it.
"""

from __future__ import annotations

import math
from dataclasses import fields
from typing import Any

__all__ = ["telemetry_schema", "validate"]


def _num() -> dict:
    return {"type": ["number", "null"]}


def _int() -> dict:
    return {"type": "integer"}


def _vec(n: int, nullable: bool = False) -> dict:
    return {"type": ["array", "null"] if nullable else "array", "items": _num(),
            "minItems": n, "maxItems": n}


def _obj(props: dict, required: bool = True) -> dict:
    out = {"type": "object", "properties": props, "additionalProperties": False}
    if required:
        out["required"] = sorted(props)
    return out


def _ints(names, required: bool = True) -> dict:
    return _obj({k: _int() for k in names}, required)


def _pct(*names: str) -> dict:
    return _obj({k: _num() for k in names})


def telemetry_schema() -> dict:
    """The schema (a dict, as foxglove.Channel takes it)."""
    from holofc.core.inout import UC_STATE_NAMES
    from holofc.daemon.links import MOCAP_REASONS
    from holofc.daemon.logrow import PHASE_CODES
    from holofc.daemon.supervisor import Action, Fault, State
    from holofc.protocol.framing import DecoderCounters

    dec = [f.name for f in fields(DecoderCounters)]
    imu = _obj({**{k: _int() for k in [*dec, "wrong_type", "substituted_ticks"]},
                "up": {"type": "boolean"}})
    uc_counts = [f"rx_{k}" for k in dec] + [
        "frames_sent", "frames_failed", "encode_refused", "wrong_type", "spin_saturated",
        "tilt_saturated", "spin_rephases"]
    board = ["board_rx_ok", "board_rx_crc_errors", "board_timeouts", "board_reset_cause",
             "board_i2c_errors"]   # from the first UC_STATUS on (links.UcLink.counters)
    uc = _obj({**{k: _int() for k in uc_counts + board}, "up": {"type": "boolean"},
               "state": {"type": "string",
                         "enum": sorted({*UC_STATE_NAMES.values(), "UNKNOWN"})},
               "vbat_V": _num(), "rc_kill": {"type": "boolean"}})
    uc["required"] = sorted(set(uc["required"]) - set(board))
    est_rejected = ["rejected_jump", "rejected_absurd", "rejected_volume", "rejected_zero",
                    "rejected_frozen", "reanchor_refused", "reanchored", "rejected_attitude"]
    estimator = _obj({
        "accepted": _int(), "refused_run": _int(), "refused_run_max": _int(),
        "attitude_refused_run": _int(), "rejected": _ints(est_rejected),
        **{k: _num() for k in (
            "innovation_m", "innovation_rad", "pos_test_ratio", "att_test_ratio",
            "pos_test_ratio_max", "att_test_ratio_max", "innovation_m_mean",
            "innovation_m_max", "innovation_rad_mean", "innovation_rad_max")}})
    mocap = _obj({
        "accepted": _int(), "rejected": _int(), "reseeded": _int(), "overwritten": _int(),
        "age_ms": _num(), "dead_reckoning": {"type": "boolean"},
        "rejected_by_reason": _ints([*MOCAP_REASONS, "nonfinite", "estimator_out_of_order",
                                     "jump", "estimator_invalid"])})
    loop = _obj({"period_error_us": _pct("p50", "p99", "max"),
                 "tick_compute_us": _pct("p50", "p99"), "tick_cpu_us": _pct("p50", "p99"),
                 "deadline_misses": _int()})
    gc = _obj({"collections": {"type": "array", "items": _int(), "minItems": 3,
                               "maxItems": 3},
               "max_pause_us": _vec(3)})
    props = {
        "t_s": {"type": "number"},
        "state": {"type": "string", "enum": [s.name for s in State]},
        "action": {"type": "string", "enum": [a.name for a in Action]},
        "phase": {"type": "string", "enum": ["", *PHASE_CODES]},
        "p_W": _vec(3), "v_W": _vec(3), "rpy": _vec(3), "omega_B": _vec(3),
        "p_d_W": _vec(3, True), "rpy_d": _vec(3, True), "e_P_W": _vec(3, True),
        "e_R": _vec(3, True),
        "alpha": _vec(4), "alpha_cmd": _vec(4), "alpha_des": _vec(4, True),
        "wbar": _vec(4), "wbar_cmd": _vec(4),
        "H": _num(), "saturation": _int(), "thrust_frac": _num(),
        "links": _obj({"imu": imu, "uc": uc}),
        "mocap": mocap,
        "estimator_status": estimator,
        # the pre-takeoff servo identification (holofc.core.report.servo_ident_obj):
        # "off" and "running" carry the state alone, "ok"/"refused" the fit too
        "servo_ident": {**_obj({"state": {"type": "string",
                                          "enum": ["off", "running", "ok", "refused"]},
                                "k": _num(), "delay_ms": _num(), "rms_mrad": _num(),
                                "pole_scale": _num(), "reason": {"type": ["string", "null"]}},
                               required=False), "required": ["state"]},
        "faults": {"type": "array", "items": {"type": "string",
                                              "enum": [f.value for f in Fault]}},
        "failsafe_events": _int(), "refused": _int(), "zenoh_rejected": _int(),
        "param_gen": _int(), "internal_errors": _int(),
        "loop": loop, "gc": gc, "log_path": {"type": ["string", "null"]},
    }
    out = _obj(props)
    out["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    out["title"] = "holofc telemetry/state"
    return out


def _is(t: str, v: Any) -> bool:
    if t == "null":
        return v is None
    if t == "boolean":
        return isinstance(v, bool)
    if t == "integer":
        return (isinstance(v, int) and not isinstance(v, bool)) or (
            isinstance(v, float) and math.isfinite(v) and v.is_integer())
    if t == "number":
        return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
    if t == "string":
        return isinstance(v, str)
    if t == "array":
        return isinstance(v, list)
    if t == "object":
        return isinstance(v, dict)
    raise ValueError(f"schema type {t!r} not handled by this validator")


def validate(obj: Any, schema: dict, path: str = "") -> list[str]:
    """Every way obj breaks schema, as "path: why" lines ([] when it conforms)."""
    errs: list[str] = []
    where = path or "(root)"
    types = schema.get("type")
    if types is not None:
        types = [types] if isinstance(types, str) else types
        if not any(_is(t, obj) for t in types):
            return [f"{where}: {type(obj).__name__} {str(obj)[:40]}, expected {'/'.join(types)}"]
    if "enum" in schema and obj not in schema["enum"]:
        errs.append(f"{where}: {obj!r} not one of {schema['enum']}")
    if isinstance(obj, dict):
        props = schema.get("properties", {})
        for k in schema.get("required", []):
            if k not in obj:
                errs.append(f"{where}: {k!r} missing")
        for k, v in obj.items():
            if k in props:
                errs += validate(v, props[k], f"{path}.{k}" if path else k)
            elif schema.get("additionalProperties", True) is False:
                errs.append(f"{where}: {k!r} not in the schema")
    if isinstance(obj, list):
        if len(obj) < schema.get("minItems", 0):
            errs.append(f"{where}: {len(obj)} items, at least {schema['minItems']}")
        if len(obj) > schema.get("maxItems", len(obj)):
            errs.append(f"{where}: {len(obj)} items, at most {schema['maxItems']}")
        if "items" in schema:
            for i, v in enumerate(obj):
                errs += validate(v, schema["items"], f"{path}[{i}]")
    return errs
