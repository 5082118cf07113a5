"""Recording files: round trip, validation messages, lazy data sets, the text importer."""

import importlib.util
import os
import sys
from pathlib import Path

import numpy as np
import pytest

from intent.emg.dataset import (
    EmgDataset, ImportSpec, Recording, RecordingError, import_text_recordings, read_recording, write_recording,
)

SCRIPTS = Path(__file__).resolve().parents[1] / "scripts"


def load_script(name):
    if str(SCRIPTS) not in sys.path:  # the scripts import their sibling _common
        sys.path.insert(0, str(SCRIPTS))
    spec = importlib.util.spec_from_file_location(name, SCRIPTS / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def make_recording(n=300, c=3, label=6, subject="s1", trial=2, phase=True, kind="trial", seed=0):
    rng = np.random.default_rng(seed)
    lab = np.zeros(n, dtype=np.int16)
    lab[100:] = label
    ph = np.repeat([0, 1, 2, 3], [100, 70, 80, n - 250]).astype(np.int16) if phase else None
    return Recording(emg=rng.standard_normal((n, c)), fs=1562.5, label=lab, channels=("a", "b", "c")[:c],
                     subject=subject, session="cw", trial=trial, phase=ph, kind=kind)


def test_round_trip_and_atomic_write(tmp_path):
    rec = make_recording()
    path = write_recording(tmp_path / "r.npz", rec)
    assert os.listdir(tmp_path) == ["r.npz"]
    back = read_recording(path)
    np.testing.assert_array_equal(back.emg, rec.emg)
    np.testing.assert_array_equal(back.label, rec.label)
    np.testing.assert_array_equal(back.phase, rec.phase)
    assert (back.fs, back.channels, back.subject, back.session, back.trial, back.kind) == (
        1562.5, ("a", "b", "c"), "s1", "cw", 2, "trial")
    assert back.grasp_label == 6 and back.source == str(path)
    with np.load(path, allow_pickle=False) as z:  # readable without pickle
        assert set(z.files) >= {"emg", "fs", "label", "channels", "subject", "session", "trial"}


def test_validation_errors_name_file_and_field(tmp_path):
    good = make_recording()
    arrays = dict(emg=good.emg, fs=good.fs, label=good.label, channels=np.array(good.channels),
                  subject="s1", session="cw", trial=2)

    def write(name, **changes):
        a = {**arrays, **changes}
        a = {k: v for k, v in a.items() if v is not None}
        np.savez(tmp_path / name, **a)
        return tmp_path / name

    emg = good.emg.copy()
    emg[17, 2] = np.nan
    cases = [
        (write("nan.npz", emg=emg), r"nan\.npz: field 'emg': 1 NaN/inf value\(s\), first at sample 17, channel 2"),
        (write("short_label.npz", label=good.label[:-5]), r"short_label\.npz: field 'label': has 295 values but emg has 300"),
        (write("bad_label.npz", label=np.full(300, 14)), r"bad_label\.npz: field 'label': value 14 at sample 0"),
        (write("no_fs.npz", fs=None), r"no_fs\.npz: field 'fs': missing"),
        (write("neg_fs.npz", fs=-3.0), r"neg_fs\.npz: field 'fs': must be a positive"),
        (write("chan.npz", channels=np.array(["a", "b"])), r"chan\.npz: field 'channels': 2 names for 3"),
        (write("empty_emg.npz", emg=np.zeros((0, 3)), label=np.zeros(0)), r"empty_emg\.npz: field 'emg': recording has no samples"),
        (write("phase.npz", phase=np.full(300, 4)), r"phase\.npz: field 'phase': value 4"),
        (write("objects.npz", subject=np.array([{"a": 1}], dtype=object)), r"objects\.npz: field 'subject': holds Python objects .* never done"),
    ]
    for path, message in cases:
        with pytest.raises(RecordingError, match=message):
            read_recording(path)
    (tmp_path / "empty.npz").write_bytes(b"")
    with pytest.raises(RecordingError, match=r"empty\.npz: file is empty"):
        read_recording(tmp_path / "empty.npz")
    full = write_recording(tmp_path / "full.npz", good).read_bytes()
    (tmp_path / "truncated.npz").write_bytes(full[: len(full) // 2])
    with pytest.raises(RecordingError, match=r"truncated\.npz: not an \.npz \(zip\) archive: truncated, damaged"):
        read_recording(tmp_path / "truncated.npz")
    with pytest.raises(RecordingError, match="several grasp labels"):
        lab = good.label.copy()
        lab[-10:] = 3
        Recording(good.emg, good.fs, lab, good.channels, "s", "x", 0).grasp_label


def test_dataset_is_lazy_and_filters_by_subject(tmp_path):
    for subject in ("s1", "s2"):
        for trial in range(3):
            write_recording(tmp_path / subject / f"t{trial}.npz", make_recording(subject=subject, trial=trial))
    write_recording(tmp_path / "s1" / "mvc.npz", make_recording(subject="s1", kind="mvc", phase=False))
    good = (tmp_path / "s2" / "t1.npz").read_bytes()
    (tmp_path / "s2" / "t1.npz").write_bytes(b"broken")
    ds = EmgDataset(tmp_path)
    assert len(ds) == 7  # listing reads nothing
    with pytest.raises(RecordingError, match=r"s2/t1\.npz: not an \.npz \(zip\) archive"):
        ds.subjects()  # ids are read on demand, and a broken file is named
    (tmp_path / "s2" / "t1.npz").write_bytes(good)
    ds = EmgDataset(tmp_path)
    assert ds.subjects() == ["s1", "s2"]
    s1 = ds.filter(subject="s1")
    assert [i.trial for i in s1.filter(kind="trial").infos] == [0, 1, 2]
    assert len(s1.filter(kind="mvc")) == 1
    assert all(r.subject == "s1" for r in s1)


def write_csv(path, data, header=None, delimiter=","):
    lines = [delimiter.join(header)] if header else []
    lines += [delimiter.join(f"{v:.6g}" for v in row) for row in data]
    path.write_text("\n".join(lines) + "\n")


def test_text_importer(tmp_path):
    src = tmp_path / "raw"
    src.mkdir()
    rng = np.random.default_rng(0)
    write_csv(src / "S3_G06_R2.csv", rng.standard_normal((200, 3)), header=["t", "m1", "m2"])
    write_csv(src / "S3_Gtip_pinch_R3.txt", rng.standard_normal((150, 3)), delimiter=" ")
    write_csv(src / "S3_MVC.csv", rng.standard_normal((100, 3)))
    write_csv(src / "notes.csv", [[1, 2]])
    spec = ImportSpec(fs=2000.0, regex=r"S(?P<subject>\d+)_G(?P<label>[a-z_0-9]+)_R(?P<trial>\d+)",
                      mvc_regex="MVC", usecols=(1, 2), subject="3")
    written, skipped = import_text_recordings(src, tmp_path / "out", spec)
    assert [p.name for p in skipped] == ["notes.csv"]
    recs = {p.stem: read_recording(p) for p in written}
    a = recs["S3_G06_R2"]
    assert a.channels == ("m1", "m2") and a.emg.shape == (200, 2) and a.grasp_label == 6 and a.trial == 2
    assert a.subject == "3" and a.fs == 2000.0 and np.all(a.label == 6)
    assert recs["S3_Gtip_pinch_R3"].grasp_label == 6 and recs["S3_Gtip_pinch_R3"].channels == ("ch0", "ch1")
    assert recs["S3_MVC"].kind == "mvc" and recs["S3_MVC"].grasp_label == 0


def test_importer_errors_and_cli(tmp_path, capsys):
    src = tmp_path / "raw"
    src.mkdir()
    write_csv(src / "g2_r1.csv", np.ones((20, 2)))
    (src / "g3_r1.csv").write_text("1,2\n3,4\n5\n")  # truncated last row
    main = load_script("import_emg").main
    rc = main([str(src), str(tmp_path / "out"), "--fs", "1000", "--regex", r"g(?P<label>\d+)_r(?P<trial>\d+)"])
    assert rc == 2
    assert "g3_r1.csv: field 'emg': not a numeric table" in capsys.readouterr().err
    (src / "g3_r1.csv").unlink()
    (src / "g99_r1.csv").write_text("1,2\n")
    rc = main([str(src), str(tmp_path / "out"), "--fs", "1000", "--regex", r"g(?P<label>\d+)_r(?P<trial>\d+)"])
    assert rc == 2 and "g99_r1.csv: field 'label'" in capsys.readouterr().err
    (src / "g99_r1.csv").unlink()
    rc = main([str(src), str(tmp_path / "out"), "--fs", "1000", "--regex", r"g(?P<label>\d+)_r(?P<trial>\d+)",
               "--label-map", "2=lateral"])
    assert rc == 0
    assert read_recording(tmp_path / "out" / "0" / "g2_r1.npz").grasp_label == 11


def test_opensignals_text_export_imports_with_its_comment_header(tmp_path):
    """OpenSignals (PLUX) text exports: three '#' header lines (the second JSON), then tab-separated
    rows 'nSeq DI CH1 CH2 CH3' each ending in a tab; EMG in columns 2 and 3."""
    rng = np.random.default_rng(5)
    counts = np.round(32768 + 300 * rng.standard_normal((1500, 2))).astype(int)
    rows = [f"{i}\t0\t{a}\t{b}\t{33000 + i % 7}\t" for i, (a, b) in enumerate(counts)]
    src = tmp_path / "src"
    src.mkdir()
    header = ['# OpenSignals Text File Format',
              '# {"00:07:80:4D:2E:AD": {"sensor": ["EMG", "EMG", "XYZ"], "sampling rate": 1000, '
              '"column": ["nSeq", "DI", "CH1", "CH2", "CH3"], "comments": "stone | ch1 ch2 [trial 1]"}}',
              '# EndOfHeader']
    (src / "stone_1.txt").write_text("\n".join(header + rows) + "\n")
    spec = ImportSpec(fs=1000.0, regex=r"(?P<label>[a-z_]+)_(?P<trial>\d+)", channels=("FDS", "ADP"),
                      usecols=(2, 3), delimiter="\t", subject="plux", label_map={"stone": "1"})
    written, skipped = import_text_recordings(src, tmp_path / "out", spec)
    assert len(written) == 1 and not skipped
    rec = read_recording(written[0])
    assert rec.channels == ("FDS", "ADP") and rec.fs == 1000.0 and rec.emg.shape == (1500, 2)
    np.testing.assert_array_equal(rec.emg, counts.astype(rec.emg.dtype))
    assert np.all(rec.label == 1)
