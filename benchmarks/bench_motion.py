"""The robot's own motions: the collision world's queries and the joint planner.

Side by side: the whole world's collision check and nearest-distance query (Pinocchio + coal,
broad phase in C++) against pybullet's closest-points query on the same robot description,
obstacles and configurations; the planner's straight line against RRT-Connect round an obstacle.
Run: ``python -m pytest benchmarks/bench_motion.py --benchmark-only``.
"""

import numpy as np
import pybullet as p
import pytest

from sharedgrasp.motion.planner import JointPlanner
from sharedgrasp.motion.world import CollisionWorld, Obstacle
from sharedgrasp.paths import ROBOT_URDF, asset_path

BOTTLES_XY = [(0.70, 0.07), (0.74, -0.07), (0.76, -0.23)]


def _scene_obstacles():
    obstacles = [Obstacle.box("table", (0.8, 1.2, 0.04), (0.8, 0.0, 0.48))]
    for i, (x, y) in enumerate(BOTTLES_XY):
        T = np.eye(4)
        T[:3, 3] = [x, y, 0.5]
        obstacles.append(Obstacle.cylinder(f"object_{i + 1}", 0.033, 0.22, T))
    walls = [((0.28, 0.28, 0.008), (0.55, -0.45, 0.504)), ((0.008, 0.28, 0.12), (0.686, -0.45, 0.56)),
             ((0.008, 0.28, 0.12), (0.414, -0.45, 0.56)), ((0.28, 0.008, 0.12), (0.55, -0.314, 0.56)),
             ((0.28, 0.008, 0.12), (0.55, -0.586, 0.56))]  # fmt: skip
    obstacles += [Obstacle.box(f"box_{i}", s, c) for i, (s, c) in enumerate(walls)]
    return obstacles


@pytest.fixture(scope="module")
def configs(arm):
    return arm.random_q(np.random.default_rng(0), 200, margin=0.05)


@pytest.fixture(scope="module")
def world(arm):
    return CollisionWorld(arm, _scene_obstacles())


def test_world_collision_check(benchmark, world, configs):
    it = iter(np.tile(configs, (1000, 1)))
    benchmark(lambda: world.in_collision(next(it)))


def test_broad_phase_managers(benchmark, world, configs):
    """The world's broad phase (coal's naive manager) against the dynamic AABB tree on the same
    pairs, margins and configurations: same answers; per-query times side by side."""
    import time

    import pinocchio as pin

    data = world.pair_data(margin_m=world.clearance_m)
    kin = world.model.createData()
    managers = {
        name: getattr(pin, f"BroadPhaseManager_{name}CollisionManager")(world.model, world.geom_model, data)
        for name in ("Naive", "DynamicAABBTree")
    }
    answers, per_query_us = {}, {}
    for name, manager in managers.items():
        t0 = time.perf_counter()
        answers[name] = [pin.computeCollisions(world.model, kin, manager, q, True) for q in configs]
        per_query_us[name] = 1e6 * (time.perf_counter() - t0) / len(configs)
    print(f"\nper query [us]: {per_query_us}; in collision: {sum(answers['Naive'])} of {len(configs)}")
    assert answers["Naive"] == answers["DynamicAABBTree"]
    it = iter(np.tile(configs, (1000, 1)))
    benchmark(lambda: pin.computeCollisions(world.model, kin, managers["Naive"], next(it), True))


def test_world_nearest_distance(benchmark, world, configs):
    it = iter(np.tile(configs, (1000, 1)))
    benchmark(lambda: world.proximity(next(it)))


def test_pybullet_closest_points_same_world(benchmark, arm, configs):
    """pybullet: reset the arm, then closest points of every moving link against every obstacle
    body within 5 cm (its own broad phase), the same primitives as the world above."""
    client = p.connect(p.DIRECT)
    try:
        robot = p.loadURDF(str(asset_path(*ROBOT_URDF)), useFixedBase=True, physicsClientId=client)
        joints = {
            p.getJointInfo(robot, j, physicsClientId=client)[1].decode(): j
            for j in range(p.getNumJoints(robot, physicsClientId=client))
        }
        arm_joints = [joints[f"arm_{k}_joint"] for k in range(1, 8)]
        bodies = []
        for o in _scene_obstacles():
            g = o.geometry
            if hasattr(g, "halfSide"):
                shape = p.createCollisionShape(
                    p.GEOM_BOX, halfExtents=list(g.halfSide), physicsClientId=client
                )
            else:
                shape = p.createCollisionShape(
                    p.GEOM_CYLINDER, radius=g.radius, height=2 * g.halfLength, physicsClientId=client
                )
            bodies.append(
                p.createMultiBody(
                    0, shape, basePosition=list(o.T_base_obstacle[:3, 3]), physicsClientId=client
                )
            )
        it = iter(np.tile(configs, (1000, 1)))

        def query():
            q = next(it)
            for j, v in zip(arm_joints, q, strict=True):
                p.resetJointState(robot, j, v, physicsClientId=client)
            return min(
                (c[8] for b in bodies for c in p.getClosestPoints(robot, b, 0.05, physicsClientId=client)),
                default=np.inf,
            )

        benchmark(query)
    finally:
        p.disconnect(client)


def test_planner_straight_line(benchmark, arm, world):
    q_a = arm.q_prefer.copy()
    q_b = q_a + np.array([0.3, 0.1, 0.0, -0.3, 0.2, 0.0, 0.3])
    planner = JointPlanner(world, seed=0)
    result = benchmark(lambda: planner.plan(q_a, q_b))
    assert result.ok and result.method == "straight"


def test_planner_rrt_connect_round_a_block(benchmark, arm):
    """A 4 cm block at the hand's position halfway along the straight joint line (19 cm from the
    goal's hand position: the goal itself keeps the clearance)."""
    q_a = arm.q_prefer.copy()
    q_b = q_a + np.array([0.8, 0, 0, -0.4, 0, 0, 0])
    block = Obstacle.box("block", (0.04, 0.04, 0.04), arm.fk((q_a + q_b) / 2)[:3, 3])
    world = CollisionWorld(arm, [Obstacle.box("table", (0.8, 1.2, 0.04), (0.8, 0.0, 0.18)), block])
    planner = JointPlanner(world, seed=0)
    result = benchmark.pedantic(lambda: planner.plan(q_a, q_b), rounds=10, iterations=1)
    assert result.ok and result.method == "rrt_connect"


def _blocked_pairs(arm, world, n, seed=1):
    """``n`` seeded pairs of clear configurations whose straight joint line is blocked."""
    rng = np.random.default_rng(seed)
    pairs = []
    while len(pairs) < n:
        q_a, q_b = arm.random_q(rng, 2, margin=0.05)
        if world.in_collision(q_a) or world.in_collision(q_b) or world.segment_free(q_a, q_b):
            continue
        pairs.append((q_a, q_b))
    return pairs


def test_rrt_connect_path_simplifiers(benchmark, arm, world):
    """RRT-Connect's path simplified by shortcut rounds (the default) against OMPL's default
    simplification (with B-spline smoothing) on the same queries and seeds: state checks and
    the timed motions' total duration, then the default's planning time."""
    import dataclasses

    from sharedgrasp.motion.planner import PlannerOptions

    pairs = _blocked_pairs(arm, world, 8)
    outcome = {}
    for simplifier in ("ompl", "shortcut"):
        options = dataclasses.replace(PlannerOptions(), simplifier=simplifier, time_limit_s=2.0)
        planner = JointPlanner(world, options, seed=0)
        checks = [0]
        validity = planner._validity

        def counted(*args, _validity=validity, _checks=checks):
            valid = _validity(*args)

            def count(q):
                _checks[0] += 1
                return valid(q)

            return count

        planner._validity = counted
        motions = [planner.plan(q_a, q_b) for q_a, q_b in pairs]
        assert all(m.ok and m.method == "rrt_connect" for m in motions)
        outcome[simplifier] = (checks[0], sum(m.trajectory.duration_s for m in motions))
    print(f"\nstate checks, timed motion total [s]: {outcome}")
    assert outcome["shortcut"][0] < outcome["ompl"][0]
    assert outcome["shortcut"][1] <= outcome["ompl"][1]
    planner = JointPlanner(world, seed=0)
    benchmark.pedantic(lambda: [planner.plan(q_a, q_b) for q_a, q_b in pairs], rounds=3, iterations=1)
