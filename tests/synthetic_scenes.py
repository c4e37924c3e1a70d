"""Synthetic depth-camera clouds for the perception tests (no simulator needed).

A bottle is a surface of revolution (body, shoulder, neck, cap, closed top) sampled densely, seen
by a pinhole camera: a z-buffer keeps the nearest surface per pixel (so only camera-facing,
unoccluded points survive), and each point gets Gaussian depth noise along its ray with the
Kinect/Xtion axial model of Nguyen, Izadi and Lovell (3DIMPVT 2012):
sigma_z = 0.0012 + 0.0019 (z - 0.4)^2 [m].
"""

from __future__ import annotations

import itertools
from typing import NamedTuple

import numpy as np


class Surface(NamedTuple):
    points: np.ndarray  # (N, 3) [m]
    normals: np.ndarray  # (N, 3), outward unit normals


# Head camera of the robot at neutral pan and the tilt the paper's scenes use: camera at about
# (0.22, 0, 1.37) m looking down at the table.
CAMERA_POSITION_BASE = np.array([0.22, 0.0, 1.37])
TABLE_Z_M = 0.50
CAMERA_TARGET_BASE = np.array([0.72, -0.05, 0.55])
XTION_FOCAL_PX = 570.3  # 640 x 480 depth image
IMAGE_SIZE_PX = (640, 480)


def bottle_profile(diameter_m: float, height_m: float) -> np.ndarray:
    """(z, r) knots of a bottle profile [m]: body, shoulder, neck, cap."""
    r, h = diameter_m / 2, height_m
    return np.array(
        [
            [0.0, r],
            [0.66 * h, r],
            [0.80 * h, 0.55 * r],
            [0.86 * h, 0.42 * r],
            [0.90 * h, 0.42 * r],
            [0.90 * h, 0.48 * r],
            [h, 0.48 * r],
        ]
    )


def revolve(profile: np.ndarray, rng: np.random.Generator, spacing_m: float = 0.0015) -> Surface:
    """Points and outward normals of the surface of revolution of ``profile`` (z, r) plus its top disk."""
    pts, normals = [], []
    for (z0, r0), (z1, r1) in itertools.pairwise(profile):
        length = np.hypot(z1 - z0, r1 - r0)
        mean_r = 0.5 * (r0 + r1)
        n = max(int(2 * np.pi * mean_r * length / spacing_m**2), 10)
        s = rng.random(n)
        theta = rng.random(n) * 2 * np.pi
        rr, zz = r0 + s * (r1 - r0), z0 + s * (z1 - z0)
        pts.append(np.column_stack([rr * np.cos(theta), rr * np.sin(theta), zz]))
        n_radial, n_z = (z1 - z0) / length, -(r1 - r0) / length
        normals.append(np.column_stack([n_radial * np.cos(theta), n_radial * np.sin(theta), np.full(n, n_z)]))
    z_top, r_top = profile[-1]
    n = max(int(np.pi * r_top**2 / spacing_m**2), 10)
    rr = r_top * np.sqrt(rng.random(n))
    theta = rng.random(n) * 2 * np.pi
    pts.append(np.column_stack([rr * np.cos(theta), rr * np.sin(theta), np.full(n, z_top)]))
    normals.append(np.tile([0.0, 0.0, 1.0], (n, 1)))
    return Surface(np.concatenate(pts), np.concatenate(normals))


def box_surface(
    size_m: tuple[float, float, float], rng: np.random.Generator, spacing_m: float = 0.0015
) -> Surface:
    """Points on the surface of a box (x, y, z sizes) standing on z = 0, centred in x and y."""
    sx, sy, sz = size_m
    n = int(2 * (sx * sy + sx * sz + sy * sz) / spacing_m**2)
    p = rng.random((n, 3)) * [sx, sy, sz] - [sx / 2, sy / 2, 0]
    face = rng.integers(0, 6, n)
    axis, side = face // 2, face % 2
    lo, hi = np.array([-sx / 2, -sy / 2, 0]), np.array([sx / 2, sy / 2, sz])
    p[np.arange(n), axis] = np.where(side == 0, lo[axis], hi[axis])
    normal = np.zeros((n, 3))
    normal[np.arange(n), axis] = np.where(side == 0, -1.0, 1.0)
    return Surface(p, normal)


def table_surface(rng: np.random.Generator, spacing_m: float = 0.004) -> Surface:
    xs = np.arange(0.40, 1.10, spacing_m)
    ys = np.arange(-0.50, 0.50, spacing_m)
    X, Y = np.meshgrid(xs, ys)
    pts = np.column_stack([X.ravel(), Y.ravel(), np.full(X.size, TABLE_Z_M)])
    return Surface(pts, np.tile([0.0, 0.0, 1.0], (len(pts), 1)))


def look_at(camera_base: np.ndarray, target_base: np.ndarray) -> np.ndarray:
    """Rotation ``R_base_camera`` of an optical frame (z forward, x right, y down) looking at a target."""
    z = target_base - camera_base
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.column_stack([x, y, z])


def render(
    surfaces: list[tuple[Surface, np.ndarray]],
    rng: np.random.Generator,
    *,
    camera_base: np.ndarray = CAMERA_POSITION_BASE,
    target_base: np.ndarray = CAMERA_TARGET_BASE,
    noise: bool = True,
) -> tuple[np.ndarray, np.ndarray]:
    """Depth-camera view of ``surfaces`` [(Surface in the base frame, colour (3,))]: (points (M, 3), colours (M, 3)).

    Back faces are culled, then a z-buffer keeps the nearest point per pixel.
    """
    pts = np.concatenate([s.points for s, _ in surfaces])
    normals = np.concatenate([s.normals for s, _ in surfaces])
    cols = np.concatenate([np.tile(c, (len(s.points), 1)) for s, c in surfaces])
    facing = np.einsum("ij,ij->i", normals, camera_base - pts) > 0
    pts, cols = pts[facing], cols[facing]
    R = look_at(camera_base, target_base)
    p_cam = (pts - camera_base) @ R
    front = p_cam[:, 2] > 0.1
    p_cam, cols = p_cam[front], cols[front]
    w, h = IMAGE_SIZE_PX
    u = np.floor(XTION_FOCAL_PX * p_cam[:, 0] / p_cam[:, 2] + w / 2).astype(int)
    v = np.floor(XTION_FOCAL_PX * p_cam[:, 1] / p_cam[:, 2] + h / 2).astype(int)
    inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    p_cam, cols, u, v = p_cam[inside], cols[inside], u[inside], v[inside]
    pixel = v * w + u
    order = np.lexsort((p_cam[:, 2], pixel))  # nearest first within each pixel
    first = np.ones(len(order), dtype=bool)
    first[1:] = pixel[order][1:] != pixel[order][:-1]
    keep = order[first]
    p_cam, cols = p_cam[keep], cols[keep]
    if noise:
        depth = p_cam[:, 2]
        sigma = 0.0012 + 0.0019 * (depth - 0.4) ** 2
        p_cam = p_cam * (1.0 + rng.normal(0.0, sigma) / depth)[:, None]
    return p_cam @ R.T + camera_base, cols


def place(surface: Surface, T_base_object: np.ndarray) -> Surface:
    """An object's surface (origin at the base centre, z up) moved to ``T_base_object``."""
    R, t = T_base_object[:3, :3], T_base_object[:3, 3]
    return Surface(surface.points @ R.T + t, surface.normals @ R.T)


def pose(xy_base: tuple[float, float], yaw_rad: float = 0.0) -> np.ndarray:
    """``T_base_object`` of an object standing on the table at ``xy_base``."""
    T = np.eye(4)
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    T[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    T[:3, 3] = [xy_base[0], xy_base[1], TABLE_Z_M]
    return T


PAPER_BOTTLES = {
    # name: (diameter [m], height [m], position (x, y) [m], colour) -- paper section IV.B, read as diameters
    "bottle_red": (0.065, 0.215, (0.70, 0.07), (0.8, 0.1, 0.1)),
    "bottle_green": (0.065, 0.225, (0.74, -0.07), (0.1, 0.7, 0.2)),
    "bottle_blue": (0.060, 0.205, (0.76, -0.23), (0.1, 0.2, 0.8)),
}


def bottle_scene(
    rng: np.random.Generator,
    names: tuple[str, ...] = tuple(PAPER_BOTTLES),
    *,
    jitter_m: float = 0.0,
    extra: list[tuple[Surface, np.ndarray]] | None = None,
    noise: bool = True,
) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """The paper's bottles on the table: (points (M, 3), colours (M, 3), name -> T_base_object)."""
    surfaces = [(table_surface(rng), np.array([0.6, 0.5, 0.3]))]
    poses = {}
    for name in names:
        d, h, xy, colour = PAPER_BOTTLES[name]
        xy = np.asarray(xy) + rng.uniform(-jitter_m, jitter_m, 2)
        poses[name] = pose(tuple(xy), rng.uniform(0, 2 * np.pi))
        surfaces.append((place(revolve(bottle_profile(d, h), rng, 0.001), poses[name]), np.asarray(colour)))
    surfaces.extend(extra or [])
    points, colours = render(surfaces, rng, noise=noise)
    return points, colours, poses


def captured_template(name: str, points: np.ndarray, colours: np.ndarray, voxel_size_m: float = 0.003):
    """``(template, cluster)``: the template the builder makes of a one-object scene cloud seen
    from :data:`CAMERA_POSITION_BASE` (segmented, its axis fitted from the cap, captured), and the
    object's segmented cluster."""
    from sharedgrasp.perception.axis import estimate_axis
    from sharedgrasp.perception.library import template_from_capture
    from sharedgrasp.perception.segmentation import Segmenter

    seg = Segmenter().segment(points, colours)
    (cluster,) = seg.clusters
    axis = estimate_axis(cluster.points_base, direction_base=seg.plane_base[:3])
    T_camera = np.eye(4)
    T_camera[:3, 3] = CAMERA_POSITION_BASE
    template = template_from_capture(
        name,
        cluster.points_base,
        axis_point_base=axis.point_base,
        axis_direction_base=axis.direction_base,
        plane_base=seg.plane_base,
        T_base_camera=T_camera,
        voxel_size_m=voxel_size_m,
    )
    return template, cluster
