#!/bin/sh
# The CI check of the LibTorch example: writes small-depth policies (the real token shapes
# bfa sees: N x 1152 encoder output, K, RDT's N-row position embeddings; encoder MLP and
# backbone widths / 16 so the step runs in seconds), runs the C++ step and checks it
# against the Python reference (make_policies.py check): pi0 with f32 and bf16 encoder
# output, RDT with f32 (the precision run_e2e.sh deploys on a CPU without AVX-512 BF16;
# its side array and both backbone schedules). An RDT case costs ~16 s of CPU, so RDT
# runs in one precision only; bf16 encoder output is pi0's case.
# usage: check_step.sh POLICY_STEP_EXE WORK_DIR
set -eu
exe=$1
work=$2
py=${Python3_EXECUTABLE:-/usr/bin/python3}
here=$(cd "$(dirname "$0")" && pwd)
mkdir -p "$work"
"$py" "$here/make_policies.py" write --policy pi0 --out "$work" --mlp-scale 16 --narrow 16
"$py" "$here/make_policies.py" write --policy rdt --out "$work" --mlp-scale 16 --narrow 16 --backbone-layers 2
for policy in pi0 rdt; do
  for dtype in f32 bf16; do
    [ "$policy/$dtype" = rdt/bf16 ] && continue  # bf16 encoder output is checked with pi0
    flag=""
    [ "$dtype" = bf16 ] && flag="--bf16"
    echo "== $policy, encoder output $dtype"
    "$exe" check --policy "$policy" --dir "$work" $flag --dump "$work/$policy-$dtype.safetensors"
    "$py" "$here/make_policies.py" check --policy "$policy" --dir "$work" \
      --dump "$work/$policy-$dtype.safetensors"
  done
done
rm -f "$work"/*.pt
