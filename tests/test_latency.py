"""Information age and per-hop latency along a real 4-deep leader chain on loopback."""

from __future__ import annotations

import numpy as np
import pytest

from tests.fleet import FleetHarness

pytestmark = [pytest.mark.integration, pytest.mark.timeout(120)]


@pytest.mark.parametrize("mode", ["event", "periodic"])
async def test_age_grows_with_depth_and_hops_are_plausible(tmp_path, mode):
    h = FleetHarness("chain:5", tmp_path, agent_args=["--control", mode])
    try:
        await h.start()
        await h.wait_for(h.running, 45, "the trajectory to reach all agents")
        # measure from when every follower has heard its leader (before that it has no src)
        await h.wait_for(lambda: all(h.latest(r) is not None and h.latest(r).src is not None
                                     for r in h.sc.ids[1:]), 20, "every follower to hear")
        start = {r: len(h.states.get(r, [])) for r in h.sc.ids}
        seen_stats = {r: len(h.events_of("stats", r)) for r in h.sc.ids}
        await h.wait_for(lambda: all(len(h.states.get(r, [])) - start[r] >= 60
                                     for r in h.sc.ids), 30, "60 more states from each robot")
        # every robot gave back what its start-up freed (agents.core.memory), the event-mode
        # followers too, whose control loop goes round without stepping
        await h.wait_for(lambda: all(any(e.detail.get("heap_trimmed")
                                         for e in h.events_of("stats", r))
                                     for r in h.sc.ids), 15, "every robot to trim its heap")
    finally:
        codes = await h.close()
    assert all(c == 0 for c in codes.values()), codes
    sent = {(s.id, s.seq): s.t for rows in h.states.values() for s in rows}
    ages, hops = {}, {}
    for depth, rid in enumerate(h.sc.ids):
        rows = h.states[rid][start[rid]:]
        if depth == 0:
            assert all(s.src is None for s in rows)
            continue
        odd = [s for s in rows if s.src is None or s.src.leader != rid - 1]
        assert not odd, (rid, odd[:3], len(odd), len(rows))
        ages[depth] = float(np.median([s.t - s.src.origin for s in rows if s.src]))
        hop = [s.t - sent[(s.src.leader, s.src.leader_seq)] for s in rows
               if s.src and (s.src.leader, s.src.leader_seq) in sent]
        assert len(hop) > 30
        hops[depth] = float(np.median(hop))
    # information age grows with depth, one positive hop at a time; a periodic follower may
    # wait up to one control period (50 ms at 20 Hz) for its next tick, plus the transport
    assert all(ages[k + 1] > ages[k] for k in range(1, 4)), ages
    bound = 0.050 if mode == "event" else 1.0 / h.sc.rate + 0.010
    assert all(0.0 < v < bound for v in hops.values()), hops
    assert abs(ages[4] - sum(hops.values())) < 0.010, (ages, hops)
    if mode == "event":
        assert max(hops.values()) < 0.010, hops  # no control-period wait in event mode
    else:  # phase-locked: a follower's ticks are mostly woken by its leader's state
        for rid in h.sc.ids[1:]:
            # counted from the first stats after every follower heard its leader (start-up
            # ticks, before that, are left out), or the one before if no later one is left
            events = h.events_of("stats", rid)
            k = seen_stats[rid] if len(events) > seen_stats[rid] + 1 else seen_stats[rid] - 1
            last, first = events[-1].detail, events[k].detail if k >= 0 else {}
            ticks = {k: v - first.get("ticks", {}).get(k, 0) for k, v in last["ticks"].items()}
            idle = last["idle_steps"] - first.get("idle_steps", 0)
            assert ticks["arrival"] > ticks["deadline"] + ticks["schedule"], (rid, ticks)
            # a step without news follows a deadline or a schedule tick (or a state that
            # came but was not newer: the stale count)
            stale = last["stale"] - first.get("stale", 0)
            assert idle <= ticks["deadline"] + ticks["schedule"] + stale + 1, (rid, last)
