"""The robot's head follows an OpenVR headset (synthetic poses through a fake IVRSystem).

A session driven by the OpenVR device under HMD turns the head where ``teleop/head.py`` says
(clamped at the joints' limits, at most at their speed limits per tick), the head cameras
(the ZED Mini the view renders from) turn with it, and under LCD the head holds the scene's angle.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sharedgrasp.pipeline import RunConfig, Session
from sharedgrasp.teleop.head import HeadLimits, HeadTracker
from sharedgrasp.teleop.views import view_for_condition
from sharedgrasp.teleop.window import ScaledZed

openvr = pytest.importorskip("openvr", reason="needs pyopenvr: pip install 'sharedgrasp[openvr]'")

from test_input_devices import _FakeVr  # noqa: E402

from sharedgrasp.teleop.openvr_device import OpenVrDevice  # noqa: E402

LIMITS = HeadLimits.from_urdf()


def _hmd_matrix(yaw_rad: float, pitch_rad: float, p_m=(0.0, 1.6, 0.0)) -> np.ndarray:
    """An OpenVR headset pose (tracking space y up, facing -z; the HMD looks along its -z):
    turned left by ``yaw`` about +y, then looking up by ``pitch`` about its turned +x."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("YXZ", [yaw_rad, pitch_rad, 0.0]).as_matrix()
    T[:3, 3] = p_m
    return T


def _session(condition: str, T_tracker_hmd: np.ndarray, duration_s: float) -> tuple[Session, _FakeVr]:
    """A headset-driven session whose hand stays where the mapping is anchored (the arm holds)."""
    made = {}

    def factory(session: Session) -> OpenVrDevice:
        p_hand, q_hand = session.loop.mapper.inverse(session.T_home)
        T_hand = np.eye(4)
        T_hand[:3, :3] = Rotation.from_quat(q_hand).as_matrix()
        T_hand[:3, 3] = p_hand
        made["vr"] = vr = _FakeVr(openvr)  # a still right-hand controller, the scripted headset
        vr.set_pose(vr.index, T_hand)
        vr.set_pose(openvr.k_unTrackedDeviceIndex_Hmd, T_tracker_hmd)
        return OpenVrDevice(made["vr"], n_targets=max(1, len(session.loop.controller.targets)))

    config = RunConfig(scenario="single", condition=condition, max_duration_s=duration_s)
    session = Session(config, seed=3, device=factory, head_follows_headset=True)
    return session, made["vr"]


def _expected(T_tracker_hmd: np.ndarray, session: Session):
    q = Rotation.from_matrix(T_tracker_hmd[:3, :3]).as_quat()
    return HeadTracker(LIMITS, R_base_tracker=session.loop.mapper.R_base_tracker).target(q)


def _gaze_base(pan_rad: float, tilt_rad: float) -> np.ndarray:
    return np.array(
        [math.cos(tilt_rad) * math.cos(pan_rad), math.cos(tilt_rad) * math.sin(pan_rad), math.sin(tilt_rad)]
    )


def _optical_axis(session: Session) -> np.ndarray:
    """Where the view's left camera looks (its optical +z) in the base frame, from a frame the
    operator's window would show (the ZED Mini at a tenth of WVGA)."""
    return view_for_condition("hmd", ScaledZed(session.robot, 0.1)).zed.capture_left().T_base_camera[:3, 2]


@pytest.mark.parametrize(
    ("what", "yaw_rad", "pitch_rad"), [("look left", 0.6, -0.3), ("look down", 0.0, -0.8)]
)
def test_the_head_and_its_cameras_follow_the_headset(what, yaw_rad, pitch_rad):
    T_hmd = _hmd_matrix(yaw_rad, pitch_rad)
    session, _ = _session("hmd", T_hmd, duration_s=1.0)
    try:
        expected = _expected(T_hmd, session)
        assert not expected.clamped
        # the head tracker's geometry: left is +pan, down is -tilt, within a degree of the headset
        assert expected.pan_rad == pytest.approx(yaw_rad, abs=1e-6)
        assert expected.tilt_rad == pytest.approx(pitch_rad, abs=1e-6)
        result = session.run()
        np.testing.assert_allclose(session.robot.head_q(), [expected.pan_rad, expected.tilt_rad], atol=5e-3)
        axis = _optical_axis(session)
        gaze = _gaze_base(expected.pan_rad, expected.tilt_rad)
        assert math.degrees(math.acos(np.clip(axis @ gaze, -1, 1))) < 1.0, what
        head = result.summary["head"]
        assert head["follows_headset"] and head["ticks_commanded"] == 100 and head["ticks_clamped"] == 0
    finally:
        session.close()


def test_a_headset_beyond_the_joint_limits_clamps_the_head_there():
    T_hmd = _hmd_matrix(2.0, -1.3)  # far left and steeply down: past both limits
    session, _ = _session("hmd", T_hmd, duration_s=1.2)
    try:
        expected = _expected(T_hmd, session)
        assert expected.clamped
        assert (expected.pan_rad, expected.tilt_rad) == (LIMITS.pan.upper_rad, LIMITS.tilt.lower_rad)
        result = session.run()
        np.testing.assert_allclose(
            session.robot.head_q(), [LIMITS.pan.upper_rad, LIMITS.tilt.lower_rad], atol=5e-3
        )
        assert result.summary["head"]["ticks_clamped"] == result.summary["head"]["ticks_commanded"]
    finally:
        session.close()


def test_the_head_moves_at_most_its_speed_limit_per_tick():
    T_hmd = _hmd_matrix(1.2, 0.0)
    session, _ = _session("hmd", T_hmd, duration_s=0.1)
    try:
        pan0 = session.robot.head_q()[0]
        session.run()
        trace = session.head_trace
        assert trace.ticks == 10
        # 10 ticks at 3 rad/s: the pan command has gone 0.3 rad of the way, no further
        assert trace.summary()["pan_range_rad"][1] == pytest.approx(pan0 + 10 * 3.0 * session.dt_s, abs=1e-4)
    finally:
        session.close()


def test_under_lcd_the_head_holds_the_scenes_angle():
    session, _ = _session("lcd", _hmd_matrix(0.6, -0.3), duration_s=0.3)
    try:
        start = session.robot.head_q().copy()
        result = session.run()
        assert session.head is None and "head" not in result.summary
        np.testing.assert_allclose(session.robot.head_q(), start, atol=1e-6)
    finally:
        session.close()


def test_the_xtion_sees_an_object_only_while_the_head_looks_at_it():
    session, _ = _session("hmd", _hmd_matrix(0.0, 0.0), duration_s=0.1)
    try:
        from sharedgrasp.sim.xtion import Xtion

        xtion = Xtion.on_robot(session.robot)
        name = next(iter(session.scene.objects))
        p_object = session.scene.object_centroid(name)
        assert xtion.sees(p_object)  # the scene's predefined angle looks at the table
        session.robot.reset_head(LIMITS.pan.upper_rad, LIMITS.tilt.upper_rad)  # far left, up
        assert not xtion.sees(p_object)
    finally:
        session.close()


def test_a_replayed_openvr_session_follows_the_recorded_headset(tmp_path):
    from sharedgrasp.config import to_dict
    from sharedgrasp.experiments.replay_command import replay_session
    from sharedgrasp.sessions import record_from_run, write_session

    session, _ = _session("hmd", _hmd_matrix(0.5, -0.4), duration_s=0.6)
    try:
        result = session.run()
        path = write_session(
            tmp_path / "session.mcap",
            record_from_run(
                result,
                config=to_dict(session.config),
                seed=session.seed,
                control_dt_s=session.dt_s,
                extra={"device": "openvr"},
            ),
        )
    finally:
        session.close()
    _, _, replayed, _, _ = replay_session(path)
    assert result.summary["head"]["ticks_commanded"] == 60
    assert replayed.summary["head"] == result.summary["head"]  # the same head commands: count, clamps, ranges
    # the same session under LCD: the head holds the scene's angle
    _, _, under_lcd, _, _ = replay_session(path, condition="lcd")
    assert "head" not in under_lcd.summary


def test_a_look_at_a_moved_target_waits_until_the_head_faces_it():
    """Under SC with a following head, the scene monitor looks again at a pushed target only
    once the object is in the Xtion's image; the look is then taken at the head's pose."""
    from types import SimpleNamespace

    config = RunConfig(scenario="single", condition="sc", repetitions=1, max_duration_s=1.0)
    session = Session(config, seed=0, head_follows_headset=True)
    try:
        monitor, controller = session.monitor, session.loop.controller
        assert monitor.head_moves
        (object_id,) = session.scene.objects
        controller.selected = controller.targets[1]
        pose = session.scene.object_pose(object_id)
        pose[:3, 3] += [0.0, 0.04, 0.0]  # pushed 4 cm aside
        session.scene.set_object_pose(object_id, pose)
        session.scene.settle(0.3)
        driving = SimpleNamespace(state=SimpleNamespace(value="initial"), phase=None)
        scene_angle = session.robot.head_q().copy()
        session.robot.reset_head(LIMITS.pan.upper_rad, LIMITS.tilt.upper_rad)  # the operator looks away
        monitor.check_knocked_over(1.0, driving)
        assert monitor.reperceptions == []  # not spent on a frame that cannot show it
        assert not controller.targets[1].feasible  # but its old grasp is withdrawn at once
        session.robot.reset_head(*scene_angle)  # ... and looks back at the table
        monitor.check_knocked_over(1.1, driving)
        (record,) = monitor.reperceptions
        assert record["outcome"] == "grasp selected again", record
    finally:
        session.close()
