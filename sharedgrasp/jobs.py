"""One resumable job runner for the experiments, on local processes or on a Ray cluster.

An experiment (the study's trials, the heat map's rows, the compensation evaluation's trials) is
a list of :class:`Job`: a stable id and a payload that holds everything the job needs by value
(its seed and configuration), so a worker on another machine needs no shared file system. A
worker runs :attr:`Task.run` on the payload and returns the job's result as files
(``{name: bytes}``); the driver, never the worker, writes them into ``<root>/<job id>/``, first
under a temporary name, then renamed in one step. So:

- a job's directory exists only when the job is complete; a rerun skips it (resume after an
  interruption, a crash, or a SIGKILL of a worker or of the driver);
- a job that raises is recorded in ``<root>/<job id>.error.json`` (error and traceback) and does
  not stop the others; the next run tries it again;
- a worker process that dies in the middle of a job (killed, out of memory) costs that job one
  attempt: it is retried up to ``max_retries`` times, then recorded as failed;
- results do not depend on the order in which jobs finish: every job has its own seed and its
  own files, and the callers aggregate by job id.

``<root>/jobs.json`` holds the design (the settings every job of the root shares); a root of
another design is refused rather than mixed. One driver at a time works on a root (a lock file).

Backends: :class:`LocalBackend` (worker processes on this machine, the default) and
:class:`RayBackend` (Ray tasks on a running cluster, or on a local Ray instance started for the
run; ``pip install 'sharedgrasp[ray]'``). Both retry a job whose worker died, and both call
:attr:`Task.setup` once per worker process (e.g. to build a model every job of the run uses).

This module sits below the experiments and imports nothing of sharedgrasp's but its errors.
"""

from __future__ import annotations

import fcntl
import json
import logging
import os
import pickle
import shutil
import time
import traceback
import uuid
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from sharedgrasp.errors import ConfigError, SharedGraspError

log = logging.getLogger(__name__)

DEFAULT_MAX_RETRIES = 3  # attempts after a worker died, as Ray's task default
BACKENDS = ("local", "ray")
RAY_EXTRA_MESSAGE = "the Ray backend needs the ray extra: pip install 'sharedgrasp[ray]'"


@dataclass(frozen=True)
class Job:
    """One independent unit of work: ``id`` (stable, a file name) and ``payload`` (picklable, by value)."""

    id: str
    payload: Any

    def __post_init__(self) -> None:
        if not self.id or "/" in self.id or self.id.startswith(".") or self.id.endswith(".error.json"):
            raise ConfigError(f"job id must be a plain file name (no '/', not hidden), got {self.id!r}")


@dataclass(frozen=True)
class Task:
    """What a worker does with a job.

    run : ``(context, payload) -> {file name: bytes}``, a module-level function (shipped by name).
    setup : ``(*setup_args) -> context``, called once per worker process; ``None`` gives context ``None``.
    teardown : ``(context) -> None``, called when a local worker finishes (e.g. to close a simulator);
        a Ray worker's context lives as long as the worker process.
    fresh_process : run every job in a process of its own (a local worker, or on Ray a process
        the Ray worker starts for it), started for it: for jobs whose results would otherwise depend on what
        ran before them in the same process (measured: a study trial's simulation diverged after
        another trial had run in its worker; see ``docs/reliability.md``).
    """

    run: Callable[[Any, Any], dict[str, bytes]]
    setup: Callable[..., Any] | None = None
    setup_args: tuple = ()
    teardown: Callable[[Any], None] | None = None
    fresh_process: bool = False

    def close(self, context: Any) -> None:
        if self.teardown is not None and context is not None:
            self.teardown(context)


@dataclass(frozen=True)
class Outcome:
    """A job's end as the backend reports it: its files, or an error (and its traceback)."""

    job_id: str
    files: dict[str, bytes] | None
    error: str | None = None
    traceback: str = ""


@dataclass
class RunReport:
    """What :func:`run_jobs` did: jobs planned, found finished, run now, and failed (id -> error)."""

    root: Path
    planned: int
    already_done: int
    ran: list[str] = field(default_factory=list)
    failed: dict[str, str] = field(default_factory=dict)
    wall_s: float = 0.0


class Backend(Protocol):
    """Runs jobs and yields their outcomes as they finish (in any order)."""

    name: str

    def run(self, task: Task, jobs: Sequence[Job]) -> Iterator[Outcome]: ...


# --- in the worker ------------------------------------------------------------------------------


def prepare_worker_environment() -> None:
    """Settings every worker process needs before the heavy libraries load."""
    # Open3D and other wheels each bundle an OpenMP runtime; spinning runtimes fight for cores.
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    # Small matrix products are faster single-threaded than with BLAS's pool on a few cores.
    os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")


def _setup(task_setup: Callable[..., Any] | None, setup_args: tuple) -> tuple[Any, str | None, str]:
    """(context, error, traceback) of a worker's setup."""
    if task_setup is None:
        return None, None, ""
    try:
        return task_setup(*setup_args), None, ""
    except Exception as exc:
        return None, f"worker setup failed: {_describe(exc)}", traceback.format_exc()


def _attempt(run: Callable, context: Any, payload: Any) -> tuple[dict | None, str | None, str]:
    """(files, error, traceback) of one job; an exception is an outcome, never a crash."""
    try:
        files = run(context, payload)
    except Exception as exc:  # one broken job must not stop the others; it is recorded
        return None, _describe(exc), traceback.format_exc()
    if not isinstance(files, dict) or not all(
        isinstance(k, str) and isinstance(v, bytes) for k, v in files.items()
    ):
        return None, f"the job returned {type(files).__name__}, expected a dict of file name -> bytes", ""
    return files, None, ""


def _describe(exc: BaseException) -> str:
    kind = type(exc).__name__
    return f"{kind}: {exc}" if isinstance(exc, SharedGraspError) else f"unexpected {kind}: {exc}"


# --- the result store ---------------------------------------------------------------------------


class ResultStore:
    """Per-job result directories under ``root`` (see the module docstring)."""

    MANIFEST = "jobs.json"

    def __init__(self, root: str | Path):
        self.root = Path(root)

    def path(self, job_id: str) -> Path:
        return self.root / job_id

    def error_path(self, job_id: str) -> Path:
        return self.root / f"{job_id}.error.json"

    def is_done(self, job_id: str) -> bool:
        return self.path(job_id).is_dir()

    def check_design(self, design: dict) -> None:
        """Refuse a root that holds jobs of another design; record the design otherwise."""
        manifest = self.root / self.MANIFEST
        stored = json.loads(manifest.read_text()).get("design") if manifest.is_file() else None
        if stored is not None and stored != design:
            raise ConfigError(
                f"{self.root} holds results of another design ({stored}); this run's is {design}. "
                "Use another --out, or the same settings to resume."
            )
        _write_bytes_atomic(manifest, (json.dumps({"design": design}, indent=2) + "\n").encode())

    def remove_stale(self) -> None:
        """Temporary directories of writes a killed driver left behind."""
        for tmp in self.root.glob(".*.tmp"):
            shutil.rmtree(tmp, ignore_errors=True)

    def write(self, job_id: str, files: dict[str, bytes]) -> Path:
        """Write a job's files into its directory in one rename; clears an earlier failure record."""
        final = self.path(job_id)
        tmp = self.root / f".{job_id}.{os.getpid()}.tmp"
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir(parents=True)
        try:
            for name, data in files.items():
                target = (tmp / name).resolve()
                if tmp.resolve() not in target.parents:
                    raise ConfigError(f"job {job_id}: result file name {name!r} leaves its directory")
                target.parent.mkdir(parents=True, exist_ok=True)
                target.write_bytes(data)
            os.rename(tmp, final)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
        self.error_path(job_id).unlink(missing_ok=True)
        return final

    def write_failure(self, outcome: Outcome) -> None:
        record = {"job": outcome.job_id, "error": outcome.error, "traceback": outcome.traceback}
        _write_bytes_atomic(self.error_path(outcome.job_id), (json.dumps(record, indent=2) + "\n").encode())

    def failures(self) -> dict[str, str]:
        """Recorded failures of jobs not finished since (id -> error)."""
        out = {}
        for path in sorted(self.root.glob("*.error.json")):
            job_id = path.name[: -len(".error.json")]
            if not self.is_done(job_id):
                out[job_id] = json.loads(path.read_text()).get("error", "")
        return out


def _write_bytes_atomic(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.part")
    tmp.write_bytes(data)
    tmp.replace(path)


class _RootLock:
    """One driver per result root (an advisory lock, released when the process ends however it ends)."""

    def __init__(self, root: Path):
        self.path = root / ".lock"

    def __enter__(self) -> _RootLock:
        self.file = self.path.open("w")
        try:
            fcntl.flock(self.file, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            self.file.close()
            raise ConfigError(f"another process is running the jobs in {self.path.parent}") from None
        return self

    def __exit__(self, *exc) -> None:
        fcntl.flock(self.file, fcntl.LOCK_UN)
        self.file.close()


# --- the driver ---------------------------------------------------------------------------------


def run_jobs(
    jobs: Sequence[Job],
    root: str | Path,
    task: Task,
    *,
    design: dict,
    backend: Backend | None = None,
    progress: bool = True,
    desc: str = "jobs",
    unit: str = "job",
    limit: int | None = None,
    on_done: Callable[[str, dict[str, bytes]], None] | None = None,
) -> RunReport:
    """Run every job of ``jobs`` not finished under ``root``; returns what was done.

    Parameters
    ----------
    design : dict
        JSON-serialisable settings all jobs of ``root`` share (checked against the stored ones).
    backend : LocalBackend (default) or RayBackend.
    limit : int, optional
        Compute at most this many of the pending jobs (what an interrupted run leaves).
    on_done : callable, optional
        ``(job id, files)`` after each job's files are written (e.g. to stop early).

    Raises
    ------
    ConfigError
        If ``root`` holds jobs of another design, another driver works on it, or ids repeat.
    """
    from tqdm import tqdm

    ids = [job.id for job in jobs]
    if len(set(ids)) != len(ids):
        raise ConfigError(f"job ids must be unique; repeated: {sorted({i for i in ids if ids.count(i) > 1})}")
    backend = backend or LocalBackend()
    store = ResultStore(root)
    store.root.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    with _RootLock(store.root):
        store.check_design(design)
        store.remove_stale()
        pending = [job for job in jobs if not store.is_done(job.id)]
        report = RunReport(store.root, len(jobs), len(jobs) - len(pending))
        if limit is not None:
            pending = pending[:limit]
        log.info("%s: %d %ss, %d finished, %d to run on the %s backend", store.root, len(jobs), unit,
                 report.already_done, len(pending), backend.name)  # fmt: skip
        with tqdm(total=len(jobs), initial=report.already_done, desc=desc, unit=unit,
                  disable=not progress, smoothing=0.1) as bar:  # fmt: skip
            for outcome in backend.run(task, pending) if pending else ():
                _record(store, outcome, report)
                bar.update(1)
                bar.set_postfix_str(f"{outcome.job_id}, {len(report.failed)} failed", refresh=False)
                if on_done is not None and outcome.files is not None:
                    on_done(outcome.job_id, outcome.files)
    report.wall_s = time.perf_counter() - t0
    return report


def _record(store: ResultStore, outcome: Outcome, report: RunReport) -> None:
    if outcome.error is None:
        store.write(outcome.job_id, outcome.files)
        report.ran.append(outcome.job_id)
        return
    store.write_failure(outcome)
    report.failed[outcome.job_id] = outcome.error
    log.error("%s failed: %s", outcome.job_id, outcome.error)


# --- local processes ----------------------------------------------------------------------------


class LocalBackend:
    """Worker processes on this machine (``workers``: 0 = every core; 1 = in this process, serially).

    Each worker is started once (forkserver), runs ``task.setup`` and then one job at a time. A
    worker that dies is replaced, and only the job it was running is charged an attempt; the
    standard library's pools cannot do this (``concurrent.futures`` fails every pending job when a
    worker dies, ``multiprocessing.Pool`` waits forever for the lost one).
    """

    name = "local"

    def __init__(self, workers: int = 0, *, max_retries: int = DEFAULT_MAX_RETRIES):
        if workers < 0 or max_retries < 0:
            raise ConfigError(f"workers and max_retries must be >= 0, got {workers} and {max_retries}")
        self.workers = workers or os.cpu_count() or 1
        self.max_retries = max_retries

    def run(self, task: Task, jobs: Sequence[Job]) -> Iterator[Outcome]:
        if (self.workers == 1 or len(jobs) == 1) and not task.fresh_process:
            yield from _run_serially(task, jobs)
        else:
            yield from _ProcessPool(task, min(self.workers, len(jobs)), self.max_retries).run(jobs)


def _run_serially(task: Task, jobs: Iterable[Job]) -> Iterator[Outcome]:
    prepare_worker_environment()
    context, setup_error, setup_tb = _setup(task.setup, task.setup_args)
    try:
        for job in jobs:
            if setup_error is not None:
                yield Outcome(job.id, None, setup_error, setup_tb)
            else:
                yield Outcome(job.id, *_attempt(task.run, context, job.payload))
    finally:
        task.close(context)


def _local_worker(conn, task_pickle: bytes) -> None:
    """A worker process: set up once, then run the jobs the driver sends until it sends ``None``.

    The task comes pickled: unpickling imports its modules (numpy among them), which must happen
    after :func:`prepare_worker_environment`."""
    prepare_worker_environment()
    task = pickle.loads(task_pickle)
    context, setup_error, setup_tb = _setup(task.setup, task.setup_args)
    try:
        while (message := conn.recv()) is not None:
            job_id, payload = message
            if setup_error is not None:
                conn.send((job_id, None, setup_error, setup_tb))
            else:
                conn.send((job_id, *_attempt(task.run, context, payload)))
    except (EOFError, BrokenPipeError, KeyboardInterrupt):
        pass  # the driver is gone or stopping
    finally:
        task.close(context)


@dataclass
class _Worker:
    process: Any
    conn: Any
    job: Job | None = None


def _start_worker(ctx, task_pickle: bytes) -> _Worker:
    """A :func:`_local_worker` process started from ``ctx`` (a fork-server context), idle."""
    parent, child = ctx.Pipe()
    process = ctx.Process(target=_local_worker, args=(child, task_pickle), daemon=True)
    process.start()
    child.close()
    return _Worker(process, parent)


class _ProcessPool:
    def __init__(self, task: Task, n_workers: int, max_retries: int):
        import multiprocessing as mp

        prepare_worker_environment()  # inherited by the fork server if it starts now
        self.ctx = mp.get_context("forkserver")
        self.task_pickle, self.n_workers, self.max_retries = pickle.dumps(task), n_workers, max_retries
        self.fresh_process = task.fresh_process

    def _start(self) -> _Worker:
        return _start_worker(self.ctx, self.task_pickle)

    def run(self, jobs: Sequence[Job]) -> Iterator[Outcome]:
        from multiprocessing.connection import wait

        queue = list(reversed(jobs))  # pop() takes them in order
        deaths: dict[str, int] = {}
        workers = [self._start() for _ in range(self.n_workers)]
        try:
            while queue or any(w.job is not None for w in workers):
                for i, w in enumerate(workers):
                    if w.job is None and queue:
                        if w.process is None:  # retired after a fresh-process job
                            workers[i] = w = self._start()
                        w.job = queue.pop()
                        w.conn.send((w.job.id, w.job.payload))
                busy = [w for w in workers if w.job is not None]
                ready = set(wait([w.conn for w in busy] + [w.process.sentinel for w in busy]))
                for i, w in enumerate(workers):
                    if w.job is None or not ({w.conn, w.process.sentinel} & ready):
                        continue
                    outcome = self._receive(w)
                    if outcome is None:  # the worker died in the middle of its job
                        job, workers[i] = w.job, self._start()
                        outcome = self._retry_or_fail(job, w.process.exitcode, deaths, queue)
                    else:
                        w.job = None
                        if self.fresh_process:  # the next job gets a process of its own
                            self._stop([w])
                            workers[i] = _Worker(None, None)
                    if outcome is not None:
                        yield outcome
        finally:
            self._stop(workers)

    @staticmethod
    def _receive(w: _Worker) -> Outcome | None:
        try:
            if w.conn.poll():
                return Outcome(*w.conn.recv())
        except (EOFError, OSError):
            pass
        w.process.join(5.0)
        return None

    def _retry_or_fail(self, job: Job, exitcode, deaths: dict[str, int], queue: list[Job]) -> Outcome | None:
        deaths[job.id] = deaths.get(job.id, 0) + 1
        if deaths[job.id] <= self.max_retries:
            log.warning("the worker running %s died (exit code %s); retrying it", job.id, exitcode)
            queue.append(job)
            return None
        return Outcome(
            job.id, None, f"its worker process died {deaths[job.id]} times (last exit code {exitcode})"
        )

    @staticmethod
    def _stop(workers: list[_Worker]) -> None:
        workers = [w for w in workers if w.process is not None]
        for w in workers:
            try:
                w.conn.send(None)
            except OSError:
                pass
        for w in workers:
            w.process.join(timeout=2.0 if w.job is None else 0.0)
            if w.process.is_alive():
                w.process.terminate()
                w.process.join()
            w.conn.close()


# --- Ray ----------------------------------------------------------------------------------------


def import_ray():
    """The ``ray`` module, or a one-line :class:`ConfigError` naming the extra.

    Ray reads its settings when imported: offline use needs token authentication and the usage
    report switched off (a cluster that wants them sets these variables in its environment)."""
    os.environ.setdefault("RAY_AUTH_MODE", "disabled")
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    try:
        import ray
    except ImportError:
        raise ConfigError(RAY_EXTRA_MESSAGE) from None
    return ray


class RayBackend:
    """Ray tasks with retries for lost workers.

    address : an existing cluster (``"auto"``, ``"HOST:PORT"``); ``None`` starts a local Ray
        instance with ``workers`` CPUs (0 = every core) for this run. When Ray is already
        initialised in this process (e.g. by a caller running several experiments), that instance
        is used and left running.

    Inputs go by value (the payload in the task's arguments, the setup arguments once into the
    object store), results come back to the driver: the nodes need sharedgrasp installed, not a
    shared file system.
    """

    name = "ray"

    def __init__(
        self, address: str | None = None, workers: int = 0, *, max_retries: int = DEFAULT_MAX_RETRIES
    ):
        if workers < 0 or max_retries < 0:
            raise ConfigError(f"workers and max_retries must be >= 0, got {workers} and {max_retries}")
        self.address, self.workers, self.max_retries = address, workers, max_retries
        import_ray()  # fail before any work when the extra is missing

    def run(self, task: Task, jobs: Sequence[Job]) -> Iterator[Outcome]:
        ray = import_ray()
        owned_temp = self._init(ray)
        try:
            if task.fresh_process:
                remote = ray.remote(num_cpus=1, max_retries=self.max_retries)(_ray_fresh_job)
                task_ref = ray.put(pickle.dumps(task))
                refs = {remote.remote(task_ref, job.payload, self.max_retries): job.id for job in jobs}
            else:
                remote = ray.remote(num_cpus=1, max_retries=self.max_retries)(_ray_job)
                setup_ref = ray.put((task.setup, task.setup_args))
                token = uuid.uuid4().hex  # identifies this run's setup in the workers' cache
                refs = {remote.remote(task.run, setup_ref, token, job.payload): job.id for job in jobs}
            try:
                while refs:
                    done, _ = ray.wait(list(refs), num_returns=1)
                    for ref in done:
                        yield self._outcome(ray, ref, refs.pop(ref))
            finally:
                for ref in refs:  # stopped early: the cluster must not go on with them
                    ray.cancel(ref, force=True)
        finally:
            if owned_temp is not None:
                ray.shutdown()
                shutil.rmtree(owned_temp, ignore_errors=True)

    def _outcome(self, ray, ref, job_id: str) -> Outcome:
        try:
            files, error, tb = ray.get(ref)
        except ray.exceptions.RayError as exc:  # lost after every retry
            files, error, tb = None, f"lost by Ray after {self.max_retries} retries: {exc}", ""
        return Outcome(job_id, files, error, tb)

    def _init(self, ray) -> str | None:
        """Connect to (or start) Ray unless this process already did; the temp dir to remove, if owned."""
        if ray.is_initialized():
            return None
        prepare_worker_environment()  # inherited by the workers of a local instance
        kwargs: dict = {"include_dashboard": False, "log_to_driver": False, "logging_level": logging.WARNING}
        temp = None
        if self.address is None:
            import tempfile

            temp = tempfile.mkdtemp(prefix="sharedgrasp-ray-")  # short: Ray's socket paths must fit
            kwargs |= {"num_cpus": self.workers or os.cpu_count() or 1, "_temp_dir": temp}
        try:
            ray.init(address=self.address or "local", **kwargs)
        except (ConnectionError, RuntimeError, ValueError) as exc:
            shutil.rmtree(temp or "", ignore_errors=True)
            where = "a local Ray instance" if self.address is None else f"the Ray cluster at {self.address!r}"
            raise ConfigError(f"could not start or reach {where}: {exc}") from exc
        return temp or ""


_RAY_CONTEXTS: dict[str, tuple[Any, str | None, str]] = {}


def _ray_job(run: Callable, setup: tuple, token: str, payload: Any) -> tuple[dict | None, str | None, str]:
    """A Ray task: the worker's setup once per run (cached by ``token``), then the job."""
    prepare_worker_environment()
    if token not in _RAY_CONTEXTS:
        _RAY_CONTEXTS.clear()  # a previous run's context is not needed any more
        _RAY_CONTEXTS[token] = _setup(*setup)
    context, setup_error, setup_tb = _RAY_CONTEXTS[token]
    if setup_error is not None:
        return None, setup_error, setup_tb
    return _attempt(run, context, payload)


def _ray_fresh_job(task_pickle: bytes, payload: Any, max_retries: int) -> tuple[dict | None, str | None, str]:
    """A Ray task of a ``fresh_process`` task: the job runs in a process of its own, started from
    this Ray worker's fork server as the local backend starts its workers, so a job costs what a
    local one does (with a fresh Ray worker per job, ``max_calls=1``, a 6-trial study took 20.8 s
    on a running Ray instance against 18.3 s locally; this way 18.8 s against 18.1 s:
    ``benchmarks/bench_jobs.py``). A job whose process dies runs again in a new one, at most
    ``max_retries`` times, as on the local backend."""
    import multiprocessing as mp

    prepare_worker_environment()
    ctx = mp.get_context("forkserver")
    exitcode = None
    for _ in range(max_retries + 1):
        worker = _start_worker(ctx, task_pickle)
        try:
            worker.conn.send(("ray", payload))
            _, files, error, tb = worker.conn.recv()
        except (EOFError, OSError):  # the job's process died in the middle of it
            worker.process.join(5.0)
            exitcode = worker.process.exitcode
            continue
        _ProcessPool._stop([worker])
        return files, error, tb
    return None, f"its worker process died {max_retries + 1} times (last exit code {exitcode})", ""


def make_backend(name: str = "local", *, workers: int = 0, address: str | None = None) -> Backend:
    """The backend of a command line's ``--backend``, ``--workers`` and ``--address``."""
    if name not in BACKENDS:
        raise ConfigError(f"unknown backend {name!r}; valid: {list(BACKENDS)}")
    if workers < 0:
        raise ConfigError(f"workers must be >= 0 (0 = every core), got {workers}")
    if name == "local":
        if address is not None:
            raise ConfigError("--address names a Ray cluster; it needs --backend ray")
        return LocalBackend(workers)
    return RayBackend(address, workers)


def makespan_s(costs_s: Sequence[float], workers: int) -> float:
    """Wall time [s] of jobs of the given costs, in this order, on ``workers`` (each free worker takes
    the next job, as both backends do; no start-up or transfer time)."""
    import heapq

    if workers < 1:
        raise ConfigError(f"workers must be >= 1, got {workers}")
    free_at = [0.0] * min(workers, max(1, len(costs_s)))
    for cost in costs_s:
        heapq.heappush(free_at, heapq.heappop(free_at) + float(cost))
    return max(free_at)
