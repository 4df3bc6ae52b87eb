"""The authenticated envelope: a message's bytes with who vouches for them, as framed bytes.

Two frames, one layout::

    b"PCSA-SIG1" | key id length (1 byte) | key id (ASCII) | signature (64 bytes) | message
    b"PCSA-MAC1" | key id length (1 byte) | key id (ASCII) | tag (32 bytes)       | message

``SIG1`` carries an Ed25519 signature (commands, handshakes, checkpoints); ``MAC1`` an
HMAC-SHA256 tag under a robot's session key (its telemetry: ``services.security.sessions``).
The message is the codec's JSON, untouched: the signature or tag covers exactly those bytes
(its session, sequence number and stamp among them), so nothing is re-encoded to verify it and
a bit the link flips anywhere fails the check. ``split`` reads either frame; checking is
``services.security``'s, where the keys are. ``codec.decode`` reads through an envelope, so a
recorder or a replay can read authenticated messages without the keys.
"""

from __future__ import annotations

from typing import NamedTuple

__all__ = [
    "MAC_BYTES",
    "MAC_MAGIC",
    "MAGIC",
    "SIGNATURE_BYTES",
    "EnvelopeError",
    "Sealed",
    "frame",
    "frame_mac",
    "split",
]

MAGIC = b"PCSA-SIG1"
MAC_MAGIC = b"PCSA-MAC1"
SIGNATURE_BYTES = 64  # Ed25519
MAC_BYTES = 32  # HMAC-SHA256
_PROOF = {MAGIC: SIGNATURE_BYTES, MAC_MAGIC: MAC_BYTES}


class EnvelopeError(ValueError):
    """A payload that starts like an envelope but is not a whole one."""


class Sealed(NamedTuple):
    mac: bool  # True: an HMAC tag under a session key; False: an Ed25519 signature
    key_id: str
    proof: bytes  # the signature or the tag
    message: bytes


def _frame(magic: bytes, key_id: str, proof: bytes, message: bytes) -> bytes:
    raw = key_id.encode("ascii")
    if not 0 < len(raw) < 256 or len(proof) != _PROOF[magic]:
        raise ValueError(f"a key id of 1 to 255 ASCII characters and a {_PROOF[magic]}-byte proof")
    return magic + bytes([len(raw)]) + raw + proof + message


def frame(key_id: str, signature: bytes, message: bytes) -> bytes:
    return _frame(MAGIC, key_id, signature, message)


def frame_mac(key_id: str, tag: bytes, message: bytes) -> bytes:
    return _frame(MAC_MAGIC, key_id, tag, message)


def split(payload: bytes) -> Sealed | None:
    """The parts of an envelope; None for a payload without one."""
    magic = payload[: len(MAGIC)]
    proof = _PROOF.get(magic)
    if proof is None:
        return None
    at = len(magic)
    if len(payload) < at + 1:
        raise EnvelopeError("an envelope cut short")
    size = payload[at]
    start = at + 1 + size + proof
    if size == 0 or len(payload) < start:
        raise EnvelopeError("an envelope cut short")
    try:
        key_id = payload[at + 1 : at + 1 + size].decode("ascii")
    except UnicodeDecodeError:
        raise EnvelopeError("an envelope's key id is not ASCII") from None
    return Sealed(magic == MAC_MAGIC, key_id, payload[at + 1 + size : start], payload[start:])
