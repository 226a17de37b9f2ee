#!/usr/bin/env bash
# Installs what is missing, builds the development preset and runs the whole suite, then
# does the same under AddressSanitizer + UndefinedBehaviorSanitizer (all but
# Quality.TheDemoDefault, which trains the demo's heads at full length: ~4 min under ASan for
# code the other quality and training tests also run there), then the tests that use
# threads under ThreadSanitizer (one executable). This is what CI runs.
set -euo pipefail
cd "$(dirname "$0")/.."
jobs="${BFA_JOBS:-$(nproc)}"

scripts/install-deps.sh

cmake --preset dev
cmake --build --preset dev -j "$jobs"
ctest --preset dev -j "$jobs"

cmake --preset asan
cmake --build --preset asan -j "$jobs"
ctest --preset asan -j "$jobs"

cmake --preset tsan
cmake --build --preset tsan -j "$jobs"
ctest --preset tsan -j "$jobs"
