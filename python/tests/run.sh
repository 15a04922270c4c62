#!/bin/sh
# The recorder's tests, with the project's venv (PY=... to use another python). Not run in CI:
# CI has no torch.
set -e
cd "$(dirname "$0")/.."
# The venv of scripts/setup_venv.sh (NAVPOLICY_VENV, default .venv at the repository root).
PY=${PY:-${NAVPOLICY_VENV:-$(cd .. && pwd)/.venv}/bin/python}
PYTHONPATH=. exec "$PY" -m unittest discover -s tests -v
