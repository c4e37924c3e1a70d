"""Accuracy of point-cloud compensation against the scene's ground truth (paper Fig. 4).

Each trial jitters every target around its position (Gaussian, with a uniform turn about its
axis), captures the scene with the head's simulated Xtion (fresh sensor noise), runs Algorithm 1
(:class:`~sharedgrasp.perception.compensation.PointCloudCompensator`) and compares each object's
result with the simulator's ground truth:

* ``axis_error_deg``: angle between the matched template's axis and the object's true axis
  (Fig. 4a; upright objects, so the true axis is the vertical);
* ``centroid_error_m``: distance between the object's solid centroid placed by the matched pose
  and its true position (Fig. 4b); the centroid lies on the axis, so the unobservable turn about
  the axis does not enter;
* ``orientation_error_deg`` (objects matched to an asymmetric template): the angle of the
  rotation between the matched pose and the true one, the least over the turns about the
  object's axis that map its template onto itself (:func:`yaw_symmetries_deg`; a box's half
  turn), and None for a template that is a body of revolution at its voxel size;
* ``identified``: the right template was chosen, or, for an object that is in no template, the
  object came out unmatched;
* ``time_ms``: matching time of the object against the whole library.
"""

from __future__ import annotations

import dataclasses
import json
import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sharedgrasp.config import to_dict
from sharedgrasp.errors import ConfigError, SimulationError
from sharedgrasp.experiments.template_builder import DEFAULT_RENDERER, XTION_MIN_RANGE_M, Renderer, SimCapture
from sharedgrasp.jobs import Backend, Job, LocalBackend, Task, run_jobs
from sharedgrasp.perception.compensation import CompensationConfig, PointCloudCompensator
from sharedgrasp.perception.library import TemplateLibrary

log = logging.getLogger(__name__)

# Paper section III.A, Fig. 4: medians per target (axis error [deg], centroid error [m]).
PAPER_MEDIANS = {"bottle_1": (5.057, 0.011), "bottle_2": (4.597, 0.009), "bottle_3": (4.900, 0.009)}


@dataclass(frozen=True)
class EvalConfig:
    """Parameters of the evaluation. ``jitter_sigma_m``: standard deviation of each target's
    position jitter per axis [m]; ``match_radius_m``: a cluster belongs to the target whose
    position is within this distance (horizontal) [m]."""

    scene: str = "multi"
    paper_targets: bool = True
    jitter_sigma_m: float = 0.01
    match_radius_m: float = 0.05
    library: str = ""  # directory; empty = the shipped default library
    xtion_min_range_m: float = XTION_MIN_RANGE_M
    renderer: Renderer = DEFAULT_RENDERER
    compensation: CompensationConfig = field(default_factory=CompensationConfig)

    def validate(self) -> None:
        if not 0.0 <= self.jitter_sigma_m <= 0.05:
            raise ConfigError(f"jitter_sigma_m must be in [0, 0.05] m, got {self.jitter_sigma_m}")
        if self.match_radius_m <= 0:
            raise ConfigError(f"match_radius_m must be > 0, got {self.match_radius_m}")
        self.compensation.validate()


@dataclass(frozen=True)
class ExtraTarget:
    """An object named on the command line: a catalogue name or an object TOML file, at (x, y) [m]."""

    source: str
    position_m: tuple[float, float]


@dataclass
class TargetRecord:
    """Per-trial measurements of one target."""

    object_name: str
    expected_template: str | None
    axis_error_deg: list[float] = field(default_factory=list)
    orientation_error_deg: list[float] = field(default_factory=list)
    centroid_error_m: list[float] = field(default_factory=list)
    identified: list[bool] = field(default_factory=list)
    time_ms: list[float] = field(default_factory=list)
    templates: list[str | None] = field(default_factory=list)

    def add(self, measurement: dict) -> None:
        """Append one trial's measurements (:func:`_measure_target`; ``None`` errors read as NaN)."""
        nan = float("nan")
        self.identified.append(bool(measurement["identified"]))
        self.templates.append(measurement["template"])
        self.time_ms.append(nan if measurement["time_ms"] is None else float(measurement["time_ms"]))
        for name in ("axis_error_deg", "orientation_error_deg", "centroid_error_m"):
            value = measurement.get(name)
            getattr(self, name).append(nan if value is None else float(value))

    def summary(self) -> dict:
        def median(values: list[float]) -> float | None:
            finite = [v for v in values if np.isfinite(v)]
            return float(np.median(finite)) if finite else None

        return {
            "object": self.object_name,
            "expected_template": self.expected_template,
            "trials": len(self.identified),
            "axis_error_deg_median": median(self.axis_error_deg),
            "orientation_error_deg_median": median(self.orientation_error_deg),
            "orientation_error_deg_max": max(
                (v for v in self.orientation_error_deg if np.isfinite(v)), default=None
            ),
            "centroid_error_m_median": median(self.centroid_error_m),
            "identified_fraction": float(np.mean(self.identified)) if self.identified else None,
            "time_ms_median": median(self.time_ms),
            "axis_error_deg": self.axis_error_deg,
            "orientation_error_deg": self.orientation_error_deg,
            "centroid_error_m": self.centroid_error_m,
            "matched_templates": self.templates,
            "time_ms": self.time_ms,
        }


def _load_spec(source: str):
    """ObjectSpec of a catalogue name, an object TOML file or a mesh file (OBJ, STL, PLY), and
    whether it is a catalogue entry."""
    from sharedgrasp.experiments.template_builder import object_source_spec
    from sharedgrasp.sim.objects import catalogue_names

    text = str(source)
    if (
        not (text.endswith((".toml", ".obj", ".stl", ".ply")) or "/" in text)
        and text not in catalogue_names()
    ):
        raise ConfigError(
            f"unknown object {source!r}; the catalogue has {catalogue_names()} (or give a .toml or mesh file)"
        )
    spec = object_source_spec(text)
    return spec, text in catalogue_names()


class EvalScene:
    """The simulated scene of the evaluation: the paper's targets and any extra objects."""

    def __init__(self, config: EvalConfig, extras: Sequence[ExtraTarget], *, seed: int):
        from sharedgrasp.sim.objects import object_model
        from sharedgrasp.sim.scene import SceneObject, load_scene_spec

        spec = load_scene_spec(config.scene)
        self.capture = SimCapture(
            config.scene, seed=seed, xtion_min_range_m=config.xtion_min_range_m, renderer=config.renderer
        )
        self.scene = self.capture.scene
        # target id -> (nominal (x, y), object name, in the catalogue?)
        self.targets: dict[str, tuple[np.ndarray, str, bool]] = {}
        if config.paper_targets:
            for placement in spec.objects:
                spec_obj = placement.object_spec()
                self.scene.add_object(spec_obj, self.scene.table_pose(placement.position_m), placement.key)
                self.targets[placement.key] = (
                    np.asarray(placement.position_m, float),
                    spec_obj.name,
                    bool(placement.name),
                )
        for i, extra in enumerate(extras):
            object_spec, in_catalogue = _load_spec(extra.source)
            key = f"extra_{i + 1}_{object_spec.name}"
            T = self.scene.table_pose(extra.position_m)
            model = object_model(object_spec)
            body = model.create_body(self.scene.client, T)
            self.scene.objects[key] = SceneObject(key, body, model, T.copy())
            self.targets[key] = (np.asarray(extra.position_m, float), object_spec.name, in_catalogue)
        if not self.targets:
            raise ConfigError("no targets: enable the paper targets or name objects on the command line")

    def jitter(self, rng: np.random.Generator, sigma_m: float, attempts: int = 100) -> None:
        """Move every target by N(0, sigma^2) per axis around its nominal position, turned uniformly;
        redrawn until no two objects overlap."""
        radii = {k: self.scene.objects[k].model.profile.radius_m for k in self.targets}
        for _ in range(attempts):
            xy = {k: nominal + rng.normal(0.0, sigma_m, 2) for k, (nominal, _, _) in self.targets.items()}
            keys = list(xy)
            clear = all(
                np.linalg.norm(xy[a] - xy[b]) > radii[a] + radii[b] + 0.002
                for i, a in enumerate(keys)
                for b in keys[i + 1 :]
            )
            if clear:
                for k in keys:
                    self.scene.set_object_pose(
                        k, self.scene.table_pose(tuple(xy[k]), rng.uniform(-np.pi, np.pi))
                    )
                return
        raise ConfigError(
            f"targets overlap in {attempts} jitter draws (sigma {sigma_m} m); space them further apart"
        )

    def close(self) -> None:
        self.capture.close()


def trial_seeds(seed: int, index: int) -> tuple[int, int]:
    """(jitter seed, Xtion noise seed) of trial ``index``: from the run's seed and the trial's index,
    so a trial does not depend on the others (or on how many there are)."""
    jitter, noise = np.random.SeedSequence([int(seed), int(index)]).generate_state(2)
    return int(jitter), int(noise)


class EvalWorker:
    """What one worker process keeps between trials: the library, the compensator and the scene."""

    def __init__(self, config: EvalConfig, extras: Sequence[ExtraTarget]):
        library = TemplateLibrary.load(config.library) if config.library else TemplateLibrary.default()
        self.config, self.library_names = config, list(library.names)
        # Turns about the axis that map each asymmetric template onto itself (None: any turn).
        self.symmetries_deg = {t.name: None if t.symmetric else yaw_symmetries_deg(t) for t in library}
        self.compensator = PointCloudCompensator(library, config.compensation)
        self.world = EvalScene(config, extras, seed=0)  # the noise is re-seeded per trial

    def trial(self, index: int, seed: int) -> dict:
        """One trial's measurements: per target, and the whole scene's matching time."""
        from sharedgrasp.experiments.template_builder import robot_joint_positions

        jitter_seed, noise_seed = trial_seeds(seed, index)
        self.world.jitter(np.random.default_rng(jitter_seed), self.config.jitter_sigma_m)
        self.world.capture.xtion.rng = np.random.default_rng(noise_seed)
        frame = self.world.capture.xtion.capture()
        output = self.compensator.compensate(
            frame.points_base,
            frame.colors,
            camera_position_base=frame.T_base_camera[:3, 3],
            joint_positions=robot_joint_positions(self.world.scene.robot),
        )
        targets = {
            key: _measure_target(
                key,
                self.world.scene,
                output.objects,
                self.config.match_radius_m,
                _expected(name, self),
                self.symmetries_deg,
            )
            for key, (_, name, _) in self.world.targets.items()
        }
        return {"index": index, "scene_time_ms": output.time_ms, "targets": targets}

    def close(self) -> None:
        self.world.close()


def _expected(name: str, worker: EvalWorker) -> str | None:
    return name if name in worker.library_names else None


def _trial_job(worker: EvalWorker, job: tuple[int, int]) -> dict[str, bytes]:
    index, seed = job
    return {"trial.json": json.dumps(worker.trial(index, seed)).encode()}


def run_eval(
    config: EvalConfig,
    extras: Sequence[ExtraTarget] = (),
    *,
    trials: int,
    seed: int,
    out: str | Path,
    backend: Backend | None = None,
    progress: bool = True,
) -> dict:
    """Run (or resume) ``trials`` seeded trials into ``out/trials``; returns the ``compensation.json``
    content over the finished trials (``failed``: trials that raised, by id).

    Every trial is one job of :mod:`sharedgrasp.jobs` (payload: its index and the run's seed; the
    scene and the library are built once per worker); a rerun with the same settings keeps the
    finished trials.
    """
    config.validate()
    if trials < 1:
        raise ConfigError(f"trials must be >= 1, got {trials}")
    names = _target_names(config, extras)  # bad objects fail here, before any worker starts
    if not names:
        raise ConfigError("no targets: enable the paper targets or name objects on the command line")
    jobs = [Job(f"trial_{i:04d}", (i, seed)) for i in range(trials)]
    design = {"seed": seed, "config": to_dict(config), "extras": [to_dict(e) for e in extras]}
    task = Task(_trial_job, setup=EvalWorker, setup_args=(config, tuple(extras)), teardown=EvalWorker.close)
    root = Path(out) / "trials"
    run = run_jobs(jobs, root, task, design=design, backend=backend or LocalBackend(), progress=progress,
                   desc="trials", unit="trial")  # fmt: skip
    results = [
        json.loads((root / job.id / "trial.json").read_text()) for job in jobs if (root / job.id).is_dir()
    ]
    if not results:
        raise SimulationError(f"every trial failed, e.g. {next(iter(run.failed.values()), '?')}")
    library = TemplateLibrary.load(config.library) if config.library else TemplateLibrary.default()
    records = {
        key: TargetRecord(name, name if name in library.names else None) for key, name in names.items()
    }
    for result in results:
        for key, record in records.items():
            record.add(result["targets"][key])
    return {
        "trials": len(results),
        "seed": seed,
        "failed": run.failed,
        "library": list(library.names),
        "targets": {key: record.summary() for key, record in records.items()},
        "confusion": confusion_matrix(records),
        "scene_time_ms_median": float(np.median([r["scene_time_ms"] for r in results])),
        "paper_medians": {
            k: {"axis_error_deg": a, "centroid_error_m": c} for k, (a, c) in PAPER_MEDIANS.items()
        },
    }


def confusion_matrix(records: dict) -> dict[str, dict[str, int]]:
    """Object name -> {template it was matched to, or "unmatched" -> count}, over every trial of
    every target showing that object (rows: the truth; columns: what identification said)."""
    matrix: dict[str, dict[str, int]] = {}
    for record in records.values():
        row = matrix.setdefault(record.object_name, {})
        for template in record.templates:
            column = template or "unmatched"
            row[column] = row.get(column, 0) + 1
    return {name: dict(sorted(row.items())) for name, row in sorted(matrix.items())}


def _target_names(config: EvalConfig, extras: Sequence[ExtraTarget]) -> dict[str, str]:
    """Target key -> object name, as :class:`EvalScene` names them (without building a scene)."""
    from sharedgrasp.sim.scene import load_scene_spec

    names = (
        {p.key: p.object_spec().name for p in load_scene_spec(config.scene).objects}
        if config.paper_targets
        else {}
    )
    for i, extra in enumerate(extras):
        name = _load_spec(extra.source)[0].name
        names[f"extra_{i + 1}_{name}"] = name
    return names


def yaw_symmetries_deg(
    template, steps: tuple[int, ...] = (2, 3, 4, 5, 6, 8, 12, 24)
) -> tuple[float, ...] | None:
    """The turns about the object's z axis [deg] that map ``template`` onto itself: every multiple
    of 360/n for each n in ``steps`` whose turned template lies within three quarters of a voxel of
    the template (90th percentile of the nearest-neighbour distances); None when the finest
    (n = 24) does too, i.e. a body of revolution at the template's resolution. Always has 0."""
    from scipy.spatial import cKDTree

    points = template.points_object
    tree = cKDTree(points)
    turns = {0.0}
    for n in steps:
        angle = 2.0 * np.pi / n
        c, s = np.cos(angle), np.sin(angle)
        turned = points @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]).T
        distance, _ = tree.query(turned)
        if np.percentile(distance, 90) <= 0.75 * template.voxel_size_m:
            if n == max(steps):
                return None
            turns.update(360.0 * k / n for k in range(n))
    return tuple(sorted(turns))


def orientation_error_deg(T_base_estimate: np.ndarray, T_base_true: np.ndarray, turns_deg) -> float:
    """Angle [deg] of the rotation from the true to the estimated orientation, the least over the
    object's symmetry turns about its z axis (``turns_deg``, from :func:`yaw_symmetries_deg`)."""
    best = math.inf
    for turn in np.radians(turns_deg):
        c, s = np.cos(turn), np.sin(turn)
        R_true = T_base_true[:3, :3] @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        R = T_base_estimate[:3, :3].T @ R_true
        best = min(best, math.degrees(math.acos(float(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)))))
    return best


def _measure_target(
    key: str, scene, objects, match_radius_m: float, expected_template: str | None, symmetries_deg: dict
) -> dict:
    """One trial's measurements of target ``key`` (NaN errors where nothing was matched)."""
    T_true = scene.object_pose(key)
    distances = [np.linalg.norm(o.cluster.centroid_base[:2] - T_true[:2, 3]) for o in objects]
    nan = float("nan")
    if not distances or min(distances) > match_radius_m:
        return {"identified": False, "template": None, "axis_error_deg": nan, "centroid_error_m": nan,
                "time_ms": nan}  # fmt: skip
    result = objects[int(np.argmin(distances))].result
    if expected_template is None:
        identified = not result.matched
    else:
        identified = result.template_name == expected_template
    m = {"identified": identified, "template": result.template_name, "time_ms": result.time_ms,
         "axis_error_deg": nan, "centroid_error_m": nan}  # fmt: skip
    if result.matched:
        T = result.T_base_object
        axis_true = scene.object_axis(key)
        m["axis_error_deg"] = float(np.degrees(np.arccos(np.clip(T[:3, 2] @ axis_true, -1.0, 1.0))))
        turns = symmetries_deg.get(result.template_name)
        if turns is not None and result.template_name == expected_template:
            m["orientation_error_deg"] = orientation_error_deg(T, scene.object_pose(key), turns)
        centroid_object = np.append(scene.objects[key].model.centroid_object, 1.0)
        m["centroid_error_m"] = float(np.linalg.norm((T @ centroid_object)[:3] - scene.object_centroid(key)))
    return m


def plot_box(summary: dict, path: Path) -> Path:
    """Fig. 4-style box plots (axis error, centroid error per target), written atomically."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = list(summary["targets"])
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6))
    for ax, metric, scale, label, paper_index in (
        (axes[0], "axis_error_deg", 1.0, "axis error [deg]", 0),
        (axes[1], "centroid_error_m", 1000.0, "centroid error [mm]", 1),
    ):
        data = [
            [v * scale for v in summary["targets"][k][metric] if np.isfinite(v)] or [np.nan] for k in keys
        ]
        ax.boxplot(data, showfliers=True)
        ax.set_xticks(range(1, len(keys) + 1), [k.replace("_", " ") for k in keys], rotation=15)
        ax.set_ylabel(label)
        for i, k in enumerate(keys):
            if k in PAPER_MEDIANS:
                ax.plot(
                    i + 1,
                    PAPER_MEDIANS[k][paper_index] * scale,
                    "r_",
                    markersize=18,
                    label="paper median" if i == 0 else None,
                )
        ax.grid(axis="y", alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    fig.suptitle(f"Point-cloud compensation against ground truth ({summary['trials']} trials)")
    fig.tight_layout()
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")
    fig.savefig(tmp, dpi=120)
    plt.close(fig)
    tmp.replace(path)
    return path


def with_library(config: EvalConfig, library: str | None) -> EvalConfig:
    return config if not library else dataclasses.replace(config, library=library)
