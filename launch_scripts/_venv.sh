# Sourced by the launch scripts: make sure .venv exists and holds the project, then activate it.
# Re-installs only when pyproject.toml changed since the last install.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="${CLUSTERSPACE_VENV:-$ROOT/.venv}"
PY="${PYTHON:-python3}"
if [ ! -x "$VENV/bin/python" ]; then
    echo "clusterspace: creating $VENV" >&2
    "$PY" -m venv "$VENV"
fi
STAMP="$VENV/.clusterspace-installed"
if [ ! -f "$STAMP" ] || [ "$ROOT/pyproject.toml" -nt "$STAMP" ]; then
    echo "clusterspace: installing the project into $VENV" >&2
    "$VENV/bin/python" -m pip install --quiet --disable-pip-version-check -e "$ROOT[test,plot,viz,ros2]"
    # the fork server (agents/spawner.py) runs python -OO: compile what it imports so, once
    (cd "$ROOT" && "$VENV/bin/python" -OO -c "import importlib; from agents.spawner import PRELOAD
for m in PRELOAD: importlib.import_module(m)") \
        || echo "clusterspace: could not precompile the fork server's modules (it will on first use)" >&2
    touch "$STAMP"
fi
# shellcheck disable=SC1091
source "$VENV/bin/activate"

