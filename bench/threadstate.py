"""What a Python callback on a Zenoh receiving thread costs with and without a kept Python
thread state (transport/threadstate.py), measured side by side.

Each round is a fresh process (a state once kept stays kept) with two Zenoh sessions on
loopback: one publishes ``--messages`` State-sized payloads, ``--gap`` s apart, the other
receives them in a callback declared with ``indirect=False``, on Zenoh's own thread, as a
:class:`transport.mailbox.Mailbox` is. ``fresh`` does nothing else; ``kept`` calls
:func:`transport.threadstate.keep_thread_state` first. Printed per round: the process's CPU
time per message (both ends), and how many calls found a new Python thread state (a
thread-local left by the call before was gone). Rounds alternate, and the medians and their
ratio come last.

    .venv/bin/python bench/threadstate.py                 # 3 rounds each; about 20 s
    .venv/bin/python bench/threadstate.py --rounds 5 --messages 8000
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import threading
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def one_round(variant: str, messages: int, gap: float, port: int) -> dict[str, float]:
    """Run in the child process: measure one variant."""
    import zenoh

    from transport.threadstate import keep_thread_state

    local = threading.local()
    counts = {"new": 0, "calls": 0}
    keep = variant == "kept"

    def callback(sample: object) -> None:
        if keep:
            keep_thread_state()
        counts["calls"] += 1
        if not getattr(local, "seen", False):
            local.seen = True
            counts["new"] += 1

    def config(key: str, endpoint: str) -> zenoh.Config:
        c = zenoh.Config()
        c.insert_json5("scouting/multicast/enabled", "false")
        c.insert_json5(key, json.dumps({"endpoints": [endpoint]}))
        return c

    endpoint = f"tcp/127.0.0.1:{port}"
    payload = b"x" * 120  # about an encoded State
    with zenoh.open(config("listen", endpoint)) as rx, \
            zenoh.open(config("connect", endpoint)) as tx:
        sub = rx.declare_subscriber("bench/ts", zenoh.handlers.Callback(callback,
                                                                        indirect=False))
        pub = tx.declare_publisher("bench/ts")
        deadline = time.monotonic() + 10.0
        while counts["calls"] == 0 and time.monotonic() < deadline:  # the link is up
            pub.put(payload)
            time.sleep(0.05)
        counts["new"] = counts["calls"] = 0
        cpu0 = time.process_time()
        for _ in range(messages):
            pub.put(payload)
            time.sleep(gap)
        deadline = time.monotonic() + 5.0
        while counts["calls"] < messages and time.monotonic() < deadline:
            time.sleep(0.01)
        cpu = time.process_time() - cpu0
        sub.undeclare()
        pub.undeclare()
    return {"us_per_message": cpu / max(1, counts["calls"]) * 1e6,
            "new_states": counts["new"], "calls": counts["calls"]}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=3, help="rounds of each variant (default 3)")
    ap.add_argument("--messages", type=int, default=4000, help="per round (default 4000)")
    ap.add_argument("--gap", type=float, default=0.0002, help="s between two puts")
    ap.add_argument("--child", choices=["fresh", "kept"], help=argparse.SUPPRESS)
    ap.add_argument("--port", type=int, default=0, help=argparse.SUPPRESS)
    ns = ap.parse_args()
    if ns.rounds < 1 or ns.messages < 1 or ns.gap < 0:
        ap.error("--rounds and --messages must be >= 1 and --gap >= 0")
    if ns.child:
        print(json.dumps(one_round(ns.child, ns.messages, ns.gap, ns.port)))
        return 0
    sys.path.insert(0, ROOT)
    from transport.config import free_port

    results: dict[str, list[float]] = {"fresh": [], "kept": []}
    for i in range(ns.rounds):
        for variant in ("fresh", "kept"):
            out = subprocess.run(
                [sys.executable, __file__, "--child", variant, "--port", str(free_port()),
                 "--messages", str(ns.messages), "--gap", str(ns.gap)],
                cwd=ROOT, capture_output=True, text=True, timeout=120, check=True)
            r = json.loads(out.stdout.strip().splitlines()[-1])
            results[variant].append(r["us_per_message"])
            print(f"round {i + 1} {variant:5s}: {r['us_per_message']:6.1f} us CPU per message "
                  f"(both ends), {int(r['new_states'])} of {int(r['calls'])} calls on a new "
                  "Python thread state")
    fresh, kept = (statistics.median(results[v]) for v in ("fresh", "kept"))
    print(f"median: fresh {fresh:.1f} us, kept {kept:.1f} us per message; kept / fresh "
          f"{kept / fresh:.2f} ({fresh - kept:.1f} us less)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
