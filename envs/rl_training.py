"""Learning a prosthesis controller with PPO (Stable-Baselines3, extra ``[rl]``) on top of the
project's decoders, and scoring it on the test trials beside the scripted decoder policy with
the protocol run's report code (``scripts/train_rl.py``).

Training: ``ProstheticGraspEnv(obs_mode="intent", action_mode="discrete", split="train")`` in
``n_envs`` spawned processes; the agent sees EMG gesture and phase probabilities, vision evidence
and fused probabilities every 32 ms and chooses a preshape label and a hand command (so it learns
what to preshape and when to close and open).  Evaluation: every test trial of the same
subjects, objects and sessions, the PPO policy acting deterministically, and the scripted
decoder policy (``envs.policy.DecoderPolicy`` through ``envs.gym_env.ScriptedDecoderAgent``) on
the same trials; both scored by ``envs.report.closed_loop_summary``.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence

import numpy as np

from intent.fileio import json_safe, run_metadata, write_json


def _env_kwargs(objects: Sequence[str], sessions: Sequence[str], subjects: int, seed: int, cache: str,
                split: str, **extra: Any) -> Dict[str, Any]:
    return dict(obs_mode="intent", action_mode="discrete", objects=list(objects), sessions=tuple(sessions),
                subjects=subjects, seed=seed, split=split, decoder_cache=cache, **extra)


def _make(kwargs: Dict[str, Any]):
    def make():
        from stable_baselines3.common.monitor import Monitor

        from envs.gym_env import ProstheticGraspEnv

        return Monitor(ProstheticGraspEnv(**kwargs), info_keywords=("success",))
    return make


class CurveCallback:
    """Episode returns and successes against environment steps (SB3 callback)."""

    def __new__(cls, *args, **kwargs):
        from stable_baselines3.common.callbacks import BaseCallback

        class _Curve(BaseCallback):
            def __init__(self) -> None:
                super().__init__()
                self.rows: List[Dict[str, float]] = []
                self.t0 = time.perf_counter()

            def _on_step(self) -> bool:
                for info in self.locals.get("infos", []):
                    ep = info.get("episode")
                    if ep is not None:
                        self.rows.append({"timesteps": int(self.num_timesteps), "return": float(ep["r"]),
                                          "length": int(ep["l"]), "success": float(bool(info.get("success"))),
                                          "wall_s": time.perf_counter() - self.t0})
                return True

        return _Curve()


def _smooth(x: np.ndarray, k: int) -> np.ndarray:
    if len(x) == 0:
        return x
    k = max(1, min(k, len(x)))
    c = np.cumsum(np.r_[0.0, x])
    return np.array([(c[i + 1] - c[max(0, i + 1 - k)]) / (i + 1 - max(0, i + 1 - k)) for i in range(len(x))])


def plot_curve(rows: List[Dict[str, float]], path: Path) -> Path:
    from envs.figures import finish, pyplot

    fig, ax = pyplot().subplots(1, 2, figsize=(10, 3.5))
    t = np.array([r["timesteps"] for r in rows])
    for a, key, label in ((ax[0], "return", "episode return"), (ax[1], "success", "grasp success")):
        v = np.array([r[key] for r in rows])
        if len(v):
            a.plot(t, v, ".", alpha=0.3, ms=3)
            a.plot(t, _smooth(v, 20), "-", lw=2, label="mean of 20 episodes")
        a.set_xlabel("environment steps (32 ms)")
        a.set_ylabel(label)
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    fig.suptitle("PPO on the intent observations (training trials)")
    return finish(fig, path)


def evaluate(policy_fn, env, keys: Sequence[Dict[str, Any]], reset_fn=None) -> List[Dict[str, Any]]:
    """Run ``policy_fn(obs) -> action`` on every trial ``keys`` (subject, object, session, trial);
    returns the env's ``trial_result`` of each."""
    out = []
    for k in keys:
        obs, info = env.reset(options=dict(k))
        if reset_fn is not None:
            reset_fn()
        done = False
        while not done:
            obs, _, done, _, info = env.step(policy_fn(obs))
        out.append(info["trial_result"])
    return out


def train_and_evaluate(out: Path, objects: Sequence[str], sessions: Sequence[str], subjects: int = 1, seed: int = 0,
                       timesteps: int = 20000, n_envs: int = 2, cache: Optional[str] = None,
                       progress: bool = True) -> Dict[str, Any]:
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import DummyVecEnv, SubprocVecEnv

    from envs import protocol_run as pr
    from envs.gym_env import ProstheticGraspEnv, ScriptedDecoderAgent, decoder_run_config
    from envs.report import closed_loop_summary
    from intent.emg.classifier import load_model
    from intent.vision.detector import Detector

    import torch

    torch.set_num_threads(1)  # the env workers have the other cores; PPO's small MLP needs no more
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    cache = str(cache or out / "cache")
    times: Dict[str, float] = {}
    t0 = time.perf_counter()
    probe = ProstheticGraspEnv(**_env_kwargs(objects, sessions, subjects, seed, cache, "train"))
    probe._decoders_for(0)  # trains (or loads) the EMG decoders once, before the workers start
    probe.close()
    times["decoders_s"] = time.perf_counter() - t0
    kw = _env_kwargs(objects, sessions, subjects, seed, cache, "train")
    fns = [_make(kw) for _ in range(n_envs)]
    venv = SubprocVecEnv(fns, start_method="spawn") if n_envs > 1 else DummyVecEnv(fns)
    model = PPO("MultiInputPolicy", venv, n_steps=256, batch_size=128, n_epochs=4, learning_rate=3e-4, gamma=0.995,
                seed=seed, verbose=0, device="cpu")
    curve = CurveCallback()
    t0 = time.perf_counter()
    model.learn(total_timesteps=int(timesteps), callback=curve, progress_bar=False)
    times["train_s"] = time.perf_counter() - t0
    venv.close()
    model.save(out / "ppo_policy.zip")
    plot_curve(curve.rows, out / "learning_curve.png")
    write_json(out / "learning_curve.json", json_safe({"episodes": curve.rows, "timesteps": int(timesteps),
                                                        "n_envs": n_envs}))
    # evaluation on the test trials ------------------------------------------------------------------
    t0 = time.perf_counter()
    ev_env = ProstheticGraspEnv(**_env_kwargs(objects, sessions, subjects, seed, cache, "test"))
    keys = [{"subject": s, "object": ev_env.objects[oi], "session": session, "trial": t}
            for s, session, oi, t in ev_env._keys]
    ppo_results = evaluate(lambda o: model.predict(o, deterministic=True)[0], ev_env, keys)
    ev_env.close()
    rcfg = decoder_run_config(cache, subjects, objects, sessions, seed)
    det = Detector.load(rcfg.detector)
    raw = ProstheticGraspEnv(obs_mode="raw", image_size=(480, 270), objects=list(objects), sessions=tuple(sessions),
                             subjects=subjects, seed=seed, split="test")
    scripted: List[Dict[str, Any]] = []
    for s in range(subjects):
        agent = ScriptedDecoderAgent(pr.make_policy(f"decoder/{rcfg.fusion[0]}", rcfg,
                                                    load_model(Path(cache) / "models" / f"s{s}.skops"), det, None))
        scripted += evaluate(agent.act, raw, [k for k in keys if k["subject"] == s], reset_fn=agent.reset)
    raw.close()
    times["evaluate_s"] = time.perf_counter() - t0
    results = [{"trial": p["trial"], "policies": {"ppo": p, "scripted_decoder": d}} for p, d in zip(ppo_results, scripted)]
    pt = probe._preshape_times()
    report = {
        "metadata": run_metadata(seeds={"seed": seed}),
        "config": {"objects": list(objects), "sessions": list(sessions), "subjects": subjects, "seed": seed,
                   "timesteps": int(timesteps), "n_envs": n_envs, "env": "obs_mode=intent, action_mode=discrete"},
        "by_policy": {v: closed_loop_summary(results, v, pt) for v in ("ppo", "scripted_decoder")},
        "training": {"episodes": len(curve.rows),
                     "last_20_success": float(np.mean([r["success"] for r in curve.rows[-20:]])) if curve.rows else None,
                     "last_20_return": float(np.mean([r["return"] for r in curve.rows[-20:]])) if curve.rows else None},
        "times": times,
        "files": {"policy": "ppo_policy.zip", "curve": "learning_curve.png", "curve_json": "learning_curve.json"},
    }
    report = json_safe(report)
    write_json(out / "rl_report.json", report)
    return report
