"""Shared plumbing of the command-line scripts: atomic output files and run metadata."""

from __future__ import annotations

import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Dict, Iterable

# scripts/ run as files: make the repository's packages importable without installation
ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

os.environ.setdefault("MUJOCO_GL", "egl")


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_bytes(path: "str | Path", data: bytes) -> Path:
    """Write ``data`` to ``path`` via a temporary file in the same folder and a rename, so a
    crash never leaves a half-written file behind."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes it private; give it a normal file's mode
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def write_json(path: "str | Path", obj: Any) -> Path:
    return atomic_write_bytes(path, (json.dumps(obj, indent=2, allow_nan=False) + "\n").encode())


def save_figure(fig, path: "str | Path", dpi: int = 130) -> Path:
    """Save a matplotlib figure atomically as PNG."""
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
    return atomic_write_bytes(path, buf.getvalue())


def run_metadata(args: Any = None, **extra: Any) -> Dict[str, Any]:
    """What reproduces a run: command line, parsed options, package versions, machine."""
    import importlib.metadata as md

    versions = {}
    for pkg in ("graspfusion", "mujoco", "dm-control", "numpy", "scipy", "scikit-learn", "torch",
                "opencv-python-headless", "gymnasium"):
        try:
            versions[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            versions[pkg] = None
    meta: Dict[str, Any] = {
        "command": " ".join([Path(sys.argv[0]).name] + sys.argv[1:]),
        "time_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "python": platform.python_version(),
        "platform": platform.platform(),
        "versions": versions,
    }
    if args is not None:
        meta["options"] = {k: v for k, v in vars(args).items()}
    meta.update(extra)
    return meta


def source_fingerprint(paths: Iterable[str]) -> str:
    """SHA-256 over repository files (paths relative to the root; a missing file counts as
    empty): the part of a cache key that says which code made the cached data."""
    import hashlib

    h = hashlib.sha256()
    for rel in paths:
        p = ROOT / rel
        h.update(rel.encode())
        h.update(p.read_bytes() if p.is_file() else b"")
    return h.hexdigest()


def call_reporting_warnings(fn, *args, **kwargs):
    """``fn(*args, **kwargs)``, with the warnings it raises printed once each through
    ``tqdm.write`` (to stderr) so that they neither break a progress bar nor get lost."""
    import warnings

    from tqdm import tqdm

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        out = fn(*args, **kwargs)
    for w in caught:
        tqdm.write(f"warning: {w.message}", file=sys.stderr)
    return out
