"""The robot's own motion: the collision world against analytic distances and pybullet, the joint
planner (straight line, RRT-Connect round an obstacle, bad input), and ruckig's timing."""

import itertools

import numpy as np
import pybullet as p
import pytest

from sharedgrasp.errors import ConfigError, InputError, PerceptionError
from sharedgrasp.kinematics.ik import NullSpaceIK
from sharedgrasp.motion.planner import JointPlanner, PlannerOptions
from sharedgrasp.motion.trajectory import TimingLimits, time_path
from sharedgrasp.motion.world import ROBOT_FIXED_LINKS, CollisionWorld, Obstacle, cylinder_from_points
from sharedgrasp.paths import ROBOT_URDF, asset_path


def _table(top_z=0.5):
    return Obstacle.box("table", (0.8, 1.2, 0.04), (0.8, 0.0, top_z - 0.02))


def test_collision_agrees_with_pybullet_closest_points(arm):
    """The world's verdict (clearance 0) against pybullet's closest-points query of the same robot
    description and a table box, at random configurations: they agree wherever pybullet's
    distance is clear of its contact margin."""
    client = p.connect(p.DIRECT)
    try:
        robot = p.loadURDF(str(asset_path(*ROBOT_URDF)), useFixedBase=True, physicsClientId=client)
        names = {
            p.getJointInfo(robot, j, physicsClientId=client)[1].decode(): j
            for j in range(p.getNumJoints(robot, physicsClientId=client))
        }
        box = p.createCollisionShape(p.GEOM_BOX, halfExtents=[0.4, 0.6, 0.02], physicsClientId=client)
        table = p.createMultiBody(0, box, basePosition=[0.8, 0.0, 0.48], physicsClientId=client)
        for finger in ("gripper_left_finger_joint", "gripper_right_finger_joint"):
            p.resetJointState(robot, names[finger], 0.045, physicsClientId=client)
        world = CollisionWorld(arm, [_table()], clearance_m=0.0)
        world_links = {"arm_3_link", "arm_4_link", "arm_5_link", "arm_6_link", "arm_7_link", "gripper_link",
                       "gripper_left_finger_link", "gripper_right_finger_link"}  # fmt: skip
        link_index = {
            p.getJointInfo(robot, j, physicsClientId=client)[12].decode(): j for j in names.values()
        }
        rng = np.random.default_rng(7)
        agree = n = 0
        for q in arm.random_q(rng, 150, margin=0.05):
            for i, joint in enumerate(f"arm_{k}_joint" for k in range(1, 8)):
                p.resetJointState(robot, names[joint], q[i], physicsClientId=client)
            d = min(
                (c[8] for link in world_links for c in p.getClosestPoints(robot, table, 0.05, link_index[link], -1, physicsClientId=client)),
                default=np.inf,
            )  # fmt: skip
            ours = CollisionWorld.proximity(world, q)
            if ours.obstacle != "table" and d > 0.05:
                continue
            if abs(d) < 0.002:
                continue  # pybullet's contact margin
            n += 1
            agree += int((d < 0) == world.in_collision(q))
            if ours.obstacle == "table" and np.isfinite(d):
                assert ours.distance_m == pytest.approx(d, abs=2e-3)
        assert n > 30 and agree == n
    finally:
        p.disconnect(client)


def test_clearance_is_a_margin_and_pairs_can_be_switched_off(arm):
    """Raising a wide table under the hand by h shortens the nearest distance by exactly h; at 5 mm
    from it the arm is clear without a margin, in collision with a 1 cm clearance."""
    q = arm.q_prefer
    probe = CollisionWorld(arm, [_table(top_z=0.5)], clearance_m=0.0)
    probe.disable(*ROBOT_FIXED_LINKS)  # the table alone
    d0 = probe.proximity(q)
    assert d0.obstacle == "table" and d0.distance_m > 0.02
    top = 0.5 + d0.distance_m - 0.005
    world = CollisionWorld(arm, [_table(top_z=top)], clearance_m=0.0)
    world.disable(*ROBOT_FIXED_LINKS)
    assert world.proximity(q).distance_m == pytest.approx(0.005, abs=1e-6)
    world.enable_all()
    assert not world.in_collision(q)
    near = CollisionWorld(arm, [_table(top_z=top)], clearance_m=0.01)
    assert near.in_collision(q) and not near.in_collision(q, with_clearance=False)
    near.disable("table")
    assert not near.in_collision(q)
    near.enable_all()
    assert near.in_collision(q)
    assert near.contact_check()(q) is False
    touching = CollisionWorld(arm, [_table(top_z=top + 0.01)], clearance_m=0.01)
    assert touching.contact_check()(q) and not touching.contact_check(ignore=("table",))(q)


def test_every_yes_no_query_agrees_with_the_nearest_distance(arm):
    """The broad phase prunes, never decides: on configurations along joint lines through a
    scene with bottles, each check says "collides" exactly when some pair it checks is nearer
    than its margin (every pair's distance computed without a broad phase), with and without
    the validation of q."""
    import pinocchio as pin

    bottles = []
    for i in range(3):
        T = np.eye(4)
        T[:3, 3] = [0.6 + 0.08 * i, -0.1 * i, 0.5]
        bottles.append(Obstacle.cylinder(f"bottle_{i}", 0.033, 0.22, T))
    world = CollisionWorld(arm, [_table(top_z=0.5), *bottles], clearance_m=0.01)
    checks = [  # (fast check, validating check, ignore, touch_only, margin)
        (world.checker(validate=False), world.checker(), (), (), 0.01),
        (world.contact_check(validate=False), world.contact_check(), (), (), 0.0),
        (world.checker(touch_only=("bottle_0",), validate=False), None, (), ("bottle_0",), 0.01),
        (world.contact_check(ignore=("table",), validate=False), None, ("table",), (), 0.0),
    ]
    every_pair = world.pair_data()
    for k in range(len(every_pair.activeCollisionPairs)):
        every_pair.activateCollisionPair(k)
    kin = world.model.createData()
    rng = np.random.default_rng(3)
    ends = arm.random_q(rng, 40, margin=0.05).reshape(20, 2, 7)
    near_margin = 0
    for q_a, q_b in ends:
        for s in np.linspace(0.0, 1.0, 25):
            q = q_a + s * (q_b - q_a)
            pin.computeDistances(world.model, kin, world.geom_model, every_pair, q)
            d = np.array([r.min_distance for r in every_pair.distanceResults])
            for fast, checked, ignore, touch, margin in checks:
                data = world.pair_data(ignore=ignore, touch_only=touch, margin_m=margin)
                active = np.array(data.activeCollisionPairs, dtype=bool)
                margins = np.array([req.security_margin for req in data.collisionRequests])
                slack = (d - margins)[active]
                if np.min(np.abs(slack)) < 1e-6:
                    continue  # on a boundary itself
                assert fast(q) == bool(np.min(slack) < 0.0)
                if checked is not None:
                    assert checked(q) == fast(q)
            near_margin += bool(np.any((d > 0.0) & (d < 0.01)))
    assert near_margin > 10  # the margin itself was exercised


def test_cylinder_from_points_bounds_every_point():
    rng = np.random.default_rng(0)
    theta = rng.uniform(0, 2 * np.pi, 500)
    z = rng.uniform(0.0, 0.2, 500)
    pts = np.column_stack([0.7 + 0.03 * np.cos(theta), -0.1 + 0.03 * np.sin(theta), 0.5 + z])
    T = np.eye(4)
    T[:3, 3] = [0.7, -0.1, 0.5]
    obs = cylinder_from_points("bottle", pts, T)
    assert obs.geometry.radius == pytest.approx(0.03, abs=1e-3)
    assert obs.geometry.halfLength * 2 == pytest.approx(0.2, abs=2e-3)
    assert obs.T_base_obstacle[2, 3] == pytest.approx(0.6, abs=1e-3)  # centred on its axis
    with pytest.raises(PerceptionError, match="at least 3 finite points"):
        cylinder_from_points("empty", np.empty((0, 3)))
    with pytest.raises(PerceptionError):
        cylinder_from_points("nan", np.full((5, 3), np.nan))


def test_attached_object_moves_with_the_hand(arm):
    T = np.eye(4)
    q = arm.q_prefer.copy()
    T_ee = arm.fk(q)
    T[:3, 3] = T_ee[:3, 3] - [0, 0, 0.1]  # a bottle held under the grasp frame
    bottle = Obstacle.cylinder("held", 0.03, 0.2, T)
    world = CollisionWorld(arm, [bottle, _table(top_z=float(T_ee[2, 3]) - 0.13)], clearance_m=0.0)
    world.disable("held")
    world.enable_all()
    world.attach("held", q)
    # Lowering the hand drives the held bottle into the table; the arm alone stays clear of it.
    T_low = T_ee.copy()
    T_low[2, 3] -= 0.06
    solution = NullSpaceIK(arm).solve(T_low, q)
    assert solution.converged
    lowered = solution.q
    assert world.in_collision(lowered, with_clearance=False)
    assert world.proximity(lowered).link == "held"
    world.detach_all()
    assert world.proximity(lowered).link != "held"
    with pytest.raises(InputError, match="no obstacle"):
        world.attach("nothing", q)


def _blocked_motion(arm, table):
    """A joint motion from q_prefer whose straight line passes through a small box at the hand's
    mid-way position while both ends stay clear of it (the first such motion of a fixed list)."""
    q_a = arm.q_prefer.copy()
    for delta in (
        [0.6, 0, 0, -0.3, 0, 0, 0],
        [0, 0, 0, -0.6, 0, 0, 0],
        [0.5, 0.3, 0, -0.4, 0, 0, 0],
        [-0.2, 0.4, 0, -0.6, 0, 0.3, 0],
    ):
        q_b = q_a + np.asarray(delta, dtype=float)
        box = Obstacle.box("block", (0.04, 0.04, 0.04), arm.fk((q_a + q_b) / 2)[:3, 3])
        world = CollisionWorld(arm, [table, box])
        if not world.in_collision(q_a) and not world.in_collision(q_b) and not world.segment_free(q_a, q_b):
            return q_a, q_b, world
    raise AssertionError("no blocked motion in the list")


def test_planner_goes_straight_when_clear_and_round_an_obstacle_otherwise(arm):
    q_a = arm.q_prefer.copy()
    q_b = q_a + np.array([0.6, 0.0, 0.0, -0.3, 0.0, 0.0, 0.0])
    planner = JointPlanner(CollisionWorld(arm, [_table(top_z=0.2)]), seed=1)
    straight = planner.plan(q_a, q_b)
    assert straight.ok and straight.method == "straight"
    np.testing.assert_allclose(straight.trajectory.at(0.0), q_a)
    np.testing.assert_allclose(straight.trajectory.at(straight.trajectory.duration_s), q_b, atol=1e-9)

    q_a, q_b, world = _blocked_motion(arm, _table(top_z=0.2))
    planned = JointPlanner(world, seed=1).plan(q_a, q_b)
    assert planned.ok and planned.method == "rrt_connect", planned.reason
    samples = planned.trajectory.sample(0.01)
    assert not any(world.in_collision(q) for q in samples)
    assert planned.min_clearance_m >= world.clearance_m - 1e-9
    assert planned.start_clearance_m == pytest.approx(world.proximity(q_a).distance_m)
    assert planned.min_clearance_m <= planned.start_clearance_m
    assert np.all(np.abs(np.diff(samples, axis=0)) <= planner.velocity_limit * 0.01 + 1e-9)
    again = JointPlanner(world, seed=1).plan(q_a, q_b)
    np.testing.assert_array_equal(again.trajectory.waypoints, planned.trajectory.waypoints)


def test_both_path_simplifiers_keep_the_clearance_and_the_shortcut_one_stops_less(arm):
    q_a, q_b, world = _blocked_motion(arm, _table(top_z=0.2))
    motions = {
        name: JointPlanner(world, PlannerOptions(simplifier=name), seed=1).plan(q_a, q_b)
        for name in ("shortcut", "ompl")
    }
    for m in motions.values():
        assert m.ok and m.method == "rrt_connect"
        assert not any(world.in_collision(q) for q in m.trajectory.sample(0.01))
        np.testing.assert_allclose(m.trajectory.waypoints[[0, -1]], [q_a, q_b], atol=1e-9)
    # Every waypoint is a stop of the timed motion: B-spline smoothing adds them.
    assert len(motions["shortcut"].trajectory.waypoints) <= len(motions["ompl"].trajectory.waypoints)
    with pytest.raises(ConfigError, match="simplifier"):
        PlannerOptions(simplifier="bspline").validate()


def test_planner_reports_unreachable_goals_and_bad_input(arm):
    world = CollisionWorld(arm, [_table(top_z=0.2)])
    planner = JointPlanner(world, PlannerOptions(time_limit_s=0.05), seed=0)
    rng = np.random.default_rng(2)
    bad_goal = next(q for q in arm.random_q(rng, 400) if world.in_collision(q, with_clearance=False))
    result = planner.plan(arm.q_prefer, bad_goal)
    assert not result.ok and "goal within" in result.reason and result.trajectory is None
    with pytest.raises(InputError, match="7 finite joint angles"):
        planner.plan(np.zeros(6), arm.q_prefer)
    with pytest.raises(InputError):
        planner.plan(np.full(7, np.nan), arm.q_prefer)


def test_timing_respects_the_limits_and_stays_on_each_segment(arm):
    W = np.array([arm.q_prefer, arm.q_prefer + 0.4, arm.q_prefer + [0.4, -0.2, 0.4, 0.4, 0.4, 0.4, 0.9]])
    v = np.asarray(arm.model.velocityLimit)
    limits = TimingLimits()
    traj = time_path(W, v, limits)
    dt = 0.002
    Q = traj.sample(dt)
    V = np.diff(Q, axis=0) / dt
    A = np.diff(V, axis=0) / dt
    assert np.all(np.abs(V) <= v * limits.velocity_fraction * (1 + 1e-3) + 1e-6)
    assert np.all(np.abs(A) <= limits.max_acceleration_rad_s2 * 1.02 + 1e-3)
    np.testing.assert_allclose(Q[0], W[0])
    np.testing.assert_allclose(Q[-1], W[-1], atol=1e-9)
    # Phase synchronisation: every sample lies on one of the straight segments.
    for q in Q[:: len(Q) // 40]:
        off = []
        for a, b in itertools.pairwise(W):
            s = np.clip((q - a) @ (b - a) / ((b - a) @ (b - a)), 0, 1)
            off.append(np.linalg.norm(q - (a + s * (b - a))))
        assert min(off) < 1e-6
    with pytest.raises(InputError):
        time_path(np.zeros((2, 7)), -v, limits)


def test_guard_leaves_free_steps_alone_and_stops_short_of_a_table(arm):
    """Drive the hand straight down into a table through the per-tick IK: with the guard the
    nearest distance never drops below the security distance, the sideways part of the command
    is still followed, and far from the table the step is the IK's to the bit."""
    from sharedgrasp.motion.guard import CollisionGuard, GuardOptions

    q = arm.q_prefer.copy()
    T = arm.fk(q)
    probe = CollisionWorld(arm, [_table(top_z=0.0)], clearance_m=0.0)
    probe.disable(*ROBOT_FIXED_LINKS)
    top = float(T[2, 3]) - 0.12
    world = CollisionWorld(arm, [_table(top_z=top)], clearance_m=0.0)
    world.disable(*ROBOT_FIXED_LINKS)
    guard = CollisionGuard(world, GuardOptions(influence_m=0.03, security_m=0.005))
    ik = NullSpaceIK(arm)
    bound = ik.step_bound(0.01)
    free = ik.step(q, T, 0.01) - q
    assert not guard.filter(q, free, 0.01, bound).changed
    np.testing.assert_array_equal(guard.filter(q, free, 0.01, bound).dq, free)
    distances, y0 = [], float(T[1, 3])
    changed = 0
    for k in range(400):
        target = T.copy()
        target[2, 3] -= 0.0015 * k  # 0.15 m/s down, 15 cm below the start: through the table
        target[1, 3] = y0 + 0.0005 * k  # and sideways along it
        dq = ik.step(q, target, 0.01) - q
        result = guard.filter(q, dq, 0.01, bound)
        changed += result.changed
        assert not result.failed
        q = q + result.dq
        distances.append(world.proximity(q).distance_m)
    assert changed > 10
    assert min(distances) >= 0.005 - 1e-3
    # It did not halt: the hand slid sideways along the table while the command pressed it down.
    assert arm.fk(q)[1, 3] - y0 > 0.05


def test_a_hand_that_starts_touching_the_target_never_goes_deeper_into_it(arm):
    q_start = arm.q_prefer.copy()
    T_ee = arm.fk(q_start)
    # An upright bottle-sized cylinder beside the hand, moved until the hand overlaps it by ~1 mm.
    side = T_ee[:3, 1]
    side[2] = 0.0
    side /= np.linalg.norm(side)

    def world_at(offset_m):
        T = np.eye(4)
        T[:3, 3] = T_ee[:3, 3] + offset_m * side - [0.0, 0.0, 0.1]
        return CollisionWorld(arm, [Obstacle.cylinder("target", 0.03, 0.2, T)])

    lo, hi = 0.0, 0.3
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        d = world_at(mid).distance_to("target")(q_start)
        lo, hi = (mid, hi) if d < -0.001 else (lo, mid)
    world = world_at(hi)
    depth = world.distance_to("target")
    d_start = depth(q_start)
    assert -0.002 < d_start < 0.0
    planner = JointPlanner(world, seed=0)
    escape = planner.options.escape_rad

    def into_then_out(g):
        """The straight joint line to ``g`` goes deeper into the target near the start, and
        leaves it before the end of the escape region."""
        line = [q_start + (g - q_start) * k / 40 for k in range(41)]
        near = [q for q in line if np.max(np.abs(q - q_start)) < escape]
        beyond = [q for q in line if np.max(np.abs(q - q_start)) >= escape]
        return min(map(depth, near)) < d_start - 0.003 and min(map(depth, beyond)) > 0.0

    deltas = np.random.default_rng(0).normal(0.0, 0.5, (400, 7))
    goals = np.clip(q_start + deltas, arm.limits.lower, arm.limits.upper)
    q_goal = next(g for g in goals if not world.in_collision(g) and into_then_out(g))
    planned = planner.plan(q_start, q_goal, target="target")
    assert planned.ok, planned.reason
    samples = planned.trajectory.sample(0.01)
    near = [q for q in samples if np.max(np.abs(q - q_start)) < planner.options.escape_rad]
    assert planned.method == "rrt_connect"  # the straight line would push into the target
    assert near and min(depth(q) for q in near) >= d_start - 0.001 - 1e-9
    far = [q for q in samples if np.max(np.abs(q - q_start)) >= planner.options.escape_rad]
    assert all(depth(q) >= 0.0 for q in far)
    with pytest.raises(InputError, match="no obstacle"):
        world.distance_to("nothing")


def test_a_carried_object_stays_in_the_hand_through_detach_all_until_it_is_put_down(arm):
    q = arm.q_prefer.copy()
    T_ee = arm.fk(q)
    T = np.eye(4)
    T[:3, 3] = T_ee[:3, 3] - [0, 0, 0.1]
    bottle = Obstacle.cylinder("held", 0.03, 0.2, T)
    other = Obstacle.cylinder("other", 0.03, 0.2, pose_at([1.5, 0.0, 0.0]))
    world = CollisionWorld(arm, [other, _table(top_z=float(T_ee[2, 3]) - 0.13)], clearance_m=0.0)
    world.carry(bottle, q)
    assert world.carried == "held"
    # It moves with the last arm joint: its pose is the hand's motion applied to where it was.
    q2 = q + np.array([0.2, -0.1, 0.1, 0.2, -0.1, 0.1, 0.2])
    expected = arm.fk(q2) @ np.linalg.inv(T_ee) @ bottle.T_base_obstacle
    np.testing.assert_allclose(world.carried_pose(q2), expected, atol=1e-9)
    world.detach_all()  # a planner's temporary attachments go; the carried object stays
    assert world.carried == "held"
    T_low = T_ee.copy()
    T_low[2, 3] -= 0.06
    lowered = NullSpaceIK(arm).solve(T_low, q).q
    assert world.in_collision(lowered, with_clearance=False) and world.proximity(lowered).link == "held"
    with pytest.raises(InputError, match="already carries 'held'"):
        world.carry(other, q)
    # Put down: out of the world, and nothing is carried any more.
    world.put_down()
    assert world.carried is None and "held" not in world.obstacles
    assert not world.in_collision(lowered, with_clearance=False)
    with pytest.raises(InputError, match="carries nothing"):
        world.put_down()
    with pytest.raises(InputError, match="carries nothing"):
        world.carried_pose(q)


def pose_at(p):
    T = np.eye(4)
    T[:3, 3] = p
    return T
