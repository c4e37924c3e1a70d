"""Keyboard and mouse through the pybullet GUI's own event queue: a desk operator's input device.

No extra dependency: the keys are read with ``p.getKeyboardEvents`` and the mouse with
``p.getMouseEvents`` on the session's GUI client, so this works wherever the pybullet GUI does
(in ``p.DIRECT`` both queues are empty), and through the operator's view window
(:class:`~sharedgrasp.teleop.window.ViewWindow`), whose keys arrive in the same format. The keys move a virtual controller at a fixed speed
along the robot base axes (:mod:`sharedgrasp.teleop.rate_control`); its pose enters the Kalman
filter and the motion mapping like a VR controller's.

pybullet reports each key as a bit set: ``KEY_IS_DOWN`` (1) while held, ``KEY_WAS_TRIGGERED`` (2)
on the poll where it went down, ``KEY_WAS_RELEASED`` (4) on the poll where it came up; a tap
shorter than one poll reads as 6. A movement key moves the hand while it is down, and for one
tick on a tap. :data:`KEYMAP` is the one table of keys; the on-screen legend is made from it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
import pybullet as p

from sharedgrasp.errors import DeviceError
from sharedgrasp.messages import DeviceSample
from sharedgrasp.teleop.rate_control import RateControlledPose, RateLimits, WallClock

KEY_IS_DOWN, KEY_WAS_TRIGGERED = p.KEY_IS_DOWN, p.KEY_WAS_TRIGGERED
MOUSE_BUTTON_EVENT, MOUSE_RIGHT_BUTTON = 2, 2  # p.getMouseEvents: event type, button index


@dataclass(frozen=True)
class Key:
    """One key binding: its code in pybullet's queue, its label and what it does."""

    code: int
    label: str
    action: str  # "move", "turn", "trigger", "select", "abort", "finish"
    axis: int = 0  # base axis 0/1/2 (x forward, y left, z up) of a move or turn
    sign: float = 0.0
    number: int = 0  # target number of a select key


def _rate(action: str, char: str, axis: int, sign: float) -> Key:
    return Key(ord(char), char, action, axis, sign)


# The one table of keys (translation and rotation along the robot base axes as seen from the
# robot's head camera: x forward, y left, z up).
KEYMAP: tuple[Key, ...] = (
    _rate("move", "w", 0, +1.0),
    _rate("move", "s", 0, -1.0),
    _rate("move", "a", 1, +1.0),
    _rate("move", "d", 1, -1.0),
    _rate("move", "r", 2, +1.0),
    _rate("move", "f", 2, -1.0),
    _rate("turn", "u", 0, +1.0),
    _rate("turn", "o", 0, -1.0),
    _rate("turn", "i", 1, +1.0),
    _rate("turn", "k", 1, -1.0),
    _rate("turn", "j", 2, +1.0),
    _rate("turn", "l", 2, -1.0),
    Key(p.B3G_SPACE, "space", "trigger"),
    *(Key(ord(str(n)), str(n), "select", number=n) for n in range(1, 10)),
    Key(ord("b"), "b", "abort"),
    Key(p.B3G_RETURN, "Enter", "finish"),
)
_BY_CODE = {key.code: key for key in KEYMAP}


def legend_lines() -> list[str]:
    """The on-screen legend of :data:`KEYMAP`, one line per group of keys."""

    def labels(action: str, axis: int | None = None) -> str:
        keys = [k for k in KEYMAP if k.action == action and (axis is None or k.axis == axis)]
        return "/".join(k.label for k in keys)

    return [
        f"move: {labels('move', 0)} fwd/back  {labels('move', 1)} left/right  {labels('move', 2)} up/down",
        f"turn: {labels('turn', 0)} roll  {labels('turn', 1)} pitch  {labels('turn', 2)} yaw",
        f"{labels('trigger')} or right click: trigger (press to pull, again to release)",
        f"{labels('select')[0]}-{labels('select')[-1]}: select target   {labels('abort')} (hold): abort   "
        f"{labels('finish')}: finish",
    ]


class KeyboardMapping:
    """Key and mouse events of one poll -> a :class:`DeviceSample` (no pybullet calls: testable).

    The trigger is a latch (space or a right click pulls it, the next press releases it), so a
    person need not hold a key while carrying an object. A digit selects that target once.
    """

    def __init__(self, hand: RateControlledPose):
        self.hand = hand
        self.trigger_pulled = False
        self.finished = False

    def update(self, t_s: float, keys: dict[int, int], mouse: list | tuple = ()) -> DeviceSample:
        """``keys``: code -> state bits as ``p.getKeyboardEvents`` returns; ``mouse``: the tuples
        of ``p.getMouseEvents`` (event type, x, y, button index, button state)."""
        v_base, w_base = np.zeros(3), np.zeros(3)
        select, abort = None, False
        for code, state in keys.items():
            key = _BY_CODE.get(code)
            if key is None:
                continue
            down = bool(state & (KEY_IS_DOWN | KEY_WAS_TRIGGERED))
            pressed = bool(state & KEY_WAS_TRIGGERED)
            if key.action == "move" and down:
                v_base[key.axis] += key.sign
            elif key.action == "turn" and down:
                w_base[key.axis] += key.sign
            elif key.action == "trigger" and pressed:
                self.trigger_pulled = not self.trigger_pulled
            elif key.action == "select" and pressed:
                select = key.number
            elif key.action == "abort" and down:
                abort = True
            elif key.action == "finish" and pressed:
                self.finished = True
        for event in mouse:
            if (
                event[0] == MOUSE_BUTTON_EVENT
                and event[3] == MOUSE_RIGHT_BUTTON
                and event[4] & KEY_WAS_TRIGGERED
            ):
                self.trigger_pulled = not self.trigger_pulled
        self.hand.advance_to(t_s, v_base, w_base)
        return self.hand.sample(
            t_s, trigger=1.0 if self.trigger_pulled else 0.0, select=select, grip_button=abort
        )


class KeySource(Protocol):
    """Where key events come from: ``poll()`` returns (code -> state bits, mouse events) since the
    last poll, in pybullet's format; ``closed`` is True once the window is gone."""

    @property
    def closed(self) -> bool: ...

    def poll(self) -> tuple[dict[int, int], list]: ...


class PybulletKeySource:
    """The key and mouse queues of a pybullet GUI client."""

    def __init__(self, client: int):
        info = p.getConnectionInfo(physicsClientId=client)
        if not info.get("isConnected") or info.get("connectionMethod") != p.GUI:
            raise DeviceError("pybullet's key events need a GUI client (run with --gui)")
        self.client = client
        # pybullet's own shortcuts (w: wireframe, s: shadows, ...) and mouse picking (dragging
        # objects) would act on the same keys and clicks.
        p.configureDebugVisualizer(p.COV_ENABLE_KEYBOARD_SHORTCUTS, 0, physicsClientId=client)
        p.configureDebugVisualizer(p.COV_ENABLE_MOUSE_PICKING, 0, physicsClientId=client)

    @property
    def closed(self) -> bool:
        return not p.isConnected(physicsClientId=self.client)

    def poll(self) -> tuple[dict[int, int], list]:
        if self.closed:
            return {}, []
        keys = p.getKeyboardEvents(physicsClientId=self.client)
        return keys, list(p.getMouseEvents(physicsClientId=self.client))


def merge_events(polls: list[tuple[dict[int, int], list]]) -> tuple[dict[int, int], list]:
    """One poll from several sources: a key's state bits are or-ed, mouse events concatenated."""
    keys: dict[int, int] = {}
    mouse: list = []
    for source_keys, source_mouse in polls:
        for code, state in source_keys.items():
            keys[code] = keys.get(code, 0) | state
        mouse += source_mouse
    return keys, mouse


class KeyboardDevice:
    """Keys and mouse of one or more windows as an :class:`InputDevice`, paced to wall time.

    Parameters
    ----------
    sources : list of KeySource
        E.g. the view window (:class:`~sharedgrasp.teleop.window.ViewWindow`) and, with the
        pybullet GUI open, :class:`PybulletKeySource`; keys typed into any of them count.
    p_tracker_controller, q_tracker_controller : array
        Start pose of the virtual controller, tracker frame (where the motion mapping is anchored).
    R_base_tracker : array, shape (3, 3)
        The mapping's tracker calibration (so the keys move along the base axes).
    limits : RateLimits
        Speeds of a held key.
    clock : WallClock or None
        None: no pacing (tests).
    """

    def __init__(
        self,
        sources: list[KeySource],
        p_tracker_controller: np.ndarray,
        q_tracker_controller: np.ndarray,
        R_base_tracker: np.ndarray,
        limits: RateLimits | None = None,
        clock: WallClock | None = None,
    ):
        if not sources:
            raise DeviceError("the keyboard device needs at least one window to read keys from")
        self.sources = list(sources)
        hand = RateControlledPose(p_tracker_controller, q_tracker_controller, R_base_tracker, limits)
        self.mapping = KeyboardMapping(hand)
        self.clock = clock

    @property
    def done(self) -> bool:
        """The finish key was pressed, or a window was closed."""
        return self.mapping.finished or any(source.closed for source in self.sources)

    def read(self, t_s: float) -> DeviceSample:
        if self.clock is not None:
            self.clock.wait_until(t_s)
        keys, mouse = merge_events([source.poll() for source in self.sources])
        return self.mapping.update(t_s, keys, mouse)

    def close(self) -> None:
        """Nothing to release: the windows belong to the session."""
