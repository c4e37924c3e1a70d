"""End-to-end shared control (SC): perception, grasp selection, assistance, robot grasp, hand-back."""

import logging
from contextlib import contextmanager
from types import SimpleNamespace

import numpy as np
import pytest

from sharedgrasp.box_contents import columns_obstacle
from sharedgrasp.config import from_dict
from sharedgrasp.kinematics.model import ArmModel
from sharedgrasp.pipeline import RunConfig, Session


@pytest.fixture(scope="module")
def sc_run():
    config = from_dict(RunConfig, {"scenario": "multi", "condition": "sc", "max_duration_s": 75.0})
    session = Session(config, seed=0)
    carried = []  # per tick: the controller's state and what the collision world carries
    looks = []  # per kept look into the box: the model and the tops of the bottles standing in it
    replace = session.monitor._replace_box_contents

    def look(columns):
        kept = replace(columns)
        seen = columns_obstacle(columns, session.monitor._box)
        scene = session.scene
        tops = [
            scene.object_pose(oid)[:3, 3] + [0.0, 0.0, scene.objects[oid].model.profile.height_m]
            for oid in scene.objects
            if scene.in_box(oid) and scene.object_tilt_deg(oid) < 5.0
        ]
        if kept:
            looks.append((seen, tops))
        return kept

    session.monitor._replace_box_contents = look

    def each_tick(t_s, placed, total):
        carried.append((session.loop.controller.state.value, session.collision_world.carried))

    try:
        result = session.run(progress=each_tick)
        first = session.tasks[0].name
        state = {
            "first_in_box": session.scene.in_box(first),
            "plan": session.plan,
            "scene": session.scene,
            "carried": carried,
            "looks": looks,
        }
        truth = {
            oid: session.scene.objects[oid].T_base_object_initial[:3, 3] for oid in session.scene.objects
        }
    finally:
        session.close()
    return result, state, truth


def test_perception_finds_the_three_bottles_with_feasible_grasps(sc_run):
    _, state, truth = sc_run
    plan = state["plan"]
    assert [o.template for o in plan.objects] == ["bottle_red", "bottle_green", "bottle_blue"]
    for o, p_true in zip(plan.objects, truth.values(), strict=True):
        assert o.target.feasible and o.C > 0
        assert np.linalg.norm(o.p_base_object[:2] - p_true[:2]) < 0.01  # axis within 1 cm


def test_the_robot_grasps_and_hands_back(sc_run):
    result, state, _ = sc_run
    states = list(result.trajectory.column("state"))
    order = [s for i, s in enumerate(states) if i == 0 or s != states[i - 1]]
    assert order[:4] == ["initial", "assistance", "grasping", "post_grasping"]
    assert state["first_in_box"]


def test_the_default_run_places_every_bottle_without_knocking_any_over(sc_run):
    result, _, _ = sc_run
    assert result.summary["success"] and result.summary["objects_placed"] == 3
    assert not [e for e in result.events if "knocked over" in e.text]
    assert [row["object"] for row in result.summary["per_object"]] == ["bottle_1", "bottle_3", "bottle_2"]


def test_the_collision_world_carries_the_grasped_bottle_exactly_while_the_operator_carries_it(sc_run):
    """From the lift's end (post_grasping) to the release the bottle moves with the hand in the
    collision world, so the guard keeps it off the rim and the other bottles; let go, it leaves."""
    _, state, _ = sc_run
    ticks = state["carried"]
    carrying = [c is not None for _, c in ticks]
    assert any(carrying)
    assert all((s == "post_grasping") == held for (s, _), held in zip(ticks, carrying, strict=True))
    carried_names = {c for _, c in ticks if c is not None}
    assert carried_names == {"object_1", "object_2", "object_3"}  # each bottle, once carried


def test_the_robot_looks_into_the_box_and_models_the_placed_bottles_tops(sc_run):
    """After a placement, once the hand is away (the arm hiding part of the box or none), the
    head's stereo depth models what stands in the box: the model reaches each upright bottle's top
    (within a centimetre, a cell's noise and quantile), and the world holds it as ``in_box``."""
    import coal

    result, state, _ = sc_run
    assert state["looks"] and all(r["kept"] for r in result.summary["box_looks"] if r["outcome"] == "kept")
    # Never while the robot moves on its own (a model appearing under a planned motion).
    t, states = result.trajectory.column("t_s"), result.trajectory.column("state")
    for look in result.summary["box_looks"]:
        assert states[int(np.argmin(np.abs(t - look["t_s"])))] != "grasping"
    seen, tops = state["looks"][-1]
    assert seen is not None and tops
    for top in tops:
        T = coal.Transform3s()
        T.setTranslation(top + [0.0, 0.0, 0.03])
        gap = coal.distance(seen.geometry, coal.Transform3s(), coal.Sphere(0.002), T,
                            coal.DistanceRequest(), coal.DistanceResult())  # fmt: skip
        assert 0.03 - 0.002 - 0.012 < gap < 0.03 - 0.002 + 0.01


def test_invariants_over_the_whole_run(sc_run):
    result, _, _ = sc_run
    traj = result.trajectory
    alpha = traj.column("alpha")
    finite = alpha[np.isfinite(alpha)]
    assert np.all((finite >= 0) & (finite <= 1))
    p = np.column_stack([traj.column(f"ee_desired_{a}_m") for a in "xyz"])
    q = np.column_stack([traj.column(f"ee_desired_q{a}") for a in "xyzw"])
    # The commanded pose never jumps: per 10 ms tick at most 2.5 cm (a 2.5 m/s hand, above
    # the ~1.3 m/s peak of natural reaches) and 0.1 rad, including every state change but the
    # start of a planned joint motion, where the command becomes the arm's own commanded pose (the
    # IK may have lagged the blend); the joints themselves never jump (below).
    # A release with the arm held off the command re-anchors the command onto the arm: that
    # tick's command lands on the arm's pose instead.
    t = traj.column("t_s")
    starts = [k["t_s"] for k in result.summary["takeovers"] if k["ok"] and k["method"] != "interpolated"]
    reanchored = [
        e["t_s"] for e in result.summary["states_timeline"] if "re-anchored where the arm is" in e["reason"]
    ]
    ok = np.ones(len(t) - 1, dtype=bool)
    for t0 in [*starts, *reanchored]:
        ok &= np.abs(t[1:] - (t0 + 0.01)) > 0.006
    assert np.linalg.norm(np.diff(p, axis=0), axis=1)[ok].max() < 0.025
    p_arm = np.column_stack([traj.column(f"ee_actual_{a}_m") for a in "xyz"])
    for t0 in reanchored:
        k = int(np.argmin(np.abs(t - (t0 + 0.01))))
        assert np.linalg.norm(p[k] - p_arm[k - 1]) < 0.01  # onto the arm, where it was held
    dots = np.abs(np.sum(q[1:] * q[:-1], axis=1)).clip(max=1.0)
    assert (2 * np.arccos(dots))[ok].max() < 0.1
    # Measured joints: the IK commands stay inside the limits (tests/test_ik.py); pybullet's
    # position servos may overshoot a little under the grasp's contact loads, never by 0.02 rad.
    arm = ArmModel()
    joints = np.column_stack([traj.column(f"q{i}_rad") for i in range(1, 8)])
    assert np.all(joints >= arm.limits.lower - 0.02) and np.all(joints <= arm.limits.upper + 0.02)
    # ... and, during the robot's automatic motions, move no faster than their velocity limits
    # (with 10 % for the servos' overshoot).
    speed = np.abs(np.diff(joints, axis=0)) / np.diff(t)[:, None]
    automatic = np.asarray(traj.column("state")[1:]) == "grasping"
    assert automatic.any() and np.all(speed[automatic] <= 1.1 * np.asarray(arm.model.velocityLimit))
    # The robot's automatic motions kept their clearance to everything but the target.
    for takeover in result.summary["takeovers"]:
        if takeover["ok"] and takeover["method"] != "interpolated":
            assert takeover["min_clearance_m"] > 0.0
    assert not [d for d in result.summary["disturbances"] if d["by"] == "robot"]


def test_a_target_knocked_over_during_the_approach_loses_its_grasp():
    """Knock bottle #1 over while the operator approaches it: assistance ends, a message says why,
    and the operator keeps (direct) control; nothing crashes."""
    config = from_dict(
        RunConfig, {"scenario": "single", "condition": "sc", "repetitions": 1, "max_duration_s": 4.0}
    )
    session = Session(config, seed=0)
    operator = session.device

    class KnockingOperator:
        done = False

        def read(self, t_s):
            if 1.5 <= t_s < 1.51:  # the experimenter's elbow
                oid = session.tasks[0].name
                T = session.scene.object_pose(oid)
                T_fallen = T.copy()
                T_fallen[:3, :3] = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]) @ T[:3, :3]
                T_fallen[2, 3] += 0.04
                session.scene.set_object_pose(oid, T_fallen)
            return operator.read(t_s)

        def close(self):
            operator.close()

    session.device = KnockingOperator()
    try:
        result = session.run()
    finally:
        session.close()
    texts = [e.text for e in result.events]
    assert any("knocked over" in t for t in texts), texts
    assert not session.loop.controller.targets[1].feasible
    states = list(result.trajectory.column("state"))
    assert "grasping" not in states[160:]  # no automatic grasp of a fallen bottle


def test_an_upright_bottle_pushed_aside_is_looked_at_again_and_keeps_a_grasp(caplog):
    """Slide bottle #1 5 cm sideways, upright, while the operator approaches it: the grasp is
    declared stale, the bottle is perceived again where it now stands (a fresh Xtion frame,
    compensation, selection) and gets a grasp there, so the assistance stays available."""
    caplog.set_level(logging.INFO, logger="sharedgrasp")
    config = from_dict(
        RunConfig, {"scenario": "single", "condition": "sc", "repetitions": 1, "max_duration_s": 2.0}
    )
    session = Session(config, seed=0)
    operator = session.device
    shift = np.array([0.0, 0.05, 0.0])
    before = session.loop.controller.targets[1].T_base_grasp.copy()

    class PushingOperator:
        done = False

        def read(self, t_s):
            if 1.5 <= t_s < 1.51:
                oid = session.tasks[0].name
                T = session.scene.object_pose(oid)
                T[:3, 3] += shift
                session.scene.set_object_pose(oid, T)
            return operator.read(t_s)

        def close(self):
            operator.close()

    session.device = PushingOperator()
    try:
        session.run()
        p_axis = session.scene.object_pose(session.tasks[0].name)[:2, 3]
    finally:
        session.close()
    assert "moved 5.0 cm" in caplog.text and "grasp selected again" in caplog.text
    after = session.loop.controller.targets[1]
    assert after.feasible and after.q_pregrasp is not None
    assert np.linalg.norm(after.T_base_grasp[:2, 3] - p_axis) < 0.01  # on the bottle where it stands
    assert np.linalg.norm(after.T_base_grasp[:2, 3] - before[:2, 3]) > 0.03
    assert np.allclose(session.arm.fk(after.q_grasp)[:3, 3], after.T_base_grasp[:3, 3], atol=1e-3)


@contextmanager
def short_session(scenario: str, condition: str):
    """A built session (perception and plan under SC) that is not run."""
    config = from_dict(RunConfig, {"scenario": scenario, "condition": condition, "max_duration_s": 1.0})
    session = Session(config, seed=0)
    try:
        yield session
    finally:
        session.close()


def control_output(state: str, alpha: float = 1.0) -> SimpleNamespace:
    """What the session's monitors read of a controller output."""
    return SimpleNamespace(state=SimpleNamespace(value=state), alpha=alpha, gripper_close=False)


def lying(T_upright: np.ndarray, offset_m=(0.0, 0.0, 0.0)) -> np.ndarray:
    """The pose of a bottle fallen over along +x, shifted by ``offset_m``."""
    T = T_upright.copy()
    T[:3, :3] = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
    T[:3, 3] += offset_m
    return T


def test_a_bottle_put_back_for_the_next_pick_is_back_in_the_robots_collision_world():
    """Experiment 1: carried into the box the bottle leaves the collision world; put back by the
    experimenter it must be there again, at its first perceived pose, with its first target."""
    with short_session("single", "sc") as session:
        ((number, object_id),) = session.monitor.object_of_target.items()
        first = next(o for o in session.plan.objects if o.target.number == number)
        world = session.motion.world
        assert first.obstacle.name in world.obstacles
        world.remove_obstacle(first.obstacle.name)  # carried into the box
        session.loop.controller.invalidate_target(number, "knocked over")
        session.monitor.planned_xy[object_id] = session.monitor.planned_xy[object_id] + 0.05
        session.monitor.put_back(object_id)
        assert world.obstacles[first.obstacle.name] is first.obstacle
        assert session.loop.controller.targets[number] is first.target and first.target.feasible
        assert np.allclose(session.monitor.planned_xy[object_id], session.scene.object_pose(object_id)[:2, 3])


def test_a_bottle_picked_again_is_watched_for_disturbances_once_put_back():
    """Placed once of five times, experiment 1's bottle is still watched: a push is reported."""
    with short_session("single", "sc") as session:
        object_id = session.tasks[0].name
        placements = [(10.0, object_id)]
        out = control_output("grasping", alpha=0.0)
        monitor = session.monitor
        monitor.placements = placements
        monitor.released_at = {object_id: 0.0}  # put back long ago
        monitor.watch_disturbances(20.0, out)
        T = session.scene.object_pose(object_id)
        T[0, 3] += 0.03
        session.scene.set_object_pose(object_id, T)
        monitor.watch_disturbances(20.1, out)
        (event,) = monitor.disturbances.events
        assert event["object"] == object_id and event["by"] == "robot" and event["moved_m"] > 0.025


def test_a_fallen_bottle_of_experiment_1_fails_its_pick_and_is_put_back_for_the_next():
    out = control_output("initial")
    with short_session("single", "hmd") as session:
        object_id = session.tasks[0].name
        home = session.scene.object_pose(object_id)
        monitor = session.monitor
        monitor.home_poses = {object_id: home.copy()}
        # Upright and still: nothing happens.
        monitor.put_back_fallen(1.0, out)
        assert session.monitor.failed_picks == [] and len(session.monitor.pending()) == 5
        # Lying on the table beside its place, at rest.
        session.scene.set_object_pose(object_id, lying(home, (0.15, 0.0, 0.04)))
        monitor.put_back_fallen(2.0, out)
        (pick,) = session.monitor.failed_picks
        assert pick["object"] == object_id and "knocked over" in pick["reason"]
        assert len(session.monitor.pending()) == 4  # one grasp spent
        # The operator goes home, the pick's last goal, before the next pick.
        goals = session.device.goals
        assert goals[session.device.goal_index].label == "home"
        assert goals[session.device.goal_index + 1].select is not None
        # The arm far from the bottle's place but moving (on its way home): not yet.
        assert not session.scene.near_robot(object_id, 0.15)
        session.loop.q_cmd_rad = session.loop.q_cmd_rad + 0.02
        monitor.put_back_fallen(2.1, out)
        assert not np.allclose(session.scene.object_pose(object_id), home, atol=1e-6)
        # Still at the next look: stood back up, once.
        monitor.put_back_fallen(2.2, out)
        assert np.allclose(session.scene.object_pose(object_id), home, atol=1e-6)
        monitor.put_back_fallen(2.3, out)
        assert len(session.monitor.failed_picks) == 1
    # In experiment 2 (each bottle once) a fallen bottle stays where it fell.
    with short_session("multi", "hmd") as session:
        object_id = session.tasks[0].name
        home = session.scene.object_pose(object_id)
        session.scene.set_object_pose(object_id, lying(home))
        session.monitor.home_poses = {object_id: home}
        session.monitor.put_back_fallen(2.0, out)
        assert session.monitor.failed_picks == []
        assert np.allclose(session.scene.object_pose(object_id), lying(home))


def test_an_object_let_go_over_the_box_and_not_placed_after_is_reported_as_fallen_out():
    with short_session("multi", "hmd") as session:
        # The gripper opening at home with a bottle in it: not over the box, not noted.
        name = session.tasks[0].name
        T = session.scene.object_pose(name)
        p_ee = session.robot.link_pose(session.arm.ee_frame)[:3, 3]
        T[:3, 3] = p_ee - (session.scene.object_centroid(name) - T[:3, 3])
        session.scene.set_object_pose(name, T)
        session.monitor.note_release(1.0)
        assert session.monitor.releases_over_box == []
        session.monitor.releases_over_box = [(1.0, "bottle_1"), (2.0, "bottle_2")]
        session.monitor.placements = [(1.5, "bottle_1")]
        assert session.monitor.fell_out_of_box() == [{"t_s": 2.0, "object": "bottle_2"}]
        session.monitor.placements = [(0.5, "bottle_1"), (2.5, "bottle_2")]
        assert session.monitor.fell_out_of_box() == [{"t_s": 1.0, "object": "bottle_1"}]
