"""Rendered training frames (sim/vision_data.py, envs/frame_sets.py): boxes and labels from
segmentation, distractors on unused cells, the hand in the picture during the grasp, only
training trials in the training set, the frame-set file format; the vision scripts end to end."""

import json
import sys

import numpy as np
import pytest

from intent.npzfile import checksum

from intent.vision.dataset import FrameSet, FrameSetError
from sim import protocol
from sim.catalog import Catalog
from sim.protocol import Subject
from sim.vision_data import HAND, OBJECT0, TABLE, FrameRenderer, phase_column
from test_emg_dataset import SCRIPTS, load_script

NAMES = ("water_bottle", "die", "marker", "bowl")


@pytest.fixture(scope="module")
def frames():
    cat = Catalog()
    fr = FrameRenderer(cat.select(list(NAMES)), width=192)
    times = np.arange(0.1, 4.0, 0.1)
    tf = fr.trial(cat["water_bottle"], "cw", 1, Subject.from_seed(0, 0), 0, frame_times=times, n_distractors=3)
    yield tf, fr.size
    fr.close()


def test_boxes_labels_and_entities(frames):
    tf, (w, h) = frames
    assert len(tf.frames) == 39
    cat = Catalog()
    for f in tf.frames:
        assert f.rgb.shape == (h, w, 3) and f.entity.shape == (h, w)
        assert f.names[0] == "water_bottle" and f.target == "water_bottle"
        assert f.labels == [cat[n].label for n in f.names]
        assert (f.entity == TABLE).any()
        for i, n in enumerate(f.names):
            m = f.entity == OBJECT0 + i
            if n in f.boxes:
                (x0, y0, x1, y1), px = f.boxes[n]
                vv, uu = np.nonzero(m)
                assert (x0, y0, x1, y1) == (uu.min(), vv.min(), uu.max() + 1, vv.max() + 1) and px == m.sum()
            else:
                assert not m.any()
        assert 0 <= f.gaze_confidence <= 1 and f.gaze_xy.shape == (2,)


def test_distractors_stand_on_unused_cells(frames):
    tf, _ = frames
    assert len(tf.distractors) == 3
    st = protocol.trial_cells("cw", 1)
    cells = [d.cell for d in tf.distractors]
    assert len(set(cells)) == 3 and not set(cells) & set(st)
    assert all(d.spec.name != "water_bottle" for d in tf.distractors)
    first = tf.frames[0]
    assert sum(n in first.boxes for n in first.names[1:]) >= 2  # seen from the rest pose


def test_the_hand_occludes_the_object_while_holding_it(frames):
    """While the hand holds the object, hand pixels cover part of the object's box (rendered
    physically: the hand is in the scene), and the object loses pixels at grasp onset."""
    tf, _ = frames

    def hand_in_box(f):
        if "water_bottle" not in f.boxes:
            return 1.0
        x0, y0, x1, y1 = f.boxes["water_bottle"][0]
        return float((f.entity[y0:y1, x0:x1] == HAND).mean())

    rest = [f for f in tf.frames if f.column == 0]
    grasp = [f for f in tf.frames if f.column == 2]
    assert rest and grasp
    assert max(hand_in_box(f) for f in rest) < 0.02
    assert np.median([hand_in_box(f) for f in grasp]) > 0.1
    px_rest = np.median([f.boxes["water_bottle"][1] for f in rest])
    assert grasp[0].boxes["water_bottle"][1] < 0.9 * px_rest


def test_phase_columns():
    phase = np.array([0, 0, 1, 2, 3, 0, 0])
    t = np.array([0.0, 0.5, 1.2, 2.0, 3.0, 3.6, 3.9])
    np.testing.assert_array_equal(phase_column(phase, t, 1.0), [0, 0, 1, 2, 3, 4, 4])


def scripts_path():
    if str(SCRIPTS) not in sys.path:
        sys.path.insert(0, str(SCRIPTS))


def test_training_set_holds_training_trials_only():
    from envs import frame_sets as vd

    preset = vd.DataPreset(subjects=(0, 1), sessions=("cw", "ccw"), objects=NAMES)
    train, test = vd.trial_keys(preset, 0, "train"), vd.trial_keys(preset, 0, "test")
    assert len(train) == 2 * 2 * 4 * 4 and len(test) == 2 * 2 * 4 * 2
    assert not set(train) & set(test)
    for s, session, index, trial in test:
        assert trial in protocol.test_trials(0, s, session, index)
    times = vd.frame_times(preset, "train", np.random.default_rng(0))
    assert len(times) == preset.train_frames and np.all(np.diff(times) > 0) and times.max() < protocol.TRIAL_DURATION


def test_frame_set_round_trip_and_errors(tmp_path):
    from envs import frame_sets as vd

    preset = vd.DataPreset(train_frames=2, objects=("die", "marker"), distractors=1.0, max_distractors=1)
    keys = vd.trial_keys(preset, 0, "train")[:2]
    fs = vd.build_frame_set(preset, 0, "train", workers=1, keys=keys)
    assert len(fs) == 4 and fs.fg.any() and fs.box_target.any()
    assert set(fs.key[:, 2]) <= {Catalog()["die"].index, Catalog()["marker"].index}
    p = fs.save(tmp_path / "train.npz")
    back = FrameSet.load(p)
    np.testing.assert_array_equal(back.images, fs.images)
    np.testing.assert_array_equal(back.boxes, fs.boxes)
    assert back.meta["split"] == "train" and back.truth(0).boxes.shape[1] == 4
    sub = back.subset([3, 1])
    np.testing.assert_array_equal(sub.images[0], fs.images[3])
    np.testing.assert_array_equal(sub.boxes[sub.box_slice(1)], fs.boxes[fs.box_slice(1)])
    (tmp_path / "bad.npz").write_bytes(b"garbage")
    with pytest.raises(FrameSetError, match=r"bad\.npz: not an \.npz \(zip\) archive"):
        FrameSet.load(tmp_path / "bad.npz")
    arrays = dict(np.load(p))
    del arrays["boxes"]
    np.savez(tmp_path / "missing.npz", **arrays)
    with pytest.raises(FrameSetError, match=r"missing\.npz: field 'boxes': missing"):
        FrameSet.load(tmp_path / "missing.npz")
    arrays = dict(np.load(p))
    arrays["box_label"] = np.full_like(arrays["box_label"], 20)
    np.savez(tmp_path / "changed.npz", **arrays)
    with pytest.raises(FrameSetError, match=r"changed\.npz: field 'checksum': does not match"):
        FrameSet.load(tmp_path / "changed.npz")
    arrays["checksum"] = np.str_(checksum(arrays))  # a consistent checksum: the field check catches it
    np.savez(tmp_path / "label.npz", **arrays)
    with pytest.raises(FrameSetError, match=r"label\.npz: field 'box_label'"):
        FrameSet.load(tmp_path / "label.npz")
    v1 = {k: v for k, v in dict(np.load(p)).items() if k != "checksum"}  # version 1: no checksum, still read
    v1["format_version"] = np.asarray(1)
    np.savez(tmp_path / "v1.npz", **v1)
    assert len(FrameSet.load(tmp_path / "v1.npz")) == len(fs)


def test_train_and_bench_scripts_smoke(tmp_path):
    scripts_path()
    out = tmp_path / "run"
    args = ["--preset", "tiny", "--objects", "die", "marker", "--iterations", "4", "--workers", "1",
            "--out", str(out), "--backgrounds", str(tmp_path / "bg")]
    from intent.vision.backgrounds import generate_backgrounds

    generate_backgrounds(tmp_path / "bg", 3, seed=0)
    assert load_script("train_vision").main(args) == 0
    rep = json.loads((out / "vision_report.json").read_text())
    t = rep["test"]
    assert 0.0 <= t["map"] <= 1.0 and set(t["ap_per_class"]) == {"tip_pinch", "writing_tripod", "large_diameter",
                                                                   "small_diameter", "medium_wrap",
                                                                   "parallel_extension", "distal", "precision_disk",
                                                                   "precision_sphere", "fixed_hook", "palmar",
                                                                   "lateral", "lateral_tripod"}
    assert list(t["accuracy_per_phase"]) == ["rest_pre", "reach", "grasp", "return", "rest_post", "total"]
    assert rep["training"]["images_per_s"] > 0 and rep["data"]["train"]["frames"] > 0
    for name in ("detector.pt", "training_curve.png", "detections.png"):
        assert (out / name).stat().st_size > 100
    from intent.vision.detector import Detector

    det = Detector.load(out / "detector.pt")
    assert det.meta["preset"] == "tiny" and (det.config.width, det.config.height) == (320, 180)
    # same frames, config and seed: the same weights (samples are functions of (seed, index))
    import torch

    from intent.vision.detector import DetectorConfig
    from intent.vision.train import TrainConfig, train

    fs = FrameSet.load(out / "data" / "train.npz")
    small = DetectorConfig(width=fs.size[0], height=fs.size[1], channels=(4, 6, 8, 8), neck=8)
    states = []
    for workers in (0, 1):
        torch.manual_seed(123 + workers)  # the global generator must not matter
        d = Detector(small, seed=7)
        train(d, fs, TrainConfig(iterations=2, batch=4, seed=5, workers=workers, bf16=False), None, log=lambda m: None)
        states.append(d.net.state_dict())
    assert all(torch.equal(states[0][k], states[1][k]) for k in states[0])
    ev = tmp_path / "eval.json"  # evaluation alone reuses the cached test frames and reproduces the report
    assert load_script("evaluate_vision").main([str(out / "detector.pt"), "--preset", "tiny", "--objects", "die",
                                                "marker", "--data", str(out / "data"), "--workers", "1",
                                                "--json", str(ev)]) == 0
    e = json.loads(ev.read_text())["test"]
    assert e["map"] == pytest.approx(t["map"], abs=1e-9) and e["accuracy_per_phase"] == t["accuracy_per_phase"]
    assert set(e["evidence_reasons_per_phase"]) == {"rest_pre", "reach", "grasp", "return", "rest_post"}
    assert (tmp_path / "eval_detections.png").stat().st_size > 100
    bench = tmp_path / "bench.json"
    assert load_script("bench_vision").main(["--quick", "--json", str(bench), "--checkpoint",
                                             str(out / "detector.pt")]) == 0
    b = json.loads(bench.read_text())
    assert b["inference"]["network"]["p50_ms"] > 0 and b["training"]["images_per_s"] > 0
    assert b["augmentation"]["samples_per_s"] > 0
