"""The fast geometric backend: frame-to-model robust registration, keyframes, loops, relocalisation.

Per frame (``FastBackend.process``):

1. depth -> camera-frame points (range limits, stride), voxel-filtered to the registration size;
2. predict the pose with a constant-velocity model (twist per second, so dropped frames are
   bridged by the elapsed time, not by frame count);
3. register against the local map (the union of the newest keyframes) by robust Gauss-Newton with
   the prediction as a weak prior;
4. judge the result (``tracking.TrackingMonitor``): ``lost`` leaves the map untouched and holds the
   last trusted pose; following frames try to relocalise against stored keyframes;
5. after enough motion the frame becomes a keyframe: the local map is rebuilt and loop closure
   runs (``loop_closure.LoopCloser``), which may correct every keyframe pose.
"""

from __future__ import annotations

from collections import deque
from dataclasses import replace

import numpy as np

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
from common.se3 import inv, orthonormalise, pose_distance, se3_exp, se3_log, transform_points
from services.slam.keyframes import KeyframeStore
from services.slam.loop_closure import LoopCloser
from services.slam.odometry import CommandMotion, SlideAxis, body_motion_in_camera
from services.slam.preprocess import DepthProjector, voxel_downsample
from services.slam.registration import RegistrationResult, register
from services.slam.surface_follow import SurfacePath
from services.slam.tracking import LossCause, TrackingMonitor


class FastBackend(SlamBackend):
    """CPU backend for D405-range depth (see the module docstring). Implements ``SlamBackend``."""

    name = "fast"
    uses_odometry = True

    def __init__(self, config: SlamConfig | None = None,
                 initial_pose: np.ndarray | None = None) -> None:
        self.config = config or SlamConfig()
        self.config.validate()
        c = self.config
        if initial_pose is None:
            initial_pose = np.array(c.initial_pose, float).reshape(4, 4) if c.initial_pose else np.eye(4)
        self.initial_pose = orthonormalise(np.asarray(initial_pose, float))
        self.projector = DepthProjector(c.preprocess, c.registration.num_threads)
        self.monitor = TrackingMonitor(c.tracking)
        # Relocalisation trusts geometry only: the prediction is stale after a lost stretch.
        self._reloc_registration = replace(c.registration, prior_sigma_translation_m=1e3,
                                           prior_sigma_rotation_rad=1e3)
        o = c.odometry
        self._odometry_registration = replace(
            c.registration, prior_sigma_translation_m=o.prior_sigma_translation_m,
            prior_sigma_rotation_rad=o.prior_sigma_rotation_rad,
            degenerate_floor=c.tracking.degeneracy_min_eigenvalue if o.discount_degenerate else 0.0)
        # the camera's real slide direction (the body leans on the stem): a property of the
        # robot, not of the map, so it outlives reset()
        self.slide_axis = SlideAxis(c.odometry)
        self.reset()

    # -- SlamBackend -------------------------------------------------------------------------

    def reset(self) -> None:
        c = self.config
        self.store = KeyframeStore(c.keyframes.local_map_keyframes, c.preprocess.map_voxel_m,
                                   c.registration.normal_neighbours, c.registration.num_threads,
                                   covariances=c.registration.method == "gicp")
        self.loops = LoopCloser(c.loop, c.registration, c.tracking)
        self.monitor.reset()
        self._T = self.initial_pose.copy()  # last trusted pose
        self._velocity = np.zeros(6)  # twist per second, camera frame
        self._last_stamp: int | None = None
        self._last_tracked_stamp: int | None = None
        self._lost = False
        self._ref: int | None = None  # reference keyframe of the current frame
        self._frames: list[tuple[int, int, int, np.ndarray]] = []  # seq, stamp, kf id, T_kf_frame
        self._update: TrajectoryUpdate | None = None
        self._resume_left = 0  # frames left to relocalise against a resumed map
        self._blind_m = 0.0  # camera travel by dead reckoning alone since the last registered frame
        self._registered_stamp: int | None = None  # capture time of the last registered frame
        self._history: deque[tuple[int, np.ndarray]] = deque()  # registered (stamp, T) for the velocity
        # blind stretch along the mapped contact line: (line, slide so far, pitch departure at its start)
        self._follow: tuple[SurfacePath, float, float] | None = None
        self._held_pitch: float | None = None  # the pitch command that holds the body (learnt)
        self._pitch_dev = self._pitch_dev_before = 0.0  # commanded pitch beyond it since a fixed pose

    def reanchor(self, T_world_camera: np.ndarray) -> None:
        """Before the first frame: the world pose of the first tracked frame (the measured start)."""
        if len(self.store):
            raise RuntimeError("reanchor is only possible before the first frame")
        self.initial_pose = orthonormalise(np.asarray(T_world_camera, float))
        self._T = self.initial_pose.copy()

    # -- crash recovery ------------------------------------------------------------------------

    def local_map_points(self) -> np.ndarray:
        """World-frame points of the tracking window (what a restarted service resumes against)."""
        if len(self.store) == 0:
            return np.zeros((0, 3))
        return self.store.local_model().points.copy()

    def resume(self, T_world_camera: np.ndarray, points_world: np.ndarray) -> bool:
        """Start again after a crash: the saved local map becomes keyframe 0 at the saved pose,
        and the first frame relocalises against it (``relocalised``), so the new trajectory is
        in the old map's frame even when the robot moved after the last saved pose. When
        ``resume_attempts`` frames in a row fail to relocalise, the saved map is dropped and a
        new one starts at the saved pose (the old behaviour)."""
        c = self.config
        self.initial_pose = orthonormalise(np.asarray(T_world_camera, float))
        self.reset()
        pts = np.asarray(points_world, float).reshape(-1, 3)
        if len(pts) < c.tracking.min_inliers:
            return False  # too few points to relocalise against: a new map at the saved pose
        local = (inv(self.initial_pose)[:3, :3] @ pts.T).T + inv(self.initial_pose)[:3, 3]
        source = voxel_downsample(local, c.preprocess.voxel_m, c.registration.num_threads)
        kf = self.store.add(-1, 0, self.initial_pose, local, source)
        self._ref = kf.id
        self._lost = True
        self._resume_left = c.relocalisation.resume_attempts
        return True

    def trajectory_updates(self) -> TrajectoryUpdate | None:
        update, self._update = self._update, None
        return update

    def keyframes(self) -> list[KeyframePose]:
        return [KeyframePose(kf.id, kf.seq, kf.stamp_ns, kf.T_world.copy()) for kf in self.store.frames]

    def trajectory(self) -> list[tuple[int, int, np.ndarray]]:
        return [(seq, stamp, self.store[kf].T_world @ T_rel) for seq, stamp, kf, T_rel in self._frames]

    def process(self, frame: DepthFrameLike, odometry: CommandMotion | None = None) -> PoseEstimate:
        """``odometry(t0_ns, t1_ns)``: the commanded camera motion between two capture times
        (``services/slam/odometry.py``), or None; with it the prediction is the commanded motion
        (turned onto the learnt slide axis about ``odometry.pivot``) instead of constant
        velocity, and a degenerate view (bare stem) keeps tracking."""
        stamp = check_next_frame(frame, self._last_stamp)
        c = self.config
        points = self.projector.points(frame)
        source = voxel_downsample(points, c.preprocess.voxel_m, c.registration.num_threads)
        if len(source) > c.preprocess.max_source_points:
            pick = np.random.default_rng(int(frame.seq)).choice(len(source), c.preprocess.max_source_points,
                                                     replace=False)
            source = source[np.sort(pick)]
        self._last_stamp = stamp
        seq = int(frame.seq)

        if len(self.store) == 0:
            return self._initialise(seq, stamp, points, source, commanded=odometry is not None)
        commanded = odo = None
        if odometry is not None and self._last_tracked_stamp is not None:
            commanded = odometry(self._last_tracked_stamp, stamp)
            odo = self.slide_axis.correct(commanded, odometry.pivot)
            if self._lost:
                self._pitch_dev = 0.0  # the interval runs from the last trusted pose again
            self._pitch_dev_before = self._pitch_dev
            if odo is not None and c.odometry.pitch_rate_rad_s > 0:
                # the pitch loop's departures from its holding command (round a junction's
                # corner it leans the body in by ~0.35 rad, then out again)
                odo = odo @ odometry.pitch_motion(self._pitch_step(odometry, self._last_tracked_stamp, stamp))
        if self._lost and odo is not None and self._resume_left == 0:
            # Dead reckoning from the last trusted pose over the lost stretch: track from there
            # (a degenerate view lost before the commands arrived comes back at once).
            T_pred = self._T @ odo
            result = register(source, self.store.local_model(), T_pred, self._odometry_prior(odo))
            if self.monitor.check(result, T_pred, residual_floor=0.5 * c.registration.kernel_m,
                                  allow_degenerate=True, min_inliers=self._min_inliers(odo, result)).ok:
                self._lost = False
                self._velocity = np.zeros(6)
                return self._accept(seq, stamp, points, source, result, TrackingState.RELOCALISED)
        if self._lost:
            est = self._relocalise(seq, stamp, points, source)
            if self._resume_left > 0:
                self._resume_left = 0 if est.state is not TrackingState.LOST else self._resume_left - 1
                if self._resume_left == 0 and est.state is TrackingState.LOST:
                    self.reset()  # the saved map does not fit what the camera sees: start a new one
                    return self._initialise(seq, stamp, points, source, commanded=odometry is not None)
            return est

        dt = (stamp - (self._last_tracked_stamp or stamp)) * 1e-9
        since_registered = 0.0 if self._registered_stamp is None else (stamp - self._registered_stamp) * 1e-9
        T_pred = self._T @ odo if odo is not None else self._T @ se3_exp(self._velocity * dt)
        result = register(source, self.store.local_model(), T_pred,
                          self._odometry_prior(odo) if odo is not None else c.registration)
        verdict = self.monitor.check(result, T_pred, residual_floor=0.5 * c.registration.kernel_m,
                                     allow_degenerate=odo is not None,
                                     min_inliers=self._min_inliers(odo, result), dt_s=since_registered)
        if (not verdict.ok and odo is None and since_registered <= c.tracking.coast_max_s
                and verdict.cause in (LossCause.FEW_INLIERS, LossCause.JUMP)):
            # No commands to dead-reckon with: the constant-velocity prediction carries the
            # frame (a view blanked by a leaf nearer than 7 cm, a registration that jumped).
            self._T = orthonormalise(T_pred)
            self._last_tracked_stamp = stamp
            assert self._ref is not None
            ref = self.store[self._ref]
            self._frames.append((seq, stamp, ref.id, inv(ref.T_world) @ self._T))
            return self._estimate(seq, stamp, self._T, TrackingState.OK, result,
                                  reason=f"coasting ({verdict.reason}; {since_registered * 1e3:.0f} ms since "
                                         "the last registered frame)")
        if not verdict.ok and odo is not None and verdict.cause is LossCause.FEW_INLIERS:
            assert odometry is not None
            travel = float(np.linalg.norm(odo[:3, 3]))
            T_surface = self._follow_surface(odometry, stamp)
            if T_surface is not None or self._blind_m + travel <= c.odometry.blind_max_m:
                # Blind (nothing in range to register): the commanded motion alone, for a while;
                # a slide along the mapped surface where the map holds it (bends, inner corners).
                if T_surface is None:
                    self._blind_m += travel
                self._T = orthonormalise(T_surface if T_surface is not None else T_pred)
                self._last_tracked_stamp = stamp
                self._velocity = np.zeros(6)
                new_view = self._unmapped(source, self._T) >= c.odometry.min_inliers
                if new_view:
                    # Geometry the map does not hold yet (the far side of the stem after a turn):
                    # map it from the dead-reckoned pose, so the next frames register against it
                    # instead of staying blind until the budget runs out.
                    kf = self.store.add(seq, stamp, self._T, points, source)
                    self.loops.add_odometry(self.store, self._ref, kf.id)
                    self._ref = kf.id
                assert self._ref is not None
                ref = self.store[self._ref]
                self._frames.append((seq, stamp, ref.id, inv(ref.T_world) @ self._T))
                how = (f"along the mapped surface, {self._follow[1] * 1e3:.0f} mm"
                       if T_surface is not None and self._follow is not None
                       else f"{self._blind_m * 1e3:.0f} mm straight")
                return self._estimate(seq, stamp, self._T, TrackingState.OK, result, keyframe=new_view,
                                      dead_reckoning=True,
                                      reason=f"dead reckoning ({verdict.reason}; "
                                             f"{how} since the last registered frame"
                                             f"{'; new view mapped' if new_view else ''})")
        if not verdict.ok:
            self._lost = True
            self._velocity = np.zeros(6)
            self._pitch_dev = 0.0  # the lost stretch's commands are integrated again from the last pose
            return self._estimate(seq, stamp, self._T, TrackingState.LOST, result, reason=verdict.reason)
        if commanded is not None and result.min_eigenvalue >= c.tracking.degeneracy_min_eigenvalue:
            self.slide_axis.observe(commanded, inv(self._T) @ result.T)  # the geometry fixed every direction
            assert odometry is not None and self._last_tracked_stamp is not None
            self._learn_held_pitch(odometry, self._last_tracked_stamp, stamp)
        return self._accept(seq, stamp, points, source, result, TrackingState.OK)

    def _registered_velocity(self, stamp: int, T: np.ndarray) -> np.ndarray:
        """Twist per second from the oldest registered frame within ``velocity_window_s`` (or the
        newest one before) to ``T``: registered poses only (a coasted pose would feed the
        prediction back into itself), over a few frames (one frame's registration error is a
        fair share of the robot's 0.5-2 mm per frame; a coasted stretch runs on this velocity)."""
        window = self.config.tracking.velocity_window_s * 1e9
        while len(self._history) > 1 and stamp - self._history[1][0] >= window:
            self._history.popleft()
        if not self._history:
            return np.zeros(6)
        t0, T0 = self._history[0]
        dt = (stamp - t0) * 1e-9
        return se3_log(inv(T0) @ T) / dt if dt > 0 else np.zeros(6)

    def _unmapped(self, source: np.ndarray, T: np.ndarray) -> int:
        """Source points with no local-map point within the registration's gate at pose ``T``:
        what no registration from here could match."""
        model = self.store.local_model()
        if len(source) == 0 or model.tree is None:
            return len(source)
        _, ok = model.nearest(transform_points(T, source), self.config.registration.max_correspondence_m)
        return int(len(source) - np.count_nonzero(ok))

    # -- command odometry ----------------------------------------------------------------------

    def _pitch_step(self, odometry: CommandMotion, t0: int, t1: int) -> float:
        """The pitch change the pitch loop commanded over [t0, t1] beyond its holding command
        (learnt on well-conditioned frames: what holds the body against gravity), accumulated
        and kept within the body's lean-in limit (``pitch_min_rad`` less the learnt lean)."""
        o = self.config.odometry
        got = odometry.odometry.pitch_integral(t0, t1)
        if got is None or self._held_pitch is None:
            return 0.0
        raw = o.pitch_rate_rad_s * (got - self._held_pitch * (t1 - t0) * 1e-9)
        new = max(self._pitch_dev + raw, o.pitch_min_rad - self.slide_axis.angle_rad)
        step, self._pitch_dev = new - self._pitch_dev, new
        return step

    def _learn_held_pitch(self, odometry: CommandMotion, t0: int, t1: int) -> None:
        """A well-conditioned registration fixed the pose: the pitch command over its interval is
        (on average) what holds the body, and the accumulated departure starts again from it."""
        got = odometry.odometry.pitch_integral(t0, t1)
        if got is not None and t1 > t0:
            mean = got / ((t1 - t0) * 1e-9)
            self._held_pitch = mean if self._held_pitch is None else 0.8 * self._held_pitch + 0.2 * mean
        self._pitch_dev = 0.0

    def _follow_surface(self, odometry: CommandMotion, stamp: int) -> np.ndarray | None:
        """The camera pose after this frame's commanded slide with both wheel pairs on the mapped
        contact line (``surface_follow``), or None: a turn or a slide down was commanded, the
        stretch did not start at a registered frame, or the map does not hold the line that far
        (the caller then slides straight, within ``blind_max_m``)."""
        cfg = self.config.odometry.surface
        if not cfg.enabled or self._last_tracked_stamp is None:
            return None
        got = odometry.commanded(self._last_tracked_stamp, stamp)
        if got is None or abs(got[1]) > 1e-3 or got[0] < 0:
            self._follow = None  # a turn changes the face the wheels are on: the line is another
            return None
        if self._follow is None:
            if len(self.store) == 0:
                return None
            step = self.slide_axis.correct(body_motion_in_camera(1e-3, 0.0, self.config.odometry.stem_radius_m,
                                                                 odometry.T_body_camera), odometry.pivot)
            direction = step[:3, 3] / np.linalg.norm(step[:3, 3])
            # the pitch accumulated before this frame's step (``_pitch_step`` ran for it already)
            self._follow = (SurfacePath(cfg, self._T, odometry.T_body_camera, direction,
                                        self.store.local_model().points), 0.0, self._pitch_dev_before)
        path, slid, dev0 = self._follow
        T = path.camera_pose(slid + got[0], self._pitch_dev - dev0)
        if T is None:
            self._follow = None
            return None
        self._follow = (path, slid + got[0], dev0)
        return T

    def _odometry_prior(self, odo: np.ndarray):
        """Registration settings with the commanded motion's prior: its sigma grows with the
        commanded motion (slip is a fraction of what the wheels were told to do)."""
        o = self.config.odometry
        dt_m = float(np.linalg.norm(odo[:3, 3]))
        dr = float(np.linalg.norm(se3_log(odo)[3:]))
        return replace(self._odometry_registration,
                       prior_sigma_translation_m=o.prior_sigma_translation_m + o.prior_slip * dt_m,
                       prior_sigma_rotation_rad=o.prior_sigma_rotation_rad + o.prior_slip * dr)

    def _min_inliers(self, odo: np.ndarray | None, result: RegistrationResult) -> int | None:
        """The relaxed inlier floor only for a degenerate view carried by the commanded motion
        (a thin bare stem); a view with structure keeps the tracker's own floor."""
        if odo is None or result.min_eigenvalue >= self.config.tracking.degeneracy_min_eigenvalue:
            return None
        return self.config.odometry.min_inliers

    # -- steps ---------------------------------------------------------------------------------

    def _initialise(self, seq: int, stamp: int, points: np.ndarray, source: np.ndarray,
                    commanded: bool = False) -> PoseEstimate:
        # With the robot's commanded motion to hold the directions a thin bare stem leaves
        # unobserved, the degenerate view's floor (``odometry.min_inliers``) is enough to start.
        floor = self.config.odometry.min_inliers if commanded else self.config.tracking.min_inliers
        if len(source) < floor:
            # Nothing to build a map from (lens covered, everything out of range): wait.
            return PoseEstimate(seq, stamp, self._T.copy(), TrackingState.LOST, 0, 0.0,
                                reason=f"too few points to start a map ({len(source)})")
        kf = self.store.add(seq, stamp, self._T, points, source)
        self._ref = kf.id
        self._last_tracked_stamp = self._registered_stamp = stamp
        self._history.append((stamp, self._T.copy()))
        self._frames.append((seq, stamp, kf.id, np.eye(4)))
        return PoseEstimate(seq, stamp, self._T.copy(), TrackingState.OK, 0, 0.0, keyframe=True)

    def _accept(self, seq: int, stamp: int, points: np.ndarray, source: np.ndarray,
                result: RegistrationResult, state: TrackingState) -> PoseEstimate:
        c = self.config
        T = orthonormalise(result.T)
        # The first registration after a coasted stretch started from a stale prediction and may
        # sit in a shallow basin: it is kept as a pose, but a keyframe (which every later frame
        # inherits) waits until the next frame registers from it too.
        after_coast = (self._last_tracked_stamp is not None
                       and self._registered_stamp != self._last_tracked_stamp)
        if state is TrackingState.OK:
            self._velocity = self._registered_velocity(stamp, T)
        else:
            self._history.clear()
        self._history.append((stamp, T))
        self.monitor.accept(result)
        self._blind_m = 0.0
        self._follow = None
        self._registered_stamp = stamp
        self._T = T
        self._last_tracked_stamp = stamp
        assert self._ref is not None
        ref = self.store[self._ref]
        dtrans, drot = pose_distance(ref.T_world, T)
        is_kf = state is TrackingState.RELOCALISED or (not after_coast and (
            dtrans > c.keyframes.translation_m or drot > c.keyframes.rotation_rad
            or result.inlier_ratio < c.keyframes.min_overlap))
        loop_closed = False
        if is_kf:
            kf = self.store.add(seq, stamp, T, points, source)
            self.loops.add_odometry(self.store, self._ref, kf.id)
            self._ref = kf.id
            loops = self.loops.try_close(self.store, kf.id)
            if loops:
                loop_closed = True
                self._T = self.store[kf.id].T_world.copy()
                self._update = TrajectoryUpdate(stamp, self.keyframes(), list(self.loops.loops))
        ref = self.store[self._ref]
        self._frames.append((seq, stamp, ref.id, inv(ref.T_world) @ self._T))
        return self._estimate(seq, stamp, self._T, state, result, keyframe=is_kf,
                              loop_closed=loop_closed)

    def _relocalise(self, seq: int, stamp: int, points: np.ndarray, source: np.ndarray) -> PoseEstimate:
        """Register the frame against stored keyframes; resume tracking on the first that verifies."""
        c = self.config
        r = c.relocalisation
        ids = [self._ref] if self._ref is not None else []
        ids += [i for i in self.store.nearest(self._T, r.candidates) if i not in ids]
        best: RegistrationResult | None = None
        for kf_id in ids[: r.candidates]:
            kf = self.store[kf_id]
            model = self.store.submap(kf_id, 1)
            T_rel = inv(kf.T_world) @ self._T
            result = None
            for gate in r.max_correspondence_m:
                result = register(source, model, T_rel, self._reloc_registration,
                                  max_correspondence_m=gate)
                T_rel = result.T
            assert result is not None
            if (result.inlier_ratio >= r.min_inlier_ratio and result.residual <= r.max_residual_m
                    and result.min_eigenvalue >= c.tracking.degeneracy_min_eigenvalue
                    and result.inliers >= c.tracking.min_inliers):
                world = replace(result, T=kf.T_world @ result.T)
                self._lost = False
                self._ref = kf_id
                self._velocity = np.zeros(6)
                # The local map restarts from the keyframes around the one we relocalised on.
                w = c.keyframes.local_map_keyframes
                self.store.set_window(list(range(max(0, kf_id - w + 2), kf_id + 1)))
                return self._accept(seq, stamp, points, source, world, TrackingState.RELOCALISED)
            if best is None or result.inliers > best.inliers:
                best = result
        empty = RegistrationResult(self._T, 0, 0.0, float("inf"), 0.0, 0, False)
        return self._estimate(seq, stamp, self._T, TrackingState.LOST, best or empty,
                              reason="relocalisation failed")

    def _estimate(self, seq: int, stamp: int, T: np.ndarray, state: TrackingState,
                  result: RegistrationResult, keyframe: bool = False, loop_closed: bool = False,
                  reason: str = "", dead_reckoning: bool = False) -> PoseEstimate:
        residual = float(result.residual) if np.isfinite(result.residual) else -1.0
        return PoseEstimate(seq, stamp, T.copy(), state, int(result.inliers), residual,
                            conditioning=float(result.min_eigenvalue), keyframe=keyframe, loop_closed=loop_closed, reason=reason,
                            dead_reckoning=dead_reckoning)
