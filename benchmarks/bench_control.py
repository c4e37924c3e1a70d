"""One control tick (filter + mapping + authority/blend + IK) and a whole headless run.

Side by side: the tick with the paper's sigmoid policy against direct control (the cost of the
assistance itself), and the IK step alone. Run:
``python -m pytest benchmarks/bench_control.py --benchmark-only``.
"""

import numpy as np
import pytest

from sharedgrasp.config import from_dict
from sharedgrasp.control.policies import DirectPolicy, SigmoidSlerpPolicy
from sharedgrasp.control.shared_control import SharedController
from sharedgrasp.geometry import make_pose, translate_along_approach
from sharedgrasp.kinematics.ik import NullSpaceIK
from sharedgrasp.kinematics.model import ArmModel
from sharedgrasp.messages import ControlInput, DeviceSample, GraspTarget
from sharedgrasp.pipeline import RunConfig, Session
from sharedgrasp.teleop.filter import KalmanPoseFilter
from sharedgrasp.teleop.mapping import MappingConfig, MotionMapper


class Tick:
    """The per-tick chain without the simulator, on a hand approaching a grasp."""

    def __init__(self, policy):
        self.arm = ArmModel()
        self.ik = NullSpaceIK(self.arm)
        self.filter = KalmanPoseFilter()
        self.mapper = MotionMapper.from_config(MappingConfig())
        self.q = self.arm.q_prefer.copy()
        T_home = self.arm.fk(self.q)
        self.p0 = np.array([0.0, 1.1, -0.35])
        self.q0 = np.array([0.0, 0.0, 0.0, 1.0])
        self.mapper.anchor(T_home, self.p0, self.q0)
        T_grasp = make_pose(T_home[:3, :3], T_home[:3, 3] + [0.25, 0.05, -0.05])
        self.controller = SharedController(policy, [GraspTarget(1, "bottle", T_grasp)])
        self.controller.update(ControlInput(0.0, T_home, select=1))
        self.pre = translate_along_approach(T_grasp, -0.12)
        self.k = 0
        self.rng = np.random.default_rng(0)

    def __call__(self):
        self.k += 1
        t = self.k * 0.01
        s = 0.5 + 0.5 * np.sin(0.5 * t)  # hand oscillating between home and 0.17 m from p_g
        p = self.p0 + s * np.array([-0.05, 0.0, -0.25]) + self.rng.normal(scale=5e-4, size=3)
        est = self.filter.update(DeviceSample(t, p, self.q0))
        T_hand = self.mapper.map(est.p_tracker_controller, est.q_tracker_controller)
        out = self.controller.update(ControlInput(t, T_hand))
        self.q = self.ik.step(self.q, out.T_base_ee_cmd, 0.01)
        return out


@pytest.mark.parametrize("policy", [SigmoidSlerpPolicy(), DirectPolicy()], ids=["sigmoid", "direct"])
def test_control_tick(benchmark, policy):
    tick = Tick(policy)
    for _ in range(50):
        tick()
    benchmark.pedantic(tick, rounds=2000, iterations=1, warmup_rounds=10)


class GuardedTick(Tick):
    """The same tick with the collision guard on every IK step, a table 2 cm under the hand's lowest
    point so that the guard's QP is active on the lower half of the oscillation."""

    def __init__(self, policy):
        super().__init__(policy)
        from sharedgrasp.motion.guard import CollisionGuard
        from sharedgrasp.motion.world import ROBOT_FIXED_LINKS, CollisionWorld, Obstacle

        probe = Tick(policy)  # one period of the unguarded oscillation: how low the hand goes
        world = CollisionWorld(
            self.arm, [Obstacle.box("table", (0.8, 1.2, 0.04), (0.8, 0.0, -1.0))], clearance_m=0.0
        )
        world.disable(*ROBOT_FIXED_LINKS)
        lowest = min(world.proximity(probe.q).distance_m for _ in range(1300) if probe() is not None)
        top = -0.98 + lowest + 0.02  # the table top 2 cm above the lowest point the hand reached
        world = CollisionWorld(self.arm, [Obstacle.box("table", (0.8, 1.2, 0.04), (0.8, 0.0, top - 0.02))])
        world.disable(*ROBOT_FIXED_LINKS)
        self.guard = CollisionGuard(world)
        self.changed = 0

    def __call__(self):
        q = self.q
        out = super().__call__()
        result = self.guard.filter(q, self.q - q, 0.01, self.ik.step_bound(0.01))
        self.changed += result.changed
        self.q = q + result.dq
        return out


def test_control_tick_with_collision_guard(benchmark):
    tick = GuardedTick(SigmoidSlerpPolicy())
    for _ in range(50):
        tick()
    benchmark.pedantic(tick, rounds=2000, iterations=1, warmup_rounds=10)
    benchmark.extra_info["ticks_changed_by_the_guard"] = tick.changed


def test_ik_step_alone(benchmark):
    tick = Tick(DirectPolicy())
    T = tick.arm.fk(tick.q)
    T[:3, 3] += [0.01, 0.0, 0.0]
    benchmark.pedantic(lambda: tick.ik.step(tick.q, T, 0.01), rounds=2000, iterations=1)


@pytest.mark.parametrize(
    ("scenario", "condition", "repetitions"), [("single", "hmd", 1), ("multi", "hmd", 0), ("multi", "sc", 0)]
)
def test_headless_run(benchmark, scenario, condition, repetitions):
    """A whole headless run; ``extra_info`` has the simulated time and the real-time factor."""
    config = from_dict(
        RunConfig,
        {"scenario": scenario, "condition": condition, "repetitions": repetitions, "max_duration_s": 240.0},
    )

    def run():
        session = Session(config, seed=0)
        try:
            return session.run().summary
        finally:
            session.close()

    summary = benchmark.pedantic(run, rounds=1, iterations=1)
    benchmark.extra_info.update(
        success=summary["success"],
        simulated_s=summary["simulated_s"],
        wall_s=summary["wall_s"],
        real_time_factor=summary["real_time_factor"],
    )
