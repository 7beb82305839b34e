#!/usr/bin/env bash
# Install oidviz with the app extras into .venv and start it on the shipped dataset.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
[ -d .venv ] || "$PY" -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
.venv/bin/python -m pip install -q -e ".[app]"
if [ "$#" -eq 0 ]; then set -- serve; fi
exec .venv/bin/oidviz "$@"
