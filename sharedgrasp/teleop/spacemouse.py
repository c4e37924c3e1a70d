"""A 3Dconnexion SpaceMouse as an input device: rate control to a hand pose, buttons to trigger and select.

Through ``pyspacemouse`` (optional extra ``spacemouse``; it talks HID through easyhid, which needs
the system library ``libhidapi-hidraw0``). A SpaceMouse sends HID reports of a report id and
three little-endian int16: id 1 translation (x, y, z), id 2 rotation (rx, ry, rz), id 3 buttons
(a bit mask); 350 is full deflection. pyspacemouse parses them into axes in [-1, 1]; it is opened
in its ``HID_Z_UP`` convention (x right, y away from the user, z up; rotations about those axes,
right-handed), which this module maps onto the robot base axes as the operator faces the robot's
view: push away = forward (+x), push right = right (-y), lift = up (+z).

Buttons: the left button is the trigger (a latch: press to pull, press again to release), the
right button selects the next target (1, 2, ..., wrapping around).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from sharedgrasp.errors import ConfigError, DeviceError
from sharedgrasp.messages import DeviceSample
from sharedgrasp.teleop.rate_control import RateControlledPose, RateLimits, WallClock

EXTRA_HINT = "pip install 'sharedgrasp[spacemouse]' (and the system library libhidapi-hidraw0)"
# One HID report per read: translation and rotation arrive in separate reports, so each control
# tick drains a few (a SpaceMouse sends about 125 reports/s; a non-blocking read of an empty
# queue returns at once).
READS_PER_TICK = 4
TRIGGER_BUTTON, SELECT_BUTTON = 0, 1
LEGEND = [
    "push, pull, lift: move the hand   tilt, twist: turn it",
    "left button: trigger (press to pull, again to release)   right button: next target",
]


class SpaceMouseState(Protocol):
    """What ``pyspacemouse``'s device ``read()`` returns (HID_Z_UP convention, axes in [-1, 1])."""

    x: float
    y: float
    z: float
    roll: float
    pitch: float
    yaw: float
    buttons: list


class SpaceMouseReader(Protocol):
    def read(self) -> SpaceMouseState: ...

    def close(self) -> None: ...


@dataclass(frozen=True)
class SpaceMouseConfig:
    """``deadzone``: deflection below which an axis reads as 0 (a SpaceMouse at rest drifts by a
    few counts of 350); above it the axis is rescaled to reach 1 at full deflection."""

    deadzone: float = 0.08
    limits: RateLimits = field(default_factory=RateLimits)

    def validate(self) -> None:
        if not 0.0 <= self.deadzone < 1.0:
            raise ConfigError(f"deadzone must be in [0, 1), got {self.deadzone}")
        self.limits.validate()


def _dead(value: float, deadzone: float) -> float:
    magnitude = abs(value) - deadzone
    return 0.0 if magnitude <= 0 else math.copysign(magnitude / (1.0 - deadzone), value)


def base_twist(state: SpaceMouseState, deadzone: float) -> tuple[np.ndarray, np.ndarray]:
    """(linear, angular) unit command along the base axes from a HID_Z_UP state.

    Device x right, y forward, z up -> base forward = device y, base left = -device x, up = z; the
    same for the rotations about those axes (roll about device x, pitch about device y).
    """
    d = [_dead(float(v), deadzone) for v in (state.x, state.y, state.z, state.roll, state.pitch, state.yaw)]
    x, y, z, roll, pitch, yaw = d
    return np.array([y, -x, z]), np.array([pitch, -roll, yaw])


def open_spacemouse() -> SpaceMouseReader:
    """The first connected SpaceMouse; DeviceError saying what is missing otherwise."""
    try:
        import pyspacemouse
    except ImportError as exc:  # easyhid raises ImportError/OSError without libhidapi
        raise DeviceError(f"the spacemouse device needs pyspacemouse: {EXTRA_HINT} ({exc})") from None
    except OSError as exc:
        raise DeviceError(f"pyspacemouse cannot load the HID library: {EXTRA_HINT} ({exc})") from None
    try:
        return pyspacemouse.open(axis_convention=pyspacemouse.AxisConvention.HID_Z_UP)
    except (RuntimeError, ValueError, OSError) as exc:
        raise DeviceError(
            f"no SpaceMouse found ({exc}); connect one, or check its udev permissions"
        ) from None


class SpaceMouseDevice:
    """A SpaceMouse as an :class:`InputDevice`, paced to wall time.

    Parameters
    ----------
    reader : SpaceMouseReader
        An open pyspacemouse device (:func:`open_spacemouse`), or anything with the same ``read``.
    p_tracker_controller, q_tracker_controller, R_base_tracker
        Start pose of the virtual controller (tracker frame) and the mapping's calibration.
    n_targets : int
        How many targets the select button cycles through.
    config : SpaceMouseConfig
    clock : WallClock or None
        None: no pacing (for tests feeding recorded reports as fast as they come).
    """

    def __init__(
        self,
        reader: SpaceMouseReader,
        p_tracker_controller: np.ndarray,
        q_tracker_controller: np.ndarray,
        R_base_tracker: np.ndarray,
        n_targets: int,
        config: SpaceMouseConfig | None = None,
        clock: WallClock | None = None,
    ):
        self.config = config or SpaceMouseConfig()
        self.config.validate()
        if n_targets < 1:
            raise ConfigError(f"n_targets must be >= 1, got {n_targets}")
        self.reader = reader
        self.n_targets = n_targets
        self.hand = RateControlledPose(
            p_tracker_controller, q_tracker_controller, R_base_tracker, self.config.limits
        )
        self.clock = clock
        self.trigger_pulled = False
        self.target = 0  # last selected number, 0 = none yet
        self._buttons_before = [0, 0]

    @property
    def done(self) -> bool:
        """A SpaceMouse has no finish button: the session ends at its task or time limit."""
        return False

    def read(self, t_s: float) -> DeviceSample:
        if self.clock is not None:
            self.clock.wait_until(t_s)
        state = None
        for _ in range(READS_PER_TICK):
            state = self.reader.read()
        self.hand.advance_to(t_s, *base_twist(state, self.config.deadzone))
        buttons = [int(b) for b in list(state.buttons)[:2]] + [0] * max(0, 2 - len(state.buttons))
        pressed = [now and not before for now, before in zip(buttons, self._buttons_before, strict=True)]
        self._buttons_before = buttons
        if pressed[TRIGGER_BUTTON]:
            self.trigger_pulled = not self.trigger_pulled
        select = None
        if pressed[SELECT_BUTTON]:
            self.target = self.target % self.n_targets + 1
            select = self.target
        return self.hand.sample(t_s, trigger=1.0 if self.trigger_pulled else 0.0, select=select)

    def close(self) -> None:
        self.reader.close()
