"""The run pipeline: the composition root that wires one teleoperation session together.

``operator -> Kalman filter -> motion mapping (eq. 2-3) -> shared controller (eq. 11-13, Fig. 7)
-> null-space IK (eq. 5-7) -> robot in pybullet``, at a fixed control rate, until the task is done
or the time limit passes. It owns no algorithm; each step is one call into its module.
"""

from __future__ import annotations

import bisect
import dataclasses
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

import coal
import numpy as np
from scipy.spatial.transform import Rotation

from sharedgrasp.control.placing import BoxPlacer
from sharedgrasp.control.policies import ArbitrationPolicy, make_policy
from sharedgrasp.control.shared_control import ControllerConfig, SharedController
from sharedgrasp.errors import ConfigError
from sharedgrasp.geometry import quat_from_matrix
from sharedgrasp.grasping.collision import TableBox
from sharedgrasp.kinematics.chain import ArmChain
from sharedgrasp.kinematics.ik import IkConfig, NullSpaceIK, reach_bound
from sharedgrasp.kinematics.model import ArmModel
from sharedgrasp.measures import DisturbanceMonitor, hand_path_m, poses_from_columns, tracking_error
from sharedgrasp.messages import ControlInput, ControlOutput, GraspTarget, RobotFeedback
from sharedgrasp.motion.branch import BranchOptions, BranchSwitch
from sharedgrasp.motion.guard import CollisionGuard, GuardOptions
from sharedgrasp.motion.planner import JointPlanner, PlannerOptions
from sharedgrasp.motion.world import CollisionWorld, Obstacle
from sharedgrasp.planning import GraspPlanner, Plan, PlannerConfig
from sharedgrasp.sessions import TrajectoryLog, pose_fields
from sharedgrasp.sim.scene import Scene
from sharedgrasp.sim.world import World, WorldConfig
from sharedgrasp.sim.xtion import Xtion, XtionConfig
from sharedgrasp.tasks import (
    DROP_CLEARANCE_M,
    DROP_SPOTS_M,
    SCENARIO_ORDER,
    PickPlace,
    drop_pose,
    operator_grasp_pose,
)
from sharedgrasp.teleop.devices import InputDevice
from sharedgrasp.teleop.faults import FaultConfig, FaultyDevice, FaultyXtion
from sharedgrasp.teleop.filter import KalmanPoseFilter, PoseFilterConfig
from sharedgrasp.teleop.mapping import FilteredHandMapper, MappingConfig, MotionMapper
from sharedgrasp.teleop.operator import ControlView, OperatorParams, SimulatedOperator, pick_and_place_goals
from sharedgrasp.teleop.placing import MAX_HOLD_DISTANCE_M, place_view_in_scene
from sharedgrasp.teleop.views import ViewOverlay
from sharedgrasp.video import NullRecorder

log = logging.getLogger(__name__)

Condition = Literal["sc", "hmd", "lcd"]
CONDITION_DISPLAY = {"sc": "stereo", "hmd": "stereo", "lcd": "mono"}  # paper section IV.A
KNOCKED_OVER_TILT_DEG = 20.0  # an upright bottle leaning further than this has fallen
KNOCKED_OVER_SLIDE_M = 0.03  # ... or one pushed further than this from where it was planned
MAX_REPERCEPTIONS = 3  # a moved object is looked at again this often, then its assistance ends
REST_SPEED_M_S = 0.02  # an object moving slower than this has come to rest: it can be looked at
# ... once the hand is this far from it (horizontally): closer, the arm hides much of it from the
# head camera (a look with the hand at a bottle it had just pushed saw too few of its points for
# a grasp, three times in a row, and the bottle lost its assistance for the rest of the run).
REPERCEIVE_HAND_CLEAR_M = 0.2
# The experimenter stands a fallen bottle back up once the robot is this far from its place [m]
# and the arm is still: no joint commanded to move by more than PUT_BACK_STILL_RAD in the 0.1 s
# between two checks (the operator is home; measured: a bottle put back while the hand was on its
# way home was swept off the table by it).
PUT_BACK_CLEARANCE_M = 0.15
PUT_BACK_STILL_RAD = 0.005
SETTLE_AFTER_OPERATOR_S = 3.0  # after the operator's last goal, time for a released object to settle
CONDITION_POLICY = {"sc": "sigmoid", "hmd": "direct", "lcd": "direct"}


@dataclass(frozen=True)
class RunConfig:
    """Everything that defines a run; written as ``config.json`` beside the results."""

    scenario: str = "multi"  # the paper's experiment 2, in shared control: the default run
    # A scene file (or scene name) replacing the scenario's: its objects, in its task order.
    scene: str = ""
    condition: Condition = "sc"
    policy: str = ""  # "" = the condition's policy (sc: sigmoid, hmd/lcd: direct)
    sigma: float = 10.0  # eq. 11 steepness for the sigmoid policy
    control_rate_hz: float = 100.0
    max_duration_s: float = 300.0
    repetitions: int = 0  # 0 = the scenario's (single: 5, multi: 1)
    tracker_start_p_m: tuple[float, float, float] = (0.0, 1.1, -0.35)  # hand in the tracker frame
    world: WorldConfig = field(default_factory=WorldConfig)
    ik: IkConfig = field(default_factory=IkConfig)
    filter: PoseFilterConfig = field(default_factory=PoseFilterConfig)
    mapping: MappingConfig = field(default_factory=MappingConfig)
    operator: OperatorParams = field(default_factory=OperatorParams)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    motion: PlannerOptions = field(default_factory=PlannerOptions)  # the robot's own joint motions
    # Every per-tick IK step is kept out of collision with the scene (table, box and, under
    # assistance, the perceived objects other than the target).
    guard: GuardOptions = field(default_factory=GuardOptions)
    # When the arm stops following a reachable command (its IK branch ends at a limit), a planned
    # joint motion takes it to another branch (sessions with a joint planner, i.e. under SC).
    branch: BranchOptions = field(default_factory=BranchOptions)
    xtion: XtionConfig = field(default_factory=lambda: XtionConfig(min_range_m=0.5))
    faults: FaultConfig = field(default_factory=FaultConfig)  # injected device and sensor faults

    def validate(self) -> None:
        self.faults.validate()
        if self.scenario not in SCENARIO_ORDER and not self.scene:
            raise ConfigError(f"unknown scenario {self.scenario!r}; valid: {sorted(SCENARIO_ORDER)}")
        if self.condition not in CONDITION_POLICY:
            raise ConfigError(f"unknown condition {self.condition!r}; valid: {sorted(CONDITION_POLICY)}")
        if not 10.0 <= self.control_rate_hz <= 2000.0:
            raise ConfigError(f"control_rate_hz must be in [10, 2000], got {self.control_rate_hz}")
        if not self.max_duration_s > 0:
            raise ConfigError(f"max_duration_s must be positive, got {self.max_duration_s}")

    @property
    def policy_name(self) -> str:
        return self.policy or CONDITION_POLICY[self.condition]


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


def scene_task(config: RunConfig, spec) -> tuple[tuple[int, ...], int]:
    """(object order, repetitions): a scene file's own task, else the scenario's."""
    return spec.task if config.scene else SCENARIO_ORDER[config.scenario]


def _make_policy(config: RunConfig) -> ArbitrationPolicy:
    name = config.policy_name
    return make_policy(name, sigma=config.sigma) if name == "sigmoid" else make_policy(name)


def plan_tasks(
    scene: Scene,
    arm: ArmModel,
    order: tuple[int, ...],
    repetitions: int,
    number_of: Callable[[np.ndarray], int | None] | None = None,
) -> list[PickPlace]:
    """The operator's pick-and-place sequence, from the scene (what the operator sees).

    ``order`` names objects by their place in the scene (the paper's #1, #2, #3);
    ``number_of(p_base_object)`` is the number the display shows over an object (the
    perception's numbering), so the operator selects what it sees; scene order without it.
    """
    object_ids = list(scene.objects)
    R_home = arm.fk(scene.arm_home_q)[:3, :3]
    p_shoulder = arm.fk(scene.arm_home_q, "arm_1_link")[:3, 3]
    box_top = np.array([*scene.box.center_m[:2], scene.box.inner_max_m[2]])
    tasks = []
    for _ in range(repetitions):
        for number in order:
            if number > len(object_ids):
                raise ConfigError(f"scenario order names target #{number}, the scene has {len(object_ids)}")
            object_id = object_ids[number - 1]
            obj = scene.objects[object_id]
            p_obj = scene.object_pose(object_id)[:3, 3]
            T_grasp = operator_grasp_pose(p_obj, obj.model.profile.height_m, p_shoulder, R_home)
            shown = number if number_of is None else number_of(p_obj)
            drop = drop_pose(box_top, T_grasp, p_obj, spot=order.index(number))
            tasks.append(PickPlace(shown if shown is not None else number, object_id, T_grasp, drop))
    return tasks


class GripperSettled:
    """True once a closing gripper's opening has stopped changing (on an object or shut)."""

    def __init__(self, still_m: float = 2e-4, ticks: int = 5):
        self.still_m, self.ticks = still_m, ticks
        self._last = math.nan
        self._count = 0

    def update(self, gripper) -> bool:
        opening = gripper.opening_m()
        moving = not abs(opening - self._last) < self.still_m
        self._last = opening
        self._count = 0 if (moving or not gripper.is_closing) else self._count + 1
        return self._count >= self.ticks


class Session:
    """One run: builds the world from a :class:`RunConfig`, then :meth:`run` steps it."""

    def __init__(
        self,
        config: RunConfig,
        seed: int,
        *,
        gui: bool = False,
        device: InputDevice | Callable[[Session], InputDevice] | None = None,
    ):
        """``device`` replaces the simulated operator (e.g. a :class:`ReplayDevice` or a real VR
        controller); its samples are expected in the same tracker frame and start pose. A callable
        is a factory called with the built session (for a device that needs its GUI client, robot
        or motion mapping, e.g. the keyboard)."""
        config.validate()
        self.config = config
        self.seed = seed
        self.dt_s = 1.0 / config.control_rate_hz
        self.world = World(config.world, gui=gui)
        self.scene = Scene.build(self.world, config.scene or config.scenario)
        self.robot = self.scene.robot
        self.arm = ArmModel()
        self.ik = NullSpaceIK(self.arm, config.ik)
        self.filter = KalmanPoseFilter(config.filter)
        self.mapper = MotionMapper.from_config(config.mapping)
        self.q_cmd = self.scene.arm_home_q.copy()
        self.T_home = self.arm.fk(self.q_cmd)
        p_hand0 = np.asarray(config.tracker_start_p_m, dtype=float)
        q_hand0 = self._hand_quat_for(self.T_home)
        self.mapper.anchor(self.T_home, p_hand0, q_hand0)
        self._gripper_settled = GripperSettled()
        self._events: list = []
        self._p_shoulder, self._reach_m = reach_bound(self.arm)
        self._clamp_logged = False
        self.policy = _make_policy(config)
        self.plan: Plan | None = None
        self.motion: JointPlanner | None = None
        if self.policy.assists:
            self.robot.reset_arm(self.q_cmd)
            self.plan = self._perceive_and_plan()
            targets, number_of = self.plan.targets, self.plan.number_nearest
            world = CollisionWorld(self.arm, self.plan.obstacles, clearance_m=config.planner.clearance_m)
            self.motion = JointPlanner(world, config.motion, seed=seed)
        else:  # direct control: no perception, the scene's fixtures only
            targets = [
                GraspTarget(i + 1, oid, None, "direct control") for i, oid in enumerate(self.scene.objects)
            ]
            number_of = None
            world = CollisionWorld(
                self.arm, list(self._fixture_obstacles()), clearance_m=config.planner.clearance_m
            )
        self._collision_world = world  # what the robot knows of the scene: its motions' and the guard's
        guarded = config.guard.enabled and (self.policy.assists or config.guard.in_direct_control)
        self.guard = CollisionGuard(world, config.guard) if guarded else None
        self.branch = (
            BranchSwitch(self.motion, config.branch, seed=seed)
            if self.motion is not None and config.branch.enabled
            else None
        )
        self._switch = None  # (trajectory, t0_s) of the branch switch under way
        self._guard_stats = {
            "ticks_constrained": 0,
            "ticks_changed": 0,
            "failures": 0,
            "min_distance_m": math.inf,
            "changed_near": {},  # ticks changed, per nearest obstacle
        }
        # Which scene object each planned target is, for monitoring during the run: the number
        # shown nearest to where the object stood (the same rule the operator reads it by).
        self._planned_xy = {oid: self.scene.object_pose(oid)[:2, 3].copy() for oid in self.scene.objects}
        self._first_xy = {oid: xy.copy() for oid, xy in self._planned_xy.items()}
        self._object_of_target: dict[int, str] = {}
        self._reperceptions: list[dict] = []  # every fresh look at a moved object, for the summary
        self._start_monitors()
        if self.plan is not None:
            for oid, xy in self._planned_xy.items():
                number = self.plan.number_nearest(xy, max_distance_m=0.05)
                if number is not None:
                    self._object_of_target[number] = oid
        order, default_reps = scene_task(config, self.scene.spec)
        self.tasks = plan_tasks(self.scene, self.arm, order, config.repetitions or default_reps, number_of)
        self._placer = None
        if config.controller.assist_placing and self.motion is not None:
            self._placer = BoxPlacer(self.scene.box.inner_min_m, self.scene.box.inner_max_m)
        self.controller = SharedController(
            self.policy, targets, config.controller, motion=self.motion,
            placer=self._release_pose if self._placer is not None else None,
        )  # fmt: skip
        p_view = self.robot.link_pose("zed_left_optical_frame")[:3, 3]
        self.hand_mapper = FilteredHandMapper(self.mapper)
        if device is not None and not isinstance(device, InputDevice):
            device = device(self)
        self.device: InputDevice = device or SimulatedOperator(
            self._operator_goals(),
            self._observe_ee,
            self.mapper,
            p_tracker_hand_start=p_hand0,
            q_tracker_hand_start=q_hand0,
            p_base_view=p_view,
            stereo_baseline_m=float(
                np.linalg.norm(p_view - self.robot.link_pose("zed_right_optical_frame")[:3, 3])
            ),
            display=CONDITION_DISPLAY[config.condition],
            params=config.operator,
            seed=seed,
            observe_control=lambda t_s: ControlView.of(self.controller),
            observe_gripper=lambda t_s: self.robot.gripper.opening_m(),
            observe_place=lambda t_s: place_view_in_scene(self.scene, self._observe_ee(t_s)[:3, 3]),
            observe_object=self._observe_object,
        )
        if config.faults.device_faults:
            self.device = FaultyDevice(self.device, config.faults, seed)

    def _hand_quat_for(self, T_base_ee: np.ndarray) -> np.ndarray:
        """Tracker-frame controller orientation that eq. 3 maps onto ``T_base_ee`` (no offset)."""
        R_hand = self.mapper.R_base_tracker.T @ T_base_ee[:3, :3] @ self.mapper.R_controller_ee.T
        return Rotation.from_matrix(R_hand).as_quat()

    def _operator_goals(self):
        goals = []
        for task in self.tasks:
            goals += pick_and_place_goals(
                task.T_base_grasp,
                task.T_base_drop[:3, 3],
                self.T_home,
                pregrasp_offset_m=self.config.controller.pregrasp_offset_m,
                lift_m=self.config.controller.lift_height_m,
                select=task.number,
                target=task.name,
                p_base_target=self.scene.object_pose(task.name)[:3, 3],
            )
        return goals

    def _perceive_and_plan(self) -> Plan:
        """One Xtion capture at the current head pose -> numbered grasp targets (section III.A-B)."""
        planner_config = dataclasses.replace(
            self.config.planner, ik=self.config.ik, controller=self.config.controller
        )
        self._planner = GraspPlanner(self.arm, planner_config)
        self._xtion = Xtion.on_robot(self.robot, self.config.xtion, seed=self.seed)
        if self.config.faults.xtion_faults:
            self._xtion = FaultyXtion(self._xtion, self.config.faults, self.seed)
        frame = self._xtion.capture()
        table = self.scene.table
        center = (table.min_xy_m + table.max_xy_m) / 2
        self._plan_context = {
            "table": TableBox(
                table.top_height_m, (float(center[0]), float(center[1])), tuple(table.extents_m[:2])
            ),
            "q_seed": self.q_cmd.copy(),
            # Each object of a task has its own spot in the box; which one is the operator's
            # choice, so a grasp must place at every spot.
            "p_base_drop": np.array(
                [
                    [*(self.scene.box.center_m[:2] + spot), self.scene.box.inner_max_m[2] + DROP_CLEARANCE_M]
                    for spot in np.asarray(DROP_SPOTS_M)
                ]
            ),
        }
        plan = self._planner.plan(
            frame.points_base,
            frame.colors,
            p_base_camera=frame.T_base_camera[:3, 3],
            joint_positions=self.robot.joint_positions(),
            fixtures=self._fixture_obstacles(),
            **self._plan_context,
        )
        log.info("perception and grasp selection: %s ms", {k: round(v) for k, v in plan.time_ms.items()})
        return plan

    def _fixture_obstacles(self) -> tuple[Obstacle, ...]:
        """The table and the box (floor and four walls) as collision obstacles, from the scene
        file's geometry (the experimenter's setup, as a real robot's planning scene holds its
        furniture); the objects come from perception."""
        table = self.scene.table
        thickness = 0.04  # only the top matters: the arm works above it
        center = [*((table.min_xy_m + table.max_xy_m) / 2), table.top_height_m - thickness / 2]
        out = [Obstacle.box("table", [*table.extents_m, thickness], center)]
        box, spec = self.scene.box, self.scene.spec.box
        t = spec.wall_thickness_m
        lo = np.array([*(box.inner_min_m[:2] - t), box.inner_min_m[2] - t])
        hi = np.array([*(box.inner_max_m[:2] + t), box.inner_max_m[2]])
        mid, size = (lo + hi) / 2, hi - lo
        out.append(Obstacle.box("box_floor", [size[0], size[1], t], [mid[0], mid[1], lo[2] + t / 2]))
        for axis in (0, 1):
            for side, name in ((lo, "low"), (hi, "high")):
                wall_size = size.copy()
                wall_size[axis] = t
                wall_center = mid.copy()
                wall_center[axis] = side[axis] + (t / 2 if side is lo else -t / 2)
                out.append(Obstacle.box(f"box_wall_{'xy'[axis]}_{name}", wall_size, wall_center))
        return tuple(out)

    def _check_knocked_over(self, t_s: float, out: ControlOutput) -> None:
        """Look again at the selected target if its object fell over or slid away before the robot
        held it (its grasp was planned for where it stood). Detecting the motion reads the
        simulator at 10 Hz (a stand-in for a real system's scene monitoring); what follows is
        perception: once the object has come to rest, a fresh Xtion frame is compensated and the
        object's grasp selected again (:meth:`_reperceive`).
        """
        target = self.controller.selected
        if target is None or out.state.value == "post_grasping":
            return
        if out.phase is not None and out.phase.value in ("closing", "lifting"):
            return
        object_id = self._object_of_target.get(target.number)
        if object_id is None:
            return
        tilt_deg = self.scene.object_tilt_deg(object_id)
        moved_m = float(
            np.linalg.norm(self.scene.object_pose(object_id)[:2, 3] - self._planned_xy[object_id])
        )
        if not (tilt_deg > KNOCKED_OVER_TILT_DEG or moved_m > KNOCKED_OVER_SLIDE_M):
            return
        if target.feasible:
            how = "knocked over" if tilt_deg > KNOCKED_OVER_TILT_DEG else "pushed aside"
            reason = f"{object_id} {how} (tilted {tilt_deg:.0f} deg, moved {100 * moved_m:.1f} cm)"
            log.warning("%s: its grasp is no longer valid; it will be looked at again", reason)
            self.controller.invalidate_target(target.number, reason)
        looks = sum(r["object"] == object_id for r in self._reperceptions)
        p_hand = self.robot.link_pose(self.arm.ee_frame)[:2, 3]
        hand_clear = (
            np.linalg.norm(p_hand - self.scene.object_pose(object_id)[:2, 3]) > REPERCEIVE_HAND_CLEAR_M
        )
        if looks < MAX_REPERCEPTIONS and hand_clear and self.scene.object_speed(object_id) < REST_SPEED_M_S:
            self._reperceive(target, object_id, t_s)

    def _reperceive(self, target: GraspTarget, object_id: str, t_s: float) -> None:
        """A fresh frame of the head's Xtion, compensation and the grasp selection of one object."""
        t0 = time.perf_counter()
        frame = self._xtion.capture()
        planned = self._planner.replan_object(
            frame.points_base,
            frame.colors,
            number=target.number,
            p_base_near=np.array([*self._planned_xy[object_id], 0.0]),
            p_base_camera=frame.T_base_camera[:3, 3],
            joint_positions=self.robot.joint_positions(),
            obstacles=self.motion.world.obstacles_list() if self.motion else [],
            **self._plan_context,
        )
        record = {"t_s": round(t_s, 3), "object": object_id, "target": target.number, "wall_ms": 0.0}
        if planned is None:
            record["outcome"] = "not seen near where it stood"
        elif not planned.target.feasible:
            record["outcome"] = planned.target.reason
        else:
            record["outcome"] = "grasp selected again"
            self._planned_xy[object_id] = planned.p_base_object[:2].copy()
            self.controller.replace_target(planned.target)
            if self.motion is not None:
                self.motion.world.replace_obstacle(planned.obstacle)
        record["wall_ms"] = round(1e3 * (time.perf_counter() - t0), 1)
        self._reperceptions.append(record)
        log.info("%s looked at again in %.0f ms: %s", object_id, record["wall_ms"], record["outcome"])

    def _start_monitors(self) -> None:
        """What the run's monitors record, empty (at construction and when a run starts)."""
        self._disturbances = DisturbanceMonitor()
        self._failed_picks: list[dict] = []  # picks ended by a fall (experiment 1), for the summary
        # What the guard held the arm off, per tick, for the tracking measure: the collision
        # world's obstacles from each tick they changed on, and the obstacle excepted per tick.
        self._scene_log: list[tuple[int, tuple, list[Obstacle]]] = []
        self._excepted: list[str] = []
        self._awaiting_put_back: set[str] = set()  # fallen objects the experimenter will stand up
        self._q_at_last_check = self.q_cmd.copy()  # the arm command at the previous fall check
        self._releases_over_box: list[tuple[float, str]] = []  # (t, object) let go over the box

    def _object_in_hand(self, max_distance_m: float) -> str | None:
        """The scene object whose centroid is nearest the end-effector, if within ``max_distance_m``."""
        p_ee = self.robot.link_pose(self.arm.ee_frame)[:3, 3]
        distance = {
            oid: float(np.linalg.norm(self.scene.object_centroid(oid) - p_ee)) for oid in self.scene.objects
        }
        nearest = min(distance, key=distance.get, default=None)
        return nearest if nearest is not None and distance[nearest] < max_distance_m else None

    def _note_release(self, t_s: float) -> None:
        """The gripper opens: remember the object it let go of over the box's inside (one that
        is not placed after that fell or bounced out of the box)."""
        released = self._object_in_hand(MAX_HOLD_DISTANCE_M)
        if released is not None and self.scene.box.above_inside(self.scene.object_centroid(released)):
            self._releases_over_box.append((t_s, released))

    def _fell_out_of_box(self, placements: list) -> list[dict]:
        """Objects let go over the box and not placed after it (they fell or bounced out)."""
        out = []
        for t_release, name in self._releases_over_box:
            if not any(name == placed and t_place >= t_release for t_place, placed in placements):
                out.append({"t_s": round(t_release, 3), "object": name})
        return out

    def _put_back_fallen(self, t_s, out, placements, home_poses, released_at) -> None:
        """Experiment 1 (an object picked again and again): a bottle that fell over or off the
        table, once at rest, ends its pick as failed; the operator goes back home and the
        experimenter stands the bottle back where it was once the arm is still and clear of that
        place.
        One fall then costs one grasp, not the rest of the trial (measured before: an LCD
        operator who knocked the bottle off the table at its second pick spent the remaining
        270 s reaching for it)."""
        arm_still = float(np.max(np.abs(self.q_cmd - self._q_at_last_check))) < PUT_BACK_STILL_RAD
        self._q_at_last_check = self.q_cmd.copy()
        for object_id in list(self._awaiting_put_back):
            if not arm_still:
                continue  # the operator is still moving the arm (home, after the fall)
            lying = self.scene.object_pose(object_id)
            self.scene.set_object_pose(object_id, home_poses[object_id])
            if self.scene.near_robot(object_id, PUT_BACK_CLEARANCE_M):
                self.scene.set_object_pose(object_id, lying)  # the hand is still near its place
                continue
            self._awaiting_put_back.discard(object_id)
            released_at[object_id] = t_s
            self._put_back(object_id)
        if out.state.value in ("grasping", "post_grasping"):
            return  # the robot's motion under way ends first (its target is invalidated)
        held = self._held_object(out)
        for object_id in dict.fromkeys(self._pending(placements)):
            if object_id == held or object_id in self._awaiting_put_back:
                continue
            if sum(t.name == object_id for t in self.tasks) < 2:
                continue
            tilt_deg = self.scene.object_tilt_deg(object_id)
            off_table = self.scene.object_centroid(object_id)[2] < self.scene.table.top_height_m
            at_rest = self.scene.object_speed(object_id) < REST_SPEED_M_S
            if not ((tilt_deg > KNOCKED_OVER_TILT_DEG or off_table) and at_rest):
                continue
            how = "fell off the table" if off_table else f"knocked over (tilted {tilt_deg:.0f} deg)"
            log.warning("t=%.2fs %s %s: this pick failed; the experimenter puts it back", t_s, object_id, how)
            self._failed_picks.append({"t_s": round(t_s, 3), "object": object_id, "reason": how})
            self._awaiting_put_back.add(object_id)
            abandon = getattr(self.device, "abandon_pick", None)
            if abandon is not None:
                abandon(t_s)

    def _put_back(self, object_id: str) -> None:
        """The object stands where it was first perceived again: its target, its obstacle in the
        collision world (taken out when it was carried into the box) and its monitored place are
        those of the first look. Without the obstacle the robot's motions and the guard did not
        know of the bottle put back (measured: experiment 1's fourth pick pushed it over)."""
        number = next((n for n, oid in self._object_of_target.items() if oid == object_id), None)
        if self.plan is None or number is None:
            return
        first = next(o for o in self.plan.objects if o.target.number == number)
        self._planned_xy[object_id] = self._first_xy[object_id].copy()
        if self.controller.targets[number] is not first.target:
            self.controller.replace_target(first.target)
        if self.motion is not None and first.obstacle is not None:
            self.motion.world.replace_obstacle(first.obstacle)

    def _guarded(self, q_next: np.ndarray, state: str) -> np.ndarray:
        """The IK's next command, its step kept out of collision by the guard. The selected target
        is excepted (the operator's own grasp goes round it and the hand carries it) but not under
        assistance, where the blend moves the hand: it turns the gripper toward the pre-grasp
        beside the target, and unguarded a finger swept into it (measured: a bottle pushed 1.5 cm
        during assistance, then 3 cm, its grasp lost and the bottle knocked over)."""
        if self.guard is None:
            return q_next
        selected = self.controller.selected
        excepted = selected is not None and state != "assistance"
        self.guard.ignore(selected.obstacle if excepted else "")
        result = self.guard.filter(self.q_cmd, q_next - self.q_cmd, self.dt_s, self.ik.step_bound(self.dt_s))
        stats = self._guard_stats
        stats["ticks_constrained"] += int(result.constrained_pairs > 0)
        stats["ticks_changed"] += int(result.changed)
        stats["failures"] += int(bool(result.failed))
        stats["min_distance_m"] = min(stats["min_distance_m"], result.min_distance_m)
        if result.changed:
            obstacle = result.nearest.split("/")[-1]
            stats["changed_near"][obstacle] = stats["changed_near"].get(obstacle, 0) + 1
        return self.q_cmd + result.dq

    def _branch_switching(self, t_s: float, out: ControlOutput, T_ik: np.ndarray) -> np.ndarray | None:
        """The branch switch's command this tick, if one is under way or starts now (the operator
        driving, the arm stuck off a command it could follow on another branch), else None."""
        if (
            self.branch is None
            or out.state.value not in ("initial", "post_grasping")
            or self.controller.placing
        ):
            self._end_switch()
            return None
        if self._switch is None:
            trajectory = self.branch.update(t_s, self.q_cmd, T_ik, held=self._held_obstacle(out))
            if trajectory is None:
                return None
            self._switch = (trajectory, t_s)
        trajectory, t0 = self._switch
        if t_s - t0 >= trajectory.duration_s:
            self._end_switch()
        return trajectory.at(t_s - t0)

    def _end_switch(self) -> None:
        self._switch = None
        if self.branch is not None:
            self.branch.reset()

    def _held_in_hand(self) -> tuple[Obstacle, np.ndarray] | None:
        """The selected object's obstacle and its pose in the end-effector frame, held as it was
        grasped (``T_ee_object``), or None without an active grasp or an obstacle."""
        selected, T_grasp = self.controller.selected, self.controller.T_base_active_grasp
        if selected is None or T_grasp is None or self.motion is None:
            return None
        obstacle = self.motion.world.obstacles.get(selected.obstacle)
        if obstacle is None:
            return None
        return obstacle, np.linalg.inv(T_grasp) @ obstacle.T_base_obstacle

    def _release_pose(self, T_base_ee: np.ndarray) -> np.ndarray | None:
        """Placing assistance: where to let go of the held object (None: not over the box)."""
        held = self._held_in_hand()
        if held is None or not isinstance(held[0].geometry, coal.Cylinder):
            return None
        obstacle, T_ee_object = held
        geometry = obstacle.geometry
        return self._placer.release_pose(T_base_ee, T_ee_object, geometry.radius, 2.0 * geometry.halfLength)

    def _held_obstacle(self, out: ControlOutput) -> Obstacle | None:
        """The object in the gripper, as an obstacle where it is now (carried at the grasp it
        was taken with), or None."""
        held = self._held_in_hand() if out.state.value == "post_grasping" else None
        if held is None:
            return None
        obstacle, T_ee_object = held
        return dataclasses.replace(obstacle, T_base_obstacle=self.arm.fk(self.q_cmd) @ T_ee_object)

    def _posture(self, out: ControlOutput) -> np.ndarray | None:
        """The IK's preferred posture: the default moved towards the controller's ``q_posture`` by
        its weight (the robot's share of authority), None for the default."""
        if out.q_posture is None:
            return None
        w = float(np.clip(out.posture_weight, 0.0, 1.0))
        return (1.0 - w) * self.arm.q_prefer + w * np.asarray(out.q_posture, dtype=float)

    def _inside_reach(self, T_base_cmd: np.ndarray) -> np.ndarray:
        """The IK target, its position clamped into the arm's reach ball around the shoulder.

        An operator can drive the mapped hand anywhere; the robot is asked for the nearest point it
        could reach, never for a pose metres away (which would wind the arm into its limits).
        """
        offset = T_base_cmd[:3, 3] - self._p_shoulder
        dist = float(np.linalg.norm(offset))
        if dist <= self._reach_m:
            return T_base_cmd
        if not self._clamp_logged:
            log.warning("commanded pose %.2f m from the shoulder, beyond the arm's reach: clamped", dist)
            self._clamp_logged = True
        T = T_base_cmd.copy()
        T[:3, 3] = self._p_shoulder + offset * (self._reach_m / dist)
        return T

    def _observe_ee(self, t_s: float) -> np.ndarray:
        return self.robot.link_pose(self.arm.ee_frame)

    def _observe_object(self, t_s: float, name: str) -> np.ndarray | None:
        """Where the view shows object ``name`` standing [m] (base frame); None if it is not in
        the scene or does not stand (leaning more than ``KNOCKED_OVER_TILT_DEG``: the
        experimenter's to stand up, not the operator's to reach for)."""
        if name not in self.scene.objects or self.scene.object_tilt_deg(name) > KNOCKED_OVER_TILT_DEG:
            return None
        return self.scene.object_pose(name)[:3, 3]

    def close(self) -> None:
        self.world.close()

    # -- the loop -----------------------------------------------------------------------------
    def run(self, progress: Callable[[float, int, int], None] | None = None, recorder=None) -> RunResult:
        """Step the session until the task is done, the operator has given up, or the time limit.

        ``recorder`` (a :class:`~sharedgrasp.video.ViewRecorder`) renders the condition's view at
        its own frame rate; without one no camera is rendered during control.
        """
        with recorder or NullRecorder() as rec:
            return self._run(progress, rec)

    def _run(self, progress, recorder) -> RunResult:
        traj = TrajectoryLog()
        events: list = []
        placements: list[tuple[float, str]] = []
        samples: list = []
        object_poses: dict[str, list] = {oid: [] for oid in self.scene.objects}
        home_poses = {oid: self.scene.object_pose(oid) for oid in self.scene.objects}
        self._start_monitors()
        released_at: dict[str, float] = {}
        t_s, t_done, t_operator_done = 0.0, math.nan, math.nan
        wall0 = time.perf_counter()
        self.robot.reset_arm(self.q_cmd)
        n_ticks = int(self.config.max_duration_s / self.dt_s)
        for tick in range(n_ticks):
            carried = self.controller.selected if self.controller.state.value == "post_grasping" else None
            sample = self.device.read(t_s)
            samples.append(sample)
            est = self.filter.update(sample)
            T_hand = self.hand_mapper.update(est)
            if T_hand is None:  # no pose yet: hold the arm where it is
                T_hand = self.arm.fk(self.q_cmd)
            out = self.controller.update(
                ControlInput(
                    t_s,
                    T_hand,
                    tracking_ok=not est.tracking_lost,
                    trigger=sample.trigger > 0.5,
                    select=sample.select,
                    abort=sample.grip_button,
                ),
                RobotFeedback(
                    gripper_closed=self._gripper_settled.update(self.robot.gripper),
                    gripper_opening_m=self.robot.gripper.opening_m(),
                    T_base_ee=self.robot.link_pose(self.arm.ee_frame),
                    q_arm_cmd=self.q_cmd,
                ),
            )
            if out.reanchor and est.has_pose:
                self.mapper.anchor(out.T_base_ee_cmd, est.p_tracker_controller, est.q_tracker_controller)
            events += out.events
            self._events = events
            if carried is not None and self.motion is not None and out.state.value == "initial":
                self.motion.world.remove_obstacle(
                    carried.obstacle
                )  # let go over the box: gone from the table
            self.ik.set_preferred_posture(self._posture(out))
            if out.q_arm_cmd is not None:  # the robot's planned joint motion
                self.q_cmd = out.q_arm_cmd
                self._end_switch()
            else:
                T_ik = self._inside_reach(out.T_base_ee_cmd)
                q_switch = self._branch_switching(t_s, out, T_ik)
                if q_switch is not None:
                    self.q_cmd = q_switch
                else:
                    self.q_cmd = self._guarded(self.ik.step(self.q_cmd, T_ik, self.dt_s), out.state.value)
            self.robot.command_arm(self.q_cmd)
            if out.gripper_close != self.robot.gripper.is_closing:
                if not out.gripper_close:
                    self._note_release(t_s)
                self.robot.gripper.close() if out.gripper_close else self.robot.gripper.open()
            self.world.step_for(self.dt_s)
            t_s = (tick + 1) * self.dt_s
            traj.append(self._row(t_s, sample, est, T_hand, out))
            self._note_guarded_scene(len(traj) - 1, out.state.value)
            selected = self.controller.selected
            recorder.maybe_capture(t_s, ViewOverlay(selected.number if selected else None, out.state.value))
            if tick % 10 == 0:
                self._put_back_fallen(t_s, out, placements, home_poses, released_at)
            if self.plan is not None and tick % 10 == 0:
                self._check_knocked_over(t_s, out)
            if tick % 10 == 0:
                self._monitor_disturbances(t_s, out, placements, released_at)
            for object_id in self._newly_placed(placements):
                placements.append((t_s, object_id))
                log.info("t=%.2fs %s is in the box (%d/%d)", t_s, object_id, len(placements), len(self.tasks))
                if object_id in self._pending(placements):
                    # The experimenter puts the bottle back for the next repetition (experiment 1).
                    self.scene.set_object_pose(object_id, home_poses[object_id])
                    released_at[object_id] = t_s  # put back: a new rest pose
                    self._put_back(object_id)
            if progress is not None:
                progress(t_s, len(placements), len(self.tasks))
            for object_id, track in object_poses.items():
                T = self.scene.object_pose(object_id)
                track.append([*T[:3, 3], *quat_from_matrix(T[:3, :3])])
            if self.device.done and len(placements) >= len(self.tasks):
                t_done = t_s
                break
            if self.device.done:
                # The operator has finished (or given up) with objects not placed: let what it
                # released settle, then stop instead of idling to the time limit.
                t_operator_done = t_s if math.isnan(t_operator_done) else t_operator_done
                if t_s - t_operator_done > SETTLE_AFTER_OPERATOR_S:
                    log.warning(
                        "the operator finished with %d of %d placements", len(placements), len(self.tasks)
                    )
                    break
        wall_s = time.perf_counter() - wall0
        summary = self._summary(traj, placements, t_done, wall_s)
        faults = self._fault_summary()
        if faults is not None:
            summary["faults"] = faults
        poses = {k: np.asarray(v, dtype=float).reshape(-1, 7) for k, v in object_poses.items()}
        return RunResult(summary, traj, events, samples, poses)

    def _monitor_disturbances(
        self, t_s: float, out: ControlOutput, placements: list, released_at: dict
    ) -> None:
        """Feed the disturbance monitor: what is handled, and whether the robot has authority."""
        held = self._held_object(out)
        if held is not None:
            released_at[held] = t_s  # falling into the box after the release is not a disturbance
        handled = {name for name, t in released_at.items() if t_s - t < SETTLE_AFTER_OPERATOR_S}
        # Placed for good (an object picked again, experiment 1's, is watched again once put back).
        handled |= {name for _, name in placements} - set(self._pending(placements))
        if held is not None:
            handled.add(held)
        robot = out.state.value == "grasping" or (out.state.value == "assistance" and out.alpha < 0.5)
        poses = {oid: self.scene.object_pose(oid) for oid in self.scene.objects}
        self._disturbances.update(t_s, poses, handled, robot)

    def _held_object(self, out: ControlOutput) -> str | None:
        """The scene object the gripper is closing on or holding (robot's grasp or operator's)."""
        return self._object_in_hand(0.1) if out.gripper_close else None

    def _note_guarded_scene(self, tick: int, state: str) -> None:
        """Keep what the guard holds the arm off at ``tick`` (see ``_start_monitors``)."""
        obstacles = self._collision_world.obstacles
        key = tuple((name, id(o)) for name, o in obstacles.items())
        if not self._scene_log or self._scene_log[-1][1] != key:
            self._scene_log.append((tick, key, list(obstacles.values())))
        selected = self.controller.selected
        excepted = selected is not None and state != "assistance" and self.guard is not None
        self._excepted.append(selected.obstacle if excepted else "")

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

    def _tracking_error(self, traj: TrajectoryLog) -> dict:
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
            seed=self.seed, collision_free_at=self._collision_free_at(), q=q_rad,
            velocity_limit=np.asarray(self.arm.model.velocityLimit, dtype=float)[: self.arm.nq],
        )  # fmt: skip

    def _per_object(self, traj: TrajectoryLog, placements: list) -> list[dict]:
        """Per placement: its object, the time since the previous one and the hand path meanwhile."""
        if not len(traj):
            return []
        t = traj.column("t_s")
        p = np.column_stack([traj.column(f"filtered_hand_{a}_m") for a in "xyz"])
        rows, t_prev = [], 0.0
        for t_s, name in placements:
            window = (t > t_prev) & (t <= t_s) & np.all(np.isfinite(p), axis=1)
            path = hand_path_m(p[window], self.config.control_rate_hz) if window.sum() > 1 else 0.0
            rows.append(
                {"object": name, "t_s": round(t_s, 3), "time_s": round(t_s - t_prev, 3), "hand_path_m": path}
            )
            t_prev = t_s
        return rows

    def _plan_summary(self) -> dict:
        return {
            "time_ms": {k: round(v, 1) for k, v in self.plan.time_ms.items()},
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
                for o in self.plan.objects
            ],
        }

    def _pending(self, placements: list[tuple[float, str]]) -> list[str]:
        """The task objects still to be placed (one entry per remaining pick), in task order."""
        pending = [t.name for t in self.tasks]
        for _, name in placements:
            pending.remove(name)
        for pick in self._failed_picks:
            pending.remove(pick["object"])
        return pending

    def _newly_placed(self, placements: list[tuple[float, str]]) -> list[str]:
        """A task object still to be placed, once it rests in the box and the gripper has let go.

        Any pending object counts, not only the current pick's: an operator who gives up on one
        bottle and places the next has placed that one.
        """
        if self.robot.gripper.is_closing:
            return []
        for name in dict.fromkeys(self._pending(placements)):
            if self.scene.in_box(name):
                return [name]
        return []

    def _row(self, t_s, sample, est, T_hand, out: ControlOutput) -> dict:
        T_ee = self.robot.link_pose(self.arm.ee_frame)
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
        row |= {f"q{i + 1}_rad": v for i, v in enumerate(self.robot.arm_q())}
        row |= {
            "gripper_close": out.gripper_close,
            "gripper_opening_m": self.robot.gripper.opening_m(),
            "state": out.state.value,
            "alpha": out.alpha,
            "target": out.target or "",
        }
        return row

    def _fault_summary(self) -> dict | None:
        """What the injected faults did (None without faults)."""
        if not (self.config.faults.device_faults or self.config.faults.xtion_faults):
            return None
        out = {}
        if isinstance(self.device, FaultyDevice):
            out["device"] = self.device.counts.as_dict()
        xtion = getattr(self, "_xtion", None)
        if isinstance(xtion, FaultyXtion):
            out["xtion"] = {"frames_lost": xtion.frames_lost, "frames_with_holes": xtion.frames_with_holes}
        return out

    def _summary(self, traj: TrajectoryLog, placements: list, t_done: float, wall_s: float) -> dict:
        p = np.column_stack([traj.column(f"filtered_hand_{a}_m") for a in "xyz"])
        p = p[np.all(np.isfinite(p), axis=1)]
        t_end = float(traj.column("t_s")[-1]) if len(traj) else 0.0
        success = math.isfinite(t_done) and len(placements) >= len(self.tasks)
        return {
            "success": bool(success),
            # until the last object is in the box (paper IV.A-B); the run itself ends when the
            # operator is back home (``simulated_s``)
            "completion_time_s": round(placements[-1][0], 6) if success else None,
            "hand_path_m": hand_path_m(p, self.config.control_rate_hz) if len(p) else 0.0,
            "objects_placed": len(placements),
            "objects_total": len(self.tasks),
            "placements": [{"t_s": round(t, 6), "object": name} for t, name in placements],
            "failed_picks": list(self._failed_picks),
            "fell_out_of_box": self._fell_out_of_box(placements),
            "seed": self.seed,
            "scenario": self.config.scenario,
            "condition": self.config.condition,
            "policy": self.config.policy_name,
            "simulated_s": t_end,
            "wall_s": wall_s,
            "real_time_factor": t_end / wall_s if wall_s > 0 else None,
            "states_visited": sorted({s for s in traj.column("state")}) if len(traj) else [],
            "plan": None if self.plan is None else self._plan_summary(),
            "per_object": self._per_object(traj, placements),
            "states_timeline": [
                {"t_s": round(e.t_s, 3), "from": e.from_state, "to": e.to_state, "reason": e.text}
                for e in self._events
                if e.kind == "transition"
            ],
            "tracking_error": self._tracking_error(traj),
            "takeovers": [dataclasses.asdict(t) for t in self.controller.takeovers],
            "hand_backs": [
                {"t_s": round(e.t_s, 3), "from": e.from_state, "reason": e.text}
                for e in self._events
                if e.kind == "transition"
                and e.to_state == "initial"
                and e.from_state in ("assistance", "grasping")
                and not e.text.startswith("hand left the assistance radius")
            ],
            "disturbances": list(self._disturbances.events),
            "branch_switches": self.branch.summary() if self.branch is not None else None,
            "collision_guard": {
                "active": self.guard is not None,
                **{
                    k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                    for k, v in self._guard_stats.items()
                },
            },
            "reperceptions": list(self._reperceptions),
            "authority_trace": {  # alpha at 10 Hz (nan: tracking lost in assistance)
                "t_s": [round(float(v), 3) for v in traj.column("t_s")[::10]],
                "alpha": [
                    None if not np.isfinite(v) else round(float(v), 4) for v in traj.column("alpha")[::10]
                ],
            },
        }
