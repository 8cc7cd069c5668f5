"""From the viewer's entities to Foxglove records (pure; no Zenoh, no foxglove).

The decoding, the map replica, the trajectories, the image throttle and the once-per-key error
reports are the viewer's own (``cli/viewer/scene.py``): ``FoxgloveScene`` is its ``Scene``, which
also remembers what an entity does not carry (the payload's capture stamp, the keyframes'
orientations). ``Mapping.records`` turns the entities of one ``log`` call into ``Record``s: a
topic, a Foxglove schema and the message as ``Msg`` trees of plain values, which ``sink.py``
builds into ``foxglove.messages`` objects (the only module that imports foxglove).

Topics (world z up, metres; frame ``world``, and ``camera`` in OpenCV axes):

- ``/tf`` FrameTransform world -> camera and ``/slam/pose`` PoseInFrame (``slam/pose``);
- ``/camera/calibration`` CameraCalibration, ``/camera/rgb`` RawImage rgb8 (CompressedImage jpeg
  with ``--jpeg``), ``/camera/depth`` RawImage 32FC1 in metres (``camera/rgbd``);
- ``/semantics/labels`` RawImage rgb8 in the class colours (``semantics/labels``);
- ``/slam/trajectory``, ``/slam/keyframes``, ``/sim/truth/trajectory`` PosesInFrame;
- ``/map`` PointCloud of the occupied voxels (x, y, z, class, red, green, blue, alpha);
- ``/planner/plan`` SceneUpdate (``path`` line, ``n`` and ``b`` arrows), ``/planner/goal`` SceneUpdate;
- ``/log`` Log (``name`` planner, actions, slam, robot, viewer);
- ``/robot/tof``, ``/robot/state``, ``/slam/stats``, ``/planner/stats``: JSON objects of numbers, to plot.

Header timestamps are the payload's own ``stamp_ns`` (its capture time) where it has one, else
the log time; the log time (the recording's ``log_time``, or the receive time live) is the
MCAP/WebSocket message time, as it is the viewer's timeline.
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field
from typing import Any, Iterable

import numpy as np

from cli.viewer import scene as S
from cli.viewer.scene import Entity, Scene
from common.codec import encode_image
from common.se3 import matrix_to_quaternion

WORLD_FRAME, CAMERA_FRAME = "world", "camera"
JSON = "json"  # the schema of the plottable records: a JSON object of numbers

# Foxglove schema of every topic (``JSON``: a JSON object), in the order the layout lists them
TOPICS: dict[str, str] = {
    "/tf": "FrameTransform",
    "/slam/pose": "PoseInFrame",
    "/camera/calibration": "CameraCalibration",
    "/camera/rgb": "RawImage",  # CompressedImage with --jpeg
    "/camera/depth": "RawImage",
    "/semantics/labels": "RawImage",
    "/slam/trajectory": "PosesInFrame",
    "/slam/keyframes": "PosesInFrame",
    "/sim/truth/trajectory": "PosesInFrame",
    "/map": "PointCloud",
    "/planner/plan": "SceneUpdate",
    "/planner/goal": "SceneUpdate",
    "/log": "Log",
    "/robot/tof": JSON,
    "/robot/state": JSON,
    "/slam/stats": JSON,
    "/planner/stats": JSON,
}
_TRACKS = {S.TRAJ_SLAM: "/slam/trajectory", S.TRAJ_KEYFRAMES: "/slam/keyframes", S.TRAJ_TRUTH: "/sim/truth/trajectory"}
# a scalar entity's folder -> (topic, prefix of its field); field = prefix + the entity's last name
_SCALARS = {"robot/tof": ("/robot/tof", ""), "robot/motors": ("/robot/state", "motor"),
            "robot/pid": ("/robot/state", "pid_"), "robot/attitude": ("/robot/state", ""),
            "slam": ("/slam/stats", ""), "planner": ("/planner/stats", "")}
_LEVELS = {"DEBUG": "Debug", "INFO": "Info", "WARN": "Warning", "ERROR": "Error"}
POINT_FIELDS = (("x", 0, "Float32"), ("y", 4, "Float32"), ("z", 8, "Float32"), ("class", 12, "Uint8"),
                ("red", 13, "Uint8"), ("green", 14, "Uint8"), ("blue", 15, "Uint8"), ("alpha", 16, "Uint8"))
POINT_DTYPE = np.dtype({"names": [f[0] for f in POINT_FIELDS], "offsets": [f[1] for f in POINT_FIELDS],
                        "formats": ["<f4" if f[2] == "Float32" else "u1" for f in POINT_FIELDS], "itemsize": 17})


@dataclass
class Msg:
    """A Foxglove message (or nested message) of class ``name`` with keyword ``fields``; a field
    is a plain value, a ``Msg``, an ``Enum`` or a list of them."""

    name: str
    fields: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Enum:
    """A member of a Foxglove enumeration, e.g. ``Enum("LogLevel", "Info")``."""

    name: str
    member: str


@dataclass
class Record:
    """One message to write: ``payload`` is a ``Msg`` of schema ``schema``, or a dict for ``JSON``."""

    topic: str
    schema: str
    payload: Any


def m(name: str, /, **fields: Any) -> Msg:
    return Msg(name, fields)


def timestamp(t_ns: int) -> Msg:
    return m("Timestamp", sec=int(t_ns) // 1_000_000_000, nsec=int(t_ns) % 1_000_000_000)


def vec(name: str, v: Iterable[float]) -> Msg:
    x, y, z = (float(c) for c in v)
    return m(name, x=x, y=y, z=z)


def colour(rgb: Iterable[int], alpha: float = 1.0) -> Msg:
    r, g, b = (int(c) for c in list(rgb)[:3])
    return m("Color", r=r / 255, g=g / 255, b=b / 255, a=float(alpha))


def pose(T: np.ndarray) -> Msg:
    """A Foxglove Pose of a 4x4 rigid transform."""
    T = np.asarray(T, np.float64)
    qx, qy, qz, qw = (float(c) for c in matrix_to_quaternion(T[:3, :3]))
    return m("Pose", position=vec("Vector3", T[:3, 3]), orientation=m("Quaternion", x=qx, y=qy, z=qz, w=qw))


def _translation(p: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = p
    return T


def _along(v: np.ndarray) -> np.ndarray:
    """A rotation taking +x onto the direction of ``v`` (Foxglove's arrows point along their +x)."""
    v = np.asarray(v, np.float64)
    n = float(np.linalg.norm(v))
    if n == 0:
        return np.eye(3)
    x = v / n
    helper = np.array([0.0, 0.0, 1.0]) if abs(x[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    y = np.cross(helper, x)
    y /= np.linalg.norm(y)
    return np.column_stack([x, y, np.cross(x, y)])


class FoxgloveScene(Scene):
    """The viewer's scene, remembering the capture stamp of the payload in hand (``stamp_ns``, 0
    when it has none or the entities come from a redraw) and the keyframes' full poses."""

    def __post_init__(self) -> None:
        super().__post_init__()
        self.stamp_ns = 0
        self.keyframe_poses = np.zeros((0, 4, 4))
        self._handlers = {topic: self._stamped(h) for topic, h in self._handlers.items()}

    def _stamped(self, handler):
        def run(msg: Any, t_ns: int) -> list[Entity]:
            self.stamp_ns = int(getattr(msg, "stamp_ns", 0) or 0)
            return handler(msg, t_ns)
        return run

    def _trajectory(self, tr, t_ns: int) -> list[Entity]:
        self.keyframe_poses = np.asarray(tr.poses, np.float64).reshape(-1, 4, 4)
        return super()._trajectory(tr, t_ns)


class Mapping:
    """Entities of the viewer's scene -> Foxglove ``Record``s; keeps the class colours of the
    label images (their annotation context) and counts the records per topic."""

    def __init__(self, scene: FoxgloveScene, *, jpeg_quality: int = 0) -> None:
        self.scene = scene
        self.jpeg_quality = jpeg_quality
        self.counts: dict[str, int] = defaultdict(int)
        self._label_colours = np.zeros((256, 3), np.uint8)
        self._intrinsics: tuple | None = None

    def topics(self) -> dict[str, str]:
        """Every topic this mapping writes, with its schema (RGB as CompressedImage with JPEG)."""
        return {**TOPICS, "/camera/rgb": "CompressedImage" if self.jpeg_quality else "RawImage"}

    def records(self, t_ns: int, entities: Iterable[Entity]) -> list[Record]:
        """The records of one batch of entities logged at ``t_ns`` (SceneUpdates and plottable
        objects of one batch on one topic are merged into one message)."""
        stamp = timestamp(self.scene.stamp_ns or t_ns)
        self.scene.stamp_ns = 0
        out: list[Record] = []
        scene_updates: dict[str, Msg] = {}
        plots: dict[str, dict] = {}
        for e in entities:
            for r in self._entity(e, stamp):
                if r.schema == "SceneUpdate" and r.topic in scene_updates:
                    for k in ("entities", "deletions"):
                        scene_updates[r.topic].fields[k] += r.payload.fields[k]
                elif r.schema == JSON and r.topic in plots:
                    plots[r.topic].update(r.payload)
                else:
                    if r.schema == "SceneUpdate":
                        scene_updates[r.topic] = r.payload
                    elif r.schema == JSON:
                        plots[r.topic] = r.payload
                    out.append(r)
        for r in out:
            self.counts[r.topic] += 1
        return out

    # -- one entity ---------------------------------------------------------------------------------
    def _entity(self, e: Entity, stamp: Msg) -> list[Record]:
        f, kind = e.fields, e.kind
        if kind == "Transform3D" and e.path == S.CAMERA:
            T = np.eye(4)
            T[:3, :3], T[:3, 3] = f["mat3x3"], f["translation"]
            p = pose(T)
            return [Record("/tf", "FrameTransform", m("FrameTransform", timestamp=stamp, parent_frame_id=WORLD_FRAME,
                                                       child_frame_id=CAMERA_FRAME, translation=p.fields["position"],
                                                       rotation=p.fields["orientation"])),
                    Record("/slam/pose", "PoseInFrame", m("PoseInFrame", timestamp=stamp, frame_id=WORLD_FRAME, pose=p))]
        if kind == "Pinhole":
            K = np.asarray(f["image_from_camera"], np.float64)
            w, h = (int(v) for v in f["resolution"])
            P = np.hstack([K, np.zeros((3, 1))])
            return [Record("/camera/calibration", "CameraCalibration", m(
                "CameraCalibration", timestamp=stamp, frame_id=CAMERA_FRAME, width=w, height=h,
                distortion_model="plumb_bob", D=[0.0] * 5, K=K.ravel().tolist(), R=np.eye(3).ravel().tolist(),
                P=P.ravel().tolist()))]
        if kind == "Image" and e.path == S.RGB:
            return [self._rgb(np.asarray(f["image"]), stamp)]
        if kind == "DepthImage":
            metres = np.ascontiguousarray(np.asarray(f["image"], np.float32) / np.float32(f["meter"]), "<f4")
            return [raw_image("/camera/depth", stamp, metres, "32FC1")]
        if kind == "AnnotationContext" and e.path == S.LABELS:
            self._label_colours[:] = 0
            for i, _name, rgba in f["classes"]:
                self._label_colours[i] = rgba[:3]
            return []
        if kind == "SegmentationImage":
            return [raw_image("/semantics/labels", stamp, self._label_colours[np.asarray(f["image"])], "rgb8")]
        if kind == "LineStrips3D" and e.path in _TRACKS:
            return [self._track(e.path, f, stamp)]
        if kind == "LineStrips3D" and e.path == S.PLAN_PATH:
            pts = [vec("Point3", p) for s in f["strips"] for p in np.asarray(s)]
            line = m("LinePrimitive", type=Enum("LinePrimitiveLineType", "LineStrip"), pose=pose(np.eye(4)),
                     thickness=2 * float(f["radii"][0]), points=pts, color=colour(f["colors"][0]))
            return [scene_update("/planner/plan", stamp, "path", lines=[line])]
        if kind == "Arrows3D":
            return [self._arrows(e.path, f, stamp)]
        if kind == "Points3D" and e.path == S.GOAL:
            return [self._goal(f, stamp)]
        if kind == "Boxes3D" and e.path == S.MAP:
            return [self._map(f, stamp)]
        if kind == "TextLog":
            level = Enum("LogLevel", _LEVELS.get(f.get("level", "INFO"), "Info"))
            return [Record("/log", "Log", m("Log", timestamp=stamp, level=level, message=f["text"],
                                            name=e.path.rsplit("/", 1)[-1]))]
        if kind == "Scalars":
            folder, name = e.path.rsplit("/", 1)
            topic, prefix = _SCALARS.get(folder, (f"/{folder}", ""))
            return [Record(topic, JSON, {"timestamp": dict(stamp.fields), prefix + name: float(f["scalars"][0])})]
        return []  # ViewCoordinates, the map's annotation context: nothing Foxglove needs

    def _rgb(self, rgb: np.ndarray, stamp: Msg) -> Record:
        if self.jpeg_quality:  # the camera frames' own JPEG codec
            data = encode_image(np.asarray(rgb, np.uint8), "jpeg", jpeg_quality=self.jpeg_quality)["data"]
            return Record("/camera/rgb", "CompressedImage", m("CompressedImage", timestamp=stamp, frame_id=CAMERA_FRAME,
                                                              data=data, format="jpeg"))
        return raw_image("/camera/rgb", stamp, rgb, "rgb8")

    def _track(self, path: str, f: dict, stamp: Msg) -> Record:
        if path == S.TRAJ_KEYFRAMES and len(self.scene.keyframe_poses):
            poses = [pose(T) for T in self.scene.keyframe_poses]
        else:
            poses = [pose(_translation(p)) for s in f["strips"] for p in np.asarray(s)]
        return Record(_TRACKS[path], "PosesInFrame", m("PosesInFrame", timestamp=stamp, frame_id=WORLD_FRAME, poses=poses))

    def _arrows(self, path: str, f: dict, stamp: Msg) -> Record:
        arrows = []
        for o, v in zip(np.asarray(f["origins"]), np.asarray(f["vectors"])):
            length = float(np.linalg.norm(v))
            if length == 0:
                continue
            T = np.eye(4)
            T[:3, :3], T[:3, 3] = _along(v), o
            arrows.append(m("ArrowPrimitive", pose=pose(T), shaft_length=0.7 * length, shaft_diameter=0.08 * length,
                            head_length=0.3 * length, head_diameter=0.2 * length, color=colour(f["colors"][0])))
        return scene_update("/planner/plan", stamp, path.rsplit("/", 1)[-1], arrows=arrows)

    def _goal(self, f: dict, stamp: Msg) -> Record:
        pts = np.asarray(f["positions"]).reshape(-1, 3)
        if len(pts) == 0:
            return Record("/planner/goal", "SceneUpdate", m("SceneUpdate", entities=[], deletions=[m(
                "SceneEntityDeletion", timestamp=stamp, type=Enum("SceneEntityDeletionType", "All"), id="")]))
        d = 2 * float(f["radii"][0])
        label = (f.get("labels") or [""])[0]
        spheres = [m("SpherePrimitive", pose=pose(_translation(p)), size=vec("Vector3", [d] * 3),
                     color=colour(f["colors"][0])) for p in pts]
        texts = [m("TextPrimitive", pose=pose(_translation(pts[0] + [0, 0, d])), billboard=True, font_size=14.0,
                   scale_invariant=True, color=colour(f["colors"][0]), text=str(label))]
        return scene_update("/planner/goal", stamp, "goal", spheres=spheres, texts=texts)

    def _map(self, f: dict, stamp: Msg) -> Record:
        centres = np.asarray(f["centers"], np.float64).reshape(-1, 3)
        pts = np.zeros(len(centres), POINT_DTYPE)
        pts["x"], pts["y"], pts["z"] = centres[:, 0], centres[:, 1], centres[:, 2]
        pts["class"] = np.asarray(f["class_ids"]).astype(np.uint8)
        rgb = np.asarray(f["colors"], np.uint8).reshape(-1, 3)
        pts["red"], pts["green"], pts["blue"], pts["alpha"] = rgb[:, 0], rgb[:, 1], rgb[:, 2], 255
        fields = [m("PackedElementField", name=n, offset=o, type=Enum("PackedElementFieldNumericType", t))
                  for n, o, t in POINT_FIELDS]
        return Record("/map", "PointCloud", m("PointCloud", timestamp=stamp, frame_id=WORLD_FRAME, pose=pose(np.eye(4)),
                                              point_stride=POINT_DTYPE.itemsize, fields=fields, data=pts.tobytes()))


def raw_image(topic: str, stamp: Msg, img: np.ndarray, encoding: str) -> Record:
    img = np.ascontiguousarray(img)
    h, w = img.shape[:2]
    return Record(topic, "RawImage", m("RawImage", timestamp=stamp, frame_id=CAMERA_FRAME, width=int(w), height=int(h),
                                       encoding=encoding, step=int(img.strides[0]), data=img.tobytes()))


def scene_update(topic: str, stamp: Msg, entity_id: str, **primitives: list) -> Record:
    entity = m("SceneEntity", timestamp=stamp, frame_id=WORLD_FRAME, id=entity_id, **primitives)
    return Record(topic, "SceneUpdate", m("SceneUpdate", entities=[entity], deletions=[]))
