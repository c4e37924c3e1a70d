"""The HMD view handed to OpenVR's compositor as OpenGL textures, under a real OpenGL context.

No headset or SteamVR runtime is here: a fake compositor records each submit and reads the
submitted texture back with ``glGetTexImage`` at that moment; the textures live in a hidden glfw
window's context on the display (a private Xvfb when none is set).
"""

from __future__ import annotations

import os
import shutil
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest

openvr = pytest.importorskip("openvr", reason="needs pyopenvr: pip install 'sharedgrasp[openvr]'")
pytest.importorskip("glfw", reason="needs glfw: pip install 'sharedgrasp[openvr]'")
try:
    from OpenGL import GL  # noqa: F401
except ImportError as exc:  # PyOpenGL missing, or no libGL to load
    pytest.skip(f"needs PyOpenGL with a libGL: {exc}", allow_module_level=True)

from sharedgrasp.teleop.openvr_compositor import (  # noqa: E402
    GlContext,
    HeadsetSubmitter,
    HeadsetView,
    texture_image,
)
from sharedgrasp.teleop.views import ViewOverlay  # noqa: E402


def _free_display() -> int:
    for number in range(140, 240):
        if not Path(f"/tmp/.X{number}-lock").exists() and not Path(f"/tmp/.X11-unix/X{number}").exists():
            return number
    pytest.skip("no free X display number for Xvfb")


@pytest.fixture(scope="module")
def gl():
    """An OpenGL context on the display, or on an Xvfb started for this module."""
    xvfb, previous = None, os.environ.get("DISPLAY")
    if not previous:
        if shutil.which("Xvfb") is None:
            pytest.skip("no display and no Xvfb (apt: xvfb) for an OpenGL context")
        number = _free_display()
        xvfb = subprocess.Popen(
            ["Xvfb", f":{number}", "-screen", "0", "640x480x24", "-nolisten", "tcp"],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
        deadline = time.monotonic() + 20.0
        while not Path(f"/tmp/.X11-unix/X{number}").exists() and time.monotonic() < deadline:
            time.sleep(0.05)
        os.environ["DISPLAY"] = f":{number}"
    try:
        context = GlContext()
    except Exception as exc:
        _restore(xvfb, previous)
        pytest.skip(f"no OpenGL context: {exc}")
    yield context
    context.close()
    _restore(xvfb, previous)


def _restore(xvfb, previous_display) -> None:
    if xvfb is not None:
        xvfb.kill()
        xvfb.wait()
        os.environ.pop("DISPLAY", None)
    if previous_display:
        os.environ["DISPLAY"] = previous_display


class _RecordingCompositor:
    """``IVRCompositor`` that records the calls and each submitted texture's content."""

    def __init__(self, context: GlContext, refuse: Exception | None = None):
        self.context = context
        self.calls: list[str] = []
        self.submitted: list[dict] = []
        self.refuse = refuse

    def waitGetPoses(self, renderPoseArray, gamePoseArray):
        self.calls.append("waitGetPoses")
        return renderPoseArray, gamePoseArray

    def submit(self, eye, texture, bounds=None, submitFlags=0):
        if self.refuse is not None:
            raise self.refuse
        self.calls.append(f"submit {int(eye)}")
        self.submitted.append(
            {
                "eye": int(eye),
                "handle": int(texture.handle),
                "type": int(texture.eType),
                "color_space": int(texture.eColorSpace),
                "bounds": (bounds.uMin, bounds.vMin, bounds.uMax, bounds.vMax),
                "image": texture_image(self.context, int(texture.handle)),
            }
        )


def _asymmetric(height: int, width: int, seed: int) -> np.ndarray:
    """An image no flip or mirror maps onto itself: noise, a red block top left, a ramp down."""
    rng = np.random.default_rng(seed)
    image = rng.integers(0, 256, size=(height, width, 3), dtype=np.uint8)
    image[: height // 4, : width // 5] = (255, 0, 0)
    image[:, -3:, 1] = np.linspace(0, 255, height, dtype=np.uint8)[:, None]
    return image


def test_a_texture_holds_the_image_bottom_row_first_and_reads_back_as_it_was(gl):
    from sharedgrasp.teleop.openvr_compositor import EyeTextures

    textures = EyeTextures(gl)
    image = _asymmetric(37, 53, seed=1)  # odd sizes: rows are not 4-byte aligned
    texture = textures.upload(0, image)
    raw = np.frombuffer(
        gl.GL.glGetTexImage(gl.GL.GL_TEXTURE_2D, 0, gl.GL.GL_RGB, gl.GL.GL_UNSIGNED_BYTE), np.uint8
    ).reshape(37, 53, 3)
    np.testing.assert_array_equal(raw[0], image[-1])  # OpenGL's first row: the picture's bottom
    np.testing.assert_array_equal(texture_image(gl, texture), image)
    replaced = _asymmetric(37, 53, seed=2)
    assert textures.upload(0, replaced) == texture  # same size: rewritten in place
    np.testing.assert_array_equal(texture_image(gl, texture), replaced)
    textures.close()


def test_each_frame_waits_for_poses_then_submits_both_eyes_as_gamma_opengl_textures(gl):
    compositor = _RecordingCompositor(gl)
    submitter = HeadsetSubmitter(compositor, openvr, gl)
    for frame in range(2):
        left, right = _asymmetric(24, 40, seed=10 + frame), _asymmetric(24, 40, seed=20 + frame)
        assert submitter.submit(left, right)
        first = compositor.submitted[-2:]
        np.testing.assert_array_equal(first[0]["image"], left)
        np.testing.assert_array_equal(first[1]["image"], right)
    assert compositor.calls == ["waitGetPoses", "submit 0", "submit 1"] * 2
    assert [s["eye"] for s in compositor.submitted] == [openvr.Eye_Left, openvr.Eye_Right] * 2
    assert {s["type"] for s in compositor.submitted} == {openvr.TextureType_OpenGL}
    assert {s["color_space"] for s in compositor.submitted} == {openvr.ColorSpace_Gamma}
    assert {s["bounds"] for s in compositor.submitted} == {(0.0, 0.0, 1.0, 1.0)}
    assert compositor.submitted[0]["handle"] != compositor.submitted[1]["handle"]
    assert submitter.frames == 2


def test_the_rendered_hmd_view_reaches_each_eye_unflipped(gl):
    from sharedgrasp.pipeline import RunConfig, Session
    from sharedgrasp.teleop.views import view_for_condition
    from sharedgrasp.teleop.window import ScaledZed

    session = Session(RunConfig(scenario="single", condition="hmd", max_duration_s=0.1), seed=1)
    try:
        compositor = _RecordingCompositor(gl)
        view = HeadsetView(
            view_for_condition("hmd", ScaledZed(session.robot, 0.2)), HeadsetSubmitter(compositor, openvr, gl)
        )
        frame = view.render(ViewOverlay(2, "direct"))
        half = frame.shape[1] // 2
        assert frame.shape[:2] == (view.frame_size[1], view.frame_size[0])
        left, right = compositor.submitted
        np.testing.assert_array_equal(left["image"], frame[:, :half])
        np.testing.assert_array_equal(right["image"], frame[:, half:])
        assert not np.array_equal(left["image"], right["image"])  # two viewpoints, 63 mm apart
    finally:
        session.close()


def test_a_refused_frame_is_logged_once_and_the_session_goes_on(gl, caplog):
    refusal = openvr.error_code.CompositorError_DoNotHaveFocus(101)
    submitter = HeadsetSubmitter(_RecordingCompositor(gl, refuse=refusal), openvr, gl)
    image = _asymmetric(8, 8, seed=3)
    assert not submitter.submit(image, image)
    assert not submitter.submit(image, image)
    assert submitter.failures == 2 and submitter.frames == 0
    assert sum("refused a frame" in r.message for r in caplog.records) == 1


def test_the_openvr_device_sends_the_windows_stereo_frames_to_the_headset(gl, monkeypatch):
    import sharedgrasp.teleop.openvr_compositor as compositor_module
    from sharedgrasp.experiments.device_choice import DeviceChoice

    submitters = []

    def fake_open():
        submitters.append(HeadsetSubmitter(_RecordingCompositor(gl), openvr, gl))
        return submitters[-1]

    monkeypatch.setattr(compositor_module, "open_headset_submitter", fake_open)

    class _Window:
        view = object()

    for condition, shown in (("hmd", True), ("sc", True), ("lcd", False)):
        choice = DeviceChoice("openvr", condition)
        choice.window = window = _Window()
        choice._show_in_headset()
        assert isinstance(window.view, HeadsetView) is shown, condition
        assert (choice.headset is not None) is shown
    assert len(submitters) == 2
