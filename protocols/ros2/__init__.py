"""The ROS 2 side of the wire contract: ``rmw_zenoh``'s key expressions, its graph's
liveliness tokens, the message types our services speak in ROS 2 mode and their RIHS01 type
hashes, and the topic each one is on. Standard library only (a test checks the hashes against
those ``rosbags`` computes); the CDR payloads and the attachment are made by
``services.ros2`` with the libraries made for them.

Key expression of a topic (``rmw_zenoh``'s ``TopicInfo``)::

    <domain>/<fully qualified name, no leading slash>/<pkg>::msg::dds_::<Name>_/<type hash>
    0/r1/cmd_vel/geometry_msgs::msg::dds_::Twist_/RIHS01_9c45…8d2a

A Humble peer sends ``TypeHashNotSupported`` where Jazzy sends the RIHS01 hash, so our
subscribers put ``*`` there (``subscription_key``) and accept either.

Liveliness token of an entity (``rmw_zenoh``'s ``liveliness::Entity``), ``/`` in a name
written ``%`` and an empty enclave or namespace as ``%``::

    @ros2_lv/<domain>/<session zid>/<node id>/<entity id>/<NN|MP|MS>/<enclave>/<namespace>/
        <node name>[/<topic>/<type>/<type hash>/<qos>]

The QoS part lists reliability : durability : history,depth : deadline s,ns : lifespan s,ns :
liveliness,lease s,lease ns, each left empty where it is ROS's default profile.
"""

from __future__ import annotations

import enum
import re
from dataclasses import dataclass
from pathlib import Path

__all__ = [
    "ADMIN_SPACE",
    "HUMBLE_HASH",
    "MSG_DIR",
    "ROS_TYPES",
    "TOPICS",
    "Entity",
    "QoS",
    "RosType",
    "Topic",
    "fully_qualified",
    "graph_key",
    "liveliness_token",
    "parse_topic_key",
    "subscription_key",
    "topic_key",
    "topic_pattern",
    "type_name_of",
]

ADMIN_SPACE = "@ros2_lv"
HUMBLE_HASH = "TypeHashNotSupported"  # what a Humble peer sends in the hash's place
MSG_DIR = Path(__file__).resolve().parent  # pcsa_link_msgs/msg/*.msg: our own message types
_NAME = re.compile(r"^[A-Za-z][A-Za-z0-9_]*(/[A-Za-z][A-Za-z0-9_]*)*$")


@dataclass(frozen=True)
class RosType:
    """A ROS 2 message type: ``name`` as ``pkg/msg/Name`` and its RIHS01 hash (Jazzy)."""

    name: str
    hash: str

    @property
    def dds_name(self) -> str:
        """``pkg::msg::dds_::Name_``, the type's part of a key expression."""
        package, kind, short = self.name.split("/")
        return f"{package}::{kind}::dds_::{short}_"


def _types(*rows: tuple[str, str]) -> dict[str, RosType]:
    return {name: RosType(name, digest) for name, digest in rows}


# fmt: off
ROS_TYPES = _types(
    ("geometry_msgs/msg/Twist",
     "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a"),
    ("nav_msgs/msg/Odometry",
     "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0"),
    ("geometry_msgs/msg/PoseWithCovarianceStamped",
     "RIHS01_26432f9803e43727d3c8f668d1fdb3c630f548af631e2f4e31382371bfea3b6e"),
    ("visualization_msgs/msg/MarkerArray",
     "RIHS01_86cb8800b6fb05b5eff1abd7a56f62a5641d3ae9a1c29e78e67e704f1d067dcf"),
    ("nav_msgs/msg/Path",
     "RIHS01_1957a5bb3cee5da65c4e52e52b65a93df227efce4c20f8458b36e73066ca334b"),
    ("diagnostic_msgs/msg/DiagnosticArray",
     "RIHS01_5a8a36efb05fb25070fa0fb3810290c0e6cd4862b54a8fb975a1ee8dc55a333e"),
    ("std_msgs/msg/Bool",
     "RIHS01_feb91e995ff9ebd09c0cb3d2aed18b11077585839fb5db80193b62d74528f6c9"),
    ("pcsa_link_msgs/msg/LandmarkScan",  # ours: MSG_DIR/pcsa_link_msgs/msg/LandmarkScan.msg
     "RIHS01_5080b501bff3c637d0c5faf010d81f2e43f27fc669402e23a48bbcc45951f709"),
)
# fmt: on


class Reliability(enum.IntEnum):  # rmw_qos_reliability_policy_e
    RELIABLE = 1
    BEST_EFFORT = 2


class Durability(enum.IntEnum):  # rmw_qos_durability_policy_e
    TRANSIENT_LOCAL = 1
    VOLATILE = 2


@dataclass(frozen=True)
class QoS:
    """The part of a QoS profile our entities set; the rest is ROS's default profile."""

    reliability: Reliability = Reliability.RELIABLE
    durability: Durability = Durability.VOLATILE
    depth: int = 10  # history KEEP_LAST

    def keyexpr(self) -> str:
        """The token's QoS part: a field is written only where it differs from the default
        profile (reliable, volatile, keep last 10, no deadline or lifespan, automatic)."""
        reliability = "" if self.reliability is Reliability.RELIABLE else str(int(self.reliability))
        durability = "" if self.durability is Durability.VOLATILE else str(int(self.durability))
        depth = "" if self.depth == 10 else str(self.depth)
        return f"{reliability}:{durability}:,{depth}:,:,:,,"


class Entity(enum.StrEnum):
    NODE = "NN"
    PUBLISHER = "MP"
    SUBSCRIPTION = "MS"


@dataclass(frozen=True)
class Topic:
    """One of our topics: its name under the robot's namespace, its type and its QoS."""

    name: str
    type: RosType
    qos: QoS = QoS()


def _topic(name: str, type_name: str) -> Topic:
    return Topic(name, ROS_TYPES[type_name])


# each robot's topics, under its namespace (/r1/cmd_vel …), by what they carry
TOPICS = {
    "cmd": _topic("cmd_vel", "geometry_msgs/msg/Twist"),  # any publisher: teleop, Nav2
    "estop": _topic("estop", "std_msgs/msg/Bool"),  # true: stop and latch
    "odom": _topic("odom", "nav_msgs/msg/Odometry"),
    "scan": _topic("landmarks", "pcsa_link_msgs/msg/LandmarkScan"),
    "status": _topic("diagnostics", "diagnostic_msgs/msg/DiagnosticArray"),
    "pose": _topic("estimate/pose", "geometry_msgs/msg/PoseWithCovarianceStamped"),
    "map": _topic("estimate/map", "visualization_msgs/msg/MarkerArray"),
    "path": _topic("estimate/path", "nav_msgs/msg/Path"),
}


def fully_qualified(namespace: str, name: str) -> str:
    """``/r1/cmd_vel`` from namespace ``r1`` (or ``/r1``, or none) and name ``cmd_vel``."""
    parts = [p for p in (namespace.strip("/"), name.strip("/")) if p]
    joined = "/".join(parts)
    if not _NAME.match(joined):
        raise ValueError(f"not a ROS 2 name: {joined!r}")
    return "/" + joined


def topic_key(domain: int, namespace: str, name: str, ros_type: RosType) -> str:
    """The key expression ``rmw_zenoh`` publishes the topic on."""
    return f"{domain}/{fully_qualified(namespace, name)[1:]}/{ros_type.dds_name}/{ros_type.hash}"


def subscription_key(domain: int, namespace: str, name: str, ros_type: RosType) -> str:
    """The topic's key with any type hash: a Jazzy peer's RIHS01 and a Humble peer's
    ``TypeHashNotSupported`` alike."""
    return f"{domain}/{fully_qualified(namespace, name)[1:]}/{ros_type.dds_name}/*"


def parse_topic_key(key: str) -> tuple[int, str, str, str] | None:
    """(domain, fully qualified name, DDS type name, type hash) of a topic key, or None."""
    parts = key.split("/")
    if len(parts) < 4 or not parts[0].isdigit() or "::dds_::" not in parts[-2]:
        return None
    return int(parts[0]), "/" + "/".join(parts[1:-2]), parts[-2], parts[-1]


def type_name_of(dds_name: str) -> str | None:
    """``pkg/msg/Name`` of a key's DDS type name ``pkg::msg::dds_::Name_``, or None."""
    parts = dds_name.split("::")
    if len(parts) != 4 or parts[2] != "dds_" or not parts[3].endswith("_") or len(parts[3]) < 2:
        return None
    return f"{parts[0]}/{parts[1]}/{parts[3][:-1]}"


def _mangle(name: str) -> str:
    """A name inside a token: ``/`` written ``%``, and empty as ``%``."""
    return name.replace("/", "%") or "%"


def liveliness_token(
    domain: int,
    zid: str,
    node_id: int,
    entity_id: int,
    kind: Entity,
    namespace: str,
    node: str,
    topic: tuple[str, Topic] | None = None,
    enclave: str = "",
) -> str:
    """The token that makes a node, or one of its publishers or subscriptions, part of the ROS
    graph (``ros2 node list``, ``ros2 topic list``); ``topic`` is (fully qualified name,
    Topic) for a publisher or a subscription."""
    ns = "/" + namespace.strip("/") if namespace.strip("/") else ""
    parts = [
        ADMIN_SPACE,
        str(domain),
        zid,
        str(node_id),
        str(entity_id),
        kind.value,
        _mangle(enclave),
        _mangle(ns),
        _mangle(node),
    ]
    if topic is not None:
        name, info = topic
        parts += [_mangle(name), _mangle(info.type.dds_name), info.type.hash, info.qos.keyexpr()]
    return "/".join(parts)


def topic_pattern(domain: int | str, robot: str, role: str) -> str:
    """Every key of robot ``robot``'s topic ``role`` (``TOPICS``) in ``domain``, any type
    hash; ``*`` for any domain or robot (routes and access rules)."""
    topic = TOPICS[role]
    return f"{domain}/{robot}/{topic.name}/{topic.type.dds_name}/*"


def graph_key(domain: int | str = "*", namespace: str | None = None) -> str:
    """The liveliness tokens of ``domain``'s graph (``*``: any), or only those of entities in
    ``namespace`` (a robot's)."""
    if namespace is None:
        return f"{ADMIN_SPACE}/{domain}/**"
    return f"{ADMIN_SPACE}/{domain}/*/*/*/*/*/{_mangle('/' + namespace.strip('/'))}/**"
