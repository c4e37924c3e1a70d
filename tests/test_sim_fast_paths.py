"""Per-tick simulator reads without matrices: the same poses as the matrix path."""

from __future__ import annotations

import numpy as np
import pybullet as p

from sharedgrasp.geometry import pose_from_pos_quat
from sharedgrasp.sim import Scene, World


def test_object_pose_quat_is_object_pose():
    with World() as world:
        scene = Scene.build(world, "multi")
        # Tip one bottle so that its pose is not just a translation.
        oid = next(iter(scene.objects))
        T = scene.object_pose(oid)
        T_tilted = T.copy()
        T_tilted[:3, :3] = pose_from_pos_quat([0, 0, 0], p.getQuaternionFromEuler([0.3, -0.2, 1.1]))[:3, :3]
        scene.set_object_pose(oid, T_tilted)
        world.step_for(0.05)
        for object_id in scene.objects:
            pos, quat = scene.object_pose_quat(object_id)
            expected = scene.object_pose(object_id)
            # pybullet composes the transforms in single precision: agreement to ~3e-8 [m, rad]
            np.testing.assert_allclose(pose_from_pos_quat(pos, quat), expected, rtol=0, atol=1e-6)
