#!/usr/bin/env bash
# Build the local base image (no registry needed): debootstrap a minimal Debian bookworm with
# Python 3.11 and the few shared libraries our wheels link against, then `docker import` it.
#   deploy/build-base-image.sh [IMAGE]      (default stembot-base:bookworm)
# The rootfs tarball is cached in $STEMBOT_CACHE (default /var/cache/stembot) and reused.
set -euo pipefail
image="${1:-stembot-base:bookworm}"
cache="${STEMBOT_CACHE:-/var/cache/stembot}"
mirror="${DEBIAN_MIRROR:-http://deb.debian.org/debian}"
if docker image inspect "$image" >/dev/null 2>&1; then
  echo "[base] $image exists" >&2; exit 0
fi
mkdir -p "$cache"
tarball="$cache/rootfs-bookworm.tar"
if [ ! -f "$tarball" ]; then
  command -v debootstrap >/dev/null || { echo "[base] needs debootstrap (apt-get install debootstrap)" >&2; exit 2; }
  root="$(mktemp -d "$cache/rootfs.XXXX")"
  echo "[base] debootstrap bookworm into $root (a few minutes)" >&2
  debootstrap --variant=minbase \
    --include=python3,python3-venv,python3-pip,ca-certificates,libusb-1.0-0,libgomp1,libgl1,libglib2.0-0,procps \
    bookworm "$root" "$mirror" >"$cache/debootstrap.log" 2>&1 || { tail -20 "$cache/debootstrap.log" >&2; exit 1; }
  chroot "$root" apt-get clean
  rm -rf "$root"/var/lib/apt/lists/* "$root"/usr/share/doc/* "$root"/usr/share/man/*
  tar -C "$root" -cf "$tarball.tmp" . && mv "$tarball.tmp" "$tarball"
  rm -rf "$root"
fi
echo "[base] docker import $image" >&2
docker import --change 'ENV LANG=C.UTF-8 PYTHONUNBUFFERED=1' --change 'CMD ["/bin/bash"]' "$tarball" "$image" >/dev/null
echo "[base] $image ready" >&2
