"""The tick's cost counters (holofc._probe, holofc.tickcount): what they count is right.

Counts are printed by `holofc bench`, never a pass/fail on wall time or a figure; here
only that the counters count what they say: a known number of allocations, the recorded
flight replayed gives the same uC bytes, callgrind's count of a known loop.
"""

import pickle

import pytest

from holofc import tickcount
from holofc.core.pipeline import FlightCore

probe = pytest.importorskip("holofc._probe")


def test_counted_call_passes_through():
    assert probe.counted_call(divmod, 7, 3) == (2, 1)
    assert probe.counted_call(sorted, [3, 1, 2], reverse=True) == [3, 2, 1]
    with pytest.raises(ZeroDivisionError):
        probe.counted_call(divmod, 1, 0)
    assert probe.on_valgrind() == 0


def test_allocation_counter_counts_objects_made():
    probe.alloc_install()
    keep = []
    # each [i]: a list object, its item array and the int i (above the small ints)
    probe.alloc_counting(True)
    n0 = probe.alloc_count()
    for i in range(1000, 2000):
        keep.append([i])
    n1 = probe.alloc_count()
    probe.alloc_counting(False)
    assert 2000 <= n1 - n0 <= 3500
    n2 = probe.alloc_count()
    keep.append([0] * 10)       # not counting now
    assert probe.alloc_count() == n2


def test_recorded_flight_replays_bit_for_bit(tmp_path):
    """The instruction count flies the core alone on the recorded inputs: that replay
    must send the uC board what the lockstep flight sent, tick by tick."""
    p = tmp_path / "flight.pickle"
    info = tickcount.record_flight(p, duration_s=2.0)
    assert info["outcome"] == "completed"
    rec = pickle.loads(p.read_bytes())
    assert sum(rec["flying"]) > 5000
    core = FlightCore.restore(rec["snapshot"])
    for (t_ns, tick, missed, b), sent in zip(rec["ticks"], rec["uc_tx"], strict=True):
        assert core.step(t_ns, tick, missed, pickle.loads(b)).uc_tx == sent


@pytest.mark.slow
def test_memory_counts_of_a_flight():
    r = tickcount.count_memory(duration_s=2.0)
    assert r["outcome"] == "completed"
    assert r["flying_ticks"] > 5000
    a = r["alloc_blocks_per_tick"]
    assert a["n"] == r["flying_ticks"] and a["p50"] <= a["p99"] <= a["max"]
    assert r["gc_collections_flying"] <= r["gc_collections_all"]


@pytest.mark.slow
@pytest.mark.skipif(not tickcount.have_valgrind(), reason="needs valgrind")
def test_instruction_count_of_a_flight():
    r = tickcount.count_instructions(duration_s=2.0, sample=50)
    assert r["outcome"] == "completed" and r["uc_tx_mismatched_ticks"] == 0
    f = r["flying"]
    assert f["n"] == 50 and 1e3 < f["p50"] <= f["p99"] <= f["max"]
    assert r["total_flying"] == pytest.approx(f["mean"] * r["flying_ticks"])


def test_retained_memory_sees_a_leak_in_the_core(monkeypatch):
    """count_retained: the blocks holofc's flight-side code keeps while FLYING. A core
    that keeps what a holofc function allocated each tick is seen; the real one keeps
    nothing (the figure `holofc bench` prints as tick_memory.retained)."""
    from holofc.daemon import logrow
    from holofc.daemon.telemetry import FlightStats

    r = tickcount.count_retained(duration_s=0.5, skip_ticks=200)
    assert r["outcome"] == "completed" and r["flying_ticks_between"] >= 1000
    assert abs(r["blocks_per_tick"]) < 0.05, r
    kept = []
    add = FlightStats.add

    def leaky_add(self, t_s, e_P, e_R):
        kept.append(logrow.code_tables())   # dicts made in holofc/daemon/logrow.py
        add(self, t_s, e_P, e_R)

    monkeypatch.setattr(FlightStats, "add", leaky_add)
    r = tickcount.count_retained(duration_s=0.5, skip_ticks=200)
    assert r["blocks"] > 1000 and r["blocks_per_tick"] > 0.1, r
    assert any("logrow.py" in where for where, _ in r["largest"]), r


@pytest.mark.parametrize("argv,says", [
    (["--sections", "abc"], "'abc' is not a number of seconds"),
    (["--sections", "-1"], "must be a positive number of seconds"),
    (["--sections", "3", "nope.step"], "FlightCore has no 'nope'"),
    (["2", "step"], "NAMES only with --sections"),
    (["--sim", "ideal", "0.5"], "more than 0.5 s"),
    (["--sim", "ideal", "2", "holofc.sim.plant.plant:Plant.nope"], "Plant has no method 'nope'"),
    (["--sim", "ideal", "2", "holofc.sim.plant.plant.Plant.step"], "must be module:Class.method"),
    (["--sim", "ideal", "--sections"], "one at a time"),
    (["--sim", "sideways"], "invalid choice: 'sideways'"),
])
def test_command_line_refuses_bad_arguments_clearly(argv, says, capsys):
    with pytest.raises(SystemExit) as e:
        tickcount._main(argv)
    assert e.value.code == 2
    assert says in capsys.readouterr().err


needs_sim_count = pytest.mark.skipif(
    not tickcount.have_valgrind() or not tickcount.sim_countable(),
    reason="needs valgrind, and scipy under valgrind (not on i386: tickcount.sim_countable)")


def test_simulator_count_splits_steady_state_and_set_up(monkeypatch):
    """count_sim's split of two runs into the steady state (what a longer run adds per
    simulated second) and the set-up both share, on counts of a known line: set-up
    3.1e8 and 7.2e7 per simulated second in the whole run, 1.5e7 and 2.0e6 in a section.
    (The callgrind runs themselves take ~2 min: the slow test below.)"""
    def fake(mode, duration_s, *, native=True, section="", precompile=True):
        assert mode == "ideal" and not precompile
        a, b = (1.5e7, 2.0e6) if section else (3.1e8, 7.2e7)
        return {"instructions": a + b * duration_s, "sim_s": duration_s}

    monkeypatch.setattr(tickcount, "count_sim_instructions", fake)
    monkeypatch.setattr(tickcount, "_precompile", lambda: None)
    sec = "holofc.sim.plant.plant:Plant.step"
    r = tickcount.count_sim("ideal", (0.1, 0.3), sections=[sec], workers=1)
    assert r["per_sim_second"] == pytest.approx(7.2e7)
    assert r["per_step"] == pytest.approx(7.2e7 / 500)      # 2 ms steps
    assert r["setup"] == pytest.approx(3.1e8)
    s = r["sections"][sec]
    assert s["per_sim_second"] == pytest.approx(2.0e6) and s["setup"] == pytest.approx(1.5e7)
    with pytest.raises(ValueError, match="need 0 < short < long"):
        tickcount.count_sim("ideal", (0.3, 0.1))


@pytest.mark.slow
@needs_sim_count
def test_simulator_count_of_a_run_and_a_section():
    """The real count: two callgrind runs of the ideal eight and two of one section."""
    sec = "holofc.sim.plant.plant:Plant.step"
    r = tickcount.count_sim("ideal", (0.1, 0.3), sections=[sec])
    assert r["instructions"][0] < r["instructions"][1]
    assert 1e4 < r["per_step"] < 1e6 and r["setup"] > 0, r
    total, part = r["per_step"], r["sections"][sec]["per_step"]
    assert 1e3 < part < total, r


def test_sim_profile_reads_callgrind_annotate():
    """tools/sim_profile.py's reading of callgrind_annotate's listing (the callgrind runs
    themselves take a minute: run by hand, docs/operations.md)."""
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "tools" / "sim_profile.py"
    spec = importlib.util.spec_from_file_location("sim_profile", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    so = "[/work/main/holofc/_native.cpython-311-x86_64-linux-gnu.so]"
    build = "/tmp/python-build.20260509073455.222/Python-3.11.7"
    txt = "\n".join([
        "Ir                    file:function",
        "216,619,472 (100.0%)  PROGRAM TOTALS",
        f" 13,804,649 ( 6.37%)  /work/main/holofc/_native.c:Stack_step {so}",
        f" 13,800,645 ( 6.37%)  holofc/_native.c:Stack_step {so}",
        f" 15,997,572 ( 7.39%)  {build}/Objects/object.c:PyObject_GetAttr [/lib/libpython.so]",
        f"     1,234 ( 0.00%)  {build}/./Include/internal/pycore_call.h:PyObject_Vectorcall [x]",
        "     10,258 ( 3.55%)  => holofc/_native.c:law_inputs_core (1,102x)",
        "  some annotated source line, no figure",
    ])
    assert mod.parse_annotate(txt) == {
        "PROGRAM TOTALS": 216_619_472,
        "holofc/_native.c:Stack_step": 13_804_649,       # one name, the larger figure
        "Objects/object.c:PyObject_GetAttr": 15_997_572}
    with pytest.raises(SystemExit):
        mod.main(["--short", "2", "--long", "1"])       # refused before any run
