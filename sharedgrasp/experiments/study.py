"""The simulated user study of the paper's section IV: both experiments, resumable, in parallel.

Design (paper section IV; subjects from :mod:`sharedgrasp.experiments.population`):

- Experiment 1 (``single`` scenario): one trial per subject and condition, LCD, HMD and SC, each
  trial five grasp-and-place cycles of the one bottle. Condition order is counterbalanced by
  cycling through all six orders of the three conditions (subjects 1-6 get the six orders, 7-12
  again, ...), so with 10 subjects each condition appears first three or four times.
- Experiment 2 (``multi`` scenario): three trials per subject in each of SC and HMD, each trial
  the three bottles in the order #1, #3, #2; conditions in blocks, AB for even-numbered and BA
  for odd-numbered subjects.

The simulated operator neither learns nor tires, so order changes nothing but the bookkeeping;
it is kept (and recorded per trial) because the same design is what a study with people needs.

Every trial has its own seed (from the study seed and the trial's identity, so adding subjects
or experiments leaves existing trials unchanged) and its own directory
``trials/<experiment>_<subject>_<condition>_<repetition>/`` with ``session.mcap`` (the full
record, :mod:`sharedgrasp.sessions`), ``trajectory.csv``, ``metrics.json`` and ``summary.json``
(which records the trial's cost, ``trial_cost``: wall and CPU seconds). Each trial is one job of
:mod:`sharedgrasp.jobs`: the worker computes it in a temporary directory of its own machine and
ships the files back; the driver writes them under a temporary name and renames the directory
into place, so a trial directory exists only when finished: an interrupted study resumes with the
missing trials and never recomputes or touches a finished one. :func:`plan_study` prices a study
from the costs finished trials recorded, without computing anything.
"""

from __future__ import annotations

import functools
import itertools
import json
import logging
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sharedgrasp.config import to_dict, write_json_atomic
from sharedgrasp.errors import ConfigError
from sharedgrasp.experiments.population import Subject, describe_population, draw_population
from sharedgrasp.jobs import Backend, Job, LocalBackend, ResultStore, RunReport, Task, makespan_s, run_jobs

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ExperimentDesign:
    """One experiment: its scenario, conditions (canonical order) and trials per condition."""

    number: int
    scenario: str
    conditions: tuple[str, ...]
    trials_per_condition: int
    grasps_per_trial: int  # RunConfig.repetitions: 0 = the scenario's own


EXPERIMENTS: dict[int, ExperimentDesign] = {
    1: ExperimentDesign(1, "single", ("lcd", "hmd", "sc"), trials_per_condition=1, grasps_per_trial=0),
    2: ExperimentDesign(2, "multi", ("sc", "hmd"), trials_per_condition=3, grasps_per_trial=0),
}


@dataclass(frozen=True)
class StudyConfig:
    """What defines a study; written as ``study_config.json``.

    ``repetitions`` (0 = the paper's) overrides, for quick runs, the grasps per trial in
    experiment 1 (paper: 5) and the trials per condition in experiment 2 (paper: 3).
    ``conditions`` restricts the study to some conditions (empty = every condition of each
    experiment), e.g. for a pilot run.
    """

    subjects: int = 10
    seed: int = 0
    experiments: tuple[int, ...] = (1, 2)
    repetitions: int = 0
    max_duration_s: float = 300.0
    conditions: tuple[str, ...] = ()
    scene: str = ""  # a scene file (or name) replacing every experiment's scene, with its task order

    def validate(self) -> None:
        if self.scene:
            from sharedgrasp.sim.scene import load_scene_spec

            load_scene_spec(self.scene)  # errors name the file and the field
        if self.subjects < 1:
            raise ConfigError(f"subjects must be >= 1, got {self.subjects}")
        unknown = [e for e in self.experiments if e not in EXPERIMENTS]
        if unknown or not self.experiments:
            raise ConfigError(f"unknown experiments {unknown or '(none)'}; valid: {sorted(EXPERIMENTS)}")
        if self.repetitions < 0:
            raise ConfigError(f"repetitions must be >= 0 (0 = the paper's), got {self.repetitions}")
        if not self.max_duration_s > 0:
            raise ConfigError(f"max_duration_s must be positive, got {self.max_duration_s}")
        valid = sorted({c for e in EXPERIMENTS.values() for c in e.conditions})
        unknown = [c for c in self.conditions if c not in valid]
        if unknown:
            raise ConfigError(f"unknown conditions {unknown}; valid: {valid}")

    def design_key(self) -> dict:
        """The settings every trial of one study directory must share."""
        return {"seed": self.seed, "repetitions": self.repetitions, "max_duration_s": self.max_duration_s}


@dataclass(frozen=True)
class TrialSpec:
    """One trial: who, which experiment and condition, which repetition, with which run config."""

    experiment: int
    subject: str
    subject_index: int
    condition: str
    repetition: int
    order: int  # position in the subject's own sequence of trials (0-based)
    seed: int
    config: object  # RunConfig (kept untyped here so this module imports without the pipeline)

    @property
    def key(self) -> str:
        return f"{self.experiment}_{self.subject}_{self.condition}_{self.repetition}"

    def describe(self) -> dict:
        return {
            "key": self.key,
            "experiment": self.experiment,
            "subject": self.subject,
            "condition": self.condition,
            "repetition": self.repetition,
            "order": self.order,
            "seed": self.seed,
        }


def condition_orders(design: ExperimentDesign, subject_index: int) -> tuple[str, ...]:
    """The subject's condition order (see the module docstring)."""
    if len(design.conditions) == 2:
        a, b = design.conditions
        return (a, b) if subject_index % 2 == 0 else (b, a)
    orders = list(itertools.permutations(design.conditions))
    return orders[subject_index % len(orders)]


def trial_seed(study_seed: int, experiment: int, subject_index: int, condition: str, repetition: int) -> int:
    """Seed of one trial, from the study seed and the trial's identity."""
    c = ("lcd", "hmd", "sc").index(condition)
    state = np.random.SeedSequence(
        [int(study_seed), experiment, subject_index, c, repetition]
    ).generate_state(1)
    return int(state[0])


def plan_trials(config: StudyConfig, subjects: list[Subject]) -> list[TrialSpec]:
    """Every trial of the study, in each subject's order (experiment 1 before experiment 2)."""
    from sharedgrasp.pipeline import RunConfig

    trials = []
    for subject in subjects:
        order = 0
        for number in sorted(config.experiments):
            design = EXPERIMENTS[number]
            grasps = design.grasps_per_trial
            n_trials = design.trials_per_condition
            if config.repetitions:
                if design.scenario == "single":
                    grasps = config.repetitions
                else:
                    n_trials = config.repetitions
            for condition in condition_orders(design, subject.index):
                if config.conditions and condition not in config.conditions:
                    continue
                for rep in range(1, n_trials + 1):
                    run = RunConfig(
                        scenario=design.scenario,
                        scene=config.scene,
                        condition=condition,
                        repetitions=grasps,
                        max_duration_s=config.max_duration_s,
                        operator=subject.params,
                    )
                    seed = trial_seed(config.seed, number, subject.index, condition, rep)
                    trials.append(
                        TrialSpec(number, subject.id, subject.index, condition, rep, order, seed, run)
                    )
                    order += 1
    return trials


# --- running one trial -----------------------------------------------------------------------


@functools.lru_cache(maxsize=1)
def software_revision() -> dict:
    """The package version and, when running from a git checkout, its commit (and whether the
    work tree had local changes): results depend on the code, so every trial records it.

    Read once per process (a worker keeps the modules it imported at its first trial, so the
    revision at that moment is the one its trials ran); callers must not modify the result."""
    import subprocess

    from sharedgrasp import __version__

    root = Path(__file__).resolve().parents[2]
    info: dict = {"version": __version__, "commit": None, "modified": None}
    try:
        commit = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "HEAD"],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout.strip()
        status = subprocess.run(
            [
                "git",
                "-C",
                str(root),
                "status",
                "--porcelain",
                "--untracked-files=no",
                "--",
                "sharedgrasp",
                "cpp",
            ],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout
        info |= {"commit": commit, "modified": bool(status.strip())}
    except (OSError, subprocess.SubprocessError):
        pass
    return info


def trial_done(trials_dir: Path, key: str) -> bool:
    return ResultStore(trials_dir).is_done(key)


def trial_files(spec: TrialSpec) -> dict[str, bytes]:
    """Run one trial in a temporary directory on the worker; its files by name (shipped to the driver)."""
    with tempfile.TemporaryDirectory(prefix=f"sharedgrasp-{spec.key}-") as tmp:
        _compute_trial(spec, Path(tmp))
        return {p.name: p.read_bytes() for p in sorted(Path(tmp).iterdir()) if not p.name.startswith(".")}


def _trial_job(_context: None, spec: TrialSpec) -> dict[str, bytes]:
    return trial_files(spec)


# Each trial in a process of its own: run after another trial in the same worker, a trial's
# simulation diverged from its fresh-process run (docs/reliability.md, "Determinism").
TRIAL_TASK = Task(_trial_job, fresh_process=True)


def run_trial(spec: TrialSpec, trials_dir: str | Path) -> dict:
    """Run one trial here and move its complete directory into place; returns its summary.

    Safe to call for a finished trial (returns the stored summary without running). A trial that
    fails leaves nothing behind.
    """
    store = ResultStore(trials_dir)
    if not store.is_done(spec.key):
        store.root.mkdir(parents=True, exist_ok=True)
        store.write(spec.key, trial_files(spec))
    return json.loads((store.path(spec.key) / "summary.json").read_text())


def _compute_trial(spec: TrialSpec, tmp: Path) -> dict:
    """Run the trial's session and write its files into ``tmp``; returns the summary."""
    from sharedgrasp.experiments.metrics import ViewCamera, trial_metrics
    from sharedgrasp.pipeline import Session
    from sharedgrasp.sessions import record_from_run, write_session
    from sharedgrasp.sim.zed import ZedConfig, zed_mode

    wall0, cpu0 = time.perf_counter(), time.process_time()
    software = dict(software_revision())
    session = Session(spec.config, spec.seed)
    try:
        zed = ZedConfig()
        camera = ViewCamera(
            zed_mode(zed.mode).intrinsics(), session.robot.link_pose("zed_left_optical_frame"), zed.near_m
        )
        result = session.run()
        operator_events = list(getattr(session.device, "events", []))
    finally:
        session.close()
    record = record_from_run(
        result,
        config=to_dict(spec.config),
        seed=spec.seed,
        control_dt_s=session.dt_s,
        operator_events=operator_events,
        extra={"camera": camera.to_dict(), "trial": spec.describe(), "software": software},
    )
    write_session(tmp / "session.mcap", record)
    result.trajectory.write_csv(tmp / "trajectory.csv")
    metrics = trial_metrics(record.trajectory, result.summary, camera, record.events, session.dt_s)
    write_json_atomic(tmp / "metrics.json", metrics)
    cost = {"wall_s": time.perf_counter() - wall0, "cpu_s": time.process_time() - cpu0}
    summary = {**result.summary, "trial": spec.describe(), "trial_cost": cost, "software": software}
    write_json_atomic(tmp / "summary.json", summary)  # written last: the trial is complete
    return summary


# --- the study -------------------------------------------------------------------------------


def _write_study_config(out: Path, config: StudyConfig, subjects: list[Subject]) -> None:
    ResultStore(out / "trials").check_design(config.design_key())  # before anything is overwritten
    write_json_atomic(
        out / "study_config.json",
        {
            "design": config.design_key(),
            "config": to_dict(config),
            "experiments": {n: to_dict(EXPERIMENTS[n]) for n in config.experiments},
            "subjects": [{"id": s.id, "drawn": s.drawn} for s in subjects],
            "population": describe_population(subjects),
        },
    )


def run_study(
    config: StudyConfig,
    out: str | Path,
    *,
    backend: Backend | None = None,
    workers: int = 0,
    progress: bool = True,
    on_trial_done: Callable[[str, dict], None] | None = None,
) -> RunReport:
    """Run (or resume) the study into ``out``; finished trials are skipped.

    Every trial is one job of :mod:`sharedgrasp.jobs` (id: the trial's key; payload: its
    :class:`TrialSpec`, seed and run configuration included), its directory written by the driver.

    Parameters
    ----------
    backend : a :mod:`sharedgrasp.jobs` backend; by default local processes, ``workers`` of them
        (0 = all cores; 1 runs the trials in this process).
    on_trial_done : callable, optional
        ``(key, summary)`` after each trial finishes (e.g. to stop early).

    Raises
    ------
    ConfigError
        If ``out`` holds a study of another design, or another study process works on it.
    """
    config.validate()
    out = Path(out)
    (out / "trials").mkdir(parents=True, exist_ok=True)
    subjects = draw_population(config.subjects, config.seed)
    _write_study_config(out, config, subjects)
    jobs = [Job(spec.key, spec) for spec in plan_trials(config, subjects)]

    def done(key: str, files: dict[str, bytes]) -> None:
        if on_trial_done is not None:
            on_trial_done(key, json.loads(files["summary.json"]))

    return run_jobs(jobs, out / "trials", TRIAL_TASK, design=config.design_key(),
                    backend=backend or LocalBackend(workers), progress=progress, desc="study", unit="trial",
                    on_done=done)  # fmt: skip


# --- the plan of a study (dry run) ------------------------------------------------------------


def recorded_costs(*outs: str | Path) -> dict[tuple[int, str], list[float]]:
    """CPU seconds of every finished trial under the given study directories, by (experiment, condition)."""
    costs: dict[tuple[int, str], list[float]] = {}
    for out in outs:
        for trial in load_trials(out):
            cost = trial.summary.get("trial_cost", {}).get("cpu_s")
            if cost is not None:
                costs.setdefault((int(trial.trial["experiment"]), trial.trial["condition"]), []).append(
                    float(cost)
                )
    return costs


def plan_study(config: StudyConfig, out: str | Path, costs: dict[tuple[int, str], list[float]],
               cores: Sequence[int]) -> dict:  # fmt: skip
    """What running ``config`` into ``out`` would do, computing nothing: the trials per experiment
    and condition, those already finished, and the expected cost from ``costs`` (recorded CPU
    seconds per trial, :func:`recorded_costs`): CPU time, and wall time on each number of ``cores``
    (each core takes the next trial, as the runners do; no start-up or transfer time).
    A group without recorded costs is costed at the mean over all recorded trials."""
    config.validate()
    trials_dir = Path(out) / "trials"
    specs = plan_trials(config, draw_population(config.subjects, config.seed))
    every = [c for values in costs.values() for c in values]
    fallback = float(np.mean(every)) if every else None
    groups: dict[tuple[int, str], dict] = {}
    pending_costs = []
    for spec in specs:
        group = (spec.experiment, spec.condition)
        known = costs.get(group)
        mean = float(np.mean(known)) if known else fallback
        row = groups.setdefault(group, {"experiment": spec.experiment, "condition": spec.condition, "trials": 0,
                                        "finished": 0, "recorded_trials": len(known or ()), "cpu_s_per_trial": mean})  # fmt: skip
        row["trials"] += 1
        if trial_done(trials_dir, spec.key):
            row["finished"] += 1
        elif mean is not None:
            pending_costs.append(mean)
    plan = {"subjects": config.subjects, "trials": len(specs), "groups": list(groups.values())}
    plan["finished"] = sum(g["finished"] for g in plan["groups"])
    plan["recorded_trials"] = len(every)
    if fallback is not None:
        plan["cpu_s_to_run"] = float(sum(pending_costs))
        plan["wall_s_by_cores"] = {int(n): makespan_s(pending_costs, int(n)) for n in cores}
    return plan


# --- loading results -------------------------------------------------------------------------


@dataclass
class TrialResult:
    """A finished trial as stored on disk."""

    key: str
    directory: Path
    summary: dict
    metrics: dict

    @property
    def trial(self) -> dict:
        return self.summary["trial"]


def load_trials(out: str | Path) -> list[TrialResult]:
    """Every finished trial under ``out/trials`` (sorted by key)."""
    trials_dir = Path(out) / "trials"
    results = []
    for d in sorted(trials_dir.iterdir()) if trials_dir.is_dir() else []:
        if d.name.startswith(".") or not (d / "summary.json").is_file():
            continue
        summary = json.loads((d / "summary.json").read_text())
        metrics = json.loads((d / "metrics.json").read_text())
        results.append(TrialResult(d.name, d, summary, metrics))
    return results


def recompute_metrics(trial_dir: str | Path) -> dict:
    """Recompute a finished trial's ``metrics.json`` from its session (the record of truth).

    ``metrics.json`` is derived data: this rewrites it (atomically) with the current metric
    definitions; the session and the summary are only read.
    """
    from sharedgrasp.experiments.metrics import ViewCamera, trial_metrics
    from sharedgrasp.sessions import read_session

    trial_dir = Path(trial_dir)
    record = read_session(trial_dir / "session.mcap")
    summary = json.loads((trial_dir / "summary.json").read_text())
    camera = ViewCamera.from_dict(record.extra["camera"])
    dt_s = 1.0 / float(record.config["control_rate_hz"])
    metrics = trial_metrics(record.trajectory, summary, camera, record.events, dt_s)
    write_json_atomic(trial_dir / "metrics.json", metrics)
    return metrics


def default_study_trials(config: StudyConfig) -> int:
    """How many trials a study has (without drawing subjects)."""
    total = 0
    for number in config.experiments:
        design = EXPERIMENTS[number]
        n = design.trials_per_condition
        if config.repetitions and design.scenario != "single":
            n = config.repetitions
        conditions = [c for c in design.conditions if not config.conditions or c in config.conditions]
        total += config.subjects * len(conditions) * n
    return total
