#!/usr/bin/env bash
# The soak (issue 26 item 6): `scripts/soak.sh MINUTES [policy-tools soak options...]`.
# The signed firmware (mps2-an500) under QEMU on the lockstep link for MINUTES of the host's
# time: sessions one after another over a downlink with link-model's faults and bursts, and
# two model updates streamed while the old model drives (one confirmed, one refused by its
# golden trace). Builds what it needs the way scripts/test.sh does (the host tools, the demo
# blobs, the test key, the signed firmware; quick when they are there), then runs
# `policy-tools soak`, whose report (JSON on stdout, also in target/soak/soak-MINUTES.json)
# has the duration, sessions, packets, faults injected by kind, the firmware's link counters,
# its stack's high-water mark and the checks; exit 0 only if every check held.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
minutes=${1:?usage: scripts/soak.sh MINUTES [policy-tools soak options]}
shift
command -v qemu-system-arm >/dev/null || { echo "soak: qemu-system-arm missing (scripts/test.sh installs it)" >&2; exit 2; }
rustup target list --installed | grep -qx thumbv7em-none-eabihf || rustup target add thumbv7em-none-eabihf

echo "== host tools" >&2
cargo build -p host-tools >&2
demo=weights/fixtures/demo
mkdir -p target/demo target/signed target/soak
[[ -f target/demo/demo.blob ]] || target/debug/policy-tools quantize "$demo/checkpoint.safetensors" \
    --config "$demo/config.json" -o target/demo/demo.blob >/dev/null
[[ -f target/demo/demo-int8.blob ]] || target/debug/policy-tools quantize "$demo/checkpoint.safetensors" \
    --config "$demo/config.json" --precision auto --trace "$demo/trace.safetensors" \
    -o target/demo/demo-int8.blob >/dev/null
[[ -f target/signed/test.key ]] || target/debug/policy-tools keygen target/signed/test >/dev/null
target/debug/policy-tools sign target/demo/demo.blob --key target/signed/test.key \
    -o target/signed/demo.blob.sig >/dev/null

echo "== signed firmware (mps2-an500)" >&2
(
    cd firmware
    export NAVPOLICY_FIRMWARE_BLOB="$root/target/demo/demo.blob"
    export NAVPOLICY_FIRMWARE_PUBLIC_KEY="$root/target/signed/test.pub"
    export NAVPOLICY_FIRMWARE_SIGNATURE="$root/target/signed/demo.blob.sig"
    cargo build --release --features mps2-an500,signed-blobs --target thumbv7em-none-eabihf \
        --target-dir target/signed >&2
)

echo "== soak, $minutes min ($(lscpu | grep 'Model name' | sed 's/ \+/ /g'))" >&2
target/debug/policy-tools soak --minutes "$minutes" --json "target/soak/soak-$minutes.json" "$@"
