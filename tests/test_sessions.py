"""MCAP session files: round trip, validation of bad files, never overwriting, input playback."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from sharedgrasp.errors import AssetError, DeviceError
from sharedgrasp.messages import DeviceSample
from sharedgrasp.sessions import (
    SESSION_PROFILE,
    SESSION_TOPICS,
    TRAJECTORY_COLUMNS,
    SessionInput,
    SessionRecord,
    new_session_path,
    read_session,
    write_session,
)

N = 40


def _record(seed: int = 3) -> SessionRecord:
    rng = np.random.default_rng(seed)
    t = (np.arange(N) + 1) * 0.01
    traj = {}
    for c in TRAJECTORY_COLUMNS:
        traj[c] = rng.normal(size=N)
    traj["t_s"] = t
    traj["raw_valid"] = np.ones(N)
    traj["gripper_close"] = (np.arange(N) > 20).astype(float)
    traj["trigger"] = rng.uniform(0, 1, N)
    traj["state"] = np.array(["initial"] * 10 + ["assistance"] * 30, dtype=object)
    traj["target"] = np.array([""] * 5 + ["bottle_blue"] * 35, dtype=object)
    samples = []
    for i in range(N):
        valid = i != 7
        p = rng.normal(size=3) if valid else np.array([math.nan, math.nan, math.nan])
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        samples.append(
            DeviceSample(
                t_s=i * 0.011,
                p_tracker_controller=p,
                q_tracker_controller=q,
                tracking_valid=valid,
                trigger=float(traj["trigger"][i]),
                select=1 if i == 4 else None,
                p_tracker_hmd=np.array([0.0, 1.2, 0.0]),
                q_tracker_hmd=np.array([0.0, 0.0, 0.0, 1.0]),
                invalid_reason=None if valid else "occluded",
            )
        )
        traj["raw_hand_x_m"][i], traj["raw_hand_y_m"][i], traj["raw_hand_z_m"][i] = p
        for a, v in zip("xyzw", q, strict=True):
            traj[f"raw_hand_q{a}"][i] = v
        traj["raw_valid"][i] = float(valid)
    events = [
        {"t_s": 0.05, "source": "controller", "kind": "transition", "text": "near", "from_state": "initial"}
        | {"to_state": "assistance", "goal": None},
        {"t_s": 0.02, "source": "operator", "kind": "submovement", "text": "", "goal": 0},
    ]
    return SessionRecord(
        config={"scenario": "single", "condition": "hmd", "max_duration_s": 1.0},
        seed=seed,
        read_times_s=t - 0.01,
        samples=samples,
        trajectory=traj,
        object_poses={"bottle_blue": rng.normal(size=(N, 7))},
        events=events,
        summary={"success": False, "placements": []},
        extra={"camera": {"near_m": 0.1}},
    )


def test_round_trip_is_exact(tmp_path):
    rec = _record()
    path = write_session(tmp_path / "s.mcap", rec)
    back = read_session(path)
    assert back.seed == rec.seed and back.config == rec.config and back.summary == rec.summary
    assert back.extra == rec.extra
    np.testing.assert_array_equal(back.read_times_s, rec.read_times_s)
    for c in TRAJECTORY_COLUMNS:
        if c in ("state", "target"):
            assert list(back.trajectory[c]) == list(rec.trajectory[c])
        else:
            np.testing.assert_array_equal(back.trajectory[c], rec.trajectory[c], err_msg=c)
    np.testing.assert_array_equal(back.object_poses["bottle_blue"], rec.object_poses["bottle_blue"])
    for a, b in zip(back.samples, rec.samples, strict=True):
        np.testing.assert_array_equal(a.p_tracker_controller, b.p_tracker_controller)  # NaN survives as null
        assert (a.t_s, a.select, a.tracking_valid, a.trigger, a.invalid_reason) == (
            b.t_s,
            b.select,
            b.tracking_valid,
            b.trigger,
            b.invalid_reason,
        )
    assert [e["kind"] for e in back.events] == ["submovement", "transition"]  # sorted by time


def test_file_is_standard_mcap_with_json_schemas(tmp_path):
    from mcap.reader import make_reader

    path = write_session(tmp_path / "s.mcap", _record())
    with path.open("rb") as fh:
        reader = make_reader(fh)
        assert reader.get_header().profile == SESSION_PROFILE
        summary = reader.get_summary()
        topics = {ch.topic for ch in summary.channels.values()}
        assert topics == set(SESSION_TOPICS)
        assert all(ch.message_encoding == "json" for ch in summary.channels.values())
        assert all(s.encoding == "jsonschema" for s in summary.schemas.values())
        counts = summary.statistics.channel_message_counts
        by_topic = {summary.channels[k].topic: v for k, v in counts.items()}
        assert by_topic["/device/input"] == N and by_topic["/events"] == 2
        for schema, _, message in reader.iter_messages(topics=["/robot/joints"]):
            body = json.loads(message.data)
            assert set(json.loads(schema.data)["required"]) <= set(body)
            break


def test_never_overwrites(tmp_path):
    path = write_session(tmp_path / "s.mcap", _record(1))
    before = path.read_bytes()
    with pytest.raises(AssetError, match="already exists"):
        write_session(path, _record(2))
    assert path.read_bytes() == before
    assert new_session_path(tmp_path, "s").name == "s-2.mcap"
    assert not list(tmp_path.glob(".*tmp"))


def test_truncated_file_is_rejected(tmp_path):
    path = write_session(tmp_path / "s.mcap", _record())
    data = path.read_bytes()
    for cut in (len(data) // 2, len(data) - 5, 10):
        bad = tmp_path / f"cut{cut}.mcap"
        bad.write_bytes(data[:cut])
        with pytest.raises(AssetError, match=f"cut{cut}.mcap.*(truncated|corrupt)"):
            read_session(bad)


def test_corrupt_file_is_rejected(tmp_path):
    path = write_session(tmp_path / "s.mcap", _record())
    data = bytearray(path.read_bytes())
    mid = len(data) // 3
    data[mid : mid + 16] = bytes(16)
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    with pytest.raises(AssetError, match=r"bad\.mcap"):
        read_session(bad)
    (tmp_path / "text.mcap").write_text("not a session")
    with pytest.raises(AssetError, match=r"text\.mcap"):
        read_session(tmp_path / "text.mcap")
    with pytest.raises(AssetError, match="does not exist"):
        read_session(tmp_path / "missing.mcap")


def _foreign(path, profile: str, version: str):
    from mcap.writer import Writer

    with path.open("wb") as fh:
        w = Writer(fh)
        w.start(profile=profile, library="test")
        w.add_metadata(
            "sharedgrasp.session", {"schema_version": version, "package_version": "9.0", "seed": "1"}
        )
        w.add_metadata("sharedgrasp.config", {"json": "{}"})
        w.finish()


def test_incompatible_version_and_foreign_profile(tmp_path):
    _foreign(tmp_path / "v99.mcap", SESSION_PROFILE, "99")
    with pytest.raises(AssetError, match=r"v99.mcap.*schema version 99 is incompatible"):
        read_session(tmp_path / "v99.mcap")
    _foreign(tmp_path / "ros.mcap", "ros2", "1")
    with pytest.raises(AssetError, match=r"ros\.mcap.*not a sharedgrasp session"):
        read_session(tmp_path / "ros.mcap")


def test_session_input_plays_back_recorded_reads():
    rec = _record()
    device = SessionInput.from_session(rec)
    for t, s in zip(rec.read_times_s, rec.samples, strict=True):
        assert device.read(float(t)) is s
    assert device.done
    held = device.read(10.0)
    assert held.t_s == rec.samples[-1].t_s and held.select is None
    device2 = SessionInput.from_session(rec)
    t4 = float(rec.read_times_s[4])
    assert device2.read(t4).select == 1
    assert device2.read(t4 + 1e-4).select is None  # the same recorded read: selection once
    with pytest.raises(DeviceError, match="must not decrease"):
        device2.read(0.0)
