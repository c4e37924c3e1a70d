"""An HTC Vive (or any SteamVR) controller and headset as an input device, through ``openvr`` (pyopenvr).

Optional extra ``openvr``; a SteamVR runtime must be installed and running. Read per control
tick, in SteamVR's standing tracking space (the tracker frame of :mod:`sharedgrasp.teleop.devices`:
y up, -z forward):

- the right-hand controller's pose (``mDeviceToAbsoluteTracking``, a 3x4 row-major matrix);
- its trigger (axis 1, travel in [0, 1]);
- its trackpad (axis 0, x and y in [-1, 1]) and click: a click selects a target by where the
  thumb is, the pad's width split left to right into one strip per target (#1 at the left);
- its grip button: abort;
- the headset's pose (device 0), reported as ``p/q_tracker_hmd``: under SC and HMD the robot's
  head follows it (:mod:`sharedgrasp.teleop.head`, ``Session(head_follows_headset=True)``, which
  ``run --device openvr`` sets).

Under SC and HMD the view window's stereo frames also go to the headset through the runtime's
compositor, as OpenGL textures (:mod:`sharedgrasp.teleop.openvr_compositor`; built by
``run --device openvr``). Tested here with synthetic poses and a recording compositor only; with
a headset, untested: the runtime's own pose conventions against ``teleop/head.py``'s, the
compositor taking the textures (focus, timing, the ZED image stretched over each eye's field of
view) and the view's frame rate in the headset.

Without a runtime ``openvr.init`` raises ``openvr.error_code.InitError_Init_PathRegistryNotFound``
with an empty message; :func:`open_openvr` says what is missing instead.
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np
from scipy.spatial.transform import Rotation

from sharedgrasp.errors import ConfigError, DeviceError
from sharedgrasp.messages import DeviceSample
from sharedgrasp.teleop.devices import validate_sample
from sharedgrasp.teleop.rate_control import WallClock

EXTRA_HINT = "pip install 'sharedgrasp[openvr]' and install and start SteamVR"
HMD_INDEX = 0  # openvr.k_unTrackedDeviceIndex_Hmd
MAX_DEVICES = 64  # openvr.k_unMaxTrackedDeviceCount
INVALID_INDEX = 0xFFFFFFFF  # openvr.k_unTrackedDeviceIndexInvalid
RIGHT_HAND_ROLE = 2  # openvr.TrackedControllerRole_RightHand
STANDING_UNIVERSE = 1  # openvr.TrackingUniverseStanding
TRACKPAD_AXIS, TRIGGER_AXIS = 0, 1
TRACKPAD_BUTTON_MASK = 1 << 32  # k_EButton_SteamVR_Touchpad
GRIP_BUTTON_MASK = 1 << 2  # k_EButton_Grip
LEGEND = [
    "trigger: close (direct) / grasp now (assistance)   grip: abort",
    "trackpad click: select a target (left to right: #1, #2, ...)",
]


class OpenVrSystem(Protocol):
    """The part of ``openvr.IVRSystem`` this device uses (a fake in tests)."""

    def getDeviceToAbsoluteTrackingPose(self, origin, predicted_s: float, poses): ...

    def getTrackedDeviceIndexForControllerRole(self, role) -> int: ...

    def getControllerState(self, index) -> tuple[bool, object]: ...


def pose_from_matrix34(m) -> tuple[np.ndarray, np.ndarray]:
    """(position [m], quaternion (x, y, z, w)) of an OpenVR ``HmdMatrix34_t`` (``m[row][col]``)."""
    M = np.array([[float(m[r][c]) for c in range(4)] for r in range(3)])
    R = M[:, :3]
    if not np.all(np.isfinite(M)):
        return M[:, 3], np.full(4, math.nan)
    # Tracking drivers deliver float32 rotations: project onto SO(3) before converting.
    U, _, Vt = np.linalg.svd(R)
    R = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
    return M[:, 3], Rotation.from_matrix(R).as_quat()


def trackpad_target(x: float, n_targets: int) -> int:
    """Target number (1..n) of a trackpad click at ``x`` in [-1, 1]: one strip per target."""
    strip = int((min(max(x, -1.0), 1.0) + 1.0) / 2.0 * n_targets)
    return min(strip, n_targets - 1) + 1


def open_openvr() -> OpenVrSystem:
    """Initialise OpenVR as a scene application; DeviceError saying what is missing otherwise."""
    try:
        import openvr
    except ImportError:
        raise DeviceError(f"the openvr device needs pyopenvr: {EXTRA_HINT}") from None
    try:
        return openvr.init(openvr.VRApplication_Scene)
    except openvr.OpenVRError as exc:
        raise DeviceError(
            f"OpenVR cannot start ({type(exc).__name__}): no SteamVR runtime or headset found; {EXTRA_HINT}"
        ) from None


class OpenVrDevice:
    """Controller and headset of an OpenVR system as an :class:`InputDevice`, paced to wall time.

    Parameters
    ----------
    system : OpenVrSystem
        ``openvr.init(...)``'s result (:func:`open_openvr`), or a fake.
    n_targets : int
        Targets the trackpad is split into.
    clock : WallClock or None
        None: no pacing (tests).
    shutdown : callable or None
        Called by :meth:`close` (``openvr.shutdown``).
    """

    def __init__(self, system: OpenVrSystem, n_targets: int, clock: WallClock | None = None, shutdown=None):
        if n_targets < 1:
            raise ConfigError(f"n_targets must be >= 1, got {n_targets}")
        self.system = system
        self.n_targets = n_targets
        self.clock = clock
        self._shutdown = shutdown
        self._pad_was_pressed = False
        self._poses = self._pose_array()

    @staticmethod
    def _pose_array():
        try:
            import openvr
        except ImportError:
            raise DeviceError(f"the openvr device needs pyopenvr: {EXTRA_HINT}") from None
        return (openvr.TrackedDevicePose_t * MAX_DEVICES)()

    @property
    def done(self) -> bool:
        """The controller has no finish button: the session ends at its task or time limit."""
        return False

    def read(self, t_s: float) -> DeviceSample:
        if self.clock is not None:
            self.clock.wait_until(t_s)
        poses = self.system.getDeviceToAbsoluteTrackingPose(STANDING_UNIVERSE, 0.0, self._poses)
        index = self.system.getTrackedDeviceIndexForControllerRole(RIGHT_HAND_ROLE)
        if index == INVALID_INDEX or not 0 <= index < MAX_DEVICES:
            return DeviceSample(
                t_s,
                np.zeros(3),
                np.array([0.0, 0.0, 0.0, 1.0]),
                tracking_valid=False,
                invalid_reason="no right-hand controller connected",
            )
        hand = poses[index]
        p_hand, q_hand = pose_from_matrix34(hand.mDeviceToAbsoluteTracking.m)
        ok, state = self.system.getControllerState(index)
        trigger = float(state.rAxis[TRIGGER_AXIS].x) if ok else 0.0
        pad = (float(state.rAxis[TRACKPAD_AXIS].x), float(state.rAxis[TRACKPAD_AXIS].y)) if ok else (0.0, 0.0)
        pressed = bool(ok and state.ulButtonPressed & TRACKPAD_BUTTON_MASK)
        select = trackpad_target(pad[0], self.n_targets) if pressed and not self._pad_was_pressed else None
        self._pad_was_pressed = pressed
        hmd = poses[HMD_INDEX]
        p_hmd, q_hmd = (
            pose_from_matrix34(hmd.mDeviceToAbsoluteTracking.m) if hmd.bPoseIsValid else (None, None)
        )
        sample = DeviceSample(
            t_s=t_s,
            p_tracker_controller=p_hand,
            q_tracker_controller=q_hand,
            tracking_valid=bool(hand.bPoseIsValid),
            trigger=trigger,
            trackpad=pad,
            trackpad_pressed=pressed,
            select=select,
            grip_button=bool(ok and state.ulButtonPressed & GRIP_BUTTON_MASK),
            p_tracker_hmd=p_hmd,
            q_tracker_hmd=q_hmd,
            buttons_valid=bool(ok),
            invalid_reason=None if hand.bPoseIsValid else "controller tracking lost",
        )
        return validate_sample(sample)  # flags a non-finite pose or trigger

    def close(self) -> None:
        if self._shutdown is not None:
            self._shutdown()
