#!/usr/bin/env bash
# The default build next to the native ones: builds bfa_bench with the presets
# release-plain (plain `-DCMAKE_BUILD_TYPE=Release`: no BFA_NATIVE, kernels chosen at run
# time, OpenBLAS when found), release (-O3 -march=native, Eigen GEMM) and release-blas
# (-O3 -march=native, OpenBLAS), then times them side by side, interleaved rounds
# (bench/compare_builds.py; the ratios are against `native-blas`).
#
#   bench/run_builds.sh [--no-build] [compare_builds.py options: --rounds N --only ...]
#
# OpenBLAS's environment as in run_compare.sh: OPENBLAS_CORETYPE / OPENBLAS_L2_SIZE unset,
# one thread (BFA_KEEP_OPENBLAS_ENV=1 keeps them).
set -euo pipefail
cd "$(dirname "$0")/.."
build=1
if [[ "${1:-}" == --no-build ]]; then
  build=0
  shift
fi
if [[ $build == 1 ]]; then
  for preset in release-plain release release-blas; do
    cmake --preset "$preset" -DBFA_BUILD_CLI=OFF -DBFA_BUILD_EXAMPLES=OFF >/dev/null
    cmake --build --preset "$preset" --target bfa_bench -j "${BFA_JOBS:-$(nproc)}"
  done
fi
envs=(OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1)
if [[ "${BFA_KEEP_OPENBLAS_ENV:-0}" != 1 ]]; then
  envs=(-u OPENBLAS_CORETYPE -u OPENBLAS_L2_SIZE "${envs[@]}")
fi
echo "machine: $(lscpu | sed -n 's/^Model name: *//p'), $(nproc) cores; load: $(cut -d' ' -f1-3 /proc/loadavg)"
exec env "${envs[@]}" /usr/bin/python3 bench/compare_builds.py \
  --bench plain=build/release-plain/bench/bfa_bench \
  --bench native-eigen=build/release/bench/bfa_bench \
  --bench native-blas=build/release-blas/bench/bfa_bench --ref native-blas "$@"
