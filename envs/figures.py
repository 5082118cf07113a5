"""Figures of the protocol report (PNG, written atomically): accuracy over time (paper Fig. 11),
accuracy per phase beside the paper's Table 3, success per label for the three policies, the
actuation-margin and close-timing histograms, and calibration diagrams."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Dict

import numpy as np

from intent.fileio import save_figure
from intent.taxonomy import GRASP_LABELS, GRASP_NAMES

COLORS = {"emg_grasp_label": "#1f77b4", "vision": "#2ca02c", "fusion": "#d62728", "fusion_smoothed": "#9467bd",
          "missing_aware": "#8c564b", "reliability": "#e377c2", "bayes_filter": "#ff7f0e",
          "vision_thresholded": "#98df8a", "emg": "#aec7e8"}
LABELS = {"emg_grasp_label": "EMG", "vision": "vision", "fusion": "fusion (paper)", "fusion_smoothed": "fusion, smoothed",
          "missing_aware": "missing-aware", "reliability": "reliability-weighted", "bayes_filter": "Bayes filter",
          "vision_thresholded": "vision (thresholded selection)", "emg": "EMG (14 classes)"}


def pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def finish(fig, path: Path) -> Path:
    """Lay out, write atomically as PNG and close a figure; return its path."""
    fig.tight_layout()
    save_figure(fig, path)
    pyplot().close(fig)
    return path


def accuracy_over_time(report: Dict[str, Any], path: Path) -> Path:
    plt = pyplot()
    c = report["accuracy_over_time"]
    fig, ax = plt.subplots(2, 1, figsize=(9, 6.5), sharex=True, gridspec_kw={"height_ratios": [2.2, 1]})
    t = np.asarray(c.get("t_ms", []))
    for m in ("emg_grasp_label", "vision", "fusion", "fusion_smoothed", "bayes_filter"):
        if m in c:
            ax[0].plot(t, 100 * np.asarray(c[m]), color=COLORS[m], label=LABELS[m], lw=2 if m.startswith("fusion") else 1.4)
    ax[0].axvline(0, color="k", lw=0.8, ls="--")
    ax[0].set_ylabel("accuracy (%)")
    ax[0].set_ylim(0, 102)
    ax[0].legend(fontsize=8, loc="lower left")
    ax[0].grid(alpha=0.3)
    ax[0].set_title("closed-loop test trials aligned at the true grasp onset (paper Fig. 11)")
    if "emg_p_label" in c:
        ax[1].plot(t, c["emg_p_label"], color=COLORS["emg_grasp_label"], label="EMG P(trial's label)")
        ax[1].plot(t, c["emg_p_rest"], color="gray", label="EMG P(rest)")
    fc = report.get("first_crossing_ms")
    if fc is not None:
        ax[1].axvline(fc, color=COLORS["emg_grasp_label"], ls=":", lw=1, label=f"first crossing {fc:.0f} ms")
    ax[1].axvline(0, color="k", lw=0.8, ls="--")
    ax[1].set_xlabel("time from grasp onset (ms)")
    ax[1].set_ylabel("probability")
    ax[1].legend(fontsize=8)
    ax[1].grid(alpha=0.3)
    return finish(fig, path)


def phase_bars(report: Dict[str, Any], path: Path) -> Path:
    plt = pyplot()
    from envs.report import COLUMNS

    acc = report["accuracy_per_phase"]
    paper = report["paper"]["accuracy_per_phase"]
    mods = [m for m in ("emg_grasp_label", "vision", "fusion", "fusion_smoothed", "missing_aware", "reliability",
                        "bayes_filter") if m in acc]
    fig, ax = plt.subplots(figsize=(11, 4))
    x = np.arange(len(COLUMNS))
    w = 0.8 / (len(mods) + 3)
    for i, m in enumerate(mods):
        v = [100 * (acc[m][c] or 0) for c in COLUMNS]
        ax.bar(x + i * w, v, w, color=COLORS[m], label=LABELS[m])
    for j, (m, col) in enumerate((("emg", "#1f77b4"), ("vision", "#2ca02c"), ("fusion", "#d62728"))):
        v = [paper[m][c] for c in COLUMNS]
        ax.bar(x + (len(mods) + j) * w, v, w, color=col, alpha=0.35, hatch="//", edgecolor="k", lw=0.3,
               label=f"paper: {m}")
    ax.set_xticks(x + 0.4 - w / 2, COLUMNS)
    ax.set_ylabel("accuracy (%)")
    ax.set_ylim(0, 105)
    ax.legend(fontsize=7, ncol=5, loc="upper center", bbox_to_anchor=(0.5, -0.1))
    ax.grid(axis="y", alpha=0.3)
    ax.set_title("accuracy per phase, closed-loop test trials, beside the paper's Table 3 (hatched)")
    return finish(fig, path)


def success_by_label(report: Dict[str, Any], path: Path) -> Path:
    plt = pyplot()
    bp = {v: s for v, s in report["closed_loop"]["by_policy"].items() if v != "decoder" and s}
    fig, ax = plt.subplots(figsize=(11, 4))
    x = np.arange(len(GRASP_LABELS))
    w = 0.8 / max(len(bp), 1)
    for i, (v, s) in enumerate(bp.items()):
        vals = [100 * s["by_label"].get(GRASP_NAMES[lab], {}).get("success_rate", np.nan) for lab in GRASP_LABELS]
        ax.bar(x + i * w, vals, w, label=f"{v} ({100 * s['success_rate']:.0f}%)")
    ax.set_xticks(x + 0.4 - w / 2, [GRASP_NAMES[lab] for lab in GRASP_LABELS], rotation=35, ha="right", fontsize=8)
    ax.set_ylabel("grasp success (%)")
    ax.set_ylim(0, 105)
    ax.legend(fontsize=8)
    ax.grid(axis="y", alpha=0.3)
    ax.set_title("physical grasp success per label: decoder policy vs oracle label vs ground-truth timing")
    return finish(fig, path)


def margin_histogram(report: Dict[str, Any], results_margins: Dict[str, Any], path: Path) -> Path:
    plt = pyplot()
    fig, ax = plt.subplots(1, 2, figsize=(11, 3.6))
    for v, vals in results_margins["margin"].items():
        if len(vals):
            ax[0].hist(vals, bins=np.arange(-800, 1001, 50), alpha=0.5, label=v)
    ax[0].axvline(0, color="k", lw=0.8)
    ax[0].set_xlabel("actuation margin (ms): grasp onset - (final preshape + preshape time)")
    ax[0].set_ylabel("trials")
    ax[0].legend(fontsize=8)
    for v, vals in results_margins["close"].items():
        if len(vals):
            ax[1].hist(vals, bins=np.arange(-400, 601, 25), alpha=0.5, label=v)
    ax[1].axvline(0, color="k", lw=0.8)
    ax[1].axvspan(-50, 100, color="g", alpha=0.08, label=">= 90% success (tolerance study)")
    ax[1].set_xlabel("close acts at (ms from grasp onset)")
    ax[1].legend(fontsize=8)
    return finish(fig, path)


def calibration_diagram(report: Dict[str, Any], path: Path) -> Path:
    plt = pyplot()
    cal = report["calibration"]
    fig, ax = plt.subplots(figsize=(5, 5))
    ax.plot([0, 1], [0, 1], "k--", lw=0.8)
    for m in ("emg_grasp_label", "vision", "fusion", "fusion_smoothed", "reliability", "bayes_filter"):
        if m not in cal:
            continue
        d = cal[m]["diagram"]
        cnt = np.asarray(d["count"])
        keep = cnt > 0
        ax.plot(np.asarray(d["confidence"])[keep], np.asarray(d["accuracy"])[keep], "o-", ms=3, color=COLORS[m],
                label=f"{LABELS[m]} (ECE {cal[m]['ece']:.3f})")
    ax.set_xlabel("confidence (top probability)")
    ax.set_ylabel("accuracy")
    ax.legend(fontsize=7)
    ax.grid(alpha=0.3)
    ax.set_title("calibration, 15 bins")
    return finish(fig, path)


def report_figures(report: Dict[str, Any], out: Path, margins: Dict[str, Any] = None) -> Dict[str, str]:
    """Every report figure into ``out``; ``margins`` ({"margin"|"close": {policy: [ms, ...]}})
    adds the margin and close-timing histograms."""
    out = Path(out)
    figs = {"accuracy_over_time": accuracy_over_time(report, out / "accuracy_over_time.png"),
            "accuracy_per_phase": phase_bars(report, out / "accuracy_per_phase.png"),
            "success_by_label": success_by_label(report, out / "success_by_label.png"),
            "calibration": calibration_diagram(report, out / "calibration.png")}
    if margins:
        figs["margins"] = margin_histogram(report, margins, out / "margins.png")
    return {k: Path(v).name for k, v in figs.items()}


# --- robustness sweeps (envs/sweep.py) ---------------------------------------------------------------

SWEEP_SINGLE = ("emg_grasp_label", "vision")
SWEEP_FUSED = ("fusion", "fusion_smoothed", "missing_aware", "reliability", "bayes_filter")


def _curve(ax, x, ys, scale: float = 100.0, **kw):
    """``ys`` (None where undefined) against ``x``, times ``scale`` (fractions as percent)."""
    y = np.array([np.nan if v is None else scale * v for v in ys], float)
    ax.plot(x, y, marker="o", **kw)


def sweep_headline(sweep: Dict[str, Any], path: Path) -> Path:
    """Reach accuracy of the single modalities and the fusion rules vs severity (the 60 % line and
    where each single modality crosses it), grasp success and actuation margin per policy."""
    plt = pyplot()
    x = sweep["levels"]
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.4))
    ax = axes[0]
    for m in SWEEP_SINGLE + SWEEP_FUSED:
        if m in sweep["accuracy"]:
            _curve(ax, x, sweep["accuracy"][m]["reach"], color=COLORS[m], label=LABELS[m],
                   lw=2.4 if m in SWEEP_SINGLE else 1.4, ls="-" if m in SWEEP_SINGLE else "--")
    ax.axhline(100 * sweep["threshold"], color="0.4", lw=0.8, ls=":")
    for m, h in sweep["headline"].items():
        if h["severity_below_threshold"] is not None:
            ax.axvline(h["severity_below_threshold"], color=COLORS[m], lw=0.8, ls=":")
    ax.set(xlabel=f"{sweep['factor']} ({sweep['unit']})", ylabel="reach accuracy (%)", ylim=(0, 102),
           title="reach accuracy: single modalities (solid) and fusion (dashed)")
    ax.legend(fontsize=7, loc="lower left")
    for ax, key, ylabel in ((axes[1], "success", "grasp success (%)"), (axes[2], "margin_ms", "median margin (ms)")):
        for i, (v, ys) in enumerate(sweep[key].items()):
            _curve(ax, x, ys, 100.0 if key == "success" else 1.0, label=v, color=f"C{i}")
        ax.set(xlabel=f"{sweep['factor']} ({sweep['unit']})", ylabel=ylabel)
        ax.legend(fontsize=7)
    axes[1].set_ylim(0, 102)
    axes[1].set_title("closed-loop grasp success")
    axes[2].set_title("actuation margin (close before the deadline)")
    return finish(fig, path)


def sweep_phases(sweep: Dict[str, Any], path: Path) -> Path:
    """Accuracy of every modality and fusion rule vs severity, one panel per phase."""
    plt = pyplot()
    x = sweep["levels"]
    phases = ("rest_pre", "reach", "grasp", "return", "rest_post", "total")
    fig, axes = plt.subplots(2, 3, figsize=(14, 7.5), sharey=True)
    for ax, p in zip(axes.ravel(), phases):
        for m in SWEEP_SINGLE + SWEEP_FUSED:
            if m in sweep["accuracy"]:
                _curve(ax, x, sweep["accuracy"][m][p], color=COLORS[m], label=LABELS[m],
                       lw=2.2 if m in SWEEP_SINGLE else 1.2, ls="-" if m in SWEEP_SINGLE else "--")
        ax.set(title=p, xlabel=f"{sweep['factor']} ({sweep['unit']})", ylim=(0, 102))
    axes[0, 0].set_ylabel("accuracy (%)")
    axes[1, 0].set_ylabel("accuracy (%)")
    axes[0, 0].legend(fontsize=7, loc="lower left")
    return finish(fig, path)


def sweep_figures(sweep: Dict[str, Any], out: Path) -> list:
    out = Path(out)
    return [sweep_headline(sweep, out / "sweep.png").name, sweep_phases(sweep, out / "sweep_phases.png").name]
