"""Scenario overrides (``--set table.key=value`` and the shorthands): parsed, folded into the
scenario reference every process of a fleet resolves, and validated as the file is."""

from __future__ import annotations

import argparse
from pathlib import Path

import pytest

from agents.cli import main
from agents.core.flags import scenario_arg
from agents.runs.runrecord import scenario_from_metadata
from agents.scenario.catalog import SCENARIO_DIR, resolve_scenario
from agents.scenario.errors import ScenarioError
from agents.scenario.overrides import (
    apply_overrides,
    parse_assignment,
    parse_value,
    split_reference,
    with_assignments,
)


def parse(argv: list[str], positional: bool = True) -> argparse.Namespace:
    p = argparse.ArgumentParser(exit_on_error=False)
    scenario_arg(p, positional=positional)
    return p.parse_args(argv)


def test_values_read_as_toml_else_as_text() -> None:
    assert parse_value("10") == 10
    assert parse_value("0.3") == 0.3
    assert parse_value("true") is True
    assert parse_value("[1, 2]") == [1, 2]
    assert parse_value('"none"') == "none"
    assert parse_value("none") == "none"
    assert parse_value("leader_velocity") == "leader_velocity"


def test_assignments_need_a_dotted_key_and_an_equals_sign() -> None:
    assert parse_assignment("gains.ki=0.1") == ("gains.ki", "0.1")
    assert parse_assignment("definition.parents.3 = 1") == ("definition.parents.3", "1")
    for bad in ("gains.ki", "=3", "gains..ki=1", "1gains=2", "gains ki=1"):
        with pytest.raises(ScenarioError, match="--set"):
            parse_assignment(bad)


def test_flags_fold_into_one_reference_whatever_their_order() -> None:
    a = parse(["--feedforward", "none", "chain:5", "--sensing-rate", "10",
               "--set", "gains.ki=0.1"])
    b = parse(["chain:5", "--feedforward", "none", "--sensing-rate=10", "--set=gains.ki=0.1"])
    assert a.scenario == b.scenario == (
        "chain:5?follower.feedforward=none&sensing.rate=10&gains.ki=0.1")
    assert parse(["chain:5"]).scenario == "chain:5"
    c = parse(["--scenario", "paper_chain", "--sensing-delay", "0.3"], positional=False)
    assert c.scenario == "paper_chain?sensing.delay=0.3"


def test_a_bad_assignment_is_an_argument_error() -> None:
    with pytest.raises(SystemExit) as err:
        parse(["chain:5", "--set", "gains"])
    assert err.value.code == 2


def test_reference_round_trips_values_with_separators() -> None:
    ref = with_assignments("chain:3", [("description", "a&b=c?d %e"),
                                       ("robots.initial", "[[0, 0, 0], [0, 1.5, 0]]")])
    base, sets = split_reference(ref)
    assert base == "chain:3"
    assert sets == [("description", "a&b=c?d %e"),
                    ("robots.initial", [[0, 0, 0], [0, 1.5, 0]])]
    more = with_assignments(ref, [("duration", "80")])
    assert split_reference(more)[1][-1] == ("duration", 80)


def test_generated_chain_takes_the_follower_and_sensing_options() -> None:
    ref = parse(["chain:6", "--feedforward", "none", "--sensing-rate", "10",
                 "--sensing-delay", "0.3", "--set", "gains.ki=0.05",
                 "--set", "duration=75"]).scenario
    sc = resolve_scenario(ref)
    assert sc.n == 6
    assert sc.knowledge.feedforward == "none"
    assert sc.knowledge.rate == 10.0
    assert sc.knowledge.delay == 0.3
    assert sc.gains.ki == 0.05 and sc.gains.kp == 1.0  # the rest of [gains] kept
    assert sc.duration == 75.0
    assert sc.source == f"generated:{ref}"
    plain = resolve_scenario("chain:6")
    assert plain.knowledge.exact and plain.duration == 40.0


def test_file_and_shipped_scenarios_take_overrides() -> None:
    path = SCENARIO_DIR / "paper_chain.toml"
    base = resolve_scenario(str(path))
    for ref in (f"{path}?control.rate=10", "paper_chain?control.rate=10"):
        sc = resolve_scenario(ref)
        assert sc.rate == 10.0 and sc.n == base.n and sc.source == ref
        assert sc.definition_spec == base.definition_spec
    # the supervisor records the reference, not the file's text: the report sees the same
    meta = {"scenario": {"ref": "paper_chain?control.rate=10", "toml": "",
                         "source": "paper_chain?control.rate=10"}}
    assert scenario_from_metadata(Path("."), meta).rate == 10.0
    assert not Path(resolve_scenario("paper_chain?control.rate=10").source).is_file()


@pytest.mark.parametrize(("assignment", "named"), [
    ("gains.kx=1", r"\[gains\]: unknown key\(s\) \['kx'\]"),
    ("sensing.rate=fast", "sensing.rate: expected a finite number, got 'fast'"),
    ("sensing.delay=-1", "sensing.delay: expected a number >= 0"),
    ("follower.feedforward=some", "follower.feedforward"),
    ("follower.lookahead=1", r"\[follower\]: unknown key"),
    ("duration.x=1", "duration.x: duration is not a table"),
    ("colour=red", "top level: unknown key"),
])
def test_bad_overrides_are_refused_naming_the_key(assignment: str, named: str) -> None:
    with pytest.raises(ScenarioError, match=named) as err:
        resolve_scenario(f"chain:4?{assignment}")
    assert "chain:4?" in str(err.value)


def test_a_bad_override_exits_2_naming_it(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["simulate", "chain:3", "--set", "gains.kx=1"]) == 2
    assert "gains" in capsys.readouterr().err
    assert main(["simulate", "chain:3", "--sensing-rate", "fast"]) == 2
    assert "sensing.rate" in capsys.readouterr().err


def test_overrides_do_not_touch_the_document_they_apply_to() -> None:
    doc = {"gains": {"kp": 1.0}}
    out = apply_overrides(doc, [("gains.ki", 0.1), ("sensing.rate", 10)], "x")
    assert doc == {"gains": {"kp": 1.0}}
    assert out == {"gains": {"kp": 1.0, "ki": 0.1}, "sensing": {"rate": 10}}
