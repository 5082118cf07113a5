"""Pupil Capture / Player gaze import (intent/vision/gaze_io.py): round trip, clock alignment,
and errors that name the file and the field."""

import json

import numpy as np
import pytest

from intent.vision.gaze_io import (GazeFormatError, GazeSamples, image_to_norm, norm_to_image, read_pupil_gaze,
                                   write_pupil_gaze)

HEADER = "gaze_timestamp,world_index,confidence,norm_pos_x,norm_pos_y,base_data,gaze_point_3d_x\n"


def write(path, text):
    path.write_text(text, encoding="utf-8")
    return path


def samples(n=240, t0=0.0):
    rng = np.random.default_rng(3)
    t = t0 + np.arange(n) / 120.0
    xy = rng.uniform(0, 1, (n, 2))
    conf = rng.uniform(0, 1, n)
    conf[10:30] = 0.0
    return GazeSamples(t, xy, conf)


def test_round_trip(tmp_path):
    s = samples()
    p = write_pupil_gaze(tmp_path / "gaze_positions.csv", s, pupil_offset=12345.678)
    back = read_pupil_gaze(p, offset=-12345.678)
    np.testing.assert_allclose(back.t, s.t, atol=1e-9)
    np.testing.assert_array_equal(back.xy, s.xy)
    np.testing.assert_array_equal(back.confidence, s.confidence)
    assert back.rate == pytest.approx(120.0)
    assert back.source == str(p)
    # default alignment without an info file: seconds since the first sample
    rel = read_pupil_gaze(p)
    assert rel.t[0] == 0.0 and rel.clock == "s since the first gaze sample"


def test_alignment_with_info_file(tmp_path):
    rec = tmp_path / "recording"
    export = rec / "exports" / "000"
    export.mkdir(parents=True)
    (rec / "info.player.json").write_text(json.dumps({"start_time_synced_s": 1000.0, "start_time_system_s": 1.7e9}))
    write(export / "gaze_positions.csv", HEADER + "1000.5,0,0.9,0.25,0.75,,0\n1001.0,1,0.95,0.5,0.5,,0\n")
    g = read_pupil_gaze(export / "gaze_positions.csv")
    np.testing.assert_allclose(g.t, [0.5, 1.0])  # since the Pupil recording's start
    # a recording (e.g. EMG) that started 0.2 s after the Pupil recording, on the system clock
    g2 = read_pupil_gaze(export / "gaze_positions.csv", recording_start_system=1.7e9 + 0.2)
    np.testing.assert_allclose(g2.t, [0.3, 0.8], atol=1e-6)
    assert "recording clock" in g2.clock


def test_old_timestamp_column_and_extra_columns(tmp_path):
    p = write(tmp_path / "g.csv", "timestamp,index,confidence,norm_pos_x,norm_pos_y,extra\n5,0,1,0.1,0.2,x\n6,1,0.5,0.3,0.4,y\n")
    g = read_pupil_gaze(p, offset=-5)
    np.testing.assert_allclose(g.t, [0, 1])
    np.testing.assert_allclose(g.xy, [[0.1, 0.2], [0.3, 0.4]])


def test_at_holds_the_latest_sample(tmp_path):
    g = GazeSamples([0.0, 0.1, 0.2], [[0.1, 0.1], [0.2, 0.2], [0.3, 0.3]], [1.0, 0.8, 0.9])
    xy, c = g.at([-0.05, 0.0, 0.15, 0.2, 0.5], max_age=0.1)
    np.testing.assert_allclose(c, [0.0, 1.0, 0.8, 0.9, 0.0])
    np.testing.assert_allclose(xy[2], [0.2, 0.2])
    assert np.isnan(xy[0]).all() and np.isnan(xy[4]).all()


def test_missing_columns_name_file_and_field(tmp_path):
    p = write(tmp_path / "gaze_positions.csv", "gaze_timestamp,confidence,norm_pos_x\n0,1,0.5\n")
    with pytest.raises(GazeFormatError, match=r"gaze_positions\.csv: field 'norm_pos_y': missing column"):
        read_pupil_gaze(p)
    p = write(tmp_path / "b.csv", "world_index,confidence,norm_pos_x,norm_pos_y\n0,1,0.5,0.5\n")
    with pytest.raises(GazeFormatError, match=r"b\.csv: field 'gaze_timestamp'"):
        read_pupil_gaze(p)


def test_non_monotonic_timestamps(tmp_path):
    p = write(tmp_path / "gaze_positions.csv", HEADER + "1.0,0,1,0.5,0.5,,0\n1.1,0,1,0.5,0.5,,0\n1.05,0,1,0.5,0.5,,0\n")
    with pytest.raises(GazeFormatError, match=r"field 'gaze_timestamp': timestamps are not monotonic: row 4"):
        read_pupil_gaze(p)


def test_bad_values(tmp_path):
    p = write(tmp_path / "g.csv", HEADER + "1.0,0,1,abc,0.5,,0\n")
    with pytest.raises(GazeFormatError, match=r"g\.csv: field 'norm_pos_x': line 2: not a number: 'abc'"):
        read_pupil_gaze(p)
    p = write(tmp_path / "h.csv", HEADER + "1.0,0,1.7,0.5,0.5,,0\n")
    with pytest.raises(GazeFormatError, match=r"h\.csv: field 'confidence': must be in \[0, 1\]"):
        read_pupil_gaze(p)
    p = write(tmp_path / "i.csv", HEADER + "1.0,0,1,nan,0.5,,0\n")
    with pytest.raises(GazeFormatError, match=r"field 'norm_pos_x': not a finite number"):
        read_pupil_gaze(p)
    p = write(tmp_path / "e.csv", "")
    with pytest.raises(GazeFormatError, match=r"e\.csv: empty file"):
        read_pupil_gaze(p)
    p = write(tmp_path / "f.csv", HEADER)
    with pytest.raises(GazeFormatError, match=r"f\.csv: no gaze samples"):
        read_pupil_gaze(p)
    with pytest.raises(GazeFormatError, match=r"nope\.csv: cannot read"):
        read_pupil_gaze(tmp_path / "nope.csv")
    p = write(tmp_path / "j.csv", HEADER + "1.0,0,1,0.5,0.5,,0\n")
    with pytest.raises(GazeFormatError, match=r"info\.player\.json"):
        read_pupil_gaze(p, recording_start_system=5.0)
    info = write(tmp_path / "info.player.json", json.dumps({"start_time_synced_s": "x"}))
    with pytest.raises(GazeFormatError, match=r"info\.player\.json: field 'start_time_synced_s'"):
        read_pupil_gaze(p, recording_start_system=5.0, info=info)


def test_coordinates():
    XY = norm_to_image([[0.0, 1.0], [1.0, 0.0], [0.5, 0.5]], 320, 180)
    np.testing.assert_allclose(XY, [[0, 0], [320, 180], [160, 90]])  # bottom-left origin -> top-left
    np.testing.assert_allclose(image_to_norm(XY, 320, 180), [[0.0, 1.0], [1.0, 0.0], [0.5, 0.5]])
