"""The prosthesis controller (DESIGN.md section 7): decoded motion phase and fused grasp label in,
hand commands out.  It reads only decoder outputs, never the simulator.

States follow the trial's phases, in order, each entered on the EMG motion-phase decoder's
evidence (probabilities ``P(rest), P(reach), P(grasp), P(return)`` of one 32 ms decision at time
``t``):

=========  ===================================================  ================================
state      entered when                                         command on entry (and in it)
=========  ===================================================  ================================
rest       start; or ``P(rest) >= rest_threshold`` for          ``relax`` (open at rest)
           ``rest_windows`` decisions after return
reach      ``P(reach) >= reach_threshold`` for ``reach_windows``  ``preshape(label)``; while in
           decisions in rest                                    reach a new label re-preshapes
                                                                (hysteresis)
grasp      in reach, not before ``grasp_after_s`` since the     ``close`` (stall-and-hold, hold)
           reach was detected: the smoothed ``P(grasp)`` (EMA
           with factor ``grasp_smoothing``) ``>= grasp_threshold``
           for ``grasp_windows`` decisions; or, failing that,
           ``grasp_deadline_s`` after the reach was detected
return     in grasp, not before ``return_after_s`` since the     ``open``
           close: ``P(return) >= return_threshold`` for
           ``return_windows`` decisions
=========  ===================================================  ================================

Debouncing counts consecutive decisions that pass a threshold; one that fails resets the count.
The label comes from the (smoothed) fused probabilities over labels 1..13: the first preshape
takes their argmax; afterwards the preshape changes only when another label beats the current
one by ``label_margin`` in probability for ``label_windows`` consecutive decisions (hysteresis:
a fused decision flickering between two labels does not drive the hand back and forth).  Once
closed, the hand ignores labels until it has opened.

Why these defaults: a development study on cross-validated decodes of *training* trials only
(the paper preset's 5 subjects x 54 objects x 2 sessions x 4 training trials = 2,160 trials,
models from 4 folds by repetition, seed 0; ``scripts/study_timing.py controller``), scored by
the hand's measured physical tolerance.  Tolerance, with the true label and the true onsets
otherwise (52 trials, ``scripts/study_timing.py tolerance``): closing 100 / 50 ms before the grasp onset succeeds in 62 / 90 % of
trials (the fingers close before the object is between them), on time 100 %, 100 / 200 / 300 ms
late 90 / 79 / 48 % (the arm lifts about 330 ms after the grasp onset whether or not the hand
has closed); opening up to 300 ms after the release onset succeeds in >= 90 %, 400 ms late in
35 % (the arm withdraws and drags the object).  The motion-phase forest's P(grasp) rises slowly
over the last 250 ms of the reach (the grip synergy starts before contact and a 320 ms window
lags), so thresholds alone land the close with a p10..p90 spread of 400 ms or more.  The reach
itself is detected 20 ms after its onset and lasts 0.64-0.95 s (p10-p90, the same for every
subject), so the close is gated by time since the reach was detected: expected close success
0.885 with a 0.95 s deadline, 0.905 with these (0.70 / 0.85 s; median close +32 ms, p10 -56,
p90 +146); the deadline fires in 48 % of the trials, and the deadline alone would give 0.878.
Open: P(return) >= 0.30 without debouncing lands 160 ms (median, p10 96, p90 238) after the
release onset, expected open success 0.96.  A per-subject gate from GGS reach durations
(``envs.protocol_run.REACH_GATE``, ``--adapt-timing``) is available but off: GGS mis-segments
some subjects (subject 4: median GGS reach 1.54 s against a true 0.83 s).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Dict, List, Optional, Sequence, Tuple

import numpy as np

from intent.taxonomy import GRASP_LABELS, PHASE_IDS

STATES: Tuple[str, ...] = ("rest", "reach", "grasp", "return")


@dataclass(frozen=True)
class ControllerConfig:
    """Thresholds (probabilities) and debounce counts (consecutive 32 ms decisions)."""

    reach_threshold: float = 0.5
    reach_windows: int = 2
    grasp_threshold: float = 0.4
    grasp_windows: int = 4
    grasp_smoothing: float = 0.7  # EMA factor on P(grasp): s = f s + (1 - f) p
    grasp_after_s: float = 0.70  # no close earlier than this after the reach was detected
    grasp_deadline_s: float = 0.85  # close at the latest this long after the reach was detected
    return_threshold: float = 0.30
    return_windows: int = 1
    return_after_s: float = 0.30  # no open earlier than this after the close
    rest_threshold: float = 0.5
    rest_windows: int = 3
    label_margin: float = 0.10
    label_windows: int = 2

    def __post_init__(self) -> None:
        for name in ("reach", "grasp", "return", "rest"):
            th, n = getattr(self, f"{name}_threshold"), getattr(self, f"{name}_windows")
            if not 0.0 < th <= 1.0:
                raise ValueError(f"ControllerConfig.{name}_threshold must be in (0, 1], got {th!r}")
            if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
                raise ValueError(f"ControllerConfig.{name}_windows must be an integer >= 1, got {n!r}")
        if not 0.0 <= self.grasp_smoothing < 1.0:
            raise ValueError(f"ControllerConfig.grasp_smoothing must be in [0, 1), got {self.grasp_smoothing!r}")
        for name in ("grasp_after_s", "grasp_deadline_s", "return_after_s"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and 0.0 <= v <= 10.0):
                raise ValueError(f"ControllerConfig.{name} must be in [0, 10] s, got {v!r}")
        if self.grasp_deadline_s < self.grasp_after_s:
            raise ValueError("ControllerConfig.grasp_deadline_s must be >= grasp_after_s")
        if not 0.0 <= self.label_margin < 1.0:
            raise ValueError(f"ControllerConfig.label_margin must be in [0, 1), got {self.label_margin!r}")
        if self.label_windows < 1:
            raise ValueError(f"ControllerConfig.label_windows must be >= 1, got {self.label_windows!r}")

    def to_dict(self) -> Dict[str, Any]:
        return asdict(self)


Command = Tuple[str, int]  # ("preshape" | "close" | "open" | "relax", label)


class ProstheticController:
    """State machine of the module doc.  :meth:`update` takes one decision and returns the
    commands it triggers (usually none)."""

    def __init__(self, config: ControllerConfig = ControllerConfig()) -> None:
        self.config = config
        self.reset()

    def reset(self) -> None:
        self.state = "rest"
        self.label = 0  # label currently preshaped (0: none)
        self._runs = {s: 0 for s in STATES}
        self._challenger: Optional[int] = None
        self._challenger_runs = 0
        self._grasp_s: Optional[float] = None  # smoothed P(grasp)
        self._since = 0.0  # time the current state was entered

    @property
    def state_id(self) -> int:
        return STATES.index(self.state)

    def _count(self, phase_proba: np.ndarray) -> None:
        c = self.config
        g = float(phase_proba[PHASE_IDS["grasp"]])
        self._grasp_s = g if self._grasp_s is None else c.grasp_smoothing * self._grasp_s + (1 - c.grasp_smoothing) * g
        for name in STATES:
            th = getattr(c, f"{name}_threshold")
            p = self._grasp_s if name == "grasp" else float(phase_proba[PHASE_IDS[name]])
            self._runs[name] = self._runs[name] + 1 if p >= th else 0

    def _passed(self, name: str) -> bool:
        return self._runs[name] >= getattr(self.config, f"{name}_windows")

    def _pick_label(self, fused: np.ndarray) -> Optional[int]:
        """The label to preshape now, or None to keep the current one (hysteresis)."""
        best = int(GRASP_LABELS[int(np.argmax(fused))])
        if self.label == 0:
            return best
        if best == self.label:
            self._challenger, self._challenger_runs = None, 0
            return None
        lead = float(fused[best - 1] - fused[self.label - 1])
        if lead < self.config.label_margin:
            self._challenger, self._challenger_runs = None, 0
            return None
        self._challenger_runs = self._challenger_runs + 1 if self._challenger == best else 1
        self._challenger = best
        if self._challenger_runs >= self.config.label_windows:
            self._challenger, self._challenger_runs = None, 0
            return best
        return None

    def update(self, t: float, phase_proba: Sequence[float], fused: Sequence[float]) -> List[Command]:
        """One decision at time ``t`` (s, any clock that runs with the data): ``phase_proba``
        (4, order of ``intent.taxonomy.PHASES``) and ``fused`` (13, labels 1..13).  Returns the
        commands to send."""
        p = np.asarray(phase_proba, float).reshape(-1)
        f = np.asarray(fused, float).reshape(-1)
        if p.shape != (len(STATES),) or f.shape != (len(GRASP_LABELS),):
            raise ValueError(f"update: phase_proba must have {len(STATES)} and fused {len(GRASP_LABELS)} entries, "
                             f"got {p.shape} and {f.shape}")
        c = self.config
        self._count(p)
        out: List[Command] = []
        if self.state == "rest":
            if self._passed("reach"):
                self.label = int(GRASP_LABELS[int(np.argmax(f))])
                out.append(("preshape", self.label))
                self._enter("reach", t)
                self._challenger, self._challenger_runs = None, 0
        elif self.state == "reach":
            in_reach = t - self._since
            if (in_reach >= c.grasp_after_s and self._passed("grasp")) or in_reach >= c.grasp_deadline_s - 1e-9:
                out.append(("close", self.label))
                self._enter("grasp", t)
            else:
                new = self._pick_label(f)
                if new is not None:
                    self.label = new
                    out.append(("preshape", new))
        elif self.state == "grasp":
            if t - self._since >= c.return_after_s and self._passed("return"):
                out.append(("open", 0))
                self._enter("return", t)
        elif self.state == "return":
            if self._passed("rest"):
                out.append(("relax", 0))
                self._enter("rest", t)
                self.label = 0
        return out

    def _enter(self, state: str, t: float) -> None:
        self.state = state
        self._since = float(t)
