#!/usr/bin/env bash
# `make test-sanitize`: the native code (CasADi's generated C and the hand-written C
# programs) built with AddressSanitizer and UndefinedBehaviorSanitizer, then the tests of
# the hand-written C and a short study of every library system run on it (about 5 min on
# 2 cores). Any sanitizer report, from this process or any worker, fails the target
# (reports go to files, checked at the end): a memory error in that C would not crash a
# normal build, it would change numbers.
set -euo pipefail
cd "$(dirname "$0")/../.."
BIN=${BIN:-.venv/bin}
CC=${CC:-gcc}
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
asan=$("$CC" -print-file-name=libasan.so)
ubsan=$("$CC" -print-file-name=libubsan.so)
if [ ! -e "$asan" ] || [ ! -e "$ubsan" ]; then
    echo "test-sanitize: $CC has no libasan/libubsan (Debian: apt-get install libgcc-12-dev)" >&2
    exit 2
fi
"$CC" -shared -fPIC -O2 -Wall -Wextra tests/native/nodeepbind.c -o "$work/nodeepbind.so" -ldl
mkdir -p "$work/reports"
export SATMPC_BENCH_SANITIZE=1 SATMPC_BENCH_CACHE="$work/cache"
export ASAN_OPTIONS="detect_leaks=0:verify_asan_link_order=0:halt_on_error=1:log_path=$work/reports/asan"
export UBSAN_OPTIONS="halt_on_error=1:print_stacktrace=1:log_path=$work/reports/ubsan"
status=0
# The tests of the hand-written C (each against its Python or library twin); the rest of
# the native tests check the cache and CasADi's own generated code, not ours.
LD_PRELOAD="$work/nodeepbind.so $asan $ubsan" "$BIN/pytest" -m "native and not slow" -q \
    -p no:cacheprovider --durations=8 tests/test_native_sources.py tests/test_quick_sqp.py \
    tests/test_riccati.py tests/test_compiled_loop.py tests/test_differential.py || status=$?
LD_PRELOAD="$work/nodeepbind.so $asan $ubsan" "$BIN/python" -m tests.native.systems \
    "$work/runs" || status=$?
if compgen -G "$work/reports/*" > /dev/null; then
    echo "test-sanitize: sanitizer reports:" >&2
    for f in "$work"/reports/*; do echo "== $f" >&2; head -60 "$f" >&2; done
    status=1
fi
if [ "$status" -eq 0 ]; then
    echo "test-sanitize: clean (the hand-written C tests and every library system, ASan + UBSan)"
fi
exit "$status"
