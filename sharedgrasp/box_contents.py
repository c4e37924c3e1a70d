"""What is in the box, as the head's ZED sees it: one collision obstacle for the box's contents.

Once an object has been let go in the box, the robot's collision world no longer holds it (it
was carried, then put down; see :meth:`~sharedgrasp.motion.world.CollisionWorld.put_down`). The
next placing then lowers the hand among objects the guard and the planner do not know of, and
the palm, wider than the bottle it holds, can come down on a bottle already placed (measured:
in default-study trial 2_s03_sc_1 the palm came down on the second bottle's top, knocked both
placed bottles over and lost the held one over the wall). So, once the hand has left the box
after a release, the robot takes a depth frame from the head's ZED and models what stands in
the box (the Xtion's image does not reach the box's inside).

The model is a height map, as a real robot's planning scene keeps an occupancy map of what its
depth camera sees rather than objects it could identify: the points between the walls, off the
robot (the segmenter's self-filter) and not on the walls (:meth:`BoxInside.contents_mask`),
binned in ``CELL_M`` cells; each cell whose points lie mostly more than ``ABOVE_FLOOR_M`` above
the floor is a column from the floor to the top of those points. Template matching was tried
first and rejected: from the head's one view, bottles standing together in the box merge into one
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
# The noise these thresholds are set against: the head ZED's depth at the box (WVGA, disparity SD
# 0.25 px, see :mod:`sharedgrasp.sim.zed`) has an SD of about 1 cm at the box's floor, 0.93-0.99 m
# from the camera in the default scenes (6.8 mm at a bottle's top, 0.78 m), along a line of sight
# about 35 degrees off the vertical: some 8.5 mm up or down and 6 mm sideways.
#
# Points this close to a wall's inner face are left out: mixed pixels along its edges.
WALL_MARGIN_M = 0.006
# ... and points this close to a wall's inner face and lower than this above the rim are the wall
# (its face and top, seen through the depth noise: three times its 6 mm sideways SD). A bottle
# standing against a wall keeps its top, above the rim; a lower object there is left to the
# wall, itself an obstacle. Measured before: with the margin alone, the walls' faces seen through
# the noise made a row of rim-high columns along the two walls the head faces.
WALL_BAND_M = 0.02
# Points lower than this over the floor are the floor: the floor's own points above it are the
# upper tail of the depth noise (1.8 SDs of its vertical 8.5 mm: 4 % of them).
ABOVE_FLOOR_M = 0.015
# The crop's height above the box floor [m]: the tallest catalogue object is under 0.3 m.
MAX_HEIGHT_M = 0.35
# Column size [m]: a 6 cm bottle's top covers about 12 cells, and a column overhangs the surface
# it bounds by at most a cell.
CELL_M = 0.015
MIN_CELL_POINTS = 3  # fewer points above the floor in a cell are noise (flying pixels at depth edges)
# ... and a column needs most of its cell's points above the floor: a floor cell's noise tail
# (4 % of its points, a few of its 20-40) is not a column. Measured before this rule: 10-20
# columns 1.5-2.5 cm high scattered over the empty floor of every look, which held a bottle
# being put down off the floor.
MIN_ABOVE_FRACTION = 0.5
# A column's height is this quantile of its points' heights above the floor: the top of the
# surface without the upper tail of the depth noise.
TOP_QUANTILE = 0.9
# The end-effector this far outside the box's inner rectangle (horizontally) before a look [m]:
# a margin for the fingers and the palm around the end-effector frame (assumed; the model is
# kept only with every link clear of it, HAND_CLEAR_M below).
HAND_AWAY_M = 0.10
# A look needs the camera's view of the box; where the arm hides part of it, what is hidden is
# kept from the earlier looks. A cell is hidden when a robot link lies on the line of sight from
# the camera to the cell's centre on the floor, at the rim or at its column's top (see
# ``SceneMonitor.look_into_box`` for when a look is taken). Measured: the arm reaching back
# from the box hid the placed bottles' tops in the first looks of a default run, which then
# modelled 7-9 columns of their lower sides only; and in one default run (seed 118, fae9c98) the
# arm hid part of the box at every check after both placements, so that run never looked, and
# the third bottle, lowered onto the two placed ones the world did not know of, tilted the first.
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

    def crop_mask(self, points_base: np.ndarray) -> np.ndarray:
        """Mask (N,) of the points (N, 3) [m] a look needs (:func:`seen_columns` gives the same
        on them as on the whole cloud): between the walls (less ``WALL_MARGIN_M``), from
        ``ABOVE_FLOOR_M`` below the floor to ``MAX_HEIGHT_M`` above it."""
        height = np.asarray(points_base, dtype=float)[:, 2] - self.inner_min_m[2]
        return self.between_walls(points_base) & (height >= -ABOVE_FLOOR_M) & (height < MAX_HEIGHT_M)

    def contents_mask(self, points_base: np.ndarray) -> np.ndarray:
        """Mask (N,) of the points (N, 3) [m] a height map is made of: between the walls (less
        ``WALL_MARGIN_M``), not the walls themselves (within ``WALL_BAND_M`` of a wall's inner
        face and lower than ``WALL_BAND_M`` above the rim), from ``ABOVE_FLOOR_M`` below the
        floor (the floor's own points, see :func:`column_cells`) to ``MAX_HEIGHT_M`` above it."""
        p = np.asarray(points_base, dtype=float)
        height = p[:, 2] - self.inner_min_m[2]
        to_wall = np.minimum(p[:, :2] - self.inner_min_m[:2], self.inner_max_m[:2] - p[:, :2]).min(axis=1)
        wall = (to_wall < WALL_BAND_M) & (p[:, 2] < self.inner_max_m[2] + WALL_BAND_M)
        return self.between_walls(p) & ~wall & (height > -ABOVE_FLOOR_M) & (height < MAX_HEIGHT_M)

    def hand_away(self, p_base_ee: np.ndarray) -> bool:
        """Whether the end-effector (3,) [m] is more than ``HAND_AWAY_M`` outside the inner
        rectangle, horizontally."""
        xy = np.asarray(p_base_ee, dtype=float)[:2]
        outside = np.maximum(self.inner_min_m[:2] - xy, 0.0) + np.maximum(xy - self.inner_max_m[:2], 0.0)
        return bool(np.linalg.norm(outside) > HAND_AWAY_M)

    @cached_property
    def cells(self) -> np.ndarray:
        """Every cell of the inside's ``CELL_M`` grid, from the inner corner: indices (K, 2)."""
        counts = np.ceil((self.inner_max_m[:2] - self.inner_min_m[:2]) / CELL_M).astype(np.int64)
        gi, gj = np.meshgrid(np.arange(counts[0]), np.arange(counts[1]), indexing="ij")
        return np.column_stack([gi.ravel(), gj.ravel()])

    @cached_property
    def sight_points(self) -> np.ndarray:
        """Points (2 K, 3) [m]: each cell's centre (clipped to the wall margin) on the floor, then
        at the rim, in the order of :attr:`cells`. A cell is in view when the lines of sight to
        both are clear."""
        xy = self.cell_centres_xy(self.cells)
        return np.vstack(
            [np.column_stack([xy, np.full(len(xy), z)]) for z in (self.inner_min_m[2], self.inner_max_m[2])]
        )

    def cell_centres_xy(self, cells: np.ndarray) -> np.ndarray:
        """The centres (K, 2) [m] of ``cells`` (K, 2), clipped to the wall margin."""
        lo, hi = self.inner_min_m[:2] + WALL_MARGIN_M, self.inner_max_m[:2] - WALL_MARGIN_M
        return np.clip(self.inner_min_m[:2] + CELL_M * (np.asarray(cells).reshape(-1, 2) + 0.5), lo, hi)

    def hidden_cells(self, points_hidden: np.ndarray) -> frozenset[tuple[int, int]]:
        """The cells hidden from the camera, from a mask (2 K,) over :attr:`sight_points`."""
        hidden = np.asarray(points_hidden, dtype=bool).reshape(2, -1).any(axis=0)
        return frozenset(map(tuple, self.cells[hidden].tolist()))


Columns = dict[tuple[int, int], float]  # a height map: cell (i, j) -> top z [m] (base frame)


def column_cells(points_base: np.ndarray, box: BoxInside) -> Columns:
    """The occupied cells of the box's contents in ``points_base`` (N, 3) [m] (the floor's and
    the contents' points: see :meth:`BoxInside.contents_mask`): cells of ``CELL_M`` from the
    inner corner with at least ``MIN_CELL_POINTS`` points more than ``ABOVE_FLOOR_M`` above the
    floor, and more than ``MIN_ABOVE_FRACTION`` of the cell's points, and their heights (base
    frame z: the ``TOP_QUANTILE`` of those points')."""
    p = np.asarray(points_base, dtype=float)
    if len(p) == 0:
        return {}
    ij = np.floor((p[:, :2] - box.inner_min_m[:2]) / CELL_M).astype(np.int64)
    cells, inverse, counts = np.unique(ij, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.ravel()
    above = p[:, 2] - box.inner_min_m[2] > ABOVE_FLOOR_M
    n_above = np.bincount(inverse[above], minlength=len(cells))
    # By cell, the floor's points first, then by height: each cell's points above the floor are
    # the last n_above of its run.
    order = np.lexsort((p[:, 2], above, inverse))
    ends = np.cumsum(counts)
    rank = np.floor(TOP_QUANTILE * (n_above - 1)).astype(np.int64)
    keep = (n_above >= MIN_CELL_POINTS) & (n_above > MIN_ABOVE_FRACTION * counts)
    top = p[order[np.where(keep, ends - n_above + rank, 0)], 2]
    return {(int(i), int(j)): float(z) for (i, j), z in zip(cells[keep], top[keep], strict=True)}


def merge_columns(earlier: Columns, seen: Columns, hidden: frozenset[tuple[int, int]]) -> Columns:
    """The height map after a look that saw ``seen`` with the ``hidden`` cells out of view: the
    look's columns where it could see, and in hidden cells the higher of the earlier and the
    look's (what the arm hides is kept; what was seen of it is never lower than the surface)."""
    merged = {cell: top for cell, top in seen.items() if cell not in hidden}
    for cell in hidden:
        tops = [c[cell] for c in (earlier, seen) if cell in c]
        if tops:
            merged[cell] = max(tops)
    return dict(sorted(merged.items()))


def columns_arrays(columns: Columns, box: BoxInside) -> tuple[np.ndarray, np.ndarray]:
    """A height map's cells as lower corners (K, 2) [m] and tops (K,) [m], in cell order."""
    cells = sorted(columns)
    corners = box.inner_min_m[:2] + CELL_M * np.asarray(cells, dtype=float).reshape(-1, 2)
    return corners, np.array([columns[c] for c in cells], dtype=float)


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


def seen_columns(points_base: np.ndarray, box: BoxInside, *, on_robot: np.ndarray | None = None) -> Columns:
    """The height map of the box's contents seen in one scene cloud (N, 3) [m] (empty: nothing
    stands in the box). ``on_robot`` (N,) marks the points on the robot (its self-filter), left
    out.

    Raises :class:`PerceptionError` for a cloud that is not finite (N, 3) points or shows no
    floor of the box (the camera does not see into it)."""
    p = np.asarray(points_base, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3 or not np.isfinite(p).all():
        raise PerceptionError(f"the scene cloud must be finite points of shape (N, 3), got {p.shape}")
    on_floor = box.between_walls(p) & (np.abs(p[:, 2] - box.inner_min_m[2]) <= ABOVE_FLOOR_M)
    if np.count_nonzero(on_floor) < MIN_CELL_POINTS:
        raise PerceptionError(
            "no point of the box's floor in the frame: the camera does not see into the box"
        )
    contents = box.contents_mask(p)
    if on_robot is not None:
        contents &= ~np.asarray(on_robot, dtype=bool)
    return column_cells(p[contents], box)


def columns_obstacle(columns: Columns, box: BoxInside) -> Obstacle | None:
    """A height map as the obstacle ``in_box`` (one mesh of its columns), None when empty."""
    if not columns:
        return None
    corners, tops = columns_arrays(columns, box)
    return Obstacle(IN_BOX, columns_mesh(corners, tops, float(box.inner_min_m[2])), np.eye(4))


def perceive_box_contents(
    points_base: np.ndarray, box: BoxInside, *, on_robot: np.ndarray | None = None
) -> Obstacle | None:
    """The box's contents seen in one scene cloud (N, 3) [m] as the obstacle ``in_box``, or None
    when nothing stands in the box (:func:`seen_columns`, :func:`columns_obstacle`)."""
    return columns_obstacle(seen_columns(points_base, box, on_robot=on_robot), box)
