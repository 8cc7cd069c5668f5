"""``python -m services.semantics.detector``: the pest detector (camera/rgbd + slam/pose ->
semantics/detections + semantics/pests).

examples:
  python -m services.semantics.detector -e tcp/127.0.0.1:7447
  python -m services.semantics.detector --backend model --set detector.model.path=/models/pests.pt
  python -m services.semantics.detector --set max_rate_hz=2 --set detector.blob.min_delta_e=20

--backend NAME (blob, model; default blob) is the same as --set detector.backend=NAME. Settings
resolve as: defaults, then --config FILE, then STEMBOT_DETECTOR_<SECTION>__<FIELD> variables,
then --set section.field=value.
"""

from __future__ import annotations

import sys

from common.runtime import backend_shorthand, run_service
from services.semantics.detector.config import DetectorConfig
from services.semantics.detector.node import build
from services.semantics.detector.registry import BACKENDS


def main(argv: list[str] | None = None) -> int:
    rest = backend_shorthand(argv, "detector.backend", BACKENDS)
    return run_service("detector", DetectorConfig, build, argv=rest, description=__doc__,
                       module="services.semantics.detector")


if __name__ == "__main__":
    sys.exit(main())
