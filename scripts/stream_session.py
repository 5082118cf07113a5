#!/usr/bin/env python3
"""Publish a recorded session (synthetic or real) as Lab Streaming Layer streams at its real
rate: EMG, gaze (Pupil Capture's LSL relay layout) and event markers, standing in for an
amplifier and an eye tracker (envs/live.py documents the streams).

  scripts/stream_session.py out/sessions/s0_cw.npz                 # real time
  scripts/stream_session.py out/sessions/s0_cw.npz --trials 0 1 2 --speed 2 --max-gap 1.0

Pair with scripts/live_decode.py (another terminal, or another machine on the network).
Needs the [live] extra (pylsl).
"""

from __future__ import annotations

import argparse
import sys
from typing import List, Optional

import _common  # noqa: F401  (paths, headless GL)

from intent.sessions import SessionError, read_session


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("session", metavar="SESSION.npz", help="session file (scripts/export_session.py, import_session.py)")
    p.add_argument("--trials", type=int, nargs="*", default=None, help="only these trial indices (default: all)")
    p.add_argument("--speed", type=float, default=1.0, help="playback speed (default 1 = the recording's rate)")
    p.add_argument("--max-gap", type=float, default=None, metavar="S",
                   help="shorten gaps between trials to at most S seconds (default: keep them)")
    p.add_argument("--chunk-ms", type=float, default=32.0, help="samples per push, in ms (default 32)")
    p.add_argument("--prefix", default="graspfusion", help="stream name prefix (default %(default)s)")
    p.add_argument("--wait", type=float, default=0.0, metavar="S",
                   help="wait up to S seconds for a receiver before starting (default 0)")
    return p


def main(argv: Optional[List[str]] = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    import math

    for name, value, low in (("--speed", args.speed, 0.0), ("--chunk-ms", args.chunk_ms, 0.0),
                             ("--max-gap", args.max_gap, 0.0), ("--wait", args.wait, None)):
        if value is not None and (not math.isfinite(value) or (low is not None and value <= low) or value < 0):
            parser.error(f"{name} must be a finite number {'> 0' if low is not None else '>= 0'}, got {value}")
    try:
        session = read_session(args.session)
        if args.trials:
            session = session.subset(args.trials)
        from envs.live import publish_session

        frames = f", {args.prefix}_frames ({session.n_frames} frames)" if session.n_frames else ""
        print(f"publishing {args.prefix}_emg ({len(session.channels)} ch, {session.fs:g} Hz), {args.prefix}_gaze, "
              f"{args.prefix}_markers{frames}: {len(session.trials)} trials", file=sys.stderr)
        stats = publish_session(session, args.speed, args.chunk_ms / 1000.0, args.prefix, args.max_gap, args.wait)
    except (SessionError, ValueError, IndexError) as exc:
        print(f"stream_session: error: {exc}", file=sys.stderr)
        return 2
    except ImportError as exc:
        print(f"stream_session: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    print(f"published {stats.emg_samples} EMG samples, {stats.gaze_samples} gaze samples, {stats.frames} frames, "
          f"{stats.markers} markers in {stats.wall_s:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
