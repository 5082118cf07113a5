"""Stored files: checksums and versions (README "Stored files"), the shared .npz reader
(intent/npzfile.py), and one regular test per loader bug the fuzz suite (tests/test_fuzz_*.py)
found: each failed before its fix with an exception other than the loader's own error class."""

from __future__ import annotations

import io
import json
import zipfile

import numpy as np
import pytest

from intent.emg.dataset import Recording, RecordingError, read_info, read_recording, write_recording
from intent.npzfile import checksum, read_npz


def _recording():
    return Recording(emg=np.arange(30.0).reshape(10, 3), fs=500.0, label=np.zeros(10, np.int16),
                     channels=("a", "b", "c"), subject="s1", session="cw", trial=1)


def _huge_member_npz(path, name="emg"):
    """An archive whose member declares 10^12 float64 values and holds a few bytes."""
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": "<f8", "fortran_order": False, "shape": (10 ** 12,)})
    with zipfile.ZipFile(path, "w") as z:
        z.writestr(f"{name}.npy", buf.getvalue() + bytes(64))
    return path


# --- the shared reader --------------------------------------------------------------------------

def test_read_npz_reads_what_numpy_writes(tmp_path):
    a = {"x": np.arange(12.0).reshape(3, 4), "f": np.asfortranarray(np.ones((2, 3), np.int16)),
         "s": np.str_("text"), "u": np.array(["ab", "c"]), "e": np.zeros((0, 2)), "b": np.array([True, False])}
    np.savez_compressed(tmp_path / "a.npz", **a)
    back = read_npz(tmp_path / "a.npz")
    assert set(back) == set(a)
    for k in a:
        assert back[k].dtype == np.asarray(a[k]).dtype and np.array_equal(back[k], a[k]), k
    assert back["f"].flags.f_contiguous
    assert set(read_npz(tmp_path / "a.npz", fields=("x", "missing"))) == {"x"}


def test_read_npz_refuses_huge_declared_sizes_without_allocating(tmp_path):
    # np.load allocates the declared 8 TB (MemoryError) or, for sizes that fit, gigabytes before
    # finding the data missing; read_npz compares the declared size with the member's first
    with pytest.raises(RecordingError, match=r"huge\.npz: field 'emg': declares 8000000000000 bytes"):
        read_npz(_huge_member_npz(tmp_path / "huge.npz"), RecordingError)


def test_read_npz_refuses_pickles_npy_files_and_bad_crcs(tmp_path):
    np.savez(tmp_path / "o.npz", o=np.array([{"a": 1}], dtype=object))
    with pytest.raises(ValueError, match=r"o\.npz: field 'o': holds Python objects"):
        read_npz(tmp_path / "o.npz")
    np.save(tmp_path / "plain.npy", np.arange(3))
    with pytest.raises(ValueError, match=r"plain\.npy: not an \.npz"):
        read_npz(tmp_path / "plain.npy")
    np.savez(tmp_path / "c.npz", x=np.arange(100.0))
    raw = bytearray((tmp_path / "c.npz").read_bytes())
    raw[200] ^= 0xFF  # inside the stored member: only its CRC-32 tells
    (tmp_path / "c.npz").write_bytes(bytes(raw))
    with pytest.raises(ValueError, match=r"c\.npz: field 'x': not readable .*CRC"):
        read_npz(tmp_path / "c.npz")


def test_checksum_covers_names_dtypes_shapes_and_bytes():
    base = {"a": np.arange(4.0), "b": np.str_("x")}
    ref = checksum(base)
    assert checksum({**base, "checksum": np.str_("whatever")}) == ref
    for other in ({**base, "a": np.arange(4.0).astype(np.float32)}, {**base, "a": np.arange(4.0).reshape(2, 2)},
                  {**base, "c": np.arange(0)}, {"a": base["a"]}, {"a2": base["a"], "b": base["b"]}):
        assert checksum(other) != ref


# --- EMG recordings: format version 2 with a checksum --------------------------------------------

def test_recordings_carry_a_checksum_and_version_1_files_still_read(tmp_path):
    path = write_recording(tmp_path / "r.npz", _recording())
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    assert int(arrays["format_version"]) == 2 and str(arrays["checksum"]) == checksum(arrays)
    changed = {**arrays, "emg": arrays["emg"] + 1e-9}
    np.savez(tmp_path / "changed.npz", **changed)
    with pytest.raises(RecordingError, match=r"changed\.npz: field 'checksum': does not match"):
        read_recording(tmp_path / "changed.npz")
    np.savez(tmp_path / "nosum.npz", **{k: v for k, v in arrays.items() if k != "checksum"})
    with pytest.raises(RecordingError, match=r"nosum\.npz: field 'checksum': missing"):
        read_recording(tmp_path / "nosum.npz")
    v1 = {k: v for k, v in arrays.items() if k != "checksum"}
    v1["format_version"] = np.int64(1)
    np.savez(tmp_path / "v1.npz", **v1)
    assert read_recording(tmp_path / "v1.npz").trial == 1
    # a checksum is verified whatever the version says (the fuzz suite: deleting format_version
    # from a version 2 file made it read as version 1, unverified)
    np.savez(tmp_path / "nover.npz", **{k: v for k, v in arrays.items() if k != "format_version"})
    with pytest.raises(RecordingError, match=r"nover\.npz: field 'checksum': does not match"):
        read_recording(tmp_path / "nover.npz")
    np.savez(tmp_path / "v9.npz", **{**arrays, "format_version": np.int64(9)})
    with pytest.raises(RecordingError, match=r"v9\.npz: field 'format_version': 9; this code reads 1\.\.2"):
        read_recording(tmp_path / "v9.npz")


def test_recording_loaders_with_huge_or_odd_fields(tmp_path):
    with pytest.raises(RecordingError, match=r"huge\.npz: field 'emg': declares"):
        read_recording(_huge_member_npz(tmp_path / "huge.npz"))
    path = write_recording(tmp_path / "r.npz", _recording())
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    np.savez(tmp_path / "t.npz", **{**arrays, "trial": np.str_("two")})
    with pytest.raises(RecordingError, match=r"t\.npz: field 'trial'"):  # was a bare ValueError
        read_info(tmp_path / "t.npz")
    np.savez(tmp_path / "v.npz", **{**arrays, "format_version": np.str_("2")})
    with pytest.raises(RecordingError, match=r"v\.npz: field 'format_version': must be an integer"):
        read_recording(tmp_path / "v.npz")


# --- sessions --------------------------------------------------------------------------------------

def test_session_metadata_with_odd_trial_values_names_the_field(tmp_path):
    from intent.sessions import SessionError, read_session, write_session
    from test_sessions import small_session

    path = write_session(tmp_path / "s.npz", small_session())
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads(str(arrays["meta_json"]))
    for bad in ("three", 1e400):  # int("three") / int(inf) escaped as ValueError / OverflowError
        meta["trials"][0]["label"] = bad
        arrays["meta_json"] = np.str_(json.dumps(meta))
        arrays["checksum"] = np.str_(checksum(arrays))
        np.savez(tmp_path / "m.npz", **arrays)
        with pytest.raises(SessionError, match=r"m\.npz: field 'meta_json': malformed trial"):
            read_session(tmp_path / "m.npz")


# --- per-trial results -----------------------------------------------------------------------------

def _trial_file(tmp_path):
    from envs.protocol_run import TrialKey, save_trial

    packed = {"meta": {"fused": {"outcome": "success", "commands": [], "applied": [], "events": {}, "wall": 0.1}},
              "arrays": {"fused/log/t": np.arange(3.0), "fused/truth_phase": np.zeros(3, np.int8),
                         "fused/truth_column": np.zeros(3, np.int8), "fused/step_latency_ms": np.ones(3)}}
    path = tmp_path / "trial.npz"
    save_trial(path, TrialKey(0, "cw", 0, "die", 1), "K", packed)
    return path


def _resave(path, out, **changes):
    import hashlib

    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    arrays.update(changes)
    arrays = {k: v for k, v in arrays.items() if v is not None}
    digest = hashlib.sha256(str(arrays["header"]).encode())
    for k in sorted(arrays):
        if k not in ("header", "sha256"):
            digest.update(k.encode())
            digest.update(np.ascontiguousarray(arrays[k]).tobytes())
    arrays["sha256"] = np.str_(digest.hexdigest())
    np.savez(out, **arrays)
    return out


def test_trial_results_of_the_wrong_kind_are_trial_file_errors(tmp_path):
    from envs.protocol_run import TrialFileError, load_trial

    path = _trial_file(tmp_path)
    assert load_trial(path, "K")["policies"]["fused"]["outcome"] == "success"
    header = json.loads(str(np.load(path)["header"]))
    cases = [  # each raised AttributeError, TypeError or KeyError before
        (_resave(path, tmp_path / "list.npz", header=np.str_(json.dumps([1, 2]))), "field 'header': must be a JSON object"),
        (_resave(path, tmp_path / "nopol.npz", header=np.str_(json.dumps({**header, "policies": None}))),
         "field 'header': entry 'policies'"),
        (_resave(path, tmp_path / "noarr.npz", **{"fused/step_latency_ms": None}),
         "field 'fused/step_latency_ms': missing"),
    ]
    for p, match in cases:
        with pytest.raises(TrialFileError, match=rf"{p.name}: {match}"):
            load_trial(p, "K")
    np.save(tmp_path / "plain.npy", np.arange(3))  # np.load returns an array, not an archive
    with pytest.raises(TrialFileError, match=r"plain\.npy: not an \.npz"):
        load_trial(tmp_path / "plain.npy")


# --- frame sets ------------------------------------------------------------------------------------

def test_frame_set_with_scalar_or_text_fields_names_the_field(tmp_path):
    from intent.vision.dataset import FrameSet, FrameSetError
    from test_fuzz_files import frame_set_file

    path = frame_set_file.__wrapped__(tmp_path)
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    for name, value, match in (("boxes", np.asarray(1e300), "field 'boxes'"),        # len() of a 0-d array
                               ("object_names", np.str_("die"), "field 'object_names'"),
                               ("t", np.str_("text"), "field 't': must be numeric"),   # a bare ValueError
                               ("format_version", np.str_("x"), "field 'format_version'")):
        bad = {**arrays, name: value}
        bad["checksum"] = np.str_(checksum(bad))
        np.savez(tmp_path / "bad.npz", **bad)
        with pytest.raises(FrameSetError, match=rf"bad\.npz: {match}"):
            FrameSet.load(tmp_path / "bad.npz")


# --- gaze files -----------------------------------------------------------------------------------

def test_gaze_files_that_are_not_utf8_or_hold_huge_numbers(tmp_path):
    from intent.vision.gaze_io import GazeFormatError, read_info, read_pupil_gaze

    (tmp_path / "gaze_positions.csv").write_bytes(b"\x80\x81gaze_timestamp,confidence\n")
    with pytest.raises(GazeFormatError, match=r"gaze_positions\.csv: not a UTF-8 text file"):
        read_pupil_gaze(tmp_path / "gaze_positions.csv")  # was a bare UnicodeDecodeError
    (tmp_path / "info.player.json").write_bytes(b'{"start_time_synced_s": \xff}')
    with pytest.raises(GazeFormatError, match=r"info\.player\.json: not valid JSON"):
        read_info(tmp_path / "info.player.json")
    (tmp_path / "info.player.json").write_text('{"start_time_synced_s": 1' + "0" * 400 + ', "start_time_system_s": 1}')
    with pytest.raises(GazeFormatError, match=r"info\.player\.json: field 'start_time_synced_s': must be a finite"):
        read_info(tmp_path / "info.player.json")  # was an OverflowError


# --- EMG model files -------------------------------------------------------------------------------

def test_model_files_carry_a_checksum_and_version_1_files_still_read(tmp_path):
    import skops.io as sio

    from intent.emg.classifier import ForestParams, ModelFileError, load_model, save_model, train_emg_model
    from intent.emg.config import EmgConfig

    rng = np.random.default_rng(0)
    X = rng.standard_normal((90, 6))
    model = train_emg_model(X, rng.integers(0, 4, 90), rng.choice([2, 6], 90), EmgConfig.generic(2, fs=1000.0),
                            params=ForestParams(n_estimators=2, max_depth=3), seed=1)
    path = save_model(model, tmp_path / "m.skops")
    payload = sio.load(path, trusted=sorted(sio.get_untrusted_types(file=path)))
    assert payload["format_version"] == 2 and len(payload["checksum"]) == 64
    np.testing.assert_array_equal(load_model(path).gesture_proba(X), model.gesture_proba(X))
    tree = payload["gesture"].estimators_[0].tree_
    tree.threshold[0] += 1.0  # one split moved: the zip CRCs are fine, the checksum is not
    sio.dump(payload, tmp_path / "moved.skops")
    with pytest.raises(ModelFileError, match=r"moved\.skops: field 'checksum': missing or does not match"):
        load_model(tmp_path / "moved.skops")
    v1 = {**payload, "format_version": 1}
    del v1["checksum"]
    sio.dump(v1, tmp_path / "v1.skops")
    assert load_model(tmp_path / "v1.skops").config.n_channels == 2


# --- XDF files: format 2 carries the session's checksum --------------------------------------------

def test_xdf_sample_changed_in_place_is_refused(tmp_path):
    pytest.importorskip("pyxdf")
    from intent.session_xdf import read_xdf, write_xdf
    from intent.sessions import SessionError
    from test_fuzz_files import small_session

    s = small_session()
    path = write_xdf(s, tmp_path / "s.xdf")
    assert checksum(read_xdf(path).arrays()) == checksum(s.arrays())
    raw = path.read_bytes()
    value = np.float64(77.0).tobytes()  # one EMG sample; XDF itself has no checksum: this read back silently
    assert raw.count(value) == 1
    (tmp_path / "changed.xdf").write_bytes(raw.replace(value, np.float64(78.0).tobytes()))
    with pytest.raises(SessionError, match=r"changed\.xdf: field 'graspfusion_session': session_checksum"):
        read_xdf(tmp_path / "changed.xdf")


# --- ROS bags: format 2 carries checksums of its metadata and of each stream's values ---------------

def test_bag_values_changed_in_place_are_refused(tmp_path):
    pytest.importorskip("rosbags")
    from intent.session_rosbag import read_bag, write_bag
    from intent.sessions import SessionError
    from test_fuzz_files import small_session

    path = write_bag(small_session(), tmp_path / "s.bag", version=1)
    raw = path.read_bytes()
    value = np.float64(77.0).tobytes()  # one EMG sample: before version 2 this read back silently
    assert raw.count(value) == 1
    (tmp_path / "emg.bag").write_bytes(raw.replace(value, np.float64(78.0).tobytes()))
    with pytest.raises(SessionError, match=r"emg\.bag: topic '/emg'.*stream_checksums"):
        read_bag(tmp_path / "emg.bag")
    assert raw.count(b'"subject": "p7"') == 1  # the metadata's JSON, changed to other valid JSON
    (tmp_path / "meta.bag").write_bytes(raw.replace(b'"subject": "p7"', b'"subject": "p8"'))
    with pytest.raises(SessionError, match=r"meta\.bag: topic '/session/meta'.*checksum"):
        read_bag(tmp_path / "meta.bag")


def test_bag_stamp_moved_in_place_is_refused(tmp_path):
    """A header stamp moved by 1 ns, order kept: found by the fuzz suite loading silently (an MCAP
    bag); the stamps' checksum catches it."""
    import struct

    pytest.importorskip("rosbags")
    from intent.session_rosbag import read_bag, write_bag
    from intent.sessions import SessionError
    from test_fuzz_files import small_session

    path = write_bag(small_session(), tmp_path / "s.bag", version=1)
    raw = path.read_bytes()
    stamp = struct.pack("<II", 10, 100_000_000)  # 10.1 s: the second gaze sample and the reach event
    assert raw.count(stamp) >= 2
    (tmp_path / "moved.bag").write_bytes(raw.replace(stamp, struct.pack("<II", 10, 100_000_001)))
    with pytest.raises(SessionError, match=r"moved\.bag: topic '/(gaze|events)'.*stamp"):
        read_bag(tmp_path / "moved.bag")


def test_bag_that_lost_messages_against_its_index_is_refused(tmp_path):
    """Found by the long fuzz profile: a damaged .db3 that lost its metadata message read as a rig's
    bag (no metadata: times shifted to another clock, trials from cues) without a word."""
    import shutil
    import sqlite3

    pytest.importorskip("rosbags")
    from intent.session_rosbag import read_bag, write_bag
    from intent.sessions import SessionError
    from test_fuzz_files import small_session

    good = write_bag(small_session(), tmp_path / "good", version=2, storage="sqlite3")
    for topic in ("/session/meta", "/gaze"):
        bag = tmp_path / f"lost{topic.replace('/', '_')}"
        shutil.copytree(good, bag)
        db = next(bag.glob("*.db3"))
        with sqlite3.connect(db) as con:
            con.execute("DELETE FROM messages WHERE id = (SELECT MIN(m.id) FROM messages m JOIN topics t "
                        "ON m.topic_id = t.id WHERE t.name = ?)", (topic,))
        con.close()
        with pytest.raises(SessionError, match=rf"{bag.name}: topic '{topic}': its index declares \d+ messages"):
            read_bag(bag)
