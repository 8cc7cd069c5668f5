#!/bin/sh
# Entrypoint of every stembot image: reads what compose hands a container, then runs its command.
#  - /run/stembot/mission/mission.env (the compose `sim` profile's mission-setup writes it with
#    `stembot demo --write-env`): the services' settings of the simulated mission, as
#    STEMBOT_<SERVICE>_<FIELD> variables. Absent on a rig: the services run on their defaults.
#  - ZENOH_PASSWORD_FILE (a compose secret): the Zenoh password of ZENOH_USER, handed to the
#    command as --password-file so it never sits in the environment.
set -e
mission="${STEMBOT_MISSION_ENV:-/run/stembot/mission/mission.env}"
if [ -f "$mission" ]; then
  set -a; . "$mission"; set +a
fi
if [ -n "$ZENOH_USER" ] && [ -n "$ZENOH_PASSWORD_FILE" ] && [ "$#" -gt 0 ]; then
  exec "$@" --password-file "$ZENOH_PASSWORD_FILE"
fi
exec "$@"
