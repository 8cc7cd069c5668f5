"""``python -m services.semantics.segmenter``: the segmenter service (camera/rgbd -> semantics/labels).

examples:
  python -m services.semantics.segmenter --backend geometric -e tcp/127.0.0.1:7447
  python -m services.semantics.segmenter --backend samclip --set segmenter.samclip.weights_dir=/weights
  python -m services.semantics.segmenter --set max_rate_hz=1 --set segmenter.geometric.max_depth_m=0.4
  STEMBOT_SEGMENTER_SEGMENTER__BACKEND=colour python -m services.semantics.segmenter

--backend NAME picks the backend (geometric, colour, samclip; default geometric) and is the same
as --set segmenter.backend=NAME. Settings resolve as: defaults, then --config FILE, then
STEMBOT_SEGMENTER_<SECTION>__<FIELD> variables, then --set section.field=value.
"""

from __future__ import annotations

import sys

from common.backends import run_backend_service
from services.semantics.segmenter.config import SegmenterConfig
from services.semantics.segmenter.node import build
from services.semantics.segmenter.registry import BACKENDS


def main(argv: list[str] | None = None) -> int:
    return run_backend_service("segmenter", SegmenterConfig, build, BACKENDS, argv, __doc__,
                               "services.semantics.segmenter")


if __name__ == "__main__":
    sys.exit(main())
