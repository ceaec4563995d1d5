#!/usr/bin/env bash
# Start a killed process of the running fleet again, with the same command line.
#   launch_scripts/restart_agent.sh ID      ID: robot id, controller, supervisor or router
# Works on $RUN_DIR (default runs/current), from start_fleet.sh or `clusterspace run`.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/_venv.sh" >&2
if [ $# -lt 1 ]; then echo "usage: $0 ID" >&2; exit 2; fi
exec python -m agents.cli fleet restart --run-dir "${RUN_DIR:-runs/current}" "$1"
