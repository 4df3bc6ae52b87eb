"""ROS 2 on the wire as ``rmw_zenoh`` puts it: CDR payloads made and read by ``rosbags`` (the
Jazzy type store, with our ``pcsa_link_msgs`` registered from their ``.msg`` files), and the
attachment every ``rmw_zenoh`` sample carries (sequence number, source time in ns, the
publisher's 16-byte GID), in ``zenoh.ext``'s serialisation. No CDR is written by hand here.
"""

from __future__ import annotations

import functools
import hashlib
import time
from dataclasses import dataclass
from typing import Any

from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from protocols.ros2 import (
    MSG_DIR,
    ROS_TYPES,
    TOPICS,
    Entity,
    RosType,
    fully_qualified,
    liveliness_token,
)

__all__ = [
    "Attachment",
    "NodeEntities",
    "PublisherSessions",
    "decode_ros",
    "encode_ros",
    "entity_gid",
    "ros_class",
    "type_store",
]


@functools.cache
def type_store() -> Any:
    """ROS 2 Jazzy's message types and ours, and ``rosbags``' CDR for them."""
    store = get_typestore(Stores.ROS2_JAZZY)
    ours: dict[str, Any] = {}
    for path in sorted((MSG_DIR / "pcsa_link_msgs" / "msg").glob("*.msg")):
        ours.update(get_types_from_msg(path.read_text(), f"pcsa_link_msgs/msg/{path.stem}"))
    store.register(ours)
    for name, known in ROS_TYPES.items():  # the contract's hashes are the ones rosbags computes
        if store.hash_rihs01(name) != known.hash:
            raise RuntimeError(
                f"{name}: protocols.ros2 says {known.hash}, rosbags computes "
                f"{store.hash_rihs01(name)}"
            )
    return store


def ros_class(name: str) -> Any:
    """The message class of ``pkg/msg/Name`` (``rosbags``' dataclass)."""
    return type_store().types[name]


def encode_ros(message: Any, ros_type: RosType) -> bytes:
    """CDR, little endian, with its 4-byte encapsulation header (``00 01 00 00``)."""
    return bytes(type_store().serialize_cdr(message, ros_type.name))


def decode_ros(payload: bytes, ros_type: RosType) -> Any:
    """A CDR payload as ``ros_type``; a ValueError says what is wrong with it."""
    try:
        return type_store().deserialize_cdr(payload, ros_type.name)
    except Exception as error:  # rosbags raises struct.error, IndexError, …
        raise ValueError(f"not a CDR {ros_type.name}: {error}") from None


def entity_gid(token: str) -> bytes:
    """A publisher's 16-byte GID, from its liveliness token: unique per entity and stable
    across restarts, as ``rmw_zenoh``'s (which hashes the token with XXH3-128; the GID is
    opaque to peers, so a stdlib hash of the same token serves)."""
    return hashlib.blake2b(token.encode(), digest_size=16).digest()


@dataclass(frozen=True)
class Attachment:
    """What ``rmw_zenoh`` attaches to every sample (it drops a sample without one)."""

    seq: int  # the publisher's count of samples, from 1
    source_time_ns: int  # when it was published, on the publisher's clock
    gid: bytes  # the publisher's, 16 bytes

    def encode(self) -> bytes:
        import zenoh.ext  # where used: a command's --help imports no Zenoh

        if len(self.gid) != 16:
            raise ValueError(f"a GID has 16 bytes, not {len(self.gid)}")
        made = zenoh.ext.z_serialize(
            (zenoh.ext.Int64(self.seq), zenoh.ext.Int64(self.source_time_ns), self.gid)
        )
        return bytes(made.to_bytes())

    @classmethod
    def decode(cls, raw: bytes) -> Attachment:
        """A ValueError if ``raw`` is not (int64, int64, 16 bytes)."""
        import zenoh
        import zenoh.ext

        fields = tuple[zenoh.ext.Int64, zenoh.ext.Int64, bytes]
        try:
            decoded: tuple[int, int, bytes] = zenoh.ext.z_deserialize(
                fields,  # type: ignore[arg-type]  # a tuple type: zenoh's stub wants a class
                zenoh.ZBytes(raw),
            )
            seq, stamp, gid = decoded
        except Exception as error:  # zenoh raises its own ZError
            raise ValueError(f"not an rmw_zenoh attachment: {error}") from None
        if len(gid) != 16:
            raise ValueError(f"not an rmw_zenoh attachment: a {len(gid)}-byte GID")
        return cls(int(seq), int(stamp), bytes(gid))


class PublisherSessions:
    """Our session number for each ROS publisher (by its GID), by when it was first heard:
    our sessions are ordered (a higher one is a sender's newer start), and a ROS publisher's
    GID is not. So the newest publisher counts as the newest session, and of the ones on one
    topic it is the one a receiver follows. At most ``limit`` publishers are remembered."""

    def __init__(self, limit: int = 64) -> None:
        self._sessions: dict[bytes, int] = {}
        self._limit = limit

    def __call__(self, gid: bytes) -> int:
        session = self._sessions.get(gid)
        if session is None:
            newest = max(self._sessions.values(), default=0)
            session = self._sessions[gid] = min(max(time.time_ns(), newest + 1), 2**63 - 1)
            if len(self._sessions) > self._limit:
                del self._sessions[min(self._sessions, key=self._sessions.__getitem__)]
        return session


class NodeEntities:
    """A node of ours in the ROS graph: its liveliness tokens (the node's, and one per
    publisher and subscription, roles of ``protocols.ros2.TOPICS``), each entity's GID, and
    the attachment of each publisher's next sample."""

    def __init__(
        self,
        domain: int,
        zid: str,
        node_id: int,
        namespace: str,
        node: str,
        publishes: tuple[str, ...],
        subscribes: tuple[str, ...],
    ) -> None:
        self.tokens = [liveliness_token(domain, zid, node_id, node_id, Entity.NODE, namespace,
                                        node)]  # fmt: skip
        self.gids: dict[str, bytes] = {}
        for i, role in enumerate((*publishes, *subscribes), start=1):
            kind = Entity.PUBLISHER if role in publishes else Entity.SUBSCRIPTION
            named = (fully_qualified(namespace, TOPICS[role].name), TOPICS[role])
            token = liveliness_token(domain, zid, node_id, node_id + i, kind, namespace, node,
                                     named)  # fmt: skip
            self.tokens.append(token)
            self.gids[role] = entity_gid(token)
        self._sent = dict.fromkeys(publishes, 0)

    def attachment(self, role: str, source_time_ns: int | None = None) -> bytes:
        """The next sample of publisher ``role``: its sequence number (from 1), the source
        time (now, unless given), its GID."""
        self._sent[role] += 1
        stamp = time.time_ns() if source_time_ns is None else source_time_ns
        return Attachment(self._sent[role], stamp, self.gids[role]).encode()
