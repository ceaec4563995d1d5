"""The packages' layout stays clean: no import circle in agents/, cluster/ or transport/
(tests/layout.py reads the graph with ast), and no module grows past the house limit."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from tests.layout import PACKAGES, cycles, import_graph

REPO = Path(__file__).resolve().parents[1]

#: The house limit on a module's length (lines), and the two modules held shorter.
LIMIT = 450
SHORTER = {"agents/robot/agent.py": 300, "agents/cli.py": 150}


def test_the_packages_have_no_import_circle() -> None:
    graph = import_graph(REPO)
    assert len(graph) > 50  # (the packages were read)
    assert cycles(graph) == []


@pytest.fixture
def tree(tmp_path: Path) -> Path:
    """A copy of the three packages, to add a circle to."""
    for pkg in PACKAGES:
        shutil.copytree(REPO / pkg, tmp_path / pkg,
                        ignore=shutil.ignore_patterns("__pycache__"))
    return tmp_path


def _an_edge(root: Path) -> tuple[str, str]:
    """A module of agents/ and a module it imports."""
    graph = import_graph(root)
    a = "agents.robot.agent"
    return a, sorted(m for m in graph[a] if m.startswith("agents."))[0]


def _path(root: Path, module: str) -> Path:
    p = root.joinpath(*module.split("."))
    return p / "__init__.py" if p.is_dir() else p.with_suffix(".py")


@pytest.mark.parametrize("how", [
    "def _late() -> None:\n    import {a}\n",
    "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from {a} import *\n",
    "PRELOAD = (\"numpy\", \"{a}\")\n",
])
def test_a_circle_added_on_purpose_is_found(tree: Path, how: str) -> None:
    """A function-level import, an import under TYPE_CHECKING or a preload list naming the
    module back closes a circle, and the graph shows it."""
    a, b = _an_edge(tree)
    assert cycles(import_graph(tree)) == []
    with _path(tree, b).open("a", encoding="utf-8") as f:
        f.write("\n" + how.format(a=a))
    found = cycles(import_graph(tree))
    assert len(found) == 1 and {a, b} <= set(found[0])


def test_no_module_grows_past_the_house_limit() -> None:
    long = {}
    for pkg in ("agents", "transport"):
        for p in sorted((REPO / pkg).rglob("*.py")):
            rel = p.relative_to(REPO).as_posix()
            n = len(p.read_text(encoding="utf-8").splitlines())
            if n > SHORTER.get(rel, LIMIT):
                long[rel] = n
    assert long == {}


#: What each package of agents/ may import (besides itself, cluster and transport), as its
#: ``__init__`` docstring says; cluster imports nothing of the project, transport only cluster.
ALLOWED = {
    "agents.scenario": set(),
    "agents.core": {"agents.scenario"},
    "agents.bases": {"agents.core", "agents.scenario"},
    "agents.robot": {"agents.core", "agents.scenario", "agents.bases"},
    "agents.runs": {"agents.core", "agents.scenario"},
    "agents.views": {"agents.core", "agents.scenario", "agents.runs"},
    "agents.controller": {"agents.core", "agents.scenario"},
    "agents.supervisor": {"agents.core", "agents.scenario", "agents.runs", "agents.views"},
    "agents.fleet": {"agents.core", "agents.scenario", "agents.bases", "agents.robot",
                     "agents.runs", "agents.views"},
}


def _package(module: str) -> str:
    parts = module.split(".")
    return ".".join(parts[:2]) if parts[0] == "agents" and len(parts) > 1 else parts[0]


def test_each_package_imports_only_what_it_may() -> None:
    bad = set()
    for mod, outs in import_graph(REPO).items():
        here = _package(mod)
        allowed = {here, "cluster", "transport"} | ALLOWED.get(here, set())
        if here == "transport":
            allowed = {"transport", "cluster"}
        elif here == "cluster":
            allowed = {"cluster"}
        elif here in ("agents.cli", "agents"):
            continue
        bad |= {(mod, o) for o in outs if _package(o) not in allowed}
    assert bad == set()
