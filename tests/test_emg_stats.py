"""intent/emg/stats.py against independent computations, and scripts/emg_stats.py end to end on
a tiny synthetic data set and sweep."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from scipy import signal

from test_emg_dataset import load_script

from intent.emg import stats
from intent.emg.dataset import Recording, write_recording

FS = 1562.5


def test_median_frequency_of_sines_and_band_limited_noise():
    t = np.arange(4096) / FS
    x = np.stack([np.sin(2 * np.pi * 80 * t), np.sin(2 * np.pi * 150 * t)], axis=1)
    mdf = stats.median_frequency(x, FS)
    assert mdf[0] == pytest.approx(80, abs=FS / 512) and mdf[1] == pytest.approx(150, abs=FS / 512)
    # white noise band-passed to 50-150 Hz: the median is the band's middle
    rng = np.random.default_rng(0)
    sos = signal.butter(8, [50, 150], btype="bandpass", fs=FS, output="sos")
    y = signal.sosfilt(sos, rng.standard_normal(40000))
    assert stats.median_frequency(y, FS)[0] == pytest.approx(100, abs=6)
    assert np.isnan(stats.median_frequency(np.zeros((100, 1)), FS)[0])


def test_kurtosis_of_known_distributions():
    rng = np.random.default_rng(1)
    x = np.stack([rng.standard_normal(200000), rng.laplace(size=200000), rng.uniform(-1, 1, 200000)], axis=1)
    k = stats.excess_kurtosis(x)
    np.testing.assert_allclose(k, [0.0, 3.0, -1.2], atol=0.08)
    assert np.isnan(stats.excess_kurtosis(np.ones((50, 1)))[0])
    # window kurtosis: the same formula per window
    rms, wk = stats.window_stats(x[:, 1:2], 1000.0, 0.5)
    w = x[:500, 1] - x[:500, 1].mean()
    assert wk[0, 0] == pytest.approx(np.mean(w ** 4) / np.mean(w ** 2) ** 2 - 3)
    assert rms[0, 0] == pytest.approx(np.sqrt(np.mean(w ** 2)))
    assert rms.shape == (400, 1)


def test_skin_distances_wrap_around_and_are_infinite_across_segments():
    pos = [("forearm", 0.0, 1.0), ("forearm", 3.0, 25.0), ("hand", 0.0, 1.0)]
    d = stats.skin_distances(pos, {"forearm": 26.0, "hand": 20.0})
    assert d[0, 1] == pytest.approx(math.hypot(3.0, 2.0))  # 2 cm the short way round
    assert np.isinf(d[0, 2]) and d[2, 2] == 0.0
    with pytest.raises(ValueError, match="circumference"):
        stats.skin_distances([("leg", 0, 0)], {"forearm": 26.0})


def test_correlation_vs_distance_bins_pairs():
    d = np.array([[0, 1, 5, np.inf], [1, 0, 3, np.inf], [5, 3, 0, np.inf], [np.inf] * 3 + [0]])
    r = np.array([[1, 0.8, 0.1, 0.0], [0.8, 1, -0.3, 0.05], [0.1, -0.3, 1, 0.02], [0, 0.05, 0.02, 1]])
    rows = stats.correlation_vs_distance([r], d, bins=(0.0, 2.0, 4.0, 6.0))
    assert [x["n"] for x in rows] == [1, 1, 1, 3]
    assert [x["median"] for x in rows] == [0.8, 0.3, 0.1, pytest.approx(0.02)]
    assert rows[-1]["distance_cm"] == [math.inf, math.inf]
    with pytest.raises(ValueError, match="differ in length"):
        stats.correlation_vs_distance_pairs(np.zeros(3), np.zeros(2))


def test_phase_stats_use_phases_or_labels():
    rng = np.random.default_rng(2)
    n = 3000
    x = rng.standard_normal((n, 3))
    x[1500:] *= 10.0
    label = np.r_[np.zeros(1500, int), np.full(1500, 4)]
    ph = stats.phase_stats(x, FS, None, label, mvc=np.full(3, 10.0))
    assert set(ph) == {"rest", "hold"}
    assert np.all(ph["hold"]["rms"] > 5 * ph["rest"]["rms"])
    np.testing.assert_allclose(ph["hold"]["level"], ph["hold"]["rms"] / 10.0)
    phase = np.r_[np.zeros(1000, int), np.ones(1000, int), np.full(1000, 2)]
    ph2 = stats.phase_stats(x, FS, phase, label)
    assert set(ph2) == {"rest", "reach", "grasp"}  # 'return' has no samples
    assert ph2["grasp"]["n_samples"] == 1000 and "level" not in ph2["grasp"]
    assert stats.kurtosis_vs_level(np.array([0.01, 0.5]), np.array([2.0, 0.1]))[0]["median"] == 2.0


def test_bad_input_is_named():
    with pytest.raises(ValueError, match="samples, channels"):
        stats.bandpass(np.zeros((1, 2)), FS)
    with pytest.raises(ValueError, match="sampling rate"):
        stats.median_frequency(np.zeros((100, 2)), 10.0)
    with pytest.raises(ValueError, match="no MVC"):
        stats.mvc_rms([], FS)


def test_script_on_recordings_and_a_sweep(tmp_path, capsys):
    rng = np.random.default_rng(3)
    chans = ("EDC", "FDS", "ECR")
    n = 3000
    for k, (kind, trial) in enumerate((("mvc", 0), ("trial", 0), ("trial", 1))):
        x = rng.standard_normal((n, 3)) * (20.0 if kind == "mvc" else 1.0)
        x[:, 1] += 0.5 * x[:, 0]  # a correlated neighbour
        phase = np.zeros(n, np.int16) if kind == "mvc" else np.repeat(np.arange(4), n // 4).astype(np.int16)
        label = np.where(phase == 0, 0, 3).astype(np.int16)
        write_recording(tmp_path / "set" / f"r{k}.npz", Recording(x, FS, label, chans, "s0", "cw", trial,
                                                                 phase=None if kind == "mvc" else phase, kind=kind))
    out = tmp_path / "stats.json"
    script = load_script("emg_stats")
    rc = script.main([f"mine={tmp_path / 'set'}", "--sweep", "motor_units", "--sweep-subjects", "1",
                      "--sweep-seconds", "0.6", "--json", str(out), "--figure", str(tmp_path / "f.png"), "--no-progress"])
    assert rc == 0
    rep = json.loads(out.read_text())
    mine = rep["sets"]["mine"]
    assert mine["summary"]["n_trials"] == 2 and mine["summary"]["n_mvc"] == 1
    assert set(mine["recordings"][0]["phases"]) == {"rest", "reach", "grasp", "return"}
    lv = mine["recordings"][0]["phases"]["grasp"]["level"]
    assert all(0.02 < v < 0.1 for v in lv)  # trial RMS 1 against MVC 20 (channel 1: sqrt(1.25) / sqrt(500))
    cd = [r for r in mine["summary"]["correlation_vs_distance_active"] if r["n"]]
    assert cd and max(r["median"] for r in cd) > 0.3  # EDC-FDS share a source
    sweep = rep["sets"]["sweep: motor_units"]
    assert sweep["model"] == "motor_units" and len(sweep["forearm"]["kurtosis_median"]) == 10
    with open(tmp_path / "f.png", "rb") as f:
        assert f.read(8) == b"\x89PNG\r\n\x1a\n"
    assert "mine: 2 trials" in capsys.readouterr().out
    assert script.main([str(tmp_path / "nope"), "--json", str(out), "--no-progress"]) == 2
    assert "no such file" in capsys.readouterr().err
    (tmp_path / "pos.json").write_text('{"channels": {"EDC": ["forearm", 0, 0]}}')
    assert script.main([str(tmp_path / "set"), "--positions", str(tmp_path / "pos.json"), "--json", str(out),
                        "--no-progress"]) == 2
    assert "lack channel" in capsys.readouterr().err


def test_mains_lines_are_found_and_notched_without_touching_the_rest():
    rng = np.random.default_rng(3)
    fs, n = 1000.0, 8000
    t = np.arange(n) / fs
    band = stats.bandpass(rng.standard_normal((n, 2)), fs)  # broadband, Gaussian
    for f0 in (50.0, 60.0):
        hum = 3.0 * np.sin(2 * np.pi * f0 * t) + 1.0 * np.sin(2 * np.pi * 3 * f0 * t + 0.4)
        x = band + hum[:, None]
        assert stats.detect_mains(x, fs) == f0
        y = stats.bandpass(x, fs, mains="auto")
        np.testing.assert_array_equal(y, stats.bandpass(x, fs, mains=f0))
        # the lines go (a sinusoid's kurtosis -1.5 dominated the mixture), the broadband power stays
        raw_k = np.median(stats.excess_kurtosis(stats.bandpass(x, fs)))
        assert abs(np.median(stats.excess_kurtosis(y))) < 0.15 < abs(raw_k)
        assert 0.88 < np.var(y) / np.var(stats.bandpass(band, fs)) < 1.0  # 9 notches of 2 Hz: 7 % of a flat band
        assert stats.median_frequency(stats.bandpass(x, fs), fs)[0] == pytest.approx(f0, abs=2)
        assert abs(stats.median_frequency(y, fs)[0] - f0) > 20
    assert stats.detect_mains(band, fs) is None
    assert stats.detect_mains(band[:500], fs) is None  # too short to tell
    np.testing.assert_array_equal(stats.bandpass(band, fs, mains="auto"), stats.bandpass(band, fs))
    for bad in (55, "60Hz", True):
        with pytest.raises(ValueError, match="mains must be 50, 60"):
            stats.bandpass(band, fs, mains=bad)


def test_window_kurtosis_sees_the_signal_not_its_changing_amplitude_or_one_transient():
    rng = np.random.default_rng(11)
    fs, n = 1000.0, 6000
    g = stats.bandpass(rng.standard_normal((n, 1)), fs)
    stepped = g * np.where(np.arange(n) < n // 2, 1.0, 5.0)[:, None]  # amplitude x5 halfway
    spiky = g.copy()
    spiky[3000:3010] += 40.0 * g.std()  # one movement transient
    label = np.ones(n, dtype=np.int16)
    for x in (stepped, spiky):
        ph = stats.phase_stats(x, fs, None, label)["hold"]
        assert ph["excess_kurtosis"][0] > 2.0  # the whole phase is far from Gaussian
        assert abs(ph["window_kurtosis"][0]) < 0.5  # its windows are not
        # independent check: the median of the per-window kurtosis computed here
        y = stats.bandpass(x, fs)
        w = int(stats.WINDOW_S * fs)
        blocks = np.split(y[:len(y) // w * w, 0], len(y) // w)
        per = [float(np.mean((b - b.mean()) ** 4) / np.var(b) ** 2 - 3) for b in blocks]
        assert ph["window_kurtosis"][0] == pytest.approx(np.median(per), rel=1e-9)


def test_a_real_style_set_without_mvc_or_positions_is_reported_and_drawn(tmp_path):
    """Imported held-gesture files (label only, unknown channel names, 50 Hz mains): no levels and
    no distances, the mains found per recording, and a figure whose empty panels say why."""
    from envs.emg_stats_report import plot_sets, recording_set_stats
    from intent.emg.dataset import Recording

    rng = np.random.default_rng(8)
    fs, n = 1000.0, 4000
    t = np.arange(n) / fs
    recs = []
    for k in range(2):
        x = stats.bandpass(rng.standard_normal((n, 2)), fs) * np.where(t < 1.5, 0.2, 1.0)[:, None]
        x = x + 2.0 * np.sin(2 * np.pi * 50.0 * t)[:, None]
        label = np.where(t < 1.5, 0, 1).astype(np.int16)
        recs.append(Recording(x, fs, label, ("FLEX", "THUMB"), "p", "0", k))
    rep = recording_set_stats(recs, mains="auto")
    sm = rep["summary"]
    assert sm["mains_notched"] == {"50": 2} and sm["kurtosis_vs_level"] is None
    assert sm["correlation_vs_distance_active"] is None and set(sm["phases"]) == {"rest", "hold"}
    assert abs(sm["phases"]["hold"]["window_kurtosis"]) < 0.5  # Gaussian once the line is gone
    path = plot_sets({"real": rep}, tmp_path / "real.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
