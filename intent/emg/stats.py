"""Statistics of surface-EMG recordings that tell physiological signals from shaped noise.

The same code runs on synthetic and on imported recordings (``intent.emg.dataset``); it uses
nothing but the recordings (and, where given, electrode positions and known activations).
Every statistic is computed on the signal band-passed to 20-450 Hz (zero-phase, 4th-order
Butterworth; the upper edge clipped to 0.45 fs), mean removed:

* **median frequency** (Hz) per channel: the frequency that halves the Welch power in the band.
  Surface EMG of forearm muscles: about 60-120 Hz (Merletti and Parker 2004, *Electromyography:
  Physiology, Engineering, and Noninvasive Applications*, Wiley-IEEE); it falls with fatigue in
  proportion to the fall of muscle-fibre conduction velocity (Lindstrom and Magnusson 1977,
  Proc IEEE 65:653; Arendt-Nielsen and Mills 1985, EEG Clin Neurophysiol 60:130).
* **excess kurtosis** per channel (0 for a Gaussian; of the whole phase, and ``window_kurtosis``:
  the median over its 250 ms windows, which a changing amplitude or an isolated movement
  transient inflates less): surface EMG is super-Gaussian at low
  contraction levels, where few motor units fire, and approaches Gaussian as more are recruited
  (Nazarpour, Al-Timemy, Bugmann and Jackson 2013, Brain Res Bull 90:88; Clancy and Hogan 1999,
  IEEE TBME 46:730).  Measured on windows of nearly constant level (``window_stats``), binned by
  the level (window RMS over the channel's MVC RMS: ``kurtosis_vs_level``).
* **amplitude vs activation**: RMS against the known activation (synthetic recordings) or the
  MVC-normalised level, with the log-log slope (``amplitude_vs_activation``).
* **inter-channel correlation vs electrode distance**: |Pearson r| of every channel pair against
  the skin distance of the electrodes (``correlation_vs_distance``); crosstalk falls with
  distance (De Luca and Merletti 1988, EEG Clin Neurophysiol 69:568; Mogk and Keir 2003,
  J Electromyogr Kinesiol 13:63).

Mains interference (``mains=``): real recordings carry 50 or 60 Hz and its harmonics, often
more power than a weak contraction (a sinusoid has excess kurtosis -1.5 and pins the median
frequency at its own).  ``mains=50`` / ``60`` removes the fundamental and its harmonics within
the band by zero-phase notch filters after the band-pass (2 Hz wide each: the 9 harmonics of
50 Hz in 20-450 Hz take 7 % of a flat spectrum's power); ``"auto"`` first finds which of the two
a recording carries (``detect_mains``), per recording.  Off by default (``None``).

Phases: the recording's ``phase`` array where it has one (rest, reach, grasp, return), else the
label (``rest`` where 0, ``hold`` elsewhere: held-gesture data sets).
"""

from __future__ import annotations

import math
from typing import Any, Dict, List, Mapping, Optional, Sequence, Tuple

import numpy as np
from scipy import signal, stats

from intent.taxonomy import PHASES

BAND = (20.0, 450.0)
WINDOW_S = 0.25  # windows for kurtosis vs level
LEVEL_BINS = (0.0, 0.05, 0.10, 0.20, 0.40, 0.60, 1.01)  # fractions of MVC
DISTANCE_BINS_CM = (0.0, 2.0, 4.0, 6.0, 9.0, 13.0, 30.0)
MIN_PHASE_S = 0.1  # phases shorter than this (in one recording) get no statistics
MAINS_HZ = (50.0, 60.0)
NOTCH_WIDTH_HZ = 2.0  # -3 dB width of every notch (constant: higher harmonics get no wider notches)
MAINS_PEAK_RATIO = 5.0  # detect_mains: a line this many times its neighbourhood's median power


def _check(x: np.ndarray, fs: float) -> np.ndarray:
    x = np.asarray(x, dtype=np.float64)
    if x.ndim == 1:
        x = x[:, None]
    if x.ndim != 2 or x.shape[0] < 2:
        raise ValueError(f"EMG must be (samples, channels) with at least 2 samples, got shape {x.shape}")
    if not (isinstance(fs, (int, float, np.floating)) and math.isfinite(fs) and fs > 2 * BAND[0]):
        raise ValueError(f"sampling rate must be a number above {2 * BAND[0]:g} Hz, got {fs!r}")
    return x


def bandpass(x: np.ndarray, fs: float, band: Tuple[float, float] = BAND, mains: Any = None) -> np.ndarray:
    """Zero-phase 4th-order band-pass (upper edge clipped to 0.45 fs), mean removed first; with
    ``mains`` (50, 60 or "auto": module doc) the mains lines in the band notched out after it."""
    x = _check(x, fs)
    hi = min(band[1], 0.45 * fs)
    sos = signal.butter(4, [band[0], hi], btype="bandpass", fs=fs, output="sos")
    pad = min(3 * 13, x.shape[0] - 1)
    y = signal.sosfiltfilt(sos, x - x.mean(axis=0), axis=0, padlen=pad)
    f0 = check_mains(mains)
    if f0 == "auto":
        f0 = detect_mains(x, fs)
    return remove_mains(y, fs, f0, (band[0], hi)) if f0 else y


def check_mains(mains: Any) -> Any:
    """``None``, ``"auto"``, 50.0 or 60.0; anything else is refused by name."""
    if mains is None or mains == "auto":
        return mains
    try:
        f0 = float(mains)
    except (TypeError, ValueError):
        f0 = math.nan
    if f0 not in MAINS_HZ:
        raise ValueError(f"mains must be 50, 60, 'auto' or None (no notch), got {mains!r}")
    return f0


def remove_mains(y: np.ndarray, fs: float, mains_hz: float, band: Tuple[float, float] = BAND) -> np.ndarray:
    """``y`` with zero-phase notches (``NOTCH_WIDTH_HZ`` wide) at ``mains_hz`` and its harmonics within ``band``."""
    y = np.asarray(y, dtype=np.float64)
    k = 1
    while k * mains_hz <= min(band[1], 0.45 * fs):
        if k * mains_hz >= band[0]:
            b, a = signal.iirnotch(k * mains_hz, k * mains_hz / NOTCH_WIDTH_HZ, fs=fs)
            y = signal.filtfilt(b, a, y, axis=0, padlen=min(3 * max(len(a), len(b)), len(y) - 1))
        k += 1
    return y


def detect_mains(x: np.ndarray, fs: float) -> Optional[float]:
    """50.0 or 60.0: the mains frequency whose line (the strongest of the fundamental and its 2nd
    and 3rd harmonics: 50/100/150 and 60/120/180 Hz share none) stands out most over its
    neighbourhood in the channels' summed Welch spectrum (1 Hz bins); None if neither reaches
    ``MAINS_PEAK_RATIO`` times its neighbourhood's median power."""
    x = _check(x, fs)
    if len(x) < int(fs):
        return None
    f, p = signal.welch(x - x.mean(axis=0), fs=fs, nperseg=int(fs), axis=0)
    p = p.sum(axis=1)
    best, best_ratio = None, MAINS_PEAK_RATIO
    for f0 in MAINS_HZ:
        ratios = []
        for h in (f0, 2 * f0, 3 * f0):
            if h > 0.45 * fs:
                break
            line = np.abs(f - h) <= 1.0
            near = (np.abs(f - h) > 2.0) & (np.abs(f - h) <= 8.0)
            ref = np.median(p[near]) if near.any() else 0.0
            if ref > 0:
                ratios.append(p[line].max() / ref)
        ratio = max(ratios, default=0.0)
        if ratio > best_ratio:
            best, best_ratio = f0, ratio
    return best


def median_frequency(x: np.ndarray, fs: float, band: Tuple[float, float] = BAND) -> np.ndarray:
    """Median frequency (Hz) of each channel's Welch spectrum within ``band`` (NaN if silent)."""
    x = _check(x, fs)
    f, p = signal.welch(x, fs=fs, nperseg=min(len(x), 512), axis=0)
    m = (f >= band[0]) & (f <= min(band[1], 0.5 * fs))
    c = np.cumsum(p[m], axis=0)
    out = np.full(x.shape[1], np.nan)
    for k in range(x.shape[1]):
        if c[-1, k] > 0:
            out[k] = f[m][np.searchsorted(c[:, k], 0.5 * c[-1, k])]
    return out


def excess_kurtosis(x: np.ndarray) -> np.ndarray:
    """Excess kurtosis of each channel (Fisher: 0 for a Gaussian; NaN for a flat channel)."""
    x = np.asarray(x, dtype=np.float64)
    x = x[:, None] if x.ndim == 1 else x
    sd = x.std(axis=0)
    out = np.full(x.shape[1], np.nan)
    ok = sd > 0
    if ok.any():
        out[ok] = stats.kurtosis(x[:, ok], axis=0, fisher=True, bias=True)
    return out


def correlation(x: np.ndarray) -> np.ndarray:
    """Pearson correlation matrix of the channels (NaN rows/columns for flat channels)."""
    x = np.asarray(x, dtype=np.float64)
    x = x - x.mean(axis=0)
    sd = np.sqrt(np.mean(x * x, axis=0))
    with np.errstate(invalid="ignore", divide="ignore"):
        z = x / sd
        r = (z.T @ z) / len(x)
    r[:, sd == 0] = np.nan
    r[sd == 0, :] = np.nan
    return r


def phase_masks(phase: Optional[np.ndarray], label: np.ndarray) -> Dict[str, np.ndarray]:
    """Per-sample masks of the recording's phases (see the module doc)."""
    if phase is not None:
        return {name: np.asarray(phase) == i for i, name in enumerate(PHASES)}
    label = np.asarray(label)
    return {"rest": label == 0, "hold": label != 0}


def window_stats(y: np.ndarray, fs: float, window_s: float = WINDOW_S) -> Tuple[np.ndarray, np.ndarray]:
    """``(rms, kurtosis)`` per non-overlapping window and channel, ``(windows, channels)``, of an
    already band-passed signal ``y``."""
    y = np.asarray(y, dtype=np.float64)
    w = max(8, int(round(window_s * fs)))
    n = len(y) // w
    if n == 0:
        return np.zeros((0, y.shape[1])), np.zeros((0, y.shape[1]))
    blocks = y[:n * w].reshape(n, w, y.shape[1])
    blocks = blocks - blocks.mean(axis=1, keepdims=True)
    rms = np.sqrt(np.mean(blocks ** 2, axis=1))
    with np.errstate(invalid="ignore", divide="ignore"):
        m4 = np.mean(blocks ** 4, axis=1)
        kurt = np.where(rms > 0, m4 / np.where(rms > 0, rms, 1.0) ** 4 - 3.0, np.nan)
    return rms, kurt


def mvc_rms(mvc_recordings: Sequence[np.ndarray], fs: float, window_s: float = 0.5, mains: Any = None) -> np.ndarray:
    """Each channel's MVC reference: the largest RMS over ``window_s`` windows of the band-passed
    MVC recordings (all of a subject's; ``mains`` as in :func:`bandpass`)."""
    best = None
    for x in mvc_recordings:
        rms, _ = window_stats(bandpass(x, fs, mains=mains), fs, window_s)
        top = rms.max(axis=0) if len(rms) else np.zeros(np.asarray(x).shape[1])
        best = top if best is None else np.maximum(best, top)
    if best is None:
        raise ValueError("no MVC recordings")
    return best


def phase_stats(emg: np.ndarray, fs: float, phase: Optional[np.ndarray], label: np.ndarray,
                mvc: Optional[np.ndarray] = None, distances: Optional[np.ndarray] = None,
                mains: Any = None) -> Dict[str, Any]:
    """Per phase of one recording: RMS, level (RMS / ``mvc``), median frequency and excess kurtosis
    per channel, the correlation matrix, and (with ``distances``, channels x channels in cm, inf
    between segments) |r| against distance.  Phases shorter than ``MIN_PHASE_S`` are left out;
    ``mains`` as in :func:`bandpass`."""
    return band_phase_stats(bandpass(emg, fs, mains=mains), fs, phase, label, mvc, distances)


def band_phase_stats(y: np.ndarray, fs: float, phase: Optional[np.ndarray], label: np.ndarray,
                     mvc: Optional[np.ndarray] = None, distances: Optional[np.ndarray] = None) -> Dict[str, Any]:
    """:func:`phase_stats` of a recording already band-passed (``bandpass``)."""
    out: Dict[str, Any] = {}
    for name, mask in phase_masks(phase, label).items():
        if mask.sum() < MIN_PHASE_S * fs:
            continue
        seg = y[mask]
        rms = np.sqrt(np.mean(seg ** 2, axis=0))
        r = correlation(seg)
        rec: Dict[str, Any] = {
            "n_samples": int(mask.sum()),
            "rms": rms,
            "median_frequency_hz": median_frequency(seg, fs),
            "excess_kurtosis": excess_kurtosis(seg),
            "window_kurtosis": _window_kurtosis(seg, fs),
            "median_abs_correlation": _nanmedian(np.abs(r[np.triu_indices(len(r), 1)])),
        }
        if mvc is not None:
            with np.errstate(invalid="ignore", divide="ignore"):
                rec["level"] = np.where(mvc > 0, rms / mvc, np.nan)
        if distances is not None:
            rec["correlation_vs_distance"] = correlation_vs_distance([r], distances)
        out[name] = rec
    return out


def _window_kurtosis(seg: np.ndarray, fs: float) -> np.ndarray:
    """Per channel, the median excess kurtosis of the phase's ``WINDOW_S`` windows: the signal's
    own shape, without what an amplitude changing over the phase or one movement transient adds
    to the kurtosis of the whole phase (NaN if the phase is shorter than one window)."""
    _, k = window_stats(seg, fs)
    out = np.full(seg.shape[1], np.nan)
    for c in range(seg.shape[1]):
        ok = np.isfinite(k[:, c])
        if ok.any():
            out[c] = np.median(k[ok, c])
    return out


def _nanmedian(x) -> Optional[float]:
    x = np.asarray(x, dtype=np.float64).ravel()
    x = x[np.isfinite(x)]
    return float(np.median(x)) if len(x) else None


def _binned(x: np.ndarray, y: np.ndarray, bins: Sequence[float], key: str) -> List[Dict[str, Any]]:
    x, y = np.asarray(x, dtype=np.float64).ravel(), np.asarray(y, dtype=np.float64).ravel()
    ok = np.isfinite(x) & np.isfinite(y)
    x, y = x[ok], y[ok]
    rows = []
    for lo, hi in zip(bins[:-1], bins[1:]):
        m = (x >= lo) & (x < hi)
        rows.append({key: [float(lo), float(hi)], "n": int(m.sum()),
                     "median": float(np.median(y[m])) if m.any() else None,
                     "q25": float(np.percentile(y[m], 25)) if m.any() else None,
                     "q75": float(np.percentile(y[m], 75)) if m.any() else None})
    return rows


def kurtosis_vs_level(levels: np.ndarray, kurtosis: np.ndarray,
                      bins: Sequence[float] = LEVEL_BINS) -> List[Dict[str, Any]]:
    """Median (and quartiles) of window kurtosis per bin of the level (fraction of MVC)."""
    return _binned(levels, kurtosis, bins, "level")


def correlation_vs_distance(correlations: Sequence[np.ndarray], distances: np.ndarray,
                            bins: Sequence[float] = DISTANCE_BINS_CM) -> List[Dict[str, Any]]:
    """Median |r| of channel pairs per bin of electrode distance (cm), pooled over correlation
    matrices of the same electrodes (see :func:`correlation_vs_distance_pairs`)."""
    d = np.asarray(distances, dtype=np.float64)
    iu = np.triu_indices(len(d), 1)
    if not correlations:
        return correlation_vs_distance_pairs(np.zeros(0), np.zeros(0), bins)
    return correlation_vs_distance_pairs(np.concatenate([d[iu] for _ in correlations]),
                                         np.concatenate([np.asarray(r)[iu] for r in correlations]), bins)


def correlation_vs_distance_pairs(distances: np.ndarray, r: np.ndarray,
                                  bins: Sequence[float] = DISTANCE_BINS_CM) -> List[Dict[str, Any]]:
    """Median |r| per distance bin of channel pairs given as flat arrays; pairs on different
    segments (distance inf) form the last row (``distance_cm`` [inf, inf])."""
    dd = np.asarray(distances, dtype=np.float64).ravel()
    rr = np.abs(np.asarray(r, dtype=np.float64).ravel())
    if dd.shape != rr.shape:
        raise ValueError(f"distances and correlations differ in length: {dd.shape} vs {rr.shape}")
    rows = _binned(dd, rr, bins, "distance_cm")
    far = ~np.isfinite(dd) & np.isfinite(rr)
    rows.append({"distance_cm": [math.inf, math.inf], "n": int(far.sum()),
                 "median": float(np.median(rr[far])) if far.any() else None, "q25": None, "q75": None})
    return rows


def amplitude_vs_activation(activation: np.ndarray, rms: np.ndarray) -> Dict[str, Any]:
    """RMS against activation: the slope ``b`` of ``log rms = a + b log activation`` (1: linear)
    and the binned medians."""
    a, r = np.asarray(activation, dtype=np.float64).ravel(), np.asarray(rms, dtype=np.float64).ravel()
    ok = np.isfinite(a) & np.isfinite(r) & (a > 0) & (r > 0)
    slope = float(np.polyfit(np.log(a[ok]), np.log(r[ok]), 1)[0]) if ok.sum() >= 2 and np.ptp(a[ok]) > 0 else None
    return {"loglog_slope": slope, "bins": _binned(a, r, LEVEL_BINS, "level")}


def skin_distances(positions: Sequence[Tuple[str, float, float]], circumference_cm: Mapping[str, float]) -> np.ndarray:
    """Distances (cm) between electrodes at ``(segment, u, v)`` on the unrolled skin (``u`` along
    the limb, ``v`` around it, wrapping at the segment's circumference); inf across segments."""
    n = len(positions)
    d = np.full((n, n), np.inf)
    for i, (si, ui, vi) in enumerate(positions):
        for j, (sj, uj, vj) in enumerate(positions):
            if si != sj:
                continue
            if si not in circumference_cm:
                raise ValueError(f"no circumference for segment {si!r}; known: {sorted(circumference_cm)}")
            c = float(circumference_cm[si])
            dv = abs(vi - vj) % c
            d[i, j] = math.hypot(ui - uj, min(dv, c - dv))
    return d
