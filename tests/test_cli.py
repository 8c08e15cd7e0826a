"""The `holofc` command as a user runs it: exit codes, JSON, bad arguments."""

import json
import os
import subprocess
import sys

import pytest


def run(*args, check=False):
    return subprocess.run([sys.executable, "-m", "holofc.cli", *args], capture_output=True,
                          text=True, timeout=300)


def test_sim_json_has_the_documented_keys(tmp_path):
    r = run("sim", "hover", "--duration", "1", "--json", "--out", str(tmp_path))
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    for key in ("scenario", "mode", "duration_s", "stable", "position_error_m",
                "orientation_error_rad", "mean_spin_rad_s", "final_alpha_rad", "H_final",
                "wall_time_s", "realtime_factor"):
        assert key in s
    assert set(s["position_error_m"]) >= {"mean", "max"}
    assert set(s["orientation_error_rad"]) == {"max_roll", "max_pitch", "max_yaw"}
    assert s["stable"] is True and s["duration_s"] == pytest.approx(1.0)
    names = {p.name for p in tmp_path.iterdir()}
    assert {"hover_ideal.csv", "hover_ideal_errors.png", "hover_ideal_cost.png",
            "hover_ideal_summary.json"} <= names


@pytest.mark.parametrize("args,msg", [
    (("sim", "loop"), "invalid choice"),
    (("sim", "hover", "--duration", "abc"), "not a number"),
    (("sim", "hover", "--duration", "0"), "outside"),
    (("sim", "hover", "--attitude", "rw:10"), "AXIS:DEGREES"),
    (("sim", "eight", "--attitude", "ry:10"), "hover scenario only"),
    (("sim", "eight", "--servo-rate", "100"), "--mode realistic"),
    (("sim", "eight", "--mode", "realistic", "--servo-rate", "-5"), "outside"),
    (("sim", "hover", "--seed", "x"), "not an integer"),
    (("--params", "/nonexistent.toml", "sim", "hover"), "cannot read"),
    (("demo", "--lockstep", "--realism", "windy"), "--realism windy: not one of"),
    (("demo", "--realism", "windy"), "--realism windy: not one of"),
    (("emulate", "--imu-port", "/tmp/holofc-x-imu", "--uc-port", "/tmp/holofc-x-uc",
      "--realism", "windy"), "--realism windy: not one of"),
    (("campaign", "--only", "3", "--realism", "windy"), "--realism windy: not one of"),
    (("campaign", "--boards", "avr"), "invalid choice"),
])
def test_bad_arguments_exit_nonzero_with_a_message(args, msg):
    r = run(*args)
    assert r.returncode != 0
    assert msg in r.stderr


def test_params_prints_loadable_toml(tmp_path):
    r = run("params")
    assert r.returncode == 0
    p = tmp_path / "x.toml"
    p.write_text(r.stdout)
    r2 = run("params", "--check", str(p))
    assert r2.returncode == 0 and r2.stdout == r.stdout


def _leaves(parser, path=()):
    """(verb path, parser) of every verb, nested ones (param set, cmd fly) included."""
    import argparse

    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not subs:
        yield path, parser
        return
    for name, p in subs[0].choices.items():
        yield from _leaves(p, (*path, name))


def test_every_option_has_help_and_every_verb_an_example():
    """Issue 13: options without help (sim --mode, bench --steps, demo --scenario ...)."""
    import argparse

    from holofc.cli import build_parser

    ap = build_parser()
    verbs = list(_leaves(ap))
    assert len(verbs) >= 20
    missing = []
    for path, p in [((), ap), *verbs]:
        for a in p._actions:
            if isinstance(a, argparse._HelpAction | argparse._SubParsersAction):
                continue
            if not a.help or a.help == argparse.SUPPRESS:
                missing.append(f"holofc {' '.join(path)} {a.option_strings or a.dest}")
        if path and "example:\n  holofc " not in (p.epilog or ""):
            missing.append(f"holofc {' '.join(path)}: no example")
    assert not missing, missing


def test_version():
    from holofc import __version__
    from holofc.version import commit

    r = run("--version")
    # the version and the commit of the checkout (issue 24)
    assert r.returncode == 0 and r.stdout.strip() == f"holofc {__version__} (commit {commit()})"
    head = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                          cwd=os.path.dirname(__file__))
    if head.returncode == 0:
        assert commit() == head.stdout.strip()


def test_params_may_follow_the_verb_with_the_same_meaning(tmp_path):
    p = tmp_path / "p.toml"
    p.write_text(run("param", "defaults").stdout.replace("k_H = 1.0", "k_H = 0.5"))
    before = run("--params", str(p), "param", "defaults")
    assert before.returncode == 0 and "k_H = 0.5" in before.stdout
    for args in (("sim", "hover", "--duration", "0.2", "--json", "--params", str(p)),
                 ("--params", str(p), "sim", "hover", "--duration", "0.2", "--json")):
        r = run(*args)
        assert r.returncode == 0, r.stderr
    both = run("--params", str(p), "sim", "hover", "--params", str(tmp_path / "other.toml"))
    assert both.returncode == 2 and "--params given twice" in both.stderr
    bad = run("sim", "hover", "--params", "/nonexistent.toml")
    assert bad.returncode != 0 and "cannot read" in bad.stderr


def test_param_defaults_check_and_the_deprecated_params(tmp_path):
    d = run("param", "defaults")
    assert d.returncode == 0 and "`holofc param defaults`" in d.stdout.splitlines()[0]
    f = tmp_path / "x.toml"
    f.write_text(d.stdout)
    c = run("param", "check", str(f))
    assert c.returncode == 0 and c.stdout == d.stdout
    f.write_text(d.stdout.replace("k_H = 1.0", "k_H = -1.0"))
    bad = run("param", "check", str(f))
    assert bad.returncode == 2 and "gains.k_H" in bad.stderr
    old = run("params")
    assert old.returncode == 0 and old.stdout == d.stdout
    assert "deprecated" in old.stderr and "holofc param defaults" in old.stderr


def test_no_text_names_a_verb_or_flag_that_does_not_exist():
    """Issue 13: files said "Generated by `holofc params --defaults`", a flag that never
    existed. Every `holofc VERB ...` quoted in the docs, the data and the code parses."""
    import re
    import shlex
    from pathlib import Path

    from holofc.cli import build_parser

    repo = Path(__file__).resolve().parents[1]
    texts = [*repo.glob("*.md"), *repo.glob("docs/*.md"), *repo.glob("deploy/*"),
             *repo.glob("holofc/**/*.py"), *repo.glob("holofc/data/*.toml")]
    verbs = set(build_parser()._subparsers._group_actions[0].choices)
    bad = []
    for path in texts:
        if not path.is_file():
            continue
        for m in re.finditer(r"`holofc ([a-z][a-z-]*)((?: --?[a-z][a-z-]*)*)[^`]*`",
                             path.read_text(errors="replace")):
            verb = m.group(1)
            if verb not in verbs:
                bad.append(f"{path.name}: `holofc {verb}`")
                continue
            flags = m.group(2).split()
            if flags:
                try:
                    sub = build_parser()._subparsers._group_actions[0].choices[verb]
                    known = {o for a in sub._actions for o in a.option_strings}
                    for fl in flags:
                        if fl not in known and shlex.split(fl)[0] not in known:
                            bad.append(f"{path.name}: `holofc {verb} {fl}`")
                except KeyError:
                    pass
    assert not bad, bad


def test_failed_checks_say_why():
    from holofc.ground.demo_report import failed_checks

    rep = {"checks": {"flew_and_landed": True, "tracking_truth": False, "clean_exit": False},
           "truth": {"position_error_m": {"mean": 0.062, "max": 0.1}},
           "exit_codes": {"daemon": 0, "emulator": None}}
    out = failed_checks(rep)
    assert [f["check"] for f in out] == ["tracking_truth", "clean_exit"]
    assert "62.0 mm" in out[0]["reason"] and "50 mm" in out[0]["reason"]
    assert '"emulator": null' in out[1]["reason"]
