"""Kill and resume every long command at seeded random points; check that nothing is lost.

    python benchmarks/kill_resume.py --kills 20 --seed 0 --out runs/kills [--commands heatmap,...]

For each command (a small configuration of it: see :data:`COMMANDS`) the harness starts it,
sends SIGKILL or SIGINT (seeded choice) after a seeded random delay, and checks the output
directory after every kill:

- every file under its final name is complete (JSON parses, arrays load, the session reads, the
  images and the video decode): no half-written file is ever visible as finished;
- every finished job directory seen after an earlier kill is still there with the same files,
  sizes and modification times (nothing finished is lost, nothing is recomputed).

Then the next invocation (the command's own resume: ``--resume`` for the heat map, the job
runner's skipping of finished jobs for the others; ``run --record`` starts clean) runs to the
end, and the final outputs must be complete. ``<out>/kills.json`` holds the counts per command.
One process at a time.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class Command:
    argv: tuple[str, ...]  # after ``python -m sharedgrasp``, without --out
    jobs: str | None  # the folder of finished job directories, relative to --out
    finals: tuple[str, ...]  # files the finished command has written, relative to --out
    resume: tuple[str, ...] = ()  # extra arguments of a resuming invocation
    clean_start: bool = False  # the command starts over in a fresh directory (no resume)
    extra_env: dict = field(default_factory=dict)


COMMANDS = {
    "build-templates": Command(
        ("build-templates", "--objects", "bottle_blue", "bottle_red"),
        None,
        ("manifest.json", "bottle_blue.npy", "bottle_red.npy"),
    ),
    "heatmap": Command(
        ("heatmap", "--step", "0.1", "--restarts", "2", "--workers", "1", "--no-progress"),
        "chunks",
        ("heatmap.json", "heatmap_values.npz", "fig6_heatmap.png"),
        resume=("--resume",),
    ),
    "compensate-eval": Command(
        ("compensate-eval", "--trials", "3", "--workers", "1"),
        "trials",
        ("compensation.json", "compensation.png"),
    ),
    "study": Command(
        (
            "study",
            "--subjects",
            "2",
            "--experiments",
            "1",
            "--conditions",
            "sc",
            "--repetitions",
            "1",
            "--max-duration",
            "15",
            "--workers",
            "1",
        ),
        "trials",
        (),
    ),
    "run-record": Command(
        ("run", "--record", "--max-duration", "4", "--record-fps", "5"),
        None,
        ("summary.json", "trajectory.csv", "view.mp4", "motion_curves.png"),
        clean_start=True,
    ),
}


MAX_INVOCATIONS_PER_KILL = 5


def check_file(path: Path) -> str | None:
    """Why ``path`` is not a complete file of its kind, or None."""
    suffix = path.suffix
    try:
        if suffix == ".json":
            json.loads(path.read_text())
        elif suffix == ".npz":
            with np.load(path, allow_pickle=False) as z:
                for k in z.files:
                    z[k]
        elif suffix == ".npy":
            np.load(path, allow_pickle=False)
        elif suffix == ".csv":
            with path.open() as f:
                rows = list(csv.reader(f))
            if not rows or any(len(r) != len(rows[0]) for r in rows):
                return "ragged or empty CSV"
        elif suffix == ".mcap":
            from sharedgrasp.sessions import read_session

            read_session(path)
        elif suffix == ".png":
            import cv2

            if cv2.imread(str(path)) is None:
                return "PNG does not decode"
        elif suffix == ".mp4":
            import cv2

            cap = cv2.VideoCapture(str(path))
            ok, _ = cap.read()
            cap.release()
            if not ok:
                return "MP4 does not decode"
    except Exception as exc:
        return f"{type(exc).__name__}: {exc}"[:300]
    return None


def visible_files(out: Path) -> list[Path]:
    """Files under their final names (temporaries are hidden: a leading dot on a path part)."""
    return [
        p
        for p in out.rglob("*")
        if p.is_file() and not any(part.startswith(".") for part in p.relative_to(out).parts)
    ]


def job_snapshot(out: Path, jobs: str | None) -> dict[str, dict[str, tuple[int, int]]]:
    if jobs is None or not (out / jobs).is_dir():
        return {}
    snap = {}
    for d in sorted((out / jobs).iterdir()):
        if d.is_dir() and not d.name.startswith("."):
            snap[d.name] = {
                str(f.relative_to(d)): (f.stat().st_size, f.stat().st_mtime_ns)
                for f in d.rglob("*")
                if f.is_file()
            }
    return snap


def start(cmd: Command, out: Path, seed: int, resume: bool) -> subprocess.Popen:
    argv = [sys.executable, "-m", "sharedgrasp", *cmd.argv, "--out", str(out), "--seed", str(seed)]
    if resume:
        argv += list(cmd.resume)
    env = dict(os.environ, **cmd.extra_env)
    # stderr to a file, not a pipe: a chatty command never blocks on a full pipe while it waits
    # for its kill.
    out.parent.mkdir(parents=True, exist_ok=True)
    with open(stderr_path(out), "wb") as log:
        return subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=log, env=env, start_new_session=True)


def stderr_path(out: Path) -> Path:
    return out.parent / f"{out.name}.stderr.log"


def stderr_tail(out: Path, n: int) -> str:
    return stderr_path(out).read_bytes()[-n:].decode(errors="replace")


def exercise(name: str, cmd: Command, kills: int, rng: np.random.Generator, root: Path) -> dict:
    out = root / name
    shutil.rmtree(out, ignore_errors=True)
    seen: dict[str, dict] = {}
    result = {
        "kills": 0, "survived": 0, "lost": 0, "partial_read": 0, "finished_early": 0, "cycles": 0,
        "invocations": 0, "problems": [],
    }  # fmt: skip
    # Invocations until ``kills`` of them were killed: one that ends before its kill has finished
    # the command; once its outputs are checked the folder is cleared and a new cycle begins, so
    # every kill lands in real work (the cap bounds a command too quick for its kill window).
    # The kills land anywhere in the command's own run: their delays are drawn from 5-95 % of the
    # time a clean run takes on this machine (timed once, its outputs checked like any other).
    t0 = time.perf_counter()
    first = start(cmd, out, 0, resume=False)
    first.wait()
    duration_s = time.perf_counter() - t0
    result["clean_run_s"] = round(duration_s, 2)
    bad = [f for f in cmd.finals if not (out / f).is_file()]
    if first.returncode not in (0, 3) or bad:
        result["problems"].append(
            f"clean run: exit {first.returncode}, missing {bad}, stderr {stderr_tail(out, 300)}"
        )
    shutil.rmtree(out, ignore_errors=True)
    k = -1
    while result["kills"] < kills and result["invocations"] < MAX_INVOCATIONS_PER_KILL * kills:
        k += 1
        result["invocations"] += 1
        if cmd.clean_start:
            shutil.rmtree(out, ignore_errors=True)
        proc = start(cmd, out, 0, resume=out.exists())
        delay = float(rng.uniform(0.05, 0.95)) * duration_s
        sig = signal.SIGKILL if rng.random() < 0.5 else signal.SIGINT
        finished = False
        try:
            proc.wait(timeout=delay)
            result["finished_early"] += 1  # it ended before the kill: the command is done
            finished = True
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, sig)
            try:
                proc.wait(timeout=60)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
                result["problems"].append(f"kill {k}: did not stop within 60 s of SIGINT")
            result["kills"] += 1
        ok = True
        for f in visible_files(out):
            why = check_file(f)
            if why is not None:
                ok = False
                result["partial_read"] += 1
                result["problems"].append(f"kill {k} ({sig.name}): {f.relative_to(out)}: {why}")
        snap = job_snapshot(out, cmd.jobs)
        for job, files in seen.items():
            if snap.get(job) != files:
                ok = False
                result["lost"] += 1
                result["problems"].append(f"kill {k} ({sig.name}): finished job {job} lost or rewritten")
        seen.update(snap)
        if finished:
            missing = [f for f in cmd.finals if not (out / f).is_file()]
            if missing or proc.returncode not in (0, 3):
                ok = False
                result["problems"].append(
                    f"invocation {k} finished with exit {proc.returncode}, missing {missing}"
                )
            result["cycles"] += 1
            shutil.rmtree(out, ignore_errors=True)  # a new cycle from nothing
            seen.clear()
        result["survived"] += int(ok)
        what = "finished" if finished else f"killed after {delay:.1f} s with {sig.name}"
        print(f"{name} invocation {k} {what}: jobs {len(snap)}, ok={ok}", flush=True)
    if cmd.clean_start:
        shutil.rmtree(out, ignore_errors=True)
    proc = start(cmd, out, 0, resume=out.exists())
    proc.wait()
    result["final_exit"] = proc.returncode
    missing = [f for f in cmd.finals if not (out / f).is_file()]
    bad = [f"{f.relative_to(out)}: {why}" for f in visible_files(out) if (why := check_file(f))]
    snap = job_snapshot(out, cmd.jobs)
    rewritten = [job for job, files in seen.items() if snap.get(job) != files]
    result["jobs_finished"] = len(snap)
    result["final_ok"] = proc.returncode in (0, 3) and not missing and not bad and not rewritten
    if not result["final_ok"]:
        result["problems"].append(
            f"final run: exit {proc.returncode}, missing {missing}, bad {bad}, rewritten {rewritten}, "
            f"stderr {stderr_tail(out, 500)}"
        )
    result["lost"] += len(rewritten)
    return result


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--kills", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default="runs/kills")
    parser.add_argument("--commands", default=",".join(COMMANDS))
    args = parser.parse_args()
    root = Path(args.out)
    root.mkdir(parents=True, exist_ok=True)
    report_path = root / "kills.json"
    report = json.loads(report_path.read_text()) if report_path.exists() else {"commands": {}}
    for i, name in enumerate(args.commands.split(",")):
        rng = np.random.default_rng([args.seed, i])
        t0 = time.perf_counter()
        r = exercise(name, COMMANDS[name], args.kills, rng, root)
        r["wall_s"] = round(time.perf_counter() - t0, 1)
        r["seed"] = args.seed
        report["commands"][name] = r
        tmp = report_path.with_name(".kills.json.tmp")
        tmp.write_text(json.dumps(report, indent=1) + "\n")
        tmp.replace(report_path)
        print(json.dumps({name: {k: v for k, v in r.items() if k != "problems"}}), flush=True)
        for p in r["problems"][:10]:
            print("  ", p, flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
