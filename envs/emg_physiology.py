"""The synthetic EMG's physiology measured with ``intent.emg.stats``: sweeps of constant
contraction levels with a known activation, a fatigue sweep, and the electrode geometry a
recording's channels were made with.  Glue between the generator (``sim``) and the statistics
(``intent``), hence here.

``level_sweep`` holds every muscle at one activation per recording (a co-contraction: every
channel sees its own muscle and its neighbours at the same level) for ``seconds``; the
statistics of a recording skip its first ``SETTLE_S`` (rate integration starting up).
"""

from __future__ import annotations

from typing import Any, Dict, List, Optional, Sequence

import numpy as np

from intent.emg import stats
from sim.emg import EmgSynthConfig, SubjectEmg
from sim.emg_model import MUSCLE_TABLE, MUSCLES, N_MUSCLES, SEGMENT_CIRCUMFERENCE, armband_montage, targeted_montage
from sim.emg_units import FATIGUE_CV_DROP

LEVELS = (0.02, 0.05, 0.10, 0.15, 0.20, 0.30, 0.40, 0.60, 0.80, 1.00)
FATIGUE_LEVELS = (0.0, 0.25, 0.5, 0.75, 1.0)
SETTLE_S = 0.1
FOREARM = ("EI", "EDC", "FDS", "BRD", "ECR", "ECU", "FCU")


def montage_distances(channels: Sequence[str]) -> Optional[np.ndarray]:
    """Skin distances (cm; inf across segments) of the simulator's nominal electrode positions
    for these channel names: the targeted montage (muscle names) or the armband (``ch0``...);
    None for other names."""
    chans = list(channels)
    if all(c in MUSCLES for c in chans):
        el = targeted_montage(chans)
    elif chans == [f"ch{i}" for i in range(len(chans))]:
        el = armband_montage(len(chans))
    else:
        return None
    return stats.skin_distances([(e.segment, e.u, e.v) for e in el], SEGMENT_CIRCUMFERENCE)


def subject_distances(model: SubjectEmg, session_index: int = 0) -> np.ndarray:
    """Skin distances between a synthetic subject's electrodes as placed in a session."""
    el = model.placed_electrodes(session_index)
    return stats.skin_distances([(e.segment, e.u, e.v) for e in el], SEGMENT_CIRCUMFERENCE)


def _constant(level: float, n: int) -> np.ndarray:
    return np.full((n, N_MUSCLES), float(level))


def level_sweep(config: EmgSynthConfig, seed: int, subjects: Sequence[int] = (0,), levels: Sequence[float] = LEVELS,
                seconds: float = 2.0, fatigue_level: float = 0.0, mains: Any = None) -> Dict[str, Any]:
    """Statistics of constant co-contractions at each level, per subject and channel:
    ``{"levels", "channels", "kurtosis", "median_frequency_hz", "rms_uv"}`` (arrays
    ``(subjects, levels, channels)``), ``"correlations"`` (per subject and level, the channel
    correlation matrix) and ``"distances"`` (per subject, as placed).  ``mains``: notch the mains
    lines (``intent.emg.stats.bandpass``)."""
    if not levels or any(not 0.0 < float(v) <= 1.0 for v in levels):
        raise ValueError(f"levels must be fractions of MVC in (0, 1], got {list(levels)}")
    if seconds <= SETTLE_S + 0.2:
        raise ValueError(f"seconds must exceed {SETTLE_S + 0.2:g}, got {seconds}")
    n = int(round(seconds * config.fs))
    skip = int(round(SETTLE_S * config.fs))
    C = config.n_channels
    shape = (len(subjects), len(levels), C)
    kurt, mdf, rms = np.empty(shape), np.empty(shape), np.empty(shape)
    corrs: List[List[np.ndarray]] = []
    dists = []
    for i, s in enumerate(subjects):
        model = SubjectEmg(config, int(s), seed)
        dists.append(subject_distances(model))
        corrs.append([])
        for j, level in enumerate(levels):
            x = model.contraction(_constant(level, n), key=j, fatigue_level=fatigue_level)[skip:] * 1e6
            y = stats.bandpass(x, config.fs, mains=mains)
            kurt[i, j] = stats.excess_kurtosis(y)
            mdf[i, j] = stats.median_frequency(y, config.fs)
            rms[i, j] = np.sqrt(np.mean(y * y, axis=0))
            corrs[i].append(stats.correlation(y))
    return {"levels": list(map(float, levels)), "channels": list(config.channels), "kurtosis": kurt,
            "median_frequency_hz": mdf, "rms_uv": rms, "correlations": corrs, "distances": dists,
            "subjects": [int(s) for s in subjects], "seconds": float(seconds), "fatigue_level": float(fatigue_level)}


def fatigue_sweep(config: EmgSynthConfig, seed: int, subjects: Sequence[int] = (0,), level: float = 0.3,
                  fatigue_levels: Sequence[float] = FATIGUE_LEVELS, seconds: float = 2.0,
                  mains: Any = None) -> Dict[str, Any]:
    """Median frequency of constant contractions at ``level`` for each fatigue state, per subject
    and channel, next to the fall the model derives from conduction velocity for the motor-unit
    model (``1 - FATIGUE_CV_DROP x fatigue x muscle weight``; the noise model compresses its
    spectrum by the same factor)."""
    n = int(round(seconds * config.fs))
    skip = int(round(SETTLE_S * config.fs))
    out = np.empty((len(subjects), len(fatigue_levels), config.n_channels))
    for i, s in enumerate(subjects):
        model = SubjectEmg(config, int(s), seed)
        for j, f in enumerate(fatigue_levels):
            x = model.contraction(_constant(level, n), key=0, fatigue_level=float(f))[skip:] * 1e6
            out[i, j] = stats.median_frequency(stats.bandpass(x, config.fs, mains=mains), config.fs)
    w = np.array([MUSCLE_TABLE[MUSCLES.index(c)].fatigue_weight if c in MUSCLES else 1.0 for c in config.channels])
    predicted = np.array([1.0 - FATIGUE_CV_DROP * float(f) * w for f in fatigue_levels])
    return {"fatigue_levels": list(map(float, fatigue_levels)), "level": float(level),
            "channels": list(config.channels),
            "median_frequency_hz": out, "predicted_ratio": predicted, "subjects": [int(s) for s in subjects]}


def summarize_sweep(sweep: Dict[str, Any], channels: Optional[Sequence[str]] = None) -> Dict[str, Any]:
    """Medians over subjects and the chosen channels (default: all) per level, the amplitude's
    log-log slope against activation, and |r| against distance pooled over levels."""
    chans = list(sweep["channels"])
    idx = [chans.index(c) for c in (channels or chans)]
    lv = np.asarray(sweep["levels"])
    k = sweep["kurtosis"][:, :, idx]
    f = sweep["median_frequency_hz"][:, :, idx]
    r = sweep["rms_uv"][:, :, idx]
    act = np.broadcast_to(lv[None, :, None], r.shape)
    ds, rs = [], []
    for mats, d in zip(sweep["correlations"], sweep["distances"]):
        iu = np.triu_indices(len(d), 1)
        for m in mats:  # each subject's pairs with that subject's own electrode distances
            ds.append(d[iu])
            rs.append(m[iu])
    pooled = stats.correlation_vs_distance_pairs(np.concatenate(ds), np.concatenate(rs))
    return {
        "levels": lv.tolist(),
        "kurtosis_median": np.nanmedian(k, axis=(0, 2)).tolist(),
        "median_frequency_hz_median": np.nanmedian(f, axis=(0, 2)).tolist(),
        "rms_uv_median": np.nanmedian(r, axis=(0, 2)).tolist(),
        "amplitude_vs_activation": stats.amplitude_vs_activation(act, r),
        "correlation_vs_distance": pooled,
    }
