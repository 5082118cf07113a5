#!/usr/bin/env python3
"""Segment one EMG recording with Greedy Gaussian Segmentation (Hallac, Nystrup, Boyd 2019).

GGS runs on the raw EMG (no filtering or normalisation, as in the paper), after scaling every
channel to unit variance so that lambda means the same for any unit; --no-scale turns that off.
Writes the breakpoints (sample indices where a new segment starts), their times, the lambda
used and the phases they imply under the chosen layout.

  scripts/segment.py data/s0/trial_003.npz --k 3 --json out/segments.json
"""

from __future__ import annotations

import argparse
import sys
from typing import List, Optional

from intent.fileio import write_json
from intent.emg.dataset import RecordingError, read_recording
from intent.emg.ggs import DEFAULT_LAMBDA, DEFAULT_LAYOUT, GGS_MODES, PHASE_LAYOUTS, segment_trial


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("recording", metavar="RECORDING", help="a .npz recording (format: intent/emg/dataset.py)")
    p.add_argument("--k", type=int, default=3, help="number of breakpoints (default 3: four phases)")
    p.add_argument("--lam", type=float, default=DEFAULT_LAMBDA,
                   help=f"covariance regularisation lambda, in units of channel variance (default {DEFAULT_LAMBDA})")
    p.add_argument("--no-scale", action="store_true", help="use the raw units (lambda then depends on them)")
    p.add_argument("--authors-objective", action="store_true",
                   help="include the authors' extra -lambda*tr(inverse covariance) term (github cvxgrp/GGS)")
    p.add_argument("--mode", choices=GGS_MODES, default="paper",
                   help="'paper' (default: the paper's objective, exact means) or 'authors' (the published "
                        "code's decisions: trace term and its left-mean typo; see intent/emg/ggs.py)")
    p.add_argument("--layout", choices=sorted(PHASE_LAYOUTS), default=DEFAULT_LAYOUT,
                   help="how segments map to phases, reported when --k fits it (default %(default)s)")
    p.add_argument("--json", metavar="FILE", default=None, help="write the result as JSON here")
    return p


def main(argv: Optional[List[str]] = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return _segment(args)
    except (RecordingError, ValueError, OSError) as exc:  # bad file, bad --k / --lam, a --json that cannot be written
        print(f"segment: error: {exc}", file=sys.stderr)
        return 2


def _segment(args) -> int:
    rec = read_recording(args.recording)
    res = segment_trial(rec.emg, k=args.k, lam=args.lam, scale=not args.no_scale, mode=args.mode,
                       trace_term=True if args.authors_objective else None)
    names = PHASE_LAYOUTS[args.layout]
    out = {
        "recording": str(args.recording),
        "n_samples": rec.n_samples,
        "fs": rec.fs,
        "k": args.k,
        "lam": res.lam,
        "scaled_to_unit_variance": not args.no_scale,
        "mode": args.mode,
        "objective": "authors (with trace term)" if res.trace_term else "paper",
        "breakpoints": list(res.breakpoints),
        "breakpoints_s": [b / rec.fs for b in res.breakpoints],
        "log_likelihood": res.log_likelihood,
        "layout": args.layout,
        "segments": [
            {"start": a, "stop": b, "phase": names[i] if len(res.breakpoints) == len(names) - 1 else None}
            for i, (a, b) in enumerate(zip(res.bounds[:-1], res.bounds[1:]))
        ],
    }
    print(f"{args.recording}: breakpoints {out['breakpoints']} (lambda {res.lam:g}) "
          f"= {', '.join(f'{t:.3f}' for t in out['breakpoints_s'])} s")
    if len(res.breakpoints) < args.k:
        print(f"segment: only {len(res.breakpoints)} breakpoints: no further split raises the likelihood",
              file=sys.stderr)
    if args.json:
        write_json(args.json, out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
