# Shared by bench/run_compare.sh and bench/run_builds.sh (sourced, from the source root).
#
# bfa_build_bench PRESET...   configures each preset (no CLI, no examples) and builds its
#                             bfa_bench, with BFA_JOBS jobs (default: all cores)
# bfa_bench_env               sets the array bfa_envs: OpenBLAS and OpenMP on one thread,
#                             and OPENBLAS_CORETYPE / OPENBLAS_L2_SIZE unset (this machine
#                             may export them for old OpenBLAS builds that misdetect the
#                             processor; they pin an older, slower kernel);
#                             BFA_KEEP_OPENBLAS_ENV=1 keeps those two
# bfa_print_machine           one line: processor, cores, load average

bfa_build_bench() {
  local preset
  for preset in "$@"; do
    cmake --preset "$preset" -DBFA_BUILD_CLI=OFF -DBFA_BUILD_EXAMPLES=OFF >/dev/null
    cmake --build --preset "$preset" --target bfa_bench -j "${BFA_JOBS:-$(nproc)}"
  done
}

bfa_bench_env() {
  bfa_envs=(OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1)
  if [[ "${BFA_KEEP_OPENBLAS_ENV:-0}" != 1 ]]; then
    bfa_envs=(-u OPENBLAS_CORETYPE -u OPENBLAS_L2_SIZE "${bfa_envs[@]}")
  fi
}

bfa_print_machine() {
  echo "machine: $(lscpu | sed -n 's/^Model name: *//p'), $(nproc) cores;" \
    "load: $(cut -d' ' -f1-3 /proc/loadavg)"
}
