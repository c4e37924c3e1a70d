"""Session start-up: perception and grasp selection of the default scene (three bottles, seed 0),
and the re-selection of one object, with the planner's fast path against the tick-by-tick
reference planner of ``tests/test_planning_fast_path.py`` in the same run; the approach check
of one object, the C++ cell check against coal for every box.

Run: python -m pytest benchmarks/bench_planning.py --benchmark-only

Compare ``test_plan_default_scene[fast]`` with ``[reference]`` (the ratio; the machine is shared);
``extra_info`` holds the planner's own split (compensation, candidates, selection [ms]). Against
an earlier commit's planner, ``benchmarks/ab_startup.py`` times both trees alternately.
"""

import sys
from pathlib import Path

import numpy as np
import pytest

from sharedgrasp.config import from_dict
from sharedgrasp.planning import GraspPlanner

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from test_planning_fast_path import ReferencePlanner


@pytest.fixture(scope="module")
def scene():
    """The default run's planner inputs (captured where the session calls the planner)."""
    from sharedgrasp.pipeline import RunConfig, Session

    captured = {}
    original = GraspPlanner.plan

    def plan(self, points_base, colors, **kwargs):
        captured.update(points=points_base, colors=colors, kwargs=kwargs, config=self.config)
        return original(self, points_base, colors, **kwargs)

    GraspPlanner.plan = plan
    try:
        captured["session"] = Session(from_dict(RunConfig, {}), seed=0)
    finally:
        GraspPlanner.plan = original
    return captured


@pytest.mark.parametrize("path", ["fast", "reference"])
def test_plan_default_scene(benchmark, arm, scene, path):
    planner = (GraspPlanner if path == "fast" else ReferencePlanner)(arm, scene["config"])
    plan = benchmark.pedantic(
        planner.plan, args=(scene["points"], scene["colors"]), kwargs=scene["kwargs"], rounds=2, iterations=1
    )
    benchmark.extra_info.update({k: round(v, 1) for k, v in plan.time_ms.items()})
    benchmark.extra_info["C"] = [round(o.C, 6) for o in plan.objects]


@pytest.mark.parametrize("path", ["fast", "reference"])
def test_reselect_one_object(benchmark, arm, scene, path):
    """A fresh frame's compensation, candidates and selection of object 2 (the middle bottle)."""
    session = scene["session"]
    planner = (GraspPlanner if path == "fast" else ReferencePlanner)(arm, scene["config"])
    kwargs = dict(scene["kwargs"])
    fixtures = kwargs.pop("fixtures")
    target = session.plan.objects[1]
    others = [o.obstacle for o in session.plan.objects if o.obstacle is not None]
    planned = benchmark.pedantic(
        planner.replan_object,
        args=(scene["points"], scene["colors"]),
        kwargs=dict(
            number=2,
            p_base_near=np.asarray(target.p_base_object),
            obstacles=[*fixtures, *others],
            **kwargs,
        ),
        rounds=3,
        iterations=1,
    )
    assert planned is not None and planned.target.feasible
    benchmark.extra_info["C"] = round(planned.C, 6)


@pytest.mark.parametrize("path", ["cpp_track", "python_step"])
def test_per_tick_ik_rollout(benchmark, arm, path):
    """500 ticks of the session's per-tick IK towards a target 20 cm and 0.5 rad away: one
    ``NullSpaceIK.track`` call against 500 ``NullSpaceIK.step`` calls (the planner's rollouts)."""
    from sharedgrasp.kinematics.ik import NullSpaceIK

    ik = NullSpaceIK(arm)
    q0 = arm.q_prefer.copy()
    T = arm.fk(q0 + 0.5)
    targets = np.repeat(T[None], 500, axis=0)

    def python_steps():
        q = q0
        for Tk in targets:
            q = ik.step(q, Tk, 0.01)
        return q

    def cpp_track():
        return ik.track(q0, targets, 0.01)[0][-1]

    q = benchmark(cpp_track if path == "cpp_track" else python_steps)
    benchmark.extra_info["position_error_m"] = float(np.linalg.norm(arm.fk(q)[:3, 3] - T[:3, 3]))


@pytest.mark.parametrize("path", ["cells", "coal"])
def test_approach_check_one_object(benchmark, arm, scene, path):
    """The approach check of object 2's side grasps against its neighbours: the C++ cell check
    (coal only for hands within its margin of touching) against coal for every hand's every box.
    Both give the same verdicts (asserted)."""
    import coal

    from sharedgrasp.grasping.collision import HandCollisionChecker
    from sharedgrasp.grasping.gripper import load_gripper

    captured = {}
    original = HandCollisionChecker.check

    def spy(self, T, points, **kwargs):
        captured.setdefault("calls", []).append((np.array(T), np.array(points)))
        return original(self, T, points, **kwargs)

    HandCollisionChecker.check = spy
    try:
        planner = GraspPlanner(arm, scene["config"])
        planner.plan(scene["points"], scene["colors"], **scene["kwargs"])
    finally:
        HandCollisionChecker.check = original
    calls = captured["calls"][3:6]  # object 2 against each of the other clouds
    checker = HandCollisionChecker(load_gripper(), planner.config.candidates.octree_resolution_m)

    def coal_every_box():
        out = []
        req, res, identity = coal.CollisionRequest(), coal.CollisionResult(), coal.Transform3s()
        for T, points in calls:
            octree = coal.makeOctree(points, checker.resolution)
            hit = np.zeros(len(T), dtype=bool)
            for k, T_k in enumerate(T):
                for geom, tf in zip(checker._coal_boxes, checker._box_transforms(T_k), strict=True):
                    res.clear()
                    if coal.collide(geom, tf, octree, identity, req, res):
                        hit[k] = True
                        break
            out.append(hit)
        return out

    def cells():
        return [checker.check(T, points).object_hit for T, points in calls]

    hits = benchmark.pedantic(cells if path == "cells" else coal_every_box, rounds=3, iterations=1)
    reference = cells() if path == "coal" else coal_every_box()
    for a, b in zip(hits, reference, strict=True):
        np.testing.assert_array_equal(a, b)
    benchmark.extra_info.update(
        hands=int(sum(len(T) for T, _ in calls)), hits=int(sum(h.sum() for h in hits))
    )
