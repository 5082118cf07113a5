"""Speed of the closed loop (``scripts/bench_loop.py``): the decoder-policy loop against the sum of
its parts' floors, measured in the same run on the same trials.

Parts, each timed alone per 32 ms control step:

* ``physics``      the stepper (16 physics steps, firmware, contact checks) with the true commands;
* ``render``       one head-camera RGB frame at the detector's size, per control step divided by
                   ``vision_every`` (frames every that many steps);
* ``detector``     detection + both gaze selections on those frames, likewise divided;
* ``emg_synth``    the person's EMG (50 samples of the synthetic 12-channel stream);
* ``emg_decode``   the streaming decoder: filter, envelope, 36 features, both forests;
* ``fusion``       all fusion rules and the controller for one decision (0 on the first steps,
                   before the first 320 ms window is full);
* ``trial_setup``  drawing the trial, its EMG stream and gaze trace, per control step.

The loop is ``envs.closed_loop.run_closed_loop`` with ``envs.policy.DecoderPolicy``, exactly as
the protocol run uses it.  ``ratio_to_floor`` = sum of the floors / the loop's time per step (1.0:
no overhead beyond the parts).  Real-time factor = 32 ms / the loop's time per step.
"""

from __future__ import annotations

import time
from typing import Any, Dict, List

import numpy as np

STEP_S = 0.032


def _ms(xs: List[float]) -> Dict[str, float]:
    a = 1000.0 * np.asarray(xs, float)
    return {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)), "mean": float(a.mean()),
            "n": int(len(a))}


def measure(cfg, model_path: str, n_trials: int = 4, log=print) -> Dict[str, Any]:
    """Time the loop and its parts on the first ``n_trials`` test trials of ``cfg`` (resolved)."""
    from envs import protocol_run as pr
    from envs.sensors import StepObservation, TrialSensors
    from envs.policy import GroundTruthTimingPolicy, TrialTruth
    from intent.emg.classifier import load_model
    from intent.emg.stream import StreamingDecoder
    from intent.fusion import Evidence
    from sim.protocol import Subject
    from sim.trial import TrialStepper, setup_trial

    pr._init_worker(*pr._initargs(cfg, {0: model_path}, {}))
    model = load_model(model_path)
    det = pr._W["detector"]
    keys = pr.test_keys(cfg)[:n_trials]
    res: Dict[str, Any] = {"trials": [f"{k.object_name} {k.session} t{k.trial}" for k in keys]}
    parts: Dict[str, List[float]] = {k: [] for k in ("physics", "render", "detector", "emg_synth", "emg_decode", "fusion",
                                                     "trial_setup")}
    loop_step: List[float] = []
    ref_step: Dict[str, List[float]] = {}
    policy_step: List[float] = []
    loop_total = 0.0
    loop_steps = 0
    frames = []
    for key in keys:
        world = pr._world(key.object_name, cfg.image_size)
        spec = world.scene.objects[key.object_name].spec
        setup = setup_trial(world.scene.preshapes, spec, key.session, key.trial, Subject.from_seed(cfg.seed, key.subject),
                            cfg.seed)
        # the loop itself (one warm-up trial first)
        for rep in range(2 if key is keys[0] else 1):
            t0 = time.perf_counter()
            r = pr.run_one(cfg, key, "decoder/" + cfg.fusion[0], model, det, None, world)
            dt = time.perf_counter() - t0
        n = len(r.step_latency_ms)
        for v in ("oracle_label", "ground_truth_timing"):
            t0 = time.perf_counter()
            pr.run_one(cfg, key, v, model, det, None, world)
            ref_step.setdefault(v, []).append((time.perf_counter() - t0) / n)
        loop_total += dt
        loop_steps += n
        loop_step.append(dt / n)
        policy_step += list(np.asarray(r.step_latency_ms) / 1000.0)
        # physics alone: the true commands, no sensors
        st = TrialStepper(world.scene, setup).start()
        gt = GroundTruthTimingPolicy()
        truth = TrialTruth(spec.label, st.motion)
        gt.reset(truth)
        c = 0
        snaps = []
        while not st.done:
            t0 = time.perf_counter()
            st.step()
            parts["physics"].append(time.perf_counter() - t0)
            if c % cfg.vision_every == 0 and len(snaps) < 40:
                snaps.append(world.scene.data.qpos.copy())
            obs = StepObservation(c, 0, st.k * 0.002, np.zeros((0, 12)), 1562.5, np.zeros(0), np.zeros((0, 2)),
                                  np.zeros(0), None, None, np.zeros(0), np.zeros(0, bool))
            st.schedule([(int(round(x.t / 0.002)), x.cmd, x.label) for x in gt.act(obs, truth)])
            c += 1
        st.finish()
        # render + detector on states of this trial
        import mujoco

        for q in snaps:
            world.scene.data.qpos[:] = q
            mujoco.mj_forward(world.scene.model, world.scene.data)
            t0 = time.perf_counter()
            img = world.renderer.render(rgb=True).rgb
            parts["render"].append((time.perf_counter() - t0) / cfg.vision_every)
            frames.append(img)
        pol = pr.make_policy("decoder/" + cfg.fusion[0], cfg, model, det, None)
        pol.reset()
        for img in frames[-len(snaps):]:
            obs = StepObservation(0, 0.0, 0.032, np.zeros((0, 12)), 1562.5, np.array([0.0]), np.array([[0.5, 0.5]]),
                                  np.array([1.0]), img, 0.032, np.zeros(0), np.zeros(0, bool))
            t0 = time.perf_counter()
            pol._see(obs)
            parts["detector"].append((time.perf_counter() - t0) / cfg.vision_every)
        # the trial's setup and the person's signals, then the EMG decoder and fusion on them
        t0 = time.perf_counter()
        setup2 = setup_trial(world.scene.preshapes, spec, key.session, key.trial,
                             Subject.from_seed(cfg.seed, key.subject), cfg.seed)
        st = TrialStepper(world.scene, setup2).start()
        sens = TrialSensors(st, pr._subject_emg(cfg, key.subject, cfg.levels(False)), world.gaze, None, cfg.vision_every,
                            pr._session_times(cfg)[(key.session, key.object_index, key.trial)])
        parts["trial_setup"].append((time.perf_counter() - t0) / n)
        dec = StreamingDecoder(model)
        rules = pol.rules
        for rule in rules.values():
            rule.reset()
        pol.controller.reset()
        for c in range(n):
            t0 = time.perf_counter()
            emg = sens._emg.read(50)
            t1 = time.perf_counter()
            out = dec.push(emg)
            t2 = time.perf_counter()
            parts["emg_synth"].append(t1 - t0)
            parts["emg_decode"].append(t2 - t1)
            if len(out):
                ev = Evidence(out.gesture_proba[-1], np.full(13, 1 / 13), False, (c + 1) * STEP_S)
                t3 = time.perf_counter()
                fused = {name: rule.update(ev) for name, rule in rules.items()}
                pol.controller.update((c + 1) * STEP_S, out.phase_proba[-1], fused[pol.drive])
                parts["fusion"].append(time.perf_counter() - t3)
            else:
                parts["fusion"].append(0.0)
        log(f"{key.object_name} {key.session} t{key.trial}: loop {1000 * dt / n:.2f} ms/step ({n} steps)")
    floors = {k: float(np.mean(v)) * 1000.0 for k, v in parts.items()}
    per_step_loop = 1000.0 * loop_total / loop_steps
    floor_sum = float(sum(floors.values()))
    res.update({
        "vision_every": cfg.vision_every, "vision_hz": 1.0 / (STEP_S * cfg.vision_every),
        "image_size": list(cfg.image_size),
        "loop_ms_per_step": per_step_loop,
        "loop_real_time_factor": 1000.0 * STEP_S / per_step_loop,
        "floors_ms_per_step": floors,
        "floor_sum_ms_per_step": floor_sum,
        "ratio_to_floor": floor_sum / per_step_loop,
        "policy_latency_ms": _ms(policy_step),
        "reference_policies_ms_per_step": {v: 1000.0 * float(np.mean(x)) for v, x in ref_step.items()},
        "part_detail_ms": {k: _ms(v) for k, v in parts.items()},
    })
    pr._close_worlds()
    return res


def paper_estimate(loop_ms_per_step: float, oracle_ms: float, gt_ms: float, workers: int = 2) -> Dict[str, Any]:
    """Wall time of the paper preset from per-step costs (test trials with the three policies
    plus one calibration trial per object, session and subject, decoder-speed)."""
    from sim import protocol

    subjects, objects, sessions = 5, 54, 2
    test = subjects * objects * sessions * protocol.TEST_TRIALS
    calib = subjects * objects * sessions
    steps = 125
    cpu_s = steps * (test * (loop_ms_per_step + oracle_ms + gt_ms) + calib * loop_ms_per_step) / 1000.0
    return {"test_trials": test, "calibration_trials": calib, "cpu_s_closed_loop": cpu_s,
            "wall_min_closed_loop_estimate": cpu_s / workers / 60.0, "workers": workers}


def measure_env(env_kwargs: Dict[str, Any], steps: int = 500, resets: int = 10, seed: int = 0) -> Dict[str, Any]:
    """Steps per second of one ``ProstheticGraspEnv`` (random discrete actions, autoreset) and
    its reset cost, after one warm-up episode."""
    from envs.gym_env import ProstheticGraspEnv

    env = ProstheticGraspEnv(**env_kwargs)
    rng = np.random.default_rng(seed)

    def act():
        if env.action_mode == "discrete":
            return np.array([rng.integers(14), rng.integers(4)])
        return rng.uniform(-1, 1, 8).astype(np.float32)

    env.reset(seed=seed)
    done = False
    while not done:  # warm-up: worlds, renderer, decoders
        _, _, done, _, _ = env.step(act())
    step_t: List[float] = []
    env.reset(seed=seed + 1)
    for _ in range(steps):
        t0 = time.perf_counter()
        _, _, done, _, _ = env.step(act())
        step_t.append(time.perf_counter() - t0)
        if done:
            env.reset()
    reset_t = []
    for i in range(resets):
        t0 = time.perf_counter()
        env.reset(seed=seed + 100 + i)
        reset_t.append(time.perf_counter() - t0)
    env.close()
    per = float(np.mean(step_t))
    return {"ms_per_step": 1000.0 * per, "steps_per_s": 1.0 / per, "real_time_factor": STEP_S / per,
            "step_ms": _ms(step_t), "reset_ms": _ms(reset_t), "kwargs": {k: v for k, v in env_kwargs.items()}}


def _vector_env_fn(kwargs):
    def make():
        import gymnasium as gym

        import envs

        return gym.make(envs.ENV_ID, **kwargs)
    return make


def measure_vector(env_kwargs: Dict[str, Any], workers: int, steps: int = 300, seed: int = 0) -> Dict[str, Any]:
    """Environment steps per second (summed over the workers) of an ``AsyncVectorEnv`` with
    ``workers`` spawned processes."""
    import gymnasium as gym

    vec = gym.vector.AsyncVectorEnv([_vector_env_fn(env_kwargs) for _ in range(workers)], context="spawn")
    try:
        rng = np.random.default_rng(seed)
        vec.reset(seed=[seed + i for i in range(workers)])
        for _ in range(140):  # warm-up past the first episode
            vec.step(np.stack([[rng.integers(14), rng.integers(4)] for _ in range(workers)]))
        t0 = time.perf_counter()
        for _ in range(steps):
            vec.step(np.stack([[rng.integers(14), rng.integers(4)] for _ in range(workers)]))
        dt = time.perf_counter() - t0
    finally:
        vec.close()
    return {"workers": workers, "env_steps_per_s": workers * steps / dt, "real_time_factor": workers * steps * STEP_S / dt}


def measure_throughput(cfg, model_path: str, backend, n_trials: int = 12) -> Dict[str, Any]:
    """Closed-loop test trials per second of one backend (``envs.backends``): the first
    ``n_trials`` test trials of ``cfg`` (resolved), each with every policy of the protocol run,
    as the protocol run hands them out (one job per trial, grouped by subject and object).

    ``trials_per_s``: all trials over the whole wall time, worker start-up included;
    ``steady_trials_per_s``: the trials after each worker's first, over the time from the last
    of those first results to the last result (start-up and first-trial warm-up excluded: what
    a long run sees).  The load average (1 min) before and after is recorded: the machine may be
    shared."""
    import os

    from envs import protocol_run as pr

    keys = pr.test_keys(cfg)[:n_trials]
    jobs = [([k], pr.policy_names(cfg)) for k in keys]
    groups = [(k.subject, k.object_name) for k in keys]
    load0 = os.getloadavg()[0]
    t0 = time.perf_counter()
    arrivals: List[float] = []
    for _ in backend.map(pr._init_worker, pr._initargs(cfg, {0: model_path}, {}), pr._test_job, jobs, groups=groups):
        arrivals.append(time.perf_counter() - t0)
    wall = time.perf_counter() - t0
    workers = min(backend.workers, len(jobs))
    first = arrivals[workers - 1] if len(arrivals) > workers else None
    steady = (len(arrivals) - workers) / (arrivals[-1] - first) if first is not None and arrivals[-1] > first else None
    return {"backend": backend.describe(), "trials": len(jobs), "wall_s": wall, "trials_per_s": len(jobs) / wall,
            "first_result_s": arrivals[0], "steady_trials_per_s": steady, "workers_replaced": backend.replaced,
            "loadavg_1min_before": load0, "loadavg_1min_after": os.getloadavg()[0]}
