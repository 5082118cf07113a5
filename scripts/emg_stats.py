#!/usr/bin/env python3
"""Statistics of EMG recordings that tell physiological signals from shaped noise: median
frequency, excess kurtosis, amplitude vs activation / level, inter-channel correlation vs
electrode distance, per recording and phase (intent/emg/stats.py defines each and cites the
literature ranges; README "Synthetic EMG physiology" has measured values).

  scripts/emg_stats.py out/emg_eval/dataset real=data/imported --json out/emg_stats.json --figure out/emg_stats.png
  scripts/emg_stats.py --sweep noise motor_units --json out/emg_sweep.json --figure out/emg_sweep.png

RECORDINGS are files or folders of .npz recordings (intent.emg.dataset: synthetic data sets from
scripts/evaluate_emg.py --synthetic or envs.emg_recordings, imported ones from
scripts/import_emg.py); NAME=PATH names a set.  A folder's MVC recordings (kind "mvc") give each
subject's MVC RMS, so levels (fractions of MVC) and kurtosis against level are reported where
they exist.  --sweep adds, per generator model, constant co-contractions at 2-100 % MVC with a
known activation and a fatigue sweep at 30 % MVC (envs/emg_physiology.py).  The figure has a column per set, side by side.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path
from typing import List, Optional

from envs.emg_physiology import SETTLE_S
from envs.emg_stats_report import load_set, plot_sets, read_positions, recording_set_stats, sweep_set_stats
from intent.emg.classifier import package_versions
from intent.emg.dataset import RecordingError
from intent.fileio import json_safe, write_json
from sim.emg import MODELS


MIN_SWEEP_SECONDS = SETTLE_S + 0.2  # envs.emg_physiology.level_sweep's own bound


def _num(v: Optional[float]) -> float:
    return float("nan") if v is None else float(v)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("recordings", metavar="RECORDINGS", nargs="*", help="files or folders of recordings (NAME=PATH)")
    p.add_argument("--json", metavar="FILE", required=True, help="write the report here")
    p.add_argument("--figure", metavar="PNG", default=None, help="figure with one column per set")
    p.add_argument("--limit", type=int, default=200,
                   help="at most this many trial recordings per set, first by path (default 200; 0: all)")
    p.add_argument("--positions", metavar="JSON", default=None,
                   help="electrode positions {'channels': {name: [segment, u_cm, v_cm]}, 'circumference_cm': "
                        "{segment: cm}} (default: the simulator's montage for its channel names)")
    p.add_argument("--sweep", nargs="+", choices=MODELS, default=[],
                   help="add a synthetic level sweep of these generator models")
    p.add_argument("--sweep-subjects", type=int, default=3, help="subjects per sweep (default 3)")
    p.add_argument("--sweep-seconds", type=float, default=2.0, help="seconds per level (default 2)")
    p.add_argument("--seed", type=int, default=0, help="seed of the sweeps (default 0)")
    p.add_argument("--notch", choices=("off", "auto", "50", "60"), default="off",
                   help="remove mains interference (the line and its harmonics in the band) before every "
                        "statistic: 50 or 60 Hz, or auto (found per recording; sweeps: the generator's own); "
                        "use it for real recordings, whose mains often outweighs weak contractions "
                        "(default off)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def main(argv: Optional[List[str]] = None) -> int:
    from tqdm import tqdm

    parser = build_parser()
    args = parser.parse_args(argv)
    if not args.recordings and not args.sweep:
        parser.error("give RECORDINGS and/or --sweep")
    if args.limit < 0 or args.sweep_subjects < 1:
        parser.error("--limit must be >= 0 and --sweep-subjects >= 1")
    if not (math.isfinite(args.sweep_seconds) and args.sweep_seconds > MIN_SWEEP_SECONDS):
        parser.error(f"--sweep-seconds must be a number above {MIN_SWEEP_SECONDS:g} (the first "
                     f"{SETTLE_S:g} s of each level settle), got {args.sweep_seconds}")
    for opt, path in (("--json", args.json), ("--figure", args.figure)):
        if path is not None and Path(path).is_dir():
            parser.error(f"{opt} {path}: is a folder; give a file name")
    t0 = time.perf_counter()
    mains = None if args.notch == "off" else ("auto" if args.notch == "auto" else float(args.notch))
    sets = {}
    try:
        positions = read_positions(args.positions) if args.positions else None
        for item in args.recordings:
            name, _, path = item.rpartition("=") if "=" in item else (item, "", item)
            recs = load_set(path, args.limit or None)
            bar = tqdm(total=sum(r.kind == "trial" for r in recs), disable=args.no_progress, desc=name, unit="rec")
            sets[name] = dict(recording_set_stats(recs, positions, progress=lambda: bar.update(1), mains=mains),
                              path=str(path))
            bar.close()
        for model in args.sweep:
            print(f"sweep: {model} ...", flush=True)
            sets[f"sweep: {model}"] = sweep_set_stats(model, args.seed, args.sweep_subjects, args.sweep_seconds,
                                                      mains=mains)
    except (RecordingError, ValueError) as exc:
        print(f"emg_stats: error: {exc}", file=sys.stderr)
        return 2
    report = {"sets": sets, "seconds": time.perf_counter() - t0, "versions": package_versions(),
              "argv": list(argv if argv is not None else sys.argv[1:])}
    if args.figure:
        report["figure"] = str(plot_sets(sets, args.figure))
    write_json(args.json, json_safe(report))
    for name, s in sets.items():
        if s["kind"] == "sweep":
            f = s["forearm"]
            print(f"{name} (forearm channels, {len(s['subjects'])} subjects)")
            print("  level %MVC " + " ".join(f"{100 * v:6.0f}" for v in f["levels"]))
            print("  kurtosis   " + " ".join(f"{v:6.2f}" for v in f["kurtosis_median"]))
            print("  MDF Hz     " + " ".join(f"{v:6.0f}" for v in f["median_frequency_hz_median"]))
            print("  RMS uV     " + " ".join(f"{v:6.1f}" for v in f["rms_uv_median"])
                  + f"   (log-log slope {f['amplitude_vs_activation']['loglog_slope']:.2f})")
            fz = s["fatigue_forearm"]
            print(f"  fatigue at {100 * fz['level']:.0f}% MVC: " + ", ".join(
                f"{f:g}: MDF {m:.0f} Hz (x{r:.3f}, predicted x{p:.3f})" for f, m, r, p in
                zip(fz["fatigue_levels"], fz["median_frequency_hz_median"], fz["ratio_median"],
                    fz["predicted_ratio_median"])))
            print("  |r| by distance: " + ", ".join(
                f"{r['distance_cm'][0]:g}-{r['distance_cm'][1]:g} cm {r['median']:.3f}"
                for r in f["correlation_vs_distance"] if r["median"] is not None))
        else:
            sm = s["summary"]
            notched = "" if not sm.get("mains_notched") else ", mains notched: " + ", ".join(
                f"{k} Hz x{v}" if k != "none" else f"none found x{v}" for k, v in sm["mains_notched"].items())
            print(f"{name}: {sm['n_trials']} trials, {sm['n_mvc']} MVC recordings{notched}")
            for ph, v in sm["phases"].items():
                print(f"  {ph:7} MDF {_num(v['median_frequency_hz']):6.1f} Hz, kurtosis "
                      f"{_num(v['excess_kurtosis']):5.2f} (250 ms windows {_num(v.get('window_kurtosis')):5.2f}), "
                      f"median |r| {_num(v['median_abs_correlation']):.3f}")
    print(f"wrote {args.json}" + (f" and {args.figure}" if args.figure else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
