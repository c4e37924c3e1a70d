"""One collision world for the robot's motion: the arm and gripper against what the robot knows.

The robot's links are the robot description's collision primitives (Pinocchio
``buildGeomFromUrdf``), with the fingers open (the automatic motions move with an open hand). The
obstacles are the static parts of the robot itself (base, torso, head), the scene's fixtures (the
table and the placing box, whose geometry the experimenter gives in the scene file, as a planning
scene on a real robot holds its furniture) and every *perceived* object, as an upright cylinder
fitted to its completed cloud (:func:`cylinder_from_points`), never the simulator's ground truth.

Every robot-link/obstacle pair is a Pinocchio collision pair, so a query of the whole world runs
in C++ (``pin.computeCollisions`` / ``pin.computeDistances``), with ``clearance_m`` as coal's
security margin: a configuration is in collision when any pair is closer than the clearance.
A pair can be switched off by obstacle name (the target while the fingers go round it).
"""

from __future__ import annotations

from dataclasses import dataclass

import coal
import numpy as np
import pinocchio as pin

from sharedgrasp.errors import InputError, PerceptionError
from sharedgrasp.kinematics.model import ARM_JOINTS, FINGER_JOINTS, ArmModel

# Links rigidly attached to the base: never moved by the arm, obstacles for it.
ROBOT_FIXED_LINKS = ("base_link", "torso_fixed_link", "torso_lift_link", "head_1_link", "head_2_link")
# The first two arm links sit on the torso by design (their primitives touch it at every
# configuration); they cannot reach anything else the checker knows of.
_TORSO_ADJACENT = ("arm_1_link", "arm_2_link")
FINGER_OPEN_M = 0.045  # each finger at full opening (the robot description's upper limit) [m]


def collision_manager(model: pin.Model, geom_model: pin.GeometryModel, data: pin.GeometryData):
    """The broad phase of every yes/no query of the world: coal's naive manager (each active
    pair's bounding volumes, then its narrow phase). With the world's ~110 pairs it beats the
    dynamic AABB tree, whose per-query update of every volume costs more than it prunes:
    ``benchmarks/bench_motion.py::test_broad_phase_managers`` measured 9.9 us against 24.1 us
    per query on the same configurations, with the same answers. Every check is compared with
    all pairs' distances in ``tests/test_motion.py``."""
    return pin.BroadPhaseManager_NaiveCollisionManager(model, geom_model, data)


@dataclass(frozen=True)
class Obstacle:
    """A named obstacle: a coal primitive at ``T_base_obstacle`` (4x4) in the robot base frame."""

    name: str
    geometry: coal.CollisionGeometry
    T_base_obstacle: np.ndarray

    @staticmethod
    def box(name: str, size_m, center_base_m, R_base=None) -> Obstacle:
        T = np.eye(4)
        T[:3, 3] = center_base_m
        if R_base is not None:
            T[:3, :3] = R_base
        return Obstacle(name, coal.Box(*np.asarray(size_m, dtype=float)), T)

    @staticmethod
    def cylinder(name: str, radius_m: float, height_m: float, T_base_bottom: np.ndarray) -> Obstacle:
        """An upright cylinder standing on its bottom face at ``T_base_bottom`` (z along the axis)."""
        T = np.asarray(T_base_bottom, dtype=float).copy()
        T[:3, 3] += 0.5 * height_m * T[:3, 2]  # coal's cylinder is centred
        return Obstacle(name, coal.Cylinder(float(radius_m), float(height_m)), T)


def cylinder_from_points(
    name: str, points_base: np.ndarray, T_base_object: np.ndarray | None = None, *, pad_m: float = 0.0
) -> Obstacle:
    """An upright cylinder bounding an object's points (N, 3) [m].

    With ``T_base_object`` (a matched template's pose: origin at the base centre, z along the
    axis) the cylinder shares its axis; without one (an unmatched cluster) the axis is vertical
    through the points' horizontal centroid. Radius and height bound every point, plus ``pad_m``.
    """
    pts = np.asarray(points_base, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 3 or not np.isfinite(pts).all():
        raise PerceptionError(
            f"{name}: an obstacle needs at least 3 finite points of shape (N, 3), got {pts.shape}"
        )
    if T_base_object is None:
        T = np.eye(4)
        T[:3, 3] = [*pts[:, :2].mean(axis=0), pts[:, 2].min()]
    else:
        T = np.asarray(T_base_object, dtype=float).copy()
    local = (pts - T[:3, 3]) @ T[:3, :3]  # points in the object frame
    radius = float(np.max(np.linalg.norm(local[:, :2], axis=1))) + pad_m
    z_lo, z_hi = float(min(local[:, 2].min(), 0.0)), float(local[:, 2].max()) + pad_m
    T[:3, 3] += z_lo * T[:3, 2]
    return Obstacle.cylinder(name, max(radius, 1e-3), max(z_hi - z_lo, 1e-3), T)


def _open_hand_model(arm: ArmModel) -> tuple[pin.Model, pin.GeometryModel]:
    """The 7-joint arm with the fingers locked open, and its collision geometry."""
    full = arm.full_model
    geom = pin.buildGeomFromUrdf(full, str(arm.urdf_path), pin.GeometryType.COLLISION)
    q_ref = pin.neutral(full)
    for name in FINGER_JOINTS:
        q_ref[full.idx_qs[full.getJointId(name)]] = FINGER_OPEN_M
    lock = [full.getJointId(n) for n in full.names[1:] if n not in ARM_JOINTS]
    model, geom_model = pin.buildReducedModel(full, geom, lock, q_ref)
    return model, geom_model


@dataclass(frozen=True)
class Proximity:
    """The nearest robot-link/obstacle pair of a configuration."""

    distance_m: float  # signed: negative when the primitives overlap
    link: str
    obstacle: str


class CollisionWorld:
    """The arm (fingers open) against obstacles, queried per configuration in C++.

    Parameters
    ----------
    arm : the arm model; its robot description gives the link primitives.
    obstacles : the scene's obstacles (fixtures and perceived objects); the robot's own fixed
        links are added to them.
    clearance_m : the minimum distance every pair must keep [m] (coal's security margin).
    """

    def __init__(self, arm: ArmModel, obstacles: list[Obstacle] = (), *, clearance_m: float = 0.01):
        if not (np.isfinite(clearance_m) and clearance_m >= 0.0):
            raise InputError(f"clearance_m must be a non-negative distance [m], got {clearance_m!r}")
        self.arm = arm
        self.clearance_m = float(clearance_m)
        self.model, base_geom = _open_hand_model(arm)
        self.data = self.model.createData()
        self._base_geom = base_geom
        self._disabled: set[str] = set()
        self._attached: dict[str, np.ndarray] = {}  # obstacle name -> its pose in the last arm joint's frame
        self._carried: str | None = None  # the attached obstacle the hand holds until put_down
        self.set_obstacles(list(obstacles))

    # -- building -------------------------------------------------------------------------------
    def set_obstacles(self, obstacles: list[Obstacle]) -> None:
        """Replace the scene's obstacles (e.g. after perception updated); names must be unique."""
        names = [o.name for o in obstacles]
        if len(set(names)) != len(names):
            raise InputError(f"obstacle names must be unique, got {names}")
        self._attached = {k: v for k, v in self._attached.items() if k in names}
        if self._carried not in self._attached:
            self._carried = None
        last_joint = self.model.getJointId(ARM_JOINTS[-1])
        geom = pin.GeometryModel()
        first_arm_joint = self.model.getJointId(ARM_JOINTS[0])
        moving, fixed = [], []
        for g in self._base_geom.geometryObjects:
            link = g.name.rsplit("_", 1)[0]
            if g.parentJoint >= first_arm_joint:
                moving.append(geom.addGeometryObject(g))
            elif link in ROBOT_FIXED_LINKS:
                fixed.append((link, geom.addGeometryObject(g)))
        scene, held = [], []
        for o in obstacles:
            if o.name in self._attached:  # carried by the hand: moves with the last arm joint
                T = self._attached[o.name]
                parent = last_joint
            else:
                T, parent = np.asarray(o.T_base_obstacle, dtype=float), 0
            placement = pin.SE3(T[:3, :3], T[:3, 3])
            obj = pin.GeometryObject(o.name, parent, placement, o.geometry)
            (held if parent else scene).append((o.name, geom.addGeometryObject(obj)))
        self._pair_obstacle: list[str] = []
        self._pair_link: list[str] = []
        for i in moving:
            link = geom.geometryObjects[i].name.rsplit("_", 1)[0]
            for name, j in [*fixed, *scene]:
                if link in _TORSO_ADJACENT and name in ROBOT_FIXED_LINKS:
                    continue
                geom.addCollisionPair(pin.CollisionPair(i, j))
                self._pair_obstacle.append(name)
                self._pair_link.append(link)
        for held_name, i in held:  # the held object against everything but the hand holding it
            for name, j in [*fixed, *scene]:
                geom.addCollisionPair(pin.CollisionPair(i, j))
                self._pair_obstacle.append(name)
                self._pair_link.append(held_name)
        self.geom_model = geom
        self.geom_data = geom.createData()  # pairs closer than the clearance collide
        for req in self.geom_data.collisionRequests:
            req.security_margin = self.clearance_m
        self._contact_data = geom.createData()  # only overlapping pairs collide
        self._managers = {
            True: collision_manager(self.model, geom, self.geom_data),
            False: collision_manager(self.model, geom, self._contact_data),
        }
        self.obstacles = {o.name: o for o in obstacles}
        self._pair_obstacle_arr = np.array(self._pair_obstacle)
        self._apply_enabled()

    def obstacles_list(self) -> list[Obstacle]:
        """The scene's obstacles (the robot's own fixed links aside)."""
        return list(self.obstacles.values())

    def replace_obstacle(self, obstacle: Obstacle) -> None:
        """Put ``obstacle`` in place of the one of the same name (or add it)."""
        self.set_obstacles([*(o for o in self.obstacles.values() if o.name != obstacle.name), obstacle])

    def remove_obstacle(self, name: str) -> None:
        """Take an obstacle out (e.g. an object carried away into the box)."""
        self.set_obstacles([o for o in self.obstacles.values() if o.name != name])

    def attach(self, name: str, q: np.ndarray) -> None:
        """Let the hand carry obstacle ``name`` from configuration ``q`` (7,) on (a grasped object):
        it then moves with the last arm joint and is checked against every other obstacle."""
        if name not in self.obstacles:
            raise InputError(f"no obstacle {name!r} to attach; the world has {sorted(self.obstacles)}")
        self._attached[name] = np.linalg.inv(self._last_joint_pose(q)) @ self.obstacles[name].T_base_obstacle
        self.set_obstacles(list(self.obstacles.values()))

    def detach_all(self) -> None:
        """Put every obstacle attached for a check back where it was when it was attached (the
        one the hand carries, :meth:`carry`, stays in the hand)."""
        self._attached = {k: v for k, v in self._attached.items() if k == self._carried}
        self.set_obstacles(list(self.obstacles.values()))

    @property
    def carried(self) -> str | None:
        """The obstacle the hand carries (:meth:`carry`), or None."""
        return self._carried

    def carry(self, obstacle: Obstacle, q: np.ndarray) -> None:
        """The hand holds ``obstacle`` (where it is at configuration ``q`` (7,)) until
        :meth:`put_down`: it moves with the last arm joint, is checked against every other
        obstacle and is not one for the arm's links. Unlike :meth:`attach`, it stays attached
        through :meth:`detach_all`."""
        if self._carried is not None and self._carried != obstacle.name:
            raise InputError(
                f"the hand already carries {self._carried!r}; put it down before carrying {obstacle.name!r}"
            )
        self.replace_obstacle(obstacle)
        self.attach(obstacle.name, q)
        self._carried = obstacle.name

    def carried_pose(self, q: np.ndarray) -> np.ndarray:
        """The carried obstacle's pose (4, 4) in the base frame at configuration ``q`` (7,)."""
        if self._carried is None:
            raise InputError("the hand carries nothing")
        return self._last_joint_pose(q) @ self._attached[self._carried]

    def _last_joint_pose(self, q: np.ndarray) -> np.ndarray:
        """The last arm joint's frame (4, 4) in the base frame at ``q`` (7,), which carries
        attached obstacles."""
        pin.forwardKinematics(self.model, self.data, self.arm.check_q(q))
        return self.data.oMi[self.model.getJointId(ARM_JOINTS[-1])].homogeneous

    def put_down(self) -> None:
        """The hand lets go of what it carries: it leaves the world (where it lands is not known)."""
        if self._carried is None:
            raise InputError("the hand carries nothing to put down")
        name, self._carried = self._carried, None
        self._attached.pop(name, None)
        self.set_obstacles([o for o in self.obstacles.values() if o.name != name])

    def disable(self, *names: str) -> None:
        """Switch off every pair with these obstacles (e.g. the target during the final approach)."""
        self._disabled |= set(names)
        self._apply_enabled()

    def enable_all(self) -> None:
        self._disabled.clear()
        self._apply_enabled()

    def _apply_enabled(self) -> None:
        for k, (link, name) in enumerate(zip(self._pair_link, self._pair_obstacle, strict=True)):
            for data in (self.geom_data, self._contact_data):
                if name in self._disabled or link in self._disabled:
                    data.deactivateCollisionPair(k)
                else:
                    data.activateCollisionPair(k)

    # -- queries --------------------------------------------------------------------------------
    def in_collision(self, q: np.ndarray, *, with_clearance: bool = True) -> bool:
        """Whether any enabled pair at ``q`` (7,) [rad] is closer than the clearance (or, with
        ``with_clearance=False``, overlaps). Broad phase: coal's dynamic AABB tree."""
        q = self.arm.check_q(q)
        return bool(pin.computeCollisions(self.model, self.data, self._managers[with_clearance], q, True))

    def contact_check(self, *, ignore: tuple[str, ...] = (), validate: bool = True):
        """A check ``touches(q) -> bool``: whether any enabled pair but those with the obstacles
        ``ignore`` overlaps at ``q`` (no clearance). Its own geometry data: the world's pairs are
        left as they are (``validate`` as for :meth:`checker`)."""
        return self.checker(ignore=ignore, clearance_m=0.0, validate=validate)

    def checker(
        self,
        *,
        ignore: tuple[str, ...] = (),
        touch_only: tuple[str, ...] = (),
        clearance_m=None,
        validate: bool = True,
    ):
        """A check ``collides(q) -> bool`` with its own geometry data (the world's pairs are left
        as they are): pairs with the obstacles ``ignore`` are off, pairs with ``touch_only`` collide
        only when they overlap, every other enabled pair when closer than ``clearance_m`` (the
        world's clearance by default). ``validate=False`` skips the check of ``q``'s shape and
        values, for a planner's inner loop whose states are float arrays (7,) within the bounds."""
        margin = self.clearance_m if clearance_m is None else float(clearance_m)
        data = self.pair_data(ignore=ignore, touch_only=touch_only, margin_m=margin)
        manager = collision_manager(self.model, self.geom_model, data)
        model, kin, check_q = self.model, self.model.createData(), self.arm.check_q

        def collides(q: np.ndarray) -> bool:
            return bool(pin.computeCollisions(model, kin, manager, check_q(q), True))

        def collides_unvalidated(q: np.ndarray) -> bool:
            return pin.computeCollisions(model, kin, manager, q, True)

        check = collides if validate else collides_unvalidated
        # The manager points into the geometry model and data: the check keeps them alive (the
        # world itself may go first).
        check.geometry = (self.geom_model, data)
        return check

    def pair_data(
        self, *, ignore: tuple[str, ...] = (), touch_only: tuple[str, ...] = (), margin_m: float = 0.0
    ) -> pin.GeometryData:
        """Geometry data of the world's pairs: the world's disabled ones and those with ``ignore``
        switched off, those with ``touch_only`` at no margin, every other at ``margin_m`` [m]."""
        data = self.geom_model.createData()
        off_names, touch = self._disabled | set(ignore), set(touch_only)
        for k, (link, name) in enumerate(zip(self._pair_link, self._pair_obstacle, strict=True)):
            (data.deactivateCollisionPair if {name, link} & off_names else data.activateCollisionPair)(k)
            data.collisionRequests[k].security_margin = 0.0 if {name, link} & touch else margin_m
        return data

    def distance_to(self, name: str):
        """A query ``distance(q) -> float``: the smallest distance [m] between the robot and the
        obstacle ``name`` at ``q`` (negative: overlap), with its own geometry data."""
        if name not in self.obstacles:
            raise InputError(f"no obstacle {name!r}; the world has {sorted(self.obstacles)}")
        data = self.pair_data(ignore=tuple(set(self._pair_obstacle) - {name}))
        model, kin, geom_model, n_pairs = (
            self.model,
            self.model.createData(),
            self.geom_model,
            len(self._pair_obstacle),
        )

        def distance(q: np.ndarray) -> float:
            k = int(pin.computeDistances(model, kin, geom_model, data, self.arm.check_q(q)))
            return float(data.distanceResults[k].min_distance) if k < n_pairs else float("inf")

        return distance

    def pair_name(self, k: int) -> str:
        """``"link/obstacle"`` of pair ``k``."""
        return f"{self._pair_link[k]}/{self._pair_obstacle[k]}"

    def proximity(self, q: np.ndarray) -> Proximity:
        """The nearest enabled pair at ``q`` (7,) [rad] and its distance [m]."""
        q = self.arm.check_q(q)
        k = int(pin.computeDistances(self.model, self.data, self.geom_model, self.geom_data, q))
        if k >= len(self._pair_obstacle):
            return Proximity(float("inf"), "", "")
        d = float(self.geom_data.distanceResults[k].min_distance)
        return Proximity(d, self._pair_link[k], self._pair_obstacle[k])

    def segment_free(
        self, q_a: np.ndarray, q_b: np.ndarray, resolution_rad: float = 0.02, *, valid=None
    ) -> bool:
        """Whether the straight joint line from ``q_a`` to ``q_b`` keeps the clearance, checked at
        every ``resolution_rad`` of the largest joint motion (ends included); ``valid(q)`` replaces
        the check if given."""
        q_a, q_b = np.asarray(q_a, dtype=float), np.asarray(q_b, dtype=float)
        valid = valid or (lambda q: not self.in_collision(q))
        n = max(1, int(np.ceil(np.max(np.abs(q_b - q_a)) / resolution_rad)))
        return all(valid(q_a + (q_b - q_a) * (k / n)) for k in range(n + 1))
