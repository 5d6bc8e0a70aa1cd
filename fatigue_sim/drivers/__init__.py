"""Pluggable drivers: the paper's preview-follower (and, later, classic and RL drivers)."""

from .classic import PIDLaneKeeper, PurePursuitDriver, StanleyDriver
from .preview_follower import (
    DRIVER_MIN_SPEED,
    FORMS,
    DriverCoefficients,
    DriverParams,
    PreviewFollowerDriver,
    as_driver,
)
from .protocol import BaseDriver, Driver, ObservationLayout
from .sections import SectionDrivers

__all__ = ["DRIVER_MIN_SPEED", "FORMS", "DriverCoefficients", "DriverParams",
           "PreviewFollowerDriver", "SectionDrivers", "as_driver"]
__all__ += ["BaseDriver", "Driver", "FatigueLevelDriver", "ObservationLayout", "PIDLaneKeeper",
            "PurePursuitDriver", "SB3PolicyDriver", "StanleyDriver"]

_LAZY = {"FatigueLevelDriver": ".fatigue_driver", "SB3PolicyDriver": ".sb3"}


def __getattr__(name: str):  # lazy: fatigue imports drivers; sb3 imports torch
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name], __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
