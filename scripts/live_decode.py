#!/usr/bin/env python3
"""Decode live EMG (and the head camera and gaze, when they stream) from Lab Streaming Layer and
publish the decisions as a stream.

Subscribes to the first stream of type EMG (or --emg-name) and, with them on the network, the
frames (type VideoFrames, or --frames-name) and gaze (type Gaze, or --gaze-name) streams of the
same source; runs the streaming EMG decoder (the offline pipeline's numbers, chunk by chunk),
the detector on every frame with the paper's gaze selection, a fusion rule and the prosthesis
controller, and publishes every 32 ms decision on ``graspfusion_decisions`` (gesture, phase,
vision and fused probabilities, controller state, preshape and command; layout and timing rules
in envs/live.py).  Reports the latency from the arrival of the chunk that completes a window to
the published decision.

  scripts/live_decode.py --model out/models/s0.skops
  scripts/live_decode.py --train-from out/sessions/s0_cw.npz --json out/live.json
  scripts/live_decode.py --model m.skops --vision-sync wait   # decisions equal an offline pass

--train-from trains the subject's model on that session's training trials first (GGS labels,
the paper's forests; --n-estimators to make it quicker).  Without a frames stream (or with
--no-vision) the fusion rule sees vision missing.  Needs the [live] extra (pylsl).
"""

from __future__ import annotations

import argparse
import sys
from typing import List, Optional

import _common  # noqa: F401  (paths, headless GL)

from intent.fileio import run_metadata, write_json
from intent.fusion import RULES


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--model", metavar="FILE.skops", help="a trained subject model (intent/emg/classifier.py)")
    src.add_argument("--train-from", metavar="SESSION.npz", help="train on this session's training trials first")
    p.add_argument("--n-estimators", type=int, default=50, help="trees per forest with --train-from (paper: 50)")
    p.add_argument("--rule", choices=[r for r in RULES if r not in ("reliability", "bayes_filter")],
                   default="missing_aware", help="fusion rule (default %(default)s)")
    p.add_argument("--emg-name", default=None, help="EMG stream name (default: the first stream of type EMG)")
    p.add_argument("--resolve-timeout", type=float, default=10.0, help="seconds to wait for the stream")
    p.add_argument("--idle-timeout", type=float, default=2.0, help="stop after this many seconds without data")
    p.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    p.add_argument("--wait-for-subscriber", type=float, default=0.0, metavar="S",
                   help="wait up to S seconds for a receiver of the decisions before decoding (default 0)")
    v = p.add_argument_group("vision (when a frames stream is found)")
    v.add_argument("--detector", metavar="FILE.pt", default=None,
                   help="detector checkpoint (default: the committed assets/models/detector.pt)")
    v.add_argument("--no-vision", action="store_true", help="decode the EMG only, even with frames on the network")
    v.add_argument("--frames-name", default=None, help="frames stream name (default: type VideoFrames)")
    v.add_argument("--gaze-name", default=None, help="gaze stream name (default: type Gaze)")
    v.add_argument("--selection", choices=["paper", "thresholded"], default="paper",
                   help="gaze selection: the paper's nearest box, or only within 4 deg (default %(default)s)")
    v.add_argument("--vision-sync", choices=["latest", "wait"], default="latest",
                   help="latest (default): a decision never waits for the detector, a late frame counts from "
                        "the next decision; wait: a decision waits for its due frame (equal to an offline pass)")
    v.add_argument("--detector-executor", choices=["process", "thread"], default="process",
                   help="the detector in a process of its own (default; the EMG decoding never waits for "
                        "Python's interpreter lock) or a thread")
    p.add_argument("--json", metavar="FILE", default=None, help="write the latency statistics here")
    return p


def main(argv: Optional[List[str]] = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    import math

    if args.n_estimators < 1:
        parser.error(f"--n-estimators must be >= 1, got {args.n_estimators}")
    for name, value, positive in (("--resolve-timeout", args.resolve_timeout, True),
                                  ("--idle-timeout", args.idle_timeout, True), ("--duration", args.duration, True),
                                  ("--wait-for-subscriber", args.wait_for_subscriber, False)):
        if value is not None and (not math.isfinite(value) or value < 0 or (positive and value == 0)):
            parser.error(f"{name} must be a finite number {'> 0' if positive else '>= 0'}, got {value}")
    try:
        if args.model:
            from intent.emg.classifier import load_model

            model = load_model(args.model)
        else:
            from envs.decoders import DecoderSettings, train_on_session
            from intent.emg.classifier import ForestParams
            from intent.sessions import read_session

            session = read_session(args.train_from)
            print(f"training on the training trials of {args.train_from} ...", file=sys.stderr)
            model = train_on_session(session, DecoderSettings(forest=ForestParams(n_estimators=args.n_estimators)))
        from envs.live import live_detector, run_live_decoder

        detector = None
        if not args.no_vision:
            from envs.protocol_run import DEFAULT_DETECTOR

            detector = live_detector(args.detector or DEFAULT_DETECTOR, args.detector_executor,
                                     " (--detector PATH, or --no-vision)")
        stats = run_live_decoder(model, args.rule, emg_name=args.emg_name, resolve_timeout_s=args.resolve_timeout,
                                 idle_timeout_s=args.idle_timeout, max_duration_s=args.duration,
                                 wait_for_subscriber_s=args.wait_for_subscriber, detector=detector,
                                 frames_name=args.frames_name, gaze_name=args.gaze_name, selection=args.selection,
                                 vision_sync=args.vision_sync, detector_executor=args.detector_executor)
    except (ValueError, RuntimeError, ImportError, OSError) as exc:
        print(f"live_decode: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    s = stats.summary()
    lat = s["latency_ms"]
    if lat["n"]:
        print(f"{s['decisions']} decisions from {s['emg_samples']} samples in {s['wall_s']:.1f} s; latency ms "
              f"p50 {lat['p50']:.2f}, p99 {lat['p99']:.2f}, max {lat['max']:.2f}")
    else:
        print("no decisions (the stream ended before the first 320 ms window)")
    if s["vision"]:
        print(f"vision: {s['frames']} frames ({s['frames_dropped']} undecodable), {s['gaze_samples']} gaze samples; "
              f"{s['detection_wait_ms']['n']} decisions waited for a detection, "
              f"{s['decisions_ahead_of_a_detection']} went ahead of one")
    elif not args.no_vision:
        print("vision: no frames stream found; fused with vision missing")
    if args.json:
        write_json(args.json, {**s, "meta": run_metadata(args)})
    return 0


if __name__ == "__main__":
    sys.exit(main())
