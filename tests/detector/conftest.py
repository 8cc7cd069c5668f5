"""Shared scenes of the detector tests: one plant with pests, its scene with and without them."""

from __future__ import annotations

import pytest

from sim.pests import PestConfig, with_pests
from sim.plants import make_plant
from sim.scene import make_scene


@pytest.fixture(scope="session")
def bare_plant():
    return make_plant("dracaena", 3)


@pytest.fixture(scope="session")
def pest_plant(bare_plant):
    return with_pests(bare_plant, PestConfig(density=2.0, seed=3))


@pytest.fixture(scope="session")
def pest_scene(pest_plant):
    return make_scene(pest_plant, seed=3)


@pytest.fixture(scope="session")
def bare_scene(bare_plant):
    return make_scene(bare_plant, seed=3)
