import pytest

from sim.plants import make_plant
from sim.scene import make_scene


@pytest.fixture(scope="session")
def junction90():
    return make_plant("bench_junction90")


@pytest.fixture(scope="session")
def olea():
    return make_plant("olea")


@pytest.fixture(scope="session")
def olea_scene(olea):
    return make_scene(olea)
