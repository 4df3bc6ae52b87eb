"""The signed envelope: a message's bytes with who signed them and the signature, as framed bytes.

    b"PCSA-SIG1" | key id length (1 byte) | key id (ASCII) | signature (64 bytes) | message

The message is the codec's JSON, untouched: the signature covers exactly those bytes (its
session, sequence number and stamp among them), so nothing is re-encoded to verify it and a
bit the link flips anywhere fails the verification. ``split`` reads the frame; verifying
is ``services.security.signing``'s, where the keys are. ``codec.decode`` reads through an
envelope, so a recorder or a replay can read signed messages without the keys.
"""

from __future__ import annotations

__all__ = ["MAGIC", "SIGNATURE_BYTES", "EnvelopeError", "frame", "split"]

MAGIC = b"PCSA-SIG1"
SIGNATURE_BYTES = 64  # Ed25519


class EnvelopeError(ValueError):
    """A payload that starts like an envelope but is not a whole one."""


def frame(key_id: str, signature: bytes, message: bytes) -> bytes:
    raw = key_id.encode("ascii")
    if not 0 < len(raw) < 256 or len(signature) != SIGNATURE_BYTES:
        raise ValueError("a key id of 1 to 255 ASCII characters and a 64-byte signature")
    return MAGIC + bytes([len(raw)]) + raw + signature + message


def split(payload: bytes) -> tuple[str, bytes, bytes] | None:
    """(key id, signature, message) of an envelope; None for a payload without one."""
    if not payload.startswith(MAGIC):
        return None
    at = len(MAGIC)
    if len(payload) < at + 1:
        raise EnvelopeError("an envelope cut short")
    size = payload[at]
    start = at + 1 + size + SIGNATURE_BYTES
    if size == 0 or len(payload) < start:
        raise EnvelopeError("an envelope cut short")
    try:
        key_id = payload[at + 1 : at + 1 + size].decode("ascii")
    except UnicodeDecodeError:
        raise EnvelopeError("an envelope's key id is not ASCII") from None
    return key_id, payload[at + 1 + size : start], payload[start:]
