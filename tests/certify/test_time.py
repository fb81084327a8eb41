"""cvc5 re-checks the proof over INSERT's execution window (issue 11 hole 8), never skips it."""

from __future__ import annotations

from typing import Any

import pytest

from medvla_safety.analysis.certify import certify
from medvla_safety.analysis.prove import prove
from medvla_safety.analysis.prove.certificate import Certificate
from medvla_safety.runtime.spec import Spec, load_spec_text
from tests.certify.test_certify import rehash, with_property
from tests.conftest import SPEC_PATH

PID = "insert-only-when-truly-aligned"


@pytest.fixture(scope="module")
def shipped_cert(spec: Spec) -> Certificate:
    return Certificate.from_report(prove(spec))


def test_the_execution_window_is_in_the_obligations(spec: Spec, shipped_cert: Certificate) -> None:
    result = certify(shipped_cert, spec)
    assert result.ok, [(a.obligation.id, a.answer) for a in result.failed] + list(result.untrusted)
    mine = {
        a.obligation.role: a.obligation.script
        for a in result.answers
        if a.obligation.property_id == PID
    }
    assert set(mine) == {"base 0", "step k=0"}
    for script in mine.values():
        # the drifted true error at some instant of the window, and the window's parts
        assert "(declare-const |s0@exec.true_err_x_um| Real)" in script
        assert "(<= |s0@exec.$run| (/ 5.0 4.0))" in script
        assert "(<= |s0@exec.$age| 3.0)" in script


@pytest.mark.parametrize(
    "dropped",
    [
        "assume:time:drift:true_err_x_um",
        "assume:time:duration:INSERT",
        "time:max-state-age",
        "assume:time:clock-skew",
    ],
)
def test_a_core_without_a_window_part_is_caught(
    spec: Spec, shipped_cert: Certificate, dropped: str
) -> None:
    prop = next(p for p in shipped_cert.properties if p.id == PID)
    parts = [h.model_copy(update={"core": [c for c in h.core if c != dropped]}) for h in prop.parts]
    result = certify(with_property(shipped_cert, PID, parts=parts), spec)
    assert [a.obligation.id for a in result.failed] == [f"{PID}/main/step k=0"]
    assert result.failed[0].answer == "sat"


def test_a_forged_proof_of_a_spec_that_drifts_too_far_is_caught(
    shipped_cert: Certificate,
) -> None:
    text = SPEC_PATH.read_text().replace("    true_err_x_um: 0.1\n", "    true_err_x_um: 0.2\n", 1)
    broken = load_spec_text(text, "s.yaml")
    report = prove(broken)
    assert report.result(PID).verdict.value == "REFUTED"
    parts = next(p for p in shipped_cert.properties if p.id == PID).parts
    forged = with_property(Certificate.from_report(report), PID, verdict="PROVED", parts=parts)
    forged = rehash(forged.model_copy(update={"verdict": "PROVED"}))
    result = certify(forged, broken)
    assert not result.ok
    failed = {a.obligation.id: a.answer for a in result.failed}
    # the forged lemma is also used by the state after a reset and after a step in which
    # nothing executed, and by the steps from either (the induction), whose cores lack what it
    # needs
    assert failed == {
        f"{PID}/main/base 0": "sat",
        f"{PID}/main/step k=0": "sat",
        "wf:reset-keeps-invariants/main/after reset": "sat",
        "wf:reset-keeps-invariants/main/steps keep them": "sat",
        "wf:world-moved-keeps-invariants/main/nothing executed": "sat",
        "wf:world-moved-keeps-invariants/main/steps keep them": "sat",
    }


def test_a_spacer_invariant_for_it_is_checked_against_the_whole_window(
    spec: Spec, shipped_cert: Certificate
) -> None:
    # the prover never uses Spacer here; a certificate that claims an invariant proof gets
    # its property obligation written with the execution window, and a too-weak one fails
    part: Any = {"name": "main", "method": "invariant", "invariant": "true", "core": []}
    prop = next(p for p in shipped_cert.properties if p.id == PID)
    forged = with_property(shipped_cert, PID, parts=[prop.parts[0].model_validate(part)], k=None)
    result = certify(forged, spec)
    assert [a.obligation.id for a in result.failed] == [f"{PID}/main/property"]
