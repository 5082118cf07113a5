"""Synthetic surface EMG of the forearm, driven by a trial's motion plan (DESIGN.md section 4).

Two models of what the muscles put on the skin (``EmgSynthConfig.model``); the recording chain
after the muscles (amplifier band, mains, DC, artefacts, streaming, seeding) is shared:

* ``noise`` (the default, and what every committed number was made with): band-shaped Gaussian
  noise under each muscle's activation, mixed by a crosstalk matrix (below).  Bit-for-bit the
  generator of earlier versions, so old results reproduce.
* ``motor_units``: per muscle a pool of motor units whose spike trains (recruitment and rate
  coding driven by the same activation) carry bipolar action potentials through a
  volume-conductor approximation, so kurtosis, spectra, crosstalk and the effects of fatigue
  and electrode shift come from physiology and geometry (``sim.emg_units``; presets
  ``motor_units``, ``motor_units_clean``, ``motor_units_artifacts``, or ``model="motor_units"``
  with any preset).  Fatigue lowers conduction velocity (median frequency falls by the same
  fraction) and raises the drive; electrode shift moves the electrodes relative to the units.

Signal model of ``noise``, per electrode ``c`` and sample ``k`` (microvolts, returned in volts)::

    x_m[k] = A_m * a_m[k] * n_m[k]                      muscle m: MVC amplitude x activation x noise
    y_c[k] = sum_m W[c, m] x_m[k] + floor_c e_c[k]      pick-up with crosstalk, amplifier noise
    raw_c  = acquisition band-pass(y_c) + mains_c + dc_c (+ artefacts)

``n_m`` is unit-variance Gaussian noise shaped by the classic surface-EMG spectrum
``|H(f)|^2 ~ f^2 / ((f^2 + f_l^2)(f^2 + f_h^2)^2)`` (Shwedyk et al. 1977; f_h 110-180 Hz per
muscle, f_l = f_h / 2: median frequency about 80-130 Hz, most energy in 20-450 Hz), then the
amplifier's 10-500 Hz band.  ``a_m`` is the muscle's activation from ``sim.emg_model`` (grasp
synergies, arm kinematics, tonic rest).  ``W`` comes from the electrode geometry (crosstalk
between neighbouring muscles, per-subject placement).  Mains interference (50 or 60 Hz with its
3rd and 5th harmonics, a parameter) and a DC offset are added after the amplifier.

Artefacts, each off unless its severity is set (a preset may set it): electrode shift (all
electrodes moved: a changed mixing, from a given session on), fatigue over a session (amplitude
up, spectrum compressed: median frequency down), motion artefacts (low-frequency transients at
movement onsets), skin-impedance drift (gain, mains, noise and baseline drift over the session),
a dead (flat) or noisy channel.

Generation streams: :class:`TrialEmgStream` produces a trial block by block (fixed internal
blocks, filter states carried over), and ``read(n)`` serves any chunk size from them, so any
chunking gives exactly the same samples as generating the whole trial at once.  All
randomness comes from ``sim.protocol.rng_for(seed, "emg", tag, subject, ...)``: the same config
and seed give the same numbers, and any trial can be generated alone.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple

import numpy as np
from scipy import signal

from intent.taxonomy import PHASE_IDS, REST_LABEL
from sim import protocol
from sim.emg_model import (MUSCLE_TABLE, MUSCLES, N_MUSCLES, Electrode, ObjectProps, SubjectPhysiology,
                           armband_montage, draw_variation, mvc_activation, object_gain, ou_process,
                           pickup_matrix, targeted_montage, trial_activation)
from sim.emg_units import (FATIGUE_CV_DROP, FATIGUE_DRIVE_RISE, MAX_EXCITATION, MotorUnitPool, UnitSignal, draw_pool,
                           spike_trains, unit_geometry)
from sim.protocol import rng_for

# Sub-stream tags of rng_for(seed, "emg", TAG, ...): what each random draw is for.
TAG_SUBJECT, TAG_SESSION, TAG_OBJECT, TAG_TRIAL, TAG_STREAM, TAG_MVC = 0, 1, 2, 3, 4, 5
TAG_POOL, TAG_SPIKES, TAG_MVC_SPIKES = 6, 7, 8  # the motor-unit model's own draws (model="motor_units")
TAG_CONTRACTION = 9  # SubjectEmg.contraction

BLOCK_SECONDS = 0.32  # internal generation block (500 samples at 1562.5 Hz)
MIN_FS, MAX_FS = 200.0, 20000.0
ACQ_BAND = (10.0, 500.0)  # Hz, amplifier band (upper edge clipped to 0.45 fs)
MONTAGES = ("auto", "targeted", "armband")
BAD_CHANNEL_MODES = ("dead", "noisy")
#: ``noise``: band-shaped Gaussian noise under each muscle's envelope, mixed by the crosstalk
#: matrix (this module's doc); ``motor_units``: sums of motor-unit action potentials seen through
#: a volume conductor (``sim.emg_units``).  Everything after the muscles (amplifier, mains,
#: artefacts, streaming) is shared.
MODELS = ("noise", "motor_units")
RATE_GRID_S = 0.01  # time step of the motor units' rate integration (activations change slower)
SPIKE_LEAD_S = 0.05  # spikes are drawn from this long before a recording starts (no start transient)


# --- configuration ------------------------------------------------------------------------------


@dataclass(frozen=True)
class EmgSynthConfig:
    """All knobs of the generator.  Use :meth:`preset` for the named configurations.

    Montage: ``targeted`` puts one electrode over each muscle of ``muscles`` (the paper's 12 by
    default; channel names are the muscle names); ``armband`` rings ``n_channels`` electrodes
    around the proximal forearm (names ``ch0``...); ``auto`` is targeted for the default muscles
    when ``n_channels`` is 12 (or ``muscles`` is given), armband otherwise.
    """

    n_channels: int = 12
    fs: float = 1562.5
    montage: str = "auto"
    model: str = "noise"  # "noise" or "motor_units" (MODELS)
    muscles: Optional[Tuple[str, ...]] = None
    # recording chain
    mains_hz: float = 60.0  # 50 or 60 (the paper's lab is in the USA); 0 turns mains off
    mains_uv: float = 4.0  # median mains amplitude per channel after common-mode rejection
    noise_floor_uv: float = 1.5  # amplifier + electrode thermal noise, RMS
    dc_offset_uv: float = 200.0  # sd of the per-channel DC offset
    crosstalk_cm: float = 2.0  # decay length of the pick-up with skin distance
    electrode_sd_cm: float = 0.5  # placement error by palpation, per electrode and axis
    # physiology and variability
    synergy_sd: float = 0.35  # log-sd of each subject's synergy weights around the population
    object_sd: float = 0.15  # log-sd of how a subject grasps one object beyond its label
    trial_sd: float = 0.16  # log-sd of a repetition's preshape/release weights (subjects vary around it)
    grip_trial_sd: float = 0.32  # the same for the grip weights (force sharing varies more between lifts)
    trial_sd_spread: float = 0.25  # subjects' trial_sd = trial_sd * exp(U(-spread, spread))
    effort_sd: float = 0.15  # log-sd of a repetition's overall effort
    fluctuation_sd: float = 0.10  # log-sd of the slow within-trial fluctuation of activations
    fluctuation_tau_s: float = 0.25
    timing_jitter_s: float = 0.03  # sd of the preshape onset around reach onset
    emd_s: Tuple[float, float] = (0.04, 0.08)  # electromechanical delay range over subjects
    # artefacts (0 = off)
    electrode_shift_cm: float = 0.0
    electrode_shift_session: int = 1  # sessions with this index and later are shifted
    fatigue: float = 0.0  # 1: median frequency -20 %, amplitude +30 % at full fatigue
    motion_artifact: float = 0.0  # 1: transients of ~150 uV at movement onsets
    impedance_drift: float = 0.0  # 1: impedance factor exp(+-0.6) over a session
    bad_channel: float = 0.0  # dead: 1 is flat; noisy: 1 adds ~30 uV noise, 10x mains, pops
    bad_channel_mode: str = "dead"
    bad_channel_name: Optional[str] = None  # None: drawn per subject
    bad_channel_session: int = 0  # sessions with this index and later have the bad channel

    def __post_init__(self) -> None:
        def fail(name: str, msg: str) -> ValueError:
            return ValueError(f"EmgSynthConfig.{name}: {msg}")

        def number(name: str, lo: Optional[float] = None, hi: Optional[float] = None) -> float:
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)) or not math.isfinite(v):
                raise fail(name, f"must be a finite number, got {v!r}")
            if (lo is not None and v < lo) or (hi is not None and v > hi):
                raise fail(name, f"must be in [{lo}, {hi}], got {v}")
            object.__setattr__(self, name, float(v))
            return float(v)

        n = self.n_channels
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or not 1 <= n <= 64:
            raise fail("n_channels", f"must be an integer 1..64, got {n!r}")
        object.__setattr__(self, "n_channels", int(n))
        fs = self.fs
        if isinstance(fs, bool) or not isinstance(fs, (int, float, np.integer, np.floating)) or not math.isfinite(fs) \
                or not MIN_FS <= fs <= MAX_FS:
            raise fail("fs", f"sampling rate must be {MIN_FS:g}..{MAX_FS:g} Hz, got {fs!r}")
        object.__setattr__(self, "fs", float(fs))
        if self.montage not in MONTAGES:
            raise fail("montage", f"must be one of {MONTAGES}, got {self.montage!r}")
        if self.model not in MODELS:
            raise fail("model", f"must be one of {MODELS}, got {self.model!r}")
        if self.muscles is not None:
            muscles = tuple(str(m) for m in self.muscles)
            unknown = [m for m in muscles if m not in MUSCLES]
            if unknown or not muscles or len(set(muscles)) != len(muscles):
                raise fail("muscles", f"must be distinct names from {MUSCLES}, got {list(self.muscles)}")
            object.__setattr__(self, "muscles", muscles)
            if self.montage == "armband":
                raise fail("muscles", "an armband montage is not placed over named muscles")
            if len(muscles) != self.n_channels:
                raise fail("n_channels", f"{self.n_channels} channels but {len(muscles)} muscles {list(muscles)}")
        elif self.montage == "targeted" and self.n_channels != N_MUSCLES:
            raise fail("n_channels", f"a targeted montage of the default muscles has {N_MUSCLES} channels, "
                       f"got {self.n_channels}; name the muscles (muscles=...) or use montage='armband'")
        mains = number("mains_hz", 0.0)
        if mains != 0.0 and not 45.0 <= mains <= 65.0:
            raise fail("mains_hz", f"must be 50 or 60 Hz (45..65), or 0 for none, got {mains:g}")
        if mains >= 0.5 * self.fs:
            raise fail("mains_hz", f"{mains:g} Hz is above the Nyquist frequency at fs={self.fs:g} Hz")
        for name in ("mains_uv", "noise_floor_uv", "dc_offset_uv", "synergy_sd", "object_sd", "trial_sd",
                     "grip_trial_sd", "trial_sd_spread", "effort_sd", "fluctuation_sd", "timing_jitter_s", "electrode_sd_cm",
                     "electrode_shift_cm", "fatigue", "motion_artifact", "impedance_drift"):
            number(name, 0.0)
        number("crosstalk_cm", 0.05, 20.0)
        number("fluctuation_tau_s", 0.01, 10.0)
        number("bad_channel", 0.0, 1.0 if self.bad_channel_mode == "dead" else None)
        emd = tuple(self.emd_s) if isinstance(self.emd_s, (tuple, list)) else None
        if emd is None or len(emd) != 2 or not all(isinstance(v, (int, float)) and 0.0 <= v <= 0.2 for v in emd) \
                or emd[0] > emd[1]:
            raise fail("emd_s", f"must be a (low, high) range in [0, 0.2] s, got {self.emd_s!r}")
        object.__setattr__(self, "emd_s", (float(emd[0]), float(emd[1])))
        for name in ("electrode_shift_session", "bad_channel_session"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
                raise fail(name, f"must be a session index >= 0, got {v!r}")
        if self.bad_channel_mode not in BAD_CHANNEL_MODES:
            raise fail("bad_channel_mode", f"must be one of {BAD_CHANNEL_MODES}, got {self.bad_channel_mode!r}")
        if self.bad_channel_name is not None and str(self.bad_channel_name) not in self.channels:
            raise fail("bad_channel_name", f"{self.bad_channel_name!r} is not a channel; channels: {list(self.channels)}")

    # -- derived ------------------------------------------------------------------------------

    @property
    def resolved_montage(self) -> str:
        if self.montage != "auto":
            return self.montage
        return "targeted" if (self.muscles is not None or self.n_channels == N_MUSCLES) else "armband"

    @property
    def recorded_muscles(self) -> Optional[Tuple[str, ...]]:
        """Muscles under the electrodes (targeted montage), else None."""
        if self.resolved_montage != "targeted":
            return None
        return self.muscles if self.muscles is not None else MUSCLES

    @property
    def channels(self) -> Tuple[str, ...]:
        rec = self.recorded_muscles
        return tuple(rec) if rec is not None else tuple(f"ch{i}" for i in range(self.n_channels))

    @property
    def block_samples(self) -> int:
        return max(8, int(round(BLOCK_SECONDS * self.fs)))

    def trial_samples(self, duration: float = protocol.TRIAL_DURATION) -> int:
        return int(round(duration * self.fs))

    def electrodes(self) -> Tuple[Electrode, ...]:
        rec = self.recorded_muscles
        return targeted_montage(rec) if rec is not None else armband_montage(self.n_channels)

    def replace(self, **changes: Any) -> "EmgSynthConfig":
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> Dict[str, Any]:
        d = dataclasses.asdict(self)
        d["emd_s"] = list(self.emd_s)
        d["muscles"] = list(self.muscles) if self.muscles is not None else None
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "EmgSynthConfig":
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"EmgSynthConfig: unknown field(s) {unknown}")
        kw = dict(d)
        if kw.get("muscles") is not None:
            kw["muscles"] = tuple(kw["muscles"])
        if "emd_s" in kw:
            kw["emd_s"] = tuple(kw["emd_s"])
        return cls(**kw)

    @classmethod
    def preset(cls, name: str, **overrides: Any) -> "EmgSynthConfig":
        """A named configuration (see ``PRESETS``), with fields overridden by keyword."""
        if name not in PRESETS:
            raise ValueError(f"unknown EMG preset {name!r}; known presets: {', '.join(PRESETS)}")
        kw = dict(PRESETS[name])
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(overrides) - known)
        if unknown:
            raise ValueError(f"EmgSynthConfig: unknown field(s) {unknown}; fields: {', '.join(sorted(known))}")
        kw.update(overrides)
        return cls(**kw)


#: The artefact-free recording of a good lab: mains, amplifier noise, crosstalk, the variability
#: of people.  ``paper`` pins the same values explicitly (the calibration target of later
#: issues: change ``default`` if you must, never ``paper``).
_PAPER: Dict[str, Any] = dict(
    n_channels=12, fs=1562.5, montage="auto", model="noise", muscles=None,
    mains_hz=60.0, mains_uv=4.0, noise_floor_uv=1.5, dc_offset_uv=200.0, crosstalk_cm=2.0, electrode_sd_cm=0.5,
    synergy_sd=0.35, object_sd=0.15, trial_sd=0.16, grip_trial_sd=0.32, trial_sd_spread=0.25, effort_sd=0.15,
    fluctuation_sd=0.10, fluctuation_tau_s=0.25, timing_jitter_s=0.03, emd_s=(0.04, 0.08),
)
PRESETS: Dict[str, Dict[str, Any]] = {
    "default": {},
    # the band-shaped noise model by name (the default's model), as "motor_units" names the other
    "noise": dict(model="noise"),
    "paper": dict(_PAPER),
    # physiology only: no mains, almost no amplifier noise, no DC offset
    "clean": dict(mains_uv=0.0, mains_hz=0.0, noise_floor_uv=0.2, dc_offset_uv=0.0),
    "electrode_shift": dict(electrode_shift_cm=1.5),
    "fatigue": dict(fatigue=1.0),
    "motion_artifacts": dict(motion_artifact=1.0),
    "impedance_drift": dict(impedance_drift=1.0),
    "dead_channel": dict(bad_channel=1.0, bad_channel_mode="dead"),
    "noisy_channel": dict(bad_channel=1.0, bad_channel_mode="noisy"),
    "artifacts": dict(electrode_shift_cm=1.0, fatigue=0.7, motion_artifact=0.7, impedance_drift=0.7),
    # the same recordings from motor units (sim.emg_units); combine with any other preset's
    # fields by overriding: EmgSynthConfig.preset("fatigue", model="motor_units")
    "motor_units": dict(model="motor_units"),
    "motor_units_clean": dict(model="motor_units", mains_uv=0.0, mains_hz=0.0, noise_floor_uv=0.2, dc_offset_uv=0.0),
    "motor_units_artifacts": dict(model="motor_units", electrode_shift_cm=1.0, fatigue=0.7, motion_artifact=0.7,
                                  impedance_drift=0.7),
}


def _check_seed(seed: Any) -> int:
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
    return int(seed)


# --- spectra ------------------------------------------------------------------------------------


def emg_shaping_sos(f_high: float, fs: float) -> np.ndarray:
    """Sections of ``H(s) = s / ((s + w_l)(s + w_h)^2)``, ``w_l = w_h / 2``, scaled so that unit
    white noise in gives unit variance out."""
    wh = 2.0 * math.pi * f_high
    wl = 0.5 * wh
    z, p, k = signal.bilinear_zpk([0.0], [-wl, -wh, -wh], 1.0, fs)
    sos = signal.zpk2sos(z, p, k)
    _, h = signal.sosfreqz(sos, worN=4096)
    power = float(np.mean(np.abs(h) ** 2))  # variance of the output for unit white input
    sos = sos.copy()
    sos[0, :3] /= math.sqrt(power)
    return sos


def acquisition_sos(fs: float) -> np.ndarray:
    """The amplifier's band (2nd-order Butterworth band-pass, 10 Hz to min(500 Hz, 0.45 fs))."""
    return signal.butter(2, [ACQ_BAND[0], min(ACQ_BAND[1], 0.45 * fs)], btype="bandpass", fs=fs, output="sos")


def median_frequency(x: np.ndarray, fs: float, band: Tuple[float, float] = (10.0, 500.0)) -> float:
    """Median frequency (Hz) of a signal's Welch spectrum within ``band``."""
    f, p = signal.welch(np.asarray(x, dtype=np.float64), fs=fs, nperseg=min(len(x), 1024))
    m = (f >= band[0]) & (f <= min(band[1], 0.5 * fs))
    c = np.cumsum(p[m])
    return float(f[m][np.searchsorted(c, 0.5 * c[-1])])


# --- fatigue and drift over a session -------------------------------------------------------------

FATIGUE_TAU_S = 900.0  # build-up over a session (about 26 min with 54 objects)
RECOVERY_TAU_S = 600.0  # recovery during the 15-min break between sessions
BREAK_S = 900.0


def fatigue_state(session_index: int, session_time: float, n_objects: int = 54) -> float:
    """Fatigue level 0..1 at ``session_time`` s into session ``session_index``."""
    level = 0.0
    length = protocol.session_duration(n_objects)
    for _ in range(int(session_index)):
        level = 1.0 - (1.0 - level) * math.exp(-length / FATIGUE_TAU_S)
        level *= math.exp(-BREAK_S / RECOVERY_TAU_S)
    return float(1.0 - (1.0 - level) * math.exp(-max(session_time, 0.0) / FATIGUE_TAU_S))


# --- a subject ----------------------------------------------------------------------------------


class SubjectEmg:
    """One synthetic subject's EMG: physiology, electrodes, recording-chain constants.

    ``subject`` is a ``sim.protocol.Subject`` or its index.  Everything is drawn from
    ``rng_for(seed, "emg", TAG_SUBJECT, subject)`` at construction.
    """

    def __init__(self, config: EmgSynthConfig, subject: Any, seed: int, n_objects: int = 54) -> None:
        if not isinstance(config, EmgSynthConfig):
            raise TypeError(f"config must be an EmgSynthConfig, got {type(config).__name__}")
        self.config = config
        self.index = int(getattr(subject, "index", subject))
        if self.index < 0:
            raise ValueError(f"subject index must be >= 0, got {self.index}")
        self.seed = _check_seed(seed)
        self.n_objects = int(n_objects)
        cfg = config
        rng = rng_for(self.seed, "emg", TAG_SUBJECT, self.index)
        self.electrodes = cfg.electrodes()
        C = len(self.electrodes)
        self.phys = SubjectPhysiology.draw(rng, C, cfg.synergy_sd, cfg.trial_sd, cfg.trial_sd_spread,
                                           cfg.electrode_sd_cm, cfg.emd_s)
        self.mains_uv = cfg.mains_uv * np.exp(rng.normal(0.0, 0.5, C))
        self.mains_phase = rng.normal(0.0, 0.3, C)  # channel phase differences of the pick-up
        self.floor_uv = cfg.noise_floor_uv * rng.uniform(0.7, 1.4, C)
        self.dc_uv = rng.normal(0.0, cfg.dc_offset_uv, C)
        self.drift_dir = rng.normal(0.0, 1.0, C)  # impedance drift direction per electrode
        self.drift_dc = rng.normal(0.0, 1.0, C)
        bad = rng.integers(C)
        self.bad_channel = (cfg.channels.index(str(cfg.bad_channel_name)) if cfg.bad_channel_name is not None
                            else int(bad))
        self._placed = tuple(e.moved(*self.phys.electrode_offsets[i]) for i, e in enumerate(self.electrodes))
        self._mixing: Dict[int, np.ndarray] = {}
        self._session_placed: Dict[int, Tuple[Electrode, ...]] = {}
        self._geometry: Dict[int, Tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self._sos: Dict[Tuple[int, float], np.ndarray] = {}
        self.acq_sos = acquisition_sos(cfg.fs)
        self.pool: Optional[MotorUnitPool] = None
        if cfg.model == "motor_units":
            self.pool = draw_pool(rng_for(self.seed, "emg", TAG_POOL, self.index), self.phys.mvc_uv)

    @property
    def channels(self) -> Tuple[str, ...]:
        return self.config.channels

    def placed_electrodes(self, session_index: int) -> Tuple[Electrode, ...]:
        """Where the electrodes are in a session: where they were put on, moved by the
        electrode-shift artefact from ``electrode_shift_session`` on."""
        s = int(session_index)
        if s not in self._session_placed:
            cfg = self.config
            placed = self._placed
            if cfg.electrode_shift_cm > 0 and s >= cfg.electrode_shift_session:
                r = rng_for(self.seed, "emg", TAG_SESSION, self.index, s)
                theta = r.uniform(0.0, 2.0 * math.pi)
                du, dv = cfg.electrode_shift_cm * math.cos(theta), cfg.electrode_shift_cm * math.sin(theta)
                jitter = r.normal(0.0, 0.2 * cfg.electrode_shift_cm, size=(len(placed), 2))
                placed = tuple(e.moved(du + j[0], dv + j[1]) for e, j in zip(placed, jitter))
            self._session_placed[s] = placed
        return self._session_placed[s]

    def mixing(self, session_index: int) -> np.ndarray:
        """``W`` (channels x muscles) of the noise model for a session's electrode placement."""
        s = int(session_index)
        if s not in self._mixing:
            self._mixing[s] = pickup_matrix(self.placed_electrodes(s), self.config.crosstalk_cm)
        return self._mixing[s]

    def unit_geometry(self, session_index: int) -> Tuple[np.ndarray, np.ndarray, np.ndarray]:
        """What each electrode sees of each motor unit in a session (``sim.emg_units.unit_geometry``:
        amplitude, spatial width, distance; ``(channels, units)``); motor-unit model only."""
        if self.pool is None:
            raise RuntimeError(f"the {self.config.model!r} model has no motor units")
        s = int(session_index)
        if s not in self._geometry:
            self._geometry[s] = unit_geometry(self.pool, self.placed_electrodes(s))
        return self._geometry[s]

    def unit_signal(self, t_grid: np.ndarray, activation: np.ndarray, rng: np.random.Generator,
                    session_index: int, fatigue_level: float = 0.0) -> UnitSignal:
        """The motor units' signal for an activation ``(len(t_grid), N_MUSCLES)`` (fractions of
        MVC) on a uniform grid starting at or before 0 s, with spikes drawn from ``rng``.  The
        pool's excitation is its drive map of the activation; fatigue (``fatigue_level`` 0..1, x
        each muscle's weight) raises that drive and slows conduction (``sim.emg_units``)."""
        pool = self.pool
        w = np.array([mu.fatigue_weight for mu in MUSCLE_TABLE])
        excitation = np.clip(pool.excitation(activation) * (1.0 + FATIGUE_DRIVE_RISE * fatigue_level * w),
                             0.0, MAX_EXCITATION)
        cv_scale = 1.0 - FATIGUE_CV_DROP * fatigue_level * w
        top = excitation.max(axis=0)
        units = np.flatnonzero(pool.threshold <= top[pool.muscle])
        times, who = spike_trains(pool, t_grid, excitation, rng, units)
        return UnitSignal(pool, self.unit_geometry(session_index), self.config.fs, cv_scale, times, who, units)

    def shaping_sos(self, muscle: int, scale: float = 1.0) -> np.ndarray:
        key = (muscle, round(float(scale), 4))
        if key not in self._sos:
            self._sos[key] = emg_shaping_sos(self.phys.f_high[muscle] * key[1], self.config.fs)
        return self._sos[key]

    def impedance(self, session_index: int, session_time: float) -> np.ndarray:
        """Per-channel skin-impedance factor (1 = as at the start)."""
        sev = self.config.impedance_drift
        if sev <= 0:
            return np.ones(len(self.electrodes))
        t = session_time + session_index * (protocol.session_duration(self.n_objects) + BREAK_S)
        return np.exp(sev * 0.6 * self.drift_dir * (1.0 - math.exp(-t / 1200.0)))

    # -- recordings -------------------------------------------------------------------------

    def trial(self, motion: Any, obj: Any, session: str, trial: int, session_time: float = 0.0,
              label: Optional[int] = None) -> "TrialEmgStream":
        """A stream of one trial's EMG.  ``motion``: a ``sim.motion.TrialMotion``; ``obj``: an
        ``ObjectSpec`` or :class:`~sim.emg_model.ObjectProps`; ``session_time``: seconds since the
        session started at this trial's cue (drives fatigue and drift)."""
        return TrialEmgStream(self, motion, obj, session, trial, session_time, label)

    def contraction(self, activation: Any, key: int = 0, fatigue_level: float = 0.0) -> np.ndarray:
        """EMG (volts, ``(samples, channels)``) of any activation ``(samples, N_MUSCLES)`` given on
        the sample grid (fractions of MVC): session-0 electrodes, no artefacts, the subject's
        recording chain; ``key`` selects the random draws (same key, same numbers);
        ``fatigue_level`` (0..1: the fatigue state, ``config.fatigue`` x ``fatigue_state``) acts as
        in a trial.  For sweeps of contraction levels (``envs.emg_physiology``)."""
        cfg = self.config
        act = _check_activation(activation, cfg.fs)
        if isinstance(key, bool) or not isinstance(key, (int, np.integer)) or key < 0:
            raise ValueError(f"key must be a non-negative integer, got {key!r}")
        if isinstance(fatigue_level, bool) or not isinstance(fatigue_level, (int, float, np.floating)) \
                or not 0.0 <= fatigue_level <= 1.0:
            raise ValueError(f"fatigue_level must be in [0, 1], got {fatigue_level!r}")
        fat = float(fatigue_level)
        rng = rng_for(self.seed, "emg", TAG_CONTRACTION, self.index, int(key), 0)
        if cfg.model == "motor_units":
            spikes = rng_for(self.seed, "emg", TAG_CONTRACTION, self.index, int(key), 1)
            return _render_units(self, act, rng, spikes, fat)
        return _render(self, act, rng, session_index=0, fatigue_level=fat)

    def mvc_recordings(self, seconds: float = 4.6) -> List[Tuple[str, np.ndarray]]:
        """The MVC test: one recording per muscle (isometric maximal contraction of that muscle,
        neighbours co-contracting), with the session-0 electrode placement and no artefacts.
        Returns ``[(muscle name, emg (samples, channels) in volts), ...]``."""
        out = []
        cfg = self.config
        tested = cfg.recorded_muscles or MUSCLES
        for name in tested:
            m = MUSCLES.index(name)
            rng = rng_for(self.seed, "emg", TAG_MVC, self.index, m)
            act = mvc_activation(self.phys, m, cfg.fs, seconds, rng)
            if cfg.model == "motor_units":
                spikes = rng_for(self.seed, "emg", TAG_MVC_SPIKES, self.index, m)
                out.append((name, _render_units(self, act, rng, spikes)))
            else:
                out.append((name, _render(self, act, rng, session_index=0)))
        return out


def _check_activation(act: Any, fs: float) -> np.ndarray:
    a = np.asarray(act, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != N_MUSCLES or len(a) < 2:
        raise ValueError(f"activation must be (samples >= 2, {N_MUSCLES} muscles), got shape {a.shape}")
    if not np.all(np.isfinite(a)) or a.min() < 0.0 or a.max() > 1.0:
        raise ValueError("activation must be finite fractions of MVC in [0, 1]")
    return a


def _render(subj: SubjectEmg, act: np.ndarray, rng: np.random.Generator, session_index: int,
            fatigue_level: float = 0.0) -> np.ndarray:
    """Whole-recording synthesis (MVC tests, contractions): the same chain as a trial without
    artefacts; ``fatigue_level`` (0..1, a state) as in a trial."""
    cfg = subj.config
    n = len(act)
    src = np.empty((n, N_MUSCLES))
    white = rng.standard_normal((n + int(0.1 * cfg.fs), N_MUSCLES))
    w = np.array([mu.fatigue_weight for mu in MUSCLE_TABLE])
    spec = 1.0 - 0.20 * fatigue_level * w
    for m in range(N_MUSCLES):
        sos = subj.shaping_sos(m) if fatigue_level == 0.0 else subj.shaping_sos(m, spec[m])
        src[:, m] = signal.sosfilt(sos, white[:, m])[-n:]
    amp = subj.phys.mvc_uv if fatigue_level == 0.0 else subj.phys.mvc_uv * (1.0 + 0.30 * fatigue_level * w)
    x = src * (act * amp)
    y = x @ subj.mixing(session_index).T
    y = y + subj.floor_uv * rng.standard_normal(y.shape)
    y = signal.sosfilt(subj.acq_sos, y, axis=0)
    t = np.arange(n) / cfg.fs
    y += _mains(cfg, subj.mains_uv, subj.mains_phase + rng.uniform(0, 2 * math.pi), t)
    y += subj.dc_uv
    return y * 1e-6


def on_rate_grid(t: np.ndarray, act: np.ndarray, end_s: float) -> Tuple[np.ndarray, np.ndarray]:
    """The activation ``act`` (on times ``t``) resampled on the motor units' rate grid, from
    ``SPIKE_LEAD_S`` before 0 to ``end_s`` (held constant outside ``t``)."""
    n = int(math.ceil((end_s + SPIKE_LEAD_S) / RATE_GRID_S)) + 2
    grid = -SPIKE_LEAD_S + RATE_GRID_S * np.arange(n)
    return grid, np.stack([np.interp(grid, t, act[:, m]) for m in range(act.shape[1])], axis=1)


def _render_units(subj: SubjectEmg, act: np.ndarray, rng: np.random.Generator,
                  spikes: np.random.Generator, fatigue_level: float = 0.0) -> np.ndarray:
    """Whole-recording synthesis from motor units (MVC tests, contractions): session 0, no
    artefacts; ``fatigue_level`` (0..1) as in a trial."""
    cfg = subj.config
    n = len(act)
    t = np.arange(n) / cfg.fs
    grid, act_grid = on_rate_grid(t, act, n / cfg.fs)
    sig = subj.unit_signal(grid, act_grid, spikes, 0, fatigue_level)
    y = sig.block(0, n)
    y = y + subj.floor_uv * rng.standard_normal(y.shape)
    y = signal.sosfilt(subj.acq_sos, y, axis=0)
    y += _mains(cfg, subj.mains_uv, subj.mains_phase + rng.uniform(0, 2 * math.pi), t)
    y += subj.dc_uv
    return y * 1e-6


def _mains(cfg: EmgSynthConfig, amp: np.ndarray, phase: np.ndarray, t: np.ndarray) -> np.ndarray:
    if cfg.mains_hz <= 0 or not np.any(amp > 0):
        return np.zeros((len(t), len(amp)))
    out = np.zeros((len(t), len(amp)))
    for h, rel in ((1, 1.0), (3, 0.3), (5, 0.1)):
        f = h * cfg.mains_hz
        if f >= 0.45 * cfg.fs:
            break
        out += rel * amp * np.sin(2 * math.pi * f * t[:, None] + h * phase[None, :])
    return out


# --- a trial ------------------------------------------------------------------------------------


@dataclass
class SynthTrial:
    """One generated trial: raw EMG (volts) and its per-sample ground truth."""

    emg: np.ndarray  # (samples, channels)
    fs: float
    channels: Tuple[str, ...]
    label: np.ndarray  # (samples,) grasp label, 0 = rest
    phase: np.ndarray  # (samples,) phase ids
    grasp: int
    events: Dict[str, float] = field(default_factory=dict)
    info: Dict[str, Any] = field(default_factory=dict)


class TrialEmgStream:
    """One trial's EMG, generated in fixed internal blocks; ``read(n)`` returns the next ``n``
    samples (volts, ``(n, channels)``) whatever the chunking.  Activations, artefact waveforms
    and all per-trial draws are made at construction; the noise is drawn block by block."""

    def __init__(self, subj: SubjectEmg, motion: Any, obj: Any, session: str, trial: int,
                 session_time: float = 0.0, label: Optional[int] = None) -> None:
        cfg = subj.config
        self.subject = subj
        self.config = cfg
        self.session = protocol.check_session(session)
        self.session_index = protocol.session_index(session)
        if isinstance(trial, bool) or not isinstance(trial, (int, np.integer)) or not 0 <= trial < protocol.TRIALS_PER_OBJECT:
            raise ValueError(f"trial must be 0..{protocol.TRIALS_PER_OBJECT - 1}, got {trial!r}")
        self.trial = int(trial)
        props = obj if isinstance(obj, ObjectProps) else ObjectProps.of(obj)
        if label is not None:
            props = dataclasses.replace(props, label=int(label))
        if not 1 <= props.label <= 13:
            raise ValueError(f"object {props.index}: grasp label must be 1..13, got {props.label}")
        self.obj = props
        self.session_time = float(session_time)
        dt = float(motion.dt)
        n_motion = len(motion.phase)
        self.fs = cfg.fs
        self.n_samples = int(round(n_motion * dt * cfg.fs))
        key = (subj.index, self.session_index, props.index, self.trial)
        rng = rng_for(subj.seed, "emg", TAG_TRIAL, *key)
        ogain = object_gain(rng_for(subj.seed, "emg", TAG_OBJECT, subj.index, props.index), cfg.object_sd)
        var = draw_variation(rng, n_motion, dt, subj.phys.trial_sd, cfg.effort_sd, cfg.fluctuation_sd,
                             cfg.fluctuation_tau_s, cfg.timing_jitter_s,
                             subj.phys.trial_sd * cfg.grip_trial_sd / max(cfg.trial_sd, 1e-12))
        act_m, t_m = trial_activation(subj.phys, props, ogain, var, motion, protocol.SHOULDER_POS)
        t = np.arange(self.n_samples) / cfg.fs
        B = cfg.block_samples
        self._n_blocks = -(-self.n_samples // B)
        n_pad = self._n_blocks * B
        self._act = None
        if cfg.model == "noise":
            tp = np.arange(n_pad) / cfg.fs
            self._act = np.empty((n_pad, N_MUSCLES))
            for m in range(N_MUSCLES):
                self._act[:, m] = np.interp(tp, t_m, act_m[:, m])
        # ground truth per EMG sample
        idx = np.minimum((t / dt).astype(np.int64), n_motion - 1)
        self.phase = np.asarray(motion.phase)[idx].astype(np.int16)
        self.label = np.where(self.phase == PHASE_IDS["rest"], REST_LABEL, props.label).astype(np.int16)
        self.events = {k: float(v) for k, v in motion.events.items()}
        # fatigue: amplitude up, spectrum compressed
        fat = cfg.fatigue * fatigue_state(self.session_index, self.session_time, subj.n_objects)
        w = np.array([mu.fatigue_weight for mu in MUSCLE_TABLE])
        self.fatigue_level = float(fat)
        self._spec_scale = 1.0 - 0.20 * fat * w
        self._amp = subj.phys.mvc_uv * (1.0 + 0.30 * fat * w)
        # electrodes and the recording chain
        self._W = subj.mixing(self.session_index)
        z = subj.impedance(self.session_index, self.session_time)
        self._gain = z ** -0.25
        self._floor = subj.floor_uv * np.sqrt(z)
        self._mains_amp = subj.mains_uv * z * float(np.exp(rng.normal(0.0, 0.2)))
        self._mains_phase = subj.mains_phase + rng.uniform(0.0, 2.0 * math.pi)
        C = len(subj.electrodes)
        self._dc = subj.dc_uv + rng.normal(0.0, 1.0, C) * (0.05 * cfg.dc_offset_uv)
        if cfg.impedance_drift > 0:
            self._dc = self._dc + cfg.impedance_drift * 100.0 * subj.drift_dc * (z - 1.0)
        self._low = self._low_frequency(rng, motion, n_pad, C)  # artefacts before the amplifier
        self._bad = None
        if cfg.bad_channel > 0 and self.session_index >= cfg.bad_channel_session:
            self._bad = subj.bad_channel
        # streaming state
        self._rng = rng_for(subj.seed, "emg", TAG_STREAM, *key)
        self._units: Optional[UnitSignal] = None
        if cfg.model == "noise":
            self._src_sos = [subj.shaping_sos(m, self._spec_scale[m]) for m in range(N_MUSCLES)]
            warm = self._rng.standard_normal((int(0.1 * cfg.fs), N_MUSCLES))
            self._src_zi = [signal.sosfilt(sos, warm[:, m], zi=np.zeros((len(sos), 2)))[1]
                            for m, sos in enumerate(self._src_sos)]
        else:
            grid, act_grid = on_rate_grid(t_m, act_m, n_pad / cfg.fs)
            self._units = subj.unit_signal(grid, act_grid, rng_for(subj.seed, "emg", TAG_SPIKES, *key),
                                           self.session_index, fat)
        self._acq_zi = np.zeros((len(subj.acq_sos), 2, C))
        self._block = 0
        self._buf = np.zeros((0, C))
        self._pos = 0
        self.info = {
            "subject": subj.index, "session": self.session, "object_index": props.index, "trial": self.trial,
            "grasp": props.label, "session_time_s": self.session_time, "fatigue_level": self.fatigue_level,
            "emd_s": subj.phys.emd_s, "bad_channel": (cfg.channels[self._bad] if self._bad is not None else None),
            "model": cfg.model,
        }

    # -- artefact waveforms ------------------------------------------------------------------

    def _low_frequency(self, rng: np.random.Generator, motion: Any, n: int, C: int) -> Optional[np.ndarray]:
        cfg = self.config
        out = None
        t = np.arange(n) / cfg.fs
        if cfg.motion_artifact > 0:
            out = np.zeros((n, C))
            for name in ("reach_onset", "lift_onset", "placed", "withdraw_onset", "rest_onset"):
                if name not in motion.events:
                    continue
                t0 = float(motion.events[name]) + rng.uniform(0.0, 0.03)
                f = rng.uniform(2.0, 12.0, C)
                tau = rng.uniform(0.04, 0.15, C)
                amp = cfg.motion_artifact * 150.0 * rng.standard_normal(C)
                s = np.clip(t - t0, 0.0, None)
                on = t >= t0
                out += on[:, None] * amp * np.sin(2 * math.pi * f * s[:, None]) * np.exp(-s[:, None] / tau)
        if cfg.impedance_drift > 0:
            # baseline wander of the electrode-skin interface (sub-hertz), larger at higher impedance
            z = self.subject.impedance(self.session_index, self.session_time)
            k = max(1, int(cfg.fs * 0.01))
            coarse = ou_process(rng, n // k + 2, C, k / cfg.fs, 1.0, 1.0)
            wander = np.empty((n, C))
            tc = np.arange(len(coarse)) * k / cfg.fs
            for c in range(C):
                wander[:, c] = np.interp(t, tc, coarse[:, c])
            wander *= cfg.impedance_drift * 15.0 * z
            out = wander if out is None else out + wander
        return out

    # -- generation -------------------------------------------------------------------------

    @property
    def channels(self) -> Tuple[str, ...]:
        return self.config.channels

    @property
    def remaining(self) -> int:
        return self.n_samples - self._pos

    def _next_block(self) -> np.ndarray:
        cfg, subj = self.config, self.subject
        B = cfg.block_samples
        s0 = self._block * B
        g = self._rng
        if self._units is None:
            white = g.standard_normal((B, N_MUSCLES))
        floor = g.standard_normal((B, len(subj.electrodes)))
        bad_noise = g.standard_normal(B)
        bad_pops = g.random(B)
        if self._units is None:
            src = np.empty((B, N_MUSCLES))
            for m, sos in enumerate(self._src_sos):
                src[:, m], self._src_zi[m] = signal.sosfilt(sos, white[:, m], zi=self._src_zi[m])
            x = src * (self._act[s0:s0 + B] * self._amp)
            muscles = x @ self._W.T
        else:
            muscles = self._units.block(s0, B)
        y = muscles * self._gain + floor * self._floor
        if self._low is not None:
            y = y + self._low[s0:s0 + B]
        y, self._acq_zi = signal.sosfilt(subj.acq_sos, y, axis=0, zi=self._acq_zi)
        t = (s0 + np.arange(B)) / cfg.fs
        y = y + _mains(cfg, self._mains_amp, self._mains_phase, t) + self._dc
        if self._bad is not None:
            c = self._bad
            sev = cfg.bad_channel
            if cfg.bad_channel_mode == "dead":
                y[:, c] = 0.0 if sev >= 1.0 else y[:, c] * (1.0 - sev)
            else:
                extra = sev * 30.0 * bad_noise + 9.0 * sev * _mains(cfg, self._mains_amp[c:c + 1],
                                                                      self._mains_phase[c:c + 1], t)[:, 0]
                pops = (bad_pops < 0.002 * sev) * sev * 500.0 * np.sign(bad_noise)
                y[:, c] = y[:, c] + extra + pops
        self._block += 1
        return y * 1e-6

    def read(self, n: Optional[int] = None) -> np.ndarray:
        """The next ``n`` samples (all remaining when ``None``), ``(n, channels)`` in volts."""
        if n is None:
            n = self.remaining
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 0:
            raise ValueError(f"read(n): n must be a non-negative integer, got {n!r}")
        n = min(int(n), self.remaining)
        parts = [self._buf]
        have = len(self._buf)
        while have < n:
            blk = self._next_block()
            parts.append(blk)
            have += len(blk)
        data = np.concatenate(parts) if len(parts) > 1 else self._buf
        out, self._buf = data[:n], data[n:]
        self._pos += n
        return out

    def chunks(self, size: int):
        """Iterate over the trial in chunks of ``size`` samples (the last may be shorter)."""
        if isinstance(size, bool) or not isinstance(size, (int, np.integer)) or size < 1:
            raise ValueError(f"chunk size must be a positive integer, got {size!r}")
        while self.remaining:
            yield self.read(size)

    def result(self) -> SynthTrial:
        """Generate everything not read yet and return the whole trial (only from the start)."""
        if self._pos != 0:
            raise RuntimeError("result() needs a fresh stream; this one has been read from")
        emg = self.read()
        return SynthTrial(emg, self.fs, self.channels, self.label, self.phase, self.obj.label, self.events,
                          dict(self.info))


def synthesize_trial(subj: SubjectEmg, setup: Any, session_time: float = 0.0) -> SynthTrial:
    """The whole EMG of a ``sim.trial.TrialSetup`` (its motion, object, session and trial)."""
    if int(setup.subject) != subj.index or int(setup.seed) != subj.seed:
        raise ValueError(f"setup is for subject {setup.subject} seed {setup.seed}, the EMG model for subject "
                         f"{subj.index} seed {subj.seed}")
    return subj.trial(setup.motion, setup.spec, setup.session, setup.trial, session_time).result()
