#!/usr/bin/env bash
# Idempotent environment setup: Debian packages (when root), a virtual environment in .venv,
# and the project installed editable with the extras asked for.
#   scripts/setup.sh            # what the main job needs
#   scripts/setup.sh test       # plus test, benchmark and model-backend dependencies
set -euo pipefail
cd "$(dirname "$0")/.."
profile="${1:-run}"
PY="${PYTHON:-python3}"
VENV="${STEMBOT_VENV:-.venv}"

need_apt=()
ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0' || need_apt+=(libusb-1.0-0)   # open3d links it
command -v g++ >/dev/null 2>&1 || need_apt+=(g++)                                 # host build of the firmware
command -v make >/dev/null 2>&1 || need_apt+=(make)
if [ "${#need_apt[@]}" -gt 0 ]; then
  if [ "$(id -u)" = 0 ]; then
    echo "[setup] apt-get install ${need_apt[*]}" >&2
    (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${need_apt[@]}") >/dev/null
  else
    echo "[setup] warning: missing Debian packages ${need_apt[*]}; install them (sudo apt-get install ${need_apt[*]})" >&2
  fi
fi

"$PY" -c 'import sys; assert sys.version_info >= (3, 11), "Python >= 3.11 is required"'
[ -x "$VENV/bin/python" ] || { echo "[setup] creating $VENV" >&2; "$PY" -m venv "$VENV"; }

case "$profile" in
  run)  extras="" ;;
  test) extras="[dev,bench,viewer,samclip,pin]" ;;
  *) echo "usage: scripts/setup.sh [run|test]" >&2; exit 2 ;;
esac
stamp="$VENV/.stembot-$profile.stamp"
want="$( (cat pyproject.toml; echo "$extras") | sha256sum | cut -c1-16)"
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
  echo "[setup] installing stembot$extras into $VENV (first run takes a few minutes)" >&2
  "$VENV/bin/python" -m pip install -q --upgrade pip >/dev/null
  "$VENV/bin/python" -m pip install -q -e ".$extras"
  echo "$want" > "$stamp"
fi
