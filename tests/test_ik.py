"""Null-space IK (paper eq. 5-7): convergence, the null space, joint limits, bad input.

Ground truth: forward kinematics of seeded configurations (targets that are reachable by
construction), numpy's Moore-Penrose pseudo-inverse, scipy rotations, and the limits read
from the URDF itself.
"""

from __future__ import annotations

import logging
import math
import xml.etree.ElementTree as ET

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from sharedgrasp.config import from_dict
from sharedgrasp.errors import ConfigError, InputError
from sharedgrasp.kinematics.ik import (
    IkConfig,
    NullSpaceIK,
    damped_pinv_and_null_projector,
    reach_bound,
)
from sharedgrasp.kinematics.model import ARM_JOINTS

POS_TOL_M = 1e-3
ROT_TOL_RAD = math.radians(0.5)
N_TARGETS = 500
# Measured with this file's seeds: 79.8 % of the uniform targets and 83.8 % of the
# front-workspace targets converge from q_prefer (one seed, no restarts; other seeds gave
# 77.4 % and 87.6 % before position priority, which took the front rate from 85.6 % to 83.8 %:
# a step that falls back to position first can end nearer a limit). The failures are local minima against the joint limits: without limits
# a DLS loop converges on 99 % but lands outside them on half. The floors leave a margin.
FAR_SUCCESS_FLOOR = 0.72
FRONT_SUCCESS_FLOOR = 0.80


@pytest.fixture(scope="module")
def ik(arm):
    return NullSpaceIK(arm)


def pose_errors(arm, q, T_target):
    """Position [m] and rotation [rad] error by an independent route (FK + scipy)."""
    T = arm.fk(q)
    dR = Rotation.from_matrix(T_target[:3, :3] @ T[:3, :3].T)
    return float(np.linalg.norm(T_target[:3, 3] - T[:3, 3])), float(dR.magnitude())


def inside_limits(arm, q):
    return bool(np.all(q >= arm.limits.lower) and np.all(q <= arm.limits.upper))


def urdf_velocity_limits(arm):
    root = ET.parse(arm.urdf_path).getroot()
    joints = {j.get("name"): j for j in root.iter("joint")}
    return np.array([float(joints[name].find("limit").get("velocity")) for name in ARM_JOINTS])


def pose(R, p):
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = p
    return T


# -- the preferred posture --------------------------------------------------------------------


def test_q_prefer_is_a_forward_pre_reach_posture(arm):
    q = arm.q_prefer
    T = arm.fk(q)
    p, x_axis, y_axis = T[:3, 3], T[:3, 0], T[:3, 1]
    assert 0.44 <= p[0] <= 0.56 and -0.21 <= p[1] <= -0.09 and 0.74 <= p[2] <= 0.86
    assert x_axis[0] >= math.cos(math.radians(12))  # approach points forward (+x base)
    assert abs(x_axis[2]) <= math.sin(math.radians(12))  # roughly horizontal
    assert abs(y_axis[2]) <= math.sin(math.radians(12))  # closing axis horizontal
    margin = np.minimum(q - arm.limits.lower, arm.limits.upper - q)
    assert np.all(margin >= 0.25), margin
    sample = arm.random_q(np.random.default_rng(3), 2000)
    manip = np.array([arm.manipulability(s) for s in sample])
    assert arm.manipulability(q) >= np.percentile(manip, 75)


# -- the parts of one iteration ----------------------------------------------------------------


def test_pose_error_is_translation_and_rotation_vector(arm, ik, rng):
    for _ in range(20):
        q = arm.random_q(rng)
        T = arm.fk(q)
        dp = rng.normal(scale=0.05, size=3)
        w = rng.normal(size=3)
        w *= rng.uniform(0.0, 3.0) / np.linalg.norm(w)  # below pi: the log is unique
        T_target = pose(Rotation.from_rotvec(w).as_matrix() @ T[:3, :3], T[:3, 3] + dp)
        e = ik.pose_error(q, T_target)  # eq. (5)
        np.testing.assert_allclose(e[:3], dp, atol=1e-12)
        np.testing.assert_allclose(e[3:], w, atol=1e-9)


def test_pinv_is_moore_penrose_away_from_singularities(rng):
    for _ in range(20):
        U, _, Vt = np.linalg.svd(rng.normal(size=(6, 7)), full_matrices=False)
        J = (U * rng.uniform(0.06, 2.0, size=6)) @ Vt  # every singular value above the threshold
        J_pinv, N = damped_pinv_and_null_projector(J, threshold=0.05, damping_max=0.05)
        np.testing.assert_allclose(J_pinv, np.linalg.pinv(J), atol=1e-10)
        np.testing.assert_allclose(N, np.eye(7) - np.linalg.pinv(J) @ J, atol=1e-10)
        np.testing.assert_allclose(J @ N, 0.0, atol=1e-10)
        np.testing.assert_allclose(N @ N, N, atol=1e-10)


def test_pinv_is_bounded_and_continuous_at_singularities(arm, rng):
    eps = lam = 0.02
    U, _, Vt = np.linalg.svd(rng.normal(size=(6, 7)), full_matrices=False)
    for s_min in (0.0, 1e-8, 1e-4, 0.01, 0.019):
        J = (U * np.array([1.5, 1.0, 0.8, 0.5, 0.2, s_min])) @ Vt
        J_pinv, N = damped_pinv_and_null_projector(J, eps, lam)
        assert np.all(np.isfinite(J_pinv))
        assert np.linalg.norm(J_pinv, 2) <= 1.0 / eps * (1 + 1e-9)
        if s_min >= 1e-4:  # at an exact singularity the lost direction is not defined
            # the projector keeps the secondary task out of the nearly lost direction too
            np.testing.assert_allclose(N @ Vt.T, 0.0, atol=1e-9)
    below, above = ((U * np.array([1.5, 1.0, 0.8, 0.5, 0.2, eps * f])) @ Vt for f in (1 - 1e-7, 1 + 1e-7))
    gap = (
        damped_pinv_and_null_projector(below, eps, lam)[0]
        - damped_pinv_and_null_projector(above, eps, lam)[0]
    )
    assert np.abs(gap).max() < 1e-3


def test_reach_bound_holds_and_is_tight(arm, rng):
    shoulder, reach = reach_bound(arm)
    np.testing.assert_allclose(shoulder, arm.fk(arm.q_prefer, frame="arm_1_joint")[:3, 3], atol=1e-12)
    dist = [np.linalg.norm(arm.fk(q)[:3, 3] - shoulder) for q in arm.random_q(rng, 2000)]
    assert max(dist) <= reach
    assert max(dist) >= 0.8 * reach


# -- convergence ----------------------------------------------------------------------------------


def test_converges_from_nearby_seed_on_500_targets(arm, ik):
    rng = np.random.default_rng(2023)
    failures = []
    for i, q_true in enumerate(arm.random_q(rng, N_TARGETS)):
        T = arm.fk(q_true)
        seed = arm.limits.clip(q_true + rng.uniform(-0.2, 0.2, size=7))
        res = ik.solve(T, seed)
        pos_err, rot_err = pose_errors(arm, res.q, T)
        assert inside_limits(arm, res.q)
        if not (res.converged and res.reachable and pos_err <= POS_TOL_M and rot_err <= ROT_TOL_RAD):
            failures.append((i, res.iterations, pos_err, rot_err))
        assert res.position_error_m == pytest.approx(pos_err, abs=1e-9)
        assert res.rotation_error_rad == pytest.approx(rot_err, abs=1e-7)
    assert failures == []


def _success_rate(arm, ik, targets):
    ok = 0
    for T in targets:
        res = ik.solve(T, arm.q_prefer)
        pos_err, rot_err = pose_errors(arm, res.q, T)
        assert inside_limits(arm, res.q)
        # a converged result is one, by the independent check too
        assert res.converged == (pos_err <= POS_TOL_M and rot_err <= ROT_TOL_RAD)
        ok += res.converged
    return ok / len(targets)


def test_far_seed_success_rate(arm, ik, caplog):
    rng = np.random.default_rng(2024)
    targets = [arm.fk(q) for q in arm.random_q(rng, N_TARGETS)]
    with caplog.at_level(logging.ERROR, logger="sharedgrasp.kinematics.ik"):
        rate = _success_rate(arm, ik, targets)
    print(f"\nIK from q_prefer, {N_TARGETS} uniform reachable targets: {100 * rate:.1f} % converged")
    assert rate >= FAR_SUCCESS_FLOOR


def test_far_seed_success_rate_in_front_workspace(arm, ik, caplog):
    """Targets where teleoperation happens: the paper's heatmap box, approach facing forward."""
    rng = np.random.default_rng(2025)
    targets = []
    while len(targets) < N_TARGETS:
        T = arm.fk(arm.random_q(rng))
        p = T[:3, 3]
        if 0.4 <= p[0] <= 0.9 and -0.7 <= p[1] <= 0.3 and 0.5 <= p[2] <= 0.8 and T[0, 0] > 0.5:
            targets.append(T)
    with caplog.at_level(logging.ERROR, logger="sharedgrasp.kinematics.ik"):
        rate = _success_rate(arm, ik, targets)
    print(f"\nIK from q_prefer, {N_TARGETS} front-workspace targets: {100 * rate:.1f} % converged")
    assert rate >= FRONT_SUCCESS_FLOOR


# -- the null space ---------------------------------------------------------------------------------


def test_null_space_term_does_not_disturb_the_task(arm):
    with_phi = NullSpaceIK(arm, IkConfig(null_space_gain=0.1))
    without_phi = NullSpaceIK(arm, IkConfig(null_space_gain=0.0))
    rng = np.random.default_rng(7)
    costs_with, costs_without = [], []
    for q_true in arm.random_q(rng, 50, margin=0.2):
        T = arm.fk(q_true)
        seed = arm.limits.clip(q_true + rng.uniform(-0.15, 0.15, size=7))
        a, b = with_phi.solve(T, seed), without_phi.solve(T, seed)
        assert a.converged and b.converged
        for res in (a, b):
            pos_err, rot_err = pose_errors(arm, res.q, T)
            assert pos_err <= POS_TOL_M and rot_err <= ROT_TOL_RAD
        costs_with.append(with_phi.posture_cost(a.q))
        costs_without.append(without_phi.posture_cost(b.q))
    # the posture task moved the solutions along the self-motion, towards q_prefer
    assert np.mean(costs_with) < np.mean(costs_without)


def test_null_space_motion_is_in_the_jacobian_kernel_and_descends_G(arm, ik, rng):
    for q in arm.random_q(rng, 30, margin=0.3):
        T = arm.fk(q)  # zero task error: the step is the secondary task alone
        dq = ik.step(q, T) - q
        J = arm.jacobian(q)
        if np.linalg.svd(J, compute_uv=False)[-1] < 0.05:
            continue
        assert np.linalg.norm(J @ dq) <= 1e-10 * max(1.0, np.linalg.norm(dq))
        grad_G = ik.K_w * (q - ik.theta_prefer)  # eq. (7)
        assert grad_G @ dq < 0.0


def _self_motion_direction(arm, q):
    """Unit kernel vector of J(q) (the arm's one-dimensional self-motion) and J's smallest singular value."""
    _, s, Vt = np.linalg.svd(arm.jacobian(q))
    return Vt[-1], s[-1]


def test_self_motion_decreases_G_while_holding_the_pose(arm, ik):
    rng = np.random.default_rng(11)
    tested = 0
    while tested < 3:
        q0 = arm.random_q(rng, margin=0.4)
        n, s_min = _self_motion_direction(arm, q0)
        grad = ik.K_w * (q0 - ik.theta_prefer)
        if s_min < 0.05 or abs(grad @ n) < 0.3 * np.linalg.norm(grad):
            continue  # singular, or already near the minimum of G over the self-motion
        tested += 1
        T = arm.fk(q0)
        q, costs = q0.copy(), [ik.posture_cost(q0)]
        for _ in range(300):
            q = ik.step(q, T)  # the task error is only the drift of the previous self-motion step
            costs.append(ik.posture_cost(q))
            pos_err, rot_err = pose_errors(arm, q, T)
            assert pos_err <= POS_TOL_M and rot_err <= ROT_TOL_RAD
        assert np.all(np.diff(costs) <= 1e-12)
        assert costs[-1] < costs[0] - 0.05
        # it ends where G is stationary along the self-motion
        n, _ = _self_motion_direction(arm, q)
        grad = ik.K_w * (q - ik.theta_prefer)
        assert abs(grad @ n) <= 1e-3 * np.linalg.norm(grad)


# -- limits and bounds -------------------------------------------------------------------------------


quaternions = st.lists(st.floats(-1.0, 1.0), min_size=4, max_size=4).filter(lambda v: np.linalg.norm(v) > 0.1)


@settings(max_examples=150, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(
    u=st.lists(st.floats(0.0, 1.0), min_size=7, max_size=7),
    quat=quaternions,
    p=st.lists(st.floats(-1.5, 1.5), min_size=3, max_size=3),
)
def test_joint_limits_are_never_exceeded(arm, ik, u, quat, p):
    q = arm.limits.lower + np.asarray(u) * (arm.limits.upper - arm.limits.lower)
    T = pose(Rotation.from_quat(quat).as_matrix(), np.asarray(p) + np.array([0.0, 0.0, 0.8]))
    for dt in (None, 0.01):
        q_next = ik.step(q, T, dt=dt)
        assert inside_limits(arm, q_next)
    res = ik.solve(T, q, max_iters=15)
    assert inside_limits(arm, res.q)


def test_step_bound_holds(arm, rng):
    ik = NullSpaceIK(arm, IkConfig(max_joint_step_rad=0.05))
    v_max = urdf_velocity_limits(arm)
    for _ in range(200):
        q = arm.random_q(rng)
        T = arm.fk(arm.random_q(rng))  # a far target: the raw step would be large
        assert np.max(np.abs(ik.step(q, T) - q)) <= 0.05 + 1e-12
        assert np.all(np.abs(ik.step(q, T, dt=0.01) - q) <= np.minimum(0.05, v_max * 0.01) + 1e-12)


def test_tracks_a_moving_target_at_100hz_without_jumps(arm, ik):
    """A 0.1 m/s line through the workspace, one step per 10 ms tick, q = the last command."""
    dt, v = 0.01, np.array([0.0, 0.1, -0.05])  # [s], [m/s]
    T0 = arm.fk(arm.q_prefer)
    v_max = urdf_velocity_limits(arm)
    q = arm.q_prefer.copy()
    for k in range(1, 201):
        T = T0.copy()
        T[:3, 3] += v * k * dt
        q_next = ik.step(q, T, dt=dt)
        assert np.all(np.abs(q_next - q) <= v_max * dt + 1e-12)
        q = q_next
        pos_err, rot_err = pose_errors(arm, q, T)
        # one step of closed-loop IK leaves at most about the target's motion in one tick
        assert pos_err <= 1.5 * np.linalg.norm(v) * dt and rot_err <= ROT_TOL_RAD


def test_target_2m_away_is_flagged_unreachable(arm, ik, caplog):
    T = arm.fk(arm.q_prefer)
    T[:3, 3] = (2.0, -0.2, 0.8)
    start_err = np.linalg.norm(arm.fk(arm.q_prefer)[:3, 3] - T[:3, 3])
    with caplog.at_level(logging.WARNING, logger="sharedgrasp.kinematics.ik"):
        res = ik.solve(T, arm.q_prefer)
    assert not res.converged and not res.reachable
    assert inside_limits(arm, res.q)
    assert "unreachable" in caplog.text
    shoulder, reach = reach_bound(arm)
    pos_err, _ = pose_errors(arm, res.q, T)
    assert pos_err >= np.linalg.norm(T[:3, 3] - shoulder) - reach - 1e-9
    assert pos_err < start_err  # best effort: it got closer


def test_solve_is_deterministic(arm, ik):
    T = arm.fk(np.array([0.9, 0.2, -1.0, 1.2, 0.3, 0.4, -0.2]))
    a, b = ik.solve(T, arm.q_prefer), ik.solve(T, arm.q_prefer)
    np.testing.assert_array_equal(a.q, b.q)
    assert a.iterations == b.iterations


# -- bad input and configuration --------------------------------------------------------------------


@pytest.mark.parametrize(
    "make_bad",
    [
        lambda T: T.__setitem__((0, 3), np.nan) or T,
        lambda T: T.__setitem__((1, 1), np.inf) or T,
        lambda T: T[:3],
        lambda T: T[:3, :3],
        lambda T: T.__setitem__((slice(0, 3), slice(0, 3)), 1.01 * T[:3, :3]) or T,
        lambda T: T.__setitem__((slice(0, 3), 0), -T[:3, 0]) or T,  # a reflection, det -1
        lambda T: T.__setitem__((3, 0), 0.5) or T,
    ],
)
def test_bad_target_raises_input_error(arm, ik, make_bad):
    T = make_bad(arm.fk(arm.q_prefer))
    with pytest.raises(InputError):
        ik.step(arm.q_prefer, T)
    with pytest.raises(InputError):
        ik.solve(T, arm.q_prefer)


def test_bad_configuration_and_period_raise_input_error(arm, ik):
    T = arm.fk(arm.q_prefer)
    for q in (np.full(7, np.nan), np.zeros(6), np.zeros((1, 7)), arm.limits.upper + 0.1):
        with pytest.raises(InputError):
            ik.step(q, T)
    for dt in (0.0, -0.01, math.nan, math.inf, "fast"):
        with pytest.raises(InputError):
            ik.step(arm.q_prefer, T, dt=dt)
    with pytest.raises(InputError):
        ik.solve(T, arm.q_prefer, max_iters=-1)
    # a measured state just past a limit is projected, not rejected
    q = arm.q_prefer.copy()
    q[0] = arm.limits.lower[0] - 0.01
    assert inside_limits(arm, ik.step(q, T))


def test_config_loads_strictly(arm):
    cfg = from_dict(IkConfig, {"null_space_gain": 0.2, "posture_weights": [2, 1, 1, 1, 1, 1, 0.5]})
    assert cfg.null_space_gain == 0.2 and cfg.posture_weights[0] == 2.0
    bad = [
        {"task_gain": 0.0},
        {"task_gain": 1.5},
        {"position_tolerance_m": -1e-3},
        {"posture_weights": [1.0] * 6},
        {"posture_weights": [1.0] * 6 + [-1.0]},
        {"max_iterations": 0},
        {"theta_prefer_rad": [0.0] * 5},
        {"damping": 0.1},
    ]
    for mapping in bad:
        with pytest.raises(ConfigError):
            from_dict(IkConfig, mapping)
    with pytest.raises(ConfigError):
        NullSpaceIK(arm, IkConfig(theta_prefer_rad=tuple(arm.limits.upper + 0.5)))


def test_theta_prefer_override_is_used(arm):
    target = (1.0, 0.0, 0.0, 1.5, 0.0, 0.5, 0.0)
    ik = NullSpaceIK(arm, IkConfig(theta_prefer_rad=target))
    np.testing.assert_array_equal(ik.theta_prefer, target)
    assert ik.posture_cost(np.asarray(target)) == 0.0


def test_leaves_an_exact_singularity(arm, ik):
    q_singular = np.array([0.5, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])  # elbow and wrist straight
    assert np.linalg.svd(arm.jacobian(q_singular), compute_uv=False)[-1] < 1e-9
    T = arm.fk(q_singular + np.array([0.0, 0.1, 0.0, 0.4, 0.0, 0.3, 0.0]))
    q_next = ik.step(q_singular, T)
    assert np.all(np.isfinite(q_next)) and np.max(np.abs(q_next - q_singular)) <= ik.config.max_joint_step_rad
    res = ik.solve(T, q_singular)
    assert res.converged
    pos_err, rot_err = pose_errors(arm, res.q, T)
    assert pos_err <= POS_TOL_M and rot_err <= ROT_TOL_RAD


def test_position_comes_first_when_the_orientation_is_out_of_reach(arm):
    """The wrist roll (arm_7) on its upper limit and a target rolled a further 1.2 rad about the
    approach: the orientation cannot be met from here. Tracking it must not cost the position:
    the gripper gets to the commanded point and never moves away from it, while the plain 6-D
    least-squares step of eq. (6) trades the position for the orientation (the ground truth
    that the case is a real conflict)."""
    q0 = arm.q_prefer.copy()
    q0[5], q0[6] = 0.8, arm.limits.upper[6]
    T0 = arm.fk(q0)
    T = T0.copy()
    T[:3, 3] += [0.0, 0.03, 0.03]
    T[:3, :3] = T0[:3, :3] @ Rotation.from_rotvec([1.2, 0.0, 0.0]).as_matrix()

    def track(config):
        ik, q, errors = NullSpaceIK(arm, config), q0.copy(), []
        for _ in range(300):
            q = ik.step(q, T, 0.01)
            assert inside_limits(arm, q)
            errors.append(pose_errors(arm, q, T))
        return np.array(errors)

    first = track(IkConfig())
    assert first[-1, 0] < 1e-3
    assert np.max(np.diff(first[:, 0])) < 5e-4  # never moves away from the point
    assert first[-1, 1] > 0.05  # the orientation is indeed out of reach
    plain = track(IkConfig(position_priority=False))
    assert plain[-1, 0] > 5e-3
