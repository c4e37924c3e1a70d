"""Device sample to joint command: the latency a control tick adds behind each input device.

One tick reads the device and runs the teleoperation loop's step: it filters the pose (Kalman),
maps it (eq. 2-3), runs the shared controller (eq. 11-13, Fig. 7), one IK step (eq. 5-7) and the
collision guard: the sample read at the start of a tick is in the joint command at its end. Timed per tick, for each device fed synthetic data
(no pacing to wall time), against the simulated operator in the same run:

- ``keyboard``: a held key through :class:`KeyboardMapping`;
- ``spacemouse``: HID reports parsed by pyspacemouse (a fake HID device) and rate-integrated;
- ``openvr``: pose matrices and controller state from a fake ``IVRSystem``;
- ``simulated``: the simulated operator's read.

And each adapter's read alone, to separate its cost from the control chain's (the simulated
operator's read is in its own benchmark, ``bench_teleop.py``).

Run: ``python -m pytest benchmarks/bench_devices.py --benchmark-only``
"""

from __future__ import annotations

import struct

import numpy as np
import pybullet as p
import pytest

from sharedgrasp.config import from_dict
from sharedgrasp.messages import RobotState
from sharedgrasp.pipeline import RunConfig, Session
from sharedgrasp.teleop.keyboard import KeyboardMapping
from sharedgrasp.teleop.rate_control import RateControlledPose

ROUNDS, ITERATIONS = 20, 50
DT_S = 0.01


@pytest.fixture(scope="module")
def session():
    config = from_dict(RunConfig, {"scenario": "single", "condition": "hmd", "repetitions": 1})
    s = Session(config, seed=0)
    yield s
    s.close()


def _start(session):
    p_hand, q_hand = session.loop.mapper.inverse(session.T_home)
    return p_hand, q_hand, session.loop.mapper.R_base_tracker


class _Keyboard:
    def __init__(self, session):
        self.mapping = KeyboardMapping(RateControlledPose(*_start(session)))

    def read(self, t_s):
        return self.mapping.update(t_s, {ord("w"): p.KEY_IS_DOWN})


class _Hid:
    def __init__(self):
        self.k = 0

    def read(self, size):
        self.k += 1
        return list(bytes([1 + self.k % 2]) + struct.pack("<hhh", 100, -200, 50))

    def open(self):
        pass

    def close(self):
        pass


def _spacemouse(session):
    pyspacemouse = pytest.importorskip("pyspacemouse")
    from sharedgrasp.teleop.spacemouse import SpaceMouseDevice

    spec = pyspacemouse.apply_axis_convention(
        pyspacemouse.get_device_specs()["SpaceNavigator"], pyspacemouse.AxisConvention.HID_Z_UP
    )
    reader = pyspacemouse.SpaceMouseDevice(spec, _Hid())
    return SpaceMouseDevice(reader, *_start(session), n_targets=3)


class _Vr:
    def __init__(self, openvr, T):
        self.T, self.state = T, openvr.VRControllerState_t()

    def getDeviceToAbsoluteTrackingPose(self, origin, predicted_s, poses):
        for r in range(3):
            for c in range(4):
                poses[1].mDeviceToAbsoluteTracking.m[r][c] = self.T[r, c]
        poses[1].bPoseIsValid = True
        return poses

    def getTrackedDeviceIndexForControllerRole(self, role):
        return 1

    def getControllerState(self, index):
        return True, self.state


def _openvr(session):
    openvr = pytest.importorskip("openvr")
    from scipy.spatial.transform import Rotation

    from sharedgrasp.teleop.openvr_device import OpenVrDevice

    p_hand, q_hand, _ = _start(session)
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = Rotation.from_quat(q_hand).as_matrix(), p_hand
    return OpenVrDevice(_Vr(openvr, T), n_targets=3)


DEVICES = {
    "keyboard": _Keyboard,
    "spacemouse": _spacemouse,
    "openvr": _openvr,
    "simulated": lambda session: session.device,
}


def _tick_chain(session, device):
    """One tick from the device read to the joint command: the teleoperation loop's step, the
    robot standing still at home with the gripper open."""
    loop = session.loop
    state = {"t": 0.0}
    robot = RobotState(session.robot.link_pose(session.arm.ee_frame), 0.09, False)
    loop.mapper.anchor(session.T_home, *_start(session)[:2])

    def tick():
        t = state["t"]
        loop.step(t, device.read(t), robot)
        state["t"] = t + DT_S

    return tick


@pytest.mark.parametrize("name", list(DEVICES))
def test_device_sample_to_joint_command(benchmark, session, name):
    tick = _tick_chain(session, DEVICES[name](session))
    benchmark.group = "device sample -> joint command, one tick"
    benchmark.pedantic(tick, rounds=ROUNDS, iterations=ITERATIONS, warmup_rounds=1)


@pytest.mark.parametrize("name", ["keyboard", "spacemouse", "openvr"])
def test_device_read_alone(benchmark, session, name):
    device = DEVICES[name](session)
    t = iter(np.arange(10_000) * DT_S)
    benchmark.group = "device read alone"
    benchmark.pedantic(
        lambda: device.read(float(next(t))), rounds=ROUNDS, iterations=ITERATIONS, warmup_rounds=1
    )
