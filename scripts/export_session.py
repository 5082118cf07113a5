#!/usr/bin/env python3
"""Write a recorded session (synthetic or from a session file) as a session file, an XDF file
(LabRecorder's format) or a ROS 1 / ROS 2 bag.

  # a simulated subject's session, straight from the simulator
  scripts/export_session.py --synthetic --seed 0 --subject 0 --session cw --objects die soda_can \\
      --to bag2 --out out/sessions/s0_cw_bag

  # an existing session file in another format
  scripts/export_session.py --from out/sessions/s0_cw.npz --to xdf --out out/sessions/s0_cw.xdf

Formats (--to): npz (intent/sessions.py: the project's own session file), xdf
(intent/session_xdf.py; extra [live]), bag1 / bag2 (intent/session_rosbag.py; extra [ros]); the
topics, streams and message layouts are documented in those modules.  Every output is written
atomically; the session's seeds and generator config are in its metadata.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import List, Optional

import _common  # noqa: F401  (paths, headless GL)

from intent.sessions import SessionError, read_session, write_session

FORMATS = ("npz", "xdf", "bag1", "bag2")


def write_as(session, fmt: str, out: Path, buffer_samples: int = 50) -> Path:
    """Write ``session`` to ``out`` in format ``fmt`` (see ``FORMATS``)."""
    if fmt == "npz":
        return write_session(out, session)
    if fmt == "xdf":
        from intent.session_xdf import write_xdf

        return write_xdf(session, out)
    if fmt in ("bag1", "bag2"):
        from intent.session_rosbag import write_bag

        return write_bag(session, out, version=int(fmt[-1]), buffer_samples=buffer_samples)
    raise ValueError(f"unknown format {fmt!r}; one of {', '.join(FORMATS)}")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--synthetic", action="store_true", help="generate the session with the simulator")
    src.add_argument("--from", dest="source", metavar="SESSION.npz", help="an existing session file")
    p.add_argument("--to", choices=FORMATS, required=True, help="output format")
    p.add_argument("--out", required=True, help="output path (a file; a folder for bag2)")
    g = p.add_argument_group("synthetic sessions (envs/synthetic_sessions.py)")
    g.add_argument("--seed", type=int, default=0, help="protocol seed (default 0)")
    g.add_argument("--subject", type=int, default=0, help="subject index (default 0)")
    g.add_argument("--session", choices=("cw", "ccw"), default="cw", help="protocol session (default cw)")
    g.add_argument("--objects", nargs="*", default=None, help="catalog object names (default: all 54)")
    g.add_argument("--emg-preset", default="default", help="EMG generator preset (default %(default)s)")
    g.add_argument("--frames", action="store_true",
                   help="record the head camera too: the frames of the scripted grasp, PNG, every 64 ms "
                        "(about 15 ms of rendering per frame; for the live decoder and offline vision)")
    g.add_argument("--image-size", type=int, nargs=2, default=(480, 270), metavar=("W", "H"),
                   help="frame size with --frames (default 480 270, the protocol's)")
    p.add_argument("--buffer-samples", type=int, default=50,
                   help="EMG samples per bag message (a DAQ buffer; default 50 = 32 ms at 1562.5 Hz)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def main(argv: Optional[List[str]] = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.synthetic:
            from envs.progress import bar
            from envs.synthetic_sessions import synthesize_session
            from sim.catalog import Catalog

            n = len(args.objects) if args.objects else len(Catalog().objects)
            with bar(6 * n, "synthesizing trials", "trial", not args.no_progress) as b:
                session = synthesize_session(args.seed, args.subject, args.session, args.objects, args.emg_preset,
                                             progress=lambda: b.update(1), frames=args.frames,
                                             image_size=tuple(args.image_size))
        else:
            session = read_session(args.source)
        out = write_as(session, args.to, Path(args.out), args.buffer_samples)
    except (SessionError, ValueError, KeyError) as exc:
        print(f"export_session: error: {exc}", file=sys.stderr)
        return 2
    except ImportError as exc:
        extra = "ros" if args.to.startswith("bag") else "live"
        print(f"export_session: error: {exc}; install the [{extra}] extra (pip install -e '.[{extra}]')",
              file=sys.stderr)
        return 2
    dur = session.emg_t[-1] - session.emg_t[0] if len(session.emg_t) else 0.0
    print(f"wrote {out} ({args.to}): {len(session.trials)} trials, {len(session.emg)} EMG samples x "
          f"{len(session.channels)} channels over {dur:.1f} s, {len(session.gaze_t)} gaze samples, "
          f"{len(session.event_t)} events")
    return 0


if __name__ == "__main__":
    sys.exit(main())
