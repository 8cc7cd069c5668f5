"""The simulated world a bridge in ``mode = "sim"`` hosts: plant, robot, camera scene and a Nano
emulator on a pty. The bridge then opens the pty through pyserial like a real Nano, so everything
above the serial line is the production code path."""

from __future__ import annotations

import logging
from typing import Any, Optional

from common.errors import ConfigError
from services.bridge.config import SimConfig

log = logging.getLogger("bridge.sim")


class SimWorld:
    def __init__(self, cfg: SimConfig, link: Optional[str] = None):
        try:
            from sim.firmware_emulator import FirmwareEmulator, NativeFirmware, ensure_native_built, make_default_robot
            from sim.scene import make_scene
        except ImportError as exc:
            raise ConfigError(f"mode=sim needs the simulator package: {exc}") from None
        self.cfg = cfg
        try:
            self.robot: Any = (_imported_robot(cfg) if cfg.stem_mesh else
                               make_default_robot(cfg.plant, cfg.seed,
                                                  start=(cfg.start_segment, cfg.start_s, cfg.start_angle)))
        except (KeyError, ValueError) as exc:
            raise ConfigError(f"sim.plant={cfg.plant!r}: {exc}") from None
        plant = getattr(self.robot, "plant", None)
        self.plant = _with_pests(plant, cfg) if plant is not None else None
        self.camera_scene = make_scene(self.plant, seed=cfg.seed) if self.plant is not None else None
        if cfg.firmware == "native":
            ensure_native_built()
            self.emulator: Any = NativeFirmware(robot=self.robot, link=link)
        else:
            self.emulator = FirmwareEmulator(robot=self.robot, link=link)

    @property
    def lock(self):
        return self.emulator.lock

    def start(self) -> str:
        """Start the emulator; returns the serial port path for the bridge."""
        self.emulator.start()
        log.info("simulated Nano (%s firmware) on %s, plant %s", self.cfg.firmware, self.emulator.port, self.cfg.plant)
        return self.emulator.port

    def stop(self) -> None:
        self.emulator.stop()


def _with_pests(plant: Any, cfg: SimConfig) -> Any:
    """The plant as the camera sees it: with ``sim.pests`` groups per dm^2 drawn by
    ``sim.pest_seed`` (the supervisor draws the same ones for its truth). The robot's contact
    and ToF keep the plant without them: a simplification, a caterpillar on the stem does not
    stand in the robot's way."""
    if not cfg.pests:
        return plant
    from sim.errors import SimError
    from sim.pests import PestConfig, with_pests

    try:
        return with_pests(plant, PestConfig(density=float(cfg.pests), seed=int(cfg.pest_seed)))
    except SimError as exc:
        raise ConfigError(f"sim.pests={cfg.pests!r}: {exc}") from None


def _imported_robot(cfg: SimConfig) -> Any:
    """A robot on the plant of ``sim.stem_mesh`` + ``sim.leaf_mesh`` (``sim.importer.load_plant``,
    the same call ``stembot demo --stem-mesh`` makes, so bridge and supervisor share one plant)."""
    import os

    from sim.errors import SimError
    from sim.importer import load_plant
    from sim.robot import SimRobot
    from sim.scene import make_scene

    name = os.path.splitext(os.path.basename(cfg.stem_mesh))[0] or "imported"
    try:
        plant = load_plant(stem_mesh=cfg.stem_mesh, leaf_mesh=cfg.leaf_mesh, name=name)
        return SimRobot(plant, start=(cfg.start_segment, cfg.start_s, cfg.start_angle), seed=cfg.seed,
                        scene=make_scene(plant, background=None))
    except SimError as exc:
        raise ConfigError(f"sim.stem_mesh={cfg.stem_mesh!r}, sim.leaf_mesh={cfg.leaf_mesh!r}: {exc}") from None
