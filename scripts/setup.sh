#!/usr/bin/env bash
# Idempotent environment setup: Debian packages (when root), a virtual environment in .venv, the
# locked versions of every dependency (requirements/<profile>.txt) and the project, editable.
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
if [ "$profile" = test ]; then
  # the firmware's libFuzzer harness (clang, its fuzzer/ASan/UBSan runtimes) and its AVR image
  command -v clang++ >/dev/null 2>&1 || need_apt+=(clang)
  ls /usr/lib/llvm-*/lib/clang/*/lib/linux/libclang_rt.fuzzer-*.a >/dev/null 2>&1 || need_apt+=(libclang-rt-dev)
  command -v avr-g++ >/dev/null 2>&1 || need_apt+=(gcc-avr avr-libc binutils-avr)
fi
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
  run|test) ;;
  *) echo "usage: scripts/setup.sh [run|test]" >&2; exit 2 ;;
esac
# the exact versions come from the lock (requirements/<profile>.txt, docs/dependencies.md); a lock
# resolved from other pyproject ranges is an error, not a silent fresh resolution
"$PY" scripts/lock.py check "$profile"
lock="requirements/$profile.txt"
extras="$("$PY" scripts/lock.py extras "$profile")"
stamp="$VENV/.stembot-$profile.stamp"
# the lock and pyproject (its package list): a new package means a new editable install
want="$( (cat "$lock" pyproject.toml; echo "$profile") | sha256sum | cut -c1-16)"
if [ ! -f "$stamp" ] || [ "$(cat "$stamp")" != "$want" ]; then
  echo "[setup] installing $lock into $VENV (first run takes a few minutes)" >&2
  # (this machine's pip config names local index folders that may not exist: keep their warnings out)
  "$VENV/bin/python" -m pip install -q --disable-pip-version-check --require-hashes -r "$lock" \
    2> >(grep -v 'is ignored: it is neither' >&2)
  # the project itself, without resolving anything more (its build backend is in the lock too;
  # setuptools' notes on editable installs are for other layouts than this one)
  PYTHONWARNINGS="ignore::UserWarning" \
  "$VENV/bin/python" -m pip install -q --disable-pip-version-check --no-deps --no-build-isolation -e ".$extras" \
    2> >(grep -v 'is ignored: it is neither' >&2)
  "$VENV/bin/python" -m pip check >/dev/null || { "$VENV/bin/python" -m pip check >&2; exit 1; }
  echo "$want" > "$stamp"
fi
