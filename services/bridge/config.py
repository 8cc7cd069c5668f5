"""Settings of the bridge service (defaults, then file, then ``STEMBOT_BRIDGE_*``, then ``--set``)."""

from __future__ import annotations

from dataclasses import dataclass, field

from common import d405
from common.config import ConfigSection, require_one_of
from common.errors import ConfigError

CAMERA_SOURCES = ("realsense", "sim", "mcap", "tum", "none")
MODES = ("hardware", "sim")
RGB_CODECS = ("raw", "jpeg", "png")   # what ``Frame.rgb_codec`` allows
DEPTH_CODECS = ("raw", "png")         # what ``Frame.depth_codec`` allows (lossless only)


@dataclass
class SerialConfig(ConfigSection):
    """The link to the Nano. ``port`` is a pyserial URL: ``/dev/ttyUSB0``, a pty path or symlink,
    ``loop://``, ``socket://host:port``, ``spy:///dev/ttyUSB0`` to dump the traffic in the field."""

    port: str = "/dev/ttyUSB0"
    baud: int = 115200             # the Nano's 16 MHz clock makes 115200 the fastest common rate
    heartbeat_s: float = 0.05      # 5 heartbeats per firmware watchdog period (250 ms)
    ack_timeout_s: float = 0.15    # a frame and its ack take ~5 ms on the wire; 30x margin
    ack_retries: int = 3           # a command is re-sent (same id: the Nano de-duplicates)
    hello_timeout_s: float = 0.3
    reconnect_initial_s: float = 0.05
    reconnect_max_s: float = 1.0   # back-off cap: a replugged Nano is found within a second

    def check(self) -> None:
        if self.heartbeat_s <= 0 or self.heartbeat_s > 0.1:
            raise ConfigError("serial.heartbeat_s must be within (0, 0.1] s: the Nano's watchdog is 250 ms")
        self.require_positive("baud", "ack_timeout_s", "hello_timeout_s", "reconnect_initial_s", prefix="serial.")
        if self.ack_retries < 0:
            raise ConfigError(f"serial.ack_retries must be >= 0, got {self.ack_retries}")
        if self.reconnect_max_s < self.reconnect_initial_s:
            raise ConfigError("serial.reconnect_max_s must be at least serial.reconnect_initial_s")


@dataclass
class ActionConfig(ConfigSection):
    """How ``cmd/action`` becomes a timed motion. Open loop (the 700:1 gearmotors have no
    encoders): effort = magnitude / (duration x speed at full command)."""

    motion_s: float = 0.3          # paper: ~300 ms of motion per step
    settle_s: float = 1.0          # paper: 1 s stationary for SLAM to settle and replanning
    max_motion_s: float = 2.0      # longer motions are rejected: the planner must split them
    vertical_speed_m_s: float = 0.015  # climbing speed at full command, loaded (sim.robot agrees)
    yaw_rate_rad_s: float = 1.25   # yaw at full command on the nominal 16 mm stem, for actions without radius_m
    yaw_surface_speed_m_s: float = 0.010  # the yaw wheels' speed on the bark at full command (sim.robot agrees):
                                          # an action's radius_m makes its turn rate this / radius_m
    default_effort: float = 0.6    # when an action gives no magnitude, only a duration
    min_effort: float = 0.15       # below this the gearmotors stall on static friction
    queue_size: int = 8            # queued actions beyond the running one; more are rejected
    done_margin_s: float = 0.5     # wait this long past the duration for the Nano's DONE
    #: services whose liveliness the motion depends on: when one of their tokens goes away (the
    #: process died, or this host lost its link to the router: Zenoh's lease runs out) the
    #: running action is stopped and the queue emptied, so a robot cut off from its planner
    #: never finishes motions planned on a world it can no longer report. Empty: never.
    commanders: tuple[str, ...] = ("planner",)
    #: how often the bridge asks the router's e-stop latch (``stembot router``) for the newest
    #: cmd/estop, so one sent while the bridge was away or cut off is applied when it is back
    estop_latch_poll_s: float = 1.0

    def check(self) -> None:
        if not (0 < self.motion_s <= self.max_motion_s <= 5.0):
            raise ConfigError("actions: need 0 < actions.motion_s <= actions.max_motion_s <= 5 s (the Nano's limit)")
        if self.settle_s < 0 or not (0 < self.min_effort <= self.default_effort <= 1):
            raise ConfigError("actions: need actions.settle_s >= 0 and 0 < actions.min_effort <= "
                              "actions.default_effort <= 1")
        self.require_positive("vertical_speed_m_s", "yaw_rate_rad_s", "yaw_surface_speed_m_s", prefix="actions.")
        if self.queue_size < 0 or self.done_margin_s < 0:
            raise ConfigError("actions.queue_size and actions.done_margin_s must be >= 0")
        if not 0 <= self.estop_latch_poll_s <= 10:
            raise ConfigError("actions.estop_latch_poll_s must be within [0, 10] s (0: never ask the latch)")


@dataclass
class PidConfig(ConfigSection):
    """Sent to the Nano at every (re)connect. Gains as in the paper, per mm and per 90 Hz tick."""

    kp: float = 20.0
    ki: float = 0.1
    kd: float = 5.0
    setpoint_m: float = 0.020      # d_ToF: 16-21 mm per plant in the paper
    enabled: bool = True

    def check(self) -> None:
        if not 0 < self.setpoint_m < 0.2:
            raise ConfigError("pid.setpoint_m must be within (0, 0.2) m (VL6180X range)")


@dataclass
class CameraSourceConfig(ConfigSection):
    """Where frames come from, and how they are published on ``camera/rgbd``."""

    source: str = "realsense"      # realsense | sim (needs mode=sim) | mcap | tum | none
    rate_hz: float = 15.0          # SLAM needs 10-15 Hz to stay in its convergence basin
    path: str = ""                 # MCAP file or TUM folder
    loop: bool = True              # replay sources start again at the end
    width: int = d405.DEFAULT_MODE[0]   # a D405 mode (the simulator's camera has the same)
    height: int = d405.DEFAULT_MODE[1]
    rgb_codec: str = "jpeg"        # raw | jpeg | png: JPEG cuts RGB ~10x on the wire
    depth_codec: str = "png"       # raw | png (lossless)
    tum_depth_scale: float = 5000.0  # TUM RGB-D depth PNGs: 5000 units per metre
    realsense_serial: str = ""     # pick one D405 when several are plugged in
    mcap_topic: str = ""           # key of the frames in the MCAP file ("" = any camera/rgbd)

    def check(self) -> None:
        require_one_of("camera.source", self.source, CAMERA_SOURCES)
        if self.source in ("mcap", "tum") and not self.path:
            raise ConfigError(f"camera.source={self.source} needs camera.path")
        if not 0 < self.rate_hz <= 120:
            raise ConfigError("camera.rate_hz must be within (0, 120]")
        require_one_of("camera.rgb_codec", self.rgb_codec, RGB_CODECS)
        require_one_of("camera.depth_codec", self.depth_codec, DEPTH_CODECS)
        self.require_positive("width", "height", "tum_depth_scale", prefix="camera.")


@dataclass
class SimConfig(ConfigSection):
    """``mode = "sim"``: the bridge process hosts the simulated world and a Nano emulator on a
    pty, and talks to it through pyserial exactly as to the real Nano."""

    plant: str = "bench_16mm"
    seed: int = 0
    firmware: str = "python"       # python (sim/firmware_emulator.py) | native (C++ host build)
    camera_noise: bool = True
    truth: bool = True             # publish sim/truth (ground-truth camera pose)
    start_segment: int = 0         # where the robot is put on the plant: stem segment,
    start_s: float = 0.04          # arc length along it (m),
    start_angle: float = 0.0       # and angle around it (rad, from the segment's first normal)
    stem_mesh: str = ""            # a lab's own scanned plant (sim.importer.load_plant): stem and leaf
    leaf_mesh: str = ""            # mesh files (PLY/OBJ/GLB/STL/OFF); when set they replace ``plant``
    pests: float = 0.0             # pest groups per dm^2 of leaf the camera sees (sim/pests.py); 0: none
    pest_seed: int = 0             # their draw (``sim.pests.PestConfig.seed``)

    def check(self) -> None:
        if not self.pests >= 0:
            raise ConfigError(f"sim.pests: need >= 0 pest groups per dm^2, got {self.pests}")
        if self.firmware not in ("python", "native"):
            raise ConfigError("sim.firmware must be python or native")
        if bool(self.stem_mesh) != bool(self.leaf_mesh):
            raise ConfigError("an imported plant needs both sim.stem_mesh and sim.leaf_mesh")


@dataclass
class BridgeConfig(ConfigSection):
    mode: str = "hardware"         # hardware | sim
    serial: SerialConfig = field(default_factory=SerialConfig)
    actions: ActionConfig = field(default_factory=ActionConfig)
    pid: PidConfig = field(default_factory=PidConfig)
    camera: CameraSourceConfig = field(default_factory=CameraSourceConfig)
    sim: SimConfig = field(default_factory=SimConfig)
    state_hz: float = 10.0         # robot/state publication (the Nano sends state at 10 Hz)

    def check(self) -> None:
        require_one_of("mode", self.mode, MODES)
        self.require_positive("state_hz")
        if self.camera.source == "sim" and self.mode != "sim":
            raise ConfigError("camera.source=sim needs mode=sim (the simulated world lives in the bridge)")
