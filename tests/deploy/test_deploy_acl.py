"""The rig router's access control (deploy/zenoh/router.json5), on a real router process:
every client authenticates with its own user; only the planner's cmd/action puts, the
planner's and the operator's cmd/estop puts and the bridge's cmd/status puts are delivered, a
laptop subscribes to everything, and a client with a wrong password does not get in at all.
No Docker needed: the router runs as `stembot router --zenoh-config` with the repository's
config, only its dictionary path pointing at credentials made by make-credentials.sh."""

from __future__ import annotations

import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from common.errors import StembotError
from common.keys import Keys
from common.session import BusSettings, free_port, open_session

ROOT = Path(__file__).resolve().parents[2]


def wait_for(predicate, timeout: float, what: str):
    deadline = time.monotonic() + timeout
    while not (value := predicate()):
        if time.monotonic() > deadline:
            pytest.fail(f"timed out after {timeout} s waiting for {what}")
        time.sleep(0.05)
    return value


def port_open(port: int) -> bool:
    import socket

    with socket.socket() as s:
        s.settimeout(0.2)
        return s.connect_ex(("127.0.0.1", port)) == 0

pytestmark = pytest.mark.timeout(120)

CONFIG = ROOT / "deploy" / "zenoh" / "router.json5"
CMD_KEYS = ("cmd/action", "cmd/estop", "cmd/status")
# who may put each command key; everyone else in the dictionary must be refused
ALLOWED = {"cmd/action": {"planner"}, "cmd/estop": {"planner", "operator"}, "cmd/status": {"bridge"}}


@pytest.fixture(scope="module")
def rig(tmp_path_factory):
    """A router with the rig's ACL on a free port, and the passwords of every user."""
    tmp = tmp_path_factory.mktemp("acl")
    secrets = tmp / "secrets"
    subprocess.run(["bash", str(ROOT / "deploy" / "zenoh" / "make-credentials.sh"), str(secrets)], check=True,
                   capture_output=True, timeout=30)
    text = CONFIG.read_text()
    text, n = re.subn(r'dictionary_file:\s*"[^"]*"', f'dictionary_file: "{secrets / "credentials.txt"}"', text)
    assert n == 1, "router.json5 should name exactly one dictionary_file"
    conf = tmp / "router.json5"
    conf.write_text(text)
    port = free_port()
    out = open(tmp / "router.log", "w+")
    router = subprocess.Popen([sys.executable, "-m", "cli.main", "router", "--zenoh-config",
                               str(conf), "-l", f"tcp/127.0.0.1:{port}"], cwd=ROOT, stdout=out,
                              stderr=subprocess.STDOUT, text=True)
    try:
        wait_for(lambda: port_open(port) or router.poll() is not None, 30, what="the ACL router")
        assert router.poll() is None, (tmp / "router.log").read_text()
        users = dict(line.strip().split(":", 1) for line in (secrets / "credentials.txt").read_text().splitlines())
        yield port, users
    finally:
        router.terminate()
        router.wait(10)


def _session(port: int, user: str, password: str):
    return open_session(BusSettings(mode="client", connect=[f"tcp/127.0.0.1:{port}"], multicast=False,
                                    user=user, password=password, connect_timeout_s=10))


class Inbox:
    """A laptop's subscriber on every key of the robot."""

    def __init__(self, session) -> None:
        self.got: list[tuple[str, bytes]] = []
        self.lock = threading.Lock()
        self.sub = session.declare_subscriber(Keys("stembot").everything, self._on)

    def _on(self, sample) -> None:
        with self.lock:
            self.got.append((str(sample.key_expr), bytes(sample.payload.to_bytes())))

    def has(self, key: str, payload: bytes) -> bool:
        with self.lock:
            return (key, payload) in self.got


def _put_and_see(port: int, users: dict[str, str], who: str, topic: str, inbox: Inbox) -> bool:
    """``who`` puts a unique payload on ``topic`` and, as a control, on an uncommanded key;
    returns whether the laptop received the topic's put (the control must always arrive)."""
    keys = Keys("stembot")
    key, control = keys.topic(topic), keys.topic("planner/goal")
    tag = f"{who}-{topic}-{time.monotonic_ns()}".encode()
    with _session(port, who, users[who]) as s:
        pub, ctl = s.declare_publisher(key), s.declare_publisher(control)
        wait_for(lambda: ctl.matching_status.matching, 10, what=f"{who}'s control publisher to match")
        time.sleep(0.2)
        pub.put(tag)
        ctl.put(tag)
        # the control put was sent after the command put, over the same link: once it arrived,
        # the command put has either arrived too or been dropped by the router
        wait_for(lambda: inbox.has(control, tag), 10, what=f"{who}'s control put on {control}")
        time.sleep(0.3)
        return inbox.has(key, tag)


@pytest.fixture(scope="module")
def laptop(rig):
    port, users = rig
    with _session(port, "laptop", users["laptop"]) as s:
        yield Inbox(s)


def test_the_config_is_the_one_compose_mounts_and_names_every_credential_user():
    compose = (ROOT / "compose.yaml").read_text()
    assert "./deploy/zenoh/router.json5:/etc/stembot/zenoh/router.json5" in compose
    script = (ROOT / "deploy" / "zenoh" / "make-credentials.sh").read_text()
    users = set(re.search(r"for user in ([^;]+);", script).group(1).split())
    text = CONFIG.read_text()
    # default allow with deny lists: a user missing from a list would get that right, so every
    # user of the dictionary is either allowed a command key or on its deny list
    for rule, key in (("not-planner", "cmd/action"), ("not-estop", "cmd/estop"), ("not-bridge", "cmd/status")):
        listed = set(re.findall(r'"(\w+)"', re.search(rf'id: "{rule}", usernames: \[([^\]]*)\]', text).group(1)))
        assert listed | ALLOWED[key] == users, (rule, users - listed - ALLOWED[key])
        assert not listed & ALLOWED[key]


@pytest.mark.parametrize("topic", CMD_KEYS)
def test_only_the_entitled_users_puts_on_command_keys_are_delivered(rig, laptop, topic):
    port, users = rig
    for who in ("planner", "operator", "bridge", "laptop", "slam"):
        delivered = _put_and_see(port, users, who, topic, laptop)
        assert delivered == (who in ALLOWED[topic]), f"{who} put {topic}: delivered={delivered}"


def test_a_wrong_password_does_not_get_in(rig):
    port, users = rig
    with pytest.raises(StembotError):
        with _session(port, "planner", users["planner"] + "x"):
            pass


def test_a_client_without_credentials_does_not_get_in(rig):
    port, _ = rig
    with pytest.raises(StembotError):
        with open_session(BusSettings(mode="client", connect=[f"tcp/127.0.0.1:{port}"], multicast=False,
                                      connect_timeout_s=5)):
            pass
