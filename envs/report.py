"""The protocol run's report: ``report.json`` (this module's docstring is its schema), ``report.md``
and the figures, all computed from the stored closed-loop trial results.

``report.json`` (fractions in [0, 1], times in ms unless a key says ``_s``)::

    schema                      "graspfusion.protocol-report/1"
    config                      the run's RunConfig (envs.protocol_run), resolved
    seeds                       {"seed": ..., "forest_seed_rule": ...}
    metadata                    command line, package versions, machine, time
    definitions                 how each number below is computed (text)
    accuracy_per_phase          {modality: {rest_pre, reach, grasp, return, rest_post, total}}
        modalities: emg (14-class gesture: true class is rest in the rest columns, the trial's
        label elsewhere), emg_grasp_label (argmax over labels 1..13 of the EMG output, rest left
        out: the paper's Table 3 reading and what fusion uses), vision (paper's gaze selection),
        vision_thresholded, fusion (= rule "paper"), fusion_smoothed (= "paper_smoothed"),
        missing_aware, reliability, bayes_filter.  Every logged 32 ms decision of the decoder
        policy's test trials counts once (the paper's time weighting); ties share the credit.
    accuracy_over_time          {"t_ms": [...], modality: [...], "emg_p_label": [...], "emg_p_rest": [...],
                                 "n_trials": [...]}: decisions aligned at the true grasp onset (0 ms)
                                 on the 32 ms grid, each trial from 700 ms before its reach onset
    first_crossing_ms           first t_ms where the mean EMG probability of the trial's label
                                exceeds that of rest (paper: more than 700 ms before grasp onset)
    calibration                 {modality or rule: {"ece": ..., "diagram": {...}}} (15 bins)
    reliability                 {subject: fitted exponents of the reliability / bayes_filter rules}
    controller, reach_s_ggs     {subject: the controller configuration used (its close gate scaled to
                                 the subject's median GGS reach duration, reach_s_ggs)}
    closed_loop                 grasp_success_rate (the first decoder policy), decoder_vs_ground_truth,
                                by_policy.{decoder, decoder/<rule>, oracle_label, ground_truth_timing}:
                                  {success_rate, n, by_label, by_family, by_subject, failure_reasons,
                                   actuation_margin_ms {median, p10, p90, n}, margin_undefined {...},
                                   margin_by_phase_of_decision {phase: {median, p10, p90, n}},
                                   close_offset_ms {median, p10, p90, n}, late_close_rate,
                                   early_close_rate, wrong_preshape_rate, no_close_rate}
    targets                     each target of the closed-loop issue: measured value, target, met
    timing                      {"stages_s": {...}, "decoder_step_ms": {p50, p99}, "trial_wall_s": {...}}
    paper                       the paper's reference numbers (Table 3, smoothed fusion, mAP)
    figures, examples           file names in the output folder
"""

from __future__ import annotations

import collections
import math
from pathlib import Path
from types import SimpleNamespace
from typing import Any, Dict, List, Optional, Sequence

import numpy as np

from envs.closed_loop import trial_metrics
from intent.fileio import json_safe, run_metadata, write_json
from intent.fusion import emg_label_probs, expected_calibration_error, reliability_diagram
from intent.taxonomy import FAMILY_NAMES, GRASP_LABELS, GRASP_NAMES, PHASE_COLUMNS, family_of

SCHEMA = "graspfusion.protocol-report/1"
COLUMNS = tuple(PHASE_COLUMNS) + ("total",)
LEAD_S = 0.700
STEP_S = 0.032
#: the paper's Table 3 (percent) and the smoothed fusion's reach accuracy
PAPER = {
    "accuracy_per_phase": {
        "emg": {"rest_pre": 16.86, "reach": 81.64, "grasp": 78.66, "return": 45.41, "rest_post": 6.33, "total": 41.85},
        "vision": {"rest_pre": 90.69, "reach": 80.5, "grasp": 66.22, "return": 74.05, "rest_post": 88.59, "total": 81.46},
        "fusion": {"rest_pre": 94.89, "reach": 95.3, "grasp": 89.7, "return": 89.81, "rest_post": 93.31, "total": 92.93},
    },
    "fusion_smoothed_reach": 96.8,
    "vision_map": 84.97,
    "note": "offline analysis of 5 real subjects; percent",
}
MODALITY_RULE = {"fusion": "paper", "fusion_smoothed": "paper_smoothed", "missing_aware": "missing_aware",
                 "reliability": "reliability", "bayes_filter": "bayes_filter"}


def _credit(probs: np.ndarray, truth: np.ndarray, labels: Sequence[int]) -> np.ndarray:
    """Per row: 1 when the true label is the most probable (shared among ties), else 0."""
    p = np.asarray(probs, float)
    if len(p) == 0:
        return np.zeros(0)
    mx = p.max(1, keepdims=True)
    top = np.isclose(p, mx, rtol=0, atol=1e-12)
    col = np.searchsorted(np.asarray(labels), truth)
    hit = top[np.arange(len(p)), col]
    return hit / top.sum(1)


def modality_probs(log: Dict[str, np.ndarray], decided: np.ndarray) -> Dict[str, np.ndarray]:
    """(N, 13) probabilities per modality and rule over labels 1..13 (EMG's rest left out)."""
    emg = log["emg"][decided]
    out = {"emg_grasp_label": np.array([emg_label_probs(e) for e in emg]).reshape(-1, 13),
           "vision": log["vision"][decided], "vision_thresholded": log["vision_thr"][decided]}
    for mod, rule in MODALITY_RULE.items():
        key = f"fused_{rule}"
        if key in log:
            out[mod] = log[key][decided]
    return out


def _decision_rows(results: Sequence[Dict[str, Any]], variant: str):
    """Per trial: (label, events, decided mask, log, truth columns)."""
    for r in results:
        p = r["policies"].get(variant)
        if p is None:
            continue
        log = p["log"]
        decided = np.asarray(log["decided"], bool)
        yield int(p["outcome"]["true_label"]), p["events"], decided, log, np.asarray(p["truth_column"])[decided]


def accuracy_per_phase(results, variant: str) -> Dict[str, Dict[str, Optional[float]]]:
    sums: Dict[str, np.ndarray] = collections.defaultdict(lambda: np.zeros(len(COLUMNS)))
    counts = np.zeros(len(COLUMNS))
    for label, _, decided, log, cols in _decision_rows(results, variant):
        n = len(cols)
        if n == 0:
            continue
        truth = np.full(n, label)
        rest_col = np.isin(cols, [PHASE_COLUMNS.index("rest_pre"), PHASE_COLUMNS.index("rest_post")])
        credits = {"emg": _credit(log["emg"][decided], np.where(rest_col, 0, truth), list(range(14)))}
        for mod, p in modality_probs(log, decided).items():
            credits[mod] = _credit(p, truth, GRASP_LABELS)
        for c in range(len(PHASE_COLUMNS)):
            m = cols == c
            counts[c] += m.sum()
            for mod, cr in credits.items():
                sums[mod][c] += cr[m].sum()
        counts[-1] += n
        for mod, cr in credits.items():
            sums[mod][-1] += cr.sum()
    order = ["emg", "emg_grasp_label", "vision", "vision_thresholded"] + list(MODALITY_RULE)
    return {mod: {col: (float(sums[mod][i] / counts[i]) if counts[i] else None) for i, col in enumerate(COLUMNS)}
            for mod in order if mod in sums}


def accuracy_over_time(results, variant: str) -> Dict[str, Any]:
    bins: Dict[int, Dict[str, List[float]]] = collections.defaultdict(lambda: collections.defaultdict(list))
    n_trials = 0
    for label, ev, decided, log, cols in _decision_rows(results, variant):
        t = np.asarray(log["t"], float)[decided]
        if len(t) == 0:
            continue
        n_trials += 1
        keep = t >= ev["reach_onset"] - LEAD_S
        rel = np.round((t - ev["grasp_onset"]) / STEP_S).astype(int)
        truth = np.full(len(t), label)
        probs = modality_probs(log, decided)
        credits = {m: _credit(p, truth, GRASP_LABELS) for m, p in probs.items()}
        emg = log["emg"][decided]
        for i in np.flatnonzero(keep):
            b = bins[int(rel[i])]
            for m, cr in credits.items():
                b[m].append(float(cr[i]))
            b["emg_p_label"].append(float(emg[i, label]))
            b["emg_p_rest"].append(float(emg[i, 0]))
    out: Dict[str, Any] = {"t_ms": [], "n_trials": []}
    for k in sorted(bins):
        b = bins[k]
        n = len(b["emg_p_label"])
        if n < 0.5 * n_trials:
            continue
        out["t_ms"].append(k * STEP_S * 1000.0)
        out["n_trials"].append(n)
        for m, v in b.items():
            out.setdefault(m, []).append(float(np.mean(v)))
    return out


def first_crossing_ms(course: Dict[str, Any]) -> Optional[float]:
    """First time the mean EMG probability of the label exceeds rest's, after the last time it
    did not (the crossing that starts the movement, not noise in the rest before it)."""
    t, pl, pr = course.get("t_ms", []), course.get("emg_p_label", []), course.get("emg_p_rest", [])
    for i in range(len(t)):
        if pl[i] > pr[i] and t[i] > -1500 and (i == 0 or pl[i - 1] <= pr[i - 1]):
            if all(pl[j] > pr[j] for j in range(i, min(len(t), i + 5))):
                return float(t[i])
    return None


def calibration(results, variant: str) -> Dict[str, Any]:
    probs: Dict[str, List[np.ndarray]] = collections.defaultdict(list)
    truth: List[np.ndarray] = []
    for label, _, decided, log, cols in _decision_rows(results, variant):
        for m, p in modality_probs(log, decided).items():
            probs[m].append(p)
        truth.append(np.full(int(decided.sum()), label))
    if not truth:
        return {}
    y = np.concatenate(truth)
    out = {}
    for m, ps in probs.items():
        p = np.concatenate(ps)
        out[m] = {"ece": expected_calibration_error(p, y), "diagram": reliability_diagram(p, y)}
    return out


def _stats(values: Sequence[float]) -> Dict[str, Optional[float]]:
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], float)
    if len(v) == 0:
        return {"median": None, "p10": None, "p90": None, "mean": None, "n": 0}
    return {"median": float(np.median(v)), "p10": float(np.percentile(v, 10)), "p90": float(np.percentile(v, 90)),
            "mean": float(v.mean()), "n": int(len(v))}


def _rate(xs: Sequence[bool]) -> Optional[float]:
    return float(np.mean(xs)) if len(xs) else None


def closed_loop_summary(results, variant: str, preshape_time_ms: Dict[str, float],
                        per_trial: Optional[List[Dict[str, Any]]] = None) -> Dict[str, Any]:
    """Success, margins and close timing of one policy over the test trials; one row per trial
    is appended to ``per_trial``."""
    per_trial = [] if per_trial is None else per_trial
    rows = []
    for r in results:
        p = r["policies"].get(variant)
        if p is None:
            continue
        m = trial_metrics(SimpleNamespace(outcome=p["outcome"], events=p["events"], applied=p["applied"]),
                          preshape_time_ms)
        rows.append((r["trial"], p["outcome"], m))
    if not rows:
        return {}
    per_trial.extend({"policy": variant, **k, "success": bool(o["success"]), "reason": o["reason"],
                      "label": GRASP_NAMES[int(o["true_label"])], "commanded": o.get("commanded_name"),
                      **{f: m[f] for f in ("margin_ms", "close_offset_ms", "final_label", "final_phase",
                                          "margin_undefined", "late_close", "early_close")}}
                     for k, o, m in rows)
    succ = [bool(o["success"]) for _, o, _ in rows]

    def group(keyf) -> Dict[str, Dict[str, Any]]:
        g: Dict[str, List[bool]] = collections.defaultdict(list)
        for k, o, _ in rows:
            g[keyf(k, o)].append(bool(o["success"]))
        return {name: {"success_rate": float(np.mean(v)), "n": len(v)} for name, v in g.items()}

    by_label = group(lambda k, o: GRASP_NAMES[int(o["true_label"])])
    by_label = {GRASP_NAMES[lab]: by_label[GRASP_NAMES[lab]] for lab in GRASP_LABELS if GRASP_NAMES[lab] in by_label}
    by_family = group(lambda k, o: family_of(int(o["true_label"])))
    by_family = {f: by_family[f] for f in FAMILY_NAMES if f in by_family}
    by_subject = group(lambda k, o: f"s{k['subject']}")
    margins = [m["margin_ms"] for _, _, m in rows]
    undefined = collections.Counter(m["margin_undefined"] for _, _, m in rows if m["margin_undefined"])
    by_phase: Dict[str, List[float]] = collections.defaultdict(list)
    for _, _, m in rows:
        if m["margin_ms"] is not None:
            by_phase[m["final_phase"]].append(m["margin_ms"])
    closed = [m for _, _, m in rows if m["closed"]]
    return {
        "success_rate": float(np.mean(succ)), "n": len(rows),
        "by_label": by_label, "by_family": by_family, "by_subject": by_subject,
        "failure_reasons": dict(collections.Counter(o["reason"] for _, o, _ in rows if not o["success"])),
        "actuation_margin_ms": _stats(margins),
        "margin_undefined": dict(undefined),
        "margin_by_phase_of_decision": {ph: _stats(v) for ph, v in sorted(by_phase.items())},
        "close_offset_ms": _stats([m["close_offset_ms"] for m in closed]),
        "late_close_rate": _rate([m["late_close"] for _, _, m in rows]),
        "early_close_rate": _rate([m["early_close"] for _, _, m in rows]),
        "no_close_rate": _rate([not m["closed"] for _, _, m in rows]),
        "wrong_preshape_rate": _rate([m["closed"] and not m["final_correct"] for _, _, m in rows]),
        "success_when_final_correct": _rate([bool(o["success"]) for _, o, m in rows if m["final_correct"]]),
    }


def targets(acc: Dict[str, Dict[str, Optional[float]]], cl: Dict[str, Any]) -> List[Dict[str, Any]]:
    out = []
    fus, emg, vis = acc.get("fusion", {}), acc.get("emg_grasp_label", {}), acc.get("vision", {})
    for col in COLUMNS:
        if fus.get(col) is None:
            continue
        best_single = max(v for v in (emg.get(col), vis.get(col)) if v is not None)
        out.append({"target": f"fusion >= each single modality ({col})", "measured": fus[col], "target_value": best_single,
                    "met": fus[col] >= best_single})
    for mod in MODALITY_RULE:
        row = acc.get(mod)
        if not row:
            continue
        cols = [c for c in COLUMNS if row.get(c) is not None]
        worst = min(row[c] - max(v for v in (emg.get(c), vis.get(c)) if v is not None) for c in cols)
        out.append({"target": f"rule {MODALITY_RULE[mod]}: >= each single modality in every column (worst margin)",
                    "measured": worst, "target_value": 0.0, "met": worst >= 0, "unit": "pts"})
    sm = acc.get("fusion_smoothed", {}).get("reach")
    if sm is not None and fus.get("reach") is not None:
        out.append({"target": "smoothed fusion >= fusion (reach)", "measured": sm, "target_value": fus["reach"],
                    "met": sm >= fus["reach"]})
    if fus.get("reach") is not None:
        out.append({"target": "fused reach accuracy >= 95.3% (paper)", "measured": fus["reach"], "target_value": 0.953,
                    "met": fus["reach"] >= 0.953})
    bp = cl.get("by_policy", {})
    dec, gt = bp.get("decoder", {}), bp.get("ground_truth_timing", {})
    if dec and gt and gt.get("success_rate"):
        ratio = dec["success_rate"] / gt["success_rate"]
        out.append({"target": "decoder-policy success >= 90% of the ground-truth-timing policy's", "measured": ratio,
                    "target_value": 0.9, "met": ratio >= 0.9})
    med = dec.get("actuation_margin_ms", {}).get("median") if dec else None
    if med is not None:
        out.append({"target": "median actuation margin > 0 ms (decoder policy)", "measured": med, "target_value": 0.0,
                    "met": med > 0, "unit": "ms"})
    return out


def build_report(cfg, results: Sequence[Dict[str, Any]], preshape_time_ms: Dict[str, float],
                 params: Dict[int, Dict[str, Any]], timing: Dict[str, float]) -> Dict[str, Any]:
    from envs import protocol_run as pr
    from envs.protocol_run import policy_names

    variants = policy_names(cfg)
    main = variants[0]
    acc = accuracy_per_phase(results, main)
    course = accuracy_over_time(results, main)
    by_policy: Dict[str, Any] = {}
    per_trial: List[Dict[str, Any]] = []
    for v in variants:
        by_policy[v] = closed_loop_summary(results, v, preshape_time_ms, per_trial)
    by_policy["decoder"] = by_policy[main]
    gt = by_policy.get("ground_truth_timing", {})
    cl = {
        "grasp_success_rate": by_policy[main].get("success_rate"),
        "driving_rule": cfg.fusion[0],
        "decoder_vs_ground_truth": (by_policy[main]["success_rate"] / gt["success_rate"]
                                    if gt.get("success_rate") else None),
        "by_policy": by_policy,
        **{k: by_policy[main].get(k) for k in ("by_label", "by_family", "by_subject", "failure_reasons",
                                                "actuation_margin_ms", "margin_by_phase_of_decision",
                                                "late_close_rate", "wrong_preshape_rate", "close_offset_ms")},
        "preshape_time_ms": preshape_time_ms,
    }
    lat = np.concatenate([np.asarray(r["policies"][main]["step_latency_ms"]) for r in results
                          if main in r["policies"]] or [np.zeros(0)])
    walls = {v: _stats([sum(r["policies"][v]["wall"].values()) for r in results if v in r["policies"]])
             for v in variants}
    report = {
        "schema": SCHEMA,
        "config": cfg.to_dict(),
        "seeds": {"seed": cfg.seed, "note": "subjects, trials, EMG, gaze, colours and the 4/2 split draw from "
                  "sim.protocol.rng_for(seed, stream, keys); forests are seeded from seed + 7919 x subject"},
        "metadata": run_metadata(),
        "definitions": {
            "accuracy": "per 32 ms decision of the decoder policy's test trials: credit 1 when the true label is "
                        "the most probable (ties share the credit); see the schema for the EMG rows",
            "phase_columns": "true phases of the person's plan; rest before the reach is rest_pre, after the "
                             "movement rest_post; a decision's phase is that of its window's last sample",
            "success": "object lifted, carried, placed within 3 cm of the destination cell centre, upright if it "
                       "started upright, never dropped, judged after the hand has opened and withdrawn",
            "actuation_margin_ms": "true grasp onset - (time the final preshape became final and correct + "
                                   "preshape_time_ms of that label); undefined when the final preshape was wrong "
                                   "or the hand never closed",
            "close_offset_ms": "time the close acted - true grasp onset",
            "late_close": "the close acted after the lift onset, or never",
            "early_close": "the close acted more than 50 ms before the grasp onset",
        },
        "accuracy_per_phase": acc,
        "accuracy_over_time": course,
        "first_crossing_ms": first_crossing_ms(course),
        "calibration": calibration(results, main),
        "reliability": {f"s{k}": v["reliability"] for k, v in params.items()},
        "controller": {f"s{k}": pr.subject_controller(cfg, v).to_dict() for k, v in params.items()},
        "reach_s_ggs": {f"s{k}": v.get("reach_s") for k, v in params.items()},
        "closed_loop": cl,
        "timing": {"decoder_step_ms": {"p50": float(np.percentile(lat, 50)) if len(lat) else None,
                                       "p99": float(np.percentile(lat, 99)) if len(lat) else None,
                                       "note": "policy.act per control step inside the workers (detector frames "
                                               "included), measured while all workers ran"},
                   "trial_wall_s": walls},
        "n_test_trials": len(results),
        "paper": PAPER,
    }
    report["targets"] = targets(acc, cl)
    report = json_safe(report)
    report["per_trial"] = json_safe(per_trial)  # written to trials.json, not report.json
    return report


# --- outputs -----------------------------------------------------------------------------------------


def _pct(x: Optional[float]) -> str:
    return "-" if x is None else f"{100 * x:.1f}"


def _ms(s: Dict[str, Any]) -> str:
    if not s or s.get("median") is None:
        return "-"
    return f"{s['median']:.0f} (p10 {s['p10']:.0f}, p90 {s['p90']:.0f}, n {s['n']})"


def markdown(report: Dict[str, Any]) -> str:
    cfg = report["config"]
    cl = report["closed_loop"]
    lines = [f"# graspfusion protocol run: preset `{cfg['preset']}`", "",
             f"{cfg['subjects']} subject(s), {len(cfg['objects'])} object(s), sessions {', '.join(cfg['sessions'])}, "
             f"{report['n_test_trials']} test trials, seed {cfg['seed']}; hand driven by fusion rule "
             f"`{cl['driving_rule']}`; vision every {cfg['vision_every']} control steps "
             f"({1 / (0.032 * cfg['vision_every']):.1f} Hz) at {cfg['image_size'][0]}x{cfg['image_size'][1]}.", "",
             "## Closed loop: was the object really carried?", "",
             "| policy | success | margin ms median (p10, p90) | close offset ms median (p10, p90) | late close | "
             "early close | wrong preshape |", "|---|---|---|---|---|---|---|"]
    for v, s in cl["by_policy"].items():
        if v == "decoder" or not s:
            continue
        lines.append(f"| {v} | {_pct(s['success_rate'])}% of {s['n']} | {_ms(s['actuation_margin_ms'])} | "
                     f"{_ms(s['close_offset_ms'])} | {_pct(s['late_close_rate'])}% | {_pct(s['early_close_rate'])}% | "
                     f"{_pct(s['wrong_preshape_rate'])}% |")
    lines += ["", f"Decoder-policy success is {_pct(cl['decoder_vs_ground_truth'])}% of the ground-truth-timing "
              "policy's. Failure reasons (decoder policy): "
              + (", ".join(f"{k} {v}" for k, v in sorted(cl["failure_reasons"].items(), key=lambda x: -x[1])) or "none")
              + ".", "", "Margin by the phase in which the final preshape was decided (decoder policy): "
              + "; ".join(f"{ph}: {_ms(s)}" for ph, s in cl["margin_by_phase_of_decision"].items()) + ".", "",
              "Success per grasp label:", "", "| label | " + " | ".join(v for v in cl["by_policy"] if v != "decoder")
              + " |", "|---|" + "---|" * (len(cl["by_policy"]) - 1)]
    for lab in GRASP_LABELS:
        name = GRASP_NAMES[lab]
        cells = []
        for v, s in cl["by_policy"].items():
            if v == "decoder":
                continue
            e = (s or {}).get("by_label", {}).get(name)
            cells.append(f"{_pct(e['success_rate'])}% ({e['n']})" if e else "-")
        if any(c != "-" for c in cells):
            lines.append(f"| {name} | " + " | ".join(cells) + " |")
    acc = report["accuracy_per_phase"]
    paper = report["paper"]["accuracy_per_phase"]
    lines += ["", "## Accuracy per phase (%, every 32 ms decision of the test trials)", "",
              "| | " + " | ".join(COLUMNS) + " |", "|---|" + "---|" * len(COLUMNS)]
    for mod, row in acc.items():
        lines.append(f"| {mod} | " + " | ".join(_pct(row[c]) for c in COLUMNS) + " |")
    for mod, row in paper.items():
        lines.append(f"| paper: {mod} | " + " | ".join(f"{row[c]:.1f}" for c in COLUMNS) + " |")
    lines += ["", f"Paper's smoothed fusion in reach: {report['paper']['fusion_smoothed_reach']}%. "
              f"First time the EMG probability of the label exceeds rest: "
              + (f"{report['first_crossing_ms']:.0f} ms" if report["first_crossing_ms"] is not None else "never")
              + " from grasp onset (paper: more than 700 ms before).", "",
              "## Calibration (ECE, 15 bins)", "", "| | ECE |", "|---|---|"]
    for m, c in report["calibration"].items():
        lines.append(f"| {m} | {c['ece']:.3f} |" if c.get("ece") is not None else f"| {m} | - |")
    lines += ["", "Reliability exponents fitted on held-out decodes of training trials: "
              + "; ".join(f"{s}: EMG {r['emg']:.1f}, vision {r['vision']:.1f} ({r['fitted_on']} decisions)"
                          for s, r in report["reliability"].items()) + ".", "", "## Targets", "",
              "| target | measured | target | met |", "|---|---|---|---|"]
    for t in report["targets"]:
        unit = t.get("unit", "%")
        fmt = ((lambda x: f"{x:.0f} ms") if unit == "ms" else
               (lambda x: f"{100 * x:+.1f} pts") if unit == "pts" else (lambda x: f"{100 * x:.1f}%"))
        lines.append(f"| {t['target']} | {fmt(t['measured'])} | {fmt(t['target_value'])} | "
                     f"{'yes' if t['met'] else 'no'} |")
    st = report["timing"]["stages_s"]
    lines += ["", "## Timing", "", "Wall time per stage (s): " + ", ".join(f"{k} {v:.1f}" if isinstance(v, float) else f"{k} {v}"
                                                                   for k, v in st.items()) + ".",
              f"Decoder policy per control step: p50 {report['timing']['decoder_step_ms']['p50']:.2f} ms, "
              f"p99 {report['timing']['decoder_step_ms']['p99']:.2f} ms (inside the workers).", "", "## Figures", ""]
    for name, f in report.get("figures", {}).items():
        lines.append(f"![{name}]({f})")
    for ex in report.get("examples", []):
        lines.append(f"- example video [{ex['file']}]({ex['file']}): {ex['trial']['object_name']} "
                     f"{ex['trial']['session']} t{ex['trial']['trial'] + 1}, {ex['policy']}: "
                     f"{'success' if ex['success'] else ex['reason']}")
    lines.append("")
    return "\n".join(lines)


def write_outputs(cfg, report: Dict[str, Any]) -> None:
    from envs import figures
    from intent.fileio import atomic_write_bytes

    out = Path(cfg.out)
    per_trial = report.pop("per_trial", [])
    margins = {"margin": collections.defaultdict(list), "close": collections.defaultdict(list)}
    for row in per_trial:
        if row["margin_ms"] is not None:
            margins["margin"][row["policy"]].append(row["margin_ms"])
        if row["close_offset_ms"] is not None:
            margins["close"][row["policy"]].append(row["close_offset_ms"])
    report["figures"] = figures.report_figures(report, out, margins)
    report["files"] = {"trials": "trials.json", "markdown": "report.md", "per_trial_results": "trials/"}
    write_json(out / "trials.json", {"schema": "graspfusion.protocol-trials/1", "trials": per_trial}, checksum=True)
    write_json(out / "report.json", json_safe(report), checksum=True)
    atomic_write_bytes(out / "report.md", markdown(report).encode("utf-8"))
