#!/usr/bin/env bash
# Kill one process of the running fleet and log the fault (time, signal) for the report.
#   launch_scripts/kill_agent.sh ID [SIGNAL]   ID: robot id, controller, supervisor or router
# SIGNAL: KILL (default), STOP (hang it), TERM (clean exit), CONT (resume a stopped one).
# The fleet is the one in $RUN_DIR, default runs/current: a folder from start_fleet.sh or from
# a running `clusterspace run` (for which the kill is a drill, not a failure).
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/_venv.sh" >&2
if [ $# -lt 1 ]; then echo "usage: $0 ID|controller|supervisor|router [KILL|STOP|TERM|CONT]" >&2; exit 2; fi
exec python -m agents.cli fleet kill --run-dir "${RUN_DIR:-runs/current}" "$1" "${2:-KILL}"
