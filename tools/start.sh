#!/usr/bin/env bash
# Install the project (into .venv unless a virtual environment is active) and start the
# motion service with the simulated robot and the operator console. Extra arguments go to
# `python -m app` (see `--help`).
set -euo pipefail
cd "$(dirname "$0")/.."
. tools/venv.sh
"$PY" -m pip install --quiet --disable-pip-version-check -c constraints.txt -e .
exec "$PY" -m app "$@"
