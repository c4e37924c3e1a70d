"""Recording and replaying controller trajectories as CSV device logs.

File format (UTF-8 CSV): optional comment lines starting with ``#``, then a header naming the
columns, then one row per sample. Required columns::

    t_s, p_x, p_y, p_z, q_x, q_y, q_z, q_w, valid, trigger

Optional columns: ``trackpad_x, trackpad_y, trackpad_pressed, select, grip`` and the HMD pose
``hmd_p_x, hmd_p_y, hmd_p_z, hmd_q_x, hmd_q_y, hmd_q_z, hmd_q_w`` (all seven or none; empty
cells for samples without an HMD pose). Positions in metres in the tracker frame, quaternions
(x, y, z, w), booleans as 0/1, ``select`` empty or an integer. Time stamps strictly increase.
Rows with ``valid = 0`` may leave the pose empty. Every problem is reported with the file, the
line number and the column.
"""

from __future__ import annotations

import csv
import math
import os
from collections.abc import Iterable, Sequence
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from sharedgrasp.errors import AssetError, DeviceError
from sharedgrasp.messages import DeviceSample
from sharedgrasp.teleop.devices import pose_problem

POSE_COLUMNS = ("p_x", "p_y", "p_z", "q_x", "q_y", "q_z", "q_w")
REQUIRED_COLUMNS = ("t_s", *POSE_COLUMNS, "valid", "trigger")
BUTTON_COLUMNS = ("trackpad_x", "trackpad_y", "trackpad_pressed", "select", "grip")
HMD_COLUMNS = tuple(f"hmd_{c}" for c in POSE_COLUMNS)
ALL_COLUMNS = REQUIRED_COLUMNS + BUTTON_COLUMNS + HMD_COLUMNS
FORMAT_LINE = "# sharedgrasp device log, version 1"


# --- writing ---------------------------------------------------------------------------------


def _fmt(x: float) -> str:
    return repr(float(x))


def _row(sample: DeviceSample) -> list[str]:
    pose = [*sample.p_tracker_controller, *sample.q_tracker_controller]
    pose_cells = [_fmt(v) if math.isfinite(v) else "" for v in pose]
    hmd = ["" for _ in HMD_COLUMNS]
    if sample.p_tracker_hmd is not None:
        hmd = [_fmt(v) for v in (*sample.p_tracker_hmd, *sample.q_tracker_hmd)]
    return [
        _fmt(sample.t_s),
        *pose_cells,
        "1" if sample.tracking_valid else "0",
        _fmt(sample.trigger),
        _fmt(sample.trackpad[0]),
        _fmt(sample.trackpad[1]),
        "1" if sample.trackpad_pressed else "0",
        "" if sample.select is None else str(sample.select),
        "1" if sample.grip_button else "0",
        *hmd,
    ]


def _write_problem(sample: DeviceSample) -> str | None:
    if sample.tracking_valid:
        problem = pose_problem(sample.p_tracker_controller, sample.q_tracker_controller)
        if problem is not None:
            return f"marked valid but {problem}"
    if not 0.0 <= sample.trigger <= 1.0:
        return f"trigger {sample.trigger} outside [0, 1]"
    if not all(-1.0 <= v <= 1.0 for v in sample.trackpad):
        return f"trackpad {sample.trackpad} outside [-1, 1]"
    if sample.p_tracker_hmd is not None:
        return pose_problem(sample.p_tracker_hmd, sample.q_tracker_hmd, "hmd")
    return None


def write_device_log(path: str | Path, samples: Iterable[DeviceSample]) -> Path:
    """Write samples as a device log, atomically (temporary name, then rename).

    Raises
    ------
    DeviceError
        If a sample would not load back: time stamps not strictly increasing, a sample marked
        valid with an unusable pose, or button values outside their ranges. Pass samples through
        :func:`~sharedgrasp.teleop.devices.validate_sample` first to record raw device data.
    """
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    t_prev = -math.inf
    try:
        with tmp.open("w", newline="") as fh:
            fh.write(FORMAT_LINE + "\n")
            writer = csv.writer(fh)
            writer.writerow(ALL_COLUMNS)
            for i, sample in enumerate(samples):
                if not sample.t_s > t_prev:
                    raise DeviceError(f"sample {i}: time {sample.t_s} s does not follow {t_prev} s")
                t_prev = sample.t_s
                problem = _write_problem(sample)
                if problem is not None:
                    raise DeviceError(f"sample {i} at t = {sample.t_s} s: {problem}")
                writer.writerow(_row(sample))
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
    return path


# --- reading ---------------------------------------------------------------------------------


class _RowReader:
    """Typed access to one CSV row with errors that name the line and the column."""

    def __init__(self, path: Path, line: int, header: Sequence[str], cells: Sequence[str]):
        self.path, self.line = path, line
        if len(cells) != len(header):
            raise self.error(None, f"expected {len(header)} cells as in the header, got {len(cells)}")
        self.cells = dict(zip(header, (c.strip() for c in cells), strict=True))

    def error(self, column: str | None, message: str) -> AssetError:
        where = f"{self.path}, line {self.line}" + (f", column '{column}'" if column else "")
        return AssetError(f"{where}: {message}")

    def has(self, column: str) -> bool:
        return self.cells.get(column, "") != ""

    def number(self, column: str, *, finite: bool = True) -> float:
        text = self.cells.get(column, "")
        try:
            value = float(text)
        except ValueError:
            raise self.error(column, f"expected a number, got {text!r}") from None
        if finite and not math.isfinite(value):
            raise self.error(column, f"expected a finite number, got {text!r}")
        return value

    def flag(self, column: str, default: bool = False) -> bool:
        text = self.cells.get(column)
        if text is None or text == "":
            return default
        if text.lower() in ("1", "true"):
            return True
        if text.lower() in ("0", "false"):
            return False
        raise self.error(column, f"expected 0 or 1, got {text!r}")

    def integer_or_none(self, column: str) -> int | None:
        text = self.cells.get(column, "")
        if text == "":
            return None
        try:
            return int(text)
        except ValueError:
            raise self.error(column, f"expected an integer or an empty cell, got {text!r}") from None

    def vector(self, columns: Sequence[str]) -> np.ndarray:
        return np.array([self.number(c) for c in columns])


def _parse_row(row: _RowReader, has_hmd: bool) -> DeviceSample:
    t_s = row.number("t_s")
    valid = row.flag("valid")
    if valid:
        p, q = row.vector(POSE_COLUMNS[:3]), row.vector(POSE_COLUMNS[3:])
        problem = pose_problem(p, q)
        if problem is not None:
            raise row.error("q_w" if "quaternion" in problem else "p_x", f"valid sample with {problem}")
        q = q / np.linalg.norm(q)
    else:
        p = np.array([row.number(c, finite=False) if row.has(c) else math.nan for c in POSE_COLUMNS[:3]])
        q = np.array([row.number(c, finite=False) if row.has(c) else math.nan for c in POSE_COLUMNS[3:]])
    trigger = row.number("trigger")
    if not 0.0 <= trigger <= 1.0:
        raise row.error("trigger", f"trigger must lie in [0, 1], got {trigger}")
    trackpad = (
        row.number("trackpad_x") if row.has("trackpad_x") else 0.0,
        row.number("trackpad_y") if row.has("trackpad_y") else 0.0,
    )
    for name, v in zip(("trackpad_x", "trackpad_y"), trackpad, strict=True):
        if not -1.0 <= v <= 1.0:
            raise row.error(name, f"trackpad coordinate must lie in [-1, 1], got {v}")
    p_hmd = q_hmd = None
    if has_hmd:
        present = [row.has(c) for c in HMD_COLUMNS]
        if any(present) and not all(present):
            missing = HMD_COLUMNS[present.index(False)]
            raise row.error(missing, "the HMD pose needs all seven values or none")
        if all(present):
            p_hmd, q_hmd = row.vector(HMD_COLUMNS[:3]), row.vector(HMD_COLUMNS[3:])
            problem = pose_problem(p_hmd, q_hmd, "hmd")
            if problem is not None:
                raise row.error("hmd_q_w", problem)
            q_hmd = q_hmd / np.linalg.norm(q_hmd)
    return DeviceSample(
        t_s=t_s,
        p_tracker_controller=p,
        q_tracker_controller=q,
        tracking_valid=valid,
        trigger=trigger,
        trackpad=trackpad,
        trackpad_pressed=row.flag("trackpad_pressed"),
        select=row.integer_or_none("select"),
        grip_button=row.flag("grip"),
        p_tracker_hmd=p_hmd,
        q_tracker_hmd=q_hmd,
        invalid_reason=None if valid else "recorded as not tracked",
    )


def read_device_log(path: str | Path) -> list[DeviceSample]:
    """Load and validate a device log.

    Raises
    ------
    AssetError
        Missing file, missing or unknown columns, or a bad cell (message names line and column).
    """
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise AssetError(f"device log {path} does not exist") from None
    except UnicodeDecodeError as exc:
        raise AssetError(f"device log {path} is not UTF-8 text ({exc})") from None
    lines = [
        (i + 1, line) for i, line in enumerate(text.splitlines()) if line.strip() and not line.startswith("#")
    ]
    if not lines:
        raise AssetError(f"{path}: no header line; expected the columns {', '.join(REQUIRED_COLUMNS)}")
    header_line, header_text = lines[0]
    header = [h.strip() for h in next(csv.reader([header_text]))]
    missing = [c for c in REQUIRED_COLUMNS if c not in header]
    unknown = [c for c in header if c not in ALL_COLUMNS]
    if missing or unknown or len(set(header)) != len(header):
        raise AssetError(
            f"{path}, line {header_line}: bad header (missing {missing}, unknown {unknown}); "
            f"required columns {list(REQUIRED_COLUMNS)}, optional {list(BUTTON_COLUMNS + HMD_COLUMNS)}"
        )
    hmd_cols = [c for c in HMD_COLUMNS if c in header]
    if hmd_cols and len(hmd_cols) != len(HMD_COLUMNS):
        raise AssetError(
            f"{path}, line {header_line}: HMD columns must be all of {list(HMD_COLUMNS)} or none"
        )
    samples: list[DeviceSample] = []
    for line_no, cells in zip((n for n, _ in lines[1:]), csv.reader(t for _, t in lines[1:]), strict=True):
        row = _RowReader(path, line_no, header, cells)
        sample = _parse_row(row, bool(hmd_cols))
        if samples and not sample.t_s > samples[-1].t_s:
            raise row.error("t_s", f"time {sample.t_s} s does not increase (previous {samples[-1].t_s} s)")
        samples.append(sample)
    if not samples:
        raise AssetError(f"{path}: the log has a header but no samples")
    return samples


class ReplayDevice:
    """Plays a device log back as an :class:`~sharedgrasp.teleop.devices.InputDevice`.

    ``read(t)`` returns the pose at recorded time ``t - t_offset_s``: position interpolated
    linearly and orientation by spherical linear interpolation (scipy ``Slerp``) between the
    two neighbouring samples when both are valid; otherwise the previous sample as recorded
    (so gaps in tracking stay gaps). Buttons hold the previous sample's values; a recorded
    ``select`` event is delivered once, by the first read at or after its time. Before the
    first sample the device reports no tracking; after the last it holds the last sample and
    :attr:`done` is True.

    Parameters
    ----------
    source : path or sequence of DeviceSample
        A device log file (see :func:`read_device_log`) or samples already in memory.
    t_offset_s : float
        Device time minus recorded time [s].
    """

    def __init__(self, source: str | Path | Sequence[DeviceSample], *, t_offset_s: float = 0.0):
        self.samples = read_device_log(source) if isinstance(source, (str, Path)) else list(source)
        if not self.samples:
            raise DeviceError("a replay needs at least one sample")
        self.t_offset_s = float(t_offset_s)
        self._t = np.array([s.t_s for s in self.samples])
        if np.any(np.diff(self._t) <= 0):
            raise DeviceError("replay samples must have strictly increasing time stamps")
        self._valid = np.array([s.tracking_valid for s in self.samples])
        self._p = np.array([s.p_tracker_controller for s in self.samples])
        valid_idx = np.flatnonzero(self._valid)
        self._slerp = None
        if len(valid_idx) >= 2:
            quats = np.array([self.samples[i].q_tracker_controller for i in valid_idx])
            self._slerp = Slerp(self._t[valid_idx], Rotation.from_quat(quats))
        self._next_select = 0
        self._t_last_read = -math.inf

    @property
    def duration_s(self) -> float:
        return float(self._t[-1] - self._t[0])

    @property
    def done(self) -> bool:
        return self._t_last_read - self.t_offset_s >= self._t[-1]

    def read(self, t_s: float) -> DeviceSample:
        if t_s < self._t_last_read:
            raise DeviceError(f"read times must not decrease: {t_s} s after {self._t_last_read} s")
        self._t_last_read = t_s
        t_rec = t_s - self.t_offset_s
        i = int(np.searchsorted(self._t, t_rec, side="right")) - 1
        if i < 0:
            first = self.samples[0]
            return first.replace(
                t_s=t_s, tracking_valid=False, select=None, invalid_reason="before the recording starts"
            )
        base = self.samples[i]
        select = self._take_select(i)
        changes: dict[str, object] = {"t_s": t_s, "select": select}
        if t_rec > self._t[i] and i + 1 < len(self.samples) and self._valid[i] and self._valid[i + 1]:
            w = (t_rec - self._t[i]) / (self._t[i + 1] - self._t[i])
            changes["p_tracker_controller"] = (1.0 - w) * self._p[i] + w * self._p[i + 1]
            assert self._slerp is not None
            changes["q_tracker_controller"] = self._slerp([t_rec]).as_quat()[0]
        return base.replace(**changes)

    def _take_select(self, i: int) -> int | None:
        """The first recorded select event at or before sample ``i`` not yet delivered."""
        select = None
        while self._next_select <= i:
            s = self.samples[self._next_select].select
            self._next_select += 1
            if s is not None:
                select = s
                break
        return select

    def close(self) -> None:
        """Nothing to release."""
