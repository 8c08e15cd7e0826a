"""Every bad input a one-line error with the documented exit code (issue 24): integers too
long to read, nesting too deep, control characters in keys and strings, missing files;
the TOML writer escapes what it writes."""

from __future__ import annotations

import os
import subprocess
import sys
import tomllib

import pytest

from holofc.params import ParamError, Params, _toml_value, load_params, params_to_toml

EXE = os.path.join(os.path.dirname(sys.executable), "holofc")


def _run(*args) -> subprocess.CompletedProcess:
    return subprocess.run([EXE, *args], capture_output=True, text=True, timeout=60)


BAD = {
    "huge_int": "[gains]\nk_H = " + "9" * 5000 + "\n",
    "deep_arrays": "[gains]\nK_p1 = " + "[" * 5000 + "]" * 5000 + "\n",
    "deep_tables": "x = " + "{a = " * 3000 + "1" + "}" * 3000 + "\n",
    "nul_in_string": '[controller]\ngains_preset = "a\\u0000b"\n',
    "newline_in_key": '[gains]\n"k\\nH" = 1.0\n',
    "not_utf8": "[gains]\nk_H = 1.0 # \udcff\n",
}


@pytest.fixture(params=sorted(BAD))
def bad_file(request, tmp_path):
    p = tmp_path / f"{request.param}.toml"
    text = BAD[request.param]
    p.write_bytes(text.encode("utf-8", "surrogateescape"))
    return p


def test_bad_file_is_a_param_error(bad_file):
    with pytest.raises(ParamError) as ei:
        load_params(bad_file)
    assert "\n" not in str(ei.value) and str(bad_file) in str(ei.value)


@pytest.mark.parametrize("verb", [("param", "check"), ("run", "--check", "--config")])
def test_bad_file_exits_2_with_one_line(bad_file, verb):
    r = _run(*verb, str(bad_file))
    assert r.returncode == 2, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr


@pytest.mark.parametrize("verb", [("param", "check"), ("param", "diff"), ("replay",),
                                  ("plot",), ("run", "--check", "--config")])
def test_missing_file_is_exit_2_everywhere(tmp_path, verb):
    r = _run(*verb, str(tmp_path / "missing.toml"))
    assert r.returncode == 2, (verb, r.returncode, r.stderr)
    assert len(r.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize("s", ["a\nb", 'q"uote', "back\\slash", "nul\x00", "tab\t", "\x1b[31m",
                               "del\x7f", "é ü"])
def test_toml_writer_escapes_every_string(s):
    assert tomllib.loads(f"x = {_toml_value(s)}")["x"] == s


def test_written_params_read_back():
    text = params_to_toml(Params())
    assert tomllib.loads(text)


def test_param_diff(tmp_path):
    a = tmp_path / "a.toml"
    a.write_text("[gains]\nk_H = 0.25\n")
    r = _run("param", "diff", str(a), str(a))
    assert r.returncode == 0 and r.stdout == ""
    r = _run("param", "diff", str(a))
    assert r.returncode == 1   # the K_* keep the preset's values: k_H alone differs
    assert r.stdout.splitlines() == [f"gains.k_H: 0.25 ({a}) -> 1.0 (defaults)"]


def test_control_characters_refused_from_any_table():
    """Not only from a file: a table built in code (the demo, the emulator) too, and an
    unknown key with a newline still gives a one-line message."""
    from holofc.daemon.config import config_from_dict

    with pytest.raises(ParamError, match="control characters"):
        config_from_dict({"daemon": {"vehicle": "holo\n1"}})
    with pytest.raises(ParamError) as ei:
        config_from_dict({"daemon": {"vehi\ncle": "x"}})
    assert "\n" not in str(ei.value)
