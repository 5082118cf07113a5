"""Robustness sweeps: the closed-loop protocol run at several severities of one artifact factor
(``scripts/sweep.py``; factors in :mod:`envs.artifacts`).

Every level is a full protocol run (``envs.protocol_run``) into ``OUT/levels/<i>_<level>/``,
resumable like any run, all on one backend (local worker processes or Ray actors, started once).  Decoders train on clean training trials once for the whole sweep (the
levels share ``OUT/cache``; severity 0 is the clean run itself), unless ``train_under``: then
each level trains under its own artifact, in its own cache.

``sweep.json`` (schema ``graspfusion.sweep/1``; fractions in [0, 1], margins in ms)::

    factor, side, unit, levels       the factor swept and its severities
    train_under                      whether the decoders trained under the artifact
    config                           the base RunConfig (resolved), seeds, metadata
    accuracy[modality][phase]        a list over levels: accuracy per phase (rest_pre, reach, grasp,
                                     return, rest_post, total) of each modality and fusion rule of
                                     the report (emg_grasp_label is the paper's EMG reading)
    success[policy]                  a list over levels: closed-loop grasp success per policy
    margin_ms[policy]                a list over levels: median actuation margin per policy
    headline                         per single modality (emg_grasp_label, vision): the severity at
                                     which its reach accuracy first falls below ``THRESHOLD``
                                     (linear between levels; None if it never does within them)
                                     and every fused modality's reach accuracy there
    runs                             the level runs' folders and report files
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional, Sequence

import numpy as np

from envs.artifacts import FACTORS, check_artifacts
from envs.protocol_run import RunConfig, run_protocol
from intent.fileio import json_safe, run_metadata, write_json

SCHEMA = "graspfusion.sweep/1"
THRESHOLD = 0.60
SINGLE = ("emg_grasp_label", "vision")
FUSED = ("fusion", "fusion_smoothed", "missing_aware", "reliability", "bayes_filter")
PHASES = ("rest_pre", "reach", "grasp", "return", "rest_post", "total")


def level_dir(out: Path, i: int, level: float) -> Path:
    return Path(out) / "levels" / f"{i}_{level:g}"


def check_levels(factor: str, levels: Sequence[float]) -> List[float]:
    if factor not in FACTORS:
        raise ValueError(f"--factor: unknown factor {factor!r}; factors are {', '.join(FACTORS)}")
    if not levels:
        raise ValueError("--levels: give at least one severity")
    out = []
    for x in levels:
        check_artifacts({factor: x}, "--levels")
        out.append(float(x))
    if sorted(set(out)) != out:
        raise ValueError(f"--levels must be distinct and increasing, got {list(levels)}")
    return out


def crossing(levels: Sequence[float], values: Sequence[Optional[float]], threshold: float = THRESHOLD):
    """The first severity where ``values`` fall below ``threshold`` (linear between levels), or
    None when they never do within ``levels``."""
    prev = None
    for x, v in zip(levels, values):
        if v is None:
            continue
        if v < threshold:
            if prev is None:
                return float(x)
            x0, v0 = prev
            return float(x0 + (v0 - threshold) / (v0 - v) * (x - x0))
        prev = (x, v)
    return None


def interpolate(levels: Sequence[float], values: Sequence[Optional[float]], x: float) -> Optional[float]:
    pts = [(lv, v) for lv, v in zip(levels, values) if v is not None]
    if not pts:
        return None
    xs, vs = zip(*pts)
    return float(np.interp(x, xs, vs))


def run_sweep(factor: str, levels: Sequence[float], base: RunConfig, out: Path, train_under: bool = False,
              on_level: Optional[Callable[[int, float], None]] = None, argv=None) -> Dict[str, Any]:
    """Run ``base`` at every level of ``factor``; write ``sweep.json``, ``sweep.md`` and the
    figures into ``out``; returns the sweep dictionary."""
    levels = check_levels(factor, levels)
    out = Path(out)
    base = dataclasses.replace(base, out=str(out / "levels" / "base"), cache=str(out / "cache"),
                               artifacts={}, artifacts_in_training=False).resolved()
    reports, runs = [], []
    from envs.backends import make_backend

    with make_backend(base.workers, base.ray) as backend:  # one set of workers (or Ray actors) for every level
        for i, level in enumerate(levels):
            if on_level is not None:
                on_level(i, level)
            d = level_dir(out, i, level)
            cfg = dataclasses.replace(base, out=str(d), artifacts={factor: level},
                                      artifacts_in_training=train_under,
                                      cache=str(d / "cache") if train_under and level > 0 else base.cache)
            reports.append(run_protocol(cfg, backend))
            runs.append({"level": level, "out": str(d), "report": str(d / "report.json")})
    result = summarize(factor, levels, reports, train_under)
    result.update(config=base.to_dict(), seeds={"seed": base.seed}, runs=runs, metadata=run_metadata(argv))
    out.mkdir(parents=True, exist_ok=True)
    from envs.figures import sweep_figures

    result["figures"] = sweep_figures(result, out)
    write_json(out / "sweep.json", json_safe(result))
    _write_markdown(out / "sweep.md", result)
    return result


def summarize(factor: str, levels: Sequence[float], reports: Sequence[Dict[str, Any]],
              train_under: bool) -> Dict[str, Any]:
    """The curves and the headline from the level runs' reports."""
    modalities = [m for m in reports[0]["accuracy_per_phase"]]
    acc = {m: {p: [r["accuracy_per_phase"].get(m, {}).get(p) for r in reports] for p in PHASES}
           for m in modalities}
    policies = [v for v in reports[0]["closed_loop"]["by_policy"] if v != "decoder"]
    success = {v: [(r["closed_loop"]["by_policy"].get(v) or {}).get("success_rate") for r in reports]
               for v in policies}
    margin = {v: [((r["closed_loop"]["by_policy"].get(v) or {}).get("actuation_margin_ms") or {}).get("median")
                  for r in reports] for v in policies}
    headline = {}
    for m in SINGLE:
        if m not in acc:
            continue
        x = crossing(levels, acc[m]["reach"])
        headline[m] = {"severity_below_threshold": x,
                       "fused_reach_there": {f: (interpolate(levels, acc[f]["reach"], x) if x is not None else None)
                                             for f in FUSED if f in acc}}
    f = FACTORS[factor]
    return {"schema": SCHEMA, "factor": factor, "side": f.side, "unit": f.unit, "levels": list(levels),
            "train_under": bool(train_under), "threshold": THRESHOLD, "accuracy": acc, "success": success,
            "margin_ms": margin, "headline": headline}


def _pct(v: Optional[float]) -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{100 * v:.1f}"


def _write_markdown(path: Path, r: Dict[str, Any]) -> None:
    from intent.fileio import atomic_write_bytes

    lines = [f"# Robustness sweep: {FACTORS[r['factor']].doc} ({r['factor']}, {r['unit']})", "",
             f"Decoders trained {'under the artifact' if r['train_under'] else 'on clean training trials'}; "
             f"severity 0 is the clean protocol run. Config: preset {r['config']['preset']}, seed "
             f"{r['config']['seed']}.", "", "## Reach accuracy (%) and grasp success (%)", "",
             "| modality | " + " | ".join(f"{x:g}" for x in r["levels"]) + " |",
             "|---|" + "---|" * len(r["levels"])]
    for m, row in r["accuracy"].items():
        lines.append(f"| {m} | " + " | ".join(_pct(v) for v in row["reach"]) + " |")
    for v, row in r["success"].items():
        lines.append(f"| success: {v} | " + " | ".join(_pct(x) for x in row) + " |")
    lines += ["", f"## Headline: where a single modality falls below {100 * r['threshold']:.0f}% reach accuracy", ""]
    for m, h in r["headline"].items():
        x = h["severity_below_threshold"]
        if x is None:
            lines.append(f"- {m}: stays at or above {100 * r['threshold']:.0f}% up to severity {r['levels'][-1]:g}")
        else:
            fused = ", ".join(f"{f} {_pct(v)}%" for f, v in h["fused_reach_there"].items())
            lines.append(f"- {m}: below {100 * r['threshold']:.0f}% from severity {x:.3g} {r['unit']}; fused reach "
                         f"accuracy there: {fused}")
    lines += ["", "Figures: " + ", ".join(f"`{f}`" for f in r.get("figures", [])), ""]
    atomic_write_bytes(path, "\n".join(lines).encode("utf-8"))
