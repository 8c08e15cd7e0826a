"""Which inner loops run: the compiled holofc._native or the Python float paths.

holofc._native (holofc/_native.c) transcribes four hot float paths -- the complete
model's right-hand side and RK4 step (fast_dynamics.py, sim/plant.py), Decoupling's
A, b, (24) (model/decoupling.py), the weighted A^+ solve of (16) (control/tracking.py)
and the tilt servos' Smith predictor with its PID, rate-limited model and Butterworth
(SmithPredictor, control/servo.py) -- and is pinned to them and to the numpy reference
by tests/test_native.py. The Python paths stay the readable definition and run where
the module was not built. Objects consult `native` when they are constructed.

HOLOFC_NATIVE=0 in the environment selects the Python paths on purpose (to compare, or
to rule the C code out); 1 or unset: the compiled module when it is importable.
"""

from __future__ import annotations

import contextlib
import os

__all__ = ["native", "native_enabled", "load", "python_paths"]


def load(setting: str | None = None):
    """The holofc._native module, or None for the Python float paths."""
    setting = os.environ.get("HOLOFC_NATIVE", "1") if setting is None else setting
    if setting not in ("0", "1"):
        raise ValueError(f"HOLOFC_NATIVE={setting!r}: must be 0 (Python float paths) or 1 "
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
    """Objects constructed inside this block use the Python float paths (the benchmark
    measures both in one run; tests compare them)."""
    global native
    saved = native
    native = None
    try:
        yield
    finally:
        native = saved
