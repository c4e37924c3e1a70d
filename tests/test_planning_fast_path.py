"""The planner's fast path against its tick-by-tick reference.

The grasp planner checks each ranked grasp by simulating the session's per-tick IK along the way
in, the lift and the carries. The fast path runs those ticks in C++ (``NullSpaceIK.track`` and
``settle``) and checks the approach against each neighbouring object on its own; the reference
below is the earlier implementation, one Python :meth:`NullSpaceIK.step` per tick and one
collision check against all neighbours at once. Ground truth for the kernel is the Python step
itself; for the planner, the reference's plan of the default scene (seed 0).
"""

from __future__ import annotations

import numpy as np
import pytest

from sharedgrasp import planning
from sharedgrasp.config import from_dict
from sharedgrasp.errors import SharedGraspError
from sharedgrasp.geometry import poses_within
from sharedgrasp.kinematics.ik import NullSpaceIK
from sharedgrasp.planning import GraspPlanner


class ReferencePlanner(GraspPlanner):
    """The planner with the tick-by-tick Python rollouts and the joint neighbour check."""

    def _approach_clear(self, T_grasp, others_base):
        if not isinstance(others_base, np.ndarray):
            others_base = np.concatenate(others_base) if len(others_base) else np.empty((0, 3))
        return super()._approach_clear(T_grasp, others_base)

    def _way_in_and_lift(self, q_pre, T_grasp, q_grasp, carries, world, obstacle):
        c = self.config.controller
        dt = 0.01
        T_lift = T_grasp.copy()
        T_lift[2, 3] += c.lift_height_m

        def within(q, T):
            return poses_within(self.arm.fk(q), T, c.reach_tolerance_m, c.reach_tolerance_rad)

        self.tracker.set_preferred_posture(q_grasp)
        world.disable(obstacle)
        try:
            q = q_pre
            for k, T in enumerate(self._segment_poses(self.arm.fk(q_pre), T_grasp, dt)):
                q = self.tracker.step(q, T, dt)
                if k % 5 == 0 and world.in_collision(q):
                    return self._reject("approach_collision")
            for _ in range(int(c.reach_timeout_s / dt)):
                if within(q, T_grasp):
                    break
                q = self.tracker.step(q, T_grasp, dt)
            if not within(q, T_grasp):
                return self._reject("approach_tracking")
            world.enable_all()
            world.attach(obstacle, q)
            z_clear = T_grasp[2, 3] + world.clearance_m + 0.01
            for k, T in enumerate(self._segment_poses(T_grasp, T_lift, dt)):
                q = self.tracker.step(q, T, dt)
                if not within(q, T):
                    return self._reject("lift_tracking")
                if k % 5 == 4 and T[2, 3] > z_clear and world.in_collision(q):
                    return self._reject("lift_collision")
            self.tracker.set_preferred_posture(None)
            for offset in carries:
                T_place = T_grasp.copy()
                T_place[:3, 3] += offset
                q_carry = q
                for T in self._segment_poses(T_lift, T_place, dt):
                    q_carry = self.tracker.step(q_carry, T, dt)
                    if not within(q_carry, T):
                        return self._reject("carry_tracking")
            return True
        finally:
            self.tracker.set_preferred_posture(None)
            world.detach_all()
            world.enable_all()


@pytest.fixture(scope="module")
def default_scene_plan():
    """The plan of the default run (seed 0) and the planner's inputs, captured at the call."""
    from sharedgrasp.pipeline import RunConfig, Session

    captured = {}
    original = GraspPlanner.plan

    def plan(self, points_base, colors, **kwargs):
        result = original(self, points_base, colors, **kwargs)
        captured.update(points=points_base, colors=colors, kwargs=kwargs, config=self.config, plan=result)
        return result

    GraspPlanner.plan = plan
    try:
        Session(from_dict(RunConfig, {}), seed=0)
    finally:
        GraspPlanner.plan = original
    return captured


def test_the_default_scene_plans_the_same_grasps_as_the_reference(arm, default_scene_plan):
    fast = default_scene_plan["plan"]
    reference = ReferencePlanner(arm, default_scene_plan["config"]).plan(
        default_scene_plan["points"], default_scene_plan["colors"], **default_scene_plan["kwargs"]
    )
    assert len(fast.objects) == len(reference.objects) == 3
    for a, b in zip(fast.objects, reference.objects, strict=True):
        assert (a.target.number, a.template, a.candidates) == (b.target.number, b.template, b.candidates)
        assert a.counts == b.counts  # every rejection, for the same reason
        assert a.target.feasible and b.target.feasible
        np.testing.assert_allclose(a.C, b.C, rtol=0, atol=1e-12)
        for name in ("T_base_grasp", "q_grasp", "q_pregrasp"):
            np.testing.assert_allclose(getattr(a.target, name), getattr(b.target, name), rtol=0, atol=1e-9)
        assert (a.target.q_grasp_flipped is None) == (b.target.q_grasp_flipped is None)
        assert len(a.target.fallbacks) == len(b.target.fallbacks)
        for fa, fb in zip(a.target.fallbacks, b.target.fallbacks, strict=True):
            np.testing.assert_allclose(fa.T_base_grasp, fb.T_base_grasp, rtol=0, atol=1e-9)
            np.testing.assert_allclose(fa.q_pregrasp, fb.q_pregrasp, rtol=0, atol=1e-9)


def test_segment_poses_as_one_array_equal_the_per_tick_ones(arm):
    planner = GraspPlanner.__new__(GraspPlanner)  # only the controller config is read
    planner.config = planning.PlannerConfig()
    rng = np.random.default_rng(3)
    for _ in range(5):
        T_a, T_b = arm.fk(arm.random_q(rng)), arm.fk(arm.random_q(rng))
        ticks = np.stack(list(planner._segment_poses(T_a, T_b, 0.01)))
        np.testing.assert_allclose(planner._segment_pose_batch(T_a, T_b, 0.01), ticks, rtol=0, atol=1e-12)
    same = arm.fk(arm.q_prefer)
    lifted = same.copy()
    lifted[2, 3] += 0.1
    np.testing.assert_allclose(
        planner._segment_pose_batch(same, lifted, 0.01),
        np.stack(list(planner._segment_poses(same, lifted, 0.01))),
        rtol=0,
        atol=1e-12,
    )


def _random_segments(arm, rng, n):
    """(q0, targets (120, 4, 4), preferred posture) triples: two far targets, 60 ticks each."""
    for trial in range(n):
        q0 = arm.random_q(rng, margin=0.05)
        T1, T2 = arm.fk(arm.random_q(rng)), arm.fk(arm.random_q(rng))
        targets = np.stack([T1] * 60 + [T2] * 60)
        yield q0, targets, arm.random_q(rng) if trial % 3 else None


def test_track_is_the_python_step_tick_by_tick(arm):
    """Each tick of the C++ rollout against the Python step from the same command.

    The two agree to rounding, except where the secondary (orientation or posture) step has a
    rounding-level component towards a joint already at its step bound: the Python step then
    drops the whole secondary step (its scale beta is 0 by the sign of that noise), the C++ one
    may not. Such a tick differs only in what the position task leaves free: the end effector's
    position moves the same to first order (J_p dq equal).
    """
    ik = NullSpaceIK(arm)
    rng = np.random.default_rng(11)
    ticks = exact = 0
    for q0, targets, prefer in _random_segments(arm, rng, 12):
        ik.set_preferred_posture(prefer)
        q = q0
        Q, first_off = ik.track(q0, targets, 0.01)
        assert Q.shape == (len(targets), 7) and first_off == -1
        for k, T in enumerate(targets):
            q_py = ik.step(q, T, 0.01)
            q_cpp = ik.track(q, T[None], 0.01)[0][0]
            ticks += 1
            if np.abs(q_cpp - q_py).max() <= 1e-9:
                exact += 1
            else:
                J_p = arm.jacobian(q)[:3]
                assert np.abs(J_p @ (q_cpp - q_py)).max() <= 1e-6, (k, q_cpp - q_py)
            # The rollout is the one-tick kernel applied to its own previous command.
            assert np.array_equal(Q[k], q_cpp)
            q = Q[k]
            assert np.all(Q[k] >= arm.limits.lower) and np.all(Q[k] <= arm.limits.upper)
            step = np.abs(Q[k] - (Q[k - 1] if k else q0))
            assert np.all(step <= ik.step_bound(0.01) + 1e-12)
    assert exact >= 0.95 * ticks, (exact, ticks)


def test_settle_and_the_tolerance_stop(arm):
    ik = NullSpaceIK(arm)
    q0 = arm.q_prefer.copy()
    T = arm.fk(q0 + 0.05)
    tol = (1e-3, np.radians(0.5))
    q, reached = ik.settle(q0, T, 0.01, 300, tol)
    assert reached and poses_within(arm.fk(q), T, *tol)
    # Already there: no tick at all.
    q_same, reached = ik.settle(q, T, 0.01, 300, tol)
    assert reached and np.array_equal(q_same, q)
    # The same ticks, one Python step at a time.
    q_py = q0
    for _ in range(300):
        if poses_within(arm.fk(q_py), T, *tol):
            break
        q_py = ik.step(q_py, T, 0.01)
    np.testing.assert_allclose(q, q_py, rtol=0, atol=1e-9)
    # A jump of 20 cm in one tick cannot be followed: stopped at the first tick.
    far = T.copy()
    far[0, 3] += 0.2
    Q, first_off = ik.track(q0, np.stack([far, far, far]), 0.01, tolerance=tol)
    assert first_off == 0 and len(Q) == 1


def test_bad_input_is_a_clear_error(arm):
    ik = NullSpaceIK(arm)
    T = arm.fk(arm.q_prefer)[None]
    with pytest.raises(SharedGraspError, match="shape"):
        ik.track(arm.q_prefer, T[0], 0.01)
    with pytest.raises(SharedGraspError, match="q0"):
        ik.track(np.full(7, np.nan), T, 0.01)
    with pytest.raises(SharedGraspError, match="outside its limits"):
        ik.track(arm.limits.upper + 0.5, T, 0.01)
    bad = T.copy()
    bad[0, :3, :3] *= 2.0
    with pytest.raises(SharedGraspError, match="rigid"):
        ik.track(arm.q_prefer, bad, 0.01)
    with pytest.raises(SharedGraspError, match="tol"):
        ik.track(arm.q_prefer, T, 0.01, tolerance=(0.0, 0.1))
    with pytest.raises(SharedGraspError, match="dt"):
        ik.track(arm.q_prefer, T, -1.0)
    with pytest.raises(SharedGraspError, match="max_ticks"):
        ik.settle(arm.q_prefer, T[0], 0.01, -1, (1e-3, 1e-2))


def test_the_hand_check_prefilters_keep_coals_verdict():
    """The hand check (bounding-box and per-box ball pre-filters) against coal on every box."""
    import coal
    from scipy.spatial.transform import Rotation

    from sharedgrasp.grasping.collision import HandCollisionChecker
    from sharedgrasp.grasping.gripper import load_gripper

    checker = HandCollisionChecker(load_gripper(), 0.003)
    rng = np.random.default_rng(5)
    # A bottle-sized cylinder shell of points and hands all round it, some in it, some clear.
    angle = rng.uniform(0.0, 2.0 * np.pi, 4000)
    cloud = np.column_stack([0.7 + 0.035 * np.cos(angle), 0.035 * np.sin(angle), rng.uniform(0.5, 0.7, 4000)])
    T = np.tile(np.eye(4), (600, 1, 1))
    T[:, :3, :3] = Rotation.random(600, random_state=6).as_matrix()
    T[:, :3, 3] = [0.7, 0.0, 0.6] + rng.uniform(-0.2, 0.2, (600, 3))
    verdict = checker.check(T, cloud).object_hit
    octree = coal.makeOctree(cloud, 0.003)
    req, res = coal.CollisionRequest(), coal.CollisionResult()
    expected = np.zeros(len(T), dtype=bool)
    for k, Tk in enumerate(T):
        for geom, tf in zip(checker._coal_boxes, checker._box_transforms(Tk), strict=True):
            res.clear()
            if coal.collide(geom, tf, octree, coal.Transform3s(), req, res):
                expected[k] = True
                break
    assert 50 < expected.sum() < 550  # both verdicts occur
    assert np.array_equal(verdict, expected)
