"""Moving the arm to another IK branch when the operator's command is reachable but not followed.

The per-tick IK (eq. 5-7) is local: it follows the operator from wherever the arm is. A 7-DOF arm
reaches most poses on several branches (the self-motion's disconnected pieces, elbow or wrist
flipped), and the one the arm is on can end at a joint limit while the command goes on. The arm
then stops following: in a measured run the wrist sat on arm_6's limit and the gripper stayed
50-130 degrees off the command for seconds, while IK from random starts reached every one of
those commands. Nothing local gets it out: the other branch is a large joint motion away.

:class:`BranchSwitch` watches the tracking error. When the end-effector has been off the command
by more than the tolerance for ``stuck_after_s``, without getting closer, while the command stayed
(nearly) where it was (a moving command is only lagged; a branch switch towards it would chase
it), it asks the
batched C++ IK for the command from the current configuration and from seeded random ones; if
some solution is collision-free and a straight joint line to it (one of the nearest, by largest
joint change) keeps the clearance, that timed motion is the switch, which the session executes, after which the
per-tick IK follows from the new branch. When no solution exists the command is out of reach (the
arm stays as close as it is), and the next query waits ``retry_s``. Every switch and every
unreachable verdict is recorded for the run's summary.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass

import numpy as np

from sharedgrasp.errors import ConfigError
from sharedgrasp.geometry import rotation_angle
from sharedgrasp.kinematics.chain import ArmChain
from sharedgrasp.motion.planner import JointPlanner
from sharedgrasp.motion.trajectory import JointTrajectory

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class BranchOptions:
    """Options of :class:`BranchSwitch`.

    enabled : watch the tracking and switch branches (sessions with a joint planner only).
    tolerance_m, tolerance_rad : the end-effector is following when within both of its command.
    stuck_after_s : how long it may be off before a switch is looked for [s] (an operator who
        has waited half a second for the arm has seen it stuck); a command that
        moves faster than the arm lags by more than the tolerance for a moment, which is not stuck.
    samples : random IK starts per query (plus the current configuration); the C++ kernel solves
        them in one call (about 0.5 ms for 32 here).
    min_switch_rad : a solution closer than this (largest joint change) to the current
        configuration is on the same branch: the per-tick IK would get there itself.
    retry_s : after a query that found nothing (or a motion that failed), wait this long [s].
    still_m, still_rad : the command counts as still when it moved less than these over the
        last ``stuck_after_s``.
    progress : the arm counts as stuck when its error shrank by less than this fraction over
        the last ``stuck_after_s``.
    max_duration_s : a switching motion that would take longer is not made [s]: the operator
        would wait that long for an arm moving on its own.
    attempts : the nearest solutions tried, each by a straight joint line only.
    """

    enabled: bool = True
    tolerance_m: float = 0.01
    tolerance_rad: float = math.radians(5.0)
    stuck_after_s: float = 0.5
    samples: int = 32
    min_switch_rad: float = 0.3
    retry_s: float = 1.0
    still_m: float = 0.02
    still_rad: float = math.radians(10.0)
    progress: float = 0.2
    max_duration_s: float = 2.5
    attempts: int = 3

    def validate(self) -> None:
        for name in (
            "tolerance_m", "tolerance_rad", "stuck_after_s", "min_switch_rad", "retry_s", "still_m",
            "still_rad", "progress", "max_duration_s",
        ):  # fmt: skip
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise ConfigError(f"branch.{name} must be a positive number, got {value!r}")
        if not 1 <= int(self.attempts) <= 32:
            raise ConfigError(f"branch.attempts must be in [1, 32], got {self.attempts!r}")
        if not 1 <= int(self.samples) <= 1024:
            raise ConfigError(f"branch.samples must be in [1, 1024], got {self.samples!r}")


@dataclass(frozen=True)
class BranchRecord:
    """One query of :class:`BranchSwitch`: a switch (with its motion) or why there was none."""

    t_s: float
    # "switched", "unreachable", "same branch", "no collision-free solution", "no motion"
    outcome: str
    joint_change_rad: float = math.nan  # largest joint change to the chosen solution
    duration_s: float = math.nan  # of the switching motion
    query_ms: float = math.nan  # IK and planning wall time
    detail: str = ""


class BranchSwitch:
    """Watches the per-tick tracking and plans branch switches (see the module docstring)."""

    def __init__(self, planner: JointPlanner, options: BranchOptions | None = None, *, seed: int = 0):
        self.options = options or BranchOptions()
        self.options.validate()
        self.planner = planner
        self.world = planner.world
        self.chain = ArmChain.from_model(planner.world.arm)
        self._rng = np.random.default_rng(seed)
        self._lower = planner.world.arm.limits.lower
        self._upper = planner.world.arm.limits.upper
        self._off: list[tuple[float, np.ndarray, float]] = []  # (t_s, T_base_cmd, error) while off
        self._next_query_s = -math.inf
        self.records: list[BranchRecord] = []

    def reset(self) -> None:
        """Forget the tracking history (the robot moved the arm itself)."""
        self._off.clear()

    def error(self, T_base_ee: np.ndarray, T_base_cmd: np.ndarray) -> float:
        """The larger of the position and rotation errors, each in units of its tolerance
        (at most 1: following)."""
        o = self.options
        e_p = float(np.linalg.norm(T_base_ee[:3, 3] - T_base_cmd[:3, 3])) / o.tolerance_m
        return max(e_p, rotation_angle(T_base_ee[:3, :3], T_base_cmd[:3, :3]) / o.tolerance_rad)

    def _stuck(self, t_s: float) -> bool:
        """Off the command for ``stuck_after_s``, no closer than then, the command still."""
        o = self.options
        t_now, T_now, e_now = self._off[-1]
        past = [entry for entry in self._off if entry[0] <= t_now - o.stuck_after_s + 1e-9]
        if not past:
            return False
        _, T_then, e_then = past[-1]
        still = (
            float(np.linalg.norm(T_now[:3, 3] - T_then[:3, 3])) <= o.still_m
            and rotation_angle(T_now[:3, :3], T_then[:3, :3]) <= o.still_rad
        )
        return still and e_now > (1.0 - o.progress) * e_then

    def update(self, t_s: float, q_cmd: np.ndarray, T_base_cmd: np.ndarray) -> JointTrajectory | None:
        """The switching motion to start now from ``q_cmd`` (7,) [rad], or None.

        ``T_base_cmd`` is the command the per-tick IK is given. An object in the gripper is
        checked as the world carries it (:meth:`CollisionWorld.carry`).
        """
        e = self.error(self.planner.pose(q_cmd), T_base_cmd)
        if e <= 1.0:
            self._off.clear()
            return None
        self._off.append((t_s, T_base_cmd.copy(), e))
        while len(self._off) > 2 and self._off[1][0] <= t_s - self.options.stuck_after_s + 1e-9:
            self._off.pop(0)  # keep one entry at least stuck_after_s old
        if t_s < self._next_query_s or not self._stuck(t_s):
            return None
        t0 = time.perf_counter()
        trajectory, record = self._query(t_s, q_cmd, T_base_cmd)
        record = BranchRecord(**{**record.__dict__, "query_ms": round(1e3 * (time.perf_counter() - t0), 2)})
        self.records.append(record)
        if trajectory is None:
            self._next_query_s = t_s + self.options.retry_s
        else:
            self._off.clear()
            log.info(
                "t=%.2fs arm stuck off the command: switching branch (largest joint change %.2f rad, %.2f s)",
                t_s, record.joint_change_rad, record.duration_s,
            )  # fmt: skip
        return trajectory

    def _solutions(self, q_cmd: np.ndarray, T_base_cmd: np.ndarray) -> np.ndarray:
        """Every IK solution of the command from ``q_cmd`` and the random starts, (K, 7)."""
        n = int(self.options.samples)
        starts = np.vstack([q_cmd, self._rng.uniform(self._lower, self._upper, (n, len(q_cmd)))])
        r = self.chain.ik(np.repeat(T_base_cmd[None], n + 1, axis=0), starts, restarts=0, max_iters=200)
        return r.q[r.success]

    def _query(self, t_s, q_cmd, T_base_cmd):
        Q = self._solutions(q_cmd, T_base_cmd)
        if not len(Q):
            return None, BranchRecord(t_s, "unreachable")
        change = np.abs(Q - q_cmd).max(axis=1)
        far = [i for i in np.argsort(change) if change[i] >= self.options.min_switch_rad]
        if len(far) < len(change):
            # The current branch has the command: the per-tick IK is only slow to get there.
            return None, BranchRecord(t_s, "same branch", float(change.min()))
        free = [i for i in far if not self.world.in_collision(Q[i])]
        if not free:
            return None, BranchRecord(t_s, "no collision-free solution", float(change[far[0]]))
        # A straight joint line only, to one of the nearest solutions: a bounded query inside
        # the control tick and a short, predictable motion (RRT-Connect's paths round the
        # obstacles took up to 6 s, and a query up to 1.5 s, in runs).
        reasons = []
        for i in free[: self.options.attempts]:
            planned = self.planner.plan(q_cmd, Q[i], straight_only=True)
            if planned.ok and planned.trajectory.duration_s <= self.options.max_duration_s:
                return planned.trajectory, BranchRecord(
                    t_s, "switched", float(change[i]), planned.trajectory.duration_s, detail=planned.method
                )  # fmt: skip
            reasons.append(planned.reason or f"{planned.trajectory.duration_s:.1f} s")
        return None, BranchRecord(t_s, "no motion", float(change[free[0]]), detail="; ".join(reasons))

    def summary(self) -> dict:
        """Counts per outcome and the switching motions' durations, for ``summary.json``."""
        outcomes: dict[str, int] = {}
        for r in self.records:
            outcomes[r.outcome] = outcomes.get(r.outcome, 0) + 1
        switches = [r for r in self.records if r.outcome == "switched"]
        return {
            "queries": len(self.records),
            "outcomes": outcomes,
            "switch_duration_s": [round(r.duration_s, 3) for r in switches],
            "switch_joint_change_rad": [round(r.joint_change_rad, 3) for r in switches],
            "query_ms_max": round(max((r.query_ms for r in self.records), default=0.0), 2),
        }
