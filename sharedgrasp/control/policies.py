"""Arbitration policies: how much authority the operator keeps, and how commands are blended.

A policy maps the distance between the operator's mapped hand and the pre-grasp to an authority
``alpha`` (1 = operator only, 0 = robot only) and blends the two poses. Three are shipped:

- :class:`SigmoidSlerpPolicy`, the paper's: logistic authority (eq. 11, corrected) with linear
  position blending (eq. 12) and SLERP orientation blending (eq. 13);
- :class:`DirectPolicy`: no assistance (the HMD and LCD conditions);
- :class:`FixedAlphaPolicy`: a constant blend inside the assistance radius (a common baseline,
  e.g. Dragan & Srinivasa, IJRR 2013, discuss fixed-ratio blending).

Add your own by implementing :class:`ArbitrationPolicy`; register it in :data:`POLICIES`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from sharedgrasp.errors import ConfigError
from sharedgrasp.geometry import make_pose, slerp_rotation, slerp_rotation_nearest

ASSIST_RADIUS_M = 0.3  # d in eq. 11: assistance starts within 0.3 m of the pre-grasp (paper III.C)


@runtime_checkable
class ArbitrationPolicy(Protocol):
    """The contract of an arbitration policy."""

    name: str
    assists: bool  # False: the controller never blends nor grasps automatically

    def authority(self, distance_m: float) -> float:
        """Operator authority alpha in [0, 1] at hand-to-pre-grasp distance ``distance_m``."""
        ...

    def blend(
        self, T_base_hand: np.ndarray, T_base_pregrasp: np.ndarray, alpha: float, T_base_previous=None
    ) -> np.ndarray:
        """Commanded end-effector pose from the operator's and the robot's poses;
        ``T_base_previous`` is the previous tick's command (None on the first), for a blend that
        must stay continuous."""
        ...


def blend_sigmoid_slerp(
    T_base_hand: np.ndarray, T_base_goal: np.ndarray, alpha: float, T_base_previous=None
) -> np.ndarray:
    """eq. (12) p_e = (1 - alpha) p_g + alpha p_h;  eq. (13) R_e = SLERP(R_h, R_g, 1 - alpha).

    SLERP takes the short way from the hand's orientation to the goal's, which flips side as the
    hand turns through the orientation opposite the goal's: recomputed each tick, the command
    would jump there (measured: 2.5-3.1 rad in one tick, in 6 of the 40 SC trials of the
    default study, the arm then 140-150 degrees off its command for over a second). Given the
    previous command, the blend keeps to the side it was on (``slerp_rotation_nearest``).
    """
    p = (1.0 - alpha) * T_base_goal[:3, 3] + alpha * T_base_hand[:3, 3]
    R_h, R_g, s = T_base_hand[:3, :3], T_base_goal[:3, :3], 1.0 - alpha
    if T_base_previous is None:
        R = slerp_rotation(R_h, R_g, s)
    else:
        R = slerp_rotation_nearest(R_h, R_g, s, np.asarray(T_base_previous)[:3, :3])
    return make_pose(R, p)


@dataclass(frozen=True)
class SigmoidSlerpPolicy:
    """The paper's policy (section III.C), with eq. 11 corrected.

    eq. (11) is printed as 1/(1 - exp(-sigma (a - 0.5))), which has a pole at a = 0.5. We use the
    logistic s(a) = 1/(1 + exp(-sigma (a - 0.5))), a = clip(D / d, 0, 1), and rescale it so that
    alpha(0) = 0 and alpha(d) = 1 exactly: alpha = (s(a) - s(0)) / (s(1) - s(0)). Without the
    rescaling, alpha jumps by s(0) = 0.7 % at D = d for sigma = 10, and the operator keeps that
    share of authority at the target; with it alpha is continuous everywhere and goes to 0 at the
    target, as the text requires.
    """

    sigma: float = 10.0  # steepness of the logistic (the paper gives no value)
    radius_m: float = ASSIST_RADIUS_M
    name: str = "sigmoid"
    assists: bool = True

    def __post_init__(self) -> None:
        if not (self.sigma > 0 and math.isfinite(self.sigma)):
            raise ConfigError(f"sigma must be a positive number, got {self.sigma}")
        if not (self.radius_m > 0 and math.isfinite(self.radius_m)):
            raise ConfigError(f"radius_m must be a positive number of metres, got {self.radius_m}")

    def _logistic(self, a: float) -> float:
        return 1.0 / (1.0 + math.exp(-self.sigma * (a - 0.5)))

    def authority(self, distance_m: float) -> float:
        if not math.isfinite(distance_m) or distance_m >= self.radius_m:
            return 1.0
        a = max(distance_m, 0.0) / self.radius_m  # a(t) = |P_h - P_g| / d
        s0, s1 = self._logistic(0.0), self._logistic(1.0)
        return min(max((self._logistic(a) - s0) / (s1 - s0), 0.0), 1.0)  # eq. (11), corrected

    def blend(
        self, T_base_hand: np.ndarray, T_base_pregrasp: np.ndarray, alpha: float, T_base_previous=None
    ) -> np.ndarray:
        return blend_sigmoid_slerp(T_base_hand, T_base_pregrasp, alpha, T_base_previous)


@dataclass(frozen=True)
class DirectPolicy:
    """Direct teleoperation: the operator always has full authority and there is no auto-grasp."""

    name: str = "direct"
    assists: bool = False

    def authority(self, distance_m: float) -> float:
        return 1.0

    def blend(
        self, T_base_hand: np.ndarray, T_base_pregrasp: np.ndarray, alpha: float, T_base_previous=None
    ) -> np.ndarray:
        return T_base_hand.copy()


@dataclass(frozen=True)
class FixedAlphaPolicy:
    """A constant authority ``alpha`` within ``radius_m`` of the pre-grasp, 1 outside.

    The authority is discontinuous at the radius by design (a baseline, not the paper's method).
    """

    alpha: float = 0.5
    radius_m: float = ASSIST_RADIUS_M
    name: str = "fixed"
    assists: bool = True

    def __post_init__(self) -> None:
        if not 0.0 <= self.alpha <= 1.0:
            raise ConfigError(f"fixed alpha must be in [0, 1], got {self.alpha}")

    def authority(self, distance_m: float) -> float:
        return self.alpha if math.isfinite(distance_m) and distance_m < self.radius_m else 1.0

    def blend(
        self, T_base_hand: np.ndarray, T_base_pregrasp: np.ndarray, alpha: float, T_base_previous=None
    ) -> np.ndarray:
        return blend_sigmoid_slerp(T_base_hand, T_base_pregrasp, alpha, T_base_previous)


POLICIES = {"sigmoid": SigmoidSlerpPolicy, "direct": DirectPolicy, "fixed": FixedAlphaPolicy}


def make_policy(name: str, **params: float) -> ArbitrationPolicy:
    """Build a policy by name; unknown names list the valid ones."""
    try:
        cls = POLICIES[name]
    except KeyError:
        raise ConfigError(f"unknown arbitration policy {name!r}; valid: {sorted(POLICIES)}") from None
    return cls(**params)
