#!/usr/bin/env bash
# The test command (README, .ci/run): installs what the firmware tests need when it is missing
# (the two Cortex-M targets, qemu-system-arm; idempotent and quick when already there), builds
# the host and the thumb targets, the firmware for both boards, then runs every test, the
# QEMU ones included (host-tools/tests/hil.rs), then policy-core's NEON kernels and the
# trainer-parity fixtures, candle's ViT and the CLI tests cross-built for aarch64 under
# qemu-aarch64 (scripts/aarch64.sh, which installs what it needs the same way).
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
targets=(thumbv7em-none-eabihf thumbv8m.main-none-eabihf)

installed=$(rustup target list --installed)
for t in "${targets[@]}"; do
    grep -qx "$t" <<<"$installed" || rustup target add "$t"
done
if ! command -v qemu-system-arm >/dev/null; then
    sudo=""
    [ "$(id -u)" -eq 0 ] || sudo="sudo"
    export DEBIAN_FRONTEND=noninteractive
    $sudo apt-get install -y --no-install-recommends qemu-system-arm \
        || { $sudo apt-get update && $sudo apt-get install -y --no-install-recommends qemu-system-arm; }
fi
qemu-system-arm --version | head -1

echo "== host build"
cargo test --workspace --no-run

echo "== the demo blob for the firmware's flash"
mkdir -p target/demo
demo=weights/fixtures/demo
target/debug/policy-tools quantize "$demo/checkpoint.safetensors" --config "$demo/config.json" \
    -o target/demo/demo.blob >/dev/null

echo "== the demo at the planner's plan (int8 tensors among them) for the int8 firmware tests"
target/debug/policy-tools quantize "$demo/checkpoint.safetensors" --config "$demo/config.json" \
    --precision auto --trace "$demo/trace.safetensors" -o target/demo/demo-int8.blob >/dev/null

echo "== no_std crates for thumbv7em-none-eabihf"
cargo build -p policy-core --no-default-features --target thumbv7em-none-eabihf
cargo build -p firmware-bridge --target thumbv7em-none-eabihf
cargo build -p firmware-bridge --features defmt --target thumbv7em-none-eabihf

echo "== firmware"
(
    cd firmware
    export NAVPOLICY_FIRMWARE_BLOB="$root/target/demo/demo.blob"
    cargo build --release --features mps2-an500 --target thumbv7em-none-eabihf
    cargo build --release --features mps3-an547 --target thumbv8m.main-none-eabihf
)

echo "== int8 firmware (mps2-an500, the planner's demo blob in flash; host-tools/tests/hil.rs)"
(
    cd firmware
    export NAVPOLICY_FIRMWARE_BLOB="$root/target/demo/demo-int8.blob"
    cargo build --release --features mps2-an500 --target thumbv7em-none-eabihf --target-dir target/int8
)

echo "== signed firmware (mps2-an500 only; host-tools/tests/hil_signed.rs): a test key pair, the demo blob signed with it"
mkdir -p target/signed
[[ -f target/signed/test.key ]] || target/debug/policy-tools keygen target/signed/test >/dev/null
target/debug/policy-tools sign target/demo/demo.blob --key target/signed/test.key \
    -o target/signed/demo.blob.sig >/dev/null
(
    cd firmware
    export NAVPOLICY_FIRMWARE_BLOB="$root/target/demo/demo.blob"
    export NAVPOLICY_FIRMWARE_PUBLIC_KEY="$root/target/signed/test.pub"
    export NAVPOLICY_FIRMWARE_SIGNATURE="$root/target/signed/demo.blob.sig"
    cargo build --release --features mps2-an500,signed-blobs --target thumbv7em-none-eabihf \
        --target-dir target/signed
)

echo "== tests (the QEMU ones included)"
# QEMU and every firmware are there now: a QEMU test that finds one missing fails, not skips
# (host-tools/tests/common/mod.rs).
export NAVPOLICY_REQUIRE_QEMU=1
cargo test --workspace --no-fail-fast

echo "== soak, 2 minutes: the signed firmware over a faulty link, sessions and two updates (scripts/soak.sh)"
scripts/soak.sh 2 >/dev/null

echo "== policy-core's NEON kernels, the parity fixtures, candle and the CLI on aarch64 Linux, emulated (scripts/aarch64.sh)"
scripts/aarch64.sh
