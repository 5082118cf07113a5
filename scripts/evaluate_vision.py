#!/usr/bin/env python3
"""Evaluate a trained grasp-type detector on the test trials of a preset (no training).

  scripts/evaluate_vision.py out/vision_paper/detector.pt --preset paper --data out/vision_paper/data \\
      --json out/vision_paper/evaluation.json

Renders (or reuses, from DATA) the preset's test frames, runs the detector in float32 and writes
JSON: test mAP@0.5 (all-point AP per class, mean over classes), AP per class, vision accuracy per
phase from the gaze-selected evidence, why evidence was missing per phase, how often the selected
box is the trial's object per phase; plus a PNG of detections on test frames next to the JSON.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

import _common  # noqa: F401  (repository root on sys.path, MUJOCO_GL)
from intent.fileio import run_metadata, write_json
from train_vision import TRAIN_PRESETS, detections_figure, log, test_report


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("checkpoint", help="detector checkpoint (scripts/train_vision.py writes detector.pt)")
    p.add_argument("--preset", choices=sorted(TRAIN_PRESETS), default="quick", help="whose test trials (default quick)")
    p.add_argument("--data", required=True, help="frame-set cache folder (reused when made with the same settings)")
    p.add_argument("--json", required=True, help="output file")
    p.add_argument("--seed", type=int, default=0, help="seed of subjects, trials, split and gaze (default 0)")
    p.add_argument("--objects", nargs="+", default=None, help="only these catalog objects (default: the preset's)")
    p.add_argument("--workers", type=int, default=2, help="rendering processes (default 2)")
    p.add_argument("--threads", type=int, default=2, help="torch threads (default 2)")
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    import torch

    from envs import frame_sets as vd
    from intent.vision.detector import Detector, DetectorError
    from intent.vision.train import evaluate

    try:
        det = Detector.load(args.checkpoint, precision="float32")
    except DetectorError as e:
        raise SystemExit(f"evaluate_vision: {e}")
    preset = vd.DATA_PRESETS[TRAIN_PRESETS[args.preset][0]]
    if args.objects:
        preset = replace(preset, objects=tuple(args.objects))
    test_set = vd.load_or_build(Path(args.data), preset, args.seed, "test", args.workers, log)
    if test_set.size != (det.config.width, det.config.height):
        raise SystemExit(f"evaluate_vision: {args.checkpoint} takes {det.config.width} x {det.config.height} frames, "
                         f"the {args.preset} preset renders {test_set.size[0]} x {test_set.size[1]}")
    torch.set_num_threads(args.threads)
    t0 = time.perf_counter()
    result = evaluate(det, test_set)
    m = result["map"]
    log(f"test mAP@0.5 {m['map']:.4f}; accuracy per phase "
        + ", ".join(f"{k} {v:.3f}" for k, v in result["accuracy_per_phase"].items() if v is not None))
    out = Path(args.json)
    png = out.with_name(out.stem + "_detections.png")
    detections_figure(test_set, result, png, seed=args.seed)
    report = {
        "meta": run_metadata(args, torch_threads=torch.get_num_threads()),
        "checkpoint": {"path": str(args.checkpoint), "meta": det.meta, "config": det.config.to_dict()},
        "data": {"preset": preset.as_dict(), "frames": len(test_set), "boxes": int(len(test_set.boxes))},
        "test": test_report(result),
        "seconds": time.perf_counter() - t0,
        "files": {"detections": png.name},
    }
    write_json(out, report)
    log(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
