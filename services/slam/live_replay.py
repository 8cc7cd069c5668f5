"""Replay what a live SLAM node received (an MCAP recording of a mission) through the same backend.

Why: a live mission's ATE was 7-49 mm where the same kind of frames offline gave 0.3-0.5 mm.
Replaying the recording separates the data (dropped or late frames, blind stretches, turns) from
the node's live-only paths (the start pose, odometry sync): the frames the node processed (its
``slam/pose`` seqs), with every ``robot/state`` sample, through ``FastBackend`` with the node's
settings, anchored as the node was (``initial_pose``) or at the first frame's truth.

``stembot slam replay FILE`` prints the table (``compare``); ``load_live_recording`` and
``replay_live`` are the pieces the tests use. No bus: file I/O and numpy only.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from services.slam.backend import PoseEstimate, SlamError
from services.slam.config import SlamConfig


@dataclass
class StateSample:
    """One ``robot/state`` message as the node's odometry reads it."""

    stamp_ns: int
    vertical: float
    yaw: float
    yaw_rate_rad_s: float
    pitch: float
    log_ns: int = 0


@dataclass
class LiveRecording:
    """The inputs and outputs of a live SLAM node, from one recording."""

    frames: list  # common.messages.Frame, depth only, capture order
    frame_log_ns: dict[int, int]  # seq -> when the recorder got the frame
    states: list[StateSample]
    truth: dict[int, np.ndarray]  # seq -> true T_world_camera
    live: list  # common.messages.Pose the node published, in order
    live_log_ns: dict[int, int] = field(default_factory=dict)  # seq -> when its pose was recorded

    def processed_seqs(self) -> list[int]:
        """Seqs of the frames the live node processed (published a pose for)."""
        return [int(p.seq) for p in self.live]


def load_live_recording(path: str | Path) -> LiveRecording:
    """Read frames, ``robot/state``, ``sim/truth`` and ``slam/pose`` of a recording (``stembot
    record FILE camera/rgbd robot/state sim/truth slam/pose`` during a mission). Raises
    ``SlamError`` when it holds no frames or no live poses."""
    from common.errors import DecodeError
    from common.messages import Frame, Pose, RobotState
    from common.recording import RecordingError, read_mcap

    frames, flog, states, truth, live, llog = [], {}, [], {}, [], {}
    last = None
    try:
        for rec in read_mcap(path, ["stembot/*/camera/rgbd", "stembot/*/robot/state",
                                    "stembot/*/sim/truth", "stembot/*/slam/pose"]):
            topic = rec.key.split("/", 2)[-1]
            try:
                if topic == "camera/rgbd":
                    f = Frame.decode(rec.payload)
                    if last is not None and f.stamp_ns <= last:
                        continue
                    last = f.stamp_ns
                    f.rgb = None
                    frames.append(f)
                    flog[int(f.seq)] = rec.log_time_ns
                elif topic == "robot/state":
                    m = RobotState.decode(rec.payload)
                    states.append(StateSample(int(m.stamp_ns), m.vertical, m.yaw, m.yaw_rate_rad_s, m.pitch,
                                              rec.log_time_ns))
                elif topic == "sim/truth":
                    m = Pose.decode(rec.payload)
                    truth[int(m.seq)] = np.asarray(m.T_world_camera, float)
                elif topic == "slam/pose":
                    m = Pose.decode(rec.payload)
                    live.append(m)
                    llog[int(m.seq)] = rec.log_time_ns
            except DecodeError:
                continue
    except RecordingError as exc:
        raise SlamError(str(exc)) from None
    if not frames:
        raise SlamError(f"{path}: no camera/rgbd frames")
    if not live:
        raise SlamError(f"{path}: no slam/pose messages (record slam/pose with the frames)")
    states.sort(key=lambda s: s.stamp_ns)
    return LiveRecording(frames, flog, states, truth, live, llog)


def replay_live(rec: LiveRecording, config: SlamConfig, *, frames: str = "live", odometry: bool = True,
                anchor: str = "initial_pose") -> list[PoseEstimate]:
    """Run ``FastBackend`` over the recording as the node would: ``frames`` ``"live"`` (the
    frames the node processed) or ``"all"`` (every recorded frame); ``odometry``: with the
    recorded ``robot/state`` samples (all of them, as if each had arrived in time);
    ``anchor``: ``"initial_pose"`` (the config's, as the node) or ``"truth"`` (the first
    processed frame's true pose). Returns the per-frame estimates."""
    from services.slam.fast_backend import FastBackend
    from services.slam.odometry import CommandMotion, CommandOdometry

    if frames not in ("live", "all"):
        raise SlamError(f"frames must be 'live' or 'all', got {frames!r}")
    if anchor not in ("initial_pose", "truth"):
        raise SlamError(f"anchor must be 'initial_pose' or 'truth', got {anchor!r}")
    wanted = set(rec.processed_seqs()) if frames == "live" else None
    chosen = [f for f in rec.frames if wanted is None or int(f.seq) in wanted]
    if not chosen:
        raise SlamError("none of the live node's frames are in the recording")
    cfg = config
    backend = FastBackend(cfg)
    if anchor == "truth":
        # the first frame with a truth (a recorder that joined late misses the first ones)
        while chosen and int(chosen[0].seq) not in rec.truth:
            chosen = chosen[1:]
        if not chosen:
            raise SlamError("no sim/truth for any frame of the recording")
        backend.reanchor(rec.truth[int(chosen[0].seq)])
    odo = None
    if odometry and rec.states:
        odo = CommandOdometry(cfg.odometry, keep=len(rec.states) + 1)
        for s in rec.states:
            odo.add(s.stamp_ns, s.vertical, s.yaw, s.yaw_rate_rad_s, s.pitch)
    out = []
    for f in chosen:
        T_bc = getattr(f, "T_body_camera", None)
        if odo is not None and T_bc is not None:
            out.append(backend.process(f, odometry=CommandMotion(odo, T_bc)))
        else:
            out.append(backend.process(f))
    return out


def raw_ate_mm(poses: dict[int, np.ndarray], truth: dict[int, np.ndarray]) -> tuple[float, int]:
    """RMSE of the camera positions against the truth matched by seq, no alignment (what the
    mission report gives: the error the planner lived with), and the number matched."""
    common = sorted(set(poses) & set(truth))
    if not common:
        return float("nan"), 0
    d = np.array([poses[s][:3, 3] - truth[s][:3, 3] for s in common])
    return float(np.sqrt(np.mean(np.sum(d ** 2, axis=1))) * 1e3), len(common)


def aligned_ate_mm(poses: dict[int, np.ndarray], truth: dict[int, np.ndarray]) -> float:
    """RMSE after the Umeyama SE(3) alignment (``evaluation``): the trajectory's shape alone."""
    from services.slam.evaluation import umeyama

    common = sorted(set(poses) & set(truth))
    if len(common) < 3:
        return float("nan")
    P = np.array([poses[s][:3, 3] for s in common])
    Q = np.array([truth[s][:3, 3] for s in common])
    T, _ = umeyama(P, Q, with_scale=False)
    d = (T[:3, :3] @ P.T).T + T[:3, 3] - Q
    return float(np.sqrt(np.mean(np.sum(d ** 2, axis=1))) * 1e3)


def heading_error_deg(poses: dict[int, np.ndarray], truth: dict[int, np.ndarray]) -> tuple[float, float]:
    """(largest, last) rotation error about world z (the stem's axis, the heading a turn round
    the stem changes), in degrees, of the poses against the truth matched by seq: a turn whose
    angle SLAM got wrong leaves the map rotated about the stem by this much."""
    common = sorted(set(poses) & set(truth))
    if not common:
        return float("nan"), float("nan")
    z = []
    for s in common:
        E = truth[s][:3, :3] @ poses[s][:3, :3].T  # world-frame rotation from SLAM's to the truth
        z.append(np.degrees(np.arctan2(E[1, 0] - E[0, 1], E[0, 0] + E[1, 1])))
    z = np.abs(np.array(z))
    return float(z.max()), float(z[-1])


@dataclass
class ReplayRow:
    """One line of ``compare``: how one way of processing the recording did against the truth."""

    run: str
    poses: int
    raw_ate_mm: float
    aligned_ate_mm: float
    heading_max_deg: float
    heading_last_deg: float
    states: dict[str, int]

    def as_dict(self) -> dict:
        return {"run": self.run, "poses": self.poses, "raw_ate_mm": round(self.raw_ate_mm, 3),
                "aligned_ate_mm": round(self.aligned_ate_mm, 3), "heading_max_deg": round(self.heading_max_deg, 3),
                "heading_last_deg": round(self.heading_last_deg, 3), "states": self.states}


def _row(run: str, poses: dict[int, np.ndarray], states: list[str], truth: dict[int, np.ndarray]) -> ReplayRow:
    from collections import Counter

    raw, n = raw_ate_mm(poses, truth)
    hmax, hlast = heading_error_deg(poses, truth)
    return ReplayRow(run, n, raw, aligned_ate_mm(poses, truth), hmax, hlast, dict(Counter(states)))


def compare(rec: LiveRecording, config: SlamConfig) -> list[ReplayRow]:
    """The live node's poses beside the same recording processed offline: the frames it
    processed with and without the recorded commands, and every recorded frame, each anchored
    at the first frame's truth (evaluation aligns the start). Live within 2x of the first
    offline row means the live-only paths (timing, odometry sync) cost nothing; a gap to the
    ``all frames`` row is what the dropped frames cost. With ``config.initial_pose`` set (the
    mission's nominal start, ``--set initial_pose=[...]``) one more row anchors there, as a node
    without a measured start does: what an unmeasured start costs."""
    live = {int(p.seq): np.asarray(p.T_world_camera, float) for p in rec.live}
    rows = [_row("live (as published)", live, [p.state for p in rec.live], rec.truth)]
    for name, frames, odometry in (("offline, live frames, commands", "live", True),
                                   ("offline, live frames, no commands", "live", False),
                                   ("offline, every recorded frame, commands", "all", True)):
        est = replay_live(rec, config, frames=frames, odometry=odometry, anchor="truth")
        rows.append(_row(name, {int(e.seq): np.asarray(e.T_world_camera, float) for e in est},
                         [e.state.value for e in est], rec.truth))
    if config.initial_pose is not None:
        est = replay_live(rec, config, frames="live", odometry=True, anchor="initial_pose")
        rows.append(_row("offline, live frames, commands, at initial_pose",
                         {int(e.seq): np.asarray(e.T_world_camera, float) for e in est},
                         [e.state.value for e in est], rec.truth))
    return rows
