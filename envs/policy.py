"""Policies that drive the prosthesis in the closed loop, one 32 ms control step at a time.

``DecoderPolicy`` is the system the project exists for: the streaming EMG decoder (gesture and
motion-phase forests), gaze-selected vision evidence from the detector, fusion and the
:class:`~envs.controller.ProstheticController`.  It is fed only :class:`~envs.sensors.StepObservation`
objects (the EMG samples of the step, the gaze samples of the step and, at the vision rate, a
head-camera frame): it never sees phase, label, object or contacts.

Two reference policies make the cost of each decoder error separable:

* ``OracleLabelPolicy``: the same phase decoder and controller, but the preshape is the true
  label (vision and fusion replaced by the truth): what is lost to timing alone;
* ``GroundTruthTimingPolicy``: the true label at the true onsets (the scripted grasp check):
  the physical ceiling.

Both are handed the truth explicitly (:class:`TrialTruth`) by the runner; the decoder policy
has no such argument.

Latencies (:class:`Latencies`): a decision made at time ``t`` acts at ``t`` plus its stages'
modelled latency.  An EMG decision exists once its 320 ms window has ended (a window ends every
32 ms) and ``emg_s`` later (feature extraction and both forests: 0.7 ms measured, 2 ms
modelled); a camera frame captured at ``t_f`` gives vision evidence at ``t_f + vision_s``
(frame transfer plus detector: 6.3 ms measured for the detector, 30 ms modelled); each fused
decision uses the newest vision evidence available at its time (zero-order hold between
frames); a hand command acts ``command_s`` (10 ms) after the decision that issued it.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np

from envs.controller import ControllerConfig, ProstheticController
from envs.sensors import StepObservation
from intent.emg.stream import StreamingDecoder
from intent.fusion import N_LABELS, UNIFORM, Evidence, FusionRule
from intent.taxonomy import GRASP_LABELS
from intent.vision.evidence import REASONS, EvidenceConfig, evidence_from_detections

#: Gaze selection of the vision evidence: the paper's (the box nearest the gaze at any distance)
#: and the thresholded one (no box within 4 deg -> missing).
SELECTIONS: Dict[str, EvidenceConfig] = {
    "paper": EvidenceConfig(max_distance_deg=math.inf),
    "thresholded": EvidenceConfig(),
}
POLICIES = ("decoder", "oracle_label", "ground_truth_timing")


@dataclass(frozen=True)
class Latencies:
    """Seconds from the end of a stage's input to its output acting (module doc)."""

    emg_s: float = 0.002
    vision_s: float = 0.030
    command_s: float = 0.010

    def __post_init__(self) -> None:
        for k, v in asdict(self).items():
            if not (isinstance(v, (int, float)) and math.isfinite(v) and 0 <= v <= 1.0):
                raise ValueError(f"Latencies.{k} must be in [0, 1] s, got {v!r}")

    def to_dict(self) -> Dict[str, float]:
        return asdict(self)


@dataclass(frozen=True)
class TimedCommand:
    """A hand command that acts at ``t`` (s from the trial's cue); ``decided_t`` when issued."""

    t: float
    cmd: str
    label: int
    decided_t: float


@dataclass
class TrialTruth:
    """What the reference policies are told (never the decoder policy): the object's grasp
    label and the person's live plan (``TrialStepper.motion``: events move when the person
    waits for the grip)."""

    label: int
    motion: Any


class StepLog:
    """Per control step arrays of what a policy computed (NaN / -1 where nothing was)."""

    def __init__(self, rules: Sequence[str]) -> None:
        self.rules = list(rules)
        self.rows: Dict[str, List[Any]] = {k: [] for k in (
            "t", "decided", "emg", "phase", "vision", "vision_missing", "vision_reason", "vision_thr",
            "vision_thr_missing", "state", "preshape")}
        self.fused: Dict[str, List[np.ndarray]] = {r: [] for r in self.rules}

    def add(self, **row: Any) -> None:
        for k, v in row.items():
            if k == "fused":
                for r in self.rules:
                    self.fused[r].append(v.get(r, np.full(N_LABELS, np.nan)))
            else:
                self.rows[k].append(v)

    def arrays(self) -> Dict[str, np.ndarray]:
        out = {k: np.asarray(v) for k, v in self.rows.items()}
        for r, v in self.fused.items():
            out[f"fused_{r}"] = np.asarray(v).reshape(-1, N_LABELS)
        return out


def emg_decision(decoder: StreamingDecoder, emg: np.ndarray, latency_s: float):
    """Push one step's EMG into ``decoder``: (decision time, gesture 14, phase 4) of the window
    that ended in the step, or None before the first window is full.  The decision exists
    ``latency_s`` after its window's end."""
    out = decoder.push(emg)
    if len(out) == 0:
        return None
    return int(out.ends[-1]) / decoder.config.fs + latency_s, out.gesture_proba[-1], out.phase_proba[-1]


def frame_evidence(detections, gaze_xy, gaze_confidence, image_size: Tuple[int, int]) -> Dict[str, Any]:
    """The vision evidence of one frame's detections for each gaze selection (``SELECTIONS``):
    what the decoders (offline, closed loop and live) take from a head-camera frame."""
    return {name: evidence_from_detections(detections, gaze_xy, gaze_confidence, image_size, cfg)
            for name, cfg in SELECTIONS.items()}


class _PhaseDecodedPolicy:
    """Shared machinery: the controller, the per-step log and the command timing."""

    name = "policy"
    needs_frames = False
    needs_truth = False

    def __init__(self, controller: ControllerConfig = ControllerConfig(), latencies: Latencies = Latencies()) -> None:
        self.controller = ProstheticController(controller)
        self.latencies = latencies

    def _reset_common(self, rules: Sequence[str]) -> None:
        self.controller.reset()
        self.log = StepLog(rules)

    def _timed(self, cmds: Sequence[Tuple[str, int]], t_decided: float) -> List[TimedCommand]:
        return [TimedCommand(t_decided + self.latencies.command_s, c, int(lab), t_decided) for c, lab in cmds]


@dataclass
class Intent:
    """The decoders' outputs of one 32 ms decision (what the environment's ``intent``
    observation mode shows): EMG gesture (14) and phase (4) probabilities, the vision evidence
    of both gaze selections (13 each, with their missing flags), and every fusion rule's output."""

    t: float
    gesture: np.ndarray
    phase: np.ndarray
    vision: Any  # evidence of the selection that feeds fusion (None before the first frame)
    vision_paper: Any
    vision_thresholded: Any
    fused: Dict[str, np.ndarray]

    @staticmethod
    def probs(ev) -> np.ndarray:
        return np.asarray(ev.probs, float) if ev is not None else UNIFORM.copy()

    @staticmethod
    def missing(ev) -> bool:
        return True if ev is None else bool(ev.missing)


class IntentDecoder:
    """Streaming EMG decoder + detector with gaze selection + fusion rules: observations in,
    :class:`Intent` out, once per EMG window (every 32 ms after the first 320 ms).  Nothing here
    drives the hand; :class:`DecoderPolicy` adds the controller."""

    def __init__(self, emg_model, detector, rules: Dict[str, FusionRule], latencies: Latencies = Latencies(),
                 selection: str = "paper") -> None:
        if selection not in SELECTIONS:
            raise ValueError(f"selection must be one of {sorted(SELECTIONS)}, got {selection!r}")
        self.decoder = StreamingDecoder(emg_model)
        self.detector = detector
        self.rules = rules
        self.latencies = latencies
        self.selection = selection
        self.reset()

    def reset(self) -> None:
        self.decoder.reset()
        for r in self.rules.values():
            r.reset()
        self._gaze: Tuple[np.ndarray, float] = (np.full(2, np.nan), 0.0)
        # vision evidence waiting to become available: (available at, {selection: evidence})
        self._queue: List[Tuple[float, Dict[str, Any]]] = []
        self._current: Dict[str, Any] = {}
        self.last_frame_evidence: Dict[str, Any] = {}

    def _see(self, obs: StepObservation) -> None:
        if len(obs.gaze_t):
            self._gaze = (obs.gaze_xy[-1].copy(), float(obs.gaze_confidence[-1]))
        if obs.frame is None:
            return
        h, w = obs.frame.shape[:2]
        gx, gc = self._gaze
        evs = frame_evidence(self.detector.detect(obs.frame), gx, gc, (w, h))
        self.last_frame_evidence = evs
        self._queue.append((float(obs.frame_t) + self.latencies.vision_s, evs))

    def _vision_at(self, t: float) -> Dict[str, Any]:
        while self._queue and self._queue[0][0] <= t + 1e-12:
            self._current = self._queue.pop(0)[1]
        return self._current

    def step(self, obs: StepObservation) -> Optional[Intent]:
        """Feed one step's observation; the decision of the window that ended in it, if any."""
        self._see(obs)
        dec = emg_decision(self.decoder, obs.emg, self.latencies.emg_s)
        if dec is None:
            return None
        t, gesture, phase = dec
        vis = self._vision_at(t)
        chosen = vis.get(self.selection)
        ev = Evidence(gesture, Intent.probs(chosen), Intent.missing(chosen), t)
        fused = {name: rule.update(ev) for name, rule in self.rules.items()}
        return Intent(t, gesture, phase, chosen, vis.get("paper"), vis.get("thresholded"), fused)


class DecoderPolicy(_PhaseDecodedPolicy):
    """EMG + gaze + detector + fusion + controller, on observations only (module doc).

    ``rules``: fusion rules by name (all are computed and logged every decision); ``drive``
    names the one whose output preshapes the hand.  ``selection`` picks the gaze selection that
    feeds fusion (``paper`` or ``thresholded``; both are logged)."""

    name = "decoder"
    needs_frames = True

    def __init__(self, emg_model, detector, rules: Dict[str, FusionRule], drive: str,
                 controller: ControllerConfig = ControllerConfig(), latencies: Latencies = Latencies(),
                 selection: str = "paper") -> None:
        super().__init__(controller, latencies)
        if drive not in rules:
            raise ValueError(f"drive rule {drive!r} is not among the rules {sorted(rules)}")
        self.intent = IntentDecoder(emg_model, detector, rules, latencies, selection)
        self.detector = detector
        self.rules = rules
        self.drive = drive
        self.selection = selection

    @property
    def last_frame_evidence(self) -> Dict[str, Any]:
        return self.intent.last_frame_evidence

    def _see(self, obs: StepObservation) -> None:
        self.intent._see(obs)

    def reset(self) -> None:
        self._reset_common(list(self.rules))
        self.intent.reset()

    def act(self, obs: StepObservation) -> List[TimedCommand]:
        it = self.intent.step(obs)
        if it is None:
            self.log.add(t=obs.t1, decided=False, emg=np.full(14, np.nan), phase=np.full(4, np.nan),
                         vision=np.full(N_LABELS, np.nan), vision_missing=True, vision_reason=-1,
                         vision_thr=np.full(N_LABELS, np.nan), vision_thr_missing=True,
                         state=self.controller.state_id, preshape=self.controller.label, fused={})
            return []
        cmds = self.controller.update(it.t, it.phase, it.fused[self.drive])
        p, th = it.vision_paper, it.vision_thresholded
        self.log.add(t=it.t, decided=True, emg=it.gesture, phase=it.phase, vision=Intent.probs(p),
                     vision_missing=Intent.missing(p),
                     vision_reason=REASONS.index(p.reason) if p is not None else REASONS.index("no_detection"),
                     vision_thr=Intent.probs(th), vision_thr_missing=Intent.missing(th),
                     state=self.controller.state_id, preshape=self.controller.label, fused=it.fused)
        return self._timed(cmds, it.t)


class OracleLabelPolicy(_PhaseDecodedPolicy):
    """The decoder policy's phase decoding and controller with the true label as the fused
    evidence: the cost of timing errors alone."""

    name = "oracle_label"
    needs_truth = True

    def __init__(self, emg_model, controller: ControllerConfig = ControllerConfig(),
                 latencies: Latencies = Latencies()) -> None:
        super().__init__(controller, latencies)
        self.decoder = StreamingDecoder(emg_model)

    def reset(self, truth: TrialTruth) -> None:
        self._reset_common([])
        self.decoder.reset()
        self._onehot = np.zeros(N_LABELS)
        self._onehot[GRASP_LABELS.index(int(truth.label))] = 1.0

    def act(self, obs: StepObservation, truth: TrialTruth) -> List[TimedCommand]:
        dec = emg_decision(self.decoder, obs.emg, self.latencies.emg_s)
        if dec is None:
            return []
        t, gesture, phase = dec
        cmds = self.controller.update(t, phase, self._onehot)
        self.log.add(t=t, decided=True, emg=gesture, phase=phase, vision=UNIFORM, vision_missing=True,
                     vision_reason=-1, vision_thr=UNIFORM, vision_thr_missing=True,
                     state=self.controller.state_id, preshape=self.controller.label, fused={})
        return self._timed(cmds, t)


class GroundTruthTimingPolicy:
    """The true label at the person's true onsets (``sim.trial.oracle_commands`` on the live
    plan): preshape at reach onset, close at grasp onset, open at release onset, relax at rest
    onset, with no latency.  With the default plan this is exactly the scripted grasp check."""

    name = "ground_truth_timing"
    needs_frames = False
    needs_truth = True
    latencies = Latencies(0.0, 0.0, 0.0)

    EVENTS = (("reach_onset", "preshape"), ("grasp_onset", "close"), ("release_onset", "open"),
              ("rest_onset", "relax"))

    def reset(self, truth: TrialTruth) -> None:
        self._done: set = set()
        self.log = StepLog([])

    def act(self, obs: StepObservation, truth: TrialTruth) -> List[TimedCommand]:
        out = []
        horizon = obs.t1 + 0.032 + 1e-9  # commands of the next control step are due now
        for event, cmd in self.EVENTS:
            t = truth.motion.step_of(event) * truth.motion.dt
            if event not in self._done and t < horizon:
                self._done.add(event)
                out.append(TimedCommand(t, cmd, int(truth.label) if cmd in ("preshape", "close") else 0, t))
        return out
