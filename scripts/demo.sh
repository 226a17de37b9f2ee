#!/usr/bin/env bash
# Installs what is missing, builds the CLI and runs the main job, `bfa demo`, on its
# embedded default (no input files): synthetic episodes -> annotation -> training ->
# pruning with every strategy -> the quality table and pictures in ./bfa-demo.
# Extra arguments go to `bfa demo` (see `build/main/src/cli/bfa demo --help`).
set -euo pipefail
cd "$(dirname "$0")/.."
jobs="${BFA_JOBS:-$(nproc)}"

scripts/install-deps.sh

cmake -S . -B build/main -DCMAKE_BUILD_TYPE=Release -DBFA_BUILD_TESTS=OFF \
  -DBFA_BUILD_EXAMPLES=OFF >/dev/null
cmake --build build/main -j "$jobs" --target bfa_cli
build/main/src/cli/bfa demo "$@"
