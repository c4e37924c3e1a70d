"""The geometry module's axioms: group laws of rotations and poses, exp/log and quaternion/matrix
round trips, the double cover, and the checks' one tolerance; at hypothesis-drawn inputs,
derandomised (the same cases every run), against scipy where scipy is the ground truth."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from sharedgrasp.errors import InputError
from sharedgrasp.geometry import (
    QUAT_NORM_TOL,
    ROTATION_TOL,
    check_pose,
    check_quat,
    check_rotation,
    compose,
    make_pose,
    matrix_from_quat,
    matrix_rotvec,
    nearest_rotation,
    pos_quat_from_pose,
    pose_from_pos_quat,
    pose_inverse,
    poses_within,
    quat_conj,
    quat_exp,
    quat_from_matrix,
    quat_log,
    quat_mul,
    quat_normalized,
    rot_z,
    rotation_angle,
    rotvec_matrix,
    slerp_rotation,
)

SEEDED = settings(max_examples=60, derandomize=True, database=None, deadline=None)
TIGHT = 1e-12  # what double-precision arithmetic on unit-size values keeps

coordinate = st.floats(-1.0, 1.0, allow_nan=False, allow_infinity=False)
quaternions = (
    st.tuples(coordinate, coordinate, coordinate, coordinate)
    .map(np.array)
    .filter(lambda v: np.linalg.norm(v) > 0.1)
    .map(lambda v: v / np.linalg.norm(v))
)
rotations = quaternions.map(matrix_from_quat)
positions = st.tuples(coordinate, coordinate, coordinate).map(lambda v: 2.0 * np.array(v))
poses = st.builds(make_pose, rotations, positions)
# Rotation vectors of angle below pi - 1e-3 (log's result is unique only below pi).
rotvecs = (
    st.tuples(coordinate, coordinate, coordinate)
    .map(np.array)
    .filter(lambda v: np.linalg.norm(v) < 1.0)
    .map(lambda v: (math.pi - 1e-3) * v)
)


def same_rotation_quat(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether two unit quaternions are the same rotation (equal up to sign)."""
    return min(np.abs(a - b).max(), np.abs(a + b).max()) < 1e-9


# -- the group laws --------------------------------------------------------------------------
@SEEDED
@given(quaternions, quaternions, quaternions)
def test_quaternion_product_is_associative(a, b, c):
    np.testing.assert_allclose(quat_mul(quat_mul(a, b), c), quat_mul(a, quat_mul(b, c)), atol=TIGHT)


@SEEDED
@given(quaternions)
def test_quaternion_identity_and_inverse(q):
    identity = np.array([0.0, 0.0, 0.0, 1.0])
    np.testing.assert_allclose(quat_mul(q, identity), q, atol=TIGHT)
    np.testing.assert_allclose(quat_mul(identity, q), q, atol=TIGHT)
    np.testing.assert_allclose(quat_mul(q, quat_conj(q)), identity, atol=TIGHT)
    np.testing.assert_allclose(quat_mul(quat_conj(q), q), identity, atol=TIGHT)


@SEEDED
@given(quaternions, quaternions)
def test_quaternion_product_is_the_matrix_product(a, b):
    np.testing.assert_allclose(
        matrix_from_quat(quat_mul(a, b)), matrix_from_quat(a) @ matrix_from_quat(b), atol=TIGHT
    )


@SEEDED
@given(poses)
def test_pose_inverse(T):
    np.testing.assert_allclose(T @ pose_inverse(T), np.eye(4), atol=TIGHT)
    np.testing.assert_allclose(pose_inverse(T) @ T, np.eye(4), atol=TIGHT)
    np.testing.assert_allclose(pose_inverse(pose_inverse(T)), T, atol=TIGHT)
    np.testing.assert_allclose(pose_inverse(T), np.linalg.inv(T), atol=TIGHT)


@SEEDED
@given(poses, poses, poses)
def test_pose_composition_is_associative_with_identity(A, B, C):
    np.testing.assert_allclose(compose(compose(A, B), C), compose(A, compose(B, C)), atol=1e-10)
    np.testing.assert_allclose(compose(A, B, C), A @ B @ C, atol=1e-10)
    np.testing.assert_allclose(compose(A, np.eye(4)), A, atol=TIGHT)
    np.testing.assert_allclose(compose(np.eye(4), A), A, atol=TIGHT)
    np.testing.assert_allclose(compose(A, pose_inverse(A)), np.eye(4), atol=1e-10)


# -- exp and log -----------------------------------------------------------------------------
@SEEDED
@given(rotvecs)
def test_exp_log_round_trips(v):
    np.testing.assert_allclose(quat_log(quat_exp(v)), v, atol=1e-9)
    np.testing.assert_allclose(matrix_rotvec(rotvec_matrix(v)), v, atol=1e-9)


@SEEDED
@given(rotvecs)
def test_exp_matches_scipy(v):
    np.testing.assert_allclose(rotvec_matrix(v), Rotation.from_rotvec(v).as_matrix(), atol=TIGHT)
    assert same_rotation_quat(quat_exp(v), Rotation.from_rotvec(v).as_quat())


@SEEDED
@given(rotations)
def test_log_exp_round_trips(R):
    np.testing.assert_allclose(rotvec_matrix(matrix_rotvec(R)), R, atol=1e-9)
    q = quat_from_matrix(R)
    assert same_rotation_quat(quat_exp(quat_log(q)), q)


@pytest.mark.parametrize(
    "angle",
    [0.0, 1e-13, 1e-10, 1e-7, math.pi - 2e-3, math.pi - 1e-4, math.pi - 2e-6, math.pi - 1e-7, math.pi],
)
def test_log_at_the_ends_of_its_range(angle):
    """Near zero and near pi (where log switches formula) the round trip still holds."""
    axis = np.array([0.36, -0.48, 0.8])
    R = Rotation.from_rotvec(angle * axis).as_matrix()
    np.testing.assert_allclose(rotvec_matrix(matrix_rotvec(R)), R, atol=1e-9)
    assert abs(np.linalg.norm(matrix_rotvec(R)) - angle) < 1e-9


# -- quaternions and matrices ----------------------------------------------------------------
@SEEDED
@given(quaternions)
def test_quaternion_matrix_round_trip_and_double_cover(q):
    R = matrix_from_quat(q)
    np.testing.assert_allclose(R, matrix_from_quat(-q), atol=TIGHT)  # q and -q: one rotation
    np.testing.assert_allclose(R, Rotation.from_quat(q).as_matrix(), atol=TIGHT)
    q_back = quat_from_matrix(R)
    assert q_back[3] >= 0  # the half of the cover it returns
    assert same_rotation_quat(q_back, q)
    # log of either sign is the same rotation (the same vector but at exactly pi, where -v is too)
    np.testing.assert_allclose(rotvec_matrix(quat_log(q)), rotvec_matrix(quat_log(-q)), atol=1e-9)


@SEEDED
@given(poses)
def test_pybullet_pose_round_trip(T):
    p, q = pos_quat_from_pose(T)
    np.testing.assert_allclose(pose_from_pos_quat(p, q), T, atol=TIGHT)


@SEEDED
@given(quaternions, st.floats(0.5, 2.0))
def test_normalising_a_scaled_quaternion(q, scale):
    np.testing.assert_allclose(quat_normalized(scale * q), q, atol=TIGHT)


# -- distances, interpolation and re-orthonormalisation --------------------------------------
@SEEDED
@given(rotations, rotations)
def test_rotation_angle_is_the_norm_of_the_log(R_a, R_b):
    angle = rotation_angle(R_a, R_b)
    assert abs(angle - rotation_angle(R_b, R_a)) < 1e-9
    assert abs(angle - np.linalg.norm(matrix_rotvec(R_a.T @ R_b))) < 1e-6
    assert rotation_angle(R_a, R_a) < 1e-7


@SEEDED
@given(rotations, rotations, st.floats(0.0, 1.0))
def test_slerp_runs_along_the_geodesic(R_a, R_b, s):
    R_s = slerp_rotation(R_a, R_b, s)
    total = rotation_angle(R_a, R_b)
    assert abs(rotation_angle(R_a, R_s) - s * total) < 1e-6
    assert abs(rotation_angle(R_s, R_b) - (1.0 - s) * total) < 1e-6
    np.testing.assert_allclose(slerp_rotation(R_a, R_b, 0.0), R_a)
    np.testing.assert_allclose(slerp_rotation(R_a, R_b, 1.0), R_b)


def test_repeated_composition_stays_a_rotation():
    """A pose composed onto itself thousands of times drifts off SO(3) as a plain product; the
    re-orthonormalised composition stays within rounding of a rotation."""
    step = make_pose(Rotation.from_rotvec([0.011, -0.007, 0.019]).as_matrix(), [0.001, 0.0, -0.002])
    plain, kept = np.eye(4), np.eye(4)
    for _ in range(20000):
        plain = plain @ step
        kept = compose(kept, step)
    drift_plain = np.abs(plain[:3, :3].T @ plain[:3, :3] - np.eye(3)).max()
    drift_kept = np.abs(kept[:3, :3].T @ kept[:3, :3] - np.eye(3)).max()
    assert drift_kept < 1e-14 < drift_plain
    np.testing.assert_allclose(kept, plain, atol=1e-9)  # the same pose, only kept on the group


@SEEDED
@given(rotations, st.tuples(coordinate, coordinate, coordinate).map(np.array))
def test_nearest_rotation_of_a_perturbed_rotation(R, noise):
    R_noisy = R + 1e-4 * np.outer(noise, noise[::-1])
    R_fixed = nearest_rotation(R_noisy)
    check_rotation(R_fixed, "R_fixed")
    assert np.abs(R_fixed.T @ R_fixed - np.eye(3)).max() < 1e-14
    assert np.abs(R_fixed - R).max() < 1e-3
    np.testing.assert_allclose(nearest_rotation(R), R, atol=TIGHT)  # a rotation is its own


def test_poses_within_and_rot_z():
    T = make_pose(rot_z(0.3), [0.1, 0.2, 0.3])
    T_near = make_pose(rot_z(0.3 + 0.009), [0.1, 0.2, 0.3 + 0.004])
    assert poses_within(T, T_near, tol_m=0.005, tol_rad=0.01)
    assert not poses_within(T, T_near, tol_m=0.003, tol_rad=0.01)
    assert not poses_within(T, T_near, tol_m=0.005, tol_rad=0.005)
    np.testing.assert_allclose(rot_z(0.3), Rotation.from_rotvec([0, 0, 0.3]).as_matrix(), atol=TIGHT)


# -- the checks: one rotation tolerance ------------------------------------------------------
def test_rotation_check_holds_every_matrix_to_one_tolerance():
    R = Rotation.from_rotvec([0.2, -0.4, 0.9]).as_matrix()
    check_rotation(R, "R")
    check_rotation(R * (1.0 + 0.4 * ROTATION_TOL), "R")  # inside the tolerance
    with pytest.raises(InputError, match="not a rotation"):
        check_rotation(R * (1.0 + 2.0 * ROTATION_TOL), "R")
    with pytest.raises(InputError, match="not a rotation"):
        check_rotation(R @ np.diag([1.0, 1.0, -1.0]), "R")  # a reflection
    with pytest.raises(InputError, match="T rotation is not a rotation"):
        check_pose(make_pose(R * (1.0 + 2.0 * ROTATION_TOL), [0, 0, 0]), "T")
    T = make_pose(R, [0, 0, 0])
    T[3, 0] = 1e-6
    with pytest.raises(InputError, match="last row"):
        check_pose(T, "T")
    with pytest.raises(InputError, match="non-finite"):
        check_pose(np.full((4, 4), np.nan), "T")


def test_quaternion_check():
    q = np.array([0.0, 0.0, 0.0, 1.0 + 0.5 * QUAT_NORM_TOL])
    assert check_quat(q, "q") is not None
    with pytest.raises(InputError, match="unit quaternion"):
        check_quat(np.array([0.0, 0.0, 0.0, 1.0 + 2.0 * QUAT_NORM_TOL]), "q")
    with pytest.raises(InputError, match="finite"):
        check_quat(np.array([0.0, 0.0, np.inf, 1.0]), "q")
    with pytest.raises(InputError, match="shape"):
        check_quat(np.zeros(3), "q")
