"""The lockstep scheduler's parts, each alone: the core's timer on the virtual clock, the
paths between the world and the core, the ground's requests (holofc.sim.lockstep).

The expected values are worked out by hand from the definitions in the docstrings (a
deadline every period from the phase; a stall's late tick numbered by the deadlines
passed; a path's latency base + jitter + 40 us a byte, FIFO), not read off the code.
"""

from __future__ import annotations

from types import SimpleNamespace

from holofc.sim.lockstep import (
    CoreFaults,
    GroundRequests,
    LinkPath,
    Links,
    MocapFaults,
    Transport,
    VirtualClock,
)
from holofc.sim.lockstep.judge import first_stop_cause
from holofc.sim.lockstep.transport import join_reads

MS = 1_000_000


class _Draws:
    """An rng whose integers() hands out the given jitters (ns), in order."""

    def __init__(self, values):
        self.values = list(values)

    def integers(self, lo, hi, n):
        out, self.values = self.values[:n], self.values[n:]
        assert all(lo <= v < hi for v in out)
        return SimpleNamespace(tolist=lambda: out)


def _run_clock(clock: VirtualClock, t_w: int) -> list:
    out = []
    while (d := clock.due(t_w)) is not None:
        out.append(d)
        clock.ticked(d[0], d[1])
    return out


# -- the virtual clock --------------------------------------------------------------------------
def test_clock_ticks_at_its_deadlines_from_the_phase():
    c = VirtualClock(2 * MS, 500_000)
    # deadlines 0.5, 2.5, 4.5 ms: by t = 5 ms three ticks, none missed, none late
    assert _run_clock(c, 5 * MS) == [(500_000, 0, 0, False), (2_500_000, 1, 0, False),
                                     (4_500_000, 2, 0, False)]
    assert c.due(6 * MS) is None and c.next_tick_ns() == 6_500_000
    assert c.period_error_ns(6_600_000) == 100_000    # 2.1 ms after the last: 0.1 ms off


def test_a_stall_holds_the_deadlines_and_one_late_tick_ends_it():
    c = VirtualClock(2 * MS, 500_000, [(3 * MS, 9 * MS)])
    assert _run_clock(c, 3 * MS) == [(500_000, 0, 0, False), (2_500_000, 1, 0, False)]
    # deadlines 4.5, 6.5, 8.5 ms fall in the stall: nothing runs before its end ...
    assert _run_clock(c, 8_900_000) == []
    assert c.next_tick_ns() == 9 * MS
    # ... then one tick at 9 ms, numbered floor((9 - 0.5) / 2) = 4: deadlines 2, 3 missed
    assert _run_clock(c, 9 * MS) == [(9 * MS, 4, 2, True)]
    assert _run_clock(c, 11 * MS) == [(10_500_000, 5, 0, False)]


def test_the_phase_lock_moves_the_deadlines():
    c = VirtualClock(2 * MS, 0)
    d = c.due(0)
    c.ticked(d[0], d[1], shift_ns=30_000)     # the core asked for 30 us later
    assert c.due(2 * MS) is None and c.next_tick_ns() == 2_030_000


# -- the paths -----------------------------------------------------------------------------------
def test_a_path_adds_its_latency_and_keeps_its_order():
    p = LinkPath(100_000, 50_000, True, _Draws([40_000, 0]))
    p.send(0, b"abc")      # 100 + 40 us jitter + 3 bytes * 40 us = 260 us
    p.send(10_000, b"d")   # 100 + 0 + 40 = 140 us after 10 us: 150 us, held behind: 260 us
    got: list = []
    p.take(259_999, got)
    assert got == []
    p.take(260_000, got)
    assert got == [(260_000, b"abc"), (260_000, b"d")]
    assert join_reads(got) == [(260_000, b"abcd")]      # one read: the kernel's whole buffer


def test_a_late_read_stamps_all_it_takes_with_its_time():
    p = LinkPath(1000, 0, False, None)
    p.send(0, b"a")
    p.send(5000, b"b")
    got: list = []
    p.take(9000, got, stamp_ns=9000)
    assert got == [(9000, b"a"), (9000, b"b")]


def _inp():
    return SimpleNamespace(imu=[], uc=[], mocap=[], links=[], requests=[])


def test_links_lose_a_link_and_black_out_the_uc_bytes():
    cf = CoreFaults(link_losses=(("imu", 0.010, 0.005),), uc_blackouts=((0.020, 0.002),))
    links = Links(Transport.PAPER, cf, rng=None)
    links.sense(9 * MS, b"x", None)
    inp = _inp()
    links.deliver(9 * MS, False, inp)
    assert inp.imu == [(9 * MS, b"x")] and inp.links == []
    links.sense(10 * MS, b"y", None)          # the link went down at 10 ms: y is lost
    inp = _inp()
    links.deliver(10 * MS, False, inp)
    assert inp.imu == [] and inp.links == [(10 * MS, "imu", False, "lost (injected)")]
    inp = _inp()
    links.deliver(16 * MS, True, inp)         # a late tick: the event stamped with it
    assert inp.links == [(16 * MS, "imu", True, "reopened")]
    # uC bytes: written at 19 ms arrive, at 20.5 ms (in the blackout) they do not
    assert links.send_uc(19 * MS, b"u1") == 1 and links.send_uc(20_500_000, b"u2") == 1
    assert links.to_board(25 * MS) == b"u1"


def test_the_pose_stream_faults_on_the_way():
    from holofc.protocol import mocap

    pose = mocap.encode(7, 1000, (1.0, 2.0, 3.0), (1.0, 0.0, 0.0, 0.0), True)
    f = MocapFaults((("duplicate", 0.1, 0.0, 0.0), ("offset", 0.2, 0.5, 0.1)))
    assert f.apply(0.05, pose, 0) == [(0, pose)]
    assert f.apply(0.1, pose, 0) == [(0, pose), (50_000, pose)]      # sent twice
    [(dt, p)] = f.apply(0.25, pose, 0)
    assert dt == 0 and mocap.decode(p).p_W[0] == 1.5                 # 0.5 m along x
    assert f.injected == 1


# -- the ground's requests -----------------------------------------------------------------------
def test_ground_requests_interleave_the_script_and_the_injected_ones():
    class Script:
        replies: list = []

        def poll(self, t_s, core):
            return "arm" if t_s == 0.5 else None

        def on_reply(self, rid, obj):
            self.replies.append((rid, obj))

    s = Script()
    g = GroundRequests(s, ((0.5, "param/set", b"{}"), (0.2, "cmd/x", b"1")))
    into: list = []
    g.poll(200 * MS, 0.2, None, into)
    g.poll(500 * MS, 0.5, None, into)
    assert [(r.rid, r.path) for r in into[:1]] == [(1_000_001, "cmd/x")]
    assert into[1] == "arm" and (into[2].rid, into[2].path) == (1_000_002, "param/set")
    g.on_replies([(3, {"ok": True}), (1_000_002, {"ok": False})], "ARMED")
    assert s.replies == [(3, {"ok": True})]
    assert g.extra_replies == [(1_000_002, {"ok": False}, "ARMED")]


def test_the_first_stop_cause_is_the_failsafe_that_stopped_the_motors():
    ev = [SimpleNamespace(kind="failsafe", detail="imu_stale -> LAND"),
          SimpleNamespace(kind="failsafe", detail="uc_timeout -> STOP"),
          SimpleNamespace(kind="state", detail="FAILSAFE, STOP")]
    assert first_stop_cause(ev) == "uc_timeout -> STOP"
    assert first_stop_cause(ev[:1]) is None
