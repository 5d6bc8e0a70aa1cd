"""fatigue_sim: closed-loop driver–vehicle–road simulation for studying driver fatigue.

Public entry points::

    from fatigue_sim import Road, VehicleParams, DriverParams, simulate
"""

from .drivers import DriverParams, PreviewFollowerDriver
from .preview import PreviewGrid, preview_profile
from .road import Arc, Clothoid, Road, SpeedLimits, Straight
from .simulate import SensorNoise, Trajectory, simulate
from .vehicle import VehicleParams, vehicle_variants
from . import envs  # noqa: F401  (registers the Gymnasium environments)

__version__ = "0.1.0"

__all__ = ["Arc", "Clothoid", "DriverParams", "PreviewFollowerDriver", "PreviewGrid", "Road",
           "SensorNoise", "SpeedLimits", "Straight", "Trajectory", "VehicleParams",
           "__version__", "preview_profile", "simulate", "vehicle_variants"]
