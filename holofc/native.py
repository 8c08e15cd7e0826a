"""Which inner loops run: the compiled holofc._native or the numpy definitions.

holofc._native (holofc/_native_src/*.c) computes the hot paths -- the complete model's
right-hand side and RK4 step (model/dynamics.py, sim/plant/plant.py), Decoupling's A, b, (24)
(model/decoupling.py), the law up to the solve and the weighted A^+ solve of (16)
(control/tracking.py), the tilt servos' Smith predictor with its PID, rate-limited
model and Butterworth (SmithPredictor, control/servo.py), the flight stack's whole
step around them (FlightStack.step, control/stack.py) and the mission's reference
(Mission.sample, control/mission.py), and the simulator's per-tick record (Rows,
sim/plant/closed_loop.py) -- and is pinned to their
Python definitions (numpy; for the Smith predictor and the law's output side, floats)
by tests/test_native.py. The Python definitions are the readable form and run where the
module was not built (slower). Objects consult `native` when they are constructed.

HOLOFC_NATIVE=0 in the environment selects the Python paths on purpose (to compare, or
to rule the C code out); 1 or unset: the compiled module when it is importable.
"""

from __future__ import annotations

import contextlib
import os

__all__ = ["native", "native_enabled", "load", "python_paths"]


def load(setting: str | None = None):
    """The holofc._native module, or None for the Python paths."""
    setting = os.environ.get("HOLOFC_NATIVE", "1") if setting is None else setting
    if setting not in ("0", "1"):
        raise ValueError(f"HOLOFC_NATIVE={setting!r}: must be 0 (Python paths) or 1 "
                         "(the compiled holofc._native when built)")
    if setting == "0":
        return None
    try:
        from holofc import _native
    except ImportError:
        return None
    return _native


native = load()


def native_enabled() -> bool:
    return native is not None


@contextlib.contextmanager
def python_paths():
    """Objects constructed inside this block use the Python paths (the benchmark
    measures both in one run; tests compare them)."""
    global native
    saved = native
    native = None
    try:
        yield
    finally:
        native = saved
