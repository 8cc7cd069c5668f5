"""``python -m services.semantics.mapper``: the mapper service.

examples:
  python -m services.semantics.mapper -e tcp/127.0.0.1:7447
  python -m services.semantics.mapper --set octree.resolution=0.004 --set fusion.min_confidence=0.8
  STEMBOT_MAPPER_OCTREE__MAX_RANGE=0.5 python -m services.semantics.mapper --config mapper.toml

Settings resolve as: defaults, then ``--config FILE``, then ``STEMBOT_MAPPER_<SECTION>__<FIELD>``
variables, then ``--set section.field=value`` (sections: octree, fusion).
"""

from __future__ import annotations

import sys

from common.runtime import run_service
from services.semantics.mapper.config import MapperConfig
from services.semantics.mapper.node import build


def main(argv: list[str] | None = None) -> int:
    return run_service("mapper", MapperConfig, build, argv=argv, description=__doc__, module="services.semantics.mapper",
                       env_prefix="STEMBOT_MAPPER_")


if __name__ == "__main__":
    sys.exit(main())
