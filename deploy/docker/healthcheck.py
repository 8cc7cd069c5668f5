#!/opt/venv/bin/python
"""Container healthcheck: healthy while the service's liveliness token is on the router.

Usage: stembot-healthcheck SERVICE. Connection settings come from the same ZENOH_* and
STEMBOT_ROBOT variables as the service itself (so it authenticates as the same user)."""

import sys

from common.bus import ZenohBus
from common.session import bus_settings, open_session


def main() -> int:
    service = sys.argv[1]
    settings = bus_settings(None)
    with open_session(settings) as session:
        alive = ZenohBus(session).alive(settings.keys.alive(service), timeout=2.0)
    return 0 if alive else 1


if __name__ == "__main__":
    sys.exit(main())
