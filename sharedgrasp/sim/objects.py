"""The object catalogue: bottles described by a profile, meshed as surfaces of revolution.

Each object is a TOML file in ``assets/objects/`` (see :class:`ObjectSpec`). A bottle profile
(body, shoulder, neck, cap) is revolved about the object's z axis into a closed triangle mesh,
the exact surface used for rendering, templates and ground truth. The object frame has its
origin at the centre of the bottom face and z along the axis of revolution, up to the cap.

Collision shape: a compound of convex pieces, one per part whose radius is a concave function
of height: body + shoulder (a cylinder topped by a quarter-ellipse is convex), neck, cap. Each
piece is the convex hull of its own revolved profile, so the collision surface equals the mesh
everywhere (up to the coarser angular tessellation of the hulls), including the waist at the
neck that a single hull of the whole bottle would fill in. Each hull is inset by bullet's
collision margin, so the surface that collides is the exact one. pybullet's compound shapes
cannot hold meshes given by vertices, so the pieces are links of one rigid multibody joined by
fixed joints (exact rigid constraints in pybullet's reduced-coordinate solver), with mass split by
volume and the exact inertia of each piece.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from functools import cached_property, lru_cache
from pathlib import Path

import numpy as np
import pybullet as p

from sharedgrasp.config import load_toml
from sharedgrasp.errors import AssetError, ConfigError
from sharedgrasp.geometry import pos_quat_from_pose
from sharedgrasp.paths import assets_dir

VISUAL_SEGMENTS = 96  # angular segments of the rendered / ground-truth mesh
COLLISION_SEGMENTS = 32  # angular segments of the collision hulls (radial error r (1 - cos(pi/32)) = 0.5 %)
SHOULDER_SAMPLES = 16  # profile points along the shoulder arc
# Bullet grows convex shapes by a collision margin (robust contacts and ray casts need one; with
# none, ray tests miss the hull). The hulls are inset by the same margin, so the surface that
# collides is the exact one, with edges rounded to the margin radius.
COLLISION_MARGIN_M = 0.001
# Rolling resistance as bullet models it: a moment arm [m] (the resisting torque is this arm times
# the normal force; bullet combines it with the other body's friction). Rolling-resistance coefficients of a hard body on a soft surface
# (card, wood) are of order 0.01-0.05; times a 3 cm radius that is about 1 mm. Without it a
# bottle tipped against a box wall rolls on its rim indefinitely.
ROLLING_FRICTION_M = 0.001


@dataclass(frozen=True)
class BottleProfile:
    """A bottle's profile [m], bottom to top: body (cylinder), shoulder (quarter-ellipse from the
    body radius to the neck radius), neck (cylinder), cap (cylinder, wider than the neck).

    All diameters are full diameters (the paper's "r = 6 cm" is a diameter: see DESIGN.md).
    """

    body_diameter_m: float
    body_height_m: float
    shoulder_height_m: float
    neck_diameter_m: float
    neck_height_m: float
    cap_diameter_m: float
    cap_height_m: float

    def validate(self) -> None:
        for name in ("body_diameter_m", "body_height_m", "shoulder_height_m", "neck_diameter_m", "neck_height_m",
                     "cap_diameter_m", "cap_height_m"):  # fmt: skip
            value = getattr(self, name)
            if not 0.001 <= value <= 1.0:
                raise ConfigError(f"{name} must be in [0.001, 1.0] m, got {value}")
        if self.neck_diameter_m >= self.body_diameter_m:
            raise ConfigError(
                f"neck_diameter_m ({self.neck_diameter_m}) must be smaller than body_diameter_m ({self.body_diameter_m})"
            )
        if self.cap_diameter_m > self.body_diameter_m:
            raise ConfigError(
                f"cap_diameter_m ({self.cap_diameter_m}) must not exceed body_diameter_m ({self.body_diameter_m})"
            )

    @property
    def height_m(self) -> float:
        """Total height [m], bottom to the top of the cap."""
        return self.body_height_m + self.shoulder_height_m + self.neck_height_m + self.cap_height_m

    @property
    def radius_m(self) -> float:
        """Body radius [m]: what the gripper closes on."""
        return self.body_diameter_m / 2.0

    def section_heights_m(self) -> dict[str, tuple[float, float]]:
        """(z_bottom, z_top) [m] of each part in the object frame."""
        z1 = self.body_height_m
        z2 = z1 + self.shoulder_height_m
        z3 = z2 + self.neck_height_m
        return {"body": (0.0, z1), "shoulder": (z1, z2), "neck": (z2, z3), "cap": (z3, self.height_m)}

    def outline(self) -> np.ndarray:
        """The profile polyline (r, z) [m], shape (K, 2), from the bottom centre to the top centre."""
        rb, rn, rc = self.body_diameter_m / 2, self.neck_diameter_m / 2, self.cap_diameter_m / 2
        h = self.section_heights_m()
        z1, z2 = h["shoulder"]
        t = np.linspace(0.0, 1.0, SHOULDER_SAMPLES + 1)
        shoulder = np.column_stack(
            [rn + (rb - rn) * np.sqrt(np.clip(1.0 - t**2, 0.0, 1.0)), z1 + t * (z2 - z1)]
        )
        z3 = h["neck"][1]
        points = [
            (0.0, 0.0),
            (rb, 0.0),
            *map(tuple, shoulder),
            (rn, z3),
            (rc, z3),
            (rc, self.height_m),
            (0.0, self.height_m),
        ]
        return np.array(points, dtype=float)


@dataclass(frozen=True)
class MeshSpec:
    """An object's surface as a mesh: a ``file`` (OBJ, STL or PLY; relative paths are relative to
    the object file; ``scale`` converts its units to metres), or a ``generator`` of
    :data:`~sharedgrasp.sim.meshes.GENERATORS` with its ``parameters`` [m]. ``symmetric``: the
    object is a solid of revolution about its z axis (matching may then skip the yaw search)."""

    file: str = ""
    scale: float = 1.0
    generator: str = ""
    parameters: dict[str, float | tuple[float, ...]] = field(default_factory=dict)
    symmetric: bool = False

    def validate(self) -> None:
        from sharedgrasp.sim.meshes import GENERATORS, MESH_SUFFIXES

        if bool(self.file) == bool(self.generator):
            raise ConfigError("mesh: give exactly one of file and generator")
        if self.file and Path(self.file).suffix.lower() not in MESH_SUFFIXES:
            raise ConfigError(f"mesh.file: {self.file!r} must end in one of {list(MESH_SUFFIXES)}")
        if self.generator and self.generator not in GENERATORS:
            raise ConfigError(
                f"mesh.generator: unknown generator {self.generator!r}; valid: {sorted(GENERATORS)}"
            )
        if not (math.isfinite(self.scale) and self.scale > 0):
            raise ConfigError(f"mesh.scale must be a positive number, got {self.scale}")


@dataclass(frozen=True)
class ObjectSpec:
    """A catalogue entry (``assets/objects/<name>.toml``) or a user's object file.

    Attributes
    ----------
    name : catalogue name; must equal the file's stem in the catalogue.
    profile : the bottle's shape (a bottle), or
    mesh : the surface as a mesh file or a generated shape (any other object); exactly one.
    rgba : colour, four values in [0, 1].
    mass_kg : total mass [kg] (uniform density over the volume).
    lateral_friction : Coulomb coefficient; pybullet multiplies it with the other body's.
    description : free text.
    """

    name: str
    rgba: tuple[float, float, float, float]
    mass_kg: float
    lateral_friction: float
    profile: BottleProfile | None = None
    mesh: MeshSpec | None = None
    description: str = ""

    def validate(self) -> None:
        if (self.profile is None) == (self.mesh is None):
            raise ConfigError("give exactly one of [profile] (a bottle) and [mesh] (any other shape)")
        if not self.name or not self.name.replace("_", "").isalnum():
            raise ConfigError(f"name must be a non-empty identifier, got {self.name!r}")
        if not all(0.0 <= c <= 1.0 for c in self.rgba):
            raise ConfigError(f"rgba values must be in [0, 1], got {self.rgba}")
        if not 0.001 <= self.mass_kg <= 20.0:
            raise ConfigError(f"mass_kg must be in [0.001, 20] kg, got {self.mass_kg}")
        if not 0.0 <= self.lateral_friction <= 5.0:
            raise ConfigError(f"lateral_friction must be in [0, 5], got {self.lateral_friction}")


def catalogue_names() -> list[str]:
    """Names of all objects in ``assets/objects/``."""
    return sorted(path.stem for path in (assets_dir() / "objects").glob("*.toml"))


def load_object_spec(name: str) -> ObjectSpec:
    """Load and validate catalogue entry ``name``; unknown names list the valid ones."""
    path = assets_dir() / "objects" / f"{name}.toml"
    if not path.is_file():
        raise AssetError(f"unknown object {name!r}; the catalogue has {catalogue_names()}")
    spec = load_object_file(path)
    if spec.name != name:
        raise ConfigError(f"{path}: name {spec.name!r} does not match the file name {name!r}")
    return spec


def load_object_file(path: str | Path) -> ObjectSpec:
    """Load an object TOML file (the catalogue's format); a relative ``mesh.file`` is taken
    relative to the TOML file's folder."""
    path = Path(path)
    if not path.is_file():
        raise AssetError(f"object file {path} does not exist")
    spec = load_toml(ObjectSpec, path)
    if spec.mesh is not None and spec.mesh.file and not Path(spec.mesh.file).is_absolute():
        mesh = dataclasses.replace(spec.mesh, file=str((path.parent / spec.mesh.file).resolve()))
        spec = dataclasses.replace(spec, mesh=mesh)
    return spec


def mesh_file_spec(
    path: str | Path,
    *,
    mass_kg: float,
    lateral_friction: float,
    rgba: tuple[float, float, float, float] = (0.6, 0.6, 0.6, 1.0),
    scale: float = 1.0,
    name: str = "",
) -> ObjectSpec:
    """An ObjectSpec for a bare mesh file with its mass and friction (name: the file's stem)."""
    path = Path(path)
    stem = "".join(c if c.isalnum() else "_" for c in path.stem) or "mesh"
    spec = ObjectSpec(
        name=name or stem,
        rgba=tuple(rgba),
        mass_kg=mass_kg,
        lateral_friction=lateral_friction,
        mesh=MeshSpec(file=str(path.resolve()), scale=scale),
        description=f"mesh {path.name}",
    )
    try:
        spec.mesh.validate()
        spec.validate()
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from exc
    return spec


def resolve_object_spec(source: str | Path, **mesh_fields) -> ObjectSpec:
    """An ObjectSpec from a catalogue name, an object TOML path, or a mesh file (OBJ, STL, PLY;
    ``mesh_fields`` give :func:`mesh_file_spec` its mass, friction, colour and scale)."""
    from sharedgrasp.sim.meshes import MESH_SUFFIXES

    text = str(source)
    suffix = Path(text).suffix.lower()
    if suffix in MESH_SUFFIXES:
        missing = [k for k in ("mass_kg", "lateral_friction") if mesh_fields.get(k) is None]
        if missing:
            raise ConfigError(f"{text}: a mesh file needs {' and '.join(missing)}")
        return mesh_file_spec(text, **{k: v for k, v in mesh_fields.items() if v is not None})
    if suffix == ".toml" or "/" in text:
        return load_object_file(text)
    return load_object_spec(text)


def object_model(spec: ObjectSpec):
    """The loadable model of a spec: a :class:`CatalogueObject` (bottle) or a
    :class:`~sharedgrasp.sim.meshes.MeshObject` (cached per spec)."""
    return _object_model(_freeze(spec))


def _freeze(spec: ObjectSpec):
    mesh = spec.mesh
    key_mesh = None if mesh is None else (mesh.file, mesh.scale, mesh.generator,
                                          tuple(sorted(mesh.parameters.items())), mesh.symmetric)  # fmt: skip
    if mesh is not None and mesh.file and Path(mesh.file).is_file():
        key_mesh = (*key_mesh, Path(mesh.file).stat().st_mtime_ns)
    return _SpecKey(spec, (spec.name, spec.rgba, spec.mass_kg, spec.lateral_friction, spec.profile, key_mesh))


class _SpecKey:
    def __init__(self, spec, key):
        self.spec, self.key = spec, key

    def __hash__(self) -> int:
        return hash(self.key)

    def __eq__(self, other) -> bool:
        return isinstance(other, _SpecKey) and self.key == other.key


@lru_cache(maxsize=64)
def _object_model(key: _SpecKey):
    spec = key.spec
    if spec.profile is not None:
        return CatalogueObject(spec)
    from sharedgrasp.sim.meshes import build_mesh_object

    return build_mesh_object(spec)


# -- meshing ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class TriangleMesh:
    """A closed triangle mesh in the object frame: ``vertices`` (V, 3) [m], ``triangles`` (T, 3)
    vertex indices, counter-clockwise seen from outside (outward normals)."""

    vertices: np.ndarray
    triangles: np.ndarray

    @cached_property
    def _volume_and_centroid(self) -> tuple[float, np.ndarray]:
        a, b, c = (self.vertices[self.triangles[:, i]] for i in range(3))
        signed = np.einsum("ij,ij->i", a, np.cross(b, c)) / 6.0  # tetrahedra with the origin
        volume = float(signed.sum())
        centroid = (signed[:, None] * (a + b + c) / 4.0).sum(axis=0) / volume
        return volume, centroid

    @property
    def volume_m3(self) -> float:
        """Enclosed volume [m^3] (divergence theorem over the triangles)."""
        return self._volume_and_centroid[0]

    @property
    def centroid_m(self) -> np.ndarray:
        """Centroid of the enclosed volume, shape (3,) [m]."""
        return self._volume_and_centroid[1].copy()

    def inertia_about_centroid(self, mass_kg: float) -> np.ndarray:
        """Inertia tensor [kg m^2] of the solid at uniform density, about its centroid, shape (3, 3).

        Sums the second moments of the tetrahedra (origin, a, b, c):
        int x x^T dV = V / 20 (sum_i v_i v_i^T + s s^T), s = sum_i v_i (with v_0 = 0).
        """
        a, b, c = (self.vertices[self.triangles[:, i]] for i in range(3))
        signed = np.einsum("ij,ij->i", a, np.cross(b, c)) / 6.0
        s = a + b + c
        outer = (
            np.einsum("ti,tj->tij", a, a) + np.einsum("ti,tj->tij", b, b) + np.einsum("ti,tj->tij", c, c)
            + np.einsum("ti,tj->tij", s, s)
        )  # fmt: skip
        second = np.einsum("t,tij->ij", signed / 20.0, outer)
        centroid = self.centroid_m
        second -= self.volume_m3 * np.outer(centroid, centroid)
        density = mass_kg / self.volume_m3
        return density * (np.trace(second) * np.eye(3) - second)

    def vertex_normals(self) -> np.ndarray:
        """Area-weighted vertex normals, shape (V, 3), unit length."""
        a, b, c = (self.vertices[self.triangles[:, i]] for i in range(3))
        face = np.cross(b - a, c - a)
        normals = np.zeros_like(self.vertices)
        for i in range(3):
            np.add.at(normals, self.triangles[:, i], face)
        return normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-12)


def revolve(outline_rz: np.ndarray, segments: int) -> TriangleMesh:
    """Revolve a profile polyline about z into a closed mesh.

    Parameters
    ----------
    outline_rz : shape (K, 2), (r, z) [m] from a point on the axis (r = 0) to another on the axis;
        interior points must have r > 0.
    segments : angular segments (>= 3).
    """
    outline_rz = np.asarray(outline_rz, dtype=float)
    if outline_rz.ndim != 2 or outline_rz.shape[1] != 2 or len(outline_rz) < 3:
        raise ConfigError(f"profile outline must be (K >= 3, 2), got {outline_rz.shape}")
    if outline_rz[0, 0] != 0.0 or outline_rz[-1, 0] != 0.0 or np.any(outline_rz[1:-1, 0] <= 0.0):
        raise ConfigError("profile outline must start and end on the axis (r = 0) with r > 0 between")
    if segments < 3:
        raise ConfigError(f"segments must be >= 3, got {segments}")
    rings = outline_rz[1:-1]
    theta = 2.0 * math.pi * np.arange(segments) / segments
    cos, sin = np.cos(theta), np.sin(theta)
    ring_vertices = np.stack(
        [np.column_stack([r * cos, r * sin, np.full(segments, z)]) for r, z in rings]
    ).reshape(-1, 3)
    bottom, top = 0, 1 + len(ring_vertices)
    vertices = np.vstack([[0.0, 0.0, outline_rz[0, 1]], ring_vertices, [0.0, 0.0, outline_rz[-1, 1]]])
    j = np.arange(segments)
    jn = (j + 1) % segments
    tris = [np.column_stack([np.full(segments, bottom), 1 + jn, 1 + j])]  # bottom fan, facing -z
    for k in range(len(rings) - 1):
        lo, hi = 1 + k * segments, 1 + (k + 1) * segments
        tris.append(np.column_stack([lo + j, lo + jn, hi + jn]))
        tris.append(np.column_stack([lo + j, hi + jn, hi + j]))
    last = 1 + (len(rings) - 1) * segments
    tris.append(np.column_stack([np.full(segments, top), last + j, last + jn]))  # top fan, facing +z
    triangles = np.vstack(tris).astype(np.int64)
    # Drop triangles that degenerate where two consecutive rings have equal radius and height.
    a, b, c = (vertices[triangles[:, i]] for i in range(3))
    keep = np.linalg.norm(np.cross(b - a, c - a), axis=1) > 1e-14
    return TriangleMesh(vertices, triangles[keep])


def bottle_mesh(profile: BottleProfile, segments: int = VISUAL_SEGMENTS) -> TriangleMesh:
    """The exact bottle surface (body, shoulder, neck, cap) as a closed mesh in the object frame."""
    return revolve(profile.outline(), segments)


def inset_outline(outline_rz: np.ndarray, inset_m: float) -> np.ndarray:
    """Move every off-axis edge of a convex half-profile inwards by ``inset_m`` [m].

    ``outline_rz`` (K, 2) runs counter-clockwise in the (r, z) plane from the axis to the axis
    (closed by the axis itself). Each vertex becomes the intersection of its two offset edges; the
    end points stay on the axis. Bullet's convex shapes are the hull grown by a collision margin
    (a Minkowski sum with a sphere), so a hull inset by the margin has the exact outer surface.
    """
    pts = np.asarray(outline_rz, dtype=float)
    d = np.diff(pts, axis=0)
    inward = np.column_stack([-d[:, 1], d[:, 0]]) / np.linalg.norm(d, axis=1, keepdims=True)
    lines = [(pts[i] + inset_m * inward[i], d[i]) for i in range(len(d))]  # point, direction
    axis_line = (np.zeros(2), np.array([0.0, 1.0]))
    out = []
    for i in range(len(pts)):
        first = axis_line if i == 0 else lines[i - 1]
        second = axis_line if i == len(pts) - 1 else lines[i]
        (p1, d1), (p2, d2) = first, second
        det = d1[0] * (-d2[1]) - d1[1] * (-d2[0])
        if abs(det) < 1e-12 * np.linalg.norm(d1) * np.linalg.norm(d2):  # collinear edges
            out.append(p2)
            continue
        t = ((p2 - p1)[0] * (-d2[1]) - (p2 - p1)[1] * (-d2[0])) / det
        out.append(p1 + t * d1)
    result = np.array(out)
    result[0, 0] = result[-1, 0] = 0.0
    if np.any(result[1:-1, 0] <= 0.0) or np.any(np.diff(result[:, 1]) < -1e-12):
        raise ConfigError(f"a collision margin of {inset_m} m is too large for this profile")
    return result


def convex_outlines(profile: BottleProfile) -> list[np.ndarray]:
    """Half-profiles (r, z) of the convex parts: body + shoulder, neck, cap."""
    rn, rc = profile.neck_diameter_m / 2, profile.cap_diameter_m / 2
    h = profile.section_heights_m()
    outline = profile.outline()
    z_shoulder_top = h["shoulder"][1]
    body = outline[(outline[:, 1] <= z_shoulder_top + 1e-12) & (outline[:, 0] > 0.0)]
    body_outline = np.vstack([[0.0, 0.0], body, [0.0, z_shoulder_top]])
    neck_outline = np.array(
        [[0.0, h["neck"][0]], [rn, h["neck"][0]], [rn, h["neck"][1]], [0.0, h["neck"][1]]]
    )
    cap_outline = np.array([[0.0, h["cap"][0]], [rc, h["cap"][0]], [rc, h["cap"][1]], [0.0, h["cap"][1]]])
    return [body_outline, neck_outline, cap_outline]


def convex_pieces(
    profile: BottleProfile, segments: int = COLLISION_SEGMENTS, inset_m: float = 0.0
) -> list[TriangleMesh]:
    """The bottle as convex solids (body + shoulder, neck, cap), each inset by ``inset_m`` [m]."""
    return [
        revolve(inset_outline(o, inset_m) if inset_m > 0 else o, segments) for o in convex_outlines(profile)
    ]


# -- a catalogue object, ready to load --------------------------------------------------------
class CatalogueObject:
    """An object from the catalogue with its meshes and ground truth (all in the object frame)."""

    def __init__(self, spec: ObjectSpec):
        self.spec = spec
        self.name = spec.name
        self.profile = spec.profile

    @classmethod
    def load(cls, name: str) -> CatalogueObject:
        return cls(load_object_spec(name))

    @cached_property
    def mesh(self) -> TriangleMesh:
        """The exact surface (rendered, used for templates and ground truth)."""
        return bottle_mesh(self.profile)

    @cached_property
    def collision_pieces(self) -> list[TriangleMesh]:
        """The convex solids (body + shoulder, neck, cap) of the exact profile."""
        return convex_pieces(self.profile)

    @cached_property
    def collision_hulls(self) -> list[TriangleMesh]:
        """The pieces inset by the collision margin: what pybullet is given."""
        return convex_pieces(self.profile, inset_m=COLLISION_MARGIN_M)

    @property
    def axis_object(self) -> np.ndarray:
        """Axis of revolution in the object frame, shape (3,), pointing from the bottom to the cap."""
        return np.array([0.0, 0.0, 1.0])

    @property
    def centroid_object(self) -> np.ndarray:
        """Centroid of the solid (the centre of mass, uniform density), shape (3,) [m]."""
        return self.mesh.centroid_m

    @property
    def cap_center_object(self) -> np.ndarray:
        """Centre of the cap's top face, shape (3,) [m]."""
        return np.array([0.0, 0.0, self.profile.height_m])

    @cached_property
    def T_body_object(self) -> np.ndarray:
        """The object frame in the pybullet body's base frame (4x4).

        The base frame sits at the centroid of the body + shoulder piece, so each link frame is its
        own centre of mass (pybullet mislocates ray tests against links with an offset inertial
        frame); the object frame is that shifted down the axis.
        """
        T = np.eye(4)
        T[:3, 3] = -self.collision_pieces[0].centroid_m
        return T

    def create_body(self, client: int, T_world_object: np.ndarray) -> int:
        """Create the object as a dynamic pybullet body at ``T_world_object``; returns its id.

        One rigid multibody: the base is the body + shoulder hull (carrying the visual mesh), the
        neck and cap hulls are links on fixed joints; mass is split by volume (uniform density).
        """
        pieces = self.collision_pieces
        volumes = np.array([piece.volume_m3 for piece in pieces])
        masses = self.spec.mass_kg * volumes / volumes.sum()
        centroids = [piece.centroid_m for piece in pieces]  # link frames, in the object frame
        collision = [
            p.createCollisionShape(p.GEOM_MESH, vertices=(hull.vertices - c).tolist(), physicsClientId=client)
            for hull, c in zip(self.collision_hulls, centroids, strict=True)
        ]
        visual = p.createVisualShape(
            p.GEOM_MESH,
            vertices=(self.mesh.vertices - centroids[0]).tolist(),
            indices=self.mesh.triangles.ravel().tolist(),
            normals=self.mesh.vertex_normals().tolist(),
            rgbaColor=list(self.spec.rgba),
            physicsClientId=client,
        )
        if min(*collision, visual) < 0:
            raise AssetError(f"pybullet could not create the shapes of {self.name!r}")
        position, quaternion = pos_quat_from_pose(
            np.asarray(T_world_object) @ np.linalg.inv(self.T_body_object)
        )
        n_links = len(pieces) - 1
        body = p.createMultiBody(
            baseMass=float(masses[0]),
            baseCollisionShapeIndex=collision[0],
            baseVisualShapeIndex=visual,
            basePosition=position,
            baseOrientation=quaternion,
            linkMasses=masses[1:].tolist(),
            linkCollisionShapeIndices=collision[1:],
            linkVisualShapeIndices=[-1] * n_links,
            linkPositions=[(c - centroids[0]).tolist() for c in centroids[1:]],
            linkOrientations=[[0.0, 0.0, 0.0, 1.0]] * n_links,
            linkInertialFramePositions=[[0.0, 0.0, 0.0]] * n_links,
            linkInertialFrameOrientations=[[0.0, 0.0, 0.0, 1.0]] * n_links,
            linkParentIndices=[0] * n_links,  # 0 = the base
            linkJointTypes=[p.JOINT_FIXED] * n_links,
            linkJointAxis=[[0.0, 0.0, 1.0]] * n_links,
            physicsClientId=client,
        )
        if body < 0:
            raise AssetError(f"pybullet could not create the body of {self.name!r}")
        for link, piece, mass in zip(range(-1, n_links), pieces, masses, strict=True):
            p.changeDynamics(
                body,
                link,
                lateralFriction=self.spec.lateral_friction,
                spinningFriction=0.001,
                rollingFriction=ROLLING_FRICTION_M,
                collisionMargin=COLLISION_MARGIN_M,
                physicsClientId=client,
            )
            # pybullet derives inertia from the hull's bounding box (and again when the margin
            # changes): set the exact one last (diagonal: frames aligned with the axis).
            inertia = np.diag(piece.inertia_about_centroid(float(mass)))
            p.changeDynamics(body, link, localInertiaDiagonal=inertia.tolist(), physicsClientId=client)
        return body

    def __repr__(self) -> str:
        pr = self.profile
        return (
            f"CatalogueObject({self.name!r}, {pr.body_diameter_m * 100:.1f} cm x {pr.height_m * 100:.1f} cm)"
        )
