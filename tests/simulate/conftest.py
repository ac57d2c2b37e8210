import pytest

from imukin.model.osim import load_osim
from imukin.simulate import write_lower_limb_osim


@pytest.fixture(scope="session")
def builtin_path(tmp_path_factory):
    return write_lower_limb_osim(tmp_path_factory.mktemp("builtin") / "lower_limb.osim", 1.75, 75.0)


@pytest.fixture(scope="session")
def builtin_model(builtin_path):
    return load_osim(builtin_path)
