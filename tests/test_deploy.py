"""deploy/: the systemd unit (systemd-analyze), install.sh (--dry-run, --root), udev rule syntax."""

import os
import re
import shutil
import stat
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
DEPLOY = REPO / "deploy"
UNIT = DEPLOY / "holofc.service"
INSTALL = DEPLOY / "install.sh"


def _unit_entries(text):
    """{(section, key): [values]}; systemd allows a key more than once."""
    entries, section = {}, None
    for line in text.splitlines():
        line = line.strip()
        if not line or line.startswith(("#", ";")):
            continue
        if line.startswith("["):
            section = line.strip("[]")
            continue
        key, _, value = line.partition("=")
        entries.setdefault((section, key.strip()), []).append(value.strip())
    return entries


def test_unit_has_the_required_settings():
    e = _unit_entries(UNIT.read_text())
    s = "Service"
    assert e[(s, "Type")] == ["notify"]
    assert e[(s, "ExecStart")][0].endswith("holofc run --config /etc/holofc/holofc.toml")
    assert e[(s, "WatchdogSec")] == ["1s"]
    assert e[(s, "Restart")] == ["on-failure"]
    assert e[(s, "LimitMEMLOCK")] == ["infinity"]
    assert int(e[(s, "LimitRTPRIO")][0]) >= 50  # the daemon's default FIFO priority
    assert set(e[(s, "AmbientCapabilities")][0].split()) == {"CAP_SYS_NICE", "CAP_IPC_LOCK"}
    for key, value in [("ProtectSystem", "strict"), ("ProtectHome", "yes"),
                       ("PrivateTmp", "yes"), ("NoNewPrivileges", "yes"),
                       ("SupplementaryGroups", "dialout"), ("DevicePolicy", "closed"),
                       ("LogsDirectory", "holofc"), ("StateDirectory", "holofc")]:
        assert e[(s, key)] == [value], key
    assert {"char-ttyS rw", "char-ttyUSB rw", "char-ttyACM rw"} <= set(e[(s, "DeviceAllow")])
    assert "/var/log/holofc" in e[(s, "ReadWritePaths")][0].split()


def _unit_with_fake_binary(tmp_path, extra=""):
    """A copy of the unit whose ExecStart names an executable that exists here."""
    fake = tmp_path / "holofc"
    fake.write_text("#!/bin/sh\nexit 0\n")
    fake.chmod(0o755)
    text = UNIT.read_text().replace("/opt/holofc/venv/bin/holofc", str(fake))
    assert str(fake) in text
    if extra:
        text = text.replace("[Service]\n", "[Service]\n" + extra + "\n", 1)
    unit = tmp_path / "holofc.service"
    unit.write_text(text)
    return unit


def _verify(unit):
    proc = subprocess.run(["systemd-analyze", "verify", "--man=no", str(unit)],
                          capture_output=True, text=True, timeout=60)
    complaints = [ln for ln in (proc.stdout + proc.stderr).splitlines() if unit.name in ln]
    return proc.returncode, complaints


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="no systemd-analyze")
def test_systemd_analyze_verify_accepts_the_unit(tmp_path):
    rc, complaints = _verify(_unit_with_fake_binary(tmp_path))
    assert rc == 0 and complaints == []
    # The check bites: an unknown key or a bad value in the same unit is reported.
    bad_dir = tmp_path / "bad"
    bad_dir.mkdir()
    rc, complaints = _verify(_unit_with_fake_binary(bad_dir, "WatchdogSecs=1s"))
    assert any("WatchdogSecs" in c for c in complaints)


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="no systemd-analyze")
def test_systemd_analyze_security_exposure_is_low(tmp_path):
    unit = _unit_with_fake_binary(tmp_path)
    proc = subprocess.run(["systemd-analyze", "security", "--offline=yes", str(unit)],
                          capture_output=True, text=True, timeout=60)
    m = re.search(r"Overall exposure level for \S+: ([0-9.]+)", proc.stdout + proc.stderr)
    if proc.returncode != 0 and m is None:
        pytest.skip(f"systemd-analyze security --offline unsupported: {proc.stderr.strip()}")
    assert m is not None and float(m.group(1)) <= 3.0


def _install(*args, cwd=None):
    return subprocess.run(["bash", str(INSTALL), *args], capture_output=True, text=True,
                          timeout=60, cwd=cwd)


def test_install_script_parses_and_dry_run_changes_nothing(tmp_path):
    assert subprocess.run(["bash", "-n", str(INSTALL)]).returncode == 0
    assert os.access(INSTALL, os.X_OK)
    before = {p: p.exists() for p in [Path("/etc/systemd/system/holofc.service"),
                                      Path("/etc/holofc"), Path("/opt/holofc")]}
    proc = _install("--dry-run")
    assert proc.returncode == 0, proc.stderr
    out = proc.stdout
    for expected in ["/etc/systemd/system/holofc.service",
                     "/etc/udev/rules.d/99-holofc-serial.rules",
                     "/etc/holofc/holofc.toml", "/etc/holofc/zenoh-onboard.json5",
                     "venv", "pip install"]:
        assert expected in out, expected
    assert "run: " not in out.replace("would run: ", "")  # nothing was executed
    assert {p: p.exists() for p in before} == before
    assert _install("--bogus").returncode == 2


def test_install_into_a_root_is_idempotent_and_keeps_edited_config(tmp_path):
    root = tmp_path / "root"
    first = _install("--root", str(root))
    assert first.returncode == 0, first.stderr
    unit = root / "etc/systemd/system/holofc.service"
    assert unit.read_text() == UNIT.read_text()
    assert stat.S_IMODE(unit.stat().st_mode) == 0o644
    assert (root / "etc/udev/rules.d/99-holofc-serial.rules").exists()
    conf = root / "etc/holofc/holofc.toml"
    assert stat.S_IMODE(conf.stat().st_mode) == 0o640
    assert (root / "etc/holofc/zenoh-onboard.json5").exists()
    assert (root / "etc/holofc/params.toml").read_text() == \
        (REPO / "holofc/data/default.toml").read_text()
    assert stat.S_IMODE((root / "etc/holofc").stat().st_mode) == 0o750
    assert "skip (--root): python3 -m venv" in first.stdout

    conf.write_text(conf.read_text() + "\n# edited on the vehicle\n")
    second = _install("--root", str(root))
    assert second.returncode == 0, second.stderr
    assert "run: install" not in second.stdout  # nothing copied again
    assert "unchanged: /etc/systemd/system/holofc.service" in second.stdout
    assert "keep: /etc/holofc/holofc.toml" in second.stdout
    assert conf.read_text().endswith("# edited on the vehicle\n")


_UDEV_KEYS = {"ACTION", "SUBSYSTEM", "SUBSYSTEMS", "DRIVER", "DRIVERS", "KERNEL", "ATTR",
              "ATTRS", "SYMLINK", "GROUP", "MODE", "OWNER", "ENV", "TAG", "RUN"}
_UDEV_TOKEN = re.compile(r'^(?P<key>[A-Z]+)(\{(?P<attr>[A-Za-z0-9_]+)\})?'
                         r'(?P<op>==|!=|\+=|-=|:=|=)"(?P<value>[^"]*)"$')


def test_udev_rule_syntax_and_latency_timer():
    rules = []
    for line in (DEPLOY / "99-holofc-serial.rules").read_text().splitlines():
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        tokens = [t.strip() for t in line.split(",")]
        parsed = []
        for t in tokens:
            m = _UDEV_TOKEN.match(t)
            assert m, f"bad udev token {t!r}"
            assert m["key"] in _UDEV_KEYS, m["key"]
            # Matching keys compare (==, !=); assignments assign.
            if m["key"] in {"ACTION", "SUBSYSTEM", "DRIVER", "ATTRS", "KERNEL"}:
                assert m["op"] in ("==", "!="), t
            parsed.append((m["key"], m["attr"], m["op"], m["value"]))
        rules.append(parsed)
    latency = [r for r in rules if ("ATTR", "latency_timer", "=", "1") in r]
    assert len(latency) == 1
    assert ("DRIVER", None, "==", "ftdi_sio") in latency[0]
    links = {v for r in rules for k, _, op, v in r if k == "SYMLINK"}
    assert links == {"holofc-imu", "holofc-uc"}


def test_install_prefix_is_honoured_in_the_unit(tmp_path):
    """--prefix: the venv and the docs go there, and the unit's ExecStart and
    Documentation say so (issue 13: they said /opt/holofc whatever the prefix)."""
    root = tmp_path / "root"
    proc = _install("--root", str(root), "--prefix", "/srv/hfc/")
    assert proc.returncode == 0, proc.stderr
    unit = (root / "etc/systemd/system/holofc.service").read_text()
    assert "ExecStart=/srv/hfc/venv/bin/holofc run --config /etc/holofc/holofc.toml" in unit
    assert "Documentation=file:///srv/hfc/deploy/README.md" in unit
    assert "/opt/holofc" not in unit
    assert (root / "srv/hfc/deploy/README.md").exists()
    assert "/srv/hfc/venv" in proc.stdout
    # the same unit text as the repository's otherwise
    assert unit == UNIT.read_text().replace("/opt/holofc/", "/srv/hfc/")
    assert _install("--root", str(root), "--prefix", "relative/dir").returncode == 2
