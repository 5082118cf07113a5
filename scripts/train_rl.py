#!/usr/bin/env python3
"""Train a prosthesis controller with PPO on the project's decoders, then score it on the test
trials beside the scripted decoder policy (needs the [rl] extra: pip install -e '.[rl]').

  scripts/train_rl.py --out out/rl --timesteps 20000

The environment is graspfusion/ProstheticGrasp-v0 in the `intent` observation mode (EMG gesture
and phase probabilities, vision evidence, fused probabilities every 32 ms) with discrete actions
(a preshape label and a hand command): the agent learns what to preshape and when to close and
open, on the protocol's training trials.  Evaluation runs every test trial of the same subjects,
objects and sessions with the PPO policy (deterministic) and with the scripted decoder policy of
scripts/run_protocol.py, scored by the protocol run's report code (envs/report.py).

Writes into OUT: learning_curve.png and learning_curve.json (episode return and success against
environment steps), ppo_policy.zip (Stable-Baselines3's format; load only files you made),
rl_report.json (success, margins, close timing and failure reasons of both policies), cache/
(the EMG decoders, trained on the training trials on first use).
"""

from __future__ import annotations

import argparse
import sys

import _common  # noqa: F401  (paths, headless GL)


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--timesteps", type=int, default=20000, help="PPO environment steps (default 20000: ~160 trials)")
    p.add_argument("--objects", nargs="+", default=None,
                   help="catalog objects (default: the first of each grasp label, 13 objects)")
    p.add_argument("--sessions", nargs="+", default=["cw", "ccw"], choices=["cw", "ccw"])
    p.add_argument("--subjects", type=int, default=1, help="synthetic subjects (default 1)")
    p.add_argument("--n-envs", type=int, default=2, help="environments in spawned processes (default 2)")
    p.add_argument("--seed", type=int, default=0, help="seed of the protocol and of PPO (default 0)")
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        import stable_baselines3  # noqa: F401
    except ImportError:
        print("train_rl: needs Stable-Baselines3: pip install -e '.[rl]'", file=sys.stderr)
        return 2
    from envs.rl_training import train_and_evaluate
    from intent.taxonomy import GRASP_LABELS
    from sim.catalog import Catalog

    cat = Catalog()
    objects = args.objects or [next(o.name for o in cat if o.label == lab) for lab in GRASP_LABELS]
    try:
        cat.select(objects)
    except KeyError as e:
        print(f"train_rl: --objects: {e.args[0]}", file=sys.stderr)
        return 2
    rep = train_and_evaluate(args.out, objects, args.sessions, args.subjects, args.seed, args.timesteps, args.n_envs)
    for v, s in rep["by_policy"].items():
        m = s["actuation_margin_ms"]["median"]
        print(f"{v:18s} success {100 * s['success_rate']:5.1f}% of {s['n']} test trials; margin median "
              + (f"{m:.0f} ms" if m is not None else "undefined") + f"; failures {s['failure_reasons']}")
    tr = rep["training"]
    print(f"training: {tr['episodes']} episodes, last 20: success {tr['last_20_success']}, return {tr['last_20_return']}; "
          f"{rep['times']['train_s']:.0f} s; wrote {args.out}/rl_report.json and learning_curve.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
