"""An operator adapted to the assistance lets the robot finish the approach (off by default)."""

import numpy as np
import pytest
from test_operator_sc import LIFT_M, P_DROP, P_HAND0, P_VIEW, RATE_HZ, T_HOME, Plant, pose, robot_grasp

from sharedgrasp.control.policies import SigmoidSlerpPolicy
from sharedgrasp.control.shared_control import SharedController
from sharedgrasp.errors import ConfigError
from sharedgrasp.messages import GraspTarget
from sharedgrasp.teleop.mapping import MappingConfig, MotionMapper
from sharedgrasp.teleop.operator import OperatorParams, SimulatedOperator, pick_and_place_goals

SHIFT_M = np.array([0.0, 0.15, 0.0])  # the second bottle stands 15 cm beside the first


def two_picks(params: OperatorParams, seed: int = 1):
    """Two picks under the shared controller; in both the robot's pre-grasp is 14 cm from the
    operator's (the 70 deg case), so the operator's own reach ends inside the assistance."""
    mapper = MotionMapper.from_config(MappingConfig())
    mapper.anchor(T_HOME, P_HAND0)
    _, q0 = mapper.inverse(T_HOME)
    first = robot_grasp(70.0)
    second = first.copy()
    second[:3, 3] += SHIFT_M
    plant = Plant(SigmoidSlerpPolicy(), GraspTarget(1, "a", first), mapper)
    plant.controller = SharedController(
        SigmoidSlerpPolicy(), [GraspTarget(1, "a", first), GraspTarget(2, "b", second)]
    )
    T_own = pose([0.74, -0.07, 0.85])
    T_own_2 = pose(T_own[:3, 3] + SHIFT_M)
    goals = pick_and_place_goals(T_own, P_DROP, T_HOME, lift_m=LIFT_M, select=1) + pick_and_place_goals(
        T_own_2, P_DROP, T_HOME, lift_m=LIFT_M, select=2
    )
    op = SimulatedOperator(
        goals,
        plant.observe,
        mapper,
        p_tracker_hand_start=P_HAND0,
        q_tracker_hand_start=q0,
        p_base_view=P_VIEW,
        params=params,
        seed=seed,
        observe_control=plant.view,
    )
    for k in range(int(90 * RATE_HZ)):
        t = k / RATE_HZ
        plant.step(t, op.read(t))
        if op.done:
            break
    return op, plant


def takeovers(plant) -> list[float]:
    """Times the robot took over (assistance -> grasping)."""
    return [t for t, a, b, _ in plant.transitions if (a, b) == ("assistance", "grasping")]


@pytest.mark.parametrize("seed", [1, 2])
def test_after_one_assisted_pick_the_adapted_operator_lets_the_robot_finish_sooner(seed):
    plain_op, plain = two_picks(OperatorParams(), seed)
    adapted_op, adapted = two_picks(OperatorParams(assistance_adaptation_picks=1), seed)
    assert plain_op.done and adapted_op.done
    assert plain.controller.completed == adapted.controller.completed == ["a", "b"]
    t_plain, t_adapted = takeovers(plain), takeovers(adapted)
    assert len(t_plain) == len(t_adapted) == 2
    # The first pick is the same (not adapted yet): the same takeover, the same events.
    assert t_adapted[0] == t_plain[0]
    first_done = next(e.t_s for e in plain_op.events if e.kind == "select" and e.detail == "2")
    assert [e for e in adapted_op.events if e.t_s < first_done] == [
        e for e in plain_op.events if e.t_s < first_done
    ]
    # The second: the adapted operator clicks as soon as it sees the assistance.
    lets = [e for e in adapted_op.events if e.kind == "let_assist"]
    assert len(lets) == 1 and lets[0].t_s > first_done
    assert not any(e.kind == "let_assist" for e in plain_op.events)
    select_2 = {
        name: next(e.t_s for e in op.events if e.kind == "select" and e.detail == "2")
        for name, op in (("plain", plain_op), ("adapted", adapted_op))
    }
    assert t_adapted[1] - select_2["adapted"] < t_plain[1] - select_2["plain"]


def test_adaptation_is_off_by_default_and_validated():
    assert OperatorParams().assistance_adaptation_picks == 0
    for bad in (-1, 1.5, True):
        with pytest.raises(ConfigError, match="assistance_adaptation_picks"):
            OperatorParams(assistance_adaptation_picks=bad).validate()
