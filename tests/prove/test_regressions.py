"""Every disagreement the differential campaign found, as a minimal spec: the three agree.

Each file under ``regressions/`` is a spec on which the prover, the cvc5 re-check and the
explicit-state oracle once disagreed (its comment says how). A spec whose fix is still on
another branch is marked xfail (strict): when the fix is merged the test passes, and the
xfail must go.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from medvla_safety.analysis.oracle import Outcome, check_spec
from medvla_safety.analysis.testing.differential import compare
from medvla_safety.runtime.spec import load_spec

HERE = Path(__file__).parent / "regressions"

OPEN: dict[str, str] = {}
"""Regression specs whose fix is not merged yet (file name -> the cause): none today."""


def _cases() -> list[object]:
    out: list[object] = []
    for path in sorted(HERE.glob("*.yaml")):
        marks = (
            [pytest.mark.xfail(strict=True, reason=OPEN[path.name])] if path.name in OPEN else []
        )
        out.append(pytest.param(path, marks=marks, id=path.stem))
    return out


def test_every_open_regression_has_a_file() -> None:
    assert set(OPEN) <= {p.name for p in HERE.glob("*.yaml")}


@pytest.mark.parametrize("path", _cases())
def test_prover_certifier_and_oracle_agree(path: Path) -> None:
    spec = load_spec(path)
    oracle = check_spec(spec)
    # each regression spec is decided by the oracle (on a grid only the forall-exists
    # checks are out of its reach), so the comparison has teeth
    unsupported = {r.id for r in oracle.results if r.outcome is Outcome.UNSUPPORTED}
    beyond_a_grid = {"wf:steps-complete"} | {p.id for p in spec.properties if p.kind == "recovery"}
    assert unsupported <= (set() if oracle.exact else beyond_a_grid), unsupported
    got = compare(spec)
    assert not got.disagreements, "\n\n".join(
        f"{d.kind} {d.property_id}\nprover: {d.prover}\noracle: {d.oracle}\ncertify: {d.certify}"
        for d in got.disagreements
    )
