"""The closed loop end to end (envs/): a short protocol run on two objects, its report, resuming
after an interruption or a damaged result, independence of the worker count, and the decoder
policy deciding from observations only."""

from __future__ import annotations

import dataclasses
import inspect
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from envs import protocol_run as pr
from envs.policy import DecoderPolicy, TrialTruth
from envs.sensors import StepObservation
from intent.taxonomy import GRASP_NAMES

CFG = dict(preset="tiny", seed=0, examples=1, progress=False)


def _comparable(report):
    """The report without what legitimately differs between runs (wall times, run metadata)."""
    r = json.loads(json.dumps(report))
    r.pop("metadata", None)
    r.pop("timing", None)
    r["config"].pop("out", None)
    r["config"].pop("cache", None)
    r["config"].pop("workers", None)
    return r


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    out = tmp_path_factory.mktemp("protocol") / "tiny"
    cfg = pr.RunConfig(out=str(out), workers=2, **CFG)
    report = pr.run_protocol(cfg)
    return cfg, out, report


def test_tiny_protocol_report(tiny):
    cfg, out, report = tiny
    assert report["schema"] == "graspfusion.protocol-report/1"
    assert report["n_test_trials"] == 4  # 2 objects x 1 session x 2 test trials
    for f in ("report.json", "report.md", "trials.json", "accuracy_over_time.png", "accuracy_per_phase.png",
              "success_by_label.png", "margins.png", "calibration.png", "example_1.mp4"):
        assert (out / f).is_file() and (out / f).stat().st_size > 0, f
    on_disk = json.loads((out / "report.json").read_text())
    assert on_disk["closed_loop"]["by_policy"].keys() == report["closed_loop"]["by_policy"].keys()
    cl = report["closed_loop"]
    assert set(cl["by_policy"]) == {"decoder/paper_smoothed", "oracle_label", "ground_truth_timing", "decoder"}
    for v, s in cl["by_policy"].items():
        assert s["n"] == 4
        assert sum(e["n"] for e in s["by_label"].values()) == 4
        assert s["success_rate"] == pytest.approx(np.mean([r["success"] for r in _rows(out, v)]))
    acc = report["accuracy_per_phase"]
    assert {"emg", "emg_grasp_label", "vision", "vision_thresholded", "fusion", "fusion_smoothed", "missing_aware",
            "reliability", "bayes_filter"} <= set(acc)
    assert all(set(row) == {"rest_pre", "reach", "grasp", "return", "rest_post", "total"} for row in acc.values())
    assert report["config"]["seed"] == 0 and report["metadata"]["versions"]["mujoco"]
    assert len(report["examples"]) == 1 and report["examples"][0]["frames"] > 50
    md = (out / "report.md").read_text()
    assert "ground_truth_timing" in md and "| fusion |" in md


def _rows(out, policy):
    rows = json.loads((out / "trials.json").read_text())["trials"]
    return [r for r in rows if r["policy"] == ("decoder/paper_smoothed" if policy == "decoder" else policy)]


def test_ground_truth_timing_is_the_scripted_grasp_check(tiny):
    """The ground-truth-timing policy through the closed loop gives exactly run_trial's outcomes
    with oracle_commands (one code path for physics and judging)."""
    from sim.catalog import Catalog
    from sim.protocol import Subject
    from sim.scene import Scene
    from sim.trial import oracle_commands, run_trial, setup_trial

    cfg, out, _ = tiny
    cat = Catalog()
    for row in _rows(out, "ground_truth_timing"):
        spec = cat[row["object_name"]]
        scene = Scene([spec])
        setup = setup_trial(scene.preshapes, spec, row["session"], row["trial"], Subject.from_seed(0, row["subject"]), 0)
        o, _ = run_trial(scene, setup, oracle_commands(setup.motion, spec.label))
        assert (o.success, o.reason) == (row["success"], row["reason"])


def test_report_is_reproduced_on_resume(tiny, tmp_path):
    cfg, out, report = tiny
    again = tmp_path / "again"
    shutil.copytree(out, again)
    trials = sorted((again / "trials").rglob("*.npz"))
    assert len(trials) == 4
    # an interrupted run: one trial never stored, another cut off mid-write (a stray temp file
    # is ignored; a truncated result is detected and run again)
    trials[0].unlink()
    data = trials[1].read_bytes()
    trials[1].write_bytes(data[: len(data) // 2])
    (trials[2].parent / ".partial.npz.tmp").write_bytes(b"junk")
    rep2 = pr.run_protocol(dataclasses.replace(cfg, out=str(again)))
    assert rep2["timing"]["stages_s"]["test_trials_run"] == 2
    assert rep2["timing"]["stages_s"]["test_trials_resumed"] == 2
    assert _comparable(rep2) == _comparable(report)
    # nothing left to do: the same report again
    rep3 = pr.run_protocol(dataclasses.replace(cfg, out=str(again)))
    assert rep3["timing"]["stages_s"]["test_trials_run"] == 0
    assert _comparable(rep3) == _comparable(report)


def test_results_do_not_depend_on_the_worker_count(tiny, tmp_path):
    cfg, out, report = tiny
    one = pr.run_protocol(dataclasses.replace(cfg, out=str(tmp_path / "one"), workers=1, cache=cfg.cache, examples=0))
    a, b = _comparable(report), _comparable(one)
    a.pop("examples"), b.pop("examples")
    a["config"].pop("examples"), b["config"].pop("examples")
    assert a == b
    for f in sorted((out / "trials").rglob("*.npz")):
        g = tmp_path / "one" / "trials" / f.relative_to(out / "trials")
        x, y = pr.load_trial(f), pr.load_trial(g)
        for v in x["policies"]:
            for k, arr in x["policies"][v]["log"].items():
                np.testing.assert_array_equal(arr, y["policies"][v]["log"][k], err_msg=f"{f.name} {v} {k}")


def test_trial_files_are_checked(tiny, tmp_path):
    cfg, out, _ = tiny
    src = sorted((out / "trials").rglob("*.npz"))[0]
    ok = pr.load_trial(src, cfg.result_key())
    assert ok["trial"]["object_name"] in pr.PRESETS["tiny"].objects
    with pytest.raises(pr.TrialFileError, match="another configuration"):
        pr.load_trial(src, "0" * 64)
    bad = tmp_path / "bad.npz"
    bad.write_bytes(src.read_bytes()[:1000])
    with pytest.raises(pr.TrialFileError, match=str(bad)):
        pr.load_trial(bad)
    np.savez(tmp_path / "foreign.npz", x=np.zeros(3))
    with pytest.raises(pr.TrialFileError, match="field 'header'"):
        pr.load_trial(tmp_path / "foreign.npz")
    # a flipped byte inside an array: the checksum catches it
    with np.load(src) as z:
        arrays = {k: z[k] for k in z.files}
    key = next(k for k in arrays if k.endswith("/log/phase"))
    arrays[key] = arrays[key] + 1e-3
    np.savez(tmp_path / "tampered.npz", **arrays)
    with pytest.raises(pr.TrialFileError, match="checksum"):
        pr.load_trial(tmp_path / "tampered.npz")


def test_decoder_policy_decides_from_observations_only(tiny):
    """The decoder policy's act() takes observations and nothing else, an observation carries no
    ground truth, and replaying one trial's recorded observations into a fresh policy (no
    simulator anywhere) reproduces its every decision and command."""
    from intent.emg.classifier import load_model
    from intent.vision.detector import Detector

    cfg, out, _ = tiny
    assert list(inspect.signature(DecoderPolicy.act).parameters) == ["self", "obs"]
    fields = {f.name for f in dataclasses.fields(StepObservation)}
    assert not fields & {"phase", "label", "object", "contacts", "truth", "events", "motion", "setup"}
    rcfg = cfg.resolved()
    model = load_model(Path(rcfg.cache) / "models" / "s0.skops")
    det = Detector.load(rcfg.detector)
    pr._init_worker(*pr._initargs(rcfg, {0: str(Path(rcfg.cache) / "models" / "s0.skops")}, {}))
    key = pr.test_keys(rcfg)[0]
    world = pr._world(key.object_name, rcfg.image_size)
    seen, issued = [], []

    def sink(obs, policy, cmds):
        seen.append(obs)
        issued.append([(c.t, c.cmd, c.label) for c in cmds])

    policy = pr.make_policy("decoder/paper_smoothed", rcfg, model, det, None)
    pr.run_one(rcfg, key, policy, model, det, None, world, frame_sink=sink)
    pr._close_worlds()
    # the policy holds no simulator object
    for name, value in vars(policy).items():
        assert not type(value).__module__.startswith("sim"), name
    replay = pr.make_policy("decoder/paper_smoothed", rcfg, model, det, None)
    replay.reset()
    again = [[(c.t, c.cmd, c.label) for c in replay.act(obs)] for obs in seen]
    assert again == issued
    a, b = policy.log.arrays(), replay.log.arrays()
    for k in a:
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)
    assert any(cmds for cmds in issued)
    assert all(GRASP_NAMES[c[2]] for cmds in issued for c in cmds)


def test_run_config_errors(tmp_path):
    with pytest.raises(ValueError, match="unknown preset"):
        pr.RunConfig(preset="huge").resolved()
    with pytest.raises(ValueError, match="--fusion"):
        pr.RunConfig(fusion=("average",)).resolved()
    with pytest.raises(ValueError, match="--objects"):
        pr.RunConfig(objects=("no_such_thing",)).resolved()
    with pytest.raises(FileNotFoundError, match="make vision"):
        pr.run_protocol(pr.RunConfig(out=str(tmp_path), detector=str(tmp_path / "missing.pt"), **CFG))


def test_truth_goes_only_to_reference_policies():
    from envs.closed_loop import run_closed_loop

    class Dummy:
        needs_truth = True
        name = "dummy"

    with pytest.raises(ValueError, match="needs the trial's truth"):
        run_closed_loop(None, None, Dummy(), None)
    assert TrialTruth(3, None).label == 3


def test_replaying_exported_sessions_gives_the_synthetic_run(tiny, tmp_path):
    """The tiny run's subject and session exported as a session file and replayed (--replay):
    decoders trained on the recording's training trials, the arm following its phase events,
    the decoders fed its EMG and gaze -- the same trials, decisions and outcomes."""
    from envs.synthetic_sessions import synthesize_session
    from intent.sessions import write_session

    cfg, out, report = tiny
    sessions = tmp_path / "sessions"
    write_session(sessions / "s0_cw.npz", synthesize_session(0, 0, "cw", ["water_bottle", "die"]))
    rcfg = pr.RunConfig(out=str(tmp_path / "replay"), workers=1, replay=str(sessions), **{**CFG, "examples": 0})
    resolved = rcfg.resolved()
    assert (resolved.subjects, resolved.objects, resolved.sessions) == (1, ("water_bottle", "die"), ("cw",))
    assert pr.test_keys(resolved) == pr.test_keys(cfg.resolved())
    replayed = pr.run_protocol(rcfg)
    assert replayed["config"]["replay"] == str(sessions)
    for k in ("closed_loop", "accuracy_per_phase", "n_test_trials"):
        assert json.loads(json.dumps(replayed[k])) == json.loads(json.dumps(report[k])), k
    for v in ("decoder/paper_smoothed", "oracle_label", "ground_truth_timing"):
        assert _rows(tmp_path / "replay", v) == _rows(out, v)
    # a recording the run cannot use is refused with the file and the reason
    bad = tmp_path / "bad"
    s = synthesize_session(0, 0, "cw", ["die"])
    s.trials[0].label = 5
    write_session(bad / "s0_cw.npz", s)
    with pytest.raises(ValueError, match=r"s0_cw\.npz: trial 0 has label 5"):
        pr.RunConfig(out=str(tmp_path / "x"), replay=str(bad), **CFG).resolved()
    with pytest.raises(ValueError, match="cannot wait"):
        pr.RunConfig(out=str(tmp_path / "x"), replay=str(sessions), grip_wait_s=0.2, **CFG).resolved()


def test_sweep_level_zero_is_the_clean_run_and_vision_factors_leave_the_emg_alone(tiny, tmp_path):
    """A sweep over occlusion on the tiny run: severity 0 *is* the clean run (it finds the clean
    run's stored trials under its own configuration and runs none), the decoders are the clean
    run's, and at severity 1 the detector's evidence changes while the EMG decoding and the
    physics of the scripted grasp do not."""
    from envs.sweep import level_dir, run_sweep

    cfg, out, report = tiny
    sweep_out = tmp_path / "sweep"
    shutil.copytree(out / "trials", level_dir(sweep_out, 0, 0.0) / "trials")
    shutil.copytree(Path(cfg.resolved().cache), sweep_out / "cache")
    result = run_sweep("occlusion", [0.0, 1.0], dataclasses.replace(cfg, examples=0), sweep_out)
    r0 = json.loads((level_dir(sweep_out, 0, 0.0) / "report.json").read_text())
    r1 = json.loads((level_dir(sweep_out, 1, 1.0) / "report.json").read_text())
    assert r0["timing"]["stages_s"]["test_trials_run"] == 0  # every clean result reused: same key
    assert r1["timing"]["stages_s"]["test_trials_run"] == 4
    clean = json.loads((out / "report.json").read_text())  # as stored (with its checksum), like r0
    a, b = _comparable(clean), _comparable(r0)
    a.pop("checksum"), b.pop("checksum")
    for r in (a, b):
        r.pop("examples"), r["config"].pop("examples")
    assert a == b
    assert result["accuracy"]["vision"]["reach"][0] == report["accuracy_per_phase"]["vision"]["reach"]
    assert result["levels"] == [0.0, 1.0] and set(result["headline"]) == {"emg_grasp_label", "vision"}
    assert (sweep_out / "sweep.png").is_file() and (sweep_out / "sweep_phases.png").is_file()
    vision_changed = False
    for f in sorted((level_dir(sweep_out, 0, 0.0) / "trials").rglob("*.npz")):
        x = pr.load_trial(f)
        y = pr.load_trial(level_dir(sweep_out, 1, 1.0) / "trials" / f.relative_to(level_dir(sweep_out, 0, 0.0) / "trials"))
        dx, dy = x["policies"]["decoder/paper_smoothed"]["log"], y["policies"]["decoder/paper_smoothed"]["log"]
        n = min(len(dx["emg"]), len(dy["emg"]))
        np.testing.assert_array_equal(dx["emg"][:n], dy["emg"][:n])  # the EMG never sees the occluder
        vision_changed |= not np.array_equal(dx["vision"][:n], dy["vision"][:n])
        gx, gy = x["policies"]["ground_truth_timing"]["outcome"], y["policies"]["ground_truth_timing"]["outcome"]
        assert gx == gy  # nor does the physics
    assert vision_changed
