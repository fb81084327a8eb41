"""Sections other packages provide (the model evaluation): found by entry point, fail soft."""

from __future__ import annotations

import importlib.metadata
from pathlib import Path
from typing import Any

import pytest

from medvla_safety.outputs.evidence.inputs import ReportInputs, read_inputs
from medvla_safety.outputs.report.content import SECTION_GROUP, plugin_section, report_content

CALLS: list[str] = []


def good(inputs: ReportInputs, spec: Any = None) -> dict[str, Any]:
    CALLS.append(inputs.root.name)
    return {"status": "missing", "path": "eval-*.json", "error": "", "command": "evaluate"}


def broken(inputs: ReportInputs, spec: Any = None) -> dict[str, Any]:
    raise RuntimeError("the provider is broken")


def not_a_section(inputs: ReportInputs, spec: Any = None) -> Any:
    return ["ok"]


def provide(monkeypatch: pytest.MonkeyPatch, **targets: str) -> None:
    eps = [
        importlib.metadata.EntryPoint(name, f"{__name__}:{fn}", SECTION_GROUP)
        for name, fn in targets.items()
    ]
    real = importlib.metadata.entry_points

    def entry_points(**kw: Any) -> Any:
        if kw.get("group") == SECTION_GROUP:
            return importlib.metadata.EntryPoints(eps)
        return real(**kw)

    monkeypatch.setattr(importlib.metadata, "entry_points", entry_points)


def test_the_models_section_comes_from_its_registered_provider(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    provide(monkeypatch, models="good")
    CALLS.clear()
    content = report_content(tmp_path, spec="electrode-implantation-v1")
    assert [tmp_path.name] == CALLS
    assert content["models"] == {
        "status": "missing",
        "path": "eval-*.json",
        "error": "",
        "command": "evaluate",
    }


@pytest.mark.parametrize(
    ("targets", "error"),
    [
        ({}, "no package registers the 'models' section"),
        ({"models": "broken"}, "RuntimeError: the provider is broken"),
        ({"models": "not_a_section"}, "returned list, not a section dict"),
        ({"other": "good"}, "no package registers the 'models' section"),
    ],
)
def test_a_missing_or_broken_provider_is_a_section_that_says_so(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, targets: dict[str, str], error: str
) -> None:
    provide(monkeypatch, **targets)
    section = plugin_section("models", read_inputs(tmp_path))
    assert section["status"] == "unreadable"
    assert error in section["error"]
    assert SECTION_GROUP in section["path"]
