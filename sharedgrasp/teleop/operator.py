"""A simulated teleoperator: a seeded model of a person moving a VR controller to reach goals.

The operator is an :class:`~sharedgrasp.teleop.devices.InputDevice`. It is given a task, a list
of :class:`Goal` (desired end-effector poses in the robot base frame, each with a gripper
command and a dwell), and an ``observe`` callback returning the robot's actual end-effector
pose, and closes the loop through what it sees: reaction or preparation, a minimum-jerk primary
sub-movement planned from the perceived error with a Fitts duration and signal-dependent
end-point noise, corrective sub-movements until the perceived error is inside the goal's
tolerance, a confirm-and-press on the trigger, the goal's dwell. ``docs/operator.md`` describes
the model, its sources and its limitations.

Its parts, one module each:

- :mod:`~sharedgrasp.teleop.operator_params`: every parameter with its source;
- :mod:`~sharedgrasp.teleop.goals`: the task as goals;
- :mod:`~sharedgrasp.teleop.motor`: minimum-jerk sub-movements, Fitts durations;
- :mod:`~sharedgrasp.teleop.display_perception`: judgements through the stereo or mono display;
- :mod:`~sharedgrasp.teleop.latency`: what is seen with the video latency;
- :mod:`~sharedgrasp.teleop.tracker_model`: tremor, tracker noise, dropouts;
- :mod:`~sharedgrasp.teleop.trigger`: the trigger's travel and the grip button;
- :mod:`~sharedgrasp.teleop.shared_response`: working with the shared controller;
- :mod:`~sharedgrasp.teleop.placing`: what the view shows when an object is put down.

This module holds the behaviour that ties them together: the goal sequence, planning and
judging sub-movements, retrying a missed grasp, placing.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from sharedgrasp.errors import DeviceError, InputError
from sharedgrasp.geometry import (
    check_point,
    check_quat,
    matrix_rotvec,
    nearest_rotation,
    quat_conj,
    quat_exp,
    quat_log,
    quat_mul,
)
from sharedgrasp.messages import DeviceSample
from sharedgrasp.profiles import minimum_jerk
from sharedgrasp.teleop.control_view import CONTROL_STATES, ControlView
from sharedgrasp.teleop.display_perception import DisplayPerception
from sharedgrasp.teleop.goals import Goal, pick_and_place_goals
from sharedgrasp.teleop.latency import LatencyBuffer
from sharedgrasp.teleop.mapping import MotionMapper
from sharedgrasp.teleop.motor import Submovement, fitts_duration_s, perpendiculars
from sharedgrasp.teleop.operator_params import (
    ARCMIN_RAD,
    LITERATURE_RANGES,
    RANGE_CHECKS,
    Display,
    OperatorParams,
    PerceptionParams,
    RangeCheck,
    with_values,
)
from sharedgrasp.teleop.placing import PlaceView
from sharedgrasp.teleop.shared_response import SharedControlResponse
from sharedgrasp.teleop.tracker_model import TrackerModel, TremorGenerator
from sharedgrasp.teleop.trigger import TriggerModel

# The operator's public names, wherever they are defined (imported from here by callers).
__all__ = [
    "ARCMIN_RAD",
    "CONTROL_STATES",
    "LITERATURE_RANGES",
    "RANGE_CHECKS",
    "ControlView",
    "Display",
    "Goal",
    "OperatorEvent",
    "OperatorParams",
    "PerceptionParams",
    "PlaceView",
    "RangeCheck",
    "SimulatedOperator",
    "TremorGenerator",
    "fitts_duration_s",
    "minimum_jerk",
    "pick_and_place_goals",
    "with_values",
]


@dataclass(frozen=True)
class OperatorEvent:
    """Something the operator did, for the run's log."""

    t_s: float
    goal: int
    # goal_start, select, submovement, reached, gave_up, trigger, goal_done, done; with shared
    # control also grasp_request, yield, hand_back, skipped, take_over, resume, abort
    kind: str
    detail: str = ""


class SimulatedOperator(SharedControlResponse):
    """A seeded simulated operator driving the teleoperation through an :class:`InputDevice` interface.

    Parameters
    ----------
    goals : sequence of Goal
        The task, in order (see :func:`pick_and_place_goals`).
    observe : callable ``observe(t_s) -> T_base_ee``
        Returns the robot's actual end-effector pose (4, 4) at time ``t_s``; the operator adds
        its own perception noise and latency.
    mapper : MotionMapper
        The motion mapping in use (the same object the controller uses, so re-anchoring is
        seen); its inverse turns base-frame corrections into hand movements.
    p_tracker_hand_start, q_tracker_hand_start : ndarray, shapes (3,) and (4,)
        The hand's pose in the tracker frame at ``t_start_s``.
    p_base_view : ndarray, shape (3,)
        Viewpoint of the display camera in the base frame [m] (defines the depth axis).
    display : "stereo" or "mono"
        HMD stereo view or monocular screen.
    params : OperatorParams
    seed : int
    t_start_s : float
        Time of the first tracker sample [s].
    stereo_baseline_m : float, optional
        Baseline of the display's stereo camera [m], e.g. the distance between the robot's
        ``zed_left_optical_frame`` and ``zed_right_optical_frame``; overrides
        ``params.perception.stereo_baseline_m``.
    observe_control : callable ``observe_control(t_s) -> ControlView``, optional
        What the HMD overlay shows about the shared controller at ``t_s`` (seen with the video
        latency, like the robot), e.g. ``lambda t: ControlView.of(controller)``. Without it the
        operator teleoperates directly and ignores any assistance; with it, it works with the
        assistance (see the module notes). With a controller that never assists, giving it
        changes nothing, so it can be given in every condition.
    observe_gripper : callable ``observe_gripper(t_s) -> float``, optional
        The finger gap the operator sees in the view [m], e.g. the gripper's measured opening;
        with it an operator who closes on nothing notices and tries again.
    observe_place : callable ``observe_place(t_s) -> PlaceView or None``, optional
        The held object's gap above the surface under it and its speed, as the view shows them
        (e.g. ``lambda t: place_view_in_scene(scene, p_base_ee)``). With it the operator lowers
        the object into the box to ``params.release_gap_m`` and lets go once it is still, then
        lifts the hand straight out of the box; without it, it lets go where the release goal is.
    observe_object : callable ``observe_object(t_s, name) -> p_base_object or None``, optional
        Where the view shows the named object standing [m] (its pose's origin, base frame; None
        when it is not in the scene or has fallen). With it an operator that sees the object it
        is about to grasp stand elsewhere than where it aimed (pushed by the fingers, or left
        where a missed grasp pushed it) aims at where it is (see :meth:`_follow_target`);
        without it, it keeps reaching for where the object stood.
    """

    def __init__(
        self,
        goals: Sequence[Goal],
        observe: Callable[[float], np.ndarray],
        mapper: MotionMapper,
        *,
        p_tracker_hand_start: np.ndarray,
        q_tracker_hand_start: np.ndarray,
        p_base_view: np.ndarray,
        display: Display = "stereo",
        params: OperatorParams | None = None,
        seed: int = 0,
        t_start_s: float = 0.0,
        stereo_baseline_m: float | None = None,
        observe_control: Callable[[float], ControlView] | None = None,
        observe_gripper: Callable[[float], float] | None = None,
        observe_place: Callable[[float], PlaceView | None] | None = None,
        observe_object: Callable[[float, str], np.ndarray | None] | None = None,
    ):
        params = params or OperatorParams()
        if stereo_baseline_m is not None:
            if not (math.isfinite(stereo_baseline_m) and stereo_baseline_m > 0):
                raise InputError(
                    f"stereo_baseline_m must be a positive length [m], got {stereo_baseline_m!r}"
                )
            params = with_values(params, {"perception.stereo_baseline_m": float(stereo_baseline_m)})
        self.params = params
        self.params.validate()
        if display not in ("stereo", "mono"):
            raise InputError(f"display must be 'stereo' or 'mono', got {display!r}")
        if not all(isinstance(g, Goal) for g in goals):
            raise InputError("goals must be a sequence of Goal")
        self.goals = list(goals)
        self.display = display
        self._observe = observe
        self._mapper = mapper
        p_view = check_point(p_base_view, "p_base_view").copy()
        # One stream per part. The first six are those of the operator before placing was
        # added (spawned children do not depend on how many are spawned).
        rngs = [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(7)]
        rng_time, rng_motor, rng_percept, rng_sensor, rng_drop, rng_tremor, rng_gap = rngs
        self._rng_time, self._rng_motor = rng_time, rng_motor
        self.perception = DisplayPerception(
            self.params.perception, display, p_view, rng_pose=rng_percept, rng_gap=rng_gap
        )
        self._dt = self.params.tracker.dt_s
        p0 = check_point(p_tracker_hand_start, "p_tracker_hand_start").copy()
        q0 = check_quat(q_tracker_hand_start, "q_tracker_hand_start")
        q0 = q0 / np.linalg.norm(q0)
        self._p_hand_start, self._q_hand_start = p0.copy(), q0.copy()
        self.tracker = TrackerModel(
            self.params, p0, q0, rng_sensor=rng_sensor, rng_drop=rng_drop, rng_tremor=rng_tremor
        )
        self.trigger = TriggerModel(self.params.trigger_ramp_s, self.params.click_hold_s, float(t_start_s))
        self._segments: deque[Submovement] = deque(maxlen=4)
        self._segments.append(Submovement(t_start_s, 1.0, p0, p0, q0, np.zeros(3)))
        self._t0 = float(t_start_s)
        self._tick = 0  # index of the next tracker sample
        self._sample: DeviceSample | None = None
        self._t_read = -math.inf
        self._obs: LatencyBuffer[np.ndarray] = LatencyBuffer(self.params.video_latency_s)
        if observe_control is not None and not callable(observe_control):
            raise InputError(f"observe_control must be callable or None, got {observe_control!r}")
        self._observe_control = observe_control
        if observe_gripper is not None and not callable(observe_gripper):
            raise InputError(f"observe_gripper must be callable or None, got {observe_gripper!r}")
        self._observe_gripper = observe_gripper
        self._regrasps: dict[int, int] = {}  # grasp goal index -> times it was tried again
        self._ctl_obs: LatencyBuffer[ControlView] = LatencyBuffer(self.params.video_latency_s)
        if observe_place is not None and not callable(observe_place):
            raise InputError(f"observe_place must be callable or None, got {observe_place!r}")
        self._observe_place = observe_place
        self._place_obs: LatencyBuffer[PlaceView | None] = LatencyBuffer(self.params.video_latency_s)
        if observe_object is not None and not callable(observe_object):
            raise InputError(f"observe_object must be callable or None, got {observe_object!r}")
        self._observe_object = observe_object
        self._place_step: str | None = None  # None, "lowering", "released", "retreat"
        self._T_over_box: np.ndarray | None = None  # where the lowering started
        self._lowered: tuple[float, float] | None = None  # last lowering: gap seen, drop asked [m]
        self._reaims = 0  # times this release was aimed again (the object seen outside the box)
        self._reaim_over: Goal | None = None  # a re-aim's second goal: over the free space
        self.events: list[OperatorEvent] = []
        # behaviour state
        self._goal_i = 0
        self._phase = "start"
        self._t_phase = self._t0
        self._n_sub = 0
        self._unfollowed = [0, 0]  # corrections of the current goal the end-effector did not follow
        self._prev_errors = (0.0, 0.0)  # the errors the last correction set out to remove
        self._prev_seen: np.ndarray | None = None  # the end-effector pose seen when it was planned
        self._t_moved = self._t0
        self._pending_select: int | None = None
        # working with shared control
        self._goal_override: Goal | None = None  # the current goal as re-planned at hand-back
        self._handed_back = False  # this pick's object was grasped by the robot and handed back
        self._n_requests = 0  # trigger clicks in assistance during this pick
        self._assist_declined = False  # aborted the assistance of this pick: pick directly
        self._picks_handed_back = 0  # picks the robot grasped and handed back, this session
        self._gap_at_click_m: float | None = None  # finger gap seen at the last click to let go
        self._release_clicks = 0  # clicks to let go of the current goal's object

    # --- InputDevice -----------------------------------------------------------------------

    def read(self, t_s: float) -> DeviceSample:
        """The latest 90 Hz tracker sample at time ``t_s`` (advances the simulation to it)."""
        if t_s < self._t0:
            raise DeviceError(f"read at t = {t_s} s before the operator's start time {self._t0} s")
        if t_s < self._t_read:
            raise DeviceError(f"read times must not decrease: {t_s} s after {self._t_read} s")
        self._t_read = t_s
        delivered = self._sample
        while self._t0 + self._tick * self._dt <= t_s + 1e-12:
            t_k = self._t0 + self._tick * self._dt
            self._tick += 1
            self._record_observation(t_k)
            self._behave(t_k)
            self._sample = self._sense(t_k)
        assert self._sample is not None
        if self._sample is delivered and self._sample.select is not None:
            # Polled again before the next tracker sample: a selection is an event, sent once.
            self._sample = self._sample.replace(select=None)
        return self._sample

    def close(self) -> None:
        """Nothing to release."""

    def abandon_pick(self, t_s: float) -> None:
        """The experimenter has ended the current pick (its object fell): let go of the trigger
        if it is pulled and go back home, the pick's last goal, before the next pick begins
        (the paper's grasps start with the hand at home)."""
        if self._phase == "done":
            return
        home = max(self._pick_goals().stop - 1, self._goal_i)
        self._log(t_s, "pick_abandoned", f"goal {self._goal_i} -> {home}")
        t_go = t_s + self._uniform(self.params.reaction_time_s)
        if self.trigger.value(t_s) > 0.0:
            self.trigger.move_to(t_s, t_go, 0.0)
        self._goal_i = home
        self._start_goal(t_go + self.params.trigger_ramp_s)

    def _pick_goals(self) -> range:
        """The indices of the current pick's goals: from its first (the goal with a selection)
        to the next pick's, or the end."""
        first = self._goal_i
        while first > 0 and self.goals[first].select is None:
            first -= 1
        stop = self._goal_i + 1
        while stop < len(self.goals) and self.goals[stop].select is None:
            stop += 1
        return range(first, stop)

    @property
    def done(self) -> bool:
        """True once every goal has been completed."""
        return self._phase == "done"

    @property
    def goal_index(self) -> int:
        """Index of the goal being worked on (``len(goals)`` when done)."""
        return self._goal_i

    def hand_pose(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """The true (noise-free) hand pose in the tracker frame at ``t_s`` (recent times only)."""
        for seg in reversed(self._segments):
            if seg.t0 <= t_s:
                return seg.pose(t_s)
        return self._segments[0].pose(t_s)

    # --- perception ------------------------------------------------------------------------

    def _record_observation(self, t: float) -> None:
        T = np.asarray(self._observe(t), dtype=float)
        if T.shape != (4, 4) or not np.isfinite(T).all():
            raise InputError(f"observe(t) result must be a finite 4x4 pose, got shape {T.shape}")
        self._obs.add(t, T.copy())
        if self._observe_control is not None:
            view = self._observe_control(t)
            if not isinstance(view, ControlView):
                raise InputError(f"observe_control(t) must return a ControlView, got {type(view).__name__}")
            self._ctl_obs.add(t, view)
        if self._observe_place is not None:
            place = self._observe_place(t)
            if place is not None and not isinstance(place, PlaceView):
                raise InputError(
                    f"observe_place(t) must return a PlaceView or None, got {type(place).__name__}"
                )
            self._place_obs.add(t, place)

    def _seen(self, t: float) -> np.ndarray:
        """The end-effector pose as shown ``video_latency_s`` ago."""
        return self._obs.seen(t)

    def _seen_control(self, t: float) -> ControlView:
        """The overlay as shown ``video_latency_s`` ago."""
        return self._ctl_obs.seen(t)

    def _seen_speed(self, t: float) -> float:
        window = 0.1
        a, b = self._seen(t - window), self._seen(t)
        return float(np.linalg.norm(b[:3, 3] - a[:3, 3])) / window

    def _perceive(self, t: float, T_base_target: np.ndarray | None = None) -> np.ndarray:
        """The end-effector pose as the operator judges it, with the display's errors (relative
        to ``T_base_target``, the grasp of the object, where the display offers relative cues)."""
        return self.perception.pose(self._seen(t), T_base_target)

    # --- behaviour -------------------------------------------------------------------------

    def _log(self, t: float, kind: str, detail: str = "") -> None:
        self.events.append(OperatorEvent(t, self._goal_i, kind, detail))

    def _uniform(self, bounds: tuple[float, float]) -> float:
        return float(self._rng_time.uniform(*bounds))

    def _goal(self) -> Goal:
        return self._goal_override if self._goal_override is not None else self.goals[self._goal_i]

    def _start_goal(self, t: float) -> None:
        self._goal_override = None
        self._gap_at_click_m, self._release_clicks = None, 0
        self._place_step = None
        self._reaims, self._reaim_over = 0, None
        if self._goal_i >= len(self.goals):
            self._phase = "done"
            self._log(t, "done")
            return
        goal = self.goals[self._goal_i]
        if goal.select is not None:  # a new pick
            self._handed_back, self._n_requests, self._assist_declined = False, 0, False
        elif self._handed_back:
            self._goal_override = self._natural_wrist_goal(goal)
            goal = self._goal_override
        prep = (
            self.params.mental_preparation_s if goal.new_phase else self._uniform(self.params.reaction_time_s)
        )
        self._phase, self._t_phase, self._n_sub = "prepare", t + prep, 0
        self._log(t, "goal_start", goal.label)

    def _behave(self, t: float) -> None:
        if self._phase == "start":
            self._start_goal(t)
        if self._observe_control is not None and self._phase != "done":
            self._follow_control(t)
        if self._phase == "done" or t < self._t_phase:
            return
        goal = self._goal()
        if self._phase == "prepare":
            if goal.select is not None:
                self._pending_select = goal.select
                self._log(t, "select", str(goal.select))
            self._phase = "plan"
        elif self._phase in ("request", "resume"):
            self._phase = "plan"
        elif self._phase == "take_over":
            self._take_over(t)
            return
        elif self._phase == "move":
            if self._in_assistance(t):
                self._request_grasp(t)
                return
            self._phase = "verify"
            self._t_phase = t + self._uniform(self.params.correction_latency_s)
            self._t_moved = t
            return
        elif self._phase == "verify":
            settled = self._seen_speed(t) <= self.params.settle_speed_m_s
            if not settled and t - self._t_moved < self.params.settle_timeout_s:
                return
            self._phase = "plan"
        elif self._phase == "act":
            self._act(t, goal)
            return
        elif self._phase == "still":
            self._release_when_still(t, goal)
            return
        elif self._phase == "dwell":
            if self._release_again(t, goal):
                return
            if self._place_step == "released":
                self._retreat(t, goal)
                return
            self._log(t, "goal_done", goal.label)
            if self._grasp_again(t, goal):
                return
            self._goal_i += 1
            self._start_goal(t)
            return
        if self._phase == "plan":
            self._plan(t, goal)

    def _plan(self, t: float, goal: Goal) -> None:
        if self._place_step == "lowering":
            self._plan_lowering(t, goal)
            return
        if self._n_sub > 0 and self._in_assistance(t):
            # The primary movement is made; the blend now moves the end-effector: no correction.
            self._request_grasp(t)
            return
        goal = self._follow_target(t, goal)
        # The object to grasp stands at a grasp goal: with one 2-D view, its relative cues.
        T_target = goal.T_base_ee if goal.gripper == "close" else None
        p_target = None if T_target is None else T_target[:3, 3]
        T_seen = self._perceive(t, T_target)
        e_pos = goal.T_base_ee[:3, 3] - T_seen[:3, 3]
        resolution_m = self.perception.depth_resolution_m(T_seen[:3, 3], p_target)
        e_pos = self.perception.correctable(e_pos, T_seen[:3, 3], resolution_m)
        R_err = goal.T_base_ee[:3, :3] @ T_seen[:3, :3].T
        e_rot = matrix_rotvec(R_err)
        pos_ok, rot_ok = self._judge_errors(t, goal, T_seen, e_pos, e_rot)
        # An accepted part (the robot did not follow it) is not corrected any more, also when a
        # correction of the other part is still made: correcting it again winds the hand up.
        if self._unfollowed[0] >= self.params.unfollowed_corrections:
            e_pos = np.zeros(3)
        if self._unfollowed[1] >= self.params.unfollowed_corrections:
            R_err = np.eye(3)
        if pos_ok and rot_ok:
            self._log(t, "reached", f"{goal.label}: {self._n_sub} sub-movements")
            if self._reaim_over is not None:
                self._reaim_across(t)
                return
            if self._lowers_before(t, goal):
                self._start_lowering(t, goal)
                return
            self._phase = "act"
            self._act(t, goal)
            return
        if self._n_sub >= self.params.max_submovements:
            self._log(t, "gave_up", f"{goal.label}: perceived error {np.linalg.norm(e_pos):.4f} m")
            if self._reaim_over is not None:  # as high as it gets: across now
                self._reaim_across(t)
                return
            self._phase = "act"
            self._act(t, goal)
            return
        self._n_sub += 1
        seg = self._submovement(t, goal, e_pos, R_err)
        self._segments.append(seg)
        self._phase, self._t_phase = "move", seg.t0 + seg.duration
        self._log(
            t,
            "submovement",
            f"{self._n_sub}: {np.linalg.norm(seg.p1 - seg.p0):.4f} m in {seg.duration:.3f} s",
        )

    def _follow_target(self, t: float, goal: Goal) -> Goal:
        """``goal``, moved with its object if the object is seen elsewhere than where it was aimed.

        While the hand holds nothing (the trigger released, the robot not holding the object
        for the operator), an object seen more than the goal's position tolerance (horizontally)
        from where the goal aimed at it has slid: the operator aims at where it is. Every goal of
        this pick aimed at the object (pre-grasp, grasp and lift) moves by the same horizontal
        shift; the grasp keeps its orientation (a side grasp of an upright object stays one).
        People reach for an object where they see it; the view shows the whole object, and a
        shift of a centimetre at the table is tens of arcminutes at the operator's viewing
        distance, far above the visual thresholds for a displacement. An object that fell is the
        experimenter's (the pick ends, :meth:`abandon_pick`)."""
        if self._observe_object is None or goal.p_base_target is None:
            return goal
        if self._handed_back or self.trigger.value(t) > 0.0:
            return goal
        p_seen = self._observe_object(t, goal.target)
        if p_seen is None:
            return goal
        p_seen = check_point(p_seen, f"observe_object(t, {goal.target!r})")
        shift = np.array([*(p_seen[:2] - goal.p_base_target[:2]), 0.0])
        moved_m = float(np.linalg.norm(shift))
        if moved_m <= goal.tol_pos_m:
            return goal

        def moved(g: Goal) -> Goal:
            if g.target != goal.target or g.p_base_target is None:
                return g
            T = g.T_base_ee.copy()
            T[:3, 3] += shift
            return dataclasses.replace(g, T_base_ee=T, p_base_target=g.p_base_target + shift)

        pick = self._pick_goals()
        self.goals[pick.start : pick.stop] = [moved(self.goals[i]) for i in pick]
        if self._goal_override is not None:
            self._goal_override = moved(self._goal_override)
        self._log(t, "target_moved", f"{goal.target}: seen {100 * moved_m:.1f} cm from where it was aimed")
        return self._goal()

    # --- placing ---------------------------------------------------------------------------

    def _lowers_before(self, t: float, goal: Goal) -> bool:
        """Whether the operator puts the object down before it acts on ``goal``: a release,
        with the held object in view and not lowered yet."""
        return (
            goal.gripper == "open"
            and self._observe_place is not None
            and self._place_step is None
            and self._place_obs.seen(t) is not None
        )

    def _start_lowering(self, t: float, goal: Goal) -> None:
        self._place_step, self._T_over_box, self._n_sub = "lowering", goal.T_base_ee.copy(), 0
        self._lowered = None
        self._log(t, "lowering", goal.label)
        self._plan_lowering(t, goal)

    def _plan_lowering(self, t: float, goal: Goal) -> None:
        """Lower the held object until it is seen within ``release_gap_m`` of the surface
        under it (at most twice that above it), or seen resting on something (it did not
        descend by half the last lowering), then wait for it to be still."""
        prm = self.params
        view = self._place_obs.seen(t)
        gap_m = math.nan if view is None else self.perception.gap_m(self._seen(t)[:3, 3], view.gap_m)
        can_reaim = view is not None and self._reaims < prm.max_place_reaims
        if can_reaim and not view.over_box:
            self._reaim(t, goal, view, "object outside the box")
            return
        if can_reaim and view.over_object and view.to_free_spot_m is not None:
            # Over another object in the box: let go, it would stand on that object's top and
            # topple (default study at 38918b1, trial 2_s10_sc_1: the third bottle, lowered onto
            # the second's cap, was let go 5 mm above it and fell out of the box).
            self._reaim(t, goal, view, "over an object in the box")
            return
        stalled = self._lowered is not None and self._lowered[0] - gap_m < 0.5 * self._lowered[1]
        reason = None
        if view is None:
            reason = "object not seen"
        elif gap_m <= 2.0 * prm.release_gap_m:
            reason = f"gap seen {1e3 * gap_m:.1f} mm"
        elif stalled and can_reaim and view.to_free_spot_m is not None:
            # Held up with a gap under it: caught on a wall's rim or a neighbour, or the hand
            # stopped. A person does not let go of an object hanging there; it tries elsewhere.
            self._reaim(t, goal, view, f"it did not descend, gap seen {1e3 * gap_m:.1f} mm")
            return
        elif stalled:
            reason = f"resting on something (gap seen {1e3 * gap_m:.1f} mm, it did not descend)"
        elif self._n_sub >= prm.max_submovements:
            reason = f"gave up lowering (gap seen {1e3 * gap_m:.1f} mm)"
        if reason is not None:
            self._place_step = "released"
            self._log(t, "placed", reason)
            self._phase, self._t_phase, self._t_moved = "still", t, t
            return
        self._lowered = (gap_m, gap_m - prm.release_gap_m)  # the gap seen, the lowering asked
        self._n_sub += 1
        lowering = dataclasses.replace(goal, tol_pos_m=prm.release_gap_m)
        seg = self._submovement(t, lowering, np.array([0.0, 0.0, prm.release_gap_m - gap_m]), np.eye(3))
        self._segments.append(seg)
        self._phase, self._t_phase = "move", seg.t0 + seg.duration
        self._log(
            t,
            "submovement",
            f"{self._n_sub}: lower {np.linalg.norm(seg.p1 - seg.p0):.4f} m in {seg.duration:.3f} s",
        )

    def _reaim(self, t: float, goal: Goal, view: PlaceView, why: str) -> None:
        """The held object is seen where a person would not let go of it: hanging outside the
        box (over a wall, e.g. pushed aside by what is already in the box), or held up above the
        floor (caught on a rim or a neighbour). The hand goes straight up from where it is seen,
        to where the lowering began or higher, until the object clears the rim and the box's
        contents (a sideways move low in the box drags it through them), then over the middle of
        the box's largest free space (the middle of the box without that view), and lowers
        again."""
        offset = view.to_free_spot_m if view.to_free_spot_m is not None else view.to_box_centre_m
        assert self._T_over_box is not None and offset is not None
        self._reaims += 1
        T_up = goal.T_base_ee.copy()
        T_up[:3, 3] = self._seen(t)[:3, 3]
        T_up[2, 3] = max(float(self._T_over_box[2, 3]), T_up[2, 3] + view.rise_to_clear_m)
        T_over = T_up.copy()
        T_over[:2, 3] += offset
        self._goal_override = dataclasses.replace(goal, T_base_ee=T_up)
        self._reaim_over = dataclasses.replace(goal, T_base_ee=T_over)
        self._place_step, self._lowered, self._n_sub, self._unfollowed = None, None, 0, [0, 0]
        self._log(t, "re-aim", f"{why}: {np.linalg.norm(offset):.3f} m to the free space")
        self._phase, self._t_phase = "plan", t + self._uniform(self.params.reaction_time_s)

    def _reaim_across(self, t: float) -> None:
        """Up and clear of the box's contents: now over the free space (:meth:`_reaim`)."""
        self._goal_override, self._reaim_over = self._reaim_over, None
        self._n_sub, self._unfollowed = 0, [0, 0]
        self._log(t, "re_aim_across", "clear of the box's contents: over the free space")
        self._phase, self._t_phase = "plan", t + self._uniform(self.params.reaction_time_s)

    def _release_when_still(self, t: float, goal: Goal) -> None:
        """Open once the held object is seen still (or after ``settle_timeout_s``)."""
        prm = self.params
        view = self._place_obs.seen(t)
        moving = view is not None and view.speed_m_s > prm.settle_speed_m_s
        if moving and t - self._t_moved < prm.settle_timeout_s:
            return
        self._phase = "act"
        self._act(t, goal)

    def _retreat(self, t: float, goal: Goal) -> None:
        """After letting go inside the box: the hand back up to where the lowering began."""
        assert self._T_over_box is not None
        self._log(t, "goal_done", goal.label)
        self._place_step = "retreat"
        self._goal_override = dataclasses.replace(
            goal, T_base_ee=self._T_over_box, gripper=None, dwell_s=0.0, select=None, label="out of the box"
        )
        self._log(t, "goal_start", self._goal_override.label)
        self._phase, self._t_phase, self._n_sub = "prepare", t + self._uniform(self.params.reaction_time_s), 0

    def _grasp_again(self, t: float, goal: Goal) -> bool:
        """After closing on its own: if the fingers are seen shut on nothing, open and go back to
        the goal before the grasp (the pre-grasp) to try again, at most ``max_regrasps`` times."""
        if goal.gripper != "close" or self._observe_gripper is None or self._handed_back:
            return False
        gap_m = float(self._observe_gripper(t))
        if not gap_m < self.params.missed_grasp_gap_m:
            return False
        tries = self._regrasps.get(self._goal_i, 0)
        if tries >= self.params.max_regrasps:
            self._log(t, "gave_up", f"{goal.label}: missed {tries + 1} times")
            return False
        self._regrasps[self._goal_i] = tries + 1
        self._log(t, "missed", f"{goal.label}: the fingers closed on nothing ({1e3 * gap_m:.1f} mm); again")
        t_release = t + self._uniform(self.params.confirm_press_s)
        self.trigger.move_to(t, t_release, 0.0)
        self._goal_i = max(self._goal_i - 1, 0)
        self._start_goal(t_release + self.params.trigger_ramp_s)
        return True

    def _release_again(self, t: float, goal: Goal) -> bool:
        """After a click to let go of what the robot holds: if the fingers are seen not to have
        moved apart by ``release_seen_opening_m``, the click was lost; click again, at most
        ``max_release_clicks`` times. The robot placing the object itself (placing assistance)
        opens the fingers only at the end of its lowering: seen in control, it is left to it."""
        if goal.gripper != "open" or self._gap_at_click_m is None or self._observe_gripper is None:
            return False
        if self._observe_control is not None and self._seen_control(t).robot_in_control:
            return False
        opened_m = float(self._observe_gripper(t)) - self._gap_at_click_m
        if opened_m >= self.params.release_seen_opening_m:
            return False
        if self._release_clicks >= self.params.max_release_clicks:
            self._log(
                t, "gave_up", f"{goal.label}: the gripper did not open after {self._release_clicks} clicks"
            )
            return False
        self._log(
            t, "release_missed", f"{goal.label}: the fingers opened {1e3 * opened_m:.1f} mm; click again"
        )
        self._act(t, goal)
        return True

    def _judge_errors(self, t: float, goal: Goal, T_seen: np.ndarray, e_pos, e_rot) -> tuple[bool, bool]:
        """Whether the position and the orientation are good enough: within the goal's
        tolerance, or accepted after ``unfollowed_corrections`` corrections that the
        end-effector did not follow (it was seen to move less than half the correction, by more
        than three SD of the operator's perception of it)."""
        errors = (float(np.linalg.norm(e_pos)), float(np.linalg.norm(e_rot)))
        tolerances = (goal.tol_pos_m, goal.tol_rot_rad)
        if self._n_sub == 0:
            self._unfollowed = [0, 0]
        elif self._prev_seen is not None:
            moved = (
                float(np.linalg.norm(T_seen[:3, 3] - self._prev_seen[:3, 3])),
                float(np.linalg.norm(matrix_rotvec(T_seen[:3, :3] @ self._prev_seen[:3, :3].T))),
            )
            # Only a shortfall the operator can tell from its own perception noise counts (with a
            # monocular view the seen depth scatters by centimetres: seen motion alone says little).
            noise = self.perception.noise_sd(T_seen[:3, 3])
            for i, part in enumerate(("position", "orientation")):
                shortfall = self._prev_errors[i] - moved[i]
                if (
                    self._prev_errors[i] > tolerances[i]
                    and moved[i] < 0.5 * self._prev_errors[i]
                    and shortfall > 3.0 * noise[i]
                ):
                    self._unfollowed[i] += 1
                    if self._unfollowed[i] == self.params.unfollowed_corrections:
                        self._log(t, "accepted", f"{goal.label}: the robot does not follow the {part}")
        limit = self.params.unfollowed_corrections
        accepted = (self._unfollowed[0] >= limit, self._unfollowed[1] >= limit)
        # What the next correction will ask for (an accepted part is not corrected any more).
        self._prev_errors = tuple(0.0 if accepted[i] else errors[i] for i in range(2))
        self._prev_seen = T_seen
        return errors[0] <= tolerances[0] or accepted[0], errors[1] <= tolerances[1] or accepted[1]

    def _submovement(self, t: float, goal: Goal, e_pos: np.ndarray, R_err: np.ndarray) -> Submovement:
        """Plan a minimum-jerk hand movement that would remove the perceived error, plus motor noise."""
        prm = self.params
        p_hand, q_hand = self.hand_pose(t)
        T_cmd = self._mapper.map(p_hand, q_hand)
        T_target = np.eye(4)
        T_target[:3, 3] = T_cmd[:3, 3] + e_pos
        T_target[:3, :3] = nearest_rotation(R_err @ T_cmd[:3, :3])  # products of seen poses drift
        p_goal, q_goal = self._mapper.inverse(T_target)
        delta = p_goal - p_hand
        dist = float(np.linalg.norm(delta))
        rotvec = quat_log(quat_mul(q_goal, quat_conj(q_hand)))
        angle = float(np.linalg.norm(rotvec))
        # Signal-dependent end-point noise (Harris & Wolpert 1998): along and across the path.
        u = delta / dist if dist > 1e-9 else np.array([1.0, 0.0, 0.0])
        n1, n2 = perpendiculars(u)
        r = self._rng_motor.standard_normal(9)
        noise = dist * (prm.motor_noise_along * r[0] * u + prm.motor_noise_across * (r[1] * n1 + r[2] * n2))
        noise += prm.motor_noise_floor_m * r[3:6]
        rot_sd = prm.motor_noise_rotation * angle + prm.motor_noise_rotation_floor_rad
        rotvec_noisy = quat_log(quat_mul(quat_exp(rot_sd * r[6:9]), quat_exp(rotvec)))
        # Fitts duration, the slower of translation and rotation.
        duration = max(
            prm.min_submovement_s,
            fitts_duration_s(dist, 2.0 * goal.tol_pos_m, prm.throughput_bit_s),
            fitts_duration_s(angle, 2.0 * goal.tol_rot_rad, prm.throughput_bit_s),
        )
        return Submovement(t, duration, p_hand, p_hand + delta + noise, q_hand, rotvec_noisy)

    def _act(self, t: float, goal: Goal) -> None:
        target = {"close": 1.0, "open": 0.0}.get(goal.gripper) if goal.gripper else None
        t_end = t
        if goal.gripper == "open" and self._handed_back and self.trigger.value(t) == 0.0:
            # The robot closed the gripper: a trigger click (press, release) lets go.
            t_press = t + self._uniform(self.params.confirm_press_s)
            t_end = self.trigger.click(t_press)
            self._log(t_press, "trigger", "open (click)")
            if self._observe_gripper is not None:
                self._gap_at_click_m = float(self._observe_gripper(t))
                self._release_clicks += 1
        elif target is not None and self.trigger.value(t) != target:
            t_press = t + self._uniform(self.params.confirm_press_s)
            t_end = self.trigger.move_to(t, t_press, target)
            self._log(t_press, "trigger", goal.gripper)
        self._phase, self._t_phase = "dwell", t_end + goal.dwell_s

    # --- the tracker -----------------------------------------------------------------------

    def _sense(self, t: float) -> DeviceSample:
        p_hand, q_hand = self.hand_pose(t - self.params.tracker.latency_s)
        p, q, valid = self.tracker.sense(t, p_hand, q_hand)
        select, self._pending_select = self._pending_select, None
        return DeviceSample(
            t_s=t,
            p_tracker_controller=p,
            q_tracker_controller=q,
            tracking_valid=valid,
            trigger=self.trigger.value(t),
            trackpad=(0.0, 0.0),
            trackpad_pressed=select is not None,
            select=select,
            grip_button=self.trigger.grip_pressed(t),
            p_tracker_hmd=np.array(self.params.p_tracker_hmd),
            q_tracker_hmd=np.array([0.0, 0.0, 0.0, 1.0]),
            invalid_reason=None if valid else "tracking lost (simulated occlusion)",
        )
