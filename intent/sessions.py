"""Recorded sessions as files: every stream of one subject's session on one clock.

A session (synthetic or real) is what a lab records in one sitting: raw EMG (any channels, any
rate, possibly in buffers with gaps), gaze (a point in the world-camera image + confidence),
optionally world-camera frames, the cue and phase events, the object / label / cells of each
trial, the subject and session ids, and the subject's MVC recordings.  Every time stamp is in
seconds on the session's clock (one clock for all streams; importers align foreign clocks to it).

File format (``.npz``, ``format`` = ``"graspfusion-session"``, ``format_version`` 1), read with
``allow_pickle=False``:

================= ==================== ========================================================
field             type                 meaning
================= ==================== ========================================================
format            str                  ``"graspfusion-session"``
format_version    int                  1
meta_json         str                  JSON: subject, session, EMG fs and channels, units, the
                                       trials table (see ``Trial``), MVC recordings (muscle,
                                       start, stop), ``info`` (source, generator config...)
emg               float (n, channels)  raw EMG, any unit
emg_t             float64 (n,)         sample times, strictly increasing (gaps allowed)
emg_phase         int (n,)             optional: phase id per sample (ground truth, e.g. of a
                                       simulator; real sessions have phase events instead)
gaze_xy           float (m, 2)         normalised image point (0..1, origin bottom-left)
gaze_confidence   float (m,)           0..1 (0 in blinks / dropouts)
gaze_t            float64 (m,)         sample times, strictly increasing
event_t           float64 (e,)         event times, non-decreasing
event_kind        str (e,)             ``EVENT_KINDS`` (cue, reach, grasp, return, rest_post, ...)
event_trial       int (e,)             index into the trials table, -1 for none
frame_t           float64 (f,)         optional: frame times
frame_data        uint8 (bytes,)       optional: the frames' encoded images (PNG/JPEG), back
                                       to back; ``frame_offsets`` (f + 1,) int64 bounds them
mvc_emg           float (k, channels)  the MVC recordings back to back (``meta.mvc`` bounds)
checksum          str                  SHA-256 over every other field (name, dtype, shape, bytes)
================= ==================== ========================================================

Writes are atomic (temporary file + rename); a reader checks the format, version, checksum and
every field, and every error names the file and the field.  ``trial_recordings`` cuts a session
into the per-trial recordings of ``intent.emg.dataset``, so every EMG tool runs on a session.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Optional, Sequence, Tuple, Union

import numpy as np

from intent.fileio import atomic_path
from intent.npzfile import checksum, read_npz
from intent.taxonomy import N_CLASSES, PHASE_IDS

FORMAT = "graspfusion-session"
FORMAT_VERSION = 1
#: event kinds: the audio cue that starts a trial, the onsets of its phases (``rest_post``: the
#: rest after the return), and free-form markers of real recordings
EVENT_KINDS: Tuple[str, ...] = ("cue", "reach", "grasp", "return", "rest_post", "trial_end", "marker")
PHASE_EVENTS: Tuple[str, ...] = ("reach", "grasp", "return", "rest_post")

PathLike = Union[str, Path]


class SessionError(ValueError):
    """A session file or object that is missing, damaged or invalid; names file and field."""


def _fail(source: str, field_name: Optional[str], message: str) -> SessionError:
    where = f"{source}: field '{field_name}'" if field_name else source
    return SessionError(f"{where}: {message}")


@dataclass
class Trial:
    """One trial of the session: what the person was asked to do and when.

    ``t_start`` / ``t_end`` bound the trial's samples on the session clock (the cue is an event);
    ``split`` is ``"train"``, ``"test"`` or ``""`` (unknown)."""

    index: int
    object: str
    label: int
    repetition: int
    t_start: float
    t_end: float
    start_cell: int = -1
    target_cell: int = -1
    split: str = ""

    def __post_init__(self) -> None:
        self.index, self.label, self.repetition = int(self.index), int(self.label), int(self.repetition)
        self.t_start, self.t_end = float(self.t_start), float(self.t_end)
        self.start_cell, self.target_cell = int(self.start_cell), int(self.target_cell)


@dataclass
class MvcRecording:
    muscle: str
    start: int  # first row in ``Session.mvc_emg``
    stop: int


@dataclass
class Session:
    subject: str
    session: str
    emg: np.ndarray
    emg_t: np.ndarray
    fs: float
    channels: Tuple[str, ...]
    gaze_xy: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    gaze_confidence: np.ndarray = field(default_factory=lambda: np.zeros(0))
    gaze_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    event_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    event_kind: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.str_))
    event_trial: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    trials: List[Trial] = field(default_factory=list)
    mvc_emg: Optional[np.ndarray] = None
    mvc: List[MvcRecording] = field(default_factory=list)
    emg_phase: Optional[np.ndarray] = None
    frame_t: Optional[np.ndarray] = None
    frame_data: Optional[np.ndarray] = None
    frame_offsets: Optional[np.ndarray] = None
    info: Dict[str, Any] = field(default_factory=dict)
    emg_unit: str = "a.u."
    source: str = field(default="<session>", compare=False)

    def __post_init__(self) -> None:
        self.validate()

    # --- derived views -------------------------------------------------------------------
    def events_of(self, trial: int) -> Dict[str, float]:
        """``{kind: time}`` of one trial's events (the first of each kind)."""
        out: Dict[str, float] = {}
        for t, k, i in zip(self.event_t, self.event_kind, self.event_trial):
            if int(i) == trial and str(k) not in out:
                out[str(k)] = float(t)
        return out

    def frame(self, i: int) -> bytes:
        if self.frame_offsets is None:
            raise IndexError("session has no frames")
        return self.frame_data[self.frame_offsets[i]:self.frame_offsets[i + 1]].tobytes()

    @property
    def n_frames(self) -> int:
        return 0 if self.frame_t is None else len(self.frame_t)

    def subset(self, trials: Sequence[int]) -> "Session":
        """A session of only these trials (renumbered 0, 1, ... in the given order): the samples,
        events and frames within their ``t_start .. t_end``; the MVC recordings stay."""
        picked = [self.trials[i] for i in trials]

        def inside(t):
            t = np.asarray(t)
            m = np.zeros(len(t), bool)
            for tr in picked:
                m |= (t >= tr.t_start) & (t < tr.t_end)
            return m

        e, g = inside(self.emg_t), inside(self.gaze_t)
        renum = {tr.index: k for k, tr in enumerate(picked)}
        ev = np.array([int(i) in renum for i in self.event_trial], bool)
        frames = {}
        if self.frame_t is not None:
            keep = np.flatnonzero(inside(self.frame_t))
            chunks = [self.frame(int(i)) for i in keep]
            frames = dict(frame_t=self.frame_t[keep], frame_data=np.frombuffer(b"".join(chunks), np.uint8),
                          frame_offsets=np.concatenate([[0], np.cumsum([len(c) for c in chunks])]).astype(np.int64))
        return Session(
            self.subject, self.session, self.emg[e], self.emg_t[e], self.fs, self.channels, self.gaze_xy[g],
            self.gaze_confidence[g], self.gaze_t[g], self.event_t[ev], self.event_kind[ev],
            np.array([renum[int(i)] for i in self.event_trial[ev]], np.int64),
            [Trial(**{**asdict(tr), "index": k}) for k, tr in enumerate(picked)], self.mvc_emg, list(self.mvc),
            None if self.emg_phase is None else self.emg_phase[e], info=dict(self.info), emg_unit=self.emg_unit,
            source=f"{self.source} trials {list(trials)}", **frames)

    # --- validation --------------------------------------------------------------------------
    def validate(self) -> None:
        src = self.source
        emg = np.asarray(self.emg)
        if emg.ndim != 2 or emg.dtype.kind not in "fiu":
            raise _fail(src, "emg", f"must be a numeric (samples, channels) array, got {emg.dtype} {emg.shape}")
        if emg.shape[1] == 0:
            raise _fail(src, "emg", "has no channels")
        if not np.isfinite(emg).all():
            raise _fail(src, "emg", "holds NaN/inf values")
        self.emg = emg
        self.emg_t = _times(src, "emg_t", self.emg_t, len(emg), strict=True)
        if self.emg_phase is not None:
            ph = np.asarray(self.emg_phase).reshape(-1)
            if ph.dtype.kind not in "iu" or len(ph) != len(emg) or (len(ph) and (ph.min() < 0 or ph.max() > 3)):
                raise _fail(src, "emg_phase", f"must hold one phase id 0..3 per EMG sample ({len(emg)})")
            self.emg_phase = ph.astype(np.int16)
        try:
            self.fs = float(self.fs)
        except (TypeError, ValueError):
            raise _fail(src, "fs", f"must be a number, got {self.fs!r}") from None
        if not (np.isfinite(self.fs) and self.fs > 0):
            raise _fail(src, "fs", f"must be a positive sampling rate, got {self.fs}")
        self.channels = tuple(str(c) for c in self.channels)
        if len(self.channels) != emg.shape[1] or len(set(self.channels)) != len(self.channels):
            raise _fail(src, "channels", f"need {emg.shape[1]} unique names, got {list(self.channels)}")
        xy = np.asarray(self.gaze_xy, dtype=np.float64).reshape(-1, 2) if np.size(self.gaze_xy) else np.zeros((0, 2))
        conf = np.asarray(self.gaze_confidence, dtype=np.float64).reshape(-1)
        if len(conf) != len(xy):
            raise _fail(src, "gaze_confidence", f"{len(conf)} values for {len(xy)} gaze samples")
        if len(conf) and (not np.isfinite(conf).all() or conf.min() < 0 or conf.max() > 1):
            raise _fail(src, "gaze_confidence", "must lie in 0..1")
        if not np.isfinite(xy).all():
            raise _fail(src, "gaze_xy", "holds NaN/inf values (use confidence 0 for lost samples)")
        self.gaze_xy, self.gaze_confidence = xy, conf
        self.gaze_t = _times(src, "gaze_t", self.gaze_t, len(xy), strict=True)
        self.event_t = _times(src, "event_t", self.event_t, None, strict=False)
        kinds = np.asarray(self.event_kind).astype(np.str_).reshape(-1)
        trials = np.asarray(self.event_trial).reshape(-1)
        if len(kinds) != len(self.event_t) or len(trials) != len(self.event_t):
            raise _fail(src, "event_kind", f"{len(kinds)} kinds and {len(trials)} trial indices for "
                        f"{len(self.event_t)} event times")
        bad = sorted(set(kinds.tolist()) - set(EVENT_KINDS))
        if bad:
            raise _fail(src, "event_kind", f"unknown kind(s) {bad}; known: {', '.join(EVENT_KINDS)}")
        if trials.dtype.kind not in "iu":
            raise _fail(src, "event_trial", f"must hold integer trial indices, got {trials.dtype}")
        self.event_kind, self.event_trial = kinds, trials.astype(np.int64)
        self.trials = [t if isinstance(t, Trial) else Trial(**t) for t in self.trials]
        for i, t in enumerate(self.trials):
            if t.index != i:
                raise _fail(src, "meta_json", f"trials[{i}].index is {t.index}; trials are numbered 0, 1, ...")
            if not 0 <= t.label < N_CLASSES:
                raise _fail(src, "meta_json", f"trials[{i}].label {t.label} outside 0..{N_CLASSES - 1}")
            if not t.t_start < t.t_end:
                raise _fail(src, "meta_json", f"trials[{i}]: t_start {t.t_start} is not before t_end {t.t_end}")
            if t.split not in ("", "train", "test"):
                raise _fail(src, "meta_json", f"trials[{i}].split must be 'train', 'test' or '', got {t.split!r}")
        if len(trials) and (trials.min() < -1 or trials.max() >= len(self.trials)):
            raise _fail(src, "event_trial", f"indices must be -1 or 0..{len(self.trials) - 1}")
        if self.mvc_emg is not None:
            m = np.asarray(self.mvc_emg)
            if m.ndim != 2 or m.shape[1] != emg.shape[1] or not np.isfinite(m).all():
                raise _fail(src, "mvc_emg", f"must be finite (samples, {emg.shape[1]}), got {m.shape}")
            self.mvc_emg = m
        self.mvc = [r if isinstance(r, MvcRecording) else MvcRecording(**r) for r in self.mvc]
        n_mvc = 0 if self.mvc_emg is None else len(self.mvc_emg)
        for r in self.mvc:
            if not 0 <= r.start < r.stop <= n_mvc:
                raise _fail(src, "meta_json", f"MVC recording {r.muscle!r} rows {r.start}..{r.stop} outside "
                            f"mvc_emg's {n_mvc} rows")
        if self.frame_t is not None:
            self.frame_t = _times(src, "frame_t", self.frame_t, None, strict=True)
            data = np.asarray(self.frame_data, dtype=np.uint8).reshape(-1)
            off = np.asarray(self.frame_offsets).reshape(-1)
            if (off.dtype.kind not in "iu" or len(off) != len(self.frame_t) + 1 or (len(off) and off[0] != 0)
                    or np.any(np.diff(off) < 0) or off[-1] != len(data)):
                raise _fail(src, "frame_offsets", f"must be {len(self.frame_t) + 1} non-decreasing offsets from 0 "
                            f"to {len(data)}")
            self.frame_data, self.frame_offsets = data, off.astype(np.int64)

    # --- file I/O ----------------------------------------------------------------------------
    def meta(self) -> Dict[str, Any]:
        return {
            "subject": self.subject, "session": self.session, "fs": self.fs, "channels": list(self.channels),
            "emg_unit": self.emg_unit, "trials": [asdict(t) for t in self.trials],
            "mvc": [asdict(r) for r in self.mvc], "info": self.info,
        }

    def arrays(self) -> Dict[str, np.ndarray]:
        a = {
            "format": np.str_(FORMAT), "format_version": np.int64(FORMAT_VERSION),
            "meta_json": np.str_(json.dumps(self.meta(), sort_keys=True)),
            "emg": self.emg, "emg_t": self.emg_t,
            "gaze_xy": self.gaze_xy, "gaze_confidence": self.gaze_confidence, "gaze_t": self.gaze_t,
            "event_t": self.event_t, "event_kind": self.event_kind, "event_trial": self.event_trial,
        }
        if self.mvc_emg is not None:
            a["mvc_emg"] = self.mvc_emg
        if self.emg_phase is not None:
            a["emg_phase"] = self.emg_phase
        if self.frame_t is not None:
            a.update(frame_t=self.frame_t, frame_data=self.frame_data, frame_offsets=self.frame_offsets)
        return a


def _times(src: str, name: str, values, n: Optional[int], strict: bool) -> np.ndarray:
    t = np.asarray(values, dtype=np.float64).reshape(-1)
    if n is not None and len(t) != n:
        raise _fail(src, name, f"{len(t)} time stamps for {n} samples")
    if not np.isfinite(t).all():
        raise _fail(src, name, "holds NaN/inf time stamps")
    d = np.diff(t)
    if len(d) and (np.any(d <= 0) if strict else np.any(d < 0)):
        i = int(np.flatnonzero(d <= 0 if strict else d < 0)[0])
        raise _fail(src, name, f"time stamps must be {'strictly increasing' if strict else 'non-decreasing'}; "
                    f"sample {i + 1} ({t[i + 1]!r}) follows {t[i]!r}")
    return t


def write_session(path: PathLike, session: Session) -> Path:
    """Validate and write ``session`` to ``path`` (``.npz``), atomically, with its checksum."""
    session.validate()
    path = Path(path)
    if path.suffix != ".npz":
        raise SessionError(f"{path}: session files are .npz files")
    arrays = session.arrays()
    arrays["checksum"] = np.str_(checksum(arrays))
    with atomic_path(path, suffix=".npz") as tmp:
        np.savez(tmp, **arrays)
    return path


def read_session(path: PathLike) -> Session:
    """Load, verify (format, version, checksum) and validate a session file."""
    path = Path(path)
    src = str(path)
    arrays = read_npz(path, SessionError)
    for name in ("format", "format_version", "meta_json", "emg", "emg_t", "checksum"):
        if name not in arrays:
            raise _fail(src, name, "missing")
    for name in ("format", "meta_json", "checksum"):
        if arrays[name].shape != () or arrays[name].dtype.kind != "U":
            raise _fail(src, name, f"must be a string, got {arrays[name].dtype} {arrays[name].shape}")
    if str(arrays["format"]) != FORMAT:
        raise _fail(src, "format", f"{str(arrays['format'])!r} is not {FORMAT!r}")
    v = arrays["format_version"]
    if v.shape != () or v.dtype.kind not in "iu":
        raise _fail(src, "format_version", f"must be an integer scalar, got {v.dtype} {v.shape}")
    if not 1 <= int(v) <= FORMAT_VERSION:
        raise _fail(src, "format_version", f"{int(v)}; this code reads 1..{FORMAT_VERSION}")
    if str(arrays["checksum"]) != checksum(arrays):
        raise _fail(src, "checksum", "does not match the contents: the file was changed or damaged")
    try:
        meta = json.loads(str(arrays["meta_json"]))
        fs, channels = meta["fs"], meta["channels"]
        if not isinstance(meta, dict) or not isinstance(channels, list):
            raise TypeError("not an object with a channel list")
    except (ValueError, KeyError, TypeError) as exc:
        raise _fail(src, "meta_json", f"not the session's JSON metadata ({exc})") from None
    try:
        return Session(
            subject=str(meta.get("subject", "")), session=str(meta.get("session", "")),
            emg=arrays["emg"], emg_t=arrays["emg_t"], fs=fs, channels=tuple(channels),
            gaze_xy=arrays.get("gaze_xy", np.zeros((0, 2))), gaze_confidence=arrays.get("gaze_confidence", np.zeros(0)),
            gaze_t=arrays.get("gaze_t", np.zeros(0)), event_t=arrays.get("event_t", np.zeros(0)),
            event_kind=arrays.get("event_kind", np.zeros(0, np.str_)),
            event_trial=arrays.get("event_trial", np.zeros(0, np.int64)),
            trials=[Trial(**t) for t in meta.get("trials", [])], mvc_emg=arrays.get("mvc_emg"),
            mvc=[MvcRecording(**r) for r in meta.get("mvc", [])], emg_phase=arrays.get("emg_phase"),
            frame_t=arrays.get("frame_t"),
            frame_data=arrays.get("frame_data"), frame_offsets=arrays.get("frame_offsets"),
            info=meta.get("info", {}), emg_unit=str(meta.get("emg_unit", "a.u.")), source=src,
        )
    except SessionError:
        raise
    except (TypeError, ValueError, OverflowError) as exc:  # a trial or MVC entry with unknown keys or odd values
        raise _fail(src, "meta_json", f"malformed trial or MVC entry: {exc}") from None


# --- sessions as per-trial recordings -------------------------------------------------------------

def trial_phase(session: Session, trial: Trial, t: np.ndarray) -> Optional[np.ndarray]:
    """Per-sample phase ids at times ``t`` from the trial's phase events, or None when the trial
    has none (a held gesture, a recording without phase markers)."""
    ev = session.events_of(trial.index)
    if not all(k in ev for k in ("reach", "grasp", "return")):
        return None
    phase = np.full(len(t), PHASE_IDS["rest"], dtype=np.int16)
    for name in ("reach", "grasp", "return"):
        phase[t >= ev[name]] = PHASE_IDS[name]
    if "rest_post" in ev:
        phase[t >= ev["rest_post"]] = PHASE_IDS["rest"]
    return phase


def trial_samples(session: Session, trial: Trial) -> slice:
    """The EMG rows of one trial: ``t_start <= t < t_end``."""
    a, b = np.searchsorted(session.emg_t, [trial.t_start, trial.t_end], side="left")
    return slice(int(a), int(b))


def trial_recordings(session: Session, trials: Optional[Sequence[int]] = None) -> List[Any]:
    """The session cut into ``intent.emg.dataset.Recording`` s: one per trial (label: the trial's
    grasp outside rest; phases: the session's per-sample phases if it has them, else from the
    trial's phase events if it has those) plus one per MVC recording."""
    from intent.emg.dataset import Recording

    out = []
    for tr in session.trials if trials is None else [session.trials[i] for i in trials]:
        rows = trial_samples(session, tr)
        t = session.emg_t[rows]
        if len(t) == 0:
            raise _fail(session.source, "emg_t", f"trial {tr.index} ({tr.t_start}..{tr.t_end} s) has no EMG samples")
        phase = session.emg_phase[rows] if session.emg_phase is not None else trial_phase(session, tr, t)
        label = (np.where(phase == PHASE_IDS["rest"], 0, tr.label) if phase is not None
                 else np.full(len(t), tr.label)).astype(np.int16)
        out.append(Recording(session.emg[rows], session.fs, label, session.channels, session.subject,
                             session.session, tr.repetition, phase=phase,
                             source=f"{session.source} trial {tr.index}"))
    for m, r in enumerate(session.mvc):
        out.append(Recording(session.mvc_emg[r.start:r.stop], session.fs, np.zeros(r.stop - r.start, np.int16),
                             session.channels, session.subject, session.session, m, kind="mvc",
                             source=f"{session.source} MVC {r.muscle}"))
    return out
