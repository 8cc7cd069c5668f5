"""STEMbot simulator: procedural and imported plants, a D405-like RGB-D camera and a
VL6180X-like ToF by ray casting, the kinematic robot on the stem, ground truth and TUM exports.

The common names are importable from the package (lazily, so ``import sim.robot`` alone stays
light); see ``sim/README.md`` and ``docs/sim.md``.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "make_plant": "sim.plants", "list_plants": "sim.plants", "load_plant": "sim.importer",
    "Plant": "sim.plant", "make_scene": "sim.scene", "Background": "sim.scene",
    "D405Camera": "sim.camera", "RenderResult": "sim.camera", "Intrinsics": "sim.camera",
    "SimRobot": "sim.robot", "RobotConfig": "sim.robot", "RobotState": "sim.robot",
    "climb_sequence": "sim.sequence", "SimFrame": "sim.sequence",
    "BACKGROUNDS": "sim.scene", "NOISE_PROFILES": "sim.depth_model",
    "SceneSpec": "sim.splits", "scenes": "sim.splits",
}

__all__ = list(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'sim' has no attribute {name!r}")
