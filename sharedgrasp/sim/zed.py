"""Simulated ZED Mini: the head's stereo camera, whose left/right images are the operator's view.

Figures (Stereolabs, "What is the camera focal length and field of view?", support article, valid
for the ZED and the ZED Mini, which differ only in baseline; ZED Mini data sheet, 2018):

=========  ===========  ==============  =========  ============
mode       image [px]   focal [px]      H x V FoV  frame rate
=========  ===========  ==============  =========  ============
HD2K       2208 x 1242  1400            76 x 47    15 fps
HD1080     1920 x 1080  1400            69 x 42    30 fps
HD720      1280 x 720   700             85 x 54    60 fps
WVGA       672 x 376    350             87 x 56    100 fps
=========  ===========  ==============  =========  ============

Baseline 63 mm, depth range 0.1-15 m (Stereolabs, "Depth Settings"). The baseline is not restated
here: it is the distance between ``zed_left_optical_frame`` and ``zed_right_optical_frame`` in the
robot description. Images are ideal and rectified (the two optical frames are parallel), so a
pixel's disparity is ``f b / z``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from sharedgrasp.errors import ConfigError
from sharedgrasp.sim.camera import CameraFrame, PinholeCamera, PinholeIntrinsics, RendererChoice, deproject


@dataclass(frozen=True)
class ZedMode:
    """One ZED video mode: image size [px], nominal focal length [px], frame rate [1/s]."""

    name: str
    width: int
    height: int
    focal_px: float
    fps: int

    def intrinsics(self) -> PinholeIntrinsics:
        return PinholeIntrinsics.from_focal(self.width, self.height, self.focal_px)


ZED_MODES: dict[str, ZedMode] = {
    m.name: m
    for m in (
        ZedMode("HD2K", 2208, 1242, 1400.0, 15),
        ZedMode("HD1080", 1920, 1080, 1400.0, 30),
        ZedMode("HD720", 1280, 720, 700.0, 60),
        ZedMode("WVGA", 672, 376, 350.0, 100),
    )
}


def zed_mode(name: str) -> ZedMode:
    """The mode called ``name``; ConfigError listing the valid modes otherwise."""
    if name not in ZED_MODES:
        raise ConfigError(f"unknown ZED Mini mode {name!r}; valid modes: {list(ZED_MODES)}")
    return ZED_MODES[name]


@dataclass(frozen=True)
class ZedConfig:
    """ZED Mini settings: video ``mode`` and the rendering clip planes [m] (its depth range)."""

    mode: str = "HD720"
    near_m: float = 0.1
    far_m: float = 15.0

    def validate(self) -> None:
        zed_mode(self.mode)
        if not 0.0 < self.near_m < self.far_m:
            raise ConfigError(f"need 0 < near_m < far_m, got near_m={self.near_m}, far_m={self.far_m}")


@dataclass(frozen=True)
class StereoFrame:
    """A left/right pair rendered at the same instant."""

    left: CameraFrame
    right: CameraFrame

    @property
    def baseline_m(self) -> float:
        """Distance between the two optical centres [m]."""
        return float(np.linalg.norm(self.left.T_base_camera[:3, 3] - self.right.T_base_camera[:3, 3]))


class ZedMini:
    """The ZED Mini: two pinhole cameras at the live poses of the left and right optical frames.

    Parameters
    ----------
    client_id : int
        pybullet client of the scene.
    left_pose_source, right_pose_source : callable
        ``() -> T_base_camera`` (4, 4) of ``zed_left_optical_frame`` / ``zed_right_optical_frame``,
        e.g. ``lambda: robot.link_pose("zed_left_optical_frame")``.
    config : ZedConfig
    renderer : {"auto", "egl", "tiny"}
    """

    def __init__(
        self,
        client_id: int,
        left_pose_source: Callable[[], np.ndarray],
        right_pose_source: Callable[[], np.ndarray],
        config: ZedConfig | None = None,
        *,
        renderer: RendererChoice = "auto",
    ):
        self.config = config or ZedConfig()
        self.config.validate()
        self.mode = zed_mode(self.config.mode)
        k = self.mode.intrinsics()
        cfg = self.config
        self.left = PinholeCamera(
            client_id, k, near_m=cfg.near_m, far_m=cfg.far_m, pose_source=left_pose_source, renderer=renderer
        )
        self.right = PinholeCamera(
            client_id, k, near_m=cfg.near_m, far_m=cfg.far_m, pose_source=right_pose_source, renderer=renderer
        )

    @classmethod
    def on_robot(
        cls, robot, config: ZedConfig | None = None, *, renderer: RendererChoice = "auto"
    ) -> ZedMini:
        """A ZED Mini on ``robot`` (anything with ``client`` and ``link_pose(name) -> T_base_link``)."""
        return cls(
            robot.client,
            lambda: robot.link_pose("zed_left_optical_frame"),
            lambda: robot.link_pose("zed_right_optical_frame"),
            config,
            renderer=renderer,
        )

    @property
    def intrinsics(self) -> PinholeIntrinsics:
        return self.left.intrinsics

    def capture(self, *, segmentation: bool = False) -> StereoFrame:
        """Render the left and right images at the current head pose."""
        return StereoFrame(
            self.left.render(segmentation=segmentation), self.right.render(segmentation=segmentation)
        )

    def capture_left(self, *, segmentation: bool = False) -> CameraFrame:
        """Render the left image only (the monocular LCD view)."""
        return self.left.render(segmentation=segmentation)


# The disparity error of the ZED's stereo matching, one standard deviation [px]. Assumed: a
# quarter pixel is the sub-pixel precision semi-global matchers reach on textured surfaces
# (Hirschmueller, IEEE TPAMI 30:328, 2008, reports sub-pixel disparities without one figure; not
# verified). Ortiz, Cabrera & Goncalves (ELCVIA 17:1, 2018) measured the ZED's depth RMS error
# growing with the square of the distance, as the model below does (their coefficients not
# verified here).
DISPARITY_SD_PX = 0.25


@dataclass(frozen=True)
class ZedDepthFrame:
    """One depth map of the ZED's left camera, as its SDK gives it: ``depth_m`` (H, W) [m] (planar,
    NaN where there is none), ``points_base`` (N, 3) [m] (base frame, the pixels with a depth)
    and the left optical frame's pose ``T_base_camera``."""

    depth_m: np.ndarray
    points_base: np.ndarray
    T_base_camera: np.ndarray


class ZedDepth:
    """Depth from the ZED Mini's stereo pair: the left camera's depth with the stereo error.

    A pixel's disparity is ``d = f b / z``; an error of ``DISPARITY_SD_PX`` in it moves the depth
    by ``z^2 sd / (f b)`` (f the focal length [px], b the baseline [m]): 2.8 mm at 0.7 m in HD720.
    The rendered depth is exact, so the error is drawn per pixel, seeded; pixels outside the ZED's
    depth range have none."""

    def __init__(self, zed: ZedMini, *, seed: int = 0, disparity_sd_px: float = DISPARITY_SD_PX):
        if not (np.isfinite(disparity_sd_px) and disparity_sd_px >= 0.0):
            raise ConfigError(f"disparity_sd_px must be a finite value >= 0, got {disparity_sd_px}")
        self.zed = zed
        self.disparity_sd_px = float(disparity_sd_px)
        self.rng = np.random.default_rng(seed)
        self._baseline_m = float(
            np.linalg.norm(zed.left.current_pose()[:3, 3] - zed.right.current_pose()[:3, 3])
        )

    def depth_sd_m(self, depth_m: np.ndarray) -> np.ndarray:
        """The depth error's standard deviation [m] at planar depths ``depth_m`` [m]."""
        f_px = self.zed.intrinsics.fx
        return np.square(depth_m) * self.disparity_sd_px / (f_px * self._baseline_m)

    def capture(self) -> ZedDepthFrame:
        frame = self.zed.capture_left()
        z = frame.depth_m.astype(np.float64)
        z = z + self.rng.standard_normal(z.shape) * self.depth_sd_m(np.nan_to_num(z))
        cfg = self.zed.config
        with np.errstate(invalid="ignore"):
            z[~((z >= cfg.near_m) & (z <= cfg.far_m))] = np.nan
        points, _ = deproject(z, frame.intrinsics, frame.T_base_camera)
        return ZedDepthFrame(z, points, frame.T_base_camera)
