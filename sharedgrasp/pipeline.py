"""The run pipeline: the composition root that wires one teleoperation session together.

Each control tick: ``device sample -> teleoperation loop (Kalman filter, motion mapping eq. 2-3,
shared controller eq. 11-13 / Fig. 7, null-space IK eq. 5-7, reach clamp, collision guard, branch
switch) -> robot in pybullet -> scene monitor -> run record``, at a fixed control rate, until the
task is done or the time limit passes; with an operator's headset (OpenVR, SC and HMD) the robot's
head follows it (:mod:`sharedgrasp.teleop.head`). It owns no algorithm: the loop
(:mod:`sharedgrasp.teleop_loop`) knows nothing of the simulator, the scene monitor
(:mod:`sharedgrasp.scene_monitor`) watches the objects, the record (:mod:`sharedgrasp.run_record`)
keeps each tick and makes the summary.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from scipy.spatial.transform import Rotation

from sharedgrasp.control.placing import BoxPlacer
from sharedgrasp.control.policies import ArbitrationPolicy, make_policy
from sharedgrasp.control.shared_control import ControllerConfig
from sharedgrasp.errors import ConfigError
from sharedgrasp.grasping.collision import TableBox
from sharedgrasp.kinematics.ik import IkConfig, NullSpaceIK
from sharedgrasp.kinematics.model import ArmModel
from sharedgrasp.messages import GraspTarget, RobotState, TeleopCommand
from sharedgrasp.motion.branch import BranchOptions, BranchSwitch
from sharedgrasp.motion.guard import CollisionGuard, GuardOptions
from sharedgrasp.motion.planner import JointPlanner, PlannerOptions
from sharedgrasp.motion.world import CollisionWorld, Obstacle
from sharedgrasp.planning import GraspPlanner, Plan, PlannerConfig
from sharedgrasp.run_record import RunFacts, RunRecord, RunResult
from sharedgrasp.scene_monitor import KNOCKED_OVER_TILT_DEG, SETTLE_AFTER_OPERATOR_S, SceneMonitor
from sharedgrasp.sim.contact_spikes import ContactSpikes
from sharedgrasp.sim.scene import Scene
from sharedgrasp.sim.world import World, WorldConfig
from sharedgrasp.sim.xtion import Xtion, XtionConfig
from sharedgrasp.sim.zed import ZedConfig, ZedDepth, ZedMini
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
from sharedgrasp.teleop.head import HeadLimits, HeadTrace, HeadTracker
from sharedgrasp.teleop.mapping import MappingConfig, MotionMapper
from sharedgrasp.teleop.operator import ControlView, OperatorParams, SimulatedOperator, pick_and_place_goals
from sharedgrasp.teleop.placing import place_view_in_scene
from sharedgrasp.teleop.views import ViewOverlay
from sharedgrasp.teleop_loop import TeleopLoop
from sharedgrasp.video import NullRecorder

log = logging.getLogger(__name__)

Condition = Literal["sc", "hmd", "lcd"]
CONDITION_DISPLAY = {"sc": "stereo", "hmd": "stereo", "lcd": "mono"}  # paper section IV.A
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


class Session:
    """One run: builds the world from a :class:`RunConfig`, then :meth:`run` steps it.

    The composition root of a run: the pybullet world and scene, the perception's grasp plan
    (under assistance), the :class:`~sharedgrasp.teleop_loop.TeleopLoop` that turns device
    samples into joint commands, the :class:`~sharedgrasp.scene_monitor.SceneMonitor` that
    watches the objects, and the :class:`~sharedgrasp.run_record.RunRecord` of each tick.
    """

    def __init__(
        self,
        config: RunConfig,
        seed: int,
        *,
        gui: bool = False,
        device: InputDevice | Callable[[Session], InputDevice] | None = None,
        head_follows_headset: bool = False,
    ):
        """``device`` replaces the simulated operator (e.g. a :class:`ReplayDevice` or a real VR
        controller); its samples are expected in the same tracker frame and start pose. A callable
        is a factory called with the built session (for a device that needs its GUI client, robot
        or motion mapping, e.g. the keyboard).

        ``head_follows_headset``: the device's headset pose (``q_tracker_hmd``) is the operator's
        head (a person wearing a tracked HMD, ``run --device openvr``). Under SC and HMD, where
        the operator wears it (paper, section IV.A), the robot's head then follows it once the
        loop runs (:meth:`_follow_headset`); the start-up perception has already looked at the
        scene's predefined angle. Under LCD, and by default, the head holds that angle."""
        config.validate()
        self.config = config
        self.seed = seed
        self.dt_s = 1.0 / config.control_rate_hz
        self.world = World(config.world, gui=gui)
        self.scene = Scene.build(self.world, config.scene or config.scenario)
        self.robot = self.scene.robot
        self.arm = ArmModel()
        q_home = self.scene.arm_home_q.copy()
        self.T_home = self.arm.fk(q_home)
        mapper = MotionMapper.from_config(config.mapping)
        p_hand0 = np.asarray(config.tracker_start_p_m, dtype=float)
        q_hand0 = _hand_quat_for(mapper, self.T_home)
        mapper.anchor(self.T_home, p_hand0, q_hand0)
        self.policy = _make_policy(config)
        self.plan: Plan | None = None
        self.motion: JointPlanner | None = None
        self._xtion = self._planner = None
        self._plan_context: dict = {}
        if self.policy.assists:
            self.robot.reset_arm(q_home)
            self.plan = self._perceive_and_plan(q_home)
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
        self.collision_world = world  # what the robot knows of the scene: its motions' and the guard's
        guarded = config.guard.enabled and (self.policy.assists or config.guard.in_direct_control)
        branch = (
            BranchSwitch(self.motion, config.branch, seed=seed)
            if self.motion is not None and config.branch.enabled
            else None
        )
        order, default_reps = scene_task(config, self.scene.spec)
        self.tasks = plan_tasks(self.scene, self.arm, order, config.repetitions or default_reps, number_of)
        box_placer = None
        if config.controller.assist_placing and self.motion is not None:
            box_placer = BoxPlacer(self.scene.box.inner_min_m, self.scene.box.inner_max_m)
        self.loop = TeleopLoop(
            self.arm, q_home, self.dt_s,
            pose_filter=KalmanPoseFilter(config.filter), mapper=mapper, ik=NullSpaceIK(self.arm, config.ik),
            policy=self.policy, targets=targets, controller_config=config.controller, motion=self.motion,
            box_placer=box_placer, guard=CollisionGuard(world, config.guard) if guarded else None,
            branch=branch,
        )  # fmt: skip
        self.head = self._head_tracker(mapper) if head_follows_headset else None
        self.head_trace: HeadTrace | None = None
        self.monitor = SceneMonitor(
            self.scene, self.arm, self.loop, self.tasks, plan=self.plan, planner=self._planner,
            xtion=self._xtion, plan_context=self._plan_context, on_failed_pick=self._pick_failed,
            head_moves=self.head is not None,
            box_camera=self._box_camera() if self.plan is not None else None,
        )  # fmt: skip
        if device is not None and not isinstance(device, InputDevice):
            device = device(self)
        self.device: InputDevice = device or self._simulated_operator(p_hand0, q_hand0)
        if config.faults.device_faults:
            self.device = FaultyDevice(self.device, config.faults, seed)
        self._spikes = (
            ContactSpikes(self.scene, config.faults, seed) if config.faults.physics_faults else None
        )

    def _head_tracker(self, mapper: MotionMapper) -> HeadTracker | None:
        """The head's tracker of the headset when the condition shows the view in the HMD (SC,
        HMD), else None. It shares the arm mapping's tracker calibration, so looking and moving
        the hand "forward" mean the same robot direction, and starts from the head's angles."""
        if CONDITION_DISPLAY[self.config.condition] != "stereo":
            return None
        return HeadTracker(HeadLimits.from_urdf(self.robot.urdf_path), R_base_tracker=mapper.R_base_tracker)

    def _pick_failed(self, t_s: float) -> None:
        """A pick failed by a fall: a device that can be told so (the simulated operator) goes
        home; a person sees the fall."""
        abandon = getattr(self.device, "abandon_pick", None)
        if abandon is not None:
            abandon(t_s)

    def _simulated_operator(self, p_hand0: np.ndarray, q_hand0: np.ndarray) -> SimulatedOperator:
        """The seeded operator model, seeing the scene through the condition's display."""
        p_view = self.robot.link_pose("zed_left_optical_frame")[:3, 3]
        return SimulatedOperator(
            self._operator_goals(),
            self._observe_ee,
            self.loop.mapper,
            p_tracker_hand_start=p_hand0,
            q_tracker_hand_start=q_hand0,
            p_base_view=p_view,
            stereo_baseline_m=float(
                np.linalg.norm(p_view - self.robot.link_pose("zed_right_optical_frame")[:3, 3])
            ),
            display=CONDITION_DISPLAY[self.config.condition],
            params=self.config.operator,
            seed=self.seed,
            observe_control=lambda t_s: ControlView.of(self.loop.controller),
            observe_gripper=lambda t_s: self.robot.gripper.opening_m(),
            observe_place=lambda t_s: place_view_in_scene(self.scene, self._observe_ee(t_s)[:3, 3]),
            observe_object=self._observe_object,
        )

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

    def _perceive_and_plan(self, q_seed: np.ndarray) -> Plan:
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
            "q_seed": q_seed.copy(),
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

    def _box_camera(self) -> ZedDepth:
        """The head's stereo depth for the looks into the box: the ZED Mini's left camera at WVGA
        (the SDK computes depth at the capture resolution; in the default run of seed 0 a look
        took 0.46 s against 2.7 s at HD720, and its 5.6 mm depth error at 0.7 m is under the
        1.5 cm columns it feeds)."""
        return ZedDepth(ZedMini.on_robot(self.robot, ZedConfig(mode="WVGA")), seed=self.seed)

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

    def _observe_ee(self, t_s: float) -> np.ndarray:
        return self.robot.link_pose(self.arm.ee_frame)

    def _observe_object(self, t_s: float, name: str) -> np.ndarray | None:
        """Where the view shows object ``name`` standing [m] (base frame); None if it is not in
        the scene or does not stand (leaning more than ``KNOCKED_OVER_TILT_DEG``: the
        experimenter's to stand up, not the operator's to reach for)."""
        if name not in self.scene.objects or self.scene.object_tilt_deg(name) > KNOCKED_OVER_TILT_DEG:
            return None
        return self.scene.object_pose(name)[:3, 3]

    def _measured(self) -> RobotState:
        """The robot as its sensors report it now."""
        gripper = self.robot.gripper
        return RobotState(
            T_base_ee=self.robot.link_pose(self.arm.ee_frame),
            gripper_opening_m=gripper.opening_m(),
            gripper_closing=gripper.is_closing,
            q_arm_rad=self.robot.arm_q(),
        )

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
        facts = RunFacts(
            self.seed, self.config.scenario, self.config.condition, self.config.policy_name,
            self.config.control_rate_hz,
        )  # fmt: skip
        record = RunRecord(self.arm, self.collision_world, self.scene.objects, facts)
        monitor, loop = self.monitor, self.loop
        monitor.reset()
        t_s, t_done, t_operator_done = 0.0, math.nan, math.nan
        wall0 = time.perf_counter()
        self.robot.reset_arm(loop.q_cmd_rad)
        if self.head is not None:  # from the head's angle, at the joints' speed limits
            self.head.start_at(*self.robot.head_q())
            self.head_trace = HeadTrace()
        n_ticks = int(self.config.max_duration_s / self.dt_s)
        for tick in range(n_ticks):
            sample = self.device.read(t_s)
            command = loop.step(t_s, sample, self._measured())
            self._command_robot(t_s, command)
            self._follow_headset(sample)
            if self._spikes is not None:
                self._spikes.before_step(t_s, self.dt_s)
            self.world.step_for(self.dt_s)
            t_s = (tick + 1) * self.dt_s
            excepted = loop.guard_excepted(command.control.state.value) if loop.guard is not None else ""
            record.add_tick(t_s, sample, command, self._measured(), excepted)
            selected = loop.controller.selected
            overlay = ViewOverlay(selected.number if selected else None, command.control.state.value)
            recorder.maybe_capture(t_s, overlay)
            monitor.update(tick, t_s, command.control)
            placed = len(monitor.placements)
            if progress is not None:
                progress(t_s, placed, len(self.tasks))
            record.add_object_poses({oid: self.scene.object_pose(oid) for oid in self.scene.objects})
            if self.device.done and placed >= len(self.tasks):
                t_done = t_s
                break
            if self.device.done:
                # The operator has finished (or given up) with objects not placed: let what it
                # released settle, then stop instead of idling to the time limit.
                t_operator_done = t_s if math.isnan(t_operator_done) else t_operator_done
                if t_s - t_operator_done > SETTLE_AFTER_OPERATOR_S:
                    log.warning("the operator finished with %d of %d placements", placed, len(self.tasks))
                    break
        wall_s = time.perf_counter() - wall0
        summary = record.summary(
            placements=monitor.placements, objects_total=len(self.tasks), t_done=t_done, wall_s=wall_s,
            monitor=monitor, controller=loop.controller, plan=self.plan,
            branch_summary=loop.branch.summary() if loop.branch is not None else None,
            guard_active=loop.guard is not None, guard_stats=loop.guard_stats,
        )  # fmt: skip
        if self.head_trace is not None:
            summary["head"] = self.head_trace.summary()
        faults = self._fault_summary()
        if faults is not None:
            summary["faults"] = faults
        return record.result(summary)

    def _command_robot(self, t_s: float, command: TeleopCommand) -> None:
        """Send the loop's joint and gripper commands to the simulated robot (a release is noted
        for the monitor: an object let go over the box that is not placed after fell out)."""
        self.robot.command_arm(command.q_arm_cmd_rad)
        gripper = self.robot.gripper
        if command.gripper_close != gripper.is_closing:
            if not command.gripper_close:
                self.monitor.note_release(t_s)
            gripper.close() if command.gripper_close else gripper.open()

    def _follow_headset(self, sample) -> None:
        """Turn the robot's head towards where the headset looks (within the joints' limits and
        speed limits); the head cameras (ZED Mini, Xtion) render from its live pose. A sample
        without a headset pose (lost, or a device without one) leaves the head where it is."""
        if self.head is None or sample.q_tracker_hmd is None:
            return
        command = self.head.update(sample.q_tracker_hmd, self.dt_s)
        self.robot.command_head(command.pan_rad, command.tilt_rad)
        self.head_trace.add(command)

    def _fault_summary(self) -> dict | None:
        """What the injected faults did (None without faults)."""
        faults = self.config.faults
        if not (faults.device_faults or faults.xtion_faults or faults.physics_faults):
            return None
        out = {}
        if isinstance(self.device, FaultyDevice):
            out["device"] = self.device.counts.as_dict()
        if isinstance(self._xtion, FaultyXtion):
            out["xtion"] = {
                "frames_lost": self._xtion.frames_lost,
                "frames_with_holes": self._xtion.frames_with_holes,
            }
        if self._spikes is not None:
            out["contact_spikes"] = self._spikes.summary()
        return out


def _hand_quat_for(mapper: MotionMapper, T_base_ee: np.ndarray) -> np.ndarray:
    """Tracker-frame controller orientation that eq. 3 maps onto ``T_base_ee`` (no offset)."""
    R_hand = mapper.R_base_tracker.T @ T_base_ee[:3, :3] @ mapper.R_controller_ee.T
    return Rotation.from_matrix(R_hand).as_quat()
