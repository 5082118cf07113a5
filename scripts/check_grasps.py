#!/usr/bin/env python3
"""Physical grasp check: the value of intent.

Runs protocol trials with the prosthesis preshaped to a commanded label and closed at grasp
onset (a perfect decoder of that label), while the arm always follows the object's true grasp.
Every object gets its own label on every trial and, unless --oracle-only, every other label on
the first --wrong-trials trials of each session.  Writes a JSON report and a heatmap of the
13 x 13 success matrix (true label x commanded label).

Success: the object is lifted, carried, placed within 3 cm of the destination cell centre,
upright if it started upright, never dropped, judged after the hand has opened and withdrawn.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import _common  # noqa: F401  (sets up paths and the GL backend)
from intent.fileio import run_metadata, save_figure, write_json


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--json", required=True, help="output JSON report (a heatmap PNG is written beside it)")
    p.add_argument("--objects", nargs="*", default=None, help="object names (default: the whole catalog)")
    p.add_argument("--session", choices=["cw", "ccw", "both"], default="both", help="protocol session(s) to run")
    p.add_argument("--trials", type=int, nargs="*", default=None, help="trial indices 0..5 (default: all six)")
    p.add_argument("--seed", type=int, default=0, help="seed of the synthetic subject and all trial noise")
    p.add_argument("--subject", type=int, default=0, help="synthetic subject index")
    p.add_argument("--oracle-only", action="store_true", help="only command each object's own label")
    p.add_argument("--wrong-trials", type=int, default=2, help="trials per session run with each wrong label")
    p.add_argument("--workers", type=int, default=1, help="parallel processes (one object each)")
    p.add_argument("--catalog", default=None, help="object catalog JSON (default assets/mjcf/objects.json)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p.parse_args(argv)


def heatmap(summary, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    m = np.array([[np.nan if v is None else v for v in row] for row in summary["matrix"]])
    labels = summary["labels"]
    fig, ax = plt.subplots(figsize=(8.5, 7.5))
    im = ax.imshow(m, vmin=0, vmax=1, cmap="viridis")
    ax.set_xticks(range(len(labels)), labels, rotation=60, ha="right", fontsize=8)
    ax.set_yticks(range(len(labels)), labels, fontsize=8)
    ax.set_xlabel("commanded label (prosthesis preshape)")
    ax.set_ylabel("true label (object, arm approach)")
    for i in range(m.shape[0]):
        for j in range(m.shape[1]):
            if not np.isnan(m[i, j]):
                ax.text(j, i, f"{m[i, j]:.2f}"[1:] if m[i, j] < 1 else "1", ha="center", va="center",
                        fontsize=6, color="w" if m[i, j] < 0.6 else "k")
    oracle = summary["oracle_success_rate"]
    wrong = summary["wrong_label_success_rate"]
    ax.set_title(f"grasp success: oracle {oracle:.1%}" + (f", wrong label {wrong:.1%}" if wrong is not None else ""))
    fig.colorbar(im, ax=ax, fraction=0.04, label="success rate")
    save_figure(fig, path)
    plt.close(fig)


def main(argv=None) -> int:
    args = parse_args(argv)
    from sim import protocol
    from sim.catalog import Catalog
    from sim.grasp_check import CheckConfig, preshape_times, run_check, summarize
    from sim.scene import Scene

    catalog = Catalog(args.catalog)
    try:
        objects = catalog.select(args.objects)
    except KeyError as e:
        raise SystemExit(f"check_grasps: {e.args[0]}")
    trials = tuple(args.trials) if args.trials else tuple(range(protocol.TRIALS_PER_OBJECT))
    for t in trials:
        if not 0 <= t < protocol.TRIALS_PER_OBJECT:
            raise SystemExit(f"check_grasps: --trials: trial {t} out of range 0..{protocol.TRIALS_PER_OBJECT - 1}")
    sessions = protocol.SESSIONS if args.session == "both" else (args.session,)
    cfg = CheckConfig(seed=args.seed, subject=args.subject, sessions=sessions, trials=trials,
                      wrong_labels=not args.oracle_only, wrong_trials=args.wrong_trials)
    t0 = time.time()
    outcomes = run_check(objects, cfg, workers=args.workers, catalog_path=args.catalog, progress=not args.no_progress)
    summary = summarize(outcomes)
    summary["preshape_time_ms"] = preshape_times(Scene([objects[0]]))
    summary["trials"] = outcomes
    summary["config"] = {"seed": cfg.seed, "subject": cfg.subject, "sessions": list(cfg.sessions),
                         "trials": list(cfg.trials), "wrong_labels": cfg.wrong_labels,
                         "wrong_trials": cfg.wrong_trials, "catalog": catalog.path}
    summary["run"] = run_metadata(args, wall_time_s=round(time.time() - t0, 1))
    out = Path(args.json)
    write_json(out, summary)
    heatmap(summary, out.with_suffix(".png"))
    wrong = summary["wrong_label_success_rate"]
    print(f"oracle success {summary['oracle_success_rate']:.3f} over {sum(o['oracle_trials'] for o in summary['objects'])} trials"
          + (f"; wrong label {wrong:.3f}, cross-family {summary['cross_family_wrong_success_rate']:.3f}" if wrong is not None else ""))
    for fam, rec in summary["by_family"].items():
        if rec["oracle_trials"]:
            print(f"  {fam:12s} oracle {rec['oracle_success_rate']:.3f}  wrong {rec['wrong_label_success_rate']}  cross {rec['cross_family_success_rate']}")
    bad = [o for o in summary["objects"] if o["oracle_success"] < 1.0]
    for o in bad:
        print(f"  {o['name']:20s} ({o['label']}) oracle {o['oracle_success']:.2f} failures {o['oracle_failures']}")
    print(f"wrote {out} and {out.with_suffix('.png')}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
