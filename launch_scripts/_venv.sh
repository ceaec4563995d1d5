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
    # the fork server (agents/fleet/spawner.py) runs python -OO: compile the agents' code so, once
    # (compileall writes even where PYTHONDONTWRITEBYTECODE is set; the project's own modules
    # are compiled again whenever they change)
    SITE="$("$VENV/bin/python" -c 'import numpy, pathlib; print(pathlib.Path(numpy.__file__).parents[1])')"
    "$VENV/bin/python" -OO -m compileall -q -j 0 "$SITE/numpy" "$SITE/msgpack" "$SITE/zenoh" \
        "$ROOT/agents" "$ROOT/cluster" "$ROOT/transport" > /dev/null \
        || echo "clusterspace: could not precompile for the fork server (it compiles on start)" >&2
    touch "$STAMP"
fi
# shellcheck disable=SC1091
source "$VENV/bin/activate"

