"""What a run records tick by tick, and the summary made from it.

:class:`RunRecord` keeps one trajectory row per control tick (the device sample, the filtered
and mapped hand, the desired and measured end-effector poses, the joints, the gripper, the
controller's state and authority), the controller's events, the device samples (what a replay
needs), the objects' poses and what the collision guard held the arm off at each tick (for the
tracking measure). :meth:`RunRecord.summary` turns it into ``summary.json``'s content.
"""

from __future__ import annotations

import bisect
import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from sharedgrasp.geometry import quat_from_matrix
from sharedgrasp.kinematics.chain import ArmChain
from sharedgrasp.kinematics.model import ArmModel
from sharedgrasp.measures import hand_path_m, poses_from_columns, tracking_error
from sharedgrasp.messages import DeviceSample, Event, RobotState, TeleopCommand
from sharedgrasp.motion.world import CollisionWorld, Obstacle
from sharedgrasp.planning import Plan
from sharedgrasp.sessions import TrajectoryLog, pose_fields


@dataclass
class RunResult:
    """What a run produced: the summary, one trajectory row per tick, and the raw record.

    ``samples`` are the input device's samples as read each tick (what a replay needs);
    ``object_poses`` maps object id to an (N, 7) array of position [m] + quaternion (x, y, z, w)
    per tick; ``events`` are the controller's transitions and messages.
    """

    summary: dict
    trajectory: TrajectoryLog
    events: list
    samples: list = field(default_factory=list)
    object_poses: dict = field(default_factory=dict)


@dataclass(frozen=True)
class RunFacts:
    """What a run's summary states about the run itself (not measured during it)."""

    seed: int
    scenario: str
    condition: str
    policy: str
    control_rate_hz: float


class RunRecord:
    """The record of one run, filled tick by tick (see the module docstring).

    Parameters
    ----------
    arm : ArmModel
        For the tracking measure (IK solutions of each command).
    collision_world : CollisionWorld
        What the robot knows of the scene: the obstacles the guard held the arm off.
    object_ids : iterable of str
        The scene objects whose poses are recorded.
    facts : RunFacts
        Seed, scenario, condition, policy and control rate, stated in the summary.
    """

    def __init__(self, arm: ArmModel, collision_world: CollisionWorld, object_ids, facts: RunFacts):
        self.arm = arm
        self.facts = facts
        self.dt_s = 1.0 / facts.control_rate_hz
        self._collision_world = collision_world
        self.trajectory = TrajectoryLog()
        self.events: list[Event] = []
        self.samples: list[DeviceSample] = []
        self.object_poses: dict[str, list] = {oid: [] for oid in object_ids}
        # What the guard held the arm off, per tick, for the tracking measure: the collision
        # world's obstacles from each tick they changed on, and the obstacle excepted per tick.
        self._scene_log: list[tuple[int, tuple, list[Obstacle]]] = []
        self._excepted: list[str] = []

    # -- per tick -----------------------------------------------------------------------------
    def add_tick(
        self, t_s: float, sample: DeviceSample, command: TeleopCommand, robot: RobotState, excepted: str
    ) -> None:
        """One control tick ending at ``t_s`` [s]: its sample, the loop's command, the robot as
        measured after the tick, and the obstacle the guard excepted ("" for none)."""
        self.samples.append(sample)
        self.events += command.control.events
        self.trajectory.append(self._row(t_s, sample, command, robot))
        self._note_guarded_scene(len(self.trajectory) - 1, excepted)

    def add_object_poses(self, poses: dict[str, np.ndarray]) -> None:
        """The objects' poses (4x4, base frame) at the end of a tick."""
        for object_id, track in self.object_poses.items():
            T = poses[object_id]
            track.append([*T[:3, 3], *quat_from_matrix(T[:3, :3])])

    def _row(self, t_s: float, sample: DeviceSample, command: TeleopCommand, robot: RobotState) -> dict:
        est, T_hand, out = command.estimate, command.T_base_hand, command.control
        T_ee = robot.T_base_ee
        row = {"t_s": t_s, "raw_valid": sample.tracking_valid, "trigger": sample.trigger}
        row |= pose_fields("raw_hand", sample.p_tracker_controller, sample.q_tracker_controller)
        if est.has_pose:
            row |= pose_fields("filtered_hand", est.p_tracker_controller, est.q_tracker_controller)
        else:
            row |= pose_fields("filtered_hand", [math.nan] * 3, [math.nan] * 4)
        row |= pose_fields("hand_base", T_hand[:3, 3], quat_from_matrix(T_hand[:3, :3]))
        T_d = out.T_base_ee_cmd
        row |= pose_fields("ee_desired", T_d[:3, 3], quat_from_matrix(T_d[:3, :3]))
        row |= pose_fields("ee_actual", T_ee[:3, 3], quat_from_matrix(T_ee[:3, :3]))
        row |= {f"q{i + 1}_rad": v for i, v in enumerate(robot.q_arm_rad)}
        row |= {
            "gripper_close": out.gripper_close,
            "gripper_opening_m": robot.gripper_opening_m,
            "state": out.state.value,
            "alpha": out.alpha,
            "target": out.target or "",
        }
        return row

    def _note_guarded_scene(self, tick: int, excepted: str) -> None:
        """Keep what the guard holds the arm off at ``tick``: the collision world's obstacles
        (when they changed) and the obstacle it excepted."""
        obstacles = self._collision_world.obstacles
        key = tuple((name, id(o)) for name, o in obstacles.items())
        if not self._scene_log or self._scene_log[-1][1] != key:
            self._scene_log.append((tick, key, list(obstacles.values())))
        self._excepted.append(excepted)

    def result(self, summary: dict) -> RunResult:
        poses = {k: np.asarray(v, dtype=float).reshape(-1, 7) for k, v in self.object_poses.items()}
        return RunResult(summary, self.trajectory, self.events, self.samples, poses)

    # -- the summary --------------------------------------------------------------------------
    def summary(
        self,
        *,
        placements: list[tuple[float, str]],
        objects_total: int,
        t_done: float,
        wall_s: float,
        monitor,
        controller,
        plan: Plan | None,
        branch_summary: dict | None,
        guard_active: bool,
        guard_stats: dict,
    ) -> dict:
        """``summary.json``: the outcome (success, times, path, placements), the states' timeline,
        the tracking measure, the robot's takeovers and hand-backs, what the monitors saw
        (``monitor``: a :class:`~sharedgrasp.scene_monitor.SceneMonitor`), the guard's and branch
        switch's counts, and the authority at 10 Hz."""
        traj, facts, events = self.trajectory, self.facts, self.events
        p = np.column_stack([traj.column(f"filtered_hand_{a}_m") for a in "xyz"])
        p = p[np.all(np.isfinite(p), axis=1)]
        t_end = float(traj.column("t_s")[-1]) if len(traj) else 0.0
        success = math.isfinite(t_done) and len(placements) >= objects_total
        return {
            "success": bool(success),
            # until the last object is in the box (paper IV.A-B); the run itself ends when the
            # operator is back home (``simulated_s``)
            "completion_time_s": round(placements[-1][0], 6) if success else None,
            "hand_path_m": hand_path_m(p, facts.control_rate_hz) if len(p) else 0.0,
            "objects_placed": len(placements),
            "objects_total": objects_total,
            "placements": [{"t_s": round(t, 6), "object": name} for t, name in placements],
            "failed_picks": list(monitor.failed_picks),
            "fell_out_of_box": monitor.fell_out_of_box(),
            "seed": facts.seed,
            "scenario": facts.scenario,
            "condition": facts.condition,
            "policy": facts.policy,
            "simulated_s": t_end,
            "wall_s": wall_s,
            "real_time_factor": t_end / wall_s if wall_s > 0 else None,
            "states_visited": sorted({s for s in traj.column("state")}) if len(traj) else [],
            "plan": None if plan is None else plan_summary(plan),
            "per_object": self._per_object(placements),
            "states_timeline": [
                {"t_s": round(e.t_s, 3), "from": e.from_state, "to": e.to_state, "reason": e.text}
                for e in events
                if e.kind == "transition"
            ],
            "tracking_error": self._tracking_error(),
            "takeovers": [dataclasses.asdict(t) for t in controller.takeovers],
            "hand_backs": [
                {"t_s": round(e.t_s, 3), "from": e.from_state, "reason": e.text}
                for e in events
                if e.kind == "transition"
                and e.to_state == "initial"
                and e.from_state in ("assistance", "grasping")
                and not e.text.startswith("hand left the assistance radius")
            ],
            "disturbances": list(monitor.disturbances.events),
            "branch_switches": branch_summary,
            "collision_guard": {
                "active": guard_active,
                **{
                    k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                    for k, v in guard_stats.items()
                },
            },
            "reperceptions": list(monitor.reperceptions),
            "box_looks": list(monitor.box_looks),
            "authority_trace": {  # alpha at 10 Hz (nan: tracking lost in assistance)
                "t_s": [round(float(v), 3) for v in traj.column("t_s")[::10]],
                "alpha": [
                    None if not np.isfinite(v) else round(float(v), 4) for v in traj.column("alpha")[::10]
                ],
            },
        }

    def _per_object(self, placements: list) -> list[dict]:
        """Per placement: its object, the time since the previous one and the hand path meanwhile."""
        traj = self.trajectory
        if not len(traj):
            return []
        t = traj.column("t_s")
        p = np.column_stack([traj.column(f"filtered_hand_{a}_m") for a in "xyz"])
        rows, t_prev = [], 0.0
        for t_s, name in placements:
            window = (t > t_prev) & (t <= t_s) & np.all(np.isfinite(p), axis=1)
            path = hand_path_m(p[window], self.facts.control_rate_hz) if window.sum() > 1 else 0.0
            rows.append(
                {"object": name, "t_s": round(t_s, 3), "time_s": round(t_s - t_prev, 3), "hand_path_m": path}
            )
            t_prev = t_s
        return rows

    def _collision_free_at(self) -> Callable[[int], Callable[[np.ndarray], bool]]:
        """Per tick, the check that a configuration overlaps nothing the guard held the arm off
        then: the collision world as it was at that tick (the objects the robot perceived, moved
        as it saw them move, those carried away into the box removed), the selected target
        excepted where the guard excepted it."""
        world = CollisionWorld(self.arm, [])
        first_ticks = [k for k, _, _ in self._scene_log]
        checks: dict[tuple[int, str], Callable[[np.ndarray], bool]] = {}

        def check_at(tick: int) -> Callable[[np.ndarray], bool]:
            segment = max(0, bisect.bisect_right(first_ticks, tick) - 1)
            excepted = self._excepted[tick] if tick < len(self._excepted) else ""
            if (segment, excepted) not in checks:
                world.set_obstacles(self._scene_log[segment][2])
                touches = world.contact_check(ignore=(excepted,) if excepted else ())
                checks[segment, excepted] = lambda q, touches=touches: not touches(q)
            return checks[segment, excepted]

        return check_at

    def _tracking_error(self) -> dict:
        traj = self.trajectory
        if not len(traj):
            return {}
        T_cmd = poses_from_columns(traj, "ee_desired")
        T_ee = poses_from_columns(traj, "ee_actual")
        # A command counts as one the arm could follow when some IK solution of it overlaps
        # nothing the guard held the arm off at that tick (the table, the box, itself and the
        # objects it perceived): a command into the table, or that puts the hand through a
        # bottle, is held off by the guard, not missed. It is attainable when one of those
        # solutions lies within the follow delay of joint travel at the velocity limits from
        # where the (measured) arm was.
        q_rad = np.column_stack([traj.column(f"q{i + 1}_rad") for i in range(self.arm.nq)])
        return tracking_error(
            T_cmd, T_ee, np.asarray(traj.column("state")), ArmChain.from_model(self.arm), self.dt_s,
            seed=self.facts.seed, collision_free_at=self._collision_free_at(), q=q_rad,
            velocity_limit=np.asarray(self.arm.model.velocityLimit, dtype=float)[: self.arm.nq],
        )  # fmt: skip


def plan_summary(plan: Plan) -> dict:
    """The grasp plan in the summary: the planning times and each perceived object's outcome."""
    return {
        "time_ms": {k: round(v, 1) for k, v in plan.time_ms.items()},
        "objects": [
            {
                "number": o.target.number,
                "template": o.template,
                "p_base_object_m": [round(float(v), 4) for v in o.p_base_object],
                "candidates": o.candidates,
                "feasible": o.target.feasible,
                "C": None if math.isnan(o.C) else o.C,
                "reason": o.target.reason,
                "counts": o.counts,
                "fallbacks": len(o.target.fallbacks),
            }
            for o in plan.objects
        ],
    }
