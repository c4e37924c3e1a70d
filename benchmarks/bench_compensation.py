"""Compensation time per object against the whole default library, with accuracy, side by side.

Run: ``python -m pytest benchmarks/bench_compensation.py --benchmark-only -s``

The clouds are the paper's three bottles in the multi scene, jittered (sigma 1 cm, random turn)
and captured by the simulated Xtion (Nguyen et al. 2012 noise), segmented once. Every entry
matches one object against every template of the shipped library and picks the best:

* ``ours``: coarse alignment from the axis (cap + body) and the C++ ICP kernel (Algorithm 1);
* ``open3d_fpfh_ransac_icp``: Open3D FPFH + RANSAC global registration + point-to-plane ICP per
  template, best by fitness (the obvious library pipeline; the paper used PCL's SAC-IA);
* ``small_gicp_plane_icp``: our coarse alignment, refined by small_gicp's point-to-plane ICP
  instead of the kernel (only when the ``small_gicp`` wheel is installed).

Each prints its accuracy over all objects (median axis error [deg], median centroid error [mm],
right template [%]); the issue's targets are <= 5 ms, <= 1 deg, <= 3 mm, >= 95 %.

``ours_mixed_scene`` matches the mixed scene's box, can and hexagonal block (the same jitter and
noise) against the same library: asymmetric templates go through the coarse yaw search; it also
prints the median and worst orientation error of the asymmetric objects, up to their symmetry
turns (target <= 5 deg, <= 10 ms per object).
"""

from __future__ import annotations

import itertools
import os
import time
from dataclasses import dataclass

import numpy as np
import pytest

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

N_SCENES = 8
ICP_DISTANCE_M = 0.005


@dataclass
class Case:
    points_base: np.ndarray
    plane_base: np.ndarray
    camera_base: np.ndarray
    name: str
    T_base_object: np.ndarray
    centroid_base: np.ndarray
    centroid_object: np.ndarray


@pytest.fixture(scope="module")
def cases() -> list[Case]:
    return _captured_cases("multi")


@pytest.fixture(scope="module")
def mixed_cases() -> list[Case]:
    from pathlib import Path

    return _captured_cases(str(Path(__file__).resolve().parents[1] / "assets" / "scenes" / "mixed.toml"))


def _captured_cases(scene: str) -> list[Case]:
    from sharedgrasp.experiments.compensate_eval import EvalConfig, EvalScene
    from sharedgrasp.experiments.template_builder import robot_joint_positions
    from sharedgrasp.perception.segmentation import RobotSelfFilter, Segmenter

    world = EvalScene(EvalConfig(scene=scene), (), seed=11)
    rng = np.random.default_rng(11)
    segmenter = Segmenter(self_filter=RobotSelfFilter())
    out = []
    try:
        for _ in range(N_SCENES):
            world.jitter(rng, 0.01)
            frame = world.capture.xtion.capture()
            seg = segmenter.segment(
                frame.points_base, frame.colors, joint_positions=robot_joint_positions(world.scene.robot)
            )
            for key, (_, name, _) in world.targets.items():
                T = world.scene.object_pose(key)
                d = [np.linalg.norm(c.centroid_base[:2] - T[:2, 3]) for c in seg.clusters]
                if d and min(d) < 0.05:
                    out.append(
                        Case(
                            seg.clusters[int(np.argmin(d))].points_base,
                            seg.plane_base,
                            frame.T_base_camera[:3, 3],
                            name,
                            T,
                            world.scene.object_centroid(key),
                            world.scene.objects[key].model.centroid_object,
                        )
                    )
    finally:
        world.close()
    return out


@pytest.fixture(scope="module")
def library():
    from sharedgrasp.perception.library import TemplateLibrary

    return TemplateLibrary.default()


def _report(
    label: str, cases: list[Case], outcomes: list[tuple[str | None, np.ndarray | None]], benchmark
) -> None:
    axis, centroid, right = [], [], []
    for case, (name, T) in zip(cases, outcomes, strict=True):
        right.append(name == case.name)
        if T is None:
            continue
        axis.append(np.degrees(np.arccos(np.clip(T[:3, 2] @ case.T_base_object[:3, 2], -1, 1))))
        centroid.append(np.linalg.norm((T @ np.append(case.centroid_object, 1))[:3] - case.centroid_base))
    info = {
        "objects": len(cases),
        "axis_error_deg_median": float(np.median(axis)) if axis else None,
        "centroid_error_mm_median": float(1000 * np.median(centroid)) if centroid else None,
        "right_template_percent": float(100 * np.mean(right)),
    }
    benchmark.extra_info.update(info)
    print(f"\n{label}: {info}")


def _cycle(cases):
    return itertools.cycle(range(len(cases)))


def _bench_matcher(benchmark, matcher, cases, rounds_per_case: int):
    """Time ``matcher`` over the cases in turn (wall, by the benchmark), then match each case once
    more for its result and its CPU time [ms]: on a shared machine the wall time also counts other
    processes' turns."""
    order = _cycle(cases)

    def run():
        c = cases[next(order)]
        return matcher.match(c.points_base, camera_position_base=c.camera_base, plane_base=c.plane_base)

    benchmark.pedantic(run, rounds=rounds_per_case * len(cases), warmup_rounds=3)
    results, cpu_ms = [], []
    for c in cases:
        t0 = time.process_time()
        results.append(
            matcher.match(c.points_base, camera_position_base=c.camera_base, plane_base=c.plane_base)
        )
        cpu_ms.append(1e3 * (time.process_time() - t0))
    return results, cpu_ms


def test_ours(benchmark, cases, library):
    from sharedgrasp.perception.matching import TemplateMatcher

    results, cpu_ms = _bench_matcher(benchmark, TemplateMatcher(library), cases, rounds_per_case=5)
    benchmark.extra_info["cpu_ms_median"] = float(np.median(cpu_ms))
    benchmark.extra_info["wall_ms_median_inside_match"] = float(np.median([r.time_ms for r in results]))
    _report("ours", cases, [(r.template_name, r.T_base_object) for r in results], benchmark)


def test_ours_mixed_scene(benchmark, mixed_cases, library):
    from sharedgrasp.experiments.compensate_eval import orientation_error_deg, yaw_symmetries_deg
    from sharedgrasp.perception.matching import TemplateMatcher

    results, cpu_ms = _bench_matcher(benchmark, TemplateMatcher(library), mixed_cases, rounds_per_case=3)
    per_object: dict[str, list[float]] = {}
    for c, ms in zip(mixed_cases, cpu_ms, strict=True):
        per_object.setdefault(c.name, []).append(ms)
    benchmark.extra_info["cpu_ms_median_per_object"] = {k: float(np.median(v)) for k, v in per_object.items()}
    turns = {t.name: yaw_symmetries_deg(t) for t in library if not t.symmetric}
    orientation = [
        orientation_error_deg(r.T_base_object, c.T_base_object, turns[c.name])
        for c, r in zip(mixed_cases, results, strict=True)
        if r.template_name == c.name and turns.get(c.name) is not None
    ]
    if orientation:
        benchmark.extra_info["orientation_error_deg_median"] = float(np.median(orientation))
        benchmark.extra_info["orientation_error_deg_max"] = float(np.max(orientation))
    _report(
        "ours, mixed scene", mixed_cases, [(r.template_name, r.T_base_object) for r in results], benchmark
    )


def _o3d_cloud(points, voxel, normals_radius):
    import open3d as o3d

    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points)).voxel_down_sample(voxel)
    cloud.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=normals_radius, max_nn=30))
    return cloud


def test_open3d_fpfh_ransac_icp(benchmark, cases, library):
    import open3d as o3d

    reg = o3d.pipelines.registration
    voxel = 0.005

    def features(cloud):
        return reg.compute_fpfh_feature(
            cloud, o3d.geometry.KDTreeSearchParamHybrid(radius=5 * voxel, max_nn=100)
        )

    templates = []
    for t in library:
        cloud = _o3d_cloud(t.points_object, voxel, 2 * voxel)
        templates.append((t.name, cloud, features(cloud)))
    o3d.utility.random.seed(0)

    def match(c: Case):
        scan = _o3d_cloud(c.points_base, voxel, 2 * voxel)
        scan_f = features(scan)
        best = (None, None, -1.0)
        for name, cloud, f in templates:
            coarse = reg.registration_ransac_based_on_feature_matching(
                scan, cloud, scan_f, f, True, 1.5 * voxel,
                reg.TransformationEstimationPointToPoint(False), 3,
                [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9), reg.CorrespondenceCheckerBasedOnDistance(1.5 * voxel)],
                reg.RANSACConvergenceCriteria(100000, 0.999),
            )  # fmt: skip
            fine = reg.registration_icp(
                scan, cloud, ICP_DISTANCE_M, coarse.transformation, reg.TransformationEstimationPointToPlane(),
                reg.ICPConvergenceCriteria(max_iteration=30),
            )  # fmt: skip
            if fine.fitness > best[2]:
                best = (name, np.linalg.inv(np.asarray(fine.transformation)), fine.fitness)
        return best[:2]

    order = _cycle(cases)
    benchmark.pedantic(lambda: match(cases[next(order)]), rounds=len(cases), warmup_rounds=1)
    _report("open3d FPFH + RANSAC + ICP", cases, [match(c) for c in cases], benchmark)


def test_small_gicp_plane_icp(benchmark, cases, library):
    small_gicp = pytest.importorskip("small_gicp")
    from sharedgrasp.perception.axis import estimate_axis
    from sharedgrasp.perception.matching import (
        MatchingConfig,
        TemplateMatcher,
        coarse_symmetric,
        support_gap_m,
    )

    cfg = MatchingConfig()
    downsample = TemplateMatcher(library)._downsample
    targets = []
    for t in library:
        cloud = small_gicp.PointCloud(t.points_object)
        tree = small_gicp.KdTree(cloud)
        small_gicp.estimate_normals(cloud, tree)
        targets.append((t, cloud, tree))

    def match(c: Case):
        scan = downsample(c.points_base)
        try:
            axis = estimate_axis(scan, cfg.axis, direction_base=c.plane_base[:3])
        except Exception:
            axis = None
        source = small_gicp.PointCloud(scan)
        best = (None, None, -1.0)
        for t, cloud, tree in targets:
            T0 = np.linalg.inv(coarse_symmetric(t, scan, axis, c.camera_base))
            result = small_gicp.align(
                cloud, source, tree, T0, registration_type="PLANE_ICP",
                max_correspondence_distance=0.01, max_iterations=20,
            )  # fmt: skip
            T = np.linalg.inv(result.T_target_source)
            score = (
                result.num_inliers
                / len(scan)
                * np.exp(-0.5 * (support_gap_m(T, c.plane_base) / cfg.support_sigma_m) ** 2)
            )
            if score > best[2]:
                best = (t.name, T, score)
        return best[:2]

    order = _cycle(cases)
    benchmark.pedantic(lambda: match(cases[next(order)]), rounds=5 * len(cases), warmup_rounds=3)
    _report("small_gicp point-to-plane ICP", cases, [match(c) for c in cases], benchmark)
