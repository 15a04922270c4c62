#!/usr/bin/env bash
# The end-to-end demo on shipped data: quantise the demo checkpoint (PAP K=4) into a firmware
# blob, inspect it, and verify it against the trainer's trace (exit status of verify: 0 pass,
# 1 a tolerance failed, 2 bad input).
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
tools=target/release/policy-tools
if [ ! -x "$tools" ]; then
  echo "== building policy-tools (release): the first build takes about 6-7 minutes on 2 cores"
fi
# cargo's own progress stays visible: a first build is long, and should not look hung.
cargo build --release -p host-tools --bin policy-tools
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
