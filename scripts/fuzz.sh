#!/usr/bin/env bash
# Builds the libFuzzer harnesses (clang, -fsanitize=fuzzer,address,undefined) and runs
# each for a given time:
#
#   scripts/fuzz.sh [SECONDS] [extra libFuzzer flags...]     (default: 300 seconds each)
#
# Harnesses (tests/fuzz/): safetensors (the reader), loaders (tokens, scores and heads
# on top of it), text (box and phase files).
#
# Environment: BFA_FUZZ_BUILD_DIR (default build-fuzz), BFA_FUZZ_JOBS (build jobs, 2),
# BFA_FUZZ_TARGETS (default "safetensors loaders text"), BFA_FUZZ_MERGE=1 (after the run,
# merge what the fuzzer found into the kept corpus tests/fuzz/corpus/<harness>/, keeping
# only inputs that add coverage; the ctests fuzz.replay.* replay that corpus).
# The working corpus lives in $BFA_FUZZ_BUILD_DIR/fuzz-corpus[-<harness>] and grows across
# runs; safetensors is seeded with valid files (tests/data/malformed/make_corpus.py
# --seeds) and the malformed corpus, the others with tests/fuzz/corpus/<harness>/. A
# crashing input lands in $BFA_FUZZ_BUILD_DIR/fuzz-artifacts[-<harness>]/: fix the bug,
# then keep the input as a regression test (tests/data/malformed/fuzz-<what>.safetensors
# for the reader, tests/fuzz/corpus/<harness>/ for the others).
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
targets="${BFA_FUZZ_TARGETS:-safetensors loaders text}"
for t in $targets; do
  cmake --build "$build" -j "$jobs" --target "fuzz_$t"
done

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

for t in $targets; do
  case "$t" in
    safetensors)
      echo "fuzz.sh: running fuzz_safetensors for ${secs}s" >&2
      "$build/tests/fuzz/fuzz_safetensors" "$corpus" "$seeds" "$root/tests/data/malformed" \
        -dict="$dict" -max_total_time="$secs" -max_len=4096 -timeout=10 -rss_limit_mb=2048 \
        -artifact_prefix="$artifacts/" -print_final_stats=1 "$@"
      ;;
    loaders | text)
      kept="$root/tests/fuzz/corpus/$t"
      work="$build/fuzz-corpus-$t"
      mkdir -p "$work" "$build/fuzz-artifacts-$t"
      echo "fuzz.sh: running fuzz_$t for ${secs}s" >&2
      "$build/tests/fuzz/fuzz_$t" "$work" "$kept" -dict="$root/tests/fuzz/$t.dict" \
        -max_total_time="$secs" -max_len=4096 -timeout=10 -rss_limit_mb=2048 \
        -artifact_prefix="$build/fuzz-artifacts-$t/" -print_final_stats=1 "$@"
      if [ "${BFA_FUZZ_MERGE:-0}" = 1 ]; then
        "$build/tests/fuzz/fuzz_$t" -merge=1 -max_len=4096 "$kept" "$work"
      fi
      ;;
    *) echo "fuzz.sh: unknown harness '$t'" >&2; exit 2 ;;
  esac
done
