import os

import pytest

# Keep the T_p,min tables of the test run out of the user's cache, but share them between
# the xdist workers of one run.
os.environ.setdefault("FATIGUE_SIM_CACHE_DIR",
                      os.path.join(os.path.dirname(__file__), "..", ".pytest_cache", "fatigue_sim"))


@pytest.fixture(scope="session")
def default_car():
    from fatigue_sim import VehicleParams

    return VehicleParams()
