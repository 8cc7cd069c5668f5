#!/usr/bin/env bash
# Build a wheelhouse with every runtime dependency of the project (and the project itself), so
# `docker build` installs with `pip --no-index` and needs no network: the lab rig is offline.
#   deploy/make-wheels.sh [DIR] [cpu|gpu]      (default deploy/wheels cpu)
# Reuses what DIR already holds; a requirements stamp skips the work when nothing changed.
set -euo pipefail
cd "$(dirname "$0")/.."
dir="${1:-deploy/wheels}"; variant="${2:-cpu}"
py="${PYTHON:-python3}"
mkdir -p "$dir"
extras=""
[ "$variant" = gpu ] && extras="[torch]"
stamp="$dir/.stamp-$variant"
want="$( (cat pyproject.toml; echo "$variant") | sha256sum | cut -c1-16)"
if [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$want" ]; then
  echo "[wheels] $dir is up to date ($variant)" >&2; exit 0
fi
echo "[wheels] collecting wheels for stembot$extras into $dir" >&2
# (this machine's pip config names local index folders that may not exist: keep their warnings out)
"$py" -m pip wheel -q --wheel-dir "$dir" ".$extras" 2> >(grep -v 'is ignored: it is neither' >&2)
# the project itself is installed from source in the image: its wheel would change with every
# commit and make the image's dependency layer rebuild for nothing
rm -f "$dir"/stembot-*.whl
echo "$want" > "$stamp"
echo "[wheels] $(ls "$dir" | wc -l) files, $(du -sh "$dir" | cut -f1)" >&2
