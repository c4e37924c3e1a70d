"""What the operator sees when it puts a held object down: the gap under it and its motion.

A person places an object by lowering it onto the surface and letting go once it is still; the
simulated operator lowers the held object to :attr:`OperatorParams.release_gap_m` above the box
floor or the objects already in it and opens the gripper only when the object is seen still
(see ``docs/operator.md``, "Placing"). :class:`PlaceView` is what the view shows of it;
:func:`place_view_in_scene` reads one from a simulated scene (the ground truth; the operator adds
its own perception error and the video latency).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pybullet as p

from sharedgrasp.control.placing import BoxPlacer, PlacedObject
from sharedgrasp.errors import InputError

# An object whose centroid lies farther than this from the end-effector is not the held one.
MAX_HOLD_DISTANCE_M = 0.15
# How far above the rim and the box's contents a person carries an object across the box [m].
CLEAR_ABOVE_M = 0.02


@dataclass(frozen=True)
class PlaceView:
    """The held object as the view shows it at one instant.

    Attributes
    ----------
    gap_m : float
        Height of the held object's lowest point above the surface under it (the box floor or the
        top of an object already in the box, the table outside the box) [m]; negative when it
        presses into it.
    speed_m_s : float
        Speed of the held object [m/s].
    to_box_centre_m : (2,) array or None
        Horizontal offset from the held object's centre to the middle of the box [m] (base x, y),
        when the object is not over the box's inside (hanging over a wall or beside the box);
        None when it is over the inside.
    to_free_spot_m : (2,) array or None
        Where the held object's footprint crosses a wall of the box or an object already in it
        (it can catch on the rim or on that object): the horizontal offset from its centre to
        the middle of the largest free space on the box floor [m]. None where it hangs over
        free floor.
    rise_to_clear_m : float
        How far the held object's lowest point must rise to pass 2 cm above the box's rim and
        above every object in the box [m] (0 when it already does).
    over_object : bool
        Whether the surface under it (``gap_m``) is the top of another object and its centre is
        over that object's footprint (its bounding box in x-y): let go, it would stand on it.
    """

    gap_m: float
    speed_m_s: float
    to_box_centre_m: np.ndarray | None = None
    to_free_spot_m: np.ndarray | None = None
    rise_to_clear_m: float = 0.0
    over_object: bool = False

    def __post_init__(self) -> None:
        if not (math.isfinite(self.rise_to_clear_m) and self.rise_to_clear_m >= 0):
            raise InputError(
                f"PlaceView.rise_to_clear_m must be finite and >= 0, got {self.rise_to_clear_m!r}"
            )
        if not (math.isfinite(self.gap_m) and math.isfinite(self.speed_m_s) and self.speed_m_s >= 0):
            raise InputError(
                f"PlaceView needs a finite gap_m and a finite speed_m_s >= 0, got {self.gap_m!r}, {self.speed_m_s!r}"
            )
        for name in ("to_box_centre_m", "to_free_spot_m"):
            value = getattr(self, name)
            if value is None:
                continue
            offset = np.asarray(value, dtype=float)
            if offset.shape != (2,) or not np.all(np.isfinite(offset)):
                raise InputError(f"PlaceView.{name} must be None or a finite (2,) offset [m], got {value!r}")
            object.__setattr__(self, name, offset)

    @property
    def over_box(self) -> bool:
        """Whether the held object is over the inside of the box."""
        return self.to_box_centre_m is None


def _aabb(body_id: int, client: int) -> tuple[np.ndarray, np.ndarray]:
    lo, hi = p.getAABB(body_id, physicsClientId=client)
    return np.asarray(lo), np.asarray(hi)


def place_view_in_scene(scene, p_base_ee: np.ndarray) -> PlaceView | None:
    """The held object's gap and speed in a :class:`~sharedgrasp.sim.scene.Scene`.

    The held object is the one whose centroid is nearest the end-effector position
    ``p_base_ee`` (within :data:`MAX_HOLD_DISTANCE_M`); None when there is none. The surface
    under it is the highest of: the box floor (the table top outside the box footprint) and
    the top of every other object whose bounding box overlaps the held one's in x-y. Outside
    the box's inside the view also shows which way the middle of the box is; where the held
    object's footprint crosses a wall or an object in the box, it shows where the largest free
    space on the box floor is (:meth:`BoxPlacer.roomiest_spot` around the objects in the box).
    """
    p_ee = np.asarray(p_base_ee, dtype=float)
    if p_ee.shape != (3,) or not np.all(np.isfinite(p_ee)):
        raise InputError(f"p_base_ee must be a finite vector of shape (3,), got {p_base_ee!r}")
    if not scene.objects:
        return None
    distances = {oid: float(np.linalg.norm(scene.object_centroid(oid) - p_ee)) for oid in scene.objects}
    held = min(distances, key=distances.get)
    if distances[held] > MAX_HOLD_DISTANCE_M:
        return None
    bottom_z = _height_span_m(scene, held)[0]
    lo, hi = _aabb(scene.objects[held].body_id, scene.client)
    centre_xy = (lo[:2] + hi[:2]) / 2
    box = scene.box
    over_box = box.above_inside(centre_xy)
    support_z = float(box.inner_min_m[2]) if over_box else float(scene.table.top_height_m)
    in_box, on_object = [], False
    for oid, obj in scene.objects.items():
        if oid == held:
            continue
        o_lo, o_hi = _aabb(obj.body_id, scene.client)
        o_xy = (o_lo[:2] + o_hi[:2]) / 2
        if box.above_inside(o_xy):
            in_box.append(PlacedObject(o_xy, float(np.max(o_hi[:2] - o_lo[:2])) / 2, float(o_hi[2])))
        overlaps = bool(np.all(o_lo[:2] < hi[:2]) and np.all(lo[:2] < o_hi[:2]))
        o_top_z = _height_span_m(scene, oid)[1]
        if overlaps and o_top_z <= bottom_z + 0.02 and o_top_z > support_z:  # under it, not beside it
            # It would stand on that object with its centre over the object's footprint.
            support_z = o_top_z
            on_object = bool(np.all(o_lo[:2] <= centre_xy) and np.all(centre_xy <= o_hi[:2]))
    to_centre = None if over_box else (box.inner_min_m[:2] + box.inner_max_m[:2]) / 2 - centre_xy
    radius_m = float(scene.objects[held].model.profile.radius_m)
    floor = BoxPlacer(box.inner_min_m, box.inner_max_m)
    # The footprint: the bounding box in x-y (a tilted object's too) against the walls, the
    # object's radius against the others.
    half_m = float(np.max(hi[:2] - lo[:2])) / 2
    to_free = None
    if (
        floor.footprint_gap(centre_xy, half_m, []) < 0.0
        or floor.footprint_gap(centre_xy, radius_m, in_box) < 0.0
    ):
        to_free = floor.roomiest_spot(radius_m, in_box)[0] - centre_xy
    highest_z = max([float(box.inner_max_m[2]), *(o.top_z_m for o in in_box)])
    rise_m = max(0.0, highest_z + CLEAR_ABOVE_M - bottom_z)
    return PlaceView(bottom_z - support_z, scene.object_speed(held), to_centre, to_free, rise_m, on_object)


def _height_span_m(scene, object_id: str) -> tuple[float, float]:
    """Lowest and highest z of a bottle-shaped object [m]: its axis from the bottom centre (the
    object frame's origin) over its height, widened by the body radius across a tilted axis
    (exact for the body cylinder; pybullet's bounding boxes add a collision margin)."""
    profile = scene.objects[object_id].model.profile  # a bottle profile or a mesh extent
    z0 = float(scene.object_pose(object_id)[2, 3])
    a_z = float(scene.object_axis(object_id)[2])
    z1 = z0 + profile.height_m * a_z
    spread = profile.radius_m * math.sqrt(max(0.0, 1.0 - a_z * a_z))
    return min(z0, z1) - spread, max(z0, z1) + spread
