#!/usr/bin/env bash
# The main job: set up what is needed, then run `stembot demo` (arguments are passed on).
set -euo pipefail
cd "$(dirname "$0")/.."
scripts/setup.sh run
exec .venv/bin/stembot demo "$@"
