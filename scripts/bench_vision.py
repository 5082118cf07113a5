#!/usr/bin/env python3
"""Speed of the vision module on this machine, written as JSON:

  scripts/bench_vision.py --json out/bench_vision.json [--checkpoint out/vision_quick/detector.pt]

- detector inference latency per frame at the default input size (480 x 270), batch 1, one
  torch thread (p50 / p90 / p99 / mean over --frames calls, after warm-up): the network alone,
  and network + decoding + NMS + gaze selection (what a real-time loop pays per frame), in the
  --precision given (default auto: bfloat16 where the CPU computes it natively, AVX-512 BF16 or
  AMX, else float32), plus the network alone in both float32 and bfloat16;
  target p50 <= 10 ms for the latter (printed as the ratio target / measured);
- training throughput: images per second of training steps (forward, loss, backward, AdamW) on
  batches of the training crops, bfloat16 autocast, one thread, data already augmented (the
  loader runs in its own process);
- augmentation throughput: training samples per second of the data pipeline (crop, copy-paste
  with Poisson blending onto a background, HSV and geometric jitter, targets), one process;
  and the GrabCut refinement of a frame's foreground, per frame.

Without --checkpoint the detector has random weights (same cost).  Inputs are rendered frames of
a few trials (sim), so the pipeline sees real boxes and masks.
"""

from __future__ import annotations

import argparse
import sys
import time

import _common  # noqa: F401  (repository root on sys.path, MUJOCO_GL)
from envs.sources import REPO_ROOT
from intent.fileio import run_metadata, write_json


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--json", required=True, help="output file")
    p.add_argument("--checkpoint", default=None, help="detector checkpoint (default: random weights)")
    p.add_argument("--frames", type=int, default=200, help="inference calls to time (default 200)")
    p.add_argument("--train-steps", type=int, default=8, help="training steps to time (default 8)")
    p.add_argument("--samples", type=int, default=200, help="augmented samples to time (default 200)")
    p.add_argument("--precision", choices=("auto", "float32", "bfloat16"), default="auto",
                   help="inference precision timed end to end (default auto: bfloat16 where the CPU has it natively)")
    p.add_argument("--quick", action="store_true", help="small counts (a smoke test)")
    return p.parse_args(argv)


def stats_ms(ts):
    import numpy as np

    a = np.asarray(ts) * 1000.0
    return {"p50_ms": float(np.percentile(a, 50)), "p90_ms": float(np.percentile(a, 90)),
            "p99_ms": float(np.percentile(a, 99)), "mean_ms": float(a.mean()), "n": int(len(a))}


def sample_frames(width: int):
    """A small frame set rendered from a few trials at ``width`` (training-style: foreground masks too)."""
    from envs import frame_sets as vd

    preset = vd.DataPreset(width=width, train_frames=6, objects=("water_bottle", "die", "basket", "marker", "bowl", "card_stand"))
    return vd.build_frame_set(preset, 0, "train", workers=1, keys=vd.trial_keys(preset, 0, "train")[::4])


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.quick:
        args.frames, args.train_steps, args.samples = 20, 2, 20
    import cv2
    import numpy as np
    import torch

    from intent.vision.augment import AugmentConfig
    from intent.vision.masks import foreground_mask
    from intent.vision.backgrounds import generate_backgrounds, load_backgrounds
    from intent.vision.detector import Detector, DetectorConfig, native_bfloat16
    from intent.vision.evidence import evidence_from_detections
    from intent.vision.train import TARGET_KEYS, TrainConfig, TrainSamples, detection_loss

    torch.set_num_threads(1)
    cv2.setNumThreads(1)
    det = Detector.load(args.checkpoint) if args.checkpoint else Detector(DetectorConfig())
    det.net.eval()
    cfg = det.config
    t0 = time.perf_counter()
    frames = sample_frames(cfg.width)
    render_s = time.perf_counter() - t0
    if frames.size != (cfg.width, cfg.height):
        raise SystemExit(f"bench_vision: frames are {frames.size}, the detector takes {cfg.width} x {cfg.height}")
    images = [frames.images[i % len(frames)] for i in range(args.frames)]

    # --- inference latency, in each precision (``auto`` is what Detector uses by default)
    def network_ms(precision: str):
        det.precision = precision
        net = det.inference_net()
        with torch.inference_mode():
            for _ in range(10):
                net(det.to_tensor(images[:1]).to(det.inference_dtype))
            ts = []
            for im in images:
                xi = det.to_tensor([im]).to(det.inference_dtype)
                t = time.perf_counter()
                net(xi)
                ts.append(time.perf_counter() - t)
        return ts

    t_net_precision = {p: network_ms(p) for p in ("float32", "bfloat16")}
    det.precision = args.precision
    t_net = network_ms(args.precision)
    for im in images[:5]:
        det.detect(im)
    t_full = []
    for i, im in enumerate(images):
        t = time.perf_counter()
        d = det.detect(im, score_threshold=0.3)
        evidence_from_detections(d, frames.gaze_xy[i % len(frames)], float(frames.gaze_confidence[i % len(frames)]),
                                 frames.size)
        t_full.append(time.perf_counter() - t)

    # --- augmentation throughput (one process)
    generate_backgrounds(REPO_ROOT / "out" / "backgrounds", 200, seed=0)
    bgs = load_backgrounds(REPO_ROOT / "out" / "backgrounds", frames.size, limit=50)
    tcfg = TrainConfig()
    ds = TrainSamples(frames, tcfg, bgs, {lab: k for k, lab in enumerate(cfg.labels)}, 10 ** 6)
    for i in range(5):
        ds[i]
    t = time.perf_counter()
    for i in range(args.samples):
        ds[i]
    aug_s = time.perf_counter() - t
    no_paste = TrainSamples(frames, TrainConfig(augment=AugmentConfig(paste=0.0)), bgs,
                            {lab: k for k, lab in enumerate(cfg.labels)}, 10 ** 6)
    t = time.perf_counter()
    for i in range(args.samples):
        no_paste[i]
    aug0_s = time.perf_counter() - t
    t_gc = []
    for i in range(min(len(frames), max(5, args.samples // 10))):
        t = time.perf_counter()
        foreground_mask(frames.images[i], frames.entity[i])
        t_gc.append(time.perf_counter() - t)

    # --- training throughput (pre-made batches)
    train_net = Detector(cfg).net.train()
    opt = torch.optim.AdamW(train_net.parameters(), 1e-3)
    batch = [ds[i] for i in range(tcfg.batch)]
    xb = torch.stack([b[0] for b in batch]).float().div_(255.0)
    tb = {k: torch.stack([b[j + 1] for b in batch]) for j, k in enumerate(TARGET_KEYS)}
    step_t = []
    for s in range(args.train_steps + 1):
        t = time.perf_counter()
        with torch.autocast("cpu", dtype=torch.bfloat16):
            out = train_net(xb)
        loss, _ = detection_loss(out, tb)
        opt.zero_grad()
        loss.backward()
        opt.step()
        if s:
            step_t.append(time.perf_counter() - t)

    report = {
        "meta": run_metadata(args, torch_threads=torch.get_num_threads(), checkpoint=args.checkpoint),
        "input_size": [cfg.width, cfg.height],
        "parameters": int(sum(p.numel() for p in det.net.parameters())),
        "inference": {"precision": args.precision, "dtype": str(det.inference_dtype).replace("torch.", ""),
                      "native_bfloat16": native_bfloat16(),
                      "network": stats_ms(t_net), "detect_nms_and_evidence": stats_ms(t_full),
                      "network_by_precision": {p: stats_ms(v) for p, v in t_net_precision.items()},
                      # the target is on what a control loop pays per frame: network, decoding, NMS, gaze
                      "target_p50_ms": 10.0, "target_ratio": float(10.0 / (np.percentile(t_full, 50) * 1000)),
                      "meets_target": bool(np.percentile(t_full, 50) * 1000 <= 10.0),
                      "batch": 1, "threads": 1},
        "training": {"images_per_s": float(tcfg.batch * len(step_t) / sum(step_t)), "batch": tcfg.batch,
                     "crop": list(tcfg.crop), "bf16": True, "threads": 1, "steps": len(step_t)},
        "augmentation": {"samples_per_s": float(args.samples / aug_s),
                         "samples_per_s_without_paste": float(args.samples / aug0_s),
                         "paste_probability": tcfg.augment.paste, "crop": list(tcfg.crop),
                         "grabcut_foreground_ms_per_frame": stats_ms(t_gc)["p50_ms"]},
        "setup": {"frames": len(frames), "render_seconds": render_s},
    }
    write_json(args.json, report)
    inf = report["inference"]
    print(f"inference p50 {inf['network']['p50_ms']:.2f} ms (network), {inf['detect_nms_and_evidence']['p50_ms']:.2f} ms "
          f"with decoding and evidence (target 10 ms: ratio {inf['target_ratio']:.2f}); training {report['training']['images_per_s']:.0f} img/s; augmentation "
          f"{report['augmentation']['samples_per_s']:.0f} samples/s -> {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
