#!/bin/sh
# End-to-end benchmark of bfa inside a LibTorch runtime (examples/libtorch): one control
# step of the pi0- and RDT-shaped policies at the real widths, with and without bfa,
# 1 and 2 threads, the modes interleaved step by step in one process, bf16 weights and
# encoder output (what a runtime deploys). Full depth is composed from two measured
# depths (per-layer cost = difference); one pi0 step is also measured at full depth to
# show that the composition holds. Then the prune-ratio curve (beta 0 -> 0.8) as a PNG.
#
# usage: bench/run_e2e.sh [BUILD_DIR] [OUT_DIR]   (BUILD_DIR: a configured tree with
#        BFA_LIBTORCH=ON, e.g. build/dev; OUT_DIR default build/e2e)
# env:   REPS (default 3; RDT_REPS default 1), THREADS (default 1,2), ONE_THREAD (threads of
#        the full-depth step and the curve, default 1), FULL_DEPTH=0 to skip the
#        full-depth pi0 step, SWEEP=0 to skip the curve. Weight files go to OUT_DIR/modules and are deleted at the end
#        (about 0.3-0.9 GB each; layers within a stack share one weight set, --tie).
set -eu
root=$(cd "$(dirname "$0")/.." && pwd)
build=${1:-$root/build/dev}
out=${2:-$root/build/e2e}
py=/usr/bin/python3
gen="$py $root/examples/libtorch/make_policies.py write --dtype bf16 --tie"
exe=$build/examples/libtorch/bfa_libtorch_policy_step
reps=${REPS:-3}
threads=${THREADS:-1,2}
one=${ONE_THREAD:-1}
mods=$out/modules
mkdir -p "$mods"
md=$out/e2e.md
: > "$md"
trap 'rm -rf "$mods"' EXIT

echo "# bfa in a LibTorch runtime: $(date -u +%Y-%m-%dT%H:%MZ), $(nproc) cores" >> "$md"

# pi0 at depths 1/1/1 and 2/2/2 -> composed 27/18/18
$gen --policy pi0 --out "$mods/pi0-d1" --enc-layers 1 --backbone-layers 1 --expert-layers 1
$gen --policy pi0 --out "$mods/pi0-d2" --enc-layers 2 --backbone-layers 2 --expert-layers 2
"$exe" bench --policy pi0 --dir "$mods/pi0-d1" --dir2 "$mods/pi0-d2" --bf16 \
  --threads "$threads" --reps "$reps" --out "$md"

# RDT at depths 1/2 and 2/4 (DiT blocks alternate language and image conditions) -> 27/28
$gen --policy rdt --out "$mods/rdt-d1" --enc-layers 1 --backbone-layers 2
$gen --policy rdt --out "$mods/rdt-d2" --enc-layers 2 --backbone-layers 4
"$exe" bench --policy rdt --dir "$mods/rdt-d1" --dir2 "$mods/rdt-d2" --bf16 \
  --threads "$threads" --reps "${RDT_REPS:-1}" --out "$md"
rm -rf "$mods/rdt-d1" "$mods/rdt-d2"

if [ "${SWEEP:-1}" != 0 ]; then
  "$exe" sweep --policy pi0 --dir "$mods/pi0-d1" --dir2 "$mods/pi0-d2" --bf16 --threads "$one" \
    --reps 1 --betas 0,0.1,0.2,0.3,0.4,0.5,0.6,0.7,0.8 --png "$out/prune_ratio_curve.png" \
    --out "$md"
fi
rm -rf "$mods/pi0-d1" "$mods/pi0-d2"

if [ "${FULL_DEPTH:-1}" != 0 ]; then
  $gen --policy pi0 --out "$mods/pi0-full" --enc-layers 27 --backbone-layers 18 --expert-layers 18
  "$exe" bench --policy pi0 --dir "$mods/pi0-full" --bf16 --threads "$one" --reps 1 --out "$md"
  rm -rf "$mods/pi0-full"
fi
echo "results: $md"
