"""The job backends (envs/backends.py) on small jobs: every job's result exactly once, each
worker built by the initializer, a worker SIGKILLed mid-job replaced and its job run again while
the others carry on, a job that keeps killing its worker stopped after the attempt limit with an
error naming it, and a job's own exception raised with its type (not retried).  Each test runs on
local processes and on a local Ray instance the test starts (skipped when ray is not installed)."""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import threading
import time
from pathlib import Path

import pytest

from envs import backends as bk

_STATE = {}


def _init(tag):
    if tag == "broken":
        raise FileNotFoundError("init: no such detector")
    _STATE["tag"] = tag
    _STATE["pid"] = os.getpid()


def _job(arg):
    """Marks its start (``i.pid`` in the folder), waits, returns what the worker was built with."""
    i, folder, wait_s = arg
    (Path(folder) / f"{i}.{os.getpid()}").write_text("")
    time.sleep(wait_s)
    if i == 99:
        os.kill(os.getpid(), signal.SIGKILL)
    if i == 13:
        raise ValueError("job 13 refuses")
    return i * i, _STATE["tag"], os.getpid()


def _threads(_):
    import numpy  # noqa: F401  (loads its BLAS)
    from threadpoolctl import threadpool_info

    return max(p["num_threads"] for p in threadpool_info())


def _starts(folder):
    out = {}
    for p in Path(folder).iterdir():
        i, pid = p.name.split(".")
        out.setdefault(int(i), []).append(int(pid))
    return out


@pytest.fixture(scope="module")
def ray_backend():
    pytest.importorskip("ray", reason="ray is not installed (pip install -e '.[dist]')")
    import ray

    # the jobs live in this test module: Ray's workers (children of the raylet this starts,
    # which inherits the environment) import it from the tests folder
    old = os.environ.get("PYTHONPATH")
    os.environ["PYTHONPATH"] = os.pathsep.join([str(Path(__file__).parent)] + ([old] if old else []))
    try:
        with bk.RayActors("local", workers=2, max_attempts=2) as b:
            yield b
    finally:
        if old is None:
            os.environ.pop("PYTHONPATH")
        else:
            os.environ["PYTHONPATH"] = old
    assert not ray.is_initialized()  # the backend that started Ray shut it down


@pytest.fixture(params=["local", "ray"])
def backend(request):
    if request.param == "local":
        yield bk.LocalProcesses(2, max_attempts=2)
    else:
        b = request.getfixturevalue("ray_backend")
        b.replaced = 0
        yield b


def test_every_job_once_from_initialised_workers(backend, tmp_path):
    jobs = [(i, str(tmp_path), 0.05) for i in range(7)]
    got = dict(backend.map(_init, ("built",), _job, jobs))
    assert sorted(got) == list(range(7))
    assert all(got[i][:2] == (i * i, "built") for i in range(7))
    assert len({pid for _, _, pid in got.values()}) == 2  # both workers took jobs
    assert backend.replaced == 0
    assert all(len(p) == 1 for p in _starts(tmp_path).values())


def test_a_killed_worker_is_replaced_and_its_job_rerun(backend, tmp_path):
    jobs = [(i, str(tmp_path), 1.5 if i == 2 else 0.3) for i in range(6)]
    victim = []

    def kill_job_2():
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            started = _starts(tmp_path).get(2)
            if started:
                victim.append(started[0])
                os.kill(started[0], signal.SIGKILL)
                return
            time.sleep(0.02)

    killer = threading.Thread(target=kill_job_2)
    killer.start()
    got = {}
    for i, r in backend.map(_init, ("built",), _job, jobs):
        assert i not in got  # each result exactly once
        got[i] = r
    killer.join()
    assert victim, "job 2 never started"
    assert sorted(got) == list(range(6)) and all(got[i][:2] == (i * i, "built") for i in range(6))
    assert backend.replaced == 1
    starts = _starts(tmp_path)
    assert len(starts[2]) == 2 and victim[0] in starts[2]  # started, killed, then rerun on a fresh worker
    rerun = next(pid for pid in starts[2] if pid != victim[0])
    assert got[2][2] == rerun
    assert all(len(starts[i]) == 1 for i in range(6) if i != 2)  # nothing else ran twice


def test_a_job_that_keeps_killing_its_worker_stops_the_run(backend, tmp_path):
    jobs = [(i, str(tmp_path), 0.05) for i in (0, 99, 1)]
    with pytest.raises(bk.WorkerCrashError, match=r"job \(99, .* each of 2 attempts"):
        list(backend.map(_init, ("built",), _job, jobs, describe=repr))
    assert len(_starts(tmp_path)[99]) == 2


def test_a_job_error_propagates_with_its_type_and_is_not_retried(backend, tmp_path):
    jobs = [(i, str(tmp_path), 0.05) for i in (0, 13, 1)]
    with pytest.raises(ValueError, match="job 13 refuses"):
        list(backend.map(_init, ("built",), _job, jobs))
    assert len(_starts(tmp_path)[13]) == 1


def test_an_initializer_error_propagates_with_its_type(backend, tmp_path):
    with pytest.raises(FileNotFoundError, match="no such detector"):
        list(backend.map(_init, ("broken",), _job, [(0, str(tmp_path), 0.0), (1, str(tmp_path), 0.0)]))


def test_local_workers_are_gone_after_a_run_or_an_error(tmp_path):
    b = bk.LocalProcesses(2)
    list(b.map(_init, ("x",), _job, [(i, str(tmp_path), 0.0) for i in range(3)]))
    with pytest.raises(ValueError):
        list(b.map(_init, ("x",), _job, [(13, str(tmp_path), 0.0), (0, str(tmp_path), 2.0)]))
    # an abandoned iteration (the caller stopped reading) ends its workers too
    it = b.map(_init, ("x",), _job, [(i, str(tmp_path), 0.0) for i in range(4)])
    next(it)
    it.close()
    assert mp.active_children() == []


def test_make_backend_and_bad_settings():
    assert isinstance(bk.make_backend(1), bk.InProcess)
    assert isinstance(bk.make_backend(2), bk.LocalProcesses)
    assert isinstance(bk.make_backend(2, jobs=1), bk.InProcess)
    assert isinstance(bk.make_backend(0, ray="auto"), bk.RayActors)
    with pytest.raises(ValueError, match="--workers"):
        bk.LocalProcesses(0)
    with pytest.raises(ValueError, match="--workers"):
        bk.RayActors("local", -1)
    with pytest.raises(ValueError, match="max_attempts"):
        bk.LocalProcesses(2, max_attempts=0)


def test_the_plan_keeps_a_worker_to_its_group_and_shares_out_the_rest():
    # 3 groups of 3 jobs, 2 workers: each starts on a group of its own and keeps to it
    plan = bk._Plan(9, ["a"] * 3 + ["b"] * 3 + ["c"] * 3, max_attempts=2)
    assert (plan.take(0), plan.take(1)) == (0, 3)
    plan.finished(0)
    assert plan.take(0) == 1
    plan.finished(1)
    assert plan.take(1) == 4
    for w, want in ((0, 2), (1, 5)):
        plan.finished(w)
        assert plan.take(w) == want
    plan.finished(0)
    assert plan.take(0) == 6  # its group is done: the next free one
    plan.finished(1)
    assert plan.take(1) == 7  # no free group left: it helps with "c"
    # a lost job goes back to the head of the queue, for a fresh worker, until its attempts run out
    job, again = plan.lost(1)
    assert (job, again) == (7, True) and plan.pending == [7, 8]
    assert plan.take(2) == 7
    assert plan.lost(2) == (7, False)
    with pytest.raises(ValueError, match="groups"):
        bk._Plan(3, ["a"], max_attempts=1)


def test_jobs_of_a_group_stay_on_one_worker(tmp_path):
    jobs = [(i, str(tmp_path), 1.0) for i in range(6)]  # long against the two workers' start-up skew
    got = dict(bk.LocalProcesses(2).map(_init, ("x",), _job, jobs, groups=["a"] * 3 + ["b"] * 3))
    assert len({got[i][2] for i in range(3)}) == 1 and len({got[i][2] for i in range(3, 6)}) == 1
    assert got[0][2] != got[3][2]


def test_a_worker_is_one_cpu(backend):
    before = _threads(0)
    assert [n for _, n in backend.map(_init, ("x",), _threads, [0, 1])] == [1, 1]
    assert [n for _, n in bk.InProcess().map(_init, ("x",), _threads, [0])] == [1]
    assert _threads(0) == before  # in-process, the limit lasts as long as the jobs

