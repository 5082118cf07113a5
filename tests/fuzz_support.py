"""What the fuzz suite (tests/test_fuzz_*.py) shares: a hang guard, the clean-error check and
hypothesis strategies that damage a valid file (bytes) or its fields (``.npz`` arrays, JSON).

A loader given malformed input must either raise its documented error class (a ``ValueError``
subclass) with a message naming the file (and the field where one applies), or return a result
equal to the undamaged file's (a change that touches nothing stored, e.g. a zip time stamp).
Anything else -- another exception type, a hang, a silently different result -- fails the test.
"""

from __future__ import annotations

import contextlib
import json
import signal
import zipfile
from collections import Counter
from pathlib import Path
from typing import Any, Callable, Dict, Optional, Sequence, Tuple, Type

import numpy as np
from hypothesis import strategies as st

#: cases per loader and outcome, printed in pytest's summary (tests/conftest.py)
COUNTS: Counter = Counter()
HANG_S = 20


class Hang(BaseException):
    """Raised by the guard; a BaseException so that no loader's ``except Exception`` hides it."""


@contextlib.contextmanager
def no_hang(seconds: int = HANG_S):
    def on_alarm(signum, frame):
        raise Hang(f"loader still running after {seconds} s")

    old = signal.signal(signal.SIGALRM, on_alarm)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def expect_clean(name: str, call: Callable[[], Any], errors: Tuple[Type[BaseException], ...], path: Path,
                 field: Optional[str] = None, same: Optional[Callable[[Any], bool]] = None,
                 may_load: bool = True) -> Optional[BaseException]:
    """Run ``call`` under the hang guard and check its outcome (module doc).

    ``same(result)`` says whether a successful load equals the undamaged file's; ``may_load`` False
    says the damage must be reported.  Returns the error raised, if any."""
    try:
        with no_hang():
            result = call()
    except errors as exc:
        msg = str(exc)
        assert "Traceback" not in msg, msg
        assert str(path.name) in msg, f"{name}: message does not name the file {path.name!r}: {msg}"
        if field is not None:
            assert f"'{field}'" in msg or f"'metadata.{field}'" in msg or field in msg, \
                f"{name}: message does not name the field {field!r}: {msg}"
        COUNTS[f"{name}:clean error"] += 1
        return exc
    assert may_load, f"{name}: damaged input loaded without an error"
    if same is not None:
        assert same(result), f"{name}: damaged input loaded as something else, silently"
    COUNTS[f"{name}:loaded"] += 1
    return None


# --- damaging bytes ----------------------------------------------------------------------------

@st.composite
def damaged_bytes(draw, data: bytes) -> bytes:
    """``data`` truncated, with bytes flipped, inserted, deleted or zeroed, or replaced by noise."""
    n = len(data)
    kind = draw(st.sampled_from(["truncate", "flip", "flips", "insert", "delete", "zeros", "noise", "tail"]))
    if kind == "truncate":
        return data[:draw(st.integers(0, max(0, n - 1)))]
    if kind == "tail":  # a file cut near its end (the zip directory, the last chunk)
        return data[:max(0, n - draw(st.integers(1, min(n, 200))))]
    if kind in ("flip", "flips"):
        buf = bytearray(data)
        for _ in range(1 if kind == "flip" else draw(st.integers(2, 16))):
            i = draw(st.integers(0, n - 1))
            buf[i] ^= draw(st.integers(1, 255))
        return bytes(buf)
    if kind == "insert":
        i = draw(st.integers(0, n))
        return data[:i] + draw(st.binary(min_size=1, max_size=64)) + data[i:]
    if kind == "delete":
        i = draw(st.integers(0, n - 1))
        return data[:i] + data[i + draw(st.integers(1, 64)):]
    if kind == "zeros":
        i = draw(st.integers(0, n - 1))
        return data[:i] + bytes(min(n - i, draw(st.integers(1, 512)))) + data[i + 512:]
    return draw(st.binary(min_size=0, max_size=2048))


# --- damaging the fields of an .npz -----------------------------------------------------------

def read_arrays(path: Path) -> Dict[str, np.ndarray]:
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def write_arrays(path: Path, arrays: Dict[str, Any]) -> None:
    with open(path, "wb") as f:
        np.savez(f, **arrays)


def _odd_values(a: np.ndarray):
    """Replacements for one field's array: wrong dtype, shape, size, NaN/inf, extremes, order."""
    opts = [
        st.just(np.zeros((0,) + a.shape[1:], a.dtype)),                  # empty
        st.just(np.asarray("text")),                                       # a string
        st.just(np.asarray(1e300)),                                        # a scalar
        st.just(np.zeros((3, 0))),                                         # no columns
        st.just(a.reshape(-1)[:1].reshape(()) if a.size else np.asarray(0)),  # first element only
        st.just(np.concatenate([a.reshape(-1), a.reshape(-1)])),          # wrong length
        st.just(np.asarray(a, dtype=np.bool_) if a.dtype.kind in "fiub" else np.asarray(a).astype("S")),
        st.just(np.stack([a, a], -1) if a.ndim < 3 else a[..., 0]),       # wrong ndim
    ]
    if a.dtype.kind in "fiu" and a.size:
        opts += [
            st.just(np.where(np.arange(a.size).reshape(a.shape) == a.size // 2, np.nan, a.astype(np.float64))),
            st.just(np.full(a.shape, np.inf)),
            st.just(np.full(a.shape, -1, a.dtype) if a.dtype.kind != "u" else np.full(a.shape, 2 ** 15)),
            st.just(a[::-1].copy() if a.ndim else -a),                                       # non-monotonic stamps
            st.just(np.full(a.shape, 10 ** 9, np.int64)),
            st.just(a.astype(np.complex128)),
        ]
    if a.dtype.kind in "US" and a.ndim == 0:
        opts += [st.just(np.asarray("{not json")), st.just(np.asarray("[1, 2]")), st.just(np.asarray('{"a": null}')),
                 st.just(np.asarray(""))]
    return st.one_of(opts)


@st.composite
def damaged_fields(draw, arrays: Dict[str, np.ndarray]) -> Tuple[Dict[str, np.ndarray], str, str]:
    """``(arrays, how, field)``: one field deleted, renamed, replaced by an odd value, or an extra one."""
    names = sorted(arrays)
    name = draw(st.sampled_from(names))
    how = draw(st.sampled_from(["delete", "rename", "replace", "replace", "replace", "extra"]))
    out = dict(arrays)
    if how == "delete":
        del out[name]
    elif how == "rename":
        out[name + "_x"] = out.pop(name)
    elif how == "replace":
        out[name] = draw(_odd_values(np.asarray(arrays[name])))
    else:
        out["unexpected_field"] = np.arange(3)
    return out, how, name


def equal_arrays(a: Dict[str, np.ndarray], b: Dict[str, np.ndarray]) -> bool:
    return set(a) == set(b) and all(
        np.asarray(a[k]).dtype == np.asarray(b[k]).dtype and np.array_equal(a[k], b[k]) for k in a)


# --- damaging JSON ----------------------------------------------------------------------------

JSON_VALUES = st.recursive(
    st.none() | st.booleans() | st.integers(-10 ** 20, 10 ** 20) | st.floats(allow_nan=True) | st.text(max_size=8),
    lambda kids: st.lists(kids, max_size=4) | st.dictionaries(st.text(max_size=8), kids, max_size=4),
    max_leaves=12)


@st.composite
def damaged_json(draw, obj: Any) -> Any:
    """``obj`` (a JSON value) with one member deleted or replaced by any JSON value, at any depth;
    or the whole document replaced."""
    if draw(st.integers(0, 9)) == 0 or not isinstance(obj, (dict, list)) or not obj:
        return draw(JSON_VALUES)
    obj = json.loads(json.dumps(obj))
    node = obj
    while True:
        keys = list(node) if isinstance(node, dict) else list(range(len(node)))
        if not keys:
            break
        k = draw(st.sampled_from(keys))
        child = node[k]
        if isinstance(child, (dict, list)) and child and draw(st.booleans()):
            node = child
            continue
        if isinstance(node, dict) and draw(st.integers(0, 3)) == 0:
            del node[k]
        else:
            node[k] = draw(JSON_VALUES)
        break
    return obj


def zip_members(path: Path) -> Sequence[str]:
    with zipfile.ZipFile(path) as z:
        return z.namelist()
