"""The paper's tasks as data: which objects, in which order, where the operator aims and drops.

Experiment 1 (``single``): one bottle, grasped and placed in the box five times (the bottle is put
back at its place after each placement, as an experimenter would). Experiment 2 (``multi``): three
bottles grasped in the order #1, #3, #2 (paper section IV.B).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sharedgrasp.geometry import make_pose

# Scenario name -> (object order as target numbers, repetitions of that order).
SCENARIO_ORDER: dict[str, tuple[tuple[int, ...], int]] = {
    "single": ((1,), 5),
    "multi": ((1, 3, 2), 1),
}

GRASP_HEIGHT_FRACTION = 0.45  # a person grasps a bottle on its body, a little below mid-height
DROP_CLEARANCE_M = 0.06  # the held bottle's bottom clears the box rim by this much
# Where in the box each object of a task is dropped, as offsets from the box centre [m]: one
# spot per object along the diagonal, 9.9 cm apart, so bottles land beside each other, not on
# each other (the box is 26 cm inside; the bottles are 6-6.5 cm across).
DROP_SPOTS_M: tuple[tuple[float, float], ...] = ((0.0, 0.0), (-0.07, 0.07), (0.07, -0.07))


@dataclass(frozen=True)
class PickPlace:
    """One pick-and-place of the task: the target, where the operator aims, where it drops."""

    number: int
    name: str
    T_base_grasp: np.ndarray  # the operator's own grasp choice (direct teleoperation)
    T_base_drop: np.ndarray  # end-effector pose over the box at release


def operator_grasp_pose(
    p_base_object: np.ndarray, height_m: float, p_base_shoulder: np.ndarray, R_base_current: np.ndarray
) -> np.ndarray:
    """The grasp a person aims for: horizontal, straight from the robot's shoulder to the object.

    Approach (grasp x) is the horizontal direction from the shoulder to the object's axis, the
    closing axis (grasp y) horizontal, at :data:`GRASP_HEIGHT_FRACTION` of the object's height.
    Of the two symmetric finger assignments, the one closer to the current hand orientation is
    taken (nobody turns the wrist by half a turn for a symmetric gripper).
    """
    approach = np.array([*(p_base_object[:2] - p_base_shoulder[:2]), 0.0])
    approach /= np.linalg.norm(approach)
    up = np.array([0.0, 0.0, 1.0])
    p = np.array([p_base_object[0], p_base_object[1], p_base_object[2] + GRASP_HEIGHT_FRACTION * height_m])
    best = None
    for sign in (1.0, -1.0):
        y = sign * np.cross(up, approach)
        R = np.column_stack([approach, y, np.cross(approach, y)])
        cost = np.trace(R.T @ R_base_current)
        if best is None or cost > best[0]:
            best = (cost, R)
    return make_pose(best[1], p)


def drop_pose(
    p_base_box_center_top: np.ndarray,
    T_base_grasp: np.ndarray,
    p_base_object: np.ndarray,
    spot: int = 0,
) -> np.ndarray:
    """End-effector pose over the box that holds the bottle's bottom just above the rim.

    ``spot`` indexes :data:`DROP_SPOTS_M` (cyclically): each object of a task has its own place.
    """
    grasp_above_bottom = T_base_grasp[2, 3] - p_base_object[2]
    dx, dy = DROP_SPOTS_M[spot % len(DROP_SPOTS_M)]
    p = np.array(
        [
            p_base_box_center_top[0] + dx,
            p_base_box_center_top[1] + dy,
            p_base_box_center_top[2] + grasp_above_bottom + DROP_CLEARANCE_M,
        ]
    )
    return make_pose(T_base_grasp[:3, :3], p)
