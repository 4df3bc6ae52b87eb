"""Checkpoints between estimator shards over Zenoh: the shards share no disk.

Each checkpoint a shard writes to its own ``state_dir`` is also put on
``pcsa/_checkpoints/{robot}``, signed with the shard's Ed25519 key (``shard-{name}`` of the
key directory; ``pcsa-link keys init --shards K`` makes them). Every shard subscribes there and
keeps the newest checkpoint of each robot in its own state directory, which is where it resumes
a robot it takes over from (``EstimatorCore.track``), exactly as from a checkpoint of its own.
Every shard also answers queries on those keys with the checkpoints it holds, so a shard that
starts on another machine with an empty state directory asks for them (``fetch``) before it
announces itself, and can take over from any shard that dies later.

A checkpoint is refused, counted by cause in ``refused``, when:

- its signature does not verify (``unsigned``, ``unknown_key``, ``bad_signature``: a
  forgery, or bytes the network damaged), or it is signed by a shard other than the one it
  names as its writer (``wrong_signer``);
- it is not a checkpoint of the robot its key names (``wrong_robot``, ``malformed``) or was
  made with other settings (``other_settings``);
- it is not further along than the one held (``older``: also an old checkpoint replayed);
- it is of a new robot when ``max_robots`` are held already (``too_many_robots``).

Its filter is unpickled only when a robot is resumed, with the allow-list of
``services.estimator.checkpoint``. With ``--insecure`` (no keys) checkpoints travel unsigned
and only the other checks apply.
"""

from __future__ import annotations

import logging
import threading
from pathlib import Path
from typing import Any

from protocols.keys import checkpoint_key, robot_id_of_checkpoint
from services.estimator.checkpoint import (
    CheckpointError,
    Header,
    read_header,
    store_checkpoint,
)
from services.security.signing import Rejected, Signer, Verifier, shard_identity

__all__ = ["CheckpointExchange", "admit"]

log = logging.getLogger("pcsa_link.estimator")


def admit(
    key: str, payload: bytes, identity: dict[str, Any], verifier: Verifier | None
) -> tuple[Header, bytes]:
    """The header and bytes of the checkpoint carried by a sample on ``key`` if it may be
    kept (not yet compared with the one held); else ``Rejected`` with its cause."""
    robot_id = robot_id_of_checkpoint(key)
    if robot_id is None:
        raise Rejected("wrong_robot", f"{key!r} is not a robot's checkpoint key")
    signer = None
    if verifier is not None:
        signer, payload = verifier.open(payload)
    try:
        header = read_header(payload)
    except CheckpointError as error:
        raise Rejected(error.cause, str(error)) from None
    if signer is not None and (header.shard is None or signer != shard_identity(header.shard)):
        raise Rejected("wrong_signer", f"signed by {signer}, written by {header.shard}")
    if header.robot_id != robot_id:
        raise Rejected("wrong_robot", f"{header.robot_id!r}'s checkpoint on {key!r}")
    if header.identity != identity:
        raise Rejected("other_settings", f"made with {header.identity}")
    return header, payload


class CheckpointExchange:
    """One shard's side: ``publish`` what it wrote, keep what the others send, answer the
    queries of a shard that starts. Zenoh's callbacks and the filter worker both call in."""

    def __init__(
        self,
        session: Any,
        name: str,
        directory: Path,
        identity: dict[str, Any],
        signer: Signer | None,
        verifier: Verifier | None,
        max_robots: int = 1024,
    ) -> None:
        import zenoh

        self.name, self.directory, self.identity = name, directory, identity
        self.signer, self.verifier = signer, verifier
        self.max_robots = max_robots  # a flood of invented robots cannot grow what is held
        self.sent = 0
        self.accepted = 0
        self.refused: dict[str, int] = {}
        self._held: dict[str, bytes] = {}  # robot → the signed checkpoint kept, as received
        self._lock = threading.Lock()
        self._session = session
        remote = zenoh.Locality.REMOTE  # its own puts are in its directory already
        self._subscriber = session.declare_subscriber(
            checkpoint_key("*"), self._on_sample, allowed_origin=remote
        )
        self._queryable = session.declare_queryable(
            checkpoint_key("*"), self._on_query, allowed_origin=remote
        )

    def publish(self, robot_id: str, data: bytes) -> None:
        """A checkpoint this shard wrote of ``robot_id`` (``EstimatorCore.on_checkpoint``):
        to the others."""
        sealed = data if self.signer is None else self.signer.seal(data)
        with self._lock:
            self._held[robot_id] = sealed
        self._session.put(checkpoint_key(robot_id), sealed)
        self.sent += 1

    def receive(self, key: str, payload: bytes) -> bool:
        """Keep a checkpoint another shard sent, if it may be; True if kept."""
        try:
            header, data = admit(key, payload, self.identity, self.verifier)
            with self._lock:
                full = len(self._held) >= self.max_robots
                if full and header.robot_id not in self._held:
                    raise Rejected("too_many_robots", f"{self.max_robots} robots held already")
            kept = store_checkpoint(self.directory, data, f"{self.name}-received")
        except Rejected as error:
            self._refuse(error.cause, key, str(error))
            return False
        except OSError as error:
            self._refuse("unwritable", key, str(error))
            return False
        if not kept:
            self._refuse("older", key, "not further along than the one held")
            return False
        with self._lock:
            self._held[header.robot_id] = payload
            self.accepted += 1
        return True

    def _refuse(self, cause: str, key: str, detail: str) -> None:
        with self._lock:
            self.refused[cause] = self.refused.get(cause, 0) + 1
        if cause != "older":  # a late or repeated one is routine
            log.warning("checkpoint on %s refused: %s", key, detail)

    def fetch(self, timeout: float = 5.0) -> int:
        """Ask the shards alive for the checkpoints they hold; the number kept."""
        kept = 0
        for reply in self._session.get(checkpoint_key("*"), timeout=timeout):
            if reply.ok is not None:
                kept += self.receive(str(reply.ok.key_expr), reply.ok.payload.to_bytes())
        log.info("shard %s: %d checkpoints fetched from the shards alive", self.name, kept)
        return kept

    def _on_sample(self, sample: Any) -> None:
        self.receive(str(sample.key_expr), sample.payload.to_bytes())

    def _on_query(self, query: Any) -> None:
        with self._lock:
            held = list(self._held.items())
        for robot_id, sealed in held:
            key = checkpoint_key(robot_id)
            if query.key_expr.intersects(key):
                query.reply(key, sealed)

    def stats(self) -> dict[str, Any]:
        with self._lock:
            return {
                "sent": self.sent,
                "accepted": self.accepted,
                "refused": dict(self.refused),
                "held": len(self._held),
            }

    def close(self) -> None:
        self._subscriber.undeclare()
        self._queryable.undeclare()
