"""One way to pass a spec around: a document that rebuilds it with its exact numerals."""

from __future__ import annotations

import json
from fractions import Fraction
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

from medvla_safety.errors import SpecError
from medvla_safety.outputs.cli import app
from medvla_safety.runtime.spec import Spec, load_spec, load_spec_text
from medvla_safety.runtime.spec.document import (
    EXACT_NUMERALS,
    delete_at,
    exact_at,
    set_number,
    spec_document,
)
from tests.conftest import SPEC_PATH

EXACT = "8.00000000000000000001"


@pytest.fixture(scope="module")
def exact_spec() -> Spec:
    text = SPEC_PATH.read_text().replace(
        "tip_diameter_um: {value: 10.0,", f"tip_diameter_um: {{value: {EXACT},"
    )
    assert EXACT in text
    return load_spec_text(text, "exact.yaml")


def test_the_document_rebuilds_the_exact_numerals(exact_spec: Spec) -> None:
    assert exact_spec.constants["tip_diameter_um"].value == Fraction(EXACT)
    doc = json.loads(json.dumps(spec_document(exact_spec)))  # JSON-ready, as workers get it
    again = load_spec(doc)
    assert again.constants["tip_diameter_um"].value == Fraction(EXACT)
    assert again.sha256 == exact_spec.sha256
    # what the fuzz and mutate paths did before: the dump alone holds the float 8
    lossy = load_spec(exact_spec.model.model_dump(mode="json", exclude_none=True))
    assert lossy.constants["tip_diameter_um"].value == 8
    assert lossy.sha256 != exact_spec.sha256


def test_fuzz_case_files_keep_the_exact_numerals(exact_spec: Spec) -> None:
    from medvla_safety.analysis.fuzz.cases import case_spec

    ref = case_spec(exact_spec)
    again = load_spec(ref["doc"])
    assert again.sha256 == ref["sha256"] == exact_spec.sha256


def test_mutants_shift_the_exact_numeral(exact_spec: Spec) -> None:
    from medvla_safety.analysis.mutate import mutants

    by_id = {m.id: m for m in mutants(spec_document(exact_spec))}
    half = load_spec(by_id["shift-constant:tip_diameter_umx0.5"].doc)
    assert half.constants["tip_diameter_um"].value == Fraction(EXACT) / 2
    assert "8.00000000000000000001 becomes 4.000000000000000000005" in (
        by_id["shift-constant:tip_diameter_umx0.5"].description
    )
    # a mutant of another part keeps the numeral
    other = load_spec(by_id["drop-rule:focus-drift"].doc)
    assert other.constants["tip_diameter_um"].value == Fraction(EXACT)


def test_mutation_names_the_spec_it_read(exact_spec: Spec, tmp_path: Path) -> None:
    from medvla_safety.analysis.executor import SerialExecutor
    from medvla_safety.analysis.mutate import run_mutation

    report = run_mutation(
        spec_document(exact_spec),
        executor=SerialExecutor(),
        only=lambda m: m.id == "shift-constant:tip_diameter_umx1.5",
    )
    assert report.spec.sha256 == exact_spec.sha256
    assert report.results[0].status == "killed"  # a 12.000000000000000000015 um tip: no clearance


def test_cli_mutate_reads_the_exact_numerals(tmp_path: Path) -> None:
    import yaml

    from tests.test_mutate import CAMERA

    p = tmp_path / "camera.yaml"
    text = yaml.safe_dump(CAMERA).replace("level_min: 0.35", f"level_min: {EXACT[:-1]}3")
    p.write_text(text)
    out = tmp_path / "m.json"
    r = CliRunner().invoke(
        app, ["mutate", str(p), "--executor", "serial", "--format", "json", "--out", str(out)]
    )
    assert r.exit_code == 0, r.output
    data = json.loads(out.read_text())
    assert data["spec"]["sha256"] == load_spec(p).sha256
    shifted = next(x for x in data["results"] if x["id"] == "shift-constant:level_minx0.5")
    assert "becomes 4.000000000000000000015" in shifted["description"]


def test_edits_keep_the_numerals_in_step() -> None:
    doc: dict[str, Any] = {"a": [1.5, 2.5, 3.5], "b": {"x": 0.1}}
    set_number(doc, ("a", 2), Fraction(EXACT))
    set_number(doc, ("b", "x"), Fraction(1, 4))  # a float: no entry
    assert doc[EXACT_NUMERALS] == [[["a", 2], str(Fraction(EXACT))]]
    assert exact_at(doc, ("a", 2)) == Fraction(EXACT)
    assert exact_at(doc, ("b", "x")) == Fraction(1, 4)
    delete_at(doc, ("a", 0))
    assert doc[EXACT_NUMERALS] == [[["a", 1], str(Fraction(EXACT))]]
    delete_at(doc, ("a", 1))
    assert EXACT_NUMERALS not in doc


def test_a_stale_or_malformed_numeral_is_refused(exact_spec: Spec) -> None:
    doc = spec_document(exact_spec)
    doc["constants"]["tip_diameter_um"]["value"] = 9.0  # edited past its exact numeral
    with pytest.raises(SpecError, match="not the float nearest it"):
        load_spec(doc)
    doc = spec_document(exact_spec)
    doc[EXACT_NUMERALS] = [[["constants", "tip_diameter_um", "value"], "one"]]
    with pytest.raises(SpecError, match="not a rational"):
        load_spec(doc)
    doc[EXACT_NUMERALS] = "nope"
    with pytest.raises(SpecError, match="list of"):
        load_spec(doc)
