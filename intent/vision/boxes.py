"""Axis-aligned boxes ``(x0, y0, x1, y1)`` in continuous image coordinates (the image spans
[0, W] x [0, H]; a box from a segmentation mask ``mask[y0:y1, x0:x1]`` is the same numbers):
intersection over union and non-maximum suppression."""

from __future__ import annotations

import numpy as np


def as_boxes(boxes) -> np.ndarray:
    b = np.asarray(boxes, float)
    if b.size == 0:
        return np.zeros((0, 4))
    if b.ndim != 2 or b.shape[1] != 4:
        raise ValueError(f"boxes must be an (n, 4) array of x0, y0, x1, y1, got shape {b.shape}")
    return b


def area(boxes) -> np.ndarray:
    b = as_boxes(boxes)
    return np.clip(b[:, 2] - b[:, 0], 0, None) * np.clip(b[:, 3] - b[:, 1], 0, None)


def iou_matrix(a, b) -> np.ndarray:
    """(len(a), len(b)) intersection over union; 0 where a union is empty."""
    a, b = as_boxes(a), as_boxes(b)
    x0 = np.maximum(a[:, None, 0], b[None, :, 0])
    y0 = np.maximum(a[:, None, 1], b[None, :, 1])
    x1 = np.minimum(a[:, None, 2], b[None, :, 2])
    y1 = np.minimum(a[:, None, 3], b[None, :, 3])
    inter = np.clip(x1 - x0, 0, None) * np.clip(y1 - y0, 0, None)
    union = area(a)[:, None] + area(b)[None, :] - inter
    return np.where(union > 0, inter / np.where(union > 0, union, 1.0), 0.0)


def nms(boxes, scores, iou_threshold: float = 0.5, max_keep: int = 0) -> np.ndarray:
    """Greedy non-maximum suppression: indices of the kept boxes, best score first.  A box is
    dropped when its IoU with a kept, better-scoring box exceeds ``iou_threshold``; ties in score
    keep the lower index.  ``max_keep`` > 0 stops after that many."""
    b = as_boxes(boxes)
    s = np.asarray(scores, float).reshape(-1)
    if len(s) != len(b):
        raise ValueError(f"{len(b)} boxes but {len(s)} scores")
    order = np.argsort(-s, kind="stable")
    keep = []
    suppressed = np.zeros(len(b), bool)
    ious = iou_matrix(b, b)
    for i in order:
        if suppressed[i]:
            continue
        keep.append(int(i))
        if max_keep and len(keep) >= max_keep:
            break
        suppressed |= ious[i] > iou_threshold
    return np.asarray(keep, int)


def box_point_distance(boxes, point) -> np.ndarray:
    """Euclidean distance from ``point`` (X, Y) to each box (0 inside or on the edge)."""
    b = as_boxes(boxes)
    x, y = float(point[0]), float(point[1])
    dx = np.maximum.reduce([b[:, 0] - x, np.zeros(len(b)), x - b[:, 2]])
    dy = np.maximum.reduce([b[:, 1] - y, np.zeros(len(b)), y - b[:, 3]])
    return np.hypot(dx, dy)
