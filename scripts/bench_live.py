#!/usr/bin/env python3
"""Live decoding latency on this machine: a synthetic session published over Lab Streaming
Layer at its real rate (scripts/stream_session.py in its own process) and decoded live (scripts/live_decode.py's loop, with the
paper's forests trained on the session's training trials); prints the latency percentiles from
the arrival of the chunk completing a window to the published decision and the ratio of p99 to
the 5 ms target, and writes JSON.  Needs the [live] extra.

--vision adds the head camera: the session then carries the frames of the scripted grasp
(envs.synthetic_sessions, PNG), published on their own stream, and the decoder runs the committed
detector on them (in a process of its own, or --detector-executor thread) with the paper's gaze
selection; the decision latency then includes any wait for a detection still running, reported on its own.
The exit status checks the 5 ms target for the EMG-only run; with --vision the numbers are reported.

  scripts/bench_live.py --objects die soda_can --json out/bench_live.json
  scripts/bench_live.py --vision --json out/bench_live_vision.json
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import uuid
from pathlib import Path
from typing import List, Optional

import _common  # noqa: F401  (paths, headless GL)

from intent.fileio import run_metadata, write_json

TARGET_P99_MS = 5.0


def main(argv: Optional[List[str]] = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--objects", nargs="+", default=["die", "soda_can"], help="catalog objects (6 trials each)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--speed", type=float, default=1.0, help="playback speed (default real time)")
    p.add_argument("--rule", default="missing_aware")
    p.add_argument("--vision", action="store_true", help="with head-camera frames and the detector")
    p.add_argument("--detector", default=None, help="detector checkpoint (default: the committed one)")
    p.add_argument("--detector-executor", choices=["process", "thread"], default="process",
                   help="run the detector in a process of its own (default) or a thread of the decoder")
    p.add_argument("--vision-sync", choices=["latest", "wait"], default="latest",
                   help="latest (default): a decision never waits for the detector; wait: it waits for a due "
                        "frame's detection (the decisions then equal an offline pass)")
    p.add_argument("--json", default=None, help="write the results here")
    args = p.parse_args(argv)

    from envs.decoders import DecoderSettings, train_on_session
    from envs.live import run_live_decoder
    from envs.synthetic_sessions import synthesize_session
    from intent.sessions import write_session

    session = synthesize_session(args.seed, 0, "cw", args.objects, frames=args.vision)
    model = train_on_session(session, DecoderSettings(), seed=args.seed)
    detector = None
    if args.vision:
        from envs.live import live_detector
        from envs.protocol_run import DEFAULT_DETECTOR

        detector = live_detector(args.detector or DEFAULT_DETECTOR, args.detector_executor)
    prefix = f"gfbench_{uuid.uuid4().hex[:8]}"
    with tempfile.TemporaryDirectory() as tmp:
        path = write_session(Path(tmp) / "session.npz", session)
        # the amplifier is another process, as on a rig (a publisher thread here would hold the
        # GIL for up to the 5 ms switch interval and add that to the decoder's latency)
        pub = subprocess.Popen([sys.executable, str(Path(__file__).with_name("stream_session.py")), str(path),
                                "--speed", str(args.speed), "--max-gap", "1.0", "--prefix", prefix, "--wait", "30"],
                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            stats = run_live_decoder(model, args.rule, emg_name=f"{prefix}_emg", resolve_timeout_s=30.0,
                                     idle_timeout_s=2.0, detector=detector,
                                     frames_name=f"{prefix}_frames" if args.vision else None,
                                     gaze_name=f"{prefix}_gaze" if args.vision else None,
                                     detector_executor=args.detector_executor, vision_sync=args.vision_sync)
        finally:
            pub.wait(timeout=60)
    s = stats.summary()
    lat = s["latency_ms"]
    ratio = lat["p99"] / TARGET_P99_MS if lat["n"] else None
    print(f"{s['decisions']} decisions over {s['wall_s']:.1f} s (load average {os.getloadavg()[0]:.1f}); latency ms "
          f"p50 {lat['p50']:.3f}, p90 {lat['p90']:.3f}, p99 {lat['p99']:.3f}, max {lat['max']:.3f}; "
          f"p99 / target {TARGET_P99_MS} ms = {ratio:.2f}")
    if args.vision:
        w = s["detection_wait_ms"]
        print(f"vision: {s['frames']} frames ({s['frames_dropped']} dropped), {s['gaze_samples']} gaze samples; "
              f"{w['n']} decisions waited for a detection" + (f" (p50 {w['p50']:.1f} ms, max {w['max']:.1f})"
                                                               if w["n"] else "")
              + f", {s['decisions_ahead_of_a_detection']} went ahead of one")
    if args.json:
        write_json(args.json, {**s, "target_p99_ms": TARGET_P99_MS, "p99_over_target": ratio,
                               "load_average_1min": os.getloadavg()[0], "n_trees": model.n_nodes(),
                               "meta": run_metadata(args)})
    if args.vision:  # the 5 ms target is the EMG decoder's; with the detector the numbers are reported
        return 0 if ratio is not None else 1
    return 0 if ratio is not None and ratio <= 1.0 else 1


if __name__ == "__main__":
    sys.exit(main())
