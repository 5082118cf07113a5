"""Figures of the EMG evaluation (paper Fig. 8 and Table 3), drawn from the report dictionaries
of ``intent.emg.timecourse``; every figure is written atomically as PNG.

Matplotlib is imported inside the functions (Agg backend), so importing this module is cheap.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Dict, Mapping, Optional, Sequence

import numpy as np

from intent.fileio import atomic_path
from intent.taxonomy import GRASP_NAMES, PHASE_COLUMNS, PHASES

#: The paper's EMG row of Table 3 (accuracy in %, grasp label, phases by GGS).
PAPER_TABLE3_EMG: Dict[str, float] = {"rest_pre": 16.86, "reach": 81.64, "grasp": 78.66, "return": 45.41,
                                      "rest_post": 6.33, "total": 41.85}
#: The paper's Table 1 (motion-phase and gesture accuracy in %, per subject and fold).
PAPER_TABLE1: Dict[str, Dict[str, Sequence[float]]] = {
    "1": {"motion": (77.2, 74.5, 78.2), "gesture": (91.5, 88.7, 91.5)},
    "2": {"motion": (75.3, 73.1, 72.8), "gesture": (88.9, 85.3, 86.6)},
    "3": {"motion": (72.6, 73.4, 72.7), "gesture": (87.4, 87.2, 87.8)},
    "4": {"motion": (78.7, 76.6, 76.4), "gesture": (89.3, 87.4, 88.3)},
    "5": {"motion": (78.4, 75.9, 79.1), "gesture": (82.8, 80.5, 82.2)},
}


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save(fig, path: "str | Path", dpi: int = 120) -> Path:
    plt = _plt()
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, format="png", dpi=dpi, bbox_inches="tight")
    plt.close(fig)
    return Path(path)


def _boundaries(ax, course: Mapping[str, Any]) -> None:
    names = {"reach": "reach", "grasp": "grasp", "return": "return", "rest_post": "rest"}
    lo, hi = ax.get_ylim()
    for key, label in names.items():
        x = course["mean_boundaries_ms"].get(key)
        if x is None:
            continue
        ax.axvline(x, color="0.4", ls="--", lw=0.8)
        ax.text(x + 8, hi - 0.04 * (hi - lo), label, fontsize=7, color="0.3", va="top")


def plot_time_course(course: Mapping[str, Any], path: "str | Path", title: str = "") -> Path:
    """Fig. 8: (a) mean probability of the grasp label, the rest label and the top competitor;
    (b) accuracy of detecting the grasp and rest, over time aligned at grasp onset."""
    plt = _plt()
    t = np.asarray(course["t_ms"])
    fig, (a, b) = plt.subplots(2, 1, figsize=(8, 6.5), sharex=True, layout="constrained")
    a.plot(t, course["p_grasp"], color="tab:green", label="grasp label")
    a.plot(t, course["p_rest"], color="tab:blue", label="rest label")
    a.plot(t, course["p_top_competitor"], color="tab:red", label="top competitor")
    a.set_ylim(0, 1.02)
    a.set_ylabel("mean probability")
    first = course.get("first_exceed_ms")
    if first is not None:
        a.axvline(first, color="tab:green", lw=1.2, alpha=0.6)
        a.annotate(f"grasp > rest\nfrom {first:.0f} ms", (first, 0.5), xytext=(first + 60, 0.62), fontsize=8,
                   arrowprops=dict(arrowstyle="->", lw=0.8))
    _boundaries(a, course)
    a.legend(loc="center right", fontsize=8)
    a.set_title(title or "gesture classifier on test trials, aligned at grasp onset")
    b.plot(t, course["acc_grasp"], color="tab:green", label="grasp detected (14 classes)")
    b.plot(t, course["acc_rest"], color="tab:blue", label="rest detected")
    if "acc_grasp_label" in course:
        b.plot(t, course["acc_grasp_label"], color="tab:green", ls=":", label="grasp label best of 1..13")
    b.axhline(1 / 13, color="0.6", lw=0.8, ls=":")
    b.set_ylim(0, 1.02)
    b.set_ylabel("accuracy")
    b.set_xlabel("time from grasp onset (ms)")
    _boundaries(b, course)
    b.legend(loc="center right", fontsize=8)
    return save(fig, path)


def plot_phase_accuracy(rows: Mapping[str, Mapping[str, Optional[float]]], path: "str | Path",
                        paper: Mapping[str, float] = PAPER_TABLE3_EMG, title: str = "") -> Path:
    """Table 3 as bars: accuracy per phase column and total for each row of ``rows`` (fractions),
    next to the paper's EMG row (percent)."""
    plt = _plt()
    cols = list(PHASE_COLUMNS) + ["total"]
    names = list(rows) + ["paper (Table 3)"]
    values = [[(100 * r[c] if r.get(c) is not None else np.nan) for c in cols] for r in rows.values()]
    values.append([paper[c] for c in cols])
    fig, ax = plt.subplots(figsize=(8, 3.8), layout="constrained")
    w = 0.8 / len(names)
    x = np.arange(len(cols))
    for i, (n, v) in enumerate(zip(names, values)):
        bars = ax.bar(x + (i - (len(names) - 1) / 2) * w, v, w, label=n,
                      color=("0.55" if n.startswith("paper") else None))
        for bx, bv in zip(bars, v):
            if np.isfinite(bv):
                ax.text(bx.get_x() + bx.get_width() / 2, bv + 1, f"{bv:.0f}", ha="center", fontsize=6)
    ax.axhline(100 / 13, color="0.6", lw=0.8, ls=":")
    ax.set_xticks(x, cols)
    ax.set_ylim(0, 105)
    ax.set_ylabel("grasp-label accuracy (%)")
    ax.set_title(title or "EMG accuracy per phase")
    ax.legend(fontsize=7, loc="upper right")
    return save(fig, path)


def plot_inter_subject(table: Mapping[str, Mapping[str, Sequence[float]]], path: "str | Path",
                       title: str = "") -> Path:
    """Table 1 as a figure: motion-phase and gesture accuracy per subject and fold (percent)."""
    plt = _plt()
    subjects = list(table)
    n_folds = max(len(v["gesture"]) for v in table.values())
    fig, ax = plt.subplots(figsize=(7, 0.5 + 0.55 * 2 * len(subjects)), layout="constrained")
    ax.axis("off")
    cells, labels = [], []
    for s in subjects:
        for key, name in (("motion", "motion clf."), ("gesture", "gesture clf.")):
            v = list(table[s][key])
            cells.append([f"{x:.1f}%" for x in v] + [f"{np.mean(v):.1f}%"])
            labels.append(f"{s}  {name}")
    tab = ax.table(cellText=cells, rowLabels=labels, colLabels=[f"fold {i + 1}" for i in range(n_folds)] + ["mean"],
                   loc="center", cellLoc="center")
    tab.auto_set_font_size(False)
    tab.set_fontsize(8)
    tab.scale(1, 1.3)
    ax.set_title(title or "inter-subject motion and gesture accuracy (Table 1)")
    return save(fig, path)


def plot_example_trial(emg: np.ndarray, fs: float, channels: Sequence[str], phase: Optional[np.ndarray],
                       breakpoints: Sequence[int], path: "str | Path", title: str = "") -> Path:
    """One raw trial (channels stacked, each scaled to its range), the recorded phases shaded and
    the GGS breakpoints as dashed lines."""
    plt = _plt()
    x = np.asarray(emg, dtype=np.float64)
    x = x - np.median(x, axis=0)
    t = np.arange(len(x)) / fs
    fig, ax = plt.subplots(figsize=(9, 0.45 * len(channels) + 1.5), layout="constrained")
    span = np.percentile(np.abs(x), 99.5, axis=0)
    span[span == 0] = 1.0
    for i, c in enumerate(channels):
        ax.plot(t, 0.45 * x[:, i] / span[i] - i, lw=0.4, color="k")
    ax.set_yticks(-np.arange(len(channels)), channels, fontsize=7)
    if phase is not None:
        colors = {1: "tab:orange", 2: "tab:green", 3: "tab:purple"}
        ph = np.asarray(phase)
        for k, col in colors.items():
            m = ph == k
            if m.any():
                i0, i1 = np.flatnonzero(m)[[0, -1]]
                ax.axvspan(t[i0], t[i1], color=col, alpha=0.12, label=PHASES[k])
    for j, b in enumerate(breakpoints):
        ax.axvline(b / fs, color="tab:red", ls="--", lw=1.0, label="GGS breakpoint" if j == 0 else None)
    ax.set_xlabel("time from the cue (s)")
    ax.set_xlim(0, t[-1])
    ax.legend(fontsize=7, loc="upper left", ncol=4)
    ax.set_title(title or "raw EMG of one trial")
    return save(fig, path)


def plot_confusion(path: "str | Path", cm_gesture: np.ndarray, cm_phase: np.ndarray) -> Path:
    """Row-normalised confusion matrices of the gesture and motion-phase classifiers."""
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(14, 7), gridspec_kw={"width_ratios": [3, 1.4]}, layout="constrained")
    for ax, cm, names, title in ((axes[0], cm_gesture, GRASP_NAMES, "gesture"), (axes[1], cm_phase, PHASES, "motion phase")):
        rows = cm.sum(axis=1, keepdims=True)
        norm = np.divide(cm, rows, out=np.zeros(cm.shape), where=rows > 0)
        im = ax.imshow(norm, vmin=0, vmax=1, cmap="Blues")
        ax.set_xticks(range(len(names)), names, rotation=90, fontsize=7)
        ax.set_yticks(range(len(names)), names, fontsize=7)
        ax.set_xlabel("predicted")
        ax.set_ylabel("true")
        ax.set_title(f"{title}\n(% of each true class, {int(cm.sum())} windows)")
        for (i, j), v in np.ndenumerate(norm):
            if v >= 0.005:
                ax.text(j, i, f"{100 * v:.0f}", ha="center", va="center", fontsize=6,
                        color="white" if v > 0.5 else "black")
    fig.colorbar(im, ax=axes, shrink=0.6)
    return save(fig, path, dpi=110)
