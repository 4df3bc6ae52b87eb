"""Files of keys and certificates, created with their mode from the first byte (a private
key is never readable by others, not even while it is written)."""

from __future__ import annotations

import os
from pathlib import Path

__all__ = ["write_file"]


def write_file(path: Path, data: bytes, mode: int) -> None:
    """``data`` into ``path``, created with ``mode`` (never readable by others meanwhile)."""
    descriptor = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, mode)
    with os.fdopen(descriptor, "wb") as handle:
        handle.write(data)
    os.chmod(path, mode)
