#!/usr/bin/env bash
# Installs what bfa needs to build and test, from Debian's package archive, when missing.
# Idempotent: does nothing when everything is there. Needs root (or sudo).
set -euo pipefail

packages=(cmake g++ make pkg-config libeigen3-dev nlohmann-json3-dev libcli11-dev libpng-dev
          libcairo2-dev fonts-dejavu-core
          libgtest-dev libbenchmark-dev libopenblas-dev
          python3-dev pybind11-dev libdlpack-dev python3-numpy python3-pytest python3-torch
          libtorch-dev libsimde-dev "$@")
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
"${sudo_cmd[@]}" apt-get update -qq
"${sudo_cmd[@]}" apt-get install -y -qq --no-install-recommends "${missing[@]}"
