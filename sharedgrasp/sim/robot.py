"""The Tiago-like robot in pybullet: arm and head position control, and a force-limited gripper.

Every number (limits, efforts, velocities) is read from the robot description at load time, the
same file Pinocchio reads (:class:`sharedgrasp.kinematics.model.ArmModel`). The base is fixed at
the world origin, so world coordinates are base-frame coordinates (``T_base_*``).

Grasps are physical: :class:`Gripper` closes the two prismatic fingers under the URDF effort
limit (50 N, the paper, section IV.A) and the object is held by friction alone; nothing ever welds
an object to the hand.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pybullet as p

from sharedgrasp.errors import InputError, KinematicsError
from sharedgrasp.geometry import pose_from_pos_quat
from sharedgrasp.kinematics.model import ARM_JOINTS, FINGER_JOINTS, HEAD_JOINTS
from sharedgrasp.paths import ROBOT_URDF, asset_path
from sharedgrasp.sim.world import World

ROOT_LINK = "base_footprint"
LIMIT_SLACK_RAD = 1e-6  # configurations this close outside a limit count as on it

# Motor gains of pybullet's position controller (the joint motor constraint removes this fraction
# of the position error per step; pybullet's defaults are 0.1 / 1.0). 0.5 at the 1/200 s step is
# a ~10 ms time constant: a 100 Hz target ramp is tracked within about one tick's motion, without
# overshoot; forces stay capped at the URDF efforts.
ARM_POSITION_GAIN = 0.5
ARM_VELOCITY_GAIN = 1.0
HEAD_POSITION_GAIN = 0.2

# The finger pads are modelled as rubber-faced; handbook values for dry rubber on plastic or wood
# are 0.6-1.0. pybullet multiplies the two bodies' coefficients, so a bottle of 0.5 meets the pads
# at 0.5. Holding a mass m needs 2 mu F >= m g: 0.5 kg at 50 N leaves a 20x margin.
FINGER_LATERAL_FRICTION = 1.0
FINGER_SPINNING_FRICTION = 0.01  # torsional friction moment arm [m], about a pad contact patch radius


@dataclass(frozen=True)
class JointInfo:
    """One joint as the description gives it; angles [rad] or positions [m]."""

    name: str
    index: int  # pybullet joint index (= index of its child link)
    child_link: str
    lower: float
    upper: float
    effort: float  # [N m] or [N]
    velocity: float  # [rad/s] or [m/s]


class Robot:
    """The robot loaded into ``world``, fixed at the origin.

    Parameters
    ----------
    world : the physics world.
    urdf_path : robot description; the shipped ``sharedgrasp_tiago.urdf`` by default.
    """

    def __init__(self, world: World, urdf_path: str | Path | None = None):
        self.world = world
        self.client = world.client
        self.urdf_path = Path(urdf_path) if urdf_path else asset_path(*ROBOT_URDF)
        self.body_id = p.loadURDF(
            str(self.urdf_path),
            basePosition=(0, 0, 0),
            useFixedBase=True,
            flags=p.URDF_USE_INERTIA_FROM_FILE,
            physicsClientId=self.client,
        )
        self.joints: dict[str, JointInfo] = {}
        self._link_index: dict[str, int] = {ROOT_LINK: -1}
        parent_of: dict[int, int] = {}
        for j in range(p.getNumJoints(self.body_id, physicsClientId=self.client)):
            info = p.getJointInfo(self.body_id, j, physicsClientId=self.client)
            name, link = info[1].decode(), info[12].decode()
            self.joints[name] = JointInfo(name, j, link, info[8], info[9], info[10], info[11])
            self._link_index[link] = j
            parent_of[j] = info[16]
        missing = [n for n in (*ARM_JOINTS, *HEAD_JOINTS, *FINGER_JOINTS) if n not in self.joints]
        if missing:
            raise KinematicsError(f"{self.urdf_path}: joints {missing} not found")
        self.arm_joints = [self.joints[n] for n in ARM_JOINTS]
        self._arm_links = self._descendants(self.arm_joints[0].index, parent_of)
        self.head_joints = [self.joints[n] for n in HEAD_JOINTS]
        self._arm_idx = [j.index for j in self.arm_joints]
        self._head_idx = [j.index for j in self.head_joints]
        self.arm_lower = np.array([j.lower for j in self.arm_joints])
        self.arm_upper = np.array([j.upper for j in self.arm_joints])
        self.arm_effort = np.array([j.effort for j in self.arm_joints])
        self.arm_velocity = np.array([j.velocity for j in self.arm_joints])
        self.head_lower = np.array([j.lower for j in self.head_joints])
        self.head_upper = np.array([j.upper for j in self.head_joints])
        self.gripper = Gripper(self)
        self._hold(self._arm_idx, self.arm_q(), self.arm_joints, ARM_POSITION_GAIN)
        self._hold(self._head_idx, self.head_q(), self.head_joints, HEAD_POSITION_GAIN)

    @staticmethod
    def _descendants(root: int, parent_of: dict[int, int]) -> frozenset[int]:
        """The links (pybullet indices) that move with joint ``root``: it and every link below it."""
        out = {root}
        for j in sorted(parent_of):  # pybullet numbers a child after its parent
            if parent_of[j] in out:
                out.add(j)
        return frozenset(out)

    def hides(self, p_from_m: np.ndarray, points_m: np.ndarray) -> np.ndarray:
        """Which of ``points_m`` (N, 3) [m] (base frame) a link of the arm (or the gripper) hides
        from ``p_from_m`` (3,): a mask (N,), true where the line of sight meets the robot's own
        geometry first, as a camera on its head would see its arm in the way. Lines start 5 cm
        out from ``p_from_m``, off the head."""
        p_from = np.asarray(p_from_m, dtype=float)
        targets = np.asarray(points_m, dtype=float).reshape(-1, 3)
        if not (np.isfinite(p_from).all() and p_from.shape == (3,) and np.isfinite(targets).all()):
            raise InputError(
                f"lines of sight need a finite (3,) origin and finite (N, 3) points, got {p_from_m!r}"
            )
        direction = targets - p_from
        starts = p_from + 0.05 * direction / np.linalg.norm(direction, axis=1, keepdims=True)
        # Every core: the rays are independent, so the hits are the same with any thread count.
        hits = p.rayTestBatch(starts.tolist(), targets.tolist(), numThreads=0, physicsClientId=self.client)
        return np.array([h[0] == self.body_id and h[1] in self._arm_links for h in hits], dtype=bool)

    # -- lookup ---------------------------------------------------------------------------
    def joint_index(self, name: str) -> int:
        """pybullet index of the joint called ``name``."""
        if name not in self.joints:
            raise KinematicsError(f"unknown joint {name!r}; the robot has {sorted(self.joints)}")
        return self.joints[name].index

    def link_index(self, name: str) -> int:
        """pybullet index of the link (or fixed frame) called ``name``; -1 for the root."""
        if name not in self._link_index:
            raise KinematicsError(f"unknown link {name!r}; the robot has {sorted(self._link_index)}")
        return self._link_index[name]

    @property
    def link_names(self) -> list[str]:
        return list(self._link_index)

    def link_pose(self, name: str) -> np.ndarray:
        """``T_base_link`` (4x4) of a link or frame, at the current joint state."""
        index = self.link_index(name)
        if index < 0:
            pos, quat = p.getBasePositionAndOrientation(self.body_id, physicsClientId=self.client)
            info = p.getDynamicsInfo(self.body_id, -1, physicsClientId=self.client)
            T_world_inertial = pose_from_pos_quat(pos, quat)
            return T_world_inertial @ np.linalg.inv(pose_from_pos_quat(info[3], info[4]))
        state = p.getLinkState(
            self.body_id, index, computeForwardKinematics=True, physicsClientId=self.client
        )
        return pose_from_pos_quat(state[4], state[5])

    # -- joint state ----------------------------------------------------------------------
    def _positions(self, indices: list[int]) -> np.ndarray:
        states = p.getJointStates(self.body_id, indices, physicsClientId=self.client)
        return np.array([s[0] for s in states])

    def arm_q(self) -> np.ndarray:
        """Arm joint angles, shape (7,) [rad], in the order of ``ARM_JOINTS``."""
        return self._positions(self._arm_idx)

    def arm_dq(self) -> np.ndarray:
        """Arm joint velocities, shape (7,) [rad/s]."""
        states = p.getJointStates(self.body_id, self._arm_idx, physicsClientId=self.client)
        return np.array([s[1] for s in states])

    def head_q(self) -> np.ndarray:
        """Head (pan, tilt), shape (2,) [rad]."""
        return self._positions(self._head_idx)

    def joint_positions(self) -> dict[str, float]:
        """Measured positions of every movable joint (name -> rad or m), as encoders report them."""
        movable = [j for j in self.joints.values() if j.lower < j.upper]
        states = p.getJointStates(self.body_id, [j.index for j in movable], physicsClientId=self.client)
        return {j.name: float(s[0]) for j, s in zip(movable, states, strict=True)}

    def _check_arm_q(self, q: np.ndarray, what: str) -> np.ndarray:
        q = np.asarray(q, dtype=float)
        if q.shape != (len(self._arm_idx),):
            raise InputError(f"{what} must have shape ({len(self._arm_idx)},), got {q.shape}")
        if not np.all(np.isfinite(q)):
            raise InputError(f"{what} has non-finite values: {q}")
        return q

    # -- control --------------------------------------------------------------------------
    def _hold(self, indices: list[int], q: np.ndarray, joints: list[JointInfo], gain: float) -> None:
        p.setJointMotorControlArray(
            self.body_id,
            indices,
            p.POSITION_CONTROL,
            targetPositions=list(q),
            targetVelocities=[0.0] * len(indices),
            forces=[j.effort for j in joints],
            positionGains=[gain] * len(indices),
            velocityGains=[ARM_VELOCITY_GAIN] * len(indices),
            physicsClientId=self.client,
        )

    def reset_arm(self, q: np.ndarray) -> None:
        """Teleport the arm to ``q`` (7,) [rad] at rest and hold it there (no physics).

        ``q`` must lie inside the joint limits (1e-6 rad of slack is clipped away).
        """
        q = self._check_arm_q(q, "arm configuration")
        outside = (q < self.arm_lower - LIMIT_SLACK_RAD) | (q > self.arm_upper + LIMIT_SLACK_RAD)
        if np.any(outside):
            raise InputError(
                f"arm configuration {q.round(4).tolist()} is outside the limits at joints "
                f"{[int(i) + 1 for i in np.flatnonzero(outside)]}; limits {self.arm_lower.round(4).tolist()} - "
                f"{self.arm_upper.round(4).tolist()} rad"
            )
        q = np.clip(q, self.arm_lower, self.arm_upper)
        for index, angle in zip(self._arm_idx, q, strict=True):
            p.resetJointState(self.body_id, index, float(angle), 0.0, physicsClientId=self.client)
        self._hold(self._arm_idx, q, self.arm_joints, ARM_POSITION_GAIN)

    def command_arm(self, q_target: np.ndarray, dq_target: np.ndarray | None = None) -> np.ndarray:
        """Position-control the arm towards ``q_target`` (7,) [rad]; takes effect on the next steps.

        ``q_target`` is clipped to the joint limits; motor forces are limited to the URDF efforts
        and joint speeds to the URDF velocities. ``dq_target`` (7,) [rad/s] is an optional
        velocity feed-forward (e.g. the finite difference of successive targets). Returns the
        target actually commanded (after clipping).
        """
        q = np.clip(self._check_arm_q(q_target, "arm target"), self.arm_lower, self.arm_upper)
        dq = np.zeros(len(q)) if dq_target is None else self._check_arm_q(dq_target, "arm velocity target")
        dq = np.clip(dq, -self.arm_velocity, self.arm_velocity)
        for joint, qi, dqi in zip(self.arm_joints, q, dq, strict=True):
            p.setJointMotorControl2(
                self.body_id,
                joint.index,
                p.POSITION_CONTROL,
                targetPosition=float(qi),
                targetVelocity=float(dqi),
                force=joint.effort,
                positionGain=ARM_POSITION_GAIN,
                velocityGain=ARM_VELOCITY_GAIN,
                maxVelocity=joint.velocity,
                physicsClientId=self.client,
            )
        return q

    def _check_head(self, pan_rad: float, tilt_rad: float) -> np.ndarray:
        q = np.array([pan_rad, tilt_rad], dtype=float)
        if not np.all(np.isfinite(q)):
            raise InputError(f"head angles must be finite, got pan={pan_rad}, tilt={tilt_rad}")
        return np.clip(q, self.head_lower, self.head_upper)

    def reset_head(self, pan_rad: float, tilt_rad: float) -> np.ndarray:
        """Teleport the head to (pan, tilt) [rad], clamped to the limits; returns the angles set."""
        q = self._check_head(pan_rad, tilt_rad)
        for index, angle in zip(self._head_idx, q, strict=True):
            p.resetJointState(self.body_id, index, float(angle), 0.0, physicsClientId=self.client)
        self._hold(self._head_idx, q, self.head_joints, HEAD_POSITION_GAIN)
        return q

    def command_head(self, pan_rad: float, tilt_rad: float) -> np.ndarray:
        """Position-control the head to (pan, tilt) [rad], clamped to the limits; returns the target."""
        q = self._check_head(pan_rad, tilt_rad)
        self._hold(self._head_idx, q, self.head_joints, HEAD_POSITION_GAIN)
        return q

    def __repr__(self) -> str:
        return f"Robot(body_id={self.body_id}, urdf={self.urdf_path.name}, q_arm={np.round(self.arm_q(), 3)})"


class Gripper:
    """The parallel gripper: two prismatic fingers, force-limited closing, friction grasps.

    Finger positions are 0 (closed, pads touching) to the URDF upper limit (45 mm each); the
    opening (gap between the pads) is their sum. The closing force per finger is limited to the
    URDF effort (50 N).
    """

    def __init__(self, robot: Robot):
        self.robot = robot
        self.client = robot.client
        self.body_id = robot.body_id
        self.fingers = [robot.joints[n] for n in FINGER_JOINTS]
        self._idx = [f.index for f in self.fingers]
        self.finger_travel_m = min(f.upper for f in self.fingers)
        self.max_opening_m = sum(f.upper for f in self.fingers)
        self.force_limit_n = min(f.effort for f in self.fingers)
        self.finger_links = [f.index for f in self.fingers]
        for link in self.finger_links:
            p.changeDynamics(
                self.body_id,
                link,
                lateralFriction=FINGER_LATERAL_FRICTION,
                spinningFriction=FINGER_SPINNING_FRICTION,
                frictionAnchor=1,
                physicsClientId=self.client,
            )
        self._target_m = self.finger_travel_m
        self.reset(self.max_opening_m)

    def _drive(self, finger_q_m: float, force_n: float) -> None:
        self._target_m = finger_q_m
        for index, finger in zip(self._idx, self.fingers, strict=True):
            p.setJointMotorControl2(
                self.body_id,
                index,
                p.POSITION_CONTROL,
                targetPosition=finger_q_m,
                force=force_n,
                positionGain=0.2,
                velocityGain=1.0,
                maxVelocity=finger.velocity,
                physicsClientId=self.client,
            )

    def open(self) -> None:
        """Drive both fingers to the full opening (force-limited)."""
        self._drive(self.finger_travel_m, self.force_limit_n)

    def close(self, force_n: float | None = None) -> None:
        """Drive both fingers shut; each pushes with at most ``force_n`` [N] (URDF effort by default).

        Like the paper's gripper, the position target is fully closed and the force limit is what
        squeezes the object; on an object the fingers stop at its width.
        """
        force = self.force_limit_n if force_n is None else float(force_n)
        if not (np.isfinite(force) and 0.0 < force <= self.force_limit_n):
            raise InputError(f"closing force must be in (0, {self.force_limit_n}] N, got {force_n}")
        self._drive(0.0, force)

    @property
    def is_closing(self) -> bool:
        return self._target_m < 0.5 * self.finger_travel_m

    def reset(self, opening_m: float) -> None:
        """Teleport the fingers to a symmetric ``opening_m`` [m] (no physics) and hold it."""
        if not np.isfinite(opening_m):
            raise InputError(f"opening must be finite, got {opening_m}")
        q = float(np.clip(opening_m / 2.0, 0.0, self.finger_travel_m))
        for index in self._idx:
            p.resetJointState(self.body_id, index, q, 0.0, physicsClientId=self.client)
        self._drive(q, self.force_limit_n)

    def finger_q_m(self) -> np.ndarray:
        """Finger positions (left, right), shape (2,) [m]."""
        return self.robot._positions(self._idx)

    def opening_m(self) -> float:
        """Gap between the two pads [m] (0 closed, 0.09 fully open)."""
        return float(self.finger_q_m().sum())

    def finger_forces_n(self) -> np.ndarray:
        """Motor force each finger applies along its axis, shape (2,) [N] (positive = opening)."""
        states = p.getJointStates(self.body_id, self._idx, physicsClientId=self.client)
        return np.array([s[3] for s in states])

    def contact_force_n(self, body_id: int) -> np.ndarray:
        """Total normal contact force of each finger on ``body_id``, shape (2,) [N]."""
        forces = []
        for link in self.finger_links:
            contacts = p.getContactPoints(self.body_id, body_id, linkIndexA=link, physicsClientId=self.client)
            forces.append(sum(c[9] for c in contacts))
        return np.array(forces)

    def is_holding(self, body_id: int, min_force_n: float = 0.5) -> bool:
        """True when both fingers touch ``body_id`` and each presses with at least ``min_force_n``."""
        return bool(np.all(self.contact_force_n(body_id) >= min_force_n))
