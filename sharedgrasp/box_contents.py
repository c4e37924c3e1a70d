"""What is in the box, as the head's Xtion sees it: one collision obstacle for the box's contents.

Once an object has been let go in the box, the robot's collision world no longer holds it (it
was carried, then put down; see :meth:`~sharedgrasp.motion.world.CollisionWorld.put_down`). The
next placing then lowers the hand among objects the guard and the planner do not know of, and
the palm, wider than the bottle it holds, can come down on a bottle already placed (measured:
in default-study trial 2_s03_sc_1 the palm came down on the second bottle's top, knocked both
placed bottles over and lost the held one over the wall). So, once the hand has left the box
after a release, the robot takes a fresh Xtion frame and models what stands in the box.

The model is a height map, as a real robot's planning scene keeps an occupancy map of what its
depth camera sees rather than objects it could identify: the points between the walls (less
``WALL_MARGIN_M``), off the robot (the segmenter's self-filter) and more than ``ABOVE_FLOOR_M``
above the floor, binned in ``CELL_M`` cells; each cell with at least ``MIN_CELL_POINTS`` points
is a column from the floor to its highest point. Template matching was tried first and
rejected: from the head's one view, bottles standing together in the box merge into one
cluster, the arm hides parts of them, and the partial scans matched the wrong templates (a
bottle cut off by the arm matched the 15 cm box) or none (bounding cylinders of 10 cm radius
over two bottles). Columns need neither: the tops, which the elevated camera sees, are where the
palm comes down; the far sides it does not see are left out (the model never covers free
space, and is no worse than no model there).

The columns are one triangle mesh (a coal BVH), so the guard and the planner check one
obstacle, ``in_box``, per link. Only the box's geometry (where its walls and floor are, from the
scene file, like the table's and box's fixtures) is given; what stands in it comes from the
camera.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import coal
import numpy as np

from sharedgrasp.errors import PerceptionError
from sharedgrasp.motion.world import Obstacle

IN_BOX = "in_box"
# Points this close to a wall's inner face are left out: the walls' tops and the mixed pixels
# along their edges (the Xtion's lateral resolution at 1.2 m is about 2 mm per pixel).
WALL_MARGIN_M = 0.006
# Points lower than this over the floor are the floor: about five times the Xtion's axial noise
# at 1.2 m (about 3 mm; Nguyen et al., 3DIMPVT 2012).
ABOVE_FLOOR_M = 0.015
# The crop's height above the box floor [m]: the tallest catalogue object is under 0.3 m.
MAX_HEIGHT_M = 0.35
# Column size [m]: a 6 cm bottle's top covers about 12 cells, and a column overhangs the surface
# it bounds by at most a cell.
CELL_M = 0.015
MIN_CELL_POINTS = 3  # fewer points in a cell are noise (flying pixels at depth edges)
# A column's height is this quantile of its points' heights: the top of the surface without the
# upper tail of the depth noise (the highest of some 20 points in a cell lies about 2 standard
# deviations above the surface).
TOP_QUANTILE = 0.9
# The end-effector this far outside the box's inner rectangle (horizontally) before a look [m]:
# a margin for the fingers and the palm around the end-effector frame (assumed; the model is
# kept only with every link clear of it, HAND_CLEAR_M below).
HAND_AWAY_M = 0.10
# The look waits until the robot hides none of these points of the box's inside from the camera
# (a grid on the floor and at the rim): measured, the arm reaching back from the box hid the
# placed bottles' tops in the first looks of a default run, which then modelled 7-9 columns of
# their lower sides only.
VIEW_GRID = 5
# A new model is kept only when every robot link is at least this far from it [m]: above the
# guard's influence distance, so a model never appears inside the guard's reach.
HAND_CLEAR_M = 0.04

# The 12 triangles of a box whose 8 corners are numbered x + 2 y + 4 z (0: low, 1: high).
_BOX_TRIANGLES = np.array(
    [
        [0, 2, 3], [0, 3, 1], [4, 5, 7], [4, 7, 6],  # bottom, top
        [0, 1, 5], [0, 5, 4], [2, 6, 7], [2, 7, 3],  # y low, y high
        [0, 4, 6], [0, 6, 2], [1, 3, 7], [1, 7, 5],  # x low, x high
    ]
)  # fmt: skip
_CORNERS = np.array([[x, y, z] for z in (0, 1) for y in (0, 1) for x in (0, 1)], dtype=float)


@dataclass(frozen=True)
class BoxInside:
    """The box's inside: inner corners (lower (3,), upper (3,)) [m]; z of the floor and the rim."""

    inner_min_m: np.ndarray
    inner_max_m: np.ndarray

    def __post_init__(self) -> None:
        lo, hi = (np.asarray(v, dtype=float) for v in (self.inner_min_m, self.inner_max_m))
        if lo.shape != (3,) or hi.shape != (3,) or not (np.isfinite(lo).all() and np.isfinite(hi).all()):
            raise PerceptionError(f"the box's inner corners must be two finite (3,) points, got {lo}, {hi}")
        if not np.all(hi - lo > 2.0 * WALL_MARGIN_M):
            raise PerceptionError(f"the box's inside must be wider than {2 * WALL_MARGIN_M} m, got {hi - lo}")
        object.__setattr__(self, "inner_min_m", lo)
        object.__setattr__(self, "inner_max_m", hi)

    def between_walls(self, points_base: np.ndarray) -> np.ndarray:
        """Mask (N,) of the points (N, 3) [m] between the walls, less ``WALL_MARGIN_M``."""
        lo, hi = self.inner_min_m[:2] + WALL_MARGIN_M, self.inner_max_m[:2] - WALL_MARGIN_M
        xy = np.asarray(points_base, dtype=float)[:, :2]
        return np.all((xy > lo) & (xy < hi), axis=1)

    def contents_mask(self, points_base: np.ndarray) -> np.ndarray:
        """Mask (N,) of the points (N, 3) [m] between the walls (less ``WALL_MARGIN_M``), from
        ``ABOVE_FLOOR_M`` to ``MAX_HEIGHT_M`` above the floor."""
        height = np.asarray(points_base, dtype=float)[:, 2] - self.inner_min_m[2]
        return self.between_walls(points_base) & (height > ABOVE_FLOOR_M) & (height < MAX_HEIGHT_M)

    def hand_away(self, p_base_ee: np.ndarray) -> bool:
        """Whether the end-effector (3,) [m] is more than ``HAND_AWAY_M`` outside the inner
        rectangle, horizontally."""
        xy = np.asarray(p_base_ee, dtype=float)[:2]
        outside = np.maximum(self.inner_min_m[:2] - xy, 0.0) + np.maximum(xy - self.inner_max_m[:2], 0.0)
        return bool(np.linalg.norm(outside) > HAND_AWAY_M)

    @cached_property
    def view_points(self) -> np.ndarray:
        """Points (2 VIEW_GRID^2, 3) [m] whose lines of sight must be clear for a look: a grid
        over the inside (less the wall margin), on the floor and at the rim."""
        lo, hi = self.inner_min_m + WALL_MARGIN_M, self.inner_max_m - WALL_MARGIN_M
        gx, gy = np.meshgrid(np.linspace(lo[0], hi[0], VIEW_GRID), np.linspace(lo[1], hi[1], VIEW_GRID))
        xy = np.column_stack([gx.ravel(), gy.ravel()])
        return np.vstack(
            [np.column_stack([xy, np.full(len(xy), z)]) for z in (self.inner_min_m[2], self.inner_max_m[2])]
        )


def column_heights(points_base: np.ndarray, box: BoxInside) -> tuple[np.ndarray, np.ndarray]:
    """The occupied cells of the box's contents: their lower corners (K, 2) [m] (x, y) and their
    heights (K,) [m] (base frame z: the ``TOP_QUANTILE`` of their points'); cells of ``CELL_M``
    from the inner corner, each with at least ``MIN_CELL_POINTS`` of ``points_base`` (N, 3) [m]
    (the contents only: see :meth:`BoxInside.contents_mask`)."""
    p = np.asarray(points_base, dtype=float)
    if len(p) == 0:
        return np.zeros((0, 2)), np.zeros(0)
    ij = np.floor((p[:, :2] - box.inner_min_m[:2]) / CELL_M).astype(np.int64)
    cells, inverse, counts = np.unique(ij, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.ravel()
    order = np.lexsort((p[:, 2], inverse))  # by cell, then by height
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    rank = np.floor(TOP_QUANTILE * (counts - 1)).astype(np.int64)
    top = p[order[starts + rank], 2]
    keep = counts >= MIN_CELL_POINTS
    return box.inner_min_m[:2] + CELL_M * cells[keep], top[keep]


def columns_mesh(corners_xy_m: np.ndarray, tops_z_m: np.ndarray, floor_z_m: float) -> coal.BVHModelOBBRSS:
    """One triangle mesh of boxes of ``CELL_M`` square from ``floor_z_m`` to each top [m]."""
    vertices, triangles = coal.StdVec_Vec3s(), coal.StdVec_Triangle()
    size = np.array([CELL_M, CELL_M, 0.0])
    for k, (xy, top) in enumerate(zip(corners_xy_m, tops_z_m, strict=True)):
        lo = np.array([xy[0], xy[1], floor_z_m])
        for corner in lo + _CORNERS * (size + [0.0, 0.0, top - floor_z_m]):
            vertices.append(corner)
        for a, b, c in _BOX_TRIANGLES + 8 * k:
            triangles.append(coal.Triangle(int(a), int(b), int(c)))
    mesh = coal.BVHModelOBBRSS()
    mesh.beginModel(len(triangles), len(vertices))
    mesh.addSubModel(vertices, triangles)
    mesh.endModel()
    return mesh


def perceive_box_contents(
    points_base: np.ndarray, box: BoxInside, *, on_robot: np.ndarray | None = None
) -> Obstacle | None:
    """The box's contents seen in one scene cloud (N, 3) [m] as the obstacle ``in_box``, or None
    when nothing stands in the box. ``on_robot`` (N,) marks the points on the robot (its
    self-filter), left out.

    Raises :class:`PerceptionError` for a cloud that is not finite (N, 3) points or shows no
    floor of the box (the camera does not see into it)."""
    p = np.asarray(points_base, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3 or not np.isfinite(p).all():
        raise PerceptionError(f"the scene cloud must be finite points of shape (N, 3), got {p.shape}")
    floor_z_m = float(box.inner_min_m[2])
    on_floor = box.between_walls(p) & (np.abs(p[:, 2] - floor_z_m) <= ABOVE_FLOOR_M)
    if np.count_nonzero(on_floor) < MIN_CELL_POINTS:
        raise PerceptionError(
            "no point of the box's floor in the frame: the camera does not see into the box"
        )
    contents = box.contents_mask(p)
    if on_robot is not None:
        contents &= ~np.asarray(on_robot, dtype=bool)
    corners, tops = column_heights(p[contents], box)
    if not len(tops):
        return None
    return Obstacle(IN_BOX, columns_mesh(corners, tops, floor_z_m), np.eye(4))
