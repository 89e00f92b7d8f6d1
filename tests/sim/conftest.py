import pytest

from services.common.config import load_config
from services.sim.world import SimWorld


@pytest.fixture(scope="module")
def cfg():
    return load_config()


@pytest.fixture
def make_world():
    worlds = []

    def make(overrides=None):
        world = SimWorld(load_config(overrides=overrides))
        worlds.append(world)
        return world

    yield make
    for world in worlds:
        world.close()
