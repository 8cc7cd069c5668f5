"""``python -m services.slam``: the SLAM service.

examples:
  python -m services.slam -e tcp/127.0.0.1:7447
  STEMBOT_SLAM_PRESET=room python -m services.slam --set registration.method=gicp
  python -m services.slam --config slam.toml --set backend=fast --log-level DEBUG

Settings resolve as: the preset named by ``STEMBOT_SLAM_PRESET`` (``d405``, default, or
``room``), then ``--config FILE``, then ``STEMBOT_SLAM_<SECTION>__<FIELD>`` variables, then
``--set section.field=value``.
"""

from __future__ import annotations

import os
import sys

from common.runtime import run_service
from services.slam.config import SlamConfig, preset_config
from services.slam.node import build


def SlamSettings() -> SlamConfig:  # noqa: N802 - stands in for the config class in run_service
    """Defaults of the preset named by ``STEMBOT_SLAM_PRESET`` (``d405`` when unset)."""
    return preset_config(os.environ.get("STEMBOT_SLAM_PRESET", "d405"))


def main(argv: list[str] | None = None) -> int:
    return run_service("slam", SlamSettings, build, argv=argv, description=__doc__)


if __name__ == "__main__":
    sys.exit(main())
