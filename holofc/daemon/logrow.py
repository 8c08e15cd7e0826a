"""The flight log's columns (one float64 row per tick; docs/operations.md lists them).

Grouped so that the tick fills contiguous slices: a group of n columns named
<prefix>_<suffix> is one slice assignment. Codes for state, action and phase are
the integers of State, Action and PHASE_CODES; code_tables() gives all of them by name
(the flight log stores it in its metadata).

Every name is a valid ROS 2 msg field name (lower_snake_case: ``[a-z][a-z0-9_]*``, no
``__``, no trailing ``_``), so strict readers (mcap-ros2-support, rosbags, Foxglove)
decode the row. Until 2026-12 three groups were named eP, eR and H, which ROS 2 refuses;
RENAMED maps the old names to the new (holofc plot reads logs of either).
"""

from __future__ import annotations

import re

__all__ = ["COLUMNS", "CORE_COLUMNS", "GROUPS", "PHASE_CODES", "RENAMED", "ROS2_FIELD_RE",
           "code_tables", "slice_of", "col"]

_XYZ = ("x", "y", "z")
_RPY = ("roll", "pitch", "yaw")
_P4 = ("1", "2", "3", "4")

#: (group, column suffixes, unit / meaning)
GROUPS: list[tuple[str, tuple[str, ...], str]] = [
    ("t_daemon_s", ("",), "tick wake-up time, s since the daemon started (the MCAP "
     "publish_time is the same instant in CLOCK_MONOTONIC ns)"),
    ("tick", ("",), "timer tick index (missed ticks included)"),
    ("state", ("",), "supervisor State code (0 DISARMED 1 ARMED 2 FLYING 3 FAILSAFE 4 KILLED)"),
    ("action", ("",), "Action code (0 OFF 1 IDLE 2 MISSION 3 LAND 4 BLIND 5 STOP)"),
    ("phase", ("",), "reference segment, PHASE_CODES (-1: no reference)"),
    ("p", _XYZ, "estimated position p_W [m] (at the tick, extrapolated)"),
    ("v", _XYZ, "estimated velocity v_W [m/s]"),
    ("rpy", _RPY, "estimated attitude, R = Rz(yaw) Ry(pitch) Rx(roll) [rad]"),
    ("omega", _XYZ, "body rate omega_B fed to the controller [rad/s]"),
    ("pd", _XYZ, "reference position p_d [m]"),
    ("vd", _XYZ, "reference velocity [m/s]"),
    ("rpyd", _RPY, "reference attitude [rad]"),
    ("e_p", _XYZ, "position error p_d - p [m] (18)"),
    ("e_r", _XYZ, "orientation error e_R (19) [rad]"),
    ("alpha", _P4, "measured tilt angles (IMU board) [rad]"),
    ("alpha_des", _P4, "alpha_des of (27) [rad]"),
    ("alpha_cmd", _P4, "tilt command after the Smith predictor [rad]"),
    ("wbar", _P4, "measured spin magnitudes (IMU board) [rad/s]"),
    ("wbar_cmd", _P4, "spin command, signed [rad/s]"),
    ("h_cost", ("",), "null-space cost H (21)"),
    ("saturation", ("",), "controller saturation bits (tracking.SAT_*)"),
    ("spin_sent", ("",), "1: SPIN_CMD written this tick, 0: not due, -1: refused by the link"),
    ("tilt_sent", ("",), "1: TILT_CMD written this tick, 0: not due, -1: refused"),
    ("missed", ("",), "deadlines missed before this tick"),
    ("imu_age_ms", ("",), "age of the latest IMU_DATA [ms]"),
    ("mocap_age_ms", ("",), "age of the latest accepted pose [ms]"),
    ("imu_ok", ("",), "frames accepted on the IMU link, IMU_DATA and IMU_STATUS (cumulative)"),
    ("imu_crc_errors", ("",), "IMU link CRC errors (cumulative)"),
    ("imu_lost", ("",), "IMU frames lost by SEQ (cumulative)"),
    ("mocap_accepted", ("",), "poses fed to and accepted by the estimator (cumulative)"),
    ("mocap_rejected", ("",), "poses refused (all reasons, cumulative)"),
    ("uc_sent", ("",), "frames written to the uC link (cumulative)"),
    ("uc_state", ("",), "UcState of the last UC_STATUS (-1 unknown)"),
    ("failsafe_events", ("",), "failsafe entries and escalations (cumulative)"),
    ("param_gen", ("",), "parameter generation: +1 at each applied param/set"),
    # measured by the shell around the flight core (the core's row ends before these)
    ("period_error_us", ("",), "|wake-up interval - period| [us]"),
    ("compute_prev_us", ("",), "compute time of the previous tick [us]"),
]
#: columns the flight core fills (FlightCore's row); the shell appends the rest
CORE_COLUMNS = len([1 for g, s, _ in GROUPS for _ in s]) - 2


#: the ROS 2 msg field-name rule (rosidl; mcap-ros2-support checks the same pattern)
ROS2_FIELD_RE = re.compile(r"^(?!.*__)(?!.*_$)[a-z][a-z0-9_]*$")
#: old column name -> new one (logs written before the ROS 2 names)
RENAMED: dict[str, str] = {**{f"eP_{a}": f"e_p_{a}" for a in _XYZ},
                           **{f"eR_{a}": f"e_r_{a}" for a in _XYZ}, "H": "h_cost"}


def _names(group: str, suffixes: tuple[str, ...]) -> list[str]:
    return [group if s == "" else f"{group}_{s}" for s in suffixes]


COLUMNS: list[str] = [n for g, s, _ in GROUPS for n in _names(g, s)]
_SLICES: dict[str, slice] = {}
_i = 0
for _g, _s, _ in GROUPS:
    _SLICES[_g] = slice(_i, _i + len(_s))
    _i += len(_s)
del _i, _g, _s


def slice_of(group: str) -> slice:
    return _SLICES[group]


def col(group: str) -> int:
    """Index of a one-column group."""
    s = _SLICES[group]
    if s.stop - s.start != 1:
        raise KeyError(f"{group} has {s.stop - s.start} columns")
    return s.start


#: reference segment names (mission.py and reference.py) -> code in the log
PHASE_CODES: dict[str, int] = {
    "idle": 0, "takeoff": 1, "settle": 2, "hover": 3, "rotate": 4, "eight": 5, "return": 6,
    "land": 7, "landed": 8, "brake": 9, "descend": 10, "down": 11, "approach": 12,
    "trajectory": 13,
}


def code_tables() -> dict[str, dict[str, int]]:
    """The integer codes of the coded columns, by name: state, action, phase, uc_state."""
    from holofc.daemon.supervisor import Action, State
    from holofc.protocol.messages import UcState

    return {"state": {s.name: int(s) for s in State},
            "action": {a.name: int(a) for a in Action},
            "phase": {**PHASE_CODES, "none": -1},
            "uc_state": {**{u.name: int(u) for u in UcState}, "unknown": -1}}
