"""A target pushed aside is looked at again: a fresh Xtion frame, compensation and selection
find it where it now stands, and the robot's grasp moves with it; an object that is gone loses
its assistance with the reason."""

import numpy as np
import pytest

from sharedgrasp.config import from_dict
from sharedgrasp.pipeline import RunConfig, Session


@pytest.fixture(scope="module")
def session():
    config = from_dict(
        RunConfig, {"scenario": "single", "condition": "sc", "repetitions": 1, "max_duration_s": 2.0}
    )
    s = Session(config, seed=0)
    yield s
    s.close()


def test_a_target_pushed_3_cm_is_perceived_and_grasped_where_it_stands(session):
    (object_id,) = session.scene.objects
    target = session.loop.controller.targets[1]
    T_before = target.T_base_grasp.copy()
    pose = session.scene.object_pose(object_id)
    pose[:3, 3] += [0.0, 0.03, 0.0]  # pushed 3 cm to the left
    session.scene.set_object_pose(object_id, pose)
    session.scene.settle(0.3)
    session.monitor.reperceive(target, object_id, 1.0)
    (record,) = session.monitor.reperceptions
    assert record["outcome"] == "grasp selected again", record
    moved = session.loop.controller.targets[1]
    assert moved.feasible and moved.q_pregrasp is not None
    # The new grasp is on the bottle where it stands now: its axis passes within 1 cm of the grasp
    # point (the grasp frame is on the bottle's axis), 3 cm from the old one.
    p_axis = session.scene.object_pose(object_id)[:2, 3]
    assert np.linalg.norm(moved.T_base_grasp[:2, 3] - p_axis) < 0.01
    assert np.linalg.norm(moved.T_base_grasp[:2, 3] - T_before[:2, 3]) > 0.02
    # The collision world holds the object where it is now.
    obstacle = session.motion.world.obstacles[moved.obstacle]
    assert np.linalg.norm(obstacle.T_base_obstacle[:2, 3] - p_axis) < 0.01


def test_an_object_that_is_gone_loses_its_assistance_with_the_reason(session):
    (object_id,) = session.scene.objects
    target = session.loop.controller.targets[1]
    pose = session.scene.object_pose(object_id)
    pose[:3, 3] += [0.0, 0.0, -0.6]  # under the table: nothing to see where it stood
    session.scene.set_object_pose(object_id, pose)
    session.monitor.reperceive(target, object_id, 2.0)
    assert session.monitor.reperceptions[-1]["outcome"] == "not seen near where it stood"
