"""The teleoperation loop alone, without the simulator: synthetic device samples and a fake robot
that follows its joint command exactly. The loop tracks a commanded hand pose, its gripper
command follows the trigger, and a lost tracker holds the arm."""

import subprocess
import sys

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sharedgrasp.control.policies import DirectPolicy
from sharedgrasp.control.shared_control import ControllerConfig
from sharedgrasp.geometry import rotation_angle
from sharedgrasp.kinematics.ik import NullSpaceIK
from sharedgrasp.kinematics.model import Q_PREFER_RAD
from sharedgrasp.messages import DeviceSample, GraspTarget, RobotState
from sharedgrasp.profiles import minimum_jerk
from sharedgrasp.teleop.filter import KalmanPoseFilter
from sharedgrasp.teleop.mapping import MappingConfig, MotionMapper
from sharedgrasp.teleop_loop import TeleopLoop

DT_S = 0.01  # 100 Hz control
P_HAND_START_M = np.array([0.0, 1.1, -0.35])  # where the hand starts, tracker frame


class FakeRobot:
    """An arm that is where it was commanded last tick, and a gripper whose fingers move at
    5 cm/s between open (9 cm) and shut (on a 6 cm bottle)."""

    def __init__(self, arm, q_rad):
        self.arm, self.q_rad = arm, np.array(q_rad, dtype=float)
        self.closing, self.opening_m = False, 0.09

    def state(self) -> RobotState:
        return RobotState(self.arm.fk(self.q_rad), self.opening_m, self.closing, self.q_rad.copy())

    def apply(self, command) -> None:
        self.q_rad = command.q_arm_cmd_rad.copy()
        self.closing = command.gripper_close
        goal = 0.06 if self.closing else 0.09
        self.opening_m += float(np.clip(goal - self.opening_m, -0.05 * DT_S, 0.05 * DT_S))


@pytest.fixture
def setup(arm):
    """A loop in direct control at the arm's preferred posture, its mapping anchored there, the
    fake robot, and the hand's start orientation in the tracker frame."""
    mapper = MotionMapper.from_config(MappingConfig())
    T_home = arm.fk(Q_PREFER_RAD)
    q_hand0 = Rotation.from_matrix(mapper.R_base_tracker.T @ T_home[:3, :3]).as_quat()
    mapper.anchor(T_home, P_HAND_START_M, q_hand0)
    loop = TeleopLoop(
        arm, Q_PREFER_RAD, DT_S,
        pose_filter=KalmanPoseFilter(), mapper=mapper, ik=NullSpaceIK(arm),
        policy=DirectPolicy(), targets=[GraspTarget(1, "bottle", None, "direct control")],
        controller_config=ControllerConfig(),
    )  # fmt: skip
    return loop, FakeRobot(arm, Q_PREFER_RAD), mapper, q_hand0


def sample_at(t_s, p_tracker, q_tracker, **fields) -> DeviceSample:
    return DeviceSample(t_s, p_tracker, q_tracker, **fields)


def run(loop, robot, samples_of_t, duration_s: float, t0_s: float = 0.0) -> list:
    """Step the loop against the fake robot; the commands, one per tick."""
    commands = []
    for k in range(round(duration_s / DT_S)):
        t_s = t0_s + k * DT_S
        command = loop.step(t_s, samples_of_t(t_s), robot.state())
        robot.apply(command)
        commands.append(command)
    return commands


def test_the_joint_commands_bring_the_hand_to_the_commanded_pose(setup, arm):
    """The hand moved 8 cm forward, 5 cm left and 4 cm up in the base frame, and turned 0.3 rad
    about its vertical: within a second the arm's end-effector is at the mapped pose."""
    loop, robot, mapper, q_hand0 = setup
    T_home = arm.fk(Q_PREFER_RAD)
    dp_base = np.array([0.08, 0.05, 0.04])
    turn_base = np.array([0.0, 0.0, 0.3])  # rotation vector [rad], base frame

    def samples(t_s):
        """A minimum-jerk move (0.6 s to get there, then still): no step in speed, which the
        filter's gate would reject as a tracker jump and absorb into the mapping's onset."""
        s = float(minimum_jerk(t_s / 0.6)[0])
        p = P_HAND_START_M + mapper.R_base_tracker.T @ (s * dp_base)
        # A turn about a base axis is a turn about that axis seen in the tracker frame (eq. 3).
        R_turn = Rotation.from_rotvec(mapper.R_base_tracker.T @ (s * turn_base))
        return sample_at(t_s, p, (R_turn * Rotation.from_quat(q_hand0)).as_quat())

    commands = run(loop, robot, samples, 1.5)
    T_goal = T_home.copy()
    T_goal[:3, 3] += dp_base
    T_goal[:3, :3] = Rotation.from_rotvec(turn_base).as_matrix() @ T_home[:3, :3]
    T_ee = arm.fk(commands[-1].q_arm_cmd_rad)
    assert np.linalg.norm(T_ee[:3, 3] - T_goal[:3, 3]) < 0.003
    assert rotation_angle(T_ee[:3, :3], T_goal[:3, :3]) < 0.02
    # The controller was asked for the mapped hand: desired = hand in direct control.
    np.testing.assert_allclose(commands[-1].control.T_base_ee_cmd, commands[-1].T_base_hand)
    assert all(c.q_arm_cmd_rad.shape == (arm.nq,) and np.all(np.isfinite(c.q_arm_cmd_rad)) for c in commands)


def test_the_gripper_command_follows_the_trigger(setup):
    loop, robot, _, q_hand0 = setup

    def trigger(t_s):
        return 1.0 if 0.3 <= t_s < 0.8 else 0.0  # pulled at 0.3 s, released at 0.8 s

    commands = run(
        loop, robot, lambda t_s: sample_at(t_s, P_HAND_START_M, q_hand0, trigger=trigger(t_s)), 1.2
    )
    closed = [c.gripper_close for c in commands]
    ticks = np.arange(len(commands)) * DT_S
    assert closed == [bool(0.3 <= t < 0.8) for t in ticks]
    assert all(c.control.state.value == "initial" for c in commands)  # direct control throughout


def test_a_lost_tracker_holds_the_arm(setup, arm):
    """Tracking lost (an occluded controller whose driver reports garbage): once the filter has
    coasted out, the joint command does not move, and it is where it was when tracking was lost."""
    loop, robot, _, q_hand0 = setup
    p_held = P_HAND_START_M + np.array([0.03, 0.0, 0.0])

    def samples(t_s):
        if t_s < 1.0:
            return sample_at(t_s, p_held, q_hand0)
        garbage = p_held + np.array([5.0, -3.0, 2.0]) * np.sin(7.0 * t_s)
        return sample_at(t_s, garbage, q_hand0, tracking_valid=False, invalid_reason="occluded")

    commands = run(loop, robot, samples, 3.0)
    q_before_loss = commands[99].q_arm_cmd_rad
    lost = [c for c in commands[100:] if c.estimate.tracking_lost]
    assert len(lost) > 150  # lost after the filter's 0.15 s of coasting, for the rest of the run
    # The command is the held pose: the IK only settles its last nanoradians.
    for command in lost:
        assert np.abs(command.q_arm_cmd_rad - lost[0].q_arm_cmd_rad).max() < 1e-6
        np.testing.assert_allclose(command.control.T_base_ee_cmd, lost[0].control.T_base_ee_cmd)
    assert np.abs(lost[-1].q_arm_cmd_rad - q_before_loss).max() < 1e-3
    T_before, T_lost = arm.fk(q_before_loss), arm.fk(lost[-1].q_arm_cmd_rad)
    assert np.linalg.norm(T_lost[:3, 3] - T_before[:3, 3]) < 1e-3


def test_without_a_pose_yet_the_arm_stays_where_it_is(setup):
    """A device whose first samples are invalid: no pose to map, the command holds the start."""
    loop, robot, _, q_hand0 = setup
    invalid = lambda t_s: sample_at(t_s, [np.nan] * 3, q_hand0, tracking_valid=False)  # noqa: E731
    commands = run(loop, robot, invalid, 0.3)
    for command in commands:
        assert not command.estimate.has_pose
        np.testing.assert_allclose(command.q_arm_cmd_rad, Q_PREFER_RAD, atol=1e-9)


def test_a_command_beyond_reach_is_clamped_into_it(setup, arm, caplog):
    """The hand driven 2 m forward: the IK is asked for the nearest pose in reach (logged once),
    and the arm stays finite and inside its limits instead of winding up."""
    loop, robot, mapper, q_hand0 = setup
    p_far = P_HAND_START_M + mapper.R_base_tracker.T @ np.array([2.0, 0.0, 0.0])
    with caplog.at_level("WARNING", logger="sharedgrasp.teleop_loop"):
        commands = run(loop, robot, lambda t_s: sample_at(t_s, p_far, q_hand0), 1.0)
    assert sum("beyond the arm's reach" in r.message for r in caplog.records) == 1
    q = commands[-1].q_arm_cmd_rad
    assert np.all(np.isfinite(q)) and arm.limits.contains(q)


def test_the_loop_needs_no_simulator():
    """The loop's module and everything it imports leave pybullet and sharedgrasp.sim unloaded."""
    code = (
        "import sys, sharedgrasp.teleop_loop\n"
        "bad = [m for m in sys.modules if m == 'pybullet' or m.startswith('sharedgrasp.sim')]\n"
        "print(bad)\n"
        "sys.exit(1 if bad else 0)\n"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stdout + result.stderr
