"""Check a report against ``docs/report.schema.json``: used wherever a test writes a report."""

from __future__ import annotations

import json
from functools import cache
from pathlib import Path
from typing import Any

from jsonschema import Draft202012Validator

__all__ = ["SCHEMA_PATH", "check_report", "check_report_file", "report_errors"]

SCHEMA_PATH = Path(__file__).resolve().parents[1] / "docs" / "report.schema.json"


@cache
def _validator() -> Draft202012Validator:
    schema = json.loads(SCHEMA_PATH.read_text(encoding="utf-8"))
    Draft202012Validator.check_schema(schema)
    return Draft202012Validator(schema)


def report_errors(rep: Any) -> list[str]:
    """Where ``rep`` breaks the schema (JSON path: message), empty when it conforms."""
    return [f"{e.json_path}: {e.message}" for e in _validator().iter_errors(rep)]


def check_report(rep: Any) -> None:
    """Fail (AssertionError naming every violation) unless ``rep`` conforms to the schema."""
    errors = report_errors(rep)
    assert not errors, "report.json breaks docs/report.schema.json:\n" + "\n".join(errors)


def check_report_file(run_dir: Path) -> dict[str, Any]:
    """Read ``run_dir/report.json``, check it against the schema and return it."""
    rep: dict[str, Any] = json.loads((Path(run_dir) / "report.json").read_text(encoding="utf-8"))
    check_report(rep)
    return rep
