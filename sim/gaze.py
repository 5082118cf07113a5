"""Synthetic eye gaze of the head-mounted eye tracker: a point in the world-camera image with a
confidence, at 120 Hz (DESIGN.md section 4), computed from the scene with the camera projection.

What the eyes do in one trial (times from the trial's audio cue, events of the motion plan)::

    0 .. reaction        still towards rest (where the last trial left them)
    reaction             saccade to the object (the motion plan's gaze target); the object is
                         fixated at least ``min_lead`` (0.5 s) before the hand starts to move
    .. gaze_shift        on the object through the reach and the closing of the hand
    gaze_shift           saccade to the destination cell (the motion's gaze shift, just before
                         the lift): the eyes lead the transport
    withdrawn + delay    back towards rest: a fraction ``rest_return`` of the way from the
                         destination to the middle of the table

A saccade lasts ``21 ms + 2.2 ms/deg`` (the main sequence) with a minimum-jerk profile.  Errors
are angular, as for a real tracker: each fixation has a constant accuracy error (2-D Gaussian
whose mean magnitude is ``accuracy_deg``, 0.6 deg for the Pupil Core), fixational jitter is an
Ornstein-Uhlenbeck drift plus white measurement noise, and calibration drift (headset slippage)
is an offset growing with session time in a direction fixed per subject and session, scaled by
``drift_severity`` (0: off).  Blinks and dropouts are gaps of 100-300 ms with confidence 0 and a
meaningless position; confidence ramps down at their edges.

The world point the eyes fixate is moved across the line of sight by the angular error and then
projected with :func:`sim.render.project` at the head pose of the sample, so the gaze lands on
the object the person looks at in the very image the world camera renders.

Image coordinates are Pupil Capture's normalised ones: ``x`` to the right, ``y`` up, origin at
the bottom-left corner, the image spans [0, 1] x [0, 1] (values outside: gaze outside the
image).  A pixel centre ``(u, v)`` of :mod:`sim.render` (column, row) is
``((u + 0.5) / W, 1 - (v + 0.5) / H)``; ``intent.vision.gaze_io`` has the inverse.

All randomness comes from ``rng_for(seed, "gaze", subject, session, object_index, trial)`` (and
``rng_for(seed, "gaze", subject, session)`` for the drift direction): the same seed and keys give
the same gaze, whatever else was drawn.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Dict, List, Optional, Sequence, Tuple

import mujoco
import numpy as np

from sim import protocol
from sim.motion import min_jerk
from sim.protocol import rng_for, session_index
from sim.render import project

GAZE_RATE = 120.0  # Hz

# fixation targets of :attr:`GazeTrace.target`
TARGET_SACCADE, TARGET_OBJECT, TARGET_DEST, TARGET_REST = 0, 1, 2, 3
TARGET_NAMES = ("saccade", "object", "destination", "rest")
REST_POINT = np.array([0.40, -0.08, protocol.TABLE_HEIGHT])  # middle of the table (neutral gaze)


@dataclass(frozen=True)
class GazeConfig:
    """Knobs of the gaze generator (angles in degrees, times in seconds)."""

    rate: float = GAZE_RATE
    accuracy_deg: float = 0.6  # mean angular error of a fixation (Pupil Core: 0.60 deg)
    jitter_deg: float = 0.08  # sd of the fixational drift (per axis)
    jitter_tau: float = 0.15  # s, correlation time of the drift
    noise_deg: float = 0.03  # sd of white measurement noise (per axis)
    reaction: Tuple[float, float] = (0.15, 0.35)  # cue to the saccade onto the object
    min_lead: float = 0.5  # the object is fixated at least this long before reach onset
    rest_delay: Tuple[float, float] = (0.0, 0.2)  # after the withdrawal, before looking back
    rest_return: Tuple[float, float] = (0.05, 0.3)  # fraction of the way back to the table middle
    blink_rate: float = 15.0  # per minute
    dropout_rate: float = 3.0  # per minute (pupil lost: reflections, extreme gaze angles)
    gap: Tuple[float, float] = (0.1, 0.3)  # duration of a blink or dropout
    drift_severity: float = 0.0  # calibration drift: 0 off, 1 = drift_deg_per_min
    drift_deg_per_min: float = 0.5

    def __post_init__(self) -> None:
        def check(name: str, ok: bool, what: str) -> None:
            if not ok:
                raise ValueError(f"GazeConfig.{name}: {what}, got {getattr(self, name)!r}")

        for name in ("rate", "accuracy_deg", "jitter_deg", "jitter_tau", "noise_deg", "min_lead",
                     "blink_rate", "dropout_rate", "drift_severity", "drift_deg_per_min"):
            v = getattr(self, name)
            check(name, isinstance(v, (int, float)) and math.isfinite(v) and v >= 0, "must be a finite number >= 0")
        check("rate", 1.0 <= self.rate <= 2000.0, "must be 1..2000 Hz")
        check("jitter_tau", self.jitter_tau > 0, "must be > 0")
        for name in ("reaction", "rest_delay", "rest_return", "gap"):
            lo, hi = getattr(self, name)
            check(name, 0 <= lo <= hi, "must be a range (lo, hi) with 0 <= lo <= hi")
        check("rest_return", self.rest_return[1] <= 1.0, "fractions must be <= 1")
        check("gap", self.gap[0] > 0, "gaps must last > 0 s")

    def replace(self, **changes: Any) -> "GazeConfig":
        return dataclasses.replace(self, **changes)


@dataclass
class GazeTrace:
    """Gaze samples of one trial.

    ``t`` are seconds from the trial's cue (add ``t0``, the cue on the session clock, for session
    time); ``xy`` normalised image coordinates (origin bottom-left, see the module doc);
    ``confidence`` in [0, 1], 0 in blinks and dropouts.  Ground truth for evaluation:
    ``true_xy`` (the error-free point), ``target`` (:data:`TARGET_NAMES` index per sample),
    ``gap`` (True in blinks and dropouts).
    """

    t: np.ndarray
    xy: np.ndarray
    confidence: np.ndarray
    true_xy: np.ndarray
    target: np.ndarray
    gap: np.ndarray
    t0: float = 0.0
    events: Dict[str, float] = dataclasses.field(default_factory=dict)

    @property
    def n(self) -> int:
        return len(self.t)

    def index_at(self, times: np.ndarray) -> np.ndarray:
        """Index of the latest sample at or before each time (the first sample before it)."""
        idx = np.searchsorted(self.t, np.asarray(times, float), side="right") - 1
        return np.clip(idx, 0, self.n - 1)

    def at(self, times) -> Tuple[np.ndarray, np.ndarray]:
        """(xy, confidence) of the latest sample at or before ``times`` (zero-order hold)."""
        i = self.index_at(times)
        return self.xy[i], self.confidence[i]


def pixel_to_norm(uv: np.ndarray, width: int, height: int) -> np.ndarray:
    """:mod:`sim.render` pixel coordinates -> normalised image coordinates (origin bottom-left)."""
    uv = np.asarray(uv, float)
    return np.column_stack([(uv[..., 0] + 0.5) / width, 1.0 - (uv[..., 1] + 0.5) / height])


def norm_to_pixel(xy: np.ndarray, width: int, height: int) -> np.ndarray:
    """Inverse of :func:`pixel_to_norm`."""
    xy = np.asarray(xy, float)
    return np.column_stack([xy[..., 0] * width - 0.5, (1.0 - xy[..., 1]) * height - 0.5])


def saccade_duration(amplitude_deg: float) -> float:
    """Main-sequence saccade duration (s) for an amplitude in degrees."""
    return 0.021 + 0.0022 * float(amplitude_deg)


def _angle_deg(eye: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    da, db = a - eye, b - eye
    c = float(np.dot(da, db) / (np.linalg.norm(da) * np.linalg.norm(db)))
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


def _ou(rng: np.random.Generator, n: int, dt: float, sd: float, tau: float) -> np.ndarray:
    """(n, 2) Ornstein-Uhlenbeck process with stationary sd ``sd`` and time constant ``tau``."""
    a = math.exp(-dt / tau)
    e = rng.normal(0.0, sd * math.sqrt(1 - a * a), (n, 2))
    x = np.empty((n, 2))
    x[0] = rng.normal(0.0, sd, 2)
    for i in range(1, n):
        x[i] = a * x[i - 1] + e[i]
    return x


def _gaps(rng: np.random.Generator, duration: float, rate_per_min: float, length: Tuple[float, float]):
    """Poisson-timed gaps (start, end) over ``duration`` seconds."""
    out = []
    t = float(rng.exponential(60.0 / rate_per_min)) if rate_per_min > 0 else math.inf
    while t < duration:
        d = float(rng.uniform(*length))
        out.append((t, t + d))
        t += d + float(rng.exponential(60.0 / rate_per_min))
    return out


def drift_offset_deg(config: GazeConfig, seed: int, subject: int, session: str,
                     session_time: np.ndarray) -> np.ndarray:
    """(n, 2) calibration-drift offsets (deg, image right/up) at the given session times."""
    session_time = np.atleast_1d(np.asarray(session_time, float))
    if config.drift_severity == 0.0:
        return np.zeros((len(session_time), 2))
    rng = rng_for(seed, "gaze", subject, session_index(session))
    theta = rng.uniform(0.0, 2 * math.pi)
    mag = config.drift_severity * config.drift_deg_per_min * session_time / 60.0
    return mag[:, None] * np.array([math.cos(theta), math.sin(theta)])[None, :]


class GazeSynth:
    """Gaze generator for a scene (compiled model; the head camera ``world_cam``).

    Uses its own ``MjData`` for the head poses, so the scene's state is never touched.
    """

    def __init__(self, scene, config: Optional[GazeConfig] = None, camera: str = "world_cam"):
        self.model = scene.model
        self.config = config or GazeConfig()
        self.camera = camera
        self.camera_id = self.model.camera(camera).id
        self._data = mujoco.MjData(self.model)
        self._head_mocap = self.model.body_mocapid[self.model.cam_bodyid[self.camera_id]]
        if self._head_mocap < 0:
            raise ValueError(f"camera {camera!r} is not on a mocap body (the head)")
        # the projection's nominal size: normalised coordinates do not depend on it
        self._size = (1280, 720)

    # --- geometry --------------------------------------------------------------------------
    def _set_head(self, pos: np.ndarray, quat: np.ndarray) -> None:
        d = self._data
        d.mocap_pos[self._head_mocap] = pos
        d.mocap_quat[self._head_mocap] = quat
        mujoco.mj_kinematics(self.model, d)
        mujoco.mj_camlight(self.model, d)

    def project_norm(self, points: np.ndarray, head_pos: np.ndarray, head_quat: np.ndarray,
                     offsets_deg: Sequence[Optional[np.ndarray]] = (None,)) -> List[np.ndarray]:
        """Normalised image coordinates of world ``points`` (n, 3) seen with head poses
        ``head_quat`` (n, 4) at ``head_pos``: one (n, 2) array per entry of ``offsets_deg``, the
        points turned by that (n, 2) angular offset (deg: image right, up) across the line of
        sight (None: no offset).  NaN behind the camera."""
        pts = np.atleast_2d(np.asarray(points, float))
        quats = np.atleast_2d(np.asarray(head_quat, float))
        n, m = len(pts), len(offsets_deg)
        tans = np.zeros((m, n, 2))
        for j, off in enumerate(offsets_deg):
            if off is not None:
                tans[j] = np.tan(np.radians(np.broadcast_to(off, (n, 2))))
        w, h = self._size
        out = np.empty((m, n, 2))
        d = self._data
        cid = self.camera_id
        for i in range(n):
            if i == 0 or not np.array_equal(quats[i], quats[i - 1]):
                self._set_head(head_pos, quats[i])
            R = d.cam_xmat[cid].reshape(3, 3)
            dist = float(np.linalg.norm(pts[i] - d.cam_xpos[cid]))
            moved = pts[i] + dist * (tans[:, i, :1] * R[:, 0] + tans[:, i, 1:] * R[:, 1])
            out[:, i] = pixel_to_norm(project(moved, self.model, d, cid, w, h).uv, w, h)
        return list(out)

    # --- one trial -------------------------------------------------------------------------
    def trial(self, setup, seed: Optional[int] = None, session_time: float = 0.0) -> GazeTrace:
        """The gaze of one trial planned by :func:`sim.trial.setup_trial` (``setup.motion``).

        ``seed`` defaults to the setup's; ``session_time`` is the trial cue on the session clock
        (only the calibration drift depends on it).
        """
        cfg = self.config
        mo = setup.motion
        seed = setup.seed if seed is None else int(seed)
        key = (setup.subject, session_index(setup.session), setup.spec.index, setup.trial)
        rng = rng_for(seed, "gaze", *key)
        duration = mo.n * mo.dt
        n = int(math.floor(duration * cfg.rate + 1e-9))
        t = np.arange(n) / cfg.rate
        ev = mo.events
        eye = mo.head_pos
        obj_pt = mo.gaze_target[0]
        dest_pt = mo.gaze_target[-1]

        # fixation schedule: (onset of the saccade, target point, target code)
        rest_prev = obj_pt + rng.uniform(*cfg.rest_return) * (REST_POINT - obj_pt)
        rest_next = dest_pt + rng.uniform(*cfg.rest_return) * (REST_POINT - dest_pt)
        reaction = float(rng.uniform(*cfg.reaction))
        first = saccade_duration(_angle_deg(eye, rest_prev, obj_pt))
        reaction = max(0.0, min(reaction, ev["reach_onset"] - cfg.min_lead - first))
        t_back = ev["withdrawn"] + float(rng.uniform(*cfg.rest_delay))
        fixations = [(-1.0, rest_prev, TARGET_REST), (reaction, obj_pt, TARGET_OBJECT),
                     (ev["gaze_shift"], dest_pt, TARGET_DEST), (t_back, rest_next, TARGET_REST)]
        points = np.empty((n, 3))
        target = np.empty(n, np.int8)
        fix_id = np.zeros(n, int)
        events: Dict[str, float] = {}
        for j, (onset, pt, code) in enumerate(fixations):
            after = t >= onset
            points[after] = pt
            target[after] = code
            fix_id[after] = j
            if j == 0:
                continue
            prev = fixations[j - 1][1]
            dur = saccade_duration(_angle_deg(eye, prev, pt))
            m = after & (t < onset + dur)
            s = min_jerk((t[m] - onset) / dur)
            points[m] = prev + s[:, None] * (pt - prev)
            target[m] = TARGET_SACCADE
            events[f"saccade_{TARGET_NAMES[code]}"] = float(onset)
            events[f"fixation_{TARGET_NAMES[code]}"] = float(onset + dur)
        events["object_lead"] = ev["reach_onset"] - events["fixation_object"]

        # angular errors: accuracy per fixation, drift + noise per sample, calibration drift
        sigma = cfg.accuracy_deg / math.sqrt(math.pi / 2)  # mean of a Rayleigh(sigma) = accuracy
        acc = rng.normal(0.0, sigma, (len(fixations), 2))
        jitter = _ou(rng, n, 1.0 / cfg.rate, cfg.jitter_deg, cfg.jitter_tau) if cfg.jitter_deg > 0 else 0.0
        noise = rng.normal(0.0, cfg.noise_deg, (n, 2))
        drift = drift_offset_deg(cfg, seed, setup.subject, setup.session, session_time + t)
        offset = acc[fix_id] + jitter + noise + drift

        steps = np.clip(np.round(t / mo.dt).astype(int), 0, mo.n - 1)
        true_xy, xy = self.project_norm(points, mo.head_pos, mo.head_quat[steps], (None, offset))

        # blinks and dropouts
        conf = np.clip(1.0 - np.abs(rng.normal(0.0, 0.04, n)), 0.6, 1.0)
        gap = np.zeros(n, bool)
        edge = np.zeros(n)
        spans = _gaps(rng, duration, cfg.blink_rate, cfg.gap) + _gaps(rng, duration, cfg.dropout_rate, cfg.gap)
        for a, b in spans:
            gap |= (t >= a) & (t < b)
            edge = np.maximum(edge, np.clip(1.0 - np.minimum(np.abs(t - a), np.abs(t - b)) / 0.03, 0, 1))
        conf = conf * (1.0 - 0.6 * edge)
        conf[gap] = 0.0
        xy[gap] = rng.uniform(0.0, 1.0, (int(gap.sum()), 2))  # what a tracker reports then is noise
        events["gaps"] = float(len(spans))
        return GazeTrace(t, xy, conf, true_xy, target, gap, float(session_time), events)


def synthesize_gaze(scene, setup, config: Optional[GazeConfig] = None, seed: Optional[int] = None,
                    session_time: float = 0.0) -> GazeTrace:
    """One trial's gaze (see :class:`GazeSynth`; build a ``GazeSynth`` once to reuse it)."""
    return GazeSynth(scene, config).trial(setup, seed, session_time)
