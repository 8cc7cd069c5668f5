"""The paper's four presets, the traversal bench and the default render stay bit for bit as they
were before the crops, backgrounds and noise profiles were added (issue 20): figures measured on
them before and after stay comparable."""

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest

from sim.plants import make_plant
from sim.sequence import climb_sequence

BASELINE = json.loads((Path(__file__).parent / "data" / "unchanged_sha256.json").read_text())


def plant_hash(p) -> str:
    h = hashlib.sha256()
    for part in p.parts:
        h.update(part.material.encode())
        h.update(np.int64(part.label).tobytes())
        h.update(np.round(part.vertices, 9).astype(np.float64).tobytes())
        h.update(part.triangles.astype(np.int64).tobytes())
    return h.hexdigest()


def frame_hash(fr) -> str:
    h = hashlib.sha256()
    for a in (fr.depth, fr.labels, fr.rgb):
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


@pytest.mark.parametrize("key", sorted(BASELINE["plants"]))
def test_existing_preset_geometry_unchanged(key):
    name, seed = key.split("/")
    assert plant_hash(make_plant(name, int(seed))) == BASELINE["plants"][key]


def test_default_render_unchanged():
    frames = list(climb_sequence("olea", 3, seed=0))
    for key, want in BASELINE["frames"].items():
        assert frame_hash(frames[int(key.split("/")[1])]) == want, key


def test_default_render_unchanged_numpy_path(monkeypatch):
    import sim.shading

    monkeypatch.setattr(sim.shading, "HAVE_NUMBA", False)
    fr = list(climb_sequence("olea", 3, seed=0))[2]
    assert frame_hash(fr) == BASELINE["frames_numpy"]["olea/2"]
