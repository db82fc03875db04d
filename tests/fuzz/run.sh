#!/usr/bin/env bash
# Build the libFuzzer harness with clang (ASan + UBSan + LeakSanitizer) and run it for
# a bounded time, seeded with the golden model file.  Needs clang (apt install clang).
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
root="$(cd "$here/../.." && pwd)"
seconds="${1:-60}"
out="${FUZZ_OUT:-$(mktemp -d)}"
eigen="$(python -m cmeel cmake 2>/dev/null)/include/eigen3"
[ -d "$eigen" ] || eigen=/usr/include/eigen3
mkdir -p "$out/build" "$out/corpus"
cmake -S "$root" -B "$out/build" -G Ninja -DCMAKE_CXX_COMPILER=clang++ -DCMAKE_BUILD_TYPE=RelWithDebInfo \
  -DSASSE_BUILD_PYTHON=OFF -DCMAKE_PREFIX_PATH="$(python -m cmeel cmake 2>/dev/null || true)" \
  -DCMAKE_CXX_FLAGS="-fsanitize=fuzzer-no-link,address,undefined -fno-sanitize-recover=undefined" >/dev/null
cmake --build "$out/build" | grep -E "error|warning" || true
clang++ -std=c++17 -O1 -g -fsanitize=fuzzer,address,undefined -fno-sanitize-recover=undefined \
  -I"$root/cpp/include" -I"$out/build/cpp/generated" -I"$eigen" \
  "$here/fuzz_model.cpp" "$out/build/cpp/libsasse.a" -lpthread -o "$out/fuzz_model"
cp "$root"/tests/data/*.sasse "$out/corpus/"
"$out/fuzz_model" -max_total_time="$seconds" -max_len=65536 -timeout=5 "$out/corpus" 2>&1 | tail -n 15
