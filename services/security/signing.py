"""Signed commands, telemetry and shards' checkpoints: Ed25519 signing and verification with
the keys of a key directory (``provisioning.py`` makes one).

``Signer.seal(message_bytes)`` frames the codec's bytes in a ``protocols.envelope``;
``Verifier.open(payload)`` returns the key id and the message bytes, or raises
``Rejected`` with its cause: ``unsigned``, ``unknown_key``, ``bad_signature`` (a forgery, or a
message the link corrupted).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from cryptography.exceptions import InvalidSignature
from cryptography.hazmat.primitives import serialization
from cryptography.hazmat.primitives.asymmetric.ed25519 import Ed25519PrivateKey, Ed25519PublicKey

from protocols.envelope import EnvelopeError, frame, split

__all__ = ["OPERATOR", "Rejected", "Signer", "Verifier", "robot_identity", "shard_identity"]

OPERATOR = "operator"


def robot_identity(robot_id: str) -> str:
    return f"robot-{robot_id}"


def shard_identity(shard: str) -> str:
    """An estimator shard's signing identity: it signs the checkpoints it sends."""
    return f"shard-{shard}"


class Rejected(ValueError):
    """A payload that may not be trusted; ``cause`` says why."""

    def __init__(self, cause: str, detail: str) -> None:
        super().__init__(f"{cause}: {detail}")
        self.cause = cause


@dataclass(frozen=True)
class Signer:
    key_id: str
    key: Ed25519PrivateKey

    @classmethod
    def load(cls, directory: Path, identity: str) -> Signer:
        path = directory / f"{identity}.key"
        try:
            key = serialization.load_pem_private_key(path.read_bytes(), password=None)
        except (OSError, ValueError) as error:
            raise ValueError(f"keys: cannot read the signing key {path}: {error}") from None
        if not isinstance(key, Ed25519PrivateKey):
            raise ValueError(f"keys: {path} is not an Ed25519 key")
        return cls(identity, key)

    def seal(self, message: bytes) -> bytes:
        return frame(self.key_id, self.key.sign(message), message)


@dataclass(frozen=True)
class Verifier:
    keys: dict[str, Ed25519PublicKey]  # key id → public key

    @classmethod
    def load(cls, directory: Path, prefix: str) -> Verifier:
        """Every ``{prefix}*.pub`` of ``directory``: the identities trusted for one role."""
        keys = {}
        for path in sorted(directory.glob(f"{prefix}*.pub")):
            key = serialization.load_pem_public_key(path.read_bytes())
            if isinstance(key, Ed25519PublicKey):
                keys[path.stem] = key
        if not keys:
            raise ValueError(f"keys: no {prefix}*.pub in {directory} (pcsa-link keys init)")
        return cls(keys)

    def open(self, payload: bytes) -> tuple[str, bytes]:
        """(key id, message bytes) of a payload whose signature verifies."""
        try:
            sealed = split(payload)
        except EnvelopeError as error:
            raise Rejected("bad_signature", str(error)) from None
        if sealed is None:
            raise Rejected("unsigned", "no signature")
        mac, key_id, signature, message = sealed
        if mac:
            raise Rejected("unsigned", f"a session key's tag ({key_id!r}), not a signature")
        key = self.keys.get(key_id)
        if key is None:
            raise Rejected("unknown_key", f"key {key_id!r} is not trusted here")
        try:
            key.verify(signature, message)
        except InvalidSignature:
            raise Rejected(
                "bad_signature", f"the signature of {key_id!r} does not verify"
            ) from None
        return key_id, message
