"""The teleoperation input chain: devices, pose filtering, motion mapping (eq. 2-3), operator model.

``InputDevice.read`` -> :class:`KalmanPoseFilter` -> :class:`MotionMapper` -> ``T_base_hand``.
Devices: :class:`SimulatedOperator` (a seeded human model), :class:`ReplayDevice` (a recorded
trajectory), :class:`KeyboardDevice`, :class:`SpaceMouseDevice` and :class:`OpenVrDevice` (a person);
any other device only has to satisfy the :class:`InputDevice` protocol.

Names are loaded on first use, so importing one light module (e.g. the mapping) does not pull
in the filter's dependencies.
"""

from importlib import import_module

# Module (relative to this package, or absolute) -> the names it provides.
_EXPORTS = {
    "sharedgrasp.messages": ("DeviceSample", "FilterStatus", "FilteredPose"),
    "devices": ("VIVE", "InputDevice", "ViveTrackingSpec", "validate_sample"),
    "filter": ("KalmanPoseFilter", "PoseFilterConfig"),
    "mapping": ("FilteredHandMapper", "MappingConfig", "MotionMapper"),
    "operator": (
        "LITERATURE_RANGES",
        "Goal",
        "OperatorEvent",
        "OperatorParams",
        "PerceptionParams",
        "SimulatedOperator",
        "pick_and_place_goals",
        "with_values",
    ),
    "replay": ("ReplayDevice", "read_device_log", "write_device_log"),
    "keyboard": ("KEYMAP", "KeyboardDevice", "KeyboardMapping", "PybulletKeySource"),
    "spacemouse": ("SpaceMouseConfig", "SpaceMouseDevice"),
    "openvr_device": ("OpenVrDevice",),
    "rate_control": ("RateControlledPose", "RateLimits", "WallClock"),
}
_MODULE_OF = {name: module for module, names in _EXPORTS.items() for name in names}
__all__ = sorted(_MODULE_OF)


def __getattr__(name: str):
    module = _MODULE_OF.get(name)
    if module is None:
        raise AttributeError(f"module 'sharedgrasp.teleop' has no attribute {name!r}")
    return getattr(import_module(module if "." in module else f"sharedgrasp.teleop.{module}"), name)


def __dir__() -> list[str]:
    return __all__
