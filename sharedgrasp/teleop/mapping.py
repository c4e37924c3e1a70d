"""Motion mapping from the operator's hand (tracker frame) to the robot base frame, eq. (2)-(3).

Position, eq. (2): relative to the onset, ``p_e,d,k = p_e,0 + R_base_tracker (p_hand,k - p_hand,0)``.
The paper prints eq. (2) without the rotation, which is the special case of a tracker whose
axes are aligned with the robot base; the tracker-frame displacement has to be expressed in
the base frame before it is added, so the calibration rotation of eq. (3) is applied to it.
With ``R_base_tracker = I`` the two coincide.

Orientation, eq. (3): absolute, ``R_e,d = R_base_tracker R_hand``. Two extensions, both
identity by default so eq. (3) holds exactly: a fixed ``R_controller_ee`` on the right (the
grip of a physical controller relative to the gripper), and an orientation offset, also on the
right, that :meth:`MotionMapper.anchor` captures only when asked to (hand-back after an
automatic grasp, where the gripper's orientation differs from the hand's and an absolute mapping
would make the command jump). On the right, the offset keeps the mapping consistent: a hand
rotation ``dR`` about a tracker-frame axis still turns the end-effector by
``R_base_tracker dR R_base_tracker^T``, about the same axis seen in the base frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from sharedgrasp.errors import ConfigError, InputError
from sharedgrasp.geometry import (
    QUAT_NORM_TOL,
    check_point,
    check_pose,
    check_quat,
    check_rotation,
    matrix_from_quat,
    quat_normalized,
)
from sharedgrasp.messages import FilteredPose, FilterStatus


@dataclass(frozen=True)
class MappingConfig:
    """Calibration of the motion mapping.

    ``q_base_tracker`` (x, y, z, w) rotates tracker-frame vectors into the robot base frame
    (``R_htc^b`` of eq. 3). The default is for an OpenVR/SteamVR tracking frame (y up, -z the
    direction the operator faces) with the operator facing the robot's forward direction (+x):
    base x = -tracker z, base y = -tracker x, base z = tracker y.
    ``q_controller_ee`` is a fixed rotation from the controller frame to the commanded
    end-effector frame (identity: eq. 3 as printed).
    """

    q_base_tracker: tuple[float, float, float, float] = (0.5, -0.5, -0.5, 0.5)
    q_controller_ee: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)

    def validate(self) -> None:
        for name in ("q_base_tracker", "q_controller_ee"):
            q = getattr(self, name)
            norm = math.sqrt(sum(v * v for v in q))
            if abs(norm - 1.0) > QUAT_NORM_TOL:
                raise ConfigError(f"{name} must be a unit quaternion (x, y, z, w), got norm {norm:.6g}")


class MotionMapper:
    """Maps the tracked hand pose to the desired end-effector pose ``T_base_hand``, eq. (2)-(3).

    Parameters
    ----------
    R_base_tracker : ndarray, shape (3, 3)
        Rotation from the tracker frame to the robot base frame (``R_htc^b``).
    R_controller_ee : ndarray, shape (3, 3), optional
        Fixed rotation from the controller frame to the commanded end-effector frame.
    """

    def __init__(self, R_base_tracker: np.ndarray, R_controller_ee: np.ndarray | None = None):
        self.R_base_tracker = check_rotation(R_base_tracker, "R_base_tracker").copy()
        self.R_controller_ee = (
            np.eye(3)
            if R_controller_ee is None
            else check_rotation(R_controller_ee, "R_controller_ee").copy()
        )
        self.R_offset = np.eye(3)  # right orientation offset, identity = eq. (3) exactly
        self.p_base_ee_0: np.ndarray | None = None  # onset p_e,0 [m]
        self.p_tracker_hand_0: np.ndarray | None = None  # onset p_hand,0 [m]

    @classmethod
    def from_config(cls, config: MappingConfig) -> MotionMapper:
        config.validate()
        return cls(
            Rotation.from_quat(config.q_base_tracker).as_matrix(),
            Rotation.from_quat(config.q_controller_ee).as_matrix(),
        )

    @property
    def anchored(self) -> bool:
        return self.p_base_ee_0 is not None

    def anchor(
        self,
        T_base_ee_now: np.ndarray,
        p_tracker_hand_now: np.ndarray,
        q_tracker_hand_now: np.ndarray | None = None,
    ) -> None:
        """Set the onset of eq. (2) so that the current hand position maps onto ``T_base_ee_now``.

        Parameters
        ----------
        T_base_ee_now : ndarray, shape (4, 4)
            The end-effector pose the command must continue from.
        p_tracker_hand_now : ndarray, shape (3,)
            The (filtered) hand position at this instant [m].
        q_tracker_hand_now : ndarray, shape (4,), optional
            If given, an orientation offset is captured as well, so the mapped orientation equals
            ``T_base_ee_now``'s at this instant and follows the hand's rotations from there
            (no orientation jump at hand-back). If omitted, the offset is cleared and the
            orientation is the absolute one of eq. (3).
        """
        T = check_pose(T_base_ee_now, "T_base_ee_now")
        self.p_base_ee_0 = T[:3, 3].copy()
        self.p_tracker_hand_0 = check_point(p_tracker_hand_now, "p_tracker_hand_now").copy()
        if q_tracker_hand_now is None:
            self.R_offset = np.eye(3)
        else:
            R_hand = matrix_from_quat(quat_normalized(check_quat(q_tracker_hand_now, "q_tracker_hand_now")))
            R_mapped = self.R_base_tracker @ R_hand @ self.R_controller_ee
            self.R_offset = R_mapped.T @ T[:3, :3]

    def _require_anchor(self) -> tuple[np.ndarray, np.ndarray]:
        if self.p_base_ee_0 is None or self.p_tracker_hand_0 is None:
            raise InputError(
                "the motion mapping has no onset: call anchor(T_base_ee_now, p_tracker_hand_now) first"
            )
        return self.p_base_ee_0, self.p_tracker_hand_0

    def map(self, p_tracker_hand: np.ndarray, q_tracker_hand: np.ndarray) -> np.ndarray:
        """The operator's mapped hand pose in the robot base frame.

        Parameters
        ----------
        p_tracker_hand : ndarray, shape (3,)
            Hand (controller) position in the tracker frame [m].
        q_tracker_hand : ndarray, shape (4,)
            Hand orientation in the tracker frame, unit quaternion (x, y, z, w).

        Returns
        -------
        T_base_hand : ndarray, shape (4, 4)
            Desired end-effector pose ``T_e,d^b``.
        """
        p_e0, p_h0 = self._require_anchor()
        p = check_point(p_tracker_hand, "p_tracker_hand")
        R_hand = matrix_from_quat(quat_normalized(check_quat(q_tracker_hand, "q_tracker_hand")))
        T = np.eye(4)
        T[:3, 3] = p_e0 + self.R_base_tracker @ (p - p_h0)  # eq. (2)
        T[:3, :3] = self.R_base_tracker @ R_hand @ self.R_controller_ee @ self.R_offset  # eq. (3)
        return T

    def inverse(self, T_base_hand: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The tracker-frame hand pose that :meth:`map` sends to ``T_base_hand``.

        Returns
        -------
        p_tracker_hand : ndarray, shape (3,)
            [m]
        q_tracker_hand : ndarray, shape (4,)
            Unit quaternion (x, y, z, w) with w >= 0.
        """
        p_e0, p_h0 = self._require_anchor()
        T = check_pose(T_base_hand, "T_base_hand")
        p = p_h0 + self.R_base_tracker.T @ (T[:3, 3] - p_e0)
        R_hand = self.R_base_tracker.T @ T[:3, :3] @ self.R_offset.T @ self.R_controller_ee.T
        q = Rotation.from_matrix(R_hand).as_quat()
        return p, (q if q[3] >= 0 else -q)


class FilteredHandMapper:
    """Turns the filter's estimates into hand commands, with its status as defined behaviour.

    - No pose yet (``UNINITIALISED``): returns None; the caller keeps the robot where it is.
    - ``REINITIALISED`` (tracking regained with an offset jump): the mapping is re-anchored at
      the previous command with the new hand pose (position and orientation), so the command
      continues without the jump; the tracker's offset (and the hand's motion while tracking
      was lost) is absorbed into the onset of eq. (2), and the operator corrects by sight.
    - ``LOST``: the filter holds its pose, so the command holds too.
    - Otherwise: :meth:`MotionMapper.map`.

    Parameters
    ----------
    mapper : MotionMapper
        An anchored mapper (shared with whoever re-anchors at hand-back).
    """

    def __init__(self, mapper: MotionMapper):
        self.mapper = mapper
        self.T_base_hand: np.ndarray | None = None  # the last command
        self.reanchor_count = 0

    def update(self, estimate: FilteredPose) -> np.ndarray | None:
        """The mapped hand pose ``T_base_hand`` (4, 4) for this estimate, or None before any pose."""
        if not estimate.has_pose:
            return self.T_base_hand
        p, q = estimate.p_tracker_controller, estimate.q_tracker_controller
        if estimate.status is FilterStatus.REINITIALISED and self.T_base_hand is not None:
            self.mapper.anchor(self.T_base_hand, p, q)
            self.reanchor_count += 1
        self.T_base_hand = self.mapper.map(p, q)
        return self.T_base_hand
