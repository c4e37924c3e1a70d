"""Branch switching while the operator drives, and the tracking measure that reports it."""

import math

import numpy as np
import pytest

from sharedgrasp.errors import ConfigError
from sharedgrasp.kinematics.chain import ArmChain
from sharedgrasp.kinematics.ik import NullSpaceIK
from sharedgrasp.kinematics.model import ArmModel
from sharedgrasp.measures import attainable, tracking_error
from sharedgrasp.motion.branch import BranchOptions, BranchSwitch
from sharedgrasp.motion.planner import JointPlanner
from sharedgrasp.motion.world import CollisionWorld

DT_S = 0.01


@pytest.fixture(scope="module")
def arm():
    return ArmModel()


@pytest.fixture(scope="module")
def world(arm):
    return CollisionWorld(arm, [])


def _pose_error(ik, q, T):
    e = ik.pose_error(q, T)
    return float(np.linalg.norm(e[:3])), float(np.linalg.norm(e[3:]))


def _track(ik, q, T, ticks=300):
    for _ in range(ticks):
        q = ik.step(q, T, DT_S)
    return q


@pytest.fixture(scope="module")
def stuck(arm, world):
    """A collision-free start and a reachable command (the pose of another collision-free
    configuration) that the per-tick IK from that start does not reach in 3 s."""
    ik = NullSpaceIK(arm)
    rng = np.random.default_rng(1)
    lo, hi = arm.limits.lower, arm.limits.upper
    for _ in range(200):
        q_a = rng.uniform(lo + 0.25 * (hi - lo), hi - 0.25 * (hi - lo))
        q_b = np.clip(q_a + rng.normal(0.0, 0.8, 7), lo, hi)
        if world.in_collision(q_a) or world.in_collision(q_b):
            continue
        T = arm.fk(q_b)
        e_p, e_r = _pose_error(ik, _track(ik, q_a, T), T)
        if e_p > 0.01 or e_r > math.radians(5.0):
            return q_a, T
    pytest.fail("no stuck case among 200 random pairs")


def test_a_stuck_arm_is_moved_to_a_branch_that_reaches_the_command(arm, world, stuck):
    q_a, T = stuck
    switch = BranchSwitch(JointPlanner(world, seed=0), seed=0)
    assert switch.update(0.0, q_a, T) is None  # off the command, not yet for long
    trajectory = switch.update(0.55, q_a, T)
    assert trajectory is not None
    record = switch.records[-1]
    assert record.outcome == "switched" and record.joint_change_rad >= BranchOptions().min_switch_rad
    Q = trajectory.sample(DT_S)
    np.testing.assert_allclose(Q[0], q_a, atol=1e-9)
    assert np.all(Q >= arm.limits.lower - 1e-9) and np.all(Q <= arm.limits.upper + 1e-9)
    assert not any(world.in_collision(q, with_clearance=False) for q in Q)
    ik = NullSpaceIK(arm)
    e_p, e_r = _pose_error(ik, Q[-1], T)
    assert e_p <= 2e-3 and e_r <= math.radians(1.0)
    # From the new branch the per-tick IK holds the command.
    e_p, e_r = _pose_error(ik, _track(ik, Q[-1], T, ticks=50), T)
    assert e_p <= 2e-3 and e_r <= math.radians(1.0)


def test_the_same_seed_gives_the_same_switch(world, stuck):
    q_a, T = stuck
    ends = []
    for _ in range(2):
        switch = BranchSwitch(JointPlanner(world, seed=3), seed=3)
        switch.update(0.0, q_a, T)
        trajectory = switch.update(0.55, q_a, T)
        ends.append(trajectory.at(trajectory.duration_s))
    np.testing.assert_array_equal(ends[0], ends[1])


def test_an_arm_that_follows_is_left_alone(arm, world):
    switch = BranchSwitch(JointPlanner(world, seed=0), seed=0)
    q = arm.q_prefer.copy()
    for k in range(50):
        assert switch.update(k * DT_S, q, arm.fk(q)) is None
    assert switch.records == []


def test_an_unreachable_command_is_reported_and_not_queried_every_tick(arm, world):
    switch = BranchSwitch(JointPlanner(world, seed=0), seed=0)
    q = arm.q_prefer.copy()
    T = arm.fk(q)
    T[:3, 3] += [2.0, 0.0, 0.0]  # 2 m further: beyond the arm's reach
    for k in range(60):
        assert switch.update(k * DT_S, q, T) is None
    assert [r.outcome for r in switch.records] == ["unreachable"]  # one query, then retry_s
    assert switch.summary()["outcomes"] == {"unreachable": 1}


def test_bad_options_are_refused():
    with pytest.raises(ConfigError, match="samples"):
        BranchOptions(samples=0).validate()
    with pytest.raises(ConfigError, match="stuck_after_s"):
        BranchOptions(stuck_after_s=-1.0).validate()


def test_tracking_measure_counts_lag_against_the_follow_delay(arm):
    chain = ArmChain.from_model(arm)
    n = 100
    T_cmd = np.repeat(arm.fk(arm.q_prefer)[None], n, axis=0)
    T_ee = T_cmd.copy()
    T_ee[20:70, 0, 3] += 0.02  # 2 cm off for 0.5 s
    states = np.array(["initial"] * n)
    e = tracking_error(T_cmd, T_ee, states, chain, DT_S)["initial"]
    assert e["within_1cm_5deg"] == pytest.approx(0.5)
    assert e["reachable"] == 1.0
    # Off for ticks 20-69: the first 30 are within the 0.3 s the arm is allowed.
    assert e["followed_within_0p3s"] == pytest.approx(0.8)
    assert e["position_m"]["max"] == pytest.approx(0.02, abs=1e-4)


def test_attainable_means_a_solution_within_the_joint_travel_from_where_the_arm_was(arm):
    """A pose of q_a is attainable from q_a with any travel, from a configuration 0.8 rad away
    on the elbow only with travel that covers the 0.8 rad (no other solution lies near it)."""
    chain = ArmChain.from_model(arm)
    q_a = arm.q_prefer.copy()
    T = arm.fk(q_a)[None]
    q_far = q_a.copy()
    q_far[3] -= 0.8
    small, large = np.full(7, 0.1), np.full(7, 1.0)
    assert attainable(chain, T, q_a[None], small)[0]
    assert attainable(chain, T, q_far[None], large)[0]
    assert not attainable(chain, T, q_far[None], small)[0]
    # Deterministic for a seed, on a batch whose verdicts differ (elbow 0.05-0.8 rad away, travel
    # 0.3 rad); only solutions the check accepts count.
    q_batch = np.repeat(q_a[None], 16, axis=0)
    q_batch[:, 3] -= np.linspace(0.05, 0.8, 16)
    T_batch = np.repeat(T, 16, axis=0)
    first = attainable(chain, T_batch, q_batch, np.full(7, 0.3), seed=3)
    assert first.any() and not first.all()
    np.testing.assert_array_equal(first, attainable(chain, T_batch, q_batch, np.full(7, 0.3), seed=3))
    assert not attainable(chain, T, q_a[None], large, collision_free=lambda q: False)[0]


def test_tracking_measure_counts_only_attainable_commands_when_given_the_joints(arm):
    """The arm held 0.8 rad away on the elbow for 0.6 s: with the velocity limits the command is
    attainable within 0.3 s and the late ticks count as misses; with limits a hundred times lower
    it is not, and they are left out of the attainable share."""
    chain = ArmChain.from_model(arm)
    n = 100
    q_a = arm.q_prefer.copy()
    q_far = q_a.copy()
    q_far[3] -= 0.8
    T_cmd = np.repeat(arm.fk(q_a)[None], n, axis=0)
    q = np.repeat(q_a[None], n, axis=0)
    q[20:80] = q_far
    T_ee = np.array([arm.fk(qk) for qk in q])
    states = np.array(["initial"] * n)
    v = np.asarray(arm.model.velocityLimit, dtype=float)[:7]
    fast = tracking_error(T_cmd, T_ee, states, chain, DT_S, q=q, velocity_limit=v)["initial"]
    assert fast["followed_within_0p3s"] == pytest.approx(0.7)  # ticks 50-79 are late
    assert fast["attainable"] == 1.0 and fast["followed_when_attainable"] == pytest.approx(0.7)
    slow = tracking_error(T_cmd, T_ee, states, chain, DT_S, q=q, velocity_limit=v / 100)["initial"]
    assert slow["followed_within_0p3s"] == pytest.approx(0.7)
    assert slow["attainable"] == pytest.approx(0.7) and slow["followed_when_attainable"] == 1.0
    assert "attainable" not in tracking_error(T_cmd, T_ee, states, chain, DT_S)["initial"]


def test_tracking_measure_leaves_out_commands_beyond_reach(arm):
    chain = ArmChain.from_model(arm)
    n = 40
    T_ee = np.repeat(arm.fk(arm.q_prefer)[None], n, axis=0)
    T_cmd = T_ee.copy()
    T_cmd[:, 0, 3] += 2.0
    e = tracking_error(T_cmd, T_ee, np.array(["post_grasping"] * n), chain, DT_S)["post_grasping"]
    assert e["within_1cm_5deg"] == 0.0 and e["reachable"] == 0.0
    assert e["within_when_reachable"] is None and e["followed_within_0p3s"] is None


def test_tracking_measure_leaves_out_commands_only_reachable_through_an_obstacle(arm):
    """A command with the hand inside a block is reachable by IK, not collision-free: with the
    world's contact check it is left out; with the block elsewhere it counts."""
    from sharedgrasp.motion.world import Obstacle

    chain = ArmChain.from_model(arm)
    n = 40
    T_ee = np.repeat(arm.fk(arm.q_prefer)[None], n, axis=0)
    T_cmd = T_ee.copy()
    T_cmd[:, 2, 3] -= 0.10  # 10 cm lower, never followed
    states = np.array(["initial"] * n)
    for p_block, expected in (([*T_cmd[0, :2, 3], T_cmd[0, 2, 3]], 0.0), ([0.0, 1.0, 0.5], 1.0)):
        touches = CollisionWorld(arm, [Obstacle.box("block", (0.3, 0.3, 0.02), p_block)]).contact_check()
        e = tracking_error(T_cmd, T_ee, states, chain, DT_S, collision_free=lambda q, t=touches: not t(q))
        assert e["initial"]["reachable"] == expected
    assert tracking_error(T_cmd, T_ee, states, chain, DT_S)["initial"]["reachable"] == 1.0


def test_tracking_measure_checks_each_command_against_the_scene_of_its_tick(arm):
    """The block under the command is there for the first 20 ticks only (an object carried away):
    with the per-tick checks those ticks are left out and the rest count; with the first scene's
    check for every tick none would."""
    from sharedgrasp.motion.world import Obstacle

    chain = ArmChain.from_model(arm)
    n = 40
    T_ee = np.repeat(arm.fk(arm.q_prefer)[None], n, axis=0)
    T_cmd = T_ee.copy()
    T_cmd[:, 2, 3] -= 0.10
    states = np.array(["initial"] * n)
    block = CollisionWorld(arm, [Obstacle.box("block", (0.3, 0.3, 0.02), T_cmd[0, :3, 3])]).contact_check()
    empty = CollisionWorld(arm, []).contact_check()
    asked = []

    def at(tick):
        asked.append(tick)
        touches = block if tick < 20 else empty
        return lambda q: not touches(q)

    e = tracking_error(T_cmd, T_ee, states, chain, DT_S, collision_free_at=at)["initial"]
    assert e["reachable"] == pytest.approx(0.5)
    assert set(asked) <= set(range(n)) and min(asked) == 0 and max(asked) >= 20


def test_a_moving_command_is_lagged_not_chased(world, stuck):
    q_a, T = stuck
    switch = BranchSwitch(JointPlanner(world, seed=0), seed=0)
    for k in range(60):  # the command moves 5 mm per tick (0.5 m/s) for 0.6 s
        T_k = T.copy()
        T_k[:3, 3] += [0.005 * k, 0.0, 0.0]
        assert switch.update(k * DT_S, q_a, T_k) is None
    assert switch.records == []
