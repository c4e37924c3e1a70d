"""Joint-space motion to a goal configuration: a straight line where it is clear, else RRT-Connect.

The robot's automatic motion to a pre-grasp starts from wherever the operator left the arm; a
straight joint line to the goal is tried first (the common case: cheap and predictable), and
where it would come closer than the clearance to anything, OMPL's RRT-Connect (Kuffner & LaValle,
ICRA 2000) searches the joint space, and OMPL's path simplifier shortens the result. Every
segment of the final path is checked again at the world's resolution, and the path is timed with
jerk limits (:mod:`sharedgrasp.motion.trajectory`).

Determinism: OMPL draws from one process-wide random generator; its seed is set again before
every query (from the planner's seed and a counter of queries), so the same seed and the same
queries give the same paths, whatever ran before in the process.
"""

from __future__ import annotations

import itertools
import logging
import math
import time
from dataclasses import dataclass, field

import numpy as np

from sharedgrasp.errors import ConfigError, InputError
from sharedgrasp.motion.trajectory import JointTrajectory, TimingLimits, time_path
from sharedgrasp.motion.world import CollisionWorld

log = logging.getLogger(__name__)

# Near the start, a hand that touches the target may go this much deeper into its (padded) model
# [m]: the round-off of a motion along its surface.
TARGET_DEPTH_SLACK_M = 0.001
# Path simplification: at most this many shortcut rounds, stopping once a round shortens the
# path (joint-space length) by less than SIMPLIFY_GAIN_RAD.
SIMPLIFY_ROUNDS = 10
SIMPLIFY_GAIN_RAD = 1e-3
SIMPLIFIERS = ("shortcut", "ompl")


@dataclass(frozen=True)
class PlannerOptions:
    """Options of :class:`JointPlanner`.

    time_limit_s : RRT-Connect's budget per query [s] (wall time).
    resolution_rad : largest joint motion between two collision checks along a motion [rad];
        with links up to 0.8 m from the shoulder, 0.02 rad moves a point by at most 1.6 cm.
    range_rad : RRT-Connect's extension step [rad] (0: OMPL's default, a fifth of the extent).
    escape_rad : within this joint distance (largest joint) of the start the motion may come closer
        than the clearance, without touching anything but the target: the operator may have left
        the hand next to a neighbour, or with a finger on the target, and the robot must be able
        to move away [rad].
    simplifier : how RRT-Connect's path is simplified: "shortcut" (shortcut rounds until the path
        stops getting shorter, then redundant vertices dropped; see :meth:`JointPlanner._simplify`)
        or "ompl" (OMPL's ``simplifySolution``, with B-spline smoothing).
    """

    time_limit_s: float = 0.5
    resolution_rad: float = 0.02
    range_rad: float = 0.0
    escape_rad: float = 0.25
    simplifier: str = "shortcut"
    timing: TimingLimits = field(default_factory=TimingLimits)

    def validate(self) -> None:
        if not (np.isfinite(self.time_limit_s) and self.time_limit_s > 0):
            raise ConfigError(f"time_limit_s must be positive, got {self.time_limit_s}")
        if not (np.isfinite(self.resolution_rad) and 0 < self.resolution_rad <= 0.2):
            raise ConfigError(f"resolution_rad must be in (0, 0.2], got {self.resolution_rad}")
        if not (np.isfinite(self.range_rad) and self.range_rad >= 0):
            raise ConfigError(f"range_rad must be >= 0, got {self.range_rad}")
        if self.simplifier not in SIMPLIFIERS:
            raise ConfigError(f"simplifier must be one of {SIMPLIFIERS}, got {self.simplifier!r}")
        self.timing.validate()


@dataclass(frozen=True)
class PlannedMotion:
    """The outcome of one query: a timed trajectory, or None with the reason.

    method : "straight" or "rrt_connect" (or "" when no path was found).
    planning_s : wall time of the query [s].
    min_clearance_m : the smallest distance to any enabled obstacle along the timed motion,
        sampled every 50 ms [m] (nan without a trajectory).
    start_clearance_m : the same distance at the start [m] (nan without a trajectory). A motion
        that starts inside the clearance (the operator left the arm there) has a
        ``min_clearance_m`` no larger than this; it came closer to something only when
        ``min_clearance_m`` is below both this and the clearance.
    """

    trajectory: JointTrajectory | None
    method: str
    planning_s: float
    reason: str = ""
    min_clearance_m: float = float("nan")
    start_clearance_m: float = float("nan")

    @property
    def ok(self) -> bool:
        return self.trajectory is not None


class JointPlanner:
    """Collision-free, timed joint motions in a :class:`CollisionWorld`."""

    def __init__(self, world: CollisionWorld, options: PlannerOptions | None = None, *, seed: int = 0):
        self.world = world
        self.options = options or PlannerOptions()
        self.options.validate()
        self.seed = int(seed)
        self._queries = 0
        self.velocity_limit = np.asarray(world.arm.model.velocityLimit, dtype=float).copy()

    def pose(self, q: np.ndarray) -> np.ndarray:
        """``T_base_ee`` (4x4) at ``q`` (7,) [rad]."""
        return self.world.arm.fk(q)

    def plan(
        self, q_start: np.ndarray, q_goal: np.ndarray, *, target: str = "", straight_only: bool = False
    ) -> PlannedMotion:
        """A timed, collision-free motion from ``q_start`` to ``q_goal`` (7,) [rad], or the reason.

        ``target`` names the obstacle the hand is about to grasp: the motion must not touch it,
        but need not keep the clearance to it (the hand starts next to it and ends 12 cm from it).
        Near the start (``escape_rad``) nothing may be touched but the clearance need not be kept;
        the target may be touched there only if the hand already touches it at the start, and
        then no deeper than there. ``straight_only``: the straight joint line or nothing (no
        RRT-Connect: a bounded, cheap query).
        """
        t0 = time.perf_counter()
        self._queries += 1
        q_start, q_goal = self._check(q_start, "q_start"), self._check(q_goal, "q_goal")
        res = self.options.resolution_rad
        if self.world.in_collision(q_goal):
            p = self.world.proximity(q_goal)
            return self._failed(t0, f"goal within {self.world.clearance_m} m of {p.obstacle} ({p.link})")
        # The checks of the search's inner loop skip the validation of q: every state is a
        # float array (7,) within the joint bounds (the ends are checked above).
        touches = self.world.contact_check(ignore=(target,) if target else (), validate=False)
        if touches(q_start):
            p = self.world.proximity(q_start)
            return self._failed(t0, f"the arm touches {p.obstacle} ({p.link}) at the start")
        near_start = self._near_start(q_start, touches, target)
        collides = self.world.checker(touch_only=(target,) if target else (), validate=False)
        valid = self._validity(q_start, near_start, collides)
        if self.world.segment_free(q_start, q_goal, res, valid=valid):
            return self._timed(np.array([q_start, q_goal]), "straight", t0, target)
        blocked = self._first_blocked(q_start, q_goal, valid)
        if straight_only:
            return self._failed(t0, f"straight joint line blocked: {blocked}")
        log.info("straight joint line blocked: %s", blocked)
        path = self._rrt_connect(q_start, q_goal, valid)
        if path is None:
            return self._failed(t0, f"RRT-Connect found no path in {self.options.time_limit_s} s")
        if not all(self.world.segment_free(a, b, res, valid=valid) for a, b in itertools.pairwise(path)):
            return self._failed(t0, "the simplified path does not keep the clearance")
        return self._timed(path, "rrt_connect", t0, target)

    # -- internals ------------------------------------------------------------------------------
    def _first_blocked(self, q_a: np.ndarray, q_b: np.ndarray, valid) -> str:
        """Where and by what the straight joint line is first blocked (for the log)."""
        n = max(1, int(np.ceil(np.max(np.abs(q_b - q_a)) / self.options.resolution_rad)))
        for k in range(n + 1):
            q = q_a + (q_b - q_a) * (k / n)
            if not valid(q):
                p = self.world.proximity(q)
                return f"at {k / n:.0%} of the way, {p.link} {100 * p.distance_m:.1f} cm from {p.obstacle}"
        return "nowhere"

    def _near_start(self, q_start: np.ndarray, touches, target: str):
        """The check near the start: nothing touched; a target the hand touches at the start
        (the operator left a finger on it) no deeper than there. Leaving the start the hand must
        not push the target (measured: a planned path from a finger 0.4 mm into the target's
        cylinder went 16 mm in, pushed the bottle 3 cm and its grasp was lost)."""
        touches_any = self.world.contact_check(validate=False)
        if not (target and touches_any(q_start)):
            return touches_any
        depth = self.world.distance_to(target)
        d_start = depth(q_start)

        def touches_deeper(q: np.ndarray) -> bool:
            return touches(q) or depth(q) < d_start - TARGET_DEPTH_SLACK_M

        return touches_deeper

    def _validity(self, q_start: np.ndarray, touches, collides):
        """The state check: ``collides`` (the clearance, the target only untouched) everywhere but
        near the start, where not ``touches`` is enough."""
        escape, start = self.options.escape_rad, q_start.tolist()

        def valid(q: np.ndarray) -> bool:
            # the largest joint distance to the start, on lists: for 7 values a third of numpy's
            # call overhead, in a check that runs some 10,000 times per blocked query
            if max(map(abs, map(float.__sub__, q.tolist(), start))) < escape:
                return not touches(q)
            return not collides(q)

        return valid

    def _check(self, q: np.ndarray, name: str) -> np.ndarray:
        q = np.asarray(q, dtype=float)
        if q.shape != (7,) or not np.isfinite(q).all():
            raise InputError(f"{name} must be 7 finite joint angles [rad], got {q!r}")
        lo, hi = self.world.arm.limits.lower, self.world.arm.limits.upper
        return np.clip(q, lo, hi)

    def _failed(self, t0: float, reason: str) -> PlannedMotion:
        log.info("no joint motion: %s", reason)
        return PlannedMotion(None, "", time.perf_counter() - t0, reason)

    def _timed(self, waypoints: np.ndarray, method: str, t0: float, target: str) -> PlannedMotion:
        trajectory = time_path(waypoints, self.velocity_limit, self.options.timing)
        # The timed motion keeps every joint on its segment; its clearance to everything but the
        # target is measured on the configurations the robot is actually sent.
        self.world.disable(target)
        try:
            clearance_m = [self.world.proximity(q).distance_m for q in trajectory.sample(0.05)]
        finally:
            self.world.enable_all()
        return PlannedMotion(
            trajectory,
            method,
            time.perf_counter() - t0,
            min_clearance_m=min(clearance_m),
            start_clearance_m=clearance_m[0],
        )

    def _rrt_connect(self, q_start: np.ndarray, q_goal: np.ndarray, valid) -> np.ndarray | None:
        from ompl import base as ob
        from ompl import geometric as og
        from ompl import util as ou

        ou.setLogLevel(ou.LogLevel.LOG_NONE)
        ou.RNG.setSeed(1 + (self.seed * 7919 + self._queries) % (2**31 - 2))
        lo, hi = self.world.arm.limits.lower, self.world.arm.limits.upper
        space = ob.RealVectorStateSpace(len(lo))
        bounds = ob.RealVectorBounds(len(lo))
        for i, (a, b) in enumerate(zip(lo, hi, strict=True)):
            bounds.setLow(i, float(a))
            bounds.setHigh(i, float(b))
        space.setBounds(bounds)
        setup = og.SimpleSetup(space)
        n = len(lo)
        setup.setStateValidityChecker(lambda s: valid(np.array([s[i] for i in range(n)])))
        info = setup.getSpaceInformation()
        info.setStateValidityCheckingResolution(self.options.resolution_rad / space.getMaximumExtent())
        start, goal = space.allocState(), space.allocState()
        for i in range(n):
            start[i], goal[i] = float(q_start[i]), float(q_goal[i])
        setup.setStartAndGoalStates(start, goal)
        planner = og.RRTConnect(info)
        if self.options.range_rad > 0:
            planner.setRange(self.options.range_rad)
        setup.setPlanner(planner)
        solved = setup.solve(self.options.time_limit_s)
        if not solved or not setup.haveExactSolutionPath():
            return None
        if self.options.simplifier == "ompl":
            setup.simplifySolution()
            path = setup.getSolutionPath()
        else:
            path = setup.getSolutionPath()
            self._simplify(og.PathSimplifier(info), path)
        return np.array([[path.getState(k)[i] for i in range(n)] for k in range(path.getStateCount())])

    @staticmethod
    def _simplify(simplifier, path) -> None:
        """Shortcut the path until it stops getting shorter, then drop redundant vertices.

        Not OMPL's ``simplifySolution``: that also smooths with B-splines, which adds vertices,
        and the motion is timed rest to rest per segment, so every vertex is a stop. Measured by
        ``benchmarks/bench_motion.py::test_rrt_connect_path_simplifiers`` (8 seeded blocked
        queries, both simplifiers on the same RRT-Connect paths): 17,234 state checks against
        42,017, and timed motions of 28.1 s against 30.8 s in all. Deterministic: the shortcuts
        draw from OMPL's generator, seeded per query."""
        best = math.inf
        for _ in range(SIMPLIFY_ROUNDS):
            simplifier.reduceVertices(path)
            simplifier.partialShortcutPath(path)
            length = path.length()
            if length > best - SIMPLIFY_GAIN_RAD:
                break
            best = length
        simplifier.reduceVertices(path)
        simplifier.collapseCloseVertices(path)
