"""Vision evidence from detections and gaze (paper section 4): the detected box nearest the gaze
point is the object of interest and its probability vector over the 13 grasp labels is the
evidence passed to fusion.

With no confident gaze (a blink, a dropout, low tracker confidence), no detection, or no box
within ``max_distance_deg`` of the gaze, the evidence is uniform over the labels and flagged
missing, so a fusion rule can tell "vision says nothing" from "vision is unsure".  Distances
are visual angles (the world camera's field of view gives the pinhole focal lengths), the
distance to a box being 0 inside it; among boxes containing the gaze the one whose centre is
nearest wins.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional, Sequence, Tuple

import numpy as np

from intent.taxonomy import GRASP_LABELS

from .gaze_io import norm_to_image

CAMERA_FOV_DEG = (99.0, 53.0)  # the Pupil Core world camera of the paper
REASONS = ("ok", "no_gaze", "no_detection", "too_far")


@dataclass(frozen=True)
class EvidenceConfig:
    min_confidence: float = 0.6  # gaze below this confidence is no gaze
    max_distance_deg: float = 4.0  # a box farther from the gaze than this is not looked at
    min_score: float = 0.3  # detections below this objectness are ignored
    fov_deg: Tuple[float, float] = CAMERA_FOV_DEG


@dataclass
class VisionEvidence:
    probs: np.ndarray  # (13,) over ``labels``, sums to 1
    missing: bool
    reason: str  # one of REASONS
    box_index: int = -1  # index into the detections, -1 when missing
    box: Optional[np.ndarray] = None
    distance_deg: float = math.inf
    score: float = 0.0
    labels: Tuple[int, ...] = GRASP_LABELS

    @property
    def label(self) -> Optional[int]:
        """The most probable grasp label, None when the evidence is missing."""
        return None if self.missing else int(self.labels[int(np.argmax(self.probs))])


def uniform(n: int = len(GRASP_LABELS)) -> np.ndarray:
    return np.full(n, 1.0 / n)


def _rays(X: np.ndarray, Y: np.ndarray, size: Tuple[int, int], fov_deg: Tuple[float, float]) -> np.ndarray:
    w, h = size
    fx = w / (2 * math.tan(math.radians(fov_deg[0]) / 2))
    fy = h / (2 * math.tan(math.radians(fov_deg[1]) / 2))
    r = np.stack([(np.asarray(X, float) - w / 2) / fx, (np.asarray(Y, float) - h / 2) / fy,
                  np.ones(np.shape(X))], -1)
    return r / np.linalg.norm(r, axis=-1, keepdims=True)


def angular_distance_deg(boxes: np.ndarray, point: Sequence[float], size: Tuple[int, int],
                         fov_deg: Tuple[float, float] = CAMERA_FOV_DEG) -> np.ndarray:
    """Visual angle (deg) from image point (X, Y) to the nearest point of each box."""
    b = np.asarray(boxes, float).reshape(-1, 4)
    X, Y = float(point[0]), float(point[1])
    nx = np.clip(X, b[:, 0], b[:, 2])
    ny = np.clip(Y, b[:, 1], b[:, 3])
    g = _rays(np.array(X), np.array(Y), size, fov_deg)
    r = _rays(nx, ny, size, fov_deg)
    # atan2 of |cross| and dot: exact 0 for the same ray (ties inside boxes stay ties)
    return np.degrees(np.arctan2(np.linalg.norm(np.cross(r, g), axis=-1), r @ g))


def select_evidence(boxes: np.ndarray, scores: np.ndarray, probs: np.ndarray, gaze_xy: Sequence[float],
                    gaze_confidence: float, image_size: Tuple[int, int],
                    config: EvidenceConfig = EvidenceConfig(), labels: Tuple[int, ...] = GRASP_LABELS) -> VisionEvidence:
    """The evidence of one frame: detections (``boxes`` (k, 4) image coordinates, ``scores``
    (k,), ``probs`` (k, C)), gaze in normalised coordinates (origin bottom-left) with its
    confidence, ``image_size`` (width, height) of the image the boxes are in."""
    n = len(labels)
    gx = np.asarray(gaze_xy, float).reshape(-1)
    if not (gaze_confidence >= config.min_confidence) or gx.size != 2 or not np.all(np.isfinite(gx)):
        return VisionEvidence(uniform(n), True, "no_gaze", labels=labels)
    b = np.asarray(boxes, float).reshape(-1, 4)
    s = np.asarray(scores, float).reshape(-1)
    ok = s >= config.min_score
    if not ok.any():
        return VisionEvidence(uniform(n), True, "no_detection", labels=labels)
    idx = np.flatnonzero(ok)
    X, Y = norm_to_image(gx, *image_size)
    d = angular_distance_deg(b[idx], (X, Y), image_size, config.fov_deg)
    centre = np.hypot((b[idx, 0] + b[idx, 2]) / 2 - X, (b[idx, 1] + b[idx, 3]) / 2 - Y)
    j = int(np.lexsort((centre, d))[0])
    k = int(idx[j])
    if d[j] > config.max_distance_deg:
        return VisionEvidence(uniform(n), True, "too_far", distance_deg=float(d[j]), labels=labels)
    p = np.asarray(probs, float)[k]
    return VisionEvidence(p / p.sum(), False, "ok", k, b[k].copy(), float(d[j]), float(s[k]), labels)


def evidence_from_detections(dets, gaze_xy, gaze_confidence, image_size,
                             config: EvidenceConfig = EvidenceConfig()) -> VisionEvidence:
    """:func:`select_evidence` for a :class:`intent.vision.detector.Detections`."""
    return select_evidence(dets.boxes, dets.scores, dets.probs, gaze_xy, gaze_confidence, image_size, config,
                           tuple(dets.label_set))
