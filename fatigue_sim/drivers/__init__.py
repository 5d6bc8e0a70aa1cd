"""Pluggable drivers: the paper's preview-follower (and, later, classic and RL drivers)."""

from .preview_follower import (
    DRIVER_MIN_SPEED,
    FORMS,
    DriverCoefficients,
    DriverParams,
    PreviewFollowerDriver,
    as_driver,
)
from .sections import SectionDrivers

__all__ = ["DRIVER_MIN_SPEED", "FORMS", "DriverCoefficients", "DriverParams",
           "PreviewFollowerDriver", "SectionDrivers", "as_driver"]
