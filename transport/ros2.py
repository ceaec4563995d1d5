"""ROS 2 over Zenoh: rmw_zenoh's wire format for ``cmd_vel`` (Twist) and ``odom`` (Odometry).

clusterspace drives ROS 2 robots without ROS installed: it speaks the format rmw_zenoh (the
ROS 2 middleware that runs on Zenoh) puts on the wire, and optionally zenoh-bridge-ros2dds's.
Everything here is pure functions; :class:`transport.roslink.RosLink` is the small
publisher/subscriber helper over a :class:`transport.bridge.Node` built on them.

Where the format comes from (rmw_zenoh, ``rmw_zenoh_cpp/src/detail/liveliness_utils.cpp``,
``TopicInfo`` and ``Entity``; ``attachment_helpers.cpp``; its graph tests; and ros-z, the
Rust rmw_zenoh-compatible client, ``ros-z/src/backend/rmw_zenoh.rs`` and ``attachment.rs``):

- **data key** ``<domain_id>/<topic without leading and trailing slash>/<DDS type
  name>/<RIHS01 type hash>``, e.g. ``0/robot1/cmd_vel/geometry_msgs::msg::dds_::Twist_/
  RIHS01_9c45...8d2a`` (:func:`data_key`);
- **payload** CDR little endian with its 4-byte encapsulation header ``00 01 00 00``
  (serialized by :mod:`rosbags`, never by hand);
- **attachment** (:func:`encode_attachment`) zenoh-ext serialization of ``int64`` sequence
  number, ``int64`` source timestamp (ns since the epoch), and the 16-byte GID as a sequence:
  its length as one LEB128 byte (16) then the bytes; all integers little endian;
- **graph tokens** (liveliness) ``@ros2_lv/<domain>/<zid>/<node id>/<entity id>/<kind>/
  <enclave>/<namespace>/<node name>[/<topic>/<type>/<hash>/<qos>]``: kind ``NN`` (node),
  ``MP`` (publisher), ``MS`` (subscription); every ``/`` inside a name becomes ``%`` and an
  empty enclave or namespace is ``%``; the QoS part is rmw_zenoh's ``qos_to_keyexpr`` with
  empty fields for defaults (reliable, volatile, keep-last depth 10): ``::,10:,:,:,,``.
  These tokens make ``ros2 node list``, ``ros2 topic list`` and ``ros2 topic info`` on the
  robot's side show the clusterspace node, its ``cmd_vel`` publisher and ``odom`` subscriber
  (:func:`liveliness_key`, :func:`node_liveliness_key`).

zenoh-bridge-ros2dds (``key_format="bridge"``) maps a ROS topic to the key of its name without
the leading slash, under an optional namespace prefix (its ``namespace`` setting), with the same
CDR payload, no attachment and no graph tokens (the bridge announces DDS entities itself).

Type hashes come from rosbags' ``hash_rihs01``; the tests hold them to the published values
:data:`TWIST_HASH` and :data:`ODOM_HASH` too.
"""

from __future__ import annotations

import functools
import hashlib
import math
import struct
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Final, Literal, TypeVar, get_args

from transport.exceptions import ConfigError, MessageError

__all__ = [
    "DEFAULT_QOS",
    "KEY_FORMATS",
    "ODOM",
    "ODOM_HASH",
    "TWIST",
    "TWIST_HASH",
    "Attachment",
    "KeyFormat",
    "Odometry",
    "Twist",
    "data_key",
    "dds_type_name",
    "decode_attachment",
    "decode_odometry",
    "decode_sample",
    "decode_twist",
    "encode_attachment",
    "encode_odometry",
    "encode_twist",
    "gid_of",
    "liveliness_key",
    "mangle",
    "node_liveliness_key",
    "qualified_topic",
    "type_hash",
]

#: ROS 2 type names of the two messages spoken here.
TWIST: Final = "geometry_msgs/msg/Twist"
ODOM: Final = "nav_msgs/msg/Odometry"
#: Their RIHS01 type hashes (ROS 2 Jazzy), as rmw_zenoh puts them in keys.
TWIST_HASH: Final = "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a"
ODOM_HASH: Final = "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0"
#: rmw_zenoh's QoS key part for the default profile (reliable, volatile, keep last 10).
DEFAULT_QOS: Final = "::,10:,:,:,,"

#: Which key format the topics use: rmw_zenoh's, or zenoh-bridge-ros2dds's.
KeyFormat = Literal["rmw_zenoh", "bridge"]
#: Allowed values of :data:`KeyFormat`.
KEY_FORMATS: Final[tuple[KeyFormat, ...]] = get_args(KeyFormat)

_GID_SIZE = 16
_ATTACHMENT = struct.Struct("<qqB16s")


@functools.cache
def _typestore() -> Any:
    """rosbags' ROS 2 Jazzy type store (imported on first use: rosbags is the ``ros2`` extra)."""
    try:
        from rosbags.typesys import Stores, get_typestore
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise ConfigError("ROS 2 bases need the rosbags package: pip install "
                          "'clusterspace[ros2]'") from exc
    return get_typestore(Stores.ROS2_JAZZY)


def type_hash(msgtype: str) -> str:
    """RIHS01 type hash of a ROS 2 message type (``"geometry_msgs/msg/Twist"``)."""
    try:
        return str(_typestore().hash_rihs01(msgtype))
    except KeyError:
        raise ConfigError(f"unknown ROS 2 message type {msgtype!r}") from None


def dds_type_name(msgtype: str) -> str:
    """The DDS type name rmw_zenoh uses: ``pkg/msg/Name`` -> ``pkg::msg::dds_::Name_``."""
    parts = msgtype.split("/")
    if len(parts) != 3 or not all(parts):
        raise ConfigError(f"expected a ROS 2 type pkg/msg/Name, got {msgtype!r}")
    pkg, kind, name = parts
    return f"{pkg}::{kind}::dds_::{name}_"


def _check_name(name: str, what: str) -> None:
    ok = name and all(ch.isalnum() or ch in "_/~{}" for ch in name) and "//" not in name
    if not ok or name[0].isdigit():
        raise ConfigError(f"{what}: not a valid ROS 2 name: {name!r}")


def qualified_topic(namespace: str, topic: str) -> str:
    """The fully qualified ROS name of ``topic`` in ``namespace`` (``"/robot1/cmd_vel"``); an
    absolute topic (leading ``/``) ignores the namespace."""
    _check_name(topic, "topic")
    if topic.startswith("/"):
        return topic.rstrip("/") or "/"
    ns = namespace.strip("/")
    if ns:
        _check_name(ns, "namespace")
    return f"/{ns}/{topic}".replace("//", "/").rstrip("/")


def mangle(name: str) -> str:
    """A ROS name as one key chunk of a graph token: every ``/`` becomes ``%``; empty -> ``%``."""
    return name.replace("/", "%") if name else "%"


def data_key(key_format: KeyFormat, domain_id: int, topic: str, msgtype: str,
             bridge_prefix: str = "") -> str:
    """The Zenoh key of a ROS 2 topic's samples.

    Parameters
    ----------
    key_format : {"rmw_zenoh", "bridge"}
    domain_id : int
        ROS_DOMAIN_ID (rmw_zenoh only).
    topic : str
        Fully qualified topic name (:func:`qualified_topic`).
    msgtype : str
        ROS 2 type name (rmw_zenoh only).
    bridge_prefix : str
        zenoh-bridge-ros2dds's namespace (bridge only; "" for none).
    """
    name = topic.strip("/")
    if key_format == "bridge":
        prefix = bridge_prefix.strip("/")
        return f"{prefix}/{name}" if prefix else name
    return f"{int(domain_id)}/{name}/{dds_type_name(msgtype)}/{type_hash(msgtype)}"


def node_liveliness_key(domain_id: int, zid: str, node_id: int, namespace: str,
                        node_name: str) -> str:
    """rmw_zenoh's graph token of a node (kind ``NN``; its entity id is its node id)."""
    ns = namespace if namespace not in ("", "/") else ""
    return (f"@ros2_lv/{int(domain_id)}/{zid}/{node_id}/{node_id}/NN/%/{mangle(ns)}/"
            f"{mangle(node_name)}")


def liveliness_key(domain_id: int, zid: str, node_id: int, entity_id: int,
                   kind: Literal["MP", "MS"], namespace: str, node_name: str, topic: str,
                   msgtype: str, qos: str = DEFAULT_QOS) -> str:
    """rmw_zenoh's graph token of a publisher (``MP``) or subscription (``MS``) of ``topic``
    (fully qualified) of type ``msgtype``, on node ``namespace``/``node_name``."""
    ns = namespace if namespace not in ("", "/") else ""
    return (f"@ros2_lv/{int(domain_id)}/{zid}/{node_id}/{entity_id}/{kind}/%/{mangle(ns)}/"
            f"{mangle(node_name)}/{mangle(topic)}/{dds_type_name(msgtype)}/"
            f"{type_hash(msgtype)}/{qos}")


# ------------------------------------------------------------------------------ attachment
@dataclass(frozen=True)
class Attachment:
    """rmw_zenoh's per-sample attachment.

    Attributes
    ----------
    seq : int
        Publisher's sequence number (from 1).
    stamp_ns : int
        Source timestamp (ns since the epoch).
    gid : bytes
        The publisher's 16-byte GID.
    """

    seq: int
    stamp_ns: int
    gid: bytes


def encode_attachment(seq: int, stamp_ns: int, gid: bytes) -> bytes:
    """Bytes of an rmw_zenoh attachment: int64 LE ``seq``, int64 LE ``stamp_ns``, length
    byte 16, the 16-byte ``gid`` (33 bytes)."""
    if len(gid) != _GID_SIZE:
        raise ValueError(f"gid: expected {_GID_SIZE} bytes, got {len(gid)}")
    return _ATTACHMENT.pack(int(seq), int(stamp_ns), _GID_SIZE, bytes(gid))


def decode_attachment(data: bytes | None) -> Attachment:
    """Parse an rmw_zenoh attachment; :class:`MessageError` if it is missing or malformed."""
    if data is None:
        raise MessageError("attachment: missing")
    if len(data) != _ATTACHMENT.size:
        raise MessageError(f"attachment: expected {_ATTACHMENT.size} bytes, got {len(data)}")
    seq, stamp, n, gid = _ATTACHMENT.unpack(data)
    if n != _GID_SIZE:
        raise MessageError(f"attachment: GID length byte is {n}, expected {_GID_SIZE}")
    return Attachment(seq, stamp, gid)


def gid_of(token_key: str) -> bytes:
    """A 16-byte GID for the entity with graph token ``token_key`` (rmw_zenoh hashes the token
    with XXH3-128; any stable 16 bytes unique to the entity serve a subscriber, so we take
    BLAKE2b-128 of the same key)."""
    return hashlib.blake2b(token_key.encode(), digest_size=_GID_SIZE).digest()


# -------------------------------------------------------------------------------- messages
@dataclass(frozen=True)
class Twist:
    """A planar ``geometry_msgs/msg/Twist`` in the robot's body frame.

    Attributes
    ----------
    vx, vy : float
        ``linear.x`` (forward) and ``linear.y`` (left), m/s.
    wz : float
        ``angular.z`` (counter-clockwise), rad/s.
    """

    vx: float
    vy: float
    wz: float


@dataclass(frozen=True)
class Odometry:
    """A planar ``nav_msgs/msg/Odometry``.

    Attributes
    ----------
    stamp : float
        ``header.stamp`` (s since the epoch).
    frame_id, child_frame_id : str
        Pose frame (``odom``) and twist frame (``base_link``).
    x, y, yaw : float
        Pose of ``child_frame_id`` in ``frame_id`` (m, rad; yaw from the quaternion).
    vx, vy, wz : float
        Twist in ``child_frame_id`` (the body frame): m/s, rad/s.
    """

    stamp: float
    frame_id: str
    child_frame_id: str
    x: float
    y: float
    yaw: float
    vx: float
    vy: float
    wz: float


def _cdr(msg: Any, msgtype: str) -> bytes:
    return bytes(_typestore().serialize_cdr(msg, msgtype))


def _uncdr(data: bytes, msgtype: str) -> Any:
    try:
        return _typestore().deserialize_cdr(data, msgtype)
    except Exception as exc:  # rosbags raises SerdeError (and struct errors) on bad bytes
        raise MessageError(f"{msgtype}: cannot deserialize CDR: {exc}") from None


def encode_twist(t: Twist) -> bytes:
    """CDR (little endian, with encapsulation header) of a planar Twist."""
    ts = _typestore()
    v3 = ts.types["geometry_msgs/msg/Vector3"]
    return _cdr(ts.types[TWIST](linear=v3(x=float(t.vx), y=float(t.vy), z=0.0),
                                angular=v3(x=0.0, y=0.0, z=float(t.wz))), TWIST)


def _finite(*values: float) -> bool:
    return all(math.isfinite(v) for v in values)


def decode_twist(data: bytes) -> Twist:
    """The planar part of a CDR Twist; :class:`MessageError` if malformed or not finite."""
    m = _uncdr(data, TWIST)
    t = Twist(float(m.linear.x), float(m.linear.y), float(m.angular.z))
    if not _finite(t.vx, t.vy, t.wz):
        raise MessageError(f"{TWIST}: non-finite velocity {t}")
    return t


def encode_odometry(o: Odometry) -> bytes:
    """CDR of a planar Odometry (zero covariances, ``z`` and roll/pitch zero)."""
    ts = _typestore()
    import numpy as np

    T = ts.types
    sec = math.floor(o.stamp)
    ns = min(round((o.stamp - sec) * 1e9), 999_999_999)
    half = 0.5 * o.yaw
    pose = T["geometry_msgs/msg/Pose"](
        position=T["geometry_msgs/msg/Point"](x=float(o.x), y=float(o.y), z=0.0),
        orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(half),
                                                      w=math.cos(half)))
    v3 = T["geometry_msgs/msg/Vector3"]
    twist = T[TWIST](linear=v3(x=float(o.vx), y=float(o.vy), z=0.0),
                     angular=v3(x=0.0, y=0.0, z=float(o.wz)))
    msg = T[ODOM](
        header=T["std_msgs/msg/Header"](
            stamp=T["builtin_interfaces/msg/Time"](sec=int(sec), nanosec=ns),
            frame_id=o.frame_id),
        child_frame_id=o.child_frame_id,
        pose=T["geometry_msgs/msg/PoseWithCovariance"](
            pose=pose, covariance=np.zeros(36, dtype=np.float64)),
        twist=T["geometry_msgs/msg/TwistWithCovariance"](
            twist=twist, covariance=np.zeros(36, dtype=np.float64)))
    return _cdr(msg, ODOM)


def decode_odometry(data: bytes) -> Odometry:
    """The planar part of a CDR Odometry; :class:`MessageError` if malformed or not finite."""
    m = _uncdr(data, ODOM)
    q = m.pose.pose.orientation
    yaw = math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))
    st = m.header.stamp
    tw = m.twist.twist
    o = Odometry(stamp=st.sec + st.nanosec * 1e-9, frame_id=str(m.header.frame_id),
                 child_frame_id=str(m.child_frame_id), x=float(m.pose.pose.position.x),
                 y=float(m.pose.pose.position.y), yaw=yaw, vx=float(tw.linear.x),
                 vy=float(tw.linear.y), wz=float(tw.angular.z))
    if not _finite(o.x, o.y, o.yaw, o.vx, o.vy, o.wz, o.stamp):
        raise MessageError(f"{ODOM}: non-finite pose or twist")
    return o


_Msg = TypeVar("_Msg", Twist, Odometry)


def decode_sample(key_format: KeyFormat, payload: bytes, attachment: bytes | None,
                  decoder: Callable[[bytes], _Msg]) -> _Msg:
    """One received sample: its attachment checked (rmw_zenoh format only: the bridge sends
    none), its payload decoded with ``decoder``; :class:`MessageError` if either is bad."""
    if key_format == "rmw_zenoh":
        decode_attachment(attachment)
    return decoder(payload)
