#!/usr/bin/env bash
# Start a fleet in the background: the supervisor, the controller where the definition needs
# one, and one agent process per robot; above 25 robots (or with --router) also a Zenoh router
# that every process is a client of (--peer keeps the peer mesh). Prints the topology it chose
# and the endpoint to join (stderr), then the run folder (stdout); runs/current points at it.
#   launch_scripts/start_fleet.sh SCENARIO [N] [--control event] [--link-delay 20ms ...]
#       [--router|--peer] [--listen EP] [--connect EP] [--mode client] [--lease-ms MS] ...
#       [--view] [--view-port PORT]   (also the Foxglove viewer, default ws://127.0.0.1:8765)
# SCENARIO is a .toml file, a shipped name (paper_chain, ...) or chain/star/potential, in which
# case N (default 3) sets the number of robots.
set -euo pipefail
source "$(dirname "${BASH_SOURCE[0]}")/_venv.sh" >&2
if [ $# -lt 1 ]; then echo "usage: $0 SCENARIO [N] [options]" >&2; exit 2; fi
scenario="$1"; shift
if [[ $# -gt 0 && "$1" =~ ^[0-9]+$ ]]; then
    n="$1"; shift
    case "$scenario" in
        chain|star|potential) scenario="$scenario:$n" ;;
        *) echo "$0: N only applies to chain, star or potential (got $scenario)" >&2; exit 2 ;;
    esac
elif [[ "$scenario" =~ ^(chain|star|potential)$ ]]; then
    scenario="$scenario:3"
fi
exec python -m agents.cli fleet start "$scenario" "$@"
