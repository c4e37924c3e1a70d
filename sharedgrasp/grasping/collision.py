"""Collision checks with coal: the hand against the object cloud and the table, the arm against the table.

The hand is the palm and the two open finger pads of :class:`~sharedgrasp.grasping.gripper.GripperGeometry`
at full opening (the pose the hand is in while it approaches). The object is a coal ``OcTree``
built from its points (observed and, for raw clouds, the modelled unseen shadow). The table is
a coal ``Box`` whose top face is the support surface. The arm is the collision geometry of the
URDF's arm and gripper links (Pinocchio ``buildGeomFromUrdf``), posed at a joint solution.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import coal
import numpy as np
import pinocchio as pin

from sharedgrasp.errors import InputError
from sharedgrasp.grasping.gripper import Box, GripperGeometry
from sharedgrasp.kinematics.model import ARM_JOINTS, ArmModel

# Within this of touching, the C++ cell check leaves a box and a cell to coal [m]: ten times the
# tolerance coal's GJK solves box pairs to (1e-6 m), far above the rounding of the cells' bounds.
CELL_MARGIN_M = 1e-5


@dataclass(frozen=True)
class TableBox:
    """A table top: horizontal box with its top face at ``top_z`` [m], centred at ``center_xy`` [m].

    size_xy : (length along x, width along y) [m]; thickness [m].
    """

    top_z: float
    center_xy: tuple[float, float]
    size_xy: tuple[float, float] = (0.6, 0.6)
    thickness: float = 0.04

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper corners (3,) [m] of the box."""
        half = 0.5 * np.array([self.size_xy[0], self.size_xy[1], self.thickness])
        center = np.array([self.center_xy[0], self.center_xy[1], self.top_z - half[2]])
        return center - half, center + half

    def geometry(self) -> tuple[coal.Box, coal.Transform3s]:
        box = coal.Box(self.size_xy[0], self.size_xy[1], self.thickness)
        lower, upper = self.bounds()
        return box, coal.Transform3s(np.eye(3), 0.5 * (lower + upper))


@dataclass
class HandVerdict:
    """Per-candidate collision flags, shape (K,) bool each."""

    object_hit: np.ndarray
    table_hit: np.ndarray


def _check_poses(T: np.ndarray) -> np.ndarray:
    T = np.asarray(T, dtype=float)
    if T.ndim != 3 or T.shape[1:] != (4, 4):
        raise InputError(f"poses must be (K, 4, 4), got {T.shape}")
    bad = ~np.all(np.isfinite(T.reshape(len(T), 16)), axis=1)
    if bad.any():
        raise InputError(
            f"{int(bad.sum())} of {len(T)} poses have non-finite entries (first: index {int(np.argmax(bad))})"
        )
    return T


class HandCollisionChecker:
    """coal check of the open hand (palm, two pads) at each grasp pose.

    The object check runs in C++ (``cpp/hands.h``, ``hand_cell_verdicts``): each box against
    the octree's occupied cells on the separating axes. Only a hand it cannot settle (a box
    within :data:`CELL_MARGIN_M` of touching a cell and none overlapping one by more) goes to
    coal, box by box against the octree, so the verdicts are coal's.

    Parameters
    ----------
    gripper : the hand geometry; boxes are taken at ``gripper.max_opening``.
    octree_resolution_m : leaf size of the object octree [m].
    threads : OpenMP threads of the C++ check (0: all cores); any count gives the same verdicts.
    """

    def __init__(self, gripper: GripperGeometry, octree_resolution_m: float = 0.003, threads: int = 0):
        self.gripper = gripper
        self.resolution = octree_resolution_m
        self.threads = int(threads)
        self.boxes: list[tuple[str, Box]] = gripper.boxes(gripper.max_opening)
        self._coal_boxes = [coal.Box(*(2.0 * b.half)) for _, b in self.boxes]
        # Corners of every box in the grasp frame, shape (8 * nboxes, 3): an exact AABB pre-filter.
        signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=float)
        self._corners = np.vstack([b.center + signs * b.half for _, b in self.boxes])
        # Box centres and half extents (B, 3) in the grasp frame, for the C++ cell check.
        self._centers = np.array([b.center for _, b in self.boxes], dtype=float)
        self._halves = np.array([b.half for _, b in self.boxes], dtype=float)

    def _cell_verdicts(self, T: np.ndarray, points_base: np.ndarray) -> np.ndarray:
        """Per hand (K,) int8: 1 a box overlaps an occupied octree cell of ``points_base`` by more
        than :data:`CELL_MARGIN_M`, 0 every box is farther than that from every cell, -1 neither."""
        from sharedgrasp import _core

        try:
            return _core._hand_cell_verdicts(
                np.ascontiguousarray(points_base, dtype=float), np.ascontiguousarray(T, dtype=float),
                self._centers, self._halves, float(self.resolution), CELL_MARGIN_M, self.threads,
            )  # fmt: skip
        except ValueError as exc:
            raise InputError(str(exc)) from None

    def _box_transforms(self, T_base_grasp: np.ndarray) -> list[coal.Transform3s]:
        """The coal placements of the hand's boxes at one grasp pose (4, 4)."""
        R, p = T_base_grasp[:3, :3], T_base_grasp[:3, 3]
        return [coal.Transform3s(R, p + R @ b.center) for _, b in self.boxes]

    def check(
        self, T_base_grasp: np.ndarray, points_base: np.ndarray, *, table_top_z: float | None = None,
        table: TableBox | None = None,
    ) -> HandVerdict:  # fmt: skip
        """Flags for hands at ``T_base_grasp`` (K, 4, 4) against the cloud (N, 3) and the table.

        The table is ``table`` or, if only ``table_top_z`` [m] is given, a table top under the
        cloud's centroid.
        """
        T = _check_poses(T_base_grasp)
        K = len(T)
        object_hit = np.zeros(K, dtype=bool)
        table_hit = np.zeros(K, dtype=bool)
        if K == 0:
            return HandVerdict(object_hit, table_hit)
        pts = np.asarray(points_base, dtype=float)
        req = coal.CollisionRequest()
        res = coal.CollisionResult()
        # The boxes' placements only for the hands coal is asked about (built once each).
        tfs: dict[int, list[coal.Transform3s]] = {}

        def placed(k: int) -> list[coal.Transform3s]:
            if k not in tfs:
                tfs[k] = self._box_transforms(T[k])
            return tfs[k]

        if len(pts):
            # The C++ separating-axis check settles every hand but those within CELL_MARGIN_M of
            # touching a cell; coal decides those, so every verdict is coal's.
            verdict = self._cell_verdicts(T, pts)
            object_hit[verdict == 1] = True
            undecided = np.flatnonzero(verdict < 0)
            octree = coal.makeOctree(pts, self.resolution) if len(undecided) else None
            identity = coal.Transform3s()
            for k in undecided:
                for geom, tf in zip(self._coal_boxes, placed(k), strict=True):
                    res.clear()
                    if coal.collide(geom, tf, octree, identity, req, res):
                        object_hit[k] = True
                        break
        if table is None and table_top_z is not None:
            c = pts.mean(axis=0) if len(pts) else np.zeros(3)
            table = TableBox(float(table_top_z), (float(c[0]), float(c[1])))
        if table is not None:
            # (K, 8 * boxes, 3) box corners in the base frame
            corners = np.matmul(self._corners, T[:, :3, :3].transpose(0, 2, 1)) + T[:, None, :3, 3]
            tgeom, ttf = table.geometry()
            near = corners[:, :, 2].min(axis=1) <= table.top_z
            for k in np.flatnonzero(near):
                for geom, tf in zip(self._coal_boxes, placed(k), strict=True):
                    res.clear()
                    if coal.collide(geom, tf, tgeom, ttf, req, res):
                        table_hit[k] = True
                        break
        return HandVerdict(object_hit, table_hit)


class ArmTableChecker:
    """coal check of the arm and gripper links, posed at arm configurations, against a table.

    The link geometry is the URDF's collision geometry (Pinocchio ``buildGeomFromUrdf``) of the
    links moved by the arm joints (arm links, gripper, fingers); torso, base and head do not move
    with the arm and are not checked. A link whose bounding sphere lies wholly above the table
    top cannot touch the table (the box lies below its top face) and skips the coal call.
    """

    def __init__(self, arm: ArmModel, urdf_path: str | Path | None = None):
        self.arm = arm
        path = str(urdf_path or arm.urdf_path)
        self.geom_model = pin.buildGeomFromUrdf(arm.model, path, pin.GeometryType.COLLISION)
        self.geom_data = self.geom_model.createData()
        first_arm_joint = arm.model.getJointId(ARM_JOINTS[0])
        self._ids = [
            i for i, g in enumerate(self.geom_model.geometryObjects) if g.parentJoint >= first_arm_joint
        ]
        self._geoms = [self.geom_model.geometryObjects[i].geometry for i in self._ids]
        for g in self._geoms:
            g.computeLocalAABB()
        # Bounding sphere of each link in its geometry frame: centre (L, 3) and radius (L,) [m].
        self._sphere_center = np.array([np.asarray(g.aabb_center, dtype=float) for g in self._geoms])
        self._sphere_radius = np.array([float(g.aabb_radius) for g in self._geoms])
        self._data = arm.model.createData()
        self._table_geometry: tuple[TableBox, coal.Box, coal.Transform3s] | None = None

    @property
    def link_names(self) -> list[str]:
        return [self.geom_model.geometryObjects[i].name for i in self._ids]

    def collides(self, q: np.ndarray, table: TableBox) -> bool:
        """True if any arm link at configuration ``q`` (7,) [rad] intersects ``table``."""
        q = self.arm.check_q(q)
        pin.forwardKinematics(self.arm.model, self._data, q)
        pin.updateGeometryPlacements(self.arm.model, self._data, self.geom_model, self.geom_data)
        tgeom, ttf = self._table(table)
        req, res = coal.CollisionRequest(), coal.CollisionResult()
        for i, geom, c, r in zip(
            self._ids, self._geoms, self._sphere_center, self._sphere_radius, strict=True
        ):
            M = self.geom_data.oMg[i]
            if (M.rotation[2] @ c) + M.translation[2] - r > table.top_z:
                continue
            res.clear()
            if coal.collide(geom, coal.Transform3s(M.rotation, M.translation), tgeom, ttf, req, res):
                return True
        return False

    def _table(self, table: TableBox) -> tuple[coal.Box, coal.Transform3s]:
        """The table's coal geometry, built once per table."""
        if self._table_geometry is None or self._table_geometry[0] != table:
            self._table_geometry = (table, *table.geometry())
        return self._table_geometry[1], self._table_geometry[2]

    def collides_many(self, Q: np.ndarray, table: TableBox) -> np.ndarray:
        """Flags (K,) for configurations ``Q`` (K, 7) [rad]."""
        Q = np.atleast_2d(np.asarray(Q, dtype=float))
        return np.array([self.collides(q, table) for q in Q], dtype=bool)
