"""The four-state shared-control machine of the paper (Fig. 7, section III.C).

States and transitions (D = distance from the operator's mapped hand to the pre-grasp p_g):

- ``initial``: the operator drives (alpha = 1) and selects a target with the trackpad.
  -> ``assistance`` when a target with a feasible grasp is selected and D < 0.3 m.
- ``assistance``: the command is the policy's blend of hand and pre-grasp (eq. 11-13).
  -> ``initial`` when D >= 0.3 m (alpha is 1 there, so nothing jumps) or on the abort button;
  -> ``grasping`` when D < 0.12 m or the trigger is pressed.
- ``grasping``: the robot goes to p_g, then (once the measured hand is aligned there) to the
  grasp p'_g, closes the gripper and lifts. With a joint motion planner (the session gives one)
  the way to p_g is a planned, collision-free, timed joint motion to the arm configuration the
  grasp was selected with, so the arm is on the grasp's branch whatever the operator's driving
  left it on; if no motion reaches that pre-grasp the robot tries the grasp's other variant and
  the next-best grasps, then hands back. Without a planner it interpolates the pose from the
  current command to p_g. The operator can still abort (button, or pulling the hand
  more than 0.3 m from p_g); the robot never fights the operator.
- ``post_grasping``: the operator drives again, the motion mapping re-anchored at the current
  end-effector pose so the command does not jump; releasing the trigger opens the gripper,
  after which the state returns to ``initial`` for the next target. With placing assistance
  (beyond the paper, off in its conditions: ``ControllerConfig.assist_placing`` and a placer),
  a release over the box is the robot's: it lowers the object into a free spot to just above
  what is there, opens, moves up and hands back.

With a policy that does not assist (:class:`~sharedgrasp.control.policies.DirectPolicy`) the
machine never leaves ``initial``: the command is the hand and the trigger drives the gripper,
exactly as in direct teleoperation.

Every transition is logged and returned as an :class:`Event` with its reason. Whenever the
command stops being the operator's hand, the output asks the caller to re-anchor the motion
mapping (``reanchor=True``) before the hand is followed again.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from sharedgrasp.control.policies import ArbitrationPolicy
from sharedgrasp.errors import ConfigError
from sharedgrasp.geometry import (
    check_pose,
    interpolate_pose,
    poses_within,
    rotation_angle,
    translate_along_approach,
)
from sharedgrasp.messages import (
    PLACING_PHASES,
    ControlInput,
    ControlOutput,
    ControlState,
    Event,
    GraspOption,
    GraspPhase,
    GraspTarget,
    RobotFeedback,
)
from sharedgrasp.profiles import minimum_jerk_fraction

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ControllerConfig:
    """Geometry and timing of the shared controller (distances from the paper, section III.C)."""

    pregrasp_offset_m: float = 0.12  # p_g is the grasp shifted 12 cm back along the approach
    grasp_radius_m: float = 0.12  # D < 0.12 m starts the automatic grasp
    abort_radius_m: float = 0.30  # pulling the hand this far from p_g aborts an automatic grasp
    approach_speed_m_s: float = 0.15  # automatic interpolation: peak-free average speeds
    approach_rot_speed_rad_s: float = 1.0
    min_segment_s: float = 0.4
    # Lift far enough that a carried bottle clears the others standing on the table (the
    # tallest is 22.5 cm): carried over them on the way to the box, it must not knock them over.
    lift_height_m: float = 0.25
    close_timeout_s: float = 2.0
    # The robot never takes authority faster than this [1/s]. alpha(D) is continuous, but the
    # assistance can engage inside the radius (a target selected, or re-engaged, with the hand
    # already near it); without a limit alpha would step there. 5/s keeps a step per 10 ms tick
    # under 0.02 * 0.3 m = 6 mm and 0.02 * pi rad; a fast approach (0.5 m/s) meets the limit on the
    # sigmoid's steepest part (about 4/s there) and is assisted a little more gently. Giving
    # authority back is never limited.
    max_authority_rate_per_s: float = 2.0
    # Fingers that close to less than this gap hold nothing: the grasp missed or slipped [m].
    empty_grasp_opening_m: float = 0.01
    # Close only once the measured gripper is at the grasp (the IK may lag or be blocked by a
    # joint limit); if it does not get there within ``reach_timeout_s`` the grasp is abandoned.
    reach_tolerance_m: float = 0.01
    reach_tolerance_rad: float = 0.1
    reach_timeout_s: float = 2.0
    # Before going in from the pre-grasp the hand must be aligned this well; looser than at the
    # grasp (the 9 cm opening round a 6-6.5 cm bottle leaves 1.2 cm a side, and the hand still
    # corrects on the way in), but a hand turned further pushes the bottle with a finger.
    pregrasp_tolerance_m: float = 0.02
    pregrasp_tolerance_rad: float = 0.3
    # Placing assistance, beyond the paper (off in its conditions): a release over the box is
    # done by the robot, which lowers the object to a free spot first (see the module notes).
    assist_placing: bool = False
    # After opening over the box the hand moves up this much before the operator has it back [m].
    place_retreat_m: float = 0.08
    # The fingers count as open on the object once they have opened this much further [m], or
    # after ``release_timeout_s``.
    release_opening_m: float = 0.015
    release_timeout_s: float = 1.0
    # Let go with the arm held further than this from the operator's command [m] (the guard keeps
    # the held object off something the operator pressed it into), the command is re-anchored
    # where the arm is: otherwise the object's release frees the arm, which drops to the command
    # at the IK's speed bound, onto what was just let go (measured in a fault run: a 12 cm drop
    # into the box, the wrist whipped 0.072 rad in one tick). 2 cm: in the default runs of seeds 0
    # and 103 the arm was within 1.3 cm of the command at every release (a bound above that, not
    # a measured threshold).
    release_reanchor_m: float = 0.02

    def segment_duration_s(self, T_start: np.ndarray, T_goal: np.ndarray) -> float:
        """Duration of an automatic segment between two poses [s] at the configured speeds."""
        dist = float(np.linalg.norm(T_goal[:3, 3] - T_start[:3, 3]))
        angle = rotation_angle(T_start[:3, :3], T_goal[:3, :3])
        return max(self.min_segment_s, dist / self.approach_speed_m_s, angle / self.approach_rot_speed_rad_s)

    def validate(self) -> None:
        for name in ("pregrasp_offset_m", "grasp_radius_m", "abort_radius_m", "approach_speed_m_s"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"{name} must be positive, got {getattr(self, name)}")
        if not self.max_authority_rate_per_s > 0:
            raise ConfigError(
                f"max_authority_rate_per_s must be positive, got {self.max_authority_rate_per_s}"
            )
        if self.grasp_radius_m >= self.abort_radius_m:
            raise ConfigError("grasp_radius_m must be smaller than abort_radius_m")
        if not self.release_reanchor_m > 0:
            raise ConfigError(f"release_reanchor_m must be positive, got {self.release_reanchor_m}")


class JointMotionPlanner(Protocol):
    """Plans the robot's own joint motion (:class:`sharedgrasp.motion.planner.JointPlanner`)."""

    def plan(self, q_start: np.ndarray, q_goal: np.ndarray, *, target: str = ""):  # -> PlannedMotion
        ...

    def pose(self, q: np.ndarray) -> np.ndarray:  # T_base_ee at q
        ...


class Placer(Protocol):
    """Where the robot lets go of the held object over the box (placing assistance)."""

    def __call__(self, T_base_ee: np.ndarray) -> np.ndarray | None:
        """The end-effector pose (4x4) to release at, from the hand at ``T_base_ee``; None when
        the held object is not over the box (it is then let go where it is)."""


@dataclass(frozen=True)
class Takeover:
    """One attempt of the robot to take over: which grasp option, how it was planned, the outcome."""

    t_s: float
    target: str
    option: int  # index into GraspTarget.options(); -1 when none could be reached
    method: str  # "straight", "rrt_connect", "interpolated" or ""
    planning_ms: float
    ok: bool
    reason: str = ""
    min_clearance_m: float = math.nan
    motion_s: float = math.nan  # duration of the planned joint motion [s]
    start_clearance_m: float = math.nan  # the clearance where the motion starts [m]


@dataclass
class _Segment:
    T_start: np.ndarray
    T_goal: np.ndarray
    t0_s: float
    duration_s: float

    def at(self, t_s: float) -> tuple[np.ndarray, bool]:
        tau = (t_s - self.t0_s) / self.duration_s
        return interpolate_pose(self.T_start, self.T_goal, minimum_jerk_fraction(tau)), tau >= 1.0


class SharedController:
    """The authority state machine. Call :meth:`update` once per control tick."""

    def __init__(
        self,
        policy: ArbitrationPolicy,
        targets: list[GraspTarget],
        config: ControllerConfig | None = None,
        *,
        motion: JointMotionPlanner | None = None,
        placer: Placer | None = None,
    ):
        self.policy = policy
        self.motion = motion
        self.placer = placer
        self.config = config or ControllerConfig()
        self.config.validate()
        numbers = [t.number for t in targets]
        if len(set(numbers)) != len(numbers):
            raise ConfigError(f"target numbers must be unique, got {numbers}")
        self.targets = {t.number: t for t in targets}
        self.state = ControlState.INITIAL
        self.selected: GraspTarget | None = None
        self.completed: list[str] = []
        self._phase: GraspPhase | None = None
        self._segment: _Segment | None = None
        self._close_started_s = 0.0
        self._prev_trigger = False
        self._disengaged = False  # after an abort: stay direct until the hand leaves the radius
        self._last_cmd: np.ndarray | None = None
        self._last_alpha = 1.0
        self._active_grasp: np.ndarray | None = None
        self._active_q: np.ndarray | None = None  # the IK posture of the active grasp variant
        self._active_q_pre: np.ndarray | None = None  # its arm configuration at the pre-grasp
        self._transfer = None  # (trajectory, t0_s) of the planned joint motion to the pre-grasp
        self._release_started_s = 0.0  # placing assistance: when the fingers began to open
        self._release_opening_m = 0.0  # ... and their opening then [m]
        self._last_t_s: float | None = None
        self._events: list[Event] = []
        self.takeovers: list[Takeover] = []  # every attempt to take over, for the run's report

    # -- public -------------------------------------------------------------------------------
    def replace_target(self, target: GraspTarget) -> None:
        """Update a target's grasp (e.g. after re-perception); an active assistance on it ends."""
        self.targets[target.number] = target
        if self.selected is not None and self.selected.number == target.number:
            self.selected = target
            self._active_grasp = None

    def invalidate_target(self, number: int, reason: str) -> None:
        """Mark a target's grasp as stale (e.g. the object was knocked over)."""
        old = self.targets[number]
        self.replace_target(GraspTarget(old.number, old.name, None, reason, obstacle=old.obstacle))

    def update(self, inp: ControlInput, feedback: RobotFeedback | None = None) -> ControlOutput:
        check_pose(inp.T_base_hand, "T_base_hand")
        feedback = feedback or RobotFeedback()
        self._events = []
        rise = inp.trigger and not self._prev_trigger
        fall = self._prev_trigger and not inp.trigger
        self._prev_trigger = inp.trigger
        if inp.select is not None:
            self._select(inp.select, inp.t_s)
        handler = {
            ControlState.INITIAL: self._initial,
            ControlState.ASSISTANCE: self._assistance,
            ControlState.GRASPING: self._grasping,
            ControlState.POST_GRASPING: self._post_grasping,
        }[self.state]
        out = handler(inp, feedback, rise, fall)
        self._last_cmd = out.T_base_ee_cmd
        self._last_alpha = out.alpha if math.isfinite(out.alpha) else self._last_alpha
        self._last_t_s = inp.t_s
        return out

    @property
    def T_base_active_grasp(self) -> np.ndarray | None:
        """The grasp pose (4x4) the robot is taking or took, in its chosen variant (None before)."""
        if self.selected is None or self.selected.T_base_grasp is None:
            return None
        return self._grasp()

    # -- helpers ------------------------------------------------------------------------------
    def _grasp(self) -> np.ndarray:
        """The selected grasp, in the symmetric variant chosen when the assistance engaged."""
        assert self.selected is not None and self.selected.T_base_grasp is not None
        return self._active_grasp if self._active_grasp is not None else self.selected.T_base_grasp

    def _pregrasp(self) -> np.ndarray:
        return translate_along_approach(self._grasp(), -self.config.pregrasp_offset_m)

    def _engage(self, T_base_hand: np.ndarray) -> None:
        """Fix the grasp variant for this assistance: the one nearer the hand's orientation
        (so the SLERP of eq. 13 takes the short way and never flips mid-assistance)."""
        options = self.selected.options()[:2]  # the grasp and its half-turn variant, if planned
        angles = [rotation_angle(T_base_hand[:3, :3], o.T_base_grasp[:3, :3]) for o in options]
        self._activate(options[int(np.argmin(angles))])

    def _activate(self, option: GraspOption) -> None:
        self._active_grasp, self._active_q, self._active_q_pre = (
            option.T_base_grasp,
            option.q_grasp,
            option.q_pregrasp,
        )

    def _distance(self, T_base_hand: np.ndarray) -> float:
        if self.selected is None or not self.selected.feasible:
            return math.nan
        return float(np.linalg.norm(T_base_hand[:3, 3] - self._pregrasp()[:3, 3]))

    def _emit(self, t_s: float, text: str, to_state: ControlState | None = None) -> None:
        if to_state is None:
            event = Event(t_s, "message", text)
            log.info("t=%.2fs %s", t_s, text)
        else:
            event = Event(t_s, "transition", text, self.state.value, to_state.value)
            log.info("t=%.2fs %s -> %s: %s", t_s, self.state.value, to_state.value, text)
            self.state = to_state
        self._events.append(event)

    def _select(self, number: int, t_s: float) -> None:
        if self.state not in (ControlState.INITIAL, ControlState.POST_GRASPING):
            self._emit(t_s, f"selection of #{number} ignored in state {self.state.value}")
            return
        target = self.targets.get(number)
        if target is None:
            self._emit(t_s, f"no target #{number}; valid: {sorted(self.targets)}")
            return
        self.selected = target
        self._active_grasp = None
        self._disengaged = False
        if not self.policy.assists:
            self._emit(t_s, f"target #{number} ({target.name}) selected (no assistance)")
        elif not target.feasible:
            self._emit(
                t_s,
                f"target #{number} ({target.name}) has no feasible grasp ({target.reason}): "
                "assistance disabled for it, direct control",
            )
        else:
            self._emit(t_s, f"target #{number} ({target.name}) selected")

    def _out(self, T_cmd, gripper_close, alpha, distance, reanchor=False, q_arm_cmd=None) -> ControlOutput:
        assisting = self.state in (ControlState.ASSISTANCE, ControlState.GRASPING)
        q_posture = None
        if assisting and self._active_grasp is not None:
            # Towards the pre-grasp's configuration while the hand is brought there, then the grasp's.
            to_pre = self.state == ControlState.ASSISTANCE and self._active_q_pre is not None
            q_posture = self._active_q_pre if to_pre else self._active_q
        weight = 1.0 - alpha if self.state == ControlState.ASSISTANCE and math.isfinite(alpha) else 1.0
        return ControlOutput(
            q_posture=q_posture,
            posture_weight=float(weight),
            q_arm_cmd=None if q_arm_cmd is None else np.asarray(q_arm_cmd, dtype=float),
            T_base_ee_cmd=T_cmd,
            gripper_close=gripper_close,
            state=self.state,
            alpha=float(alpha),
            distance_m=float(distance),
            target=None if self.selected is None else self.selected.name,
            phase=self._phase if self.state == ControlState.GRASPING or self.placing else None,
            reanchor=reanchor,
            events=tuple(self._events),
        )

    def _segment_to(self, T_start: np.ndarray, T_goal: np.ndarray, t_s: float) -> _Segment:
        duration = self.config.segment_duration_s(T_start, T_goal)
        return _Segment(T_start.copy(), T_goal.copy(), t_s, duration)

    # -- states -------------------------------------------------------------------------------
    def _initial(self, inp, fb, rise, fall) -> ControlOutput:
        T_hand = inp.T_base_hand
        distance = self._distance(T_hand)
        if self._disengaged and not distance < self.policy_radius():
            self._disengaged = False
        if (
            self.policy.assists
            and inp.tracking_ok
            and not self._disengaged
            and distance < self.policy_radius()
        ):
            self._engage(T_hand)
            self._emit(inp.t_s, f"hand {distance:.3f} m from the pre-grasp", ControlState.ASSISTANCE)
            return self._assistance(inp, fb, rise, fall)
        if rise and self.policy.assists:
            self._emit(inp.t_s, "trigger pressed away from any target: direct gripper command")
        return self._out(T_hand.copy(), inp.trigger, 1.0, distance)

    def policy_radius(self) -> float:
        return float(getattr(self.policy, "radius_m", math.inf))

    def _assistance(self, inp, fb, rise, fall) -> ControlOutput:
        if self.selected is None or not self.selected.feasible:
            why = self.selected.reason if self.selected is not None else "no target"
            self._emit(inp.t_s, f"target lost its grasp during assistance: {why}", ControlState.INITIAL)
            return self._abort_to_initial(inp)
        if not inp.tracking_ok:
            # The filter holds the last pose; hold the command and make no transition.
            T_hold = self._last_cmd if self._last_cmd is not None else inp.T_base_hand
            return self._out(T_hold.copy(), False, math.nan, math.nan)
        distance = self._distance(inp.T_base_hand)
        if inp.abort:
            self._emit(inp.t_s, "abort button", ControlState.INITIAL)
            return self._abort_to_initial(inp)
        if distance >= self.policy_radius():
            self._emit(inp.t_s, f"hand left the assistance radius ({distance:.3f} m)", ControlState.INITIAL)
            return self._out(inp.T_base_hand.copy(), False, 1.0, distance)
        alpha = self.policy.authority(distance)  # eq. (11)
        if self._last_t_s is not None:
            dt = max(inp.t_s - self._last_t_s, 0.0)
            alpha = max(alpha, self._last_alpha - self.config.max_authority_rate_per_s * dt)
        T_cmd = self.policy.blend(inp.T_base_hand, self._pregrasp(), alpha, self._last_cmd)  # eq. (12)-(13)
        if distance < self.config.grasp_radius_m or rise:
            why = "trigger pressed" if rise else f"hand within {self.config.grasp_radius_m} m"
            if not self._take_over(inp.t_s, T_cmd, fb):
                return self._abort_to_initial(inp)
            self._emit(inp.t_s, why, ControlState.GRASPING)
            self._phase = GraspPhase.TO_PREGRASP
            if self._transfer is not None:  # the planned motion's first command, this tick
                return self._follow_transfer(inp, fb, distance)
        return self._out(T_cmd, False, alpha, distance)

    def _take_over(self, t_s: float, T_cmd: np.ndarray, fb: RobotFeedback) -> bool:
        """Start the way to the pre-grasp: a planned joint motion to the first grasp option whose
        pre-grasp configuration it reaches (the active variant, the other, then the fallbacks), or,
        without a planner or configurations, the interpolated pose. False (and the state back to
        ``initial``, a hand-back) when no option can be reached."""
        name = self.selected.name
        options = self.selected.options()
        active = next((i for i, o in enumerate(options) if o.T_base_grasp is self._active_grasp), 0)
        order = [active] + [i for i in range(len(options)) if i != active]
        if self.motion is None or fb.q_arm_cmd is None or options[active].q_pregrasp is None:
            self._transfer = None
            self._segment = self._segment_to(T_cmd, self._pregrasp(), t_s)
            self.takeovers.append(Takeover(t_s, name, active, "interpolated", 0.0, True))
            return True
        reasons = []
        for i in order:
            option = options[i]
            if option.q_pregrasp is None:
                continue
            planned = self.motion.plan(fb.q_arm_cmd, option.q_pregrasp, target=self.selected.obstacle)
            record = Takeover(
                t_s, name, i, planned.method, 1e3 * planned.planning_s, planned.ok, planned.reason,
                planned.min_clearance_m, planned.trajectory.duration_s if planned.ok else math.nan,
                planned.start_clearance_m,
            )  # fmt: skip
            self.takeovers.append(record)
            if planned.ok:
                if i != active:
                    self._emit(t_s, f"grasp option {i} of {name} taken: option {active} is not reachable")
                self._activate(option)
                self._transfer = (planned.trajectory, t_s)
                self._segment = None
                return True
            reasons.append(f"option {i}: {planned.reason}")
        self._emit(
            t_s, f"no collision-free motion to a pre-grasp of {name} ({'; '.join(reasons)}): hand-back",
            ControlState.INITIAL,
        )  # fmt: skip
        return False

    def _reached(self, fb: RobotFeedback, T_goal: np.ndarray, tol_m=None, tol_rad=None) -> bool:
        """Whether the measured hand is at ``T_goal`` (the reach tolerances unless given)."""
        if fb.T_base_ee is None:
            return True
        c = self.config
        tol_m = c.reach_tolerance_m if tol_m is None else tol_m
        tol_rad = c.reach_tolerance_rad if tol_rad is None else tol_rad
        return poses_within(fb.T_base_ee, T_goal, tol_m, tol_rad)

    def _abort_to_initial(self, inp) -> ControlOutput:
        self._disengaged = True
        self._phase = None
        self._segment = None
        self._transfer = None
        T_hold = self._last_cmd if self._last_cmd is not None else inp.T_base_hand
        return self._out(T_hold.copy(), False, 1.0, self._distance(inp.T_base_hand), reanchor=True)

    def _grasping(self, inp, fb, rise, fall) -> ControlOutput:
        c = self.config
        distance = self._distance(inp.T_base_hand)
        pulled_away = inp.tracking_ok and distance > c.abort_radius_m
        if inp.abort or pulled_away or not (self.selected and self.selected.feasible):
            why = (
                "abort button" if inp.abort else ("hand pulled away" if pulled_away else "target invalidated")
            )
            if (
                self._phase in (GraspPhase.CLOSING, GraspPhase.LIFTING)
                and self.selected
                and self.selected.feasible
            ):
                self._emit(inp.t_s, f"{why} while holding: operator takes over", ControlState.POST_GRASPING)
                self._phase = None
                return self._out(self._last_cmd.copy(), True, 1.0, distance, reanchor=True)
            self._emit(inp.t_s, why, ControlState.INITIAL)
            return self._abort_to_initial(inp)

        gripper_close = self._phase in (GraspPhase.CLOSING, GraspPhase.LIFTING)
        if gripper_close and fb.gripper_closed and fb.gripper_opening_m < c.empty_grasp_opening_m:
            self._emit(
                inp.t_s,
                f"grasp failed: the fingers closed to {1e3 * fb.gripper_opening_m:.1f} mm on nothing",
                ControlState.INITIAL,
            )
            return self._abort_to_initial(inp)
        if self._phase == GraspPhase.CLOSING:
            T_cmd = self._grasp().copy()
            if fb.gripper_closed or inp.t_s - self._close_started_s > c.close_timeout_s:
                self._emit(inp.t_s, "gripper closed; lifting")
                self._phase = GraspPhase.LIFTING
                T_lift = T_cmd.copy()
                T_lift[2, 3] += c.lift_height_m
                self._segment = self._segment_to(T_cmd, T_lift, inp.t_s)
            return self._out(T_cmd, True, 0.0, distance)

        if self._phase == GraspPhase.TO_PREGRASP and self._transfer is not None:
            return self._follow_transfer(inp, fb, distance)
        T_cmd, finished = self._segment.at(inp.t_s)
        if finished:
            if self._phase == GraspPhase.TO_PREGRASP:
                # Go in only with the hand aligned: a gripper turned away from the grasp would
                # push the object along with a finger instead of closing round it.
                if self._reached(fb, T_cmd, c.pregrasp_tolerance_m, c.pregrasp_tolerance_rad):
                    self._phase = GraspPhase.TO_GRASP
                    self._segment = self._segment_to(T_cmd, self._grasp(), inp.t_s)
                elif inp.t_s - self._segment.t0_s - self._segment.duration_s > c.reach_timeout_s:
                    self._emit(
                        inp.t_s,
                        "the arm cannot align with the pre-grasp pose: grasp abandoned",
                        ControlState.INITIAL,
                    )
                    return self._abort_to_initial(inp)
            elif self._phase == GraspPhase.TO_GRASP:
                if self._reached(fb, T_cmd):
                    self._emit(inp.t_s, "at the grasp pose; closing")
                    self._phase = GraspPhase.CLOSING
                    self._close_started_s = inp.t_s
                elif inp.t_s - self._segment.t0_s - self._segment.duration_s > c.reach_timeout_s:
                    self._emit(
                        inp.t_s, "the arm cannot reach the grasp pose: grasp abandoned", ControlState.INITIAL
                    )
                    return self._abort_to_initial(inp)
            elif self._phase == GraspPhase.LIFTING:
                self._emit(inp.t_s, "lifted: operator takes over", ControlState.POST_GRASPING)
                self._phase = None
                return self._out(T_cmd, True, 1.0, distance, reanchor=True)
        return self._out(T_cmd, gripper_close, 0.0, distance)

    def _follow_transfer(self, inp, fb, distance) -> ControlOutput:
        """The planned joint motion to the pre-grasp; then, aligned there, the way in."""
        c = self.config
        trajectory, t0 = self._transfer
        q = trajectory.at(inp.t_s - t0)
        T_cmd = self.motion.pose(q)
        t_over = inp.t_s - t0 - trajectory.duration_s
        if t_over >= 0.0:
            if self._reached(fb, T_cmd, c.pregrasp_tolerance_m, c.pregrasp_tolerance_rad):
                self._transfer = None
                self._phase = GraspPhase.TO_GRASP
                self._segment = self._segment_to(T_cmd, self._grasp(), inp.t_s)
                return self._out(T_cmd, False, 0.0, distance)
            if t_over > c.reach_timeout_s:
                self._transfer = None
                self._emit(
                    inp.t_s,
                    "the arm did not arrive at the planned pre-grasp configuration: grasp abandoned",
                    ControlState.INITIAL,
                )
                return self._abort_to_initial(inp)
        return self._out(T_cmd, False, 0.0, distance, q_arm_cmd=q)

    def _post_grasping(self, inp, fb, rise, fall) -> ControlOutput:
        if self._phase in PLACING_PHASES:
            return self._placing(inp, fb)
        if fall:
            name = self.selected.name if self.selected else "object"
            if self.config.assist_placing and self.placer is not None:
                T_release = self.placer(fb.T_base_ee if fb.T_base_ee is not None else inp.T_base_hand)
                if T_release is not None:
                    self._emit(inp.t_s, f"placing {name}: the robot lowers it into a free spot")
                    self._phase = GraspPhase.LOWERING
                    self._segment = self._segment_to(self._last_cmd, T_release, inp.t_s)
                    return self._out(self._last_cmd.copy(), True, 0.0, math.nan)
            T_arm = fb.T_base_ee
            held_off_m = (
                0.0 if T_arm is None else float(np.linalg.norm(T_arm[:3, 3] - inp.T_base_hand[:3, 3]))
            )  # no measured pose: the arm is assumed to follow
            if held_off_m > self.config.release_reanchor_m:
                self._emit(
                    inp.t_s,
                    f"trigger released: {name} let go with the arm held {100 * held_off_m:.1f} cm off the "
                    "command; the command re-anchored where the arm is",
                    ControlState.INITIAL,
                )
                return self._let_go(T_arm.copy(), reanchor=True)
            self._emit(inp.t_s, f"trigger released: {name} let go", ControlState.INITIAL)
            return self._let_go(inp.T_base_hand.copy())
        return self._out(inp.T_base_hand.copy(), True, 1.0, self._distance(inp.T_base_hand))

    @property
    def placing(self) -> bool:
        """Whether the robot is placing the held object (placing assistance)."""
        return self.state == ControlState.POST_GRASPING and self._phase in PLACING_PHASES

    def _let_go(self, T_cmd: np.ndarray, reanchor: bool = False) -> ControlOutput:
        """The object released: it is done, and the operator drives on from ``initial``."""
        if self.selected is not None:
            self.completed.append(self.selected.name)
        self.selected = None
        self._phase = None
        self._segment = None
        return self._out(T_cmd, False, 1.0, math.nan, reanchor=reanchor)

    def _placing(self, inp, fb) -> ControlOutput:
        """Placing assistance: down to the release pose, open, up, hand back."""
        c = self.config
        if inp.abort:
            self._emit(inp.t_s, "abort button while placing: let go here", ControlState.INITIAL)
            return self._let_go(self._last_cmd.copy(), reanchor=True)
        T_cmd, finished = self._segment.at(inp.t_s)
        late = inp.t_s - self._segment.t0_s - self._segment.duration_s > c.reach_timeout_s
        if self._phase == GraspPhase.LOWERING:
            if not (finished and (self._reached(fb, T_cmd) or late)):
                return self._out(T_cmd, True, 0.0, math.nan)
            self._phase, self._release_started_s = GraspPhase.RELEASING, inp.t_s
            self._release_opening_m = fb.gripper_opening_m
            return self._out(T_cmd, False, 0.0, math.nan)
        if self._phase == GraspPhase.RELEASING:
            opened = fb.gripper_opening_m - self._release_opening_m >= c.release_opening_m
            if opened or inp.t_s - self._release_started_s > c.release_timeout_s:
                self._phase = GraspPhase.RETREATING
                T_up = T_cmd.copy()
                T_up[2, 3] += c.place_retreat_m
                self._segment = self._segment_to(T_cmd, T_up, inp.t_s)
            return self._out(T_cmd, False, 0.0, math.nan)
        if finished:
            name = self.selected.name if self.selected else "object"
            self._emit(inp.t_s, f"{name} placed: operator takes over", ControlState.INITIAL)
            return self._let_go(T_cmd.copy(), reanchor=True)
        return self._out(T_cmd, False, 0.0, math.nan)
