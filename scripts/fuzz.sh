#!/usr/bin/env bash
# Builds the safetensors libFuzzer harness (clang, -fsanitize=fuzzer,address,undefined)
# and runs it for a given time.
#
#   scripts/fuzz.sh [SECONDS] [extra libFuzzer flags...]     (default: 300 seconds)
#
# Environment: BFA_FUZZ_BUILD_DIR (default build-fuzz), BFA_FUZZ_JOBS (build jobs, 2).
# The working corpus lives in $BFA_FUZZ_BUILD_DIR/fuzz-corpus and grows across runs; it is
# seeded with valid files (tests/data/malformed/make_corpus.py --seeds) and the malformed
# corpus. A crashing input lands in $BFA_FUZZ_BUILD_DIR/fuzz-artifacts/: fix the bug, then
# keep the input as tests/data/malformed/fuzz-<what>.safetensors (a regression test).
set -euo pipefail

secs="${1:-300}"
[ "$#" -gt 0 ] && shift
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
build="${BFA_FUZZ_BUILD_DIR:-$root/build-fuzz}"
jobs="${BFA_FUZZ_JOBS:-2}"

can_link_libfuzzer() {
  command -v clang++ >/dev/null 2>&1 || return 1
  local tmp
  tmp="$(mktemp -d)"
  printf 'extern "C" int LLVMFuzzerTestOneInput(const unsigned char*, unsigned long) { return 0; }\n' \
    >"$tmp/probe.cpp"
  clang++ -fsanitize=fuzzer,address,undefined "$tmp/probe.cpp" -o "$tmp/probe" >/dev/null 2>&1
  local rc=$?
  rm -rf "$tmp"
  return $rc
}

if ! can_link_libfuzzer; then
  echo "fuzz.sh: clang with libFuzzer not found; installing clang and libclang-rt-14-dev" >&2
  sudo=""
  [ "$(id -u)" -ne 0 ] && sudo="sudo"
  $sudo apt-get install -y clang libclang-rt-14-dev
  can_link_libfuzzer || { echo "fuzz.sh: clang still cannot link libFuzzer" >&2; exit 1; }
fi

cmake -S "$root" -B "$build" -DCMAKE_CXX_COMPILER=clang++ -DCMAKE_BUILD_TYPE=RelWithDebInfo \
  -DBFA_BUILD_FUZZ=ON -DBFA_BUILD_TESTS=OFF -DBFA_BUILD_CLI=OFF -DBFA_BUILD_EXAMPLES=OFF \
  -DBFA_BUILD_BENCH=OFF -DBFA_INSTALL=OFF >/dev/null
cmake --build "$build" -j "$jobs" --target fuzz_safetensors

corpus="$build/fuzz-corpus"
seeds="$build/fuzz-seeds"
artifacts="$build/fuzz-artifacts"
mkdir -p "$corpus" "$seeds" "$artifacts"
if [ -x /usr/bin/python3 ]; then
  /usr/bin/python3 "$root/tests/data/malformed/make_corpus.py" --seeds "$seeds" >/dev/null
else
  echo "fuzz.sh: /usr/bin/python3 missing; running without the valid seed files" >&2
fi

# Tokens of the header grammar, so mutations produce well-formed JSON more often.
dict="$build/safetensors.dict"
cat >"$dict" <<'DICT'
"{"
"}"
"["
"]"
":"
","
"\""
"\"dtype\""
"\"shape\""
"\"data_offsets\""
"\"__metadata__\""
"\"F16\""
"\"BF16\""
"\"F32\""
"\"F64\""
"\"I32\""
"-"
"."
"e"
"0"
"1.0"
"4294967296"
"9223372036854775808"
"18446744073709551616"
"\\u0000"
"\\ud800"
"        "
DICT

echo "fuzz.sh: running fuzz_safetensors for ${secs}s" >&2
"$build/tests/fuzz/fuzz_safetensors" "$corpus" "$seeds" "$root/tests/data/malformed" \
  -dict="$dict" -max_total_time="$secs" -max_len=4096 -timeout=10 -rss_limit_mb=2048 \
  -artifact_prefix="$artifacts/" -print_final_stats=1 "$@"
