#!/usr/bin/env bash
# Installs what is missing, builds the release preset's CLI and runs the main job on its
# embedded default (no input files needed).
set -euo pipefail
cd "$(dirname "$0")/.."
jobs="${BFA_JOBS:-$(nproc)}"

scripts/install-deps.sh

cmake -S . -B build/main -DCMAKE_BUILD_TYPE=Release -DBFA_NATIVE=ON -DBFA_BUILD_TESTS=OFF >/dev/null
cmake --build build/main -j "$jobs" --target bfa_example_prune_pi0
build/main/examples/bfa_example_prune_pi0 "$@"
