"""Copy-paste augmentation as in the paper (section 4.1) plus photometric and geometric jitter.

1.-2. Foreground mask of objects and hand, refined with GrabCut and dilated
   (:mod:`intent.vision.masks`; computed once per frame when the frame set is made).
3. The refined mask is slightly dilated (no null gradients at its border) and the foreground is
   Poisson-blended (OpenCV ``seamlessClone``) onto a background image at the same place, so the
   boxes do not move (:func:`paste`).
4. Photometric jitter in HSV with the hue shifted over the whole circle (grasp type must not
   depend on colour; the paper sets darknet's hue to 1.0), saturation and exposure scaled by up to
   ``saturation``/``exposure`` (or their inverse), sensor noise, blur; geometric jitter: scale,
   translation, horizontal flip (no rotation: the paper's angle is 0), boxes transformed with the
   image and clipped; a box left with less than ``min_visible`` of its area is marked ignore.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import List, Optional, Tuple

import numpy as np


def _cv2():
    import cv2

    return cv2


def paste(image: np.ndarray, fg: np.ndarray, background: np.ndarray, mode: str = "normal") -> np.ndarray:
    """Poisson-blend the ``fg`` pixels of ``image`` onto ``background`` (same size, RGB uint8) at
    the same place (``cv2.seamlessClone``); pixels outside the mask's bounding box are the
    background's.  ``mode``: ``normal`` (NORMAL_CLONE) or ``mixed`` (MIXED_CLONE)."""
    cv2 = _cv2()
    if image.shape != background.shape:
        raise ValueError(f"image {image.shape} and background {background.shape} must have the same shape")
    fg = np.asarray(fg, bool)
    if not fg.any():
        return background.copy()
    pad = 4  # seamlessClone ignores the mask's outermost pixels and needs the region inside dst
    src = cv2.copyMakeBorder(image, pad, pad, pad, pad, cv2.BORDER_REFLECT)
    dst = cv2.copyMakeBorder(np.ascontiguousarray(background), pad, pad, pad, pad, cv2.BORDER_REFLECT)
    m = cv2.copyMakeBorder(fg.astype(np.uint8) * 255, pad, pad, pad, pad, cv2.BORDER_CONSTANT, value=0)
    x, y, w, h = cv2.boundingRect(m)
    centre = (x + w // 2, y + h // 2)  # seamlessClone puts the box's top-left at centre - size // 2
    flag = cv2.MIXED_CLONE if mode == "mixed" else cv2.NORMAL_CLONE
    try:
        out = cv2.seamlessClone(src, dst, m, centre, flag)[pad:-pad, pad:-pad]
    except cv2.error:  # slivers (1-2 px wide) leave the Poisson solver nothing inside: copy them
        out = background.copy()
        out[fg] = image[fg]
    return out


def photometric(image: np.ndarray, rng: np.random.Generator, hue: float = 1.0, saturation: float = 1.5,
                exposure: float = 1.5, noise: float = 4.0, blur: float = 0.2) -> np.ndarray:
    """HSV jitter (hue shifted by up to ``hue`` of the circle, saturation and value scaled by a
    factor in [1/s, s]), Gaussian noise with sd up to ``noise``, a 3x3 blur with probability
    ``blur``."""
    cv2 = _cv2()
    hsv = cv2.cvtColor(image, cv2.COLOR_RGB2HSV).astype(np.float32)  # H in [0, 180)

    def scale(s: float) -> float:
        if s <= 1.0:
            return 1.0
        f = rng.uniform(1.0, s)
        return f if rng.random() < 0.5 else 1.0 / f

    hsv[..., 0] = (hsv[..., 0] + rng.uniform(-hue, hue) * 180.0) % 180.0
    hsv[..., 1] = np.clip(hsv[..., 1] * scale(saturation), 0, 255)
    hsv[..., 2] = np.clip(hsv[..., 2] * scale(exposure), 0, 255)
    out = cv2.cvtColor(hsv.astype(np.uint8), cv2.COLOR_HSV2RGB)
    if rng.random() < blur:
        out = cv2.GaussianBlur(out, (3, 3), 0)
    if noise > 0:
        sd = rng.uniform(0, noise)
        out = np.clip(out.astype(np.float32) + rng.normal(0, sd, out.shape), 0, 255).astype(np.uint8)
    return out


def geometric(image: np.ndarray, boxes: np.ndarray, rng: np.random.Generator,
              scale: Tuple[float, float] = (0.95, 1.05), translate: float = 0.1, flip: bool = True,
              fill: int = 114) -> Tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Random scale about the image centre, translation (fraction of the size) and horizontal flip.

    Returns ``(image, boxes, visible, matrix)``: boxes transformed and clipped to the image,
    ``visible`` the fraction of each transformed box inside the image, ``matrix`` the 2 x 3 affine
    map of image coordinates (apply it to masks with :func:`warp_mask`)."""
    cv2 = _cv2()
    h, w = image.shape[:2]
    s = float(rng.uniform(*scale))
    f = -1.0 if (flip and rng.random() < 0.5) else 1.0
    tx, ty = rng.uniform(-translate, translate) * w, rng.uniform(-translate, translate) * h
    # continuous coordinates: X' = f s (X - w/2) + w/2 + tx
    M = np.array([[f * s, 0.0, (1 - f * s) * w / 2 + tx], [0.0, s, (1 - s) * h / 2 + ty]])
    # cv2 maps pixel centres (X - 0.5): shift into and out of that convention
    Mc = M.copy()
    Mc[:, 2] += M[:, :2] @ np.array([0.5, 0.5]) - 0.5
    out = cv2.warpAffine(image, Mc, (w, h), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                         borderValue=(fill, fill, fill))
    b = transform_boxes(boxes, M)
    clipped = np.column_stack([np.clip(b[:, 0], 0, w), np.clip(b[:, 1], 0, h),
                               np.clip(b[:, 2], 0, w), np.clip(b[:, 3], 0, h)]) if len(b) else b
    a0 = (b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1]) if len(b) else np.zeros(0)
    a1 = np.clip(clipped[:, 2] - clipped[:, 0], 0, None) * np.clip(clipped[:, 3] - clipped[:, 1], 0, None) if len(b) else np.zeros(0)
    visible = np.where(a0 > 0, a1 / np.maximum(a0, 1e-12), 0.0)
    return out, clipped, visible, M


def transform_boxes(boxes: np.ndarray, M: np.ndarray) -> np.ndarray:
    """Axis-aligned boxes under a scale/translate/flip affine map (no rotation)."""
    b = np.asarray(boxes, float).reshape(-1, 4)
    xs = b[:, [0, 2]] * M[0, 0] + M[0, 2]
    ys = b[:, [1, 3]] * M[1, 1] + M[1, 2]
    return np.column_stack([xs.min(1), ys.min(1), xs.max(1), ys.max(1)])


def warp_mask(mask: np.ndarray, M: np.ndarray) -> np.ndarray:
    """A mask (bool or integer codes) under the map of :func:`geometric` (nearest neighbour)."""
    cv2 = _cv2()
    h, w = mask.shape[:2]
    Mc = M.copy()
    Mc[:, 2] += M[:, :2] @ np.array([0.5, 0.5]) - 0.5
    return cv2.warpAffine(np.asarray(mask, np.uint8), Mc, (w, h), flags=cv2.INTER_NEAREST,
                          borderMode=cv2.BORDER_CONSTANT, borderValue=0)


@dataclass(frozen=True)
class AugmentConfig:
    """Training-time augmentation.  ``paste``: probability of copy-paste onto a background."""

    paste: float = 0.5
    hue: float = 1.0
    saturation: float = 1.5
    exposure: float = 1.5
    noise: float = 4.0
    blur: float = 0.2
    # narrow: several labels are cylinders that differ only in size (hue is randomized, so pixel
    # size in the table's perspective is the cue), and rescaling the image lies about it
    scale: Tuple[float, float] = (0.95, 1.05)
    translate: float = 0.1
    flip: bool = True
    min_visible: float = 0.5

    def as_dict(self):
        from dataclasses import asdict

        return asdict(self)


class Augmenter:
    """Applies :class:`AugmentConfig` to one training frame: ``(image, fg, boxes, labels, rng,
    ignore=None) -> (image, boxes, labels, ignore)``; ``ignore`` flags boxes already too cut to
    count.  ``backgrounds``: RGB images at least the frame size."""

    def __init__(self, config: AugmentConfig = AugmentConfig(), backgrounds: Optional[List[np.ndarray]] = None):
        self.config = config
        self.backgrounds = backgrounds or []

    def __call__(self, image: np.ndarray, fg: Optional[np.ndarray], boxes: np.ndarray, labels: np.ndarray,
                 rng: np.random.Generator, ignore: Optional[np.ndarray] = None):
        from .backgrounds import random_crop

        c = self.config
        h, w = image.shape[:2]
        img = image
        if self.backgrounds and fg is not None and rng.random() < c.paste:
            img = paste(img, fg, random_crop(rng, self.backgrounds, (w, h)))
        img = photometric(img, rng, c.hue, c.saturation, c.exposure, c.noise, c.blur)
        img, b, visible, _ = geometric(img, boxes, rng, c.scale, c.translate, c.flip)
        keep = (b[:, 2] - b[:, 0] >= 1) & (b[:, 3] - b[:, 1] >= 1) if len(b) else np.zeros(0, bool)
        prior = np.zeros(len(b), bool) if ignore is None else np.asarray(ignore, bool)
        return img, b[keep], np.asarray(labels)[keep], (visible < c.min_visible)[keep] | prior[keep]
