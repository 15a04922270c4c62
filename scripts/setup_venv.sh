#!/usr/bin/env bash
# Creates the Python environment that generates the committed fixtures (PyTorch trainer reference,
# ViT reference models) and runs the PyTorch side of the benchmarks. CI never needs it: CI checks
# Rust against the committed fixtures. torch comes from PyPI (about 4 GB with its CUDA wheels; it
# runs on the CPU here).
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
venv=${NAVPOLICY_VENV:-$root/.venv}
if [ ! -x "$venv/bin/python" ]; then
  python3 -m venv "$venv"
fi
"$venv/bin/pip" install --quiet --upgrade pip
"$venv/bin/pip" install --quiet torch numpy safetensors timm transformers pillow
echo "venv ready: $venv"
