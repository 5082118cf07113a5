#!/usr/bin/env python3
"""Train the grasp-type detector on rendered egocentric frames and evaluate it on test trials.

  scripts/train_vision.py --preset quick --out out/vision_quick      # a few minutes on 2 cores
  scripts/train_vision.py --preset paper --out out/vision_paper      # more subjects, both sessions

Steps: render the frames of the protocol's training trials and of its test trials (the shared
4/2 split; cached in DATA, default OUT/data, and reused when made with the same settings;
envs/frame_sets.py), make or load the copy-paste backgrounds (--backgrounds DIR: any folder
of photos; default: procedural indoor scenes generated once into out/backgrounds), train the
detector from scratch on CPU (intent/vision/train.py), evaluate on the test frames.

Writes into OUT, atomically:
  detector.pt          the checkpoint (torch.load(weights_only=True); intent.vision.detector.Detector.load)
  vision_report.json   config, seeds, versions, data summary; test mAP@0.5 (all-point AP per class,
                       mean over classes; paper: 84.97%), AP per class, vision accuracy per phase
                       (rest_pre, reach, grasp, return, rest_post, total) from the gaze-selected
                       evidence, why evidence was missing, training time and images per second
  training_curve.png   training losses and validation mAP over the iterations
  detections.png       test frames with detections, the gaze point and the selected box
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import Any, Dict

import _common  # noqa: F401  (repository root on sys.path, MUJOCO_GL)
from envs.sources import REPO_ROOT
from intent.fileio import atomic_write_bytes, run_metadata, save_figure, write_json

TRAIN_PRESETS = {
    # name: (data preset, iterations, batch, validation every)
    "tiny": ("tiny", 40, 16, 20),
    "quick": ("quick", 1500, 24, 500),
    "paper": ("paper", 8000, 32, 2000),
}
DEFAULT_BACKGROUNDS = REPO_ROOT / "out" / "backgrounds"
PAPER_MAP = 0.8497
PAPER_VISION_ACCURACY_PER_PHASE = {"rest_pre": 0.9069, "reach": 0.805, "grasp": 0.6622, "return": 0.7405,
                                   "rest_post": 0.8859, "total": 0.8146}


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", choices=sorted(TRAIN_PRESETS), default="quick", help="data and training size (default quick)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--data", default=None, help="frame-set cache folder (default OUT/data)")
    p.add_argument("--backgrounds", default=None,
                   help=f"folder of background images for copy-paste (default: procedural ones in {DEFAULT_BACKGROUNDS})")
    p.add_argument("--n-backgrounds", type=int, default=200, help="procedural backgrounds to generate (default 200)")
    p.add_argument("--seed", type=int, default=0, help="seed of subjects, trials, split, gaze and training (default 0)")
    p.add_argument("--iterations", type=int, default=None, help="override the preset's training iterations")
    p.add_argument("--objects", nargs="+", default=None, help="only these catalog objects (default: the preset's)")
    p.add_argument("--paste", type=float, default=None, help="copy-paste probability (default 0.5; 0 turns it off)")
    p.add_argument("--workers", type=int, default=2, help="rendering processes (default 2)")
    p.add_argument("--threads", type=int, default=1,
                   help="torch threads for training and evaluation (default 1: the data loader has the other core)")
    p.add_argument("--no-bf16", action="store_true", help="train in float32 (default: bfloat16 autocast)")
    return p.parse_args(argv)


def log(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def training_curve(history: Dict[str, Any], path: Path, test_map: float = None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(10, 3.6))
    it = history["iteration"]
    for k in ("loss", "heat", "size", "offset", "class"):
        ax[0].plot(it, history[k], label=k, lw=1.5 if k == "loss" else 1)
    ax[0].set_yscale("log")
    ax[0].set_xlabel("iteration")
    ax[0].set_ylabel("training loss")
    ax[0].legend(fontsize=8)
    ax[0].grid(alpha=0.3)
    if history["val_iteration"]:
        ax[1].plot(history["val_iteration"], history["val_map"], "o-", label="validation (training trials)")
    if test_map is not None and it:
        ax[1].plot([it[-1]], [test_map], "*", ms=12, color="C3", label=f"test trials {test_map:.3f}")
    ax[1].axhline(PAPER_MAP, color="gray", ls="--", lw=1, label=f"paper test mAP {PAPER_MAP:.2%}")
    ax[1].set_ylim(0, 1)
    if it:
        ax[1].set_xlim(0, it[-1] * 1.04)
    ax[1].set_xlabel("iteration")
    ax[1].set_ylabel("mAP@0.5")
    ax[1].legend(fontsize=8, loc="lower right")
    ax[1].grid(alpha=0.3)
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)


def detections_figure(frames, result, path: Path, n: int = 12, seed: int = 0) -> None:
    """Test frames (spread over phases) with detections, gaze and the selected box."""
    import cv2
    import numpy as np

    from intent.taxonomy import GRASP_NAMES, PHASE_COLUMNS
    from intent.vision.gaze_io import norm_to_image

    dets, chosen, correct = result["_detections"], result["_chosen"], result["_correct"]
    rng = np.random.default_rng(seed)
    picks = []
    for c in range(len(PHASE_COLUMNS)):
        idx = np.flatnonzero(frames.column == c)
        if len(idx):
            picks += list(rng.choice(idx, size=min(len(idx), max(1, n // len(PHASE_COLUMNS) + (c < n % 5))), replace=False))
    picks = picks[:n]
    scale = 2
    tiles = []
    for i in picks:
        img = cv2.resize(frames.images[i], None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
        d = dets[i]
        for k in range(len(d)):
            if d.scores[k] < 0.3:
                continue
            x0, y0, x1, y1 = (d.boxes[k] * scale).round().astype(int)
            col = (255, 230, 0) if k == chosen[i] else (0, 200, 255)
            cv2.rectangle(img, (x0, y0), (x1 - 1, y1 - 1), col, 2 if k == chosen[i] else 1)
            cv2.putText(img, f"{GRASP_NAMES[int(d.labels[k])][:10]} {d.probs[k].max():.2f}", (x0, max(9, y0 - 3)),
                        cv2.FONT_HERSHEY_SIMPLEX, 0.33, col, 1, cv2.LINE_AA)
        tb = frames.target_box(i)
        if tb is not None:
            x0, y0, x1, y1 = (tb * scale).round().astype(int)
            cv2.rectangle(img, (x0 - 2, y0 - 2), (x1 + 1, y1 + 1), (0, 255, 0), 1)
        X, Y = norm_to_image(frames.gaze_xy[i], *frames.size) * scale
        conf = float(frames.gaze_confidence[i])
        cv2.drawMarker(img, (int(X), int(Y)), (255, 0, 0) if conf >= 0.6 else (128, 128, 128), cv2.MARKER_CROSS, 14, 2)
        strip = np.full((16, img.shape[1], 3), 30, np.uint8)
        txt = (f"{PHASE_COLUMNS[frames.column[i]]} t={frames.t[i]:.2f}s true {GRASP_NAMES[frames.target_label[i]]} "
               f"{'OK' if correct[i] else 'wrong/missing'} gaze conf {conf:.2f}")
        cv2.putText(strip, txt, (3, 12), cv2.FONT_HERSHEY_SIMPLEX, 0.38, (240, 240, 240), 1, cv2.LINE_AA)
        tiles.append(np.vstack([strip, img]))
    if not tiles:
        return
    while len(tiles) % 3:
        tiles.append(np.zeros_like(tiles[0]))
    rows = [np.hstack([np.pad(t, ((2, 2), (2, 2), (0, 0))) for t in tiles[r:r + 3]]) for r in range(0, len(tiles), 3)]
    sheet = np.vstack(rows)
    title = np.zeros((22, sheet.shape[1], 3), np.uint8)
    cv2.putText(title, "test frames: yellow = box nearest the gaze (evidence), blue = other detections, "
                "green = trial object (truth), red cross = gaze (grey: no confident gaze)",
                (4, 15), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (255, 255, 255), 1, cv2.LINE_AA)
    ok, png = cv2.imencode(".png", np.vstack([title, sheet])[:, :, ::-1])
    atomic_write_bytes(path, png.tobytes())


def public(result: Dict[str, Any]) -> Dict[str, Any]:
    return {k: v for k, v in result.items() if not k.startswith("_")}


def test_report(result: Dict[str, Any]) -> Dict[str, Any]:
    """The ``test`` section of a report from :func:`intent.vision.train.evaluate`'s result, with
    the paper's numbers beside ours."""
    m = result["map"]
    return {"map": m["map"], "paper_map": PAPER_MAP, "ap_per_class": m["ap"], "n_ground_truth": m["n_ground_truth"],
            "iou_threshold": m["iou_threshold"], "accuracy_per_phase": result["accuracy_per_phase"],
            "paper_vision_accuracy_per_phase": PAPER_VISION_ACCURACY_PER_PHASE,
            **{k: v for k, v in public(result).items() if k not in ("map", "accuracy_per_phase")}}


def main(argv=None) -> int:
    args = parse_args(argv)
    import numpy as np
    import torch

    from envs import frame_sets as vd
    from intent.vision.augment import AugmentConfig
    from intent.vision.backgrounds import generate_backgrounds, load_backgrounds
    from intent.vision.detector import Detector, DetectorConfig
    from intent.vision.train import TrainConfig, evaluate, train

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    data_dir = Path(args.data) if args.data else out / "data"
    data_name, iterations, batch, val_every = TRAIN_PRESETS[args.preset]
    data_preset = vd.DATA_PRESETS[data_name]
    if args.objects:
        from sim.catalog import Catalog

        try:
            Catalog().select(args.objects)
        except KeyError as e:
            raise SystemExit(f"train_vision: {e.args[0]}")
        data_preset = replace(data_preset, objects=tuple(args.objects))
    t_start = time.perf_counter()
    times: Dict[str, float] = {}

    t0 = time.perf_counter()
    train_set = vd.load_or_build(data_dir, data_preset, args.seed, "train", args.workers, log)
    test_set = vd.load_or_build(data_dir, data_preset, args.seed, "test", args.workers, log)
    times["data_seconds"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    if args.backgrounds:
        bg_dir = Path(args.backgrounds)
    else:
        bg_dir = DEFAULT_BACKGROUNDS
        generate_backgrounds(bg_dir, args.n_backgrounds, seed=0)
    backgrounds = load_backgrounds(bg_dir, train_set.size)
    times["backgrounds_seconds"] = time.perf_counter() - t0
    log(f"{len(backgrounds)} backgrounds from {bg_dir}")

    # validation: 10% of the training frames (as the paper splits its training images)
    rng = np.random.default_rng(args.seed)
    perm = rng.permutation(len(train_set))
    n_val = max(1, len(train_set) // 10)
    val_set = train_set.subset(np.sort(perm[:n_val]))
    fit_set = train_set.subset(np.sort(perm[n_val:]))

    aug = AugmentConfig() if args.paste is None else replace(AugmentConfig(), paste=float(args.paste))
    tcfg = TrainConfig(iterations=args.iterations or iterations, batch=batch, seed=args.seed, threads=args.threads,
                       bf16=not args.no_bf16, augment=aug)
    w, h = train_set.size
    # reports are computed in float32 so that they do not depend on the CPU's bfloat16 support
    # (bfloat16 inference, the default where it is native, moves mAP by about 0.0005)
    det = Detector(DetectorConfig(width=w, height=h), precision="float32", seed=args.seed)
    n_params = sum(p.numel() for p in det.net.parameters())
    log(f"training {tcfg.iterations} iterations x {tcfg.batch} on {len(fit_set)} frames ({n_params} parameters)")
    t0 = time.perf_counter()
    history = train(det, fit_set, tcfg, backgrounds, val=val_set, val_every=val_every, log=log)
    times["train_seconds"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    result = evaluate(det, test_set)
    times["eval_seconds"] = time.perf_counter() - t0
    m = result["map"]
    log(f"test mAP@0.5 {m['map']:.4f}; accuracy per phase "
        + ", ".join(f"{k} {v:.3f}" for k, v in result["accuracy_per_phase"].items() if v is not None))

    det.meta = {"preset": args.preset, "seed": args.seed, "trained_iterations": tcfg.iterations,
                "test_map": m["map"], "version": 1, "created_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}
    det.save(out / "detector.pt")
    training_curve(history, out / "training_curve.png", m["map"])
    detections_figure(test_set, result, out / "detections.png", seed=args.seed)
    times["total_seconds"] = time.perf_counter() - t_start
    report = {
        "meta": run_metadata(args, torch_threads=torch.get_num_threads()),
        "preset": args.preset,
        "data": {"preset": data_preset.as_dict(), "folder": str(data_dir),
                 "train": {"frames": len(train_set), "boxes": int(len(train_set.boxes)), **{k: train_set.meta.get(k) for k in ("trials", "trial_outcomes", "trials_with_distractors")}},
                 "fit_frames": len(fit_set), "validation_frames": len(val_set),
                 "test": {"frames": len(test_set), "boxes": int(len(test_set.boxes)), **{k: test_set.meta.get(k) for k in ("trials", "trial_outcomes", "trials_with_distractors")}},
                 "image_size": [w, h], "backgrounds": {"folder": str(bg_dir), "count": len(backgrounds)}},
        "detector": {"config": det.config.to_dict(), "parameters": n_params, "checkpoint": str(out / "detector.pt")},
        "training": {"config": tcfg.as_dict(), "seconds": history["train_seconds"],
                     "images_per_s": history["train_images_per_s"], "images": history["train_images"],
                     "curve": {k: history[k] for k in ("iteration", "loss", "heat", "size", "offset", "class", "lr",
                                                       "images_per_s", "val_iteration", "val_map")}},
        "test": test_report(result),
        "times": times,
        "files": {"checkpoint": "detector.pt", "training_curve": "training_curve.png", "detections": "detections.png"},
    }
    write_json(out / "vision_report.json", report)
    log(f"wrote {out / 'vision_report.json'} ({times['total_seconds']:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
