"""Which code made a cached file: SHA-256 fingerprints over source and asset files.

Generated data (EMG recordings, rendered frame sets, trained models, per-trial results) is
cached and reused only when the code and assets that made it are unchanged; the fingerprint is
the part of each cache key that says so.  Paths are relative to the repository root (the
folder holding ``sim/``, ``intent/``, ``envs/`` and ``assets/``).
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Iterable

#: The repository root of this checkout (packages are installed in editable mode).
REPO_ROOT = Path(__file__).resolve().parents[1]


def source_fingerprint(paths: Iterable[str], root: Path = REPO_ROOT) -> str:
    """SHA-256 over the named files, each preceded by its relative path (a missing file counts
    as empty, so deleting a source also changes the key)."""
    h = hashlib.sha256()
    for rel in paths:
        p = Path(root) / rel
        h.update(rel.encode())
        h.update(p.read_bytes() if p.is_file() else b"")
    return h.hexdigest()
