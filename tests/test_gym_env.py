"""The Gymnasium environment (envs/gym_env.py): Gymnasium's and Stable-Baselines3's checkers for
every mode, seeded reproducibility, pickling, AsyncVectorEnv with rendering on spawned workers,
what actions do to the hand, rewards and end-of-trial info, and the scripted decoder policy run
through the environment reproducing the protocol run."""

from __future__ import annotations

import json
import pickle

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import envs
from envs.gym_env import COMMANDS, ProstheticGraspEnv, ScriptedDecoderAgent

TINY = dict(objects=["water_bottle", "die"], sessions=("cw",))


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return str(tmp_path_factory.mktemp("env_cache"))


def _equal(a, b, path="") -> None:
    if isinstance(a, dict):
        assert a.keys() == b.keys(), path
        for k in a:
            _equal(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, np.ndarray):
        np.testing.assert_array_equal(a, b, err_msg=path)
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            _equal(x, y, f"{path}[{i}]")
    else:
        assert a == b, f"{path}: {a!r} != {b!r}"


@pytest.mark.parametrize("obs_mode", ["raw", "intent"])
@pytest.mark.parametrize("action_mode", ["discrete", "continuous"])
def test_gymnasium_check_env_every_mode(obs_mode, action_mode, cache):
    env = ProstheticGraspEnv(obs_mode=obs_mode, action_mode=action_mode, render_mode="rgb_array", decoder_cache=cache,
                             **TINY)
    check_env(env)
    obs, _ = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    frame = env.render()
    assert frame.shape == (72, 128, 3) and frame.dtype == np.uint8 and frame.std() > 5
    env.close()


def test_registered_and_made_by_id():
    assert envs.ENV_ID in gym.registry
    env = gym.make("envs:graspfusion/ProstheticGrasp-v0", **TINY)
    obs, info = env.reset(seed=4)
    assert info["trial"]["object_name"] in TINY["objects"] and info["trial_start"]
    assert obs["time"][0] == 0.0 and not obs["emg"].any()  # nothing recorded yet at the cue
    env.close()


def _episode(env, seed, n_actions=400):
    rng = np.random.default_rng(seed)
    obs, info = env.reset(seed=seed)
    out = [(obs, info)]
    for _ in range(n_actions):
        a = np.array([rng.integers(14), rng.integers(4)])
        obs, r, term, trunc, info = env.step(a)
        out.append((obs, r, info))
        if term:
            break
    return out


def test_seeded_episodes_repeat_exactly(cache):
    a = ProstheticGraspEnv(obs_mode="intent", decoder_cache=cache, **TINY)
    b = ProstheticGraspEnv(obs_mode="intent", decoder_cache=cache, **TINY)
    ea, eb = _episode(a, 7), _episode(b, 7)
    assert len(ea) == len(eb) == 126  # the reset observation and 125 control steps of 32 ms
    _equal(ea, eb)
    assert "outcome" in ea[-1][-1] and ea[-1][-1]["trial_result"]["events"]
    # another seed draws another trial or other actions
    ec = _episode(a, 8)
    assert ec[0][1]["trial"] != ea[0][1]["trial"] or not np.array_equal(ec[-1][0]["hand_positions"],
                                                                         ea[-1][0]["hand_positions"])


def test_pickling_round_trips():
    env = ProstheticGraspEnv(**TINY)
    env.reset(seed=11)
    env.step(np.array([3, 0]))
    clone = pickle.loads(pickle.dumps(env))
    # the random state travels: the next unseeded reset draws the same trial
    o1, i1 = env.reset()
    o2, i2 = clone.reset()
    assert i1["trial"] == i2["trial"]
    _equal(o1, o2)
    s1, s2 = env.step(np.array([5, 0])), clone.step(np.array([5, 0]))
    _equal(s1[0], s2[0])
    env.close()
    clone.close()


def _make_small():
    import envs  # noqa: F401  (registers the id in the spawned worker)

    return gym.make(envs.ENV_ID, image_size=(64, 36), render_mode="rgb_array", worlds=1, **TINY)


def test_async_vector_env_with_rendering_on_spawned_workers():
    vec = gym.vector.AsyncVectorEnv([_make_small, _make_small], context="spawn")
    try:
        obs, infos = vec.reset(seed=[1, 2])
        assert obs["image"].shape == (2, 36, 64, 3)
        rng = np.random.default_rng(0)
        ends = 0
        for _ in range(300):  # more than two trials per worker: autoreset draws new objects
            obs, r, term, trunc, infos = vec.step(np.stack([[rng.integers(14), rng.integers(4)] for _ in range(2)]))
            ends += int(term.sum())
        assert ends >= 4
        frames = vec.render()
        assert len(frames) == 2 and frames[0].shape == (36, 64, 3)
        # each worker keeps at most its one world's renderer however many objects it has seen
        assert vec.call("open_renderers") == (1, 1)
    finally:
        vec.close()


def test_actions_drive_the_hand():
    env = ProstheticGraspEnv(**TINY)
    env.reset(seed=0, options={"object": "die", "trial": 0})
    hand = env._stepper.hand
    for _ in range(30):
        env.step(np.array([6, 0]))  # preshape tip pinch, no command
    assert hand.label == 6 and hand.mode == hand.PRESHAPE
    env.step(np.array([0, COMMANDS.index("close")]))
    env.step(np.array([0, 0]))
    assert hand.mode == hand.CLOSE
    env.step(np.array([0, COMMANDS.index("open")]))
    env.step(np.array([0, 0]))
    assert hand.mode == hand.OPEN
    cont = ProstheticGraspEnv(action_mode="continuous", **TINY)
    obs, _ = cont.reset(seed=0)
    for _ in range(100):  # 3.2 s: the slowest motor (the wrist) needs about 2 s for its range
        obs, *_ = cont.step(-np.ones(8, np.float32))
    lo = cont._joint_lo
    np.testing.assert_allclose(obs["hand_positions"], lo, atol=0.06)
    with pytest.raises(ValueError, match="8 entries"):
        cont.step(np.zeros(3))
    env.close()
    cont.close()


def test_an_agent_that_knows_the_truth_earns_every_reward_term():
    """Preshape when the person starts reaching, close at the grasp onset, open at the release:
    the grasp check's commands; the trial succeeds and every shaping term shows in info."""
    env = ProstheticGraspEnv(success_reward=1.0, preshape_reward=0.01, timing_reward=0.5, command_cost=0.01, **TINY)
    obs, info = env.reset(seed=0, options={"object": "water_bottle", "trial": 1})
    label = info["true_label"]
    totals = {k: 0.0 for k in env.weights}
    done, prev = False, "rest"
    ret = 0.0
    while not done:
        ph = info["phase"]
        a = np.array([label if (ph == "reach" and prev == "rest") else 0,
                      COMMANDS.index("close") if (ph == "grasp" and prev == "reach") else
                      COMMANDS.index("open") if (ph == "return" and prev == "grasp") else 0])
        prev = ph
        obs, r, done, _, info = env.step(a)
        ret += r
        for k, v in info["reward_terms"].items():
            totals[k] += v
    assert info["success"] and info["failure_reason"] is None
    assert totals["success"] == 1.0 and totals["preshape"] > 0.2 and 0.4 < totals["timing"] <= 0.5
    assert totals["command"] == pytest.approx(-0.03)
    assert ret == pytest.approx(sum(totals.values()))
    assert info["margin_ms"] is not None and info["margin_ms"] > 0
    env.close()


def test_an_object_episode_is_its_six_trials():
    env = ProstheticGraspEnv(episode="object", **TINY)
    obs, info = env.reset(seed=2)
    name = info["trial"]["object_name"]
    trials, done, steps = [info["trial"]["trial"]], False, 0
    compiles = len(env.worlds)
    while not done:
        obs, r, done, _, info = env.step(np.array([0, 0]))
        steps += 1
        if "next_trial" in info:
            assert "outcome" in info and info["next_trial"]["object_name"] == name
            trials.append(info["next_trial"]["trial"])
            assert obs["time"][0] == 0.0  # the next trial starts at its cue
    assert trials == [0, 1, 2, 3, 4, 5] and steps == 6 * 125
    assert len(env.worlds) == compiles  # one scene for the object, reused by every trial
    env.close()


def test_stable_baselines3_check_env_passes_unmodified(cache):
    sb3 = pytest.importorskip("stable_baselines3")
    from stable_baselines3.common.env_checker import check_env as sb3_check

    for mode in ("raw", "intent"):
        env = ProstheticGraspEnv(obs_mode=mode, decoder_cache=cache, **TINY)
        sb3_check(env, warn=True)
        env.close()
    assert sb3.__version__


def test_the_scripted_decoder_policy_through_the_env_is_the_protocol_run(tmp_path):
    from envs import protocol_run as pr
    from intent.emg.classifier import load_model
    from intent.vision.detector import Detector

    cfg = pr.RunConfig(preset="tiny", out=str(tmp_path / "run"), examples=0, progress=False)
    pr.run_protocol(cfg)
    rcfg = cfg.resolved()
    rows = [r for r in json.loads((tmp_path / "run" / "trials.json").read_text())["trials"]
            if r["policy"] == "decoder/paper_smoothed"]
    params = json.loads((tmp_path / "run" / "cache" / "calibration" / "s0.json").read_text())
    policy = pr.make_policy("decoder/paper_smoothed", rcfg, load_model(tmp_path / "run" / "cache" / "models" / "s0.skops"),
                            Detector.load(rcfg.detector), params)
    agent = ScriptedDecoderAgent(policy)
    env = ProstheticGraspEnv(image_size=(480, 270), split="test", objects=list(rcfg.objects), sessions=rcfg.sessions)
    for r in rows:
        obs, info = env.reset(options={k: r[k] for k in ("subject", "session", "trial")} | {"object": r["object_name"]})
        agent.reset()
        done = False
        while not done:
            obs, _, done, _, info = env.step(agent.act(obs))
        assert (info["success"], info["failure_reason"] or "ok") == (r["success"], r["reason"])
        assert info["close_offset_ms"] == pytest.approx(r["close_offset_ms"])
        assert info["margin_ms"] == pytest.approx(r["margin_ms"])
    env.close()


def test_bad_arguments_are_named():
    with pytest.raises(ValueError, match="obs_mode"):
        ProstheticGraspEnv(obs_mode="pixels")
    with pytest.raises(ValueError, match="split"):
        ProstheticGraspEnv(split="val", **TINY)
    env = ProstheticGraspEnv(**TINY)
    with pytest.raises(ValueError, match="unknown keys"):
        env.reset(options={"cell": 3})
    with pytest.raises(ValueError, match="not among"):
        env.reset(options={"object": "bowl"})
    with pytest.raises(RuntimeError, match="reset"):
        ProstheticGraspEnv(**TINY).step(np.array([0, 0]))
    env.close()


@pytest.mark.slow
def test_train_rl_runs_a_few_hundred_ppo_steps(tmp_path):
    pytest.importorskip("stable_baselines3")
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "scripts" / "train_rl.py"
    import sys

    if str(path.parent) not in sys.path:
        sys.path.insert(0, str(path.parent))  # the scripts import their sibling _common
    spec = importlib.util.spec_from_file_location("train_rl", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    out = tmp_path / "rl"
    assert mod.main(["--out", str(out), "--timesteps", "512", "--objects", "water_bottle", "die", "--sessions", "cw",
                     "--n-envs", "2"]) == 0
    rep = json.loads((out / "rl_report.json").read_text())
    assert set(rep["by_policy"]) == {"ppo", "scripted_decoder"}
    assert rep["by_policy"]["ppo"]["n"] == rep["by_policy"]["scripted_decoder"]["n"] == 4
    curve = json.loads((out / "learning_curve.json").read_text())
    assert curve["episodes"] and all(e["length"] >= 125 for e in curve["episodes"])
    assert (out / "learning_curve.png").stat().st_size > 0 and (out / "ppo_policy.zip").is_file()


def test_artifacts_change_the_signals_they_name_and_nothing_else():
    """Occlusion changes the image only; fatigue and gaze noise change the EMG and gaze only."""
    kw = dict(image_size=(96, 54), **TINY)
    clean, occl = ProstheticGraspEnv(**kw), ProstheticGraspEnv(artifacts={"occlusion": 1.0}, **kw)
    noisy = ProstheticGraspEnv(artifacts={"fatigue": 1.0, "gaze_noise": 1.0, "occlusion": 0}, **kw)
    assert noisy.artifacts == {"fatigue": 1.0, "gaze_noise": 1.0}
    obs = {}
    for name, env in (("clean", clean), ("occl", occl), ("noisy", noisy)):
        env.reset(seed=3)
        for _ in range(40):
            o, *_ = env.step(np.array([0, 0]))
        obs[name] = o
        env.close()
    c, o, n = obs["clean"], obs["occl"], obs["noisy"]
    assert not np.array_equal(c["image"], o["image"])
    for k in ("emg", "gaze_xy", "hand_positions"):
        np.testing.assert_array_equal(c[k], o[k])
    assert not np.array_equal(c["emg"], n["emg"]) and not np.array_equal(c["gaze_xy"], n["gaze_xy"])
    np.testing.assert_array_equal(c["image"], n["image"])
    with pytest.raises(ValueError, match="unknown factor"):
        ProstheticGraspEnv(artifacts={"rain": 1.0}, **TINY)
