"""Gesture and motion-phase classifiers (paper section 3.4): ExtraTrees on window features.

* gesture: 14 classes (``intent.taxonomy``: 0 = open palm / rest, 1..13 grasps), trained on the
  rest, reach and grasp windows of the training trials as annotated by GGS (the return phase is
  left out, as in the paper);
* motion phase: the 4 phases of ``intent.taxonomy.PHASES``, trained on the same GGS annotation.
  The paper calls it a 4-class classifier, so it is trained on all four phases (return
  included) by default; ``phase_train_phases`` changes that.

Both always return probability vectors over *all* their classes, zeros for classes that had no
training windows.  Single windows (the streaming decoder, one every 32 ms) go through
``FastForest``, which walks all trees at once with NumPy and reproduces ``predict_proba`` to
round-off without its fixed per-call overhead.

Models are saved with skops (never pickle) together with the metadata a decoder needs to refuse
data it was not trained for: feature layout, sampling rate, channel names, window and step,
preprocessing parameters, the subject's MVC reference, and package versions; format version 2
adds a checksum over metadata, MVC reference and every tree (``model_checksum``).
"""

from __future__ import annotations

import importlib.metadata
import warnings
import zipfile
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Dict, Mapping, Optional, Sequence, Tuple, Union

import numpy as np
from sklearn.ensemble import ExtraTreesClassifier

from intent.taxonomy import N_CLASSES, PHASE_IDS, PHASES, REST_LABEL

from intent.fileio import atomic_path
from .config import EmgConfig
from .features import feature_names
from .preprocess import check_mvc

GESTURE_CLASSES: Tuple[int, ...] = tuple(range(N_CLASSES))
PHASE_CLASSES: Tuple[int, ...] = tuple(range(len(PHASES)))
GESTURE_TRAIN_PHASES: Tuple[str, ...] = ("rest", "reach", "grasp")
PHASE_TRAIN_PHASES: Tuple[str, ...] = PHASES

MODEL_FORMAT = "graspfusion.emg-model"
MODEL_FORMAT_VERSION = 2  # 2: adds ``checksum`` (version 1 files are read, unverified)
#: The only types a model file may contain beyond skops' defaults.
_TRUSTED_TYPES = frozenset({"sklearn.tree._tree.Tree"})


class ModelFileError(ValueError):
    """A model file that cannot be used: missing, corrupt, foreign, or for other data."""


def package_versions() -> Dict[str, str]:
    out = {}
    for dist in ("graspfusion", "scikit-learn", "numpy", "scipy", "skops"):
        try:
            out[dist] = importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            out[dist] = "unknown"
    return out


@dataclass(frozen=True)
class ForestParams:
    """ExtraTrees settings; the defaults are the paper's (50 trees, min_samples_split=2).

    Fully grown trees on overlapping classes get large (tens of thousands of nodes each, a
    model file of hundreds of MB for 50k windows); ``max_depth`` or ``min_samples_leaf`` bound
    that at some cost in accuracy.
    """

    n_estimators: int = 50
    min_samples_split: int = 2
    max_depth: Optional[int] = None
    min_samples_leaf: int = 1

    def __post_init__(self) -> None:
        # checked here, not by scikit-learn at fit time: after minutes of feature extraction
        for name, low in (("n_estimators", 1), ("min_samples_split", 2), ("max_depth", 1), ("min_samples_leaf", 1)):
            v = getattr(self, name)
            if v is None and name == "max_depth":
                continue
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < low:
                raise ValueError(f"{name} must be an integer >= {low}{' or None' if name == 'max_depth' else ''}, "
                                 f"got {v!r}")

    def build(self, random_state: int) -> ExtraTreesClassifier:
        return ExtraTreesClassifier(
            n_estimators=self.n_estimators,
            min_samples_split=self.min_samples_split,
            max_depth=self.max_depth,
            min_samples_leaf=self.min_samples_leaf,
            random_state=int(random_state),
            n_jobs=1,
        )


class FastForest:
    """``predict_proba`` of a fitted forest for one sample, over a fixed list of classes.

    All trees' nodes are concatenated into flat arrays and walked together, one tree level per
    NumPy step.  Leaves point to themselves, so every tree can take the same number of steps.
    Comparisons are made as scikit-learn makes them (the sample cast to float32, compared with
    float64 thresholds, ``<=`` goes left) and leaf values are averaged in estimator order, so
    the result equals ``forest.predict_proba`` to round-off (about 1e-16).
    """

    def __init__(self, forest: ExtraTreesClassifier, classes: Sequence[int]) -> None:
        classes = list(classes)
        missing = [c for c in forest.classes_ if c not in classes]
        if missing:
            raise ValueError(f"forest has classes {missing} outside {classes}")
        self.n_classes = len(classes)
        self._columns = np.array([classes.index(c) for c in forest.classes_], dtype=np.int64)
        lefts, rights, feats, thrs, rows, values = [], [], [], [], [], []
        offset = 0
        leaf_offset = 0
        depth = 0
        for est in forest.estimators_:
            t = est.tree_
            n = t.node_count
            ids = np.arange(n, dtype=np.int64)
            leaf = t.children_left < 0
            lefts.append(np.where(leaf, ids, t.children_left) + offset)
            rights.append(np.where(leaf, ids, t.children_right) + offset)
            feats.append(np.where(leaf, 0, t.feature).astype(np.int64))
            thrs.append(np.where(leaf, 0.0, t.threshold))
            row = np.full(n, -1, dtype=np.int64)
            row[leaf] = leaf_offset + np.arange(int(leaf.sum()))
            rows.append(row)
            v = t.value[leaf, 0, :]
            # Old scikit-learn stored counts, newer stores fractions; normalising covers both.
            values.append(v / np.where(v.sum(axis=1, keepdims=True) > 0, v.sum(axis=1, keepdims=True), 1.0))
            offset += n
            leaf_offset += int(leaf.sum())
            depth = max(depth, t.max_depth)
        self._roots = np.cumsum([0] + [e.tree_.node_count for e in forest.estimators_[:-1]]).astype(np.int64)
        # One row per node -- threshold, feature, left, right (indices exact in float64) -- so
        # each step of the walk touches one cache line per tree, not four arrays.
        self._nodes = np.stack(
            [np.concatenate(thrs), np.concatenate(feats), np.concatenate(lefts), np.concatenate(rights)], axis=1
        )
        self._leaf_row = np.concatenate(rows)
        self._leaf_values = np.concatenate(values)
        self._depth = depth
        self.n_trees = len(forest.estimators_)
        self.n_features = int(forest.n_features_in_)
        self.n_nodes = offset

    def predict_proba_one(self, x: np.ndarray) -> np.ndarray:
        """Probabilities ``(n_classes,)`` for one feature vector."""
        xv = np.asarray(x, dtype=np.float32).astype(np.float64).reshape(-1)
        if xv.shape[0] != self.n_features:
            raise ValueError(f"expected {self.n_features} features, got {xv.shape[0]}")
        node = self._roots
        for level in range(1, self._depth + 1):
            row = self._nodes[node]
            go_left = xv[row[:, 1].astype(np.int64)] <= row[:, 0]
            node = np.where(go_left, row[:, 2], row[:, 3]).astype(np.int64)
            # The deepest tree sets the loop bound, most paths end far above it: stop once every
            # tree sits in a leaf (leaves point to themselves), checked every few levels.
            if level % 8 == 0 and (self._nodes[node, 2] == node).all():
                break
        leaf_p = self._leaf_values[self._leaf_row[node]]
        # Reducing axis 0 adds the trees' rows one after another, in estimator order: the same
        # arithmetic as scikit-learn's running sum.
        acc = leaf_p.sum(axis=0) / self.n_trees
        out = np.zeros(self.n_classes)
        out[self._columns] = acc
        return out


def full_proba(forest: ExtraTreesClassifier, X: np.ndarray, classes: Sequence[int]) -> np.ndarray:
    """``forest.predict_proba(X)`` spread over ``classes`` (zeros for classes it never saw)."""
    p = forest.predict_proba(np.asarray(X, dtype=np.float64))
    out = np.zeros((p.shape[0], len(classes)))
    out[:, [list(classes).index(c) for c in forest.classes_]] = p
    return out


@dataclass
class EmgModel:
    """A subject's trained EMG decoder: both forests plus what they were trained on."""

    config: EmgConfig
    gesture: ExtraTreesClassifier
    phase: ExtraTreesClassifier
    mvc_max: Optional[np.ndarray] = None
    params: ForestParams = field(default_factory=ForestParams)
    info: Dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self._fast_gesture: Optional[FastForest] = None
        self._fast_phase: Optional[FastForest] = None
        if self.mvc_max is not None:
            self.mvc_max = check_mvc(self.mvc_max, self.config)

    @property
    def feature_names(self) -> list:
        return feature_names(self.config.channels)

    def gesture_proba(self, features: np.ndarray) -> np.ndarray:
        """``(n_windows, 14)`` gesture probabilities."""
        return full_proba(self.gesture, self._check_features(features), GESTURE_CLASSES)

    def phase_proba(self, features: np.ndarray) -> np.ndarray:
        """``(n_windows, 4)`` motion-phase probabilities (order of ``intent.taxonomy.PHASES``)."""
        return full_proba(self.phase, self._check_features(features), PHASE_CLASSES)

    def gesture_proba_one(self, x: np.ndarray) -> np.ndarray:
        if self._fast_gesture is None:
            self._fast_gesture = FastForest(self.gesture, GESTURE_CLASSES)
        return self._fast_gesture.predict_proba_one(x)

    def phase_proba_one(self, x: np.ndarray) -> np.ndarray:
        if self._fast_phase is None:
            self._fast_phase = FastForest(self.phase, PHASE_CLASSES)
        return self._fast_phase.predict_proba_one(x)

    def n_nodes(self) -> Dict[str, int]:
        return {name: int(sum(e.tree_.node_count for e in f.estimators_))
                for name, f in (("gesture", self.gesture), ("phase", self.phase))}

    def _check_features(self, features: np.ndarray) -> np.ndarray:
        X = np.asarray(features, dtype=np.float64)
        if X.ndim != 2 or X.shape[1] != self.config.n_features:
            raise ValueError(f"features must be (n_windows, {self.config.n_features}), got shape {X.shape}")
        if not np.isfinite(X).all():
            raise ValueError("features contain NaN/inf")
        return X

    def check_compatible(self, fs: float, channels: Union[int, Sequence[str]], source: str = "recording") -> None:
        """Raise ``ModelFileError`` unless data at ``fs`` with ``channels`` fits this model.

        ``channels`` is a list of names or just a count; names that differ at the same count
        only warn (electrode names are often generic in public data sets).
        """
        model_src = self.info.get("path", "model")
        n = channels if isinstance(channels, (int, np.integer)) else len(channels)
        if n != self.config.n_channels:
            raise ModelFileError(
                f"{source}: field 'channels': {n} channels, but the model {model_src} expects "
                f"{self.config.n_channels} ({', '.join(self.config.channels)})"
            )
        if not np.isclose(float(fs), self.config.fs, rtol=1e-9, atol=0.0):
            raise ModelFileError(
                f"{source}: field 'fs': {float(fs):g} Hz, but the model {model_src} was trained at "
                f"{self.config.fs:g} Hz; resample the recording or retrain"
            )
        if not isinstance(channels, (int, np.integer)) and tuple(channels) != self.config.channels:
            warnings.warn(
                f"{source}: channel names {list(channels)} differ from the model's "
                f"{list(self.config.channels)}; assuming the same electrodes in the same order",
                stacklevel=2,
            )


def train_emg_model(
    features: np.ndarray,
    phases: np.ndarray,
    grasp_labels: np.ndarray,
    config: EmgConfig,
    *,
    mvc_max: Optional[np.ndarray] = None,
    params: ForestParams = ForestParams(),
    seed: int = 0,
    gesture_train_phases: Sequence[str] = GESTURE_TRAIN_PHASES,
    phase_train_phases: Sequence[str] = PHASE_TRAIN_PHASES,
    info: Optional[Mapping[str, Any]] = None,
) -> EmgModel:
    """Fit both forests on windows annotated by GGS.

    ``phases`` holds each window's GGS phase id and ``grasp_labels`` the grasp label (1..13, or
    0 for a rest-only trial) of the trial the window comes from; a window's gesture label is 0
    when its phase is rest, else its trial's grasp label.  ``seed`` seeds both forests (through
    one ``SeedSequence``, so they get independent streams).
    """
    X = np.asarray(features, dtype=np.float64)
    phases = np.asarray(phases).astype(np.int64)
    grasp_labels = np.asarray(grasp_labels).astype(np.int64)
    if X.ndim != 2 or X.shape[1] != config.n_features:
        raise ValueError(f"features must be (n_windows, {config.n_features}), got shape {X.shape}")
    if phases.shape != (len(X),) or grasp_labels.shape != (len(X),):
        raise ValueError(f"phases {phases.shape} and grasp_labels {grasp_labels.shape} must be ({len(X)},)")
    if not np.isfinite(X).all():
        raise ValueError("training features contain NaN/inf")
    if not np.isin(phases, PHASE_CLASSES).all():
        raise ValueError(f"phase ids must be in {PHASE_CLASSES}")
    if not np.isin(grasp_labels, GESTURE_CLASSES).all():
        raise ValueError(f"grasp labels must be in 0..{N_CLASSES - 1}")
    gestures = np.where(phases == PHASE_IDS["rest"], REST_LABEL, grasp_labels)
    g_mask = np.isin(phases, [PHASE_IDS[p] for p in gesture_train_phases])
    p_mask = np.isin(phases, [PHASE_IDS[p] for p in phase_train_phases])
    if not g_mask.any() or not p_mask.any():
        raise ValueError("no training windows in the selected phases")
    seed_g, seed_p = np.random.SeedSequence(int(seed)).generate_state(2)
    gesture = params.build(int(seed_g)).fit(X[g_mask], gestures[g_mask])
    phase = params.build(int(seed_p)).fit(X[p_mask], phases[p_mask])
    meta = dict(info or {})
    meta.update(
        seed=int(seed),
        gesture_train_phases=list(gesture_train_phases),
        phase_train_phases=list(phase_train_phases),
        n_gesture_windows=int(g_mask.sum()),
        n_phase_windows=int(p_mask.sum()),
    )
    return EmgModel(config, gesture, phase, mvc_max=mvc_max, params=params, info=meta)


# --- files ------------------------------------------------------------------------------------


def _metadata(model: EmgModel) -> Dict[str, Any]:
    cfg = model.config
    return {
        "config": cfg.to_dict(),
        "feature_layout": model.feature_names,
        "fs": cfg.fs,
        "channels": list(cfg.channels),
        "n_channels": cfg.n_channels,
        "window_samples": cfg.window_samples,
        "step_samples": cfg.step_samples,
        "envelope_samples": cfg.envelope_samples,
        "gesture_classes": list(GESTURE_CLASSES),
        "phase_classes": list(PHASE_CLASSES),
        "phase_names": list(PHASES),
        "forest_params": asdict(model.params),
        "versions": package_versions(),
        "info": {k: v for k, v in model.info.items() if k != "path"},
    }


def save_model(model: EmgModel, path: Union[str, Path], *, compress: bool = True) -> Path:
    """Write ``model`` to ``path`` with skops, atomically.

    Compressed by default: the trees' per-node class fractions are mostly zeros, and deflate
    shrinks a fully grown model about eight-fold (150 MB -> 19 MB for 1.1 M nodes) at about a
    second more to save and nothing more to load.
    """
    import skops.io as sio

    payload = {
        "format": MODEL_FORMAT,
        "format_version": MODEL_FORMAT_VERSION,
        "metadata": _metadata(model),
        "mvc_max": None if model.mvc_max is None else np.asarray(model.mvc_max, dtype=np.float64),
        "gesture": model.gesture,
        "phase": model.phase,
    }
    payload["checksum"] = model_checksum(payload)
    with atomic_path(path, suffix=".skops") as tmp:
        sio.dump(payload, tmp, compression=zipfile.ZIP_DEFLATED if compress else zipfile.ZIP_STORED)
    return Path(path)


def model_checksum(payload: Mapping[str, Any]) -> str:
    """SHA-256 over a model file's payload: its metadata (sorted JSON), ``mvc_max`` and, per forest,
    the classes, the feature count and every tree's node and value arrays (what predictions use)."""
    import hashlib
    import json

    h = hashlib.sha256()
    h.update(json.dumps({k: payload.get(k) for k in ("format", "format_version", "metadata")}, sort_keys=True,
                        default=repr).encode())
    mvc = payload.get("mvc_max")
    h.update(b"none" if mvc is None else np.ascontiguousarray(mvc, dtype=np.float64).tobytes())
    for name in ("gesture", "phase"):
        forest = payload[name]
        h.update(f"|{name}|{forest.n_features_in_}|{len(forest.estimators_)}|".encode())
        h.update(np.ascontiguousarray(forest.classes_).tobytes())
        for est in forest.estimators_:
            state = est.tree_.__getstate__()
            nodes = state["nodes"]
            for f in nodes.dtype.names:  # field by field: the struct's padding bytes are uninitialised memory
                h.update(np.ascontiguousarray(nodes[f]).tobytes())
            h.update(np.ascontiguousarray(state["values"]).tobytes())
    return h.hexdigest()


def _field(meta: Mapping[str, Any], name: str, path: Path, kind: Any = None) -> Any:
    if name not in meta:
        raise ModelFileError(f"{path}: field 'metadata.{name}' is missing")
    value = meta[name]
    if kind is not None and not isinstance(value, kind):
        raise ModelFileError(f"{path}: field 'metadata.{name}' has type {type(value).__name__}")
    return value


def load_model(
    path: Union[str, Path],
    *,
    fs: Optional[float] = None,
    channels: Optional[Union[int, Sequence[str]]] = None,
) -> EmgModel:
    """Load a model saved by ``save_model``; optionally check it fits data at ``fs``/``channels``.

    Only the tree type is trusted beyond skops' defaults; anything else in the file is refused.
    Every problem raises ``ModelFileError`` naming the file and, where it applies, the field.
    """
    import skops.io as sio

    path = Path(path)
    if not path.is_file():
        raise ModelFileError(f"{path}: no such model file")
    if path.stat().st_size == 0:
        raise ModelFileError(f"{path}: file is empty")
    try:
        untrusted = set(sio.get_untrusted_types(file=path))
    except (zipfile.BadZipFile, KeyError, ValueError, OSError) as exc:
        raise ModelFileError(f"{path}: not a skops model file (corrupt or truncated?): {exc}") from None
    unexpected = untrusted - _TRUSTED_TYPES
    if unexpected:
        raise ModelFileError(f"{path}: refusing to load: file contains unexpected types {sorted(unexpected)}")
    try:
        payload = sio.load(path, trusted=sorted(untrusted))
    except Exception as exc:  # skops raises many kinds on damaged archives
        raise ModelFileError(f"{path}: cannot be read as a skops file: {type(exc).__name__}: {exc}") from None
    if not isinstance(payload, dict) or payload.get("format") != MODEL_FORMAT:
        found = payload.get("format") if isinstance(payload, dict) else type(payload).__name__
        raise ModelFileError(f"{path}: field 'format': not a graspfusion EMG model (found {found!r})")
    version = payload.get("format_version")
    if not isinstance(version, int) or version > MODEL_FORMAT_VERSION:
        raise ModelFileError(
            f"{path}: field 'format_version': {version!r}; this code reads up to {MODEL_FORMAT_VERSION}"
        )
    meta = payload.get("metadata")
    if not isinstance(meta, dict):
        raise ModelFileError(f"{path}: field 'metadata' is missing or not a mapping")
    config_fields = _field(meta, "config", path, dict)
    try:
        config = EmgConfig.from_dict(config_fields)
    except (TypeError, ValueError) as exc:
        raise ModelFileError(f"{path}: field 'metadata.config': {exc}") from None
    expected = {
        "feature_layout": feature_names(config.channels),
        "fs": config.fs,
        "channels": list(config.channels),
        "n_channels": config.n_channels,
        "window_samples": config.window_samples,
        "step_samples": config.step_samples,
        "envelope_samples": config.envelope_samples,
        "gesture_classes": list(GESTURE_CLASSES),
        "phase_classes": list(PHASE_CLASSES),
    }
    for name, want in expected.items():
        got = _field(meta, name, path)
        if got != want:
            raise ModelFileError(f"{path}: field 'metadata.{name}' is {got!r}, inconsistent with its config ({want!r})")
    forests = {}
    for name in ("gesture", "phase"):
        forest = payload.get(name)
        if not isinstance(forest, ExtraTreesClassifier) or not hasattr(forest, "estimators_"):
            raise ModelFileError(f"{path}: field '{name}' is not a fitted ExtraTreesClassifier")
        if forest.n_features_in_ != config.n_features:
            raise ModelFileError(
                f"{path}: field '{name}': forest takes {forest.n_features_in_} features, layout has {config.n_features}"
            )
        forests[name] = forest
    # after the structural checks (they name what is wrong with a foreign file), before anything is used
    if version >= 2 or "checksum" in payload:  # a checksum is always verified, whatever the version
        try:
            intact = payload.get("checksum") == model_checksum(payload)
        except (AttributeError, KeyError, TypeError, ValueError, IndexError):  # a forest that is not one
            intact = False
        if not intact:
            raise ModelFileError(f"{path}: field 'checksum': missing or does not match the contents: the file was "
                                 "changed or damaged")
    saved_versions = meta.get("versions", {})
    here = package_versions()
    if isinstance(saved_versions, dict) and saved_versions.get("scikit-learn") not in (None, here["scikit-learn"]):
        warnings.warn(
            f"{path}: saved with scikit-learn {saved_versions.get('scikit-learn')}, running "
            f"{here['scikit-learn']}; predictions may differ slightly",
            stacklevel=2,
        )
    forest_fields = _field(meta, "forest_params", path, dict)
    try:
        params = ForestParams(**forest_fields)
    except (TypeError, ValueError) as exc:
        raise ModelFileError(f"{path}: field 'metadata.forest_params': {exc}") from None
    info = dict(meta.get("info") or {})
    info["path"] = str(path)
    try:
        model = EmgModel(config, forests["gesture"], forests["phase"], mvc_max=payload.get("mvc_max"),
                         params=params, info=info)
    except ValueError as exc:
        raise ModelFileError(f"{path}: field 'mvc_max': {exc}") from None
    if channels is not None or fs is not None:
        model.check_compatible(config.fs if fs is None else fs,
                               config.n_channels if channels is None else channels,
                               source="data")
    return model
