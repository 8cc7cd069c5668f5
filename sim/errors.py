"""Typed errors of the simulator.

Each failure family has one type so a caller can catch exactly what it can survive: a bad plant
name or an unreadable mesh (``PlantError``, ``MeshImportError``), an unsupported camera mode
(``CameraError``), a motion the robot model refuses (``RobotError``).
"""

from __future__ import annotations

from common.errors import StembotError


class SimError(StembotError):
    """Base of every error the simulator raises on purpose."""


class PlantError(SimError, ValueError):
    """Unknown plant name, bad plant parameters or a plant that lacks what a caller needs."""


class MeshImportError(PlantError):
    """An imported mesh is missing, unreadable, empty or carries no usable labels."""


class CameraError(SimError, ValueError):
    """Unsupported resolution or invalid camera parameters."""


class RobotError(SimError, ValueError):
    """Invalid robot start state or configuration."""
