"""Offline RGB-D data: the one reader of data-set folders, the one reader of frames from an MCAP
recording, and the one writer of the folder format (``docs/datasets.md``), one module per format:

- ``format``: the format's constants and ``DatasetError``;
- ``trajectory``: TUM trajectories (the one reader/writer), Open3D ``.log`` poses, pose lookup;
- ``images``: depth, colour, label and confidence PNGs;
- ``folder``: the folder reader (``open_folder``); ``writer``: the folder writer;
- ``mcap``: frames of a recording; ``labels``: label folders; ``source``: ``--source`` specs.

The names below are re-exported so callers import from ``common.datasets``.

Every offline tool reads its frames here: ``stembot segment``, ``stembot map build``, ``stembot
slam run`` (through ``services.slam.sources``), the bridge's replay cameras (``tum`` and
``mcap``) and the simulator's exporter (which writes through ``write_folder``). Frames come out as
``common.messages.Frame``, exactly what the live services receive on ``camera/rgbd``, so each
stage runs the same core code offline as live. This module does file I/O and nothing else; no
service's core imports it.

The folder format (the TUM RGB-D layout, extended):

- ``rgb.txt``, ``depth.txt``: ``timestamp path`` lines (seconds, ``#`` comments); the paths are
  relative to the folder (``rgb/<t>.png``, ``depth/<t>.png``). Each depth image is paired with the
  colour image nearest in time within 20 ms (TUM's ``associate.py``). ``rgb.txt`` is optional.
- depth PNGs: 16-bit, single channel, ``depth_scale`` units per metre (5000 when not given, as in
  TUM), 0 = no measurement.
- ``intrinsics.json``: ``fx fy cx cy width height depth_scale`` of the depth image (the colour
  image is registered to it), optionally ``depth_range_m`` ``[min, max]``, the sensor's valid depth. Flags (``intrinsics=``, ``depth_scale=``) override the file, which is
  how a folder without one is read; with neither, opening fails unless the caller accepts the
  PrimeSense default (fx = fy = 525, cx = 319.5, cy = 239.5 at 640x480, scaled to the image).
- ``groundtruth.txt`` (optional): TUM trajectory ``t tx ty tz qx qy qz qw``, camera in world.
- ``labels/`` (optional): 8-bit PNGs named like the depth images (``labels/<t>.png``): 0 none,
  1 traversable stem, 2 obstacle leaf, 3 other. When the folder exists, every depth image needs
  one.
- ``confidence/`` (optional, written by ``stembot segment``): 16-bit PNGs, confidence x 65535.

The Open3D reconstruction layout (``depth/`` and ``image/`` or ``color/`` folders of numbered
files, depth in millimetres, optional ``trajectory.log``, no timestamps: frame i is at i / fps) is
read by the same reader, so the ICL-NUIM living-room cut in ``shared/datasets`` works unchanged.
"""

from common.datasets.folder import (DatasetFolder, FrameEntry, associate, open_folder, parse_intrinsics_arg,
                                    read_list)
from common.datasets.format import (CONFIDENCE_SCALE, INTRINSICS_KEYS, LABEL_NAMES, MAX_DT_S, OPEN3D_DEPTH_SCALE,
                                    PRIMESENSE, TUM_DEPTH_SCALE, DatasetError)
from common.datasets.images import (read_confidence_png, read_depth_png, read_label_png, read_rgb_image,
                                    write_labels)
from common.datasets.labels import GT_CLASSES, LabelFolder, labels_from_ids
from common.datasets.mcap import FRAME_KEYS, McapRecording, mcap_frames, mcap_truth, open_mcap
from common.datasets.source import Source, open_source, source_arguments, source_from_args
from common.datasets.trajectory import (PoseMatcher, TrajectoryError, match_poses, read_log, read_trajectory,
                                        seconds_to_ns, stamp_name, tum_line, write_trajectory)
from common.datasets.writer import FolderWriter
from common.progress import Progress

__all__ = [
    "CONFIDENCE_SCALE", "FRAME_KEYS", "GT_CLASSES", "INTRINSICS_KEYS", "LABEL_NAMES", "MAX_DT_S",
    "OPEN3D_DEPTH_SCALE", "PRIMESENSE", "TUM_DEPTH_SCALE", "DatasetError", "DatasetFolder", "FolderWriter",
    "FrameEntry", "LabelFolder", "McapRecording", "PoseMatcher", "Progress", "Source", "TrajectoryError",
    "associate", "labels_from_ids", "match_poses", "mcap_frames", "mcap_truth", "open_folder", "open_mcap",
    "open_source", "parse_intrinsics_arg", "read_confidence_png", "read_depth_png", "read_label_png",
    "read_list", "read_log", "read_rgb_image", "read_trajectory", "seconds_to_ns", "source_arguments",
    "source_from_args", "stamp_name", "tum_line", "write_labels", "write_trajectory",
]
