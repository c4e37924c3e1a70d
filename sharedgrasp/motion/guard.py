"""Collision avoidance of every per-tick joint step: velocity dampers in a small QP.

The per-tick IK (eq. 5-7) says where the arm should go next; this guard changes that step only
when a robot link is within ``influence_m`` of an obstacle, and then as little as possible:

    minimise   1/2 |dq - dq_ik|^2
    subject to n_k^T J_k dq <= xi dt (d_k - d_s) / (d_i - d_s)   for every pair k with d_k < d_i
               lower <= q + dq <= upper,  |dq| <= the IK's step bound

where ``d_k`` is the pair's distance, ``n_k`` the unit normal from the link's nearest point to the
obstacle's and ``J_k`` the Jacobian of the link's nearest point: the velocity damper of Faverjon &
Tournassoud (ICRA 1987), as used in QP-based task control (Kanoun, Lamiraux & Wieber, IEEE T-RO
2011; Kanehiro et al., IROS 2008). The distance to an obstacle can then shrink no faster than
``xi (d - d_s) / (d_i - d_s)`` and never below ``d_s``; motion along or away from the obstacle is
untouched, so the arm slides along a table instead of halting (the halting that users of
MoveIt Servo complain of). Far from everything the step is returned as it is, exactly. The QP is
solved with DAQP (Arnström, Bemporad & Axehill, IEEE TAC 2022); if it has no solution the arm holds
still for that tick and the guard says why.
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from sharedgrasp.errors import ConfigError
from sharedgrasp.motion.world import CollisionWorld, collision_manager

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class GuardOptions:
    """enabled : guard the steps at all.
    influence_m : d_i, distance below which a pair constrains the step [m].
    security_m : d_s, the distance no pair may come below [m].
    approach_speed_m_s : xi, the fastest a link may close in on an obstacle at d_i [m/s].
    in_direct_control : guard direct teleoperation too (the paper's HMD and LCD conditions; on by
        default). Measured both ways: with it off, 14 of 30 experiment-2 HMD trials of the
        default study failed (the second bottle fell over the box's wall as the operator lowered
        it in); re-run with it on, 13 of those 14 succeeded. With it on, the default study's HMD
        trials completed 30 of 30 (experiment 2) and 48 of 50 grasps (experiment 1: in one trial
        the arm, held off the table at its joint limits, knocked the bottle over)."""

    enabled: bool = True
    in_direct_control: bool = True
    influence_m: float = 0.03
    security_m: float = 0.005
    approach_speed_m_s: float = 0.5

    def validate(self) -> None:
        if not 0.0 <= self.security_m < self.influence_m:
            raise ConfigError(
                f"need 0 <= security_m < influence_m, got {self.security_m} and {self.influence_m}"
            )
        if not self.approach_speed_m_s > 0:
            raise ConfigError(f"approach_speed_m_s must be positive, got {self.approach_speed_m_s}")


@dataclass(frozen=True)
class GuardResult:
    dq: np.ndarray  # the safe step (7,) [rad]
    constrained_pairs: int  # pairs within the influence distance
    min_distance_m: float  # the nearest of them (inf when none)
    changed: bool  # the step differs from the IK's
    failed: str = ""  # why the QP gave no step (the arm then holds still)
    nearest: str = ""  # "link/obstacle" of the nearest constraining pair


class CollisionGuard:
    """Filters per-tick joint steps in a :class:`CollisionWorld` (see the module notes)."""

    def __init__(self, world: CollisionWorld, options: GuardOptions | None = None):
        self.world = world
        self.options = options or GuardOptions()
        self.options.validate()
        self._ignored: tuple[str, ...] = ()
        self._build()

    def ignore(self, *names: str) -> None:
        """Obstacles the arm may touch (the target it grasps, the object it carries)."""
        names = tuple(sorted(n for n in names if n))
        if names != self._ignored:
            self._ignored = names
            self._build()

    def refresh(self) -> None:
        """Call after the world's obstacles changed."""
        self._build()

    def _build(self) -> None:
        w = self.world
        self._geom = w.geom_model
        # pairs closer than d_i collide (the broad-phase pre-check); the distances of the same pairs
        self._near = w.pair_data(ignore=self._ignored, margin_m=self.options.influence_m)
        self._dist = w.pair_data(ignore=self._ignored)
        self._active = np.array([bool(a) for a in self._dist.activeCollisionPairs])
        self._manager = collision_manager(w.model, self._geom, self._near)
        self._kin = w.model.createData()
        self._world_geometry_version = id(w.geom_model)

    def filter(self, q: np.ndarray, dq: np.ndarray, dt: float, step_bound: np.ndarray) -> GuardResult:
        """The safe step from ``q`` (7,) for the IK's step ``dq`` (7,) [rad] over ``dt`` [s];
        ``step_bound`` (7,) [rad] is the IK's per-joint bound, kept."""
        if id(self.world.geom_model) != self._world_geometry_version:
            self._build()
        q = np.asarray(q, dtype=float)
        dq = np.asarray(dq, dtype=float)
        model = self.world.model
        if not pin.computeCollisions(
            model, self._kin, self._manager, q + dq, True
        ) and not pin.computeCollisions(model, self._kin, self._manager, q, True):
            return GuardResult(dq, 0, np.inf, False)
        A, b, d_min, nearest = self._dampers(q, dt)
        if not len(A):
            return GuardResult(dq, 0, np.inf, False)
        if np.all(A @ dq <= b + 1e-12):
            return GuardResult(dq, len(A), d_min, False, nearest=nearest)
        return dataclasses.replace(self._solve(q, dq, A, b, d_min, step_bound), nearest=nearest)

    def _dampers(self, q: np.ndarray, dt: float):
        """Rows ``A dq <= b`` of every pair within the influence distance at ``q``."""
        o = self.options
        model, data, geom = self.world.model, self._kin, self._geom
        pin.computeDistances(model, data, geom, self._dist, q)
        pin.computeJointJacobians(model, data, q)
        rows, bounds, d_min, nearest = [], [], np.inf, ""
        for k, result in enumerate(self._dist.distanceResults):
            if not self._active[k]:
                continue
            d = float(result.min_distance)
            if d >= o.influence_m:
                continue
            if d < d_min:
                d_min, nearest = d, self.world.pair_name(k)
            pair = geom.collisionPairs[k]
            p_link = np.asarray(result.getNearestPoint1(), dtype=float)
            p_obs = np.asarray(result.getNearestPoint2(), dtype=float)
            n = p_obs - p_link
            norm = float(np.linalg.norm(n))
            n = n / norm if norm > 1e-9 else np.asarray(result.normal, dtype=float)
            if d < 0.0:  # overlapping: coal's normal points from the link into the obstacle
                n = np.asarray(result.normal, dtype=float)
            joint = geom.geometryObjects[pair.first].parentJoint
            J = pin.getJointJacobian(model, data, joint, pin.ReferenceFrame.LOCAL_WORLD_ALIGNED)
            r = p_link - data.oMi[joint].translation
            J_point = J[:3] - pin.skew(r) @ J[3:]
            rows.append(n @ J_point)
            bounds.append(o.approach_speed_m_s * dt * (d - o.security_m) / (o.influence_m - o.security_m))
        return np.array(rows).reshape(-1, len(q)), np.array(bounds), d_min, nearest

    def _solve(self, q, dq, A, b, d_min, step_bound) -> GuardResult:
        import daqp

        lo = np.maximum(self.world.arm.limits.lower - q, -step_bound)
        hi = np.minimum(self.world.arm.limits.upper - q, step_bound)
        n = len(q)
        H = np.eye(n)
        f = -dq
        bupper = np.concatenate([hi, b])
        blower = np.concatenate([lo, np.full(len(b), -1e30)])
        x, _, exitflag, _ = daqp.solve(
            H, f, np.ascontiguousarray(A), bupper, blower, np.zeros(n + len(b), dtype=np.intc)
        )
        if exitflag < 1:
            why = f"collision QP has no solution (DAQP exit flag {exitflag}) with {len(b)} pairs within {self.options.influence_m} m"
            log.warning("%s: the arm holds still this tick", why)
            return GuardResult(np.zeros(n), len(b), d_min, True, why)
        return GuardResult(np.asarray(x, dtype=float), len(b), d_min, True)
