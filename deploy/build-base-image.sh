#!/usr/bin/env bash
# Build the local base image (no registry needed): debootstrap a minimal Debian bookworm with
# Python 3.11 and the few shared libraries our wheels link against, then `docker import` it.
#   deploy/build-base-image.sh [IMAGE]      (default stembot-base:bookworm)
# The rootfs tarball is cached in $STEMBOT_CACHE (default /var/cache/stembot), keyed by the package
# list, and reused; an image built from another package list is replaced.
set -euo pipefail
image="${1:-stembot-base:bookworm}"
cache="${STEMBOT_CACHE:-/var/cache/stembot}"
mirror="${DEBIAN_MIRROR:-http://deb.debian.org/debian}"
# libegl1/libgl1/libglib2.0-0: open3d (the simulator's ray casting); libgomp1: OpenMP wheels;
# libusb-1.0-0: the RealSense camera; procps: ps/pgrep for a person debugging a container
packages="python3,python3-venv,python3-pip,ca-certificates,libusb-1.0-0,libgomp1,libgl1,libegl1,libglib2.0-0,procps"
key="$(echo "bookworm $packages" | sha256sum | cut -c1-12)"
if [ "$(docker image inspect -f '{{index .Config.Labels "io.stembot.rootfs"}}' "$image" 2>/dev/null)" = "$key" ]; then
  echo "[base] $image exists" >&2; exit 0
fi
mkdir -p "$cache"
tarball="$cache/rootfs-bookworm-$key.tar"
if [ ! -f "$tarball" ]; then
  command -v debootstrap >/dev/null || { echo "[base] needs debootstrap (apt-get install debootstrap)" >&2; exit 2; }
  root="$(mktemp -d "$cache/rootfs.XXXX")"
  echo "[base] debootstrap bookworm into $root (a few minutes)" >&2
  debootstrap --variant=minbase --include="$packages" \
    bookworm "$root" "$mirror" >"$cache/debootstrap.log" 2>&1 || { tail -20 "$cache/debootstrap.log" >&2; rm -rf "$root"; exit 1; }
  chroot "$root" apt-get clean
  rm -rf "$root"/var/lib/apt/lists/* "$root"/usr/share/doc/* "$root"/usr/share/man/*
  tar -C "$root" -cf "$tarball.tmp" . && mv "$tarball.tmp" "$tarball"
  rm -rf "$root"
  find "$cache" -maxdepth 1 -name 'rootfs-bookworm*.tar' ! -name "$(basename "$tarball")" -delete  # older package lists
fi
echo "[base] docker import $image" >&2
docker import --change 'ENV LANG=C.UTF-8 PYTHONUNBUFFERED=1' --change "LABEL io.stembot.rootfs=$key" \
  --change 'CMD ["/bin/bash"]' "$tarball" "$image" >/dev/null
echo "[base] $image ready" >&2
