#!/usr/bin/env python3
"""Robustness sweep: the closed-loop protocol at several severities of one artifact factor.

Runs scripts/run_protocol.py's protocol once per level (OUT/levels/<i>_<level>/, each a full
report, resumable) with the artifact in the test trials; the decoders train on clean training
trials once for the whole sweep (--train-under: under the artifact, per level).  Writes
OUT/sweep.json (curves of accuracy per phase per modality and fusion rule, grasp success and
actuation margin per policy vs severity; schema in envs/sweep.py), OUT/sweep.md and the figures
OUT/sweep.png (reach accuracy, success, margin: single modalities and fusion on one plot) and
OUT/sweep_phases.png.  The headline: the severity at which each single modality falls below 60 %
reach accuracy, and the fused accuracy there.

  scripts/sweep.py --factor occlusion --levels 0 0.25 0.5 0.75 1 --out out/sweep_occlusion
  scripts/sweep.py --factor electrode_shift --levels 0 0.5 1 1.5 2 --fusion paper_smoothed bayes_filter \\
      --out out/sweep_shift
  scripts/sweep.py --factor fatigue --levels 0 0.5 1 2 --preset paper --ray auto --out out/sweep_fatigue

Factors (severity, envs/artifacts.py): electrode_shift (cm), fatigue (1 = -20 % median frequency
at full fatigue), motion_artifacts (1 = ~150 uV transients), emg_noise (uV RMS added),
dead_channel (0..1 of one channel's signal lost), lighting (0..1: dimmer and warmer), occlusion
(0..1 of the target's width hidden by a distractor), gaze_noise (deg sd added), gaze_dropout
(dropouts per minute added), calibration_drift (1 = 0.5 deg/min).  Severity 0 is the clean run.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import List, Optional

import _common  # noqa: F401  (paths, headless GL)

from envs.artifacts import FACTORS
from envs.protocol_run import PRESETS
from intent.fusion import RULES


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--factor", required=True, choices=list(FACTORS), help="the artifact factor to sweep")
    p.add_argument("--levels", required=True, type=float, nargs="+", metavar="SEVERITY",
                   help="severities, increasing (0 = the clean run)")
    p.add_argument("--out", required=True, help="output folder (created; a rerun resumes in it)")
    p.add_argument("--preset", choices=sorted(PRESETS), default="quick", help="protocol size (default quick)")
    p.add_argument("--fusion", nargs="+", default=None, choices=list(RULES),
                   help="fusion rules that drive the hand (default: the preset's); every rule is scored")
    p.add_argument("--train-under", action="store_true",
                   help="train the decoders under the artifact too (default: on clean training trials)")
    p.add_argument("--subjects", type=int, default=None, help="number of synthetic subjects (default: the preset's)")
    p.add_argument("--objects", nargs="+", default=None, help="catalog object names (default: the preset's)")
    p.add_argument("--sessions", nargs="+", default=None, choices=["cw", "ccw"], help="sessions (default: both)")
    p.add_argument("--seed", type=int, default=0, help="seed (default 0)")
    p.add_argument("--emg-preset", default="default",
                   help="synthetic EMG preset (sim.emg.PRESETS, e.g. motor_units; default default = the noise model)")
    p.add_argument("--workers", type=int, default=None,
                   help="worker processes (default 2), or Ray actors with --ray (default: one per cluster CPU)")
    p.add_argument("--ray", metavar="ADDRESS", default=None,
                   help="run the trials on Ray actors: 'local' (a private instance here), 'auto' (the cluster "
                        "`ray start` runs) or HOST:PORT; see run_protocol.py --help (default: local processes)")
    p.add_argument("--detector", default=None, help="detector checkpoint (default assets/models/detector.pt)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    return p


def main(argv: Optional[List[str]] = None) -> int:
    args = build_parser().parse_args(argv)
    from envs.protocol_run import RunConfig
    from envs.sweep import run_sweep

    base = RunConfig(preset=args.preset, out=args.out, subjects=args.subjects,
                     objects=tuple(args.objects) if args.objects else None,
                     sessions=tuple(args.sessions) if args.sessions else None,
                     fusion=tuple(args.fusion) if args.fusion else None, seed=args.seed, emg_preset=args.emg_preset,
                     workers=args.workers if args.workers is not None else (0 if args.ray else 2), ray=args.ray,
                     detector=args.detector, examples=0, progress=not args.no_progress)

    def announce(i: int, level: float) -> None:
        print(f"\n== {args.factor} = {level:g} ({i + 1} of {len(args.levels)}) ==", file=sys.stderr, flush=True)

    from envs.backends import WorkerCrashError, WorkerSetupError

    try:
        result = run_sweep(args.factor, args.levels, base, Path(args.out), args.train_under, on_level=announce,
                           argv=args)
    except (ValueError, OSError, ImportError, WorkerCrashError, WorkerSetupError) as e:
        print(f"sweep: error: {e}", file=sys.stderr)
        return 2
    print(f"\nreach accuracy (%) vs {args.factor} ({result['unit']}): " + " ".join(f"{x:g}" for x in result["levels"]))
    for m, row in result["accuracy"].items():
        print(f"  {m:24s} " + " ".join("   -" if v is None else f"{100 * v:5.1f}" for v in row["reach"]))
    for m, h in result["headline"].items():
        x = h["severity_below_threshold"]
        print(f"{m}: " + ("stays >= 60% within the levels" if x is None else
                          f"below 60% from {x:.3g}; fused there: " + ", ".join(
                              f"{f} {100 * v:.1f}%" for f, v in h["fused_reach_there"].items() if v is not None)))
    print(f"wrote {args.out}/sweep.json, sweep.md, sweep.png, sweep_phases.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
