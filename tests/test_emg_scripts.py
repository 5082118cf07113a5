"""The EMG command-line scripts end to end on a small synthetic data set (8 channels, 1200 Hz)."""

import json

import numpy as np
import pytest

from test_emg_dataset import load_script
from test_emg_signals import synthetic_mvc, synthetic_trial

from intent.emg.dataset import Recording, write_recording

FS = 1200.0
CHANNELS = tuple(f"m{i}" for i in range(8))
LABELS = (1, 6, 11)
PHASES_S = (1.0, 0.6, 0.8, 0.5)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("emg_dataset")
    rng = np.random.default_rng(21)
    for trial in range(3):
        for label in LABELS:
            emg, phase = synthetic_trial(rng, label, fs=FS, n_channels=8, phases_s=PHASES_S, offset=0.1)
            rec = Recording(emg=emg.astype(np.float32), fs=FS, label=np.where(phase == 0, 0, label), channels=CHANNELS,
                            subject="s7", session="cw", trial=trial, phase=phase)
            write_recording(root / "s7" / f"g{label:02d}_t{trial}.npz", rec)
    mvc = synthetic_mvc(rng, fs=FS, n_channels=8)
    write_recording(root / "s7" / "mvc.npz", Recording(mvc, FS, np.zeros(len(mvc)), CHANNELS, "s7", "cw", 0,
                                                       kind="mvc"))
    return root


def test_segment_script(dataset, tmp_path):
    out = tmp_path / "seg.json"
    assert load_script("segment").main([str(dataset / "s7" / "g06_t1.npz"), "--k", "3", "--json", str(out)]) == 0
    res = json.loads(out.read_text())
    assert res["lam"] == 0.1 and res["k"] == 3 and len(res["breakpoints"]) == 3
    assert [s["phase"] for s in res["segments"]] == ["rest", "reach", "grasp", "return"]
    # the first breakpoint is reach onset, about 1.0 s after the start
    assert abs(res["breakpoints_s"][0] - 1.0) < 0.15


def test_evaluate_script(dataset, tmp_path):
    out = tmp_path / "eval.json"
    rc = load_script("evaluate_emg").main([str(dataset), "--folds", "3", "--json", str(out), "--no-progress"])
    assert rc == 0
    rep = json.loads(out.read_text())
    sub = rep["subjects"]["s7"]
    assert sub["truth"] == "recorded" and sub["channels"] == list(CHANNELS) and sub["fs"] == FS
    assert len(sub["folds"]) == 3
    assert sorted(t for f in sub["folds"] for t in f["test_trials"]) == [0, 1, 2]
    for f in sub["folds"]:
        assert f["normalisation"] == "mvc recordings" and f["n_test_trials"] == 3
    assert sub["mean"]["gesture_acc"] > 0.6  # chance among the 4 labels present is 0.25
    assert sub["ggs_phase_agreement"] > 0.9
    cm = np.array(rep["confusion"]["gesture"])
    cm_phase = np.array(rep["confusion"]["phase"])
    n = np.array([f["n_test_windows"] for f in sub["folds"]])
    assert cm.shape == (14, 14) and cm.sum() == n.sum() and cm_phase.shape == (4, 4) and cm_phase.sum() == n.sum()
    # the accuracies are the confusion matrices' diagonals (one subject: summed over its folds)
    for name, m in (("gesture_acc", cm), ("phase_acc", cm_phase)):
        correct = np.array([f[name] for f in sub["folds"]]) * n
        assert abs(correct.sum() - np.trace(m)) < 1e-6 * n.sum()
        assert sub["mean"][name] == pytest.approx(np.mean([f[name] for f in sub["folds"]]))
        assert rep["overall"][name] == pytest.approx(sub["mean"][name])
    png = tmp_path / "eval_confusion.png"
    assert rep["confusion_png"] == str(png) and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_evaluate_script_reports_bad_input(dataset, tmp_path, capsys):
    rc = load_script("evaluate_emg").main([str(dataset), "--folds", "4", "--json", str(tmp_path / "x.json"),
                                           "--no-progress"])
    assert rc == 2 and "3 distinct trial ids" in capsys.readouterr().err
    assert not (tmp_path / "x.json").exists()


def test_bench_script_smoke(tmp_path):
    out = tmp_path / "bench.json"
    assert load_script("bench_emg").main(["--quick", "--json", str(out)]) == 0
    rep = json.loads(out.read_text())
    assert rep["features"]["values_equal"] is True
    assert rep["ggs"]["reference"]["within_2_samples"] is True
    assert set(rep["latency"]["features_and_both_classifiers"]) >= {"p50_ms", "p99_ms"}
    for model in ("noise", "motor_units"):
        sy = rep["synthesis"][model]
        assert sy["model"] == model and sy["channels"] == 12 and sy["realtime_factor_whole"] > 0
    assert rep["synthesis"]["motor_units"]["target_realtime_factor"] == 30.0
    assert rep["synthesis"]["motor_units_vs_noise_time"] > 0
