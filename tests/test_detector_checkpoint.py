"""The committed detector (assets/models/detector.pt, made by scripts/train_vision.py --preset
paper) still matches the code: format, configuration, parameter names and shapes, its report,
and it still finds objects in frames rendered by today's scene."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from envs.protocol_run import DEFAULT_DETECTOR
from intent.taxonomy import GRASP_LABELS
from intent.vision.detector import CHECKPOINT_FORMAT, CHECKPOINT_VERSION, DEFAULT_SIZE, Detector, DetectorConfig, DetectorNet

REPORT = DEFAULT_DETECTOR.with_name("vision_report.json")


def test_checkpoint_matches_the_code():
    assert DEFAULT_DETECTOR.is_file(), "assets/models/detector.pt is missing: run make vision VISION_PRESET=paper"
    assert DEFAULT_DETECTOR.stat().st_size < 3_000_000  # small enough to commit
    ck = torch.load(DEFAULT_DETECTOR, map_location="cpu", weights_only=True)
    assert ck["format"] == CHECKPOINT_FORMAT and ck["version"] == CHECKPOINT_VERSION
    det = Detector.load(DEFAULT_DETECTOR)
    assert (det.config.width, det.config.height) == DEFAULT_SIZE
    assert tuple(det.config.labels) == GRASP_LABELS
    fresh = DetectorNet(DetectorConfig(width=det.config.width, height=det.config.height)).state_dict()
    got = det.net.state_dict()
    assert list(got) == list(fresh)
    assert all(got[k].shape == fresh[k].shape for k in fresh)
    assert det.meta["preset"] == "paper"


def test_report_belongs_to_the_checkpoint():
    rep = json.loads(REPORT.read_text())
    det = Detector.load(DEFAULT_DETECTOR)
    assert rep["preset"] == "paper"
    assert rep["test"]["map"] == pytest.approx(det.meta["test_map"])
    assert rep["detector"]["config"] == det.config.to_dict()
    assert rep["test"]["map"] > 0.8


def test_it_finds_the_object_in_a_rendered_frame():
    from sim.catalog import Catalog
    from sim.protocol import Subject
    from sim.render import Renderer, object_boxes
    from sim.scene import Scene
    from sim.trial import setup_trial, start_trial

    cat = Catalog()
    det = Detector.load(DEFAULT_DETECTOR, precision="float32")
    hits = 0
    names = ("water_bottle", "basket", "bowl", "juice_carton")
    for name in names:
        spec = cat[name]
        scene = Scene([spec])
        setup = setup_trial(scene.preshapes, spec, "cw", 0, Subject.from_seed(0, 0), 0)
        start_trial(scene, setup)
        with Renderer(scene, width=DEFAULT_SIZE[0], height=DEFAULT_SIZE[1]) as r:
            fr = r.render(rgb=True, segmentation=True)
            box = object_boxes(fr.segmentation, r.labels, [name])[name].box
        d = det.detect(fr.rgb)
        assert len(d) > 0, name
        b = np.asarray(box, float)
        ious = []
        for k in range(len(d)):
            x0, y0 = np.maximum(d.boxes[k, :2], b[:2])
            x1, y1 = np.minimum(d.boxes[k, 2:], b[2:])
            inter = max(0.0, x1 - x0) * max(0.0, y1 - y0)
            union = np.prod(d.boxes[k, 2:] - d.boxes[k, :2]) + np.prod(b[2:] - b[:2]) - inter
            ious.append(inter / union)
        k = int(np.argmax(ious))
        assert ious[k] > 0.5, (name, ious)
        hits += int(d.labels[k] == spec.label)
    assert hits >= 3  # the label too, for most of them
