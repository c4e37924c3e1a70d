"""The teleoperation loop: one control tick from a device sample to a joint command.

``device sample -> Kalman filter -> motion mapping (eq. 2-3) -> shared controller (eq. 11-13,
Fig. 7) -> reach clamp -> null-space IK (eq. 5-7) or a planned joint motion -> collision guard``,
with the branch switch taking over when the arm is stuck on an IK branch that cannot follow.

:meth:`TeleopLoop.step` takes the sample and the robot's measured state (:class:`RobotState`)
and returns the joint and gripper commands (:class:`TeleopCommand`). It knows nothing of the
simulator: the session in :mod:`sharedgrasp.pipeline` runs it against pybullet, and a driver of
a real arm would run it against the robot's own joint and gripper interfaces.
"""

from __future__ import annotations

import dataclasses
import logging
import math

import coal
import numpy as np

from sharedgrasp.control.placing import BoxPlacer
from sharedgrasp.control.policies import ArbitrationPolicy
from sharedgrasp.control.shared_control import ControllerConfig, SharedController
from sharedgrasp.kinematics.ik import NullSpaceIK, reach_bound
from sharedgrasp.kinematics.model import ArmModel
from sharedgrasp.messages import (
    ControlInput,
    ControlOutput,
    DeviceSample,
    GraspTarget,
    RobotFeedback,
    RobotState,
    TeleopCommand,
)
from sharedgrasp.motion.branch import BranchSwitch
from sharedgrasp.motion.guard import CollisionGuard
from sharedgrasp.motion.planner import JointPlanner
from sharedgrasp.motion.world import Obstacle
from sharedgrasp.teleop.filter import KalmanPoseFilter
from sharedgrasp.teleop.mapping import FilteredHandMapper, MotionMapper

log = logging.getLogger(__name__)


class GripperSettled:
    """True once a closing gripper's opening has stopped changing (on an object or shut)."""

    def __init__(self, still_m: float = 2e-4, ticks: int = 5):
        self.still_m, self.ticks = still_m, ticks
        self._last = math.nan
        self._count = 0

    def update(self, opening_m: float, closing: bool) -> bool:
        """Feed this tick's finger gap [m] and whether the gripper is commanded closed."""
        moving = not abs(opening_m - self._last) < self.still_m
        self._last = opening_m
        self._count = 0 if (moving or not closing) else self._count + 1
        return self._count >= self.ticks


class TeleopLoop:
    """Turns device samples into arm and gripper commands, one control tick at a time.

    Parameters
    ----------
    arm : ArmModel
        The arm's kinematic model (forward kinematics, the end-effector frame, joint limits).
    q_start_rad : ndarray, shape (7,)
        The arm's configuration when the loop starts: its first joint command.
    dt_s : float
        Control period [s].
    pose_filter, mapper, ik
        The Kalman pose filter, the motion mapping (anchored at the start pose) and the
        null-space IK.
    policy, targets, controller_config
        The arbitration policy, the numbered grasp targets and the shared controller's settings.
    motion : JointPlanner, optional
        Plans the robot's own joint motions (the takeover, the branch switch); under SC.
    box_placer : BoxPlacer, optional
        Placing assistance: where in the box to let go of the held object.
    guard : CollisionGuard, optional
        Keeps every IK step out of collision with what the robot knows of the scene.
    branch : BranchSwitch, optional
        Moves the arm to another IK branch when it cannot follow a reachable command.
    """

    def __init__(
        self,
        arm: ArmModel,
        q_start_rad: np.ndarray,
        dt_s: float,
        *,
        pose_filter: KalmanPoseFilter,
        mapper: MotionMapper,
        ik: NullSpaceIK,
        policy: ArbitrationPolicy,
        targets: list[GraspTarget],
        controller_config: ControllerConfig,
        motion: JointPlanner | None = None,
        box_placer: BoxPlacer | None = None,
        guard: CollisionGuard | None = None,
        branch: BranchSwitch | None = None,
    ):
        self.arm = arm
        self.dt_s = dt_s
        self.q_cmd_rad = np.array(q_start_rad, dtype=float)
        self.filter = pose_filter
        self.mapper = mapper
        self.hand_mapper = FilteredHandMapper(mapper)
        self.ik = ik
        self.motion = motion
        self.guard = guard
        self.branch = branch
        self._box_placer = box_placer
        self.controller = SharedController(
            policy, targets, controller_config, motion=motion,
            placer=self._release_pose if box_placer is not None else None,
        )  # fmt: skip
        self._gripper_settled = GripperSettled()
        self._p_shoulder, self._reach_m = reach_bound(arm)
        self._clamp_logged = False
        self._switch = None  # (trajectory, t0_s) of the branch switch under way
        self.guard_stats = {
            "ticks_constrained": 0,
            "ticks_changed": 0,
            "failures": 0,
            "min_distance_m": math.inf,
            "changed_near": {},  # ticks changed, per nearest obstacle
        }

    # -- the tick -----------------------------------------------------------------------------
    def step(self, t_s: float, sample: DeviceSample, robot: RobotState) -> TeleopCommand:
        """One control tick at time ``t_s`` [s]: the commands for this sample and robot state.

        Without a hand pose yet (the filter has seen no valid sample) the command holds the arm
        where it is; tracking lost, the filter holds its last pose and so does the command.
        """
        estimate = self.filter.update(sample)
        T_hand = self.hand_mapper.update(estimate)
        if T_hand is None:  # no pose yet: hold the arm where it is
            T_hand = self.arm.fk(self.q_cmd_rad)
        out = self.controller.update(
            ControlInput(
                t_s,
                T_hand,
                tracking_ok=not estimate.tracking_lost,
                trigger=sample.trigger > 0.5,
                select=sample.select,
                abort=sample.grip_button,
            ),
            RobotFeedback(
                gripper_closed=self._gripper_settled.update(robot.gripper_opening_m, robot.gripper_closing),
                gripper_opening_m=robot.gripper_opening_m,
                T_base_ee=robot.T_base_ee,
                q_arm_cmd=self.q_cmd_rad,
            ),
        )
        if out.reanchor and estimate.has_pose:
            self.mapper.anchor(
                out.T_base_ee_cmd, estimate.p_tracker_controller, estimate.q_tracker_controller
            )
        self._carry(out)
        self.ik.set_preferred_posture(self._posture(out))
        self.q_cmd_rad = self._joint_command(t_s, out)
        return TeleopCommand(self.q_cmd_rad, out.gripper_close, out, T_hand, estimate)

    def _joint_command(self, t_s: float, out: ControlOutput) -> np.ndarray:
        """The arm's next joint command: the robot's planned motion, a branch switch, or the IK
        step towards the (reach-clamped) command, kept out of collision by the guard."""
        if out.q_arm_cmd is not None:  # the robot's planned joint motion
            self._end_switch()
            return out.q_arm_cmd
        T_ik = self._inside_reach(out.T_base_ee_cmd)
        q_switch = self._branch_switching(t_s, out, T_ik)
        if q_switch is not None:
            return q_switch
        return self._guarded(self.ik.step(self.q_cmd_rad, T_ik, self.dt_s), out.state.value)

    # -- the parts of a tick ------------------------------------------------------------------
    def _posture(self, out: ControlOutput) -> np.ndarray | None:
        """The IK's preferred posture: the default moved towards the controller's ``q_posture`` by
        its weight (the robot's share of authority), None for the default."""
        if out.q_posture is None:
            return None
        w = float(np.clip(out.posture_weight, 0.0, 1.0))
        return (1.0 - w) * self.arm.q_prefer + w * np.asarray(out.q_posture, dtype=float)

    def _inside_reach(self, T_base_cmd: np.ndarray) -> np.ndarray:
        """The IK target, its position clamped into the arm's reach ball around the shoulder.

        An operator can drive the mapped hand anywhere; the robot is asked for the nearest point it
        could reach, never for a pose metres away (which would wind the arm into its limits).
        """
        offset = T_base_cmd[:3, 3] - self._p_shoulder
        dist = float(np.linalg.norm(offset))
        if dist <= self._reach_m:
            return T_base_cmd
        if not self._clamp_logged:
            log.warning("commanded pose %.2f m from the shoulder, beyond the arm's reach: clamped", dist)
            self._clamp_logged = True
        T = T_base_cmd.copy()
        T[:3, 3] = self._p_shoulder + offset * (self._reach_m / dist)
        return T

    def _guarded(self, q_next: np.ndarray, state: str) -> np.ndarray:
        """The IK's next command, its step kept out of collision by the guard. The selected target
        is excepted (the operator's own grasp goes round it and the hand carries it) but not under
        assistance, where the blend moves the hand: it turns the gripper toward the pre-grasp
        beside the target, and unguarded a finger swept into it (measured: a bottle pushed 1.5 cm
        during assistance, then 3 cm, its grasp lost and the bottle knocked over)."""
        if self.guard is None:
            return q_next
        excepted = self.guard_excepted(state)
        if excepted and self.guard.world.carried == excepted:
            excepted = ""  # carried: its pairs are its own, against everything but the hand
        self.guard.ignore(excepted)
        q_cmd = self.q_cmd_rad
        result = self.guard.filter(q_cmd, q_next - q_cmd, self.dt_s, self.ik.step_bound(self.dt_s))
        stats = self.guard_stats
        stats["ticks_constrained"] += int(result.constrained_pairs > 0)
        stats["ticks_changed"] += int(result.changed)
        stats["failures"] += int(bool(result.failed))
        stats["min_distance_m"] = min(stats["min_distance_m"], result.min_distance_m)
        if result.changed:
            obstacle = result.nearest.split("/")[-1]
            stats["changed_near"][obstacle] = stats["changed_near"].get(obstacle, 0) + 1
        return q_cmd + result.dq

    def guard_excepted(self, state: str) -> str:
        """The obstacle the guard lets the arm touch in controller state ``state``: the selected
        target's, except under assistance ("" for none; see :meth:`_guarded`)."""
        selected = self.controller.selected
        excepted = selected is not None and state != "assistance"
        return selected.obstacle if excepted else ""

    def _branch_switching(self, t_s: float, out: ControlOutput, T_ik: np.ndarray) -> np.ndarray | None:
        """The branch switch's command this tick, if one is under way or starts now (the operator
        driving, the arm stuck off a command it could follow on another branch), else None."""
        if (
            self.branch is None
            or out.state.value not in ("initial", "post_grasping")
            or self.controller.placing
        ):
            self._end_switch()
            return None
        if self._switch is None:
            trajectory = self.branch.update(t_s, self.q_cmd_rad, T_ik)
            if trajectory is None:
                return None
            self._switch = (trajectory, t_s)
        trajectory, t0 = self._switch
        if t_s - t0 >= trajectory.duration_s:
            self._end_switch()
        return trajectory.at(t_s - t0)

    def _end_switch(self) -> None:
        self._switch = None
        if self.branch is not None:
            self.branch.reset()

    # -- the object in the hand ---------------------------------------------------------------
    def _carry(self, out: ControlOutput) -> None:
        """Keep the collision world's held object with the hand: from the lift's end (the
        operator takes over, ``post_grasping``) the selected object moves with the last arm joint,
        and the guard keeps it off the table, the box and the other objects as it keeps the links;
        let go, it leaves the world (:meth:`_put_down`)."""
        if self.motion is None:
            return
        world = self.motion.world
        if world.carried is not None and out.state.value != "post_grasping":
            self._put_down()
        elif world.carried is None and out.state.value == "post_grasping":
            held = self._held_in_hand()
            if held is not None:
                obstacle, T_ee_object = held
                T_base_object = self.arm.fk(self.q_cmd_rad) @ T_ee_object
                world.carry(dataclasses.replace(obstacle, T_base_obstacle=T_base_object), self.q_cmd_rad)

    def _put_down(self) -> None:
        """The carried object let go (over the box, or dropped): out of the collision world, as
        the robot does not perceive the box's contents. (Kept in the world, upright where it was
        let go, the next lowering's guard held the hand off that model in the tight box, and the
        open fingers, still around the object just let go, started inside it: two of the default
        study's SC trials failed that way; see docs/assistance.md.)"""
        self.motion.world.put_down()

    def _held_in_hand(self) -> tuple[Obstacle, np.ndarray] | None:
        """The selected object's obstacle and its pose in the end-effector frame, held as it was
        grasped (``T_ee_object``), or None without an active grasp or an obstacle."""
        selected, T_grasp = self.controller.selected, self.controller.T_base_active_grasp
        if selected is None or T_grasp is None or self.motion is None:
            return None
        obstacle = self.motion.world.obstacles.get(selected.obstacle)
        if obstacle is None:
            return None
        world = self.motion.world
        if world.carried == selected.obstacle:  # where the world carries it, in the hand's frame
            return obstacle, np.linalg.inv(self.arm.fk(self.q_cmd_rad)) @ world.carried_pose(self.q_cmd_rad)
        return obstacle, np.linalg.inv(T_grasp) @ obstacle.T_base_obstacle

    def _release_pose(self, T_base_ee: np.ndarray) -> np.ndarray | None:
        """Placing assistance: where to let go of the held object (None: not over the box)."""
        held = self._held_in_hand()
        if held is None or not isinstance(held[0].geometry, coal.Cylinder):
            return None
        obstacle, T_ee_object = held
        geometry = obstacle.geometry
        return self._box_placer.release_pose(
            T_base_ee, T_ee_object, geometry.radius, 2.0 * geometry.halfLength
        )
