"""A fleet started the way users start one (``launch_scripts/start_fleet.sh chain N``),
watched from outside, optionally with a robot killed, stopped with ``stop_fleet.sh``: the
targets of issue 27 (overload without collapse), measured.

Run from the repository root, through the CPU lock::

    ../shared/tools/one-at-a-time .venv/bin/python bench/overload.py --sizes 200 --window 30
    ... bench/overload.py --sizes 200 --kill 100 -- --lease-ms 3000   # flags for start_fleet.sh

For each N: the fleet starts in the background (a run folder under ``--runs-dir``); an
outside client of the fleet's router (:class:`bench.harness.Observer`) records every robot's
liveliness token and every state. Measured:

- tokens: how many robots' tokens the outside client has seen within ``--startup`` s, and when
  the last came (s after ``start_fleet.sh`` returned), and how many robots it heard;
- over ``--window`` s (after ``--settle`` s more): each robot's publish rate (distinct sequence
  numbers received / window), the fleet's median and slowest, and the share of states
  delivered (distinct sequence numbers against each robot's span);
- with ``--kill ID``: robot ID is SIGKILLed (``kill_agent.sh``) half-way through the window;
  from the report: when the supervisor saw it lost (ms after the kill) and whether its
  followers repaired around it (``repair`` events naming it as the old leader);
- from the report (``stop_fleet.sh`` writes it): LOST events before the stop (and whether
  each names a robot that was not killed), halts, the rate the fleet held, the final
  formation error against the reference simulator; the followers' receive-to-step times (the
  lag budget's compute part: median, largest, and how many exceed half a period);
- CPU over the window: the machine's busy share, the agents' (share of all cores), the
  router's and the supervisor's (share of one core);
- after ``stop_fleet.sh``: processes of the fleet still running (must be none).

Prints one line per measure and N to stdout, progress to stderr.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from agents.core import procs
from bench._common import REPO
from bench.harness import CpuWindow, Observer
from transport.codec import decode
from transport.config import SessionSettings
from transport.keys import FleetKeys
from transport.messages import State

__all__ = ["main", "measure_states", "run_one"]


def _say(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def measure_states(samples: list[tuple[float, bytes]], w0: float,
                   w1: float) -> dict[int, tuple[int, int]]:
    """Per robot, over receive times in [w0, w1]: (distinct sequence numbers received, span
    of sequence numbers from the first to the last)."""
    seqs: dict[int, set[int]] = {}
    for t_recv, payload in samples:
        if not w0 <= t_recv <= w1:
            continue
        try:
            s = decode(payload, State)
        except ValueError:
            continue
        seqs.setdefault(s.id, set()).add(s.seq)
    return {rid: (len(q), max(q) - min(q) + 1) for rid, q in seqs.items()}


def run_one(n: int, args: argparse.Namespace) -> dict[str, Any]:
    """Start, watch, (kill,) stop one fleet of ``n`` robots; return what was measured."""
    env = dict(os.environ)
    runs = Path(args.runs_dir).resolve()
    t_call = time.time()
    cmd = [str(REPO / "launch_scripts/start_fleet.sh"), "chain", str(n),
           "--runs-dir", str(runs), *args.fleet_args]
    out = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=REPO, check=False)
    if out.returncode != 0:
        raise SystemExit(f"start_fleet.sh failed ({out.returncode}): {out.stderr[-2000:]}")
    _say(out.stderr.strip().splitlines()[-1] if out.stderr.strip() else "")
    run_dir = Path(out.stdout.strip().splitlines()[-1])
    pids = json.loads((run_dir / "pids.json").read_text())
    res: dict[str, Any] = {"n": n, "run_dir": str(run_dir), "t_started": time.time() - t_call}
    settings = SessionSettings(mode="client", connect=(pids["endpoint"],),
                               lease_ms=args.observer_lease)
    keys = FleetKeys(pids["fleet"])
    env["RUN_DIR"] = str(run_dir)
    obs = Observer(settings, keys)
    t0 = time.time()
    try:
        robot_keys = {keys.alive(i) for i in range(1, n + 1)}
        deadline = t0 + args.startup
        while time.time() < deadline:
            with obs.lock:
                if robot_keys <= set(obs.alive_first):
                    break
            time.sleep(0.2)
        with obs.lock:
            seen = {k: t for k, t in obs.alive_first.items() if k in robot_keys}
        res["tokens_seen"] = len(seen)
        res["tokens_last_s"] = (max(seen.values()) - t0) if seen else None
        time.sleep(args.settle)
        cpu = CpuWindow({name: e["pid"] for name, e in pids["procs"].items()})
        cpu.begin()
        w0 = time.time()
        killed_at = None
        if args.kill:
            time.sleep(args.window / 2)
            k = subprocess.run([str(REPO / "launch_scripts/kill_agent.sh"), str(args.kill)],
                               capture_output=True, text=True, env=env, cwd=REPO, check=False)
            killed_at = time.time()
            if k.returncode != 0:
                _say(f"kill failed: {k.stderr[-500:]}")
            time.sleep(args.window / 2)
        else:
            time.sleep(args.window)
        w1 = time.time()
        cpu.end()
        agents = [k for k in cpu.pids if k.startswith("agent")]
        res["cpu_machine_pct"] = 100.0 * cpu.machine_busy
        res["cpu_agents_pct"] = 100.0 * cpu.used(agents)
        res["cpu_router_core_pct"] = 100.0 * cpu.share("router")
        res["cpu_supervisor_core_pct"] = 100.0 * cpu.share("supervisor")
        got = measure_states(list(obs.samples), w0, w1)
        heard_all = {s for s in _heard(obs.samples)}
        res["robots_heard"] = len(heard_all & set(range(1, n + 1)))
    finally:
        obs.close()
        stopped_at = time.time()
        stop = subprocess.run([str(REPO / "launch_scripts/stop_fleet.sh")], capture_output=True,
                              text=True, env=env, cwd=REPO, check=False)
        res["stop_rc"] = stop.returncode
    pids = json.loads((run_dir / "pids.json").read_text())
    res["left_running"] = sorted(name for name, e in pids["procs"].items()
                                 if procs.alive(int(e["pid"])))
    span = w1 - w0
    live = {rid: v for rid, v in got.items() if rid != args.kill}
    rates = sorted(v[0] / span for v in live.values())
    if args.kill:  # the killed robot's half window, and its followers' repair, muddle rates
        rates = sorted(v[0] / span for v in live.values())
    res["rate_median_hz"] = statistics.median(rates) if rates else 0.0
    res["rate_min_hz"] = rates[0] if rates else 0.0
    res["robots_in_window"] = len(got)
    res["below_0.8_median"] = sum(r < 0.8 * res["rate_median_hz"] for r in rates)
    res["delivered_pct"] = (100.0 * sum(v[0] for v in live.values())
                            / max(1, sum(v[1] for v in live.values())))
    res.update(_from_report(run_dir, args.kill, killed_at, stopped_at))
    return res


def _heard(samples: list[tuple[float, bytes]]) -> set[int]:
    out: set[int] = set()
    for _, payload in samples[::max(1, len(samples) // 20000)]:
        try:
            out.add(decode(payload, State).id)
        except ValueError:
            continue
    return out


def _from_report(run_dir: Path, killed: int | None, killed_at: float | None,
                 stopped_at: float) -> dict[str, Any]:
    path = run_dir / "report.json"
    if not path.is_file():
        return {"report": "missing"}
    rep = json.loads(path.read_text())
    ev = rep.get("events", [])
    # (stop_fleet.sh stops the agents before the supervisor: their losses then are no fault)
    lost = [e for e in ev if e["kind"] == "lost" and rep["t0"] + e["t"] < stopped_at]
    res: dict[str, Any] = {
        "lost_events": len(lost),
        "lost_alive_robots": sorted({e["robot"] for e in lost if e["robot"] != killed}),
        "halts": sum(e["kind"] == "halt" for e in ev),
        "repairs": sum(e["kind"] == "repair" for e in ev),
        "formation_error_cm": 100.0 * (rep.get("final_formation_error_m") or float("nan")),
        "reference_error_cm": 100.0 * (rep.get("reference", {}).get("final_error_sim_m")
                                       or float("nan")),
        "rate_held_hz": rep.get("rate_held_hz"),
        "report_rate_hz": rep.get("rate_hz"),
    }
    # receive to step (the lag budget's compute part): a follower whose phase lock sits late
    # steps more than half a period after its leader's state arrives
    comp = sorted(1000.0 * b["compute_s"] for r in rep.get("robots", [])
                  if (b := r.get("lag_budget")) and b.get("compute_s") is not None)
    rate = rep.get("rate_held_hz") or rep.get("rate_hz")
    if comp and rate:
        res["compute_median_ms"] = statistics.median(comp)
        res["compute_max_ms"] = comp[-1]
        res["compute_over_half_period"] = f"{sum(c > 500.0 / rate for c in comp)}/{len(comp)}"
    if killed is not None:
        det = [e["detection_ms"] for e in lost if e["robot"] == killed and e["detection_ms"]]
        res["kill_detect_ms"] = min(det) if det else None
        res["kill_repairs"] = sum(1 for e in ev if e["kind"] == "repair"
                                  and e["detail"].get("old_leader") == killed)
    return res


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--sizes", default="200", help="comma-separated N")
    p.add_argument("--window", type=float, default=30.0)
    p.add_argument("--settle", type=float, default=5.0)
    p.add_argument("--startup", type=float, default=60.0)
    p.add_argument("--kill", type=int, default=None, help="SIGKILL this robot mid-window")
    p.add_argument("--observer-lease", type=int, default=5000,
                   help="the outside client's own lease (ms): it must not be what drops")
    p.add_argument("--runs-dir", default="/tmp/overload-runs")
    p.add_argument("fleet_args", nargs="*", help="more flags for start_fleet.sh (after --)")
    args = p.parse_args(argv)
    for n in [int(s) for s in args.sizes.split(",")]:
        _say(f"chain {n} {' '.join(args.fleet_args)} ...")
        res = run_one(n, args)
        for k, v in res.items():
            print(f"N={n} {k}: {round(v, 2) if isinstance(v, float) else v}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
