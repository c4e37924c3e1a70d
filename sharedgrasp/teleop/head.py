"""Head tracking: the robot's 2-DOF head follows the operator's HMD yaw and pitch (paper, section II).

The HMD reports its orientation ``q_tracker_hmd`` (x, y, z, w) in the tracking space of the VR
system. With OpenVR (the paper's HTC Vive) that space is right-handed with +y up and the user
initially facing -z, and the HMD looks along its own -z with +y up. ``R_base_tracker`` maps
tracking-space axes to the robot base frame (x forward, y left, z up); by default it is the arm
mapping's calibration (:class:`~sharedgrasp.teleop.mapping.MappingConfig`), so head and hand share
one tracker frame.

The head has no roll: the gaze direction's azimuth becomes the pan (``head_1_joint``, about the
vertical, positive to the left) and its elevation the tilt (``head_2_joint``, positive up), each
clamped to the joint limits read from the robot description, and moved at most at the joints'
speed limits per control tick (:meth:`HeadTracker.update`). A session whose operator wears a
tracked headset (``run --device openvr`` under SC or HMD) drives the head this way
(:class:`sharedgrasp.pipeline.Session`). The simulated experiments fix the head at a predefined
angle instead (paper, section IV): mode ``"fixed"``, or simply no tracker.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np
from scipy.spatial.transform import Rotation

from sharedgrasp.errors import AssetError, ConfigError, InputError
from sharedgrasp.geometry import check_rotation
from sharedgrasp.paths import ROBOT_URDF, asset_path
from sharedgrasp.teleop.mapping import MappingConfig

PAN_JOINT = "head_1_joint"
TILT_JOINT = "head_2_joint"

# Tracking space -> base, as calibrated for the arm's motion mapping (OpenVR by default).
R_BASE_TRACKER_DEFAULT = Rotation.from_quat(MappingConfig().q_base_tracker).as_matrix()
HMD_VIEW_AXIS = np.array([0.0, 0.0, -1.0])  # OpenVR: the HMD looks along its -z

HeadMode = Literal["track", "fixed"]


@dataclass(frozen=True)
class JointRange:
    """Position limits [rad] and speed limit [rad/s] of one head joint."""

    lower_rad: float
    upper_rad: float
    velocity_rps: float

    def clip(self, angle_rad: float) -> float:
        return min(max(angle_rad, self.lower_rad), self.upper_rad)


@dataclass(frozen=True)
class HeadLimits:
    """Limits of the pan (``head_1_joint``) and tilt (``head_2_joint``) joints."""

    pan: JointRange
    tilt: JointRange

    @classmethod
    def from_urdf(cls, urdf_path: str | Path | None = None) -> HeadLimits:
        """Read the head joints' ``<limit>`` from the robot description (the shipped one by default)."""
        path = Path(urdf_path) if urdf_path else asset_path(*ROBOT_URDF)
        try:
            root = ET.parse(path).getroot()
        except (OSError, ET.ParseError) as exc:
            raise AssetError(f"cannot read robot description {path}: {exc}") from exc
        ranges = {}
        for name in (PAN_JOINT, TILT_JOINT):
            limit = root.find(f"./joint[@name='{name}']/limit")
            if limit is None:
                raise AssetError(f"{path}: joint {name!r} with a <limit> not found")
            ranges[name] = JointRange(
                float(limit.get("lower")), float(limit.get("upper")), float(limit.get("velocity"))
            )
        return cls(ranges[PAN_JOINT], ranges[TILT_JOINT])


@dataclass(frozen=True)
class HeadCommand:
    """Head joint targets [rad]; ``clamped`` is True when a limit cut the requested angle."""

    pan_rad: float
    tilt_rad: float
    clamped: bool


def hmd_yaw_pitch(
    q_tracker_hmd: np.ndarray, R_base_tracker: np.ndarray = R_BASE_TRACKER_DEFAULT
) -> tuple[float, float]:
    """Azimuth (yaw, left positive) and elevation (pitch, up positive) [rad] of the HMD's gaze in the base frame.

    Parameters
    ----------
    q_tracker_hmd : array_like
        HMD orientation in the tracking space, quaternion (x, y, z, w), shape (4,).
    """
    q = np.asarray(q_tracker_hmd, dtype=float)
    if q.shape != (4,) or not np.all(np.isfinite(q)) or np.linalg.norm(q) < 1e-9:
        raise InputError(f"q_tracker_hmd must be a finite non-zero quaternion (x, y, z, w), got {q.tolist()}")
    gaze = R_base_tracker @ Rotation.from_quat(q).apply(HMD_VIEW_AXIS)
    return math.atan2(gaze[1], gaze[0]), math.atan2(gaze[2], math.hypot(gaze[0], gaze[1]))


class HeadTracker:
    """Maps HMD orientations to head pan/tilt targets.

    Parameters
    ----------
    limits : HeadLimits
        From :meth:`HeadLimits.from_urdf`.
    mode : {"track", "fixed"}
        ``"track"`` follows the HMD; ``"fixed"`` always returns ``fixed_pan_tilt_rad``.
    fixed_pan_tilt_rad : (float, float)
        The predefined angle [rad] (a scene's ``[head]`` table); must lie within the limits.
    R_base_tracker : np.ndarray
        Tracking-space axes in the base frame, shape (3, 3); the arm mapping's calibration by default.
    """

    def __init__(
        self,
        limits: HeadLimits,
        *,
        mode: HeadMode = "track",
        fixed_pan_tilt_rad: tuple[float, float] = (0.0, 0.0),
        R_base_tracker: np.ndarray = R_BASE_TRACKER_DEFAULT,
    ):
        if mode not in ("track", "fixed"):
            raise ConfigError(f"head mode must be 'track' or 'fixed', got {mode!r}")
        pan, tilt = (float(a) for a in fixed_pan_tilt_rad)
        if limits.pan.clip(pan) != pan or limits.tilt.clip(tilt) != tilt:
            raise ConfigError(
                f"fixed head angle (pan {pan}, tilt {tilt}) rad is outside the limits: pan "
                f"[{limits.pan.lower_rad}, {limits.pan.upper_rad}], tilt [{limits.tilt.lower_rad}, {limits.tilt.upper_rad}]"
            )
        R = check_rotation(R_base_tracker, "R_base_tracker")
        self.limits = limits
        self.mode: HeadMode = mode
        self.fixed = HeadCommand(pan, tilt, False)
        self.R_base_tracker = R
        self.yaw_offset_rad = 0.0
        self._last: HeadCommand | None = None

    def start_at(self, pan_rad: float, tilt_rad: float) -> None:
        """Take the head's current angles [rad] as the last command, so the first :meth:`update`
        moves from where the head is at the joints' speed limits instead of jumping."""
        self._last = HeadCommand(
            self.limits.pan.clip(float(pan_rad)), self.limits.tilt.clip(float(tilt_rad)), False
        )

    def recenter(self, q_tracker_hmd: np.ndarray) -> None:
        """Make the operator's current heading the robot's straight-ahead (yaw only; pitch stays level-referenced)."""
        self.yaw_offset_rad = hmd_yaw_pitch(q_tracker_hmd, self.R_base_tracker)[0]
        self._last = None

    def target(self, q_tracker_hmd: np.ndarray | None) -> HeadCommand:
        """Head targets for an HMD orientation (ignored, and may be None, in fixed mode)."""
        if self.mode == "fixed":
            return self.fixed
        if q_tracker_hmd is None:
            raise InputError(
                "head tracking needs the HMD orientation, got None; use mode='fixed' without an HMD"
            )
        yaw, pitch = hmd_yaw_pitch(q_tracker_hmd, self.R_base_tracker)
        yaw = (yaw - self.yaw_offset_rad + math.pi) % (2.0 * math.pi) - math.pi
        pan, tilt = self.limits.pan.clip(yaw), self.limits.tilt.clip(pitch)
        return HeadCommand(pan, tilt, pan != yaw or tilt != pitch)

    def update(self, q_tracker_hmd: np.ndarray | None, dt_s: float) -> HeadCommand:
        """Like :meth:`target`, but each joint moves at most its speed limit times ``dt_s`` from the last command."""
        if not (math.isfinite(dt_s) and dt_s > 0.0):
            raise InputError(f"dt_s must be a finite number > 0 s, got {dt_s}")
        goal = self.target(q_tracker_hmd)
        if self._last is not None:
            step_pan = self.limits.pan.velocity_rps * dt_s
            step_tilt = self.limits.tilt.velocity_rps * dt_s
            pan = self._last.pan_rad + float(np.clip(goal.pan_rad - self._last.pan_rad, -step_pan, step_pan))
            tilt = self._last.tilt_rad + float(
                np.clip(goal.tilt_rad - self._last.tilt_rad, -step_tilt, step_tilt)
            )
            goal = HeadCommand(pan, tilt, goal.clamped)
        self._last = goal
        return goal


class HeadTrace:
    """What the head did while it followed the headset, for a run's summary."""

    def __init__(self):
        self.ticks = 0
        self.ticks_clamped = 0
        self._pan_rad: list[float] = []
        self._tilt_rad: list[float] = []

    def add(self, command: HeadCommand) -> None:
        """One tick's head command."""
        self.ticks += 1
        self.ticks_clamped += int(command.clamped)
        self._pan_rad.append(command.pan_rad)
        self._tilt_rad.append(command.tilt_rad)

    def summary(self) -> dict:
        """Ticks commanded, ticks a joint limit cut the headset's angle, and the pan and tilt
        ranges commanded [rad] (None before the first command)."""

        def span(values: list[float]) -> list[float] | None:
            return [round(min(values), 4), round(max(values), 4)] if values else None

        return {
            "follows_headset": True,
            "ticks_commanded": self.ticks,
            "ticks_clamped": self.ticks_clamped,
            "pan_range_rad": span(self._pan_rad),
            "tilt_range_rad": span(self._tilt_rad),
        }
