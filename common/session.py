"""The one place that opens Zenoh sessions.

Settings come from command-line flags, then the environment (``STEMBOT_ROBOT``, ``ZENOH_MODE``,
``ZENOH_CONNECT``, ``ZENOH_LISTEN``, ``ZENOH_CONFIG``, ``ZENOH_MULTICAST``), then defaults that
work on one machine with no router: a peer with multicast scouting on. Tests and deployments
switch scouting off and name endpoints explicitly (``tcp/127.0.0.1:7447``).

Always open a session with ``with open_session(settings) as session:``: a session with a
callback subscriber that is never closed hangs the interpreter at exit.
"""

from __future__ import annotations

import argparse
import json
import os
from dataclasses import dataclass, field
from typing import Mapping

import zenoh

from common.errors import ConfigError
from common.keys import Keys, validate_robot_id

MODES = ("peer", "client", "router")
DEFAULT_ROUTER_PORT = 7447


def _split(value: str) -> list[str]:
    return [v.strip() for v in value.split(",") if v.strip()]


def _check_endpoint(ep: str) -> str:
    if "/" not in ep or ep.split("/", 1)[0] not in ("tcp", "udp", "tls", "quic", "ws", "unixsock-stream", "serial"):
        raise ConfigError(f"endpoint {ep!r} must look like tcp/HOST:PORT")
    return ep


@dataclass
class BusSettings:
    """How this process joins the bus."""

    mode: str = "peer"
    connect: list[str] = field(default_factory=list)
    listen: list[str] = field(default_factory=list)
    robot: str = "stembot"
    multicast: bool = True
    config_file: str | None = None
    user: str | None = None
    password: str | None = None

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ConfigError(f"zenoh mode {self.mode!r} is not one of {', '.join(MODES)}")
        try:
            validate_robot_id(self.robot)
        except ValueError as exc:
            raise ConfigError(str(exc)) from None
        self.connect = [_check_endpoint(e) for e in self.connect]
        self.listen = [_check_endpoint(e) for e in self.listen]
        if self.config_file and not os.path.isfile(self.config_file):
            raise ConfigError(f"zenoh config file {self.config_file!r} does not exist")

    @property
    def keys(self) -> Keys:
        return Keys(self.robot)

    def to_zenoh_config(self) -> zenoh.Config:
        """Build the Zenoh config: the file first (if any), then our explicit settings over it."""
        try:
            conf = zenoh.Config.from_file(self.config_file) if self.config_file else zenoh.Config()
        except Exception as exc:  # zenoh raises ZError with the parser's message
            raise ConfigError(f"zenoh config file {self.config_file!r}: {exc}") from None
        conf.insert_json5("mode", json.dumps(self.mode))
        if self.connect:
            conf.insert_json5("connect/endpoints", json.dumps(self.connect))
        if self.listen:
            conf.insert_json5("listen/endpoints", json.dumps(self.listen))
        conf.insert_json5("scouting/multicast/enabled", json.dumps(bool(self.multicast)))
        if self.user:
            # the router's access control tells the planner from a laptop by this identity
            conf.insert_json5("transport/auth/usrpwd", json.dumps({"user": self.user, "password": self.password or ""}))
        if self.mode == "client" and self.connect:
            # a client started before its router keeps retrying instead of failing at open
            conf.insert_json5("connect/timeout_ms", "-1")
            conf.insert_json5("connect/exit_on_failure", "false")
        return conf

    def describe(self) -> str:
        parts = [f"mode={self.mode}", f"robot={self.robot}", f"multicast={'on' if self.multicast else 'off'}"]
        if self.connect:
            parts.append("connect=" + ",".join(self.connect))
        if self.listen:
            parts.append("listen=" + ",".join(self.listen))
        if self.config_file:
            parts.append(f"config={self.config_file}")
        if self.user:
            parts.append(f"user={self.user}")
        return " ".join(parts)


def add_bus_arguments(parser: argparse.ArgumentParser) -> None:
    """The connection flags every command and service shares."""
    g = parser.add_argument_group("bus (flags override STEMBOT_ROBOT, ZENOH_* environment)")
    g.add_argument("--robot", help="robot id in keys stembot/<robot>/... (default stembot)")
    g.add_argument("--mode", choices=MODES, help="zenoh mode (default peer)")
    g.add_argument("-e", "--connect", action="append", metavar="ENDPOINT", help="endpoint to connect to, e.g. tcp/rig:7447 (repeatable)")
    g.add_argument("-l", "--listen", action="append", metavar="ENDPOINT", help="endpoint to listen on (repeatable)")
    g.add_argument("--no-multicast", action="store_true", default=None, help="switch multicast scouting off")
    g.add_argument("--zenoh-config", metavar="FILE", help="a zenoh JSON5 config file")
    g.add_argument("--user", help="zenoh user name for the router's access control (env ZENOH_USER)")
    g.add_argument("--password-file", metavar="FILE", help="file holding the zenoh password (env ZENOH_PASSWORD)")


def bus_settings(args: argparse.Namespace | None = None, env: Mapping[str, str] | None = None) -> BusSettings:
    """Resolve settings: flags, then environment, then defaults."""
    env = os.environ if env is None else env
    a = vars(args) if args is not None else {}
    connect = a.get("connect") or _split(env.get("ZENOH_CONNECT", ""))
    listen = a.get("listen") or _split(env.get("ZENOH_LISTEN", ""))
    mode = a.get("mode") or env.get("ZENOH_MODE") or ("client" if connect and not listen else "peer")
    if a.get("no_multicast"):
        multicast = False
    elif "ZENOH_MULTICAST" in env:
        multicast = env["ZENOH_MULTICAST"].strip().lower() in ("1", "true", "on", "yes")
    else:
        # explicit endpoints mean a known topology: do not also scout
        multicast = not (connect or listen)
    return BusSettings(
        mode=mode,
        connect=list(connect),
        listen=list(listen),
        robot=a.get("robot") or env.get("STEMBOT_ROBOT") or "stembot",
        multicast=multicast,
        config_file=a.get("zenoh_config") or env.get("ZENOH_CONFIG") or None,
        user=a.get("user") or env.get("ZENOH_USER") or None,
        password=_password(a.get("password_file"), env),
    )


def _password(path: str | None, env: Mapping[str, str]) -> str | None:
    if path:
        try:
            return open(path).read().strip()
        except OSError as exc:
            raise ConfigError(f"--password-file {path!r}: {exc.strerror}") from None
    return env.get("ZENOH_PASSWORD") or None


def open_session(settings: BusSettings) -> zenoh.Session:
    """Open a Zenoh session; use it as a context manager so it is always closed."""
    conf = settings.to_zenoh_config()
    try:
        return zenoh.open(conf)
    except Exception as exc:
        raise ConfigError(f"cannot open zenoh session ({settings.describe()}): {exc}") from None


def loopback(port: int, *, mode: str = "peer", listen: bool = False, robot: str = "stembot") -> BusSettings:
    """Settings for tests and local launchers: explicit loopback endpoint, multicast off."""
    ep = f"tcp/127.0.0.1:{port}"
    return BusSettings(mode=mode, connect=[] if listen else [ep], listen=[ep] if listen else [],
                       robot=robot, multicast=False)


def free_port() -> int:
    """A TCP port free on loopback right now (for tests and launchers)."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])
