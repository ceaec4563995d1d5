"""What the pieces of an agent's hop cost in Python right after the process was idle, against
the same call made again at once (warm), on this machine.

An event-mode follower sleeps about 50 ms between two leader states, and on these shared
virtual machines the caches it used are gone when it wakes: the first call of anything then
costs many times what a tight loop (bench/step.py) shows. This prints, for each idle gap, the
median time of the first call after the gap and of the call right after it.

    .venv/bin/python bench/cold.py                 # gaps 0.1, 1, 5, 20, 50 ms; about 30 s
    .venv/bin/python bench/cold.py --gaps 50 --repeat 200
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import msgpack

from bench.step import FollowerTick
from transport.codec import decode_state, encode_state
from transport.messages import Provenance, State


def pieces() -> dict[str, tuple[Callable[[], object], Callable[[], object] | None]]:
    """The calls timed, from nothing at all to a whole follower tick, each with what must run
    before it, untimed (or None)."""
    state = State(id=3, seq=100, t=time.time(), pose=(1.0, 2.0, 0.3), vel=(0.1, 0.2, 0.0),
                  src=Provenance(2, 99, time.time()), role="follower")
    payload = encode_state(state)
    follower = FollowerTick("chain:50", 25)
    return {
        "an empty call": (lambda: None, None),
        "building a small dict": (lambda: {"a": 1.0, "b": 2.0, "c": [1.0, 2.0, 3.0]}, None),
        "msgpack.unpackb of a State": (lambda: msgpack.unpackb(payload, raw=False), None),
        "decode_state": (lambda: decode_state(payload, rid=3), None),
        "encode_state": (lambda: encode_state(state), None),
        "a follower tick (bench/step.py)": (follower.run, follower.prepare),
    }


def cold_and_warm(fn: Callable[[], object], prepare: Callable[[], object] | None, gap: float,
                  repeat: int) -> tuple[float, float]:
    """Median seconds of the first call after ``gap`` s of sleep, and of the next call
    (``prepare()`` runs before each, untimed, and before the sleep for the first)."""
    cold: list[float] = []
    warm: list[float] = []
    for _ in range(repeat):
        if prepare is not None:
            prepare()
        time.sleep(gap)
        t0 = time.perf_counter()
        fn()
        cold.append(time.perf_counter() - t0)
        if prepare is not None:
            prepare()
        t0 = time.perf_counter()
        fn()
        warm.append(time.perf_counter() - t0)
    return statistics.median(cold), statistics.median(warm)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--gaps", default="0.1,1,5,20,50",
                    help="idle gaps before the timed call, ms, comma-separated")
    ap.add_argument("--repeat", type=int, default=60, help="calls timed per piece and gap")
    args = ap.parse_args()
    try:
        gaps = [float(g) / 1000.0 for g in args.gaps.split(",")]
    except ValueError:
        ap.error(f"--gaps: expected numbers of milliseconds, got {args.gaps!r}")
    if args.repeat < 1 or any(g < 0 for g in gaps):
        ap.error("--repeat must be >= 1 and --gaps >= 0")
    calls = pieces()
    head = " | ".join(f"{g * 1000:g} ms gap" for g in gaps)
    print("First call after an idle gap / the call right after it, median us "
          f"({args.repeat} each):\n")
    print(f"| piece | {head} |")
    print("|---|" + "---:|" * len(gaps))
    for name, (fn, prepare) in calls.items():
        cells = []
        for gap in gaps:
            c, w = cold_and_warm(fn, prepare, gap, args.repeat)
            cells.append(f"{c * 1e6:.1f} / {w * 1e6:.1f}")
        print(f"| {name} | " + " | ".join(cells) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
