"""The study report's robot-motion summary counts what the run summaries say."""

from pathlib import Path

import pytest

from sharedgrasp.experiments.report import robot_motion
from sharedgrasp.experiments.study import TrialResult


def _trial(key, takeovers, hand_backs=(), disturbances=(), tracking=None):
    summary = {
        "takeovers": list(takeovers),
        "hand_backs": list(hand_backs),
        "disturbances": list(disturbances),
        "reperceptions": [{"outcome": "grasp selected again"}],
        "box_looks": [{"kept": True}, {"kept": False}],
        "collision_guard": {"ticks_changed": 3, "failures": 0},
        "tracking_error": tracking or {},
        "branch_switches": {"outcomes": {"switched": 2, "unreachable": 1}},
        "fell_out_of_box": [{"t_s": 3.0, "object": "bottle_1"}],
        "failed_picks": [{"t_s": 4.0, "object": "bottle_blue", "reason": "fell off the table"}] * 2,
    }
    return TrialResult(key, Path(key), summary, {})


def _takeover(t_s, method, ok, ms, clearance=0.02, motion=1.5, start=None):
    out = {
        "t_s": t_s,
        "method": method,
        "ok": ok,
        "planning_ms": ms,
        "min_clearance_m": clearance,
        "motion_s": motion,
    }
    if start is not None:
        out["start_clearance_m"] = start
    return out


def test_robot_motion_counts_takeovers_hand_backs_and_who_moved_what():
    track = {
        "grasping": {"within_1cm_5deg": 1.0, "position_m": {"p95": 0.001}, "rotation_deg": {"p95": 0.3}},
        "initial": {"within_1cm_5deg": 0.6, "position_m": {"p95": 0.02}, "rotation_deg": {"p95": 40.0},
                    "reachable": 0.9, "followed_within_0p3s": 0.8},
    }  # fmt: skip
    a = _trial("a", [_takeover(1.0, "straight", True, 20), _takeover(5.0, "", False, 600), _takeover(5.0, "rrt_connect", True, 300, 0.012)],
               hand_backs=[{"reason": "abort button"}], disturbances=[{"by": "robot"}, {"by": "operator"}], tracking=track)  # fmt: skip
    b = _trial(
        "b",
        [_takeover(2.0, "", False, 10, None, None)],
        hand_backs=[{"reason": "no collision-free motion to a pre-grasp of x"}],
    )
    r = robot_motion([a, b])
    assert r["takeovers"] == 3 and r["takeovers_solved"] == 2  # the same tick's two attempts are one takeover
    assert (r["plans"], r["plans_ok"], r["straight"], r["rrt_connect"]) == (4, 2, 1, 1)
    assert r["planned_within_500ms"] == pytest.approx(0.75)
    assert r["min_clearance_m"] == pytest.approx(0.012)
    assert r["closer_than_start"] == 0
    assert r["hand_backs"] == {"operator's abort": 1, "no motion to a pre-grasp": 1}
    assert (r["objects_moved_by_robot"], r["objects_moved_by_operator"]) == (1, 1)
    assert r["reperceptions"] == r["reperceptions_regrasped"] == 2
    assert r["box_looks_kept"] == 2  # one of each trial's two looks
    assert r["tracking"]["grasping"]["within_1cm_5deg"] == 1.0
    assert r["tracking"]["grasping"]["followed_within_0p3s"] is None  # a summary without the measure
    assert r["tracking"]["initial"]["followed_within_0p3s"] == pytest.approx(0.8)
    assert r["branch_switches"] == 4
    assert (r["fell_out_of_box"], r["fallen_grasps"]) == (2, 4)
    assert robot_motion([])["takeovers"] == 0


def test_a_motion_counts_as_too_close_only_below_the_clearance_and_its_start():
    """A motion that starts 5.6 mm from the table (the operator left the arm there) and never
    comes nearer is not the robot's doing; one that dips under 1 cm from a clear start, or nearer
    than it started inside the clearance, is; a summary without the start's clearance counts it
    as starting clear."""
    cases = {
        "starts close, no nearer": _takeover(1.0, "rrt_connect", True, 20, 0.0056, start=0.0056),
        "starts close, nearer": _takeover(2.0, "rrt_connect", True, 20, 0.004, start=0.0056),
        "starts clear, dips": _takeover(3.0, "rrt_connect", True, 20, 0.008, start=0.03),
        "keeps the clearance": _takeover(4.0, "straight", True, 20, 0.0101, start=0.03),
        "old summary, dips": _takeover(5.0, "straight", True, 20, 0.008),
        "failed": _takeover(6.0, "", False, 20, None, None),
    }
    for name, t in cases.items():
        r = robot_motion([_trial(name, [t])])
        expected = name in ("starts close, nearer", "starts clear, dips", "old summary, dips")
        assert r["closer_than_start"] == int(expected), name
    assert robot_motion([_trial("all", cases.values())])["closer_than_start"] == 3
    assert (
        robot_motion([_trial("loose", [cases["starts clear, dips"]])], clearance_m=0.005)["closer_than_start"]
        == 0
    )
