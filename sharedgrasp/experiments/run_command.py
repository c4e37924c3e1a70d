"""Run one teleoperation session in simulation, driven by the simulated operator (headless) or
by a person (--device keyboard, spacemouse or openvr: the condition's view opens in a window).

Writes to --out: summary.json (success, completion_time_s, hand_path_m, objects_placed,
objects_total, seed, per-object times and paths, the states timeline, the authority trace, the
perception and grasp plan), trajectory.csv (one row per control tick), motion_curves.png (Fig. 8:
hand vs end-effector per axis, states shaded), config.json (the effective configuration),
session.mcap (the whole session, for replay and tlx; it opens in Foxglove with the robot in 3-D
when the foxglove extra is installed) and, with --record, view.mp4: the operator's view of the
run's condition (HMD stereo or LCD mono).
"""

from __future__ import annotations

import argparse
import logging

from sharedgrasp.cli import add_common_arguments
from sharedgrasp.experiments.device_choice import DEVICES


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_common_arguments(parser, default_out="runs/run")
    parser.add_argument("--scenario", choices=["single", "multi"], default=None, help="experiment 1 or 2")
    parser.add_argument(
        "--scene",
        default=None,
        metavar="FILE",
        help="scene TOML file (or scene name) replacing the scenario's; its task order (default: scene order)",
    )
    parser.add_argument("--condition", choices=["sc", "hmd", "lcd"], default=None, help="paper condition")
    parser.add_argument("--policy", default=None, help="arbitration policy: sigmoid, direct, fixed")
    parser.add_argument("--config", default=None, help="TOML file with RunConfig fields")
    parser.add_argument("--max-duration", type=float, default=None, help="simulated time limit [s]")
    parser.add_argument("--gui", action="store_true", help="show the pybullet GUI")
    parser.add_argument("--record", action="store_true", help="write the operator's view as view.mp4")
    parser.add_argument("--record-fps", type=float, default=15.0, help="video frame rate [1/s] (default 15)")
    parser.add_argument(
        "--zed-mode", default="WVGA", help="ZED Mini mode of the recorded view (default WVGA)"
    )
    parser.add_argument(
        "--device",
        choices=list(DEVICES),
        default="simulated",
        help="who drives: " + "; ".join(f"{k}: {v}" for k, v in DEVICES.items()),
    )
    parser.add_argument(
        "--assist-placing",
        action="store_true",
        help="placing assistance (beyond the paper; SC): the robot lowers a released object into a free spot",
    )
    parser.add_argument("--view-fps", type=float, default=5.0, help="view window refresh [1/s] (default 5)")
    parser.add_argument(
        "--view-scale", type=float, default=0.5, help="view window size relative to WVGA (default 0.5)"
    )


def main(args: argparse.Namespace) -> int:
    import dataclasses
    from pathlib import Path

    from tqdm import tqdm

    from sharedgrasp.config import from_dict, load_toml, to_dict, write_json_atomic
    from sharedgrasp.experiments.device_choice import DeviceChoice
    from sharedgrasp.pipeline import RunConfig, Session
    from sharedgrasp.teleop.operator import SimulatedOperator
    from sharedgrasp.teleop.window import WindowConfig, check_display

    config = load_toml(RunConfig, args.config) if args.config else from_dict(RunConfig, {})
    overrides = {
        "scenario": args.scenario,
        "scene": args.scene,
        "condition": args.condition,
        "policy": args.policy,
        "max_duration_s": args.max_duration,
    }
    config = dataclasses.replace(config, **{k: v for k, v in overrides.items() if v is not None})
    if args.assist_placing:
        config = dataclasses.replace(
            config, controller=dataclasses.replace(config.controller, assist_placing=True)
        )
    config.validate()
    window_config = WindowConfig(fps=args.view_fps, scale=args.view_scale)
    window_config.validate()
    if args.gui:
        check_display()  # without a display pybullet's GUI ends the process without a word
    device = DeviceChoice(args.device, config.condition, gui=args.gui, window_config=window_config)
    device.open()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out / "config.json", {"seed": args.seed, "device": args.device, **to_dict(config)})
    log = logging.getLogger("sharedgrasp.run")
    log.info(
        "%s, condition %s, seed %d -> %s",
        f"scene {config.scene}" if config.scene else f"scenario {config.scenario}",
        config.condition,
        args.seed,
        out,
    )
    from sharedgrasp.experiments.figures import plot_motion_curves
    from sharedgrasp.sessions import new_session_path, record_from_run, write_session
    from sharedgrasp.video import RecordConfig, RecorderGroup

    record = RecordConfig(fps=args.record_fps, zed_mode=args.zed_mode) if args.record else None
    if record is not None:
        record.validate()
    try:
        session = Session(
            config,
            args.seed,
            gui=args.gui,
            device=device.factory(),
            head_follows_headset=device.head_follows_headset,
        )
        try:
            recorders, tracker = _recorders(session, config.condition, out, record, device.window)
            result = _run_with_progress(session, config.max_duration_s, RecorderGroup(recorders), tqdm)
        finally:
            session.close()
    finally:
        device.close()
    operator = getattr(session.device, "device", session.device)  # unwrapped from injected faults
    session_record = record_from_run(
        result,
        config=to_dict(config),
        seed=args.seed,
        control_dt_s=session.dt_s,
        operator_events=operator.events if isinstance(operator, SimulatedOperator) else (),
        extra={"device": args.device},
        scene=None if tracker is None else tracker.tracks,
    )
    written = {"session": write_session(new_session_path(out, "session"), session_record)}
    written["trajectory"] = result.trajectory.write_csv(out / "trajectory.csv")
    written["summary"] = write_json_atomic(out / "summary.json", result.summary)
    written["motion curves"] = out / "motion_curves.png"
    plot_motion_curves(
        result.trajectory,
        written["motion curves"],
        title=f"{config.scene or config.scenario}, {config.condition}",
    )
    if record is not None and (out / "view.mp4").exists():
        written["video"] = out / "view.mp4"
    s = result.summary
    print(
        f"success={s['success']} placed={s['objects_placed']}/{s['objects_total']} "
        f"time={s['completion_time_s']} s hand_path={s['hand_path_m']:.3f} m -> {out}"
    )
    for what, path in written.items():
        print(f"  {what}: {path}")
    return 0 if s["success"] else 3


def _recorders(session, condition: str, out, record, window) -> tuple[list, object]:
    """The run's recorders: the MP4 of the view (--record), the operator's window, and the scene
    tracker of the session's Foxglove channels (with the view's frames when recording)."""
    from sharedgrasp import foxglove_channels
    from sharedgrasp.scene_tracks import ImageTap, SceneTracker
    from sharedgrasp.video import open_view_recorder

    recorders: list = []
    tap = None
    if record is not None:
        video = open_view_recorder(session.robot, condition, out / "view.mp4", record)
        video.view = tap = ImageTap(video.view)
        recorders.append(video)
    if window is not None:
        recorders.append(window)
    tracker = None
    if foxglove_channels.available():
        tracker = SceneTracker(session.robot, session.scene, tap)
        recorders.append(tracker)
    else:
        logging.getLogger("sharedgrasp.run").info(
            "the session will have no Foxglove 3-D channels: %s", foxglove_channels.EXTRA_HINT
        )
    return recorders, tracker


def _run_with_progress(session, max_duration_s: float, recorder, tqdm) -> object:
    with tqdm(
        total=max_duration_s,
        unit="sim s",
        desc="run",
        bar_format="{l_bar}{bar}| {n:.1f}/{total:.0f} s [{elapsed}] {postfix}",
    ) as bar:

        def progress(t_s: float, placed: int, total: int) -> None:
            if t_s - bar.n >= 1.0:
                bar.update(t_s - bar.n)
                bar.set_postfix_str(f"placed {placed}/{total}")

        return session.run(progress, recorder)
