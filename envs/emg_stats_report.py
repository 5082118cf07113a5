"""``scripts/emg_stats.py``: the statistics of ``intent.emg.stats`` over sets of recordings
(folders or files in the ``intent.emg.dataset`` format: synthetic or imported alike) and over
synthetic level sweeps (``envs.emg_physiology``), as one JSON report and one figure with a column
per set.

Per recording and phase: RMS, level (RMS over the subject's MVC RMS, where the set holds the
subject's MVC recordings), median frequency, excess kurtosis per channel, median |r| and |r| by
electrode distance.  Per set: those pooled (medians over recordings and channels), kurtosis of
``stats.WINDOW_S`` windows against their level (needs MVC recordings), |r| against distance.
Electrode distances come from ``--positions`` (JSON), else from the simulator's montage when the
channel names are its muscles (targeted) or ``ch0..`` (armband), else they are not reported.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any, Callable, Dict, List, Mapping, Optional, Sequence

import numpy as np

from envs.emg_physiology import FOREARM, fatigue_sweep, level_sweep, montage_distances, summarize_sweep
from intent.emg import stats
from intent.emg.dataset import EmgDataset, Recording, RecordingError, read_recording
from sim.emg import EmgSynthConfig
from sim.emg_model import SEGMENT_CIRCUMFERENCE


def load_set(path: "str | Path", limit: Optional[int] = None) -> List[Recording]:
    """Recordings of a file or a folder (searched recursively): all MVC recordings and the first
    ``limit`` trial recordings (sorted by path)."""
    p = Path(path)
    if p.is_file():
        return [read_recording(p)]
    if not p.is_dir():
        raise RecordingError(f"{p}: no such file or folder")
    ds = EmgDataset(p)
    mvc = [ds[i] for i, info in enumerate(ds.infos) if info.kind == "mvc"]
    trials = [i for i, info in enumerate(ds.infos) if info.kind == "trial"]
    if limit is not None:
        trials = trials[:limit]
    if not trials:
        raise RecordingError(f"{p}: no trial recordings")
    return mvc + [ds[i] for i in trials]


def read_positions(path: "str | Path") -> Dict[str, Any]:
    """``{"channels": {name: [segment, u_cm, v_cm]}, "circumference_cm": {segment: cm}}``."""
    try:
        d = json.loads(Path(path).read_text())
        chans = {str(k): (str(v[0]), float(v[1]), float(v[2])) for k, v in d["channels"].items()}
        circ = {str(k): float(v) for k, v in d.get("circumference_cm", SEGMENT_CIRCUMFERENCE).items()}
    except (OSError, ValueError, KeyError, TypeError, IndexError) as exc:
        raise ValueError(f"{path}: electrode positions must be JSON "
                         f"{{'channels': {{name: [segment, u_cm, v_cm]}}, 'circumference_cm': {{segment: cm}}}}: {exc}")
    return {"channels": chans, "circumference_cm": circ}


def distances_for(channels: Sequence[str], positions: Optional[Mapping[str, Any]]) -> Optional[np.ndarray]:
    if positions is not None:
        missing = [c for c in channels if c not in positions["channels"]]
        if missing:
            raise ValueError(f"electrode positions lack channel(s) {missing}")
        return stats.skin_distances([positions["channels"][c] for c in channels], positions["circumference_cm"])
    return montage_distances(channels)


def _med(values: List[np.ndarray]) -> Optional[float]:
    if not values:
        return None
    x = np.concatenate([np.asarray(v, dtype=np.float64).ravel() for v in values])
    x = x[np.isfinite(x)]
    return float(np.median(x)) if len(x) else None


def recording_set_stats(recs: Sequence[Recording], positions: Optional[Mapping[str, Any]] = None,
                        progress: Optional[Callable[[], None]] = None, mains: Any = None) -> Dict[str, Any]:
    """Per-recording and pooled statistics of one set (module doc).  ``mains`` (None, 50, 60,
    "auto"): notch the mains lines (``intent.emg.stats.bandpass``); "auto" decides per recording
    and reports what it found (``mains_hz``)."""
    mains = stats.check_mains(mains)

    def line_of(r: Recording) -> Optional[float]:
        return stats.detect_mains(r.emg, r.fs) if mains == "auto" else mains

    mvc_by_subject: Dict[str, List[np.ndarray]] = {}
    fs_set = {r.fs for r in recs}
    for r in recs:
        if r.kind == "mvc":
            mvc_by_subject.setdefault(r.subject, []).append(r.emg)
    ref = ({s: stats.mvc_rms(x, recs[0].fs, mains=mains) for s, x in mvc_by_subject.items()}
           if len(fs_set) == 1 else {})
    per_rec, pooled = [], {}
    levels, kurts = [], []
    corr_d, corr_r = [], []
    for r in recs:
        if r.kind != "trial":
            continue
        mvc = ref.get(r.subject)
        if mvc is not None and len(mvc) != r.n_channels:
            mvc = None
        d = distances_for(r.channels, positions)
        f0 = line_of(r)
        y = stats.bandpass(r.emg, r.fs, mains=f0)
        ph = stats.band_phase_stats(y, r.fs, r.phase, r.label, mvc, d)
        per_rec.append({"source": r.source, "subject": r.subject, "session": r.session, "trial": r.trial,
                        "mains_hz": f0, "phases": ph})
        for name, p in ph.items():
            acc = pooled.setdefault(name, {"mdf": [], "kurt": [], "wkurt": [], "corr": [], "level": []})
            acc["mdf"].append(p["median_frequency_hz"])
            acc["kurt"].append(p["excess_kurtosis"])
            acc["wkurt"].append(p["window_kurtosis"])
            acc["corr"].append(np.array([p["median_abs_correlation"] if p["median_abs_correlation"] is not None
                                         else np.nan]))
            if "level" in p:
                acc["level"].append(p["level"])
        if mvc is not None:
            rms, k = stats.window_stats(y, r.fs)
            with np.errstate(invalid="ignore", divide="ignore"):
                levels.append(rms / np.where(mvc > 0, mvc, np.nan))
            kurts.append(k)
        if d is not None:
            active = r.phase != 0 if r.phase is not None else r.label != 0
            if active.sum() > stats.MIN_PHASE_S * r.fs:
                c = stats.correlation(y[active])
                iu = np.triu_indices(len(d), 1)
                corr_d.append(d[iu])
                corr_r.append(c[iu])
        if progress:
            progress()
    found = [str(int(r["mains_hz"])) if r["mains_hz"] else "none" for r in per_rec]
    summary = {
        "n_trials": len(per_rec), "n_mvc": sum(len(v) for v in mvc_by_subject.values()),
        "mains_notched": {k: found.count(k) for k in sorted(set(found))} if mains is not None else None,
        "phases": {name: {"median_frequency_hz": _med(a["mdf"]), "excess_kurtosis": _med(a["kurt"]),
                          "window_kurtosis": _med(a["wkurt"]),
                          "median_abs_correlation": _med(a["corr"]), "level": _med(a["level"])}
                   for name, a in pooled.items()},
        "kurtosis_vs_level": (stats.kurtosis_vs_level(np.concatenate(levels), np.concatenate(kurts))
                              if levels else None),
        "correlation_vs_distance_active": (stats.correlation_vs_distance_pairs(np.concatenate(corr_d),
                                                                                 np.concatenate(corr_r))
                                           if corr_d else None),
    }
    return {"kind": "recordings", "summary": summary, "recordings": per_rec}


def sweep_set_stats(model: str, seed: int, subjects: int, seconds: float, mains: Any = None) -> Dict[str, Any]:
    """A synthetic level sweep of one generator model (``envs.emg_physiology.level_sweep``);
    ``mains`` "auto" notches the generator's own mains frequency."""
    cfg = EmgSynthConfig.preset("default", model=model)
    mains = stats.check_mains(mains)
    if mains == "auto":
        mains = float(cfg.mains_hz) if cfg.mains_hz in stats.MAINS_HZ and cfg.mains_uv > 0 else None
    sw = level_sweep(cfg, seed, subjects=tuple(range(subjects)), seconds=seconds, mains=mains)
    forearm = summarize_sweep(sw, FOREARM)
    every = summarize_sweep(sw)
    fat = fatigue_sweep(cfg, seed, subjects=tuple(range(subjects)), seconds=seconds, mains=mains)
    idx = [fat["channels"].index(c) for c in FOREARM]
    mdf = fat["median_frequency_hz"][:, :, idx]
    fatigue = {"level": fat["level"], "fatigue_levels": fat["fatigue_levels"],
               "median_frequency_hz_median": np.nanmedian(mdf, axis=(0, 2)).tolist(),
               "ratio_median": np.nanmedian(mdf / mdf[:, :1], axis=(0, 2)).tolist(),
               "predicted_ratio_median": np.median(fat["predicted_ratio"][:, idx], axis=1).tolist()}
    return {"kind": "sweep", "model": model, "config": cfg.to_dict(), "seed": seed, "subjects": sw["subjects"],
            "mains_hz": mains,
            "seconds": seconds, "forearm": forearm, "all_channels": every, "fatigue_forearm": fatigue,
            "per_channel": {"channels": sw["channels"], "levels": sw["levels"],
                            "kurtosis": sw["kurtosis"], "median_frequency_hz": sw["median_frequency_hz"],
                            "rms_uv": sw["rms_uv"]}}


# --- figure ---------------------------------------------------------------------------------------


def _note(ax: Any, text: str) -> None:
    ax.text(0.5, 0.5, text, transform=ax.transAxes, ha="center", va="center", fontsize=9, color="0.4")


def plot_sets(sets: Mapping[str, Dict[str, Any]], path: "str | Path") -> Path:
    """One column per set: kurtosis vs level, median frequency, |r| vs distance, amplitude."""
    from intent.emg.figures import _plt, save

    plt = _plt()
    names = list(sets)
    fig, axes = plt.subplots(4, len(names), figsize=(4.2 * len(names), 12), squeeze=False)
    for col, name in enumerate(names):
        s = sets[name]
        ax = axes[:, col]
        ax[0].set_title(name, fontsize=9)
        if s["kind"] == "sweep":
            f = s["forearm"]
            lv = 100 * np.asarray(f["levels"])
            ax[0].plot(lv, f["kurtosis_median"], "o-")
            ax[1].plot(lv, f["median_frequency_hz_median"], "o-")
            ax[3].loglog(np.asarray(f["levels"]), f["rms_uv_median"], "o-",
                         label=f"slope {f['amplitude_vs_activation']['loglog_slope']:.2f}")
            ax[3].set_xlabel("activation (fraction of MVC)")
            ax[3].set_ylabel("RMS (uV), forearm median")
            ax[3].legend(fontsize=8)
            ax[1].set_xlabel("contraction level (% MVC)")
            corr = f["correlation_vs_distance"]
        else:
            sm = s["summary"]
            kv = sm["kurtosis_vs_level"]
            if kv:
                x = [100 * 0.5 * (r["level"][0] + r["level"][1]) for r in kv if r["median"] is not None]
                y = [r["median"] for r in kv if r["median"] is not None]
                ax[0].plot(x, y, "o-")
            else:
                _note(ax[0], "no MVC recordings:\nno levels")
            ph = sm["phases"]
            ax[1].bar(list(ph), [ph[p]["median_frequency_hz"] or 0 for p in ph])
            ax[1].set_xlabel("phase")
            xs = np.arange(len(ph))
            ax[3].bar(xs - 0.2, [ph[p]["excess_kurtosis"] or 0 for p in ph], 0.4, label="whole phase", color="0.7")
            ax[3].bar(xs + 0.2, [ph[p].get("window_kurtosis") or 0 for p in ph], 0.4, label="250 ms windows")
            ax[3].set_xticks(xs, list(ph))
            ax[3].set_ylabel("excess kurtosis (median)")
            ax[3].legend(fontsize=8)
            corr = sm["correlation_vs_distance_active"]
        ax[0].axhline(0, color="0.6", lw=0.8)
        ax[0].axhline(1, color="0.6", lw=0.8, ls=":")
        ax[0].set_xlabel("level (% MVC)")
        ax[0].set_ylabel("excess kurtosis")
        ax[1].axhspan(60, 120, color="0.9", zorder=0)
        ax[1].set_ylabel("median frequency (Hz)")
        rows = [r for r in corr or [] if r["median"] is not None and math.isfinite(r["distance_cm"][1])]
        if rows:
            ax[2].plot([0.5 * (r["distance_cm"][0] + r["distance_cm"][1]) for r in rows], [r["median"] for r in rows],
                       "o-")
        else:
            _note(ax[2], "no electrode distances\n(--positions)" if not corr else "no pairs on one segment")
        ax[2].set_xlabel("electrode distance (cm)")
        ax[2].set_ylabel("median |r|")
        ax[2].set_ylim(0, 1)
    fig.tight_layout()
    return save(fig, path)
