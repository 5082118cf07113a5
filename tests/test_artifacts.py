"""Controlled artifacts (envs/artifacts.py): validation, the mapping onto the generators'
configurations, and what the head camera sees under occlusion and a lighting change."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from envs.artifacts import (FACTORS, check_artifacts, emg_config, gaze_config, occluder_pose, parse_artifact,
                            scene_decorator)
from envs.sweep import crossing, interpolate
from sim.emg import EmgSynthConfig
from sim.gaze import GazeConfig


def test_check_artifacts_validates_and_drops_zero_levels():
    assert check_artifacts({"occlusion": 0.5, "fatigue": 0}) == {"occlusion": 0.5}
    assert check_artifacts({}) == {}
    assert parse_artifact("electrode_shift=1.5") == ("electrode_shift", 1.5)
    with pytest.raises(ValueError, match="unknown factor 'glare'"):
        check_artifacts({"glare": 1})
    with pytest.raises(ValueError, match=r"dead_channel severity must be 0 \.\. 1"):
        check_artifacts({"dead_channel": 1.5})
    with pytest.raises(ValueError, match="gaze_noise severity must be >= 0"):
        check_artifacts({"gaze_noise": -0.1})
    with pytest.raises(ValueError, match="needs a number"):
        check_artifacts({"fatigue": "lots"})
    with pytest.raises(ValueError, match="expected NAME=LEVEL"):
        parse_artifact("fatigue")
    assert {f.side for f in FACTORS.values()} == {"emg", "vision"} and len(FACTORS) == 10


def test_factors_map_onto_the_generators_artifact_models():
    base = EmgSynthConfig.preset("default")
    assert emg_config(base, {}) is base
    c = emg_config(base, {"electrode_shift": 1.2, "fatigue": 0.5, "motion_artifacts": 0.3, "emg_noise": 2.0,
                          "dead_channel": 1.0})
    assert (c.electrode_shift_cm, c.electrode_shift_session) == (1.2, 0)  # every test trial, both sessions
    assert (c.fatigue, c.motion_artifact, c.bad_channel, c.bad_channel_mode, c.bad_channel_session) == \
        (0.5, 0.3, 1.0, "dead", 0)
    assert c.noise_floor_uv == pytest.approx(np.hypot(base.noise_floor_uv, 2.0))
    changed = {f.name for f in dataclasses.fields(c) if getattr(c, f.name) != getattr(base, f.name)}
    assert changed == {"electrode_shift_cm", "electrode_shift_session", "fatigue", "motion_artifact",
                       "noise_floor_uv", "bad_channel"}  # (bad_channel_session is 0 already)
    g0 = GazeConfig()
    assert gaze_config(g0, {"occlusion": 1.0}) is g0
    g = gaze_config(g0, {"gaze_noise": 0.5, "gaze_dropout": 30, "calibration_drift": 2})
    assert (g.noise_deg, g.dropout_rate, g.drift_severity) == (g0.noise_deg + 0.5, g0.dropout_rate + 30, 2.0)


def test_sweep_headline_crossing_and_interpolation():
    lv = [0, 1, 2, 3]
    assert crossing(lv, [0.9, 0.8, 0.5, 0.2]) == pytest.approx(1 + (0.8 - 0.6) / 0.3)
    assert crossing(lv, [0.9, 0.8, 0.7, 0.65]) is None
    assert crossing(lv, [0.5, 0.4, 0.3, 0.2]) == 0.0
    assert crossing(lv, [0.9, None, 0.5, 0.2]) == pytest.approx(0 + 0.3 / 0.4 * 2)
    assert interpolate(lv, [1.0, 0.8, 0.6, 0.4], 1.5) == pytest.approx(0.7)


def test_occluder_covers_the_asked_fraction_of_the_target_width():
    cam, centre = np.array([0.0, 0.0, 1.5]), np.array([0.6, 0.0, 0.9])
    for sev in (0.0, 0.5, 1.0):
        pos, r_o, h_o = occluder_pose(cam, centre, 0.04, 0.1, sev)
        # seen from the camera, in the angular units of the target's half width
        v = centre - cam
        t = 0.04 / np.linalg.norm(v[:2])
        lateral = np.cross(v, [0, 0, 1])
        lateral /= np.linalg.norm(lateral)
        fwd = np.array([v[0], v[1], 0.0]) / np.linalg.norm(v[:2])
        depth = np.dot(pos - cam, fwd)  # along the horizontal line of sight
        off = np.dot(pos - cam, lateral) / depth
        half = r_o / depth
        overlap = (min(off + half, t) - max(off - half, -t)) / (2 * t)
        assert overlap == pytest.approx(sev, abs=1e-9)


@pytest.fixture(scope="module")
def world_mid_trial():
    from envs.world import World
    from sim.catalog import Catalog
    from sim.protocol import Subject
    from sim.trial import TrialStepper, setup_trial

    spec = Catalog()["water_bottle"]
    w = World(spec, size=(320, 180))
    setup = setup_trial(w.scene.preshapes, spec, "cw", 0, Subject.from_seed(0, 0), 0)
    st = TrialStepper(w.scene, setup).start()
    for _ in range(40):
        st.step()
    yield w
    w.close()


def test_occlusion_hides_the_target_and_leaves_the_physics_alone(world_mid_trial):
    w = world_mid_trial
    spec = w.spec
    target = w.scene.objects[spec.name].geoms
    qpos = w.scene.data.qpos.copy()
    visible = {}
    for sev in (0.0, 0.5, 1.0):
        deco = scene_decorator({"occlusion": sev} if sev else {}, w.scene, spec.name)
        seg = w.renderer.render(rgb=False, segmentation=True, decorate=deco).segmentation
        visible[sev] = int(np.isin(seg, target).sum())
    assert visible[0.0] > 200
    assert 0.25 * visible[0.0] < visible[0.5] < 0.75 * visible[0.0]
    assert visible[1.0] < 0.05 * visible[0.0]
    np.testing.assert_array_equal(w.scene.data.qpos, qpos)
    assert scene_decorator({"fatigue": 1.0}, w.scene, spec.name) is None  # EMG factors draw nothing


def test_lighting_dims_and_warms_the_image(world_mid_trial):
    w = world_mid_trial
    clean = w.render().astype(float)
    means = []
    for sev in (0.0, 0.5, 1.0):
        w.decorate = scene_decorator({"lighting": sev} if sev else {}, w.scene, w.spec.name)
        img = w.render().astype(float)
        means.append(img.reshape(-1, 3).mean(0))
    w.decorate = None
    np.testing.assert_array_equal(w.render().astype(float), clean)  # nothing stays changed
    lum = [m.mean() for m in means]
    assert lum[0] > lum[1] > lum[2] and lum[2] < 0.6 * lum[0]
    warmth = [m[0] / m[2] for m in means]  # red over blue
    assert warmth[0] < warmth[1] < warmth[2]


def test_training_stages_see_the_artifacts_only_when_asked(tmp_path):
    from envs.protocol_run import RunConfig

    kw = dict(preset="tiny", out=str(tmp_path / "run"))
    clean = RunConfig(**kw).resolved()
    c = RunConfig(artifacts={"fatigue": 1.0, "occlusion": 0.0}, **kw).resolved()
    assert c.artifacts == {"fatigue": 1.0}
    assert c.levels(training=False) == {"fatigue": 1.0} and c.levels(training=True) == {}
    # decoders and calibration are those of the clean run; the test trials are not
    assert c.training_config().result_key() == clean.result_key() != c.result_key()
    u = RunConfig(artifacts={"fatigue": 1.0}, artifacts_in_training=True, **kw).resolved()
    assert u.levels(training=True) == {"fatigue": 1.0}
    assert u.training_config().result_key() not in (clean.result_key(), c.result_key())
    with pytest.raises(ValueError, match="unknown factor"):
        RunConfig(artifacts={"rain": 1.0}, **kw).resolved()
