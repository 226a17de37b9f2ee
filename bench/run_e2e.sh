#!/bin/sh
# End-to-end benchmark of bfa inside a LibTorch runtime (examples/libtorch): one control
# step of the pi0- and RDT-shaped policies at the real widths, with and without bfa,
# 1 and 2 threads, the modes interleaved step by step in one process. Full depth is
# composed from two measured depths (per-layer cost = difference), and each policy is
# also measured at full depth (full and pruned steps interleaved round by round; the
# ratio of every round and its median, in wall and in process CPU time). Then the
# prune-ratio curve (beta 0 -> 0.8) as a PNG. RDT's rows come in two schedules: the
# condition's K/V computed once per control step (a caching runtime) and projected again
# in every denoising step (the published inference code).
#
# usage: bench/run_e2e.sh [BUILD_DIR] [OUT_DIR]   (BUILD_DIR: a configured tree with
#        BFA_LIBTORCH=ON, e.g. build/dev; OUT_DIR default build/e2e)
# env:   REPS (default 2; RDT_REPS default 1), THREADS (default 1,2; RDT_THREADS default
#        THREADS), ONE_THREAD (threads of
#        the full-depth steps and the curve, default 1), FULL_DEPTH=0 to skip the
#        full-depth steps, SWEEP=0 to skip the curve, DTYPE=f32|bf16 (weights and encoder
#        output; default bf16 where the CPU has AVX-512 BF16, else f32: without it
#        LibTorch 1.13's bf16 GEMM is ~60x slower than its f32 one), MALLOC=keep|default
#        (policy_step --malloc), PI0=0 / RDT=0 to skip a policy, RDT_FULL_REPS (rounds of
#        the full-depth RDT step, default 1; each takes 7-9 min (f32, 1 thread) on a shared 2-core
#        AVX2 machine), RDT_FULL_REFERENCE=0 to
#        time only the K/V-caching schedule in the full-depth RDT step, RDT_COMPOSED=0 to
#        run only RDT's full-depth step. Weight files go to OUT_DIR/modules and are deleted at
#        the end (layers within a stack share one weight set, --tie).
set -eu
root=$(cd "$(dirname "$0")/.." && pwd)
build=${1:-$root/build/dev}
out=${2:-$root/build/e2e}
py=/usr/bin/python3
dtype=${DTYPE:-}
if [ -z "$dtype" ]; then
  if grep -q avx512_bf16 /proc/cpuinfo 2>/dev/null; then dtype=bf16; else dtype=f32; fi
fi
flag=""
[ "$dtype" = bf16 ] && flag="--bf16"
gen="$py $root/examples/libtorch/make_policies.py write --dtype $dtype --tie"
exe=$build/examples/libtorch/bfa_libtorch_policy_step
run="$exe"
reps=${REPS:-2}
threads=${THREADS:-1,2}
one=${ONE_THREAD:-1}
common="$flag --malloc ${MALLOC:-keep}"
mods=$out/modules
mkdir -p "$mods"
md=$out/e2e.md
: > "$md"
trap 'rm -rf "$mods"' EXIT

echo "# bfa in a LibTorch runtime: $(date -u +%Y-%m-%dT%H:%MZ), $(nproc) cores, $dtype" >> "$md"
grep -m1 "model name" /proc/cpuinfo >> "$md" || true
echo "load average at the start: $(cut -d' ' -f1-3 /proc/loadavg)" >> "$md"

# pi0 at depths 1/1/1 and 2/2/2 -> composed 27/18/18
if [ "${PI0:-1}" != 0 ] || [ "${SWEEP:-1}" != 0 ]; then
  $gen --policy pi0 --out "$mods/pi0-d1" --enc-layers 1 --backbone-layers 1 --expert-layers 1
  $gen --policy pi0 --out "$mods/pi0-d2" --enc-layers 2 --backbone-layers 2 --expert-layers 2
fi
if [ "${PI0:-1}" != 0 ]; then
  $run bench --policy pi0 --dir "$mods/pi0-d1" --dir2 "$mods/pi0-d2" $common \
    --threads "$threads" --reps "$reps" --out "$md"
fi

if [ "${PI0:-1}" != 0 ] && [ "${FULL_DEPTH:-1}" != 0 ]; then
  $gen --policy pi0 --out "$mods/pi0-full" --enc-layers 27 --backbone-layers 18 --expert-layers 18
  $run bench --policy pi0 --dir "$mods/pi0-full" $common --threads "$one" --reps 1 --warmup 0 \
    --modes full,pruned --out "$md"
  rm -rf "$mods/pi0-full"
fi

# RDT at depths 1/2 and 2/4 (DiT blocks alternate language and image conditions) -> 27/28
if [ "${RDT:-1}" != 0 ] && [ "${RDT_COMPOSED:-1}" != 0 ]; then
  $gen --policy rdt --out "$mods/rdt-d1" --enc-layers 1 --backbone-layers 2
  $gen --policy rdt --out "$mods/rdt-d2" --enc-layers 2 --backbone-layers 4
  $run bench --policy rdt --dir "$mods/rdt-d1" --dir2 "$mods/rdt-d2" $common \
    --threads "${RDT_THREADS:-$threads}" --reps "${RDT_REPS:-1}" --out "$md"
  rm -rf "$mods/rdt-d1" "$mods/rdt-d2"
fi

if [ "${RDT:-1}" != 0 ] && [ "${FULL_DEPTH:-1}" != 0 ]; then
  $gen --policy rdt --out "$mods/rdt-full" --enc-layers 27 --backbone-layers 28
  $run bench --policy rdt --dir "$mods/rdt-full" $common --threads "$one" \
    --reps "${RDT_FULL_REPS:-1}" --warmup 0 \
    --modes full,pruned --rdt-reference "${RDT_FULL_REFERENCE:-1}" --out "$md"
  rm -rf "$mods/rdt-full"
fi

if [ "${SWEEP:-1}" != 0 ]; then
  $run sweep --policy pi0 --dir "$mods/pi0-d1" --dir2 "$mods/pi0-d2" $common --threads "$one" \
    --reps 1 --warmup 0 --betas 0,0.2,0.4,0.6,0.8 --png "$out/prune_ratio_curve.png" \
    --out "$md"
fi
rm -rf "$mods/pi0-d1" "$mods/pi0-d2"
echo "results: $md"
