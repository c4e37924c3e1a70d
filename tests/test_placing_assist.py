"""Placing assistance (beyond the paper): the free spot in the box and the controller's release."""

import dataclasses
import itertools

import numpy as np
import pytest
from test_control import DT, grasp_pose, run_reach, straight_path

from sharedgrasp.control.placing import BoxPlacer
from sharedgrasp.control.policies import SigmoidSlerpPolicy
from sharedgrasp.control.shared_control import ControllerConfig, SharedController
from sharedgrasp.errors import InputError
from sharedgrasp.geometry import make_pose, rotation_angle, translate_along_approach
from sharedgrasp.messages import ControlState, GraspPhase, GraspTarget

# A 30 x 30 cm box, floor top at z = 0.52 m, walls up to 0.70 m.
LO, HI = np.array([0.45, -0.55, 0.52]), np.array([0.75, -0.25, 0.70])
R_OBJ, H_OBJ = 0.0325, 0.215
# The hand holds the bottle by its middle, 5 cm above the bottle's centre, axis upright.
T_EE_OBJECT = make_pose(np.eye(3), [0.0, 0.0, -0.05])


def _hand_over(xy, z_bottom):
    """The hand pose that holds the bottle's bottom centre at (xy, z_bottom)."""
    return make_pose(np.eye(3), [xy[0], xy[1], z_bottom + 0.5 * H_OBJ + 0.05])


def _bottom(T_base_ee):
    return (T_base_ee @ T_EE_OBJECT)[:3, 3] - [0.0, 0.0, 0.5 * H_OBJ]


def test_an_empty_box_takes_the_object_where_it_is_down_to_just_above_the_floor():
    placer = BoxPlacer(LO, HI)
    T_hand = _hand_over((0.60, -0.40), 0.76)  # 6 cm above the rim
    T = placer.release_pose(T_hand, T_EE_OBJECT, R_OBJ, H_OBJ)
    np.testing.assert_allclose(_bottom(T), [0.60, -0.40, LO[2] + placer.clearance_m], atol=placer.grid_m)
    np.testing.assert_allclose(T[:3, :3], T_hand[:3, :3])  # orientation kept
    assert T[2, 3] < T_hand[2, 3]


def test_the_next_object_goes_to_the_nearest_free_spot_and_a_full_box_onto_what_is_there():
    placer = BoxPlacer(LO, HI)
    T_hand = _hand_over((0.60, -0.40), 0.76)
    first = _bottom(placer.release_pose(T_hand, T_EE_OBJECT, R_OBJ, H_OBJ))
    second = _bottom(placer.release_pose(T_hand, T_EE_OBJECT, R_OBJ, H_OBJ))
    gap = np.linalg.norm(second[:2] - first[:2]) - 2 * R_OBJ
    assert placer.wall_margin_m <= gap <= placer.wall_margin_m + 2 * placer.grid_m  # nearest, not far off
    assert second[2] == pytest.approx(LO[2] + placer.clearance_m)
    # Fill the floor, then one more: it stands on what it overlaps, released just above its top.
    for _ in range(20):
        placer.release_pose(T_hand, T_EE_OBJECT, R_OBJ, H_OBJ)
        if placer.placed[-1].top_z_m > LO[2] + H_OBJ + 0.02:
            break
    top = placer.placed[-1]
    assert top.top_z_m == pytest.approx(LO[2] + 2 * (placer.clearance_m + H_OBJ))
    inside = [
        np.all(p.xy_m - p.radius_m >= LO[:2]) and np.all(p.xy_m + p.radius_m <= HI[:2]) for p in placer.placed
    ]
    assert all(inside)


def test_not_over_the_box_is_none_and_bad_boxes_are_refused():
    placer = BoxPlacer(LO, HI)
    assert placer.release_pose(_hand_over((0.60, 0.10), 0.76), T_EE_OBJECT, R_OBJ, H_OBJ) is None
    assert placer.placed == []
    with pytest.raises(InputError, match="inner corners"):
        BoxPlacer(HI, LO)
    with pytest.raises(InputError, match="does not fit"):
        BoxPlacer(LO, HI).free_spot((0.6, -0.4), 0.2)


class _Placer:
    def __init__(self, drop_m):
        self.drop_m, self.calls = drop_m, []

    def __call__(self, T_base_ee):
        self.calls.append(T_base_ee.copy())
        if self.drop_m is None:
            return None
        T = T_base_ee.copy()
        T[2, 3] -= self.drop_m
        return T


def _cycle(placer):
    T_g = grasp_pose()
    pre = translate_along_approach(T_g, -0.12)[:3, 3]
    start = pre + np.array([-0.45, -0.05, 0.10])
    path = straight_path(start, pre + [-0.05, 0, 0.0], 0.5, hold_s=6.0)
    path += straight_path(path[-1][:3, 3], path[-1][:3, 3] + [-0.2, -0.3, 0.1], 0.3, hold_s=4.0)
    trigger = np.zeros(len(path), bool)
    k_click = len(path) - 380
    trigger[k_click : k_click + 20] = True  # the operator's release click over the box
    config = dataclasses.replace(ControllerConfig(), assist_placing=True)
    ctl = SharedController(SigmoidSlerpPolicy(), [GraspTarget(1, "bottle", T_g)], config, placer=placer)
    return ctl, run_reach(ctl, path, trigger=trigger)


def test_the_controller_lowers_releases_retreats_and_hands_back():
    placer = _Placer(0.15)
    ctl, outs = _cycle(placer)
    assert len(placer.calls) == 1
    T_release = placer.calls[0].copy()
    T_release[2, 3] -= 0.15
    phases = [o.phase for o in outs if o.state == ControlState.POST_GRASPING and o.phase is not None]
    order = [p for i, p in enumerate(phases) if i == 0 or p != phases[i - 1]]
    assert order == [GraspPhase.LOWERING, GraspPhase.RELEASING, GraspPhase.RETREATING]
    lowering = [o for o in outs if o.phase == GraspPhase.LOWERING]
    releasing = [o for o in outs if o.phase == GraspPhase.RELEASING]
    assert all(o.gripper_close and o.alpha == 0.0 for o in lowering)
    assert not any(o.gripper_close for o in releasing)
    np.testing.assert_allclose(releasing[0].T_base_ee_cmd, T_release, atol=1e-9)  # let go there
    back = next(i for i, o in enumerate(outs) if o.phase == GraspPhase.RETREATING)
    handed = next(o for o in outs[back:] if o.state == ControlState.INITIAL)
    assert handed.reanchor and handed.T_base_ee_cmd[2, 3] == pytest.approx(T_release[2, 3] + 0.08)
    assert ctl.completed == ["bottle"] and ctl.selected is None
    cmds = np.stack([o.T_base_ee_cmd for o in outs])
    assert np.linalg.norm(np.diff(cmds[:, :3, 3], axis=0), axis=1).max() < 0.012
    assert max(rotation_angle(a[:3, :3], b[:3, :3]) for a, b in itertools.pairwise(cmds)) < 0.05


def test_a_release_away_from_the_box_lets_go_where_it_is():
    ctl, outs = _cycle(_Placer(None))
    assert not any(o.phase in (GraspPhase.LOWERING, GraspPhase.RELEASING) for o in outs)
    assert ctl.completed == ["bottle"]
    assert DT == 0.01


def test_the_roomiest_spot_is_the_middle_of_an_empty_box_and_else_of_its_largest_free_space():
    from sharedgrasp.control.placing import PlacedObject

    placer = BoxPlacer(LO, HI)
    spot, gap = placer.roomiest_spot(R_OBJ)
    np.testing.assert_allclose(spot, (LO[:2] + HI[:2]) / 2, atol=placer.grid_m / 2 + 1e-9)
    assert gap == pytest.approx(0.15 - R_OBJ, abs=1e-9)  # 30 cm inside: 15 cm to every wall
    # One object near the corner (LO x, LO y): the largest free space is towards the far corner,
    # on the diagonal, where the gaps to the two far walls and to the object are equal.
    corner = PlacedObject(np.array([0.50, -0.50]), R_OBJ, LO[2] + H_OBJ)
    spot, gap = placer.roomiest_spot(R_OBJ, [corner])
    d = spot - corner.xy_m
    assert d[0] == pytest.approx(d[1], abs=placer.grid_m + 1e-9)
    wall_gap = np.min(np.minimum(HI[:2] - spot, spot - LO[:2])) - R_OBJ
    object_gap = np.linalg.norm(d) - 2 * R_OBJ
    assert gap == pytest.approx(min(wall_gap, object_gap))
    # The grid's best is within a grid step of the continuous optimum along the diagonal.
    s = np.linspace(0, 0.3, 30001)
    pts = corner.xy_m + np.outer(s, [1, 1]) / np.sqrt(2)
    g = np.minimum(np.min(HI[:2] - pts, axis=1) - R_OBJ, s - 2 * R_OBJ)
    assert gap == pytest.approx(g.max(), abs=placer.grid_m)
    # Nothing fits in a box narrower than the object: the best gap is negative.
    narrow = BoxPlacer(LO, [LO[0] + 0.05, HI[1], HI[2]])
    assert narrow.roomiest_spot(R_OBJ)[1] < 0
