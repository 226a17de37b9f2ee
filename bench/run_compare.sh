#!/usr/bin/env bash
# Builds bfa_bench as a user builds it (preset `release-plain`: no BFA_NATIVE, kernels
# chosen at run time, OpenBLAS) and natively with both GEMM backends (`release`,
# `release-blas`), runs them next to the PyTorch version (compare_torch.py), round after
# round in one process tree, and prints one table of ratios. With `scale`, runs the cost-growth sweep instead.
#
#   bench/run_compare.sh [--no-build] [compare_torch.py options: --rounds N --batch ...]
#   bench/run_compare.sh scale [--no-build]
#
# OpenBLAS and OpenMP on one thread, OPENBLAS_CORETYPE / OPENBLAS_L2_SIZE unset
# (bench/common.sh; OpenBLAS then picks its kernel itself, the table's header says which);
# the batch rows set their own thread counts. BFA_PLAIN_BENCH, BFA_EIGEN_BENCH and
# BFA_BLAS_BENCH name other binaries.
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

source bench/common.sh
eigen_bench="${BFA_EIGEN_BENCH:-build/release/bench/bfa_bench}"
blas_bench="${BFA_BLAS_BENCH:-build/release-blas/bench/bfa_bench}"
plain_bench="${BFA_PLAIN_BENCH:-build/release-plain/bench/bfa_bench}"
if [[ $build == 1 ]]; then
  if [[ $mode == scale ]]; then
    bfa_build_bench release release-blas
  else
    bfa_build_bench release-plain release release-blas
  fi
fi
bfa_bench_env
bfa_print_machine
if [[ $mode == scale ]]; then
  exec env "${bfa_envs[@]}" /usr/bin/python3 bench/scale_table.py \
    --bench eigen="$eigen_bench" --bench blas="$blas_bench" "$@"
fi
exec env "${bfa_envs[@]}" /usr/bin/python3 bench/compare_torch.py \
  --bench plain="$plain_bench" --bench eigen="$eigen_bench" --bench blas="$blas_bench" "$@"
