#!/usr/bin/env bash
# Fuzz every target for SECONDS each: with cargo-fuzz (libFuzzer, coverage-guided) when a
# nightly toolchain and cargo-fuzz are installed, otherwise with the stable-toolchain mutation
# loop over the same target functions (fuzz/src/mutate.rs). Seed corpora come from the
# committed fixtures (weights/fixtures). Exit status 1 if any input panicked.
#   scripts/fuzz.sh 60            # one minute per target
#   STABLE=1 scripts/fuzz.sh 600  # force the stable loop
set -euo pipefail
cd "$(dirname "$0")/.."
secs="${1:?usage: scripts/fuzz.sh SECONDS}"
targets=(blob link parts checkpoint trace)

if [[ -z "${STABLE:-}" ]] && cargo +nightly fuzz --version >/dev/null 2>&1; then
    corpus=target/fuzz-corpus
    cargo run -q --release -p navpolicy-fuzz --bin fuzz-stable -- corpus "$corpus"
    for t in "${targets[@]}"; do
        echo "== cargo fuzz: $t (${secs}s)"
        cargo +nightly fuzz run --features libfuzzer "$t" "$corpus/$t" -- \
            -max_total_time="$secs" -rss_limit_mb=4096 -max_len=1048576
    done
else
    echo "== nightly cargo-fuzz not available: stable mutation loop, ${secs}s per target"
    cargo build -q --release -p navpolicy-fuzz --bin fuzz-stable
    status=0
    for t in "${targets[@]}"; do
        target/release/fuzz-stable "$t" "$secs" || status=1
    done
    exit "$status"
fi
