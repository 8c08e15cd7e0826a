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
    logic = fly(FlightConfig("hover", 2.0, "logic"))
    for s in (fw, logic):
        assert s["stable"]
        _links_clean(s)
        assert s["imu_data_frames"] >= 497  # 250 Hz for 2 s
    print(f"hover 2 s: firmware {fw['position_error_m']}, {fw['orientation_error_rad']}, "
          f"{fw['simavr']}, x{fw['realtime_factor']} of real time; emulated boards "
          f"{logic['position_error_m']}, {logic['orientation_error_rad']}")
    assert fw["position_error_m"]["max"] < 0.005
    assert max(fw["orientation_error_rad"].values()) < 0.05
    # the firmware's timing (ADC boxcar, bytes on the wire, I2C writes) costs a little
    assert fw["position_error_m"]["mean"] <= 1.5 * logic["position_error_m"]["mean"]
    sim = fw["simavr"]
    assert sim["uc_loop_max_ms"] < 30.0 and sim["imu_loop_max_ms"] < 30.0
    # 250 writes a second and motor, 2 s plus the pre-flight
    assert 4 * 250 * 2 <= sim["blctrl_writes"] <= 4 * 250 * 2.1


@pytest.mark.firmware
@pytest.mark.slow
@needs_firmware
def test_eight_shape_on_the_firmware_within_1_5x_of_the_emulated_boards():
    fw = fly(FlightConfig("eight", None, "firmware"))
    logic = fly(FlightConfig("eight", None, "logic"))
    for s in (fw, logic):
        assert s["stable"]
        _links_clean(s)
    print({"firmware": fw, "logic": logic})
    assert fw["position_error_m"]["mean"] <= 1.5 * logic["position_error_m"]["mean"]
    assert max(fw["orientation_error_rad"].values()) <= \
        1.5 * max(logic["orientation_error_rad"].values())
