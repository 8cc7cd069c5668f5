"""Fixtures of the PIN backend tests (helpers live in ``pin_fixtures.py``).

Frames are rendered by the simulator's D405 (424x240, with its depth noise) and read at pixel
stride 2 (212x120), so the suite stays within CI's CPU budget. Expensive fixtures are
session-scoped and built once.
"""

from __future__ import annotations

import pytest

pytest.importorskip("torch")

from pin_fixtures import SimSequence, d405_config, stem_path  # noqa: E402
from services.slam.pin.device import pick_device  # noqa: E402

# Tests that build maps directly (not through the backend) get the backend's CPU threading too.
pick_device("auto", cpu_threads=1)


@pytest.fixture(scope="session")
def climb() -> SimSequence:
    """24 frames climbing the Dracaena's stem (3.5 cm, +-17 degrees around it)."""
    return SimSequence("dracaena", stem_path(24))


@pytest.fixture(scope="session")
def climb_run(climb):
    """The default PIN backend run over ``climb``: ``(backend, estimates)`` (shared by the
    backend and surface-evaluation tests; do not feed it more frames)."""
    from services.slam.backend import make_backend

    backend = make_backend(d405_config())
    estimates = [backend.process(f) for f in climb.frames]
    return backend, estimates


@pytest.fixture
def pin_config():
    """Factory: ``pin_config(**pin_options) -> SlamConfig`` for the PIN backend at stride 2."""
    return d405_config
