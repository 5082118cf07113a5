"""Training and evaluation of the grasp-type detector (scripts/train_vision.py is the CLI).

Training samples: a training frame, cropped to ``crop`` (about an object most of the time: the
network is fully convolutional, and crops make CPU training several times faster), copy-pasted
onto a background with probability ``augment.paste``, photometric and geometric jitter, then the
CenterNet targets at stride 4: a Gaussian peak per object centre (penalty-reduced focal loss);
log box size, the centre's offset from the cell and the class (cross-entropy) on the cells near the
centre (Gaussian >= 0.5, weighted by it and normalised to a total of 1 per object, so small objects
count as much as big ones), so a peak one cell off still gives the right box.
Boxes left less than half inside a crop are ignored (no loss either way on their cells).

Evaluation on held-out frames: mAP@0.5 (:mod:`intent.vision.metrics`; each box scored for its three
most probable labels, :meth:`Detections.ranked`), and vision accuracy per
phase from the gaze-selected evidence (:mod:`intent.vision.evidence`): a frame counts as correct
when the evidence is not missing and its most probable label is the trial object's label.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass, field
from typing import Any, Callable, Dict, List, Optional, Tuple

import numpy as np
import torch
import torch.nn.functional as F

from intent.taxonomy import PHASE_COLUMNS

from .augment import AugmentConfig, Augmenter
from .boxes import iou_matrix
from .dataset import FrameSet
from .detector import STRIDE, Detections, Detector
from .evidence import EvidenceConfig, evidence_from_detections
from .metrics import ImageDetections, mean_average_precision, phase_accuracy


@dataclass(frozen=True)
class TrainConfig:
    iterations: int = 1500
    batch: int = 32
    lr: float = 3e-3
    weight_decay: float = 5e-4
    warmup: int = 100
    crop: Optional[Tuple[int, int]] = (256, 160)  # (width, height); None: whole frames (a bucket is 100 x 150 px at 480 x 270)
    object_crop: float = 0.85  # probability that a crop is centred near an object
    bf16: bool = True
    workers: int = 1
    threads: int = 1  # with one loader worker: two busy cores (more threads than cores stall torch)
    seed: int = 0
    log_every: int = 25
    augment: AugmentConfig = field(default_factory=AugmentConfig)

    def as_dict(self) -> Dict[str, Any]:
        d = asdict(self)
        d["crop"] = list(self.crop) if self.crop else None
        return d


# --- targets ---------------------------------------------------------------------------------


def make_targets(boxes: np.ndarray, labels: np.ndarray, ignore: np.ndarray, size: Tuple[int, int],
                 label_index: Dict[int, int]) -> Dict[str, np.ndarray]:
    """CenterNet targets of one image of ``size`` (width, height; multiples of 16)."""
    gw, gh = size[0] // STRIDE, size[1] // STRIDE
    heat = np.zeros((gh, gw), np.float32)
    owner = np.zeros((gh, gw), np.float32)  # Gaussian value of the object owning a cell
    owner_id = np.full((gh, gw), -1, np.int64)
    cls = np.full((gh, gw), -1, np.int64)
    wsz = np.zeros((gh, gw), np.float32)
    sz = np.zeros((2, gh, gw), np.float32)
    off = np.zeros((2, gh, gw), np.float32)
    centre = np.zeros((gh, gw), np.float32)
    ign = np.zeros((gh, gw), bool)
    b = np.asarray(boxes, float).reshape(-1, 4)
    order = np.argsort(-(b[:, 2] - b[:, 0]) * (b[:, 3] - b[:, 1]))  # small objects win shared cells
    gy, gx = np.mgrid[0:gh, 0:gw]
    for i in order:
        x0, y0, x1, y1 = b[i]
        if ignore[i]:
            ign[int(y0 // STRIDE): int(math.ceil(y1 / STRIDE)), int(x0 // STRIDE): int(math.ceil(x1 / STRIDE))] = True
            continue
        cx, cy = (x0 + x1) / 2 / STRIDE, (y0 + y1) / 2 / STRIDE
        jx, jy = min(gw - 1, max(0, int(cx))), min(gh - 1, max(0, int(cy)))
        sx = max(0.5, (x1 - x0) / STRIDE / 6)
        sy = max(0.5, (y1 - y0) / STRIDE / 6)
        g = np.exp(-((gx - jx) ** 2 / (2 * sx * sx) + (gy - jy) ** 2 / (2 * sy * sy))).astype(np.float32)
        heat = np.maximum(heat, g)
        region = (g >= 0.5) & (g >= owner)
        owner[region] = g[region]
        owner_id[region] = i
        cls[region] = label_index[int(labels[i])]
        wsz[region] = g[region]
        sz[0][region] = math.log(max(x1 - x0, 1.0))
        sz[1][region] = math.log(max(y1 - y0, 1.0))
        off[0][region] = cx - gx[region]
        off[1][region] = cy - gy[region]
        centre[jy, jx] = 1.0
        heat[jy, jx] = 1.0
    # every object's cells share a weight of 1: a bucket owns hundreds of cells and a die one or
    # two, and per-cell weights let big objects drown the size, offset and class losses of small ones
    for i in np.unique(owner_id[owner_id >= 0]):
        m = owner_id == i
        wsz[m] /= wsz[m].sum()
    ign &= heat < 0.5
    return {"heat": heat, "cls": cls, "wsz": wsz, "size": sz, "off": off, "centre": centre, "ignore": ign}


def detection_loss(out: torch.Tensor, t: Dict[str, torch.Tensor]) -> Tuple[torch.Tensor, Dict[str, float]]:
    """Focal heatmap loss + size L1 + offset L1 + class cross-entropy (each normalised)."""
    out = out.float()
    logit = out[:, 0]
    p = torch.sigmoid(logit).clamp(1e-4, 1 - 1e-4)
    heat = t["heat"]
    pos = t["centre"] > 0
    keep = (~t["ignore"]).float()
    n_pos = pos.float().sum().clamp(min=1.0)
    pos_l = -((1 - p) ** 2) * torch.log(p) * pos.float()
    neg_l = -((1 - heat) ** 4) * p ** 2 * torch.log(1 - p) * (~pos).float() * keep
    focal = (pos_l.sum() + neg_l.sum()) / n_pos
    w = t["wsz"]
    wsum = w.sum().clamp(min=1e-6)
    size = (torch.abs(out[:, 1:3] - t["size"]).sum(1) * w).sum() / wsum
    off = (torch.abs(out[:, 3:5] - t["off"]).sum(1) * w).sum() / wsum
    m = t["cls"] >= 0
    if m.any():
        logits = out[:, 5:].permute(0, 2, 3, 1)[m]
        ce = F.cross_entropy(logits, t["cls"][m], reduction="none")
        cls = (ce * w[m]).sum() / w[m].sum().clamp(min=1e-6)
    else:
        cls = out.sum() * 0.0
    total = focal + size + off + cls
    parts = {"loss": total, "heat": focal, "size": size, "offset": off, "class": cls}
    return total, {k: float(v.detach()) for k, v in parts.items()}


# --- samples ---------------------------------------------------------------------------------


class TrainSamples(torch.utils.data.Dataset):
    """Augmented training samples; sample ``i`` is a fixed function of (seed, i)."""

    def __init__(self, frames: FrameSet, config: TrainConfig, backgrounds: Optional[List[np.ndarray]],
                 label_index: Dict[int, int], length: int):
        self.frames = frames
        self.config = config
        self.augmenter = Augmenter(config.augment, backgrounds)
        self.label_index = label_index
        self.length = int(length)

    def __len__(self) -> int:
        return self.length

    def _crop(self, rng: np.random.Generator, i: int):
        f = self.frames
        img, fg = f.images[i], f.fg[i]
        s = f.box_slice(i)
        boxes = f.boxes[s].astype(float)
        labels = f.box_label[s].astype(int)
        W, H = f.size
        if self.config.crop is None:
            return img, fg, boxes, labels
        cw, ch = self.config.crop
        if cw >= W and ch >= H:
            return img, fg, boxes, labels
        if len(boxes) and rng.random() < self.config.object_crop:
            b = boxes[int(rng.integers(len(boxes)))]
            cx = (b[0] + b[2]) / 2 + rng.uniform(-0.35, 0.35) * cw
            cy = (b[1] + b[3]) / 2 + rng.uniform(-0.35, 0.35) * ch
        else:
            cx, cy = rng.uniform(0, W), rng.uniform(0, H)
        x0 = int(np.clip(round(cx - cw / 2), 0, W - cw))
        y0 = int(np.clip(round(cy - ch / 2), 0, H - ch))
        shifted = boxes - np.array([x0, y0, x0, y0], float)
        return img[y0:y0 + ch, x0:x0 + cw], fg[y0:y0 + ch, x0:x0 + cw], shifted, labels

    def sample(self, idx: int):
        """(image, boxes, labels, ignore) of training sample ``idx`` (before the targets)."""
        cfg = self.config
        rng = np.random.default_rng(np.random.SeedSequence(entropy=cfg.seed, spawn_key=(int(idx),)))
        i = int(rng.integers(len(self.frames)))
        img, fg, boxes, labels = self._crop(rng, i)
        h, w = img.shape[:2]
        # crop clipping first (partly outside: visible fraction), then the augmenter
        clipped = np.column_stack([np.clip(boxes[:, 0], 0, w), np.clip(boxes[:, 1], 0, h),
                                   np.clip(boxes[:, 2], 0, w), np.clip(boxes[:, 3], 0, h)]) if len(boxes) else boxes
        area0 = (boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1]) if len(boxes) else np.zeros(0)
        area1 = (np.clip(clipped[:, 2] - clipped[:, 0], 0, None) * np.clip(clipped[:, 3] - clipped[:, 1], 0, None)
                 if len(boxes) else np.zeros(0))
        inside = (clipped[:, 2] - clipped[:, 0] >= 1) & (clipped[:, 3] - clipped[:, 1] >= 1) if len(boxes) else np.zeros(0, bool)
        cut = (area1 / np.maximum(area0, 1e-9) < cfg.augment.min_visible)[inside]  # mostly outside the crop
        return self.augmenter(np.ascontiguousarray(img), np.ascontiguousarray(fg), clipped[inside], labels[inside],
                              rng, cut)

    def __getitem__(self, idx: int):
        img, b, lab, ignore = self.sample(idx)
        h, w = img.shape[:2]
        pw, ph = -(-w // 16) * 16, -(-h // 16) * 16
        if (pw, ph) != (w, h):
            img = np.pad(img, ((0, ph - h), (0, pw - w), (0, 0)))
        t = make_targets(b, lab, ignore, (pw, ph), self.label_index)
        x = torch.from_numpy(np.ascontiguousarray(img)).permute(2, 0, 1)
        return (x,) + tuple(torch.from_numpy(t[k]) for k in ("heat", "cls", "wsz", "size", "off", "centre", "ignore"))


def _worker_init(_):
    import cv2

    torch.set_num_threads(1)
    cv2.setNumThreads(1)


TARGET_KEYS = ("heat", "cls", "wsz", "size", "off", "centre", "ignore")


def train(detector: Detector, frames: FrameSet, config: TrainConfig = TrainConfig(),
          backgrounds: Optional[List[np.ndarray]] = None, val: Optional[FrameSet] = None, val_every: int = 0,
          log: Callable[[str], None] = print) -> Dict[str, Any]:
    """Train ``detector`` in place on ``frames``; returns the history (losses, throughput, val mAP)."""
    import cv2

    torch.set_num_threads(config.threads)
    cv2.setNumThreads(1)
    label_index = {lab: k for k, lab in enumerate(detector.config.labels)}
    n = config.iterations * config.batch
    ds = TrainSamples(frames, config, backgrounds, label_index, n)
    loader = torch.utils.data.DataLoader(
        ds, batch_size=config.batch, shuffle=False, num_workers=config.workers,
        worker_init_fn=_worker_init if config.workers else None, persistent_workers=False,
        prefetch_factor=4 if config.workers else None)
    net = detector.net.to(memory_format=torch.channels_last)  # about twice as fast on CPUs
    net.train()
    decay, no_decay = [], []
    for name, p in net.named_parameters():
        (no_decay if p.ndim <= 1 else decay).append(p)
    opt = torch.optim.AdamW([{"params": decay, "weight_decay": config.weight_decay},
                             {"params": no_decay, "weight_decay": 0.0}], lr=config.lr)

    def lr_at(it: int) -> float:
        if it < config.warmup:
            return config.lr * (it + 1) / config.warmup
        u = (it - config.warmup) / max(1, config.iterations - config.warmup)
        return config.lr * (0.02 + 0.98 * 0.5 * (1 + math.cos(math.pi * u)))

    history: Dict[str, Any] = {"iteration": [], "loss": [], "heat": [], "size": [], "offset": [], "class": [],
                               "lr": [], "images_per_s": [], "val_iteration": [], "val_map": []}
    acc: Dict[str, float] = {}
    t0 = time.perf_counter()
    t_log = t0
    seen = 0
    for it, batch in enumerate(loader):
        x = batch[0].float().div_(255.0).contiguous(memory_format=torch.channels_last)
        t = {k: v for k, v in zip(TARGET_KEYS, batch[1:])}
        for g in opt.param_groups:
            g["lr"] = lr_at(it)
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=config.bf16):
            out = net(x)
        loss, parts = detection_loss(out, t)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(net.parameters(), 10.0)
        opt.step()
        seen += len(x)
        for k, v in parts.items():
            acc[k] = acc.get(k, 0.0) + v
        acc["n"] = acc.get("n", 0) + 1
        if (it + 1) % config.log_every == 0 or it + 1 == config.iterations:
            now = time.perf_counter()
            rate = seen / (now - t_log)
            history["iteration"].append(it + 1)
            for k in ("loss", "heat", "size", "offset", "class"):
                history[k].append(acc[k] / acc["n"])
            history["lr"].append(lr_at(it))
            history["images_per_s"].append(rate)
            log(f"it {it + 1}/{config.iterations} loss {acc['loss'] / acc['n']:.3f} (heat {acc['heat'] / acc['n']:.3f} "
                f"size {acc['size'] / acc['n']:.3f} off {acc['offset'] / acc['n']:.3f} cls {acc['class'] / acc['n']:.3f}) "
                f"{rate:.0f} img/s")
            acc, seen, t_log = {}, 0, now
        if val is not None and val_every and ((it + 1) % val_every == 0 or it + 1 == config.iterations):
            detector.invalidate()
            m = evaluate_map(detector, val)
            history["val_iteration"].append(it + 1)
            history["val_map"].append(m.map)
            log(f"it {it + 1}: validation mAP@0.5 {m.map:.4f}")
            net.train()
    net.eval()
    detector.invalidate()
    history["train_seconds"] = time.perf_counter() - t0
    history["train_images"] = n
    history["train_images_per_s"] = n / history["train_seconds"]
    return history


# --- evaluation ------------------------------------------------------------------------------


def run_detector(detector: Detector, frames: FrameSet, batch: int = 16, score_threshold: float = 0.02,
                 threads: Optional[int] = None) -> List[Detections]:
    if threads:
        torch.set_num_threads(threads)
    out: List[Detections] = []
    for i in range(0, len(frames), batch):
        out += detector.detect_batch(list(frames.images[i:i + batch]), score_threshold=score_threshold)
    return out


def evaluate_map(detector: Detector, frames: FrameSet, min_gt_pixels: int = 8,
                 dets: Optional[List[Detections]] = None):
    dets = run_detector(detector, frames) if dets is None else dets
    im_dets = [ImageDetections(*d.ranked()) for d in dets]
    return mean_average_precision(im_dets, [frames.truth(i, min_gt_pixels) for i in range(len(frames))])


def evaluate(detector: Detector, frames: FrameSet, min_gt_pixels: int = 8,
             evidence: EvidenceConfig = EvidenceConfig()) -> Dict[str, Any]:
    """mAP@0.5 with AP per class, and vision accuracy per phase from gaze-selected evidence."""
    t0 = time.perf_counter()
    dets = run_detector(detector, frames)
    seconds = time.perf_counter() - t0
    m = evaluate_map(detector, frames, min_gt_pixels, dets)
    size = frames.size
    correct = np.zeros(len(frames), bool)
    reasons: Dict[str, int] = {}
    reasons_per_phase: Dict[str, Dict[str, int]] = {c: {} for c in PHASE_COLUMNS}
    chosen: List[int] = []
    picked_target = np.zeros(len(frames), bool)
    for i, d in enumerate(dets):
        ev = evidence_from_detections(d, frames.gaze_xy[i], float(frames.gaze_confidence[i]), size, evidence)
        reasons[ev.reason] = reasons.get(ev.reason, 0) + 1
        per = reasons_per_phase[PHASE_COLUMNS[int(frames.column[i])]]
        per[ev.reason] = per.get(ev.reason, 0) + 1
        chosen.append(ev.box_index)
        correct[i] = (not ev.missing) and ev.label == int(frames.target_label[i])
        tb = frames.target_box(i)
        if not ev.missing and tb is not None:
            picked_target[i] = iou_matrix(ev.box[None], tb[None])[0, 0] >= 0.5
    per_phase = phase_accuracy(correct, frames.column)
    return {
        "map": m.as_dict(),
        "accuracy_per_phase": per_phase,
        "min_gt_pixels": min_gt_pixels,
        "evidence_reasons": reasons,
        "evidence_reasons_per_phase": reasons_per_phase,
        "target_selected_per_phase": {c: (float(picked_target[frames.column == k].mean())
                                          if (frames.column == k).any() else None)
                                      for k, c in enumerate(PHASE_COLUMNS)},
        "frames": len(frames),
        "frames_per_phase": {c: int((frames.column == k).sum()) for k, c in enumerate(PHASE_COLUMNS)},
        "target_selected_fraction": float(picked_target.mean()) if len(frames) else None,
        "detector_seconds": seconds,
        "_detections": dets,
        "_correct": correct,
        "_chosen": chosen,
    }
