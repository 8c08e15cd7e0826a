"""The whole daemon's count (holofc.daemoncount) and its parts: that they count what they
say. The figures themselves are `holofc bench`'s to print, never a pass/fail here."""

import textwrap

import pytest

from holofc import daemoncount, tickcount

probe = pytest.importorskip("holofc._probe")


def test_section_calls_through_and_binds_as_a_method():
    class A:
        def f(self, x, *, k=0):
            return (self, x, k)
        g = probe.Section(5, f)

    a = A()
    n0 = probe.section_counts()[5]
    assert a.g(3, k=4) == (a, 3, 4)
    assert A.g(a, 1) == (a, 1, 0)
    assert probe.section_counts()[5] == n0 + 2
    assert probe.Section(6, divmod)(7, 3) == (2, 1)
    with pytest.raises(ZeroDivisionError):
        probe.Section(7, divmod)(1, 0)
    with pytest.raises(ValueError):
        probe.Section(probe.N_SECTIONS, len)
    with pytest.raises(TypeError):
        probe.Section(1, 3)


def test_virtual_clock_counts_its_reads(tmp_path):
    from holofc.io.vclock import VirtualClock

    drv = VirtualClock(tmp_path / "clock", create=True)
    dmn = VirtualClock(tmp_path / "clock")
    drv.set(123_456)
    assert dmn() == 123_456 and dmn.read() == 123_456
    assert drv.reads == 2
    drv.set(2)
    assert dmn() == 2 and drv.reads == 3
    dmn.close()
    drv.close()


def test_parse_dump_sums_a_sections_cost_lines(tmp_path):
    """Inclusive cost of section_<i>: its self cost and its calls' (name compression:
    a name given once, by cfn= or fn=)."""
    p = tmp_path / "cg.1.1"
    p.write_text(textwrap.dedent("""\
        # callgrind format
        events: Ir
        fn=(1) main
        10 5
        cfn=(2) section_3
        calls=1 20
        * 1000
        fn=(2)
        20 7
        cfn=(3) work
        calls=2 30
        * 900
        fn=(3)
        30 900
        fn=(4) section_4
        40 11
        fn=(2)
        21 3
        totals: 1923
        """))
    total, incl = daemoncount.parse_dump(p)
    assert total == 1923
    assert incl == {"section_3": 910, "section_4": 11}


def test_every_section_names_a_part_of_the_tree():
    """A renamed method must not silently drop out of the table (install_sections
    skips what is missing, for older trees; this tree has all of them)."""
    import importlib

    for _, name, target, _ in daemoncount.SECTIONS:
        mod, _, attr = target.partition(":")
        cls, _, meth = attr.partition(".")
        assert meth in getattr(importlib.import_module(mod), cls).__dict__, name


def test_the_daemon_flies_the_bench_flight_on_the_virtual_clock():
    """The bench's flight without valgrind: `holofc run --lockstep` on ptys and Zenoh,
    the world and the ground in this process: it takes off and flies the eight."""
    r = daemoncount.count_daemon(0.2, valgrind=None, runs=0)
    assert r["state_at_end"] == "FLYING" and r["phase_at_end"] == "eight", r
    assert r["ticks_flown"] > 2000 and r["telemetry_states"] > 100


@pytest.mark.skipif(not tickcount.have_valgrind(), reason="needs valgrind")
def test_the_whole_daemon_is_counted_under_callgrind():
    r = daemoncount.count_daemon(0.1, runs=2, run_len=5, warmup_s=0.2)
    dt = r["daemon_tick_instructions"]
    s = r["sections"]
    assert dt["sampled"] == 10 and 1e4 < dt["p50"] <= dt["p99"] <= dt["max"], r
    # the parts nest as the code does
    assert s["core"]["per_tick"] < s["tick"]["per_tick"] < s["timer"]["per_tick"] \
        < s["loop"]["per_tick"] <= r["total"] / r["window_ticks"]
    assert s["core"]["per_tick"] > 1e4 and s["log"]["per_tick"] > 0
    assert dt["mean"] == pytest.approx(
        (r["total"] - sum(s[h]["per_tick"] for h in daemoncount.HARNESS) * 50) / 50)
