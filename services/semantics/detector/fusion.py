"""Detections + depth + pose -> 3D pests with confidence, so that two views of one colony count once.

Each detection with a depth becomes a 3D observation: the ray through its box centre, at the
surface depth the detector measured, put in the world by the frame's pose. Its uncertainty is
the stereo depth noise (sigma_z = z^2 sigma_d / (f B)), the pose's and half the group's size (a
box centre is not the colony's centroid, and views of one colony see different parts of it),
added in quadrature. An observation joins the nearest pest of its class whose position lies
within ``gate_sigma`` of their combined uncertainty, and moves it by inverse-variance weighting;
otherwise it starts a new pest. Confidences combine as independent evidence: 1 - prod(1 - c).
A pest is reported at ``min_confidence``, but one seen in a single frame only from
``single_view_confidence``: a chance blob (an edge, a fleck) is not seen again from another
pose, a pest is, so a weak single view waits for a second one.

Observations are kept, so a loop closure that moves the poses can re-fuse them (``refuse``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Iterable

import numpy as np

from common.messages import PEST_CLASSES, Detection, PestEstimate, Pests
from services.semantics.detector.config import FusionConfig


@dataclass(frozen=True)
class Observation:
    """One detection in the camera frame, with the seq of the frame it came from."""

    seq: int
    label: str
    p_camera: np.ndarray  # (3,)
    sigma_m: float
    confidence: float
    size_m: float
    box: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)  # in its frame (for a gallery crop)


@dataclass
class FusedPest:
    """A pest being estimated: position, variance, evidence, and the observations it holds."""

    id: int
    label: str
    position: np.ndarray
    var: float
    confidence: float
    size_m: float
    seqs: list[int] = field(default_factory=list)
    observations: list[tuple[Observation, np.ndarray]] = field(default_factory=list)  # (obs, world point)

    def estimate(self) -> PestEstimate:
        return PestEstimate(id=self.id, label=self.label, position=self.position.astype(np.float64),
                            confidence=float(min(self.confidence, 1.0)), sigma_m=float(math.sqrt(self.var)),
                            size_m=float(min(self.size_m, 10.0)), views=len(set(self.seqs)),
                            first_seq=min(self.seqs), last_seq=max(self.seqs))


def observe(det: Detection, intrinsics, seq: int, config: FusionConfig) -> Observation | None:
    """A detection as a camera-frame point with its uncertainty; None without a depth."""
    if det.depth_m <= 0:
        return None
    b = np.asarray(det.box, float)
    u, v = 0.5 * (b[0] + b[2]) - 0.5, 0.5 * (b[1] + b[3]) - 0.5  # pixel centres are at integers
    k = intrinsics
    z = float(det.depth_m)
    p = np.array([(u - k.cx) / k.fx * z, (v - k.cy) / k.fy * z, z])
    sz = config.depth_sigma_m(z, k.fx)
    size = float(det.size_m) if det.size_m > 0 else float(max(b[2] - b[0], b[3] - b[1])) * z / k.fx
    sigma = math.sqrt(sz ** 2 + config.pose_sigma_m ** 2 + (0.5 * size) ** 2)
    return Observation(seq, det.label, p, sigma, float(det.confidence), size, tuple(float(x) for x in b))


class PestFusion:
    """The fused pest map (no I/O): ``add`` per frame, ``message`` for ``semantics/pests``."""

    def __init__(self, config: FusionConfig | None = None) -> None:
        self.config = config or FusionConfig()
        self.pests: list[FusedPest] = []
        self.frame_seq = 0

    def add(self, detections: Iterable[Detection], intrinsics, T_world_camera: np.ndarray, seq: int) -> list[int]:
        """Fuse one frame's detections; returns the ids of the pests they updated or created."""
        T = np.asarray(T_world_camera, float)
        touched = []
        for det in detections:
            ob = observe(det, intrinsics, seq, self.config)
            if ob is not None:
                touched.append(self._fuse(ob, T[:3, :3] @ ob.p_camera + T[:3, 3]))
        self.frame_seq = max(self.frame_seq, int(seq))
        return touched

    def _fuse(self, ob: Observation, x: np.ndarray) -> int:
        c = self.config
        best, best_d = None, math.inf
        for p in self.pests:
            if p.label != ob.label:
                continue
            d = float(np.linalg.norm(p.position - x)) / math.sqrt(p.var + ob.sigma_m ** 2)
            if d <= c.gate_sigma and d < best_d:
                best, best_d = p, d
        if best is None:
            best = FusedPest(len(self.pests), ob.label, x.copy(), ob.sigma_m ** 2, 0.0, ob.size_m)
            self.pests.append(best)
            best.confidence = ob.confidence
        else:
            w_p, w_o = 1.0 / best.var, 1.0 / ob.sigma_m ** 2
            best.position = (best.position * w_p + x * w_o) / (w_p + w_o)
            # the pose error is shared by nearby views (drift): never below it
            best.var = max(1.0 / (w_p + w_o), c.pose_sigma_m ** 2)
            if ob.seq not in best.seqs:  # two boxes of one colony in one frame are one piece of evidence
                best.confidence = 1.0 - (1.0 - best.confidence) * (1.0 - ob.confidence)
            else:
                best.confidence = max(best.confidence, ob.confidence)
            best.size_m = max(best.size_m, ob.size_m)
        best.seqs.append(ob.seq)
        best.observations.append((ob, x))
        return best.id

    def refuse(self, pose_of: Callable[[int], np.ndarray | None]) -> None:
        """Re-fuse every observation with the poses ``pose_of(seq)`` gives now (a loop closure
        moved them); observations whose frame has no pose any more are dropped."""
        obs = sorted((o for p in self.pests for o, _ in p.observations), key=lambda o: o.seq)
        self.pests = []
        for ob in obs:
            T = pose_of(ob.seq)
            if T is not None:
                T = np.asarray(T, float)
                self._fuse(ob, T[:3, :3] @ ob.p_camera + T[:3, 3])

    def reported(self, min_confidence: float | None = None) -> list[FusedPest]:
        """The pests to report: by default those whose evidence reaches the config's
        ``min_confidence``, and ``single_view_confidence`` when one frame alone saw them; with
        an explicit ``min_confidence``, every pest from that floor, seen once or not."""
        c = self.config
        if min_confidence is not None:
            return [p for p in self.pests if p.confidence >= min_confidence]
        return [p for p in self.pests if p.confidence >= c.min_confidence and
                (len(set(p.seqs)) >= 2 or p.confidence >= c.single_view_confidence)]

    def best_views(self, min_confidence: float | None = None) -> dict[int, Observation]:
        """Per reported pest id, its most confident observation (frame seq and box): the view a
        report shows it by."""
        return {p.id: max((o for o, _ in p.observations), key=lambda o: (o.confidence, o.box[2] - o.box[0]))
                for p in self.reported(min_confidence) if p.observations}

    def estimates(self, min_confidence: float | None = None) -> list[PestEstimate]:
        """The reported pests (``reported``) as estimates."""
        return [p.estimate() for p in self.reported(min_confidence)]

    def message(self, stamp_ns: int, epoch: int = 0) -> Pests:
        """``semantics/pests``: the default classes, and any other a model backend named."""
        est = self.estimates()
        classes = list(PEST_CLASSES)
        classes += sorted({e.label for e in est} - set(classes))
        return Pests(stamp_ns=int(stamp_ns), frame_seq=int(self.frame_seq), classes=classes, pests=est,
                     epoch=int(epoch))
