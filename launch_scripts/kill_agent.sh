#!/usr/bin/env bash
# Kill one process of the running fleet and log the fault (time, signal) for the report.
#   launch_scripts/kill_agent.sh ID [SIGNAL]     ID: robot id, controller or supervisor
# SIGNAL: KILL (default), STOP (hang it), TERM (clean exit), CONT (resume a stopped one).
# The fleet is the one in $RUN_DIR, default runs/current.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/_venv.sh" >&2
if [ $# -lt 1 ]; then echo "usage: $0 ID [KILL|STOP|TERM|CONT]" >&2; exit 2; fi
exec python -m agents.cli fleet kill --run-dir "${RUN_DIR:-runs/current}" "$1" "${2:-KILL}"
