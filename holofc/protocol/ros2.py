"""ROS 2 messages without ROS: CDR bytes, msg definitions and rmw_zenoh's key expressions.

What a ROS 2 node running rmw_zenoh puts on Zenoh, written once here (docs/zenoh_api.md,
"ROS 2"), so the daemon can take mocap from a ROS 2 topic and publish its pose, transforms
and state as ROS 2 topics, and the flight log can carry the same messages:

- payload: CDR (XCDR1, little endian), the 4-byte encapsulation header 00 01 00 00 and
  then each primitive aligned to its size counted from the end of the header; strings as
  uint32 length (with the NUL), bytes, NUL; sequences as uint32 count, elements.
- topic key: ``<domain_id>/<topic without its leading and trailing />/<dds type>/<hash>``,
  dds type ``pkg::msg::dds_::Name_``, hash the type's RIHS01 (REP 2011);
- attachment of each put (33 bytes): int64 sequence number (from 1), int64 source
  timestamp (ns since the UNIX epoch), 0x10, 16-byte publisher GID;
- liveliness tokens ``@ros2_lv/<domain>/<zid>/<nid>/<eid>/<NN|MP|MS>/<enclave>/<ns>/<node>
  [/<topic>/<type>/<hash>/<qos>]`` with every '/' in a name written '%': what `ros2 topic
  list` discovers.

tests/test_ros2.py checks every byte layout and hash against the rosbags package (a
well-kept pure-Python CDR implementation with the ROS 2 Jazzy message definitions).

Pure: no Zenoh, no clock. Decoding refuses anything doubtful with Ros2DecodeError naming
the problem, so what reaches the estimator is what holofc.protocol.mocap would let through.
"""

from __future__ import annotations

import hashlib
import math
import struct
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from holofc.protocol.mocap import QUAT_NORM_TOL, MocapDecodeError, MocapPose

__all__ = [
    "CDR_LE", "POSE_STAMPED", "TF_MESSAGE", "DIAGNOSTIC_STATUS", "MSG_TYPES", "Ros2DecodeError",
    "Ros2Type", "CdrWriter", "encode_pose_stamped", "decode_pose_stamped", "mocap_from_cdr",
    "encode_tf_message", "encode_diagnostic_status", "topic_key", "topic_key_any_hash",
    "attachment", "decode_attachment", "liveliness_node", "liveliness_publisher",
    "liveliness_subscriber", "gid", "quat_from_rpy", "quat_mul", "quat_about_x", "quat_about_z",
    "stamp", "TFBuilder", "PoseBuilder", "frame_prefix",
]

CDR_LE = b"\x00\x01\x00\x00"
MAX_FRAME_ID = 256          # longest frame_id a decoder accepts (bytes)


class Ros2DecodeError(MocapDecodeError):
    """A CDR payload that does not decode (message says why). A MocapDecodeError, so the
    mocap input counts it with the other refused poses."""


@dataclass(frozen=True)
class Ros2Type:
    """A ROS 2 message type: its name, RIHS01 type hash and msg definition (as MCAP's
    ros2msg schema encoding wants it: the type's own text, then each dependency after a
    line of 80 '=' and 'MSG: pkg/Name')."""

    name: str       # pkg/msg/Name
    hash: str       # RIHS01_<64 hex>
    definition: str

    @property
    def dds_name(self) -> str:
        """pkg::msg::dds_::Name_ (rmw_zenoh's key chunk)."""
        pkg, kind, name = self.name.split("/")
        return f"{pkg}::{kind}::dds_::{name}_"

    @property
    def schema_name(self) -> str:
        """pkg/msg/Name: the MCAP schema name (Foxglove and mcap-ros2-support read it)."""
        return self.name


_SEP = "\n" + "=" * 80 + "\n"
_TIME = "int32 sec\nuint32 nanosec\n"
_HEADER = "builtin_interfaces/Time stamp\nstring frame_id\n"
_POINT = "float64 x\nfloat64 y\nfloat64 z\n"
_QUAT = "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n"
_POSE = "Point position\nQuaternion orientation\n"


def _deps(*items: tuple[str, str]) -> str:
    return "".join(f"{_SEP}MSG: {name}\n{text}" for name, text in items)


#: The hashes are what `rosbags` computes for ROS 2 Jazzy (REP 2011); tests/test_ros2.py
#: recomputes them, and std_msgs/msg/String's matches rmw_zenoh's design document.
POSE_STAMPED = Ros2Type(
    "geometry_msgs/msg/PoseStamped",
    "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8",
    "std_msgs/Header header\nPose pose\n" + _deps(
        ("std_msgs/Header", _HEADER), ("builtin_interfaces/Time", _TIME),
        ("geometry_msgs/Pose", _POSE), ("geometry_msgs/Point", _POINT),
        ("geometry_msgs/Quaternion", _QUAT)))
TF_MESSAGE = Ros2Type(
    "tf2_msgs/msg/TFMessage",
    "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087",
    "geometry_msgs/TransformStamped[] transforms\n" + _deps(
        ("geometry_msgs/TransformStamped",
         "std_msgs/Header header\nstring child_frame_id\nTransform transform\n"),
        ("std_msgs/Header", _HEADER), ("builtin_interfaces/Time", _TIME),
        ("geometry_msgs/Transform", "Vector3 translation\nQuaternion rotation\n"),
        ("geometry_msgs/Vector3", _POINT), ("geometry_msgs/Quaternion", _QUAT)))
DIAGNOSTIC_STATUS = Ros2Type(
    "diagnostic_msgs/msg/DiagnosticStatus",
    "RIHS01_b0e3e692ea2d54a8af2f4ef1930e81556a2db55216b771f8a7d2724ed47bf0e4",
    "byte OK=0\nbyte WARN=1\nbyte ERROR=2\nbyte STALE=3\nbyte level\nstring name\n"
    "string message\nstring hardware_id\nKeyValue[] values\n"
    + _deps(("diagnostic_msgs/KeyValue", "string key\nstring value\n")))
MSG_TYPES = {t.name: t for t in (POSE_STAMPED, TF_MESSAGE, DIAGNOSTIC_STATUS)}


# -- CDR ----------------------------------------------------------------------------------


class CdrWriter:
    """XCDR1 little endian, alignment counted from the end of the encapsulation header."""

    __slots__ = ("buf",)

    def __init__(self) -> None:
        self.buf = bytearray(CDR_LE)

    def _align(self, n: int) -> None:
        r = (len(self.buf) - 4) % n
        if r:
            self.buf += bytes(n - r)

    def u8(self, v: int) -> None:
        self.buf += struct.pack("<B", v)

    def i32(self, v: int) -> None:
        self._align(4)
        self.buf += struct.pack("<i", v)

    def u32(self, v: int) -> None:
        self._align(4)
        self.buf += struct.pack("<I", v)

    def f64s(self, *vs: float) -> None:
        self._align(8)
        self.buf += struct.pack(f"<{len(vs)}d", *vs)

    def string(self, s: str) -> None:
        raw = s.encode()
        self.u32(len(raw) + 1)
        self.buf += raw + b"\x00"

    def stamp(self, sec: int, nanosec: int) -> None:
        self.i32(sec)
        self.u32(nanosec)

    def bytes(self) -> bytes:
        return bytes(self.buf)


def stamp(t_ns: int) -> tuple[int, int]:
    """builtin_interfaces/Time (sec, nanosec) of a time in ns (int32 seconds: 1901-2038)."""
    sec, nsec = divmod(int(t_ns), 1_000_000_000)
    if not -(2 ** 31) <= sec < 2 ** 31:
        raise ValueError(f"time {t_ns} ns does not fit builtin_interfaces/Time (int32 s)")
    return sec, nsec


def encode_pose_stamped(t_ns: int, frame_id: str, p: Sequence[float],
                        q_xyzw: Sequence[float]) -> bytes:
    """geometry_msgs/msg/PoseStamped; q in ROS order (x, y, z, w)."""
    w = CdrWriter()
    w.stamp(*stamp(t_ns))
    w.string(frame_id)
    w.f64s(*p, *q_xyzw)
    return w.bytes()


def encode_tf_message(transforms: Iterable[tuple[int, str, str, Sequence[float],
                                                 Sequence[float]]]) -> bytes:
    """tf2_msgs/msg/TFMessage of (t_ns, parent frame, child frame, translation, q xyzw)."""
    items = list(transforms)
    w = CdrWriter()
    w.u32(len(items))
    for t_ns, parent, child, tr, q in items:
        w.stamp(*stamp(t_ns))
        w.string(parent)
        w.string(child)
        w.f64s(*tr, *q)
    return w.bytes()


def encode_diagnostic_status(level: int, name: str, message: str, hardware_id: str,
                             values: Iterable[tuple[str, str]]) -> bytes:
    """diagnostic_msgs/msg/DiagnosticStatus (level 0 OK, 1 WARN, 2 ERROR, 3 STALE)."""
    items = list(values)
    w = CdrWriter()
    w.u8(level)
    w.string(name)
    w.string(message)
    w.string(hardware_id)
    w.u32(len(items))
    for k, v in items:
        w.string(k)
        w.string(v)
    return w.bytes()


class _Reader:
    __slots__ = ("d", "i")

    def __init__(self, data: bytes) -> None:
        self.d, self.i = data, 4

    def _need(self, n: int, what: str) -> None:
        if self.i + n > len(self.d):
            raise Ros2DecodeError(f"CDR payload of {len(self.d)} bytes ends inside {what}")

    def align(self, n: int) -> None:
        r = (self.i - 4) % n
        if r:
            self.i += n - r

    def unpack(self, fmt: struct.Struct, align: int, what: str) -> tuple:
        self.align(align)
        self._need(fmt.size, what)
        v = fmt.unpack_from(self.d, self.i)
        self.i += fmt.size
        return v

    def string(self, what: str) -> str:
        (n,) = self.unpack(_U32, 4, what)
        if n == 0 or n > MAX_FRAME_ID + 1:
            raise Ros2DecodeError(f"{what}: string length {n} (1..{MAX_FRAME_ID + 1} with the "
                                  "NUL)")
        self._need(n, what)
        raw = self.d[self.i:self.i + n]
        self.i += n
        if raw[-1] != 0:
            raise Ros2DecodeError(f"{what}: string without its NUL")
        try:
            return raw[:-1].decode()
        except UnicodeDecodeError:
            raise Ros2DecodeError(f"{what}: not UTF-8") from None

    def end(self, what: str) -> None:
        rest = self.d[self.i:]
        if len(rest) > 7 or any(rest):
            raise Ros2DecodeError(f"{what}: {len(rest)} bytes after the message")


_U32 = struct.Struct("<I")
_STAMP = struct.Struct("<iI")
_POSE7 = struct.Struct("<7d")


def decode_pose_stamped(data: bytes | bytearray | memoryview
                        ) -> tuple[int, int, str, tuple[float, ...], tuple[float, ...]]:
    """(sec, nanosec, frame_id, position, q xyzw) of a CDR geometry_msgs/msg/PoseStamped."""
    data = bytes(data)
    if len(data) < 4 or data[:4] != CDR_LE:
        raise Ros2DecodeError(f"not a little-endian CDR payload (header "
                              f"{data[:4].hex() or 'empty'}, expected 00010000)")
    r = _Reader(data)
    sec, nsec = r.unpack(_STAMP, 4, "PoseStamped header.stamp")
    frame = r.string("PoseStamped header.frame_id")
    v = r.unpack(_POSE7, 8, "PoseStamped pose")
    r.end("PoseStamped")
    if nsec >= 1_000_000_000:
        raise Ros2DecodeError(f"PoseStamped header.stamp.nanosec = {nsec} >= 1e9")
    return sec, nsec, frame, v[:3], v[3:]


def mocap_from_cdr(data: bytes | bytearray | memoryview) -> MocapPose:
    """A mocap sample from a ROS 2 PoseStamped (e.g. vrpn_mocap, mocap4ros2 over rmw_zenoh).

    The pose is in holofc's world frame W (the frame the 44-byte pose uses); frame_id is
    not interpreted. The capture time is header.stamp (the sender's clock: the mocap input
    maps it onto ours as it does for the 44-byte pose). A PoseStamped carries no sequence
    number and no tracking flag: seq is the stamp in microseconds (low 32 bits), so a
    repeated sample is refused as a duplicate; an all-zero quaternion means tracking lost
    (valid False); any other quaternion must be of unit norm, as in holofc.protocol.mocap.
    """
    sec, nsec, _frame, p, (qx, qy, qz, qw) = decode_pose_stamped(data)
    if not all(math.isfinite(x) for x in (*p, qx, qy, qz, qw)):
        raise Ros2DecodeError("PoseStamped has non-finite position or orientation")
    t_ns = sec * 1_000_000_000 + nsec
    if qx == qy == qz == qw == 0.0:
        return MocapPose((t_ns // 1000) & 0xFFFF_FFFF, t_ns, (p[0], p[1], p[2]),
                         (1.0, 0.0, 0.0, 0.0), False)
    err = abs(math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw) - 1.0)
    if err > QUAT_NORM_TOL:
        raise Ros2DecodeError(f"PoseStamped orientation norm off by {err:.3g} > "
                              f"{QUAT_NORM_TOL}")
    return MocapPose((t_ns // 1000) & 0xFFFF_FFFF, t_ns, (p[0], p[1], p[2]), (qw, qx, qy, qz))


# -- rmw_zenoh ---------------------------------------------------------------------------


def _topic_chunk(topic: str) -> str:
    if not topic.startswith("/") or topic.endswith("/") or "//" in topic or len(topic) < 2:
        raise ValueError(f"ROS 2 topic {topic!r}: must be absolute, e.g. /holofc/holo1/pose")
    bad = set(topic) & set("*$#?@ ")
    if bad:
        raise ValueError(f"ROS 2 topic {topic!r}: {''.join(sorted(bad))!r} not allowed")
    return topic[1:]


def _domain(domain_id: int) -> int:
    if isinstance(domain_id, bool) or not isinstance(domain_id, int) or not 0 <= domain_id <= 232:
        raise ValueError(f"ROS_DOMAIN_ID {domain_id!r}: an integer in [0, 232]")
    return domain_id


def topic_key(domain_id: int, topic: str, typ: Ros2Type) -> str:
    """The Zenoh key rmw_zenoh puts a topic's samples on."""
    return f"{_domain(domain_id)}/{_topic_chunk(topic)}/{typ.dds_name}/{typ.hash}"


def topic_key_any_hash(domain_id: int, topic: str, typ: Ros2Type) -> str:
    """The same with any type hash (a publisher built from another message version, or a
    distribution without hashes): what a subscriber declares."""
    return f"{_domain(domain_id)}/{_topic_chunk(topic)}/{typ.dds_name}/*"


_ATTACHMENT = struct.Struct("<qqB16s")


def attachment(seq: int, source_timestamp_ns: int, publisher_gid: bytes) -> bytes:
    """rmw_zenoh's 33-byte sample attachment (rmw_zenoh drops samples without one)."""
    if len(publisher_gid) != 16:
        raise ValueError(f"GID is {len(publisher_gid)} bytes, expected 16")
    return _ATTACHMENT.pack(seq, source_timestamp_ns, 16, publisher_gid)


def decode_attachment(data: bytes) -> tuple[int, int, bytes]:
    """(sequence number, source timestamp ns, GID) of an rmw_zenoh attachment."""
    if len(data) != _ATTACHMENT.size:
        raise Ros2DecodeError(f"rmw_zenoh attachment is {len(data)} bytes, expected 33")
    seq, ts, n, g = _ATTACHMENT.unpack(data)
    if n != 16:
        raise Ros2DecodeError(f"rmw_zenoh attachment GID length {n}, expected 16")
    return seq, ts, g


def _mangle(name: str) -> str:
    return name.replace("/", "%")


#: QoS chunk of a token: reliable, volatile, keep last 10 (the other fields rmw defaults)
QOS_KEEP_LAST_10 = "::,10:,:,:,,"


def liveliness_node(domain_id: int, zid: str, node_id: int, node: str,
                    namespace: str = "/") -> str:
    """The token that makes a node visible to `ros2 node list`."""
    return (f"@ros2_lv/{_domain(domain_id)}/{zid}/{node_id}/{node_id}/NN/%/"
            f"{_mangle(namespace)}/{node}")


def _entity(kind: str, domain_id: int, zid: str, node_id: int, entity_id: int, node: str,
            topic: str, typ: Ros2Type, namespace: str, qos: str) -> str:
    _topic_chunk(topic)
    return (f"@ros2_lv/{_domain(domain_id)}/{zid}/{node_id}/{entity_id}/{kind}/%/"
            f"{_mangle(namespace)}/{node}/{_mangle(topic)}/{typ.dds_name}/{typ.hash}/{qos}")


def liveliness_publisher(domain_id: int, zid: str, node_id: int, entity_id: int, node: str,
                         topic: str, typ: Ros2Type, namespace: str = "/",
                         qos: str = QOS_KEEP_LAST_10) -> str:
    return _entity("MP", domain_id, zid, node_id, entity_id, node, topic, typ, namespace, qos)


def liveliness_subscriber(domain_id: int, zid: str, node_id: int, entity_id: int, node: str,
                          topic: str, typ: Ros2Type, namespace: str = "/",
                          qos: str = QOS_KEEP_LAST_10) -> str:
    return _entity("MS", domain_id, zid, node_id, entity_id, node, topic, typ, namespace, qos)


def gid(token: str) -> bytes:
    """A 16-byte publisher GID from its liveliness token (rmw_zenoh hashes the token with
    XXH3-128; any stable 16 bytes unique per publisher serve, BLAKE2b here)."""
    return hashlib.blake2b(token.encode(), digest_size=16).digest()


# -- quaternions (x, y, z, w as ROS orders them) -----------------------------------------


def quat_from_rpy(roll: float, pitch: float, yaw: float) -> tuple[float, float, float, float]:
    """q of R = R_z(yaw) R_y(pitch) R_x(roll) (the log's rpy order), as (x, y, z, w)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy)


def quat_mul(a: Sequence[float], b: Sequence[float]) -> tuple[float, float, float, float]:
    """a b (Hamilton product) of (x, y, z, w) quaternions."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return (aw * bx + ax * bw + ay * bz - az * by, aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw, aw * bw - ax * bx - ay * by - az * bz)


def quat_about_x(angle: float) -> tuple[float, float, float, float]:
    return (math.sin(angle / 2), 0.0, 0.0, math.cos(angle / 2))


def quat_about_z(angle: float) -> tuple[float, float, float, float]:
    return (0.0, 0.0, math.sin(angle / 2), math.cos(angle / 2))


def frame_prefix(vehicle: str) -> str:
    """The prefix of a vehicle's frame ids, "<vehicle>/" (tf's convention for several
    robots in one world: holo1/base_link, holo1/prop1; "world" is shared, the mocap's),
    so that two vehicles' /tf, live or in two logs opened together, do not collide. The
    name as a ROS 2 name token (holofc.io.zenoh_session.ros2_name's rule: letters, digits,
    '_', not starting with a digit); "" for no vehicle."""
    if not vehicle:
        return ""
    out = "".join(c if c.isascii() and (c.isalnum() or c == "_") else "_" for c in vehicle)
    return (out if not out[0].isdigit() else f"_{out}") + "/"


class PoseBuilder:
    """geometry_msgs/msg/PoseStamped in one fixed frame, as one struct pack (the same bytes
    as encode_pose_stamped: the daemon and the flight log build them at a low rate)."""

    def __init__(self, frame_id: str):
        raw = frame_id.encode() + b"\x00"
        size = 16 + len(raw)                 # header, stamp, string length, string
        pad = (-(size - 4)) % 8
        self._raw = raw
        self._struct = struct.Struct(f"<4siII{len(raw)}s{pad}x7d")
        # where the stamp and the 7 values are (the flight log's compiled scene fills them)
        self.offsets = (4, size + pad)

    def encode(self, t_ns: int, p: Sequence[float], q_xyzw: Sequence[float]) -> bytes:
        sec, nsec = divmod(int(t_ns), 1_000_000_000)
        return self._struct.pack(CDR_LE, sec, nsec, len(self._raw), self._raw, *p, *q_xyzw)


class TFBuilder:
    """The vehicle's transforms as one TFMessage: world -> body, body -> each propeller
    group (^B R_Pi = R_Z((i-1) pi/2) R_X(alpha_i) at ^B O_Pi = R_Z((i-1) pi/2) [L 0 0],
    holofc.model.geometry). One struct for the whole message (the frame names are fixed),
    so building it costs one pack: the daemon and the flight log call it at a low rate.
    """

    def __init__(self, arm_length_m: float, world: str = "world", body: str = "base_link",
                 prop: str = "prop{}", n: int = 4, prefix: str = ""):
        # the vehicle's own frames carry its prefix (frame_prefix), the world does not
        body = prefix + body
        self.frames = [world, body] + [prefix + prop.format(i + 1) for i in range(n)]
        self.n = n
        self.arm = [(arm_length_m * round(math.cos(i * math.pi / 2), 15),
                     arm_length_m * round(math.sin(i * math.pi / 2), 15)) for i in range(n)]
        self._psi = [quat_about_z(i * math.pi / 2) for i in range(n)]
        pairs = [(world, body)] + [(body, self.frames[2 + i]) for i in range(n)]
        self._strings = []
        fmt = ["<4sI"]                       # encapsulation header, sequence count
        size = 8
        #: per transform, where its stamp and its 7 values are (the flight log's compiled
        #: scene fills a template of this message)
        self.offsets: list[tuple[int, int]] = []

        def align(k: int) -> None:
            nonlocal size
            pad = (-(size - 4)) % k
            if pad:
                fmt.append(f"{pad}x")
                size += pad

        for parent, child in pairs:
            align(4)
            fmt.append("iI")                 # header.stamp
            stamp_at = size
            size += 8
            for name in (parent, child):     # header.frame_id, child_frame_id
                raw = name.encode() + b"\x00"
                align(4)
                fmt.append(f"I{len(raw)}s")
                self._strings.append(raw)
                size += 4 + len(raw)
            align(8)
            fmt.append("7d")                 # translation, rotation
            self.offsets.append((stamp_at, size))
            size += 56
        self._struct = struct.Struct("".join(fmt))
        self.size = self._struct.size

    def quats(self, rpy: Sequence[float], alpha: Sequence[float]) -> list:
        q_wb = quat_from_rpy(*rpy)
        return [q_wb] + [quat_mul(self._psi[i], quat_about_x(alpha[i])) for i in range(self.n)]

    def encode(self, t_ns: int, p_W: Sequence[float], rpy: Sequence[float],
               alpha: Sequence[float]) -> bytes:
        """TFMessage at t_ns: body at p_W with attitude rpy, groups tilted by alpha [rad]."""
        sec, nsec = divmod(int(t_ns), 1_000_000_000)
        qs = self.quats(rpy, alpha)
        vals: list = [CDR_LE, self.n + 1]
        s = self._strings
        vals += [sec, nsec, len(s[0]), s[0], len(s[1]), s[1], *p_W, *qs[0]]
        for i in range(self.n):
            a, b = s[2 + 2 * i], s[3 + 2 * i]
            x, y = self.arm[i]
            vals += [sec, nsec, len(a), a, len(b), b, x, y, 0.0, *qs[1 + i]]
        return self._struct.pack(*vals)
