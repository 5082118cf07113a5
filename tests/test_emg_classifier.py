"""Classifiers: GGS-phase training sets, full probability vectors, fast path, skops files."""

import collections
import importlib.metadata
import os
import warnings
import zipfile
from dataclasses import asdict
from types import SimpleNamespace

import numpy as np
import pytest
import sklearn
import skops.io as sio
from sklearn.ensemble import ExtraTreesClassifier, RandomForestClassifier

from intent.emg import classifier as clf
from intent.emg.classifier import (
    FastForest, ForestParams, GESTURE_CLASSES, ModelFileError, PHASE_CLASSES, load_model, save_model, train_emg_model,
)
from intent.emg.config import EmgConfig
from intent.emg.features import feature_names
from intent.taxonomy import PHASE_IDS, PHASES

CFG = EmgConfig.generic(4, fs=1000.0)  # 12 features


def toy_windows(seed=0, n=900):
    """Features whose mean depends on grasp and phase; return windows carry their own grasp (13)."""
    rng = np.random.default_rng(seed)
    phases = rng.integers(0, 4, n)
    grasp = rng.choice([2, 6, 11], n)
    grasp[phases == PHASE_IDS["return"]] = 13  # seen only in return windows
    X = rng.standard_normal((n, 12)) * 0.5 + 0.4 * grasp[:, None] * (np.arange(12) % 3 == 0) + phases[:, None]
    return X, phases, grasp


@pytest.fixture(scope="module")
def model():
    X, phases, grasp = toy_windows()
    return train_emg_model(X, phases, grasp, CFG, mvc_max=np.ones(4), seed=3)


def test_gesture_forest_never_sees_return_windows(model):
    assert 13 not in model.gesture.classes_
    assert set(model.gesture.classes_) == {0, 2, 6, 11}
    assert set(model.phase.classes_) == set(PHASE_CLASSES)  # the phase forest trains on all four
    assert model.info["n_gesture_windows"] + (toy_windows()[1] == PHASE_IDS["return"]).sum() == 900


def test_probabilities_cover_all_classes(model):
    X = toy_windows(seed=1, n=50)[0]
    g = model.gesture_proba(X)
    p = model.phase_proba(X)
    assert g.shape == (50, len(GESTURE_CLASSES)) and p.shape == (50, len(PHASE_CLASSES))
    np.testing.assert_allclose(g.sum(axis=1), 1.0)
    assert np.all(g[:, [1, 3, 4, 5, 7, 8, 9, 10, 12, 13]] == 0.0)
    np.testing.assert_allclose(g[:, [0, 2, 6, 11]], model.gesture.predict_proba(X))


def test_fast_single_sample_path_equals_predict_proba(model):
    X = toy_windows(seed=2, n=200)[0]
    g = model.gesture_proba(X)
    p = model.phase_proba(X)
    fast_g = np.array([model.gesture_proba_one(x) for x in X])
    fast_p = np.array([model.phase_proba_one(x) for x in X])
    assert np.abs(fast_g - g).max() <= 1e-12
    assert np.abs(fast_p - p).max() <= 1e-12
    ff = FastForest(model.gesture, GESTURE_CLASSES)
    with pytest.raises(ValueError, match="expected 12 features"):
        ff.predict_proba_one(np.zeros(11))


def test_training_is_deterministic_given_the_seed():
    X, phases, grasp = toy_windows(seed=4, n=300)
    a = train_emg_model(X, phases, grasp, CFG, seed=9)
    b = train_emg_model(X, phases, grasp, CFG, seed=9)
    c = train_emg_model(X, phases, grasp, CFG, seed=10)
    np.testing.assert_array_equal(a.gesture_proba(X), b.gesture_proba(X))
    assert not np.array_equal(a.gesture_proba(X), c.gesture_proba(X))


def test_depth_knob_bounds_model_size():
    X, phases, grasp = toy_windows(seed=5, n=600)
    full = train_emg_model(X, phases, grasp, CFG, seed=1)
    small = train_emg_model(X, phases, grasp, CFG, seed=1, params=ForestParams(max_depth=4))
    assert small.n_nodes()["gesture"] < full.n_nodes()["gesture"]
    assert all(e.tree_.max_depth <= 4 for e in small.gesture.estimators_)


def test_skops_round_trip(model, tmp_path):
    path = save_model(model, tmp_path / "subject0.skops")
    assert sorted(os.listdir(tmp_path)) == ["subject0.skops"]  # no temporary file left behind
    with zipfile.ZipFile(path) as z:  # a skops archive, not a pickle
        assert "schema.json" in z.namelist()
    loaded = load_model(path, fs=1000.0, channels=list(CFG.channels))
    X = toy_windows(seed=6, n=40)[0]
    np.testing.assert_array_equal(loaded.gesture_proba(X), model.gesture_proba(X))
    np.testing.assert_array_equal(loaded.phase_proba(X), model.phase_proba(X))
    assert loaded.config == CFG
    np.testing.assert_array_equal(loaded.mvc_max, np.ones(4))
    assert loaded.info["seed"] == 3 and loaded.info["path"] == str(path)


def test_model_mismatch_errors_name_file_and_field(model, tmp_path):
    path = save_model(model, tmp_path / "m.skops")
    with pytest.raises(ModelFileError, match=r"field 'channels': 8 channels.*m\.skops expects 4"):
        load_model(path, channels=8)
    with pytest.raises(ModelFileError, match=r"field 'fs': 1562.5 Hz.*m\.skops was trained at 1000 Hz"):
        load_model(path, fs=1562.5)
    with pytest.warns(UserWarning, match="channel names"):
        model.check_compatible(1000.0, ["a", "b", "c", "d"], source="rec.npz")


def test_corrupt_and_foreign_files_are_refused(model, tmp_path):
    import skops.io as sio
    from sklearn.tree import DecisionTreeClassifier

    good = save_model(model, tmp_path / "good.skops").read_bytes()
    cases = {
        "empty.skops": (b"", "file is empty"),
        "garbage.skops": (b"not a zip at all", "not a skops model file"),
        "truncated.skops": (good[: len(good) // 2], "not a skops model file"),
    }
    for name, (content, message) in cases.items():
        (tmp_path / name).write_bytes(content)
        with pytest.raises(ModelFileError, match=rf"{name}: .*{message}|{name}: {message}"):
            load_model(tmp_path / name)
    sio.dump({"format": "something-else"}, tmp_path / "foreign.skops")
    with pytest.raises(ModelFileError, match=r"foreign\.skops: field 'format'"):
        load_model(tmp_path / "foreign.skops")
    sio.dump(DecisionTreeClassifier().fit([[0], [1]], [0, 1]), tmp_path / "tree.skops")
    with pytest.raises(ModelFileError, match=r"tree\.skops: field 'format'"):
        load_model(tmp_path / "tree.skops")
    with pytest.raises(ModelFileError, match="no such model file"):
        load_model(tmp_path / "missing.skops")


# --- fast path against scikit-learn on small forests (each builds in milliseconds) -------------


def spread(forest, X, classes):
    """``forest.predict_proba`` placed in the columns of ``classes``, computed independently."""
    p = forest.predict_proba(X)
    out = np.zeros((len(X), len(classes)))
    for j, c in enumerate(forest.classes_):
        out[:, list(classes).index(c)] = p[:, j]
    return out


def assert_fast_equals_sklearn(forest, classes, X, tol=1e-12):
    ff = FastForest(forest, classes)
    fast = np.array([ff.predict_proba_one(x) for x in X])
    want = spread(forest, X, classes)
    assert fast.shape == want.shape
    assert np.abs(fast - want).max() <= tol
    return ff


def small_forest(n=300, n_features=3, labels=(1, 3, 4, 6, 9), seed=0, **kw):
    rng = np.random.default_rng(seed)
    X = rng.standard_normal((n, n_features))
    y = rng.choice(labels, n)
    kw.setdefault("n_estimators", 5)
    return ExtraTreesClassifier(random_state=seed, **kw).fit(X, y), X


def test_fast_forest_equals_predict_proba_on_deep_and_depth_bounded_forests():
    classes = (9, 0, 6, 4, 2, 3, 1, 7)  # not sorted, with classes the forest never saw
    rng = np.random.default_rng(7)
    for kw in ({}, {"max_depth": 12}):
        forest, X = small_forest(**kw)
        depths = [e.tree_.max_depth for e in forest.estimators_]
        assert min(depths) >= 12  # paths run past the every-8-levels early stop
        # every leaf is reached by some training sample, so all path lengths are exercised
        Xs = np.vstack([X, rng.standard_normal((100, 3)) * 2])
        ff = assert_fast_equals_sklearn(forest, classes, Xs)
        assert ff.n_trees == 5 and ff.n_features == 3 and ff.n_classes == len(classes)
        assert ff.n_nodes == sum(e.tree_.node_count for e in forest.estimators_)
        # a (1, n_features) row is the same sample
        np.testing.assert_array_equal(ff.predict_proba_one(Xs[:1]), ff.predict_proba_one(Xs[0]))


def test_fast_forest_single_feature_and_single_tree():
    forest, X = small_forest(n=60, n_features=1, labels=(0, 1), n_estimators=3)
    assert_fast_equals_sklearn(forest, (0, 1), np.vstack([X, [[10.0]], [[-10.0]]]))
    forest, X = small_forest(n=60, labels=(2, 5), n_estimators=1)
    assert_fast_equals_sklearn(forest, (5, 2), X)


def test_fast_forest_thresholds_compare_like_sklearn():
    """``<=`` goes left, and the sample is cast to float32 before comparing, as in sklearn."""
    forest, _ = small_forest(n=200, labels=(0, 1, 2), seed=3)
    for e in forest.estimators_:  # a float32-exact root threshold, so a sample can sit on it
        e.tree_.threshold[0] = 0.25
    on = np.full(3, 0.25)
    above = np.full(3, np.nextafter(0.25, 1.0))  # float64 above, float32 equal to 0.25
    below = np.full(3, np.nextafter(0.25, 0.0))
    ff = assert_fast_equals_sklearn(forest, (0, 1, 2), np.array([on, above, below, on + 1e-6, on - 1e-6]))
    # the root split matters here: the subtrees on either side predict differently
    assert not np.allclose(ff.predict_proba_one(on), ff.predict_proba_one(on + 1e-6))
    np.testing.assert_array_equal(ff.predict_proba_one(above), ff.predict_proba_one(on))


def test_fast_forest_normalises_leaf_counts_of_older_sklearn():
    """scikit-learn < 1.4 stored class counts in ``tree_.value``; the fast path normalises them."""
    forest, X = small_forest(n=200, labels=(0, 1, 2), min_samples_leaf=5, seed=4)

    def counted(est):
        t = est.tree_
        counts = np.round(t.value * t.weighted_n_node_samples[:, None, None])
        assert counts.max() > 1  # leaves hold several samples: counts differ from fractions
        return SimpleNamespace(tree_=SimpleNamespace(
            node_count=t.node_count, children_left=t.children_left, children_right=t.children_right,
            feature=t.feature, threshold=t.threshold, value=counts, max_depth=t.max_depth))

    old = SimpleNamespace(classes_=forest.classes_, n_features_in_=3,
                          estimators_=[counted(e) for e in forest.estimators_])
    ff = FastForest(old, (0, 1, 2))
    fast = np.array([ff.predict_proba_one(x) for x in X])
    assert np.abs(fast - forest.predict_proba(X)).max() <= 1e-12


def test_fast_forest_refuses_classes_outside_its_list():
    forest, _ = small_forest(n=40, labels=(0, 13), n_estimators=1)
    with pytest.raises(ValueError):
        FastForest(forest, GESTURE_CLASSES[:13])
    assert FastForest(forest, GESTURE_CLASSES).n_classes == 14


# --- forest settings, package versions -----------------------------------------------------------


def test_forest_params_build_passes_every_setting():
    est = ForestParams(n_estimators=7, min_samples_split=5, max_depth=9, min_samples_leaf=3).build(np.int64(11))
    p = est.get_params()
    assert isinstance(est, ExtraTreesClassifier)
    assert (p["n_estimators"], p["min_samples_split"], p["max_depth"], p["min_samples_leaf"]) == (7, 5, 9, 3)
    assert p["random_state"] == 11 and type(p["random_state"]) is int and p["n_jobs"] == 1
    assert ForestParams() == ForestParams(n_estimators=50, min_samples_split=2, max_depth=None, min_samples_leaf=1)


def test_package_versions_names_each_distribution(monkeypatch):
    got = clf.package_versions()
    assert list(got) == ["graspfusion", "scikit-learn", "numpy", "scipy", "skops"]
    assert got["scikit-learn"] == sklearn.__version__ == importlib.metadata.version("scikit-learn")
    assert got["numpy"] == importlib.metadata.version("numpy")
    real = importlib.metadata.version

    def version(dist):
        if dist == "skops":
            raise importlib.metadata.PackageNotFoundError(dist)
        return real(dist)

    monkeypatch.setattr(importlib.metadata, "version", version)
    got = clf.package_versions()
    assert got["skops"] == "unknown" and got["scipy"] == real("scipy")


# --- training: labels, masks, seeds, metadata, refusals --------------------------------------------

TINY = ForestParams(n_estimators=3, max_depth=6)


def tiny_windows(n=80, seed=0):
    return toy_windows(seed=seed, n=n)


def test_training_labels_windows_by_phase_and_trial():
    """Rest windows are gesture 0 whatever their trial; reach/grasp windows carry the trial's grasp."""
    rng = np.random.default_rng(1)
    X = rng.standard_normal((60, 12))  # distinct windows: fully grown trees reproduce their labels
    phases = np.tile([0, 1, 2, 3], 15)
    grasp = np.repeat([5, 8, 0], 20)
    grasp[phases == 0] = 5  # rest windows of every trial claim grasp 5
    m = train_emg_model(X, phases.tolist(), grasp.tolist(), CFG, params=ForestParams(n_estimators=2))
    want = np.where(phases == 0, 0, grasp)
    keep = phases != 3
    np.testing.assert_array_equal(m.gesture.predict(X[keep]), want[keep])
    np.testing.assert_array_equal(m.phase.predict(X), phases)
    assert m.gesture.classes_.dtype.kind == "i" and m.phase.classes_.dtype.kind == "i"
    assert m.info["n_gesture_windows"] == 45 and m.info["n_phase_windows"] == 60


def test_training_phase_selection_and_metadata():
    X, phases, grasp = tiny_windows()
    m = train_emg_model(X, phases, grasp, CFG, params=TINY, seed=5, gesture_train_phases=("grasp",),
                        phase_train_phases=("reach", "grasp"), info={"subject": 3})
    assert 0 not in m.gesture.classes_  # no rest windows in the gesture set
    assert list(m.phase.classes_) == [PHASE_IDS["reach"], PHASE_IDS["grasp"]]
    n_grasp = int((phases == PHASE_IDS["grasp"]).sum())
    n_reach = int((phases == PHASE_IDS["reach"]).sum())
    assert m.info == {"subject": 3, "seed": 5, "gesture_train_phases": ["grasp"],
                      "phase_train_phases": ["reach", "grasp"], "n_gesture_windows": n_grasp,
                      "n_phase_windows": n_grasp + n_reach}
    assert m.params == TINY and m.mvc_max is None
    d = train_emg_model(X, phases, grasp, CFG, params=TINY, mvc_max=[2.0, 3.0, 4.0, 5.0])
    assert d.info == {"seed": 0, "gesture_train_phases": ["rest", "reach", "grasp"],
                      "phase_train_phases": list(PHASES),
                      "n_gesture_windows": int((phases != PHASE_IDS["return"]).sum()), "n_phase_windows": 80}
    assert isinstance(d.mvc_max, np.ndarray) and d.mvc_max.dtype == np.float64
    np.testing.assert_array_equal(d.mvc_max, [2.0, 3.0, 4.0, 5.0])


def test_training_seeds_both_forests_from_one_seed_sequence():
    X, phases, grasp = tiny_windows()
    default = train_emg_model(X, phases, grasp, CFG, params=TINY)
    seed_g, seed_p = np.random.SeedSequence(0).generate_state(2)
    assert default.gesture.random_state == int(seed_g) and default.phase.random_state == int(seed_p)
    m = train_emg_model(X, phases, grasp, CFG, params=TINY, seed=np.int64(12))
    seed_g, seed_p = np.random.SeedSequence(12).generate_state(2)
    assert m.gesture.random_state == int(seed_g) and m.phase.random_state == int(seed_p)
    assert m.gesture.get_params()["n_estimators"] == 3 and m.phase.get_params()["max_depth"] == 6


def test_training_refuses_bad_inputs_before_fitting(monkeypatch):
    X, phases, grasp = tiny_windows(n=40)

    def no_fit(self, random_state):
        raise AssertionError("a forest was built for refused input")

    monkeypatch.setattr(ForestParams, "build", no_fit)
    nan = X.copy()
    nan[3, 4] = np.nan
    inf = X.copy()
    inf[0, 0] = np.inf
    bad = {
        "1-D features": (X[0], phases[:1], grasp[:1], {}),
        "wrong width": (X[:, :11], phases, grasp, {}),
        "short phases": (X, phases[:-1], grasp, {}),
        "short grasp labels": (X, phases, grasp[:-1], {}),
        "one phase": (X, phases[:1], grasp, {}),  # lengths that would broadcast
        "one grasp label": (X, phases, grasp[:1], {}),
        "NaN": (nan, phases, grasp, {}),
        "inf": (inf, phases, grasp, {}),
        "phase id 4": (X, np.where(np.arange(40) == 5, 4, phases), grasp, {}),
        "phase id -1": (X, np.where(np.arange(40) == 5, -1, phases), grasp, {}),
        "grasp 14": (X, phases, np.where(np.arange(40) == 2, 14, grasp), {}),
        "grasp -1": (X, phases, np.where(np.arange(40) == 2, -1, grasp), {}),
        "no gesture windows": (X[phases == 1], phases[phases == 1], grasp[phases == 1],
                               {"gesture_train_phases": ("grasp",)}),
        "no phase windows": (X[phases == 1], phases[phases == 1], grasp[phases == 1],
                             {"phase_train_phases": ("return",)}),
    }
    for case, (f, p, g, kw) in bad.items():
        with pytest.raises(ValueError):
            train_emg_model(f, p, g, CFG, **kw)
            pytest.fail(case)


# --- the model object ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def tiny():
    X, phases, grasp = tiny_windows()
    return train_emg_model(X, phases, grasp, CFG, mvc_max=np.ones(4), params=TINY, seed=2, info={"subject": 7})


def test_model_batch_paths_check_their_input(tiny):
    X = tiny_windows(seed=3, n=5)[0]
    for proba in (tiny.gesture_proba, tiny.phase_proba):
        np.testing.assert_array_equal(proba(X.tolist()), proba(X))
        for bad in (X[0], X[:, :11], np.where(np.arange(12) == 3, np.nan, X), np.where(np.arange(12) == 0, -np.inf, X)):
            with pytest.raises(ValueError):
                proba(bad)
    np.testing.assert_allclose(tiny.phase_proba(X), spread(tiny.phase, X, PHASE_CLASSES))
    assert tiny.feature_names == feature_names(CFG.channels)
    assert tiny.n_nodes() == {"gesture": sum(e.tree_.node_count for e in tiny.gesture.estimators_),
                              "phase": sum(e.tree_.node_count for e in tiny.phase.estimators_)}
    for x in X:  # the cached fast path, twice
        for _ in range(2):
            np.testing.assert_allclose(tiny.gesture_proba_one(x), tiny.gesture_proba(x[None])[0], atol=1e-12)
            np.testing.assert_allclose(tiny.phase_proba_one(x), tiny.phase_proba(x[None])[0], atol=1e-12)


def test_model_validates_its_mvc_reference(tiny):
    with pytest.raises(ValueError):
        clf.EmgModel(CFG, tiny.gesture, tiny.phase, mvc_max=[1.0, 1.0, 1.0])
    m = clf.EmgModel(CFG, tiny.gesture, tiny.phase, mvc_max=[1, 2, 3, 4])
    assert isinstance(m.mvc_max, np.ndarray) and m.mvc_max.dtype == np.float64
    x = tiny_windows(seed=8, n=1)[0]  # a fresh model builds its fast paths on first use
    np.testing.assert_allclose(m.gesture_proba_one(x[0]), m.gesture_proba(x)[0], atol=1e-12)
    np.testing.assert_allclose(m.phase_proba_one(x[0]), m.phase_proba(x)[0], atol=1e-12)
    assert clf.EmgModel(CFG, tiny.gesture, tiny.phase).mvc_max is None


def test_check_compatible_names_source_field_and_model(tiny):
    with pytest.raises(ModelFileError) as e:
        tiny.check_compatible(1000.0, 8)
    assert str(e.value) == "recording: field 'channels': 8 channels, but the model model expects 4 (ch0, ch1, ch2, ch3)"
    with pytest.raises(ModelFileError) as e:
        tiny.check_compatible(1000.0, np.int64(3), source="rec.npz")
    assert str(e.value).startswith("rec.npz: field 'channels': 3 channels")
    with pytest.raises(ModelFileError) as e:
        tiny.check_compatible(2048, ["x"] * 4)
    assert str(e.value) == ("recording: field 'fs': 2048 Hz, but the model model was trained at 1000 Hz; "
                            "resample the recording or retrain")
    # relative tolerance 1e-9 and nothing absolute: 1000 Hz + 1.005e-6 is refused
    for fs in (1000.0 * (1 + 1e-9) + 5e-9, 1000.0 * (1 - 1e-8), 1000.5, 999.0):
        with pytest.raises(ModelFileError, match="field 'fs'"):
            tiny.check_compatible(fs, 4)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # same names, a count, or fs within round-off: silent
        tiny.check_compatible(1000.0 * (1 + 1e-12), list(CFG.channels))
        tiny.check_compatible(np.float32(1000.0), np.int64(4))
        tiny.check_compatible(1000, 4)
    with pytest.warns(UserWarning, match=r"^rec: channel names \['a', 'b', 'c', 'd'\] differ from the model's "
                                         r"\['ch0', 'ch1', 'ch2', 'ch3'\]") as rec:
        tiny.check_compatible(1000.0, ("a", "b", "c", "d"), source="rec")
    assert rec[0].filename != clf.__file__  # attributed to a caller, not to the module itself


# --- model files: what is written, and every refusal names the file and the field --------------


def raw_payload(path):
    return sio.load(path, trusted=sio.get_untrusted_types(file=path))


def test_saved_file_contents(tiny, tmp_path):
    out = save_model(tiny, str(tmp_path / "a.skops"))
    assert out == tmp_path / "a.skops" and isinstance(out, type(tmp_path))
    with zipfile.ZipFile(out) as z:
        assert {i.compress_type for i in z.infolist()} == {zipfile.ZIP_DEFLATED}
    with zipfile.ZipFile(save_model(tiny, tmp_path / "b.skops", compress=False)) as z:
        assert {i.compress_type for i in z.infolist()} == {zipfile.ZIP_STORED}
    payload = raw_payload(out)
    assert payload["format"] == "graspfusion.emg-model" and payload["format_version"] == 2
    assert payload["checksum"] == clf.model_checksum(payload)
    meta = payload["metadata"]
    assert meta["phase_names"] == list(PHASES) and meta["versions"] == clf.package_versions()
    assert meta["forest_params"] == asdict(TINY) and meta["config"] == CFG.to_dict()
    assert payload["mvc_max"].dtype == np.float64
    # a loaded model saved again keeps its info but not where it was loaded from
    again = save_model(load_model(out), tmp_path / "c.skops")
    assert raw_payload(again)["metadata"]["info"] == dict(tiny.info)
    loaded = load_model(again)
    assert loaded.info == {**tiny.info, "path": str(again)} and loaded.params == TINY
    # no MVC reference: stays None
    bare = clf.EmgModel(CFG, tiny.gesture, tiny.phase)
    assert load_model(save_model(bare, tmp_path / "d.skops")).mvc_max is None


def test_load_checks_the_data_it_is_given(tiny, tmp_path):
    path = save_model(tiny, tmp_path / "m.skops")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        load_model(path, channels=4)
        load_model(path, channels=list(CFG.channels))
        load_model(path, fs=1000.0)
    with pytest.raises(ModelFileError) as e:
        load_model(path, fs=500.0)
    assert str(e.value).startswith(f"data: field 'fs': 500 Hz, but the model {path} was trained")
    with pytest.raises(ModelFileError) as e:
        load_model(path, fs=1000.0, channels=["a", "b"])
    assert str(e.value).startswith(f"data: field 'channels': 2 channels, but the model {path} expects 4")


@pytest.fixture(scope="module")
def saved(tiny, tmp_path_factory):
    path = save_model(tiny, tmp_path_factory.mktemp("models") / "good.skops")
    return path, raw_payload(path)


def rewrite(tmp_path, payload, name="bad.skops"):
    """``payload`` written as a model file, its checksum made to match where it can be computed, so
    that the field checks themselves are what refuses it (tests/test_stored_files.py: the checksum)."""
    path = tmp_path / name
    if isinstance(payload, dict) and "checksum" in payload:
        try:
            payload = {**payload, "checksum": clf.model_checksum(payload)}
        except (AttributeError, KeyError, TypeError, ValueError):
            pass
    sio.dump(payload, path)
    return path


def refused(path, message):
    with pytest.raises(ModelFileError) as e:
        load_model(path)
    assert str(e.value).startswith(f"{path}: {message}"), str(e.value)
    return str(e.value)


def test_load_refuses_wrong_format_fields(saved, tmp_path):
    _, good = saved
    refused(rewrite(tmp_path, {**good, "format": "something-else"}),
            "field 'format': not a graspfusion EMG model (found 'something-else')")
    refused(rewrite(tmp_path, [1, 2]), "field 'format': not a graspfusion EMG model (found 'list')")
    for version in (3, "1", None, 1.0):
        p = rewrite(tmp_path, {**good, "format_version": version})
        refused(p, f"field 'format_version': {version!r}; this code reads up to 2")
    load_model(rewrite(tmp_path, {**good, "format_version": 0}))  # older versions are read
    for meta in ([1], None):
        refused(rewrite(tmp_path, {**good, "metadata": meta}), "field 'metadata' is missing or not a mapping")


def test_load_refuses_metadata_inconsistent_with_its_config(saved, tmp_path):
    _, good = saved
    meta = good["metadata"]
    refused(rewrite(tmp_path, {**good, "metadata": {k: v for k, v in meta.items() if k != "config"}}),
            "field 'metadata.config' is missing")
    refused(rewrite(tmp_path, {**good, "metadata": {**meta, "config": [1]}}), "field 'metadata.config' has type list")
    refused(rewrite(tmp_path, {**good, "metadata": {**meta, "config": {"fs": -1.0}}}),
            "field 'metadata.config': sampling rate must be positive")
    wrong = {
        "feature_layout": meta["feature_layout"][::-1], "fs": 1001.0, "channels": ["a", "b", "c", "d"],
        "n_channels": 5, "window_samples": 321, "step_samples": 33, "envelope_samples": 97,
        "gesture_classes": list(range(13)), "phase_classes": [0, 1, 2],
    }
    for name, value in wrong.items():
        assert meta[name] != value
        refused(rewrite(tmp_path, {**good, "metadata": {**meta, name: value}}),
                f"field 'metadata.{name}' is {value!r}, inconsistent with its config ({meta[name]!r})")
        refused(rewrite(tmp_path, {**good, "metadata": {k: v for k, v in meta.items() if k != name}}),
                f"field 'metadata.{name}' is missing")


def test_load_refuses_bad_forests_params_and_mvc(saved, tmp_path):
    _, good = saved
    meta = good["metadata"]
    other, _ = small_forest(n=30, n_features=3, labels=(0, 1), n_estimators=1)
    rf = RandomForestClassifier(n_estimators=1).fit(np.zeros((4, 12)), [0, 1, 0, 1])
    for name in ("gesture", "phase"):
        for value in (np.zeros(3), ExtraTreesClassifier(), rf):
            refused(rewrite(tmp_path, {**good, name: value}), f"field '{name}' is not a fitted ExtraTreesClassifier")
        refused(rewrite(tmp_path, {k: v for k, v in good.items() if k != name}),
                f"field '{name}' is not a fitted ExtraTreesClassifier")
        refused(rewrite(tmp_path, {**good, name: other}), f"field '{name}': forest takes 3 features, layout has 12")
    refused(rewrite(tmp_path, {**good, "metadata": {k: v for k, v in meta.items() if k != "forest_params"}}),
            "field 'metadata.forest_params' is missing")
    refused(rewrite(tmp_path, {**good, "metadata": {**meta, "forest_params": [3]}}),
            "field 'metadata.forest_params' has type list")
    refused(rewrite(tmp_path, {**good, "metadata": {**meta, "forest_params": {"n_trees": 3}}}),
            "field 'metadata.forest_params': ")
    refused(rewrite(tmp_path, {**good, "mvc_max": np.ones(3)}), "field 'mvc_max': MVC reference has 3 values")
    # optional fields: no MVC reference, no info
    m = load_model(rewrite(tmp_path, {**{k: v for k, v in good.items() if k != "mvc_max"},
                                      "metadata": {k: v for k, v in meta.items() if k != "info"}}))
    assert m.mvc_max is None and m.info == {"path": str(tmp_path / "bad.skops")}
    m = load_model(rewrite(tmp_path, {**good, "metadata": {**meta, "info": None}}))
    assert m.info == {"path": str(tmp_path / "bad.skops")}


def test_load_warns_about_another_scikit_learn(saved, tmp_path):
    _, good = saved
    meta = good["metadata"]
    path = rewrite(tmp_path, {**good, "metadata": {**meta, "versions": {**meta["versions"], "scikit-learn": "0.0.1"}}})
    with pytest.warns(UserWarning) as rec:
        load_model(path)
    assert str(rec[0].message) == (f"{path}: saved with scikit-learn 0.0.1, running {sklearn.__version__}; "
                                   "predictions may differ slightly")
    assert rec[0].filename != clf.__file__  # attributed to a caller, not to the module itself
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # same version, no versions, versions not a mapping: silent
        load_model(saved[0])
        load_model(rewrite(tmp_path, {**good, "metadata": {k: v for k, v in meta.items() if k != "versions"}}))
        load_model(rewrite(tmp_path, {**good, "metadata": {**meta, "versions": "1.0"}}))
        load_model(rewrite(tmp_path, {**good, "metadata": {**meta, "versions": {"numpy": "0.1"}}}))


def test_load_refuses_unexpected_types_and_damaged_members(saved, tmp_path):
    path, good = saved
    p = rewrite(tmp_path, {**good, "extra": collections.Counter(a=1)})
    refused(p, "refusing to load: file contains unexpected types ['collections.Counter']")
    # a member array damaged inside an intact archive: the schema reads, loading fails
    damaged = tmp_path / "damaged.skops"
    with zipfile.ZipFile(path) as src, zipfile.ZipFile(damaged, "w") as dst:
        for item in src.infolist():
            data = src.read(item)
            dst.writestr(item, b"garbage" if item.filename.endswith(".npy") else data)
    refused(damaged, "cannot be read as a skops file: ")


def test_forest_params_refuse_settings_scikit_learn_would_refuse_at_fit_time():
    ForestParams(n_estimators=1, min_samples_split=2, max_depth=1, min_samples_leaf=1)  # the smallest allowed
    ForestParams(max_depth=None, n_estimators=np.int64(3))
    for bad in (dict(n_estimators=0), dict(min_samples_split=1), dict(max_depth=0), dict(min_samples_leaf=0),
                dict(n_estimators=2.0), dict(max_depth=True), dict(min_samples_leaf="1")):
        with pytest.raises(ValueError, match=f"{next(iter(bad))} must be an integer >= "):
            ForestParams(**bad)


def test_model_checksum_covers_what_predictions_use(saved):
    _, good = saved
    ref = clf.model_checksum(good)
    assert ref == good["checksum"] and clf.model_checksum({**good, "checksum": "x"}) == ref
    g = good["gesture"]
    tree = g.estimators_[0].tree_
    state = tree.__getstate__()
    changes = [
        {**good, "format_version": 1}, {**good, "metadata": {**good["metadata"], "fs": 1.0}},
        {**good, "mvc_max": good["mvc_max"] * 2}, {**good, "mvc_max": None},
    ]
    for payload in changes:
        assert clf.model_checksum(payload) != ref
    for name in ("feature", "threshold", "left_child", "n_node_samples"):  # each node field, and the values
        before = state["nodes"][name][0]
        state["nodes"][name][0] = before + 1
        tree.__setstate__(state)
        assert clf.model_checksum(good) != ref, name
        state["nodes"][name][0] = before
        tree.__setstate__(state)
    assert clf.model_checksum(good) == ref
    before = state["values"][0, 0, 0]
    state["values"][0, 0, 0] = before + 1.0
    tree.__setstate__(state)
    assert clf.model_checksum(good) != ref
    state["values"][0, 0, 0] = before
    tree.__setstate__(state)
    classes = g.classes_.copy()
    g.classes_ = classes[::-1].copy()
    assert clf.model_checksum(good) != ref
    g.classes_ = classes
    assert clf.model_checksum(good) == ref
