"""``run --device NAME``: which input device drives a session, built once the session exists.

Each device but the simulated operator is made by a factory that :class:`~sharedgrasp.pipeline.Session`
calls with itself (``Session(config, seed, device=factory)``): a desk or VR device starts its
virtual or tracked hand where the session anchored the motion mapping (the arm's home pose),
moves along the mapping's tracker calibration, and numbers targets as the session's controller
does. A person driving needs to see the condition's view: the keyboard opens the operator's
window (:mod:`sharedgrasp.teleop.window`), the SpaceMouse and OpenVR devices open it too when a
display is there; under SC and HMD the OpenVR device shows the window's frames in the headset too.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field

from sharedgrasp.errors import ConfigError, DeviceError

log = logging.getLogger(__name__)

# Name -> one-line description; the one list of ``--device`` choices.
DEVICES: dict[str, str] = {
    "simulated": "the simulated operator (default)",
    "keyboard": "keyboard and mouse in the view window (and the pybullet GUI with --gui)",
    "spacemouse": "a 3Dconnexion SpaceMouse (extra: spacemouse)",
    "openvr": "an HTC Vive / SteamVR controller and headset (extra: openvr)",
}


@dataclass
class DeviceChoice:
    """Builds the device ``name`` for a session and keeps the operator's window it opened.

    Parameters
    ----------
    name : str
        A key of :data:`DEVICES`.
    condition : str
        The run's condition (which view the window shows).
    gui : bool
        The session runs the pybullet GUI (its key queue is read too).
    window_config : WindowConfig or None
    """

    name: str
    condition: str
    gui: bool = False
    window_config: object = None
    window: object = field(default=None, init=False)
    headset: object = field(default=None, init=False)  # the compositor's submitter (OpenVR, stereo)
    device: object = field(default=None, init=False)
    _hardware: object = field(default=None, init=False, repr=False)
    _release: object = field(default=None, init=False, repr=False)

    def __post_init__(self) -> None:
        if self.name not in DEVICES:
            raise ConfigError(f"unknown device {self.name!r}; valid: {sorted(DEVICES)}")

    @property
    def simulated(self) -> bool:
        return self.name == "simulated"

    @property
    def head_follows_headset(self) -> bool:
        """The device's headset pose is the operator's head (OpenVR): the session's robot head
        follows it under SC and HMD (:class:`~sharedgrasp.pipeline.Session`)."""
        return self.name == "openvr"

    def open(self) -> None:
        """Open the hardware before the session is built (perception takes seconds), so a missing
        display, library or device fails at once with a one-line reason (DeviceError)."""
        from sharedgrasp.teleop.window import check_display

        if self.name == "keyboard":
            check_display()
        elif self.name == "spacemouse":
            from sharedgrasp.teleop.spacemouse import open_spacemouse

            self._hardware = open_spacemouse()
            self._release = self._hardware.close
        elif self.name == "openvr":
            import openvr

            from sharedgrasp.teleop.openvr_device import open_openvr

            self._hardware = open_openvr()
            self._release = openvr.shutdown

    def factory(self):
        """``None`` for the simulated operator, else ``session -> InputDevice``."""
        return None if self.simulated else self._build_and_keep

    def _build_and_keep(self, session):
        self.device = self._build(session)
        return self.device

    def _build(self, session):
        from sharedgrasp.teleop.rate_control import WallClock

        p_hand, q_hand = session.loop.mapper.inverse(session.T_home)  # where the mapping is anchored
        R_base_tracker = session.loop.mapper.R_base_tracker
        n_targets = max(1, len(session.loop.controller.targets))
        if self.name == "keyboard":
            from sharedgrasp.teleop.keyboard import KeyboardDevice, PybulletKeySource

            sources = [self._open_window(session)]
            if self.gui:
                sources.append(PybulletKeySource(session.world.client))
            return KeyboardDevice(sources, p_hand, q_hand, R_base_tracker, clock=WallClock())
        if self._hardware is None:
            self.open()
        self._open_window_if_display(session)
        if self.name == "spacemouse":
            from sharedgrasp.teleop.spacemouse import SpaceMouseDevice

            return SpaceMouseDevice(
                self._hardware, p_hand, q_hand, R_base_tracker, n_targets, clock=WallClock()
            )
        import openvr

        from sharedgrasp.teleop.openvr_device import OpenVrDevice

        self._show_in_headset()
        return OpenVrDevice(self._hardware, n_targets, clock=WallClock(), shutdown=openvr.shutdown)

    def _show_in_headset(self) -> None:
        """Under SC and HMD (the stereo view), every frame the window renders also goes to the
        headset through OpenVR's compositor (:mod:`sharedgrasp.teleop.openvr_compositor`); the
        window then mirrors the headset. Without the window, or without glfw, PyOpenGL or an
        OpenGL context, the headset shows nothing and the session goes on (logged)."""
        from sharedgrasp.pipeline import CONDITION_DISPLAY

        if CONDITION_DISPLAY[self.condition] != "stereo":
            return
        if self.window is None:
            log.warning("the headset shows nothing: its frames are the view window's, which did not open")
            return
        from sharedgrasp.teleop.openvr_compositor import HeadsetView, open_headset_submitter

        try:
            self.headset = open_headset_submitter()
        except DeviceError as exc:
            log.warning("the headset shows nothing: %s", exc)
            return
        self.window.view = HeadsetView(self.window.view, self.headset)

    def _legend(self) -> list[str]:
        if self.name == "keyboard":
            from sharedgrasp.teleop.keyboard import legend_lines

            return legend_lines()
        if self.name == "spacemouse":
            from sharedgrasp.teleop.spacemouse import LEGEND
        else:
            from sharedgrasp.teleop.openvr_device import LEGEND
        return LEGEND

    def _open_window(self, session):
        from sharedgrasp.teleop.window import open_view_window

        legend = self._legend()
        self.window = open_view_window(
            session.robot, self.condition, legend, self.window_config, ee_frame=session.arm.ee_frame
        )
        return self.window

    def _open_window_if_display(self, session) -> None:
        try:
            self._open_window(session)
        except DeviceError as exc:
            log.warning("no view window: %s", exc)

    def close(self) -> None:
        """Release the headset's textures, the device (a SpaceMouse, OpenVR) and the window."""
        if self.headset is not None:
            self.headset.close()
            self.headset = None
        if self.device is not None:
            self.device.close()
            self.device = None
        elif self._release is not None:  # opened, the session failed before building the device
            self._release()
        self._hardware = self._release = None
        if self.window is not None:
            self.window.close()
            self.window = None
