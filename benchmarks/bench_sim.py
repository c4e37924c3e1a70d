"""Simulation cost: a physics step, one 100 Hz control tick, and building a scene.

Run: ``python -m pytest benchmarks/bench_sim.py --benchmark-only``

Side by side: our step (1/200 s, 100 solver iterations) against pybullet's default settings
(1/240 s, 50 iterations) per simulated second; ``Robot.command_arm`` (one motor call per joint, so
each joint gets its URDF velocity limit) against a single ``setJointMotorControlArray`` call; a
scene build against loading the robot alone.
"""

from __future__ import annotations

import numpy as np
import pybullet as p
import pytest

from sharedgrasp.kinematics.model import ArmModel
from sharedgrasp.sim import Robot, Scene, World, WorldConfig

TICK_S = 0.01


def _scene(config: WorldConfig | None, name: str) -> Scene:
    scene = Scene.build(World(config), name)
    scene.settle(0.2)
    return scene


@pytest.mark.parametrize("name", ["single", "multi"])
@pytest.mark.parametrize("settings", ["ours_200Hz_100it", "pybullet_default_240Hz_50it"])
def test_one_simulated_second(benchmark, name, settings):
    """Wall time per simulated second at rest (scene settled, arm holding)."""
    config = (
        WorldConfig()
        if settings.startswith("ours")
        else WorldConfig(time_step_s=1 / 240, solver_iterations=50)
    )
    scene = _scene(config, name)
    benchmark.extra_info["steps_per_second"] = round(1.0 / config.time_step_s)
    benchmark.pedantic(scene.world.step_for, args=(1.0,), rounds=5, iterations=1)
    scene.world.close()


@pytest.mark.parametrize("name", ["single", "multi"])
def test_physics_step(benchmark, name):
    scene = _scene(None, name)
    benchmark(scene.world.step)
    scene.world.close()


def _ramp(arm: ArmModel, n: int) -> np.ndarray:
    """A smooth 4 s sway of every joint by up to 0.2 rad about the home posture (above the table)."""
    phase = np.linspace(0.0, 2.0 * np.pi, n)[:, None]
    return arm.q_prefer + 0.2 * np.sin(phase + np.arange(7)[None, :])


def test_control_tick_command_arm(benchmark, arm):
    """``command_arm`` + ``step_for(0.01)``: one 100 Hz tick (4 physics steps) in the multi scene."""
    scene = _scene(None, "multi")
    targets = _ramp(arm, 400)
    state = {"i": 0}

    def tick():
        scene.robot.command_arm(targets[state["i"] % len(targets)])
        scene.world.step_for(TICK_S)
        state["i"] += 1

    benchmark(tick)
    benchmark.extra_info["real_time_factor"] = TICK_S / benchmark.stats.stats.median
    scene.world.close()


def test_control_tick_motor_array_call(benchmark, arm):
    """The alternative: one ``setJointMotorControlArray`` (no per-joint velocity limit) + the same steps."""
    scene = _scene(None, "multi")
    robot, client = scene.robot, scene.client
    indices = [j.index for j in robot.arm_joints]
    forces = [j.effort for j in robot.arm_joints]
    targets = _ramp(arm, 400)
    state = {"i": 0}

    def tick():
        p.setJointMotorControlArray(
            robot.body_id,
            indices,
            p.POSITION_CONTROL,
            targetPositions=targets[state["i"] % len(targets)].tolist(),
            forces=forces,
            positionGains=[0.5] * 7,
            physicsClientId=client,
        )
        scene.world.step_for(TICK_S)
        state["i"] += 1

    benchmark(tick)
    scene.world.close()


def test_command_arm_call_only(benchmark, arm):
    with World() as world:
        robot = Robot(world)
        benchmark(robot.command_arm, arm.q_prefer)


@pytest.mark.parametrize("name", ["single", "multi"])
def test_scene_build(benchmark, name):
    """World + robot + table + box + bottles (meshes cached after the first build)."""

    def build():
        world = World()
        Scene.build(world, name)
        world.close()

    benchmark.pedantic(build, rounds=10, iterations=1, warmup_rounds=1)


def test_robot_load_only(benchmark):
    def load():
        world = World()
        Robot(world)
        world.close()

    benchmark.pedantic(load, rounds=10, iterations=1, warmup_rounds=1)
