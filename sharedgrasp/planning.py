"""Perception to grasp targets, once per scene: Xtion cloud -> Algorithm 1 -> candidates -> eq. 8-10.

The step the shared controller needs before it can assist: every object seen by the head's
depth camera gets a number (left to right as the operator sees them: decreasing base-frame y)
and, if any, its best feasible grasp. With ``compensate=False`` the grasps come from the raw,
single-view clouds (the paper's "without compensation" baseline, Fig. 3a).

The per-candidate checks run in the C++ kernels in batches (hand search and cell checks, IK and
search over OpenMP threads; the per-tick rollouts in rank order until enough grasps are found).
The default scene's plan took 1130 ms against 1529 ms at 449a426 on the shared 2-core machine
under load, with the same grasps: ``python benchmarks/ab_startup.py --old <checkout>``
(``docs/assistance.md``, "How long the selection takes").
"""

from __future__ import annotations

import logging
import time
from dataclasses import dataclass, field

import numpy as np
import pinocchio as pin

from sharedgrasp.control.shared_control import ControllerConfig
from sharedgrasp.geometry import interpolate_pose, translate_along_approach
from sharedgrasp.grasping.candidates import CandidateConfig, GraspCandidateGenerator
from sharedgrasp.grasping.collision import HandCollisionChecker, TableBox
from sharedgrasp.grasping.gripper import load_gripper
from sharedgrasp.grasping.selection import GraspSelector, SelectionConfig
from sharedgrasp.kinematics.ik import IkConfig, NullSpaceIK
from sharedgrasp.kinematics.model import ArmModel
from sharedgrasp.messages import GraspOption, GraspTarget, flip_about_approach
from sharedgrasp.motion.world import CollisionWorld, Obstacle, cylinder_from_points
from sharedgrasp.perception.compensation import CompensationConfig, PointCloudCompensator
from sharedgrasp.perception.library import TemplateLibrary
from sharedgrasp.profiles import minimum_jerk, minimum_jerk_fraction

log = logging.getLogger(__name__)

# A pre-grasp configuration further than this from its grasp's, in any joint, is on another
# branch of the self-motion: the straight way in (12 cm) would swing the arm round [rad].
BRANCH_JUMP_RAD = 0.6
# Ranked grasps whose pre-grasp configurations are solved in one IK call: the first few ranks
# usually give the grasp and its fallbacks, and the rest are never looked at.
PREGRASP_BATCH = 8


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
    # around to reach it). The search and the planner's batched IK run on every core (threads=0):
    # the candidates are solved independently, so the result is the same.
    selection: SelectionConfig = field(default_factory=lambda: SelectionConfig(restarts=0, threads=0))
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
    # The next-best grasps kept per object (each checked like the best), tried at takeover when
    # no collision-free joint motion reaches the best one.
    fallbacks: int = 2
    # Minimum distance of the arm's automatic motions to everything but the target [m].
    clearance_m: float = 0.01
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
    obstacle: Obstacle | None = None  # the object as the collision world holds it


@dataclass(frozen=True)
class Plan:
    objects: list[PlannedObject]
    time_ms: dict[str, float]
    fixtures: tuple[Obstacle, ...] = ()  # the table and box the world was built with

    @property
    def obstacles(self) -> list[Obstacle]:
        """The collision world's obstacles: the fixtures and every perceived object."""
        return [*self.fixtures, *(o.obstacle for o in self.objects if o.obstacle is not None)]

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


@dataclass(frozen=True)
class _Context:
    """What the selection of every object of one scene shares."""

    scene_objects: list
    p_base_camera: np.ndarray
    table: TableBox
    q_seed: np.ndarray
    p_base_drop: np.ndarray | None
    world: CollisionWorld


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
        self._rejections: dict[str, int] = {}
        self._t_candidates_s = 0.0

    def _trackable_options(self, ranked, carries, world: CollisionWorld, obstacle: str, limit: int = 25):
        """The best-ranked grasps (up to ``1 + fallbacks``) the robot can carry out, each with its
        pre-grasp configuration: ``[(RankedGrasp, q_pregrasp), ...]``, best first; only the first
        ``limit`` ranks whose pre-grasp configuration exists and is collision-free are tried.

        The pre-grasp configurations are solved by the batched C++ IK, each seeded with its grasp's
        configuration (so it lands on the grasp's branch), in batches of ``PREGRASP_BATCH`` in rank
        order as the loop reaches them (without restarts no solve draws a random number: the
        batches change nothing), and checked against the world; the per-tick simulation of the
        way in, the lift and the carries runs only on those that pass, in rank order, until
        enough are found.
        """
        if not ranked:
            return []
        found, tried = [], 0
        for k, grasp in enumerate(ranked):
            if k % PREGRASP_BATCH == 0:
                q_grasp, q_pre, reached = self._pregrasp_batch(ranked[k : k + PREGRASP_BATCH])
            j = k % PREGRASP_BATCH
            if not reached[j] or np.max(np.abs(q_pre[j] - q_grasp[j])) > BRANCH_JUMP_RAD:
                self._reject("pregrasp_ik")
                continue
            if world.in_collision(q_pre[j]):
                self._reject("pregrasp_collision")
                continue
            tried += 1
            if self._way_in_and_lift(q_pre[j], grasp.T_base_grasp, grasp.q, carries, world, obstacle):
                found.append((grasp, q_pre[j].copy()))
                if len(found) > self.config.fallbacks:
                    break
            if tried >= limit:
                break
        return found

    def _pregrasp_batch(self, ranked) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(q_grasp (K, 7), q_pregrasp (K, 7), reached (K,)) of ranked grasps: the pre-grasp pose
        ``pregrasp_offset_m`` back along each approach, solved from its grasp's configuration
        without restarts [rad]."""
        offset = self.config.controller.pregrasp_offset_m
        T_pre = np.stack([translate_along_approach(g.T_base_grasp, -offset) for g in ranked])
        q_grasp = np.stack([g.q for g in ranked])
        ik = self.selector.chain.ik(T_pre, q_grasp, restarts=0, seed=0, threads=self.config.selection.threads)
        return q_grasp, ik.q, np.asarray(ik.success, dtype=bool)

    def _way_in_and_lift(
        self, q_pre: np.ndarray, T_grasp: np.ndarray, q_grasp: np.ndarray, carries, world, obstacle: str
    ) -> bool:
        """Whether from the pre-grasp configuration ``q_pre`` the session's per-tick IK (steered
        towards ``q_grasp`` as in the session) goes in along the automatic grasp's path, settles
        within the controller's reach tolerances, lifts and carries by each of ``carries`` ((3,)
        translations [m] from the grasp to a place pose over the box, with the default posture),
        tracking within them throughout.

        The arm gets to the pre-grasp configuration by a planned joint motion at takeover (the
        configuration itself must keep the clearance to everything, the target included); the
        way in must keep it to everything but the target, and the lift, with the object attached
        to the hand, to everything. On some branches a straight lift at constant orientation
        drives a wrist joint into its limit: the arm falls behind, then catches up with a jerk
        that shakes the bottle out of the fingers; such grasps are not kept.

        Each segment's ticks run in one call of the C++ per-tick IK (:meth:`NullSpaceIK.track`,
        the same step as the session's); the collision checks follow on the commands it
        returns, every fifth tick as the session's guard would see them, in tick order, so the
        first failure and its reason are those of a tick-by-tick simulation.
        """
        c = self.config.controller
        dt = 0.01
        tolerance = (c.reach_tolerance_m, c.reach_tolerance_rad)
        T_lift = T_grasp.copy()
        T_lift[2, 3] += c.lift_height_m
        self.tracker.set_preferred_posture(q_grasp)
        world.disable(obstacle)
        try:
            Q, _ = self.tracker.track(q_pre, self._segment_pose_batch(self.arm.fk(q_pre), T_grasp, dt), dt)
            if any(world.in_collision(q) for q in Q[::5]):
                return self._reject("approach_collision")
            q = Q[-1] if len(Q) else q_pre
            q, reached = self.tracker.settle(q, T_grasp, dt, int(c.reach_timeout_s / dt), tolerance)
            if not reached:
                return self._reject("approach_tracking")
            world.enable_all()
            world.attach(obstacle, q)
            # The held object stands on the table at the start of the lift: it is checked once it
            # is higher than the clearance and a margin.
            z_clear = T_grasp[2, 3] + world.clearance_m + 0.01
            T_up = self._segment_pose_batch(T_grasp, T_lift, dt)
            Q, first_off = self.tracker.track(q, T_up, dt, tolerance=tolerance)
            for k in range(4, len(Q) if first_off < 0 else first_off, 5):
                if T_up[k, 2, 3] > z_clear and world.in_collision(Q[k]):
                    return self._reject("lift_collision")
            if first_off >= 0:
                return self._reject("lift_tracking")
            q = Q[-1] if len(Q) else q
            self.tracker.set_preferred_posture(None)
            for offset in carries:
                T_place = T_grasp.copy()
                T_place[:3, 3] += offset
                _, first_off = self.tracker.track(
                    q, self._segment_pose_batch(T_lift, T_place, dt), dt, tolerance=tolerance
                )
                if first_off >= 0:
                    return self._reject("carry_tracking")
            return True
        finally:
            self.tracker.set_preferred_posture(None)
            world.detach_all()
            world.enable_all()

    def _segment_poses(self, T_a: np.ndarray, T_b: np.ndarray, dt: float):
        """The poses, one per tick, of the controller's automatic segment from T_a to T_b."""
        duration = self.config.controller.segment_duration_s(T_a, T_b)
        for k in range(1, int(duration / dt) + 1):
            yield interpolate_pose(T_a, T_b, minimum_jerk_fraction(k * dt / duration))

    def _segment_pose_batch(self, T_a: np.ndarray, T_b: np.ndarray, dt: float) -> np.ndarray:
        """:meth:`_segment_poses` as one (K, 4, 4) array: the minimum-jerk fractions of every tick,
        the straight line in position and the geodesic ``R_a exp(s log(R_a^T R_b))`` in rotation
        (Rodrigues' formula about the one fixed axis), equal to ``interpolate_pose`` to rounding."""
        duration = self.config.controller.segment_duration_s(T_a, T_b)
        ticks = int(duration / dt)
        s = minimum_jerk(np.arange(1, ticks + 1) * dt / duration)[0]
        out = np.zeros((ticks, 4, 4))
        out[:, 3, 3] = 1.0
        out[:, :3, 3] = (1.0 - s)[:, None] * T_a[:3, 3] + s[:, None] * T_b[:3, 3]
        R_a, R_b = T_a[:3, :3], T_b[:3, :3]
        w = pin.log3(R_a.T @ R_b)
        angle = float(np.linalg.norm(w))
        if angle < 1e-12:
            out[:, :3, :3] = R_a
        else:
            k = w / angle
            K = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
            theta = s * angle
            rot = (
                np.eye(3)[None]
                + np.sin(theta)[:, None, None] * K[None]
                + (1.0 - np.cos(theta))[:, None, None] * (K @ K)[None]
            )
            out[:, :3, :3] = R_a[None] @ rot
        out[s <= 0.0, :3, :3] = R_a
        out[s >= 1.0, :3, :3] = R_b
        return out

    def _reject(self, why: str) -> bool:
        """Count why a grasp was not kept (``Plan`` reports the counts per object)."""
        self._rejections[why] = self._rejections.get(why, 0) + 1
        return False

    def _flipped_variant(self, best, obj, table, q_seed, p_base_drop, carries, world, obstacle):
        """``(q_grasp, q_pregrasp)`` of ``best`` turned half a turn about its approach (the fingers
        swapped), or None if that variant is not also collision-free, placeable and trackable.

        The controller takes whichever variant is nearer the operator's hand; the two need very
        different wrists (the last joint turns by about pi), so each must be checked on its own.
        """
        T_flip = flip_about_approach(best.T_base_grasp)
        if p_base_drop is not None and not len(self._placeable(T_flip[None], obj, p_base_drop, q_seed)):
            return None
        flipped = self.selector.select(T_flip[None], q_seed=q_seed, table=table).best
        if flipped is None:
            return None
        options = self._trackable_options([flipped], carries, world, obstacle)
        return (flipped.q, options[0][1]) if options else None

    def _approach_clear(self, T_grasp: np.ndarray, others_base) -> np.ndarray:
        """Mask of the grasps (K, 4, 4) whose open hand, moved straight from the pre-grasp to the
        grasp as the automatic grasp does, touches none of ``others_base``, the points of every
        other object in the scene: one (M, 3) array, or a list of them, one per object (checked
        at the ends and every 2 cm between).

        Candidates are generated on one object's cloud and checked against it alone; a grasp
        that fits its bottle can still brush the neighbour on the way in and knock it over.

        Each object is checked on its own: its octree's cells are those of the union's that hold
        its points (the cells lie on one grid), so the verdict is the same, and the cells one
        bottle's boxes are compared with are far fewer than those of the whole row. The hand
        checker settles every pose in C++ and asks coal only about hands within its margin of
        touching a cell (:class:`~sharedgrasp.grasping.collision.HandCollisionChecker`).
        """
        clouds = [others_base] if isinstance(others_base, np.ndarray) else list(others_base)
        clouds = [c for c in clouds if len(c)]
        clear = np.ones(len(T_grasp), dtype=bool)
        if not len(T_grasp) or not clouds:
            return clear
        offset = self.config.controller.pregrasp_offset_m
        fractions = np.linspace(0.0, 1.0, int(np.ceil(offset / 0.02)) + 1)
        poses = np.repeat(T_grasp[None], len(fractions), axis=0)  # (F, K, 4, 4)
        poses[:, :, :3, 3] -= (offset * (1.0 - fractions))[:, None, None] * T_grasp[None, :, :3, 0]
        poses = poses.reshape(-1, 4, 4)
        for cloud in clouds:
            hit = self.hand_checker.check(poses, cloud).object_hit.reshape(len(fractions), len(T_grasp))
            clear &= ~hit.any(axis=0)
        return clear

    def _placeable(self, T_grasp: np.ndarray, obj, p_base_drop: np.ndarray, q_seed: np.ndarray) -> np.ndarray:
        """The grasps whose place poses over every point of ``p_base_drop`` (3,) or (S, 3) the arm
        reaches (batched C++ IK).

        Each drop point is solved only for the grasps that reached every earlier one, each with
        its index among all the grasps as its random stream, so the verdicts are those of solving
        every grasp at every point (an unreachable place pose spends the IK's whole budget)."""
        keep = np.ones(len(T_grasp), dtype=bool)
        for p_drop in np.atleast_2d(np.asarray(p_base_drop, dtype=float)):
            left = np.flatnonzero(keep)
            if not len(left):
                break
            T_place = T_grasp[left].copy()
            T_place[:, :3, 3] += p_drop - _object_base(obj)
            ik = self.selector.chain.ik(
                T_place, q_seed, seed=0, threads=self.config.selection.threads, streams=left
            )
            keep[left] = np.asarray(ik.success, dtype=bool)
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
        fixtures: tuple[Obstacle, ...] = (),
    ) -> Plan:
        """Number the objects of a scene cloud and select a grasp for each.

        ``p_base_drop`` (3,) [m], where the object's base is put down (over the box): when given,
        a grasp only counts if the arm can also hold the object there with that grasp — the
        place pose must be reachable too (post-grasp feasibility, in the spirit of Ghalamzan et
        al., IROS 2017, which the paper cites); otherwise the operator could not place it.

        ``fixtures`` are the table and box as collision obstacles; with the perceived objects
        (cylinders fitted to their clouds) they make the collision world the grasps are checked
        in and the robot's motions are planned in (:attr:`Plan.obstacles`).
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
        obstacles = self._object_obstacles(seen)
        world = CollisionWorld(self.arm, [*fixtures, *obstacles], clearance_m=self.config.clearance_m)
        planned = []
        t_cand = t_sel = 0.0
        context = _Context(scene.objects, p_base_camera, table, q_seed, p_base_drop, world)
        for number, obj in enumerate(seen, start=1):
            ta = time.perf_counter()
            planned.append(self._plan_object(number, obj, obstacles[number - 1], context))
            t_cand += self._t_candidates_s
            t_sel += time.perf_counter() - ta - self._t_candidates_s
        times = {
            "compensation": 1e3 * (t1 - t0),
            "candidates": 1e3 * t_cand,
            "selection": 1e3 * t_sel,
            "total": 1e3 * (time.perf_counter() - t0),
        }
        if not any(o.target.feasible for o in planned):
            log.warning(
                "nothing graspable in the scene: %d object(s) seen on the table, %d of them wider than "
                "the gripper opens, none of the rest with a feasible grasp%s", len(scene.objects),
                len(scene.objects) - len(planned),
                "" if not planned else " (" + "; ".join(f"#{o.target.number}: {o.target.reason}" for o in planned) + ")",
            )  # fmt: skip
        return Plan(planned, times, tuple(fixtures))

    def _plan_object(self, number: int, obj, obstacle: Obstacle, ctx: _Context) -> PlannedObject:
        """Candidates and selection for one seen object (its number as shown, its obstacle)."""
        use_template = self.config.compensate and obj.matched
        cloud = _object_points(obj, self.config.compensate)
        ta = time.perf_counter()
        cands = self.generator.generate(
            cloud,
            p_base_camera=None if use_template else ctx.p_base_camera,
            table_top_z=ctx.table.top_z,
            seed=number,
        )
        self._t_candidates_s = time.perf_counter() - ta
        elevation = np.degrees(np.arcsin(np.clip(np.abs(cands.approach[:, 2]), 0.0, 1.0)))
        reach_dir = _object_base(obj)[:2] - self._p_shoulder[:2]
        reach_dir /= np.linalg.norm(reach_dir)
        horizontal = (
            cands.approach[:, :2] / np.maximum(np.linalg.norm(cands.approach[:, :2], axis=1), 1e-9)[:, None]
        )
        azimuth = np.degrees(np.arccos(np.clip(horizontal @ reach_dir, -1.0, 1.0)))
        keep = (elevation <= self.config.max_approach_elevation_deg) & (
            azimuth <= self.config.max_approach_azimuth_deg
        )
        side = cands.T_base_grasp[keep]
        others = [_object_points(o, self.config.compensate) for o in ctx.scene_objects if o is not obj]
        clear = self._approach_clear(side, others)
        blocked = int((~clear).sum())
        side = side[clear]
        placeable = side
        if ctx.p_base_drop is not None and len(side):
            placeable = self._placeable(side, obj, ctx.p_base_drop, ctx.q_seed)
        sel = self.selector.select(placeable, q_seed=ctx.q_seed, table=ctx.table, rank_all=True)
        carries = (
            ()
            if ctx.p_base_drop is None
            else [p - _object_base(obj) for p in np.atleast_2d(np.asarray(ctx.p_base_drop, dtype=float))]
        )
        self._rejections = {}
        options = self._trackable_options(sel.ranked, carries, ctx.world, obstacle.name)
        sel.counts.update({f"not_trackable_{k}": v for k, v in self._rejections.items()})
        best, q_pre = options[0] if options else (None, None)
        sel.counts["not_trackable"] = len(sel.ranked) if best is None else sel.ranked.index(best)
        sel.counts["too_steep"] = len(cands) - len(side) - blocked
        sel.counts["approach_blocked"] = blocked
        sel.counts["cannot_place"] = len(side) - len(placeable)
        name = obj.result.template_name or f"object_{number}"
        if best is None:
            reason = infeasible_reason(len(cands.T_base_grasp), sel.counts)
            target = GraspTarget(number, name, None, reason, obstacle=obstacle.name)
            log.warning("#%d %s: %s", number, name, reason)
        else:
            flipped = self._flipped_variant(
                best, obj, ctx.table, ctx.q_seed, ctx.p_base_drop, carries, ctx.world, obstacle.name
            )
            target = GraspTarget(
                number,
                name,
                best.T_base_grasp,
                symmetric_about_approach=flipped is not None,
                q_grasp=best.q,
                q_grasp_flipped=None if flipped is None else flipped[0],
                q_pregrasp=q_pre,
                q_pregrasp_flipped=None if flipped is None else flipped[1],
                fallbacks=tuple(GraspOption(g.T_base_grasp, g.q, q) for g, q in options[1:]),
                obstacle=obstacle.name,
            )
            log.info(
                "#%d %s: C = %.4f from %d candidates%s",
                number,
                name,
                best.C,
                len(cands.T_base_grasp),
                "" if flipped is not None else " (its half-turn variant is not reachable)",
            )
        return PlannedObject(
            target,
            obj.result.T_base_object[:3, 3] if use_template else obj.cluster.centroid_base,
            obj.result.template_name,
            len(cands.T_base_grasp),
            sel.counts,
            best.C if best else float("nan"),
            obstacle,
        )

    def replan_object(
        self,
        points_base: np.ndarray,
        colors: np.ndarray | None,
        *,
        number: int,
        p_base_near: np.ndarray,
        p_base_camera: np.ndarray,
        joint_positions: dict[str, float],
        table: TableBox,
        q_seed: np.ndarray,
        obstacles: list[Obstacle],
        p_base_drop: np.ndarray | None = None,
        max_distance_m: float = 0.12,
    ) -> PlannedObject | None:
        """Perceive one object again (it moved): compensate a fresh scene cloud, take the object
        standing nearest ``p_base_near`` (within ``max_distance_m`` horizontally), and select its
        grasp with the number it had; the other obstacles are ``obstacles`` (the current world's,
        this object's own left out). None if no object is seen there."""
        scene = self.compensator.compensate(
            points_base, colors, camera_position_base=p_base_camera, joint_positions=joint_positions
        )
        near = np.asarray(p_base_near, dtype=float)[:2]
        found = [o for o in scene.objects if np.linalg.norm(_object_base(o)[:2] - near) <= max_distance_m]
        if not found:
            return None
        obj = min(found, key=lambda o: float(np.linalg.norm(_object_base(o)[:2] - near)))
        name = f"object_{number}"
        obstacle = self._object_obstacles([obj], first=number)[0]
        world = CollisionWorld(
            self.arm,
            [*(o for o in obstacles if o.name != name), obstacle],
            clearance_m=self.config.clearance_m,
        )
        context = _Context(scene.objects, p_base_camera, table, q_seed, p_base_drop, world)
        return self._plan_object(number, obj, obstacle, context)

    def _object_obstacles(self, seen, first: int = 1) -> list[Obstacle]:
        """Each seen object as an upright cylinder bounding its completed cloud (or its scan),
        named ``object_<number>`` with numbers from ``first`` on."""
        out = []
        for number, obj in enumerate(seen, start=first):
            matched = self.config.compensate and obj.matched
            T = obj.result.T_base_object if matched else None
            out.append(
                cylinder_from_points(f"object_{number}", _object_points(obj, self.config.compensate), T)
            )
        return out


def infeasible_reason(n_candidates: int, counts: dict) -> str:
    """Why an object has no feasible grasp, in words: the stage that removed the last
    candidates (the stages in the order they run), then every count."""
    if n_candidates == 0:
        return "no grasp candidates on its cloud (too few points, or none the hand can close on)"
    stages = {  # in the order they run
        "too_steep": "approach too steep or from the far side",
        "approach_blocked": "a neighbour in the way in",
        "cannot_place": "cannot be held over the box",
        "unreachable": "out of the arm's reach",
        "arm_table_collision": "the arm would hit the table",
        "invalid_pose": "invalid pose",
        "not_trackable": "no collision-free way in and lift",
    }
    left, last = n_candidates, "not_trackable"
    for stage in stages:
        left -= int(counts.get(stage, 0))
        if left <= 0:
            last = stage
            break
    detail = ", ".join(f"{k} {v}" for k, v in counts.items() if v)
    return (
        f"no feasible grasp among {n_candidates} candidates, the last removed as: {stages[last]} ({detail})"
    )
