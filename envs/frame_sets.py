"""Rendered frame sets for the vision module: physical trials of the protocol rendered by
``sim.vision_data`` and stored in the format of ``intent.vision.dataset`` (glue between sim and
intent, so it lives in ``envs``; rendering workers import it as installed code).

Which trials: the protocol's shared 4/2 split (``sim.protocol.test_trials``, keyed by the
object's catalog index): the training set holds frames of training trials only, the test set
frames of test trials only.  Training frames are drawn stratified over the trial (one in each of
``train_frames`` equal time bins, on the 60 Hz camera clock), test frames every ``test_step``
seconds, so accuracy per phase weights time as the paper's does.  A fraction ``distractors`` of
the trials gets 1..``max_distractors`` other objects on unused cells.  Training frames get their
GrabCut-refined foreground masks for copy-paste.  Rendering runs in ``workers`` processes (one
OpenGL context and compiled scene each).

A frame set file whose stored key (preset, seed, source fingerprint) matches is reused.
"""

from __future__ import annotations

import multiprocessing as mp
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np

from envs import sources

# bump when this file changes what is rendered for the same preset and seed; 2: moved from
# scripts/_vision_data.py to envs/ (same frames; the fingerprint changed with the move)
GENERATOR_VERSION = 2
#: what the frames depend on besides preset and seed; hashed into the cache key
_SOURCES = ("sim/vision_data.py", "sim/gaze.py", "sim/trial.py", "sim/motion.py",
            "sim/scene.py", "sim/render.py", "sim/hand.py", "sim/protocol.py", "intent/vision/masks.py",
            "assets/mjcf/objects.json", "assets/mjcf/preshapes.json", "assets/mjcf/hand.xml")


@dataclass(frozen=True)
class DataPreset:
    subjects: Tuple[int, ...] = (0,)
    sessions: Tuple[str, ...] = ("cw",)
    width: int = 480  # the detector's default input (intent.vision.detector.DEFAULT_SIZE)
    train_frames: int = 8  # frames per training trial
    test_step: float = 0.2  # s between test frames
    distractors: float = 0.5  # fraction of trials with distractors
    max_distractors: int = 3
    objects: Optional[Tuple[str, ...]] = None  # None: the whole catalog

    def as_dict(self) -> Dict[str, Any]:
        d = asdict(self)
        d["subjects"], d["sessions"] = list(self.subjects), list(self.sessions)
        d["objects"] = list(self.objects) if self.objects else None
        return d


DATA_PRESETS = {
    "tiny": DataPreset(width=320, train_frames=3, test_step=0.5, objects=(
        "water_bottle", "candle", "soda_can", "tablet_stand", "bowl", "die", "jam_jar", "tennis_ball", "basket",
        "juice_carton", "card_stand", "pill_bottle", "marker")),
    "quick": DataPreset(),
    # two subjects x both sessions: 5,184 training and 4,320 test frames at 480 x 270 (about 6 GB
    # in memory while rendering; a third subject would not fit comfortably in 24 GB)
    "paper": DataPreset(subjects=(0, 1), sessions=("cw", "ccw"), train_frames=6, test_step=0.4),
}


def source_fingerprint() -> str:
    """SHA-256 over the files in ``_SOURCES`` (missing files count as empty)."""
    return sources.source_fingerprint(_SOURCES)


def trial_keys(preset: DataPreset, seed: int, split: str) -> List[Tuple[int, str, int, int]]:
    """(subject, session, catalog index, trial) of the ``split`` ("train" / "test") trials."""
    from sim import protocol
    from sim.catalog import Catalog

    cat = Catalog()
    specs = cat.select(list(preset.objects) if preset.objects else None)
    out = []
    for s in preset.subjects:
        for session in preset.sessions:
            for spec in specs:
                test = protocol.test_trials(seed, s, session, spec.index)
                for trial in range(protocol.TRIALS_PER_OBJECT):
                    if (trial in test) == (split == "test"):
                        out.append((int(s), session, int(spec.index), int(trial)))
    return out


def frame_times(preset: DataPreset, split: str, rng: np.random.Generator) -> np.ndarray:
    from sim import protocol
    from sim.vision_data import CAMERA_RATE

    T = protocol.TRIAL_DURATION
    if split == "test":
        return np.arange(preset.test_step / 2, T, preset.test_step)
    edges = np.linspace(0.0, T, preset.train_frames + 1)
    t = rng.uniform(edges[:-1], edges[1:])
    return np.minimum(np.round(t * CAMERA_RATE) / CAMERA_RATE, T - 1.0 / CAMERA_RATE)


# --- rendering workers -----------------------------------------------------------------------

_STATE: Dict[str, Any] = {}


def _init_worker(width: int) -> None:
    import cv2

    from sim.catalog import Catalog
    from sim.vision_data import FrameRenderer

    cv2.setNumThreads(1)
    cat = Catalog()
    _STATE["catalog"] = cat
    _STATE["renderer"] = FrameRenderer(list(cat), width=width)
    from sim import protocol

    sched = protocol.schedule([(o.name, o.label) for o in cat])
    _STATE["cue"] = {(s.session, s.object_index, s.trial): s.t_start for s in sched}


def _render_trial(job) -> Dict[str, Any]:
    """Render one trial (in a worker) and return its frames as arrays."""
    from intent.vision.masks import foreground_mask
    from sim.protocol import Subject, rng_for, session_index

    (subject, session, index, trial), preset_d, seed, split = job
    preset = DataPreset(**{**preset_d, "subjects": tuple(preset_d["subjects"]), "sessions": tuple(preset_d["sessions"]),
                           "objects": tuple(preset_d["objects"]) if preset_d["objects"] else None})
    cat = _STATE["catalog"]
    fr = _STATE["renderer"]
    spec = cat.objects[index]
    rng = rng_for(seed, "vision", subject, session_index(session), index, trial, 1)
    n_d = int(rng.integers(1, preset.max_distractors + 1)) if rng.random() < preset.distractors else 0
    times = frame_times(preset, split, rng)
    tf = fr.trial(spec, session, trial, Subject.from_seed(seed, subject), seed, frame_times=times, n_distractors=n_d,
                  session_time=_STATE["cue"][(session, index, trial)])
    out: Dict[str, List[Any]] = {k: [] for k in ("images", "entity", "fg", "t", "column", "gaze_xy", "gaze_confidence",
                                                  "boxes", "box_label", "box_pixels", "box_entity", "box_object",
                                                  "box_target", "box_count")}
    idx_of = {o.name: o.index for o in cat}
    from sim.vision_data import OBJECT0

    for f in tf.frames:
        out["images"].append(f.rgb)
        out["entity"].append(f.entity)
        out["fg"].append(foreground_mask(f.rgb, f.entity) if split == "train" else np.zeros(f.entity.shape, bool))
        out["t"].append(f.t)
        out["column"].append(f.column)
        out["gaze_xy"].append(f.gaze_xy)
        out["gaze_confidence"].append(f.gaze_confidence)
        n = 0
        for i, name in enumerate(f.names):
            if name not in f.boxes:
                continue
            box, px = f.boxes[name]
            out["boxes"].append(box)
            out["box_label"].append(f.labels[i])
            out["box_pixels"].append(px)
            out["box_entity"].append(OBJECT0 + i)
            out["box_object"].append(idx_of[name])
            out["box_target"].append(name == f.target)
            n += 1
        out["box_count"].append(n)
    out["key"] = (subject, session_index(session), index, trial)
    out["label"] = spec.label
    out["outcome"] = tf.outcome.reason
    out["distractors"] = [d.spec.name for d in tf.distractors]
    return out


def build_frame_set(preset: DataPreset, seed: int, split: str, workers: int = 2,
                    progress: Optional[Callable[[int, int], None]] = None, keys: Optional[Sequence] = None):
    """Render the ``split`` frames of ``preset`` (or only the trials ``keys`` of
    :func:`trial_keys`) into an ``intent.vision.dataset.FrameSet``."""
    from intent.vision.dataset import FrameSet
    from sim.catalog import Catalog

    keys = trial_keys(preset, seed, split) if keys is None else list(keys)
    jobs = [(k, preset.as_dict(), int(seed), split) for k in keys]
    results: List[Dict[str, Any]] = []
    if workers <= 1:
        _init_worker(preset.width)
        for j, job in enumerate(jobs):
            results.append(_render_trial(job))
            if progress:
                progress(j + 1, len(jobs))
    else:
        ctx = mp.get_context("spawn")
        with ctx.Pool(workers, initializer=_init_worker, initargs=(preset.width,)) as pool:
            for j, r in enumerate(pool.imap(_render_trial, jobs, chunksize=4)):
                results.append(r)
                if progress:
                    progress(j + 1, len(jobs))
    names = Catalog().names()
    kw: Dict[str, Any] = {}
    for k in ("images", "entity", "fg", "t", "column", "gaze_xy", "gaze_confidence"):
        kw[k] = np.stack([x for r in results for x in r[k]]) if results else np.zeros((0,))
    nf = [len(r["t"]) for r in results]
    kw["target_label"] = np.concatenate([np.full(n, r["label"]) for n, r in zip(nf, results)])
    kw["key"] = np.concatenate([np.tile(np.asarray(r["key"]), (n, 1)) for n, r in zip(nf, results)])
    for k in ("boxes", "box_label", "box_pixels", "box_entity", "box_object", "box_target"):
        vals = [x for r in results for x in r[k]]
        kw[k] = np.asarray(vals) if vals else np.zeros((0, 4) if k == "boxes" else (0,))
    counts = np.concatenate([r["box_count"] for r in results])
    kw["box_frame"] = np.repeat(np.arange(len(counts)), counts)
    outcomes: Dict[str, int] = {}
    for r in results:
        outcomes[r["outcome"]] = outcomes.get(r["outcome"], 0) + 1
    meta = {"split": split, "preset": preset.as_dict(), "seed": int(seed), "trials": len(results),
            "trial_outcomes": outcomes, "trials_with_distractors": int(sum(1 for r in results if r["distractors"])),
            "generator_version": GENERATOR_VERSION, "sources": source_fingerprint()}
    return FrameSet(**kw, object_names=np.asarray(names), meta=meta)


def load_or_build(folder: Path, preset: DataPreset, seed: int, split: str, workers: int = 2,
                  log: Callable[[str], None] = print):
    """The ``split`` frame set of ``preset`` from ``folder/<split>.npz`` when it was made with the
    same preset, seed and sources; else render it and save it there."""
    from intent.vision.dataset import FrameSet, FrameSetError

    path = Path(folder) / f"{split}.npz"
    want = {"split": split, "preset": preset.as_dict(), "seed": int(seed), "generator_version": GENERATOR_VERSION,
            "sources": source_fingerprint()}
    if path.is_file():
        try:
            fs = FrameSet.load(path)
            if all(fs.meta.get(k) == v for k, v in want.items()):
                log(f"{split}: reusing {path} ({len(fs)} frames)")
                return fs
            log(f"{split}: {path} was made with other settings or sources; rendering again")
        except FrameSetError as e:
            log(f"{split}: cannot reuse {path}: {e}")
    n_trials = len(trial_keys(preset, seed, split))
    log(f"{split}: rendering {n_trials} trials ({workers} worker{'s' if workers != 1 else ''})")
    step = max(1, n_trials // 10)

    def progress(i: int, n: int) -> None:
        if i % step == 0 or i == n:
            log(f"{split}: {i}/{n} trials")

    fs = build_frame_set(preset, seed, split, workers, progress)
    fs.save(path)
    log(f"{split}: {len(fs)} frames, {len(fs.boxes)} boxes -> {path}")
    return fs
