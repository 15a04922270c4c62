#!/usr/bin/env bash
# The end-to-end demo on shipped data: quantise the demo checkpoint (PAP K=4) into a firmware
# blob, inspect it, and verify it against the trainer's trace (exit status of verify: 0 pass,
# 1 a tolerance failed, 2 bad input).
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
cargo build --release --quiet -p host-tools --bin policy-tools
tools=target/release/policy-tools
demo=weights/fixtures/demo
out=${OUT:-target/demo}
mkdir -p "$out"
echo "== quantize $demo/checkpoint.safetensors"
$tools quantize "$demo/checkpoint.safetensors" --config "$demo/config.json" -o "$out/demo.blob"
echo
echo "== inspect $out/demo.blob"
$tools inspect "$out/demo.blob"
echo
echo "== verify against $demo/trace.safetensors"
$tools verify "$out/demo.blob" "$demo/trace.safetensors" --json "$out/verify.json"
echo
echo "JSON report: $out/verify.json"
