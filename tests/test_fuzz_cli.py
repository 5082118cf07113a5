"""Fuzz suite, command lines: each script's options given invalid numbers, choices and paths
(one bad value among otherwise valid arguments, so the bad one is what is judged).  The script
must answer like argparse does -- exit status 2 and a last stderr line ``NAME: error: ...``,
no traceback -- or, for a value that is merely unusual (a negative seed, a zero), accept it and
run cleanly.  Where a script would start minutes of work, the first expensive stage is replaced
by a sentinel: reaching it means the options were accepted."""

from __future__ import annotations

import contextlib
import io
import re
import sys
from pathlib import Path

import pytest
from hypothesis import given, strategies as st

from fuzz_support import COUNTS, no_hang
from test_emg_dataset import load_script

BAD_INT = ["x", "1.5", "", "1e400", "0x10", "-1", "0", str(2 ** 70)]
BAD_FLOAT = ["x", "", "nan", "inf", "-inf", "-1", "0", "1e400", "1,5"]
#: values no option of that type may accept
NEVER_INT = {"x", "1.5", "", "1e400", "0x10"}
NEVER_FLOAT = {"x", "", "1,5"}


class Reached(Exception):
    """The sentinel: the script got past its checks to the real work."""


def _reached(*args, **kwargs):
    raise Reached


@pytest.fixture(scope="module")
def inputs(tmp_path_factory):
    from intent.emg.dataset import write_recording
    from intent.sessions import write_session
    from test_fuzz_files import small_recording, small_session

    d = tmp_path_factory.mktemp("cli")
    (d / "garbage.bin").write_bytes(b"\x00\xffnot a file of any kind" * 7)
    (d / "folder").mkdir()
    write_session(d / "session.npz", small_session())
    write_recording(d / "data" / "s0" / "rec.npz", small_recording())
    (d / "csv").mkdir()
    (d / "csv" / "S1_rep0.csv").write_text("a,b\n" + "\n".join(f"{i},{-i}" for i in range(30)) + "\n")
    (d / "mapping.json").write_text('{"subject": "p1"}')
    return d


def _paths(d: Path):
    return [str(d / "missing" / "nothing.npz"), str(d / "folder"), str(d / "garbage.bin"), str(d / "session.npz"),
            str(d / "data" / "s0" / "rec.npz"), str(d / "mapping.json")]


def _scripts(d: Path):
    """name -> (base argv, {option: bad values}, values that must be refused, sentinels to patch)."""
    paths = _paths(d)
    out = d / "out"
    return {
        "import_emg": ([str(d / "csv"), str(out / "emg"), "--fs", "1000", "--regex", r"S(?P<subject>\d+)_rep(?P<trial>\d+)",
                        "--subject", "1", "--label-map", "a=1"],
                       {"--fs": BAD_FLOAT, "--label-column": BAD_INT + ["5", "-3"], "--usecols": ["x", "0,,9", "-5"],
                        "--regex": ["(", "[a-", "(?P<label>"], "--mvc-regex": ["("], "--glob": ["", "/abs/*.csv", "**"],
                        "--delimiter": ["", "ab", '"'], "--label-map": ["nokey", "=", "a=zz"], "--channels": ["", ",,"],
                        "SRC_DIR": paths[:3]},
                       {"--fs": NEVER_FLOAT | {"nan", "inf", "-inf", "-1", "0", "1e400"},
                        "--label-column": NEVER_INT, "--usecols": {"x", "-5"}, "--regex": {"(", "[a-"},
                        "--mvc-regex": {"("}, "--label-map": {"nokey", "a=zz"}, "SRC_DIR": {paths[0], paths[2]}}, {}),
        "import_session": ([paths[3], "--out", str(out / "s.npz")],
                           {"SOURCE": paths[:3], "--format": ["bogus", "xdf", "bag1", "bag2"],
                            "--mapping": paths[:3] + [paths[3]], "--out": [str(d / "folder"), str(d / "garbage.bin")]},
                           {"SOURCE": set(paths[:3]), "--format": {"bogus", "xdf", "bag1", "bag2"},
                            "--mapping": set(paths[:4]), "--out": {str(d / "folder")}}, {}),
        "export_session": (["--from", paths[3], "--to", "npz", "--out", str(out / "e.npz")],
                           {"--from": paths[:3] + [paths[4]], "--to": ["bogus"], "--buffer-samples": BAD_INT,
                            "--out": [str(d / "folder")]},
                           {"--from": set(paths[:3]) | {paths[4]}, "--to": {"bogus"}, "--buffer-samples": NEVER_INT,
                            "--out": {str(d / "folder")}}, {}),
        "segment": ([paths[4]],
                    {"RECORDING": paths[:4], "--k": BAD_INT + ["100000"], "--lam": BAD_FLOAT,
                     "--mode": ["bogus"], "--layout": ["bogus"], "--json": [str(d / "folder")]},
                    {"RECORDING": set(paths[:4]), "--k": NEVER_INT | {"-1"}, "--lam": NEVER_FLOAT | {"nan"},
                     "--mode": {"bogus"}, "--layout": {"bogus"}, "--json": {str(d / "folder")}}, {}),
        "evaluate_emg": ([str(d / "data"), "--json", str(out / "ev.json")],
                         {"DATASET": paths[:3], "--folds": BAD_INT, "--seed": BAD_INT, "--lam": BAD_FLOAT,
                          "--layout": ["bogus"], "--truth": ["bogus"], "--n-estimators": BAD_INT,
                          "--max-depth": BAD_INT, "--min-samples-leaf": BAD_INT},
                         {"DATASET": set(paths[:3]), "--folds": NEVER_INT | {"-1", "0"}, "--seed": NEVER_INT,
                          "--lam": NEVER_FLOAT | {"nan"}, "--layout": {"bogus"}, "--truth": {"bogus"},
                          "--n-estimators": NEVER_INT | {"-1", "0"}, "--max-depth": NEVER_INT | {"-1", "0"},
                          "--min-samples-leaf": NEVER_INT | {"-1", "0"}},
                         {"prepare_subject": _reached}),
        "run_protocol": (["--preset", "tiny", "--out", str(out / "run"), "--no-progress"],
                         {"--preset": ["bogus"], "--subjects": BAD_INT, "--objects": ["bogus"],
                          "--sessions": ["north"], "--fusion": ["bogus"], "--workers": BAD_INT, "--seed": BAD_INT,
                          "--emg-preset": ["bogus"], "--vision-every": BAD_INT, "--selection": ["bogus"],
                          "--grip-wait": BAD_FLOAT, "--replay": paths[:3], "--detector": paths[:4],
                          "--examples": BAD_INT, "--out": [str(d / "garbage.bin")]},
                         {"--preset": {"bogus"}, "--subjects": NEVER_INT | {"-1", "0"}, "--objects": {"bogus"},
                          "--sessions": {"north"}, "--fusion": {"bogus"}, "--workers": NEVER_INT | {"-1", "0"},
                          "--seed": NEVER_INT | {"-1"}, "--emg-preset": {"bogus"},
                          "--vision-every": NEVER_INT | {"-1", "0"}, "--selection": {"bogus"},
                          "--grip-wait": NEVER_FLOAT | {"nan", "inf", "-inf", "-1", "1e400"},
                          "--replay": set(paths[:3]), "--detector": set(paths[:4]),
                          "--examples": NEVER_INT | {"-1"}, "--out": {str(d / "garbage.bin")}},
                         {"envs.protocol_run.prepare_decoders": _reached}),
        "stream_session": ([paths[3], "--speed", "8"],
                           {"SESSION": paths[:3] + [paths[4]], "--speed": BAD_FLOAT, "--max-gap": BAD_FLOAT,
                            "--chunk-ms": BAD_FLOAT, "--wait": BAD_FLOAT, "--trials": BAD_INT + ["99"]},
                           {"SESSION": set(paths[:3]) | {paths[4]},
                            "--speed": NEVER_FLOAT | {"nan", "inf", "-inf", "-1", "0", "1e400"},
                            "--chunk-ms": NEVER_FLOAT | {"nan", "inf", "-inf", "-1", "0", "1e400"},
                            "--max-gap": NEVER_FLOAT | {"nan", "inf", "-inf", "-1", "0", "1e400"},
                            "--wait": NEVER_FLOAT | {"nan", "inf", "-inf", "-1", "1e400"},
                            "--trials": NEVER_INT | {"99"}},
                           {"envs.live.publish_session": _reached}),
        "emg_stats": ([paths[4], "--json", str(out / "st.json"), "--no-progress"],
                      {"RECORDINGS": paths[:4] + [f"x={paths[0]}"], "--limit": BAD_INT, "--seed": BAD_INT,
                       "--sweep-subjects": BAD_INT, "--sweep-seconds": BAD_FLOAT + ["0.3"], "--notch": ["bogus", "55"],
                       "--positions": paths[:3] + [paths[5]], "--json": [str(d / "folder")],
                       "--figure": [str(d / "folder")]},
                      {"RECORDINGS": set(paths[:4]) | {f"x={paths[0]}"}, "--limit": NEVER_INT | {"-1"},
                       "--seed": NEVER_INT, "--sweep-subjects": NEVER_INT | {"-1", "0"},
                       "--sweep-seconds": NEVER_FLOAT | {"nan", "inf", "-inf", "-1", "0", "1e400", "0.3"},
                       "--notch": {"bogus", "55"}, "--positions": set(paths[:3]) | {paths[5]},
                       "--json": {str(d / "folder")}, "--figure": {str(d / "folder")}}, {}),
        "live_decode": (["--train-from", paths[3], "--no-vision", "--duration", "1"],
                        {"--train-from": paths[:3] + [paths[4]], "--n-estimators": BAD_INT,
                         "--resolve-timeout": BAD_FLOAT, "--idle-timeout": BAD_FLOAT, "--duration": BAD_FLOAT,
                         "--wait-for-subscriber": BAD_FLOAT, "--rule": ["bogus", "reliability"],
                         "--selection": ["bogus"], "--vision-sync": ["bogus"]},
                        {"--train-from": set(paths[:3]) | {paths[4]}, "--n-estimators": NEVER_INT | {"-1", "0"},
                         "--resolve-timeout": NEVER_FLOAT | {"nan", "inf", "-inf", "-1", "0", "1e400"},
                         "--idle-timeout": NEVER_FLOAT | {"nan", "inf", "-inf", "-1", "0", "1e400"},
                         "--duration": NEVER_FLOAT | {"nan", "inf", "-inf", "-1", "0", "1e400"},
                         "--wait-for-subscriber": NEVER_FLOAT | {"nan", "inf", "-inf", "-1", "1e400"},
                         "--rule": {"bogus", "reliability"}, "--selection": {"bogus"}, "--vision-sync": {"bogus"}},
                        {"envs.decoders.train_on_session": lambda *a, **k: object(),
                         "envs.live.run_live_decoder": _reached}),
    }


def _with(argv, option, value):
    """``argv`` with ``option`` set to ``value`` (a positional: its first slot replaced)."""
    argv = list(argv)
    if not option.startswith("-"):
        return [value] + argv[1:]
    if option in argv:
        i = argv.index(option)
        del argv[i:i + 2]
    return argv + ([f"{option}={value}"] if value.startswith("-") else [option, value])


def run_cli(name, argv, patches, monkeypatch):
    """``(status, stderr)`` of the script run in-process (a sentinel: status None)."""
    mod = load_script(name)
    for target, fn in patches.items():
        if "." in target:
            modname, attr = target.rsplit(".", 1)
            monkeypatch.setattr(sys.modules[modname] if modname in sys.modules else __import__(modname, fromlist=[attr]),
                                attr, fn)
        else:
            monkeypatch.setattr(mod, target, fn)
    monkeypatch.setattr(sys, "argv", [f"{name}.py"])
    err, out = io.StringIO(), io.StringIO()
    status = None
    try:
        with no_hang(), contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
            status = mod.main(argv)
    except SystemExit as e:
        status = e.code if isinstance(e.code, int) else 2
    except Reached:
        status = None
    return status, err.getvalue()


def check_clean(name, option, value, status, stderr, must_refuse):
    assert "Traceback" not in stderr, stderr
    if status is None or status in (0, 1):
        assert not must_refuse, f"{name} {option} {value!r}: accepted (status {status}); it must be refused"
        COUNTS[f"cli {name}:accepted"] += 1
        return
    assert status == 2, f"{name} {option} {value!r}: exit status {status}\n{stderr}"
    lines = [ln for ln in stderr.splitlines() if ln.strip()]
    assert lines and re.match(rf"^{name}(\.py)?: error: \S", lines[-1]), \
        f"{name} {option} {value!r}: last stderr line is not '{name}: error: ...':\n{stderr}"
    COUNTS[f"cli {name}:clean error"] += 1


@pytest.mark.parametrize("name", ["import_emg", "import_session", "export_session", "segment", "evaluate_emg",
                                  "run_protocol", "stream_session", "live_decode", "emg_stats"])
@given(data=st.data())
def test_fuzz_cli_arguments(name, inputs, monkeypatch, data):
    base, bad, must, patches = _scripts(inputs)[name]
    option = data.draw(st.sampled_from(sorted(bad)))
    value = data.draw(st.sampled_from(bad[option]))
    argv = _with(base, option, value)
    with monkeypatch.context() as m:
        status, stderr = run_cli(name, argv, patches, m)
    check_clean(name, option, value, status, stderr, value in must.get(option, set()))
