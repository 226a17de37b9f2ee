#!/usr/bin/env bash
# Installs what is missing, builds the development preset and runs the whole suite, then
# does the same under AddressSanitizer + UndefinedBehaviorSanitizer (all but
# Quality.TheDemoDefault, which trains the demo's heads at full length: ~4 min under ASan for
# code the other quality and training tests also run there), then the tests that use
# threads under ThreadSanitizer (one executable), then cross-builds the core library, its
# tests and the CLI for AArch64 and runs those tests under qemu-user-static (the aarch64
# preset: every AArch64 kernel set, with and without the dot product; BFA_TEST_AARCH64=0
# leaves this step out). This is what CI runs.
set -euo pipefail
cd "$(dirname "$0")/.."
jobs="${BFA_JOBS:-$(nproc)}"
aarch64="${BFA_TEST_AARCH64:-1}"

if [ "$aarch64" != 0 ]; then
  scripts/install-deps.sh --aarch64
else
  scripts/install-deps.sh
fi

cmake --preset dev
cmake --build --preset dev -j "$jobs"
ctest --preset dev -j "$jobs"

cmake --preset asan
cmake --build --preset asan -j "$jobs"
ctest --preset asan -j "$jobs"

cmake --preset tsan
cmake --build --preset tsan -j "$jobs"
ctest --preset tsan -j "$jobs"

if [ "$aarch64" != 0 ]; then
  cmake --preset aarch64
  cmake --build --preset aarch64 -j "$jobs"
  ctest --preset aarch64 -j "$jobs"
fi
