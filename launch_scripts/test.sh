#!/usr/bin/env bash
# The whole test suite: ruff, mypy (strict) and pytest (unit, integration, fault tests).
# Creates .venv and installs the project on first use. Extra arguments go to pytest.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/_venv.sh"
cd "$ROOT"
echo "== ruff"
ruff check cluster agents transport tests bench
echo "== mypy"
mypy
echo "== pytest"
python -m pytest -q "$@"
