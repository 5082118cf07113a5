"""Detection and classification metrics of the vision module (paper section 6.1 and 6.3).

mAP@0.5 as the paper (and PASCAL VOC 2010+) computes it: per class, detections of all images are
sorted by score; each is a true positive when it overlaps an unmatched ground-truth box of its
class with IoU >= 0.5, else a false positive (a second detection of a matched box is a false
positive; a detection matched to a box marked ``ignore`` counts as neither); AP is the area under
the precision-recall curve with all-point interpolation (precision made monotone from the right,
summed where recall changes); mAP is the mean over the classes that have ground truth.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

from intent.taxonomy import GRASP_LABELS, GRASP_NAMES, PHASE_COLUMNS

from .boxes import as_boxes, iou_matrix


@dataclass
class ImageDetections:
    boxes: np.ndarray  # (k, 4)
    labels: np.ndarray  # (k,) grasp labels 1..13
    scores: np.ndarray  # (k,)


@dataclass
class ImageTruth:
    boxes: np.ndarray  # (m, 4)
    labels: np.ndarray  # (m,)
    ignore: Optional[np.ndarray] = None  # (m,) bool: too occluded to count either way


def average_precision(recall: np.ndarray, precision: np.ndarray) -> float:
    """All-point interpolated AP of a precision-recall curve (points in score order)."""
    r = np.concatenate([[0.0], np.asarray(recall, float), [1.0]])
    p = np.concatenate([[0.0], np.asarray(precision, float), [0.0]])
    p = np.maximum.accumulate(p[::-1])[::-1]
    i = np.flatnonzero(r[1:] != r[:-1])
    return float(np.sum((r[i + 1] - r[i]) * p[i + 1]))


def match_class(dets: Sequence[ImageDetections], truths: Sequence[ImageTruth], label: int,
                iou_threshold: float = 0.5):
    """Scores, TP flags (after dropping ignored matches) and the number of counted ground-truth
    boxes of class ``label`` over all images."""
    scores: List[float] = []
    tps: List[bool] = []
    n_gt = 0
    for d, g in zip(dets, truths):
        gm = np.asarray(g.labels) == label
        gb = as_boxes(g.boxes)[gm]
        gi = (np.zeros(len(g.labels), bool) if g.ignore is None else np.asarray(g.ignore, bool))[gm]
        n_gt += int((~gi).sum())
        dm = np.asarray(d.labels) == label
        db = as_boxes(d.boxes)[dm]
        ds = np.asarray(d.scores, float)[dm]
        order = np.argsort(-ds, kind="stable")
        used = np.zeros(len(gb), bool)
        ious = iou_matrix(db, gb) if len(gb) else np.zeros((len(db), 0))
        for j in order:
            if len(gb):
                # the best-overlapping box, preferring unmatched counted ones (VOC: best overall)
                k = int(np.argmax(ious[j]))
                best = ious[j, k]
            else:
                best = 0.0
            if best >= iou_threshold:
                if gi[k]:
                    continue  # matched an ignored box: neither TP nor FP
                if not used[k]:
                    used[k] = True
                    scores.append(float(ds[j]))
                    tps.append(True)
                    continue
            scores.append(float(ds[j]))
            tps.append(False)
    return np.asarray(scores), np.asarray(tps, bool), n_gt


def class_ap(dets, truths, label: int, iou_threshold: float = 0.5) -> Tuple[Optional[float], int]:
    """AP of one class (None when the class has no counted ground truth) and its number of
    counted ground-truth boxes."""
    scores, tp, n_gt = match_class(dets, truths, label, iou_threshold)
    if n_gt == 0:
        return None, 0
    if len(scores) == 0:
        return 0.0, n_gt
    order = np.argsort(-scores, kind="stable")
    tp = tp[order]
    ctp = np.cumsum(tp)
    cfp = np.cumsum(~tp)
    return average_precision(ctp / n_gt, ctp / (ctp + cfp)), n_gt


@dataclass
class MapResult:
    map: float
    ap: Dict[str, Optional[float]]  # per grasp name
    n_gt: Dict[str, int] = field(default_factory=dict)
    iou_threshold: float = 0.5

    def as_dict(self) -> Dict[str, object]:
        return {"map": self.map, "iou_threshold": self.iou_threshold, "ap": self.ap, "n_ground_truth": self.n_gt}


def mean_average_precision(dets: Sequence[ImageDetections], truths: Sequence[ImageTruth],
                           labels: Sequence[int] = GRASP_LABELS, iou_threshold: float = 0.5) -> MapResult:
    if len(dets) != len(truths):
        raise ValueError(f"{len(dets)} detection sets for {len(truths)} images")
    ap: Dict[str, Optional[float]] = {}
    n_gt: Dict[str, int] = {}
    for lab in labels:
        ap[GRASP_NAMES[lab]], n_gt[GRASP_NAMES[lab]] = class_ap(dets, truths, lab, iou_threshold)
    vals = [v for v in ap.values() if v is not None]
    return MapResult(float(np.mean(vals)) if vals else float("nan"), ap, n_gt, iou_threshold)


def phase_accuracy(correct: np.ndarray, columns: np.ndarray) -> Dict[str, Optional[float]]:
    """Accuracy per report column (``PHASE_COLUMNS`` index per sample) plus ``total``; None for a
    column without samples."""
    correct = np.asarray(correct, bool)
    columns = np.asarray(columns, int)
    out: Dict[str, Optional[float]] = {}
    for i, name in enumerate(PHASE_COLUMNS):
        m = columns == i
        out[name] = float(correct[m].mean()) if m.any() else None
    out["total"] = float(correct.mean()) if len(correct) else None
    return out
