"""Per-subject EMG decoders for the closed loop, trained the paper's way on the protocol's
training trials only (DESIGN.md section 5).

Every training trial is segmented by GGS on its raw EMG (``intent.emg.evaluation.prepare_subject``);
the GGS phases are the only training labels (the simulator's recorded phases are never used for
training).  Both forests (gesture on rest/reach/grasp windows, motion phase on all four phases)
are fitted on all training windows of the subject; the MVC recordings give the normalisation.
Models are cached as skops files next to a JSON key (the data set's generation key, the settings
and the seed): a matching file is reused, anything else is retrained.

For fitting the fusion rules' reliability, decisions on training trials must come from a model
that did not train on them (a fully grown forest is sure of its own training windows):
:func:`fold_models` trains one model per fold of repetition ids, and :func:`fold_of` says which
model may decode a given training trial.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Tuple


from intent.emg.classifier import ForestParams, ModelFileError, load_model, save_model
from intent.emg.dataset import EmgDataset
from intent.emg.evaluation import EvalSettings, SubjectData, fit_ggs_model, prepare_subject, trial_folds, training_mvc
from intent.fileio import read_json, write_json

CALIBRATION_FOLDS = 2


@dataclass(frozen=True)
class DecoderSettings:
    """How the subject's decoders are trained (the paper's defaults)."""

    forest: ForestParams = ForestParams()
    lam: Optional[float] = None  # GGS lambda; None: intent.emg.ggs.DEFAULT_LAMBDA
    seed: int = 0

    def eval_settings(self) -> EvalSettings:
        kw: Dict[str, Any] = {"forest": self.forest, "seed": self.seed, "truth": "recorded"}
        if self.lam is not None:
            kw["lam"] = self.lam
        return EvalSettings(**kw)

    def to_dict(self) -> Dict[str, Any]:
        from dataclasses import asdict

        return {"forest": asdict(self.forest), "lam": self.lam, "seed": self.seed}


def annotate(dataset_root: Path, subject: str, settings: DecoderSettings) -> SubjectData:
    """GGS-annotated training trials of one subject (the slow part: GGS on every trial)."""
    return prepare_subject(EmgDataset(dataset_root), subject, settings.eval_settings())


def _fit(data: SubjectData, trials, settings: DecoderSettings, seed: int, info: Dict[str, Any]):
    mvc, _ = training_mvc(data, trials)
    return fit_ggs_model(data, trials, settings.forest, seed, mvc, info)


def train_subject_model(data: SubjectData, settings: DecoderSettings, seed: int):
    """Both forests on every (training) trial of ``data``."""
    return _fit(data, data.trials, settings, seed, {"subject": data.subject, "n_trials": len(data.trials)})


def fold_models(data: SubjectData, settings: DecoderSettings, seed: int) -> Tuple[List[List[int]], List[Any]]:
    """(repetition ids per fold, one model per fold trained on the other folds)."""
    folds = trial_folds([t.trial for t in data.trials], CALIBRATION_FOLDS, seed, data.subject)
    models = []
    for f, ids in enumerate(folds):
        train = [t for t in data.trials if t.trial not in set(ids)]
        models.append(_fit(data, train, settings, seed + 1 + f,
                           {"subject": data.subject, "held_out_trials": ids}))
    return folds, models


def fold_of(folds: Sequence[Sequence[int]], trial: int) -> int:
    for f, ids in enumerate(folds):
        if int(trial) in ids:
            return f
    raise ValueError(f"repetition {trial} is in no fold {list(folds)}")


def cached_model(path: Path, key: Dict[str, Any], make) -> Any:
    """The model at ``path`` when its key file matches ``key``, else ``make()`` saved there."""
    key_path = Path(str(path) + ".key.json")
    want = json.loads(json.dumps(key))
    if path.is_file() and key_path.is_file():
        try:
            stored = read_json(key_path, ValueError, checked=True)
            if {k: v for k, v in stored.items() if k != "checksum"} == want:
                return load_model(path)
        except (ModelFileError, ValueError, OSError):
            pass  # damaged, foreign or older: retrain below
    model = make()
    save_model(model, path)
    write_json(key_path, want, checksum=True)
    return model


def train_on_session(session, settings: DecoderSettings = DecoderSettings(), seed: int = 0,
                     trials: Optional[Sequence[int]] = None):
    """A subject model trained on a recorded session's training trials (those with
    ``split == "train"``, every trial when the session marks none; or the given ``trials``),
    GGS-annotated like every other training path, normalised by the session's MVC recordings."""
    import tempfile

    from intent.emg.dataset import write_recording
    from intent.sessions import trial_recordings

    if trials is None:
        marked = [t.index for t in session.trials if t.split == "train"]
        trials = marked or [t.index for t in session.trials]
    if not trials:
        raise ValueError(f"{session.source}: no trials to train on")
    recs = trial_recordings(session, trials)
    with tempfile.TemporaryDirectory(prefix="graspfusion-train-") as tmp:
        for i, rec in enumerate(recs):
            write_recording(Path(tmp) / f"{i:05d}.npz", rec)
        data = annotate(Path(tmp), session.subject, settings)
    return train_subject_model(data, settings, seed)
