"""Template matching (the MATCH step of Algorithm 1, paper Fig. 2d).

For one object's partial cloud and every template of the library: a coarse alignment, an ICP
refinement with the C++ kernel (scan = source, template = target, damped point-to-plane, all six
degrees of freedom; coarse-to-fine when the start is not the cap's axis), and a score. The
best-scoring template is moved into place.

Coarse alignment (``method="symmetric"``, upright bodies of revolution; DESIGN.md, "Matching
symmetric objects"): the rotation about the axis is unobservable and gravity is known, so the
template's axis is put on the axis detected from the cap (:mod:`~sharedgrasp.perception.axis`;
its direction is the support plane's normal when the plane is known) with its top at the detected
top. When no axis can be found, the axis is placed behind the scan
centroid along the horizontal view ray by the half-shell bias 2r/pi (the centroid of a half
cylinder shell of radius r lies 2r/pi in front of the axis). ``method="feature"`` is the
alternative for objects that are not symmetric: FPFH features (Rusu et al., ICRA 2009) with
RANSAC global registration (Open3D), as the paper's SAC-IA (Rusu et al. 2009).

Score: the fraction of scan points with a template point within ``max_correspondence_m``
(scan-side fitness; the template-side one is capped near 0.5, half the template is unseen),
times, when the support plane is known, a Gaussian term on the gap between the template's base
and the table, which tells apart templates that differ only in height. A fit below the thresholds
is "unmatched".
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from sharedgrasp.errors import ConfigError, InputError, PerceptionError
from sharedgrasp.perception.axis import AxisConfig, AxisEstimate, estimate_axis
from sharedgrasp.perception.library import Template, TemplateLibrary

log = logging.getLogger(__name__)

MatchMethod = Literal["symmetric", "feature"]


@dataclass(frozen=True)
class MatchingConfig:
    """Parameters of :class:`TemplateMatcher` (lengths [m])."""

    method: MatchMethod = "symmetric"
    # The scan is voxel filtered before registration (the template is stored at its own voxel size).
    scan_voxel_m: float = 0.005
    # ICP: coarse stages at these max-correspondence distances (when the start is not the cap's
    # axis, which is within a few millimetres), then the final one, which also scores the fit. 5 mm is about three times the Xtion's axial noise at 0.8 m (Nguyen et al. 2012).
    icp_schedule_m: tuple[float, ...] = (0.01,)
    max_correspondence_m: float = 0.005
    max_iterations: int = 8
    icp_method: Literal["point_to_plane", "point_to_point"] = "point_to_plane"
    min_points: int = 60
    # Occupied scan voxels below which an object is too small to register (a few cm^2 of surface).
    min_scan_voxels: int = 30
    min_fitness: float = 0.70
    min_score: float = 0.50
    max_inlier_rmse_m: float = 0.004
    # Gap between the template's base and the support plane: the scale of the score's Gaussian
    # term [m]; a few times the cap-height uncertainty.
    support_sigma_m: float = 0.005
    # With a support plane, the coarse axis is along its normal (gravity is known; the object
    # stands on the table); ICP then refines all six degrees of freedom.
    upright: bool = True
    # The completed cloud includes the observed points as well as the moved template.
    merge_observed: bool = True
    # Feature-based alternative.
    feature_voxel_m: float = 0.005
    feature_radius_m: float = 0.025
    ransac_max_iterations: int = 20000
    ransac_confidence: float = 0.999
    seed: int = 0
    axis: AxisConfig = field(default_factory=AxisConfig)
    # Identification by size: a symmetric template whose diameter differs from the scan's (twice
    # the widest body radius of the axis fit) by more than ``size_tolerance_m`` has its score
    # multiplied by a Gaussian of the excess (scale ``size_sigma_m``). Within the tolerance the
    # score is the fit's alone, so similar templates are told apart by size only when they differ
    # beyond what the radius estimate resolves (about 1.5 mm at 0.8 m).
    size_tolerance_m: float = 0.003
    size_sigma_m: float = 0.001
    ambiguity_margin: float = 0.002
    # Templates too short for the scan are not registered at all: with a support plane, a scan
    # whose top (the 99th percentile of its points' heights above the plane) stands more than
    # ``height_margin_m`` above a template's height cannot be that object standing on the plane
    # (the margin: a few times the Xtion's axial noise at 1 m, plus the scan voxel). A bottle's
    # scan then skips the mug, bowl, box, can, block and tool and their yaw searches.
    height_margin_m: float = 0.02

    def validate(self) -> None:
        for name in (
            "scan_voxel_m",
            "max_correspondence_m",
            "support_sigma_m",
            "feature_voxel_m",
            "feature_radius_m",
            "height_margin_m",
        ):
            if getattr(self, name) <= 0:
                raise ConfigError(f"{name} must be > 0, got {getattr(self, name)}")
        if any(d <= self.max_correspondence_m for d in self.icp_schedule_m):
            raise ConfigError(
                f"icp_schedule_m {self.icp_schedule_m} must be coarser than max_correspondence_m"
            )
        if self.max_iterations < 1 or self.min_points < 10 or self.min_scan_voxels < 3:
            raise ConfigError("max_iterations must be >= 1, min_points >= 10 and min_scan_voxels >= 3")
        for name in ("min_fitness", "min_score"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ConfigError(f"{name} must be in [0, 1], got {getattr(self, name)}")
        self.axis.validate()


@dataclass(frozen=True)
class MatchCandidate:
    """One template registered to one scan.

    ``T_base_object`` (4x4) places the template; ``fitness`` is the scan-side fitness,
    ``inlier_rmse_m`` [m]; ``support_gap_m`` the height of the template's base above the support
    plane [m] (None without a plane); ``score`` in [0, 1].
    """

    template_name: str
    T_base_object: np.ndarray
    fitness: float
    inlier_rmse_m: float
    support_gap_m: float | None
    score: float
    iterations: int
    converged: bool


@dataclass(frozen=True)
class CompensationResult:
    """The completed cloud of one object (an element of the output set O of Algorithm 1).

    ``matched`` False means no template fitted: ``completed_points_base`` is then the raw cloud
    and ``reason`` says why. ``T_base_object`` (4x4) is the matched template's pose (object frame:
    origin at the base centre, z along the axis; the rotation about the axis is arbitrary for a
    symmetric object). ``time_ms`` is the matching time of this object [ms].
    """

    matched: bool
    template_name: str | None
    score: float
    T_base_object: np.ndarray | None
    completed_points_base: np.ndarray
    observed_points_base: np.ndarray
    axis: AxisEstimate | None
    candidates: tuple[MatchCandidate, ...]
    time_ms: float
    reason: str = ""
    # Score of the best template minus that of the next best (inf with one template); below
    # MatchingConfig.ambiguity_margin the identification is ``ambiguous`` (the pose still stands).
    margin: float = math.inf
    ambiguous: bool = False

    @property
    def centroid_base(self) -> np.ndarray:
        """Centroid of the completed cloud, shape (3,) [m]."""
        return self.completed_points_base.mean(axis=0)

    @property
    def axis_base(self) -> np.ndarray | None:
        """The matched object's axis (z of ``T_base_object``), shape (3,), or None."""
        return None if self.T_base_object is None else self.T_base_object[:3, 2].copy()


@dataclass
class _PreparedTemplate:
    template: Template
    features: object | None = None  # open3d FPFH features (feature method only)
    feature_cloud: object | None = None
    _target: object | None = None

    @property
    def target(self):
        """The template's ICP target (normals and neighbour grid, ``kernels.IcpTarget``), built
        the first time the template is registered: a scan skips the templates shorter than it,
        so most sessions never build most of them (about 23 ms each)."""
        if self._target is None:
            from sharedgrasp.perception import kernels

            self._target = kernels.IcpTarget(self.template.points_object, self.template.normals_object)
        return self._target


class TemplateMatcher:
    """Matches object clouds against a :class:`TemplateLibrary` (the inner loop of Algorithm 1).

    Everything on the template side (normals, neighbour grid, features) is built once: the
    features here, each template's ICP target when it is first registered.
    """

    def __init__(self, library: TemplateLibrary, config: MatchingConfig | None = None):
        from sharedgrasp.perception import kernels

        if len(library) == 0:
            raise PerceptionError("the template library is empty")
        self.config = config or MatchingConfig()
        self.config.validate()
        self.library = library
        self._prepared = []
        for template in library:
            prepared = _PreparedTemplate(template)
            if self.config.method == "feature":
                prepared.feature_cloud, prepared.features = self._fpfh(
                    template.points_object, template.normals_object
                )
            self._prepared.append(prepared)
        # ICP options built once: with the coarse stages (a start not on the cap's axis) and without.
        cfg = self.config
        self._icp = {
            coarse: kernels.icp_options(
                method=cfg.icp_method, max_correspondence_m=cfg.max_correspondence_m,
                max_iterations=cfg.max_iterations, schedule=cfg.icp_schedule_m if coarse else (),
            )
            for coarse in (True, False)
        }  # fmt: skip

    # ---- public --------------------------------------------------------------------------
    def match(
        self,
        points_base: np.ndarray,
        *,
        camera_position_base: np.ndarray,
        plane_base: np.ndarray | None = None,
    ) -> CompensationResult:
        """Match one object's cloud, ``points_base`` shape (N, 3) [m] in the base frame.

        ``camera_position_base`` shape (3,) [m] orients the coarse alignment; ``plane_base``
        (a, b, c, d) is the support plane from segmentation (None if unknown). Never raises for
        bad clouds: too few points, non-finite points, or a shape no template fits give an
        unmatched result with the reason.
        """
        t0 = time.perf_counter()
        camera = np.asarray(camera_position_base, dtype=float)
        if camera.shape != (3,) or not np.all(np.isfinite(camera)):
            raise InputError(
                f"camera_position_base must be a finite (3,) position, got {camera_position_base!r}"
            )
        raw = np.asarray(points_base, dtype=float)
        if raw.size == 0:
            raw = raw.reshape(0, 3)
        if raw.ndim != 2 or raw.shape[1] != 3:
            raise InputError(f"points_base must be (N, 3), got {raw.shape}")
        observed = raw[np.all(np.isfinite(raw), axis=1)]
        if len(observed) < self.config.min_points:
            return self._unmatched(
                observed, None, (), t0, f"{len(observed)} finite points, fewer than {self.config.min_points}"
            )
        scan = self._downsample(observed)
        if len(scan) < self.config.min_scan_voxels:
            size_mm = 1000 * float(np.ptp(observed, axis=0).max())
            return self._unmatched(
                observed, None, (), t0, f"a tiny object ({size_mm:.0f} mm, {len(scan)} occupied voxels)"
            )
        upright = (
            None if plane_base is None or not self.config.upright else np.asarray(plane_base[:3], dtype=float)
        )
        try:
            axis = estimate_axis(scan, self.config.axis, direction_base=upright)
        except PerceptionError as exc:
            log.debug("no axis from the cap (%s); coarse alignment from the centroid", exc)
            axis = None
        tried, top_m = self._tall_enough(scan, plane_base)
        if not tried:
            tallest = max(p.template.height_m for p in self._prepared)
            return self._unmatched(
                observed, axis, (), t0,
                f"the object stands {100 * top_m:.1f} cm above the table, taller than every template "
                f"(the tallest: {100 * tallest:.1f} cm)",
            )  # fmt: skip
        candidates = []
        for prepared in tried:
            T_init = self._coarse(prepared, scan, axis, camera)
            # The coarse ICP stages are needed only when the start is not the cap's axis.
            coarse_stages = axis is None or self.config.method == "feature"
            if prepared.template.symmetric or self.config.method == "feature":
                candidates.append(self._refine(prepared, scan, T_init, plane_base, coarse_stages))
            else:  # any other shape: a coarse search over the yaw about the vertical, each refined
                tries = [
                    self._refine(prepared, scan, T_init @ _yaw(2 * np.pi * k / YAW_STEPS), plane_base, True)
                    for k in range(YAW_STEPS)
                ]
                candidates.append(max(tries, key=lambda c: (c.score, -c.inlier_rmse_m)))
        if axis is not None:
            candidates = [self._size_scored(c, axis) for c in candidates]
        ranked = sorted(candidates, key=lambda c: (c.score, -c.inlier_rmse_m), reverse=True)
        best = ranked[0]
        margin = best.score - ranked[1].score if len(ranked) > 1 else math.inf
        reason = self._rejection(best)
        if reason:
            return self._unmatched(observed, axis, tuple(candidates), t0, reason)
        template = next(p.template for p in self._prepared if p.template.name == best.template_name)
        completed, _ = template.transformed(best.T_base_object)
        if self.config.merge_observed:
            completed = np.vstack([completed, observed])
        return CompensationResult(
            matched=True,
            template_name=best.template_name,
            score=best.score,
            T_base_object=best.T_base_object,
            completed_points_base=completed,
            observed_points_base=observed,
            axis=axis,
            candidates=tuple(candidates),
            time_ms=1e3 * (time.perf_counter() - t0),
            margin=margin,
            ambiguous=margin < self.config.ambiguity_margin,
        )

    def _tall_enough(self, scan: np.ndarray, plane_base: np.ndarray | None):
        """The templates the scan may be (see ``MatchingConfig.height_margin_m``) and the scan's
        top above the plane [m] (nan without a plane: every template is tried)."""
        if plane_base is None:
            return list(self._prepared), math.nan
        plane = np.asarray(plane_base, dtype=float)
        top_m = float(np.percentile(scan @ plane[:3] + plane[3], 99))
        limit = top_m - self.config.height_margin_m
        return [p for p in self._prepared if p.template.height_m >= limit], top_m

    def _size_scored(self, candidate: MatchCandidate, axis: AxisEstimate) -> MatchCandidate:
        """The candidate with the size term of :class:`MatchingConfig` applied (symmetric templates)."""
        template = next(p.template for p in self._prepared if p.template.name == candidate.template_name)
        if not template.symmetric:
            return candidate
        excess = abs(2.0 * axis.radius_m - template.diameter_m) - self.config.size_tolerance_m
        if excess <= 0.0:
            return candidate
        factor = math.exp(-0.5 * (excess / self.config.size_sigma_m) ** 2)
        return dataclasses.replace(candidate, score=candidate.score * factor)

    # ---- steps ---------------------------------------------------------------------------
    def _downsample(self, points: np.ndarray) -> np.ndarray:
        """Voxel filter (centroid per voxel) of the scan, shape (M, 3): the C++ kernel with no rotated copies."""
        from sharedgrasp.perception import kernels

        filtered, _ = kernels.voxel_merge_rotations(
            points,
            np.zeros(3),
            np.array([0.0, 0.0, 1.0]),
            angles_deg=(),
            voxel_size_m=self.config.scan_voxel_m,
        )
        return filtered

    def _coarse(
        self, prepared: _PreparedTemplate, scan: np.ndarray, axis: AxisEstimate | None, camera: np.ndarray
    ) -> np.ndarray:
        if self.config.method == "feature":
            return self._global_registration(prepared, scan)
        return coarse_symmetric(prepared.template, scan, axis, camera)

    def _refine(
        self,
        prepared: _PreparedTemplate,
        scan: np.ndarray,
        T_base_object_init: np.ndarray,
        plane: np.ndarray | None,
        coarse_stages: bool = True,
    ) -> MatchCandidate:
        cfg = self.config
        T_object_base_init = np.linalg.inv(T_base_object_init)
        result = prepared.target.register(scan, T_object_base_init, self._icp[coarse_stages])
        T_base_object = np.linalg.inv(result.T_target_source)
        gap = None
        score = float(result.fitness)
        if plane is not None:
            gap = support_gap_m(T_base_object, np.asarray(plane, dtype=float))
            score *= float(np.exp(-0.5 * (gap / cfg.support_sigma_m) ** 2))
        return MatchCandidate(
            template_name=prepared.template.name,
            T_base_object=T_base_object,
            fitness=float(result.fitness),
            inlier_rmse_m=float(result.inlier_rmse_m),
            support_gap_m=gap,
            score=score,
            iterations=int(result.iterations),
            converged=bool(result.converged),
        )

    def _rejection(self, best: MatchCandidate) -> str:
        cfg = self.config
        if best.fitness < cfg.min_fitness:
            return f"best template {best.template_name} fits {best.fitness:.2f} of the scan (< {cfg.min_fitness})"
        if best.score < cfg.min_score:
            gap = (
                ""
                if best.support_gap_m is None
                else f", base {best.support_gap_m * 1000:+.0f} mm off the table"
            )
            return f"best template {best.template_name} scores {best.score:.2f} (< {cfg.min_score}{gap})"
        if best.inlier_rmse_m > cfg.max_inlier_rmse_m:
            return f"best template {best.template_name} RMSE {best.inlier_rmse_m * 1000:.1f} mm (> {cfg.max_inlier_rmse_m * 1000:.1f})"
        return ""

    def _unmatched(self, observed, axis, candidates, t0, reason: str) -> CompensationResult:
        log.info("object of %d points unmatched: %s", len(observed), reason)
        return CompensationResult(
            matched=False,
            template_name=None,
            score=max((c.score for c in candidates), default=0.0),
            T_base_object=None,
            completed_points_base=observed,
            observed_points_base=observed,
            axis=axis,
            candidates=candidates,
            time_ms=1e3 * (time.perf_counter() - t0),
            reason=reason,
        )

    # ---- feature-based alternative ---------------------------------------------------------
    def _fpfh(self, points: np.ndarray, normals: np.ndarray | None = None):
        import open3d as o3d

        cfg = self.config
        cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
        cloud = cloud.voxel_down_sample(cfg.feature_voxel_m)
        cloud.estimate_normals(
            o3d.geometry.KDTreeSearchParamHybrid(radius=2 * cfg.feature_voxel_m, max_nn=30)
        )
        features = o3d.pipelines.registration.compute_fpfh_feature(
            cloud, o3d.geometry.KDTreeSearchParamHybrid(radius=cfg.feature_radius_m, max_nn=100)
        )
        return cloud, features

    def _global_registration(self, prepared: _PreparedTemplate, scan: np.ndarray) -> np.ndarray:
        """``T_base_object`` from FPFH + RANSAC (scan -> template), Open3D."""
        import open3d as o3d

        cfg = self.config
        reg = o3d.pipelines.registration
        o3d.utility.random.seed(cfg.seed)
        scan_cloud, scan_features = self._fpfh(scan)
        distance = 1.5 * cfg.feature_voxel_m
        result = reg.registration_ransac_based_on_feature_matching(
            scan_cloud,
            prepared.feature_cloud,
            scan_features,
            prepared.features,
            True,
            distance,
            reg.TransformationEstimationPointToPoint(False),
            3,
            [
                reg.CorrespondenceCheckerBasedOnEdgeLength(0.9),
                reg.CorrespondenceCheckerBasedOnDistance(distance),
            ],
            reg.RANSACConvergenceCriteria(cfg.ransac_max_iterations, cfg.ransac_confidence),
        )
        return np.linalg.inv(np.asarray(result.transformation))


YAW_STEPS = 12  # coarse yaw search of an asymmetric template: every 30 degrees


def _yaw(angle_rad: float) -> np.ndarray:
    """A rotation about the object's z axis (4x4), applied in the object frame."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    return T


def coarse_symmetric(
    template: Template, scan_base: np.ndarray, axis: AxisEstimate | None, camera_position_base: np.ndarray
) -> np.ndarray:
    """Initial ``T_base_object`` of a symmetric template for a scan, shape (4, 4).

    With an axis from the cap: the template's z on the axis, its top at the detected top. Without
    one: a vertical axis behind the scan centroid along the horizontal view ray by 2r/pi (the
    half-shell bias), the template's base at the scan's lowest point. x points away from the camera.
    """
    if axis is not None:
        z = axis.direction_base
        origin = axis.point_base - template.height_m * z
    else:
        z = np.array([0.0, 0.0, 1.0])
        centroid = scan_base.mean(axis=0)
        view = centroid - camera_position_base
        view_h = np.array([view[0], view[1], 0.0])
        norm = np.linalg.norm(view_h)
        view_h = view_h / norm if norm > 1e-9 else np.array([1.0, 0.0, 0.0])
        origin = centroid + (2.0 * template.radius_m / np.pi) * view_h
        origin[2] = scan_base[:, 2].min()
    view = origin - camera_position_base
    x = view - (view @ z) * z
    norm = np.linalg.norm(x)
    x = x / norm if norm > 1e-9 else np.cross([0.0, 1.0, 0.0], z)
    T = np.eye(4)
    T[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    T[:3, 3] = origin
    return T


def support_gap_m(T_base_object: np.ndarray, plane_base: np.ndarray) -> float:
    """Signed height of the object frame's origin (the base centre) above the plane (a, b, c, d) [m]."""
    return float(plane_base[:3] @ T_base_object[:3, 3] + plane_base[3])
