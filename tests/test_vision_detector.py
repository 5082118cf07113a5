"""The grasp-type detector (intent/vision/detector.py, train.py): output shapes, decoding
against a hand-made output, targets that decode back to their boxes, BatchNorm folding, a few
training steps, checkpoint round trip and the errors for bad images and bad checkpoints."""

import math
import pickle

import numpy as np
import pytest
import torch

from intent.taxonomy import GRASP_LABELS
from intent.vision.detector import (STRIDE, checkpoint_sha256, Detections, Detector, DetectorConfig, DetectorError, DetectorNet, decode,
                                    fuse_bn)
from intent.vision.train import TARGET_KEYS, TrainConfig, detection_loss, make_targets

SMALL = DetectorConfig(width=64, height=40, channels=(4, 6, 8, 8), neck=8)


@pytest.fixture(scope="module")
def det():
    torch.manual_seed(0)
    d = Detector(SMALL)
    d.net.eval()
    return d


def images(n, cfg=SMALL, seed=0):
    rng = np.random.default_rng(seed)
    return [rng.integers(0, 256, (cfg.height, cfg.width, 3), dtype=np.uint8) for _ in range(n)]


def test_output_shapes(det):
    assert SMALL.padded == (64, 48) and SMALL.grid == (16, 12)
    out = det.raw(images(2))
    assert out.shape == (2, 5 + 13, 12, 16)
    ds = det.detect_batch(images(3), score_threshold=0.0, max_detections=7)
    assert len(ds) == 3
    for d in ds:
        k = len(d)
        assert 0 < k <= 7
        assert d.boxes.shape == (k, 4) and d.scores.shape == (k,) and d.probs.shape == (k, 13)
        assert d.labels.shape == (k,) and set(d.labels) <= set(GRASP_LABELS)
        np.testing.assert_allclose(d.probs.sum(1), 1.0, atol=1e-5)
        assert np.all(np.diff(d.scores) <= 1e-9)  # best first
        assert np.all(d.boxes[:, 0] >= 0) and np.all(d.boxes[:, 2] <= SMALL.width)
        assert np.all(d.boxes[:, 1] >= 0) and np.all(d.boxes[:, 3] <= SMALL.height)
    cfg = DetectorConfig()
    assert (cfg.width, cfg.height) == (480, 270) and cfg.padded == (480, 272) and cfg.n_classes == 13


def test_decode_a_hand_made_output():
    out = torch.full((1, 18, 12, 16), -10.0)
    out[0, 1:5] = 0.0
    out[0, 0, 5, 7] = 5.0  # one peak at cell (x 7, y 5)
    out[0, 1, 5, 7], out[0, 2, 5, 7] = math.log(20.0), math.log(12.0)
    out[0, 3, 5, 7], out[0, 4, 5, 7] = 0.5, 0.25  # centre offsets from the cell's corner
    out[0, 5:, 5, 7] = 0.0
    out[0, 5 + 3, 5, 7] = 4.0
    d = decode(out, SMALL, score_threshold=0.1)[0]
    assert len(d) == 1
    cx, cy = (7 + 0.5) * STRIDE, (5 + 0.25) * STRIDE
    np.testing.assert_allclose(d.boxes[0], [cx - 10, cy - 6, cx + 10, cy + 6], atol=1e-4)
    assert d.scores[0] == pytest.approx(1 / (1 + math.exp(-5)), rel=1e-5)
    assert d.labels[0] == 4 and d.probs[0].argmax() == 3
    assert d.class_scores[0] == pytest.approx(d.scores[0] * d.probs[0, 3])


def test_targets_decode_back_to_their_boxes():
    boxes = np.array([[10.0, 6.0, 30.0, 30.0], [40.0, 14.0, 46.0, 38.0], [50.0, 2.0, 60.0, 10.0]])
    labels = np.array([1, 13, 6])
    ignore = np.array([False, False, True])
    index = {lab: k for k, lab in enumerate(SMALL.labels)}
    t = make_targets(boxes, labels, ignore, SMALL.padded, index)
    assert t["heat"].shape == (12, 16) and t["heat"].max() == 1.0 and t["centre"].sum() == 2
    assert t["ignore"][0:3, 12:15].all()  # the ignored box's cells carry no loss
    # a "perfect" network output from the targets decodes to the two counted boxes
    out = torch.full((1, 18, 12, 16), -12.0)
    h = np.clip(t["heat"], 1e-6, 1 - 1e-6)
    out[0, 0] = torch.from_numpy(np.log(h / (1 - h)) * (t["centre"] + 0.2 * (1 - t["centre"])))
    out[0, 1:3] = torch.from_numpy(t["size"])
    out[0, 3:5] = torch.from_numpy(t["off"])
    cls = torch.from_numpy(t["cls"])
    for k in range(13):
        out[0, 5 + k] = torch.where(cls == k, 8.0, 0.0)
    d = decode(out, SMALL, score_threshold=0.5)[0]
    assert len(d) == 2
    order = np.argsort(d.boxes[:, 0])
    np.testing.assert_allclose(d.boxes[order], boxes[:2], atol=0.05)
    np.testing.assert_array_equal(d.labels[order], [1, 13])


def test_loss_and_a_few_training_steps_reduce_it():
    torch.manual_seed(0)
    net = DetectorNet(SMALL)
    opt = torch.optim.AdamW(net.parameters(), 3e-3)
    index = {lab: k for k, lab in enumerate(SMALL.labels)}
    rng = np.random.default_rng(0)
    imgs, targets = [], []
    for _ in range(4):
        img = np.full((48, 64, 3), 40, np.uint8)
        x0, y0 = int(rng.integers(0, 40)), int(rng.integers(0, 24))
        img[y0:y0 + 16, x0:x0 + 12] = 220
        imgs.append(img)
        targets.append(make_targets(np.array([[x0, y0, x0 + 12, y0 + 16]], float), np.array([4]), np.array([False]),
                                    (64, 48), index))
    x = torch.from_numpy(np.stack(imgs)).permute(0, 3, 1, 2).float() / 255
    t = {k: torch.from_numpy(np.stack([tt[k] for tt in targets])) for k in TARGET_KEYS}
    losses = []
    for _ in range(60):
        loss, parts = detection_loss(net(x), t)
        assert set(parts) == {"loss", "heat", "size", "offset", "class"} and np.isfinite(parts["loss"])
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(parts["loss"])
    assert losses[-1] < 0.5 * losses[0]
    cw, ch = TrainConfig().crop  # training crops fit inside the default input and keep its stride
    assert cw <= DetectorConfig().width and ch <= DetectorConfig().height and cw % 16 == 0 and ch % 16 == 0


def test_fused_batchnorm_gives_the_same_outputs():
    torch.manual_seed(1)
    net = DetectorNet(SMALL)
    net.train()
    with torch.no_grad():  # settle BN statistics away from their defaults
        for _ in range(3):
            net(torch.rand(4, 3, 48, 64))
    net.eval()
    x = torch.rand(2, 3, 48, 64)
    with torch.no_grad():
        ref = net(x)
        import copy

        fused = fuse_bn(copy.deepcopy(net))
        assert not any(isinstance(m, torch.nn.BatchNorm2d) for m in fused.modules())
        np.testing.assert_allclose(fused(x).numpy(), ref.numpy(), atol=1e-4)


def test_bad_images_are_refused_clearly(det):
    good = images(1)[0]
    with pytest.raises(DetectorError, match="uint8"):
        det.detect(good.astype(np.float32))
    with pytest.raises(DetectorError, match=r"100 x 40 px but this detector takes 64 x 40"):
        det.detect(np.zeros((40, 100, 3), np.uint8))
    with pytest.raises(DetectorError, match=r"shape \(H, W, 3\)"):
        det.detect(np.zeros((40, 64), np.uint8))
    with pytest.raises(DetectorError, match="numpy array"):
        det.detect(torch.zeros(40, 64, 3, dtype=torch.uint8))


def test_checkpoint_round_trip(det, tmp_path):
    det.meta = {"note": "test", "version": 1}
    p = det.save(tmp_path / "det.pt")
    back = Detector.load(p)
    assert back.config == det.config and back.meta == det.meta
    ims = images(2, seed=5)
    np.testing.assert_allclose(back.raw(ims).numpy(), det.raw(ims).numpy(), atol=1e-6)
    raw = torch.load(p, weights_only=True)
    assert raw["format"] == "graspfusion.vision.detector" and raw["input_size"] == [64, 40]
    assert raw["labels"] == list(range(1, 14)) and raw["label_names"][0] == "large_diameter"


@pytest.mark.filterwarnings("ignore:Detected pickle protocol")
def test_bad_checkpoints_are_refused_by_name(det, tmp_path):
    with pytest.raises(DetectorError, match=r"missing\.pt: checkpoint not found"):
        Detector.load(tmp_path / "missing.pt")
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(b"PK\x03\x04 not really a zip" * 10)
    with pytest.raises(DetectorError, match=r"corrupt\.pt: not a readable detector checkpoint"):
        Detector.load(corrupt)
    good = det.save(tmp_path / "good.pt")
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(good.read_bytes()[:2000])
    with pytest.raises(DetectorError, match=r"truncated\.pt: not a readable"):
        Detector.load(truncated)
    foreign = tmp_path / "foreign.pt"
    torch.save({"model": {"w": torch.zeros(3)}}, foreign)
    with pytest.raises(DetectorError, match=r"foreign\.pt: field 'format'"):
        Detector.load(foreign)
    code = tmp_path / "code.pt"
    with open(code, "wb") as f:
        pickle.dump(np.random.default_rng(0), f)  # not loadable with weights_only
    with pytest.raises(DetectorError, match=r"code\.pt: not a readable"):
        Detector.load(code)
    state = det.state()
    for change, match in ((dict(version=99), "field 'version'"), (dict(input_size=[10, 10]), "field 'input_size'"),
                          (dict(config={**state["config"], "neck": 5}), "field 'state_dict'"),
                          (dict(config={"width": 3}), "field 'config'"),
                          (dict(config={**state["config"], "neck": 10 ** 6}), "field 'config'"),  # no huge allocation
                          (dict(labels=None), "field 'labels'")):
        p = tmp_path / "x.pt"
        ck = {**state, **change}
        ck["sha256"] = checkpoint_sha256(ck)  # past the checksum: the field checks themselves
        torch.save(ck, p)
        with pytest.raises(DetectorError, match=match):
            Detector.load(p)
    # the checksum: a changed weight or entry, or none at all, in a version 2 checkpoint
    w = {k: v.clone() for k, v in state["state_dict"].items()}
    first = next(k for k, v in w.items() if v.is_floating_point())
    w[first].view(-1)[0] += 1e-6
    for ck in ({**state, "state_dict": w}, {**state, "meta": {"preset": "x"}},
               {k: v for k, v in state.items() if k != "sha256"}):
        torch.save(ck, tmp_path / "x.pt")
        with pytest.raises(DetectorError, match=r"x\.pt: field 'sha256'"):
            Detector.load(tmp_path / "x.pt")
    v1 = {k: v for k, v in state.items() if k != "sha256"}  # version 1: no checksum, still read
    torch.save({**v1, "version": 1}, tmp_path / "v1.pt")
    assert Detector.load(tmp_path / "v1.pt").config == det.config


def test_ranked_lists_each_box_for_its_top_labels():
    probs = np.array([[0.7, 0.2, 0.1] + [0.0] * 10, [0.05, 0.005, 0.945] + [0.0] * 10])
    d = Detections(np.array([[0, 0, 10, 10], [20, 20, 30, 40]], float), np.array([0.9, 0.5]), probs,
                   np.array([1, 3]))
    boxes, labels, scores = d.ranked(top_k=3, min_prob=0.01)
    # box 0: labels 1, 2, 3; box 1: labels 3, 1 (label 2's 0.005 is below min_prob)
    assert labels.tolist() == [1, 2, 3, 3, 1]
    np.testing.assert_allclose(scores, [0.63, 0.18, 0.09, 0.4725, 0.025])
    np.testing.assert_array_equal(boxes[3], [20, 20, 30, 40])
    assert d.ranked(top_k=1)[1].tolist() == [1, 3]
    empty = Detections(np.zeros((0, 4)), np.zeros(0), np.zeros((0, 13)), np.zeros(0, int))
    assert [len(a) for a in empty.ranked()] == [0, 0, 0]


def test_targets_weight_every_object_equally():
    index = {lab: k for k, lab in enumerate(GRASP_LABELS)}
    boxes = np.array([[4, 4, 100, 60], [110, 20, 118, 32]], float)  # a big box and a die-sized one
    t = make_targets(boxes, np.array([9, 6]), np.array([False, False]), (128, 64), index)
    big = t["cls"] == index[9]
    small = t["cls"] == index[6]
    assert big.sum() > 20 * small.sum() > 0  # the big object owns far more cells ...
    np.testing.assert_allclose([t["wsz"][big].sum(), t["wsz"][small].sum()], [1.0, 1.0], rtol=1e-5)  # ... same weight
    assert t["wsz"][~(big | small)].sum() == 0


def test_bfloat16_inference_is_close_to_float32(det):
    imgs = images(2, det.config, seed=3)
    det.precision = "float32"
    ref = det.raw(imgs)
    det.precision = "bfloat16"
    out = det.raw(imgs)
    assert out.dtype == torch.float32 and out.shape == ref.shape
    assert float((out - ref).abs().max()) < 0.05 * float(ref.abs().max()) + 0.05
    det.precision = "auto"
    assert det.inference_dtype in (torch.float32, torch.bfloat16)
    with pytest.raises(DetectorError, match="precision must be one of"):
        det.precision = "float16"


def test_initial_weights_follow_the_seed_not_the_global_generator():
    torch.manual_seed(1)
    a = DetectorNet(SMALL, seed=3).state_dict()
    torch.manual_seed(2)
    b = DetectorNet(SMALL, seed=3).state_dict()
    c = DetectorNet(SMALL, seed=4).state_dict()
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert not all(torch.equal(a[k], c[k]) for k in a)
    # the global generator is neither used nor advanced: its state before and after a build
    # is the same, and the next global draw is the one it would have been without the build
    torch.manual_seed(1)
    before = torch.random.get_rng_state()
    DetectorNet(SMALL, seed=3)
    assert torch.equal(torch.random.get_rng_state(), before)
    after_build = torch.rand(4)
    torch.manual_seed(1)
    assert torch.equal(torch.rand(4), after_build)
