"""Fuzz suite, stored files: every loader of the project fed damaged copies of a small valid file
written by the project's own writer (truncated at any byte, bytes flipped, inserted, deleted,
fields deleted, renamed, added or replaced by values of the wrong dtype, shape, size, NaN/inf,
reversed time stamps, huge declared sizes, foreign files).  tests/fuzz_support.py says what a
clean outcome is; hypothesis profiles are in tests/conftest.py (HYPOTHESIS_PROFILE=long)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import given, strategies as st

from fuzz_support import (
    COUNTS, no_hang,
    damaged_bytes, damaged_fields, damaged_json, equal_arrays, expect_clean, read_arrays, write_arrays,
)
from intent.emg.dataset import Recording, RecordingError, read_info, read_recording, write_recording
from intent.npzfile import checksum
from intent.sessions import Session, SessionError, Trial, read_session, write_session


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    return tmp_path_factory.mktemp("fuzz")


def small_session(**changes):
    fs = 100.0
    t = np.concatenate([10 + np.arange(40) / fs, 20 + np.arange(40) / fs])
    kw = dict(subject="p7", session="a", emg=np.arange(160.0).reshape(80, 2), emg_t=t, fs=fs, channels=("x", "y"),
              gaze_xy=np.full((6, 2), 0.5), gaze_confidence=np.linspace(0, 1, 6), gaze_t=np.arange(6) * 0.1 + 10.0,
              event_t=[10.0, 10.1, 10.2, 10.3, 20.0], event_kind=["cue", "reach", "grasp", "return", "cue"],
              event_trial=[0, 0, 0, 0, 1],
              trials=[Trial(0, "mug", 3, 0, 10.0, 10.4), Trial(1, "pen", 13, 0, 20.0, 20.4)],
              mvc_emg=np.ones((10, 2)), mvc=[{"muscle": "FDS", "start": 0, "stop": 10}],
              frame_t=[10.0, 10.5], frame_data=np.frombuffer(b"\x89PNGabc\xff\xd8defg", np.uint8),
              frame_offsets=[0, 7, 13])
    kw.update(changes)
    return Session(**kw)


def small_recording():
    n = 60
    return Recording(emg=np.arange(n * 3, dtype=np.float32).reshape(n, 3) / 7, fs=1000.0,
                     label=np.r_[np.zeros(20), np.full(40, 4)].astype(np.int16), channels=("a", "b", "c"),
                     subject="s0", session="cw", trial=2, phase=np.repeat([0, 1, 2], 20).astype(np.int16))


def _same_session(original: Session):
    want = checksum(original.arrays())
    return lambda s: checksum(s.arrays()) == want


def _rec_fields(r: Recording):
    return (r.emg.tobytes(), r.emg.dtype.str, r.fs, r.label.tolist(), r.channels, r.subject, r.session, r.trial,
            None if r.phase is None else r.phase.tolist(), r.kind)


# --- EMG recordings (intent/emg/dataset.py) --------------------------------------------------------

@pytest.fixture(scope="module")
def recording_file(folder):
    return write_recording(folder / "rec_valid.npz", small_recording())


@given(data=st.data())
def test_fuzz_recording_bytes(recording_file, folder, data):
    good = _rec_fields(read_recording(recording_file))
    path = folder / "rec_bytes.npz"
    path.write_bytes(data.draw(damaged_bytes(recording_file.read_bytes())))
    expect_clean("recording bytes", lambda: read_recording(path), (RecordingError,), path,
                 same=lambda r: _rec_fields(r) == good)
    expect_clean("recording info bytes", lambda: read_info(path), (RecordingError,), path)


def _draw_damage(data, arrays):
    """Damaged fields of an .npz's arrays, their checksum sometimes recomputed over the damage
    (forged: then the field checks must catch it): (arrays, how, field, forged)."""
    bad, how, name = data.draw(damaged_fields(arrays))
    forged = data.draw(st.booleans())
    if forged and "checksum" in bad:
        bad["checksum"] = np.str_(checksum(bad))
    return bad, how, name, forged


def _same_but_checksum(a, b) -> bool:
    return equal_arrays({k: v for k, v in a.items() if k != "checksum"},
                        {k: v for k, v in b.items() if k != "checksum"})


@given(data=st.data())
def test_fuzz_recording_fields(recording_file, folder, data):
    arrays = read_arrays(recording_file)
    bad, how, name, forge = _draw_damage(data, arrays)
    path = folder / "rec_fields.npz"
    write_arrays(path, bad)
    unchanged = _same_but_checksum(bad, arrays)
    err = expect_clean("recording fields", lambda: read_recording(path), (RecordingError,), path,
                       field=name if how == "delete" and name not in ("format_version", "phase", "kind", "checksum")
                       and forge else None,
                       may_load=unchanged or how == "extra" or forge or "checksum" not in arrays)
    if err is not None:
        assert "field '" in str(err) or "not an .npz" in str(err), str(err)
    expect_clean("recording info fields", lambda: read_info(path), (RecordingError,), path)


# --- sessions (intent/sessions.py) --------------------------------------------------------------------

@pytest.fixture(scope="module")
def session_file(folder):
    s = small_session()
    return s, write_session(folder / "session_valid.npz", s)


@given(data=st.data())
def test_fuzz_session_bytes(session_file, folder, data):
    s, good = session_file
    path = folder / "session_bytes.npz"
    path.write_bytes(data.draw(damaged_bytes(good.read_bytes())))
    expect_clean("session bytes", lambda: read_session(path), (SessionError,), path, same=_same_session(s))


@given(data=st.data())
def test_fuzz_session_fields(session_file, folder, data):
    s, good = session_file
    arrays = read_arrays(good)
    bad, how, name, forge = _draw_damage(data, arrays)
    path = folder / "session_fields.npz"
    write_arrays(path, bad)
    unchanged = _same_but_checksum(bad, arrays)
    err = expect_clean("session fields", lambda: read_session(path), (SessionError,), path,
                       may_load=forge or unchanged)
    if err is not None:
        assert "field '" in str(err) or "not an .npz" in str(err), str(err)


@given(data=st.data())
def test_fuzz_session_metadata(session_file, folder, data):
    """The trials table, MVC bounds and ids inside meta_json, damaged (checksum recomputed)."""
    s, good = session_file
    arrays = read_arrays(good)
    meta = data.draw(damaged_json(json.loads(str(arrays["meta_json"]))))
    arrays["meta_json"] = np.str_(json.dumps(meta))
    arrays["checksum"] = np.str_(checksum(arrays))
    path = folder / "session_meta.npz"
    write_arrays(path, arrays)
    err = expect_clean("session meta_json", lambda: read_session(path), (SessionError,), path)
    if err is not None:
        assert "field '" in str(err), str(err)


# --- per-trial results (envs/protocol_run.py) ------------------------------------------------------

def _trial_packed():
    return {"meta": {"fused": {"outcome": "success", "commands": [[0.1, "close"]], "applied": [], "events": {},
                               "wall": 0.5}},
            "arrays": {"fused/log/t": np.arange(5.0), "fused/truth_phase": np.zeros(5, np.int8),
                       "fused/truth_column": np.zeros(5, np.int8), "fused/step_latency_ms": np.ones(5)}}


@pytest.fixture(scope="module")
def trial_file(folder):
    from envs.protocol_run import TrialKey, save_trial

    key = TrialKey(subject=0, session="cw", object_name="die", object_index=0, trial=1)
    path = folder / "trial_valid.npz"
    save_trial(path, key, "RUNKEY", _trial_packed())
    return path


def _trial_digest(d):
    return json.dumps(d["trial"], sort_keys=True), {v: {k: (np.asarray(x).tobytes() if isinstance(x, np.ndarray) else
                                                            {a: b.tobytes() for a, b in x.items()} if k == "log" else x)
                                                        for k, x in p.items()} for v, p in d["policies"].items()}


@given(data=st.data())
def test_fuzz_trial_result_bytes(trial_file, folder, data):
    from envs.protocol_run import TrialFileError, load_trial

    good = _trial_digest(load_trial(trial_file, "RUNKEY"))
    path = folder / "trial_bytes.npz"
    path.write_bytes(data.draw(damaged_bytes(trial_file.read_bytes())))
    expect_clean("trial result bytes", lambda: load_trial(path, "RUNKEY"), (TrialFileError,), path,
                 same=lambda d: _trial_digest(d) == good)


def _trial_sha(arrays):
    import hashlib

    text = str(arrays["header"])
    digest = hashlib.sha256(text.encode())
    for k in sorted(arrays):
        if k not in ("header", "sha256"):
            digest.update(k.encode())
            digest.update(np.ascontiguousarray(arrays[k]).tobytes())
    return digest.hexdigest()


@given(data=st.data())
def test_fuzz_trial_result_fields_and_header(trial_file, folder, data):
    from envs.protocol_run import TrialFileError, load_trial

    arrays = read_arrays(trial_file)
    if data.draw(st.booleans()):
        bad, how, name = data.draw(damaged_fields(arrays))
    else:
        bad = dict(arrays)
        bad["header"] = np.str_(json.dumps(data.draw(damaged_json(json.loads(str(arrays["header"]))))))
    if data.draw(st.booleans()) and "header" in bad and "sha256" in bad and bad["header"].dtype.kind == "U":
        bad["sha256"] = np.str_(_trial_sha(bad))
    path = folder / "trial_fields.npz"
    write_arrays(path, bad)
    expect_clean("trial result fields", lambda: load_trial(path, "RUNKEY"), (TrialFileError,), path)


# --- frame sets (intent/vision/dataset.py; the envs/frame_sets cache) --------------------------------

@pytest.fixture(scope="module")
def frame_set_file(folder):
    from intent.vision.dataset import FrameSet

    n, h, w = 2, 6, 8
    fs = FrameSet(images=np.zeros((n, h, w, 3), np.uint8), entity=np.zeros((n, h, w), np.uint8),
                  fg=np.zeros((n, h, w), bool), t=np.array([0.0, 0.1], np.float32), column=np.zeros(n, np.int8),
                  gaze_xy=np.full((n, 2), 0.5, np.float32), gaze_confidence=np.ones(n, np.float32),
                  target_label=np.full(n, 3, np.int8), key=np.zeros((n, 4), np.int32),
                  boxes=np.array([[1, 1, 4, 4]], np.float32), box_frame=np.array([0], np.int32),
                  box_label=np.array([3], np.int8), box_pixels=np.array([9], np.int32),
                  box_entity=np.array([1], np.uint8), box_object=np.array([0], np.int16),
                  box_target=np.array([True]), object_names=np.array(["die"]), meta={"split": "test"})
    return fs.save(folder / "frames_valid.npz")


def _frame_fields(fs):
    from intent.vision.dataset import BOX_FIELDS, FRAME_FIELDS

    return [getattr(fs, k).tobytes() for k in FRAME_FIELDS + BOX_FIELDS] + [fs.object_names.tolist(), fs.meta]


@given(data=st.data())
def test_fuzz_frame_set(frame_set_file, folder, data):
    from intent.vision.dataset import FrameSet, FrameSetError

    good = _frame_fields(FrameSet.load(frame_set_file))
    path = folder / "frames_bad.npz"
    if data.draw(st.booleans()):
        path.write_bytes(data.draw(damaged_bytes(frame_set_file.read_bytes())))
        same = lambda fs: _frame_fields(fs) == good  # noqa: E731
    else:
        arrays = read_arrays(frame_set_file)
        bad, how, name, forge = _draw_damage(data, arrays)
        write_arrays(path, bad)
        same = None
    expect_clean("frame set", lambda: FrameSet.load(path), (FrameSetError,), path, same=same)


# --- EMG model files (intent/emg/classifier.py, skops) ----------------------------------------------

@pytest.fixture(scope="module")
def model_file(folder):
    from intent.emg.classifier import ForestParams, save_model, train_emg_model
    from intent.emg.config import EmgConfig

    rng = np.random.default_rng(0)
    X = rng.standard_normal((120, 6))
    phases = rng.integers(0, 4, 120)
    grasp = rng.choice([2, 6], 120)
    model = train_emg_model(X, phases, grasp, EmgConfig.generic(2, fs=1000.0), mvc_max=np.ones(2),
                            params=ForestParams(n_estimators=2, max_depth=3), seed=1)
    return model, save_model(model, folder / "model_valid.skops", compress=False), X


@given(data=st.data())
def test_fuzz_model_file_bytes(model_file, folder, data):
    from intent.emg.classifier import ModelFileError, load_model

    model, good, X = model_file
    want = model.gesture.predict_proba(X).tobytes(), model.phase.predict_proba(X).tobytes()
    path = folder / "model_bytes.skops"
    path.write_bytes(data.draw(damaged_bytes(good.read_bytes())))

    def same(m):
        return (m.gesture.predict_proba(X).tobytes(), m.phase.predict_proba(X).tobytes()) == want

    expect_clean("model file bytes", lambda: load_model(path), (ModelFileError,), path, same=same)


# --- detector checkpoints (intent/vision/detector.py, torch weights_only) ---------------------------

@pytest.fixture(scope="module")
def detector_file(folder):
    from intent.vision.detector import Detector, DetectorConfig

    torch.manual_seed(0)
    det = Detector(DetectorConfig(width=32, height=32, channels=(2, 2, 2, 2), neck=2))
    return det, det.save(folder / "detector_valid.pt")


def _weights(det):
    return {k: v.detach().numpy().tobytes() for k, v in det.net.state_dict().items()}


@given(data=st.data())
def test_fuzz_detector_checkpoint_bytes(detector_file, folder, data):
    from intent.vision.detector import Detector, DetectorError

    det, good = detector_file
    want = _weights(det)
    path = folder / "detector_bytes.pt"
    path.write_bytes(data.draw(damaged_bytes(good.read_bytes())))
    expect_clean("detector checkpoint bytes", lambda: Detector.load(path), (DetectorError,), path,
                 same=lambda d: _weights(d) == want)


@given(data=st.data())
def test_fuzz_detector_checkpoint_fields(detector_file, folder, data):
    from intent.vision.detector import Detector, DetectorError

    det, good = detector_file
    state = det.state()
    plain = {k: v for k, v in state.items() if k != "state_dict"}
    bad = data.draw(damaged_json(plain))
    if isinstance(bad, dict):
        bad["state_dict"] = state["state_dict"] if data.draw(st.booleans()) else {
            k: (v[:1] if v.ndim else v) for k, v in state["state_dict"].items()}
    path = folder / "detector_fields.pt"
    torch.save(bad, path)
    expect_clean("detector checkpoint fields", lambda: Detector.load(path), (DetectorError,), path)


# --- gaze importer (intent/vision/gaze_io.py) -----------------------------------------------------

@pytest.fixture(scope="module")
def gaze_files(folder):
    from intent.vision.gaze_io import GazeSamples, write_pupil_gaze

    g = GazeSamples(t=np.arange(8) * 0.01, xy=np.full((8, 2), 0.5), confidence=np.linspace(0, 1, 8))
    rec = folder / "pupil"
    rec.mkdir()
    csv = write_pupil_gaze(rec / "gaze_positions.csv", g, pupil_offset=1000.0)
    info = rec / "info.player.json"
    info.write_text(json.dumps({"start_time_synced_s": 1000.0, "start_time_system_s": 1.7e9}))
    return csv, info


@given(data=st.data())
def test_fuzz_pupil_gaze_csv(gaze_files, folder, data):
    from intent.vision.gaze_io import GazeFormatError, read_pupil_gaze

    csv, _ = gaze_files
    sub = folder / "gaze_bad"
    sub.mkdir(exist_ok=True)
    path = sub / "gaze_positions.csv"
    text = csv.read_bytes()
    if data.draw(st.booleans()):
        lines = text.decode().splitlines()
        i = data.draw(st.integers(0, len(lines) - 1))
        cells = lines[i].split(",")
        j = data.draw(st.integers(0, len(cells) - 1))
        cells[j] = data.draw(st.sampled_from(["", "nan", "inf", "-1", "2", "1e309", "x", '"', "\x00", "0,0"]))
        lines[i] = ",".join(cells)
        text = "\n".join(lines).encode()
    else:
        text = data.draw(damaged_bytes(text))
    path.write_bytes(text)
    expect_clean("pupil gaze csv", lambda: read_pupil_gaze(path, offset=-1000.0), (GazeFormatError,), path)


@given(data=st.data())
def test_fuzz_pupil_info_json(gaze_files, folder, data):
    from intent.vision.gaze_io import GazeFormatError, read_info, read_pupil_gaze

    csv, info = gaze_files
    path = folder / "info.player.json"
    if data.draw(st.booleans()):
        path.write_text(json.dumps(data.draw(damaged_json(json.loads(info.read_text())))))
    else:
        path.write_bytes(data.draw(damaged_bytes(info.read_bytes())))
    expect_clean("pupil info json", lambda: read_info(path), (GazeFormatError,), path)
    expect_clean("pupil gaze with info", lambda: read_pupil_gaze(csv, recording_start_system=1.7e9, info=path),
                 (GazeFormatError,), path)


# --- the text importer (intent/emg/dataset.py import_text_recordings) --------------------------------

@given(data=st.data())
def test_fuzz_text_import(folder, data):
    from intent.emg.dataset import ImportSpec, import_text_recordings

    src = folder / "text_src"
    src.mkdir(exist_ok=True)
    rows = ["ch0,ch1,label"] + [f"{0.1 * i},{-0.2 * i},{3 if 5 <= i < 15 else 0}" for i in range(20)]
    text = "\n".join(rows).encode()
    if data.draw(st.booleans()):
        lines = text.decode().splitlines()
        i = data.draw(st.integers(0, len(lines) - 1))
        cells = lines[i].split(",")
        j = data.draw(st.integers(0, len(cells) - 1))
        cells[j] = data.draw(st.sampled_from(["", "nan", "inf", "-1", "99", "1.5", "x", '"', "\x00", "0;0", "1e400"]))
        lines[i] = ",".join(cells)
        text = "\n".join(lines).encode()
    else:
        text = data.draw(damaged_bytes(text))
    path = src / "S1_rep0.csv"
    path.write_bytes(text)
    spec = ImportSpec(fs=1000.0, regex=r"S(?P<subject>\d+)_rep(?P<trial>\d+)",
                      label_column=data.draw(st.sampled_from([2, 0, 5, -1])))
    expect_clean("text import", lambda: import_text_recordings(src, folder / "text_out", spec), (RecordingError,),
                 path)


# --- XDF files and their mapping (intent/session_xdf.py) --------------------------------------------

@pytest.fixture(scope="module")
def xdf_file(folder):
    from intent.session_xdf import write_xdf

    s = small_session()
    return s, write_xdf(s, folder / "session_valid.xdf")


@given(data=st.data())
def test_fuzz_xdf_bytes(xdf_file, folder, data):
    pytest.importorskip("pyxdf")
    from intent.session_xdf import read_xdf

    s, good = xdf_file
    path = folder / "session_bytes.xdf"
    path.write_bytes(data.draw(damaged_bytes(good.read_bytes())))
    want = read_xdf(good)
    expect_clean("xdf bytes", lambda: read_xdf(path), (SessionError,), path, same=_same_session(want))


@given(data=st.data())
def test_fuzz_xdf_mapping_file(xdf_file, folder, data):
    pytest.importorskip("pyxdf")
    from intent.session_xdf import read_xdf

    s, good = xdf_file
    mapping = {"emg": {"stream": "graspfusion EMG", "channels": ["x", "y"]}, "subject": "p7"}
    path = folder / "mapping.json"
    if data.draw(st.booleans()):
        path.write_text(json.dumps(data.draw(damaged_json(mapping))))
    else:
        path.write_bytes(data.draw(damaged_bytes(json.dumps(mapping).encode())))
    expect_clean("xdf mapping", lambda: read_xdf(good, path), (SessionError,), path)


# --- ROS bags (intent/session_rosbag.py) -----------------------------------------------------------

@pytest.fixture(scope="module")
def bag_file(folder):
    pytest.importorskip("rosbags")
    from intent.session_rosbag import write_bag

    s = small_session()
    return s, write_bag(s, folder / "session_valid.bag", version=1)


@given(data=st.data())
def test_fuzz_ros1_bag_bytes(bag_file, folder, data):
    from intent.session_rosbag import read_bag

    s, good = bag_file
    path = folder / "session_bytes.bag"
    path.write_bytes(data.draw(damaged_bytes(good.read_bytes())))
    want = read_bag(good)
    expect_clean("ros1 bag bytes", lambda: read_bag(path), (SessionError,), path, same=_same_session(want))


@pytest.fixture(scope="module", params=["mcap", "sqlite3"])
def ros2_bag(folder, request):
    pytest.importorskip("rosbags")
    from intent.session_rosbag import write_bag

    s = small_session()
    out = write_bag(s, folder / f"session_valid_{request.param}", version=2, storage=request.param)
    return s, out, next(p for p in Path(out).iterdir() if p.suffix in (".mcap", ".db3"))


@given(data=st.data())
def test_fuzz_ros2_bag_bytes(ros2_bag, folder, data):
    import shutil

    from intent.session_rosbag import read_bag

    s, good, member = ros2_bag
    bag = folder / "bag2_bytes"
    shutil.rmtree(bag, ignore_errors=True)
    shutil.copytree(good, bag)
    target = bag / member.name
    target.write_bytes(data.draw(damaged_bytes(member.read_bytes())))
    want = read_bag(good)
    expect_clean(f"ros2 {member.suffix} bag bytes", lambda: read_bag(bag), (SessionError,), bag, same=_same_session(want))


# --- foreign files: every loader given another loader's file, or noise ---------------------------------

@given(data=st.data())
def test_fuzz_foreign_files(recording_file, session_file, trial_file, frame_set_file, model_file, detector_file,
                            folder, data):
    from envs.protocol_run import TrialFileError, load_trial
    from intent.emg.classifier import ModelFileError, load_model
    from intent.vision.dataset import FrameSet, FrameSetError
    from intent.vision.detector import Detector, DetectorError

    files = [recording_file, session_file[1], trial_file, frame_set_file, model_file[1], detector_file[1]]
    source = data.draw(st.sampled_from(files + [None]))
    blob = source.read_bytes() if source is not None else data.draw(st.binary(max_size=512))
    loaders = [("recording", read_recording, RecordingError), ("session", read_session, SessionError),
               ("trial result", lambda p: load_trial(p, "RUNKEY"), TrialFileError),
               ("frame set", FrameSet.load, FrameSetError), ("model", load_model, ModelFileError),
               ("detector", Detector.load, DetectorError)]
    k = data.draw(st.integers(0, len(loaders) - 1))
    name, load, error = loaders[k]
    if source is not None and files.index(source) == k:
        return  # its own kind of file (files and loaders are in the same order)
    path = folder / f"foreign{Path(source).suffix if source else '.npz'}"
    path.write_bytes(blob)
    expect_clean(f"foreign file as {name}", lambda: load(path), (error,), path, may_load=False)


@given(data=st.data())
def test_fuzz_model_file_fields(model_file, folder, data):
    """The payload's metadata damaged (at any depth) and written back with skops, its checksum
    recomputed or not: the metadata checks (or the checksum) must catch it."""
    import skops.io as sio

    from intent.emg.classifier import ModelFileError, load_model, model_checksum

    model, good, X = model_file
    payload = sio.load(good, trusted=sorted(sio.get_untrusted_types(file=good)))
    payload["metadata"] = data.draw(damaged_json(payload["metadata"]))
    if data.draw(st.booleans()):
        payload["mvc_max"] = data.draw(st.sampled_from([None, np.ones(3), np.full(2, np.nan), np.zeros(2), "x"]))
    if data.draw(st.booleans()):
        try:
            payload["checksum"] = model_checksum(payload)
        except (TypeError, ValueError):
            pass
    path = folder / "model_fields.skops"
    sio.dump(payload, path)
    expect_clean("model file fields", lambda: load_model(path, fs=1000.0, channels=2), (ModelFileError,), path)


# --- caches: the training-data manifest, model keys, calibration files ----------------------------

@given(data=st.data())
def test_fuzz_cache_files(recording_file, folder, data):
    """A damaged cache file is never used: the manifest and calibration loaders return None (the
    caller regenerates), a damaged model key makes ``cached_model`` train again; none raises."""
    from envs.decoders import cached_model
    from envs.emg_recordings import MANIFEST, load_manifest, write_manifest
    from envs.protocol_run import CALIBRATION_FORMAT, CALIBRATION_VERSION, load_calibration
    from intent.fileio import write_json

    root = folder / "cache_emg"
    (root / "s0").mkdir(parents=True, exist_ok=True)
    (root / "s0" / "r.npz").write_bytes(recording_file.read_bytes())
    good = write_manifest(root, {"format": "graspfusion synthetic EMG data set", "key": {"seed": 1}}, ["s0/r.npz"])
    cal = folder / "cal.json"
    want = {"seed": 1}
    write_json(cal, {"format": CALIBRATION_FORMAT, "format_version": CALIBRATION_VERSION, "key": want,
                     "reliability": {"emg": 1.0}, "reach_s": 0.7}, checksum=True)
    target = data.draw(st.sampled_from(["manifest", "recording", "calibration", "model key"]))
    if target == "recording":
        path = root / "s0" / "r.npz"
    else:
        path = {"manifest": root / MANIFEST, "calibration": cal, "model key": folder / "m.skops.key.json"}[target]
        if target == "model key":
            path.write_text(json.dumps({**want, "checksum": "0" * 64}))
    original = path.read_bytes()
    if data.draw(st.booleans()) and target != "recording":
        path.write_text(json.dumps(data.draw(damaged_json(json.loads(original)))))
    else:
        path.write_bytes(data.draw(damaged_bytes(original)))
    with no_hang():
        if target in ("manifest", "recording"):
            got = load_manifest(root)
            same = got is not None and {k: v for k, v in got.items() if k != "checksum"} == good
            assert got is None or same, f"{target}: a damaged cache was used"  # (same content: whitespace only)
        elif target == "calibration":
            got = load_calibration(cal, want)
            assert got is None or got == {"reliability": {"emg": 1.0}, "reach_s": 0.7}
        else:
            (folder / "m.skops").write_bytes(b"not used")
            made = []
            with pytest.raises(Retrained):
                cached_model(folder / "m.skops", want, lambda: made.append(1) or (_ for _ in ()).throw(Retrained()))
    COUNTS[f"cache {target}:handled"] += 1


class Retrained(Exception):
    """cached_model called make(): it did not use the damaged cache."""
