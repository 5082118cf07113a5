"""Foreground masks for copy-paste (paper section 4.1, steps 1-2): the objects' and hand's
segmentation masks refined with GrabCut (Rother et al. 2004) and slightly dilated.

Computed once per training frame when the frame set is rendered (``scripts/_vision_data.py``
fingerprints this file, not the augmentation, so changing the augmentation keeps the cache).
"""

from __future__ import annotations

from typing import Optional, Sequence

import numpy as np


def _cv2():
    import cv2

    return cv2


HAND_CODE = 2  # entity codes >= this are foreground (2 hand, 3.. objects; intent.vision.dataset)


def refine_mask(image: np.ndarray, mask: np.ndarray, box: Optional[Sequence[int]] = None, margin: int = 16,
                band: int = 3, iterations: int = 2) -> np.ndarray:
    """GrabCut refinement of one object's ``mask`` (bool (H, W)) in ``image`` (RGB uint8).

    Seeds as in the paper: the mask is definite foreground and everything outside ``box``
    (x0, y0, x1, y1; default the mask's bounding box) definite background.  The paper makes the
    rest of the box possible foreground; with masks as tight as a segmentation rendering (or a
    good instance segmenter) only a ``band`` of pixels around the mask is uncertain, so the box
    beyond that band is possible background (``band=None``: the paper's seeding).  GrabCut runs
    on the box grown by ``margin`` pixels (its background model).  Returns a bool mask of the
    same shape; an empty mask, or one GrabCut cannot model (no background around it), comes back
    unchanged.
    """
    cv2 = _cv2()
    mask = np.asarray(mask, bool)
    if not mask.any():
        return mask.copy()
    h, w = mask.shape
    if box is None:
        vv, uu = np.nonzero(mask)
        box = (uu.min(), vv.min(), uu.max() + 1, vv.max() + 1)
    x0, y0, x1, y1 = (int(v) for v in box)
    cx0, cy0 = max(0, x0 - margin), max(0, y0 - margin)
    cx1, cy1 = min(w, x1 + margin), min(h, y1 + margin)
    m = mask[cy0:cy1, cx0:cx1]
    gc = np.full(m.shape, cv2.GC_BGD, np.uint8)
    inside = (slice(y0 - cy0, y1 - cy0), slice(x0 - cx0, x1 - cx0))
    if band is None:
        gc[inside] = cv2.GC_PR_FGD
    else:
        gc[inside] = cv2.GC_PR_BGD
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * band + 1, 2 * band + 1))
        near = cv2.dilate(m.astype(np.uint8), k) > 0
        box_m = np.zeros(m.shape, bool)
        box_m[inside] = True
        gc[near & box_m] = cv2.GC_PR_FGD
    gc[m] = cv2.GC_FGD
    if not (gc == cv2.GC_BGD).any() or not (gc == cv2.GC_PR_FGD).any():
        return mask.copy()
    crop = np.ascontiguousarray(image[cy0:cy1, cx0:cx1, ::-1])  # OpenCV wants BGR
    bgd, fgd = np.zeros((1, 65), np.float64), np.zeros((1, 65), np.float64)
    try:
        cv2.grabCut(crop, gc, None, bgd, fgd, int(iterations), cv2.GC_INIT_WITH_MASK)
    except cv2.error:
        return mask.copy()
    out = mask.copy()
    out[cy0:cy1, cx0:cx1] |= (gc == cv2.GC_FGD) | (gc == cv2.GC_PR_FGD)
    return out


def foreground_mask(image: np.ndarray, entity: np.ndarray, refine: bool = True, dilate: int = 1,
                    min_code: int = HAND_CODE) -> np.ndarray:
    """Union of the (GrabCut-refined) masks of every entity ``>= min_code`` (hand and objects),
    dilated by ``dilate`` pixels."""
    cv2 = _cv2()
    entity = np.asarray(entity)
    fg = entity >= min_code
    if refine:
        for code in np.unique(entity[fg]):
            fg |= refine_mask(image, entity == code)
    if dilate > 0 and fg.any():
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * dilate + 1, 2 * dilate + 1))
        fg = cv2.dilate(fg.astype(np.uint8), k) > 0
    return fg
