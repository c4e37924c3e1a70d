"""Grasp selection by joint-limit-penalised manipulability (paper section III.B, eq. 8-10).

For every candidate at once the C++ search (:class:`sharedgrasp.kinematics.chain.ArmChain`)
solves the inverse kinematics from the current or preferred configuration and, over random
restarts on the self-motion manifold, keeps the solution with the best ranking value: the
penalised manipulability ``C = P M`` (eq. 10) with the penalty, Yoshikawa's ``M`` (eq. 8)
without it (Fig. 5). Unreachable candidates are rejected; so are arm configurations whose links
intersect the table (coal, :class:`~sharedgrasp.grasping.collision.ArmTableChecker`). The result
is explicit: ``SelectionResult.best is None`` with the counts of why, never an exception.

The scale ``k`` of eq. (9) is the kinematics layer's
:data:`~sharedgrasp.kinematics.chain.DEFAULT_PENALTY_K` (Simox's single-joint k = 50 rescaled to
seven joints; see there), one source for the selection and the heatmap.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from sharedgrasp.errors import ConfigError, InputError
from sharedgrasp.grasping.collision import ArmTableChecker, TableBox
from sharedgrasp.kinematics.chain import DEFAULT_PENALTY_K
from sharedgrasp.kinematics.model import ArmModel

N_JOINTS = 7
REJECTIONS: tuple[str, ...] = ("invalid_pose", "unreachable", "arm_table_collision")


@dataclass(frozen=True)
class SelectionConfig:
    """k : eq. (9) scale; use_penalty : rank by C (eq. 10) or by M (eq. 8); restarts : IK solves
    per reachable candidate from random configurations (the C-maximising self-motion search);
    seed : their seed; max_iters, ik_restarts : IK budget per candidate and restarts on stall;
    threads : OpenMP threads of the C++ search over the candidates (0: all cores; any count
    gives the same result)."""

    k: float = DEFAULT_PENALTY_K
    use_penalty: bool = True
    restarts: int = 8
    seed: int = 0
    max_iters: int = 1000
    ik_restarts: int = 40
    threads: int = 1

    def validate(self) -> None:
        if not (math.isfinite(self.k) and self.k > 0.0):
            raise ConfigError(f"k must be a positive number, got {self.k}")
        if self.restarts < 0:
            raise ConfigError(f"restarts must be >= 0, got {self.restarts}")
        if self.threads < 0:
            raise ConfigError(f"threads must be >= 0 (0: all cores), got {self.threads}")


class SearchLike(Protocol):
    """What the search returns per candidate: q (K, 7), reachable (K,), and at q the
    manipulability M (eq. 8), penalty P (eq. 9) and penalized C = P M (eq. 10), each (K,)."""

    q: np.ndarray
    reachable: np.ndarray
    manipulability: np.ndarray
    penalty: np.ndarray
    penalized: np.ndarray


class ChainLike(Protocol):
    """The batched search (:meth:`sharedgrasp.kinematics.chain.ArmChain.search`)."""

    def search(self, T_candidates: np.ndarray, q_seed: np.ndarray, *, k: float, use_penalty: bool,
               restarts: int, seed: int, max_iters: int, ik_restarts: int, threads: int) -> SearchLike: ...  # fmt: skip


@dataclass(frozen=True)
class RankedGrasp:
    """One feasible grasp: candidate ``index``, its pose, the arm solution and eq. 8-10 values."""

    index: int
    T_base_grasp: np.ndarray
    q: np.ndarray
    M: float
    P: float
    C: float
    score: float  # the ranking value: C with the penalty, M without


@dataclass
class SelectionResult:
    """best : the best feasible grasp or None; ranked : feasible grasps, best first (all of them,
    or only the best when the search stopped at the first collision-free one); counts : how
    many candidates were given and why each rejected one was."""

    best: RankedGrasp | None
    ranked: list[RankedGrasp]
    counts: dict[str, int]
    use_penalty: bool
    k: float
    search: SearchLike | None = field(default=None, repr=False)


def penalty(q: np.ndarray, lower: np.ndarray, upper: np.ndarray, k: float) -> np.ndarray:
    """Joint-limit penalty P (eq. 9) of configurations ``q`` (..., 7); 0 at and beyond a limit."""
    q = np.asarray(q, dtype=float)
    f = np.clip((q - lower) * (upper - q), 0.0, None) / (upper - lower) ** 2
    return 1.0 - np.exp(-k * np.prod(f, axis=-1))  # eq. (9)


def check_candidate_poses(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(T as (K, 4, 4) float, mask of valid poses): finite, rotation orthonormal, last row 0 0 0 1."""
    T = np.asarray(T, dtype=float)
    if T.ndim != 3 or T.shape[1:] != (4, 4):
        raise InputError(f"candidate poses must be (K, 4, 4), got {T.shape}")
    finite = np.all(np.isfinite(T.reshape(len(T), 16)), axis=1)
    Ts = np.where(finite[:, None, None], T, np.eye(4))
    R = Ts[:, :3, :3]
    ortho = np.all(np.abs(np.einsum("kji,kjl->kil", R, R) - np.eye(3)) < 1e-6, axis=(1, 2))
    ortho &= np.linalg.det(R) > 0.0
    last = np.all(np.abs(Ts[:, 3] - [0.0, 0.0, 0.0, 1.0]) < 1e-9, axis=1)
    return Ts, finite & ortho & last


class GraspSelector:
    """Ranks grasp candidates by eq. 8-10 and rejects unreachable and table-colliding arm solutions.

    Parameters
    ----------
    arm : the arm model (limits, preferred posture, link geometry).
    chain : the batched search (``ArmChain.from_model(arm)``; built here when omitted).
    config : k, penalty on/off, restarts, seed.
    """

    def __init__(self, arm: ArmModel, chain: ChainLike | None = None, config: SelectionConfig | None = None):
        self.arm = arm
        self.config = config or SelectionConfig()
        self.config.validate()
        if chain is None:
            from sharedgrasp.kinematics.chain import ArmChain

            chain = ArmChain.from_model(arm)
        self.chain = chain
        self.table_checker = ArmTableChecker(arm)

    def select(
        self,
        T_base_grasp: np.ndarray,
        *,
        q_seed: np.ndarray | None = None,
        table: TableBox | None = None,
        rank_all: bool = True,
    ) -> SelectionResult:
        """Select among candidate poses ``T_base_grasp`` (K, 4, 4).

        q_seed : the current arm configuration (7,) [rad]; the preferred posture when omitted.
        table : the support table the arm must not touch; ``None``: no check.
        rank_all : check every reachable candidate for table collisions (the full ranked list);
            ``False`` stops at the best collision-free one.
        """
        cfg = self.config
        T, valid = check_candidate_poses(T_base_grasp)
        q0 = self.arm.q_prefer if q_seed is None else self.arm.check_q(q_seed)
        counts = {"candidates": len(T), **{r: 0 for r in REJECTIONS}, "feasible": 0}
        counts["invalid_pose"] = int((~valid).sum())
        idx = np.flatnonzero(valid)
        if len(idx) == 0:
            return SelectionResult(None, [], counts, cfg.use_penalty, cfg.k)
        res = self.chain.search(
            T[idx], q0, k=cfg.k, use_penalty=cfg.use_penalty, restarts=cfg.restarts, seed=cfg.seed,
            threads=cfg.threads,
        )  # fmt: skip
        reachable = np.asarray(res.reachable, dtype=bool)
        counts["unreachable"] = int((~reachable).sum())
        M, P, C = (np.asarray(v, dtype=float) for v in (res.manipulability, res.penalty, res.penalized))
        score = C if cfg.use_penalty else M
        order = [int(j) for j in np.flatnonzero(reachable)[np.argsort(-score[reachable], kind="stable")]]
        ranked: list[RankedGrasp] = []
        for j in order:
            q = np.asarray(res.q[j], dtype=float)
            if table is not None and self.table_checker.collides(q, table):
                counts["arm_table_collision"] += 1
                continue
            ranked.append(RankedGrasp(int(idx[j]), T[idx[j]].copy(), q.copy(), float(M[j]), float(P[j]), float(C[j]),
                                      float(score[j])))  # fmt: skip
            if not rank_all:
                break
        counts["feasible"] = len(ranked)
        return SelectionResult(ranked[0] if ranked else None, ranked, counts, cfg.use_penalty, cfg.k, res)


@dataclass
class ReferenceSearchResult:
    """The fields of the C++ search result that selection reads (see :class:`SearchLike`)."""

    q: np.ndarray
    reachable: np.ndarray
    manipulability: np.ndarray
    penalty: np.ndarray
    penalized: np.ndarray


class PinocchioSearch:
    """The same search as a Pinocchio Python loop: damped least squares IK per candidate from the
    seed and from ``restarts`` random configurations, keeping the best-ranked converged solution.

    The reference the C++ search is benchmarked and cross-checked against; slow by design.
    """

    def __init__(self, arm: ArmModel, *, tol_pos_m: float = 1e-3, tol_rot_rad: float = math.radians(0.5),
                 max_iters: int = 200, damping: float = 1e-4):  # fmt: skip
        self.arm = arm
        self.tol_pos_m, self.tol_rot_rad = tol_pos_m, tol_rot_rad
        self.max_iters, self.damping = max_iters, damping

    def ik(
        self, T_target: np.ndarray, q: np.ndarray, max_iters: int | None = None
    ) -> tuple[np.ndarray, bool]:
        import pinocchio as pin

        arm, lo, hi = self.arm, self.arm.limits.lower, self.arm.limits.upper
        target = pin.SE3(T_target[:3, :3], T_target[:3, 3])
        q = np.clip(np.asarray(q, dtype=float), lo, hi)
        for _ in range(max_iters or self.max_iters):
            pin.framesForwardKinematics(arm.model, arm.data, q)
            cur = arm.data.oMf[arm.ee_frame_id]
            e_p = target.translation - cur.translation
            e_r = pin.log3(target.rotation @ cur.rotation.T)
            if np.linalg.norm(e_p) < self.tol_pos_m and np.linalg.norm(e_r) < self.tol_rot_rad:
                return q, True
            J = pin.computeFrameJacobian(arm.model, arm.data, q, arm.ee_frame_id, pin.LOCAL_WORLD_ALIGNED)
            e = np.r_[e_p, e_r]
            dq = J.T @ np.linalg.solve(J @ J.T + (self.damping + 0.1 * e @ e) * np.eye(6), e)
            q = np.clip(q + np.clip(dq, -1.0, 1.0), lo, hi)
        return q, False

    def search(self, T_candidates: np.ndarray, q_seed: np.ndarray, *, k: float, use_penalty: bool,
               restarts: int, seed: int, max_iters: int | None = None, ik_restarts: int = 0,
               threads: int = 1) -> ReferenceSearchResult:  # fmt: skip
        """IK from ``q_seed`` and from ``restarts`` random configurations per candidate (``max_iters``
        per solve, default the constructor's; ``ik_restarts`` is not used: each solve is one attempt;
        ``threads`` neither: the loop is Python's)."""
        arm = self.arm
        rng = np.random.default_rng(seed)
        K = len(T_candidates)
        out_q, reach = np.zeros((K, N_JOINTS)), np.zeros(K, dtype=bool)
        M, P, C = np.zeros(K), np.zeros(K), np.zeros(K)
        for i, T in enumerate(T_candidates):
            best = -np.inf
            for s in range(restarts + 1):
                start = q_seed if s == 0 else arm.random_q(rng)
                q, ok = self.ik(T, start, max_iters)
                if not ok:
                    continue
                m = arm.manipulability(q)
                p = float(penalty(q, arm.limits.lower, arm.limits.upper, k))
                value = p * m if use_penalty else m
                if value > best:
                    best, out_q[i], reach[i], M[i], P[i], C[i] = value, q, True, m, p, p * m
        return ReferenceSearchResult(out_q, reach, M, P, C)
