"""Local by default (issue 13): without a deploy config the daemon listens on a Unix socket
in a 0700 run directory, the socket 0600; the same user's tools reach it, another user's
process is refused by the kernel."""

from __future__ import annotations

import os
import socket
import stat
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import idle_daemon
import pytest

from holofc.io.zenoh_session import (
    LocalTransportError,
    ensure_private_dir,
    local_endpoint,
    run_dir,
)

NOBODY = 65534


def _as_nobody():
    os.setgroups([])
    os.setgid(NOBODY)
    os.setuid(NOBODY)


def test_run_dir_order():
    env = {"XDG_RUNTIME_DIR": "/run/user/1000"}
    assert run_dir(env) == Path("/run/user/1000/holofc")
    assert run_dir({**env, "RUNTIME_DIRECTORY": "/run/holofc:/run/x"}) == Path("/run/holofc")
    assert run_dir({**env, "HOLOFC_RUN_DIR": "/tmp/r"}) == Path("/tmp/r")
    assert str(run_dir({})).endswith(f"holofc-{os.geteuid()}") or \
        str(run_dir({})) == f"/run/user/{os.geteuid()}/holofc"


def test_private_dir_is_made_0700_and_refused_when_open_or_foreign(tmp_path):
    d = ensure_private_dir(tmp_path / "a" / "run")
    assert stat.S_IMODE(d.stat().st_mode) == 0o700
    d.chmod(0o755)
    with pytest.raises(LocalTransportError, match="open to others"):
        ensure_private_dir(d)
    link = tmp_path / "link"
    link.symlink_to(tmp_path / "a")
    with pytest.raises(LocalTransportError, match="symlink"):
        ensure_private_dir(link)
    if os.geteuid() == 0:
        other = tmp_path / "other"
        other.mkdir(mode=0o700)
        os.chown(other, NOBODY, NOBODY)
        with pytest.raises(LocalTransportError, match="belongs to uid 65534"):
            ensure_private_dir(other)
    with pytest.raises(LocalTransportError, match="at most 107"):
        local_endpoint(tmp_path / ("x" * 120))


def _holofc(args, env, python=None, **kw):
    return subprocess.run([python or sys.executable, "-m", "holofc.cli", *args], env=env,
                          cwd="/tmp", capture_output=True, text=True, timeout=60, **kw)


def _nobody_python(env: dict) -> tuple[str, dict] | None:
    """An interpreter user nobody may run, with this venv's packages on its path (a venv's
    python may be a symlink into /root, which nobody cannot traverse)."""
    import sysconfig

    repo = str(Path(__file__).resolve().parents[1])
    path = os.pathsep.join([repo, sysconfig.get_paths()["purelib"],
                            sysconfig.get_paths()["platlib"]])
    env = dict(env, PYTHONPATH=path, PYTHONDONTWRITEBYTECODE="1")
    for py in (sys.executable, f"/usr/bin/python{sys.version_info[0]}.{sys.version_info[1]}"):
        try:
            r = subprocess.run([py, "-c", "import zenoh, numpy, holofc.cli"], env=env,
                               capture_output=True, timeout=60, preexec_fn=_as_nobody)
        except OSError:
            continue
        if r.returncode == 0:
            return py, env
    return None


@pytest.mark.integration
@pytest.mark.skipif(os.geteuid() != 0, reason="running a process as another user needs root")
def test_another_users_process_is_refused(tmp_path):
    # the run directory outside pytest's 0700 tmp, so that the last step can open it up
    top = Path(tempfile.mkdtemp(prefix="holofc-lo-", dir="/tmp"))
    top.chmod(0o711)  # traversable: the run directory below is what keeps others out
    try:
        run = top / "run"
        env = dict(os.environ, HOLOFC_RUN_DIR=str(run))
        daemon = idle_daemon.start(top, env)
        try:
            sock = run / "zenoh.sock"
            t_end = time.monotonic() + 30
            while not sock.exists():
                assert daemon.poll() is None, daemon.stderr.read()
                assert time.monotonic() < t_end, "the daemon's socket did not appear"
                time.sleep(0.1)
            assert stat.S_IMODE(run.stat().st_mode) == 0o700
            # open_session chmods the socket after binding: wait for it, then check
            t_end = time.monotonic() + 10
            while stat.S_IMODE(sock.stat().st_mode) != 0o600 and time.monotonic() < t_end:
                time.sleep(0.05)
            assert stat.S_IMODE(sock.stat().st_mode) == 0o600
            assert sock.stat().st_uid == os.geteuid()

            # the same user: answered
            same = _holofc(["cmd", "status", "--timeout", "10"], env)
            assert same.returncode == 0, same.stderr
            assert "state DISARMED" in same.stdout

            # another user (nobody, no capabilities): the kernel refuses the connection,
            # first by the 0700 directory ...
            found = _nobody_python(env)
            if found is None:
                pytest.skip("no interpreter that user nobody may run with these packages")
            py, nenv = found
            other = _holofc(["cmd", "status", "--timeout", "1"], nenv, py,
                            preexec_fn=_as_nobody)
            assert other.returncode == 3, other.stderr
            assert "no Zenoh peer is connected" in other.stderr
            raw_connect = [py, "-c", "import socket, sys; s = socket.socket(socket.AF_UNIX)\n"
                           f"try: s.connect({str(sock)!r})\nexcept PermissionError as e: "
                           "print(e.errno); sys.exit(0)\nsys.exit(1)"]
            raw = subprocess.run(raw_connect, capture_output=True, text=True, timeout=30,
                                 preexec_fn=_as_nobody)
            assert raw.returncode == 0 and raw.stdout.strip() == "13", raw  # EACCES

            # ... then, where the directory is traversable, by the 0600 socket
            run.chmod(0o711)
            other = _holofc(["cmd", "status", "--timeout", "1"], nenv, py,
                            preexec_fn=_as_nobody)
            assert other.returncode == 3, other.stderr
            raw = subprocess.run(raw_connect, capture_output=True, text=True, timeout=30,
                                 preexec_fn=_as_nobody)
            assert raw.returncode == 0 and raw.stdout.strip() == "13", raw

            # control: opened up by hand, the same process gets through, so what refused
            # it above was the permissions and nothing else
            sock.chmod(0o666)
            other = _holofc(["cmd", "status", "--timeout", "10"], nenv, py,
                            preexec_fn=_as_nobody)
            assert other.returncode == 0, other.stderr
            assert "state DISARMED" in other.stdout
        finally:
            idle_daemon.stop(daemon)
    finally:
        subprocess.run(["rm", "-rf", str(top)], check=False)


def test_unix_socket_connect_needs_write_permission(tmp_path):
    """What the design rests on (unix(7)): connecting to a stream socket needs write
    permission on it; a socket made by a process with umask 022 is 0755."""
    path = str(tmp_path / "s.sock")
    srv = socket.socket(socket.AF_UNIX)
    old = os.umask(0o022)
    try:
        srv.bind(path)
    finally:
        os.umask(old)
    srv.listen(1)
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o755
    srv.close()
