#!/bin/sh
# The recorder's tests, with the project's venv (PY=... to use another python). Not run in CI:
# CI has no torch.
set -e
cd "$(dirname "$0")/.."
PY=${PY:-/work/wt/venv/bin/python}
PYTHONPATH=. exec "$PY" -m unittest discover -s tests -v
