#!/usr/bin/env bash
# Install oidviz with its test extras into .venv, lint, and run the whole test suite.
# Lint first (ruff check, ruff format --check): a lint failure stops before the tests.
# Arguments go to pytest, e.g. `bash scripts/test.sh -m "not slow"` for the quick tests.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}
[ -d .venv ] || "$PY" -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
.venv/bin/python -m pip install -q -e ".[test]"
.venv/bin/ruff check .
.venv/bin/ruff format --check .
.venv/bin/python -m pytest -q "$@"
