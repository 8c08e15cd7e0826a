"""state_json's ints and strs (holofc/_shell.c: the digits of an int that fits 64 bits,
an ASCII str with nothing to escape copied as it is) against its definition,
telemetry.state_json_py, on the edges: 64-bit limits and one past, IntEnum members,
bools, ASCII with every character json escapes, non-ASCII."""

import enum

import pytest

from holofc.daemon.telemetry import state_json_py

nat = pytest.importorskip("holofc._native")


class _E(enum.IntEnum):
    A = -7
    B = 2**40


def test_ints_and_strs_as_the_definition_writes_them():
    ints = [0, 1, -1, 9, 10, -10, 2**31, -2**31, 2**63 - 1, -2**63, 2**63, -2**63 - 1,
            10**19, -10**25, True, False, _E.A, _E.B, *range(-1000, 1000, 7)]
    strs = ["", "a", "state", "x y~", '"', "\\", 'a"b', "a\\b", "\x00", "\x1f", "\x7f",
            "tab\t", "\u00e9", "\U0001f600", "DISARMED", "~" * 300]
    obj = {"i": ints, "s": strs, **{s: i for s, i in zip(strs, ints, strict=False)}}
    assert nat.state_json(obj) == state_json_py(obj)
    for v in (*ints, *strs):
        assert nat.state_json([v]) == state_json_py([v]), repr(v)
