"""Live streams over Lab Streaming Layer (``pylsl``, extra ``[live]``): a recorded session
published as an amplifier and Pupil Capture's LSL relay would publish it, and the decoders run
on live streams, publishing their decisions.

Streams a session is published as (``publish_session``; ``scripts/stream_session.py``):

==================== ============ ==================================== =====================
name                 type         channels                             rate, format
==================== ============ ==================================== =====================
``<prefix>_emg``     EMG          the session's EMG channels (unit in  the session's fs,
                                  ``desc/channels/channel/unit``)      double64
``<prefix>_gaze``    Gaze         ``norm_pos_x``, ``norm_pos_y``,      120 Hz, double64
                                  ``confidence`` (Pupil's names)
``<prefix>_frames``  VideoFrames  ``image``: one base64-encoded PNG    irregular, string
                                  or JPEG per sample (the session's
                                  frames, if it has any)
``<prefix>_markers`` Markers      one string per event: ``kind|trial=i`` irregular, string
==================== ============ ==================================== =====================

(the frames stream has the layout of the XDF files' ``graspfusion_frames``, ``intent.session_xdf``).
Samples go out in chunks of ``chunk_s`` (32 ms) at the session's real pace (``speed`` > 1 plays
faster; gaps between trials are kept, or shortened to ``max_gap_s``), each sample stamped with
its own time: ``lsl start + (session time - first session time)`` (stretched by the same gap
rule), so a receiver's stamps keep the recording's spacing.  Frames go out one by one at their
own times, as a camera delivers them; within a chunk, gaze goes out before the EMG.

The decoder side (``LiveDecoder`` on pulled chunks; ``run_live_decoder``;
``scripts/live_decode.py``) runs the streaming EMG decoder (the offline pipeline's numbers,
chunk by chunk), the detector on the frames with the paper's gaze selection (when a frames
stream and a detector are there), a fusion rule and the prosthesis controller, and publishes one
sample per 32 ms decision on ``graspfusion_decisions`` (type ``Decisions``, double64, 48
channels, ``DECISION_CHANNELS``): 14 gesture probabilities, 4 motion-phase probabilities, 13
vision label probabilities and the vision-missing flag, 13 fused label probabilities, then the
controller state (0 rest, 1 reach, 2 grasp, 3 return), the preshape label, and the command issued
by this decision (0 none, 1 preshape, 2 close, 3 open, 4 relax), stamped with the time stamp of
the window's last EMG sample.

Vision timing is defined on the streams' stamps, so a live run and an offline pass over the same
session (``decode_session``) give the same decisions: a frame stamped ``f`` is evidence for the
decisions stamped ``t >= f + vision_latency_s`` (the detector's budget, 30 ms as in the closed
loop), its gaze point the latest gaze sample stamped ``<= f``, and evidence older than
``vision_max_age_s`` counts as missing (a camera that stopped sending is no evidence).  The
detector runs in a thread beside the EMG decoding (torch releases the GIL); a decision whose
frame is still being detected waits for it, and that wait is in its latency.  Without frames
(or without a detector) the fusion rule sees vision missing (``missing_aware`` and ``paper``
then follow the EMG alone).  Latency is measured per decision from the moment the inlet returned
the chunk holding the window's last sample to the moment the decision was pushed
(``local_clock``).
"""

from __future__ import annotations

import base64
import time
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np

from envs.controller import ControllerConfig, ProstheticController
from envs.policy import SELECTIONS, Intent, frame_evidence
from intent.emg.stream import StreamingDecoder
from intent.fusion import Evidence, make_rule
from intent.sessions import Session

DECISION_STREAM = "graspfusion_decisions"
COMMANDS = ("none", "preshape", "close", "open", "relax")
GAZE_CHANNELS = ("norm_pos_x", "norm_pos_y", "confidence")


def _lsl():
    try:
        import pylsl
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise ImportError(f"live streams need pylsl ({exc}); install the [live] extra") from None
    return pylsl


def _info(pylsl, name: str, kind: str, channels: Sequence[str], rate: float, fmt, source_id: str, unit: str = ""):
    info = pylsl.StreamInfo(name, kind, len(channels), rate, fmt, source_id)
    chans = info.desc().append_child("channels")
    for c in channels:
        ch = chans.append_child("channel")
        ch.append_child_value("label", str(c))
        if unit:
            ch.append_child_value("unit", unit)
    return info


def session_clock(t: np.ndarray, max_gap_s: Optional[float]) -> np.ndarray:
    """Session times with every gap longer than ``max_gap_s`` shortened to it (None: as is),
    from 0 at the first sample of ``t``."""
    t = np.asarray(t, float)
    if len(t) == 0:
        return t
    d = np.diff(t)
    if max_gap_s is not None:
        d = np.minimum(d, max_gap_s)
    return np.concatenate([[0.0], np.cumsum(d)])


def session_clocks(session: Session, max_gap_s: Optional[float] = None) -> Dict[str, np.ndarray]:
    """Publishing times of every EMG sample, gaze sample, event and frame (keys ``emg``, ``gaze``,
    ``events``, ``frames``): one clock for all streams, session time from the first EMG sample,
    gaps longer than ``max_gap_s`` shortened to it."""
    t0 = float(session.emg_t[0])
    frame_t = session.frame_t if session.n_frames else np.zeros(0)
    parts = [session.emg_t, session.gaze_t, session.event_t, frame_t]
    all_t = np.concatenate(parts)
    order = np.argsort(all_t, kind="stable")
    mapped = np.empty_like(all_t)
    mapped[order] = session_clock(all_t[order], max_gap_s) + (float(all_t[order][0]) - t0)
    bounds = np.cumsum([0] + [len(p) for p in parts])
    return {k: mapped[a:b] for k, a, b in zip(("emg", "gaze", "events", "frames"), bounds[:-1], bounds[1:])}


@dataclass
class PublishStats:
    emg_samples: int = 0
    gaze_samples: int = 0
    frames: int = 0
    markers: int = 0
    wall_s: float = 0.0


def publish_session(session: Session, speed: float = 1.0, chunk_s: float = 0.032, prefix: str = "graspfusion",
                    max_gap_s: Optional[float] = None, wait_for_consumers_s: float = 0.0,
                    stop: Optional[Callable[[], bool]] = None, linger_s: float = 0.5) -> PublishStats:
    """Publish ``session`` as EMG, gaze and marker streams at its real pace divided by ``speed``
    (blocks until done, or until ``stop()`` is true).  ``wait_for_consumers_s``: wait up to this
    long for a receiver on the EMG stream before the first sample; ``linger_s``: keep the streams
    open this long after the last sample, so receivers get the end of the session."""
    if speed <= 0 or chunk_s <= 0:
        raise ValueError(f"speed and chunk_s must be positive, got {speed} and {chunk_s}")
    pylsl = _lsl()
    sid = f"{prefix}:{session.subject}:{session.session}"
    emg_out = pylsl.StreamOutlet(_info(pylsl, f"{prefix}_emg", "EMG", session.channels, session.fs,
                                       pylsl.cf_double64, sid + ":emg", session.emg_unit))
    gaze_out = pylsl.StreamOutlet(_info(pylsl, f"{prefix}_gaze", "Gaze", GAZE_CHANNELS, 120.0, pylsl.cf_double64,
                                        sid + ":gaze")) if len(session.gaze_t) else None
    mark_out = pylsl.StreamOutlet(_info(pylsl, f"{prefix}_markers", "Markers", ["event"], 0.0, pylsl.cf_string,
                                        sid + ":markers")) if len(session.event_t) else None
    frame_out = None
    if session.n_frames:
        info = _info(pylsl, f"{prefix}_frames", "VideoFrames", ["image"], 0.0, pylsl.cf_string, sid + ":frames")
        info.desc().append_child_value("encoding", "base64")
        frame_out = pylsl.StreamOutlet(info)
    if wait_for_consumers_s > 0:
        emg_out.wait_for_consumers(wait_for_consumers_s)
    clocks = session_clocks(session, max_gap_s)
    emg_rel, gaze_rel, ev_rel, frame_rel = clocks["emg"], clocks["gaze"], clocks["events"], clocks["frames"]
    markers = [f"{k}|trial={int(i)}" for k, i in zip(session.event_kind, session.event_trial)]
    start_lsl = pylsl.local_clock()
    start_wall = time.perf_counter()
    stats = PublishStats()
    end = max(float(t[-1]) for t in clocks.values() if len(t))

    def wait_until(t_session: float) -> None:
        lag = start_wall + t_session / speed - time.perf_counter()
        if lag > 0:
            time.sleep(lag)

    ie = ig = im = jf = 0
    t_pub = 0.0
    while t_pub <= end + chunk_s:
        if stop is not None and stop():
            break
        # a camera delivers each frame when it is taken, not with the amplifier's buffers
        if frame_out is not None and jf < len(frame_rel) and frame_rel[jf] < t_pub + chunk_s:
            wait_until(frame_rel[jf])
            frame_out.push_sample([base64.b64encode(session.frame(jf)).decode("ascii")], start_lsl + frame_rel[jf])
            stats.frames += 1
            jf += 1
            continue
        t_pub += chunk_s
        wait_until(t_pub)  # a buffer goes out when its last sample has been taken, not before
        # gaze before the EMG of the same period (module doc)
        if gaze_out is not None:
            jg = int(np.searchsorted(gaze_rel, t_pub, side="left"))
            if jg > ig:
                g = np.column_stack([session.gaze_xy[ig:jg], session.gaze_confidence[ig:jg]])
                gaze_out.push_chunk(g, (start_lsl + gaze_rel[ig:jg]).tolist())
                stats.gaze_samples += jg - ig
                ig = jg
        je = int(np.searchsorted(emg_rel, t_pub, side="left"))
        if je > ie:
            emg_out.push_chunk(session.emg[ie:je], (start_lsl + emg_rel[ie:je]).tolist())
            stats.emg_samples += je - ie
            ie = je
        if mark_out is not None:
            while im < len(ev_rel) and ev_rel[im] < t_pub:
                mark_out.push_sample([markers[im]], start_lsl + ev_rel[im])
                stats.markers += 1
                im += 1
    # an outlet dropped at once can cut off what its receivers have not read yet (LSL has no flush)
    time.sleep(linger_s)
    stats.wall_s = time.perf_counter() - start_wall
    return stats


#: the decision stream's channels (module doc)
DECISION_CHANNELS = tuple([f"gesture_{i}" for i in range(14)] + [f"phase_{i}" for i in range(4)]
                          + [f"vision_{i}" for i in range(1, 14)] + ["vision_missing"]
                          + [f"fused_{i}" for i in range(1, 14)] + ["state", "preshape", "command"])


@dataclass
class Decision:
    t: float  # time stamp of the window's last EMG sample (the stream's clock)
    gesture: np.ndarray
    phase: np.ndarray
    vision: np.ndarray  # (13,) the selected box's label probabilities (uniform when missing)
    vision_missing: bool
    fused: np.ndarray
    state: int
    preshape: int
    command: int

    def sample(self) -> List[float]:
        return [*self.gesture, *self.phase, *self.vision, float(self.vision_missing), *self.fused,
                float(self.state), float(self.preshape), float(self.command)]


def decode_image(data: bytes) -> np.ndarray:
    """An encoded frame (PNG, JPEG, ...) as an RGB uint8 image; ValueError if it is none."""
    import cv2

    bgr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR) if len(data) else None
    if bgr is None:
        raise ValueError(f"not a decodable image ({len(data)} bytes)")
    return np.ascontiguousarray(bgr[:, :, ::-1])


#: what a decision does when a frame it is due to see is still being detected: wait for it (the
#: decisions then equal an offline pass, whatever the machine's load) or go ahead with the latest
#: finished frame (a decision is never held up by the detector; the late frame counts from the
#: next decision on)
VISION_SYNC = ("wait", "latest")

#: where a live decoder runs its detector: a thread beside the EMG decoding, a process of its own
#: (the EMG decoding then never waits for the interpreter lock), or inline when first needed
EXECUTORS = ("thread", "process", None)


def _load_detector(detector):
    if isinstance(detector, (str, Path)):
        from intent.vision.detector import Detector

        return Detector.load(detector)
    return detector


def _detect(detector, data):
    """(detections, (width, height)) of one encoded frame or image; None if it does not decode."""
    try:
        image = decode_image(data) if isinstance(data, (bytes, bytearray)) else np.asarray(data)
    except ValueError:
        return None
    return detector.detect(image), (image.shape[1], image.shape[0])


def live_detector(path, executor: Optional[str] = "process", hint: str = ""):
    """The ``detector`` argument of :func:`run_live_decoder` for ``executor``, checked now (a
    damaged checkpoint is named before any stream is opened): the path for "process" (the
    detector's process loads it), else the loaded detector with torch at one thread, so a core
    stays with the EMG decoding and the streams (process-wide: for command-line tools).  ``hint``
    ends the not-found message (how to name another)."""
    from intent.vision.detector import Detector

    if not Path(path).is_file():
        raise ValueError(f"{path}: detector checkpoint not found{hint}")
    detector = Detector.load(path)
    if executor == "process":
        return str(path)
    import torch

    torch.set_num_threads(1)
    return detector


_WORKER: Dict[str, Any] = {}


def _worker_init(path: str, threads: int) -> None:
    import torch

    torch.set_num_threads(max(1, threads))
    _WORKER["detector"] = _load_detector(path)


def _worker_detect(data):
    return _detect(_WORKER["detector"], data)


class LiveVision:
    """Head-camera frames and gaze samples in, the vision evidence of a decision time out, on the
    streams' stamps (module doc): ``push_gaze`` / ``push_frame`` as they arrive, ``at(t)`` for the
    decision stamped ``t`` (decisions in stamp order).  ``executor`` (``EXECUTORS``): detect in a
    thread or a process beside the caller (live) or when first needed (None: an offline pass);
    the evidence is the same."""

    def __init__(self, detector, selection: str = "paper", latency_s: float = 0.030, max_age_s: float = 0.25,
                 executor: Optional[str] = "thread", detector_threads: int = 1, sync: str = "wait") -> None:
        if selection not in SELECTIONS:
            raise ValueError(f"selection must be one of {sorted(SELECTIONS)}, got {selection!r}")
        if latency_s < 0 or max_age_s <= 0:
            raise ValueError(f"latency_s must be >= 0 and max_age_s > 0, got {latency_s} and {max_age_s}")
        if executor not in EXECUTORS:
            raise ValueError(f"executor must be one of {EXECUTORS}, got {executor!r}")
        if sync not in VISION_SYNC:
            raise ValueError(f"sync must be one of {VISION_SYNC}, got {sync!r}")
        self.sync = sync
        self.selection = selection
        self.latency_s = float(latency_s)
        self.max_age_s = float(max_age_s)
        self._pool = None
        if executor == "process":
            import multiprocessing as mp
            from concurrent.futures import ProcessPoolExecutor

            if not isinstance(detector, (str, Path)):
                raise ValueError("executor='process' needs the detector as a checkpoint path (the process loads it)")
            _load_detector(detector)  # a bad checkpoint fails here, with its message, not in the process
            self.detector = None
            self._pool = ProcessPoolExecutor(1, mp_context=mp.get_context("spawn"), initializer=_worker_init,
                                             initargs=(str(detector), int(detector_threads)))
            self._pool.submit(_worker_detect, np.zeros((270, 480, 3), np.uint8)).result()  # up and warm
        else:
            self.detector = _load_detector(detector)
            self.detector.detect(np.zeros((270, 480, 3), np.uint8))  # the first call pays torch's set-up
            if executor == "thread":
                self._pool = ThreadPoolExecutor(1, thread_name_prefix="detector")
        self._gaze_t = np.zeros(0)
        self._gaze_xy = np.zeros((0, 2))
        self._gaze_c = np.zeros(0)
        self._pending: deque = deque()  # (stamp, Future or encoded frame)
        self._current: Optional[Tuple[float, Any]] = None  # (frame stamp, evidence)
        self.frames = 0
        self.frames_dropped = 0  # undecodable frames (skipped: the evidence stays the previous frame's)
        self.wait_ms: List[float] = []  # per decision that had to wait for a detection (sync "wait")
        self.late = 0  # decisions that went ahead without a due frame still being detected (sync "latest")

    @property
    def frame_watermark(self) -> float:
        if self._pending:
            return float(self._pending[-1][0])
        return self._current[0] if self._current is not None else -np.inf

    def push_gaze(self, xy: np.ndarray, confidence: np.ndarray, stamps: np.ndarray) -> None:
        stamps = np.asarray(stamps, float).reshape(-1)
        if len(stamps) == 0:
            return
        keep_from = self._oldest_needed() - 1.0  # gaze far older than any frame still to select for
        k = int(np.searchsorted(self._gaze_t, keep_from, side="left"))
        t = np.concatenate([self._gaze_t[k:], stamps])
        xy = np.concatenate([self._gaze_xy[k:], np.asarray(xy, float).reshape(-1, 2)])
        c = np.concatenate([self._gaze_c[k:], np.asarray(confidence, float).reshape(-1)])
        if np.any(np.diff(t) < 0):  # a late sample: keep the buffer in stamp order
            o = np.argsort(t, kind="stable")
            t, xy, c = t[o], xy[o], c[o]
        self._gaze_t, self._gaze_xy, self._gaze_c = t, xy, c

    def push_frame(self, data: bytes, stamp: float) -> None:
        """One encoded frame stamped ``stamp`` (frames in stamp order: a frame older than the
        last is dropped)."""
        stamp = float(stamp)
        if stamp < self.frame_watermark:
            self.frames_dropped += 1
            return
        self.frames += 1
        if self._pool is None:
            job = data
        elif self.detector is None:
            job = self._pool.submit(_worker_detect, data)
        else:
            job = self._pool.submit(_detect, self.detector, data)
        self._pending.append((stamp, job))

    def _oldest_needed(self) -> float:
        return float(self._pending[0][0]) if self._pending else (self._current[0] if self._current else -np.inf)

    def _gaze_at(self, f: float) -> Tuple[np.ndarray, float]:
        i = int(np.searchsorted(self._gaze_t, f, side="right")) - 1
        if i < 0:
            return np.full(2, np.nan), 0.0
        return self._gaze_xy[i].copy(), float(self._gaze_c[i])

    def at(self, t: float):
        """The evidence for the decision stamped ``t`` (None: no frame yet, or too old)."""
        while self._pending and self._pending[0][0] + self.latency_s <= t + 1e-12:
            if self.sync == "latest" and isinstance(self._pending[0][1], Future) and not self._pending[0][1].done():
                self.late += 1
                break
            stamp, job = self._pending.popleft()
            if isinstance(job, Future):
                if not job.done():
                    t0 = time.perf_counter()
                    job.result()
                    self.wait_ms.append(1000.0 * (time.perf_counter() - t0))
                found = job.result()
            else:
                found = _detect(self.detector, job)
            if found is None:
                self.frames_dropped += 1
                continue
            dets, size = found
            gx, gc = self._gaze_at(stamp)
            self._current = (stamp, frame_evidence(dets, gx, gc, size)[self.selection])
        if self._current is None or t - self._current[0] > self.max_age_s + 1e-12:
            return None
        return self._current[1]

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)


class LiveDecoder:
    """Streaming EMG decoder + (optional) vision + fusion rule + controller on live chunks:
    ``push(emg, stamps)`` returns the decisions of the windows that ended in the chunk (frames and
    gaze go to ``vision``, a :class:`LiveVision`, before)."""

    def __init__(self, emg_model, rule: str = "missing_aware", controller: ControllerConfig = ControllerConfig(),
                 vision: Optional[LiveVision] = None):
        self.decoder = StreamingDecoder(emg_model)
        self.rule = make_rule(rule)
        self.controller = ProstheticController(controller)
        self.vision = vision
        self.n_channels = self.decoder.config.n_channels

    def reset(self) -> None:
        self.decoder.reset()
        self.rule.reset()
        self.controller.reset()

    def push(self, emg: np.ndarray, stamps: np.ndarray) -> List[Decision]:
        n0 = self.decoder.samples_seen
        out = self.decoder.push(np.asarray(emg, float))
        decisions = []
        for e, g, p in zip(out.ends, out.gesture_proba, out.phase_proba):
            t = float(stamps[int(e) - 1 - n0])
            ev = self.vision.at(t) if self.vision is not None else None
            vis, missing = Intent.probs(ev), Intent.missing(ev)
            fused = self.rule.update(Evidence(g, vis, missing, t))
            cmds = self.controller.update(t, p, fused)
            code = COMMANDS.index(cmds[-1][0]) if cmds else 0
            decisions.append(Decision(t, g, p, vis, missing, fused, self.controller.state_id,
                                      int(self.controller.label), code))
        return decisions


def decode_session(session: Session, emg_model, rule: str = "missing_aware",
                   controller: ControllerConfig = ControllerConfig(), detector=None, selection: str = "paper",
                   vision_latency_s: float = 0.030, vision_max_age_s: float = 0.25,
                   max_gap_s: Optional[float] = None) -> List[Decision]:
    """The decisions a live decoder makes on ``session`` published by ``publish_session`` (same
    ``max_gap_s``), computed offline in one pass: the reference a live run is checked against.
    Stamps are session times from the first EMG sample (a live run's differ by a constant)."""
    clocks = session_clocks(session, max_gap_s)
    vision = None
    if detector is not None and session.n_frames:
        vision = LiveVision(detector, selection, vision_latency_s, vision_max_age_s, executor=None)
        vision.push_gaze(session.gaze_xy, session.gaze_confidence, clocks["gaze"])
        for i, f in enumerate(clocks["frames"]):
            vision.push_frame(session.frame(i), f)
    return LiveDecoder(emg_model, rule, controller, vision).push(session.emg, clocks["emg"])


@dataclass
class LiveStats:
    decisions: int = 0
    samples: int = 0
    gaze_samples: int = 0
    frames: int = 0
    frames_dropped: int = 0
    vision_late: int = 0
    vision: bool = False
    latency_ms: List[float] = field(default_factory=list)
    detection_wait_ms: List[float] = field(default_factory=list)
    stream_wait_ms: List[float] = field(default_factory=list)
    wall_s: float = 0.0

    def summary(self) -> Dict[str, Any]:
        def quantiles(values):
            a = np.asarray(values)
            q = (lambda p: float(np.percentile(a, p)) if len(a) else None)
            return {"p50": q(50), "p90": q(90), "p99": q(99), "max": q(100), "n": int(len(a))}

        return {"decisions": self.decisions, "emg_samples": self.samples, "gaze_samples": self.gaze_samples,
                "frames": self.frames, "frames_dropped": self.frames_dropped, "vision": self.vision,
                "decisions_ahead_of_a_detection": self.vision_late,
                "wall_s": self.wall_s, "latency_ms": quantiles(self.latency_ms),
                "detection_wait_ms": quantiles(self.detection_wait_ms),
                "stream_wait_ms": quantiles(self.stream_wait_ms),
                "latency_definition": "inlet returned the chunk holding the window's last sample -> decision pushed"}


def _resolve_companion(pylsl, kind: str, name: Optional[str], emg_info, timeout_s: float):
    """The stream of type ``kind`` (or named ``name``) that belongs with the EMG stream: the one
    from the same source (source ids ``<root>:emg`` / ``<root>:gaze`` ...), else the only stream
    of that type on the network (with several and none from the EMG's source: None; name it)."""
    found = pylsl.resolve_byprop("name", name, timeout=timeout_s) if name else \
        pylsl.resolve_byprop("type", kind, timeout=timeout_s)
    if not found:
        if name:
            raise RuntimeError(f"no stream named {name!r} found on the network within {timeout_s} s")
        return None
    if name:
        return found[0]
    root = emg_info.source_id().rsplit(":", 1)[0]
    same = [s for s in found if s.source_id().rsplit(":", 1)[0] == root]
    if same:
        return same[0]
    # another application's stream (a camera, Pupil Capture) is taken only when it is the only one
    return found[0] if len(found) == 1 else None


def _gaze_columns(info) -> Tuple[int, int, int]:
    """Indices of norm_pos_x, norm_pos_y and confidence in a gaze stream (Pupil's names; a
    3-channel stream without labels is taken in that order)."""
    labels, ch = [], info.desc().child("channels").child("channel")
    while not ch.empty():
        labels.append(ch.child_value("label"))
        ch = ch.next_sibling()
    if all(c in labels for c in GAZE_CHANNELS):
        return tuple(labels.index(c) for c in GAZE_CHANNELS)  # type: ignore[return-value]
    if info.channel_count() == 3 and not any(labels):
        return (0, 1, 2)
    raise ValueError(f"gaze stream {info.name()!r} has channels {labels or info.channel_count()}; it needs "
                     f"{', '.join(GAZE_CHANNELS)} (Pupil Capture's LSL relay names)")


def _open_inlet(pylsl, info, timeout_s: float):
    inlet = pylsl.StreamInlet(info, max_buflen=30, processing_flags=0)
    inlet.open_stream(timeout=timeout_s)
    return inlet


class _Inlet:
    """An inlet with the stamp of its latest sample and the spacing of its samples, so the
    decoder can tell whether a sample it needs is still on its way (a jitter buffer)."""

    def __init__(self, pylsl, info, timeout_s: float) -> None:
        self.inlet = _open_inlet(pylsl, info, timeout_s)
        self.last = -np.inf
        self.period = 1.0 / info.nominal_srate() if info.nominal_srate() > 0 else None
        self._gaps: deque = deque(maxlen=16)

    def pull(self, timeout: float = 0.0):
        chunk, stamps = self.inlet.pull_chunk(timeout=timeout, max_samples=4096)
        if len(stamps):
            d = np.diff(np.concatenate([[self.last], stamps])) if np.isfinite(self.last) else np.diff(stamps)
            self._gaps.extend(d[d > 0][-16:].tolist())
            self.last = float(stamps[-1])
        return chunk, stamps

    def expects_by(self, t: float) -> bool:
        """A next sample stamped <= ``t`` is due while the stream is running (no longer than
        three spacings since its latest sample)."""
        period = self.period or (float(np.median(self._gaps)) if self._gaps else None)
        if period is None or not np.isfinite(self.last):
            return False
        return self.last + period <= t and t - self.last < 3 * period


def run_live_decoder(emg_model, rule: str = "missing_aware", controller: ControllerConfig = ControllerConfig(),
                     emg_name: Optional[str] = None, resolve_timeout_s: float = 10.0, idle_timeout_s: float = 2.0,
                     max_duration_s: Optional[float] = None,
                     on_decision: Optional[Callable[[Decision], None]] = None,
                     wait_for_subscriber_s: float = 0.0, detector=None, gaze_name: Optional[str] = None,
                     frames_name: Optional[str] = None, selection: str = "paper", vision_latency_s: float = 0.030,
                     vision_max_age_s: float = 0.25, companion_timeout_s: float = 2.0,
                     max_stream_wait_s: Optional[float] = None, detector_executor: Optional[str] = "thread",
                     vision_sync: str = "wait") -> LiveStats:
    """Resolve the EMG stream (type EMG, or by name) and, with a ``detector``, the frames and
    gaze streams that come with it (types VideoFrames and Gaze, or by name); decode until the EMG
    has been silent for ``idle_timeout_s`` (or ``max_duration_s`` passed), publish every
    decision; returns stats.  ``wait_for_subscriber_s``: first wait up to this long for a
    receiver of the decisions (the prosthesis side), so none is lost to a late subscriber.
    Before deciding at ``t`` the decoder waits up to ``max_stream_wait_s`` (default 10 ms, or
    0.5 s with ``vision_sync="wait"``, which promises the offline pass's decisions) for gaze or
    frame samples that are due by ``t - vision_latency_s`` and still on their way (stream jitter).
    ``detector``: a Detector or a checkpoint path; ``detector_executor`` (``EXECUTORS``) where it
    runs ("process" needs the path); ``vision_sync`` (``VISION_SYNC``) whether a decision waits for
    a due frame's detection."""
    pylsl = _lsl()
    if max_stream_wait_s is None:
        max_stream_wait_s = 0.5 if vision_sync == "wait" else 0.010
    outlet = pylsl.StreamOutlet(_info(pylsl, DECISION_STREAM, "Decisions", DECISION_CHANNELS, 0.0,
                                      pylsl.cf_double64, "graspfusion:decisions"))
    if wait_for_subscriber_s > 0:
        outlet.wait_for_consumers(wait_for_subscriber_s)
    streams = (pylsl.resolve_byprop("name", emg_name, timeout=resolve_timeout_s) if emg_name
               else pylsl.resolve_byprop("type", "EMG", timeout=resolve_timeout_s))
    if not streams:
        raise RuntimeError(f"no EMG stream ({'name ' + emg_name if emg_name else 'type EMG'}) found on the network "
                           f"within {resolve_timeout_s} s")
    info = streams[0]
    dec = LiveDecoder(emg_model, rule, controller)
    fs, n_channels = dec.decoder.config.fs, dec.n_channels
    if info.channel_count() != n_channels:
        raise ValueError(f"EMG stream {info.name()!r} has {info.channel_count()} channels, the model {n_channels}")
    if abs(info.nominal_srate() - fs) > 1e-6:
        raise ValueError(f"EMG stream {info.name()!r} runs at {info.nominal_srate()} Hz, the model at {fs} Hz")
    frames_info = gaze_info = None
    if detector is not None:
        timeout = resolve_timeout_s if frames_name else companion_timeout_s
        frames_info = _resolve_companion(pylsl, "VideoFrames", frames_name, info, timeout)
        if frames_info is not None:
            timeout = resolve_timeout_s if gaze_name else companion_timeout_s
            gaze_info = _resolve_companion(pylsl, "Gaze", gaze_name, info, timeout)
    vision = None
    if frames_info is not None:
        vision = dec.vision = LiveVision(detector, selection, vision_latency_s, vision_max_age_s,
                                         executor=detector_executor, sync=vision_sync)
    gaze_cols = _gaze_columns(gaze_info) if gaze_info is not None else None
    # the camera and gaze inlets first: a publisher that waits for its EMG receiver starts then
    frames_in = _Inlet(pylsl, frames_info, resolve_timeout_s) if frames_info is not None else None
    gaze_in = _Inlet(pylsl, gaze_info, resolve_timeout_s) if gaze_info is not None else None
    emg_in = _open_inlet(pylsl, info, resolve_timeout_s)
    stats = LiveStats(vision=vision is not None)

    def take_gaze(timeout: float = 0.0) -> None:
        chunk, stamps = gaze_in.pull(timeout)
        if len(stamps):
            g = np.asarray(chunk, float)
            vision.push_gaze(g[:, gaze_cols[:2]], g[:, gaze_cols[2]], np.asarray(stamps, float))
            stats.gaze_samples += len(stamps)

    def take_frames(timeout: float = 0.0) -> None:
        chunk, stamps = frames_in.pull(timeout)
        for row, f in zip(chunk, stamps):
            try:
                data = base64.b64decode(row[0], validate=True)
            except (ValueError, TypeError):
                vision.frames_dropped += 1
                continue
            vision.push_frame(data, float(f))

    def catch_up(t_needed: float) -> None:
        """Pull gaze and frames; wait (bounded) for the ones due by ``t_needed``."""
        t0 = time.perf_counter()
        waited = False
        while True:
            if frames_in is not None:
                take_frames()
            if gaze_in is not None:
                take_gaze()
            due = [s for s in (frames_in, gaze_in) if s is not None and s.expects_by(t_needed)]
            left = max_stream_wait_s - (time.perf_counter() - t0)
            if not due or left <= 0:
                break
            waited = True
            if due[0] is frames_in:
                take_frames(min(left, 0.002))
            else:
                take_gaze(min(left, 0.002))
        if waited:
            stats.stream_wait_ms.append(1000.0 * (time.perf_counter() - t0))

    start = time.perf_counter()
    last_data = start
    try:
        while True:
            now = time.perf_counter()
            if max_duration_s is not None and now - start > max_duration_s:
                break
            # min_samples=1: return as soon as samples are there (pylsl's default waits for the
            # timeout or max_samples, which would hold every chunk back by up to the timeout)
            chunk, stamps = emg_in.pull_chunk(timeout=0.05, max_samples=4096, min_samples=1, as_numpy=True)
            if len(stamps) == 0:
                if now - last_data > idle_timeout_s:
                    break
                if vision is not None:
                    catch_up(-np.inf)
                continue
            arrived = pylsl.local_clock()
            last_data = time.perf_counter()
            if vision is not None:
                catch_up(float(stamps[-1]) - vision_latency_s)
            x = np.asarray(chunk, float)
            stats.samples += len(x)
            for d in dec.push(x, np.asarray(stamps, float)):
                outlet.push_sample(d.sample(), d.t)
                stats.latency_ms.append(1000.0 * (pylsl.local_clock() - arrived))
                stats.decisions += 1
                if on_decision is not None:
                    on_decision(d)
    finally:
        if vision is not None:
            vision.close()
            stats.frames, stats.frames_dropped = vision.frames, vision.frames_dropped
            stats.detection_wait_ms = list(vision.wait_ms)
            stats.vision_late = vision.late
    stats.wall_s = time.perf_counter() - start
    return stats
