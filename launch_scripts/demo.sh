#!/usr/bin/env bash
# The main job: run a fleet as separate processes over Zenoh and write its report.
#   launch_scripts/demo.sh [SCENARIO] [clusterspace run options]
# Default: the paper's chain of local leaders (Fig. 10). Creates .venv on first use.
# Options: --duration S, --router/--peer, the session flags (--listen, --connect, --mode, ...).
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/_venv.sh"
scenario="${1:-paper_chain}"
[ $# -gt 0 ] && shift
exec python -m agents.cli run "$scenario" "$@"
