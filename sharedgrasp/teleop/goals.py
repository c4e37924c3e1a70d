"""The operator's task as data: goals (end-effector poses with a gripper action) in order."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np

from sharedgrasp.errors import InputError
from sharedgrasp.geometry import check_pose


@dataclass(frozen=True, eq=False)
class Goal:
    """One step of the task: bring the end-effector to ``T_base_ee`` and then act.

    Attributes
    ----------
    T_base_ee : ndarray, shape (4, 4)
        Desired end-effector pose in the robot base frame.
    gripper : "close", "open" or None
        Trigger action once the goal is reached (pull the trigger to close, release to open).
    dwell_s : float
        Time to hold still after the action [s] (e.g. while the gripper closes).
    tol_pos_m, tol_rot_rad : float
        The perceived error must be inside these for the goal to count as reached.
    select : int or None
        Target number to select on the trackpad before moving (a ``select`` event).
    new_phase : bool
        The goal starts a new task phase: mental preparation instead of a reaction time.
    label : str
        Name for logs.
    target : str
        The object the goal is aimed at ("" for none), e.g. the pre-grasp, grasp and lift of a
        pick: an operator that sees this object has moved before it holds it moves the goal
        with it.
    p_base_target : ndarray, shape (3,), or None
        Where ``target`` stood when the goal was aimed [m] (its pose's origin, base frame).
    """

    T_base_ee: np.ndarray
    gripper: Literal["close", "open"] | None = None
    dwell_s: float = 0.0
    tol_pos_m: float = 0.01
    tol_rot_rad: float = math.radians(5.0)
    select: int | None = None
    new_phase: bool = False
    label: str = ""
    target: str = ""
    p_base_target: np.ndarray | None = None

    def __post_init__(self) -> None:
        T = check_pose(self.T_base_ee, "Goal.T_base_ee").copy()
        T.setflags(write=False)
        object.__setattr__(self, "T_base_ee", T)
        if self.p_base_target is not None:
            p = np.array(self.p_base_target, dtype=float)
            if p.shape != (3,) or not np.isfinite(p).all() or not self.target:
                raise InputError(
                    f"Goal.p_base_target must be a finite position (3,) [m] of a named target, "
                    f"got {self.p_base_target!r} for target {self.target!r}"
                )
            p.setflags(write=False)
            object.__setattr__(self, "p_base_target", p)
        if self.gripper not in (None, "close", "open"):
            raise InputError(f"Goal.gripper must be 'close', 'open' or None, got {self.gripper!r}")
        if not (self.dwell_s >= 0 and self.tol_pos_m > 0 and self.tol_rot_rad > 0):
            raise InputError(
                f"Goal needs dwell_s >= 0 and positive tolerances, got dwell_s={self.dwell_s}, "
                f"tol_pos_m={self.tol_pos_m}, tol_rot_rad={self.tol_rot_rad}"
            )


def pick_and_place_goals(
    T_base_grasp: np.ndarray,
    p_base_box_drop: np.ndarray,
    T_base_home: np.ndarray,
    *,
    pregrasp_offset_m: float = 0.12,
    lift_m: float = 0.15,
    close_dwell_s: float = 1.0,
    open_dwell_s: float = 0.5,
    tol_pos_m: float = 0.01,
    tol_rot_rad: float = math.radians(5.0),
    select: int | None = None,
    target: str = "",
    p_base_target: np.ndarray | None = None,
) -> list[Goal]:
    """The standard pick-and-place task as goals for :class:`SimulatedOperator`.

    Pre-grasp (``pregrasp_offset_m`` back along the grasp's approach axis x, as the paper's
    p_g), grasp and close, lift by ``lift_m`` in base z, carry over the box drop point keeping
    the grasp orientation, open, home.

    Parameters
    ----------
    T_base_grasp : ndarray, shape (4, 4)
        Grasp pose (GPD convention: x approach, y closing axis) in the base frame.
    p_base_box_drop : ndarray, shape (3,)
        Where the grasp frame should be when the gripper opens [m] (above the box).
    T_base_home : ndarray, shape (4, 4)
        Pose to return to.
    target, p_base_target : str and ndarray, shape (3,)
        The object picked and where it stands [m]; the pre-grasp, grasp and lift carry them
        (see :class:`Goal`).
    tol_pos_m : float
        Position tolerance; the default 1 cm keeps a 6 cm bottle inside the 9 cm opening
        (15 mm clearance each side) with a margin.
    """
    T_grasp = check_pose(T_base_grasp, "T_base_grasp")
    T_home = check_pose(T_base_home, "T_base_home")
    p_drop = np.asarray(p_base_box_drop, dtype=float)
    if p_drop.shape != (3,) or not np.all(np.isfinite(p_drop)):
        raise InputError(f"p_base_box_drop must be a finite vector of shape (3,), got {p_drop!r}")
    T_pre = T_grasp.copy()
    T_pre[:3, 3] -= pregrasp_offset_m * T_grasp[:3, 0]
    T_lift = T_grasp.copy()
    T_lift[2, 3] += lift_m
    T_drop = T_grasp.copy()
    T_drop[:3, 3] = p_drop
    tol = {"tol_pos_m": tol_pos_m, "tol_rot_rad": tol_rot_rad}
    aim = {"target": target, "p_base_target": p_base_target}
    return [
        Goal(T_pre, new_phase=True, select=select, label="pre-grasp", **tol, **aim),
        Goal(T_grasp, gripper="close", dwell_s=close_dwell_s, label="grasp", **tol, **aim),
        Goal(T_lift, new_phase=True, label="lift", **tol, **aim),
        Goal(T_drop, gripper="open", dwell_s=open_dwell_s, label="over box", **tol),
        Goal(T_home, new_phase=True, label="home", **tol),
    ]
