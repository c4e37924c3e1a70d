"""How the operator judges what the display shows: the end-effector's pose, a gap under a held
object. Stereo (HMD) and monocular (LCD) differ in the depth error along the line of sight
(:class:`~sharedgrasp.teleop.operator_params.PerceptionParams`)."""

from __future__ import annotations

import math

import numpy as np

from sharedgrasp.geometry import rotvec_matrix
from sharedgrasp.teleop.motor import perpendiculars
from sharedgrasp.teleop.operator_params import Display, PerceptionParams


class DisplayPerception:
    """The operator's judgements through one display, each with a fresh error on every look.

    Parameters
    ----------
    params : PerceptionParams
    display : "stereo" or "mono"
    p_base_view : ndarray, shape (3,)
        The display camera's viewpoint in the base frame [m] (defines the line of sight).
    rng_pose, rng_gap : numpy Generator
        Streams for the pose and the gap judgements.
    """

    def __init__(
        self,
        params: PerceptionParams,
        display: Display,
        p_base_view: np.ndarray,
        *,
        rng_pose: np.random.Generator,
        rng_gap: np.random.Generator,
    ):
        self.params, self.display = params, display
        self.p_base_view = np.asarray(p_base_view, dtype=float).copy()
        self._rng_pose, self._rng_gap = rng_pose, rng_gap

    def _line_of_sight(self, p_base: np.ndarray) -> tuple[np.ndarray, float]:
        """Unit vector from the viewpoint to ``p_base`` and the distance [m]."""
        ray = p_base - self.p_base_view
        dist = float(np.linalg.norm(ray))
        u = ray / dist if dist > 1e-9 else np.array([1.0, 0.0, 0.0])
        return u, dist

    def noise_sd(self, p_base: np.ndarray) -> tuple[float, float]:
        """SD of the judged position [m] (depth and across combined) and orientation [rad]."""
        pp = self.params
        dist = float(np.linalg.norm(p_base - self.p_base_view))
        return math.hypot(pp.depth_sd_m(dist, self.display), pp.across_view_sd_m), math.sqrt(
            3.0
        ) * pp.orientation_sd_rad

    def pose(self, T_seen: np.ndarray, T_base_target: np.ndarray | None = None) -> np.ndarray:
        """The end-effector pose shown, ``T_seen`` (4, 4), as the operator judges it.

        ``T_base_target``: the grasp pose (4, 4) of the object to be grasped at the goal, if any
        (GPD convention: x approach, y closing axis); with the monocular display, once the
        gripper is seen overlapping the object, the depth offset between them is judged from
        occlusion and contact (:meth:`_mono_depth_error_m`) instead of from the absolute depth.
        """
        T = T_seen.copy()
        pp = self.params
        u, dist = self._line_of_sight(T[:3, 3])
        n1, n2 = perpendiculars(u)
        r = self._rng_pose.standard_normal(6)
        bias = pp.stereo_bias_fraction * dist if self.display == "stereo" else 0.0
        depth = bias + pp.depth_sd_m(dist, self.display) * r[0]
        across = pp.across_view_sd_m * (r[1] * n1 + r[2] * n2)
        if self.display == "mono" and T_base_target is not None:
            depth = self._mono_depth_error_m(
                T[:3, 3], np.asarray(T_base_target, dtype=float), u, depth, across
            )
        T[:3, 3] += depth * u + across
        T[:3, :3] = rotvec_matrix(pp.orientation_sd_rad * r[3:]) @ T[:3, :3]
        return T

    def _mono_depth_error_m(
        self, p_ee: np.ndarray, T_target: np.ndarray, u: np.ndarray, depth_error_m: float, across: np.ndarray
    ) -> float:
        """The depth error of a monocular look at a gripper near the object to grasp.

        Seen overlapping the object (within ``mono_overlap_m`` of it across the line of sight),
        the gripper is judged in front of or behind it by occlusion. With the object between
        the fingers (within ``mono_straddle_m`` of the grasp pose along the approach and the
        closing axes) the depth looks right. Otherwise only the side is known, not how far:
        the operator moves by its clearance, ``mono_straddle_m``, towards the object (a
        cautious step that cannot overshoot by more than the clearance). Returns the error to
        add along ``u``.
        """
        pp = self.params
        offset = T_target[:3, 3] - p_ee
        d_true = float(offset @ u)  # the object beyond the gripper when positive
        seen_across = offset - d_true * u - across
        if float(np.linalg.norm(seen_across)) > pp.mono_overlap_m:
            return depth_error_m
        in_grasp = np.abs(T_target[:3, :3].T @ offset)
        if in_grasp[0] <= pp.mono_straddle_m and in_grasp[1] <= pp.mono_straddle_m:
            d_seen = 0.0
        else:
            d_seen = math.copysign(min(pp.mono_straddle_m, abs(d_true)), d_true)
        return d_true - d_seen  # the gripper is seen d_seen short of the object

    def depth_resolution_m(self, p_base_ee: np.ndarray, p_base_target: np.ndarray | None = None) -> float:
        """The smallest depth error the operator can see at ``p_base_ee`` [m]: the monocular
        threshold away from a target; near a target (occlusion and contact resolve the depth)
        and with stereo, 0 (every perceived error counts)."""
        if self.display != "mono":
            return 0.0
        u, dist = self._line_of_sight(p_base_ee)
        if p_base_target is not None:
            offset = np.asarray(p_base_target, dtype=float) - p_base_ee
            if float(np.linalg.norm(offset - (offset @ u) * u)) <= self.params.mono_overlap_m:
                return 0.0
        return self.params.depth_sd_m(dist, self.display)

    def correctable(self, e_pos: np.ndarray, p_base_ee: np.ndarray, resolution_m: float) -> np.ndarray:
        """The part of a perceived position error ``e_pos`` [m] the operator acts on: its depth
        component is dropped when smaller than ``resolution_m``."""
        if resolution_m <= 0.0:
            return e_pos
        u, _ = self._line_of_sight(p_base_ee)
        along = float(e_pos @ u)
        return e_pos - along * u if abs(along) <= resolution_m else e_pos

    def gap_m(self, p_base_ee: np.ndarray, gap_m: float) -> float:
        """A vertical gap ``gap_m`` [m] seen beside the end-effector at ``p_base_ee``, as judged.

        The gap's two ends (an object's bottom and the surface under it) are at nearly the same
        depth: the gap is seen as an image length (the across-view precision, over the part of
        the vertical across the line of sight) and as a depth difference (the depth precision,
        over the part along it), combined by inverse-variance weighting (Landy et al. 1995).
        """
        pp = self.params
        u, dist = self._line_of_sight(p_base_ee)
        u_z2 = float(u[2]) ** 2
        sd_depth = pp.depth_sd_m(dist, self.display)
        information = 0.0
        for sd, share in ((pp.across_view_sd_m, 1.0 - u_z2), (sd_depth, u_z2)):
            if share > 0.0:
                information = math.inf if sd == 0.0 else information + share / sd**2
        sd_gap = (
            0.0 if math.isinf(information) else (1.0 / math.sqrt(information) if information > 0 else 0.0)
        )
        return gap_m + sd_gap * float(self._rng_gap.standard_normal())
