"""Template matching (the MATCH step of Algorithm 1, paper Fig. 2d).

For one object's partial cloud and every template of the library: a coarse alignment, an ICP
refinement with the C++ kernel (scan = source, template = target, damped point-to-plane, all six
degrees of freedom; coarse-to-fine when the start is not the cap's axis), and a score. The
best-scoring template is moved into place.

Coarse alignment (``method="symmetric"``, upright bodies of revolution; DESIGN.md, "Matching
symmetric objects"): the rotation about the axis is unobservable and gravity is known, so the
template's axis is put on the axis detected from the cap (:mod:`~sharedgrasp.perception.axis`;
its direction is the support plane's normal when the plane is known) with its top at the detected
top. When no axis can be found, the axis is placed behind the scan centroid along the
horizontal view ray by the half-shell bias 2r/pi (the centroid of a half cylinder shell of
radius r lies 2r/pi in front of the axis).

An asymmetric template (a box, a mug, a tool) does not start from that axis: the circle fit of a
flat face has no meaning (a box square to the camera gives a circle of some 40 cm radius). Its
coarse alignment is a sweep of the yaw about the support normal (:func:`coarse_yaw_poses`): at
each yaw the template stands on the plane with the centroid of its camera-facing points over the
scan's centroid, and is scored by the scan's truncated distances to it (one O(1) grid lookup per
subsampled scan point and yaw); the best yaws are registered by the ICP kernel on the subsampled
scan, the best of those on the whole scan. Templates that the scan's height or footprint rules
out are not registered at all.

``method="feature"`` is the alternative for objects that are not symmetric: FPFH features (Rusu
et al., ICRA 2009) with RANSAC global registration (Open3D), as the paper's SAC-IA (Rusu et al.
2009).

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
    # The other side of the height gate: the top of an object standing on the table faces the
    # head camera, so a template taller than the scan's top by more than this cannot be it (its
    # base would be below the table; the support term scores it near zero anyway) [m].
    taller_margin_m: float = 0.03
    # Footprint gate: the scan's horizontal extent (its spread along the principal axis of its
    # points' x and y in the base frame, 2nd to 98th percentile) is a lower bound of the object's;
    # a template whose footprint diameter is smaller by more than this is not registered [m].
    width_margin_m: float = 0.015
    # Coarse yaw of an asymmetric template (no axis to start from): every 360/coarse_yaw_steps
    # degrees about the support normal, the template stands on the plane with the centroid of its
    # points that face the camera over the scan's centroid, scored by the mean squared distance
    # of the scan (subsampled at coarse_voxel_m) to the template, truncated at coarse_distance_m.
    # The coarse_candidates best yaws (at least coarse_separation_deg apart) are registered by
    # the ICP kernel on that subsample (coarse_icp_schedule_m, coarse to fine, a few iterations
    # each: coarse_max_iterations), ranked by the
    # whole scan's score at max_correspondence_m, and the coarse_starts best distinct ones are
    # registered on the whole scan (icp_schedule_m, then max_correspondence_m).
    coarse_yaw_steps: int = 36
    coarse_voxel_m: float = 0.01
    coarse_distance_m: float = 0.015
    coarse_candidates: int = 12
    coarse_separation_deg: float = 20.0
    coarse_icp_schedule_m: tuple[float, ...] = (0.03, 0.01)
    coarse_max_iterations: int = 3  # per stage of coarse_icp_schedule_m: only to rank the yaws
    coarse_starts: int = 2

    def validate(self) -> None:
        for name in (
            "scan_voxel_m",
            "max_correspondence_m",
            "support_sigma_m",
            "feature_voxel_m",
            "feature_radius_m",
            "height_margin_m",
            "taller_margin_m",
            "width_margin_m",
            "coarse_voxel_m",
            "coarse_distance_m",
        ):
            if getattr(self, name) <= 0:
                raise ConfigError(f"{name} must be > 0, got {getattr(self, name)}")
        if any(d <= self.max_correspondence_m for d in self.icp_schedule_m):
            raise ConfigError(
                f"icp_schedule_m {self.icp_schedule_m} must be coarser than max_correspondence_m"
            )
        if (
            self.max_iterations < 1
            or self.coarse_max_iterations < 1
            or self.min_points < 10
            or self.min_scan_voxels < 3
        ):
            raise ConfigError(
                "max_iterations and coarse_max_iterations must be >= 1, min_points >= 10 and min_scan_voxels >= 3"
            )
        if (
            self.coarse_yaw_steps < 4
            or not 1 <= self.coarse_starts <= self.coarse_candidates <= self.coarse_yaw_steps
        ):
            raise ConfigError(
                "coarse_yaw_steps must be >= 4 and 1 <= coarse_starts <= coarse_candidates <= "
                f"coarse_yaw_steps, got {self.coarse_starts}, {self.coarse_candidates}, {self.coarse_yaw_steps}"
            )
        if not self.coarse_icp_schedule_m or any(
            not 0 < d <= 0.03 for d in self.coarse_icp_schedule_m
        ):  # the ICP grid answers up to 3 cm
            raise ConfigError(
                f"coarse_icp_schedule_m must be distances in (0, 0.03] m, got {self.coarse_icp_schedule_m}"
            )
        if not 0.0 <= self.coarse_separation_deg < 180.0:
            raise ConfigError(f"coarse_separation_deg must be in [0, 180), got {self.coarse_separation_deg}")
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
    # Largest horizontal distance between two template points [m] (the footprint gate).
    footprint_diameter_m: float = 0.0

    def __post_init__(self) -> None:
        self.footprint_diameter_m = footprint_diameter_m(self.template.points_object[:, :2])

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
        # The yaw sweep's starts, registered on the subsampled scan from a few centimetres off.
        self._icp_sweep = kernels.icp_options(
            method=cfg.icp_method, max_correspondence_m=cfg.coarse_icp_schedule_m[-1],
            max_iterations=cfg.coarse_max_iterations, schedule=cfg.coarse_icp_schedule_m[:-1],
        )  # fmt: skip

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
        tried, reason = self._plausible(scan, plane_base)
        if not tried:
            return self._unmatched(observed, None, (), t0, reason)
        axis = None
        if any(p.template.symmetric for p in tried):  # only a body of revolution starts from the axis
            axis = self._axis(scan, plane_base)
        candidates = []
        for prepared in tried:
            if prepared.template.symmetric or self.config.method == "feature":
                T_init = self._coarse(prepared, scan, axis, camera)
                # The coarse ICP stages are needed only when the start is not the cap's axis.
                coarse_stages = axis is None or self.config.method == "feature"
                candidates.append(self._refine(prepared, scan, T_init, plane_base, coarse_stages))
            else:  # any other shape: the coarse yaw search, its best starts refined
                candidates.append(self._yaw_search(prepared, scan, plane_base, camera))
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

    def _axis(self, scan: np.ndarray, plane_base: np.ndarray | None) -> AxisEstimate | None:
        """The axis from the cap (along the support normal when there is a plane), or None."""
        upright = (
            None if plane_base is None or not self.config.upright else np.asarray(plane_base[:3], dtype=float)
        )
        try:
            return estimate_axis(scan, self.config.axis, direction_base=upright)
        except PerceptionError as exc:
            log.debug("no axis from the cap (%s); coarse alignment from the centroid", exc)
            return None

    def _plausible(self, scan: np.ndarray, plane_base: np.ndarray | None) -> tuple[list, str]:
        """The templates the scan may be, by its height and footprint (``MatchingConfig``:
        ``height_margin_m``, ``taller_margin_m``, ``width_margin_m``), and why none when empty.
        Without a plane every template is tried."""
        if plane_base is None:
            return list(self._prepared), ""
        cfg = self.config
        plane = np.asarray(plane_base, dtype=float)
        top_m = float(np.percentile(scan @ plane[:3] + plane[3], 99))
        width_m = footprint_width_m(scan[:, :2])
        tried = [
            p
            for p in self._prepared
            if top_m - cfg.height_margin_m <= p.template.height_m <= top_m + cfg.taller_margin_m
            and width_m <= p.footprint_diameter_m + cfg.width_margin_m
        ]
        if tried:
            return tried, ""
        tallest = max(p.template.height_m for p in self._prepared)
        if top_m - cfg.height_margin_m > tallest:
            return [], (
                f"the object stands {100 * top_m:.1f} cm above the table, taller than every template "
                f"(the tallest: {100 * tallest:.1f} cm)"
            )
        return [], (
            f"no template of its size: the object stands {100 * top_m:.1f} cm above the table and "
            f"spans {100 * width_m:.1f} cm across"
        )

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
    def _downsample(self, points: np.ndarray, voxel_m: float | None = None) -> np.ndarray:
        """Voxel filter (centroid per voxel, ``scan_voxel_m`` unless given) of the scan, shape
        (M, 3): the C++ kernel with no rotated copies."""
        from sharedgrasp.perception import kernels

        filtered, _ = kernels.voxel_merge_rotations(
            points,
            np.zeros(3),
            np.array([0.0, 0.0, 1.0]),
            angles_deg=(),
            voxel_size_m=self.config.scan_voxel_m if voxel_m is None else voxel_m,
        )
        return filtered

    def _coarse(
        self, prepared: _PreparedTemplate, scan: np.ndarray, axis: AxisEstimate | None, camera: np.ndarray
    ) -> np.ndarray:
        if self.config.method == "feature":
            return self._global_registration(prepared, scan)
        return coarse_symmetric(prepared.template, scan, axis, camera)

    def _yaw_search(
        self, prepared: _PreparedTemplate, scan: np.ndarray, plane_base: np.ndarray | None, camera: np.ndarray
    ) -> MatchCandidate:
        """The best registration of an asymmetric template (``MatchingConfig.coarse_yaw_steps``):
        the yaw sweep's best starts registered on the subsampled scan, the best of those on the
        whole scan."""
        cfg = self.config
        coarse = self._downsample(scan, cfg.coarse_voxel_m)
        if len(coarse) < 6:  # too few for a 6-DoF step: the sweep's starts on the whole scan
            coarse = scan
        starts = self._coarse_yaw_starts(prepared, scan, coarse, plane_base, camera)
        screened = [self._refine(prepared, coarse, T, plane_base, options=self._icp_sweep) for T in starts]
        # Ranked by the whole scan's fit at the final correspondence distance (one lookup per
        # point and pose, no iterations): the 1 cm subsample cannot tell a hexagon's sides apart.
        ranked = self._scan_scores(prepared, scan, [c.T_base_object for c in screened], plane_base)
        poses = [screened[k].T_base_object for k in np.argsort(-ranked, kind="stable")]
        finals = [
            self._refine(prepared, scan, T, plane_base, True)
            for T in distinct_poses(poses, cfg.coarse_starts, cfg.coarse_voxel_m)
        ]
        return max(finals, key=lambda c: (c.score, -c.inlier_rmse_m))

    def _scan_scores(
        self,
        prepared: _PreparedTemplate,
        scan: np.ndarray,
        poses: list[np.ndarray],
        plane_base: np.ndarray | None,
    ) -> np.ndarray:
        """The score of each ``T_base_object`` in ``poses`` as :meth:`_refine` gives it (fitness of
        the scan at ``max_correspondence_m`` times the support term), without registering."""
        T = np.stack(poses)
        queries = np.matmul(scan[None, :, :] - T[:, None, :3, 3], T[:, :3, :3])
        index, _ = prepared.target.nearest(
            queries.reshape(-1, 3), max_distance_m=self.config.max_correspondence_m, grid_hops=1
        )
        score = np.mean((index >= 0).reshape(len(poses), -1), axis=1)
        if plane_base is not None:
            gap = np.array([support_gap_m(P, np.asarray(plane_base, dtype=float)) for P in poses])
            score *= np.exp(-0.5 * (gap / self.config.support_sigma_m) ** 2)
        return score

    def _coarse_yaw_starts(
        self,
        prepared: _PreparedTemplate,
        scan: np.ndarray,
        coarse: np.ndarray,
        plane_base: np.ndarray | None,
        camera: np.ndarray,
    ) -> list[np.ndarray]:
        """Initial ``T_base_object`` poses of an asymmetric template, best first: the
        ``coarse_candidates`` best yaws of the sweep, scored on the subsampled scan ``coarse``;
        without a plane the support is horizontal through the scan's lowest point."""
        cfg = self.config
        plane = (
            np.array([0.0, 0.0, 1.0, -scan[:, 2].min()])
            if plane_base is None
            else np.asarray(plane_base, float)
        )
        R_base_object, t_base_object = coarse_yaw_poses(
            prepared.template, scan, _PlaneFrame(plane), camera, cfg.coarse_yaw_steps
        )
        # Each scan point in the object frame of every yaw: (K, n, 3).
        queries = np.matmul(coarse[None, :, :] - t_base_object[:, None, :], R_base_object)
        _, distance_m = prepared.target.nearest(
            queries.reshape(-1, 3), max_distance_m=cfg.coarse_distance_m, grid_hops=1
        )
        cost = np.mean(np.minimum(distance_m, cfg.coarse_distance_m).reshape(len(queries), -1) ** 2, axis=1)
        starts: list[int] = []
        separation = round(cfg.coarse_separation_deg / 360.0 * cfg.coarse_yaw_steps)
        for k in np.argsort(cost, kind="stable"):
            gap = [min(abs(k - j), cfg.coarse_yaw_steps - abs(k - j)) for j in starts]
            if all(g >= separation for g in gap):
                starts.append(int(k))
            if len(starts) == cfg.coarse_candidates:
                break
        poses = []
        for k in starts:
            T = np.eye(4)
            T[:3, :3], T[:3, 3] = R_base_object[k], t_base_object[k]
            poses.append(T)
        return poses

    def _refine(
        self,
        prepared: _PreparedTemplate,
        scan: np.ndarray,
        T_base_object_init: np.ndarray,
        plane: np.ndarray | None,
        coarse_stages: bool = True,
        *,
        options=None,
    ) -> MatchCandidate:
        """ICP from ``T_base_object_init`` (with the coarse stages or without, unless other
        ``options`` are given) and the candidate's score."""
        cfg = self.config
        T_object_base_init = np.linalg.inv(T_base_object_init)
        result = prepared.target.register(
            scan, T_object_base_init, self._icp[coarse_stages] if options is None else options
        )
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


# Two registrations of the yaw search closer than this in rotation (and a coarse voxel in
# position) converged to the same pose: only one of them is refined on the whole scan [deg].
DISTINCT_POSE_DEG = 5.0


def _rotation_angle_deg(T_a: np.ndarray, T_b: np.ndarray) -> float:
    """Angle of the rotation between two poses (4x4) [deg]."""
    cos = (np.trace(T_a[:3, :3].T @ T_b[:3, :3]) - 1.0) / 2.0
    return math.degrees(math.acos(min(1.0, max(-1.0, cos))))


def distinct_poses(poses: list[np.ndarray], limit: int, distance_m: float) -> list[np.ndarray]:
    """The first ``limit`` of ``poses`` (4x4, best first) that differ from every earlier kept one
    by more than ``DISTINCT_POSE_DEG`` in rotation or ``distance_m`` in position: starts that
    converged to the same pose count once."""
    kept: list[np.ndarray] = []
    for T in poses:
        if all(
            _rotation_angle_deg(T, other) > DISTINCT_POSE_DEG
            or np.linalg.norm(T[:3, 3] - other[:3, 3]) > distance_m
            for other in kept
        ):
            kept.append(T)
        if len(kept) == limit:
            break
    return kept


class _PlaneFrame:
    """A frame on the support plane (a, b, c, d): z along its upward unit normal, origin on it."""

    def __init__(self, plane_base: np.ndarray):
        normal = plane_base[:3] / np.linalg.norm(plane_base[:3])
        offset = plane_base[3] / np.linalg.norm(plane_base[:3])
        if normal[2] < 0:
            normal, offset = -normal, -offset
        x = np.cross([0.0, 1.0, 0.0], normal)
        x /= np.linalg.norm(x)
        self.R_base_plane = np.column_stack([x, np.cross(normal, x), normal])
        self.origin_base = -offset * normal


def coarse_yaw_poses(
    template: Template,
    scan_base: np.ndarray,
    plane: _PlaneFrame,
    camera_position_base: np.ndarray,
    steps: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Poses of ``template`` standing on the plane at ``steps`` yaws about its normal, each placed
    so that the centroid of the template points facing the camera (normal towards it) lies over
    the scan's centroid: rotations (K, 3, 3) and origins (K, 3) [m] of ``T_base_object``.

    The scan shows the faces towards the camera only, so its centroid is that of the facing part
    of the object, not of the whole (self-occlusion is neglected: a coarse start)."""
    yaw = 2.0 * np.pi * np.arange(steps) / steps
    c, s = np.cos(yaw), np.sin(yaw)
    Rz = np.zeros((steps, 3, 3))
    Rz[:, 0, 0], Rz[:, 0, 1], Rz[:, 1, 0], Rz[:, 1, 1], Rz[:, 2, 2] = c, -s, s, c, 1.0
    R_base_object = np.einsum("ij,kjl->kil", plane.R_base_plane, Rz)
    centroid = scan_base.mean(axis=0)
    view_base = camera_position_base - centroid
    view_object = np.einsum("kji,j->ki", R_base_object, view_base / np.linalg.norm(view_base))
    facing = (template.normals_object @ view_object.T > 0.0).T.astype(float)  # (K, N)
    count = np.maximum(facing.sum(axis=1), 1.0)
    facing_centroid_object = (facing @ template.points_object) / count[:, None]
    origin = centroid - np.einsum("kij,kj->ki", R_base_object, facing_centroid_object)
    normal = plane.R_base_plane[:, 2]
    origin -= np.outer((origin - plane.origin_base) @ normal, normal)  # the base on the plane
    return R_base_object, origin


def footprint_diameter_m(xy: np.ndarray) -> float:
    """Largest distance between two of the points ``xy`` shape (N, 2) [m] (over their hull)."""
    from scipy.spatial import ConvexHull, QhullError

    try:
        hull = xy[ConvexHull(xy).vertices]
    except (QhullError, ValueError):  # collinear or too few points
        hull = xy
    diffs = hull[:, None, :] - hull[None, :, :]
    return float(np.sqrt(np.max(np.einsum("ijk,ijk->ij", diffs, diffs))))


def footprint_width_m(xy: np.ndarray) -> float:
    """Spread of ``xy`` shape (N, 2) [m] along its principal axis, 2nd to 98th percentile (nearest
    ranks): a lower bound, robust to stray points, of the widest extent of the object it was seen
    on."""
    u, v = (xy - xy.mean(axis=0)).T
    # The major axis of the 2x2 scatter matrix, in closed form.
    angle = 0.5 * math.atan2(2.0 * float(u @ v), float(u @ u - v @ v))
    along = math.cos(angle) * u + math.sin(angle) * v
    low, high = int(0.02 * (len(along) - 1)), math.ceil(0.98 * (len(along) - 1))
    ranked = np.partition(along, (low, high))  # the two order statistics only
    return float(ranked[high] - ranked[low])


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
