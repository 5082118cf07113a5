"""Synthetic gaze (sim/gaze.py): it lands on the fixated object in the rendered image, leads the
hand, moves to the destination and back towards rest, has blinks with confidence 0, accuracy
error and jitter of the configured size, calibration drift, and is reproducible."""

import math

import numpy as np
import pytest

from intent.vision.gaze_io import image_to_norm, norm_to_image
from sim import gaze as G
from sim.catalog import Catalog
from sim.protocol import Subject
from sim.render import Renderer, object_boxes
from sim.scene import Scene
from sim.trial import oracle_commands, run_trial, setup_trial

OBJ = "water_bottle"


@pytest.fixture(scope="module")
def scene():
    return Scene([Catalog()[OBJ]])


@pytest.fixture(scope="module")
def renderer(scene):
    r = Renderer(scene, width=256)
    yield r
    r.close()


def setup(scene, trial=1, subject=0, session="cw"):
    return setup_trial(scene.preshapes, scene.objects[OBJ].spec, session, trial, Subject.from_seed(0, subject), 0)


def test_gaze_is_on_the_object_then_on_the_destination(scene, renderer):
    """Rendered frames of a physical trial: while the object is fixated, the gaze point (error
    free and with the default errors) is inside the object's segmentation box."""
    st = setup(scene)
    trace = G.GazeSynth(scene).trial(st)
    exact = G.GazeSynth(scene, G.GazeConfig(accuracy_deg=0, jitter_deg=0, noise_deg=0)).trial(st)
    W, H = renderer.width, renderer.height
    checked = {"object": 0, "destination": 0}
    mo = st.motion

    def on_step(k):
        if k % 40:
            return
        i = int(trace.index_at(k * mo.dt))
        name = G.TARGET_NAMES[trace.target[i]]
        if name == "object" or (name == "destination" and k * mo.dt > mo.events["placed"]):
            box = object_boxes(renderer.segmentation(), renderer.labels)[OBJ].box
            for tr in (exact, trace):
                if tr.gap[i]:
                    continue
                X, Y = norm_to_image(tr.true_xy[i] if tr is exact else tr.xy[i], W, H)
                slack = 0 if tr is exact else 2.0  # 0.6 deg is about 1.6 px at 256 px
                assert box[0] - slack <= X <= box[2] + slack and box[1] - slack <= Y <= box[3] + slack, (k, name, X, Y, box)
            checked[name] += 1

    run_trial(scene, st, oracle_commands(mo, st.spec.label), on_step=on_step)
    assert checked["object"] > 20 and checked["destination"] > 3


def test_gaze_leads_the_hand_and_follows_the_protocol(scene):
    for trial in range(6):
        for subject in range(3):
            st = setup(scene, trial, subject)
            tr = G.GazeSynth(scene).trial(st)
            ev, mo = tr.events, st.motion.events
            assert ev["object_lead"] >= 0.5 - 1e-9  # on the object >= 500 ms before the hand moves
            assert ev["fixation_object"] < mo["reach_onset"] - 0.5 + 1e-9
            assert mo["lift_onset"] - 0.3 < ev["saccade_destination"] < mo["placed"]  # during transport
            assert ev["saccade_rest"] >= mo["withdrawn"]
            i = tr.index_at([mo["reach_onset"], mo["grasp_onset"] - 0.01, mo["placed"] + 0.05, 3.95])
            assert [G.TARGET_NAMES[t] for t in tr.target[i]] == ["object", "object", "destination", "rest"]
            assert tr.n == 480 and np.allclose(np.diff(tr.t), 1 / 120)


def test_blinks_have_confidence_zero(scene):
    st = setup(scene)
    cfg = G.GazeConfig(blink_rate=60.0, dropout_rate=20.0)
    n_gaps = 0
    for seed in range(4):
        tr = G.GazeSynth(scene, cfg).trial(st, seed=seed)
        assert np.all(tr.confidence[tr.gap] == 0.0)
        assert np.all(tr.confidence[~tr.gap] > 0.0)
        # each gap lasts 100-300 ms (a 120 Hz sample is 8.3 ms)
        edges = np.flatnonzero(np.diff(np.r_[0, tr.gap.astype(int), 0]))
        for a, b in zip(edges[::2], edges[1::2]):
            n_gaps += 1
            dur = (b - a) / 120
            assert 0.1 - 2 / 120 <= dur <= 0.6 + 2 / 120  # two gaps may touch
    assert n_gaps >= 4
    quiet = G.GazeSynth(scene, G.GazeConfig(blink_rate=0, dropout_rate=0)).trial(st)
    assert not quiet.gap.any() and quiet.confidence.min() > 0.3


def _error_deg(tr, fov=(99.0, 53.0)):
    """Angular distance (deg) between measured and true gaze, per sample (pinhole camera)."""
    def ray(xy):
        x = (xy[:, 0] - 0.5) * 2 * math.tan(math.radians(fov[0] / 2))
        y = (xy[:, 1] - 0.5) * 2 * math.tan(math.radians(fov[1] / 2))
        r = np.column_stack([x, y, np.ones(len(x))])
        return r / np.linalg.norm(r, axis=1, keepdims=True)
    ok = ~tr.gap
    c = np.sum(ray(tr.xy[ok]) * ray(tr.true_xy[ok]), axis=1)
    return np.degrees(np.arccos(np.clip(c, -1, 1)))


def test_accuracy_and_jitter_sizes(scene):
    errs = []
    for seed in range(40):
        tr = G.GazeSynth(scene, G.GazeConfig(jitter_deg=0.0, noise_deg=0.0)).trial(setup(scene), seed=seed)
        fix = tr.target == G.TARGET_OBJECT
        errs.append(_error_deg(tr)[fix[~tr.gap]].mean())
    assert 0.45 < np.mean(errs) < 0.75  # mean accuracy error 0.6 deg
    tr = G.GazeSynth(scene, G.GazeConfig(accuracy_deg=0.0, noise_deg=0.0, jitter_deg=0.1)).trial(setup(scene))
    e = _error_deg(tr)
    assert 0.03 < np.median(e) < 0.3  # fixational jitter only


def test_calibration_drift_grows_with_session_time(scene):
    st = setup(scene)
    base = G.GazeConfig(accuracy_deg=0, jitter_deg=0, noise_deg=0, blink_rate=0, dropout_rate=0)
    for sev in (0.0, 1.0, 3.0):
        syn = G.GazeSynth(scene, base.replace(drift_severity=sev))
        early, late = syn.trial(st, session_time=0.0), syn.trial(st, session_time=600.0)
        e_late = _error_deg(late).mean()
        assert _error_deg(early).mean() < 0.05 + sev * 0.04
        assert e_late == pytest.approx(sev * base.drift_deg_per_min * 10, abs=0.15 + 0.05 * sev)


def test_reproducible_and_keyed(scene):
    a = G.GazeSynth(scene).trial(setup(scene, 2))
    b = G.GazeSynth(scene).trial(setup(scene, 2))
    np.testing.assert_array_equal(a.xy, b.xy)
    np.testing.assert_array_equal(a.confidence, b.confidence)
    c = G.GazeSynth(scene).trial(setup(scene, 3))
    assert not np.array_equal(a.confidence, c.confidence)
    before = scene.data.qpos.copy()
    G.GazeSynth(scene).trial(setup(scene, 4))
    np.testing.assert_array_equal(scene.data.qpos, before)  # never touches the scene's state


def test_coordinate_conventions_agree():
    uv = np.array([[0.0, 0.0], [319.0, 179.0], [12.3, 45.6]])
    xy = G.pixel_to_norm(uv, 320, 180)
    np.testing.assert_allclose(G.norm_to_pixel(xy, 320, 180), uv, atol=1e-9)
    # sim pixel centre (u, v) is intent's continuous point (u + 0.5, v + 0.5)
    np.testing.assert_allclose(norm_to_image(xy, 320, 180), uv + 0.5, atol=1e-9)
    np.testing.assert_allclose(image_to_norm(uv + 0.5, 320, 180), xy, atol=1e-12)
    assert xy[0, 1] > 0.99 and xy[1, 1] < 0.01  # origin bottom-left: top row has y near 1


def test_config_validation():
    with pytest.raises(ValueError, match="accuracy_deg"):
        G.GazeConfig(accuracy_deg=-1)
    with pytest.raises(ValueError, match="gap"):
        G.GazeConfig(gap=(0.3, 0.1))
    with pytest.raises(ValueError, match="rate"):
        G.GazeConfig(rate=0.5)
