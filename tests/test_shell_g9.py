"""state_json's floats (holofc/_shell.c g9_fast): format(v, ".9g") without dtoa where one
rounding decides it, dtoa elsewhere; held to format() on doubles of every exponent, on
ties and on the decade boundaries (issue 22: telemetry/state's encoding cost)."""

from __future__ import annotations

import math

import numpy as np
import pytest

nat = pytest.importorskip("holofc._native")


def _check(values) -> int:
    """Every value: the fast path's str is format()'s, or None; returns how many it took."""
    from holofc.daemon.telemetry import state_json_py

    fast = 0
    for v in values:
        v = float(v)
        if not math.isfinite(v):
            continue
        want = format(v, ".9g")
        got = nat.g9(v)
        if got is not None:
            assert got == want, (v.hex(), got, want)
            fast += 1
        assert nat.state_json([v]) == state_json_py([v]), v.hex()
    return fast


def test_g9_every_exponent_from_random_bits():
    rng = np.random.default_rng(22)
    v = rng.integers(0, 2**64, 100_000, dtype=np.uint64).view(np.float64)
    v = v[np.isfinite(v)]
    _check(v)
    # and where telemetry lives: 1e-12 .. 1e12, both signs
    w = rng.uniform(-12, 12, 100_000)
    w = np.sign(rng.uniform(-1, 1, w.size)) * 10.0 ** w
    assert _check(w) > 0.999 * w.size   # the fast path takes nearly all of them


def test_g9_ties_decades_and_short_decimals():
    vals = []
    for k in range(-30, 31):
        for d in (123456789.5, 999999999.5, 100000000.5, 999999999.4999999,
                  999999999.0, 100000000.0, 1.0, 5.0, 0.5, 999999999.9999999):
            x = d * 10.0 ** (k - 8)
            vals += [x, -x, math.nextafter(x, 0.0), math.nextafter(x, math.inf)]
    for k in range(-25, 26):
        x = 10.0 ** k
        vals += [x, math.nextafter(x, 0.0), math.nextafter(x, math.inf)]
    rng = np.random.default_rng(5)
    vals += [round(x, n) for x, n in zip(rng.uniform(-1000, 1000, 20_000),
                                          rng.integers(0, 9, 20_000), strict=True)]
    vals += list(rng.integers(-10**12, 10**12, 5_000).astype(float))
    vals += [0.0, -0.0, 5e-324, 2.2250738585072014e-308, 1.7976931348623157e308, 1e-5,
             1e-4, 9.9999999995e-5, 123456789.0, 1234567890.0, 0.1, 0.2, 0.3]
    _check(vals)
