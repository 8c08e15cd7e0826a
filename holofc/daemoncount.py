"""The whole daemon counted: every instruction of `holofc run`, all threads, per tick.

holofc.tickcount counts FlightCore.step alone; the daemon around it (the asyncio loop,
the serial links, the flight log, Zenoh's threads, telemetry) costs more. Here the
daemon's own process is counted, not a model of it:

  the daemon   `holofc run --config ... --lockstep DIR` under valgrind's callgrind
               (--instr-atstart=no until the window, then every thread), with its
               clock and timer driven from DIR (holofc.io.vclock): the same shell, the
               same links on ptys, the same Zenoh session, the same flight log;
  the driver   this process (not counted): the emulated world (holofc.sim.world.world, as
               lockstep flies it: the plant, the sensors, the boards' logic, the paths'
               latencies), the pty masters, a ground Zenoh session that publishes the
               poses, follows telemetry/state and arms, flies the eight and counts.

Time is the driver's: each item the world sends (IMU bytes, UC_STATUS, a pose) is handed
over at its arrival time with the clock set to it, and the driver waits until the
daemon has stamped it; each tick is sent at the deadline the daemon's timer asks for,
and the driver waits for its ack (the tick and what it scheduled after itself done).
So the daemon flies as on a fast machine, whatever valgrind's slowdown.

The window: `window_s` of FLYING ticks in the eight (after `warmup_s` of it), counted
from callgrind's zero to its last dump. daemon_tick_instructions: mean = the window's
total / its ticks (exact); p50/p99 over `runs` runs of `run_len` consecutive ticks at
seeded random places (a dump at each tick's wake-up closes the one before; a dump costs
~30-60 ms of valgrind's time, hence runs, not every tick).

Sections: the daemon's parts are wrapped (class attributes, in the counted process
only) in holofc._probe.Section, each a distinct C function to callgrind; a part's
inclusive cost over the window's dumps is what it cost, callees included, in whatever
thread it ran. SECTIONS lists them. The harness's own (the timer's ack, the virtual
clock's reads) is subtracted from the figure and shown. What no section covers on the
main thread is the event loop's own dispatch; what is outside the loop's iterations
ran on the other threads (Zenoh's, the log writer's).

  python -m holofc.daemoncount [WINDOW_S]       the count and its table (JSON: --json)
"""

from __future__ import annotations

import json
import os
import re
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

__all__ = ["count_daemon", "SECTIONS", "format_table", "parse_dump"]

#: (index, name, "module:Class.attribute", what); index is the C section_<index>
SECTIONS: tuple[tuple[int, str, str, str], ...] = (
    (0, "loop", "asyncio.base_events:BaseEventLoop._run_once",
     "main thread: the event loop's iterations (everything below on it)"),
    (1, "select", "selectors:EpollSelector.select", "epoll_wait and its Python wrapper"),
    (2, "timer", "holofc.io.vclock:LockstepTimer._on_readable",
     "the timer's wake-up (the timerfd read's counterpart), the tick inside it"),
    (3, "tick", "holofc.daemon.loop:Daemon._tick", "Daemon._tick: the whole tick"),
    (4, "core", "holofc.core.pipeline:FlightCore.run_step", "FlightCore.step (tick_instructions)"),
    (5, "log", "holofc.core.corelog:FlightRecorder.tick",
     "the flight log: row and core_io into the chunk"),
    (6, "uc_write", "holofc.io.serial_link:SerialLink.write", "the uC link's write"),
    (7, "after", "holofc.daemon.loop:Daemon._after", "work scheduled after the tick"),
    (8, "telemetry", "holofc.daemon.loop:Daemon._publish_state",
     "telemetry/state: the object, JSON, the put (50 Hz)"),
    (9, "state_obj", "holofc.daemon.loop:Daemon.state_obj", "of it: the state object"),
    (10, "events", "holofc.daemon.loop:Daemon._publish_events", "telemetry/event"),
    (11, "log_flush", "holofc.daemon.loop:Daemon._maybe_flush",
     "the flight log's chunk out (1 Hz)"),
    (12, "serial_read", "holofc.io.serial_link:SerialLink._on_readable",
     "serial reads, both links"),
    (13, "mocap_in", "holofc.daemon.loop:MocapQueue.__call__",
     "Zenoh's thread: a pose into the queue"),
    (14, "queries", "holofc.io.zenoh_session:LoopInbox.__call__",
     "Zenoh's thread: a query to the loop"),
    (15, "log_writer", "holofc.flightlog:FlightLog._run",
     "the worker thread: the flight log's chunks compressed and written (1 Hz)"),
    (20, "h_ack", "holofc.io.vclock:LockstepTimer._ack", "harness: the tick's ack"),
    (21, "h_clock", "holofc.io.vclock:VirtualClock._read",
     "harness: the virtual clock's reads (Python: holofc._probe not built)"),
)
HARNESS = ("h_ack", "h_clock")

_MISSION = {"idle_s": 0.5, "takeoff_s": 2.0, "settle_s": 0.5, "ramp_s": 1.0}
_STEP_NS = 2_000_000


# -- the counted process ----------------------------------------------------------------
EXTRA_INDICES = (16, 17, 18, 19, 22, 23)   # free section_<i> for --section NAME=TARGET


def install_sections(extra: tuple = ()) -> list[str]:
    """Wrap each SECTIONS part (class attribute) in its holofc._probe.Section, and each
    (index, name, target, what) of extra; the ones that do not exist in this tree are
    skipped and named."""
    import importlib

    from holofc import _probe

    missing = []
    for index, name, target, _ in (*SECTIONS, *extra):
        mod_name, _, attr = target.partition(":")
        cls_name, dot, meth = attr.partition(".")
        try:
            owner = importlib.import_module(mod_name)
            if dot:     # module:Class.attribute
                owner = getattr(owner, cls_name)
            else:       # module:function (looked up as a global by its callers)
                meth = cls_name
            inner = owner.__dict__[meth]
        except (ImportError, AttributeError, KeyError):
            missing.append(name)
            continue
        setattr(owner, meth, _probe.Section(index, inner))
    return missing


def _extra_sections(specs) -> tuple:
    """NAME=module:Class.attribute specs as SECTIONS rows on the free indices."""
    out = []
    for k, spec in enumerate(specs):
        if k >= len(EXTRA_INDICES):
            raise ValueError(f"at most {len(EXTRA_INDICES)} extra sections")
        name, sep, target = spec.partition("=")
        if not (sep and name and ":" in target and target.partition(":")[2]):
            raise ValueError(f"section {spec!r}: NAME=module:Class.attribute or "
                             "NAME=module:function")
        out.append((EXTRA_INDICES[k], name, target, target))
    return tuple(out)


def _child(argv: list[str]) -> int:
    extra = ()
    if argv and argv[0] == "--sections":
        extra = _extra_sections(json.loads(argv[1]))
        argv = argv[2:]
    missing = install_sections(extra)
    if missing:
        print(f"holofc.daemoncount: sections not in this tree: {', '.join(missing)}",
              file=sys.stderr)
    from holofc.cli import main

    return main(argv)


# -- callgrind's dumps ---------------------------------------------------------------------
_FN_RE = re.compile(r"^c?fn=\((\d+)\)(?: (.*))?$")


def parse_dump(path: str | Path) -> tuple[int, dict[str, int]]:
    """(total Ir, {function name: inclusive Ir}) of one callgrind dump, for the functions
    named section_<i> (their inclusive cost is the sum of their cost lines: self and
    calls)."""
    names: dict[str, str] = {}
    incl: dict[str, int] = {}
    total = 0
    cur = None
    with open(path, encoding="utf-8", errors="replace") as f:
        for line in f:
            c = line[:1]
            if c.isdigit() or c in "+-*":
                if cur is not None:
                    parts = line.split()
                    if len(parts) >= 2:
                        incl[cur] = incl.get(cur, 0) + int(parts[1])
                continue
            if line.startswith("fn="):
                m = _FN_RE.match(line.rstrip("\n"))
                if m:
                    fid, nm = m.groups()
                    if nm:
                        names[fid] = nm
                    nm = names.get(fid, "")
                    cur = nm if nm.startswith("section_") else None
                continue
            if line.startswith("cfn="):
                m = _FN_RE.match(line.rstrip("\n"))
                if m and m.group(2):
                    names[m.group(1)] = m.group(2)
                continue
            if line.startswith("totals:"):
                total = int(line.split()[1])
    return total, incl


# -- the driver ------------------------------------------------------------------------------
class DaemonCountError(RuntimeError):
    pass


class _Pty:
    """A pty whose slave is at `link` (the daemon opens it with pyserial, as it opens a
    board's port); the driver keeps the master."""

    def __init__(self, link: Path):
        import tty

        master, slave = os.openpty()
        tty.setraw(slave)
        self.slave_path = os.ttyname(slave)
        self.slave_fd = slave         # kept open: the line stays up between opens
        os.set_blocking(master, False)
        self.fd = master
        os.symlink(self.slave_path, link)
        self.read_total = 0
        self.written = 0

    def write(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            try:
                n = os.write(self.fd, view)
            except BlockingIOError:
                time.sleep(1e-4)
                continue
            view = view[n:]
        self.written += len(data)

    def read_until(self, total: int, timeout_s: float, alive) -> bytes:
        """Everything up to `total` bytes read in all (the daemon wrote that many)."""
        out = bytearray()
        t_end = time.monotonic() + timeout_s
        while self.read_total < total:
            try:
                d = os.read(self.fd, 65536)
                out += d
                self.read_total += len(d)
                continue
            except BlockingIOError:
                pass
            if time.monotonic() > t_end or not alive():
                raise DaemonCountError(f"the daemon wrote {total} bytes to the uC link, "
                                       f"{self.read_total} arrived")
            time.sleep(5e-5)
        return bytes(out)

    def close(self) -> None:
        for fd in (self.fd, self.slave_fd):
            try:
                os.close(fd)
            except OSError:
                pass


def _config_text(d: Path) -> tuple[str, str]:
    from holofc.io.zenoh_session import local_endpoint

    ep = local_endpoint(d, "daemon.sock", create=False)
    lines = ["# holofc.daemoncount: the daemon on ptys, Zenoh on a Unix socket, a virtual clock",
             "[daemon]", 'vehicle = "bench"',
             "[serial.imu]", f"path = {json.dumps(str(d / 'imu'))}",
             "[serial.uc]", f"path = {json.dumps(str(d / 'uc'))}",
             "[zenoh]", f"listen = [{json.dumps(ep)}]",
             "[log]", f"dir = {json.dumps(str(d / 'log'))}",
             "[rt]", "lock_memory = false", "fifo_priority = 0", "zenoh_fifo_priority = 0",
             "cpu_dma_latency_us = -1",
             "[mission]", *[f"{k} = {v}" for k, v in _MISSION.items()], ""]
    return "\n".join(lines), ep


class _Ground:
    """Telemetry in, commands out (each query on a thread: the ticks go on meanwhile)."""

    def __init__(self, session, vehicle: str):
        from holofc.ground.client import GroundClient
        from holofc.io.zenoh_session import keys

        self.k = keys(vehicle)
        self.client = GroundClient(session, vehicle)
        self.latest: dict | None = None
        self.n_states = 0
        self._sub = session.declare_subscriber(self.k.telemetry("state"), self._on_state)
        self.pending: threading.Thread | None = None
        self.reply: dict | None = None
        self.error: str | None = None
        self.state = "wait_ready"
        self._t_next_try = 0

    def _on_state(self, sample) -> None:
        try:
            self.latest = json.loads(sample.payload.to_bytes())
            self.n_states += 1
        except ValueError:
            pass

    def ask(self, name: str, payload: dict | None = None) -> None:
        self.reply = self.error = None

        def run():
            try:
                self.reply = self.client.command(name, payload or {}, 60.0)
            except Exception as exc:  # RefusedError carries the reply
                self.reply = getattr(exc, "reply", None)
                self.error = str(exc)
        self.pending = threading.Thread(target=run, daemon=True)
        self.pending.start()

    @property
    def answered(self) -> bool:
        return self.pending is not None and not self.pending.is_alive()

    def step(self, tel: dict, t_ns: int, fly_s: float, fail, say) -> bool:
        """The demo's ground steps on the latest telemetry/state: arm when both links are
        up and mocap fresh (again 0.5 s after a refusal), fly the eight once the uC board
        confirms ARMED; True once the telemetry's phase is the eight."""
        st = self.state
        if st == "wait_ready" and t_ns >= self._t_next_try:
            links = tel.get("links") or {}
            age = (tel.get("mocap") or {}).get("age_ms")
            if (tel.get("state") == "DISARMED" and links
                    and all((v or {}).get("up") for v in links.values())
                    and isinstance(age, int | float) and age < 50):
                self.ask("arm")
                self.state = "arming"
        elif st == "arming" and self.answered:
            if self.reply and self.reply.get("ok"):
                self.state = "wait_uc_armed"
            else:
                self.state, self._t_next_try = "wait_ready", t_ns + 500_000_000
        elif st == "wait_uc_armed":
            uc_state = ((tel.get("links") or {}).get("uc") or {}).get("state")
            if tel.get("state") == "ARMED" and uc_state == "ARMED":
                self.ask("fly", {"scenario": "eight", "duration_s": fly_s})
                self.state = "flying_asked"
        elif st == "flying_asked" and self.answered:
            if not (self.reply and self.reply.get("ok")):
                fail(f"fly refused: {self.error or self.reply}")
            self.state = "flying"
            say("flying")
        return self.state == "flying" and tel.get("phase") == "eight"
    def close(self) -> None:
        try:
            self._sub.undeclare()
        except Exception:
            pass


def _plan_window(start: int, window: int, runs: int, run_len: int, seed: int):
    """The sampled ticks (runs of run_len consecutive ticks, one at a seeded random place
    in each of runs equal slots of the window) and the ticks whose wake-up dumps: each
    sampled tick's, and the one after each run (closing its last tick)."""
    import numpy as np

    rs = np.random.default_rng([seed, 23])
    slot = window // max(1, runs) if runs else window
    sample_ticks: set[int] = set()
    dumps_at: set[int] = set()
    for r in range(runs):
        a = start + r * slot + int(rs.integers(1, max(2, slot - run_len)))
        sample_ticks.update(range(a, a + run_len))
        dumps_at.update(range(a, a + run_len + 1))
    return sample_ticks, dumps_at


def count_daemon(window_s: float = 2.0, *, seed: int = 0, runs: int = 20, run_len: int = 10,
                 warmup_s: float = 1.5, valgrind: str | None = "valgrind",
                 progress=None, keep_dir: str | None = None,
                 wait_timeout_s: float = 60.0, extra_sections=()) -> dict:
    """Count the daemon process over window_s of FLYING ticks in the eight (module doc).
    valgrind=None flies the same lockstep flight with the daemon native (the harness's
    own test; no counts)."""
    import numpy as np

    from holofc import tickcount
    from holofc.io import vclock
    from holofc.io.zenoh_session import make_config, open_session
    from holofc.params import Params
    from holofc.sim.lockstep import LinkPath as _Path
    from holofc.sim.lockstep import Transport
    from holofc.sim.world.world import EmulatedWorld

    say = progress or (lambda msg: None)
    if valgrind is not None and not tickcount.have_valgrind():
        raise DaemonCountError("needs valgrind and holofc._probe built with callgrind.h")
    window = max(1, int(round(window_s * 500)))
    runs = max(0, min(runs, window // (run_len + 1)))
    d = Path(keep_dir) if keep_dir else Path(tempfile.mkdtemp(prefix="holofc-dc-"))
    d.mkdir(parents=True, exist_ok=True)
    conf, ep = _config_text(d)
    (d / "daemon.toml").write_text(conf)
    clock = vclock.VirtualClock(d / vclock.CLOCK_FILE, create=True)
    clock.set(0)
    ctl = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    ctl.bind(str(d / vclock.CONTROL_SOCKET))
    ctl.listen(1)
    imu, uc = _Pty(d / "imu"), _Pty(d / "uc")
    if valgrind is not None:
        tickcount._precompile()
    extra = _extra_sections(extra_sections)
    cmd = [sys.executable, "-m", "holofc.daemoncount", "--child",
           *(["--sections", json.dumps(list(extra_sections))] if extra else []),
           "run", "--config", str(d / "daemon.toml"), "--lockstep", str(d)]
    if valgrind is not None:
        cmd = [valgrind, "--tool=callgrind", "--instr-atstart=no", "--collect-atstart=yes",
               f"--callgrind-out-file={d / 'cg'}.%p", "--dump-line=no", "--dump-instr=no",
               *cmd]
    err = open(d / "daemon.stderr.txt", "wb")
    t_start = time.monotonic()
    proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=err, stderr=err,
                            env=tickcount._child_env(None), cwd=d)
    session = ground = conn = None
    alive = lambda: proc.poll() is None  # noqa: E731

    def fail(msg: str):
        tail = (d / "daemon.stderr.txt").read_text(errors="replace").splitlines()[-12:]
        raise DaemonCountError(msg + "\n  daemon stderr:\n" + "\n".join("    " + x for x in tail))

    try:
        say(f"daemon started under {'callgrind' if valgrind else 'no valgrind'} "
            f"(pid {proc.pid}); waiting for its timer")
        ctl.settimeout(1.0)
        while conn is None:
            try:
                conn, _ = ctl.accept()
            except TimeoutError:
                if not alive():
                    fail(f"the daemon exited with code {proc.returncode} before its timer ran")
                if time.monotonic() - t_start > 300:
                    fail("no timer after 300 s")
        conn.settimeout(None)
        first = vclock.FIRST.unpack(_recv(conn, vclock.FIRST.size))[0]
        t_ready = time.monotonic()
        say(f"daemon up after {t_ready - t_start:.1f} s; ground session on {ep}")
        session = open_session(make_config(connect=ep, listen=[]))
        ground = _Ground(session, "bench")
        import zenoh

        # every pose is waited for until the daemon has stamped it: none may be dropped,
        # not in a full queue, not before the daemon's subscriber is known here
        pub = session.declare_publisher(ground.k.mocap_pose,
                                        congestion_control=zenoh.CongestionControl.BLOCK,
                                        reliability=zenoh.Reliability.RELIABLE)
        t_end = time.monotonic() + wait_timeout_s
        # zenoh 1.x's stub types matching_status as bool; it is a MatchingStatus
        while not pub.matching_status.matching:  # type: ignore[attr-defined]
            if not alive() or time.monotonic() > t_end:
                fail("the daemon's mocap subscriber never appeared on the ground session")
            time.sleep(0.01)

        params = Params()
        world = EmulatedWorld(params, seed=seed)
        rng = np.random.default_rng([seed, 2])
        tr = Transport.PTY
        imu_p = _Path(tr.imu_ns, tr.imu_jitter_ns, False, rng)
        ucu_p = _Path(tr.uc_ns, tr.uc_jitter_ns, False, rng)
        ucd_p = _Path(tr.uc_ns, tr.uc_jitter_ns, False, rng)
        rm = world.realism.mocap
        moc_p = _Path(tr.mocap_ns + int(round(rm.latency_s * 1e9)),
                      tr.mocap_jitter_ns + int(round(rm.jitter_s * 1e9)), False, rng)

        def handed(n0: int, what: str) -> None:
            t_end = time.monotonic() + wait_timeout_s
            while clock.reads == n0:
                if not alive():
                    fail(f"the daemon exited ({proc.returncode}) while taking {what}")
                if time.monotonic() > t_end:
                    fail(f"the daemon did not take {what} within {wait_timeout_s:g} s")
                time.sleep(2e-5)

        def deliver(t_until: int) -> None:
            """Every item arrived by t_until, in arrival order, each stamped then."""
            while True:
                best = None
                for p, kind in ((imu_p, "imu"), (ucu_p, "uc"), (moc_p, "mocap")):
                    if p.q and p.q[0][0] <= t_until and (best is None or p.q[0][0] < best[0]):
                        best = (p.q[0][0], p, kind)
                if best is None:
                    return
                t_arr, p, kind = best
                _, data = p.q.popleft()
                clock.set(t_arr)
                n0 = clock.reads
                if kind == "imu":
                    imu.write(data)
                elif kind == "uc":
                    uc.write(data)
                else:
                    pub.put(data)
                handed(n0, kind)

        mark_tick = None           # the tick at which the eight was first seen
        window_start = None
        dumps_at: set[int] = set()
        sample_ticks: set[int] = set()
        deadline = first
        tick_index = -1
        ticks = 0
        max_ticks = int((sum(_MISSION.values()) + warmup_s + window_s + 20.0) * 500)
        n_dumps = 0
        dump_plan: list[tuple[int, str]] = []   # (tick index it was taken at, kind)
        j = 0
        done = False
        t_win0 = None
        say("flying: ready, arm, fly the eight")
        while not done:
            t_w = j * _STEP_NS
            imu_b, pose = world.sense(j)
            if imu_b:
                imu_p.send(t_w, imu_b)
            if pose is not None:
                moc_p.send(t_w, pose)
            while deadline <= t_w and not done:
                deliver(deadline)
                clock.set(deadline)
                tick_index += 1
                flags = 0
                if window_start is not None:
                    rel = tick_index - window_start
                    if rel == -50 and valgrind is not None:
                        flags |= vclock.START
                    if rel == 0:
                        flags |= vclock.ZERO
                        t_win0 = time.monotonic()
                        say(f"window: {window} FLYING ticks counted from tick {tick_index}")
                    if tick_index in dumps_at:
                        flags |= vclock.DUMP
                    if rel == window:
                        flags |= vclock.DUMP
                        done = True
                    if flags & vclock.DUMP:
                        n_dumps += 1
                        dump_plan.append((tick_index, "sample" if tick_index - 1 in
                                          sample_ticks else "block"))
                    if valgrind is None:
                        flags = 0
                conn.sendall(vclock.TICK.pack(deadline, tick_index, flags))
                nxt, uc_out = vclock.ACK.unpack(_recv(conn, vclock.ACK.size, alive, fail))
                rx = uc.read_until(uc_out, wait_timeout_s, alive)
                if rx:
                    ucd_p.send(deadline + tr.compute_ns, rx)
                ticks += 1
                if ticks > max_ticks:
                    fail(f"no window after {ticks} ticks (ground state {ground.state}, telemetry "
                         f"{json.dumps(ground.latest)[:300] if ground.latest else None})")
                tel = ground.latest or {}
                now_t = deadline
                deadline = nxt
                if tel.get("state") in ("FAILSAFE", "KILLED"):
                    fail(f"the flight failed: telemetry {json.dumps(tel)[:400]}")
                if ground.step(tel, now_t, warmup_s + window_s + 3.0, fail, say) and \
                        window_start is None:
                    mark_tick = tick_index
                    window_start = mark_tick + int(round((_MISSION["ramp_s"] + warmup_s) * 500))
                    sample_ticks, dumps_at = _plan_window(window_start, window, runs,
                                                          run_len, seed)
                    say(f"the eight at tick {mark_tick}; the window starts at tick "
                        f"{window_start} (after the clock ramp and {warmup_s:g} s)")
            if done:
                break
            rx_items: list = []
            if ucd_p.q:
                ucd_p.take(t_w, rx_items)
            tx = world.actuate(j, b"".join(x for _, x in rx_items))
            if tx:
                ucu_p.send(t_w, tx)
            j += 1
        t_end = time.monotonic()
        tel = ground.latest or {}
        out = {"window_ticks": window, "window_s": window_s, "seed": seed,
               "valgrind": valgrind is not None, "ticks_flown": ticks,
               "phase_at_end": tel.get("phase"), "state_at_end": tel.get("state"),
               "wall_s": {"start_up": round(t_ready - t_start, 1),
                          "to_window": round((t_win0 or t_end) - t_ready, 1),
                          "window": round(t_end - (t_win0 or t_end), 1)},
               "telemetry_states": ground.n_states}
        if valgrind is not None:
            time.sleep(0.05)
            pid = proc.pid
            files = [d / f"cg.{pid}.{n}" for n in range(1, n_dumps + 1)]
            t_wait = time.monotonic() + 30
            while not all(f.exists() for f in files) and time.monotonic() < t_wait:
                time.sleep(0.1)
            total = 0
            sec: dict[str, int] = {}
            samples: list[int] = []
            for f, (_, kind) in zip(files, dump_plan, strict=True):
                tot, incl = parse_dump(f)
                total += tot
                for name, v in incl.items():
                    sec[name] = sec.get(name, 0) + v
                if kind == "sample":
                    samples.append(tot)
                if not keep_dir:
                    f.unlink()
            out.update(_figures(total, window, samples, sec, extra))
        return out
    finally:
        if proc.poll() is None:
            proc.kill()
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                pass
        err.close()
        if ground is not None:
            ground.close()
        if session is not None:
            try:
                session.close()
            except Exception:
                pass
        for x in (conn, ctl):
            if x is not None:
                x.close()
        imu.close()
        uc.close()
        clock.close()
        if not keep_dir:
            shutil.rmtree(d, ignore_errors=True)


def _recv(conn, n: int, alive=None, fail=None) -> bytes:
    buf = b""
    while len(buf) < n:
        part = conn.recv(n - len(buf))
        if not part:
            if fail is not None:
                fail("the daemon closed its control socket")
            raise DaemonCountError("the daemon closed its control socket")
        buf += part
    return buf


def _figures(total: int, window: int, samples: list[int], sec: dict[str, int],
             extra: tuple = ()) -> dict:
    from holofc.tickcount import stats

    by_name = {name: sec.get(f"section_{i}", 0) for i, name, _, _ in (*SECTIONS, *extra)}
    harness = sum(by_name[h] for h in HARNESS)
    st = stats(samples)
    # the samples carry the harness too: each less the window's mean harness share
    h_tick = harness / window
    st_net = stats([s - h_tick for s in samples])
    net = total - harness
    table = {}
    for _, name, _, what in (*SECTIONS, *extra):
        table[name] = {"per_tick": by_name[name] / window, "what": what}
    main = by_name["loop"]
    table["other_threads"] = {"per_tick": (total - main) / window,
                              "what": "outside the main thread's loop: Zenoh's threads, the "
                                      "log writer"}
    return {"daemon_tick_instructions": {"mean": net / window, "p50": st_net["p50"],
                                         "p99": st_net["p99"], "max": st_net["max"],
                                         "sampled": st["n"],
                                         "with_harness_mean": total / window},
            "sections": table, "total": total}


def format_table(r: dict) -> str:
    dt = r["daemon_tick_instructions"]
    lines = [f"the whole daemon per FLYING tick (callgrind, all threads, {r['window_ticks']} "
             f"ticks of the eight): mean {dt['mean'] / 1e3:.1f}k, p50 "
             f"{(dt['p50'] or 0) / 1e3:.1f}k, p99 {(dt['p99'] or 0) / 1e3:.1f}k "
             f"({dt['sampled']} sampled); the harness's ack and clock excluded"]
    for name, v in r["sections"].items():
        lines.append(f"  {name:14s} {v['per_tick'] / 1e3:9.1f}k  {v['what']}")
    return "\n".join(lines)


def _main(argv: list[str]) -> int:
    import argparse

    ap = argparse.ArgumentParser(prog="python -m holofc.daemoncount",
                                 description="the whole daemon's instructions per tick")
    ap.add_argument("window_s", nargs="?", type=float, default=2.0)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--no-valgrind", action="store_true",
                    help="fly the lockstep flight with the daemon native (no counts)")
    ap.add_argument("--keep", metavar="DIR", default=None)
    ap.add_argument("--section", action="append", default=[], metavar="NAME=TARGET",
                    help="also count module:Class.attribute (or module:function) as NAME (up to "
                    f"{len(EXTRA_INDICES)})")
    a = ap.parse_args(argv)
    try:
        _extra_sections(a.section)
    except ValueError as exc:
        ap.error(str(exc))
    t0 = time.monotonic()

    def say(msg):
        print(f"[daemoncount {time.monotonic() - t0:6.1f} s] {msg}", file=sys.stderr, flush=True)
    r = count_daemon(a.window_s, valgrind=None if a.no_valgrind else "valgrind", progress=say,
                     keep_dir=a.keep, extra_sections=a.section)
    if a.json or a.no_valgrind:
        print(json.dumps(r, indent=1))
    else:
        print(format_table(r))
    return 0


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "--child":
        sys.exit(_child(sys.argv[2:]))
    sys.exit(_main(sys.argv[1:]))
