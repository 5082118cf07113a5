"""A compact single-stage grasp-type detector in plain torch, trained from scratch on a CPU.

Architecture (CenterNet-style, anchor-free; Zhou et al. 2019 "Objects as Points"): a small
convolutional backbone (strides 2-16), a top-down neck back to stride 4 and a head that predicts
per output cell an objectness heatmap, the box size (log pixels), the sub-cell offset of the
box centre, and logits over the 13 grasp labels.  Decoding keeps heatmap peaks (3 x 3 local
maxima), turns each into a box with its objectness score and its softmax probability vector over
the grasp labels, and applies greedy non-maximum suppression (:func:`intent.vision.boxes.nms`).

Input: RGB uint8 images of exactly the checkpoint's size (default 480 x 270, the world camera's
16:9; at 320 x 180 a 16 mm die is a 5 x 8 px box, too few pixels to place a box at IoU 0.5); other sizes or dtypes are refused with a clear error (resize first: the detector has
learned object sizes in pixels).  The size is padded to a multiple of 16 inside the network.

Checkpoints are dicts of tensors and plain values, saved with ``torch.save`` and loaded with
``torch.load(weights_only=True)``; they carry ``format``, ``version``, the architecture, the input
size, the label list and (version 2) ``sha256`` over all of it and the tensors, so a foreign, corrupt,
changed or incompatible file is refused by name.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Tuple, Union

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from intent.taxonomy import GRASP_LABELS, GRASP_NAMES

from .boxes import nms

CHECKPOINT_FORMAT = "graspfusion.vision.detector"
CHECKPOINT_VERSION = 2  # 2: adds ``sha256`` (version 1 checkpoints are read, unverified)
#: widest layer a checkpoint may ask for (a damaged one must not allocate gigabytes)
MAX_WIDTH = 1024
STRIDE = 4
DEFAULT_SIZE = (480, 270)  # width, height
PathLike = Union[str, Path]


class DetectorError(ValueError):
    """Bad input to the detector (image size or dtype) or a checkpoint that cannot be used."""


@dataclass(frozen=True)
class DetectorConfig:
    width: int = DEFAULT_SIZE[0]
    height: int = DEFAULT_SIZE[1]
    channels: Tuple[int, int, int, int] = (16, 24, 48, 96)  # stages at strides 2, 4, 8, 16
    neck: int = 32
    labels: Tuple[int, ...] = GRASP_LABELS  # grasp label of each class index

    def __post_init__(self) -> None:
        if not (16 <= int(self.width) <= 2048 and 16 <= int(self.height) <= 2048):
            raise DetectorError(f"input size must be 16..2048 px per side, got {self.width} x {self.height}")
        if len(self.channels) != 4 or not all(1 <= c <= MAX_WIDTH for c in self.channels):
            raise DetectorError(f"channels must be 4 widths in 1..{MAX_WIDTH}, got {self.channels}")
        if not 1 <= self.neck <= MAX_WIDTH:
            raise DetectorError(f"neck must be a width in 1..{MAX_WIDTH}, got {self.neck}")
        if not self.labels or len(set(self.labels)) != len(self.labels):
            raise DetectorError(f"labels must be distinct grasp labels, got {self.labels}")

    @property
    def n_classes(self) -> int:
        return len(self.labels)

    @property
    def padded(self) -> Tuple[int, int]:
        """Network input (width, height): the image padded to a multiple of 16."""
        return (-(-self.width // 16) * 16, -(-self.height // 16) * 16)

    @property
    def grid(self) -> Tuple[int, int]:
        w, h = self.padded
        return w // STRIDE, h // STRIDE

    def to_dict(self) -> Dict[str, Any]:
        d = asdict(self)
        d["channels"] = list(self.channels)
        d["labels"] = list(self.labels)
        return d

    @classmethod
    def from_dict(cls, d: Dict[str, Any]) -> "DetectorConfig":
        return cls(width=int(d["width"]), height=int(d["height"]), channels=tuple(int(c) for c in d["channels"]),
                   neck=int(d["neck"]), labels=tuple(int(v) for v in d["labels"]))


def _cbr(cin: int, cout: int, stride: int = 1, k: int = 3) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, k, stride, k // 2, bias=False), nn.BatchNorm2d(cout),
                         nn.ReLU(inplace=True))


class DetectorNet(nn.Module):
    """Backbone + neck + head; ``forward`` takes (B, 3, H, W) floats in [0, 1] (H, W multiples of
    16) and returns (B, 5 + C, H/4, W/4): heatmap logit, log w, log h, centre offset x, y (in cells,
    from the cell's top-left corner), class logits.  The initial weights are a function of
    ``seed`` (drawn under a forked torch RNG: the global generator is neither used nor changed)."""

    def __init__(self, config: DetectorConfig, seed: int = 0):
        super().__init__()
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(int(seed))
            self._build(config)

    def _build(self, config: DetectorConfig) -> None:
        c1, c2, c3, c4 = config.channels
        n = config.neck
        self.stem = _cbr(3, c1, 2)
        self.s4 = nn.Sequential(_cbr(c1, c2, 2), _cbr(c2, c2))
        self.s8 = nn.Sequential(_cbr(c2, c3, 2), _cbr(c3, c3))
        self.s16 = nn.Sequential(_cbr(c3, c4, 2), _cbr(c4, c4), _cbr(c4, c4))
        self.context = _cbr(3 * c4, c4, k=1)  # SPP-style: pooled context for large objects
        self.lat16 = nn.Conv2d(c4, n, 1)
        self.lat8 = nn.Conv2d(c3, n, 1)
        self.lat4 = nn.Conv2d(c2, n, 1)
        self.head = nn.Sequential(_cbr(n, n), nn.Conv2d(n, 5 + config.n_classes, 1))
        with torch.no_grad():  # start with a low objectness prior and boxes of about 16 px
            self.head[-1].bias.zero_()
            self.head[-1].bias[0] = -4.0
            self.head[-1].bias[1:3] = math.log(16.0)
            self.head[-1].bias[3:5] = 0.5  # centre offsets from the cell's corner, in cells

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x - 0.5
        a = self.s4(self.stem(x))
        b = self.s8(a)
        c = self.s16(b)
        p5 = F.max_pool2d(c, 5, 1, 2)  # SPPF: a 5 x 5 max pool twice is the 9 x 9 one, cheaper
        c = self.context(torch.cat([c, p5, F.max_pool2d(p5, 5, 1, 2)], 1))
        p = self.lat16(c)
        p = F.interpolate(p, size=b.shape[-2:], mode="nearest") + self.lat8(b)
        p = F.interpolate(p, size=a.shape[-2:], mode="nearest") + self.lat4(a)
        return self.head(p)


@dataclass
class Detections:
    """Detections of one image, best score first: ``boxes`` (k, 4) x0, y0, x1, y1 in image
    coordinates; ``scores`` (k,) objectness; ``probs`` (k, C) over ``labels``; ``labels``
    (k,) the most probable grasp label of each box."""

    boxes: np.ndarray
    scores: np.ndarray
    probs: np.ndarray
    labels: np.ndarray
    label_set: Tuple[int, ...] = GRASP_LABELS

    def __len__(self) -> int:
        return len(self.scores)

    @property
    def class_scores(self) -> np.ndarray:
        """Score of each box's label: objectness x its probability (ranking for mAP)."""
        return self.scores * (self.probs.max(1) if len(self) else np.zeros(0))

    def ranked(self, top_k: int = 3, min_prob: float = 0.01) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(boxes, labels, scores) with every box once per label among its ``top_k`` most probable
        ones (probability >= ``min_prob``), scored objectness x probability: the multi-label output
        that detection benchmarks score (as YOLO's and Detectron's evaluations do), so a box whose
        label is uncertain still counts, lower down, for its second-best class."""
        if not len(self):
            return np.zeros((0, 4)), np.zeros(0, int), np.zeros(0)
        k = max(1, min(int(top_k), self.probs.shape[1]))
        order = np.argsort(-self.probs, axis=1)[:, :k]
        p = np.take_along_axis(self.probs, order, 1)
        keep = (p >= min_prob) | (np.arange(k)[None, :] == 0)
        rows = np.repeat(np.arange(len(self)), k).reshape(len(self), k)[keep]
        labels = np.asarray(self.label_set)[order[keep]]
        return self.boxes[rows], labels, self.scores[rows] * p[keep]


def fuse_bn(net: nn.Module) -> nn.Module:
    """Fold every BatchNorm into the convolution before it (inference only; same outputs)."""
    for name, mod in net.named_children():
        if isinstance(mod, nn.Sequential) and len(mod) >= 2 and isinstance(mod[0], nn.Conv2d) and isinstance(mod[1], nn.BatchNorm2d):
            conv, bn = mod[0], mod[1]
            fused = nn.Conv2d(conv.in_channels, conv.out_channels, conv.kernel_size, conv.stride, conv.padding,
                              bias=True)
            scale = bn.weight / torch.sqrt(bn.running_var + bn.eps)
            fused.weight.data = conv.weight.data * scale[:, None, None, None]
            b0 = conv.bias.data if conv.bias is not None else torch.zeros_like(bn.running_mean)
            fused.bias.data = (b0 - bn.running_mean) * scale + bn.bias
            setattr(net, name, nn.Sequential(fused, *list(mod.children())[2:]))
        else:
            fuse_bn(mod)
    return net


PRECISIONS = ("auto", "float32", "bfloat16")


def native_bfloat16() -> bool:
    """Whether this CPU computes bfloat16 natively (AVX-512 BF16 or AMX): there bfloat16 inference
    is about twice as fast; elsewhere it is emulated and slower than float32."""
    try:
        return bool(torch.cpu._is_avx512_bf16_supported() or torch.cpu._is_amx_tile_supported())
    except AttributeError:  # a torch without these probes: assume not
        return False


class Detector:
    """The detector: network, configuration, pre- and post-processing, checkpoints.

    ``precision`` of inference: ``float32``, ``bfloat16`` or ``auto`` (bfloat16 where the CPU has
    native bfloat16 arithmetic, else float32); training is unaffected (it uses autocast).
    ``seed``: of the initial weights of a new network."""

    def __init__(self, config: Optional[DetectorConfig] = None, net: Optional[DetectorNet] = None,
                 meta: Optional[Dict[str, Any]] = None, precision: str = "auto", seed: int = 0):
        self.config = config or DetectorConfig()
        self.net = net or DetectorNet(self.config, seed)
        self.meta: Dict[str, Any] = dict(meta or {})
        self._infer: Optional[nn.Module] = None
        self._infer_dtype = torch.float32  # the dtype _infer was made in
        self.precision = precision

    @property
    def precision(self) -> str:
        return self._precision

    @precision.setter
    def precision(self, value: str) -> None:
        if value not in PRECISIONS:
            raise DetectorError(f"precision must be one of {PRECISIONS}, got {value!r}")
        self._precision = value
        self._infer = None

    @property
    def inference_dtype(self) -> torch.dtype:
        if self._precision == "auto":
            return torch.bfloat16 if native_bfloat16() else torch.float32
        return torch.bfloat16 if self._precision == "bfloat16" else torch.float32

    # --- input ---------------------------------------------------------------------------
    def check_image(self, image: Any, what: str = "image") -> np.ndarray:
        c = self.config
        if not isinstance(image, np.ndarray):
            raise DetectorError(f"{what} must be a numpy array (H, W, 3) uint8 RGB, got {type(image).__name__}")
        if image.dtype != np.uint8:
            raise DetectorError(f"{what} must be uint8 RGB (0..255), got dtype {image.dtype}")
        if image.ndim != 3 or image.shape[2] != 3:
            raise DetectorError(f"{what} must have shape (H, W, 3), got {image.shape}")
        if image.shape[:2] != (c.height, c.width):
            raise DetectorError(
                f"{what} is {image.shape[1]} x {image.shape[0]} px but this detector takes {c.width} x {c.height} "
                f"(width x height); resize it first")
        return image

    def to_tensor(self, images: Sequence[np.ndarray]) -> torch.Tensor:
        """(B, 3, Hp, Wp) float tensor in [0, 1], zero-padded to the network size."""
        c = self.config
        pw, ph = c.padded
        arr = np.stack([self.check_image(im, f"image {i}") for i, im in enumerate(images)])
        x = torch.from_numpy(arr).permute(0, 3, 1, 2).float().div_(255.0)
        if (pw, ph) != (c.width, c.height):
            x = F.pad(x, (0, pw - c.width, 0, ph - c.height))
        return x.contiguous(memory_format=torch.channels_last)

    # --- inference -----------------------------------------------------------------------
    def inference_net(self) -> nn.Module:
        """The network in eval mode with BatchNorm folded (cached; call :meth:`invalidate` after
        changing the weights)."""
        if self._infer is None:
            import copy

            net = copy.deepcopy(self.net).eval()
            # channels-last runs the convolutions about twice as fast on CPUs (oneDNN)
            self._infer_dtype = self.inference_dtype  # resolved once per network, not per frame
            self._infer = fuse_bn(net).to(dtype=self._infer_dtype, memory_format=torch.channels_last)
        return self._infer

    def invalidate(self) -> None:
        self._infer = None

    def raw(self, images: Sequence[np.ndarray]) -> torch.Tensor:
        with torch.inference_mode():
            net = self.inference_net()
            return net(self.to_tensor(images).to(self._infer_dtype)).float()

    def detect(self, image: np.ndarray, score_threshold: float = 0.1, iou_threshold: float = 0.5,
               max_detections: int = 50) -> Detections:
        """Boxes with probability vectors of one RGB uint8 image."""
        return self.detect_batch([image], score_threshold, iou_threshold, max_detections)[0]

    def detect_batch(self, images: Sequence[np.ndarray], score_threshold: float = 0.1, iou_threshold: float = 0.5,
                     max_detections: int = 50) -> List[Detections]:
        out = self.raw(images)
        return decode(out, self.config, score_threshold, iou_threshold, max_detections)

    # --- checkpoints ---------------------------------------------------------------------
    def state(self) -> Dict[str, Any]:
        ck = {
            "format": CHECKPOINT_FORMAT,
            "version": CHECKPOINT_VERSION,
            "config": self.config.to_dict(),
            "input_size": [self.config.width, self.config.height],
            "labels": list(self.config.labels),
            "label_names": [GRASP_NAMES[v] for v in self.config.labels],
            "state_dict": {k: v.detach().clone() for k, v in self.net.state_dict().items()},
            "meta": self.meta,
        }
        ck["sha256"] = checkpoint_sha256(ck)
        return ck

    def save(self, path: PathLike) -> Path:
        from intent.fileio import atomic_path

        with atomic_path(path, suffix=".pt") as tmp:
            torch.save(self.state(), tmp)
        return Path(path)

    @classmethod
    def load(cls, path: PathLike, precision: str = "auto") -> "Detector":
        path = Path(path)
        src = str(path)
        if not path.is_file():
            raise DetectorError(f"{src}: checkpoint not found")
        try:
            ck = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as e:  # corrupt zip, truncated file, pickled code refused by weights_only
            raise DetectorError(f"{src}: not a readable detector checkpoint ({type(e).__name__}: "
                                f"{str(e).splitlines()[0] if str(e) else ''})") from None
        det = cls.from_state(ck, src)
        det.precision = precision
        return det

    @classmethod
    def from_state(cls, ck: Any, src: str = "<state>") -> "Detector":
        def fail(fieldname: str, msg: str) -> DetectorError:
            return DetectorError(f"{src}: field '{fieldname}': {msg}")

        if not isinstance(ck, dict):
            raise DetectorError(f"{src}: not a graspfusion detector checkpoint (a {type(ck).__name__}, not a dict)")
        if ck.get("format") != CHECKPOINT_FORMAT:
            raise fail("format", f"expected {CHECKPOINT_FORMAT!r}, got {ck.get('format')!r}: not a graspfusion "
                       "detector checkpoint")
        version = ck.get("version")
        if not isinstance(version, int) or version > CHECKPOINT_VERSION or version < 1:
            raise fail("version", f"unsupported version {version!r} (this code reads 1..{CHECKPOINT_VERSION})")
        if version >= 2 or "sha256" in ck:  # a checksum is always verified, whatever the version
            try:
                intact = ck.get("sha256") == checkpoint_sha256(ck)
            except (TypeError, ValueError, AttributeError, RuntimeError):
                intact = False
            if not intact:
                raise fail("sha256", "missing or does not match the contents: the checkpoint was changed or damaged")
        for key in ("config", "state_dict", "labels", "input_size"):
            if key not in ck:
                raise fail(key, "missing")
        try:
            config = DetectorConfig.from_dict(ck["config"])
        except (KeyError, TypeError, ValueError, OverflowError) as e:
            raise fail("config", f"invalid: {e}") from None
        for key, want in (("labels", list(config.labels)), ("input_size", [config.width, config.height])):
            if not isinstance(ck[key], (list, tuple)) or list(ck[key]) != want:
                raise fail(key, f"{ck[key]!r} disagrees with the config's {want}")
        if not all(v in GRASP_LABELS for v in config.labels):
            raise fail("labels", f"grasp labels must be in 1..13, got {list(config.labels)}")
        net = DetectorNet(config)
        sd = ck["state_dict"]
        if not isinstance(sd, dict):
            raise fail("state_dict", "must be a dict of tensors")
        try:
            net.load_state_dict(sd, strict=True)
        except RuntimeError as e:
            raise fail("state_dict", f"does not fit the architecture: {str(e).splitlines()[0]}") from None
        meta = ck.get("meta") or {}
        return cls(config, net, meta if isinstance(meta, dict) else {})


def checkpoint_sha256(ck: Dict[str, Any]) -> str:
    """SHA-256 over a checkpoint's plain entries (as sorted JSON) and its tensors' names, dtypes,
    shapes and bytes; ``sha256`` itself is left out."""
    import hashlib
    import json

    plain = {k: v for k, v in ck.items() if k not in ("sha256", "state_dict")}
    h = hashlib.sha256(json.dumps(plain, sort_keys=True, default=repr).encode())
    for name in sorted(ck.get("state_dict", {})):
        t = ck["state_dict"][name].detach().cpu().contiguous()
        h.update(f"{name}|{t.dtype}|{tuple(t.shape)}|".encode())
        h.update(t.reshape(-1).view(torch.uint8).numpy().tobytes() if t.numel() else b"")
    return h.hexdigest()


def decode(out: torch.Tensor, config: DetectorConfig, score_threshold: float = 0.1, iou_threshold: float = 0.5,
           max_detections: int = 50, pre_nms: int = 100) -> List[Detections]:
    """Network output (B, 5 + C, h, w) -> detections per image (peaks, boxes, NMS)."""
    out = out.float()
    # peaks on the logits (the sigmoid is monotonic) of a contiguous copy: pooling the strided
    # channel of a channels-last tensor costs more than the rest of the decoding
    logit = out[:, 0:1].contiguous()
    peaks = torch.where(F.max_pool2d(logit, 3, 1, 1) == logit, logit, torch.full_like(logit, -math.inf))
    B, _, h, w = out.shape
    flat = peaks.view(B, -1)
    k = min(pre_nms, flat.shape[1])
    top, idx = flat.topk(k, dim=1)
    scores = torch.sigmoid(top)
    res: List[Detections] = []
    W, H = config.width, config.height
    for b in range(B):
        keep = scores[b] >= score_threshold
        s = scores[b][keep]
        i = idx[b][keep]
        gy, gx = (i // w).float(), (i % w).float()
        o = out[b].view(out.shape[1], -1)[:, i]
        cx = (gx + o[3]) * STRIDE
        cy = (gy + o[4]) * STRIDE
        bw, bh = torch.exp(o[1].clamp(-2, 7)), torch.exp(o[2].clamp(-2, 7))
        boxes = torch.stack([cx - bw / 2, cy - bh / 2, cx + bw / 2, cy + bh / 2], 1)
        boxes[:, 0::2] = boxes[:, 0::2].clamp(0, W)
        boxes[:, 1::2] = boxes[:, 1::2].clamp(0, H)
        probs = torch.softmax(o[5:].t(), dim=1) if len(s) else torch.zeros(0, config.n_classes)
        bx, sc, pr = boxes.numpy().astype(float), s.numpy().astype(float), probs.numpy().astype(float)
        valid = (bx[:, 2] > bx[:, 0]) & (bx[:, 3] > bx[:, 1])
        bx, sc, pr = bx[valid], sc[valid], pr[valid]
        kept = nms(bx, sc, iou_threshold, max_detections)
        bx, sc, pr = bx[kept].reshape(-1, 4), sc[kept], pr[kept].reshape(-1, config.n_classes)
        labels = np.asarray(config.labels)[pr.argmax(1)] if len(sc) else np.zeros(0, int)
        res.append(Detections(bx, sc, pr, labels, tuple(config.labels)))
    return res
