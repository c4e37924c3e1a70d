"""Thin wrappers over the C++ perception kernels: template building and ICP.

``voxel_merge_rotations`` builds a template from one captured cloud (paper Fig. 2b-c);
``IcpTarget`` holds a template with everything precomputed on its side, and
``IcpTarget.register`` refines and scores a scan against it (Algorithm 1, Fig. 2d).

Inputs are numpy arrays of shape (N, 3) in metres. float64 is used as given; float32 is
converted to float64 explicitly (lossless); any other dtype, a wrong shape or a non-finite value
raises :class:`~sharedgrasp.errors.InputError`. An empty cloud or one with too few points raises
:class:`~sharedgrasp.errors.PerceptionError`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from sharedgrasp import _core
from sharedgrasp.errors import InputError, PerceptionError

Method = Literal["point_to_plane", "point_to_point"]
NeighborSearch = Literal["grid", "exact"]

DEFAULT_ANGLES_DEG: tuple[float, ...] = (90.0, 180.0, 270.0)


def _as_cloud(name: str, array, rows: int | None = None) -> np.ndarray:
    """(N, 3) float64 C-contiguous view or copy of ``array``; float32 is converted."""
    a = np.asarray(array)
    if a.dtype == np.float32:
        a = a.astype(np.float64)
    if a.dtype != np.float64:
        raise InputError(f"{name} must be float64 (or float32), got {a.dtype}")
    if a.ndim != 2 or a.shape[1] != 3 or (rows is not None and a.shape[0] != rows):
        expected = f"({'N' if rows is None else rows}, 3)"
        raise InputError(f"{name} must be {expected}, got {a.shape}")
    return _canonical(np.ascontiguousarray(a))


def _canonical(a: np.ndarray) -> np.ndarray:
    """``a`` (native float64) as a view with numpy's own float64 dtype object: the kernels compare
    dtypes by identity, and an unpickled array carries an equal but distinct one."""
    return a if a.dtype is np.dtype(np.float64) else a.view(np.float64)


def _floats(name: str, value, shape: tuple[int, ...] | None = None) -> np.ndarray:
    """``value`` as a float64 array (of ``shape`` if given); InputError when it is not numbers."""
    try:
        a = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name} must be numbers, got {value!r}") from exc
    if shape is not None and a.shape != shape:
        raise InputError(f"{name} must have shape {shape}, got {a.shape}")
    return _canonical(a)


def _distance(name: str, value) -> float:
    """A finite distance >= 0 [m]."""
    try:
        d = float(value)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name} must be a distance [m], got {value!r}") from exc
    if not (math.isfinite(d) and d >= 0.0):
        raise InputError(f"{name} must be a finite distance >= 0 [m], got {value!r}")
    return d


def _call(fn, *args, **kwargs):
    """Run a kernel, mapping its ValueErrors to the package's typed errors."""
    try:
        return fn(*args, **kwargs)
    except _core._DegenerateInputError as exc:
        raise PerceptionError(str(exc)) from exc
    except ValueError as exc:
        raise InputError(str(exc)) from exc


def voxel_merge_rotations(
    points: np.ndarray,
    axis_point: np.ndarray,
    axis_dir: np.ndarray,
    *,
    angles_deg: Sequence[float] = DEFAULT_ANGLES_DEG,
    voxel_size_m: float,
    colors: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray | None]:
    """Template from one view: the cloud and its copies rotated about the axis, voxel filtered.

    Same output as rotating with numpy, concatenating (original first, then one copy per
    angle) and calling Open3D's ``voxel_down_sample``: grid origin at the merged cloud's min
    bound minus half a voxel, one point per occupied voxel at the centroid of its points.

    Parameters
    ----------
    points : ndarray, shape (N, 3) [m]
        The captured cloud.
    axis_point : ndarray, shape (3,) [m]
        A point on the object's central axis, in the frame of ``points``.
    axis_dir : ndarray, shape (3,)
        Direction of the axis (normalised here; must be non-zero).
    angles_deg : sequence of float [deg]
        Rotation of each copy about the axis (right-hand rule about ``axis_dir``).
    voxel_size_m : float [m]
        Voxel edge length, > 0.
    colors : ndarray, shape (N, 3), optional
        Per-point colours, averaged per voxel like the points.

    Returns
    -------
    points : ndarray, shape (V, 3) [m]
        Voxel centroids, sorted by voxel index (x, then y, then z).
    colors : ndarray, shape (V, 3), or None
        Mean colour per voxel, None when no colours were given.

    Raises
    ------
    PerceptionError
        An empty cloud.
    InputError
        Wrong shape or dtype, non-finite values, a zero axis, a non-positive voxel size, or a
        voxel size too small for the cloud's extent (over 2e6 voxels along an axis).
    """
    result = _merge(points, axis_point, axis_dir, angles_deg, voxel_size_m, colors, None)
    return result.points, result.colors


def voxel_merge_rotations_with_normals(
    points: np.ndarray,
    normals: np.ndarray,
    axis_point: np.ndarray,
    axis_dir: np.ndarray,
    *,
    angles_deg: Sequence[float] = DEFAULT_ANGLES_DEG,
    voxel_size_m: float,
    colors: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """As :func:`voxel_merge_rotations`, also rotating ``normals`` (N, 3) with each copy.

    Returns ``(points (V, 3), normals (V, 3), colors (V, 3) or None)``; a voxel's normal is the
    mean of its rotated normals, not renormalised (as Open3D).
    """
    result = _merge(points, axis_point, axis_dir, angles_deg, voxel_size_m, colors, normals)
    return result.points, result.normals, result.colors


def _merge(points, axis_point, axis_dir, angles_deg, voxel_size_m, colors, normals):
    p = _as_cloud("points", points)
    c = None if colors is None else _as_cloud("colors", colors, p.shape[0])
    n = None if normals is None else _as_cloud("normals", normals, p.shape[0])
    direction = _floats("axis_dir", axis_dir).reshape(-1)
    norm = float(np.linalg.norm(direction)) if direction.shape == (3,) else 0.0
    if not np.isfinite(norm) or norm < 1e-12:
        raise InputError(f"axis_dir must be a finite non-zero 3-vector, got {axis_dir!r}")
    angles_rad = [float(a) for a in np.deg2rad(_floats("angles_deg", angles_deg).reshape(-1))]
    if not all(math.isfinite(a) for a in angles_rad):
        raise InputError(f"angles_deg must be finite, got {angles_deg!r}")
    try:
        voxel_size_m = float(voxel_size_m)
    except (TypeError, ValueError) as exc:
        raise InputError(f"voxel_size_m must be a length [m], got {voxel_size_m!r}") from exc
    return _call(
        _core._voxel_merge_rotations,
        p,
        c,
        n,
        _floats("axis_point", axis_point),
        direction / norm,
        angles_rad,
        float(voxel_size_m),
    )


IcpOptions = _core._IcpOptions  # the kernel's options struct (cpp/icp.h IcpOptions)


def icp_options(
    *,
    method: Method = "point_to_plane",
    max_correspondence_m: float,
    max_iterations: int = 30,
    schedule: Sequence[float] | None = None,
    neighbor_search: NeighborSearch = "grid",
    damping: float = 1e-3,
    rotation_axis: np.ndarray | None = None,
    relative_fitness: float = 1e-6,
    relative_rmse_m: float = 1e-6,
    min_step_m: float = 1e-6,
    min_step_rad: float = 1e-6,
    grid_hops: int = 0,
    score_grid_hops: int = 1,
) -> IcpOptions:
    """The options of :meth:`IcpTarget.register`, one struct to build once and reuse.

    Parameters
    ----------
    method : {"point_to_plane", "point_to_point"}
        Point-to-plane (Chen & Medioni 1992; linearised, Levenberg-Marquardt damped) or
        point-to-point (Besl & McKay 1992; closed form, Umeyama 1991).
    max_correspondence_m : float [m]
        Max correspondence distance of the final stage; fitness and RMSE are scored at it.
    max_iterations : int
        Max updates per stage.
    schedule : sequence of float [m], optional
        Coarser max correspondence distances run first, coarse to fine.
    neighbor_search : {"grid", "exact"}
        O(1) grid lookup (approximate, every distance <= ``grid_radius_m``) or exact kd-tree.
    damping : float
        Initial Marquardt factor of point-to-plane steps, adapted so every accepted step
        lowers the truncated point-to-plane cost; a damped step also moves no matched scan
        point by more than the stage's max correspondence distance (linearised). 0 gives
        undamped Gauss-Newton steps (Open3D's ``TransformationEstimationPointToPlane``).
    rotation_axis : ndarray, shape (3,), optional
        Axis in the template frame (normalised here): rotation only about it (roll and pitch
        kept from ``T_init``), for upright symmetric objects. None: full 6-DoF.
    relative_fitness, relative_rmse_m : float
        Stop a stage when fitness and RMSE [m] change less than these (Open3D's criteria).
    min_step_m, min_step_rad : float
        Also stop a stage once an update moves less than both [m], [rad].
    grid_hops, score_grid_hops : int
        Grid search only: greedy steps along the template's 8-nearest-neighbour graph that
        refine a grid cell's stored point (0: the stored point as is, a single O(1) lookup)
        during the iterations, and in the final pass that scores the returned pose. The
        defaults (0, 1) iterate at one lookup per point and score with refined neighbours;
        point-to-point, whose residual is the neighbour distance itself, wants
        ``grid_hops >= 1`` (or ``neighbor_search="exact"``).

    The values are range-checked by the kernel at each registration (some depend on the
    target, e.g. its grid radius); a wrong method or search name or axis raises here.
    """
    opt = IcpOptions()
    try:
        opt.method, opt.neighbor_search = method, neighbor_search
        if rotation_axis is not None:
            axis = np.asarray(rotation_axis, dtype=np.float64).reshape(-1)
            norm = float(np.linalg.norm(axis)) if axis.shape == (3,) else 0.0
            if not np.isfinite(norm) or norm < 1e-12:
                raise InputError(f"rotation_axis must be a finite non-zero 3-vector, got {rotation_axis!r}")
            opt.rotation_axis = axis / norm
    except ValueError as exc:
        raise InputError(str(exc)) from exc
    opt.max_correspondence, opt.max_iterations = float(max_correspondence_m), int(max_iterations)
    opt.schedule = [float(d) for d in (schedule or ())]
    opt.damping, opt.relative_fitness, opt.relative_rmse = (
        float(damping),
        float(relative_fitness),
        float(relative_rmse_m),
    )
    opt.min_step_translation, opt.min_step_rotation = float(min_step_m), float(min_step_rad)
    opt.grid_hops, opt.score_grid_hops = int(grid_hops), int(score_grid_hops)
    return opt


@dataclass(frozen=True)
class IcpResult:
    """Outcome of one registration.

    Attributes
    ----------
    T_target_source : ndarray, shape (4, 4)
        Pose of the source (scan) in the target (template) frame: ``p_target = T @ p_source``.
    fitness : float
        Fraction of source points with a target point within the final max correspondence
        distance (scan-side fitness, in [0, 1]).
    inlier_rmse_m : float [m]
        RMS distance of those correspondences (0 when there are none).
    iterations : int
        ICP updates over all stages of the schedule.
    converged : bool
        The final stage met the convergence criteria before ``max_iterations``.
    num_correspondences : int
        Source points with a correspondence.
    """

    T_target_source: np.ndarray
    fitness: float
    inlier_rmse_m: float
    iterations: int
    converged: bool
    num_correspondences: int


class IcpTarget:
    """A template prepared for ICP: points, normals and neighbour structures, built once.

    Parameters
    ----------
    points : ndarray, shape (M, 3) [m]
        Template points, M >= 3.
    normals : ndarray, shape (M, 3), optional
        Unit normals; estimated by PCA over ``normal_k`` nearest neighbours when omitted
        (oriented away from the template centroid).
    grid_cell_m : float [m]
        Cell of the dense nearest-neighbour grid (O(1) lookup); <= 0 builds no grid, leaving
        only ``neighbor_search="exact"`` (kd-tree).
    grid_radius_m : float [m]
        Largest max-correspondence distance the grid answers (its margin around the template).
    normal_k : int
        Neighbours per PCA normal estimate, >= 3.

    Raises
    ------
    PerceptionError
        Fewer than 3 points.
    InputError
        Wrong shape or dtype, non-finite or zero normals, a grid of more than 2**25 cells.
    """

    def __init__(
        self,
        points: np.ndarray,
        normals: np.ndarray | None = None,
        *,
        grid_cell_m: float = 0.0025,
        grid_radius_m: float = 0.03,
        normal_k: int = 20,
    ):
        p = _as_cloud("points", points)
        n = None if normals is None else _as_cloud("normals", normals, p.shape[0])
        self._target = _call(_core._IcpTarget, p, n, float(grid_cell_m), float(grid_radius_m), int(normal_k))

    def __repr__(self) -> str:
        t = self._target
        grid = (
            f"grid {t.grid_dims} of {1e3 * t.grid_cell:.1f} mm to {1e3 * t.grid_radius:.0f} mm"
            if t.has_grid
            else "no grid"
        )
        normals = "estimated" if t.normals_estimated else "given"
        return f"IcpTarget({len(t.points)} points, normals {normals}, {grid})"

    @property
    def points(self) -> np.ndarray:
        """Template points, shape (M, 3) [m] (a copy)."""
        return self._target.points

    @property
    def normals(self) -> np.ndarray:
        """Template unit normals, shape (M, 3) (a copy)."""
        return self._target.normals

    @property
    def grid_radius_m(self) -> float:
        """Largest max-correspondence distance [m] the grid search answers (0 without grid)."""
        return self._target.grid_radius

    def nearest(
        self,
        queries: np.ndarray,
        *,
        max_distance_m: float,
        neighbor_search: NeighborSearch = "grid",
        grid_hops: int = 1,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Nearest template point of each query, shape (K, 3) [m].

        Returns ``(index (K,) int, -1 when none within max_distance_m; distance (K,) [m], inf
        when none)``. ``grid_hops`` as in :meth:`register`.
        """
        q = _as_cloud("queries", queries)
        max_d = _distance("max_distance_m", max_distance_m)
        return _call(self._target.nearest, q, max_d, neighbor_search, int(grid_hops))

    def register(
        self, source_points: np.ndarray, T_init: np.ndarray, options: IcpOptions | None = None, **kwargs
    ) -> IcpResult:
        """Refine the pose of a scan in the template frame by ICP.

        Parameters
        ----------
        source_points : ndarray, shape (N, 3) [m]
            The scan, N >= 3.
        T_init : ndarray, shape (4, 4)
            Initial ``T_target_source`` (rigid).
        options : IcpOptions, optional
            Built once by :func:`icp_options` and reused for every registration; or
        **kwargs
            the keyword arguments of :func:`icp_options` for this call only.

        Returns
        -------
        IcpResult
            An explicit result also when nothing matches (fitness 0, ``converged`` False).

        Raises
        ------
        PerceptionError
            Fewer than 3 source points.
        InputError
            Wrong shape or dtype, non-finite values, a non-rigid ``T_init``, a distance beyond
            ``grid_radius_m`` in grid search, or another out-of-range option.
        """
        if options is None:
            options = icp_options(**kwargs)
        elif kwargs:
            raise InputError(f"give either options or keyword options, not both (got {sorted(kwargs)})")
        s = _as_cloud("source_points", source_points)
        T0 = _floats("T_init", T_init)
        r = _call(self._target.register, s, T0, options)
        return IcpResult(
            T_target_source=r.T_target_source,
            fitness=r.fitness,
            inlier_rmse_m=r.inlier_rmse,
            iterations=r.iterations,
            converged=r.converged,
            num_correspondences=r.num_correspondences,
        )
