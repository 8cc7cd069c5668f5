"""The PIN-SLAM-style backend: neural point map, SDF registration, loops. Implements ``SlamBackend``.

Per frame (``PinBackend.process``):

1. depth -> camera-frame points (the shared ``DepthProjector``: range limits, stride), voxel
   filtered twice: ``input_voxel_m`` for mapping, ``source_voxel_m`` for registration;
2. predict the pose with a constant-velocity model (twist per second, as the fast backend);
3. register the source points against the local neural map (``registration.register``: LM on
   SDF residuals, Geman-McClure weights, the prediction as a prior); a failed registration
   means ``lost``: the pose stays the last trusted one and nothing is mapped; following frames
   try to relocalise against the whole map near the last trusted pose with widening kernels,
   trusted only when they fit about as well as tracking did (``_poor_fit``);
4. every ``map_every_frames``-th frame and at every keyframe, map the frame at the new pose
   (``mapper.Mapper.integrate``: new neural points, ray samples, a few Adam steps with replay);
   mapping every frame let each frame's pose error into the map (docs/slam-pin.md, round 3);
5. after enough motion the frame becomes a keyframe (new points are anchored to it), and loop
   closure runs (``loop.LoopCloser``); an accepted loop corrects every keyframe and moves the
   neural points and replay samples with their anchors.
"""

from __future__ import annotations

import collections

import numpy as np
import torch

from services.slam.backend import (
    SlamBackend,
    DepthFrameLike,
    KeyframePose,
    PoseEstimate,
    TrackingState,
    TrajectoryUpdate,
    check_next_frame,
)
from services.slam.config import SlamConfig
from common.se3 import inv, orthonormalise, pose_distance, se3_exp, se3_log
from services.slam.pin.config import PinConfig
from services.slam.pin.device import pick_device
from services.slam.pin.loop import LoopCloser, PinKeyframe
from services.slam.pin.mapper import Mapper
from services.slam.pin.neural_points import LocalMap, NeuralPointMap
from services.slam.pin.registration import PinRegistration, register
from services.slam.pin.downsample import voxel_pick
from services.slam.preprocess import DepthProjector


_RESIDUAL_HISTORY = 10
"""Tracked frames whose residuals set the bar a relocalisation must meet."""


class PinBackend(SlamBackend):
    """Neural-implicit SLAM backend (see the module docstring)."""

    name = "pin"
    supports_mesh = True

    def __init__(self, config: SlamConfig | None = None, pin: PinConfig | None = None,
                 initial_pose: np.ndarray | None = None) -> None:
        self.config = config or SlamConfig(backend="pin")
        self.config.validate()
        self.pin = pin or self.config.pin
        self.pin.validate()
        self.device = pick_device(self.pin.device, self.pin.cpu_threads)
        if initial_pose is None:
            c = self.config
            initial_pose = np.array(c.initial_pose, float).reshape(4, 4) if c.initial_pose else np.eye(4)
        self.initial_pose = orthonormalise(np.asarray(initial_pose, float))
        self.projector = DepthProjector(self.config.preprocess, self.config.registration.num_threads)
        self.reset()

    def reanchor(self, T_world_camera: np.ndarray) -> None:
        """Before the first frame: the world pose of the first tracked frame (the measured start)."""
        if self.kfs:
            raise RuntimeError("reanchor is only possible before the first frame")
        self.initial_pose = orthonormalise(np.asarray(T_world_camera, float))
        self._T = self.initial_pose.copy()

    def mesh(self):
        """The learnt SDF's zero level set as a triangle mesh (``pin.surface.extract_mesh``)."""
        from services.slam.pin.surface import extract_mesh

        return extract_mesh(self.map)

    # -- SlamBackend -------------------------------------------------------------------------

    def reset(self) -> None:
        self.map = NeuralPointMap(self.pin, self.device)
        self.mapper = Mapper(self.pin, self.map)
        self.loops = LoopCloser(self.config.loop, self.pin)
        self.kfs: list[PinKeyframe] = []
        self._rng = np.random.default_rng(self.pin.seed)
        self._T = self.initial_pose.copy()
        self._velocity = np.zeros(6)
        self._last_stamp: int | None = None
        self._last_tracked_stamp: int | None = None
        self._lost = False
        self._ref: int | None = None
        self._frames: list[tuple[int, int, int, np.ndarray]] = []
        self._update: TrajectoryUpdate | None = None
        self._local: LocalMap | None = None
        self._travel = 0.0
        self._frame_no = 0
        self._last_mapped = 0
        self._residuals: collections.deque[float] = collections.deque(maxlen=_RESIDUAL_HISTORY)

    def trajectory_updates(self) -> TrajectoryUpdate | None:
        update, self._update = self._update, None
        return update

    def keyframes(self) -> list[KeyframePose]:
        return [KeyframePose(kf.id, kf.seq, kf.stamp_ns, kf.T_world.copy()) for kf in self.kfs]

    def trajectory(self) -> list[tuple[int, int, np.ndarray]]:
        return [(seq, stamp, self.kfs[kf].T_world @ T_rel) for seq, stamp, kf, T_rel in self._frames]

    def process(self, frame: DepthFrameLike) -> PoseEstimate:
        stamp = check_next_frame(frame, self._last_stamp)
        c = self.pin
        points = self.projector.points(frame)
        mapping = voxel_pick(points, c.input_voxel_m)
        if c.map_max_range_m > 0:
            mapping = mapping[mapping[:, 2] <= c.map_max_range_m]
        source = voxel_pick(points, c.source_voxel_m)
        if len(source) > c.max_source_points:
            source = source[np.sort(self._rng.choice(len(source), c.max_source_points, replace=False))]
        self._last_stamp = stamp
        self._frame_no += 1
        seq = int(frame.seq)

        if not self.kfs:
            return self._initialise(seq, stamp, mapping, source)
        if self._lost:
            return self._relocalise(seq, stamp, mapping, source)
        dt = (stamp - (self._last_tracked_stamp or stamp)) * 1e-9
        T_pred = self._T @ se3_exp(self._velocity * dt)
        assert self._local is not None
        result = register(self.map, self._local, source, T_pred, c, T_pred=T_pred)
        reason = result.reason if not result.ok else self._jump(result.T, T_pred) or self._degenerate(result)
        if reason:
            self._lost = True
            self._velocity = np.zeros(6)
            return self._estimate(seq, stamp, self._T, TrackingState.LOST, result, reason=reason)
        return self._accept(seq, stamp, mapping, source, result, TrackingState.OK)

    # -- steps ---------------------------------------------------------------------------------

    def _degenerate(self, result: PinRegistration) -> str:
        """A view that leaves a direction unobserved (a bare stem: the slide along and the turn
        about its axis) gives a pose the data does not fix: ``lost``, as the fast backend says
        (same measure and floor, ``SlamConfig.tracking.degeneracy_min_eigenvalue``; PIN-SLAM's
        eigenvalue check). Without it the ficus climb slid 0.3 m along its trunk, "tracked"."""
        floor = self.config.tracking.degeneracy_min_eigenvalue
        if result.conditioning < floor:
            return f"degenerate geometry (conditioning {result.conditioning:.4f} < {floor})"
        return ""

    def _poor_fit(self, result: PinRegistration) -> str:
        """A relocalisation must fit the map about as well as tracking did: after a blackout with
        motion the search near the last pose also finds wrong poses below ``max_residual_m``,
        with a clearly worse fit (``PinConfig.relocalise_residual_ratio``)."""
        if not self._residuals:
            return ""
        bar = self.pin.relocalise_residual_ratio * float(np.median(self._residuals))
        if result.residual > bar:
            return (f"fit {result.residual * 1e3:.2f} mm worse than {self.pin.relocalise_residual_ratio:g}x "
                    f"the tracking median ({bar * 1e3:.2f} mm)")
        return ""

    def _jump(self, T: np.ndarray, T_pred: np.ndarray) -> str:
        dt, dr = pose_distance(T_pred, T)
        if dt > self.pin.max_correction_m or dr > self.pin.max_correction_rad:
            return f"pose jumped {dt * 1e3:.1f} mm / {np.degrees(dr):.1f} deg from the prediction"
        return ""

    def _initialise(self, seq: int, stamp: int, mapping: np.ndarray, source: np.ndarray) -> PoseEstimate:
        if len(source) < self.pin.min_valid_points:
            return PoseEstimate(seq, stamp, self._T.copy(), TrackingState.LOST, 0, 0.0,
                                reason=f"too few points to start a map ({len(source)})")
        kf = PinKeyframe(0, seq, stamp, self._T.copy(), source)
        self.kfs.append(kf)
        self._ref = 0
        self._map_frame(mapping)
        self._last_tracked_stamp = stamp
        self._frames.append((seq, stamp, 0, np.eye(4)))
        return PoseEstimate(seq, stamp, self._T.copy(), TrackingState.OK, 0, 0.0, keyframe=True)

    def _map_frame(self, mapping: np.ndarray) -> None:
        T = self._T
        world = mapping @ T[:3, :3].T + T[:3, 3]
        assert self._ref is not None
        self._local = self.mapper.integrate(world, T[:3, 3], self._frame_no, self._ref, self._travel)
        self._last_mapped = self._frame_no

    def _accept(self, seq: int, stamp: int, mapping: np.ndarray, source: np.ndarray,
                result: PinRegistration, state: TrackingState) -> PoseEstimate:
        kcfg = self.config.keyframes
        T = orthonormalise(result.T)
        if self._last_tracked_stamp is not None and state is TrackingState.OK:
            dt = (stamp - self._last_tracked_stamp) * 1e-9
            if dt > 0:
                self._velocity = se3_log(inv(self._T) @ T) / dt
        self._travel += float(np.linalg.norm(T[:3, 3] - self._T[:3, 3]))
        self._T = T
        self._last_tracked_stamp = stamp
        if state is TrackingState.OK:
            self._residuals.append(float(result.residual))
        assert self._ref is not None
        dtrans, drot = pose_distance(self.kfs[self._ref].T_world, T)
        is_kf = state is TrackingState.RELOCALISED or dtrans > kcfg.translation_m or drot > kcfg.rotation_rad
        loop_closed = False
        if is_kf:
            kf = PinKeyframe(len(self.kfs), seq, stamp, T.copy(), source)
            self.kfs.append(kf)
            self.loops.add_odometry(self.kfs, self._ref, kf.id)
            self._ref = kf.id
            corrections = self.loops.try_close(self.kfs, kf.id, self.map)
            if corrections:
                loop_closed = True
                self.map.move_with_anchors(corrections)
                self.mapper.pool.move_with_anchors(corrections)
                self._T = self.kfs[kf.id].T_world.copy()
                self._update = TrajectoryUpdate(stamp, self.keyframes(), list(self.loops.loops))
        if is_kf or self._frame_no - self._last_mapped >= self.pin.map_every_frames:
            self._map_frame(mapping)
        ref = self.kfs[self._ref]
        self._frames.append((seq, stamp, ref.id, inv(ref.T_world) @ self._T))
        return self._estimate(seq, stamp, self._T, state, result, keyframe=is_kf, loop_closed=loop_closed)

    def _relocalise(self, seq: int, stamp: int, mapping: np.ndarray, source: np.ndarray) -> PoseEstimate:
        """Register against every neural point near the last trusted pose (no travel window),
        coarse to fine; resume tracking when the finest stage is trusted."""
        c = self.pin
        ids = self.map.select(self._T[:3, 3], c.local_radius_m)
        local = self.map.local_map(ids)
        T = self._T.copy()
        result: PinRegistration | None = None
        for scale in (c.relocalise_kernel_scale, c.relocalise_kernel_scale ** 0.5, 1.0):
            result = register(self.map, local, source, T, c, use_prior=False, kernel_scale=scale,
                              max_residual_m=c.max_residual_m * max(scale, 1.0))
            if not result.ok:
                break
            T = result.T
        assert result is not None
        if not result.ok:
            why = result.reason
        else:
            why = "pose jump" if self._jump(result.T, self._T) else self._degenerate(result) or self._poor_fit(result)
        if not why:
            self._lost = False
            self._velocity = np.zeros(6)
            self._local = local
            return self._accept(seq, stamp, mapping, source, result, TrackingState.RELOCALISED)
        return self._estimate(seq, stamp, self._T, TrackingState.LOST, result,
                              reason=f"relocalisation failed: {why}")

    def _estimate(self, seq: int, stamp: int, T: np.ndarray, state: TrackingState,
                  result: PinRegistration, keyframe: bool = False, loop_closed: bool = False,
                  reason: str = "") -> PoseEstimate:
        residual = float(result.residual) if np.isfinite(result.residual) else -1.0
        return PoseEstimate(seq, stamp, T.copy(), state, int(result.valid), residual,
                            conditioning=float(result.conditioning), keyframe=keyframe,
                            loop_closed=loop_closed, reason=reason)
