"""Simulated ASUS Xtion (PrimeSense structured light): noisy depth, its artefacts, and the point cloud.

The Xtion shares the PrimeSense design of the Kinect v1 (IR projector + IR camera, 640x480 depth,
58 x 45 degree field of view, 0.8-3.5 m specified range, depth from the disparity of a projected
speckle pattern). Its measurement model here, applied to the exact depth rendered by pybullet:

* lateral noise: each pixel reads the depth of a pixel displaced by a Gaussian of
  ``sigma_L [px] = 0.8 + 0.035 theta / (pi/2 - theta)`` (Nguyen, Izadi & Lovell, "Modeling Kinect
  Sensor Noise for Improved 3D Reconstruction and Tracking", 3DIMPVT 2012, eq. for sigma_L),
  theta = angle between the surface normal and the viewing ray;
* axial noise: ``sigma_z [m] = 0.0012 + 0.0019 (z - 0.4)^2 + 0.0001 / sqrt(z) * theta^2 / (pi/2 - theta)^2``
  (Nguyen et al. 2012, eq. for sigma_z; the angle term matters above about 60 degrees);
* disparity quantisation: depth comes from a disparity ``d = f b / z`` resolved to 1/8 px
  (Khoshelham & Oude Elberink, "Accuracy and Resolution of Kinect Depth Data for Indoor Mapping
  Applications", Sensors 12(2), 2012: baseline about 75 mm, 1/8 px disparity steps). Nguyen's
  sigma_z was measured on the quantised output of the real sensor, so the Gaussian added before
  quantisation has variance ``sigma_z^2 - step_z^2 / 12`` (Sheppard's correction, step_z = the
  depth step at z) and the output's spread is Nguyen's sigma_z;
* artefacts: no depth where the matcher's window straddles a depth discontinuity (a disparity
  jump of more than ``edge_jump_px`` within ``edge_dropout_radius_px``), in the projector's
  shadow (background beside a nearer edge that the projector, ``baseline_m`` to the right of the
  IR camera, cannot light), at grazing incidence (``max_incidence_deg``), and outside
  0.8-3.5 m. The last three thresholds are model choices, not fitted figures.

Every Xtion owns a seeded generator: the same seed gives the same sequence of clouds.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from sharedgrasp.errors import ConfigError
from sharedgrasp.sim.camera import (
    PinholeCamera,
    PinholeIntrinsics,
    RendererChoice,
    deproject,
    pixel_rays,
    project_points,
)


@dataclass(frozen=True)
class XtionConfig:
    """Parameters of the simulated Xtion (defaults: the ASUS Xtion Pro Live data sheet and the papers above)."""

    width: int = 640
    height: int = 480
    hfov_deg: float = 58.0
    vfov_deg: float = 45.0
    min_range_m: float = 0.8
    max_range_m: float = 3.5
    baseline_m: float = 0.075  # projector - IR camera (Khoshelham & Oude Elberink 2012)
    disparity_step_px: float = 0.125  # 1/8 px sub-pixel disparity (ibid.)
    noise: bool = True  # lateral + axial noise and quantisation; False gives the exact depth
    max_incidence_deg: float = 75.0
    edge_jump_px: float = 1.0
    edge_dropout_radius_px: int = 1
    projector_shadow: bool = True
    near_m: float = 0.3  # rendering clip planes: the head shell lies within 5 cm of the lens
    far_m: float = 8.0

    def validate(self) -> None:
        if self.width < 2 or self.height < 2:
            raise ConfigError(f"width and height must be >= 2 px, got {self.width}x{self.height}")
        if not (0.0 < self.near_m < self.min_range_m < self.max_range_m < self.far_m):
            raise ConfigError(
                "need 0 < near_m < min_range_m < max_range_m < far_m, got "
                f"{self.near_m}, {self.min_range_m}, {self.max_range_m}, {self.far_m}"
            )
        if self.baseline_m <= 0 or self.disparity_step_px < 0:
            raise ConfigError(
                f"baseline_m must be > 0 and disparity_step_px >= 0, got {self.baseline_m}, {self.disparity_step_px}"
            )
        if not 0.0 < self.max_incidence_deg <= 90.0:
            raise ConfigError(f"max_incidence_deg must be in (0, 90], got {self.max_incidence_deg}")
        if self.edge_jump_px <= 0 or self.edge_dropout_radius_px < 0:
            raise ConfigError(
                f"edge_jump_px must be > 0 and edge_dropout_radius_px >= 0, got "
                f"{self.edge_jump_px}, {self.edge_dropout_radius_px}"
            )

    def intrinsics(self) -> PinholeIntrinsics:
        return PinholeIntrinsics.from_fov(
            self.width, self.height, math.radians(self.hfov_deg), math.radians(self.vfov_deg)
        )


def axial_sigma_m(z_m: np.ndarray, theta_rad: np.ndarray) -> np.ndarray:
    """Nguyen et al. 2012 axial noise sigma_z(z, theta) [m] at depth ``z_m`` [m] and incidence ``theta_rad``."""
    theta = np.minimum(theta_rad, math.pi / 2 - 1e-3)
    angle_term = 0.0001 / np.sqrt(z_m) * theta**2 / (math.pi / 2 - theta) ** 2
    return 0.0012 + 0.0019 * (z_m - 0.4) ** 2 + angle_term


def lateral_sigma_px(theta_rad: np.ndarray) -> np.ndarray:
    """Nguyen et al. 2012 lateral noise sigma_L(theta) [px]."""
    theta = np.minimum(theta_rad, math.pi / 2 - 1e-3)
    return 0.8 + 0.035 * theta / (math.pi / 2 - theta)


class XtionNoiseModel:
    """Turns an exact planar depth image into what the Xtion would report (NaN = no return).

    Parameters
    ----------
    config : XtionConfig
    intrinsics : PinholeIntrinsics
        Of the depth images given to :meth:`apply`.
    """

    def __init__(self, config: XtionConfig, intrinsics: PinholeIntrinsics):
        config.validate()
        self.config = config
        self.intrinsics = intrinsics
        self.fb_px_m = intrinsics.fx * config.baseline_m  # disparity d [px] = fb / z
        ray_x, ray_y = pixel_rays(intrinsics)
        self._ray_x, self._ray_y = ray_x.astype(np.float32), ray_y.astype(np.float32)
        self._ray_norm2 = self._ray_x**2 + self._ray_y**2 + 1.0
        self._rows = np.arange(intrinsics.height)[:, None]
        self._cols = np.arange(intrinsics.width)[None, :]
        r = config.edge_dropout_radius_px
        self._window = np.ones((2 * r + 1, 2 * r + 1), np.uint8)

    def depth_step_m(self, z_m: np.ndarray) -> np.ndarray:
        """Depth resolution [m] at ``z_m``: one disparity step, ``z^2 step / (f b)``."""
        return z_m**2 * self.config.disparity_step_px / self.fb_px_m

    def incidence_rad(self, depth_m: np.ndarray) -> np.ndarray:
        """Angle between surface normal and viewing ray per pixel [rad], shape (H, W), float32; NaN where unknown.

        The normal is the cross product of the point differences along the row and the column,
        each taken towards the neighbour of nearer depth (forward or backward), so a pixel beside
        a depth discontinuity gets the normal of its own surface, not one smeared across the step.
        """
        z = np.asarray(depth_m, dtype=np.float32)
        rx, ry = self._ray_x, self._ray_y
        P = (rx * z, ry * z, z)
        du = _one_sided_differences(P, axis=1)
        dv = _one_sided_differences(P, axis=0)
        nx = du[1] * dv[2] - du[2] * dv[1]
        ny = du[2] * dv[0] - du[0] * dv[2]
        nz = du[0] * dv[1] - du[1] * dv[0]
        # |n . ray| / (|n| |ray|) with ray = (x/z, y/z, 1) per pixel
        dot = np.abs(nx * rx + ny * ry + nz)
        norm = np.sqrt((nx * nx + ny * ny + nz * nz) * self._ray_norm2)
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.arccos(np.minimum(dot / norm, 1.0))

    def dropout_mask(self, depth_m: np.ndarray, theta_rad: np.ndarray) -> np.ndarray:
        """Pixels without a return from the artefacts (edges, projector shadow, grazing), shape (H, W) bool."""
        cfg = self.config
        surface = np.isfinite(depth_m)
        with np.errstate(invalid="ignore"):
            disparity = np.nan_to_num(np.float32(self.fb_px_m) / depth_m, nan=0.0).astype(
                np.float32, copy=False
            )
        # The matcher's window straddles a discontinuity (no surface counts as disparity 0).
        spread = cv2.dilate(disparity, self._window) - cv2.erode(disparity, self._window)
        lost = spread > cfg.edge_jump_px
        if cfg.projector_shadow:
            lost |= self._projector_shadow(disparity, surface)
        lost |= ~(theta_rad <= math.radians(cfg.max_incidence_deg))  # also NaN incidence
        return lost | ~surface

    def _projector_shadow(self, disparity: np.ndarray, surface: np.ndarray) -> np.ndarray:
        """Surface the projector (``baseline_m`` along +x) cannot light.

        A point at column u with disparity d appears at column ``u - d`` in the projector's image;
        it is lit only if no pixel to its right maps to a column left of it (a nearer surface
        would then block the projector's ray).
        """
        cols = np.arange(disparity.shape[1], dtype=np.float32)[None, :]
        u_projector = np.where(surface, cols - disparity, np.inf)
        right_min = np.minimum.accumulate(u_projector[:, ::-1], axis=1)[:, ::-1]
        blocked = np.full_like(surface, False)
        blocked[:, :-1] = right_min[:, 1:] < u_projector[:, :-1] - 1e-3
        return blocked & surface

    def apply(self, depth_m: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Measured depth [m], shape (H, W), float32, NaN where the Xtion returns nothing."""
        return self.measure(depth_m, rng)[0]

    def measure(self, depth_m: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """Measured depth [m] (H, W) float32 (NaN = no return), and for each pixel the flat index of
        the rendered pixel its depth was read from (lateral noise), shape (H, W), intp."""
        cfg = self.config
        z_true = np.asarray(depth_m, dtype=np.float32)
        H, W = z_true.shape
        theta = self.incidence_rad(z_true)
        lost = self.dropout_mask(z_true, theta)
        source = np.arange(H * W).reshape(H, W)
        z = z_true
        if cfg.noise:
            source = self._lateral_source(theta, rng)
            z, theta, lost = z_true.flat[source], theta.flat[source], lost.flat[source]
            sigma = axial_sigma_m(z, theta)
            step = self.depth_step_m(z)
            sigma_pre = np.sqrt(np.maximum(sigma * sigma - step * step / 12.0, 0.0))
            z = z + sigma_pre * rng.standard_normal(z.shape, dtype=np.float32)
            if cfg.disparity_step_px > 0:
                with np.errstate(divide="ignore", invalid="ignore"):
                    d_steps = np.rint(self.fb_px_m / (cfg.disparity_step_px * z))
                    z = self.fb_px_m / (cfg.disparity_step_px * d_steps)
        lost |= ~((z >= cfg.min_range_m) & (z <= cfg.max_range_m))
        z = z.astype(np.float32, copy=True)
        z[lost] = np.nan
        return z, source

    def _lateral_source(self, theta: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Each pixel reads a neighbour displaced by N(0, sigma_L) px (nearest pixel): flat indices (H, W)."""
        H, W = theta.shape
        # Nguyen's fit holds up to grazing incidence, beyond which the surface returns nothing
        # itself; capping theta there keeps sigma_L (which diverges at 90 deg) at about 1 px.
        theta_max = np.float32(math.radians(self.config.max_incidence_deg))
        sigma = lateral_sigma_px(np.minimum(np.nan_to_num(theta, nan=0.0), theta_max))
        shift = np.rint(sigma * rng.standard_normal((2, H, W), dtype=np.float32)).astype(np.intp)
        rows = np.clip(self._rows + shift[0], 0, H - 1)
        cols = np.clip(self._cols + shift[1], 0, W - 1)
        return rows * W + cols


def _one_sided_differences(P: tuple[np.ndarray, ...], axis: int) -> tuple[np.ndarray, ...]:
    """Per pixel, the difference of (x, y, z) towards the neighbour along ``axis`` whose depth is
    nearer to the pixel's own (forward or backward; NaN where neither neighbour exists)."""

    def shifted(A: np.ndarray, forward: bool) -> np.ndarray:
        out = np.full_like(A, np.nan)
        inner = [slice(None), slice(None)]
        other = [slice(None), slice(None)]
        inner[axis], other[axis] = (
            (slice(0, -1), slice(1, None)) if forward else (slice(1, None), slice(0, -1))
        )
        out[tuple(inner)] = A[tuple(other)] - A[tuple(inner)]
        if not forward:
            out = -out  # backward differences oriented like forward ones
        return out

    fwd = tuple(shifted(A, True) for A in P)
    bwd = tuple(shifted(A, False) for A in P)
    use_fwd = np.nan_to_num(np.abs(fwd[2]), nan=np.inf) <= np.nan_to_num(np.abs(bwd[2]), nan=np.inf)
    return tuple(np.where(use_fwd, f, b) for f, b in zip(fwd, bwd, strict=True))


@dataclass(frozen=True)
class XtionFrame:
    """One Xtion capture.

    Attributes
    ----------
    depth_m : np.ndarray
        Organised depth image [m], shape (H, W), float32, NaN = no return.
    rgb : np.ndarray
        Colour registered to the depth image, shape (H, W, 3), uint8.
    intrinsics : PinholeIntrinsics
    T_base_camera : np.ndarray
        ``xtion_optical_frame`` in the base frame, shape (4, 4).
    points_base : np.ndarray
        The cloud in the base frame [m], shape (N, 3), float64, in row-major order of the finite
        pixels of ``depth_m``.
    colors : np.ndarray
        Colours of ``points_base`` in [0, 1], shape (N, 3), float64.
    segmentation : np.ndarray or None
        Ground-truth pybullet body id of the surface each pixel's depth was measured on, shape (H, W),
        int32 (-1 background), if asked for.
    """

    depth_m: np.ndarray
    rgb: np.ndarray
    intrinsics: PinholeIntrinsics
    T_base_camera: np.ndarray
    points_base: np.ndarray
    colors: np.ndarray
    segmentation: np.ndarray | None = None

    @property
    def valid(self) -> np.ndarray:
        """Pixels that produced a point, shape (H, W), bool."""
        return np.isfinite(self.depth_m)


class Xtion:
    """The head's ASUS Xtion: renders, applies :class:`XtionNoiseModel`, deprojects to the base frame.

    Parameters
    ----------
    client_id : int
        pybullet client of the scene.
    pose_source : callable
        ``() -> T_base_camera`` (4, 4) of ``xtion_optical_frame``, e.g.
        ``LinkPoseSource(client, robot_id, "xtion_optical_frame")`` or ``lambda: robot.link_pose(...)``.
    config : XtionConfig
    seed : int
        Seed of this camera's noise generator.
    renderer : {"auto", "egl", "tiny"}
    """

    def __init__(
        self,
        client_id: int,
        pose_source: Callable[[], np.ndarray],
        config: XtionConfig | None = None,
        *,
        seed: int = 0,
        renderer: RendererChoice = "auto",
    ):
        self.config = config or XtionConfig()
        self.config.validate()
        self.camera = PinholeCamera(
            client_id,
            self.config.intrinsics(),
            near_m=self.config.near_m,
            far_m=self.config.far_m,
            pose_source=pose_source,
            renderer=renderer,
        )
        self.noise = XtionNoiseModel(self.config, self.camera.intrinsics)
        self.rng = np.random.default_rng(seed)

    @classmethod
    def on_robot(
        cls, robot, config: XtionConfig | None = None, *, seed: int = 0, renderer: RendererChoice = "auto"
    ) -> Xtion:
        """The Xtion on ``robot`` (anything with ``client`` and ``link_pose(name) -> T_base_link``)."""
        return cls(
            robot.client, lambda: robot.link_pose("xtion_optical_frame"), config, seed=seed, renderer=renderer
        )

    @property
    def intrinsics(self) -> PinholeIntrinsics:
        return self.camera.intrinsics

    def sees(self, p_base_m: np.ndarray) -> bool:
        """Whether a point [m] (base frame) lies inside the image and the depth range at the live
        head pose (occlusion aside): a head that moves can look away from an object."""
        uv, z_m = project_points(np.reshape(p_base_m, (1, 3)), self.intrinsics, self.camera.current_pose())
        k, (u, v), z = self.intrinsics, uv[0], float(z_m[0])
        in_range = self.config.min_range_m <= z <= self.config.max_range_m
        return bool(in_range and 0.0 <= u <= k.width - 1 and 0.0 <= v <= k.height - 1)

    def capture(self, *, segmentation: bool = False) -> XtionFrame:
        """Render at the live head pose and return the measured depth image and cloud."""
        frame = self.camera.render(segmentation=segmentation)
        depth, source = self.noise.measure(frame.depth_m, self.rng)
        points, valid = deproject(depth, frame.intrinsics, frame.T_base_camera)
        colors = frame.rgb[valid].astype(np.float64) / 255.0
        # Labels of the surface each measured depth came from (lateral noise moves it).
        labels = None if frame.segmentation is None else frame.segmentation.flat[source]
        return XtionFrame(depth, frame.rgb, frame.intrinsics, frame.T_base_camera, points, colors, labels)
