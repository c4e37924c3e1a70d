"""The HMD condition's stereo view in an OpenVR headset, through the runtime's compositor.

Each view frame's left and right images go to ``IVRCompositor.submit`` as OpenGL textures
(``Texture_t``: the GL texture id, ``TextureType_OpenGL``, ``ColorSpace_Gamma``: the images are
sRGB-encoded 8-bit RGB), one per eye, after ``waitGetPoses`` (the compositor takes a frame only
from a scene application, ``VRApplication_Scene``, as :func:`~sharedgrasp.teleop.openvr_device.open_openvr`
initialises it, that has waited for its poses since the last submit). The textures live in an
OpenGL context of a hidden ``glfw`` window, written with PyOpenGL; extra ``openvr``.

Orientation: an OpenGL texture's first row is the bottom of the picture, an image array's first
row its top, so an image is uploaded bottom row first (:meth:`EyeTextures.upload`) and read back
top row first (:func:`texture_image`).

The ZED Mini's image fills each eye's whole field of view as the compositor maps a texture (the
paper shows the camera's images in the Vive as they are); it is not re-projected to the headset's
own lens field of view. The images come at the view's frame rate (``--view-fps``), the compositor
re-shows the last one in between.
"""

from __future__ import annotations

import logging
from typing import Protocol

import numpy as np

from sharedgrasp.errors import DeviceError, InputError
from sharedgrasp.teleop.views import View, ViewOverlay

log = logging.getLogger(__name__)

GL_HINT = "pip install 'sharedgrasp[openvr]' (glfw, PyOpenGL) and run on a display with OpenGL"


class Compositor(Protocol):
    """The part of ``openvr.IVRCompositor`` used here (a recording fake in tests)."""

    def waitGetPoses(self, renderPoseArray, gamePoseArray): ...

    def submit(self, eye, texture, bounds=None, submitFlags=0) -> None: ...


def _import_gl():
    """``(glfw, OpenGL.GL)``, or DeviceError naming the extra."""
    try:
        import glfw
        from OpenGL import GL
    except ImportError as exc:  # PyOpenGL also fails to import without a libGL
        raise DeviceError(f"the headset view needs glfw and PyOpenGL ({exc}): {GL_HINT}") from None
    return glfw, GL


class GlContext:
    """An OpenGL context of a hidden glfw window (the compositor reads textures from it)."""

    def __init__(self):
        glfw, self.GL = _import_gl()
        self._glfw = glfw
        self.window = None
        try:
            started = glfw.init()
        except glfw.GLFWError as exc:
            started, why = False, str(exc)
        else:
            why = "no display?"
        if not started:
            raise DeviceError(f"glfw cannot start ({why}): {GL_HINT}")
        glfw.window_hint(glfw.VISIBLE, glfw.FALSE)
        try:
            self.window = glfw.create_window(16, 16, "sharedgrasp headset view", None, None)
        except glfw.GLFWError:
            self.window = None
        if not self.window:
            glfw.terminate()
            self.window = None
            raise DeviceError(f"glfw cannot create an OpenGL context: {GL_HINT}")
        self.make_current()

    def make_current(self) -> None:
        self._glfw.make_context_current(self.window)

    def close(self) -> None:
        if self.window is not None:
            self._glfw.destroy_window(self.window)
            self._glfw.terminate()
            self.window = None


class EyeTextures:
    """Two RGBA8 textures, the left and the right eye's, in ``context``."""

    def __init__(self, context: GlContext):
        self.context = context
        GL = context.GL
        self.ids = [int(t) for t in GL.glGenTextures(2)]
        self._size: list[tuple[int, int] | None] = [None, None]
        for texture in self.ids:
            GL.glBindTexture(GL.GL_TEXTURE_2D, texture)
            GL.glTexParameteri(GL.GL_TEXTURE_2D, GL.GL_TEXTURE_MIN_FILTER, GL.GL_LINEAR)
            GL.glTexParameteri(GL.GL_TEXTURE_2D, GL.GL_TEXTURE_MAG_FILTER, GL.GL_LINEAR)
            GL.glTexParameteri(GL.GL_TEXTURE_2D, GL.GL_TEXTURE_WRAP_S, GL.GL_CLAMP_TO_EDGE)
            GL.glTexParameteri(GL.GL_TEXTURE_2D, GL.GL_TEXTURE_WRAP_T, GL.GL_CLAMP_TO_EDGE)

    def upload(self, eye_index: int, image_rgb: np.ndarray) -> int:
        """Write an RGB image (H, W, 3) uint8, top row first, into eye ``eye_index``'s texture
        (0 left, 1 right), bottom row first as OpenGL wants it; returns the texture id."""
        image = np.asarray(image_rgb)
        if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
            raise InputError(f"eye image must be (H, W, 3) uint8, got {image.shape} {image.dtype}")
        GL = self.context.GL
        self.context.make_current()
        height, width = image.shape[:2]
        pixels = np.ascontiguousarray(image[::-1])
        GL.glBindTexture(GL.GL_TEXTURE_2D, self.ids[eye_index])
        GL.glPixelStorei(GL.GL_UNPACK_ALIGNMENT, 1)
        if self._size[eye_index] != (width, height):
            GL.glTexImage2D(
                GL.GL_TEXTURE_2D, 0, GL.GL_RGBA8, width, height, 0, GL.GL_RGB, GL.GL_UNSIGNED_BYTE, pixels
            )
            self._size[eye_index] = (width, height)
        else:
            GL.glTexSubImage2D(
                GL.GL_TEXTURE_2D, 0, 0, 0, width, height, GL.GL_RGB, GL.GL_UNSIGNED_BYTE, pixels
            )
        return self.ids[eye_index]

    def close(self) -> None:
        if self.ids:
            self.context.make_current()
            self.context.GL.glDeleteTextures(self.ids)
            self.ids = []


def texture_image(context: GlContext, texture_id: int) -> np.ndarray:
    """An RGB texture's content as an image (H, W, 3) uint8, top row first (``glGetTexImage``)."""
    GL = context.GL
    context.make_current()
    GL.glBindTexture(GL.GL_TEXTURE_2D, texture_id)
    GL.glPixelStorei(GL.GL_PACK_ALIGNMENT, 1)
    width = GL.glGetTexLevelParameteriv(GL.GL_TEXTURE_2D, 0, GL.GL_TEXTURE_WIDTH)
    height = GL.glGetTexLevelParameteriv(GL.GL_TEXTURE_2D, 0, GL.GL_TEXTURE_HEIGHT)
    data = GL.glGetTexImage(GL.GL_TEXTURE_2D, 0, GL.GL_RGB, GL.GL_UNSIGNED_BYTE)
    pixels = np.frombuffer(data, dtype=np.uint8).reshape(int(height), int(width), 3)
    return pixels[::-1].copy()


class HeadsetSubmitter:
    """Submits stereo pairs to an OpenVR compositor as OpenGL textures, one per eye.

    Parameters
    ----------
    compositor : Compositor
        ``openvr.VRCompositor()`` (OpenVR initialised as a scene application), or a fake.
    openvr : module
        The ``openvr`` module (its enums, ``Texture_t``, ``VRTextureBounds_t``, pose array type).
    context : GlContext
        Where the eye textures live.
    """

    def __init__(self, compositor: Compositor, openvr, context: GlContext):
        self.compositor = compositor
        self.openvr = openvr
        self.context = context
        self.textures = EyeTextures(context)
        self._eyes = (openvr.Eye_Left, openvr.Eye_Right)
        self._poses = (openvr.TrackedDevicePose_t * openvr.k_unMaxTrackedDeviceCount)()
        # The whole texture; pyopenvr passes the bounds by reference, so they must be given.
        self._bounds = openvr.VRTextureBounds_t(0.0, 0.0, 1.0, 1.0)
        self.frames = 0
        self.failures = 0

    def submit(self, left_rgb: np.ndarray, right_rgb: np.ndarray) -> bool:
        """Wait for the compositor's poses, then hand it the left and right images (H, W, 3)
        uint8; True if both were taken. A compositor error (another application has the focus,
        the headset went to sleep) is logged once and the session goes on."""
        ovr = self.openvr
        try:
            self.compositor.waitGetPoses(self._poses, None)
            for eye_index, (eye, image) in enumerate(zip(self._eyes, (left_rgb, right_rgb), strict=True)):
                texture = ovr.Texture_t()
                texture.handle = self.textures.upload(eye_index, image)
                texture.eType = ovr.TextureType_OpenGL
                texture.eColorSpace = ovr.ColorSpace_Gamma
                self.compositor.submit(eye, texture, self._bounds)
        except ovr.OpenVRError as exc:
            if self.failures == 0:
                log.warning(
                    "the headset compositor refused a frame (%s); the view window still shows it", exc
                )
            self.failures += 1
            return False
        self.context.GL.glFlush()  # start the transfer now (IVRCompositor::Submit's advice)
        self.frames += 1
        return True

    def submit_side_by_side(self, image_rgb: np.ndarray) -> bool:
        """Submit an HMD view frame (left eye | right eye, :func:`~sharedgrasp.teleop.views.hmd_image`)."""
        width = image_rgb.shape[1]
        if width % 2:
            raise InputError(f"a side-by-side stereo frame has an even width, got {width} px")
        return self.submit(image_rgb[:, : width // 2], image_rgb[:, width // 2 :])

    def close(self) -> None:
        self.textures.close()
        self.context.close()


class HeadsetView:
    """A stereo :class:`~sharedgrasp.teleop.views.View` whose every rendered frame also goes to
    the headset: the operator's window mirrors what the headset shows, rendered once."""

    def __init__(self, view: View, submitter: HeadsetSubmitter):
        self.view = view
        self.submitter = submitter

    @property
    def frame_size(self) -> tuple[int, int]:
        return self.view.frame_size

    def render(self, overlay: ViewOverlay) -> np.ndarray:
        image = self.view.render(overlay)
        self.submitter.submit_side_by_side(image)
        return image


def open_headset_submitter() -> HeadsetSubmitter:
    """The compositor of the running OpenVR runtime (``openvr.init`` already called) with an
    OpenGL context; DeviceError with a one-line reason when glfw, PyOpenGL or a display is missing."""
    import openvr

    context = GlContext()
    try:
        compositor = openvr.VRCompositor()
    except openvr.OpenVRError as exc:
        context.close()
        raise DeviceError(f"OpenVR has no compositor ({type(exc).__name__}): is SteamVR running?") from None
    return HeadsetSubmitter(compositor, openvr, context)
