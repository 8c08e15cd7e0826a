"""Daemon configuration: defaults, the deployed file, refusals naming the key and the bound."""

import subprocess
import sys
from pathlib import Path

import pytest

from holofc.daemon.config import (
    DaemonConfig,
    check_against_params,
    config_from_dict,
    config_to_toml,
    load_config,
)
from holofc.params import ParamError, Params, RateParams

REPO = Path(__file__).resolve().parents[1]


def test_defaults_and_the_deployed_file_are_valid():
    d = DaemonConfig()
    assert d.serial_imu.baudrate == d.serial_uc.baudrate == 250000
    assert d.failsafe.mocap_stale_s == 0.1 and d.failsafe.imu_stale_s == 0.05
    cfg = load_config(REPO / "deploy" / "holofc.toml")
    assert cfg.serial_imu.baudrate == cfg.serial_uc.baudrate == 250000  # docs/protocol.md
    assert cfg.serial_imu.path == "/dev/holofc-imu" and cfg.serial_uc.path == "/dev/holofc-uc"
    assert cfg.zenoh.config == "/etc/holofc/zenoh-onboard.json5"
    check_against_params(cfg, Params())


def test_round_trip_through_toml(tmp_path):
    cfg = config_from_dict({"daemon": {"vehicle": "v2"}, "zenoh": {"listen": ["tcp/1.2.3.4:1"]},
                            "rt": {"cpus": [1]}, "serial": {"imu": {"path": "/tmp/x"}}})
    f = tmp_path / "c.toml"
    f.write_text(config_to_toml(cfg))
    back = load_config(f)
    assert back.replace(source="") == cfg.replace(source="")


@pytest.mark.parametrize("table, match", [
    ({"daemon": {"rate_hz": 5000.0}}, r"daemon\.rate_hz = 5000\.0 Hz is above its maximum 2000"),
    ({"daemon": {"rate_hz": "fast"}}, r"daemon\.rate_hz: expected a number"),
    ({"daemon": {"bogus": 1}}, r"daemon\.bogus: unknown key"),
    ({"deamon": {}}, r"unknown section \[deamon\]"),
    ({"serial": {"imu": {"baudrate": 500000}}},
     r"serial\.imu\.baudrate = 500000 baud is above its maximum 250000"),
    ({"serial": {"gps": {}}}, r"unknown section \[serial\.gps\]"),
    ({"serial": {"uc": {"path": 3}}}, r"serial\.uc\.path: expected a string"),
    ({"failsafe": {"mocap_stale_s": 0.0}},
     r"failsafe\.mocap_stale_s = 0\.0 s is below its minimum 0\.02 s"),
    ({"failsafe": {"overrun_ticks": 2.5}}, r"failsafe\.overrun_ticks: expected an integer"),
    ({"rt": {"fifo_priority": True}}, r"rt\.fifo_priority: expected an integer"),
    ({"rt": {"fifo_priority": 30, "zenoh_fifo_priority": 40}},
     r"rt\.zenoh_fifo_priority = 40 must be below rt\.fifo_priority = 30"),
    ({"rt": {"cpus": [1, "x"]}}, r"rt\.cpus: expected a list of integers"),
    ({"rt": {"cpu_dma_latency_us": -2}},
     r"rt\.cpu_dma_latency_us = -2 us is below its minimum -1"),
    ({"zenoh": {"listen": "tcp/127.0.0.1:7447"}}, r"zenoh\.listen: expected a list"),
    ({"zenoh": {"mode": "mesh"}}, r"zenoh\.mode: must be one of peer, client, router"),
    ({"log": {"enabled": "yes"}}, r"log\.enabled: expected true/false"),
    ({"daemon": {"vehicle": "a/b"}}, r"daemon\.vehicle"),
    ({"mission": {"height_m": 50.0}}, r"mission\.height_m = 50\.0 m is above its maximum 5\.0"),
])
def test_refusals_name_the_key_and_the_bound(table, match):
    with pytest.raises(ParamError, match=match):
        config_from_dict(table)


def test_relations_with_the_parameters():
    cfg = config_from_dict({"daemon": {"rate_hz": 400.0}})
    with pytest.raises(ParamError, match=r"daemon\.rate_hz = 400\.0 Hz must equal "
                                         r"rates\.control_hz = 500\.0"):
        check_against_params(cfg, Params())
    p = Params(rates=RateParams(control_hz=400.0, spin_link_hz=250.0))
    check_against_params(cfg, p)


def _run(*args, timeout=60):
    return subprocess.run([sys.executable, "-m", "holofc.cli", "run", *args],
                          capture_output=True, text=True, timeout=timeout)


def test_cli_refuses_bad_config_with_a_message_and_exit_2(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('[serial.imu]\nbaudrate = 500000\n')
    proc = _run("--config", str(bad))
    assert proc.returncode == 2
    assert "serial.imu.baudrate = 500000 baud is above its maximum 250000" in proc.stderr
    bad.write_text("[daemon\n")
    proc = _run("--config", str(bad))
    assert proc.returncode == 2 and "not valid TOML" in proc.stderr
    proc = _run("--config", str(tmp_path / "missing.toml"))
    assert proc.returncode == 2 and "cannot read" in proc.stderr
    good = tmp_path / "good.toml"
    good.write_text('[daemon]\nvehicle = "t1"\n')
    params = tmp_path / "p.toml"
    params.write_text("[gains]\nK_p1 = [1.0, 1.0, 1.0]\n")  # k1 k2 = 300 < k3 = 1000
    proc = _run("--config", str(good), "--params", str(params))
    assert proc.returncode == 2 and "not Hurwitz" in proc.stderr
    proc = _run("--config", str(good), "--check")
    assert proc.returncode == 0 and 'vehicle = "t1"' in proc.stdout


def test_the_uc_timeout_cannot_outlast_the_boards_own():
    with pytest.raises(ParamError, match="uc_board_timeout_s"):
        config_from_dict({"failsafe": {"uc_timeout_s": 0.3}})
    c = config_from_dict({"failsafe": {"uc_timeout_s": 0.3, "uc_board_timeout_s": 0.3}})
    assert c.failsafe.uc_timeout_s == 0.3
