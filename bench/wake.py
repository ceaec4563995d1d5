"""What one timed wake of a 20 Hz loop costs in CPU on this machine, for each way a loop can
sleep: ``time.sleep``, ``select.select`` with no files (what
:meth:`agents.core.service.Service.pause` does), ``threading.Event.wait``, an asyncio future with
``call_later`` (what :meth:`agents.core.service.Service.sleep` does) and ``asyncio.sleep``. The
five run at once, one process each, so they see the same machine.

    .venv/bin/python bench/wake.py            # 200 wakes at 20 Hz each, about 10 s
"""

from __future__ import annotations

import argparse
import asyncio
import select
import subprocess
import sys
import threading
import time

KINDS = ("time.sleep", "select", "Event.wait", "future+call_later", "asyncio.sleep")


def measure(kind: str, n: int, period: float) -> float:
    """CPU seconds per wake of ``n`` sleeps of ``period`` s done the ``kind`` way."""
    if kind == "time.sleep":
        c0 = time.process_time()
        for _ in range(n):
            time.sleep(period)
        return (time.process_time() - c0) / n
    if kind == "select":  # what agents.core.service.Service.pause does
        c0 = time.process_time()
        for _ in range(n):
            select.select([], [], [], period)
        return (time.process_time() - c0) / n
    if kind == "Event.wait":
        ev = threading.Event()
        c0 = time.process_time()
        for _ in range(n):
            ev.wait(period)
        return (time.process_time() - c0) / n

    async def loop_body() -> float:
        loop = asyncio.get_running_loop()
        c0 = time.process_time()
        for _ in range(n):
            if kind == "asyncio.sleep":
                await asyncio.sleep(period)
                continue
            fut: asyncio.Future[None] = loop.create_future()
            handle = loop.call_later(period, lambda f=fut: f.done() or f.set_result(None))
            await fut
            handle.cancel()
        return (time.process_time() - c0) / n

    return asyncio.run(loop_body())


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--wakes", type=int, default=200, help="wakes per kind (default 200)")
    ap.add_argument("--rate", type=float, default=20.0, help="wakes per second (default 20)")
    ap.add_argument("--kind", choices=KINDS, help=argparse.SUPPRESS)  # one child's kind
    ns = ap.parse_args()
    if ns.kind:
        print(f"{measure(ns.kind, ns.wakes, 1.0 / ns.rate) * 1e6:.1f}")
        return 0
    children = {k: subprocess.Popen([sys.executable, __file__, "--kind", k, "--wakes",
                                     str(ns.wakes), "--rate", str(ns.rate)],
                                    stdout=subprocess.PIPE, text=True) for k in KINDS}
    print(f"CPU per wake of a {ns.rate:g} Hz loop ({ns.wakes} wakes, the five kinds at once):")
    for kind, p in children.items():
        out, _ = p.communicate(timeout=60 + 2 * ns.wakes / ns.rate)
        print(f"  {kind:18s} {out.strip():>7s} us")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
