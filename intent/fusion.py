"""Fusion of EMG and vision evidence over the 13 grasp labels (paper section 5, DESIGN.md section 7).

The paper's rule: with a uniform prior over labels ``l = 1..13``,
``P(l | M, V) ∝ P(l | M) · P(l | V)``.  Inputs, per decision (every 32 ms):

* ``P(l | M)`` from the EMG gesture classifier's 14-class output (class 0 = rest / open palm).
  **Choice (written down here, used by every rule unless it says otherwise):** rest is excluded
  and the 13 grasp probabilities are renormalised (:func:`emg_label_probs` with
  ``rest="exclude"``), as the paper's maximisation runs over labels 1..13 only.  When all 13
  are zero (the forest put everything on rest) the EMG term is uniform.  The alternative
  ``rest="spread"`` reads the rest probability as "says nothing about the label" and spreads it
  evenly over the 13 labels, so an EMG decoder that is sure the hand is at rest flattens its own
  vote instead of renormalising noise; the reliability rule and the filter use it.
* ``P(l | V)`` the vision evidence: the gaze-selected box's probabilities
  (``intent.vision.evidence``), held between frames (zero-order hold: the caller passes the
  latest evidence it has).  Evidence flagged *missing* (a blink, no detection, no box near the
  gaze) is never multiplied in as if it were information.

Rules (one interface, :class:`FusionRule`; names of :data:`RULES`):

``paper``          the product above; missing vision -> EMG alone.
``paper_smoothed`` the paper's 96.8 % variant: the mean of the last ``window`` (default 10, i.e.
                   320 ms) fused probability vectors of ``paper``.
``missing_aware``  missing-modality handling: missing vision evidence is replaced by the last
                   valid one for up to ``hold_s`` (0.5 s), then dropped (EMG alone); an EMG
                   decoder that says rest (P(rest) >= ``rest_threshold``) is dropped too (vision
                   alone); with neither the output is uniform.
``reliability``    reliability weighting: ``P ∝ P(l|M)^a · P(l|V)^b`` (EMG with rest spread),
                   the exponents fitted on training trials only (:func:`fit_reliability`: the
                   pair that maximises the mean log-probability of the true label).
``bayes_filter``   a recursive Bayesian filter over the trial's one label with a sticky
                   transition: ``b_t ∝ ((1 - eps) b_{t-1} + eps / 13) · P(l|M)^(a/n) · P(l|V)^(b/n)``;
                   the exponents are the reliability ones divided by ``n_eff`` (10: overlapping
                   320 ms windows every 32 ms are not independent evidence), ``eps`` the
                   per-decision switch probability.  Reset at each trial's start.

Calibration: :func:`expected_calibration_error` (15 equal-width confidence bins, as Guo et al.
2017) and :func:`reliability_diagram`.  Nothing here knows about the simulator.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import asdict, dataclass
from typing import Any, Callable, Deque, Dict, Mapping, Optional, Sequence, Tuple

import numpy as np

from intent.taxonomy import GRASP_LABELS, N_CLASSES, REST_LABEL

N_LABELS = len(GRASP_LABELS)  # 13
UNIFORM = np.full(N_LABELS, 1.0 / N_LABELS)
UNIFORM.setflags(write=False)
REST_MODES = ("exclude", "spread")


def _probs(x: Any, n: int, what: str) -> np.ndarray:
    p = np.asarray(x, dtype=np.float64).reshape(-1)
    if p.shape != (n,):
        raise ValueError(f"{what}: expected {n} probabilities, got shape {np.shape(x)}")
    if not np.all(np.isfinite(p)) or np.any(p < 0):
        raise ValueError(f"{what}: probabilities must be finite and >= 0, got {p}")
    return p


def normalize(p: np.ndarray) -> np.ndarray:
    """``p / sum(p)``; uniform when the sum is 0."""
    s = float(p.sum())
    return p / s if s > 0 else UNIFORM.copy()


def emg_label_probs(gesture_proba: Sequence[float], rest: str = "exclude") -> np.ndarray:
    """``P(l | M)`` over labels 1..13 from the 14-class gesture output (module doc: the choice)."""
    g = _probs(gesture_proba, N_CLASSES, "EMG gesture probabilities")
    if rest == "exclude":
        return normalize(g[1:].copy())
    if rest == "spread":
        return normalize(g[1:] + g[REST_LABEL] / N_LABELS)
    raise ValueError(f"rest must be one of {REST_MODES}, got {rest!r}")


def product(*terms: np.ndarray, weights: Optional[Sequence[float]] = None) -> np.ndarray:
    """Normalised product of probability vectors, each raised to its weight (in log space, so
    tiny probabilities neither underflow nor divide by zero: zeros get a floor of 1e-12)."""
    w = [1.0] * len(terms) if weights is None else list(weights)
    if len(terms) == 1 and w[0] == 1.0:
        return normalize(np.asarray(terms[0], float).copy())
    logp = np.zeros(N_LABELS)
    for t, wt in zip(terms, w):
        if wt:
            logp += wt * np.log(np.maximum(t, 1e-12))
    logp -= logp.max()
    return normalize(np.exp(logp))


@dataclass(frozen=True)
class Evidence:
    """One decision's inputs: EMG gesture probabilities (14) and the vision evidence (13, with
    its missing flag), at time ``t`` (s)."""

    emg: np.ndarray
    vision: np.ndarray
    vision_missing: bool
    t: float = 0.0


class FusionRule:
    """A fusion rule: ``update(evidence) -> (13,) probabilities over labels 1..13``.  Stateful
    rules remember past decisions until :meth:`reset` (call it at each trial's start)."""

    name = "rule"

    def reset(self) -> None:
        pass

    def update(self, ev: Evidence) -> np.ndarray:  # pragma: no cover - interface
        raise NotImplementedError

    def params(self) -> Dict[str, Any]:
        return {}

    def __call__(self, emg: Sequence[float], vision: Sequence[float], vision_missing: bool = False,
                 t: float = 0.0) -> np.ndarray:
        return self.update(Evidence(_probs(emg, N_CLASSES, "EMG gesture probabilities"),
                                    _probs(vision, N_LABELS, "vision evidence"), bool(vision_missing), float(t)))


class PaperRule(FusionRule):
    """``P(l|M,V) ∝ P(l|M) · P(l|V)``; missing vision evidence -> EMG alone."""

    name = "paper"

    def __init__(self, rest: str = "exclude") -> None:
        emg_label_probs(np.eye(N_CLASSES)[1], rest)  # validates ``rest``
        self.rest = rest

    def update(self, ev: Evidence) -> np.ndarray:
        m = emg_label_probs(ev.emg, self.rest)
        if ev.vision_missing:
            return m
        return product(m, normalize(np.asarray(ev.vision, float)))

    def params(self) -> Dict[str, Any]:
        return {"rest": self.rest}


class SmoothedRule(FusionRule):
    """The mean of the last ``window`` outputs of ``base`` (the paper's smoothed fusion)."""

    def __init__(self, base: Optional[FusionRule] = None, window: int = 10) -> None:
        if isinstance(window, bool) or not isinstance(window, (int, np.integer)) or window < 1:
            raise ValueError(f"smoothing window must be a positive number of decisions, got {window!r}")
        self.base = base or PaperRule()
        self.window = int(window)
        self.name = f"{self.base.name}_smoothed"
        self._past: Deque[np.ndarray] = deque(maxlen=self.window)

    def reset(self) -> None:
        self.base.reset()
        self._past.clear()

    def update(self, ev: Evidence) -> np.ndarray:
        self._past.append(self.base.update(ev))
        return normalize(np.mean(self._past, axis=0))

    def params(self) -> Dict[str, Any]:
        return {"window": self.window, "base": self.base.name, **self.base.params()}


class MissingAwareRule(FusionRule):
    """Product of the modalities that say something: vision held for ``hold_s`` over missing
    frames then dropped; EMG dropped while it says rest."""

    name = "missing_aware"

    def __init__(self, hold_s: float = 0.5, rest_threshold: float = 0.5) -> None:
        if not (math.isfinite(hold_s) and hold_s >= 0):
            raise ValueError(f"hold_s must be >= 0 s, got {hold_s!r}")
        if not 0 < rest_threshold <= 1:
            raise ValueError(f"rest_threshold must be in (0, 1], got {rest_threshold!r}")
        self.hold_s = float(hold_s)
        self.rest_threshold = float(rest_threshold)
        self.reset()

    def reset(self) -> None:
        self._last_vision: Optional[np.ndarray] = None
        self._last_t = -math.inf

    def update(self, ev: Evidence) -> np.ndarray:
        if not ev.vision_missing:
            self._last_vision, self._last_t = normalize(np.asarray(ev.vision, float)), ev.t
        vision = self._last_vision if (self._last_vision is not None and ev.t - self._last_t <= self.hold_s) else None
        emg_says_rest = float(ev.emg[REST_LABEL]) >= self.rest_threshold
        terms = [] if emg_says_rest else [emg_label_probs(ev.emg, "exclude")]
        if vision is not None:
            terms.append(vision)
        return product(*terms) if terms else UNIFORM.copy()

    def params(self) -> Dict[str, Any]:
        return {"hold_s": self.hold_s, "rest_threshold": self.rest_threshold}


@dataclass(frozen=True)
class Reliability:
    """Per-modality exponents of a tempered product (1, 1 = the plain product)."""

    emg: float = 1.0
    vision: float = 1.0
    fitted_on: int = 0  # decisions the fit used (0: defaults)
    mean_log_prob: Optional[float] = None

    def to_dict(self) -> Dict[str, Any]:
        return asdict(self)


class ReliabilityRule(FusionRule):
    """``P ∝ P(l|M)^a · P(l|V)^b`` with EMG's rest spread (module doc)."""

    name = "reliability"

    def __init__(self, reliability: Reliability = Reliability()) -> None:
        self.reliability = reliability

    def update(self, ev: Evidence) -> np.ndarray:
        r = self.reliability
        m = emg_label_probs(ev.emg, "spread")
        if ev.vision_missing:
            return product(m, weights=[r.emg])
        return product(m, normalize(np.asarray(ev.vision, float)), weights=[r.emg, r.vision])

    def params(self) -> Dict[str, Any]:
        return self.reliability.to_dict()


class BayesFilterRule(FusionRule):
    """Recursive Bayesian filter with a sticky transition (module doc)."""

    name = "bayes_filter"

    def __init__(self, reliability: Reliability = Reliability(), switch_prob: float = 0.02, n_eff: float = 10.0) -> None:
        if not 0 <= switch_prob <= 1:
            raise ValueError(f"switch_prob must be in [0, 1], got {switch_prob!r}")
        if not n_eff >= 1:
            raise ValueError(f"n_eff must be >= 1, got {n_eff!r}")
        self.reliability = reliability
        self.switch_prob = float(switch_prob)
        self.n_eff = float(n_eff)
        self.reset()

    def reset(self) -> None:
        self.belief = UNIFORM.copy()

    def update(self, ev: Evidence) -> np.ndarray:
        r, n = self.reliability, self.n_eff
        prior = (1.0 - self.switch_prob) * self.belief + self.switch_prob / N_LABELS
        terms, weights = [prior, emg_label_probs(ev.emg, "spread")], [1.0, r.emg / n]
        if not ev.vision_missing:
            terms.append(normalize(np.asarray(ev.vision, float)))
            weights.append(r.vision / n)
        self.belief = product(*terms, weights=weights)
        return self.belief.copy()

    def params(self) -> Dict[str, Any]:
        return {**self.reliability.to_dict(), "switch_prob": self.switch_prob, "n_eff": self.n_eff}


RULES: Tuple[str, ...] = ("paper", "paper_smoothed", "missing_aware", "reliability", "bayes_filter")


def make_rule(name: str, reliability: Reliability = Reliability(), smoothing_window: int = 10) -> FusionRule:
    """A fresh rule by name (:data:`RULES`)."""
    factories: Dict[str, Callable[[], FusionRule]] = {
        "paper": PaperRule,
        "paper_smoothed": lambda: SmoothedRule(PaperRule(), smoothing_window),
        "missing_aware": MissingAwareRule,
        "reliability": lambda: ReliabilityRule(reliability),
        "bayes_filter": lambda: BayesFilterRule(reliability),
    }
    if name not in factories:
        raise ValueError(f"unknown fusion rule {name!r}; rules are {', '.join(RULES)}")
    return factories[name]()


# --- fitting and calibration ----------------------------------------------------------------------


def fit_reliability(emg: np.ndarray, vision: np.ndarray, vision_missing: np.ndarray, truth: np.ndarray,
                    grid: Sequence[float] = tuple(np.round(np.arange(0.0, 3.01, 0.1), 2))) -> Reliability:
    """The exponents (a, b) on ``grid`` x ``grid`` that maximise the mean log-probability of the
    true label under :class:`ReliabilityRule`, on decisions of *training* trials.

    ``emg`` (N, 14) gesture probabilities (cross-validated, not in-sample: a fully grown forest is
    sure of its own training windows), ``vision`` (N, 13), ``vision_missing`` (N,), ``truth`` (N,)
    labels 1..13.  Ties go to the smaller exponents (less confidence)."""
    emg = np.asarray(emg, float)
    vision = np.asarray(vision, float)
    miss = np.asarray(vision_missing, bool)
    truth = np.asarray(truth, int)
    n = len(truth)
    if n == 0:
        raise ValueError("fit_reliability: no decisions to fit on")
    if emg.shape != (n, N_CLASSES) or vision.shape != (n, N_LABELS) or miss.shape != (n,):
        raise ValueError(f"fit_reliability: shapes emg {emg.shape}, vision {vision.shape}, missing {miss.shape} "
                         f"do not match {n} decisions")
    if not np.isin(truth, GRASP_LABELS).all():
        raise ValueError("fit_reliability: truth labels must be 1..13")
    lm = np.log(np.maximum(np.array([emg_label_probs(e, "spread") for e in emg]), 1e-12))
    vn = vision / np.maximum(vision.sum(1, keepdims=True), 1e-300)
    lv = np.where(miss[:, None], 0.0, np.log(np.maximum(vn, 1e-12)))
    rows = np.arange(n)
    best: Tuple[float, float, float] = (-math.inf, 1.0, 1.0)
    for a in grid:
        for b in grid:
            z = a * lm + b * lv
            z -= z.max(1, keepdims=True)
            ll = z[rows, truth - 1] - np.log(np.exp(z).sum(1))
            score = float(ll.mean())
            if score > best[0] + 1e-12:
                best = (score, float(a), float(b))
    return Reliability(emg=best[1], vision=best[2], fitted_on=n, mean_log_prob=best[0])


def expected_calibration_error(probs: np.ndarray, truth: np.ndarray, labels: Sequence[int] = GRASP_LABELS,
                               n_bins: int = 15) -> Optional[float]:
    """ECE: the confidence-weighted gap between accuracy and confidence over ``n_bins``
    equal-width bins of the top probability (Guo et al. 2017).  None without samples."""
    d = reliability_diagram(probs, truth, labels, n_bins)
    if d["n"] == 0:
        return None
    return float(sum(c * abs(a - m) for c, a, m in zip(d["count"], d["accuracy"], d["confidence"]) if c) / d["n"])


def reliability_diagram(probs: np.ndarray, truth: np.ndarray, labels: Sequence[int] = GRASP_LABELS,
                        n_bins: int = 15) -> Dict[str, Any]:
    """Per confidence bin: count, accuracy and mean confidence (0 where a bin is empty)."""
    p = np.asarray(probs, float).reshape(len(truth), -1) if len(truth) else np.zeros((0, len(labels)))
    truth = np.asarray(truth, int)
    conf = p.max(1) if len(p) else np.zeros(0)
    pred = np.asarray(labels)[p.argmax(1)] if len(p) else np.zeros(0, int)
    correct = (pred == truth).astype(float)
    edges = np.linspace(0.0, 1.0, n_bins + 1)
    idx = np.clip(np.searchsorted(edges, conf, side="left") - 1, 0, n_bins - 1)
    count = np.bincount(idx, minlength=n_bins)
    acc = np.bincount(idx, weights=correct, minlength=n_bins) / np.maximum(count, 1)
    mconf = np.bincount(idx, weights=conf, minlength=n_bins) / np.maximum(count, 1)
    return {"edges": edges.tolist(), "count": count.tolist(), "accuracy": acc.tolist(), "confidence": mconf.tolist(),
            "n": int(len(truth))}


def rules_from_config(names: Sequence[str], reliability: Mapping[str, Any] | Reliability | None = None,
                      smoothing_window: int = 10) -> Dict[str, FusionRule]:
    """Fresh rules by name, sharing one reliability fit."""
    if isinstance(reliability, Mapping):
        reliability = Reliability(**reliability)
    rel = reliability or Reliability()
    return {n: make_rule(n, rel, smoothing_window) for n in names}
