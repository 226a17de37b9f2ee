#!/usr/bin/env bash
# Builds bfa_bench with both GEMM backends (presets `release` and `release-blas`), runs
# them next to the PyTorch version (compare_torch.py), round after round in one process
# tree, and prints one table of ratios. With `scale`, runs the cost-growth sweep instead.
#
#   bench/run_compare.sh [--no-build] [compare_torch.py options: --rounds N --batch ...]
#   bench/run_compare.sh scale [--no-build]
#
# OpenBLAS: this machine may export OPENBLAS_CORETYPE / OPENBLAS_L2_SIZE (for old OpenBLAS
# builds that misdetect the processor); they pin an older, slower kernel. This command
# alone runs with both unset (OpenBLAS then picks its kernel itself; the table's header
# says which); BFA_KEEP_OPENBLAS_ENV=1 keeps them. OpenBLAS and OpenMP are pinned to one
# thread; the batch rows set their own thread counts.
set -euo pipefail
cd "$(dirname "$0")/.."

mode=compare
if [[ "${1:-}" == scale ]]; then
  mode=scale
  shift
fi
build=1
if [[ "${1:-}" == --no-build ]]; then
  build=0
  shift
fi

eigen_bench="${BFA_EIGEN_BENCH:-build/release/bench/bfa_bench}"
blas_bench="${BFA_BLAS_BENCH:-build/release-blas/bench/bfa_bench}"
if [[ $build == 1 ]]; then
  for preset in release release-blas; do
    cmake --preset "$preset" -DBFA_BUILD_CLI=OFF -DBFA_BUILD_EXAMPLES=OFF >/dev/null
    cmake --build --preset "$preset" --target bfa_bench -j "${BFA_JOBS:-$(nproc)}"
  done
fi

envs=(OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1)
if [[ "${BFA_KEEP_OPENBLAS_ENV:-0}" != 1 ]]; then
  envs=(-u OPENBLAS_CORETYPE -u OPENBLAS_L2_SIZE "${envs[@]}")
fi

echo "machine: $(lscpu | sed -n 's/^Model name: *//p'), $(nproc) cores; load: $(cut -d' ' -f1-3 /proc/loadavg)"
if [[ $mode == scale ]]; then
  exec env "${envs[@]}" /usr/bin/python3 bench/scale_table.py \
    --bench eigen="$eigen_bench" --bench blas="$blas_bench" "$@"
fi
exec env "${envs[@]}" /usr/bin/python3 bench/compare_torch.py \
  --bench eigen="$eigen_bench" --bench blas="$blas_bench" "$@"
