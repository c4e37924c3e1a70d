"""Pinhole cameras rendered with pybullet: colour, metric planar depth and segmentation.

Frames. Every camera pose is ``T_base_camera`` (4x4), the pose of the camera's *optical* frame
(z forward, x right, y down, as the URDF's ``*_optical_frame`` links) in the robot base frame.
The robot's root link ``base_footprint`` sits at the pybullet world origin with a fixed base, so
the base frame is the pybullet world frame; :class:`LinkPoseSource` checks that.

Pixels follow the OpenCV convention: pixel ``(u, v)`` = (column, row) has its centre at integer
coordinates, row 0 at the top; ``u = fx x / z + cx``, ``v = fy y / z + cy`` in the optical frame.

Rendering uses pybullet's EGL renderer plugin when it loads (on a machine without a GPU, Mesa's
software EGL: about 35 ms for a 640x480 frame, against about 185 ms with the built-in tiny
renderer) and falls back to the tiny renderer, saying so in the log.
"""

from __future__ import annotations

import functools
import importlib.util
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import pybullet as p

from sharedgrasp.errors import ConfigError, InputError, SimulationError
from sharedgrasp.geometry import check_pose, pose_from_pos_quat

log = logging.getLogger(__name__)

RendererName = Literal["egl", "tiny"]
RendererChoice = Literal["auto", "egl", "tiny"]

# Optical frame (x right, y down, z forward) -> OpenGL eye frame (x right, y up, z backward).
_R_OPTICAL_GL = np.diag([1.0, -1.0, -1.0])


@dataclass(frozen=True)
class PinholeIntrinsics:
    """Ideal pinhole intrinsics (no distortion).

    Parameters
    ----------
    fx, fy : float
        Focal lengths [px].
    cx, cy : float
        Principal point [px], OpenCV convention (pixel centres at integers; the centre of a
        ``width`` x ``height`` image is ``((width - 1) / 2, (height - 1) / 2)``).
    width, height : int
        Image size [px].
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        if self.width < 1 or self.height < 1:
            raise ConfigError(f"image size must be at least 1x1 px, got {self.width}x{self.height}")
        for name in ("fx", "fy", "cx", "cy"):
            value = getattr(self, name)
            if not math.isfinite(value):
                raise ConfigError(f"{name} must be finite, got {value!r}")
        if self.fx <= 0 or self.fy <= 0:
            raise ConfigError(f"focal lengths must be > 0 px, got fx={self.fx}, fy={self.fy}")

    @classmethod
    def from_fov(cls, width: int, height: int, hfov_rad: float, vfov_rad: float) -> PinholeIntrinsics:
        """Intrinsics of a centred pinhole whose full fields of view are ``hfov_rad`` x ``vfov_rad``.

        The field of view spans the outer pixel edges: ``fx = width / (2 tan(hfov / 2))``.
        """
        for name, fov in (("hfov_rad", hfov_rad), ("vfov_rad", vfov_rad)):
            if not (math.isfinite(fov) and 0.0 < fov < math.pi):
                raise ConfigError(f"{name} must be in (0, pi), got {fov!r}")
        fx = width / (2.0 * math.tan(hfov_rad / 2.0))
        fy = height / (2.0 * math.tan(vfov_rad / 2.0))
        return cls(fx, fy, (width - 1) / 2.0, (height - 1) / 2.0, int(width), int(height))

    @classmethod
    def from_focal(cls, width: int, height: int, f_px: float) -> PinholeIntrinsics:
        """Centred square-pixel intrinsics with focal length ``f_px`` [px]."""
        return cls(float(f_px), float(f_px), (width - 1) / 2.0, (height - 1) / 2.0, int(width), int(height))

    @property
    def K(self) -> np.ndarray:
        """The 3x3 camera matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def hfov_rad(self) -> float:
        return 2.0 * math.atan(self.width / (2.0 * self.fx))

    @property
    def vfov_rad(self) -> float:
        return 2.0 * math.atan(self.height / (2.0 * self.fy))


@dataclass(frozen=True)
class CameraFrame:
    """One rendered image.

    Attributes
    ----------
    rgb : np.ndarray
        Colour, shape (H, W, 3), uint8, RGB order.
    depth_m : np.ndarray
        Planar depth (optical-frame z) [m], shape (H, W), float32; NaN where no surface lies
        between the near and far planes.
    segmentation : np.ndarray or None
        pybullet body unique id per pixel, shape (H, W), int32, -1 for background; None unless asked.
    intrinsics : PinholeIntrinsics
    T_base_camera : np.ndarray
        Optical-frame pose in the base frame, shape (4, 4).
    """

    rgb: np.ndarray
    depth_m: np.ndarray
    segmentation: np.ndarray | None
    intrinsics: PinholeIntrinsics
    T_base_camera: np.ndarray


def view_matrix(T_base_camera: np.ndarray) -> np.ndarray:
    """OpenGL view matrix (base -> eye), shape (4, 4), from the optical-frame pose."""
    T = check_pose(T_base_camera, "T_base_camera")
    T_base_gl = T.copy()
    T_base_gl[:3, :3] = T[:3, :3] @ _R_OPTICAL_GL
    R, t = T_base_gl[:3, :3], T_base_gl[:3, 3]
    V = np.eye(4)
    V[:3, :3] = R.T
    V[:3, 3] = -R.T @ t
    return V


def projection_matrix(intrinsics: PinholeIntrinsics, near_m: float, far_m: float) -> np.ndarray:
    """OpenGL projection matrix, shape (4, 4), that reproduces ``intrinsics`` exactly.

    Pixel ``u`` (centre at integer ``u``) spans NDC ``[2u/W - 1, 2(u+1)/W - 1]``, so
    ``ndc_x = 2 (fx x/z + cx + 0.5) / W - 1`` and ``ndc_y = 1 - 2 (fy y/z + cy + 0.5) / H`` with
    (x, y, z) in the optical frame.
    """
    if not (0.0 < near_m < far_m and math.isfinite(far_m)):
        raise ConfigError(f"need 0 < near_m < far_m < inf, got near_m={near_m}, far_m={far_m}")
    k = intrinsics
    W, H = k.width, k.height
    P = np.zeros((4, 4))
    P[0, 0] = 2.0 * k.fx / W
    P[0, 2] = 1.0 - 2.0 * (k.cx + 0.5) / W
    P[1, 1] = 2.0 * k.fy / H
    P[1, 2] = 2.0 * (k.cy + 0.5) / H - 1.0
    P[2, 2] = -(far_m + near_m) / (far_m - near_m)
    P[2, 3] = -2.0 * far_m * near_m / (far_m - near_m)
    P[3, 2] = -1.0
    return P


def linearize_depth(depth_buffer: np.ndarray, near_m: float, far_m: float) -> np.ndarray:
    """Planar depth [m] from an OpenGL depth buffer in [0, 1]; NaN where the buffer is at the far plane."""
    d = np.asarray(depth_buffer, dtype=np.float64)
    z = far_m * near_m / (far_m - (far_m - near_m) * d)
    z[d >= 1.0 - 1e-7] = np.nan
    return z.astype(np.float32)


def project_points(
    p_base: np.ndarray, intrinsics: PinholeIntrinsics, T_base_camera: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates and planar depth of points.

    Parameters
    ----------
    p_base : np.ndarray
        Points in the base frame [m], shape (N, 3).

    Returns
    -------
    uv : np.ndarray
        Pixel coordinates (u = column, v = row), shape (N, 2).
    z_m : np.ndarray
        Depth along the optical axis [m], shape (N,).
    """
    pts = _points(p_base, "p_base")
    T = check_pose(T_base_camera, "T_base_camera")
    p_cam = (pts - T[:3, 3]) @ T[:3, :3]
    z = p_cam[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = intrinsics.fx * p_cam[:, 0] / z + intrinsics.cx
        v = intrinsics.fy * p_cam[:, 1] / z + intrinsics.cy
    return np.stack([u, v], axis=1), z


def pixel_rays(intrinsics: PinholeIntrinsics) -> tuple[np.ndarray, np.ndarray]:
    """Per-pixel ray slopes ``(x/z, y/z)`` in the optical frame, each shape (H, W)."""
    k = intrinsics
    u = (np.arange(k.width, dtype=np.float64) - k.cx) / k.fx
    v = (np.arange(k.height, dtype=np.float64) - k.cy) / k.fy
    return np.broadcast_to(u[None, :], (k.height, k.width)), np.broadcast_to(v[:, None], (k.height, k.width))


def deproject(
    depth_m: np.ndarray, intrinsics: PinholeIntrinsics, T_base_camera: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Point cloud in the base frame from an organised planar depth image.

    Parameters
    ----------
    depth_m : np.ndarray
        Planar depth [m], shape (H, W); NaN, infinite or non-positive pixels have no point.

    Returns
    -------
    points_base : np.ndarray
        Points [m], shape (N, 3), float64, in row-major pixel order.
    valid : np.ndarray
        Which pixels produced a point, shape (H, W), bool.
    """
    z = np.asarray(depth_m, dtype=np.float64)
    if z.shape != (intrinsics.height, intrinsics.width):
        raise InputError(f"depth_m must have shape {(intrinsics.height, intrinsics.width)}, got {z.shape}")
    T = check_pose(T_base_camera, "T_base_camera")
    with np.errstate(invalid="ignore"):
        valid = (z > 0.0) & (z < np.inf)  # False for NaN
    index = np.flatnonzero(valid)
    zv = z.ravel()[index]
    ray_x, ray_y = (r.ravel()[index] for r in _pixel_rays_cached(intrinsics))
    # p_base = R (z x/z, z y/z, z) + t, one output coordinate at a time, in place (elementwise:
    # an (N, 3) @ (3, 3) matmul is slower here and wakes every BLAS thread)
    R, t = T[:3, :3], T[:3, 3]
    points = np.empty((3, index.size))
    for row in range(3):
        out = points[row]
        np.multiply(ray_x, R[row, 0], out=out)
        out += R[row, 1] * ray_y
        out += R[row, 2]
        out *= zv
        out += t[row]
    return points.T.copy(), valid


@functools.lru_cache(maxsize=16)
def _pixel_rays_cached(intrinsics: PinholeIntrinsics) -> tuple[np.ndarray, np.ndarray]:
    ray_x, ray_y = (np.ascontiguousarray(r) for r in pixel_rays(intrinsics))
    ray_x.flags.writeable = False
    ray_y.flags.writeable = False
    return ray_x, ray_y


def _points(points: np.ndarray, name: str) -> np.ndarray:
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise InputError(f"{name} must be (N, 3), got {pts.shape}")
    return pts


def _check_client(client_id: int) -> None:
    if not p.getConnectionInfo(physicsClientId=client_id)["isConnected"]:
        raise SimulationError(f"pybullet client {client_id} is not connected; create the world first")


# Renderer loaded into each client by select_renderer(). pybullet offers no query for loaded
# plugins, so this remembers them. pybullet reuses the ids of disconnected clients: an entry is
# replaced when select_renderer() is called on an empty client, and dropped by forget_renderer().
_CLIENT_RENDERER: dict[int, RendererName] = {}


def forget_renderer(client_id: int) -> None:
    """Forget the renderer chosen for ``client_id``; call it when disconnecting the client."""
    _CLIENT_RENDERER.pop(client_id, None)


def disconnect_client(client_id: int) -> None:
    """Disconnect a pybullet client and forget its renderer (its id may be reused by the next client)."""
    forget_renderer(client_id)
    if p.getConnectionInfo(physicsClientId=client_id)["isConnected"]:
        p.disconnect(physicsClientId=client_id)


def select_renderer(client_id: int, prefer: RendererChoice = "auto") -> RendererName:
    """Choose the renderer of ``client_id``, loading pybullet's EGL plugin when possible.

    Call it right after connecting, before any body is created: the EGL plugin only sees the
    visual shapes of bodies created after it was loaded (bodies that existed before are
    invisible to it). On a client that already holds bodies it therefore loads nothing and keeps
    what was chosen when the client was empty (the tiny renderer if nothing was).

    ``prefer="tiny"`` never loads the plugin; ``"egl"`` raises if EGL cannot be used; ``"auto"``
    falls back to the tiny renderer with a log line saying why.
    """
    if prefer not in ("auto", "egl", "tiny"):
        raise ConfigError(f"renderer must be one of ['auto', 'egl', 'tiny'], got {prefer!r}")
    _check_client(client_id)
    if p.getNumBodies(physicsClientId=client_id) > 0:
        if prefer == "tiny":
            return "tiny"
        chosen = _CLIENT_RENDERER.get(client_id)
        if chosen == "egl":
            return "egl"
        if prefer == "egl":
            raise SimulationError(
                f"EGL renderer requested for pybullet client {client_id}, which already holds bodies "
                "created without it; call select_renderer(client_id) right after connecting"
            )
        if chosen is None:
            log.info(
                "pybullet client %d already holds bodies and has no EGL plugin; using the tiny renderer "
                "(call select_renderer right after connecting to get the faster EGL renderer)",
                client_id,
            )
            _CLIENT_RENDERER[client_id] = "tiny"
        return "tiny"
    chosen = "tiny" if prefer == "tiny" else _load_egl(client_id, required=prefer == "egl")
    _CLIENT_RENDERER[client_id] = chosen
    return chosen


def _load_egl(client_id: int, *, required: bool) -> RendererName:
    # pybullet ships the plugin as the extension module ``eglRenderer`` (pkgutil.get_loader's
    # file name, via the non-deprecated find_spec).
    spec = importlib.util.find_spec("eglRenderer")
    plugin_id = -1
    if spec is not None and spec.origin:
        plugin_id = p.loadPlugin(spec.origin, "_eglRendererPlugin", physicsClientId=client_id)
    if plugin_id >= 0:
        return "egl"
    reason = "the eglRenderer module is not installed" if spec is None else "the plugin failed to load"
    if required:
        raise SimulationError(
            f"EGL renderer requested but {reason}; install Mesa's EGL (libegl1, libegl-mesa0, "
            "libgl1-mesa-dri, libgbm1) or use renderer='tiny'"
        )
    log.info("pybullet EGL renderer unavailable (%s); using the tiny renderer (about 5x slower)", reason)
    return "tiny"


def check_egl_drawable(client_id: int) -> None:
    """Raise SimulationError if a body has a visual mesh given as vertex arrays.

    pybullet's EGL plugin only loads visual meshes from files: a mesh created with
    ``createVisualShape(GEOM_MESH, vertices=...)`` is invisible to it, and rendering a body whose
    only visual is such a mesh crashes the process. Create such meshes from a file (e.g. an OBJ
    written once) or use the tiny renderer.
    """
    for i in range(p.getNumBodies(physicsClientId=client_id)):
        body = p.getBodyUniqueId(i, physicsClientId=client_id)
        for shape in p.getVisualShapeData(body, physicsClientId=client_id):
            if shape[2] == p.GEOM_MESH and not shape[4]:
                raise SimulationError(
                    f"body {body} (link {shape[1]}) has a visual mesh given as vertex arrays, which "
                    "pybullet's EGL renderer cannot draw (it would be missing from the image, or crash); "
                    "create the visual from a mesh file, or use renderer='tiny'"
                )


_RENDERER_FLAG = {"egl": p.ER_BULLET_HARDWARE_OPENGL, "tiny": p.ER_TINY_RENDERER}


class LinkPoseSource:
    """``T_base_link`` of a link of a pybullet body, read live (forward kinematics of the current joints).

    Parameters
    ----------
    client_id : int
        pybullet client.
    body_id : int
        The robot body; its root link must be the base frame, at the pybullet world origin.
    link_name : str
        URDF link name, e.g. ``"xtion_optical_frame"``.
    """

    def __init__(self, client_id: int, body_id: int, link_name: str):
        _check_client(client_id)
        self.client_id = client_id
        self.body_id = body_id
        self.link_name = link_name
        names = [
            p.getJointInfo(body_id, i, physicsClientId=client_id)[12].decode()
            for i in range(p.getNumJoints(body_id, physicsClientId=client_id))
        ]
        if link_name not in names:
            raise ConfigError(f"body {body_id} has no link {link_name!r}; links: {names}")
        self.link_index = names.index(link_name)
        T_world_root = self._root_pose()
        if not np.allclose(T_world_root, np.eye(4), atol=1e-9):
            raise SimulationError(
                f"body {body_id}'s root link is not at the world origin (pose {T_world_root.tolist()}); "
                "cameras express poses in the base frame = world frame"
            )

    def _root_pose(self) -> np.ndarray:
        pos, orn = p.getBasePositionAndOrientation(self.body_id, physicsClientId=self.client_id)
        dyn = p.getDynamicsInfo(self.body_id, -1, physicsClientId=self.client_id)
        inv_pos, inv_orn = p.invertTransform(dyn[3], dyn[4])
        pos, orn = p.multiplyTransforms(pos, orn, inv_pos, inv_orn)  # inertial -> link frame
        return pose_from_pos_quat(pos, orn)

    def __call__(self) -> np.ndarray:
        state = p.getLinkState(
            self.body_id, self.link_index, computeForwardKinematics=True, physicsClientId=self.client_id
        )
        return pose_from_pos_quat(state[4], state[5])


class PinholeCamera:
    """A pinhole camera rendered by pybullet at the live pose of a frame.

    Parameters
    ----------
    client_id : int
        pybullet client id the scene lives in.
    intrinsics : PinholeIntrinsics
    near_m, far_m : float
        Clipping planes [m]; depth beyond ``far_m`` is "no surface" (NaN).
    pose_source : callable, optional
        ``() -> T_base_camera`` (4, 4), e.g. ``LinkPoseSource(...)`` or ``lambda: robot.link_pose(name)``;
        used when :meth:`render` is called without a pose.
    renderer : {"auto", "egl", "tiny"}
    """

    def __init__(
        self,
        client_id: int,
        intrinsics: PinholeIntrinsics,
        *,
        near_m: float,
        far_m: float,
        pose_source: Callable[[], np.ndarray] | None = None,
        renderer: RendererChoice = "auto",
    ):
        self.client_id = client_id
        self.intrinsics = intrinsics
        self.near_m = float(near_m)
        self.far_m = float(far_m)
        self.pose_source = pose_source
        self._P_flat = projection_matrix(intrinsics, self.near_m, self.far_m).flatten(order="F").tolist()
        self.renderer: RendererName = select_renderer(client_id, renderer)

    def current_pose(self) -> np.ndarray:
        """``T_base_camera`` from the pose source, shape (4, 4)."""
        if self.pose_source is None:
            raise SimulationError("this camera has no pose source; pass T_base_camera to render()")
        return check_pose(self.pose_source(), "T_base_camera")

    def render(self, T_base_camera: np.ndarray | None = None, *, segmentation: bool = False) -> CameraFrame:
        """Render colour, planar depth [m] and (optionally) segmentation at ``T_base_camera``.

        Raises
        ------
        InputError
            The pose is not a finite rigid transform.
        SimulationError
            The client is disconnected or holds no body yet.
        """
        T = self.current_pose() if T_base_camera is None else check_pose(T_base_camera, "T_base_camera")
        _check_client(self.client_id)
        if p.getNumBodies(physicsClientId=self.client_id) == 0:
            raise SimulationError(
                f"pybullet client {self.client_id} holds no bodies: build the scene before rendering"
            )
        if self.renderer == "egl":
            check_egl_drawable(self.client_id)
        k = self.intrinsics
        flags = 0 if segmentation else p.ER_NO_SEGMENTATION_MASK
        _, _, rgba, depth_buffer, seg = p.getCameraImage(
            k.width,
            k.height,
            viewMatrix=view_matrix(T).flatten(order="F").tolist(),
            projectionMatrix=self._P_flat,
            renderer=_RENDERER_FLAG[self.renderer],
            flags=flags,
            physicsClientId=self.client_id,
        )
        rgb = np.asarray(rgba, dtype=np.uint8).reshape(k.height, k.width, 4)[:, :, :3].copy()
        depth_m = linearize_depth(
            np.asarray(depth_buffer).reshape(k.height, k.width), self.near_m, self.far_m
        )
        mask = np.asarray(seg, dtype=np.int32).reshape(k.height, k.width) if segmentation else None
        return CameraFrame(rgb, depth_m, mask, k, T)


def apply_speckle_texture(
    client_id: int, body_id: int, *, seed: int, link_index: int = -1, cells: int = 128
) -> int:
    """Give a body a random grey speckle texture (tinted by its colour); returns the texture id.

    Flat-coloured primitives have no features for stereo matching or for the operator's stereo
    fusion; a real table top does (wood grain, print). ``cells`` x ``cells`` random cells, each
    4 texels, slightly blurred so sub-pixel disparities interpolate smoothly.
    """
    import tempfile

    import cv2

    _check_client(client_id)
    rng = np.random.default_rng(seed)
    noise = rng.random((cells, cells)).astype(np.float32)
    texels = cv2.GaussianBlur(
        cv2.resize(noise, (4 * cells, 4 * cells), interpolation=cv2.INTER_NEAREST), (0, 0), 1.5
    )
    span = max(float(texels.max() - texels.min()), 1e-6)
    image = (90 + 165 * (texels - texels.min()) / span).astype(np.uint8)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "speckle.png"
        cv2.imwrite(str(path), image)
        texture = p.loadTexture(str(path), physicsClientId=client_id)  # read now; the file may go
    if texture < 0:
        raise SimulationError(f"pybullet could not load a texture for body {body_id}")
    p.changeVisualShape(body_id, link_index, textureUniqueId=texture, physicsClientId=client_id)
    return texture


def mesh_visual_shape(
    client_id: int,
    vertices: np.ndarray,
    triangles: np.ndarray,
    *,
    rgba: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0),
    normals: np.ndarray | None = None,
) -> int:
    """A visual shape for a triangle mesh that every renderer draws; returns its id.

    pybullet's EGL plugin only draws visual meshes loaded from files, so the mesh is written once
    as an OBJ file (named by its content, in a per-process temporary directory removed at exit)
    and loaded from there; the tiny renderer draws it the same.

    Parameters
    ----------
    vertices : np.ndarray
        Vertex positions in the link frame [m], shape (V, 3).
    triangles : np.ndarray
        Vertex indices, counter-clockwise seen from outside, shape (T, 3).
    normals : np.ndarray, optional
        Per-vertex unit normals, shape (V, 3).
    """
    v = _points(vertices, "vertices")
    f = np.asarray(triangles)
    if f.ndim != 2 or f.shape[1] != 3 or not np.issubdtype(f.dtype, np.integer):
        raise InputError(f"triangles must be (T, 3) integers, got {f.shape} {f.dtype}")
    if f.size == 0 or f.min() < 0 or f.max() >= len(v):
        raise InputError(f"triangle indices must lie in [0, {len(v) - 1}], got [{f.min()}, {f.max()}]")
    n = None if normals is None else _points(normals, "normals")
    if n is not None and n.shape != v.shape:
        raise InputError(f"normals must have the shape of vertices {v.shape}, got {n.shape}")
    path = _obj_file(v, f.astype(np.int64), n)
    shape = p.createVisualShape(
        p.GEOM_MESH, fileName=str(path), rgbaColor=list(rgba), physicsClientId=client_id
    )
    if shape < 0:
        raise SimulationError(f"pybullet could not create a visual shape from {path}")
    return shape


_MESH_DIR: Path | None = None


def _obj_file(vertices: np.ndarray, triangles: np.ndarray, normals: np.ndarray | None) -> Path:
    global _MESH_DIR
    import atexit
    import hashlib
    import shutil
    import tempfile

    digest = hashlib.sha1(vertices.tobytes() + triangles.tobytes())
    if normals is not None:
        digest.update(normals.tobytes())
    if _MESH_DIR is None:
        _MESH_DIR = Path(tempfile.mkdtemp(prefix="sharedgrasp-meshes-"))
        atexit.register(shutil.rmtree, _MESH_DIR, ignore_errors=True)
    path = _MESH_DIR / f"{digest.hexdigest()}.obj"
    if not path.exists():
        lines = [f"v {x:.9g} {y:.9g} {z:.9g}" for x, y, z in vertices]
        one = triangles + 1
        if normals is not None:
            lines += [f"vn {x:.9g} {y:.9g} {z:.9g}" for x, y, z in normals]
            lines += [f"f {a}//{a} {b}//{b} {c}//{c}" for a, b, c in one]
        else:
            lines += [f"f {a} {b} {c}" for a, b, c in one]
        tmp = path.with_suffix(".tmp")
        tmp.write_text("\n".join(lines) + "\n")
        tmp.replace(path)
    return path
