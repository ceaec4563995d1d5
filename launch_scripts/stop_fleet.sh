#!/usr/bin/env bash
# Stop the running fleet cleanly (agents and controller first, then the supervisor, which
# closes the recording and writes report.json, report.md and the plots, then the router if the
# fleet has one). Works on $RUN_DIR (default runs/current), from start_fleet.sh or
# `clusterspace run` (which then ends too).
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/_venv.sh" >&2
exec python -m agents.cli fleet stop --run-dir "${RUN_DIR:-runs/current}"
