#!/usr/bin/env python3
"""Run the protocol closed loop: decoded intent drives the simulated prosthesis, trial after trial.

  scripts/run_protocol.py --preset quick --out out/demo           # make demo: 1 subject, 13 objects
  scripts/run_protocol.py --preset paper --out out/protocol_paper  # 5 subjects x 54 objects x 2 sessions

For every subject: synthetic EMG of the training trials (the protocol's 4/2 split) -> GGS
annotation -> EMG gesture and motion-phase forests; the committed detector
(assets/models/detector.pt) for vision; reliability exponents of the fusion rules fitted on
held-out decodes of training trials.  Then every test trial runs closed loop with the decoder
policy (EMG + gaze + detector + fusion + controller, fed only what a real rig records), the
oracle-label policy (true label, decoded timing) and the ground-truth-timing policy (true label
at true onsets), and the hand physically grasps, carries and places the object, or fails to.

Writes into OUT (atomically): report.json (schema in envs/report.py), report.md, trials.json,
accuracy_over_time.png, accuracy_per_phase.png, success_by_label.png, margins.png,
calibration.png, example_1.mp4 and example_2.mp4, trials/ (one stored result per test trial;
a rerun with the same options skips finished trials, so an interrupted run resumes) and cache/
(EMG recordings and models, reused when made by the same code, configuration and seed).
Same options and seed give the same report (wall times aside) for any --workers and backend.

On Ray (the [dist] extra) instead of local processes: one actor per worker, each holding its
detector, scene and renderer; a task per test trial (a worker keeps to one object while it can);
results stored as they arrive; an actor that dies is replaced and its job run again (3 tries).

  scripts/run_protocol.py --preset quick --out out/q --ray local      # a private Ray on this machine
  ray start --head --num-cpus 8                                       # or a cluster (README: Ray)
  scripts/run_protocol.py --preset paper --out /shared/paper --ray auto

A run killed at any point (the driver or a worker, SIGKILL included) and started again with the
same options resumes from the stored trials and writes the same report.

Recorded sessions instead of the generators (--replay): export or import sessions into one
folder (one file per subject and session), then

  scripts/export_session.py --synthetic --subject 0 --session cw --objects die soda_can --to npz --out S/s0_cw.npz
  scripts/run_protocol.py --replay S --out out/replay

The recorded EMG and gaze feed the decoders, their training trials train them, and the
simulated arm follows each trial's recorded phase events (envs/replay.py).
"""

from __future__ import annotations

import argparse
import sys

import _common  # noqa: F401  (paths, headless GL)


def parse_args(argv=None) -> argparse.Namespace:
    from envs.protocol_run import PRESETS
    from intent.fusion import RULES

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--preset", choices=sorted(PRESETS), default="quick",
                   help="run size: tiny (2 objects, 1 session: for tests), quick (1 subject, one object per grasp "
                        "label, both sessions: the demo), paper (5 subjects, 54 objects; default %(default)s)")
    p.add_argument("--out", required=True, help="output folder (created; reruns resume in it)")
    p.add_argument("--subjects", type=int, default=None, help="number of synthetic subjects (default: the preset's)")
    p.add_argument("--objects", nargs="+", default=None, help="catalog object names (default: the preset's)")
    p.add_argument("--sessions", nargs="+", default=None, choices=["cw", "ccw"], help="sessions (default: both)")
    p.add_argument("--fusion", nargs="+", default=None, choices=list(RULES),
                   help="fusion rule(s) that drive the hand; each runs every test trial closed loop (all rules are "
                        "logged and scored for accuracy either way; default paper_smoothed)")
    p.add_argument("--workers", type=int, default=None,
                   help="worker processes (default 2), or Ray actors with --ray (default: one per CPU of the "
                        "cluster; --ray local: one per CPU of this machine)")
    p.add_argument("--ray", metavar="ADDRESS", default=None,
                   help="run the workers as Ray actors: 'local' starts a private Ray instance on this machine "
                        "(no dashboard, 256 MB object store), 'auto' joins the cluster `ray start` runs here (or "
                        "RAY_ADDRESS), HOST:PORT or ray://HOST:PORT one elsewhere; every node needs this package "
                        "and OUT on a shared file system at the same path (default: local processes)")
    p.add_argument("--seed", type=int, default=0, help="seed of subjects, trials, signals and models (default 0)")
    p.add_argument("--emg-preset", default="default", help="synthetic EMG preset (sim.emg.PRESETS; default default)")
    p.add_argument("--vision-every", type=int, default=2,
                   help="a head-camera frame every N control steps of 32 ms (default 2: 15.6 Hz)")
    p.add_argument("--selection", choices=["paper", "thresholded"], default="paper",
                   help="gaze selection feeding fusion: the box nearest the gaze at any distance (paper) or none "
                        "beyond 4 deg (thresholded); both are reported (default paper)")
    p.add_argument("--grip-wait", type=float, default=0.0, metavar="S",
                   help="the person waits up to S seconds at the object for the grip to settle before lifting "
                        "(default 0: the arm lifts on schedule, so a late close fails)")
    p.add_argument("--adapt-timing", action="store_true",
                   help="scale the controller's close gate to each subject's median GGS reach duration (default: "
                        "the fixed gate of envs/controller.py; GGS mis-segments some subjects)")
    p.add_argument("--replay", metavar="SESSION_DIR", default=None,
                   help="drive the run with recorded sessions (a folder of session files from export_session.py / "
                        "import_session.py): subjects, objects and sessions come from them, decoders train on their "
                        "training trials, the arm follows their phase events")
    p.add_argument("--artifact", action="append", default=[], metavar="NAME=LEVEL",
                   help="a controlled artifact in the test trials, repeatable (envs/artifacts.py): "
                        "electrode_shift (cm), fatigue, motion_artifacts, emg_noise (uV), dead_channel (0..1), "
                        "lighting (0..1), occlusion (0..1 of the target's width), gaze_noise (deg), "
                        "gaze_dropout (per min), calibration_drift; 0 = off")
    p.add_argument("--artifacts-in-training", action="store_true",
                   help="the artifacts in the training trials too (default: decoders train on clean trials)")
    p.add_argument("--detector", default=None, help="detector checkpoint (default assets/models/detector.pt)")
    p.add_argument("--examples", type=int, default=2, help="example-trial videos to write (default 2)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    from envs.artifacts import parse_artifact
    from envs.backends import WorkerCrashError, WorkerSetupError
    from envs.protocol_run import RunConfig, run_protocol
    from envs.report import COLUMNS

    try:
        artifacts = dict(parse_artifact(a) for a in args.artifact)
    except ValueError as e:
        print(f"run_protocol: error: {e}", file=sys.stderr)
        return 2
    cfg = RunConfig(preset=args.preset, out=args.out, subjects=args.subjects,
                    objects=tuple(args.objects) if args.objects else None,
                    sessions=tuple(args.sessions) if args.sessions else None,
                    fusion=tuple(args.fusion) if args.fusion else None, seed=args.seed,
                    workers=args.workers if args.workers is not None else (0 if args.ray else 2), ray=args.ray,
                    emg_preset=args.emg_preset, vision_every=args.vision_every, selection=args.selection,
                    grip_wait_s=args.grip_wait, adapt_timing=args.adapt_timing, detector=args.detector, examples=args.examples,
                    progress=not args.no_progress, replay=args.replay, artifacts=artifacts,
                    artifacts_in_training=args.artifacts_in_training)
    try:
        report = run_protocol(cfg)
    except (ValueError, OSError, ImportError, ConnectionError, WorkerCrashError, WorkerSetupError) as e:
        # bad options or input files, an --out that cannot be created, no cluster, a failed worker
        print(f"run_protocol: error: {e}", file=sys.stderr)
        return 2
    acc = report["accuracy_per_phase"]
    print("\naccuracy per phase (%)      " + " ".join(f"{c:>9}" for c in COLUMNS))
    for m, row in acc.items():
        print(f"  {m:24s} " + " ".join(f"{100 * row[c]:9.1f}" if row[c] is not None else f"{'-':>9}" for c in COLUMNS))
    print("\nclosed loop (success, median margin ms):")
    for v, s in report["closed_loop"]["by_policy"].items():
        if v != "decoder" and s:
            m = s["actuation_margin_ms"]["median"]
            print(f"  {v:24s} {100 * s['success_rate']:5.1f}% of {s['n']}   margin {m:.0f}" if m is not None else
                  f"  {v:24s} {100 * s['success_rate']:5.1f}% of {s['n']}")
    print(f"\nwrote {args.out}/report.md, report.json and figures ({report['timing']['stages_s']['total_s']:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
