"""Device logs: write/read round trip, replay interpolation, corrupt files."""

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from sharedgrasp.errors import AssetError, DeviceError
from sharedgrasp.messages import DeviceSample
from sharedgrasp.teleop.devices import InputDevice
from sharedgrasp.teleop.replay import ReplayDevice, read_device_log, write_device_log


def recording(n=40, seed=0):
    rng = np.random.default_rng(seed)
    samples = []
    for i in range(n):
        valid = i not in (10, 11)
        p = rng.normal(size=3) if valid or i == 10 else [math.nan] * 3
        q = Rotation.from_rotvec(rng.normal(size=3)).as_quat()
        hmd = {"p_tracker_hmd": rng.normal(size=3), "q_tracker_hmd": [0, 0, 0, 1.0]} if i % 2 else {}
        samples.append(
            DeviceSample(
                t_s=i / 90.0,
                p_tracker_controller=p,
                q_tracker_controller=q,
                tracking_valid=valid,
                trigger=float(rng.uniform()),
                trackpad=(float(rng.uniform(-1, 1)), 0.25),
                trackpad_pressed=i == 5,
                select=3 if i == 5 else None,
                grip_button=i > 30,
                **hmd,
            )
        )
    return samples


def same(a: DeviceSample, b: DeviceSample) -> bool:
    hmd = (a.p_tracker_hmd is None and b.p_tracker_hmd is None) or (
        np.array_equal(a.p_tracker_hmd, b.p_tracker_hmd) and np.array_equal(a.q_tracker_hmd, b.q_tracker_hmd)
    )
    return (
        a.t_s == b.t_s
        and np.array_equal(a.p_tracker_controller, b.p_tracker_controller, equal_nan=True)
        and np.allclose(a.q_tracker_controller, b.q_tracker_controller, atol=1e-15, equal_nan=True)
        and a.tracking_valid == b.tracking_valid
        and a.trigger == b.trigger
        and a.trackpad == b.trackpad
        and a.trackpad_pressed == b.trackpad_pressed
        and a.select == b.select
        and a.grip_button == b.grip_button
        and hmd
    )


def test_round_trip(tmp_path):
    samples = recording()
    path = write_device_log(tmp_path / "log.csv", samples)
    back = read_device_log(path)
    assert len(back) == len(samples)
    assert all(same(a, b) for a, b in zip(samples, back, strict=True))
    assert not list(tmp_path.glob(".*tmp"))


def test_replay_at_recorded_times_and_between(tmp_path):
    samples = recording()
    dev = ReplayDevice(write_device_log(tmp_path / "log.csv", samples), t_offset_s=2.0)
    assert isinstance(dev, InputDevice)
    before = dev.read(1.0)
    assert not before.tracking_valid and "before" in before.invalid_reason
    i = 20
    at = dev.read(2.0 + samples[i].t_s)
    assert np.allclose(at.p_tracker_controller, samples[i].p_tracker_controller, atol=1e-12)
    # A third of the way to the next sample: linear position, slerp orientation.
    t_mid = 2.0 + samples[i].t_s + (samples[i + 1].t_s - samples[i].t_s) / 3
    mid = dev.read(t_mid)
    p_expected = (
        samples[i].p_tracker_controller
        + (samples[i + 1].p_tracker_controller - samples[i].p_tracker_controller) / 3
    )
    assert np.allclose(mid.p_tracker_controller, p_expected, atol=1e-12)
    r0, r1 = (
        Rotation.from_quat(samples[i].q_tracker_controller),
        Rotation.from_quat(samples[i + 1].q_tracker_controller),
    )
    r_expected = r0 * Rotation.from_rotvec((r0.inv() * r1).as_rotvec() / 3)  # geodesic at 1/3
    assert (Rotation.from_quat(mid.q_tracker_controller) * r_expected.inv()).magnitude() < 1e-9
    assert mid.t_s == t_mid and mid.trigger == samples[i].trigger  # buttons hold
    dev.read(2.0 + samples[-1].t_s + 1.0)
    assert dev.done


def test_gaps_stay_gaps_and_select_is_delivered_once():
    samples = recording()
    dev = ReplayDevice(samples)
    reads = [dev.read(t) for t in np.arange(0.0, samples[-1].t_s, 0.004)]
    assert [r.select for r in reads if r.select is not None] == [3]
    in_gap = [r for r in reads if samples[10].t_s <= r.t_s < samples[12].t_s]
    assert in_gap and not any(r.tracking_valid for r in in_gap)
    # Between the last valid sample before the gap and the gap there is no interpolation.
    before_gap = [r for r in reads if samples[9].t_s < r.t_s < samples[10].t_s]
    assert all(np.array_equal(r.p_tracker_controller, samples[9].p_tracker_controller) for r in before_gap)
    with pytest.raises(DeviceError, match="must not decrease"):
        dev.read(0.0)


def write_lines(path, lines):
    path.write_text("\n".join(lines) + "\n")
    return path


HEADER = "t_s,p_x,p_y,p_z,q_x,q_y,q_z,q_w,valid,trigger"


@pytest.mark.parametrize(
    ("rows", "line", "column", "message"),
    [
        (["0.0,0,0,0,0,0,0,1,1,0", "0.1,0,abc,0,0,0,0,1,1,0"], 3, "p_y", "expected a number"),
        (["0.0,0,0,0,0,0,0,1,1,0", "0.0,0,0,0,0,0,0,1,1,0"], 3, "t_s", "does not increase"),
        (["0.0,0,0,0,0,0,0.5,1,1,0"], 2, "q_w", "norm"),
        (["0.0,0,0,nan,0,0,0,1,1,0"], 2, "p_z", "finite"),
        (["0.0,0,0,0,0,0,0,1,2,0"], 2, "valid", "0 or 1"),
        (["0.0,0,0,0,0,0,0,1,1,1.5"], 2, "trigger", "[0, 1]"),
        (["0.0,0,0,0,0,0,0,1,1"], 2, None, "expected 10 cells"),
    ],
)
def test_corrupt_files_name_line_and_column(tmp_path, rows, line, column, message):
    path = write_lines(tmp_path / "bad.csv", [HEADER, *rows])
    with pytest.raises(AssetError) as err:
        read_device_log(path)
    text = str(err.value)
    assert f"line {line}" in text and message in text
    if column:
        assert f"column '{column}'" in text


def test_bad_headers_and_files(tmp_path):
    with pytest.raises(AssetError, match="does not exist"):
        read_device_log(tmp_path / "missing.csv")
    with pytest.raises(AssetError, match=r"line 2: bad header .*missing \['trigger'\]"):
        read_device_log(write_lines(tmp_path / "a.csv", ["# comment", HEADER.replace(",trigger", "")]))
    with pytest.raises(AssetError, match=r"unknown \['speed'\]"):
        read_device_log(write_lines(tmp_path / "b.csv", [HEADER + ",speed"]))
    with pytest.raises(AssetError, match="no samples"):
        read_device_log(write_lines(tmp_path / "c.csv", [HEADER]))


def test_failed_write_leaves_no_file(tmp_path):
    good = write_device_log(tmp_path / "log.csv", recording(5))
    content = good.read_text()
    bad = [DeviceSample(0.0, [0, 0, 0], [0, 0, 0, 1]), DeviceSample(0.0, [0, 0, 0], [0, 0, 0, 1])]
    with pytest.raises(DeviceError, match="does not follow"):
        write_device_log(good, bad)
    assert good.read_text() == content
    assert sorted(p.name for p in tmp_path.iterdir()) == ["log.csv"]


@pytest.mark.parametrize(
    ("sample", "message"),
    [
        (DeviceSample(0.0, [0, math.nan, 0], [0, 0, 0, 1]), "marked valid"),
        (DeviceSample(0.0, [0, 0, 0], [0, 0, 0, 1], trigger=math.nan), "trigger"),
        (DeviceSample(0.0, [0, 0, 0], [0, 0, 0, 1], trackpad=(2.0, 0.0)), "trackpad"),
    ],
)
def test_samples_that_would_not_load_back_are_refused(tmp_path, sample, message):
    with pytest.raises(DeviceError, match=message):
        write_device_log(tmp_path / "log.csv", [sample])
    assert not list(tmp_path.iterdir())
