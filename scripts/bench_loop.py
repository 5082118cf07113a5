#!/usr/bin/env python3
"""Speed of the closed loop: the decoder policy (streaming EMG decoder, gaze selection, detector
on 480x270 head-camera frames at the vision rate, fusion, controller) driving the stepwise
physical trial, on one core, against the sum of its parts' floors measured in the same run
(envs/loop_bench.py lists the parts).

  scripts/bench_loop.py --json out/bench_loop.json

Prints and writes: control steps per second as a multiple of real time (target >= 2x), the
loop's ratio to the sum of its parts' floors (target >= 0.85), the decoder policy's latency per
step p50/p99, and the wall time of the paper preset on 2 workers: measured when --paper-report
names its report.json, else estimated from the per-step costs measured here.  The EMG model is
trained on the quick preset's training trials into --cache first (about 20 s, reused).
With --env (default on) it also times the Gymnasium environment on one core: steps per second
in the raw observation mode at the default RL image size (128x72, target >= 5x real time) and at
480x270, and in the intent mode; reset cost; and AsyncVectorEnv throughput on 1 and 2 spawned
workers (target: 2 workers >= 1.8x one; the workers may use every CPU).
With --throughput (default on) it runs the same closed-loop test trials (every policy of the
protocol run) on each backend the protocol run has -- 1 local worker (in-process), 2 local
worker processes, and 2 Ray actors on a local Ray instance with 2 CPUs (skipped when ray is not
installed) -- and prints trials per second and the ratios to the single worker (target: Ray on
2 CPUs >= 1.7x), with start-up included and in the steady state, and the load average.
Timings are wall-clock; run on an idle machine.
"""

from __future__ import annotations

import argparse
import os
import sys

import _common  # noqa: F401  (paths, headless GL)
from intent.fileio import run_metadata, write_json

TARGET_RT = 2.0
TARGET_FLOOR_RATIO = 0.85
TARGET_PAPER_MIN = 60.0
TARGET_ENV_RT = 5.0
TARGET_VECTOR_SPEEDUP = 1.8
TARGET_RAY_SPEEDUP = 1.7


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--json", required=True, help="output JSON file")
    p.add_argument("--trials", type=int, default=4, help="test trials of the quick preset to time (default 4)")
    p.add_argument("--vision-every", type=int, default=2, help="a frame every N control steps (default 2: 15.6 Hz)")
    p.add_argument("--cache", default="out/bench_loop_cache", help="EMG data and model cache (default %(default)s)")
    p.add_argument("--detector", default=None, help="detector checkpoint (default assets/models/detector.pt)")
    p.add_argument("--paper-report", default=None, help="report.json of a paper-preset run: its measured wall time")
    p.add_argument("--cpus", type=int, default=1, help="pin to this many CPUs (0: leave alone; default 1)")
    p.add_argument("--no-env", action="store_true", help="skip the Gymnasium environment measurements")
    p.add_argument("--env-steps", type=int, default=500, help="environment steps per measurement (default 500)")
    p.add_argument("--no-throughput", action="store_true", help="skip the backends' throughput measurements")
    p.add_argument("--throughput-trials", type=int, default=12,
                   help="test trials per backend in the throughput measurement (default 12)")
    p.add_argument("--no-ray", action="store_true", help="throughput: leave Ray out")
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    paper_report = None
    if args.paper_report:  # read first: a bad path must not fail after minutes of measuring
        from intent.fileio import read_json

        try:
            paper_report = read_json(args.paper_report, ValueError, checked=None)
            paper_report["timing"]["stages_s"]["total_s"], paper_report["config"]["workers"]
        except (ValueError, KeyError, TypeError) as exc:
            why = exc if isinstance(exc, ValueError) else "not a protocol report.json (timing.stages_s.total_s, config.workers)"
            print(f"bench_loop: error: --paper-report: {why}", file=sys.stderr)
            return 2
    all_cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    vector = None
    if not args.no_env:
        # the vector-env workers are spawned before pinning, so they may use every CPU; each
        # renders with one llvmpipe thread (one env per core)
        os.environ.setdefault("LP_NUM_THREADS", "1")
        from envs import loop_bench as lb

        kw = dict(objects=["water_bottle", "die", "basket", "marker"], sessions=("cw",), worlds=4)
        vector = [lb.measure_vector(kw, w, steps=args.env_steps) for w in (1, 2)]
    throughput = None
    if not args.no_throughput:  # before pinning: the workers may use every CPU
        throughput = _throughput(args, log=lambda m: print(m, file=sys.stderr))
    if args.cpus > 0:
        os.environ.setdefault("LP_NUM_THREADS", str(args.cpus))
        if hasattr(os, "sched_setaffinity"):
            os.sched_setaffinity(0, sorted(os.sched_getaffinity(0))[: args.cpus])
    import torch

    torch.set_num_threads(max(1, args.cpus))
    from envs import loop_bench, protocol_run as pr

    cfg = pr.RunConfig(preset="quick", out=args.cache, cache=args.cache, workers=1, vision_every=args.vision_every,
                       detector=args.detector, progress=False).resolved()
    timing = {}
    paths, _ = pr.prepare_decoders(cfg, timing)
    res = loop_bench.measure(cfg, paths[0], args.trials, log=lambda m: print(m, file=sys.stderr))
    ref = res["reference_policies_ms_per_step"]
    est = loop_bench.paper_estimate(res["loop_ms_per_step"], ref["oracle_label"], ref["ground_truth_timing"])
    res["paper_preset"] = {"estimate": est}
    if paper_report is not None:
        rep = paper_report
        res["paper_preset"]["measured_total_min"] = rep["timing"]["stages_s"]["total_s"] / 60.0
        res["paper_preset"]["measured_workers"] = rep["config"]["workers"]
    paper_min = res["paper_preset"].get("measured_total_min", est["wall_min_closed_loop_estimate"])
    res["targets"] = {
        "real_time_factor": {"measured": res["loop_real_time_factor"], "target": TARGET_RT,
                             "ratio": res["loop_real_time_factor"] / TARGET_RT},
        "ratio_to_floor": {"measured": res["ratio_to_floor"], "target": TARGET_FLOOR_RATIO,
                           "ratio": res["ratio_to_floor"] / TARGET_FLOOR_RATIO},
        "paper_preset_min": {"measured": paper_min, "target": TARGET_PAPER_MIN,
                             "ratio": TARGET_PAPER_MIN / paper_min if paper_min else None,
                             "source": "measured" if "measured_total_min" in res["paper_preset"] else "estimate"},
    }
    if not args.no_env:
        kw = dict(objects=["water_bottle", "die", "basket", "marker"], sessions=("cw",), worlds=4)
        env_res = {
            "raw_default": loop_bench.measure_env({**kw}, steps=args.env_steps),
            "raw_480x270": loop_bench.measure_env({**kw, "image_size": (480, 270)}, steps=args.env_steps),
            "intent": loop_bench.measure_env({**kw, "obs_mode": "intent", "decoder_cache": args.cache + "/env"},
                                             steps=args.env_steps),
            "vector": vector, "vector_speedup_2_vs_1": vector[1]["env_steps_per_s"] / vector[0]["env_steps_per_s"],
            "vector_cpus": all_cpus,
        }
        res["env"] = env_res
        res["targets"]["env_real_time_factor_default_size"] = {
            "measured": env_res["raw_default"]["real_time_factor"], "target": TARGET_ENV_RT,
            "ratio": env_res["raw_default"]["real_time_factor"] / TARGET_ENV_RT}
        res["targets"]["vector_speedup"] = {"measured": env_res["vector_speedup_2_vs_1"], "target": TARGET_VECTOR_SPEEDUP,
                                            "ratio": env_res["vector_speedup_2_vs_1"] / TARGET_VECTOR_SPEEDUP}
    if throughput is not None:
        res["throughput"] = throughput
        ray_ratio = throughput.get("ratio_steady", {}).get("ray_2")
        if ray_ratio is not None:
            res["targets"]["ray_speedup"] = {"measured": ray_ratio, "target": TARGET_RAY_SPEEDUP,
                                             "ratio": ray_ratio / TARGET_RAY_SPEEDUP, "basis": "steady state"}
    res["metadata"] = run_metadata(args, cpus=sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None)
    write_json(args.json, res)
    f = res["floors_ms_per_step"]
    print(f"decoder-policy loop: {res['loop_ms_per_step']:.2f} ms per 32 ms step = {res['loop_real_time_factor']:.2f}x "
          f"real time (target {TARGET_RT}x: ratio {res['loop_real_time_factor'] / TARGET_RT:.2f}); vision "
          f"{res['vision_hz']:.1f} Hz at {cfg.image_size[0]}x{cfg.image_size[1]}")
    print("floors (ms/step): " + ", ".join(f"{k} {v:.2f}" for k, v in f.items())
          + f"; sum {res['floor_sum_ms_per_step']:.2f}")
    print(f"ratio to the floor sum {res['ratio_to_floor']:.2f} (target {TARGET_FLOOR_RATIO})")
    lat = res["policy_latency_ms"]
    print(f"decoder policy latency per step p50 {lat['p50']:.2f} ms, p99 {lat['p99']:.2f} ms")
    print("reference policies (ms/step): " + ", ".join(f"{k} {v:.2f}" for k, v in ref.items()))
    print(f"paper preset on 2 workers: {paper_min:.0f} min ({res['targets']['paper_preset_min']['source']}; "
          f"target {TARGET_PAPER_MIN:.0f} min)")
    if "env" in res:
        e = res["env"]
        for name in ("raw_default", "raw_480x270", "intent"):
            r = e[name]
            print(f"env {name:12s}: {r['ms_per_step']:.2f} ms/step = {r['real_time_factor']:.2f}x real time; "
                  f"reset p50 {r['reset_ms']['p50']:.1f} ms")
        print(f"env target (raw, 128x72): {TARGET_ENV_RT}x, ratio {e['raw_default']['real_time_factor'] / TARGET_ENV_RT:.2f}")
        print("AsyncVectorEnv: " + ", ".join(f"{v['workers']} worker(s) {v['env_steps_per_s']:.0f} steps/s"
                                             for v in e["vector"])
              + f"; 2 vs 1: {e['vector_speedup_2_vs_1']:.2f}x (target {TARGET_VECTOR_SPEEDUP}x)")
    if "throughput" in res:
        t = res["throughput"]
        print("closed-loop test trials per second (all policies; start-up included / steady state):")
        for k, r in t["runs"].items():
            steady = r["steady_trials_per_s"] or float("nan")
            print(f"  {k:8s} {r['trials_per_s']:.3f} / {steady:.3f}   ratio {t['ratio'][k]:.2f}x / "
                  f"{t.get('ratio_steady', {}).get(k, float('nan')):.2f}x   "
                  f"load {r['loadavg_1min_before']:.2f} -> {r['loadavg_1min_after']:.2f}")
        if "ray_speedup" in res["targets"]:
            print(f"Ray on 2 CPUs vs 1 worker (steady): {res['targets']['ray_speedup']['measured']:.2f}x "
                  f"(target {TARGET_RAY_SPEEDUP}x)")
    print(f"wrote {args.json}")
    return 0


def _throughput(args, log) -> dict:
    """Trials per second on 1 and 2 local workers and on Ray with 2 CPUs (envs.loop_bench)."""
    os.environ.setdefault("LP_NUM_THREADS", "1")  # one llvmpipe thread per worker, as the vector env
    from envs import backends, loop_bench, protocol_run as pr

    cfg = pr.RunConfig(preset="quick", out=args.cache, cache=args.cache, workers=1, vision_every=args.vision_every,
                       detector=args.detector, progress=False).resolved()
    paths, _ = pr.prepare_decoders(cfg, {})
    runs = {"local_1": backends.InProcess(), "local_2": backends.LocalProcesses(2)}
    try:
        import ray  # noqa: F401
        if not args.no_ray:
            runs["ray_2"] = backends.RayActors("local", 2)
    except ImportError:
        log("throughput: ray is not installed (pip install -e '.[dist]'): Ray left out")
    out = {"runs": {}, "cpus": sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None}
    for name, backend in runs.items():
        with backend:
            r = loop_bench.measure_throughput(cfg, paths[0], backend, args.throughput_trials)
        out["runs"][name] = r
        log(f"throughput {name}: {r['trials_per_s']:.3f} trials/s ({r['trials']} trials in {r['wall_s']:.1f} s), "
            f"steady {r['steady_trials_per_s'] or float('nan'):.3f}; load {r['loadavg_1min_before']:.2f} -> "
            f"{r['loadavg_1min_after']:.2f}")
    base = out["runs"]["local_1"]
    out["ratio"] = {k: r["trials_per_s"] / base["trials_per_s"] for k, r in out["runs"].items()}
    if base["steady_trials_per_s"]:
        out["ratio_steady"] = {k: r["steady_trials_per_s"] / base["steady_trials_per_s"]
                               for k, r in out["runs"].items() if r["steady_trials_per_s"]}
    return out


if __name__ == "__main__":
    sys.exit(main())
