"""End-to-end: the simulated operator picks a bottle and places it in the box (direct control)."""

import dataclasses

import numpy as np
import pytest

from sharedgrasp.config import from_dict
from sharedgrasp.errors import ConfigError
from sharedgrasp.kinematics.model import ArmModel
from sharedgrasp.pipeline import RunConfig, Session


@pytest.fixture(scope="module")
def one_pick():
    config = from_dict(
        RunConfig, {"scenario": "single", "condition": "hmd", "repetitions": 1, "max_duration_s": 45.0}
    )
    session = Session(config, seed=0)
    try:
        result = session.run()
        bottle_in_box = session.scene.in_box(session.tasks[0].name)
    finally:
        session.close()
    return result, bottle_in_box


def test_direct_teleoperation_places_the_bottle(one_pick):
    result, bottle_in_box = one_pick
    s = result.summary
    assert s["success"] and bottle_in_box
    assert s["objects_placed"] == s["objects_total"] == 1
    assert 2.0 < s["completion_time_s"] < 45.0
    # the hand went to the bottle (~0.5 m away) and the box and back: at least twice 0.5 m
    assert s["hand_path_m"] > 1.0


def test_trajectory_is_consistent(one_pick):
    result, _ = one_pick
    traj = result.trajectory
    t = traj.column("t_s")
    assert np.all(np.diff(t) > 0)
    arm = ArmModel()
    q = np.column_stack([traj.column(f"q{i}_rad") for i in range(1, 8)])
    # pybullet's joints stay inside the URDF limits (small solver overshoot allowed)
    assert np.all(q >= arm.limits.lower - 1e-3) and np.all(q <= arm.limits.upper + 1e-3)
    # the robot tracks the command: median end-effector error under 1 cm
    err = np.linalg.norm(
        np.column_stack([traj.column(f"ee_desired_{a}_m") - traj.column(f"ee_actual_{a}_m") for a in "xyz"]),
        axis=1,
    )
    assert np.median(err) < 0.01
    # in direct control the desired pose is the mapped hand, every tick
    for a in "xyz":
        np.testing.assert_array_equal(traj.column(f"ee_desired_{a}_m"), traj.column(f"hand_base_{a}_m"))
    # the gripper closed at some point and ended open
    close = traj.column("gripper_close")
    assert close.max() == 1 and close[-1] == 0


def test_same_seed_same_run():
    config = from_dict(
        RunConfig, {"scenario": "single", "condition": "hmd", "repetitions": 1, "max_duration_s": 3.0}
    )
    runs = []
    for _ in range(2):
        session = Session(config, seed=7)
        try:
            runs.append(session.run().trajectory)
        finally:
            session.close()
    for name in ("raw_hand_x_m", "filtered_hand_y_m", "ee_actual_z_m", "q4_rad"):
        np.testing.assert_array_equal(runs[0].column(name), runs[1].column(name))


def test_bad_run_config():
    with pytest.raises(ConfigError, match="scenario"):
        Session(dataclasses.replace(from_dict(RunConfig, {}), scenario="kitchen"), seed=0)
    with pytest.raises(ConfigError, match="valid keys"):
        from_dict(RunConfig, {"scenaro": "single"})


def test_recorded_run_writes_a_playable_view(tmp_path):
    import cv2

    from sharedgrasp.video import RecordConfig, open_view_recorder

    config = from_dict(
        RunConfig, {"scenario": "single", "condition": "lcd", "repetitions": 1, "max_duration_s": 2.0}
    )
    session = Session(config, seed=0)
    try:
        recorder = open_view_recorder(
            session.robot, "lcd", tmp_path / "view.mp4", RecordConfig(fps=10, zed_mode="WVGA")
        )
        session.run(recorder=recorder)
    finally:
        session.close()
    video = cv2.VideoCapture(str(tmp_path / "view.mp4"))
    frames = int(video.get(cv2.CAP_PROP_FRAME_COUNT))
    assert 18 <= frames <= 21  # 2 s at 10 frames per second, rendered at their own rate
    assert int(video.get(cv2.CAP_PROP_FRAME_WIDTH)) == 672  # the LCD view: the left WVGA image


def test_summary_has_per_object_timeline_and_authority(one_pick):
    result, _ = one_pick
    s = result.summary
    assert [r["object"] for r in s["per_object"]] == ["bottle_blue"]
    assert s["per_object"][0]["time_s"] == pytest.approx(s["placements"][0]["t_s"])
    assert 0 < s["per_object"][0]["hand_path_m"] <= s["hand_path_m"]
    assert s["states_timeline"] == []  # direct control never leaves the initial state
    assert set(s["authority_trace"]["alpha"]) == {1.0}


def test_a_placement_counts_whichever_pending_object_it_is():
    """The operator gave up on #1 and placed #3: that is a placement (of bottle_3), and a
    placed object is not counted twice."""
    config = from_dict(RunConfig, {"scenario": "multi", "condition": "hmd", "max_duration_s": 1.0})
    session = Session(config, seed=0)
    try:
        assert [t.name for t in session.tasks] == ["bottle_1", "bottle_3", "bottle_2"]
        monitor = session.monitor
        assert monitor.newly_placed() == []
        T = session.scene.object_pose("bottle_3")
        T[:3, 3] = [*session.scene.box.center_m[:2], session.scene.box.inner_min_m[2] + 0.01]
        session.scene.set_object_pose("bottle_3", T)
        session.scene.settle(1.0)
        assert monitor.newly_placed() == ["bottle_3"]
        monitor.placements = [(1.0, "bottle_3")]
        assert monitor.newly_placed() == []
        assert monitor.pending() == ["bottle_1", "bottle_2"]
    finally:
        session.close()
