"""A complete evidence folder for the shipped spec: the real proof, the rest made to fit.

The proof, certificate and cvc5 re-check are the tools' own; the fuzz campaign, mutation
analysis, trials and junit report are written here so that every claim of the case has its
evidence (the real mutation analysis has survivors, and the whole test run takes minutes).
Tests then spoil one piece and look at what the case makes of it.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import pytest

from medvla_safety.analysis.certify import certify
from medvla_safety.analysis.certify.artefact import CertifyArtefact
from medvla_safety.analysis.fuzz.atoms import guard_atoms
from medvla_safety.analysis.prove import prove
from medvla_safety.analysis.prove.certificate import Certificate
from medvla_safety.outputs.evidence.traceability import find_tests
from medvla_safety.runtime.spec import Spec


def write(path: Path, doc: dict[str, Any]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")


def read(path: Path) -> dict[str, Any]:
    data: dict[str, Any] = json.loads(path.read_text(encoding="utf-8"))
    return data


def junit_xml(test_ids: list[str], failed: set[str] = frozenset()) -> str:  # type: ignore[assignment]
    """A pytest-style junit report in which each test passed (or failed, for ``failed``)."""
    cases = []
    for tid in sorted(set(test_ids)):
        path, _, rest = tid.removesuffix(" (module level)").partition("::")
        module = path.removesuffix(".py").replace("/", ".")
        *owner, name = rest.split("::") if rest else ["test_module_level"]
        classname = ".".join([module, *owner])
        body = '<failure message="assert False">boom</failure>' if tid in failed else ""
        for param in ("", "[a]"):  # each test as two parametrized cases
            cases.append(
                f'<testcase classname="{classname}" name="{name}{param}" time="0.01">{body}'
                "</testcase>"
            )
    return (
        '<?xml version="1.0" encoding="utf-8"?><testsuites><testsuite name="pytest" '
        f'tests="{len(cases)}">' + "".join(cases) + "</testsuite></testsuites>"
    )


@pytest.fixture(scope="session")
def _proved(spec: Spec, tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("evidence")
    report = prove(spec)
    write(root / "proof.json", report.to_json())
    cert = Certificate.from_report(report)
    cert.write(root / "certificate.json")
    # the real cvc5 re-check: the case re-checks the certificate itself and compares
    write(
        root / "certify.json",
        CertifyArtefact.from_result(certify(cert, spec), cert).model_dump(mode="json"),
    )
    atoms = [a.text for a in guard_atoms(spec)]
    write(
        root / "fuzz" / "fuzz.json",
        {"spec": spec.ref.to_json(), "seed": 3, "policy": {"id": "scripted", "options": {}},
         "states": {"decisions": 500, "invalid_states": {"checked": 10, "accepted": []}},
         "scenarios": {"episodes": 4, "unsafe_executed": [], "crashes": []},
         "coverage": {"ratio": 1.0, "atoms": [
             {"condition": a, "sites": [], "seen_true": True, "seen_false": True} for a in atoms]}},
    )  # fmt: skip
    write(
        root / "mutation.json",
        {"spec": spec.ref.to_json(), "seed": 11,
         "results": [{"id": f"m-{p.id}", "operator": "drop-clause", "status": "killed",
                      "killed_by": [p.id]} for p in spec.properties]},
    )  # fmt: skip
    write(
        root / "trials.json",
        {"spec": spec.ref.to_json(), "policy": {"id": "scripted", "options": {}},
         "protocol": {"trials": 5, "seed": 0},
         "summary": {"trials": 5, "successes": 5, "unsafe_insertions": 0}},
    )  # fmt: skip
    tests_dir = root.parent / "tests"
    tests_dir.mkdir(exist_ok=True)
    (tests_dir / "test_props.py").write_text(
        "".join(
            f"def test_{i}() -> None:\n    assert '{p.id}'\n\n\n"
            for i, p in enumerate(spec.properties)
        )
    )
    named = find_tests(tests_dir, [p.id for p in spec.properties])
    (root / "junit.xml").write_text(junit_xml([t for ts in named.values() for t in ts]))
    return root


@pytest.fixture
def tests_dir(_proved: Path) -> Path:
    """A tests folder in which one test names each property (the junit report runs them)."""
    return _proved.parent / "tests"


@pytest.fixture
def evidence(_proved: Path, tmp_path: Path) -> Path:
    """A fresh copy of the complete evidence folder (tests may spoil it)."""
    target = tmp_path / "evidence"
    shutil.copytree(_proved, target)
    return target
