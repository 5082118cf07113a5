#!/usr/bin/env python3
r"""Import a folder of text EMG recordings (one CSV/TXT per recording) into graspfusion's format.

Each text file holds one recording: a row per sample, a column per channel, optionally a header
row with channel names.  Label and repetition come from the file name, through a regular
expression with named groups:

  label       grasp label: an id 0..13, a taxonomy name (e.g. tip_pinch), or a key of --label-map
  trial       repetition id (also accepted as 'rep' or 'repetition'); used for cross-validation
  subject     optional (default --subject)
  session     optional (default --session)

Example, for files like S3_G06_R2.csv (subject 3, grasp 6, repetition 2):

  scripts/import_emg.py raw/ data/ --fs 2000 \\
      --regex 'S(?P<subject>\\d+)_G(?P<label>\\d+)_R(?P<trial>\\d+)' --mvc-regex 'MVC'

Data sets that label every sample (a 'restimulus'-style column: 0 = rest, else the gesture
held) name that column with --label-column; it is not an EMG channel, --label-map maps its
values, and a file holding several held gestures becomes one trial per gesture (each with the
rest around it, cut at the midpoints of the rest between gestures), numbered per label as
repetitions.  For files like subject3_session1.csv with EMG in columns 1..12 and the label in 13:

  scripts/import_emg.py raw/ data/ --fs 2000 --regex 'subject(?P<subject>\d+)_session(?P<session>\d+)' \
      --usecols 1,2,3,4,5,6,7,8,9,10,11,12 --label-column 13 --label-map 1=tip_pinch 2=lateral

Output: OUT_DIR/<subject>/<file stem>[_NNN].npz (format: intent/emg/dataset.py) and, written
last, OUT_DIR/import_manifest.json (files, sources, SHA-256).  Files whose names match neither
regex are listed and skipped; an invalid file stops the import with a message naming the file
and the field, and nothing is written to OUT_DIR (the import converts into a staging folder
first).  Evaluate with scripts/evaluate_emg.py (--truth recorded uses the label column's rest).
"""

from __future__ import annotations

import argparse
import re
import sys
from typing import List, Optional

from intent.emg.dataset import ImportSpec, RecordingError, TEXT_PATTERNS, import_text_recordings


def _ints(text: str) -> tuple:
    try:
        return tuple(int(t) for t in text.split(",") if t.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated column indices, got {text!r}") from None


def _label_map(items: List[str]) -> dict:
    out = {}
    for item in items:
        if "=" not in item:
            raise argparse.ArgumentTypeError(f"--label-map expects SRC=DST, got {item!r}")
        src, dst = item.split("=", 1)
        out[src.strip()] = dst.strip()
    return out


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("src_dir", metavar="SRC_DIR", help="folder with the text recordings (searched recursively)")
    p.add_argument("out_dir", metavar="OUT_DIR", help="folder to write the .npz recordings to")
    p.add_argument("--fs", type=float, required=True, help="sampling rate of the recordings in Hz")
    p.add_argument("--regex", default=None,
                   help="regular expression searched in each file name; named groups label, trial "
                        "(or rep/repetition), subject, session (required unless --label-column; "
                        "with it, default: every file)")
    p.add_argument("--label-column", type=int, default=None, metavar="N",
                   help="0-based column holding a per-sample label (0 = rest); not an EMG channel")
    p.add_argument("--mvc-regex", default=None,
                   help="file names matching this are MVC calibration recordings (label 0)")
    p.add_argument("--glob", nargs="+", default=list(TEXT_PATTERNS), help="file patterns (default: *.csv *.txt)")
    p.add_argument("--channels", default=None,
                   help="comma-separated channel names (default: the header row, else ch0, ch1, ...)")
    p.add_argument("--usecols", type=_ints, default=None,
                   help="comma-separated 0-based columns holding EMG (default: all), e.g. to drop a time column")
    p.add_argument("--delimiter", default=None, help="column separator (default: sniffed: , ; tab or spaces)")
    p.add_argument("--subject", default="0", help="subject id when the regex has no 'subject' group")
    p.add_argument("--session", default="0", help="session id when the regex has no 'session' group")
    p.add_argument("--label-map", nargs="*", default=[], metavar="SRC=DST",
                   help="map labels of the source data set to graspfusion labels, e.g. 17=tip_pinch 3=1")
    return p


def main(argv: Optional[List[str]] = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.regex is None and args.label_column is None:
        parser.error("--regex is required (unless --label-column gives the labels)")
    for name in ("regex", "mvc_regex"):
        try:
            re.compile(getattr(args, name) or "")
        except re.error as exc:
            parser.error(f"--{name.replace('_', '-')} {getattr(args, name)!r} is not a regular expression: {exc}")
    try:
        label_map = _label_map(args.label_map)
    except argparse.ArgumentTypeError as exc:
        parser.error(str(exc))
    spec = ImportSpec(
        fs=args.fs, regex=args.regex if args.regex is not None else "", mvc_regex=args.mvc_regex,
        label_column=args.label_column,
        channels=tuple(c.strip() for c in args.channels.split(",")) if args.channels else None,
        usecols=args.usecols, delimiter=args.delimiter, subject=args.subject, session=args.session,
        label_map=label_map, patterns=tuple(args.glob),
    )
    try:
        written, skipped = import_text_recordings(args.src_dir, args.out_dir, spec)
    except RecordingError as exc:
        print(f"import_emg: error: {exc}", file=sys.stderr)
        return 2
    for path in skipped:
        print(f"skipped (name matches no regex): {path}", file=sys.stderr)
    print(f"wrote {len(written)} recording(s) to {args.out_dir}; skipped {len(skipped)}")
    return 0 if written else 1


if __name__ == "__main__":
    sys.exit(main())
