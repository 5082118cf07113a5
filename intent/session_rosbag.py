"""Sessions as ROS 1 and ROS 2 bags, read and written through ``rosbags`` (no ROS install).

The paper's rig recorded everything in ROS bags; ``write_bag`` stores an
``intent.sessions.Session`` as one and ``read_bag`` loads one back, also bags recorded by a rig
(DAQ-sized EMG buffers with their own stamps and gaps, no graspfusion metadata).  ``rosbags`` is
imported inside the functions, so ``import intent`` works without it (extra ``[ros]``).

Topics and message types (``DEFAULT_TOPICS``; ``read_bag(topics=...)`` / ``write_bag(topics=...)``
rename them, a ``None`` leaves a stream out):

==================================== ===================================== ================================
topic (stream key)                   type                                  content
==================================== ===================================== ================================
``/session/meta`` (meta)             ``std_msgs/msg/String``               one message, stamped at the
                                                                           bag's earliest stamp: JSON with
                                                                           ``format`` =
                                                                           ``"graspfusion-session-bag"``,
                                                                           ``format_version``, subject,
                                                                           session, fs, channels, unit,
                                                                           dtypes, the trials table, MVC
                                                                           bounds, ``info``,
                                                                           ``clock_offset_ns``, message
                                                                           counts, the per-sample phase as
                                                                           runs (``emg_phase_runs``)
``/emg`` (emg)                       ``graspfusion_msgs/msg/EmgBuffer``    the session's EMG, one DAQ
                                                                           buffer a message
``/emg/mvc`` (mvc)                   ``graspfusion_msgs/msg/EmgBuffer``    the MVC recordings;
                                                                           ``header.frame_id``: the
                                                                           recording's muscle; stamps on a
                                                                           virtual clock (row / fs, the
                                                                           recordings back to back from 0)
``/gaze`` (gaze)                     ``graspfusion_msgs/msg/Gaze``         one message a gaze sample
``/events`` (events)                 ``graspfusion_msgs/msg/Event``        one message an event; a cue's
                                                                           ``value`` is its trial as JSON
                                                                           (object, label, repetition,
                                                                           cells, split, t_end)
``/world_camera/image/compressed``   ``sensor_msgs/msg/CompressedImage``   one message a frame: its PNG /
(frames)                                                                   JPEG bytes, ``format`` ``png`` /
                                                                           ``jpeg``
==================================== ===================================== ================================

The custom types are ``MSG_DEFINITIONS`` (``.msg`` text, registered in the ``rosbags`` typestore:
ROS 1 Noetic for ROS 1 bags, ROS 2 Humble for ROS 2 bags).  A bag carries the typestore's full
definitions and hashes: ROS 1 md5sums as ``genmsg`` computes them (checked by the tests against
genmsg's rule and the known sums of ``std_msgs/Header``, ``std_msgs/String`` and
``sensor_msgs/CompressedImage``), ROS 2 RIHS01 type hashes; a reader refuses a graspfusion type
whose hash in the bag differs.

* ``EmgBuffer``: ``header.stamp`` is the time of the buffer's first sample and sample ``i`` of
  the buffer is at ``stamp + i / sample_rate``; ``data`` is row-major ``(samples, n_channels)``
  float64.  No per-sample offsets: a gap or a jitter starts a new buffer, so a reader takes
  buffers of any size, stamps and gaps (it aligns streams by header stamps, never bag times).
  ``write_bag`` cuts buffers of ``buffer_samples`` (default 50: 32 ms at 1562.5 Hz) and starts a
  new one at every gap, at every trial's first sample and wherever a sample would land more
  than 100 ns from ``stamp + i / fs`` (so sample times come back within 100 ns; irregular
  sample times make small buffers, never wrong times).
* ``Gaze``: ``x``, ``y`` (normalised image point, as ``Session.gaze_xy``), ``confidence``.
* ``Event``: ``kind`` (``intent.sessions.EVENT_KINDS``), ``trial`` (-1 for none), ``value``.

Clock: every stamp and every bag (receive) time is ``round(t * 1e9) + clock_offset_ns`` for a
time ``t`` in session seconds; ``clock_offset_ns`` is 0 unless the session has negative times
(then the whole seconds that make every stamp >= 0) and is stored in the metadata.  Stamps are
rounded to the nearest nanosecond, so times come back within 0.5 ns (+ the 100 ns above for EMG
samples).  A bag without graspfusion metadata gets ``clock_offset_ns`` = the earliest stamp's
whole seconds (a rig's Unix time becomes a session clock starting in [0, 1) s, where float64
resolves well under a nanosecond), recorded in ``info["rosbag"]``.

Formats: ``version=2`` writes a rosbag2 folder (metadata version 8, the version ROS 2 Jazzy
writes) with ``storage="sqlite3"`` (default: ``.db3``, the storage every ROS 2
distribution reads without a plugin) or ``"mcap"``; ``version=1`` writes a ROS 1 ``.bag`` (v2.0,
uncompressed).  ``read_bag`` tells them apart by the path (a folder, ``.db3`` / ``.mcap``, or a file
starting ``#ROSBAG V2.0``).  Writes are atomic: the bag is written into a temporary sibling folder
and renamed into place (replacing an existing ROS 2 bag folder moves the old one aside first).

Reading a bag without graspfusion metadata: fs, channels and unit come from the EMG buffers;
trials from the cue events (the k-th cue by stamp opens trial k; its ``value``, JSON or a bare
object name, gives the rest; it ends at its ``t_end``, else at the next cue, else after the last
EMG sample), none without cues.  Every error is an ``intent.sessions.SessionError`` naming the
file and the topic (and field): not a bag, truncated or damaged bags, a missing EMG topic, a
wrong message type or definition on a topic, overlapping or repeated stamps, buffers whose data
is not whole samples, channel lists, rates or units that change between buffers, message counts
that disagree with the metadata; ``rosbags``' own exceptions never escape.
"""

from __future__ import annotations

import contextlib
import functools
import json
import math
import os
import shutil
import tempfile
from dataclasses import asdict
from pathlib import Path
from typing import Any, Callable, Dict, Iterator, List, Mapping, Optional, Tuple, Union

import numpy as np

from intent.fileio import json_checksum
from intent.npzfile import checksum
from intent.sessions import EVENT_KINDS, MvcRecording, Session, SessionError, Trial

PathLike = Union[str, Path]

BAG_FORMAT = "graspfusion-session-bag"
#: 2: the metadata carries ``checksum`` (its own, ``intent.fileio.json_checksum``) and
#: ``stream_checksums`` (each stream's values; stamps are checked for order, not summed: they come
#: back within 100 ns, not bit for bit); version 1 bags are read unverified
BAG_FORMAT_VERSION = 2
#: rosbag2 metadata version written (8: ROS 2 Jazzy's; rosbags writes 8 or 9)
ROSBAG2_VERSION = 8
DEFAULT_BUFFER_SAMPLES = 50
#: largest distance of a written EMG sample's time from ``stamp + i / fs`` before a new buffer starts
TIME_TOLERANCE_S = 100e-9

DEFAULT_TOPICS: Dict[str, str] = {
    "meta": "/session/meta",
    "emg": "/emg",
    "mvc": "/emg/mvc",
    "gaze": "/gaze",
    "events": "/events",
    "frames": "/world_camera/image/compressed",
}

EMG_BUFFER = "graspfusion_msgs/msg/EmgBuffer"
GAZE = "graspfusion_msgs/msg/Gaze"
EVENT = "graspfusion_msgs/msg/Event"
STRING = "std_msgs/msg/String"
COMPRESSED_IMAGE = "sensor_msgs/msg/CompressedImage"

MSG_DEFINITIONS: Dict[str, str] = {
    EMG_BUFFER: """\
# A buffer of EMG samples as a DAQ delivers it.
# header.stamp: time of the buffer's first sample; sample i is at stamp + i / sample_rate
# header.frame_id: "" (on /emg/mvc: the MVC recording's muscle)
std_msgs/Header header
float64 sample_rate  # Hz
string[] channels    # n_channels names (may be empty: unnamed channels)
string unit          # e.g. V, mV, a.u.
uint32 n_channels
float64[] data       # row-major (samples x n_channels): data[i * n_channels + c]
""",
    GAZE: """\
# One gaze sample: a point in the world-camera image.
std_msgs/Header header
float64 x            # normalised image coordinates 0..1, origin bottom-left
float64 y
float64 confidence   # 0..1 (0 in blinks and dropouts)
""",
    EVENT: """\
# A session event: a trial's cue, a phase onset or a free-form marker.
std_msgs/Header header
string kind          # cue, reach, grasp, return, rest_post, trial_end, marker
int32 trial          # index into the session's trials table, -1 for none
string value         # free text; a cue's trial as JSON
""",
}

#: the message type each stream's topic must carry
STREAM_TYPES: Dict[str, str] = {
    "meta": STRING, "emg": EMG_BUFFER, "mvc": EMG_BUFFER, "gaze": GAZE, "events": EVENT, "frames": COMPRESSED_IMAGE,
}


# --- helpers -----------------------------------------------------------------------------------

def _err(src: str, topic: Optional[str], message: str, field_name: Optional[str] = None) -> SessionError:
    where = src
    if topic:
        where += f": topic '{topic}'"
    if field_name:
        where += f" field '{field_name}'"
    return SessionError(f"{where}: {message}")


def _stamp(ns: int) -> str:
    """A stamp as the bag holds it: ``sec.nanosec`` seconds."""
    return f"{int(ns) // 1_000_000_000}.{int(ns) % 1_000_000_000:09d} s"


def _topics(topics: Optional[Mapping[str, Optional[str]]]) -> Dict[str, Optional[str]]:
    out: Dict[str, Optional[str]] = dict(DEFAULT_TOPICS)
    for key, name in (topics or {}).items():
        if key not in DEFAULT_TOPICS:
            raise SessionError(f"topics: unknown stream {key!r}; known: {', '.join(DEFAULT_TOPICS)}")
        out[key] = name
    if out["emg"] is None:
        raise SessionError("topics: the EMG topic cannot be left out")
    used = [n for n in out.values() if n is not None]
    if len(set(used)) != len(used):
        raise SessionError(f"topics: two streams on one topic: {out}")
    return out


def _rosbags():
    try:
        import rosbags  # noqa: F401
    except ImportError:  # pragma: no cover - the [ros] extra is missing
        raise SessionError("ROS bags need the 'rosbags' package: pip install 'graspfusion[ros]'") from None


@functools.lru_cache(maxsize=None)
def typestore(version: int):
    """The ``rosbags`` typestore of ROS ``version`` (1: Noetic, 2: Humble) with the graspfusion
    types registered."""
    _rosbags()
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC if version == 1 else Stores.ROS2_HUMBLE)
    types: Dict[str, Any] = {}
    for name, text in MSG_DEFINITIONS.items():
        types.update(get_types_from_msg(text, name))
    store.register(types)
    return store


def to_ns(t: np.ndarray) -> np.ndarray:
    """Session seconds to integer nanoseconds, rounded to the nearest (``t - floor(t)`` is exact in
    float64, so the only rounding is that of the fraction's nanoseconds)."""
    t = np.asarray(t, dtype=np.float64)
    sec = np.floor(t)
    ns = np.rint((t - sec) * 1e9).astype(np.int64)
    return sec.astype(np.int64) * 1_000_000_000 + ns


def _from_ns(ns: np.ndarray, offset_ns: int) -> np.ndarray:
    return (np.asarray(ns, dtype=np.int64) - np.int64(offset_ns)) / 1e9


def _clock_offset(*times: np.ndarray) -> int:
    lo = min((float(np.min(t)) for t in times if t is not None and len(t)), default=0.0)
    return 0 if lo >= 0 else int(math.ceil(-lo)) * 1_000_000_000


def _image_format(data: bytes) -> str:
    if data.startswith(b"\x89PNG"):
        return "png"
    if data.startswith(b"\xff\xd8"):
        return "jpeg"
    return ""


def _runs(values: np.ndarray) -> List[List[int]]:
    """``[[first_row, value], ...]`` of the runs of equal values."""
    if len(values) == 0:
        return []
    starts = np.flatnonzero(np.r_[True, values[1:] != values[:-1]])
    return [[int(s), int(values[s])] for s in starts]


def _unruns(runs: List[List[int]], n: int) -> np.ndarray:
    out = np.zeros(n, dtype=np.int16)
    bounds = [int(r[0]) for r in runs] + [n]
    for (s, v), e in zip(runs, bounds[1:]):
        out[int(s):e] = int(v)
    return out


# --- cutting EMG into buffers --------------------------------------------------------------------

def emg_buffers(t: np.ndarray, fs: float, buffer_samples: int, starts: Tuple[int, ...] = (),
                offset_ns: int = 0) -> List[Tuple[int, int, int]]:
    """``(first_row, stop_row, stamp_ns)`` of the buffers ``write_bag`` cuts samples at times ``t``
    into: at most ``buffer_samples`` each, a new one at every row of ``starts`` and wherever
    ``stamp + i / fs`` (as a reader computes it) would be more than ``TIME_TOLERANCE_S`` off."""
    n = len(t)
    ns = to_ns(t) + offset_ns
    forced = np.unique(np.asarray([s for s in starts if 0 < s < n], dtype=np.int64))
    steps = np.arange(buffer_samples) / fs
    out = []
    a = 0
    while a < n:
        k = int(np.searchsorted(forced, a, side="right"))
        b = min(a + buffer_samples, n, int(forced[k]) if k < len(forced) else n)
        t0 = (ns[a] - offset_ns) / 1e9
        bad = np.flatnonzero(np.abs(t0 + steps[:b - a] - t[a:b]) > TIME_TOLERANCE_S)
        if len(bad):
            b = a + max(int(bad[0]), 1)
        out.append((a, b, int(ns[a])))
        a = b
    return out


# --- writing -------------------------------------------------------------------------------------

@contextlib.contextmanager
def _atomic_bag(path: Path) -> Iterator[Path]:
    """A path to write a bag (file or folder) to, in a temporary sibling folder; renamed onto
    ``path`` on success, removed on error."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmpdir = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent))
    try:
        staged = tmpdir / path.name
        yield staged
        old = None
        if (path.is_dir() and not path.is_symlink()) or (path.exists() and staged.is_dir()):
            old = tmpdir / ".replaced"  # a folder cannot be replaced in one rename: move it aside
            os.replace(path, old)
        try:
            os.replace(staged, path)
        except BaseException:
            if old is not None:
                os.replace(old, path)
            raise
    finally:
        shutil.rmtree(tmpdir, ignore_errors=True)


def write_bag(session: Session, path: PathLike, version: int = 2, buffer_samples: int = DEFAULT_BUFFER_SAMPLES,
              storage: str = "sqlite3", topics: Optional[Mapping[str, Optional[str]]] = None) -> Path:
    """Write ``session`` as a ROS ``version`` (2: rosbag2 folder, ``storage`` ``"sqlite3"`` or
    ``"mcap"``; 1: ``.bag`` file) bag at ``path``, atomically; EMG in buffers of at most
    ``buffer_samples`` samples.  Topics and layout: the module doc."""
    session.validate()
    path = Path(path)
    if version not in (1, 2):
        raise SessionError(f"{path}: ROS bag version must be 1 or 2, got {version!r}")
    if storage not in ("sqlite3", "mcap"):
        raise SessionError(f"{path}: rosbag2 storage must be 'sqlite3' or 'mcap', got {storage!r}")
    if int(buffer_samples) != buffer_samples or buffer_samples < 1:
        raise SessionError(f"{path}: buffer_samples must be a positive integer, got {buffer_samples!r}")
    buffer_samples = int(buffer_samples)
    names = _topics(topics)
    store = typestore(version)
    T = store.types
    Time, Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]
    s = session
    offset = _clock_offset(s.emg_t, s.gaze_t, s.event_t, s.frame_t)
    seq: Dict[str, int] = {}

    def header(key: str, ns: int, frame_id: str = ""):
        stamp = Time(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))
        if version == 1:
            seq[key] = seq.get(key, -1) + 1
            return Header(seq=seq[key], stamp=stamp, frame_id=frame_id)
        return Header(stamp=stamp, frame_id=frame_id)

    # every message as (bag time ns, stream, maker); written in bag-time order
    plan: List[Tuple[int, int, str, Callable[[], Any]]] = []
    order = {k: i for i, k in enumerate(DEFAULT_TOPICS)}

    stamps: Dict[str, List[int]] = {}

    def add(key: str, ns: int, make: Callable[[], Any]) -> None:  # ns: the bag time and the header stamp
        if names[key] is not None:
            plan.append((int(ns), order[key], key, make))
            stamps.setdefault(key, []).append(int(ns))

    channels = list(s.channels)
    emg = np.ascontiguousarray(s.emg, dtype=np.float64)
    trial_rows = tuple(int(np.searchsorted(s.emg_t, tr.t_start)) for tr in s.trials)
    buffers = emg_buffers(s.emg_t, s.fs, buffer_samples, trial_rows, offset)
    for a, b, ns in buffers:
        add("emg", ns, lambda a=a, b=b, ns=ns: T[EMG_BUFFER](
            header=header("emg", ns), sample_rate=s.fs, channels=channels, unit=s.emg_unit,
            n_channels=len(channels), data=emg[a:b].reshape(-1)))
    mvc_buffers: List[Tuple[int, int, int]] = []
    if s.mvc_emg is not None and len(s.mvc_emg):
        mvc = np.ascontiguousarray(s.mvc_emg, dtype=np.float64)
        muscle = np.full(len(mvc), "", dtype=object)
        for r in s.mvc:
            muscle[r.start:r.stop] = r.muscle
        bounds = sorted({r.start for r in s.mvc} | {r.stop for r in s.mvc})
        mvc_buffers = emg_buffers(np.arange(len(mvc)) / s.fs, s.fs, buffer_samples, tuple(bounds), offset)
        for a, b, ns in mvc_buffers:
            add("mvc", ns, lambda a=a, b=b, ns=ns: T[EMG_BUFFER](
                header=header("mvc", ns, str(muscle[a])), sample_rate=s.fs, channels=channels, unit=s.emg_unit,
                n_channels=len(channels), data=mvc[a:b].reshape(-1)))
    for ns, (x, y), c in zip(to_ns(s.gaze_t) + offset, s.gaze_xy, s.gaze_confidence):
        add("gaze", ns, lambda ns=ns, x=x, y=y, c=c: T[GAZE](header=header("gaze", ns), x=float(x), y=float(y),
                                                                confidence=float(c)))
    for ns, kind, trial in zip(to_ns(s.event_t) + offset, s.event_kind, s.event_trial):
        value = ""
        if kind == "cue" and 0 <= trial < len(s.trials):
            row = asdict(s.trials[int(trial)])
            value = json.dumps({k: row[k] for k in ("object", "label", "repetition", "start_cell", "target_cell",
                                                    "split", "t_end")}, sort_keys=True)
        add("events", ns, lambda ns=ns, kind=str(kind), trial=int(trial), value=value: T[EVENT](
            header=header("events", ns), kind=kind, trial=trial, value=value))
    if s.frame_t is not None:
        for i, ns in enumerate(to_ns(s.frame_t) + offset):
            data = s.frame(i)
            add("frames", ns, lambda ns=ns, data=data: T[COMPRESSED_IMAGE](
                header=header("frames", ns), format=_image_format(data), data=np.frombuffer(data, dtype=np.uint8)))
    meta = s.meta()
    meta.update(
        format=BAG_FORMAT, format_version=BAG_FORMAT_VERSION, clock_offset_ns=offset, emg_dtype=s.emg.dtype.str,
        mvc_dtype=None if s.mvc_emg is None else s.mvc_emg.dtype.str, has_mvc=s.mvc_emg is not None,
        has_frames=s.frame_t is not None,
        emg_phase_runs=None if s.emg_phase is None else _runs(s.emg_phase),
        topics={k: v for k, v in names.items()},
        counts={"emg_samples": len(s.emg), "emg_buffers": len(buffers), "mvc_samples": 0 if s.mvc_emg is None
                else len(s.mvc_emg), "mvc_buffers": len(mvc_buffers), "gaze": len(s.gaze_t),
                "events": len(s.event_t), "frames": s.n_frames},
    )
    # a stream left out of the bag (topic None) is left out of the session it holds
    for key, counts in (("mvc", ("mvc_samples", "mvc_buffers")), ("gaze", ("gaze",)), ("events", ("events",)),
                        ("frames", ("frames",))):
        if names[key] is None:
            meta["counts"].update({c: 0 for c in counts})
    if names["mvc"] is None:
        meta.update(has_mvc=False, mvc=[], mvc_dtype=None)
    if names["frames"] is None:
        meta["has_frames"] = False
    meta["stream_checksums"] = {k: v for k, v in stream_checksums(s).items() if names[k] is not None}
    meta["stamp_checksums"] = {k: _stamp_checksum(v) for k, v in stamps.items()}
    meta["checksum"] = json_checksum(meta)
    text = json.dumps(meta, sort_keys=True)
    first = min((p[0] for p in plan), default=offset)
    add("meta", first, lambda: T[STRING](data=text))
    plan.sort(key=lambda p: (p[0], p[1]))

    serialize = store.serialize_ros1 if version == 1 else store.serialize_cdr
    try:
        with _atomic_bag(path) as staged:
            if version == 1:
                from rosbags.rosbag1 import Writer

                writer = Writer(staged)
            else:
                from rosbags.rosbag2 import StoragePlugin, Writer

                writer = Writer(staged, version=ROSBAG2_VERSION,
                                storage_plugin=StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3)
            with writer:
                conns = {}
                for key, topic in names.items():
                    if topic is None or (key != "emg" and not any(p[2] == key for p in plan)):
                        continue
                    if version == 1:
                        conns[key] = writer.add_connection(topic, STREAM_TYPES[key], typestore=store,
                                                           latching=1 if key == "meta" else None)
                    else:
                        conns[key] = writer.add_connection(topic, STREAM_TYPES[key], typestore=store)
                for ns, _, key, make in plan:
                    writer.write(conns[key], ns, serialize(make(), STREAM_TYPES[key]))
    except SessionError:
        raise
    except Exception as exc:  # rosbags' WriterError, SerdeError, an OSError...
        raise _err(str(path), None, f"could not write the bag: {type(exc).__name__}: {exc}") from None
    return path


# --- reading -------------------------------------------------------------------------------------

def bag_version(path: PathLike) -> int:
    """1 for a ROS 1 bag, 2 for a rosbag2 folder or storage file; a ``SessionError`` otherwise."""
    path = Path(path)
    src = str(path)
    if path.is_dir():
        if not (path / "metadata.yaml").is_file():
            raise _err(src, None, "not a ROS 2 bag folder (no metadata.yaml)")
        return 2
    if not path.is_file():
        raise _err(src, None, "no such file or folder")
    if path.suffix in (".db3", ".mcap"):
        return 2
    with open(path, "rb") as f:
        magic = f.read(13)
    if magic == b"#ROSBAG V2.0\n":
        return 1
    raise _err(src, None, "not a ROS bag (neither a rosbag2 folder, a .db3/.mcap file nor a ROS 1 v2.0 .bag)")


def _digest_mismatch(store, version: int, conn) -> Optional[str]:
    """Why the bag's definition of a graspfusion type differs from ours, or None."""
    if conn.msgtype not in MSG_DEFINITIONS or not conn.digest:
        return None
    want = store.generate_msgdef(conn.msgtype)[1] if version == 1 else store.hash_rihs01(conn.msgtype)
    if conn.digest != want:
        return f"the bag's {conn.msgtype} definition differs from graspfusion's ({conn.digest} != {want})"
    return None


def read_bag(path: PathLike, topics: Optional[Mapping[str, Optional[str]]] = None) -> Session:
    """Load the session of a ROS 1 or ROS 2 bag (``topics``: which topic holds which stream,
    ``DEFAULT_TOPICS`` for the rest; ``None`` ignores a stream).  Streams are aligned by their
    header stamps; EMG buffers may have any size, stamps and gaps."""
    path = Path(path)
    src = str(path)
    names = _topics(topics)
    version = bag_version(path)
    _rosbags()
    store = typestore(version)
    by_topic = {t: k for k, t in names.items() if t is not None}
    raw: Dict[str, List[Tuple[int, bytes]]] = {k: [] for k in names}
    try:
        if version == 1:
            from rosbags.rosbag1 import Reader
        else:
            from rosbags.rosbag2 import Reader
        reader = Reader(path)
        reader.open()
    except Exception as exc:
        raise _err(src, None, f"not a readable ROS {version} bag (truncated or damaged?): "
                   f"{type(exc).__name__}: {exc}") from None
    try:
        conns = [c for c in reader.connections if c.topic in by_topic]
        for c in conns:
            key = by_topic[c.topic]
            if c.msgtype != STREAM_TYPES[key]:
                raise _err(src, c.topic, f"carries {c.msgtype}, expected {STREAM_TYPES[key]} ({key})")
            why = _digest_mismatch(store, version, c)
            if why:
                raise _err(src, c.topic, why)
        if not any(by_topic[c.topic] == "emg" for c in conns):
            raise _err(src, names["emg"], f"missing: the bag has no EMG ({EMG_BUFFER}) on it; topics: "
                       f"{sorted({c.topic for c in reader.connections})}")
        try:
            for c, t, data in reader.messages(connections=conns):
                raw[by_topic[c.topic]].append((t, bytes(data)))
            # the bag's own index (ROS 1 connection counts, rosbag2 metadata.yaml) against what was
            # read: a damaged bag can lose messages silently, its metadata message among them (then
            # it would read as a rig's bag, on another clock)
            for c in conns:
                declared = getattr(c, "msgcount", None)
                got = len(raw[by_topic[c.topic]])
                if isinstance(declared, int) and declared != got:
                    raise _err(src, c.topic, f"its index declares {declared} messages, {got} were read: truncated "
                               "or damaged bag")
        except SessionError:
            raise
        except Exception as exc:
            raise _err(src, None, f"reading the messages failed (truncated or damaged bag?): "
                       f"{type(exc).__name__}: {exc}") from None
    finally:
        with contextlib.suppress(Exception):
            reader.close()

    deserialize = store.deserialize_ros1 if version == 1 else store.deserialize_cdr

    def decode(key: str) -> List[Any]:
        out = []
        for i, (_, data) in enumerate(raw[key]):
            try:
                out.append(deserialize(data, STREAM_TYPES[key]))
            except Exception as exc:
                raise _err(src, names[key], f"message {i} does not decode as {STREAM_TYPES[key]}: "
                           f"{type(exc).__name__}: {exc}") from None
        return out

    def stamp_ns(msg) -> int:
        return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)

    meta = _read_meta(src, names["meta"], decode("meta"))
    emg_msgs = decode("emg")
    gaze_msgs = decode("gaze")
    event_msgs = decode("events")
    frame_msgs = decode("frames")
    mvc_msgs = decode("mvc")

    if meta is not None:
        offset = int(meta.get("clock_offset_ns", 0))
    else:
        stamps = [stamp_ns(m) for group in (emg_msgs, gaze_msgs, event_msgs, frame_msgs) for m in group]
        offset = (min(stamps) // 1_000_000_000) * 1_000_000_000 if stamps else 0

    emg, emg_t, fs, channels, unit = _read_emg(src, names["emg"], emg_msgs, stamp_ns, offset, meta)
    if meta is not None:
        _check_count(src, names["emg"], "EMG samples", len(emg), meta, "emg_samples")

    # gaze
    g_ns = np.array([stamp_ns(m) for m in gaze_msgs], dtype=np.int64)
    g_order = np.argsort(g_ns, kind="stable")
    _strict(src, names["gaze"], g_ns[g_order], offset, "header.stamp")
    gaze_xy = np.array([[gaze_msgs[i].x, gaze_msgs[i].y] for i in g_order], dtype=np.float64).reshape(-1, 2)
    gaze_c = np.array([gaze_msgs[i].confidence for i in g_order], dtype=np.float64)
    gaze_t = _from_ns(g_ns[g_order], offset)
    if meta is not None:
        _check_count(src, names["gaze"], "gaze samples", len(gaze_t), meta, "gaze")

    # events
    e_ns = np.array([stamp_ns(m) for m in event_msgs], dtype=np.int64)
    e_order = np.argsort(e_ns, kind="stable")
    event_kind = np.array([str(event_msgs[i].kind) for i in e_order], dtype=np.str_)
    bad = sorted(set(event_kind.tolist()) - set(EVENT_KINDS))
    if bad:
        raise _err(src, names["events"], f"unknown event kind(s) {bad}; known: {', '.join(EVENT_KINDS)}", "kind")
    event_trial = np.array([int(event_msgs[i].trial) for i in e_order], dtype=np.int64)
    event_t = _from_ns(e_ns[e_order], offset)
    event_value = [str(event_msgs[i].value) for i in e_order]
    if meta is not None:
        _check_count(src, names["events"], "events", len(event_t), meta, "events")

    # frames
    frame_t = frame_data = frame_offsets = None
    if frame_msgs or (names["frames"] is not None and meta is not None and meta.get("has_frames")):
        f_ns = np.array([stamp_ns(m) for m in frame_msgs], dtype=np.int64)
        f_order = np.argsort(f_ns, kind="stable")
        _strict(src, names["frames"], f_ns[f_order], offset, "header.stamp")
        blobs = [np.asarray(frame_msgs[i].data, dtype=np.uint8).reshape(-1) for i in f_order]
        frame_t = _from_ns(f_ns[f_order], offset)
        frame_offsets = np.concatenate([[0], np.cumsum([len(b) for b in blobs], dtype=np.int64)]).astype(np.int64)
        frame_data = np.concatenate(blobs) if blobs else np.zeros(0, np.uint8)
        if meta is not None:
            _check_count(src, names["frames"], "frames", len(frame_t), meta, "frames")

    # MVC
    mvc_emg, mvc = _read_mvc(src, names["mvc"], mvc_msgs, stamp_ns, offset, channels, fs, meta)

    # trials, ids, info
    if meta is not None:
        try:
            trials = [Trial(**t) for t in meta.get("trials", [])]
            mvc_meta = [MvcRecording(**r) for r in meta.get("mvc", [])]
        except TypeError as exc:
            raise _err(src, names["meta"], f"malformed trial or MVC entry: {exc}", "trials") from None
        if mvc_emg is not None:
            mvc = mvc_meta
        subject, session_id = str(meta.get("subject", "")), str(meta.get("session", ""))
        info = meta.get("info", {})
        emg_phase = None
        if meta.get("emg_phase_runs") is not None:
            emg_phase = _unruns(meta["emg_phase_runs"], len(emg))
        emg = _cast(emg, meta.get("emg_dtype"))
        if mvc_emg is not None:
            mvc_emg = _cast(mvc_emg, meta.get("mvc_dtype"))
    else:
        trials = _trials_from_cues(src, names["events"], event_t, event_kind, event_value, emg_t, fs)
        subject = session_id = ""
        emg_phase = None
        info = {"source": "ROS bag without graspfusion metadata",
                "rosbag": {"path": src, "version": version, "clock_offset_ns": offset}}
    field_topics = {"emg": "emg", "fs": "emg", "channels": "emg", "gaze": "gaze", "event": "events",
                    "frame": "frames", "mvc": "mvc", "meta_json": "meta" if meta is not None else "events"}
    try:
        session = Session(
            subject=subject, session=session_id, emg=emg, emg_t=emg_t, fs=fs, channels=tuple(channels),
            gaze_xy=gaze_xy, gaze_confidence=gaze_c, gaze_t=gaze_t, event_t=event_t, event_kind=event_kind,
            event_trial=event_trial, trials=trials, mvc_emg=mvc_emg, mvc=mvc, emg_phase=emg_phase,
            frame_t=frame_t, frame_data=frame_data, frame_offsets=frame_offsets, info=info, emg_unit=unit,
            source=src,
        )
    except TypeError as exc:
        raise _err(src, names["meta"], f"malformed metadata: {exc}") from None
    except SessionError as exc:  # the session's own checks: name the topic the field came from
        text = str(exc)
        head = f"{src}: field '"
        if not text.startswith(head):
            raise
        field_name, rest = text[len(head):].split("'", 1)
        key = next((v for k, v in field_topics.items() if field_name.startswith(k)), None)
        if key is None or names.get(key) is None:
            raise
        raise _err(src, names[key], rest.lstrip(": "), field_name) from None
    _verify_streams(src, names, meta, session, {k: [stamp_ns(m) for m in msgs] for k, msgs in (
        ("emg", emg_msgs), ("mvc", mvc_msgs), ("gaze", gaze_msgs), ("events", event_msgs), ("frames", frame_msgs))})
    return session


def _cast(a: np.ndarray, dtype: Optional[str]) -> np.ndarray:
    if not dtype:
        return a
    dt = np.dtype(dtype)
    return a if dt == a.dtype else a.astype(dt)


def _read_meta(src: str, topic: Optional[str], msgs: List[Any]) -> Optional[Dict[str, Any]]:
    if not msgs:
        return None
    if len(msgs) != 1:
        raise _err(src, topic, f"holds {len(msgs)} messages; a session's metadata is one")
    try:
        meta = json.loads(msgs[0].data)
    except ValueError as exc:
        raise _err(src, topic, f"not JSON: {exc}", "data") from None
    if not isinstance(meta, dict) or meta.get("format") != BAG_FORMAT:
        raise _err(src, topic, f"not graspfusion session metadata (format {BAG_FORMAT!r})", "data")
    version = meta.get("format_version")
    if not isinstance(version, int) or version > BAG_FORMAT_VERSION:
        raise _err(src, topic, f"format_version {version!r}; this code reads up to {BAG_FORMAT_VERSION}", "data")
    if version >= 2 or "checksum" in meta:  # a checksum is always verified, whatever the version
        try:
            intact = meta.get("checksum") == json_checksum(meta) and isinstance(meta.get("stream_checksums"), dict)
        except ValueError:
            intact = False
        if not intact:
            raise _err(src, topic, "checksum missing or does not match the metadata: the bag was changed or damaged",
                       "checksum")
    counts = meta.get("counts", {})
    if not isinstance(counts, dict) or not all(isinstance(v, int) and not isinstance(v, bool) and v >= 0
                                               for v in counts.values()):
        raise _err(src, topic, f"counts must be a mapping of non-negative message counts, got {counts!r:.80}", "counts")
    return meta


def stream_checksums(s: Session) -> Dict[str, str]:
    """SHA-256 of each stream's values as a session holds them (what ``read_bag`` compares)."""
    out = {"emg": checksum({"emg": s.emg}),
           "gaze": checksum({"xy": s.gaze_xy, "confidence": s.gaze_confidence}),
           "events": checksum({"kind": np.frombuffer("\n".join(map(str, s.event_kind)).encode(), np.uint8),
                               "trial": np.asarray(s.event_trial, np.int64)})}
    if s.mvc_emg is not None:
        out["mvc"] = checksum({"mvc_emg": s.mvc_emg})
    if s.frame_t is not None:
        out["frames"] = checksum({"data": s.frame_data, "offsets": np.asarray(s.frame_offsets, np.int64)})
    return out


def _stamp_checksum(ns: List[int]) -> str:
    return checksum({"ns": np.sort(np.asarray(ns, dtype=np.int64))})


def _verify_streams(src: str, names: Dict[str, Optional[str]], meta: Optional[Dict[str, Any]], session: Session,
                    stamps: Dict[str, List[int]]) -> None:
    """Each stream's values and header stamps (exact integers in the bag) against the metadata's."""
    if meta is None or not isinstance(meta.get("stream_checksums"), dict):
        return  # version 1: none (a version 2 bag without them is refused by _read_meta)
    want = meta["stream_checksums"]
    for key, got in stream_checksums(session).items():
        if names.get(key) is not None and key in want and want[key] != got:
            raise _err(src, names[key], f"the {key} values do not match the metadata's stream_checksums: the bag "
                       "was changed or damaged", "stream_checksums")
    want = meta.get("stamp_checksums") if isinstance(meta.get("stamp_checksums"), dict) else {}
    for key, ns in stamps.items():
        if names.get(key) is not None and key in want and want[key] != _stamp_checksum(ns):
            raise _err(src, names[key], f"the {key} header stamps do not match the metadata's stamp_checksums: the "
                       "bag was changed or damaged", "header.stamp")


def _check_count(src: str, topic: Optional[str], what: str, have: int, meta: Dict[str, Any], key: str) -> None:
    want = meta.get("counts", {}).get(key)
    if topic is not None and want is not None and int(want) != have:
        raise _err(src, topic, f"holds {have} {what}, the metadata says {want}: truncated or filtered bag")


def _strict(src: str, topic: Optional[str], ns: np.ndarray, offset: int, field_name: str) -> None:
    d = np.diff(ns)
    if len(d) and np.any(d <= 0):
        i = int(np.flatnonzero(d <= 0)[0])
        raise _err(src, topic, f"non-monotonic stamps: two messages stamped {_stamp(ns[i + 1])}", field_name)


def _buffer_fields(src: str, topic: Optional[str], msgs: List[Any], stamp_ns) -> Tuple[float, List[str], str]:
    """Check every buffer's layout and that rate, channels and unit agree; return them."""
    fs = channels = unit = None
    for i, m in enumerate(msgs):
        at = f"message {i} (stamp {_stamp(stamp_ns(m))})"
        n_ch = int(m.n_channels)
        names = [str(c) for c in m.channels]
        if n_ch < 1:
            raise _err(src, topic, f"{at}: n_channels is {n_ch}", "n_channels")
        if names and len(names) != n_ch:
            raise _err(src, topic, f"{at}: {len(names)} channel names for n_channels {n_ch}", "channels")
        if len(m.data) % n_ch:
            raise _err(src, topic, f"{at}: {len(m.data)} values are not whole samples of {n_ch} channels", "data")
        names = names or [f"ch{c}" for c in range(n_ch)]
        rate = float(m.sample_rate)
        if not (math.isfinite(rate) and rate > 0):
            raise _err(src, topic, f"{at}: sample_rate {rate} is not a positive rate", "sample_rate")
        if fs is None:
            fs, channels, unit = rate, names, str(m.unit)
            continue
        if names != channels:
            raise _err(src, topic, f"{at}: inconsistent channel lists: {names} after {channels}", "channels")
        if rate != fs:
            raise _err(src, topic, f"{at}: inconsistent sample_rate {rate} after {fs}", "sample_rate")
        if str(m.unit) != unit:
            raise _err(src, topic, f"{at}: inconsistent unit {str(m.unit)!r} after {unit!r}", "unit")
    return fs, channels, unit


def _concat_buffers(src: str, topic: Optional[str], msgs: List[Any], stamp_ns, offset: int, fs: float,
                    n_ch: int) -> Tuple[np.ndarray, np.ndarray, List[int]]:
    """Samples, their times and each buffer's message index (per sample run), sorted by stamp."""
    ns = np.array([stamp_ns(m) for m in msgs], dtype=np.int64)
    order = np.argsort(ns, kind="stable")
    parts, times = [], []
    prev_end, prev = -np.inf, -1
    for i in order:
        m = msgs[i]
        x = np.asarray(m.data, dtype=np.float64).reshape(-1, n_ch)
        t = (ns[i] - offset) / 1e9 + np.arange(len(x)) / fs
        if len(t):
            if t[0] <= prev_end:
                raise _err(src, topic, f"non-monotonic stamps: message {i} (stamp {_stamp(ns[i])}) starts at or "
                           f"before the last sample of message {prev} (stamp {_stamp(ns[prev])}, "
                           f"{len(msgs[prev].data) // n_ch} samples at {fs} Hz)", "header.stamp")
            prev_end, prev = t[-1], i
        parts.append(x)
        times.append(t)
    emg = np.concatenate(parts) if parts else np.zeros((0, n_ch))
    return emg, (np.concatenate(times) if times else np.zeros(0)), [int(i) for i in order]


def _read_emg(src: str, topic: Optional[str], msgs: List[Any], stamp_ns, offset: int, meta):
    if not msgs:
        if meta is None or meta.get("counts", {}).get("emg_samples") != 0:
            raise _err(src, topic, "holds no EMG buffers")
        try:  # a session without EMG samples: its layout is in the metadata
            fs, channels, unit = float(meta["fs"]), [str(c) for c in meta["channels"]], str(meta["emg_unit"])
        except (KeyError, TypeError, ValueError) as exc:
            raise _err(src, None, f"metadata without fs, channels or emg_unit ({exc})") from None
        return np.zeros((0, len(channels))), np.zeros(0), fs, channels, unit
    fs, channels, unit = _buffer_fields(src, topic, msgs, stamp_ns)
    if meta is not None:
        if list(meta.get("channels", channels)) != channels:
            raise _err(src, topic, f"channels {channels} differ from the metadata's {meta.get('channels')}",
                       "channels")
        if float(meta.get("fs", fs)) != fs:
            raise _err(src, topic, f"sample_rate {fs} differs from the metadata's {meta.get('fs')}", "sample_rate")
        unit = str(meta.get("emg_unit", unit))
    emg, t, _ = _concat_buffers(src, topic, msgs, stamp_ns, offset, fs, len(channels))
    return emg, t, fs, channels, unit


def _read_mvc(src: str, topic: Optional[str], msgs: List[Any], stamp_ns, offset: int, channels: List[str],
              fs: float, meta) -> Tuple[Optional[np.ndarray], List[MvcRecording]]:
    if not msgs:
        if topic is None:
            return None, []
        if meta is not None and meta.get("has_mvc") and meta.get("counts", {}).get("mvc_samples"):
            raise _err(src, topic, f"missing: the metadata says {meta['counts']['mvc_samples']} MVC samples")
        if meta is not None and meta.get("has_mvc"):
            return np.zeros((0, len(channels))), []
        return None, []
    _, mvc_channels, _ = _buffer_fields(src, topic, msgs, stamp_ns)
    if mvc_channels != channels:
        raise _err(src, topic, f"inconsistent channel lists: {mvc_channels} on the MVC topic, {channels} on the "
                   "EMG topic", "channels")
    rate = float(msgs[0].sample_rate)
    if rate != fs:
        raise _err(src, topic, f"sample_rate {rate} differs from the EMG topic's {fs}: a session's MVC "
                   "recordings share its rate", "sample_rate")
    mvc_emg, _, order = _concat_buffers(src, topic, msgs, stamp_ns, offset, rate, len(channels))
    if meta is not None:
        _check_count(src, topic, "MVC samples", len(mvc_emg), meta, "mvc_samples")
        return mvc_emg, []
    # no metadata: one recording per run of buffers with the same (non-empty) frame_id
    recs: List[MvcRecording] = []
    row = 0
    for i in order:
        n = len(msgs[i].data) // len(channels)
        muscle = str(msgs[i].header.frame_id)
        if muscle and recs and recs[-1].muscle == muscle and recs[-1].stop == row:
            recs[-1].stop = row + n
        elif muscle and n:
            recs.append(MvcRecording(muscle, row, row + n))
        row += n
    return mvc_emg, recs


def _trials_from_cues(src: str, topic: Optional[str], event_t: np.ndarray, event_kind: np.ndarray,
                      event_value: List[str], emg_t: np.ndarray, fs: float) -> List[Trial]:
    cues = np.flatnonzero(event_kind == "cue")
    end_of_emg = float(emg_t[-1]) + 1.0 / fs if len(emg_t) else 0.0
    trials: List[Trial] = []
    reps: Dict[str, int] = {}
    for k, i in enumerate(cues):
        value = event_value[i].strip()
        row: Dict[str, Any] = {}
        if value.startswith("{"):
            try:
                row = json.loads(value)
            except ValueError:
                row = {}
            if not isinstance(row, dict):
                row = {}
        elif value:
            row = {"object": value}
        obj = str(row.get("object", ""))
        t_start = float(event_t[i])
        t_end = row.get("t_end")
        if t_end is None:
            t_end = float(event_t[cues[k + 1]]) if k + 1 < len(cues) else end_of_emg
        try:
            trials.append(Trial(index=k, object=obj, label=int(row.get("label", 0)),
                                repetition=int(row.get("repetition", reps.get(obj, 0))), t_start=t_start,
                                t_end=float(t_end), start_cell=int(row.get("start_cell", -1)),
                                target_cell=int(row.get("target_cell", -1)), split=str(row.get("split", ""))))
        except (TypeError, ValueError) as exc:
            raise _err(src, topic, f"cue {k} at {t_start!r} s: its value does not describe a trial: {exc}",
                       "value") from None
        reps[obj] = reps.get(obj, 0) + 1
    return trials
