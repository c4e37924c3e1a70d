"""Scenes: the robot, a table, a cardboard box for placing, and catalogue objects on the table.

A scene is a TOML file in ``assets/scenes/`` loaded into :class:`SceneSpec` (every field typed
and validated; errors name the field, e.g. ``objects[1].position_m``). :meth:`Scene.build` turns
a spec into pybullet bodies in a :class:`~sharedgrasp.sim.world.World`. All poses are in the
robot base frame (= the world frame; the base is fixed at the origin), ``T_base_object`` being
the object frame: origin at the centre of the object's bottom face, z along its axis.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pybullet as p

from sharedgrasp.errors import AssetError, ConfigError, InputError, SharedGraspError, SimulationError
from sharedgrasp.geometry import pos_quat_from_pose, pose_from_pos_quat
from sharedgrasp.paths import assets_dir
from sharedgrasp.sim.objects import (
    CatalogueObject,
    ObjectSpec,
    catalogue_names,
    object_model,
    resolve_object_spec,
)
from sharedgrasp.sim.robot import Robot
from sharedgrasp.sim.world import World

CARDBOARD_RGBA = (0.72, 0.56, 0.38, 1.0)
TABLE_RGBA = (0.55, 0.45, 0.35, 1.0)
FLOOR_FRICTION = 0.8


# -- the scene file ---------------------------------------------------------------------------
@dataclass(frozen=True)
class TableSpec:
    """A table slab. ``center_xy_m`` (x, y) [m] and ``size_m`` (depth along x, width along y) [m]."""

    center_xy_m: tuple[float, float] = (0.80, 0.0)
    size_m: tuple[float, float] = (0.80, 1.20)
    top_height_m: float = 0.50
    thickness_m: float = 0.04
    lateral_friction: float = 0.6  # varnished wood; pybullet multiplies it with the object's

    def validate(self) -> None:
        if not all(0.1 <= s <= 5.0 for s in self.size_m):
            raise ConfigError(f"size_m must be in [0.1, 5] m, got {self.size_m}")
        if not 0.05 <= self.top_height_m <= 2.0:
            raise ConfigError(f"top_height_m must be in [0.05, 2] m, got {self.top_height_m}")
        if not 0.005 <= self.thickness_m <= self.top_height_m:
            raise ConfigError(f"thickness_m must be in [0.005, top_height_m] m, got {self.thickness_m}")
        if not 0.0 <= self.lateral_friction <= 5.0:
            raise ConfigError(f"lateral_friction must be in [0, 5], got {self.lateral_friction}")

    @property
    def min_xy_m(self) -> np.ndarray:
        return np.asarray(self.center_xy_m) - np.asarray(self.size_m) / 2

    @property
    def max_xy_m(self) -> np.ndarray:
        return np.asarray(self.center_xy_m) + np.asarray(self.size_m) / 2


@dataclass(frozen=True)
class BoxSpec:
    """An open-top cardboard box of thin walls, axis-aligned, standing on the table if its
    footprint lies on the table, else on the floor. Sizes are outer dimensions [m]."""

    center_xy_m: tuple[float, float] = (0.55, -0.45)
    outer_size_m: tuple[float, float, float] = (0.28, 0.28, 0.12)
    wall_thickness_m: float = 0.008

    def validate(self) -> None:
        if not all(0.05 <= s <= 2.0 for s in self.outer_size_m):
            raise ConfigError(f"outer_size_m must be in [0.05, 2] m, got {self.outer_size_m}")
        if not 0.002 <= self.wall_thickness_m <= min(self.outer_size_m) / 4:
            raise ConfigError(
                f"wall_thickness_m must be in [0.002, {min(self.outer_size_m) / 4:.3g}] m, got {self.wall_thickness_m}"
            )


@dataclass(frozen=True)
class HeadSpec:
    """The head's fixed "predefined angle" (paper, section IV.B) [rad]."""

    pan_rad: float = 0.0
    tilt_rad: float = 0.0


@dataclass(frozen=True)
class PlacementSpec:
    """One object on the table at ``position_m`` (x, y) [m] in the base frame, turned by
    ``yaw_rad`` about its vertical axis; ``id`` names it in the scene (default: its name).

    The object is a catalogue ``name``, or a ``file``: an object TOML file, or a mesh file (OBJ,
    STL or PLY) with its ``mass_kg`` and ``lateral_friction`` (and optionally ``rgba`` and
    ``scale``, e.g. 0.001 for a file in millimetres). A relative ``file`` is relative to the scene
    file's folder.
    """

    position_m: tuple[float, float]
    name: str = ""
    file: str = ""
    yaw_rad: float = 0.0
    id: str = ""
    mass_kg: float | None = None
    lateral_friction: float | None = None
    rgba: tuple[float, float, float, float] | None = None
    scale: float = 1.0

    def validate(self) -> None:
        if bool(self.name) == bool(self.file):
            raise ConfigError(
                "give exactly one of name (a catalogue object) and file (an object or mesh file)"
            )
        if self.name:
            names = catalogue_names()
            if self.name not in names:
                raise ConfigError(f"name: unknown object {self.name!r}; the catalogue has {names}")
        mesh_only = {"mass_kg": self.mass_kg, "lateral_friction": self.lateral_friction, "rgba": self.rgba}
        if not self._is_mesh():
            given = [k for k, v in mesh_only.items() if v is not None] + (
                ["scale"] if self.scale != 1.0 else []
            )
            if given:
                raise ConfigError(
                    f"{given[0]}: only a mesh file takes it (the object file or catalogue entry has its own)"
                )
        else:
            for key in ("mass_kg", "lateral_friction"):
                if mesh_only[key] is None:
                    raise ConfigError(f"{key}: a mesh file ({self.file}) needs it")
        try:
            self.object_spec()
        except SharedGraspError as exc:  # a missing or broken object or mesh file
            raise ConfigError(f"{'file' if self.file else 'name'}: {exc}") from exc

    def _is_mesh(self) -> bool:
        from sharedgrasp.sim.meshes import MESH_SUFFIXES

        return bool(self.file) and Path(self.file).suffix.lower() in MESH_SUFFIXES

    def object_spec(self) -> ObjectSpec:
        """The placed object's ObjectSpec (catalogue, object file or mesh file)."""
        if self.name:
            return resolve_object_spec(self.name)
        fields = {"mass_kg": self.mass_kg, "lateral_friction": self.lateral_friction, "scale": self.scale}
        if self.rgba is not None:
            fields["rgba"] = self.rgba
        return resolve_object_spec(self.file, **fields)

    def radius_m(self) -> float:
        """Radius of the object's bounding cylinder about its vertical axis [m]."""
        return float(object_model(self.object_spec()).profile.radius_m)

    @property
    def key(self) -> str:
        return self.id or self.name or self.object_spec().name


@dataclass(frozen=True)
class SceneSpec:
    """A scene file (``assets/scenes/<name>.toml``).

    ``arm_home_q_rad`` is the arm's rest configuration (7 angles) [rad]; empty means the
    preferred posture of :class:`~sharedgrasp.kinematics.model.ArmModel`.
    """

    name: str
    description: str = ""
    table: TableSpec = field(default_factory=TableSpec)
    box: BoxSpec = field(default_factory=BoxSpec)
    head: HeadSpec = field(default_factory=HeadSpec)
    arm_home_q_rad: tuple[float, ...] = ()
    objects: tuple[PlacementSpec, ...] = ()
    # The operator's task: objects by their place in ``objects`` (1-based; default: scene order),
    # the whole order done ``repetitions`` times.
    task_order: tuple[int, ...] = ()
    repetitions: int = 1

    def validate(self) -> None:
        n = len(self.objects)
        bad = [k for k in self.task_order if not 1 <= k <= n]
        if bad:
            raise ConfigError(f"task_order: {bad} name no object; the scene has objects 1-{n}")
        if len(set(self.task_order)) != len(self.task_order):
            raise ConfigError(f"task_order: {list(self.task_order)} names an object twice")
        if not 1 <= self.repetitions <= 100:
            raise ConfigError(f"repetitions must be in [1, 100], got {self.repetitions}")
        if self.arm_home_q_rad and len(self.arm_home_q_rad) != 7:
            raise ConfigError(f"arm_home_q_rad: expected 7 joint angles, got {len(self.arm_home_q_rad)}")
        seen: set[str] = set()
        lo, hi = self.table.min_xy_m, self.table.max_xy_m
        box_lo, box_hi = box_footprint(self.box)
        for i, obj in enumerate(self.objects):
            where = f"objects[{i}]"
            if obj.key in seen:
                raise ConfigError(f"{where}.id: {obj.key!r} is used twice; give each object a unique id")
            seen.add(obj.key)
            try:
                radius = obj.radius_m()
            except ConfigError:
                raise
            except SharedGraspError as exc:  # an unreadable mesh file
                raise ConfigError(f"{where}.file: {exc}") from exc
            xy = np.asarray(obj.position_m)
            if np.any(xy - radius < lo) or np.any(xy + radius > hi):
                raise ConfigError(
                    f"{where}.position_m: {obj.position_m} puts {obj.key!r} (radius {radius:.3f} m) off the table "
                    f"top x in [{lo[0]:.3f}, {hi[0]:.3f}], y in [{lo[1]:.3f}, {hi[1]:.3f}] m"
                )
            if np.all(xy + radius > box_lo) and np.all(xy - radius < box_hi):
                raise ConfigError(f"{where}.position_m: {obj.position_m} overlaps the box")
            for k, other in enumerate(self.objects[:i]):
                r_other = other.radius_m()
                if np.linalg.norm(xy - np.asarray(other.position_m)) < radius + r_other:
                    raise ConfigError(
                        f"{where}.position_m: {obj.position_m} overlaps objects[{k}] ({other.key!r})"
                    )

    @property
    def task(self) -> tuple[tuple[int, ...], int]:
        """(object order, repetitions) of the scene's task."""
        return (self.task_order or tuple(range(1, len(self.objects) + 1))), self.repetitions

    def jittered(self, rng: np.random.Generator, sigma_m: float, *, random_yaw: bool = True,
                 attempts: int = 100) -> SceneSpec:  # fmt: skip
        """A copy with object positions moved by N(0, sigma_m^2) [m] per axis (and, by default, a
        uniform yaw), redrawn until the scene is valid (on the table, no overlaps)."""
        if not (np.isfinite(sigma_m) and sigma_m >= 0.0):
            raise InputError(f"sigma_m must be a finite number >= 0, got {sigma_m}")
        last_error: ConfigError | None = None
        for _ in range(attempts):
            objects = tuple(
                dataclasses.replace(
                    obj,
                    position_m=tuple(
                        float(v) for v in np.asarray(obj.position_m) + rng.normal(0.0, sigma_m, 2)
                    ),
                    yaw_rad=float(rng.uniform(-np.pi, np.pi)) if random_yaw else obj.yaw_rad,
                )
                for obj in self.objects
            )
            candidate = dataclasses.replace(self, objects=objects)
            try:
                candidate.validate()
            except ConfigError as exc:
                last_error = exc
                continue
            return candidate
        raise ConfigError(f"no valid jittered scene in {attempts} draws (sigma {sigma_m} m): {last_error}")


def box_footprint(box: BoxSpec) -> tuple[np.ndarray, np.ndarray]:
    """Outer (min, max) x-y corners of the box [m]."""
    half = np.asarray(box.outer_size_m[:2]) / 2
    return np.asarray(box.center_xy_m) - half, np.asarray(box.center_xy_m) + half


def scene_names() -> list[str]:
    return sorted(path.stem for path in (assets_dir() / "scenes").glob("*.toml"))


def load_scene_spec(name_or_path: str | Path) -> SceneSpec:
    """Load a scene by name (``assets/scenes/<name>.toml``) or from a TOML file path.

    An object's relative ``file`` is taken relative to the scene file's folder. Errors name the
    file and the field (e.g. ``objects[1].mass_kg``).
    """
    import tomllib

    from sharedgrasp.config import from_dict

    text = str(name_or_path)
    if text.endswith(".toml") or "/" in text:
        path = Path(text)
        if not path.is_file():
            raise AssetError(f"scene file {path} does not exist")
    else:
        path = assets_dir() / "scenes" / f"{text}.toml"
        if not path.is_file():
            raise AssetError(f"unknown scene {text!r}; the scenes are {scene_names()}")
    try:
        data = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML ({exc})") from exc
    objects = data.get("objects")
    if isinstance(objects, list):
        for entry in objects:
            if isinstance(entry, dict) and isinstance(entry.get("file"), str) and entry["file"]:
                file = Path(entry["file"]).expanduser()
                entry["file"] = str(file if file.is_absolute() else (path.parent / file).resolve())
    try:
        return from_dict(SceneSpec, data)
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from exc


# -- the built scene ---------------------------------------------------------------------------
@dataclass
class SceneObject:
    """An object in a built scene; ``T_base_object_initial`` is where :meth:`Scene.reset` puts it."""

    id: str
    body_id: int
    model: CatalogueObject  # or a MeshObject (the same interface)
    T_base_object_initial: np.ndarray

    @property
    def spec(self) -> ObjectSpec:
        return self.model.spec


@dataclass(frozen=True)
class Table:
    """The table slab: its top height and the x-y extent of its top [m]."""

    body_id: int
    top_height_m: float
    min_xy_m: np.ndarray  # shape (2,) [m]
    max_xy_m: np.ndarray  # shape (2,) [m]

    @property
    def extents_m(self) -> np.ndarray:
        return self.max_xy_m - self.min_xy_m


@dataclass(frozen=True)
class Box:
    """The placing box; the inner region is the space between the walls, above the floor."""

    body_id: int
    inner_min_m: np.ndarray  # shape (3,): inner x, y corner and the top of the box floor [m]
    inner_max_m: np.ndarray  # shape (3,): inner x, y corner and the top of the walls [m]

    @property
    def center_m(self) -> np.ndarray:
        """Centre of the inner region's floor, shape (3,) [m]."""
        c = (self.inner_min_m + self.inner_max_m) / 2
        return np.array([c[0], c[1], self.inner_min_m[2]])

    def above_inside(self, p_base: np.ndarray) -> bool:
        """Whether ``p_base`` (x, y first) lies over the inside of the box, between its walls."""
        xy = np.asarray(p_base, dtype=float)[:2]
        return bool(np.all(xy >= self.inner_min_m[:2]) and np.all(xy <= self.inner_max_m[:2]))

    def contains(self, p_base: np.ndarray, above_rim_m: float = 0.0) -> bool:
        """Whether ``p_base`` lies between the walls, above the floor and at most ``above_rim_m``
        over the rim (an object lying on others in a full box pokes out of it)."""
        hi = self.inner_max_m + np.array([0.0, 0.0, above_rim_m])
        return bool(np.all(p_base >= self.inner_min_m) and np.all(p_base <= hi))


class Scene:
    """A built scene: ``world``, ``robot``, ``table``, ``box`` and ``objects`` (id -> SceneObject)."""

    def __init__(self, world: World, spec: SceneSpec, robot: Robot):
        self.world = world
        self.client = world.client
        self.spec = spec
        self.robot = robot
        self.objects: dict[str, SceneObject] = {}
        self._body_object_offsets: dict[str, tuple[list[float], list[float]]] = {}
        self.floor_id = self._make_floor()
        self.table = self._make_table(spec.table)
        self.box = self._make_box(spec.box)
        if spec.arm_home_q_rad:
            self.arm_home_q = np.array(spec.arm_home_q_rad, dtype=float)
        else:
            from sharedgrasp.kinematics.model import Q_PREFER_RAD

            self.arm_home_q = Q_PREFER_RAD.copy()
        self._check_against_robot()
        for placement in spec.objects:
            self.add_object(
                placement.object_spec(),
                self.table_pose(placement.position_m, placement.yaw_rad),
                placement.key,
            )
        self.reset()

    def _check_against_robot(self) -> None:
        """Scene angles must lie inside the robot's limits (read from its description)."""
        robot, head = self.robot, self.spec.head
        for i, (field_name, value) in enumerate(
            (("head.pan_rad", head.pan_rad), ("head.tilt_rad", head.tilt_rad))
        ):
            if not robot.head_lower[i] <= value <= robot.head_upper[i]:
                raise ConfigError(
                    f"{field_name}: {value} rad is outside the joint limits "
                    f"[{robot.head_lower[i]:.4f}, {robot.head_upper[i]:.4f}]"
                )
        outside = (self.arm_home_q < robot.arm_lower) | (self.arm_home_q > robot.arm_upper)
        if np.any(outside):
            raise ConfigError(
                f"arm_home_q_rad: joints {[int(i) + 1 for i in np.flatnonzero(outside)]} are outside the limits "
                f"{robot.arm_lower.round(4).tolist()} - {robot.arm_upper.round(4).tolist()}"
            )

    @classmethod
    def build(
        cls, world: World, spec_or_name: SceneSpec | str | Path, *, robot: Robot | None = None
    ) -> Scene:
        """Build a scene from a spec, a scene name (``"single"``, ``"multi"``) or a TOML path.

        The robot is loaded into ``world`` unless one is given.
        """
        spec = spec_or_name if isinstance(spec_or_name, SceneSpec) else load_scene_spec(spec_or_name)
        if robot is not None and robot.client != world.client:
            raise SimulationError(
                f"the robot lives in client {robot.client}, the world is client {world.client}"
            )
        return cls(world, spec, robot or Robot(world))

    # -- static bodies ------------------------------------------------------------------------
    def _make_floor(self) -> int:
        shape = p.createCollisionShape(p.GEOM_PLANE, physicsClientId=self.client)
        body = p.createMultiBody(0.0, shape, physicsClientId=self.client)
        p.changeDynamics(body, -1, lateralFriction=FLOOR_FRICTION, physicsClientId=self.client)
        # The fixed base stands on the floor: skip that always-on contact.
        p.setCollisionFilterPair(self.robot.body_id, body, -1, -1, 0, physicsClientId=self.client)
        base_link = self.robot.link_index("base_link")
        p.setCollisionFilterPair(self.robot.body_id, body, base_link, -1, 0, physicsClientId=self.client)
        return body

    def _make_table(self, spec: TableSpec) -> Table:
        half = [spec.size_m[0] / 2, spec.size_m[1] / 2, spec.thickness_m / 2]
        center = [spec.center_xy_m[0], spec.center_xy_m[1], spec.top_height_m - spec.thickness_m / 2]
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=self.client)
        vis = p.createVisualShape(
            p.GEOM_BOX, halfExtents=half, rgbaColor=TABLE_RGBA, physicsClientId=self.client
        )
        body = p.createMultiBody(0.0, col, vis, basePosition=center, physicsClientId=self.client)
        p.changeDynamics(body, -1, lateralFriction=spec.lateral_friction, physicsClientId=self.client)
        return Table(body, spec.top_height_m, spec.min_xy_m, spec.max_xy_m)

    def _make_box(self, spec: BoxSpec) -> Box:
        sx, sy, sz = spec.outer_size_m
        t = spec.wall_thickness_m
        lo, hi = box_footprint(spec)
        on_table = bool(np.all(lo >= self.table.min_xy_m) and np.all(hi <= self.table.max_xy_m))
        overlaps_table = bool(np.all(hi > self.table.min_xy_m) and np.all(lo < self.table.max_xy_m))
        if overlaps_table and not on_table:
            raise ConfigError(f"box.center_xy_m: the box {spec.center_xy_m} straddles the table edge")
        z0 = self.table.top_height_m if on_table else 0.0
        # Floor plate and four walls, as (half extents, centre in the box frame at the bottom centre).
        parts = [
            ([sx / 2, sy / 2, t / 2], [0, 0, t / 2]),
            ([t / 2, sy / 2, sz / 2], [sx / 2 - t / 2, 0, sz / 2]),
            ([t / 2, sy / 2, sz / 2], [-sx / 2 + t / 2, 0, sz / 2]),
            ([sx / 2 - t, t / 2, sz / 2], [0, sy / 2 - t / 2, sz / 2]),
            ([sx / 2 - t, t / 2, sz / 2], [0, -sy / 2 + t / 2, sz / 2]),
        ]
        halves = [h for h, _ in parts]
        centers = [c for _, c in parts]
        col = p.createCollisionShapeArray(
            [p.GEOM_BOX] * 5, halfExtents=halves, collisionFramePositions=centers, physicsClientId=self.client
        )
        vis = p.createVisualShapeArray(
            [p.GEOM_BOX] * 5,
            halfExtents=halves,
            visualFramePositions=centers,
            rgbaColors=[CARDBOARD_RGBA] * 5,
            physicsClientId=self.client,
        )
        position = [spec.center_xy_m[0], spec.center_xy_m[1], z0]
        body = p.createMultiBody(0.0, col, vis, basePosition=position, physicsClientId=self.client)
        p.changeDynamics(body, -1, lateralFriction=0.5, physicsClientId=self.client)
        inner_min = np.array([lo[0] + t, lo[1] + t, z0 + t])
        inner_max = np.array([hi[0] - t, hi[1] - t, z0 + sz])
        return Box(body, inner_min, inner_max)

    # -- objects ------------------------------------------------------------------------------
    def table_pose(self, position_xy_m: tuple[float, float], yaw_rad: float = 0.0) -> np.ndarray:
        """``T_base_object`` of an upright object standing on the table top at (x, y) [m]."""
        xy = np.asarray(position_xy_m, dtype=float)
        if xy.shape != (2,) or not np.all(np.isfinite(xy)) or not np.isfinite(yaw_rad):
            raise InputError(
                f"table position must be finite (x, y) and yaw finite, got {position_xy_m}, {yaw_rad}"
            )
        c, s = np.cos(yaw_rad), np.sin(yaw_rad)
        T = np.eye(4)
        T[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
        T[:3, 3] = [xy[0], xy[1], self.table.top_height_m]
        return T

    def add_object(
        self, name: str | ObjectSpec, T_base_object: np.ndarray, object_id: str | None = None
    ) -> SceneObject:
        """Create an object at ``T_base_object`` (any pose); returns it.

        ``name`` is a catalogue name, an object TOML path or an :class:`ObjectSpec` (e.g. of a
        mesh file); ``object_id`` names it in :attr:`objects` (default: the object's name).
        """
        spec = name if isinstance(name, ObjectSpec) else resolve_object_spec(name)
        key = object_id or spec.name
        if key in self.objects:
            raise InputError(f"object id {key!r} is already in the scene; ids: {sorted(self.objects)}")
        model = object_model(spec)
        T = np.asarray(T_base_object, dtype=float)
        body = model.create_body(self.client, T)
        # An object at rest may sleep (Bullet deactivates it after 2 s still and wakes it on any
        # contact with a moving body): three bottles resting on the table otherwise cost twice
        # the robot's share of every physics step (``benchmarks/bench_sim.py``).
        p.changeDynamics(
            body, -1, activationState=p.ACTIVATION_STATE_ENABLE_SLEEPING, physicsClientId=self.client
        )
        obj = SceneObject(key, body, model, T.copy())
        self.objects[key] = obj
        return obj

    def remove_object(self, object_id: str) -> None:
        obj = self._object(object_id)
        p.removeBody(obj.body_id, physicsClientId=self.client)
        del self.objects[object_id]
        self._body_object_offsets.pop(object_id, None)

    def _object(self, object_id: str) -> SceneObject:
        if object_id not in self.objects:
            raise InputError(f"unknown object {object_id!r}; the scene has {sorted(self.objects)}")
        return self.objects[object_id]

    def object_pose(self, object_id: str) -> np.ndarray:
        """Ground-truth ``T_base_object`` (4x4) of an object (origin at its bottom centre)."""
        obj = self._object(object_id)
        pos, quat = p.getBasePositionAndOrientation(obj.body_id, physicsClientId=self.client)
        return pose_from_pos_quat(pos, quat) @ obj.model.T_body_object

    def object_pose_quat(self, object_id: str) -> tuple[tuple[float, ...], tuple[float, ...]]:
        """Ground-truth ``T_base_object`` as position [m] and quaternion (x, y, z, w): the body's
        pose from the simulator composed with the object's body offset, without a matrix (what a
        per-tick recorder needs)."""
        obj = self._object(object_id)
        offset = self._body_object_offsets.get(object_id)
        if offset is None:
            offset = self._body_object_offsets[object_id] = pos_quat_from_pose(obj.model.T_body_object)
        pos, quat = p.getBasePositionAndOrientation(obj.body_id, physicsClientId=self.client)
        return p.multiplyTransforms(pos, quat, *offset)

    def object_centroid(self, object_id: str) -> np.ndarray:
        """Ground-truth centroid of the object's solid in the base frame, shape (3,) [m]."""
        obj = self._object(object_id)
        return (self.object_pose(object_id) @ np.append(obj.model.centroid_object, 1.0))[:3]

    def object_axis(self, object_id: str) -> np.ndarray:
        """Ground-truth axis (bottom to cap) in the base frame, shape (3,), unit length."""
        obj = self._object(object_id)
        return self.object_pose(object_id)[:3, :3] @ obj.model.axis_object

    def object_tilt_deg(self, object_id: str) -> float:
        """Angle of the object's axis from the vertical [deg] (90: lying on its side)."""
        return math.degrees(math.acos(float(np.clip(self.object_axis(object_id)[2], -1.0, 1.0))))

    def object_speed(self, object_id: str) -> float:
        """Linear speed of the object's centre of mass [m/s]."""
        v, _ = p.getBaseVelocity(self._object(object_id).body_id, physicsClientId=self.client)
        return float(np.linalg.norm(v))

    def set_object_pose(self, object_id: str, T_base_object: np.ndarray) -> None:
        """Teleport an object to ``T_base_object`` at rest (no physics)."""
        obj = self._object(object_id)
        T_base_body = np.asarray(T_base_object, dtype=float) @ np.linalg.inv(obj.model.T_body_object)
        pos, quat = pos_quat_from_pose(T_base_body)
        p.resetBasePositionAndOrientation(obj.body_id, pos, quat, physicsClientId=self.client)
        p.resetBaseVelocity(obj.body_id, [0, 0, 0], [0, 0, 0], physicsClientId=self.client)

    def in_box(self, object_id: str, max_speed_mps: float = 0.05) -> bool:
        """True when the object rests in the box: its centroid between the walls, above the floor
        and below the rim by more than half its size (lying on the objects of a full box it may
        stick out), nearly still, and not touching the robot (not held, not lying on the gripper)."""
        obj = self._object(object_id)
        profile = obj.model.profile
        half_size_m = 0.5 * max(profile.height_m, 2.0 * profile.radius_m)
        return (
            self.box.contains(self.object_centroid(object_id), above_rim_m=half_size_m)
            and self.object_speed(object_id) <= max_speed_mps
            and not p.getContactPoints(obj.body_id, self.robot.body_id, physicsClientId=self.client)
        )

    def near_robot(self, object_id: str, distance_m: float) -> bool:
        """Whether any part of the robot is within ``distance_m`` of the object where it is now."""
        body = self._object(object_id).body_id
        return bool(p.getClosestPoints(body, self.robot.body_id, distance_m, physicsClientId=self.client))

    def body_ids(self) -> dict[str, int]:
        """Object id -> pybullet body id."""
        return {key: obj.body_id for key, obj in self.objects.items()}

    # -- whole scene --------------------------------------------------------------------------
    def reset(self) -> None:
        """Objects back to their initial poses, arm home, head at the scene's angles, gripper open."""
        for key, obj in self.objects.items():
            self.set_object_pose(key, obj.T_base_object_initial)
        self.robot.reset_arm(self.arm_home_q)
        self.robot.reset_head(self.spec.head.pan_rad, self.spec.head.tilt_rad)
        self.robot.gripper.reset(self.robot.gripper.max_opening_m)
        self.robot.gripper.open()

    def settle(self, duration_s: float = 0.25) -> None:
        """Let the physics run with the current commands (e.g. after a reset)."""
        self.world.step_for(duration_s)

    def __repr__(self) -> str:
        return f"Scene({self.spec.name!r}, objects={sorted(self.objects)}, box inner {self.box.inner_min_m.round(3)}-{self.box.inner_max_m.round(3)})"
