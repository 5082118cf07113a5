"""Cross-validation of the paper's EMG pipeline on any data set of ``intent.emg.dataset`` files.

Per subject (the paper trains and tests within a subject, Table 1):

1. every trial is segmented by GGS on its raw EMG into phases (``ggs.segment_trial`` and
   ``ggs.phases_from_breakpoints`` with the chosen layout); the trial's grasp label then gives
   every sample a gesture label (rest -> 0).  This GGS annotation is the only training label.
2. trials are grouped by their ``trial`` (repetition) id; the ids are shuffled with ``seed`` and
   split into ``folds`` groups; each fold trains on the other groups and tests on its own.
3. features: band-pass, RMS envelope, normalisation by the subject's MVC reference (its
   ``kind="mvc"`` recordings; without any, the per-channel envelope maximum over the fold's
   *training* trials, with a warning), 320 ms / 32 ms windows.  A window is labelled by its last
   sample.
4. the gesture forest is trained on rest, reach and grasp windows, the phase forest on all
   phases; both are tested on every window of the test trials ("validated on whole trials").

Truth for testing (``truth``): ``"ggs"`` -- the GGS annotation of the test trials, as in the
paper, which had no other; ``"recorded"`` -- the files' own per-sample ``label`` (rest = 0) and,
where a trial has one, its ``phase`` (e.g. a simulator's ground truth; public data sets of held
gestures label every sample but have no phases: their phase truth stays the GGS annotation, and
the report says so per subject, ``phase_truth``); ``"auto"`` -- recorded for a subject whose
trials all have ``phase``, GGS otherwise.  Where recorded phases exist the agreement of GGS with
them is reported too.

Data sets that come with a fixed train/test split instead of folds (``split_folders=("train",
"test")``): a trial recording below a folder named like the first is a training trial, below
one named like the second a test trial; there is then one "fold".
"""

from __future__ import annotations

import warnings
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np

from intent.taxonomy import N_CLASSES, PHASES

from .classifier import (EmgModel, ForestParams, GESTURE_TRAIN_PHASES, PHASE_TRAIN_PHASES, package_versions,
                         train_emg_model)
from .config import EmgConfig
from .dataset import EmgDataset, Recording, RecordingError
from .features import label_windows, window_ends, window_features
from .ggs import DEFAULT_LAMBDA, DEFAULT_LAYOUT, gestures_from_phases, layout_breakpoints, phases_from_breakpoints, segment_trial
from .preprocess import check_mvc, envelope, mvc_reference

TRUTHS = ("auto", "ggs", "recorded")


@dataclass(frozen=True)
class EvalSettings:
    folds: int = 3
    seed: int = 0
    lam: float = DEFAULT_LAMBDA
    layout: str = DEFAULT_LAYOUT
    truth: str = "auto"
    forest: ForestParams = field(default_factory=ForestParams)
    filter_order: int = EmgConfig.filter_order
    #: (training folder name, test folder name) for a data set with a fixed split; None: folds
    split_folders: Optional[Tuple[str, str]] = None

    def __post_init__(self) -> None:
        if self.folds < 2:
            raise ValueError(f"need at least 2 folds, got {self.folds}")
        if self.split_folders is not None:
            names = tuple(str(n) for n in self.split_folders)
            if len(names) != 2 or not all(names) or names[0] == names[1]:
                raise ValueError(f"split_folders must be two different folder names, got {self.split_folders!r}")
            object.__setattr__(self, "split_folders", names)
        if self.truth not in TRUTHS:
            raise ValueError(f"truth must be one of {TRUTHS}, got {self.truth!r}")
        if not (np.isfinite(self.lam) and self.lam >= 0):  # GGS would refuse it, but only after reading the data
            raise ValueError(f"lambda must be finite and >= 0, got {self.lam}")
        layout_breakpoints(self.layout)  # validates the name

    def to_dict(self) -> Dict[str, Any]:
        d = asdict(self)
        d["forest"] = asdict(self.forest)
        return d


@dataclass
class TrialData:
    """One annotated trial: what every fold needs, computed once."""

    source: str
    trial: int
    grasp: int
    envelope: np.ndarray  # un-normalised RMS envelope
    ends: np.ndarray  # window ends
    ggs_phase: np.ndarray  # per window
    truth_phase: Optional[np.ndarray]  # per window, None if unknown
    truth_gesture: np.ndarray  # per window
    breakpoints: Tuple[int, ...]
    ggs_agreement: Optional[float]  # per-sample agreement of GGS phases with recorded phases
    session: str = ""
    n_samples: int = 0
    #: first sample of each recorded phase (``"reach"``, ``"grasp"``, ``"return"``) and of the rest
    #: after the movement (``"rest_post"``); None without recorded phases
    onsets: Optional[Dict[str, int]] = None
    #: "train" or "test" under a fixed split (``EvalSettings.split_folders``), else None
    role: Optional[str] = None


@dataclass
class SubjectData:
    subject: str
    config: EmgConfig
    trials: List[TrialData]
    mvc_max: Optional[np.ndarray]  # None: fall back to the training trials of each fold
    truth: str  # "ggs" or "recorded"
    folds: List[List[int]]  # trial ids per fold (empty under a fixed split)
    skipped: List[Dict[str, str]]
    #: what the phase truth is: "recorded", "ggs", or "recorded where present, else ggs"
    phase_truth: str = "ggs"

    @property
    def fixed_split(self) -> bool:
        return any(t.role is not None for t in self.trials)

    @property
    def n_folds(self) -> int:
        return 1 if self.fixed_split else len(self.folds)

    def is_test(self, fold: int):
        """The predicate on trials of fold ``fold``'s test set."""
        if self.fixed_split:
            return lambda t: t.role == "test"
        ids = set(self.folds[fold])
        return lambda t: t.trial in ids


def phase_onsets(phase: np.ndarray) -> Dict[str, int]:
    """First sample of each phase of a recorded per-sample phase array (missing phases left out);
    ``rest_post`` is the first rest sample after the movement."""
    phase = np.asarray(phase)
    out: Dict[str, int] = {}
    for name in PHASES[1:]:
        hits = np.flatnonzero(phase == PHASES.index(name))
        if len(hits):
            out[name] = int(hits[0])
    moving = np.flatnonzero(phase != PHASES.index("rest"))
    if len(moving):
        after = np.flatnonzero(phase[moving[-1] + 1:] == PHASES.index("rest"))
        if len(after):
            out["rest_post"] = int(moving[-1] + 1 + after[0])
    return out


def subject_config(recordings: Sequence[Recording], filter_order: int) -> EmgConfig:
    """The pipeline config of a subject's recordings; all must share rate and channels."""
    first = recordings[0]
    for rec in recordings[1:]:
        if rec.fs != first.fs:
            raise RecordingError(f"{rec.source}: field 'fs': {rec.fs:g} Hz, but {first.source} has {first.fs:g} Hz")
        if rec.channels != first.channels:
            raise RecordingError(
                f"{rec.source}: field 'channels': {list(rec.channels)} differ from {first.source}'s "
                f"{list(first.channels)}"
            )
    return EmgConfig(fs=first.fs, channels=first.channels, filter_order=filter_order)


def trial_folds(trial_ids: Sequence[int], n_folds: int, seed: int, subject: str = "") -> List[List[int]]:
    """Distinct trial ids shuffled with ``seed`` and split into ``n_folds`` near-equal groups."""
    ids = np.array(sorted(set(int(t) for t in trial_ids)))
    if len(ids) < n_folds:
        raise ValueError(
            f"subject {subject!r} has {len(ids)} distinct trial ids {ids.tolist()}; cannot make {n_folds} folds"
        )
    perm = np.random.default_rng(seed).permutation(ids)
    return [sorted(int(t) for t in group) for group in np.array_split(perm, n_folds)]


def prepare_subject(ds: EmgDataset, subject: str, settings: EvalSettings, progress=None) -> SubjectData:
    """Load, annotate (GGS) and preprocess one subject's trials; ``progress()`` after each trial."""
    sub = ds.filter(subject=subject)
    trial_recs = [r for r in sub.filter(kind="trial")]
    mvc_recs = [r for r in sub.filter(kind="mvc")]
    if not trial_recs:
        raise RecordingError(f"{ds.root}: subject {subject!r} has no trial recordings")
    cfg = subject_config(trial_recs + mvc_recs, settings.filter_order)
    mvc_max = mvc_reference([r.emg for r in mvc_recs], cfg) if mvc_recs else None
    if mvc_max is None:
        warnings.warn(
            f"subject {subject!r} has no MVC recordings; normalising each fold by the envelope "
            f"maximum of its training trials instead",
            stacklevel=2,
        )
    if settings.truth == "auto":
        truth = "recorded" if all(r.phase is not None for r in trial_recs) else "ggs"
    else:
        truth = settings.truth
    with_phase = sum(r.phase is not None for r in trial_recs)
    if truth == "ggs" or with_phase == 0:
        phase_truth = "ggs"
    elif with_phase == len(trial_recs):
        phase_truth = "recorded"
    else:
        phase_truth = f"recorded where present ({with_phase} of {len(trial_recs)} trials), else ggs"
    k = layout_breakpoints(settings.layout)
    trials: List[TrialData] = []
    skipped: List[Dict[str, str]] = []
    for rec in trial_recs:
        try:
            grasp = rec.grasp_label
            seg = segment_trial(rec.emg, k=k, lam=settings.lam)
            phases = phases_from_breakpoints(seg.breakpoints, rec.n_samples, settings.layout)
        except ValueError as exc:
            skipped.append({"file": rec.source, "reason": str(exc)})
            if progress:
                progress()
            continue
        env = envelope(rec.emg, cfg)
        ends = window_ends(rec.n_samples, cfg.window_samples, cfg.step_samples)
        if len(ends) == 0:
            skipped.append({"file": rec.source, "reason": f"shorter than one window ({cfg.window_samples} samples)"})
            if progress:
                progress()
            continue
        ggs_gesture = gestures_from_phases(phases, grasp)
        if truth == "recorded":
            t_phase = label_windows(rec.phase if rec.phase is not None else phases, ends)
            t_gesture = label_windows(rec.label, ends)
        else:
            t_phase = label_windows(phases, ends)
            t_gesture = label_windows(ggs_gesture, ends)
        agreement = float(np.mean(phases == rec.phase)) if rec.phase is not None else None
        trials.append(TrialData(rec.source, rec.trial, grasp, env, ends, label_windows(phases, ends),
                                t_phase, t_gesture, seg.breakpoints, agreement, rec.session, rec.n_samples,
                                phase_onsets(rec.phase) if rec.phase is not None else None,
                                split_role(ds.root, rec.source, settings.split_folders)))
        if progress:
            progress()
    if not trials:
        raise RecordingError(f"{ds.root}: subject {subject!r}: no usable trials ({skipped[:1]})")
    if settings.split_folders is not None:
        for role in ("train", "test"):
            if not any(t.role == role for t in trials):
                raise RecordingError(f"{ds.root}: subject {subject!r} has no {role} trials (no trial recording "
                                     f"below a folder named {settings.split_folders[role == 'test']!r})")
        folds: List[List[int]] = []
    else:
        folds = trial_folds([t.trial for t in trials], settings.folds, settings.seed, subject)
    return SubjectData(subject, cfg, trials, mvc_max, truth, folds, skipped, phase_truth)


def split_role(root: Path, source: str, split_folders: Optional[Tuple[str, str]]) -> Optional[str]:
    """"train" / "test" from the folder a recording lies in under a fixed split, else None."""
    if split_folders is None:
        return None
    try:
        parts = Path(source).resolve().relative_to(Path(root).resolve()).parts[:-1]
    except ValueError:
        parts = Path(source).parts[:-1]
    roles = {role for role, name in zip(("train", "test"), split_folders) if name in parts}
    if len(roles) != 1:
        raise RecordingError(f"{source}: lies below {'both' if roles else 'neither'} of the split folders "
                             f"{split_folders[0]!r} (train) and {split_folders[1]!r} (test)")
    return roles.pop()


def _features(trials: Sequence[TrialData], cfg: EmgConfig, mvc_max: np.ndarray) -> List[np.ndarray]:
    return [window_features(t.envelope / mvc_max, cfg.window_samples, cfg.step_samples)[0] for t in trials]


def training_mvc(data: SubjectData, train: Sequence[TrialData]) -> Tuple[np.ndarray, str]:
    """(per-channel MVC reference, its source): the subject's MVC recordings, else the envelope
    maximum of the training trials (never of the test trials)."""
    if data.mvc_max is not None:
        return data.mvc_max, "mvc recordings"
    mvc = check_mvc(np.max([t.envelope.max(axis=0) for t in train], axis=0), data.config)
    return mvc, "training trials (no MVC recordings)"


def fit_ggs_model(data: SubjectData, train: Sequence[TrialData], forest: ForestParams, seed: int,
                  mvc_max: np.ndarray, info: Optional[Dict[str, Any]] = None) -> EmgModel:
    """Both forests on the windows of ``train``, labelled by their GGS annotation.  The paper's rule
    that GGS labels are the only training labels (a recording's own phases, when it has them, are
    for testing only) lives here, and every training path goes through it."""
    cfg = data.config
    return train_emg_model(
        np.concatenate(_features(train, cfg, mvc_max)),
        np.concatenate([t.ggs_phase for t in train]),
        np.concatenate([np.full(len(t.ends), t.grasp) for t in train]),
        cfg, mvc_max=mvc_max, params=forest, seed=seed,
        gesture_train_phases=GESTURE_TRAIN_PHASES, phase_train_phases=PHASE_TRAIN_PHASES,
        info={"training_labels": "ggs", **(info or {})},
    )


def run_fold(data: SubjectData, fold: int, settings: EvalSettings) -> Tuple[Dict[str, Any], np.ndarray, np.ndarray]:
    """Train on all folds but ``fold``, test on ``fold`` (under a fixed split: train on the
    training folder, test on the test folder).  Returns (result, gesture cm, phase cm)."""
    is_test = data.is_test(fold)
    train = [t for t in data.trials if not is_test(t)]
    test = [t for t in data.trials if is_test(t)]
    mvc, mvc_source = training_mvc(data, train)
    model = fit_ggs_model(data, train, settings.forest, settings.seed + 1000 * fold, mvc)
    X = np.concatenate(_features(test, data.config, mvc))
    g_pred = model.gesture_proba(X).argmax(axis=1)
    p_pred = model.phase_proba(X).argmax(axis=1)
    g_true = np.concatenate([t.truth_gesture for t in test]).astype(np.int64)
    p_true = np.concatenate([t.truth_phase for t in test]).astype(np.int64)
    cm_g = np.zeros((N_CLASSES, N_CLASSES), dtype=np.int64)
    np.add.at(cm_g, (g_true, g_pred), 1)
    cm_p = np.zeros((len(PHASES), len(PHASES)), dtype=np.int64)
    np.add.at(cm_p, (p_true, p_pred), 1)
    result = {
        "fold": fold,
        "test_trials": sorted({t.trial for t in test}),
        "n_train_trials": len(train),
        "n_test_trials": len(test),
        "n_gesture_train_windows": model.info["n_gesture_windows"],
        "n_phase_train_windows": model.info["n_phase_windows"],
        "n_test_windows": int(len(X)),
        "gesture_acc": float(np.mean(g_pred == g_true)),
        "phase_acc": float(np.mean(p_pred == p_true)),
        "normalisation": mvc_source,
        "n_tree_nodes": model.n_nodes(),
    }
    return result, cm_g, cm_p


def summarize_subject(data: SubjectData, folds: Sequence[Dict[str, Any]]) -> Dict[str, Any]:
    agreements = [t.ggs_agreement for t in data.trials if t.ggs_agreement is not None]
    return {
        "truth": data.truth,
        "phase_truth": data.phase_truth if data.truth == "recorded" else "ggs",
        "split": "folders" if data.fixed_split else "folds",
        "fs": data.config.fs,
        "channels": list(data.config.channels),
        "n_trials": len(data.trials),
        "skipped_trials": data.skipped,
        "folds": list(folds),
        "mean": {
            "gesture_acc": float(np.mean([f["gesture_acc"] for f in folds])),
            "phase_acc": float(np.mean([f["phase_acc"] for f in folds])),
        },
        "ggs_phase_agreement": float(np.mean(agreements)) if agreements else None,
        "breakpoints_s": {t.source: [b / data.config.fs for b in t.breakpoints] for t in data.trials},
    }


def assemble_report(dataset: str, settings: EvalSettings, subjects: Dict[str, Dict[str, Any]],
                    cm_gesture: np.ndarray, cm_phase: np.ndarray) -> Dict[str, Any]:
    means = [s["mean"] for s in subjects.values()]
    return {
        "dataset": dataset,
        "settings": settings.to_dict(),
        "subjects": subjects,
        "overall": {
            "gesture_acc": float(np.mean([m["gesture_acc"] for m in means])),
            "phase_acc": float(np.mean([m["phase_acc"] for m in means])),
        },
        "confusion": {
            "gesture": cm_gesture.tolist(),
            "phase": cm_phase.tolist(),
            "phase_names": list(PHASES),
            "note": "rows: truth, columns: prediction; summed over subjects and folds",
        },
        "versions": package_versions(),
    }


def evaluate_dataset(ds: EmgDataset, settings: EvalSettings, subjects: Optional[Sequence[str]] = None) -> Dict[str, Any]:
    """The whole cross-validation without progress output (see ``scripts/evaluate_emg.py``)."""
    cm_g = np.zeros((N_CLASSES, N_CLASSES), dtype=np.int64)
    cm_p = np.zeros((len(PHASES), len(PHASES)), dtype=np.int64)
    out: Dict[str, Dict[str, Any]] = {}
    for subject in subjects or ds.subjects():
        data = prepare_subject(ds, subject, settings)
        folds = []
        for f in range(settings.folds):
            res, g, p = run_fold(data, f, settings)
            folds.append(res)
            cm_g += g
            cm_p += p
        out[subject] = summarize_subject(data, folds)
    return assemble_report(str(ds.root), settings, out, cm_g, cm_p)
