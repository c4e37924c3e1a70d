"""MotionMapper: eq. (2)-(3) against hand computations, re-anchoring, the inverse."""

import itertools

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sharedgrasp.config import from_dict
from sharedgrasp.errors import ConfigError, InputError
from sharedgrasp.messages import DeviceSample, FilterStatus
from sharedgrasp.teleop.filter import KalmanPoseFilter
from sharedgrasp.teleop.mapping import FilteredHandMapper, MappingConfig, MotionMapper


def pose(rot: Rotation, p) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = rot.as_matrix()
    T[:3, 3] = p
    return T


def random_rot(rng) -> Rotation:
    return Rotation.from_quat(rng.normal(size=4))


def test_identity_calibration_is_eq_2_and_3_as_printed(rng):
    m = MotionMapper(np.eye(3))
    T_e0 = pose(random_rot(rng), [0.55, -0.2, 0.75])
    p_h0 = np.array([0.1, 1.0, -0.3])
    m.anchor(T_e0, p_h0)
    for _ in range(20):
        p_h, R_h = p_h0 + rng.normal(scale=0.2, size=3), random_rot(rng)
        T = m.map(p_h, R_h.as_quat())
        # eq. (2): p_e,d,k = p_e,0 + (p_hand,k - p_hand,0)
        assert np.allclose(
            T[:3, 3], [0.55 + p_h[0] - 0.1, -0.2 + p_h[1] - 1.0, 0.75 + p_h[2] + 0.3], atol=1e-12
        )
        # eq. (3) with R_htc^b = I: absolute orientation of the hand
        assert np.allclose(T[:3, :3], R_h.as_matrix(), atol=1e-12)
        assert np.allclose(T[3], [0, 0, 0, 1])


def test_calibrated_mapping_rotates_displacement_and_orientation():
    # The default calibration: OpenVR y up -> base z up, OpenVR -z (facing) -> base +x.
    m = MotionMapper.from_config(MappingConfig())
    R_bt = m.R_base_tracker
    assert np.allclose(R_bt @ [0, 1, 0], [0, 0, 1])
    assert np.allclose(R_bt @ [0, 0, -1], [1, 0, 0])
    assert np.allclose(R_bt @ [1, 0, 0], [0, -1, 0])  # operator's right = robot's -y (right)
    m.anchor(pose(Rotation.identity(), [0.5, 0.0, 0.8]), [0.0, 1.0, 0.0])
    # Hand 10 cm forward (tracker -z) and 5 cm up (tracker +y) -> base +x 10 cm, +z 5 cm.
    q_hand = Rotation.from_euler("y", 90, degrees=True).as_quat()  # about tracker up = base z
    T = m.map([0.0, 1.05, -0.10], q_hand)
    assert np.allclose(T[:3, 3], [0.6, 0.0, 0.85], atol=1e-12)
    expected_R = R_bt @ Rotation.from_quat(q_hand).as_matrix()  # eq. (3)
    assert np.allclose(T[:3, :3], expected_R, atol=1e-12)
    # A rotation about the tracker's vertical is, seen in the base frame, one about base z.
    assert np.allclose(T[:3, :3] @ R_bt.T @ [0, 0, 1], [0, 0, 1], atol=1e-12)


def test_reanchoring_gives_no_jump(rng):
    m = MotionMapper.from_config(MappingConfig())
    m.anchor(pose(Rotation.identity(), [0.5, 0.0, 0.8]), [0.0, 1.0, 0.0])
    p_h, q_h = np.array([0.05, 1.1, -0.2]), random_rot(rng).as_quat()
    before = m.map(p_h, q_h)
    T_ee_now = pose(random_rot(rng), [0.8, -0.2, 1.0])  # e.g. after an automatic grasp
    assert np.linalg.norm(before[:3, 3] - T_ee_now[:3, 3]) > 0.05
    m.anchor(T_ee_now, p_h)
    after = m.map(p_h, q_h)
    assert np.array_equal(after[:3, 3], T_ee_now[:3, 3])
    assert np.allclose(after[:3, :3], before[:3, :3])  # absolute orientation (eq. 3) unchanged
    m.anchor(T_ee_now, p_h, q_h)  # with the orientation offset: the whole pose continues
    assert np.allclose(m.map(p_h, q_h), T_ee_now, atol=1e-12)
    # From there the hand's motion maps as before: displacement rotated by R_bt, relative rotation.
    dp, dR = np.array([0.01, -0.02, 0.03]), Rotation.from_rotvec([0.1, 0.0, -0.2])
    q_moved = (dR * Rotation.from_quat(q_h)).as_quat()
    moved = m.map(p_h + dp, q_moved)
    assert np.allclose(moved[:3, 3], T_ee_now[:3, 3] + m.R_base_tracker @ dp, atol=1e-12)
    R_bt = m.R_base_tracker
    assert np.allclose(moved[:3, :3], R_bt @ dR.as_matrix() @ R_bt.T @ T_ee_now[:3, :3], atol=1e-12)


def test_inverse_round_trips(rng):
    m = MotionMapper(random_rot(rng).as_matrix(), random_rot(rng).as_matrix())
    m.anchor(pose(random_rot(rng), [0.6, 0.1, 0.9]), [0.2, 1.0, -0.1], random_rot(rng).as_quat())
    for _ in range(50):
        T = pose(random_rot(rng), rng.uniform(-1, 1, 3))
        p_h, q_h = m.inverse(T)
        assert np.allclose(m.map(p_h, q_h), T, atol=1e-12)
        assert q_h[3] >= 0 and np.linalg.norm(q_h) == pytest.approx(1.0)
        p2, q2 = m.inverse(m.map(p_h, -q_h))  # either quaternion sign maps the same
        assert np.allclose(p2, p_h, atol=1e-12) and abs(float(q2 @ q_h)) == pytest.approx(1.0, abs=1e-12)


def test_bad_input():
    m = MotionMapper(np.eye(3))
    with pytest.raises(InputError, match="anchor"):
        m.map([0, 0, 0], [0, 0, 0, 1])
    with pytest.raises(InputError, match="rotation"):
        MotionMapper(np.diag([1.0, 1.0, -1.0]))
    m.anchor(np.eye(4), [0, 0, 0])
    with pytest.raises(InputError, match="unit quaternion"):
        m.map([0, 0, 0], [0, 0, 0, 2.0])
    with pytest.raises(InputError, match="finite"):
        m.map([0, np.nan, 0], [0, 0, 0, 1])
    with pytest.raises(InputError, match="4x4"):
        m.anchor(np.eye(3), [0, 0, 0])
    with pytest.raises(ConfigError, match="q_base_tracker"):
        from_dict(MappingConfig, {"q_base_tracker": [0.0, 0.0, 0.0, 2.0]})


def test_filtered_hand_mapper_absorbs_a_reacquisition_jump():
    m = MotionMapper.from_config(MappingConfig())
    m.anchor(pose(Rotation.identity(), [0.5, 0.0, 0.8]), [0.0, 1.0, 0.0])
    hands = FilteredHandMapper(m)
    f = KalmanPoseFilter()
    q = Rotation.from_euler("y", 20, degrees=True).as_quat()
    assert hands.update(f.update(DeviceSample(0.0, [0, 1, 0], q, tracking_valid=False))) is None
    commands = []
    offset = np.array([0.03, -0.02, 0.01])  # the tracker comes back shifted
    for k in range(200):
        t = k / 90.0
        lost = 80 <= k < 110  # 0.33 s without tracking: longer than the coast limit
        p = np.array([0.1 * t, 1.0, 0.0]) + (offset if k >= 110 else 0.0)
        est = f.update(DeviceSample(t, p, q, tracking_valid=not lost))
        commands.append(hands.update(est))
        if k == 110:
            assert est.status == FilterStatus.REINITIALISED
    steps = [np.linalg.norm(b[:3, 3] - a[:3, 3]) for a, b in itertools.pairwise(commands)]
    # Without re-anchoring the command would jump by |offset| = 3.7 cm at k = 110; with it, the
    # largest step is the hand's own motion (0.1 m/s over 1/90 s, plus a little filter noise).
    assert max(steps) < 2e-3
    assert hands.reanchor_count == 1
    assert np.allclose(commands[110], commands[109], atol=1e-12)  # re-anchored on the held command
