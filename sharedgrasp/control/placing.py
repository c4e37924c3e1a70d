"""Placing assistance: where in the box the robot puts the held object down (beyond the paper).

In the paper the operator lets go over the box and the object drops: a bottle released 6 cm above
the rim falls 20-30 cm, and can bounce out or knock over what is already there. With placing
assistance the release is the robot's: :class:`BoxPlacer` finds the free spot of the box floor
nearest to where the object is (its footprint clear of the walls and of every object placed
before), and the pose that holds the object's lowest point just above what supports it there (the
floor; on a full box, the top of what it would stand on). The controller lowers the object
there, opens and moves up (:class:`~sharedgrasp.control.shared_control.SharedController`).

What is in the box is what the robot itself put there (its own placements, not a perception of
the box), which is what the box holds in a task where only the robot places.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sharedgrasp.errors import InputError


@dataclass(frozen=True)
class PlacedObject:
    """An object put down in the box: its footprint centre (2,) [m], radius [m] and top height [m]."""

    xy_m: np.ndarray
    radius_m: float
    top_z_m: float


class BoxPlacer:
    """Release poses over an axis-aligned box.

    Parameters
    ----------
    inner_min_m, inner_max_m : (3,) the box's inner corners: x, y between the walls [m], z of
        the floor's top and of the walls' top [m].
    clearance_m : the object's lowest point is released this far above its support [m].
    wall_margin_m : gap kept between the object's footprint and the walls or other objects [m].
    grid_m : spacing of the candidate spots on the floor [m].
    """

    def __init__(
        self,
        inner_min_m,
        inner_max_m,
        *,
        clearance_m: float = 0.01,
        wall_margin_m: float = 0.01,
        grid_m: float = 0.01,
    ):
        self.lo = np.asarray(inner_min_m, dtype=float).reshape(3)
        self.hi = np.asarray(inner_max_m, dtype=float).reshape(3)
        if not (np.all(np.isfinite(self.lo)) and np.all(np.isfinite(self.hi)) and np.all(self.hi > self.lo)):
            raise InputError(
                f"the box's inner corners must be finite with max > min, got {self.lo}, {self.hi}"
            )
        for name, value in (
            ("clearance_m", clearance_m),
            ("wall_margin_m", wall_margin_m),
            ("grid_m", grid_m),
        ):
            if not (np.isfinite(value) and value >= 0.0) or (name == "grid_m" and value <= 0.0):
                raise InputError(f"{name} must be a non-negative number (grid_m positive), got {value!r}")
        self.clearance_m, self.wall_margin_m, self.grid_m = clearance_m, wall_margin_m, grid_m
        self.placed: list[PlacedObject] = []

    def over_box(self, xy_m: np.ndarray, radius_m: float) -> bool:
        """Whether a footprint of ``radius_m`` at ``xy_m`` lies within the walls."""
        xy = np.asarray(xy_m, dtype=float)
        return bool(np.all(xy - radius_m >= self.lo[:2]) and np.all(xy + radius_m <= self.hi[:2]))

    def free_spot(self, xy_m: np.ndarray, radius_m: float) -> tuple[np.ndarray, float]:
        """The spot nearest ``xy_m`` where the footprint fits on the floor clear of the walls and
        of the placed objects, and the height of its support [m]; on a full box, the nearest spot
        within the walls and the top of what it overlaps."""
        r = float(radius_m) + self.wall_margin_m
        lo, hi = self.lo[:2] + r, self.hi[:2] - r
        if np.any(hi < lo):
            raise InputError(
                f"an object of radius {radius_m:.3f} m does not fit in the box ({self.hi[:2] - self.lo[:2]} m inside)"
            )
        axes = [np.arange(lo[i], hi[i] + 1e-9, self.grid_m) for i in range(2)]
        spots = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 2)
        order = np.argsort(np.linalg.norm(spots - np.asarray(xy_m, dtype=float), axis=1))
        spots = spots[order]
        if not self.placed:
            return spots[0], float(self.lo[2])
        centres = np.array([p.xy_m for p in self.placed])
        radii = np.array([p.radius_m for p in self.placed])
        gap = np.linalg.norm(spots[:, None, :] - centres[None], axis=2) - radii[None] - r
        free = np.all(gap >= 0.0, axis=1)
        if free.any():
            return spots[int(np.argmax(free))], float(self.lo[2])
        overlaps = gap[0] < 0.0
        return spots[0], float(max(p.top_z_m for p, o in zip(self.placed, overlaps, strict=True) if o))

    def footprint_gap(self, xy_m: np.ndarray, radius_m: float, occupied: list[PlacedObject]) -> np.ndarray:
        """The gap [m] from footprints of ``radius_m`` at ``xy_m`` (..., 2) to the nearest wall or
        ``occupied`` footprint, shape (...); negative where it crosses one."""
        xy = np.asarray(xy_m, dtype=float)
        gap = np.minimum(xy - self.lo[:2], self.hi[:2] - xy).min(axis=-1) - float(radius_m)
        for o in occupied:
            gap = np.minimum(gap, np.linalg.norm(xy - o.xy_m, axis=-1) - o.radius_m - float(radius_m))
        return gap

    def roomiest_spot(
        self, radius_m: float, occupied: list[PlacedObject] | None = None
    ) -> tuple[np.ndarray, float]:
        """The floor spot whose footprint of ``radius_m`` keeps the largest gap to the walls and to
        the ``occupied`` footprints (default: the placed objects), and that gap [m]: the middle of
        an empty box, else the middle of its largest free space. Negative gap: nothing fits."""
        occupied = self.placed if occupied is None else occupied
        axes = [np.arange(self.lo[i], self.hi[i] + 1e-9, self.grid_m) for i in range(2)]
        spots = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 2)
        gap = self.footprint_gap(spots, radius_m, occupied)
        best = int(np.argmax(gap))
        return spots[best], float(gap[best])

    def release_pose(
        self, T_base_ee: np.ndarray, T_ee_object: np.ndarray, radius_m: float, height_m: float
    ) -> np.ndarray | None:
        """The end-effector pose to let go at, or None when the object is not over the box.

        ``T_ee_object`` (4x4) is the held object's frame in the hand (origin at its centre, z
        along its axis), ``radius_m`` and ``height_m`` its cylinder. The pose keeps the hand's
        orientation and moves it so the object stands over the free spot with its lowest point
        ``clearance_m`` above the support; it never raises the object. The spot is then taken.
        """
        T_base_object = np.asarray(T_base_ee, dtype=float) @ np.asarray(T_ee_object, dtype=float)
        axis = T_base_object[:3, 2]
        p_bottom = T_base_object[:3, 3] - 0.5 * height_m * axis * np.sign(axis[2] or 1.0)
        if not self.over_box(p_bottom[:2], radius_m):
            return None
        lowest_z = p_bottom[2] - radius_m * float(np.sqrt(max(0.0, 1.0 - axis[2] ** 2)))
        spot, support_z = self.free_spot(p_bottom[:2], radius_m)
        T = np.asarray(T_base_ee, dtype=float).copy()
        T[:2, 3] += spot - p_bottom[:2]
        T[2, 3] += min(0.0, support_z + self.clearance_m - lowest_z)
        self.placed.append(
            PlacedObject(spot, float(radius_m), support_z + self.clearance_m + float(height_m))
        )
        return T
