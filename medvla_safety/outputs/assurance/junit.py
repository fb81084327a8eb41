"""Test outcomes from a junit XML report (``pytest --junitxml=junit.xml``).

The traceability matrix names tests as ``tests/x/test_y.py::TestC::test_z`` (or
``tests/x/test_y.py (module level)`` for a mention outside every test); pytest's junit report
names them by ``classname="tests.x.test_y.TestC"`` and ``name="test_z[param]"``. A test
passes when every one of its cases (all parameters) passed; one failure or error fails it.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from medvla_safety.outputs.assurance.model import AssuranceError

__all__ = ["JunitReport", "Outcome", "read_junit"]

Outcome = Literal["passed", "failed", "skipped", "not run"]


@dataclass(frozen=True)
class JunitReport:
    """Every test case of one junit report, by (classname, name without parameters).

    Attributes:
        path: The file it was read from.
        sha256: The sha256 of its bytes.
        cases: ``{(classname, name): outcomes of each of its cases}``.
    """

    path: Path
    sha256: str
    cases: dict[tuple[str, str], tuple[str, ...]]

    def outcome(self, test_id: str) -> Outcome:
        """The outcome of one test as the traceability matrix names it."""
        found = self._outcomes(test_id)
        if not found:
            return "not run"
        if "failed" in found:
            return "failed"
        if all(o == "passed" for o in found):
            return "passed"
        return "skipped"

    def outcomes(self, test_ids: Iterable[str]) -> dict[str, Outcome]:
        """The outcome of each test."""
        return {t: self.outcome(t) for t in test_ids}

    def _outcomes(self, test_id: str) -> list[str]:
        module_level = test_id.endswith(" (module level)")
        path, _, rest = test_id.removesuffix(" (module level)").partition("::")
        module = path.removesuffix(".py").replace("/", ".")
        if module_level:
            return [
                o
                for (cls, _n), outs in self.cases.items()
                if cls == module or cls.startswith(module + ".")
                for o in outs
            ]
        *owner, name = rest.split("::")
        classname = ".".join([module, *owner])
        return list(self.cases.get((classname, name), ()))


def read_junit(path: str | Path) -> JunitReport:
    """Read a junit XML report.

    Raises:
        AssuranceError: When the file cannot be read or is not junit XML.
    """
    from medvla_safety.outputs.evidence.inputs import sha256_file

    path = Path(path)
    try:
        root = ET.parse(path).getroot()  # expat refuses entity expansion bombs (3.11+)
    except (OSError, ET.ParseError) as exc:
        raise AssuranceError(f"cannot read the junit report {path}: {exc}") from None
    if root.tag not in ("testsuites", "testsuite"):
        raise AssuranceError(
            f"{path} is not a junit report: its root element is <{root.tag}>, "
            "not <testsuites> or <testsuite>"
        )
    cases: dict[tuple[str, str], list[str]] = {}
    for case in root.iter("testcase"):
        name = case.get("name", "").split("[", 1)[0]
        key = (case.get("classname", ""), name)
        tags = {child.tag for child in case}
        if tags & {"failure", "error"}:
            outcome = "failed"
        elif "skipped" in tags:
            outcome = "skipped"
        else:
            outcome = "passed"
        cases.setdefault(key, []).append(outcome)
    return JunitReport(path, sha256_file(path), {k: tuple(v) for k, v in cases.items()})
