"""Best-effort real-time set-up: results with reasons, never an exception.

Each case runs in a child process, so the test process is never made FIFO or locked.
"""

import json
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from holofc.io import rt

REPO = Path(__file__).resolve().parents[1]

_CHILD = textwrap.dedent("""
    import json, sys
    sys.path.insert(0, {repo!r})
    from holofc.io import rt
    results = [
        rt.lock_memory(future=False),
        rt.lock_memory(),
        rt.set_fifo_priority(50),
        rt.set_fifo_priority(1000),
        rt.set_cpu_affinity({{10_000}}),
        rt.freeze_gc(disable=True),
    ]
    print(json.dumps([[r.name, r.ok, r.reason] for r in results]))
""")


def _run_child(prefix=()):
    proc = subprocess.run([*prefix, sys.executable, "-c", _CHILD.format(repo=str(REPO))],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    return [tuple(r) for r in json.loads(proc.stdout)]


def test_unprivileged_refusals_are_reported_not_raised():
    if os.geteuid() == 0:
        if shutil.which("setpriv") is None:
            pytest.skip("root without setpriv: cannot drop privileges for the test")
        # Root without any capability, and the default RLIMIT_RTPRIO of 0.
        prefix = ["setpriv", "--inh-caps=-all", "--bounding-set=-all", "--"]
    else:
        prefix = []
        if rt.can_use_fifo():
            pytest.skip("this user may use SCHED_FIFO: nothing is refused")
    results = _run_child(prefix)
    mlock_current, mlock_future, fifo, fifo_bad, affinity, gc_ = results
    assert fifo[1] is False and "EPERM" in fifo[2]
    assert fifo_bad[1] is False and "outside" in fifo_bad[2]
    assert affinity[1] is False
    assert gc_[1] is True and "disabled" in gc_[2]
    import resource
    if resource.getrlimit(resource.RLIMIT_MEMLOCK)[0] != resource.RLIM_INFINITY:
        assert mlock_future[1] is False and "RLIMIT_MEMLOCK" in mlock_future[2]
        assert mlock_current[1] is False and mlock_current[2]  # ENOMEM or EPERM, named


@pytest.mark.skipif(os.geteuid() != 0, reason="needs root (or CAP_SYS_NICE and CAP_IPC_LOCK)")
def test_privileged_steps_take_effect():
    results = _run_child()
    names_ok = {name: ok for name, ok, _ in results}
    assert names_ok["mlockall"] is True
    assert names_ok["SCHED_FIFO(50)"] is True


def test_affinity_to_the_current_set_and_result_text():
    allowed = os.sched_getaffinity(0)
    r = rt.set_cpu_affinity(allowed)
    assert r.ok and "affinity" in str(r)
    assert not rt.set_cpu_affinity(set()).ok


def test_an_oserror_without_errno_is_a_failed_result(monkeypatch):
    # OSError(msg) has errno None: the reason names it instead of raising TypeError
    def no_errno(pid):
        raise OSError("raised without an errno")
    monkeypatch.setattr(rt.os, "sched_getaffinity", no_errno)
    r = rt.set_cpu_affinity({0})
    assert not r.ok and r.reason == "OSError without errno"


def test_cpu_latency_request_writes_the_bound_and_holds_the_file(tmp_path):
    from holofc.io.rt import CpuLatencyRequest

    f = tmp_path / "cpu_dma_latency"
    f.write_bytes(b"")
    req = CpuLatencyRequest(str(f))
    res = req.hold(0)
    assert res.ok and req.held
    assert f.read_bytes() == b"\x00\x00\x00\x00"  # the kernel's format: a binary s32
    req.release()
    assert not req.held
    req.release()  # twice is harmless
    assert req.hold(25).ok and f.read_bytes()[-4:] == (25).to_bytes(4, "little")
    req.release()


def test_cpu_latency_request_refusals_say_why(tmp_path):
    from holofc.io.rt import CpuLatencyRequest

    missing = CpuLatencyRequest(str(tmp_path / "nope"))
    res = missing.hold(0)
    assert not res.ok and "ENOENT" in res.reason and not missing.held
    bad = CpuLatencyRequest(str(tmp_path / "x")).hold(-5)
    assert not bad.ok and "[0, 2000000]" in bad.reason


def test_affinity_pins_the_threads_already_running():
    """Threads started before the call (Zenoh's, the executor's) are pinned too."""
    import threading

    allowed = sorted(os.sched_getaffinity(0))
    target = {allowed[-1]}
    ready, stop = threading.Event(), threading.Event()
    seen = {}

    def worker():
        ready.set()
        stop.wait(5)
        seen["mask"] = os.sched_getaffinity(0)

    t = threading.Thread(target=worker)
    t.start()
    ready.wait(5)
    try:
        r = rt.set_cpu_affinity(target)
        assert r.ok, r
        assert os.sched_getaffinity(0) == target
    finally:
        stop.set()
        t.join(5)
        os.sched_setaffinity(0, set(allowed))
    assert seen["mask"] == target


_LOCK_CHILD = textwrap.dedent("""
    import json, mmap, sys
    sys.path.insert(0, {repo!r})
    from holofc.io import rt
    m = mmap.mmap(-1, 64 << 20)          # mapped, never touched
    before = rt.memory_mb()["rss"]
    r = rt.lock_memory(on_fault={on_fault})
    m[:4096] = b"x" * 4096               # one page touched after the lock
    print(json.dumps([r.ok, r.reason, rt.memory_mb()["rss"] - before]))
""")


@pytest.mark.skipif(os.geteuid() != 0, reason="locking 64 MB needs CAP_IPC_LOCK")
def test_lock_on_fault_leaves_untouched_mappings_out():
    """rt.lock_memory(on_fault=True): a 64 MB mapping nobody touched stays out of RSS (what
    made the daemon 450 MB resident: thread stacks, OpenBLAS's buffers); without it the
    whole mapping is read in at the lock."""
    grown = {}
    for on_fault in (True, False):
        p = subprocess.run([sys.executable, "-c", _LOCK_CHILD.format(repo=str(REPO),
                                                                     on_fault=on_fault)],
                           capture_output=True, text=True, timeout=60)
        assert p.returncode == 0, p.stderr
        ok, reason, grown[on_fault] = json.loads(p.stdout)
        assert ok, reason
        assert ("MCL_ONFAULT" in reason) == on_fault or "refused" in reason
    assert grown[False] > 60 and grown[True] < 20, grown
