#!/usr/bin/env bash
# What the multi-host harness (clusterspace hosts, tests/test_hosts.py) needs from Debian:
# iproute2 (ip netns, veth), nftables (partitions and packet loss) and faketime (a shifted
# clock). Installs whatever is missing; does nothing when all is there. Needs root.
set -euo pipefail
missing=()
command -v ip >/dev/null 2>&1 || missing+=(iproute2)
command -v nft >/dev/null 2>&1 || missing+=(nftables)
[ -e /usr/lib/x86_64-linux-gnu/faketime/libfaketimeMT.so.1 ] || missing+=(faketime)
if [ ${#missing[@]} -gt 0 ]; then
    echo "_netdeps.sh: installing ${missing[*]}" >&2
    if [ "$(id -u)" -ne 0 ]; then
        echo "_netdeps.sh: need root to install ${missing[*]}" >&2
        exit 1
    fi
    export DEBIAN_FRONTEND=noninteractive
    apt-get update -qq >/dev/null
    apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi
