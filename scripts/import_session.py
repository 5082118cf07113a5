#!/usr/bin/env python3
"""Import a recorded session (an XDF file from LabRecorder, a ROS 1 or ROS 2 bag) into the
project's session file, and optionally into per-trial EMG recordings for the EMG tools.

  scripts/import_session.py lab/sub3.xdf --out data/sub3.npz --mapping lab/mapping.json
  scripts/import_session.py rig/run1.bag --out data/run1.npz --recordings data/run1_trials/
  scripts/evaluate_emg.py data/run1_trials/ --json out/run1_eval.json

--format auto picks by name: a folder with metadata.yaml is a ROS 2 bag, *.bag a ROS 1 bag,
*.xdf / *.xdfz an XDF file, *.npz a session file.  --mapping is a JSON file naming the streams /
topics and channels of the source (XDF: see intent/session_xdf.py; bags: a {role: topic} object,
see intent/session_rosbag.py).  Streams are aligned on one clock by their own time stamps.  A
malformed source stops with a message naming the file and the stream or field; nothing is
written then (every output is written atomically).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import List, Optional

import _common  # noqa: F401  (paths, headless GL)

from intent.emg.dataset import RecordingError, write_recording
from intent.fileio import write_json
from intent.sessions import SessionError, read_session, trial_recordings, write_session

FORMATS = ("auto", "npz", "xdf", "bag1", "bag2")


def detect_format(path: Path) -> str:
    if path.is_dir():
        if (path / "metadata.yaml").is_file():
            return "bag2"
        raise SessionError(f"{path}: a folder without metadata.yaml is not a ROS 2 bag")
    suffix = path.suffix.lower()
    formats = {".bag": "bag1", ".xdf": "xdf", ".xdfz": "xdf", ".npz": "npz"}
    if suffix not in formats:
        raise SessionError(f"{path}: cannot tell the format from the name; give --format")
    return formats[suffix]


def read_as(path: Path, fmt: str, mapping: Optional[dict] = None):
    """The session in ``path`` (format ``fmt``; ``auto`` detects it)."""
    fmt = detect_format(path) if fmt == "auto" else fmt
    if fmt == "npz":
        return read_session(path)
    if fmt == "xdf":
        from intent.session_xdf import read_xdf

        return read_xdf(path, mapping)
    if fmt in ("bag1", "bag2"):
        from intent.session_rosbag import read_bag

        return read_bag(path, mapping)
    raise ValueError(f"unknown format {fmt!r}; one of {', '.join(FORMATS)}")


def write_trial_recordings(session, folder: Path) -> List[Path]:
    """One ``intent.emg.dataset`` recording per trial and MVC recording, plus a manifest."""
    recs = trial_recordings(session)
    paths, entries = [], []
    n_trials = len(session.trials)
    for i, rec in enumerate(recs):
        if i < n_trials:
            tr = session.trials[i]
            rel = Path(rec.subject) / rec.session / f"{tr.index:04d}_{tr.object or 'trial'}_t{tr.repetition}.npz"
            entries.append({"file": str(rel), "trial": tr.index, "object": tr.object, "label": tr.label,
                            "repetition": tr.repetition, "split": tr.split, "t_start": tr.t_start})
        else:
            rel = Path(rec.subject) / "mvc" / f"mvc_{i - n_trials:02d}.npz"
            entries.append({"file": str(rel), "mvc": session.mvc[i - n_trials].muscle})
        paths.append(write_recording(folder / rel, rec))
    write_json(folder / "manifest.json", {"format": "graspfusion recordings cut from a session", "format_version": 1,
                                          "session_source": session.source, "files": entries}, checksum=True)
    return paths


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("source", metavar="SOURCE", help="XDF file, ROS 1 bag, ROS 2 bag folder or session file")
    p.add_argument("--format", choices=FORMATS, default="auto", help="source format (default: from the name)")
    p.add_argument("--mapping", metavar="FILE.json", default=None,
                   help="streams / topics / channels of the source (see the module docs)")
    p.add_argument("--out", metavar="SESSION.npz", default=None, help="write the session file here")
    p.add_argument("--recordings", metavar="DIR", default=None,
                   help="also write one EMG recording per trial (and MVC recording) into DIR")
    return p


def main(argv: Optional[List[str]] = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.out is None and args.recordings is None:
        parser.error("give --out and/or --recordings")
    try:
        mapping = None
        if args.mapping:
            try:
                mapping = json.loads(Path(args.mapping).read_text())
            except (OSError, ValueError) as exc:
                raise SessionError(f"{args.mapping}: not a readable JSON mapping file ({exc})") from None
            if not isinstance(mapping, dict):
                raise SessionError(f"{args.mapping}: a mapping file holds one JSON object")
        session = read_as(Path(args.source), args.format, mapping)
        if args.out:
            write_session(args.out, session)
        n_rec = len(write_trial_recordings(session, Path(args.recordings))) if args.recordings else 0
    except (SessionError, RecordingError, ValueError) as exc:
        print(f"import_session: error: {exc}", file=sys.stderr)
        return 2
    except ImportError as exc:
        print(f"import_session: error: {exc}; install the [ros] or [live] extra", file=sys.stderr)
        return 2
    print(f"imported {args.source}: {len(session.trials)} trials, {len(session.emg)} EMG samples x "
          f"{len(session.channels)} channels, {len(session.gaze_t)} gaze samples, {len(session.event_t)} events"
          + (f"; wrote {args.out}" if args.out else "") + (f"; {n_rec} recordings in {args.recordings}" if n_rec else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
