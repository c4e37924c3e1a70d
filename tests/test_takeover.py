"""The robot's takeover: a planned joint motion to the pre-grasp configuration from wherever the
operator left the arm (another branch, a joint on its limit), then the Cartesian way in; the next
grasp option when one cannot be reached; a hand-back with the reason when none can."""

from dataclasses import dataclass

import numpy as np
import pytest

from sharedgrasp.control.policies import SigmoidSlerpPolicy
from sharedgrasp.control.shared_control import SharedController
from sharedgrasp.geometry import rotation_angle, translate_along_approach
from sharedgrasp.kinematics.ik import NullSpaceIK
from sharedgrasp.messages import ControlInput, ControlState, GraspOption, GraspTarget, RobotFeedback
from sharedgrasp.motion.planner import JointPlanner, PlannedMotion
from sharedgrasp.motion.world import CollisionWorld, Obstacle

DT = 0.01


def _grasp_option(arm, q_grasp):
    T_g = arm.fk(q_grasp)
    solution = NullSpaceIK(arm).solve(translate_along_approach(T_g, -0.12), q_grasp)
    assert solution.converged
    return GraspOption(T_g, q_grasp, solution.q)


def _run(controller, arm, q_start, T_hand, ticks=900):
    """Close the loop with a perfect position-controlled arm: the measured pose is the command's."""
    q = q_start.copy()
    ik = NullSpaceIK(arm)
    outs, qs = [], [q.copy()]
    for k in range(ticks):
        fb = RobotFeedback(
            gripper_closed=bool(outs and outs[-1].gripper_close),
            gripper_opening_m=0.05,
            T_base_ee=arm.fk(q),
            q_arm_cmd=q,
        )
        out = controller.update(
            ControlInput(k * DT, T_hand, trigger=k == 5, select=1 if k == 0 else None), fb
        )
        ik.set_preferred_posture(out.q_posture)
        q = out.q_arm_cmd if out.q_arm_cmd is not None else ik.step(q, out.T_base_ee_cmd, DT)
        outs.append(out)
        qs.append(q.copy())
        if out.phase is not None and out.phase.value == "closing":
            break
    return outs, np.array(qs)


def test_takeover_from_another_branch_and_a_joint_limit_reaches_the_grasp(arm):
    q_grasp = arm.q_prefer + np.array([0.1, 0.2, 0.0, -0.3, 0.2, 0.0, 0.1])
    option = _grasp_option(arm, q_grasp)
    # The operator left the arm with arm_1 on its lower limit and the wrist turned far away: the
    # per-tick IK could not get to the grasp's branch from there.
    q_start = option.q_pregrasp + np.array([-1.0, 0.3, 0.8, 0.0, -0.8, 0.3, -1.2])
    q_start = np.clip(q_start, arm.limits.lower, arm.limits.upper)
    q_start[0] = arm.limits.lower[0]
    world = CollisionWorld(arm, [Obstacle.box("table", (0.8, 1.2, 0.04), (0.8, 0.0, 0.3))])
    assert not world.in_collision(q_start) and not world.in_collision(option.q_pregrasp)
    target = GraspTarget(1, "bottle", option.T_base_grasp, symmetric_about_approach=False,
                         q_grasp=option.q_grasp, q_pregrasp=option.q_pregrasp)  # fmt: skip
    ctl = SharedController(SigmoidSlerpPolicy(), [target], motion=JointPlanner(world, seed=0))
    T_hand = translate_along_approach(option.T_base_grasp, -0.15)
    outs, qs = _run(ctl, arm, q_start, T_hand)
    assert outs[-1].phase.value == "closing", [e.text for o in outs for e in o.events]
    assert np.allclose(arm.fk(qs[-1])[:3, 3], option.T_base_grasp[:3, 3], atol=0.01)
    assert rotation_angle(arm.fk(qs[-1])[:3, :3], option.T_base_grasp[:3, :3]) < 0.1
    (takeover,) = ctl.takeovers
    assert takeover.ok and takeover.option == 0 and takeover.min_clearance_m >= 0.01 - 1e-9
    # The command never jumps: each joint moves at most its velocity limit per tick.
    v = np.asarray(arm.model.velocityLimit)
    assert np.all(np.abs(np.diff(qs, axis=0)) <= v * DT + 1e-9)
    assert np.all(qs >= arm.limits.lower - 1e-9) and np.all(qs <= arm.limits.upper + 1e-9)
    assert not any(world.in_collision(q) for q in qs[::10] if np.max(np.abs(q - q_start)) > 0.25)


@dataclass
class _Refusing:
    """A planner that refuses the goals in ``refused`` and reaches any other in one tick."""

    arm: object
    refused: list

    def plan(self, q_start, q_goal, *, target=""):
        if any(np.allclose(q_goal, r) for r in self.refused):
            return PlannedMotion(None, "", 0.001, "blocked")
        from sharedgrasp.motion.trajectory import TimingLimits, time_path

        return PlannedMotion(
            time_path(np.array([q_start, q_goal]), self.arm.model.velocityLimit, TimingLimits()),
            "straight",
            0.001,
        )

    def pose(self, q):
        return self.arm.fk(q)


def test_the_next_grasp_option_is_taken_and_a_hand_back_says_why(arm):
    first = _grasp_option(arm, arm.q_prefer + np.array([0.1, 0.2, 0.0, -0.3, 0.2, 0.0, 0.1]))
    second = _grasp_option(arm, arm.q_prefer + np.array([0.05, 0.1, 0.1, -0.2, 0.0, -0.2, -0.2]))
    target = GraspTarget(1, "bottle", first.T_base_grasp, symmetric_about_approach=False,
                         q_grasp=first.q_grasp, q_pregrasp=first.q_pregrasp, fallbacks=(second,))  # fmt: skip
    T_hand = translate_along_approach(first.T_base_grasp, -0.15)
    ctl = SharedController(SigmoidSlerpPolicy(), [target], motion=_Refusing(arm, [first.q_pregrasp]))
    outs, qs = _run(ctl, arm, first.q_pregrasp + 0.05, T_hand)
    assert [t.option for t in ctl.takeovers] == [0, 1] and ctl.takeovers[1].ok
    assert outs[-1].phase.value == "closing"
    assert np.allclose(arm.fk(qs[-1])[:3, 3], second.T_base_grasp[:3, 3], atol=0.01)

    ctl = SharedController(
        SigmoidSlerpPolicy(), [target], motion=_Refusing(arm, [first.q_pregrasp, second.q_pregrasp])
    )
    outs, _ = _run(ctl, arm, first.q_pregrasp + 0.05, T_hand, ticks=20)
    handback = [e for o in outs for e in o.events if e.kind == "transition" and e.to_state == "initial"]
    assert (
        handback
        and "no collision-free motion to a pre-grasp" in handback[0].text
        and "blocked" in handback[0].text
    )
    assert outs[-1].state == ControlState.INITIAL
    assert all(not t.ok for t in ctl.takeovers) and len(ctl.takeovers) == 2


def test_assistance_turns_the_posture_towards_the_pregrasp_configuration(arm):
    option = _grasp_option(arm, arm.q_prefer + np.array([0.1, 0.2, 0.0, -0.3, 0.2, 0.0, 0.1]))
    target = GraspTarget(1, "bottle", option.T_base_grasp, symmetric_about_approach=False,
                         q_grasp=option.q_grasp, q_pregrasp=option.q_pregrasp)  # fmt: skip
    ctl = SharedController(SigmoidSlerpPolicy(), [target])
    T_far = translate_along_approach(option.T_base_grasp, -0.12 - 0.28)
    ctl.update(ControlInput(0.0, T_far, select=1))
    out = ctl.update(ControlInput(0.01, T_far))
    assert out.state == ControlState.ASSISTANCE
    np.testing.assert_array_equal(out.q_posture, option.q_pregrasp)
    assert out.posture_weight == pytest.approx(1.0 - out.alpha)
    weights = []
    for k in range(2, 60):
        T = translate_along_approach(option.T_base_grasp, -0.12 - 0.28 + 0.0025 * k)
        out = ctl.update(ControlInput(k * DT, T))
        if out.state == ControlState.ASSISTANCE:
            weights.append(out.posture_weight)
    assert weights[-1] > weights[0] and np.all(np.diff(weights) >= -1e-12)
