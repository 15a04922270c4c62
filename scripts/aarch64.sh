#!/usr/bin/env bash
# policy-core's NEON kernels, the trainer-parity fixtures and the host side (policy-tools, candle's
# ViT) on aarch64 Linux (issue 28), called
# by scripts/test.sh: installs what it needs when it is missing (the rustup target, Debian's
# cross linker and C library, qemu-user; idempotent and quick when present), cross-builds into
# target-aarch64/ (the native target/ is left alone) and runs under qemu-aarch64 user-mode
# emulation:
# - policy-core's kernel tests (every NEON kernel against its portable twin) on the emulator's
#   default CPU (`max`: NEON, FEAT_FP16, the dot-product extension: int8 takes SDOT), then
#   again on a Cortex-A53 (no dot product, no FP16: the SMLAL fallback);
# - tests/fixtures_parity.rs (every committed trainer fixture verifies on the aarch64 build)
#   and tests/portable_api.rs;
# - the no_std builds of policy-core and firmware-bridge for the target;
# - candle's ViT: vit's tests (vit/tests/vit_parity.rs: every family's candle encoder against
#   its PyTorch fixture of weights/vit/, and the lib's unit tests) and
#   host-tools/tests/extract_x86.rs (`policy-tools extract` on this build against the features
#   an x86-64 build wrote, weights/vit/extract_x86/ from vit/reference/make_extract_x86.sh);
# - host-tools' CLI tests that need no QEMU system emulator: cli, cli_messages,
#   cli_messages_sim_hil_signing, identity, link, maps, precision_cli, signing, sim_rgb,
#   trace_fields, trainer_layouts (and extract_x86). They start policy-tools as a child: with no
#   binfmt_misc (CI containers cannot register one), tests/common/cli.rs starts it through
#   NAVPOLICY_TEST_RUNNER, set here to the same qemu-aarch64 command as cargo's runner.
# Not run here: host-tools' hil, hil_signed, hil_supervisor and serial (the processor-in-the-loop
# tests: qemu-system-arm under qemu-user, far slower, and they gain nothing: the firmware and
# the host's replay are the same code either way; they run natively in scripts/test.sh), and the
# other crates' tests (sim, sim-batch, quantize, the file crates, host-transport, ...): portable
# code that the CLI tests above drive; the whole emulated suite was estimated at ~20 minutes more.
# Cost (README, "On an aarch64 host"): warm 2.7-3.5 min for this script; cold, the cross build of
# candle and host-tools adds 13.5 min of CPU (~7-8 min on 2 idle cores, an estimate).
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
# host-tools' CLI tests start policy-tools through it (tests/common/cli.rs).
export NAVPOLICY_TEST_RUNNER="qemu-aarch64 -L $sysroot"
cross=(--target "$triple" --target-dir target-aarch64)

echo "== aarch64: no_std policy-core and firmware-bridge (NEON from the target's features)"
cargo build -p policy-core --no-default-features "${cross[@]}"
cargo build -p firmware-bridge "${cross[@]}"

echo "== aarch64: build the tests (host-tools and candle too)"
cargo test -p policy-core --lib --no-run "${cross[@]}"
cargo test -p navpolicy --test fixtures_parity --test portable_api --no-run "${cross[@]}"
cli_tests=(cli cli_messages cli_messages_sim_hil_signing identity link maps precision_cli signing
    sim_rgb trace_fields trainer_layouts extract_x86)
# vit and host-tools in one cargo call: alone, vit's dependencies resolve to other features
# (candle, half, image) and would build a second time.
host_tests=(-p vit -p host-tools --lib --bins --test=vit_parity "${cli_tests[@]/#/--test=}")
cargo test "${host_tests[@]}" --no-run "${cross[@]}"

echo "== aarch64: policy-core's kernels under qemu-aarch64 (CPU max: NEON, FP16, dot product)"
cargo test -p policy-core --lib "${cross[@]}" -- kernels
echo "== aarch64: policy-core's kernels on a Cortex-A53 (no dot product, no FP16: the fallbacks)"
QEMU_CPU=cortex-a53 cargo test -p policy-core --lib "${cross[@]}" -- kernels
echo "== aarch64: the trainer-parity fixtures and the portable public API"
cargo test -p navpolicy --test fixtures_parity --test portable_api "${cross[@]}"
echo "== aarch64: candle's ViT against PyTorch's, extract against x86's, host-tools' CLI tests"
# One test at a time: qemu-user 7.2 can deadlock a child forked while another guest thread is
# inside mmap (seen once with extract_x86 loading candle's safetensors); a CI run that hangs
# costs the whole time limit, a serial run about a minute more.
cargo test "${host_tests[@]}" "${cross[@]}" -- --test-threads=1
