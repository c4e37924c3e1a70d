"""The C++ arm chain against Pinocchio (ArmModel), finite differences, eq. (9) and brute force."""

import numpy as np
import pinocchio as pin
import pytest
from scipy.spatial.transform import Rotation

from sharedgrasp import _core
from sharedgrasp.errors import InputError
from sharedgrasp.kinematics.chain import DEFAULT_PENALTY_K, SIMOX_PENALTY_K, ArmChain

TOL_POS_M = 1e-3
TOL_ROT_RAD = np.deg2rad(0.5)


@pytest.fixture(scope="module")
def chain(arm):
    return ArmChain.from_model(arm)


@pytest.fixture(scope="module")
def configs(arm):
    return arm.random_q(np.random.default_rng(2024), 1000)


def rotation_angle(R):
    return float(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)))


def penalty_reference(Q, lower, upper, k):
    """eq. (9) written out directly."""
    product = np.prod((Q - lower) * (upper - Q) / (upper - lower) ** 2, axis=-1)
    return 1.0 - np.exp(-k * product)


def reached(arm, q, T_target):
    """Position [m] and rotation [rad] error of Pinocchio's FK at q against T_target."""
    T = arm.fk(q)
    return np.linalg.norm(T[:3, 3] - T_target[:3, 3]), rotation_angle(T_target[:3, :3].T @ T[:3, :3])


# --- forward kinematics, Jacobian, manipulability ---------------------------------------------


def test_fk_matches_pinocchio(arm, chain, configs):
    T = chain.fk(configs)
    T_ref = np.stack([arm.fk(q) for q in configs])
    assert T.shape == (1000, 4, 4)
    np.testing.assert_allclose(T[:, :3, 3], T_ref[:, :3, 3], rtol=0, atol=1e-9)
    np.testing.assert_allclose(T[:, :3, :3], T_ref[:, :3, :3], rtol=0, atol=1e-9)
    np.testing.assert_array_equal(T[:, 3], np.tile([0.0, 0.0, 0.0, 1.0], (1000, 1)))


def test_fk_matches_pinocchio_for_any_angle(arm, chain):
    # FK is defined beyond the limits too (the kernel's own sin/cos must hold for any angle).
    Q = np.random.default_rng(3).uniform(-20.0, 20.0, size=(200, 7))
    Q[:5] *= 1e6  # far beyond any joint range: still exact
    T_ref = np.stack([pin_fk(arm, q) for q in Q])
    np.testing.assert_allclose(chain.fk(Q), T_ref, rtol=0, atol=1e-9)


def pin_fk(arm, q):
    pin.framesForwardKinematics(arm.model, arm.data, q)
    return arm.data.oMf[arm.ee_frame_id].homogeneous.copy()


def test_jacobian_matches_pinocchio(arm, chain, configs):
    J = chain.jacobian(configs)
    J_ref = np.stack([arm.jacobian(q) for q in configs])
    assert J.shape == (1000, 6, 7)
    np.testing.assert_allclose(J, J_ref, rtol=0, atol=1e-9)


def test_jacobian_matches_finite_differences(chain, configs):
    h = 1e-6
    for q in configs[:20]:
        T = chain.fk(q)
        J = chain.jacobian(q)
        for j in range(7):
            dq = np.zeros(7)
            dq[j] = h
            T_plus, T_minus = chain.fk(q + dq), chain.fk(q - dq)
            v = (T_plus[:3, 3] - T_minus[:3, 3]) / (2 * h)
            # angular velocity in the base frame: skew part of dR/dq R^T
            W = (T_plus[:3, :3] - T_minus[:3, :3]) / (2 * h) @ T[:3, :3].T
            w = np.array([W[2, 1] - W[1, 2], W[0, 2] - W[2, 0], W[1, 0] - W[0, 1]]) / 2
            np.testing.assert_allclose(J[:3, j], v, atol=1e-7)
            np.testing.assert_allclose(J[3:, j], w, atol=1e-7)


def test_manipulability_matches_pinocchio(arm, chain, configs):
    M = chain.manipulability(configs)
    M_pin = np.array([arm.manipulability(q) for q in configs])
    # ArmModel's numpy det of J J^T is itself only good to about 1e-14 absolute (1e-9 relative
    # at M ~ 1e-5, near singularities); the product of the singular values of Pinocchio's J is
    # the accurate reference, and the kernel agrees with it to 1e-11.
    M_svd = np.prod(np.linalg.svd(np.stack([arm.jacobian(q) for q in configs]), compute_uv=False), axis=1)
    np.testing.assert_allclose(M, M_pin, rtol=1e-9, atol=1e-13)
    np.testing.assert_allclose(M, M_svd, rtol=1e-11, atol=0)


def test_manipulability_vanishes_at_a_singularity(arm):
    # Joints 2 and 3 placed at joint 1's origin with the same axis: three coaxial joints leave J
    # rank 5, so M = 0 whatever q.
    params = dict(arm.chain_parameters)
    placements = params["joint_placements"].copy()
    placements[1] = np.eye(4)
    placements[2] = np.eye(4)
    singular = ArmChain(**{**params, "joint_placements": placements})
    Q = arm.random_q(np.random.default_rng(8), 50)
    M = singular.manipulability(Q)
    assert np.all(M < 1e-12)
    assert np.all(M >= 0.0)
    np.testing.assert_allclose(singular.manipulability(Q), 0.0, atol=1e-12)
    assert np.all(ArmChain.from_model(arm).manipulability(Q) > 1e-6)


def test_single_configuration_gives_unbatched_results(arm, chain):
    q = arm.q_prefer
    assert chain.fk(q).shape == (4, 4)
    assert chain.jacobian(q).shape == (6, 7)
    assert isinstance(chain.manipulability(q), float)
    assert isinstance(chain.penalty(q), float)
    assert chain.penalized_manipulability(q) == pytest.approx(chain.penalty(q) * chain.manipulability(q))


def test_empty_batch(chain):
    assert chain.fk(np.zeros((0, 7))).shape == (0, 4, 4)
    assert chain.manipulability(np.zeros((0, 7))).shape == (0,)


# --- joint-limit penalty, eq. (9), and C = P M, eq. (10) ---------------------------------------


@pytest.mark.parametrize("k", [1.0, 50.0, 1e4, DEFAULT_PENALTY_K])
def test_penalty_matches_eq9(arm, chain, configs, k):
    lo, hi = arm.limits.lower, arm.limits.upper
    np.testing.assert_allclose(
        chain.penalty(configs, k=k), penalty_reference(configs, lo, hi, k), rtol=1e-12, atol=1e-16
    )


def test_penalty_at_mid_range_is_the_analytic_maximum(arm, chain):
    mid = 0.5 * (arm.limits.lower + arm.limits.upper)
    for k in (50.0, 1e4, DEFAULT_PENALTY_K):
        assert chain.penalty(mid, k=k) == pytest.approx(1.0 - np.exp(-k * 4.0**-7), rel=1e-12)
    # Simox's k = 50 leaves P nearly 0 with seven joints; the default puts mid-range near 1.
    assert chain.penalty(mid, k=SIMOX_PENALTY_K) < 0.004
    assert chain.penalty(mid) == pytest.approx(1.0 - np.exp(-12.5), rel=1e-12)


def test_default_k_reproduces_the_single_joint_penalty(arm, chain):
    # With the six other joints at mid-range, joint 3 at fraction x of its range has the
    # one-joint penalty 1 - exp(-50 x (1 - x)).
    lo, hi = arm.limits.lower, arm.limits.upper
    for x in (0.01, 0.05, 0.2, 0.5):
        q = 0.5 * (lo + hi)
        q[2] = lo[2] + x * (hi[2] - lo[2])
        assert chain.penalty(q) == pytest.approx(1.0 - np.exp(-50.0 * x * (1 - x)), rel=1e-12)


def test_penalty_goes_to_zero_at_and_beyond_a_limit(arm, chain):
    lo, hi = arm.limits.lower, arm.limits.upper
    mid = 0.5 * (lo + hi)
    for j in range(7):
        at_limit, beyond = mid.copy(), mid.copy()
        at_limit[j] = hi[j]
        beyond[j] = lo[j] - 0.1
        assert chain.penalty(at_limit) == 0.0
        assert chain.penalty(beyond) == 0.0  # clamped: the raw product would be negative
    # Monotone decrease from mid-range to a limit.
    fractions = np.linspace(0.5, 1.0, 50)
    Q = np.tile(mid, (50, 1))
    Q[:, 4] = lo[4] + fractions * (hi[4] - lo[4])
    assert np.all(np.diff(chain.penalty(Q)) < 0)


def test_penalized_manipulability_is_the_product(arm, chain, configs):
    e = chain.evaluate(configs)
    M_pin = np.array([arm.manipulability(q) for q in configs])
    P_ref = penalty_reference(configs, arm.limits.lower, arm.limits.upper, DEFAULT_PENALTY_K)
    np.testing.assert_allclose(e.penalized, P_ref * M_pin, rtol=1e-9, atol=1e-13)
    np.testing.assert_allclose(
        chain.penalized_manipulability(configs, k=3e4), chain.penalty(configs, k=3e4) * e.manipulability
    )


def test_a_large_batch_gives_the_same_numbers_on_every_thread_count(arm, chain):
    """Above the kernel's parallel threshold (4096 rows) the batch is split over threads: the
    poses, Jacobians and C equal the one-thread evaluation exactly, and match Pinocchio."""
    Q = arm.random_q(np.random.default_rng(7), 5000)
    one, every = chain.evaluate(Q, threads=1), chain.evaluate(Q, threads=0)
    for name in ("T_base_ee", "jacobian", "manipulability", "penalty", "penalized"):
        np.testing.assert_array_equal(getattr(every, name), getattr(one, name))
    np.testing.assert_allclose(every.T_base_ee[4321], arm.fk(Q[4321]), atol=1e-12)
    with pytest.raises(InputError, match="threads"):
        chain.evaluate(Q[:2], threads=-1)


# --- inverse kinematics ------------------------------------------------------------------------


@pytest.fixture(scope="module")
def targets(arm, chain):
    rng = np.random.default_rng(77)
    q_true = arm.random_q(rng, 500)
    return q_true, chain.fk(q_true)


def check_solutions(arm, result, T_targets):
    """Every reported success really reaches its target (checked with Pinocchio) within limits."""
    for q, ok, T in zip(result.q, result.success, T_targets, strict=True):
        assert arm.limits.contains(q)
        if ok:
            pos, rot = reached(arm, q, T)
            assert pos <= TOL_POS_M * (1 + 1e-9)
            assert rot <= TOL_ROT_RAD * (1 + 1e-6)


def test_ik_converges_from_a_nearby_seed(arm, chain, targets):
    q_true, T = targets
    rng = np.random.default_rng(5)
    seeds = arm.limits.clip(q_true + rng.normal(0.0, 0.1, q_true.shape))
    result = chain.ik(T, seeds)
    assert result.success.all()
    check_solutions(arm, result, T)
    np.testing.assert_array_less(result.pos_err_m, TOL_POS_M * (1 + 1e-12))
    np.testing.assert_array_less(result.rot_err_rad, TOL_ROT_RAD * (1 + 1e-12))


def test_ik_success_rate_from_mid_range(arm, chain, targets):
    _, T = targets
    mid = 0.5 * (arm.limits.lower + arm.limits.upper)
    result = chain.ik(T, mid, seed=3)
    print(f"IK success from the mid-range seed: {100 * result.success_rate:.1f} % of {len(T)}")
    assert result.success_rate >= 0.99
    check_solutions(arm, result, T)


def test_ik_is_deterministic(arm, chain, targets):
    _, T = targets
    mid = 0.5 * (arm.limits.lower + arm.limits.upper)
    a = chain.ik(T[:60], mid, seed=11)
    b = chain.ik(T[:60], mid, seed=11)
    np.testing.assert_array_equal(a.q, b.q)
    np.testing.assert_array_equal(a.iterations, b.iterations)
    # Each target draws its restarts from its own stream (seed, index in the batch): a batch's
    # first rows do not depend on the rows after them.
    d = chain.ik(T[:30], mid, seed=11)
    np.testing.assert_array_equal(a.q[:30], d.q)


def test_ik_in_threads_matches_sequential(arm, chain, targets):
    # The kernel releases the GIL and keeps no mutable state: concurrent calls agree.
    from concurrent.futures import ThreadPoolExecutor

    _, T = targets
    mid = 0.5 * (arm.limits.lower + arm.limits.upper)
    chunks = [T[i : i + 100] for i in range(0, 400, 100)]
    with ThreadPoolExecutor(max_workers=2) as pool:
        threaded = list(pool.map(lambda chunk: chain.ik(chunk, mid, seed=2), chunks))
    for chunk, result in zip(chunks, threaded, strict=True):
        np.testing.assert_array_equal(result.q, chain.ik(chunk, mid, seed=2).q)


def test_ik_unreachable_target_is_best_effort_inside_limits(arm, chain):
    T = np.eye(4)
    T[:3, 3] = [2.5, 0.0, 1.0]  # far beyond the arm's reach (about 1 m from the shoulder)
    result = chain.ik(T, arm.q_prefer, max_iters=300)
    assert not result.success[0]
    assert arm.limits.contains(result.q[0])
    pos, rot = reached(arm, result.q[0], T)
    assert result.pos_err_m[0] == pytest.approx(pos, abs=1e-9)
    assert result.rot_err_rad[0] == pytest.approx(rot, abs=1e-7)
    assert pos > 1.0


# --- penalized-manipulability search -----------------------------------------------------------


def test_ik_of_a_subset_with_its_streams_is_the_batch_result(arm, chain, targets):
    """Rows solved with their indices in a batch as streams get the batch's results, restarts
    included (the rows with the most restarts are in the subset)."""
    _, T = targets
    mid = 0.5 * (arm.limits.lower + arm.limits.upper)
    batch = chain.ik(T[:120], mid, seed=3)
    rows = np.r_[np.argsort(-batch.restarts)[:10], [7, 50, 99]]
    assert batch.restarts[rows].max() > 0
    subset = chain.ik(T[rows], mid, seed=3, streams=rows)
    for name in ("q", "success", "pos_err_m", "rot_err_rad", "iterations", "restarts"):
        np.testing.assert_array_equal(getattr(subset, name), getattr(batch, name)[rows])
    # Without them, the rows draw other restarts.
    other = chain.ik(T[rows], mid, seed=3)
    assert not np.array_equal(other.q, batch.q[rows])


def test_ik_on_openmp_threads_gives_the_serial_result(arm, chain, targets):
    """Each target is solved alone from its own random stream: the thread count changes nothing."""
    _, T = targets
    mid = 0.5 * (arm.limits.lower + arm.limits.upper)
    serial = chain.ik(T[:200], mid, seed=5)
    for threads in (0, 2, 3):
        parallel = chain.ik(T[:200], mid, seed=5, threads=threads)
        for name in ("q", "success", "pos_err_m", "rot_err_rad", "iterations", "restarts"):
            np.testing.assert_array_equal(getattr(parallel, name), getattr(serial, name))


@pytest.fixture(scope="module")
def candidates(arm, chain):
    rng = np.random.default_rng(99)
    T = chain.fk(arm.random_q(rng, 24, margin=0.2))
    far = np.eye(4)
    far[:3, 3] = [0.0, 3.0, 0.5]
    T[[5, 17]] = far  # two unreachable candidates
    return T


def test_search_ranks_by_c_and_matches_brute_force(arm, chain, candidates):
    result = chain.search(candidates, arm.q_prefer, seed=4)
    assert not result.reachable[5] and not result.reachable[17]
    assert result.reachable.sum() == 22
    lo, hi = arm.limits.lower, arm.limits.upper
    C_ref = np.full(len(candidates), -np.inf)
    for i in np.flatnonzero(result.reachable):
        q = result.q[i]
        pos, rot = reached(arm, q, candidates[i])
        assert pos <= TOL_POS_M * (1 + 1e-9) and rot <= TOL_ROT_RAD * (1 + 1e-6)
        M = arm.manipulability(q)
        P = penalty_reference(q, lo, hi, DEFAULT_PENALTY_K)
        assert result.manipulability[i] == pytest.approx(M, rel=1e-9)
        assert result.penalty[i] == pytest.approx(P, rel=1e-12)
        assert result.penalized[i] == pytest.approx(P * M, rel=1e-9)
        C_ref[i] = P * M
    assert result.best_index == int(np.argmax(C_ref))
    np.testing.assert_array_equal(result.order, np.argsort(-C_ref, kind="stable")[:22])
    assert np.all(np.isnan(result.score[[5, 17]]))
    np.testing.assert_array_equal(result.best_q, result.q[result.best_index])


def test_search_on_openmp_threads_gives_the_serial_result(arm, chain, candidates):
    serial = chain.search(candidates, arm.q_prefer, seed=4)
    parallel = chain.search(candidates, arm.q_prefer, seed=4, threads=2)
    for name in ("q", "reachable", "manipulability", "penalty", "penalized", "score", "order"):
        np.testing.assert_array_equal(getattr(parallel, name), getattr(serial, name))
    assert parallel.best_index == serial.best_index


def test_search_explores_the_self_motion(arm, chain, candidates):
    # The search's first solve per candidate is the plain IK from the seed (same seed, same
    # stream); keeping the best of further solutions on the self-motion can only raise C.
    plain = chain.ik(candidates, arm.q_prefer, seed=4)
    first = chain.penalized_manipulability(plain.q)
    result = chain.search(candidates, arm.q_prefer, seed=4, restarts=8)
    reachable = result.reachable
    assert np.all(result.penalized[reachable] >= first[reachable] - 1e-15)
    assert np.mean(result.penalized[reachable] > first[reachable] * 1.01) > 0.2


def test_search_refinement_climbs_the_self_motion(arm, chain, candidates):
    flat = chain.search(candidates, arm.q_prefer, seed=4, restarts=0, refine_steps=0)
    climbed = chain.search(candidates, arm.q_prefer, seed=4, restarts=0, refine_steps=10)
    np.testing.assert_array_equal(flat.reachable, climbed.reachable)
    reachable = flat.reachable
    assert np.all(climbed.penalized[reachable] >= flat.penalized[reachable])
    assert np.mean(climbed.penalized[reachable]) > 1.1 * np.mean(flat.penalized[reachable])
    for i in np.flatnonzero(reachable):  # still on the candidate pose
        pos, rot = reached(arm, climbed.q[i], candidates[i])
        assert pos <= TOL_POS_M * (1 + 1e-9) and rot <= TOL_ROT_RAD * (1 + 1e-6)


def test_search_finds_nearly_the_brute_force_best_c(arm, chain, candidates):
    # Brute force: 300 IK solutions per candidate from random seeds, the highest C among them.
    chosen = [0, 1, 2, 3, 4, 6, 7, 8]  # reachable ones
    result = chain.search(candidates[chosen], arm.q_prefer, seed=4)
    ratios = []
    for n, i in enumerate(chosen):
        seeds = arm.random_q(np.random.default_rng(100 + i), 300)
        brute = chain.ik(np.repeat(candidates[i : i + 1], 300, axis=0), seeds, restarts=0, max_iters=100)
        C_brute = np.max(chain.penalized_manipulability(brute.q[brute.success]))
        ratios.append(result.penalized[n] / C_brute)
    print(f"search C / brute-force C: {np.round(ratios, 3)}")
    assert np.median(ratios) > 0.98
    assert np.min(ratios) > 0.85


def test_search_without_penalty_ranks_by_manipulability(arm, chain, candidates):
    result = chain.search(candidates, arm.q_prefer, use_penalty=False, seed=4)
    reachable = np.flatnonzero(result.reachable)
    np.testing.assert_allclose(result.score[reachable], result.manipulability[reachable])
    assert result.best_index == reachable[np.argmax(result.manipulability[reachable])]


def test_reach_bound_holds_and_rejects_far_candidates(arm, chain, configs):
    distances = np.linalg.norm(chain.fk(configs)[:, :3, 3] - chain.p_base_joint1, axis=1)
    assert np.all(distances <= chain.reach_m)
    np.testing.assert_allclose(chain.p_base_joint1, arm.chain_parameters["joint_placements"][0][:3, 3])
    T_last_ee = arm.chain_parameters["T_last_ee"]
    p_wrist = (chain.fk(configs) @ np.linalg.inv(T_last_ee))[:, :3, 3]
    assert np.all(np.linalg.norm(p_wrist - chain.p_base_joint1, axis=1) <= chain.wrist_reach_m)
    T = np.tile(np.eye(4), (2, 1, 1))
    T[0, :3, 3] = chain.p_base_joint1 + np.array([chain.reach_m + 0.01, 0.0, 0.0])
    # In reach by position, but the orientation puts the wrist beyond its bound: the gripper
    # points back at the shoulder from just beyond the wrist's reach.
    direction = np.array([1.0, 0.0, 0.0])
    v = T_last_ee[:3, :3].T @ T_last_ee[:3, 3]  # p_ee - p_wrist in the end-effector frame
    R, _ = Rotation.align_vectors([-direction], [v / np.linalg.norm(v)])
    T[1, :3, :3] = R.as_matrix()
    p_wrist = chain.p_base_joint1 + (chain.wrist_reach_m + 0.02) * direction
    T[1, :3, 3] = p_wrist + T[1, :3, :3] @ v
    assert np.linalg.norm(T[1, :3, 3] - chain.p_base_joint1) < chain.reach_m
    result = chain.search(T, arm.q_prefer)
    assert not result.reachable.any()
    np.testing.assert_array_equal(result.q, np.tile(arm.q_prefer, (2, 1)))


def test_search_with_one_seed_per_candidate(arm, chain, candidates):
    # Warm starts: each candidate seeded at the configuration that produced it is solved at once.
    rng = np.random.default_rng(99)
    q_true = arm.random_q(rng, 24, margin=0.2)
    seeds = q_true.copy()
    result = chain.search(candidates, seeds, restarts=0, refine_steps=0)
    reachable = np.ones(24, dtype=bool)
    reachable[[5, 17]] = False
    np.testing.assert_array_equal(result.reachable, reachable)
    np.testing.assert_allclose(result.q[reachable], q_true[reachable], atol=1e-12)
    np.testing.assert_array_equal(result.q[5], seeds[5])  # beyond reach: its own seed, untouched


def test_search_with_nothing_reachable(arm, chain):
    T = np.tile(np.eye(4), (3, 1, 1))
    T[:, :3, 3] = [[3.0, 0, 0], [0, 3.0, 0], [0, 0, 4.0]]
    result = chain.search(T, arm.q_prefer, max_iters=100, ik_restarts=5)
    assert result.best_index is None
    assert result.best_q is None
    assert result.order.shape == (0,)
    assert not result.reachable.any()
    empty = chain.search(np.zeros((0, 4, 4)), arm.q_prefer)
    assert empty.best_index is None and empty.q.shape == (0, 7)


# --- bad input ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "Q, message",
    [
        (np.zeros((5, 6)), r"\(7,\) or \(N, 7\), got \(5, 6\)"),
        (np.zeros((2, 3, 7)), r"got \(2, 3, 7\)"),
        (np.zeros(8), r"got \(8,\)"),
        (np.full((3, 7), np.nan), "non-finite"),
        (np.full(7, np.inf), "non-finite"),
        (np.zeros((2, 7), dtype=complex), "real numbers"),
        (np.array(["a"] * 7), "real numbers"),
    ],
)
def test_bad_configurations_raise_value_error(chain, Q, message):
    for call in (
        chain.fk,
        chain.jacobian,
        chain.manipulability,
        chain.penalty,
        chain.penalized_manipulability,
    ):
        with pytest.raises(ValueError, match=message):
            call(Q)


def test_bad_ik_and_search_arguments_raise_value_error(arm, chain):
    T = chain.fk(arm.q_prefer)
    with pytest.raises(ValueError, match=r"\(4, 4\) or \(N, 4, 4\), got \(3, 4\)"):
        chain.ik(T[:3], arm.q_prefer)
    with pytest.raises(ValueError, match=r"q_seed must be \(7,\) or \(2, 7\), got \(3, 7\)"):
        chain.ik(np.stack([T, T]), np.zeros((3, 7)))
    with pytest.raises(ValueError, match="not a rigid transform"):
        chain.ik(2.0 * T, arm.q_prefer)
    bad = T.copy()
    bad[0, 3] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        chain.search(bad, arm.q_prefer)
    with pytest.raises(ValueError, match=r"q_seed must be \(7,\) or \(1, 7\), got \(2, 7\)"):
        chain.search(T, np.zeros((2, 7)))
    with pytest.raises(ValueError, match="k must be finite and > 0"):
        chain.penalty(arm.q_prefer, k=-1.0)
    with pytest.raises(ValueError, match="tol_pos_m"):
        chain.ik(T, arm.q_prefer, tol_pos_m=0.0)
    with pytest.raises(ValueError, match="restarts"):
        chain.search(T, arm.q_prefer, restarts=-1)
    with pytest.raises(ValueError, match="refine_steps"):
        chain.search(T, arm.q_prefer, refine_steps=1.5)
    with pytest.raises(ValueError, match="threads"):
        chain.ik(T, arm.q_prefer, threads=-1)
    with pytest.raises(ValueError, match=r"streams must be \(2,\), got \(3,\)"):
        chain.ik(np.stack([T, T]), arm.q_prefer, streams=np.arange(3))
    with pytest.raises(ValueError, match="streams must be >= 0"):
        chain.ik(np.stack([T, T]), arm.q_prefer, streams=np.array([0, -1]))
    with pytest.raises(ValueError, match="streams must hold integers"):
        chain.ik(np.stack([T, T]), arm.q_prefer, streams=np.array([0.0, 1.0]))


def test_binding_checks_dtype_shape_and_values(arm):
    """The private binding validates on its own: no crash whatever the wrapper passes."""
    params = arm.chain_parameters
    raw = _core._ArmChain(**params)
    with pytest.raises(ValueError, match="dtype float64, got float32"):
        raw.evaluate(np.zeros((2, 7), dtype=np.float32), 1.0)
    with pytest.raises(ValueError, match=r"Q must be \(N, 7\), got \(2, 5\)"):
        raw.evaluate(np.zeros((2, 5)), 1.0)
    for call in (raw.fk, raw.jacobian):
        with pytest.raises(ValueError, match=r"Q must be \(N, 7\), got \(7,\)"):
            call(np.zeros(7))
        with pytest.raises(ValueError, match="dtype float64, got int64"):
            call(np.zeros((1, 7), dtype=np.int64))
    with pytest.raises(ValueError, match="numpy float64 array"):
        raw.evaluate([[0.0] * 7], 1.0)
    with pytest.raises(ValueError, match="non-finite"):
        raw.evaluate(np.full((1, 7), np.nan), 1.0)
    with pytest.raises(ValueError, match=r"T_targets must be \(N, 4, 4\), got \(4, 4\)"):
        raw.ik(np.eye(4), arm.q_prefer[None], _core._IkOptions())
    # Non-contiguous input is accepted and read correctly.
    Q = np.asfortranarray(arm.random_q(np.random.default_rng(1), 5))
    np.testing.assert_allclose(
        raw.evaluate(Q, 1.0).manipulability, [arm.manipulability(q) for q in Q], rtol=1e-9
    )
    with pytest.raises(ValueError, match=r"joint_placements must be \(7, 4, 4\), got \(6, 4, 4\)"):
        _core._ArmChain(**{**params, "joint_placements": params["joint_placements"][:6]})
    with pytest.raises(ValueError, match="lower < upper"):
        _core._ArmChain(**{**params, "lower": params["upper"]})
    skewed = params["joint_placements"].copy()
    skewed[2, 0, 1] += 0.1
    with pytest.raises(ValueError, match="joint 3 placement"):
        _core._ArmChain(**{**params, "joint_placements": skewed})
    assert "IkBatchResult(n=1" in repr(raw.ik(np.eye(4)[None], arm.q_prefer[None], _core._IkOptions()))
