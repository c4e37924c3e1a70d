"""The arm as a serial chain in C++: batched FK, Jacobian, manipulability, penalty, IK and search.

A thin wrapper over ``sharedgrasp._core._ArmChain`` (``cpp/kinematics.h``). The chain is built
from :attr:`ArmModel.chain_parameters`, so no robot number is typed in twice. Every method takes
one configuration ``q`` of shape (7,) or a batch ``Q`` of shape (N, 7) [rad], and poses as 4x4
homogeneous ``T_base_<frame>`` matrices in the robot base frame.

Equations (Zhu et al., IEEE Access 2023): manipulability ``M = sqrt(det(J J^T))`` (eq. 8),
joint-limit penalty ``P = 1 - exp(-k prod_j (q_j - l_j^-)(l_j^+ - q_j) / (l_j^+ - l_j^-)^2)``
(eq. 9) and penalized manipulability ``C = P M`` (eq. 10).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sharedgrasp import _core
from sharedgrasp.errors import InputError
from sharedgrasp.kinematics.model import ArmModel

N_JOINTS = 7

# Scaling k of eq. (9). The penalty comes from Vahrenkamp, Asfour, Metta, Sandini and Dillmann,
# "Manipulability analysis", IEEE-RAS Humanoids 2012 (after Tsai, "Robot Analysis", Wiley 1999);
# Simox, their library, uses k = 50. Each factor of the product is x (1 - x) for x the joint's
# position in its range, at most 1/4 at mid-range, so with 7 joints the product is at most
# 4^-7 = 6.1e-5 and k = 50 gives P <= 0.003 everywhere: C would be M scaled by almost nothing.
# We keep Simox's k for the behaviour of one joint and rescale by the other six: with
# k = 50 * 4^6 = 204800, a configuration whose other joints sit at mid-range has exactly the
# single-joint Simox penalty 1 - exp(-50 x (1 - x)) in the remaining joint (P = 0.91 at 5 % of
# the range from a limit, 0.39 at 1 %), and P = 1 - exp(-12.5) = 1 - 4e-6 with every joint at
# mid-range. Configurations with several joints off-centre are penalised multiplicatively (all
# seven at a quarter of their range: P = 0.81). DESIGN.md, "The heatmap's definitions": M never
# exceeds about 0.1 on this arm, so C > 0.05 needs P > 0.5 and a well-centred configuration.
SIMOX_PENALTY_K = 50.0
DEFAULT_PENALTY_K = SIMOX_PENALTY_K * 4.0 ** (N_JOINTS - 1)

# IK and search defaults live with the kernel (cpp/kinematics.h, IkOptions / SearchOptions):
# 1 mm / 0.5 degree, 1000 iterations and 40 restarts per target; 32 self-motion samples and 10
# refinement steps per reachable candidate.
_IK_DEFAULTS = _core._IkOptions()
_SEARCH_DEFAULTS = _core._SearchOptions()
DEFAULT_TOL_POS_M = _IK_DEFAULTS.tol_pos_m
DEFAULT_TOL_ROT_RAD = _IK_DEFAULTS.tol_rot_rad
DEFAULT_IK_MAX_ITERS = _IK_DEFAULTS.max_iters
DEFAULT_IK_RESTARTS = _IK_DEFAULTS.restarts
DEFAULT_SELF_MOTION_SAMPLES = _SEARCH_DEFAULTS.self_motion_samples
DEFAULT_REFINE_STEPS = _SEARCH_DEFAULTS.refine_steps
# The search's IK budget per candidate is smaller than ik()'s: unreachable candidates (grasps
# from behind the object, say) spend the whole budget, reachable ones rarely need much. From the
# preferred posture, 300 iterations and 20 restarts reach 99.9 % of 3,000 random reachable
# targets (ik()'s 1000 and 40: 100 %) and every one of 172 reachable side grasps of a bottle.
SEARCH_MAX_ITERS = 300
SEARCH_IK_RESTARTS = 20


@dataclass(frozen=True)
class ChainEvaluation:
    """FK, Jacobian and the manipulability measures of a batch of N configurations."""

    T_base_ee: np.ndarray  # (N, 4, 4)
    jacobian: np.ndarray  # (N, 6, 7), [linear; angular] in the base frame
    manipulability: np.ndarray  # (N,) M, eq. (8)
    penalty: np.ndarray  # (N,) P, eq. (9)
    penalized: np.ndarray  # (N,) C = P M, eq. (10)


@dataclass(frozen=True)
class IkBatchResult:
    """Per-target result of :meth:`ArmChain.ik`.

    ``q`` (N, 7) [rad] is the solution, or for a failed target the best configuration found
    (inside the joint limits); ``success`` (N,) bool; ``pos_err_m`` (N,) [m] and ``rot_err_rad``
    (N,) [rad] the remaining errors at ``q``; ``iterations`` and ``restarts`` (N,) int.
    """

    q: np.ndarray
    success: np.ndarray
    pos_err_m: np.ndarray
    rot_err_rad: np.ndarray
    iterations: np.ndarray
    restarts: np.ndarray

    @property
    def success_rate(self) -> float:
        return float(np.mean(self.success)) if len(self.success) else 0.0


@dataclass(frozen=True)
class SearchResult:
    """Per-candidate result of :meth:`ArmChain.search`, with the ranking.

    ``q`` (N, 7) [rad] the kept joint solution per candidate (best effort when unreachable);
    ``reachable`` (N,) bool; ``manipulability`` M, ``penalty`` P and ``penalized`` C = P M (N,)
    at ``q``; ``score`` (N,) the ranking value (C with the penalty, M without; NaN when
    unreachable); ``order`` (R,) int the reachable candidates, best first; ``best_index`` the
    first of them, or None when no candidate is reachable.
    """

    q: np.ndarray
    reachable: np.ndarray
    manipulability: np.ndarray
    penalty: np.ndarray
    penalized: np.ndarray
    score: np.ndarray
    order: np.ndarray
    best_index: int | None
    k: float
    use_penalty: bool

    @property
    def best_q(self) -> np.ndarray | None:
        """Joint solution (7,) [rad] of the best candidate, or None."""
        return None if self.best_index is None else self.q[self.best_index].copy()


def _float_array(value, name: str) -> np.ndarray:
    array = np.asarray(value)
    if array.dtype.kind not in "fiu":
        raise InputError(f"{name} must hold real numbers, got dtype {array.dtype}")
    array = np.ascontiguousarray(array, dtype=np.float64)
    if not np.all(np.isfinite(array)):
        raise InputError(f"{name} contains non-finite values (NaN or inf)")
    return array


def _configs(Q, name: str = "Q") -> tuple[np.ndarray, bool]:
    """(N, 7) float64 batch and whether the input was a single (7,) configuration."""
    Q = _float_array(Q, name)
    if Q.shape == (N_JOINTS,):
        return Q[None, :], True
    if Q.ndim != 2 or Q.shape[1] != N_JOINTS:
        raise InputError(f"{name} must be ({N_JOINTS},) or (N, {N_JOINTS}), got {Q.shape}")
    return Q, False


def _kernel(fn, *args):
    """Call the C++ chain; its ValueErrors (a non-rigid pose, a bad option) become InputErrors."""
    try:
        return fn(*args)
    except ValueError as exc:
        raise InputError(str(exc)) from exc


def _poses(T, name: str) -> np.ndarray:
    T = _float_array(T, name)
    if T.shape == (4, 4):
        return T[None]
    if T.ndim != 3 or T.shape[1:] != (4, 4):
        raise InputError(f"{name} must be (4, 4) or (N, 4, 4), got {T.shape}")
    return T


def _positive(value: float, name: str) -> float:
    try:
        value = float(value)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name} must be a number > 0, got {value!r}") from exc
    if not np.isfinite(value) or value <= 0.0:
        raise InputError(f"{name} must be finite and > 0, got {value}")
    return value


def _count(value: int, name: str, upper: int = 2**31 - 1) -> int:
    """A non-negative integer the kernel can hold (int32 counts; the seed is 64-bit)."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not 0 <= value <= upper:
        raise InputError(f"{name} must be an integer in [0, {upper}], got {value!r}")
    return int(value)


class ArmChain:
    """The 7-DOF arm as a serial revolute chain, evaluated in C++ over batches.

    Parameters
    ----------
    joint_placements : (7, 4, 4) placement of each joint in its parent joint's frame.
    axes : (7, 3) joint axes in the joint frames.
    T_last_ee : (4, 4) end-effector frame in the last joint's frame.
    lower, upper : (7,) joint limits [rad].
    """

    def __init__(self, joint_placements, axes, T_last_ee, lower, upper):
        self._chain = _core._ArmChain(
            _float_array(joint_placements, "joint_placements"),
            _float_array(axes, "axes"),
            _float_array(T_last_ee, "T_last_ee"),
            _float_array(lower, "lower"),
            _float_array(upper, "upper"),
        )
        self.lower = self._chain.lower  # (7,) [rad]
        self.upper = self._chain.upper  # (7,) [rad]
        # Targets farther than reach_m [m] from p_base_joint1 (joint 1's origin, fixed in the
        # base frame) are unreachable: the bound is the sum of the link offsets after joint 1.
        # The last joint's origin, which a target pose fixes (T_target T_last_ee^-1), must lie
        # within wrist_reach_m of it: that also rejects orientations that put the wrist too far.
        self.reach_m = float(self._chain.reach_m)
        self.wrist_reach_m = float(self._chain.wrist_reach_m)
        self.p_base_joint1 = self._chain.p_base_joint1

    @classmethod
    def from_model(cls, arm: ArmModel) -> ArmChain:
        """The chain of ``arm`` (its :attr:`ArmModel.chain_parameters`)."""
        return cls(**arm.chain_parameters)

    def evaluate(self, Q, k: float = DEFAULT_PENALTY_K, *, threads: int = 0) -> ChainEvaluation:
        """FK, Jacobian, M (eq. 8), P (eq. 9) and C (eq. 10) of ``Q`` (N, 7) [rad] in one pass.

        A batch of 4096 configurations or more is split over ``threads`` OpenMP threads (0: all
        cores; 1 inside processes that already share the cores); the result does not depend on it.
        """
        Q, _ = _configs(Q)
        e = self._chain.evaluate(Q, _positive(k, "k"), True, True, _count(threads, "threads", 1024))
        return ChainEvaluation(e.T_base_ee, e.jacobian, e.manipulability, e.penalty, e.penalized)

    def _scalars(self, Q, k: float):
        Q, single = _configs(Q)
        return self._chain.evaluate(Q, _positive(k, "k"), False, False), single

    def fk(self, Q) -> np.ndarray:
        """End-effector pose ``T_base_ee``: (4, 4) for q (7,), (N, 4, 4) for Q (N, 7) [rad]."""
        Q, single = _configs(Q)
        T = self._chain.fk(Q)
        return T[0] if single else T

    def jacobian(self, Q) -> np.ndarray:
        """Geometric Jacobian, [linear; angular] in the base frame (Pinocchio LOCAL_WORLD_ALIGNED).

        Returns (6, 7) for q (7,), (N, 6, 7) for Q (N, 7) [rad]; rows [m/rad] then [rad/rad].
        """
        Q, single = _configs(Q)
        J = self._chain.jacobian(Q)
        return J[0] if single else J

    def manipulability(self, Q) -> np.ndarray | float:
        """Yoshikawa manipulability ``M = sqrt(det(J J^T))`` (eq. 8): float for q, (N,) for Q."""
        e, single = self._scalars(Q, 1.0)
        return float(e.manipulability[0]) if single else e.manipulability

    def penalty(self, Q, k: float = DEFAULT_PENALTY_K) -> np.ndarray | float:
        """Joint-limit penalty P (eq. 9) in [0, 1): float for q, (N,) for Q.

        Each factor of the product is clamped at 0, so P = 0 at or beyond a limit.
        """
        e, single = self._scalars(Q, k)
        return float(e.penalty[0]) if single else e.penalty

    def penalized_manipulability(self, Q, k: float = DEFAULT_PENALTY_K) -> np.ndarray | float:
        """``C = P M`` (eq. 10): float for q, (N,) for Q."""
        e, single = self._scalars(Q, k)
        return float(e.penalized[0]) if single else e.penalized

    def _ik_options(self, tol_pos_m, tol_rot_rad, max_iters, restarts, seed, threads=1):
        options = _core._IkOptions()
        options.threads = _count(threads, "threads")
        options.tol_pos_m = _positive(tol_pos_m, "tol_pos_m")
        options.tol_rot_rad = _positive(tol_rot_rad, "tol_rot_rad")
        options.max_iters = _count(max_iters, "max_iters")
        options.restarts = _count(restarts, "restarts")
        options.seed = _count(seed, "seed", 2**64 - 1)
        return options

    def ik(
        self,
        T_targets,
        q_seed,
        *,
        tol_pos_m: float = DEFAULT_TOL_POS_M,
        tol_rot_rad: float = DEFAULT_TOL_ROT_RAD,
        max_iters: int = DEFAULT_IK_MAX_ITERS,
        restarts: int = DEFAULT_IK_RESTARTS,
        seed: int = 0,
        threads: int = 1,
        streams=None,
    ) -> IkBatchResult:
        """Damped-least-squares IK of the end-effector for every target, in one call.

        Each step is ``dq = J^T (J J^T + lambda^2 I)^-1 e`` with ``e`` the position error and the
        rotation log map in the base frame; lambda^2 grows with the error (Sugihara, IEEE T-RO
        2011) and near singularities (Nakamura and Hanafusa, ASME JDSMC 1986); joints are
        clamped to their limits after every step, and a joint at a limit that the step pushes
        outward is taken out of that step. An attempt that stalls (no 1 % progress in 3
        iterations) restarts from a uniformly random configuration, seeded per target.

        Parameters
        ----------
        T_targets : (N, 4, 4) or (4, 4) ``T_base_ee`` targets.
        q_seed : (N, 7) one seed (warm start) per target, or (7,) for all [rad].
        tol_pos_m, tol_rot_rad : convergence tolerances [m], [rad] (default 1 mm, 0.5 degree).
        max_iters : iteration budget per target over all attempts.
        restarts : random restarts allowed per target.
        seed : seed of the restarts; the same seed gives the same result.
        threads : OpenMP threads over the targets (0: all cores); each target is solved alone
            from its own random stream, so any count gives the same result.
        streams : (N,) integers >= 0, the random stream of each target's restarts; default its
            index in the batch. Rows of a batch solved with their indices in it get the
            batch's results (a later check on the survivors of an earlier one).
        """
        T = _poses(T_targets, "T_targets")
        seeds, _ = _configs(q_seed, "q_seed")
        if seeds.shape[0] not in (1, T.shape[0]):
            raise InputError(f"q_seed must be (7,) or ({T.shape[0]}, 7), got {seeds.shape}")
        options = self._ik_options(tol_pos_m, tol_rot_rad, max_iters, restarts, seed, threads)
        if streams is not None:
            streams = np.asarray(streams)
            if streams.dtype.kind not in "iu":
                raise InputError(f"streams must hold integers, got dtype {streams.dtype}")
            streams = streams.astype(np.int64)
        r = _kernel(self._chain.ik, T, seeds, options, streams)
        return IkBatchResult(r.q, r.success, r.pos_err_m, r.rot_err_rad, r.iterations, r.restarts)

    def search(
        self,
        T_candidates,
        q_seed,
        *,
        k: float = DEFAULT_PENALTY_K,
        use_penalty: bool = True,
        restarts: int = DEFAULT_SELF_MOTION_SAMPLES,
        refine_steps: int = DEFAULT_REFINE_STEPS,
        seed: int = 0,
        tol_pos_m: float = DEFAULT_TOL_POS_M,
        tol_rot_rad: float = DEFAULT_TOL_ROT_RAD,
        max_iters: int = SEARCH_MAX_ITERS,
        ik_restarts: int = SEARCH_IK_RESTARTS,
        threads: int = 1,
    ) -> SearchResult:
        """Penalized-manipulability search over grasp candidates (eq. 8-10).

        For every candidate: IK from ``q_seed`` (with ``ik_restarts`` random restarts on stall,
        ``max_iters`` iterations in all); a candidate it cannot reach is unreachable, and one
        beyond :attr:`reach_m` or :attr:`wrist_reach_m` is unreachable without any iteration
        (its ``q`` is then its clamped seed). Because the arm is redundant, ``C`` depends on
        where on the self-motion the solution lands, so a reachable candidate is solved again
        from ``restarts`` random configurations in the central half of the joint ranges (no
        further restarts each), the converged solution with the highest score is kept
        (``C = P M`` with the penalty, ``M`` without), and from it up to ``refine_steps`` steps climb the self-motion: a step along the score's
        gradient projected on the null space of J, then IK back onto the pose, kept only if
        the score rose (step length adapted). The rule is therefore "the highest score found
        on the self-motion": a local maximum reached from the best of several starts, not a
        proven global one (against the best of 1000 random IK solutions it keeps at least 0.9 of
        C, median 0.999; see ``SearchOptions`` in ``cpp/kinematics.h``). Candidates are ranked
        by that score.

        Parameters
        ----------
        T_candidates : (N, 4, 4) or (4, 4) candidate ``T_base_ee`` poses.
        q_seed : (7,) the current or preferred configuration [rad], or (N, 7) one seed per
            candidate (warm starts, e.g. from the same grasp at a neighbouring object position).
        k : scaling of eq. (9); see :data:`DEFAULT_PENALTY_K`.
        use_penalty : rank by C (True) or by M alone (False, paper Fig. 5a).
        restarts : extra IK solves per reachable candidate exploring the self-motion.
        refine_steps : steps climbing the self-motion from the best solution (0: none).
        seed : seed of all random configurations; the same seed gives the same result.
        tol_pos_m, tol_rot_rad : as in :meth:`ik`.
        max_iters, ik_restarts : IK budget per candidate; see :data:`SEARCH_MAX_ITERS`.
        threads : OpenMP threads over the candidates (0: all cores); any count gives the same
            result (as in :meth:`ik`).
        """
        T = _poses(T_candidates, "T_candidates")
        seeds, _ = _configs(q_seed, "q_seed")
        if seeds.shape[0] not in (1, T.shape[0]):
            raise InputError(f"q_seed must be (7,) or ({T.shape[0]}, 7), got {seeds.shape}")
        options = _core._SearchOptions()
        options.ik = self._ik_options(tol_pos_m, tol_rot_rad, max_iters, ik_restarts, seed, threads)
        options.k = _positive(k, "k")
        options.use_penalty = bool(use_penalty)
        options.self_motion_samples = _count(restarts, "restarts")
        options.refine_steps = _count(refine_steps, "refine_steps")
        r = _kernel(self._chain.search, T, seeds, options)
        return SearchResult(
            q=r.q,
            reachable=r.reachable,
            manipulability=r.manipulability,
            penalty=r.penalty,
            penalized=r.penalized,
            score=r.score,
            order=r.order,
            best_index=r.best_index,
            k=options.k,
            use_penalty=options.use_penalty,
        )
