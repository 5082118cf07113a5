"""Gaze samples in the world-camera image, and the Pupil Capture / Pupil Player file format.

Coordinates are Pupil's normalised ones: ``x`` right, ``y`` up, origin at the bottom-left corner
of the world-camera image, the image spanning [0, 1] x [0, 1]; ``sim.gaze`` writes the same.
:func:`norm_to_image` turns them into the continuous image coordinates the detector's boxes use
(``X`` right, ``Y`` down, the image spanning [0, W] x [0, H]; pixel ``(col, row)`` covers
``[col, col + 1) x [row, row + 1)``).

Pupil Player's raw-data export ``gaze_positions.csv`` has one row per gaze datum with (among
others) ``gaze_timestamp`` (``timestamp`` in exports before Pupil 1.8), ``confidence``,
``norm_pos_x`` and ``norm_pos_y``; timestamps are in Pupil time (seconds, arbitrary epoch).
:func:`read_pupil_gaze` aligns them to a recording's clock by an explicit ``offset``, or by the
recording's ``info.player.json`` (``start_time_synced_s`` / ``start_time_system_s``) and the
recording's start on the system clock.  Every error names the file and the field.
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple, Union

import numpy as np

from intent.fileio import atomic_path

PathLike = Union[str, Path]
TIME_COLUMNS = ("gaze_timestamp", "timestamp")  # new exports first
REQUIRED = ("confidence", "norm_pos_x", "norm_pos_y")
INFO_FILE = "info.player.json"


class GazeFormatError(ValueError):
    """A gaze file that cannot be used; the message names the file and the field."""


def _fail(source: str, field: Optional[str], msg: str) -> GazeFormatError:
    return GazeFormatError(f"{source}: field '{field}': {msg}" if field else f"{source}: {msg}")


@dataclass
class GazeSamples:
    """Gaze on a recording's clock: ``t`` (s, non-decreasing), ``xy`` (n, 2) normalised image
    coordinates (origin bottom-left), ``confidence`` (n,) in [0, 1].  ``clock`` says how ``t``
    was aligned; ``source`` where the samples came from."""

    t: np.ndarray
    xy: np.ndarray
    confidence: np.ndarray
    clock: str = "recording"
    source: str = "<memory>"

    def __post_init__(self) -> None:
        self.t = np.asarray(self.t, float).reshape(-1)
        self.xy = np.asarray(self.xy, float).reshape(-1, 2)
        self.confidence = np.asarray(self.confidence, float).reshape(-1)
        check_samples(self.t, self.xy, self.confidence, self.source)

    @property
    def n(self) -> int:
        return len(self.t)

    @property
    def rate(self) -> float:
        """Median sampling rate in Hz (NaN with fewer than two distinct times)."""
        d = np.diff(self.t)
        d = d[d > 0]
        return float(1.0 / np.median(d)) if len(d) else float("nan")

    def at(self, times, max_age: float = 0.1) -> Tuple[np.ndarray, np.ndarray]:
        """(xy, confidence) of the latest sample at or before each of ``times`` (what a real-time
        consumer holds then); confidence 0 where there is none or it is older than ``max_age``."""
        times = np.atleast_1d(np.asarray(times, float))
        i = np.searchsorted(self.t, times, side="right") - 1
        ok = i >= 0
        j = np.clip(i, 0, max(0, self.n - 1))
        if self.n == 0:
            return np.full((len(times), 2), np.nan), np.zeros(len(times))
        ok &= (times - self.t[j]) <= max_age
        xy = np.where(ok[:, None], self.xy[j], np.nan)
        conf = np.where(ok, self.confidence[j], 0.0)
        return xy, conf

    def shifted(self, offset: float, clock: Optional[str] = None) -> "GazeSamples":
        return GazeSamples(self.t + float(offset), self.xy.copy(), self.confidence.copy(),
                           clock or self.clock, self.source)


def check_samples(t: np.ndarray, xy: np.ndarray, conf: np.ndarray, source: str = "<memory>",
                  time_field: str = "t", x_field: str = "x", y_field: str = "y",
                  conf_field: str = "confidence", row_offset: int = 0) -> None:
    """Validate gaze arrays; errors name ``source``, the field and the (data) row."""
    if not (len(t) == len(xy) == len(conf)):
        raise _fail(source, None, f"lengths differ: {len(t)} times, {len(xy)} positions, {len(conf)} confidences")
    for name, col in ((time_field, t), (x_field, xy[:, 0]), (y_field, xy[:, 1]), (conf_field, conf)):
        bad = np.flatnonzero(~np.isfinite(col))
        if len(bad):
            raise _fail(source, name, f"not a finite number in row {bad[0] + row_offset} ({col[bad[0]]!r})")
    bad = np.flatnonzero((conf < 0) | (conf > 1))
    if len(bad):
        raise _fail(source, conf_field, f"must be in [0, 1], row {bad[0] + row_offset} has {conf[bad[0]]}")
    back = np.flatnonzero(np.diff(t) < 0)
    if len(back):
        k = back[0]
        raise _fail(source, time_field, f"timestamps are not monotonic: row {k + 1 + row_offset} "
                    f"({t[k + 1]!r}) is earlier than row {k + row_offset} ({t[k]!r})")


# --- coordinates -----------------------------------------------------------------------------


def norm_to_image(xy, width: int, height: int) -> np.ndarray:
    """Normalised gaze (origin bottom-left) -> continuous image coordinates (origin top-left)."""
    xy = np.asarray(xy, float)
    return np.stack([xy[..., 0] * width, (1.0 - xy[..., 1]) * height], axis=-1)


def image_to_norm(XY, width: int, height: int) -> np.ndarray:
    """Inverse of :func:`norm_to_image`."""
    XY = np.asarray(XY, float)
    return np.stack([XY[..., 0] / width, 1.0 - XY[..., 1] / height], axis=-1)


# --- Pupil files -----------------------------------------------------------------------------


def find_info(csv_path: PathLike, levels: int = 3) -> Optional[Path]:
    """The recording's ``info.player.json`` next to the export or up to ``levels`` folders up
    (Player writes exports to ``<recording>/exports/<nnn>/``)."""
    p = Path(csv_path).resolve().parent
    for _ in range(levels + 1):
        if (p / INFO_FILE).is_file():
            return p / INFO_FILE
        p = p.parent
    return None


def read_info(path: PathLike) -> Dict[str, float]:
    """``start_time_synced_s`` and ``start_time_system_s`` of a Pupil recording's info file."""
    path = Path(path)
    src = str(path)
    try:
        raw = json.loads(path.read_text(encoding="utf-8"))
    except OSError as e:
        raise _fail(src, None, f"cannot read: {e.strerror or e}") from None
    except ValueError as e:  # JSONDecodeError, UnicodeDecodeError
        raise _fail(src, None, f"not valid JSON: {e}") from None
    if not isinstance(raw, dict):
        raise _fail(src, None, "top level must be a JSON object")
    out = {}
    for key in ("start_time_synced_s", "start_time_system_s"):
        v = raw.get(key)
        if v is None:
            raise _fail(src, key, "missing")
        try:
            number = float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else math.nan
        except OverflowError:  # an integer beyond float range
            number = math.nan
        if not math.isfinite(number):
            raise _fail(src, key, f"must be a finite number, got {str(v)[:40]}")
        out[key] = number
    return out


def _read_rows(f, src: str) -> Tuple[List[str], str, List[List[float]]]:
    """Header, time column and numeric rows of an open Pupil gaze CSV."""
    reader = csv.reader(f)
    header = next(reader, None)
    if header is None:
        raise _fail(src, None, "empty file (no header row)")
    header = [h.strip() for h in header]
    time_col = next((c for c in TIME_COLUMNS if c in header), None)
    missing = ([] if time_col else ["gaze_timestamp"]) + [c for c in REQUIRED if c not in header]
    if missing:
        raise _fail(src, missing[0], f"missing column{'s' if len(missing) > 1 else ''} "
                    f"{', '.join(missing)} (header has: {', '.join(header) or 'nothing'})")
    cols = [header.index(c) for c in (time_col,) + REQUIRED]
    names = (time_col,) + REQUIRED
    rows: List[List[float]] = []
    for r, row in enumerate(reader, start=2):  # line numbers, header = line 1
        if not row or all(not c.strip() for c in row):
            continue
        vals = []
        for c, name in zip(cols, names):
            if c >= len(row):
                raise _fail(src, name, f"line {r}: missing value (row has {len(row)} columns)")
            try:
                vals.append(float(row[c]))
            except ValueError:
                raise _fail(src, name, f"line {r}: not a number: {row[c]!r}") from None
        rows.append(vals)
    return header, time_col, rows


def read_pupil_gaze(path: PathLike, offset: Optional[float] = None,
                    recording_start_system: Optional[float] = None, info: Optional[PathLike] = None,
                    min_confidence: float = 0.0) -> GazeSamples:
    """Read a Pupil ``gaze_positions.csv`` and put its timestamps on a recording's clock.

    Alignment, first that applies:

    - ``offset``: seconds added to Pupil time (``t = gaze_timestamp + offset``);
    - ``recording_start_system``: the recording's start on the system clock (Unix seconds), with
      the Pupil recording's ``info.player.json`` (``info``, or found next to or above the CSV):
      ``t = gaze_timestamp - start_time_synced_s + start_time_system_s - recording_start_system``;
    - else seconds since the Pupil recording's start (``start_time_synced_s`` of the info file) or,
      without one, since the first gaze sample.

    Samples with confidence below ``min_confidence`` keep their time and get confidence 0.
    """
    path = Path(path)
    src = str(path)
    try:
        f = open(path, newline="", encoding="utf-8-sig")
    except OSError as e:
        raise _fail(src, None, f"cannot read: {e.strerror or e}") from None
    try:
        with f:
            header, time_col, rows = _read_rows(f, src)
    except UnicodeDecodeError as e:
        raise _fail(src, None, f"not a UTF-8 text file (byte {e.start}: {e.reason}); is it a gaze_positions.csv?") from None
    except csv.Error as e:
        raise _fail(src, None, f"not a readable CSV file ({e})") from None
    if not rows:
        raise _fail(src, None, "no gaze samples (header only)")
    a = np.asarray(rows, float)
    ts, conf, xy = a[:, 0], a[:, 1], a[:, 2:4]
    check_samples(ts, xy, conf, src, time_col, "norm_pos_x", "norm_pos_y", "confidence", row_offset=2)
    conf = np.where(conf < min_confidence, 0.0, conf)
    if offset is not None:
        t, clock = ts + float(offset), f"pupil time + {float(offset)} s"
    else:
        info_path = Path(info) if info is not None else find_info(path)
        if recording_start_system is not None:
            if info_path is None:
                raise _fail(src, None, f"aligning to a system-clock start needs the recording's {INFO_FILE}; "
                            "pass info= or offset=")
            i = read_info(info_path)
            t = ts - i["start_time_synced_s"] + i["start_time_system_s"] - float(recording_start_system)
            clock = f"recording clock (system start {float(recording_start_system)})"
        elif info_path is not None:
            t = ts - read_info(info_path)["start_time_synced_s"]
            clock = "s since the Pupil recording's start"
        else:
            t, clock = ts - ts[0], "s since the first gaze sample"
    return GazeSamples(t, xy, conf, clock, src)


def write_pupil_gaze(path: PathLike, samples: GazeSamples, pupil_offset: float = 0.0,
                     world_index: Optional[Sequence[int]] = None) -> Path:
    """Write ``samples`` as a Pupil Player ``gaze_positions.csv`` (timestamps ``t +
    pupil_offset``), atomically; :func:`read_pupil_gaze` with ``offset=-pupil_offset`` reads it back."""
    n = samples.n
    wi = np.zeros(n, int) if world_index is None else np.asarray(world_index, int)
    with atomic_path(path, suffix=".csv") as tmp:
        with open(tmp, "w", newline="", encoding="utf-8") as f:
            w = csv.writer(f)
            w.writerow(["gaze_timestamp", "world_index", "confidence", "norm_pos_x", "norm_pos_y", "base_data"])
            for k in range(n):
                w.writerow([repr(float(samples.t[k] + pupil_offset)), int(wi[k]), repr(float(samples.confidence[k])),
                            repr(float(samples.xy[k, 0])), repr(float(samples.xy[k, 1])), ""])
    return Path(path)
