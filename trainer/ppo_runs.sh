#!/usr/bin/env bash
# Issue 27's PPO runs and their evaluation, as committed in weights/lidar_agent/:
#   trainer/ppo_runs.sh train SEED OUT [INIT]  one run (240 iterations from the DAgger
#                                          checkpoint, or from INIT's checkpoint.safetensors)
#   trainer/ppo_runs.sh eval RUN_DIR OUT [a]  its 500-episode evaluation under both protocols
#                                          (a: the PyTorch agent, agreement and expert only)
# Needs the venv (scripts/setup_venv.sh) with the binding (cd sim-py && maturin develop
# --release) and a built policy-tools (for the blob). One core per run: two seeds side by
# side on a 2-core machine.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
PY=${PY:-$root/.venv/bin/python}
TOOLS=${TOOLS:-$root/target/debug/policy-tools}
case "${1:-}" in
  train)
    init=${4:-$root/weights/fixtures/lidar_agent}
    "$PY" "$root/trainer/train_ppo.py" --init "$init/checkpoint.safetensors" \
      --out "$3" --iterations 240 --seed "$2" --threads 1
    ;;
  eval)
    run=$2 out=$3 part=${4:-all}
    mkdir -p "$out"
    "$TOOLS" quantize --config "$run/config.json" -o "$out/agent.blob" "$run/checkpoint.safetensors"
    "$PY" "$root/trainer/eval_lidar.py" --checkpoint "$run" --blob "$out/agent.blob" --out "$out/paper" \
      --part "$part"
    "$PY" "$root/trainer/eval_lidar.py" --checkpoint "$run" --blob "$out/agent.blob" --out "$out/real" \
      --part "$part" --sim-config '{"episode": {"success_radius": 1.0}}'
    ;;
  *)
    echo "usage: $0 train SEED OUT [INIT] | eval RUN_DIR OUT [a]" >&2
    exit 2
    ;;
esac
