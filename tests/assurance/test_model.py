"""The status rules of the GSN model, one test per rule, and its well-formedness checks."""

from __future__ import annotations

from typing import Any

import pytest
from pydantic import ValidationError

from medvla_safety.outputs.assurance import AssuranceCase, Evidence, Node, Status
from medvla_safety.outputs.assurance.model import EvidenceState
from medvla_safety.runtime.spec.ref import SpecRef

SHA = "a" * 64
REF = SpecRef(id="x-v1", version="1.0.0", sha256=SHA)


def ev(state: EvidenceState = "ok", sha: str | None = SHA) -> Evidence:
    return Evidence(kind="proof", state=state, summary="s", reason="r", spec_sha256=sha)


def case(*nodes: Node, root: str = "G1") -> AssuranceCase:
    return AssuranceCase(spec=REF, root=root, nodes=nodes)


def goal(gid: str, *children: str, **kw: Any) -> Node:
    return Node(id=gid, type="Goal", text=gid, supported_by=children, **kw)


def sol(sid: str, evidence: Evidence) -> Node:
    return Node(id=sid, type="Solution", text=sid, evidence=evidence)


def test_rule1_ok_evidence_of_this_spec_supports() -> None:
    c = case(goal("G1", "Sn1"), sol("Sn1", ev()))
    assert c.status("Sn1") is Status.SUPPORTED
    assert c.status("G1") is Status.SUPPORTED and c.supported


@pytest.mark.parametrize("state", ["missing", "failed", "unknown", "stale"])
def test_rule1_evidence_that_is_not_ok_never_supports(state: EvidenceState) -> None:
    c = case(goal("G1", "Sn1"), sol("Sn1", ev(state)))
    assert c.status("Sn1") is Status.UNDEVELOPED
    assert c.status("G1") is Status.UNDEVELOPED
    assert not c.supported
    assert c.why("G1").startswith(state)


def test_rule1_unknown_never_supports_even_beside_good_evidence() -> None:
    c = case(goal("G1", "Sn1", "Sn2"), sol("Sn1", ev()), sol("Sn2", ev("unknown")))
    assert c.status("Sn2") is Status.UNDEVELOPED
    assert c.status("G1") is Status.UNSUPPORTED
    assert not c.supported


def test_rule1_ok_evidence_about_another_spec_text_is_stale() -> None:
    stale = ev(sha="b" * 64)
    c = case(goal("G1", "Sn1"), sol("Sn1", stale))
    assert c.evidence_state(stale) == "stale"
    assert c.status("G1") is Status.UNDEVELOPED
    assert "another spec text" in c.why("Sn1")


def test_rule1_evidence_that_names_no_spec_is_not_stale() -> None:
    unnamed = ev(sha=None)
    c = case(goal("G1", "Sn1"), sol("Sn1", unnamed))
    assert c.evidence_state(unnamed) == "ok"
    assert c.statuses == {"G1": Status.SUPPORTED, "Sn1": Status.SUPPORTED}
    assert c.supported and c.why("Sn1") == ""


def test_rule2_a_goal_with_nothing_under_it_is_undeveloped() -> None:
    c = case(goal("G1", "S1"), Node(id="S1", type="Strategy", text="s"))
    assert c.status("S1") is Status.UNDEVELOPED
    assert c.status("G1") is Status.UNSUPPORTED
    assert c.why("S1") == "nothing supports it"


def test_rule3_a_goal_whose_solutions_all_fail_is_undeveloped() -> None:
    c = case(goal("G1", "Sn1", "Sn2"), sol("Sn1", ev("failed")), sol("Sn2", ev("missing")))
    assert c.status("G1") is Status.UNDEVELOPED
    assert [n.id for n in c.gaps()] == ["G1", "Sn1", "Sn2"]


def test_rule4_a_goal_is_supported_only_if_every_child_is() -> None:
    c = case(
        goal("G1", "G2", "G3"),
        goal("G2", "Sn2"),
        goal("G3", "Sn3"),
        sol("Sn2", ev()),
        sol("Sn3", ev("failed")),
    )
    assert c.status("G2") is Status.SUPPORTED
    assert c.status("G3") is Status.UNDEVELOPED
    assert c.status("G1") is Status.UNSUPPORTED
    assert c.why("G1") == "not supported: G3"
    assert c.counts() == {"supported": 2, "unsupported": 1, "undeveloped": 2}


def test_a_shared_node_is_computed_once_and_counts_everywhere() -> None:
    c = case(
        goal("G1", "S1", "S2"),
        Node(id="S1", type="Strategy", text="s", supported_by=("G2",)),
        Node(id="S2", type="Strategy", text="s", supported_by=("G2",)),
        goal("G2", "Sn1"),
        sol("Sn1", ev("unknown")),
    )
    assert c.status("S1") is c.status("S2") is Status.UNSUPPORTED


@pytest.mark.parametrize(
    ("nodes", "message"),
    [
        ((goal("G1", "Sn1"), sol("Sn1", ev()), sol("Sn1", ev())), "not unique"),
        ((goal("G1", "Sn9"),), "not in the case"),
        ((goal("G1", "G2"), goal("G2", "G1")), "cycle"),
        ((goal("G1", "Sn1"), sol("Sn1", ev()), goal("G2", "Sn1")), "not reached"),
        ((goal("G1", "C1"), Node(id="C1", type="Context", text="c")), "cannot be supported"),
        (
            (goal("G1", in_context_of=("S1",)), Node(id="S1", type="Strategy", text="s")),
            "cannot be in context",
        ),
    ],
)
def test_a_case_that_is_no_well_formed_argument_is_refused(
    nodes: tuple[Node, ...], message: str
) -> None:
    with pytest.raises(ValidationError, match=message):
        case(*nodes)


def test_the_root_must_be_a_goal() -> None:
    with pytest.raises(ValidationError, match="not a goal"):
        case(Node(id="S1", type="Strategy", text="s"), root="S1")


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"id": "S1", "type": "Goal"}, "must start with 'G'"),
        ({"id": "Sn1", "type": "Strategy"}, "must start with 'S'"),
        ({"id": "CG1", "type": "Context"}, "must start with 'C'"),
        ({"id": "Sn1", "type": "Solution"}, "carry evidence"),
        ({"id": "G1", "type": "Goal", "evidence": ev()}, "carry evidence"),
        ({"id": "C1", "type": "Context", "supported_by": ("G1",)}, "no supportedBy"),
        ({"id": "G1", "type": "Goal", "supported_by": ("G2", "G2")}, "twice"),
        ({"id": "G1", "type": "Goal", "supported_by": ("G1",)}, "itself"),
    ],
)
def test_a_malformed_node_is_refused(kwargs: dict[str, Any], message: str) -> None:
    with pytest.raises(ValidationError, match=message):
        Node(text="t", **kwargs)
