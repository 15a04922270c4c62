#!/usr/bin/env bash
# policy-core's NEON kernels and the trainer-parity fixtures on aarch64 Linux (issue 28), called
# by scripts/test.sh: installs what it needs when it is missing (the rustup target, Debian's
# cross linker and C library, qemu-user; idempotent and quick when present), cross-builds into
# target-aarch64/ (the native target/ is left alone) and runs under qemu-aarch64 user-mode
# emulation:
# - policy-core's kernel tests (every NEON kernel against its portable twin) on the emulator's
#   default CPU (`max`: NEON, FEAT_FP16, the dot-product extension: int8 takes SDOT), then
#   again on a Cortex-A53 (no dot product, no FP16: the SMLAL fallback);
# - tests/fixtures_parity.rs (every committed trainer fixture verifies on the aarch64 build)
#   and tests/portable_api.rs;
# - the no_std builds of policy-core and firmware-bridge for the target.
# Not run here: the rest of the workspace's tests (host-tools' CLI tests start policy-tools,
# which under qemu-user needs the runner wiring of the `aarch64` branch, not merged yet; the
# whole emulated suite is ~20 minutes of CI). The processor-in-the-loop tests would need
# qemu-system-arm under qemu-user and gain nothing: the firmware is the same either way.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
triple=aarch64-unknown-linux-gnu
sysroot=/usr/aarch64-linux-gnu

rustup target list --installed | grep -qx "$triple" || rustup target add "$triple"
missing=()
command -v aarch64-linux-gnu-gcc >/dev/null || missing+=(gcc-aarch64-linux-gnu)
[[ -f $sysroot/lib/ld-linux-aarch64.so.1 ]] || missing+=(libc6-dev-arm64-cross)
command -v qemu-aarch64 >/dev/null || missing+=(qemu-user)
if ((${#missing[@]})); then
    sudo=""
    [ "$(id -u)" -eq 0 ] || sudo="sudo"
    export DEBIAN_FRONTEND=noninteractive
    $sudo apt-get install -y --no-install-recommends "${missing[@]}" \
        || { $sudo apt-get update && $sudo apt-get install -y --no-install-recommends "${missing[@]}"; }
fi
qemu-aarch64 --version | head -1

# In this script's environment only: a native build never sees them.
export CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_LINKER=aarch64-linux-gnu-gcc
export CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_RUNNER="qemu-aarch64 -L $sysroot"
cross=(--target "$triple" --target-dir target-aarch64)

echo "== aarch64: no_std policy-core and firmware-bridge (NEON from the target's features)"
cargo build -p policy-core --no-default-features "${cross[@]}"
cargo build -p firmware-bridge "${cross[@]}"

echo "== aarch64: build the tests"
cargo test -p policy-core --lib --no-run "${cross[@]}"
cargo test -p navpolicy --test fixtures_parity --test portable_api --no-run "${cross[@]}"

echo "== aarch64: policy-core's kernels under qemu-aarch64 (CPU max: NEON, FP16, dot product)"
cargo test -p policy-core --lib "${cross[@]}" -- kernels
echo "== aarch64: policy-core's kernels on a Cortex-A53 (no dot product, no FP16: the fallbacks)"
QEMU_CPU=cortex-a53 cargo test -p policy-core --lib "${cross[@]}" -- kernels
echo "== aarch64: the trainer-parity fixtures and the portable public API"
cargo test -p navpolicy --test fixtures_parity --test portable_api "${cross[@]}"
