#!/usr/bin/env bash
# The x86-64 `policy-tools extract` features that the aarch64 build must reproduce (issue 28,
# item 4): each ViT family's tiny fixture of weights/vit/ (the ones vit/tests/vit_parity.rs
# checks against PyTorch) run by a native x86-64 build on weights/vit/camera_160x120.png, f32,
# and dinov3 once more in half precision mode, into weights/vit/extract_x86/. The aarch64 check is
# host-tools/tests/extract_x86.rs, under qemu-aarch64 in scripts/aarch64.sh; CI never runs this
# script, so it does not need PyTorch. Run from anywhere; rerunning on another x86 CPU moves the
# last bits only (gemm's AVX2 or AVX-512 kernels), well inside the test's tolerance.
# Committed files: made on the 2-core AMD EPYC build machine (Zen 3, AVX2, no AVX-512).
set -euo pipefail
root=$(cd "$(dirname "$0")/../.." && pwd)
cd "$root"
[ "$(uname -m)" = x86_64 ] || { echo "make_extract_x86.sh: the reference is x86-64's; this is $(uname -m)" >&2; exit 2; }
cargo build -p host-tools --bin policy-tools
tools=target/debug/policy-tools
out=weights/vit/extract_x86
mkdir -p "$out"
image=weights/vit/camera_160x120.png
# case (the manifest's weights and config names), encoder name, extra flags
while read -r case encoder flags; do
    name=$case${flags:+_half}
    # shellcheck disable=SC2086 # flags: none or one word
    "$tools" extract --encoder "$encoder" --config "weights/vit/${case}_config.json" \
        --weights "weights/vit/$case.safetensors" $flags "$image" -o "$out/$name.safetensors"
done <<'CASES'
dinov2_reg dinov2-tiny
dinov3 dinov3-tiny
dune dune-tiny
vc1 vc1-tiny
radio radio-tiny
dinov3 dinov3-tiny --half
CASES
