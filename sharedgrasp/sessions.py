"""Session recording: per-tick trajectory tables (CSV) and complete session files (MCAP).

Used by the run pipeline, so it sits below it. The column layout is the one source of truth for
``trajectory.csv``: :data:`TRAJECTORY_COLUMNS`.

Session files
-------------
A session is one MCAP file (https://mcap.dev; Foxglove and the ``mcap`` tools read it), profile
``"sharedgrasp"``, zstd-compressed chunks with CRCs. Every message is a JSON object
(``message_encoding = "json"``) described by a JSON schema (``schema encoding = "jsonschema"``);
message log times are the control-loop time in nanoseconds since the start of the run.
Positions are metres, quaternions (x, y, z, w); JSON has no NaN, so a non-finite value is
``null``. One channel per stream (:data:`SESSION_TOPICS` holds the schemas):

==================  =================================================================
``/device/input``   what the input device returned at each control tick (pose in the
                    tracker frame, buttons, selection, HMD pose, validity); ``t_s`` is
                    the read time, ``sample_t_s`` the device's own stamp
``/hand/filtered``  Kalman-filtered hand (tracker frame) and its mapping into the base
                    frame (eq. 2-3)
``/control/state``  Fig. 7 state, authority alpha (eq. 11), selected target, gripper
``/control/command`` commanded and measured end-effector pose (base frame)
``/robot/joints``   the seven arm joint angles [rad] and the gripper opening [m]
``/objects/poses``  every object's pose (base frame)
``/events``         controller transitions/messages and operator actions
==================  =================================================================

With the optional extra ``foxglove``, a session written with scene tracks
(:class:`~sharedgrasp.scene_tracks.SceneTracks`) also holds the robot and scene in Foxglove's
protobuf schemas (``/tf``, ``/scene``, ``/view``, ``/ee/desired``, ``/ee/actual``,
``/authority``: :mod:`sharedgrasp.foxglove_channels`), so it opens in Foxglove in 3-D. They are
an addition beside the JSON channels, not part of the schema version: readers skip them.

Metadata records (string maps): ``sharedgrasp.session`` (``schema_version``,
``package_version``, ``seed``, ``ticks``), ``sharedgrasp.config`` (``json``: the effective
:class:`~sharedgrasp.pipeline.RunConfig` as a dict), ``sharedgrasp.summary`` (``json``: the
run summary) and any further ``sharedgrasp.<name>`` records with one ``json`` entry (the study
adds ``camera`` and ``trial``). A reader accepts exactly :data:`SESSION_SCHEMA_VERSION`; any
change to the channels or their fields increments it. Files are written under a temporary
name and linked into place, never over an existing session.
"""

from __future__ import annotations

import csv
import io
import json
import logging
import math
import os
import struct
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from sharedgrasp.errors import AssetError, DeviceError, InputError, SharedGraspError
from sharedgrasp.messages import DeviceSample

if TYPE_CHECKING:
    from sharedgrasp.scene_tracks import SceneTracks

log = logging.getLogger(__name__)


def _pose_columns(prefix: str) -> list[str]:
    return [f"{prefix}_{c}" for c in ("x_m", "y_m", "z_m", "qx", "qy", "qz", "qw")]


TRAJECTORY_COLUMNS: tuple[str, ...] = (
    "t_s",
    *_pose_columns("raw_hand"),  # controller pose in the tracker frame, as the device gave it
    "raw_valid",
    *_pose_columns("filtered_hand"),  # after the Kalman filter, tracker frame
    *_pose_columns("hand_base"),  # mapped into the robot base frame (eq. 2-3)
    *_pose_columns("ee_desired"),  # commanded end-effector pose, base frame
    *_pose_columns("ee_actual"),  # measured end-effector pose, base frame
    *[f"q{i}_rad" for i in range(1, 8)],
    "trigger",
    "gripper_close",
    "gripper_opening_m",
    "state",
    "alpha",
    "target",
)
_TEXT_COLUMNS = {"state", "target"}


class TrajectoryLog:
    """Accumulates per-tick rows in memory; :meth:`write_csv` writes them atomically."""

    def __init__(self) -> None:
        self._rows: list[list] = []

    def __len__(self) -> int:
        return len(self._rows)

    def append(self, row: dict) -> None:
        missing = [c for c in TRAJECTORY_COLUMNS if c not in row]
        if missing:
            raise KeyError(f"trajectory row lacks columns {missing}")
        self._rows.append([row[c] for c in TRAJECTORY_COLUMNS])

    def column(self, name: str) -> np.ndarray:
        i = TRAJECTORY_COLUMNS.index(name)
        values = [r[i] for r in self._rows]
        return np.asarray(values, dtype=object if name in _TEXT_COLUMNS else float)

    def write_csv(self, path: str | Path) -> Path:
        path = Path(path)
        buf = io.StringIO()
        writer = csv.writer(buf, lineterminator="\n")
        writer.writerow(TRAJECTORY_COLUMNS)
        for row in self._rows:
            writer.writerow([_fmt(v) for v in row])
        tmp = path.with_name(f".{path.name}.tmp")
        tmp.write_text(buf.getvalue())
        tmp.replace(path)
        return path


def _fmt(value) -> str:
    if isinstance(value, (bool, np.bool_)):
        return "1" if value else "0"
    if isinstance(value, (float, np.floating)):
        return "nan" if math.isnan(value) else f"{float(value):.9g}"
    if value is None:
        return ""
    return str(value)


def pose_fields(prefix: str, p: Iterable[float], q_xyzw: Iterable[float]) -> dict:
    """Row fields of one pose column group (see :func:`_pose_columns`)."""
    values = [*p, *q_xyzw]
    return dict(zip(_pose_columns(prefix), (float(v) for v in values), strict=True))


def read_trajectory_csv(path: str | Path) -> dict[str, np.ndarray]:
    """Read a ``trajectory.csv`` back into columns, validating header and values."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise AssetError(f"cannot read trajectory {path}: {exc}") from exc
    reader = csv.reader(io.StringIO(text))
    try:
        header = next(reader)
    except StopIteration:
        raise AssetError(f"{path}: empty file, expected a header row") from None
    if tuple(header) != TRAJECTORY_COLUMNS:
        unknown = sorted(set(header) ^ set(TRAJECTORY_COLUMNS))
        raise AssetError(f"{path}: header does not match the trajectory format (differs in {unknown[:5]})")
    columns: dict[str, list] = {c: [] for c in header}
    for line_no, row in enumerate(reader, start=2):
        if len(row) != len(header):
            raise AssetError(f"{path}:{line_no}: expected {len(header)} fields, got {len(row)}")
        for name, value in zip(header, row, strict=True):
            if name in _TEXT_COLUMNS:
                columns[name].append(value)
                continue
            try:
                columns[name].append(float(value))
            except ValueError:
                raise AssetError(
                    f"{path}:{line_no}: column {name!r} has non-numeric value {value!r}"
                ) from None
    return {k: np.asarray(v, dtype=object if k in _TEXT_COLUMNS else float) for k, v in columns.items()}


# =============================================================================================
# MCAP session files
# =============================================================================================
#
# See the module docstring ("Session files") for the format.

SESSION_PROFILE = "sharedgrasp"
SESSION_SCHEMA_VERSION = 1
SESSION_SUFFIX = ".mcap"
META_SESSION = "sharedgrasp.session"
META_CONFIG = "sharedgrasp.config"
META_SUMMARY = "sharedgrasp.summary"
_NS = 1_000_000_000


def _vec(n: int, *, nullable: bool = False) -> dict:
    item = {"type": ["number", "null"]} if nullable else {"type": "number"}
    return {"type": "array", "items": item, "minItems": n, "maxItems": n}


def _object(properties: dict, title: str) -> dict:
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": title,
        "type": "object",
        "properties": properties,
        "required": sorted(properties),
    }


_T = {"type": "number", "description": "control-loop time [s] since the start of the run"}
_POSE_Q = "unit quaternion (x, y, z, w)"

# Topic -> JSON schema of its messages. The one definition of the channels.
SESSION_TOPICS: dict[str, dict] = {
    "/device/input": _object(
        {
            "t_s": {**_T, "description": "control-loop time [s] at which the sample was read"},
            "sample_t_s": {"type": "number", "description": "the device's own time stamp [s]"},
            "p_tracker_controller": {**_vec(3, nullable=True), "description": "[m], tracker frame"},
            "q_tracker_controller": {**_vec(4, nullable=True), "description": _POSE_Q},
            "tracking_valid": {"type": "boolean"},
            "trigger": {"type": "number", "minimum": 0, "maximum": 1},
            "trackpad": _vec(2),
            "trackpad_pressed": {"type": "boolean"},
            "select": {"type": ["integer", "null"]},
            "grip_button": {"type": "boolean"},
            "p_tracker_hmd": {"anyOf": [_vec(3), {"type": "null"}]},
            "q_tracker_hmd": {"anyOf": [_vec(4), {"type": "null"}]},
            "buttons_valid": {"type": "boolean"},
            "invalid_reason": {"type": ["string", "null"]},
        },
        "sharedgrasp.DeviceSample",
    ),
    "/hand/filtered": _object(
        {
            "t_s": _T,
            "p_tracker_controller": {**_vec(3), "description": "Kalman-filtered hand [m], tracker frame"},
            "q_tracker_controller": {**_vec(4), "description": _POSE_Q},
            "p_base_hand": {**_vec(3), "description": "hand mapped into the robot base frame (eq. 2-3) [m]"},
            "q_base_hand": {**_vec(4), "description": _POSE_Q},
        },
        "sharedgrasp.FilteredHand",
    ),
    "/control/state": _object(
        {
            "t_s": _T,
            "state": {"type": "string", "description": "Fig. 7 state"},
            "alpha": {"type": "number", "description": "operator authority, eq. 11"},
            "target": {"type": "string", "description": "selected object id, empty if none"},
            "gripper_close": {"type": "boolean"},
        },
        "sharedgrasp.ControlState",
    ),
    "/control/command": _object(
        {
            "t_s": _T,
            "p_base_ee_desired": {**_vec(3), "description": "commanded end-effector position [m]"},
            "q_base_ee_desired": {**_vec(4), "description": _POSE_Q},
            "p_base_ee_actual": {**_vec(3), "description": "measured end-effector position [m]"},
            "q_base_ee_actual": {**_vec(4), "description": _POSE_Q},
        },
        "sharedgrasp.EndEffectorCommand",
    ),
    "/robot/joints": _object(
        {"t_s": _T, "q_rad": _vec(7), "gripper_opening_m": {"type": "number"}},
        "sharedgrasp.JointState",
    ),
    "/objects/poses": _object(
        {
            "t_s": _T,
            "poses": {
                "type": "object",
                "description": "object id -> [x, y, z (m), qx, qy, qz, qw], base frame",
                "additionalProperties": _vec(7),
            },
        },
        "sharedgrasp.ObjectPoses",
    ),
    "/events": _object(
        {
            "t_s": _T,
            "source": {"type": "string", "enum": ["controller", "operator"]},
            "kind": {"type": "string"},
            "text": {"type": "string"},
            "from_state": {"type": "string"},
            "to_state": {"type": "string"},
            "goal": {"type": ["integer", "null"]},
        },
        "sharedgrasp.Event",
    ),
}


@dataclass
class SessionRecord:
    """Everything a session file holds; what :func:`write_session` takes and :func:`read_session`
    returns.

    Attributes
    ----------
    config : dict
        The effective run configuration (``to_dict(RunConfig)``).
    seed : int
        The run's seed.
    read_times_s : ndarray, shape (N,)
        Control-loop time [s] at which each device sample was read (one per control tick).
    samples : list of DeviceSample, length N
        What the input device returned at each read.
    trajectory : dict of str -> ndarray, each shape (N,)
        The per-tick columns of :data:`TRAJECTORY_COLUMNS` (row ``i`` is written at the end of
        tick ``i``, time ``trajectory["t_s"][i]``).
    object_poses : dict of str -> ndarray, shape (N, 7)
        Per-tick object pose, position [m] + quaternion (x, y, z, w), base frame.
    events : list of dict
        Keys ``t_s, source ("controller" | "operator"), kind, text, from_state, to_state, goal``.
    summary : dict or None
        The run's summary.
    extra : dict of str -> JSON-serialisable
        Further metadata records (e.g. ``"camera"``, ``"trial"``), stored as
        ``sharedgrasp.<name>``.
    package_version : str
        Version of sharedgrasp that wrote the file (filled in on writing).
    schema_version : int
        Session format version (:data:`SESSION_SCHEMA_VERSION` on writing).
    path : Path or None
        Where it was read from.
    scene : SceneTracks or None
        Frame poses (one row per tick), shapes and view images for the Foxglove channels; not
        read back by :func:`read_session`.
    """

    config: dict
    seed: int
    read_times_s: np.ndarray
    samples: list
    trajectory: dict
    object_poses: dict = field(default_factory=dict)
    events: list = field(default_factory=list)
    summary: dict | None = None
    extra: dict = field(default_factory=dict)
    package_version: str = ""
    schema_version: int = SESSION_SCHEMA_VERSION
    path: Path | None = None
    scene: SceneTracks | None = None

    def trajectory_log(self) -> TrajectoryLog:
        """The trajectory as a :class:`TrajectoryLog` (e.g. to write ``trajectory.csv``)."""
        log = TrajectoryLog()
        n = len(self.trajectory["t_s"])
        for i in range(n):
            log.append({c: _cell(self.trajectory[c][i], c) for c in TRAJECTORY_COLUMNS})
        return log


def _cell(value, column: str):
    if column in _TEXT_COLUMNS:
        return str(value)
    return float(value)


def trajectory_columns(log: TrajectoryLog) -> dict[str, np.ndarray]:
    """All columns of a :class:`TrajectoryLog`, as :func:`read_trajectory_csv` returns them."""
    return {c: log.column(c) for c in TRAJECTORY_COLUMNS}


def _json_list(values) -> list:
    """Numbers as JSON, non-finite ones as null (JSON has no NaN)."""
    out = []
    for v in np.asarray(values, dtype=float).tolist():
        out.append(v if math.isfinite(v) else None)
    return out


def _nan_array(values, n: int, what: str) -> np.ndarray:
    if not isinstance(values, list) or len(values) != n:
        raise ValueError(f"{what} must be a list of {n} numbers, got {values!r}")
    return np.array([math.nan if v is None else float(v) for v in values])


def _sample_message(t_read_s: float, s: DeviceSample) -> dict:
    return {
        "t_s": float(t_read_s),
        "sample_t_s": s.t_s,
        "p_tracker_controller": _json_list(s.p_tracker_controller),
        "q_tracker_controller": _json_list(s.q_tracker_controller),
        "tracking_valid": bool(s.tracking_valid),
        "trigger": s.trigger,
        "trackpad": list(s.trackpad),
        "trackpad_pressed": bool(s.trackpad_pressed),
        "select": s.select,
        "grip_button": bool(s.grip_button),
        "p_tracker_hmd": None if s.p_tracker_hmd is None else _json_list(s.p_tracker_hmd),
        "q_tracker_hmd": None if s.q_tracker_hmd is None else _json_list(s.q_tracker_hmd),
        "buttons_valid": bool(s.buttons_valid),
        "invalid_reason": s.invalid_reason,
    }


def _sample_from_message(m: dict) -> tuple[float, DeviceSample]:
    hmd_p, hmd_q = m["p_tracker_hmd"], m["q_tracker_hmd"]
    sample = DeviceSample(
        t_s=float(m["sample_t_s"]),
        p_tracker_controller=_nan_array(m["p_tracker_controller"], 3, "p_tracker_controller"),
        q_tracker_controller=_nan_array(m["q_tracker_controller"], 4, "q_tracker_controller"),
        tracking_valid=bool(m["tracking_valid"]),
        trigger=float(m["trigger"]),
        trackpad=tuple(float(v) for v in m["trackpad"]),
        trackpad_pressed=bool(m["trackpad_pressed"]),
        select=None if m["select"] is None else int(m["select"]),
        grip_button=bool(m["grip_button"]),
        p_tracker_hmd=None if hmd_p is None else _nan_array(hmd_p, 3, "p_tracker_hmd"),
        q_tracker_hmd=None if hmd_q is None else _nan_array(hmd_q, 4, "q_tracker_hmd"),
        buttons_valid=bool(m["buttons_valid"]),
        invalid_reason=m["invalid_reason"],
    )
    return float(m["t_s"]), sample


def _json_rows(values) -> list:
    """A float array as nested lists (rows for 2-D), each non-finite entry as None."""
    arr = np.asarray(values, dtype=float)
    rows = arr.tolist()
    bad = ~np.isfinite(arr)
    if bad.any():
        for index in zip(*np.nonzero(bad), strict=True):
            if arr.ndim == 1:
                rows[index[0]] = None
            else:
                rows[index[0]][index[1]] = None
    return rows


def _tick_columns(cols: dict, poses: dict) -> dict:
    """The trajectory as JSON-ready per-tick lists (converted once, not per message)."""

    def group(prefix: str) -> tuple[list, list]:
        p = np.column_stack([cols[f"{prefix}_{a}_m"] for a in "xyz"])
        q = np.column_stack([cols[f"{prefix}_q{a}"] for a in "xyzw"])
        return _json_rows(p), _json_rows(q)

    return {
        "t_s": _json_rows(cols["t_s"]),
        "filtered_hand": group("filtered_hand"),
        "hand_base": group("hand_base"),
        "ee_desired": group("ee_desired"),
        "ee_actual": group("ee_actual"),
        "q_rad": _json_rows(np.column_stack([cols[f"q{j}_rad"] for j in range(1, 8)])),
        "gripper_opening_m": _json_rows(cols["gripper_opening_m"]),
        "alpha": _json_rows(cols["alpha"]),
        "gripper_close": [bool(v) for v in np.asarray(cols["gripper_close"], dtype=float)],
        "state": [str(v) for v in cols["state"]],
        "target": [str(v) for v in cols["target"]],
        "poses": {k: _json_rows(v) for k, v in poses.items()},
    }


def _tick_messages(c: dict, i: int) -> dict[str, dict]:
    t = c["t_s"][i]
    return {
        "/hand/filtered": {
            "t_s": t,
            "p_tracker_controller": c["filtered_hand"][0][i],
            "q_tracker_controller": c["filtered_hand"][1][i],
            "p_base_hand": c["hand_base"][0][i],
            "q_base_hand": c["hand_base"][1][i],
        },
        "/control/state": {
            "t_s": t,
            "state": c["state"][i],
            "alpha": c["alpha"][i],
            "target": c["target"][i],
            "gripper_close": c["gripper_close"][i],
        },
        "/control/command": {
            "t_s": t,
            "p_base_ee_desired": c["ee_desired"][0][i],
            "q_base_ee_desired": c["ee_desired"][1][i],
            "p_base_ee_actual": c["ee_actual"][0][i],
            "q_base_ee_actual": c["ee_actual"][1][i],
        },
        "/robot/joints": {"t_s": t, "q_rad": c["q_rad"][i], "gripper_opening_m": c["gripper_opening_m"][i]},
        "/objects/poses": {"t_s": t, "poses": {k: v[i] for k, v in c["poses"].items()}},
    }


def _check_record(record: SessionRecord) -> int:
    n = len(record.samples)
    if len(record.read_times_s) != n:
        raise InputError(f"read_times_s has {len(record.read_times_s)} entries for {n} samples")
    missing = [c for c in TRAJECTORY_COLUMNS if c not in record.trajectory]
    if missing:
        raise InputError(f"trajectory lacks columns {missing[:5]}")
    for name, column in record.trajectory.items():
        if len(column) != n:
            raise InputError(
                f"trajectory column {name!r} has {len(column)} rows, expected {n} (one per sample)"
            )
    for object_id, track in record.object_poses.items():
        if np.shape(track) != (n, 7):
            raise InputError(f"object_poses[{object_id!r}] must have shape ({n}, 7), got {np.shape(track)}")
    if record.scene is not None and len(record.scene.t_s) != n:
        raise InputError(f"scene tracks have {len(record.scene.t_s)} rows, expected {n} (one per tick)")
    return n


def _reserve_new_path(path: Path) -> None:
    if path.exists():
        raise AssetError(f"session {path} already exists; a recorded session is never overwritten")
    if path.suffix != SESSION_SUFFIX:
        raise InputError(f"a session file name must end in {SESSION_SUFFIX}, got {path.name!r}")


def write_session(path: str | Path, record: SessionRecord) -> Path:
    """Write ``record`` as an MCAP session file, atomically, never over an existing file.

    The file is written under a temporary name in the same directory, flushed to disk, then
    hard-linked to ``path`` (which fails if ``path`` appeared meanwhile) and the temporary name
    removed: a reader never sees a half-written session, and nothing recorded is replaced.

    Raises
    ------
    AssetError
        If ``path`` already exists.
    InputError
        If the record's parts do not have one entry per control tick.
    """
    from mcap.writer import CompressionType, Writer

    from sharedgrasp import __version__

    path = Path(path)
    _reserve_new_path(path)
    n = _check_record(record)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    cols = record.trajectory
    try:
        with tmp.open("wb") as fh:
            writer = Writer(fh, compression=CompressionType.ZSTD, enable_data_crcs=True)
            writer.start(profile=SESSION_PROFILE, library=f"sharedgrasp {__version__}")
            channels = {}
            for topic, schema in SESSION_TOPICS.items():
                schema_id = writer.register_schema(schema["title"], "jsonschema", json.dumps(schema).encode())
                channels[topic] = writer.register_channel(topic, "json", schema_id)

            encode = json.JSONEncoder(separators=(",", ":"), check_circular=False, allow_nan=False).encode

            def put(topic: str, message: dict) -> None:
                t_ns = max(0, round(message["t_s"] * _NS))
                writer.add_message(channels[topic], t_ns, encode(message).encode(), t_ns)

            ticks = _tick_columns(cols, record.object_poses)
            for i in range(n):
                put("/device/input", _sample_message(record.read_times_s[i], record.samples[i]))
                for topic, message in _tick_messages(ticks, i).items():
                    put(topic, message)
            for event in sorted(record.events, key=lambda e: e["t_s"]):
                put("/events", _event_message(event))
            _write_foxglove(writer, record)
            writer.add_metadata(
                META_SESSION,
                {
                    "schema_version": str(SESSION_SCHEMA_VERSION),
                    "package_version": __version__,
                    "seed": str(int(record.seed)),
                    "ticks": str(n),
                },
            )
            writer.add_metadata(META_CONFIG, {"json": json.dumps(record.config, default=_json_default)})
            if record.summary is not None:
                writer.add_metadata(META_SUMMARY, {"json": json.dumps(record.summary, default=_json_default)})
            for name, value in record.extra.items():
                writer.add_metadata(f"sharedgrasp.{name}", {"json": json.dumps(value, default=_json_default)})
            writer.finish()
            fh.flush()
            os.fsync(fh.fileno())
        try:
            os.link(tmp, path)
        except FileExistsError:
            raise AssetError(
                f"session {path} already exists; a recorded session is never overwritten"
            ) from None
    finally:
        tmp.unlink(missing_ok=True)
    return path


def _write_foxglove(writer, record: SessionRecord) -> None:
    from sharedgrasp import foxglove_channels

    if record.scene is None:
        return
    if not foxglove_channels.available():
        log.info("session without Foxglove 3-D channels: %s", foxglove_channels.EXTRA_HINT)
        return
    foxglove_channels.write_foxglove_channels(writer, record.scene, record.trajectory)


def _event_message(event: dict) -> dict:
    return {
        "t_s": float(event["t_s"]),
        "source": str(event.get("source", "controller")),
        "kind": str(event.get("kind", "")),
        "text": str(event.get("text", "")),
        "from_state": str(event.get("from_state", "")),
        "to_state": str(event.get("to_state", "")),
        "goal": event.get("goal"),
    }


def _json_default(obj):
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f"cannot store {type(obj).__name__} in a session")


def new_session_path(directory: str | Path, stem: str = "session") -> Path:
    """A session file name in ``directory`` that does not exist yet: ``stem.mcap``, ``stem-2.mcap``, ..."""
    directory = Path(directory)
    candidate = directory / f"{stem}{SESSION_SUFFIX}"
    k = 2
    while candidate.exists():
        candidate = directory / f"{stem}-{k}{SESSION_SUFFIX}"
        k += 1
    return candidate


# --- reading ---------------------------------------------------------------------------------


def _read_records(path: Path) -> tuple[dict, dict, dict[str, list]]:
    """Header profile, metadata records and decoded messages per topic, validating CRCs."""
    from mcap.exceptions import McapError
    from mcap.records import Channel, Footer, Header, Message, Metadata, Schema
    from mcap.stream_reader import CRCValidationError, StreamReader

    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise AssetError(f"session {path} does not exist") from None
    except OSError as exc:
        raise AssetError(f"cannot read session {path}: {exc}") from None
    header: dict = {}
    metadata: dict[str, dict] = {}
    channels: dict[int, str] = {}
    messages: dict[str, list] = {topic: [] for topic in SESSION_TOPICS}
    footer_seen = False
    try:
        for record in StreamReader(io.BytesIO(data), validate_crcs=True).records:
            if isinstance(record, Header):
                header = {"profile": record.profile, "library": record.library}
            elif isinstance(record, Schema):
                continue
            elif isinstance(record, Channel):
                channels[record.id] = record.topic
            elif isinstance(record, Message):
                topic = channels.get(record.channel_id)
                if topic in messages:
                    messages[topic].append(record.data)
            elif isinstance(record, Metadata):
                metadata[record.name] = dict(record.metadata)
            elif isinstance(record, Footer):
                footer_seen = True
    except (McapError, CRCValidationError, EOFError, ValueError, struct.error, KeyError, IndexError) as exc:
        kind = (
            "truncated"
            if isinstance(exc, (EOFError, struct.error)) or "EndOfFile" in type(exc).__name__
            else "corrupt"
        )
        raise AssetError(
            f"session {path} is {kind} or not an MCAP file ({type(exc).__name__}: {exc})"
        ) from None
    except Exception as exc:  # decompression libraries raise their own types on damaged chunks
        raise AssetError(f"session {path} is corrupt ({type(exc).__name__}: {exc})") from None
    if not footer_seen:
        raise AssetError(f"session {path} is truncated: the MCAP footer is missing")
    return header, metadata, messages


def _check_version(path: Path, header: dict, metadata: dict) -> dict:
    if header.get("profile") != SESSION_PROFILE:
        raise AssetError(
            f"{path}: MCAP profile {header.get('profile')!r} is not a sharedgrasp session "
            f"(expected {SESSION_PROFILE!r})"
        )
    session = metadata.get(META_SESSION)
    if session is None:
        raise AssetError(f"{path}: no {META_SESSION!r} metadata record; not a sharedgrasp session")
    try:
        version = int(session["schema_version"])
    except (KeyError, ValueError):
        raise AssetError(f"{path}: {META_SESSION!r} has no integer schema_version: {session}") from None
    if version != SESSION_SCHEMA_VERSION:
        raise AssetError(
            f"{path}: session schema version {version} is incompatible with this sharedgrasp "
            f"(reads version {SESSION_SCHEMA_VERSION}; written by sharedgrasp {session.get('package_version', '?')})"
        )
    return session


def _json_meta(path: Path, metadata: dict, name: str, required: bool):
    record = metadata.get(name)
    if record is None:
        if required:
            raise AssetError(f"{path}: metadata record {name!r} is missing")
        return None
    try:
        return json.loads(record["json"])
    except (KeyError, json.JSONDecodeError) as exc:
        raise AssetError(f"{path}: metadata record {name!r} is not valid JSON ({exc})") from None


def _decode(path: Path, topic: str, raw: list[bytes]) -> list[dict]:
    required = SESSION_TOPICS[topic]["required"]
    out = []
    for k, data in enumerate(raw):
        try:
            message = json.loads(data)
        except (json.JSONDecodeError, UnicodeDecodeError) as exc:
            raise AssetError(f"{path}: message {k} on {topic} is not JSON ({exc})") from None
        if not isinstance(message, dict) or any(r not in message for r in required):
            missing = [r for r in required if not isinstance(message, dict) or r not in message]
            raise AssetError(f"{path}: message {k} on {topic} lacks fields {missing}")
        out.append(message)
    return out


def _trajectory_from(path: Path, msgs: dict[str, list[dict]], device: list[dict]) -> dict[str, np.ndarray]:
    n = len(device)
    for topic in ("/hand/filtered", "/control/state", "/control/command", "/robot/joints"):
        if len(msgs[topic]) != n:
            raise AssetError(f"{path}: {topic} has {len(msgs[topic])} messages, /device/input has {n}")
    cols: dict[str, list] = {c: [] for c in TRAJECTORY_COLUMNS}

    def put_pose(prefix: str, p, q) -> None:
        for a, v in zip("xyz", p, strict=True):
            cols[f"{prefix}_{a}_m"].append(math.nan if v is None else v)
        for a, v in zip("xyzw", q, strict=True):
            cols[f"{prefix}_q{a}"].append(math.nan if v is None else v)

    for i in range(n):
        d, f = device[i], msgs["/hand/filtered"][i]
        s, c, j = msgs["/control/state"][i], msgs["/control/command"][i], msgs["/robot/joints"][i]
        cols["t_s"].append(f["t_s"])
        put_pose("raw_hand", d["p_tracker_controller"], d["q_tracker_controller"])
        cols["raw_valid"].append(float(d["tracking_valid"]))
        put_pose("filtered_hand", f["p_tracker_controller"], f["q_tracker_controller"])
        put_pose("hand_base", f["p_base_hand"], f["q_base_hand"])
        put_pose("ee_desired", c["p_base_ee_desired"], c["q_base_ee_desired"])
        put_pose("ee_actual", c["p_base_ee_actual"], c["q_base_ee_actual"])
        for k, v in enumerate(j["q_rad"], start=1):
            cols[f"q{k}_rad"].append(v)
        cols["trigger"].append(d["trigger"])
        cols["gripper_close"].append(float(s["gripper_close"]))
        cols["gripper_opening_m"].append(j["gripper_opening_m"])
        cols["state"].append(s["state"])
        cols["alpha"].append(s["alpha"])
        cols["target"].append(s["target"])
    return {k: np.asarray(v, dtype=object if k in _TEXT_COLUMNS else float) for k, v in cols.items()}


def read_session(path: str | Path) -> SessionRecord:
    """Read and validate an MCAP session file.

    Raises
    ------
    AssetError
        The file is missing, truncated (no footer), corrupt (CRC mismatch, undecodable record or
        message), not a sharedgrasp session, of an incompatible schema version, or its streams do
        not line up; the message names the file and the problem.
    """
    path = Path(path)
    header, metadata, raw = _read_records(path)
    session = _check_version(path, header, metadata)
    msgs = {topic: _decode(path, topic, data) for topic, data in raw.items()}
    device = msgs["/device/input"]
    try:
        read_samples = [_sample_from_message(m) for m in device]
    except (ValueError, TypeError, SharedGraspError) as exc:
        raise AssetError(f"{path}: bad /device/input message ({exc})") from None
    trajectory = _trajectory_from(path, msgs, device)
    poses_msgs = msgs["/objects/poses"]
    object_ids = list(poses_msgs[0]["poses"]) if poses_msgs else []
    object_poses = {
        oid: np.array([[math.nan if v is None else v for v in m["poses"][oid]] for m in poses_msgs]).reshape(
            -1, 7
        )
        for oid in object_ids
    }
    extra = {
        name.removeprefix("sharedgrasp."): _json_meta(path, metadata, name, True)
        for name in metadata
        if name not in (META_SESSION, META_CONFIG, META_SUMMARY)
    }
    try:
        seed = int(session["seed"])
    except (KeyError, ValueError):
        raise AssetError(f"{path}: {META_SESSION!r} has no integer seed") from None
    return SessionRecord(
        config=_json_meta(path, metadata, META_CONFIG, True),
        seed=seed,
        read_times_s=np.array([t for t, _ in read_samples]),
        samples=[s for _, s in read_samples],
        trajectory=trajectory,
        object_poses=object_poses,
        events=msgs["/events"],
        summary=_json_meta(path, metadata, META_SUMMARY, False),
        extra=extra,
        package_version=session.get("package_version", ""),
        schema_version=SESSION_SCHEMA_VERSION,
        path=path,
    )


# --- playing a session's input back ----------------------------------------------------------


class SessionInput:
    """Plays back the device samples a session recorded, exactly as the control loop read them.

    ``read(t)`` returns the sample recorded at the latest read time ``<= t`` (unchanged, with its
    own device time stamp), so a replay at the recorded control rate feeds the filter the very
    same samples. A recorded ``select`` event is delivered by one read only. After the last
    recorded read the last sample is held (without a selection) and :attr:`done` is True.

    (:class:`~sharedgrasp.teleop.replay.ReplayDevice` replays a 90 Hz device log, interpolating
    and re-stamping samples at the read time; here each 100 Hz read of the 90 Hz device repeats
    a sample, which that class rejects, and re-stamping would change what the filter sees.)

    Parameters
    ----------
    read_times_s : array, shape (N,)
        Non-decreasing control-loop times [s] of the recorded reads.
    samples : sequence of DeviceSample, length N
    """

    def __init__(self, read_times_s: np.ndarray, samples: list[DeviceSample]):
        self._t = np.asarray(read_times_s, dtype=float)
        self.samples = list(samples)
        if len(self.samples) == 0 or len(self._t) != len(self.samples):
            raise DeviceError(
                f"need one read time per sample and at least one; got {len(self._t)} and {len(self.samples)}"
            )
        if np.any(np.diff(self._t) < 0):
            raise DeviceError("recorded read times must not decrease")
        self._last_index = -1
        self._t_read = -math.inf

    @classmethod
    def from_session(cls, record: SessionRecord) -> SessionInput:
        return cls(record.read_times_s, record.samples)

    @property
    def done(self) -> bool:
        return self._t_read >= self._t[-1] - 1e-9

    def read(self, t_s: float) -> DeviceSample:
        if t_s < self._t_read:
            raise DeviceError(f"read times must not decrease: {t_s} s after {self._t_read} s")
        self._t_read = t_s
        i = int(np.searchsorted(self._t, t_s + 1e-9, side="right")) - 1
        if i < 0:
            return self.samples[0].replace(
                tracking_valid=False, select=None, invalid_reason="before the recording starts"
            )
        sample = self.samples[i]
        if i == self._last_index and sample.select is not None:
            sample = sample.replace(select=None)  # deliver a selection once
        self._last_index = i
        return sample

    def close(self) -> None:
        """Nothing to release."""


def record_from_run(
    result,
    *,
    config: dict,
    seed: int,
    control_dt_s: float,
    operator_events: Iterable = (),
    extra: dict | None = None,
    scene: SceneTracks | None = None,
) -> SessionRecord:
    """A :class:`SessionRecord` from a run's result (``RunResult`` of the pipeline).

    Parameters
    ----------
    result : RunResult
        Uses ``trajectory``, ``samples``, ``object_poses``, ``events`` and ``summary``.
    config : dict
        The effective run configuration as a dict.
    control_dt_s : float
        Control period [s]: sample ``i`` was read at ``t_s[i] - control_dt_s`` (trajectory row
        ``i`` is written at the end of tick ``i``).
    operator_events : iterable of OperatorEvent
        The simulated operator's own log (``t_s, goal, kind, detail``), if any.
    scene : SceneTracks or None
        The run's frame poses and view images (:class:`~sharedgrasp.scene_tracks.SceneTracker`),
        for the Foxglove channels.
    """
    trajectory = trajectory_columns(result.trajectory)
    read_times = np.round(trajectory["t_s"] - control_dt_s, 9)
    events = [
        {"t_s": e.t_s, "source": "controller", "kind": e.kind, "text": e.text}
        | {"from_state": e.from_state, "to_state": e.to_state, "goal": None}
        for e in result.events
    ]
    events += [
        {"t_s": e.t_s, "source": "operator", "kind": e.kind, "text": e.detail, "goal": int(e.goal)}
        for e in operator_events
    ]
    return SessionRecord(
        config=config,
        seed=int(seed),
        read_times_s=read_times,
        samples=list(result.samples),
        trajectory=trajectory,
        object_poses={k: np.asarray(v, dtype=float) for k, v in result.object_poses.items()},
        events=events,
        summary=dict(result.summary),
        extra=dict(extra or {}),
        scene=scene,
    )
