"""Closed loop on the firmware: the FlightStack flies the plant through both AVR ELFs in
simavr (holofc.sim.fw_flight), beside the same flight on the emulated boards."""

from __future__ import annotations

import pytest

from holofc.protocol.messages import UcState
from holofc.sim.fw_boards import firmware_missing
from holofc.sim.fw_flight import FlightConfig, fly

_missing = firmware_missing()
needs_firmware = pytest.mark.skipif(bool(_missing), reason="firmware in the loop needs: "
                                    + ", ".join(_missing))


def _links_clean(s: dict) -> None:
    for link in ("host_imu_link", "host_uc_link"):
        c = s[link]
        assert c["crc_errors"] == c["lost"] == c["duplicates"] == c["garbage_bytes"] == 0, link
    uc, imu = s["uc_status"], s["imu_status"]
    assert uc["state"] == UcState.ARMED and s["uc_not_armed_ticks"] == 0
    assert uc["timeouts"] == uc["rx_crc_errors"] == uc["i2c_errors"] == 0
    assert imu["i2c_errors"] == imu["adc_overruns"] == 0


@pytest.mark.firmware
@needs_firmware
def test_hover_flown_on_the_firmware_in_the_loop():
    fw = fly(FlightConfig("hover", 2.0, "firmware"))
    assert fw["stable"]
    _links_clean(fw)
    assert fw["imu_data_frames"] >= 497  # 250 Hz for 2 s
    print(f"hover 2 s on the firmware: {fw['position_error_m']}, {fw['orientation_error_rad']},"
          f" {fw['simavr']}, x{fw['realtime_factor']} of real time")
    assert fw["position_error_m"]["max"] < 0.005
    assert max(fw["orientation_error_rad"].values()) < 0.05
    sim = fw["simavr"]
    assert sim["uc_loop_max_ms"] < 5.0 and sim["imu_loop_max_ms"] < 5.0  # watchdog: 30 ms
    # 250 writes a second and motor, 2 s plus the pre-flight
    assert 4 * 250 * 2 <= sim["blctrl_writes"] <= 4 * 250 * 2.1


@pytest.mark.firmware
@pytest.mark.slow
@needs_firmware
def test_eight_shape_on_the_firmware_beside_the_emulated_boards():
    """The firmware's IMU path takes 3.1 ms that the emulated boards' does not (its 4 ms
    ADC mean and 0.84 ms on the wire: tests/test_firmware_sim.py::test_imu_path_delay):
    the eight tracks within 1.5x of them given one tick of that delay, and no better than
    them without it."""
    fw = fly(FlightConfig("eight", None, "firmware"))
    logic = fly(FlightConfig("eight", None, "logic"))
    delayed = fly(FlightConfig("eight", None, "logic", imu_delay_ticks=1))
    for s in (fw, logic, delayed):
        assert s["stable"]
        _links_clean(s)
        print(s["boards"], s["imu_delay_ticks"], s["position_error_m"],
              s["orientation_error_rad"], s.get("simavr"), s["realtime_factor"])
    for key in ("position_error_m", "orientation_error_rad"):
        worst = max(fw[key].values())
        assert worst <= 1.5 * max(delayed[key].values())
        assert worst >= max(logic[key].values())
