"""The simulation layer: world time, arm and head control, the force-limited gripper, physical
grasps (held by friction only), scenes and their validation."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import pinocchio as pin
import pybullet as p
import pytest

from sharedgrasp.errors import AssetError, ConfigError, InputError, KinematicsError, SimulationError
from sharedgrasp.kinematics.model import ArmModel
from sharedgrasp.paths import ROBOT_URDF, asset_path
from sharedgrasp.sim import Robot, Scene, World, WorldConfig, load_scene_spec
from sharedgrasp.sim.objects import load_object_spec

TICK_S = 0.01  # the 100 Hz control period


# -- helpers ------------------------------------------------------------------------------------
def dls_ik(arm: ArmModel, T_goal: np.ndarray, q0: np.ndarray, iters: int = 2000) -> np.ndarray:
    """Damped least squares on the pose error (position; rotation log map), inside the limits."""
    q = q0.copy()
    for _ in range(iters):
        T = arm.fk(q)
        err = np.concatenate([T_goal[:3, 3] - T[:3, 3], pin.log3(T_goal[:3, :3] @ T[:3, :3].T)])
        if np.linalg.norm(err) < 1e-7:
            break
        err = err * min(1.0, 0.05 / max(np.linalg.norm(err), 1e-12))  # at most 5 cm/rad per step
        J = arm.jacobian(q)
        q = arm.limits.clip(q + J.T @ np.linalg.solve(J @ J.T + 1e-4 * np.eye(6), err))
    final = arm.fk(q)
    assert np.linalg.norm(final[:3, 3] - T_goal[:3, 3]) < 1e-4, "test IK did not converge"
    return q


def move_arm(scene: Scene, q_goal: np.ndarray, duration_s: float) -> None:
    """Linear joint-space ramp at the control rate, then hold."""
    q_start = scene.robot.arm_q()
    n = round(duration_s / TICK_S)
    for i in range(1, n + 1):
        scene.robot.command_arm(q_start + (q_goal - q_start) * i / n)
        scene.world.step_for(TICK_S)


def carry_and_drop(scene: Scene, arm: ArmModel, gripper, xy_m, carry_z_m: float, q_lift) -> None:
    """Up to ``carry_z_m`` over ``xy_m``, across to over the box's centre, open, let it settle."""
    q_high = dls_ik(arm, side_grasp(np.array([xy_m[0], xy_m[1], carry_z_m])), q_lift)
    q_box = dls_ik(arm, side_grasp(np.array([*scene.box.center_m[:2], carry_z_m])), q_high)
    move_arm(scene, q_high, 1.0)
    move_arm(scene, q_box, 2.0)
    scene.world.step_for(0.3)
    gripper.open()
    scene.world.step_for(2.0)


def side_grasp(position: np.ndarray) -> np.ndarray:
    """Grasp frame (GPD: x approach, y closing, z = x cross y) approaching along +x, level.

    The closing axis points along -y (z down): the same grasp as +y turned 180 degrees about the
    approach, and the one this arm reaches with its wrist away from the joint limits.
    """
    T = np.diag([1.0, -1.0, -1.0, 1.0])
    T[:3, 3] = position
    return T


def contacts_between(world: World, a: int, b: int) -> list:
    return list(p.getContactPoints(a, b, physicsClientId=world.client))


# -- world -------------------------------------------------------------------------------------
def test_step_for_keeps_exact_time_at_any_step():
    with World(WorldConfig(time_step_s=1.0 / 240.0)) as world:
        counts = [world.step_for(TICK_S) for _ in range(100)]
        assert set(counts) == {2, 3}  # 2.4 steps per tick, carried over
        assert world.time_s == pytest.approx(1.0, abs=1.0 / 240.0)
    with World() as world:  # the default step divides the 100 Hz tick: the same count every tick
        assert [world.step_for(TICK_S) for _ in range(10)] == [round(TICK_S / world.time_step_s)] * 10


def test_world_rejects_bad_use():
    world = World()
    with pytest.raises(SimulationError, match="duration"):
        world.step_for(float("nan"))
    with pytest.raises(SimulationError, match="duration"):
        world.step_for(-1.0)
    world.close()
    world.close()  # twice is fine
    with pytest.raises(SimulationError, match="closed"):
        world.step()
    with pytest.raises(ConfigError, match="time_step_s"):
        World(WorldConfig(time_step_s=0.5))


def test_two_worlds_are_independent():
    with World() as a, World() as b:
        assert a.client != b.client
        Robot(a)
        assert p.getNumBodies(physicsClientId=a.client) == 1
        assert p.getNumBodies(physicsClientId=b.client) == 0


def test_same_commands_give_the_same_simulation(arm):
    """Headless runs are reproducible: two worlds fed the same commands end bit-identical."""
    finals = []
    for _ in range(2):
        with World() as world:
            scene = Scene.build(world, "multi")
            q_goal = arm.random_q(np.random.default_rng(4), margin=0.5)
            for i in range(1, 51):
                scene.robot.command_arm(scene.arm_home_q + (q_goal - scene.arm_home_q) * i / 50)
                world.step_for(TICK_S)
            scene.robot.gripper.close()
            world.step_for(0.2)
            finals.append(
                np.concatenate([scene.robot.arm_q(), *(scene.object_pose(k).ravel() for k in scene.objects)])
            )
    np.testing.assert_array_equal(finals[0], finals[1])


# -- robot -------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def bare_robot():
    with World() as world:
        yield world, Robot(world)


def test_arm_tracks_a_commanded_trajectory(bare_robot, arm):
    world, robot = bare_robot
    rng = np.random.default_rng(3)
    robot.reset_arm(arm.q_prefer)
    worst_during, worst_final = 0.0, 0.0
    for _ in range(3):
        q_goal = arm.random_q(rng, margin=0.3)
        q_start = robot.arm_q()
        # Minimum-jerk peak speed is 1.875 x mean: keep it at half the URDF velocity limits.
        duration_s = max(1.0, 2.0 * float(np.max(np.abs(q_goal - q_start) * 1.875 / robot.arm_velocity)))
        n = round(duration_s / TICK_S)
        for i in range(1, n + 1):
            s = i / n
            blend = 10 * s**3 - 15 * s**4 + 6 * s**5  # minimum-jerk profile
            q_cmd = robot.command_arm(q_start + (q_goal - q_start) * blend)
            world.step_for(TICK_S)
            worst_during = max(worst_during, float(np.abs(robot.arm_q() - q_cmd).max()))
        world.step_for(0.5)
        worst_final = max(worst_final, float(np.abs(robot.arm_q() - q_goal).max()))
    assert worst_final < 1e-3, f"settled error {worst_final:.3g} rad"
    assert worst_during < 0.02, f"tracking lag {worst_during:.3g} rad"


def test_command_arm_clips_to_urdf_limits_and_rejects_bad_input(bare_robot, arm):
    _, robot = bare_robot
    beyond = arm.limits.upper + 1.0
    np.testing.assert_allclose(robot.command_arm(beyond), arm.limits.upper)
    with pytest.raises(InputError, match="shape"):
        robot.command_arm(np.zeros(6))
    with pytest.raises(InputError, match="non-finite"):
        robot.command_arm(np.full(7, np.nan))
    robot.reset_arm(arm.q_prefer)


def test_head_is_clamped_to_urdf_limits(bare_robot):
    world, robot = bare_robot
    model = pin.buildModelFromUrdf(str(asset_path(*ROBOT_URDF)))
    limits = []
    for name in ("head_1_joint", "head_2_joint"):
        i = model.joints[model.getJointId(name)].idx_q
        limits.append((model.lowerPositionLimit[i], model.upperPositionLimit[i]))
    target = robot.command_head(10.0, -10.0)
    np.testing.assert_allclose(target, [limits[0][1], limits[1][0]])
    world.step_for(2.0)
    np.testing.assert_allclose(robot.head_q(), target, atol=2e-3)
    np.testing.assert_allclose(robot.reset_head(0.1, -0.3), [0.1, -0.3])
    np.testing.assert_allclose(robot.head_q(), [0.1, -0.3], atol=1e-12)
    with pytest.raises(InputError):
        robot.command_head(np.nan, 0.0)


def test_link_lookup_covers_fixed_frames_and_names_the_valid_ones(bare_robot):
    _, robot = bare_robot
    for frame in ("gripper_grasping_frame", "xtion_optical_frame", "zed_left_optical_frame"):
        assert robot.link_index(frame) >= 0
    with pytest.raises(KinematicsError, match="xtion_optical_frame"):
        robot.link_index("camera")
    with pytest.raises(KinematicsError, match="arm_1_joint"):
        robot.joint_index("arm_joint")


def test_gripper_closes_to_zero_when_empty_with_the_force_limited(bare_robot):
    world, robot = bare_robot
    g = robot.gripper
    g.open()
    world.step_for(1.5)
    assert g.opening_m() == pytest.approx(0.09, abs=1e-3)
    g.close()
    world.step_for(1.5)
    assert g.opening_m() < 1e-3
    assert np.all(np.abs(g.finger_forces_n()) <= 50.0 + 1e-6)
    with pytest.raises(InputError, match="closing force"):
        g.close(force_n=80.0)
    g.open()
    world.step_for(1.5)


# -- a physical grasp ----------------------------------------------------------------------------
@dataclass
class PickRecord:
    diameter_m: float
    opening_m: float
    finger_contact_n: np.ndarray
    holding_after_close: bool
    rise_m: float
    holding_after_lift: bool
    in_box_after_drop: bool
    constraints: int


def grasp_from_the_front(scene, arm, p_base_object: np.ndarray, grasp_z_m: float) -> np.ndarray:
    """Approach the object at ``p_base_object`` from 12 cm in front at height ``grasp_z_m`` and
    close the gripper on it; returns the configuration 10 cm above the grasp (for the lift)."""
    x, y = p_base_object[:2]
    q_pre = dls_ik(arm, side_grasp(np.array([x - 0.12, y, grasp_z_m])), arm.q_prefer)
    q_grasp = dls_ik(arm, side_grasp(np.array([x, y, grasp_z_m])), q_pre)
    q_lift = dls_ik(arm, side_grasp(np.array([x, y, grasp_z_m + 0.10])), q_grasp)
    move_arm(scene, q_pre, 1.5)
    move_arm(scene, q_grasp, 1.0)
    scene.world.step_for(0.3)
    scene.robot.gripper.close()
    scene.world.step_for(1.5)
    return q_lift


@pytest.fixture(
    scope="module", params=[("single", "bottle_blue"), ("multi", "bottle_1")], ids=["6.0cm", "6.5cm"]
)
def pick_and_place(request, arm) -> PickRecord:
    """Approach a bottle from the front, close, lift 10 cm, drop it in the box."""
    scene_name, key = request.param
    with World() as world:
        scene = Scene.build(world, scene_name)
        bottle = scene.objects[key]
        g = scene.robot.gripper
        c = scene.object_centroid(key)
        grasp_z = scene.table.top_height_m + 0.08
        q_lift = grasp_from_the_front(scene, arm, c, grasp_z)
        opening = g.opening_m()
        forces = g.contact_force_n(bottle.body_id)
        holding = g.is_holding(bottle.body_id)
        z0 = scene.object_centroid(key)[2]
        move_arm(scene, q_lift, 1.5)
        world.step_for(0.5)
        rise = scene.object_centroid(key)[2] - z0
        holding_lifted = g.is_holding(bottle.body_id)
        # Carry high enough that the bottle clears its neighbours, then drop it over the box.
        carry_and_drop(scene, arm, g, c[:2], grasp_z + 0.22, q_lift)
        return PickRecord(
            bottle.spec.profile.body_diameter_m, opening, forces, holding, rise, holding_lifted, scene.in_box(key),
            p.getNumConstraints(physicsClientId=world.client),
        )  # fmt: skip


def test_fingers_stop_at_the_bottle_diameter(pick_and_place):
    assert pick_and_place.opening_m == pytest.approx(pick_and_place.diameter_m, abs=1.5e-3)


def test_squeeze_is_force_limited_at_the_urdf_effort(pick_and_place):
    # Each finger presses at its 50 N limit (paper, section IV.A), no more.
    np.testing.assert_allclose(pick_and_place.finger_contact_n, [50.0, 50.0], rtol=0.05)
    assert pick_and_place.holding_after_close


def test_bottle_is_lifted_by_friction_alone(pick_and_place):
    assert pick_and_place.constraints == 0  # nothing welds the bottle to the hand
    assert pick_and_place.rise_m == pytest.approx(0.10, abs=0.01)
    assert pick_and_place.holding_after_lift


def test_released_bottle_lands_in_the_box(pick_and_place):
    assert pick_and_place.in_box_after_drop


# -- scenes ----------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def multi_scene():
    with World() as world:
        scene = Scene.build(world, "multi")
        scene.settle(0.5)
        yield scene


def test_multi_scene_matches_the_paper(multi_scene):
    # Zhu et al. 2023, section IV.B: (x, y) [m], diameter and height [m].
    paper = {
        "bottle_1": ((0.70, 0.07), 0.065, 0.215),
        "bottle_2": ((0.74, -0.07), 0.065, 0.225),
        "bottle_3": ((0.76, -0.23), 0.060, 0.205),
    }
    assert sorted(multi_scene.objects) == sorted(paper)
    for key, (xy, diameter, height) in paper.items():
        T = multi_scene.object_pose(key)
        np.testing.assert_allclose(T[:2, 3], xy, atol=1e-4)
        assert T[2, 3] == pytest.approx(0.50, abs=5e-4)  # standing on the table top
        np.testing.assert_allclose(multi_scene.object_axis(key), [0, 0, 1], atol=1e-3)
        profile = multi_scene.objects[key].spec.profile
        assert profile.body_diameter_m == pytest.approx(diameter)
        assert profile.height_m == pytest.approx(height)
    colours = {tuple(obj.spec.rgba) for obj in multi_scene.objects.values()}
    assert len(colours) == 3


def test_single_scene_matches_the_paper():
    spec = load_scene_spec("single")
    assert len(spec.objects) == 1
    assert spec.objects[0].position_m == (0.74, -0.07)
    profile = load_object_spec(spec.objects[0].name).profile
    assert (profile.body_diameter_m, profile.height_m) == pytest.approx((0.060, 0.205))


def test_arm_at_rest_touches_nothing(multi_scene):
    world, robot = multi_scene.world, multi_scene.robot
    others = [multi_scene.table.body_id, multi_scene.box.body_id, *multi_scene.body_ids().values()]
    assert all(not contacts_between(world, robot.body_id, b) for b in others)
    np.testing.assert_allclose(robot.arm_q(), multi_scene.arm_home_q, atol=1e-3)


@pytest.mark.parametrize("name", ["single", "multi"])
def test_xtion_sees_every_bottle_near_the_image_centre(name):
    with World() as world:
        scene = Scene.build(world, name)
        T_base_cam = scene.robot.link_pose("xtion_optical_frame")
        for key in scene.objects:
            p_cam = np.linalg.inv(T_base_cam) @ np.append(scene.object_centroid(key), 1.0)
            off_axis_deg = np.degrees(np.arctan2(np.hypot(p_cam[0], p_cam[1]), p_cam[2]))
            assert p_cam[2] > 0.5  # in front of the camera
            assert off_axis_deg < 12.0, f"{key} is {off_axis_deg:.1f} deg off the optical axis"


def test_in_box_reset_and_arbitrary_poses(multi_scene, arm):
    scene = multi_scene
    assert not scene.in_box("bottle_2")
    T_lying = np.eye(4)
    T_lying[:3, :3] = [[0, 0, 1], [0, 1, 0], [-1, 0, 0]]  # axis along +x
    T_lying[:3, 3] = [*scene.box.center_m[:2] - [0.1, 0.0], scene.box.inner_min_m[2] + 0.035]
    scene.set_object_pose("bottle_2", T_lying)
    np.testing.assert_allclose(scene.object_pose("bottle_2"), T_lying, atol=1e-9)
    np.testing.assert_allclose(scene.object_axis("bottle_2"), [1, 0, 0], atol=1e-9)
    scene.settle(1.0)
    assert scene.in_box("bottle_2")
    assert not scene.in_box("bottle_1")
    scene.robot.command_arm(arm.random_q(np.random.default_rng(0), margin=0.5))
    scene.settle(0.2)
    scene.reset()
    np.testing.assert_allclose(scene.object_pose("bottle_2")[:3, 3], [0.74, -0.07, 0.50], atol=1e-9)
    np.testing.assert_allclose(scene.robot.arm_q(), scene.arm_home_q, atol=1e-12)
    scene.settle(0.5)
    with pytest.raises(InputError, match="bottle_1"):
        scene.object_pose("bottle_9")


def test_box_is_reachable_from_above(multi_scene, arm):
    above = np.array([*multi_scene.box.center_m[:2], multi_scene.box.inner_max_m[2] + 0.15])
    q = dls_ik(arm, side_grasp(above), arm.q_prefer)
    assert arm.limits.contains(q)


def test_jitter_is_seeded_and_valid():
    spec = load_scene_spec("multi")
    a = spec.jittered(np.random.default_rng(5), 0.02)
    b = spec.jittered(np.random.default_rng(5), 0.02)
    c = spec.jittered(np.random.default_rng(6), 0.02)
    assert a == b
    assert a != c
    moved = [
        np.linalg.norm(np.subtract(x.position_m, y.position_m))
        for x, y in zip(a.objects, spec.objects, strict=True)
    ]
    assert 0.0 < max(moved) < 0.15
    a.validate()


def test_robot_from_another_world_is_rejected():
    with World() as a, World() as b, pytest.raises(SimulationError, match="client"):
        Scene.build(a, "single", robot=Robot(b))


def test_added_object_at_an_arbitrary_pose():
    with World() as world:
        scene = Scene.build(world, replace(load_scene_spec("single"), objects=()))
        assert scene.objects == {}
        T = scene.table_pose((0.6, 0.3), yaw_rad=0.7)
        scene.add_object("bottle_red", T, "template")
        np.testing.assert_allclose(scene.object_pose("template"), T, atol=1e-9)
        with pytest.raises(InputError, match="already"):
            scene.add_object("bottle_red", T, "template")
        scene.remove_object("template")
        assert scene.objects == {}


# -- bad scene files ---------------------------------------------------------------------------
GOOD = """
name = "t"
[[objects]]
name = "bottle_red"
position_m = [0.70, 0.07]
[[objects]]
name = "bottle_blue"
position_m = [0.76, -0.23]
"""


@pytest.mark.parametrize(
    ("text", "error", "match"),
    [
        (GOOD.replace('name = "t"', 'name = "t"\ncolour = 3'), ConfigError, "colour"),
        (GOOD.replace("[0.76, -0.23]", '"left"'), ConfigError, r"objects\[1\]\.position_m"),
        (GOOD.replace("[0.76, -0.23]", "[0.76]"), ConfigError, r"objects\[1\]\.position_m"),
        (GOOD.replace('"bottle_blue"', '"bottle_purple"'), ConfigError, r"objects\[1\].*bottle_green"),
        (GOOD.replace("[0.76, -0.23]", "[0.70, 0.08]"), ConfigError, r"objects\[1\]\.position_m.*overlaps"),
        (
            GOOD.replace("[0.76, -0.23]", "[1.5, 0.0]"),
            ConfigError,
            r"objects\[1\]\.position_m.*off the table",
        ),
        (GOOD.replace("[0.76, -0.23]", "[0.55, -0.45]"), ConfigError, r"objects\[1\]\.position_m.*box"),
        (GOOD + "[box]\nwall_thickness_m = true\n", ConfigError, r"box\.wall_thickness_m"),
        (GOOD + "[head]\ntilt_rad = nan\n", ConfigError, r"head\.tilt_rad"),
        (GOOD + "arm_home_q_rad = [0.0, 1.0]\n", ConfigError, "arm_home_q_rad"),
        ("name = ", ConfigError, "not valid TOML"),
    ],
)
def test_bad_scene_files_name_the_field(tmp_path, text, error, match):
    path = tmp_path / "scene.toml"
    path.write_text(text)
    with pytest.raises(error, match=match):
        load_scene_spec(path)


@pytest.mark.parametrize(
    ("text", "match"),
    [
        (GOOD + "[head]\ntilt_rad = -1.5\n", r"head\.tilt_rad.*limits"),
        ("arm_home_q_rad = [-1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]\n" + GOOD, r"arm_home_q_rad: joints \[1\]"),
    ],
)
def test_scene_angles_outside_the_robot_limits_are_rejected(tmp_path, text, match):
    path = tmp_path / "scene.toml"
    path.write_text(text)
    with World() as world, pytest.raises(ConfigError, match=match):
        Scene.build(world, path)


def test_reset_arm_outside_the_limits_is_rejected(bare_robot, arm):
    _, robot = bare_robot
    with pytest.raises(InputError, match="outside the limits"):
        robot.reset_arm(arm.limits.upper + 0.1)


def test_good_scene_file_loads(tmp_path):
    path = tmp_path / "scene.toml"
    path.write_text(GOOD)
    assert [o.name for o in load_scene_spec(path).objects] == ["bottle_red", "bottle_blue"]


def test_missing_scene_files_list_what_exists(tmp_path):
    with pytest.raises(AssetError, match="single"):
        load_scene_spec("experiment_9")
    with pytest.raises(AssetError, match="does not exist"):
        load_scene_spec(tmp_path / "nowhere.toml")
