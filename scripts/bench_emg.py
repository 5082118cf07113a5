#!/usr/bin/env python3
"""Benchmark the EMG decoding pipeline on one core, on synthetic EMG-like signals.

Measures
  1. window features per second: the vectorised extractor (cumulative sums) against a plain
     NumPy loop over the same windows (values checked equal, ratio printed);
  2. decode latency of one 32 ms step -- a 50-sample chunk through the streaming decoder:
     filter, envelope, features, gesture and phase forests -- p50/p99 (target p99 <= 2 ms),
     next to scikit-learn's own predict_proba on one sample for comparison;
  3. GGS time per 4 s, 12-channel trial (6250 samples, K=3; target <= 100 ms), and agreement of
     its breakpoints with the authors' published algorithm (tests/reference_ggs.py);
  4. synthesis speed of the simulator's EMG generator (sim/emg.py, default preset), both models:
     4 s trials of the protocol, 12 channels at 1562.5 Hz, whole-trial and streamed in 50-sample
     chunks, as a multiple of real time (targets: noise >= 50x, motor units >= 30x), with the MVC
     recordings of a subject.  --synthesis-only measures just this.

Signals: band-limited Gaussian noise whose per-channel variance is constant within each phase
(rest, reach, grasp, return) and follows a fixed pattern per grasp label -- enough structure to
train realistic forests, not a model of real EMG.

  scripts/bench_emg.py --json out/bench_emg.json
  scripts/bench_emg.py --synthesis-only --json out/bench_emg_synthesis.json
"""

from __future__ import annotations

import os

# One core: set before NumPy loads its BLAS.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import importlib.util  # noqa: E402
import platform  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Dict, List, Optional, Tuple  # noqa: E402

import numpy as np  # noqa: E402
from scipy import signal  # noqa: E402

from intent.fileio import write_json  # noqa: E402
from intent.emg.classifier import ForestParams, package_versions, save_model, train_emg_model  # noqa: E402
from intent.emg.config import EmgConfig  # noqa: E402
from intent.emg.features import label_windows, recording_features, window_features  # noqa: E402
from intent.emg.ggs import DEFAULT_LAMBDA, segment_trial, standardize  # noqa: E402
from intent.emg.preprocess import mvc_reference, preprocess  # noqa: E402
from intent.emg.stream import StreamingDecoder  # noqa: E402

CFG = EmgConfig()
TRIAL_SAMPLES = 6250  # 4 s at 1562.5 Hz
PHASE_S = (1.4, 0.8, 1.1, 0.7)  # rest, reach, grasp, return: sums to 4 s
PHASE_GAIN = (0.04, 0.45, 1.0, 0.35)


# --- signals ----------------------------------------------------------------------------------


def noise(rng: np.random.Generator, n: int, c: int) -> np.ndarray:
    sos = signal.butter(4, [20.0, 450.0], btype="bandpass", fs=CFG.fs, output="sos")
    x = signal.sosfilt(sos, rng.standard_normal((n + 300, c)), axis=0)[300:]
    return x / x.std(axis=0)


def trial(rng: np.random.Generator, label: int) -> Tuple[np.ndarray, np.ndarray]:
    """A 6250-sample trial and its true per-sample phases."""
    c = CFG.n_channels
    raw = np.array(PHASE_S) * rng.uniform(0.85, 1.15, 4)
    lengths = np.round(raw / raw.sum() * TRIAL_SAMPLES).astype(int)
    lengths[-1] = TRIAL_SAMPLES - lengths[:-1].sum()
    pattern = np.random.default_rng([label, 7919]).uniform(0.15, 1.0, size=(3, c))
    scales = np.vstack([np.full(c, PHASE_GAIN[0]), PHASE_GAIN[1] * pattern[0], PHASE_GAIN[2] * pattern[1],
                        PHASE_GAIN[3] * pattern[2]]) * rng.uniform(0.8, 1.2, size=(4, c))
    emg = noise(rng, TRIAL_SAMPLES, c) * np.repeat(scales, lengths, axis=0) * 1e-4  # volts-like scale
    return emg, np.repeat(np.arange(4), lengths)


# --- measurements -----------------------------------------------------------------------------


def naive_features(x: np.ndarray, window: int, step: int) -> np.ndarray:
    rows = []
    for e in range(window, len(x) + 1, step):
        w = x[e - window:e]
        rows.append(np.concatenate([np.sqrt(np.mean(w * w, axis=0)), np.mean(np.abs(w), axis=0), np.var(w, axis=0)]))
    return np.array(rows)


def best_of(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def bench_features(rng: np.random.Generator, seconds: float, mvc: np.ndarray) -> Dict:
    x = np.concatenate([trial(rng, 1 + i % 13)[0] for i in range(int(np.ceil(seconds / 4.0)))])
    env = preprocess(x, CFG, mvc)
    w, s = CFG.window_samples, CFG.step_samples
    fast, ends = window_features(env, w, s)
    slow = naive_features(env, w, s)
    max_diff = float(np.abs(fast - slow).max())
    t_fast = best_of(lambda: window_features(env, w, s), 5)
    t_slow = best_of(lambda: naive_features(env, w, s), 2)
    t_pre = best_of(lambda: preprocess(x, CFG, mvc), 3)
    n = len(ends)
    return {
        "recording_s": len(x) / CFG.fs,
        "n_windows": n,
        "values_equal": bool(np.allclose(fast, slow, rtol=1e-9, atol=1e-12)),
        "max_abs_diff": max_diff,
        "vectorised_windows_per_s": n / t_fast,
        "naive_windows_per_s": n / t_slow,
        "vectorised_features_per_s": n * CFG.n_features / t_fast,
        "naive_features_per_s": n * CFG.n_features / t_slow,
        "speedup": t_slow / t_fast,
        "preprocess_ms_per_recording_s": 1e3 * t_pre / (len(x) / CFG.fs),
    }


def train_model(rng: np.random.Generator, trials_per_label: int, mvc: np.ndarray, params: ForestParams,
                label_noise: float):
    feats, phases, grasps = [], [], []
    for label in range(1, 14):
        for _ in range(trials_per_label):
            emg, phase = trial(rng, label)
            f, ends = recording_features(emg, CFG, mvc)
            feats.append(f)
            # True phases stand in for GGS here: the bench measures speed, not annotation.
            phases.append(label_windows(phase, ends))
            grasps.append(np.full(len(ends), label))
    phases, grasps = np.concatenate(phases), np.concatenate(grasps)
    # Relabel a fraction of the windows at random: the synthetic classes separate too cleanly,
    # and fully grown trees only reach the size they have on real, overlapping EMG classes
    # (tens of thousands of nodes) when the labels overlap.
    flip = rng.random(len(grasps)) < label_noise
    grasps[flip] = rng.integers(1, 14, int(flip.sum()))
    phases[flip] = rng.integers(0, 4, int(flip.sum()))
    t0 = time.perf_counter()
    model = train_emg_model(np.concatenate(feats), phases, grasps, CFG, mvc_max=mvc, params=params, seed=0)
    return model, time.perf_counter() - t0, int(len(grasps))


def percentiles(ms: np.ndarray) -> Dict[str, float]:
    return {"p50_ms": float(np.percentile(ms, 50)), "p99_ms": float(np.percentile(ms, 99)),
            "mean_ms": float(ms.mean()), "max_ms": float(ms.max()), "n": int(len(ms))}


def bench_latency(rng: np.random.Generator, model, steps: int) -> Dict:
    n_trials = int(np.ceil((steps + 20) * CFG.step_samples / TRIAL_SAMPLES))
    x = np.concatenate([trial(rng, 1 + i % 13)[0] for i in range(n_trials)])
    s = CFG.step_samples
    out = {}
    for name, decoder in (("features_only", StreamingDecoder(config=CFG, mvc_max=model.mvc_max)),
                          ("features_and_both_classifiers", StreamingDecoder(model))):
        times = []
        for i in range(len(x) // s):
            chunk = x[i * s:(i + 1) * s]
            t0 = time.perf_counter_ns()
            res = decoder.push(chunk)
            dt = time.perf_counter_ns() - t0
            if len(res):  # steps that produced a decision (after the first full window)
                times.append(dt)
        out[name] = percentiles(np.array(times[10:]) / 1e6)  # drop warm-up steps
    feats = recording_features(x[:TRIAL_SAMPLES * 2], CFG, model.mvc_max)[0]
    sk = []
    for f in feats[:300]:
        t0 = time.perf_counter_ns()
        model.gesture.predict_proba(f[None])
        model.phase.predict_proba(f[None])
        sk.append(time.perf_counter_ns() - t0)
    out["sklearn_predict_proba_both_one_sample"] = percentiles(np.array(sk[10:]) / 1e6)
    fast = []
    for f in feats[:300]:
        t0 = time.perf_counter_ns()
        model.gesture_proba_one(f)
        model.phase_proba_one(f)
        fast.append(time.perf_counter_ns() - t0)
    out["tree_averaging_both_one_sample"] = percentiles(np.array(fast[10:]) / 1e6)
    out["target_p99_ms"] = 2.0
    out["meets_target"] = out["features_and_both_classifiers"]["p99_ms"] <= 2.0
    return out


def load_reference():
    path = Path(__file__).resolve().parents[1] / "tests" / "reference_ggs.py"
    if not path.is_file():
        return None
    spec = importlib.util.spec_from_file_location("reference_ggs", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def bench_ggs(rng: np.random.Generator, n_trials: int, n_reference: int, lam: float) -> Dict:
    times, errors_ms, rows = [], [], []
    ref = load_reference() if n_reference > 0 else None
    ref_diffs, ref_times = [], []
    for i in range(n_trials):
        emg, phase = trial(rng, 1 + i % 13)
        segment_trial(emg, 3, lam) if i == 0 else None  # warm-up (imports, caches)
        t0 = time.perf_counter()
        res = segment_trial(emg, 3, lam)
        times.append(time.perf_counter() - t0)
        true_bps = np.flatnonzero(np.diff(phase)) + 1
        errors_ms.append(1e3 * np.abs(np.array(res.breakpoints) - true_bps) / CFG.fs)
        if ref is not None and i < n_reference:
            t0 = time.perf_counter()
            ref_bps, _ = ref.RunGGS(standardize(emg), 3, lam)
            ref_times.append(time.perf_counter() - t0)
            diff = np.abs(np.array(res.breakpoints) - np.array(ref_bps[1:-1]))
            ref_diffs.append(int(diff.max()))
            rows.append({"ours": list(res.breakpoints), "reference": list(ref_bps[1:-1]), "truth": true_bps.tolist()})
    ms = np.array(times) * 1e3
    out = {
        "trial_shape": [TRIAL_SAMPLES, CFG.n_channels],
        "k": 3,
        "lam": lam,
        "ms_per_trial": {"median": float(np.median(ms)), "max": float(ms.max()), "n": len(ms)},
        "target_ms": 100.0,
        "meets_target": float(np.median(ms)) <= 100.0,
        "error_vs_true_boundaries_ms": {"median": float(np.median(np.concatenate(errors_ms))),
                                        "max": float(np.max(np.concatenate(errors_ms)))},
    }
    if ref_diffs:
        out["reference"] = {
            "n_trials": len(ref_diffs),
            "max_breakpoint_difference_samples": int(max(ref_diffs)),
            "within_2_samples": all(d <= 2 for d in ref_diffs),
            "reference_s_per_trial": float(np.median(ref_times)),
            "trials": rows,
        }
    return out


SYNTH_TARGETS = {"noise": 50.0, "motor_units": 30.0}


def bench_synthesis(n_trials: int, seed: int, model_name: str = "noise") -> Dict:
    """Real-time factor of the EMG generator on protocol trials (motion planning not timed)."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from sim.catalog import Catalog
    from sim.emg import EmgSynthConfig, SubjectEmg
    from sim.hand import load_preshapes
    from sim.protocol import TRIAL_DURATION, subjects
    from sim.trial import setup_trial

    cfg = EmgSynthConfig.preset("default", model=model_name)
    subject = subjects(seed, 1)[0]
    objects = list(Catalog().objects)
    pre = load_preshapes()
    setups = [setup_trial(pre, objects[i % len(objects)], ("cw", "ccw")[i % 2], i % 6, subject, seed)
              for i in range(n_trials)]
    t0 = time.perf_counter()
    model = SubjectEmg(cfg, subject, seed)
    t_subject = time.perf_counter() - t0
    model.trial(setups[0].motion, setups[0].spec, setups[0].session, setups[0].trial).result()  # warm-up
    whole, streamed, first, cpu = [], [], [], []
    for st in setups:
        t0, c0 = time.perf_counter(), time.process_time()
        stream = model.trial(st.motion, st.spec, st.session, st.trial, session_time=60.0)
        t1 = time.perf_counter()
        stream.result()
        whole.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
        first.append(t1 - t0)
        stream = model.trial(st.motion, st.spec, st.session, st.trial, session_time=60.0)
        t0 = time.perf_counter()
        for _ in stream.chunks(50):
            pass
        streamed.append(time.perf_counter() - t0)
    t0 = time.perf_counter()
    mvc = model.mvc_recordings()
    t_mvc = time.perf_counter() - t0
    mvc_seconds = sum(len(x) for _, x in mvc) / cfg.fs
    w, s_ = float(np.median(whole)), float(np.median(streamed))
    target = SYNTH_TARGETS[model_name]
    return {
        "preset": "default", "model": model_name, "seed": seed, "channels": cfg.n_channels, "fs": cfg.fs,
        "trial_s": TRIAL_DURATION,
        "n_trials": n_trials,
        "ms_per_trial_whole": 1e3 * w,
        "ms_per_trial_setup": 1e3 * float(np.median(first)),
        "ms_per_trial_streamed_50": 1e3 * s_ + 1e3 * float(np.median(first)),
        "realtime_factor_whole": TRIAL_DURATION / w,
        # CPU time of this process: what one core costs when the machine is shared (wall time
        # then includes waiting for the core)
        "cpu_ms_per_trial_whole": 1e3 * float(np.median(cpu)),
        "realtime_factor_cpu": TRIAL_DURATION / float(np.median(cpu)),
        "realtime_factor_streamed_50": TRIAL_DURATION / (s_ + float(np.median(first))),
        "subject_model_ms": 1e3 * t_subject,
        "mvc_realtime_factor": mvc_seconds / t_mvc,
        "target_realtime_factor": target,
        "meets_target": TRIAL_DURATION / w >= target,
    }


def _synthesis(report: Dict, args) -> None:
    """(4) for both generator models, measured in this run one after the other."""
    report["synthesis"] = {}
    for name in ("noise", "motor_units"):
        print(f"EMG synthesis ({name}) ...", flush=True)
        report["synthesis"][name] = sy = bench_synthesis(args.synth_trials, args.seed, name)
        print(f"  {sy['ms_per_trial_whole']:.1f} ms per 4 s 12-channel trial: {sy['realtime_factor_whole']:.0f}x real "
              f"time (target {sy['target_realtime_factor']:.0f}x; CPU time {sy['realtime_factor_cpu']:.0f}x); "
              f"streamed in 50-sample chunks "
              f"{sy['realtime_factor_streamed_50']:.0f}x; MVC recordings {sy['mvc_realtime_factor']:.0f}x")
    report["synthesis"]["motor_units_vs_noise_time"] = (report["synthesis"]["motor_units"]["ms_per_trial_whole"]
                                                       / report["synthesis"]["noise"]["ms_per_trial_whole"])


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--json", metavar="FILE", required=True, help="write the measurements here")
    p.add_argument("--seed", type=int, default=0, help="seed of the synthetic signals (default 0)")
    p.add_argument("--feature-seconds", type=float, default=120.0, help="recording length for (1) (default 120 s)")
    p.add_argument("--trials-per-label", type=int, default=20,
                   help="training trials per grasp label for the latency model (default 20: ~30k windows, "
                        "about one subject's training set in the paper)")
    p.add_argument("--latency-steps", type=int, default=2000, help="32 ms steps timed in (2) (default 2000)")
    p.add_argument("--ggs-trials", type=int, default=10, help="trials timed in (3) (default 10)")
    p.add_argument("--reference-trials", type=int, default=2,
                   help="of those, compared with the published GGS (slow: seconds each; default 2)")
    p.add_argument("--lam", type=float, default=DEFAULT_LAMBDA, help=f"GGS lambda (default {DEFAULT_LAMBDA})")
    p.add_argument("--label-noise", type=float, default=0.3,
                   help="fraction of training windows relabelled at random, so the forests grow to a "
                        "realistic size (default 0.3)")
    p.add_argument("--max-depth", type=int, default=None, help="forest depth bound (paper: none)")
    p.add_argument("--synth-trials", type=int, default=20, help="trials timed in (4) (default 20)")
    p.add_argument("--synthesis-only", action="store_true", help="measure only (4), the EMG generator")
    p.add_argument("--quick", action="store_true", help="tiny sizes, for a smoke test of this script")
    return p


def main(argv: Optional[List[str]] = None) -> int:
    args = build_parser().parse_args(argv)
    if args.quick:
        args.feature_seconds, args.trials_per_label, args.latency_steps = 8.0, 1, 60
        args.ggs_trials, args.reference_trials = 2, min(args.reference_trials, 1)
        args.synth_trials = 2
    try:
        from threadpoolctl import threadpool_limits

        threadpool_limits(1)
    except ImportError:  # the environment variables above already ask for one thread
        pass
    rng = np.random.default_rng(args.seed)
    mvc = mvc_reference([noise(rng, 3000, CFG.n_channels) * 1.5e-4], CFG)
    report: Dict = {
        "machine": {"python": platform.python_version(), "processor": platform.processor() or platform.machine(),
                    "cpu_count": os.cpu_count(), "threads": 1,
                    "loadavg_at_start": list(os.getloadavg()) if hasattr(os, "getloadavg") else None},
        "versions": package_versions(),
        "settings": vars(args),
    }
    if args.synthesis_only:
        _synthesis(report, args)
        write_json(args.json, report)
        print(f"wrote {args.json}")
        return 0
    print("features ...", flush=True)
    report["features"] = f = bench_features(rng, args.feature_seconds, mvc)
    print(f"  vectorised {f['vectorised_windows_per_s']:.0f} windows/s ({f['vectorised_features_per_s']:.3g} features/s), "
          f"naive {f['naive_windows_per_s']:.0f} windows/s: {f['speedup']:.1f}x; values equal: {f['values_equal']} "
          f"(max diff {f['max_abs_diff']:.1e})")
    print("training the latency model ...", flush=True)
    model, fit_s, n_windows = train_model(rng, args.trials_per_label, mvc, ForestParams(max_depth=args.max_depth),
                                          args.label_noise)
    nodes = model.n_nodes()
    depth = max(e.tree_.max_depth for e in model.gesture.estimators_ + model.phase.estimators_)
    report["model"] = {"n_training_windows": n_windows, "label_noise": args.label_noise, "fit_s_both_forests": fit_s,
                       "n_tree_nodes": nodes, "mean_nodes_per_tree": {k: v / model.params.n_estimators for k, v in nodes.items()},
                       "max_tree_depth": depth}
    with tempfile.TemporaryDirectory() as tmp:
        report["model"]["file_mb_compressed"] = save_model(model, Path(tmp) / "m.skops").stat().st_size / 1e6
    print(f"  {n_windows} windows, fit {fit_s:.1f} s, nodes per tree: gesture "
          f"{nodes['gesture'] / model.params.n_estimators:.0f}, phase {nodes['phase'] / model.params.n_estimators:.0f}, "
          f"max depth {depth}; skops file {report['model']['file_mb_compressed']:.1f} MB")
    print("decode latency ...", flush=True)
    report["latency"] = lat = bench_latency(rng, model, args.latency_steps)
    full = lat["features_and_both_classifiers"]
    print(f"  per 32 ms step (features + both classifiers): p50 {full['p50_ms']:.3f} ms, p99 {full['p99_ms']:.3f} ms "
          f"(target 2 ms); features only p50 {lat['features_only']['p50_ms']:.3f} ms; "
          f"sklearn predict_proba x2 p50 {lat['sklearn_predict_proba_both_one_sample']['p50_ms']:.2f} ms")
    print("GGS ...", flush=True)
    report["ggs"] = g = bench_ggs(rng, args.ggs_trials, args.reference_trials, args.lam)
    print(f"  {g['ms_per_trial']['median']:.1f} ms per 6250x12 trial (median of {g['ms_per_trial']['n']}, "
          f"max {g['ms_per_trial']['max']:.1f}); error vs true boundaries median "
          f"{g['error_vs_true_boundaries_ms']['median']:.1f} ms")
    if "reference" in g:
        r = g["reference"]
        print(f"  vs published GGS on {r['n_trials']} trial(s): max difference {r['max_breakpoint_difference_samples']} "
              f"samples; reference takes {r['reference_s_per_trial']:.1f} s per trial")
    _synthesis(report, args)
    write_json(args.json, report)
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
