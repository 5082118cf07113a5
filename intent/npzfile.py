"""Reading ``.npz`` files that may be damaged, truncated or foreign, and their checksums.

``numpy.load`` trusts a file: a ``.npy`` member whose header declares a shape of 10^12 values
allocates (or fails with ``MemoryError``) before it finds the data missing, a plain ``.npy`` or a
pickle is returned as something other than an archive, and a damaged member raises whatever
``zipfile`` or ``zlib`` raise.  :func:`read_npz` reads the archive member by member and turns all
of that into the caller's error class with a message that names the file and the field: it
refuses object (pickled) arrays, any member whose declared size exceeds what the archive can
hold (so no allocation is larger than the file could decompress to), bad CRCs and short reads.

:func:`checksum` is the SHA-256 every graspfusion ``.npz`` format stores in its ``checksum``
field: over each other field's name, dtype, shape and bytes, in name order, so a changed value,
a changed dtype or shape, a removed or an added field all change it.
"""

from __future__ import annotations

import hashlib
import math
import struct
import zipfile
import zlib
from pathlib import Path
from typing import Callable, Dict, Iterable, Optional, Type, Union

import numpy as np

PathLike = Union[str, Path]
#: deflate cannot expand data more than about 1032-fold: a member that claims more is forged
_MAX_DEFLATE_RATIO = 1100
_ZIP_ERRORS = (zipfile.BadZipFile, zlib.error, EOFError, OSError, ValueError, NotImplementedError,
               RuntimeError, KeyError, struct.error, OverflowError)


def _message(src: str, field: Optional[str], msg: str) -> str:
    return f"{src}: field '{field}': {msg}" if field else f"{src}: {msg}"


def read_npz(path: PathLike, error: Type[Exception] = ValueError,
             fields: Optional[Iterable[str]] = None) -> Dict[str, np.ndarray]:
    """The arrays of an ``.npz`` file (only ``fields`` when given; absent ones are left out).

    Raises ``error`` (the loader's own class) naming the file, and the field where one is at
    fault, for: a missing or empty file, anything that is not a zip archive, a member that is not
    a readable ``.npy``, object arrays (they would need unpickling), a declared shape larger than
    the member, a CRC or decompression error, a short read.
    """
    path = Path(path)
    src = str(path)

    def fail(field: Optional[str], msg: str) -> Exception:
        return error(_message(src, field, msg))

    try:
        size = path.stat().st_size
    except OSError:
        raise fail(None, "no such file") from None
    if not path.is_file():
        raise fail(None, "not a file")
    if size == 0:
        raise fail(None, "file is empty")
    want = None if fields is None else set(fields)
    try:
        zf = zipfile.ZipFile(path)
    except _ZIP_ERRORS as exc:
        raise fail(None, f"not an .npz (zip) archive: truncated, damaged or another kind of file ({exc})") from None
    out: Dict[str, np.ndarray] = {}
    with zf:
        for info in zf.infolist():
            if not info.filename.endswith(".npy"):
                continue  # np.savez writes only .npy members; anything else is not a field
            name = info.filename[:-4]
            if want is not None and name not in want:
                continue
            out[name] = _read_member(zf, info, size, lambda msg, name=name: fail(name, msg))
    return out


class _Bad(Exception):
    """A member's problem, raised inside the read and turned into the caller's class outside."""


def _read_member(zf: zipfile.ZipFile, info: zipfile.ZipInfo, archive_size: int,
                 fail: Callable[[str], Exception]) -> np.ndarray:
    try:
        return _read_member_unchecked(zf, info, archive_size)
    except _Bad as exc:
        raise fail(str(exc)) from None
    except _ZIP_ERRORS as exc:
        raise fail(f"not readable (truncated or damaged file?): {type(exc).__name__}: {exc}") from None
    except MemoryError:
        raise fail("too large to load into memory") from None


def _read_member_unchecked(zf: zipfile.ZipFile, info: zipfile.ZipInfo, archive_size: int) -> np.ndarray:
    fmt = np.lib.format
    with zf.open(info) as f:
        version = fmt.read_magic(f)
        if version == (1, 0):
            shape, fortran, dtype = fmt.read_array_header_1_0(f)
        elif version == (2, 0):
            shape, fortran, dtype = fmt.read_array_header_2_0(f)
        else:
            raise _Bad(f".npy format version {version} is not one numpy writes for these files")
        if dtype.hasobject:
            raise _Bad(f"holds Python objects ({dtype}); they would need unpickling, which is never done")
        count = math.prod(shape)
        nbytes = count * dtype.itemsize
        limit = min(info.file_size, max(info.compress_size, 0) * _MAX_DEFLATE_RATIO + 4096)
        if info.compress_size > archive_size or nbytes > limit:
            raise _Bad(f"declares {nbytes} bytes of data (shape {shape}, {dtype}) but the member holds at most "
                       f"{min(info.file_size, limit)}: truncated or damaged file")
        flat = np.empty(count, dtype=dtype)
        if nbytes:
            got = f.readinto(flat.view(np.uint8))
            if got != nbytes:
                raise _Bad(f"{got} of {nbytes} bytes of data: truncated or damaged file")
        if f.read(1):
            raise _Bad("more bytes than its header declares: damaged file")
    return flat.reshape(shape, order="F" if fortran else "C")


def checksum(arrays: Dict[str, np.ndarray], skip: str = "checksum") -> str:
    """SHA-256 over every field but ``skip``: name, dtype, shape and bytes, in name order."""
    h = hashlib.sha256()
    for name in sorted(arrays):
        if name == skip:
            continue
        a = np.ascontiguousarray(arrays[name])
        h.update(f"{name}|{a.dtype.str}|{a.shape}|".encode())
        h.update(a.tobytes())
    return h.hexdigest()
