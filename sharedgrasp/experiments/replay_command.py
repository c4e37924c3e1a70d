"""Replay the operator input recorded in a session through the same or another condition or
arbitration policy, and report both outcomes side by side.

The run configuration and seed are rebuilt from the session's metadata; --condition and
--policy override them. The input is played back open loop: an operator's input recorded in
one condition may not complete the task in another, and the report says so as it is. Writes to
--out: replay.json (recorded vs replayed summary), session.mcap and trajectory.csv of the replay.
"""

from __future__ import annotations

import argparse

COMPARED = (
    "success",
    "objects_placed",
    "objects_total",
    "completion_time_s",
    "hand_path_m",
    "states_visited",
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("session", help="a recorded session (.mcap)")
    parser.add_argument("--condition", default=None, help="sc, hmd or lcd (default: as recorded)")
    parser.add_argument("--policy", default=None, help="arbitration policy (default: as recorded)")
    parser.add_argument(
        "--out", default=None, help="output directory (default: <session dir>/replay-<condition>-<policy>)"
    )


def recorded_device(record) -> str:
    """The ``run --device`` that drove a recorded session ("simulated" when not recorded)."""
    return str(record.extra.get("device", "simulated"))


def replay_session(session_path, *, condition=None, policy=None):
    """Replay a session; returns ``(recorded SessionRecord, replay config, RunResult, operator-free
    session object, SceneTracks or None)`` (the tracks of the replay's Foxglove channels, when
    foxglove-sdk is installed). Raises ConfigError for unknown condition/policy names."""
    import dataclasses

    from sharedgrasp import foxglove_channels
    from sharedgrasp.config import from_dict
    from sharedgrasp.control.policies import POLICIES
    from sharedgrasp.errors import AssetError, ConfigError
    from sharedgrasp.pipeline import CONDITION_POLICY, RunConfig, Session
    from sharedgrasp.scene_tracks import SceneTracker
    from sharedgrasp.sessions import SessionInput, read_session

    record = read_session(session_path)
    try:
        config = from_dict(RunConfig, record.config)
    except ConfigError as exc:
        raise AssetError(f"{session_path}: the recorded configuration does not load: {exc}") from None
    if condition is not None and condition not in CONDITION_POLICY:
        raise ConfigError(f"unknown condition {condition!r}; valid: {sorted(CONDITION_POLICY)}")
    if policy is not None and policy not in POLICIES:
        raise ConfigError(f"unknown arbitration policy {policy!r}; valid: {sorted(POLICIES)}")
    changes = {}
    if condition is not None:
        changes["condition"] = condition
        if policy is None and condition != config.condition:
            changes["policy"] = ""  # the new condition's own policy
    if policy is not None:
        changes["policy"] = policy
    config = dataclasses.replace(config, **changes)
    config.validate()
    # A person's headset drove the recorded head (OpenVR): the replay's head follows it too.
    session = Session(
        config,
        record.seed,
        device=SessionInput.from_session(record),
        head_follows_headset=recorded_device(record) == "openvr",
    )
    try:
        tracker = SceneTracker(session.robot, session.scene) if foxglove_channels.available() else None
        result = session.run(recorder=tracker)
    finally:
        session.close()
    return record, config, result, session, None if tracker is None else tracker.tracks


def main(args: argparse.Namespace) -> int:
    from pathlib import Path

    from sharedgrasp.config import to_dict, write_json_atomic
    from sharedgrasp.experiments.study import software_revision
    from sharedgrasp.sessions import new_session_path, record_from_run, write_session

    record, config, result, session, tracks = replay_session(
        args.session, condition=args.condition, policy=args.policy
    )
    out = (
        Path(args.out)
        if args.out
        else Path(args.session).parent / f"replay-{config.condition}-{config.policy_name}"
    )
    out.mkdir(parents=True, exist_ok=True)
    recorded = record.summary or {}
    replayed = result.summary
    replay_record = record_from_run(
        result,
        config=to_dict(config),
        seed=record.seed,
        control_dt_s=session.dt_s,
        extra={
            "device": recorded_device(record),
            "replay_of": {"session": str(args.session), "condition": recorded.get("condition")},
        },
        scene=tracks,
    )
    session_file = write_session(new_session_path(out, "session"), replay_record)
    result.trajectory.write_csv(out / "trajectory.csv")
    report = {
        "session": str(args.session),
        "recorded": {"condition": recorded.get("condition"), "policy": recorded.get("policy"), **recorded},
        "replayed": {"condition": config.condition, "policy": config.policy_name, **replayed},
        "open_loop": config.condition != recorded.get("condition")
        or config.policy_name != recorded.get("policy"),
        "recorded_software": record.extra.get("software"),
        "replay_software": software_revision(),
    }
    write_json_atomic(out / "replay.json", report)
    print(f"{'':20s} {'recorded':>22s} {'replayed':>22s}")
    print(
        f"{'condition/policy':20s} {recorded.get('condition', '?') + '/' + str(recorded.get('policy')):>22s} "
        f"{config.condition + '/' + config.policy_name:>22s}"
    )
    for key in COMPARED:
        a, b = recorded.get(key), replayed.get(key)
        fa = f"{a:.3f}" if isinstance(a, float) else str(a)
        fb = f"{b:.3f}" if isinstance(b, float) else str(b)
        print(f"{key:20s} {fa:>22s} {fb:>22s}")
    rec_sw, now_sw = report["recorded_software"], report["replay_software"]
    if not report["open_loop"] and (rec_sw is None or rec_sw.get("commit") != now_sw.get("commit")):
        print(
            "note: the session was recorded by another (or an unrecorded) software revision; "
            "a replay reproduces a run exactly only with the same code"
        )
    if report["open_loop"] and not replayed["success"]:
        print("the recorded input, replayed open loop in another condition/policy, did not complete the task")
    print(f"-> {out / 'replay.json'}, {session_file}")
    return 0
