"""Template library builder: capture each catalogue object in the simulator, as the paper does.

The paper builds its templates with the same depth camera that later sees the scene (section
III.A: "the depth camera (ASUS, Xtion) is used to create the template library"). Here each
catalogue object stands alone on the table of the experiment scene, the head's simulated Xtion
captures it, the cloud is segmented (:mod:`~sharedgrasp.perception.segmentation`), its axis found
from the cap (:mod:`~sharedgrasp.perception.axis`) and the template built by rotating the capture
about that axis by 90/180/270 degrees and voxel filtering the merge (C++ kernel). The library
format itself is pure perception (:mod:`~sharedgrasp.perception.library`).
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal

import numpy as np

from sharedgrasp.errors import ConfigError, PerceptionError
from sharedgrasp.perception.axis import AxisConfig, estimate_axis
from sharedgrasp.perception.library import Template, TemplateLibrary, template_from_capture
from sharedgrasp.perception.segmentation import Cluster, RobotSelfFilter, SegmentationConfig, Segmenter

log = logging.getLogger(__name__)

# PrimeSense structured-light sensors (Kinect v1, Xtion) return depth from about 0.5 m
# (Khoshelham & Oude Elberink, Sensors 12(2), 2012: "range of 0.5 m to 5.0 m"); the data
# sheet's 0.8 m is the specified accuracy range. From the head, the caps of the paper's bottles
# are 0.70-0.80 m away, so the 0.8 m cut would remove exactly the cap the axis is found from.
XTION_MIN_RANGE_M = 0.5

Renderer = Literal["auto", "egl", "tiny"]
# The catalogue's bottle meshes are pybullet vertex arrays, which the EGL plugin cannot draw;
# the tiny (software) renderer draws them.
DEFAULT_RENDERER: Renderer = "tiny"


@dataclass(frozen=True)
class TemplateBuildConfig:
    """How templates are captured.

    ``scene`` gives the table, the head's fixed angle and the arm's rest posture (its objects are
    removed); each object is captured alone at ``position_m`` (x, y) [m] with yaw ``yaw_rad``.
    """

    scene: str = "multi"
    position_m: tuple[float, float] = (0.74, -0.07)
    yaw_rad: float = 0.0
    voxel_size_m: float = 0.004
    xtion_min_range_m: float = XTION_MIN_RANGE_M
    renderer: Renderer = DEFAULT_RENDERER
    segmentation: SegmentationConfig = field(default_factory=SegmentationConfig)
    axis: AxisConfig = field(default_factory=AxisConfig)

    def validate(self) -> None:
        if not 0.0005 <= self.voxel_size_m <= 0.02:
            raise ConfigError(f"voxel_size_m must be in [0.0005, 0.02] m, got {self.voxel_size_m}")
        self.segmentation.validate()
        self.axis.validate()


def robot_joint_positions(robot) -> dict[str, float]:
    """The robot's measured joint positions (joint name -> rad or m), as its encoders report them."""
    return robot.joint_positions()


def nearest_cluster(
    clusters: Sequence[Cluster], xy_base: np.ndarray, max_distance_m: float = 0.06
) -> Cluster:
    """The cluster whose centroid is nearest ``xy_base`` (x, y) [m] in the horizontal plane."""
    if not clusters:
        raise PerceptionError("segmentation found no object on the table")
    distances = [float(np.linalg.norm(c.centroid_base[:2] - xy_base)) for c in clusters]
    best = int(np.argmin(distances))
    if distances[best] > max_distance_m:
        raise PerceptionError(
            f"no cluster within {max_distance_m} m of {tuple(np.round(xy_base, 3))}; nearest is {distances[best]:.3f} m away"
        )
    return clusters[best]


class SimCapture:
    """A simulated scene (table, robot, head Xtion) with no objects, for one object at a time."""

    def __init__(
        self,
        scene_name: str,
        *,
        seed: int,
        xtion_min_range_m: float = XTION_MIN_RANGE_M,
        renderer: Renderer = DEFAULT_RENDERER,
    ):
        from sharedgrasp.sim.scene import Scene, load_scene_spec
        from sharedgrasp.sim.world import World
        from sharedgrasp.sim.xtion import Xtion, XtionConfig

        self.world = World()
        spec = dataclasses.replace(load_scene_spec(scene_name), objects=())
        self.scene = Scene.build(self.world, spec)
        self.xtion = Xtion.on_robot(
            self.scene.robot, XtionConfig(min_range_m=xtion_min_range_m), seed=seed, renderer=renderer
        )

    def close(self) -> None:
        self.world.close()

    def __enter__(self) -> SimCapture:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# A mesh file given to build-templates has no mass or friction of its own; a static capture does
# not depend on either.
CAPTURE_MASS_KG = 0.3
CAPTURE_FRICTION = 0.5
ALL_ROUND_YAWS_DEG = (0.0, 90.0, 180.0, 270.0)  # captures merged into an asymmetric object's model


def object_source_spec(source):
    """The ObjectSpec of a catalogue name, an object TOML path or a mesh file (for a capture)."""
    from sharedgrasp.sim.objects import ObjectSpec, resolve_object_spec

    if isinstance(source, ObjectSpec):
        return source
    return resolve_object_spec(source, mass_kg=CAPTURE_MASS_KG, lateral_friction=CAPTURE_FRICTION)


def is_symmetric(spec) -> bool:
    """A bottle profile or a mesh marked ``symmetric`` is a body of revolution."""
    return spec.profile is not None or bool(spec.mesh.symmetric)


def capture_segmenter(config: TemplateBuildConfig) -> Segmenter:
    """The segmenter of the builder's captures: the config's segmentation with the robot's
    self-filter at its padding."""
    return Segmenter(
        config.segmentation, RobotSelfFilter(padding_m=config.segmentation.self_filter_padding_m)
    )


def capture_template(
    capture: SimCapture,
    name,
    config: TemplateBuildConfig,
    segmenter: Segmenter,
    *,
    template_name: str | None = None,
) -> Template:
    """Place object ``name`` (catalogue name, object file, mesh file or ObjectSpec) alone on the
    table, capture it and build its template: one capture rotated about the axis for a body of
    revolution (the paper's), captures at :data:`ALL_ROUND_YAWS_DEG` merged for any other."""
    spec = object_source_spec(name)
    if not is_symmetric(spec):
        return capture_all_round(capture, spec, config, segmenter, template_name=template_name)
    frame, result, cluster, T_true = capture_alone(
        capture, spec, config.position_m, config.yaw_rad, segmenter
    )
    # The builder stands the object upright on the table: its axis is the table's normal.
    axis = estimate_axis(cluster.points_base, config.axis, direction_base=result.plane_base[:3])
    return template_from_capture(
        template_name or spec.name,
        cluster.points_base,
        axis_point_base=axis.point_base,
        axis_direction_base=axis.direction_base,
        plane_base=result.plane_base,
        T_base_camera=frame.T_base_camera,
        voxel_size_m=config.voxel_size_m,
        T_base_object_true=T_true,
    )


def capture_alone(capture: SimCapture, spec, position_m, yaw_rad: float, segmenter):
    """The object (a spec or a catalogue name) alone on the table at ``position_m`` (x, y) and
    ``yaw_rad``, one Xtion frame: (frame, segmentation, the object's cluster, its true pose); the
    object is removed again."""
    scene = capture.scene
    scene.add_object(spec, scene.table_pose(position_m, yaw_rad), "template_object")
    try:
        frame = capture.xtion.capture()
        result = segmenter.segment(
            frame.points_base, frame.colors, joint_positions=robot_joint_positions(scene.robot)
        )
        cluster = nearest_cluster(result.clusters, np.asarray(position_m))
        return frame, result, cluster, scene.object_pose("template_object")
    finally:
        scene.remove_object("template_object")


def capture_all_round(
    capture: SimCapture, spec, config: TemplateBuildConfig, segmenter: Segmenter, *, template_name=None
) -> Template:
    """A full 3-D model of an object of any shape: the object is captured at each yaw of
    :data:`ALL_ROUND_YAWS_DEG`, each segmented cloud taken into the object frame by the pose the
    builder placed it at, and the union voxel filtered (C++ kernel, no rotated copies). Normals are
    fitted per capture and turned towards that capture's camera."""
    import open3d as o3d

    from sharedgrasp.perception import kernels
    from sharedgrasp.perception.library import CapturePose

    points, normals, poses = [], [], []
    for yaw_deg in ALL_ROUND_YAWS_DEG:
        yaw_rad = config.yaw_rad + np.radians(yaw_deg)
        frame, _, cluster, T_true = capture_alone(capture, spec, config.position_m, yaw_rad, segmenter)
        cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(cluster.points_base))
        cloud.estimate_normals(
            o3d.geometry.KDTreeSearchParamHybrid(radius=3 * config.voxel_size_m, max_nn=30)
        )
        cloud.orient_normals_towards_camera_location(frame.T_base_camera[:3, 3])
        T_object_base = np.linalg.inv(T_true)
        points.append(cluster.points_base @ T_object_base[:3, :3].T + T_object_base[:3, 3])
        normals.append(np.asarray(cloud.normals) @ T_object_base[:3, :3].T)
        poses.append(CapturePose(T_true, frame.T_base_camera))
    merged, merged_normals, _ = kernels.voxel_merge_rotations_with_normals(
        np.vstack(points),
        np.vstack(normals),
        np.zeros(3),
        np.array([0.0, 0.0, 1.0]),
        angles_deg=(),
        voxel_size_m=config.voxel_size_m,
    )
    norm = np.linalg.norm(merged_normals, axis=1)
    keep = (merged[:, 2] >= -config.voxel_size_m) & (norm > 1e-6)
    merged, merged_normals = merged[keep], merged_normals[keep] / norm[keep, None]
    height_m = float(np.percentile(merged[:, 2], 99.5))
    extent = np.ptp(merged[:, :2], axis=0)
    return Template(
        name=template_name or spec.name,
        points_object=merged,
        normals_object=merged_normals,
        voxel_size_m=float(config.voxel_size_m),
        diameter_m=float(extent.max()),  # the footprint's larger side for a non-round object
        height_m=height_m,
        symmetric=False,
        capture_poses=tuple(poses),
    )


def build_library(
    names: Sequence[str],
    config: TemplateBuildConfig | None = None,
    *,
    seed: int = 0,
    progress: Callable[[str], None] | None = None,
) -> TemplateLibrary:
    """Capture every object in ``names`` (catalogue names, object TOML files or mesh files) and
    return the library.

    ``progress`` is called with each object's name once its template is built.
    """
    from sharedgrasp.sim.objects import catalogue_names

    config = config or TemplateBuildConfig()
    config.validate()
    known = catalogue_names()
    bare = [n for n in names if isinstance(n, str) and "/" not in n and "." not in n]
    unknown = [n for n in bare if n not in known]
    if unknown:
        raise ConfigError(
            f"unknown objects {unknown}; the catalogue has {known} (or give an object or mesh file)"
        )
    specs = [object_source_spec(n) for n in names]  # errors name the file and the field
    if not names:
        raise ConfigError(f"no objects to build; the catalogue has {known}")
    segmenter = capture_segmenter(config)
    templates = []
    with SimCapture(
        config.scene, seed=seed, xtion_min_range_m=config.xtion_min_range_m, renderer=config.renderer
    ) as capture:
        for spec in specs:
            name = spec.name
            template = capture_template(capture, spec, config, segmenter)
            log.info(
                "template %s: %d points, %.1f x %.1f cm",
                name,
                template.point_count,
                100 * template.diameter_m,
                100 * template.height_m,
            )
            templates.append(template)
            if progress is not None:
                progress(name)
    return TemplateLibrary(templates)


def build_and_write(
    out_dir: str | Path,
    names: Sequence[str] | None = None,
    *,
    seed: int = 0,
    config: TemplateBuildConfig | None = None,
) -> Path:
    """Build the library of ``names`` (default: the whole catalogue) with a progress bar and write it."""
    from tqdm import tqdm

    from sharedgrasp import __version__
    from sharedgrasp.config import to_dict
    from sharedgrasp.sim.objects import catalogue_names

    config = config or TemplateBuildConfig()
    names = list(names) if names else catalogue_names()
    with tqdm(total=len(names), desc="templates", unit="object") as bar:
        library = build_library(names, config, seed=seed, progress=lambda _name: bar.update(1))
    provenance = {
        "tool": "python -m sharedgrasp build-templates",
        "version": __version__,
        "seed": seed,
        "config": to_dict(config),
    }
    return library.write(out_dir, provenance=provenance)
