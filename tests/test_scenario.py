"""Scenario files: every shipped one loads, generated ones work, and bad files are refused with
the file, the key and what was expected named (exit status 2 at the command line)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from agents.scenario.catalog import (
    generated_scenario,
    load_scenario,
    resolve_scenario,
    scenario_names,
)
from agents.scenario.errors import ScenarioError
from cluster.leadfollower import LeadFollower
from tests.fleet import REPO

GOOD = """
name = "t"
[definition]
type = "lead_follower"
parents = { "2" = 1, "3" = 2 }
[robots]
ids = [1, 2, 3]
[shape]
d2 = 2.0
psi2 = 1.5
d3 = 2.0
psi3 = 1.5
"""


def test_every_shipped_scenario_loads_and_its_initial_poses_fit():
    names = scenario_names()
    assert {"paper_centralized_line", "paper_star", "paper_chain", "paper_potential_triangle",
            "virtual_structure"} <= set(names)
    for name in names:
        sc = resolve_scenario(name)
        assert sc.initial.shape == (sc.n, 3) and np.all(np.isfinite(sc.initial))
        assert sc.centralized == (type(sc.definition).__name__ in
                                  ("TriangleCentroid", "VirtualStructure"))


@pytest.mark.parametrize("kind", ["chain", "star", "potential"])
def test_generated_scenarios(kind):
    sc = resolve_scenario(f"{kind}:7")
    assert sc.n == 7 and sc.ids == tuple(range(1, 8))
    deps = sc.definition.dependencies()
    if kind == "chain":
        assert isinstance(sc.definition, LeadFollower)
        assert all(deps[i] == {i - 1, i} for i in range(1, 7))
    with pytest.raises(ScenarioError, match="n must be between"):
        generated_scenario(kind, 1)


def test_unknown_generated_kind_is_refused_naming_the_kinds():
    with pytest.raises(ScenarioError, match="ring:3: kind must be one of chain, star, potential, "
                       "got 'ring'"):
        resolve_scenario("ring:3")


def _edit(text: str, old: str, new: str) -> str:
    """``text`` with its one occurrence of ``old`` replaced by ``new``.

    Raises
    ------
    ValueError
        If ``old`` does not occur exactly once, so a case whose edit silently changes nothing
        (and then tests the good file) cannot exist.
    """
    count = text.count(old)
    if count != 1:
        raise ValueError(f"{old!r} occurs {count} times in the scenario text, expected once")
    return text.replace(old, new)


ROBOTS = "[robots]\nids = [1, 2, 3]\n"
IDS = "ids = [1, 2, 3]"
CHAIN = 'parents = { "2" = 1, "3" = 2 }\n'
LF_SHAPE = "d2 = 2.0\npsi2 = 1.5\nd3 = 2.0\npsi3 = 1.5\n"
TRIANGLE = _edit(_edit(GOOD, '"lead_follower"', '"triangle"'), CHAIN, "")

BAD = [
    ("unknown top key", "colour = 'red'\n" + GOOD, ["top level", "colour"]),
    ("missing robots", _edit(GOOD, ROBOTS, ""), ["[robots]"]),
    ("missing ids", _edit(GOOD, IDS, "model = 'holonomic'"), ["robots.ids"]),
    ("bad model", _edit(GOOD, IDS, IDS + "\nmodel = 'tank'"),
     ["robots.model", "holonomic", "diffdrive", "tank"]),
    ("model not a string", _edit(GOOD, IDS, IDS + "\nmodel = 1"), ["robots.model", "got 1"]),
    ("unknown robots key", _edit(GOOD, IDS, IDS + "\nspeed = 2"), ["[robots]", "speed"]),
    ("bad definition type", _edit(GOOD, '"lead_follower"', '"swarm"'),
     ["definition.type", "lead_follower", "virtual_structure", "swarm"]),
    ("unknown definition key", _edit(GOOD, "parents = {", "wheels = 4\nparents = {"),
     ["[definition]", "wheels"]),
    ("bad bearing", _edit(GOOD, "parents = {", "bearing = 'sideways'\nparents = {"),
     ["definition.bearing", "global", "sideways"]),
    ("bad psi direction", _edit(GOOD, "parents = {", "psi_direction = 'up'\nparents = {"),
     ["definition.psi_direction", "follower_to_leader", "'up'"]),
    ("bad feedforward", GOOD + "[follower]\nfeedforward = 'psychic'\n",
     ["follower.feedforward", "leader_velocity", "none", "estimated", "psychic"]),
    ("unknown follower key", GOOD + "[follower]\nlag = 1\n", ["[follower]", "lag"]),
    ("unknown sensing key", GOOD + "[sensing]\nrange = 5.0\n", ["[sensing]", "range"]),
    ("sensing rate not positive", GOOD + "[sensing]\nrate = 0\n", ["sensing.rate", "> 0"]),
    ("negative sensing delay", GOOD + "[sensing]\ndelay = -0.1\n", ["sensing.delay", ">= 0"]),
    ("negative sensing noise", GOOD + "[sensing]\nnoise = -1\n", ["sensing.noise", ">= 0"]),
    ("sensing delay not a number", GOOD + "[sensing]\ndelay = 'soon'\n",
     ["sensing.delay", "number"]),
    ("bad sensing seed", GOOD + "[sensing]\nnoise = 0.1\nseed = true\n",
     ["sensing.seed", "integer"]),
    ("sensing for a centralized cluster", _edit(TRIANGLE, LF_SHAPE, "")
     + "[sensing]\ndelay = 0.3\n", ["[sensing]", "lead-follower"]),
    ("no feed-forward for a centrally run chain", GOOD
     + "[control]\nlaw = 'centralized'\n[follower]\nfeedforward = 'none'\n",
     ["[follower]", "not centralized"]),
    ("leader not a robot", _edit(GOOD, '"3" = 2', '"3" = 9'),
     ["definition.parents.3", "robot id 9"]),
    ("two roots", _edit(GOOD, ', "3" = 2', ""), ["exactly one robot"]),
    ("triangle needs 3", _edit(TRIANGLE, IDS, "ids = [1, 2]"), ["robots.ids", "exactly 3"]),
    ("negative distance", _edit(GOOD, "d2 = 2.0", "d2 = -2.0"), ["[shape]", "d2"]),
    ("unknown shape", _edit(GOOD, "d2 = 2.0", "d2 = 2.0\nd9 = 1.0"), ["[shape]", "d9"]),
    ("shape not a number", _edit(GOOD, "d2 = 2.0", "d2 = 'far'"), ["shape.d2", "number"]),
    ("bad trajectory", GOOD + "[trajectory]\ntype = 'spiral'\n", ["[trajectory]", "spiral"]),
    ("bad trajectory key", GOOD + "[trajectory]\ntype = 'sine'\nwobble = 1\n",
     ["wobble", "expected"]),
    ("bad gain", GOOD + "[gains]\nkp = -1.0\n", ["gains.kp"]),
    ("unknown gain", GOOD + "[gains]\nkd = 1.0\n", ["[gains]", "kd"]),
    ("bad control mode", GOOD + "[control]\nmode = 'sometimes'\n",
     ["control.mode", "periodic", "sometimes"]),
    ("bad control law", GOOD + "[control]\nlaw = 'anarchic'\n",
     ["control.law", "distributed", "anarchic"]),
    ("centralized cannot be distributed",
     _edit(TRIANGLE, LF_SHAPE, "") + "[control]\nlaw = 'distributed'\n",
     ["control.law", "centralized"]),
    ("bad lease", GOOD + "[transport]\nlease_ms = 5\n", ["transport.lease_ms"]),
    ("bad initial", _edit(GOOD, IDS, IDS + "\ninitial = [[0, 0]]"),
     ["robots.initial", "3 poses"]),
    ("not toml", "name = \n", ["not valid TOML"]),
]


def test_edit_refuses_an_edit_that_changes_nothing():
    with pytest.raises(ValueError, match="occurs 0 times"):
        _edit(GOOD, "bearing", "x")  # GOOD has no bearing: this edit would be a no-op
    with pytest.raises(ValueError, match="occurs 2 times"):
        _edit(GOOD, "2.0", "-2.0")  # ambiguous: d2 and d3 are both 2.0


@pytest.mark.parametrize("text,expect", [pytest.param(t, e, id=i) for i, t, e in BAD])
def test_bad_scenarios_are_refused_naming_file_and_key(tmp_path, text, expect):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ScenarioError) as err:
        load_scenario(path)
    msg = str(err.value)
    assert str(path) in msg, msg
    for part in expect:
        assert part in msg, (part, msg)


def test_good_scenario_loads(tmp_path):
    path = tmp_path / "good.toml"
    path.write_text(GOOD)
    sc = load_scenario(path)
    assert sc.name == "t" and sc.fleet == "t" and not sc.centralized


def test_command_line_exits_2_with_the_message(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text(GOOD.replace("d2 = 2.0", "d2 = -2.0"))
    res = subprocess.run([sys.executable, "-m", "agents.cli", "agent", "--scenario", str(path),
                          "--id", "2"], cwd=REPO, capture_output=True, text=True, timeout=60)
    assert res.returncode == 2
    assert str(path) in res.stderr and "d2" in res.stderr
    res = subprocess.run([sys.executable, "-m", "agents.cli", "run", "no_such_scenario"],
                         cwd=REPO, capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and "paper_chain" in res.stderr  # lists the shipped ones
    assert not Path(REPO / "runs" / "no_such_scenario").exists()


def test_keep_resolved_hands_out_the_scenario_it_resolved(monkeypatch):
    """What the fork server does before forking agents: after keep_resolved(ref),
    resolve_scenario(ref) is that same object (nothing parsed or generated again); other
    references still resolve afresh."""
    import agents.scenario.catalog as scenario

    monkeypatch.setattr(scenario, "_KEPT", {})
    kept = scenario.keep_resolved("chain:4")
    assert scenario.resolve_scenario("chain:4") is kept
    assert scenario.keep_resolved("chain:4") is kept
    assert scenario.resolve_scenario("chain:5") is not scenario.resolve_scenario("chain:5")
    assert scenario.resolve_scenario("chain:5").n == 5
