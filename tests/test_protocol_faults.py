"""Nothing lost, whatever runs the protocol (issue 11): the tiny protocol run gives the same
per-trial results and report on Ray (a local instance the test starts) as on local processes,
with a Ray actor SIGKILLed mid-trial; with a local worker SIGKILLed mid-run; and after the driver
itself (scripts/run_protocol.py) is SIGKILLed once some trials are stored and the run is started
again -- whose worker processes do not outlive it."""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from envs import protocol_run as pr

REPO = Path(__file__).resolve().parents[1]
CFG = dict(preset="tiny", seed=0, examples=0, progress=False)
TIMING_FIELDS = ("wall", "step_latency_ms")  # per trial: wall-clock, differ between any two runs


def _comparable(report):
    """The report without wall times, run metadata and where and how it ran."""
    r = json.loads(json.dumps(report))
    for k in ("metadata", "timing", "checksum"):  # the stored report's checksum covers its paths and times too
        r.pop(k, None)
    for k in ("out", "cache", "workers", "ray"):
        r["config"].pop(k, None)
    return r


def _stored(run: Path):
    """The stored trial results of a run (not the hidden temporary files they are written to)."""
    return sorted(p for p in (run / "trials").rglob("*.npz") if not p.name.startswith("."))


def _assert_same_trials(a: Path, b: Path) -> int:
    """Every stored trial of run ``a`` is in run ``b`` with the same outcome, commands, events and
    logs of every policy (wall times aside); returns the number of trials."""
    files = _stored(a)
    assert [p.relative_to(b) for p in _stored(b)] == [p.relative_to(a) for p in files]
    for f in files:
        x, y = pr.load_trial(f), pr.load_trial(b / f.relative_to(a))
        assert x["trial"] == y["trial"]
        assert x["policies"].keys() == y["policies"].keys()
        for v, px in x["policies"].items():
            py = y["policies"][v]
            for k, val in px.items():
                if k in TIMING_FIELDS:
                    continue
                if k == "log":
                    assert val.keys() == py[k].keys()
                    for name, arr in val.items():
                        np.testing.assert_array_equal(arr, py[k][name], err_msg=f"{f.name} {v} {name}")
                elif isinstance(val, np.ndarray):
                    np.testing.assert_array_equal(val, py[k], err_msg=f"{f.name} {v} {k}")
                else:
                    assert val == py[k], (f.name, v, k)
    return len(files)


def _processes():
    """{pid: (parent pid, command line)} of this machine's processes."""
    out = {}
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            stat = (d / "stat").read_text()
            cmd = (d / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace").strip()
        except OSError:
            continue
        out[int(d.name)] = (int(stat.rsplit(")", 1)[1].split()[1]), cmd)
    return out


def _descendants(root: int, marker: str):
    """Processes below ``root`` whose command line contains ``marker``."""
    procs = _processes()
    found, frontier = [], [root]
    while frontier:
        parent = frontier.pop()
        for pid, (ppid, cmd) in procs.items():
            if ppid == parent:
                frontier.append(pid)
                if marker in cmd:
                    found.append(pid)
    return found


class Killer(threading.Thread):
    """SIGKILLs the first process below this one whose command line contains ``marker``, once it
    has been seen for ``after_s`` seconds."""

    def __init__(self, marker: str, after_s: float) -> None:
        super().__init__(daemon=True)
        self.marker, self.after_s = marker, after_s
        self.killed = []
        self.stop = threading.Event()

    def run(self) -> None:
        seen = {}
        while not self.stop.is_set():
            now = time.monotonic()
            for pid in _descendants(os.getpid(), self.marker):
                if now - seen.setdefault(pid, now) >= self.after_s:
                    os.kill(pid, signal.SIGKILL)
                    self.killed.append(pid)
                    return
            time.sleep(0.05)


@pytest.fixture(scope="module")
def base(tmp_path_factory):
    """The uninterrupted run: 2 local workers."""
    out = tmp_path_factory.mktemp("faults") / "base"
    cfg = pr.RunConfig(out=str(out), workers=2, **CFG)
    report = pr.run_protocol(cfg)
    assert report["timing"]["stages_s"]["workers_replaced"] == 0
    return cfg, out, report


def _with_base_cache(base, out: Path) -> None:
    """``out`` holding the base run's training data, models and calibration, but no trials."""
    shutil.copytree(base[1] / "cache", out / "cache")


def test_a_killed_local_worker_changes_nothing(base, tmp_path):
    cfg, out, report = base
    again = tmp_path / "again"
    _with_base_cache(base, again)  # calibration is cached: the workers seen are the test trials'
    killer = Killer("spawn_main", after_s=1.0)
    killer.start()
    rep = pr.run_protocol(dataclasses.replace(cfg, out=str(again)))
    killer.stop.set()
    assert killer.killed, "no worker was seen to kill"
    assert rep["timing"]["stages_s"]["workers_replaced"] == 1
    assert rep["timing"]["stages_s"]["test_trials_run"] == 4
    assert _assert_same_trials(out, again) == 4
    assert _comparable(rep) == _comparable(report)


def test_ray_gives_the_same_trials_with_an_actor_killed_mid_trial(base, tmp_path):
    pytest.importorskip("ray", reason="ray is not installed (pip install -e '.[dist]')")
    import ray

    cfg, out, report = base
    on_ray = tmp_path / "ray"
    # every stage from scratch on Ray (calibration included); an actor dies in the middle of a
    # job (its process title is ray::JobWorker.run only while it runs one)
    killer = Killer("ray::JobWorker.run", after_s=0.5)
    killer.start()
    rep = pr.run_protocol(dataclasses.replace(cfg, out=str(on_ray), ray="local", workers=2))
    killer.stop.set()
    assert not ray.is_initialized()  # the run shut down the instance it started
    assert killer.killed, "no Ray actor was seen running a job"
    assert rep["timing"]["stages_s"]["workers_replaced"] == 1
    assert rep["config"]["ray"] == "local"
    assert _assert_same_trials(out, on_ray) == 4
    assert _comparable(rep) == _comparable(report)


def test_a_killed_driver_resumes_to_the_same_report(base, tmp_path):
    cfg, out, report = base
    again = tmp_path / "driver"
    _with_base_cache(base, again)
    cmd = [sys.executable, str(REPO / "scripts" / "run_protocol.py"), "--preset", "tiny", "--out", str(again),
           "--workers", "2", "--examples", "0", "--no-progress"]
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    driver = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 300
    workers = []
    while not _stored(again):
        assert driver.poll() is None, driver.stderr.read().decode()
        assert time.monotonic() < deadline, "no trial stored in 300 s"
        workers = _descendants(driver.pid, "spawn_main") or workers
        time.sleep(0.02)
    driver.kill()
    driver.wait()
    stored = len(_stored(again))
    assert 0 < stored < 4  # killed mid-way
    # the orphaned workers notice that the driver is gone and exit
    assert workers
    deadline = time.monotonic() + 60
    while any(Path(f"/proc/{pid}").exists() and _processes().get(pid, (0, ""))[1].find("spawn_main") >= 0
              for pid in workers):
        assert time.monotonic() < deadline, f"workers {workers} outlived their driver"
        time.sleep(0.1)
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    resumed = json.loads((again / "report.json").read_text())
    assert resumed["timing"]["stages_s"]["test_trials_resumed"] == stored
    assert resumed["timing"]["stages_s"]["test_trials_run"] == 4 - stored
    assert _assert_same_trials(out, again) == 4
    assert _comparable(resumed) == _comparable(json.loads((out / "report.json").read_text()))


def test_a_worker_that_cannot_run_the_jobs_as_the_driver_would_refuses(tmp_path):
    from envs.backends import WorkerSetupError

    with pytest.raises(WorkerSetupError, match="other code than the driver"):
        pr._init_worker({"detector": str(pr.DEFAULT_DETECTOR)}, {}, {}, "0" * 64)
    missing = tmp_path / "models" / "s0.skops"
    with pytest.raises(FileNotFoundError, match=rf"{missing}: not found on worker host .*shared file system"):
        pr._init_worker({"detector": str(pr.DEFAULT_DETECTOR)}, {"0": str(missing)}, {})


def test_ray_at_an_address_where_nothing_answers_is_a_clear_error(tmp_path):
    pytest.importorskip("ray", reason="ray is not installed (pip install -e '.[dist]')")
    import socket

    import ray

    from envs.backends import RayActors

    assert not ray.is_initialized()  # else the backend would use the running instance

    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with RayActors(f"127.0.0.1:{port}", 2) as b:
        with pytest.raises(ConnectionError, match=rf"--ray 127.0.0.1:{port}: no Ray cluster there .*ray start --head"):
            list(b.map(print, (), print, [0]))
