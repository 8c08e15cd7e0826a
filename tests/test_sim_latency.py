"""Issue 4: the offline loop with the emulated path's latencies (SimConfig *_ticks).

The daemon on emulated boards had about twice the offline orientation error. The cause is
the spin path's latency: a SPIN_CMD is read by the emulator at its next 2 ms step and the
uC board writes the BL-Ctrl setpoints on its own 4 ms grid, which in the emulator coincides
with the IMU board's sample grid, so the command computed from a gyro sample reaches the
motors 4 ms after it (offline: in the same tick). With those two latencies the offline loop
reproduces the demo's error (e_R rms 0.017-0.018 rad over the eight in both).
"""

import numpy as np
import pytest

from holofc.sim.closed_loop import SimConfig, run_sim


def _rms_eR(res):
    e = np.column_stack([res.col("eR_x"), res.col("eR_y")])
    return float(np.sqrt((e ** 2).mean()))


def test_zero_latency_path_is_the_plain_loop():
    """The queued path with nothing delayed (BL-Ctrl written every tick) is the same loop."""
    a = run_sim(SimConfig(mode="realistic", duration_s=2.0))
    b = run_sim(SimConfig(mode="realistic", duration_s=2.0, bl_ctrl_period_ticks=1))
    np.testing.assert_array_equal(a.data, b.data)


def test_the_emulated_spin_path_latency_doubles_the_attitude_error():
    base = run_sim(SimConfig(mode="realistic", duration_s=10.0))
    # the emulator's path: read one step late, then wait for the BL-Ctrl grid (phase 0)
    emu = run_sim(SimConfig(mode="realistic", duration_s=10.0, command_latency_ticks=1,
                            bl_ctrl_period_ticks=2, bl_ctrl_phase_ticks=0))
    # the grid one tick later: the command is written as it arrives
    best = run_sim(SimConfig(mode="realistic", duration_s=10.0, command_latency_ticks=1,
                             bl_ctrl_period_ticks=2, bl_ctrl_phase_ticks=1))
    r0, r1, r2 = _rms_eR(base), _rms_eR(emu), _rms_eR(best)
    assert base.summary["stable"] and emu.summary["stable"] and best.summary["stable"]
    assert r1 > 2.0 * r0          # measured 0.0088 -> 0.0204 rad
    assert r0 < r2 < 0.8 * r1     # 0.0137
    assert emu.summary["latency_ticks"]["command"] == 1


@pytest.mark.parametrize("kw, msg", [
    ({"imu_latency_ticks": -1}, "imu_latency_ticks"),
    ({"command_latency_ticks": 1.5}, "command_latency_ticks"),
    ({"bl_ctrl_period_ticks": 2, "bl_ctrl_phase_ticks": 2}, "bl_ctrl_phase_ticks"),
    ({"bl_ctrl_phase_ticks": 1}, "bl_ctrl_phase_ticks"),
])
def test_latency_options_are_checked(kw, msg):
    with pytest.raises(ValueError, match=msg):
        SimConfig(mode="realistic", **kw)
