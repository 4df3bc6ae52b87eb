"""Files of keys and certificates, created with their mode from the first byte (a private
key is never readable by others, not even while it is written)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from cryptography.hazmat.primitives import serialization

__all__ = ["write_file", "write_key_pair"]


def write_file(path: Path, data: bytes, mode: int) -> None:
    """``data`` into ``path``, created with ``mode`` (never readable by others meanwhile)."""
    descriptor = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, mode)
    with os.fdopen(descriptor, "wb") as handle:
        handle.write(data)
    os.chmod(path, mode)


def write_key_pair(private: Path, public: Path, key: Any) -> list[Path]:
    """A private key (an Ed25519 or X25519 one) as PKCS#8 PEM readable by its owner only, and
    its public key as SubjectPublicKeyInfo PEM; the two paths."""
    raw = key.private_bytes(
        serialization.Encoding.PEM, serialization.PrivateFormat.PKCS8, serialization.NoEncryption()
    )
    write_file(private, raw, 0o600)
    shared = key.public_key().public_bytes(
        serialization.Encoding.PEM, serialization.PublicFormat.SubjectPublicKeyInfo
    )
    write_file(public, shared, 0o644)
    return [private, public]
