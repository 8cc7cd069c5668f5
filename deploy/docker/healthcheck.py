#!/opt/venv/bin/python
"""Container healthcheck: healthy while the service's liveliness token is on the router.

Usage: ``stembot-healthcheck SERVICE`` (exit 0 when ``stembot/<robot>/alive/SERVICE`` is
declared), or ``stembot-healthcheck --tcp PORT`` for the router itself (exit 0 when it accepts
connections on 127.0.0.1:PORT). Connection settings come from the same ZENOH_* and STEMBOT_ROBOT
variables as the service, and the password from ZENOH_PASSWORD_FILE, so the check
authenticates as the same user; it gives up after a few seconds instead of waiting for the router."""

import os
import socket
import sys


def main() -> int:
    if len(sys.argv) == 3 and sys.argv[1] == "--tcp":
        try:
            socket.create_connection(("127.0.0.1", int(sys.argv[2])), timeout=3).close()
            return 0
        except OSError:
            return 1
    if len(sys.argv) != 2:
        print(__doc__, file=sys.stderr)
        return 2
    from common.bus import ZenohBus
    from common.session import bus_settings, open_session

    env = dict(os.environ)
    path = env.get("ZENOH_PASSWORD_FILE")
    if env.get("ZENOH_USER") and path and os.path.isfile(path):
        env["ZENOH_PASSWORD"] = open(path).read().strip()
    env.pop("ZENOH_LISTEN", None)  # the service's own listener is taken; the check is a client
    env["ZENOH_MODE"] = "client"
    settings = bus_settings(None, env)
    settings.connect_timeout_s = 4.0
    with open_session(settings) as session:
        alive = ZenohBus(session).alive(settings.keys.alive(sys.argv[1]), timeout=2.0)
    return 0 if alive else 1


if __name__ == "__main__":
    try:
        sys.exit(main())
    except Exception as exc:  # unreachable router, bad settings: unhealthy, with the reason
        print(f"unhealthy: {exc}", file=sys.stderr)
        sys.exit(1)
