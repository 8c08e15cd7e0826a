"""Latency between the boards and the flight core in the offline loop (SimConfig *_ticks).

The daemon on emulated boards had about twice the offline orientation error; the cause
was latency on the spin path (issue 4). The realistic loop runs the flight core in
lockstep with the emulated boards (holofc.sim.lockstep), where the paths' latencies are
a Transport: with none the core reads the sensors and its commands act in the same 2 ms
step (the paper's loop); one tick on the command path is about what the emulator's ptys
add. The attitude error grows with it.
"""

import numpy as np
import pytest

from holofc.sim.plant.closed_loop import SimConfig, run_sim


def _rms_eR(res):
    e = np.column_stack([res.col("eR_x"), res.col("eR_y")])
    return float(np.sqrt((e ** 2).mean()))


def test_the_same_run_twice_is_the_same_run():
    a = run_sim(SimConfig(mode="realistic", duration_s=2.0, seed=4))
    b = run_sim(SimConfig(mode="realistic", duration_s=2.0, seed=4))
    np.testing.assert_array_equal(a.data, b.data)


@pytest.mark.parametrize("seed", [0, 1])
def test_command_latency_degrades_the_attitude(seed):
    base = run_sim(SimConfig(mode="realistic", duration_s=10.0, seed=seed))
    late = run_sim(SimConfig(mode="realistic", duration_s=10.0, seed=seed,
                             command_latency_ticks=1))
    r0, r1 = _rms_eR(base), _rms_eR(late)
    assert base.summary["stable"] and late.summary["stable"]
    assert r1 > 1.15 * r0          # measured: 0.0065 -> 0.0083, 0.0079 -> 0.0114 rad
    assert late.summary["latency_ticks"]["command"] == 1
    assert base.summary["supervisor"]["failsafe_events"] == 0


@pytest.mark.parametrize("kw, msg", [
    ({"imu_latency_ticks": -1}, "imu_latency_ticks"),
    ({"command_latency_ticks": 1.5}, "command_latency_ticks"),
    ({"quantization": False}, "quantization"),
])
def test_latency_options_are_checked(kw, msg):
    with pytest.raises(ValueError, match=msg):
        SimConfig(mode="realistic", **kw)
