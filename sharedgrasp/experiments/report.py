"""The study's report: ``study.json``, the figures and ``report.md`` beside the paper's numbers.

The paper's numbers (section IV, text of Fig. 11 and 13; the figures themselves give no more
values) are :data:`PAPER`. For each experiment, condition and measure the report gives the
median and IQR, the success rate, the omnibus ANOVA and the Holm-corrected Welch comparisons
(:mod:`sharedgrasp.experiments.stats`), and compares the direction and significance of every
effect with the paper's. NASA-TLX results are included where participants' answers exist
(``*.tlx.json`` in a trial's directory, :mod:`sharedgrasp.experiments.tlx`); for simulated
subjects only workload *proxies* are reported, labelled as such.
"""

from __future__ import annotations

import json
import math
from collections import defaultdict
from pathlib import Path

import numpy as np

from sharedgrasp.config import write_json_atomic
from sharedgrasp.experiments.metrics import median_iqr
from sharedgrasp.experiments.stats import OMNIBUS_TEST, PAIRWISE_TEST, one_way_anova, pairwise, stars
from sharedgrasp.experiments.study import EXPERIMENTS, TrialResult, load_trials

MEASURES = {
    "completion_time_s": ("task completion time", "s"),
    "hand_path_m": ("hand linear trajectory", "m"),
}
# What the paper's figures are compared with: each measure over the paper's window (experiment
# 1: from the pick's start at home to the placement, without the return home; see
# sharedgrasp.experiments.metrics). Ours over our window (from the previous placement) is
# reported beside. Observations stored before the paper's window was measured have only ours.
COMPARED = {"completion_time_s": "completion_time_paper_s", "hand_path_m": "hand_path_paper_m"}

# Zhu et al. 2023, section IV. "p" gives the paper's reported significance level per pair
# ("n.s." = not significant); None = not reported.
PAPER: dict[int, dict] = {
    1: {
        "median": {
            "completion_time_s": {"sc": 9.39, "hmd": 10.94, "lcd": 13.56},
            "hand_path_m": {"sc": 0.38, "hmd": 0.49, "lcd": 0.48},
        },
        "iqr": {},
        "p": {
            "completion_time_s": {("sc", "hmd"): "<0.05", ("sc", "lcd"): "<0.001", ("hmd", "lcd"): "<0.01"},
            "hand_path_m": {("sc", "hmd"): "<0.001", ("sc", "lcd"): "<0.001", ("hmd", "lcd"): "n.s."},
        },
    },
    2: {
        "median": {
            "completion_time_s": {"sc": 46.52, "hmd": 57.54},
            "hand_path_m": {"sc": 1.196, "hmd": 1.841},
        },
        "iqr": {"completion_time_s": {"sc": 8.92, "hmd": 19.64}, "hand_path_m": {"sc": 0.420, "hmd": 0.513}},
        "p": {"completion_time_s": {("sc", "hmd"): "<0.01"}, "hand_path_m": {("sc", "hmd"): "<0.001"}},
    },
}

LIMITATIONS = (
    "The simulated operator does not adapt to the assistance (Aronson & Short 2024): it plans its "
    "reaches to its own grasp pose as in direct control and yields only when the robot takes over, "
    "whereas people learn to let the assistance pull them in.",
    "It neither learns nor tires, so condition order and practice have no effect.",
    "Its motor and perception parameters come from laboratory pointing and depth-judgement "
    "studies, not from teleoperation; several ranges were not verified against the sources "
    "(see `sharedgrasp/teleop/operator_params.py` and `docs/operator.md`).",
    "No postural drift or wrist tremor; motor noise is an end-point perturbation of a minimum-jerk "
    "profile rather than noise in the ongoing command.",
    "In the simulated scene the home posture is already inside the ZED Mini's view: timed from the "
    "previous placement, experiment 1's grasps 2-5 would include the return home, which the paper's "
    "subjects made before each grasp; the paper's figures are compared with the paper's window "
    "(from the pick's start at home), ours is reported beside.",
    "Observations are pooled per condition (experiment 1: every grasp of every subject) as in the "
    "paper's box plots; repeated grasps of one subject are not independent.",
)


def _observations(trials: list[TrialResult], measure: str) -> list[float]:
    return [o.get(measure) for t in trials for o in t.metrics["observations"]]


def _compared(trials: list[TrialResult], measure: str) -> list[float]:
    """The observations of ``measure`` compared with the paper: over the paper's window."""
    key = COMPARED[measure]
    return [o[key] if key in o else o.get(measure) for t in trials for o in t.metrics["observations"]]


def _success_rate(trials: list[TrialResult], scenario: str) -> float:
    if not trials:
        return math.nan
    if scenario == "single":
        total = sum(t.metrics["grasps_total"] for t in trials)
        return sum(t.metrics["grasps_placed"] for t in trials) / total if total else math.nan
    return sum(bool(t.metrics["success"]) for t in trials) / len(trials)


def _proxies(trials: list[TrialResult]) -> dict:
    out = {}
    for key in ("hand_path_total_m", "corrective_submovements", "time_under_assistance_s"):
        median, iqr = median_iqr([float(t.metrics[key]) for t in trials])
        out[key] = {"median": median, "iqr": iqr}
    return out


def _tlx(trials: list[TrialResult]) -> dict:
    """Participants' NASA-TLX results stored beside the trials' sessions, per trial and per condition."""
    found = []
    for t in trials:
        for path in sorted(t.directory.glob("*.tlx.json")):
            data = json.loads(path.read_text())
            found.append(
                {
                    "trial": t.key,
                    "condition": t.trial["condition"],
                    "file": str(path),
                    "participant": data.get("participant", ""),
                    "raw": data["raw"],
                    "weighted": data["weighted"],
                    "ratings": data["ratings"],
                }
            )
    per_condition = {}
    for c in sorted({r["condition"] for r in found}):
        rows = [r for r in found if r["condition"] == c]
        per_condition[c] = {
            "n": len(rows),
            "raw_median": median_iqr([r["raw"] for r in rows])[0],
            "weighted_median": median_iqr([r["weighted"] for r in rows])[0],
        }
    return {"per_trial": found, "per_condition": per_condition}


def _comparisons(groups: dict[str, list[float]], number: int) -> dict:
    usable = {c: v for c, v in groups.items() if sum(1 for x in v if x is not None and math.isfinite(x)) >= 2}
    if len(usable) < 2:
        return {
            "anova": None,
            "pairwise": [],
            "note": "fewer than two conditions with two or more observations",
        }
    pairs = [p for p in PAPER[number]["p"]["completion_time_s"] if p[0] in usable and p[1] in usable]
    return {
        "anova": one_way_anova(usable).to_dict(),
        "pairwise": [r.to_dict() for r in pairwise(usable, pairs or None)],
    }


def _hand_back_kind(reason: str) -> str:
    for key, kind in (
        ("no collision-free motion", "no motion to a pre-grasp"),
        ("did not arrive", "did not arrive at the pre-grasp"),
        ("cannot align", "could not align"),
        ("cannot reach", "could not reach the grasp"),
        ("grasp failed", "closed on nothing"),
        ("abort button", "operator's abort"),
        ("pulled away", "operator pulled away"),
        ("lost its grasp", "target moved"),
        ("invalidated", "target moved"),
    ):
        if key in reason:
            return kind
    return "other"


CLEARANCE_SLACK_M = 1e-4  # sampling and rounding: 0.1 mm


def came_closer_than_start(takeover: dict, clearance_m: float) -> bool:
    """Whether a planned motion came nearer to something than ``clearance_m`` [m] and than it
    started: the robot's own doing, not the operator's (a motion starting inside the clearance,
    where the operator left the arm, cannot keep more than it starts with). Summaries written
    before the start's clearance was recorded count a motion as starting clear."""
    d_min, d_start = takeover.get("min_clearance_m"), takeover.get("start_clearance_m")
    if d_min is None or not np.isfinite(d_min):
        return False
    start = d_start if d_start is not None and np.isfinite(d_start) else np.inf
    return d_min < min(clearance_m, start) - CLEARANCE_SLACK_M


def robot_motion(trials: list[TrialResult], clearance_m: float | None = None) -> dict:
    """What the robot did on its own in these trials, from the run summaries: takeovers (planning
    method, time, motion duration, clearance, motions that came closer to something than
    ``clearance_m`` [m] and than they started), hand-backs by cause, objects moved by automatic
    motion or by the operator, fresh looks at moved objects, the collision guard, tracking error.
    ``clearance_m`` defaults to the planner's (``PlannerConfig.clearance_m``)."""
    if clearance_m is None:
        from sharedgrasp.planning import PlannerConfig

        clearance_m = PlannerConfig().clearance_m
    takeovers = [t for tr in trials for t in tr.summary.get("takeovers", [])]
    planned = [t for t in takeovers if t["method"] != "interpolated"]
    ok = [t for t in planned if t["ok"]]
    attempts = {(tr.key, t["t_s"]) for tr in trials for t in tr.summary.get("takeovers", [])}
    solved = {(tr.key, t["t_s"]) for tr in trials for t in tr.summary.get("takeovers", []) if t["ok"]}
    hand_backs: dict[str, int] = defaultdict(int)
    for tr in trials:
        for h in tr.summary.get("hand_backs", []):
            hand_backs[_hand_back_kind(h["reason"])] += 1
    disturbances = [d for tr in trials for d in tr.summary.get("disturbances", [])]
    clearance = [t["min_clearance_m"] for t in ok if t.get("min_clearance_m") is not None]
    plan_ms = [t["planning_ms"] for t in planned]
    tracking = defaultdict(list)
    for tr in trials:
        for state, e in tr.summary.get("tracking_error", {}).items():
            tracking[state].append(e)
    guard = [tr.summary.get("collision_guard") or {} for tr in trials]

    def q(values, p):
        return float(np.percentile(values, p)) if values else None

    return {
        "takeovers": len(attempts),
        "takeovers_solved": len(solved),
        "plans": len(planned),
        "plans_ok": len(ok),
        "straight": sum(t["method"] == "straight" for t in ok),
        "rrt_connect": sum(t["method"] == "rrt_connect" for t in ok),
        "planning_ms_median": q(plan_ms, 50),
        "planning_ms_p99": q(plan_ms, 99),
        "planned_within_500ms": (sum(v <= 500 for v in plan_ms) / len(plan_ms)) if plan_ms else None,
        "motion_s_median": q([t["motion_s"] for t in ok if t.get("motion_s") is not None], 50),
        "min_clearance_m": min(clearance) if clearance else None,
        "closer_than_start": sum(came_closer_than_start(t, clearance_m) for t in ok),
        "hand_backs": dict(hand_backs),
        "objects_moved_by_robot": sum(d["by"] == "robot" for d in disturbances),
        "objects_moved_by_operator": sum(d["by"] == "operator" for d in disturbances),
        "fell_out_of_box": sum(len(tr.summary.get("fell_out_of_box", [])) for tr in trials),
        "fallen_grasps": sum(len(tr.summary.get("failed_picks", [])) for tr in trials),
        "reperceptions": sum(len(tr.summary.get("reperceptions", [])) for tr in trials),
        "box_looks_kept": sum(
            sum(bool(look.get("kept")) for look in tr.summary.get("box_looks", [])) for tr in trials
        ),
        "reperceptions_regrasped": sum(
            r["outcome"] == "grasp selected again"
            for tr in trials
            for r in tr.summary.get("reperceptions", [])
        ),
        "guard_ticks_changed": sum(g.get("ticks_changed", 0) for g in guard),
        "branch_switches": sum(
            (tr.summary.get("branch_switches") or {}).get("outcomes", {}).get("switched", 0) for tr in trials
        ),
        "guard_failures": sum(g.get("failures", 0) for g in guard),
        "tracking": {
            state: {
                "within_1cm_5deg": float(np.mean([e["within_1cm_5deg"] for e in es])),
                "reachable": _mean_of(es, "reachable"),
                "followed_within_0p3s": _mean_of(es, "followed_within_0p3s"),
                "attainable": _mean_of(es, "attainable"),
                "followed_when_attainable": _mean_of(es, "followed_when_attainable"),
                "position_p95_m": float(np.median([e["position_m"]["p95"] for e in es])),
                "rotation_p95_deg": float(np.median([e["rotation_deg"]["p95"] for e in es])),
            }
            for state, es in tracking.items()
        },
    }


def _mean_of(entries: list[dict], key: str) -> float | None:
    """The mean of ``key`` over the entries that have a value for it (None if none has)."""
    values = [e[key] for e in entries if e.get(key) is not None]
    return float(np.mean(values)) if values else None


def summarize_experiment(number: int, trials: list[TrialResult]) -> dict:
    """Per condition medians, IQRs, success rate, n, workload proxies; comparisons per measure."""
    design = EXPERIMENTS[number]
    by_condition: dict[str, list[TrialResult]] = defaultdict(list)
    for t in trials:
        by_condition[t.trial["condition"]].append(t)
    conditions = {}
    for c in design.conditions:
        ts = by_condition.get(c, [])
        entry = {"n_trials": len(ts), "n": len(_observations(ts, "completion_time_s"))}
        for measure in (*MEASURES, "hand_path_kalman_m"):
            median, iqr = median_iqr(_observations(ts, measure))
            entry[f"{measure}_median"], entry[f"{measure}_iqr"] = median, iqr
        for measure, key in COMPARED.items():
            median, iqr = median_iqr(_compared(ts, measure))
            entry[f"{key}_median"], entry[f"{key}_iqr"] = median, iqr
        entry["success_rate"] = _success_rate(ts, design.scenario)
        entry["workload_proxies"] = _proxies(ts) if ts else {}
        conditions[c] = entry
    comparisons = {
        m: _comparisons({c: _compared(by_condition.get(c, []), m) for c in design.conditions}, number)
        for m in MEASURES
    }
    return {
        "scenario": design.scenario,
        "conditions": conditions,
        "comparisons": comparisons,
        "tests": {
            "omnibus": OMNIBUS_TEST,
            "pairwise": PAIRWISE_TEST,
            "effect_size": "Hedges' g; eta squared",
        },
        "tlx": _tlx(trials),
        "robot_motion": {c: robot_motion(by_condition.get(c, [])) for c in design.conditions},
    }


def _figures(out: Path, number: int, summary: dict, trials: list[TrialResult]) -> dict[str, str]:
    from sharedgrasp.experiments.figures import box_plot

    design = EXPERIMENTS[number]
    paper_fig = {1: "Fig. 11", 2: "Fig. 13"}[number]
    files = {}
    for measure, (label, unit) in MEASURES.items():
        groups = {
            c: _compared([t for t in trials if t.trial["condition"] == c], measure) for c in design.conditions
        }
        comps = [(r["a"], r["b"], r["p_value"]) for r in summary["comparisons"][measure]["pairwise"]]
        path = box_plot(
            groups,
            comps,
            out / "figures" / f"exp{number}_{measure}.png",
            ylabel=f"{label} [{unit}]",
            title=f"Experiment {number} ({paper_fig}): {label}",
        )
        files[measure] = str(path.relative_to(out))
    return files


def _representative(trials: list[TrialResult]) -> TrialResult | None:
    """A trial whose completion time is closest to its condition's median: SC first (experiment 2,
    then 1), else HMD, else LCD."""
    for condition in ("sc", "hmd", "lcd"):
        for number in (2, 1):
            pool = [
                t
                for t in trials
                if t.trial["experiment"] == number
                and t.trial["condition"] == condition
                and t.metrics["observations"]
            ]
            if pool:
                times = [np.mean([o["completion_time_s"] for o in t.metrics["observations"]]) for t in pool]
                median = float(np.median(times))
                return pool[int(np.argmin([abs(x - median) for x in times]))]
    return None


def build_report(out: str | Path) -> dict:
    """Aggregate every finished trial under ``out`` into ``study.json``, figures and ``report.md``."""
    from sharedgrasp.experiments.figures import plot_motion_curves
    from sharedgrasp.sessions import read_trajectory_csv

    out = Path(out)
    trials = load_trials(out)
    revisions = sorted({json.dumps(t.summary.get("software"), sort_keys=True) for t in trials})
    report: dict = {
        "n_trials": len(trials),
        "software": [json.loads(r) for r in revisions],
        "experiments": {},
        "figures": {},
    }
    for number in sorted({t.trial["experiment"] for t in trials}):
        ts = [t for t in trials if t.trial["experiment"] == number]
        summary = summarize_experiment(number, ts)
        summary["figures"] = _figures(out, number, summary, ts)
        if summary["tlx"]["per_trial"]:
            from sharedgrasp.experiments.figures import tlx_bars

            by_condition: dict = defaultdict(list)
            for r in summary["tlx"]["per_trial"]:
                by_condition[r["condition"]].append(r["ratings"])
            path = tlx_bars(
                by_condition, out / "figures" / f"exp{number}_tlx.png", title=f"Experiment {number}: NASA-TLX"
            )
            summary["figures"]["tlx"] = str(path.relative_to(out))
        summary["paper"] = _paper_json(number)
        report["experiments"][str(number)] = summary
    rep = _representative(trials)
    if rep is not None:
        path = plot_motion_curves(
            read_trajectory_csv(rep.directory / "trajectory.csv"),
            out / "figures" / "motion_curves.png",
            title=f"Fig. 8 style: trial {rep.key}",
        )
        report["figures"]["motion_curves"] = {"file": str(path.relative_to(out)), "trial": rep.key}
    write_json_atomic(out / "study.json", report)
    text = render_markdown(report, out)
    tmp = out / ".report.md.tmp"
    tmp.write_text(text)
    tmp.replace(out / "report.md")
    return report


def _paper_json(number: int) -> dict:
    paper = PAPER[number]
    return {
        "median": paper["median"],
        "iqr": paper["iqr"],
        "p": {m: {f"{a}_vs_{b}": p for (a, b), p in pairs.items()} for m, pairs in paper["p"].items()},
    }


# --- Markdown --------------------------------------------------------------------------------


def _fmt(value: float | None, digits: int = 2) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "-"
    return f"{value:.{digits}f}"


def _paper_significant(level: str) -> bool:
    return level != "n.s."


def _effect_rows(number: int, summary: dict) -> list[str]:
    rows = []
    paper = PAPER[number]
    for measure, (label, _) in MEASURES.items():
        ours = {(r["a"], r["b"]): r for r in summary["comparisons"][measure]["pairwise"]}
        for (a, b), level in paper["p"][measure].items():
            pm = paper["median"][measure]
            paper_dir = "<" if pm[a] < pm[b] else (">" if pm[a] > pm[b] else "=")
            r = ours.get((a, b))
            ca, cb = summary["conditions"][a], summary["conditions"][b]
            ma, mb = ca[f"{COMPARED[measure]}_median"], cb[f"{COMPARED[measure]}_median"]
            paper_text = f"{paper_dir}, p{level}" if level != "n.s." else f"{paper_dir}, n.s."
            if r is None or not (math.isfinite(ma) and math.isfinite(mb)):
                rows.append(
                    f"| {label} | {a.upper()} vs {b.upper()} | {paper_text} | - | - | - | not tested |"
                )
                continue
            our_dir = "<" if ma < mb else (">" if ma > mb else "=")
            ours_sig = r["p_value"] < 0.05
            same_dir = paper_dir == our_dir
            same_sig = ours_sig == _paper_significant(level)
            verdict = "agrees" if same_dir and same_sig else ("same direction" if same_dir else "differs")
            rows.append(
                f"| {label} | {a.upper()} vs {b.upper()} | {paper_text} | {our_dir}, p = {r['p_value']:.3g} "
                f"({stars(r['p_value'])}) | {r['hedges_g']:.2f} | {r['n_a']}/{r['n_b']} | {verdict} |"
            )
    return rows


def observed_notes(report: dict) -> list[str]:
    """Notes that follow from this study's own data (e.g. SC trials that got no assistance)."""
    notes = []
    if len(report.get("software", [])) > 1:
        notes.append(
            f"The trials were computed by {len(report['software'])} different software revisions (or by "
            "versions that did not record one); conditions may differ by code as well as by condition."
        )
    for number, summary in report["experiments"].items():
        for c, e in summary["conditions"].items():
            w = e.get("workload_proxies") or {}
            if c == "sc" and w and w["time_under_assistance_s"]["median"] == 0.0:
                notes.append(
                    f"Experiment {number}: the median SC trial spent no time under assistance (no feasible "
                    "grasp was planned or the operator never came within the assistance distance; see each "
                    "trial's `summary.json` plan), so SC here measures direct control with the stereo view, "
                    "i.e. HMD, not the paper's shared control."
                )
            if e["n_trials"] and e["success_rate"] < 1.0:
                notes.append(
                    f"Experiment {number}, {c.upper()}: success rate {100 * e['success_rate']:.0f} %; "
                    "unplaced grasps (time limit reached, object dropped or knocked over) have no completion "
                    "time and are left out of the medians, which flatters that condition."
                )
    return notes


def _robot_motion_lines(summary: dict) -> list[str]:
    """The robot's own motions and what moved the objects, per condition."""
    lines = [
        "",
        "Robot motion (takeovers: planned joint motions to a pre-grasp; objects moved: more than 1 cm "
        "or 5 degrees by anything but the grasp carrying them, by whoever had authority):",
        "",
        "| condition | takeovers solved | straight / RRT-Connect | planning median / p99 [ms] "
        "| motion median [s] | min clearance [cm] (motions nearer than 1 cm and than their start) | hand-backs | moved by robot / operator "
        "| fresh looks (regrasped) | box contents modelled | guard: ticks changed | let go over the box, not placed "
        "| grasps ended by a fall |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for c, r in summary.get("robot_motion", {}).items():
        hb = ", ".join(f"{k} {v}" for k, v in sorted(r["hand_backs"].items())) or "none"
        clearance = "-" if r["min_clearance_m"] is None else f"{100 * r['min_clearance_m']:.1f}"
        clearance += f" ({r.get('closer_than_start', '-')})"
        lines.append(
            f"| {c.upper()} | {r['takeovers_solved']} / {r['takeovers']} | {r['straight']} / {r['rrt_connect']} "
            f"| {_fmt(r['planning_ms_median'], 0)} / {_fmt(r['planning_ms_p99'], 0)} | {_fmt(r['motion_s_median'])} "
            f"| {clearance} | {hb} | {r['objects_moved_by_robot']} / {r['objects_moved_by_operator']} "
            f"| {r['reperceptions']} ({r['reperceptions_regrasped']}) | {r.get('box_looks_kept', '-')} "
            f"| {r['guard_ticks_changed']} "
            f"| {r.get('fell_out_of_box', '-')} | {r.get('fallen_grasps', '-')} |"
        )
    lines += [
        "",
        "Tracking, per state: share of ticks with the end-effector within 1 cm and 5 degrees of its",
        "command; in brackets, over the ticks whose command the arm can reach without overlapping",
        "anything the robot knows of (some IK solution collision-free), the share within it or off it",
        "for at most 0.3 s (the arm following where it can), then the same share over the ticks whose",
        "command was also attainable: within 0.3 s of joint travel at the velocity limits from where",
        "the arm was 0.3 s before (a command that is not could be followed that fast by no controller",
        "of this arm); branch switches per condition.",
        "",
    ]
    lines += [
        "| condition | " + " | ".join(STATES) + " | branch switches |",
        "| --- |" + " --- |" * (len(STATES) + 1),
    ]
    for c, r in summary.get("robot_motion", {}).items():
        cells = [_tracking_cell(r["tracking"].get(s)) for s in STATES]
        lines.append(f"| {c.upper()} | " + " | ".join(cells) + f" | {r.get('branch_switches', 0)} |")
    return lines


STATES = ("initial", "assistance", "grasping", "post_grasping")


def _tracking_cell(t: dict | None) -> str:
    if t is None:
        return "-"
    cell = f"{100 * t['within_1cm_5deg']:.0f} %"
    if t.get("followed_within_0p3s") is not None:
        cell += f" ({100 * t['followed_within_0p3s']:.0f} %"
        if t.get("followed_when_attainable") is not None:
            cell += f"; {100 * t['followed_when_attainable']:.0f} %"
        cell += ")"
    return cell


def render_markdown(report: dict, out: Path) -> str:
    """The readable report (Markdown, figures linked relative to ``out``)."""
    lines = [
        "# Simulated user study: Zhu et al. 2023, section IV",
        "",
        f"{report['n_trials']} finished trials in `{out}`. Subjects are simulated operators "
        "(`sharedgrasp/experiments/population.py`); their parameters come from the literature and "
        "were never tuned to the paper's results. Paper values are from the text of section IV.",
        "",
        f"Tests: {OMNIBUS_TEST} across conditions (eta squared), pairwise {PAIRWISE_TEST} (Hedges' g, "
        "positive when the first condition's mean is larger). Medians and IQRs (75th - 25th percentile) "
        "over the pooled observations; completed grasps (experiment 1) or completed trials (experiment 2) "
        "only; success rate = placed/attempted. In experiment 1 a bottle that falls over or off the "
        "table ends its grasp as failed: the operator goes home, the experimenter stands the bottle "
        "back up and the next grasp begins (one fall costs one of the five grasps). The path is that of the Kalman-filtered hand after the "
        "run summary's zero-phase low-pass (`sharedgrasp.measures`); the 'Kalman only' column keeps the "
        "residual tracker noise and tremor, which add length in proportion to the time taken.",
        "",
        "**What is compared with the paper.** The paper times each grasp from the end-effector's first "
        "appearance on the display, with the subject's hand at home, until the object is placed. Our "
        "home posture is already in view, so the paper's window starts when the operator starts the "
        "pick at home (experiment 1, grasps 2-5: after its return home) and ends at the placement. The "
        "paper's figures, the tests and the box plots use that window ('paper's window'); 'from the "
        "previous placement' is our earlier window, which includes the return home.",
    ]
    for number, summary in report["experiments"].items():
        number = int(number)
        paper = PAPER[number]
        fig = {1: "Fig. 11", 2: "Fig. 13"}[number]
        lines += ["", f"## Experiment {number} ({summary['scenario']} scenario; paper {fig})", ""]
        lines += [
            "| condition | time median, paper [s] | time median (IQR), ours, paper's window [s] "
            "| time, ours, from the previous placement [s] | path median, paper [m] "
            "| path median (IQR), ours, paper's window [m] | path, ours, from the previous placement [m] "
            "| path, Kalman only [m] | success | n obs / trials |",
            "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
        ]
        for c, e in summary["conditions"].items():
            pt = paper["median"]["completion_time_s"].get(c)
            pp = paper["median"]["hand_path_m"].get(c)
            it = paper["iqr"].get("completion_time_s", {}).get(c)
            ip = paper["iqr"].get("hand_path_m", {}).get(c)
            pt_text = f"{_fmt(pt)}" + (f" ({_fmt(it)})" if it is not None else "")
            pp_text = f"{_fmt(pp, 3)}" + (f" ({_fmt(ip, 3)})" if ip is not None else "")
            lines.append(
                f"| {c.upper()} | {pt_text} | {_fmt(e['completion_time_paper_s_median'])} "
                f"({_fmt(e['completion_time_paper_s_iqr'])}) | {_fmt(e['completion_time_s_median'])} "
                f"| {pp_text} | {_fmt(e['hand_path_paper_m_median'], 3)} "
                f"({_fmt(e['hand_path_paper_m_iqr'], 3)}) | {_fmt(e['hand_path_m_median'], 3)} "
                f"| {_fmt(e['hand_path_kalman_m_median'], 3)} "
                f"({_fmt(e['hand_path_kalman_m_iqr'], 3)}) | {_fmt(100 * e['success_rate'], 0)} % | "
                f"{e['n']} / {e['n_trials']} |"
            )
        lines += ["", "Omnibus tests:", ""]
        for measure, (label, _) in MEASURES.items():
            anova = summary["comparisons"][measure]["anova"]
            if anova is None:
                lines.append(f"- {label}: not enough data")
            else:
                lines.append(
                    f"- {label}: F({anova['df_between']}, {anova['df_within']}) = {anova['F']:.2f}, "
                    f"p = {anova['p_value']:.3g}, eta^2 = {anova['eta_squared']:.2f}"
                )
        lines += [
            "",
            "| measure | pair | paper | ours (Holm-corrected) | Hedges' g | n | |",
            "| --- | --- | --- | --- | --- | --- | --- |",
            *_effect_rows(number, summary),
            "",
        ]
        for measure, file in summary["figures"].items():
            if measure in MEASURES:
                lines.append(f"![experiment {number}, {MEASURES[measure][0]}]({file})")
        lines += ["", "Workload proxies (simulated subjects; **not NASA-TLX**), median (IQR) per trial:", ""]
        lines += ["| condition | hand path [m] | corrective sub-movements | time under assistance [s] |"]
        lines += ["| --- | --- | --- | --- |"]
        for c, e in summary["conditions"].items():
            w = e["workload_proxies"]
            if not w:
                continue
            cells = [
                f"{_fmt(w[k]['median'], d)} ({_fmt(w[k]['iqr'], d)})"
                for k, d in (
                    ("hand_path_total_m", 2),
                    ("corrective_submovements", 0),
                    ("time_under_assistance_s", 1),
                )
            ]
            lines.append(f"| {c.upper()} | " + " | ".join(cells) + " |")
        lines += _robot_motion_lines(summary)
        if summary["tlx"]["per_trial"]:
            lines += ["", "NASA-TLX (participants' answers, paper Fig. 14):", ""]
            lines += ["| condition | n | raw median | weighted median |", "| --- | --- | --- | --- |"]
            lines += [
                f"| {c.upper()} | {r['n']} | {r['raw_median']:.1f} | {r['weighted_median']:.1f} |"
                for c, r in summary["tlx"]["per_condition"].items()
            ]
            lines += ["", f"![experiment {number}, NASA-TLX]({summary['figures']['tlx']})"]
        else:
            lines += ["", "NASA-TLX (paper Fig. 14): no participant answers recorded for these trials."]
    if "motion_curves" in report["figures"]:
        mc = report["figures"]["motion_curves"]
        lines += ["", "## Motion curves (paper Fig. 8)", "", f"Trial `{mc['trial']}`.", ""]
        lines.append(f"![motion curves]({mc['file']})")
    lines += ["", "## Why results can differ from the paper", ""]
    lines += [f"- {text}" for text in observed_notes(report)]
    lines += [f"- {text}" for text in LIMITATIONS]
    return "\n".join(lines) + "\n"
