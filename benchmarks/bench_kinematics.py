"""Arm-chain kernels against the obvious alternative, a Pinocchio Python loop, in the same run.

Run: ``python -m pytest benchmarks/bench_kinematics.py --benchmark-only -s``
(``-s`` prints per-configuration / per-target figures and success rates). On a machine shared
with other work, ``--benchmark-timer time.process_time`` counts CPU time instead of wall time;
the ratios between kernel and Pinocchio loop are what to read either way.
"""

import time

import numpy as np
import pinocchio as pin
import pytest

from sharedgrasp.kinematics.chain import DEFAULT_PENALTY_K, ArmChain

N_BATCH = 20_000
N_LOOP = 2_000
N_IK = 1_000
TOL_POS_M = 1e-3
TOL_ROT_RAD = np.deg2rad(0.5)


@pytest.fixture(scope="module")
def chain(arm):
    return ArmChain.from_model(arm)


@pytest.fixture(scope="module")
def mid(arm):
    return 0.5 * (arm.limits.lower + arm.limits.upper)


@pytest.fixture(scope="module")
def ik_targets(arm, chain):
    q_true = arm.random_q(np.random.default_rng(7), N_IK)
    return q_true, chain.fk(q_true)


def report(benchmark, what: str, per: float, unit: str = "us"):
    benchmark.extra_info[what] = per
    print(f"\n{what}: {per:.3f} {unit}")


# --- FK + Jacobian + C per configuration -------------------------------------------------------


def pinocchio_fk_jacobian_c(arm, Q, k):
    """What one would write without the kernel: Pinocchio per configuration, numpy for eq. 8-10."""
    model, data, fid = arm.model, arm.data, arm.ee_frame_id
    lo, hi = arm.limits.lower, arm.limits.upper
    C = np.empty(len(Q))
    for i, q in enumerate(Q):
        J = pin.computeFrameJacobian(model, data, q, fid, pin.LOCAL_WORLD_ALIGNED)
        pin.updateFramePlacement(model, data, fid)
        M = np.sqrt(max(np.linalg.det(J @ J.T), 0.0))
        P = 1.0 - np.exp(-k * np.prod((q - lo) * (hi - q) / (hi - lo) ** 2))
        C[i] = P * M
    return C


@pytest.mark.parametrize("threads", [1, 0], ids=["one_thread", "all_cores"])
def test_fk_jacobian_c_kernel(benchmark, arm, chain, threads):
    """The batch kernel on one thread and on every core (OpenMP over the batch); same numbers."""
    Q = arm.random_q(np.random.default_rng(1), N_BATCH)
    e = benchmark(chain.evaluate, Q, DEFAULT_PENALTY_K, threads=threads)
    np.testing.assert_array_equal(e.penalized, chain.evaluate(Q, DEFAULT_PENALTY_K, threads=1).penalized)
    report(
        benchmark,
        f"kernel FK+J+C per configuration, threads={threads or 'all'}",
        benchmark.stats["median"] / N_BATCH * 1e6,
    )


def test_c_only_kernel(benchmark, arm, chain):
    Q = arm.random_q(np.random.default_rng(1), N_BATCH)
    benchmark(chain.penalized_manipulability, Q)
    report(
        benchmark,
        "kernel C only (no pose/Jacobian output) per configuration",
        benchmark.stats["median"] / N_BATCH * 1e6,
    )


def test_fk_jacobian_c_pinocchio_loop(benchmark, arm, chain):
    Q = arm.random_q(np.random.default_rng(1), N_LOOP)
    C = benchmark(pinocchio_fk_jacobian_c, arm, Q, DEFAULT_PENALTY_K)
    np.testing.assert_allclose(C, chain.penalized_manipulability(Q), rtol=1e-8, atol=1e-13)
    report(
        benchmark, "Pinocchio Python loop FK+J+C per configuration", benchmark.stats["median"] / N_LOOP * 1e6
    )


# --- batched IK --------------------------------------------------------------------------------


def per_target_median_us(chain, T, seeds):
    """Median wall time of single-target calls through the binding [us], and the same call's
    overhead measured on a target already solved at its seed (0 iterations)."""
    raw, options = chain._chain, chain._ik_options(TOL_POS_M, TOL_ROT_RAD, 1000, 40, 0)
    times = []
    for i in range(len(T)):
        Ti, si = T[i : i + 1], seeds[i : i + 1] if len(seeds) > 1 else seeds
        t0 = time.perf_counter()
        raw.ik(Ti, si, options)
        times.append(time.perf_counter() - t0)
    q0 = np.ascontiguousarray(seeds[:1])
    T0 = chain.fk(q0)
    overhead = []
    for _ in range(len(T)):
        t0 = time.perf_counter()
        raw.ik(T0, q0, options)
        overhead.append(time.perf_counter() - t0)
    return np.median(times) * 1e6, np.median(overhead) * 1e6


def test_ik_from_mid_range(benchmark, chain, ik_targets, mid):
    _, T = ik_targets
    result = benchmark.pedantic(chain.ik, args=(T, mid), rounds=3, iterations=1)
    median_us, overhead_us = per_target_median_us(chain, T, mid[None])
    benchmark.extra_info["success_rate"] = result.success_rate
    print(
        f"\nIK from mid-range: success {100 * result.success_rate:.2f} % of {len(T)}, "
        f"median {np.median(result.iterations):.0f} iterations (p99 {np.percentile(result.iterations, 99):.0f}), "
        f"batch mean {benchmark.stats['median'] / len(T) * 1e6:.1f} us/target, "
        f"per-target median {median_us:.1f} us including {overhead_us:.1f} us call overhead"
    )


def test_ik_warm_start(benchmark, arm, chain, ik_targets):
    q_true, T = ik_targets
    seeds = arm.limits.clip(q_true + np.random.default_rng(3).normal(0.0, 0.02, q_true.shape))
    result = benchmark.pedantic(chain.ik, args=(T, seeds), rounds=5, iterations=1)
    median_us, overhead_us = per_target_median_us(chain, T, seeds)
    print(
        f"\nIK warm-started (seed = solution + N(0, 0.02 rad)): success {100 * result.success_rate:.2f} %, "
        f"median {np.median(result.iterations):.0f} iterations, batch mean "
        f"{benchmark.stats['median'] / len(T) * 1e6:.2f} us/target, per-target median {median_us:.2f} us "
        f"including {overhead_us:.2f} us call overhead"
    )


def pinocchio_dls_ik(arm, T_target, q_seed, max_iters=200):
    """The same damped-least-squares step in numpy over Pinocchio (no restarts)."""
    model, data, fid = arm.model, arm.data, arm.ee_frame_id
    lo, hi = arm.limits.lower, arm.limits.upper
    target = pin.SE3(T_target[:3, :3], T_target[:3, 3])
    q = np.clip(q_seed, lo, hi)
    for _ in range(max_iters):
        J = pin.computeFrameJacobian(model, data, q, fid, pin.LOCAL_WORLD_ALIGNED)
        pin.updateFramePlacement(model, data, fid)
        T = data.oMf[fid]
        e = np.concatenate([target.translation - T.translation, pin.log3(target.rotation @ T.rotation.T)])
        if np.linalg.norm(e[:3]) <= TOL_POS_M and np.linalg.norm(e[3:]) <= TOL_ROT_RAD:
            return q, True
        lam2 = 1e-4 + 0.05 * (e @ e)
        dq = J.T @ np.linalg.solve(J @ J.T + lam2 * np.eye(6), e)
        dq *= min(1.0, 1.0 / np.abs(dq).max())
        q = np.clip(q + dq, lo, hi)
    return q, False


def test_ik_pinocchio_python_loop(benchmark, arm, ik_targets, mid):
    _, T = ik_targets
    T = T[:200]

    def run():
        return [pinocchio_dls_ik(arm, Ti, mid) for Ti in T]

    out = benchmark.pedantic(run, rounds=1, iterations=1)
    rate = np.mean([ok for _, ok in out])
    print(
        f"\nPinocchio Python DLS loop from mid-range (no restarts): success {100 * rate:.1f} % of {len(T)}, "
        f"mean {benchmark.stats['median'] / len(T) * 1e6:.0f} us/target"
    )


# --- penalized-manipulability search over grasp candidates ------------------------------------


def grasp_candidates(n_azimuth=40, heights=(0.78, 0.80, 0.82, 0.84, 0.86)):
    """Side grasps of an upright bottle at (0.74, -0.07) [m]: approach x horizontal toward the
    axis from every azimuth, closing axis y horizontal, z = x cross y up (GPD convention)."""
    poses = []
    for z in heights:
        for azimuth in np.linspace(-np.pi, np.pi, n_azimuth, endpoint=False):
            x = -np.array([np.cos(azimuth), np.sin(azimuth), 0.0])
            y = np.array([-x[1], x[0], 0.0])
            T = np.eye(4)
            T[:3, :3] = np.column_stack([x, y, np.cross(x, y)])
            T[:3, 3] = [0.74, -0.07, z]
            poses.append(T)
    return np.stack(poses)


def test_search_200_candidates(benchmark, arm, chain):
    T = grasp_candidates()
    result = benchmark.pedantic(chain.search, args=(T, arm.q_prefer), rounds=3, iterations=1)
    no_penalty = chain.search(T, arm.q_prefer, use_penalty=False)
    best = result.best_index
    C = result.penalized[result.reachable]
    print(
        f"\nsearch over {len(T)} candidates (defaults): {benchmark.stats['median'] * 1e3:.1f} ms "
        f"({benchmark.stats['median'] / len(T) * 1e6:.0f} us/candidate), reachable {result.reachable.sum()}, "
        f"best C {result.penalized[best]:.4f} (M {result.manipulability[best]:.4f}, P {result.penalty[best]:.3f}), "
        f"mean C over reachable {C.mean():.4f}; "
        f"without penalty: best M {no_penalty.manipulability[no_penalty.best_index]:.4f}, "
        f"its P {no_penalty.penalty[no_penalty.best_index]:.3f}"
    )


def test_search_pinocchio_python_loop(benchmark, arm):
    """Pinocchio loop over the same candidates: IK from the seed, then M, P, C; no self-motion."""
    T = grasp_candidates()
    lo, hi = arm.limits.lower, arm.limits.upper

    def run():
        best, best_c = None, -1.0
        for i, Ti in enumerate(T):
            q, ok = pinocchio_dls_ik(arm, Ti, arm.q_prefer)
            if ok:
                c = arm.manipulability(q) * (
                    1.0 - np.exp(-DEFAULT_PENALTY_K * np.prod((q - lo) * (hi - q) / (hi - lo) ** 2))
                )
                best, best_c = (i, c) if c > best_c else (best, best_c)
        return best, best_c

    best, best_c = benchmark.pedantic(run, rounds=1, iterations=1)
    print(
        f"\nPinocchio Python loop over {len(T)} candidates (one IK each, no self-motion): "
        f"{benchmark.stats['median'] * 1e3:.0f} ms, best C {best_c:.4f} at {best}"
    )


def test_search_200_candidates_refine_only(benchmark, arm, chain):
    """No random starts, only the climb along the self-motion: the fast setting for large sweeps."""
    T = grasp_candidates()
    result = benchmark.pedantic(
        chain.search, args=(T, arm.q_prefer), kwargs={"restarts": 0}, rounds=3, iterations=1
    )
    C = result.penalized[result.reachable]
    print(
        f"\nsearch over {len(T)} candidates, restarts=0, refine_steps=10: {benchmark.stats['median'] * 1e3:.1f} ms, "
        f"best C {result.penalized[result.best_index]:.4f}, mean C over reachable {C.mean():.4f}"
    )


def test_search_200_candidates_no_self_motion(benchmark, arm, chain):
    """The kernel doing what the Pinocchio loop does (one IK per candidate): the like-for-like ratio."""
    T = grasp_candidates()
    kwargs = {"restarts": 0, "refine_steps": 0}
    result = benchmark.pedantic(chain.search, args=(T, arm.q_prefer), kwargs=kwargs, rounds=3, iterations=1)
    print(
        f"\nsearch over {len(T)} candidates, one IK each (restarts=0, refine_steps=0): "
        f"{benchmark.stats['median'] * 1e3:.2f} ms, reachable {result.reachable.sum()}, "
        f"best C {result.penalized[result.best_index]:.4f}"
    )
