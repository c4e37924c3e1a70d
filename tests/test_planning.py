"""Grasp planning across a scene: the approach past the other objects.

Ground truth: the hand's geometry from the robot description (its open pads lie at
+-max_opening/2 across the closing axis) and point clouds placed where the analytic hand is
or is not.
"""

from __future__ import annotations

import numpy as np
import pytest

from sharedgrasp.planning import GraspPlanner


@pytest.fixture(scope="module")
def planner(arm):
    return GraspPlanner(arm)


def grasp_along_x(p) -> np.ndarray:
    """A grasp approaching along base +x, closing along base y."""
    T = np.eye(4)
    T[:3, 3] = p
    return T


def blob(center, radius=0.01, n=300, seed=0) -> np.ndarray:
    return np.random.default_rng(seed).uniform(-radius, radius, (n, 3)) + center


def test_a_neighbour_in_the_hands_way_blocks_the_approach(planner):
    g = planner.generator.gripper
    p_grasp = np.array([0.70, 0.0, 0.90])
    T = grasp_along_x(p_grasp)[None]
    pad_y = 0.5 * g.max_opening + 0.5 * g.finger_thickness  # the open pad's centre
    # Halfway along the approach, where the open pad passes: blocked.
    halfway = p_grasp - [0.5 * planner.config.controller.pregrasp_offset_m, 0.0, 0.0]
    in_the_way = blob(halfway + [0.0, pad_y, 0.0])
    assert not planner._approach_clear(T, in_the_way)[0]
    # The same neighbour 10 cm aside, and nothing at all: clear.
    assert planner._approach_clear(T, in_the_way + [0.0, 0.10, 0.0])[0]
    assert planner._approach_clear(T, np.empty((0, 3)))[0]
    # Between the open pads at the grasp is where the target itself is: not the hand's way.
    assert planner._approach_clear(T, blob(p_grasp, radius=0.5 * g.max_opening - 0.01))[0]


def test_the_check_is_per_grasp(planner):
    g = planner.generator.gripper
    pad_y = 0.5 * g.max_opening + 0.5 * g.finger_thickness
    T = np.stack([grasp_along_x([0.70, y, 0.90]) for y in (0.0, 0.3)])
    clear = planner._approach_clear(T, blob([0.70, pad_y, 0.90]))
    assert clear.tolist() == [False, True]
