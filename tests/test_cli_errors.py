"""Command-line errors the fuzz suite (tests/test_fuzz_cli.py) found: each of these printed a
traceback (or was accepted and failed minutes later) before; now each exits with status 2 and
one ``NAME: error: ...`` line naming the option or file."""

from __future__ import annotations

import pytest

from test_fuzz_cli import _reached, inputs, run_cli  # noqa: F401  (inputs: the fixture)


def _error(name, argv, monkeypatch, patches=None):
    status, stderr = run_cli(name, argv, patches or {}, monkeypatch)
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    assert status == 2 and "Traceback" not in stderr, (status, stderr)
    assert lines[-1].startswith(f"{name}: error: ") or lines[-1].startswith(f"{name}.py: error: "), stderr
    return lines[-1]


def test_import_emg_option_errors(inputs, monkeypatch):
    base = [str(inputs / "csv"), str(inputs / "out" / "e"), "--fs", "1000", "--regex", r"S(?P<subject>\d+)"]
    assert "--label-map expects SRC=DST, got 'nokey'" in _error("import_emg", base + ["--label-map", "nokey"],
                                                                monkeypatch)
    assert "--regex '(' is not a regular expression" in _error("import_emg", base[:-1] + ["("], monkeypatch)
    assert "--mvc-regex '[a-' is not" in _error("import_emg", base + ["--mvc-regex", "[a-"], monkeypatch)
    assert "file pattern '/abs/*.csv'" in _error("import_emg", base + ["--glob", "/abs/*.csv"], monkeypatch)


def test_segment_option_errors(inputs, monkeypatch):
    rec = str(inputs / "data" / "s0" / "rec.npz")
    assert "lambda must be finite" in _error("segment", [rec, "--lam", "nan"], monkeypatch)
    assert "folder" in _error("segment", [rec, "--json", str(inputs / "folder")], monkeypatch)


def test_evaluate_emg_settings_are_checked_before_the_data_is_read(inputs, monkeypatch):
    base = [str(inputs / "data"), "--json", str(inputs / "out" / "ev.json")]
    patches = {"prepare_subject": _reached}  # reaching the work would be a failure: it must stop before
    for extra, message in ((["--folds", "1"], "need at least 2 folds"), (["--lam", "nan"], "lambda must be finite"),
                           (["--max-depth", "0"], "max_depth must be an integer >= 1"),
                           (["--n-estimators", "0"], "n_estimators must be an integer >= 1")):
        assert message in _error("evaluate_emg", base + extra, monkeypatch, patches)


@pytest.mark.parametrize("extra, message", [
    (["--grip-wait", "nan"], "--grip-wait must be a finite number"), (["--grip-wait=-1"], "--grip-wait must be"),
    (["--examples=-1"], "--examples must be >= 0"), (["--seed=-1"], "--seed must be >= 0"),
    (["--emg-preset", "bogus"], "--emg-preset: unknown preset 'bogus'"),
])
def test_run_protocol_options_are_checked_before_the_work(inputs, monkeypatch, extra, message):
    argv = ["--preset", "tiny", "--out", str(inputs / "out" / "run"), "--no-progress"] + extra
    assert message in _error("run_protocol", argv, monkeypatch, {"envs.protocol_run.prepare_decoders": _reached})


def test_run_protocol_damaged_detector_and_out_file(inputs, monkeypatch):
    argv = ["--preset", "tiny", "--no-progress"]
    patches = {"envs.protocol_run.prepare_decoders": _reached}
    line = _error("run_protocol", argv + ["--out", str(inputs / "out" / "r"), "--detector", str(inputs / "garbage.bin")],
                  monkeypatch, patches)
    assert "garbage.bin: not a readable detector checkpoint" in line
    assert "garbage.bin" in _error("run_protocol", argv + ["--out", str(inputs / "garbage.bin")], monkeypatch, patches)


def test_config_files_of_the_bench_and_study_scripts_are_read_first(inputs, monkeypatch):
    # both read their JSON only after minutes of work, and a bad one ended in a traceback
    patches = {"envs.loop_bench.measure": _reached, "envs.protocol_run.prepare_decoders": _reached}
    for path in (inputs / "missing.json", inputs / "garbage.bin", inputs / "mapping.json"):
        line = _error("bench_loop", ["--paper-report", str(path), "--json", str(inputs / "out" / "b.json")],
                      monkeypatch, patches)
        assert "--paper-report" in line and (path.name in line or "not a protocol report" in line)
        line = _error("study_timing", ["controller", "--tolerance", str(path), "--json", str(inputs / "out" / "t.json")],
                      monkeypatch, patches)
        assert "--tolerance" in line and (path.name in line or "not the tolerance study" in line)
