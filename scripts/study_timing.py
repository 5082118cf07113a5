#!/usr/bin/env python3
"""The two studies behind the controller's timing defaults (envs/controller.py), reproducible.

  scripts/study_timing.py tolerance --json out/timing_tolerance.json
      How late or early may the hand close or open?  Physical trials (the first catalog object of
      each grasp label, both sessions, trials t1-t2, the true label, every other command at its
      true onset) with the close moved by -400..+300 ms from the grasp onset (with and without
      the person waiting up to 0.5 s for the grip) and the open moved by -100..+700 ms from the
      release onset.  Success rate per offset; JSON + PNG.

  scripts/study_timing.py controller --tolerance out/timing_tolerance.json --json out/timing_controller.json
      Which close and open rules land inside that tolerance?  Cross-validated decodes of the
      *training* trials only (the paper preset's subjects, 4 folds by repetition: every trial
      decoded by a model that did not train on it), the controller's close and open rules
      replayed on them over a grid of thresholds, debouncing, smoothing and time gates, each
      scored by the expected success that the tolerance curves give its close and open times.
      The EMG models and recordings are the protocol run's (--cache, default that of
      out/protocol_paper), made first when missing.

Nothing here uses a test trial.
"""

from __future__ import annotations

import argparse
import itertools
import sys
import time
from pathlib import Path

import numpy as np

import _common  # noqa: F401  (paths, headless GL)
from intent.fileio import run_metadata, save_figure, write_json

CLOSE_OFFSETS_MS = (-400, -300, -200, -150, -100, -50, 0, 50, 100, 150, 200, 300)
OPEN_OFFSETS_MS = (-100, 0, 100, 200, 300, 400, 500, 700)
LAT_EMG, LAT_CMD = 0.002, 0.010  # envs.policy.Latencies defaults


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="study", required=True)
    t = sub.add_parser("tolerance", help="physical tolerance of close and open timing")
    t.add_argument("--json", required=True)
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--subject", type=int, default=0)
    c = sub.add_parser("controller", help="close/open rules on cross-validated training decodes")
    c.add_argument("--tolerance", required=True, help="JSON written by the tolerance study")
    c.add_argument("--json", required=True)
    c.add_argument("--preset", default="paper", help="protocol preset whose subjects and objects to use")
    c.add_argument("--out", default="out/protocol_paper", help="protocol run folder whose cache to use")
    c.add_argument("--folds", type=int, default=4)
    return p.parse_args(argv)


# --- tolerance ---------------------------------------------------------------------------------


def _run(scene, setup, label, close_k, open_shift, wait):
    from sim.trial import STEPS_PER_CONTROL, TrialStepper

    mo = setup.motion
    st = TrialStepper(scene, setup, grip_wait_s=wait).start()
    st.schedule([(mo.step_of("reach_onset"), "preshape", label), (close_k, "close", label)])
    sent = set()
    while not st.done:
        for event, cmd, shift in (("release_onset", "open", open_shift), ("rest_onset", "relax", max(0, open_shift))):
            k = st.motion.step_of(event) + shift
            if event not in sent and k < st.k + STEPS_PER_CONTROL:
                st.schedule([(k, cmd, 0)])
                sent.add(event)
        st.step()
    return st.finish()[0]


def tolerance(args) -> int:
    from intent.taxonomy import GRASP_LABELS
    from sim.catalog import Catalog
    from sim.protocol import Subject
    from sim.scene import Scene
    from sim.trial import setup_trial

    cat = Catalog()
    objs = [next(o for o in cat if o.label == lab) for lab in GRASP_LABELS]
    subj = Subject.from_seed(args.seed, args.subject)
    close = {f"{off}/{w}": [] for off in CLOSE_OFFSETS_MS for w in (0.0, 0.5)}
    opened = {str(off): [] for off in OPEN_OFFSETS_MS}
    t0 = time.perf_counter()
    for spec in objs:
        scene = Scene([spec])
        for session in ("cw", "ccw"):
            for trial in (0, 1):
                setup = setup_trial(scene.preshapes, spec, session, trial, subj, args.seed)
                g = setup.motion.step_of("grasp_onset")
                for off in CLOSE_OFFSETS_MS:
                    for w in (0.0, 0.5):
                        close[f"{off}/{w}"].append(_run(scene, setup, spec.label, g + off // 2, 0, w).success)
                for off in OPEN_OFFSETS_MS:
                    opened[str(off)].append(_run(scene, setup, spec.label, g, off // 2, 0.0).success)
        print(f"{spec.name}: {time.perf_counter() - t0:.0f} s", file=sys.stderr)
    res = {
        "close_ms": list(CLOSE_OFFSETS_MS),
        "close_success": [float(np.mean(close[f"{o}/0.0"])) for o in CLOSE_OFFSETS_MS],
        "close_success_grip_wait_0.5s": [float(np.mean(close[f"{o}/0.5"])) for o in CLOSE_OFFSETS_MS],
        "open_ms": list(OPEN_OFFSETS_MS),
        "open_success": [float(np.mean(opened[str(o)])) for o in OPEN_OFFSETS_MS],
        "trials_per_point": len(objs) * 4, "objects": [o.name for o in objs], "metadata": run_metadata(args),
    }
    write_json(args.json, res)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(10, 3.5))
    ax[0].plot(res["close_ms"], res["close_success"], "o-", label="arm lifts on schedule")
    ax[0].plot(res["close_ms"], res["close_success_grip_wait_0.5s"], "s--", label="person waits up to 0.5 s")
    ax[0].set_xlabel("close acts at (ms from grasp onset)")
    ax[0].set_ylabel("grasp success")
    ax[0].legend(fontsize=8)
    ax[1].plot(res["open_ms"], res["open_success"], "o-")
    ax[1].set_xlabel("open acts at (ms from release onset)")
    for a in ax:
        a.grid(alpha=0.3)
        a.set_ylim(0, 1.05)
    fig.tight_layout()
    save_figure(fig, Path(args.json).with_suffix(".png"))
    for o, a, b in zip(res["close_ms"], res["close_success"], res["close_success_grip_wait_0.5s"]):
        print(f"close {o:+5d} ms: {a:.3f} (waiting person {b:.3f})")
    for o, a in zip(res["open_ms"], res["open_success"]):
        print(f"open  {o:+5d} ms: {a:.3f}")
    return 0


# --- controller rules --------------------------------------------------------------------------


def _runs(mask: np.ndarray) -> np.ndarray:
    """Length of the run of True ending at each index (0 where False)."""
    mask = np.asarray(mask, bool)
    idx = np.arange(len(mask))
    last_false = np.maximum.accumulate(np.where(~mask, idx, -1))
    return idx - last_false


def _ema(x: np.ndarray, f: float) -> np.ndarray:
    out = np.empty_like(x)
    s = x[0]
    for i, v in enumerate(x):
        s = v if i == 0 else f * s + (1 - f) * v
        out[i] = s
    return out


def close_time(t, p, th, k, sm, after, deadline, reach=(0.5, 2), cache=None):
    """envs.controller's close rule on one trial's decisions: (act time, decision index).
    ``cache`` (a dict per trial) keeps the reach detection and the smoothed P(grasp)."""
    cache = {} if cache is None else cache
    if "reach" not in cache:
        rr = np.flatnonzero(_runs(p[:, 1] >= reach[0]) >= reach[1])
        cache["reach"] = int(rr[0]) if len(rr) else None
    ir = cache["reach"]
    if ir is None:
        return None, None
    since = t - t[ir]
    if ("ema", sm) not in cache:
        cache[("ema", sm)] = _ema(p[:, 2], sm)
    g = _runs(cache[("ema", sm)] >= th)
    ok = (np.arange(len(t)) > ir) & (((since >= after - 1e-9) & (g >= k)) | (since >= deadline - 1e-9))
    i = np.flatnonzero(ok)
    return (t[i[0]] + LAT_CMD, i[0]) if len(i) else (None, None)


def open_time(t, p, i_close, t_close, th, k, after):
    g = _runs(p[:, 3] >= th)
    ok = (np.arange(len(t)) > i_close) & (t - (t_close - LAT_CMD) >= after - 1e-9) & (g >= k)
    i = np.flatnonzero(ok)
    return t[i[0]] + LAT_CMD if len(i) else None


def controller(args) -> int:
    from envs import protocol_run as pr
    from envs.decoders import DecoderSettings, _fit, annotate, fold_of
    from intent.emg.evaluation import trial_folds
    from intent.emg.features import window_features

    from intent.fileio import read_json

    try:
        tol = read_json(args.tolerance, ValueError)
        cx = [-2000] + list(tol["close_ms"]) + [450, 2000]
        cy = [0.0] + list(tol["close_success"]) + [0.0, 0.0]
        ox = [-2000] + list(tol["open_ms"]) + [2000]
        oy = [0.0] + list(tol["open_success"]) + [0.0]
    except (ValueError, KeyError, TypeError) as exc:
        why = exc if isinstance(exc, ValueError) else "not the tolerance study's JSON (close_ms, close_success, open_ms, ...)"
        print(f"study_timing: error: --tolerance: {why}", file=sys.stderr)
        return 2
    cfg = pr.RunConfig(preset=args.preset, out=args.out, workers=1).resolved()
    paths, info = pr.prepare_decoders(cfg, {})
    st = DecoderSettings(seed=cfg.seed)
    rows = []
    for s in range(cfg.subjects):
        data = info["annotated"].get(s) or annotate(Path(cfg.cache) / "emg_train", f"s{s}", st)
        folds = trial_folds([t.trial for t in data.trials], args.folds, cfg.seed, f"s{s}")
        models = [_fit(data, [t for t in data.trials if t.trial not in ids], st, 100 + f, {}) for f, ids in enumerate(folds)]
        c = data.config
        for t in data.trials:
            m = models[fold_of(folds, t.trial)]
            f = window_features(t.envelope / m.mvc_max, c.window_samples, c.step_samples)[0]
            rows.append((s, t.ends / c.fs + LAT_EMG, m.phase_proba(f), t.onsets["grasp"] / c.fs,
                         t.onsets["return"] / c.fs, (t.onsets["grasp"] - t.onsets["reach"]) / c.fs))
        print(f"subject {s}: {len(data.trials)} training trials decoded", file=sys.stderr)
    caches = [dict() for _ in rows]
    grid = []
    for th, k, sm, after, deadline in itertools.product((0.3, 0.35, 0.4, 0.45, 0.5), (1, 2, 3, 4), (0.0, 0.3, 0.5, 0.7),
                                                        (0.6, 0.65, 0.7, 0.75), (0.85, 0.9, 0.95, 1.0, 1.05, 9.0)):
        e, offs = [], []
        for (_, t, p, g, _, _), cache in zip(rows, caches):
            tc, _ = close_time(t, p, th, k, sm, after, deadline, cache=cache)
            off = 2000.0 if tc is None else 1000 * (tc - g)
            offs.append(off)
            e.append(float(np.interp(off, cx, cy)))
        grid.append({"expected_close_success": float(np.mean(e)), "grasp_threshold": th, "grasp_windows": k,
                     "grasp_smoothing": sm, "grasp_after_s": after, "grasp_deadline_s": deadline,
                     "offset_ms": {q: float(np.percentile(offs, v)) for q, v in (("p10", 10), ("median", 50), ("p90", 90))}})
    grid.sort(key=lambda r: -r["expected_close_success"])
    best = grid[0]
    opens = []
    for th, k, after in itertools.product((0.25, 0.3, 0.35, 0.4, 0.45, 0.5), (1, 2, 3), (0.2, 0.3, 0.4)):
        e, offs = [], []
        for (_, t, p, g, ret, _), cache in zip(rows, caches):
            tc, ic = close_time(t, p, best["grasp_threshold"], best["grasp_windows"], best["grasp_smoothing"],
                                best["grasp_after_s"], best["grasp_deadline_s"], cache=cache)
            to = None if tc is None else open_time(t, p, ic, tc, th, k, after)
            off = 2000.0 if to is None else 1000 * (to - ret)
            offs.append(off)
            e.append(float(np.interp(off, ox, oy)))
        opens.append({"expected_open_success": float(np.mean(e)), "return_threshold": th, "return_windows": k,
                      "return_after_s": after,
                      "offset_ms": {q: float(np.percentile(offs, v)) for q, v in (("p10", 10), ("median", 50), ("p90", 90))}})
    opens.sort(key=lambda r: -r["expected_open_success"])
    reach = [r[5] for r in rows]
    write_json(args.json, {"close": grid[:50], "open": opens[:20], "n_trials": len(rows),
                           "true_reach_s": {"p10": float(np.percentile(reach, 10)), "median": float(np.median(reach)),
                                            "p90": float(np.percentile(reach, 90))},
                           "metadata": run_metadata(args)})
    for r in grid[:8]:
        print(f"close {r['expected_close_success']:.3f}: P(grasp) EMA {r['grasp_smoothing']} >= {r['grasp_threshold']} x "
              f"{r['grasp_windows']}, gate {r['grasp_after_s']}-{r['grasp_deadline_s']} s; offset median "
              f"{r['offset_ms']['median']:+.0f} (p10 {r['offset_ms']['p10']:+.0f}, p90 {r['offset_ms']['p90']:+.0f}) ms")
    for r in opens[:4]:
        print(f"open {r['expected_open_success']:.3f}: P(return) >= {r['return_threshold']} x {r['return_windows']} after "
              f"{r['return_after_s']} s; offset median {r['offset_ms']['median']:+.0f} ms")
    return 0


def main(argv=None) -> int:
    args = parse_args(argv)
    return tolerance(args) if args.study == "tolerance" else controller(args)


if __name__ == "__main__":
    sys.exit(main())
