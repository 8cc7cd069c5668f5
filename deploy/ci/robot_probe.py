"""Runs inside the bridge container (``docker exec -i CONTAINER python - < robot_probe.py``):
listens on the container's loopback (tcp/127.0.0.1:7448), where the `sim` service's bridge, a
Zenoh peer, also connects (compose.yaml), and subscribes to robot/state there. So it keeps
seeing the motors while the container's network to the router is cut. The bridge authenticates
to it with its own user and password (ZENOH_USER, ZENOH_PASSWORD_FILE), so the probe holds a
one-line dictionary of that user. Prints one JSON line per sample: stamp_ns, moving, action_id.
Ends after ``PROBE_SECONDS`` (default 600; the script itself comes on stdin)."""

import json
import os
import tempfile
import threading

from common.bus import ZenohBus
from common.messages import RobotState
from common.session import BusSettings, open_session

lock = threading.Lock()


def on_state(key: str, payload: bytes) -> None:
    m = RobotState.decode(payload)
    with lock:
        print(json.dumps({"stamp_ns": m.stamp_ns, "moving": bool(m.moving), "action_id": m.action_id,
                          "connected": bool(m.connected)}), flush=True)


user = os.environ.get("ZENOH_USER", "bridge")
password = open(os.environ.get("ZENOH_PASSWORD_FILE", "/run/secrets/zenoh")).read().strip()
tmp = tempfile.mkdtemp(prefix="probe")
with open(os.path.join(tmp, "dict.txt"), "w") as f:
    f.write(f"{user}:{password}\n")
with open(os.path.join(tmp, "zenoh.json5"), "w") as f:
    json.dump({"transport": {"auth": {"usrpwd": {"user": user, "password": password,
                                                 "dictionary_file": os.path.join(tmp, "dict.txt")}}},
               "scouting": {"gossip": {"enabled": False}}}, f)
settings = BusSettings(mode="peer", listen=["tcp/127.0.0.1:7448"], multicast=False,
                       robot=os.environ.get("STEMBOT_ROBOT", "stembot"), config_file=os.path.join(tmp, "zenoh.json5"))
with open_session(settings) as session:
    sub = ZenohBus(session).subscribe(settings.keys.topic("robot/state"), on_state)
    print(json.dumps({"probe": "ready"}), flush=True)
    threading.Event().wait(float(os.environ.get("PROBE_SECONDS", "600")))
    sub.undeclare()
