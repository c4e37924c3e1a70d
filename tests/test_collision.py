"""coal checks against analytic ground truth: points in boxes, boxes under a table top; the C++
cell check against coal itself."""

import coal
import numpy as np
import pytest

from sharedgrasp import _core
from sharedgrasp.errors import InputError
from sharedgrasp.grasping.collision import CELL_MARGIN_M, ArmTableChecker, HandCollisionChecker, TableBox
from sharedgrasp.grasping.gripper import load_gripper


def _pose(R, p):
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, p
    return T


def _random_rotation(rng):
    q = rng.normal(size=4)
    x, y, z, w = q / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])  # fmt: skip


def _analytic_distance_to_boxes(g, T, pts):
    """Smallest Euclidean distance from the points to any hand box (0 inside)."""
    local = (pts - T[:3, 3]) @ T[:3, :3]
    best = np.inf
    for _, box in g.boxes(g.max_opening):
        d = np.linalg.norm(np.maximum(np.abs(local - box.center) - box.half, 0.0), axis=1)
        best = min(best, float(d.min()))
    return best


def test_octree_check_agrees_with_analytic_points_in_boxes(rng):
    g = load_gripper()
    res = 0.003
    checker = HandCollisionChecker(g, res)
    pts = rng.normal(size=(400, 3)) * [0.03, 0.03, 0.06]
    hits = 0
    for _ in range(150):
        T = _pose(_random_rotation(rng), rng.uniform(-0.12, 0.12, 3))
        verdict = checker.check(T[None], pts)
        d = _analytic_distance_to_boxes(g, T, pts)
        if d == 0.0:
            assert verdict.object_hit[0]  # a point inside a box is always a collision
        if d > res * np.sqrt(3):
            assert not verdict.object_hit[0]  # farther than a leaf cell's diagonal: never
        hits += int(verdict.object_hit[0])
    assert 10 < hits < 140  # both outcomes were exercised


def _coal_object_hits(checker, T, pts):
    """The reference: every box of every hand against coal's octree of the points."""
    octree = coal.makeOctree(pts, checker.resolution)
    req, res, identity = coal.CollisionRequest(), coal.CollisionResult(), coal.Transform3s()
    hits = []
    for Tk in T:
        hit = False
        for geom, tf in zip(checker._coal_boxes, checker._box_transforms(Tk), strict=True):
            res.clear()
            hit = hit or coal.collide(geom, tf, octree, identity, req, res)
        hits.append(hit)
    return np.array(hits)


def _hands_round_a_cloud(rng, n):
    """A bottle-like cloud (a cylinder's surface, 3.5 cm radius) and hands all round and near it,
    plus hands turned by multiples of 90 degrees whose boxes' faces lie on cell faces (the
    cases the C++ check leaves to coal)."""
    angle, z = rng.uniform(0, 2 * np.pi, 1500), rng.uniform(0.0, 0.2, 1500)
    pts = np.c_[0.035 * np.cos(angle), 0.035 * np.sin(angle), z] + [0.7, -0.1, 0.5]
    T = np.stack(
        [_pose(_random_rotation(rng), pts[rng.integers(len(pts))] + rng.normal(0, 0.05, 3)) for _ in range(n)]
    )
    g = load_gripper()
    aligned = []
    for k in range(40):
        p = pts[rng.integers(len(pts))]
        cell = np.floor(p / 0.003) * 0.003  # the lower corner of the point's cell
        T_k = _pose(np.eye(3), cell)
        # the palm's back face (x = palm.lower[0]) on the cell's upper x face
        T_k[0, 3] = cell[0] + 0.003 - (g.palm.center[0] - g.palm.half[0]) if k % 2 else T_k[0, 3]
        aligned.append(T_k)
    return pts, np.concatenate([T, np.stack(aligned)])


def test_cell_verdicts_are_coals_wherever_they_are_sure(rng):
    checker = HandCollisionChecker(load_gripper(), 0.003)
    pts, T = _hands_round_a_cloud(rng, 600)
    verdict = checker._cell_verdicts(T, pts)
    reference = _coal_object_hits(checker, T, pts)
    assert set(np.unique(verdict)) <= {-1, 0, 1}
    np.testing.assert_array_equal(reference[verdict == 1], True)
    np.testing.assert_array_equal(reference[verdict == 0], False)
    assert (verdict == 1).sum() > 50 and (verdict == 0).sum() > 50  # both outcomes exercised
    assert (verdict == -1).sum() > 0  # the hands on cell faces are left to coal
    # The checker's verdict (coal for the undecided) is coal's for every hand.
    np.testing.assert_array_equal(checker.check(T, pts).object_hit, reference)


def test_cell_verdicts_do_not_depend_on_the_thread_count(rng):
    pts, T = _hands_round_a_cloud(rng, 300)
    one = HandCollisionChecker(load_gripper(), 0.003, threads=1)._cell_verdicts(T, pts)
    two = HandCollisionChecker(load_gripper(), 0.003, threads=2)._cell_verdicts(T, pts)
    np.testing.assert_array_equal(one, two)


def test_cell_check_margin_splits_touching_from_overlapping():
    """One axis-aligned box against the cell [0, r]^3 holding the point (r/2, r/2, r/2): sure
    overlap, sure gap, and undecided within the margin of touching."""
    r = 0.003
    pts = np.array([[0.5 * r, 0.5 * r, 0.5 * r]])
    centers, halves = np.zeros((1, 3)), np.full((1, 3), 0.01)
    xs = [r + 0.01 - 1e-4, r + 0.01 + 1e-4, r + 0.01 + 0.1 * CELL_MARGIN_M, r + 0.01 - 0.1 * CELL_MARGIN_M]
    T = np.stack([_pose(np.eye(3), [x, 0.5 * r, 0.5 * r]) for x in xs])
    verdict = _core._hand_cell_verdicts(pts, T, centers, halves, r, CELL_MARGIN_M, 1)
    assert list(verdict) == [1, 0, -1, -1]


@pytest.mark.parametrize(
    "change, match",
    [
        (dict(points=np.full((3, 3), np.nan)), "points must be finite"),
        (dict(points=np.zeros((3, 2))), r"points must be \(N, 3\)"),
        (dict(poses=np.zeros((2, 3, 4))), r"poses must be \(K, 4, 4\)"),
        (dict(box_halves=np.zeros((1, 3))), "box_halves must be > 0"),
        (dict(cell_m=0.0), "cell_m must be finite and > 0"),
        (dict(margin_m=-1.0), "margin_m must be finite and >= 0"),
        (dict(threads=-1), "threads must be >= 0"),
    ],
)
def test_cell_check_rejects_bad_input_with_a_clear_error(change, match):
    args = dict(points=np.zeros((3, 3)), poses=np.tile(np.eye(4), (2, 1, 1)), box_centers=np.zeros((1, 3)),
                box_halves=np.ones((1, 3)), cell_m=0.003, margin_m=1e-5, threads=1)  # fmt: skip
    args.update(change)
    with pytest.raises(ValueError, match=match):
        _core._hand_cell_verdicts(**args)


def test_checker_turns_kernel_errors_into_input_errors():
    checker = HandCollisionChecker(load_gripper(), threads=-1)
    with pytest.raises(InputError, match="threads must be >= 0"):
        checker.check(np.eye(4)[None], np.zeros((5, 3)))


def test_table_check_matches_the_lowest_box_corner():
    g = load_gripper()
    checker = HandCollisionChecker(g)
    R = np.eye(3)  # approach along x, binormal up: the palm reaches palm.half[2] below the frame
    low = g.palm.half[2]
    table = TableBox(top_z=0.5, center_xy=(0.0, 0.0))
    above = _pose(R, [0.0, 0.0, 0.5 + low + 0.002])
    below = _pose(R, [0.0, 0.0, 0.5 + low - 0.002])
    verdict = checker.check(np.stack([above, below]), np.zeros((0, 3)), table=table)
    assert list(verdict.table_hit) == [False, True]
    off_table = _pose(R, [1.0, 0.0, 0.45])  # beside a 0.6 m table: no contact
    assert not checker.check(off_table[None], np.zeros((0, 3)), table=table).table_hit[0]


def test_non_finite_poses_are_input_errors():
    checker = HandCollisionChecker(load_gripper())
    T = np.tile(np.eye(4), (3, 1, 1))
    T[1, 0, 3] = np.nan
    with pytest.raises(InputError, match="1 of 3 poses"):
        checker.check(T, np.zeros((5, 3)))
    with pytest.raises(InputError, match=r"\(K, 4, 4\)"):
        checker.check(np.eye(4), np.zeros((5, 3)))


def test_arm_links_against_a_table(arm):
    checker = ArmTableChecker(arm)
    assert any("arm_4" in n for n in checker.link_names) and any("gripper" in n for n in checker.link_names)
    assert not any("torso" in n or "head" in n or "base" in n for n in checker.link_names)
    q = arm.q_prefer
    p_ee = arm.fk(q)[:3, 3]
    far_below = TableBox(top_z=0.1, center_xy=(float(p_ee[0]), float(p_ee[1])))
    assert not checker.collides(q, far_below)
    # A table whose top is 2 cm above the end effector, centred under it, contains the gripper.
    through = TableBox(top_z=float(p_ee[2]) + 0.02, center_xy=(float(p_ee[0]), float(p_ee[1])), thickness=0.1)
    assert checker.collides(q, through)
    flags = checker.collides_many(np.stack([q, q]), through)
    assert flags.tolist() == [True, True]


def test_arm_table_sphere_prefilter_agrees_with_coal_on_every_link(arm):
    """The bounding-sphere skip never hides a contact: same verdicts as coal on all links."""
    import coal
    import pinocchio as pin

    checker = ArmTableChecker(arm)
    model, geom_model = arm.model, checker.geom_model
    data, geom_data = model.createData(), geom_model.createData()
    links = [geom_model.getGeometryId(name) for name in checker.link_names]
    rng = np.random.default_rng(5)
    verdicts = []
    for top_z in (0.3, 0.6, 0.8):
        table = TableBox(top_z, (0.7, 0.0))
        tgeom, ttf = table.geometry()
        for _ in range(40):
            q = arm.random_q(rng)
            pin.forwardKinematics(model, data, q)
            pin.updateGeometryPlacements(model, data, geom_model, geom_data)
            every_link = False
            for i in links:
                M = geom_data.oMg[i]
                tf = coal.Transform3s(M.rotation, M.translation)
                res = coal.CollisionResult()
                every_link |= coal.collide(geom_model.geometryObjects[i].geometry, tf, tgeom, ttf,
                                           coal.CollisionRequest(), res)  # fmt: skip
            assert checker.collides(q, table) == every_link
            verdicts.append(every_link)
    assert 0 < sum(verdicts) < len(verdicts)  # both outcomes were exercised
