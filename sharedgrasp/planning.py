"""Perception to grasp targets, once per scene: Xtion cloud -> Algorithm 1 -> candidates -> eq. 8-10.

The step the shared controller needs before it can assist: every object seen by the head's
depth camera gets a number (left to right as the operator sees them: decreasing base-frame y)
and, if any, its best feasible grasp. With ``compensate=False`` the grasps come from the raw,
single-view clouds (the paper's "without compensation" baseline, Fig. 3a).
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import numpy as np

from sharedgrasp.control.poses import (
    interpolate_pose,
    minimum_jerk_fraction,
    poses_within,
    translate_along_approach,
)
from sharedgrasp.control.shared_control import ControllerConfig, GraspTarget
from sharedgrasp.grasping.candidates import CandidateConfig, GraspCandidateGenerator
from sharedgrasp.grasping.collision import HandCollisionChecker, TableBox
from sharedgrasp.grasping.gripper import load_gripper
from sharedgrasp.grasping.selection import GraspSelector, SelectionConfig
from sharedgrasp.kinematics.ik import IkConfig, NullSpaceIK
from sharedgrasp.kinematics.model import ArmModel
from sharedgrasp.perception.compensation import CompensationConfig, PointCloudCompensator
from sharedgrasp.perception.library import TemplateLibrary

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class PlannerConfig:
    compensate: bool = True  # complete clouds from the template library (the paper's method)
    library: str = ""  # template library directory; "" = the shipped default
    compensation: CompensationConfig = field(default_factory=CompensationConfig)
    candidates: CandidateConfig = field(default_factory=CandidateConfig)
    # In a session the arm must actually get to the grasp from where it is, through the
    # per-tick IK: the selection solves IK from the current configuration and climbs C along
    # its self-motion (restarts=0), instead of searching the whole self-motion manifold as the
    # heatmap does (a far-away arm posture with a higher C is of no use if the arm must swing
    # around to reach it).
    selection: SelectionConfig = field(default_factory=lambda: SelectionConfig(restarts=0))
    # Pick-and-place of an upright bottle: the hand comes from the side, as in the paper's
    # Fig. 3 and 5 (grasps all around the object). A top-down grasp closes on the 3 cm cap and
    # must carry a 0.4 kg bottle by its neck; approaches steeper than this are not candidates.
    max_approach_elevation_deg: float = 30.0
    # ... and from the arm's own side: within this angle of the horizontal direction from the
    # shoulder to the object. Reaching round to the far side of a bottle takes the 7-DOF arm
    # through its joint limits, which the per-tick IK cannot follow (the selection's IK, free
    # to restart anywhere on the self-motion, would still find such grasps feasible).
    max_approach_azimuth_deg: float = 60.0
    controller: ControllerConfig = field(default_factory=ControllerConfig)  # the session's, for its path
    ik: IkConfig = field(default_factory=IkConfig)  # the session's per-tick IK, to check reachability


@dataclass(frozen=True)
class PlannedObject:
    """One perceived object: its target, where it was seen, and how the grasp was found."""

    target: GraspTarget
    p_base_object: np.ndarray  # matched: object origin (base centre, on the axis); else centroid [m]
    template: str | None
    candidates: int
    counts: dict
    C: float  # penalized manipulability of the chosen grasp (nan if none)


@dataclass(frozen=True)
class Plan:
    objects: list[PlannedObject]
    time_ms: dict[str, float]

    @property
    def targets(self) -> list[GraspTarget]:
        return [o.target for o in self.objects]

    def number_nearest(self, p_base: np.ndarray, max_distance_m: float = np.inf) -> int | None:
        """The number shown over the object nearest ``p_base`` (what a person reads off the view),
        or None if no perceived object is within ``max_distance_m`` horizontally."""
        if not self.objects:
            return None
        d = [np.linalg.norm(o.p_base_object[:2] - np.asarray(p_base)[:2]) for o in self.objects]
        i = int(np.argmin(d))
        return self.objects[i].target.number if d[i] <= max_distance_m else None


def _object_points(obj, compensate: bool) -> np.ndarray:
    """An object's points as the planner sees it: the completed cloud if matched, else the scan."""
    if compensate and obj.matched:
        return obj.result.completed_points_base
    return obj.cluster.points_base


def _object_base(obj) -> np.ndarray:
    """Where the object stands: the matched template's origin, or the cluster's lowest centre."""
    if obj.result.matched and obj.result.T_base_object is not None:
        return obj.result.T_base_object[:3, 3]
    c = obj.cluster
    return np.array([c.centroid_base[0], c.centroid_base[1], c.bbox_min_base[2]])


class GraspPlanner:
    """Runs perception and grasp selection for a whole scene cloud."""

    def __init__(self, arm: ArmModel, config: PlannerConfig | None = None):
        self.arm = arm
        self.config = config or PlannerConfig()
        library = (
            TemplateLibrary.load(self.config.library) if self.config.library else TemplateLibrary.default()
        )
        self.compensator = PointCloudCompensator(library, self.config.compensation)
        self.generator = GraspCandidateGenerator(load_gripper(), self.config.candidates)
        self.selector = GraspSelector(arm, config=self.config.selection)
        self.tracker = NullSpaceIK(arm, self.config.ik)
        self.hand_checker = HandCollisionChecker(
            self.generator.gripper, self.config.candidates.octree_resolution_m
        )
        self._p_shoulder = arm.fk(arm.q_prefer, "arm_1_link")[:3, 3]

    def _first_trackable(self, ranked, q_seed: np.ndarray, carries=(), limit: int = 25):
        """The best-ranked grasp that the session's own per-tick IK reaches from ``q_seed`` along
        the automatic grasp's path; None if none of the first ``limit`` is reachable.

        The C++ search may find a solution on a branch of the self-motion the per-tick IK,
        bounded by joint limits and speeds, cannot travel to; such a grasp would be selected and
        never reached.
        """
        for grasp in ranked[:limit]:
            if self._trackable(grasp.T_base_grasp, grasp.q, q_seed, carries):
                return grasp
        return None

    def _trackable(self, T_grasp: np.ndarray, q_posture: np.ndarray, q_seed: np.ndarray, carries=()) -> bool:
        """Whether the per-tick IK, steered towards ``q_posture`` as in the session, gets from
        ``q_seed`` to ``T_grasp`` along the automatic grasp's path (straight to the pre-grasp,
        then to the grasp, at the controller's speeds, then its reach timeout to settle) within
        the controller's reach tolerances, then lifts the object and carries it by each of
        ``carries`` ((3,) translations [m] from the grasp to a place pose over the box, the
        operator's part, with the default posture) while tracking within them too.

        The lift matters as much as the reach: on some branches a straight lift at constant
        orientation drives a wrist joint into its limit, the arm falls behind and then catches
        up with a jerk that shakes the bottle out of the fingers.
        """
        c = self.config.controller
        dt = 0.01
        T_pre = translate_along_approach(T_grasp, -c.pregrasp_offset_m)
        T_lift = T_grasp.copy()
        T_lift[2, 3] += c.lift_height_m
        q = np.asarray(q_seed, dtype=float).copy()

        def within(q: np.ndarray, T: np.ndarray) -> bool:
            return poses_within(self.arm.fk(q), T, c.reach_tolerance_m, c.reach_tolerance_rad)

        self.tracker.set_preferred_posture(q_posture)
        try:
            T_now = self.arm.fk(q)
            for T_a, T_b in ((T_now, T_pre), (T_pre, T_grasp)):
                for T in self._segment_poses(T_a, T_b, dt):
                    q = self.tracker.step(q, T, dt)
            for _ in range(int(c.reach_timeout_s / dt)):
                q = self.tracker.step(q, T_grasp, dt)
            if not within(q, T_grasp):
                return False
            for T in self._segment_poses(T_grasp, T_lift, dt):
                q = self.tracker.step(q, T, dt)
                if not within(q, T):
                    return False
            self.tracker.set_preferred_posture(None)
            for offset in carries:
                T_place = T_grasp.copy()
                T_place[:3, 3] += offset
                q_carry = q
                for T in self._segment_poses(T_lift, T_place, dt):
                    q_carry = self.tracker.step(q_carry, T, dt)
                    if not within(q_carry, T):
                        return False
            return True
        finally:
            self.tracker.set_preferred_posture(None)

    def _segment_poses(self, T_a: np.ndarray, T_b: np.ndarray, dt: float):
        """The poses, one per tick, of the controller's automatic segment from T_a to T_b."""
        duration = self.config.controller.segment_duration_s(T_a, T_b)
        for k in range(1, int(duration / dt) + 1):
            yield interpolate_pose(T_a, T_b, minimum_jerk_fraction(k * dt / duration))

    def _flipped_variant(self, best, obj, table, q_seed, p_base_drop, carries=()):
        """The arm solution of ``best`` turned half a turn about its approach (the fingers
        swapped), or None if that variant is not also collision-free, placeable and trackable.

        The controller takes whichever variant is nearer the operator's hand; the two need very
        different wrists (the last joint turns by about pi), so each must be checked on its own.
        """
        T_flip = best.T_base_grasp.copy()
        T_flip[:3, 1:3] *= -1.0
        if p_base_drop is not None and not len(self._placeable(T_flip[None], obj, p_base_drop, q_seed)):
            return None
        flipped = self.selector.select(T_flip[None], q_seed=q_seed, table=table).best
        if flipped is None or not self._trackable(flipped.T_base_grasp, flipped.q, q_seed, carries):
            return None
        return flipped.q

    def _approach_clear(self, T_grasp: np.ndarray, others_base: np.ndarray) -> np.ndarray:
        """Mask of the grasps (K, 4, 4) whose open hand, moved straight from the pre-grasp to the
        grasp as the automatic grasp does, touches none of ``others_base`` (M, 3), the points of
        every other object in the scene (checked at the ends and every 2 cm between).

        Candidates are generated on one object's cloud and checked against it alone; a grasp
        that fits its bottle can still brush the neighbour on the way in and knock it over.
        """
        if not len(T_grasp) or not len(others_base):
            return np.ones(len(T_grasp), dtype=bool)
        offset = self.config.controller.pregrasp_offset_m
        fractions = np.linspace(0.0, 1.0, int(np.ceil(offset / 0.02)) + 1)
        poses = np.repeat(T_grasp[None], len(fractions), axis=0)  # (F, K, 4, 4)
        poses[:, :, :3, 3] -= (offset * (1.0 - fractions))[:, None, None] * T_grasp[None, :, :3, 0]
        poses = poses.reshape(-1, 4, 4)
        hit = self.hand_checker.check(poses, others_base).object_hit.reshape(len(fractions), len(T_grasp))
        return ~hit.any(axis=0)

    def _placeable(self, T_grasp: np.ndarray, obj, p_base_drop: np.ndarray, q_seed: np.ndarray) -> np.ndarray:
        """The grasps whose place poses over every point of ``p_base_drop`` (3,) or (S, 3) the arm
        reaches (batched C++ IK)."""
        keep = np.ones(len(T_grasp), dtype=bool)
        for p_drop in np.atleast_2d(np.asarray(p_base_drop, dtype=float)):
            T_place = T_grasp.copy()
            T_place[:, :3, 3] += p_drop - _object_base(obj)
            keep &= np.asarray(self.selector.chain.ik(T_place, q_seed, seed=0).success, dtype=bool)
        return T_grasp[keep]

    def plan(
        self,
        points_base: np.ndarray,
        colors: np.ndarray | None,
        *,
        p_base_camera: np.ndarray,
        joint_positions: dict[str, float],
        table: TableBox,
        q_seed: np.ndarray,
        p_base_drop: np.ndarray | None = None,
    ) -> Plan:
        """Number the objects of a scene cloud and select a grasp for each.

        ``p_base_drop`` (3,) [m], where the object's base is put down (over the box): when given,
        a grasp only counts if the arm can also hold the object there with that grasp — the
        place pose must be reachable too (post-grasp feasibility, in the spirit of Ghalamzan et
        al., IROS 2017, which the paper cites); otherwise the operator could not place it.
        """
        t0 = time.perf_counter()
        scene = self.compensator.compensate(
            points_base, colors, camera_position_base=p_base_camera, joint_positions=joint_positions
        )
        t1 = time.perf_counter()
        seen = []
        for obj in sorted(scene.objects, key=lambda o: -float(o.cluster.centroid_base[1])):
            width_m = float(np.min(obj.cluster.bbox_max_base[:2] - obj.cluster.bbox_min_base[:2]))
            if not obj.matched and width_m > self.generator.gripper.max_opening:
                log.info(
                    "unmatched cluster at %s is %.2f m wide, wider than the gripper opens (%.3f m): not a target",
                    np.round(obj.cluster.centroid_base, 3),
                    width_m,
                    self.generator.gripper.max_opening,
                )
                continue
            seen.append(obj)
        planned = []
        t_cand = t_sel = 0.0
        for number, obj in enumerate(seen, start=1):
            use_template = self.config.compensate and obj.matched
            cloud = _object_points(obj, self.config.compensate)
            ta = time.perf_counter()
            cands = self.generator.generate(
                cloud,
                p_base_camera=None if use_template else p_base_camera,
                table_top_z=table.top_z,
                seed=number,
            )
            tb = time.perf_counter()
            elevation = np.degrees(np.arcsin(np.clip(np.abs(cands.approach[:, 2]), 0.0, 1.0)))
            reach_dir = _object_base(obj)[:2] - self._p_shoulder[:2]
            reach_dir /= np.linalg.norm(reach_dir)
            horizontal = (
                cands.approach[:, :2]
                / np.maximum(np.linalg.norm(cands.approach[:, :2], axis=1), 1e-9)[:, None]
            )
            azimuth = np.degrees(np.arccos(np.clip(horizontal @ reach_dir, -1.0, 1.0)))
            keep = (elevation <= self.config.max_approach_elevation_deg) & (
                azimuth <= self.config.max_approach_azimuth_deg
            )
            side = cands.T_base_grasp[keep]
            others = [_object_points(o, self.config.compensate) for o in scene.objects if o is not obj]
            clear = self._approach_clear(side, np.concatenate(others) if others else np.empty((0, 3)))
            blocked = int((~clear).sum())
            side = side[clear]
            placeable = side
            if p_base_drop is not None and len(side):
                placeable = self._placeable(side, obj, p_base_drop, q_seed)
            sel = self.selector.select(placeable, q_seed=q_seed, table=table, rank_all=True)
            carries = (
                ()
                if p_base_drop is None
                else [p - _object_base(obj) for p in np.atleast_2d(np.asarray(p_base_drop, dtype=float))]
            )
            best = self._first_trackable(sel.ranked, q_seed, carries)
            sel.counts["not_trackable"] = len(sel.ranked) if best is None else sel.ranked.index(best)
            sel.counts["too_steep"] = len(cands) - len(side) - blocked
            sel.counts["approach_blocked"] = blocked
            sel.counts["cannot_place"] = len(side) - len(placeable)
            name = obj.result.template_name or f"object_{number}"
            if best is None:
                reason = f"no feasible grasp among {len(cands.T_base_grasp)} candidates ({sel.counts})"
                target = GraspTarget(number, name, None, reason)
                log.warning("#%d %s: %s", number, name, reason)
            else:
                q_flipped = self._flipped_variant(best, obj, table, q_seed, p_base_drop, carries)
                target = GraspTarget(
                    number,
                    name,
                    best.T_base_grasp,
                    symmetric_about_approach=q_flipped is not None,
                    q_grasp=best.q,
                    q_grasp_flipped=q_flipped,
                )
                log.info(
                    "#%d %s: C = %.4f from %d candidates%s",
                    number,
                    name,
                    best.C,
                    len(cands.T_base_grasp),
                    "" if q_flipped is not None else " (its half-turn variant is not reachable)",
                )
            t_cand += tb - ta
            t_sel += time.perf_counter() - tb
            planned.append(
                PlannedObject(
                    target,
                    obj.result.T_base_object[:3, 3] if use_template else obj.cluster.centroid_base,
                    obj.result.template_name,
                    len(cands.T_base_grasp),
                    sel.counts,
                    best.C if best else float("nan"),
                )
            )
        times = {
            "compensation": 1e3 * (t1 - t0),
            "candidates": 1e3 * t_cand,
            "selection": 1e3 * t_sel,
            "total": 1e3 * (time.perf_counter() - t0),
        }
        return Plan(planned, times)
