#!/usr/bin/env python3
"""Cross-validate the paper's EMG pipeline on a data set of .npz recordings (any channels, any rate).

For every subject: GGS annotates each trial (rest/reach/grasp/return, on the raw EMG); trials are
grouped by repetition ('trial' id) into --folds folds; per fold an ExtraTrees gesture classifier
(rest, reach and grasp windows) and a motion-phase classifier (all phases) are trained on the
other folds and tested on every window of the fold's trials.  Reports gesture and motion-phase
accuracy per subject and fold (the paper's Table 1) and a confusion-matrix figure.

  scripts/evaluate_emg.py data/ --folds 3 --json out/emg_eval.json

Truth for testing (--truth): 'ggs' = the GGS annotation of the test trials (the paper's
protocol), 'recorded' = the files' own per-sample labels (rest = 0) and phases where a trial
has them (held-gesture data sets have none: their phase truth stays GGS, reported as
'phase_truth'), 'auto' = recorded where every trial of the subject has a phase array, else ggs.
See intent/emg/evaluation.py.

Data sets with a fixed train/test split (folders instead of folds):

  scripts/evaluate_emg.py data/ --split train test --truth recorded --json out/eval.json

trains on the trial recordings below folders named 'train' and tests on those below 'test'.
Each distinct warning (e.g. a band-pass edge clipped at a low sampling rate) prints once per run.

Synthetic mode generates the data set from the simulator's EMG generator (sim/emg.py) first,
one recording per trial of the protocol (envs/emg_recordings.py), then evaluates it like the paper:

  scripts/evaluate_emg.py --synthetic --subjects 5 --out out/emg_synthetic

writes OUT/report.json and PNGs: accuracy per phase (Table 3) on the protocol's 4/2 split,
probabilities and accuracy over time aligned at grasp onset from 700 ms before reach onset
(Fig. 8) with the first time the grasp label beats rest, the inter-subject table over
subjects x --folds folds by repetition (Table 1), a confusion matrix, an example trial, and the
GGS segmentation's boundary error against the simulator's phases.  Phases for the columns and
the alignment come from the recorded truth and, as in the paper (which had no other), from GGS.
The recordings go to OUT/dataset (--dataset-dir) and are reused when generated with the same
configuration.  See intent/emg/timecourse.py for the definitions.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import List, Optional

import numpy as np

from envs.progress import warnings_once
from intent.emg.figures import plot_confusion
from intent.fileio import write_json
from intent.emg.classifier import ForestParams
from intent.emg.dataset import EmgDataset, RecordingError
from intent.emg.evaluation import TRUTHS, EvalSettings, assemble_report, prepare_subject, run_fold, summarize_subject
from intent.emg.ggs import DEFAULT_LAMBDA, DEFAULT_LAYOUT, PHASE_LAYOUTS
from intent.taxonomy import N_CLASSES, PHASES


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("dataset", metavar="DATASET", nargs="?", default=None,
                   help="folder of .npz recordings (searched recursively); omit with --synthetic")
    p.add_argument("--folds", type=int, default=3, help="cross-validation folds over trial ids (default 3)")
    p.add_argument("--json", metavar="FILE", default=None,
                   help="write the report here (required for DATASET; default OUT/report.json with --synthetic)")
    p.add_argument("--png", metavar="FILE", default=None,
                   help="confusion-matrix figure (default: next to --json, *_confusion.png)")
    p.add_argument("--subjects", nargs="*", default=None,
                   help="only these subject ids (default: all); with --synthetic: how many subjects (default 5)")
    p.add_argument("--seed", type=int, default=0, help="seed of the fold split and the forests (default 0)")
    p.add_argument("--lam", type=float, default=DEFAULT_LAMBDA, help=f"GGS lambda (default {DEFAULT_LAMBDA})")
    p.add_argument("--layout", choices=sorted(PHASE_LAYOUTS), default=DEFAULT_LAYOUT,
                   help="mapping of GGS segments to phases (default %(default)s; see intent/emg/ggs.py)")
    p.add_argument("--truth", choices=TRUTHS, default="auto", help="test labels (default %(default)s)")
    p.add_argument("--split", nargs=2, metavar=("TRAIN", "TEST"), default=None,
                   help="fixed split: train on recordings below folders named TRAIN, test on those below "
                        "TEST (instead of --folds)")
    p.add_argument("--n-estimators", type=int, default=50, help="trees per forest (paper: 50)")
    p.add_argument("--max-depth", type=int, default=None, help="tree depth bound (paper: none)")
    p.add_argument("--min-samples-leaf", type=int, default=1, help="minimum leaf size (paper: 1)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    g = p.add_argument_group("synthetic data (sim/emg.py)")
    g.add_argument("--synthetic", action="store_true", help="generate the data set from the EMG generator")
    g.add_argument("--out", metavar="DIR", default="out/emg_synthetic", help="report and figures (default %(default)s)")
    g.add_argument("--dataset-dir", metavar="DIR", default=None, help="where the recordings go (default OUT/dataset)")
    g.add_argument("--preset", default="default", help="generator preset (default %(default)s; see sim.emg.PRESETS)")
    g.add_argument("--emg", metavar="FIELD=VALUE", nargs="*", default=[],
                   help="override generator fields, values as JSON (e.g. fatigue=0.5 mains_hz=50)")
    g.add_argument("--sim-seed", type=int, default=0, help="seed of subjects, trials, EMG and the 4/2 split (default 0)")
    g.add_argument("--objects", type=int, default=None,
                   help="use only this many objects, spread over the grasp labels (default: all)")
    g.add_argument("--stand-in", type=int, default=54,
                   help="while the catalog has fewer objects or labels, pad it to this many objects covering all 13 "
                        "labels with relabelled copies (envs.emg_recordings.stand_in_objects; 0: catalog as is)")
    g.add_argument("--sessions", nargs="+", default=["cw", "ccw"], help="protocol sessions (default: both)")
    g.add_argument("--regenerate", action="store_true", help="regenerate even if --dataset-dir matches")
    return p


def _pct(x) -> str:
    return f"{100 * x:5.1f}" if x is not None else "    -"


def synthetic(args) -> int:
    """--synthetic: run the study (envs.emg_study) and print its summary."""
    from envs.emg_study import run_synthetic
    from intent.emg.figures import PAPER_TABLE3_EMG
    from intent.taxonomy import PHASE_COLUMNS

    try:
        r = run_synthetic(args)
    except (RecordingError, ValueError) as exc:
        print(f"evaluate_emg: error: {exc}", file=sys.stderr)
        return 2
    ps = r["protocol_split"]
    acc, acc_ggs, pooled = ps["phase_accuracy"], ps["phase_accuracy_ggs_phases"], ps["time_course"]
    cols = list(PHASE_COLUMNS) + ["total"]
    print("\naccuracy per phase (%), protocol 4/2 split, all subjects' test windows")
    print(f"{'':34}" + " ".join(f"{c:>9}" for c in cols))
    rows = [("grasp label, true phases", acc["grasp_label"]), ("grasp label, GGS phases", acc_ggs["grasp_label"]),
            ("14-class gesture, true phases", acc["gesture"])]
    for name, row in rows:
        print(f"{name:34}" + " ".join(f"{_pct(row[c]):>9}" for c in cols))
    print(f"{'paper Table 3 (EMG)':34}" + " ".join(f"{PAPER_TABLE3_EMG[c]:9.1f}" for c in cols))
    fe, fr = pooled["first_exceed_ms"], pooled["first_exceed_after_reach_onset_ms"]
    print(f"\ngrasp-label probability first exceeds rest at {fe:.0f} ms from grasp onset "
          f"({fr:+.0f} ms from the mean reach onset at {pooled['mean_boundaries_ms']['reach']:.0f} ms)"
          if fe is not None else "\ngrasp-label probability never exceeds rest")
    print("\ninter-subject (folds by repetition; GGS truth as in the paper / true phases)")
    for s, rec in r["inter_subject"]["subjects"].items():
        fl = rec["folds"]
        print(f"  {s}: motion " + " ".join(f"{100 * f['phase_acc_ggs']:5.1f}" for f in fl)
              + f"  mean {100 * rec['mean']['phase_acc_ggs']:5.1f}   gesture "
              + " ".join(f"{100 * f['gesture_acc_ggs']:5.1f}" for f in fl)
              + f"  mean {100 * rec['mean']['gesture_acc_ggs']:5.1f}"
              + f"   (true phases: motion {100 * rec['mean']['phase_acc_recorded']:5.1f}, "
              f"gesture {100 * rec['mean']['gesture_acc_recorded']:5.1f})")
    g = r["ggs"]
    print(f"\nGGS median absolute boundary error vs true phases: {g['median_abs_ms']:.0f} ms over all boundaries ("
          + ", ".join(f"{k} {v:.0f}" for k, v in g["per_boundary_median_abs_ms"].items() if v is not None)
          + "); per subject " + ", ".join(f"{s} {v:.0f}" for s, v in g["per_subject_median_abs_ms"].items()
                                          if v is not None))
    t = r["timing_s"]
    print(f"generation {t['generation']:.0f} s, evaluation {t['evaluation']:.0f} s; wrote {r['report_path']} and "
          f"{len(r['figures'])} figures in {args.out}")
    return 0


def main(argv: Optional[List[str]] = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.synthetic:
        if args.dataset is not None:
            parser.error("give either DATASET or --synthetic, not both")
        return synthetic(args)
    if args.dataset is None or args.json is None:
        parser.error("DATASET and --json are required (or use --synthetic)")

    try:
        settings = EvalSettings(
            folds=args.folds, seed=args.seed, lam=args.lam, layout=args.layout, truth=args.truth,
            forest=ForestParams(n_estimators=args.n_estimators, max_depth=args.max_depth,
                                min_samples_leaf=args.min_samples_leaf),
            split_folders=tuple(args.split) if args.split else None,
        )
    except ValueError as exc:
        parser.error(str(exc))
    n_folds = 1 if args.split else args.folds
    try:
        with warnings_once():
            results, cm_g, cm_p = _evaluate(args, settings, n_folds)
    except (RecordingError, ValueError) as exc:
        print(f"evaluate_emg: error: {exc}", file=sys.stderr)
        return 2
    report = assemble_report(str(args.dataset), settings, results, cm_g, cm_p)
    json_path = Path(args.json)
    png = Path(args.png) if args.png else json_path.with_name(json_path.stem + "_confusion.png")
    report["confusion_png"] = str(png)
    plot_confusion(png, cm_g, cm_p)
    write_json(json_path, report)
    print(f"{'subject':>10} {'':>8} " + " ".join(f"fold {i + 1:>2}" for i in range(n_folds)) + "    mean")
    for subject, r in results.items():
        for key, name in (("phase_acc", "motion"), ("gesture_acc", "gesture")):
            cells = " ".join(f"{100 * f[key]:6.1f}%" for f in r["folds"])
            print(f"{subject:>10} {name:>8} {cells}  {100 * r['mean'][key]:6.1f}%   (truth: {r['truth']}"
                  + (f", phase truth: {r['phase_truth']}" if key == "phase_acc" and r["truth"] == "recorded" else "")
                  + ")")
    print(f"overall: gesture {100 * report['overall']['gesture_acc']:.1f}%, "
          f"motion phase {100 * report['overall']['phase_acc']:.1f}%; wrote {json_path} and {png}")
    return 0


def _evaluate(args, settings: EvalSettings, n_folds: int):
    """Every subject's folds: (results per subject, gesture confusion, phase confusion)."""
    from tqdm import tqdm

    ds = EmgDataset(args.dataset)
    subjects = args.subjects or ds.subjects()
    unknown = set(subjects) - set(ds.subjects())
    if unknown:
        raise RecordingError(f"{args.dataset}: no recordings of subject(s) {sorted(unknown)}")
    n_trials = sum(1 for i in ds.infos if i.kind == "trial" and i.subject in subjects)
    if n_trials == 0:
        raise RecordingError(f"{args.dataset}: no trial recordings")
    bar = tqdm(total=n_trials + len(subjects) * n_folds, disable=args.no_progress, unit="step", desc="GGS + folds")
    cm_g = np.zeros((N_CLASSES, N_CLASSES), dtype=np.int64)
    cm_p = np.zeros((len(PHASES), len(PHASES)), dtype=np.int64)
    results = {}
    for subject in subjects:
        bar.set_postfix_str(f"subject {subject}: GGS")
        data = prepare_subject(ds, subject, settings, progress=lambda: bar.update(1))
        folds = []
        for f in range(data.n_folds):
            bar.set_postfix_str(f"subject {subject}: fold {f + 1}/{data.n_folds}")
            res, g, p = run_fold(data, f, settings)
            folds.append(res)
            cm_g += g
            cm_p += p
            bar.update(1)
        results[subject] = summarize_subject(data, folds)
    bar.close()
    return results, cm_g, cm_p


if __name__ == "__main__":
    sys.exit(main())
