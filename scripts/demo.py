#!/usr/bin/env python3
"""graspfusion demo (`make demo`): the simulated protocol scene and the physical value of intent.

Until the closed-loop protocol lands, the demo does three things on a small default and writes a
report with figures:

1. Grasp check (sim.grasp_check, as scripts/check_grasps.py).  For each object the person
   reaches as they mean to grasp it (the object's own label, with realistic pose noise), while
   the prosthesis is preshaped to a commanded label at reach onset, closed at grasp onset and
   opened at release onset.  Every object gets its own label ("oracle") on the first --trials
   trials of each session, and every other label ("wrong") on the first --wrong-trials of them.
   Success = lifted, carried, placed within 3 cm of the destination cell centre, upright if it
   started upright, never dropped, judged after the hand has opened and withdrawn; a wrong
   label fails only for physical reasons (knocked on approach, not lifted, dropped, ...).
2. Preshape times: how long the hand needs from open to each of the 13 preshapes.
3. Contact sheet of egocentric views from the head-mounted world camera (99 x 53 deg): per
   object the six grid cells at rest and four frames of one oracle trial (reach onset, grasp
   onset with the hand occluding the object, carried, placed), as scripts/render_views.py.

Default objects: the first catalog object of each grasp label 1..13 (one per label).  The
default run (13 objects, both sessions, trials t1-t2, all 12 wrong labels on both) is 676
physical trials, about 75 s of CPU time: 1-2 minutes on a 2-core machine with --workers 2.

Writes into --out DIR (atomically; the folder is created):
  report.md             tables: per-label oracle success, wrong-label and cross-family success
                        per Feix family, preshape times; the figures embedded
  report.json           config, seed, package versions and machine, the grasp-check summary
                        (rates, 13x13 matrix, per family, per object, failure reasons),
                        preshape times, contact-sheet tiles, figure paths, wall times
  trials.json           every trial's outcome (object, session, trial, commanded label,
                        success, reason, lift, placement error, tilt, ...)
  grasp_matrix.png      heatmap of success rates, true label x commanded label
  success_by_label.png  bar chart: oracle and wrong-label success per true label, by family
  views.png             the contact sheet of egocentric views

Rendering is offscreen (MUJOCO_GL=egl by default: Mesa's software rasteriser without a GPU).
Reproducible: the same options and seed give the same trials and outcomes.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path
from typing import Dict, List

import _common  # noqa: F401  (sets up paths and the GL backend)
from intent.fileio import run_metadata, save_figure, write_json

FAMILY_COLORS = {"power": "#1f77b4", "intermediate": "#2ca02c", "precision": "#d62728"}


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", required=True, help="output folder (created if needed)")
    p.add_argument("--objects", nargs="*", default=None,
                   help="catalog object names (default: the first object of each grasp label, 13 objects)")
    p.add_argument("--seed", type=int, default=0, help="seed of the synthetic subject, trial noise and colours (default 0)")
    p.add_argument("--subject", type=int, default=0, help="synthetic subject index (default 0)")
    p.add_argument("--sessions", nargs="+", choices=["cw", "ccw"], default=["cw", "ccw"],
                   help="protocol sessions (default: both, clockwise and counter-clockwise)")
    p.add_argument("--trials", type=int, default=2,
                   help="run the first N trials (1..6) of each object per session with the oracle label (default 2)")
    p.add_argument("--wrong-trials", type=int, default=2,
                   help="of those, the first N also run with every other (wrong) label; 0: oracle only (default 2)")
    p.add_argument("--width", type=int, default=160,
                   help="contact-sheet tile width in px, height = width * 9/16 (default 160)")
    p.add_argument("--sheet-objects", type=int, default=None,
                   help="rows of the contact sheet: the first N objects (default: all of them)")
    p.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1),
                   help="parallel processes for the grasp check (default: min(2, CPUs))")
    p.add_argument("--catalog", default=None, help="object catalog JSON (default assets/mjcf/objects.json)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    args = p.parse_args(argv)
    if not 1 <= args.trials <= 6:
        p.error("--trials must be in 1..6")
    if not 0 <= args.wrong_trials <= args.trials:
        p.error("--wrong-trials must be in 0..--trials")
    if not 32 <= args.width <= 1280:
        p.error("--width must be in 32..1280")
    if args.workers < 1:
        p.error("--workers must be >= 1")
    if args.sheet_objects is not None and args.sheet_objects < 0:
        p.error("--sheet-objects must be >= 0")
    return args


def default_objects(catalog) -> list:
    """The first catalog object of each grasp label, in label order."""
    first: Dict[int, object] = {}
    for spec in catalog:
        first.setdefault(spec.label, spec)
    return [first[lab] for lab in sorted(first)]


# --- figures -------------------------------------------------------------------------------------

def bar_chart(summary: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from intent.taxonomy import GRASP_LABELS, family_of

    m = np.array([[np.nan if v is None else v for v in row] for row in summary["matrix"]])
    counts = np.array(summary["matrix_trials"], float)
    hits = np.nan_to_num(m) * counts
    n = len(GRASP_LABELS)
    diag = np.eye(n, dtype=bool)
    with np.errstate(invalid="ignore", divide="ignore"):
        oracle = np.where(counts[diag] > 0, hits[diag] / counts[diag], np.nan)
        off = counts * ~diag
        wrong = np.where(off.sum(1) > 0, (hits * ~diag).sum(1) / off.sum(1), np.nan)
    labels = summary["labels"]
    colors = [FAMILY_COLORS[family_of(lab)] for lab in GRASP_LABELS]
    x = np.arange(n)
    fig, ax = plt.subplots(figsize=(10, 4.2))
    ax.bar(x - 0.2, np.nan_to_num(oracle), 0.4, color=colors, label="oracle label")
    if np.isfinite(wrong).any():
        ax.bar(x + 0.2, np.nan_to_num(wrong), 0.4, color=colors, alpha=0.35, hatch="//", edgecolor="k",
               linewidth=0.4, label="wrong labels (mean)")
    for i in range(n):
        if np.isfinite(oracle[i]):
            ax.text(x[i] - 0.2, oracle[i] + 0.01, f"{oracle[i]:.2f}", ha="center", va="bottom", fontsize=6.5)
        if np.isfinite(wrong[i]):
            ax.text(x[i] + 0.2, wrong[i] + 0.01, f"{wrong[i]:.2f}", ha="center", va="bottom", fontsize=6.5)
    ax.axhline(0.95, color="0.4", lw=0.8, ls="--")
    ax.axhline(0.5, color="0.6", lw=0.8, ls=":")
    ax.set_xticks(x, labels, rotation=40, ha="right", fontsize=8)
    ax.set_ylim(0, 1.12)
    ax.set_ylabel("physical grasp success")
    ax.set_xlabel("true label (object)")
    from matplotlib.patches import Patch

    handles = [Patch(color=c, label=f) for f, c in FAMILY_COLORS.items()]
    handles += [Patch(facecolor="0.6", label="oracle label"),
                Patch(facecolor="0.6", alpha=0.35, hatch="//", edgecolor="k", label="wrong labels (mean)")]
    ax.legend(handles=handles, fontsize=7, ncol=5, loc="upper center", bbox_to_anchor=(0.5, -0.42), frameon=False)
    ax.set_title(f"grasp success per label: oracle {_pct(summary['oracle_success_rate'])}, wrong label "
                 f"{_pct(summary['wrong_label_success_rate'])}  (dashed: 95% oracle target, dotted: 50% "
                 "wrong-label bound)", fontsize=9)
    save_figure(fig, path)
    plt.close(fig)


# --- report ----------------------------------------------------------------------------------------

def _pct(v) -> str:
    return "–" if v is None else f"{100 * v:.0f}%"


def _span(n: int) -> str:
    return "t1" if n == 1 else f"t1-t{n}"


def per_label_rows(summary: dict) -> List[dict]:
    """One row per grasp label: its objects, oracle success, wrong-label success of its
    objects, and success when it is the wrong label commanded on other objects."""
    import numpy as np

    from intent.taxonomy import GRASP_LABELS, GRASP_NAMES, family_of

    m = np.array([[np.nan if v is None else v for v in row] for row in summary["matrix"]])
    counts = np.array(summary["matrix_trials"], float)
    hits = np.nan_to_num(m) * counts
    rows = []
    for i, lab in enumerate(GRASP_LABELS):
        name = GRASP_NAMES[lab]
        objs = [o for o in summary["objects"] if o["label"] == name]
        off_row = [j for j in range(len(GRASP_LABELS)) if j != i]
        wr_n, wr_h = counts[i, off_row].sum(), hits[i, off_row].sum()
        wc_n, wc_h = counts[off_row, i].sum(), hits[off_row, i].sum()
        failures: Dict[str, int] = {}
        for o in objs:
            for k, v in o["oracle_failures"].items():
                failures[k] = failures.get(k, 0) + v
        rows.append(dict(
            label=name, family=family_of(lab), objects=[o["name"] for o in objs],
            oracle_trials=int(counts[i, i]), oracle_successes=int(round(hits[i, i])),
            oracle_success_rate=float(hits[i, i] / counts[i, i]) if counts[i, i] else None,
            oracle_failures=failures,
            wrong_label_success_rate=float(wr_h / wr_n) if wr_n else None, wrong_label_trials=int(wr_n),
            as_wrong_command_success_rate=float(wc_h / wc_n) if wc_n else None, as_wrong_command_trials=int(wc_n),
        ))
    return rows


def markdown(report: dict) -> str:
    gc, cfg = report["grasp_check"], report["config"]
    lines = ["# graspfusion demo report", ""]
    lines.append(f"Seed {cfg['seed']}, subject {cfg['subject']}, sessions {', '.join(cfg['sessions'])}, "
                 f"trial(s) {_span(cfg['trials'])} of each object per session with the oracle label"
                 + (f", every wrong label on {_span(cfg['wrong_trials'])}" if cfg["wrong_trials"] else "")
                 + f"; {len(cfg['objects'])} objects; {report['n_trials']} physical trials "
                 f"in {report['wall_time_s']['grasp_check']:.0f} s (total run {report['wall_time_s']['total']:.0f} s).")
    lines.append("")
    lines.append(f"Command: `{report['run']['command']}`")
    lines.append("")
    lines.append("## Grasp success")
    lines.append("")
    lines.append("The arm always reaches as the person means to grasp (the object's own label, with pose "
                 "noise); only the prosthesis command varies. Success: lifted, carried, placed within 3 cm of "
                 "the destination cell centre, upright if it started upright, never dropped, judged after the "
                 "hand has opened and withdrawn.")
    lines.append("")
    wrong = gc["wrong_label_success_rate"]
    lines.append(f"- oracle label: **{_pct(gc['oracle_success_rate'])}** "
                 f"(target >= 95%, >= 90% in every family)")
    if wrong is not None:
        lines.append(f"- wrong label: **{_pct(wrong)}** (target <= 50%); from another Feix family: "
                     f"**{_pct(gc['cross_family_wrong_success_rate'])}** (target <= 25%); same family: "
                     f"{_pct(gc['within_family_wrong_success_rate'])}")
    lines.append("")
    lines.append("### Per Feix family")
    lines.append("")
    lines.append("| family | labels | oracle | wrong label | cross-family | within-family | oracle trials |")
    lines.append("|---|---|---|---|---|---|---|")
    for fam, rec in gc["by_family"].items():
        lines.append(f"| {fam} | {', '.join(rec['labels'])} | {_pct(rec['oracle_success_rate'])} | "
                     f"{_pct(rec['wrong_label_success_rate'])} | {_pct(rec['cross_family_success_rate'])} | "
                     f"{_pct(rec['within_family_success_rate'])} | {rec['oracle_trials']} |")
    lines.append("")
    lines.append("(\"palmar\" is read as Feix's palm grasp, a power grasp. Wrong-label columns are the "
                 "success of the family's objects under other commanded labels.)")
    lines.append("")
    lines.append("### Per label")
    lines.append("")
    lines.append("| label | family | object(s) | oracle | oracle failures | wrong label on its objects | "
                 "as wrong command elsewhere |")
    lines.append("|---|---|---|---|---|---|---|")
    for r in report["per_label"]:
        if not r["objects"] and not r["as_wrong_command_trials"]:
            continue
        fails = ", ".join(f"{k} {v}" for k, v in sorted(r["oracle_failures"].items())) or "–"
        oracle = (f"{_pct(r['oracle_success_rate'])} ({r['oracle_successes']}/{r['oracle_trials']})"
                  if r["oracle_trials"] else "–")
        lines.append(f"| {r['label']} | {r['family']} | {', '.join(r['objects']) or '–'} | {oracle} | {fails} | "
                     f"{_pct(r['wrong_label_success_rate'])} | {_pct(r['as_wrong_command_success_rate'])} |")
    lines.append("")
    reasons = gc["failure_reasons"]
    for key in ("oracle", "wrong"):
        fails = {k: v for k, v in reasons.get(key, {}).items() if k != "ok"}
        if fails:
            lines.append(f"Failure reasons, {key} label: " + ", ".join(f"{k} {v}" for k, v in
                                                                       sorted(fails.items(), key=lambda kv: -kv[1])))
            lines.append("")
    lines.append("![grasp success per label](success_by_label.png)")
    lines.append("")
    lines.append("![success matrix, true x commanded label](grasp_matrix.png)")
    lines.append("")
    lines.append("## Preshape times")
    lines.append("")
    lines.append("Time the hand needs from open (rest posture) to each preshape, in free air "
                 "(motors at their top speeds).")
    lines.append("")
    lines.append("| label | ms |")
    lines.append("|---|---|")
    for name, ms in report["preshape_time_ms"].items():
        lines.append(f"| {name} | {ms:.0f} |")
    lines.append("")
    lines.append("## Egocentric views")
    lines.append("")
    lines.append("Head-mounted world camera (99 x 53 deg). Per object: the six grid cells P0..P5 at rest, then "
                 "one oracle trial at reach onset, grasp onset (the hand occludes the object), 0.3 s into the "
                 "lift, and placed.")
    lines.append("")
    if report["figures"].get("contact_sheet"):
        lines.append("![contact sheet](views.png)")
    else:
        lines.append("(no contact sheet: --sheet-objects 0)")
    lines.append("")
    lines.append("## Reproduce")
    lines.append("")
    v = report["run"]["versions"]
    lines.append(f"`{report['run']['command']}` (python {report['run']['python']}, mujoco {v.get('mujoco')}, "
                 f"numpy {v.get('numpy')}); every option, seed and version is in report.json.")
    lines.append("")
    return "\n".join(lines)


def main(argv=None) -> int:
    args = parse_args(argv)
    t_start = time.time()
    from render_views import contact_sheet, write_png

    import check_grasps
    from sim import protocol
    from sim.catalog import Catalog
    from sim.grasp_check import CheckConfig, preshape_times, run_check, summarize
    from sim.scene import Scene

    catalog = Catalog(args.catalog)
    try:
        objects = catalog.select(args.objects) if args.objects else default_objects(catalog)
    except KeyError as e:
        raise SystemExit(f"demo: {e.args[0]}")
    out = Path(args.out)
    progress = not args.no_progress
    cfg = CheckConfig(seed=args.seed, subject=args.subject, sessions=tuple(args.sessions),
                      trials=tuple(range(args.trials)), wrong_labels=args.wrong_trials > 0,
                      wrong_trials=args.wrong_trials)
    n_wrong = len(objects) * len(cfg.sessions) * args.wrong_trials * 12
    n_trials = len(objects) * len(cfg.sessions) * args.trials + n_wrong
    print(f"demo: {len(objects)} objects, {n_trials} physical trials, {args.workers} worker(s)", file=sys.stderr)

    t0 = time.time()
    outcomes = run_check(objects, cfg, workers=args.workers, catalog_path=args.catalog, progress=progress)
    t_check = time.time() - t0
    summary = summarize(outcomes)
    t0 = time.time()
    times = preshape_times(Scene([objects[0]]))
    t_preshape = time.time() - t0

    sheet_objects = objects if args.sheet_objects is None else objects[: args.sheet_objects]
    t0 = time.time()
    figures = {}
    tiles = []
    tile_size = None
    if sheet_objects:
        sheet, tiles, tile_size = contact_sheet(sheet_objects, args.width, args.seed, args.subject,
                                                progress=progress)
        write_png(out / "views.png", sheet)
        figures["contact_sheet"] = "views.png"
    t_render = time.time() - t0

    check_grasps.heatmap(summary, out / "grasp_matrix.png")
    figures["grasp_matrix"] = "grasp_matrix.png"
    bar_chart(summary, out / "success_by_label.png")
    figures["success_by_label"] = "success_by_label.png"
    write_json(out / "trials.json", outcomes)

    report = {
        "config": {
            "seed": args.seed, "subject": args.subject, "sessions": list(cfg.sessions), "trials": args.trials,
            "wrong_trials": args.wrong_trials, "objects": [o.name for o in objects],
            "object_labels": {o.name: o.label_name for o in objects}, "catalog": catalog.path,
            "contact_sheet": {"objects": [o.name for o in sheet_objects], "tile_width": args.width,
                              "tile_size": list(tile_size) if tile_size else None},
            "workers": args.workers, "physics_dt": protocol.PHYSICS_DT,
        },
        "seed": args.seed,
        "n_trials": len(outcomes),
        "grasp_check": summary,
        "per_label": per_label_rows(summary),
        "preshape_time_ms": times,
        "figures": figures,
        "files": {"report_md": "report.md", "trials": "trials.json"},
        "contact_sheet_tiles": tiles,
    }
    report["wall_time_s"] = {"grasp_check": round(t_check, 1), "preshape_times": round(t_preshape, 1),
                             "render": round(t_render, 1), "total": round(time.time() - t_start, 1)}
    report["run"] = run_metadata(args)
    write_json(out / "report.json", report)
    from intent.fileio import atomic_write_bytes

    atomic_write_bytes(out / "report.md", markdown(report).encode())

    wrong = summary["wrong_label_success_rate"]
    print(f"oracle success {summary['oracle_success_rate']:.3f}"
          + (f", wrong label {wrong:.3f}, cross-family {summary['cross_family_wrong_success_rate']:.3f}"
             if wrong is not None else "")
          + f" over {len(outcomes)} trials ({t_check:.0f} s); contact sheet {t_render:.0f} s")
    print(f"wrote {out / 'report.md'}, report.json, trials.json and {len(figures)} figure(s) "
          f"in {time.time() - t_start:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
