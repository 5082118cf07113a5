"""Background images for copy-paste augmentation: any folder of photos, or a procedural set of
indoor-like scenes that the project generates offline and caches in a folder.

The paper pasted its objects into NYU Depth V2 indoor scenes; that data set is not shipped
here.  :func:`generate_backgrounds` draws rooms instead: a wall with a lighting gradient and a
floor or table top in perspective (wood, tiles, carpet, stone), furniture (cabinets, shelves,
doors, windows, picture frames), clutter, a light pool and sensor noise.  They only have to look
unlike the simulator's table so that the detector learns that the background does not matter;
real photos (``--backgrounds DIR``) work the same way.
"""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional, Sequence, Tuple, Union

import numpy as np

PathLike = Union[str, Path]
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".webp")
DEFAULT_SIZE = (480, 270)  # generated images, width x height (cropped/resized when used)
DEFAULT_COUNT = 200

_PALETTE = np.array([  # wall, furniture and floor colours of homes and offices, RGB
    [233, 226, 212], [210, 200, 185], [190, 196, 200], [160, 170, 160], [225, 215, 190],
    [170, 120, 80], [120, 80, 50], [200, 170, 130], [90, 90, 95], [240, 240, 235],
    [140, 150, 170], [180, 90, 70], [100, 120, 90], [60, 60, 70], [215, 185, 150],
], np.float32)


def _color(rng: np.random.Generator, jitter: float = 25.0) -> np.ndarray:
    return np.clip(_PALETTE[rng.integers(len(_PALETTE))] + rng.normal(0, jitter, 3), 0, 255)


def _texture(rng: np.random.Generator, h: int, w: int) -> np.ndarray:
    """(h, w) texture in about [-1, 1]: wood grain, tiles, carpet or stone."""
    import cv2

    kind = rng.integers(4)
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    if kind == 0:  # wood
        warp = cv2.GaussianBlur(rng.normal(0, 1, (h, w)).astype(np.float32), (0, 0), 8) * 40
        f = rng.uniform(0.05, 0.2)
        return np.sin((yy + warp) * f) * 0.6 + rng.normal(0, 0.15, (h, w))
    if kind == 1:  # tiles
        p = int(rng.integers(12, 40))
        lines = ((xx % p) < 2) | ((yy % p) < 2)
        return np.where(lines, -1.0, 0.2 * rng.normal(0, 1, (h, w))).astype(np.float32)
    if kind == 2:  # carpet
        return cv2.GaussianBlur(rng.normal(0, 1, (h, w)).astype(np.float32), (0, 0), 1.2) * 1.5
    return cv2.GaussianBlur(rng.normal(0, 1, (h, w)).astype(np.float32), (0, 0), rng.uniform(3, 10)) * 4


def indoor_scene(rng: np.random.Generator, size: Tuple[int, int] = DEFAULT_SIZE) -> np.ndarray:
    """One procedural indoor-like RGB uint8 image of ``size`` (width, height)."""
    import cv2

    w, h = size
    img = np.empty((h, w, 3), np.float32)
    horizon = int(h * rng.uniform(0.25, 0.7))
    # wall: colour with a vertical lighting gradient
    wall = _color(rng)
    grad = np.linspace(rng.uniform(0.75, 1.1), rng.uniform(0.75, 1.1), h, dtype=np.float32)[:, None, None]
    img[:] = wall * grad
    # floor / table top, with a texture compressed towards the horizon (perspective)
    floor = _color(rng)
    fh = h - horizon
    if fh > 0:
        tex = _texture(rng, fh, w)
        rows = np.linspace(0, 1, fh, dtype=np.float32) ** 1.5 * (fh - 1)
        tex = tex[rows.astype(int)]
        img[horizon:] = floor * (1 + 0.18 * tex[..., None]) * np.linspace(0.8, 1.1, fh, dtype=np.float32)[:, None, None]
    # furniture on the wall line: cabinets, shelves, doors, windows, frames
    for _ in range(int(rng.integers(2, 7))):
        fw, fhh = int(rng.uniform(0.08, 0.45) * w), int(rng.uniform(0.1, 0.6) * h)
        x0 = int(rng.uniform(-0.1, 1.0) * w)
        y1 = horizon + int(rng.uniform(-0.05, 0.15) * h)
        y0 = y1 - fhh
        kind = rng.integers(4)
        c = _color(rng)
        if kind == 3:  # window: bright, with a cross
            c = np.clip(np.array([220, 230, 245]) + rng.normal(0, 15, 3), 0, 255)
            y0 = int(rng.uniform(0.02, 0.3) * h)
            y1 = y0 + fhh // 2
        cv2.rectangle(img, (x0, y0), (x0 + fw, y1), c.tolist(), -1)
        shade = (c * 0.6).tolist()
        cv2.rectangle(img, (x0, y0), (x0 + fw, y1), shade, max(1, int(rng.integers(1, 4))))
        if kind == 1:  # shelf lines with things on them
            for yy in range(y0, y1, max(8, fhh // int(rng.integers(2, 5)))):
                cv2.line(img, (x0, yy), (x0 + fw, yy), shade, 2)
                for _ in range(int(rng.integers(0, 5))):
                    bx = int(rng.uniform(x0, x0 + fw))
                    bw, bh = int(rng.integers(3, 12)), int(rng.integers(5, 20))
                    cv2.rectangle(img, (bx, yy - bh), (bx + bw, yy), _color(rng, 60).tolist(), -1)
        elif kind in (0, 3):
            cv2.line(img, (x0 + fw // 2, y0), (x0 + fw // 2, y1), shade, 2)
            if kind == 3:
                cv2.line(img, (x0, (y0 + y1) // 2), (x0 + fw, (y0 + y1) // 2), shade, 2)
    # clutter: blobs and boxes of random colours, mostly on the floor / table
    for _ in range(int(rng.integers(3, 15))):
        cx, cy = int(rng.uniform(0, w)), int(rng.uniform(horizon * 0.5, h))
        c = np.clip(rng.uniform(0, 255, 3), 0, 255).tolist()
        if rng.random() < 0.5:
            cv2.ellipse(img, (cx, cy), (int(rng.integers(3, 30)), int(rng.integers(3, 20))),
                        float(rng.uniform(0, 180)), 0, 360, c, -1)
        else:
            cv2.rectangle(img, (cx, cy), (cx + int(rng.integers(4, 40)), cy + int(rng.integers(4, 30))), c, -1)
    # a pool of light, vignetting, blur, noise
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    lx, ly = rng.uniform(0, w), rng.uniform(0, h)
    r = rng.uniform(0.3, 1.0) * w
    light = 1 + rng.uniform(0.0, 0.35) * np.exp(-((xx - lx) ** 2 + (yy - ly) ** 2) / (2 * r * r))
    vig = 1 - rng.uniform(0.0, 0.3) * (((xx / w - 0.5) ** 2 + (yy / h - 0.5) ** 2) * 2)
    img *= (light * vig)[..., None] * rng.uniform(0.6, 1.15)
    img = cv2.GaussianBlur(img, (0, 0), rng.uniform(0.3, 1.2))
    img += rng.normal(0, rng.uniform(1, 5), img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


def generate_backgrounds(folder: PathLike, count: int = DEFAULT_COUNT, size: Tuple[int, int] = DEFAULT_SIZE,
                         seed: int = 0) -> List[Path]:
    """Write ``count`` procedural indoor scenes as PNGs into ``folder`` (kept if already there:
    ``bg_<seed>_<i>.png`` files are reused) and return their paths."""
    import cv2

    from intent.fileio import atomic_path

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for i in range(int(count)):
        p = folder / f"bg_{seed}_{i:04d}.png"
        if not p.exists():
            rng = np.random.default_rng(np.random.SeedSequence(entropy=int(seed), spawn_key=(i,)))
            ok, png = cv2.imencode(".png", indoor_scene(rng, size)[:, :, ::-1])
            if not ok:
                raise RuntimeError(f"PNG encoding failed for {p}")
            with atomic_path(p, suffix=".png") as tmp:
                tmp.write_bytes(png.tobytes())
        paths.append(p)
    return paths


def list_images(folder: PathLike) -> List[Path]:
    folder = Path(folder)
    if not folder.is_dir():
        raise FileNotFoundError(f"{folder}: background folder does not exist")
    return sorted(p for p in folder.rglob("*") if p.suffix.lower() in IMAGE_SUFFIXES and p.is_file())


def load_backgrounds(folder: PathLike, size: Tuple[int, int], limit: Optional[int] = None) -> List[np.ndarray]:
    """RGB uint8 images of ``folder`` (any photos), each resized to cover ``size`` (width,
    height) keeping its aspect ratio; unreadable files are skipped, none readable is an error."""
    import cv2

    paths = list_images(folder)[: limit or None]
    out = []
    w, h = size
    for p in paths:
        im = cv2.imread(str(p), cv2.IMREAD_COLOR)
        if im is None:
            continue
        s = max(w / im.shape[1], h / im.shape[0]) * 1.25  # room for random crops
        im = cv2.resize(im, (max(w, int(round(im.shape[1] * s))), max(h, int(round(im.shape[0] * s)))),
                        interpolation=cv2.INTER_AREA)
        out.append(np.ascontiguousarray(im[:, :, ::-1]))
    if not out:
        raise FileNotFoundError(f"{folder}: no readable images ({', '.join(IMAGE_SUFFIXES)})")
    return out


def random_crop(rng: np.random.Generator, images: Sequence[np.ndarray], size: Tuple[int, int]) -> np.ndarray:
    """A random ``size`` (width, height) crop of a random image of ``images``."""
    im = images[int(rng.integers(len(images)))]
    w, h = size
    y = int(rng.integers(0, im.shape[0] - h + 1))
    x = int(rng.integers(0, im.shape[1] - w + 1))
    crop = im[y: y + h, x: x + w]
    return crop[:, ::-1] if rng.random() < 0.5 else crop
