"""The small data types passed between the parts of a teleoperation session.

A device sample goes into the teleoperation loop with the robot's measured state; the loop's
command comes out. Inside the loop the shared controller takes a :class:`ControlInput` and
:class:`RobotFeedback` and gives a :class:`ControlOutput`; its targets are :class:`GraspTarget`.
These types sit at the bottom of the package (they import only numpy and the errors), so a
device, the controller, the loop, the session and a real robot's driver share them without
depending on each other.

Frames and units are in the names: ``T_base_ee`` is the end-effector pose in the robot's base
frame (4x4), ``p_tracker_controller`` [m] a position in the tracking system's frame, quaternions
are (x, y, z, w).
"""

from __future__ import annotations

import dataclasses
import enum
import math
from dataclasses import dataclass

import numpy as np

from sharedgrasp.errors import InputError

# -- the input device ----------------------------------------------------------------------------


def _frozen_array(value: object, shape: tuple[int, ...], name: str) -> np.ndarray:
    arr = np.array(value, dtype=float)
    if arr.shape != shape:
        raise InputError(f"{name} must have shape {shape}, got {arr.shape}")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class DeviceSample:
    """One reading of a hand-held VR controller (and optionally the head-mounted display).

    Attributes
    ----------
    t_s : float
        Time stamp of the tracker sample [s] on the device clock.
    p_tracker_controller : ndarray, shape (3,)
        Controller position in the tracker frame [m].
    q_tracker_controller : ndarray, shape (4,)
        Controller orientation in the tracker frame, unit quaternion (x, y, z, w).
    tracking_valid : bool
        False when the device reports lost tracking or the pose failed validation.
    trigger : float
        Trigger travel in [0, 1] (0 released, 1 fully pulled).
    trackpad : tuple of float
        Thumb position on the trackpad, (x, y) in [-1, 1].
    trackpad_pressed : bool
        Whether the trackpad is clicked.
    select : int or None
        A discrete selection event (target number chosen on the trackpad), present in exactly
        one sample per selection.
    grip_button : bool
        Whether the grip button is pressed.
    p_tracker_hmd, q_tracker_hmd : ndarray or None
        Head-mounted display pose in the tracker frame, if the device reports it.
    buttons_valid : bool
        False when a button value was not usable (non-finite trigger/trackpad); the values
        were then replaced by their released state and the consumer should hold its last
        gripper command.
    invalid_reason : str or None
        Why ``tracking_valid`` or ``buttons_valid`` is False.
    """

    t_s: float
    p_tracker_controller: np.ndarray
    q_tracker_controller: np.ndarray
    tracking_valid: bool = True
    trigger: float = 0.0
    trackpad: tuple[float, float] = (0.0, 0.0)
    trackpad_pressed: bool = False
    select: int | None = None
    grip_button: bool = False
    p_tracker_hmd: np.ndarray | None = None
    q_tracker_hmd: np.ndarray | None = None
    buttons_valid: bool = True
    invalid_reason: str | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "t_s", float(self.t_s))
        object.__setattr__(
            self,
            "p_tracker_controller",
            _frozen_array(self.p_tracker_controller, (3,), "p_tracker_controller"),
        )
        object.__setattr__(
            self,
            "q_tracker_controller",
            _frozen_array(self.q_tracker_controller, (4,), "q_tracker_controller"),
        )
        if (self.p_tracker_hmd is None) != (self.q_tracker_hmd is None):
            raise InputError("p_tracker_hmd and q_tracker_hmd must be given together or not at all")
        if self.p_tracker_hmd is not None:
            object.__setattr__(
                self, "p_tracker_hmd", _frozen_array(self.p_tracker_hmd, (3,), "p_tracker_hmd")
            )
            object.__setattr__(
                self, "q_tracker_hmd", _frozen_array(self.q_tracker_hmd, (4,), "q_tracker_hmd")
            )
        tp = tuple(float(v) for v in self.trackpad)
        if len(tp) != 2:
            raise InputError(f"trackpad must be (x, y), got {self.trackpad!r}")
        object.__setattr__(self, "trackpad", tp)
        object.__setattr__(self, "trigger", float(self.trigger))
        if self.select is not None and (isinstance(self.select, bool) or not isinstance(self.select, int)):
            raise InputError(f"select must be an int or None, got {self.select!r}")

    def replace(self, **changes: object) -> DeviceSample:
        """A copy with some fields changed."""
        return dataclasses.replace(self, **changes)


# -- the pose filter's estimate ------------------------------------------------------------


class FilterStatus(enum.Enum):
    """What the filter did with the latest sample."""

    UNINITIALISED = "uninitialised"  # no valid sample seen yet: no pose
    TRACKING = "tracking"  # measurement accepted
    COASTING = "coasting"  # no usable measurement: predicted
    REJECTED = "rejected"  # measurement failed the gate (or time went backwards): predicted
    LOST = "lost"  # coasted longer than max_coast_s: holding the last pose
    REINITIALISED = "reinitialised"  # state reset onto a measurement after a loss or a jump


@dataclass(frozen=True, eq=False)
class FilteredPose:
    """The filter's estimate after one sample.

    Attributes
    ----------
    t_s : float
        Time of the estimate [s].
    p_tracker_controller : ndarray, shape (3,), or None
        Filtered position [m] (None only while ``UNINITIALISED``).
    q_tracker_controller : ndarray, shape (4,), or None
        Filtered unit quaternion (x, y, z, w), sign-continuous over time.
    v_tracker_controller : ndarray, shape (3,), or None
        Linear velocity [m/s] in the tracker frame.
    w_tracker_controller : ndarray, shape (3,), or None
        Angular velocity [rad/s] in the tracker frame.
    status : FilterStatus
    coast_s : float
        Time since the last accepted measurement [s] (0 when tracking).
    tracking_lost : bool
        True once ``coast_s`` exceeded the maximum coast time (pose held).
    offset_jump_m : ndarray, shape (3,), or None
        On ``REINITIALISED``: the position step applied [m].
    mahalanobis_sq : tuple of float or None
        Squared Mahalanobis distances (position, orientation) of the latest measurement.
    reason : str or None
        Why the latest sample was not used normally.
    """

    t_s: float
    p_tracker_controller: np.ndarray | None
    q_tracker_controller: np.ndarray | None
    v_tracker_controller: np.ndarray | None
    w_tracker_controller: np.ndarray | None
    status: FilterStatus
    coast_s: float = 0.0
    tracking_lost: bool = False
    offset_jump_m: np.ndarray | None = None
    mahalanobis_sq: tuple[float, float] | None = None
    reason: str | None = None

    @property
    def has_pose(self) -> bool:
        return self.p_tracker_controller is not None


# -- the shared controller --------------------------------------------------------------------


class ControlState(str, enum.Enum):
    INITIAL = "initial"
    ASSISTANCE = "assistance"
    GRASPING = "grasping"
    POST_GRASPING = "post_grasping"


class GraspPhase(str, enum.Enum):
    TO_PREGRASP = "to_pregrasp"
    TO_GRASP = "to_grasp"
    CLOSING = "closing"
    LIFTING = "lifting"
    # placing assistance, in post_grasping
    LOWERING = "lowering"
    RELEASING = "releasing"
    RETREATING = "retreating"


PLACING_PHASES = (GraspPhase.LOWERING, GraspPhase.RELEASING, GraspPhase.RETREATING)


@dataclass(frozen=True)
class GraspOption:
    """One way to take a target: the grasp pose and the arm configurations at the pre-grasp and at
    the grasp (7,) [rad] (None where unknown)."""

    T_base_grasp: np.ndarray
    q_grasp: np.ndarray | None = None
    q_pregrasp: np.ndarray | None = None


@dataclass(frozen=True)
class GraspTarget:
    """A selectable object: its number as shown to the operator and its selected grasp.

    ``T_base_grasp`` is None when no feasible grasp was found; ``reason`` then says why.
    """

    number: int
    name: str
    T_base_grasp: np.ndarray | None
    reason: str = ""
    # A parallel gripper is symmetric under a half turn about its approach axis: both finger
    # assignments are the same grasp, and the controller takes the one nearer the hand.
    symmetric_about_approach: bool = True
    # The arm configuration the grasp was selected with (eq. 8-10), if known: the controller
    # hands it to the IK as its preferred posture while it assists towards this grasp. With a
    # known q_grasp the half-turn variant is taken only if its own configuration is known too
    # (the two need very different wrists; a planner that checked only one says so).
    q_grasp: np.ndarray | None = None
    q_grasp_flipped: np.ndarray | None = None
    # The arm configurations at the pre-grasp of each variant: the goals of the planned joint
    # motion at takeover (None: the pose is interpolated instead).
    q_pregrasp: np.ndarray | None = None
    q_pregrasp_flipped: np.ndarray | None = None
    # The next-best grasps, each checked like the first, tried in order when no collision-free
    # motion reaches the selected one.
    fallbacks: tuple[GraspOption, ...] = ()
    obstacle: str = ""  # the object's name in the robot's collision world

    @property
    def feasible(self) -> bool:
        return self.T_base_grasp is not None

    def options(self) -> list[GraspOption]:
        """The selected grasp, its half-turn variant (if planned) and the fallbacks, in that order."""
        if self.T_base_grasp is None:
            return []
        out = [GraspOption(self.T_base_grasp, self.q_grasp, self.q_pregrasp)]
        if self.symmetric_about_approach and (self.q_grasp is None or self.q_grasp_flipped is not None):
            out.append(
                GraspOption(
                    flip_about_approach(self.T_base_grasp), self.q_grasp_flipped, self.q_pregrasp_flipped
                )
            )
        return out + list(self.fallbacks)


def flip_about_approach(T_base_grasp: np.ndarray) -> np.ndarray:
    """The grasp turned half a turn about its approach (x) axis: the fingers swapped."""
    T = np.array(T_base_grasp, dtype=float)
    T[:3, 1:3] *= -1.0
    return T


@dataclass(frozen=True)
class ControlInput:
    """One tick of operator input, already filtered and mapped into the base frame."""

    t_s: float
    T_base_hand: np.ndarray  # mapped hand pose (eq. 2-3), 4x4
    tracking_ok: bool = True
    trigger: bool = False  # held = close (direct); press = grasp now (assistance)
    select: int | None = None  # target number chosen this tick (trackpad)
    abort: bool = False  # abort button held


@dataclass(frozen=True)
class RobotFeedback:
    """What the controller needs to know about the robot."""

    gripper_closed: bool = False  # fingers have stopped closing (on an object or fully)
    gripper_opening_m: float = math.nan  # finger gap from the finger encoders [m]
    T_base_ee: np.ndarray | None = None  # measured end-effector pose (None: assume it follows)
    q_arm_cmd: np.ndarray | None = None  # the arm's current joint command (7,) [rad]: a planned
    # joint motion starts there, so the command never jumps


@dataclass(frozen=True)
class Event:
    t_s: float
    kind: str  # "transition" or "message"
    text: str
    from_state: str = ""
    to_state: str = ""


@dataclass(frozen=True)
class ControlOutput:
    T_base_ee_cmd: np.ndarray
    gripper_close: bool
    state: ControlState
    alpha: float
    distance_m: float  # D to the selected target's pre-grasp (nan without a target)
    target: str | None
    phase: GraspPhase | None
    reanchor: bool  # re-anchor the motion mapping at T_base_ee_cmd before following the hand
    events: tuple[Event, ...]
    q_posture: np.ndarray | None = None  # preferred IK posture while assisting (else the default)
    # How far the IK's preferred posture moves from its default towards ``q_posture`` [0-1]: the
    # robot's share of authority, so the arm turns to the grasp's branch as the robot takes over.
    posture_weight: float = 1.0
    q_arm_cmd: np.ndarray | None = None  # a planned joint motion's command: replaces the IK step


# -- the teleoperation loop --------------------------------------------------------------------


@dataclass(frozen=True)
class RobotState:
    """The robot as measured at the start of a control tick: what the loop reads back.

    Attributes
    ----------
    T_base_ee : ndarray, shape (4, 4)
        End-effector pose in the base frame (forward kinematics of the measured joints, or the
        robot's own report).
    gripper_opening_m : float
        Finger gap from the finger encoders [m].
    gripper_closing : bool
        Whether the gripper is currently commanded closed (the last gripper command it took).
    q_arm_rad : ndarray, shape (7,), optional
        Measured arm joint positions [rad]; the loop steps its IK from its own last command
        (the arm follows it), so this is for logging and monitoring.
    """

    T_base_ee: np.ndarray
    gripper_opening_m: float
    gripper_closing: bool
    q_arm_rad: np.ndarray | None = None


@dataclass(frozen=True)
class TeleopCommand:
    """What one tick of the teleoperation loop sends to the robot, and what led to it.

    Attributes
    ----------
    q_arm_cmd_rad : ndarray, shape (7,)
        Arm joint position command [rad].
    gripper_close : bool
        Gripper command: True to close, False to open.
    control : ControlOutput
        The shared controller's output this tick (state, authority, desired end-effector pose).
    T_base_hand : ndarray, shape (4, 4)
        The operator's mapped hand pose (eq. 2-3) the controller was given.
    estimate : FilteredPose
        The pose filter's estimate from the device sample.
    """

    q_arm_cmd_rad: np.ndarray
    gripper_close: bool
    control: ControlOutput
    T_base_hand: np.ndarray
    estimate: FilteredPose
