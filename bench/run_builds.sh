#!/usr/bin/env bash
# The default build next to the native ones: builds bfa_bench with the presets
# release-plain (plain `-DCMAKE_BUILD_TYPE=Release`: no BFA_NATIVE, kernels chosen at run
# time, OpenBLAS when found), release (-O3 -march=native, Eigen GEMM) and release-blas
# (-O3 -march=native, OpenBLAS), then times them side by side, interleaved rounds
# (bench/compare_builds.py; the ratios are against `native-blas`).
#
#   bench/run_builds.sh [--no-build] [compare_builds.py options: --rounds N --only ...]
#
# OpenBLAS's environment: bench/common.sh (bfa_bench_env).
set -euo pipefail
cd "$(dirname "$0")/.."
build=1
if [[ "${1:-}" == --no-build ]]; then
  build=0
  shift
fi
source bench/common.sh
if [[ $build == 1 ]]; then
  bfa_build_bench release-plain release release-blas
fi
bfa_bench_env
bfa_print_machine
exec env "${bfa_envs[@]}" /usr/bin/python3 bench/compare_builds.py \
  --bench plain=build/release-plain/bench/bfa_bench \
  --bench native-eigen=build/release/bench/bfa_bench \
  --bench native-blas=build/release-blas/bench/bfa_bench --ref native-blas "$@"
