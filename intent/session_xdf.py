"""XDF (LabRecorder) files in and out of sessions: ``write_xdf`` and ``read_xdf``.

XDF 1.0 (https://github.com/sccn/xdf/wiki/Specifications) is the file LabRecorder writes from
Lab Streaming Layer streams: the magic ``XDF:``, then chunks, each ``[NumLengthBytes] [Length]
[Tag] [Content]`` (``NumLengthBytes`` 1, 4 or 8 says how many bytes the little-endian
``Length`` has; ``Length`` counts the 2-byte little-endian tag and the content).  Tags: 1
FileHeader (XML), 2 StreamHeader (uint32 StreamId + XML ``<info>``), 3 Samples (StreamId,
``NumSamples`` as a variable-length integer, then per sample ``TimeStampBytes`` (0 or 8), the
float64 stamp if 8, and the values: numbers little-endian, strings as a variable-length byte
count + bytes), 4 ClockOffset (StreamId, float64 CollectionTime on the stream's clock, float64
OffsetValue: add it to the stream's stamps to get the recorder's clock), 5 Boundary (a fixed
16-byte UUID readers resynchronise on), 6 StreamFooter (StreamId + XML with first_timestamp,
last_timestamp, sample_count and clock_offsets).  This module needs ``pyxdf`` (the ``[live]``
extra) only for reading, and imports it inside ``read_xdf``; ``import intent`` works without it.

Writing (``write_xdf``)
-----------------------
One file per session, written atomically, every sample with its explicit float64 time stamp
(never a deduced one), so the stamps come back bit for bit; streams on one clock (the
session's), each with ClockOffset chunks of value 0 at its first and last stamp, samples in
chunks of 1 s of session time interleaved in time order like LabRecorder's, a Boundary chunk
every 10 s and a footer per stream.  The streams:

==================== =========== ========================== ========================================
stream name          type        channels, format           contents
==================== =========== ========================== ========================================
graspfusion_emg      EMG         the session's channels     ``emg`` at ``emg_t``; nominal_srate =
                                 (label, unit, type EMG),   ``fs``; integer EMG as int8/16/32/64
                                 double64 or float32 as     (unsigned as the next wider signed
                                 ``emg``'s dtype            type, cast back on reading)
pupil_capture        Gaze        norm_pos_x, norm_pos_y,    ``gaze_xy`` (x, y) and
                                 confidence; double64       ``gaze_confidence`` at ``gaze_t``
graspfusion_markers  Markers     1, string                  one marker per event at ``event_t``
graspfusion_emg MVC  EMG         the EMG channels           ``mvc_emg`` (if any): the MVC
                                                            recordings back to back;
                                                            desc/mvc_recordings lists each one's
                                                            muscle, start, stop (rows)
graspfusion_frames   VideoFrames 1, string (base64)         the world-camera frames (if any), one
                                                            encoded image per sample at ``frame_t``
==================== =========== ========================== ========================================

The gaze stream is laid out like the one Pupil Capture's LSL relay publishes (name
``pupil_capture``, type ``Gaze``, double64, channels labelled ``norm_pos_x``, ``norm_pos_y``,
``confidence`` with the relay's ``type`` / ``unit`` / ``eye`` fields), with only the three channels a
session has: ``norm_pos`` is Pupil's normalised world-image point with origin bottom-left, which is
the session's ``gaze_xy`` convention, so a real Pupil recording's gaze needs no conversion.
Markers: ``kind`` alone for events of no trial, ``kind|trial=3`` otherwise, and cues carry the
trial's object, label and repetition too (``cue|trial=3|object=die|label=6|repetition=3``;
values are URL-quoted).  MVC recordings have no times in a session: the MVC stream's stamps
are placeholders at ``fs``, ending 10 s before the session's first EMG sample.  The session's
metadata -- ids, EMG fs / channels / unit / dtype, trials table, MVC bounds, ``info``, the
per-sample ground-truth phase (``emg_phase``, run-length coded) and every stream's id, name and
sample count -- is JSON in the file header: ``<info><version>1.0</version>
<graspfusion_session>{json}</graspfusion_session></info>`` (``format``
``"graspfusion-session-xdf"``, ``format_version`` 2), so an exported session reads back equal;
``session_checksum`` (the session file's checksum of the session as written) lets the reader refuse
a file whose streams were changed or damaged since (version 1 files, without it, are read as they are).

Reading (``read_xdf``)
----------------------
``pyxdf.load_xdf(synchronize_clocks=True, dejitter_timestamps=False)`` (``.xdfz`` /
``.xdf.gz`` files are decompressed in memory first): pyxdf applies each
stream's ClockOffset chunks (robust linear fit), so every stream's stamps end on the recorder's
clock, which becomes the session's clock (a stream without ClockOffset chunks is taken to be on
that clock already); stamps are never dejittered.  Before pyxdf, the file's chunk layout is
checked (magic, every chunk's length against the file size, tags, stream ids, headers, and that
each numeric Samples chunk's size fits its stream's channel count and format), because pyxdf
skips damaged chunks silently; anything pyxdf raises or logs as an error is re-raised as
``SessionError``.  Every error names the file and the stream or field.

Streams are found by, in this order: the mapping (below), the graspfusion metadata, and else
the defaults: EMG = the one stream of type ``EMG`` (case-insensitive) that is not an MVC stream
(name ending ``MVC`` or desc ``graspfusion_role`` ``mvc``); gaze = the stream of type ``Gaze``
(the one named ``pupil_capture`` if several; none: no gaze), its x / y / confidence channels
labelled ``norm_pos_x`` / ``norm_pos_y`` / ``confidence`` (Pupil) or ``x`` / ``y`` /
``confidence``; markers = every stream of type ``Markers`` or ``Marker``, merged in time order
(channel 0 of each sample; numeric markers as text); MVC = the stream named like the EMG stream
+ `` MVC``, or the one EMG stream with desc ``graspfusion_role`` ``mvc``; frames only from
graspfusion files.  Without metadata the EMG rate is the stream's nominal_srate (measured from
the stamps if it is 0), the unit the channels' common ``unit`` (else ``a.u.``), the channel names
their labels (``ch0``, ``ch1``... if unlabelled), and MVC recordings the stream's
desc/mvc_recordings if it has them, else one per stretch between gaps of more than 1 s
(``mvc0``, ``mvc1``...).

Markers become events: graspfusion markers (above) keep their kind and trial; a string the
mapping's ``marker_kinds`` names gets that kind; any other string becomes kind ``"marker"``
(trial -1).  The trials table is the metadata's when the file has graspfusion metadata; else
each ``cue`` event starts a trial (object / label / repetition from the cue's fields if it
has them, else object ``""``, label 0 and repetition = count of earlier cues of the same
object), which ends at its ``trial_end`` event, else at the next cue, else after the last EMG
sample; the other events of kinds other than ``marker`` are assigned to the trial they fall in.
A file without cues has no trials.  Without metadata, subject / session come from the mapping,
else the BIDS ``sub-`` / ``ses-`` parts of the file name (LabRecorder's default naming), else
``""`` / the file's stem; ``info["xdf"]`` records the file, the streams used, the clock offsets
applied and the text of the ``marker`` events.  Foreign gaze samples with NaN x/y are set to (0, 0)
with confidence 0 (the session convention for lost samples), NaN confidence to 0, and confidence is
clipped to 0..1; EMG stamps and gaze stamps must be strictly increasing (an error, not repaired).

Mapping (a dict, or a JSON file holding one; every key optional; the comments below are for the
reader, a file holds plain JSON)::

    {
      "emg": "Trigno",                  # EMG stream name
      "emg_channels": ["FDS", "EDC"],   # labels (or indices) of the EMG channels to keep, in order
      "emg_unit": "V",                  # overrides the unit of the stream's desc/channels
      "gaze": "pupil_capture",          # gaze stream name; null: no gaze
      "gaze_channels": {"x": "norm_pos_x", "y": "norm_pos_y", "confidence": "confidence"},
                                        # labels or indices; confidence null: all samples 1.0
      "markers": ["PsychoPy"],          # marker stream name(s); null: no markers
      "marker_kinds": {"TrialStart": "cue", "Grasp": "grasp"},   # marker string -> event kind
      "mvc": "Trigno MVC",              # MVC stream name (the EMG stream's channels, same order); null: none
      "subject": "p01", "session": "cw" # ids when the file has no graspfusion metadata
    }

A name that matches no stream of the file, an unknown key or a wrong type is a ``SessionError``
naming the mapping key.
"""

from __future__ import annotations

import base64
import contextlib
import io
import json
import logging
import re
import struct
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any, Dict, Iterator, List, Mapping, Optional, Sequence, Tuple, Union
from urllib.parse import quote, unquote

import numpy as np

from intent.fileio import atomic_path
from intent.npzfile import checksum
from intent.sessions import EVENT_KINDS, MvcRecording, Session, SessionError, Trial

PathLike = Union[str, Path]

XDF_FORMAT = "graspfusion-session-xdf"
#: 2: the metadata carries ``session_checksum`` (``intent.npzfile.checksum`` of the session's
#: arrays, what ``read_xdf`` gives back bit for bit); version 1 files are read unverified
XDF_FORMAT_VERSION = 2
EMG_STREAM = "graspfusion_emg"
GAZE_STREAM = "pupil_capture"
MARKER_STREAM = "graspfusion_markers"
FRAME_STREAM = "graspfusion_frames"
MVC_SUFFIX = " MVC"
#: default gaze channel labels (x, y, confidence), tried in order
GAZE_CHANNELS: Tuple[Tuple[str, str, str], ...] = (("norm_pos_x", "norm_pos_y", "confidence"), ("x", "y", "confidence"))
MAPPING_KEYS = ("emg", "emg_channels", "emg_unit", "gaze", "gaze_channels", "markers", "marker_kinds", "mvc",
                "subject", "session")
CHUNK_S = 1.0  # session time per Samples chunk
BOUNDARY_S = 10.0  # session time between Boundary chunks
MVC_LEAD_S = 10.0  # the MVC placeholder stamps end this long before the first EMG sample

TAG_FILE_HEADER, TAG_STREAM_HEADER, TAG_SAMPLES, TAG_CLOCK_OFFSET, TAG_BOUNDARY, TAG_STREAM_FOOTER = 1, 2, 3, 4, 5, 6
BOUNDARY_UUID = bytes([0x43, 0xA5, 0x46, 0xDC, 0xCB, 0xF5, 0x41, 0x0F, 0xB3, 0x0E, 0xD5, 0x46, 0x73, 0x83, 0xCB, 0xE4])
#: XDF channel formats and their little-endian numpy types (string: None)
FORMATS: Dict[str, Optional[str]] = {"double64": "<f8", "float32": "<f4", "int64": "<i8", "int32": "<i4",
                                     "int16": "<i2", "int8": "<i1", "string": None}
_FORMAT_OF = {"f8": "double64", "f4": "float32", "i8": "int64", "i4": "int32", "i2": "int16", "i1": "int8",
              "u1": "int16", "u2": "int32", "u4": "int64"}


# --- chunk encoding ---------------------------------------------------------------------------------

def _varlen(n: int) -> bytes:
    if n < 0x100:
        return b"\x01" + bytes([n])
    if n < 0x100000000:
        return b"\x04" + struct.pack("<I", n)
    return b"\x08" + struct.pack("<Q", n)


def _chunk(tag: int, content: bytes, stream_id: Optional[int] = None) -> bytes:
    body = struct.pack("<H", tag) + (b"" if stream_id is None else struct.pack("<I", stream_id)) + content
    return _varlen(len(body)) + body


def _xml(root: ET.Element) -> bytes:
    return b'<?xml version="1.0"?>' + ET.tostring(root, encoding="unicode").encode("utf-8")


def _sub(parent: ET.Element, tag: str, text: Any = None) -> ET.Element:
    el = ET.SubElement(parent, tag)
    if text is not None:
        el.text = text if isinstance(text, str) else repr(float(text)) if isinstance(text, float) else str(text)
    return el


class _Stream:
    """One stream to write: header fields, stamps and values (numeric array or list of strings)."""

    def __init__(self, sid: int, name: str, type_: str, fmt: str, srate: float, t: np.ndarray, values,
                 channels: Sequence[Dict[str, str]], desc_extra: Sequence[Tuple[str, Any]] = ()):
        self.sid, self.name, self.type, self.fmt, self.srate = sid, name, type_, fmt, float(srate)
        self.t = np.asarray(t, dtype=np.float64)
        self.values = values
        self.channels = list(channels)
        self.desc_extra = list(desc_extra)

    def header(self) -> bytes:
        info = ET.Element("info")
        _sub(info, "name", self.name)
        _sub(info, "type", self.type)
        _sub(info, "channel_count", len(self.channels))
        _sub(info, "channel_format", self.fmt)
        _sub(info, "source_id", f"graspfusion:{self.name}")
        _sub(info, "nominal_srate", self.srate)
        _sub(info, "version", "1.1")
        _sub(info, "created_at", float(self.t[0]) if len(self.t) else 0.0)
        _sub(info, "uid", f"graspfusion-{self.sid}")
        _sub(info, "session_id", "default")
        _sub(info, "hostname", "graspfusion")
        desc = _sub(info, "desc")
        chans = _sub(desc, "channels")
        for ch in self.channels:
            c = _sub(chans, "channel")
            for k, v in ch.items():
                _sub(c, k, v)
        for tag, fill in self.desc_extra:
            el = _sub(desc, tag, fill if isinstance(fill, str) else None)
            if callable(fill):
                fill(el)
        return _chunk(TAG_STREAM_HEADER, _xml(info), self.sid)

    def samples(self, a: int, b: int) -> bytes:
        n = b - a
        if self.fmt == "string":
            parts = [struct.pack("<I", self.sid), _varlen(n)]
            for t, v in zip(self.t[a:b], self.values[a:b]):
                raw = v.encode("utf-8")
                parts.append(b"\x08" + struct.pack("<d", t) + _varlen(len(raw)) + raw)
            return _chunk(TAG_SAMPLES, b"".join(parts))
        vals = self.values[a:b]
        rec = np.empty(n, dtype=np.dtype([("nb", "u1"), ("t", "<f8"), ("v", FORMATS[self.fmt], (vals.shape[1],))]))
        rec["nb"], rec["t"], rec["v"] = 8, self.t[a:b], vals
        return _chunk(TAG_SAMPLES, struct.pack("<I", self.sid) + _varlen(n) + rec.tobytes())

    def clock_times(self) -> List[float]:
        if not len(self.t):
            return []
        t0, t1 = float(self.t[0]), float(self.t[-1])
        return [t0, t1 if t1 > t0 else t0 + 1.0]

    def clock_offset(self, t: float) -> bytes:
        return _chunk(TAG_CLOCK_OFFSET, struct.pack("<dd", t, 0.0), self.sid)

    def footer(self) -> bytes:
        info = ET.Element("info")
        _sub(info, "first_timestamp", float(self.t[0]) if len(self.t) else 0.0)
        _sub(info, "last_timestamp", float(self.t[-1]) if len(self.t) else 0.0)
        _sub(info, "sample_count", len(self.t))
        offs = _sub(info, "clock_offsets")
        for t in self.clock_times():
            o = _sub(offs, "offset")
            _sub(o, "time", t)
            _sub(o, "value", 0.0)
        return _chunk(TAG_STREAM_FOOTER, _xml(info), self.sid)


def _marker_text(kind: str, trial: int, session: Session) -> str:
    if trial < 0:
        return kind
    text = f"{kind}|trial={trial}"
    if kind == "cue" and trial < len(session.trials):
        tr = session.trials[trial]
        text += f"|object={quote(tr.object, safe='')}|label={tr.label}|repetition={tr.repetition}"
    return text


def _phase_runs(phase: Optional[np.ndarray]) -> Optional[Dict[str, Any]]:
    if phase is None:
        return None
    starts = np.r_[0, np.flatnonzero(np.diff(phase)) + 1].astype(np.int64) if len(phase) else np.zeros(0, np.int64)
    return {"n": int(len(phase)), "start": starts.tolist(), "value": phase[starts].astype(int).tolist()}


def _streams_of(session: Session) -> List[_Stream]:
    emg = session.emg
    code = emg.dtype.str[1:]
    if code not in _FORMAT_OF:
        raise SessionError(f"{session.source}: field 'emg': dtype {emg.dtype} has no XDF channel format")
    fmt = _FORMAT_OF[code]
    emg_w = emg.astype(FORMATS[fmt], copy=False)
    chans = [{"label": c, "unit": session.emg_unit, "type": "EMG"} for c in session.channels]
    out = [_Stream(1, EMG_STREAM, "EMG", fmt, session.fs, session.emg_t, emg_w, chans)]
    gaze = np.column_stack([session.gaze_xy, session.gaze_confidence]).astype("<f8")
    gaze_chans = [{"label": "norm_pos_x", "eye": "both", "type": "ScreenX", "unit": "normalized",
                   "coordinate_system": "world"},
                  {"label": "norm_pos_y", "eye": "both", "type": "ScreenY", "unit": "normalized",
                   "coordinate_system": "world"},
                  {"label": "confidence", "eye": "both", "type": "Confidence", "unit": "normalized"}]
    out.append(_Stream(2, GAZE_STREAM, "Gaze", "double64", 0.0, session.gaze_t, gaze, gaze_chans))
    texts = [_marker_text(str(k), int(i), session) for k, i in zip(session.event_kind, session.event_trial)]
    out.append(_Stream(3, MARKER_STREAM, "Markers", "string", 0.0, session.event_t, texts,
                       [{"label": "event", "type": "Marker"}]))
    if session.mvc_emg is not None:
        n = len(session.mvc_emg)
        first = float(session.emg_t[0]) if len(session.emg_t) else 0.0
        t = first - MVC_LEAD_S - (n - np.arange(n)) / session.fs

        def recordings(el: ET.Element) -> None:
            for r in session.mvc:
                rec = _sub(el, "recording")
                _sub(rec, "muscle", r.muscle)
                _sub(rec, "start", r.start)
                _sub(rec, "stop", r.stop)

        out.append(_Stream(4, EMG_STREAM + MVC_SUFFIX, "EMG", fmt, session.fs, t,
                           session.mvc_emg.astype(FORMATS[fmt], copy=False), chans,
                           [("graspfusion_role", "mvc"), ("mvc_recordings", recordings)]))
    if session.frame_t is not None:
        frames = [base64.b64encode(session.frame(i)).decode("ascii") for i in range(session.n_frames)]
        out.append(_Stream(5, FRAME_STREAM, "VideoFrames", "string", 0.0, session.frame_t, frames,
                           [{"label": "image", "encoding": "base64"}], [("graspfusion_role", "frames")]))
    return out


def _file_header(session: Session, streams: Sequence[_Stream]) -> bytes:
    meta = {
        "format": XDF_FORMAT, "format_version": XDF_FORMAT_VERSION, "session": session.meta(),
        "session_checksum": checksum(session.arrays()),
        "emg_dtype": session.emg.dtype.str, "emg_phase": _phase_runs(session.emg_phase),
        "streams": {role: {"id": s.sid, "name": s.name, "samples": len(s.t)}
                    for role, s in zip(_roles(streams), streams)},
    }
    info = ET.Element("info")
    _sub(info, "version", "1.0")
    _sub(info, "graspfusion_session", json.dumps(meta, sort_keys=True))
    return _chunk(TAG_FILE_HEADER, _xml(info))


def _roles(streams: Sequence[_Stream]) -> List[str]:
    return [{1: "emg", 2: "gaze", 3: "markers", 4: "mvc", 5: "frames"}[s.sid] for s in streams]


def _chunk_plan(streams: Sequence[_Stream]) -> Iterator[Tuple[int, _Stream, int, int]]:
    """(window, stream, first row, end row) of every Samples chunk, in time order."""
    starts = [float(s.t[0]) for s in streams if len(s.t)]
    t0 = min(starts) if starts else 0.0
    plan = []
    for s in streams:
        if not len(s.t):
            continue
        w = np.floor((s.t - t0) / CHUNK_S).astype(np.int64)
        cuts = np.r_[0, np.flatnonzero(np.diff(w)) + 1, len(w)]
        for a, b in zip(cuts[:-1], cuts[1:]):
            plan.append((int(w[a]), s.sid, s, int(a), int(b)))
    plan.sort(key=lambda p: (p[0], p[1]))
    for w, _, s, a, b in plan:
        yield w, s, a, b


def write_xdf(session: Session, path: PathLike) -> Path:
    """Write ``session`` to ``path`` (``.xdf``) as an XDF 1.0 file, atomically (see the module doc)."""
    session.validate()
    path = Path(path)
    if path.suffix != ".xdf":
        raise SessionError(f"{path}: XDF files are .xdf files")
    streams = _streams_of(session)
    every = max(1, int(round(BOUNDARY_S / CHUNK_S)))
    with atomic_path(path, suffix=".xdf") as tmp, open(tmp, "wb") as f:
        f.write(b"XDF:")
        f.write(_file_header(session, streams))
        for s in streams:
            f.write(s.header())
        for s in streams:
            for t in s.clock_times()[:1]:
                f.write(s.clock_offset(t))
        last = None
        for w, s, a, b in _chunk_plan(streams):
            if last is not None and w // every != last // every:
                f.write(_chunk(TAG_BOUNDARY, BOUNDARY_UUID))
            last = w
            f.write(s.samples(a, b))
        f.write(_chunk(TAG_BOUNDARY, BOUNDARY_UUID))
        for s in streams:
            for t in s.clock_times()[1:]:
                f.write(s.clock_offset(t))
        for s in streams:
            f.write(s.footer())
    return path


# --- reading: the chunk layout ----------------------------------------------------------------------

class _Header:
    """A stream's header as the layout check reads it."""

    def __init__(self, sid: int, name: str, type_: str, nch: int, fmt: str, srate: float):
        self.sid, self.name, self.type, self.nch, self.fmt, self.srate = sid, name, type_, nch, fmt, srate
        self.samples = 0

    def __str__(self) -> str:
        return f"'{self.name}' ({self.type or 'no type'})"


def _fail_stream(src: str, stream: Any, field: Optional[str], message: str) -> SessionError:
    where = f"{src}: stream {stream}" + (f", field '{field}'" if field else "")
    return SessionError(f"{where}: {message}")


def _read_varlen_from(buf: bytes, pos: int, src: str, where: str) -> Tuple[int, int]:
    if pos >= len(buf):
        raise SessionError(f"{src}: {where}: truncated variable-length integer")
    nb = buf[pos]
    if nb not in (1, 4, 8):
        raise SessionError(f"{src}: {where}: invalid variable-length integer (NumLengthBytes {nb}): damaged file")
    if pos + 1 + nb > len(buf):
        raise SessionError(f"{src}: {where}: the file ends inside a variable-length integer: truncated file")
    return int.from_bytes(buf[pos + 1:pos + 1 + nb], "little"), pos + 1 + nb


def _scan_layout(f, size: int, src: str) -> Tuple[Dict[int, _Header], List[Tuple[int, int, int]]]:
    """Check the chunk layout of an XDF file; return its stream headers and (offset, tag, length)
    of every chunk.  Raises ``SessionError`` for anything pyxdf would skip or choke on."""
    if f.read(4) != b"XDF:":
        raise SessionError(f"{src}: not an XDF file (no 'XDF:' magic bytes at the start)")
    headers: Dict[int, _Header] = {}
    chunks: List[Tuple[int, int, int]] = []
    pos = 4
    while pos < size:
        start = pos
        head = f.read(9)
        length, body = _read_varlen_from(head, 0, src, f"chunk at byte {start}")
        pos = start + body
        if length < 2 or pos + length > size:
            raise SessionError(f"{src}: chunk at byte {start}: {length} bytes declared, "
                               f"{size - pos} left in the file: truncated file")
        end = pos + length
        f.seek(pos)
        tag = struct.unpack("<H", f.read(2))[0]
        if tag not in range(1, 7):
            raise SessionError(f"{src}: chunk at byte {start}: unknown tag {tag}: damaged file")
        if not chunks and tag != TAG_FILE_HEADER:
            raise SessionError(f"{src}: the first chunk (tag {tag}) is not the FileHeader")
        chunks.append((start, tag, length))
        if tag == TAG_FILE_HEADER:
            _parse_xml(f.read(length - 2), src, "FileHeader")
        elif tag in (TAG_STREAM_HEADER, TAG_SAMPLES, TAG_CLOCK_OFFSET, TAG_STREAM_FOOTER):
            if length < 6:
                raise SessionError(f"{src}: chunk at byte {start} (tag {tag}): too short for a StreamId")
            sid = struct.unpack("<I", f.read(4))[0]
            if tag == TAG_STREAM_HEADER:
                if sid in headers:
                    raise SessionError(f"{src}: stream id {sid} declared twice (StreamHeader at byte {start})")
                headers[sid] = _stream_header(sid, f.read(length - 6), src)
            elif sid not in headers:
                raise SessionError(f"{src}: chunk at byte {start} (tag {tag}) belongs to stream id {sid}, "
                                   "which no StreamHeader declared")
            elif tag == TAG_SAMPLES:
                numeric = FORMATS[headers[sid].fmt] is not None
                _check_samples(headers[sid], f.read(length - 6 if numeric else min(length - 6, 9)), start, src)
            elif tag == TAG_CLOCK_OFFSET and length != 22:
                raise _fail_stream(src, headers[sid], "ClockOffset", f"chunk at byte {start} holds {length - 6} "
                                   "bytes, not 16 (CollectionTime, OffsetValue)")
        f.seek(end)
        pos = end
    if not chunks:
        raise SessionError(f"{src}: an XDF file without any chunk (no FileHeader): truncated file")
    return headers, chunks


def _parse_xml(raw: bytes, src: str, what: str) -> ET.Element:
    try:
        return ET.fromstring(raw.decode("utf-8", "replace"))
    except ET.ParseError as exc:
        raise SessionError(f"{src}: {what}: malformed XML ({exc})") from None


def _stream_header(sid: int, raw: bytes, src: str) -> _Header:
    root = _parse_xml(raw, src, f"StreamHeader of stream id {sid}")
    name, type_ = root.findtext("name") or f"<stream {sid}>", root.findtext("type") or ""
    h = _Header(sid, name, type_, 0, "", 0.0)
    try:
        h.nch = int(root.findtext("channel_count"))
        if h.nch < 1:
            raise ValueError
    except (TypeError, ValueError):
        raise _fail_stream(src, h, "channel_count", f"must be a positive integer, got "
                           f"{root.findtext('channel_count')!r}") from None
    h.fmt = root.findtext("channel_format") or ""
    if h.fmt not in FORMATS:
        raise _fail_stream(src, h, "channel_format", f"{h.fmt!r} is not one of {', '.join(FORMATS)}")
    try:
        h.srate = float(root.findtext("nominal_srate"))
        if not (np.isfinite(h.srate) and h.srate >= 0):
            raise ValueError
    except (TypeError, ValueError):
        raise _fail_stream(src, h, "nominal_srate", f"must be a rate >= 0, got "
                           f"{root.findtext('nominal_srate')!r}") from None
    return h


def _check_samples(h: _Header, body: bytes, start: int, src: str) -> None:
    """Check a Samples chunk's NumSamples and, for numeric streams, that its bytes are exactly
    that many samples of the stream's channels: each a TimeStampBytes of 0 or 8, the stamp, the
    values (``body``: the whole content after the StreamId; for strings only its start)."""
    n, pos = _read_varlen_from(body, 0, src, f"Samples chunk at byte {start} of stream {h}")
    h.samples += n
    if FORMATS[h.fmt] is None:
        return
    per = 1 + h.nch * np.dtype(FORMATS[h.fmt]).itemsize
    extra = len(body) - pos - n * per  # 8 per explicit time stamp
    bad = extra < 0 or extra % 8 or extra > 8 * n
    if not bad and n:
        k = extra // 8
        raw = np.frombuffer(body, dtype=np.uint8, offset=pos)
        if k in (0, n):  # every stamp explicit (LabRecorder, write_xdf) or every one deduced
            bad = bool(np.any(raw.reshape(n, per + 8 * (k == n))[:, 0] != (8 if k == n else 0)))
        else:  # a mix: walk the samples
            i = pos
            for _ in range(n):
                if i >= len(body) or body[i] not in (0, 8):
                    bad = True
                    break
                i += per + body[i]
            bad = bad or i != len(body)
    if bad:
        raise _fail_stream(src, h, "channel_count", f"Samples chunk at byte {start}: {len(body) - pos} bytes are not "
                           f"{n} samples of {h.nch} {h.fmt} channels (wrong channel count or damaged chunk)")


# --- reading: streams into a session ----------------------------------------------------------------

def _load_mapping(mapping: Union[None, PathLike, Mapping[str, Any]]) -> Tuple[Dict[str, Any], str]:
    if mapping is None:
        return {}, "mapping"
    src = "mapping"
    if isinstance(mapping, (str, Path)):
        src = str(mapping)
        try:
            mapping = json.loads(Path(mapping).read_text(encoding="utf-8"))
        except OSError as exc:
            raise SessionError(f"{src}: cannot read the mapping file ({exc.strerror or exc})") from None
        except ValueError as exc:
            raise SessionError(f"{src}: not a JSON mapping file ({exc})") from None
    if not isinstance(mapping, Mapping):
        raise SessionError(f"{src}: a mapping must be a JSON object, got {type(mapping).__name__}")
    m = dict(mapping)
    for key in m:
        if key not in MAPPING_KEYS:
            raise SessionError(f"{src}: field '{key}': unknown mapping key; known: {', '.join(MAPPING_KEYS)}")

    def check(key: str, ok: bool, what: str) -> None:
        if key in m and not ok:
            raise SessionError(f"{src}: field '{key}': must be {what}, got {m[key]!r}")

    for key in ("emg", "emg_unit", "subject", "session"):
        check(key, isinstance(m.get(key), str), "a string")
    for key in ("gaze", "mvc"):
        check(key, m.get(key) is None or isinstance(m.get(key), str), "a stream name or null")
    mk = m.get("markers")
    names_ok = mk is None or isinstance(mk, str) or (isinstance(mk, list) and all(isinstance(x, str) for x in mk))
    check("markers", names_ok, "a stream name, a list of names or null")
    ec = m.get("emg_channels")
    check("emg_channels", isinstance(ec, list) and ec and all(isinstance(x, (str, int)) for x in ec),
          "a non-empty list of channel labels or indices")
    gc = m.get("gaze_channels")
    check("gaze_channels", isinstance(gc, Mapping) and set(gc) <= {"x", "y", "confidence"} and {"x", "y"} <= set(gc)
          and all(v is None or isinstance(v, (str, int)) for v in gc.values()),
          "an object with keys x, y (and confidence), each a channel label or index")
    kinds = m.get("marker_kinds")
    check("marker_kinds", isinstance(kinds, Mapping) and all(v in EVENT_KINDS for v in kinds.values()),
          f"an object of marker string -> event kind ({', '.join(EVENT_KINDS)})")
    return m, src


@contextlib.contextmanager
def _pyxdf_errors() -> Iterator[List[str]]:
    """Collect what pyxdf logs as errors (it skips damaged chunks and goes on) and keep its
    warnings and debug output off the console while it runs."""
    log = logging.getLogger("pyxdf.pyxdf")
    errors: List[str] = []

    class Collect(logging.Handler):
        def emit(self, record: logging.LogRecord) -> None:
            errors.append(record.getMessage())

    handler = Collect(level=logging.ERROR)
    saved = log.level, log.propagate
    log.addHandler(handler)
    log.setLevel(logging.ERROR)
    log.propagate = False
    try:
        yield errors
    finally:
        log.removeHandler(handler)
        log.setLevel(saved[0])
        log.propagate = saved[1]


def _text(d: Any, key: str, default: Optional[str] = None) -> Optional[str]:
    """A leaf of pyxdf's XML dicts (``{tag: [value, ...]}``)."""
    if not isinstance(d, dict) or not d.get(key):
        return default
    v = d[key][0]
    return v if isinstance(v, str) else default


def _desc(stream: Dict[str, Any]) -> Dict[str, Any]:
    d = stream["info"].get("desc") or [None]
    return d[0] if isinstance(d[0], dict) else {}


def _channel_info(stream: Dict[str, Any]) -> List[Dict[str, Any]]:
    chans = _desc(stream).get("channels") or [None]
    if not isinstance(chans[0], dict):
        return []
    return [c if isinstance(c, dict) else {} for c in chans[0].get("channel", [])]


class _XStream:
    """A loaded stream with its name, type, channel labels and data."""

    def __init__(self, s: Dict[str, Any], src: str):
        info = s["info"]
        self.raw = s
        self.id = int(info["stream_id"])
        self.name = _text(info, "name", f"<stream {self.id}>")
        self.type = _text(info, "type", "") or ""
        self.nch = int(_text(info, "channel_count"))
        self.fmt = _text(info, "channel_format")
        self.srate = float(_text(info, "nominal_srate"))
        self.t = np.asarray(s["time_stamps"], dtype=np.float64).reshape(-1)
        self.values = s["time_series"]
        self.role = _text(_desc(s), "graspfusion_role", "") or ""
        ch = _channel_info(s)
        if ch and len(ch) != self.nch:
            raise _fail_stream(src, self, "channel_count", f"{self.nch}, but desc/channels lists {len(ch)} channels")
        self.labels = [_text(c, "label", "") or "" for c in ch] if ch else []
        self.units = [_text(c, "unit", "") or "" for c in ch] if ch else []
        self.clock_offsets = len(s.get("clock_times", []))

    def __str__(self) -> str:
        return f"'{self.name}' ({self.type or 'no type'})"

    def column(self, key: Union[str, int], src: str, field: str) -> int:
        if isinstance(key, int):
            if not 0 <= key < self.nch:
                raise _fail_stream(src, self, field, f"channel index {key} outside 0..{self.nch - 1}")
            return key
        if key not in self.labels:
            raise _fail_stream(src, self, field, f"no channel labelled {key!r}; channels: "
                               f"{self.labels or 'unlabelled'}")
        return self.labels.index(key)

    def numeric(self, src: str) -> np.ndarray:
        if self.fmt == "string":
            raise _fail_stream(src, self, "channel_format", "is 'string'; a numeric stream is needed here")
        v = np.asarray(self.values)
        return v.reshape(len(self.t), self.nch) if v.size == 0 else v

    def strictly_increasing(self, src: str) -> None:
        d = np.diff(self.t)
        bad = np.flatnonzero(~(d > 0))
        if not np.isfinite(self.t).all():
            raise _fail_stream(src, self, "time_stamps", "holds NaN/inf time stamps")
        if len(bad):
            i = int(bad[0])
            raise _fail_stream(src, self, "time_stamps", f"must be strictly increasing; sample {i + 1} "
                               f"({self.t[i + 1]!r}) follows {self.t[i]!r}")


def _streams_list(streams: Sequence[_XStream]) -> str:
    return ", ".join(str(s) for s in streams) or "none"


def _by_name(streams: Sequence[_XStream], name: str, src: str, key: str) -> _XStream:
    hits = [s for s in streams if s.name == name]
    if not hits:
        raise SessionError(f"{src}: mapping '{key}': no stream named {name!r}; streams in the file: "
                           f"{_streams_list(streams)}")
    if len(hits) > 1:
        raise SessionError(f"{src}: mapping '{key}': {len(hits)} streams are named {name!r}")
    return hits[0]


def _by_id(streams: Sequence[_XStream], meta: Dict[str, Any], role: str, src: str) -> Optional[_XStream]:
    entry = (meta.get("streams") or {}).get(role)
    if not entry:
        return None
    hits = [s for s in streams if s.id == entry.get("id") and s.name == entry.get("name")]
    if not hits:
        raise SessionError(f"{src}: field 'graspfusion_session': its {role} stream {entry.get('name')!r} "
                           f"(id {entry.get('id')}) is not in the file")
    s = hits[0]
    if "samples" in entry and len(s.t) != entry["samples"]:
        raise _fail_stream(src, s, "sample_count", f"{len(s.t)} samples, the file header's metadata says "
                           f"{entry['samples']}: truncated or edited file")
    return s


def _is_mvc(s: _XStream) -> bool:
    return s.role == "mvc" or s.name.endswith("MVC")


def _pick(streams: Sequence[_XStream], m: Dict[str, Any], meta: Dict[str, Any], src: str) -> Dict[str, Any]:
    """The streams of each role: emg (one), gaze (one or None), markers (list), mvc, frames."""
    roles: Dict[str, Any] = {}
    if "emg" in m:
        roles["emg"] = _by_name(streams, m["emg"], src, "emg")
    elif meta:
        roles["emg"] = _by_id(streams, meta, "emg", src)
    else:
        cands = [s for s in streams if s.type.lower() == "emg" and not _is_mvc(s)]
        if len(cands) > 1:
            raise SessionError(f"{src}: {len(cands)} EMG streams ({_streams_list(cands)}): name one with mapping 'emg'")
        roles["emg"] = cands[0] if cands else None
    if roles["emg"] is None:
        raise SessionError(f"{src}: no EMG stream (type 'EMG'); streams in the file: {_streams_list(streams)}; "
                           "name one with mapping 'emg'")
    if "gaze" in m:
        roles["gaze"] = None if m["gaze"] is None else _by_name(streams, m["gaze"], src, "gaze")
    elif meta:
        roles["gaze"] = _by_id(streams, meta, "gaze", src)
    else:
        cands = [s for s in streams if s.type.lower() == "gaze"]
        if len(cands) > 1:
            named = [s for s in cands if s.name == GAZE_STREAM]
            if len(named) != 1:
                raise SessionError(f"{src}: {len(cands)} gaze streams ({_streams_list(cands)}): name one with "
                                   "mapping 'gaze'")
            cands = named
        roles["gaze"] = cands[0] if cands else None
    if "markers" in m:
        names = [] if m["markers"] is None else [m["markers"]] if isinstance(m["markers"], str) else m["markers"]
        roles["markers"] = [_by_name(streams, n, src, "markers") for n in names]
    elif meta:
        roles["markers"] = [s for s in [_by_id(streams, meta, "markers", src)] if s is not None]
    else:
        roles["markers"] = [s for s in streams if s.type.lower() in ("markers", "marker")]
    if "mvc" in m:
        roles["mvc"] = None if m["mvc"] is None else _by_name(streams, m["mvc"], src, "mvc")
    elif meta:
        roles["mvc"] = _by_id(streams, meta, "mvc", src)
    else:
        cands = [s for s in streams if s is not roles["emg"] and (s.name == roles["emg"].name + MVC_SUFFIX
                                                                  or (s.role == "mvc" and s.type.lower() == "emg"))]
        roles["mvc"] = cands[0] if len(cands) == 1 else None
    roles["frames"] = _by_id(streams, meta, "frames", src) if meta else None
    return roles


def _unique(labels: Sequence[str]) -> List[str]:
    out: List[str] = []
    for i, lab in enumerate(labels):
        name = lab or f"ch{i}"
        while name in out:
            name += f"_{i}"
        out.append(name)
    return out


def _emg(s: _XStream, m: Dict[str, Any], meta: Dict[str, Any], src: str):
    s.strictly_increasing(src)
    x = s.numeric(src)
    labels = _unique(s.labels or [f"ch{i}" for i in range(s.nch)])
    cols = list(range(s.nch))
    if "emg_channels" in m:
        cols = [s.column(c, src, "channel label") for c in m["emg_channels"]]
        if len(set(cols)) != len(cols):
            raise SessionError(f"{src}: mapping 'emg_channels': names a channel twice")
        x, labels = x[:, cols], [labels[c] for c in cols]
    sm = meta.get("session", {})
    if meta:
        want = list(sm.get("channels", []))
        if labels != want:
            raise _fail_stream(src, s, "channel_count", f"{len(labels)} channels {labels}; the file header's "
                               f"metadata has {len(want)}: {want}")
        fs = sm.get("fs")
    elif s.srate > 0:
        fs = s.srate
    elif len(s.t) > 1:
        fs = (len(s.t) - 1) / (s.t[-1] - s.t[0])
    else:
        raise _fail_stream(src, s, "nominal_srate", "0 (irregular) and too few samples to measure a rate")
    if meta and "emg_dtype" in meta:
        x = x.astype(np.dtype(meta["emg_dtype"]), copy=False)
    units = {u for u in (s.units[c] for c in cols) if u} if s.units else set()
    unit = (sm.get("emg_unit") or "a.u.") if meta else m.get("emg_unit") or (units.pop() if len(units) == 1 else "a.u.")
    return x, labels, cols, fs, unit


def _gaze(s: Optional[_XStream], m: Dict[str, Any], src: str, repairs: Dict[str, int]):
    if s is None:
        return np.zeros((0, 2)), np.zeros(0), np.zeros(0)
    s.strictly_increasing(src)
    x = s.numeric(src).astype(np.float64, copy=False)
    if "gaze_channels" in m:
        keys = m["gaze_channels"]
        cols = [s.column(keys["x"], src, "gaze x"), s.column(keys["y"], src, "gaze y")]
        conf = None if keys.get("confidence") is None else s.column(keys["confidence"], src, "gaze confidence")
    else:
        for names in GAZE_CHANNELS:
            if all(n in s.labels for n in names):
                cols, conf = [s.labels.index(names[0]), s.labels.index(names[1])], s.labels.index(names[2])
                break
        else:
            raise _fail_stream(src, s, "channel_count", f"{s.nch} channels {s.labels or '(unlabelled)'}: no "
                               f"{' / '.join(GAZE_CHANNELS[0])} nor {' / '.join(GAZE_CHANNELS[1])} channels; "
                               "name them with mapping 'gaze_channels'")
    xy = x[:, cols].copy()
    c = np.ones(len(x)) if conf is None else x[:, conf].copy()
    lost = ~np.isfinite(xy).all(axis=1)
    xy[lost] = 0.0
    c[lost | ~np.isfinite(c)] = 0.0
    clipped = (c < 0) | (c > 1)
    c = np.clip(c, 0.0, 1.0)
    if lost.any() or clipped.any():
        repairs.update(gaze_lost=int(lost.sum()), gaze_confidence_clipped=int(clipped.sum()))
    return xy, c, s.t.copy()


def _parse_marker(text: str, kinds: Mapping[str, str]) -> Tuple[str, int, Dict[str, str]]:
    if text in kinds:
        return kinds[text], -1, {}
    parts = text.split("|")
    if parts[0] in EVENT_KINDS and all("=" in p for p in parts[1:]):
        fields = dict(p.split("=", 1) for p in parts[1:])
        try:
            trial = int(fields.pop("trial", -1))
        except ValueError:
            return "marker", -1, {}
        return parts[0], trial, {k: unquote(v) for k, v in fields.items()}
    return "marker", -1, {}


def _markers(streams: Sequence[_XStream], src: str) -> Tuple[np.ndarray, List[str]]:
    ts, texts = [], []
    for s in streams:
        if not np.isfinite(s.t).all():
            raise _fail_stream(src, s, "time_stamps", "holds NaN/inf time stamps")
        ts.append(s.t)
        if s.fmt == "string":
            texts.extend(str(v[0]) if len(v) else "" for v in s.values)
        else:
            texts.extend(repr(v) for v in np.asarray(s.values).reshape(len(s.t), -1)[:, 0].tolist())
    t = np.concatenate(ts) if ts else np.zeros(0)
    order = np.argsort(t, kind="stable")
    return t[order], [texts[i] for i in order]


def _trials_from_cues(ev_t: np.ndarray, parsed: List[Tuple[str, int, Dict[str, str]]], end: float,
                      src: str, marker_names: str) -> Tuple[List[Trial], np.ndarray]:
    """Trials from cue events (module doc) and every event's trial index in them."""
    cues = [i for i, p in enumerate(parsed) if p[0] == "cue"]
    by_marker = {parsed[i][1]: k for k, i in enumerate(cues) if parsed[i][1] >= 0}
    trials: List[Trial] = []
    seen: Dict[str, int] = {}
    for k, i in enumerate(cues):
        f = parsed[i][2]
        t0 = float(ev_t[i])
        ends = [float(ev_t[j]) for j, p in enumerate(parsed) if p[0] == "trial_end" and ev_t[j] > t0
                and (p[1] == parsed[i][1] >= 0 or (p[1] < 0 and (k + 1 == len(cues) or ev_t[j] <= ev_t[cues[k + 1]])))]
        t1 = ends[0] if ends else float(ev_t[cues[k + 1]]) if k + 1 < len(cues) else max(end, t0 + 1e-3)
        if not t1 > t0:
            raise SessionError(f"{src}: markers {marker_names}: cue {k} at {t0!r} s has no time after it "
                               "(two cues at the same time?)")
        obj = f.get("object", "")
        try:
            label, rep = int(f.get("label", 0)), int(f.get("repetition", seen.get(obj, 0)))
        except ValueError:
            label, rep = 0, seen.get(obj, 0)
        seen[obj] = seen.get(obj, 0) + 1
        trials.append(Trial(k, obj, label, rep, t0, t1))
    idx = np.full(len(parsed), -1, dtype=np.int64)
    starts = np.array([t.t_start for t in trials])
    for j, (kind, trial, _) in enumerate(parsed):
        if trial in by_marker:
            idx[j] = by_marker[trial]
        elif kind == "trial_end" and trials:  # belongs to the trial it ends
            k = int(np.searchsorted(starts, ev_t[j], side="left")) - 1
            idx[j] = k if k >= 0 and ev_t[j] <= trials[k].t_end else -1
        elif kind != "marker" and trials:
            k = int(np.searchsorted(starts, ev_t[j], side="right")) - 1
            idx[j] = k if k >= 0 and ev_t[j] < trials[k].t_end else -1
    return trials, idx


def _mvc_recordings(s: _XStream, n: int, fs: float) -> List[MvcRecording]:
    recs = _desc(s.raw).get("mvc_recordings") or [None]
    if isinstance(recs[0], dict) and recs[0].get("recording"):
        out = []
        for r in recs[0]["recording"]:
            out.append(MvcRecording(_text(r, "muscle", ""), int(_text(r, "start", "0")), int(_text(r, "stop", "0"))))
        return out
    if n == 0:
        return []
    cuts = np.r_[0, np.flatnonzero(np.diff(s.t) > max(1.0, 2.0 / fs)) + 1, n]
    return [MvcRecording(f"mvc{i}", int(a), int(b)) for i, (a, b) in enumerate(zip(cuts[:-1], cuts[1:]))]


def _bids(stem: str) -> Tuple[str, str]:
    sub = re.search(r"(?:^|_)sub-([A-Za-z0-9]+)", stem)
    ses = re.search(r"(?:^|_)ses-([A-Za-z0-9]+)", stem)
    return (sub.group(1) if sub else ""), (ses.group(1) if ses else stem)


def read_xdf(path: PathLike, mapping: Union[None, PathLike, Mapping[str, Any]] = None) -> Session:
    """Load an XDF file (``.xdf``, or gzip-compressed ``.xdfz`` / ``.xdf.gz``) as a ``Session``;
    ``mapping`` (a dict or a JSON file) names streams and channels (module doc)."""
    path = Path(path)
    src = str(path)
    m, _ = _load_mapping(mapping)
    if not path.is_file():
        raise SessionError(f"{src}: no such file")
    try:
        import pyxdf
    except ImportError:
        raise SessionError(f"{src}: reading XDF files needs pyxdf (pip install 'graspfusion[live]')") from None
    compressed = path.suffix == ".xdfz" or path.name.endswith(".xdf.gz")
    with contextlib.ExitStack() as stack:
        if compressed:
            import gzip

            try:
                data = gzip.decompress(path.read_bytes())
            except (OSError, EOFError, ValueError) as exc:
                raise SessionError(f"{src}: not a readable gzip-compressed XDF file ({exc})") from None
            f = io.BytesIO(data)
            size = len(data)
        else:
            f = stack.enter_context(open(path, "rb"))
            size = path.stat().st_size
        _scan_layout(f, size, src)
        f.seek(0)
        try:
            with _pyxdf_errors() as errors:
                raw_streams, header = pyxdf.load_xdf(f, synchronize_clocks=True, dejitter_timestamps=False)
        except Exception as exc:  # pyxdf raises anything from struct.error to KeyError on bad files
            raise SessionError(f"{src}: pyxdf cannot read the file ({type(exc).__name__}: {exc})") from None
    if errors:
        raise SessionError(f"{src}: damaged XDF file: pyxdf: {errors[0]}")
    meta = _metadata(header, src)
    streams = [_XStream(s, src) for s in raw_streams]
    roles = _pick(streams, m, meta, src)
    emg_s = roles["emg"]
    emg, channels, cols, fs, unit = _emg(emg_s, m, meta, src)
    repairs: Dict[str, int] = {}
    gaze_xy, gaze_c, gaze_t = _gaze(roles["gaze"], m, src, repairs)
    ev_t, texts = _markers(roles["markers"], src)
    parsed = [_parse_marker(t, m.get("marker_kinds", {})) for t in texts]
    sm = meta.get("session", {})
    marker_names = _streams_list(roles["markers"])
    if meta:
        try:
            trials = [Trial(**t) for t in sm.get("trials", [])]
        except (TypeError, ValueError) as exc:
            raise SessionError(f"{src}: field 'graspfusion_session': malformed trial entry: {exc}") from None
        ev_trial = np.array([p[1] for p in parsed], dtype=np.int64)
    else:
        end = float(emg_s.t[-1]) + 1.0 / fs if len(emg_s.t) else 0.0
        trials, ev_trial = _trials_from_cues(ev_t, parsed, end, src, marker_names)
    mvc_emg, mvc = None, []
    if roles["mvc"] is not None:
        ms = roles["mvc"]
        x = ms.numeric(src)
        if ms.nch != emg_s.nch:
            raise _fail_stream(src, ms, "channel_count", f"{ms.nch} channels, the EMG stream {emg_s} has {emg_s.nch}")
        mvc_emg = x[:, cols]
        if meta and "emg_dtype" in meta:
            mvc_emg = mvc_emg.astype(np.dtype(meta["emg_dtype"]), copy=False)
        try:
            mvc = [MvcRecording(**r) for r in sm.get("mvc", [])] if meta else _mvc_recordings(ms, len(x), fs)
        except (TypeError, ValueError) as exc:
            raise SessionError(f"{src}: malformed MVC recording bounds (graspfusion_session metadata or the MVC "
                               f"stream's desc/mvc_recordings): {exc}") from None
    frame_t = frame_data = frame_offsets = None
    if roles["frames"] is not None:
        fr = roles["frames"]
        try:
            blobs = [base64.b64decode(v[0], validate=True) for v in fr.values]
        except (ValueError, IndexError) as exc:
            raise _fail_stream(src, fr, "samples", f"not base64-encoded frames ({exc})") from None
        frame_t = fr.t.copy()
        frame_offsets = np.r_[0, np.cumsum([len(b) for b in blobs])].astype(np.int64)
        frame_data = np.frombuffer(b"".join(blobs), dtype=np.uint8).copy()
    phase = _phase(meta.get("emg_phase"), len(emg), src) if meta else None
    if meta:
        subject, session_id, info = str(sm.get("subject", "")), str(sm.get("session", "")), sm.get("info", {})
    else:
        subject, session_id = _bids(path.name.split(".")[0])
        subject, session_id = m.get("subject", subject), m.get("session", session_id)
        info = {"source": "xdf", "xdf": {
            "file": path.name,
            "streams": {"emg": emg_s.name, "gaze": roles["gaze"].name if roles["gaze"] else None,
                        "markers": [s.name for s in roles["markers"]],
                        "mvc": roles["mvc"].name if roles["mvc"] else None},
            "clock_offsets": {s.name: s.clock_offsets for s in streams},
            "marker_text": [t for t, p in zip(texts, parsed) if p[0] == "marker"],
            **repairs,
        }}
    try:
        out = Session(
            subject=subject, session=session_id, emg=emg, emg_t=emg_s.t.copy(), fs=fs, channels=tuple(channels),
            gaze_xy=gaze_xy, gaze_confidence=gaze_c, gaze_t=gaze_t, event_t=ev_t,
            event_kind=np.array([p[0] for p in parsed], dtype=np.str_), event_trial=ev_trial, trials=trials,
            mvc_emg=mvc_emg, mvc=mvc, emg_phase=phase, frame_t=frame_t, frame_data=frame_data,
            frame_offsets=frame_offsets, info=info, emg_unit=str(unit), source=src,
        )
    except TypeError as exc:
        raise SessionError(f"{src}: field 'graspfusion_session': malformed trial or MVC entry: {exc}") from None
    if (meta.get("format_version", 1) >= 2 or "session_checksum" in meta) and meta.get("session_checksum") != checksum(out.arrays()):
        raise SessionError(f"{src}: field 'graspfusion_session': session_checksum missing or does not match the "
                           "streams: the file was changed or damaged")
    return out


def _metadata(header: Any, src: str) -> Dict[str, Any]:
    info = header.get("info") if isinstance(header, dict) else None
    text = _text(info, "graspfusion_session") if isinstance(info, dict) else None
    if text is None:
        return {}
    try:
        meta = json.loads(text)
        if not isinstance(meta, dict) or meta.get("format") != XDF_FORMAT:
            raise ValueError(f"format is not {XDF_FORMAT!r}")
        version = meta.get("format_version", 1)
        if isinstance(version, bool) or not isinstance(version, int) or not 1 <= version <= XDF_FORMAT_VERSION:
            raise ValueError(f"format_version {version!r}; this code reads 1..{XDF_FORMAT_VERSION}")
        if not isinstance(meta.get("session"), dict) or not isinstance(meta.get("streams"), dict):
            raise ValueError("no session or streams entry")
    except (ValueError, TypeError) as exc:
        raise SessionError(f"{src}: field 'graspfusion_session': not graspfusion's session metadata ({exc})") from None
    return meta


def _phase(runs: Optional[Dict[str, Any]], n: int, src: str) -> Optional[np.ndarray]:
    if runs is None:
        return None
    try:
        starts = np.asarray(runs["start"], dtype=np.int64)
        values = np.asarray(runs["value"], dtype=np.int16)
        if int(runs["n"]) != n or len(starts) != len(values) or (n and (len(starts) == 0 or starts[0] != 0)) \
                or np.any(np.diff(starts) <= 0) or (len(starts) and starts[-1] >= n):
            raise ValueError(f"runs do not cover the {n} EMG samples")
    except (KeyError, TypeError, ValueError) as exc:
        raise SessionError(f"{src}: field 'graspfusion_session': emg_phase: {exc}") from None
    return np.repeat(values, np.diff(np.r_[starts, n]))
