"""Paper metrics on hand-built trajectories with hand-computed answers."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sharedgrasp.errors import InputError
from sharedgrasp.experiments.metrics import (
    ViewCamera,
    corrective_submovements,
    grasp_windows,
    hand_positions,
    in_view,
    median_iqr,
    paper_grasp_windows,
    pick_start_times_s,
    positions,
    task_window,
    time_in_states_s,
    trial_metrics,
)
from sharedgrasp.measures import path_length_m
from sharedgrasp.sim.camera import PinholeIntrinsics

# A camera at the origin looking along base +x: optical z = base x, optical x = -base y,
# optical y = -base z. 640 x 480 px, f = 320 px: the image spans |y/x| <= 1.0, |z/x| <= 0.75.
R_BASE_CAMERA = np.column_stack([[0, -1, 0], [0, 0, -1], [1, 0, 0]]).astype(float)
T_BASE_CAMERA = np.eye(4)
T_BASE_CAMERA[:3, :3] = R_BASE_CAMERA
CAMERA = ViewCamera(PinholeIntrinsics.from_focal(640, 480, 320.0), T_BASE_CAMERA, near_m=0.1)


def test_in_view_against_the_pinhole_by_hand():
    p = np.array(
        [
            [1.0, 0.0, 0.0],  # centre
            [1.0, 0.99, 0.0],  # u = 319.5 - 316.8 = 2.7: inside
            [1.0, 1.01, 0.0],  # u = -3.7: left of the image
            [1.0, 0.0, -0.74],  # v = 239.5 + 236.8 = 476.3: inside
            [1.0, 0.0, -0.76],  # v = 482.7: below the image
            [-1.0, 0.0, 0.0],  # behind the camera
            [0.05, 0.0, 0.0],  # closer than near
            [math.nan, 0.0, 0.0],
        ]
    )
    np.testing.assert_array_equal(in_view(p, CAMERA), [True, True, False, True, False, False, False, False])
    with pytest.raises(InputError, match=r"\(N, 3\)"):
        in_view(np.zeros((3, 2)), CAMERA)


def _trajectory(n: int = 11):
    """t = 0..10 s; end-effector out of view (y = 5 m) for t < 2 s, then at x = 1 m; hand on x."""
    t = np.arange(n, dtype=float)
    ee_y = np.where(t < 2, 5.0, 0.0)
    traj = {
        "t_s": t,
        "ee_actual_x_m": np.ones(n),
        "ee_actual_y_m": ee_y,
        "ee_actual_z_m": np.zeros(n),
        "filtered_hand_x_m": 0.1 * t,
        "filtered_hand_y_m": np.zeros(n),
        "filtered_hand_z_m": np.zeros(n),
        "state": np.array(["initial"] * 3 + ["assistance"] * 2 + ["grasping"] * 1 + ["post_grasping"] * 5),
    }
    return traj


def test_grasp_windows_by_hand():
    traj = _trajectory()
    t = traj["t_s"]
    visible = in_view(positions(traj, "ee_actual"), CAMERA)
    windows = grasp_windows(t, [5.0, 9.0], visible)
    assert [(w.t_start_s, w.t_end_s) for w in windows] == [(2.0, 5.0), (5.0, 9.0)]
    assert [w.completion_time_s for w in windows] == [3.0, 4.0]
    p_hand = positions(traj, "filtered_hand")
    assert windows[0].path_m(p_hand) == pytest.approx(0.3)  # hand 0.2 -> 0.5 m
    assert windows[1].path_m(p_hand) == pytest.approx(0.4)
    w = task_window(t, 9.0, visible)
    assert (w.t_start_s, w.completion_time_s, w.path_m(p_hand)) == (2.0, 7.0, pytest.approx(0.7))
    assert task_window(t, 1.0, visible) is None  # placed before ever in view: no window


def test_proxies_and_trial_metrics():
    events = [
        {"source": "operator", "kind": "submovement", "goal": 0},
        {"source": "operator", "kind": "submovement", "goal": 0},
        {"source": "operator", "kind": "submovement", "goal": 0},
        {"source": "operator", "kind": "submovement", "goal": 1},
        {"source": "operator", "kind": "reached", "goal": 1},
        {"source": "controller", "kind": "submovement", "goal": None},
    ]
    assert corrective_submovements(events) == 2
    traj = _trajectory()
    assert time_in_states_s(traj, ("assistance", "grasping"), 0.01) == pytest.approx(0.03)
    summary = {
        "scenario": "single",
        "success": True,
        "objects_total": 3,
        "placements": [{"t_s": 5.0}, {"t_s": 9.0}],
    }
    m = trial_metrics(traj, summary, CAMERA, events, 0.01)  # 11 rows: too short to low-pass
    assert [o["completion_time_s"] for o in m["observations"]] == [3.0, 4.0]
    assert [o["hand_path_m"] for o in m["observations"]] == pytest.approx([0.3, 0.4])
    assert [o["hand_path_kalman_m"] for o in m["observations"]] == pytest.approx([0.3, 0.4])
    assert (m["grasps_placed"], m["grasps_total"], m["t_first_visible_s"]) == (2, 3, 2.0)
    assert m["hand_path_total_m"] == pytest.approx(1.0)
    assert m["time_under_assistance_s"] == pytest.approx(0.03)
    multi = trial_metrics(traj, {**summary, "scenario": "multi", "success": False}, CAMERA, events, 0.01)
    assert multi["observations"] == []  # a failed experiment-2 trial has no completion time


def test_median_iqr_by_hand():
    # numpy linear percentiles of 1..4: q25 = 1.75, q50 = 2.5, q75 = 3.25
    assert median_iqr([4.0, 1.0, 3.0, 2.0, None, math.nan]) == (2.5, 1.5)
    assert all(math.isnan(v) for v in median_iqr([]))


def test_hand_path_removes_tremor_but_keeps_the_reach():
    # 2 s at 100 Hz: a 1 mm, 10 Hz tremor (cosine: the samples hit its peaks), alone and on top of
    # a 0.4 m straight minimum-jerk reach along x; one NaN row (a gap) in the middle.
    t = np.arange(200) * 0.01
    s = t / t[-1]
    tremor = np.column_stack([np.zeros_like(t), 1e-3 * np.cos(2 * np.pi * 10 * t), np.zeros_like(t)])
    # 19 full cycles of 4 mm, and 3.809 mm of the last: 0.0798 m of "path" without any reach.
    assert path_length_m(tremor) == pytest.approx(0.0798, rel=1e-3)

    def as_traj(p):
        return {f"filtered_hand_{a}_m": p[:, k] for k, a in enumerate("xyz")}

    # The 5 Hz zero-phase Butterworth passes 1 / (1 + (10 / 5)^4) = 6 % of the 10 Hz tremor.
    assert path_length_m(hand_positions(as_traj(tremor), 100.0)) < 0.15 * 0.0798
    reach = tremor.copy()
    reach[:, 0] = 0.4 * (10 * s**3 - 15 * s**4 + 6 * s**5)
    assert path_length_m(reach) > 0.41
    gap = reach.copy()
    gap[100] = np.nan
    smooth = hand_positions(as_traj(gap), 100.0)
    assert np.isnan(smooth[100]).all() and np.isfinite(np.delete(smooth, 100, axis=0)).all()
    assert path_length_m(hand_positions(as_traj(reach), 100.0)) == pytest.approx(0.4, rel=0.01)


def test_the_paper_window_starts_each_grasp_at_its_pick_not_at_the_previous_placement():
    traj = _trajectory()
    t = traj["t_s"]
    visible = in_view(positions(traj, "ee_actual"), CAMERA)
    events = [
        {"source": "operator", "kind": "goal_start", "t_s": 0.0},  # pick 1 (out of view until 2 s)
        {"source": "operator", "kind": "select", "t_s": 1.0},
        {"source": "operator", "kind": "goal_start", "t_s": 1.5},  # the grasp goal: not a pick start
        {"source": "operator", "kind": "goal_start", "t_s": 5.5},  # back home after placement 1
        {"source": "operator", "kind": "goal_start", "t_s": 7.0},  # pick 2 starts at home
        {"source": "controller", "kind": "goal_start", "t_s": 7.5},  # not the operator's
        {"source": "operator", "kind": "select", "t_s": 8.0},
        {"source": "operator", "kind": "select", "t_s": 8.5},  # a retried grasp selects again
    ]
    assert pick_start_times_s(events, [5.0, 9.0]) == [0.0, 7.0]
    windows = paper_grasp_windows(t, [5.0, 9.0], [0.0, 7.0], visible)
    assert [(w.t_start_s, w.t_end_s) for w in windows] == [(2.0, 5.0), (7.0, 9.0)]
    summary = {
        "scenario": "single",
        "success": True,
        "objects_total": 2,
        "placements": [{"t_s": 5.0}, {"t_s": 9.0}],
    }
    m = trial_metrics(traj, summary, CAMERA, events, 0.01)
    obs = m["observations"]
    # Grasp 1: the same window; grasp 2: from its pick at 7 s, without the return home.
    assert [o["completion_time_s"] for o in obs] == [3.0, 4.0]
    assert [o["completion_time_paper_s"] for o in obs] == [3.0, 2.0]
    assert [o["hand_path_paper_m"] for o in obs] == pytest.approx([0.3, 0.2])
    assert [o["t_start_paper_s"] for o in obs] == [2.0, 7.0]
    # Experiment 2: one task from the first appearance, the same window.
    multi = trial_metrics(traj, {**summary, "scenario": "multi"}, CAMERA, events, 0.01)["observations"][0]
    assert multi["completion_time_paper_s"] == multi["completion_time_s"] == 7.0
    # Without selections the previous placement stands in for the pick start.
    assert pick_start_times_s([], [5.0, 9.0]) == [-math.inf, 5.0]
    # A pick ended by the experimenter (its bottle fell) between the placements: the placed
    # grasp's window starts at the pick after it.
    failed = [
        *events[:4],
        {"source": "operator", "kind": "goal_start", "t_s": 5.8},  # pick 2 (fails)
        {"source": "operator", "kind": "select", "t_s": 6.0},
        {"source": "operator", "kind": "pick_abandoned", "t_s": 6.5},
        {"source": "operator", "kind": "goal_start", "t_s": 6.6},  # home
        {"source": "operator", "kind": "goal_start", "t_s": 7.0},  # pick 3 starts at home
        {"source": "operator", "kind": "select", "t_s": 8.0},
    ]
    assert pick_start_times_s(failed, [5.0, 9.0]) == [0.0, 7.0]
