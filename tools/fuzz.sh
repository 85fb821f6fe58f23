#!/usr/bin/env bash
# Builds the libFuzzer harnesses of tests/fuzz/ (clang, ASan+UBSan, -DUPPERFACE_FUZZ=ON in a
# separate build folder) and runs each for a bounded time over its committed seed and regression
# corpora. Exits 1 when any harness has a finding (a crash, a sanitizer report, an exception that is
# not the project's own, an allocation over the cap, a hang); the input is kept in
# BUILD/findings/<harness>/ and, once fixed, belongs in tests/fuzz/regressions/<harness>/.
# Usage: tools/fuzz.sh [--seconds N] [--build-dir DIR] [--no-build] [HARNESS...]
#   --seconds N     per harness (default 300; .ci/run uses 10)
#   --build-dir DIR default build-fuzz
set -euo pipefail
cd "$(dirname "$0")/.."
SECONDS_EACH=300
BUILD=build-fuzz
BUILD_IT=1
HARNESSES=()
while [ $# -gt 0 ]; do
  case "$1" in
    --seconds) SECONDS_EACH="$2"; shift ;;
    --build-dir) BUILD="$2"; shift ;;
    --no-build) BUILD_IT=0 ;;
    -h|--help) sed -n '2,10p' "$0"; exit 0 ;;
    -*) echo "fuzz.sh: unknown option '$1'" >&2; exit 2 ;;
    *) HARNESSES+=("$1") ;;
  esac
  shift
done
command -v clang++ >/dev/null || { echo "fuzz.sh: clang++ is not installed (setup.sh installs clang)" >&2; exit 1; }

if [ "$BUILD_IT" -eq 1 ]; then
  launcher=()
  command -v ccache >/dev/null && launcher=(-DCMAKE_CXX_COMPILER_LAUNCHER=ccache -DCMAKE_C_COMPILER_LAUNCHER=ccache)
  cmake -S . -B "$BUILD" -DCMAKE_BUILD_TYPE= \
        -DCMAKE_C_COMPILER=clang -DCMAKE_CXX_COMPILER=clang++ -DUPPERFACE_FUZZ=ON "${launcher[@]}" >/dev/null
  cmake --build "$BUILD" -j2 --target upperface_fuzzers
fi
if [ ${#HARNESSES[@]} -eq 0 ]; then
  for f in tests/fuzz/*.cpp; do
    h="$(basename "$f" .cpp)"
    [ "$h" = replay ] || HARNESSES+=("$h")
  done
fi

export ASAN_OPTIONS="abort_on_error=1:detect_leaks=1:allocator_may_return_null=0:${ASAN_OPTIONS:-}"
export UBSAN_OPTIONS="print_stacktrace=1:halt_on_error=1:${UBSAN_OPTIONS:-}"
failed=()
for h in "${HARNESSES[@]}"; do
  bin="$BUILD/tests/fuzz/fuzz_$h"
  [ -x "$bin" ] || { echo "fuzz.sh: $bin was not built" >&2; failed+=("$h"); continue; }
  work="$BUILD/corpus/$h"
  findings="$BUILD/findings/$h"
  mkdir -p "$work" "$findings"
  dirs=("$work" "tests/fuzz/corpus/$h")
  [ -d "tests/fuzz/regressions/$h" ] && dirs+=("tests/fuzz/regressions/$h")
  log="$BUILD/findings/$h.log"
  touch "$log.start"
  # New inputs go to the first folder (the build's), never into the committed corpora. `timeout`
  # bounds the whole run even if libFuzzer itself stalls (-timeout only bounds one input).
  if timeout -k 10 $((SECONDS_EACH + 120)) \
       "$bin" -max_total_time="$SECONDS_EACH" -timeout=10 -rss_limit_mb=2048 -malloc_limit_mb=1024 \
       -max_len=262144 -print_final_stats=1 -artifact_prefix="$findings/" "${dirs[@]}" >"$log" 2>&1; then
    runs=$(sed -n 's/^stat::number_of_executed_units: *//p' "$log")
    echo "fuzz $h: ${runs:-?} executions in ${SECONDS_EACH} s, no finding"
  else
    echo "fuzz $h: FINDING (log: $log)" >&2
    grep -E "ERROR|SUMMARY|terminate|what\(\)|Test unit written" "$log" | head -8 >&2 || true
    # The input, also as base64 when small, so that a CI log alone is enough to reproduce it.
    find "$findings" -type f -newer "$log.start" | while read -r f; do
      bytes=$(stat -c %s "$f")
      echo "fuzz $h: input saved: $f ($bytes bytes); reproduce: $bin $f" >&2
      if [ "$bytes" -le 4096 ]; then echo "fuzz $h: base64: $(base64 -w0 "$f")" >&2; fi
    done
    failed+=("$h")
  fi
done
if [ ${#failed[@]} -gt 0 ]; then
  echo "fuzz.sh: findings in: ${failed[*]}" >&2
  exit 1
fi
echo "fuzz.sh: ${#HARNESSES[@]} harnesses, no finding"
