"""Files written by graspfusion: atomic writes, JSON, figures and the metadata that reproduces a run.

One helper for the whole project (``intent``, ``envs`` and the scripts all write through it).
Every write goes to a temporary file in the target's folder and is then ``os.replace``-d onto
the target, so a reader (or a crashed writer) never sees a half-written recording, model or
report, and the rename stays on one file system.  ``intent`` owns it because it is the layer
everything else may import (``sim`` writes no files).
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import os
import platform
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Dict, Iterator, Optional, Union

PathLike = Union[str, "os.PathLike[str]"]

#: Packages whose versions every report records.
RECORDED_PACKAGES = ("graspfusion", "mujoco", "dm-control", "numpy", "scipy", "scikit-learn", "torch",
                     "opencv-python-headless", "gymnasium", "skops")


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_path(path: PathLike, suffix: str = "") -> Iterator[Path]:
    """Yield a temporary path to write to; on success it replaces ``path``, on error it is removed.

    ``suffix`` is the temporary file's extension, for writers that insist on one (``np.savez``
    appends ``.npz`` to names without it; matplotlib picks the format from the name).  The
    file gets a normal file's mode (``mkstemp`` makes it private).
    """
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=suffix or ".tmp", dir=target.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        os.chmod(tmp, 0o666 & ~_umask())
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        raise


def atomic_write_bytes(path: PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically; return the path."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def json_safe(obj: Any) -> Any:
    """``obj`` with numpy scalars and arrays turned into Python values and NaN/inf into None
    (strict JSON has no NaN), tuples into lists and dict keys into strings."""
    import numpy as np

    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_safe(obj.tolist())
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        v = float(obj)
        return v if math.isfinite(v) else None
    return obj


def write_json(path: PathLike, obj: Any, checksum: bool = False) -> Path:
    """Write ``obj`` as indented strict JSON, atomically; return the path.  Values must already
    be JSON-safe (see :func:`json_safe`): a NaN raises instead of being written.  With
    ``checksum`` (``obj`` a dict), a ``"checksum"`` entry (:func:`json_checksum`) is added, which
    :func:`read_json` verifies."""
    if checksum:
        obj = {**obj, "checksum": json_checksum(obj)}
    text = json.dumps(obj, indent=2, allow_nan=False) + "\n"
    return atomic_write_bytes(path, text.encode("utf-8"))


def json_checksum(obj: Dict[str, Any]) -> str:
    """SHA-256 of a JSON object's canonical text (sorted keys, compact) without its ``checksum``;
    computed on the value as it reads back (keys as strings), so writer and reader agree.  NaN is
    allowed here (ROS bag metadata may hold it); :func:`write_json` itself writes strict JSON."""
    import hashlib

    body = json.loads(json.dumps({k: v for k, v in obj.items() if k != "checksum"}))
    return hashlib.sha256(json.dumps(body, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def read_json(path: PathLike, error: type = ValueError, *, fmt: Any = None, version: Any = None,
              checked: Optional[bool] = False) -> Dict[str, Any]:
    """A JSON object from ``path``, or ``error`` naming the file (and field): unreadable, not
    UTF-8, not JSON, not an object; with ``fmt`` / ``version``, a ``"format"`` / ``"format_version"``
    other than those (``version`` is the highest one read); with ``checked``, a missing or wrong
    ``"checksum"`` (see :func:`write_json`); ``checked=None``: a wrong one (files from before
    checksums have none)."""
    src = str(path)
    try:
        obj = json.loads(Path(path).read_bytes().decode("utf-8"))
    except OSError as exc:
        raise error(f"{src}: cannot read ({exc.strerror or exc})") from None
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise error(f"{src}: not a JSON file ({exc})") from None
    if not isinstance(obj, dict):
        raise error(f"{src}: must hold a JSON object, got {type(obj).__name__}")
    if fmt is not None and obj.get("format") != fmt:
        raise error(f"{src}: field 'format': {obj.get('format')!r}, expected {fmt!r}")
    if version is not None:
        v = obj.get("format_version")
        if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= version:
            raise error(f"{src}: field 'format_version': {v!r}; this code reads 1..{version}")
    if checked or (checked is None and "checksum" in obj):
        try:
            intact = obj.get("checksum") == json_checksum(obj)
        except ValueError:  # NaN / inf from a non-standard writer
            intact = False
        if not intact:
            raise error(f"{src}: field 'checksum': missing or does not match the contents: the file was changed "
                        "or damaged")
    return obj


def save_figure(fig, path: PathLike, dpi: int = 130) -> Path:
    """Save a matplotlib figure atomically as PNG."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
    return atomic_write_bytes(path, buf.getvalue())


def package_versions(packages=RECORDED_PACKAGES) -> Dict[str, Any]:
    import importlib.metadata as md

    out: Dict[str, Any] = {}
    for pkg in packages:
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:
            out[pkg] = None
    return out


def run_metadata(args: Any = None, **extra: Any) -> Dict[str, Any]:
    """What reproduces a run: command line, parsed options, package versions, machine, time."""
    meta: Dict[str, Any] = {
        "command": " ".join([Path(sys.argv[0]).name] + sys.argv[1:]),
        "time_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "python": platform.python_version(),
        "platform": platform.platform(),
        "versions": package_versions(),
    }
    if args is not None:
        meta["options"] = json_safe({k: v for k, v in vars(args).items()})
    meta.update(extra)
    return meta


def file_sha256(path: PathLike) -> str:
    """SHA-256 of a file's bytes, read in 1 MiB blocks."""
    import hashlib

    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()
