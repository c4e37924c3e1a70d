"""The job runner (sharedgrasp.jobs): stable ids, per-job results written by the driver, resume
without recomputation (also after a SIGKILL of a worker or of the driver), failures recorded
without stopping the others, results independent of the completion order, and the same study and
heatmap files on the local and the Ray backend."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from sharedgrasp.errors import ConfigError
from sharedgrasp.jobs import Job, LocalBackend, ResultStore, Task, make_backend, makespan_s, run_jobs

TESTS_DIR = Path(__file__).resolve().parent


# --- jobs the tests run (module level: the workers import them by name) -------------------------


def _setup(log_dir: str) -> dict:
    with open(Path(log_dir) / "setups", "a") as f:
        f.write(f"{os.getpid()}\n")
    return {"pid": os.getpid()}


def _job(context: dict, p: dict) -> dict[str, bytes]:
    """A seeded job that logs each attempt; it can sleep, raise, or kill its own worker."""
    log = Path(p["log_dir"])
    with open(log / f"{p['name']}.attempts", "a") as f:
        f.write("x")
    time.sleep(p.get("sleep_s", 0.0))
    kill = p.get("kill")
    if kill == "always" or (kill == "first" and not (log / f"{p['name']}.killed").exists()):
        (log / f"{p['name']}.killed").touch()
        os.kill(os.getpid(), signal.SIGKILL)  # in the middle of the job: attempt logged, no result
    if p.get("fail"):
        raise ValueError(f"job {p['name']} was told to fail")
    draw = float(np.random.default_rng(p["seed"]).normal())
    body = {
        "name": p["name"],
        "seed": p["seed"],
        "draw": draw,
        "setup_pid_is_mine": context["pid"] == os.getpid(),
    }
    return {"result.json": json.dumps(body).encode(), "sub/value.txt": f"{draw!r}".encode()}


def _jobs(log_dir: Path, n: int = 4, **extra) -> list[Job]:
    jobs = []
    for i in range(n):
        payload = {"name": f"j{i}", "seed": 100 + i, "log_dir": str(log_dir)}
        payload |= extra.get(f"j{i}", {})
        jobs.append(Job(f"j{i}", payload))
    return jobs


def _task(log_dir: Path) -> Task:
    return Task(_job, setup=_setup, setup_args=(str(log_dir),))


def _attempts(log_dir: Path, name: str) -> int:
    path = log_dir / f"{name}.attempts"
    return len(path.read_text()) if path.exists() else 0


def _files(root: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(root)): p.read_bytes()
        for p in sorted(root.rglob("*"))
        if p.is_file() and p.name not in ("jobs.json", ".lock")
    }


DESIGN = {"kind": "test", "version": 1}


@pytest.fixture
def log_dir(tmp_path):
    d = tmp_path / "log"
    d.mkdir()
    return d


# --- the local backend ----------------------------------------------------------------------------


def test_results_are_independent_of_workers_and_completion_order(tmp_path, log_dir):
    serial = run_jobs(_jobs(log_dir), tmp_path / "serial", _task(log_dir), design=DESIGN,
                      backend=LocalBackend(1), progress=False)  # fmt: skip
    # Two workers, the first jobs slowest: they finish in another order than they were listed.
    slow = {"j0": {"sleep_s": 0.6}, "j1": {"sleep_s": 0.3}}
    order = []
    run_jobs(_jobs(log_dir, **slow), tmp_path / "pool", _task(log_dir), design=DESIGN,
             backend=LocalBackend(2), progress=False, on_done=lambda i, f: order.append(i))  # fmt: skip
    assert order != ["j0", "j1", "j2", "j3"] and sorted(order) == ["j0", "j1", "j2", "j3"]
    assert serial.ran == ["j0", "j1", "j2", "j3"] and not serial.failed
    assert _files(tmp_path / "serial") == _files(tmp_path / "pool")
    result = json.loads((tmp_path / "pool" / "j2" / "result.json").read_text())
    assert result["draw"] == float(np.random.default_rng(102).normal()) and result["setup_pid_is_mine"]
    setups = (log_dir / "setups").read_text().split()
    assert len(setups) == 1 + 2  # once in this process (serial), once per worker process


@pytest.mark.parametrize("workers", [1, 2])
def test_a_fresh_process_task_runs_every_job_in_a_process_of_its_own(tmp_path, log_dir, workers):
    """``Task(fresh_process=True)`` (the study's trials): one setup per job, in a new process each
    time, even with one worker; the results are those of the reused workers."""
    fresh = Task(_job, setup=_setup, setup_args=(str(log_dir),), fresh_process=True)
    run = run_jobs(
        _jobs(log_dir),
        tmp_path / "fresh",
        fresh,
        design=DESIGN,
        backend=LocalBackend(workers),
        progress=False,
    )
    assert sorted(run.ran) == ["j0", "j1", "j2", "j3"] and not run.failed
    setups = (log_dir / "setups").read_text().split()
    assert len(setups) == 4 and len(set(setups)) == 4 and str(os.getpid()) not in setups
    reused = run_jobs(_jobs(log_dir), tmp_path / "reused", _task(log_dir), design=DESIGN,
                      backend=LocalBackend(workers), progress=False)  # fmt: skip
    assert not reused.failed and _files(tmp_path / "fresh") == _files(tmp_path / "reused")


def test_a_failing_job_is_recorded_and_retried_on_the_next_run(tmp_path, log_dir):
    root = tmp_path / "r"
    report = run_jobs(_jobs(log_dir, j1={"fail": True}), root, _task(log_dir), design=DESIGN,
                      backend=LocalBackend(2), progress=False)  # fmt: skip
    assert sorted(report.ran) == ["j0", "j2", "j3"]
    assert list(report.failed) == ["j1"] and "told to fail" in report.failed["j1"]
    record = json.loads((root / "j1.error.json").read_text())
    assert "ValueError" in record["error"] and "Traceback" in record["traceback"]
    assert not (root / "j1").exists() and ResultStore(root).failures() == {"j1": record["error"]}
    again = run_jobs(
        _jobs(log_dir), root, _task(log_dir), design=DESIGN, backend=LocalBackend(2), progress=False
    )
    assert again.ran == ["j1"] and again.already_done == 3
    assert not (root / "j1.error.json").exists() and ResultStore(root).failures() == {}
    assert [_attempts(log_dir, f"j{i}") for i in range(4)] == [1, 2, 1, 1]


def test_resume_computes_only_the_missing_jobs(tmp_path, log_dir):
    root = tmp_path / "r"
    first = run_jobs(_jobs(log_dir), root, _task(log_dir), design=DESIGN, backend=LocalBackend(1),
                     progress=False, limit=2)  # fmt: skip
    assert first.ran == ["j0", "j1"] and first.planned == 4
    stamps = {i: (root / i / "result.json").stat().st_mtime_ns for i in ("j0", "j1")}
    (root / ".j2.12345.tmp").mkdir()  # a write a killed driver left behind
    second = run_jobs(
        _jobs(log_dir), root, _task(log_dir), design=DESIGN, backend=LocalBackend(2), progress=False
    )
    assert sorted(second.ran) == ["j2", "j3"] and second.already_done == 2
    assert {i: (root / i / "result.json").stat().st_mtime_ns for i in stamps} == stamps
    assert not (root / ".j2.12345.tmp").exists()
    assert [_attempts(log_dir, f"j{i}") for i in range(4)] == [1, 1, 1, 1]
    with pytest.raises(ConfigError, match="another design"):
        run_jobs(_jobs(log_dir), root, _task(log_dir), design={"kind": "other"}, progress=False)


def test_a_killed_worker_costs_its_job_one_attempt_and_nothing_else(tmp_path, log_dir):
    root = tmp_path / "r"
    jobs = _jobs(
        log_dir, n=5, j0={"sleep_s": 0.3}, j2={"kill": "first", "sleep_s": 0.2}, j4={"kill": "always"}
    )
    report = run_jobs(jobs, root, _task(log_dir), design=DESIGN, backend=LocalBackend(2, max_retries=2),
                      progress=False)  # fmt: skip
    assert sorted(report.ran) == ["j0", "j1", "j2", "j3"]
    assert list(report.failed) == ["j4"] and "died 3 times" in report.failed["j4"]
    assert [_attempts(log_dir, f"j{i}") for i in range(5)] == [1, 1, 2, 1, 3]
    reference = run_jobs(_jobs(log_dir, n=4), tmp_path / "ref", _task(log_dir), design=DESIGN,
                         backend=LocalBackend(1), progress=False)  # fmt: skip
    assert not reference.failed and _files(root) | {} == {
        **_files(tmp_path / "ref"),
        "j4.error.json": (root / "j4.error.json").read_bytes(),
    }


_DRIVER = """
import sys
sys.path.insert(0, {tests!r})
from pathlib import Path
import test_jobs
from sharedgrasp.jobs import LocalBackend, run_jobs
log = Path({log!r})
jobs = test_jobs._jobs(log, n=6, **{{f"j{{i}}": {{"sleep_s": 0.4}} for i in range(6)}})
run_jobs(jobs, {root!r}, test_jobs._task(log), design=test_jobs.DESIGN, backend=LocalBackend(2), progress=False)
"""


def test_a_killed_driver_loses_nothing_finished(tmp_path, log_dir):
    root = tmp_path / "r"
    script = _DRIVER.format(tests=str(TESTS_DIR), log=str(log_dir), root=str(root))
    driver = subprocess.Popen([sys.executable, "-c", script])
    deadline = time.monotonic() + 120
    while len([p for p in root.glob("j*") if p.is_dir()]) < 2 and time.monotonic() < deadline:
        assert driver.poll() is None, "the driver ended before it was killed"
        time.sleep(0.05)
    driver.send_signal(signal.SIGKILL)
    driver.wait()
    finished = sorted(p.name for p in root.glob("j*") if p.is_dir())
    assert 2 <= len(finished) < 6
    stamps = {i: (root / i / "result.json").stat().st_mtime_ns for i in finished}
    report = run_jobs(_jobs(log_dir, n=6), root, _task(log_dir), design=DESIGN, backend=LocalBackend(2),
                      progress=False)  # the lock died with the driver  # fmt: skip
    assert report.already_done == len(finished) and sorted(report.ran + finished) == [
        f"j{i}" for i in range(6)
    ]
    assert {i: (root / i / "result.json").stat().st_mtime_ns for i in finished} == stamps
    assert all(_attempts(log_dir, i) == 1 for i in finished)  # never recomputed
    assert not list(root.glob(".*.tmp"))


def test_one_driver_per_root(tmp_path, log_dir):
    from sharedgrasp.jobs import _RootLock

    root = tmp_path / "r"
    root.mkdir()
    with _RootLock(root), pytest.raises(ConfigError, match="another process"):
        run_jobs(_jobs(log_dir), root, _task(log_dir), design=DESIGN, progress=False)


def test_bad_input_is_refused():
    with pytest.raises(ConfigError, match="unique"):
        run_jobs([Job("a", 1), Job("a", 2)], "/nonexistent", Task(_job), design={}, progress=False)
    for bad in ("", "a/b", ".hidden"):
        with pytest.raises(ConfigError, match="plain file name"):
            Job(bad, None)
    with pytest.raises(ConfigError, match="unknown backend 'dask'"):
        make_backend("dask")
    with pytest.raises(ConfigError, match="needs --backend ray"):
        make_backend("local", address="auto")
    with pytest.raises(ConfigError, match=">= 0"):
        make_backend("local", workers=-1)


def test_a_missing_ray_extra_names_it(monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray raises ImportError
    with pytest.raises(
        ConfigError, match=r"^the Ray backend needs the ray extra: pip install 'sharedgrasp\[ray\]'$"
    ):
        make_backend("ray")


def test_makespan_of_list_scheduling():
    assert makespan_s([3.0, 3.0, 3.0, 3.0], 2) == 6.0
    assert makespan_s([5.0, 1.0, 1.0, 1.0], 2) == 5.0  # the long job bounds it
    assert makespan_s([1.0, 1.0, 5.0], 2) == 6.0  # in order: the long one starts last
    assert makespan_s([2.0, 4.0], 1) == 6.0 and makespan_s([], 4) == 0.0
    rng = np.random.default_rng(0)
    costs = rng.uniform(1.0, 2.0, 50)
    assert costs.sum() / 4 <= makespan_s(costs, 4) <= costs.sum() / 4 + costs.max()


# --- Ray: one local two-CPU instance for every Ray test -------------------------------------------


@pytest.fixture(scope="session")
def ray_instance(tmp_path_factory):
    # Offline, as root: no token authentication, no usage report (read by Ray at its import).
    os.environ.setdefault("RAY_AUTH_MODE", "disabled")
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    ray = pytest.importorskip("ray")
    # The workers import this module's jobs by name.
    os.environ["PYTHONPATH"] = os.pathsep.join(filter(None, [str(TESTS_DIR), os.environ.get("PYTHONPATH")]))
    import tempfile

    temp = tempfile.mkdtemp(prefix="sg-ray-")  # short: Ray's socket paths must fit
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, _temp_dir=temp)
    yield ray
    ray.shutdown()
    shutil.rmtree(temp, ignore_errors=True)


def test_ray_gives_the_local_results_and_retries_a_killed_worker(ray_instance, tmp_path, log_dir):
    jobs = _jobs(log_dir, n=5, j1={"fail": True}, j3={"kill": "first", "sleep_s": 0.2})
    ray_report = run_jobs(jobs, tmp_path / "ray", _task(log_dir), design=DESIGN, backend=make_backend("ray"),
                          progress=False)  # fmt: skip
    assert sorted(ray_report.ran) == ["j0", "j2", "j3", "j4"] and list(ray_report.failed) == ["j1"]
    assert _attempts(log_dir, "j3") == 2 and _attempts(log_dir, "j0") == 1
    local = run_jobs(_jobs(log_dir, n=5, j1={"fail": True}), tmp_path / "local", _task(log_dir), design=DESIGN,
                     backend=LocalBackend(2), progress=False)  # fmt: skip
    assert sorted(local.ran) == sorted(ray_report.ran)
    strip = {"j1.error.json"}  # the traceback names the worker's frames
    ray_files = {k: v for k, v in _files(tmp_path / "ray").items() if k not in strip}
    assert ray_files == {k: v for k, v in _files(tmp_path / "local").items() if k not in strip}
    assert ray_instance.is_initialized()  # a caller's instance is used and left running


def test_ray_runs_a_fresh_process_task_in_a_process_per_job_and_retries_a_killed_one(
    ray_instance, tmp_path, log_dir
):
    """On Ray a ``fresh_process`` job runs in a process the Ray worker starts for it: one setup
    per attempt, each in a new process (not the Ray worker's, not the driver's); a job whose
    process is killed runs again; the results are the local backend's."""
    fresh = Task(_job, setup=_setup, setup_args=(str(log_dir),), fresh_process=True)
    jobs = _jobs(log_dir, n=4, j2={"kill": "first", "sleep_s": 0.2})
    ray_run = run_jobs(
        jobs, tmp_path / "ray", fresh, design=DESIGN, backend=make_backend("ray"), progress=False
    )
    assert sorted(ray_run.ran) == ["j0", "j1", "j2", "j3"] and not ray_run.failed
    assert _attempts(log_dir, "j2") == 2 and _attempts(log_dir, "j0") == 1
    setups = (log_dir / "setups").read_text().split()
    assert len(setups) == 5 and len(set(setups)) == 5 and str(os.getpid()) not in setups
    for name in ("j0", "j1", "j2", "j3"):
        assert json.loads((tmp_path / "ray" / name / "result.json").read_text())["setup_pid_is_mine"]
    local = run_jobs(_jobs(log_dir), tmp_path / "local", fresh, design=DESIGN, backend=LocalBackend(2),
                     progress=False)  # fmt: skip
    assert not local.failed and _files(tmp_path / "ray") == _files(tmp_path / "local")
    always = run_jobs(_jobs(log_dir, n=1, j0={"kill": "always"}), tmp_path / "always", fresh, design=DESIGN,
                      backend=make_backend("ray"), progress=False)  # fmt: skip
    assert "died" in always.failed["j0"]


TIMINGS = {"seconds", "row_seconds_total", "wall_s", "cpu_s", "trial_cost", "real_time_factor", "software"}


def _without_timings(value):
    if isinstance(value, dict):
        return {k: _without_timings(v) for k, v in value.items() if k not in TIMINGS}
    if isinstance(value, list):
        return [_without_timings(v) for v in value]
    return value


def test_the_study_is_the_same_on_both_backends(ray_instance, tmp_path):
    from sharedgrasp.experiments.report import build_report
    from sharedgrasp.experiments.study import StudyConfig, load_trials, run_study

    config = StudyConfig(subjects=1, seed=4, experiments=(1,), repetitions=1, max_duration_s=1.0,
                         conditions=("hmd", "lcd"))  # fmt: skip
    for name, backend in (("local", LocalBackend(2)), ("ray", make_backend("ray"))):
        run = run_study(config, tmp_path / name, backend=backend, progress=False)
        assert len(run.ran) == 2 and not run.failed
        build_report(tmp_path / name)
    studies = [json.loads((tmp_path / n / "study.json").read_text()) for n in ("local", "ray")]
    assert _without_timings(studies[0]) == _without_timings(studies[1])
    local, ray = load_trials(tmp_path / "local"), load_trials(tmp_path / "ray")
    assert [t.key for t in local] == [t.key for t in ray] == ["1_s01_hmd_1", "1_s01_lcd_1"]
    for a, b in zip(local, ray, strict=True):
        assert _without_timings(a.summary) == _without_timings(b.summary) and a.metrics == b.metrics
        assert (a.directory / "trajectory.csv").read_bytes() == (b.directory / "trajectory.csv").read_bytes()


def test_the_heatmap_is_the_same_on_both_backends(ray_instance, tmp_path):
    from sharedgrasp.experiments.heatmap import HeatmapConfig, run_heatmap

    coarse = HeatmapConfig(x_range_m=(0.60, 0.65), y_range_m=(-0.10, 0.0), z_range_m=(0.50, 0.55), step_m=0.05,
                           num_samples=80, elevation_bin_deg=30.0, restarts=1)  # fmt: skip
    summaries = [
        run_heatmap(coarse, tmp_path / n, backend=b, seed=3, progress=False)
        for n, b in (("local", LocalBackend(2)), ("ray", make_backend("ray")))
    ]
    assert summaries[0]["complete"] and summaries[0]["positions"]["count"] == 12
    written = [json.loads((tmp_path / n / "heatmap.json").read_text()) for n in ("local", "ray")]
    assert _without_timings(written[0]) == _without_timings(written[1])
    with (
        np.load(tmp_path / "local" / "heatmap_values.npz") as a,
        np.load(tmp_path / "ray" / "heatmap_values.npz") as b,
    ):
        for key in a.files:
            np.testing.assert_array_equal(a[key], b[key])
