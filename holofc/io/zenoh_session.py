"""The process's Zenoh session: configuration, vehicle key expressions, hand-off to the loop.

One session per process (each session has its own Rust runtime and threads;
the daemon opens one and declares everything on it).

make_config() defaults to what needs no infrastructure and lets nobody else in:
peer mode, multicast and gossip scouting off (so nothing is discovered, or
exposed, beyond the endpoints named), listening on a Unix socket in the run
directory (local_endpoint(): unixsock-stream/<run dir>/zenoh.sock, the directory
0700 and the socket 0600, both owned by this user: another user's process cannot
connect, the kernel refuses it, tests/test_local_only.py), or connecting to given
endpoints. The daemon listens there; the emulator and the ground tools connect there
by default. A deployment passes config_file (see deploy/zenoh-onboard.json5: TLS,
user/password, access control), and TCP is asked for by name (tcp/127.0.0.1:7447).

The run directory: $HOLOFC_RUN_DIR, else $RUNTIME_DIRECTORY (systemd's
RuntimeDirectory=), else $XDG_RUNTIME_DIR/holofc, else /run/user/<uid>/holofc when
that user runtime directory exists, else /tmp/holofc-<uid>. An existing directory
that is not ours, is a symlink or is open to others is refused with a message.

Threads. Zenoh calls subscriber and queryable callbacks on its own threads.
The control loop must neither wait for them nor be woken by every sample:

- LatestSlot (mocap pose at 200 Hz, anything where only the newest value
  matters): the Zenoh thread stores one tuple (payload, t_ns, seq) by a single
  reference assignment, which is atomic under the GIL. The tick reads it when
  it wants. No lock (a Zenoh thread preempted while holding one would stall
  the tick), no loop wake-up per sample, no queue growing when the loop is busy;
  overwritten samples are counted from the sequence numbers.
  The Zenoh thread holds the GIL while the callback runs: keep decode short,
  and give Zenoh's threads SCHED_FIFO below the loop's (holofc.io.rt), or a
  preempted Zenoh thread holding the GIL stalls the loop for milliseconds.
- LoopInbox (parameter changes, commands, queries: every one matters, in
  order, rarely): the Zenoh thread calls loop.call_soon_threadsafe(handler,
  item), so the handler runs on the loop between ticks, where it may touch
  the controller's state without locks. Bounded: past max_pending items not
  yet handled, new ones are dropped and counted (a flood cannot grow memory
  or starve the tick). A Query object passed this way stays alive until the
  handler replies (or drops it), which is what ends the query for the getter.
"""

from __future__ import annotations

import asyncio
import itertools
import json
import os
import stat
import tempfile
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import zenoh

DEFAULT_PORT = 7447
KEY_ROOT = "holofc"
LOCAL_SOCKET_NAME = "zenoh.sock"
UNIXSOCK = "unixsock-stream/"
_SUN_PATH_MAX = 107           # sockaddr_un.sun_path, less its NUL
_FORBIDDEN_IN_NAME = set("/*$#?@ ")
_log_initialised = False


def _as_list(endpoints: str | Iterable[str] | None) -> list[str]:
    if endpoints is None:
        return []
    if isinstance(endpoints, str):
        return [endpoints]
    return list(endpoints)


class LocalTransportError(OSError):
    """The run directory or its socket cannot be made private (message says why)."""


def run_dir(environ: Mapping[str, str] | None = None) -> Path:
    """Where the local socket lives (module doc); not created here."""
    env = os.environ if environ is None else environ
    for var, sub in (("HOLOFC_RUN_DIR", ""), ("RUNTIME_DIRECTORY", ""),
                     ("XDG_RUNTIME_DIR", "holofc")):
        v = env.get(var)
        if v:
            # systemd may give several RuntimeDirectory= paths separated by ':'
            first = v.split(":")[0] if var == "RUNTIME_DIRECTORY" else v
            return Path(first) / sub if sub else Path(first)
    uid = os.geteuid()
    user_rt = Path(f"/run/user/{uid}")
    if user_rt.is_dir():
        return user_rt / "holofc"
    return Path(tempfile.gettempdir()) / f"holofc-{uid}"


def ensure_private_dir(path: Path) -> Path:
    """path as a directory of this user's only (created 0700); LocalTransportError if it
    exists and is a symlink, not a directory, someone else's, or open to group/others."""
    try:
        path.mkdir(mode=0o700, parents=True, exist_ok=True)
        st = os.lstat(path)
    except OSError as exc:
        raise LocalTransportError(f"run directory {path}: {exc.strerror or exc}") from None
    if stat.S_ISLNK(st.st_mode) or not stat.S_ISDIR(st.st_mode):
        raise LocalTransportError(f"run directory {path}: not a directory (or a symlink)")
    if st.st_uid != os.geteuid():
        raise LocalTransportError(f"run directory {path} belongs to uid {st.st_uid}, not to "
                                  f"this user (uid {os.geteuid()}): set HOLOFC_RUN_DIR")
    if st.st_mode & 0o077:
        raise LocalTransportError(f"run directory {path} is open to others (mode "
                                  f"{stat.S_IMODE(st.st_mode):04o}): chmod 700 {path}")
    return path


def local_endpoint(directory: str | Path | None = None, name: str = LOCAL_SOCKET_NAME,
                   create: bool = True) -> str:
    """unixsock-stream/<dir>/<name>: the default, same-user-only transport (module doc).
    create: make the directory private first (the listening side; connecting needs it
    to exist)."""
    d = Path(directory) if directory is not None else run_dir()
    if create:
        ensure_private_dir(d)
    path = str((d / name).absolute())
    if len(path.encode()) > _SUN_PATH_MAX:
        raise LocalTransportError(f"socket path {path} is {len(path.encode())} bytes, a Unix "
                                  f"socket path has at most {_SUN_PATH_MAX}: set "
                                  "HOLOFC_RUN_DIR to a shorter directory")
    return UNIXSOCK + path


def unix_socket_paths(endpoints: Iterable[str]) -> list[str]:
    """The socket paths of the unixsock-stream endpoints among endpoints."""
    out = []
    for ep in endpoints:
        if ep.startswith(UNIXSOCK):
            out.append(ep[len(UNIXSOCK):].split("#", 1)[0])
    return out


def restrict_sockets(conf: zenoh.Config) -> list[str]:
    """chmod 0600 the Unix sockets conf listens on (after the session opened): on top
    of the private directory, so that a socket in a shared directory is ours only too."""
    try:
        listen = json.loads(conf.get_json("listen/endpoints"))
    except (ValueError, TypeError, zenoh.ZError):
        return []
    if isinstance(listen, dict):  # per-mode form {"peer": [...], ...}
        listen = [e for v in listen.values() if isinstance(v, list) for e in v]
    done = []
    for path in unix_socket_paths(e for e in listen if isinstance(e, str)):
        try:
            os.chmod(path, 0o600)
            done.append(path)
        except OSError as exc:
            raise LocalTransportError(f"cannot make {path} private: {exc.strerror}") from None
    return done


def make_config(mode: str | None = "peer",
                listen: str | Iterable[str] | None = None,
                connect: str | Iterable[str] | None = None,
                scouting: bool | None = False,
                extra_json5: Mapping[str, Any] | None = None,
                config_file: str | None = None) -> zenoh.Config:
    """A zenoh.Config; raises zenoh.ZError naming the bad field on invalid values.

    Without config_file: mode (default "peer"), scouting off, and listen
    defaulting to local_endpoint() (the private Unix socket, module doc) when
    nothing is given to connect to, or to nothing at all when connect is given
    (zenoh's own default would listen on every interface). With config_file, the
    file is the base and only the arguments that are not None override it (pass
    mode=None, scouting=None to keep the file's).

    extra_json5 maps config paths to Python values, each inserted as JSON,
    e.g. {"transport/auth/usrpwd/user": "ground"}; applied last.
    """
    if config_file is not None:
        conf = zenoh.Config.from_file(config_file)
    else:
        conf = zenoh.Config()
        if listen is None:
            listen = [] if connect else [local_endpoint()]
    if mode is not None:
        conf.insert_json5("mode", json.dumps(mode))
    if listen is not None:
        conf.insert_json5("listen/endpoints", json.dumps(_as_list(listen)))
    if connect is not None:
        conf.insert_json5("connect/endpoints", json.dumps(_as_list(connect)))
    if scouting is not None:
        conf.insert_json5("scouting/multicast/enabled", json.dumps(bool(scouting)))
        conf.insert_json5("scouting/gossip/enabled", json.dumps(bool(scouting)))
    for key, value in (extra_json5 or {}).items():
        conf.insert_json5(key, json.dumps(value))
    return conf


#: Zenoh's thread pools in the daemon's process (its ZENOH_RUNTIME unless the environment
#: sets one): one Tokio worker, rx-0, for every pool (tx, app, acc, net handed over to
#: rx), where Zenoh's defaults make six threads (rx-0, rx-1, tx-0, acc-0, net-0, app-0).
#: The daemon has one peer and ~200 poses a second in, 50 telemetry puts out: more
#: workers only hand each message from one to the next (a futex wake-up and a context
#: switch each). The subscribers' callbacks stay indirect (zenoh-python's own Python
#: thread), so rx-0 never waits for the GIL; run on rx-0 itself (indirect=False) they
#: cost it ~65 us of CPU a tick more (a Python thread state made for every sample).
#: Measured (`holofc demo --json --shared-machine`, process / core step, load 5-11):
#: Zenoh's defaults 3.71x, 3.41x; rx, tx, app with one worker each 3.07x (3.42x, 3.33x
#: with the log at zstd -1); this 3.03x and in the commit (issue 22).
DAEMON_ZENOH_RUNTIME = ("(rx: (worker_threads: 1), tx: (handover: rx), app: (handover: rx), "
                        "acc: (handover: rx), net: (handover: rx))")


def open_session(conf: zenoh.Config, log_level: str = "error") -> zenoh.Session:
    """zenoh.open with Zenoh's own logging routed once (RUST_LOG overrides log_level); the
    Unix sockets it listens on made 0600 (restrict_sockets)."""
    global _log_initialised
    if not _log_initialised:
        zenoh.init_log_from_env_or(log_level)
        _log_initialised = True
    session = zenoh.open(conf)
    try:
        restrict_sockets(conf)
    except LocalTransportError:
        session.close()
        raise
    return session


@dataclass(frozen=True)
class VehicleKeys:
    """Key expressions of one vehicle, all under holofc/<vehicle>/."""

    vehicle: str

    @property
    def root(self) -> str:
        return f"{KEY_ROOT}/{self.vehicle}"

    @property
    def mocap_pose(self) -> str:
        return f"{self.root}/mocap/pose"

    @property
    def telemetry_prefix(self) -> str:
        return f"{self.root}/telemetry"

    @property
    def telemetry_all(self) -> str:
        return f"{self.root}/telemetry/**"

    def telemetry(self, name: str) -> str:
        return f"{self.root}/telemetry/{_check_name(name)}"

    @property
    def param_prefix(self) -> str:
        return f"{self.root}/param"

    @property
    def param(self) -> str:
        """Everything a parameter subscriber/queryable serves: holofc/<vehicle>/param/**."""
        return f"{self.root}/param/**"

    def param_key(self, name: str) -> str:
        return f"{self.root}/param/{_check_name(name)}"

    @property
    def cmd_prefix(self) -> str:
        return f"{self.root}/cmd"

    @property
    def cmd_all(self) -> str:
        return f"{self.root}/cmd/**"

    def cmd(self, name: str) -> str:
        return f"{self.root}/cmd/{_check_name(name)}"


def ros2_name(name: str) -> str:
    """name as a ROS 2 name token (letters, digits, '_'; not starting with a digit)."""
    out = "".join(c if c.isascii() and (c.isalnum() or c == "_") else "_" for c in name)
    return out if out and not out[0].isdigit() else f"_{out}"


def _check_name(name: str, what: str = "key name") -> str:
    if not name or set(name) & _FORBIDDEN_IN_NAME or name.startswith("."):
        raise ValueError(f"{what} {name!r}: must be non-empty, without / * $ # ? @ or spaces")
    return name


def keys(vehicle: str) -> VehicleKeys:
    """Key expressions for vehicle (a single chunk: no '/', no wildcards)."""
    return VehicleKeys(_check_name(vehicle, "vehicle name"))


class LatestSlot:
    """Newest-value hand-off from Zenoh threads to the loop (see module doc).

    Use the instance as the subscriber callback:
        slot = LatestSlot(); session.declare_subscriber(k.mocap_pose, slot)
    and in the tick: item = slot.take() -> (payload, t_ns, seq) or None if
    nothing new since the last take.
    """

    __slots__ = ("_latest", "_seq", "_last_taken_seq", "overwritten", "_decode")

    def __init__(self, decode: Callable[[bytes], Any] | None = None):
        # decode runs on the Zenoh thread (off the tick): keep it pure and short.
        self._decode = decode
        self._latest: tuple[Any, int, int] | None = None
        self._seq = itertools.count(1)  # next() on a count is atomic in CPython
        self._last_taken_seq = 0
        self.overwritten = 0  # samples replaced before the loop took them

    def __call__(self, sample: zenoh.Sample) -> None:
        t_ns = time.monotonic_ns()
        payload = sample.payload.to_bytes()
        if self._decode is not None:
            try:
                payload = self._decode(payload)
            except Exception:  # a malformed sample must not kill Zenoh's thread
                return
        self._latest = (payload, t_ns, next(self._seq))

    def put(self, payload: Any, t_ns: int | None = None) -> None:
        """Store a value directly (tests, emulators in the same process)."""
        self._latest = (payload, time.monotonic_ns() if t_ns is None else t_ns,
                        next(self._seq))

    def peek(self) -> tuple[Any, int, int] | None:
        return self._latest

    def take(self) -> tuple[Any, int, int] | None:
        latest = self._latest  # one read: the tuple is never half-written
        if latest is None or latest[2] == self._last_taken_seq:
            return None
        self.overwritten += latest[2] - self._last_taken_seq - 1
        self._last_taken_seq = latest[2]
        return latest


class LoopInbox:
    """Every-item hand-off from Zenoh threads to handler(item) on the loop (see module doc).

    convert(obj) runs on the Zenoh thread (default: a Sample becomes
    (key, payload_bytes, t_ns); a Query is passed as it is).
    """

    def __init__(self, loop: asyncio.AbstractEventLoop, handler: Callable[[Any], None], *,
                 max_pending: int = 256, convert: Callable[[Any], Any] | None = None):
        self._loop = loop
        self._handler = handler
        self._convert = convert if convert is not None else _default_convert
        self.max_pending = max_pending
        self._enqueued = itertools.count(1)
        self._n_enqueued = 0
        self.handled = 0
        self._dropped = itertools.count(1)
        self.dropped = 0  # full inbox or failed convert
        self.loop_closed_drops = 0

    @property
    def pending(self) -> int:
        return self._n_enqueued - self.handled

    def __call__(self, obj: Any) -> None:
        if self._n_enqueued - self.handled >= self.max_pending:
            self.dropped = next(self._dropped)
            return
        try:
            item = self._convert(obj)
        except Exception:  # a malformed item must not kill Zenoh's thread
            self.dropped = next(self._dropped)
            return
        self._n_enqueued = next(self._enqueued)
        try:
            self._loop.call_soon_threadsafe(self._run, item)
        except RuntimeError:  # loop closed: shutting down
            self.loop_closed_drops += 1

    def _run(self, item: Any) -> None:
        self.handled += 1
        self._handler(item)


def listening_locators(session: zenoh.Session, timeout_s: float = 1.0) -> list[str]:
    """Endpoints this session actually listens on (e.g. after listening on port 0).

    Reads the session's own admin space, so the config must have
    {"adminspace/enabled": True}; blocking up to timeout_s: start-up only.
    """
    zid = str(session.zid())
    for reply in session.get(f"@/{zid}/*", timeout=timeout_s):
        if reply.ok is None:
            continue
        try:
            info = json.loads(reply.ok.payload.to_bytes())
        except ValueError:
            continue
        if isinstance(info, dict) and "locators" in info:
            return list(info["locators"])
    return []


def _default_convert(obj: Any) -> Any:
    if isinstance(obj, zenoh.Sample):
        return (str(obj.key_expr), obj.payload.to_bytes(), time.monotonic_ns())
    return obj


# -- encodings and ROS 2 ------------------------------------------------------------------

#: what holofc's JSON puts and replies say they carry (generic Zenoh tools read it)
JSON = zenoh.Encoding.APPLICATION_JSON


def cdr_encoding(type_name: str) -> zenoh.Encoding:
    """application/cdr;<pkg/msg/Name> (rmw_zenoh itself sets none and reads none)."""
    return zenoh.Encoding.APPLICATION_CDR.with_schema(type_name)


class Ros2Node:
    """A ROS 2 node as rmw_zenoh shows one (holofc.protocol.ros2): liveliness tokens for
    the node and each of its publishers and subscriptions, so `ros2 node list` and `ros2
    topic list` see them, and samples with rmw_zenoh's attachment. Close it before the
    session."""

    def __init__(self, session: zenoh.Session, node: str, domain_id: int = 0,
                 namespace: str = "/"):
        from holofc.protocol import ros2

        self._ros2 = ros2
        self.session = session
        self.node, self.domain_id, self.namespace = node, domain_id, namespace
        self.zid = str(session.zid())
        self._ids = itertools.count(1)
        self._decls: list = []
        self._decls.append(session.liveliness().declare_token(
            ros2.liveliness_node(domain_id, self.zid, 0, node, namespace)))

    def publisher(self, topic: str, typ) -> Ros2Publisher:
        ros2 = self._ros2
        token = ros2.liveliness_publisher(self.domain_id, self.zid, 0, next(self._ids),
                                          self.node, topic, typ, self.namespace)
        pub = self.session.declare_publisher(
            ros2.topic_key(self.domain_id, topic, typ), encoding=cdr_encoding(typ.name),
            congestion_control=zenoh.CongestionControl.DROP)
        self._decls += [pub, self.session.liveliness().declare_token(token)]
        return Ros2Publisher(pub, ros2.gid(token), ros2.attachment)

    def subscriber(self, topic: str, typ, callback: Callable) -> Any:
        """Samples of topic with any type hash (another message version still arrives;
        its bytes are checked by the decoder)."""
        ros2 = self._ros2
        token = ros2.liveliness_subscriber(self.domain_id, self.zid, 0, next(self._ids),
                                           self.node, topic, typ, self.namespace)
        sub = self.session.declare_subscriber(
            ros2.topic_key_any_hash(self.domain_id, topic, typ), callback)
        self._decls += [sub, self.session.liveliness().declare_token(token)]
        return sub

    def close(self) -> None:
        for d in reversed(self._decls):
            try:
                d.undeclare()
            except Exception:  # noqa: BLE001 - the session is closing already
                pass
        self._decls = []


class Ros2Publisher:
    """put(cdr) with rmw_zenoh's attachment (sequence number from 1, wall-clock ns, GID)."""

    __slots__ = ("_pub", "gid", "_attachment", "seq")

    def __init__(self, pub, gid: bytes, attachment: Callable):
        self._pub, self.gid, self._attachment, self.seq = pub, gid, attachment, 0

    def put(self, cdr: bytes) -> None:
        self.seq += 1
        self._pub.put(cdr, attachment=self._attachment(self.seq, time.time_ns(), self.gid))
