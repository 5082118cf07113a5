"""Labelled EMG recordings on disk: one ``.npz`` per recording, a folder of them is a data set.

File format (``format_version`` 1), arrays stored with ``numpy.savez`` and read with
``allow_pickle=False`` (no field may hold Python objects):

============== ============================ ====================================================
field          type                         meaning
============== ============================ ====================================================
emg            float, (samples, channels)   raw EMG, any unit (volts, mV, ADC counts)
fs             float scalar                 sampling rate in Hz
label          int, (samples,)              grasp label per sample, 0 = rest (intent.taxonomy)
phase          int, (samples,), optional    phase per sample (0 rest, 1 reach, 2 grasp, 3 return)
channels       str, (channels,)             electrode / muscle names, unique
subject        str scalar                   subject id
session        str scalar                   session id (e.g. "cw", "ccw")
trial          int scalar                   trial / repetition id (cross-validation groups)
kind           str scalar, optional         "trial" (default) or "mvc" (calibration recording)
format_version int scalar, optional         2 (absent: 1)
checksum       str scalar (version >= 2)    SHA-256 over every other field (``intent.npzfile``)
============== ============================ ====================================================

Version 1 files (no checksum; written before it existed or by other tools) are still read.

A trial file holds one trial: its nonzero labels are all the same grasp (``grasp_label``).
MVC recordings of a subject (``kind="mvc"``, label all 0) give the normalisation reference.
Writers write to a temporary file in the target folder and ``os.replace`` it, so readers never see
partial files.  Every validation error names the file and the field.

The text importer reads the usual layouts of public EMG data sets -- a CSV/TXT file per
recording, a row per sample, a column per channel, optional header row -- and takes label,
repetition, subject and session from the file name by a regular expression with named groups.
Data sets that label every sample instead (a ``restimulus``-style column: 0 = rest, else the
gesture held) name that column (``label_column``); a file holding several held gestures is cut
into one trial per gesture, each keeping the rest around it up to the midpoints of the rest
between gestures.  Such trials have no phase array: there is no reach or return in a held
gesture.  An import writes into a staging folder and moves the files into place only when
every file converted, then writes ``import_manifest.json`` (files, sources, SHA-256) last, so a
stopped import leaves nothing that looks complete.
"""

from __future__ import annotations

import dataclasses
import os
import re
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Dict, Iterator, List, Mapping, Optional, Sequence, Tuple, Union

import numpy as np

from intent.taxonomy import N_CLASSES, PHASES, label_id

from intent.fileio import atomic_path, file_sha256, write_json
from intent.npzfile import checksum, read_npz
from .config import generic_channel_names

FORMAT_VERSION = 2  # 2: adds ``checksum``; version 1 files are still read
KINDS: Tuple[str, ...] = ("trial", "mvc")
REQUIRED_FIELDS: Tuple[str, ...] = ("emg", "fs", "label", "channels", "subject", "session", "trial")
OPTIONAL_FIELDS: Tuple[str, ...] = ("phase", "kind", "format_version", "checksum")

PathLike = Union[str, Path]


class RecordingError(ValueError):
    """A recording that is missing, unreadable or invalid; the message names file and field."""


def _fail(source: str, field_name: Optional[str], message: str) -> RecordingError:
    where = f"{source}: field '{field_name}'" if field_name else source
    return RecordingError(f"{where}: {message}")


@dataclass
class Recording:
    """One recording in memory.  ``source`` (a path or a description) is used in messages."""

    emg: np.ndarray
    fs: float
    label: np.ndarray
    channels: Tuple[str, ...]
    subject: str
    session: str
    trial: int
    phase: Optional[np.ndarray] = None
    kind: str = "trial"
    source: str = field(default="<recording>", compare=False)

    def __post_init__(self) -> None:
        self.validate()

    @property
    def n_samples(self) -> int:
        return int(self.emg.shape[0])

    @property
    def n_channels(self) -> int:
        return int(self.emg.shape[1])

    @property
    def duration_s(self) -> float:
        return self.n_samples / self.fs

    @property
    def grasp_label(self) -> int:
        """The trial's grasp: its nonzero label (0 if it never leaves rest)."""
        nonzero = np.unique(self.label[self.label != 0])
        if len(nonzero) > 1:
            raise _fail(self.source, "label", f"several grasp labels {nonzero.tolist()} in one trial; "
                        "a trial file holds one grasp")
        return int(nonzero[0]) if len(nonzero) else 0

    def validate(self) -> None:
        """Check shapes, values and ids; normalise types.  Raises ``RecordingError``."""
        src = self.source
        emg = np.asarray(self.emg)
        if emg.dtype.kind not in "fiu":
            raise _fail(src, "emg", f"must be numeric, got dtype {emg.dtype}")
        if emg.ndim != 2:
            raise _fail(src, "emg", f"must be 2-D (samples, channels), got shape {emg.shape}")
        if emg.shape[0] == 0:
            raise _fail(src, "emg", "recording has no samples (empty or truncated file?)")
        if emg.shape[1] == 0:
            raise _fail(src, "emg", "recording has no channels")
        finite = np.isfinite(emg)
        if not finite.all():
            bad = np.argwhere(~finite)
            raise _fail(src, "emg", f"{len(bad)} NaN/inf value(s), first at sample {bad[0][0]}, channel {bad[0][1]}")
        self.emg = emg.astype(np.float64, copy=False) if emg.dtype.kind != "f" else emg
        n, c = emg.shape
        try:
            fs = float(np.asarray(self.fs).reshape(()))
        except (TypeError, ValueError):
            raise _fail(src, "fs", f"must be a number, got {self.fs!r}") from None
        if not (np.isfinite(fs) and fs > 0):
            raise _fail(src, "fs", f"must be a positive sampling rate in Hz, got {fs}")
        self.fs = fs
        self.label = _per_sample_ints(src, "label", self.label, n, range(N_CLASSES))
        if self.phase is not None:
            self.phase = _per_sample_ints(src, "phase", self.phase, n, range(len(PHASES)))
        channels = tuple(str(ch) for ch in np.asarray(self.channels).reshape(-1))
        if len(channels) != c:
            raise _fail(src, "channels", f"{len(channels)} names for {c} EMG channels")
        if len(set(channels)) != len(channels):
            raise _fail(src, "channels", f"names must be unique, got {list(channels)}")
        self.channels = channels
        self.subject = _scalar_str(src, "subject", self.subject)
        self.session = _scalar_str(src, "session", self.session)
        try:
            trial = np.asarray(self.trial).reshape(())
            if trial.dtype.kind not in "iu" and not (trial.dtype.kind == "f" and float(trial).is_integer()):
                raise ValueError
            self.trial = int(trial)
        except (TypeError, ValueError):
            raise _fail(src, "trial", f"must be an integer id, got {self.trial!r}") from None
        if self.trial < 0:
            raise _fail(src, "trial", f"must be >= 0, got {self.trial}")
        self.kind = _scalar_str(src, "kind", self.kind)
        if self.kind not in KINDS:
            raise _fail(src, "kind", f"must be one of {KINDS}, got {self.kind!r}")


def _per_sample_ints(src: str, name: str, values, n: int, allowed: range) -> np.ndarray:
    arr = np.asarray(values)
    if arr.ndim != 1:
        raise _fail(src, name, f"must be 1-D (one value per sample), got shape {arr.shape}")
    if len(arr) != n:
        raise _fail(src, name, f"has {len(arr)} values but emg has {n} samples")
    if arr.dtype.kind == "f":
        if not np.isfinite(arr).all() or not np.all(arr == np.round(arr)):
            raise _fail(src, name, "must hold integers")
    elif arr.dtype.kind not in "iub":
        raise _fail(src, name, f"must hold integers, got dtype {arr.dtype}")
    arr = arr.astype(np.int16)
    bad = (arr < allowed.start) | (arr >= allowed.stop)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise _fail(src, name, f"value {int(arr[i])} at sample {i} outside {allowed.start}..{allowed.stop - 1}")
    return arr


def _scalar_str(src: str, name: str, value) -> str:
    arr = np.asarray(value)
    if arr.ndim != 0 and arr.size != 1:
        raise _fail(src, name, f"must be a single value, got shape {arr.shape}")
    return str(arr.reshape(()).item()) if arr.dtype.kind not in "US" else str(arr.reshape(()))


# --- reading and writing ----------------------------------------------------------------------


def write_recording(path: PathLike, rec: Recording) -> Path:
    """Validate ``rec`` and write it to ``path`` (a ``.npz``), atomically."""
    rec.validate()
    path = Path(path)
    if path.suffix != ".npz":
        raise ValueError(f"{path}: recordings are .npz files")
    arrays: Dict[str, np.ndarray] = {
        "emg": rec.emg,
        "fs": np.float64(rec.fs),
        "label": rec.label,
        "channels": np.array(rec.channels, dtype=np.str_),
        "subject": np.str_(rec.subject),
        "session": np.str_(rec.session),
        "trial": np.int64(rec.trial),
        "kind": np.str_(rec.kind),
        "format_version": np.int64(FORMAT_VERSION),
    }
    if rec.phase is not None:
        arrays["phase"] = rec.phase
    arrays["checksum"] = np.str_(checksum(arrays))
    with atomic_path(path, suffix=".npz") as tmp:
        np.savez(tmp, **arrays)
    return path


def _version(path: Path, arrays: Dict[str, np.ndarray]) -> int:
    if "format_version" not in arrays:
        return 1
    v = arrays["format_version"]
    if v.shape != () or v.dtype.kind not in "iu":
        raise _fail(str(path), "format_version", f"must be an integer scalar, got {v.dtype} {v.shape}")
    version = int(v)
    if not 1 <= version <= FORMAT_VERSION:
        raise _fail(str(path), "format_version", f"{version}; this code reads 1..{FORMAT_VERSION}")
    return version


def read_recording(path: PathLike) -> Recording:
    """Load, verify (version 2 and later: the checksum) and validate one recording file."""
    path = Path(path)
    values = read_npz(path, RecordingError)
    missing = [f for f in REQUIRED_FIELDS if f not in values]
    if missing:
        raise _fail(str(path), missing[0], f"missing (required fields: {', '.join(REQUIRED_FIELDS)})")
    if _version(path, values) >= 2 or "checksum" in values:  # a checksum is always verified, whatever the version
        if "checksum" not in values:
            raise _fail(str(path), "checksum", "missing (format_version 2 files carry one)")
        if values["checksum"].shape != () or str(values["checksum"]) != checksum(values):
            raise _fail(str(path), "checksum", "does not match the contents: the file was changed or damaged")
    return Recording(
        emg=values["emg"], fs=values["fs"], label=values["label"], channels=tuple(values["channels"].reshape(-1)),
        subject=values["subject"], session=values["session"], trial=values["trial"],
        phase=values.get("phase"), kind=values.get("kind", "trial"), source=str(path),
    )


@dataclass(frozen=True)
class RecordingInfo:
    """A recording's ids, read without loading its samples."""

    path: Path
    subject: str
    session: str
    trial: int
    kind: str


def _trial_id(src: str, value) -> int:
    trial = np.asarray(value)
    whole = trial.dtype.kind in "iu" or (trial.dtype.kind == "f" and trial.shape == () and float(trial).is_integer())
    if trial.shape != () or not whole or int(trial) < 0:
        raise _fail(src, "trial", f"must be an integer id >= 0, got {trial.dtype} {trial.shape}")
    return int(trial)


def read_info(path: PathLike) -> RecordingInfo:
    """A recording's ids (its samples are neither read nor verified: ``read_recording`` does that)."""
    path = Path(path)
    src = str(path)
    values = read_npz(path, RecordingError, fields=("subject", "session", "trial", "kind"))
    for name in ("subject", "session", "trial"):
        if name not in values:
            raise _fail(src, name, "missing")
    subject = _scalar_str(src, "subject", values["subject"])
    session = _scalar_str(src, "session", values["session"])
    kind = _scalar_str(src, "kind", values["kind"]) if "kind" in values else "trial"
    return RecordingInfo(path, subject, session, _trial_id(src, values["trial"]), kind)


class EmgDataset:
    """A folder (searched recursively) of recording files, loaded lazily.

    Iterating yields ``Recording`` objects one at a time; ``infos`` reads only the ids.
    """

    def __init__(self, root: PathLike, paths: Optional[Sequence[Path]] = None,
                 infos: Optional[Sequence[RecordingInfo]] = None) -> None:
        self.root = Path(root)
        if paths is None:
            if not self.root.is_dir():
                raise RecordingError(f"{self.root}: not a folder of recordings")
            paths = sorted(self.root.rglob("*.npz"))
        self.paths: List[Path] = list(paths)
        self._infos: Optional[List[RecordingInfo]] = list(infos) if infos is not None else None

    def __len__(self) -> int:
        return len(self.paths)

    def __iter__(self) -> Iterator[Recording]:
        for p in self.paths:
            yield read_recording(p)

    def __getitem__(self, i: int) -> Recording:
        return read_recording(self.paths[i])

    @property
    def infos(self) -> List[RecordingInfo]:
        if self._infos is None:
            self._infos = [read_info(p) for p in self.paths]
        return self._infos

    def subjects(self) -> List[str]:
        return sorted({i.subject for i in self.infos})

    def filter(self, subject: Optional[str] = None, kind: Optional[str] = None,
               session: Optional[str] = None) -> "EmgDataset":
        """The recordings with the given subject / kind / session (``None`` = any)."""
        keep = [i for i in self.infos
                if (subject is None or i.subject == str(subject))
                and (kind is None or i.kind == kind)
                and (session is None or i.session == str(session))]
        return EmgDataset(self.root, [i.path for i in keep], keep)


# --- importing text files ---------------------------------------------------------------------

TEXT_PATTERNS: Tuple[str, ...] = ("*.csv", "*.txt")


def _sniff_delimiter(line: str) -> Optional[str]:
    for d in (",", ";", "\t"):
        if d in line:
            return d
    return None  # whitespace


def _is_number(token: str) -> bool:
    try:
        float(token)
        return True
    except ValueError:
        return False


def read_text_matrix(path: PathLike, delimiter: Optional[str] = None,
                     usecols: Optional[Sequence[int]] = None) -> Tuple[np.ndarray, Optional[List[str]]]:
    """A numeric text table (``rows = samples``) and its header names if it has a header row."""
    path = Path(path)
    if not path.is_file():
        raise _fail(str(path), None, "no such file")
    with open(path, "r", encoding="utf-8", errors="replace") as f:
        first = ""
        n_skip = 0
        for line in f:
            n_skip += 1
            if line.strip():
                first = line.strip()
                break
    if not first:
        raise _fail(str(path), "emg", "file is empty")
    delim = delimiter if delimiter is not None else _sniff_delimiter(first)
    tokens = [t.strip() for t in (first.split(delim) if delim else first.split())]
    has_header = not all(_is_number(t) for t in tokens if t)
    header = tokens if has_header else None
    try:
        data = np.loadtxt(path, delimiter=delim, skiprows=n_skip if has_header else n_skip - 1,
                          usecols=usecols, ndmin=2, dtype=np.float64)
    except ValueError as exc:
        raise _fail(str(path), "emg", f"not a numeric table (truncated line or stray text?): {exc}") from None
    if data.shape[0] == 0:
        raise _fail(str(path), "emg", "no samples after the header")
    if header is not None and usecols is not None:
        try:
            header = [header[i] for i in usecols]
        except IndexError:
            header = None
    if header is not None and len(header) != data.shape[1]:
        header = None
    return data, header


@dataclass(frozen=True)
class ImportSpec:
    """How to turn text files into recordings (see ``import_text_recordings``)."""

    fs: float
    regex: str
    channels: Optional[Tuple[str, ...]] = None
    usecols: Optional[Tuple[int, ...]] = None
    delimiter: Optional[str] = None
    subject: str = "0"
    session: str = "0"
    mvc_regex: Optional[str] = None
    label_map: Mapping[str, str] = field(default_factory=dict)
    patterns: Tuple[str, ...] = TEXT_PATTERNS
    label_column: Optional[int] = None  # 0-based column of a per-sample label (0 = rest), if any


IMPORT_MANIFEST = "import_manifest.json"
IMPORT_MANIFEST_VERSION = 1


def _parse_name(spec: ImportSpec, name: str, source: str) -> Optional[Dict[str, object]]:
    """Ids from a file name, or ``None`` if the name does not match (file skipped)."""
    is_mvc = spec.mvc_regex is not None and re.search(spec.mvc_regex, name) is not None
    m = re.search(spec.regex, name)
    if m is None and not is_mvc:
        return None
    groups = m.groupdict() if m else {}
    out: Dict[str, object] = {
        "subject": groups.get("subject") or spec.subject,
        "session": groups.get("session") or spec.session,
        "kind": "mvc" if is_mvc else "trial",
    }
    rep = groups.get("trial") or groups.get("rep") or groups.get("repetition")
    try:
        out["trial"] = int(rep) if rep is not None else 0
    except ValueError:
        raise _fail(source, "trial", f"repetition {rep!r} parsed from the file name is not an integer") from None
    out["has_trial"] = rep is not None
    if is_mvc:
        out["label"] = 0
    elif spec.label_column is None:
        raw = groups.get("label")
        if raw is None:
            raise RecordingError(f"--regex {spec.regex!r} has no named group 'label' (needed for {source})")
        out["label"] = _map_label(spec, raw, source, "parsed from the file name")
    return out


def _map_label(spec: ImportSpec, raw, source: str, where: str) -> int:
    """A source label (file-name text or a column value) as a graspfusion label id."""
    if isinstance(raw, float) and raw.is_integer():
        raw = int(raw)
    raw = str(raw)
    raw = spec.label_map.get(raw, raw)
    try:
        return label_id(int(raw) if raw.lstrip("-").isdigit() else raw)
    except ValueError as exc:
        raise _fail(source, "label", f"{raw!r} {where}: {exc}") from None


def _label_column(spec: ImportSpec, data: np.ndarray, source: str) -> np.ndarray:
    """The per-sample label column mapped to label ids (validated: integers, known labels)."""
    col = data[:, spec.label_column]
    if not np.all(np.isfinite(col)) or not np.all(col == np.round(col)):
        i = int(np.flatnonzero(~np.isfinite(col) | (col != np.round(col)))[0])
        raise _fail(source, "label", f"column {spec.label_column} holds {col[i]!r} at sample {i}; "
                    "a per-sample label column holds integer labels")
    ids = {v: _map_label(spec, v, source, f"in column {spec.label_column}") for v in np.unique(col)}
    return np.vectorize(ids.__getitem__, otypes=[np.int16])(col) if len(col) else col.astype(np.int16)


def held_gesture_segments(label: np.ndarray) -> List[Tuple[int, int, int]]:
    """``(start, stop, label)`` of each held gesture of a per-sample label array: a run of one
    nonzero label, widened into the rest on both sides up to the midpoint of the rest between it
    and its neighbours (the file's start and end for the first and last).  Two gestures without
    rest between them meet where the label changes.  No gesture: no segments."""
    label = np.asarray(label)
    n = len(label)
    change = np.flatnonzero(np.diff(label)) + 1
    starts = np.concatenate([[0], change])
    stops = np.concatenate([change, [n]])
    runs = [(int(a), int(b), int(label[a])) for a, b in zip(starts, stops) if label[a] != 0]
    out = []
    for i, (a, b, g) in enumerate(runs):
        lo = 0 if i == 0 else (runs[i - 1][1] + a) // 2
        hi = n if i == len(runs) - 1 else (b + runs[i + 1][0]) // 2
        out.append((lo, hi, g))
    return out



def import_text_recordings(src_dir: PathLike, out_dir: PathLike, spec: ImportSpec) -> Tuple[List[Path], List[Path]]:
    """Convert every matching text file under ``src_dir`` into ``.npz`` recordings under ``out_dir``.

    The named groups of ``spec.regex`` (searched in the file name) give ``label`` (an id 0..13, a
    taxonomy name, or a key of ``label_map``; not needed with ``label_column``), ``trial`` (or
    ``rep`` / ``repetition``), and optionally ``subject`` and ``session``.  Without a label
    column every sample of a trial file gets the file's label and GGS later decides which
    samples are rest; with ``spec.label_column`` the column labels each sample (mapped through
    ``label_map``), is not an EMG channel, and a file with several held gestures becomes one
    trial per gesture (``held_gesture_segments``): ``<stem>_NNN.npz``, numbered per file, their
    trial id counting that label's repetitions of the subject and session in file order (the
    file name's ``trial`` group is used when the file holds one gesture).  Files matching
    ``mvc_regex`` become MVC recordings.  Output files are ``OUT/<subject>/<stem>[_NNN].npz``.

    Everything is converted into a staging folder first; only when every file converted are the
    recordings moved into ``out_dir`` and ``import_manifest.json`` written, last.  Returns
    ``(written, skipped)``: skipped files did not match the regular expressions.  Invalid files
    raise ``RecordingError`` naming the file and field, and leave ``out_dir`` as it was.
    """
    src_dir, out_dir = Path(src_dir), Path(out_dir)
    if not src_dir.is_dir():
        raise RecordingError(f"{src_dir}: not a folder")
    sources = set()
    for pat in spec.patterns:
        try:
            sources |= {p for p in src_dir.rglob(pat) if p.is_file()}
        except (ValueError, NotImplementedError) as exc:  # "", an absolute pattern
            raise RecordingError(f"file pattern {pat!r}: {exc}; give patterns relative to {src_dir}") from None
    sources = sorted(sources)
    skipped: List[Path] = []
    targets: Dict[Path, str] = {}
    repetitions: Dict[Tuple[str, str, int], int] = {}
    out_dir.parent.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.importing-", dir=out_dir.parent))
    try:
        for src in sources:
            ids = _parse_name(spec, src.name, str(src))
            if ids is None:
                skipped.append(src)
                continue
            for rel, rec in _recordings_of_file(spec, src, ids, repetitions):
                if rel in targets:
                    raise RecordingError(f"{src}: would overwrite {out_dir / rel}, already written from "
                                         f"{targets[rel]}")
                targets[rel] = str(src)
                write_recording(staging / rel, rec)
        written = []
        for rel in targets:
            (out_dir / rel).parent.mkdir(parents=True, exist_ok=True)
            os.replace(staging / rel, out_dir / rel)
            written.append(out_dir / rel)
        manifest = {
            "format_version": IMPORT_MANIFEST_VERSION,
            "source": str(src_dir),
            "fs": spec.fs,
            "label_column": spec.label_column,
            "files": [{"file": str(rel), "source": targets[rel], "sha256": file_sha256(out_dir / rel)}
                      for rel in targets],
            "skipped": [str(p) for p in skipped],
        }
        write_json(out_dir / IMPORT_MANIFEST, manifest, checksum=True)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    return written, skipped


def _recordings_of_file(spec: ImportSpec, src: Path, ids: Dict[str, object],
                        repetitions: Dict[Tuple[str, str, int], int]) -> List[Tuple[Path, Recording]]:
    """The recordings one text file becomes, with their paths relative to the output folder."""
    usecols = spec.usecols
    if spec.label_column is not None and usecols is not None and spec.label_column in usecols:
        raise _fail(str(src), "label", f"--label-column {spec.label_column} is also in --usecols")
    read_cols = None if usecols is None else tuple(usecols) + (
        (spec.label_column,) if spec.label_column is not None else ())
    data, header = read_text_matrix(src, spec.delimiter, read_cols)
    if spec.label_column is not None:
        if usecols is None:
            if not 0 <= spec.label_column < data.shape[1]:
                raise _fail(str(src), "label", f"--label-column {spec.label_column} but the file has "
                            f"{data.shape[1]} columns")
            keep = [i for i in range(data.shape[1]) if i != spec.label_column]
            label_at = spec.label_column
        else:
            keep, label_at = list(range(len(usecols))), len(usecols)
        labels = _label_column(dataclasses.replace(spec, label_column=label_at), data, str(src))
        header = [header[i] for i in keep] if header is not None else None
        data = data[:, keep]
    if spec.channels is not None:
        if len(spec.channels) != data.shape[1]:
            raise _fail(str(src), "channels", f"{data.shape[1]} data columns but {len(spec.channels)} "
                        "channel names given")
        channels = tuple(spec.channels)
    else:
        channels = tuple(header) if header is not None else generic_channel_names(data.shape[1])
    subject, session, kind = str(ids["subject"]), str(ids["session"]), str(ids["kind"])
    folder = Path(_safe_name(subject))

    def make(emg, label, trial, source):
        return Recording(emg=emg, fs=spec.fs, label=label, channels=channels, subject=subject,
                         session=session, trial=int(trial), kind=kind, source=source)

    if spec.label_column is None or kind == "mvc":
        label = (np.full(len(data), ids["label"], dtype=np.int16) if spec.label_column is None
                 else np.zeros(len(data), dtype=np.int16))
        return [(folder / f"{src.stem}.npz", make(data, label, ids["trial"], str(src)))]
    segments = held_gesture_segments(labels)
    if not segments:
        raise _fail(str(src), "label", f"column {spec.label_column} is rest (0) throughout: no gesture to import")
    out = []
    for k, (a, b, g) in enumerate(segments):
        key = (subject, session, g)
        if len(segments) == 1 and ids["has_trial"]:
            trial = int(ids["trial"])
        else:
            trial = repetitions.get(key, 0)
            repetitions[key] = trial + 1
        name = f"{src.stem}.npz" if len(segments) == 1 else f"{src.stem}_{k:03d}.npz"
        out.append((folder / name, make(data[a:b], labels[a:b], trial, f"{src} samples {a}..{b}")))
    return out


def _safe_name(s: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", s) or "_"
