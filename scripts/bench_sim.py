#!/usr/bin/env python3
"""Speed of the simulation core, with ratios against the project's targets measured in the same run.

Measured (one object scene, hand on the mocap-welded arm, physics dt 2 ms):
  construct     Scene construction (PyMJCF composition + compile) and Renderer creation (GL context)
  reset         Scene.reset + place (+ colours), and sim.trial.start_trial (adds mj_forward)
  physics       bare mj_step of the scene (controls frozen) with the object on the table and with
                the object held in the closed hand, and the full trial loop sim.trial.run_trial
                (mocap trajectory, hand firmware, contact checks) over --trials oracle trials;
                target >= 10,000 steps/s (20x real time)
  render        ms per frame (p50, p90) at each --widths for RGB, depth and segmentation
                separately (16:9, states sampled from a trial, updateScene included), plus RGB
                with one shadow-casting light at the first width (what shadows would cost)
  closed_loop   run_trial with one RGB render at the first width every 16 physics steps
                (a 32 ms control step); target >= 2x real time

By default the process is pinned to one CPU and Mesa's llvmpipe rasteriser to one thread
(--cpus 1) because the targets are per core; --cpus 0 leaves both alone.  Timings are
wall-clock; rates are medians over chunks or trials (the best is kept too), but on a shared
machine they still vary by 2x between runs: run on an idle machine.  Prints the ratios and
writes --json (config, package versions, GL renderer, all numbers).
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import _common  # noqa: F401  (sets up paths and the GL backend)
from intent.fileio import run_metadata, write_json

TARGET_STEPS_PER_S = 10_000.0  # 20x real time at 2 ms steps
TARGET_CLOSED_LOOP_RT = 2.0  # x real time, 16 steps + one 128 px frame per 32 ms


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--json", required=True, help="output JSON file")
    p.add_argument("--object", default=None, help="catalog object of the scene (default: the first in the catalog)")
    p.add_argument("--trials", type=int, default=5,
                   help="trials for the full trial loop and the closed loop (default 5)")
    p.add_argument("--steps", type=int, default=5000, help="bare mj_step steps (default 5000)")
    p.add_argument("--frames", type=int, default=60, help="frames per render measurement (default 60)")
    p.add_argument("--widths", type=int, nargs="+", default=[128, 224, 320],
                   help="render widths in px, height = width * 9/16; the first is used in the closed loop "
                        "(default 128 224 320)")
    p.add_argument("--resets", type=int, default=200, help="reset repetitions (default 200)")
    p.add_argument("--cpus", type=int, default=1,
                   help="pin to this many CPUs and run llvmpipe with as many threads (0: leave alone; default 1)")
    p.add_argument("--seed", type=int, default=0, help="seed of the subject and trial noise (default 0)")
    return p.parse_args(argv)


def pin(cpus: int) -> list:
    if cpus <= 0:
        return sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else []
    os.environ.setdefault("LP_NUM_THREADS", str(cpus))  # read when Mesa creates the context
    if hasattr(os, "sched_setaffinity"):
        allowed = sorted(os.sched_getaffinity(0))
        os.sched_setaffinity(0, allowed[:cpus])
        return allowed[:cpus]
    return []


def pct(ms: list) -> dict:
    import numpy as np

    a = np.asarray(ms)
    return {"p50_ms": round(float(np.percentile(a, 50)), 3), "p90_ms": round(float(np.percentile(a, 90)), 3),
            "mean_ms": round(float(a.mean()), 3), "n": int(len(a))}


def gl_info() -> dict:
    try:
        from OpenGL import GL

        return {k: GL.glGetString(v).decode(errors="replace") for k, v in
                (("vendor", GL.GL_VENDOR), ("renderer", GL.GL_RENDERER), ("version", GL.GL_VERSION))}
    except Exception as e:  # diagnostic only
        return {"error": f"{type(e).__name__}: {e}"}


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.trials < 1 or args.frames < 2 or args.steps < 1 or args.resets < 1 or not args.widths:
        raise SystemExit("bench_sim: --trials, --steps, --resets must be >= 1, --frames >= 2, --widths non-empty")
    cpus = pin(args.cpus)
    import mujoco
    import numpy as np

    from sim import protocol
    from sim.catalog import Catalog
    from sim.protocol import Subject
    from sim.render import Renderer
    from sim.scene import Scene
    from sim.trial import oracle_commands, run_trial, setup_trial, start_trial

    catalog = Catalog()
    spec = catalog[args.object] if args.object else catalog.objects[0]
    subject = Subject.from_seed(args.seed, 0)
    res: dict = {}
    log = lambda s: print(s, flush=True)  # noqa: E731

    # --- construction
    t = []
    for _ in range(3):
        t0 = time.perf_counter()
        scene = Scene([spec])
        t.append(time.perf_counter() - t0)
    r_t = []
    renderer = None
    for _ in range(2):
        if renderer is not None:
            renderer.close()
        t0 = time.perf_counter()
        renderer = Renderer(scene, width=args.widths[0])
        r_t.append(time.perf_counter() - t0)
    res["construct"] = {"scene_s": [round(x, 4) for x in t], "renderer_s": [round(x, 4) for x in r_t]}
    res["gl"] = gl_info()
    log(f"scene construction {t[0] * 1e3:.0f} ms first, {np.median(t) * 1e3:.0f} ms median of 3; "
        f"renderer {r_t[0] * 1e3:.0f} ms first, "
        f"{r_t[1] * 1e3:.0f} ms again  [GL: {res['gl'].get('renderer', res['gl'])}]")

    # --- reset
    setups = [setup_trial(scene.preshapes, spec, "cw", k % protocol.TRIALS_PER_OBJECT, subject, args.seed)
              for k in range(max(args.trials, 1))]
    s0 = setups[0]
    t0 = time.perf_counter()
    for _ in range(args.resets):
        scene.reset()
        scene.place(spec.name, s0.object_xy, s0.object_yaw)
        scene.set_colors(spec.name, *s0.colors)
    reset_ms = (time.perf_counter() - t0) / args.resets * 1e3
    t0 = time.perf_counter()
    for _ in range(args.resets):
        start_trial(scene, s0)
    start_ms = (time.perf_counter() - t0) / args.resets * 1e3
    res["reset"] = {"reset_place_ms": round(reset_ms, 4), "start_trial_ms": round(start_ms, 4)}
    log(f"reset + place {reset_ms:.3f} ms; start_trial (+ mj_forward) {start_ms:.3f} ms")

    # --- physics
    m, d = scene.model, scene.data
    dt = m.opt.timestep
    states = []  # (qpos, qvel, mocap pos, mocap quat) snapshots for the render measurements
    snap_every = s0.motion.n // 25
    k_hold = s0.motion.step_of("lift_onset") + int(round(0.3 / dt))
    hold = {}

    def snap(k: int) -> None:
        if k % snap_every == 0:
            states.append((d.qpos.copy(), d.qvel.copy(), d.mocap_pos.copy(), d.mocap_quat.copy()))
        if k == k_hold:
            hold["state"] = mujoco.MjData(m)
            mujoco.mj_copyData(hold["state"], m, d)

    run_trial(scene, s0, oracle_commands(s0.motion, spec.label), on_step=snap)  # untimed: states, warm-up

    def bare_rate(src: "mujoco.MjData") -> tuple:
        """mj_step of a copy of ``src`` (controls and mocap frozen), in 5 chunks: median, best, contacts."""
        dd = mujoco.MjData(m)
        mujoco.mj_copyData(dd, m, src)
        chunk = max(1, args.steps // 5)
        rates = []
        for _ in range(5):
            t0 = time.perf_counter()
            for _ in range(chunk):
                mujoco.mj_step(m, dd)
            rates.append(chunk / (time.perf_counter() - t0))
        return float(np.median(rates)), float(max(rates)), int(dd.ncon)

    start_trial(scene, s0)
    for _ in range(200):  # settle the object on the table
        mujoco.mj_step(m, d)
    bare, bare_best, ncon = bare_rate(d)
    held, held_best, ncon_held = bare_rate(hold["state"])
    outcomes, rates = [], []
    for s in setups:
        t0 = time.perf_counter()
        out, _ = run_trial(scene, s, oracle_commands(s.motion, spec.label))
        rates.append(s.motion.n / (time.perf_counter() - t0))
        outcomes.append(out.reason)
    loop, loop_best = float(np.median(rates)), float(max(rates))
    res["physics"] = {
        "dt": dt,
        "bare_mj_step_per_s": round(bare, 1), "bare_best_per_s": round(bare_best, 1), "bare_contacts": ncon,
        "bare_holding_per_s": round(held, 1), "bare_holding_best_per_s": round(held_best, 1),
        "bare_holding_contacts": ncon_held,
        "trial_loop_steps_per_s": round(loop, 1), "trial_loop_best_per_s": round(loop_best, 1),
        "trial_loop_per_trial": [round(r, 1) for r in rates], "trial_loop_realtime_x": round(loop * dt, 2),
        "trials": len(setups), "outcomes": outcomes,
        "target_steps_per_s": TARGET_STEPS_PER_S, "ratio_to_target": round(loop / TARGET_STEPS_PER_S, 3),
        "bare_ratio_to_target": round(bare / TARGET_STEPS_PER_S, 3),
    }
    log(f"bare mj_step {bare:,.0f} steps/s (best {bare_best:,.0f}; {bare * dt:.0f}x real time; object on the "
        f"table, {ncon} contacts); holding the object {held:,.0f} (best {held_best:,.0f}; {ncon_held} contacts)")
    log(f"run_trial loop {loop:,.0f} steps/s median of {len(setups)} trials (best {loop_best:,.0f}; "
        f"{loop * dt:.1f}x real time) {outcomes}")
    log(f"  physics target >= {TARGET_STEPS_PER_S:,.0f} steps/s (20x real time): ratio {loop / TARGET_STEPS_PER_S:.2f} "
        f"(bare mj_step {bare / TARGET_STEPS_PER_S:.2f}, holding {held / TARGET_STEPS_PER_S:.2f})")

    # --- render
    def set_state(st) -> None:
        d.qpos[:], d.qvel[:], d.mocap_pos[:], d.mocap_quat[:] = st
        mujoco.mj_forward(m, d)

    def time_frames(r: Renderer, kind: str) -> list:
        ms = []
        for i in range(args.frames + 1):
            set_state(states[i % len(states)])
            t1 = time.perf_counter()
            r.render(rgb=kind == "rgb", depth=kind == "depth", segmentation=kind == "segmentation")
            if i:  # the first frame warms caches
                ms.append((time.perf_counter() - t1) * 1e3)
        return ms

    res["render"] = {}
    for w in args.widths:
        renderer.resize(w)
        row = {"width": renderer.width, "height": renderer.height}
        for kind in ("rgb", "depth", "segmentation"):
            row[kind] = pct(time_frames(renderer, kind))
        res["render"][str(w)] = row
        log(f"render {renderer.width}x{renderer.height}: " + ", ".join(
            f"{k} p50 {row[k]['p50_ms']:.2f} / p90 {row[k]['p90_ms']:.2f} ms"
            for k in ("rgb", "depth", "segmentation")))
    # what one shadow-casting light would cost (shadows are off by default)
    renderer.resize(args.widths[0])
    cast = m.light_castshadow.copy()
    shadow_r = Renderer(scene, width=args.widths[0], shadows=True)
    try:
        m.light_castshadow[0] = 1
        shadow = pct(time_frames(shadow_r, "rgb"))
    finally:
        m.light_castshadow[:] = cast
        shadow_r.close()
    res["render"]["shadow_one_light_rgb"] = dict(width=args.widths[0], **shadow)
    log(f"  with one shadow-casting light at {args.widths[0]} px: rgb p50 {shadow['p50_ms']:.2f} ms")

    # --- closed loop: 16 physics steps + one frame per 32 ms control step
    steps_per_ctrl = int(round(protocol.CONTROL_DT / dt))
    renderer.resize(args.widths[0])
    frames = [0]

    def control(k: int) -> None:
        if k % steps_per_ctrl == 0:
            renderer.render(rgb=True)
            frames[0] += 1

    rts = []
    for s in setups:
        frames[0] = 0
        t0 = time.perf_counter()
        run_trial(scene, s, oracle_commands(s.motion, spec.label), on_step=control)
        rts.append(s.motion.n * dt / (time.perf_counter() - t0))
    rt, rt_best = float(np.median(rts)), float(max(rts))
    ctrl_rate = rt / protocol.CONTROL_DT
    res["closed_loop"] = {
        "render_width": renderer.width, "physics_steps_per_control": steps_per_ctrl,
        "frames_per_trial": frames[0], "control_steps_per_s": round(ctrl_rate, 1),
        "realtime_x": round(rt, 2), "best_realtime_x": round(rt_best, 2),
        "per_trial_realtime_x": [round(x, 2) for x in rts],
        "target_realtime_x": TARGET_CLOSED_LOOP_RT, "ratio_to_target": round(rt / TARGET_CLOSED_LOOP_RT, 3),
    }
    log(f"closed loop ({steps_per_ctrl} steps + one {renderer.width} px frame per control step): "
        f"{ctrl_rate:.0f} control steps/s = {rt:.2f}x real time (median of {len(rts)} trials, best {rt_best:.2f}x); "
        f"target >= {TARGET_CLOSED_LOOP_RT}x: ratio {rt / TARGET_CLOSED_LOOP_RT:.2f}")
    renderer.close()

    config = dict(object=spec.name, trials=args.trials, steps=args.steps, frames=args.frames, widths=args.widths,
                  resets=args.resets, cpus=cpus, lp_num_threads=os.environ.get("LP_NUM_THREADS"),
                  mujoco_gl=os.environ.get("MUJOCO_GL"), seed=args.seed)
    write_json(args.json, {"meta": run_metadata(args), "config": config, "results": res})
    log(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
