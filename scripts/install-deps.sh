#!/usr/bin/env bash
# Installs what bfa needs to build and test, from Debian's package archive, when missing.
# Idempotent: does nothing when everything is there. Needs root (or sudo).
#
#   scripts/install-deps.sh [--aarch64] [PACKAGE...]
#
# --aarch64 also installs the AArch64 cross build's tools (the aarch64 preset,
# cmake/aarch64-linux-gnu.cmake): Debian's cross compiler, qemu-user-static to run the
# tests, and the arm64 libraries the core tests link (multiarch: dpkg --add-architecture
# arm64; the header-only ones are shared by the architectures).
set -euo pipefail

aarch64=0
extra=()
for a in "$@"; do
  if [ "$a" = "--aarch64" ]; then aarch64=1; else extra+=("$a"); fi
done

packages=(cmake g++ make pkg-config libeigen3-dev nlohmann-json3-dev libcli11-dev libpng-dev
          libcairo2-dev fonts-dejavu-core
          libgtest-dev libbenchmark-dev libopenblas-dev
          python3-dev pybind11-dev libdlpack-dev python3-numpy python3-pytest python3-torch
          libtorch-dev libsimde-dev "${extra[@]}")
if [ "$aarch64" -eq 1 ]; then
  packages+=(g++-aarch64-linux-gnu qemu-user-static libgtest-dev:arm64)
fi
missing=()
for p in "${packages[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ "${#missing[@]}" -eq 0 ]; then
  exit 0
fi
echo "installing: ${missing[*]}"
sudo_cmd=()
[ "$(id -u)" -eq 0 ] || sudo_cmd=(sudo)
export DEBIAN_FRONTEND=noninteractive
if [ "$aarch64" -eq 1 ] && ! dpkg --print-foreign-architectures | grep -qx arm64; then
  "${sudo_cmd[@]}" dpkg --add-architecture arm64
fi
"${sudo_cmd[@]}" apt-get update -qq
"${sudo_cmd[@]}" apt-get install -y -qq --no-install-recommends "${missing[@]}"
