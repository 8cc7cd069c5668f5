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

from common.backends import run_backend_service
from services.semantics.detector.config import DetectorConfig
from services.semantics.detector.node import build
from services.semantics.detector.registry import BACKENDS


def main(argv: list[str] | None = None) -> int:
    return run_backend_service("detector", DetectorConfig, build, BACKENDS, argv, __doc__,
                               "services.semantics.detector")


if __name__ == "__main__":
    sys.exit(main())
