"""Where the protocol run's jobs execute: local worker processes (the default) or Ray actors.

Every backend keeps long-lived workers, each holding the state that ``initializer(*initargs)``
builds once (for the protocol run: the detector, the scenes and their renderers,
``envs.protocol_run._init_worker``), hands each idle worker the next job, and yields
``(job index, result)`` as jobs finish -- in completion order, so the caller stores every result
the moment it arrives and a killed run loses only the jobs that were still running.

* :class:`InProcess` -- the calling process does it all (one worker; no start-up cost).
* :class:`LocalProcesses` -- ``workers`` spawned processes (``fork`` hangs with OpenGL and torch).
* :class:`RayActors` -- one Ray actor per worker (``num_cpus=1`` each) on a local instance this
  process starts (``"local"``), the cluster a ``ray start`` left running here (``"auto"``), or
  one at an address (``"HOST:PORT"``, ``"ray://HOST:PORT"``).  Needs the ``[dist]`` extra.

A worker that dies (SIGKILL, the OOM killer, a lost node) is replaced by a fresh one and its job
runs again on it, up to ``max_attempts`` times per job; then :class:`WorkerCrashError` names the
job.  The other workers carry on meanwhile.  An exception *raised* by a job is not retried (the
same code on the same inputs fails the same way): it stops the run and propagates with its own
type.  Jobs must be deterministic given their arguments for a retried job to give what the first
attempt would have given; the protocol run's are (every trial draws from its own seeded streams).
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import socket
import traceback
from multiprocessing.connection import wait as _wait_ready
from typing import Any, Callable, Dict, Iterator, List, Optional, Sequence, Tuple

#: how many times one job may be started on a worker that then dies before the run gives up
MAX_ATTEMPTS = 3
#: object store of a local Ray instance (results are a few MB per job; the default of 30% of RAM
#: would take 7 GB of this 24 GB machine's shared memory)
LOCAL_OBJECT_STORE_MB = 256
#: environment a worker needs to render headless; passed on to Ray workers (a local process
#: inherits it anyway)
WORKER_ENV = ("MUJOCO_GL", "PYOPENGL_PLATFORM", "LP_NUM_THREADS", "OMP_NUM_THREADS")

Describe = Callable[[Any], str]


def _one_cpu():
    """A worker is one CPU: its BLAS and OpenMP pools get one thread (two workers with two
    threads each on two cores only slow each other down; Ray sets OMP_NUM_THREADS=1 in its
    workers for the same reason).  Every backend does it, so that none computes differently."""
    from threadpoolctl import threadpool_limits

    return threadpool_limits(limits=1)


class WorkerCrashError(RuntimeError):
    """A job whose worker died ``max_attempts`` times."""


class WorkerSetupError(RuntimeError):
    """A worker that cannot run the jobs as the driver would (e.g. a cluster node with other code)."""


def _death(code: Optional[int]) -> str:
    if code is None:
        return "the worker vanished"
    if code < 0:
        try:
            return f"the worker was killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"the worker was killed by signal {-code}"
    return f"the worker exited with status {code}"


def _crash_error(job_text: str, attempts: int, why: str) -> WorkerCrashError:
    return WorkerCrashError(
        f"job {job_text}: its worker died on each of {attempts} attempts (last: {why}); a worker killed "
        f"from outside, the out-of-memory killer (dmesg) or a crash in native code -- run with fewer workers "
        f"or --workers 1 to see the error in-process; finished jobs are stored and a rerun resumes")


class _Plan:
    """Which pending job an idle worker gets next: one of the group it ran last (for the protocol
    run a group is one subject and object: that worker has the scene and renderer built), else
    the first of a group no worker is on, else the first pending (the end of a run: idle workers
    help with the others' groups).  Counts each job's attempts."""

    def __init__(self, n: int, groups: Optional[Sequence[Any]], max_attempts: int) -> None:
        self.groups = list(groups) if groups is not None else list(range(n))
        if len(self.groups) != n:
            raise ValueError(f"groups: {len(self.groups)} for {n} jobs")
        self.pending = list(range(n))
        self.attempts = [0] * n
        self.max_attempts = max_attempts
        self.running: Dict[int, int] = {}  # worker -> job
        self.last: Dict[int, Any] = {}  # worker -> group of its last job

    def take(self, worker: int) -> Optional[int]:
        if not self.pending:
            return None
        last = self.last.get(worker, _NONE)
        job = next((j for j in self.pending if self.groups[j] == last), None)
        if job is None:
            busy = {self.groups[j] for j in self.running.values()}
            job = next((j for j in self.pending if self.groups[j] not in busy), self.pending[0])
        self.pending.remove(job)
        self.attempts[job] += 1
        self.running[worker] = job
        self.last[worker] = self.groups[job]
        return job

    def finished(self, worker: int) -> int:
        return self.running.pop(worker)

    def lost(self, worker: int) -> Tuple[int, bool]:
        """The job of a worker that died, back at the head of the queue; and whether it may run again."""
        job = self.running.pop(worker)
        self.last.pop(worker, None)
        if self.attempts[job] >= self.max_attempts:
            return job, False
        self.pending.insert(0, job)
        return job, True


_NONE = object()


class InProcess:
    """Every job in the calling process, in order."""

    name = "in-process"

    def __init__(self) -> None:
        self.workers = 1
        self.replaced = 0

    def __enter__(self) -> "InProcess":
        return self

    def __exit__(self, *exc) -> None:
        return None

    def describe(self) -> Dict[str, Any]:
        return {"backend": self.name, "workers": 1}

    def map(self, initializer: Callable, initargs: tuple, fn: Callable, jobs: Sequence[Any],
            describe: Optional[Describe] = None, groups: Optional[Sequence[Any]] = None) -> Iterator[Tuple[int, Any]]:
        with _one_cpu():
            initializer(*initargs)
            for i, job in enumerate(jobs):
                yield i, fn(job)


# --- local processes -----------------------------------------------------------------------------


def _local_worker(conn, initializer: Callable, initargs: tuple) -> None:
    """A spawned worker: build the state, then run jobs until told to stop or the driver is gone."""
    # the driver handles Ctrl-C; a worker that dies of it mid-job would only look like a crash
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _one_cpu()
    try:
        initializer(*initargs)
    except BaseException as e:  # noqa: BLE001 -- reported to the driver, which raises it
        _send_error(conn, "init_error", -1, e)
        return
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):  # the driver died: nothing left to report to
            return
        if msg is None:
            return
        i, fn, job = msg
        try:
            result = fn(job)
        except BaseException as e:  # noqa: BLE001
            _send_error(conn, "error", i, e)
            continue
        try:
            conn.send(("ok", i, result))
        except OSError:  # the driver died while the job ran
            return
        except Exception as e:  # noqa: BLE001 -- the result does not pickle
            _send_error(conn, "error", i, e)


def _send_error(conn, kind: str, i: int, e: BaseException) -> None:
    text = traceback.format_exc()
    try:
        try:
            conn.send((kind, i, e, text))
        except OSError:
            raise
        except Exception:  # the exception itself does not pickle: send its text
            conn.send((kind, i, RuntimeError(f"{type(e).__name__}: {e}"), text))
    except OSError:  # the driver is gone: nobody to tell
        pass


class _Slot:
    def __init__(self, ctx, initializer: Callable, initargs: tuple) -> None:
        self.conn, child = ctx.Pipe(duplex=True)
        self.proc = ctx.Process(target=_local_worker, args=(child, initializer, initargs), daemon=True)
        self.proc.start()
        child.close()
        self.job: Optional[int] = None

    def stop(self, timeout: float = 5.0) -> None:
        try:
            self.conn.send(None)
        except (OSError, ValueError):
            pass
        self.proc.join(timeout)
        if self.proc.is_alive():
            self.proc.kill()
            self.proc.join(timeout)
        self.conn.close()


class LocalProcesses:
    """``workers`` spawned worker processes on this machine."""

    name = "local"

    def __init__(self, workers: int, max_attempts: int = MAX_ATTEMPTS) -> None:
        if workers < 1:
            raise ValueError(f"--workers must be >= 1, got {workers}")
        if max_attempts < 1:
            raise ValueError(f"max_attempts must be >= 1, got {max_attempts}")
        self.workers = int(workers)
        self.max_attempts = int(max_attempts)
        self.replaced = 0  # workers that died and were replaced, over this backend's life

    def __enter__(self) -> "LocalProcesses":
        return self

    def __exit__(self, *exc) -> None:
        return None

    def describe(self) -> Dict[str, Any]:
        return {"backend": self.name, "workers": self.workers}

    def map(self, initializer: Callable, initargs: tuple, fn: Callable, jobs: Sequence[Any],
            describe: Optional[Describe] = None, groups: Optional[Sequence[Any]] = None) -> Iterator[Tuple[int, Any]]:
        """``(job index, fn(job))`` as jobs finish; ``groups``: a key per job (jobs of one group go to
        the same worker where they can: :class:`_Plan`)."""
        if not jobs:
            return
        describe = describe or (lambda job: repr(job))
        ctx = mp.get_context("spawn")  # forking a process with an OpenGL context hangs
        plan = _Plan(len(jobs), groups, self.max_attempts)
        slots: Dict[int, _Slot] = {}
        ids = iter(range(1 << 62))

        def start() -> None:
            w = next(ids)
            slots[w] = _Slot(ctx, initializer, initargs)
            give(w)

        def give(w: int) -> None:
            i = plan.take(w)
            slots[w].job = i
            if i is not None:
                slots[w].conn.send((i, fn, jobs[i]))

        try:
            for _ in range(min(self.workers, len(jobs))):
                start()
            remaining = len(jobs)
            while remaining:
                busy = {w: s for w, s in slots.items() if s.job is not None}
                ready = set(_wait_ready([s.conn for s in busy.values()] + [s.proc.sentinel for s in busy.values()]))
                for w, slot in busy.items():
                    if slot.conn not in ready and slot.proc.sentinel not in ready:
                        continue
                    msg = None
                    try:
                        if slot.conn.poll():  # a result sent just before the process ended still counts
                            msg = slot.conn.recv()
                    except (EOFError, OSError):
                        msg = None
                    if msg is None:
                        if slot.proc.is_alive() and slot.proc.sentinel not in ready:
                            continue
                        slot.proc.join(5.0)
                        why = _death(slot.proc.exitcode)
                        slot.conn.close()
                        del slots[w]
                        i, again = plan.lost(w)
                        if not again:
                            raise _crash_error(describe(jobs[i]), plan.attempts[i], why)
                        self.replaced += 1
                        start()
                        continue
                    kind, i = msg[0], msg[1]
                    if kind in ("error", "init_error"):
                        exc, text = msg[2], msg[3]
                        raise exc from RuntimeError(f"in a worker process (pid {slot.proc.pid}):\n{text}")
                    plan.finished(w)
                    slot.job = None
                    remaining -= 1
                    yield i, msg[2]
                    give(w)
        finally:
            for slot in slots.values():
                if slot.job is not None:  # still running a job nobody will collect
                    slot.proc.kill()
                slot.stop()


# --- Ray ---------------------------------------------------------------------------------------------


class JobWorker:
    """The body of a Ray actor: the state of ``initializer(*initargs)``, then jobs one by one."""

    def __init__(self, initializer: Callable, initargs: tuple) -> None:
        # an error in __init__ would reach the driver only as "actor died" (no type, retried as a
        # crash); kept, it is raised by the first job with its own type instead
        self._init_error: Optional[BaseException] = None
        _one_cpu()
        try:
            initializer(*initargs)
        except Exception as e:  # noqa: BLE001
            self._init_error = e

    def run(self, fn: Callable, job: Any) -> Any:
        if self._init_error is not None:
            raise self._init_error
        return fn(job)

    def where(self) -> Tuple[str, int]:
        return socket.gethostname(), os.getpid()


def _import_ray():
    try:
        import ray
    except ImportError:
        raise ImportError("--ray needs the optional dependency ray: pip install -e '.[dist]'") from None
    return ray


def _check_reachable(address: str, timeout_s: float = 10.0) -> None:
    """A ``HOST:PORT`` or ``ray://HOST:PORT`` address that accepts a TCP connection, else
    ConnectionError ("auto" and other forms are left to Ray)."""
    hostport = address.split("://", 1)[1] if "://" in address else address
    host, sep, port = hostport.rpartition(":")
    if not sep or not port.isdigit():
        return
    try:
        socket.create_connection((host, int(port)), timeout=timeout_s).close()
    except OSError as e:
        raise ConnectionError(f"nothing answers at {hostport} ({e})") from None


class RayActors:
    """One Ray actor per worker.  ``address``: ``"local"`` (start a private instance on this
    machine with ``workers`` CPUs, no dashboard, a small object store), ``"auto"`` (the cluster a
    ``ray start`` left running here, or ``RAY_ADDRESS``) or a cluster address.  ``workers`` 0:
    one actor per CPU of the cluster.  Every node needs this package installed and the run's
    files (detector, ``OUT/cache``) at the driver's paths (README: a Ray cluster).  Where this
    process has called ``ray.init`` already, that connection is used (and left open) whatever
    ``address`` says."""

    name = "ray"

    def __init__(self, address: str, workers: int = 0, max_attempts: int = MAX_ATTEMPTS,
                 object_store_mb: int = LOCAL_OBJECT_STORE_MB) -> None:
        if workers < 0:
            raise ValueError(f"--workers must be >= 0 with --ray (0: one per cluster CPU), got {workers}")
        if max_attempts < 1:
            raise ValueError(f"max_attempts must be >= 1, got {max_attempts}")
        self.address = address
        self.requested = int(workers)
        self.max_attempts = int(max_attempts)
        self.object_store_mb = int(object_store_mb)
        self.replaced = 0
        self.workers = 0
        self._started = False
        self._ray = None  # the module, once connected

    def __enter__(self) -> "RayActors":
        _import_ray()  # fail early when it is missing; connect when the first jobs come (a resumed run may have none)
        return self

    def _connect(self) -> None:
        ray = self._ray = _import_ray()
        env = {k: os.environ[k] for k in WORKER_ENV if k in os.environ}
        runtime_env = {"env_vars": env} if env else None
        if not ray.is_initialized():
            try:
                if self.address == "local":
                    cpus = self.requested or len(os.sched_getaffinity(0))
                    # its workers inherit this environment (a runtime_env would start a second set)
                    ray.init(num_cpus=cpus, include_dashboard=False, object_store_memory=self.object_store_mb << 20,
                             configure_logging=False, log_to_driver=True)
                else:
                    _check_reachable(self.address)  # ray.init retries an unreachable address for minutes
                    ray.init(address=self.address, configure_logging=False, log_to_driver=True,
                             runtime_env=runtime_env)
            except ConnectionError as e:
                raise ConnectionError(f"--ray {self.address}: no Ray cluster there ({e}); start one with "
                                      f"`ray start --head` or use --ray local") from None
            self._started = True
        cpus = int(ray.cluster_resources().get("CPU", 0))
        if cpus < 1:
            raise RuntimeError(f"--ray {self.address}: the cluster has no CPUs to run actors on")
        # an actor takes one CPU: more actors than CPUs would wait, with their jobs, for ever
        self.workers = min(self.requested, cpus) if self.requested else cpus

    def __exit__(self, *exc) -> None:
        if self._started:
            self._ray.shutdown()
            self._started = False
        self._ray = None

    def describe(self) -> Dict[str, Any]:
        return {"backend": self.name, "address": self.address, "workers": self.workers}

    def map(self, initializer: Callable, initargs: tuple, fn: Callable, jobs: Sequence[Any],
            describe: Optional[Describe] = None, groups: Optional[Sequence[Any]] = None) -> Iterator[Tuple[int, Any]]:
        """As :meth:`LocalProcesses.map`, one task per job on the actors."""
        if not jobs:
            return
        if self._ray is None:
            self._connect()
        ray = self._ray
        from ray.exceptions import ObjectLostError, RayActorError, RayTaskError

        describe = describe or (lambda job: repr(job))
        # max_restarts=0: a dead actor is replaced here, where its job and its attempts are known
        actor_cls = ray.remote(num_cpus=1, max_restarts=0, max_task_retries=0)(JobWorker)
        plan = _Plan(len(jobs), groups, self.max_attempts)
        actors: Dict[int, Any] = {}
        running: Dict[Any, int] = {}  # result ref -> worker
        ids = iter(range(1 << 62))
        init_args = ray.put(initargs)

        def start() -> None:
            w = next(ids)
            actors[w] = actor_cls.remote(initializer, init_args)
            give(w)

        def give(w: int) -> None:
            i = plan.take(w)
            if i is not None:
                running[actors[w].run.remote(fn, jobs[i])] = w

        try:
            for _ in range(min(self.workers, len(jobs))):
                start()
            remaining = len(jobs)
            while remaining:
                done, _ = ray.wait(list(running), num_returns=1)
                w = running.pop(done[0])
                try:
                    result = ray.get(done[0])
                except RayTaskError as e:  # the job (or the actor's initializer) raised: not retried
                    cause = getattr(e, "cause", None)
                    if isinstance(cause, BaseException):
                        raise cause from e
                    raise
                except (RayActorError, ObjectLostError) as e:  # the actor's process or node died
                    ray.kill(actors.pop(w), no_restart=True)
                    i, again = plan.lost(w)
                    if not again:
                        raise _crash_error(describe(jobs[i]), plan.attempts[i], f"the Ray actor died: {e}") from None
                    self.replaced += 1
                    start()
                    continue
                i = plan.finished(w)
                remaining -= 1
                yield i, result
                give(w)
        finally:
            for actor in actors.values():
                ray.kill(actor, no_restart=True)


def make_backend(workers: int, ray: Optional[str] = None, jobs: Optional[int] = None):
    """The backend of a run: Ray actors when ``ray`` names an address, else local processes, or
    the calling process when there is one worker (or one job) only."""
    if ray:
        return RayActors(ray, workers)
    if workers <= 1 or (jobs is not None and jobs <= 1):
        return InProcess()
    return LocalProcesses(workers)
