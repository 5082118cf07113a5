"""Labelled egocentric frames on disk: one ``.npz`` per split (``numpy.savez_compressed``, read
with ``allow_pickle=False``), written atomically.

================ ===================== ========================================================
field            type                  meaning
================ ===================== ========================================================
images           uint8 (N, H, W, 3)    RGB frames of the world camera
entity           uint8 (N, H, W)       0 background, 1 table, 2 hand, 3.. objects of the frame
fg               bool (N, H, W)        foreground for copy-paste (objects and hand, refined)
boxes            float32 (M, 4)        x0, y0, x1, y1 of every visible object (x1, y1 exclusive)
box_frame        int32 (M,)            frame of each box
box_label        int8 (M,)             grasp label 1..13 (intent.taxonomy)
box_pixels       int32 (M,)            visible pixels of the object
box_entity       uint8 (M,)            the object's code in ``entity``
box_object       int16 (M,)            object id (index into ``object_names``)
box_target       bool (M,)             the object of the trial (the one the person handles)
t                float32 (N,)          s from the trial's cue
column           int8 (N,)             report column (intent.taxonomy.PHASE_COLUMNS index)
gaze_xy          float32 (N, 2)        gaze, normalised image coordinates, origin bottom-left
gaze_confidence  float32 (N,)          0 in blinks and dropouts
target_label     int8 (N,)             grasp label of the trial's object
key              int32 (N, 4)          subject, session index, object id, trial
object_names     str (K,)              names of the object ids
meta             str scalar            JSON: how the frames were made
format_version   int scalar            2 (1: no checksum; still read, unverified)
checksum         str scalar            SHA-256 over every other field (``intent.npzfile.checksum``)
================ ===================== ========================================================

A frame set is what the detector trains and is evaluated on; real recordings can be brought
into the same format (any source of boxes and masks).  Errors name the file and the field.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Sequence, Union

import numpy as np

from intent.fileio import atomic_path
from intent.npzfile import checksum, read_npz
from intent.taxonomy import GRASP_LABELS, PHASE_COLUMNS

from .metrics import ImageTruth

FORMAT_VERSION = 2  # 2: adds ``checksum``
PathLike = Union[str, Path]

FRAME_FIELDS = ("images", "entity", "fg", "t", "column", "gaze_xy", "gaze_confidence", "target_label", "key")
BOX_FIELDS = ("boxes", "box_frame", "box_label", "box_pixels", "box_entity", "box_object", "box_target")
DTYPES = {
    "images": np.uint8, "entity": np.uint8, "fg": np.bool_, "t": np.float32, "column": np.int8,
    "gaze_xy": np.float32, "gaze_confidence": np.float32, "target_label": np.int8, "key": np.int32,
    "boxes": np.float32, "box_frame": np.int32, "box_label": np.int8, "box_pixels": np.int32,
    "box_entity": np.uint8, "box_object": np.int16, "box_target": np.bool_,
}


class FrameSetError(ValueError):
    """A frame set that is missing, unreadable or invalid; the message names file and field."""


@dataclass
class FrameSet:
    images: np.ndarray
    entity: np.ndarray
    fg: np.ndarray
    t: np.ndarray
    column: np.ndarray
    gaze_xy: np.ndarray
    gaze_confidence: np.ndarray
    target_label: np.ndarray
    key: np.ndarray
    boxes: np.ndarray
    box_frame: np.ndarray
    box_label: np.ndarray
    box_pixels: np.ndarray
    box_entity: np.ndarray
    box_object: np.ndarray
    box_target: np.ndarray
    object_names: np.ndarray
    meta: Dict[str, Any] = field(default_factory=dict)
    source: str = "<memory>"

    def __post_init__(self) -> None:
        for name, dt in DTYPES.items():
            value = getattr(self, name)
            if np.asarray(value).dtype.kind not in "biuf":
                raise FrameSetError(f"{self.source}: field '{name}': must be numeric ({np.dtype(dt).name}), "
                                    f"got {np.asarray(value).dtype}")
            setattr(self, name, np.asarray(value).astype(dt, copy=False))
        self.object_names = np.asarray(self.object_names, str)
        self._starts = None
        self.validate()

    # --- shape ---------------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self.images)

    @property
    def size(self):
        """(width, height) of the frames."""
        return int(self.images.shape[2]), int(self.images.shape[1])

    def validate(self) -> None:
        src = self.source

        def fail(name: str, msg: str) -> FrameSetError:
            return FrameSetError(f"{src}: field '{name}': {msg}")

        im = self.images
        if im.ndim != 4 or im.shape[3] != 3:
            raise fail("images", f"must be (N, H, W, 3) uint8, got shape {im.shape}")
        n, h, w = im.shape[:3]
        want = {"entity": (n, h, w), "fg": (n, h, w), "t": (n,), "column": (n,), "gaze_xy": (n, 2),
                "gaze_confidence": (n,), "target_label": (n,), "key": (n, 4)}
        for name, shape in want.items():
            if getattr(self, name).shape != shape:
                raise fail(name, f"must have shape {shape}, got {getattr(self, name).shape}")
        if self.object_names.ndim != 1:
            raise fail("object_names", f"must be a list of names (1-D), got shape {self.object_names.shape}")
        m = len(self.boxes) if self.boxes.ndim else 0
        if self.boxes.shape != (m, 4):
            raise fail("boxes", f"must have shape (M, 4), got {self.boxes.shape}")
        for name in BOX_FIELDS[1:]:
            if getattr(self, name).shape != (m,):
                raise fail(name, f"must have shape ({m},), got {getattr(self, name).shape}")
        if m and (self.box_frame.min() < 0 or self.box_frame.max() >= n or np.any(np.diff(self.box_frame) < 0)):
            raise fail("box_frame", f"must index frames 0..{n - 1} in non-decreasing order")
        if m and not np.isin(self.box_label, GRASP_LABELS).all():
            raise fail("box_label", f"grasp labels must be in 1..13, got {sorted(set(self.box_label.tolist()))}")
        if m and (np.any(self.boxes[:, 2] <= self.boxes[:, 0]) or np.any(self.boxes[:, 3] <= self.boxes[:, 1])):
            raise fail("boxes", "every box needs x1 > x0 and y1 > y0")
        if n and not np.isin(self.target_label, GRASP_LABELS).all():
            raise fail("target_label", "grasp labels must be in 1..13")
        if n and (self.column.min() < 0 or self.column.max() >= len(PHASE_COLUMNS)):
            raise fail("column", f"must index PHASE_COLUMNS 0..{len(PHASE_COLUMNS) - 1}")
        if m and (self.box_object.min() < 0 or self.box_object.max() >= len(self.object_names)):
            raise fail("box_object", f"must index object_names 0..{len(self.object_names) - 1}")

    # --- access --------------------------------------------------------------------------
    def box_slice(self, i: int) -> slice:
        if self._starts is None:
            self._starts = np.searchsorted(self.box_frame, np.arange(len(self) + 1))
        return slice(int(self._starts[i]), int(self._starts[i + 1]))

    def truth(self, i: int, min_pixels: int = 0) -> ImageTruth:
        """Ground truth of frame ``i``; boxes with fewer than ``min_pixels`` visible pixels are
        marked ignore (too occluded to count either way)."""
        s = self.box_slice(i)
        return ImageTruth(self.boxes[s].astype(float), self.box_label[s].astype(int),
                          self.box_pixels[s] < min_pixels)

    def target_box(self, i: int):
        """Box of the trial's object in frame ``i`` (None when it is not visible)."""
        s = self.box_slice(i)
        k = np.flatnonzero(self.box_target[s])
        return self.boxes[s][k[0]].astype(float) if len(k) else None

    def subset(self, frames: Sequence[int]) -> "FrameSet":
        """The frames ``frames`` (in that order) as a new frame set."""
        idx = np.asarray(frames, int)
        parts = [np.arange(self.box_slice(i).start, self.box_slice(i).stop) for i in idx]
        b = np.concatenate(parts) if parts else np.zeros(0, int)
        new_frame = np.concatenate([np.full(len(p), j) for j, p in enumerate(parts)]) if parts else np.zeros(0, int)
        kw = {name: getattr(self, name)[idx] for name in FRAME_FIELDS}
        kw.update({name: getattr(self, name)[b] for name in BOX_FIELDS})
        kw["box_frame"] = new_frame
        return FrameSet(**kw, object_names=self.object_names, meta=dict(self.meta), source=self.source)

    @classmethod
    def concat(cls, sets: Sequence["FrameSet"]) -> "FrameSet":
        if not sets:
            raise ValueError("nothing to concatenate")
        names = sets[0].object_names
        for s in sets[1:]:
            if not np.array_equal(s.object_names, names):
                raise ValueError("frame sets with different object_names cannot be concatenated")
        offsets = np.cumsum([0] + [len(s) for s in sets[:-1]])
        kw = {name: np.concatenate([getattr(s, name) for s in sets]) for name in FRAME_FIELDS + BOX_FIELDS}
        kw["box_frame"] = np.concatenate([s.box_frame + o for s, o in zip(sets, offsets)])
        return cls(**kw, object_names=names, meta=dict(sets[0].meta))

    # --- files ---------------------------------------------------------------------------
    def save(self, path: PathLike) -> Path:
        arrays = {name: getattr(self, name) for name in FRAME_FIELDS + BOX_FIELDS}
        arrays["object_names"] = self.object_names
        arrays["meta"] = np.asarray(json.dumps(self.meta, allow_nan=False))
        arrays["format_version"] = np.asarray(FORMAT_VERSION)
        arrays["checksum"] = np.str_(checksum(arrays))
        with atomic_path(path, suffix=".npz") as tmp:
            np.savez_compressed(tmp, **arrays)
        return Path(path)

    @classmethod
    def load(cls, path: PathLike) -> "FrameSet":
        """Read and verify a frame set; version 1 files (no checksum) are read unverified."""
        path = Path(path)
        src = str(path)
        arrays = read_npz(path, FrameSetError)
        for name in FRAME_FIELDS + BOX_FIELDS + ("object_names",):
            if name not in arrays:
                raise FrameSetError(f"{src}: field '{name}': missing (not a frame set?)")
        version = _version(src, arrays)
        if version >= 2 or "checksum" in arrays:  # a checksum is always verified, whatever the version
            if "checksum" not in arrays:
                raise FrameSetError(f"{src}: field 'checksum': missing (a version {version} file has one)")
            if str(arrays["checksum"]) != checksum(arrays):
                raise FrameSetError(f"{src}: field 'checksum': does not match the contents: the file was changed "
                                    "or damaged; rebuild it (envs.frame_sets.load_or_build does)")
        try:
            meta = json.loads(str(arrays["meta"])) if "meta" in arrays else {}
        except ValueError as e:
            raise FrameSetError(f"{src}: field 'meta': not JSON ({e})") from None
        if not isinstance(meta, dict):
            raise FrameSetError(f"{src}: field 'meta': must be a JSON object, got {type(meta).__name__}")
        kw = {name: arrays[name] for name in FRAME_FIELDS + BOX_FIELDS + ("object_names",)}
        return cls(**kw, meta=meta, source=src)


def _version(src: str, arrays: Dict[str, np.ndarray]) -> int:
    if "format_version" not in arrays:
        return 1
    v = arrays["format_version"]
    if v.shape != () or v.dtype.kind not in "iu":
        raise FrameSetError(f"{src}: field 'format_version': must be an integer scalar, got {v.dtype} {v.shape}")
    version = int(v)
    if not 1 <= version <= FORMAT_VERSION:
        raise FrameSetError(f"{src}: field 'format_version': {version}; this reader reads 1..{FORMAT_VERSION}")
    return version


def truths(frames: FrameSet, min_pixels: int = 0) -> List[ImageTruth]:
    return [frames.truth(i, min_pixels) for i in range(len(frames))]
