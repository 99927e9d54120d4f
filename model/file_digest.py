"""The SHA-256 of a file, the one way every record names the checkpoint or weights it was made from.

Remembered per path, size and modification time: a server's start names the same 24 MB checkpoint in its version,
its runtime verdict's key, its int8 record and its photos temperature, and hashing it once is enough.
"""

from __future__ import annotations

import functools
import hashlib
from pathlib import Path


def file_sha256(path: str | Path) -> str:
    """The hex SHA-256 of the file at `path`."""
    resolved = Path(path).resolve()
    stat = resolved.stat()
    return _digest(resolved, stat.st_size, stat.st_mtime_ns)


@functools.lru_cache(maxsize=32)
def _digest(path: Path, size: int, mtime_ns: int) -> str:  # size and mtime: a rewritten file is hashed anew
    digest = hashlib.sha256()
    with path.open("rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()
