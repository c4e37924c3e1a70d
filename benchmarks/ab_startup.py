"""Session start-up, old against new in one run: the default scene's perception and grasp
selection, and the re-selection of one object, timed in alternating subprocesses of two source
trees (e.g. a checkout of an earlier commit with its extension built, and this one).

Run: python benchmarks/ab_startup.py --old /path/to/old/checkout [--rounds 5] [--seed 0]

Both trees plan the same captured inputs (the default run's Xtion frame at ``--seed``); each
subprocess plans once to warm up, then times ``--repeats`` plans and re-selections and reports
its medians. Rounds alternate old and new so that both see the same load on a shared machine;
the ratios of the medians over all rounds are the figures to quote, never one tree's absolute
times. The plans of the two trees are compared too (every target's grasp, joint solutions and
counts), and a difference is reported.
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parents[1]

# Run inside each tree: capture (once), then time plan and replan_object; print JSON.
CHILD = r"""
import json, pickle, sys, time
import numpy as np
from sharedgrasp.kinematics.model import ArmModel
from sharedgrasp.planning import GraspPlanner

inputs, repeats, out_path = sys.argv[1], int(sys.argv[2]), sys.argv[3]
c = pickle.load(open(inputs, "rb"))
planner = GraspPlanner(ArmModel(), c["config"])
plan = planner.plan(c["points"], c["colors"], **c["kwargs"])
kwargs = dict(c["kwargs"])
fixtures = kwargs.pop("fixtures")
middle = plan.objects[1]
others = [o.obstacle for o in plan.objects if o.obstacle is not None]

def reselect():
    return planner.replan_object(
        c["points"], c["colors"], number=middle.target.number,
        p_base_near=np.asarray(middle.p_base_object), obstacles=[*fixtures, *others], **kwargs,
    )

plan_s, reselect_s, split = [], [], []
for _ in range(repeats):
    t = time.perf_counter()
    plan = planner.plan(c["points"], c["colors"], **c["kwargs"])
    plan_s.append(time.perf_counter() - t)
    split.append(plan.time_ms)
    t = time.perf_counter()
    again = reselect()
    reselect_s.append(time.perf_counter() - t)

def target(o):
    t = o.target
    arrays = [t.T_base_grasp, t.q_grasp, t.q_pregrasp, t.q_grasp_flipped, t.q_pregrasp_flipped]
    arrays += [a for f in t.fallbacks for a in (f.T_base_grasp, f.q_pregrasp)]
    return [o.counts, repr(o.C), [None if a is None else np.asarray(a).tobytes().hex() for a in arrays]]

pickle.dump({"plan_s": plan_s, "reselect_s": reselect_s, "split_ms": split,
             "plan": [target(o) for o in plan.objects], "reselect": target(again)}, open(out_path, "wb"))
"""

CAPTURE = r"""
import pickle, sys
from sharedgrasp.config import from_dict
from sharedgrasp.pipeline import RunConfig, Session
from sharedgrasp.planning import GraspPlanner

captured, original = {}, GraspPlanner.plan

def plan(self, points_base, colors, **kwargs):
    captured.update(points=points_base, colors=colors, kwargs=kwargs, config=self.config)
    return original(self, points_base, colors, **kwargs)

GraspPlanner.plan = plan
Session(from_dict(RunConfig, {}), seed=int(sys.argv[1]))
pickle.dump(captured, open(sys.argv[2], "wb"))
"""


def _run(tree: Path, code: str, *args: str) -> None:
    env = {**os.environ, "PYTHONPATH": str(tree)}
    subprocess.run([sys.executable, "-c", code, *args], cwd=tree, env=env, check=True,
                   stdout=subprocess.DEVNULL)  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--old", type=Path, required=True, help="the other source tree (extension built)")
    parser.add_argument("--new", type=Path, default=HERE, help="default: this tree")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    trees = {"old": args.old.resolve(), "new": args.new.resolve()}
    with tempfile.TemporaryDirectory() as tmp:
        inputs = str(Path(tmp) / "inputs.pkl")
        _run(trees["new"], CAPTURE, str(args.seed), inputs)
        results = {name: [] for name in trees}
        for r in range(args.rounds):
            for name in ("old", "new") if r % 2 == 0 else ("new", "old"):
                out = str(Path(tmp) / f"{name}{r}.pkl")
                _run(trees[name], CHILD, inputs, str(args.repeats), out)
                with open(out, "rb") as f:
                    results[name].append(pickle.load(f))
    report = {}
    for what in ("plan_s", "reselect_s"):
        medians = {n: statistics.median(x for res in results[n] for x in res[what]) for n in trees}
        report[what] = {**{n: round(1e3 * m, 1) for n, m in medians.items()},
                        "old_over_new": round(medians["old"] / medians["new"], 2)}  # fmt: skip
    for part in ("compensation", "candidates", "selection"):
        medians = {
            n: statistics.median(s[part] for res in results[n] for s in res["split_ms"]) for n in trees
        }
        report[f"plan_{part}_ms"] = {**{n: round(m, 1) for n, m in medians.items()},
                                     "old_over_new": round(medians["old"] / medians["new"], 2)}  # fmt: skip
    same = all(
        res["plan"] == results["old"][0]["plan"] and res["reselect"] == results["old"][0]["reselect"]
        for n in trees
        for res in results[n]
    )
    report["same_plans"] = same
    print(json.dumps(report, indent=1))
    if not same:
        sys.exit("the two trees planned different grasps")


if __name__ == "__main__":
    main()
