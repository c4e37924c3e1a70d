"""The paper's performance measures (section IV), computed from a recorded run.

- **Task completion time** (section IV.A.1): "from the robot end-effector appearing on the HMD
  until the object is placed in the box". The end-effector "appears" at the first control tick at
  which the gripper's grasping frame (``ee_actual``, and any further gripper points given)
  projects inside the ZED Mini's left image with positive depth, using the pinhole camera model of
  :mod:`sharedgrasp.sim.camera` with the ZED Mini's intrinsics and the camera pose
  ``T_base_camera`` at the scene's fixed head angles. Experiment 1 (five grasps in one run): grasp
  ``k`` is timed from the first tick at or after the previous placement (the start, for the first
  grasp) at which the end-effector is in view, to its placement. In our scene the home posture is
  already in view, so grasps 2-5 include the return to the home position; the paper's subjects
  started each grasp from the home position. Experiment 2: from the first appearance to the
  placement of the last object.
- **Linear trajectory** of the hand over the same window: the path length of the
  Kalman-filtered controller position after the zero-phase low-pass of
  :func:`sharedgrasp.measures.hand_path_m` (the run summary's measure; one definition for both).
  Raw tracker positions are not used: their white noise (0.3-1 mm per axis at 90 Hz, Niehorster
  et al. 2017) adds a length that grows with the recording time, not with the hand's motion
  (about 0.5 mm x sqrt(6) per sample, some 0.3 m per minute), and would penalise slow trials
  twice. The Kalman estimate still carries part of that noise and the 8-12 Hz tremor; its
  unsmoothed path is reported beside as ``hand_path_kalman_m`` to show how much.
- **The paper's window** beside ours (``completion_time_paper_s``, ``hand_path_paper_m``):
  the paper's subjects started each grasp from the home position, so its times and paths do
  not include a return home. In experiment 1 grasp ``k`` is also timed from the start of its
  pick at home (the operator's ``goal_start`` of the goal whose selection begins the pick: the
  last ``goal_start`` before the first ``select`` after the previous placement; the first
  tick in view from then on) to its placement; for grasp 1 and for experiment 2 (one task
  from the first appearance) it is the same window as ours. Both are reported; the report
  says which one it compares with the paper (see :mod:`sharedgrasp.experiments.report`).
- **Workload proxies** for simulated subjects (never NASA-TLX): the hand path, the number of
  corrective sub-movements (the operator's own ``submovement`` events beyond the first per goal)
  and the time under assistance (ticks in the ``assistance`` or ``grasping`` state).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from sharedgrasp.errors import InputError
from sharedgrasp.measures import lowpass, path_length_m
from sharedgrasp.sim.camera import PinholeIntrinsics, project_points

ASSISTED_STATES = ("assistance", "grasping")


@dataclass(frozen=True)
class ViewCamera:
    """The operator's view for the "appears in the view" test.

    Attributes
    ----------
    intrinsics : PinholeIntrinsics
        ZED Mini left camera.
    T_base_camera : ndarray, shape (4, 4)
        Pose of ``zed_left_optical_frame`` in the robot base frame (z forward, x right, y down).
    near_m : float
        Points closer than this along the optical axis are not seen [m] (the ZED's minimum depth).
    """

    intrinsics: PinholeIntrinsics
    T_base_camera: np.ndarray
    near_m: float = 0.1

    def to_dict(self) -> dict:
        k = self.intrinsics
        return {
            "intrinsics": {
                "fx": k.fx,
                "fy": k.fy,
                "cx": k.cx,
                "cy": k.cy,
                "width": k.width,
                "height": k.height,
            },
            "T_base_camera": np.asarray(self.T_base_camera).tolist(),
            "near_m": self.near_m,
        }

    @classmethod
    def from_dict(cls, data: dict) -> ViewCamera:
        try:
            k = PinholeIntrinsics(**data["intrinsics"])
            T = np.asarray(data["T_base_camera"], dtype=float)
            near = float(data.get("near_m", 0.1))
        except (KeyError, TypeError) as exc:
            raise InputError(f"camera record needs intrinsics and T_base_camera: {exc}") from None
        if T.shape != (4, 4):
            raise InputError(f"T_base_camera must be (4, 4), got {T.shape}")
        return cls(k, T, near)


def in_view(p_base: np.ndarray, camera: ViewCamera) -> np.ndarray:
    """Whether each point projects inside the image in front of the camera.

    Parameters
    ----------
    p_base : ndarray, shape (N, 3)
        Points in the base frame [m].

    Returns
    -------
    ndarray of bool, shape (N,)
        True inside the image (pixel centres in ``[-0.5, width - 0.5] x [-0.5, height - 0.5]``)
        with depth > ``near_m``. Non-finite points are not in view.
    """
    p = np.asarray(p_base, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3:
        raise InputError(f"points must be (N, 3), got {p.shape}")
    uv, z = project_points(p, camera.intrinsics, camera.T_base_camera)
    k = camera.intrinsics
    with np.errstate(invalid="ignore"):
        inside = (
            (z > camera.near_m)
            & (uv[:, 0] >= -0.5)
            & (uv[:, 0] <= k.width - 0.5)
            & (uv[:, 1] >= -0.5)
            & (uv[:, 1] <= k.height - 0.5)
        )
    return inside & np.isfinite(p).all(axis=1)


def gripper_in_view(
    trajectory: dict, camera: ViewCamera, extra_points: Sequence[np.ndarray] = ()
) -> np.ndarray:
    """Per tick: is the gripper's grasping frame (or any of ``extra_points``, each (N, 3)) in view."""
    visible = in_view(positions(trajectory, "ee_actual"), camera)
    for p in extra_points:
        visible |= in_view(p, camera)
    return visible


def positions(trajectory: dict, prefix: str) -> np.ndarray:
    """The (N, 3) positions [m] of a trajectory pose group (e.g. ``"filtered_hand"``)."""
    return np.column_stack([np.asarray(trajectory[f"{prefix}_{a}_m"], dtype=float) for a in "xyz"])


def hand_positions(trajectory: dict, rate_hz: float) -> np.ndarray:
    """The Kalman-filtered hand (N, 3) [m], low-passed as :func:`sharedgrasp.measures.hand_path_m`
    does (over the finite rows; non-finite rows stay NaN, and the path skips them)."""
    p = positions(trajectory, "filtered_hand")
    finite = np.isfinite(p).all(axis=1)
    out = np.full_like(p, np.nan)
    if finite.any():
        out[finite] = lowpass(p[finite], rate_hz)
    return out


@dataclass(frozen=True)
class Window:
    """One timed task: ticks ``i0`` (end-effector in view, time ``t_start_s``) to ``i1``
    (placement, time ``t_end_s``), both included."""

    i0: int
    i1: int
    t_start_s: float
    t_end_s: float

    @property
    def completion_time_s(self) -> float:
        return self.t_end_s - self.t_start_s

    def path_m(self, p: np.ndarray) -> float:
        """Path length of positions ``p`` (N, 3) [m] over the window."""
        return path_length_m(p[self.i0 : self.i1 + 1])


def _window(t_s: np.ndarray, visible: np.ndarray, t_from: float, t_end: float) -> Window | None:
    """Window from the first visible tick at or after ``t_from`` until ``t_end``, or None."""
    candidates = np.flatnonzero(visible & (t_s >= t_from - 1e-9) & (t_s <= t_end + 1e-9))
    if len(candidates) == 0:
        return None
    i0 = int(candidates[0])
    i1 = int(np.searchsorted(t_s, t_end + 1e-9, side="right")) - 1
    return Window(i0, i1, float(t_s[i0]), float(t_end))


def grasp_windows(t_s: np.ndarray, placement_times_s: Iterable[float], visible: np.ndarray) -> list[Window]:
    """Experiment 1: one window per placement (see the module docstring).

    Parameters
    ----------
    t_s : ndarray, shape (N,)
        Tick times [s].
    placement_times_s : iterable of float
        Time of each placement [s], increasing.
    visible : ndarray of bool, shape (N,)
        :func:`gripper_in_view` per tick.
    """
    t_s = np.asarray(t_s, dtype=float)
    windows, t_prev = [], -math.inf
    for t_place in placement_times_s:
        w = _window(t_s, visible, t_prev, float(t_place))
        if w is not None:
            windows.append(w)
        t_prev = float(t_place)
    return windows


def task_window(t_s: np.ndarray, t_last_placement_s: float, visible: np.ndarray) -> Window | None:
    """Experiment 2: from the first appearance to the last placement."""
    return _window(np.asarray(t_s, dtype=float), visible, -math.inf, t_last_placement_s)


def pick_start_times_s(operator_events: Iterable[dict], placement_times_s: Iterable[float]) -> list[float]:
    """When the operator starts each placed grasp's pick at home [s], one per placement.

    The start of a pick is the operator's ``goal_start`` of the goal whose selection begins
    it: the last ``goal_start`` at or before the first ``select`` after the previous
    placement (a retried grasp selects again; only the first selection counts), or after the
    last pick the experimenter ended since (``pick_abandoned``: its object fell; that failed
    pick is not part of the placed one). Without a ``select`` after a placement, the previous
    placement time stands in.
    """
    events = [e for e in operator_events if e.get("source", "operator") == "operator"]
    starts, t_prev = [], -math.inf
    for t_place in placement_times_s:
        abandoned = [
            float(e["t_s"])
            for e in events
            if e.get("kind") == "pick_abandoned" and t_prev <= float(e["t_s"]) <= t_place
        ]
        t_from = max([t_prev, *abandoned])
        selects = [
            float(e["t_s"])
            for e in events
            if e.get("kind") == "select" and t_from <= float(e["t_s"]) <= t_place
        ]
        if not selects:
            starts.append(t_prev)
        else:
            goal_starts = [
                float(e["t_s"])
                for e in events
                if e.get("kind") == "goal_start" and t_from <= float(e["t_s"]) <= selects[0]
            ]
            starts.append(goal_starts[-1] if goal_starts else selects[0])
        t_prev = float(t_place)
    return starts


def paper_grasp_windows(
    t_s: np.ndarray, placement_times_s: Sequence[float], pick_starts_s: Sequence[float], visible: np.ndarray
) -> list[Window | None]:
    """Experiment 1 in the paper's window: from the first tick in view at or after each pick's
    start (:func:`pick_start_times_s`) to its placement; None where the gripper was never seen."""
    t_s = np.asarray(t_s, dtype=float)
    return [
        _window(t_s, visible, t_from, float(t_place))
        for t_from, t_place in zip(pick_starts_s, placement_times_s, strict=True)
    ]


def corrective_submovements(operator_events: Iterable[dict]) -> int:
    """Sub-movements beyond the first (primary) one of each goal, from the operator's events."""
    per_goal: dict = {}
    for e in operator_events:
        if e.get("source", "operator") == "operator" and e.get("kind") == "submovement":
            per_goal[e.get("goal")] = per_goal.get(e.get("goal"), 0) + 1
    return int(sum(max(0, n - 1) for n in per_goal.values()))


def time_in_states_s(trajectory: dict, states: Sequence[str], dt_s: float) -> float:
    """Time [s] spent in any of ``states`` (ticks x ``dt_s``)."""
    state = np.asarray(trajectory["state"], dtype=object)
    return float(np.isin(state, list(states)).sum() * dt_s)


def trial_metrics(
    trajectory: dict, summary: dict, camera: ViewCamera, events: Iterable[dict], dt_s: float
) -> dict:
    """The measures of one recorded run, as the study stores them (``metrics.json``).

    Returns
    -------
    dict
        ``observations``: list of ``{"completion_time_s", "hand_path_m", "hand_path_kalman_m",
        "t_start_s", "t_end_s", "completion_time_paper_s", "hand_path_paper_m",
        "t_start_paper_s"}`` (the ``_paper`` ones over the paper's window),
        one per placed grasp for the ``single`` scenario, one (if the task was completed) for
        ``multi``; ``grasps_placed``, ``grasps_total``; ``success``; ``t_first_visible_s``
        (None if never); and the workload proxies ``hand_path_total_m``,
        ``corrective_submovements``, ``time_under_assistance_s``.
    """
    events = list(events)
    visible = gripper_in_view(trajectory, camera)
    t_s = np.asarray(trajectory["t_s"], dtype=float)
    first = np.flatnonzero(visible)
    placements = [float(p["t_s"]) for p in summary.get("placements", [])]
    if summary["scenario"] == "single":
        # Ours and the paper's window for each placement (a placement never seen has neither).
        ours = {round(w.t_end_s, 9): w for w in grasp_windows(t_s, placements, visible)}
        theirs = paper_grasp_windows(t_s, placements, pick_start_times_s(events, placements), visible)
        pairs = [
            (ours[round(t, 9)], p) for t, p in zip(placements, theirs, strict=True) if round(t, 9) in ours
        ]
    else:
        w = task_window(t_s, placements[-1], visible) if summary["success"] and placements else None
        pairs = [(w, w)] if w is not None else []
    p_hand = hand_positions(trajectory, 1.0 / dt_s)
    p_kalman = positions(trajectory, "filtered_hand")
    return {
        "observations": [
            {
                "completion_time_s": w.completion_time_s,
                "hand_path_m": w.path_m(p_hand),
                "hand_path_kalman_m": w.path_m(p_kalman),
                "t_start_s": w.t_start_s,
                "t_end_s": w.t_end_s,
                "completion_time_paper_s": None if wp is None else wp.completion_time_s,
                "hand_path_paper_m": None if wp is None else wp.path_m(p_hand),
                "t_start_paper_s": None if wp is None else wp.t_start_s,
            }
            for w, wp in pairs
        ],
        "grasps_placed": len(placements),
        "grasps_total": int(summary["objects_total"]),
        "success": bool(summary["success"]),
        "t_first_visible_s": float(t_s[first[0]]) if len(first) else None,
        "hand_path_total_m": path_length_m(p_hand),
        "corrective_submovements": corrective_submovements(events),
        "time_under_assistance_s": time_in_states_s(trajectory, ASSISTED_STATES, dt_s),
    }


def median_iqr(values: Iterable[float]) -> tuple[float, float]:
    """Median and interquartile range (75th minus 25th percentile, linear interpolation as in
    ``numpy.percentile``); (nan, nan) for no values."""
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    if len(v) == 0:
        return math.nan, math.nan
    q25, q50, q75 = np.percentile(v, [25, 50, 75])
    return float(q50), float(q75 - q25)
