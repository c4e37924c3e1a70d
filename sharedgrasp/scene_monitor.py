"""What happens to the objects during a run, watched in the simulator (a stand-in for a real
system's scene monitoring and for the experimenter).

Every 0.1 s: a selected target knocked over or pushed aside before the robot held it is looked
at again (a fresh Xtion frame, compensation and grasp selection); after a placement, once the
hand has left the box, the box's inside is looked at and what stands in it goes into the
robot's collision world (:mod:`sharedgrasp.box_contents`); in experiment 1 a bottle that
fell ends its pick as failed and the experimenter stands it back up once the arm is still and
clear; objects that moved without being handled are reported as disturbances. Every tick: an
object at rest in the box with the gripper open is placed (and, in experiment 1, put back for
its next pick).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable

import numpy as np

from sharedgrasp.box_contents import (
    HAND_CLEAR_M,
    IN_BOX,
    BoxInside,
    Columns,
    columns_obstacle,
    merge_columns,
    seen_columns,
)
from sharedgrasp.errors import PerceptionError, SimulationError
from sharedgrasp.kinematics.model import ArmModel
from sharedgrasp.measures import DisturbanceMonitor
from sharedgrasp.messages import ControlOutput, GraspTarget
from sharedgrasp.planning import GraspPlanner, Plan
from sharedgrasp.sim.scene import Scene
from sharedgrasp.tasks import PickPlace
from sharedgrasp.teleop.placing import MAX_HOLD_DISTANCE_M
from sharedgrasp.teleop_loop import TeleopLoop

log = logging.getLogger(__name__)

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
CHECK_EVERY_TICKS = 10  # the falls, the looks again and the disturbances: at 10 Hz
# A look into the box with part of it hidden by the arm is taken only when it would see at least
# this many cells that no look since the release has seen (a 6 cm bottle's top covers about 12),
# and at most every PARTIAL_LOOK_EVERY_S [s] (a look costs about 0.4 s of wall time).
PARTIAL_LOOK_NEW_CELLS = 12
PARTIAL_LOOK_EVERY_S = 1.0


class SceneMonitor:
    """Watches the scene's objects during a run: falls, looks again, disturbances, placements.

    Parameters
    ----------
    scene, arm
        The simulated scene (read for the objects' poses, speeds and tilts) and the arm's model.
    loop : TeleopLoop
        The teleoperation loop: its controller's targets are invalidated and replaced, its
        robot's collision world updated, its joint command read (is the arm still?).
    tasks : list of PickPlace
        The run's picks, in order (an object picked more than once is put back after a fall).
    plan : Plan, optional
        The perception's grasp plan (under assistance); None in direct control.
    planner, xtion, plan_context
        What a fresh look at a moved object needs: the grasp planner, the head's Xtion and the
        arguments the plan was made with (under assistance).
    on_failed_pick : callable, optional
        ``(t_s)``: told when a pick failed by a fall (the simulated operator goes home).
    box_camera : ZedDepth, optional
        The head's stereo depth that looks into the box after each placement (under assistance);
        the Xtion cannot: the tops of the objects in the box lie outside its image at the head's
        angle for the table.
    head_moves : bool
        The head follows the operator's headset: a fresh look at a moved object waits until the
        object is in the Xtion's image (the look is taken at the head's current pose); False,
        the head holds the angle the first look was taken at.
    """

    def __init__(
        self,
        scene: Scene,
        arm: ArmModel,
        loop: TeleopLoop,
        tasks: list[PickPlace],
        *,
        plan: Plan | None = None,
        planner: GraspPlanner | None = None,
        xtion=None,
        plan_context: dict | None = None,
        on_failed_pick: Callable[[float], None] | None = None,
        head_moves: bool = False,
        box_camera=None,
    ):
        self.scene, self.arm, self.loop, self.tasks, self.plan = scene, arm, loop, tasks, plan
        self._planner, self._xtion, self._plan_context = planner, xtion, plan_context or {}
        self._box_camera = box_camera
        self.on_failed_pick = on_failed_pick
        self.head_moves = head_moves
        # Which scene object each planned target is: the number shown nearest to where the object
        # stood (the same rule the operator reads it by).
        self.planned_xy = {oid: scene.object_pose(oid)[:2, 3].copy() for oid in scene.objects}
        self._first_xy = {oid: xy.copy() for oid, xy in self.planned_xy.items()}
        self.object_of_target: dict[int, str] = {}
        if plan is not None:
            for oid, xy in self.planned_xy.items():
                number = plan.number_nearest(xy, max_distance_m=0.05)
                if number is not None:
                    self.object_of_target[number] = oid
        self.reperceptions: list[dict] = []  # every fresh look at a moved object, for the summary
        self._box = BoxInside(scene.box.inner_min_m, scene.box.inner_max_m)
        self._all_cells = frozenset(map(tuple, self._box.cells.tolist()))
        self.reset()

    def reset(self) -> None:
        """What the monitors record, empty (at construction and when a run starts)."""
        self.disturbances = DisturbanceMonitor()
        self.failed_picks: list[dict] = []  # picks ended by a fall (experiment 1), for the summary
        self.placements: list[tuple[float, str]] = []  # (t, object) placed in the box
        self.home_poses = {oid: self.scene.object_pose(oid) for oid in self.scene.objects}
        self.released_at: dict[str, float] = {}  # object -> when it was last let go or put back
        self._awaiting_put_back: set[str] = set()  # fallen objects the experimenter will stand up
        self._q_at_last_check = self.loop.q_cmd_rad.copy()  # the arm command at the previous fall check
        self.releases_over_box: list[tuple[float, str]] = []  # (t, object) let go over the box
        self.box_looks: list[dict] = []  # every look into the box, for the summary
        self._box_look_due = False  # something was let go over the box since the last complete look
        self._box_columns: Columns = {}  # the height map in the world's ``in_box``
        self._last_box_look_t_s = -float("inf")
        self._cells_seen: set[tuple[int, int]] = set()  # cells in view of a look kept since the release

    # -- per tick -----------------------------------------------------------------------------
    def update(self, tick: int, t_s: float, out: ControlOutput) -> None:
        """After control tick ``tick`` at time ``t_s`` [s], with the controller's output ``out``."""
        if tick % CHECK_EVERY_TICKS == 0:
            self.put_back_fallen(t_s, out)
        if self.plan is not None and tick % CHECK_EVERY_TICKS == 0:
            self.check_knocked_over(t_s, out)
        if tick % CHECK_EVERY_TICKS == 0:
            self.watch_disturbances(t_s, out)
        if self._box_look_due and tick % CHECK_EVERY_TICKS == 0:
            self.look_into_box(t_s, out)
        for object_id in self.newly_placed():
            self.placements.append((t_s, object_id))
            log.info(
                "t=%.2fs %s is in the box (%d/%d)", t_s, object_id, len(self.placements), len(self.tasks)
            )
            if object_id in self.pending():
                # The experimenter puts the bottle back for the next repetition (experiment 1).
                self.scene.set_object_pose(object_id, self.home_poses[object_id])
                self.released_at[object_id] = t_s  # put back: a new rest pose
                self.put_back(object_id)

    # -- placements ---------------------------------------------------------------------------
    def pending(self) -> list[str]:
        """The task objects still to be placed (one entry per remaining pick), in task order."""
        pending = [t.name for t in self.tasks]
        for _, name in self.placements:
            pending.remove(name)
        for pick in self.failed_picks:
            pending.remove(pick["object"])
        return pending

    def newly_placed(self) -> list[str]:
        """A task object still to be placed, once it rests in the box and the gripper has let go.

        Any pending object counts, not only the current pick's: an operator who gives up on one
        bottle and places the next has placed that one.
        """
        if self.scene.robot.gripper.is_closing:
            return []
        for name in dict.fromkeys(self.pending()):
            if self.scene.in_box(name):
                return [name]
        return []

    def note_release(self, t_s: float) -> None:
        """The gripper opens: remember the object it let go of over the box's inside (one that
        is not placed after that fell or bounced out of the box)."""
        released = self.object_in_hand(MAX_HOLD_DISTANCE_M)
        if released is not None and self.scene.box.above_inside(self.scene.object_centroid(released)):
            self.releases_over_box.append((t_s, released))
            self._box_look_due, self._cells_seen = True, set()

    def fell_out_of_box(self) -> list[dict]:
        """Objects let go over the box and not placed after it (they fell or bounced out)."""
        out = []
        for t_release, name in self.releases_over_box:
            if not any(name == placed and t_place >= t_release for t_place, placed in self.placements):
                out.append({"t_s": round(t_release, 3), "object": name})
        return out

    # -- what is in the hand ------------------------------------------------------------------
    def object_in_hand(self, max_distance_m: float) -> str | None:
        """The scene object whose centroid is nearest the end-effector, if within ``max_distance_m``."""
        p_ee = self.scene.robot.link_pose(self.arm.ee_frame)[:3, 3]
        distance = {
            oid: float(np.linalg.norm(self.scene.object_centroid(oid) - p_ee)) for oid in self.scene.objects
        }
        nearest = min(distance, key=distance.get, default=None)
        return nearest if nearest is not None and distance[nearest] < max_distance_m else None

    def held_object(self, out: ControlOutput) -> str | None:
        """The scene object the gripper is closing on or holding (robot's grasp or operator's)."""
        return self.object_in_hand(0.1) if out.gripper_close else None

    # -- disturbances -------------------------------------------------------------------------
    def watch_disturbances(self, t_s: float, out: ControlOutput) -> None:
        """Feed the disturbance monitor: what is handled, and whether the robot has authority."""
        held = self.held_object(out)
        if held is not None:
            self.released_at[held] = t_s  # falling into the box after the release is not a disturbance
        handled = {name for name, t in self.released_at.items() if t_s - t < SETTLE_AFTER_OPERATOR_S}
        # Placed for good (an object picked again, experiment 1's, is watched again once put back).
        handled |= {name for _, name in self.placements} - set(self.pending())
        if held is not None:
            handled.add(held)
        robot = out.state.value == "grasping" or (out.state.value == "assistance" and out.alpha < 0.5)
        poses = {oid: self.scene.object_pose(oid) for oid in self.scene.objects}
        self.disturbances.update(t_s, poses, handled, robot)

    # -- a target that moved: looked at again -------------------------------------------------
    def check_knocked_over(self, t_s: float, out: ControlOutput) -> None:
        """Look again at the selected target if its object fell over or slid away before the robot
        held it (its grasp was planned for where it stood). Detecting the motion reads the
        simulator at 10 Hz (a stand-in for a real system's scene monitoring); what follows is
        perception: once the object has come to rest, a fresh Xtion frame is compensated and the
        object's grasp selected again (:meth:`reperceive`).
        """
        controller = self.loop.controller
        target = controller.selected
        if target is None or out.state.value == "post_grasping":
            return
        if out.phase is not None and out.phase.value in ("closing", "lifting"):
            return
        object_id = self.object_of_target.get(target.number)
        if object_id is None:
            return
        tilt_deg = self.scene.object_tilt_deg(object_id)
        moved_m = float(np.linalg.norm(self.scene.object_pose(object_id)[:2, 3] - self.planned_xy[object_id]))
        if not (tilt_deg > KNOCKED_OVER_TILT_DEG or moved_m > KNOCKED_OVER_SLIDE_M):
            return
        if target.feasible:
            how = "knocked over" if tilt_deg > KNOCKED_OVER_TILT_DEG else "pushed aside"
            reason = f"{object_id} {how} (tilted {tilt_deg:.0f} deg, moved {100 * moved_m:.1f} cm)"
            log.warning("%s: its grasp is no longer valid; it will be looked at again", reason)
            controller.invalidate_target(target.number, reason)
        looks = sum(r["object"] == object_id for r in self.reperceptions)
        p_hand = self.scene.robot.link_pose(self.arm.ee_frame)[:2, 3]
        hand_clear = (
            np.linalg.norm(p_hand - self.scene.object_pose(object_id)[:2, 3]) > REPERCEIVE_HAND_CLEAR_M
        )
        if looks < MAX_REPERCEPTIONS and hand_clear and self.scene.object_speed(object_id) < REST_SPEED_M_S:
            if self.head_moves and not self._xtion.sees(self.scene.object_centroid(object_id)):
                return  # the operator looks elsewhere: look when the head turns to it
            self.reperceive(target, object_id, t_s)

    def reperceive(self, target: GraspTarget, object_id: str, t_s: float) -> None:
        """A fresh frame of the head's Xtion, compensation and the grasp selection of one object."""
        t0 = time.perf_counter()
        motion = self.loop.motion
        frame = self._xtion.capture()
        planned = self._planner.replan_object(
            frame.points_base,
            frame.colors,
            number=target.number,
            p_base_near=np.array([*self.planned_xy[object_id], 0.0]),
            p_base_camera=frame.T_base_camera[:3, 3],
            joint_positions=self.scene.robot.joint_positions(),
            obstacles=motion.world.obstacles_list() if motion else [],
            **self._plan_context,
        )
        record = {"t_s": round(t_s, 3), "object": object_id, "target": target.number, "wall_ms": 0.0}
        if planned is None:
            record["outcome"] = "not seen near where it stood"
        elif not planned.target.feasible:
            record["outcome"] = planned.target.reason
        else:
            record["outcome"] = "grasp selected again"
            self.planned_xy[object_id] = planned.p_base_object[:2].copy()
            self.loop.controller.replace_target(planned.target)
            if motion is not None:
                motion.world.replace_obstacle(planned.obstacle)
        record["wall_ms"] = round(1e3 * (time.perf_counter() - t0), 1)
        self.reperceptions.append(record)
        log.info("%s looked at again in %.0f ms: %s", object_id, record["wall_ms"], record["outcome"])

    # -- the box's contents: looked at after each placement ------------------------------------
    def look_into_box(self, t_s: float, out: ControlOutput) -> None:
        """Once the hand is away from the box after a release over it and the robot is not moving
        on its own, a fresh head-camera depth frame of the box's inside: what stands in it becomes
        the collision world's ``in_box`` obstacle (:mod:`~sharedgrasp.box_contents`). Cells the
        arm hides from the camera keep what earlier looks saw there; such a partial look is taken
        only when it would see ``PARTIAL_LOOK_NEW_CELLS`` cells that no look since the release has
        seen (at most every ``PARTIAL_LOOK_EVERY_S``), and looks stay due until every cell has
        been seen. Under assistance only (direct control has no perception). A failed look, or a
        model a robot link is within ``HAND_CLEAR_M`` of, leaves the world as it was and is tried
        again (a look of the whole box at the next check, a partial one under the same rule)."""
        motion, camera = self.loop.motion, self._box_camera
        if motion is None or camera is None or self._planner is None:
            return
        if out.state.value == "grasping" or self.loop.controller.placing:
            # The robot is moving on its own along a motion checked in the world as it was: a model
            # appearing under it would have the guard stop the arm short (measured: a look during
            # a takeover held the arm off the pre-grasp, and the grasp was abandoned).
            return
        robot = self.scene.robot
        if not self._box.hand_away(robot.link_pose(self.arm.ee_frame)[:3, 3]):
            return
        hidden = self._cells_hidden_from(camera.zed.left.current_pose()[:3, 3])
        if hidden and not self._partial_look_worth_it(t_s, hidden):
            return
        t0 = time.perf_counter()
        record = {"t_s": round(t_s, 3), "cells": 0, "hidden_cells": len(hidden), "kept": False}
        try:
            frame = camera.capture()
            # The box's part of the frame only: the self-filter over the whole frame took 0.5 s.
            points = frame.points_base[self._box.crop_mask(frame.points_base)]
            self_filter = self._planner.compensator.segmenter.self_filter
            on_robot = None if self_filter is None else self_filter.mask(points, robot.joint_positions())
            seen = seen_columns(points, self._box, on_robot=on_robot)
        except (PerceptionError, SimulationError) as e:
            record["outcome"] = str(e)
        else:
            columns = merge_columns(self._box_columns, seen, hidden)
            record["cells"] = len(columns)
            record["kept"] = self._replace_box_contents(columns)
            record["outcome"] = (
                "kept" if record["kept"] else f"a robot link within {HAND_CLEAR_M} m of the model"
            )
            if record["kept"]:
                self._cells_seen |= self._all_cells - hidden
            # Due until every cell has been in view of a kept look since the release.
            self._box_look_due = self._cells_seen != self._all_cells
        self._last_box_look_t_s = t_s
        record["wall_ms"] = round(1e3 * (time.perf_counter() - t0), 1)
        self.box_looks.append(record)
        log.info(
            "the box looked into in %.0f ms: %d columns (%d cells hidden by the arm), %s",
            record["wall_ms"],
            record["cells"],
            len(hidden),
            record["outcome"],
        )

    def _cells_hidden_from(self, eye_m: np.ndarray) -> frozenset:
        """The box's cells the arm hides from a camera at ``eye_m`` (3,) [m]: the line of sight to
        the cell's centre on the floor, at the rim or at the top of its column in the model
        (the arm can hide a top above the rim and leave both clear) meets a robot link."""
        box, earlier = self._box, sorted(self._box_columns.items())
        tops = np.column_stack(
            [box.cell_centres_xy(np.array([c for c, _ in earlier], dtype=float)), [z for _, z in earlier]]
        )
        mask = self.scene.robot.hides(eye_m, np.vstack([box.sight_points, tops]))
        n = len(box.sight_points)
        return box.hidden_cells(mask[:n]) | {
            cell for (cell, _), m in zip(earlier, mask[n:], strict=True) if m
        }

    def _partial_look_worth_it(self, t_s: float, hidden: frozenset) -> bool:
        """Whether a look with ``hidden`` cells out of view is worth taking: it would see
        ``PARTIAL_LOOK_NEW_CELLS`` cells that no look kept since the release has seen,
        ``PARTIAL_LOOK_EVERY_S`` after the last."""
        if t_s - self._last_box_look_t_s < PARTIAL_LOOK_EVERY_S:
            return False
        return len(self._all_cells - hidden - self._cells_seen) >= PARTIAL_LOOK_NEW_CELLS

    def _replace_box_contents(self, columns: Columns) -> bool:
        """Put the height map ``columns`` (empty: an empty box) in place of the world's
        ``in_box``, unless a robot link at the current command is within ``HAND_CLEAR_M`` of it
        (then nothing changes)."""
        world = self.loop.motion.world
        before = world.obstacles_list()
        others = [o for o in before if o.name != IN_BOX]
        seen = columns_obstacle(columns, self._box)
        world.set_obstacles(others if seen is None else [*others, seen])
        if seen is None or world.distance_to(IN_BOX)(self.loop.q_cmd_rad) >= HAND_CLEAR_M:
            self._box_columns = columns
            return True
        world.set_obstacles(before)
        return False

    # -- experiment 1: a fallen bottle put back -----------------------------------------------
    def put_back_fallen(self, t_s: float, out: ControlOutput) -> None:
        """Experiment 1 (an object picked again and again): a bottle that fell over or off the
        table, once at rest, ends its pick as failed; the operator goes back home and the
        experimenter stands the bottle back where it was once the arm is still and clear of that
        place.
        One fall then costs one grasp, not the rest of the trial (measured before: an LCD
        operator who knocked the bottle off the table at its second pick spent the remaining
        270 s reaching for it)."""
        q_cmd = self.loop.q_cmd_rad
        arm_still = float(np.max(np.abs(q_cmd - self._q_at_last_check))) < PUT_BACK_STILL_RAD
        self._q_at_last_check = q_cmd.copy()
        for object_id in list(self._awaiting_put_back):
            if not arm_still:
                continue  # the operator is still moving the arm (home, after the fall)
            lying = self.scene.object_pose(object_id)
            self.scene.set_object_pose(object_id, self.home_poses[object_id])
            if self.scene.near_robot(object_id, PUT_BACK_CLEARANCE_M):
                self.scene.set_object_pose(object_id, lying)  # the hand is still near its place
                continue
            self._awaiting_put_back.discard(object_id)
            self.released_at[object_id] = t_s
            self.put_back(object_id)
        if out.state.value in ("grasping", "post_grasping"):
            return  # the robot's motion under way ends first (its target is invalidated)
        held = self.held_object(out)
        for object_id in dict.fromkeys(self.pending()):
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
            self.failed_picks.append({"t_s": round(t_s, 3), "object": object_id, "reason": how})
            self._awaiting_put_back.add(object_id)
            if self.on_failed_pick is not None:
                self.on_failed_pick(t_s)

    def put_back(self, object_id: str) -> None:
        """The object stands where it was first perceived again: its target, its obstacle in the
        collision world (taken out when it was carried into the box) and its monitored place are
        those of the first look. Without the obstacle the robot's motions and the guard did not
        know of the bottle put back (measured: experiment 1's fourth pick pushed it over)."""
        number = next((n for n, oid in self.object_of_target.items() if oid == object_id), None)
        if self.plan is None or number is None:
            return
        first = next(o for o in self.plan.objects if o.target.number == number)
        self.planned_xy[object_id] = self._first_xy[object_id].copy()
        controller, motion = self.loop.controller, self.loop.motion
        if controller.targets[number] is not first.target:
            controller.replace_target(first.target)
        if motion is not None and first.obstacle is not None:
            motion.world.replace_obstacle(first.obstacle)
