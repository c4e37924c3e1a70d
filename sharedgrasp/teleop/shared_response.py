"""How the simulated operator works with the shared controller, as the HMD overlay shows it.

The behaviour (docs/operator.md, "Working with shared control"): the operator selects the
target and reaches for its own pre-grasp; in ``assistance`` it makes no corrective
sub-movement and clicks the trigger when a sub-movement ends without a takeover; while the
robot is in control it yields (a sub-movement under way runs to its end, then the hand is held
still, presses not yet begun are cancelled); on ``post_grasping`` it takes over after a
reaction time and carries the object over the box (its own plan's carry applied to the pose it
sees at hand-back); back in ``initial`` it resumes its own plan; after ``max_grasp_requests``
clicks without a takeover it aborts with the grip button and picks directly.

:class:`SharedControlResponse` is a part of :class:`~sharedgrasp.teleop.operator.SimulatedOperator`
(a mixin): it reads and sets the operator's phase, goal index and plan. With a controller that
never leaves ``initial`` it changes nothing: shared control with assistance off is direct
teleoperation, draw for draw.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from sharedgrasp.geometry import nearest_rotation
from sharedgrasp.teleop.goals import Goal


class SharedControlResponse:
    """The operator's reactions to the shared controller's state (see the module notes)."""

    def _in_assistance(self, t: float) -> bool:
        """The overlay shows the assistance blending (and this pick's assistance is not declined)."""
        if self._observe_control is None or self._assist_declined:
            return False
        view = self._seen_control(t)
        return view.state == "assistance" and not view.robot_in_control

    def _adapted(self) -> bool:
        """Whether the operator has learnt to let the assistance finish the approach: after
        ``assistance_adaptation_picks`` picks the robot grasped (0: never)."""
        n = self.params.assistance_adaptation_picks
        return n > 0 and self._picks_handed_back >= n

    def _follow_control(self, t: float) -> None:
        """React to the controller's state as the overlay shows it."""
        view = self._seen_control(t)
        assisting = view.state == "assistance" and not view.robot_in_control and not self._assist_declined
        if (
            assisting
            and self._adapted()
            and self._n_requests == 0
            and self._phase in ("move", "verify", "plan")
        ):
            # An adapted operator does not finish its own reach: it clicks as soon as it sees
            # the assistance (the sub-movement under way runs to its end).
            self._log(t, "let_assist", "the assistance finishes the approach")
            self._request_grasp(t)
            return
        if view.robot_in_control or view.state == "grasping":
            if self._phase != "yield":
                self.trigger.cancel_presses(t)
                self._phase, self._t_phase = "yield", math.inf
                self._log(t, "yield", f"robot in control ({view.state})")
            return
        hand_back = view.state == "post_grasping" and not self._handed_back and self._phase != "take_over"
        if not (hand_back or self._phase == "yield"):
            return
        # After a reaction time, and not before a sub-movement under way has ended.
        last = self._segments[-1]
        react = max(t + self._uniform(self.params.reaction_time_s), last.t0 + last.duration)
        if hand_back:
            # The robot holds the object and hands it back: carry it to the box.
            self._phase, self._t_phase = "take_over", react
            self._log(t, "hand_back")
        else:
            self._phase, self._t_phase = "resume", react
            self._n_sub = 0
            self._log(t, "resume", f"state {view.state}: own plan for {self._goal().label}")

    def _request_grasp(self, t: float) -> None:
        """Click the trigger to let the robot grasp (or abort the assistance after too many)."""
        prm = self.params
        t_press = t + self._uniform(prm.confirm_press_s)
        self._n_requests += 1
        if self._n_requests > prm.max_grasp_requests:
            t_end = self.trigger.click_grip(t_press)
            self._assist_declined = True
            self._log(t_press, "abort", f"no takeover after {prm.max_grasp_requests} trigger clicks")
        else:
            t_end = self.trigger.click(t_press)
            self._log(t_press, "grasp_request", f"trigger click {self._n_requests}")
        # Judge again once the effect can have been seen on the overlay.
        self._phase = "request"
        self._t_phase = t_end + prm.video_latency_s + self._uniform(prm.reaction_time_s)

    def _take_over(self, t: float) -> None:
        """Hand-back: skip the goals the robot did and re-plan the carry to the box."""
        j = self._goal_i
        while j < len(self.goals) and self.goals[j].gripper != "open":
            j += 1
        if j == len(self.goals):  # no goal lets go: continue with the next pick
            j = next((k for k in range(self._goal_i + 1, len(self.goals)) if self.goals[k].select), j)
        for k in range(self._goal_i, j):
            self._log(t, "skipped", f"{self.goals[k].label}: done by the robot")
        self._handed_back = True
        self._picks_handed_back += 1
        self._goal_i = j
        self._log(t, "take_over")
        if j >= len(self.goals) or self.goals[j].gripper != "open" or j == 0:
            self._start_goal(t)
            return
        self._goal_override = carry_goal(self.goals[j], self.goals[j - 1], self._perceive(t))
        self._log(t, "goal_start", self._goal().label)
        self._phase, self._n_sub = "plan", 0
        self._plan(t, self._goal())

    def _natural_wrist_goal(self, goal: Goal) -> Goal:
        """``goal``'s position with the orientation the hand's start orientation now maps to.

        After a hand-back the mapping carries the robot's grasp orientation as an offset (eq. 3
        re-anchored), so restoring the goal's end-effector orientation could take a wrist turn
        of a hundred degrees or more (forearm pronation-supination used in daily tasks spans
        about 50 deg each way, Morrey et al., J Bone Joint Surg Am 63(6), 1981; not verified).
        The operator brings the hand back to its own home orientation instead (the paper's
        procedure: the operator places the hand in the home position, section IV.A.1), and the
        end-effector's position to the goal's.
        """
        T = goal.T_base_ee.copy()
        T[:3, :3] = self._mapper.map(self._p_hand_start, self._q_hand_start)[:3, :3]
        return dataclasses.replace(goal, T_base_ee=T, label=f"{goal.label} (own wrist)")


def carry_goal(drop: Goal, before: Goal, T_base_ee_seen: np.ndarray) -> Goal:
    """The release goal ``drop`` moved with the object as the robot holds it.

    The own plan carries the end-effector from ``before`` (e.g. the lift) to ``drop`` (over the
    box); the same displacement and rotation are applied to the end-effector pose perceived at
    hand-back, ``T_base_ee_seen``, so the object, held by the robot's grasp, ends where the own
    plan would have put it.
    """
    T = np.eye(4)
    R = drop.T_base_ee[:3, :3] @ before.T_base_ee[:3, :3].T @ T_base_ee_seen[:3, :3]
    T[:3, :3] = nearest_rotation(R)  # the observed pose's rounding adds up
    T[:3, 3] = T_base_ee_seen[:3, 3] + drop.T_base_ee[:3, 3] - before.T_base_ee[:3, 3]
    return dataclasses.replace(drop, T_base_ee=T, select=None, label=f"{drop.label} (robot's grasp)")
