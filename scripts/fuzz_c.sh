#!/bin/sh
# Build the C core with clang's libFuzzer, AddressSanitizer and UBSan, and fuzz it (make fuzz-c).
#
#   scripts/fuzz_c.sh [SECONDS]        # default 60; FUZZ_C_BUILD (build/fuzz-c) holds the binary,
#                                       # new inputs go to $FUZZ_C_BUILD/corpus, findings to $FUZZ_C_BUILD/
#   FUZZ_C_RUNS=0 scripts/fuzz_c.sh    # replay the corpus only
#
# Needs Debian's clang (apt-get install clang). The harness is fuzz/fuzz_core_libfuzzer.c; the seed
# corpus is fuzz/corpus/core-c (read, not written).
set -eu
ROOT=$(cd "$(dirname "$0")/.." && pwd)
SECONDS_=${1:-${FUZZ_SECONDS:-60}}
CC=${CLANG:-clang}
OUT=${FUZZ_C_BUILD:-$ROOT/build/fuzz-c}
command -v "$CC" >/dev/null || { echo "fuzz_c.sh: $CC not found; install Debian's clang (apt-get install clang)" >&2; exit 2; }
mkdir -p "$OUT/corpus"
"$CC" -std=c99 -g -O1 -fno-omit-frame-pointer -fsanitize=fuzzer,address,undefined -fno-sanitize-recover=undefined \
    -Wall -Wextra -I "$ROOT/csrc/include" -I "$ROOT/csrc/src" \
    "$ROOT/fuzz/fuzz_core_libfuzzer.c" "$ROOT"/csrc/src/*.c -lm -o "$OUT/fuzz_core_c"
cd "$OUT"
SEEDS=
[ -d "$ROOT/fuzz/corpus/core-c" ] && SEEDS="$ROOT/fuzz/corpus/core-c"
export ASAN_OPTIONS=${ASAN_OPTIONS:-detect_leaks=1:abort_on_error=1}
export UBSAN_OPTIONS=${UBSAN_OPTIONS:-print_stacktrace=1:halt_on_error=1}
if [ "${FUZZ_C_RUNS:-}" = 0 ]; then
    exec ./fuzz_core_c -runs=0 corpus $SEEDS
fi
exec ./fuzz_core_c -max_total_time="$SECONDS_" -max_len=4096 -timeout=10 -print_final_stats=1 corpus $SEEDS
