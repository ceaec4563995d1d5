"""A fleet of stand-in ROS 2 robots, with real processes over real Zenoh on loopback.

A four-robot chain 1 -> 2 -> 3 -> 4 whose bases are ROS 2 robots in rmw_zenoh's wire format,
started by start_fleet.sh with their stand-ins (``standin = true``), driven with
kill_agent.sh:

- the graph tokens ``ros2 topic list`` / ``ros2 topic info`` read are there for every agent
  (a cmd_vel publisher, an odom subscriber) and every stand-in;
- SIGKILL of agent 4: its robot keeps its last Twist until the stand-in's 0.5 s cmd_vel
  watchdog fires, then comes to rest (measured from its odometry);
- SIGKILL of stand-in robot 2: agent 2 reports stale odometry and brakes, and robot 3 is
  repaired onto robot 1.

And ``clusterspace run`` drives holonomic stand-ins in zenoh-bridge-ros2dds's key format next
to a simulated robot. (``paper_chain_ros2`` holding its formation within 5 cm of the
reference runs in tests/test_runs.py with every shipped scenario.)
"""

from __future__ import annotations

import math
import subprocess
import sys
import time
from pathlib import Path

import pytest

from agents.bases.standin import WATCHDOG
from tests.fleet import REPO, ScriptFleet
from tests.report_schema import check_report_file
from transport.ros2 import (
    ODOM,
    TWIST,
    Odometry,
    Twist,
    data_key,
    decode_attachment,
    decode_odometry,
    decode_twist,
)

pytestmark = [pytest.mark.integration, pytest.mark.timeout(180)]

DOMAIN = 17
SCENARIO = f"""
name = "chain4_ros2"
duration = 60.0
[definition]
type = "lead_follower"
parents = {{ "2" = 1, "3" = 2, "4" = 3 }}
[robots]
ids = [1, 2, 3, 4]
model = "diffdrive"
[bases.default]
base = "ros2"
domain_id = {DOMAIN}
namespace = "robot{{id}}"
standin = true
[shape]
d2 = 1.5
psi2 = 1.5707963267948966
d3 = 1.5
psi3 = 1.5707963267948966
d4 = 1.5
psi4 = 1.5707963267948966
[trajectory]
type = "sine"
"""


class OdomLog:
    """Odometry of one robot as the observer receives it: (receive time, message)."""

    def __init__(self) -> None:
        self.rows: list[tuple[float, Odometry]] = []
        self.bad = 0

    def on(self, key: str, payload: bytes, attachment: bytes | None, t: float) -> None:
        try:
            decode_attachment(attachment)
            self.rows.append((t, decode_odometry(payload)))
        except ValueError:
            self.bad += 1

    def after(self, t0: float) -> list[tuple[float, Odometry]]:
        return [(t, o) for t, o in self.rows if t >= t0]


def _moving(rows: list[tuple[float, Odometry]]) -> float:
    return abs(rows[-1][1].vx) if rows else 0.0


async def test_stand_in_ros2_robots_watchdog_stale_odometry_and_repair(tmp_path: Path):
    path = tmp_path / "chain4_ros2.toml"
    path.write_text(SCENARIO)
    h = ScriptFleet(str(path), tmp_path)
    odom4 = OdomLog()
    tokens: set[str] = set()
    try:
        await h.start()
        assert {f"ros2sim{i}" for i in h.sc.ids} <= set(h.pids)  # start_fleet.sh started them
        node = h.node
        assert node is not None
        node.subscribe_attached(data_key("rmw_zenoh", DOMAIN, "/robot4/odom", ODOM), odom4.on)
        twist2: list[tuple[float, Twist]] = []
        node.subscribe_attached(data_key("rmw_zenoh", DOMAIN, "/robot2/cmd_vel", TWIST),
                                lambda k, p, a, t: twist2.append((t, decode_twist(p))))

        def on_token(key: str, alive: bool, t: float) -> None:
            (tokens.add if alive else tokens.discard)(key)
            h._poke()

        node.watch_liveliness(f"@ros2_lv/{DOMAIN}/**", on_token)

        def graph_complete() -> bool:
            want = []
            for i in h.sc.ids:
                want += [f"/MP/%/%robot{i}/clusterspace_agent{i}/%robot{i}%cmd_vel/",
                         f"/MS/%/%robot{i}/clusterspace_agent{i}/%robot{i}%odom/",
                         f"/MP/%/%robot{i}/ros2_sim_robot/%robot{i}%odom/",
                         f"/MS/%/%robot{i}/ros2_sim_robot/%robot{i}%cmd_vel/",
                         f"/NN/%/%robot{i}/clusterspace_agent{i}"]
            return all(any(w in k for k in tokens) for w in want)

        await h.wait_for(graph_complete, 30, "every agent's and stand-in's graph tokens")
        await h.wait_for(h.running, 45, "the trajectory to reach every agent")
        await h.wait_for(lambda: _moving(odom4.rows) > 0.15, 30, "robot 4 to get going")
        t_go = time.time()
        await h.wait_for(lambda: len(odom4.after(t_go)) >= 150, 30,
                         "3 s more of robot 4's odometry")
        assert odom4.bad == 0

        # --- SIGKILL of agent 4: the stand-in's watchdog stops its robot
        t_kill = h.kill("agent4")
        await h.wait_for(lambda: len(odom4.after(t_kill)) > 0, 5, "robot 4's odometry")
        v_kill = _moving([r for r in odom4.rows if r[0] < t_kill])
        assert v_kill > 0.1
        await h.wait_for(lambda: any(abs(o.vx) < 1e-3 and abs(o.wz) < 1e-3
                                     for _, o in odom4.after(t_kill)), 10,
                         "robot 4 to come to rest")
        after = odom4.after(t_kill)
        t_brake = next(t for t, o in after if abs(o.vx) < v_kill - 0.02)
        t_rest = next(t for t, o in after if abs(o.vx) < 1e-3 and abs(o.wz) < 1e-3)
        brake_s, rest_s = t_brake - t_kill, t_rest - t_kill
        print(f"agent 4 killed at speed {v_kill:.3f} m/s: braking after {brake_s:.3f} s "
              f"(watchdog {WATCHDOG} s), at rest after {rest_s:.3f} s")
        # the last Twist came at most one control period (50 ms) before the kill
        assert WATCHDOG - 0.1 <= brake_s <= WATCHDOG + 0.1
        lim = h.sc.limits
        assert rest_s <= WATCHDOG + v_kill / lim.a_max + 8 * lim.tau + 0.1
        assert "watchdog: no cmd_vel" in (tmp_path / "runs" / "current" / "logs" /
                                          "ros2sim4.log").read_text()

        # --- SIGKILL of stand-in robot 2: agent 2 reports stale odometry and brakes, and
        # robot 3 is repaired onto robot 1
        t_kill2 = h.kill("ros2sim2")
        await h.wait_for(lambda: any(e.t >= t_kill2 for e in h.events_of("odom_stale", 2)),
                         5, "agent 2 to report stale odometry")
        stale = next(e for e in h.events_of("odom_stale", 2) if e.t >= t_kill2)
        print(f"stand-in 2 killed: agent 2 saw its odometry stale after "
              f"{stale.t - t_kill2:.3f} s (age {stale.detail['age_s']:.3f} s)")
        assert stale.t - t_kill2 <= h.sc.base_of(1).odom_timeout + 0.3
        await h.wait_for(lambda: any(e.t >= t_kill2 and e.detail.get("new_leader") == 1
                                     for e in h.events_of("repair", 3)), 10,
                         "robot 3 to be repaired onto robot 1")

        # it brakes: only zero Twists on robot 2's cmd_vel since, at the command rate at least
        await h.wait_for(lambda: len([t for t, _ in twist2 if t > stale.t + 0.05]) >= 10, 10,
                         "agent 2's Twists after the stale odometry")
        since = [tw for t, tw in twist2 if t > stale.t + 0.05]
        assert all(tw == Twist(0.0, 0.0, 0.0) for tw in since), since[:5]
        await h.wait_for(lambda: any(e.t > stale.t and e.detail.get("stale_now") is True
                                     and e.detail.get("odom_stale") == 1
                                     for e in h.events_of("stats", 2)), 10,
                         "agent 2's stats to report the stale odometry")
        s3 = h.latest(3)
        assert s3 is not None and s3.role == "follower" and math.isfinite(s3.pose[0])
    finally:
        await h.close()
    # the report, written at stop, has every robot's odometry counters: robot 2's stale episode
    rep = check_report_file(h.run_dir)
    odom = {r["id"]: r["odometry"] for r in rep["robots"]}
    assert odom[2]["stale"] == 1 and odom[2]["received"] > 100
    assert all(o["rejected"] == 0 for o in odom.values()), odom
    assert "## Odometry of the ROS 2 robots" in (h.run_dir / "report.md").read_text()


BRIDGE = """
name = "star3_bridge"
duration = 60.0
[definition]
type = "lead_follower"
parents = { "2" = 1, "3" = 1 }
[robots]
ids = [1, 2, 3]
model = "holonomic"
[bases.default]
base = "ros2"
namespace = "bot{id}"
key_format = "bridge"
bridge_prefix = "site_a"
standin = true
standin_noise = 0.002
[bases.3]
base = "sim-holonomic"
[shape]
d2 = 1.5
psi2 = 1.5707963267948966
d3 = 1.5
psi3 = -1.5707963267948966
"""


def test_clusterspace_run_drives_holonomic_robots_behind_a_bridge_next_to_a_simulated_one(
        tmp_path: Path):
    path = tmp_path / "star3_bridge.toml"
    path.write_text(BRIDGE)
    res = subprocess.run([sys.executable, "-m", "agents.cli", "run", str(path), "--duration",
                          "10", "--runs-dir", str(tmp_path / "runs"), "--quiet"],
                         cwd=REPO, capture_output=True, text=True, timeout=150)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    run_dir = (tmp_path / "runs" / "current").resolve()
    assert sorted(p.name for p in (run_dir / "logs").glob("ros2sim*.log")) == [
        "ros2sim1.log", "ros2sim2.log"]  # none for the simulated robot 3
    assert "cmd_vel on site_a/bot2/cmd_vel" in (run_dir / "logs" / "ros2sim2.log").read_text()
    rep = check_report_file(run_dir)
    odom = {r["id"]: r.get("odometry") for r in rep["robots"]}
    assert odom[3] is None and odom[1]["received"] > 300 and odom[2]["received"] > 300
    assert all(r["messages"]["rejected"] == 0 for r in rep["robots"])
    assert rep["final_formation_error_m"] < 0.05, rep["final_formation_error_m"]
