"""Accuracy of point-cloud compensation (paper Fig. 4): seeded trials with the paper's three
targets jittered around their positions and fresh Xtion noise each trial, plus any object given
with --object (a catalogue name or an object TOML file; one that no template fits must come out
unmatched). Writes compensation.json (per target: axis_error_deg_median,
orientation_error_deg_median and _max (asymmetric templates), centroid_error_m_median,
identified_fraction, time_ms_median, trials), compensation.png (box plots), config.json and
trials/<trial>/trial.json (one job per trial; a rerun with the same --out and settings keeps the
finished trials) to --out.
"""

from __future__ import annotations

import argparse

from sharedgrasp.cli import add_common_arguments, add_runner_arguments, runner_backend


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_common_arguments(parser, default_out="runs/compensation")
    parser.add_argument("--trials", type=int, default=20, help="trials (default 20)")
    parser.add_argument(
        "--object",
        nargs=3,
        action="append",
        default=[],
        metavar=("NAME_OR_TOML", "X", "Y"),
        help="extra target at (X, Y) [m] in the base frame; repeatable",
    )
    parser.add_argument("--no-paper-targets", action="store_true", help="evaluate only the --object targets")
    parser.add_argument(
        "--library", default=None, help="template library directory (default: the shipped one)"
    )
    parser.add_argument("--config", default=None, help="TOML file with EvalConfig fields")
    add_runner_arguments(parser)


def main(args: argparse.Namespace) -> int:
    import dataclasses
    from pathlib import Path

    from sharedgrasp.config import from_dict, load_toml, to_dict, write_json_atomic
    from sharedgrasp.errors import ConfigError
    from sharedgrasp.experiments.compensate_eval import (
        EvalConfig,
        ExtraTarget,
        plot_box,
        run_eval,
        with_library,
    )

    config = load_toml(EvalConfig, args.config) if args.config else from_dict(EvalConfig, {})
    config = with_library(config, args.library)
    if args.no_paper_targets:
        config = dataclasses.replace(config, paper_targets=False)
    extras = []
    for source, x, y in args.object:
        try:
            extras.append(ExtraTarget(source, (float(x), float(y))))
        except ValueError as exc:
            raise ConfigError(f"--object {source} {x} {y}: X and Y must be numbers [m]") from exc
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    summary = run_eval(
        config, extras, trials=args.trials, seed=args.seed, out=out, backend=runner_backend(args)
    )
    write_json_atomic(out / "compensation.json", summary)
    write_json_atomic(
        out / "config.json",
        {"seed": args.seed, "trials": args.trials, "objects": args.object, **to_dict(config)},
    )
    plot_box(summary, out / "compensation.png")
    for key, target in summary["targets"].items():
        axis, centroid = target["axis_error_deg_median"], target["centroid_error_m_median"]
        turn, turn_max = target["orientation_error_deg_median"], target["orientation_error_deg_max"]
        orientation = "" if turn is None else f"orientation {turn:.2f} deg (max {turn_max:.1f}), "
        print(
            f"{key} ({target['object']}): identified {target['identified_fraction']:.2f}, "
            f"axis {'-' if axis is None else f'{axis:.2f} deg'}, {orientation}"
            f"centroid {'-' if centroid is None else f'{centroid * 1000:.1f} mm'}, time {target['time_ms_median']:.1f} ms"
        )
    print("confusion (object: template counts):")
    for name, row in summary["confusion"].items():
        print(f"  {name}: " + ", ".join(f"{t} {n}" for t, n in row.items()))
    for job_id, error in summary["failed"].items():
        print(f"  {job_id} failed: {error}")
    print(f"results in {out}")
    return 0 if not summary["failed"] else 3
