"""The box's contents as the robot sees them: height-map columns, the stereo depth that feeds
them, the arm's own occlusion of the view, and the collision world they go into."""

import coal
import numpy as np
import pybullet as p
import pytest

from sharedgrasp.box_contents import (
    ABOVE_FLOOR_M,
    CELL_M,
    IN_BOX,
    MIN_CELL_POINTS,
    WALL_MARGIN_M,
    BoxInside,
    column_cells,
    columns_arrays,
    columns_mesh,
    merge_columns,
    perceive_box_contents,
)
from sharedgrasp.errors import ConfigError, InputError, PerceptionError
from sharedgrasp.motion.world import CollisionWorld, Obstacle
from sharedgrasp.sim.zed import DISPARITY_SD_PX, ZedConfig, ZedDepth, ZedMini

FLOOR_Z_M = 0.508
BOX = BoxInside(np.array([0.418, -0.582, FLOOR_Z_M]), np.array([0.682, -0.318, 0.62]))


def floor_points(rng, n=4000) -> np.ndarray:
    lo, hi = BOX.inner_min_m[:2] + 0.01, BOX.inner_max_m[:2] - 0.01
    xy = rng.uniform(lo, hi, size=(n, 2))
    return np.column_stack([xy, FLOOR_Z_M + rng.normal(0.0, 0.001, n)])


def bottle_points(rng, xy, radius_m=0.0325, height_m=0.215, n=3000) -> np.ndarray:
    """Points on the visible part of an upright bottle: its top disc and the side facing +y."""
    r = radius_m * np.sqrt(rng.uniform(0, 1, n // 2))
    a = rng.uniform(0, 2 * np.pi, n // 2)
    top = np.column_stack(
        [xy[0] + r * np.cos(a), xy[1] + r * np.sin(a), np.full(n // 2, FLOOR_Z_M + height_m)]
    )
    a = rng.uniform(0.1 * np.pi, 0.9 * np.pi, n - n // 2)
    z = rng.uniform(FLOOR_Z_M, FLOOR_Z_M + height_m, n - n // 2)
    side = np.column_stack([xy[0] + radius_m * np.cos(a), xy[1] + radius_m * np.sin(a), z])
    return np.vstack([top, side])


def sphere_distance_m(obstacle, p_m, radius_m=0.002) -> float:
    T = coal.Transform3s()
    T.setTranslation(np.asarray(p_m, dtype=float))
    result = coal.DistanceResult()
    return coal.distance(
        obstacle.geometry, coal.Transform3s(), coal.Sphere(radius_m), T, coal.DistanceRequest(), result
    )


def test_columns_are_the_cells_with_enough_points_at_their_points_height():
    # Three points per cell is the minimum; two are noise. Heights: the 90th percentile.
    cell = BOX.inner_min_m[:2] + CELL_M * np.array([3, 4]) + 0.5 * CELL_M
    heights = FLOOR_Z_M + np.linspace(0.05, 0.10, 11)  # 11 points, 0.090 quantile rank 9
    pts = np.column_stack([np.tile(cell, (11, 1)), heights])
    sparse = BOX.inner_min_m[:2] + CELL_M * np.array([8, 8]) + 0.5 * CELL_M
    pts = np.vstack([pts, np.column_stack([np.tile(sparse, (MIN_CELL_POINTS - 1, 1)), [0.6, 0.6]])])
    corners, tops = columns_arrays(column_cells(pts, BOX), BOX)
    np.testing.assert_allclose(corners, [BOX.inner_min_m[:2] + CELL_M * np.array([3, 4])])
    np.testing.assert_allclose(tops, [heights[9]])
    empty = columns_arrays(column_cells(np.zeros((0, 3)), BOX), BOX)
    assert empty[0].shape == (0, 2) and empty[1].shape == (0,)


def test_the_mesh_is_solid_boxes_from_the_floor_to_each_top():
    corners = np.array([[0.50, -0.50], [0.50 + CELL_M, -0.50]])
    tops = np.array([0.70, 0.60])
    model = Obstacle(IN_BOX, columns_mesh(corners, tops, FLOOR_Z_M), np.eye(4))
    assert model.geometry.num_tris == 24
    centre = corners[0] + 0.5 * CELL_M
    # 3 cm above the first top (a 2 mm sphere): 2.8 cm; beside the second column at mid-height.
    assert sphere_distance_m(model, [*centre, 0.73]) == pytest.approx(0.028, abs=1e-6)
    beside = [corners[1][0] + CELL_M + 0.012, centre[1], 0.55]
    assert sphere_distance_m(model, beside) == pytest.approx(0.010, abs=1e-6)


def test_a_bottle_in_the_box_is_covered_at_its_top_and_free_space_is_not(rng):
    xy = np.array([0.55, -0.45])
    cloud = np.vstack([floor_points(rng), bottle_points(rng, xy)])
    model = perceive_box_contents(cloud, BOX)
    assert model is not None and model.name == IN_BOX
    top_z = FLOOR_Z_M + 0.215
    # The palm coming down on the bottle's top meets the model within a few millimetres of it.
    assert sphere_distance_m(model, [*xy, top_z + 0.02]) == pytest.approx(0.018, abs=0.003)
    # Beside the bottle, a cell and a half from its rim, the model leaves the space free.
    assert sphere_distance_m(model, [xy[0] + 0.0325 + 1.5 * CELL_M + 0.005, xy[1], FLOOR_Z_M + 0.05]) > 0.004
    # No column far from the bottle: the floor is not an obstacle.
    assert sphere_distance_m(model, [0.45, -0.35, FLOOR_Z_M + ABOVE_FLOOR_M + 0.002]) > 0.05


def test_an_empty_box_has_no_model_and_a_hidden_floor_is_an_error(rng):
    assert perceive_box_contents(floor_points(rng), BOX) is None
    with pytest.raises(PerceptionError, match="does not see into the box"):
        perceive_box_contents(bottle_points(rng, [0.55, -0.45]) + [0.0, 0.5, 0.0], BOX)
    with pytest.raises(PerceptionError, match=r"shape \(N, 3\)"):
        perceive_box_contents(np.full((4, 3), np.nan), BOX)
    with pytest.raises(PerceptionError, match="finite"):
        BoxInside(np.array([0.4, -0.5, np.nan]), np.array([0.6, -0.3, 0.6]))
    with pytest.raises(PerceptionError, match="wider than"):
        BoxInside(np.array([0.4, -0.5, 0.5]), np.array([0.405, -0.3, 0.6]))


def test_points_on_the_robot_and_along_the_walls_are_left_out(rng):
    hand = bottle_points(rng, [0.55, -0.45])
    cloud = np.vstack([floor_points(rng), hand])
    on_robot = np.r_[np.zeros(len(cloud) - len(hand), dtype=bool), np.ones(len(hand), dtype=bool)]
    assert perceive_box_contents(cloud, BOX, on_robot=on_robot) is None
    # A wall's top edge, seen just inside the margin, is not content.
    wall = np.column_stack([np.full(500, BOX.inner_min_m[0] + 0.5 * WALL_MARGIN_M),
                            rng.uniform(-0.55, -0.35, 500), np.full(500, 0.62)])  # fmt: skip
    assert perceive_box_contents(np.vstack([floor_points(rng), wall]), BOX) is None


def test_a_look_waits_for_the_hand_to_be_away_from_the_box():
    inside = [0.55, -0.45, 0.8]
    assert not BOX.hand_away(inside)
    assert not BOX.hand_away([0.55, -0.318 + 0.09, 0.8])
    assert BOX.hand_away([0.55, -0.318 + 0.11, 0.8])


def test_every_cell_has_two_lines_of_sight_inside_the_walls():
    # 0.264 m / 1.5 cm: 18 cells a side, the last one partly past the wall margin.
    assert BOX.cells.shape == (18 * 18, 2) and BOX.cells.max() == 17
    pts = BOX.sight_points
    assert pts.shape == (2 * 18 * 18, 3)
    lo, hi = BOX.inner_min_m[:2] + WALL_MARGIN_M, BOX.inner_max_m[:2] - WALL_MARGIN_M
    assert np.all((pts[:, :2] >= lo - 1e-12) & (pts[:, :2] <= hi + 1e-12))  # clipped to the margin
    np.testing.assert_allclose(pts[: 18 * 18, 2], FLOOR_Z_M)
    np.testing.assert_allclose(pts[18 * 18 :, 2], BOX.inner_max_m[2])
    # A cell is hidden when either of its two lines is.
    mask = np.zeros(len(pts), dtype=bool)
    mask[[5, 18 * 18 + 7]] = True
    assert BOX.hidden_cells(mask) == {tuple(BOX.cells[5]), tuple(BOX.cells[7])}


def test_a_partial_look_keeps_what_the_arm_hides_and_updates_what_it_sees():
    earlier = {(1, 1): 0.70, (2, 2): 0.65, (3, 3): 0.60}
    seen = {(1, 1): 0.55, (3, 3): 0.62, (4, 4): 0.58}  # (2, 2) gone: in view, it was taken away
    hidden = frozenset({(1, 1), (5, 5)})  # the arm hides (1, 1)'s top: its lower side was seen
    merged = merge_columns(earlier, seen, hidden)
    assert merged == {(1, 1): 0.70, (3, 3): 0.62, (4, 4): 0.58}
    assert merge_columns(earlier, seen, frozenset()) == seen  # all in view: the look alone
    assert merge_columns({}, {}, hidden) == {}
    # Heights from points: the same cells and tops as the arrays the mesh is built from.
    rng = np.random.default_rng(0)
    cloud = bottle_points(rng, [0.55, -0.45])
    cells = column_cells(cloud[BOX.contents_mask(cloud)], BOX)
    corners, tops = columns_arrays(cells, BOX)
    np.testing.assert_allclose(corners, BOX.inner_min_m[:2] + CELL_M * np.array(sorted(cells), dtype=float))
    np.testing.assert_allclose(tops, [cells[c] for c in sorted(cells)])


def test_the_guard_holds_the_palm_off_a_perceived_bottle_top(arm, rng):
    """The hand driven straight down onto a bottle seen in the box, through the per-tick IK and
    the guard: the palm stops above the columns (the mesh's distances drive the dampers as a
    primitive's do) while the command goes 10 cm through the bottle."""
    from sharedgrasp.kinematics.ik import NullSpaceIK
    from sharedgrasp.motion.guard import CollisionGuard, GuardOptions
    from sharedgrasp.motion.world import ROBOT_FIXED_LINKS

    q = arm.q_prefer.copy()
    T = arm.fk(q)
    floor_z = float(T[2, 3]) - 0.35  # a box whose bottle stands under the hand, its top 10 cm down
    box = BoxInside(np.r_[T[:2, 3] - 0.13, floor_z], np.r_[T[:2, 3] + 0.13, floor_z + 0.11])
    xy = T[:2, 3]
    floor = np.column_stack([rng.uniform(box.inner_min_m[:2] + 0.01, box.inner_max_m[:2] - 0.01, (3000, 2)),
                             np.full(3000, floor_z)])  # fmt: skip
    bottle = bottle_points(rng, xy, height_m=0.25) + [0.0, 0.0, floor_z - FLOOR_Z_M]
    model = perceive_box_contents(np.vstack([floor, bottle]), box)
    world = CollisionWorld(arm, [model], clearance_m=0.0)
    world.disable(*ROBOT_FIXED_LINKS)
    guard = CollisionGuard(world, GuardOptions(influence_m=0.03, security_m=0.005))
    ik = NullSpaceIK(arm)
    bound = ik.step_bound(0.01)
    d0 = world.proximity(q).distance_m
    assert 0.03 < d0 < 0.12  # the fingers reach below the end-effector frame
    for k in range(200):
        target = T.copy()
        target[2, 3] -= 0.001 * k  # 0.1 m/s down, 20 cm: through the bottle's top
        result = guard.filter(q, ik.step(q, target, 0.01) - q, 0.01, bound)
        assert not result.failed
        q = q + result.dq
        assert world.proximity(q).distance_m >= 0.005 - 1e-3
    assert arm.fk(q)[2, 3] > T[2, 3] - d0  # held above the top, the command 20 cm down


@pytest.fixture(scope="module")
def robot_world():
    from sharedgrasp.sim.robot import Robot
    from sharedgrasp.sim.world import World

    world = World()
    robot = Robot(world)
    half = [0.4, 0.6, 0.02]  # a table top at 0.50 m in front of the robot, the head tilted at it
    shape = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=world.client)
    p.createMultiBody(0, shape, -1, [0.8, 0.0, 0.48], physicsClientId=world.client)
    p.resetJointState(robot.body_id, robot.joint_index("head_2_joint"), -0.9, physicsClientId=world.client)
    yield world, robot
    world.close()


def test_the_arm_hides_what_lies_behind_it_from_the_head(robot_world):
    _, robot = robot_world
    p_head = robot.link_pose("zed_left_optical_frame")[:3, 3]
    p_hand = robot.link_pose("gripper_link")[:3, 3]
    behind = p_head + 2.0 * (p_hand - p_head)  # on the line of sight through the hand
    aside = p_hand + [0.0, 0.0, 0.6]  # well above the arm
    np.testing.assert_array_equal(robot.hides(p_head, np.stack([behind, aside, behind])), [True, False, True])
    with pytest.raises(InputError, match="finite"):
        robot.hides(p_head, np.array([[np.nan, 0.0, 0.0]]))


def test_stereo_depth_error_grows_with_the_square_of_the_distance(robot_world):
    _, robot = robot_world
    zed = ZedMini.on_robot(robot, ZedConfig(mode="WVGA"))
    depth = ZedDepth(zed, seed=3)
    f_px, b_m = zed.intrinsics.fx, 0.063
    np.testing.assert_allclose(
        depth.depth_sd_m(np.array([0.7, 1.4])),
        np.array([0.49, 1.96]) * DISPARITY_SD_PX / (f_px * b_m),
        rtol=1e-3,
    )
    # Seeded: the same seed, the same cloud; another seed, another.
    a, b, c = depth.capture(), ZedDepth(zed, seed=3).capture(), ZedDepth(zed, seed=4).capture()
    np.testing.assert_array_equal(a.points_base, b.points_base)
    assert a.points_base.shape == c.points_base.shape and not np.array_equal(a.points_base, c.points_base)
    # The error's size: the noisy depth against the exact render, per pixel, in standard deviations.
    exact = zed.capture_left().depth_m.astype(float)
    valid = np.isfinite(exact) & np.isfinite(a.depth_m)
    assert valid.sum() > 0.3 * exact.size  # the table fills a third of the image and more
    z_error = (a.depth_m - exact)[valid] / depth.depth_sd_m(exact[valid])
    assert np.std(z_error) == pytest.approx(1.0, abs=0.02) and abs(np.mean(z_error)) < 0.02
    with pytest.raises(ConfigError, match="disparity_sd_px"):
        ZedDepth(zed, disparity_sd_px=-1.0)


def test_the_floors_noise_and_the_walls_seen_through_it_are_not_columns(rng):
    """The ZED's depth at the box's floor has an SD of about 1 cm: the floor's upper noise tail
    and the far walls' faces spread inward are no columns; a bottle's top against a wall is."""
    floor = floor_points(rng, n=20000)
    floor[:, 2] += rng.normal(0.0, 0.0085, len(floor))  # 1.8 SDs above: 4 % of them over 1.5 cm
    assert np.mean(floor[:, 2] - FLOOR_Z_M > ABOVE_FLOOR_M) > 0.02
    face = np.column_stack([rng.uniform(0.43, 0.67, 6000), np.full(6000, BOX.inner_min_m[1]),
                            rng.uniform(FLOOR_Z_M, BOX.inner_max_m[2], 6000)])  # fmt: skip
    face[:, 1] += np.abs(rng.normal(0.0, 0.006, len(face)))  # the face, 6 mm sideways noise inward
    assert perceive_box_contents(np.vstack([floor, face]), BOX) is None
    xy = np.array([0.55, BOX.inner_min_m[1] + 0.0325])  # standing against the wall
    top = bottle_points(rng, xy)
    model = perceive_box_contents(np.vstack([floor, face, top]), BOX)
    assert model is not None
    assert sphere_distance_m(model, [*xy, FLOOR_Z_M + 0.215 + 0.02]) == pytest.approx(0.018, abs=0.004)
